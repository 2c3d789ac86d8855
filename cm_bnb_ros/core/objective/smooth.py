"""The smooth objective H_c with the C1 cut Gaussian, and its fast local ascent.

Kernel (issue 10, item 1): with ``q = d^2 / sigma^2``,

    g(d) = [exp(-q/2) - e^(-9/2) (1 + (9 - q)/2)] / (pi sigma^2 (2 - 31.25 e^(-9/2)))

for ``d <= 3 sigma`` and 0 beyond: unit mass over the plane, and value and slope both zero
at the cut, so the image, the contrast and the reward are continuously differentiable in
``omega`` (no jumps where a pixel centre crosses a support circle, unlike the truncated
Gaussian that the continuous image used up to commit 046c6b5). It is the kernel of
:func:`cm_bnb_ros.core.model.images.continuous_image`, and :func:`cm_bnb_ros.core.local.solve_local`
(CMGD / CMRW) runs :func:`smooth_ascent`.

Image ``H_j = sum_i g(x_j - u'_i(omega))`` over all ``P = width * height`` pixel centres
``x_j`` (integer coordinates), with ``u'_i = pi(K exp([omega t_i]x) b_i)`` the warp of
:mod:`cm_bnb_ros.core.model.warp` (``t_i`` as the :class:`~cm_bnb_ros.core.model.problem.Problem` holds
them, i.e. relative to its reference time). Events warped behind the camera, and events
whose support misses the image, count nowhere; an event near the border adds only the part
of its kernel that falls on pixel centres of the image.

Objectives (``method``): ``"gd"`` the contrast ``C = (1/P) sum_j (H_j - mu)^2`` (the
variance over all pixels, as :func:`cm_bnb_ros.core.model.images.image_contrast`), ``"rw"`` the
reward ``Rw = C + (1/P) sum_j (exp(-H_j) + exp(H_j))`` (CMRW, Stoffregen & Kleeman).

Derivatives: the gradient is exact (the rotation's derivative through ``J_r`` as
derived in :mod:`._smooth_kernels`; ``grad_u g = (exp(-q/2) - e^-4.5) (x_j - u) /
(sigma^2 Z)``). The Hessian used for Newton steps is exact except for the warp-curvature
term ``sum_i a_i . d^2 u'_i / domega^2`` (``a_i = sum_j W_j grad_u g``), which is of relative
size ``~ sigma / f`` (0.5 % for a DAVIS240C); it only shapes the steps, the optimum is
defined by the exact gradient.

Cost: one fused numba call per evaluation (warp + splat + gather); three exponentials per
event (separable kernel, see :mod:`._smooth_kernels`), float64 accumulation.

:func:`smooth_ascent` maximises the objective from a start omega by a trust-region
Newton method (saddle-free: the Hessian's eigenvalues are taken in absolute value) with one
fused evaluation per trial point, chord steps (no new Hessian) close to the optimum and,
from a cold start, a presolve on a subsample of the events (the run itself is in
:mod:`._newton`, the Hessian-mode kernels in :mod:`._smooth_hessian`).
test/core/test_smooth.py holds a plain numpy reference of the image and objectives.

:func:`smooth_group_terms` gives the contrast, gradient and Hessian of each of K
interleaved subsets of the events (the inputs of
:func:`cm_bnb_ros.pipeline.solving.curvature_covariance`); ``smooth_ascent(groups=K)``
returns them at its end point, from the warp of its last evaluation when that was there.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from cm_bnb_ros.core.objective import _smooth_hessian as _h
from cm_bnb_ros.core.objective import _smooth_kernels as _k
from cm_bnb_ros.core.objective._newton import _Run
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = [
    "SMOOTH_METHODS", "cut_gaussian", "smooth_image", "smooth_objective",
    "smooth_objective_and_grad", "smooth_objective_grad_hess", "smooth_group_terms",
    "omega_scale", "smooth_ascent", "warm_up",
]

#: ``"gd"``: the contrast (CMGD); ``"rw"``: the reward (CMRW).
SMOOTH_METHODS = ("gd", "rw")
_E45 = math.exp(-4.5)
_SIGMA_MAX = 50.0
#: chord steps within ``_LAST_STEP sqrt(xtol h)`` rad/s of the latest Hessian (smooth_ascent's
#: ``hessian_reuse``: why)
_LAST_STEP = 10.0


# ----------------------------------------------------------------------------- checks
def _check_problem(problem: Any) -> Problem:
    if not isinstance(problem, Problem):
        raise InputError(f"problem must be a cm_bnb_ros.core.model.problem.Problem; got "
                         f"{type(problem).__name__}")
    return problem


def _check_sigma(sigma: Any) -> float:
    try:
        s = float(sigma)
    except (TypeError, ValueError):
        raise InputError(f"sigma must be a number of pixels; got {sigma!r}") from None
    if isinstance(sigma, bool) or not (math.isfinite(s) and 0 < s <= _SIGMA_MAX):
        raise InputError(f"sigma must be a kernel bandwidth in (0, {_SIGMA_MAX:g}] pixels; got {sigma!r}")
    return s


def _check_method(method: Any) -> bool:
    if not isinstance(method, str) or method not in SMOOTH_METHODS:
        raise InputError(f"method must be one of {', '.join(SMOOTH_METHODS)} (gd: contrast, "
                         f"rw: reward); got {method!r}")
    return method == "rw"


def _workspace(problem: Any, sigma: Any, method: Any, shared: bool = False) -> _Workspace:
    """A validated evaluator (``value``, ``value_grad``, ``full``) of the objective."""
    return _Workspace(_check_problem(problem), _check_sigma(sigma), _check_method(method),
                      shared=shared)


def _check_vec3(name: str, value: Any) -> np.ndarray:
    try:
        w = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 3 finite numbers (rad/s); got {value!r}") from None
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise InputError(f"{name} must be 3 finite numbers (rad/s); got {value!r}")
    return w


def _check_positive(name: str, value: Any, *, allow_zero: bool = False, allow_inf: bool = False,
                    unit: str = "") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number{unit}; got {value!r}") from None
    ok = (v >= 0 if allow_zero else v > 0) and (math.isfinite(v) or (allow_inf and v == math.inf))
    if isinstance(value, bool) or not ok:
        what = "non-negative" if allow_zero else "positive"
        raise InputError(f"{name} must be a {what}{'' if allow_inf else ' finite'} number{unit}; "
                         f"got {value!r}")
    return v


# ----------------------------------------------------------------------------- evaluation
_SCRATCH = threading.local()


def _scratch(height: int, width: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """This thread's reusable scratch (img, gimg, ev[:n], ok[:n]); it grows to the largest
    window seen (fresh arrays cost page faults: ~0.5 ms per 15k-event evaluation). ``gimg``
    starts as zeros: the Hessian kernels keep it so between evaluations (_smooth_hessian)."""
    have = getattr(_SCRATCH, "arrays", None)
    if have is None or have[0].shape != (height, width) or have[2].shape[0] < n:
        m = max(n, 0 if have is None or have[0].shape != (height, width) else have[2].shape[0])
        have = (np.empty((height, width)), np.zeros((3, height, width)), np.empty((m, _k._NEV)),
                np.empty(m, np.bool_))
        _SCRATCH.arrays = have
    return have[0], have[1], have[2][:n], have[3][:n]


class _Workspace:
    """Scratch arrays and kernel arguments of one problem (reused across evaluations).

    ``shared=True`` takes this thread's scratch (:func:`_scratch`): only one such workspace
    may be in use at a time, and nothing of it may be handed to a caller.
    """

    def __init__(self, problem: Problem, sigma: float, reward: bool, hessian: bool = True,
                 shared: bool = False) -> None:
        cam = problem.camera
        n = problem.n_events
        self.b = np.ascontiguousarray(problem.bearings, np.float64)
        self.t = np.ascontiguousarray(problem.t, np.float64)
        self.args = (cam.fx, cam.fy, cam.cx, cam.cy, sigma, reward)
        if shared:
            self.img, self.gimg, self.ev, self.ok = _scratch(cam.height, cam.width, n)
        else:
            self.img = np.empty((cam.height, cam.width), np.float64)
            # zeros: the Hessian kernels keep it so between evaluations (_smooth_hessian)
            self.gimg = np.zeros((3, cam.height, cam.width), np.float64) if hessian else None
            self.ev = np.empty((n, _k._NEV), np.float64)
            self.ok = np.empty(n, np.bool_)
        self.grad = np.zeros(3, np.float64)
        self.hess = np.zeros((3, 3), np.float64)
        self.evaluations = 0
        #: omega (3,) of the latest evaluation: ``ev`` and ``ok`` hold its warp
        self.at: np.ndarray | None = None

    def value(self, w: np.ndarray) -> float:
        self.evaluations += 1
        self.at = np.array(w, np.float64)
        return float(_k._value(self.b, self.t, float(w[0]), float(w[1]), float(w[2]),
                               *self.args, self.img, self.ev, self.ok))

    def value_grad(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        self.evaluations += 1
        self.at = np.array(w, np.float64)
        v = _k._value_grad(self.b, self.t, float(w[0]), float(w[1]), float(w[2]),
                           *self.args, self.img, self.ev, self.ok, self.grad)
        return float(v), self.grad.copy()

    def full(self, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        self.evaluations += 1
        self.at = np.array(w, np.float64)
        v = _h._value_grad_hess(self.b, self.t, float(w[0]), float(w[1]), float(w[2]),
                                *self.args, self.img, self.gimg, self.ev, self.ok, self.grad,
                                self.hess)
        return float(v), self.grad.copy(), self.hess.copy()

    def groups(self, w: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """The contrast (whatever this workspace's objective), its gradient and Hessian of
        each interleaved subset ``j::k`` of the events at ``w``: float64 (k,), (k, 3),
        (k, 3, 3), and whether the latest evaluation's warp was reused (it was at ``w``).
        Counts as no evaluation; the scratch's warp stays that of ``w``."""
        warped = self.at is not None and bool(np.array_equal(self.at, w))
        values, grads, hesses = np.zeros(k), np.zeros((k, 3)), np.zeros((k, 3, 3))
        _h._group_grad_hess(self.b, self.t, int(k), float(w[0]), float(w[1]), float(w[2]),
                            *self.args[:5], self.img, self.gimg, self.ev, self.ok, warped,
                            values, grads, hesses)
        self.at = np.array(w, np.float64)
        return values, grads, hesses, warped


def cut_gaussian(d: Any, sigma: float = 1.0) -> np.ndarray:
    """The C1 cut Gaussian ``g(d)`` (see the module docstring) at distances ``d``: the
    kernel of :func:`cm_bnb_ros.core.model.images.cut_gaussian` with its cut at 3 sigma.

    Args:
        d: array-like of distances, pixels (any shape; the sign is ignored).
        sigma: bandwidth, pixels, in (0, 50].

    Returns:
        float64 array of d's shape, 1/pixel^2 (0 where ``|d| >= 3 sigma``).
    """
    from cm_bnb_ros.core.model.images import cut_gaussian as _images_cut_gaussian

    return _images_cut_gaussian(np.abs(np.asarray(d, np.float64)), _check_sigma(sigma), 3.0)


def smooth_image(problem: Problem, omega: Any, sigma: float = 1.0) -> np.ndarray:
    """The image ``H(.; omega)`` of the C1 cut Gaussian: float64 (height, width).

    Raises:
        InputError: not a Problem, a non-finite omega (rad/s) or a bad sigma.
    """
    problem = _check_problem(problem)
    w = _check_vec3("omega", omega)
    ws = _Workspace(problem, _check_sigma(sigma), False, hessian=False)
    _k._splat(ws.b, ws.t, w[0], w[1], w[2], *ws.args[:5], ws.img, ws.ev, ws.ok)
    return ws.img


def smooth_objective(problem: Problem, omega: Any, *, method: str = "gd", sigma: float = 1.0
                     ) -> float:
    """The contrast (``method="gd"``) or the reward (``"rw"``) of the C1 image at ``omega``
    ((3,) rad/s; kernel ``sigma`` pixels).

    Raises:
        InputError: not a Problem, an unknown method, a non-finite omega or a bad sigma.
    """
    return _workspace(problem, sigma, method).value(_check_vec3("omega", omega))


def smooth_objective_and_grad(problem: Problem, omega: Any, *, method: str = "gd",
                              sigma: float = 1.0) -> tuple[float, np.ndarray]:
    """Objective and its exact gradient at ``omega`` ((3,) rad/s): ``(float, float64
    (3,))``, the gradient per rad/s.

    Same arguments and errors as :func:`smooth_objective`.
    """
    return _workspace(problem, sigma, method).value_grad(_check_vec3("omega", omega))


def smooth_objective_grad_hess(problem: Problem, omega: Any, *, method: str = "gd", sigma: float = 1.0
                               ) -> tuple[float, np.ndarray, np.ndarray]:
    """Objective, exact gradient float64 (3,) (per rad/s) and the Newton Hessian float64
    (3, 3) (per (rad/s)^2; exact but for the warp-curvature term, see the module docstring)
    at ``omega`` ((3,) rad/s). Same arguments and errors as
    :func:`smooth_objective`."""
    return _workspace(problem, sigma, method).full(_check_vec3("omega", omega))


def _check_groups(groups: Any, allow_zero: bool = False) -> int:
    if (isinstance(groups, bool) or not isinstance(groups, (int, np.integer))
            or not (groups >= 2 or (allow_zero and groups == 0))):
        raise InputError(f"groups must be an integer >= 2{' (0: none)' if allow_zero else ''}; "
                         f"got {groups!r}")
    return int(groups)


def smooth_group_terms(problem: Problem, omega: Any, groups: int = 2, *, sigma: float = 1.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The contrast (``"gd"``, exact kernel), its exact gradient and its Newton Hessian of
    each of ``K = groups`` interleaved subsets of the events (subset ``k``: events
    ``k, k + K, ...``, the contrast of that subset's own image), at ``omega``; the same
    numbers as :func:`smooth_objective_grad_hess` of each subset as a problem of its own,
    in one call without copying the events.

    Returns:
        ``(values, gradients, hessians)``: float64 (K,), (K, 3) and (K, 3, 3).

    Raises:
        InputError: not a Problem, a non-finite omega, a bad sigma, or ``groups`` not an
            integer >= 2.
    """
    problem = _check_problem(problem)
    w = _check_vec3("omega", omega)
    k = _check_groups(groups)
    return _Workspace(problem, _check_sigma(sigma), False, shared=True).groups(w, k)[:3]


# ----------------------------------------------------------------------------- optimiser
def omega_scale(problem: Problem, sigma: float) -> float:
    """Angular-velocity change (rad/s) that moves the event farthest in time by ~sigma."""
    cam = problem.camera
    t_max = float(np.max(np.abs(problem.t))) if problem.n_events else 0.0
    if not (t_max > 0):
        return 1.0
    return sigma / (max(cam.fx, cam.fy) * t_max)


def _subsample(problem: Problem, m: int) -> Problem:
    """Every k-th event (k = N // m), so the subsample keeps the events' time spread."""
    k = max(1, problem.n_events // m)
    return Problem(camera=problem.camera, bearings=np.ascontiguousarray(problem.bearings[::k]),
                   t=np.ascontiguousarray(problem.t[::k]), n_total=problem.n_total,
                   t_offset=problem.t_offset)


def smooth_ascent(problem: Problem, start: Any = None, *, method: str = "gd", sigma: float = 1.0,
                  max_evaluations: int = 60, gtol: float = 0.0, xtol: float = 1e-6,
                  time_limit: float = math.inf, r_max: float | None = None,
                  initial_radius: float | None = None, hessian_reuse: float = 0.02,
                  presolve_events: int | None = None, groups: int = 0) -> dict:
    """Maximise the C1 objective locally from ``start`` (trust-region saddle-free Newton).

    Each trial point costs one fused evaluation (with the Hessian, except for chord steps,
    see ``hessian_reuse``). At the current point the step is
    ``p = sum_k v_k (v_k . g) / |lambda_k|`` (eigenpairs of the Newton Hessian), cut to the
    trust radius; the trial is accepted when it increases the objective by more than 1e-4
    of the model's prediction (then the radius doubles if the step was cut and the model
    was good, ratio > 0.75, or halves if poor, < 0.25), else the radius becomes a quarter of
    the step and the step is retried. Accepted steps never decrease the objective.

    Presolve (cold starts): with ``presolve_events = m > 0`` and more than ``2 m`` events,
    the same ascent first runs on every ``N // m``-th event, to ``xtol = 0.05 sigma /
    (max(fx, fy) max|t|)``, and the run on all events starts from its result: the long,
    non-concave way from a far start is then walked with cheap evaluations. The result is a
    local maximum of the full objective all the same (the final run's tests decide).

    Args:
        problem: the window.
        start: (3,) rad/s, the start omega (e.g. the previous window's estimate); default 0.
        method: ``"gd"`` (contrast) or ``"rw"`` (reward).
        sigma: kernel bandwidth, pixels, in (0, 50].
        max_evaluations: evaluations on all events at most (an integer >= 1; the start's
            included, a final one at a clipped point excluded); the presolve has its own
            budget of as many.
        gtol: converged when the largest gradient component is <= gtol (>= 0; 0: off).
        xtol: converged when the Hessian is negative definite and the full Newton step is
            <= xtol rad/s, when an accepted step is <= xtol, or when the trust radius falls
            below xtol (no ascent found in it: a numerical local maximum). >= 0.
        time_limit: seconds (> 0, may be inf), for the presolve and the run together,
            checked before each evaluation after the first of each; the best point so far
            is returned.
        r_max: if given (> 0), the final omega is clipped radially onto ``|omega| <= r_max``
            (the search itself is unconstrained) and the values are those at the clipped
            point, as :func:`cm_bnb_ros.core.local.solve_local` does.
        initial_radius: first trust radius, rad/s (> 0); default
            ``2 sigma / (max(fx, fy) max|t|)`` (the latest event moves by ~2 sigma).
        hessian_reuse: where the Hessian is negative definite and the trial point lies
            within ``hessian_reuse * sigma / (max(fx, fy) max|t|)`` rad/s of the point where
            the Hessian was last evaluated, the trial is evaluated without it and the next
            step uses the old one (a chord step: the Hessian barely changes over such a
            distance); >= 0, 0: a fresh Hessian at every trial. The radius is at least
            ``10 sqrt(xtol h)`` (``h`` the scale above) while ``hessian_reuse > 0``: a
            Newton step that short lands within about xtol of the maximum (the ascent's
            error after a step of length ``d`` is ``C d^2`` with ``C h`` measured at
            0.02-0.35 on the bundled bags' and the real windows' ascents, so
            ``C (10 sqrt(xtol h))^2 = 100 C h xtol`` is at most ~35 xtol and mostly a few),
            so the trial is most likely the last point and its Hessian would only confirm
            (for the pipeline's xtol 1e-4 rad/s and ``h`` ~1 rad/s: 0.1 rad/s instead of
            0.02; the branch-and-bound's 1e-6 keeps 0.02 ``h`` for ``h`` >= 0.25 rad/s).
            A chord point is tested as any other (the step there uses the old Hessian).
        presolve_events: events of the presolve (an integer >= 0, 0: none); default None =
            2000 when ``start`` is None (a cold start), else 0.
        groups: ``K >= 2``: also return :func:`smooth_group_terms` (K interleaved subsets,
            the contrast with the exact kernel at ``sigma``) at the final omega: what
            :func:`cm_bnb_ros.pipeline.solving.curvature_covariance` needs. The warp of
            the events there is taken from the run's last evaluation when that was at the
            final omega (usually: the accepted step that converged, or the clipped point),
            so the terms cost the per-subset splats and gathers only. 0: none (default).

    Returns:
        dict with ``omega`` (float64 (3,), rad/s), ``value`` (the objective there),
        ``gradient`` (3,), ``gradient_norm``, ``start``, ``start_value`` (the objective at
        ``start``, None when a presolve ran), ``evaluations`` (kernel calls on all events,
        the clipping one included), ``hessian_evaluations`` (those that also computed the
        Hessian), ``presolve_evaluations`` (kernel calls on the presolve's subsample, 0
        without one; each costs about ``m / N`` of a full one), ``iterations`` (accepted
        steps), ``converged`` (bool), ``message``, ``clipped`` (bool), ``objective``
        (``"contrast"``/``"reward"``), ``sigma``, ``seconds`` (all of it, the
        groups' terms included), and ``group_values``, ``group_gradients``,
        ``group_hessians`` (float64 (K,), (K, 3), (K, 3, 3); None without ``groups``) with
        ``group_warp_reused`` (whether the last evaluation's warp served them).

    Raises:
        InputError: a bad problem, start, method, sigma, max_evaluations, gtol, xtol,
            time_limit, r_max, initial_radius, hessian_reuse, presolve_events or groups.
        SolverError: the objective is not finite at the start (the reward's exp(H)
            overflowing).
    """
    t_start = time.perf_counter()
    ws = _workspace(problem, sigma, method, shared=True)
    reward, s = _check_method(method), _check_sigma(sigma)
    w0 = np.zeros(3) if start is None else _check_vec3("start", start)
    if (isinstance(max_evaluations, bool) or not isinstance(max_evaluations, (int, np.integer))
            or max_evaluations < 1):
        raise InputError(f"max_evaluations must be an integer >= 1; got {max_evaluations!r}")
    gt = _check_positive("gtol", gtol, allow_zero=True)
    xt = _check_positive("xtol", xtol, allow_zero=True, unit=" (rad/s)")
    tl = _check_positive("time_limit", time_limit, allow_inf=True, unit=" (seconds)")
    rm = None if r_max is None else _check_positive("r_max", r_max, unit=" (rad/s)")
    hr = _check_positive("hessian_reuse", hessian_reuse, allow_zero=True)
    n_groups = _check_groups(groups, allow_zero=True)
    if presolve_events is None:
        m = 2000 if start is None else 0
    elif (isinstance(presolve_events, bool) or not isinstance(presolve_events, (int, np.integer))
          or presolve_events < 0):
        raise InputError(f"presolve_events must be an integer >= 0 (0: no presolve); "
                         f"got {presolve_events!r}")
    else:
        m = int(presolve_events)
    h = omega_scale(problem, s)
    radius = 2.0 * h if initial_radius is None else _check_positive(
        "initial_radius", initial_radius, unit=" (rad/s)")
    deadline = time.perf_counter() + tl
    opts = dict(gtol=gt, max_evaluations=int(max_evaluations), deadline=deadline, time_limit=tl,
                radius=radius, reuse=hr * h if hr == 0 else max(hr * h, _LAST_STEP * math.sqrt(xt * h)),
                h=h, reward=reward)
    n_pre = 0
    w_run = w0
    if m > 0 and problem.n_events > 2 * m:
        sub = _workspace(_subsample(problem, m), s, method, shared=True)
        pre = _Run(sub, w0, xtol=max(xt, 0.05 * h), **opts).run()
        n_pre, w_run = sub.evaluations, pre.w
        ws = _workspace(problem, s, method, shared=True)  # the shared scratch again
    r = _Run(ws, w_run, xtol=xt, **opts).run()
    w, f, g = r.w, r.f, r.g
    clipped = False
    if rm is not None:
        nrm = float(np.linalg.norm(w))
        if nrm > rm:
            w = w * (rm / nrm)
            clipped = True
            f, g = ws.value_grad(w)
    terms, reused = (None, None, None), False
    if n_groups:
        *terms, reused = ws.groups(w, n_groups)
    return {
        "omega": w, "value": float(f), "gradient": np.asarray(g, np.float64),
        "gradient_norm": float(np.linalg.norm(g)), "start": w0,
        "start_value": None if n_pre else float(r.f0),
        "evaluations": int(ws.evaluations), "hessian_evaluations": int(r.n_hess),
        "presolve_evaluations": int(n_pre), "iterations": int(r.iterations),
        "converged": bool(r.converged), "message": r.message, "clipped": clipped,
        "objective": "reward" if reward else "contrast", "sigma": s,
        "group_values": terms[0], "group_gradients": terms[1], "group_hessians": terms[2],
        "group_warp_reused": bool(reused), "seconds": time.perf_counter() - t_start,
    }


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the kernels on a tiny problem."""
    from cm_bnb_ros.core.model.camera import CameraModel

    cam = CameraModel(10.0, 10.0, 4.5, 4.5, 10, 10)
    b = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    p = Problem(camera=cam, bearings=b, t=np.array([0.0, 0.01]), n_total=2)
    w = np.array([0.1, 0.2, 0.3])
    for method in SMOOTH_METHODS:
        ws = _workspace(p, 1.0, method)
        ws.value(w)
        ws.value_grad(w)
        ws.full(w)
        ws.groups(w, 2)
    _Run(_workspace(p, 1.0, "gd"), w, xtol=1e-6, gtol=0.0, max_evaluations=2,
         deadline=math.inf, time_limit=math.inf, radius=0.1, reuse=0.0, h=1.0,
         reward=False).run()  # the step's kernels
