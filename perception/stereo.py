"""The fixed-point local stereo matcher of Kostavelis et al. (TAROS 2011).

Pipeline, all in integer arithmetic with OpenCV's integer filters:

1. **Enhancement** -- each image has its Laplacian-of-Gaussian response superimposed
   (``I - gain * LoG(I)``, computed in int16 with 4 fractional bits, saturated to uint8), which
   strengthens texture before matching.
2. **Cost** -- per disparity ``d`` the absolute difference ``|L(x) - R(x - d)|`` truncated at
   ``255 >> cost_doublings`` and stretched by ``2**cost_doublings`` (uint8, so the averaging keeps
   fractional bits), **aggregated** with a Gaussian-weighted window: a binomial kernel built from
   OpenCV's bit-exact integer 3- and 5-tap Gaussian passes (weights sum to a power of two).
3. **Winner-takes-all** kept as a running minimum over disparity slices, so memory stays at a
   handful of images whatever the disparity range (no cost volume is stored).
4. **Certainty** -- ``cert = |SAD(d*) - mean_d SAD(d)|``, valid where ``cert / SAD(d*) >=
   certainty_threshold`` (0.30 in the paper), tested with integers.
5. **Left-right consistency** -- the right-referenced winners come from the same slices shifted
   by ``d`` (no second cost computation).
6. **Sub-pixel** -- parabola through the costs at ``d* - 1, d*, d* + 1``, rounded into the
   :mod:`perception.disparity` fixed-point format (int16, ``DPP`` = 16 per pixel).

The parameters use ROS ``stereo_image_proc`` names where one applies.
"""

from __future__ import annotations

import contextlib
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
from fractions import Fraction

import cv2
import numpy as np

from . import disparity as fmt
from .errors import InputError

#: Cost given to candidates whose match falls outside the right image (never the winner).
BORDER_COST = 255
#: Index read by the left-right check where the match falls outside the right image.
LR_BORDER = 255

__all__ = ["PRESETS", "StereoMatcher", "StereoParams", "compute_disparity", "prepare_pair", "preset"]


@dataclass(frozen=True)
class StereoParams:
    """Parameters of the Kostavelis matcher (frozen; validated on construction).

    Attributes
    ----------
    min_disparity : int
        Smallest disparity searched, pixels (>= 0).
    disparity_range : int
        Number of disparities searched: ``min_disparity .. min_disparity + disparity_range - 1``.
    correlation_window_size : int
        Side of the Gaussian-weighted aggregation window (odd, >= 3), in taps per axis.
    aggregation : str
        Integer Gaussian used for the window: ``"box"`` (three box passes, a quadratic
        B-spline; fastest) or ``"binomial"`` (OpenCV's bit-exact binomial 5- and 3-tap passes).
    certainty_threshold : float
        Minimum ``|SAD(d*) - mean SAD| / SAD(d*)`` for a pixel to be kept (paper: 0.30).
    lr_tolerance : int
        Largest left-right disagreement kept, in whole pixels; negative disables the check.
    log_gain : int
        Weight of the LoG response superimposed on the images (0 disables enhancement).
    prefilter_size : int
        Size of the Gaussian (3 or 5) the Laplacian is taken of.
    cost_doublings : int
        ``k``: the absolute difference is multiplied by ``2**k`` with uint8 saturation, which
        truncates it at ``255 >> k`` (bounded cost for occlusions and specular spots) and
        gives the uint8 aggregation ``k`` fractional bits. 0 = plain SAD.
    subpixel : bool
        Parabola refinement into fractional disparity steps; False gives whole pixels.
    speckle_size : int
        Connected regions of at most this many pixels that differ from their surroundings by
        more than ``speckle_range`` are removed (0 disables), as in ROS.
    speckle_range : int
        Largest disparity difference, pixels, inside one speckle region.
    cost : str
        ``"sad"`` (the paper: truncated absolute difference, window-averaged) or ``"census"``
        (Hamming distance of ``(2r+1)^2 - 1``-bit census codes summed over the window:
        insensitive to the gain and offset differences between two real cameras).
    census_radius : int
        ``r`` of the census window (1..3).
    scanline_paths : int
        0 (the paper: window aggregation only), 2 (vertical) or 4 (and horizontal) paths of
        semi-global aggregation over the window costs (Hirschmueller's recursion, integers).
    scanline_p1, scanline_p2 : int
        Penalties of that recursion for a disparity step of one pixel and of more.
    uniqueness_ratio : int
        Percent by which every disparity more than one pixel from the winner must cost more
        than the winner (0 disables). Used with ``cost="census"`` or scanline paths.

    ``cost="sad"`` with ``scanline_paths=0`` is the paper's matcher (the default, unchanged);
    anything else runs the cost-volume path :meth:`StereoMatcher._match_volume`. See
    :func:`preset` for the named configurations.
    """

    min_disparity: int = 0
    disparity_range: int = 64
    correlation_window_size: int = 9
    aggregation: str = "box"
    certainty_threshold: float = 0.30
    lr_tolerance: int = 1
    log_gain: int = 6
    prefilter_size: int = 3
    cost_doublings: int = 2
    subpixel: bool = True
    speckle_size: int = 100
    speckle_range: int = 4
    cost: str = "sad"
    census_radius: int = 2
    scanline_paths: int = 0
    scanline_p1: int = 60
    scanline_p2: int = 600
    uniqueness_ratio: int = 0

    def __post_init__(self) -> None:
        def need(cond: bool, name: str, msg: str) -> None:
            if not cond:
                raise InputError(f"StereoParams.{name}={getattr(self, name)!r}: {msg}")

        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", int) and not isinstance(value, (int, np.integer)):
                raise InputError(f"StereoParams.{f.name} must be an integer, got {value!r}")
            if isinstance(value, bool) and f.type not in ("bool", bool):
                raise InputError(f"StereoParams.{f.name} must be a number, got {value!r}")
        need(self.min_disparity >= 0, "min_disparity", "must be >= 0")
        need(self.disparity_range >= 2, "disparity_range", "must be >= 2")
        need(
            (self.min_disparity + self.disparity_range) * fmt.DPP <= np.iinfo(np.int16).max,
            "disparity_range", f"disparities above {fmt.MAX_DISPARITY_PX:.0f} px do not fit int16",
        )
        w = self.correlation_window_size
        need(w >= 3, "correlation_window_size", "must be >= 3")
        need(w % 2 == 1, "correlation_window_size", "must be odd")
        need(self.aggregation in AGGREGATIONS, "aggregation", f"must be one of {sorted(AGGREGATIONS)}")
        need(0.0 <= self.certainty_threshold <= 10.0, "certainty_threshold", "must be in [0, 10]")
        need(0 <= self.log_gain <= 8, "log_gain", "must be in 0..8")
        need(self.prefilter_size in (3, 5), "prefilter_size", "must be 3 or 5")
        need(0 <= self.cost_doublings <= 4, "cost_doublings", "must be in 0..4")
        need(self.disparity_range <= 256, "disparity_range", "must be <= 256")
        need(self.speckle_size >= 0, "speckle_size", "must be >= 0")
        need(self.speckle_range >= 0, "speckle_range", "must be >= 0")
        need(self.cost in ("sad", "census"), "cost", "must be 'sad' or 'census'")
        need(1 <= self.census_radius <= 3, "census_radius", "must be in 1..3")
        need(self.scanline_paths in (0, 2, 4), "scanline_paths", "must be 0, 2 or 4")
        need(0 <= self.scanline_p1 <= self.scanline_p2 <= 4000, "scanline_p1",
             "need 0 <= scanline_p1 <= scanline_p2 <= 4000")
        need(0 <= self.uniqueness_ratio <= 100, "uniqueness_ratio", "must be in 0..100")

    @property
    def cost_truncation(self) -> int:
        """Absolute difference (grey levels) above which the cost saturates."""
        return 255 >> self.cost_doublings

    @property
    def max_disparity(self) -> int:
        """Largest disparity searched, pixels."""
        return self.min_disparity + self.disparity_range - 1

    @property
    def uses_volume(self) -> bool:
        """True when the cost-volume path runs (census cost or scanline aggregation)."""
        return self.cost != "sad" or self.scanline_paths > 0

    @property
    def census_bits(self) -> int:
        return (2 * self.census_radius + 1) ** 2 - 1


#: Named configurations (``preset(name)``), for the robot's ``matcher`` key and the benchmarks.
#: ``kostavelis`` is the paper's matcher, the default the shipped classifier was trained on;
#: ``scanline`` is tuned on real KITTI road frames (census cost, four scanline paths,
#: uniqueness), where the paper's window-only SAD leaves the road surface half empty.
PRESETS: dict[str, dict] = {
    "kostavelis": {},
    "scanline": {
        "cost": "census", "census_radius": 2, "correlation_window_size": 5, "log_gain": 0,
        "scanline_paths": 4, "scanline_p1": 60, "scanline_p2": 600, "uniqueness_ratio": 10,
        "certainty_threshold": 0.0, "lr_tolerance": 1, "speckle_size": 100, "speckle_range": 4,
    },
}


def preset(name: str, **overrides) -> StereoParams:
    """The named configuration (see :data:`PRESETS`), with ``overrides`` applied."""
    if name not in PRESETS:
        raise InputError(f"unknown stereo preset {name!r}; expected one of {sorted(PRESETS)}")
    return StereoParams(**{**PRESETS[name], **overrides})


def _binomial_passes(window: int) -> list[int]:
    """OpenCV Gaussian kernel sizes (5 and 3, each exactly binomial) whose convolution is the
    binomial kernel with ``window`` taps: taps add as ``1 + sum(k - 1)``."""
    fives, rest = divmod(window - 1, 4)
    return [5] * fives + ([3] if rest else [])


def _box_passes(window: int) -> list[int]:
    """Three (or fewer) odd box sizes, as equal as possible, whose convolution has ``window``
    taps: a quadratic B-spline, the classic integer approximation of a Gaussian (for 9 taps
    ``[1, 3, 6, 8, 9, 8, 6, 3, 1] / 45``)."""
    half = (window - 1) // 2  # sum of box radii
    count = min(3, half)
    radii = [half // count + (1 if i < half % count else 0) for i in range(count)]
    return [-(2 * r + 1) for r in radii]  # negative = box pass


AGGREGATIONS = {"box": _box_passes, "binomial": _binomial_passes}


def _log_kernel(size: int) -> tuple[np.ndarray, int]:
    """Integer LoG kernel: the 4-neighbour Laplacian of the unnormalised binomial of ``size``
    taps, and that binomial's sum (16 for 3 taps, 256 for 5)."""
    b = np.array([1.0]) if size == 1 else np.array([1.0, 1.0])
    for _ in range(size - 2):
        b = np.convolve(b, [1.0, 1.0])
    g = np.outer(b, b)
    lap = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], np.float64)
    k = cv2.filter2D(np.pad(g, 1), -1, lap, borderType=cv2.BORDER_CONSTANT)
    return k.astype(np.float32), int(g.sum())


def prepare_pair(left: np.ndarray, right: np.ndarray, params: StereoParams) -> tuple[np.ndarray, np.ndarray]:
    """Validate a stereo pair and return it as two contiguous grey uint8 images."""
    out = []
    for name, img in (("left", left), ("right", right)):
        if not isinstance(img, np.ndarray):
            raise InputError(f"{name} image must be a numpy array, got {type(img).__name__}")
        if img.dtype != np.uint8:
            raise InputError(f"{name} image must be 8-bit (uint8), got {img.dtype}")
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.ndim == 3:
            if img.shape[2] == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            elif img.shape[2] == 4:
                img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
            else:
                raise InputError(f"{name} image has {img.shape[2]} channels; expected 1, 3 or 4")
        elif img.ndim != 2:
            raise InputError(f"{name} image must be 2-D grey or 3-D colour, got shape {img.shape}")
        out.append(np.ascontiguousarray(img))
    if out[0].shape != out[1].shape:
        raise InputError(f"left and right images differ in size: {out[0].shape} vs {out[1].shape}")
    rows, cols = out[0].shape
    if params.max_disparity >= cols:
        raise InputError(
            f"disparities up to {params.max_disparity} px do not fit an image {cols} px wide"
        )
    if rows < params.correlation_window_size or cols < params.correlation_window_size:
        raise InputError(f"image {cols}x{rows} is smaller than the correlation window")
    return out[0], out[1]


class _BandBuffers:
    """Scratch images for one row band (one set per worker thread)."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        u8 = np.uint8
        self.ad = np.empty(shape, u8)
        self.agg = [np.empty(shape, u8) for _ in range(2)]  # C(d-1), C(d), swapped each slice
        self.tmp = np.empty(shape, u8)
        self.tmp16 = [np.empty(shape, np.uint16) for _ in range(2)]
        self.ssum = np.empty(shape, np.uint16)  # sum over d of truncated, scaled |L - R|
        self.mask = [np.empty(shape, u8), np.empty(shape, u8)]
        self.mask_r = np.empty(shape, u8)


class StereoMatcher:
    """Reusable matcher: holds the parameters and scratch buffers for one image size.

    ``match(left, right)`` returns the fixed-point disparity of the left image (int16, ``DPP``
    per pixel, ``INVALID`` where rejected). Keep one instance per camera to reuse buffers.

    The image is matched in row bands (``band_rows`` rows each, plus the aggregation window's
    halo of replicated or neighbouring rows), so that a band's dozen scratch images stay in the
    CPU cache; ``threads`` > 1 matches bands in parallel (OpenCV and numpy release the GIL).
    Neither changes a single output bit: every band computes exactly the rows the whole image
    would.
    """

    def __init__(self, params: StereoParams | None = None, *, threads: int = 1,
                 band_rows: int | None = None) -> None:
        self.params = params or StereoParams()
        if not isinstance(threads, (int, np.integer)) or threads < 1:
            raise InputError(f"threads must be an integer >= 1, got {threads!r}")
        if band_rows is not None and (not isinstance(band_rows, (int, np.integer)) or band_rows < 1):
            raise InputError(f"band_rows must be an integer >= 1, got {band_rows!r}")
        self.threads = int(threads)
        self.band_rows = band_rows
        self._passes = AGGREGATIONS[self.params.aggregation](self.params.correlation_window_size)
        self._halo = (self.params.correlation_window_size - 1) // 2
        self._log_kernel, self._log_norm = _log_kernel(self.params.prefilter_size)
        self._shape: tuple[int, int] | None = None
        self._pool = None
        self._local = threading.local()
        self._tmp = None

    def close(self) -> None:
        """Stop the worker threads (also done when the matcher is garbage-collected)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order varies
        with contextlib.suppress(Exception):  # interpreter shutdown: modules may be gone
            self.close()

    # -- buffers ---------------------------------------------------------------------------
    def _ensure_buffers(self, shape: tuple[int, int]) -> None:
        if self._shape == shape:
            return
        rows, cols = shape
        idx_dtype = np.uint8  # disparity_range <= 256
        self._best = np.empty(shape, np.uint8)
        self._best_r = np.empty(shape, np.uint8)
        self._idx = np.empty(shape, idx_dtype)
        self._idx_r = np.empty(shape, idx_dtype)
        self._cm = np.empty(shape, np.uint8)
        self._cp = np.empty(shape, np.uint8)
        self._sum = np.empty(shape, np.uint16)  # aggregated sum over d (the mean's numerator)
        self._colsi = np.repeat(np.arange(cols, dtype=np.int16)[None, :], rows, axis=0)
        # Integer (CV_16SC2) remap table for the left-right check: x - d*, y.
        self._mapxy = np.empty((rows, cols, 2), np.int16)
        self._mapxy[..., 1] = np.arange(rows, dtype=np.int16)[:, None]
        self._bands = self._plan_bands(rows, cols)
        self._shape = shape

    def _plan_bands(self, rows: int, cols: int) -> list[tuple[int, int]]:
        if self.band_rows is not None:
            h = self.band_rows
        elif self.threads == 1:
            h = rows  # measured: one thread gains nothing from bands, only halo work
        else:
            # One band per thread: measured, more bands only add halo rows (matched twice)
            # and thread hand-offs. No thinner than four halos.
            h = max(4 * self._halo, 16, -(-rows // self.threads))
        h = max(1, min(h, rows))
        n = -(-rows // h)
        # equal bands (the last one no thinner than the others by more than a row)
        edges = [round(i * rows / n) for i in range(n + 1)]
        return [(edges[i], edges[i + 1]) for i in range(n) if edges[i + 1] > edges[i]]

    def _buffers(self, rows: int, cols: int) -> _BandBuffers:
        buf = getattr(self._local, "buf", None)
        if buf is None or buf.shape[0] < rows or buf.shape[1] != cols:
            buf = _BandBuffers((rows, cols))
            self._local.buf = buf
        return buf

    # -- stages ----------------------------------------------------------------------------
    def enhance(self, img: np.ndarray) -> np.ndarray:
        """Superimpose the Laplacian-of-Gaussian response on a grey uint8 image:
        ``I - gain / 16 * (L4 * G) * I`` saturated to uint8, with ``G`` the unnormalised
        integer binomial (sum 16 or 256) and ``L4`` the 4-neighbour Laplacian."""
        gain = self.params.log_gain
        if gain == 0:
            return img
        # One pass of the integer LoG kernel (exact: integer weights on uint8, every partial sum
        # below 2**24, so float32 accumulation cannot round), then the superposition with a
        # dyadic weight (gain / 16, or / 256 for the 5-tap prefilter), rounded half to even.
        # Both OpenCV calls are pinned against perception.stereo_reference by tests (the
        # superposition exhaustively over every uint8 x int16 input).
        lap = cv2.filter2D(img, cv2.CV_16S, self._log_kernel, borderType=cv2.BORDER_REPLICATE)
        return cv2.addWeighted(img.astype(np.int16), 1.0, lap, -gain / self._log_norm, 0.0,
                               dtype=cv2.CV_8U)

    def _aggregate(self, src: np.ndarray, dst: np.ndarray, tmp: np.ndarray | None = None) -> np.ndarray:
        """Binomial-weighted window sum (normalised) of ``src`` into ``dst`` (same dtype)."""
        passes = self._passes
        if tmp is None:
            if self._tmp is None or self._tmp.shape != src.shape or self._tmp.dtype != src.dtype:
                self._tmp = np.empty_like(src)
            tmp = self._tmp
        cur = src
        for i, k in enumerate(passes):
            # Alternate buffers so that the last pass lands in dst.
            out = dst if (len(passes) - i) % 2 == 1 else tmp
            if k < 0:
                cur = cv2.blur(cur, (-k, -k), dst=out, borderType=cv2.BORDER_REPLICATE)
            else:
                cur = cv2.GaussianBlur(cur, (k, k), 0, dst=out, borderType=cv2.BORDER_REPLICATE)
        return cur

    def match(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Fixed-point disparity of the left image (int16, DPP per pixel, INVALID = none)."""
        return self._run(left, right, False)[0]

    def match_with_confidence(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(disparity, confidence)``: the confidence image is the certainty ratio
        ``(mean_d C(d) - C(d*)) / C(d*)`` as uint8, ``min(255, floor(64 * ratio))`` (64 = a
        ratio of 1; the paper's threshold 0.30 is 19), 0 where the mean is not above the
        winner, for every pixel (also those the checks rejected), for fusion and display."""
        return self._run(left, right, True)

    def _run(self, left: np.ndarray, right: np.ndarray, want_conf: bool):
        p = self.params
        left, right = prepare_pair(left, right, p)
        rows, cols = left.shape
        if p.uses_volume:
            return self._match_volume(left, right, want_conf)
        self._ensure_buffers((rows, cols))
        le = self.enhance(left)
        re = self.enhance(right)
        dmax = p.min_disparity + p.disparity_range - 1
        # The right image is padded on the left so that R(x - d) is a plain view for every d.
        # No rows are padded: each aggregation pass replicates its *own* input's edge rows, so
        # a band at the image's top or bottom must end there too (padding once would differ).
        lpad = le
        rpad = cv2.copyMakeBorder(re, 0, 0, dmax, 0, cv2.BORDER_REPLICATE)
        for buf in (self._best, self._best_r, self._cm, self._cp):
            buf.fill(255)
        self._idx.fill(0)
        self._idx_r.fill(0)
        bands = self._bands
        if self.threads > 1 and len(bands) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="stereo-band")
            for f in [self._pool.submit(self._match_band, lpad, rpad, a, b) for a, b in bands]:
                f.result()
        else:
            for a, b in bands:
                self._match_band(lpad, rpad, a, b)
        disp = self._finish(self._idx, self._idx_r, self._best, self._cm, self._cp, self._sum,
                            rows, cols)
        conf = _confidence(self._sum, self._best, self._n_valid(cols)) if want_conf else None
        return disp, conf

    def _n_valid(self, cols: int) -> np.ndarray:
        """Candidates inside the right image per column, (1, cols) int32."""
        p = self.params
        return np.clip(np.arange(cols) - p.min_disparity + 1, 0, p.disparity_range)[None, :].astype(np.int32)

    def _match_band(self, lpad: np.ndarray, rpad: np.ndarray, a: int, b: int) -> None:
        """Winner search for output rows ``a:b``, from input rows ``a - halo : b + halo`` (cut
        at the image edges). Inside the image a halo as tall as the window's radius (the sum of
        the passes' radii) makes the band's rows exactly the whole image's."""
        p = self.params
        halo = self._halo
        rows, cols = lpad.shape
        top, bottom = max(0, a - halo), min(rows, b + halo)
        hb, hin = b - a, bottom - top
        buf = self._buffers(hin, cols)
        dmin, n = p.min_disparity, p.disparity_range
        dmax = dmin + n - 1
        sl = slice(0, hin)
        inner = slice(a - top, a - top + hb)
        le = lpad[top:bottom]
        re = rpad[top:bottom]
        ad, tmp, ssum = buf.ad[sl], buf.tmp[sl], buf.ssum[sl]
        agg_prev, agg_cur = buf.agg[0][sl], buf.agg[1][sl]
        mask_prev, mask_cur = buf.mask[0][:hb], buf.mask[1][:hb]
        mask_r = buf.mask_r[:hb]
        best, best_r = self._best[a:b], self._best_r[a:b]
        idx, idx_r = self._idx[a:b], self._idx_r[a:b]
        cm, cp = self._cm[a:b], self._cp[a:b]
        ssum.fill(0)
        mask_prev.fill(0)
        # |L - R| is stretched by 2^k with saturation (which truncates it at 255 >> k), so the
        # integer Gaussian passes keep k fractional bits.
        # |L - R| is stretched by 2^k with saturation (which truncates it at 255 >> k), so the
        # integer Gaussian passes keep k fractional bits. (Two saturating adds beat cv2.LUT.)
        doublings = p.cost_doublings
        for k in range(n):
            d = dmin + k
            cv2.absdiff(le, re[:, dmax - d: dmax - d + cols], dst=ad)
            for _ in range(doublings):
                cv2.add(ad, ad, dst=ad)
            # mean_d SAD(d) = Gauss * (sum_d |L - R_d|): summing raw differences here and
            # aggregating once afterwards saves a wide accumulator per slice. Left pixels
            # x < d have no partner in the right image at this disparity: they count for
            # nothing in the mean and can never win.
            if d > 0:
                ad[:, :d] = 0
                np.add(ssum, ad, out=ssum)
                ad[:, :d] = BORDER_COST
            else:
                np.add(ssum, ad, out=ssum)
            c = self._aggregate(ad, agg_cur, tmp)[inner]
            # Left-referenced running minimum (strict: ties keep the smaller disparity). The
            # winners' mask becomes "k where new winner, else 0" (min with k); as k only grows,
            # max(idx, mask) then writes k exactly at the new winners. (At k = 0 the mask is all
            # zero, which only loses the d*+1 cost of winners at d = 0, never used.)
            cv2.compare(c, best, cv2.CMP_LT, dst=mask_cur)
            cv2.min(c, best, dst=best)
            cv2.min(mask_cur, k, dst=mask_cur)
            cv2.max(idx, mask_cur, dst=idx)
            if k > 0:
                cv2.copyTo(agg_prev[inner], mask_cur, cm)   # cost at d*-1 for new winners
                cv2.copyTo(c, mask_prev, cp)                # cost at d*+1 for last slice's winners
            # Right-referenced: right pixel xr matches left pixel xr + d.
            w = cols - d
            if w > 0:
                cs, br, mr, ir = c[:, d:], best_r[:, :w], mask_r[:, :w], idx_r[:, :w]
                cv2.compare(cs, br, cv2.CMP_LT, dst=mr)
                cv2.min(cs, br, dst=br)
                cv2.min(mr, k, dst=mr)
                cv2.max(ir, mr, dst=ir)
            agg_prev, agg_cur = agg_cur, agg_prev
            mask_prev, mask_cur = mask_cur, mask_prev
        # sum_d SAD(d), aggregated like the costs
        t0, t1 = buf.tmp16[0][sl], buf.tmp16[1][sl]
        self._sum[a:b] = self._aggregate(ssum, t0, t1)[inner]

    def _finish(self, idx, idx_r, best, cm, cp, ssum, rows, cols) -> np.ndarray:
        """Certainty test, left-right check and sub-pixel refinement, in integer arithmetic."""
        p = self.params
        n, dmin = p.disparity_range, p.min_disparity
        # Certainty: (mean - c0) / c0 >= t  <=>  S * q >= (q + r) * n * c0 with t = r / q in
        # lowest terms and S = sum_d SAD(d) over the candidates inside the right image.
        t = Fraction(p.certainty_threshold).limit_denominator(1000)
        q, r = t.denominator, t.numerator
        # Both conditions are thresholds on S that depend only on c0 (uint8): one table gives
        # the smallest S that passes, ceil((q + r) * n * c0 / q) and n * c0 + 1 (cert > 0 -- a
        # blank wall, where every candidate costs the same, is never certain).
        c0s = np.arange(256, dtype=np.int64)
        need = np.maximum(-((-(q + r) * n * c0s) // q), n * c0s + 1)
        lut = np.minimum(need, 65535).astype(np.uint16)  # S <= 256 * 252 < 65535: never passes
        ok = cv2.compare(ssum, cv2.LUT(best, lut), cv2.CMP_GE)
        # Columns left of the full range see fewer candidates: redo them with their own count.
        edge = min(cols, dmin + n - 1)
        if edge > 0:
            n_valid = np.clip(np.arange(edge) - dmin + 1, 0, n)[None, :]
            c0e = best[:, :edge].astype(np.int32) * n_valid
            se = ssum[:, :edge].astype(np.int32)
            ok[:, :edge] = np.where(
                (se * q >= (q + r) * c0e) & (se > c0e) & (n_valid > 0), 255, 0,
            )
        # Left-right check: the right-referenced winner at x - d* must agree. Pixels whose
        # match falls outside the right image read the border value and fail.
        # Integer coordinates throughout: a CV_16SC2 table with INTER_NEAREST is a plain gather.
        xs = self._mapxy[..., 0]
        np.subtract(self._colsi, idx, out=xs, casting="unsafe")
        if dmin:
            xs -= dmin
        if p.lr_tolerance >= 0:
            back = cv2.remap(idx_r, self._mapxy, None, cv2.INTER_NEAREST,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=LR_BORDER)
            lr_ok = cv2.compare(cv2.absdiff(idx, back), p.lr_tolerance, cv2.CMP_LE)
            ok = cv2.bitwise_and(ok, lr_ok)
        else:
            ok = cv2.bitwise_and(ok, cv2.compare(xs, 0, cv2.CMP_GE))
        disp = (idx.astype(np.int16) + dmin) * fmt.DPP
        if p.subpixel:
            # Parabola through (d*-1, d*, d*+1): offset = (cm - cp) / (2 (cm + cp - 2 c0)), in
            # DPP steps; cv2.divide rounds to nearest (halves to even) and gives 0 where the
            # curvature is 0. It divides in floating point, but every quotient it can see here
            # (|num| <= 255 * DPP / 2, |den| <= 510) is checked against the integer rule in
            # tests/test_stereo_reference.py, exhaustively.
            c0 = best.astype(np.int16)
            cmi = cm.astype(np.int16)
            cpi = cp.astype(np.int16)
            den = cmi + cpi - 2 * c0
            num = (cmi - cpi) * (fmt.DPP // 2)
            off = cv2.divide(num, den)
            np.clip(off, -(fmt.DPP // 2), fmt.DPP // 2, out=off)
            # No neighbour on one side at the ends of the range: keep the whole pixel.
            off[(idx == 0) | (idx == n - 1)] = 0
            disp += off
        out = np.full((rows, cols), fmt.INVALID, fmt.DTYPE)
        cv2.copyTo(disp, ok, out)
        if p.speckle_size > 0:
            cv2.filterSpeckles(out, fmt.INVALID, p.speckle_size, p.speckle_range * fmt.DPP)
        return out


    # -- cost-volume path: census cost and scanline aggregation ----------------------------
    def _census(self, img: np.ndarray) -> np.ndarray:
        """Census codes (bit j = neighbour j darker than the centre; borders replicated):
        uint32, or uint64 for the 48 bits of radius 3."""
        r = self.params.census_radius
        pad = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REPLICATE)
        rows, cols = img.shape
        dt = np.uint32 if self.params.census_bits <= 32 else np.uint64
        code = np.zeros((rows, cols), dt)
        bit = 0
        lt = np.empty((rows, cols), np.uint8)
        for dy in range(2 * r + 1):
            for dx in range(2 * r + 1):
                if dy == r and dx == r:
                    continue
                cv2.compare(pad[dy: dy + rows, dx: dx + cols], img, cv2.CMP_LT, dst=lt)
                code |= (lt & 1).astype(dt) << dt(bit)
                bit += 1
        return code

    def _window_costs(self, left: np.ndarray, right: np.ndarray,
                      transposed: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Window costs C[y, k, x] (int16) of every candidate ``d = min_disparity + k``, and
        with ``transposed`` the same costs as C[x, k, y] (for the horizontal scanlines)."""
        p = self.params
        rows, cols = left.shape
        dmin, n = p.min_disparity, p.disparity_range
        dmax = dmin + n - 1
        vol = np.empty((rows, n, cols), np.int16)
        volt = np.empty((cols, n, rows), np.int16) if transposed else None
        w = p.correlation_window_size
        if p.cost == "census":
            cl = self._census(left)
            cr = np.pad(self._census(right), ((0, 0), (dmax, 0)), mode="edge")
            nbits = p.census_bits
            x = np.empty((rows, cols), cl.dtype)
            ham = np.empty((rows, cols), np.uint8)
            box = np.empty((rows, cols), np.int16)
            for k in range(n):
                d = dmin + k
                np.bitwise_xor(cl, cr[:, dmax - d: dmax - d + cols], out=x)
                np.bitwise_count(x, out=ham)
                if d > 0:
                    ham[:, :d] = nbits  # no partner in the right image: as unlike as can be
                # unnormalised integer window sum (no rounding): <= 48 * 49 < 32768
                cv2.boxFilter(ham, cv2.CV_16S, (w, w), dst=box, normalize=False,
                              borderType=cv2.BORDER_REPLICATE)
                vol[:, k, :] = box
                if volt is not None:
                    volt[:, k, :] = cv2.transpose(box)
        else:
            le, re = self.enhance(left), self.enhance(right)
            rpad = cv2.copyMakeBorder(re, 0, 0, dmax, 0, cv2.BORDER_REPLICATE)
            ad = np.empty((rows, cols), np.uint8)
            agg, tmp = np.empty_like(ad), np.empty_like(ad)
            for k in range(n):
                d = dmin + k
                cv2.absdiff(le, rpad[:, dmax - d: dmax - d + cols], dst=ad)
                for _ in range(p.cost_doublings):
                    cv2.add(ad, ad, dst=ad)
                if d > 0:
                    ad[:, :d] = BORDER_COST
                c = self._aggregate(ad, agg, tmp)
                vol[:, k, :] = c
                if volt is not None:
                    volt[:, k, :] = cv2.transpose(c)
        return vol, volt

    def _sweep(self, v: np.ndarray, reverse: bool, out: np.ndarray, cols: slice = slice(None)) -> None:
        """One direction of Hirschmueller's recursion along axis 0 of ``v`` (steps, n, m), for
        the lines ``cols`` of axis 2, added into ``out``:
        ``L(p, d) = C(p, d) + min(q(d), q(d+-1) + P1, P2)`` with ``q = L(p-r) - min_d L(p-r)``
        (the usual form with the minimum subtracted first; int16: every L stays below
        C_max + P2, the sum of four paths below 32768)."""
        p = self.params
        p1, p2 = int(p.scanline_p1), int(p.scanline_p2)
        steps, n, _ = v.shape
        m = len(range(*cols.indices(v.shape[2])))
        q = np.empty((n, m), np.int16)
        a = np.empty((n, m), np.int16)
        t = np.empty((n, m), np.int16)
        bufs = [np.empty((n, m), np.int16), np.empty((n, m), np.int16)]
        mn = np.empty((1, m), np.int16)
        order = range(steps - 1, -1, -1) if reverse else range(steps)
        prev = None
        for j, i in enumerate(order):
            c = v[i][:, cols]
            cur = bufs[j & 1]
            if prev is None:
                cur[...] = c
            else:
                np.minimum.reduce(prev, axis=0, out=mn[0])
                np.subtract(prev, mn, out=q)
                cv2.min(q, p2, dst=a)
                cv2.add(q, p1, dst=t)
                cv2.min(a[1:], t[:-1], dst=a[1:])
                cv2.min(a[:-1], t[1:], dst=a[:-1])
                cv2.add(a, c, dst=cur)
            o = out[i][:, cols]
            cv2.add(o, cur, dst=o)
            prev = cur

    def _scanlines(self, vol: np.ndarray, volt: np.ndarray | None) -> np.ndarray:
        """Sum over the scanline paths: vertical ones on ``vol[y]`` = (n, cols), horizontal ones
        on the transposed volume. With ``threads`` > 1 the lines are split between two workers
        (disjoint columns of the sums: no extra memory, equal work)."""
        sv = np.zeros(vol.shape, np.int16)
        sh = None if volt is None else np.zeros(volt.shape, np.int16)

        def part(k: int, parts: int) -> None:
            for v, o in ((vol, sv), (volt, sh)):
                if v is None:
                    continue
                m = v.shape[2]
                lines = slice(m * k // parts, m * (k + 1) // parts)
                for reverse in (False, True):
                    self._sweep(v, reverse, o, lines)

        if self.threads > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="stereo-band")
            f = self._pool.submit(part, 1, 2)
            part(0, 2)
            f.result()
        else:
            part(0, 1)
        if volt is not None:
            for k in range(vol.shape[1]):
                cv2.add(sv[:, k, :], cv2.transpose(sh[:, k, :]), dst=sv[:, k, :])
        return sv

    def _match_volume(self, left: np.ndarray, right: np.ndarray, want_conf: bool):
        p = self.params
        rows, cols = left.shape
        n, dmin = p.disparity_range, p.min_disparity
        vol, volt = self._window_costs(left, right, p.scanline_paths == 4)
        if p.scanline_paths:
            vol = self._scanlines(vol, volt)
            volt = None
        # winners along k (first of the smallest: ties keep the smaller disparity)
        idx = np.argmin(vol, axis=1).astype(np.uint8 if n <= 256 else np.int16)
        idx_i = idx.astype(np.intp)[:, None, :]
        best = np.take_along_axis(vol, idx_i, axis=1)[:, 0, :]
        # right-referenced winners: right pixel xr sees left pixel xr + d
        big = np.iinfo(np.int16).max
        best_r = np.full((rows, cols), big, np.int16)
        idx_r = np.zeros((rows, cols), np.uint8)
        zeros = np.zeros((rows, cols), np.uint8)
        mask = np.empty((rows, cols), np.uint8)
        for k in range(n):
            d = dmin + k
            w = cols - d
            if w <= 0:
                break
            cs, br, mr = vol[:, k, d:], best_r[:, :w], mask[:, :w]
            cv2.compare(cs, br, cv2.CMP_LT, dst=mr)
            cv2.min(cs, br, dst=br)
            cv2.add(zeros[:, :w], k, dst=idx_r[:, :w], mask=mr)
        ok = np.ones((rows, cols), bool)
        # uniqueness: every candidate more than one step from the winner costs u % more
        if p.uniqueness_ratio:
            second = np.full((rows, cols), big, np.int16)
            tmp = np.empty((rows, cols), np.int16)
            far = np.empty((rows, cols), np.uint8)
            for k in range(n):
                cv2.absdiff(idx, k, dst=far)
                cv2.compare(far, 1, cv2.CMP_GT, dst=far)
                cv2.min(second, vol[:, k, :], dst=tmp)
                cv2.copyTo(tmp, far, second)
            ok &= second.astype(np.int64) * 100 >= best.astype(np.int64) * (100 + p.uniqueness_ratio)
        # certainty against the mean over all candidates
        total = vol.sum(axis=1, dtype=np.int64)
        t = Fraction(p.certainty_threshold).limit_denominator(1000)
        q, r = t.denominator, t.numerator
        c0n = best.astype(np.int64) * n
        ok &= (total * q >= (q + r) * c0n) & (total > c0n)
        # left-right check (integer gather)
        xs = np.arange(cols)[None, :] - idx.astype(np.int64) - dmin
        inside = xs >= 0
        if p.lr_tolerance >= 0:
            back = np.take_along_axis(idx_r, np.clip(xs, 0, cols - 1), axis=1).astype(np.int64)
            back[~inside] = LR_BORDER
            ok &= np.abs(idx.astype(np.int64) - back) <= p.lr_tolerance
        else:
            ok &= inside
        disp = (idx.astype(np.int32) + dmin) * fmt.DPP
        if p.subpixel:
            k_i = idx.astype(np.intp)
            cm = np.take_along_axis(vol, np.clip(k_i - 1, 0, n - 1)[:, None, :], axis=1)[:, 0, :]
            cp = np.take_along_axis(vol, np.clip(k_i + 1, 0, n - 1)[:, None, :], axis=1)[:, 0, :]
            off = _div_round_half_even((cm.astype(np.int32) - cp) * (fmt.DPP // 2),
                                       cm.astype(np.int32) + cp - 2 * best.astype(np.int32))
            np.clip(off, -(fmt.DPP // 2), fmt.DPP // 2, out=off)
            off[(idx == 0) | (idx == n - 1)] = 0
            disp += off
        out = np.where(ok, disp, fmt.INVALID).astype(fmt.DTYPE)
        if p.speckle_size > 0:
            cv2.filterSpeckles(out, fmt.INVALID, p.speckle_size, p.speckle_range * fmt.DPP)
        conf = None
        if want_conf:
            conf = _confidence(total, best, np.full((1, cols), n, np.int64))
        return out, conf


def _div_round_half_even(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Integer ``num / den`` rounded half to even, 0 where ``den == 0`` (int32 arrays)."""
    num = np.asarray(num, np.int32)
    den = np.asarray(den, np.int32)
    neg = (num < 0) != (den < 0)
    a, d = np.abs(num), np.abs(den)
    safe = np.where(d == 0, 1, d)
    q, r = np.divmod(a, safe)
    q += (2 * r > safe) | ((2 * r == safe) & (q & 1 == 1))
    q = np.where(neg, -q, q)
    q[d == 0] = 0
    return q


def _confidence(total: np.ndarray, best: np.ndarray, n_valid: np.ndarray) -> np.ndarray:
    """Certainty ratio as uint8: ``min(255, floor(64 * (S - n c0) / (n c0)))``, 255 where
    ``c0 = 0`` and ``S > 0``, 0 where ``S <= n c0`` (S = summed cost over the candidates)."""
    S = total.astype(np.int64)
    c0n = best.astype(np.int64) * n_valid
    diff = S - c0n
    ratio = np.where(c0n > 0, (64 * np.maximum(diff, 0)) // np.maximum(c0n, 1), 255)
    ratio[diff <= 0] = 0
    return np.minimum(ratio, 255).astype(np.uint8)


def compute_disparity(left: np.ndarray, right: np.ndarray, params: StereoParams | None = None) -> np.ndarray:
    """One-shot convenience around :class:`StereoMatcher` (allocates buffers each call)."""
    return StereoMatcher(params).match(left, right)
