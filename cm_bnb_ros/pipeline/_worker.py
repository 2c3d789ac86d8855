"""The worker process of :class:`~cm_bnb_ros.pipeline.pool.SolverPool`, and the pool's
handle of one (private to :mod:`cm_bnb_ros.pipeline.pool`).

* :func:`worker_main` -- what a spawned worker runs: numba threads, warm-up, ``ready``,
  then ``(job, init)`` messages in, ``("result", WindowResult)`` messages out.
* :class:`Worker` / :func:`release` -- the parent's handle of a worker, and closing it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from typing import Any

from cm_bnb_ros.core.result import Status
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job, warm_up

__all__ = ["Worker", "release", "worker_main"]


# --------------------------------------------------------------------------- worker
def worker_main(conn: Connection, settings: SolveSettings, numba_threads: int, warm: bool,
                camera: Any) -> None:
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
    seen = camera  # the camera model whose cached tables this worker keeps
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if msg is None:
            return
        job, init = msg
        try:
            cam = job.camera
            if cam is None:
                cam = camera
            elif cam == seen:
                cam = seen  # an equal model: reuse its tables
            else:
                seen = cam
            res = replace(solve_job(settings, cam, job, init), worker_pid=pid)
        except Exception as e:  # noqa: BLE001 - a failed window, not a dead worker
            res = job.unsolved(settings.method, Status.ERROR, f"{type(e).__name__}: {e}",
                               init=init, worker_pid=pid)
        try:
            conn.send(("result", res))
        except (OSError, BrokenPipeError):
            return


# ------------------------------------------------------------------- parent side
@dataclass(eq=False)
class Worker:
    """The parent's handle of one worker: its process, pipe, state and current job."""

    proc: mp.process.BaseProcess
    conn: Connection
    ready: bool = False
    job: WindowJob | None = None
    init: tuple | None = None
    started_at: float = field(default_factory=time.monotonic)


def release(w: Worker) -> None:
    """Close a stopped worker's pipe and process handle (a process still running keeps its
    handle: ``Process.close`` refuses, and the OS reaps it at exit)."""
    w.conn.close()
    try:
        w.proc.close()
    except ValueError:
        pass
