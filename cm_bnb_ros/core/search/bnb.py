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
import os
import sys
import time
from dataclasses import dataclass
from numbers import Real
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros.core.bounds.settings import check_coupled_bounds
from cm_bnb_ros.core.checks import (check_count, check_flag, check_rate, check_seconds,
                                    check_tolerances)
from cm_bnb_ros.core.model.images import DEFAULT_TRUNCATE, check_kernel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.result import SolveResult, Status, Tolerance
from cm_bnb_ros.core.search import ORDERS
from cm_bnb_ros.core.search.checkpoint import SearchState, save_checkpoint, search_key
from cm_bnb_ros.core.search.engine import Deadline, Engine, cpu_engine
from cm_bnb_ros.core.search.multistart import _to_ball, seed_incumbent
from cm_bnb_ros.errors import ConfigError

__all__ = ["BnBConfig", "NO_LIMIT", "ORDERS", "Progress", "SearchControl", "solve_bnb",
           "certified_radius"]

#: ``max_iterations`` without a limit (the default).
NO_LIMIT = sys.maxsize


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
    centres = np.array([np.asarray(c, np.float64).reshape(3) for _b, c, _h in boxes])
    halves = np.array([float(h) for _b, _c, h in boxes])
    return _radius(np.asarray(best_w, np.float64), r_max, centres, halves)


def _far_corner(best_w: np.ndarray, centres: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """float64 (K,): the distance from ``best_w`` (3,) to the farthest corner of each box
    ``centres (K, 3) +- halves (K,)`` (rad/s)."""
    corner = np.abs(centres - best_w) + halves[:, None]
    return np.sqrt(np.einsum("ij,ij->i", corner, corner))


def _radius(best_w: np.ndarray, r_max: float, centres: np.ndarray, halves: np.ndarray) -> float:
    """:func:`certified_radius` of the boxes ``centres (K, 3) +- halves (K,)``."""
    if centres.shape[0] == 0:
        return 0.0
    cap = float(np.linalg.norm(best_w)) + r_max
    return min(float(_far_corner(best_w, centres, halves).max()), cap)


def _rel_gap(value: float, upper: float) -> float:
    """``(upper - value) / |value|`` (inf when ``value`` is 0 and the gap is not)."""
    gap = upper - value
    if value == 0.0:
        return 0.0 if gap == 0.0 else math.inf
    return gap / abs(value)


# ----------------------------------------------------------------------------- the queue
class _BestFirst:
    """The open boxes, highest bound first (ties: the earlier queued); Algorithm 1's order.

    Items are ``(-bound, counter, half, centre, record)``."""

    def __init__(self) -> None:
        self.heap: list = []
        self.counter = 0

    def __len__(self) -> int:
        return len(self.heap)

    def push(self, bound: float, half: float, centre: np.ndarray, record: Any,
             counter: int | None = None) -> None:
        """Queue a box (``counter``: its place among equal keys, for a resumed box)."""
        self.counter = self.counter + 1 if counter is None else max(self.counter, counter)
        heapq.heappush(self.heap, (-bound, self.counter if counter is None else counter, half,
                                   centre, record))

    def top(self) -> float:
        """The largest bound of an open box (``-inf`` when none is open)."""
        return -self.heap[0][0] if self.heap else -math.inf

    def pop(self) -> tuple[float, float, np.ndarray, Any]:
        """The next box to expand: ``(bound, half, centre, record)``."""
        neg, _, half, centre, record = heapq.heappop(self.heap)
        return -neg, half, centre, record

    def moved(self, best_w: np.ndarray) -> None:
        """The incumbent moved to ``best_w`` (the order does not depend on it)."""

    #: where an item holds (-bound, counter, half, centre)
    _AT = (0, 1, 2, 3)

    def boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The open boxes: ``bound (K,), half (K,), centre (K, 3)`` float64 and their
        queue counters (K,) int64."""
        k, (b, o, h, c) = len(self.heap), self._AT
        bound = np.fromiter((-it[b] for it in self.heap), np.float64, k)
        half = np.fromiter((it[h] for it in self.heap), np.float64, k)
        centre = np.array([it[c] for it in self.heap], np.float64).reshape(k, 3)
        order = np.fromiter((it[o] for it in self.heap), np.int64, k)
        return bound, half, centre, order


class _FarthestFirst(_BestFirst):
    """The open boxes, farthest first: the box whose farthest corner is farthest from the
    incumbent (ties: the higher bound, then the earlier queued). The order's keys are
    recomputed when the incumbent moves; the largest bound is kept in a second heap
    (entries of boxes already expanded are dropped lazily), so :meth:`top` stays the
    largest bound of an open box, as the stop rule needs."""

    _AT = (1, 2, 3, 4)  # items: (-far, -bound, counter, half, centre, record)

    def __init__(self, best_w: np.ndarray) -> None:
        super().__init__()
        self.best_w = np.asarray(best_w, np.float64).copy()
        self.bounds: list = []  # (-bound, counter) of every box pushed, open or not
        self.open: set[int] = set()

    def _far(self, half: float, centre: np.ndarray) -> float:
        corner = np.abs(centre - self.best_w) + half
        return float(np.sqrt(np.dot(corner, corner)))

    def push(self, bound: float, half: float, centre: np.ndarray, record: Any,
             counter: int | None = None) -> None:
        self.counter = self.counter + 1 if counter is None else max(self.counter, counter)
        c = self.counter if counter is None else counter
        heapq.heappush(self.heap, (-self._far(half, centre), -bound, c, half, centre, record))
        heapq.heappush(self.bounds, (-bound, c))
        self.open.add(c)

    def top(self) -> float:
        while self.bounds and self.bounds[0][1] not in self.open:
            heapq.heappop(self.bounds)
        return -self.bounds[0][0] if self.bounds else -math.inf

    def pop(self) -> tuple[float, float, np.ndarray, Any]:
        _, neg, counter, half, centre, record = heapq.heappop(self.heap)
        self.open.discard(counter)
        return -neg, half, centre, record

    def moved(self, best_w: np.ndarray) -> None:
        self.best_w = np.asarray(best_w, np.float64).copy()
        self.heap = [(-self._far(it[3], it[4]),) + it[1:] for it in self.heap]
        heapq.heapify(self.heap)


# ----------------------------------------------------------------------------- control
@dataclass(frozen=True)
class Progress:
    """A running search's figures (what :attr:`SearchControl.progress` is given).

    Attributes:
        seconds: search time so far, s (every run of a resumed search).
        iterations: boxes expanded so far.
        bound_evaluations: bounds computed so far.
        lower: the incumbent's value (the contrast at ``omega``).
        upper: a valid upper bound of the objective over the ball.
        rel_gap: ``(upper - lower) / |lower|``.
        certified_radius: rad/s, :func:`certified_radius` of the open boxes now.
        open_boxes: boxes in the queue.
        omega: (3,) float64, the incumbent, rad/s.
        final: the search has ended (the last report).
    """

    seconds: float
    iterations: int
    bound_evaluations: int
    lower: float
    upper: float
    rel_gap: float
    certified_radius: float
    open_boxes: int
    omega: np.ndarray
    final: bool = False

    def as_dict(self) -> dict:
        """JSON-ready (non-finite numbers as None)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None
        return {"seconds": self.seconds, "iterations": self.iterations,
                "bound_evaluations": self.bound_evaluations, "lower": num(self.lower),
                "upper": num(self.upper), "rel_gap": num(self.rel_gap),
                "certified_radius": num(self.certified_radius), "open_boxes": self.open_boxes,
                "omega": [float(v) for v in self.omega], "final": self.final}


@dataclass(frozen=True)
class SearchControl:
    """What a caller asks of a long search besides its budget (all optional).

    Attributes:
        progress: called with a :class:`Progress` every ``progress_every`` seconds (read
            between steps) and once at the end (``final``).
        progress_every: seconds between progress reports (> 0).
        checkpoint: a path: the search's :class:`~cm_bnb_ros.core.search.checkpoint.SearchState`
            is saved there every ``checkpoint_every`` seconds and when the search ends
            (whatever its status), so :func:`~cm_bnb_ros.core.search.checkpoint.load_checkpoint`
            and ``resume`` continue it.
        checkpoint_every: seconds between checkpoints (> 0).
        resume: a loaded state: the search continues it (no primal heuristics, no root
            bound: the incumbent, the boxes and the counters are the state's).
        stop: polled between steps; once it returns True the search ends with status
            ``interrupted`` (e.g. set by a SIGINT/SIGTERM handler).
    """

    progress: Callable[[Progress], None] | None = None
    progress_every: float = 1.0
    checkpoint: str | os.PathLike | None = None
    checkpoint_every: float = 60.0
    resume: SearchState | None = None
    stop: Callable[[], bool] | None = None

    def __post_init__(self) -> None:
        for name in ("progress_every", "checkpoint_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, Real) or not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"must be a positive number of seconds; got {v!r}", key=name)


#: The clock of :func:`solve_bnb`'s time limit, seconds (a module attribute, so that the
#: tests can run a search on a clock of their own).
_clock: Callable[[], float] = time.perf_counter


def solve_bnb(problem: Problem, config: BnBConfig, init: ArrayLike | None = None,
              callback: Callable[[int, float, float], None] | None = None, *,
              engine: Callable[[Problem, BnBConfig], Engine] = cpu_engine,
              control: SearchControl | None = None) -> SolveResult:
    """Globally maximise the contrast over ``|omega| <= r_max`` by branch-and-bound.

    Each step pops up to ``batch`` open boxes (the engine's
    :attr:`~cm_bnb_ros.core.search.engine.Engine.batch`; fewer near the iteration budget)
    whose bound still exceeds the incumbent by more than the tolerance, in the order of
    ``config.order`` (best first: highest bound; farthest first: farthest from the
    incumbent), values the best of their centres (projected onto the ball) as a candidate
    incumbent, and bounds their children that meet the ball in one engine call, each
    bound capped by its parent's; a child is queued unless it cannot beat the incumbent by
    more than the tolerance (a popped box that no longer can is discarded). The search
    stops when no open box can (``optimal``), at a limit, or on request.

    Time limit: the clock is read before each step and, by the CPU engines, before each
    child's bound (the costly step: one bound is a pass over all events; the CUDA engine
    bounds a step's children in one launch and reads it between steps). Children left
    unbounded when the limit has passed are queued with their parent's bound (valid for
    them: a child's maximum is at most its parent's) and the search stops with status
    ``time_limit``; so ``upper_bound`` stays valid over the whole ball, and the search ends
    at most one child bound (with ``threads = T``: the T bounds running side by side; or
    one step's classification and centre values; on a search farm, one request) after the
    limit; ``extra["unbounded_children"]`` counts those children. The pair-coupled bound
    (``pair_radius``), the one that can take seconds, reads the clock between its tiles and
    is abandoned once the limit has passed (the box keeps its other bounds;
    ``extra["pair_bounds_abandoned"]``), so it overruns by one tile at most. With
    ``control.resume`` the limits are this run's: ``time_limit`` seconds and
    ``max_iterations`` boxes more.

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
        control: :class:`SearchControl`: progress reports, checkpoints, resuming, stop.

    Returns:
        :class:`SolveResult` with ``method`` ``"bnb"`` (discrete) or ``"bnb-continuous"``;
        ``seconds`` and the counters cover every run of a resumed search; ``extra`` holds
        ``objective_evaluations``, ``queue_size``, ``root_upper_bound``,
        ``heuristic_seconds``, ``rel_gap``, ``unbounded_children``, ``certified_radius``
        (rad/s: no angular velocity farther than it from ``omega`` beats it by more than
        the tolerance; 0 when certified; :func:`certified_radius`), ``order``, ``runs``,
        ``run_seconds`` (this run) and the engine's keys (CPU: ``pair_bounds``,
        ``pair_bounds_abandoned``; CUDA: ``device``, ``launches``, ``steps``, ``profile``).

    Raises:
        InputError: a bad ``init`` (or an engine that cannot take the problem), a
            checkpoint that cannot be written.
        ConfigError: an engine's device is not usable.
    """
    clock = _clock
    t_start = clock()
    control = control or SearchControl()
    r_max = float(config.r_max)
    r2 = r_max * r_max
    tol = config.tolerance
    eng = engine(problem, config)
    deadline = Deadline(clock, t_start, config.time_limit)
    resume = control.resume
    key = search_key(problem, config) if (control.checkpoint is not None or resume) else {}

    root_node = eng.expand(eng.root(), np.zeros(3), r_max)
    if resume is None:
        best_w, best, n_obj = seed_incumbent(problem, config, eng, root_node, init, t_start,
                                             clock=clock)
        heuristic_s = clock() - t_start
    else:
        best_w, best = np.asarray(resume.best_w, np.float64).copy(), float(resume.best)
        n_obj, heuristic_s = resume.objective_evaluations, resume.heuristic_seconds
    queue = (_BestFirst() if config.order == "best-first"
             else _FarthestFirst(np.asarray(best_w, np.float64)))
    done_before = resume.seconds if resume else 0.0  # search time of the earlier runs
    evals_before = resume.bound_evaluations if resume else 0
    if resume is None:
        root_ub = float(eng.children_upper([root_node], np.zeros((1, 3)), np.array([r_max]),
                                           best + tol.allowance(best), deadline, timed=False)[0])
        queue.push(root_ub, r_max, np.zeros(3), None)
        pruned_ub = -math.inf  # largest upper bound of any box discarded by the bound test
        iterations = unbounded = 0
    else:
        root_ub = resume.root_upper
        # a resumed box's record is its expansion from the root's (module checkpoint)
        for b, h, c, o in zip(resume.bound.tolist(), resume.half.tolist(), resume.centre,
                              resume.order.tolist()):
            queue.push(b, h, np.array(c, np.float64), root_node, counter=o)
        pruned_ub, iterations = resume.pruned_upper, resume.iterations
        unbounded = resume.unbounded_children
    runs = resume.runs + 1 if resume else 1
    start_iterations = iterations
    late = False  # the time limit passed during a step
    status = Status.OPTIMAL

    def state() -> SearchState:
        bound, half, centre, order = queue.boxes()
        return SearchState(bound=bound, half=half, centre=centre, order=order,
                           best_w=np.asarray(best_w, np.float64).copy(), best=float(best),
                           pruned_upper=pruned_ub, root_upper=root_ub, iterations=iterations,
                           bound_evaluations=evals_before + eng.evaluations,
                           objective_evaluations=n_obj, unbounded_children=unbounded,
                           seconds=done_before + clock() - t_start,
                           heuristic_seconds=heuristic_s, runs=runs, key=key)

    def radius_now() -> float:
        bound, half, centre, _ = queue.boxes()
        keep = ~np.array([tol.certifies(best, b) for b in bound.tolist()], bool)
        return _radius(np.asarray(best_w, np.float64), r_max, centre[keep], half[keep])

    def report(final: bool) -> None:
        upper_now = max(queue.top(), pruned_ub, best)
        control.progress(Progress(
            seconds=done_before + clock() - t_start, iterations=iterations,
            bound_evaluations=evals_before + eng.evaluations, lower=float(best),
            upper=float(upper_now), rel_gap=_rel_gap(best, upper_now),
            certified_radius=radius_now(), open_boxes=len(queue),
            omega=np.asarray(best_w, np.float64).copy(), final=final))

    next_report = clock() + control.progress_every
    next_save = clock() + control.checkpoint_every
    while queue:
        if tol.certifies(best, queue.top()):
            break
        if iterations - start_iterations >= config.max_iterations:
            status = Status.ITERATION_LIMIT
            break
        if late or deadline.passed():
            status = Status.TIME_LIMIT
            break
        if control.stop is not None and control.stop():
            status = Status.INTERRUPTED
            break
        room = min(eng.batch, config.max_iterations - (iterations - start_iterations))
        boxes = []  # (bound, half, centre, parent record)
        while len(boxes) < room and queue and not tol.certifies(best, queue.top()):
            box = queue.pop()
            if tol.certifies(best, box[0]):  # farthest first: a box the incumbent now prunes
                pruned_ub = max(pruned_ub, box[0])
                continue
            boxes.append(box)
        if not boxes:
            continue
        iterations += len(boxes)
        nodes, points, inside = [], [], []
        for _, half, centre, parent in boxes:
            nodes.append(root_node if parent is None else eng.expand(parent, centre, half))
            inside.append(float(np.dot(centre, centre)) <= r2)
            points.append(centre if inside[-1] else _to_ball(centre, r_max))
        k, v, n = eng.best_point(nodes, np.array(points), inside, best)
        n_obj += n
        if v > best:
            best, best_w = v, np.array(points[k], np.float64)
            queue.moved(best_w)
        # the children that meet the ball, each with its parent's bound
        kids: list = []  # (centre, half, parent bound, parent node)
        for (ub, half, centre, _), node in zip(boxes, nodes):
            h2 = half * 0.5
            cc = centre + _OFFSETS * h2
            gap_out = np.maximum(np.abs(cc) - h2, 0.0)
            kids.extend((cc[j], h2, ub, node) for j in range(8)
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
                queue.push(b, h2, c, node)
        if callback is not None:
            callback(iterations, best, queue.top() if queue else best)
        now = clock()
        if control.progress is not None and now >= next_report:
            report(False)
            next_report = clock() + control.progress_every
        if control.checkpoint is not None and now >= next_save:
            save_checkpoint(control.checkpoint, state())
            next_save = clock() + control.checkpoint_every
    top = queue.top()
    upper = max(top, pruned_ub, best)
    best_w = np.asarray(best_w, np.float64)
    radius = radius_now()
    if control.checkpoint is not None:
        save_checkpoint(control.checkpoint, state())
    if control.progress is not None:
        report(True)
    run_s = clock() - t_start
    return SolveResult(
        omega=np.asarray(best_w, np.float64).copy(), contrast=float(best), upper_bound=float(upper),
        gap=float(upper - best), status=status, iterations=iterations,
        bound_evaluations=evals_before + eng.evaluations, n_events=problem.n_events,
        n_total=problem.n_total, seconds=done_before + run_s,
        method="bnb" if config.objective == "discrete" else "bnb-continuous",
        objective=config.objective,
        extra={"objective_evaluations": n_obj, "queue_size": len(queue),
               "root_upper_bound": root_ub, "heuristic_seconds": heuristic_s,
               "rel_gap": _rel_gap(best, upper), "unbounded_children": unbounded,
               "certified_radius": radius, "order": config.order, "runs": runs,
               "run_seconds": run_s, **eng.extra()},
    )
