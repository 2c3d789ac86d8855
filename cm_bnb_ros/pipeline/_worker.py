"""The workers of :class:`~cm_bnb_ros.pipeline.pool.SolverPool`: their configuration, the
worker process and the pool's handle of one (private to :mod:`cm_bnb_ros.pipeline.pool`).

* :class:`PoolConfig` (re-exported by :mod:`cm_bnb_ros.pipeline.pool`) -- how many
  workers run, with how many threads, against the available cores
  (:func:`available_cores`; ``global_workers`` :data:`AUTO_GLOBAL_WORKERS` takes the
  cores the first solves leave), and the pool's queue limits.
* :func:`worker_main` -- what a spawned worker runs: numba threads, warm-up, ``ready``
  (a global-search worker: its lower priority, ``ready``, then its warm-up), then ``(job,
  init, warm, chain)`` messages in, ``("result", WindowResult)`` messages out. With
  ``chain`` the worker merges ``warm`` (the pool's
  :class:`~cm_bnb_ros.pipeline.warm_start.WarmStart` when it sent the job) with its own
  latest estimates and starts from what that gives (``init`` is then the pool's guess):
  a job queued behind another in the worker's pipe starts from the estimates up to the
  window just before. Without it, ``init`` as sent (a global search's first estimate).
* :class:`Worker`, :func:`spawn`, :func:`stop_all`, :func:`exit_reason` and
  :func:`release` -- the parent's handle of a worker: starting, stopping and closing it.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from typing import Any

from cm_bnb_ros.core.checks import check_count, check_flag
from cm_bnb_ros.core.result import Status
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.settings import AUTO_GLOBAL_WORKERS, DROP_POLICIES, default
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job, warm_up
from cm_bnb_ros.pipeline.warm_start import WarmStart

__all__ = ["Worker", "release", "spawn", "stop_all", "exit_reason", "worker_main",
           "SOLVE", "GLOBAL", "GLOBAL_NICE", "DROP_POLICIES", "PoolConfig",
           "AUTO_GLOBAL_WORKERS", "available_cores"]

#: Worker roles: the first solve of every window, in order; the global search.
SOLVE, GLOBAL = "solve", "global"
#: Niceness added to global-search workers: they run on what the first solves leave idle.
GLOBAL_NICE = 19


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

    The defaults are the rows of :mod:`cm_bnb_ros.pipeline.settings` (the node's).

    Attributes:
        pool_size: worker processes of the first solves (an integer >= 1).
        numba_threads: numba threads per worker (an integer >= 1); ``(pool_size +
            global_workers) * numba_threads`` must not exceed the available cores.
        max_in_flight: windows queued or being solved at most (an integer >=
            ``pool_size``, or workers would stay idle).
        drop_policy: ``"drop_oldest"`` or ``"block"`` (see the module docstring).
        warm_start: seed each window from the latest estimates
            (:class:`~cm_bnb_ros.pipeline.warm_start.WarmStart`: the line through them at
            its window; see the module docstring); False: every window starts from zero.
        cores: the cores to check the workers against; None: :func:`available_cores` (a
            front end may say how many it was given).
        global_workers: worker processes of the global search (an integer >= 0; 0: none),
            or :data:`AUTO_GLOBAL_WORKERS` (-1): the cores the first solves leave,
            ``max(0, cores // numba_threads - pool_size)`` -- 1 with ``pool_size`` 1 on two
            cores, 0 (no global search) on one. Resolved here, once: the attribute holds
            the number of workers, never -1. An explicit number is checked against the
            cores like ``pool_size``.
        max_wait_s: a window that has waited longer than this for a worker (since its
            job's ``received_at``, on ``time.monotonic()``; jobs without one never) is
            dropped before it is handed out: it could no longer meet its deadline, and its
            solve would delay the windows behind it (> 0 s, may be inf: never; the node sets
            0.8 of its ``deadline_s``: ``node.params.WAIT_SHARE``). The count bound
            ``max_in_flight`` applies as well.

    Raises:
        ConfigError: the first bad value, ``key`` its field name (the cores check:
            ``"numba_threads"``).
    """

    pool_size: int = default("pool_size")
    numba_threads: int = default("numba_threads")
    max_in_flight: int = default("max_in_flight")
    drop_policy: str = default("drop_policy")
    warm_start: bool = True
    cores: int | None = None
    global_workers: int = default("global_workers")
    max_wait_s: float = math.inf

    def __post_init__(self) -> None:
        for key in ("pool_size", "numba_threads", "max_in_flight"):
            object.__setattr__(self, key, check_count(getattr(self, key), key))
        g = self.global_workers
        if isinstance(g, bool) or not isinstance(g, int) or g < AUTO_GLOBAL_WORKERS:
            raise ConfigError(f"must be an integer >= 0, or {AUTO_GLOBAL_WORKERS} (auto: the "
                              f"cores the first solves leave); got {g!r}", key="global_workers")
        if self.drop_policy not in DROP_POLICIES:
            raise ConfigError(f"must be one of {', '.join(DROP_POLICIES)}; "
                              f"got {self.drop_policy!r}", key="drop_policy")
        check_flag(self.warm_start, "warm_start")
        w = self.max_wait_s
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w > 0:
            raise ConfigError(f"must be a positive number of seconds (inf: never); got {w!r}",
                              key="max_wait_s")
        object.__setattr__(self, "max_wait_s", float(w))
        cores = available_cores() if self.cores is None else check_count(self.cores, "cores")
        n, k = self.pool_size, self.numba_threads
        if g == AUTO_GLOBAL_WORKERS:
            g = max(0, cores // k - n)
            object.__setattr__(self, "global_workers", g)
        if (n + g) * k > cores:
            what = (f"pool_size * numba_threads = {n} * {k}" if not g else
                    f"(pool_size + global_workers) * numba_threads = ({n} + {g}) * {k}")
            lower = "pool_size, global_workers" if g else "pool_size"
            raise ConfigError(f"is too many: {what} = {(n + g) * k} exceeds the {cores} "
                              f"available cores; lower {lower} or numba_threads",
                              key="numba_threads")
        if self.max_in_flight < n:
            raise ConfigError(f"({self.max_in_flight}) must be at least pool_size ({n}), or "
                              "workers would stay idle", key="max_in_flight")


# --------------------------------------------------------------------------- worker
def worker_main(conn: Connection, settings: SolveSettings, numba_threads: int, warm: bool,
                camera: Any, nice: int = 0) -> None:
    """Worker process: warm up and say ready (with the seconds its warm-up took), then solve
    jobs until told to stop (None/EOF); with ``nice`` (a global-search worker), lower its
    priority and say ready first, then warm up.

    The pool (and the node, which subscribes to nothing before it) waits for every worker's
    ready. A first solve must not pay for its worker's warm-up; a global search may: it runs
    on what the first solves leave, and its first job waits in the pipe until the warm-up is
    done. Warming up before ready, a global-search worker, niced, held a busy machine's
    start-up back (and, at the parent's priority, still took its share of the cores the
    others warm up on). A failing deferred warm-up is left to its jobs to report, window by
    window (a startup_error after ready would have the pool replace the worker forever)."""
    # Ctrl-C in a terminal reaches the whole process group: the parent decides when the
    # workers stop (it finishes or reports the windows in flight first).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pid = os.getpid()
    try:
        from cm_bnb_ros._numba import set_num_threads

        set_num_threads(numba_threads)
        t0 = time.perf_counter()
        if warm and not nice:
            warm_up(settings, camera)
        took = time.perf_counter() - t0
        if nice:
            _lower_priority(nice)
        conn.send(("ready", pid, took))
    except Exception as e:  # noqa: BLE001 - reported to the parent, which gives up
        try:
            conn.send(("startup_error", pid, f"{type(e).__name__}: {e}"))
        finally:
            return
    if warm and nice:
        try:
            warm_up(settings, camera)
        except Exception:  # noqa: BLE001 - its jobs report what fails, window by window
            pass
    seen = camera  # the camera model whose cached tables this worker keeps
    own = WarmStart()  # the latest estimates this worker knows
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            _exit_now(conn)
        if msg is None:
            _exit_now(conn)
        job, init, sent, chain = msg
        if chain:
            own = own.merged(sent)  # a chained job always carries the pool's
            init = own.start_for(job.index, settings.r_max)
        try:
            cam = job.camera
            if cam is None:
                cam = camera
            elif cam == seen:
                cam = seen  # an equal model: reuse its tables
            else:
                seen = cam
            res = replace(solve_job(settings, cam, job, init), worker_pid=pid)
            if res.ok and chain:
                own = own.with_estimate(res.index, res.omega)
        except Exception as e:  # noqa: BLE001 - a failed window, not a dead worker
            res = job.unsolved(settings.method, Status.ERROR, f"{type(e).__name__}: {e}",
                               init=init, worker_pid=pid)
        try:
            conn.send(("result", res))
        except (OSError, BrokenPipeError):
            return


def _lower_priority(nice: int) -> None:
    """Add ``nice`` to the niceness of every thread of this process (Linux keeps one per
    thread: the threads a warm-up started, numba's among them, would keep the old one), and
    so of the threads started later, which inherit it."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # pragma: no cover - not Linux: the process's niceness
        tids = []
    try:
        if not tids:
            os.nice(nice)  # pragma: no cover
        for tid in tids:
            try:
                os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except OSError:  # pragma: no cover - a platform without priorities
        pass


def _exit_now(conn: Connection) -> None:
    """End a stopped worker at once: flush its output, close its pipe and ``os._exit(0)``.

    Everything it made has been sent; a normal interpreter exit would only tear down the
    compiled kernels and their LLVM state (~0.4 s here), which the parent's
    :func:`stop_all` would wait for at every shutdown."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    try:
        conn.close()
    except OSError:
        pass
    os._exit(0)


# ------------------------------------------------------------------- parent side
@dataclass(eq=False)
class Worker:
    """The parent's handle of one worker: its process, pipe, state and current job."""

    proc: mp.process.BaseProcess
    conn: Connection
    role: str = SOLVE
    ready: bool = False
    #: the jobs sent to it and not answered yet, oldest first, each with the init sent
    tasks: deque = field(default_factory=deque)
    started_at: float = field(default_factory=time.monotonic)

    @property
    def job(self) -> WindowJob | None:
        """The job it is solving now (the oldest unanswered), or None when idle."""
        return self.tasks[0][0] if self.tasks else None

    @property
    def init(self) -> tuple | None:
        """The init sent with :attr:`job`."""
        return self.tasks[0][1] if self.tasks else None


def spawn(ctx: Any, role: str, settings: SolveSettings, numba_threads: int, warm: bool,
          camera: Any) -> Worker:
    """Start one worker process of ``role`` (:data:`SOLVE` or :data:`GLOBAL`, the latter
    at niceness +:data:`GLOBAL_NICE`) in the multiprocessing context ``ctx``."""
    parent, child = ctx.Pipe(duplex=True)
    nice = GLOBAL_NICE if role == GLOBAL else 0
    proc = ctx.Process(target=worker_main, name=f"cm_bnb_{role}",
                       args=(child, settings, numba_threads, warm, camera, nice), daemon=True)
    proc.start()
    child.close()
    return Worker(proc=proc, conn=parent, role=role)


def exit_reason(w: Worker) -> str:
    """How a dead worker ended: ``"killed by signal N"`` or ``"exit code N"``."""
    code = w.proc.exitcode
    if code is None:
        w.proc.join(1.0)
        code = w.proc.exitcode
    return f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"


def stop_all(workers: list[Worker], timeout: float) -> None:
    """Stop and join ``workers``: ask each (a busy one, and a low-priority global-search one,
    is terminated at once: a solve does not read its pipe, and a niced process may wait long
    for the CPU), wait up to ``timeout`` s, then SIGTERM, then SIGKILL; release all."""
    for w in workers:
        try:
            w.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        if (w.job is not None or w.role == GLOBAL) and w.proc.is_alive():
            w.proc.terminate()
    deadline = time.monotonic() + timeout
    for w in workers:
        w.proc.join(max(0.0, deadline - time.monotonic()))
    for w in workers:
        if w.proc.is_alive():
            w.proc.terminate()
            w.proc.join(2.0)
        if w.proc.is_alive():
            w.proc.kill()
            w.proc.join(2.0)
        release(w)


def release(w: Worker) -> None:
    """Close a stopped worker's pipe and process handle (a process still running keeps its
    handle: ``Process.close`` refuses, and the OS reaps it at exit)."""
    w.conn.close()
    try:
        w.proc.close()
    except ValueError:
        pass
