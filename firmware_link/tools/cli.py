"""``stereotrav base-sim`` (serve the simulated base on a pty) and ``stereotrav link-ping``."""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import threading
import time

from .. import protocol as P
from ..errors import LinkError


def _cmd_base_sim(args: argparse.Namespace) -> int:
    from ..simbase import SimBase

    if not args.pty:
        raise LinkError("only --pty is supported (serves on a pseudo-terminal)")
    base = SimBase.on_pty()
    if args.boot_id is not None:
        base.core.boot_id = args.boot_id
    base.core.params[P.Param.DEADMAN_MS] = args.deadman_ms
    base.start()
    path = base.port_path or ""
    if args.link:
        try:
            if os.path.islink(args.link):
                os.unlink(args.link)
            os.symlink(path, args.link)
        except OSError as exc:
            base.close()
            raise LinkError(f"cannot create {args.link}: {exc}") from exc
        path = args.link
    print(path, flush=True)
    print(f"# simulated base on {base.port_path} (boot id {base.core.boot_id:#010x}); "
          f"connect with serial://{path}; Ctrl-C to stop", file=sys.stderr, flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(args.report_s if args.report_s > 0 else 3600):
            if args.report_s > 0:
                with base.lock:
                    st = base.core.status(base.clock())
                print(f"# {st.state.name} x={st.x_mm} y={st.y_mm} leg={st.leg}/{st.legs} "
                      f"rx={st.rx_frames} crc_err={st.crc_errors}", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        base.close()
        if args.link and os.path.islink(args.link):
            os.unlink(args.link)
    return 0


def _cmd_link_ping(args: argparse.Namespace) -> int:
    from .. import open_link

    with open_link(args.url) as link:
        ack = link.hello()
        print(f"base boot id {ack.value & 0xFFFFFFFF:#010x}, state {ack.state.name}")
        rtt = []
        for _ in range(args.count):
            t = time.perf_counter()
            link.heartbeat()
            rtt.append(time.perf_counter() - t)
        st = link.request_status()
        print(f"{args.count} heartbeats: median {statistics.median(rtt) * 1e3:.2f} ms, "
              f"max {max(rtt) * 1e3:.2f} ms")
        print(f"status: {st}")
        print(f"health: {link.health}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("base-sim", help="serve the simulated robot base on a pseudo-terminal")
    p.add_argument("--pty", action="store_true", help="serve on a new pty (prints its path)")
    p.add_argument("--link", help="also create this symlink to the pty (like /dev/serial/by-id)")
    p.add_argument("--deadman-ms", type=int, default=P.PARAM_LIMITS[P.Param.DEADMAN_MS][0])
    p.add_argument("--boot-id", type=lambda s: int(s, 0), default=None)
    p.add_argument("--report-s", type=float, default=0.0, help="print the state every N s")
    p.set_defaults(func=_cmd_base_sim)
    q = sub.add_parser("link-ping", help="HELLO, heartbeats and a status from a base")
    q.add_argument("url", help="serial:///dev/ttyUSB0, pty://, loop://")
    q.add_argument("--count", type=int, default=50)
    q.set_defaults(func=_cmd_link_ping)
