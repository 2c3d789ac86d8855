"""A pair-coupled upper bound of the continuous-image contrast's sum of squares (CMBnB1).

The per-event bounds of :mod:`cm_bnb_ros.core.bounds.continuous` let every event sit
anywhere in its disc independently of the others. Two events that take part in the
contrast together (they are close on the image) are constrained far more jointly: their
*relative* displacement over a box is ``(t_i - t_k)`` times the flow plus a small remainder.
This bound writes the sum of squares over pairs of events and lets the pairs of one image
tile share one 2-D flow; everything else is a rigorous remainder.

Notation as in :mod:`cm_bnb_ros.core.bounds.taylor`: box ``B = c + [-h, h]^3`` (rad/s),
``w = c + d``; event ``i`` at time ``t_i`` is warped to ``u_i(w)``; ``g`` is the C1 cut
Gaussian (non-negative, non-increasing in the distance, 0 from ``R = truncate * sigma``);
``g_ij = g(|x_j - u_i(w)|)`` over the pixel centres ``x_j`` of the ``W x H`` grid.

(P1) Pairs. ``S = sum_j H_j^2 = sum_i E_i + 2 sum_{i < k} T_ik`` with ``E_i = sum_j g_ij^2``
and ``T_ik = sum_j g_ij g_kj`` (all terms non-negative). An event whose every possible
position is at least ``R`` from every pixel centre has ``g_ij = 0`` and drops out; the
others (set ``I``) have ``E_i <= E_max`` (:func:`~cm_bnb_ros.core.bounds.continuous.
self_energy_max`). The pixel centres are lattice points, so ``T_ik <= Phi(u_i, u_k) =
sum_{z in Z^2} g(|z - u_i|) g(|z - u_k|) <= T(|u_i - u_k|)``, ``T`` the overlap envelope of
:func:`~cm_bnb_ros.core.bounds.pair_envelope.pair_overlap_envelope` (non-increasing; 0 from ``2
R``, where no point is within ``R`` of both).

(P2) Motion. ``u_i(c + d) = u_i(c) + G_i d + r_i`` with ``G_i`` the exact 2x3 Jacobian at
``c`` and ``|r_i| <= b_i |d|^2 / 2 <= 1.5 h^2 b_i`` (Taylor's formula with integral
remainder; ``b_i >= |D_e^2 u_i|`` over the box, proved in
:mod:`cm_bnb_ros.core.bounds.taylor`, which also refuses boxes whose cones reach
``pi/2``). For a pair, ``D(w) = u_i(w) - u_k(w) = D + M d + r_i - r_k`` with ``D = D(c)``,
``M = G_i - G_k``.

(P2') The pair's second-order terms nearly cancel, so one order more is kept. With
``H_i`` the exact second derivatives of ``u_i`` at ``c`` and ``c_i >= |D_e^3 u_i|`` over the
box (both from :mod:`cm_bnb_ros.core.bounds._warp_hessian`, proved there), ``r_i = d^T H_i d / 2 +
s_i`` with ``|s_i| <= c_i |d|^3 / 6 <= (sqrt(3) / 2) h^3 c_i`` (Taylor's formula one order
further). Each ``|d_a d_b| <= h^2``, so ``|r_i - r_k| <= q_ik = h^2 / 2 |(sum_ab |(H_i -
H_k)_x,ab|, sum_ab |(H_i - H_k)_y,ab|)| + (sqrt(3) / 2) h^3 (c_i + c_k)``, with ``1e-9 (sum
|H_i| + sum |H_k|) h^2 / 2`` added against rounding in ``H``. The remainder used is the
smaller of ``q_ik`` and ``1.5 h^2 (b_i + b_k)``; an event's own displacement bound takes the
smaller of its two forms likewise. (The kernel skips ``q_ik`` where ``1.5 h^2 (b_i + b_k)
<= 1e-3`` px: it could gain little there.)

(P3) A tile's shared flow. The pair belongs to the tile (``s x s`` pixels) holding the
centre position ``u(c)`` of whichever of its events comes first in a fixed order. For any
2x3 matrix ``J_k`` of tile ``k`` (the least-squares fit of ``G_i ~ t_i J_k`` over its
events) put ``v = J_k d``: ``v`` lies in the rectangle ``V_k = [-h |J_k,0|_1, h |J_k,0|_1]
x [-h |J_k,1|_1, h |J_k,1|_1]`` (rows' 1-norms). With ``dt = t_i - t_k`` and ``E = M - dt
J_k``, ``M d = dt v + E d`` and ``|E d| <= h sum_col |E_col|``, so ``|D(w)| >= |D + dt v| -
e`` with ``e = h sum_col |E_col| + min(q_ik, 1.5 h^2 (b_i + b_k))``. Hence at every ``w``
of ``B`` the tile's pair terms sum to at most ``R_k(v) = sum_pairs T(max(|D + dt v| - e, 0))`` at
``v = J_k (w - c)``, and ``S <= |I| E_max + 2 sum_k max_{v in V_k} R_k(v)`` (B1).

(P4) The flow search. On a cell ``Q`` of ``V_k`` (centre ``v_Q``, half-sides ``(q_x,
q_y)``), each coordinate of ``D + dt v`` ranges over an interval of half-width ``|dt| q``
about that of ``(e_x, e_y) = D + dt v_Q``, so ``|D + dt v| >= delta_Q = |(max(|e_x| - |dt|
q_x, 0), max(|e_y| - |dt| q_y, 0))|`` there (the exact minimum over the cell), and ``R_k <=
F_k(Q) = sum_pairs T(max(delta_Q - e, 0))``. Each tile's cells partition ``V_k`` at every
step, so ``U_k = max_Q F_k(Q)`` is at least ``max_{V_k} R_k``. The search is best first:
the cell of largest ``F_k`` is split into quarters (a child lies inside its parent, so its
minimum distance is no smaller and its ``F_k`` no larger) until that bound is within 0.1 %
of the largest ``R_k`` seen at a cell centre (then no split can lower ``U_k`` by more), the
cell is ``levels`` splits deep, or ``budget`` cells have been bounded. ``T`` is looked up
at ``floor(x / step)`` (a smaller argument: a larger value). A pair whose ``delta`` over
the whole rectangle ``V_k``, less ``e``, is at or beyond the envelope's zero gets no term
in any cell (every ``delta_Q`` is at least that) and is left out. A far pair, whose term
over the whole rectangle ``T(max(delta_V - e, 0))`` is at most 1 % of ``T(0)``, is bounded
by that term in every cell and added outside the search: ``U_k`` = the far pairs' terms +
``max_Q`` of the others' ``F_k(Q)``, at least ``max_{V_k} R_k`` still (a sum of maxima bounds
the maximum of a sum); it costs ~0.5 % of the bound and saves ~40 % of its time. The sum is
inflated by a relative 1e-12 against rounding.

At a point box (``h = 0``) the bound is ``|I| E_max + 2 sum T(|D|)``: not the contrast
(``T`` is an envelope over the lattice phase, ``E_max`` over the event's own), so it is
meant to be combined with the mass-coupled bound, which is exact there (the
branch-and-bound takes the smaller sum of squares). A child's bound can exceed its
parent's (it is expanded about another centre, and the search is budgeted); the
branch-and-bound caps every child at its parent's bound.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds._warp_hessian import _third_derivative_bound, _warp_hessian
from cm_bnb_ros.core.bounds.continuous import self_energy_max
from cm_bnb_ros.core.bounds.settings import check_tile
from cm_bnb_ros.core.bounds.taylor import _event_expansion
from cm_bnb_ros.core.bounds.geometry import _SQRT3, _check_box
from cm_bnb_ros.core.model.images import DEFAULT_TRUNCATE
from cm_bnb_ros.core.bounds.pair_envelope import pair_overlap_envelope
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["PairBounder"]

_HASH = 4  # pixel side of the spatial hash cells
_MARGIN = 8  # hash grid margin around the image, pixels
_Q_MIN = 1e-3  # pixels: where 1.5 h^2 (b_i + b_k) is below this, the pair's q_ik is not computed
_FAR_SHARE = 0.01  # a pair whose term over the whole flow rectangle is <= this x T(0) skips the search


# --------------------------------------------------------------------------- the bound
@kernel
def _event_motions(bearings, t, wx, wy, wz, half, fx, fy, cx, cy, radius, width, height,
                   ux, uy, jac, hess, habs, brem, r3, reach, inside):
    """Per event: centre position (ux, uy), Jacobian ``jac`` (N, 2, 3), exact second
    derivatives ``hess`` (N, 2, 9) and the sum of their magnitudes ``habs`` (N,; the pair
    remainder's rounding term), remainders ``brem = 1.5 h^2 b_i`` (P2) and ``r3 = (sqrt 3 /
    2) h^3 c_i`` (P2'), displacement bound ``reach = h sum_col |G_col| + min(brem,
    q_i + r3)`` (pixels) and whether it can reach a pixel (``inside``). Returns False when
    a cone reaches pi/2."""
    sq3h = _SQRT3 * half
    hh = 0.5 * half * half
    for i in range(t.shape[0]):
        ok, x, y, j0x, j0y, j0z, j1x, j1y, j1z, ai, bi, one = _event_expansion(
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
        ti = t[i]
        _warp_hessian(bearings[i], ti, wx, wy, wz, fx, fy, hess[i])
        br = 1.5 * half * half * bi * (1.0 + 1e-12)
        brem[i] = br
        r3[i] = 0.5 * _SQRT3 * half ** 3 * _third_derivative_bound(ti, one, max(fx, fy)) * (1.0 + 1e-12)
        qx = 0.0
        qy = 0.0
        for m in range(9):
            qx += abs(hess[i, 0, m])
            qy += abs(hess[i, 1, m])
        habs[i] = qx + qy
        qi = hh * (math.hypot(qx, qy) + 1e-9 * (qx + qy))
        rr = (half * (math.hypot(j0x, j1x) + math.hypot(j0y, j1y) + math.hypot(j0z, j1z)) * (1.0 + 1e-12)
              + min(br, qi + r3[i]))
        reach[i] = rr
        inside[i] = (x + rr + radius > 0.0 and x - rr - radius < width - 1.0
                     and y + rr + radius > 0.0 and y - rr - radius < height - 1.0)
    return True


@kernel
def _term(dist, table, step):
    """``T(max(dist, 0))`` read from the envelope table (``floor(x / step)``: a smaller
    argument, a larger value), 0 from its last entry."""
    idx = int(max(dist, 0.0) / step)
    return table[idx] if idx < table.shape[0] - 1 else 0.0


@kernel
def _cell_bound(dx, dy, dt, de, n, vcx, vcy, hx, hy, table, step):
    """``(F_k(Q), R_k(v_Q))`` (module docstring, P3-P4) of the cell with centre
    ``(vcx, vcy)`` and half-sides ``(hx, hy)`` (pixels per s), without the factor 2."""
    ub = 0.0
    pv = 0.0
    for q in range(n):
        ex = dx[q] + dt[q] * vcx
        ey = dy[q] + dt[q] * vcy
        adt = abs(dt[q])
        mx = max(abs(ex) - adt * hx, 0.0)
        my = max(abs(ey) - adt * hy, 0.0)
        u = _term(math.sqrt(mx * mx + my * my) - de[q], table, step)
        if u > 0.0:  # the centre is no nearer than the cell's nearest point: else its term is 0 too
            ub += u
            pv += _term(math.sqrt(ex * ex + ey * ey) - de[q], table, step)
    return ub, pv


@kernel
def _tile_search(dx, dy, dt, de, n, vx, vy, table, step, levels, budget, cxs, cys, ubs, dep):
    """``(U_k, cells evaluated)`` of one tile (module docstring, P4), best first: its ``n``
    pairs ``(dx, dy, dt, de)`` (pixels; s; pixels), the flow rectangle ``[-vx, vx] x [-vy,
    vy]`` (pixels per s), cells at most ``levels`` splits deep, at most ``budget`` cell
    bounds. The float64 scratch arrays (cell centres, bounds, depths) hold ``budget + 8``."""
    ub, best = _cell_bound(dx, dy, dt, de, n, 0.0, 0.0, vx, vy, table, step)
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
        slot = c_top  # the first child takes the parent's place, the others are appended
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                ccx = x + sx * hx
                ccy = y + sy * hy
                u, pv = _cell_bound(dx, dy, dt, de, n, ccx, ccy, hx * (1.0 + 1e-12), hy * (1.0 + 1e-12),
                                    table, step)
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


def _tile_grid(width: int, height: int, tile: int) -> tuple[int, int, int, int]:
    """``(ncx, ncy, ntx, nty)``: the spatial hash's cells (``_HASH`` pixels, covering the
    image plus ``_MARGIN`` pixels on each side) and the tiles of :func:`_pair_sum_kernel`
    (``tile // _HASH`` hash cells a side; tile ``kt`` is row ``kt // ntx``, column ``kt %
    ntx``)."""
    ncx = (width + 2 * _MARGIN + _HASH - 1) // _HASH
    ncy = (height + 2 * _MARGIN + _HASH - 1) // _HASH
    tc = tile // _HASH
    return ncx, ncy, (ncx + tc - 1) // tc, (ncy + tc - 1) // tc


@kernel
def _pair_hash(ux, uy, reach, inside, ncx, ncy, count, rank):
    """The spatial hash of the events that can reach a pixel (``inside``): ``count``
    (int64, ``ncx * ncy + 1``) receives each hash cell's first slot, ``rank`` (int64, n)
    each event's slot (-1: not hashed); returns ``(order, |I|, largest reach)``, ``order``
    the events by slot. Positions are clamped into the grid, which never increases a cell
    distance, so no pair within reach is missed."""
    n = ux.shape[0]
    key = np.empty(n, np.int64)
    count[:] = 0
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
    rank[:] = -1
    for i in range(n):
        if key[i] >= 0:
            order[start[key[i]]] = i
            rank[i] = start[key[i]]
            start[key[i]] += 1
    return order, n_in, r_max


@kernel
def _tile_members(count, order, ncx, ncy, tx, ty, tc, out):
    """Write the hashed events of tile ``(tx, ty)`` (its ``tc x tc`` hash cells of the
    hash of :func:`_pair_hash`) into ``out`` in slot order; returns how many."""
    m = 0
    for gy in range(ty * tc, min(ncy, ty * tc + tc)):
        for gx in range(tx * tc, min(ncx, tx * tc + tc)):
            c = gy * ncx + gx
            for a in range(count[c], count[c + 1]):
                out[m] = order[a]
                m += 1
    return m


@kernel
def _pair_sum_kernel(ux, uy, jac, hess, habs, brem, r3, reach, t, count, order, rank, members,
                     r_max, ncx, ncy, ntx, nty, tile, radius, half, table, step, levels, budget,
                     far_share, k0, k1, bx, by, bt, be, cxs, cys, ubs, dep):
    """``(sum_k U_k, cells evaluated, pairs needed)`` (module docstring, B1 without the
    factor 2 and ``E_max``) over the tiles ``k0 <= kt < k1`` (the grid and numbering of
    :func:`_tile_grid`; the sum over all tiles is the whole image's), with the hash of
    :func:`_pair_hash` (``count``, ``order``, ``rank``, the largest reach ``r_max``);
    ``members``: scratch of ``order``'s length for one tile's events (:func:`_tile_members`).
    ``bx, by, bt, be``: pair scratch; when a tile has more pairs than they hold, returns
    ``sum = -1`` and the count needed in the last field. ``cxs, cys, ubs, dep``: the flow
    search's scratch (:func:`_tile_search`)."""
    tc = tile // _HASH
    cap = bx.shape[0]
    zero_at = (table.shape[0] - 1) * step  # T is 0 from here (its last entry)
    jt = np.zeros((2, 3))
    hh = 0.5 * half * half
    far = far_share * table[0]
    fixed = 0.0  # the far pairs' terms (all tiles)
    total = 0.0
    evals = 0
    for kt in range(max(k0, 0), min(k1, ntx * nty)):
        ty = kt // ntx
        tx = kt % ntx
        nm = _tile_members(count, order, ncx, ncy, tx, ty, tc, members)
        # the tile's flow matrix: least squares G_i ~ t_i J over its events
        jt[:, :] = 0.0
        w2 = 0.0
        for s in range(nm):
            i = members[s]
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
        m = 0
        for s in range(nm):
            i = members[s]
            a = rank[i]  # its slot: partners of a later slot are its pairs
            # the hash cells of every partner within reach (floor and the clamp
            # are monotone, so a clamped partner's cell is in the clamped range)
            rho = 2.0 * radius + reach[i] + r_max
            hx0 = min(max(int(math.floor((ux[i] - rho + _MARGIN) / _HASH)), 0), ncx - 1)
            hx1 = min(max(int(math.floor((ux[i] + rho + _MARGIN) / _HASH)), 0), ncx - 1)
            hy0 = min(max(int(math.floor((uy[i] - rho + _MARGIN) / _HASH)), 0), ncy - 1)
            hy1 = min(max(int(math.floor((uy[i] + rho + _MARGIN) / _HASH)), 0), ncy - 1)
            for hy in range(hy0, hy1 + 1):
                for hx in range(hx0, hx1 + 1):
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
                        rem = brem[i] + brem[k]
                        if rem > _Q_MIN:  # else q_ik cannot gain much (P2')
                            qx = 0.0
                            qy = 0.0
                            for q in range(9):
                                qx += abs(hess[i, 0, q] - hess[k, 0, q])
                                qy += abs(hess[i, 1, q] - hess[k, 1, q])
                            rem = min(rem, hh * (math.hypot(qx, qy) + 1e-9 * (habs[i] + habs[k]))
                                      + r3[i] + r3[k])
                        e = half * e * (1.0 + 1e-12) + rem
                        # every cell lies in the rectangle, so its distance is at
                        # least the rectangle's (P4): no term anywhere from the
                        # envelope's zero
                        adt = abs(dti)
                        mx = max(abs(ddx) - adt * vx, 0.0)
                        my = max(abs(ddy) - adt * vy, 0.0)
                        dr = math.sqrt(mx * mx + my * my) - e
                        if dr >= zero_at:
                            continue
                        # a far pair's term is small in every cell: bound it by its
                        # term over the whole rectangle, outside the search
                        u = _term(dr, table, step)
                        if u <= far:
                            fixed += u
                            continue
                        if m < cap:
                            bx[m] = ddx
                            by[m] = ddy
                            bt[m] = dti
                            be[m] = e
                        m += 1
        if m > cap:
            return -1.0, evals, m
        if m == 0:
            continue
        u, ev = _tile_search(bx, by, bt, be, m, vx, vy, table, step, levels, budget,
                             cxs, cys, ubs, dep)
        total += u
        evals += ev
    return total + fixed, evals, 0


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
        ConfigError: a tile side not in :data:`~cm_bnb_ros.core.bounds.settings.PAIR_TILES`.
        InputError: another bad setting; a bad box in :meth:`sos`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 tile: int = 16, levels: int = 8, budget: int = 64) -> None:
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
        self._far = _FAR_SHARE
        self._e_max = self_energy_max(sigma, truncate)
        n = problem.n_events
        self._ux, self._uy = np.empty(n), np.empty(n)
        self._jac = np.empty((n, 2, 3))
        self._hess = np.empty((n, 2, 9))
        self._habs = np.empty(n)
        self._brem, self._r3, self._reach = np.empty(n), np.empty(n), np.empty(n)
        self._inside = np.empty(n, np.bool_)
        self._pairs = tuple(np.empty(1 << 16) for _ in range(4))
        self._cells = tuple(np.empty(self.budget + 8) for _ in range(4))
        self.evaluations = 0
        self.cells = 0  # flow cells evaluated, all boxes
        self.abandoned = 0  # bounds given up at their deadline (:meth:`sos`)

    def sos(self, centre, half: float, deadline: float = math.inf,
            clock: Callable[[], float] = time.perf_counter) -> float:
        """Upper bound of the sum of squares ``S`` over the cube ``centre + [-half, half]^3``
        (rad/s); ``inf`` when some event's cone reaches 90 degrees from the optical axis.

        The tiles are bounded one at a time; ``clock()`` is read before each and once it is
        past ``deadline`` (seconds, on ``clock``'s scale) the bound is abandoned and ``inf``
        returned (valid, and counted in :attr:`abandoned`): a search under a time limit
        overruns it by at most one tile's share of a bound."""
        c, h = _check_box(centre, half)
        p = self.problem
        cam = p.camera
        self.evaluations += 1
        if not _event_motions(p.bearings, p.t, c[0], c[1], c[2], h, cam.fx, cam.fy, cam.cx,
                              cam.cy, self.radius, cam.width, cam.height, self._ux, self._uy,
                              self._jac, self._hess, self._habs, self._brem, self._r3,
                              self._reach, self._inside):
            return math.inf
        ncx, ncy, ntx, nty = _tile_grid(cam.width, cam.height, self.tile)
        count = np.empty(ncx * ncy + 1, np.int64)
        rank = np.empty(p.n_events, np.int64)
        order, n_in, r_max = _pair_hash(self._ux, self._uy, self._reach, self._inside, ncx, ncy,
                                        count, rank)
        members = np.empty(n_in, np.int64)
        total = 0.0
        kt = 0
        while kt < ntx * nty:
            if clock() > deadline:
                self.abandoned += 1
                return math.inf
            part, cells, need = _pair_sum_kernel(
                self._ux, self._uy, self._jac, self._hess, self._habs, self._brem, self._r3,
                self._reach, p.t, count, order, rank, members, r_max, ncx, ncy, ntx, nty, self.tile,
                self.radius, h, self._table, self._step, self.levels, self.budget, self._far, kt,
                kt + 1, *self._pairs, *self._cells)
            if part < 0.0:  # the tile has more pairs than the scratch holds: grow it, redo it
                self._pairs = tuple(np.empty(int(need * 1.25) + 1) for _ in range(4))
                continue
            total += part
            self.cells += int(cells)
            kt += 1
        return (n_in * self._e_max + 2.0 * total) * (1.0 + 1e-12)
