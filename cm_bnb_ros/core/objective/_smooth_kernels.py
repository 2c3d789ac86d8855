"""Private numba kernels of the C1 cut-Gaussian objective (public side: :mod:`.smooth`;
the Hessian mode's kernels are in :mod:`._smooth_hessian`).

Everything here is lazily compiled (``cm_bnb_ros._numba.kernel``) and unvalidated: the
public functions of :mod:`cm_bnb_ros.core.objective.smooth` check and shape the inputs. The
mathematics (kernel, image, contrast, reward, gradient, Hessian) is documented there;
this module documents only the data layout and the numerical devices.

Per-event scratch ``ev`` (float64 (N, _NEV), C-contiguous), written by the splat pass and
read by the gather pass, so that the gather needs no trigonometry and no exponential:
columns ``_X, _Y`` (warped pixel), ``_VX.._VZ`` (rotated ray ``v``), ``_C2, _C3`` (the
``J_r`` coefficients of ``phi = omega t``), ``_RX, _EY, _RY`` (the first ratios of the
event's pixel box along x and y and its corner's exponential, see below) and, in
Hessian mode, ``_J0X.._J1Z`` (the two rows of ``du'/domega``, pixels per rad/s).
``ok`` (bool (N,)) marks the events whose kernel support meets the image.

Separable exponentials by recurrence: along a row of the box, with ``dx_k = dx_0 + k``,
``exp(-dx_{k+1}^2 / 2s^2) = exp(-dx_k^2 / 2s^2) r_k`` where ``r_k = exp(-(2 dx_k + 1) / 2s^2)``
and ``r_{k+1} = r_k exp(-1/s^2)``, and the same down the rows: the kernel's exponential at
pixel ``(k, l)`` of the box is ``E_0 (prod_{k' < k} r_k') (prod_{l' < l} r_l')`` with the
corner's ``E_0 = exp(-(dx_0^2 + dy_0^2) / 2s^2)``: three exponentials per event instead of
one per pixel (the column factors start at 1, the row factor at ``E_0``). Inside the
support every factor lies in ``[e^-9, e^4.5]``, so nothing overflows or underflows there;
the rounding error grows by about one ulp per column and row (< 1e-15 relative for
sigma = 1).

Rotation derivative (exact): with ``phi = omega t`` and ``v = exp([phi]x) b``,
``d v / d omega = -exp([phi]x) [b]x J_r(phi) t`` where
``J_r(phi) = I - (1 - cos th)/th^2 [phi]x + (th - sin th)/th^3 [phi]x^2`` (series for small
``th = |phi|``). For a pixel-space weight ``a`` gathered at the event, let
``q = (du'/dv)^T a`` (the projection's transposed Jacobian); since
``exp([phi]x) [b]x = [v]x exp([phi]x)`` and ``exp(-[phi]x) J_l = J_r``, the event's term of
the gradient reduces to ``-t J_r(phi) (q x v)``: no 3x3 matrix is formed.

Kernel support: the pixel centres with ``dx^2 + dy^2 <= (3 sigma)^2`` exactly (the
formula does not vanish beyond the cut, so the test is needed): the inner loops run over
the whole box row and zero the outside pixels' terms with a select, which is faster than
per-row column ranges or a branch.
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel

# per-event scratch columns
_X, _Y, _VX, _VY, _VZ, _C2, _C3, _RX, _EY, _RY = range(10)
_J0X, _J0Y, _J0Z, _J1X, _J1Y, _J1Z = range(10, 16)
_NEV = 16

_C0 = math.exp(-4.5)


@kernel
def _norm(sigma):
    """1 / (pi sigma^2 (2 - 31.25 e^-4.5)): the kernel's normalisation."""
    return 1.0 / (math.pi * sigma * sigma * (2.0 - 31.25 * math.exp(-4.5)))


@kernel
def _rotate(bx, by, bz, ax, ay, az):
    """(exp([a]x) b, c2, c3) with c2 = (1 - cos th)/th^2, c3 = (th - sin th)/th^3."""
    th2 = ax * ax + ay * ay + az * az
    if th2 < 1e-4:
        t4 = th2 * th2
        t6 = t4 * th2
        s1 = 1.0 - th2 / 6.0 + t4 / 120.0 - t6 / 5040.0
        s2 = 0.5 - th2 / 24.0 + t4 / 720.0 - t6 / 40320.0
        c3 = 1.0 / 6.0 - th2 / 120.0 + t4 / 5040.0 - t6 / 362880.0
    else:
        th = math.sqrt(th2)
        sn = math.sin(th)
        cs = math.cos(th)
        s1 = sn / th
        if cs >= 0.0:
            s2 = sn * sn / (1.0 + cs) / th2  # 1 - cos without cancellation
        else:
            s2 = (1.0 - cs) / th2
        c3 = (th - sn) / (th2 * th)
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    dx = ay * cz - az * cy
    dy = az * cx - ax * cz
    dz = ax * cy - ay * cx
    return bx + s1 * cx + s2 * dx, by + s1 * cy + s2 * dy, bz + s1 * cz + s2 * dz, s2, c3


@kernel
def _chain(ti, phx, phy, phz, c2, c3, qx, qy, qz, vx, vy, vz):
    """``(dv/domega)^T q = -t J_r(phi) (q x v)`` for the ray ``v = exp([phi]x) b``."""
    rx = qy * vz - qz * vy
    ry = qz * vx - qx * vz
    rz = qx * vy - qy * vx
    sx = phy * rz - phz * ry
    sy = phz * rx - phx * rz
    sz = phx * ry - phy * rx
    ux = phy * sz - phz * sy
    uy = phz * sx - phx * sz
    uz = phx * sy - phy * sx
    return -ti * (rx - c2 * sx + c3 * ux), -ti * (ry - c2 * sy + c3 * uy), -ti * (rz - c2 * sz + c3 * uz)


@kernel
def _box(x, y, rad, width, height):
    """Pixel box (x0, x1, y0, y1) of the support of an event at (x, y); empty if x0 > x1."""
    if not (x > -rad - 1.0 and x < width + rad and y > -rad - 1.0 and y < height + rad):
        return 1, 0, 1, 0
    x0 = max(0, int(math.ceil(x - rad)))
    x1 = min(width - 1, int(math.floor(x + rad)))
    y0 = max(0, int(math.ceil(y - rad)))
    y1 = min(height - 1, int(math.floor(y + rad)))
    return x0, x1, y0, y1


@kernel
def _warp_event(bearings, i, ti, wx, wy, wz, fx, fy, cx, cy, rad, width, height, ev):
    """Warp event i, store its scratch row; returns (inside, x0, x1, y0, y1)."""
    vx, vy, vz, c2, c3 = _rotate(bearings[i, 0], bearings[i, 1], bearings[i, 2],
                                 wx * ti, wy * ti, wz * ti)
    if vz <= 0.0:
        return False, 1, 0, 1, 0
    x = fx * vx / vz + cx
    y = fy * vy / vz + cy
    x0, x1, y0, y1 = _box(x, y, rad, width, height)
    if x0 > x1 or y0 > y1:
        return False, x0, x1, y0, y1
    ev[i, _X], ev[i, _Y], ev[i, _C2], ev[i, _C3] = x, y, c2, c3
    ev[i, _VX], ev[i, _VY], ev[i, _VZ] = vx, vy, vz
    return True, x0, x1, y0, y1


@kernel
def _start_exps(i, x, y, x0, y0, inv2s2, ev):
    """The box corner's exponential and the first ratios along x and y (stored in ev)."""
    dx0 = x0 - x
    dy0 = y0 - y
    ev[i, _RX] = math.exp(-(2.0 * dx0 + 1.0) * inv2s2)
    ev[i, _EY] = math.exp(-(dx0 * dx0 + dy0 * dy0) * inv2s2)
    ev[i, _RY] = math.exp(-(2.0 * dy0 + 1.0) * inv2s2)


@kernel
def _columns(i, x, x0, x1, kstep, ev, ex, dxs, dx2):
    """ex[k] = exp(-(dx_k^2 - dx_0^2)/2s^2) (the row factor ``ey`` carries ``exp(-dx_0^2/2s^2)``),
    dxs[k] = dx_k, dx2[k] = dx_k^2 for the box columns x0 + k."""
    e = 1.0
    r = ev[i, _RX]
    for k in range(x1 - x0 + 1):
        ex[k] = e
        d = (x0 + k) - x
        dxs[k] = d
        dx2[k] = d * d
        e *= r
        r *= kstep


@kernel
def _row_setup(sigma):
    """What every splat and gather kernel starts from: ``(rad, r2, kstep, ex, dxs, dx2)``,
    the kernel's support radius ``3 sigma`` (px) and its square, the ratio
    ``exp(-1 / sigma^2)`` of successive column factors (:func:`_columns`), and three float64
    scratch rows long enough for one event's box of columns."""
    rad = 3.0 * sigma
    m = int(math.floor(2.0 * rad)) + 3
    return rad, rad * rad, math.exp(-1.0 / (sigma * sigma)), np.empty(m), np.empty(m), np.empty(m)


@kernel
def _splat(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, img, ev, ok):
    """Pass 1: warp every event and splat the C1 kernel into img ((H, W) float64)."""
    height, width = img.shape
    n = t.shape[0]
    rad, r2, kstep, ex, dxs, dx2 = _row_setup(sigma)
    inv2s2 = 0.5 / (sigma * sigma)
    invz = _norm(sigma)
    c0 = _C0
    ax = np.empty(ex.shape[0])
    img[:, :] = 0.0
    for i in range(n):
        ti = t[i]
        inside, x0, x1, y0, y1 = _warp_event(bearings, i, ti, wx, wy, wz, fx, fy, cx, cy,
                                             rad, width, height, ev)
        ok[i] = inside
        if not inside:
            continue
        x = ev[i, _X]
        y = ev[i, _Y]
        _start_exps(i, x, y, x0, y0, inv2s2, ev)
        _columns(i, x, x0, x1, kstep, ev, ex, dxs, dx2)
        nk = x1 - x0 + 1
        for k in range(nk):
            ax[k] = c0 * dx2[k] * inv2s2 * invz
        ey = ev[i, _EY] * invz
        ry = ev[i, _RY]
        for py in range(y0, y1 + 1):
            dy = py - y
            dy2 = dy * dy
            ay = c0 * (dy2 * inv2s2 - 5.5) * invz
            row = img[py, x0:x1 + 1]  # a view of the box's row: simpler addressing, ~10 % faster
            for k in range(nk):
                v = ey * ex[k] + (ax[k] + ay)
                if dx2[k] + dy2 > r2:
                    v = 0.0
                row[k] += v
            ey *= ry
            ry *= kstep


@kernel
def _image_total(img):
    """Sum of the pixels of ``img`` (H, W): four interleaved partial sums per row (an add's
    latency, not its throughput, bounds one running sum: 2.5x faster), then added."""
    height, width = img.shape
    t0 = t1 = t2 = t3 = 0.0
    for k in range(height):
        row = img[k]
        c_ = 0
        while c_ + 4 <= width:
            t0 += row[c_]
            t1 += row[c_ + 1]
            t2 += row[c_ + 2]
            t3 += row[c_ + 3]
            c_ += 4
        while c_ < width:
            t0 += row[c_]
            c_ += 1
    return (t0 + t1) + (t2 + t3)


@kernel
def _weights(img, reward):
    """Objective from the image; img is overwritten by W_j = dObjective/dH_j."""
    height, width = img.shape
    p = float(width * height)
    mu = _image_total(img) / p
    ip = 1.0 / p
    tw = 2.0 * ip
    var = 0.0
    extra = 0.0
    for k in range(height):
        for c_ in range(width):
            h = img[k, c_]
            d = h - mu
            var += d * d
            w = tw * d
            if reward:
                eh = math.exp(h)
                emh = math.exp(-h)
                extra += eh + emh
                w += (eh - emh) * ip
            img[k, c_] = w
    value = var / p
    if reward:
        value += extra / p
    return value


@kernel
def _value(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, reward, img, ev, ok):
    """Objective only (img: on exit the pixel weights W)."""
    _splat(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, img, ev, ok)
    return _weights(img, reward)


@kernel
def _value_grad(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, reward, img, ev, ok, grad):
    """Objective and its exact gradient (grad: float64 (3,) output)."""
    _splat(bearings, t, wx, wy, wz, fx, fy, cx, cy, sigma, img, ev, ok)
    value = _weights(img, reward)
    height, width = img.shape
    n = t.shape[0]
    rad, r2, kstep, ex, dxs, dx2 = _row_setup(sigma)
    scale = _norm(sigma) / (sigma * sigma)
    c0 = _C0
    gx = gy = gz = 0.0
    for i in range(n):
        if not ok[i]:
            continue
        x = ev[i, _X]
        y = ev[i, _Y]
        x0, x1, y0, y1 = _box(x, y, rad, width, height)
        _columns(i, x, x0, x1, kstep, ev, ex, dxs, dx2)
        ey = ev[i, _EY]
        ry = ev[i, _RY]
        ax = 0.0
        ay = 0.0
        nk = x1 - x0 + 1
        for py in range(y0, y1 + 1):
            dy = py - y
            dy2 = dy * dy
            sx = 0.0
            sr = 0.0
            row = img[py, x0:x1 + 1]
            for k in range(nk):
                c = row[k] * (ey * ex[k] - c0)
                if dx2[k] + dy2 > r2:
                    c = 0.0
                sx += c * dxs[k]
                sr += c
            ax += sx
            ay += sr * dy
            ey *= ry
            ry *= kstep
        if ax == 0.0 and ay == 0.0:
            continue
        ax *= scale
        ay *= scale
        vx, vy, vz = ev[i, _VX], ev[i, _VY], ev[i, _VZ]
        iz = 1.0 / vz
        qx = ax * fx * iz
        qy = ay * fy * iz
        qz = -(ax * fx * vx + ay * fy * vy) * iz * iz
        ti = t[i]
        a, b, c = _chain(ti, wx * ti, wy * ti, wz * ti, ev[i, _C2], ev[i, _C3],
                         qx, qy, qz, vx, vy, vz)
        gx, gy, gz = gx + a, gy + b, gz + c
    grad[0], grad[1], grad[2] = gx, gy, gz
    return value
