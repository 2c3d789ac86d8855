"""Bounds of the discrete-image contrast over a box (CMBnB2; Sec. 3, eqs. 25-38 and 41).

A box ``B`` is the cube ``centre + [-half, half]^3`` (rad/s); each event's disc ``D_i``
holds every position it can be warped to by an ``omega`` of ``B``
(:mod:`cm_bnb_ros.core.bounds.geometry`). :class:`DiscreteBounder` bounds the contrast
``C = S / P - mu^2`` of the discrete image from scratch for any box; every bound is valid
over the box (A1) and exact at a point box (A2). The bounds that reuse a box's
classification in its sub-boxes are in :mod:`cm_bnb_ros.core.bounds.incremental`.

Bounding the sum of squares (eqs. 25-38)
----------------------------------------
Let ``Hbar_j`` be the number of discs that intersect pixel ``j`` (eq. 26); for any
``omega`` in ``B``, ``H_j(omega) <= Hbar_j``, since an event can only land in a pixel its
disc meets. Four choices (``sos``); the default is ``"sure_maybe"``.

*disc-max bound (ours).* ``S(omega) = sum_j H_j^2 = sum_i H_{p(i)}`` where ``p(i)``
is the pixel event ``i`` lands in (events leaving the image contribute 0), because each
pixel's count ``H_j`` is added once for each of its ``H_j`` events. Since ``p(i)`` is a
pixel that disc ``i`` meets, ``H_{p(i)} <= Hbar_{p(i)} <= m_i := max_{j meets D_i} Hbar_j``,
so ``S(omega) <= sum_i m_i``. At a point box the discs are points, ``Hbar = H`` and the bound
is exact. With pixel *blocks* of ``s x s`` pixels, counting discs per block gives
``Hbar^s_b >= Hbar_j`` for every pixel ``j`` of block ``b``, and the maximum over the blocks a
disc's pixel range meets is ``>= m_i``: still valid, and cheaper for big discs (``s`` = 1 at
small boxes, so (A2) is kept).

*sure/maybe bound (ours; the default; never larger than disc-max).* Call event ``i``
*sure* for pixel ``j`` when its disc lies inside pixel ``j``'s half-open square (it lands
in ``j`` for every ``omega`` in ``B``), else *maybe*. Let ``s_j`` count the sure events of
``j`` and ``q_j`` the maybe discs meeting ``j``; at any ``omega`` in ``B``,
``H_j = s_j + x_j`` with ``x_j <= q_j`` maybe events landing in ``j``. Then
``sum_j H_j^2 = sum_j s_j^2 + sum_j x_j (2 s_j + x_j)
= sum_j s_j^2 + sum_{maybe i landing} (2 s_{p(i)} + x_{p(i)})
<= sum_j s_j^2 + sum_{maybe i} max_{j meets D_i} (2 s_j + q_j)``.
Expanding disc-max the same way shows this is never larger. With blocks, ``sum_j H_j^2 <=
sum_b (sum_{j in b} H_j)^2`` (non-negative terms) and the same argument runs on blocks. At a
point box every event is sure and the bound is exact.

*R-IQP bound (the paper's, eqs. 36-38).* Algorithm 2 collects, for each disc, the
distinct columns of ``T`` at the pixels where ``Hbar`` is maximal within the disc; their
densities ``Delta_k`` are sorted and the greedy value
``sum_{k<=gamma} Delta_(k)^2 + (N - sum_{k<=gamma} Delta_(k))^2`` is returned, with ``N``
the number of discs meeting the image. See :func:`riqp_from_densities` for the argument and
its caveat.

The minimum of valid bounds is valid (``sos="min"``).

The mean (eq. 41)
-----------------
``mu(omega) = n_in(omega) / P`` where ``n_in`` counts events landing in the image. A disc
lying inside ``[-0.5, W - 0.5) x [-0.5, H - 0.5)`` guarantees its event lands in the image,
so ``mu_lo = #{discs fully inside} / P <= mu(omega)``. Since ``mu >= mu_lo >= 0``,
``C = S / P - mu^2 <= Sbar / P - mu_lo^2`` (eq. 13).

If some event's cone reaches behind the camera it may land anywhere: then ``S <= N^2``
(eq. 27) and ``mu >= 0`` give the trivial bound ``N^2 / P``.
"""

from __future__ import annotations

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.geometry import (_SQRT3, BoundParts, _auto_block, _check_block, _check_box,
                                      _disc_of, _meets, _pixel_range)
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["DiscreteBounder", "riqp_from_densities", "SOS_BOUNDS", "RIQP_MAX_INCIDENCES"]

#: The discrete SoS bounds of :class:`DiscreteBounder` (the first is the default).
SOS_BOUNDS = ("sure_maybe", "disc_max", "riqp", "min")
#: The R-IQP bound builds the N x P incidence structure; above this many disc-pixel
#: incidences it falls back to the (valid) sure/maybe bound for that box.
RIQP_MAX_INCIDENCES = 20_000_000


# ---------------------------------------------------------------- disc-max and R-IQP
@kernel
def _disc_max_kernel(dx, dy, dr, width, height, s, cover):
    """Disc-max SoS bound with s x s pixel blocks (s = 1: exact disc-pixel test).

    Returns (Sbar, n_meeting, n_inside). ``cover`` is int32 scratch of at least
    ceil(W/s) * ceil(H/s) entries; zeroed here.
    """
    bw = (width + s - 1) // s
    bh = (height + s - 1) // s
    cover[: bw * bh] = 0
    n = dx.shape[0]
    n_inside = 0
    for i in range(n):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
        if cxi - ri >= -0.5 and cxi + ri < width - 0.5 and cyi - ri >= -0.5 and cyi + ri < height - 0.5:
            n_inside += 1
        x0, x1, y0, y1 = _pixel_range(cxi, cyi, ri, width, height)
        if x0 > x1 or y0 > y1:
            continue
        if s == 1:
            r2 = ri * ri
            for py in range(y0, y1 + 1):
                for px in range(x0, x1 + 1):
                    if _meets(px, py, cxi, cyi, r2):
                        cover[py * width + px] += 1
        else:
            for by in range(y0 // s, y1 // s + 1):
                for bx in range(x0 // s, x1 // s + 1):
                    cover[by * bw + bx] += 1
    total = 0
    n_meet = 0
    for i in range(n):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
        x0, x1, y0, y1 = _pixel_range(cxi, cyi, ri, width, height)
        if x0 > x1 or y0 > y1:
            continue
        m = 0
        if s == 1:
            r2 = ri * ri
            for py in range(y0, y1 + 1):
                for px in range(x0, x1 + 1):
                    if _meets(px, py, cxi, cyi, r2):
                        c = cover[py * width + px]
                        if c > m:
                            m = c
        else:
            for by in range(y0 // s, y1 // s + 1):
                for bx in range(x0 // s, x1 // s + 1):
                    c = cover[by * bw + bx]
                    if c > m:
                        m = c
        if m > 0:
            n_meet += 1
        total += m
    return total, n_meet, n_inside


@kernel
def _riqp_densities_kernel(dx, dy, dr, width, height, max_inc, cover, start, members,
                           densities):
    """Algorithm 2 (dominant columns) on the exact disc-pixel incidence.

    Returns (number of densities written, n_meeting, n_inside), or (-1, 0, 0) when the
    incidence count exceeds ``max_inc``. ``cover`` (P,) int32, ``start`` (P+1,) int64
    scratch; ``members`` int32 (>= max_inc); ``densities`` int64 (>= N) output.
    """
    n = dx.shape[0]
    npix = width * height
    cover[:] = 0
    n_inside = 0
    total = 0
    for i in range(n):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
        if cxi - ri >= -0.5 and cxi + ri < width - 0.5 and cyi - ri >= -0.5 and cyi + ri < height - 0.5:
            n_inside += 1
        x0, x1, y0, y1 = _pixel_range(cxi, cyi, ri, width, height)
        r2 = ri * ri
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                if _meets(px, py, cxi, cyi, r2):
                    cover[py * width + px] += 1
                    total += 1
    if total > max_inc:
        return -1, 0, 0
    # CSR: members of pixel j are members[start[j]:start[j+1]], in increasing disc order.
    start[0] = 0
    for j in range(npix):
        start[j + 1] = start[j] + cover[j]
    fill = start[:npix].copy()
    for i in range(n):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
        x0, x1, y0, y1 = _pixel_range(cxi, cyi, ri, width, height)
        r2 = ri * ri
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                if _meets(px, py, cxi, cyi, r2):
                    k = py * width + px
                    members[fill[k]] = i
                    fill[k] += 1
    taken = np.zeros(npix, np.uint8)
    cand = np.empty(npix, np.int64)
    nd = 0
    n_meet = 0
    for i in range(n):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
        x0, x1, y0, y1 = _pixel_range(cxi, cyi, ri, width, height)
        r2 = ri * ri
        cmax = 0
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                if _meets(px, py, cxi, cyi, r2):
                    c = cover[py * width + px]
                    if c > cmax:
                        cmax = c
        if cmax == 0:
            continue
        n_meet += 1
        nc = 0  # R: untaken pixels of the disc at the maximum
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                if _meets(px, py, cxi, cyi, r2):
                    k = py * width + px
                    if cover[k] == cmax and taken[k] == 0:
                        cand[nc] = k
                        nc += 1
        for a in range(nc):
            j = cand[a]
            if taken[j] != 0:
                continue
            taken[j] = 1
            densities[nd] = cmax
            nd += 1
            for b in range(a + 1, nc):
                j2 = cand[b]
                if taken[j2] != 0:
                    continue
                same = True
                for q in range(cmax):
                    if members[start[j] + q] != members[start[j2] + q]:
                        same = False
                        break
                if same:
                    taken[j2] = 1
    return nd, n_meet, n_inside


def riqp_from_densities(densities: np.ndarray, n: int) -> int:
    """The R-IQP value (eqs. 36-38) from column densities and the disc count ``n``.

    Greedily take the densest columns while their total stays below ``n`` (eq. 37), then
    fill the remainder from the next one (eq. 38). Its validity rests on the paper's
    Lemmas 2-4, whereas the disc-max and sure/maybe bounds have the self-contained proofs
    of the module docstring. Property tests check this one on random windows as well.

    Args:
        densities: int array (K',) of column densities.
        n: number of discs that meet the image.

    Returns:
        the SoS bound (int).
    """
    d = np.sort(np.asarray(densities, np.int64))[::-1]
    total = 0
    acc = 0
    for v in d:
        if acc + v < n:
            acc += int(v)
            total += int(v) * int(v)
        else:
            break
    rem = n - acc
    return total + rem * rem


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
    """Upper bounds of the discrete-image contrast over boxes (CMBnB2).

    Args:
        problem: the window.
        sos: one of :data:`SOS_BOUNDS` (see the module docstring): ``"sure_maybe"``
            (the default; never larger than disc-max), ``"disc_max"`` (the per-event
            maximum bound), ``"riqp"`` (the paper's eqs. 36-38, evaluated where the blocks
            are single pixels and the incidences fit :data:`RIQP_MAX_INCIDENCES`; otherwise
            the sure/maybe bound), or ``"min"`` (the smaller of sure/maybe and R-IQP; both
            valid).
        block: pixel block size policy: ``"auto"`` (1 for discs up to ``auto_radius``
            pixels, larger blocks for larger discs; see
            :func:`~cm_bnb_ros.core.bounds.geometry._auto_block`) or a fixed positive int.
        auto_radius: median disc radius (pixels) up to which ``"auto"`` uses single pixels.

    Raises:
        InputError: an unknown ``sos`` or a bad ``block``; a bad box in :meth:`parts`.
    """

    def __init__(self, problem: Problem, sos: str = "sure_maybe", block: str | int = "auto",
                 auto_radius: float = 1.5) -> None:
        if sos not in SOS_BOUNDS:
            raise InputError(f"unknown SoS bound {sos!r}; choose one of {', '.join(SOS_BOUNDS)}")
        _check_block(block)
        self.problem = problem
        self.sos = sos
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
        self._riqp_scratch: tuple[np.ndarray, ...] | None = None
        self.evaluations = 0

    def _block_size(self) -> int:
        """The fixed block, or :func:`_auto_block` of the median disc radius."""
        if self.block != "auto":
            return int(self.block)
        r_median = float(np.median(self._r)) if self._r.size else 0.0
        return _auto_block(r_median, self.auto_radius)

    def _riqp(self, width: int, height: int) -> tuple[int, int, int] | None:
        n = self.problem.n_events
        if self._riqp_scratch is None:
            npix = width * height
            self._riqp_scratch = (np.zeros(npix, np.int32), np.zeros(npix + 1, np.int64),
                                  np.zeros(1, np.int32), np.zeros(max(n, 1), np.int64))
        cover, start, members, dens = self._riqp_scratch
        need = int(min(RIQP_MAX_INCIDENCES, max(1024, 16 * n)))
        if members.size < need:
            members = np.zeros(need, np.int32)
        while True:
            nd, n_meet, n_in = _riqp_densities_kernel(self._x, self._y, self._r, width, height,
                                                      members.size, cover, start, members, dens)
            if nd >= 0:
                break
            if members.size >= RIQP_MAX_INCIDENCES:
                return None
            members = np.zeros(min(RIQP_MAX_INCIDENCES, members.size * 4), np.int32)
        self._riqp_scratch = (cover, start, members, dens)
        return riqp_from_densities(dens[:nd], n_meet), n_meet, n_in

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
        if self.sos == "disc_max":
            sos, _, n_in = _disc_max_kernel(self._x, self._y, self._r, w, hgt, s, self._maybe)
            best = float(sos)
        else:
            # the sure/maybe bound with nothing inherited (self._cover is all zero)
            sos, n_in = _child_bound_kernel(self._x, self._y, self._r, self._cls, self._pix, w, hgt, s,
                                            self._cover, 0, 0, self._maybe, self._blk)
            best = float(sos)
            if self.sos in ("riqp", "min") and s == 1:
                res = self._riqp(w, hgt)
                if res is not None:
                    best = float(res[0]) if self.sos == "riqp" else min(best, float(res[0]))
        mean_lo = n_in / self._P
        return BoundParts(best / self._P - mean_lo * mean_lo, best, mean_lo, s)

    def upper(self, centre, half: float) -> float:
        """The contrast upper bound of the cube (eq. 13)."""
        return self.parts(centre, half).upper
