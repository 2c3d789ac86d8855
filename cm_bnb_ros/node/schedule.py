"""When the node publishes each window, and what: deadlines, order and certificates (ROS-free).

Every complete window is solved first (the pool's in-order first solve: the fast local
path in the real-time configuration); then, as far as the pool has capacity, a global
search (anytime BnB seeded with the first estimate) may run on it. :class:`WindowBook`
keeps the windows between the two and decides, on each :meth:`WindowBook.ready` call:

* a window gets a global search only if its deadline leaves the time a search takes (a
  running mean of the latest searches' wall times), so that searches rarely hold a
  window to its deadline;
* a window is published, in window order, as soon as its work is complete -- its first
  solve is back and no global search is pending for it -- or else once its deadline
  (``deadline_s`` after the node received the event that completed it, on the node's
  monotonic clock) has passed, with the best estimate available then: the global
  search's if it has finished (its incumbent is at least as good as its seed), else the
  first solve's. A window whose first solve is not back by its deadline is published
  when it comes back (a *deadline miss*); a window whose first solve failed is never
  published (no guess as a measurement) -- it is counted, and the next ones go on.
* its :class:`Certificate` is final once no search is pending for it: at once, or when a
  search that outlived the deadline ends. A later certificate whose global estimate
  differs from the published one says so (``changed``); it is never republished as a
  second estimate.

The certified gap of a published estimate comes from the search's upper bound, valid over
the whole ball: ``gap = upper_bound - objective(published omega)``; it is certified when
``gap <= max(tol, rel_tol * objective)`` (the settings' tolerances).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.solving import SolveDetails

__all__ = ["Certificate", "Publication", "WindowBook"]

_EMA = 0.3  # weight of the latest search in the expected search time


@dataclass(frozen=True, eq=False)
class Certificate:
    """The final word on one published window.

    Attributes:
        record: the published estimate as a result record: its omega; ``upper_bound``,
            ``gap`` and ``status`` those of the certificate of that omega
            (:attr:`~cm_bnb_ros.core.result.Status.OPTIMAL` when certified, else the
            search's stop status, or the first solve's status without a search).
        objective: the certified objective (the search method's) at the published omega;
            NaN without a search.
        certified: ``gap <= max(tol, rel_tol * objective)``.
        rel_gap: ``gap / |objective|`` (NaN without a search).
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
    """A window to publish now: its estimate, covariance and (if final) certificate."""

    result: WindowResult
    covariance: object  # float64 (3, 3) or None
    latency_s: float
    by_deadline: bool
    deadline_missed: bool
    certificate: Certificate | None


@dataclass(eq=False)
class _Entry:
    job: WindowJob
    last_event_at: float
    deadline: float
    first: WindowResult | None = None
    first_details: SolveDetails = field(default_factory=SolveDetails)
    first_at: float = math.nan
    search: str = ""  # "", "pending", "done"
    search_at: float = math.nan
    found: WindowResult | None = None
    found_details: SolveDetails = field(default_factory=SolveDetails)
    published: Publication | None = None


class WindowBook:
    """The windows between their completion and their final certificate.

    Args:
        deadline_s: seconds after completion by which a window is published (0: none,
            every window waits for all its work).
        tol, rel_tol: the search's tolerances (what "certified" means).
        search_wall_s: the wall time a search is expected to take at first, s.
    """

    def __init__(self, deadline_s: float, tol: float, rel_tol: float,
                 search_wall_s: float = 0.0) -> None:
        self.deadline_s = float(deadline_s)
        self.tol, self.rel_tol = float(tol), float(rel_tol)
        #: the wall time a search is expected to take, s: a running mean of the latest
        #: searches' (a search that took more than twice it sets it)
        self.search_wall_s = float(search_wall_s)
        self._entries: dict[int, _Entry] = {}
        self._certificates: list[Certificate] = []

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def waiting(self) -> int:
        """Windows not yet published."""
        return sum(1 for e in self._entries.values() if e.published is None)

    def add(self, job: WindowJob, last_event_at: float, completed_at: float) -> None:
        """A complete window handed to the pool (``completed_at``: ``time.monotonic()``
        when the event completing it arrived; ``last_event_at``: when its last one did)."""
        deadline = completed_at + self.deadline_s if self.deadline_s > 0 else math.inf
        self._entries[job.index] = _Entry(job, last_event_at, deadline)

    def drop(self, index: int) -> None:
        """The pool dropped the window: forget it."""
        self._entries.pop(index, None)

    def first_done(self, result: WindowResult, details: SolveDetails, now: float) -> None:
        """The first solve of a window is back (failed ones are forgotten: no estimate)."""
        e = self._entries.get(result.index)
        if e is None:
            return
        if not result.ok:
            del self._entries[result.index]
            return
        e.first, e.first_details, e.first_at = result, details, now

    def next_search(self, now: float) -> WindowJob | None:
        """The window to search next: the newest one not yet published whose first solve
        is back, that has had no search, and whose deadline leaves the time a search takes
        (:attr:`search_wall_s`; a search that could not end in time would only hold the
        window to its deadline); None if there is none."""
        for index in sorted(self._entries, reverse=True):
            e = self._entries[index]
            if e.first is not None and not e.search and e.published is None:
                return e.job if e.deadline - now >= self.search_wall_s else None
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

    def search_done(self, result: WindowResult, details: SolveDetails, now: float) -> None:
        """A global search ended (``result`` failed: the window keeps its first estimate);
        its wall time updates :attr:`search_wall_s`."""
        e = self._entries.get(result.index)
        if e is None:
            return
        if math.isfinite(e.search_at):
            took = now - e.search_at
            if took > 2 * self.search_wall_s:
                self.search_wall_s = took  # slower than expected: believe it at once
            else:
                self.search_wall_s += _EMA * (took - self.search_wall_s)
        e.search, e.found, e.found_details = "done", result, details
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
            cov = e.first_details.covariance
            e.published = Publication(
                result=res, covariance=cov, latency_s=now - e.last_event_at,
                by_deadline=e.search == "pending", deadline_missed=e.first_at > e.deadline,
                certificate=None)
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
            objective = (e.found_details.objective if published_found
                         else e.found_details.init_objective)
            gap = found.upper_bound - objective
            certified = bool(gap <= max(self.tol, self.rel_tol * abs(objective)))
            status = Status.OPTIMAL if certified else (
                found.status if found.status is not Status.OPTIMAL else local.status)
            record = replace(record, upper_bound=found.upper_bound, gap=gap, status=status)
            rel = gap / abs(objective) if objective else math.inf
        elif math.isfinite(record.gap) and math.isfinite(record.upper_bound):
            objective = record.upper_bound - record.gap
            rel = record.gap / abs(objective) if objective else math.inf
        changed = found is not None and pub.result is not found and not (
            (found.omega == local.omega).all())
        self._certificates.append(Certificate(
            record=record, objective=objective, certified=certified, rel_gap=rel, local=local,
            search=e.found, changed=bool(changed), by_deadline=pub.by_deadline,
            deadline_missed=pub.deadline_missed, latency_s=pub.latency_s))
