"""The ``stereotrav`` command: one entry point, subcommands contributed by each package.

Each provider module named in :data:`COMMAND_PROVIDERS` has ``register(subparsers)`` adding its
subcommands (each sets ``func(args) -> int``). Benchmarks are named in :data:`BENCH_TARGETS`
as ``"module:function"`` taking ``argv`` and returning an exit code; they are imported only
when run, so a missing optional dependency only affects its own target.

Errors have one path: a command raises its package's typed error (:data:`TYPED_ERRORS`) and
:func:`main` prints ``stereotrav COMMAND: message`` on stderr and exits 2 -- never a traceback.
Commands catch only what they must finish despite (a partial recording to report, a frame to skip).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: Modules that contribute subcommands, in help order.
COMMAND_PROVIDERS: tuple[str, ...] = (
    "perception.tools.cli",
    "perception.tools.analyze",
    "perception.tools.camera_cli",
    "perception.tools.fusion_eval",
    "models.tools.cli",
    "robot.tools.dataset_cli",
    "robot.run",
    "robot.tools.replay_check",
    "robot.verdict",
    "firmware_link.tools.cli",
)

#: ``stereotrav bench TARGET``: target name -> "module:function(argv) -> int".
BENCH_TARGETS: dict[str, str] = {
    "stereo": "perception.tools.bench_stereo:bench_stereo",
    "replay": "perception.tools.bench_replay:bench_replay",
    "fusion": "perception.tools.bench_fusion:bench_fusion",
    "model": "models.tools.bench:bench_model",
    "link": "firmware_link.tools.bench:bench_link",
    "sim": "robot.tools.sim_bench:bench_sim",
    "terrain": "perception.tools.bench_terrain:bench_terrain",
    "loop": "robot.tools.loop_bench:bench_loop",
    "depth": "robot.tools.depth_bench:bench_depth",
    "live": "robot.tools.live_bench:bench_live",
    "soak": "robot.tools.soak:bench_soak",
    "stairs": "robot.tools.stairs_bench:bench_stairs",
}


def typed_errors() -> tuple[type[BaseException], ...]:
    """The root error of each package: what a command may raise to end with one line, exit 2."""
    from firmware_link.errors import LinkError
    from models.errors import ModelError
    from perception.errors import PerceptionError

    from .errors import RobotError

    return (PerceptionError, ModelError, LinkError, RobotError)


def _name_commands(parser: argparse.ArgumentParser) -> None:
    """Give every (sub)command's namespace its full name, e.g. ``stereotrav dataset sim``."""
    for action in parser._actions:  # argparse has no public walk over subparsers
        if isinstance(action, argparse._SubParsersAction):
            for sp in action.choices.values():
                sp.set_defaults(command_name=sp.prog)
                _name_commands(sp)


def _hand_over_live_analysis() -> None:
    """``analyze --camera URL --live`` is perception's command shown in robot's live view;
    perception may not import robot, so the entry point, which composes both, hands it over."""
    import perception.tools.analyze

    from .live.analyze import analyze_live

    perception.tools.analyze.LIVE_HOOK = analyze_live


def _load(ref: str):
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def _run_bench(args: argparse.Namespace) -> int:
    targets = list(BENCH_TARGETS) if args.target == "all" else [args.target]
    rc = 0
    for name in targets:
        print(f"== bench {name} ==", flush=True)
        rc = max(rc, int(_load(BENCH_TARGETS[name])(list(args.bench_args)) or 0))
    return rc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stereotrav",
        description="Stereo traversability for ground robots: perception, training, robot loop.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for provider in COMMAND_PROVIDERS:
        importlib.import_module(provider).register(sub)
    _hand_over_live_analysis()
    bench = sub.add_parser("bench", help="run a benchmark (prints ratios against baselines)")
    bench.add_argument("target", choices=[*BENCH_TARGETS, "all"], help="what to benchmark")
    bench.add_argument("bench_args", nargs=argparse.REMAINDER, help="arguments for the target")
    bench.set_defaults(func=_run_bench)
    _name_commands(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("stereotrav: interrupted", file=sys.stderr)
        return 130
    except typed_errors() as exc:
        print(f"{getattr(args, 'command_name', 'stereotrav')}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
