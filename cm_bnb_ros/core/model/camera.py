"""Pinhole camera with plumb_bob distortion, and event undistortion into bearings.

Conventions (ROS optical frame): x right, y down, z forward. Pixel ``(u, v)`` has its
centre at integer coordinates; pixel ``(i, j)`` (column i, row j) covers
``[i - 0.5, i + 0.5) x [j - 0.5, j + 0.5)``.

The warp of the solver uses the *undistorted* pinhole projection ``K`` only: event pixel
coordinates are undistorted once per window into unit bearing vectors, rotated, and
projected with ``K`` onto the same ``width x height`` grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property

import numpy as np

from cm_bnb_ros.errors import InputError

__all__ = ["CameraModel", "DAVIS240C"]


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"camera parameter {name}={value!r} is not finite; give a real number")
    return v


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (pixels), image size and
    plumb_bob distortion ``(k1, k2, p1, p2, k3)``.

    A model pickles as its fields only (the cached :attr:`bearing_table` is left out and
    rebuilt on first use), so sending one to a worker process costs a few hundred bytes.

    Raises:
        InputError: a non-finite value, ``fx <= 0``, ``fy <= 0``, a non-positive size, or a
            distortion that is not five numbers.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal lengths must be positive (fx={self.fx}, fy={self.fy})")
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or int(v) <= 0:
                raise InputError(f"image {name}={v!r} must be a positive integer number of pixels")
            object.__setattr__(self, name, int(v))
        d = tuple(self.dist)
        if len(d) != 5:
            raise InputError(
                f"distortion must be five numbers k1,k2,p1,p2,k3 (plumb_bob); got {len(d)}")
        object.__setattr__(self, "dist", tuple(_finite(f"dist[{i}]", x) for i, x in enumerate(d)))

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        """The fields only (no cached tables)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __setstate__(self, state: dict) -> None:
        """Restore the fields (already checked when the model was made)."""
        for f in fields(self):
            object.__setattr__(self, f.name, state[f.name])

    # ------------------------------------------------------------------ basics
    @property
    def n_pixels(self) -> int:
        """Number of pixels ``P = width * height``."""
        return self.width * self.height

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix, float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """Whether any plumb_bob coefficient is non-zero."""
        return any(v != 0.0 for v in self.dist)

    def _distort_normalised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def distort_pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map undistorted pixel coordinates to distorted (raw sensor) pixel coordinates.

        Args:
            x, y: float arrays (N,), undistorted pixel coordinates.

        Returns:
            (xd, yd): float64 arrays (N,), distorted pixel coordinates.
        """
        xn = (np.asarray(x, np.float64) - self.cx) / self.fx
        yn = (np.asarray(y, np.float64) - self.cy) / self.fy
        xd, yd = self._distort_normalised(xn, yn)
        return xd * self.fx + self.cx, yd * self.fy + self.cy

    def undistort_normalised(self, x: np.ndarray, y: np.ndarray, iterations: int = 30
                             ) -> tuple[np.ndarray, np.ndarray]:
        """Undistort raw pixel coordinates into normalised image coordinates.

        Inverts the plumb_bob model by Newton's method on the 2x2 system, started at the
        distorted point; converges to ~1e-12 in a few iterations for the DAVIS240C lens.

        Args:
            x, y: arrays (N,), raw pixel coordinates (pixels).

        Returns:
            (xn, yn): float64 arrays (N,), normalised coordinates (``z = 1`` plane).

        Raises:
            InputError: the inversion does not converge (a distortion model that folds over
                inside the image).
        """
        xd = (np.asarray(x, np.float64) - self.cx) / self.fx
        yd = (np.asarray(y, np.float64) - self.cy) / self.fy
        if not self.has_distortion:
            return xd, yd
        k1, k2, p1, p2, k3 = self.dist
        xu, yu = xd.copy(), yd.copy()
        for _ in range(iterations):
            fx_, fy_ = self._distort_normalised(xu, yu)
            ex, ey = fx_ - xd, fy_ - yd
            r2 = xu * xu + yu * yu
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            j11 = radial + 2.0 * xu * xu * dradial + 2.0 * p1 * yu + 6.0 * p2 * xu
            j12 = 2.0 * xu * yu * dradial + 2.0 * p1 * xu + 2.0 * p2 * yu
            j21 = 2.0 * xu * yu * dradial + 2.0 * p1 * xu + 2.0 * p2 * yu
            j22 = radial + 2.0 * yu * yu * dradial + 6.0 * p1 * yu + 2.0 * p2 * xu
            det = j11 * j22 - j12 * j21
            xu = xu - (j22 * ex - j12 * ey) / det
            yu = yu - (-j21 * ex + j11 * ey) / det
        fx_, fy_ = self._distort_normalised(xu, yu)
        err = np.hypot(fx_ - xd, fy_ - yd)
        if err.size and not np.all(err < 1e-9):
            raise InputError(
                "lens undistortion did not converge for some pixels (max residual "
                f"{float(np.nanmax(err)):.3g}); check the distortion coefficients")
        return xu, yu

    def bearings(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Unit bearing vectors of raw pixel coordinates.

        Args:
            x, y: arrays (N,), raw (distorted) pixel coordinates.

        Returns:
            float64 array (N, 3), C-contiguous, unit norm, z > 0.
        """
        xn, yn = self.undistort_normalised(x, y)
        b = np.empty((xn.size, 3), np.float64)
        inv = 1.0 / np.sqrt(xn * xn + yn * yn + 1.0)
        b[:, 0] = xn * inv
        b[:, 1] = yn * inv
        b[:, 2] = inv
        return b

    @cached_property
    def bearing_table(self) -> np.ndarray:
        """Bearings of every integer pixel: float64 array (height, width, 3)."""
        ys, xs = np.mgrid[0:self.height, 0:self.width]
        return self.bearings(xs.ravel(), ys.ravel()).reshape(self.height, self.width, 3)

    def project(self, v: np.ndarray) -> np.ndarray:
        """Pinhole projection (no distortion) of rays ``v`` (N, 3) to pixels (N, 2)."""
        v = np.asarray(v, np.float64)
        return np.stack([self.fx * v[:, 0] / v[:, 2] + self.cx,
                         self.fy * v[:, 1] / v[:, 2] + self.cy], axis=1)

    def with_size(self, width: int, height: int) -> "CameraModel":
        """The same intrinsics and distortion on a ``width x height`` pixel image."""
        return CameraModel(self.fx, self.fy, self.cx, self.cy, width, height, self.dist)


#: The Event Camera Dataset's DAVIS240C calibration of the rotation sequences.
DAVIS240C = CameraModel(
    fx=199.092366542, fy=198.82882047, cx=132.192071378, cy=110.712660011,
    width=240, height=180,
    dist=(-0.368436311798, 0.150947243557, -0.000296130534385, -0.000759431726241, 0.0),
)
