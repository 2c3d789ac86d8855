"""THE worker pool: solves windows of events in order in worker processes (ROS-free).

Used by the node (``rotation_estimator``) and by ``cm-bnb estimate``.

* :class:`PoolConfig` -- the pool's settings and their checks (sizes, drop policy, warm
  start, global-search workers, the workers against the available cores; defined with
  the worker process in ``_worker``).
* :class:`SolverPool` -- ``pool_size`` worker processes (``spawn`` start method: fork is
  unsafe once DDS threads exist in the parent) that solve every window first, plus
  ``global_workers`` that run a second, global search on windows already solved (the
  node's anytime BnB). Each worker sets numba's thread count, warms its kernels up on a
  tiny problem (so the first real window is not slowed by compilation or cache loading),
  reports ``ready``, then solves one window at a time
  (:func:`~cm_bnb_ros.pipeline.solving.solve_job`).

How it behaves:

* Jobs (:class:`~cm_bnb_ros.pipeline.jobs.WindowJob`: numpy arrays; the camera is the
  pool's ``camera`` unless the job carries its own) wait in a queue until a worker takes
  them; each first-solve worker is sent its next job while it still solves the current one
  (two at a time), so it never idles while the caller has not collected a result. At most
  ``max_in_flight`` windows are queued or being solved; when the pool falls behind, the
  drop policy applies: ``"drop_oldest"`` discards the oldest window still waiting in the
  queue (or the new one when every window in flight is already with a worker),
  ``"block"`` makes :meth:`SolverPool.submit` wait for a free slot (nothing is dropped).
  Every dropped window is counted and passed to the ``on_drop`` callback (the node logs
  it).
* With ``warm_start`` the estimates of the windows before are the initial incumbent of
  the next solve (``init`` of :func:`~cm_bnb_ros.core.search.bnb.solve_bnb`, the start of
  the local methods): :class:`~cm_bnb_ros.pipeline.warm_start.WarmStart`'s line through
  the latest estimates known *when the worker starts the job* (the pool's when it sent
  the job, merged with the worker's own). With one worker those are always the windows
  just before (unless dropped or unsolved), so results do not depend on timing. Without
  it every window starts from zero (results never depend on timing).
* Results (:class:`~cm_bnb_ros.core.result.WindowResult`) come back in window order: a
  result is released once every earlier window has its result (dropped windows are
  skipped); each carries its solve's objective values and covariance.
* Global search (``global_workers > 0``, ``global_settings``): :meth:`SolverPool.search`
  hands a solved window, with its estimate as the initial incumbent, to an idle
  global-search worker -- only while no first solve is waiting (:attr:`can_search`), and
  those workers run at a lower priority (niceness +19), so the first solves keep the
  CPU. Their results come back in the order they finish (:meth:`take_searched`).
* A window with fewer than ``settings.min_events`` events is a ``skipped`` result; a
  solver exception is an ``error`` result (reason in ``error``) and the worker keeps
  going. A worker that dies is replaced; the window it was solving is an ``error`` result.
* :meth:`SolverPool.drain` waits for the windows in flight and the global searches; what
  is not finished in its time is reported failed (the global searches through
  :meth:`take_searched`) and the workers running it are stopped, not replaced.
  :meth:`SolverPool.close` stops the workers (asks, then terminates, then kills) and joins
  them: no zombies are left.

The queue, the drop policy and the in-order release are shared with the Dask backend
(``_ordering.OrderedPool``, the base class). The pool is driven by the caller's thread
(``submit`` / ``poll`` / ``drain``); it starts no threads of its own.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import select
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import ConfigError, SolverError
from cm_bnb_ros.pipeline._ordering import OrderedPool, PoolStats
from cm_bnb_ros.pipeline._worker import (AUTO_GLOBAL_WORKERS, DROP_POLICIES, GLOBAL, SOLVE,
                                         PoolConfig, Worker, available_cores, exit_reason,
                                         release, spawn, stop_all)
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.solving import SolveSettings

__all__ = ["AUTO_GLOBAL_WORKERS", "DROP_POLICIES", "PoolConfig", "PoolStats", "SolverPool",
           "available_cores"]

# A worker that dies before it is ready this many times in a row means the pool is broken.
_MAX_START_FAILURES = 3
# Jobs sent ahead to a first-solve worker: the next one waits in its pipe, so the worker
# never idles while the caller has not collected the previous result yet.
_PREFETCH = 2


class _Poller:
    """A ``select.poll`` kept from call to call over the workers' pipes and process
    sentinels (file descriptors), registered again only when they change.

    ``multiprocessing.connection.wait`` builds a selector and registers every descriptor
    at each call; the node's main thread polls the pool a few times per window (a 4x
    replay: ~1,600 times a second), where that set-up cost more than the poll itself."""

    def __init__(self) -> None:
        self._poll = select.poll()
        self._fds: set[int] = set()

    def wait(self, fds: list[int], timeout: float | None) -> list[int]:
        """The descriptors of ``fds`` that are readable, or closed at the other end,
        within ``timeout`` s (None: no limit; 0: now)."""
        want = set(fds)
        if want != self._fds:
            for fd in self._fds - want:
                self._poll.unregister(fd)
            for fd in want - self._fds:
                self._poll.register(fd, select.POLLIN)
            self._fds = want
        ms = None if timeout is None else max(0, math.ceil(timeout * 1000.0))
        return [fd for fd, _event in self._poll.poll(ms)]


class SolverPool(OrderedPool):
    """Solve windows in worker processes, in order, with bounded backlog (see module doc).

    Args:
        settings: the :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` of every window.
        config: the :class:`PoolConfig`.
        camera: the :class:`~cm_bnb_ros.core.model.camera.CameraModel` sent to each worker once
            (jobs that carry their own camera use that one); None: every job carries one.
        warm_up: warm the kernels up in each worker before it takes jobs.
        on_drop: called with ``(job, reason)`` for every dropped window.
        on_event: called with one-line messages about workers (deaths, restarts).
        global_settings: the settings of the global search (required with
            ``config.global_workers > 0``).

    Raises:
        ConfigError: ``settings`` or ``config`` of the wrong type; global workers without
            ``global_settings``.
    """

    def __init__(self, settings: SolveSettings, config: PoolConfig, *, camera: Any = None,
                 warm_up: bool = True, on_drop: Callable[[WindowJob, str], None] | None = None,
                 on_event: Callable[[str], None] | None = None,
                 global_settings: SolveSettings | None = None) -> None:
        super().__init__(settings, config, on_drop=on_drop, on_event=on_event)
        if config.global_workers and not isinstance(global_settings, SolveSettings):
            raise ConfigError("must be SolveSettings when global_workers > 0",
                              key="global_settings")
        self.global_settings = global_settings
        self.camera = camera
        self.warm = warm_up
        self._ctx = mp.get_context("spawn")
        self._workers: list[Worker] = []
        self._searched: list[WindowResult] = []
        self._start_failures = 0
        self._poller = _Poller()

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout: float = 300.0) -> None:
        """Start the workers and wait until each has warmed up.

        Raises:
            SolverError: a worker failed to start, or not all were ready in ``timeout``.
        """
        if self._closed:
            raise SolverError("the pool is closed")
        if self._started:
            return
        self._started = True
        roles = [SOLVE] * self.config.pool_size + [GLOBAL] * self.config.global_workers
        self._workers.extend(self._spawn(role) for role in roles)
        deadline = time.monotonic() + timeout
        while not all(w.ready for w in self._workers):
            left = deadline - time.monotonic()
            if left <= 0:
                self.close()
                raise SolverError(f"the solver workers were not ready within {timeout:g} s")
            self._collect(min(left, 0.5), starting=True)

    def _spawn(self, role: str) -> Worker:
        settings = self.global_settings if role == GLOBAL else self.settings
        return spawn(self._ctx, role, settings, self.config.numba_threads, self.warm, self.camera)

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the current workers (first solves, then global searches)."""
        return [w.proc.pid for w in self._workers if w.proc.pid is not None]

    def _handed_out(self) -> int:
        """First solves sent to a worker and not answered yet."""
        return sum(len(w.tasks) for w in self._workers if w.role == SOLVE)

    @property
    def searching(self) -> list[int]:
        """Indices of the windows in a global search now."""
        return [w.job.index for w in self._workers if w.role == GLOBAL and w.job is not None]

    @property
    def can_search(self) -> bool:
        """Whether :meth:`search` would start now: an idle global-search worker, and no
        first solve waiting for a worker."""
        return not self._pending and any(w.role == GLOBAL and w.ready and w.job is None
                                         for w in self._workers)

    def close(self, timeout: float = 5.0) -> None:
        """Stop and join every worker (ask, then SIGTERM, then SIGKILL). Idempotent.

        Windows still queued or running are abandoned (call :meth:`drain` first).
        """
        if self._closed:
            return
        self._closed = True
        stop_all(self._workers, timeout)
        self._workers.clear()
        self._pending.clear()

    # -------------------------------------------------------------------- jobs
    def search(self, job: WindowJob, init: Any) -> bool:
        """Start the global search of ``job`` with ``init`` ((3,) rad/s, its first
        estimate) as the initial incumbent, if :attr:`can_search`; returns whether it did.
        The result comes back through :meth:`take_searched`."""
        if self._closed or not self._started or self._pending:
            return False
        init_t = tuple(float(v) for v in init)
        for w in self._workers:
            if w.role == GLOBAL and w.ready and w.job is None:
                try:
                    w.conn.send((job, init_t, None, False))
                except (OSError, BrokenPipeError):
                    continue  # the death is noticed by _collect
                w.tasks.append((job, init_t))
                self.stats.searched += 1
                return True
        return False

    def take_searched(self) -> list[WindowResult]:
        """The global searches finished since the last call, as they finished: each
        window's result (``error`` when the search failed or was stopped)."""
        out, self._searched = self._searched, []
        return out

    # ------------------------------------------------------------------ internals
    def _abandon(self, timeout: float) -> None:
        """Fail what the workers still hold (first solves in order, global searches through
        :meth:`take_searched`) and stop those workers without replacing them."""
        for w in list(self._workers):
            if w.tasks:
                for job, init in w.tasks:
                    res = self._failed(job, f"not finished within the {timeout:g} s shutdown "
                                            "allowance", pid=w.proc.pid or 0, init=init)
                    if w.role == GLOBAL:
                        self._searched.append(res)
                    else:
                        self._done[job.index] = res
                        self.stats.failed += 1
                w.tasks.clear()
                self._retire(w, replace_it=False)

    def _dispatch(self) -> None:
        """Hand waiting jobs to the first-solve workers: idle ones first, then one more to
        each busy one (:data:`_PREFETCH`)."""
        chain = self.config.warm_start
        for depth in range(_PREFETCH):
            for w in self._workers:
                if not self._pending:
                    return
                if w.role != SOLVE or not w.ready or len(w.tasks) != depth:
                    continue
                job = self._pending.popleft()
                init = self._warm.start_for(job.index, self.settings.r_max) if chain else None
                try:
                    w.conn.send((job, init, self._warm if chain else None, chain))
                except (OSError, BrokenPipeError):
                    self._pending.appendleft(job)
                    continue  # the death is noticed by _collect
                w.tasks.append((job, init))

    def _collect(self, timeout: float, *, starting: bool = False) -> None:
        """Receive what the workers sent (waiting up to ``timeout``), handle deaths."""
        if not self._workers:
            return
        pipes = {w.conn.fileno(): w for w in self._workers}
        sentinels = {w.proc.sentinel: w for w in self._workers}
        try:
            ready = self._poller.wait(list(pipes) + list(sentinels), timeout)
        except OSError:  # pragma: no cover - a handle closed under us
            ready = []
        dead: list[Worker] = []
        for fd in ready:
            w = pipes.get(fd) or sentinels[fd]
            try:  # read what it sent (also before it exited)
                while w.conn.poll():
                    self._handle(w, w.conn.recv(), starting)
            except (EOFError, OSError):
                dead.append(w)
            if fd in sentinels:
                dead.append(w)
        seen: list[Worker] = []
        for w in dead:
            if w in seen:
                continue
            seen.append(w)
            if any(w is x for x in self._workers):
                self._worker_died(w)
        self._dispatch()

    def _handle(self, w: Worker, msg: tuple, starting: bool) -> None:
        kind = msg[0]
        if kind == "ready":
            w.ready = True
            self._start_failures = 0
        elif kind == "startup_error":
            self._event(f"solver worker {msg[1]} failed to start: {msg[2]}")
            self._start_failures = _MAX_START_FAILURES  # a deterministic failure: give up
        elif kind == "result":
            res: WindowResult = msg[1]
            if not w.tasks or w.tasks[0][0].index != res.index:  # pragma: no cover - protocol
                return
            job, _init = w.tasks.popleft()
            if job.received_at:
                res = replace(res, latency_s=time.monotonic() - job.received_at)
            if w.role == GLOBAL:
                self._searched.append(res)
            else:
                self._record(res)

    def _worker_died(self, w: Worker) -> None:
        how = exit_reason(w)
        pid = w.proc.pid or 0
        if w.tasks:
            what = "searching" if w.role == GLOBAL else "solving"
            self._event(f"solver worker {pid} died ({how}) while {what} window {w.job.index}; "
                        f"{'the window is' if len(w.tasks) == 1 else 'its windows are'} "
                        "reported as failed and the worker replaced")
            for job, init in w.tasks:
                res = self._failed(job, f"the solver worker {pid} died ({how})", pid=pid,
                                   init=init)
                if w.role == GLOBAL:
                    self._searched.append(res)
                else:
                    self._record(res)
            w.tasks.clear()
        else:
            self._event(f"solver worker {pid} died ({how}); replacing it")
        if not w.ready:
            self._start_failures += 1
        self._retire(w, replace_it=not self._closed)
        if self._start_failures >= _MAX_START_FAILURES:
            self.close()
            raise SolverError(f"the solver workers cannot start (last: {how}); see the log")

    def _retire(self, w: Worker, *, replace_it: bool) -> None:
        if w.proc.is_alive():
            w.proc.kill()
        w.proc.join(2.0)
        release(w)
        i = self._workers.index(w)
        if replace_it:
            self._workers[i] = self._spawn(w.role)
            self.stats.restarts += 1
        else:
            del self._workers[i]
