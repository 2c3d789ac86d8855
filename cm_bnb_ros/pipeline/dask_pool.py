"""THE worker pool's second backend: windows solved on a Dask ``distributed`` cluster.

* :func:`make_pool` -- the one way the node and ``cm-bnb estimate`` get their pool:
  :class:`~cm_bnb_ros.pipeline.pool.SolverPool` (spawned local processes, the default)
  or, given a scheduler address, :class:`DaskPool`.
* :class:`DaskPool` -- the interface and semantics of ``SolverPool`` (``start``,
  ``submit``, ``poll``, ``drain``, ``close``, ``stats``, ``in_flight``;
  results as :class:`~cm_bnb_ros.core.result.WindowResult` in window order; the same
  :class:`~cm_bnb_ros.pipeline.pool.PoolConfig` drop policies and warm start) on the
  workers of a running Dask scheduler (``dask scheduler`` / ``dask worker``, or a
  ``distributed.LocalCluster``). It runs no global search: ``config.global_workers``
  must be 0, :attr:`DaskPool.can_search` is False and :meth:`DaskPool.search` declines.

How it works:

* :meth:`DaskPool.start` connects a ``distributed.Client`` (a thread of this process
  talks to the scheduler; no process is started here, so nothing is forked), waits for a
  worker and registers a worker plugin (:class:`~cm_bnb_ros.pipeline._dask_worker.
  SolverPlugin`) holding the frozen settings, the camera and ``numba_threads``: each
  worker process warms the kernels up once, when the plugin is set up (also on workers
  that join later); each task solves one window with
  :func:`~cm_bnb_ros.pipeline.solving.solve_job`. Jobs travel as numpy arrays.
* Windows wait here until a worker thread of the cluster is free (at most one more per
  thread is handed to the scheduler ahead, none with ``warm_start``: then ``init`` is the
  start :class:`~cm_bnb_ros.pipeline.warm_start.WarmStart` gives from the windows solved
  when a job is handed out, as in ``SolverPool``).
  At most ``max_in_flight`` windows are waiting here or handed out (with
  ``in_flight_per_thread``: that many per worker thread of the cluster, as it is now, if
  more); beyond, ``"drop_oldest"`` drops the oldest window still waiting here (or the new
  one) and ``"block"`` makes :meth:`DaskPool.submit` wait.
* A worker lost while solving costs no window: the scheduler runs its tasks again on
  another worker (a window whose task killed workers three times, Dask's
  ``allowed-failures``, becomes an ``error`` result). Workers that leave or join are
  reported through ``on_event``; ``stats.restarts`` counts the workers lost.
* Errors: a scheduler that cannot be reached is a :class:`~cm_bnb_ros.errors.ConfigError`
  keyed ``scheduler_address``; no worker within the start timeout, or workers that cannot
  set the solver up, a :class:`~cm_bnb_ros.errors.SolverError`.

The queue, the drop policy and the in-order release are those of ``SolverPool``
(``_ordering.OrderedPool``, their base class). ``distributed`` is imported only when a
:class:`DaskPool` starts.
"""

from __future__ import annotations

import math
import queue
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from cm_bnb_ros.core.checks import check_count, check_seconds
from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import ConfigError, SolverError
from cm_bnb_ros.pipeline._ordering import OrderedPool
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.pool import PoolConfig, SolverPool
from cm_bnb_ros.pipeline.solving import SolveSettings

__all__ = ["DaskPool", "make_pool"]

# Seconds between refreshes of the cluster's size (one small request to the scheduler).
_INFO_PERIOD_S = 1.0


def make_pool(settings: SolveSettings, config: PoolConfig, *, scheduler_address: str | None = None,
              camera: Any = None, warm_up: bool = True,
              on_drop: Callable[[WindowJob, str], None] | None = None,
              on_event: Callable[[str], None] | None = None,
              connect_timeout: float = 10.0, in_flight_per_thread: int | None = None,
              global_settings: SolveSettings | None = None) -> SolverPool | DaskPool:
    """The worker pool: a :class:`~cm_bnb_ros.pipeline.pool.SolverPool` when
    ``scheduler_address`` is None or empty (the embedded spawn pool; ``global_settings``
    goes to it), else a :class:`DaskPool` on that scheduler (``connect_timeout`` and
    ``in_flight_per_thread`` apply to it only). Nothing starts until ``start()`` (or the
    first ``submit``).

    Raises:
        ConfigError: ``settings`` / ``config`` of the wrong type, a scheduler address that
            is not a string, or global-search workers with a scheduler.
    """
    if scheduler_address is None or scheduler_address == "":
        return SolverPool(settings, config, camera=camera, warm_up=warm_up, on_drop=on_drop,
                          on_event=on_event, global_settings=global_settings)
    return DaskPool(settings, config, scheduler_address=scheduler_address, camera=camera,
                    warm_up=warm_up, on_drop=on_drop, on_event=on_event,
                    connect_timeout=connect_timeout, in_flight_per_thread=in_flight_per_thread)


class DaskPool(OrderedPool):
    """Solve windows on a Dask cluster, in order, with bounded backlog (see module doc).

    Args:
        settings: the :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` of every window.
        config: the :class:`~cm_bnb_ros.pipeline.pool.PoolConfig` (``pool_size`` is not
            used: the cluster's workers solve; ``numba_threads`` is per task).
        scheduler_address: the scheduler, e.g. ``"tcp://10.0.0.5:8786"``.
        camera: the :class:`~cm_bnb_ros.core.model.camera.CameraModel` of jobs without their
            own (sent once to each worker); None: every job carries one.
        warm_up: warm the kernels up on each worker before it solves.
        on_drop: called with ``(job, reason)`` for every dropped window.
        on_event: called with one-line messages about the cluster (workers lost, joined).
        connect_timeout: seconds to wait for the scheduler (> 0).
        in_flight_per_thread: None, or an integer >= 1: allow that many windows in flight
            per worker thread of the cluster when that is more than ``max_in_flight``.

    Raises:
        ConfigError: a bad argument (``key`` its name).
    """

    _RUNNING = "are on the cluster"

    def __init__(self, settings: SolveSettings, config: PoolConfig, *, scheduler_address: str,
                 camera: Any = None, warm_up: bool = True,
                 on_drop: Callable[[WindowJob, str], None] | None = None,
                 on_event: Callable[[str], None] | None = None, connect_timeout: float = 10.0,
                 in_flight_per_thread: int | None = None) -> None:
        super().__init__(settings, config, on_drop=on_drop, on_event=on_event)
        if config.global_workers:
            raise ConfigError(f"must be 0 with a Dask scheduler (the Dask backend runs no global "
                              f"search); got {config.global_workers}", key="global_workers")
        if not isinstance(scheduler_address, str) or not scheduler_address.strip():
            raise ConfigError(f"must be a Dask scheduler address like tcp://HOST:8786; got "
                              f"{scheduler_address!r}", key="scheduler_address")
        connect_timeout = check_seconds(connect_timeout, "connect_timeout")
        if in_flight_per_thread is not None:
            in_flight_per_thread = check_count(in_flight_per_thread, "in_flight_per_thread")
        self.address = scheduler_address.strip()
        self.camera = camera
        self.warm = warm_up
        self.connect_timeout = float(connect_timeout)
        self.in_flight_per_thread = in_flight_per_thread
        self._name = f"cm-bnb-solver-{uuid.uuid4().hex[:12]}"
        self._client: Any = None
        self._running: dict[Any, tuple[WindowJob, tuple | None]] = {}  # future -> (job, init)
        self._finished: queue.SimpleQueue = queue.SimpleQueue()  # futures done (any thread)
        self._threads = 0
        self._workers: set[str] = set()
        self._info_at = -math.inf

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout: float = 300.0) -> None:
        """Connect to the scheduler, wait for a worker, set the solver up on every worker.

        Raises:
            ConfigError: the scheduler cannot be reached (key ``scheduler_address``).
            SolverError: no worker within ``timeout`` s, or the workers cannot set up.
        """
        if self._closed:
            raise SolverError("the pool is closed")
        if self._started:
            return
        self._started = True
        from cm_bnb_ros.pipeline._dask_worker import SolverPlugin, connect

        plugin = SolverPlugin(self._name, self.settings, self.camera, self.config.numba_threads,
                              self.warm)
        try:
            self._client = connect(self.address, plugin, connect_timeout=self.connect_timeout,
                                   worker_timeout=timeout)
        except BaseException:
            self._closed = True
            raise
        self._refresh(force=True)

    @property
    def total_threads(self) -> int:
        """Worker threads of the cluster (as last seen; 0 before :meth:`start`)."""
        return self._threads

    @property
    def workers(self) -> list[str]:
        """The cluster's worker addresses, as last seen."""
        return sorted(self._workers)

    def _handed_out(self) -> int:
        """Windows handed to the cluster and not taken back yet."""
        return len(self._running)

    @property
    def max_in_flight(self) -> int:
        """The bound on :attr:`in_flight` now (see ``in_flight_per_thread``)."""
        n = self.config.max_in_flight
        if self.in_flight_per_thread is not None:
            n = max(n, self.in_flight_per_thread * self._threads)
        return n

    def close(self, timeout: float = 5.0) -> None:
        """Cancel what is still handed out, remove the plugin, disconnect. Idempotent.

        Windows still waiting or running are abandoned (call :meth:`drain` first).
        """
        if self._closed and self._client is None:
            return
        self._closed = True
        client, self._client = self._client, None
        self._pending.clear()
        if client is None:
            return
        futures = list(self._running)
        self._running.clear()
        try:
            if client.status == "running":  # not when the scheduler is gone: that would wait
                if futures:
                    client.cancel(futures)
                client.unregister_worker_plugin(self._name)
        except Exception:  # noqa: BLE001 - best effort: the cluster may be gone already
            pass
        try:
            client.close(timeout=max(float(timeout), 1.0))
        except Exception:  # noqa: BLE001 - idem
            pass

    # ------------------------------------------------------------------ internals
    def _abandon(self, timeout: float) -> None:
        """Fail the windows still on the cluster and cancel their tasks."""
        late = list(self._running.items())
        self._running.clear()
        for _fut, (job, init) in late:
            self._done[job.index] = self._failed(
                job, f"not finished within the {timeout:g} s shutdown allowance", init=init)
            self.stats.failed += 1
        if late and self._client is not None:
            try:
                self._client.cancel([f for f, _ in late])
            except Exception:  # noqa: BLE001 - best effort
                pass

    def _refresh(self, force: bool = False) -> None:
        """Re-read the cluster's workers (at most every ``_INFO_PERIOD_S``)."""
        now = time.monotonic()
        if self._client is None or (not force and now - self._info_at < _INFO_PERIOD_S) \
                or self._client.status != "running":
            return
        self._info_at = now
        try:
            info = self._client.scheduler_info(n_workers=-1)
        except Exception:  # noqa: BLE001 - the scheduler is unreachable for now: keep the last
            return
        workers = {a: int(w.get("nthreads", 1)) for a, w in info.get("workers", {}).items()}
        gone = self._workers - set(workers)
        new = set(workers) - self._workers
        if self._started and self._workers:
            for a in sorted(gone):
                self._event(f"Dask worker {a} left the cluster; its windows are solved again "
                            "elsewhere")
            for a in sorted(new):
                self._event(f"Dask worker {a} joined the cluster")
        self.stats.restarts += len(gone) if self._workers else 0
        self._workers = set(workers)
        self._threads = sum(workers.values())

    def _dispatch(self) -> None:
        if self._client is None:
            return
        self._refresh()
        ahead = 0 if self.config.warm_start else 1
        limit = self._threads * (1 + ahead)
        from cm_bnb_ros.pipeline._dask_worker import solve_task

        while self._pending and len(self._running) < limit:
            job = self._pending.popleft()
            init = (self._warm.start_for(job.index, self.settings.r_max) if self.config.warm_start
                    else None)
            fut = self._client.submit(solve_task, self._name, job, init,
                                      key=f"{self._name}-window-{job.index}", pure=False)
            self._running[fut] = (job, init)
            fut.add_done_callback(self._finished.put)

    def _collect(self, timeout: float) -> None:
        """Take the results of the tasks done (waiting up to ``timeout`` s for one)."""
        if self._running:
            try:
                first = self._finished.get(timeout=timeout) if timeout > 0 else \
                    self._finished.get_nowait()
            except queue.Empty:
                first = None
            done = [] if first is None else [first]
            while True:
                try:
                    done.append(self._finished.get_nowait())
                except queue.Empty:
                    break
            for fut in done:
                entry = self._running.pop(fut, None)
                if entry is not None:
                    self._take(fut, *entry)
        elif timeout > 0 and self._pending:
            time.sleep(min(timeout, 0.05))  # no worker thread yet: wait for the cluster
        self._dispatch()

    def _take(self, fut: Any, job: WindowJob, init: tuple | None) -> None:
        status = fut.status
        if status == "finished":
            try:
                res = fut.result()
            except Exception as e:  # noqa: BLE001 - a result that cannot be read back
                res = self._failed(job, f"{type(e).__name__}: {e}", init=init)
        elif status == "error":
            e = fut.exception()
            res = self._failed(job, f"the Dask task failed ({type(e).__name__}: {e})", init=init)
        else:
            res = self._failed(job, f"the Dask task was {status} (the scheduler lost it)",
                               init=init)
        fut.release()
        if not isinstance(res, WindowResult) or res.index != job.index:  # pragma: no cover
            res = self._failed(job, "the Dask task returned something else", init=init)
        if job.received_at:
            res = replace(res, latency_s=time.monotonic() - job.received_at)
        self._record(res)
