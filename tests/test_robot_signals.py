"""Signals in the host's process: a Ctrl-C (or SIGTERM) that lands in the middle of the closed-loop
simulation's pipe to the world must not pair a request with the wrong reply, and no helper
thread of the link or the simulated base takes the host's signals from its main thread."""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time

import numpy as np
import pytest

from robot.simulation import SimHarness, SimProcessCamera


@pytest.fixture(autouse=True)
def _python_sigint_handler():
    # What the tests are about is Python's own Ctrl-C (KeyboardInterrupt); a pytest started in
    # the background (`cmd &`) inherits SIGINT ignored and Python then installs no handler.
    prev = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, prev)


class _World(threading.Thread):
    """Answers the host's pipe in order, as the world process does: a frame per ("frame",),
    the world's record per ("state",), until ("close",)."""

    def __init__(self, conn) -> None:
        super().__init__(daemon=True)
        self.conn, self.frames = conn, 0

    def run(self) -> None:
        img = np.zeros((4, 6), np.uint8)
        while True:
            msg = self.conn.recv()
            if msg[0] == "frame":
                self.frames += 1
                self.conn.send(("frame", (img, img, None, self.frames, 0.1 * self.frames,
                                          (0.0, 0.0, 0.0))))
            elif msg[0] == "state":
                self.conn.send(("state", {"true_path": [(0.0, 0.0, 0.0)], "collisions": [],
                                          "falls": [], "time": 0.1 * self.frames}))
            else:
                return


class _CtrlCAfterSend:
    """The host's end of the pipe, with a Ctrl-C arriving right after a request (``armed``:
    "frame" or "state") went out (before the camera could note that a reply is pending, or
    before the record's reply is read)."""

    def __init__(self, conn) -> None:
        self._conn, self.armed = conn, None

    def send(self, msg) -> None:
        self._conn.send(msg)
        if self.armed is not None and msg == (self.armed,):
            self.armed = None
            signal.raise_signal(signal.SIGINT)

    def __getattr__(self, name):
        return getattr(self._conn, name)


def test_a_ctrl_c_between_a_frame_request_and_its_reply_keeps_the_pipe_in_step():
    host, world_end = mp.Pipe()
    world = _World(world_end)
    world.start()
    conn = _CtrlCAfterSend(host)
    camera = SimProcessCamera(conn, None, seed=1, fps=10.0)
    harness = SimHarness(camera, link=None, scene=None, processes=(), conn=conn, base_conn=None,
                         port_path="")
    try:
        assert camera.read(timeout=5.0).seq == 1
        conn.armed = "frame"
        with pytest.raises(KeyboardInterrupt):
            camera.read(timeout=5.0)  # the Ctrl-C still ends the read, after the request
        # the report asks the world for its record: it gets the record, not the frame
        assert harness.true_path().shape == (1, 3)
        assert harness.contacts() == []
        assert camera.read(timeout=5.0) is not None  # and frames come in order again
        conn.armed = "state"
        with pytest.raises(KeyboardInterrupt):
            harness.contacts()  # cut short after the query: its reply is still on the way
        f = camera.read(timeout=5.0)
        assert f is not None and f.seq == world.frames  # a frame, the record's reply dropped
        assert harness.falls() == []
    finally:
        host.send(("close",))
        world.join(5)


def test_the_link_reader_and_the_simulated_base_leave_the_host_signals_to_the_main_thread():
    """Blocked in the helper threads, a process-directed SIGINT goes to the main thread, where
    it interrupts a blocking call (delivered to a helper, Python only notes it, and a main
    thread blocked in a system call would not see it until the call returns)."""
    from firmware_link import open_link

    link = open_link("pty://")
    try:
        time.sleep(0.05)
        masks = {}
        for t in threading.enumerate():
            if t.name in ("link-reader", "simbase"):
                with open(f"/proc/self/task/{t.native_id}/status") as f:
                    line = next(x for x in f if x.startswith("SigBlk:"))
                masks[t.name] = int(line.split()[1], 16)
        assert set(masks) == {"link-reader", "simbase"}, masks
        for name, mask in masks.items():
            for sig in (signal.SIGINT, signal.SIGTERM):
                assert mask & (1 << (sig - 1)), (name, sig, hex(mask))
        with open(f"/proc/self/task/{threading.main_thread().native_id}/status") as f:
            main = int(next(x for x in f if x.startswith("SigBlk:")).split()[1], 16)
        assert not main & (1 << (signal.SIGINT - 1))
    finally:
        link.close()
