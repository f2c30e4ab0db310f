"""The matcher (:class:`StereoMatcher`): input checks, enhancement, and the paper's SAD path
matched in row bands (winner search, certainty, left-right check, sub-pixel refinement).
The census / scanline path is in :mod:`.volume`."""

from __future__ import annotations

import contextlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from .. import disparity as fmt
from ..errors import InputError
from .finish import _FinishBuffers, _FinishStage
from .integer import _confidence
from .params import AGGREGATIONS, BORDER_COST, StereoParams
from .procs import ProcessBands, speckle_span
from .volume import _VolumePath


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
        self.kfill = np.empty(shape, u8)  # the current disparity index, everywhere


class StereoMatcher(_VolumePath, _FinishStage):
    """Reusable matcher: holds the parameters and scratch buffers for one image size.

    ``match(left, right)`` returns the fixed-point disparity of the left image (int16, ``DPP``
    per pixel, ``INVALID`` where rejected). Keep one instance per camera to reuse buffers.

    The image is matched in row bands (``band_rows`` rows each, plus the aggregation window's
    halo of replicated or neighbouring rows), so that a band's dozen scratch images stay in the
    CPU cache; ``threads`` > 1 matches bands in parallel (OpenCV and numpy release the GIL), and
    with ``processes=True`` in ``threads - 1`` worker processes beside the calling one (no GIL
    to share; :mod:`.procs`). None of these changes a single output bit: every band computes
    exactly the rows the whole image would.
    """

    def __init__(self, params: StereoParams | None = None, *, threads: int = 1,
                 band_rows: int | None = None, processes: bool = False) -> None:
        self.params = params or StereoParams()
        if not isinstance(threads, (int, np.integer)) or threads < 1:
            raise InputError(f"threads must be an integer >= 1, got {threads!r}")
        if band_rows is not None and (not isinstance(band_rows, (int, np.integer)) or band_rows < 1):
            raise InputError(f"band_rows must be an integer >= 1, got {band_rows!r}")
        self.threads = int(threads)
        self.band_rows = band_rows
        self.processes = bool(processes)
        self._procs = None
        self._span_bufs = None
        #: CPU seconds each worker process spent on its bands in the last match (processes=True)
        self.worker_cpu_s: list[float] = []
        #: the calling process's CPU seconds in the last match (processes=True): in all, and
        #: before it first waited for the workers (its match); and the rows it matched
        self.caller_cpu_s = self.caller_ahead_s = 0.0
        self.caller_rows = 0
        self._passes = AGGREGATIONS[self.params.aggregation](self.params.correlation_window_size)
        # the passes as (ksize, box?, output: 0 = dst, 1 = tmp), the last one into dst
        self._chain = [((abs(k), abs(k)), k < 0, (len(self._passes) - i + 1) % 2)
                       for i, k in enumerate(self._passes)]
        self._halo = (self.params.correlation_window_size - 1) // 2
        self._log_kernel, self._log_norm = _log_kernel(self.params.prefilter_size)
        self._shape: tuple[int, int] | None = None
        self._pool = None
        self._local = threading.local()
        self._slice_cache: dict = {}  # (band, buffers) -> per-disparity views (_slices)
        self._cache_lock = threading.Lock()
        self._tmp = None

    def close(self) -> None:
        """Stop the worker threads (also done when the matcher is garbage-collected)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._procs is not None:
            self._procs.close()
            self._procs = None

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
        # BORDER_COST times the number of disparities d > x: what the slices add to the raw
        # sum in the columns without a partner (<= 255 * 256, fits uint16)
        p = self.params
        dmax = p.min_disparity + p.disparity_range - 1
        beyond = np.clip(dmax - np.maximum(np.arange(cols), p.min_disparity - 1), 0, p.disparity_range)
        self._border_sum = (BORDER_COST * beyond)[None, :].astype(np.uint16)
        # Integer (CV_16SC2) remap table for the left-right check: x - d*, y.
        self._mapxy = np.empty((rows, cols, 2), np.int16)
        self._mapxy[..., 1] = np.arange(rows, dtype=np.int16)[:, None]
        self._bands = self._plan_bands(rows, cols)
        self._fin = _FinishBuffers(shape, self._certainty_table(), self._n_valid(cols),
                                   self.params.certainty_threshold)
        self._slice_cache.clear()  # its views are of the old buffers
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
            with self._cache_lock:  # (the views of the old buffers would keep them alive)
                self._slice_cache.clear()
        return buf

    # -- stages ----------------------------------------------------------------------------
    def enhance(self, img: np.ndarray, dst: np.ndarray | None = None) -> np.ndarray:
        """Superimpose the Laplacian-of-Gaussian response on a grey uint8 image:
        ``I - gain / 16 * (L4 * G) * I`` saturated to uint8, with ``G`` the unnormalised
        integer binomial (sum 16 or 256) and ``L4`` the 4-neighbour Laplacian. Into ``dst``
        (same shape) when given."""
        gain = self.params.log_gain
        if gain == 0:
            if dst is None:
                return img
            np.copyto(dst, img)
            return dst
        # One pass of the integer LoG kernel (exact: integer weights on uint8, every partial sum
        # below 2**24, so float32 accumulation cannot round), then the superposition with a
        # dyadic weight (gain / 16, or / 256 for the 5-tap prefilter), rounded half to even.
        # Both OpenCV calls are pinned against perception.stereo_reference by tests (the
        # superposition exhaustively over every uint8 x int16 input).
        # (The int16 temporaries are kept per thread: fresh ones came from new pages.)
        lap = cv2.filter2D(img, cv2.CV_16S, self._log_kernel,
                           dst=self._scratch("lap", img.shape, np.int16), borderType=cv2.BORDER_REPLICATE)
        i16 = self._scratch("i16", img.shape, np.int16)
        np.copyto(i16, img)
        return cv2.addWeighted(i16, 1.0, lap, -gain / self._log_norm, 0.0, dst=dst, dtype=cv2.CV_8U)

    def _scratch(self, name: str, shape: tuple[int, int], dtype) -> np.ndarray:
        """A kept scratch image of this thread (rows ``:shape[0]`` of one at least as tall;
        made as tall as the current image, so that a moving split does not grow it)."""
        key = "scratch_" + name
        buf = getattr(self._local, key, None)
        if buf is None or buf.shape[0] < shape[0] or buf.shape[1:] != shape[1:] or buf.dtype != dtype:
            tall = max(shape[0], self._shape[0] if self._shape and self._shape[1] == shape[1] else 0)
            buf = np.empty((tall, *shape[1:]), dtype)
            setattr(self._local, key, buf)
        return buf[: shape[0]]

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
        if self.processes and self.threads > 1 and len(self._bands) > 1:
            return self._run_processes(left, right, want_conf)
        pool = self._worker_pool()
        dmax = p.min_disparity + p.disparity_range - 1
        if pool is None:  # one thread: into the matcher's own images (their views are cached)
            out = np.empty((rows, cols), fmt.DTYPE)
            self._match_span(left, right, self._bands, out, *self._span_buffers(rows, cols, dmax))
            return self._whole_speckle(out, want_conf)
        lpad, rpad = self._span_buffers(rows, cols, dmax)
        le_job = pool.submit(self.enhance, left, lpad)  # the two enhancements in parallel too
        re = self.enhance(right)
        le_job.result()
        # The right image is padded on the left so that R(x - d) is a plain view for every d.
        # No rows are padded: each aggregation pass replicates its *own* input's edge rows, so
        # a band at the image's top or bottom must end there too (padding once would differ).
        cv2.copyMakeBorder(re, 0, 0, dmax, 0, cv2.BORDER_REPLICATE, dst=rpad)
        out = np.empty((rows, cols), fmt.DTYPE)
        # Each band is finished (certainty, left-right, sub-pixel) by the worker that matched
        # it: the left-right check reads only its own rows of the right-referenced winners.
        for f in [pool.submit(self._band_job, lpad, rpad, a, b, out) for a, b in self._bands]:
            f.result()
        return self._whole_speckle(out, want_conf)

    def _whole_speckle(self, out: np.ndarray, want_conf: bool):
        p = self.params
        if p.speckle_size > 0:  # connected regions across bands: once, on the whole image
            cv2.filterSpeckles(out, fmt.INVALID, p.speckle_size, p.speckle_range * fmt.DPP)
        conf = _confidence(self._sum, self._best, self._n_valid(out.shape[1])) if want_conf else None
        return out, conf

    def _span_buffers(self, rows: int, cols: int, dmax: int) -> tuple[np.ndarray, np.ndarray]:
        """The enhanced left image and the padded right one, whole-image shaped, kept."""
        if self._span_bufs is None or self._span_bufs[0].shape != (rows, cols):
            self._span_bufs = (np.empty((rows, cols), np.uint8), np.empty((rows, cols + dmax), np.uint8))
        return self._span_bufs

    def _run_processes(self, left: np.ndarray, right: np.ndarray, want_conf: bool):
        """The banded match with the first span of rows here and the others in worker
        processes. Without ``band_rows`` each process matches one span and the caller's share
        follows the CPU times (:meth:`ProcessBands.balance`); with it, contiguous groups of
        the planned bands, fixed."""
        p = self.params
        rows, cols = left.shape
        dmax = p.min_disparity + p.disparity_range - 1
        nb = len(self._bands)
        cuts = [round(i * nb / min(self.threads, nb)) for i in range(min(self.threads, nb) + 1)]
        groups = [self._bands[cuts[i]:cuts[i + 1]] for i in range(len(cuts) - 1)]
        procs = self._procs
        if procs is None or procs.shape != (rows, cols) or len(procs.procs) != len(groups) - 1:
            if procs is not None:
                procs.close()
            procs = self._procs = ProcessBands(StereoMatcher, p, len(groups) - 1, (rows, cols),
                                               dmax, cv2.getNumThreads())
        adaptive = self.band_rows is None
        if adaptive:
            groups = [[s] for s in procs.spans(max(4 * self._halo, 16))]
        c0 = time.thread_time()
        sh = procs.arrays
        procs.spun_s = 0.0
        b0 = groups[0][-1][1]
        # only the rows the workers read (their halo and the LoG kernel's reach): this process
        # matches from its own arrays
        lo = max(0, b0 - self._halo - self._log_kernel.shape[0] // 2)
        np.copyto(sh["left"][lo:], left[lo:])
        np.copyto(sh["right"][lo:], right[lo:])
        out = np.empty((rows, cols), fmt.DTYPE)
        try:
            procs.start([("match", g, want_conf) for g in groups[1:]])
            self._match_span(left, right, groups[0], sh["out"], *self._span_buffers(rows, cols, dmax))
            speckle = p.speckle_size > 0
            # One worker: its speckle rows read only its own rows and this process's, matched
            # now, so the job is queued behind its match and it goes on without a round trip.
            # (With more workers a window may reach a neighbour worker's rows still matching.)
            # The speckle cut has its own balance (the filter's cost per row differs).
            queue = len(groups) == 2
            cuts = [g[0][0] for g in groups[1:]]
            if speckle and queue:
                cuts = [procs.speckle_cut(b0) if adaptive else b0]
                procs.start([("speckle", cuts[0], rows)])
            self.caller_ahead_s = time.thread_time() - c0  # its share beside the workers
            self.worker_cpu_s = match_cpu = procs.wait()
            if speckle:  # in bands too (exact, see speckle_span), from the shared rows
                if not queue:
                    procs.start([("speckle", a, b) for a, b in zip(cuts, cuts[1:] + [rows])])
                s0 = time.thread_time()
                speckle_span(sh["out"], 0, cuts[0], p.speckle_size, p.speckle_range * fmt.DPP,
                             out=out[:cuts[0]])
                caller_speckle = time.thread_time() - s0
                worker_speckle = procs.wait()
                if queue and adaptive:
                    procs.balance_speckle(caller_speckle, worker_speckle[0])
                self.worker_cpu_s = [x + y for x, y in zip(self.worker_cpu_s, worker_speckle)]
                out[cuts[0]:] = sh["out2"][cuts[0]:]
            else:
                out[:] = sh["out"]
        except BaseException:  # Ctrl-C or a failed worker: its answers may still come; restart
            procs.close()
            self._procs = None
            raise
        if want_conf:
            self._best[b0:] = sh["best"][b0:]
            self._sum[b0:] = sh["sum"][b0:]
        self.caller_cpu_s = time.thread_time() - c0
        self.caller_rows = b0
        if adaptive:  # the match beside the workers' match (the filter has its own cut)
            procs.balance(self.caller_ahead_s, [w + procs.start_delay() for w in match_cpu])
        if not want_conf:
            return out, None
        return out, _confidence(self._sum, self._best, self._n_valid(cols))

    def _match_span(self, left: np.ndarray, right: np.ndarray, bands: list[tuple[int, int]],
                    out: np.ndarray, le: np.ndarray, rpad: np.ndarray) -> None:
        """Match ``bands`` (contiguous) into ``out``, enhancing only the rows they read into
        ``le`` and ``rpad`` (whole-image shaped; the right one padded on the left by the
        largest disparity). Exact: the LoG kernel reaches ``r`` rows, so rows ``top:bottom`` of
        the enhancement of rows ``top - r : bottom + r`` are the whole image's (at the image's
        edges the window's edge is the image's, replicated the same way)."""
        rows = left.shape[0]
        dmax = rpad.shape[1] - left.shape[1]
        top = max(0, bands[0][0] - self._halo)
        bottom = min(rows, bands[-1][1] + self._halo)
        r = self._log_kernel.shape[0] // 2
        lo, hi = max(0, top - r), min(rows, bottom + r)
        if (lo, hi) == (top, bottom):  # the whole image: straight into le
            self.enhance(left[lo:hi], le[top:bottom])
        else:  # (through a kept scratch: fresh images came from new pages)
            enh = self._scratch("enh", (hi - lo, left.shape[1]), np.uint8)
            le[top:bottom] = self.enhance(left[lo:hi], enh)[top - lo: bottom - lo]
        enh = self._scratch("enh", (hi - lo, left.shape[1]), np.uint8)
        cv2.copyMakeBorder(self.enhance(right[lo:hi], enh)[top - lo: bottom - lo], 0, 0, dmax, 0,
                           cv2.BORDER_REPLICATE, dst=rpad[top:bottom])
        for a, b in bands:
            self._band_job(le, rpad, a, b, out)

    def _worker_pool(self) -> ThreadPoolExecutor | None:
        if self.threads == 1 or len(self._bands) < 2:
            return None
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="stereo-band")
        return self._pool

    def _band_job(self, lpad: np.ndarray, rpad: np.ndarray, a: int, b: int, out: np.ndarray) -> None:
        for buf in (self._best, self._best_r, self._cm, self._cp):
            buf[a:b].fill(255)
        self._idx[a:b].fill(0)
        self._idx_r[a:b].fill(0)
        self._match_band(lpad, rpad, a, b)
        self._finish(a, b, out[a:b])

    def _n_valid(self, cols: int) -> np.ndarray:
        """Candidates inside the right image per column, (1, cols) int32."""
        p = self.params
        return np.clip(np.arange(cols) - p.min_disparity + 1, 0, p.disparity_range)[None, :].astype(np.int32)

    def _match_band(self, lpad: np.ndarray, rpad: np.ndarray, a: int, b: int) -> None:
        """Winner search for output rows ``a:b``, from input rows ``a - halo : b + halo`` (cut
        at the image edges). Inside the image a halo as tall as the window's radius (the sum of
        the passes' radii) makes the band's rows exactly the whole image's."""
        p = self.params
        buf, le, top, slices = self._slices(lpad, rpad, a, b)
        hb, sl = b - a, slice(0, le.shape[0])
        inner = slice(a - top, a - top + hb)
        ad, ssum, kfill = buf.ad[sl], buf.ssum[sl], buf.kfill[:hb]
        best, idx = self._best[a:b], self._idx[a:b]  # (the right-referenced ones: in the views)
        cm, cp = self._cm[a:b], self._cp[a:b]
        ssum.fill(0)
        slices[0][8].fill(0)  # the first slice's "last winners" mask
        # |L - R| is stretched by 2^k with saturation (which truncates it at 255 >> k), so the
        # integer Gaussian passes keep k fractional bits. (Two saturating adds beat cv2.LUT.)
        # The OpenCV functions are bound to locals: the loop makes ~17 calls per disparity, and
        # their fixed cost (~1 us each) is what every process of a row split pays again.
        doublings = p.cost_doublings
        absdiff, add, blur, gauss, compare, vmin, copy_to, npadd = (
            cv2.absdiff, cv2.add, cv2.blur, cv2.GaussianBlur, cv2.compare, cv2.min, cv2.copyTo, np.add)
        anchor, repl, lt = (-1, -1), cv2.BORDER_REPLICATE, cv2.CMP_LT
        for k, rv, adb, border, passes, c, cprev, mcur, mprev, right in slices:
            absdiff(le, rv, ad)  # (positional arguments: keywords cost ~0.15 us a call)
            if adb is not None:  # left pixels x < d: no partner, BORDER_COST
                adb.fill(BORDER_COST)
            for _ in range(doublings):
                add(ad, ad, ad)
            # mean_d SAD(d) = Gauss * (sum_d |L - R_d|): summing raw differences here and
            # aggregating once afterwards saves a wide accumulator per slice. The BORDER_COST
            # columns (which count for nothing in the mean) are taken off once, at the end.
            npadd(ssum, ad, out=ssum)
            if border is not None:
                border.fill(BORDER_COST)
            for src, ks, dst, box in passes:  # self._aggregate inlined, on the rows each needs
                if box:
                    blur(src, ks, dst, anchor, repl)
                else:
                    gauss(src, ks, 0, dst, 0, repl)
            # Left-referenced running minimum (strict: ties keep the smaller disparity): the
            # new winners' mask writes k into the index and, one slice later, C(d*+1).
            kfill.fill(k)
            compare(c, best, lt, mcur)
            vmin(c, best, best)
            copy_to(kfill, mcur, idx)
            if cprev is not None:
                copy_to(cprev, mcur, cm)   # cost at d*-1 for new winners
                copy_to(c, mprev, cp)      # cost at d*+1 for last slice's winners
            if right is not None:  # right-referenced: right pixel xr matches left xr + d
                cs, br, mr, ir, kf = right
                compare(cs, br, lt, mr)
                vmin(cs, br, br)
                copy_to(kf, mr, ir)
        # sum_d SAD(d), aggregated like the costs
        edge = min(ad.shape[1], p.min_disparity + p.disparity_range - 1)
        if edge > 0:
            np.subtract(ssum[:, :edge], self._border_sum[:, :edge], out=ssum[:, :edge])
        t0, t1 = buf.tmp16[0][sl], buf.tmp16[1][sl]
        self._sum[a:b] = self._aggregate(ssum, t0, t1)[inner]

    def _pass_rows(self, hin: int, inner: slice, top_edge: bool, bottom_edge: bool) -> list[tuple[int, int]]:
        """Rows ``(start, stop)`` of a band of ``hin`` input rows that each aggregation pass
        computes. At the image's edges all of them (each pass replicates its own input's edge
        row there). At a cut, pass ``i`` needs its output exact only on ``inner`` widened by the
        later passes' radii, so it runs on those rows and its own radius more, whose input
        the pass before made exact: the halo's rows are no longer filtered by passes whose
        result there nobody reads (exact; 5 of the 12 halo row passes a cut side with 5, 3, 3:
        ~0.2 M pixel passes a process at 640x400/64)."""
        radii = [(abs(k) - 1) // 2 for k in self._passes]
        out, after = [], sum(radii)
        for r in radii:
            after -= r  # the radii of the passes after this one
            s0 = 0 if top_edge else max(0, inner.start - after - r)
            s1 = hin if bottom_edge else min(hin, inner.stop + after + r)
            out.append((s0, s1))
        return out

    def _slices(self, lpad: np.ndarray, rpad: np.ndarray, a: int, b: int):
        """``(buffers, left rows, first input row, per-disparity views)`` for the winner search
        of rows ``a:b``: per disparity ``(k, right view, border columns of |L - R| or None,
        aggregation border or None, the passes as (input, ksize, output, box?), C(d) rows,
        C(d-1) rows or None, new-winner mask, last winners' mask, right-referenced views or
        None)``. Cached while
        the same buffers come back (the matcher's own, across matches): building the ~15
        views per disparity costs ~2 us each time."""
        halo, rows, cols = self._halo, lpad.shape[0], lpad.shape[1]
        top, bottom = max(0, a - halo), min(rows, b + halo)
        hb, hin = b - a, bottom - top
        buf = self._buffers(hin, cols)
        key = (a, b, id(lpad), id(rpad), id(buf))
        hit = self._slice_cache.get(key)
        if hit is not None and hit[0] is lpad and hit[1] is rpad:
            return hit[2]
        p = self.params
        dmin, n = p.min_disparity, p.disparity_range
        dmax = dmin + n - 1
        sl, inner = slice(0, hin), slice(a - top, a - top + hb)
        re = rpad[top:bottom]
        ad, tmp = buf.ad[sl], buf.tmp[sl]
        best_r, idx_r = self._best_r[a:b], self._idx_r[a:b]
        mask_r, kfill = buf.mask_r[:hb], buf.kfill[:hb]
        spans = self._pass_rows(hin, inner, top == 0, bottom == rows)
        views = []
        for k in range(n):
            d, cur = dmin + k, 1 - k % 2  # the two aggregation buffers and masks alternate
            agg_cur, agg_prev = buf.agg[cur][sl], buf.agg[1 - cur][sl]
            # Left of d - 1 - halo every pass's input is BORDER_COST (no window reaches x >= d),
            # so the passes skip those columns -- the edge they replicate at xb is that same
            # value -- and the cost there is BORDER_COST: the columns this buffer's last use
            # (two slices ago) computed are set to it, the ones further left already are.
            # xb is a multiple of 32: passes on unaligned rows were measured 13 % slower.
            xb = max(0, d - 1 - halo) & ~31
            xb_last = 0 if k < 2 else max(0, d - 3 - halo) & ~31
            c, w = agg_cur[inner], cols - d
            right = (c[:, d:], best_r[:, :w], mask_r[:, :w], idx_r[:, :w], kfill[:, :w]) if w > 0 else None
            outs, src, passes = (agg_cur, tmp), ad, []
            for (ks, box, which), (s0, s1) in zip(self._chain, spans):
                passes.append((src[s0:s1, xb:], ks, outs[which][s0:s1, xb:], box))
                src = outs[which]
            views.append((k, re[:, dmax - d: dmax - d + cols], ad[:, :d] if d > 0 else None,
                          agg_cur[:, xb_last:xb] if xb > xb_last else None, tuple(passes),
                          c, agg_prev[inner] if k > 0 else None,
                          buf.mask[cur][:hb], buf.mask[1 - cur][:hb], right))
        out = (buf, lpad[top:bottom], top, views)
        # Kept for many bands: the processes' split moves by a few rows every other match or
        # so (rebuilding the views cost ~0.2 ms each time); the oldest entry goes first.
        with self._cache_lock:
            while len(self._slice_cache) >= 64:
                del self._slice_cache[next(iter(self._slice_cache))]
            self._slice_cache[key] = (lpad, rpad, out)
        return out

def compute_disparity(left: np.ndarray, right: np.ndarray, params: StereoParams | None = None) -> np.ndarray:
    """One-shot convenience around :class:`StereoMatcher` (allocates buffers each call)."""
    return StereoMatcher(params).match(left, right)
