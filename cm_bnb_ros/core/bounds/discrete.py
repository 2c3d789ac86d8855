"""Bounds of the discrete-image contrast over a box (CMBnB2; Sec. 3, eqs. 25-35 and 41).

A box ``B`` is the cube ``centre + [-half, half]^3`` (rad/s); each event's disc ``D_i``
holds every position it can be warped to by an ``omega`` of ``B``
(:mod:`cm_bnb_ros.core.bounds.geometry`). :class:`DiscreteBounder` bounds the contrast
``C = S / P - mu^2`` of the discrete image from scratch for any box;
:class:`IncrementalDiscreteBounder` bounds the children of an expanded box with the same
bound, reusing the box's classification (the branch-and-bound's engine). Every bound is
valid over the box (A1) and exact at a point box (A2).

The sure/maybe bound of the sum of squares
------------------------------------------
Let ``Hbar_j`` be the number of discs that intersect pixel ``j`` (eq. 26); for any
``omega`` in ``B``, ``H_j(omega) <= Hbar_j``, since an event can only land in a pixel its
disc meets. Call event ``i`` *sure* for pixel ``j`` when its disc lies inside pixel
``j``'s half-open square (it lands in ``j`` for every ``omega`` in ``B``), else *maybe*.
Let ``s_j`` count the sure events of ``j`` and ``q_j`` the maybe discs meeting ``j``; at
any ``omega`` in ``B``, ``H_j = s_j + x_j`` with ``x_j <= q_j`` maybe events landing in
``j``. Then ``sum_j H_j^2 = sum_j s_j^2 + sum_j x_j (2 s_j + x_j)
= sum_j s_j^2 + sum_{maybe i landing} (2 s_{p(i)} + x_{p(i)})
<= sum_j s_j^2 + sum_{maybe i} max_{j meets D_i} (2 s_j + q_j)``,
``p(i)`` the pixel event ``i`` lands in (events leaving the image contribute 0). With
blocks of ``s x s`` pixels, ``sum_j H_j^2 <= sum_b (sum_{j in b} H_j)^2`` (non-negative
terms) and the same argument runs on blocks (cheaper for big discs; ``s`` = 1 at small
boxes, so (A2) is kept). At a point box every event is sure and the bound is exact.

The mean (eq. 41)
-----------------
``mu(omega) = n_in(omega) / P`` where ``n_in`` counts events landing in the image. A disc
lying inside ``[-0.5, W - 0.5) x [-0.5, H - 0.5)`` guarantees its event lands in the image,
so ``mu_lo = #{discs fully inside} / P <= mu(omega)``. Since ``mu >= mu_lo >= 0``,
``C = S / P - mu^2 <= Sbar / P - mu_lo^2`` (eq. 13).

If some event's cone reaches behind the camera it may land anywhere: then ``S <= N^2``
(eq. 27) and ``mu >= 0`` give the trivial bound ``N^2 / P``.

Inheritance (:class:`IncrementalDiscreteBounder`)
-------------------------------------------------
If a box's disc of event ``i`` lies inside pixel ``j``'s half-open square, event ``i``
lands in ``j`` for every ``omega`` of that box, hence of every sub-box: the event stays
*sure* in all descendants without recomputing its disc. If the disc meets no pixel, the
event leaves the image for every ``omega`` of the box and of its sub-boxes (*dead*). Only
the remaining (*maybe*) events need new discs in a child; the child's sure/maybe bound is
then formed exactly as for a box from scratch, with the inherited sure counts, so it is
valid (A1) and exact at a point box (A2). Sure pixels also fix those events' pixels at the
box centre, so the incumbent's contrast needs the warp of the maybe events only. The
automatic block size (:func:`~cm_bnb_ros.core.bounds.geometry._auto_block`) is taken from
the mean radius of the maybe discs (sure and dead events are not recomputed).
"""

from __future__ import annotations

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.geometry import (_SQRT3, BoundParts, _auto_block, _check_block, _check_box,
                                             _disc_of, _meets, _pixel_range)
from cm_bnb_ros.core.model.images import _check_omega, _sos_kernel, discrete_contrast
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["DiscreteBounder", "IncrementalDiscreteBounder"]


# ------------------------------------------------------------------------- sure/maybe
@kernel
def _classify_kernel(bearings, t, idx, wx, wy, wz, half_diag, fx, fy, cx, cy, width, height,
                     dx, dy, dr, cls, pix):
    """Discs of events ``idx`` (M,) for a box; cls: 0 dead, 1 sure (pix = pixel), 2 maybe,
    3 unbounded (cone reaches behind the camera). Returns the number of unbounded events."""
    n_unb = 0
    for a in range(idx.shape[0]):
        i = idx[a]
        ok, cxi, cyi, ri = _disc_of(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i],
                                    wx, wy, wz, half_diag, fx, fy, cx, cy)
        if not ok:
            cls[a] = 3
            n_unb += 1
            continue
        dx[a] = cxi
        dy[a] = cyi
        dr[a] = ri
        x0, x1, y0, y1 = _pixel_range(cxi, cyi, ri, width, height)
        if x0 > x1 or y0 > y1:
            cls[a] = 0
            continue
        if x0 == x1 and y0 == y1 and cxi - ri >= x0 - 0.5 and cxi + ri < x0 + 0.5 \
                and cyi - ri >= y0 - 0.5 and cyi + ri < y0 + 0.5:
            cls[a] = 1
            pix[a] = y0 * width + x0
            continue
        r2 = ri * ri
        meets = False
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                if _meets(px, py, cxi, cyi, r2):
                    meets = True
                    break
            if meets:
                break
        cls[a] = 2 if meets else 0
    return n_unb


@kernel
def _child_bound_kernel(dx, dy, dr, cls, pix, width, height, s, sure, s_sure, n_sure,
                        maybe, sure_blk):
    """Sure/maybe SoS bound of a box from inherited sure counts ``sure`` (P,) int32 (with
    ``s_sure = sum sure^2``, ``n_sure = sum sure``) and the box's classification of the
    remaining events (from ``_classify_kernel``, no unbounded ones). ``sure`` is restored
    on exit; ``maybe`` (>= blocks) int32 scratch, zeroed here; ``sure_blk`` int64 scratch
    (>= blocks, used when s > 1). Returns (Sbar, n_inside)."""
    m_ev = cls.shape[0]
    total = s_sure
    n_inside = n_sure
    for a in range(m_ev):
        if cls[a] == 1:
            k = pix[a]
            c = sure[k]
            total += 2 * c + 1
            sure[k] = c + 1
            n_inside += 1
        elif cls[a] == 2:
            if dx[a] - dr[a] >= -0.5 and dx[a] + dr[a] < width - 0.5 and \
                    dy[a] - dr[a] >= -0.5 and dy[a] + dr[a] < height - 0.5:
                n_inside += 1
    bw = (width + s - 1) // s
    bh = (height + s - 1) // s
    maybe[: bw * bh] = 0
    if s > 1:
        sure_blk[: bw * bh] = 0
        for py in range(height):
            row = (py // s) * bw
            for px in range(width):
                sure_blk[row + px // s] += sure[py * width + px]
        total = 0
        for k in range(bw * bh):
            total += sure_blk[k] * sure_blk[k]
    for a in range(m_ev):
        if cls[a] != 2:
            continue
        x0, x1, y0, y1 = _pixel_range(dx[a], dy[a], dr[a], width, height)
        if s == 1:
            r2 = dr[a] * dr[a]
            for py in range(y0, y1 + 1):
                for px in range(x0, x1 + 1):
                    if _meets(px, py, dx[a], dy[a], r2):
                        maybe[py * width + px] += 1
        else:
            for by in range(y0 // s, y1 // s + 1):
                for bx in range(x0 // s, x1 // s + 1):
                    maybe[by * bw + bx] += 1
    for a in range(m_ev):
        if cls[a] != 2:
            continue
        x0, x1, y0, y1 = _pixel_range(dx[a], dy[a], dr[a], width, height)
        m = 0
        if s == 1:
            r2 = dr[a] * dr[a]
            for py in range(y0, y1 + 1):
                for px in range(x0, x1 + 1):
                    if _meets(px, py, dx[a], dy[a], r2):
                        k = py * width + px
                        c = 2 * sure[k] + maybe[k]
                        if c > m:
                            m = c
        else:
            for by in range(y0 // s, y1 // s + 1):
                for bx in range(x0 // s, x1 // s + 1):
                    k = by * bw + bx
                    c = 2 * sure_blk[k] + maybe[k]
                    if c > m:
                        m = c
        total += m
    for a in range(m_ev):
        if cls[a] == 1:
            sure[pix[a]] -= 1
    return total, n_inside


class DiscreteBounder:
    """Sure/maybe upper bounds of the discrete-image contrast over boxes, each from scratch
    (CMBnB2; see the module docstring).

    Args:
        problem: the window.
        block: pixel block size policy: ``"auto"`` (1 for discs up to ``auto_radius``
            pixels, larger blocks for larger discs; see
            :func:`~cm_bnb_ros.core.bounds.geometry._auto_block`) or a fixed positive int.
        auto_radius: median disc radius (pixels) up to which ``"auto"`` uses single pixels.

    Raises:
        InputError: a bad ``block``; a bad box in :meth:`parts`.
    """

    def __init__(self, problem: Problem, block: str | int = "auto",
                 auto_radius: float = 1.5) -> None:
        _check_block(block)
        self.problem = problem
        self.block = block
        self.auto_radius = float(auto_radius)
        cam = problem.camera
        n = problem.n_events
        self._x, self._y, self._r = np.empty(n), np.empty(n), np.empty(n)
        self._cover = np.zeros(cam.n_pixels, np.int32)
        self._maybe = np.zeros(cam.n_pixels, np.int32)
        self._blk = np.zeros(cam.n_pixels, np.int64)
        self._all = np.arange(n, dtype=np.int64)
        self._cls = np.empty(n, np.int8)
        self._pix = np.empty(n, np.int64)
        self._P = float(cam.n_pixels)
        self.evaluations = 0

    def _block_size(self) -> int:
        """The fixed block, or :func:`_auto_block` of the median disc radius."""
        if self.block != "auto":
            return int(self.block)
        r_median = float(np.median(self._r)) if self._r.size else 0.0
        return _auto_block(r_median, self.auto_radius)

    def parts(self, centre, half: float) -> BoundParts:
        """Bound pieces of the cube ``centre + [-half, half]^3`` (rad/s)."""
        c, h = _check_box(centre, half)
        p = self.problem
        cam = p.camera
        self.evaluations += 1
        n = p.n_events
        w, hgt = cam.width, cam.height
        n_unb = _classify_kernel(p.bearings, p.t, self._all, c[0], c[1], c[2], _SQRT3 * h,
                                 cam.fx, cam.fy, cam.cx, cam.cy, w, hgt,
                                 self._x, self._y, self._r, self._cls, self._pix)
        if n_unb:
            # Some event may land anywhere: S <= N^2 (eq. 27) and mu >= 0.
            return BoundParts(n * n / self._P, float(n * n), 0.0, 0)
        s = self._block_size()
        # the sure/maybe bound with nothing inherited (self._cover is all zero)
        sos, n_in = _child_bound_kernel(self._x, self._y, self._r, self._cls, self._pix, w, hgt, s,
                                        self._cover, 0, 0, self._maybe, self._blk)
        mean_lo = n_in / self._P
        return BoundParts(float(sos) / self._P - mean_lo * mean_lo, float(sos), mean_lo, s)

    def upper(self, centre, half: float) -> float:
        """The contrast upper bound of the cube (eq. 13)."""
        return self.parts(centre, half).upper


# --------------------------------------------------------------------- inherited classification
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
    inheritance argument of the module docstring): the bounds of the branch-and-bound's
    :class:`~cm_bnb_ros.core.search.engine.DiscreteEngine`.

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
