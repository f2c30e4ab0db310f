"""The base process's end of the closed-loop simulation's pipes, one loop for both bases: the
Python simulated base (:func:`robot.simulation._serve_base`) and the C firmware under simavr
(:func:`robot.sim.firmware_base.serve_firmware_base`). The world sends a control tick (or the
frame time), the base answers with its wheel command, in order, until the host says close."""

from __future__ import annotations

import signal
from collections.abc import Callable
from multiprocessing.connection import wait
from typing import Any


def ignore_host_signals() -> None:
    """SIGINT and SIGTERM are the host's to handle: a child of the simulation ends when closed."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def answer_world(conn_world, conn_host, answer: Callable[[tuple], Any]) -> None:
    """Send ``answer(message)`` back to the world for each of its messages until the host sends
    anything ("close") or a pipe closes."""
    try:
        while True:
            for c in wait([conn_world, conn_host]):
                msg = c.recv()
                if c is conn_host:
                    return  # "close" from the host
                conn_world.send(answer(msg))
    except (EOFError, BrokenPipeError, OSError):
        pass
