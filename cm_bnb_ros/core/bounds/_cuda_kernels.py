"""The CUDA kernels of :mod:`cm_bnb_ros.core.bounds.cuda` (private; read that module first).

* :func:`_g` -- the kernel profile (truncated or C1 cut Gaussian) at a squared distance: a
  numba ``njit`` function, so the CPU probe and the device kernels share it.
* :func:`_block_thresholds` -- the radius thresholds that decide the pixel-block side.
* :func:`_kernels` -- the device kernels, built (and ``numba.cuda`` imported) at the first
  call. Every kernel grid-strides over its work items (so any launch size is correct, and
  the simulator can run with a handful of threads); the float operations of the disc, the
  bound and the image are those of the CPU kernels (the CPU's own ``njit`` functions
  :func:`~cm_bnb_ros.core.bounds.geometry._disc_of`, :func:`~cm_bnb_ros.core.model.warp._rotate_one` and
  ``cm_bnb_ros.core.model.images._cut_gaussian`` are called from the device code), so the results
  differ only in the order in which the atomics and reductions sum them.

Buffers: ``img`` float64 (rows * P,) one image row per box or candidate, all zero between
launches (the reductions clear what they read); per-box ``cnt`` int32 / ``bmax``, ``bmin``
float64 (rows, L + 1) radius brackets, ``bad`` int32, ``sblk`` int64 (block side, 0 trivial),
``sos``, ``lo`` float64 (rows,).
"""

from __future__ import annotations

import functools
import math
from types import SimpleNamespace

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.geometry import _disc_of
from cm_bnb_ros.core.model.images import _cut_gaussian, cut_gaussian_constants
from cm_bnb_ros.core.model.warp import _rotate_one

_SLACK = 1.0 - 1e-12  # block thresholds are lowered by this factor (ties -> larger block)
_EV_CHUNK = 32  # events per work item of the (box, event) kernels
_MAX_BRACKETS = 32  # radius brackets at most (thresholds + 1)
cuda = None  # numba.cuda, set by _kernels()


@kernel
def _g(e2, kind, a, b, c, d):
    """Kernel value at squared distance ``e2`` (pixels^2), no cut test on ``e2`` itself.

    ``kind`` 0 (truncated Gaussian): ``a exp(-e2 b)`` with a = 1/(2 pi s^2), b = 1/(2 s^2).
    ``kind`` 1 (C1 cut Gaussian of :mod:`cm_bnb_ros.core.model.images`, the CPU's own function):
    ``q = e2 b`` with b = 1/s^2, and ``(a, d, c)`` its ``(norm, tail, c2)``."""
    if kind == 0:
        return a * math.exp(-e2 * b)
    return _cut_gaussian(e2 * b, a, d, c)


def _profile_args(profile: str, sigma: float, truncate: float
                  ) -> tuple[int, float, float, float, float]:
    """``(kind, a, b, c, d)`` of :func:`_g` for ``profile``, bandwidth ``sigma`` (pixels)
    and cut ``truncate`` (sigmas)."""
    if profile == "truncated":
        return 0, 1.0 / (2.0 * math.pi * sigma * sigma), 1.0 / (2.0 * sigma * sigma), 0.0, 0.0
    norm, tail, c2 = cut_gaussian_constants(sigma, truncate)
    return 1, norm, 1.0 / (sigma * sigma), c2, tail


def _block_thresholds(block, auto_radius: float, width: int, height: int
                      ) -> tuple[np.ndarray, np.ndarray, int]:
    """``(thr, pw, fixed)`` of the plan kernel: ascending thresholds (pixels, lowered by
    ``_SLACK``), the block side each stands for (0: the auto radius) and a fixed side (0:
    auto). Sides beyond the first power of two >= max(width, height) bound the same."""
    if block != "auto":
        return np.array([math.inf]), np.zeros(1, np.int64), int(block)
    pairs = [(float(auto_radius) * _SLACK, 0)]
    s = 2
    while s < 2 * max(width, height):
        pairs.append((s * _SLACK, s))
        s *= 2
    pairs.sort()
    return (np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs], np.int64), 0)


@functools.cache
def _kernels(threads: int) -> SimpleNamespace:
    """The CUDA kernels for blocks of ``threads`` threads (a power of two: the reductions'
    shared-memory trees), built and ``numba.cuda`` imported at the first call. Work items
    of the (box, event) kernels are (event chunk, box) pairs, box fastest: the threads of a
    warp read the same events (one broadcast load) and add into different boxes' rows (no
    atomic contention), and each thread pre-aggregates its chunk's per-box statistics."""
    global cuda  # a module global, so that the simulator swaps it inside the kernels
    from numba import cuda as _cuda
    from numba import float64, int32

    cuda = _cuda
    tpb = int(threads)

    @cuda.jit
    def reset(nb, cnt, bmax, bmin, bad, lo):
        for b in range(cuda.grid(1), nb, cuda.gridsize(1)):
            for j in range(cnt.shape[1]):
                cnt[b, j] = 0
                bmax[b, j] = -math.inf
                bmin[b, j] = math.inf
            bad[b] = 0
            lo[b] = 0.0

    @cuda.jit
    def radius_stats(bear, tt, cen, hd, nb, fx, fy, cx, cy, thr, cnt, bmax, bmin, bad):
        # per box: bad if some cone reaches behind the camera; else, per bracket k (radii r
        # with exactly k thresholds below r), the count, max and min of the disc radii
        n = tt.shape[0]
        nbr = thr.shape[0] + 1
        c_l = cuda.local.array(_MAX_BRACKETS, int32)
        mx_l = cuda.local.array(_MAX_BRACKETS, float64)
        mn_l = cuda.local.array(_MAX_BRACKETS, float64)
        for item in range(cuda.grid(1), nb * ((n + _EV_CHUNK - 1) // _EV_CHUNK), cuda.gridsize(1)):
            b = item % nb
            i0 = (item // nb) * _EV_CHUNK
            for j in range(nbr):
                c_l[j] = 0
                mx_l[j] = -math.inf
                mn_l[j] = math.inf
            ok = True
            for i in range(i0, min(i0 + _EV_CHUNK, n)):
                ok, _x, _y, r = _disc_of(bear[i, 0], bear[i, 1], bear[i, 2], tt[i], cen[b, 0],
                                         cen[b, 1], cen[b, 2], hd[b], fx, fy, cx, cy)
                if not ok:
                    break
                k = 0
                for j in range(nbr - 1):
                    if thr[j] < r:
                        k += 1
                c_l[k] += 1
                mx_l[k] = max(mx_l[k], r)
                mn_l[k] = min(mn_l[k], r)
            if not ok:
                bad[b] = 1
                continue
            for j in range(nbr):
                if c_l[j] > 0:
                    cuda.atomic.add(cnt, (b, j), c_l[j])
                    cuda.atomic.max(bmax, (b, j), mx_l[j])
                    cuda.atomic.min(bmin, (b, j), mn_l[j])

    @cuda.jit
    def plan(nb, n, thr, pw, fixed, cnt, bmax, bmin, bad, sblk):
        # the block side of _auto_block(median radius): pw[j] > 0 marks an "m >= pw[j]"
        # threshold, pw[j] == 0 the auto radius; "median > thr[j]" from the brackets
        for b in range(cuda.grid(1), nb, cuda.gridsize(1)):
            if bad[b] != 0:
                sblk[b] = 0
                continue
            if fixed > 0:
                sblk[b] = fixed
                continue
            nthr = thr.shape[0]
            c = 0
            amax = -math.inf
            s = 1
            big = False
            for j in range(nthr):
                c += cnt[b, j]
                amax = max(amax, bmax[b, j])
                if n % 2 == 1:
                    above = c <= (n - 1) // 2
                elif c <= n // 2 - 1:
                    above = True
                elif c >= n // 2 + 1:
                    above = False
                else:  # the two middle radii straddle thr[j]: numpy's mean of the two
                    bmin_gt = math.inf
                    for jj in range(j + 1, nthr + 1):
                        bmin_gt = min(bmin_gt, bmin[b, jj])
                    above = (amax + bmin_gt) / 2.0 > thr[j]
                if above:
                    if pw[j] > 0:
                        s = max(s, pw[j])
                    else:
                        big = True
            sblk[b] = s if big else 1

    @cuda.jit
    def splat(bear, tt, cen, hd, nb, fx, fy, cx, cy, radius, width, height, kind, ga, gb, gc, gd,
              sblk, hbar, lo):
        # Hbar of every (box, event) disc into the box's row; the lower-bound mass into lo
        n = tt.shape[0]
        npix = width * height
        for item in range(cuda.grid(1), nb * ((n + _EV_CHUNK - 1) // _EV_CHUNK), cuda.gridsize(1)):
            b = item % nb
            i0 = (item // nb) * _EV_CHUNK
            s = sblk[b]
            if s == 0:
                continue
            base = b * npix
            bw = (width + s - 1) // s
            acc = 0.0
            for i in range(i0, min(i0 + _EV_CHUNK, n)):
                ok, cxi, cyi, ri = _disc_of(bear[i, 0], bear[i, 1], bear[i, 2], tt[i], cen[b, 0],
                                            cen[b, 1], cen[b, 2], hd[b], fx, fy, cx, cy)
                reach = ri + radius
                x0 = max(0, int(math.ceil(cxi - reach)))
                x1 = min(width - 1, int(math.floor(cxi + reach)))
                y0 = max(0, int(math.ceil(cyi - reach)))
                y1 = min(height - 1, int(math.floor(cyi + reach)))
                if x0 > x1 or y0 > y1:
                    continue
                if s == 1:
                    for py in range(y0, y1 + 1):
                        ddy = py - cyi
                        for px in range(x0, x1 + 1):
                            ddx = px - cxi
                            e = math.sqrt(ddx * ddx + ddy * ddy) - ri
                            if e <= radius:
                                if e < 0.0:
                                    e = 0.0
                                cuda.atomic.add(hbar, base + py * width + px,
                                                _g(e * e, kind, ga, gb, gc, gd))
                else:
                    for by in range(y0 // s, y1 // s + 1):
                        ya = by * s
                        yb = min(ya + s - 1, height - 1)
                        ey = max(max(ya - cyi, cyi - yb), 0.0)
                        for bx in range(x0 // s, x1 // s + 1):
                            xa = bx * s
                            xb = min(xa + s - 1, width - 1)
                            ex = max(max(xa - cxi, cxi - xb), 0.0)
                            e = math.sqrt(ex * ex + ey * ey) - ri
                            if e <= radius:
                                if e < 0.0:
                                    e = 0.0
                                cuda.atomic.add(hbar, base + by * bw + bx,
                                                _g(e * e, kind, ga, gb, gc, gd))
                if ri < radius:  # lower bound: pixels with d + r <= radius
                    inner = radius - ri
                    for py in range(max(0, int(math.ceil(cyi - inner))),
                                    min(height - 1, int(math.floor(cyi + inner))) + 1):
                        ddy = py - cyi
                        for px in range(max(0, int(math.ceil(cxi - inner))),
                                        min(width - 1, int(math.floor(cxi + inner))) + 1):
                            ddx = px - cxi
                            e = math.sqrt(ddx * ddx + ddy * ddy) + ri
                            if e <= radius:
                                acc += _g(e * e, kind, ga, gb, gc, gd)
            if acc != 0.0:
                cuda.atomic.add(lo, b, acc)

    @cuda.jit
    def reduce_sos(nb, width, height, sblk, hbar, sos):
        # one thread block per box: sos[b] = sum_cells npix * Hbar^2; the row is cleared
        buf = cuda.shared.array(tpb, float64)
        tid = cuda.threadIdx.x
        npix = width * height
        for b in range(cuda.blockIdx.x, nb, cuda.gridDim.x):
            s = sblk[b]
            acc = 0.0
            if s != 0:
                bw = (width + s - 1) // s
                for k in range(tid, bw * ((height + s - 1) // s), tpb):
                    v = hbar[b * npix + k]
                    if v != 0.0:
                        by = k // bw
                        acc += min(s, width - (k - by * bw) * s) * min(s, height - by * s) * v * v
                        hbar[b * npix + k] = 0.0
            buf[tid] = acc
            cuda.syncthreads()
            step = tpb // 2
            while step > 0:
                if tid < step:
                    buf[tid] += buf[tid + step]
                cuda.syncthreads()
                step //= 2
            if tid == 0:
                sos[b] = buf[0]
            cuda.syncthreads()

    @cuda.jit
    def value_splat(bear, tt, om, nk, fx, fy, cx, cy, radius, width, height, kind, ga, gb, gc, gd,
                    img):
        # the exact image at omega om[k] into row k (as the CPU's continuous_image)
        n = tt.shape[0]
        npix = width * height
        r2max = radius * radius
        for item in range(cuda.grid(1), nk * ((n + _EV_CHUNK - 1) // _EV_CHUNK), cuda.gridsize(1)):
            k = item % nk
            i0 = (item // nk) * _EV_CHUNK
            for i in range(i0, min(i0 + _EV_CHUNK, n)):
                ti = tt[i]
                vx, vy, vz = _rotate_one(bear[i, 0], bear[i, 1], bear[i, 2], om[k, 0] * ti,
                                         om[k, 1] * ti, om[k, 2] * ti)
                if vz <= 0.0:
                    continue
                x = fx * vx / vz + cx
                y = fy * vy / vz + cy
                for py in range(max(0, int(math.ceil(y - radius))),
                                min(height - 1, int(math.floor(y + radius))) + 1):
                    dy = py - y
                    for px in range(max(0, int(math.ceil(x - radius))),
                                    min(width - 1, int(math.floor(x + radius))) + 1):
                        dx = px - x
                        d2 = dx * dx + dy * dy
                        if d2 <= r2max:
                            cuda.atomic.add(img, k * npix + py * width + px,
                                            _g(d2, kind, ga, gb, gc, gd))

    @cuda.jit
    def reduce_moment(nk, npix, second, img, tot, var):
        # one thread block per row: second == 0: tot[k] = sum of row k; else
        # var[k] = sum (v - tot[k] / P)^2 and the row is cleared
        buf = cuda.shared.array(tpb, float64)
        tid = cuda.threadIdx.x
        for k in range(cuda.blockIdx.x, nk, cuda.gridDim.x):
            mu = tot[k] / npix
            acc = 0.0
            for j in range(k * npix + tid, (k + 1) * npix, tpb):
                if second == 0:
                    acc += img[j]
                else:
                    acc += (img[j] - mu) * (img[j] - mu)
                    img[j] = 0.0
            buf[tid] = acc
            cuda.syncthreads()
            step = tpb // 2
            while step > 0:
                if tid < step:
                    buf[tid] += buf[tid + step]
                cuda.syncthreads()
                step //= 2
            if tid == 0:
                if second == 0:
                    tot[k] = buf[0]
                else:
                    var[k] = buf[0]
            cuda.syncthreads()

    @cuda.jit
    def fill(arr, n, value):
        for j in range(cuda.grid(1), n, cuda.gridsize(1)):
            arr[j] = value

    return SimpleNamespace(cuda=cuda, reset=reset, radius_stats=radius_stats, plan=plan,
                           splat=splat, reduce_sos=reduce_sos, value_splat=value_splat,
                           reduce_moment=reduce_moment, fill=fill)
