"""Private numba kernels: a warp's exact second derivatives and a bound on its third
(public side: :mod:`cm_bnb_ros.core.bounds.pairs`, whose pair remainder P2' uses both).

Notation of :mod:`cm_bnb_ros.core.bounds.taylor`: an event with unit bearing ``b`` at time
``t`` is warped to ``u(w) = pi(v(w))``, ``v(w) = exp([w t]x) b``, ``pi(v) = (fx v_x / v_z +
cx, fy v_y / v_z + cy)``, ``f = max(fx, fy)``; over a box its bearing stays in a cone where
``rho = |(v_x, v_y)| / v_z <= rho_i``.

* :func:`_warp_hessian`: ``d^2 u / dw_a dw_b`` at one ``w``, exactly: Rodrigues' formula
  differentiated twice, then the projection's chain rule (checked against finite
  differences in the tests).
* :func:`_third_derivative_bound`: ``c_i >= |D_e^3 u|`` over the box, for every unit ``e``.

Proof of the bound. Along ``s -> w + s e`` write ``u = pi(v)``: the third derivative of
``u`` is ``D^3 pi[v', v', v'] + 3 D^2 pi[v'', v'] + D pi[v''']``. Here ``|v^(m)| <= |t|^m``
(the Duhamel argument of :mod:`~cm_bnb_ros.core.bounds.taylor`: ``m`` nested integrals of
total weight 1, every exponential a rotation) and, over the cone (unit ``v``, ``1 / v_z =
sqrt(1 + rho^2)``), ``||D pi|| <= f (1 + rho^2)`` and ``||D^2 pi|| <= f (1 + rho^2) sqrt(2)
(rho + sqrt(1 + rho^2))`` (both proved there; the second is an operator norm, so it bounds
``D^2 pi[v'', v']`` as well). The only non-zero third partials of ``X = v_x / v_z`` are
``X_xzz = 2 / v_z^3`` and ``X_zzz = -6 v_x / v_z^4``, so ``D^3 X[a, a, a] = 6 a_z^2 (a_x - X
a_z) / v_z^3``, at most ``6 sqrt(1 + X^2) / v_z^3 <= 6 (1 + rho^2)^2`` for a unit ``a``
(``|X| <= rho``); likewise for ``Y``, so ``|D^3 pi[a, a, a]| <= 6 sqrt(2) f (1 + rho^2)^2``.
Hence ``c_i = f |t|^3 (1 + rho_i^2) (1 + 3 sqrt(2) (rho_i + sqrt(1 + rho_i^2)) + 6 sqrt(2)
(1 + rho_i^2))``. (In the tests it is ~6x the largest remainder sampled.)
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.taylor import _SQRT2


@kernel
def _rodrigues_series(s):
    """``(alpha, alpha', alpha'', beta, beta', beta'')`` at ``s = theta^2``: ``alpha = sin theta
    / theta``, ``beta = (1 - cos theta) / theta^2`` and their first two derivatives in ``s``
    (power series for ``s <= 1``, closed forms beyond)."""
    if s <= 1.0:
        a0 = a1 = a2 = b0 = b1 = b2 = 0.0
        fa = 1.0  # 1 / (2n + 1)!
        fb = 0.5  # 1 / (2n + 2)!
        q0, q1, q2 = 1.0, 0.0, 0.0  # (-s)^n, (-s)^(n - 1), (-s)^(n - 2) (0 for negative powers)
        for n in range(12):
            # d/ds (-s)^n = -n (-s)^(n - 1), d^2/ds^2 (-s)^n = n (n - 1) (-s)^(n - 2)
            a0 += q0 * fa
            b0 += q0 * fb
            a1 -= n * q1 * fa
            b1 -= n * q1 * fb
            a2 += n * (n - 1) * q2 * fa
            b2 += n * (n - 1) * q2 * fb
            q2 = q1
            q1 = q0
            q0 *= -s
            fa /= (2 * n + 2) * (2 * n + 3)
            fb /= (2 * n + 3) * (2 * n + 4)
        return a0, a1, a2, b0, b1, b2
    th = math.sqrt(s)
    sn = math.sin(th)
    cs = math.cos(th)
    a0 = sn / th
    a1 = (th * cs - sn) / (2.0 * th ** 3)
    a2 = (3.0 * sn - 3.0 * th * cs - s * sn) / (4.0 * th ** 5)
    b0 = (1.0 - cs) / s
    b1 = (th * sn - 2.0 * (1.0 - cs)) / (2.0 * s * s)
    b2 = (s * cs - 5.0 * th * sn + 8.0 * (1.0 - cs)) / (4.0 * s ** 3)
    return a0, a1, a2, b0, b1, b2


@kernel
def _warp_hessian(bvec, ti, wx, wy, wz, fx, fy, out):
    """The exact second derivatives of event ``i``'s warp ``u_i(w)`` at ``w`` (module
    docstring, P2'): ``out[r, 3 a + b] = d^2 u_{i,r} / dw_a dw_b`` (float64 (2, 9), pixels
    per (rad/s)^2), for the bearing ``bvec`` (3,) at time ``ti`` (s). ``v = exp([phi]x) b``
    with ``phi = t w`` is Rodrigues' ``b + alpha(s) phi x b + beta(s) phi x (phi x b)``, ``s =
    |phi|^2``; differentiated twice in ``phi`` by the product rule, then the projection's
    chain rule."""
    bb = (bvec[0], bvec[1], bvec[2])
    ph = (wx * ti, wy * ti, wz * ti)
    s = ph[0] * ph[0] + ph[1] * ph[1] + ph[2] * ph[2]
    a0, a1, a2, b0, b1, b2 = _rodrigues_series(s)
    pb = ph[0] * bb[0] + ph[1] * bb[1] + ph[2] * bb[2]
    cr = (ph[1] * bb[2] - ph[2] * bb[1], ph[2] * bb[0] - ph[0] * bb[2], ph[0] * bb[1] - ph[1] * bb[0])
    ww = (ph[0] * pb - bb[0] * s, ph[1] * pb - bb[1] * s, ph[2] * pb - bb[2] * s)  # phi x (phi x b)
    # e_a x b, the derivative of phi x b along axis a
    ex = ((0.0, -bb[2], bb[1]), (bb[2], 0.0, -bb[0]), (-bb[1], bb[0], 0.0))
    v = (bb[0] + a0 * cr[0] + b0 * ww[0], bb[1] + a0 * cr[1] + b0 * ww[1],
         bb[2] + a0 * cr[2] + b0 * ww[2])
    dw = np.empty((3, 3))  # dw[a] = d(phi x (phi x b)) / dphi_a
    dv = np.empty((3, 3))  # dv[a] = dv / dphi_a
    for a in range(3):
        for m in range(3):
            dw[a, m] = (pb if a == m else 0.0) + ph[m] * bb[a] - 2.0 * ph[a] * bb[m]
            dv[a, m] = 2.0 * ph[a] * (a1 * cr[m] + b1 * ww[m]) + a0 * ex[a][m] + b0 * dw[a, m]
    iz = 1.0 / v[2]
    xz = v[0] * iz
    yz = v[1] * iz
    t2 = ti * ti
    d2 = np.empty(3)  # d^2 v / dphi_a dphi_b
    for a in range(3):
        for b in range(a, 3):
            for m in range(3):
                dab = (1.0 if a == b else 0.0)
                d2[m] = (4.0 * ph[a] * ph[b] * (a2 * cr[m] + b2 * ww[m])
                         + 2.0 * dab * (a1 * cr[m] + b1 * ww[m])
                         + 2.0 * a1 * (ph[a] * ex[b][m] + ph[b] * ex[a][m])
                         + 2.0 * b1 * (ph[a] * dw[b, m] + ph[b] * dw[a, m])
                         + b0 * ((bb[b] if m == a else 0.0) + (bb[a] if m == b else 0.0)
                                 - 2.0 * dab * bb[m]))
            # d^2 (v_x / v_z) = (d2_x - X d2_z) / z - (p_x q_z + p_z q_x) / z^2 + 2 X p_z q_z / z^2
            hx = ((d2[0] - xz * d2[2]) * iz
                  - (dv[a, 0] * dv[b, 2] + dv[a, 2] * dv[b, 0]) * iz * iz
                  + 2.0 * xz * dv[a, 2] * dv[b, 2] * iz * iz)
            hy = ((d2[1] - yz * d2[2]) * iz
                  - (dv[a, 1] * dv[b, 2] + dv[a, 2] * dv[b, 1]) * iz * iz
                  + 2.0 * yz * dv[a, 2] * dv[b, 2] * iz * iz)
            out[0, 3 * a + b] = out[0, 3 * b + a] = fx * t2 * hx
            out[1, 3 * a + b] = out[1, 3 * b + a] = fy * t2 * hy


@kernel
def _third_derivative_bound(ti, one, fmax):
    """``c_i`` of the module docstring (pixels per (rad/s)^3) for an event at time ``ti``
    (s) whose cone has ``1 + rho_i^2 = one``; ``fmax = max(fx, fy)`` (pixels)."""
    rho = math.sqrt(max(one - 1.0, 0.0))
    return fmax * abs(ti) ** 3 * one * (1.0 + 3.0 * _SQRT2 * (rho + math.sqrt(one)) + 6.0 * _SQRT2 * one)
