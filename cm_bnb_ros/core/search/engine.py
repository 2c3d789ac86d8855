"""What the branch-and-bound driver asks of a bounder: the :class:`Engine` interface, and
the two CPU engines (CMBnB1 :class:`ContinuousEngine`, CMBnB2 :class:`DiscreteEngine`).

:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` is one driver for every device. Each step it
pops up to :attr:`Engine.batch` boxes of highest upper bound from its queue, asks the
engine for the best of their centres (:meth:`Engine.best_point`) and for the bounds of
all their children that meet the ball in one call (:meth:`Engine.children_upper`). Where
the bounds are computed, and how many at once, is the engine's concern:

* the CPU engines here expand one box per step (``batch = 1``: best first, exactly
  Algorithm 1) and bound its children one after the other, reading the clock before each
  (so a search ends at most one bound after its time limit);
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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Protocol, Sequence

import numpy as np

from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
from cm_bnb_ros.core.bounds.discrete import IncrementalDiscreteBounder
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
    """One box per step; its children bounded one by one, the clock read before each."""

    batch = 1
    evaluations: int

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
        out = np.full(len(nodes), np.nan)
        for m, node in enumerate(nodes):
            if timed and deadline.passed():
                break  # no time for this box's bound (nor the rest)
            out[m] = self.upper(node, centres[m], float(halves[m]), target, deadline)
        return out


class ContinuousEngine(_CpuEngine):
    """CMBnB1 on the CPU: per box the mass-coupled (or, ``mass_bound=False``, the paper's
    plain) per-event bound of :mod:`~cm_bnb_ros.core.bounds.continuous`; on small boxes
    also the second-order bound (``taylor_radius``); and (``pair_radius``) the pair-coupled
    sum of squares where the others do not prune; the smallest is kept."""

    taylor: TaylorBounder | None = None  # the second-order bound
    _taylor_half = 0.0  # boxes up to this half-width (rad/s) also get it
    pairs: PairBounder | None = None  # the pair-coupled sum of squares
    _pair_half = 0.0  # boxes up to this half-width (rad/s) also get it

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

    def upper(self, node, centre: np.ndarray, half: float, target: float = -math.inf,
              deadline: Deadline | None = None) -> float:
        """One box's bound (the costly pair-coupled bound is skipped once the others reach
        ``target``, and abandoned past ``deadline``)."""
        ub = math.inf
        if self.taylor is not None and half <= self._taylor_half:
            ub = self.taylor.upper(centre, half)
            if half <= 0.25 * self._taylor_half and math.isfinite(ub):
                return ub  # on the smallest boxes the second-order bound alone (far tighter)
        parts = self.bounder.parts(centre, half)
        ub = min(ub, parts.upper)
        if self.pairs is not None and half <= self._pair_half and ub > target:
            sos = (self.pairs.sos(centre, half) if deadline is None  # inf if abandoned
                   else self.pairs.sos(centre, half, deadline.at, deadline.clock))
            if sos < parts.sos:  # both bound S over the box; mean_lo bounds the mean
                ub = min(ub, self.bounder.contrast_bound(sos, parts.mean_lo))
        return ub

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        return continuous_contrast(self.problem, w, self.config.sigma, self.config.truncate)

    def extra(self) -> dict:
        return {"pair_bounds": self.pairs.evaluations if self.pairs is not None else 0,
                "pair_bounds_abandoned": self.pairs.abandoned if self.pairs is not None else 0}


class DiscreteEngine(_CpuEngine):
    """CMBnB2 on the CPU: the sure/maybe bound with each box's classification inherited by
    its children (:class:`~cm_bnb_ros.core.bounds.discrete.IncrementalDiscreteBounder`)."""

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

    def upper(self, node, centre: np.ndarray, half: float, target: float = -math.inf,
              deadline: Deadline | None = None) -> float:
        return self.bounder.child_upper(node, centre, half)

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
