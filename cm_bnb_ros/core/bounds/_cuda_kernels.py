"""The CUDA kernels of :mod:`cm_bnb_ros.core.bounds.cuda` (private; read that module first).

* :func:`_g` -- the kernel profile (truncated or C1 cut Gaussian) at a squared distance: a
  numba ``njit`` function, so the CPU probe and the device kernels share it.
* :func:`_expansion_of` -- one event's warp and derivative bounds at a box centre, the
  operations of ``taylor._event_expansion`` on a bearing given as three numbers.
* :func:`_block_thresholds` -- the radius thresholds that decide the pixel-block side.
* :func:`_kernels` -- the device kernels, built (and ``numba.cuda`` imported) at the first
  call. Every kernel grid-strides over its work items (so any launch size is correct, and
  the simulator can run with a handful of threads); the float operations of the disc, the
  bounds and the image are those of the CPU kernels (the CPU's own ``njit`` functions
  :func:`~cm_bnb_ros.core.bounds.geometry._disc_of`, :func:`~cm_bnb_ros.core.model.warp._rotate_one`,
  ``cm_bnb_ros.core.model.images._cut_gaussian`` and ``_rotate`` / ``_chain`` of
  ``cm_bnb_ros.core.objective._smooth_kernels`` are called from the device code), so the
  results differ only in the order in which the atomics and reductions sum them.

Buffers: ``img`` float64 (rows * P,) one image row per box or candidate, all zero between
launches (the reductions clear what they read); per-box ``cnt`` int32 / ``bmax``, ``bmin``
float64 (rows, L + 1) radius brackets, ``bad`` int32 (events whose cone reaches behind the
camera), ``sblk`` int64 (block side, 0 trivial), ``sos``, ``lo``, ``mlo``, ``mhi``, ``exc``,
``hmax``, ``knap`` float64 (rows,). The second-order bound's: ``ta``, ``tr`` float64 (rows *
P,), ``tg`` (rows * P * 3,), likewise all zero between launches, per-box ``tbad`` int32 and
the bound float64 (rows,).
"""

from __future__ import annotations

import functools
import math
from types import SimpleNamespace

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.continuous import _LO_SKIP_RADIUS
from cm_bnb_ros.core.bounds.geometry import _SQRT3, _disc_of
from cm_bnb_ros.core.model.images import _cut_gaussian, cut_gaussian_constants
from cm_bnb_ros.core.model.warp import _rotate_one
from cm_bnb_ros.core.objective._smooth_kernels import _chain, _rotate

_SLACK = 1.0 - 1e-12  # block thresholds are lowered by this factor (ties -> larger block)
_SQRT2 = math.sqrt(2.0)
_EV_CHUNK = 32  # events per work item of the (box, event) kernels
_MAX_BRACKETS = 32  # radius brackets at most (thresholds + 1)
_KNAP_BINS = 512  # bins of one level of the device knapsack (cuda.py)
_KNAP_LEVELS = 8  # its levels at most (512^7 > 2^53: the last bins hold one value)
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


@kernel
def _expansion_of(bx, by, bz, ti, wx, wy, wz, sq3h, fx, fy, cx, cy):
    """:func:`cm_bnb_ros.core.bounds.taylor._event_expansion` of one event given by its
    bearing ``(bx, by, bz)`` (the device cannot pass the bearings array to a CPU function):
    the same operations in the same order, on the CPU's own ``_rotate`` and ``_chain``
    (``test_cuda_bounds`` checks that both return the same bits). Returns ``(ok, x, y,
    dx/dw (3), dy/dw (3), a_i, b_i, 1 + rho_i^2)``; ``ok`` False when the cone reaches pi/2."""
    phx, phy, phz = wx * ti, wy * ti, wz * ti
    vx, vy, vz, cc2, cc3 = _rotate(bx, by, bz, phx, phy, phz)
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
    def reset(nb, cnt, bmax, bmin, bad, lo, mlo, mhi, exc):
        for b in range(cuda.grid(1), nb, cuda.gridsize(1)):
            for j in range(cnt.shape[1]):
                cnt[b, j] = 0
                bmax[b, j] = -math.inf
                bmin[b, j] = math.inf
            bad[b] = 0
            lo[b] = 0.0
            mlo[b] = 0.0
            mhi[b] = 0.0
            exc[b] = 0.0

    @cuda.jit
    def radius_stats(bear, tt, cen, hd, nb, fx, fy, cx, cy, thr, cnt, bmax, bmin, bad):
        # per box: bad[b] counts the events whose cone reaches behind the camera; per
        # bracket k (radii r with exactly k thresholds below r), the count, max and min of
        # the other events' disc radii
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
            nbad = 0
            for i in range(i0, min(i0 + _EV_CHUNK, n)):
                ok, _x, _y, r = _disc_of(bear[i, 0], bear[i, 1], bear[i, 2], tt[i], cen[b, 0],
                                         cen[b, 1], cen[b, 2], hd[b], fx, fy, cx, cy)
                if not ok:
                    nbad += 1
                    continue
                k = 0
                for j in range(nbr - 1):
                    if thr[j] < r:
                        k += 1
                c_l[k] += 1
                mx_l[k] = max(mx_l[k], r)
                mn_l[k] = min(mn_l[k], r)
            if nbad > 0:
                cuda.atomic.add(bad, b, nbad)
            for j in range(nbr):
                if c_l[j] > 0:
                    cuda.atomic.add(cnt, (b, j), c_l[j])
                    cuda.atomic.max(bmax, (b, j), mx_l[j])
                    cuda.atomic.min(bmin, (b, j), mn_l[j])

    @cuda.jit
    def plan(nb, n_all, mass, thr, pw, fixed, cnt, bmax, bmin, bad, sblk):
        # the block side of _auto_block(median radius): pw[j] > 0 marks an "m >= pw[j]"
        # threshold, pw[j] == 0 the auto radius; "median > thr[j]" from the brackets. The
        # median is that of the good events' radii (mass != 0; 0: a box with a bad event
        # is trivial); sblk 0: trivial (or, mass != 0, no good event)
        for b in range(cuda.grid(1), nb, cuda.gridsize(1)):
            n = n_all - bad[b]
            if (mass == 0 and bad[b] != 0) or n == 0:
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
              l_min, l_max, e_max, sblk, hbar, lo, mlo, mhi, exc):
        # Hbar of every (box, good event) disc into the box's row; per box the plain
        # lower-bound mass into lo and the mass-coupled tallies M_lo, M_hi and the self
        # excess into mlo, mhi, exc (continuous._continuous_bound_kernel's, event by event;
        # the plain bound passes l_min 0, l_max and e_max inf)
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
            a_mlo = 0.0
            a_mhi = 0.0
            a_exc = 0.0
            for i in range(i0, min(i0 + _EV_CHUNK, n)):
                ok, cxi, cyi, ri = _disc_of(bear[i, 0], bear[i, 1], bear[i, 2], tt[i], cen[b, 0],
                                            cen[b, 1], cen[b, 2], hd[b], fx, fy, cx, cy)
                if not ok:
                    continue  # bounded apart (mass-coupled), or the box is trivial (plain)
                reach = ri + radius
                x0 = max(0, int(math.ceil(cxi - reach)))
                x1 = min(width - 1, int(math.floor(cxi + reach)))
                y0 = max(0, int(math.ceil(cyi - reach)))
                y1 = min(height - 1, int(math.floor(cyi + reach)))
                if x0 > x1 or y0 > y1:
                    continue
                up = 0.0
                sq = 0.0
                if s == 1:
                    for py in range(y0, y1 + 1):
                        ddy = py - cyi
                        for px in range(x0, x1 + 1):
                            ddx = px - cxi
                            e = math.sqrt(ddx * ddx + ddy * ddy) - ri
                            if e <= radius:
                                if e < 0.0:
                                    e = 0.0
                                v = _g(e * e, kind, ga, gb, gc, gd)
                                cuda.atomic.add(hbar, base + py * width + px, v)
                                up += v
                                sq += v * v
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
                                v = _g(e * e, kind, ga, gb, gc, gd)
                                cuda.atomic.add(hbar, base + by * bw + bx, v)
                                cells = (yb - ya + 1) * (xb - xa + 1)
                                up += v * cells
                                sq += v * v * cells
                interior = (cxi - reach > -1.0 and cxi + reach < width and cyi - reach > -1.0
                            and cyi + reach < height)
                a_mhi += min(up, l_max)
                if sq > e_max:
                    a_exc += sq - e_max
                if interior and l_min > 0.0 and ri > _LO_SKIP_RADIUS:
                    a_mlo += l_min  # (39) is below L_min at such radii
                    continue
                lo_i = 0.0
                if ri < radius:  # lower bound (39): pixels with d + r <= radius
                    inner = radius - ri
                    for py in range(max(0, int(math.ceil(cyi - inner))),
                                    min(height - 1, int(math.floor(cyi + inner))) + 1):
                        ddy = py - cyi
                        for px in range(max(0, int(math.ceil(cxi - inner))),
                                        min(width - 1, int(math.floor(cxi + inner))) + 1):
                            ddx = px - cxi
                            e = math.sqrt(ddx * ddx + ddy * ddy) + ri
                            if e <= radius:
                                lo_i += _g(e * e, kind, ga, gb, gc, gd)
                acc += lo_i
                if interior:
                    lo_i = max(lo_i, l_min)  # every lattice point the kernel reaches is a pixel
                a_mlo += lo_i
            if acc != 0.0:
                cuda.atomic.add(lo, b, acc)
            if a_mlo != 0.0:
                cuda.atomic.add(mlo, b, a_mlo)
            if a_mhi != 0.0:
                cuda.atomic.add(mhi, b, a_mhi)
            if a_exc != 0.0:
                cuda.atomic.add(exc, b, a_exc)

    @cuda.jit(device=True)
    def _block_sum(buf, tid, value):
        # the sum (over the thread block) of every thread's value, returned to all threads
        cuda.syncthreads()
        buf[tid] = value
        cuda.syncthreads()
        step = tpb // 2
        while step > 0:
            if tid < step:
                buf[tid] += buf[tid + step]
            cuda.syncthreads()
            step //= 2
        return buf[0]

    @cuda.jit(device=True)
    def _block_max(buf, tid, value):
        # as _block_sum, the maximum
        cuda.syncthreads()
        buf[tid] = value
        cuda.syncthreads()
        step = tpb // 2
        while step > 0:
            if tid < step:
                buf[tid] = max(buf[tid], buf[tid + step])
            cuda.syncthreads()
            step //= 2
        return buf[0]

    @cuda.jit
    def reduce_bound(nb, width, height, mass, sblk, hbar, mhi, sos, hmax, knap):
        # one thread block per box: sos[b] = sum_cells npix Hbar^2, hmax[b] = max Hbar and
        # (mass != 0) knap[b] the knapsack bound of the budget mhi[b] (1 + 1e-12) (module
        # docstring of cuda.py: -1 where the budget does not bind); the row is cleared
        buf = cuda.shared.array(tpb, float64)
        bm = cuda.shared.array(_KNAP_BINS, float64)  # per bin: mass, sum of mass x value,
        bs = cuda.shared.array(_KNAP_BINS, float64)  # smallest and largest value
        bl = cuda.shared.array(_KNAP_BINS, float64)
        bu = cuda.shared.array(_KNAP_BINS, float64)
        st = cuda.shared.array(5, float64)  # range low, high, value so far, mass left, going on
        tid = cuda.threadIdx.x
        npix = width * height
        for b in range(cuda.blockIdx.x, nb, cuda.gridDim.x):
            s = sblk[b]
            if s == 0:  # trivial: the host sets the bound
                if tid == 0:
                    sos[b] = 0.0
                    hmax[b] = 0.0
                    knap[b] = -1.0
                continue
            bw = (width + s - 1) // s
            cells = bw * ((height + s - 1) // s)
            row = b * npix
            a_s = 0.0
            a_t = 0.0
            a_m = 0.0
            for k in range(tid, cells, tpb):
                v = hbar[row + k]
                if v != 0.0:
                    by = k // bw
                    w = min(s, width - (k - by * bw) * s) * min(s, height - by * s) * v
                    a_s += w * v
                    a_t += w
                    a_m = max(a_m, v)
                    if mass == 0:
                        hbar[row + k] = 0.0
            a_s = _block_sum(buf, tid, a_s)
            a_t = _block_sum(buf, tid, a_t)
            a_m = _block_max(buf, tid, a_m)
            budget = mhi[b] * (1.0 + 1e-12)
            if tid == 0:
                st[0] = 0.0
                st[1] = a_m
                st[2] = 0.0
                st[3] = budget
                st[4] = 1.0 if (mass != 0 and a_m > 0.0 and a_t > budget) else 0.0
            cuda.syncthreads()
            for level in range(_KNAP_LEVELS):
                if st[4] == 0.0:
                    break
                for q in range(tid, _KNAP_BINS, tpb):
                    bm[q] = 0.0
                    bs[q] = 0.0
                    bl[q] = math.inf
                    bu[q] = -math.inf
                cuda.syncthreads()
                low = st[0]
                high = st[1]
                scale = _KNAP_BINS / (high - low)
                for k in range(tid, cells, tpb):
                    v = hbar[row + k]
                    if v > 0.0 and v >= low and v <= high:
                        q = min(int((v - low) * scale), _KNAP_BINS - 1)
                        by = k // bw
                        w = min(s, width - (k - by * bw) * s) * min(s, height - by * s) * v
                        cuda.atomic.add(bm, q, w)
                        cuda.atomic.add(bs, q, w * v)
                        cuda.atomic.min(bl, q, v)
                        cuda.atomic.max(bu, q, v)
                cuda.syncthreads()
                if tid == 0:
                    acc = st[2]
                    left = st[3]
                    cut = -1
                    for q in range(_KNAP_BINS - 1, -1, -1):
                        if bm[q] <= left:  # the bins above the cut go in whole
                            acc += bs[q]
                            left -= bm[q]
                        else:
                            cut = q
                            break
                    if cut < 0 or left <= 0.0:
                        st[4] = 0.0
                    elif bl[cut] == bu[cut] or level == _KNAP_LEVELS - 1:
                        acc += left * bu[cut]  # at most the value of every item left
                        st[4] = 0.0
                    else:  # refine the cut bin: exactly the items valued in [bl, bu]
                        st[0] = bl[cut]
                        st[1] = bu[cut]
                    st[2] = acc
                    st[3] = left
                cuda.syncthreads()
            if mass != 0:
                for k in range(tid, cells, tpb):
                    if hbar[row + k] != 0.0:
                        hbar[row + k] = 0.0
            if tid == 0:
                sos[b] = a_s
                hmax[b] = a_m
                if mass == 0:
                    knap[b] = -1.0
                elif a_m <= 0.0:
                    knap[b] = 0.0
                elif a_t <= budget:
                    knap[b] = -1.0  # the budget does not bind
                else:
                    knap[b] = st[2]
            cuda.syncthreads()

    @cuda.jit
    def taylor_splat(bear, tt, cen, hh, nb, fx, fy, cx, cy, sigma, radius, norm, tail, c2, phi1,
                     phi2, step, width, height, ta, tg, tr, tbad):
        # per (box, event chunk): A_j, G_j (3 per pixel) and sum_i K_ij of each box's pixels
        # into its rows of ta, tg, tr (taylor._taylor_fields' sums, event by event); tbad[b]
        # > 0: some cone of box b reaches pi/2 (its bound is inf)
        n = tt.shape[0]
        npix = width * height
        inv_s2 = 1.0 / (sigma * sigma)
        last = phi1.shape[0] - 1
        for item in range(cuda.grid(1), nb * ((n + _EV_CHUNK - 1) // _EV_CHUNK), cuda.gridsize(1)):
            b = item % nb
            i0 = (item // nb) * _EV_CHUNK
            if tbad[b] != 0:
                continue
            sq3h = _SQRT3 * hh[b]
            base = b * npix
            for i in range(i0, min(i0 + _EV_CHUNK, n)):
                ok, x, y, j0x, j0y, j0z, j1x, j1y, j1z, ai, bi, _one = _expansion_of(
                    bear[i, 0], bear[i, 1], bear[i, 2], tt[i], cen[b, 0], cen[b, 1], cen[b, 2],
                    sq3h, fx, fy, cx, cy)
                if not ok:
                    cuda.atomic.add(tbad, b, 1)
                    break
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
                        j = base + py * width + px
                        cuda.atomic.add(tr, j, phi2[k] * ai * ai + phi1[k] * bi)
                        if d < radius:
                            q = d * d * inv_s2
                            e = math.exp(-0.5 * q)
                            cuda.atomic.add(ta, j, norm * (e - tail * (1.0 + 0.5 * (c2 - q))))
                            kk = norm * inv_s2 * (e - tail)
                            cuda.atomic.add(tg, 3 * j, kk * (dx * j0x + dy * j1x))
                            cuda.atomic.add(tg, 3 * j + 1, kk * (dx * j0y + dy * j1y))
                            cuda.atomic.add(tg, 3 * j + 2, kk * (dx * j0z + dy * j1z))

    @cuda.jit
    def taylor_reduce(nb, npix, hh, ta, tg, tr, tbad, out):
        # one thread block per box: out[b] = the largest F over the 8 corners, inflated by
        # a relative 1e-12 (taylor._taylor_corners), inf where tbad[b] > 0; rows cleared
        buf = cuda.shared.array(tpb, float64)
        tot = cuda.shared.array(13, float64)
        loc = cuda.local.array(13, float64)
        tid = cuda.threadIdx.x
        for b in range(cuda.blockIdx.x, nb, cuda.gridDim.x):
            half = hh[b]
            scale = 1.5 * half * half
            for q in range(13):
                loc[q] = 0.0
            for j in range(b * npix + tid, (b + 1) * npix, tpb):
                a = ta[j]
                g0 = tg[3 * j]
                g1 = tg[3 * j + 1]
                g2 = tg[3 * j + 2]
                r = tr[j]
                if a == 0.0 and r == 0.0 and g0 == 0.0 and g1 == 0.0 and g2 == 0.0:
                    continue  # an untouched pixel adds 0 to every sum
                ga = g0 * half
                gb = g1 * half
                gc = g2 * half
                rho = scale * r
                loc[0] += a
                loc[1] += ga
                loc[2] += gb
                loc[3] += gc
                loc[4] += rho
                for k in range(8):
                    v = a + (ga if k & 1 else -ga) + (gb if k & 2 else -gb) + (gc if k & 4 else -gc)
                    v = abs(v) + rho
                    loc[5 + k] += v * v
                ta[j] = 0.0
                tg[3 * j] = 0.0
                tg[3 * j + 1] = 0.0
                tg[3 * j + 2] = 0.0
                tr[j] = 0.0
            for q in range(13):
                v = _block_sum(buf, tid, loc[q])
                if tid == 0:
                    tot[q] = v
            if tid == 0:
                if tbad[b] != 0:
                    out[b] = math.inf
                else:
                    p = float(npix)
                    m0 = max((tot[0] - tot[4]) / p, 0.0)
                    best = -math.inf
                    for k in range(8):
                        dmu = ((tot[1] if k & 1 else -tot[1]) + (tot[2] if k & 2 else -tot[2])
                               + (tot[3] if k & 4 else -tot[3]))
                        mlo = (tot[0] + dmu - tot[4]) / p
                        f = tot[5 + k] / p + m0 * m0 - 2.0 * m0 * mlo
                        if f > best:
                            best = f
                    out[b] = best + 1e-12 * abs(best)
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
                           splat=splat, reduce_bound=reduce_bound, taylor_splat=taylor_splat,
                           taylor_reduce=taylor_reduce, value_splat=value_splat,
                           reduce_moment=reduce_moment, fill=fill)
