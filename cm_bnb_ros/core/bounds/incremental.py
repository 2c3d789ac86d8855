"""Sure/maybe bounds that reuse a box's classification in its sub-boxes (for the BnB).

The branch-and-bound of :mod:`cm_bnb_ros.core.search.bnb` splits a box into eight children; this
module bounds the children with the sure/maybe bound of
:mod:`cm_bnb_ros.core.bounds.discrete` (same proof, same value type) while recomputing the
discs of as few events as possible.

Inheritance
-----------
If a box's disc of event ``i`` (:mod:`cm_bnb_ros.core.bounds.geometry`) lies inside pixel ``j``'s
half-open square, event ``i`` lands in ``j`` for every ``omega`` of that box, hence of every
sub-box: the event stays *sure* in all descendants without recomputing its disc. If the
disc meets no pixel, the event leaves the image for every ``omega`` of the box and of its
sub-boxes (*dead*). Only the remaining (*maybe*) events need new discs in a child; the
child's sure/maybe bound is then formed exactly as for a box from scratch, with the
inherited sure counts, so it is valid (A1) and exact at a point box (A2). Sure pixels also
fix those events' pixels at the box centre, so the incumbent's contrast needs the warp of
the maybe events only.

The automatic block size (:func:`~cm_bnb_ros.core.bounds.geometry._auto_block`) is taken from the
mean radius of the maybe discs (sure and dead events are not recomputed).
"""

from __future__ import annotations

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.discrete import _child_bound_kernel, _classify_kernel
from cm_bnb_ros.core.bounds.geometry import _SQRT3, _auto_block, _check_box
from cm_bnb_ros.core.model.images import _check_omega, _sos_kernel, discrete_contrast
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["IncrementalDiscreteBounder"]


@kernel
def _mean_maybe_radius(dr, cls):
    """Mean of the radii ``dr`` (M,) of the events classified maybe (``cls == 2``), pixels;
    0 when there are none."""
    tot = 0.0
    n = 0
    for a in range(cls.shape[0]):
        if cls[a] == 2:
            tot += dr[a]
            n += 1
    return tot / n if n else 0.0


@kernel
def _scatter_add(img, pixels):
    """``img[pixels[a]] += 1`` for each ``a`` (img int32 (P,), pixels int64 (M,))."""
    for a in range(pixels.shape[0]):
        img[pixels[a]] += 1


class _Record:
    """An expanded box's classification: events that became sure at it (with pixels), the
    maybe events left, and cumulative sure statistics; linked to its parent's record."""

    __slots__ = ("parent", "sure_pix", "maybe", "s_sure", "n_sure", "unbounded")

    def __init__(self, parent, sure_pix, maybe, s_sure, n_sure, unbounded):
        self.parent = parent
        self.sure_pix = sure_pix
        self.maybe = maybe
        self.s_sure = s_sure
        self.n_sure = n_sure
        self.unbounded = unbounded


class IncrementalDiscreteBounder:
    """Sure/maybe bounds that reuse a box's classification in its sub-boxes (see the
    inheritance argument of the module docstring). Used by :func:`~cm_bnb_ros.core.search.bnb.solve_bnb`.

    Usage: ``rec = root_record()``; for a box to expand, ``node = expand(parent_rec, c, h)``
    classifies the box's events and loads its sure image; then ``child_upper(node, c', h')``
    for each child and ``centre_contrast(node, w)`` for a point of the box. Boxes are
    ``centre + [-half, half]^3``: centre (3,) and half-width, rad/s.

    Args:
        problem: the window.
        auto_radius: the maybe discs' mean radius (pixels, > 0) above which the bound sums
            over pixel blocks (:func:`~cm_bnb_ros.core.bounds.geometry._auto_block`).

    Raises:
        InputError: not a Problem, a bad ``auto_radius``; a bad box or omega in the methods.
    """

    def __init__(self, problem: Problem, auto_radius: float = 1.5) -> None:
        if not isinstance(problem, Problem):
            raise InputError(f"problem must be a Problem; got {type(problem).__name__}")
        if isinstance(auto_radius, bool) or not (isinstance(auto_radius, (int, float))
                                                 and 0 < auto_radius < float("inf")):
            raise InputError(f"auto_radius must be a positive finite radius (pixels); got "
                             f"{auto_radius!r}")
        self.problem = problem
        cam = problem.camera
        n = problem.n_events
        self.auto_radius = float(auto_radius)
        self._P = float(cam.n_pixels)
        self._sure = np.zeros(cam.n_pixels, np.int32)
        self._maybe = np.zeros(cam.n_pixels, np.int32)
        self._blk = np.zeros(cam.n_pixels, np.int64)
        self._dx, self._dy, self._dr = np.empty(n), np.empty(n), np.empty(n)
        self._cls = np.empty(n, np.int8)
        self._pix = np.empty(n, np.int64)
        self._tmp = np.empty(n, np.int64)
        self._loaded: _Record | None = None
        self.evaluations = 0

    def root_record(self) -> _Record:
        """The record of the root box: every event maybe, nothing sure."""
        n = self.problem.n_events
        return _Record(None, np.empty(0, np.int64), np.arange(n, dtype=np.int64), 0, 0, False)

    def _classify(self, rec: _Record, c: np.ndarray, h: float) -> tuple[int, int]:
        p = self.problem
        cam = p.camera
        m = rec.maybe.shape[0]
        n_unb = _classify_kernel(p.bearings, p.t, rec.maybe, c[0], c[1], c[2], _SQRT3 * h,
                                 cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height,
                                 self._dx[:m], self._dy[:m], self._dr[:m], self._cls[:m], self._pix[:m])
        return m, int(n_unb)

    def _load(self, rec: _Record) -> None:
        if self._loaded is rec:
            return
        self._sure[:] = 0
        r = rec
        while r is not None:
            if r.sure_pix.size:
                _scatter_add(self._sure, r.sure_pix)
            r = r.parent
        self._loaded = rec

    def _block(self, m: int) -> int:
        """:func:`_auto_block` of the mean radius of the ``m`` classified maybe discs."""
        r_mean = _mean_maybe_radius(self._dr[:m], self._cls[:m])
        return _auto_block(r_mean, self.auto_radius)

    def expand(self, parent: _Record, centre: np.ndarray, half: float) -> _Record:
        """Classify the box ``centre + [-half, half]^3`` from its parent's record and load
        its sure image. A box with unbounded events keeps every event maybe."""
        centre, half = _check_box(centre, half)
        m, n_unb = self._classify(parent, centre, half)
        self._load(parent)
        if n_unb:
            rec = _Record(parent, np.empty(0, np.int64), parent.maybe, parent.s_sure, parent.n_sure, True)
            self._loaded = rec  # same sure image as the parent
            return rec
        cls = self._cls[:m]
        sure_sel = cls == 1
        sure_pix = self._pix[:m][sure_sel].copy()
        s_sure = parent.s_sure
        counts = np.bincount(sure_pix, minlength=0) if sure_pix.size else None
        if counts is not None:
            nz = np.flatnonzero(counts)
            old = self._sure[nz].astype(np.int64)
            add = counts[nz].astype(np.int64)
            s_sure += int(np.sum((old + add) ** 2 - old ** 2))
            self._sure[nz] += add.astype(np.int32)
        rec = _Record(parent, sure_pix, parent.maybe[cls == 2].copy(), int(s_sure),
                      parent.n_sure + int(sure_pix.size), False)
        self._loaded = rec
        return rec

    def child_upper(self, node: _Record, centre: np.ndarray, half: float) -> float:
        """Upper bound of the discrete contrast over a sub-box of ``node``'s box."""
        centre, half = _check_box(centre, half)
        self.evaluations += 1
        self._load(node)
        m, n_unb = self._classify(node, centre, half)
        cam = self.problem.camera
        n = self.problem.n_events
        if n_unb:
            return n * n / self._P
        s = self._block(m)
        sos, n_in = _child_bound_kernel(self._dx[:m], self._dy[:m], self._dr[:m], self._cls[:m],
                                        self._pix[:m], cam.width, cam.height, s, self._sure,
                                        node.s_sure, node.n_sure, self._maybe, self._blk)
        mean_lo = n_in / self._P
        return sos / self._P - mean_lo * mean_lo

    def centre_contrast(self, node: _Record, omega: np.ndarray) -> float:
        """Discrete contrast at a point ``omega`` ((3,) rad/s) of ``node``'s box."""
        omega = _check_omega(omega)
        self._load(node)
        p = self.problem
        cam = p.camera
        if node.unbounded:
            return discrete_contrast(p, omega)
        s, n_in = _sos_kernel(p.bearings, p.t, node.maybe, omega[0], omega[1], omega[2],
                              cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height,
                              self._sure, node.s_sure, node.n_sure, self._tmp)
        mu = n_in / self._P
        return s / self._P - mu * mu
