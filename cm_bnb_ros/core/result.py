"""What a solve returns, and what a window's answer is: one status vocabulary for all.

* :class:`Status` -- every status a solve or a window can end with (a ``StrEnum``: its
  members compare equal to, and print as, the strings written in every output).
* :class:`Tolerance` -- what "certified" means: the one rule every caller asks (the BnB's
  stop test, the node's certificate, the reports' tallies).
* :class:`SolveResult` -- the outcome of one solve of a
  :class:`~cm_bnb_ros.core.model.problem.Problem` (BnB or local), from the core.
* :class:`WindowResult` -- the answer for one window of a recording: the window's
  identity plus the numbers of its :class:`SolveResult` (or why there are none), the
  method's own objective at the estimate (and at the initial incumbent) and the
  estimate's covariance. It is the one result type that the pipeline hands to every
  output: the CLI's JSON, the MCAP/CSV results (:mod:`cm_bnb_ros.io.results`) and the
  node's messages (estimate, covariance, certificate).

This module imports nothing of the solver, so every layer can use it (it breaks the old
``bnb`` <-> ``local`` import circle).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from cm_bnb_ros.errors import InputError

__all__ = ["Status", "Tolerance", "SolveResult", "WindowResult"]


class Status(StrEnum):
    """How a solve or a window ended (the value is the string every output writes)."""

    #: BnB: the gap is within the tolerance (a certified global optimum).
    OPTIMAL = "optimal"
    #: BnB: stopped by its box budget; the best point so far and a valid upper bound.
    ITERATION_LIMIT = "iteration_limit"
    #: BnB: stopped by its time limit; the best point so far and a valid upper bound.
    TIME_LIMIT = "time_limit"
    #: BnB: stopped on request (a signal, a caller's stop); the best point so far and a
    #: valid upper bound (a checkpoint, where one was asked for, resumes it).
    INTERRUPTED = "interrupted"
    #: Local method: met its convergence test (certifies nothing global).
    CONVERGED = "converged"
    #: Local method: stopped before its convergence test held.
    NOT_CONVERGED = "not_converged"
    #: Window not solved: too few events (no estimate).
    SKIPPED = "skipped"
    #: Window not solved: the solver or its worker failed (no estimate; see ``error``).
    ERROR = "error"
    #: Window not solved: it lost events over more than ``max_loss`` of its span (no
    #: estimate; ``lost_packets`` / ``lost_ns`` say how much, ``error`` why).
    INCOMPLETE = "incomplete"

    @property
    def solved(self) -> bool:
        """Whether a result with this status carries an estimate."""
        return self not in (Status.SKIPPED, Status.ERROR, Status.INCOMPLETE)

    @property
    def certified(self) -> bool:
        """Whether the status certifies a global optimum (only :attr:`OPTIMAL`)."""
        return self is Status.OPTIMAL

    @property
    def level(self) -> int:
        """diagnostic_msgs level: 0 OK (optimal / converged), 2 ERROR, 1 WARN otherwise."""
        if self in (Status.OPTIMAL, Status.CONVERGED):
            return 0
        if self is Status.ERROR:
            return 2
        return 1


@dataclass(frozen=True)
class Tolerance:
    """A BnB's tolerances and the one rule that says whether a gap is certified.

    A point of value ``C`` with an upper bound ``U`` over the searched ball is certified
    (status ``optimal``) when ``U - C <= max(tol, rel_tol * |C|)``: no angular velocity in
    the ball beats it by more than the allowance. The values are taken as given (their
    checks are :func:`cm_bnb_ros.core.checks.check_tolerances`, run by the configs).

    Attributes:
        tol: absolute tolerance on the objective (>= 0).
        rel_tol: relative tolerance, a fraction of ``|C|`` (>= 0; 0.01: a 1 % gap).
    """

    tol: float
    rel_tol: float

    def allowance(self, value: float) -> float:
        """``max(tol, rel_tol * |value|)``: the gap allowed at an objective ``value``."""
        return max(self.tol, self.rel_tol * abs(value))

    def certifies(self, value: float, upper: float) -> bool:
        """Whether ``upper - value`` is within :meth:`allowance` of ``value``."""
        return upper - value <= self.allowance(value)


@dataclass(frozen=True)
class SolveResult:
    """Outcome of a solve (BnB or local).

    Attributes:
        omega: float64 (3,) estimated angular velocity, rad/s, camera optical frame.
        contrast: the objective at ``omega`` (discrete or continuous, per ``objective``).
        upper_bound: a valid upper bound of the objective over the ball (BnB), or NaN for
            local methods (they certify nothing).
        gap: ``upper_bound - contrast`` (NaN for local methods).
        status: :attr:`Status.OPTIMAL`, :attr:`Status.ITERATION_LIMIT`,
            :attr:`Status.TIME_LIMIT` (BnB), or :attr:`Status.CONVERGED` /
            :attr:`Status.NOT_CONVERGED` (local methods).
        iterations: boxes expanded (BnB) or optimiser iterations.
        bound_evaluations: upper-bound (BnB) or objective (local) evaluations.
        n_events: events used; n_total: events in the window before subsampling.
        seconds: wall time of the solve, s.
        method: ``"bnb"``, ``"bnb-continuous"``, ``"gd"`` or ``"rw"``.
        objective: ``"discrete"`` or ``"continuous"``.
        extra: method-specific details (JSON-ready).
    """

    omega: np.ndarray
    contrast: float
    upper_bound: float
    gap: float
    status: Status
    iterations: int
    bound_evaluations: int
    n_events: int
    n_total: int
    seconds: float
    method: str
    objective: str
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", Status(self.status))

    def to_dict(self) -> dict:
        """JSON-ready dict (``omega`` a list of 3 floats, ``status`` its string)."""
        d = asdict(self)
        d["omega"] = [float(v) for v in self.omega]
        d["status"] = str(self.status)
        return d


_INT_FIELDS = ("index", "start_ns", "end_ns", "stamp_ns", "iterations", "bound_evaluations",
               "n_events", "n_total", "lost_packets", "lost_ns")
_COUNT_FIELDS = ("index", "iterations", "bound_evaluations", "n_events", "n_total",
                 "lost_packets", "lost_ns")
_FLOAT_FIELDS = ("contrast", "upper_bound", "gap", "certified_radius", "seconds", "objective",
                 "init_objective")
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, eq=False)
class WindowResult:
    """The answer for one window (the record every output is written from).

    Attributes:
        index: window index (increasing in time).
        start_ns, end_ns: window span ``[start_ns, end_ns)``, int ns (events' clock).
        frame_id: camera frame of ``omega``.
        method: the solver method (``"bnb"``, ``"bnb-continuous"``, ``"gd"``, ``"rw"``).
        status: a :class:`Status`; :attr:`Status.SKIPPED` / :attr:`Status.ERROR` carry no
            estimate (``omega`` NaN).
        omega: float64 (3,) angular velocity, rad/s, camera optical frame (read-only).
        contrast: the discrete contrast at ``omega`` (whatever the method).
        upper_bound, gap: the BnB certificate of the method's objective (NaN for local
            methods and unsolved windows): ``gap = upper_bound - objective``.
        certified_radius: the BnB certificate in rad/s (>= 0, or NaN for local methods and
            unsolved windows): no angular velocity of the searched ball farther than it
            from ``omega`` beats the estimate's objective by more than the tolerance; 0 iff
            certified (:func:`cm_bnb_ros.core.search.bnb.certified_radius`, proof there).
        objective: the value at ``omega`` of the method's own objective: the discrete
            contrast for ``bnb`` (equal to ``contrast``), the C1 cut-Gaussian contrast for
            ``bnb-continuous`` and ``gd``, the reward ``Rw`` for ``rw``; the contrasts are
            variances of an event image, (events per pixel)^2, and so is ``Rw``'s first
            term; NaN unsolved.
        init_objective: a BnB given an initial incumbent: its objective there (projected
            onto the ball ``|omega| <= r_max``), so ``upper_bound - init_objective`` is
            the certified gap of that start point; NaN otherwise.
        iterations, bound_evaluations: search counts.
        n_events: events the solver used; n_total: events in the window before the cap.
        seconds: solve wall time, s.
        stamp_ns: stamp of the estimate, int ns; default (None) the window centre.
        capped: whether the window's events were subsampled to a cap.
        error: why the window has no estimate (``""`` otherwise).
        latency_s: from the window's completion to its result reaching the pool, s (NaN
            where not measured).
        init: the start / initial incumbent the solve was given, rad/s, or None.
        worker_pid: the worker process that solved it (0: in-process / unknown).
        image: uint8 (H, W) motion-compensated event image, when asked for, else None.
        covariance: float64 (3, 3) covariance of ``omega``, (rad/s)^2 (read-only;
            :func:`~cm_bnb_ros.pipeline.solving.curvature_covariance`), when asked for and
            defined; else None.
        lost_packets: packets the window lost (or may have: seq gaps, undecodable packets,
            damaged bag chunks in or next to its span;
            :class:`~cm_bnb_ros.pipeline.windows.WindowCutter`); lost_ns: the time of its
            span they covered, int ns (:attr:`loss_fraction`). A window that lost more than
            ``max_loss`` is :attr:`Status.INCOMPLETE`; one below it is solved, flagged by
            these, its covariance inflated.
        caught_up: solved in catch-up mode: its solve started later than the settings'
            ``catch_up_s`` after the window was complete, so no covariance was computed
            (:class:`~cm_bnb_ros.pipeline.solving.SolveSettings`).

    Equality (``==``) compares the record fields (:attr:`RECORD_FIELDS`: those an MCAP/CSV
    file keeps), NaN equal to NaN; the other fields (``objective``, ``init_objective``,
    ``covariance``, ``capped``, ``error``, ``latency_s``, ``init``, ``worker_pid``,
    ``image``, ``caught_up``) are not written to results files and do not count.
    Instances are not hashable (``omega`` and ``covariance`` are arrays); they pickle
    (spawn workers, Dask) with every field.

    Raises:
        InputError: a field of the wrong type, ``omega`` not 3 numbers, ``covariance``
            not None or a (3, 3) matrix, negative counts, a negative ``certified_radius``,
            ``end_ns < start_ns``, an unknown status.
    """

    index: int
    start_ns: int
    end_ns: int
    frame_id: str
    method: str
    status: Status
    omega: Any = _NAN3
    contrast: float = math.nan
    upper_bound: float = math.nan
    gap: float = math.nan
    certified_radius: float = math.nan
    objective: float = math.nan
    init_objective: float = math.nan
    iterations: int = 0
    bound_evaluations: int = 0
    n_events: int = 0
    n_total: int = 0
    seconds: float = 0.0
    stamp_ns: int | None = None
    capped: bool = False
    error: str = ""
    latency_s: float = math.nan
    init: tuple[float, float, float] | None = None
    worker_pid: int = 0
    image: np.ndarray | None = None
    covariance: np.ndarray | None = None
    caught_up: bool = False
    lost_packets: int = 0
    lost_ns: int = 0

    def __post_init__(self) -> None:
        if self.stamp_ns is None:
            object.__setattr__(self, "stamp_ns", self.centre_ns)
        for name in _INT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"WindowResult.{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in _COUNT_FIELDS:
            if getattr(self, name) < 0:
                raise InputError(f"WindowResult.{name} must be >= 0, got {getattr(self, name)}")
        if self.end_ns < self.start_ns:
            raise InputError(f"WindowResult: end_ns={self.end_ns} is before "
                             f"start_ns={self.start_ns}")
        for name in _FLOAT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InputError(f"WindowResult.{name} must be a number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.certified_radius < 0:
            raise InputError(f"WindowResult.certified_radius must be >= 0 rad/s or NaN, got "
                             f"{self.certified_radius!r}")
        for name in ("frame_id", "method"):
            if not isinstance(getattr(self, name), str):
                raise InputError(f"WindowResult.{name} must be a string, "
                                 f"got {getattr(self, name)!r}")
        try:
            object.__setattr__(self, "status", Status(self.status))
        except ValueError:
            raise InputError(f"WindowResult.status {self.status!r} is not one of "
                             f"{', '.join(s.value for s in Status)}") from None
        try:
            w = np.array(self.omega, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"WindowResult.omega must be 3 numbers, got "
                             f"{self.omega!r}") from None
        if w.shape != (3,):
            raise InputError(f"WindowResult.omega must be 3 numbers (wx, wy, wz), got {w.size}")
        w.setflags(write=False)
        object.__setattr__(self, "omega", w)
        if self.covariance is not None:
            try:
                c = np.array(self.covariance, dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError(f"WindowResult.covariance must be None or a (3, 3) matrix, "
                                 f"got {self.covariance!r}") from None
            if c.shape != (3, 3):
                raise InputError(f"WindowResult.covariance must be None or a (3, 3) matrix, "
                                 f"got shape {c.shape}")
            c.setflags(write=False)
            object.__setattr__(self, "covariance", c)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def solved(cls, *, index: int, start_ns: int, end_ns: int, frame_id: str,
               result: SolveResult, contrast: float, n_total: int, **kw: Any) -> WindowResult:
        """A solved window: identity plus ``result``'s numbers.

        Args:
            index: window index.
            start_ns: window start, int ns.
            end_ns: window end (exclusive), int ns.
            frame_id: camera frame of ``omega``.
            result: the solver's :class:`SolveResult`.
            contrast: the discrete contrast at ``result.omega``.
            n_total: events in the window before the cap.
            kw: ``certified_radius`` (default: ``result.extra["certified_radius"]``, NaN
                without one), ``objective``, ``init_objective``, ``covariance``,
                ``stamp_ns``, ``capped``, ``latency_s``, ``init``, ``worker_pid``, ``image``.
        """
        kw.setdefault("certified_radius", float(result.extra.get("certified_radius", math.nan)))
        return cls(index=index, start_ns=start_ns, end_ns=end_ns, frame_id=frame_id,
                   method=result.method, status=result.status, omega=result.omega,
                   contrast=float(contrast), upper_bound=float(result.upper_bound),
                   gap=float(result.gap), iterations=int(result.iterations),
                   bound_evaluations=int(result.bound_evaluations),
                   n_events=int(result.n_events), n_total=int(n_total),
                   seconds=float(result.seconds), **kw)

    # ------------------------------------------------------------------- properties
    @property
    def ok(self) -> bool:
        """Whether the window has an estimate (its status is not skipped / error)."""
        return self.status.solved

    @property
    def certified(self) -> bool:
        """Whether the estimate is a certified global optimum."""
        return self.status.certified

    @property
    def lost(self) -> bool:
        """Whether the window lost events, or may have (``lost_packets`` or ``lost_ns``)."""
        return bool(self.lost_packets or self.lost_ns)

    @property
    def loss_fraction(self) -> float:
        """``lost_ns`` over the window's span (0 .. 1; 0 for a span of no length)."""
        span = int(self.end_ns) - int(self.start_ns)
        return min(1.0, self.lost_ns / span) if span > 0 else 0.0

    @property
    def centre_ns(self) -> int:
        """The window's centre in the events' clock, ns."""
        return int(self.start_ns) + (int(self.end_ns) - int(self.start_ns)) // 2

    # ---------------------------------------------------------------- conversions
    RECORD_FIELDS = ("index", "start_ns", "end_ns", "stamp_ns", "frame_id", "omega",
                     "contrast", "upper_bound", "gap", "certified_radius", "status",
                     "iterations", "bound_evaluations", "n_events", "n_total", "seconds",
                     "method", "lost_packets", "lost_ns")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the record fields (``omega`` 3 floats, ``status`` a string)."""
        d = {name: getattr(self, name) for name in self.RECORD_FIELDS}
        d["omega"] = [float(v) for v in self.omega]
        d["status"] = str(self.status)
        return d

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WindowResult):
            return NotImplemented
        for name in self.RECORD_FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if name == "omega":
                if not np.array_equal(a, b, equal_nan=True):
                    return False
            elif isinstance(a, float):
                if not (a == b or (math.isnan(a) and math.isnan(b))):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]
