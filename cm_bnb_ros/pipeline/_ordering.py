"""What the two worker-pool backends share: windows in, results out in window order
(private to :mod:`cm_bnb_ros.pipeline.pool` and :mod:`cm_bnb_ros.pipeline.dask_pool`).

* :class:`PoolStats` (re-exported by :mod:`cm_bnb_ros.pipeline.pool`) -- the counters.
* :class:`OrderedPool` -- the base of :class:`~cm_bnb_ros.pipeline.pool.SolverPool` and
  :class:`~cm_bnb_ros.pipeline.dask_pool.DaskPool`: the argument checks they have in
  common, the queue of windows waiting for a worker, the in-flight bound and the drop
  policy (:meth:`OrderedPool.submit`), the bookkeeping of each result (counters, the
  latest estimate for the warm start) and the release of results in window
  order (a result waits until every earlier window submitted has its own; dropped windows
  are skipped). A backend says how it hands windows out and takes results back
  (``start``, ``_dispatch``, ``_collect``, ``_handed_out``, ``_abandon``); by default it
  runs no global search.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.errors import ConfigError, SolverError
from cm_bnb_ros.pipeline._worker import PoolConfig
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.solving import SolveSettings
from cm_bnb_ros.pipeline.warm_start import WarmStart

__all__ = ["OrderedPool", "PoolStats"]


@dataclass
class PoolStats:
    """Counters of a pool (windows; plus worker restarts). ``failed`` counts every window
    without an estimate (errors and skipped ones), ``skipped`` the latter; ``searched``
    the global searches handed out."""

    submitted: int = 0
    dropped: int = 0
    solved: int = 0
    failed: int = 0
    skipped: int = 0
    restarts: int = 0
    searched: int = 0


class OrderedPool:
    """In-order release of window results with a bounded backlog (see the module doc).

    Args:
        settings: the :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` of every window.
        config: the :class:`~cm_bnb_ros.pipeline.pool.PoolConfig` (``max_in_flight``,
            ``drop_policy``, ``warm_start`` are used here).
        on_drop: called with ``(job, reason)`` for every dropped window.
        on_event: called with one-line messages about the workers.

    Raises:
        ConfigError: ``settings`` or ``config`` of the wrong type.
    """

    #: How a drop reason says where every window in flight is when the new one is dropped.
    _RUNNING = "are being solved"

    def __init__(self, settings: SolveSettings, config: PoolConfig, *,
                 on_drop: Callable[[WindowJob, str], None] | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        if not isinstance(settings, SolveSettings):
            raise ConfigError(f"must be SolveSettings, got {type(settings).__name__}",
                              key="settings")
        if not isinstance(config, PoolConfig):
            raise ConfigError(f"must be PoolConfig, got {type(config).__name__}", key="config")
        self.settings = settings
        self.config = config
        self.on_drop = on_drop
        self.on_event = on_event
        self.stats = PoolStats()
        self._pending: deque[WindowJob] = deque()  # waiting for a worker, oldest first
        self._order: deque[int] = deque()  # indices awaiting release, in submission order
        self._done: dict[int, WindowResult] = {}  # results held until their turn
        self._warm = WarmStart()  # the latest estimates (the warm start)
        self._closed = False
        self._started = False

    # ------------------------------------------------------------- the backend's part
    def start(self, timeout: float = 300.0) -> None:  # pragma: no cover - abstract
        """Start the backend's workers (each backend documents its own)."""
        raise NotImplementedError

    def _handed_out(self) -> int:  # pragma: no cover - abstract
        """Windows handed to a worker and not answered yet (first solves)."""
        raise NotImplementedError

    def _dispatch(self) -> None:  # pragma: no cover - abstract
        """Hand waiting jobs (:attr:`_pending`, oldest first) to free workers."""
        raise NotImplementedError

    def _collect(self, timeout: float) -> None:  # pragma: no cover - abstract
        """Take back what the workers answered (waiting up to ``timeout`` s), each result
        through :meth:`_record`, then :meth:`_dispatch`."""
        raise NotImplementedError

    def _abandon(self, timeout: float) -> None:  # pragma: no cover - abstract
        """Report every window still handed out as failed (:meth:`drain` ran out of its
        ``timeout`` s) and stop the work on it."""
        raise NotImplementedError

    # ------------------------------------------------------------------ state
    @property
    def in_flight(self) -> int:
        """Windows waiting for a worker or handed to one (first solves)."""
        return len(self._pending) + self._handed_out()

    @property
    def max_in_flight(self) -> int:
        """The bound on :attr:`in_flight` now (``config.max_in_flight``)."""
        return self.config.max_in_flight

    @property
    def queued(self) -> int:
        """Windows waiting for a worker."""
        return len(self._pending)

    @property
    def waiting_results(self) -> int:
        """Results held back until an earlier window finishes."""
        return len(self._done)

    @property
    def searching(self) -> list[int]:
        """Indices of the windows in a global search now (none unless the backend runs one)."""
        return []

    @property
    def can_search(self) -> bool:
        """Whether :meth:`search` would start one now (never unless the backend runs one)."""
        return False

    def search(self, job: WindowJob, init: Any) -> bool:
        """Start the global search of ``job``; returns whether it did (here: declines)."""
        return False

    def take_searched(self) -> list[WindowResult]:
        """The global searches finished since the last call (here: none)."""
        return []

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, timeout: float = 5.0) -> None:  # pragma: no cover - abstract
        """Stop the backend (each backend documents its own). Idempotent."""
        raise NotImplementedError

    # -------------------------------------------------------------------- jobs
    def submit(self, job: WindowJob, *, stop: Callable[[], bool] | None = None
               ) -> list[WindowResult]:
        """Queue ``job``; returns the results that became ready meanwhile (in order).

        With :attr:`max_in_flight` windows in flight, ``drop_policy="drop_oldest"`` drops
        the oldest window still waiting for a worker (or ``job`` when every window in
        flight is with one); ``"block"`` waits until fewer are in flight (``stop()``
        returning True abandons the wait and drops ``job``).

        Raises:
            SolverError: the pool is closed (or its start failed).
        """
        if self._closed:
            raise SolverError("the pool is closed")
        if not self._started:
            self.start()
        out: list[WindowResult] = []
        self.stats.submitted += 1
        self._expire()
        if self.in_flight >= self.max_in_flight:
            limit = self.max_in_flight
            if self.config.drop_policy == "block":
                while self.in_flight >= self.max_in_flight:
                    if stop is not None and stop():
                        self._drop(job, "shutting down while waiting for a free slot")
                        return out + self._release()
                    self._collect(0.05)
                    out.extend(self._release())
            elif self._pending:
                self._drop_oldest_waiting(f"the pool is behind ({limit} windows in flight); "
                                          f"dropped the oldest waiting window for window "
                                          f"{job.index}")
            else:
                self._drop(job, f"the pool is behind (all {limit} windows in flight "
                                f"{self._RUNNING})")
                return out + self._release()
        self._pending.append(job)
        self._order.append(job.index)
        self._dispatch()
        self._collect(0.0)
        out.extend(self._release())
        return out

    def poll(self, timeout: float = 0.0) -> list[WindowResult]:
        """Results ready now (waiting up to ``timeout`` s for something to happen)."""
        if self._closed or not self._started:
            return []
        self._expire()
        self._collect(timeout)
        return self._release()

    def drain(self, timeout: float) -> list[WindowResult]:
        """Wait up to ``timeout`` s for every window in flight (and every global search,
        where the backend runs them); return all remaining results.

        Windows not finished by then are returned as failed (``error`` says so); the work
        still running on them is stopped (each backend says how: ``_abandon``).
        """
        out: list[WindowResult] = []
        if self._closed or not self._started:
            return out
        deadline = time.monotonic() + timeout
        while self.in_flight or self.searching:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._collect(min(left, 0.1))
            out.extend(self._release())
        for job in list(self._pending):
            self._done[job.index] = self._failed(job, "not solved: the pool was shut down")
            self.stats.failed += 1
        self._pending.clear()
        self._abandon(timeout)
        out.extend(self._release())
        return out

    # ------------------------------------------------------------------ internals
    def _failed(self, job: WindowJob, reason: str, *, pid: int = 0,
                init: tuple | None = None) -> WindowResult:
        """The ``error`` result of ``job`` (``pid``: the worker process that had it)."""
        return job.unsolved(self.settings.method, Status.ERROR, reason, init=init,
                            worker_pid=pid)

    def _expire(self) -> None:
        """Drop the waiting windows that have waited more than ``config.max_wait_s`` for a
        worker (oldest first: the queue is in arrival order, so the first young one ends
        the scan)."""
        limit = self.config.max_wait_s
        if limit == math.inf or not self._pending:
            return
        now = time.monotonic()
        while self._pending:
            job = self._pending[0]
            if not job.received_at or now - job.received_at <= limit:
                break
            self._drop_oldest_waiting(f"it waited {(now - job.received_at) * 1e3:.0f} ms for "
                                      f"a worker (more than {limit * 1e3:g} ms): it could no "
                                      "longer meet its deadline")

    def _drop_oldest_waiting(self, reason: str) -> None:
        """Take the oldest window waiting for a worker out of the queue and the release
        order, and drop it."""
        job = self._pending.popleft()
        self._order.remove(job.index)
        self._drop(job, reason)

    def _drop(self, job: WindowJob, reason: str) -> None:
        self.stats.dropped += 1
        if self.on_drop is not None:
            self.on_drop(job, reason)

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)

    def _record(self, res: WindowResult) -> None:
        """Count a first solve's result, keep its estimate (:class:`WarmStart`) and hold it
        for release."""
        if res.ok:
            self.stats.solved += 1
            self._warm = self._warm.with_estimate(res.index, res.omega)
        else:
            self.stats.failed += 1
            self.stats.skipped += int(res.status == Status.SKIPPED)
        self._done[res.index] = res

    def _release(self) -> list[WindowResult]:
        """The results whose every earlier window has its result, in window order."""
        out = []
        while self._order and self._order[0] in self._done:
            out.append(self._done.pop(self._order.popleft()))
        return out
