"""The field status page in a real headless browser (Debian's chromium through chromedriver):
it shows a frame, and its STOP button stops the simulated base (STOP on the wire, no motion
command after it, the base's own STATUS says it stands still)."""

from __future__ import annotations

import json
import shutil
import sys
import time
import urllib.request
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_live_view import start_run  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"

pytestmark = pytest.mark.slow


def _browser(tmp: Path):
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError as exc:
        pytest.skip(f"selenium is not installed: {exc}")
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip(f"needs {CHROMIUM} and {CHROMEDRIVER} (apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={tmp / 'chromium-profile'}"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def _status(web: int) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{web}/status.json", timeout=5) as r:
        return json.loads(r.read())


def _wait(pred, timeout: float, what: str, proc):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail(f"the run ended before {what}: {proc.stderr.read()[-2000:]}")
        try:
            v = pred()
            if v:
                return v
        except Exception:  # noqa: BLE001 - not up yet
            pass
        time.sleep(0.3)
    pytest.fail(f"timed out waiting for {what}")


def test_status_page_shows_a_frame_and_its_stop_button_stops_the_simulated_base(tmp_path):
    from mcap.reader import make_reader
    from selenium.webdriver.common.by import By

    from firmware_link import protocol as P

    driver = _browser(tmp_path)
    rec = tmp_path / "run.mcap"
    proc, _ws, web = start_run(tmp_path, "--duration", "120", "--record", str(rec))
    try:
        _wait(lambda: _status(web), 90, "the status page", proc)
        driver.get(f"http://127.0.0.1:{web}/")
        _wait(lambda: driver.execute_script(
            "const i = document.getElementById('frame'); return i.complete && i.naturalWidth > 0;"),
            90, "a frame on the page", proc)
        width = driver.execute_script("return document.getElementById('frame').naturalWidth")
        assert width >= 320
        # let the base get going along the pattern before stopping it
        _wait(lambda: (_status(web).get("progress") or {}).get("v_mm_s", 0) > 50, 90,
              "the base to drive", proc)
        assert driver.find_element(By.ID, "decision").text in ("go", "drive", "none", "stop")
        t_click = time.time()
        driver.find_element(By.ID, "stop").click()
        _wait(lambda: "STOP" in driver.find_element(By.ID, "latched").text, 10, "the STOP reply", proc)
        assert proc.wait(timeout=60) == 1  # a mission ended by STOP is not a completed one
    finally:
        driver.quit()
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["result"] == "stopped from the status page"
    # On the wire: the page's STOP, then no GO/DRIVE/ARM/SEARCH ever again; the base's own
    # STATUS shows it standing still soon after.
    stop_t = None
    after: list[str] = []
    statuses: list[tuple[int, dict]] = []
    with open(rec, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages(topics=["/link/tx", "/base/status"],
                                                       log_time_order=True):
            d = json.loads(m.data)
            if ch.topic == "/link/tx":
                msg = P.decode_frame(bytes.fromhex(d["raw"])).message()
                if stop_t is None and isinstance(msg, P.Stop) and not d.get("from_loop") \
                        and m.log_time >= t_click * 1e9 - 1e9:
                    stop_t = m.log_time
                elif stop_t is not None:
                    after.append(type(msg).__name__)
            elif stop_t is not None:
                statuses.append((m.log_time, d))
    assert stop_t is not None, "no STOP from the page on the wire"
    assert not {"Go", "Drive", "Arm", "Search"} & set(after), after
    settled = [d for t, d in statuses if t > stop_t + 0.6e9]
    assert settled, "no STATUS after the STOP"
    assert all(d["v_mm_s"] == 0 and d["w_mrad_s"] == 0 for d in settled), settled[:3]
    assert all(d["state"] not in (int(P.State.DRIVING), int(P.State.SEARCHING)) for d in settled)
