"""Private numba kernels of the C1 objective's Hessian mode (public side: :mod:`.smooth`).

The mathematics is that of :mod:`cm_bnb_ros.core.smooth`, the data layout and the
numerical devices (per-event scratch ``ev``, separable exponentials, the rotation
derivative) those of :mod:`._smooth_kernels`. One evaluation is three passes:

* :func:`_splat_jac` -- warp the events (or, ``warped=True``, take their warp from ``ev``:
  it holds the latest evaluation's at the same omega), store their Jacobian rows and
  splat the image ``H`` and ``dH/domega`` (``gimg``);
* :func:`_gauss_newton` -- the objective, the pixel weights ``W_j`` (in place of ``H``)
  and the Gauss-Newton part of the Hessian;
* :func:`_gather_hess` -- per event ``a_i = sum_j W_j grad_u g`` and
  ``B_i = sum_j W_j hess_u g``: the gradient and the rest of the Hessian.

Each pass runs over the events ``start, start + step, ...``: :func:`_value_grad_hess`
over all of them (``0, 1``), :func:`_group_grad_hess` over each of ``K`` interleaved
subsets in turn (``k, K``), with the same arithmetic in the same order as an evaluation
of that subset alone (bit-identical to it), one image at a time.
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core._smooth_kernels import (_C0, _C2, _C3, _EY, _J0X, _J0Y, _J0Z, _J1X, _J1Y,
                                             _J1Z, _RY, _VX, _VY, _VZ, _X, _Y, _box, _chain,
                                             _columns, _norm, _start_exps, _warp_event)


@kernel
def _splat_jac(bearings, t, start, step, wx, wy, wz, fx, fy, cx, cy, sigma, img, gimg, ev, ok,
               warped):
    """Pass 1 over events ``start::step``: Jacobian rows into ``ev``, ``H`` into ``img``
    ((H, W) float64) and ``dH/domega`` into ``gimg`` ((H, W, 3) float64), both zeroed
    first. ``warped``: ``ev`` and ``ok`` already hold these events' warp at this omega."""
    height, width = img.shape
    n = t.shape[0]
    rad = 3.0 * sigma
    r2 = rad * rad
    inv2s2 = 0.5 / (sigma * sigma)
    kstep = math.exp(-1.0 / (sigma * sigma))
    invz = _norm(sigma)
    scale = invz * (1.0 / (sigma * sigma))
    c0 = _C0
    m = int(math.floor(2.0 * rad)) + 3
    ex = np.empty(m)
    dxs = np.empty(m)
    dx2 = np.empty(m)
    ax_ = np.empty(m)
    cj = np.empty((m, 3))
    img[:, :] = 0.0
    gimg[:, :, :] = 0.0
    for i in range(start, n, step):
        ti = t[i]
        if warped:
            if not ok[i]:
                continue
            x0, x1, y0, y1 = _box(ev[i, _X], ev[i, _Y], rad, width, height)
        else:
            inside, x0, x1, y0, y1 = _warp_event(bearings, i, ti, wx, wy, wz, fx, fy, cx, cy,
                                                 rad, width, height, ev)
            ok[i] = inside
            if not inside:
                continue
        x = ev[i, _X]
        y = ev[i, _Y]
        vx, vy, vz = ev[i, _VX], ev[i, _VY], ev[i, _VZ]
        iz = 1.0 / vz
        phx, phy, phz = wx * ti, wy * ti, wz * ti
        c2, c3 = ev[i, _C2], ev[i, _C3]
        j0x, j0y, j0z = _chain(ti, phx, phy, phz, c2, c3, fx * iz, 0.0, -fx * vx * iz * iz, vx, vy, vz)
        j1x, j1y, j1z = _chain(ti, phx, phy, phz, c2, c3, 0.0, fy * iz, -fy * vy * iz * iz, vx, vy, vz)
        ev[i, _J0X], ev[i, _J0Y], ev[i, _J0Z] = j0x, j0y, j0z
        ev[i, _J1X], ev[i, _J1Y], ev[i, _J1Z] = j1x, j1y, j1z
        if not warped:
            _start_exps(i, x, y, x0, y0, inv2s2, ev)
        _columns(i, x, x0, x1, kstep, ev, ex, dxs, dx2)
        nk = x1 - x0 + 1
        for k in range(nk):
            ax_[k] = c0 * dx2[k] * inv2s2 * invz
            cj[k, 0] = dxs[k] * j0x
            cj[k, 1] = dxs[k] * j0y
            cj[k, 2] = dxs[k] * j0z
        ey = ev[i, _EY]
        ry = ev[i, _RY]
        for py in range(y0, y1 + 1):
            dy = py - y
            dy2 = dy * dy
            ay = c0 * (dy2 * inv2s2 - 5.5) * invz
            eyz, eys, c0s = ey * invz, ey * scale, c0 * scale
            r0, r1, r2_ = dy * j1x, dy * j1y, dy * j1z
            row = img[py]
            grow = gimg[py]
            for k in range(nk):
                e = ex[k]
                v = eyz * e + (ax_[k] + ay)
                kk = eys * e - c0s
                if dx2[k] + dy2 > r2:
                    v = 0.0
                    kk = 0.0
                px = x0 + k
                row[px] += v
                grow[px, 0] += kk * (cj[k, 0] + r0)
                grow[px, 1] += kk * (cj[k, 1] + r1)
                grow[px, 2] += kk * (cj[k, 2] + r2_)
            ey *= ry
            ry *= kstep


@kernel
def _gauss_newton(img, gimg, reward):
    """Objective, and the Gauss-Newton part of the Hessian ``(h00, h01, h02, h11, h12,
    h22)``; ``img`` is overwritten by the weights ``W_j = dObjective/dH_j``."""
    height, width = img.shape
    p = float(width * height)
    total = 0.0
    for k in range(height):
        for c_ in range(width):
            total += img[k, c_]
    mu = total / p
    var = extra = s0 = s1 = s2 = 0.0
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    for k in range(height):
        for c_ in range(width):
            h = img[k, c_]
            d = h - mu
            var += d * d
            w = 2.0 * d / p
            dd = 2.0 / p
            if reward:
                eh = math.exp(h)
                emh = math.exp(-h)
                extra += eh + emh
                w += (eh - emh) / p
                dd += (eh + emh) / p
            img[k, c_] = w
            g0, g1, g2 = gimg[k, c_, 0], gimg[k, c_, 1], gimg[k, c_, 2]
            s0, s1, s2 = s0 + g0, s1 + g1, s2 + g2
            h00, h01, h02 = h00 + dd * g0 * g0, h01 + dd * g0 * g1, h02 + dd * g0 * g2
            h11, h12, h22 = h11 + dd * g1 * g1, h12 + dd * g1 * g2, h22 + dd * g2 * g2
    value = var / p
    if reward:
        value += extra / p
    q = 2.0 / (p * p)
    h00, h01, h02 = h00 - q * s0 * s0, h01 - q * s0 * s1, h02 - q * s0 * s2
    h11, h12, h22 = h11 - q * s1 * s1, h12 - q * s1 * s2, h22 - q * s2 * s2
    return value, h00, h01, h02, h11, h12, h22


@kernel
def _gather_hess(t, start, step, sigma, img, ev, ok, grad, hess, h00, h01, h02, h11, h12, h22):
    """Pass 2 over events ``start::step`` (``img``: the weights): the gradient into
    ``grad`` (3,) and the Hessian, the Gauss-Newton part ``h..`` plus ``J^T B J``, into
    ``hess`` (3, 3)."""
    height, width = img.shape
    n = t.shape[0]
    rad = 3.0 * sigma
    r2 = rad * rad
    kstep = math.exp(-1.0 / (sigma * sigma))
    inv_s2 = 1.0 / (sigma * sigma)
    scale = _norm(sigma) * inv_s2
    c0 = _C0
    m = int(math.floor(2.0 * rad)) + 3
    ex = np.empty(m)
    dxs = np.empty(m)
    dx2 = np.empty(m)
    gx = gy = gz = 0.0
    for i in range(start, n, step):
        if not ok[i]:
            continue
        x = ev[i, _X]
        y = ev[i, _Y]
        x0, x1, y0, y1 = _box(x, y, rad, width, height)
        _columns(i, x, x0, x1, kstep, ev, ex, dxs, dx2)
        nk = x1 - x0 + 1
        ey = ev[i, _EY]
        ry = ev[i, _RY]
        ax = ay = bxx = bxy = byy = btr = 0.0
        for py in range(y0, y1 + 1):
            dy = py - y
            dy2 = dy * dy
            sx = sr = sxx = sxe = se = 0.0
            row = img[py]
            for k in range(nk):
                wv = row[x0 + k]
                if dx2[k] + dy2 > r2:
                    wv = 0.0
                e = wv * (ey * ex[k])
                c = e - wv * c0
                dx = dxs[k]
                sx += c * dx
                sr += c
                sxx += e * dx * dx
                sxe += e * dx
                se += e
            ax += sx
            ay += sr * dy
            bxx += sxx
            bxy += sxe * dy
            byy += se * dy2
            btr += sr
            ey *= ry
            ry *= kstep
        ax *= scale
        ay *= scale
        # B = scale * (inv_s2 * sum W E d d^T - sum W (E - c0) I)
        bxx = scale * (inv_s2 * bxx - btr)
        bxy = scale * inv_s2 * bxy
        byy = scale * (inv_s2 * byy - btr)
        j0x, j0y, j0z = ev[i, _J0X], ev[i, _J0Y], ev[i, _J0Z]
        j1x, j1y, j1z = ev[i, _J1X], ev[i, _J1Y], ev[i, _J1Z]
        gx += ax * j0x + ay * j1x
        gy += ax * j0y + ay * j1y
        gz += ax * j0z + ay * j1z
        # J^T B J
        b0x, b0y, b0z = bxx * j0x + bxy * j1x, bxx * j0y + bxy * j1y, bxx * j0z + bxy * j1z
        b1x, b1y, b1z = bxy * j0x + byy * j1x, bxy * j0y + byy * j1y, bxy * j0z + byy * j1z
        h00, h01, h02 = h00 + j0x * b0x + j1x * b1x, h01 + j0x * b0y + j1x * b1y, h02 + j0x * b0z + j1x * b1z
        h11, h12, h22 = h11 + j0y * b0y + j1y * b1y, h12 + j0y * b0z + j1y * b1z, h22 + j0z * b0z + j1z * b1z
    grad[0], grad[1], grad[2] = gx, gy, gz
    hess[0, 0], hess[0, 1], hess[0, 2] = h00, h01, h02
    hess[1, 0], hess[1, 1], hess[1, 2] = h01, h11, h12
    hess[2, 0], hess[2, 1], hess[2, 2] = h02, h12, h22


@kernel
def _value_grad_hess(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, reward, img, gimg, ev, ok,
                     grad, hess):
    """Objective, exact gradient and the Hessian without the warp-curvature term.

    ``gimg``: float64 (H, W, 3) scratch (dH_j/domega); ``grad`` (3,) and ``hess`` (3, 3):
    float64 outputs.
    """
    _splat_jac(bearings, t, 0, 1, wx, wy, wz, fx, fy, cx, cy, sigma, img, gimg, ev, ok, False)
    value, h00, h01, h02, h11, h12, h22 = _gauss_newton(img, gimg, reward)
    _gather_hess(t, 0, 1, sigma, img, ev, ok, grad, hess, h00, h01, h02, h11, h12, h22)
    return value


@kernel
def _group_grad_hess(bearings, t, groups, wx, wy, wz, fx, fy, cx, cy, sigma, img, gimg, ev, ok,
                     warped, values, grads, hesses):
    """The contrast (not the reward), its gradient and Hessian of each interleaved subset
    ``k::groups`` of the events, into ``values`` (K,), ``grads`` (K, 3), ``hesses``
    (K, 3, 3); ``warped`` as for :func:`_splat_jac` (then ``ev``/``ok`` of every event are
    read, never rewritten but for the Jacobian rows)."""
    for k in range(groups):
        _splat_jac(bearings, t, k, groups, wx, wy, wz, fx, fy, cx, cy, sigma, img, gimg, ev, ok,
                   warped)
        value, h00, h01, h02, h11, h12, h22 = _gauss_newton(img, gimg, False)
        values[k] = value
        _gather_hess(t, k, groups, sigma, img, ev, ok, grads[k], hesses[k], h00, h01, h02, h11,
                     h12, h22)
