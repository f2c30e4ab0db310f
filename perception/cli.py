"""``stereotrav disparity``: the matcher (ours or OpenCV's) on one pair, written to disk."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from . import disparity as fmt


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Read an image with OpenCV, raising :class:`~perception.errors.InputError` if it cannot."""
    from .errors import InputError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"image not found: {p}")
    img = cv2.imread(str(p), flags)
    if img is None:
        raise InputError(f"OpenCV cannot decode image: {p}")
    if img.dtype == np.uint16 and img.ndim == 2:
        img = (img >> 8).astype(np.uint8)
    return img


def write_disparity(disp: np.ndarray, out: str | Path) -> Path:
    """Write a fixed-point map as ``.npy`` (float32, NaN = none) or ``.png`` (KITTI uint16)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".npy":
        np.save(out, fmt.to_float(disp))
    elif out.suffix == ".png":
        cv2.imwrite(str(out), fmt.to_kitti_png16(disp))
    else:
        from .errors import InputError

        raise InputError(f"output must end in .npy or .png, got {out.name}")
    return out


def preview_image(disp: np.ndarray, max_disparity: float | None = None) -> np.ndarray:
    """Colour-mapped BGR picture of a fixed-point map (black = no disparity)."""
    d = fmt.to_float(disp)
    ok = np.isfinite(d)
    top = max_disparity or (float(np.nanmax(d)) if ok.any() else 1.0)
    scaled = np.zeros(d.shape, np.uint8)
    scaled[ok] = np.clip(d[ok] / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    img[~ok] = 0
    return img


def _cmd_disparity(args: argparse.Namespace) -> int:
    from .baselines import match_opencv
    from .stereo import StereoMatcher

    left = read_image(args.left)
    right = read_image(args.right)
    if args.method in ("kostavelis", "scanline"):
        from .stereo import preset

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
    from importlib import resources

    from .stereo import StereoMatcher, StereoParams

    base = resources.files("perception") / "data"
    left = cv2.imdecode(np.frombuffer((base / "living_room_left.png").read_bytes(), np.uint8), 0)
    right = cv2.imdecode(np.frombuffer((base / "living_room_right.png").read_bytes(), np.uint8), 0)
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
    from .analyze import register as register_analyze

    register_analyze(sub)
