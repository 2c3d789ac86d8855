"""Event images and their contrast, eqs. (1) and (3)-(5).

* Discrete image ``H_d`` (3): a warped event counts in the pixel whose centre is nearest,
  i.e. pixel ``(floor(x + 0.5), floor(y + 0.5))``; events warped outside the
  ``width x height`` grid count nowhere.
* Continuous image ``H_c`` (1): each warped event spreads the *C1 cut Gaussian* over the
  pixel centres: with ``q = d^2 / sigma^2`` and the cut ``c = truncate`` (3 by default),
  ``g(d) = [exp(-q/2) - e^(-c^2/2) (1 + (c^2 - q)/2)] / Z`` for ``q <= c^2`` and 0 beyond,
  ``Z = pi sigma^2 (2 - e^(-c^2/2) (2 + c^2 + c^4/4))`` (for ``c = 3``:
  ``pi sigma^2 (2 - 31.25 e^(-9/2))``). It is the Gaussian minus the tangent of
  ``exp(-q/2)`` at the cut, so ``g`` and its slope are 0 at ``d = c sigma`` (the contrast
  is C1 in ``omega``: no jumps where a pixel centre crosses the support circle), ``g`` is
  non-negative and non-increasing in ``d`` (``dg/dq = (e^(-c^2/2) - e^(-q/2)) / (2Z) <= 0``),
  and its integral over the plane is 1 (``Z`` is that integral of the numerator:
  ``pi int_0^{c^2} (e^(-u/2) - e^(-c^2/2)(1 + (c^2 - u)/2)) du``). ``H_c`` is exactly
  computable from the pixels within ``c sigma`` of each event.
* Contrast ``C = (1/P) sum_j (H_j - mu)^2 = S / P - mu^2`` with ``S = sum_j H_j^2`` and
  ``mu = (1/P) sum_j H_j`` over all ``P = width * height`` pixels.
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

from numpy.typing import ArrayLike

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.warp import _rotate_one, warp_points
from cm_bnb_ros.errors import InputError

__all__ = [
    "discrete_image", "continuous_image", "image_contrast",
    "discrete_contrast", "continuous_contrast", "binned_sums_of_squares", "DEFAULT_TRUNCATE",
    "cut_gaussian", "cut_gaussian_constants", "check_kernel",
]

DEFAULT_TRUNCATE = 3.0


def cut_gaussian_constants(sigma: float, truncate: float) -> tuple[float, float, float]:
    """``(norm, tail, c2)`` of the C1 cut Gaussian (module docstring) for the kernels:
    ``norm = 1 / Z``, ``tail = exp(-c^2 / 2)``, ``c2 = c^2`` (``c = truncate``)."""
    c2 = float(truncate) ** 2
    tail = math.exp(-0.5 * c2)
    z = math.pi * float(sigma) ** 2 * (2.0 - tail * (2.0 + c2 + 0.25 * c2 * c2))
    return 1.0 / z, tail, c2


def check_kernel(sigma, truncate, error: type[Exception] = InputError) -> tuple[float, float]:
    """``(sigma, truncate)`` as floats (pixels; sigmas) of the cut Gaussian.

    Raises:
        error: either is not a number, or not positive and finite (:class:`InputError` for
            a function's arguments; the configs that own a kernel pass
            :class:`~cm_bnb_ros.errors.ConfigError`).
    """
    if not all(isinstance(v, Real) and not isinstance(v, (bool, np.bool_))
               for v in (sigma, truncate)):  # a number, not a string or a flag
        raise error(f"sigma and truncate must be numbers (pixels; sigmas); got sigma="
                    f"{sigma!r}, truncate={truncate!r}")
    sigma, truncate = float(sigma), float(truncate)
    if not (sigma > 0 and math.isfinite(sigma) and truncate > 0 and math.isfinite(truncate)):
        raise error(f"sigma and truncate must be positive and finite (sigma={sigma}, "
                    f"truncate={truncate})")
    return sigma, truncate


@kernel
def _cut_gaussian(q, norm, tail, c2):
    """The C1 cut Gaussian at ``q = d^2 / sigma^2`` (0 beyond the cut ``q > c2``)."""
    if q >= c2:
        return 0.0
    return norm * (math.exp(-0.5 * q) - tail * (1.0 + 0.5 * (c2 - q)))


def cut_gaussian(d, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE) -> np.ndarray:
    """The C1 cut Gaussian ``g(d)`` of the continuous image (module docstring).

    Args:
        d: distances, pixels (any shape).
        sigma: bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).

    Returns:
        float64 array of ``g`` (1/pixel^2), the shape of ``d``.
    """
    norm, tail, c2 = cut_gaussian_constants(sigma, truncate)
    q = (np.asarray(d, np.float64) / float(sigma)) ** 2
    return np.where(q < c2, norm * (np.exp(-0.5 * q) - tail * (1.0 + 0.5 * (c2 - q))), 0.0)


@kernel
def _landing_pixel(bx, by, bz, ti, wx, wy, wz, fx, fy, cx, cy, width, height):
    """Flat index of the pixel the warped event lands in, or -1 if it leaves the image."""
    vx, vy, vz = _rotate_one(bx, by, bz, wx * ti, wy * ti, wz * ti)
    if vz <= 0.0:
        return -1
    px = math.floor(fx * vx / vz + cx + 0.5)
    py = math.floor(fy * vy / vz + cy + 0.5)
    if px < 0 or px >= width or py < 0 or py >= height:
        return -1
    return py * width + px


@kernel
def _sos_kernel(bearings, t, idx, wx, wy, wz, fx, fy, cx, cy, width, height, counts, s0, n0, tmp):
    """(S, n_in) of the discrete image of events ``idx`` (M,) added to the counts already in
    ``counts`` ((H*W,) int32, whose sum of squares is ``s0`` and sum ``n0``). ``counts`` is
    restored on exit; ``tmp`` is int64 scratch of at least M entries."""
    s = s0
    n_in = n0
    for a in range(idx.shape[0]):
        i = idx[a]
        k = _landing_pixel(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i], wx, wy, wz,
                           fx, fy, cx, cy, width, height)
        tmp[a] = k
        if k < 0:
            continue
        c = counts[k]
        s += 2 * c + 1
        counts[k] = c + 1
        n_in += 1
    for a in range(idx.shape[0]):
        if tmp[a] >= 0:
            counts[tmp[a]] -= 1
    return s, n_in


@kernel
def _binned_sos_kernel(bearings, t, omegas, fx, fy, cx, cy, width, height, cell, counts, tmp,
                       out, n_in):
    """out[m] = sum of squares of the discrete image at ``omegas[m]`` binned into
    ``cell x cell`` pixel cells, n_in[m] = events landing inside the image (``counts``:
    int32 zeros of at least ceil(H/cell)*ceil(W/cell); ``tmp``: int64 scratch of N entries;
    both left as found)."""
    wc = (width + cell - 1) // cell
    for m in range(omegas.shape[0]):
        s = 0
        inside = 0
        for i in range(t.shape[0]):
            k = _landing_pixel(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i],
                               omegas[m, 0], omegas[m, 1], omegas[m, 2],
                               fx, fy, cx, cy, width, height)
            if k < 0:
                tmp[i] = -1
                continue
            b = ((k // width) // cell) * wc + (k % width) // cell
            tmp[i] = b
            c = counts[b]
            s += 2 * c + 1
            counts[b] = c + 1
            inside += 1
        for i in range(t.shape[0]):
            if tmp[i] >= 0:
                counts[tmp[i]] -= 1
        out[m] = s
        n_in[m] = inside


@kernel
def _discrete_image_kernel(xy, width, height, img):
    for i in range(xy.shape[0]):
        x = xy[i, 0]
        y = xy[i, 1]
        if not (x == x and y == y):
            continue
        px = math.floor(x + 0.5)
        py = math.floor(y + 0.5)
        if 0 <= px < width and 0 <= py < height:
            img[py, px] += 1


@kernel
def _continuous_image_kernel(xy, sigma, radius, norm, tail, c2, img):
    height, width = img.shape
    inv_s2 = 1.0 / (sigma * sigma)
    r2max = radius * radius
    for i in range(xy.shape[0]):
        x = xy[i, 0]
        y = xy[i, 1]
        if not (x == x and y == y):
            continue
        x0 = max(0, int(math.ceil(x - radius)))
        x1 = min(width - 1, int(math.floor(x + radius)))
        y0 = max(0, int(math.ceil(y - radius)))
        y1 = min(height - 1, int(math.floor(y + radius)))
        for py in range(y0, y1 + 1):
            dy = py - y
            for px in range(x0, x1 + 1):
                dx = px - x
                d2 = dx * dx + dy * dy
                if d2 <= r2max:
                    img[py, px] += _cut_gaussian(d2 * inv_s2, norm, tail, c2)


def _check_omega(omega) -> np.ndarray:
    w = np.asarray(omega, dtype=np.float64).reshape(-1)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise InputError(f"omega must be 3 finite numbers (rad/s); got {omega!r}")
    return w


def _warp(problem: Problem, omega) -> np.ndarray:
    cam = problem.camera
    return warp_points(problem.bearings, problem.t, _check_omega(omega), cam.fx, cam.fy, cam.cx, cam.cy)


def discrete_image(problem: Problem, omega: ArrayLike) -> np.ndarray:
    """Discrete event image ``H_d(.; omega)``: int64 array (height, width) of counts, each
    event at the nearest pixel of its warped position; ``omega`` (3,) rad/s.

    Raises:
        InputError: ``omega`` is not 3 finite numbers.
    """
    cam = problem.camera
    img = np.zeros((cam.height, cam.width), np.int64)
    _discrete_image_kernel(_warp(problem, omega), cam.width, cam.height, img)
    return img


def continuous_image(problem: Problem, omega: ArrayLike, sigma: float = 1.0,
                     truncate: float = DEFAULT_TRUNCATE) -> np.ndarray:
    """Continuous event image ``H_c(.; omega)``: float64 (height, width).

    Args:
        problem: the window of events.
        omega: (3,) angular velocity, rad/s, camera optical frame.
        sigma: kernel bandwidth, pixels (> 0).
        truncate: the kernel's cut (support radius) in units of sigma (> 0).

    Raises:
        InputError: non-finite ``omega``, or a bad sigma or truncate.
    """
    sigma, truncate = check_kernel(sigma, truncate)
    cam = problem.camera
    img = np.zeros((cam.height, cam.width), np.float64)
    norm, tail, c2 = cut_gaussian_constants(sigma, truncate)
    _continuous_image_kernel(_warp(problem, omega), sigma, truncate * sigma, norm, tail, c2, img)
    return img


def image_contrast(img: ArrayLike) -> float:
    """Variance of all pixel values of an event image (eq. 4): ``img`` any numeric array,
    e.g. (height, width) int64 counts or float64 values; returns a float."""
    a = np.asarray(img, dtype=np.float64)
    return float(np.mean((a - a.mean()) ** 2))


@kernel
def _discrete_sos(bearings, t, wx, wy, wz, fx, fy, cx, cy, width, height):
    """(S, n_in) of the discrete image of all the events: ``S = sum_j H_j^2`` and the events
    landing inside (integers), as :func:`_sos_kernel` gives them from empty counts."""
    counts = np.zeros(width * height, np.int32)
    s = 0
    n_in = 0
    for i in range(t.shape[0]):
        k = _landing_pixel(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i], wx, wy, wz,
                           fx, fy, cx, cy, width, height)
        if k < 0:
            continue
        c = counts[k]
        s += 2 * c + 1
        counts[k] = c + 1
        n_in += 1
    return s, n_in


def discrete_contrast(problem: Problem, omega: ArrayLike) -> float:
    """Contrast of the discrete event image at ``omega`` ((3,) rad/s), computed in O(N)."""
    w = _check_omega(omega)
    cam = problem.camera
    s, n_in = _discrete_sos(problem.bearings, problem.t, w[0], w[1], w[2], cam.fx, cam.fy, cam.cx,
                            cam.cy, cam.width, cam.height)
    p = float(cam.n_pixels)
    mu = n_in / p
    return s / p - mu * mu


def binned_sums_of_squares(problem: Problem, omegas, cell: int
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Sums of squares of the discrete image binned into ``cell x cell``-pixel cells, at
    many angular velocities: a cheap, coarse sharpness score (used to rank start points of
    the BnB's local-ascent heuristic; it bounds nothing).

    Args:
        problem: the window.
        omegas: float (M, 3) angular velocities, rad/s, finite.
        cell: cell side, pixels (integer >= 1; 1 gives the discrete image's own S).

    Returns:
        ``(S, n_in)``, float64 (M,) each: ``S[m] = sum_c B_c(omega_m)^2`` where ``B_c``
        counts the events whose landing pixel (as in ``H_d``) lies in cell ``c``, and
        ``n_in[m]`` the events landing inside the image (the others count nowhere).

    Raises:
        InputError: ``omegas`` not (M, 3) finite, or a bad ``cell``.
    """
    w = np.ascontiguousarray(np.asarray(omegas, dtype=np.float64))
    if w.ndim != 2 or w.shape[1] != 3 or not np.all(np.isfinite(w)):
        raise InputError(f"omegas must be a finite (M, 3) array (rad/s); got shape {w.shape}")
    if isinstance(cell, bool) or int(cell) != cell or cell < 1:
        raise InputError(f"cell must be an integer >= 1 (pixels); got {cell!r}")
    cell = int(cell)
    cam = problem.camera
    n_cells = ((cam.height + cell - 1) // cell) * ((cam.width + cell - 1) // cell)
    out = np.zeros(w.shape[0], np.float64)
    n_in = np.zeros(w.shape[0], np.float64)
    _binned_sos_kernel(problem.bearings, problem.t, w, cam.fx, cam.fy, cam.cx, cam.cy,
                       cam.width, cam.height, cell, np.zeros(n_cells, np.int32),
                       np.empty(problem.n_events, np.int64), out, n_in)
    return out, n_in


def continuous_contrast(problem: Problem, omega: ArrayLike, sigma: float = 1.0,
                        truncate: float = DEFAULT_TRUNCATE) -> float:
    """Contrast of the continuous event image at ``omega`` ((3,) rad/s): the variance of
    :func:`continuous_image` (kernel ``sigma`` pixels, cut at ``truncate`` sigmas)."""
    return image_contrast(continuous_image(problem, omega, sigma, truncate))
