"""Solving one window of events by a named method (ROS-free, picklable pieces).

Shared by the node's worker pool (:mod:`cm_bnb_ros.pipeline.pool`), ``cm-bnb estimate``
(:mod:`cm_bnb_ros.tools.estimate`) and ``cm-bnb solve`` (:mod:`cm_bnb_ros.tools.solve`):

* :data:`METHODS` and :func:`available_cores`;
* :class:`SolveSettings`: how a window is solved (frozen, sent to worker processes);
* :class:`CameraParams`: a picklable, hashable calibration with :meth:`CameraParams.model`;
* :class:`WindowJob`: a window's events as numpy arrays, plus its identity;
* :func:`solve_problem` (dispatch a :class:`~cm_bnb_ros.core.problem.Problem` to
  :func:`~cm_bnb_ros.core.bnb.solve_bnb` or :func:`~cm_bnb_ros.core.local.solve_local`),
  :func:`solve_window` (a :class:`WindowJob`) and :func:`warm_up` (compile / load the
  numba kernels on a tiny window).

The solver modules (numba) are imported only when something is solved.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from cm_bnb_ros.errors import ConfigError

__all__ = [
    "METHODS", "PARAM_NAMES", "OPTION_NAMES", "SolveSettings", "check_settings",
    "CameraParams", "WindowJob", "WindowSolution", "available_cores", "solve_problem",
    "solve_window", "warm_up",
]

#: The solver methods: ``"bnb"`` (CMBnB2, discrete objective), ``"bnb-continuous"``
#: (CMBnB1), ``"gd"`` (CMGD, local) and ``"rw"`` (CMRW, local).
METHODS = ("bnb", "bnb-continuous", "gd", "rw")

#: How :func:`check_settings` names each setting: the node's parameter names...
PARAM_NAMES: Mapping[str, str] = {
    "method": "method", "r_max": "r_max", "tol": "tol", "rel_tol": "rel_tol",
    "time_limit_s": "time_limit_s", "t_ref": "t_ref", "min_events": "min_events",
    "max_iterations": "max_iterations", "nonnegative": "must be >= 0 and finite",
}
#: ... and ``cm-bnb estimate``'s options.
OPTION_NAMES: Mapping[str, str] = {
    "method": "--method", "r_max": "--rmax", "tol": "--tol", "rel_tol": "--rel-tol",
    "time_limit_s": "--time-limit", "t_ref": "--t-ref", "min_events": "--min-events",
    "max_iterations": "--max-iterations", "nonnegative": "must be a finite number >= 0",
}


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


# ------------------------------------------------------------------------ settings
def check_settings(names: Mapping[str, str], *, method: str, r_max: float | None, tol: float,
                   rel_tol: float, time_limit_s: float, t_ref: str = "start",
                   min_events: int = 1, max_iterations: int = 1_000_000) -> None:
    """Validate solver settings, naming them as ``names`` says (:data:`PARAM_NAMES` or
    :data:`OPTION_NAMES`).

    Args:
        names: the user-facing name of each setting (and the wording ``"nonnegative"``).
        method: one of :data:`METHODS`.
        r_max: rad/s (> 0, finite); None (no clipping) only for the local methods.
        tol, rel_tol: BnB tolerances (>= 0, finite; not both 0 for BnB).
        time_limit_s: seconds (> 0, may be inf).
        t_ref: ``"start"`` or ``"middle"``.
        min_events: an integer >= 1.
        max_iterations: BnB boxes expanded per window at most, an integer >= 1.
    Raises:
        ConfigError: the first bad value.
    """
    n = names
    is_bnb = isinstance(method, str) and method.startswith("bnb")
    if method not in METHODS:
        raise ConfigError(f"{n['method']} must be one of {', '.join(METHODS)}; got {method!r}")
    if r_max is not None and not (math.isfinite(r_max) and r_max > 0):
        raise ConfigError(f"{n['r_max']} must be a positive finite rate (rad/s); got {r_max!r}")
    if is_bnb and r_max is None:
        raise ConfigError(f"{n['r_max']} is required for {n['method']} {method} (the radius of "
                          "the searched ball |omega| <= R, rad/s)")
    for key, v in (("tol", tol), ("rel_tol", rel_tol)):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{n[key]} {n['nonnegative']}; got {v!r}")
    if is_bnb and tol == 0 and rel_tol == 0:
        raise ConfigError(f"{n['tol']} and {n['rel_tol']} cannot both be 0 (the search would "
                          "not terminate)")
    if not time_limit_s > 0:
        raise ConfigError(f"{n['time_limit_s']} must be > 0 seconds; got {time_limit_s!r}")
    if t_ref not in ("start", "middle"):
        raise ConfigError(f"{n['t_ref']} must be 'start' or 'middle'; got {t_ref!r}")
    if isinstance(min_events, bool) or int(min_events) != min_events or min_events < 1:
        raise ConfigError(f"{n['min_events']} must be an integer >= 1; got {min_events!r}")
    if (isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer))
            or max_iterations < 1):
        raise ConfigError(f"{n['max_iterations']} must be an integer >= 1 (boxes expanded per "
                          f"window); got {max_iterations!r}")


@dataclass(frozen=True)
class SolveSettings:
    """How each window is solved (frozen: sent once to each worker process).

    Attributes:
        method: ``"bnb"`` (CMBnB2), ``"bnb-continuous"`` (CMBnB1), ``"gd"`` (CMGD) or
            ``"rw"`` (CMRW).
        r_max: search radius (BnB), or clipping radius of the local methods, rad/s (> 0;
            None: no clipping, local methods only).
        tol, rel_tol: BnB tolerances (see :class:`~cm_bnb_ros.core.bnb.BnBConfig`).
        time_limit_s: BnB time limit per window, seconds (> 0, may be inf).
        t_ref: ``"start"`` or ``"middle"`` (see
            :meth:`~cm_bnb_ros.core.problem.Problem.from_events`).
        min_events: ``cm-bnb estimate`` records windows with fewer events as ``skipped``
            (the node's pool solves every window).
        make_image: also return the motion-compensated event image (uint8) of each window.
        max_iterations: BnB budget of boxes expanded per window (an integer >= 1); the best
            estimate so far is kept, status ``iteration_limit``. Unlike the time limit it
            gives the same result on any machine.
        multistart: run the BnB's multistart heuristic (see
            :class:`~cm_bnb_ros.core.bnb.BnBConfig`); False saves ~1.7 s per 5000-event
            window but finds only the basin of the ascent from 0 under a small budget.
    Raises:
        ConfigError: a bad value (named as the node's parameters are: :data:`PARAM_NAMES`).
    """

    method: str = "bnb"
    r_max: float | None = 10.0
    tol: float = 1e-3
    rel_tol: float = 0.0
    time_limit_s: float = 1.0
    t_ref: str = "start"
    min_events: int = 10
    make_image: bool = False
    max_iterations: int = 1_000_000
    multistart: bool = True

    def __post_init__(self) -> None:
        check_settings(PARAM_NAMES, method=self.method, r_max=self.r_max, tol=self.tol,
                       rel_tol=self.rel_tol, time_limit_s=self.time_limit_s, t_ref=self.t_ref,
                       min_events=self.min_events, max_iterations=self.max_iterations)
        if not isinstance(self.multistart, bool):
            raise ConfigError(f"multistart must be true or false; got {self.multistart!r}")

    @property
    def is_bnb(self) -> bool:
        """Whether the method is a branch-and-bound one."""
        return self.method.startswith("bnb")


# -------------------------------------------------------------------- camera, window
@dataclass(frozen=True)
class CameraParams:
    """Plain calibration values (picklable and hashable; workers build / cache the model).

    ``fx, fy, cx, cy`` and ``width, height`` in pixels; ``dist`` plumb_bob
    ``(k1, k2, p1, p2, k3)``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def of(cls, camera: Any) -> CameraParams:
        """The values of a :class:`~cm_bnb_ros.core.camera.CameraModel`."""
        return cls(float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                   int(camera.width), int(camera.height), tuple(float(v) for v in camera.dist))

    def model(self) -> Any:
        """The :class:`~cm_bnb_ros.core.camera.CameraModel` (validates the values)."""
        from cm_bnb_ros.core.camera import CameraModel

        return CameraModel(self.fx, self.fy, self.cx, self.cy, self.width, self.height,
                           dist=tuple(self.dist))


@dataclass(frozen=True, eq=False)
class WindowJob:
    """One window to solve: its identity plus its events as numpy arrays.

    Attributes:
        index: the window's index (increasing in submission order).
        start_ns, end_ns: window span in the events' clock, ns (``cm-bnb estimate``: for a
            partial window, its latest event + 1 ns).
        frame_id: the events' frame.
        t: float64 (N,) seconds since ``start_ns``; x, y: (N,) integer pixels.
        n_total: events in the window before any cap; capped: whether it was capped.
        camera: the calibration (the node's pool; None where the solver is given it).
        received_at: ``time.monotonic()`` when the window was complete (for the latency), s.
    """

    index: int
    start_ns: int
    end_ns: int
    frame_id: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    n_total: int
    capped: bool = False
    camera: CameraParams | None = None
    received_at: float = 0.0

    @property
    def stamp_ns(self) -> int:
        """The window's centre in the events' clock, ns (the stamp of its estimate)."""
        return self.start_ns + (self.end_ns - self.start_ns) // 2

    @classmethod
    def from_window(cls, window: Any, camera: CameraParams | None = None,
                    received_at: float = 0.0) -> WindowJob:
        """The job of a :class:`~cm_bnb_ros.pipeline.windows.Window`."""
        ev = window.events
        return cls(index=int(window.index), start_ns=int(window.start_ns),
                   end_ns=int(window.end_ns), frame_id=str(window.frame_id),
                   t=np.ascontiguousarray(window.t_rel_s()), x=np.ascontiguousarray(ev.x),
                   y=np.ascontiguousarray(ev.y), n_total=int(window.n_total),
                   capped=bool(window.capped), camera=camera, received_at=received_at)


# ----------------------------------------------------------------------- solving
class WindowSolution(NamedTuple):
    """What :func:`solve_window` returns.

    Attributes:
        result: the solver's :class:`~cm_bnb_ros.core.bnb.SolveResult`.
        contrast: the discrete contrast at ``result.omega`` (for every method).
        image: the uint8 motion-compensated event image (``settings.make_image``), or None.
    """

    result: Any
    contrast: float
    image: np.ndarray | None


def solve_problem(settings: SolveSettings, problem: Any, init: Any = None) -> tuple[Any, float]:
    """Solve ``problem`` by ``settings.method``.

    Args:
        settings: the solver settings.
        problem: a :class:`~cm_bnb_ros.core.problem.Problem`.
        init: (3,) rad/s: BnB's initial incumbent, the local methods' start; None: zero.
    Returns:
        ``(result, contrast)``: the :class:`~cm_bnb_ros.core.bnb.SolveResult` and the
        discrete contrast at its omega.
    Raises:
        InputError, SolverError: the solver failed.
    """
    init_arr = None if init is None else np.asarray(init, np.float64)
    if settings.is_bnb:
        from cm_bnb_ros.core.bnb import BnBConfig, solve_bnb

        cfg = BnBConfig(r_max=float(settings.r_max), tol=settings.tol, rel_tol=settings.rel_tol,
                        objective="discrete" if settings.method == "bnb" else "continuous",
                        time_limit=settings.time_limit_s,
                        max_iterations=int(settings.max_iterations),
                        multistart=settings.multistart)
        res = solve_bnb(problem, cfg, init=init_arr)
    else:
        from cm_bnb_ros.core.local import solve_local

        res = solve_local(problem, method=settings.method, start=init_arr, r_max=settings.r_max)
    contrast = res.contrast
    if settings.method == "bnb-continuous":
        # The discrete engine and the local solvers already report the discrete contrast.
        from cm_bnb_ros.core.images import discrete_contrast

        contrast = discrete_contrast(problem, res.omega)
    return res, contrast


def solve_window(settings: SolveSettings, camera: Any, job: WindowJob,
                 init: Any = None) -> WindowSolution:
    """Solve one window here (what a worker does).

    Args:
        settings: the solver settings (``min_events`` is not applied here).
        camera: a :class:`~cm_bnb_ros.core.camera.CameraModel` or :class:`CameraParams`.
        job: the window.
        init: (3,) rad/s: BnB's initial incumbent, the local methods' start; None: zero.
    Returns:
        a :class:`WindowSolution`.
    Raises:
        InputError, SolverError: bad events (e.g. outside the image) or solver failure.
    """
    from cm_bnb_ros.core.problem import Problem

    if isinstance(camera, CameraParams):
        camera = camera.model()
    problem = Problem.from_events(job.t, job.x, job.y, camera, t0=0.0, t_ref=settings.t_ref)
    if job.n_total != problem.n_total:
        problem = replace(problem, n_total=int(job.n_total))
    res, contrast = solve_problem(settings, problem, init)
    image = None
    if settings.make_image:
        from cm_bnb_ros.core.images import discrete_image

        img = discrete_image(problem, res.omega)
        top = max(int(img.max()), 1)
        image = np.clip(img * (255.0 / top), 0, 255).astype(np.uint8)
    return WindowSolution(res, contrast, image)


def warm_up(settings: SolveSettings) -> None:
    """Run every kernel of ``settings``' path once on a tiny window (compile / load cache).

    Raises:
        InputError, SolverError: the solver failed on it.
    """
    from cm_bnb_ros.core.synthetic import synthetic_events

    params = CameraParams(40.0, 40.0, 15.5, 11.5, 32, 24)
    cam = params.model()
    t, x, y, _p = synthetic_events(cam, (0.5, -0.3, 0.2), 120, 0.01, seed=1)
    job = WindowJob(index=-1, start_ns=0, end_ns=10_000_000, frame_id="", t=t,
                    x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=len(t), camera=params)
    tiny = replace(settings, r_max=min(settings.r_max or 2.0, 2.0), tol=max(settings.tol, 0.05),
                   time_limit_s=min(settings.time_limit_s, 2.0), min_events=1)
    solve_window(tiny, cam, job, init=(0.1, 0.1, 0.1))
