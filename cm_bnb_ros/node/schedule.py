"""When the node publishes each window, and what: deadlines, order and certificates (ROS-free).

Every complete window is solved first (the pool's in-order first solve: the fast local
path in the real-time configuration); then, as far as the pool has capacity, a global
search (anytime BnB seeded with the first estimate) may run on it. :class:`WindowBook`
keeps the windows between the two and decides, on each :meth:`WindowBook.ready` call:

* a window gets a global search only if the first :data:`SEARCH_SHARE` (half) of its
  deadline leaves the time a search takes (:attr:`WindowBook.search_wall_s`, below): a
  search holds its window, and in window order every later one, until it ends, so it
  may use only the first half of the window's time; the second half is kept for the
  first solves' hiccups (on 2 shared cores a search that could run to the deadline made
  the windows after it miss theirs);
* a window is published, in window order, as soon as its work is complete -- its first
  solve is back and no global search is pending for it -- or else once its deadline
  (``deadline_s`` after the node received the window's last event, on the node's
  monotonic clock, less one publication tick) has passed, with the best estimate available then: the global
  search's if it has finished (its incumbent is at least as good as its seed), else the
  first solve's. A window whose first solve is not back by its deadline is published
  when it comes back (a *deadline miss*); a window whose first solve failed is never
  published (no guess as a measurement) -- it is counted, and the next ones go on. Nor
  is a window that lost too much of its span (status ``incomplete``: it was not solved,
  :func:`~cm_bnb_ros.pipeline.solving.solve_job`); its certificate (status
  ``incomplete``, level WARN, with ``lost_packets`` / ``lost_ns``) is final at once and
  says so. A window that lost less is published as any other, its certificate carrying
  the loss.
* its :class:`Certificate` is final once no search is pending for it: at once, or when a
  search that outlived the deadline ends. A later certificate whose global estimate
  differs from the published one says so (``changed``); it is never republished as a
  second estimate.

The certified gap of a published estimate comes from the search's upper bound, valid over
the whole ball: ``gap = upper_bound - objective(published omega)`` (the search's result
carries both objective values: ``objective`` at its own estimate, ``init_objective`` at
its seed, the first estimate); it is certified when ``gap <= max(tol, rel_tol *
objective)`` (the settings' tolerances).

The certified radius of a published estimate (rad/s, the record's ``certified_radius``;
NaN without a search): no angular velocity of the ball farther than it from the published
omega ``w`` beats it by more than the tolerance. The search's own radius ``rho_s`` is about
its estimate ``w_s`` of value ``C_s`` (:func:`~cm_bnb_ros.core.search.bnb.certified_radius`:
every point beating ``C_s + a(C_s)``, ``a`` the allowance, lies within ``rho_s`` of
``w_s``). For the published ``w`` of value ``C`` (the search's objective there):

* certified (``U <= C + a(C)``, ``U`` the bound over the whole ball): 0, nothing beats it;
* ``w = w_s``: ``rho_s``;
* otherwise (the seed ``w`` was published and the search moved), if ``C_s + a(C_s) <= C +
  a(C)``: a point beating ``C + a(C)`` beats ``C_s + a(C_s)``, so it lies within ``rho_s``
  of ``w_s``, hence within ``rho_s + |w_s - w|`` of ``w``; and every point of the ball lies
  within ``|w| + r_max`` of ``w``, so the smaller of the two. Else the search says nothing
  about the seed's neighbourhood (its better point may be anywhere it looked): ``|w| +
  r_max``, the whole ball.

The time a search takes: the branch-and-bound stops within one child bound of its time
limit (:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` reads the clock before each bound), so a
search that runs to its limit takes ``search_limit_s`` plus a small *overrun*: that last
bound, the problem's set-up and the final contrasts in the worker, the transfers to and
from it, and up to one poll of the node. The overrun depends on the machine's load (the
worker is a low-priority process on shared cores), not on the window, so the book
measures it: a search's overrun is its wall time (start to the poll that took its result)
less the solver's own time capped at the limit (``min(result.seconds, limit)``: a search
that ended early, certified or out of boxes, shows the rest of its overrun all the same),
and the expected time is the limit plus the largest overrun of the latest
:data:`OVERRUNS_KEPT` searches that did not fail, each for :data:`OVERRUN_TTL_S` after it
was measured. The largest rather than a mean: a search
started with too little time holds its window until the deadline, while one search too
few costs only a certificate; and with the limit honoured the overruns are small and
alike, so the largest is not far above the typical one. (Before the search honoured its
limit inside an expansion, a 30 ms search overran by 40-60 ms, and the book kept a
running mean of the wall times instead; that is no longer needed.)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from cm_bnb_ros.core.result import Status, Tolerance, WindowResult
from cm_bnb_ros.pipeline.jobs import WindowJob

__all__ = ["Certificate", "Publication", "WindowBook", "OVERRUNS_KEPT", "OVERRUN_TTL_S",
           "SEARCH_SHARE"]

#: The latest searches whose overrun (wall time past the limit) the expected search time
#: takes the largest of.
OVERRUNS_KEPT = 8
#: An overrun measured more than this long ago (s) no longer counts: one search that
#: overran badly (the global worker's deferred warm-up is in its first search; a burst of
#: load) would otherwise keep every later search from starting -- and so from measuring a
#: new overrun -- for the rest of the run. Once it has aged out, a search is tried again.
OVERRUN_TTL_S = 2.0
#: The share of a window's deadline a global search may use (from its last event's arrival):
#: a search must be expected to end by then to start.
SEARCH_SHARE = 0.5


@dataclass(frozen=True, eq=False)
class Certificate:
    """The final word on one published window.

    Attributes:
        record: the published estimate as a result record: its omega; ``upper_bound``,
            ``gap``, ``certified_radius`` (module docstring), ``objective`` and ``status``
            those of the certificate of that omega
            (:attr:`~cm_bnb_ros.core.result.Status.OPTIMAL` when certified, else the
            search's stop status, or the first solve's status without a search).
        objective: the certified objective (the bounding BnB's) at the published omega;
            NaN without a bound (no search after a local first solve).
        certified: ``gap <= max(tol, rel_tol * objective)``.
        rel_gap: ``gap / |objective|`` (NaN without a bound).
        local: the first solve's result; search: the global search's, or None (none ran).
        changed: the search's estimate differs from the published one (it ended after
            the window was published with the first estimate, and moved).
        by_deadline: published because its deadline passed (work still pending).
        deadline_missed: no estimate by the deadline (published when it came).
        latency_s: from the arrival of the window's last event to its publication, s.
    """

    record: WindowResult
    objective: float
    certified: bool
    rel_gap: float
    local: WindowResult
    search: WindowResult | None
    changed: bool
    by_deadline: bool
    deadline_missed: bool
    latency_s: float


@dataclass(frozen=True, eq=False)
class Publication:
    """A window to publish now: its estimate, covariance and (if final) certificate.

    ``covariance`` is the first solve's (float64 (3, 3), (rad/s)^2, or None), also when
    ``result`` is the global search's estimate; ``caught_up`` the first solve's (it ran
    without the covariance to catch up)."""

    result: WindowResult
    covariance: object  # float64 (3, 3) or None
    latency_s: float
    by_deadline: bool
    deadline_missed: bool
    certificate: Certificate | None
    caught_up: bool = False


@dataclass(eq=False)
class _Entry:
    job: WindowJob
    last_event_at: float
    deadline: float
    first: WindowResult | None = None
    first_at: float = math.nan
    search: str = ""  # "", "pending", "done"
    search_at: float = math.nan
    found: WindowResult | None = None
    published: Publication | None = None


class WindowBook:
    """The windows between their completion and their final certificate.

    Args:
        deadline_s: seconds after the arrival of its last event by which a window is
            published (0: none, every window waits for all its work).
        tol, rel_tol: the search's tolerances (what "certified" means).
        search_wall_s: the wall time a search is expected to take until one has been
            measured, s; None: ``search_limit_s``.
        search_limit_s: the searches' time limit, s (>= 0; see the module docstring).
        tick_s: the period of the caller's :meth:`ready` ticks, s (>= 0): a deadline is
            taken ``tick_s`` early, so that the tick that publishes a window comes by
            ``deadline_s`` and not up to one period after it.
        r_max: the searches' radius, rad/s (> 0; inf where unknown): the cap of a
            published seed's certified radius (module docstring).
    """

    def __init__(self, deadline_s: float, tol: float, rel_tol: float,
                 search_wall_s: float | None = None, *, search_limit_s: float = 0.0,
                 tick_s: float = 0.0, r_max: float = math.inf) -> None:
        self.r_max = float(r_max)
        if not self.r_max > 0:
            raise ValueError(f"r_max must be > 0 rad/s; got {r_max!r}")
        self.deadline_s = float(deadline_s)
        self.tick_s = float(tick_s)
        if not (self.tick_s >= 0 and math.isfinite(self.tick_s)):
            raise ValueError(f"tick_s must be finite and >= 0 s; got {tick_s!r}")
        self.tolerance = Tolerance(float(tol), float(rel_tol))
        self.search_limit_s = float(search_limit_s)
        if not (self.search_limit_s >= 0 and math.isfinite(self.search_limit_s)):
            raise ValueError(f"search_limit_s must be finite and >= 0 s; got {search_limit_s!r}")
        self._initial_wall_s = (self.search_limit_s if search_wall_s is None
                                else float(search_wall_s))
        self._overruns: deque[tuple[float, float]] = deque(maxlen=OVERRUNS_KEPT)  # (when, s)
        self._entries: dict[int, _Entry] = {}
        self._certificates: list[Certificate] = []

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def search_wall_s(self) -> float:
        """The wall time a search is expected to take, s: ``search_limit_s`` plus the
        largest overrun of the latest :data:`OVERRUNS_KEPT` searches (the initial
        ``search_wall_s`` until one has been measured, and again once every one measured
        has aged out: :meth:`next_search`)."""
        if not self._overruns:
            return self._initial_wall_s
        return self.search_limit_s + max(o for _, o in self._overruns)

    @property
    def waiting(self) -> int:
        """Windows not yet published."""
        return sum(1 for e in self._entries.values() if e.published is None)

    def add(self, job: WindowJob, last_event_at: float, completed_at: float) -> None:
        """A complete window handed to the pool (``completed_at``: ``time.monotonic()``
        when the event completing it arrived; ``last_event_at``: when its last one did,
        from which its deadline counts)."""
        deadline = (last_event_at + self.deadline_s - self.tick_s if self.deadline_s > 0
                    else math.inf)
        self._entries[job.index] = _Entry(job, last_event_at, deadline)

    def drop(self, index: int) -> None:
        """The pool dropped the window: forget it."""
        self._entries.pop(index, None)

    def first_done(self, result: WindowResult, now: float) -> None:
        """The first solve of a window is back (failed ones are forgotten: no estimate;
        an ``incomplete`` one gets its certificate at once, and no publication)."""
        e = self._entries.get(result.index)
        if e is None:
            return
        if not result.ok:
            del self._entries[result.index]
            if result.status is Status.INCOMPLETE:
                self._certificates.append(Certificate(
                    record=result, objective=math.nan, certified=False, rel_gap=math.nan,
                    local=result, search=None, changed=False, by_deadline=False,
                    deadline_missed=False, latency_s=now - e.last_event_at))
            return
        e.first, e.first_at = result, now

    def next_search(self, now: float) -> WindowJob | None:
        """The window to search next: the newest one not yet published whose first solve
        is back, that has had no search, and where the time a search takes
        (:attr:`search_wall_s`) ends within the first :data:`SEARCH_SHARE` of its
        deadline (module docstring); None if there is none. Overruns measured more than
        :data:`OVERRUN_TTL_S` before ``now`` are forgotten first."""
        while self._overruns and now - self._overruns[0][0] > OVERRUN_TTL_S:
            self._overruns.popleft()
        for index in sorted(self._entries, reverse=True):
            e = self._entries[index]
            if e.first is not None and not e.search and e.published is None:
                end = (e.last_event_at + SEARCH_SHARE * self.deadline_s - self.tick_s
                       if self.deadline_s > 0 else math.inf)
                return e.job if end - now >= self.search_wall_s else None
        return None

    def first_estimate(self, index: int) -> WindowResult | None:
        """The first solve's result of window ``index`` (None if not back / unknown)."""
        e = self._entries.get(index)
        return None if e is None else e.first

    def search_started(self, index: int, now: float) -> None:
        """A global search of window ``index`` has started (at ``now``)."""
        if index in self._entries:
            self._entries[index].search = "pending"
            self._entries[index].search_at = now

    def search_done(self, result: WindowResult, now: float) -> None:
        """A global search ended (``result`` failed: the window keeps its first estimate);
        unless it failed, its overrun (the wall time since its start less
        ``min(result.seconds, search_limit_s)``, see the module docstring) updates
        :attr:`search_wall_s`."""
        e = self._entries.get(result.index)
        if e is None:
            return
        if math.isfinite(e.search_at) and result.ok:
            own = min(float(result.seconds), self.search_limit_s)
            self._overruns.append((now, max(0.0, now - e.search_at - own)))
        e.search, e.found = "done", result
        if e.published is not None:
            self._finalise(result.index)

    def ready(self, now: float, *, flush: bool = False) -> list[Publication]:
        """The windows to publish now, in window order (see the module docstring).

        ``flush``: shutting down -- publish every window that has an estimate, whatever
        is still pending (a pending search's certificate stays open until
        :meth:`abandon_searches`).
        """
        out: list[Publication] = []
        for index in sorted(self._entries):
            e = self._entries[index]
            if e.published is not None:
                continue
            if e.first is None:
                if flush:
                    continue
                break
            late = now >= e.deadline
            if e.search == "pending" and not late and not flush:
                break
            use_search = e.search == "done" and e.found is not None and e.found.ok
            res = e.found if use_search else e.first
            e.published = Publication(
                result=res, covariance=e.first.covariance, latency_s=now - e.last_event_at,
                by_deadline=e.search == "pending", deadline_missed=e.first_at > e.deadline,
                certificate=None, caught_up=e.first.caught_up)
            if e.search != "pending":
                self._finalise(index)
                e.published = replace(e.published, certificate=self._certificates[-1])
            out.append(e.published)
        return out

    def abandon_searches(self) -> None:
        """Shutting down: close the certificates of published windows whose search never
        ended (they keep the first estimate, no bound)."""
        for index, e in list(self._entries.items()):
            if e.published is not None and e.search == "pending":
                e.search = "done"
                self._finalise(index)

    def take_certificates(self) -> list[Certificate]:
        """The certificates made final since the last call (publication order, then the
        order their searches ended)."""
        out, self._certificates = self._certificates, []
        return out

    # ---------------------------------------------------------------- internals
    def _radius(self, omega: np.ndarray, objective: float, certified: bool,
                found: WindowResult) -> float:
        """The certified radius (rad/s) of the published ``omega`` of value ``objective``
        given the search's result ``found`` (module docstring, where it is proved)."""
        if certified:
            return 0.0
        rho = found.certified_radius
        if np.array_equal(omega, found.omega):
            return rho
        cap = float(np.linalg.norm(omega)) + self.r_max
        a = self.tolerance.allowance
        if not math.isnan(rho) and found.objective + a(found.objective) <= objective + a(objective):
            return min(rho + float(np.linalg.norm(found.omega - omega)), cap)
        return cap

    def _finalise(self, index: int) -> None:
        e = self._entries.pop(index)
        pub = e.published
        local = e.first
        found = e.found if e.found is not None and e.found.ok else None
        record = pub.result
        objective = rel = math.nan
        certified = record.certified
        if found is not None:
            published_found = pub.result is found
            objective = found.objective if published_found else found.init_objective
            gap = found.upper_bound - objective
            certified = self.tolerance.certifies(objective, found.upper_bound)
            status = Status.OPTIMAL if certified else (
                found.status if found.status is not Status.OPTIMAL else local.status)
            record = replace(record, upper_bound=found.upper_bound, gap=gap, status=status,
                             objective=objective,
                             certified_radius=self._radius(record.omega, objective, certified,
                                                           found))
            rel = gap / abs(objective) if objective else math.inf
        elif math.isfinite(record.gap) and math.isfinite(record.upper_bound):
            objective = record.objective
            rel = record.gap / abs(objective) if objective else math.inf
        changed = found is not None and pub.result is not found and not (
            (found.omega == local.omega).all())
        self._certificates.append(Certificate(
            record=record, objective=objective, certified=certified, rel_gap=rel, local=local,
            search=e.found, changed=bool(changed), by_deadline=pub.by_deadline,
            deadline_missed=pub.deadline_missed, latency_s=pub.latency_s))
