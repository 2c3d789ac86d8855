"""Small synthetic windows with a known rotation, for tests, examples and benchmarks.

A static pattern of scene directions (points along random segments, plus uniform noise) is
observed by a camera rotating at constant ``omega`` (rad/s, optical frame): an event at time
``t`` of scene direction ``b0`` is seen along ``exp(-[omega t]x) b0`` (see
:mod:`cm_bnb_ros.core.model.warp` for the convention), projected with the camera's distortion and
rounded to the nearest pixel, like a real sensor.
"""

from __future__ import annotations

import numpy as np

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.warp import rotate_bearings
from cm_bnb_ros.errors import InputError

__all__ = ["synthetic_events"]


def synthetic_events(camera: CameraModel, omega, n_events: int, duration: float = 0.01, *,
                     n_segments: int = 6, noise_fraction: float = 0.05, seed: int = 0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Events ``(t, x, y, p)`` of a rotating camera over a segment pattern.

    Args:
        camera: sensor model (size, intrinsics, distortion).
        omega: (3,) angular velocity, rad/s.
        n_events: events to return (those that stay on the sensor).
        duration: window length, seconds.
        n_segments: number of straight segments in the scene.
        noise_fraction: fraction of uniformly random events.
        seed: random seed.

    Returns:
        t float64 (N,) seconds sorted; x, y int64 (N,) pixels; p int8 (N,) in {0, 1}.
    """
    if n_events < 1 or duration <= 0:
        raise InputError("n_events must be >= 1 and duration > 0")
    rng = np.random.default_rng(seed)
    w = np.asarray(omega, np.float64).reshape(3)
    segs = rng.uniform([0.1 * camera.width, 0.1 * camera.height, 0.1 * camera.width, 0.1 * camera.height],
                       [0.9 * camera.width, 0.9 * camera.height, 0.9 * camera.width, 0.9 * camera.height],
                       size=(n_segments, 4))
    out_t, out_x, out_y = [], [], []
    have = 0
    while have < n_events:
        m = 2 * (n_events - have) + 16
        k = rng.integers(0, n_segments, m)
        s = rng.uniform(0, 1, m)
        ux = segs[k, 0] + s * (segs[k, 2] - segs[k, 0])
        uy = segs[k, 1] + s * (segs[k, 3] - segs[k, 1])
        noise = rng.uniform(0, 1, m) < noise_fraction
        ux[noise] = rng.uniform(0, camera.width - 1, int(noise.sum()))
        uy[noise] = rng.uniform(0, camera.height - 1, int(noise.sum()))
        # scene directions = undistorted bearings of the pattern at t = 0
        xn = (ux - camera.cx) / camera.fx
        yn = (uy - camera.cy) / camera.fy
        b0 = np.stack([xn, yn, np.ones_like(xn)], 1)
        b0 /= np.linalg.norm(b0, axis=1, keepdims=True)
        t = rng.uniform(0, duration, m)
        bt = rotate_bearings(b0, t, -w)
        good = bt[:, 2] > 0
        xd, yd = camera.distort_pixels(camera.fx * bt[:, 0] / bt[:, 2] + camera.cx,
                                       camera.fy * bt[:, 1] / bt[:, 2] + camera.cy)
        xi = np.floor(xd + 0.5)
        yi = np.floor(yd + 0.5)
        good &= (xi >= 0) & (xi <= camera.width - 1) & (yi >= 0) & (yi <= camera.height - 1)
        out_t.append(t[good])
        out_x.append(xi[good])
        out_y.append(yi[good])
        have += int(good.sum())
    t = np.concatenate(out_t)[:n_events]
    x = np.concatenate(out_x)[:n_events].astype(np.int64)
    y = np.concatenate(out_y)[:n_events].astype(np.int64)
    order = np.argsort(t, kind="stable")
    p = rng.integers(0, 2, n_events).astype(np.int8)
    return t[order], x[order], y[order], p
