"""``stereotrav dataset sim`` (labelled simulated stereo datasets) and ``dataset sheet``."""

from __future__ import annotations

import argparse
import os



def _dataset_group(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The ``dataset`` command's own subparsers, shared with other providers that add to it."""
    parser = subparsers.choices.get("dataset")
    if parser is None:
        parser = subparsers.add_parser("dataset", help="build or inspect datasets")
        sub = parser.add_subparsers(dest="dataset_command", metavar="KIND")
        sub.required = True
        parser.set_defaults(_dataset_sub=sub)
        return sub
    sub = parser.get_default("_dataset_sub")
    if sub is None:  # another provider made "dataset" without sharing its subcommands
        raise RuntimeError("the 'dataset' command exists but does not accept subcommands")
    return sub


def register(subparsers: argparse._SubParsersAction) -> None:
    sub = _dataset_group(subparsers)
    sim = sub.add_parser("sim", help="render a labelled stereo dataset in the PyBullet simulator")
    sim.add_argument("--out", required=True, help="new or empty output folder")
    sim.add_argument("--scenes", type=int, default=100, help="number of scenes (default 100)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bytes)")
    sim.add_argument("--threshold", type=float, default=0.5,
                     help="non-traversable below this obstacle distance in metres (default 0.5)")
    sim.add_argument("--corridor-width", type=float, default=0.40,
                     help="robot width: the corridor searched for obstacles (m, default 0.40)")
    sim.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                     help="worker processes (default: up to 2)")
    sim.add_argument("--width", type=int, default=640, help="image width (default 640)")
    sim.add_argument("--height", type=int, default=400, help="image height (default 400)")
    sim.add_argument("--no-noise", action="store_true",
                     help="no sensor noise (the right camera's gain mismatch stays)")
    sim.add_argument("--hills", type=float, default=0.0, metavar="FRACTION",
                     help="share of outdoor scenes with a drivable ridge or ditch (8-15 degrees) "
                          "across the way ahead (default 0)")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar")
    hold = sim.add_argument_group("hold-outs (generalisation tests on what training never saw)")
    hold.add_argument("--exclude-textures", type=_csv, default=None, metavar="A,B",
                      help="never draw these textures (ground, obstacles, walls): "
                           "grass, gravel, dirt, brick, wood, concrete, pavers")
    hold.add_argument("--only-textures", type=_csv, default=None, metavar="A,B",
                      help="draw the ground only from these textures")
    hold.add_argument("--exclude-kinds", type=_csv, default=None, metavar="A,B",
                      help="never draw these obstacle kinds, deciding or not: "
                           "box, wall, curb, cylinder, object, hole, drop")
    hold.add_argument("--only-kinds", type=_csv, default=None, metavar="A,B",
                      help="draw every obstacle from these kinds only")
    sim.set_defaults(func=_cmd_sim)
    sheet = sub.add_parser("sheet", help="contact sheet PNG of a dataset folder with labels")
    sheet.add_argument("folder", help="dataset folder (labels.csv + scenes/)")
    sheet.add_argument("--out", required=True, help="PNG to write")
    sheet.add_argument("--count", type=int, default=24, help="scenes to show (default 24)")
    sheet.add_argument("--columns", type=int, default=4)
    sheet.add_argument("--every", type=int, default=1, help="show every K-th scene (default 1)")
    sheet.set_defaults(func=_cmd_sheet)


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _cmd_sim(args: argparse.Namespace) -> int:
    from ..sim.dataset import DatasetConfig, generate
    from ..sim.rig import RigConfig

    rig = RigConfig(width=args.width, height=args.height,
                    noise_sigma=0.0 if args.no_noise else 1.0)
    cfg = DatasetConfig(scenes=args.scenes, seed=args.seed, threshold=args.threshold,
                        corridor_width=args.corridor_width, rig=rig,
                        exclude_textures=frozenset(args.exclude_textures or ()),
                        only_textures=None if args.only_textures is None else frozenset(args.only_textures),
                        exclude_kinds=frozenset(args.exclude_kinds or ()),
                        only_kinds=None if args.only_kinds is None else frozenset(args.only_kinds),
                        hill_fraction=args.hills)
    meta = generate(args.out, cfg, workers=args.workers, progress=not args.no_progress)
    c = meta["class_counts"]
    print(f"wrote {meta['scenes']} scenes to {args.out} in {meta['elapsed_s']:.1f} s "
          f"({c['traversable']} traversable, {c['non-traversable']} non-traversable, "
          f"{args.workers} workers)")
    return 0


def _cmd_sheet(args: argparse.Namespace) -> int:
    from .contact_sheet import contact_sheet

    path = contact_sheet(args.folder, args.out, args.count, args.columns, every=args.every)
    print(path)
    return 0
