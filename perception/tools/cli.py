"""``stereotrav disparity``: the matcher (ours or OpenCV's) on one pair, written to disk; and
``stereotrav demo`` on the bundled pair."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2

from .. import disparity as fmt
from .images import bundled_pair, preview_image, read_image, write_disparity


def _cmd_disparity(args: argparse.Namespace) -> int:
    from ..baselines import match_opencv
    from ..stereo import StereoMatcher

    left = read_image(args.left)
    right = read_image(args.right)
    if args.method in ("kostavelis", "scanline"):
        from ..stereo import preset

        params = preset(args.method, min_disparity=args.min_disparity,
                        disparity_range=args.disparity_range)
        disp = StereoMatcher(params).match(left, right)
    else:
        disp = match_opencv(left, right, args.method, args.disparity_range, args.min_disparity)
    out = write_disparity(disp, args.output)
    print(f"wrote {out} ({fmt.valid_mask(disp).mean():.1%} of pixels have a disparity)")
    if args.preview:
        prev = out.with_name(out.stem + "_preview.png")
        cv2.imwrite(str(prev), preview_image(disp, args.min_disparity + args.disparity_range))
        print(f"wrote {prev}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    """The perception demo on the bundled real OAK-D pair: disparity and pictures."""
    import time

    from ..stereo import StereoMatcher, StereoParams

    left, right = bundled_pair()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    matcher = StereoMatcher(StereoParams(disparity_range=96))
    t0 = time.perf_counter()
    disp = matcher.match(left, right)
    ms = (time.perf_counter() - t0) * 1e3
    write_disparity(disp, out / "disparity.png")
    cv2.imwrite(str(out / "disparity_preview.png"), preview_image(disp, 96))
    cv2.imwrite(str(out / "left.png"), left)
    print(f"demo: bundled OAK-D pair {left.shape[1]}x{left.shape[0]}, 96 disparities, "
          f"{ms:.0f} ms, {fmt.valid_mask(disp).mean():.1%} of pixels matched")
    print(f"demo: wrote {out}/disparity.png, disparity_preview.png, left.png")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("demo", help="perception demo on the bundled real stereo pair")
    d.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    d.set_defaults(func=_cmd_demo)
    p = sub.add_parser("disparity", help="compute a disparity map for one rectified pair")
    p.add_argument("left", help="left (reference) rectified image, any format OpenCV reads")
    p.add_argument("right", help="right rectified image")
    p.add_argument("-o", "--output", required=True, help="OUT.npy (float32, NaN=none) or OUT.png (KITTI uint16)")
    p.add_argument("--disparity-range", type=int, default=64, help="number of disparities (default 64)")
    p.add_argument("--min-disparity", type=int, default=0, help="smallest disparity (default 0)")
    p.add_argument("--method", choices=("kostavelis", "scanline", "sgbm", "bm"), default="kostavelis",
                   help="kostavelis: the paper's matcher (default); scanline: census + scanline "
                        "preset tuned on real road frames; sgbm / bm: OpenCV's")
    p.add_argument("--preview", action="store_true", help="also write a colour-mapped PNG")
    p.set_defaults(func=_cmd_disparity)
