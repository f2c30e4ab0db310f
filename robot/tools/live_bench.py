"""``stereotrav bench live``: the loop's frame rate on the simulated mission with ``--live`` and a
connected viewer, against the same run without, alternated (A B A B ...) in one session so
the shared machine's load hits both alike. Prints the ratio, the absolute figures and the load.

The viewer is a plain Foxglove WebSocket client in this (bench) process, subscribed to every
channel; the mission runs in its own process, as a user would run it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_children() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(out: Path, duration: float, seed: int, live: bool) -> tuple[float, int, dict, float]:
    cmd = [sys.executable, "-m", "robot.cli", "run", "--duration", str(duration), "--quiet",
           "--out", str(out), "--seed", str(seed)]
    counts: dict = {}
    if live:
        ws = _port()
        cmd += ["--live", "--live-port", str(ws), "--web-port", str(_port())]
    cpu0 = _cpu_children()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if live:
        from ..live.client import watch

        got = asyncio.run(watch(f"ws://127.0.0.1:{ws}", until=lambda: proc.poll() is not None,
                                keep=()))
        counts = dict(got.counts)
    _, err = proc.communicate()
    cpu = _cpu_children() - cpu0  # the run and its simulator processes
    if proc.returncode != 0:
        raise SystemExit(f"bench live: run failed: {err[-1500:]}")
    s = json.loads((out / "summary.json").read_text())
    frames = int(s["frames_processed"])
    if live:
        counts["_worker_cpu_ms"] = s.get("live", {}).get("worker_cpu_ms_median", float("nan"))
    return float(s.get("wall_fps", s["fps"])), frames, counts, cpu / max(frames, 1)


def bench_live(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="stereotrav bench live", description=__doc__)
    ap.add_argument("--duration", type=float, default=8.0, help="simulated seconds per run (default 8)")
    ap.add_argument("--pairs", type=int, default=2, help="A/B pairs (default 2)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    base, live, cpu_base, cpu_live = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            for is_live in (False, True) if i % 2 == 0 else (True, False):
                load = os.getloadavg()
                fps, frames, counts, cpu = _run(Path(tmp) / f"r{i}{int(is_live)}", args.duration,
                                                args.seed, is_live)
                (live if is_live else base).append(fps)
                (cpu_live if is_live else cpu_base).append(cpu)
                extra = (f"; viewer got {counts.get('/live/overlay', 0)} images, "
                         f"{counts.get('/live/fused_map', 0)} grids; view worker "
                         f"{counts.get('_worker_cpu_ms', 0):.1f} ms CPU per step") if is_live else ""
                print(f"{'live ' if is_live else 'plain'} run {i}: {fps:.2f} fps, {frames} frames, "
                      f"{cpu * 1e3:.0f} ms CPU per frame (all processes), load {load[0]:.2f}{extra}",
                      flush=True)
    b, v = sum(base) / len(base), sum(live) / len(live)
    ratio = v / b if b > 0 else float("nan")
    cb, cl = sum(cpu_base) / len(cpu_base), sum(cpu_live) / len(cpu_live)
    print(f"loop fps with --live and a viewer / without: {ratio:.3f} ({v:.2f} / {b:.2f} fps; "
          f"{args.pairs} pairs of {args.duration:g} s; load now {os.getloadavg()[0]:.2f}, "
          "machine shared)")
    print(f"CPU per frame without / with the viewer (load-independent): {cb / cl:.3f} "
          f"({cb * 1e3:.0f} / {cl * 1e3:.0f} ms, all processes of the run)")
    return 0 if ratio >= 0.9 else 1
