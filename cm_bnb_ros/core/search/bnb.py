"""Branch-and-bound for globally optimal contrast maximisation (Algorithm 1 of the paper).

The search runs over the cube ``[-r_max, r_max]^3`` that bounds the ball
``|omega| <= r_max`` (eq. 10), best first by upper bound. A box is discarded when it does
not meet the ball, or when its upper bound cannot beat the incumbent by more than the
tolerance (:class:`~cm_bnb_ros.core.result.Tolerance`). Incumbents are only ever points of
the ball (a box centre outside the ball is replaced by its radial projection onto the
sphere), so the returned ``omega`` is feasible.

One driver, :func:`solve_bnb`, for every device: the bounds come from an engine
(:mod:`cm_bnb_ros.core.search.engine`), which sets how many boxes a step expands. The CPU
engines expand one box per step (best first, exactly Algorithm 1);
:class:`~cm_bnb_ros.core.bounds.cuda.CudaEngine` expands the ``batch / 8`` best boxes per
step and bounds all their children in one launch.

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
import sys
import time
from dataclasses import dataclass
from numbers import Real
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros.core.bounds.settings import check_coupled_bounds
from cm_bnb_ros.core.checks import (check_count, check_flag, check_rate, check_seconds,
                                    check_tolerances)
from cm_bnb_ros.core.model.images import DEFAULT_TRUNCATE, check_kernel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.result import SolveResult, Status, Tolerance
from cm_bnb_ros.core.search.engine import Deadline, Engine, cpu_engine
from cm_bnb_ros.core.search.multistart import _to_ball, seed_incumbent
from cm_bnb_ros.errors import ConfigError

__all__ = ["BnBConfig", "NO_LIMIT", "ORDERS", "solve_bnb", "certified_radius"]

#: ``max_iterations`` without a limit (the default).
NO_LIMIT = sys.maxsize
#: The search orders of :attr:`BnBConfig.order`.
ORDERS = ("best-first", "farthest-first")


@dataclass(frozen=True, kw_only=True)
class BnBConfig:
    """Settings of :func:`solve_bnb` (keyword arguments; the front ends' settings are
    required, the algorithm's internal constants have defaults).

    Attributes:
        r_max: radius of the search ball, rad/s (> 0).
        tol: absolute tolerance on the contrast (>= 0).
        rel_tol: relative tolerance (the effective one is ``max(tol, rel_tol * incumbent)``:
            :attr:`tolerance`).
        objective: ``"discrete"`` (CMBnB2) or ``"continuous"`` (CMBnB1).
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
            given up between tiles, see :func:`solve_bnb`); 0 turns it off (>= 0, finite).
        pair_tile: its tile side, pixels (4, 8, 16, 32 or 64).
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
        max_iterations: boxes expanded at most (default :data:`NO_LIMIT`).
        time_limit: seconds (default ``inf``: no limit).
        sigma, truncate: continuous kernel (pixels, sigmas).
        mass_bound: CMBnB1's boxes are bounded by the mass-coupled bound (A1') of
            :mod:`cm_bnb_ros.core.bounds.continuous` (default); False: the paper's plain
            per-event bound (A1), the CPU twin of the CUDA engine's bound (kept as the
            reference that test_cuda_bounds compares the device with).
        heuristic_share: the primal heuristics stop once ``heuristic_share * time_limit``
            seconds of the solve have passed (in (0, 1]; default 0.25), so a time limit
            always leaves the branch-and-bound at least ``(1 - heuristic_share)`` of it (no
            effect without a time limit).
        multistart_events: events of the multistart's subset (>= 10).
        multistart_starts: ascents started from its grid (>= 1).
        multistart_grid: its grid points at most (>= 8).
        threads: threads a CPU engine bounds a step's boxes with, inside this process
            (>= 1; default 1). Threads x processes must not exceed the cores.
        order: which open box a step expands: ``"best-first"`` (default: the highest upper
            bound, Algorithm 1; the gap falls fastest) or ``"farthest-first"`` (among the
            boxes whose bound exceeds the tolerance, the one whose farthest point is
            farthest from the incumbent: the certified radius falls fastest). The
            certificate and the stop rule are the same for both.

    Numbers are stored as ``float`` / ``int``.

    Raises:
        ConfigError: the first bad value, ``key`` its field name (the shared checks:
            :mod:`cm_bnb_ros.core.checks`).
    """

    r_max: float
    tol: float
    rel_tol: float
    objective: str
    taylor_radius: float
    pair_radius: float
    pair_tile: int
    local_incumbent: bool
    multistart: bool
    max_iterations: int = NO_LIMIT
    time_limit: float = math.inf
    sigma: float = 1.0
    truncate: float = DEFAULT_TRUNCATE
    mass_bound: bool = True
    heuristic_share: float = 0.25
    multistart_events: int = 1500
    multistart_starts: int = 4
    multistart_grid: int = 20_000
    threads: int = 1
    order: str = "best-first"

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
        sigma, truncate = check_kernel(self.sigma, self.truncate, ConfigError)
        put(self, "sigma", sigma)
        put(self, "truncate", truncate)
        put(self, "max_iterations", check_count(self.max_iterations, "max_iterations"))
        put(self, "time_limit", check_seconds(self.time_limit, "time_limit"))
        share = self.heuristic_share
        if isinstance(share, bool) or not (isinstance(share, Real) and 0.0 < share <= 1.0):
            raise ConfigError(f"must be in (0, 1]; got {share!r}", key="heuristic_share")
        for name, least in (("multistart_events", 10), ("multistart_starts", 1),
                            ("multistart_grid", 8), ("threads", 1)):
            put(self, name, check_count(getattr(self, name), name, least))
        if self.order not in ORDERS:
            raise ConfigError(f"must be one of {', '.join(ORDERS)}; got {self.order!r}",
                              key="order")

    @property
    def tolerance(self) -> Tolerance:
        """The certificate rule of ``tol`` and ``rel_tol``: the search's stop and prune test."""
        return Tolerance(self.tol, self.rel_tol)


_OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.float64) * 2.0 - 1.0


def certified_radius(best_w: np.ndarray, r_max: float,
                     boxes: list[tuple[float, np.ndarray, float]]) -> float:
    """How far from the estimate a better angular velocity may still be, rad/s.

    Args:
        best_w: (3,) float64, the estimate, rad/s (a point of the ball).
        r_max: the ball's radius, rad/s.
        boxes: the open boxes ``(bound, centre (3,), half-width)`` whose bound exceeds the
            estimate's value by more than the tolerance (rad/s).

    Returns:
        ``rho >= 0``: every point of the ball farther than ``rho`` from ``best_w`` has a
        value within the tolerance of the estimate's (0 when no box is open: certified).

    Proof: every point ``w`` of the ball lies in a box that was discarded or is still
    queued (the search's boxes cover the cube, and a discarded child missed the ball). A
    discarded box, and a queued one whose bound certifies, has a bound ``b <= C' + a(C')``
    for the incumbent ``C'`` of its time, and the incumbent and ``a(C) = max(tol, rel_tol
    * |C|)`` only grow (``C >= 0``), so ``value(w) <= C + a(C)`` for the final ``C``. So a
    ``w`` that beats the estimate by more than the tolerance lies in one of ``boxes``,
    at most the distance of its farthest corner from ``best_w``, and at most ``|best_w| +
    r_max`` (both points are in the ball).
    """
    if not boxes:
        return 0.0
    cap = float(np.linalg.norm(best_w)) + r_max
    far = 0.0
    for _b, centre, half in boxes:
        corner = np.abs(np.asarray(centre, np.float64) - best_w) + half
        far = max(far, float(np.sqrt(np.dot(corner, corner))))
    return min(far, cap)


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
              callback: Callable[[int, float, float], None] | None = None, *,
              engine: Callable[[Problem, BnBConfig], Engine] = cpu_engine) -> SolveResult:
    """Globally maximise the contrast over ``|omega| <= r_max`` by branch-and-bound.

    Each step pops up to ``batch`` boxes of highest upper bound (the engine's
    :attr:`~cm_bnb_ros.core.search.engine.Engine.batch`; fewer near the iteration budget)
    whose bound still exceeds the incumbent by more than the tolerance, values the best of
    their centres (projected onto the ball) as a candidate incumbent, and bounds their
    children that meet the ball in one engine call, each bound capped by its parent's; a
    child is queued unless it cannot beat the incumbent by more than the tolerance. The
    search stops when no box can (``optimal``), or at a limit.

    Time limit: the clock is read before each step and, by the CPU engines, before each
    child's bound (the costly step: one bound is a pass over all events; the CUDA engine
    bounds a step's children in one launch and reads it between steps). Children left
    unbounded when the limit has passed are queued with their parent's bound (valid for
    them: a child's maximum is at most its parent's) and the search stops with status
    ``time_limit``; so ``upper_bound`` stays valid over the whole ball, and the search ends
    at most one child bound (or one step's classification and centre values) after the
    limit; ``extra["unbounded_children"]`` counts those children. The pair-coupled bound
    (``pair_radius``), the one that can take seconds, reads the clock between its tiles and
    is abandoned once the limit has passed (the box keeps its other bounds;
    ``extra["pair_bounds_abandoned"]``), so it overruns by one tile at most.

    Args:
        problem: the window (see :class:`~cm_bnb_ros.core.model.problem.Problem`).
        config: :class:`BnBConfig`.
        init: optional (3,) initial incumbent, rad/s (e.g. the previous window's estimate);
            projected onto the ball. It only speeds the search up.
        callback: called as ``callback(iterations, lower, upper)`` after each step.
        engine: the factory of the bounds, called as ``engine(problem, config)`` inside
            the solve's time: :func:`~cm_bnb_ros.core.search.engine.cpu_engine` (default),
            or e.g. :class:`~cm_bnb_ros.core.bounds.cuda.CudaEngine` (with its settings:
            ``functools.partial(CudaEngine, cuda_config=...)``).

    Returns:
        :class:`SolveResult` with ``method`` ``"bnb"`` (discrete) or ``"bnb-continuous"``;
        ``extra`` holds ``objective_evaluations``, ``queue_size``, ``root_upper_bound``,
        ``heuristic_seconds``, ``rel_gap``, ``unbounded_children``, ``certified_radius``
        (rad/s: no angular velocity farther than it from ``omega`` beats it by more than
        the tolerance; 0 when certified; :func:`certified_radius`) and the engine's keys
        (CPU: ``pair_bounds``, ``pair_bounds_abandoned``; CUDA: ``device``, ``launches``,
        ``steps``, ``profile``).

    Raises:
        InputError: a bad ``init`` (or an engine that cannot take the problem).
        ConfigError: an engine's device is not usable.
    """
    clock = _clock
    t_start = clock()
    r_max = float(config.r_max)
    r2 = r_max * r_max
    tol = config.tolerance
    eng = engine(problem, config)
    deadline = Deadline(clock, t_start, config.time_limit)

    root_node = eng.expand(eng.root(), np.zeros(3), r_max)
    best_w, best, n_obj = seed_incumbent(problem, config, eng, root_node, init, t_start,
                                         clock=clock)

    heuristic_s = clock() - t_start

    # heap items: (-upper, tie-breaker, half, centre, parent node)
    heap: list = []
    counter = 0
    root_ub = float(eng.children_upper([root_node], np.zeros((1, 3)), np.array([r_max]),
                                       best + tol.allowance(best), deadline, timed=False)[0])
    heapq.heappush(heap, (-root_ub, counter, r_max, np.zeros(3), None))
    pruned_ub = -math.inf  # largest upper bound of any box discarded by the bound test
    iterations = 0
    unbounded = 0  # children queued with their parent's bound when the time ran out
    late = False  # the time limit passed during a step
    status = Status.OPTIMAL
    while heap:
        if tol.certifies(best, -heap[0][0]):
            break
        if iterations >= config.max_iterations:
            status = Status.ITERATION_LIMIT
            break
        if late or deadline.passed():
            status = Status.TIME_LIMIT
            break
        room = min(eng.batch, config.max_iterations - iterations)
        boxes = [heapq.heappop(heap)]
        while len(boxes) < room and heap and not tol.certifies(best, -heap[0][0]):
            boxes.append(heapq.heappop(heap))
        iterations += len(boxes)
        nodes, points, inside = [], [], []
        for _, _, half, centre, parent in boxes:
            nodes.append(root_node if parent is None else eng.expand(parent, centre, half))
            inside.append(float(np.dot(centre, centre)) <= r2)
            points.append(centre if inside[-1] else _to_ball(centre, r_max))
        k, v, n = eng.best_point(nodes, np.array(points), inside, best)
        n_obj += n
        if v > best:
            best, best_w = v, np.array(points[k], np.float64)
        # the children that meet the ball, each with its parent's bound
        kids: list = []  # (centre, half, parent bound, parent node)
        for (neg_ub, _, half, centre, _), node in zip(boxes, nodes):
            h2 = half * 0.5
            cc = centre + _OFFSETS * h2
            gap_out = np.maximum(np.abs(cc) - h2, 0.0)
            kids.extend((cc[j], h2, -neg_ub, node) for j in range(8)
                        if float(np.dot(gap_out[j], gap_out[j])) <= r2)
        if kids:
            cub = eng.children_upper([kid[3] for kid in kids], np.array([kid[0] for kid in kids]),
                                     np.array([kid[1] for kid in kids]),
                                     best + tol.allowance(best), deadline)
            for (c, h2, ub, node), b in zip(kids, cub.tolist()):
                if math.isnan(b):
                    late = True  # no time for this child's bound: its parent's is valid for it
                    unbounded += 1
                    b = ub
                else:
                    b = min(b, ub)  # never above the parent's
                if tol.certifies(best, b):
                    pruned_ub = max(pruned_ub, b)
                    continue
                counter += 1
                heapq.heappush(heap, (-b, counter, h2, c, node))
        if callback is not None:
            callback(iterations, best, -heap[0][0] if heap else best)
    top = -heap[0][0] if heap else -math.inf
    upper = max(top, pruned_ub, best)
    best_w = np.asarray(best_w, np.float64)
    radius = certified_radius(best_w, r_max, [(-nb, c, h) for nb, _, h, c, _ in heap
                                              if not tol.certifies(best, -nb)])
    return SolveResult(
        omega=np.asarray(best_w, np.float64).copy(), contrast=float(best), upper_bound=float(upper),
        gap=float(upper - best), status=status, iterations=iterations,
        bound_evaluations=eng.evaluations, n_events=problem.n_events, n_total=problem.n_total,
        seconds=clock() - t_start,
        method="bnb" if config.objective == "discrete" else "bnb-continuous",
        objective=config.objective,
        extra={"objective_evaluations": n_obj, "queue_size": len(heap),
               "root_upper_bound": root_ub, "heuristic_seconds": heuristic_s,
               "rel_gap": _rel_gap(best, upper), "unbounded_children": unbounded,
               "certified_radius": radius, **eng.extra()},
    )
