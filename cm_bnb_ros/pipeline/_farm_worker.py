"""The worker side of :mod:`cm_bnb_ros.pipeline.farm` (private): what a search worker runs.

A search worker holds one window's problem and its own CPU engine
(:func:`~cm_bnb_ros.core.search.engine.cpu_engine`, built once per solve) and answers two
requests of the coordinator's :class:`~cm_bnb_ros.pipeline.farm.FarmEngine`:

* ``"upper"``: the engine's ``children_upper`` of some children (with their parents'
  records), the deadline given as *remaining seconds* (re-based on this process's clock:
  the coordinator's clock need not agree with ours);
* ``"value"``: the exact objective at some of a step's centres (``Engine.value``).

Each answer carries the engine's running totals (bound evaluations and its ``extra``) and
the seconds the engine took, so the coordinator can sum the counters and tell its own
overhead from the work.

* :func:`warm` -- compile (or load from numba's cache) every kernel a search worker runs,
  on a tiny window, once per process.
* :class:`SearchState` and :func:`answer` -- one worker's engine of the current solve and
  one request answered (the same code for both backends).
* :func:`local_main` -- a local spawn worker: warm up, say ready, answer requests from its
  pipe until told to stop.
* :func:`dask_warm`, :func:`dask_answer`, :func:`dask_forget`, :func:`dask_held` -- the
  Dask tasks (plain functions: ``distributed`` is not imported here; the worker processes'
  engines live in a module-level cache keyed by farm, solve and slot).

Discrete records (the sure/maybe classification a box's children reuse) are sent
*detached*: one record holding its whole ancestry's sure pixels and no parent
(:func:`detach`), which loads the same sure image.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from cm_bnb_ros.pipeline._worker import _exit_now  # the window pool's: the same ending

__all__ = ["SearchState", "answer", "detach", "warm", "local_main", "dask_warm", "dask_answer",
           "dask_forget", "dask_held"]

_WARMED = False  # this process has run warm()
_WARM_LOCK = threading.Lock()


def warm() -> float:
    """Run every kernel a search worker uses (both objectives: the mass-coupled, second-order
    and pair-coupled bounds, the discrete classification, the contrasts) once on a tiny
    window, so the first real request pays no compilation or cache load; once per process.
    Returns the seconds it took (0 when already done)."""
    global _WARMED
    with _WARM_LOCK:
        if _WARMED:
            return 0.0
        t0 = time.perf_counter()
        from cm_bnb_ros.core.model.camera import CameraModel
        from cm_bnb_ros.core.model.problem import Problem
        from cm_bnb_ros.core.model.synthetic import synthetic_events
        from cm_bnb_ros.core.search.bnb import BnBConfig, solve_bnb

        cam = CameraModel(40.0, 40.0, 15.5, 11.5, 32, 24)
        t, x, y, _p = synthetic_events(cam, (0.5, -0.3, 0.2), 150, 0.01, seed=1)
        problem = Problem.from_events(t, x, y, cam, t_ref="middle")
        for objective, pairs in (("continuous", 4.0), ("discrete", 0.0)):
            cfg = BnBConfig(r_max=3.0, tol=1e-6, rel_tol=0.0, objective=objective,
                            taylor_radius=4.0, pair_radius=pairs, pair_tile=16,
                            local_incumbent=False, multistart=False, max_iterations=60)
            solve_bnb(problem, cfg)
        _WARMED = True
        return time.perf_counter() - t0


def detach(record: Any) -> Any:
    """A discrete engine's record without its ancestry: the same maybe events and sure
    statistics, its sure pixels those of the record and all its ancestors (so the engine
    loads the same sure image from it); ``None`` (a continuous engine's record) as is."""
    if record is None:
        return None
    pix, r = [], record
    while r is not None:
        if r.sure_pix.size:
            pix.append(r.sure_pix)
        r = r.parent
    sure = np.concatenate(pix) if pix else np.empty(0, np.int64)
    return type(record)(None, sure, record.maybe, record.s_sure, record.n_sure, record.unbounded)


class SearchState:
    """One worker's engine of the current solve.

    Args:
        problem: the window (:class:`~cm_bnb_ros.core.model.problem.Problem`).
        config: the frozen :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` (its ``threads``:
            numba threads of this worker).
    """

    def __init__(self, problem: Any, config: Any) -> None:
        from cm_bnb_ros._numba import set_num_threads
        from cm_bnb_ros.core.search.engine import cpu_engine

        set_num_threads(config.threads)
        t0 = time.perf_counter()
        self.engine = cpu_engine(problem, config)
        self.threads = int(config.threads)
        self.setup_seconds = time.perf_counter() - t0

    def totals(self) -> tuple[int, dict]:
        """The engine's bound evaluations and ``extra`` so far."""
        return int(self.engine.evaluations), dict(self.engine.extra())


def answer(state: SearchState, kind: str,
           payload: tuple) -> tuple[np.ndarray, int, dict, float, float]:
    """Answer one request with ``state``'s engine: ``(values, evaluations, extra, seconds,
    cpu_seconds)`` (the engine's wall and this thread's CPU time, s).

    ``kind`` ``"upper"``: ``payload = (nodes, centres (M, 3), halves (M,), target,
    remaining_s, timed)``, values the bounds (NaN: left unbounded past the deadline);
    ``"value"``: ``payload = (nodes, points (K, 3), inside (K,))``, values the objective.
    """
    from cm_bnb_ros._numba import set_num_threads
    from cm_bnb_ros.core.search.engine import Deadline

    set_num_threads(state.threads)  # numba's thread count is per calling thread
    eng = state.engine
    t0 = time.perf_counter()
    c0 = time.thread_time()
    if kind == "upper":
        nodes, centres, halves, target, remaining, timed = payload
        deadline = Deadline(time.perf_counter, t0, float(remaining))
        out = np.asarray(eng.children_upper(list(nodes), np.ascontiguousarray(centres, np.float64),
                                            np.ascontiguousarray(halves, np.float64),
                                            float(target), deadline, bool(timed)), np.float64)
    elif kind == "value":
        nodes, points, inside = payload
        out = np.array([eng.value(n, np.ascontiguousarray(points[i], np.float64), bool(inside[i]))
                        for i, n in enumerate(nodes)], np.float64)
    else:
        raise ValueError(f"unknown request {kind!r}")
    seconds = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    evaluations, extra = state.totals()
    return out, evaluations, extra, seconds, cpu


# ------------------------------------------------------------------ local spawn worker
def local_main(conn: Connection, index: int, threads: int) -> None:
    """A local search worker: set numba's threads, warm up, send ``("ready", pid, s)``, then
    answer messages until ``None`` or EOF.

    Messages in: ``("setup", seq, solve_id, problem, config)`` (build this solve's engine;
    answered ``("setup", seq, setup_s)``) and ``(kind, seq, solve_id, payload)`` (answered
    ``("done", seq, values, evaluations, extra, seconds, cpu_seconds)``); a failure is answered
    ``("error", seq, "Type: message")`` and the worker goes on.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the coordinator decides when we stop
    pid = os.getpid()
    try:
        from cm_bnb_ros._numba import set_num_threads

        set_num_threads(threads)
        seconds = warm()
        conn.send(("ready", pid, seconds))
    except Exception as e:  # noqa: BLE001 - reported to the coordinator, which gives up
        try:
            conn.send(("startup_error", pid, f"{type(e).__name__}: {e}"))
        finally:
            return
    state: SearchState | None = None
    solve: Any = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            _exit_now(conn)
        if msg is None:
            _exit_now(conn)
        seq = msg[1]
        try:
            if msg[0] == "setup":
                _k, _seq, solve, problem, config = msg
                state = None  # free the previous solve's engine first
                state = SearchState(problem, replace(config, threads=threads))
                reply: tuple = ("setup", seq, state.setup_seconds)
            else:
                kind, _seq, solve_id, payload = msg
                if state is None or solve_id != solve:
                    raise RuntimeError(f"no engine for solve {solve_id!r} (this worker holds "
                                       f"{solve!r})")
                reply = ("done", seq, *answer(state, kind, payload))
        except Exception as e:  # noqa: BLE001 - a failed request, reported
            reply = ("error", seq, f"{type(e).__name__}: {e}")
        try:
            conn.send(reply)
        except (OSError, BrokenPipeError):
            return


# ------------------------------------------------------------------------ Dask tasks
#: (farm, solve, slot) -> SearchState of the Dask worker processes (only the latest solve
#: of each farm is kept)
_STATES: dict[tuple[str, str, int], SearchState] = {}
_STATES_LOCK = threading.Lock()


def dask_warm(threads: int) -> tuple[int, float]:
    """The warm-up task (one per Dask worker): ``(pid, seconds)``."""
    from cm_bnb_ros._numba import set_num_threads

    set_num_threads(threads)
    return os.getpid(), warm()


def dask_answer(farm: str, solve: str, slot: int, problem: Any, config: Any, kind: str,
                payload: tuple) -> tuple[np.ndarray, int, dict, float, float, float]:
    """The task of one request on a Dask worker: ``answer``'s tuple plus the seconds spent
    building this slot's engine (0 after its first request of the solve). ``problem`` is
    the solve's scattered window (this worker's copy); the engine is built once per
    (farm, solve, slot) and the farm's older solves are dropped."""
    key = (farm, solve, slot)
    with _STATES_LOCK:
        state = _STATES.get(key)
        if state is None:
            for k in [k for k in _STATES if k[0] == farm and k[1] != solve]:
                del _STATES[k]
    built = 0.0
    if state is None:
        state = SearchState(problem, config)
        built = state.setup_seconds
        with _STATES_LOCK:
            _STATES[key] = state
    return (*answer(state, kind, payload), built)


def dask_forget(farm: str) -> int:
    """Drop every engine of ``farm`` in this worker process; returns how many there were."""
    with _STATES_LOCK:
        keys = [k for k in _STATES if k[0] == farm]
        for k in keys:
            del _STATES[k]
    return len(keys)


def dask_held(farm: str | None = None) -> int:
    """Engines this worker process holds (of ``farm``, or of any farm)."""
    with _STATES_LOCK:
        return sum(1 for k in _STATES if farm is None or k[0] == farm)
