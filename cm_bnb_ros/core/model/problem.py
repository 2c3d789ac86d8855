"""A solver problem: one window of events, undistorted into bearings, plus its camera.

Also the one rule for subsampling a window's events (:func:`subsample_indices`, one compiled
call), used by the window cutter's cap, :meth:`Problem.from_events` and the BnB's multistart
heuristic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import InputError

__all__ = ["Problem", "subsample_indices"]


#: SplitMix64's constants (Steele, Lea & Flood 2014), the generator of :func:`subsample_indices`.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_MASK64 = (1 << 64) - 1


def subsample_indices(n: int, k: int, seed) -> np.ndarray:
    """Indices of a uniform random subset of ``k`` of ``n`` events, in increasing order.

    The rule (one compiled call, :func:`_floyd_subset`): Floyd's algorithm --
    for ``j`` from ``n - k`` to ``n - 1``, draw ``r`` uniformly in ``[0, j]`` and take
    ``r``, or ``j`` where ``r`` is taken already -- gives every ``k``-subset the same
    probability. The
    draws come from SplitMix64 seeded with ``seed`` (mod 2**64), each made uniform in
    ``[0, j]`` without bias by Lemire's multiply-and-reject on its upper 32 bits. The same
    ``(n, k, seed)`` always gives the same indices, on every machine (numba's integer
    arithmetic is exact). With ``k >= n`` every index is kept (``arange(n)``, no draws).

    (Until 2026-12-25 the subset was ``numpy.random.default_rng(seed).choice(n, k,
    replace=False)``, sorted: 75-100 us per 10 ms window of 13k-71k events, a tenth of
    the node's main thread at a 4x replay; this rule takes ~20 us.)

    Args:
        n: number of events (0 <= n < 2**32).
        k: events to keep (>= 1).
        seed: an int (taken mod 2**64).

    Returns:
        int64 (min(n, k),) sorted, distinct indices into ``range(n)``.

    Raises:
        InputError: ``n`` or ``k`` is not an integer, ``n`` outside ``[0, 2**32)``,
            ``k < 1``, or ``seed`` not an integer.
    """
    for name, v, lo in (("n", n, 0), ("k", k, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise InputError(f"subsample_indices: {name} must be an integer >= {lo}; got {v!r}")
    if n >= 1 << 32:
        raise InputError(f"subsample_indices: n must be below 2**32; got {n}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InputError(f"subsample_indices: seed must be an integer; got {seed!r}")
    n, k = int(n), int(k)
    if k >= n:
        return np.arange(n, dtype=np.int64)
    out = np.empty(k + 1, np.int64)  # one slot more: the sorted scan's last store
    _floyd_subset(n, k, np.uint64(int(seed) & _MASK64), np.zeros(n, np.uint8), out)
    return out[:k]


@kernel
def _splitmix(state):
    """SplitMix64's next ``(state, output)`` (uint64)."""
    state += _GOLDEN
    z = state
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return state, z ^ (z >> np.uint64(31))


@kernel
def _floyd_subset(n, k, seed, taken, out):
    """Floyd's ``k``-of-``n`` subset into ``out[:k]`` (int64 (k + 1,)), in increasing
    order, from SplitMix64 at ``seed`` (uint64); ``taken``: uint8 (n,) zeros, on return
    the subset's indicator.

    The draws mark ``taken``; a scan of it then writes the indices in order (~3x faster
    than sorting them, 3000 of ~13k): every index is stored at the next slot and the slot
    advances only where ``taken`` is set, without a branch (the marks are random, a
    branch on them would be mispredicted at every other one), so the slot after the last
    index is written too: ``out`` has one more."""
    state = seed
    for m in range(k):
        j = n - k + m
        bound = np.uint64(j + 1)
        # Lemire: r = floor(x * bound / 2**32) for a uniform 32-bit x, rejecting the low
        # words below 2**32 mod bound (which would favour some r)
        state, z = _splitmix(state)
        prod = (z >> np.uint64(32)) * bound
        if (prod & np.uint64(0xFFFFFFFF)) < bound:
            floor = (np.uint64(0x100000000) - bound) % bound
            while (prod & np.uint64(0xFFFFFFFF)) < floor:
                state, z = _splitmix(state)
                prod = (z >> np.uint64(32)) * bound
        r = np.int64(prod >> np.uint64(32))
        if taken[r]:
            r = j
        taken[r] = 1
    j = 0
    for i in range(n):
        out[j] = i
        j += taken[i]


@kernel
def _integer_events(t, x, y, table, t0, has_t0, middle, bearings, t_out):
    """One pass over integer pixel events: validate, gather their bearings from ``table``
    (float64 (H, W, 3)) into ``bearings`` (N, 3) and their times relative to the reference
    into ``t_out`` (N,), with the arithmetic of :meth:`Problem.from_events`' numpy path.
    Returns ``(True, offset)`` (seconds from the window start to the reference time), or
    ``(False, 0.0)`` when any event is bad (non-finite t, a pixel outside the image, a time
    before ``t0``; the outputs are then unusable: the caller reports it)."""
    height, width = table.shape[0], table.shape[1]
    n = t.shape[0]
    t_min = math.inf
    t_max = -math.inf
    for i in range(n):
        ti = t[i]
        if not math.isfinite(ti) or x[i] < 0 or x[i] > width - 1 or y[i] < 0 or y[i] > height - 1:
            return False, 0.0
        t_min = min(t_min, ti)
        t_max = max(t_max, ti)
    start = t0 if has_t0 else t_min
    if t_min < start:
        return False, 0.0
    offset = 0.5 * (t_max - start) if middle else 0.0
    for i in range(n):
        row = table[y[i], x[i]]
        bearings[i, 0] = row[0]
        bearings[i, 1] = row[1]
        bearings[i, 2] = row[2]
        t_out[i] = (t[i] - start) - offset
    return True, offset


@dataclass(frozen=True, eq=False)
class Problem:
    """Events of one window, ready for the solver.

    Attributes:
        camera: the camera model (the warped image has its ``width x height`` grid).
        bearings: float64 (N, 3), C-contiguous unit bearings of the undistorted events.
        t: float64 (N,), C-contiguous, seconds since the reference time: the window start
            by default (t >= 0), or the window's middle with ``t_ref="middle"``.
        n_total: events in the window before any subsampling.
        t_offset: seconds from the window start to the reference time (0 or half the span).

    Raises:
        InputError: arrays of another dtype, shape or layout than these (the kernels take
            them as they are), non-finite values, ``n_total`` below N, or a camera that is
            not a :class:`~cm_bnb_ros.core.model.camera.CameraModel`.
    """

    camera: CameraModel
    bearings: np.ndarray
    t: np.ndarray
    n_total: int
    t_offset: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraModel):
            raise InputError(f"camera must be a CameraModel; got {type(self.camera).__name__}")
        b, t = self.bearings, self.t
        for name, a, ndim in (("bearings", b, 2), ("t", t, 1)):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == ndim
                    and a.flags.c_contiguous):
                what = (f"a {a.dtype} array of shape {a.shape}" if isinstance(a, np.ndarray)
                        else type(a).__name__)
                raise InputError(f"{name} must be a C-contiguous float64 array of shape "
                                 f"{'(N, 3)' if ndim == 2 else '(N,)'}; got {what}")
        if b.shape[1] != 3 or b.shape[0] != t.shape[0]:
            raise InputError(f"bearings must be (N, 3) and t (N,) with the same N; got shapes "
                             f"{b.shape} and {t.shape}")
        if not (np.isfinite(b).all() and np.isfinite(t).all()):
            raise InputError("bearings and t must be finite")
        n = self.n_total
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < t.shape[0]:
            raise InputError(f"n_total must be an integer >= the {t.shape[0]} events; got {n!r}")
        if not math.isfinite(self.t_offset):
            raise InputError(f"t_offset must be finite (seconds); got {self.t_offset!r}")

    @property
    def n_events(self) -> int:
        """Events used by the solver (after subsampling)."""
        return int(self.t.shape[0])

    @classmethod
    def from_events(cls, t: ArrayLike, x: ArrayLike, y: ArrayLike, camera: CameraModel, *,
                    t0: float | None = None, max_events: int | None = None, seed: int = 0,
                    t_ref: str = "start") -> "Problem":
        """Validate raw events and undistort them.

        Args:
            t: (N,) timestamps in seconds (any float dtype).
            x, y: (N,) raw pixel coordinates (integers or floats) on the sensor grid.
            camera: calibration; pixels must lie in ``[0, width - 1] x [0, height - 1]`` (the
                pixel centres' range).
            t0: window start, seconds; default ``min(t)``. Every ``t`` must be >= t0.
            max_events: if given and smaller than N, keep a uniform random subset of this
                many events (:func:`subsample_indices` with ``seed``), in their order.
            t_ref: ``"start"`` (default; the paper's warp to the window start) or
                ``"middle"`` (warp to the middle of the window's span: times lie in
                ``[-T/2, T/2]``, so every event moves at most half as far over a box and the
                bounds are tighter; the image and its optimum are those at the middle time).

        Raises:
            InputError: empty window, mismatched lengths, non-finite values, pixels outside
                the image, times before ``t0``, or a bad ``max_events``.
        """
        t = np.ascontiguousarray(np.asarray(t, dtype=np.float64).reshape(-1))
        x = np.asarray(x).reshape(-1)
        y = np.asarray(y).reshape(-1)
        if not (t.shape == x.shape == y.shape):
            raise InputError(f"t, x, y must have equal lengths; got {t.size}, {x.size}, {y.size}")
        n = t.size
        if n == 0:
            raise InputError("the window holds no events; nothing to estimate (skip empty windows)")
        whole = max_events is None or (not isinstance(max_events, bool)
                                       and isinstance(max_events, (int, np.integer))
                                       and 1 <= n <= max_events)
        if (whole and t_ref in ("start", "middle") and np.issubdtype(x.dtype, np.integer)
                and np.issubdtype(y.dtype, np.integer)):
            # the common case in one compiled pass: integer pixels, no subsampling
            b = np.empty((n, 3), np.float64)
            t_rel = np.empty(n, np.float64)
            # one contiguous int64 layout: the kernel compiles once, not per dtype or stride
            xi, yi = np.ascontiguousarray(x, np.int64), np.ascontiguousarray(y, np.int64)
            good, offset = _integer_events(t, xi, yi, camera.bearing_table,
                                           0.0 if t0 is None else float(t0), t0 is not None,
                                           t_ref == "middle", b, t_rel)
            if good:
                return cls(camera=camera, bearings=b, t=t_rel, n_total=int(n), t_offset=offset)
            # a bad event: the checks below say which
        xf = x.astype(np.float64)
        yf = y.astype(np.float64)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(xf)) and np.all(np.isfinite(yf))):
            raise InputError("events contain non-finite t, x or y values; clean the input")
        bad = (xf < 0) | (xf > camera.width - 1) | (yf < 0) | (yf > camera.height - 1)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"{int(bad.sum())} event(s) lie outside the {camera.width}x{camera.height} image "
                f"(first: index {i}, x={xf[i]:g}, y={yf[i]:g}); check --width/--height or the calibration")
        start = float(t.min()) if t0 is None else float(t0)
        if t.min() < start:
            raise InputError(f"events precede the window start t0={start} (earliest {t.min()})")
        if t_ref not in ("start", "middle"):
            raise InputError(f"t_ref must be 'start' or 'middle'; got {t_ref!r}")
        if max_events is not None:
            if int(max_events) != max_events or max_events < 1:
                raise InputError(f"max_events must be a positive integer; got {max_events!r}")
            if n > max_events:
                keep = subsample_indices(n, int(max_events), seed)
                t, xf, yf, x, y = t[keep], xf[keep], yf[keep], x[keep], y[keep]
        if np.issubdtype(x.dtype, np.integer) and np.issubdtype(y.dtype, np.integer):
            b = camera.bearing_table[y.astype(np.intp), x.astype(np.intp)]
        else:
            b = camera.bearings(xf, yf)
        offset = 0.5 * float(t.max() - start) if t_ref == "middle" else 0.0
        return cls(camera=camera, bearings=np.ascontiguousarray(b, np.float64),
                   t=np.ascontiguousarray(t - start - offset, np.float64), n_total=int(n),
                   t_offset=offset)
