"""Row bands matched in worker *processes* (:class:`ProcessBands`), for ``StereoMatcher(...,
threads=N, processes=True)``.

Why processes: band threads do not scale, because every one of the ~1000 OpenCV calls per
match (5-70 us each) releases the GIL and must take it back, and the threads queue for it
(ARCHITECTURE.md, "Row bands and threads"). A worker process has its own interpreter: the
calling process matches the first band itself and ``N - 1`` spawned workers match the others,
each with its own :class:`~perception.stereo.matcher.StereoMatcher` on one OpenCV thread; each
process enhances only the rows its bands read, and filters the speckles of its own rows
(:func:`speckle_span`), so the serial part is two copies of the input pair and the pipe
round trips.

Shared memory: the input pair and the outputs (disparity, after the speckle filter, and for
the confidence image the winning cost and the aggregated sum) live in
``multiprocessing`` raw arrays made when the workers start (one set per image size); a pipe per
worker carries only its bands' ``(first_row, end_row)`` and the answer. Every band
computes exactly the rows the whole image would (the same band code as the threads), so the
output is bit for bit the one-thread output (tests).

Workers ignore SIGINT (Ctrl-C is the caller's to handle), exit when their pipe closes, and are
daemons, so they never outlive the caller; :meth:`ProcessBands.close` stops them. Starting them
takes ~0.5 s (a fresh interpreter imports numpy and OpenCV): the first match pays it.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import select
import signal
import struct
import threading
import time

import cv2
import numpy as np

from .. import disparity as fmt


def speckle_rows(disp: np.ndarray, a: int, b: int, size: int, max_diff: int) -> np.ndarray:
    """Rows ``a:b`` of ``cv2.filterSpeckles(disp, INVALID, size, max_diff)`` on the whole
    image, computed from rows ``a - size : b + size`` only (a new array; ``disp`` untouched).

    Exact: a region of at most ``size`` pixels spans at most ``size`` rows, so a small region
    that meets rows ``a:b`` lies inside the window whole and is found whole; a larger region
    either stays larger than ``size`` inside the window or reaches the window's cut edge --
    from row ``a`` to row ``a - size`` is ``size + 1`` pixels -- and is kept either way
    (regions are 4-connected, as in OpenCV). Tests compare it with the whole image's filter."""
    lo, hi = max(0, a - size), min(disp.shape[0], b + size)
    win = disp[lo:hi].copy()
    cv2.filterSpeckles(win, fmt.INVALID, size, max_diff)
    return win[a - lo: b - lo]


def speckle_span(disp: np.ndarray, a: int, b: int, size: int, max_diff: int,
                 margin: int = 16, out: np.ndarray | None = None) -> np.ndarray:
    """Rows ``a:b`` of ``cv2.filterSpeckles(disp, INVALID, size, max_diff)`` on the whole
    image, as :func:`speckle_rows`, from a window only ``margin`` rows taller on each cut side
    and a check of the regions the window cuts (a new array; ``disp`` untouched).

    The window's filter errs only by removing too much: a region larger than ``size`` whose
    part in the window is not. Such a part meets the window's edge row where it is joined to
    the row beyond; only those parts that reach the rows ``a:b`` matter (:func:`_edge_pieces`)
    and each is decided on its whole region (:func:`_restore_large`). Exact for any margin
    (tests against the whole-image filter); ``margin`` only trades window rows for checks.
    Into ``out`` (``b - a`` rows) when given; the window is a scratch kept per thread."""
    rows = disp.shape[0]
    m = min(margin, size)
    lo, hi = max(0, a - m), min(rows, b + m)
    win = getattr(_SPECKLE, "win", None)
    if win is None or win.shape[0] < hi - lo or win.shape[1:] != disp.shape[1:] \
            or win.dtype != disp.dtype:
        win = _SPECKLE.win = np.empty(disp.shape, disp.dtype)  # whole-image sized: no regrowth
        _SPECKLE.buf = np.empty((1, 16 * disp.size), np.uint8)
    win = win[: hi - lo]
    np.copyto(win, disp[lo:hi])
    _SPECKLE.buf = cv2.filterSpeckles(win, fmt.INVALID, size, max_diff, _SPECKLE.buf)[1]
    if m < size:
        for e, beyond in ((hi - 1, hi), (lo, lo - 1)):
            if 0 <= beyond < rows:
                seeds = _edge_pieces(disp, win, lo, e, beyond, a, b, size, max_diff)
                if seeds:
                    _restore_large(disp, win, lo, a, b, e, seeds, size, max_diff)
    if out is None:
        return win[a - lo: b - lo].copy()
    np.copyto(out, win[a - lo: b - lo])
    return out


#: ``cv2.filterSpeckles``' scratch (13 bytes a pixel in OpenCV 5; 16 for the whole image are
#: made) and the window, one per thread, kept: OpenCV grows the scratch only when it is short
_SPECKLE = threading.local()

#: the pipes' frames (raw bytes, not pickles: measured ~0.1 ms a message with the caches cold
#: after a match): a job ``(kind, want_conf, bands)`` then the bands' rows, an answer
#: ``(ok, len(error text), CPU s, started, ended)`` then the text
_JOB, _BAND, _ANSWER = struct.Struct("<iii"), struct.Struct("<ii"), struct.Struct("<iiddd")
_KINDS = {"match": 1, "speckle": 2}


def _read(fd: int, n: int) -> bytes:
    """Exactly ``n`` bytes from ``fd`` (EOFError when it closes first)."""
    buf = os.read(fd, n)
    while len(buf) < n:
        more = os.read(fd, n - len(buf))
        if not more:
            raise EOFError
        buf += more
    return buf


def _encode(job: tuple | None) -> bytes:
    """``("match", [(a, b), ...], want_conf)``, ``("speckle", a, b)`` or ``None`` (stop)."""
    if job is None:
        return _JOB.pack(0, 0, 0)
    if job[0] == "match":
        _, bands, want = job
    else:
        _, a, b = job
        bands, want = [(a, b)], False
    return _JOB.pack(_KINDS[job[0]], int(bool(want)), len(bands)) + b"".join(_BAND.pack(a, b) for a, b in bands)


def _decode_job(fd: int) -> tuple | None:
    kind, want, n = _JOB.unpack(_read(fd, _JOB.size))
    if kind == 0:
        return None
    raw = _read(fd, n * _BAND.size) if n else b""
    bands = [_BAND.unpack_from(raw, i * _BAND.size) for i in range(n)]
    return ("match", bands, bool(want)) if kind == 1 else ("speckle", *bands[0])


def _answer(fd: int, cpu: float = 0.0, t_in: float = 0.0, t_out: float = 0.0, error: str = "") -> None:
    text = error.encode()
    os.write(fd, _ANSWER.pack(0 if error else 1, len(text), cpu, t_in, t_out) + text)


def _read_answer(fd: int) -> tuple | str:
    """``(CPU s, started, ended)`` or the worker's error text."""
    ok, n, cpu, t_in, t_out = _ANSWER.unpack(_read(fd, _ANSWER.size))
    return (cpu, t_in, t_out) if ok else _read(fd, n).decode(errors="replace")


def _edge_pieces(disp, win, lo: int, e: int, beyond: int, a: int, b: int, size: int,
                 max_diff: int) -> list[int]:
    """Columns of the window's edge row ``e`` where a piece the window's filter removed is
    joined to the row ``beyond`` the window and reaches the rows ``a:b``, one per piece."""
    ra, rb = disp[e].astype(np.int32), disp[beyond].astype(np.int32)
    q = (win[e - lo] == fmt.INVALID) & (ra != fmt.INVALID) & (rb != fmt.INVALID)
    q &= np.abs(ra - rb) <= max_diff
    if not q.any():
        return []
    # A piece that reaches the rows a:b from e crosses every row between on pixels the window
    # removed (its first pixel in a:b is on the nearest such row, the path before it between):
    # pieces whose removed-pixel component there stops short cannot, and need no flood fill.
    y0, y1 = (b - 1, e + 1) if beyond > e else (e, a + 1)
    if y1 - y0 >= 2 and lo <= y0 and y1 <= lo + win.shape[0]:
        removed = (win[y0 - lo: y1 - lo] == fmt.INVALID) & (disp[y0:y1] != fmt.INVALID)
        n, lab = cv2.connectedComponents(removed.view(np.uint8), connectivity=4)
        reach = np.zeros(n, bool)
        reach[lab[0] if beyond > e else lab[-1]] = True
        reach[0] = False  # (the label of kept pixels)
        q &= reach[lab[-1] if beyond > e else lab[0]]
        if not q.any():
            return []
    # The fill runs on the rows between e and the nearest output row only: a path in the piece
    # from e into the rows a:b first meets that row with all of it before in those rows (the
    # piece lies in the window, on the rows up to e). (From e +- size + 1: 6x the rows filled.)
    t0, t1 = (b - 1, e + 1) if beyond > e else (e, a + 1)
    strip = disp[t0:t1].astype(np.int32)
    mask = np.zeros((t1 - t0 + 2, strip.shape[1] + 2), np.uint8)
    line, out = mask[e - t0 + 1, 1:-1], []
    for x in np.flatnonzero(q).tolist():
        if line[x]:
            continue
        _, _, _, (_, y, _, h) = cv2.floodFill(strip, mask, (x, e - t0), 0, max_diff, max_diff,
                                              4 | cv2.FLOODFILL_MASK_ONLY | (1 << 8))
        if t0 + y < b and t0 + y + h > a:  # reaches the rows a:b
            out.append(x)
    return out


def _restore_large(disp, win, lo: int, a: int, b: int, e: int, seeds: list[int], size: int,
                   max_diff: int) -> None:
    """For each seed ``(e, x)``: flood-fill its region in the whole image's rows ``e - size ..
    e + size``; more than ``size`` pixels there means a region too large to be a speckle (a
    part of at most ``size`` pixels that stops short of both ends is the whole region), and
    its pixels in rows ``a:b`` are restored into ``win`` (rows from ``lo``)."""
    t0, t1 = max(0, e - size), min(disp.shape[0], e + size + 1)
    strip = disp[t0:t1].astype(np.int32)
    for x in seeds:
        mask = np.zeros((t1 - t0 + 2, strip.shape[1] + 2), np.uint8)
        n = cv2.floodFill(strip, mask, (x, e - t0), 0, max_diff, max_diff,
                          4 | cv2.FLOODFILL_MASK_ONLY | (1 << 8))[0]
        if n > size:
            r0, r1 = max(a, t0), min(b, t1)
            sel = mask[1 + r0 - t0: 1 + r1 - t0, 1:-1]
            cv2.copyTo(disp[r0:r1], sel, win[r0 - lo: r1 - lo])


def _views(raw: dict, rows: int, cols: int, dmax: int) -> dict[str, np.ndarray]:
    """numpy views of the shared raw arrays."""
    b = {k: np.frombuffer(v, np.uint8) for k, v in raw.items()}
    return {
        "left": b["left"].reshape(rows, cols),  # the grey input pair
        "right": b["right"].reshape(rows, cols),
        "out": b["out"].view(np.int16).reshape(rows, cols),
        "out2": b["out2"].view(np.int16).reshape(rows, cols),  # after the speckle filter
        "best": b["best"].reshape(rows, cols),
        "sum": b["sum"].view(np.uint16).reshape(rows, cols),
    }


def _worker_main(conn, matcher_cls, params, raw: dict, shape: tuple[int, int], dmax: int,
                 cv_threads: int, spin_s: float = 0.0) -> None:
    """A worker's loop: ``("match", bands, want_conf)`` matches the bands into the shared
    outputs with a one-thread ``matcher_cls(params)`` (the caller's class, passed by
    reference: no import cycle); ``("speckle", a, b)`` filters rows ``a:b`` of the shared
    disparity into ``out2`` (:func:`speckle_span`). Each answer is the CPU seconds it took (or
    the error's text); ``None`` or a closed pipe ends the worker. After a match it polls up to
    ``spin_s`` for the next job (the speckle rows, sent when the caller's match ends) before
    it blocks: a sleeping worker costs the caller's send a wake-up and itself the delay."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cv2.setNumThreads(cv_threads)
    rows, cols = shape
    sh = _views(raw, rows, cols, dmax)
    m = matcher_cls(params)
    m._ensure_buffers(shape)
    fd = conn.fileno()
    ready = select.poll()
    ready.register(fd, select.POLLIN)
    le, rpad = np.empty((rows, cols), np.uint8), np.empty((rows, cols + dmax), np.uint8)
    while True:
        try:
            msg = _decode_job(fd)
        except (EOFError, OSError, struct.error):
            return
        if msg is None:
            return
        t_in = time.perf_counter()  # (CLOCK_MONOTONIC: the caller's clock too)
        try:
            t0 = time.thread_time()
            if msg[0] == "speckle":
                _, a, b = msg
                speckle_span(sh["out"], a, b, params.speckle_size, params.speckle_range * fmt.DPP,
                             out=sh["out2"][a:b])
            else:
                _, bands, want_conf = msg
                m._match_span(sh["left"], sh["right"], bands, sh["out"], le, rpad)
                for a, b in bands:
                    if want_conf:
                        sh["best"][a:b] = m._best[a:b]
                        sh["sum"][a:b] = m._sum[a:b]
            _answer(fd, time.thread_time() - t0, t_in, time.perf_counter())
            if msg[0] == "match":
                end = time.perf_counter() + spin_s
                while not ready.poll(0) and time.perf_counter() < end:
                    os.sched_yield()  # (a busy machine's other processes go first)
        except Exception as exc:  # pragma: no cover - reported to the caller, which raises
            _answer(fd, error=f"{type(exc).__name__}: {exc}")


class ProcessBands:
    """``workers`` spawned processes with shared images for one image size and parameter set."""

    def __init__(self, matcher_cls, params, workers: int, shape: tuple[int, int], dmax: int,
                 cv_threads: int) -> None:
        ctx = mp.get_context("spawn")  # no fork: the caller may hold threads and locks
        rows, cols = shape
        sizes = {"left": rows * cols, "right": rows * cols, "out": 2 * rows * cols,
                 "out2": 2 * rows * cols, "best": rows * cols, "sum": 2 * rows * cols}
        self.raw = {k: ctx.RawArray("B", n) for k, n in sizes.items()}
        self.arrays = _views(self.raw, rows, cols, dmax)
        self.shape, self.dmax = shape, dmax
        #: rows the calling process matches (a float, moved by :meth:`balance` after each match)
        self.caller_rows = shape[0] / (workers + 1)
        #: with one worker: the first row the worker filters (:meth:`balance_speckle`)
        self.speckle_at: float | None = None
        #: seconds the caller polls an answer before it blocks (:meth:`wait`)
        self.spin_s = 0.0003
        self.spun_s = 0.0  # CPU seconds spent polling in the last match (for CPU estimates)
        self.conns, self.procs, self._ready = [], [], []
        try:
            for _ in range(workers):
                mine, theirs = ctx.Pipe()
                p = ctx.Process(target=_worker_main, name="stereo-band", daemon=True,
                                args=(theirs, matcher_cls, params, self.raw, shape, dmax, cv_threads,
                                      self.spin_s))
                p.start()
                theirs.close()
                self.conns.append(mine)
                self._ready.append(select.poll())
                self._ready[-1].register(mine.fileno(), select.POLLIN)
                self.procs.append(p)
        except BaseException:
            self.close()
            raise

    def spans(self, least: int) -> list[tuple[int, int]]:
        """Row spans, the caller's first (``caller_rows`` rows, rounded), then the workers'
        (equal), each at least ``least`` rows. Any split gives the same output bits."""
        rows, n = self.shape[0], len(self.procs) + 1
        least = max(1, min(least, rows // n))
        last = getattr(self, "_last_b0", None)
        # moves of less than two rows are noise: keep the split (and the band views cached)
        b0 = last if last is not None and abs(self.caller_rows - last) < 2 else int(round(self.caller_rows))
        b0 = self._last_b0 = min(max(b0, least), rows - (n - 1) * least)
        edges = [0] + [b0 + round(i * (rows - b0) / (n - 1)) for i in range(n)]
        return [(edges[i], edges[i + 1]) for i in range(n)]

    def balance(self, caller_cpu: float, worker_cpu: list[float]) -> None:
        """Move rows between the caller and the workers so that their match times meet
        (``caller_cpu``: its CPU share before it first waits for them; ``worker_cpu``: theirs,
        to which the caller adds :meth:`start_delay`; the speckle filter has its own cut,
        :meth:`balance_speckle`), as bands differ in cost and the caller has its own overheads. Half
        a Newton step on a cost linear in rows (damped: CPU times are noisy), kept within
        half to one and a half of an equal share."""
        if not worker_cpu:
            return
        rows, n = self.shape[0], len(worker_cpu) + 1
        w = sum(worker_cpu) / len(worker_cpu)
        b0 = self.caller_rows
        per_row = (caller_cpu + w) / max(b0 + (rows - b0) / (n - 1), 1.0)
        if per_row <= 0:
            return
        # x rows from the caller to the workers: the caller -x rows, each worker +x / (n - 1)
        x = (caller_cpu - w) / (per_row * (1.0 + 1.0 / (n - 1)))
        share = rows / n
        self.caller_rows = min(max(b0 - 0.5 * x, 0.5 * share), 1.5 * share)

    def speckle_cut(self, b0: int) -> int:
        """The speckle filter's cut with one worker: the caller filters the rows above it, the
        worker the rest (both read every matched row, so any cut gives the same bits). Starts
        at the match's cut ``b0``; then follows the filter's CPU times (:meth:`balance_speckle`)."""
        if self.speckle_at is None:
            self.speckle_at = float(b0)
        return min(max(int(round(self.speckle_at)), 0), self.shape[0])

    def balance_speckle(self, caller_cpu: float, worker_cpu: float) -> None:
        """Move the speckle cut so that the two filters' CPU times meet: half a Newton step on
        a cost linear in rows, kept within a quarter and three quarters of the image. (The
        match's cut cannot do it: the caller's extra work before it waits is another cost.)"""
        rows = self.shape[0]
        per_row = (caller_cpu + worker_cpu) / rows
        if per_row <= 0 or self.speckle_at is None:
            return
        x = (caller_cpu - worker_cpu) / (2.0 * per_row)
        self.speckle_at = min(max(self.speckle_at - 0.5 * x, 0.25 * rows), 0.75 * rows)

    def start(self, jobs: list[tuple]) -> None:
        """Send each worker its job: ``("match", [(first_row, end_row), ...], want_conf)`` or
        ``("speckle", first_row, end_row)``."""
        if jobs and jobs[0][0] == "match":  # (the next wait's answers: their start times)
            self._sent_at = time.perf_counter()
            self.log = []
        self.__dict__.setdefault("log", []).append(("start", jobs[0][0] if jobs else "", time.perf_counter()))
        for conn, job in zip(self.conns, jobs, strict=True):
            try:
                os.write(conn.fileno(), _encode(job))
            except OSError as exc:
                raise RuntimeError(f"stereo band worker failed: the worker process ended ({exc})") from exc

    def start_delay(self) -> float:
        """How late (wall seconds) the workers started the last jobs after :meth:`start`: the
        median over the last 9 matches of the latest one, at most 0.15 ms. (A woken process
        starts some tens of microseconds late on idle cores, which the CPU times do not show;
        on a busy machine it is noise, hence the cap.)"""
        late = sorted(getattr(self, "_late", []))  # (not np.median: ~0.1 ms with cold caches)
        if not late:
            return 0.0
        mid = len(late) // 2
        return min(late[mid] if len(late) % 2 else 0.5 * (late[mid - 1] + late[mid]), 0.00015)

    def wait(self) -> list[float]:
        """Wait for every worker's answer; raise if one failed or died. Returns each worker's
        CPU seconds for its bands."""
        errors, cpu, started, spans, called = [], [], 0.0, [], time.perf_counter()
        for conn, ready in zip(self.conns, self._ready):
            # Poll a little before blocking: on idle cores an answer due within a fraction of
            # a millisecond comes sooner than the wake-up from a blocking read would (which
            # is also CPU time). Bounded, so that on a busy machine it yields soon.
            c0, end = time.thread_time(), time.perf_counter() + self.spin_s
            while not ready.poll(0) and time.perf_counter() < end:
                os.sched_yield()  # on a busy machine: the process we wait for may be queued here
            self.spun_s += time.thread_time() - c0
            try:
                answer = _read_answer(conn.fileno())
            except (EOFError, OSError, struct.error):
                answer = "the worker process ended"
            if isinstance(answer, tuple):
                cpu.append(answer[0])
                started = max(started, answer[1]) if cpu[1:] else answer[1]
                spans.append(answer[1:])
            else:
                errors.append(answer)
        if errors:
            raise RuntimeError(f"stereo band worker failed: {errors[0]}")
        #: the last match's events (wall clock): ("start", job, t) and ("wait", called, returned,
        #: [(worker started, worker answered), ...]) -- where the caller waited, for the bench
        self.__dict__.setdefault("log", []).append(("wait", called, time.perf_counter(), spans))
        sent = self.__dict__.pop("_sent_at", None)
        if sent is not None:
            late = self.__dict__.setdefault("_late", [])
            late.append(max(0.0, started - sent))
            del late[:-9]
        return cpu

    def close(self) -> None:
        for conn in self.conns:
            with contextlib.suppress(Exception):
                os.write(conn.fileno(), _encode(None))
            with contextlib.suppress(Exception):
                conn.close()
        for p in self.procs:
            p.join(timeout=2.0)
            if p.is_alive():  # pragma: no cover - a stuck worker
                p.terminate()
                p.join(timeout=1.0)
        self.conns, self.procs, self._ready = [], [], []
