"""What the branch-and-bound driver asks of a bounder: the :class:`Engine` interface, and
the two CPU engines (CMBnB1 :class:`ContinuousEngine`, CMBnB2 :class:`DiscreteEngine`).

:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` is one driver for every device. Each step it
pops up to :attr:`Engine.batch` boxes of highest upper bound from its queue, asks the
engine for the best of their centres (:meth:`Engine.best_point`) and for the bounds of
all their children that meet the ball in one call (:meth:`Engine.children_upper`). Where
the bounds are computed, and how many at once, is the engine's concern:

* the CPU engines here expand one box per step (``batch = 1``: best first, exactly
  Algorithm 1) and bound its children as one batch: on ``BnBConfig.threads`` threads of
  this process (the kernels release the GIL; each thread has its own scratch, and the
  batch's shared per-event set-up -- the cone tables of its half-widths -- is computed
  once), each box's bound the same to the bit as alone. The clock is read before each box
  is started (:func:`~cm_bnb_ros.core.bounds.geometry._map_boxes`); once the limit has
  passed no box is started and the batch returns when the boxes already started finish.
  So a search ends at most one box bound after its time limit: one bound with one thread,
  and with ``T`` threads the ``T`` bounds in flight, which run side by side (about one
  bound's time, at most the slowest of them);
* :class:`~cm_bnb_ros.core.bounds.cuda.CudaEngine` expands ``batch / 8`` boxes per step
  and bounds all their children in one device launch (the clock is read between steps).

An engine is made by a factory ``engine(problem, config)`` (its class, or
:func:`cpu_engine`, the default of ``solve_bnb``), inside the solve's time. Besides the
driver's calls it gives :meth:`Engine.value` (the exact objective at a point, for the
primal heuristics of :mod:`cm_bnb_ros.core.search.multistart`), :attr:`Engine.evaluations`
(bounds computed) and :meth:`Engine.extra` (its keys of the result's ``extra``).

Nodes: :meth:`Engine.expand` turns a popped box into the engine's record of it (whatever
its children's bounds reuse: the discrete engine's sure/maybe classification; ``None``
elsewhere); the driver only hands records back to the engine.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Protocol, Sequence

import numpy as np

from cm_bnb_ros.core.bounds.continuous import ContinuousBounder, _Cones
from cm_bnb_ros.core.bounds.discrete import IncrementalDiscreteBounder
from cm_bnb_ros.core.bounds.geometry import _check_box, _check_boxes, _map_boxes
from cm_bnb_ros.core.bounds.pairs import PairBounder
from cm_bnb_ros.core.bounds.taylor import TaylorBounder
from cm_bnb_ros.core.model.images import continuous_contrast, discrete_contrast
from cm_bnb_ros.core.model.problem import Problem

if TYPE_CHECKING:
    from cm_bnb_ros.core.search.bnb import BnBConfig

__all__ = ["Deadline", "Engine", "ContinuousEngine", "DiscreteEngine", "cpu_engine"]


@dataclass(frozen=True)
class Deadline:
    """A solve's time limit: ``limit`` seconds from ``start`` on ``clock`` (seconds)."""

    clock: Callable[[], float]
    start: float
    limit: float

    def passed(self) -> bool:
        """Tell whether the limit has passed, reading the clock once."""
        return self.clock() - self.start > self.limit

    @property
    def at(self) -> float:
        """The time (on ``clock``) at which the limit passes."""
        return self.start + self.limit


class Engine(Protocol):
    """The bounder interface of :func:`~cm_bnb_ros.core.search.bnb.solve_bnb` (see the
    module docstring). Boxes are cubes ``centre + [-half, half]^3``, rad/s."""

    #: boxes the driver expands per step (>= 1; 1: best first, one box at a time)
    batch: int
    #: upper bounds computed so far (the result's ``bound_evaluations``)
    evaluations: int

    def root(self) -> Any:
        """The record the root box is expanded from."""

    def expand(self, parent: Any, centre: np.ndarray, half: float) -> Any:
        """The record of a popped box (``parent``: the record of the box it was split from)."""

    def value(self, node: Any, w: np.ndarray, in_box: bool) -> float:
        """The exact objective at a point ``w`` (3,) of the ball; ``in_box``: ``w`` lies in
        ``node``'s box (the engine may then reuse the record)."""

    def best_point(self, nodes: Sequence[Any], points: np.ndarray, inside: Sequence[bool],
                   best: float) -> tuple[int, float, int]:
        """The candidate among ``points`` (K, 3) (the popped boxes' centres, projected onto
        the ball; ``inside[k]``: ``points[k]`` is box ``k``'s own centre) that may beat the
        incumbent value ``best``: ``(k, value, evaluations)``, ``value`` the exact
        objective at ``points[k]`` (``-inf`` when none can beat ``best``), ``evaluations``
        the objective evaluations made (all counted in ``objective_evaluations``)."""

    def children_upper(self, nodes: Sequence[Any], centres: np.ndarray, halves: np.ndarray,
                       target: float, deadline: Deadline, timed: bool = True) -> np.ndarray:
        """float64 (M,): an upper bound of the objective over each box ``centres[m] +
        [-halves[m], halves[m]]^3`` (``nodes[m]``: the record of the box it was split
        from). ``target``: the value at or below which the search prunes a box (an engine
        may stop tightening a bound once it is reached). ``timed``: an engine that reads the
        clock between bounds may leave boxes unbounded once ``deadline`` has passed: NaN
        (the driver gives them their parent's bound); with ``timed=False`` it bounds all.
        ``deadline`` also limits bounds that give up when late (they stay valid)."""

    def extra(self) -> dict:
        """The engine's keys of the result's ``extra`` (JSON-ready)."""


class _CpuEngine:
    """One box per step; its children bounded as one batch on ``config.threads`` threads
    (module docstring), the clock read before each box is started.

    A subclass gives :meth:`upper` (one box's bound on the calling thread's lane:
    :meth:`_lane_index`), :meth:`_make_lane` (lane ``k``'s own bounders or scratch, made in
    the calling thread before a batch starts) and may give :meth:`_prepare` (the batch's
    shared set-up)."""

    batch = 1
    evaluations: int

    def __init__(self, threads: int) -> None:
        self.threads = int(threads)
        self._tls = threading.local()
        self._lanes: list = []

    def _lane_index(self) -> int:
        """The lane of the calling thread (0 outside a batch's threads)."""
        return getattr(self._tls, "lane", 0)

    def _lane(self, k: int):
        """Lane ``k`` (made on first use, in the calling thread)."""
        while len(self._lanes) <= k:
            self._lanes.append(self._make_lane(len(self._lanes)))
        return self._lanes[k]

    def _make_lane(self, k: int):
        raise NotImplementedError

    def _prepare(self, halves: np.ndarray) -> None:
        """Compute what the batch's boxes share (nothing by default)."""

    def _done(self) -> None:
        """Drop what :meth:`_prepare` made."""

    def upper(self, node, centre: np.ndarray, half: float, target: float,
              deadline: Deadline) -> float:
        raise NotImplementedError

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        raise NotImplementedError

    def best_point(self, nodes, points, inside, best):
        k, best_v = -1, -math.inf
        for i, node in enumerate(nodes):
            v = self.value(node, points[i], bool(inside[i]))
            if v > best_v:
                k, best_v = i, v
        return k, best_v, len(nodes)

    def children_upper(self, nodes, centres, halves, target, deadline, timed=True):
        """The children's bounds as one batch (see :meth:`Engine.children_upper`): each box
        by :meth:`upper` on a thread of this process, its own lane; NaN for a box not
        started once ``deadline`` has passed (``timed``)."""
        m = len(nodes)
        out = np.full(m, np.nan)
        if m == 0:
            return out
        centres, halves = _check_boxes(centres, halves)
        lanes = max(1, min(self.threads, m))
        for k in range(lanes):
            self._lane(k)
        self._prepare(halves)

        def work(lane: int, k: int) -> None:
            self._tls.lane = lane
            try:
                out[k] = self.upper(nodes[k], centres[k], float(halves[k]), target, deadline)
            finally:
                self._tls.lane = 0

        try:
            _map_boxes(m, lanes, work, deadline.passed if timed else None)
        finally:
            self._done()
        return out


class _ContinuousLane:
    """One thread's share of the continuous engine: the scratch of the mass-coupled and
    second-order bounders (``index`` into their lanes), its own pair bounder, and counts."""

    __slots__ = ("index", "pairs", "n_parts", "n_taylor", "n_floored")

    def __init__(self, index: int, pairs: PairBounder | None) -> None:
        self.index = index
        self.pairs = pairs
        self.n_parts = 0
        self.n_taylor = 0  # second-order bounds, those settled by their floor included
        self.n_floored = 0  # second-order bounds settled by their floor (no pixel loop)


class ContinuousEngine(_CpuEngine):
    """CMBnB1 on the CPU: per box the mass-coupled (or, ``mass_bound=False``, the paper's
    plain) per-event bound of :mod:`~cm_bnb_ros.core.bounds.continuous`; on small boxes
    also the second-order bound (``taylor_radius``); and (``pair_radius``) the pair-coupled
    sum of squares where the others do not prune; the smallest is kept. A step's children
    are bounded on ``config.threads`` threads (:class:`_CpuEngine`).

    Where both the mass-coupled and the second-order bound are taken (half-widths in
    ``(taylor_half / 4, taylor_half]``), the mass-coupled one comes first and the
    second-order one is computed only if its floor
    (:meth:`~cm_bnb_ros.core.bounds.taylor.TaylorBounder.floor`, a lower bound of it from
    the events' expansions, no pixel loop) is below it: otherwise the second-order bound
    cannot be the smaller, and the box's bound is the mass-coupled one, as it would be
    after computing both. The same bound, to the bit; counted as both evaluations
    (:attr:`floored`: how many second-order bounds their floor settled)."""

    taylor: TaylorBounder | None = None  # the second-order bound
    _taylor_half = 0.0  # boxes up to this half-width (rad/s) also get it
    pairs: PairBounder | None = None  # the pair-coupled sum of squares (lane 0's)
    _pair_half = 0.0  # boxes up to this half-width (rad/s) also get it

    def __init__(self, problem: Problem, config: BnBConfig) -> None:
        super().__init__(config.threads)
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
            self.pairs = self._new_pairs()
            self._pair_half = config.pair_radius * config.sigma / typical
        self._cones: _Cones | None = None
        self._lane(0)

    def _new_pairs(self) -> PairBounder:
        c = self.config
        return PairBounder(self.problem, sigma=c.sigma, truncate=c.truncate, tile=c.pair_tile)

    def _make_lane(self, k: int) -> _ContinuousLane:
        self.bounder._lane(k)
        if self.taylor is not None:
            self.taylor._lane(k)
        pairs = self.pairs if k == 0 else (self._new_pairs() if self.pairs is not None else None)
        return _ContinuousLane(k, pairs)

    def _prepare(self, halves: np.ndarray) -> None:
        self._cones = _Cones(self.problem.t, np.unique(halves))

    def _done(self) -> None:
        self._cones = None

    @property
    def evaluations(self) -> int:
        return sum(ln.n_parts + ln.n_taylor + (ln.pairs.evaluations if ln.pairs is not None else 0)
                   for ln in self._lanes)

    @property
    def floored(self) -> int:
        """Second-order bounds settled by their floor (counted in :attr:`evaluations`)."""
        return sum(ln.n_floored for ln in self._lanes)

    def root(self):
        return None

    def expand(self, parent, centre: np.ndarray, half: float):
        return None

    def upper(self, node, centre: np.ndarray, half: float, target: float = -math.inf,
              deadline: Deadline | None = None) -> float:
        """One box's bound (the costly pair-coupled bound is skipped once the others reach
        ``target``, and abandoned past ``deadline``), on the calling thread's lane."""
        c, half = _check_box(centre, half)
        lane = self._lanes[self._lane_index()]
        taylor = self.taylor is not None and half <= self._taylor_half
        if taylor and half <= 0.25 * self._taylor_half:
            lane.n_taylor += 1
            ub = self.taylor._upper_on(self.taylor._lanes[lane.index], c, half)
            if math.isfinite(ub):
                return ub  # on the smallest boxes the second-order bound alone (far tighter)
            taylor = False  # inf: the mass-coupled bound is the box's
        cones = self._cones if self._cones is not None else _Cones(self.problem.t, (half,))
        lane.n_parts += 1
        parts = self.bounder._parts_on(self.bounder._lanes[lane.index], c, half, cones)
        ub = parts.upper
        if taylor:  # the smaller of both; the second-order one only where its floor allows
            lane.n_taylor += 1
            if self.taylor._settles(c, half, ub):
                lane.n_floored += 1  # its bound >= its floor >= ub: the minimum is ub
            else:
                ub = min(self.taylor._upper_on(self.taylor._lanes[lane.index], c, half), ub)
        if lane.pairs is not None and half <= self._pair_half and ub > target:
            sos = (lane.pairs.sos(c, half) if deadline is None  # inf if abandoned
                   else lane.pairs.sos(c, half, deadline.at, deadline.clock))
            if sos < parts.sos:  # both bound S over the box; mean_lo bounds the mean
                ub = min(ub, self.bounder.contrast_bound(sos, parts.mean_lo))
        return ub

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        return continuous_contrast(self.problem, w, self.config.sigma, self.config.truncate)

    def extra(self) -> dict:
        pairs = [ln.pairs for ln in self._lanes if ln.pairs is not None]
        return {"pair_bounds": sum(pb.evaluations for pb in pairs),
                "pair_bounds_abandoned": sum(pb.abandoned for pb in pairs)}


class DiscreteEngine(_CpuEngine):
    """CMBnB2 on the CPU: the sure/maybe bound with each box's classification inherited by
    its children (:class:`~cm_bnb_ros.core.bounds.discrete.IncrementalDiscreteBounder`).
    A step's children are bounded on ``config.threads`` threads, each with its own bounder
    (lane 0's is :attr:`bounder`, which also expands the boxes and values the centres; a
    record is only read by the children's bounds)."""

    def __init__(self, problem: Problem, config: BnBConfig) -> None:
        super().__init__(config.threads)
        self.problem = problem
        self.bounder = IncrementalDiscreteBounder(problem)
        self._lane(0)

    def _make_lane(self, k: int) -> IncrementalDiscreteBounder:
        return self.bounder if k == 0 else IncrementalDiscreteBounder(self.problem)

    @property
    def evaluations(self) -> int:
        return sum(b.evaluations for b in self._lanes)

    def root(self):
        return self.bounder.root_record()

    def expand(self, parent, centre: np.ndarray, half: float):
        return self.bounder.expand(parent, centre, half)

    def upper(self, node, centre: np.ndarray, half: float, target: float = -math.inf,
              deadline: Deadline | None = None) -> float:
        return self._lanes[self._lane_index()].child_upper(node, centre, half)

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        if in_box:
            return self.bounder.centre_contrast(node, w)
        return discrete_contrast(self.problem, w)

    def extra(self) -> dict:
        return {"pair_bounds": 0, "pair_bounds_abandoned": 0}  # CMBnB1's bound only


def cpu_engine(problem: Problem, config: BnBConfig) -> ContinuousEngine | DiscreteEngine:
    """The CPU engine of ``config.objective`` (the default of ``solve_bnb``)."""
    if config.objective == "continuous":
        return ContinuousEngine(problem, config)
    return DiscreteEngine(problem, config)
