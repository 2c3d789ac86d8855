"""Solving one window of events by a named method (ROS-free, picklable pieces).

The one "solve a window" of the package, used by the worker pool
(:mod:`cm_bnb_ros.pipeline.pool`, hence the node), ``cm-bnb estimate``, ``cm-bnb render``
and ``cm-bnb solve``:

* :data:`METHODS` -- the solver methods;
* :class:`SolveSettings` -- how a window is solved (frozen, sent to worker processes); it
  checks every setting before a solver module loads (:class:`~cm_bnb_ros.errors.ConfigError`
  keyed by the field), with the checks that the solvers' own configs share
  (:mod:`cm_bnb_ros.core.checks`, :mod:`cm_bnb_ros.core.bounds.settings`);
* :func:`solve_problem` -- dispatch a :class:`~cm_bnb_ros.core.model.problem.Problem` to
  :func:`~cm_bnb_ros.core.search.bnb.solve_bnb` or :func:`~cm_bnb_ros.core.local.solve_local`;
* :func:`solve_job` -- a :class:`~cm_bnb_ros.pipeline.jobs.WindowJob` to its
  :class:`~cm_bnb_ros.core.result.WindowResult` (with the method's own objective value,
  the objective at the start and, when asked for, the curvature covariance of omega);
  never raises for a window (too few events: ``skipped``; a failure: ``error`` with the
  reason);
* :func:`loss_reason` -- why a window that lost too much of its span is ``incomplete``;
* :func:`curvature_covariance` -- the covariance of an estimate from the curvature of the
  smooth contrast and a jackknife scale (documented there; the node publishes it);
* :func:`warm_up` -- compile / load the numba kernels of a settings' path on a tiny window.

The solver modules (numba) are imported only when something is solved.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from cm_bnb_ros.core.bounds.settings import check_coupled_bounds
from cm_bnb_ros.core.checks import (check_count, check_flag, check_nonnegative, check_rate,
                                    check_seconds, check_tolerances)
from cm_bnb_ros.core.result import SolveResult, Status, WindowResult
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.settings import DEVICES, METHODS, T_REFS, default

__all__ = ["METHODS", "SolveSettings", "bnb_config", "solve_problem", "solve_job", "loss_reason",
           "curvature_covariance", "warm_up"]

#: ``LocalConfig.xtol`` of the local methods here, rad/s: 3e-3 (0.17 deg/s, ~1/60 of a
#: 10 ms window's statistical error, 10-15 deg/s on the bundled bags; added in quadrature it
#: changes that by < 0.02 %). It saves the evaluations that would only confirm a finer
#: tolerance, and its chord radius (``10 sqrt(xtol h)``, ~0.55 rad/s at h ~ 1 rad/s: the
#: ascent's Hessian reuse) covers a warm start's first step, so most windows take one
#: Hessian (bench/results/first_solve.md, 2026-12-25: the end points move by at most
#: 2.8e-3 rad/s from 1e-4's, the first solves' mean error against the truth by < 0.004 deg/s,
#: and 15k-event windows take 10-30 % less time).
LOCAL_XTOL = 3e-3


@dataclass(frozen=True)
class SolveSettings:
    """How each window is solved (frozen: sent once to each worker process).

    The defaults, ranges and help of every field are the rows of
    :mod:`cm_bnb_ros.pipeline.settings` (the product's defaults: the command line and the
    node derive theirs from the same rows); the checks are here.

    Attributes:
        method: ``"bnb"`` (CMBnB2), ``"bnb-continuous"`` (CMBnB1), ``"gd"`` (CMGD) or
            ``"rw"`` (CMRW).
        r_max: search radius (BnB), or clipping radius of the local methods, rad/s (> 0,
            finite; None: no clipping, local methods only).
        tol, rel_tol: BnB tolerances (>= 0, finite; not both 0 for BnB; see
            :class:`~cm_bnb_ros.core.search.bnb.BnBConfig`).
        time_limit_s: BnB time limit per window, seconds (> 0, may be inf).
        t_ref: ``"start"`` or ``"middle"`` (see
            :meth:`~cm_bnb_ros.core.model.problem.Problem.from_events`).
        min_events: windows with fewer events (an integer >= 1) are not solved:
            :func:`solve_job` returns them as :attr:`~cm_bnb_ros.core.result.Status.SKIPPED`
            (``cm-bnb estimate``: 10 by default; the node sets 1 and solves every window).
        make_image: also return the motion-compensated event image (uint8) of each window.
        max_iterations: BnB budget of boxes expanded per window (an integer >= 1); the best
            estimate so far is kept, status ``iteration_limit``. Unlike the time limit it
            gives the same result on any machine.
        multistart: run the BnB's multistart heuristic (see
            :class:`~cm_bnb_ros.core.search.bnb.BnBConfig`); False saves ~0.04 s per 5000-event
            window but finds only the basin of the ascent from 0 under a small budget.
        local_incumbent: BnB: seed the incumbent with local ascents from 0 and from the
            initial incumbent (``BnBConfig.local_incumbent``); False when the initial
            incumbent already is a local optimum (the node's global search, seeded by its
            fast local solve).
        local_time_limit: ``gd``/``rw`` only: stop the local solve
            (:func:`cm_bnb_ros.core.local.solve_local`, the smooth Newton ascent) at
            ``time_limit_s`` too (the node's real-time use); False: it runs to its
            convergence tests or ``max_evaluations``.
        max_evaluations: ``gd``/``rw``: objective evaluations per window at most (an
            integer >= 1; ``LocalConfig.max_iterations``). Their ascent converges to
            :data:`LOCAL_XTOL` (``LocalConfig.xtol``).
        covariance: also compute :func:`curvature_covariance` of each estimate
            (the :class:`~cm_bnb_ros.core.result.WindowResult`'s ``covariance``).
        catch_up_s: ``gd``/``rw`` with ``covariance``: a window whose solve starts more
            than this many seconds after it was complete (its job's ``received_at``, on
            ``time.monotonic()``; jobs without one never) is solved without the covariance
            (~20 % of the first solve), its result marked ``caught_up``: a worker that fell
            behind catches up instead of falling further behind (> 0 s, may be inf: never;
            the node sets a tenth of its ``deadline_s``: ``node.params.CATCH_UP_SHARE``).
        taylor_radius, pair_radius, pair_tile: ``bnb-continuous`` on the cpu: where its
            second-order and pair-coupled bounds apply, and the pair bound's tile side
            (:class:`~cm_bnb_ros.core.search.bnb.BnBConfig`, which documents and checks them:
            :func:`~cm_bnb_ros.core.bounds.settings.check_coupled_bounds`); the other methods
            and the cuda bounds do not use them.
        max_loss: a window whose loss (``WindowJob.lost_ns``: packets lost in or next to
            its span) covers more than this fraction of its span (0 .. 1) is not solved:
            :attr:`~cm_bnb_ros.core.result.Status.INCOMPLETE`; below it, it is solved and
            its covariance inflated (:func:`solve_job`).
        device: where the BnB's bounds run: ``"cpu"`` or ``"cuda"`` (``bnb-continuous``
            only: :class:`cm_bnb_ros.core.bounds.cuda.CudaEngine`; checked here, with
            what is missing when cuda cannot run: :func:`cm_bnb_ros.core.bounds.device.resolve_device`).
        order, threads: the BnB's search order and its bound threads per process
            (:class:`~cm_bnb_ros.core.search.bnb.BnBConfig`, which checks them).

    Raises:
        ConfigError: the first bad value, ``key`` its field name (front ends name it their
            way with :meth:`~cm_bnb_ros.errors.ConfigError.renamed`).
    """

    method: str = default("method")
    r_max: float | None = default("r_max")
    tol: float = default("tol")
    rel_tol: float = default("rel_tol")
    time_limit_s: float = default("time_limit_s")
    t_ref: str = default("t_ref")
    min_events: int = default("min_events")
    make_image: bool = default("make_image")
    max_iterations: int = default("max_iterations")
    multistart: bool = default("multistart")
    local_incumbent: bool = default("local_incumbent")
    local_time_limit: bool = default("local_time_limit")
    max_evaluations: int = default("max_evaluations")
    covariance: bool = default("covariance")
    catch_up_s: float = default("catch_up_s")
    taylor_radius: float = default("taylor_radius")
    pair_radius: float = default("pair_radius")
    pair_tile: int = default("pair_tile")
    device: str = default("device")
    order: str = default("order")
    threads: int = default("threads")
    max_loss: float = default("max_loss")

    def __post_init__(self) -> None:
        method, r_max = self.method, self.r_max
        put = object.__setattr__
        if method not in METHODS:
            raise ConfigError(f"must be one of {', '.join(METHODS)}; got {method!r}", key="method")
        if r_max is not None:
            put(self, "r_max", check_rate(r_max, "r_max"))
        elif self.is_bnb:
            raise ConfigError(f"is required for {{method}} {method} (the radius of the searched "
                              "ball |omega| <= R, rad/s)", key="r_max")
        tol, rel_tol = check_tolerances(self.tol, self.rel_tol, both_zero=not self.is_bnb)
        put(self, "tol", tol)
        put(self, "rel_tol", rel_tol)
        put(self, "catch_up_s", check_seconds(self.catch_up_s, "catch_up_s", " (inf: never)"))
        put(self, "time_limit_s", check_seconds(self.time_limit_s, "time_limit_s"))
        if self.t_ref not in T_REFS:
            raise ConfigError(f"must be 'start' or 'middle'; got {self.t_ref!r}", key="t_ref")
        put(self, "min_events", check_count(self.min_events, "min_events"))
        put(self, "max_loss", check_nonnegative(self.max_loss, "max_loss",
                                                " (a fraction of the window's span)"))
        if self.max_loss > 1:
            raise ConfigError(f"must be at most 1 (a fraction of the window's span); got "
                              f"{self.max_loss!r}", key="max_loss")
        put(self, "max_iterations", check_count(self.max_iterations, "max_iterations", 1,
                                                " (boxes expanded per window)"))
        for key in ("make_image", "multistart", "local_incumbent", "local_time_limit",
                    "covariance"):
            check_flag(getattr(self, key), key)
        if self.local_time_limit and self.is_bnb:
            raise ConfigError(f"applies to the local methods gd and rw, not {{method}} {method}",
                              key="local_time_limit")
        put(self, "max_evaluations", check_count(self.max_evaluations, "max_evaluations", 1,
                                                 " (objective evaluations per window)"))
        from cm_bnb_ros.core.bounds.device import resolve_device

        check_coupled_bounds(self.taylor_radius, self.pair_radius, self.pair_tile)

        if self.device not in DEVICES:
            raise ConfigError(f"must be one of {', '.join(DEVICES)}; got {self.device!r}",
                              key="device")
        if self.device == "cuda":
            if method != "bnb-continuous":
                raise ConfigError(f"cuda runs the bounds of {{method}} bnb-continuous only; got "
                                  f"{method}", key="device")
            resolve_device("cuda")

    @property
    def is_bnb(self) -> bool:
        """Whether the method is a branch-and-bound one."""
        return self.method.startswith("bnb")


def bnb_config(settings: SolveSettings) -> Any:
    """The :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` of a BnB method's ``settings``
    (what :func:`solve_problem` searches with; a checkpoint is checked against it)."""
    from cm_bnb_ros.core.search.bnb import BnBConfig

    return BnBConfig(r_max=float(settings.r_max), tol=settings.tol, rel_tol=settings.rel_tol,
                     objective="discrete" if settings.method == "bnb" else "continuous",
                     time_limit=settings.time_limit_s,
                     max_iterations=int(settings.max_iterations),
                     multistart=settings.multistart, local_incumbent=settings.local_incumbent,
                     taylor_radius=settings.taylor_radius, pair_radius=settings.pair_radius,
                     pair_tile=settings.pair_tile, order=settings.order,
                     threads=int(settings.threads))


def solve_problem(settings: SolveSettings, problem: Any, init: Any = None, *,
                  engine: Any = None, control: Any = None) -> tuple[SolveResult, float]:
    """Solve ``problem`` by ``settings.method``.

    Args:
        settings: the solver settings (``min_events`` is not applied here).
        problem: a :class:`~cm_bnb_ros.core.model.problem.Problem`.
        init: (3,) rad/s: BnB's initial incumbent, the local methods' start; None: zero.
        engine: BnB only: the bounds' engine factory (e.g. a search farm's, one window's
            search on many workers); None: ``settings.device``'s.
        control: BnB only: a :class:`~cm_bnb_ros.core.search.bnb.SearchControl`
            (progress, checkpoints, resuming, stop).

    Returns:
        ``(result, contrast)``: the :class:`~cm_bnb_ros.core.result.SolveResult` and the
        discrete contrast at its omega. With ``settings.covariance``, a ``gd``/``rw``
        result's ``extra`` also holds the inputs of :func:`curvature_covariance` at omega
        (``group_gradients``, ``group_hessians``: see
        :func:`~cm_bnb_ros.core.local.solve_local`).

    Raises:
        InputError, SolverError: the solver failed.
    """
    init_arr = None if init is None else np.asarray(init, np.float64)
    if settings.is_bnb:
        from cm_bnb_ros.core.search.bnb import solve_bnb
        from cm_bnb_ros.core.search.engine import cpu_engine

        if engine is None:
            engine = cpu_engine
            if settings.device == "cuda":  # the same search; the bounds run on the GPU
                from cm_bnb_ros.core.bounds.cuda import CudaEngine as engine
        res = solve_bnb(problem, bnb_config(settings), init=init_arr, engine=engine,
                        control=control)
    else:
        from cm_bnb_ros.core.local import LocalConfig, solve_local

        cfg = LocalConfig(method=settings.method, r_max=settings.r_max,
                          max_iterations=int(settings.max_evaluations),
                          time_limit=settings.time_limit_s if settings.local_time_limit
                          else math.inf, xtol=LOCAL_XTOL)
        # with the covariance, the ascent also returns its inputs at the end point (the
        # per-subset gradients and Hessians, from its last evaluation's warp)
        groups = COVARIANCE_GROUPS if settings.covariance and cfg.sigma == 1.0 else 0
        res = solve_local(problem, cfg, start=init_arr, covariance_groups=groups)
        return res, float(res.extra["contrast_discrete"])  # solve_local computed it
    contrast = res.contrast
    if settings.method != "bnb":
        # Only the discrete engine reports the discrete contrast itself.
        from cm_bnb_ros.core.model.images import discrete_contrast

        contrast = discrete_contrast(problem, res.omega)
    return res, contrast


def _init_objective(settings: SolveSettings, problem: Any, res: SolveResult, init: Any) -> float:
    """BnB: its objective at the initial incumbent projected onto the ball (NaN without)."""
    if init is None or not settings.is_bnb:
        return math.nan
    w = np.asarray(init, np.float64).reshape(3)
    n = float(np.linalg.norm(w))
    if n > settings.r_max:
        w = w * (float(settings.r_max) / n)
    if np.array_equal(w, res.omega):
        return float(res.contrast)
    from cm_bnb_ros.core.model import images

    if settings.method == "bnb":
        return float(images.discrete_contrast(problem, w))
    cfg = bnb_config(settings)
    return float(images.continuous_contrast(problem, w, cfg.sigma, cfg.truncate))


#: Interleaved event subsets of the jackknife scale of :func:`curvature_covariance`.
COVARIANCE_GROUPS = 2


def curvature_covariance(problem: Any, omega: Any, *, groups: int = COVARIANCE_GROUPS,
                         terms: Any = None) -> np.ndarray | None:
    """Covariance of an estimate ``omega`` from the curvature of the smooth contrast.

    ``cov = s^2 (-H)^-1``, with ``H`` the Hessian (3, 3) of the C1 cut-Gaussian contrast
    (:func:`~cm_bnb_ros.core.objective.smooth.smooth_objective_grad_hess`, sigma 1 px) at ``omega``:
    the shape of the uncertainty is that of the objective's peak. The window's events are
    split into ``K = groups`` interleaved subsets (every K-th event, so each spans the
    window); each subset ``k`` gives its contrast's gradient ``g_k`` and Hessian ``H_k`` at
    ``omega`` (one evaluation on N/K events each, nothing on all N):

    * ``H = K (H_1 + ... + H_K)``: the contrast of n events grows as n^2 (the image as n),
      so each subset's Hessian is about ``H / K^2`` (on the bundled bags this is within
      4-7 % of the Hessian of all the events);
    * ``s^2`` is a grouped jackknife of the events' sampling noise: one saddle-free Newton
      step of each subset's contrast from ``omega``, ``d_k = -|H_k|^-1 g_k``, estimates
      how far that subset's optimum lies from ``omega``. Each subset's estimate has about
      K times the variance ``V`` of the full one, and ``omega`` is about their mean, so
      ``E[d_k d_k^T] ~ (K - 1) V``, and ``s^2 = sum_k d_k^T (-H) d_k / (3 K (K - 1))`` fits
      ``V = s^2 (-H)^-1`` in the metric of the peak.

    It shrinks as 1/N with the events (a statistical estimate's rate), unlike the curvature
    alone (which grows as N^2 with the contrast). On the bundled simulated bags
    (``sim_slow_dense``, ``sim_fast_dense``: 10 ms windows of 3000 events) the mean of
    ``e^T cov^-1 e`` over the windows, ``e`` the error against the ground truth, is 2-3.5
    (3 for a calibrated covariance).

    Args:
        problem: the window (:class:`~cm_bnb_ros.core.model.problem.Problem`), its events those
            the estimate was computed from.
        omega: (3,) the estimate, rad/s.
        groups: K, the number of subsets (an integer >= 2).
        terms: ``(gradients, hessians)`` of the K subsets at ``omega`` (float (K, 3) and
            (K, 3, 3): :func:`~cm_bnb_ros.core.objective.smooth.smooth_group_terms`, or what a local
            solve returned with them, ``extra["group_gradients"]`` and
            ``["group_hessians"]``), used instead of evaluating them; None: evaluated here
            (one call on all N events).

    The algebra from the subsets' terms runs in one compiled call
    (:func:`cm_bnb_ros.core.local.jackknife_covariance`).

    Returns:
        float64 (3, 3) symmetric positive definite, (rad/s)^2; None when the curvature
        does not define one (``H`` not negative definite: not at a local maximum; fewer
        than ``10 K`` events; a non-finite term or step).

    Raises:
        InputError: ``terms`` not of the shapes (K, 3) and (K, 3, 3).
    """
    k_sub = int(groups)
    if k_sub < 2 or problem.n_events < 10 * k_sub:
        return None
    w = np.asarray(omega, np.float64).reshape(3)
    if terms is None:
        from cm_bnb_ros.core.objective.smooth import smooth_group_terms

        _values, grads, hesses = smooth_group_terms(problem, w, k_sub)
    else:
        grads, hesses = (np.asarray(a, np.float64) for a in terms)
        if grads.shape != (k_sub, 3) or hesses.shape != (k_sub, 3, 3):
            from cm_bnb_ros.errors import InputError

            raise InputError(f"terms must be the gradients ({k_sub}, 3) and Hessians ({k_sub}, "
                             f"3, 3) of the {k_sub} subsets; got shapes {grads.shape}, "
                             f"{hesses.shape}")
    from cm_bnb_ros.core.local import jackknife_covariance

    return jackknife_covariance(grads, hesses)


def _solve(settings: SolveSettings, camera: Any, job: WindowJob, init: Any
           ) -> tuple[SolveResult, dict[str, Any]]:
    """``(result, fields)`` of ``job``: the solve's result and the
    :class:`~cm_bnb_ros.core.result.WindowResult` fields beyond its numbers (``contrast``,
    the discrete one; ``image``, uint8 or None; ``certified_radius``, rad/s, NaN for the
    local methods; ``objective``, ``init_objective``, ``covariance``); raises on failure."""
    from cm_bnb_ros.core.model.problem import Problem

    problem = Problem.from_events(job.t, job.x, job.y, camera, t0=0.0, t_ref=settings.t_ref)
    if job.n_total != problem.n_total:
        problem = replace(problem, n_total=int(job.n_total))
    res, contrast = solve_problem(settings, problem, init)
    image = None
    if settings.make_image:
        from cm_bnb_ros.core.model.images import discrete_image

        img = discrete_image(problem, res.omega)
        top = max(int(img.max()), 1)
        image = np.clip(img * (255.0 / top), 0, 255).astype(np.uint8)
    cov = None
    if settings.covariance:
        ex = res.extra
        terms = ((ex.pop("group_gradients"), ex.pop("group_hessians"))
                 if "group_hessians" in ex else None)  # the local solve's (not sent on)
        cov = curvature_covariance(problem, res.omega, terms=terms)
    # the BnB's certificate in rad/s about res.omega (core.search.bnb.certified_radius);
    # the local methods certify nothing: NaN
    radius = float(res.extra.get("certified_radius", math.nan)) if settings.is_bnb else math.nan
    return res, {"contrast": contrast, "image": image, "certified_radius": radius,
                 "objective": float(res.extra.get("objective_value", res.contrast)),
                 "init_objective": _init_objective(settings, problem, res, init),
                 "covariance": cov}


@functools.lru_cache(maxsize=8)
def _without_covariance(settings: SolveSettings) -> SolveSettings:
    """``settings`` in catch-up mode (no covariance), made once per settings."""
    return replace(settings, covariance=False)


def solve_job(settings: SolveSettings, camera: Any, job: WindowJob,
              init: Any = None) -> WindowResult:
    """Solve one window here (what a pool worker does); never raises for a window.

    Args:
        settings: the solver settings.
        camera: the :class:`~cm_bnb_ros.core.model.camera.CameraModel`; None: ``job.camera``.
        job: the window.
        init: (3,) rad/s: BnB's initial incumbent, the local methods' start; None: zero.

    Returns:
        the :class:`~cm_bnb_ros.core.result.WindowResult` (``n_total`` at least the events
        given, ``init`` as given, ``latency_s`` and ``worker_pid`` unset): solved, with
        ``certified_radius`` (BnB; NaN for gd/rw), ``objective``, ``init_objective``
        and (with ``settings.covariance``, where defined) ``covariance``; or
        :attr:`~cm_bnb_ros.core.result.Status.INCOMPLETE` when the job's loss covers
        more than ``settings.max_loss`` of its span (:func:`loss_reason`); or
        :attr:`~cm_bnb_ros.core.result.Status.SKIPPED` with fewer than
        ``settings.min_events`` events; or :attr:`~cm_bnb_ros.core.result.Status.ERROR`
        (bad events, e.g. outside the image, or a solver failure), the reason in
        ``error``. Unsolved windows have omega, ``objective`` and ``init_objective`` NaN
        and no covariance, ``certified_radius`` NaN. Every result carries the job's
        ``lost_packets`` and ``lost_ns``.

    A solved window that lost a fraction ``f`` of its span (``0 < f <= max_loss``) has its
    covariance multiplied by ``1 / (1 - f)``: the curvature covariance scales as ``1/N``
    with the events (:func:`curvature_covariance`), and the window is taken to have lost
    that fraction of its events -- which the events it kept do not show when the cap
    subsampled them (the solver then sees as many events as an intact window), nor does
    the estimate, which averages omega over the time it saw, not the lost part of the
    span. It is a first-order allowance, not a bound: the inflation a loss needs depends
    on how the motion changes over the lost time, which the window cannot tell.
    """
    n = job.n_events
    init_t = None if init is None else tuple(float(v) for v in init)
    span = job.end_ns - job.start_ns
    lost = min(1.0, job.lost_ns / span) if span > 0 else 0.0
    if lost > settings.max_loss:
        return job.unsolved(settings.method, Status.INCOMPLETE, loss_reason(job, settings),
                            init=init_t)
    if n < settings.min_events:
        return job.unsolved(settings.method, Status.SKIPPED,
                            f"{n} event(s), fewer than min_events {settings.min_events}",
                            init=init_t)
    cam = job.camera if camera is None else camera
    caught_up = bool(settings.covariance and not settings.is_bnb and job.received_at
                     and time.monotonic() - job.received_at > settings.catch_up_s)
    if caught_up:
        settings = _without_covariance(settings)
    t0 = time.perf_counter()
    try:
        if cam is None:
            raise ConfigError("no camera calibration was given for the window")
        res, fields = _solve(settings, cam, job, init)
        fields["caught_up"] = caught_up
        if lost > 0 and fields["covariance"] is not None:
            fields["covariance"] = (fields["covariance"] / (1.0 - lost) if lost < 1.0
                                    else None)
    except Exception as e:  # noqa: BLE001 - a failed window is a result, not a failed run
        return job.unsolved(settings.method, Status.ERROR, f"{type(e).__name__}: {e}",
                            seconds=time.perf_counter() - t0, init=init_t)
    return WindowResult.solved(index=job.index, start_ns=job.start_ns, end_ns=job.end_ns,
                               frame_id=job.frame_id, result=res,
                               n_total=max(int(job.n_total), n), capped=bool(job.capped),
                               init=init_t, lost_packets=job.lost_packets, lost_ns=job.lost_ns,
                               **fields)


def loss_reason(job: WindowJob, settings: SolveSettings) -> str:
    """Why a window that lost events over more than ``settings.max_loss`` of its span is
    :attr:`~cm_bnb_ros.core.result.Status.INCOMPLETE` (the result's ``error``)."""
    span = job.end_ns - job.start_ns
    return (f"lost {job.lost_packets} packet(s) over {job.lost_ns / 1e6:.3g} ms of its "
            f"{span / 1e6:.3g} ms span ({100.0 * job.lost_ns / span:.3g} %, more than max_loss "
            f"{settings.max_loss:g} of it): not solved, not published")


def warm_up(settings: SolveSettings, camera: Any = None) -> None:
    """Run every kernel of ``settings``' path once on a tiny window (compile / load cache);
    with ``camera``, once more on a small window of that camera, so that the first real
    window pays for none of its one-off costs (the camera's undistortion tables, scratch
    images of its size).

    Raises:
        InputError, SolverError: the solver failed on it.
    """
    from cm_bnb_ros.core.model.camera import CameraModel
    from cm_bnb_ros.core.model.synthetic import synthetic_events

    tiny = replace(settings, r_max=min(settings.r_max or 2.0, 2.0), tol=max(settings.tol, 0.05),
                   time_limit_s=min(settings.time_limit_s, 2.0), min_events=1)
    if settings.covariance:
        from cm_bnb_ros.core.objective.smooth import warm_up as smooth_warm_up

        smooth_warm_up()
    cams = [CameraModel(40.0, 40.0, 15.5, 11.5, 32, 24)]
    if isinstance(camera, CameraModel):
        cams.append(camera)
    for k, cam in enumerate(cams):
        t, x, y, _p = synthetic_events(cam, (0.5, -0.3, 0.2), 120 if k == 0 else 400, 0.01,
                                       seed=1)
        job = WindowJob(index=-1, start_ns=0, end_ns=10_000_000, frame_id="", t=t,
                        x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=len(t))
        _solve(tiny if k == 0 else replace(tiny, max_iterations=min(settings.max_iterations, 2),
                                           time_limit_s=min(settings.time_limit_s, 0.2)),
               cam, job, (0.1, 0.1, 0.1))
