"""Event-camera simulator: a camera rotating about its optical centre in a textured sphere.

ROS-free. :func:`simulate` renders the events of a (distorted) sensor whose camera turns
with a known, time-varying angular velocity ``omega(t)`` (:mod:`cm_bnb_ros.sim.motion`,
same sign convention as the solver) inside a photographic scene on a sphere
(:mod:`cm_bnb_ros.sim.scene`), and returns the events with the ground-truth angular
velocity, orientation and a simulated gyro/accelerometer.

Model
-----
* **Pixels.** Every sensor pixel ``(i, j)`` of the *distorted* sensor looks along its
  undistorted bearing ``b_ij`` (:attr:`CameraModel.bearing_table`); at time ``t`` it sees
  the scene direction ``R_wc(t) b_ij`` and the log intensity ``L_ij(t)`` of the texture
  there (bilinear in log intensity). ``R_wc(t)`` is integrated from ``omega(t)``
  (``R(t + dt) = R(t) exp([omega dt]x)``, midpoint rule, substeps <= 20 us).
* **Time steps.** ``L`` is computed at step times ``t_0 = 0 < t_1 < ... < t_K = T``
  (integer microseconds). Steps are adaptive: a step is as long as possible (at most
  ``max_step_us``, at least ``min_step_us``) such that no pixel moves more than
  ``max_step_px`` pixels, using the largest ``|omega|`` over the next ``max_step_us``
  and a bound of the image motion per rad/s over the sensor. Between steps ``L`` is
  linear in time.
* **Contrast-threshold events.** Each pixel keeps a reference log intensity ``r``
  (initially ``L(0)``); whenever the linear ``L(t)`` reaches ``r + C+`` an ON event
  fires at the (interpolated) crossing time and ``r`` becomes that level (``r - C-``:
  OFF). Thresholds are per pixel, ``C+ = threshold_pos + N(0, threshold_noise)`` and
  likewise ``C-``, clipped to at least ``max(0.01, 0.1 C)``. After an event the pixel is
  blind for ``refractory_us``; at the end of that period its reference is reset to the
  log intensity at that moment (with no refractory period that is the crossing level).
  Event times are rounded down to whole microseconds (the sensor clock resolution of
  evt3 and the DAVIS).
* **Noise.** Background activity: Poisson events at ``noise_rate`` Hz per pixel, random
  polarity. Hot pixels: ``hot_pixels`` distinct random pixels firing Poisson events at
  ``hot_pixel_rate`` Hz each, random polarity. Noise events do not disturb the pixel's
  reference.
* **IMU.** Gyro at ``imu_rate`` Hz: ``omega(t) + bias + N(0, gyro_noise^2)`` per axis,
  in the camera optical frame, with a constant ``bias ~ N(0, gyro_bias^2)`` per axis.
  Accelerometer: the specific force of a camera at rest rotating about its optical centre,
  ``R_wc(t)^T (0, -g, 0)`` (world +y is down) plus ``N(0, accel_noise^2)``.
* **Ground truth.** ``omega`` (rad/s, camera frame) and ``R_wc`` at ``gt_rate`` Hz; the
  exact ``omega`` at any time from :meth:`SimulationResult.omega_at`.

Time stamps are int64 ns: ``start_ns + 1000 * t_us``; every random draw comes from
``numpy`` generators seeded from ``seed``, and the numba kernels
(:mod:`cm_bnb_ros.sim._render_kernels`) are deterministic, so equal configurations give
identical results (whatever the thread count).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from cm_bnb_ros._numba import numba, set_num_threads
from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.sim import _render_kernels as _k
from cm_bnb_ros.sim.motion import (
    DEFAULT_PEAK_DEG,
    GRAVITY,
    PROFILES,
    MotionProfile,
    make_profile,
    orientations_at,
)
from cm_bnb_ros.sim.scene import SphereTexture, make_texture

__all__ = ["SimConfig", "SimulationResult", "simulate", "davis240c_like", "KIND_SIGNAL",
           "KIND_NOISE", "KIND_HOT", "warm_up"]

#: Values of :attr:`SimulationResult.kind`.
KIND_SIGNAL = 0
KIND_NOISE = 1
KIND_HOT = 2

_MAX_DURATION_S = 600.0


def davis240c_like(width: int = 240, height: int = 180) -> CameraModel:
    """The DAVIS240C calibration (:data:`~cm_bnb_ros.core.model.camera.DAVIS240C`), scaled to
    ``width x height`` (fx, cx by width / 240; fy, cy by height / 180; same distortion,
    which acts on normalised coordinates, so the field of view is unchanged)."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 2 <= v <= 2047:
            raise ConfigError(f"sensor {name} must be an integer in [2, 2047] pixels; got {v!r}")
    if (width, height) == (DAVIS240C.width, DAVIS240C.height):
        return DAVIS240C
    sx, sy = width / DAVIS240C.width, height / DAVIS240C.height
    return CameraModel(DAVIS240C.fx * sx, DAVIS240C.fy * sy, (DAVIS240C.cx + 0.5) * sx - 0.5,
                       (DAVIS240C.cy + 0.5) * sy - 0.5, int(width), int(height), DAVIS240C.dist)


def _num(name: str, v: Any, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} must be a number; got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise ConfigError(f"{name} must be finite; got {v!r}")
    if lo is not None and (f <= lo if lo_open else f < lo):
        raise ConfigError(f"{name} must be {'>' if lo_open else '>='} {lo:g}; got {v!r}")
    if hi is not None and f > hi:
        raise ConfigError(f"{name} must be <= {hi:g}; got {v!r}")
    return f


def _int(name: str, v: Any, *, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ConfigError(f"{name} must be an integer; got {v!r}")
    if v < lo or (hi is not None and v > hi):
        raise ConfigError(f"{name} must be in [{lo}, {hi if hi is not None else 'inf'}]; got {v!r}")
    return int(v)


@dataclass(frozen=True)
class SimConfig:
    """Parameters of :func:`simulate` (validated on construction: :class:`ConfigError`).

    Attributes:
        duration: seconds simulated (> 0, <= 600).
        profile: a name of :data:`~cm_bnb_ros.sim.motion.PROFILES`, or a
            :class:`~cm_bnb_ros.sim.motion.MotionProfile` (used as given).
        peak_rate_deg: peak ``|omega|``, deg/s, for named profiles (None: the profile's
            default, :data:`~cm_bnb_ros.sim.motion.DEFAULT_PEAK_DEG`).
        texture: ``"dense"``, ``"sparse"``, an image path, or a
            :class:`~cm_bnb_ros.sim.scene.SphereTexture`.
        camera: the sensor (default: the DAVIS240C with its distortion).
        seed: random seed (>= 0).
        threshold_pos, threshold_neg: contrast thresholds C+ / C- (log intensity, > 0).
        threshold_noise: per-pixel Gaussian sigma of the thresholds (>= 0).
        refractory_us: refractory period, microseconds (>= 0).
        noise_rate: background events per pixel per second (>= 0).
        hot_pixels: number of hot pixels (>= 0).
        hot_pixel_rate: events per second of each hot pixel (>= 0).
        start_ns: clock time of t = 0, ns (a whole microsecond, >= 0; default 1 s).
        imu_rate, gt_rate: Hz of the simulated IMU and of the ground-truth samples.
        gyro_noise, gyro_bias: rad/s (sigma per sample; sigma of the constant bias).
        accel_noise: m/s^2 (sigma per sample).
        max_step_px: largest image motion per time step, pixels (> 0).
        min_step_us, max_step_us: bounds of the time step, microseconds.
        texture_width: panorama width of named/path textures, texels.
        threads: numba threads for the rendering (None: numba's default).
    """

    duration: float = 1.0
    profile: str | MotionProfile = "slow"
    peak_rate_deg: float | None = None
    texture: str | SphereTexture = "dense"
    camera: CameraModel = DAVIS240C
    seed: int = 0
    threshold_pos: float = 0.2
    threshold_neg: float = 0.2
    threshold_noise: float = 0.03
    refractory_us: float = 100.0
    noise_rate: float = 0.2
    hot_pixels: int = 3
    hot_pixel_rate: float = 300.0
    start_ns: int = 1_000_000_000
    imu_rate: float = 1000.0
    gt_rate: float = 200.0
    gyro_noise: float = 0.005
    gyro_bias: float = 0.01
    accel_noise: float = 0.02
    max_step_px: float = 0.5
    min_step_us: int = 2
    max_step_us: int = 500
    texture_width: int = 2048
    threads: int | None = None

    def __post_init__(self) -> None:
        _num("duration", self.duration, lo=0.0, lo_open=True, hi=_MAX_DURATION_S)
        if isinstance(self.profile, str):
            if self.profile not in PROFILES:
                raise ConfigError(f"unknown motion profile {self.profile!r}; choose one of "
                                  f"{', '.join(PROFILES)}")
        elif not isinstance(self.profile, MotionProfile):
            raise ConfigError(f"profile must be a name ({', '.join(PROFILES)}) or a "
                              f"MotionProfile; got {type(self.profile).__name__}")
        if self.peak_rate_deg is not None:
            _num("peak rate (deg/s)", self.peak_rate_deg, lo=0.0, hi=100_000.0)
        if not isinstance(self.texture, (str, SphereTexture)) or self.texture == "":
            raise ConfigError("texture must be 'dense', 'sparse', an image path or a "
                              "SphereTexture")
        if not isinstance(self.camera, CameraModel):
            raise ConfigError(f"camera must be a CameraModel; got {type(self.camera).__name__}")
        _int("seed", self.seed, lo=0, hi=2**63 - 1)
        _num("threshold_pos", self.threshold_pos, lo=0.0, lo_open=True, hi=10.0)
        _num("threshold_neg", self.threshold_neg, lo=0.0, lo_open=True, hi=10.0)
        _num("threshold_noise", self.threshold_noise, lo=0.0, hi=10.0)
        _num("refractory_us", self.refractory_us, lo=0.0, hi=1e6)
        _num("noise_rate", self.noise_rate, lo=0.0, hi=1e5)
        _int("hot_pixels", self.hot_pixels, lo=0, hi=self.camera.n_pixels)
        _num("hot_pixel_rate", self.hot_pixel_rate, lo=0.0, hi=1e6)
        _int("start_ns", self.start_ns, lo=0, hi=2**62)
        if self.start_ns % 1000:
            raise ConfigError(f"start_ns must be a whole microsecond (a multiple of 1000 ns); "
                              f"got {self.start_ns}")
        _num("imu_rate", self.imu_rate, lo=0.0, lo_open=True, hi=1e5)
        _num("gt_rate", self.gt_rate, lo=0.0, lo_open=True, hi=1e5)
        _num("gyro_noise", self.gyro_noise, lo=0.0, hi=100.0)
        _num("gyro_bias", self.gyro_bias, lo=0.0, hi=100.0)
        _num("accel_noise", self.accel_noise, lo=0.0, hi=1000.0)
        _num("max_step_px", self.max_step_px, lo=0.0, lo_open=True, hi=100.0)
        _int("min_step_us", self.min_step_us, lo=1, hi=1_000_000)
        _int("max_step_us", self.max_step_us, lo=self.min_step_us, hi=1_000_000)
        _int("texture_width", self.texture_width, lo=16, hi=16384)
        if self.threads is not None:
            _int("threads", self.threads, lo=1, hi=1024)

    @property
    def peak_rate(self) -> float:
        """The peak rate used for a named profile, rad/s."""
        if self.peak_rate_deg is not None:
            return math.radians(float(self.peak_rate_deg))
        return math.radians(DEFAULT_PEAK_DEG.get(self.profile, 0.0)
                            if isinstance(self.profile, str) else 0.0)

    def to_dict(self) -> dict:
        """JSON-ready parameters (the camera as intrinsics, textures by name)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("camera", "profile", "texture")}
        d["profile"] = self.profile if isinstance(self.profile, str) else self.profile.to_dict()
        d["texture"] = self.texture if isinstance(self.texture, str) else self.texture.name
        c = self.camera
        d["camera"] = {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width,
                       "height": c.height, "dist": list(c.dist)}
        return d


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """What :func:`simulate` returns.

    Attributes:
        events: time-sorted events (t int64 ns = start_ns + 1000 * microseconds).
        kind: uint8 (N,) per event: 0 signal, 1 background noise, 2 hot pixel.
        camera: the sensor model.
        config: the configuration.
        profile: the angular velocity profile (``omega(t)``, t in seconds after start).
        gt_t: int64 (M,) ns, ground-truth sample times (``gt_rate`` Hz from start_ns).
        gt_omega: float64 (M, 3) rad/s, camera optical frame.
        gt_orientation: float64 (M, 3, 3) ``R_wc`` (``R_wc(start) = I``).
        imu_t: int64 (Q,) ns (``imu_rate`` Hz from start_ns).
        imu_gyro: float64 (Q, 3) rad/s: ``omega + bias + noise``.
        imu_accel: float64 (Q, 3) m/s^2.
        gyro_bias: float64 (3,) rad/s, the constant bias of ``imu_gyro``.
        stats: counts and timings (events by kind, steps, seconds, largest log-intensity
            change of a pixel in one step in units of its threshold).
    """

    events: Events
    kind: np.ndarray
    camera: CameraModel
    config: SimConfig
    profile: MotionProfile
    gt_t: np.ndarray
    gt_omega: np.ndarray
    gt_orientation: np.ndarray
    imu_t: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    gyro_bias: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def start_ns(self) -> int:
        return int(self.config.start_ns)

    @property
    def duration_s(self) -> float:
        return float(self.config.duration)

    def omega_at(self, t_ns) -> np.ndarray:
        """Ground-truth angular velocity (rad/s, camera frame) at clock times ``t_ns``."""
        t = (np.asarray(t_ns, np.float64).reshape(-1) - self.config.start_ns) * 1e-9
        return self.profile.omega(t)

    def summary(self) -> str:
        n = len(self.events)
        d = self.duration_s
        return (f"{n} events in {d:.3f} s ({n / d / 1e6:.3f} Mev/s; "
                f"{self.stats.get('n_noise', 0)} noise, {self.stats.get('n_hot', 0)} hot-pixel) "
                f"on {self.camera.width}x{self.camera.height}, peak "
                f"{math.degrees(self.stats.get('peak_rate', 0.0)):.0f} deg/s")


# ------------------------------------------------------------------------- helpers
def _motion_gain(camera: CameraModel) -> float:
    """Largest image speed over the sensor per rad/s of rotation (pixels / rad), a bound:
    the Frobenius norm of the undistorted pinhole motion Jacobian."""
    b = camera.bearing_table.reshape(-1, 3)
    x = b[:, 0] / b[:, 2]
    y = b[:, 1] / b[:, 2]
    fro = np.sqrt((x * y) ** 2 * 2 + (1 + x * x) ** 2 + (1 + y * y) ** 2 + x * x + y * y)
    return float(max(camera.fx, camera.fy) * fro.max())


def _resolve_texture(cfg: SimConfig) -> SphereTexture:
    if isinstance(cfg.texture, SphereTexture):
        return cfg.texture
    return make_texture(cfg.texture, width=cfg.texture_width)


def _resolve_profile(cfg: SimConfig) -> MotionProfile:
    if isinstance(cfg.profile, MotionProfile):
        return cfg.profile
    return make_profile(cfg.profile, peak_rate=cfg.peak_rate, duration=float(cfg.duration),
                        seed=cfg.seed)


def _rng(seed: int, tag: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(tag)]))


def _noise_events(cfg: SimConfig, total_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                          np.ndarray]:
    """(t_us, pixel, polarity, kind) of background-noise and hot-pixel events (unsorted)."""
    npix = cfg.camera.n_pixels
    dur = total_us * 1e-6
    rng = _rng(cfg.seed, 1)
    n = int(rng.poisson(cfg.noise_rate * npix * dur)) if cfg.noise_rate > 0 else 0
    t = [np.floor(rng.uniform(0.0, total_us, n)).astype(np.int64)]
    pix = [rng.integers(0, npix, n).astype(np.int32)]
    pol = [rng.integers(0, 2, n).astype(np.int8)]
    kind = [np.full(n, KIND_NOISE, np.uint8)]
    rng = _rng(cfg.seed, 2)
    if cfg.hot_pixels and cfg.hot_pixel_rate > 0:
        hot = rng.choice(npix, size=cfg.hot_pixels, replace=False)
        for h in hot:
            k = int(rng.poisson(cfg.hot_pixel_rate * dur))
            t.append(np.floor(rng.uniform(0.0, total_us, k)).astype(np.int64))
            pix.append(np.full(k, h, np.int32))
            pol.append(rng.integers(0, 2, k).astype(np.int8))
            kind.append(np.full(k, KIND_HOT, np.uint8))
    return np.concatenate(t), np.concatenate(pix), np.concatenate(pol), np.concatenate(kind)


def _check_config(config: SimConfig | None, overrides: dict) -> SimConfig:
    if config is None:
        config = SimConfig()
    elif not isinstance(config, SimConfig):
        raise ConfigError(f"config must be a SimConfig; got {type(config).__name__}")
    if overrides:
        unknown = sorted(set(overrides) - set(SimConfig.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"unknown simulation parameter(s) {', '.join(unknown)}; see "
                              "SimConfig")
        config = replace(config, **overrides)
    return config


# ----------------------------------------------------------------------------- public
def simulate(config: SimConfig | None = None, **overrides: Any) -> SimulationResult:
    r"""Simulate the events, ground truth and IMU of a rotating event camera.

    Args:
        config: the parameters (default :class:`SimConfig`\ ()).
        **overrides: fields of :class:`SimConfig` to replace (e.g. ``duration=0.2``).

    Returns:
        :class:`SimulationResult`.

    Raises:
        ConfigError: a bad parameter (one-line message naming it).
        InputError: an unreadable texture image.
    """
    t_wall = time.perf_counter()
    cfg = _check_config(config, overrides)
    cam = cfg.camera
    texture = _resolve_texture(cfg)
    profile = _resolve_profile(cfg)

    total_us = int(round(cfg.duration * 1e6))
    if total_us < 1:
        raise ConfigError(f"duration must be at least 1 us; got {cfg.duration!r}")
    # adaptive steps from a bound of |omega| on a 100 us grid (max of the samples around)
    grid_us = 100
    ng = total_us // grid_us + cfg.max_step_us // grid_us + 3
    tg = np.arange(ng + 1) * grid_us * 1e-6
    sp = np.sqrt((profile.omega(tg) ** 2).sum(axis=1))
    speed = np.maximum(sp[:-1], sp[1:]) * 1.05
    gain = _motion_gain(cam)
    steps_us = _k._step_times(speed, np.int64(grid_us), np.int64(total_us),
                              np.int64(cfg.min_step_us), np.int64(cfg.max_step_us),
                              float(cfg.max_step_px / gain * 1e6))
    t_steps_s = steps_us * 1e-6
    rot = orientations_at(profile, t_steps_s)

    bear = np.ascontiguousarray(cam.bearing_table.reshape(-1, 3))
    npix = bear.shape[0]
    tex = texture.log_intensity
    rng = _rng(cfg.seed, 0)
    c_floor_p = max(0.01, 0.1 * cfg.threshold_pos)
    c_floor_n = max(0.01, 0.1 * cfg.threshold_neg)
    cp = np.maximum(cfg.threshold_pos + cfg.threshold_noise * rng.standard_normal(npix), c_floor_p)
    cn = np.maximum(cfg.threshold_neg + cfg.threshold_noise * rng.standard_normal(npix), c_floor_n)
    lprev = np.empty(npix)
    _k._initial_kernel(bear, tex, lprev)
    ref = lprev.copy()
    blind = np.zeros(npix)
    pend = np.zeros(npix, np.uint8)
    t_sim = time.perf_counter()
    threads_before = numba.get_num_threads()
    if cfg.threads is not None:
        set_num_threads(cfg.threads)
    try:
        ev_t, ev_i, ev_p, max_ratio = _k._events_kernel(
            bear, tex, rot, steps_us.astype(np.float64), cp, cn, float(cfg.refractory_us), ref,
            lprev, blind, pend, np.int64(1 << 16))
    finally:
        numba.set_num_threads(threads_before)
    t_sim = time.perf_counter() - t_sim
    keep = ev_t < total_us
    ev_t, ev_i, ev_p = ev_t[keep], ev_i[keep], ev_p[keep]
    n_signal = int(ev_t.shape[0])

    nt, ni, npol, nkind = _noise_events(cfg, total_us)
    all_t = np.concatenate([ev_t, nt])
    order = np.argsort(all_t, kind="stable")
    t_us = all_t[order]
    pix = np.concatenate([ev_i, ni])[order]
    pol = np.concatenate([ev_p, npol])[order]
    kind = np.concatenate([np.zeros(n_signal, np.uint8), nkind])[order]
    w = cam.width
    events = Events((pix % w).astype(np.uint16), (pix // w).astype(np.uint16),
                    np.int64(cfg.start_ns) + t_us * np.int64(1000), pol.astype(np.int8))

    # ground truth and IMU
    def grid(rate: float) -> np.ndarray:
        period_ns = 1e9 / rate
        k = np.arange(int(math.floor(total_us * 1e3 / period_ns + 1e-9)) + 1)
        return np.round(k * period_ns).astype(np.int64)

    gt_rel = grid(cfg.gt_rate)
    imu_rel = grid(cfg.imu_rate)
    gt_omega = profile.omega(gt_rel * 1e-9)
    gt_rot = orientations_at(profile, gt_rel * 1e-9)
    imu_rot = orientations_at(profile, imu_rel * 1e-9)
    rng = _rng(cfg.seed, 3)
    bias = cfg.gyro_bias * rng.standard_normal(3)
    gyro = profile.omega(imu_rel * 1e-9) + bias + cfg.gyro_noise * rng.standard_normal(
        (imu_rel.size, 3))
    f_world = np.array([0.0, -GRAVITY, 0.0])
    accel = np.einsum("nji,j->ni", imu_rot, f_world) + cfg.accel_noise * rng.standard_normal(
        (imu_rel.size, 3))

    stats = {
        "n_events": len(events), "n_signal": n_signal,
        "n_noise": int(np.count_nonzero(kind == KIND_NOISE)),
        "n_hot": int(np.count_nonzero(kind == KIND_HOT)),
        "n_steps": int(steps_us.shape[0] - 1), "max_dlog_over_threshold": float(max_ratio),
        "peak_rate": float(np.sqrt((gt_omega ** 2).sum(axis=1)).max()) if gt_omega.size else 0.0,
        "render_seconds": t_sim, "seconds": time.perf_counter() - t_wall,
        "pixels_per_rad": gain,
    }
    return SimulationResult(events, kind, cam, cfg, profile, np.int64(cfg.start_ns) + gt_rel,
                            gt_omega, gt_rot, np.int64(cfg.start_ns) + imu_rel, gyro, accel, bias,
                            stats)


def warm_up() -> None:
    """Compile (or load from the cache) the simulator's kernels on a tiny problem."""
    tex = SphereTexture(np.zeros((8, 16), np.float32), "warm-up")
    simulate(SimConfig(duration=0.002, camera=davis240c_like(8, 6), texture=tex, hot_pixels=0,
                       noise_rate=0.0))
