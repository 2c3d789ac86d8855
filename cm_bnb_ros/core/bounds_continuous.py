"""Bounds of the continuous-image contrast over a box (CMBnB1; Sec. 3, eqs. 23, 39-40).

A box ``B`` is the cube ``centre + [-half, half]^3`` (rad/s); each event's disc
``D_i = (c_i, r_i)`` holds every position ``u'_i`` it can be warped to by an ``omega`` of
``B`` (:mod:`cm_bnb_ros.core.geometry`). The image is the C1 cut Gaussian one of
:func:`cm_bnb_ros.core.images.continuous_image`, ``H_j = sum_i g(|x_j - u'_i|)``, with ``g``
non-negative and non-increasing in the distance (proved in :mod:`cm_bnb_ros.core.images`).

The bound
---------
With ``g`` non-increasing in distance, ``g(|x_j - u'_i|) <= g(max(|x_j - c_i| - r_i, 0))``
(the warped point is in the disc) and ``>= g(|x_j - c_i| + r_i)``. Summing over events
bounds every pixel from above (``Hbar``) and below (``Hlo``); ``H_j >= 0`` gives
``S <= sum_j Hbar_j^2``, and ``mu >= mean_j Hlo_j >= 0``, so
``C = S / P - mu^2 <= sum_j Hbar_j^2 / P - (mean_j Hlo_j)^2`` (A1). At a point box
``r_i = 0`` and both are ``H`` (A2). With blocks, the distance from ``c_i`` to the
rectangle spanned by the block's pixel centres replaces ``|x_j - c_i|`` in ``Hbar`` (a lower
bound on every pixel's distance), and each block contributes ``npix * Hbar_b^2``. If some
event's cone reaches behind the camera, every pixel value is at most ``N g(0)``.
"""

from __future__ import annotations

import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.geometry import (_SQRT3, BoundParts, _auto_block, _check_block, _check_box,
                                      _discs_kernel)
from cm_bnb_ros.core.images import DEFAULT_TRUNCATE, _cut_gaussian, cut_gaussian_constants
from cm_bnb_ros.core.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["ContinuousBounder"]


@kernel
def _continuous_bound_kernel(dx, dy, dr, sigma, radius, norm, tail, c2, width, height, s, hbar):
    """Returns (Sbar, sum of Hlo over pixels). ``hbar`` float64 scratch >= blocks."""
    bw = (width + s - 1) // s
    bh = (height + s - 1) // s
    hbar[: bw * bh] = 0.0
    inv_s2 = 1.0 / (sigma * sigma)
    lo_sum = 0.0
    for i in range(dx.shape[0]):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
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
                    d = math.sqrt(ddx * ddx + ddy * ddy)
                    e = d - ri
                    if e <= radius:
                        if e < 0.0:
                            e = 0.0
                        hbar[py * width + px] += _cut_gaussian(e * e * inv_s2, norm, tail, c2)
        else:
            for by in range(y0 // s, y1 // s + 1):
                ya = by * s
                yb = min(ya + s - 1, height - 1)
                ey = max(ya - cyi, cyi - yb, 0.0)
                for bx in range(x0 // s, x1 // s + 1):
                    xa = bx * s
                    xb = min(xa + s - 1, width - 1)
                    ex = max(xa - cxi, cxi - xb, 0.0)
                    e = math.sqrt(ex * ex + ey * ey) - ri
                    if e <= radius:
                        if e < 0.0:
                            e = 0.0
                        hbar[by * bw + bx] += _cut_gaussian(e * e * inv_s2, norm, tail, c2)
        if ri < radius:  # lower bound (39): pixels with d + r <= radius
            inner = radius - ri
            lx0 = max(0, int(math.ceil(cxi - inner)))
            lx1 = min(width - 1, int(math.floor(cxi + inner)))
            ly0 = max(0, int(math.ceil(cyi - inner)))
            ly1 = min(height - 1, int(math.floor(cyi + inner)))
            for py in range(ly0, ly1 + 1):
                ddy = py - cyi
                for px in range(lx0, lx1 + 1):
                    ddx = px - cxi
                    e = math.sqrt(ddx * ddx + ddy * ddy) + ri
                    if e <= radius:
                        lo_sum += _cut_gaussian(e * e * inv_s2, norm, tail, c2)
    sos = 0.0
    for by in range(bh):
        nyy = min(s, height - by * s)
        for bx in range(bw):
            nxx = min(s, width - bx * s)
            v = hbar[by * bw + bx]
            sos += nxx * nyy * v * v
    return sos, lo_sum


class ContinuousBounder:
    """Upper bounds of the continuous-image contrast over boxes (CMBnB1, eqs. 23, 39-40).

    Args:
        problem: the window.
        sigma: Gaussian bandwidth, pixels.  truncate: kernel support in sigmas.
        block: ``"auto"`` (:func:`~cm_bnb_ros.core.geometry._auto_block` of the median disc
            radius) or a fixed positive int (pixel blocks for the upper image).
        auto_radius: median disc radius (pixels) up to which ``"auto"`` uses single pixels.

    Raises:
        InputError: a bad sigma, truncate or block; a bad box in :meth:`parts`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 block: str | int = "auto", auto_radius: float = 1.5) -> None:
        if not (sigma > 0 and math.isfinite(sigma)) or not (truncate > 0 and math.isfinite(truncate)):
            raise InputError(f"sigma and truncate must be positive and finite (sigma={sigma}, "
                             f"truncate={truncate})")
        _check_block(block)
        self.problem = problem
        self.sigma = float(sigma)
        self.radius = float(truncate) * float(sigma)
        self._kernel = cut_gaussian_constants(self.sigma, float(truncate))
        self.block = block
        self.auto_radius = float(auto_radius)
        n = problem.n_events
        self._x, self._y, self._r = np.empty(n), np.empty(n), np.empty(n)
        self._hbar = np.zeros(problem.camera.n_pixels, np.float64)
        self._P = float(problem.camera.n_pixels)
        self.evaluations = 0

    def parts(self, centre, half: float) -> BoundParts:
        """Bound pieces of the cube ``centre + [-half, half]^3`` (rad/s)."""
        c, h = _check_box(centre, half)
        p = self.problem
        cam = p.camera
        self.evaluations += 1
        ok = _discs_kernel(p.bearings, p.t, c[0], c[1], c[2], _SQRT3 * h,
                           cam.fx, cam.fy, cam.cx, cam.cy, self._x, self._y, self._r)
        norm, tail, c2 = self._kernel
        g0 = norm * (1.0 - tail * (1.0 + 0.5 * c2))  # g(0), the kernel's maximum
        n = p.n_events
        if not ok:
            # Every pixel value is at most N g(0): S <= P (N g0)^2, mu >= 0.
            return BoundParts((n * g0) ** 2, self._P * (n * g0) ** 2, 0.0, 0)
        if self.block == "auto":
            r_median = float(np.median(self._r)) if n else 0.0
            s = _auto_block(r_median, self.auto_radius)
        else:
            s = int(self.block)
        sos, lo_sum = _continuous_bound_kernel(self._x, self._y, self._r, self.sigma, self.radius,
                                               norm, tail, c2, cam.width, cam.height, s, self._hbar)
        mean_lo = lo_sum / self._P
        return BoundParts(sos / self._P - mean_lo * mean_lo, sos, mean_lo, s)

    def upper(self, centre, half: float) -> float:
        """The continuous-contrast upper bound of the cube."""
        return self.parts(centre, half).upper
