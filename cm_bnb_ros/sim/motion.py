"""Angular velocity profiles, orientation integration and a simulated IMU (ROS-free).

Sign convention (that of :mod:`cm_bnb_ros.core.model.warp`): ``omega(t)`` (rad/s) is the
camera's angular velocity in its own optical frame (x right, y down, z forward), and the
camera-to-world rotation evolves as ``dR_wc/dt = R_wc [omega]x``, i.e.
``R_wc(t + dt) = R_wc(t) exp([omega dt]x)``, with ``R_wc(0) = I`` (the world frame is the
camera's frame at t = 0). A static scene direction ``d`` (world) is seen along
``R_wc(t)^T d``; for constant ``omega`` that is ``exp(-[omega t]x) d``.

Profiles (:data:`PROFILES`), all scaled so that ``max_t |omega(t)|`` over the simulated
duration equals the peak rate:

* ``slow`` / ``fast``: a sum of three sinusoids per axis with random amplitudes,
  frequencies (0.3-1.2 Hz / 1-3 Hz) and phases (from the seed);
* ``pan`` / ``tilt`` / ``roll``: constant rotation about +y / +x / +z;
* ``steps``: piecewise-constant random rates held 200 ms each, joined by 20 ms linear
  ramps (from rest at t = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.errors import ConfigError, InputError

__all__ = ["PROFILES", "DEFAULT_PEAK_DEG", "MotionProfile", "make_profile",
           "orientations_at", "GRAVITY"]

PROFILES = ("slow", "fast", "pan", "tilt", "roll", "steps")
#: Default peak rate of each profile, deg/s.
DEFAULT_PEAK_DEG = {"slow": 60.0, "fast": 300.0, "pan": 60.0, "tilt": 60.0, "roll": 60.0,
                    "steps": 120.0}
_FREQ_RANGE = {"slow": (0.3, 1.2), "fast": (1.0, 3.0)}
_AXES = {"pan": (0.0, 1.0, 0.0), "tilt": (1.0, 0.0, 0.0), "roll": (0.0, 0.0, 1.0)}
_STEP_HOLD_S = 0.2
_STEP_RAMP_S = 0.02
#: Standard gravity, m/s^2 (the world's +y axis points down: gravity is +y).
GRAVITY = 9.80665


@dataclass(frozen=True, eq=False)
class MotionProfile:
    """``omega(t) = offset + sum_k A_k sin(2 pi f_k t + phi_k)`` (per axis) plus a
    piecewise-linear part through ``(knot_t, knot_omega)`` (held outside the knots).

    Attributes:
        name: profile name.
        amplitude, frequency, phase: float64 (3, K): rad/s, Hz, rad (K may be 0).
        offset: float64 (3,) rad/s.
        knot_t: float64 (M,) seconds, increasing (M may be 0).
        knot_omega: float64 (M, 3) rad/s.
    """

    name: str
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    frequency: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    phase: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    knot_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    knot_omega: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @classmethod
    def constant(cls, omega, name: str = "constant") -> MotionProfile:
        """A constant angular velocity (3,) rad/s."""
        w = np.asarray(omega, np.float64).reshape(-1)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ConfigError(f"a constant profile needs 3 finite numbers (rad/s); got {omega!r}")
        return cls(name, offset=w)

    def omega(self, t_s) -> np.ndarray:
        """Angular velocity at times ``t_s`` (seconds, any shape (N,)); float64 (N, 3)."""
        t = np.asarray(t_s, np.float64).reshape(-1)
        out = np.empty((t.size, 3))
        for a in range(3):
            w = np.full(t.size, self.offset[a])
            for k in range(self.amplitude.shape[1]):
                w += self.amplitude[a, k] * np.sin(2.0 * math.pi * self.frequency[a, k] * t
                                                   + self.phase[a, k])
            if self.knot_t.size:
                w += np.interp(t, self.knot_t, self.knot_omega[:, a])
            out[:, a] = w
        return out

    def scaled(self, factor: float) -> MotionProfile:
        return MotionProfile(self.name, self.amplitude * factor, self.frequency, self.phase,
                             self.offset * factor, self.knot_t, self.knot_omega * factor)

    def to_dict(self) -> dict:
        """JSON-ready parameters."""
        return {"name": self.name, "amplitude": self.amplitude.tolist(),
                "frequency": self.frequency.tolist(), "phase": self.phase.tolist(),
                "offset": self.offset.tolist(), "knot_t": self.knot_t.tolist(),
                "knot_omega": self.knot_omega.tolist()}


def _peak(profile: MotionProfile, duration: float) -> float:
    n = max(2, int(math.ceil(duration / 2e-4)) + 1)
    w = profile.omega(np.linspace(0.0, duration, n))
    return float(np.sqrt((w * w).sum(axis=1)).max())


def make_profile(name: str, *, peak_rate: float, duration: float, seed: int = 0
                 ) -> MotionProfile:
    """Build a named profile (see :data:`PROFILES`).

    Args:
        name: profile name.
        peak_rate: ``max_t |omega(t)|`` over ``[0, duration]``, rad/s (>= 0).
        duration: seconds (> 0).
        seed: random seed of the ``slow`` / ``fast`` / ``steps`` parameters.

    Raises:
        ConfigError: unknown name, or a bad peak rate or duration.
    """
    if name not in PROFILES:
        raise ConfigError(f"unknown motion profile {name!r}; choose one of {', '.join(PROFILES)}")
    if not (isinstance(peak_rate, (int, float)) and math.isfinite(peak_rate) and peak_rate >= 0):
        raise ConfigError(f"peak rate must be a finite number >= 0 (rad/s); got {peak_rate!r}")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be a positive number of seconds; got {duration!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6D6F74]))  # "mot"
    if name in _AXES:
        prof = MotionProfile(name, offset=np.array(_AXES[name], np.float64))
    elif name == "steps":
        n_hold = int(math.ceil(duration / _STEP_HOLD_S)) + 1
        t, w = [0.0], [np.zeros(3)]
        for k in range(n_hold):
            v = rng.normal(size=3)
            v *= rng.uniform(0.3, 1.0) / max(np.linalg.norm(v), 1e-12)
            t0 = k * _STEP_HOLD_S
            t += [t0 + _STEP_RAMP_S, t0 + _STEP_HOLD_S]
            w += [v, v]
        prof = MotionProfile(name, knot_t=np.array(t), knot_omega=np.array(w))
    else:
        lo, hi = _FREQ_RANGE[name]
        prof = MotionProfile(name, amplitude=rng.uniform(0.5, 1.0, (3, 3)),
                             frequency=rng.uniform(lo, hi, (3, 3)),
                             phase=rng.uniform(0.0, 2.0 * math.pi, (3, 3)))
    peak = _peak(prof, float(duration))
    return prof.scaled(float(peak_rate) / peak if peak > 0 else 0.0)


# --------------------------------------------------------------------- orientation
@kernel
def _exp_so3(ax, ay, az, out):
    """``out`` (3x3) = exp([a]x) (Rodrigues, series for small angles)."""
    th2 = ax * ax + ay * ay + az * az
    th = math.sqrt(th2)
    if th < 1e-4:
        s1 = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        s2 = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        s1 = math.sin(th) / th
        s2 = (1.0 - math.cos(th)) / th2
    out[0, 0] = 1.0 - s2 * (ay * ay + az * az)
    out[1, 1] = 1.0 - s2 * (ax * ax + az * az)
    out[2, 2] = 1.0 - s2 * (ax * ax + ay * ay)
    out[0, 1] = -s1 * az + s2 * ax * ay
    out[1, 0] = s1 * az + s2 * ax * ay
    out[0, 2] = s1 * ay + s2 * ax * az
    out[2, 0] = -s1 * ay + s2 * ax * az
    out[1, 2] = -s1 * ax + s2 * ay * az
    out[2, 1] = s1 * ax + s2 * ay * az


@kernel
def _integrate_kernel(phi, ends, out):
    """Right-multiply exp([phi_j]x) in order; out[i] = R after the first ends[i] factors."""
    r = np.eye(3)
    e = np.empty((3, 3))
    tmp = np.empty((3, 3))
    j = 0
    for i in range(ends.shape[0]):
        while j < ends[i]:
            _exp_so3(phi[j, 0], phi[j, 1], phi[j, 2], e)
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = r[a, 0] * e[0, b] + r[a, 1] * e[1, b] + r[a, 2] * e[2, b]
            r[:, :] = tmp
            j += 1
        out[i] = r


def orientations_at(profile: MotionProfile, t_s, *, max_substep: float = 2e-5) -> np.ndarray:
    """Camera orientations ``R_wc(t)`` (``R_wc(0) = I``) at increasing times ``t_s``.

    Integrates ``R <- R exp([omega(t_mid) h]x)`` (midpoint rule) over substeps of at most
    ``max_substep`` seconds between consecutive requested times.

    Args:
        profile: the angular velocity.
        t_s: float64 (N,) non-decreasing times, seconds, >= 0.
        max_substep: seconds (> 0).

    Returns:
        float64 (N, 3, 3).

    Raises:
        InputError: times not finite, negative or decreasing; bad ``max_substep``.
    """
    t = np.asarray(t_s, np.float64).reshape(-1)
    if not (isinstance(max_substep, (int, float)) and math.isfinite(max_substep)
            and max_substep > 0):
        raise InputError(f"max_substep must be a positive number of seconds; got {max_substep!r}")
    if t.size == 0:
        return np.zeros((0, 3, 3))
    if not np.all(np.isfinite(t)) or t[0] < 0 or np.any(np.diff(t) < 0):
        raise InputError("orientation times must be finite, >= 0 and non-decreasing")
    bounds = np.concatenate([[0.0], t])
    gaps = np.diff(bounds)
    nsub = np.maximum(np.ceil(gaps / max_substep - 1e-9).astype(np.int64), 0)
    nsub[gaps <= 0] = 0
    total = int(nsub.sum())
    ends = np.cumsum(nsub)
    if total:
        seg = np.repeat(np.arange(t.size), nsub)
        first = ends - nsub
        k = np.arange(total) - first[seg]
        h = gaps[seg] / nsub[seg]
        mid = bounds[seg] + (k + 0.5) * h
        phi = np.ascontiguousarray(profile.omega(mid) * h[:, None])
    else:
        phi = np.zeros((0, 3))
    out = np.empty((t.size, 3, 3))
    _integrate_kernel(phi, ends.astype(np.int64), out)
    return out
