"""Private: the *approximate* ("blurred") objective of :mod:`cm_bnb_ros.core.objective.smooth`.

Not the C1 cut Gaussian's objective: an approximation of it that is cheaper to compute
(issue 9's "splat then an image-space blur"), offered side by side as ``mode="blurred"``.

Image: each warped event is splatted with the quadratic B-spline ``beta`` (3 x 3 taps,
``beta(s) = 3/4 - s^2`` for ``|s| <= 1/2``, ``(|s| - 3/2)^2 / 2`` for ``1/2 <= |s| <= 3/2``,
C1) onto a grid padded by ``M = R + 3`` pixels, then blurred separably with the taps
``k_m`` (``|m| <= R = ceil(3 sigma_b)``) of a sampled Gaussian of ``sigma_b =
sqrt(sigma^2 - 1/4)`` normalised to sum 1, and read on the ``width x height`` pixels. So
``H_j = sum_i phi(x_j - u'_i)`` with the separable C1 kernel
``phi(d) = prod_axes sum_m k_m beta(d - m)``, of variance ~ sigma^2 per axis (beta's is
1/4), support ``R + 1.5`` px, unit mass; it differs from the cut Gaussian by a few % of
the peak, so its optimum differs slightly (measured in bench/results/local.md). Events
whose splat leaves the padded grid cannot reach the image and count nowhere.

Derivatives: exact gradient (the adjoint blur ``W~ = K^T W``, then per event
``a_i = sum_k W~_k grad_u beta``); the Newton Hessian adds the Gauss-Newton part through
the blurred ``dH/domega`` images and ``sum_i J_i^T (sum_k W~_k hess_u beta) J_i``,
without the warp-curvature term (as :mod:`._smooth_kernels`).

The kernels here read :mod:`._smooth_kernels`' scratch layout (its column constants) and
call its helpers; numba's on-disk cache is keyed on this file alone, so a change there
must come with an edit here (else a stale compiled kernel keeps the old layout).
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.objective import _smooth_kernels as _k

_X, _Y, _VX, _VY, _VZ, _C2, _C3 = _k._X, _k._Y, _k._VX, _k._VY, _k._VZ, _k._C2, _k._C3
_J0X, _J0Y, _J0Z, _J1X, _J1Y, _J1Z = _k._J0X, _k._J0Y, _k._J0Z, _k._J1X, _k._J1Y, _k._J1Z


def blur_taps(sigma: float) -> np.ndarray:
    """float64 (2R+1,) taps of the sampled Gaussian of sqrt(sigma^2 - 1/4), sum 1 (sigma > 0.5)."""
    sb = math.sqrt(sigma * sigma - 0.25)
    r = int(math.ceil(3.0 * sb))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sb) ** 2)
    return np.ascontiguousarray(k / k.sum())


@kernel
def _spline(f):
    """Quadratic B-spline weights, first and second derivatives (w.r.t. the event's
    coordinate) of the taps -1, 0, +1 around round(x), for f = x - round(x)."""
    return (0.5 * (0.5 - f) ** 2, 0.75 - f * f, 0.5 * (0.5 + f) ** 2,
            f - 0.5, -2.0 * f, f + 0.5)


@kernel
def _splat(bearings, t, wx, wy, wz, fx, fy, cx, cy, pad, hess, B, G, ev, ok):
    """Warp, spline splat into B ((PH, PW)); with hess, J rows and dB/domega into G (3, PH, PW)."""
    ph, pw = B.shape
    B[:, :] = 0.0
    if hess:
        G[:, :, :] = 0.0
    for i in range(t.shape[0]):
        ti = t[i]
        vx, vy, vz, c2, c3 = _k._rotate(bearings[i, 0], bearings[i, 1], bearings[i, 2],
                                        wx * ti, wy * ti, wz * ti)
        ok[i] = False
        if vz <= 0.0:
            continue
        x = fx * vx / vz + cx + pad
        y = fy * vy / vz + cy + pad
        if not (x > 1.0 and x < pw - 2.0 and y > 1.0 and y < ph - 2.0):
            continue
        ok[i] = True
        ev[i, _X], ev[i, _Y], ev[i, _C2], ev[i, _C3] = x, y, c2, c3
        ev[i, _VX], ev[i, _VY], ev[i, _VZ] = vx, vy, vz
        ix = int(math.floor(x + 0.5))
        iy = int(math.floor(y + 0.5))
        a0, a1, a2, da0, da1, da2 = _spline(x - ix)
        b0, b1, b2, db0, db1, db2 = _spline(y - iy)
        for r, b in ((0, b0), (1, b1), (2, b2)):
            row = B[iy - 1 + r]
            row[ix - 1] += a0 * b
            row[ix] += a1 * b
            row[ix + 1] += a2 * b
        if not hess:
            continue
        iz = 1.0 / vz
        phx, phy, phz = wx * ti, wy * ti, wz * ti
        j0 = _k._chain(ti, phx, phy, phz, c2, c3, fx * iz, 0.0, -fx * vx * iz * iz, vx, vy, vz)
        j1 = _k._chain(ti, phx, phy, phz, c2, c3, 0.0, fy * iz, -fy * vy * iz * iz, vx, vy, vz)
        ev[i, _J0X], ev[i, _J0Y], ev[i, _J0Z] = j0
        ev[i, _J1X], ev[i, _J1Y], ev[i, _J1Z] = j1
        for r, b, db in ((0, b0, db0), (1, b1, db1), (2, b2, db2)):
            for c, a, da in ((0, a0, da0), (1, a1, da1), (2, a2, da2)):
                px, py = ix - 1 + c, iy - 1 + r
                u, v = da * b, a * db
                for q in range(3):
                    G[q, py, px] += u * j0[q] + v * j1[q]


@kernel
def _blur(src, taps, pad, tmp, out):
    """out[j] = sum over the (2R+1)^2 taps of src around j + pad: (H, W) from (PH, PW)."""
    height, width = out.shape
    nt = taps.shape[0]
    off = pad - nt // 2
    for py in range(src.shape[0]):
        for px in range(width):
            s = 0.0
            for m in range(nt):
                s += taps[m] * src[py, px + off + m]
            tmp[py, px] = s
    for py in range(height):
        for px in range(width):
            out[py, px] = 0.0
        for m in range(nt):
            tk = taps[m]
            row = tmp[py + off + m]
            for px in range(width):
                out[py, px] += tk * row[px]


@kernel
def _blur_adjoint(w, taps, pad, tmp, out):
    """The adjoint of :func:`_blur`: out ((PH, PW)) = K^T w (w: (H, W))."""
    height, width = w.shape
    nt = taps.shape[0]
    off = pad - nt // 2
    tmp[:, :] = 0.0
    for py in range(height):
        for m in range(nt):
            tk = taps[m]
            row = tmp[py + off + m]
            for px in range(width):
                row[px] += tk * w[py, px]
    out[:, :] = 0.0
    for py in range(tmp.shape[0]):
        for px in range(width):
            v = tmp[py, px]
            for m in range(nt):
                out[py, px + off + m] += taps[m] * v


@kernel
def _evaluate(bearings, t, wx, wy, wz, fx, fy, cx, cy, taps, reward, mode, B, tmp, img, G, gimg,
              ev, ok, grad, hess):
    """Objective (mode 0), + gradient (1), + Newton Hessian (2); img (H, W): on exit the W."""
    pad = taps.shape[0] // 2 + 3
    _splat(bearings, t, wx, wy, wz, fx, fy, cx, cy, pad, mode == 2, B, G, ev, ok)
    _blur(B, taps, pad, tmp, img)
    height, width = img.shape
    p = float(height * width)
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    if mode == 2:
        s0 = s1 = s2 = 0.0
        for q in range(3):
            _blur(G[q], taps, pad, tmp, gimg[q])
        for k in range(height):
            for c_ in range(width):
                dd = 2.0 / p
                if reward:
                    dd += (math.exp(img[k, c_]) + math.exp(-img[k, c_])) / p
                g0, g1, g2 = gimg[0, k, c_], gimg[1, k, c_], gimg[2, k, c_]
                s0, s1, s2 = s0 + g0, s1 + g1, s2 + g2
                h00, h01, h02 = h00 + dd * g0 * g0, h01 + dd * g0 * g1, h02 + dd * g0 * g2
                h11, h12, h22 = h11 + dd * g1 * g1, h12 + dd * g1 * g2, h22 + dd * g2 * g2
        q2 = 2.0 / (p * p)
        h00, h01, h02 = h00 - q2 * s0 * s0, h01 - q2 * s0 * s1, h02 - q2 * s0 * s2
        h11, h12, h22 = h11 - q2 * s1 * s1, h12 - q2 * s1 * s2, h22 - q2 * s2 * s2
    value = _k._weights(img, reward)
    if mode == 0:
        return value
    _blur_adjoint(img, taps, pad, tmp, B)  # B <- W~
    gx = gy = gz = 0.0
    for i in range(t.shape[0]):
        if not ok[i]:
            continue
        x, y = ev[i, _X], ev[i, _Y]
        ix = int(math.floor(x + 0.5))
        iy = int(math.floor(y + 0.5))
        a0, a1, a2, da0, da1, da2 = _spline(x - ix)
        b0, b1, b2, db0, db1, db2 = _spline(y - iy)
        ax = ay = bxx = bxy = byy = 0.0
        for r, b, db, d2b in ((0, b0, db0, 1.0), (1, b1, db1, -2.0), (2, b2, db2, 1.0)):
            row = B[iy - 1 + r]
            w0, w1, w2 = row[ix - 1], row[ix], row[ix + 1]
            s_a = w0 * a0 + w1 * a1 + w2 * a2
            s_da = w0 * da0 + w1 * da1 + w2 * da2
            ax += b * s_da
            ay += db * s_a
            if mode == 2:
                bxx += b * (w0 - 2.0 * w1 + w2)
                bxy += db * s_da
                byy += d2b * s_a
        if mode == 2:
            j0x, j0y, j0z = ev[i, _J0X], ev[i, _J0Y], ev[i, _J0Z]
            j1x, j1y, j1z = ev[i, _J1X], ev[i, _J1Y], ev[i, _J1Z]
            gx, gy, gz = gx + ax * j0x + ay * j1x, gy + ax * j0y + ay * j1y, gz + ax * j0z + ay * j1z
            b0x, b0y, b0z = bxx * j0x + bxy * j1x, bxx * j0y + bxy * j1y, bxx * j0z + bxy * j1z
            b1x, b1y, b1z = bxy * j0x + byy * j1x, bxy * j0y + byy * j1y, bxy * j0z + byy * j1z
            h00, h01 = h00 + j0x * b0x + j1x * b1x, h01 + j0x * b0y + j1x * b1y
            h02, h11 = h02 + j0x * b0z + j1x * b1z, h11 + j0y * b0y + j1y * b1y
            h12, h22 = h12 + j0y * b0z + j1y * b1z, h22 + j0z * b0z + j1z * b1z
            continue
        vx, vy, vz = ev[i, _VX], ev[i, _VY], ev[i, _VZ]
        iz = 1.0 / vz
        ti = t[i]
        a, b, c = _k._chain(ti, wx * ti, wy * ti, wz * ti, ev[i, _C2], ev[i, _C3], ax * fx * iz,
                            ay * fy * iz, -(ax * fx * vx + ay * fy * vy) * iz * iz, vx, vy, vz)
        gx, gy, gz = gx + a, gy + b, gz + c
    grad[0], grad[1], grad[2] = gx, gy, gz
    if mode == 2:
        hess[0, 0], hess[0, 1], hess[0, 2] = h00, h01, h02
        hess[1, 0], hess[1, 1], hess[1, 2] = h01, h11, h12
        hess[2, 0], hess[2, 1], hess[2, 2] = h02, h12, h22
    return value


class BlurWorkspace:
    """Scratch and arguments of the blurred objective for one problem (the interface of
    :class:`cm_bnb_ros.core.objective.smooth._Workspace`: ``value``, ``value_grad``, ``full``)."""

    def __init__(self, problem, sigma: float, reward: bool) -> None:
        cam = problem.camera
        self.taps = blur_taps(sigma)
        pad = self.taps.shape[0] // 2 + 3
        ph, pw = cam.height + 2 * pad, cam.width + 2 * pad
        self.b = np.ascontiguousarray(problem.bearings, np.float64)
        self.t = np.ascontiguousarray(problem.t, np.float64)
        self.cam = (cam.fx, cam.fy, cam.cx, cam.cy)
        self.reward = reward
        self.B, self.tmp = np.empty((ph, pw)), np.empty((ph, cam.width))
        self.img = np.empty((cam.height, cam.width))
        self.G, self.gimg = np.empty((3, ph, pw)), np.empty((3, cam.height, cam.width))
        self.ev = np.empty((problem.n_events, _k._NEV))
        self.ok = np.empty(problem.n_events, np.bool_)
        self.grad, self.hess = np.zeros(3), np.zeros((3, 3))
        self.evaluations = 0

    def _run(self, w: np.ndarray, mode: int) -> float:
        self.evaluations += 1
        return float(_evaluate(self.b, self.t, float(w[0]), float(w[1]), float(w[2]), *self.cam,
                               self.taps, self.reward, mode, self.B, self.tmp, self.img, self.G,
                               self.gimg, self.ev, self.ok, self.grad, self.hess))

    def value(self, w: np.ndarray) -> float:
        return self._run(w, 0)

    def value_grad(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        v = self._run(w, 1)
        return v, self.grad.copy()

    def full(self, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        v = self._run(w, 2)
        return v, self.grad.copy(), self.hess.copy()
