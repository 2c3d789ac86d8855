"""THE worker pool: solves windows of events in order in worker processes (ROS-free).

Used by the node (``rotation_estimator``) and by ``cm-bnb estimate``.

* :class:`PoolConfig` -- the pool's settings and their checks (sizes, drop policy, warm
  start, ``pool_size * numba_threads`` against the available cores).
* :class:`SolverPool` -- ``pool_size`` worker processes (``spawn`` start method: fork is
  unsafe once DDS threads exist in the parent). Each worker sets numba's thread count,
  warms the solver's kernels up on a tiny problem (so the first real window is not slowed
  by compilation or cache loading), reports ``ready``, then solves one window at a time
  with :func:`~cm_bnb_ros.pipeline.solving.solve_job`.

How it behaves:

* Jobs (:class:`~cm_bnb_ros.pipeline.jobs.WindowJob`: numpy arrays; the camera is the
  pool's ``camera`` unless the job carries its own) wait in a queue until a worker is
  free. At most ``max_in_flight`` windows are queued or being solved; when the pool falls
  behind, the drop policy applies: ``"drop_oldest"`` discards the oldest window still
  waiting (or the new one when every window in flight is already being solved),
  ``"block"`` makes :meth:`SolverPool.submit` wait for a free slot (nothing is dropped).
  Every dropped window is counted and passed to the ``on_drop`` callback (the node logs
  it).
* With ``warm_start`` the previous window's estimate is the initial incumbent of the next
  solve (``init`` of :func:`~cm_bnb_ros.core.bnb.solve_bnb`, the start of the local
  methods): the estimate of the latest window solved *when the job is handed to a
  worker*. With one worker that is always the window just before (unless it was dropped
  or unsolved), so results do not depend on timing. Without it every window starts from
  zero (results never depend on timing).
* Results (:class:`~cm_bnb_ros.core.result.WindowResult`) come back in window order: a
  result is released once every earlier window has its result (dropped windows are
  skipped).
* A window with fewer than ``settings.min_events`` events is a ``skipped`` result; a
  solver exception is an ``error`` result (reason in ``error``) and the worker keeps
  going. A worker that dies is replaced; the window it was solving is an ``error`` result.
* :meth:`SolverPool.close` stops the workers (asks, then terminates, then kills) and joins
  them: no zombies are left.

The pool is driven by the caller's thread (``submit`` / ``poll`` / ``drain``); it starts
no threads of its own.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import wait
from typing import Any

from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.errors import ConfigError, SolverError
from cm_bnb_ros.pipeline._worker import Worker, release, worker_main
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.solving import SolveSettings

__all__ = ["DROP_POLICIES", "PoolConfig", "PoolStats", "SolverPool", "available_cores"]

#: Values of :attr:`PoolConfig.drop_policy`.
DROP_POLICIES = ("drop_oldest", "block")

# A worker that dies before it is ready this many times in a row means the pool is broken.
_MAX_START_FAILURES = 3


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


# ------------------------------------------------------------------------- config
@dataclass(frozen=True)
class PoolConfig:
    """How a :class:`SolverPool` runs (frozen; validated on construction).

    Attributes:
        pool_size: worker processes (an integer >= 1).
        numba_threads: numba threads per worker (an integer >= 1); ``pool_size *
            numba_threads`` must not exceed the available cores.
        max_in_flight: windows queued or being solved at most (an integer >=
            ``pool_size``, or workers would stay idle).
        drop_policy: ``"drop_oldest"`` or ``"block"`` (see the module docstring).
        warm_start: seed each window with the latest estimate (see the module docstring);
            False: every window starts from zero.
        cores: the cores to check ``pool_size * numba_threads`` against; None:
            :func:`available_cores` (a front end may say how many it was given).

    Raises:
        ConfigError: the first bad value, ``key`` its field name (the cores check:
            ``"numba_threads"``).
    """

    pool_size: int = 1
    numba_threads: int = 1
    max_in_flight: int = 4
    drop_policy: str = "drop_oldest"
    warm_start: bool = True
    cores: int | None = None

    def __post_init__(self) -> None:
        for key in ("pool_size", "numba_threads", "max_in_flight"):
            object.__setattr__(self, key, self.check_count(key, getattr(self, key)))
        if self.drop_policy not in DROP_POLICIES:
            raise ConfigError(f"must be one of {', '.join(DROP_POLICIES)}; "
                              f"got {self.drop_policy!r}", key="drop_policy")
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"must be true or false; got {self.warm_start!r}", key="warm_start")
        cores = available_cores() if self.cores is None else int(self.cores)
        n, k = self.pool_size, self.numba_threads
        if n * k > cores:
            raise ConfigError(f"is too many: pool_size * numba_threads = {n} * {k} = {n * k} "
                              f"exceeds the {cores} available cores; lower pool_size or "
                              "numba_threads", key="numba_threads")
        if self.max_in_flight < n:
            raise ConfigError(f"({self.max_in_flight}) must be at least pool_size ({n}), or "
                              "workers would stay idle", key="max_in_flight")

    @staticmethod
    def check_count(key: str, value: Any) -> int:
        """The check of ``pool_size`` / ``numba_threads`` / ``max_in_flight``: an integer
        >= 1 (bool refused); returns it as an ``int``.

        Raises:
            ConfigError: keyed ``key``.
        """
        try:
            ok = not isinstance(value, bool) and int(value) == value and value >= 1
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ConfigError(f"must be an integer >= 1; got {value!r}", key=key)
        return int(value)


@dataclass
class PoolStats:
    """Counters of a :class:`SolverPool` (windows; plus worker restarts). ``failed``
    counts every window without an estimate (errors and skipped ones), ``skipped`` the
    latter."""

    submitted: int = 0
    dropped: int = 0
    solved: int = 0
    failed: int = 0
    skipped: int = 0
    restarts: int = 0


class SolverPool:
    """Solve windows in worker processes, in order, with bounded backlog (see module doc).

    Args:
        settings: the :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` of every window.
        config: the :class:`PoolConfig`.
        camera: the :class:`~cm_bnb_ros.core.camera.CameraModel` sent to each worker once
            (jobs that carry their own camera use that one); None: every job carries one.
        warm_up: warm the kernels up in each worker before it takes jobs.
        on_drop: called with ``(job, reason)`` for every dropped window.
        on_event: called with one-line messages about workers (deaths, restarts).

    Raises:
        ConfigError: ``settings`` or ``config`` of the wrong type.
    """

    def __init__(self, settings: SolveSettings, config: PoolConfig, *, camera: Any = None,
                 warm_up: bool = True, on_drop: Callable[[WindowJob, str], None] | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        if not isinstance(settings, SolveSettings):
            raise ConfigError(f"must be SolveSettings, got {type(settings).__name__}",
                              key="settings")
        if not isinstance(config, PoolConfig):
            raise ConfigError(f"must be PoolConfig, got {type(config).__name__}", key="config")
        self.settings = settings
        self.config = config
        self.camera = camera
        self.warm = warm_up
        self.on_drop = on_drop
        self.on_event = on_event
        self.stats = PoolStats()
        self._ctx = mp.get_context("spawn")
        self._workers: list[Worker] = []
        self._pending: deque[WindowJob] = deque()
        self._order: deque[int] = deque()  # indices awaiting release, in submission order
        self._done: dict[int, WindowResult] = {}
        self._last_omega: tuple | None = None
        self._last_index = -1  # window index of _last_omega
        self._start_failures = 0
        self._closed = False
        self._started = False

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
        for _ in range(self.config.pool_size):
            self._workers.append(self._spawn())
        deadline = time.monotonic() + timeout
        while not all(w.ready for w in self._workers):
            left = deadline - time.monotonic()
            if left <= 0:
                self.close()
                raise SolverError(f"the solver workers were not ready within {timeout:g} s")
            self._collect(min(left, 0.5), starting=True)

    def _spawn(self) -> Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=worker_main, name="cm_bnb_solver",
                                 args=(child, self.settings, self.config.numba_threads,
                                       self.warm, self.camera),
                                 daemon=True)
        proc.start()
        child.close()
        return Worker(proc=proc, conn=parent)

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the current workers."""
        return [w.proc.pid for w in self._workers if w.proc.pid is not None]

    @property
    def in_flight(self) -> int:
        """Windows queued or being solved."""
        return len(self._pending) + sum(1 for w in self._workers if w.job is not None)

    @property
    def queued(self) -> int:
        """Windows waiting for a worker."""
        return len(self._pending)

    @property
    def waiting_results(self) -> int:
        """Results held back until an earlier window finishes."""
        return len(self._done)

    def close(self, timeout: float = 5.0) -> None:
        """Stop and join every worker (ask, then SIGTERM, then SIGKILL). Idempotent.

        Windows still queued or running are abandoned (call :meth:`drain` first).
        """
        if self._closed:
            return
        self._closed = True
        for w in self._workers:
            try:
                w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        deadline = time.monotonic() + timeout
        for w in self._workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
        for w in self._workers:
            if w.proc.is_alive():
                w.proc.terminate()
                w.proc.join(2.0)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(2.0)
            release(w)
        self._workers.clear()
        self._pending.clear()

    def __enter__(self) -> SolverPool:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------------- jobs
    def submit(self, job: WindowJob, *, stop: Callable[[], bool] | None = None
               ) -> list[WindowResult]:
        """Queue ``job``; returns the results that became ready meanwhile (in order).

        With ``drop_policy="block"`` this waits until fewer than ``max_in_flight`` windows
        are in flight (``stop()`` returning True abandons the wait and drops ``job``).
        """
        if self._closed:
            raise SolverError("the pool is closed")
        if not self._started:
            self.start()
        out: list[WindowResult] = []
        self.stats.submitted += 1
        limit = self.config.max_in_flight
        if self.in_flight >= limit:
            if self.config.drop_policy == "block":
                while self.in_flight >= limit:
                    if stop is not None and stop():
                        self._drop(job, "shutting down while waiting for a free slot")
                        return out + self._release()
                    self._collect(0.05)
                    out.extend(self._release())
            elif self._pending:
                old = self._pending.popleft()
                self._order.remove(old.index)
                self._drop(old, f"the pool is behind ({limit} windows in flight); "
                                f"dropped the oldest waiting window for window {job.index}")
            else:
                self._drop(job, f"the pool is behind (all {limit} windows in "
                                "flight are being solved)")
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
        self._collect(timeout)
        return self._release()

    def drain(self, timeout: float) -> list[WindowResult]:
        """Wait up to ``timeout`` s for every window in flight; return all remaining results.

        Windows not finished by then are returned as failed (``error`` says so) and the
        workers solving them are stopped (not replaced: drain is for shutting down).
        """
        out: list[WindowResult] = []
        if self._closed or not self._started:
            return out
        deadline = time.monotonic() + timeout
        while self.in_flight:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._collect(min(left, 0.1))
            out.extend(self._release())
        for job in list(self._pending):
            self._done[job.index] = self._failed(job, "not solved: the pool was shut down")
            self.stats.failed += 1
        self._pending.clear()
        for w in list(self._workers):
            if w.job is not None:
                job = w.job
                self._done[job.index] = self._failed(
                    job, f"not finished within the {timeout:g} s shutdown allowance",
                    pid=w.proc.pid or 0, init=w.init)
                self.stats.failed += 1
                w.job = None
                self._retire(w, replace_it=False)
        out.extend(self._release())
        return out

    # ------------------------------------------------------------------ internals
    def _failed(self, job: WindowJob, reason: str, *, pid: int = 0,
                init: tuple | None = None) -> WindowResult:
        return job.unsolved(self.settings.method, Status.ERROR, reason, init=init,
                            worker_pid=pid)

    def _drop(self, job: WindowJob, reason: str) -> None:
        self.stats.dropped += 1
        if self.on_drop is not None:
            self.on_drop(job, reason)

    def _dispatch(self) -> None:
        for w in self._workers:
            if not self._pending:
                return
            if not w.ready or w.job is not None:
                continue
            job = self._pending.popleft()
            init = self._last_omega if self.config.warm_start else None
            try:
                w.conn.send((job, init))
            except (OSError, BrokenPipeError):
                self._pending.appendleft(job)
                continue  # the death is noticed by _collect
            w.job, w.init = job, init

    def _collect(self, timeout: float, *, starting: bool = False) -> None:
        """Receive what the workers sent (waiting up to ``timeout``), handle deaths."""
        if not self._workers:
            return
        conns = {w.conn: w for w in self._workers}
        sentinels = {w.proc.sentinel: w for w in self._workers}
        try:
            ready = wait(list(conns) + list(sentinels), timeout)
        except OSError:  # pragma: no cover - a handle closed under us
            ready = []
        dead: list[Worker] = []
        for r in ready:
            if r in conns:
                w = conns[r]
                while True:
                    try:
                        if not w.conn.poll():
                            break
                        msg = w.conn.recv()
                    except (EOFError, OSError):
                        dead.append(w)
                        break
                    self._handle(w, msg, starting)
            elif r in sentinels:
                w = sentinels[r]
                # Read what it sent before it exited.
                try:
                    while w.conn.poll():
                        self._handle(w, w.conn.recv(), starting)
                except (EOFError, OSError):
                    pass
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
            job = w.job
            w.job, w.init = None, None
            if job is None or job.index != res.index:  # pragma: no cover - protocol error
                return
            if job.received_at:
                res = replace(res, latency_s=time.monotonic() - job.received_at)
            self._finish(res)

    def _finish(self, res: WindowResult) -> None:
        if res.ok:
            self.stats.solved += 1
            if res.index > self._last_index:
                self._last_omega = tuple(float(v) for v in res.omega)
                self._last_index = res.index
        else:
            self.stats.failed += 1
            self.stats.skipped += int(res.status == Status.SKIPPED)
        self._done[res.index] = res

    def _worker_died(self, w: Worker) -> None:
        code = w.proc.exitcode
        if code is None:
            w.proc.join(1.0)
            code = w.proc.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        pid = w.proc.pid or 0
        if w.job is not None:
            job = w.job
            self._event(f"solver worker {pid} died ({how}) while solving window {job.index}; "
                        "the window is reported as failed and the worker replaced")
            self._finish(self._failed(job, f"the solver worker {pid} died ({how})", pid=pid,
                                      init=w.init))
            w.job = None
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
            self._workers[i] = self._spawn()
            self.stats.restarts += 1
        else:
            del self._workers[i]

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)

    def _release(self) -> list[WindowResult]:
        out = []
        while self._order and self._order[0] in self._done:
            out.append(self._done.pop(self._order.popleft()))
        return out
