"""Locally optimal contrast maximisation: the CMGD and CMRW baselines of Sec. 4.2-4.3.

The paper's local baselines maximise, from a start point, an objective of the
*continuous* event image (bandwidth ``sigma = 1`` pixel):

* **CMGD** the contrast ``C(omega) = (1/P) sum_j (H_j - mu)^2`` (eq. 4);
* **CMRW** the reward of Stoffregen & Kleeman, Sec. 4.3:
  ``Rw(omega) = C(omega) + (1/P) sum_j (exp(-H_j) + exp(H_j))``.

``*1`` variants start at ``omega = 0``, ``*2`` variants at a given ``start`` (e.g. the
previous window's estimate).

The image is that of :func:`cm_bnb_ros.core.model.images.continuous_image`: the C1 cut Gaussian
(cut at 3 sigma; value and slope zero there, see :mod:`cm_bnb_ros.core.model.images`), so both
objectives are continuously differentiable in ``omega``. The paper ran Matlab's
conjugate gradient; here the ascent is :func:`cm_bnb_ros.core.objective.smooth.smooth_ascent`, a
trust-region Newton method on one fused numba evaluation (warp, splat, exact gradient and
Hessian) per trial point: a few evaluations per window instead of hundreds
(``bench/results/local.md``). Its maximum is a local maximum of the same objective.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros.core.checks import check_count, check_nonnegative, check_rate, check_seconds
from cm_bnb_ros.core.model.images import (DEFAULT_TRUNCATE, check_kernel, continuous_contrast,
                                          discrete_contrast)
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.result import SolveResult, Status
from cm_bnb_ros.errors import ConfigError, InputError

__all__ = [
    "continuous_contrast_and_grad", "reward_and_grad", "solve_local", "warm_up", "LocalConfig",
    "LOCAL_METHODS", "jackknife_covariance",
]

#: Local methods: ``"gd"`` maximises the contrast (CMGD), ``"rw"`` the reward (CMRW).
LOCAL_METHODS = ("gd", "rw")


def jackknife_covariance(grads: Any, hesses: Any) -> np.ndarray | None:
    """The covariance ``s^2 (-H)^-1`` from K event subsets' contrast gradients and Hessians
    at an estimate (the formulas: :func:`cm_bnb_ros.pipeline.solving.curvature_covariance`).

    Args:
        grads: (K, 3) gradients, K >= 2; hesses: (K, 3, 3) Hessians (any float dtype).

    Returns:
        float64 (3, 3) symmetric positive definite, (rad/s)^2; None where a term is not
        finite, ``-H`` is not positive definite or ``s^2`` is not positive and finite.

    Raises:
        InputError: shapes other than (K, 3) and (K, 3, 3) with K >= 2.
    """
    from cm_bnb_ros.core.objective._smooth_hessian import _jackknife_covariance

    g = np.ascontiguousarray(grads, np.float64)
    h = np.ascontiguousarray(hesses, np.float64)
    if g.ndim != 2 or g.shape[0] < 2 or g.shape[1] != 3 or h.shape != (g.shape[0], 3, 3):
        raise InputError(f"grads must be (K, 3) and hesses (K, 3, 3) with K >= 2; got shapes "
                         f"{g.shape}, {h.shape}")
    cov = np.empty((3, 3))
    return cov if _jackknife_covariance(g, h, cov) else None


def _check_problem(problem) -> Problem:
    if not isinstance(problem, Problem):
        raise InputError(f"problem must be a cm_bnb_ros.core.model.problem.Problem; got "
                         f"{type(problem).__name__}")
    return problem


def _check_kernel(sigma, truncate, error: type[Exception] = InputError) -> tuple[float, float]:
    """``(sigma, truncate)`` as floats (:func:`~cm_bnb_ros.core.model.images.check_kernel`, raising
    ``error``), the cut at 3 sigma: the local methods' kernel is the C1 cut Gaussian."""
    from cm_bnb_ros.core.objective.smooth import _SIGMA_MAX

    s, tr = check_kernel(sigma, truncate, error)
    if s > _SIGMA_MAX:
        raise error(f"sigma must be at most {_SIGMA_MAX:g} pixels (the smooth ascent's "
                    f"limit); got {sigma!r}")
    if tr != DEFAULT_TRUNCATE:
        raise error(f"truncate must be {DEFAULT_TRUNCATE:g} (the C1 cut Gaussian of the local "
                    f"methods is cut at 3 sigma); got {truncate!r}")
    return s, tr


@dataclass(frozen=True, kw_only=True)
class LocalConfig:
    """Settings of :func:`solve_local` (keyword arguments, checked here; numbers are stored
    as float / int). The front ends' settings are required; the kernel and ``gtol`` have
    defaults.

    Attributes:
        method: ``"gd"`` (maximise the contrast, CMGD) or ``"rw"`` (the reward, CMRW); see
            :data:`LOCAL_METHODS`.
        r_max: None, or (> 0, finite) the final omega is clipped radially onto the ball
            ``|omega| <= r_max``, rad/s (the search itself is unconstrained).
        max_iterations: objective evaluations on all events at most (>= 1).
        time_limit: seconds (> 0, may be inf); when it runs out the best point evaluated so
            far is returned with status ``"not_converged"``.
        xtol: converged when the Newton step (or the trust radius) is below this, rad/s
            (>= 0, finite); the estimate then lies within about xtol of the local maximum
            (the last Newton step's length). The pipeline's local methods
            (:func:`cm_bnb_ros.pipeline.solving.solve_problem`) use 1e-4 rad/s, the
            branch-and-bound's ascents 1e-6.
        sigma: kernel bandwidth, pixels (> 0, finite; at most 50).
        truncate: the kernel's cut, sigmas: 3 (the C1 cut Gaussian's).
        gtol: converged when the largest gradient component is below this (on the
            objective's own scale; >= 0, finite; 0: only the step test).

    Raises:
        ConfigError: the first bad value, ``key`` its field name (the shared checks:
            :mod:`cm_bnb_ros.core.checks`; a bad kernel has no key, its message names it).
    """

    method: str
    r_max: float | None
    max_iterations: int
    time_limit: float
    xtol: float
    sigma: float = 1.0
    truncate: float = DEFAULT_TRUNCATE
    gtol: float = 0.0

    def __post_init__(self) -> None:
        method = self.method
        if not isinstance(method, str) or method not in LOCAL_METHODS:
            raise ConfigError(f"must be one of {', '.join(LOCAL_METHODS)} (gd: contrast, rw: "
                              f"reward); got {method!r}", key="method")
        s, tr = _check_kernel(self.sigma, self.truncate, ConfigError)
        put = object.__setattr__
        put(self, "sigma", s)
        put(self, "truncate", tr)
        put(self, "max_iterations", check_count(self.max_iterations, "max_iterations"))
        for name in ("gtol", "xtol"):
            put(self, name, check_nonnegative(getattr(self, name), name))
        if self.r_max is not None:
            put(self, "r_max", check_rate(self.r_max, "r_max"))
        put(self, "time_limit", check_seconds(self.time_limit, "time_limit"))


# ----------------------------------------------------------------------------- public API
def continuous_contrast_and_grad(problem: Problem, omega: ArrayLike, sigma: float = 1.0,
                                 truncate: float = DEFAULT_TRUNCATE) -> tuple[float, np.ndarray]:
    """The continuous contrast (C1 cut Gaussian) and its exact gradient.

    Args:
        problem: the window.
        omega: (3,) rad/s.
        sigma, truncate: kernel bandwidth (pixels) and cut (sigmas; 3).

    Returns:
        ``(value, gradient)``: float and float64 (3,) (per rad/s).

    Raises:
        InputError: a bad problem, omega, sigma or truncate.
    """
    from cm_bnb_ros.core.objective.smooth import smooth_objective_and_grad

    problem = _check_problem(problem)
    s, _tr = _check_kernel(sigma, truncate)
    v, g = smooth_objective_and_grad(problem, omega, method="gd", sigma=s)
    return float(v), np.asarray(g, np.float64)


def reward_and_grad(problem: Problem, omega: ArrayLike, sigma: float = 1.0,
                    truncate: float = DEFAULT_TRUNCATE) -> tuple[float, np.ndarray]:
    """The reward ``Rw`` (C1 cut Gaussian) and its exact gradient.

    Same arguments, return shape and errors as :func:`continuous_contrast_and_grad`.
    The value overflows to ``inf`` if a pixel of ``H`` exceeds ~709.
    """
    from cm_bnb_ros.core.objective.smooth import smooth_objective_and_grad

    problem = _check_problem(problem)
    s, _tr = _check_kernel(sigma, truncate)
    v, g = smooth_objective_and_grad(problem, omega, method="rw", sigma=s)
    return float(v), np.asarray(g, np.float64)


def solve_local(problem: Problem, config: LocalConfig | None = None,
                start: ArrayLike | None = None, *,
                covariance_groups: int = 0, **settings) -> SolveResult:
    """Locally optimal CM (CMGD / CMRW of the paper) by the smooth Newton ascent.

    Args:
        problem: the window of events.
        config: a :class:`LocalConfig`; or leave it out and give its fields as keywords
            (``solve_local(p, method="rw", r_max=6.0, max_iterations=60,
            time_limit=math.inf, xtol=1e-6)``), not both.
        start: (3,) initial omega, rad/s; default zeros (CMGD1 / CMRW1; pass the previous
            window's estimate for CMGD2 / CMRW2).
        covariance_groups: ``K >= 2``: also return, at the final omega, the contrast's
            gradient and Hessian of each of K interleaved event subsets (what
            :func:`cm_bnb_ros.pipeline.solving.curvature_covariance` needs; computed by
            the ascent from its last evaluation's warp, see
            :func:`cm_bnb_ros.core.objective.smooth.smooth_ascent`'s ``groups``); 0: not (default).

    Returns:
        :class:`~cm_bnb_ros.core.result.SolveResult` with ``method`` ``"gd"``/``"rw"``,
        ``objective="continuous"``, ``contrast`` = the continuous contrast ``H_c`` (C1
        kernel) at the final omega (for ``rw`` too: the reward is in
        ``extra["objective_value"]``), ``upper_bound`` and ``gap`` NaN (nothing is
        certified), ``status`` ``"converged"`` or ``"not_converged"``, ``iterations``
        (accepted steps), ``bound_evaluations`` (objective evaluations on all events), and
        ``extra`` with ``start``, ``objective_value``, ``objective_name``
        (``"contrast"``/``"reward"``), ``start_objective_value``, ``gradient_norm``,
        ``contrast_discrete`` (the discrete contrast at omega), ``clipped``, ``sigma``,
        ``truncate``, ``hessian_evaluations``, ``presolve_evaluations`` and ``message``;
        with ``covariance_groups``, also ``group_gradients`` (K x 3) and ``group_hessians``
        (K x 3 x 3), nested lists of floats (exact), and ``group_warp_reused``.
        The objective never decreases from ``start``.

    Raises:
        ConfigError: a bad setting (:class:`LocalConfig`'s checks, keyed by the field).
        InputError: a non-finite start or a bad ``covariance_groups`` (an integer >= 2, or
            0).
        SolverError: the objective is not finite at ``start`` (the reward overflowing).
        TypeError: both ``config`` and keywords, or a ``config`` that is not a LocalConfig.
    """
    from cm_bnb_ros.core.objective.smooth import smooth_ascent

    if config is None:
        config = LocalConfig(**settings)
    elif settings:
        raise TypeError(f"solve_local: give a LocalConfig or keywords, not both ({sorted(settings)})")
    elif not isinstance(config, LocalConfig):
        raise TypeError(f"solve_local: config must be a LocalConfig; got {type(config).__name__}")
    from cm_bnb_ros.core.objective.smooth import _check_vec3

    problem = _check_problem(problem)
    w0 = None if start is None else _check_vec3("start", start)
    r = smooth_ascent(problem, w0, method=config.method, sigma=config.sigma,
                      max_evaluations=config.max_iterations, gtol=config.gtol, xtol=config.xtol,
                      time_limit=config.time_limit, r_max=config.r_max,
                      groups=covariance_groups)
    omega = np.asarray(r["omega"], np.float64)
    value = float(r["value"])
    contrast = value if config.method == "gd" else continuous_contrast(problem, omega, config.sigma)
    start_value = r.get("start_value")
    groups = {}
    if r["group_gradients"] is not None:
        groups = {"group_gradients": r["group_gradients"].tolist(),
                  "group_hessians": r["group_hessians"].tolist(),
                  "group_warp_reused": bool(r["group_warp_reused"])}
    return SolveResult(
        omega=omega, contrast=float(contrast), upper_bound=math.nan, gap=math.nan,
        status=Status.CONVERGED if r["converged"] else Status.NOT_CONVERGED,
        iterations=int(r["iterations"]), bound_evaluations=int(r["evaluations"]),
        n_events=problem.n_events, n_total=problem.n_total, seconds=float(r["seconds"]),
        method=config.method, objective="continuous",
        extra={"start": (np.zeros(3) if w0 is None else w0).tolist(),
               "objective_value": value,
               "objective_name": "contrast" if config.method == "gd" else "reward",
               "start_objective_value": None if start_value is None else float(start_value),
               "gradient_norm": float(r["gradient_norm"]),
               "contrast_discrete": float(discrete_contrast(problem, omega)),
               "clipped": bool(r["clipped"]), "sigma": config.sigma,
               "truncate": config.truncate,
               "hessian_evaluations": int(r["hessian_evaluations"]),
               "presolve_evaluations": int(r["presolve_evaluations"]),
               "message": str(r["message"]), **groups},
    )


def warm_up() -> None:
    """Compile / load the local path's numba kernels on a tiny problem."""
    from cm_bnb_ros.core.objective.smooth import warm_up as smooth_warm_up

    smooth_warm_up()
