"""Branch-and-bound for globally optimal contrast maximisation (Algorithm 1 of the paper).

The search runs over the cube ``[-r_max, r_max]^3`` that bounds the ball
``|omega| <= r_max`` (eq. 10), best first by upper bound. A box is discarded when it does
not meet the ball, or when its upper bound cannot beat the incumbent by more than the
tolerance. Incumbents are only ever points of the ball (a box centre outside the ball is
replaced by its radial projection onto the sphere), so the returned ``omega`` is feasible.

Guarantee: when the status is ``"optimal"``, ``upper_bound`` is a valid upper bound of the
contrast over the whole ball and ``upper_bound - contrast <= max(tol, rel_tol * contrast)``.
An initial incumbent (``init``) can only speed the search up: it raises the lower bound,
never removes a box that could hold a better point. The same holds for the two primal
heuristics run before the search (``local_incumbent``: a local ascent from 0 and from
``init``; ``multistart``: ascents from the best points of a coarse grid over the ball):
each only ever proposes a point of the ball, valued exactly on all events.

Under an iteration or time budget (status ``iteration_limit`` / ``time_limit``) the result
is the best point found, with ``upper_bound`` still valid over the whole ball; on
240x180 windows of thousands of events the bounds do not close the gap within practical
budgets, so there the estimate comes from these heuristics and the certificate is the gap.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from cm_bnb_ros.core.bounds import ContinuousBounder, DiscreteBounder, IncrementalDiscreteBounder
from cm_bnb_ros.core.images import DEFAULT_TRUNCATE, continuous_contrast, discrete_contrast
from cm_bnb_ros.core.problem import Problem
from cm_bnb_ros.core.result import SolveResult, Status
from cm_bnb_ros.errors import InputError

__all__ = ["BnBConfig", "solve_bnb"]


@dataclass(frozen=True)
class BnBConfig:
    """Settings of :func:`solve_bnb`.

    Attributes:
        r_max: radius of the search ball, rad/s (> 0).
        tol: absolute tolerance on the contrast (>= 0).
        rel_tol: relative tolerance (the effective one is ``max(tol, rel_tol * incumbent)``).
        objective: ``"discrete"`` (CMBnB2) or ``"continuous"`` (CMBnB1).
        sos: discrete SoS bound, see :class:`~cm_bnb_ros.core.bounds.DiscreteBounder`.
        sigma, truncate: continuous kernel (pixels, sigmas).
        max_iterations, time_limit: stopping limits (boxes expanded; seconds).
        local_incumbent: seed the incumbent with a local ascent (CMGD) from 0 and from
            ``init``; only raises the lower bound, so the result stays the global optimum.
        multistart: with ``local_incumbent``, also run local ascents from the
            ``multistart_starts`` best points of a coarse grid over the ball (at most
            ``multistart_grid`` points, spaced so that the latest event moves about
            ``MULTISTART_CELL`` pixels between neighbours, ranked by the sum of squares of
            the image binned into such cells), on a fixed subset of at most
            ``multistart_events`` events with the times centred on the window (wider
            basins); each end point is valued on all events of the problem as posed, and
            the best is polished on them. A primal heuristic: like every incumbent it
            only raises the lower bound (the certificate is unchanged); under a time or
            iteration budget it finds optima that the ascent from 0 misses (fast motion).
        multistart_events: events of the heuristic's subset (>= 10).
        multistart_starts: ascents started from the grid (>= 1).
        multistart_grid: grid points at most (>= 8).
    """

    r_max: float
    tol: float = 1e-3
    rel_tol: float = 0.0
    objective: str = "discrete"
    sos: str = "sure_maybe"
    sigma: float = 1.0
    truncate: float = DEFAULT_TRUNCATE
    max_iterations: int = 1_000_000
    time_limit: float = math.inf
    local_incumbent: bool = True
    multistart: bool = True
    multistart_events: int = 1500
    multistart_starts: int = 4
    multistart_grid: int = 20_000

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r_max) and self.r_max > 0):
            raise InputError(f"r_max must be a positive finite angular rate (rad/s); got {self.r_max!r}")
        if not (self.tol >= 0 and math.isfinite(self.tol)):
            raise InputError(f"tol must be >= 0 and finite; got {self.tol!r}")
        if not (self.rel_tol >= 0 and math.isfinite(self.rel_tol)):
            raise InputError(f"rel_tol must be >= 0 and finite; got {self.rel_tol!r}")
        if self.tol == 0 and self.rel_tol == 0:
            raise InputError("tol and rel_tol cannot both be 0 (the search would not terminate)")
        if self.objective not in ("discrete", "continuous"):
            raise InputError(f"objective must be 'discrete' or 'continuous'; got {self.objective!r}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise InputError(f"max_iterations must be a positive integer; got {self.max_iterations!r}")
        if not self.time_limit > 0:
            raise InputError(f"time_limit must be > 0 seconds; got {self.time_limit!r}")
        for name, lo in (("multistart_events", 10), ("multistart_starts", 1),
                         ("multistart_grid", 8)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise InputError(f"{name} must be an integer >= {lo}; got {v!r}")


def _subsample(problem: Problem, n: int) -> Problem:
    """A fixed (seed 0) uniform subset of ``n`` events of ``problem``, in time order (or
    ``problem`` itself when it has at most ``n``)."""
    if problem.n_events <= n:
        return problem
    keep = np.sort(np.random.default_rng(0).choice(problem.n_events, size=int(n), replace=False))
    return Problem(camera=problem.camera, bearings=np.ascontiguousarray(problem.bearings[keep]),
                   t=np.ascontiguousarray(problem.t[keep]), n_total=problem.n_total,
                   t_offset=problem.t_offset)


#: Pixels an event at the window's extreme time moves between neighbouring points of the
#: multistart grid (also the side of the cells of its ranking score).
MULTISTART_CELL = 4


def _ball_grid(r_max: float, step: float) -> np.ndarray:
    """float64 (M, 3): the points ``step * (i, j, k)`` (integers) with norm <= ``r_max``."""
    m = int(math.floor(r_max / step))
    k = np.arange(-m, m + 1, dtype=np.float64) * step
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.ascontiguousarray(g[np.einsum("ij,ij->i", g, g) <= r_max * r_max])


def _grid_starts(sub: Problem, config: BnBConfig, n_total: int) -> np.ndarray:
    """(K, 3) start points: the best-ranked points of a coarse grid over the ball, each more
    than two grid steps from the ones ranked above it."""
    from cm_bnb_ros.core.images import binned_sums_of_squares

    r_max = float(config.r_max)
    cam = sub.camera
    t_abs = float(np.max(np.abs(sub.t))) if sub.n_events else 0.0
    if t_abs <= 0.0:
        return np.zeros((0, 3))
    step = MULTISTART_CELL / (max(cam.fx, cam.fy) * t_abs)
    step = max(step, r_max * (4.19 / float(config.multistart_grid)) ** (1.0 / 3.0))
    step = min(step, r_max)
    grid = _ball_grid(r_max, step)
    while grid.shape[0] > config.multistart_grid:  # the cube-root estimate can fall short
        step *= 1.1
        grid = _ball_grid(r_max, step)
    s, n_in = binned_sums_of_squares(sub, grid, MULTISTART_CELL)
    # Rank by the estimated sum of squares of ALL events: a fraction f of the events keeps
    # each pair of them with probability ~f^2 but each single one with f, so the subset's
    # own S (n_in + 2 pairs) would overweight points that keep events inside the image.
    f = sub.n_events / max(float(n_total), 1.0)
    score = n_in / f + (s - n_in) / (f * f)
    chosen: list[np.ndarray] = []
    for i in np.argsort(-score, kind="stable"):
        g = grid[i]
        if all(float(np.linalg.norm(g - c)) > 2.0 * step for c in chosen):
            chosen.append(g)
            if len(chosen) >= config.multistart_starts:
                break
    return np.array(chosen, np.float64).reshape(-1, 3)


def _ascend(p: Problem, start: np.ndarray, config: BnBConfig, engine, root_node,
            t_start: float) -> tuple[np.ndarray, float] | None:
    """One local ascent (CMGD, at most 50 iterations, within the time left) on ``p`` from
    ``start``: its end point, projected onto the ball, and that point's objective on ALL
    events (the engine's root node); None when no time is left."""
    from cm_bnb_ros.core.local import solve_local

    left = config.time_limit - (time.perf_counter() - t_start)
    if left <= 0:
        return None
    loc = solve_local(p, "gd", start=start, sigma=config.sigma, truncate=config.truncate,
                      r_max=float(config.r_max), max_iterations=50, time_limit=left)
    w = _to_ball(np.asarray(loc.omega, np.float64), float(config.r_max))
    return w, engine.value(root_node, w, True)


def _best_ascent(p: Problem, starts, config: BnBConfig, engine, root_node, t_start: float,
                 best_w: np.ndarray, best_v: float) -> tuple[np.ndarray, float, int]:
    """Ascend (:func:`_ascend`) from each of ``starts`` in turn while time is left; the best
    of ``(best_w, best_v)`` and the end points, and the number of ascents run."""
    n = 0
    for s0 in starts:
        got = _ascend(p, s0, config, engine, root_node, t_start)
        if got is None:
            break
        n += 1
        if got[1] > best_v:
            best_w, best_v = got
    return best_w, best_v, n


def _multistart(problem: Problem, config: BnBConfig, engine, root_node, t_start: float
                ) -> tuple[np.ndarray, float, int]:
    """The multistart heuristic (see :class:`BnBConfig`): ``(omega, objective, evaluations)``
    of its best point, a point of the ball valued on all events (``-inf`` if none ran)."""
    sub = _subsample(problem, int(config.multistart_events))
    # The ascents run with the times centred on the window (t_ref "middle"): the same
    # constant-omega model, with every event moving at most half as far, so the basins are
    # wider. Their end points are valued, and the best is polished, on ``problem`` itself.
    mid = 0.0 if problem.t_offset > 0 else 0.5 * (float(problem.t.max()) + float(problem.t.min()))
    if mid != 0.0:  # a window-start problem (a "middle" one is left as it is)
        sub = Problem(camera=sub.camera, bearings=sub.bearings,
                      t=np.ascontiguousarray(sub.t - mid), n_total=sub.n_total,
                      t_offset=sub.t_offset + mid)
    best_w, best_v, n_obj = _best_ascent(sub, _grid_starts(sub, config, problem.n_events),
                                         config, engine, root_node, t_start,
                                         np.zeros(3), -math.inf)
    if math.isfinite(best_v) and (sub.n_events < problem.n_events or mid != 0.0):
        got = _ascend(problem, best_w.copy(), config, engine, root_node, t_start)
        if got is not None:
            n_obj += 1
            if got[1] > best_v:
                best_w, best_v = got
    return best_w, best_v, n_obj


def _to_ball(w: np.ndarray, r_max: float) -> np.ndarray:
    n = float(np.linalg.norm(w))
    return w if n <= r_max else w * (r_max / n)


_OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.float64) * 2.0 - 1.0


class _ContinuousEngine:
    """CMBnB1: plain per-box bounds (eqs. 23, 39-40) on the continuous image."""

    def __init__(self, problem: Problem, config: BnBConfig) -> None:
        self.problem = problem
        self.config = config
        self.bounder = ContinuousBounder(problem, sigma=config.sigma, truncate=config.truncate)

    @property
    def evaluations(self) -> int:
        return self.bounder.evaluations

    def root(self):
        return None

    def expand(self, parent, centre: np.ndarray, half: float):
        return None

    def child_upper(self, node, centre: np.ndarray, half: float) -> float:
        return self.bounder.upper(centre, half)

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        return continuous_contrast(self.problem, w, self.config.sigma, self.config.truncate)


class _DiscreteEngine:
    """CMBnB2 with inherited sure/maybe classification (fast path, ``sos="sure_maybe"``)."""

    def __init__(self, problem: Problem, config: BnBConfig) -> None:
        self.problem = problem
        self.bounder = IncrementalDiscreteBounder(problem)

    @property
    def evaluations(self) -> int:
        return self.bounder.evaluations

    def root(self):
        return self.bounder.root_record()

    def expand(self, parent, centre: np.ndarray, half: float):
        return self.bounder.expand(parent, centre, half)

    def child_upper(self, node, centre: np.ndarray, half: float) -> float:
        return self.bounder.child_upper(node, centre, half)

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        if in_box:
            return self.bounder.centre_contrast(node, w)
        return discrete_contrast(self.problem, w)


class _PlainDiscreteEngine(_ContinuousEngine):
    """CMBnB2 with per-box bounds from scratch (any ``sos``; used for the paper's R-IQP)."""

    def __init__(self, problem: Problem, config: BnBConfig) -> None:
        self.problem = problem
        self.config = config
        self.bounder = DiscreteBounder(problem, sos=config.sos)

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        return discrete_contrast(self.problem, w)


def solve_bnb(problem: Problem, config: BnBConfig, init=None,
              callback: Callable[[int, float, float], None] | None = None) -> SolveResult:
    """Globally maximise the contrast over ``|omega| <= r_max`` by branch-and-bound.

    Args:
        problem: the window (see :class:`~cm_bnb_ros.core.problem.Problem`).
        config: :class:`BnBConfig`.
        init: optional (3,) initial incumbent, rad/s (e.g. the previous window's estimate);
            projected onto the ball. It only speeds the search up.
        callback: called as ``callback(iteration, lower, upper)`` after each expansion.
    Returns:
        :class:`SolveResult` with ``method`` ``"bnb"`` (discrete) or ``"bnb-continuous"``.
    """
    t_start = time.perf_counter()
    r_max = float(config.r_max)
    if config.objective == "continuous":
        engine = _ContinuousEngine(problem, config)
    elif config.sos == "sure_maybe":
        engine = _DiscreteEngine(problem, config)
    else:
        engine = _PlainDiscreteEngine(problem, config)

    root_node = engine.expand(engine.root(), np.zeros(3), r_max)
    best_w = np.zeros(3)
    best = engine.value(root_node, best_w, True)
    n_obj = 1
    if init is not None:
        w0 = np.asarray(init, np.float64).reshape(-1)
        if w0.shape != (3,) or not np.all(np.isfinite(w0)):
            raise InputError(f"init must be 3 finite numbers (rad/s); got {init!r}")
        w0 = _to_ball(w0, r_max)
        v = engine.value(root_node, w0, True)
        n_obj += 1
        if v > best:
            best, best_w = v, w0

    if config.local_incumbent:
        starts = [np.zeros(3)] + ([best_w] if init is not None else [])
        best_w, best, n = _best_ascent(problem, starts, config, engine, root_node, t_start,
                                       best_w, best)
        n_obj += n
        if config.multistart:
            w_ms, v_ms, n_ms = _multistart(problem, config, engine, root_node, t_start)
            n_obj += n_ms
            if v_ms > best:
                best, best_w = v_ms, w_ms

    def tol_now() -> float:
        return max(config.tol, config.rel_tol * abs(best))

    # heap items: (-upper, tie-breaker, half, centre, parent node)
    heap: list = []
    counter = 0
    root_ub = engine.child_upper(root_node, np.zeros(3), r_max)
    heapq.heappush(heap, (-root_ub, counter, r_max, np.zeros(3), None))
    pruned_ub = -math.inf  # largest upper bound of any box discarded by the bound test
    iterations = 0
    status = Status.OPTIMAL
    while heap:
        neg_ub, _, half, centre, parent = heap[0]
        ub = -neg_ub
        if ub - best <= tol_now():
            break
        if iterations >= config.max_iterations:
            status = Status.ITERATION_LIMIT
            break
        if time.perf_counter() - t_start > config.time_limit:
            status = Status.TIME_LIMIT
            break
        heapq.heappop(heap)
        iterations += 1
        node = root_node if parent is None else engine.expand(parent, centre, half)
        inside = float(np.dot(centre, centre)) <= r_max * r_max
        wc = centre if inside else _to_ball(centre, r_max)
        v = engine.value(node, wc, inside)
        n_obj += 1
        if v > best:
            best, best_w = v, wc.copy()
        h2 = half * 0.5
        for k in range(8):
            c = centre + _OFFSETS[k] * h2
            # discard children that do not meet the ball
            gap_out = np.maximum(np.abs(c) - h2, 0.0)
            if float(np.dot(gap_out, gap_out)) > r_max * r_max:
                continue
            cub = min(engine.child_upper(node, c, h2), ub)  # never above the parent's bound
            if cub - best <= tol_now():
                pruned_ub = max(pruned_ub, cub)
                continue
            counter += 1
            heapq.heappush(heap, (-cub, counter, h2, c, node))
        if callback is not None:
            callback(iterations, best, -heap[0][0] if heap else best)
    top = -heap[0][0] if heap else -math.inf
    upper = max(top, pruned_ub, best)
    return SolveResult(
        omega=np.asarray(best_w, np.float64).copy(), contrast=float(best), upper_bound=float(upper),
        gap=float(upper - best), status=status, iterations=iterations,
        bound_evaluations=engine.evaluations, n_events=problem.n_events, n_total=problem.n_total,
        seconds=time.perf_counter() - t_start,
        method="bnb" if config.objective == "discrete" else "bnb-continuous",
        objective=config.objective,
        extra={"objective_evaluations": n_obj, "queue_size": len(heap), "root_upper_bound": float(root_ub)},
    )
