"""Rotational warp of events, eqs. (8)-(9) of Liu, Parra & Chin (CVPR 2020).

Sign convention
---------------
``omega`` (rad/s) is the camera's angular velocity in its own optical frame (x right,
y down, z forward): the camera's orientation evolves as ``R_wc(t) = R_wc(0) exp([omega t]x)``.
A static scene point seen along bearing ``b(0)`` at time 0 is then seen along
``b(t) = exp(-[omega t]x) b(0)`` at time ``t``, so the warp that undoes the motion is

    b'(t_i) = R(t_i; omega) b_i = exp([omega t_i]x) b_i,    u'_i = pi(K b'),

with ``t_i`` relative to the window start. Example: a camera turning at ``+w`` about its
optical y axis (down) pans to the right, so a static scene moves toward ``-x`` (left) on
the image; the warp moves a late event back toward ``+x``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.errors import InputError

__all__ = ["rotation_matrix", "rotate_bearings", "warp_points"]


@kernel
def _rodrigues_coeffs(theta):
    """(sin th / th, (1 - cos th) / th^2), accurate for small th."""
    if theta < 1e-4:
        t2 = theta * theta
        return 1.0 - t2 / 6.0 + t2 * t2 / 120.0, 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    return math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)


@kernel
def _rotate_one(bx, by, bz, ax, ay, az):
    """exp([a]x) b for the axis-angle vector a (Rodrigues)."""
    theta = math.sqrt(ax * ax + ay * ay + az * az)
    s1, s2 = _rodrigues_coeffs(theta)
    # c = a x b ; d = a x c
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    dx = ay * cz - az * cy
    dy = az * cx - ax * cz
    dz = ax * cy - ay * cx
    return bx + s1 * cx + s2 * dx, by + s1 * cy + s2 * dy, bz + s1 * cz + s2 * dz


@kernel
def _rotate_kernel(bearings, t, wx, wy, wz, out):
    for i in range(t.shape[0]):
        ti = t[i]
        vx, vy, vz = _rotate_one(bearings[i, 0], bearings[i, 1], bearings[i, 2],
                                 wx * ti, wy * ti, wz * ti)
        out[i, 0] = vx
        out[i, 1] = vy
        out[i, 2] = vz


@kernel
def _warp_kernel(bearings, t, wx, wy, wz, fx, fy, cx, cy, out):
    """Warped pixel positions; NaN for rays that end up behind the camera."""
    for i in range(t.shape[0]):
        ti = t[i]
        vx, vy, vz = _rotate_one(bearings[i, 0], bearings[i, 1], bearings[i, 2],
                                 wx * ti, wy * ti, wz * ti)
        if vz <= 0.0:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
        else:
            out[i, 0] = fx * vx / vz + cx
            out[i, 1] = fy * vy / vz + cy


def _check_inputs(bearings: np.ndarray, t: np.ndarray, omega) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b = np.ascontiguousarray(bearings, dtype=np.float64)
    tt = np.ascontiguousarray(t, dtype=np.float64)
    w = np.asarray(omega, dtype=np.float64).reshape(-1)
    if b.ndim != 2 or b.shape[1] != 3:
        raise InputError(f"bearings must have shape (N, 3); got {b.shape}")
    if tt.ndim != 1 or tt.shape[0] != b.shape[0]:
        raise InputError(f"t must have shape ({b.shape[0]},); got {tt.shape}")
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise InputError(f"omega must be 3 finite numbers (rad/s); got {omega!r}")
    return b, tt, w


def rotation_matrix(phi: ArrayLike) -> np.ndarray:
    """``exp([phi]x)`` as a (3, 3) float64 matrix; ``phi`` (3,) axis-angle, radians.

    Raises:
        InputError: ``phi`` is not 3 finite numbers.
    """
    phi = np.asarray(phi, np.float64)
    if phi.shape != (3,) or not np.all(np.isfinite(phi)):
        raise InputError(f"phi must be 3 finite numbers (radians); got {phi.tolist()!r}")
    out = np.empty((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        out[:, k] = _rotate_one(e[0], e[1], e[2], phi[0], phi[1], phi[2])
    return out


def rotate_bearings(bearings: np.ndarray, t: np.ndarray, omega: ArrayLike) -> np.ndarray:
    """Rotate each bearing by ``exp([omega t_i]x)``.

    Args:
        bearings: float64 (N, 3) unit vectors.
        t: float64 (N,) seconds since the window start.
        omega: (3,) rad/s.

    Returns:
        float64 (N, 3).
    """
    b, tt, w = _check_inputs(bearings, t, omega)
    out = np.empty_like(b)
    _rotate_kernel(b, tt, w[0], w[1], w[2], out)
    return out


def warp_points(bearings: np.ndarray, t: np.ndarray, omega: ArrayLike, fx: float, fy: float,
                cx: float, cy: float) -> np.ndarray:
    """Warped event positions ``f(u_i, t_i; omega)`` (eq. 9) in pixels.

    Args:
        bearings: float64 (N, 3) unit bearings of the (undistorted) events.
        t: float64 (N,) seconds since the window start.
        omega: (3,) angular velocity, rad/s, camera optical frame.
        fx, fy, cx, cy: pinhole intrinsics, pixels.

    Returns:
        float64 (N, 2) pixel coordinates (x, y); NaN where the ray points behind the camera.
    """
    b, tt, w = _check_inputs(bearings, t, omega)
    out = np.empty((b.shape[0], 2), np.float64)
    _warp_kernel(b, tt, w[0], w[1], w[2], float(fx), float(fy), float(cx), float(cy), out)
    return out
