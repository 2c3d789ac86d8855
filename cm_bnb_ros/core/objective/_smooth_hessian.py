"""Private numba kernels of the C1 objective's Hessian mode (public side: :mod:`.smooth`).

The mathematics is that of :mod:`cm_bnb_ros.core.objective.smooth`, the data layout and the
numerical devices (per-event scratch ``ev``, separable exponentials, the rotation
derivative) those of :mod:`._smooth_kernels`. One evaluation is three passes:

* :func:`_splat_jac` -- warp the events (or, ``warped=True``, take their warp from ``ev``:
  it holds the latest evaluation's at the same omega), store their Jacobian rows and
  splat the image ``H`` and ``dH/domega`` (``gimg``, float64 (3, H, W): one plane per
  component of omega, so that each is updated along a contiguous row);
* :func:`_gauss_newton` -- the objective, the pixel weights ``W_j`` (in place of ``H``)
  and the Gauss-Newton part of the Hessian;
* :func:`_gather_hess` -- per event ``a_i = sum_j W_j grad_u g`` and
  ``B_i = sum_j W_j hess_u g``: the gradient and the rest of the Hessian.

Each pass runs over the events ``start, start + step, ...``: :func:`_value_grad_hess`
over all of them (``0, 1``), :func:`_group_grad_hess` over each of ``K`` interleaved
subsets in turn (``k, K``), with the same arithmetic in the same order as an evaluation
of that subset alone (bit-identical to it), one image at a time.
:func:`_jackknife_covariance` is the covariance's 3x3 algebra from those terms (one call
instead of a dozen small numpy ones; its numpy reference is in
test/pipeline/test_solving.py).

The kernels here read :mod:`._smooth_kernels`' scratch layout (its column constants) and
call its helpers; numba's on-disk cache is keyed on this file alone, so a change there
must come with an edit here (else a stale compiled kernel keeps the old layout).
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.objective._smooth_kernels import (_C0, _C2, _C3, _EY, _J0X, _J0Y, _J0Z,
                                                       _J1X, _J1Y, _J1Z, _RY, _VX, _VY, _VZ, _X,
                                                       _Y, _box, _chain, _columns, _image_total,
                                                       _norm, _row_setup, _start_exps,
                                                       _warp_event)


@kernel
def _splat_jac(bearings, t, start, step, wx, wy, wz, fx, fy, cx, cy, sigma, img, gimg, ev, ok,
               warped):
    """Pass 1 over events ``start::step``: Jacobian rows into ``ev``, ``H`` into ``img``
    ((H, W) float64, zeroed first) and ``dH/domega`` into ``gimg`` ((3, H, W) float64),
    which must hold zeros on entry (allocated so; :func:`_gauss_newton`, which follows every
    splat, zeroes it again as it reads it: no 1 MB memset per evaluation). ``warped``: ``ev``
    and ``ok`` already hold these events' warp at this omega."""
    height, width = img.shape
    n = t.shape[0]
    rad, r2, kstep, ex, dxs, dx2 = _row_setup(sigma)
    inv2s2 = 0.5 / (sigma * sigma)
    invz = _norm(sigma)
    scale = invz * (1.0 / (sigma * sigma))
    c0 = _C0
    m = ex.shape[0]
    ax_ = np.empty(m)
    cj = np.empty((m, 3))
    img[:, :] = 0.0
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
            row = img[py, x0:x1 + 1]  # views of the box's rows (simpler addressing)
            grow0 = gimg[0, py, x0:x1 + 1]
            grow1 = gimg[1, py, x0:x1 + 1]
            grow2 = gimg[2, py, x0:x1 + 1]
            for k in range(nk):
                e = ex[k]
                v = eyz * e + (ax_[k] + ay)
                kk = eys * e - c0s
                if dx2[k] + dy2 > r2:
                    v = 0.0
                    kk = 0.0
                row[k] += v
                grow0[k] += kk * (cj[k, 0] + r0)
                grow1[k] += kk * (cj[k, 1] + r1)
                grow2[k] += kk * (cj[k, 2] + r2_)
            ey *= ry
            ry *= kstep


@kernel
def _gauss_newton(img, gimg, reward):
    """Objective, and the Gauss-Newton part of the Hessian ``(h00, h01, h02, h11, h12,
    h22)``; ``img`` is overwritten by the weights ``W_j = dObjective/dH_j`` and ``gimg`` by
    zeros (what the next :func:`_splat_jac` needs)."""
    height, width = img.shape
    p = float(width * height)
    mu = _image_total(img) / p
    ip = 1.0 / p
    tw = 2.0 * ip
    var = extra = s0 = s1 = s2 = 0.0
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    for k in range(height):
        row, grow0, grow1, grow2 = img[k], gimg[0, k], gimg[1, k], gimg[2, k]
        for c_ in range(width):
            h = row[c_]
            d = h - mu
            var += d * d
            w = tw * d
            g0, g1, g2 = grow0[c_], grow1[c_], grow2[c_]
            grow0[c_] = grow1[c_] = grow2[c_] = 0.0
            s0, s1, s2 = s0 + g0, s1 + g1, s2 + g2
            if reward:  # d^2 Rw / dH_j^2 = (2 + e^H + e^-H) / P varies by pixel
                eh = math.exp(h)
                emh = math.exp(-h)
                extra += eh + emh
                w += (eh - emh) * ip
                dd = tw + (eh + emh) * ip
                ga, gb, gc = g0, g1, g2
                g0, g1, g2 = dd * g0, dd * g1, dd * g2
            else:  # 2 / P for every pixel: applied to the sums below
                ga, gb, gc = g0, g1, g2
            row[c_] = w
            h00, h01, h02 = h00 + g0 * ga, h01 + g0 * gb, h02 + g0 * gc
            h11, h12, h22 = h11 + g1 * gb, h12 + g1 * gc, h22 + g2 * gc
    if not reward:
        h00, h01, h02, h11, h12, h22 = tw * h00, tw * h01, tw * h02, tw * h11, tw * h12, tw * h22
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
    rad, r2, kstep, ex, dxs, dx2 = _row_setup(sigma)
    inv_s2 = 1.0 / (sigma * sigma)
    scale = _norm(sigma) * inv_s2
    c0 = _C0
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
            row = img[py, x0:x1 + 1]
            for k in range(nk):
                wv = row[k]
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

    ``gimg``: float64 (3, H, W) scratch (dH_j/domega); ``grad`` (3,) and ``hess`` (3, 3):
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


@kernel
def _jackknife_covariance(grads, hesses, cov):
    """The 3x3 algebra of :func:`cm_bnb_ros.pipeline.solving.curvature_covariance` (the
    formulas are documented there): from the K subsets' gradients (K, 3) and Hessians
    (K, 3, 3), ``cov = s^2 (-H)^-1`` into ``cov`` (3, 3). Returns False (``cov`` unusable)
    where a term is not finite, ``-H`` is not positive definite or ``s^2`` is not a
    positive finite number."""
    k_sub = grads.shape[0]
    for k in range(k_sub):
        for i in range(3):
            if not math.isfinite(grads[k, i]):
                return False
            for j in range(3):
                if not math.isfinite(hesses[k, i, j]):
                    return False
    hess = np.zeros((3, 3))
    steps = np.zeros((k_sub, 3))
    for k in range(k_sub):
        hk = 0.5 * (hesses[k] + hesses[k].T)
        for i in range(3):
            for j in range(3):
                hess[i, j] += k_sub * hk[i, j]
        lam, vec = np.linalg.eigh(hk)
        mag = np.abs(lam)
        floor = max(mag.max() * 1e-8, 1e-300)
        for m in range(3):
            mag[m] = max(mag[m], floor)
        for m in range(3):
            c = (vec[0, m] * grads[k, 0] + vec[1, m] * grads[k, 1] + vec[2, m] * grads[k, 2]) / mag[m]
            for i in range(3):
                steps[k, i] += vec[i, m] * c
    neg = -hess
    lam = np.linalg.eigvalsh(neg)
    for m in range(3):
        if not (math.isfinite(lam[m]) and lam[m] > 0.0):
            return False
    s2 = 0.0
    for k in range(k_sub):
        for i in range(3):
            for j in range(3):
                s2 += steps[k, i] * neg[i, j] * steps[k, j]
    s2 /= 3.0 * k_sub * (k_sub - 1)
    if not (math.isfinite(s2) and s2 > 0.0):
        return False
    inv = np.linalg.inv(neg)
    for i in range(3):
        for j in range(3):
            cov[i, j] = 0.5 * s2 * (inv[i, j] + inv[j, i])
    return True
