"""One window's branch-and-bound on many workers: a search farm and its engine.

:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` stays the coordinator: it holds the
best-first queue, the incumbent, the stop rule and the certificate. A farm only changes
*where the bounds are computed*: its :meth:`SearchFarm.engine` is an engine factory
(:mod:`cm_bnb_ros.core.search.engine`) whose :class:`FarmEngine` hands each step's
children (``children_upper``) and centre values (``best_point``) to workers, each holding
the window and its own CPU engine (``cpu_engine(problem, config)``, built once per solve),
so every status, bound and certificate of the serial driver holds unchanged::

    with LocalFarm(2) as farm:                      # or DaskFarm("tcp://HOST:8786")
        result = solve_bnb(problem, config, engine=farm.engine)

Backends:

* :class:`LocalFarm` -- ``workers`` processes of this machine (multiprocessing ``spawn``,
  one pipe each); workers x threads must not exceed the cores.
* :class:`DaskFarm` -- the workers of a running Dask ``distributed`` scheduler
  (``tcp://HOST:PORT``; the tests use a ``LocalCluster`` on 127.0.0.1): one slot per
  ``threads`` threads of each Dask worker, each step's request of a slot pinned to its
  worker; the window is scattered to them once per solve (broadcast).
* :func:`make_farm` -- either, from a worker count or a scheduler address.

How a step is shared: the engine's ``batch`` (boxes the driver expands per step) is
``workers * boxes_per_worker`` (default one box, i.e. eight children, per worker and
step; ``batch`` overrides it). The children are dealt out round-robin (CMBnB1: children of
one parent have the same size, so every worker gets the same mix of bound types) or in
contiguous runs (CMBnB2: a worker then gets whole parents, whose records travel with
them, :func:`~cm_bnb_ros.pipeline._farm_worker.detach`). The time limit travels as the
seconds left on the driver's clock (clocks differ between processes and machines); a
worker leaves a child NaN (unbounded) once they are spent, which the driver treats as in
the serial search. The exact objective of the primal heuristics (``Engine.value``) is
computed here, by a CPU engine of the coordinator.

Failure: a worker that raises or dies (or a Dask worker that leaves the cluster while it
holds a request) is a :class:`~cm_bnb_ros.errors.SolverError` naming the worker; the farm
closes itself first, so no process is left behind. :meth:`SearchFarm.close` (or leaving
the ``with`` block) stops the local workers, and drops the window and the engines from
the Dask workers.

``extra["farm"]`` of a farmed solve (JSON-ready): ``backend``, ``workers`` (slots),
``processes``, ``threads_per_worker``, ``batch``, ``calls`` (requests: one per step for
the bounds, one for the centres), ``seconds_in_calls`` (the driver's wall time inside the
farm), ``worker_seconds`` and ``worker_cpu_seconds`` (the engines' own wall and CPU time,
summed over workers), ``overhead_ms``
(mean per call of the wall time less the slowest worker's engine time: pickling, pipes or
the scheduler), ``imbalance_ms`` (mean per call of the slowest less the mean worker time),
``setup_seconds`` (shipping the window and building the engines) and
``bounds_per_worker``.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import queue
import time
import uuid
from dataclasses import dataclass, field, replace
from multiprocessing.connection import wait
from multiprocessing.reduction import ForkingPickler
from typing import Any, Sequence

import numpy as np

from cm_bnb_ros.core.checks import check_count, check_seconds
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.search.bnb import BnBConfig
from cm_bnb_ros.core.search.engine import Deadline, cpu_engine
from cm_bnb_ros.errors import ConfigError, InputError, SolverError
from cm_bnb_ros.pipeline._farm_worker import detach, local_main
from cm_bnb_ros.pipeline._worker import available_cores

__all__ = ["SearchFarm", "LocalFarm", "DaskFarm", "FarmEngine", "make_farm"]


@dataclass
class _Calls:
    """What the farm's calls of one solve cost (the engine's ``extra["farm"]``)."""

    calls: int = 0
    upper_calls: int = 0
    value_calls: int = 0
    wall: float = 0.0  # seconds inside the farm's calls
    work: float = 0.0  # the workers' engine seconds, summed
    cpu: float = 0.0  # the workers' CPU seconds in their engines, summed
    overhead: float = 0.0  # sum over calls of wall - slowest worker
    imbalance: float = 0.0  # sum over calls of slowest - mean worker
    setup: float = 0.0
    evaluations: dict = field(default_factory=dict)  # slot -> bound evaluations so far
    extras: dict = field(default_factory=dict)  # slot -> engine extra so far


class SearchFarm:
    """Workers that bound one window's boxes for :func:`~cm_bnb_ros.core.search.bnb.solve_bnb`
    (see the module docstring). Use :class:`LocalFarm` or :class:`DaskFarm`.

    Args:
        threads: bound threads of each worker (an integer >= 1; a solve's
            ``config.threads`` is replaced by it in the workers' engines).
        boxes_per_worker: boxes a step expands per worker (an integer >= 1), or None: the
            CPU engine's own batch (1 today).
        batch: boxes a step expands in all (overrides ``boxes_per_worker``), or None.
    """

    backend = "?"

    def __init__(self, *, threads: int = 1, boxes_per_worker: int | None = None,
                 batch: int | None = None) -> None:
        self.threads = check_count(threads, "threads")
        self.boxes_per_worker = (None if boxes_per_worker is None
                                 else check_count(boxes_per_worker, "boxes_per_worker"))
        self.batch = None if batch is None else check_count(batch, "batch")
        self._started = False
        self._closed = False
        self._solve: str | None = None
        self._seq = 0
        self.calls = _Calls()

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start (or connect to) the workers and warm their kernels up; idempotent.

        Raises:
            SolverError: the farm is closed, or the workers cannot start.
            ConfigError: (Dask) the scheduler cannot be reached.
        """
        if self._closed:
            raise SolverError("the search farm is closed")
        if not self._started:
            self._started = True
            try:
                self._start()
            except BaseException:
                self.close()
                raise

    def close(self) -> None:
        """Stop the workers (local) or drop this farm's window and engines from them (Dask),
        and disconnect. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._close()

    def __enter__(self) -> "SearchFarm":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def workers(self) -> int:
        """Worker slots: requests handled at once (Dask: 0 before :meth:`start`)."""
        return len(self._slots())

    # ------------------------------------------------------------------- engine
    def engine(self, problem: Problem, config: BnBConfig) -> "FarmEngine":
        """The engine factory of ``solve_bnb(problem, config, engine=farm.engine)``: ships
        ``problem`` and ``config`` to every worker (each builds its CPU engine once) and
        returns the :class:`FarmEngine` of this solve. Starts the farm if needed; a farm
        serves one solve at a time (a new engine replaces the previous one's state).

        Raises:
            InputError: ``problem`` is not a Problem.
            ConfigError: ``config`` is not a BnBConfig.
            SolverError: the farm is closed, or a worker failed or died.
        """
        if not isinstance(problem, Problem):
            raise InputError(f"problem must be a Problem; got {type(problem).__name__}")
        if not isinstance(config, BnBConfig):
            raise ConfigError(f"must be a BnBConfig; got {type(config).__name__}", key="config")
        self.start()
        local = cpu_engine(problem, config)
        self._solve = uuid.uuid4().hex[:12]
        self.calls = _Calls()
        t0 = time.perf_counter()
        self._guard(self._setup, self._solve, problem, replace(config, threads=self.threads))
        self.calls.setup = time.perf_counter() - t0
        per = self.boxes_per_worker if self.boxes_per_worker is not None else max(
            1, int(getattr(local, "batch", 1)))
        batch = self.batch if self.batch is not None else self.workers * per
        return FarmEngine(self, local, self._solve, batch, discrete=config.objective == "discrete")

    def run(self, kind: str, parts: list[tuple[int, tuple]]) -> list[tuple]:
        """Send each ``(slot, payload)`` of ``parts`` as one request of ``kind`` and wait for
        all: one ``(values, evaluations, extra, seconds, cpu_seconds)`` per part, in order;
        the call's costs are added to :attr:`calls`.

        Raises:
            SolverError: a worker failed or died (the farm is closed first).
        """
        if self._closed:
            raise SolverError("the search farm is closed")
        self._seq += 1
        t0 = time.perf_counter()
        out = self._guard(self._run, kind, parts)
        wall = time.perf_counter() - t0
        c = self.calls
        c.calls += 1
        if kind == "upper":
            c.upper_calls += 1
        else:
            c.value_calls += 1
        secs = [r[3] for r in out]
        c.wall += wall
        c.work += sum(secs)
        c.cpu += sum(r[4] for r in out)
        if secs:
            c.overhead += max(0.0, wall - max(secs))
            c.imbalance += max(secs) - sum(secs) / len(secs)
        for (slot, _p), r in zip(parts, out):
            c.evaluations[slot] = r[1]
            c.extras[slot] = r[2]
        return out

    def _guard(self, fn, *args):
        """Call ``fn``; on any failure close the farm (no worker left behind) and re-raise."""
        try:
            return fn(*args)
        except BaseException:
            self.close()
            raise

    def describe(self) -> dict:
        """The farm part of a solve's ``extra`` (JSON-ready; see the module docstring)."""
        c = self.calls
        n = max(c.calls, 1)
        return {"backend": self.backend, "workers": self.workers, "processes": self._processes(),
                "threads_per_worker": self.threads, "calls": c.calls,
                "upper_calls": c.upper_calls, "value_calls": c.value_calls,
                "seconds_in_calls": c.wall, "worker_seconds": c.work,
                "worker_cpu_seconds": c.cpu,
                "overhead_ms": 1e3 * c.overhead / n, "imbalance_ms": 1e3 * c.imbalance / n,
                "setup_seconds": c.setup,
                "bounds_per_worker": [int(c.evaluations.get(s, 0)) for s in range(self.workers)]}

    # ----------------------------------------------------------- backend hooks
    def _start(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def _slots(self) -> list:
        raise NotImplementedError

    def _processes(self) -> int:
        raise NotImplementedError

    def _setup(self, solve: str, problem: Problem, config: BnBConfig) -> None:
        raise NotImplementedError

    def _run(self, kind: str, parts: list[tuple[int, tuple]]) -> list[tuple]:
        raise NotImplementedError


def _deal(n: int, slots: int, runs: bool) -> list[np.ndarray]:
    """Indices ``0..n-1`` split over at most ``slots`` non-empty groups of near-equal size:
    round-robin, or (``runs``) in contiguous runs."""
    k = min(n, slots)
    if runs:
        return [g for g in np.array_split(np.arange(n), k) if g.size]
    return [np.arange(s, n, k) for s in range(k)]


class FarmEngine:
    """The engine of one farmed solve (made by :meth:`SearchFarm.engine`): the
    :class:`~cm_bnb_ros.core.search.engine.Engine` interface, its ``children_upper`` and
    ``best_point`` computed by the farm's workers, the rest by ``local`` (this process's
    CPU engine of the same problem and config). ``discrete``: CMBnB2, whose records travel
    with the children."""

    def __init__(self, farm: SearchFarm, local: Any, solve: str, batch: int, *,
                 discrete: bool) -> None:
        self.farm = farm
        self.local = local
        self.solve = solve
        self.batch = int(batch)
        self._discrete = bool(discrete)

    @property
    def evaluations(self) -> int:
        """Bounds computed so far, by the workers and here."""
        return int(self.local.evaluations) + int(sum(self.farm.calls.evaluations.values()))

    def root(self) -> Any:
        """The root record (here)."""
        return self.local.root()

    def expand(self, parent: Any, centre: np.ndarray, half: float) -> Any:
        """A popped box's record (here: the workers get it with the children)."""
        return self.local.expand(parent, centre, half)

    def value(self, node: Any, w: np.ndarray, in_box: bool) -> float:
        """The exact objective at ``w`` (3,) rad/s (here)."""
        return self.local.value(node, w, in_box)

    def _current(self) -> None:
        """Refuse to run once the farm serves a newer solve (its workers hold that one)."""
        if self.farm._solve != self.solve:
            raise SolverError("this engine's solve is over: its farm now serves another one")

    def _parts(self, nodes: Sequence[Any], groups: list[np.ndarray]) -> list[list]:
        self._current()
        if not self._discrete:
            return [[None] * len(g) for g in groups]
        memo: dict[int, Any] = {}
        out = []
        for g in groups:
            rows = []
            for i in g:
                n = nodes[int(i)]
                if id(n) not in memo:
                    memo[id(n)] = detach(n)
                rows.append(memo[id(n)])
            out.append(rows)
        return out

    def best_point(self, nodes: Sequence[Any], points: np.ndarray, inside: Sequence[bool],
                   best: float) -> tuple[int, float, int]:
        """The best of the step's centres (the workers value them): as the CPU engine's."""
        points = np.ascontiguousarray(points, np.float64)
        groups = _deal(len(nodes), self.farm.workers, self._discrete)
        recs = self._parts(nodes, groups)
        parts = [(s, (recs[s], points[g], [bool(inside[int(i)]) for i in g]))
                 for s, g in enumerate(groups)]
        values = np.full(len(nodes), -math.inf)
        for (s, _p), r in zip(parts, self.farm.run("value", parts)):
            values[groups[s]] = r[0]
        k, best_v = -1, -math.inf
        for i, v in enumerate(values.tolist()):
            if v > best_v:
                k, best_v = i, v
        return k, best_v, len(nodes)

    def children_upper(self, nodes: Sequence[Any], centres: np.ndarray, halves: np.ndarray,
                       target: float, deadline: Deadline, timed: bool = True) -> np.ndarray:
        """The children's bounds (see ``Engine.children_upper``), computed by the workers
        with the seconds left on ``deadline``'s clock."""
        m = len(nodes)
        out = np.full(m, np.nan)
        remaining = deadline.at - deadline.clock()  # inf without a limit
        if m == 0 or (timed and remaining <= 0):
            return out  # no time for any bound: the driver gives them their parents'
        centres = np.ascontiguousarray(centres, np.float64)
        halves = np.ascontiguousarray(halves, np.float64)
        groups = _deal(m, self.farm.workers, self._discrete)
        recs = self._parts(nodes, groups)
        parts = [(s, (recs[s], centres[g], halves[g], float(target), float(remaining), bool(timed)))
                 for s, g in enumerate(groups)]
        for (s, _p), r in zip(parts, self.farm.run("upper", parts)):
            out[groups[s]] = r[0]
        return out

    def extra(self) -> dict:
        """The CPU engines' keys (summed over the workers and here) and ``farm``."""
        out = dict(self.local.extra())
        for ex in self.farm.calls.extras.values():
            for k, v in ex.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k in out:
                    out[k] = out[k] + v
        out["farm"] = {**self.farm.describe(), "batch": self.batch}
        return out


# ------------------------------------------------------------------- local backend
@dataclass(eq=False)
class _Local:
    """The coordinator's handle of one local worker."""

    index: int
    proc: Any
    conn: Any
    pid: int = 0


class LocalFarm(SearchFarm):
    """Search workers as spawned processes of this machine (see the module docstring).

    Args:
        workers: processes (an integer >= 1), or None: the available cores // ``threads``.
        threads, boxes_per_worker, batch: see :class:`SearchFarm`.
        cores: the cores to check ``workers * threads`` against; None:
            :func:`~cm_bnb_ros.pipeline._worker.available_cores`.
        start_timeout: seconds the workers may take to start and warm up (> 0).

    Raises:
        ConfigError: a bad value (``key`` its name; too many workers: ``"workers"``).
    """

    backend = "local"

    def __init__(self, workers: int | None = None, *, threads: int = 1,
                 boxes_per_worker: int | None = None, batch: int | None = None,
                 cores: int | None = None, start_timeout: float = 300.0) -> None:
        super().__init__(threads=threads, boxes_per_worker=boxes_per_worker, batch=batch)
        cores = available_cores() if cores is None else check_count(cores, "cores")
        n = max(1, cores // self.threads) if workers is None else check_count(workers, "workers")
        if n * self.threads > cores:
            raise ConfigError(f"is too many: workers * threads = {n} * {self.threads} exceeds "
                              f"the {cores} available cores; lower workers or threads",
                              key="workers")
        self.n_workers = n
        self.start_timeout = check_seconds(start_timeout, "start_timeout")
        self._ctx = mp.get_context("spawn")
        self._procs: list[_Local] = []

    def _slots(self) -> list:
        return list(range(self.n_workers))

    def _processes(self) -> int:
        return len(self._procs)

    @property
    def worker_pids(self) -> list[int]:
        """The workers' process ids (empty once closed)."""
        return [w.pid for w in self._procs]

    def _start(self) -> None:
        for i in range(self.n_workers):
            parent, child = self._ctx.Pipe(duplex=True)
            proc = self._ctx.Process(target=local_main, name=f"cm_bnb_search_{i}",
                                     args=(child, i, self.threads), daemon=True)
            proc.start()
            child.close()
            self._procs.append(_Local(i, proc, parent, proc.pid or 0))
        deadline = time.monotonic() + self.start_timeout
        waiting = {w.index for w in self._procs}
        while waiting:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SolverError(f"the search workers {sorted(waiting)} were not ready within "
                                  f"{self.start_timeout:g} s")
            for w, msg in self._receive([self._procs[i] for i in sorted(waiting)], left):
                if msg[0] == "startup_error":
                    raise SolverError(f"search worker {w.index} (pid {w.pid}) failed to start: "
                                      f"{msg[2]}")
                if msg[0] == "ready":
                    waiting.discard(w.index)

    def _receive(self, workers: list[_Local], timeout: float | None) -> list[tuple[_Local, tuple]]:
        """The messages ``workers`` sent (waiting up to ``timeout`` for one).

        Raises:
            SolverError: one of them died.
        """
        by_conn = {w.conn: w for w in workers}
        by_sentinel = {w.proc.sentinel: w for w in workers}
        ready = wait(list(by_conn) + list(by_sentinel), timeout)
        got: list[tuple[_Local, tuple]] = []
        for r in ready:
            w = by_conn.get(r)
            if w is not None:
                try:
                    while w.conn.poll():
                        got.append((w, w.conn.recv()))
                except (EOFError, OSError):
                    self._died(w)
        for r in ready:
            if r in by_sentinel:
                self._died(by_sentinel[r])
        return got

    def _died(self, w: _Local) -> None:
        w.proc.join(1.0)
        code = w.proc.exitcode
        how = (f"killed by signal {-code}" if code is not None and code < 0
               else f"exit code {code}")
        raise SolverError(f"search worker {w.index} (pid {w.pid}) died ({how}); the search "
                          "farm is closed")

    def _exchange(self, sends: list[tuple[_Local, bytes]]) -> dict[int, tuple]:
        """Send each message, wait for every worker's answer to this call (``seq``)."""
        seq = self._seq
        for w, data in sends:
            try:
                w.conn.send_bytes(data)
            except (OSError, BrokenPipeError):
                self._died(w)
        waiting = {w.index: w for w, _d in sends}
        replies: dict[int, tuple] = {}
        while waiting:
            for w, msg in self._receive(list(waiting.values()), None):
                if len(msg) < 2 or msg[1] != seq:
                    continue  # an answer to an abandoned call
                if msg[0] == "error":
                    raise SolverError(f"search worker {w.index} (pid {w.pid}) failed: {msg[2]}")
                replies[w.index] = msg
                waiting.pop(w.index, None)
        return replies

    def _setup(self, solve: str, problem: Problem, config: BnBConfig) -> None:
        self._seq += 1
        data = bytes(ForkingPickler.dumps(("setup", self._seq, solve, problem, config)))
        self._exchange([(w, data) for w in self._procs])

    def _run(self, kind: str, parts: list[tuple[int, tuple]]) -> list[tuple]:
        sends = [(self._procs[s], bytes(ForkingPickler.dumps((kind, self._seq, self._solve, p))))
                 for s, p in parts]
        replies = self._exchange(sends)
        return [replies[s][2:] for s, _p in parts]

    def _close(self) -> None:
        procs, self._procs = self._procs, []
        for w in procs:
            try:
                w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        deadline = time.monotonic() + 5.0
        for w in procs:
            w.proc.join(max(0.0, deadline - time.monotonic()))
        for w in procs:
            if w.proc.is_alive():
                w.proc.terminate()
                w.proc.join(2.0)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(2.0)
            w.conn.close()
            try:
                w.proc.close()
            except ValueError:  # still running (cannot happen after kill + join)
                pass


# -------------------------------------------------------------------- Dask backend
class DaskFarm(SearchFarm):
    """Search workers on a running Dask ``distributed`` scheduler (see the module docstring).

    Args:
        scheduler_address: e.g. ``"tcp://10.0.0.5:8786"``.
        threads: bound threads per slot; each Dask worker gives ``max(1, nthreads //
            threads)`` slots.
        boxes_per_worker, batch: see :class:`SearchFarm`.
        connect_timeout: seconds to wait for the scheduler (> 0).
        start_timeout: seconds to wait for a worker and for the warm-up (> 0).

    The cluster's workers are those present at :meth:`start` (later ones are not used).

    Raises:
        ConfigError: a bad value (``key`` its name; an address that is not a string:
            ``"scheduler_address"``).
    """

    backend = "dask"

    def __init__(self, scheduler_address: str, *, threads: int = 1,
                 boxes_per_worker: int | None = None, batch: int | None = None,
                 connect_timeout: float = 10.0, start_timeout: float = 300.0) -> None:
        super().__init__(threads=threads, boxes_per_worker=boxes_per_worker, batch=batch)
        if not isinstance(scheduler_address, str) or not scheduler_address.strip():
            raise ConfigError(f"must be a Dask scheduler address like tcp://HOST:8786; got "
                              f"{scheduler_address!r}", key="scheduler_address")
        self.address = scheduler_address.strip()
        self.connect_timeout = check_seconds(connect_timeout, "connect_timeout")
        self.start_timeout = check_seconds(start_timeout, "start_timeout")
        self.name = f"cm-bnb-farm-{uuid.uuid4().hex[:12]}"
        self._client: Any = None
        self._slot_workers: list[str] = []  # slot -> worker address
        self._problem: Any = None  # the scattered window of the current solve
        self._config: BnBConfig | None = None

    def _slots(self) -> list:
        return self._slot_workers

    def _processes(self) -> int:
        return len(set(self._slot_workers))

    @property
    def client(self) -> Any:
        """The ``distributed.Client`` (None before :meth:`start` and after :meth:`close`)."""
        return self._client

    def _start(self) -> None:
        from distributed import Client
        from distributed.comm import parse_address
        from distributed.comm.registry import get_backend

        try:
            scheme, location = parse_address(self.address)
            get_backend(scheme)
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{self.address!r} is not a Dask scheduler address ({e}); give e.g. "
                              "tcp://HOST:8786", key="scheduler_address") from None
        if not location.strip():
            raise ConfigError(f"{self.address!r} names no host; give e.g. tcp://HOST:8786",
                              key="scheduler_address")
        try:
            self._client = Client(self.address, timeout=self.connect_timeout,
                                  set_as_default=False)
        except (OSError, ValueError, TypeError) as e:
            raise ConfigError(f"{self.address!r}: cannot reach a Dask scheduler there within "
                              f"{self.connect_timeout:g} s ({type(e).__name__}: {e})",
                              key="scheduler_address") from None
        try:
            self._client.wait_for_workers(1, timeout=self.start_timeout)
        except (TimeoutError, OSError):
            raise SolverError(f"no Dask worker joined the scheduler {self.address} within "
                              f"{self.start_timeout:g} s") from None
        info = self._client.scheduler_info(n_workers=-1)["workers"]
        for addr in sorted(info):
            self._slot_workers += [addr] * max(1, int(info[addr].get("nthreads", 1)) // self.threads)
        from cm_bnb_ros.pipeline._farm_worker import dask_warm

        addrs = sorted(set(self._slot_workers))
        futs = [self._client.submit(dask_warm, self.threads, workers=[a], allow_other_workers=False,
                                    pure=False, key=f"{self.name}-warm-{i}")
                for i, a in enumerate(addrs)]
        self._wait(futs, addrs, "warming up")

    def _wait(self, futs: list, addrs: list[str], what: str) -> list:
        """Wait for ``futs`` (``futs[i]`` pinned to ``addrs[i]``); their results.

        Raises:
            SolverError: a task failed, or its worker left the cluster.
        """
        finished: queue.SimpleQueue = queue.SimpleQueue()
        for f in futs:
            f.add_done_callback(finished.put)  # called in the client's thread
        left = len(futs)
        while left:
            try:
                finished.get(timeout=0.5)
                left -= 1
            except queue.Empty:
                alive = set(self._client.scheduler_info(n_workers=-1)["workers"])
                for f, a in zip(futs, addrs):
                    if not f.done() and a not in alive:
                        raise SolverError(f"Dask worker {a} left the cluster while {what}; the "
                                          "search farm is closed") from None
        for f, a in zip(futs, addrs):
            if f.status == "error":
                e = f.exception()
                raise SolverError(f"Dask worker {a} failed while {what}: {type(e).__name__}: {e}; "
                                  "the search farm is closed")
            if f.status != "finished":
                raise SolverError(f"Dask worker {a}: its task was {f.status} while {what} (the "
                                  "scheduler lost it); the search farm is closed")
        return self._client.gather(futs)  # one round trip for all

    def _setup(self, solve: str, problem: Problem, config: BnBConfig) -> None:
        from cm_bnb_ros.pipeline._farm_worker import dask_forget

        if self._problem is not None:
            self._problem.release()
            self._client.run(dask_forget, self.name, workers=sorted(set(self._slot_workers)))
        self._problem = self._client.scatter(problem, broadcast=True, hash=False,
                                             workers=sorted(set(self._slot_workers)))
        self._config = config

    def _run(self, kind: str, parts: list[tuple[int, tuple]]) -> list[tuple]:
        from cm_bnb_ros.pipeline._farm_worker import dask_answer

        addrs = [self._slot_workers[s] for s, _p in parts]
        futs = [self._client.submit(dask_answer, self.name, self._solve, s, self._problem,
                                    self._config, kind, p, workers=[a], allow_other_workers=False,
                                    pure=False, key=f"{self.name}-{self._seq}-{s}")
                for (s, p), a in zip(parts, addrs)]
        out = self._wait(futs, addrs, "bounding" if kind == "upper" else "valuing centres")
        for r in out:
            self.calls.setup += r[5]
        for f in futs:
            f.release()
        return [r[:5] for r in out]

    def _close(self) -> None:
        from cm_bnb_ros.pipeline._farm_worker import dask_forget

        client, self._client = self._client, None
        problem, self._problem = self._problem, None
        if client is None:
            return
        try:
            if client.status == "running":
                if problem is not None:
                    problem.release()
                client.run(dask_forget, self.name)
        except Exception:  # noqa: BLE001 - best effort: the cluster may be gone already
            pass
        try:
            client.close(timeout=5)
        except Exception:  # noqa: BLE001 - idem
            pass
        self._slot_workers = []


def make_farm(workers: int | None = None, *, scheduler_address: str | None = None,
              **kwargs: Any) -> SearchFarm:
    """A :class:`LocalFarm` of ``workers`` processes, or (``scheduler_address`` given, not
    empty) a :class:`DaskFarm` on that scheduler (``workers`` must then be None: the
    cluster's workers are used). ``kwargs`` go to the farm. Nothing starts until
    :meth:`SearchFarm.start` or the first :meth:`SearchFarm.engine`.

    Raises:
        ConfigError: ``workers`` with a scheduler, or a bad value.
    """
    if scheduler_address:
        if workers is not None:
            raise ConfigError("must be left unset with a scheduler address (the cluster's "
                              f"workers search); got {workers!r}", key="workers")
        return DaskFarm(scheduler_address, **kwargs)
    return LocalFarm(workers, **kwargs)
