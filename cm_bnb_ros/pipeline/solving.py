"""Solving one window of events by a named method (ROS-free, picklable pieces).

The one "solve a window" of the package, used by the worker pool
(:mod:`cm_bnb_ros.pipeline.pool`, hence the node), ``cm-bnb estimate``, ``cm-bnb render``
and ``cm-bnb solve``:

* :data:`METHODS` -- the solver methods;
* :class:`SolveSettings` -- how a window is solved (frozen, sent to worker processes); it
  owns every solver check (:class:`~cm_bnb_ros.errors.ConfigError` keyed by the field);
* :func:`solve_problem` -- dispatch a :class:`~cm_bnb_ros.core.problem.Problem` to
  :func:`~cm_bnb_ros.core.bnb.solve_bnb` or :func:`~cm_bnb_ros.core.local.solve_local`;
* :func:`solve_job` -- a :class:`~cm_bnb_ros.pipeline.jobs.WindowJob` to its
  :class:`~cm_bnb_ros.core.result.WindowResult`; never raises for a window (too few
  events: ``skipped``; a failure: ``error`` with the reason);
* :func:`warm_up` -- compile / load the numba kernels of a settings' path on a tiny window.

The solver modules (numba) are imported only when something is solved.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from cm_bnb_ros.core.result import SolveResult, Status, WindowResult
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.pipeline.jobs import WindowJob

__all__ = ["METHODS", "SolveSettings", "solve_problem", "solve_job", "warm_up"]

#: The solver methods: ``"bnb"`` (CMBnB2, discrete objective), ``"bnb-continuous"``
#: (CMBnB1), ``"gd"`` (CMGD, local) and ``"rw"`` (CMRW, local).
METHODS = ("bnb", "bnb-continuous", "gd", "rw")


@dataclass(frozen=True)
class SolveSettings:
    """How each window is solved (frozen: sent once to each worker process).

    Attributes:
        method: ``"bnb"`` (CMBnB2), ``"bnb-continuous"`` (CMBnB1), ``"gd"`` (CMGD) or
            ``"rw"`` (CMRW).
        r_max: search radius (BnB), or clipping radius of the local methods, rad/s (> 0,
            finite; None: no clipping, local methods only).
        tol, rel_tol: BnB tolerances (>= 0, finite; not both 0 for BnB; see
            :class:`~cm_bnb_ros.core.bnb.BnBConfig`).
        time_limit_s: BnB time limit per window, seconds (> 0, may be inf).
        t_ref: ``"start"`` or ``"middle"`` (see
            :meth:`~cm_bnb_ros.core.problem.Problem.from_events`).
        min_events: windows with fewer events (an integer >= 1) are not solved:
            :func:`solve_job` returns them as :attr:`~cm_bnb_ros.core.result.Status.SKIPPED`
            (``cm-bnb estimate``: 10 by default; the node sets 1 and solves every window).
        make_image: also return the motion-compensated event image (uint8) of each window.
        max_iterations: BnB budget of boxes expanded per window (an integer >= 1); the best
            estimate so far is kept, status ``iteration_limit``. Unlike the time limit it
            gives the same result on any machine.
        multistart: run the BnB's multistart heuristic (see
            :class:`~cm_bnb_ros.core.bnb.BnBConfig`); False saves ~1.7 s per 5000-event
            window but finds only the basin of the ascent from 0 under a small budget.

    Raises:
        ConfigError: the first bad value, ``key`` its field name (front ends name it their
            way with :meth:`~cm_bnb_ros.errors.ConfigError.renamed`).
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
        method, r_max = self.method, self.r_max
        if method not in METHODS:
            raise ConfigError(f"must be one of {', '.join(METHODS)}; got {method!r}", key="method")
        if r_max is not None and not (math.isfinite(r_max) and r_max > 0):
            raise ConfigError(f"must be a positive finite rate (rad/s); got {r_max!r}", key="r_max")
        if self.is_bnb and r_max is None:
            raise ConfigError(f"is required for {{method}} {method} (the radius of the searched "
                              "ball |omega| <= R, rad/s)", key="r_max")
        for key in ("tol", "rel_tol"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"must be a finite number >= 0; got {v!r}", key=key)
        if self.is_bnb and self.tol == 0 and self.rel_tol == 0:
            raise ConfigError("and {rel_tol} cannot both be 0 (the search would not terminate)",
                              key="tol")
        if not self.time_limit_s > 0:
            raise ConfigError(f"must be > 0 seconds; got {self.time_limit_s!r}", key="time_limit_s")
        if self.t_ref not in ("start", "middle"):
            raise ConfigError(f"must be 'start' or 'middle'; got {self.t_ref!r}", key="t_ref")
        m = self.min_events
        if isinstance(m, bool) or int(m) != m or m < 1:
            raise ConfigError(f"must be an integer >= 1; got {m!r}", key="min_events")
        it = self.max_iterations
        if isinstance(it, bool) or not isinstance(it, (int, np.integer)) or it < 1:
            raise ConfigError(f"must be an integer >= 1 (boxes expanded per window); got {it!r}",
                              key="max_iterations")
        if not isinstance(self.multistart, bool):
            raise ConfigError(f"must be true or false; got {self.multistart!r}", key="multistart")

    @property
    def is_bnb(self) -> bool:
        """Whether the method is a branch-and-bound one."""
        return self.method.startswith("bnb")


def solve_problem(settings: SolveSettings, problem: Any, init: Any = None
                  ) -> tuple[SolveResult, float]:
    """Solve ``problem`` by ``settings.method``.

    Args:
        settings: the solver settings (``min_events`` is not applied here).
        problem: a :class:`~cm_bnb_ros.core.problem.Problem`.
        init: (3,) rad/s: BnB's initial incumbent, the local methods' start; None: zero.

    Returns:
        ``(result, contrast)``: the :class:`~cm_bnb_ros.core.result.SolveResult` and the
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
        from cm_bnb_ros.core.local import LocalConfig, solve_local

        res = solve_local(problem, LocalConfig(method=settings.method, r_max=settings.r_max),
                          start=init_arr)
    contrast = res.contrast
    if settings.method == "bnb-continuous":
        # The discrete engine and the local solvers already report the discrete contrast.
        from cm_bnb_ros.core.images import discrete_contrast

        contrast = discrete_contrast(problem, res.omega)
    return res, contrast


def _solve(settings: SolveSettings, camera: Any, job: WindowJob, init: Any
           ) -> tuple[SolveResult, float, np.ndarray | None]:
    """``(result, discrete contrast, uint8 image or None)`` of ``job``; raises on failure."""
    from cm_bnb_ros.core.problem import Problem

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
    return res, contrast, image


def solve_job(settings: SolveSettings, camera: Any, job: WindowJob,
              init: Any = None) -> WindowResult:
    """Solve one window here (what a pool worker does); never raises for a window.

    Args:
        settings: the solver settings.
        camera: the :class:`~cm_bnb_ros.core.camera.CameraModel`; None: ``job.camera``.
        job: the window.
        init: (3,) rad/s: BnB's initial incumbent, the local methods' start; None: zero.

    Returns:
        the :class:`~cm_bnb_ros.core.result.WindowResult` (``n_total`` at least the events
        given, ``init`` as given, ``latency_s`` and ``worker_pid`` unset): solved; or
        :attr:`~cm_bnb_ros.core.result.Status.SKIPPED` with fewer than
        ``settings.min_events`` events; or :attr:`~cm_bnb_ros.core.result.Status.ERROR`
        (bad events, e.g. outside the image, or a solver failure), the reason in
        ``error``. Unsolved windows have omega NaN.
    """
    n = job.n_events
    init_t = None if init is None else tuple(float(v) for v in init)
    if n < settings.min_events:
        return job.unsolved(settings.method, Status.SKIPPED,
                            f"{n} event(s), fewer than min_events {settings.min_events}",
                            init=init_t)
    cam = job.camera if camera is None else camera
    t0 = time.perf_counter()
    try:
        if cam is None:
            raise ConfigError("no camera calibration was given for the window")
        res, contrast, image = _solve(settings, cam, job, init)
    except Exception as e:  # noqa: BLE001 - a failed window is a result, not a failed run
        return job.unsolved(settings.method, Status.ERROR, f"{type(e).__name__}: {e}",
                            seconds=time.perf_counter() - t0, init=init_t)
    return WindowResult.solved(index=job.index, start_ns=job.start_ns, end_ns=job.end_ns,
                               frame_id=job.frame_id, result=res, contrast=contrast,
                               n_total=max(int(job.n_total), n), capped=bool(job.capped),
                               init=init_t, image=image)


def warm_up(settings: SolveSettings) -> None:
    """Run every kernel of ``settings``' path once on a tiny window (compile / load cache).

    Raises:
        InputError, SolverError: the solver failed on it.
    """
    from cm_bnb_ros.core.camera import CameraModel
    from cm_bnb_ros.core.synthetic import synthetic_events

    cam = CameraModel(40.0, 40.0, 15.5, 11.5, 32, 24)
    t, x, y, _p = synthetic_events(cam, (0.5, -0.3, 0.2), 120, 0.01, seed=1)
    job = WindowJob(index=-1, start_ns=0, end_ns=10_000_000, frame_id="", t=t,
                    x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=len(t))
    tiny = replace(settings, r_max=min(settings.r_max or 2.0, 2.0), tol=max(settings.tol, 0.05),
                   time_limit_s=min(settings.time_limit_s, 2.0), min_events=1)
    _solve(tiny, cam, job, (0.1, 0.1, 0.1))
