"""Numba kernel of the continuous contrast / reward and its exact gradient (private).

Used by :mod:`cm_bnb_ros.core.local` (its public, validated API:
:func:`~cm_bnb_ros.core.local.continuous_contrast_and_grad`,
:func:`~cm_bnb_ros.core.local.reward_and_grad`, :func:`~cm_bnb_ros.core.local.solve_local`),
whose module docstring defines the image, the objectives and the truncation.

Gradient
--------
``dC/domega = (2/P) sum_j (H_j - mu) dH_j/domega`` and, for the reward, the pixel weight
``2 (H_j - mu) / P`` becomes ``2 (H_j - mu) / P + (exp(H_j) - exp(-H_j)) / P``. With
``grad_u g(x_j - u) = g(x_j - u) (x_j - u) / sigma^2`` the kernel makes two passes:

1. splat ``H`` (storing each event's rotated ray ``v_i`` and pixel ``u'_i``);
2. per event, gather ``a_i = sum_j W_j grad_u g(x_j - u'_i)`` over its support pixels and
   chain it through ``du'/domega``.

The rotation derivative is exact: with ``phi = omega t``,
``d/domega [exp([phi]x) b] = -exp([phi]x) [b]x J_r(phi) t`` where
``J_r(phi) = I - (1 - cos th)/th^2 [phi]x + (th - sin th)/th^3 [phi]x^2`` (series for small
``th``). Writing ``q = (du'/dv)^T a`` (the projection's transpose Jacobian) and using
``exp([phi]x) [b]x = [v]x exp([phi]x)`` and ``exp(-[phi]x) J_l = J_r``, the event's
contribution reduces to ``-t_i J_r(phi_i) (q x v_i)``, so no 3x3 matrix is formed.
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.warp import _rodrigues_coeffs, _rotate_one


@kernel
def _jr_coeffs(theta):
    """((1 - cos th)/th^2, (th - sin th)/th^3), accurate for small th."""
    if theta < 1e-3:
        t2 = theta * theta
        return 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    s1, s2 = _rodrigues_coeffs(theta)
    return s2, (1.0 - s1) / (theta * theta)


@kernel
def _objective_grad_kernel(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, radius, reward,
                           img, grad):
    """Continuous contrast (``reward`` False) or reward (True) and its gradient.

    Args:
        img: float64 (height, width) scratch; on exit, the pixel weights ``dObjective/dH_j``.
        grad: float64 (3,) output, the gradient w.r.t. omega.

    Returns:
        the objective value (float).
    """
    height, width = img.shape
    n = t.shape[0]
    p = float(width * height)
    norm = 1.0 / (2.0 * math.pi * sigma * sigma)
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    inv_s2 = 1.0 / (sigma * sigma)
    r2max = radius * radius
    m = int(math.floor(2.0 * radius)) + 3
    ex = np.empty(m)
    ey = np.empty(m)
    uv = np.empty((n, 2))
    vv = np.empty((n, 3))
    ok = np.zeros(n, np.bool_)
    for k in range(height):
        for col in range(width):
            img[k, col] = 0.0

    # ---- pass 1: warp and splat H
    for i in range(n):
        ti = t[i]
        vx, vy, vz = _rotate_one(bearings[i, 0], bearings[i, 1], bearings[i, 2],
                                 wx * ti, wy * ti, wz * ti)
        if vz <= 0.0:
            continue
        x = fx * vx / vz + cx
        y = fy * vy / vz + cy
        if not (x > -radius - 1.0 and x < width + radius and y > -radius - 1.0 and y < height + radius):
            continue
        x0 = max(0, int(math.ceil(x - radius)))
        x1 = min(width - 1, int(math.floor(x + radius)))
        y0 = max(0, int(math.ceil(y - radius)))
        y1 = min(height - 1, int(math.floor(y + radius)))
        if x0 > x1 or y0 > y1:
            continue
        ok[i] = True
        uv[i, 0] = x
        uv[i, 1] = y
        vv[i, 0] = vx
        vv[i, 1] = vy
        vv[i, 2] = vz
        for px in range(x0, x1 + 1):
            dx = px - x
            ex[px - x0] = math.exp(-dx * dx * inv2s2)
        for py in range(y0, y1 + 1):
            dy = py - y
            ey[py - y0] = norm * math.exp(-dy * dy * inv2s2)
        for py in range(y0, y1 + 1):
            dy = py - y
            dy2 = dy * dy
            gy = ey[py - y0]
            for px in range(x0, x1 + 1):
                dx = px - x
                if dx * dx + dy2 <= r2max:
                    img[py, px] += gy * ex[px - x0]

    # ---- objective and pixel weights W_j = dObjective/dH_j (stored in img)
    total = 0.0
    for k in range(height):
        for col in range(width):
            total += img[k, col]
    mu = total / p
    var = 0.0
    extra = 0.0
    for k in range(height):
        for col in range(width):
            h = img[k, col]
            d = h - mu
            var += d * d
            w = 2.0 * d / p
            if reward:
                eh = math.exp(h)
                emh = math.exp(-h)
                extra += eh + emh
                w += (eh - emh) / p
            img[k, col] = w
    value = var / p
    if reward:
        value += extra / p

    # ---- pass 2: gather a_i = sum_j W_j grad_u g(x_j - u'_i) and chain through du'/domega
    gx_acc = 0.0
    gy_acc = 0.0
    gz_acc = 0.0
    for i in range(n):
        if not ok[i]:
            continue
        x = uv[i, 0]
        y = uv[i, 1]
        x0 = max(0, int(math.ceil(x - radius)))
        x1 = min(width - 1, int(math.floor(x + radius)))
        y0 = max(0, int(math.ceil(y - radius)))
        y1 = min(height - 1, int(math.floor(y + radius)))
        for px in range(x0, x1 + 1):
            dx = px - x
            ex[px - x0] = math.exp(-dx * dx * inv2s2)
        for py in range(y0, y1 + 1):
            dy = py - y
            ey[py - y0] = norm * math.exp(-dy * dy * inv2s2)
        ax = 0.0
        ay = 0.0
        for py in range(y0, y1 + 1):
            dy = py - y
            dy2 = dy * dy
            gy = ey[py - y0]
            for px in range(x0, x1 + 1):
                dx = px - x
                if dx * dx + dy2 <= r2max:
                    c = img[py, px] * gy * ex[px - x0]
                    ax += c * dx
                    ay += c * dy
        if ax == 0.0 and ay == 0.0:
            continue
        ax *= inv_s2
        ay *= inv_s2
        vx = vv[i, 0]
        vy = vv[i, 1]
        vz = vv[i, 2]
        # q = (du'/dv)^T a
        iz = 1.0 / vz
        qx = ax * fx * iz
        qy = ay * fy * iz
        qz = -(ax * fx * vx + ay * fy * vy) * iz * iz
        # r = q x v
        rx = qy * vz - qz * vy
        ry = qz * vx - qx * vz
        rz = qx * vy - qy * vx
        # contribution -t J_r(phi) r, J_r = I - c2 [phi]x + c3 [phi]x^2
        ti = t[i]
        phx = wx * ti
        phy = wy * ti
        phz = wz * ti
        th = math.sqrt(phx * phx + phy * phy + phz * phz)
        c2, c3 = _jr_coeffs(th)
        # s = phi x r ; u = phi x s
        sx = phy * rz - phz * ry
        sy = phz * rx - phx * rz
        sz = phx * ry - phy * rx
        ux = phy * sz - phz * sy
        uy = phz * sx - phx * sz
        uz = phx * sy - phy * sx
        gx_acc -= ti * (rx - c2 * sx + c3 * ux)
        gy_acc -= ti * (ry - c2 * sy + c3 * uy)
        gz_acc -= ti * (rz - c2 * sz + c3 * uz)
    grad[0] = gx_acc
    grad[1] = gy_acc
    grad[2] = gz_acc
    return value
