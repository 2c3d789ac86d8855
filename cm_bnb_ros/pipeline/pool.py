"""A process pool that solves windows of events in order (ROS-free).

:class:`SolverPool` runs ``pool_size`` worker processes (``spawn`` start method: fork is
unsafe once DDS threads exist in the parent). Each worker sets numba's thread count,
warms the solver's kernels up on a tiny problem (so the first real window is not slowed
by compilation or cache loading), reports ``ready``, then solves one window at a time.

* Jobs (:class:`WindowJob`: numpy arrays plus the frozen camera and
  :class:`SolverSettings`) wait in a queue until a worker is free. At most
  ``max_in_flight`` windows are queued or being solved; when the pool falls behind, the
  drop policy applies: ``"drop_oldest"`` discards the oldest window still waiting (or the
  new one when every window in flight is already being solved), ``"block"`` makes
  :meth:`SolverPool.submit` wait for a free slot. Every dropped window is counted and
  passed to the ``on_drop`` callback (the node logs it).
* The previous window's estimate is the initial incumbent of the next solve (``init`` of
  :func:`~cm_bnb_ros.core.bnb.solve_bnb`, the start of the local methods): the estimate of
  the latest window solved *when the job is handed to a worker*. With one worker that is
  always the window just before (unless it was dropped or failed), so results do not
  depend on timing.
* Results (:class:`WindowResult`) come back in window order: a result is released once
  every earlier window has its result (dropped windows are skipped).
* A worker that dies is replaced; the window it was solving is reported as failed
  (``ok=False`` and the reason in ``error``). A solver exception is a failed window too,
  and the worker keeps going.
* :meth:`SolverPool.close` stops the workers (asks, then terminates, then kills) and joins
  them: no zombies are left.

The pool is driven by the caller's thread (``submit`` / ``poll`` / ``drain``); it starts
no threads of its own.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection, wait

import numpy as np

from cm_bnb_ros.errors import ConfigError, SolverError
from cm_bnb_ros.pipeline.solving import (METHODS, CameraParams, SolveSettings, WindowJob, available_cores,
                                solve_window, warm_up)

__all__ = [
    "METHODS",
    "DROP_POLICIES",
    "SolverSettings",
    "CameraParams",
    "WindowJob",
    "WindowResult",
    "PoolStats",
    "SolverPool",
    "solve_job",
    "available_cores",
]

DROP_POLICIES = ("drop_oldest", "block")

# A worker that dies before it is ready this many times in a row means the pool is broken.
_MAX_START_FAILURES = 3

#: The node's name for :class:`~cm_bnb_ros.pipeline.solving.SolveSettings`.
SolverSettings = SolveSettings


# ------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class WindowResult:
    """The outcome of one window (``ok`` False: failed, see ``error``).

    ``omega`` is rad/s (camera optical frame); ``contrast`` the discrete contrast at it;
    ``upper_bound``/``gap`` NaN for the local methods; ``solve_s`` the solver's own time in
    the worker; ``latency_s`` from ``received_at`` to the result reaching the pool.
    """

    index: int
    start_ns: int
    end_ns: int
    frame_id: str
    ok: bool
    omega: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    contrast: float = math.nan
    upper_bound: float = math.nan
    gap: float = math.nan
    status: str = ""
    iterations: int = 0
    n_events: int = 0
    n_total: int = 0
    capped: bool = False
    solve_s: float = math.nan
    latency_s: float = math.nan
    init: tuple[float, float, float] | None = None
    worker_pid: int = 0
    error: str = ""
    image: np.ndarray | None = None

    @property
    def centre_ns(self) -> int:
        """The window's centre in the events' clock (the stamp of its estimate)."""
        return (int(self.start_ns) + int(self.end_ns)) // 2


@dataclass
class PoolStats:
    """Counters of a :class:`SolverPool` (windows; plus worker restarts)."""

    submitted: int = 0
    dropped: int = 0
    solved: int = 0
    failed: int = 0
    restarts: int = 0


# -------------------------------------------------------------------- the solve itself
def solve_job(settings: SolverSettings, camera, job: WindowJob, init=None) -> WindowResult:
    """Solve ``job`` here (what a worker does; also usable offline).

    Args:
        settings: the solver settings.
        camera: a :class:`~cm_bnb_ros.core.camera.CameraModel` (or :class:`CameraParams`).
        job: the window.
        init: initial incumbent / start, (3,) rad/s, or None.
    Returns:
        a :class:`WindowResult` (``latency_s`` and ``worker_pid`` left unset).
    Raises:
        InputError, SolverError: bad events (e.g. outside the image) or solver failure.
    """
    res, contrast, image = solve_window(settings, camera, job, init)
    return WindowResult(
        index=job.index, start_ns=job.start_ns, end_ns=job.end_ns, frame_id=job.frame_id,
        ok=True, omega=tuple(float(v) for v in res.omega), contrast=float(contrast),
        upper_bound=float(res.upper_bound), gap=float(res.gap), status=str(res.status),
        iterations=int(res.iterations), n_events=int(res.n_events), n_total=int(job.n_total),
        capped=bool(job.capped), solve_s=float(res.seconds),
        init=None if init is None else tuple(float(v) for v in init), image=image)


def _failed(job: WindowJob, reason: str, *, pid: int = 0, init=None) -> WindowResult:
    return WindowResult(index=job.index, start_ns=job.start_ns, end_ns=job.end_ns,
                        frame_id=job.frame_id, ok=False, n_total=int(job.n_total),
                        capped=bool(job.capped), init=init, worker_pid=pid,
                        error=" ".join(str(reason).split()))


# --------------------------------------------------------------------------- worker
def _worker_main(conn: Connection, settings: SolverSettings, numba_threads: int,
                 warm: bool) -> None:
    """Worker process: warm up, say ready, then solve jobs until told to stop (None/EOF)."""
    # Ctrl-C in a terminal reaches the whole process group: the parent decides when the
    # workers stop (it finishes or reports the windows in flight first).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pid = os.getpid()
    try:
        from cm_bnb_ros._numba import set_num_threads

        set_num_threads(numba_threads)
        t0 = time.perf_counter()
        if warm:
            warm_up(settings)
        conn.send(("ready", pid, time.perf_counter() - t0))
    except Exception as e:  # noqa: BLE001 - reported to the parent, which gives up
        try:
            conn.send(("startup_error", pid, f"{type(e).__name__}: {e}"))
        finally:
            return
    cameras: dict = {}
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if msg is None:
            return
        job, init = msg
        try:
            cam = cameras.get(job.camera)
            if cam is None:
                cameras.clear()
                cam = cameras[job.camera] = job.camera.model()
            res = solve_job(settings, cam, job, init)
        except Exception as e:  # noqa: BLE001 - a failed window, not a dead worker
            res = _failed(job, f"{type(e).__name__}: {e}", pid=pid, init=init)
        else:
            res = replace(res, worker_pid=pid)
        try:
            conn.send(("result", res))
        except (OSError, BrokenPipeError):
            return


# ----------------------------------------------------------------------------- pool
@dataclass(eq=False)
class _Worker:
    proc: mp.process.BaseProcess
    conn: Connection
    ready: bool = False
    job: WindowJob | None = None
    init: tuple | None = None
    started_at: float = field(default_factory=time.monotonic)


def _release(w: _Worker) -> None:
    """Close a stopped worker's pipe and process handle (a process still running keeps its
    handle: ``Process.close`` refuses, and the OS reaps it at exit)."""
    w.conn.close()
    try:
        w.proc.close()
    except ValueError:
        pass


class SolverPool:
    """Solve windows in worker processes, in order, with bounded backlog (see module doc).

    Args:
        settings: :class:`SolverSettings` for every window.
        pool_size: worker processes (>= 1).
        numba_threads: numba threads per worker (>= 1); ``pool_size * numba_threads`` must
            not exceed the available cores.
        max_in_flight: windows queued or being solved at most (>= 1).
        drop_policy: ``"drop_oldest"`` or ``"block"``.
        warm_up: warm the kernels up in each worker before it takes jobs.
        on_drop: called with ``(job, reason)`` for every dropped window.
        on_event: called with one-line messages about workers (deaths, restarts).
    Raises:
        ConfigError: bad sizes or policy.
    """

    def __init__(self, settings: SolverSettings, *, pool_size: int = 1, numba_threads: int = 1,
                 max_in_flight: int = 4, drop_policy: str = "drop_oldest", warm_up: bool = True,
                 on_drop: Callable[[WindowJob, str], None] | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        if not isinstance(settings, SolverSettings):
            raise ConfigError(f"settings must be SolverSettings, got {type(settings).__name__}")
        for name, v in (("pool_size", pool_size), ("numba_threads", numba_threads),
                        ("max_in_flight", max_in_flight)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} must be a positive integer; got {v!r}")
        cores = available_cores()
        if pool_size * numba_threads > cores:
            raise ConfigError(f"pool_size * numba_threads = {pool_size} * {numba_threads} = "
                              f"{pool_size * numba_threads} exceeds the {cores} available "
                              "cores; lower one of them")
        if drop_policy not in DROP_POLICIES:
            raise ConfigError(f"drop_policy must be one of {', '.join(DROP_POLICIES)}; "
                              f"got {drop_policy!r}")
        self.settings = settings
        self.pool_size = pool_size
        self.numba_threads = numba_threads
        self.max_in_flight = max_in_flight
        self.drop_policy = drop_policy
        self.warm = warm_up
        self.on_drop = on_drop
        self.on_event = on_event
        self.stats = PoolStats()
        self._ctx = mp.get_context("spawn")
        self._workers: list[_Worker] = []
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
        for _ in range(self.pool_size):
            self._workers.append(self._spawn())
        deadline = time.monotonic() + timeout
        while not all(w.ready for w in self._workers):
            left = deadline - time.monotonic()
            if left <= 0:
                self.close()
                raise SolverError(f"the solver workers were not ready within {timeout:g} s")
            self._collect(min(left, 0.5), starting=True)

    def _spawn(self) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, name="cm_bnb_solver",
                                 args=(child, self.settings, self.numba_threads, self.warm),
                                 daemon=True)
        proc.start()
        child.close()
        return _Worker(proc=proc, conn=parent)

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
            _release(w)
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
        if self.in_flight >= self.max_in_flight:
            if self.drop_policy == "block":
                while self.in_flight >= self.max_in_flight:
                    if stop is not None and stop():
                        self._drop(job, "shutting down while waiting for a free slot")
                        return out + self._release()
                    self._collect(0.05)
                    out.extend(self._release())
            elif self._pending:
                old = self._pending.popleft()
                self._order.remove(old.index)
                self._drop(old, f"the pool is behind ({self.max_in_flight} windows in flight); "
                                f"dropped the oldest waiting window for window {job.index}")
            else:
                self._drop(job, f"the pool is behind (all {self.max_in_flight} windows in "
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
            self._done[job.index] = _failed(job, "not solved: the pool was shut down")
            self.stats.failed += 1
        self._pending.clear()
        for w in list(self._workers):
            if w.job is not None:
                job = w.job
                self._done[job.index] = _failed(job, f"not finished within the {timeout:g} s "
                                                     "shutdown allowance", pid=w.proc.pid or 0,
                                                init=w.init)
                self.stats.failed += 1
                w.job = None
                self._retire(w, replace_it=False)
        out.extend(self._release())
        return out

    # ------------------------------------------------------------------ internals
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
            init = self._last_omega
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
        dead: list[_Worker] = []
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
        seen: list[_Worker] = []
        for w in dead:
            if w in seen:
                continue
            seen.append(w)
            if any(w is x for x in self._workers):
                self._worker_died(w)
        self._dispatch()

    def _handle(self, w: _Worker, msg: tuple, starting: bool) -> None:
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
                self._last_omega, self._last_index = res.omega, res.index
        else:
            self.stats.failed += 1
        self._done[res.index] = res

    def _worker_died(self, w: _Worker) -> None:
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
            self._finish(_failed(job, f"the solver worker {pid} died ({how})", pid=pid,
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

    def _retire(self, w: _Worker, *, replace_it: bool) -> None:
        if w.proc.is_alive():
            w.proc.kill()
        w.proc.join(2.0)
        _release(w)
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

