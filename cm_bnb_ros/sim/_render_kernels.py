"""The simulator's numba kernels (private; :func:`cm_bnb_ros.sim.simulator.simulate` is the
validated entry point and documents the model).

* ``_step_times`` -- the adaptive time steps (int64 microseconds) from a bound of
  ``|omega|`` on a grid;
* ``_initial_kernel`` -- every pixel's log intensity at t = 0;
* ``_events_kernel`` -- the contrast-threshold events of every pixel over the steps
  (parallel over pixels for the rendering, sequential and deterministic for the events);
* ``_grow`` -- doubles an output buffer.

Arrays: bearings float64 (P, 3) (camera frame, one per pixel in row-major order), the
texture's float32 (H, W) log intensity (:class:`~cm_bnb_ros.sim.scene.SphereTexture`),
rotations float64 (K + 1, 3, 3) ``R_wc`` at the K + 1 step times (microseconds).
Nothing is compiled at import (``cm_bnb_ros._numba.kernel`` is lazy).
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel, numba
from cm_bnb_ros.sim.scene import _sample_one


@kernel
def _step_times(speed_max, grid_us, total_us, min_us, max_us, us_per_px_rad):
    """Adaptive step times (int64 microseconds, 0 ... total_us).

    ``speed_max[j]`` bounds |omega| over ``[j grid_us, (j + 1) grid_us]``; a step from
    ``t`` lasts ``us_per_px_rad / max |omega| over [t, t + max_us]`` clipped to
    ``[min_us, max_us]`` (``us_per_px_rad`` = max_step_px / (pixels per radian) * 1e6).
    """
    cap = 1024
    out = np.empty(cap, np.int64)
    out[0] = 0
    n = 1
    t = np.int64(0)
    ng = speed_max.shape[0]
    while t < total_us:
        j0 = t // grid_us
        j1 = (t + max_us) // grid_us
        w = 0.0
        for j in range(j0, min(j1 + 1, ng)):
            if speed_max[j] > w:
                w = speed_max[j]
        if w > 0.0:
            dt = us_per_px_rad / w
            if dt > max_us:
                dt = max_us
        else:
            dt = max_us
        step = np.int64(math.floor(dt))
        if step < min_us:
            step = min_us
        t = t + step
        if t > total_us:
            t = total_us
        if n >= cap:
            bigger = np.empty(2 * cap, np.int64)
            bigger[:n] = out[:n]
            out = bigger
            cap = 2 * cap
        out[n] = t
        n += 1
    return out[:n]


@kernel
def _grow(a, n):
    b = np.empty(2 * a.shape[0] + 16, a.dtype)
    b[:n] = a[:n]
    return b


@kernel
def _initial_kernel(bear, tex, out):
    for i in range(bear.shape[0]):
        out[i] = _sample_one(tex, bear[i, 0], bear[i, 1], bear[i, 2])


@kernel(parallel=True)
def _events_kernel(bear, tex, rot, t_steps, cp, cn, refr, ref, lprev, blind, pend, cap0):
    """Contrast-threshold events over the steps; per-pixel state arrays updated in place.

    Returns (t_us int64, pixel int32, polarity int8, max |dL| / threshold).
    """
    npix = bear.shape[0]
    nsteps = t_steps.shape[0] - 1
    lnew = np.empty(npix, np.float64)
    out_t = np.empty(cap0, np.int64)
    out_i = np.empty(cap0, np.int32)
    out_p = np.empty(cap0, np.int8)
    n = 0
    st = np.empty(4096, np.float64)
    si = np.empty(4096, np.int32)
    sp = np.empty(4096, np.int8)
    max_ratio = 0.0
    for k in range(nsteps):
        t0 = t_steps[k]
        t1 = t_steps[k + 1]
        dt = t1 - t0
        r00 = rot[k + 1, 0, 0]
        r01 = rot[k + 1, 0, 1]
        r02 = rot[k + 1, 0, 2]
        r10 = rot[k + 1, 1, 0]
        r11 = rot[k + 1, 1, 1]
        r12 = rot[k + 1, 1, 2]
        r20 = rot[k + 1, 2, 0]
        r21 = rot[k + 1, 2, 1]
        r22 = rot[k + 1, 2, 2]
        for i in numba.prange(npix):
            bx = bear[i, 0]
            by = bear[i, 1]
            bz = bear[i, 2]
            lnew[i] = _sample_one(tex, r00 * bx + r01 * by + r02 * bz,
                                  r10 * bx + r11 * by + r12 * bz,
                                  r20 * bx + r21 * by + r22 * bz)
        m = 0
        for i in range(npix):
            lo = lprev[i]
            ln = lnew[i]
            lprev[i] = ln
            d = ln - lo
            c_min = cp[i] if cp[i] < cn[i] else cn[i]
            ratio = abs(d) / c_min
            if ratio > max_ratio:
                max_ratio = ratio
            s = t0
            if pend[i]:
                if blind[i] >= t1:
                    continue
                if blind[i] > t0:
                    s = blind[i]
                ref[i] = lo + d * (s - t0) / dt
                pend[i] = 0
            while True:
                r = ref[i]
                if d > 0.0 and ln >= r + cp[i]:
                    lev = r + cp[i]
                    pol = 1
                elif d < 0.0 and ln <= r - cn[i]:
                    lev = r - cn[i]
                    pol = 0
                else:
                    break
                te = t0 + (lev - lo) / d * dt
                if te < s:
                    te = s
                if te > t1:
                    te = t1
                if m >= st.shape[0]:
                    st = _grow(st, m)
                    si = _grow(si, m)
                    sp = _grow(sp, m)
                st[m] = te
                si[m] = i
                sp[m] = pol
                m += 1
                if refr > 0.0:
                    b = te + refr
                    if b >= t1:
                        blind[i] = b
                        pend[i] = 1
                        break
                    s = b
                    ref[i] = lo + d * (b - t0) / dt
                else:
                    ref[i] = lev
                    s = te
        if m:
            keys = np.empty(m, np.int64)
            for j in range(m):
                keys[j] = np.int64(math.floor(st[j]))
            order = np.argsort(keys, kind="mergesort")
            while n + m > out_t.shape[0]:
                out_t = _grow(out_t, n)
                out_i = _grow(out_i, n)
                out_p = _grow(out_p, n)
            for j in range(m):
                o = order[j]
                out_t[n] = keys[o]
                out_i[n] = si[o]
                out_p[n] = sp[o]
                n += 1
    return out_t[:n], out_i[:n], out_p[:n], max_ratio
