"""A pair-coupled upper bound of the continuous-image contrast's sum of squares (CMBnB1).

The per-event bounds of :mod:`cm_bnb_ros.core.bounds_continuous` let every event sit
anywhere in its disc independently of the others. Two events that take part in the
contrast together (they are close on the image) are constrained far more jointly: their
*relative* displacement over a box is ``(t_i - t_k)`` times the flow plus a small remainder.
This bound writes the sum of squares over pairs of events and lets the pairs of one image
tile share one 2-D flow; everything else is a rigorous remainder.

Notation as in :mod:`cm_bnb_ros.core.bounds_taylor`: box ``B = c + [-h, h]^3`` (rad/s),
``w = c + d``; event ``i`` at time ``t_i`` is warped to ``u_i(w)``; ``g`` is the C1 cut
Gaussian (non-negative, non-increasing in the distance, 0 from ``R = truncate * sigma``);
``g_ij = g(|x_j - u_i(w)|)`` over the pixel centres ``x_j`` of the ``W x H`` grid.

(P1) Pairs. ``S = sum_j H_j^2 = sum_i E_i + 2 sum_{i < k} T_ik`` with ``E_i = sum_j g_ij^2``
and ``T_ik = sum_j g_ij g_kj`` (all terms non-negative). An event whose every possible
position is at least ``R`` from every pixel centre has ``g_ij = 0`` and drops out; the
others (set ``I``) have ``E_i <= E_max`` (:func:`~cm_bnb_ros.core.bounds_continuous.
self_energy_max`). The pixel centres are lattice points, so ``T_ik <= Phi(u_i, u_k) =
sum_{z in Z^2} g(|z - u_i|) g(|z - u_k|) <= T(|u_i - u_k|)``, ``T`` the overlap envelope of
:func:`pair_overlap_envelope` (non-increasing; 0 from ``2 R``, where no point is within
``R`` of both).

(P2) Motion. ``u_i(c + d) = u_i(c) + G_i d + r_i`` with ``G_i`` the exact 2x3 Jacobian at
``c`` and ``|r_i| <= b_i |d|^2 / 2 <= 1.5 h^2 b_i`` (Taylor's formula with integral
remainder; ``b_i >= |D_e^2 u_i|`` over the box, proved in
:mod:`cm_bnb_ros.core.bounds_taylor`, which also refuses boxes whose cones reach
``pi/2``). For a pair, ``D(w) = u_i(w) - u_k(w) = D + M d + r_i - r_k`` with ``D = D(c)``,
``M = G_i - G_k``.

(P3) A tile's shared flow. The pair belongs to the tile (``s x s`` pixels) holding the
centre position ``u(c)`` of whichever of its events comes first in a fixed order. For any
2x3 matrix ``J_k`` of tile ``k`` (the least-squares fit of ``G_i ~ t_i J_k`` over its
events) put ``v = J_k d``: ``v`` lies in the rectangle ``V_k = [-h |J_k,0|_1, h |J_k,0|_1]
x [-h |J_k,1|_1, h |J_k,1|_1]`` (rows' 1-norms). With ``dt = t_i - t_k`` and ``E = M - dt
J_k``, ``M d = dt v + E d`` and ``|E d| <= h sum_col |E_col|``, so ``|D(w)| >= |D + dt v| -
e`` with ``e = h sum_col |E_col| + 1.5 h^2 (b_i + b_k)``. Hence at every ``w`` of ``B`` the
tile's pair terms sum to at most ``R_k(v) = sum_pairs T(max(|D + dt v| - e, 0))`` at
``v = J_k (w - c)``, and ``S <= |I| E_max + 2 sum_k max_{v in V_k} R_k(v)`` (B1).

(P4) The flow search. On a cell ``Q`` of ``V_k`` (centre ``v_Q``, half-sides ``q``),
``|D + dt v| >= |D + dt v_Q| - |dt| |q|``, so ``R_k <= F_k(Q) = sum_pairs T(max(|D + dt
v_Q| - |dt| |q| - e, 0))`` there. Each tile's cells partition ``V_k`` at every step, so
``U_k = max_Q F_k(Q)`` is at least ``max_{V_k} R_k``. The search is best first: the cell of
largest ``F_k`` is split into quarters (a child's ``F_k`` is at most its parent's: its
centre is ``|q| / 2`` from the parent's and its radius ``|q| / 2``) until that bound is within
0.1 % of the largest ``R_k`` seen at a cell centre (then no split can lower ``U_k`` by more),
the cell is ``levels`` splits deep, or ``budget`` cells have been bounded. ``T`` is looked
up at ``floor(x / step)`` (a smaller argument: a larger value). A pair with ``|D| - |dt|
|(v_x, v_y)| - e`` at or beyond the envelope's zero gets no term in any cell (a cell's
centre norm plus its radius is at most the rectangle's half-diagonal ``|(v_x, v_y)|``) and
is left out. The sum is inflated by a relative 1e-12 against rounding.

At a point box (``h = 0``) the bound is ``|I| E_max + 2 sum T(|D|)``: not the contrast
(``T`` is an envelope over the lattice phase, ``E_max`` over the event's own), so it is
meant to be combined with the mass-coupled bound, which is exact there (the
branch-and-bound takes the smaller sum of squares). A child's bound can exceed its
parent's (it is expanded about another centre, and the search is budgeted); the
branch-and-bound caps every child at its parent's bound.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds_continuous import self_energy_max
from cm_bnb_ros.core.bounds_taylor import _event_expansion
from cm_bnb_ros.core.geometry import _SQRT3, _check_box
from cm_bnb_ros.core.images import DEFAULT_TRUNCATE, _cut_gaussian, check_kernel, cut_gaussian_constants
from cm_bnb_ros.core.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["PAIR_TILES", "PairBounder", "check_tile", "pair_overlap_envelope"]

_SQ_PER_PX = 32  # overlap envelope: squares of side 1/32 px for both points
_STEP = 1.0 / 64.0  # overlap envelope: table step, in sigmas
_HASH = 4  # pixel side of the spatial hash cells
_MARGIN = 8  # hash grid margin around the image, pixels
PAIR_TILES = (4, 8, 16, 32, 64)  #: tile sides, pixels (multiples of the hash cell)


def check_tile(tile, name: str = "tile") -> None:
    """Raise InputError unless ``tile`` is one of :data:`PAIR_TILES` (pixels); ``name`` is
    the setting's name in the message."""
    if isinstance(tile, bool) or tile not in PAIR_TILES:
        raise InputError(f"{name} must be one of {PAIR_TILES} pixels; got {tile!r}")


# --------------------------------------------------------------------- overlap envelope
@kernel
def _square_gauss_table(sigma, norm, tail, c2, k, q_max):
    """``tab[q + q_max, r + q_max] = g(dist(((q - 1/2) / k, (r - 1/2) / k), Q0))``, ``Q0`` the
    square of side ``1 / k`` centred at the origin (``g`` is non-increasing in distance, so
    this is its maximum over the square)."""
    n = 2 * q_max + 2
    tab = np.zeros((n, n))
    eps = 1.0 / k
    inv_s2 = 1.0 / (sigma * sigma)
    for a in range(n):
        dx = max(abs((a - q_max - 0.5) * eps) - 0.5 * eps, 0.0)
        for b in range(n):
            dy = max(abs((b - q_max - 0.5) * eps) - 0.5 * eps, 0.0)
            tab[a, b] = _cut_gaussian((dx * dx + dy * dy) * inv_s2, norm, tail, c2)
    return tab


@kernel
def _overlap_bins(tab, q_max, k, radius, step, out):
    """``out[b]`` = max of ``sum_z sup_A g(|z - a|) sup_B g(|z - b|)`` over pairs of squares
    (side ``1 / k``: ``A`` over the fundamental triangle ``0 <= a_y <= a_x <= 1/2``, ``B`` at
    every grid offset) whose largest possible ``|a - b|`` falls in bin ``b`` (``floor(. /
    step)``, the last bin taking everything beyond)."""
    eps = 1.0 / k
    na = k // 2
    nb = out.shape[0]
    lat = int(math.ceil(radius + 1.0)) + 1
    diag = eps * math.sqrt(2.0)
    m_max = int(math.ceil((2.0 * radius + diag) / eps)) + 1
    nz = (2 * lat + 1) * (2 * lat + 1)
    zq = np.empty(nz, np.int64)
    zr = np.empty(nz, np.int64)
    ga = np.empty(nz)
    for ia in range(na):
        for ja in range(ia + 1):
            m = 0
            for zx in range(-lat, lat + 1):
                for zy in range(-lat, lat + 1):
                    qa = zx * k - ia
                    ra = zy * k - ja
                    if abs(qa) > q_max or abs(ra) > q_max:
                        continue
                    v = tab[qa + q_max, ra + q_max]
                    if v > 0.0:
                        zq[m] = qa
                        zr[m] = ra
                        ga[m] = v
                        m += 1
            for mx in range(-m_max, m_max + 1):
                for my in range(-m_max, m_max + 1):
                    off = math.sqrt(float(mx * mx + my * my)) * eps
                    if off - diag >= 2.0 * radius:
                        continue
                    u = 0.0
                    for a in range(m):
                        qb = zq[a] - mx
                        rb = zr[a] - my
                        if abs(qb) <= q_max and abs(rb) <= q_max:
                            u += ga[a] * tab[qb + q_max, rb + q_max]
                    b = min(int((off + diag) / step), nb - 1)
                    if u > out[b]:
                        out[b] = u


def pair_overlap_envelope(sigma: float, truncate: float = DEFAULT_TRUNCATE) -> tuple[np.ndarray, float]:
    """Rigorous non-increasing envelope ``T`` of the lattice overlap of two events.

    ``T(delta) >= Phi(a, b) = sum_{z in Z^2} g(|z - a|) g(|z - b|)`` for all ``a, b`` with
    ``|a - b| >= delta``. Proof: a symmetry of the lattice (an integer shift, a reflection of
    an axis, the swap of the axes) applied to both points leaves ``Phi`` and ``|a - b|``
    unchanged, so ``a`` may be taken in the triangle ``0 <= a_y <= a_x <= 1/2``. That
    triangle is covered by squares ``A`` of side ``eps = 1/32`` pixel, and the plane around
    each by squares ``B`` of the same grid; for ``a`` in ``A`` and ``b`` in ``B``, ``g(|z - a|)
    <= g(dist(z, A))`` (non-increasing ``g``), so ``Phi(a, b) <= U(A, B) = sum_z g(dist(z,
    A)) g(dist(z, B))``, and ``|a - b|`` is at most the centres' distance plus ``eps
    sqrt 2``. Entry ``j`` is the maximum of ``U`` over the square pairs whose largest
    distance is at least ``j step``; pairs farther than ``2 R`` apart have ``Phi = 0``.

    Args:
        sigma: kernel bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).

    Returns:
        ``(T, step)``: float64 (n,) read-only table (``T[j]`` for ``delta >= j step``; the
        last entry is 0) and the step, pixels.
    """
    sigma, truncate = check_kernel(sigma, truncate)
    return _envelope(sigma, truncate)


@functools.lru_cache(maxsize=8)
def _envelope(sigma: float, truncate: float) -> tuple[np.ndarray, float]:
    norm, tail, c2 = cut_gaussian_constants(sigma, truncate)
    radius = truncate * sigma
    k = _SQ_PER_PX
    q_max = int(math.ceil((radius + 1.0) * k)) + 2
    tab = _square_gauss_table(sigma, norm, tail, c2, k, q_max)
    step = _STEP * sigma
    bins = np.zeros(int(math.ceil((2.0 * radius + 2.0 * math.sqrt(2.0) / k) / step)) + 2)
    _overlap_bins(tab, q_max, k, radius, step, bins)
    table = np.append(np.maximum.accumulate(bins[::-1])[::-1] * (1.0 + 1e-9), 0.0)
    table.setflags(write=False)
    return table, step


# --------------------------------------------------------------------------- the bound
@kernel
def _event_motions(bearings, t, wx, wy, wz, half, fx, fy, cx, cy, radius, width, height,
                   ux, uy, jac, brem, reach, inside):
    """Per event: centre position (ux, uy), Jacobian ``jac`` (N, 2, 3), remainder ``brem =
    1.5 h^2 b_i``, displacement bound ``reach = h sum_col |G_col| + brem`` (pixels) and
    whether it can reach a pixel (``inside``). Returns False when a cone reaches pi/2."""
    sq3h = _SQRT3 * half
    for i in range(t.shape[0]):
        ok, x, y, j0x, j0y, j0z, j1x, j1y, j1z, ai, bi = _event_expansion(
            bearings, i, t[i], wx, wy, wz, sq3h, fx, fy, cx, cy)
        if not ok:
            return False
        ux[i] = x
        uy[i] = y
        jac[i, 0, 0] = j0x
        jac[i, 0, 1] = j0y
        jac[i, 0, 2] = j0z
        jac[i, 1, 0] = j1x
        jac[i, 1, 1] = j1y
        jac[i, 1, 2] = j1z
        br = 1.5 * half * half * bi * (1.0 + 1e-12)
        brem[i] = br
        rr = half * (math.hypot(j0x, j1x) + math.hypot(j0y, j1y) + math.hypot(j0z, j1z)) * (1.0 + 1e-12) + br
        reach[i] = rr
        inside[i] = (x + rr + radius > 0.0 and x - rr - radius < width - 1.0
                     and y + rr + radius > 0.0 and y - rr - radius < height - 1.0)
    return True


@kernel
def _cell_bound(dx, dy, dt, de, n, vcx, vcy, rad, table, step):
    """``(F_k(Q), R_k(v_Q))`` (module docstring, P3-P4) of the cell with centre
    ``(vcx, vcy)`` and radius ``rad`` (pixels per s), without the factor 2."""
    last = table.shape[0] - 1
    ub = 0.0
    pv = 0.0
    for q in range(n):
        ex = dx[q] + dt[q] * vcx
        ey = dy[q] + dt[q] * vcy
        dd = math.sqrt(ex * ex + ey * ey) - de[q]
        dm = dd - abs(dt[q]) * rad
        if dm < 0.0:
            dm = 0.0
        idx = int(dm / step)
        if idx < last:
            ub += table[idx]
            if dd < 0.0:
                dd = 0.0
            idx = int(dd / step)
            if idx < last:
                pv += table[idx]
    return ub, pv


@kernel
def _tile_search(dx, dy, dt, de, n, vx, vy, table, step, levels, budget, cxs, cys, ubs, dep):
    """``(U_k, cells evaluated)`` of one tile (module docstring, P4), best first: its ``n``
    pairs ``(dx, dy, dt, de)`` (pixels; s; pixels), the flow rectangle ``[-vx, vx] x [-vy,
    vy]`` (pixels per s), cells at most ``levels`` splits deep, at most ``budget`` cell
    bounds. The float64 scratch arrays (cell centres, bounds, depths) hold ``budget + 8``."""
    ub, best = _cell_bound(dx, dy, dt, de, n, 0.0, 0.0, math.sqrt(vx * vx + vy * vy) * (1.0 + 1e-12),
                           table, step)
    cxs[0] = 0.0
    cys[0] = 0.0
    ubs[0] = ub
    dep[0] = 0.0
    ncell = 1
    evals = 1
    cap = cxs.shape[0]
    while True:
        top = -1.0
        c_top = 0
        for c in range(ncell):
            if ubs[c] > top:
                top = ubs[c]
                c_top = c
        if (top <= best * (1.0 + 1e-3) or dep[c_top] >= levels or evals + 4 > budget
                or ncell + 3 > cap):
            return top, evals
        x = cxs[c_top]
        y = cys[c_top]
        d = dep[c_top] + 1.0
        hx = vx * 0.5 ** d  # the children's half-sides
        hy = vy * 0.5 ** d
        rad = math.sqrt(hx * hx + hy * hy) * (1.0 + 1e-12)
        slot = c_top  # the first child takes the parent's place, the others are appended
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                ccx = x + sx * hx
                ccy = y + sy * hy
                u, pv = _cell_bound(dx, dy, dt, de, n, ccx, ccy, rad, table, step)
                evals += 1
                if pv > best:
                    best = pv
                cxs[slot] = ccx
                cys[slot] = ccy
                ubs[slot] = u
                dep[slot] = d
                slot = ncell
                ncell += 1
        ncell -= 1  # the parent's place was reused


@kernel
def _pair_sum_kernel(ux, uy, jac, brem, reach, t, inside, width, height, tile, radius, half,
                     table, step, levels, budget, bx, by, bt, be, cxs, cys, ubs, dep):
    """``(sum_k U_k, |I|, cells evaluated, pairs needed)`` (module docstring, B1 without the
    factor 2 and ``E_max``). ``bx, by, bt, be``: pair scratch; when a tile has more pairs
    than they hold, returns ``sum = -1`` and the count needed in the last field. ``cxs, cys,
    ubs, dep``: the flow search's scratch (:func:`_tile_search`)."""
    n = ux.shape[0]
    # spatial hash over the image plus a margin; positions are clamped into it, which
    # never increases a cell distance, so no pair within reach is missed
    ncx = (width + 2 * _MARGIN + _HASH - 1) // _HASH
    ncy = (height + 2 * _MARGIN + _HASH - 1) // _HASH
    key = np.empty(n, np.int64)
    count = np.zeros(ncx * ncy + 1, np.int64)
    r_max = 0.0
    n_in = 0
    for i in range(n):
        if not inside[i]:
            key[i] = -1
            continue
        n_in += 1
        gx = min(max(int(math.floor((ux[i] + _MARGIN) / _HASH)), 0), ncx - 1)
        gy = min(max(int(math.floor((uy[i] + _MARGIN) / _HASH)), 0), ncy - 1)
        key[i] = gy * ncx + gx
        count[key[i] + 1] += 1
        if reach[i] > r_max:
            r_max = reach[i]
    for c in range(ncx * ncy):
        count[c + 1] += count[c]
    start = count.copy()
    order = np.empty(n_in, np.int64)
    rank = np.full(n, -1, np.int64)
    for i in range(n):
        if key[i] >= 0:
            order[start[key[i]]] = i
            rank[i] = start[key[i]]
            start[key[i]] += 1
    nc = int(math.ceil((2.0 * radius + 2.0 * r_max) / _HASH))
    tc = tile // _HASH
    ntx = (ncx + tc - 1) // tc
    nty = (ncy + tc - 1) // tc
    cap = bx.shape[0]
    zero_at = (table.shape[0] - 1) * step  # T is 0 from here (its last entry)
    jt = np.zeros((2, 3))
    total = 0.0
    evals = 0
    for ty in range(nty):
        for tx in range(ntx):
            # the tile's flow matrix: least squares G_i ~ t_i J over its events
            jt[:, :] = 0.0
            w2 = 0.0
            for gy in range(ty * tc, min(ncy, ty * tc + tc)):
                for gx in range(tx * tc, min(ncx, tx * tc + tc)):
                    c = gy * ncx + gx
                    for a in range(count[c], count[c + 1]):
                        i = order[a]
                        ti = t[i]
                        w2 += ti * ti
                        for r in range(2):
                            for q in range(3):
                                jt[r, q] += ti * jac[i, r, q]
            if w2 > 0.0:
                for r in range(2):
                    for q in range(3):
                        jt[r, q] /= w2
            vx = half * (abs(jt[0, 0]) + abs(jt[0, 1]) + abs(jt[0, 2])) * (1.0 + 1e-12)
            vy = half * (abs(jt[1, 0]) + abs(jt[1, 1]) + abs(jt[1, 2])) * (1.0 + 1e-12)
            vr = math.sqrt(vx * vx + vy * vy)
            m = 0
            for gy in range(ty * tc, min(ncy, ty * tc + tc)):
                for gx in range(tx * tc, min(ncx, tx * tc + tc)):
                    c = gy * ncx + gx
                    for a in range(count[c], count[c + 1]):
                        i = order[a]
                        for hy in range(max(0, gy - nc), min(ncy, gy + nc + 1)):
                            for hx in range(max(0, gx - nc), min(ncx, gx + nc + 1)):
                                cc = hy * ncx + hx
                                for b in range(count[cc], count[cc + 1]):
                                    k = order[b]
                                    if rank[k] <= a:
                                        continue
                                    ddx = ux[i] - ux[k]
                                    ddy = uy[i] - uy[k]
                                    d = math.sqrt(ddx * ddx + ddy * ddy)
                                    if d - reach[i] - reach[k] >= 2.0 * radius:
                                        continue
                                    dti = t[i] - t[k]
                                    e = 0.0  # h sum_col |E_col|, E = G_i - G_k - dt J
                                    for q in range(3):
                                        e += math.hypot(jac[i, 0, q] - jac[k, 0, q] - dti * jt[0, q],
                                                        jac[i, 1, q] - jac[k, 1, q] - dti * jt[1, q])
                                    e = half * e * (1.0 + 1e-12) + brem[i] + brem[k]
                                    # every cell's distance is >= d - |dt| |v|_max - e (a cell's
                                    # centre norm plus its radius is at most the rectangle's
                                    # half-diagonal): no term anywhere from the envelope's zero
                                    if d - abs(dti) * vr - e >= zero_at:
                                        continue
                                    if m < cap:
                                        bx[m] = ddx
                                        by[m] = ddy
                                        bt[m] = dti
                                        be[m] = e
                                    m += 1
            if m > cap:
                return -1.0, n_in, evals, m
            if m == 0:
                continue
            u, ev = _tile_search(bx, by, bt, be, m, vx, vy, table, step, levels, budget,
                                 cxs, cys, ubs, dep)
            total += u
            evals += ev
    return total, n_in, evals, 0


class PairBounder:
    """Pair-coupled upper bounds of the continuous image's sum of squares over boxes
    (module docstring, B1).

    Args:
        problem: the window.
        sigma: kernel bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).
        tile: tile side, pixels (one of 4, 8, 16, 32, 64).
        levels: the deepest a tile's flow cell is split (>= 0).
        budget: flow cells bounded per tile at most (>= 1).

    Raises:
        InputError: a bad setting; a bad box in :meth:`sos`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 tile: int = 16, levels: int = 8, budget: int = 32) -> None:
        self._table, self._step = pair_overlap_envelope(sigma, truncate)
        check_tile(tile)
        for name, v, lo in (("levels", levels, 0), ("budget", budget, 1)):
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise InputError(f"{name} must be an integer >= {lo}; got {v!r}")
        self.problem = problem
        self.sigma = float(sigma)
        self.radius = float(truncate) * self.sigma
        self.tile = int(tile)
        self.levels = int(levels)
        self.budget = int(budget)
        self._e_max = self_energy_max(sigma, truncate)
        n = problem.n_events
        self._ux, self._uy = np.empty(n), np.empty(n)
        self._jac = np.empty((n, 2, 3))
        self._brem, self._reach = np.empty(n), np.empty(n)
        self._inside = np.empty(n, np.bool_)
        self._pairs = tuple(np.empty(1 << 16) for _ in range(4))
        self._cells = tuple(np.empty(self.budget + 8) for _ in range(4))
        self.evaluations = 0
        self.cells = 0  # flow cells evaluated, all boxes

    def sos(self, centre, half: float) -> float:
        """Upper bound of the sum of squares ``S`` over the cube ``centre + [-half, half]^3``
        (rad/s); ``inf`` when some event's cone reaches 90 degrees from the optical axis."""
        c, h = _check_box(centre, half)
        p = self.problem
        cam = p.camera
        self.evaluations += 1
        if not _event_motions(p.bearings, p.t, c[0], c[1], c[2], h, cam.fx, cam.fy, cam.cx,
                              cam.cy, self.radius, cam.width, cam.height, self._ux, self._uy,
                              self._jac, self._brem, self._reach, self._inside):
            return math.inf
        while True:
            total, n_in, cells, need = _pair_sum_kernel(
                self._ux, self._uy, self._jac, self._brem, self._reach, p.t, self._inside,
                cam.width, cam.height, self.tile, self.radius, h, self._table, self._step,
                self.levels, self.budget, *self._pairs, *self._cells)
            if total >= 0.0:
                break
            self._pairs = tuple(np.empty(int(need * 1.25) + 1) for _ in range(4))
        self.cells += int(cells)
        return (n_in * self._e_max + 2.0 * total) * (1.0 + 1e-12)
