"""Locally optimal contrast maximisation: the CMGD and CMRW baselines of Sec. 4.2-4.3.

The paper's local baselines run a conjugate-gradient solver (Matlab's ``fmincon``) on a
*continuous* event image with a Gaussian kernel of bandwidth ``sigma = 1`` pixel:

* **CMGD** maximises the contrast ``C(omega) = (1/P) sum_j (H_j - mu)^2`` (eq. 4);
* **CMRW** maximises the reward of Stoffregen & Kleeman, Sec. 4.3:
  ``Rw(omega) = C(omega) + (1/P) sum_j (exp(-H_j) + exp(H_j))``.

``*1`` variants start at ``omega = 0``, ``*2`` variants at a given ``start`` (e.g. the
previous window's estimate). Here the optimiser is SciPy's nonlinear conjugate gradient
(``scipy.optimize.minimize(method="CG", jac=True)``) on the negated objective, fed by an
exact analytic gradient computed by a numba kernel, with a steepest-ascent probe that
restarts CG when its line search gives up on the truncation jumps (see
:func:`solve_local`).

Image and kernel
----------------
``H_j = sum_i g(x_j - u'_i(omega))`` over the pixel centres ``x_j`` of the
``width x height`` grid, with the normalised Gaussian
``g(d) = exp(-|d|^2 / (2 sigma^2)) / (2 pi sigma^2)`` truncated at ``|d| <= truncate * sigma``
- exactly the image of :func:`cm_bnb_ros.core.images.continuous_image` (events warped
behind the camera count nowhere). ``u'_i = pi(K exp([omega t_i]x) b_i)`` is the warp of
:mod:`cm_bnb_ros.core.warp` (same sign convention).

Gradient
--------
The exact gradient of both objectives (the derivation is in the docstring of the private
kernel module :mod:`cm_bnb_ros.core._local_kernels`) comes from one numba pass that splats
``H`` and one that gathers each event's pixel weights and chains them through the warp.

**Truncation.** The truncated kernel jumps from ``g(truncate sigma)`` to 0 at the support
radius, so ``C`` is piecewise smooth with small discontinuities (of relative size
``exp(-truncate^2 / 2)``, 1.1 % of the peak for ``truncate = 3``) where a pixel centre
crosses a support circle. The gradient returned is that of the smooth pieces - it ignores
the jumps, as is standard for truncated kernels. Finite differences agree with it except
when a step happens to cross a jump (rare for small steps, never for a large ``truncate``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from cm_bnb_ros.core._local_kernels import _objective_grad_kernel
from cm_bnb_ros.core.images import DEFAULT_TRUNCATE, discrete_contrast
from cm_bnb_ros.core.problem import Problem
from cm_bnb_ros.core.result import SolveResult, Status
from cm_bnb_ros.errors import InputError, SolverError

__all__ = [
    "continuous_contrast_and_grad", "reward_and_grad", "solve_local", "warm_up", "LocalConfig",
    "LOCAL_METHODS",
]

#: Local methods: ``"gd"`` maximises the contrast (CMGD), ``"rw"`` the reward (CMRW).
LOCAL_METHODS = ("gd", "rw")


class _OutOfTime(Exception):
    """Raised inside the objective when ``time_limit`` has run out (never escapes)."""


# ----------------------------------------------------------------------------- helpers
def _check_problem(problem) -> Problem:
    if not isinstance(problem, Problem):
        raise InputError(f"problem must be a cm_bnb_ros.core.problem.Problem; got {type(problem).__name__}")
    return problem


def _check_kernel(sigma, truncate) -> tuple[float, float]:
    try:
        s = float(sigma)
        tr = float(truncate)
    except (TypeError, ValueError):
        raise InputError(
            f"sigma and truncate must be numbers (sigma={sigma!r}, truncate={truncate!r})") from None
    if not (math.isfinite(s) and s > 0):
        raise InputError(f"sigma must be a positive finite bandwidth in pixels; got {sigma!r}")
    if not (math.isfinite(tr) and tr > 0):
        raise InputError(f"truncate must be a positive finite number of sigmas; got {truncate!r}")
    return s, tr


def _check_vec3(name: str, value) -> np.ndarray:
    try:
        w = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 3 finite numbers (rad/s); got {value!r}") from None
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise InputError(f"{name} must be 3 finite numbers (rad/s); got {value!r}")
    return w


def _evaluate(problem: Problem, w: np.ndarray, sigma: float, truncate: float, reward: bool,
              img: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    cam = problem.camera
    if img is None:
        img = np.empty((cam.height, cam.width), np.float64)
    grad = np.zeros(3, np.float64)
    value = _objective_grad_kernel(problem.bearings, problem.t, float(w[0]), float(w[1]), float(w[2]),
                                   cam.fx, cam.fy, cam.cx, cam.cy, sigma, truncate * sigma,
                                   reward, img, grad)
    return float(value), grad


def _omega_scale(problem: Problem, sigma: float) -> float:
    """Angular-velocity change (rad/s) that moves the latest event by about one sigma."""
    cam = problem.camera
    t_max = float(problem.t.max()) if problem.n_events else 0.0
    if not (t_max > 0):
        return 1.0
    return sigma / (max(cam.fx, cam.fy) * t_max)


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class LocalConfig:
    """Settings of :func:`solve_local` (checked here; numbers are stored as float / int).

    Attributes:
        method: ``"gd"`` (maximise the contrast, CMGD) or ``"rw"`` (the reward, CMRW); see
            :data:`LOCAL_METHODS`.
        sigma: Gaussian bandwidth, pixels (> 0, finite).
        truncate: kernel support radius, sigmas (> 0, finite).
        r_max: if given (> 0, finite), the final omega is clipped radially onto the ball
            ``|omega| <= r_max``, rad/s (the search itself is unconstrained).
        time_limit: seconds (> 0); when it runs out the best point evaluated so far is
            returned with status ``"not_converged"``.
        max_iterations: CG iterations plus probes at most, over all restarts (>= 1).
        gtol: stop when the largest gradient component is below this (SciPy's ``gtol``, on
            the objective's own scale; >= 0, finite).
        probe_up, probe_down: after a failed CG line search, probe along the steepest
            ascent at lengths ``h * 2**k`` for ``k = probe_up, ..., -probe_down`` (integers
            >= 0; ``h`` moves the latest event by about one sigma, see :func:`solve_local`).

    Raises:
        InputError: a bad value of any of them (the messages name the setting).
    """

    method: str = "gd"
    sigma: float = 1.0
    truncate: float = DEFAULT_TRUNCATE
    r_max: float | None = None
    time_limit: float = math.inf
    max_iterations: int = 200
    gtol: float = 1e-6
    probe_up: int = 2
    probe_down: int = 12

    def __post_init__(self) -> None:
        method = self.method
        if not isinstance(method, str) or method not in LOCAL_METHODS:
            raise InputError(f"method must be one of {', '.join(LOCAL_METHODS)} (gd: contrast, "
                             f"rw: reward); got {method!r}")
        s, tr = _check_kernel(self.sigma, self.truncate)
        max_iterations = self.max_iterations
        try:
            bad_it = (isinstance(max_iterations, bool) or int(max_iterations) != max_iterations
                      or max_iterations < 1)
        except (TypeError, ValueError, OverflowError):
            bad_it = True
        if bad_it:
            raise InputError(f"max_iterations must be a positive integer; got {max_iterations!r}")
        gtol = self.gtol
        try:
            gt = float(gtol)
        except (TypeError, ValueError):
            raise InputError(f"gtol must be a non-negative number; got {gtol!r}") from None
        if not (math.isfinite(gt) and gt >= 0):
            raise InputError(f"gtol must be a non-negative finite number; got {gtol!r}")
        r_max = self.r_max
        if r_max is not None:
            try:
                rm = float(r_max)
            except (TypeError, ValueError):
                raise InputError(f"r_max must be a positive number (rad/s); got {r_max!r}") from None
            if not (math.isfinite(rm) and rm > 0):
                raise InputError(f"r_max must be a positive finite radius (rad/s); got {r_max!r}")
            object.__setattr__(self, "r_max", rm)
        if not (self.time_limit > 0):
            raise InputError(f"time_limit must be > 0 seconds; got {self.time_limit!r}")
        for name in ("probe_up", "probe_down"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InputError(f"{name} must be an integer >= 0; got {v!r}")
            object.__setattr__(self, name, int(v))
        object.__setattr__(self, "sigma", s)
        object.__setattr__(self, "truncate", tr)
        object.__setattr__(self, "max_iterations", int(max_iterations))
        object.__setattr__(self, "gtol", gt)
        object.__setattr__(self, "time_limit", float(self.time_limit))


# ----------------------------------------------------------------------------- public API
def continuous_contrast_and_grad(problem: Problem, omega, sigma: float = 1.0,
                                 truncate: float = DEFAULT_TRUNCATE) -> tuple[float, np.ndarray]:
    """Continuous contrast ``C(omega)`` and its analytic gradient.

    Args:
        problem: the window of events.
        omega: (3,) angular velocity, rad/s, camera optical frame.
        sigma: Gaussian bandwidth, pixels (> 0).
        truncate: kernel support radius in sigmas (> 0).

    Returns:
        ``(C, dC/domega)``: float and float64 (3,). ``C`` equals
        :func:`cm_bnb_ros.core.images.continuous_contrast` (to rounding); the gradient
        ignores the truncation jumps (see the module docstring).

    Raises:
        InputError: non-finite ``omega``, ``sigma <= 0`` or ``truncate <= 0``.
    """
    problem = _check_problem(problem)
    s, tr = _check_kernel(sigma, truncate)
    return _evaluate(problem, _check_vec3("omega", omega), s, tr, False)


def reward_and_grad(problem: Problem, omega, sigma: float = 1.0,
                    truncate: float = DEFAULT_TRUNCATE) -> tuple[float, np.ndarray]:
    """Reward ``Rw(omega) = C(omega) + (1/P) sum_j (exp(-H_j) + exp(H_j))`` (Sec. 4.3) and
    its analytic gradient; the sum runs over all ``P`` pixels (empty ones add 2 each).

    Same arguments, return shape and errors as :func:`continuous_contrast_and_grad`.
    The value overflows to ``inf`` if a pixel of ``H`` exceeds ~709.
    """
    problem = _check_problem(problem)
    s, tr = _check_kernel(sigma, truncate)
    return _evaluate(problem, _check_vec3("omega", omega), s, tr, True)


def solve_local(problem: Problem, config: LocalConfig | None = None, start=None,
                **settings) -> SolveResult:
    """Locally optimal CM by nonlinear conjugate gradient (CMGD / CMRW of the paper).

    Maximises the continuous contrast (``config.method="gd"``) or the reward (``"rw"``)
    with ``scipy.optimize.minimize(method="CG", jac=True)`` on the negated objective, from
    ``start`` (default ``omega = 0``: CMGD1 / CMRW1; pass the previous window's estimate
    for CMGD2 / CMRW2).

    Args:
        problem: the window of events.
        config: the :class:`LocalConfig`; None: ``LocalConfig(**settings)``.
        start: (3,) initial omega, rad/s; default zeros.
        settings: only without ``config``: :class:`LocalConfig` fields by keyword
            (``solve_local(p, method="rw", r_max=4.0)``).

    With ``r_max``, the reported values (omega, contrast, objective_value, gradient_norm)
    are those at the clipped point, ``extra["clipped"]`` is True, and ``status`` still
    describes the unconstrained CG run.

    Line searches and convergence: the truncated kernel makes the objective jump slightly
    wherever a pixel centre crosses a support circle (see the module docstring), which
    often makes SciPy's Wolfe line search give up ("precision loss") well before a
    maximum. When that happens, the solver probes along the steepest ascent at lengths
    ``h * 2**k`` (``k = probe_up, ..., -probe_down``, by default ``2, 1, ..., -12``;
    ``h = sigma / (max(fx, fy) * max(t))`` is the omega change that moves the latest event
    by about one sigma), takes the first probe that increases the objective, and restarts
    CG there (each probe counts as an iteration). ``status`` is ``"converged"`` when SciPy
    reports success (the ``gtol`` test) or when no probe increases the objective (a
    numerical local maximum), and ``"not_converged"`` when ``max_iterations`` runs out
    first. The objective never decreases from ``start``.

    Returns:
        :class:`~cm_bnb_ros.core.result.SolveResult` with ``method`` ``"gd"``/``"rw"``,
        ``objective="continuous"``, ``contrast`` = the DISCRETE contrast at the final omega
        (comparable with BnB), ``upper_bound`` and ``gap`` NaN, ``status``
        ``"converged"`` or ``"not_converged"``, ``iterations`` (CG iterations plus
        probes), ``bound_evaluations`` (objective-and-gradient evaluations, the start's
        and the line searches' included), and ``extra`` with
        ``start``, ``objective_value`` (the continuous objective at the final omega),
        ``objective_name`` (``"contrast"``/``"reward"``), ``start_objective_value``,
        ``gradient_norm``, ``start_gradient_norm``, ``clipped``, ``sigma``,
        ``truncate``, ``probes`` (restarts after failed line searches) and ``message``.

    Raises:
        InputError: a bad setting (see :class:`LocalConfig`), a non-finite start, or a
            problem that is not a :class:`~cm_bnb_ros.core.problem.Problem`.
        TypeError: ``config`` is not a :class:`LocalConfig`, or both it and ``settings``
            are given.
        SolverError: the objective is not finite at ``start`` (the reward overflowing).
    """
    from scipy.optimize import minimize

    t_start = time.perf_counter()
    if config is None:
        config = LocalConfig(**settings)
    elif not isinstance(config, LocalConfig):
        raise TypeError(f"solve_local: config must be a LocalConfig (or give its fields by "
                        f"keyword, e.g. method='gd'); got {config!r}")
    elif settings:
        raise TypeError(f"solve_local: give a LocalConfig or keyword settings, not both "
                        f"(got {', '.join(sorted(settings))})")
    problem = _check_problem(problem)
    method = config.method
    s, tr = config.sigma, config.truncate
    max_iterations = config.max_iterations
    gt = config.gtol
    r_max = rm = config.r_max
    time_limit = config.time_limit
    probe_up, probe_down = config.probe_up, config.probe_down
    w0 = np.zeros(3) if start is None else _check_vec3("start", start)
    reward = method == "rw"
    cam = problem.camera
    img = np.empty((cam.height, cam.width), np.float64)
    n_eval = 0
    deadline = time.perf_counter() + float(time_limit)
    seen: list = [math.inf, None, None]  # best (f, w, g) evaluated, for a timed-out run

    def fun(w):
        nonlocal n_eval
        if n_eval > 0 and time.perf_counter() > deadline:
            raise _OutOfTime
        n_eval += 1
        v, g = _evaluate(problem, w, s, tr, reward, img)
        if not math.isfinite(v):  # reward overflow: make the point unattractive
            return math.inf, np.zeros(3)
        if -v < seen[0]:
            seen[:] = [-v, np.array(w, np.float64), -np.asarray(g, np.float64)]
        return -v, -g

    f0, g0 = fun(w0)
    if not (math.isfinite(f0) and np.all(np.isfinite(g0))):
        raise SolverError(
            f"the {'reward' if reward else 'contrast'} is not finite at the start omega={w0.tolist()} "
            "(the reward's exp(H) overflows for pixels with H > ~709); use method='gd', a larger "
            "sigma, or fewer events")
    g0norm = float(np.linalg.norm(g0))
    h = _omega_scale(problem, s)
    w, f, g = w0.copy(), float(f0), np.asarray(g0, np.float64)
    iterations = 0
    probes = 0
    message = ""
    status = Status.NOT_CONVERGED
    while True:
        remaining = int(max_iterations) - iterations
        if remaining <= 0:
            message = f"iteration limit ({int(max_iterations)}) reached"
            break
        try:
            res = minimize(fun, w.copy(), jac=True, method="CG",
                           options={"maxiter": remaining, "gtol": gt})
        except _OutOfTime:
            if seen[0] < f:
                f, w, g = float(seen[0]), seen[1], seen[2]
            message = f"time limit ({time_limit:g} s) reached"
            break
        iterations += int(res.nit)
        message = str(res.message)
        x = np.asarray(res.x, np.float64)
        if math.isfinite(float(res.fun)) and np.all(np.isfinite(x)) and float(res.fun) <= f:
            w, f, g = x.copy(), float(res.fun), np.asarray(res.jac, np.float64)
        if res.success:
            status = Status.CONVERGED
            break
        if int(res.status) != 2:  # iteration limit, or NaN (cannot happen with finite values)
            break
        # Line-search failure: probe along the steepest ascent at decreasing lengths and
        # restart CG from the first point that improves the objective at all.
        if iterations >= int(max_iterations):
            message = f"iteration limit ({int(max_iterations)}) reached"
            break
        gn = float(np.linalg.norm(g))
        improved = False
        timed_out = False
        if gn > 0 and math.isfinite(gn):
            d = -g / gn
            for k in range(probe_up, -probe_down - 1, -1):
                wt = w + (h * 2.0 ** k) * d
                try:
                    ft, gt_ = fun(wt)
                except _OutOfTime:
                    timed_out = True
                    break
                if math.isfinite(ft) and ft < f:
                    w, f, g = wt, float(ft), np.asarray(gt_, np.float64)
                    improved = True
                    break
        if timed_out:
            message = f"time limit ({time_limit:g} s) reached"
            break
        if not improved:
            status = Status.CONVERGED
            message = (f"no ascent along the gradient at any step from {h * 2.0 ** probe_up:.3g} "
                       f"down to {h * 2.0 ** -probe_down:.3g} rad/s (a numerical local maximum)")
            break
        iterations += 1
        probes += 1
    value = -f
    grad = -g
    clipped = False
    if r_max is not None:
        nrm = float(np.linalg.norm(w))
        if nrm > rm:
            w = w * (rm / nrm)
            clipped = True
            value, grad = _evaluate(problem, w, s, tr, reward, img)
            n_eval += 1
    contrast = discrete_contrast(problem, w)
    return SolveResult(
        omega=w, contrast=float(contrast), upper_bound=float("nan"), gap=float("nan"),
        status=status, iterations=int(iterations), bound_evaluations=int(n_eval),
        n_events=problem.n_events, n_total=problem.n_total,
        seconds=time.perf_counter() - t_start, method=method, objective="continuous",
        extra={
            "start": [float(v) for v in w0],
            "objective_value": float(value),
            "start_objective_value": float(-f0),
            "gradient_norm": float(np.linalg.norm(grad)),
            "start_gradient_norm": g0norm,
            "objective_name": "reward" if reward else "contrast",
            "clipped": clipped,
            "sigma": s,
            "truncate": tr,
            "probes": probes,
            "message": message,
        },
    )


def warm_up() -> None:
    """Compile (or load from the on-disk cache) the kernel on a tiny problem."""
    from cm_bnb_ros.core.camera import CameraModel

    cam = CameraModel(10.0, 10.0, 4.5, 4.5, 10, 10)
    b = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    p = Problem(camera=cam, bearings=b, t=np.array([0.0, 0.01]), n_total=2)
    _evaluate(p, np.array([0.1, 0.2, 0.3]), 1.0, DEFAULT_TRUNCATE, False)
