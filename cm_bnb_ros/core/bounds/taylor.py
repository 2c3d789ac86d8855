"""A second-order (Taylor) upper bound of the continuous-image contrast over a box (CMBnB1).

The per-event bounds of :mod:`cm_bnb_ros.core.bounds.continuous` let every event sit at its
worst place for every pixel at once, so their slack is first order in the box size: at the
optimum of a real window it is ~1-2 % of the contrast per 0.01 rad/s. This bound keeps the
events' *exact* first-order motion, so first-order terms cancel between events, pixels and
the mean as they do in the true contrast; only a second-order remainder is bounded per
event. It is much tighter on small boxes (the tail of the search near the optimum) and
useless on large ones; the branch-and-bound takes the smaller of the two.

Notation. Box ``B = c + [-h, h]^3`` (rad/s), ``w = c + d``; event ``i`` with bearing ``b_i``
and time ``t_i`` is warped to ``u_i(w) = pi(v_i(w))``, ``v_i(w) = exp([w t_i]x) b_i`` (unit),
``pi(v) = (fx v_x / v_z + cx, fy v_y / v_z + cy)``; ``g`` the C1 cut Gaussian of
:mod:`cm_bnb_ros.core.model.images` (support radius ``R = truncate * sigma``);
``g_ij(w) = g(|x_j - u_i(w)|)``, ``H_j = sum_i g_ij``, ``mu = sum_j H_j / P``,
``C = sum_j H_j^2 / P - mu^2``.

Derivative bounds of the warp (for every ``w`` in ``B`` and unit ``e``)
----------------------------------------------------------------------
* ``|D_e v_i| <= |t_i|`` and ``|D_e^2 v_i| <= t_i^2``: along ``s -> w + s e`` the rotation is
  ``exp(X(s))`` with ``X' = t_i [e]x`` (``||X'|| = |t_i|``) and ``X'' = 0``; by Duhamel's
  formula ``d/ds e^X = int_0^1 e^{aX} X' e^{(1-a)X} da`` and, differentiating once more, the
  second derivative is a double integral of products ``e^{.} X' e^{.} X' e^{.}`` of total
  weight 1; every ``e^{.}`` is a rotation (norm 1).
* With ``rho = |(v_x, v_y)| / v_z <= rho_i = tan(theta_0 + alpha_i)`` over the box (the
  cone of :mod:`cm_bnb_ros.core.bounds.geometry`: axis angle ``theta_0`` from the optical axis,
  half-angle ``alpha_i = sqrt(3) h |t_i|``; the bound is refused when
  ``theta_0 + alpha_i`` reaches ``pi/2``): ``||d pi / d v|| <= f (1 + rho^2)``
  (``f = max(fx, fy)``; the matrix ``[I | -(X, Y)] / v_z`` has norm
  ``sqrt(1 + rho^2) / v_z`` and ``1 / v_z = sqrt(1 + rho^2)`` for a unit ``v``), and the
  second derivative of ``v_x / v_z`` has norm ``(|X| + sqrt(1 + X^2)) / v_z^2`` (likewise
  for y), so ``||d^2 pi|| <= f (1 + rho^2) sqrt(2) (rho + sqrt(1 + rho^2))``.
* Hence ``|D_e u_i| <= a_i = f (1 + rho_i^2) |t_i|`` and
  ``|D_e^2 u_i| <= b_i = f t_i^2 (1 + rho_i^2) (1 + sqrt(2) (rho_i + sqrt(1 + rho_i^2)))``,
  and ``|u_i(w) - u_i(c)| <= r_i = sqrt(3) h a_i`` (mean value theorem).

Remainder of one event at one pixel
-----------------------------------
``G(z) = g(|z|)`` is C1 and piecewise C2 (its Hessian jumps at ``|z| = R``); the eigenvalues
of its Hessian are ``g''(d)`` and ``g'(d) / d``. With the non-increasing envelopes
``phi1(d) >= sup_{s >= d} |g'(s)|`` and ``phi2(d) >= sup_{s >= d} max(|g''(s)|, |g'(s)| / s)``
(:func:`derivative_envelopes`) and ``dmin_ij = max(|x_j - u_i(c)| - r_i, 0)``,
``|D_e^2 g_ij| <= K_ij = phi2(dmin_ij) a_i^2 + phi1(dmin_ij) b_i`` almost everywhere on the
segment from ``c`` to ``w`` (chain rule: ``D_e^2 g = (D_e u)^T Hess G (D_e u) - grad G .
D_e^2 u``), and ``K_ij = 0`` when ``dmin_ij >= R``. Taylor's formula with integral remainder
(valid for C1 functions with a Lipschitz derivative) gives ``g_ij(w) = g_ij(c) + grad
g_ij(c) . d + e_ij`` with ``|e_ij| <= K_ij |d|^2 / 2 <= 1.5 h^2 K_ij``.

The bound
---------
Per pixel, ``H_j(w) = A_j + G_j . d + e_j`` with ``A_j = H_j(c)``, ``G_j = grad H_j(c)``
(exact, the analytic warp Jacobian of :mod:`cm_bnb_ros.core.objective._smooth_kernels`) and
``|e_j| <= rho_j = 1.5 h^2 sum_i K_ij``. So ``S(w) <= Sbar(d) = sum_j (|A_j + G_j . d| +
rho_j)^2`` and ``mu(w) >= mlo(d) = (sum_j A_j + (sum_j G_j) . d - sum_j rho_j) / P``. With
``m0 = max(mlo(0), 0)`` the tangent of the concave ``-x^2`` gives ``-mu^2 <= m0^2 - 2 m0
max(mlo(d), 0) <= m0^2 - 2 m0 mlo(d)``, so ``C(w) <= F(d) = Sbar(d) / P + m0^2 - 2 m0
mlo(d)``. ``F`` is convex in ``d`` (a sum of squares of non-negative convex functions plus
an affine one), so its maximum over the box is at one of the 8 corners: the bound is
``max_corners F`` (A1), inflated by a relative 1e-12 against rounding. At a point box
``h = 0``: ``rho = 0`` and ``F(0) = S / P - mu^2 = C`` (A2). A child's Taylor bound can exceed
its parent's (it is expanded about another point); the search caps every child at its
parent's bound. If some event's cone reaches ``pi/2`` the bound is ``inf``.

A floor without the pixel loop (:meth:`TaylorBounder.floor`)
------------------------------------------------------------
On boxes a little wider than those it is made for, the bound grows as ``h^4`` and is far
above the mass-coupled one (measured in ``bench/results/batched.md``); the search takes the
smaller, so it is cheaper to show that the bound cannot be the smaller than to compute
it. A lower bound of the bound ``max_k F(d_k)`` from the events' expansions alone:

* ``max_k F(d_k) >= mean_k F(d_k)`` over the 8 corners ``d_k = h (+-1, +-1, +-1)``, and
  ``sum_k d_k = 0``, so the corners' mean of ``mlo(d_k)`` is ``x = (sum_j A_j - sum_j
  rho_j) / P``; with ``Sbar(d) >= sum_j rho_j^2`` (``|.| >= 0``, ``rho >= 0``) and ``m0 =
  max(x, 0)``: ``F >= sum_j rho_j^2 / P + m0^2 - 2 m0 x = sum_j rho_j^2 / P - m0^2``.
* ``m0 <= max((sum_j A_j - sum_j rho_j) / P, 0)`` with ``sum_j A_j = sum_i sum_j g_ij(c)
  <= N L_max`` (an event's mass on the grid is at most the lattice maximum ``L_max`` of
  :func:`~cm_bnb_ros.core.bounds.continuous.lattice_mass_range`) and ``sum_j rho_j >= 1.5
  h^2 T`` for ``T`` below.
* Over square tiles ``t`` of pixels (``|t|`` pixels each), ``sum_j rho_j^2 >= sum_t
  (sum_{j in t} rho_j)^2 / |t|`` (Cauchy-Schwarz in each tile), and ``sum_{j in t} rho_j
  = 1.5 h^2 sum_{j in t} sum_i K_ij >= 1.5 h^2 R_t`` for any lower sum ``R_t >= 0``.
* ``R_t``: each event gives a share to every tile its disc of radius ``r_i + delta_L``
  meets, layer by layer: for ``0 = delta_0 < delta_1 < ... < delta_L < R`` every pixel of
  the tile within ``r_i + delta_l`` of ``u_i(c)`` has
  ``dmin_ij <= delta_l``, so it is one of the kernel's pixels and (the tables are
  non-increasing) ``K_ij >= K_i(delta_l) = phi2[k_l] a_i^2 + phi1[k_l] b_i`` with the
  kernel's index ``k_l`` of ``delta_l``. With ``n_l`` a lower count of those pixels (each
  row's span shrunk by a relative and an absolute 1e-9 against rounding), the share
  ``sum_l (n_l - n_{l-1}) K_i(delta_l)`` is at most event ``i``'s ``sum_{j in t} K_ij``
  (all terms are >= 0), and the tiles are disjoint.

Hence ``floor = (1.5 h^2)^2 S / P - m^2 <= max_k F(d_k)`` with ``S = sum_t R_t^2 / |t|``,
``T = sum_t R_t`` and ``m = max((N L_max - 1.5 h^2 T) / P, 0)``, at the cost of the
expansions and a few square roots per event (``inf`` where the bound is: a cone reaching
``pi/2``). Every term only grows as events are added, so the sum may stop as soon as the
floor reaches what it is asked to show.
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.objective._smooth_kernels import _chain, _rotate
from cm_bnb_ros.core.bounds.continuous import lattice_mass_range
from cm_bnb_ros.core.bounds.geometry import _check_box, _check_boxes, _check_threads, _map_boxes
from cm_bnb_ros.core.model.images import DEFAULT_TRUNCATE, check_kernel, cut_gaussian_constants
from cm_bnb_ros.core.model.problem import Problem

__all__ = ["TaylorBounder", "derivative_envelopes"]

_TABLE = 4096  # envelope table entries over [0, R]
_FINE = 8  # samples per table step
_SQRT2 = math.sqrt(2.0)
_SQRT3 = math.sqrt(3.0)


def derivative_envelopes(sigma: float, truncate: float = DEFAULT_TRUNCATE
                         ) -> tuple[np.ndarray, np.ndarray, float]:
    """Non-increasing upper envelopes of the kernel's derivatives, as lookup tables.

    With ``s = d / sigma``, ``q = s^2`` and the constants ``norm, tail`` of
    :func:`~cm_bnb_ros.core.model.images.cut_gaussian_constants`: ``g'(d) = (norm / sigma) s (tail -
    e^{-q/2})``, ``g'(d) / d = (norm / sigma^2)(tail - e^{-q/2})``, ``g''(d) = (norm / sigma^2)
    (tail + (q - 1) e^{-q/2})`` and ``g'''(d) = (norm / sigma^3) s (3 - q) e^{-q/2}`` inside the
    support (all 0 beyond it). Entry ``k`` of a table bounds the function's supremum over
    ``[k step, R]``: the maximum over samples ``step / 8`` apart from ``k step`` to ``R``
    (both included) plus the Lipschitz margin ``L step / 16`` (every point is within
    ``step / 16`` of a sample), with ``L = norm / sigma^2 >= max |g''|`` for ``|g'|`` and
    ``L = 1.5 norm / sigma^3`` for ``max(|g''|, |g'| / d)`` (``max |s (3 - q) e^{-q/2}| <
    1.4`` and ``|d/ds (e^{-q/2} - tail)| = s e^{-q/2} <= e^{-1/2}``).

    Args:
        sigma: bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).

    Returns:
        ``(phi1, phi2, step)``: float64 (4097,) tables (the last entry, at ``d = R``, holds
        the inside limit) and the step, pixels.
    """
    sigma, truncate = check_kernel(sigma, truncate)
    return _envelopes(sigma, truncate)


@functools.lru_cache(maxsize=16)
def _envelopes(sigma: float, truncate: float) -> tuple[np.ndarray, np.ndarray, float]:
    norm, tail, _ = cut_gaussian_constants(sigma, truncate)
    radius = truncate * sigma
    step = radius / _TABLE
    s = np.linspace(0.0, truncate, _TABLE * _FINE + 1)
    e = np.exp(-0.5 * s * s)
    g1 = (norm / sigma) * s * np.abs(tail - e)
    with np.errstate(divide="ignore", invalid="ignore"):
        g1_over_d = (norm / sigma ** 2) * np.abs(tail - e)
    g2 = (norm / sigma ** 2) * np.abs(tail + (s * s - 1.0) * e)
    f2 = np.maximum(g2, g1_over_d)
    suffix1 = np.maximum.accumulate(g1[::-1])[::-1][::_FINE]
    suffix2 = np.maximum.accumulate(f2[::-1])[::-1][::_FINE]
    fine = step / _FINE
    phi1 = suffix1 + (norm / sigma ** 2) * fine / 2.0
    phi2 = suffix2 + 1.5 * (norm / sigma ** 3) * fine / 2.0
    phi1.setflags(write=False)
    phi2.setflags(write=False)
    return phi1, phi2, step


@kernel
def _event_expansion(bearings, i, ti, wx, wy, wz, sq3h, fx, fy, cx, cy):
    """Event ``i``'s warp at the box centre and its derivative bounds (module docstring):
    ``(ok, x, y, dx/dw (3), dy/dw (3), a_i, b_i, 1 + rho_i^2)`` (pixels; pixels per rad/s;
    pixels per (rad/s)^2; 1), with ``sq3h = sqrt(3) h``; ``ok`` is False when the cone
    reaches pi/2."""
    phx, phy, phz = wx * ti, wy * ti, wz * ti
    vx, vy, vz, cc2, cc3 = _rotate(bearings[i, 0], bearings[i, 1], bearings[i, 2], phx, phy, phz)
    nrm = math.sqrt(vx * vx + vy * vy + vz * vz)
    if vz <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0
    theta = math.atan2(math.sqrt(vx * vx + vy * vy), vz) + sq3h * abs(ti)
    if theta >= 0.5 * math.pi - 1e-6:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0
    fmax = max(fx, fy)
    rmax = math.tan(theta) * (1.0 + 1e-12) + 1e-12
    one = 1.0 + rmax * rmax
    ai = abs(ti) * fmax * one
    bi = ti * ti * fmax * one * (1.0 + _SQRT2 * (rmax + math.sqrt(one)))
    vx /= nrm
    vy /= nrm
    vz /= nrm
    iz = 1.0 / vz
    x = fx * vx * iz + cx
    y = fy * vy * iz + cy
    j0x, j0y, j0z = _chain(ti, phx, phy, phz, cc2, cc3, fx * iz, 0.0, -fx * vx * iz * iz, vx, vy, vz)
    j1x, j1y, j1z = _chain(ti, phx, phy, phz, cc2, cc3, 0.0, fy * iz, -fy * vy * iz * iz, vx, vy, vz)
    return True, x, y, j0x, j0y, j0z, j1x, j1y, j1z, ai, bi, one


@kernel
def _taylor_fields(bearings, t, wx, wy, wz, half, fx, fy, cx, cy, sigma, radius, norm, tail, c2,
                   phi1, phi2, step, width, height, a_img, g_img, r_img, touched, mark):
    """Per pixel ``A_j`` (a_img (P,)), ``G_j`` (g_img (P, 3)) and ``sum_i K_ij`` (r_img (P,))
    at the box centre (module docstring). ``touched`` (int64 (P + 1,)): on entry and exit,
    ``touched[P]`` pixels listed first are the only non-zero ones (the others are 0 and
    stay so); ``mark`` (bool (P,)) flags them. Returns False when a cone reaches pi/2."""
    n_pix = a_img.shape[0]
    for a in range(touched[n_pix]):
        j = touched[a]
        a_img[j] = 0.0
        g_img[j, 0] = 0.0
        g_img[j, 1] = 0.0
        g_img[j, 2] = 0.0
        r_img[j] = 0.0
        mark[j] = False
    m = 0
    touched[n_pix] = 0
    sq3h = _SQRT3 * half
    inv_s2 = 1.0 / (sigma * sigma)
    last = phi1.shape[0] - 1
    for i in range(t.shape[0]):
        ok, x, y, j0x, j0y, j0z, j1x, j1y, j1z, ai, bi, _ = _event_expansion(
            bearings, i, t[i], wx, wy, wz, sq3h, fx, fy, cx, cy)
        if not ok:
            return False
        ri = ai * sq3h * (1.0 + 1e-12) + 1e-12
        reach = radius + ri
        x0 = max(0, int(math.ceil(x - reach)))
        x1 = min(width - 1, int(math.floor(x + reach)))
        y0 = max(0, int(math.ceil(y - reach)))
        y1 = min(height - 1, int(math.floor(y + reach)))
        for py in range(y0, y1 + 1):
            dy = py - y
            for px in range(x0, x1 + 1):
                dx = px - x
                d = math.sqrt(dx * dx + dy * dy)
                dmin = d - ri
                if dmin >= radius:
                    continue
                if dmin < 0.0:
                    dmin = 0.0
                k = min(int(dmin / step), last)
                j = py * width + px
                if not mark[j]:
                    mark[j] = True
                    touched[m] = j
                    m += 1
                r_img[j] += phi2[k] * ai * ai + phi1[k] * bi
                if d < radius:
                    q = d * d * inv_s2
                    e = math.exp(-0.5 * q)
                    a_img[j] += norm * (e - tail * (1.0 + 0.5 * (c2 - q)))
                    kk = norm * inv_s2 * (e - tail)
                    g_img[j, 0] += kk * (dx * j0x + dy * j1x)
                    g_img[j, 1] += kk * (dx * j0y + dy * j1y)
                    g_img[j, 2] += kk * (dx * j0z + dy * j1z)
        touched[n_pix] = m
    return True


@kernel
def _taylor_corners(a_img, g_img, r_img, touched, half):
    """``max`` over the 8 corners of ``F(d)`` (module docstring); ``rho = 1.5 h^2 r_img``;
    only the ``touched`` pixels (see _taylor_fields) are non-zero."""
    n_pix = a_img.shape[0]
    p = float(n_pix)
    scale = 1.5 * half * half
    sa = 0.0
    sg0 = sg1 = sg2 = 0.0
    sr = 0.0
    sums = np.zeros(8)
    for idx in range(touched[n_pix]):
        j = touched[idx]
        a = a_img[j]
        ga, gb, gc = g_img[j, 0] * half, g_img[j, 1] * half, g_img[j, 2] * half
        rho = scale * r_img[j]
        sa += a
        sg0 += ga
        sg1 += gb
        sg2 += gc
        sr += rho
        for k in range(8):
            v = a + (ga if k & 1 else -ga) + (gb if k & 2 else -gb) + (gc if k & 4 else -gc)
            v = abs(v) + rho
            sums[k] += v * v
    m0 = max((sa - sr) / p, 0.0)
    best = -math.inf
    for k in range(8):
        dmu = (sg0 if k & 1 else -sg0) + (sg1 if k & 2 else -sg1) + (sg2 if k & 4 else -sg2)
        mlo = (sa + dmu - sr) / p
        f = sums[k] / p + m0 * m0 - 2.0 * m0 * mlo
        if f > best:
            best = f
    return best


#: The floor's layers (:meth:`TaylorBounder.floor`), in sigmas (those below the cut are used).
_FLOOR_LAYERS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75)
#: The floor's passes over the events (:func:`_taylor_floor`): the first one (an eighth)
#: decides whether to go on.
_FLOOR_STRIDE = 8
#: The floor's pixel tiles (:func:`_taylor_floor`), pixels a side.
_FLOOR_TILE = 16


@kernel
def _lattice_count(x, y, rr, xa, xb, ya, yb):
    """A lower count of the pixels ``(px, py)`` of the rectangle ``[xa, xb] x [ya, yb]``
    (pixel indices, inclusive) within ``rr`` pixels of ``(x, y)``: each row's span
    ``sqrt(rr^2 - dy^2)`` shrunk by a relative and an absolute 1e-9 (so every pixel counted
    is within ``rr`` whatever the rounding of its distance)."""
    cnt = 0
    if rr < 0.0:
        return cnt
    for py in range(max(ya, int(math.ceil(y - rr))), min(yb, int(math.floor(y + rr))) + 1):
        dy = py - y
        w2 = rr * rr - dy * dy
        if w2 <= 0.0:
            continue
        w = math.sqrt(w2) * (1.0 - 1e-9) - 1e-9
        if w < 0.0:
            continue
        a = max(xa, int(math.ceil(x - w)))
        b = min(xb, int(math.floor(x + w)))
        if b >= a:
            cnt += b - a + 1
    return cnt


@kernel
def _floor_value(big, total, half, n_pix, mass):
    """The floor ``(1.5 h^2)^2 S / P - m^2`` with ``m = max((mass - 1.5 h^2 T) / P, 0)`` (module
    docstring) from ``S = big`` and ``T = total``."""
    scale = 1.5 * half * half
    m = max((mass - scale * total) / n_pix, 0.0)
    return scale * scale * big / n_pix - m * m


@kernel
def _taylor_floor(bearings, t, wx, wy, wz, half, fx, fy, cx, cy, phi1, phi2, step, layers, width,
                  height, tile, mass, goal, stride):
    """``(status, floor)`` (module docstring) of the box with centre ``(wx, wy, wz)`` and
    half-width ``half``: ``S = sum_t R_t^2 / |t|`` over the ``tile x tile`` pixel tiles ``t``
    (``|t|`` their pixels), ``R_t`` the sum over the events of their layered lower sum of
    ``K_ij`` over the pixels of ``t``, ``T = sum_t R_t``; ``mass >= N L_max``; ``layers``: float64
    distances ``delta_l`` (pixels, increasing from 0, below the cut). The events are taken
    in ``stride`` passes (``i = q mod stride`` in pass ``q``) and the sum stopped early:
    status 1 once the floor reaches ``goal``; -1 when after the first pass the floor of
    ``stride^2 S`` and ``stride T`` is below ``goal`` (the first pass's extrapolation falls
    short: given up); 0 when every event is in and the floor is below ``goal``; 2 when a
    cone reaches pi/2 (floor ``inf``)."""
    sq3h = _SQRT3 * half
    last = phi1.shape[0] - 1
    ntx = (width + tile - 1) // tile
    nty = (height + tile - 1) // tile
    n_pix = float(width * height)
    acc = np.zeros(ntx * nty)
    n = t.shape[0]
    big = 0.0
    total = 0.0
    for q in range(stride):
        for i in range(q, n, stride):
            ok, x, y, _a, _b, _c, _d, _e, _f, ai, bi, _ = _event_expansion(
                bearings, i, t[i], wx, wy, wz, sq3h, fx, fy, cx, cy)
            if not ok:
                return 2, math.inf
            ri = ai * sq3h * (1.0 + 1e-12) + 1e-12  # the radius of _taylor_fields
            reach = ri + layers[layers.shape[0] - 1]
            tx0 = max(int(math.floor(x - reach)), 0) // tile
            tx1 = min(int(math.ceil(x + reach)), width - 1) // tile
            ty0 = max(int(math.floor(y - reach)), 0) // tile
            ty1 = min(int(math.ceil(y + reach)), height - 1) // tile
            for ty in range(ty0, ty1 + 1):
                for tx in range(tx0, tx1 + 1):
                    xa, ya = tx * tile, ty * tile
                    xb, yb = min(xa + tile, width) - 1, min(ya + tile, height) - 1
                    prev = 0
                    share = 0.0
                    for m in range(layers.shape[0]):
                        dl = layers[m]
                        cnt = _lattice_count(x, y, ri + dl, xa, xb, ya, yb)
                        k = min(int(dl / step), last)
                        share += (cnt - prev) * (phi2[k] * ai * ai + phi1[k] * bi)
                        prev = cnt
                    if share > 0.0:
                        b = ty * ntx + tx
                        old = acc[b]
                        acc[b] = old + share
                        big += share * (2.0 * old + share) / ((xb - xa + 1) * (yb - ya + 1))
                        total += share
            if _floor_value(big * (1.0 - 1e-9), total * (1.0 - 1e-9), half, n_pix, mass) >= goal:
                return 1, _floor_value(big * (1.0 - 1e-9), total * (1.0 - 1e-9), half, n_pix, mass)
        if q == 0 and stride > 1 and math.isfinite(goal) and _floor_value(
                stride * stride * big, stride * total, half, n_pix, mass) < goal:
            return -1, -math.inf
    big = 0.0  # S again, summed tile by tile (the running sum only guides the early stop)
    for ty in range(nty):
        for tx in range(ntx):
            v = acc[ty * ntx + tx]
            npix = (min(tx * tile + tile, width) - tx * tile) * (min(ty * tile + tile, height) - ty * tile)
            big += v * v / npix
    return 0, _floor_value(big * (1.0 - 1e-9), total * (1.0 - 1e-9), half, n_pix, mass)


class _Fields:
    """One thread's working arrays of :class:`TaylorBounder`: per pixel ``A`` (float64
    (P,)), ``G`` (float64 (P, 3)) and ``sum_i K`` (float64 (P,)), the touched-pixel list
    (int64 (P + 1,)) and its marks (bool (P,)); see :func:`_taylor_fields`."""

    def __init__(self, n_pix: int) -> None:
        self.a = np.zeros(n_pix)
        self.g = np.zeros((n_pix, 3))
        self.r = np.zeros(n_pix)
        self.touched = np.zeros(n_pix + 1, np.int64)
        self.mark = np.zeros(n_pix, np.bool_)


class TaylorBounder:
    """Second-order upper bounds of the continuous-image contrast over boxes (module docstring).

    One box (:meth:`upper`) or a batch (:meth:`upper_batch`: the boxes shared among
    threads of this process, each with its own fields); a box's bound is the same to the
    bit either way.

    Args:
        problem: the window.
        sigma: kernel bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).

    Raises:
        InputError: a bad sigma or truncate; a bad box in :meth:`upper`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE) -> None:
        self._phi1, self._phi2, self._step = derivative_envelopes(sigma, truncate)
        self.problem = problem
        self.sigma = float(sigma)
        self.radius = float(truncate) * self.sigma
        self._kernel = cut_gaussian_constants(self.sigma, float(truncate))
        self._lanes: list[_Fields] = []
        self._lane(0)
        self.evaluations = 0
        self._l_max = lattice_mass_range(self.sigma, float(truncate))[1]
        self._layers = np.array([v * self.sigma for v in _FLOOR_LAYERS if v * self.sigma < self.radius])

    def _lane(self, k: int) -> _Fields:
        """Thread ``k``'s fields (made on first use; call from the calling thread only)."""
        while len(self._lanes) <= k:
            self._lanes.append(_Fields(self.problem.camera.n_pixels))
        return self._lanes[k]

    def upper(self, centre, half: float) -> float:
        """The bound of the cube ``centre + [-half, half]^3`` (rad/s); ``inf`` when some
        event's cone reaches 90 degrees from the optical axis."""
        c, h = _check_box(centre, half)
        self.evaluations += 1
        return self._upper_on(self._lanes[0], c, h)

    def upper_batch(self, centres, halves, threads: int = 1,
                    stop: Callable[[], bool] | None = None) -> np.ndarray:
        """float64 (M,): :meth:`upper` of the boxes ``centres[m] + [-halves[m], halves[m]]^3``
        (centres (M, 3), halves (M,), rad/s) on ``threads`` threads of this process
        (:func:`~cm_bnb_ros.core.bounds.geometry._map_boxes`; ``stop``: read before each
        box, once True the boxes not started are left NaN).

        Raises:
            InputError: bad boxes or threads.
        """
        c, h = _check_boxes(centres, halves)
        threads = _check_threads(threads)
        out = np.full(c.shape[0], np.nan)
        lanes = [self._lane(k) for k in range(max(1, min(threads, c.shape[0])))]

        def work(lane: int, k: int) -> None:
            out[k] = self._upper_on(lanes[lane], c[k], float(h[k]))

        self.evaluations += _map_boxes(c.shape[0], threads, work, stop)
        return out

    def _upper_on(self, f: _Fields, c: np.ndarray, h: float) -> float:
        """:meth:`upper` of one checked box with thread fields ``f`` (no counting)."""
        p = self.problem
        cam = p.camera
        norm, tail, c2 = self._kernel
        ok = _taylor_fields(p.bearings, p.t, c[0], c[1], c[2], h, cam.fx, cam.fy, cam.cx, cam.cy,
                            self.sigma, self.radius, norm, tail, c2, self._phi1, self._phi2,
                            self._step, cam.width, cam.height, f.a, f.g, f.r, f.touched, f.mark)
        if not ok:
            f.touched[-1] = f.touched.shape[0] - 1  # clear everything next time
            f.touched[:-1] = np.arange(f.touched.shape[0] - 1)
            return math.inf
        v = _taylor_corners(f.a, f.g, f.r, f.touched, h)
        return v + 1e-12 * abs(v)

    def floor(self, centre, half: float) -> float:
        """A lower bound of :meth:`upper` of the cube (module docstring, the floor), from
        the events' expansions alone (no pixel loop): ``upper(centre, half) >= floor``,
        rounding included (its sums lowered by a relative 1e-9, and the floor by 1e-9 of
        its terms); ``inf`` where the bound is."""
        c, h = _check_box(centre, half)
        status, v = self._floor_sum(c, h, math.inf, 1)
        return v if status == 2 else v - 1e-9 * (abs(v) + self._mass_cap() ** 2)

    def settles(self, centre, half: float, bound: float) -> bool:
        """Whether the floor shows ``upper(centre, half) >= bound`` (so that ``min(upper,
        bound) == bound`` without computing :meth:`upper`). False may also mean "not
        shown": the floor is summed event by event and given up when a first eighth of the
        events makes it unlikely (:func:`_taylor_floor`); True is always right."""
        c, h = _check_box(centre, half)
        return self._settles(c, h, float(bound))

    def _mass_cap(self) -> float:
        """``N L_max / P`` with a relative 1e-9 to spare: at least the mean pixel value
        ``sum_j A_j / P`` at any box centre."""
        p = self.problem
        return p.n_events * self._l_max / p.camera.n_pixels * (1.0 + 1e-9)

    def _floor_sum(self, c: np.ndarray, h: float, goal: float, stride: int) -> tuple[int, float]:
        p = self.problem
        cam = p.camera
        return _taylor_floor(p.bearings, p.t, c[0], c[1], c[2], h, cam.fx, cam.fy, cam.cx, cam.cy,
                             self._phi1, self._phi2, self._step, self._layers, cam.width, cam.height,
                             _FLOOR_TILE, self._mass_cap() * cam.n_pixels, goal, stride)

    def _settles(self, c: np.ndarray, h: float, bound: float) -> bool:
        """:meth:`settles` of a checked box (no scratch: any thread): the floor is asked to
        reach ``bound`` plus a relative 1e-6 of ``|bound| + (N L_max / P)^2`` (against the
        rounding of the bound itself)."""
        if h <= 0.0 or not math.isfinite(bound):
            return False
        goal = bound + 1e-6 * (abs(bound) + self._mass_cap() ** 2)
        status, _ = self._floor_sum(c, h, goal, _FLOOR_STRIDE)
        return status in (1, 2)  # 2: the bound is inf

    def fields(self, centre, half: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of ``(A, G, sum_i K)`` at the box: float64 (H, W), (H, W, 3), (H, W)."""
        c, h = _check_box(centre, half)
        self.upper(c, h)
        cam = self.problem.camera
        shape = (cam.height, cam.width)
        f = self._lanes[0]
        return (f.a.reshape(shape).copy(), f.g.reshape(shape + (3,)).copy(),
                f.r.reshape(shape).copy())
