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
each only ever proposes a point of the ball, valued exactly on all events. They live in
:mod:`cm_bnb_ros.core.search.multistart`; this module is the search itself.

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
from numbers import Real
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
from cm_bnb_ros.core.bounds.discrete import SOS_BOUNDS, DiscreteBounder
from cm_bnb_ros.core.bounds.incremental import IncrementalDiscreteBounder
from cm_bnb_ros.core.bounds.settings import check_coupled_bounds
from cm_bnb_ros.core.checks import (check_count, check_flag, check_rate, check_seconds,
                                    check_tolerances)
from cm_bnb_ros.core.bounds.pairs import PairBounder
from cm_bnb_ros.core.bounds.taylor import TaylorBounder
from cm_bnb_ros.core.model.images import (DEFAULT_TRUNCATE, check_kernel, continuous_contrast,
                                    discrete_contrast)
from cm_bnb_ros.core.search.multistart import _to_ball, seed_incumbent
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.result import SolveResult, Status
from cm_bnb_ros.errors import ConfigError

__all__ = ["BnBConfig", "solve_bnb"]


@dataclass(frozen=True)
class BnBConfig:
    """Settings of :func:`solve_bnb`.

    Attributes:
        r_max: radius of the search ball, rad/s (> 0).
        tol: absolute tolerance on the contrast (>= 0).
        rel_tol: relative tolerance (the effective one is ``max(tol, rel_tol * incumbent)``).
        objective: ``"discrete"`` (CMBnB2) or ``"continuous"`` (CMBnB1).
        sos: discrete SoS bound, one of :data:`~cm_bnb_ros.core.bounds.discrete.SOS_BOUNDS`
            (see :class:`~cm_bnb_ros.core.bounds.discrete.DiscreteBounder`); the default
            ``"sure_maybe"`` runs the incremental bounder of
            :mod:`cm_bnb_ros.core.bounds.incremental`, the others are bounded from scratch.
        sigma, truncate: continuous kernel (pixels, sigmas).
        mass_bound: CMBnB1's boxes are bounded by the mass-coupled bound (A1') of
            :mod:`cm_bnb_ros.core.bounds.continuous` (default); False: the paper's plain
            per-event bound (A1) (both valid; kept for comparison).
        taylor_radius: CMBnB1 also bounds a box by the second-order bound of
            :mod:`cm_bnb_ros.core.bounds.taylor` and keeps the smaller, on boxes whose
            typical event displacement ``max(fx, fy) * median|t| * sqrt(3) * half`` is at
            most ``taylor_radius * sigma`` pixels (it is tight on small boxes, loose and
            costly on large ones), and alone on boxes a quarter that size; 0 turns it off
            (>= 0, finite).
        pair_radius: CMBnB1 also bounds a box by the pair-coupled sum of squares of
            :mod:`cm_bnb_ros.core.bounds.pairs` (combined with the mass-coupled one), on boxes
            whose typical displacement (as for ``taylor_radius``) is at most ``pair_radius *
            sigma`` pixels, and only when the other bounds do not already prune the box (it
            costs ~30-150 per-event bounds: bench/results/pairs.md; under a time limit it is
            given up between tiles, see :func:`solve_bnb`); 0 (the default) turns it off
            (>= 0, finite).
        pair_tile: its tile side, pixels (4, 8, 16, 32 or 64).
        max_iterations, time_limit: stopping limits (boxes expanded; seconds).
        heuristic_share: the primal heuristics below (local ascents, multistart) stop once
            ``heuristic_share * time_limit`` seconds of the solve have passed (in (0, 1];
            default 0.25), so a time limit always leaves the branch-and-bound at least
            ``(1 - heuristic_share)`` of it (no effect without a time limit).
        local_incumbent: seed the incumbent with a local ascent (CMGD) from 0 and from
            ``init``; only raises the lower bound, so the result stays the global optimum.
        multistart: with ``local_incumbent``, also run local ascents from the
            ``multistart_starts`` best points of a coarse grid over the ball (at most
            ``multistart_grid`` points, spaced so that the latest event moves about
            :data:`~cm_bnb_ros.core.search.multistart.MULTISTART_CELL` pixels between
            neighbours, ranked by the sum of squares of the image binned into such
            cells), on a fixed subset of at most
            ``multistart_events`` events with the times centred on the window (wider
            basins); each end point is valued on all events of the problem as posed, and
            the best is polished on them. A primal heuristic: like every incumbent it
            only raises the lower bound (the certificate is unchanged); under a time or
            iteration budget it finds optima that the ascent from 0 misses (fast motion).
        multistart_events: events of the heuristic's subset (>= 10).
        multistart_starts: ascents started from the grid (>= 1).
        multistart_grid: grid points at most (>= 8).

    Numbers are stored as ``float`` / ``int``.

    Raises:
        ConfigError: the first bad value, ``key`` its field name (the shared checks:
            :mod:`cm_bnb_ros.core.checks`).
    """

    r_max: float
    tol: float = 1e-3
    rel_tol: float = 0.0
    objective: str = "discrete"
    sos: str = "sure_maybe"
    sigma: float = 1.0
    truncate: float = DEFAULT_TRUNCATE
    mass_bound: bool = True
    taylor_radius: float = 2.0
    pair_radius: float = 0.0
    pair_tile: int = 16
    max_iterations: int = 1_000_000
    time_limit: float = math.inf
    heuristic_share: float = 0.25
    local_incumbent: bool = True
    multistart: bool = True
    multistart_events: int = 1500
    multistart_starts: int = 4
    multistart_grid: int = 20_000

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "r_max", check_rate(self.r_max, "r_max"))
        tol, rel_tol = check_tolerances(self.tol, self.rel_tol)
        put(self, "tol", tol)
        put(self, "rel_tol", rel_tol)
        for name in ("mass_bound", "local_incumbent", "multistart"):
            check_flag(getattr(self, name), name)
        check_coupled_bounds(self.taylor_radius, self.pair_radius, self.pair_tile)
        if self.objective not in ("discrete", "continuous"):
            raise ConfigError(f"must be 'discrete' or 'continuous'; got {self.objective!r}",
                              key="objective")
        if self.sos not in SOS_BOUNDS:
            raise ConfigError(f"must be one of {', '.join(SOS_BOUNDS)}; got {self.sos!r}",
                              key="sos")
        sigma, truncate = check_kernel(self.sigma, self.truncate, ConfigError)
        put(self, "sigma", sigma)
        put(self, "truncate", truncate)
        put(self, "max_iterations", check_count(self.max_iterations, "max_iterations"))
        put(self, "time_limit", check_seconds(self.time_limit, "time_limit"))
        share = self.heuristic_share
        if isinstance(share, bool) or not (isinstance(share, Real) and 0.0 < share <= 1.0):
            raise ConfigError(f"must be in (0, 1]; got {share!r}", key="heuristic_share")
        for name, least in (("multistart_events", 10), ("multistart_starts", 1),
                            ("multistart_grid", 8)):
            put(self, name, check_count(getattr(self, name), name, least))


_OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.float64) * 2.0 - 1.0


class _ContinuousEngine:
    """CMBnB1: per-box bounds on the continuous image: the mass-coupled (or the paper's plain)
    per-event bound, on small boxes also the second-order bound, and (``pair_radius``) the
    pair-coupled sum of squares where the others do not prune; the smallest is kept."""

    taylor: TaylorBounder | None = None  # the second-order bound (continuous objective only)
    _taylor_half = 0.0  # boxes up to this half-width (rad/s) also get it
    pairs: PairBounder | None = None  # the pair-coupled sum of squares
    _pair_half = 0.0  # boxes up to this half-width (rad/s) also get it
    deadline = math.inf  # the pair-coupled bound is abandoned past this time (seconds on clock)
    clock: Callable[[], float] = time.perf_counter

    def __init__(self, problem: Problem, config: BnBConfig) -> None:
        self.problem = problem
        self.config = config
        self.bounder = ContinuousBounder(problem, sigma=config.sigma, truncate=config.truncate,
                                         mass=config.mass_bound)
        cam = problem.camera
        typical = (max(cam.fx, cam.fy) * float(np.median(np.abs(problem.t))) * math.sqrt(3.0)
                   if problem.n_events else 0.0)  # pixels per rad/s of half-width
        if config.taylor_radius > 0 and typical > 0:
            self.taylor = TaylorBounder(problem, sigma=config.sigma, truncate=config.truncate)
            self._taylor_half = config.taylor_radius * config.sigma / typical
        if config.pair_radius > 0 and typical > 0:
            self.pairs = PairBounder(problem, sigma=config.sigma, truncate=config.truncate,
                                     tile=config.pair_tile)
            self._pair_half = config.pair_radius * config.sigma / typical

    @property
    def evaluations(self) -> int:
        return (self.bounder.evaluations + (self.taylor.evaluations if self.taylor else 0)
                + (self.pairs.evaluations if self.pairs else 0))

    def root(self):
        return None

    def expand(self, parent, centre: np.ndarray, half: float):
        return None

    def child_upper(self, node, centre: np.ndarray, half: float, target: float = -math.inf) -> float:
        """The box's bound; ``target``: the value at or below which the search prunes it
        (the costly pair-coupled bound is skipped once the others reach it)."""
        ub = math.inf
        if self.taylor is not None and half <= self._taylor_half:
            ub = self.taylor.upper(centre, half)
            if half <= 0.25 * self._taylor_half and math.isfinite(ub):
                return ub  # on the smallest boxes the second-order bound alone (far tighter)
        parts = self.bounder.parts(centre, half)
        ub = min(ub, parts.upper)
        if self.pairs is not None and half <= self._pair_half and ub > target:
            sos = self.pairs.sos(centre, half, self.deadline, self.clock)  # inf if abandoned
            if sos < parts.sos:  # both bound S over the box; mean_lo bounds the mean
                ub = min(ub, self.bounder.contrast_bound(sos, parts.mean_lo))
        return ub

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        return continuous_contrast(self.problem, w, self.config.sigma, self.config.truncate)


class _DiscreteEngine:
    """CMBnB2 with inherited sure/maybe classification (fast path, ``sos="sure_maybe"``)."""

    pairs = None  # the pair-coupled bound is CMBnB1's only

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

    def child_upper(self, node, centre: np.ndarray, half: float, target: float = -math.inf) -> float:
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


def _rel_gap(value: float, upper: float) -> float:
    """``(upper - value) / |value|`` (inf when ``value`` is 0 and the gap is not)."""
    gap = upper - value
    if value == 0.0:
        return 0.0 if gap == 0.0 else math.inf
    return gap / abs(value)


#: The clock of :func:`solve_bnb`'s time limit, seconds (a module attribute, so that the
#: tests can run a search on a clock of their own).
_clock: Callable[[], float] = time.perf_counter


def solve_bnb(problem: Problem, config: BnBConfig, init: ArrayLike | None = None,
              callback: Callable[[int, float, float], None] | None = None) -> SolveResult:
    """Globally maximise the contrast over ``|omega| <= r_max`` by branch-and-bound.

    Time limit: the clock is read before each box expansion and before each child's bound
    (the costly step: one bound is a pass over all events). When the limit has passed in
    the middle of an expansion, the children not yet bounded are queued with their
    parent's bound (valid for them: a child's maximum is at most its parent's) and the
    search stops with status ``time_limit``; so ``upper_bound`` stays valid over the whole
    ball, and the search ends at most one child bound (or one box's classification and
    centre value) after the limit; ``extra["unbounded_children"]`` counts those children.
    The pair-coupled bound (``pair_radius``), the one that can take seconds, reads the clock
    between its tiles and is abandoned once the limit has passed (the box keeps its other
    bounds; ``extra["pair_bounds_abandoned"]``), so it overruns by one tile at most.

    Args:
        problem: the window (see :class:`~cm_bnb_ros.core.model.problem.Problem`).
        config: :class:`BnBConfig`.
        init: optional (3,) initial incumbent, rad/s (e.g. the previous window's estimate);
            projected onto the ball. It only speeds the search up.
        callback: called as ``callback(iteration, lower, upper)`` after each expansion.

    Returns:
        :class:`SolveResult` with ``method`` ``"bnb"`` (discrete) or ``"bnb-continuous"``.
    """
    clock = _clock
    t_start = clock()
    r_max = float(config.r_max)
    if config.objective == "continuous":
        engine = _ContinuousEngine(problem, config)
    elif config.sos == "sure_maybe":
        engine = _DiscreteEngine(problem, config)
    else:
        engine = _PlainDiscreteEngine(problem, config)
    engine.deadline = t_start + config.time_limit
    engine.clock = clock

    root_node = engine.expand(engine.root(), np.zeros(3), r_max)
    best_w, best, n_obj = seed_incumbent(problem, config, engine, root_node, init, t_start,
                                         clock=clock)

    heuristic_s = clock() - t_start

    def tol_now() -> float:
        return max(config.tol, config.rel_tol * abs(best))

    # heap items: (-upper, tie-breaker, half, centre, parent node)
    heap: list = []
    counter = 0
    root_ub = engine.child_upper(root_node, np.zeros(3), r_max, best + tol_now())
    heapq.heappush(heap, (-root_ub, counter, r_max, np.zeros(3), None))
    pruned_ub = -math.inf  # largest upper bound of any box discarded by the bound test
    iterations = 0
    unbounded = 0  # children queued with their parent's bound when the time ran out
    late = False  # the time limit passed during an expansion
    status = Status.OPTIMAL
    while heap:
        neg_ub, _, half, centre, parent = heap[0]
        ub = -neg_ub
        if ub - best <= tol_now():
            break
        if iterations >= config.max_iterations:
            status = Status.ITERATION_LIMIT
            break
        if late or clock() - t_start > config.time_limit:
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
            if late or clock() - t_start > config.time_limit:
                late = True  # no time for this child's bound: its parent's is valid for it
                cub = ub
                unbounded += 1
            else:
                cub = min(engine.child_upper(node, c, h2, best + tol_now()), ub)  # never above the parent's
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
        seconds=clock() - t_start,
        method="bnb" if config.objective == "discrete" else "bnb-continuous",
        objective=config.objective,
        extra={"objective_evaluations": n_obj, "queue_size": len(heap),
               "root_upper_bound": float(root_ub), "heuristic_seconds": heuristic_s,
               "rel_gap": _rel_gap(best, upper), "unbounded_children": unbounded,
               "pair_bounds": engine.pairs.evaluations if engine.pairs is not None else 0,
               "pair_bounds_abandoned": engine.pairs.abandoned if engine.pairs is not None else 0},
    )
