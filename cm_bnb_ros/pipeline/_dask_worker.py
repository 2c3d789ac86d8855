"""The Dask side of :class:`~cm_bnb_ros.pipeline.dask_pool.DaskPool` (private).

Imports ``distributed``; loaded by the client only when a :class:`DaskPool` starts, and by
every Dask worker when it unpickles the pool's plugin (so every worker needs
``cm_bnb_ros`` installed, the same version as the client).

* :func:`connect` -- the client: check the address, connect, wait for a worker, register
  the plugin (errors as the pool documents them).

* :class:`SolverPlugin` -- a ``distributed.WorkerPlugin`` registered once per pool: it
  carries the frozen :class:`~cm_bnb_ros.pipeline.solving.SolveSettings`, the pool's
  camera and the numba thread count, and warms the solver's kernels up once per worker
  process (in a thread of the worker, so the worker keeps answering its scheduler), also
  on workers that join later. Nothing compiles per task.
* :func:`solve_task` -- the task: one :class:`~cm_bnb_ros.pipeline.jobs.WindowJob` to
  its :class:`~cm_bnb_ros.core.result.WindowResult`
  (:func:`~cm_bnb_ros.pipeline.solving.solve_job` with the plugin's settings); never
  raises for a window (like the spawn pool's worker).
"""

from __future__ import annotations

import asyncio
import os
import time
from dataclasses import replace
from typing import Any

from distributed import WorkerPlugin, get_worker

from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.errors import ConfigError, SolverError
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job, warm_up

__all__ = ["SolverPlugin", "connect", "solve_task"]


class SolverPlugin(WorkerPlugin):
    """What every worker of one :class:`DaskPool` solves with (pickled once per worker).

    Args:
        name: the plugin's name on the workers (unique per pool).
        settings: the solver settings of every window.
        camera: the :class:`~cm_bnb_ros.core.model.camera.CameraModel` of jobs without their own,
            or None.
        numba_threads: numba threads of each solve (an integer >= 1).
        warm: warm the kernels up when the plugin is set up on a worker.
    """

    def __init__(self, name: str, settings: SolveSettings, camera: Any, numba_threads: int,
                 warm: bool) -> None:
        self.name = name
        self.settings = settings
        self.camera = camera
        self.numba_threads = int(numba_threads)
        self.warm = bool(warm)
        self.warm_seconds = 0.0
        self._seen = camera  # the camera model whose cached tables this worker keeps

    async def setup(self, worker: Any) -> None:
        """Set numba up and warm the kernels up, in a thread (off the worker's event loop).

        Raises:
            InputError, SolverError: the warm-up failed (the client reports it).
        """
        await asyncio.get_running_loop().run_in_executor(None, self._warm_up)

    def _warm_up(self) -> None:
        from cm_bnb_ros._numba import set_num_threads

        set_num_threads(self.numba_threads)
        t0 = time.perf_counter()
        if self.warm:
            warm_up(self.settings)
        self.warm_seconds = time.perf_counter() - t0

    def solve(self, job: WindowJob, init: tuple | None) -> WindowResult:
        """Solve ``job`` here (``init``: (3,) rad/s or None), ``worker_pid`` this process."""
        from cm_bnb_ros._numba import set_num_threads

        pid = os.getpid()
        set_num_threads(self.numba_threads)  # numba's thread count is per calling thread
        try:
            cam = job.camera
            if cam is None:
                cam = self.camera
            elif cam == self._seen:
                cam = self._seen  # an equal model: reuse its tables
            else:
                self._seen = cam
            return replace(solve_job(self.settings, cam, job, init), worker_pid=pid)
        except Exception as e:  # noqa: BLE001 - a failed window, not a failed task
            return job.unsolved(self.settings.method, Status.ERROR, f"{type(e).__name__}: {e}",
                                init=init, worker_pid=pid)


def solve_task(plugin_name: str, job: WindowJob, init: tuple | None) -> WindowResult:
    """The Dask task of one window: solve ``job`` with the worker's :class:`SolverPlugin`.

    Raises:
        SolverError: this worker has no such plugin (it joined the cluster but failed to
            set it up); the client reports the window as failed.
    """
    plugin = get_worker().plugins.get(plugin_name)
    if not isinstance(plugin, SolverPlugin):
        raise SolverError(f"this Dask worker has no solver set-up {plugin_name!r} (its plugin "
                          "failed to start; see the worker's log)")
    return plugin.solve(job, init)


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


def connect(address: str, plugin: SolverPlugin, *, connect_timeout: float,
            worker_timeout: float) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address`` with ``plugin`` set up on
    every worker (a thread of this process talks to the scheduler; no process starts).

    Raises:
        ConfigError: an address whose scheme Dask does not know, without a host, or where no
            scheduler answers within ``connect_timeout`` s (key ``scheduler_address``).
        SolverError: no worker within ``worker_timeout`` s, or the workers cannot set up.
    """
    from distributed import Client
    from distributed.comm import parse_address
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(address)
        get_backend(scheme)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{address!r} is not a Dask scheduler address ({e}); give e.g. "
                          "tcp://HOST:8786", key="scheduler_address") from None
    if not location.strip():
        raise ConfigError(f"{address!r} names no host; give e.g. tcp://HOST:8786",
                          key="scheduler_address")
    try:
        client = Client(address, timeout=connect_timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as e:
        raise ConfigError(f"{address!r}: cannot reach a Dask scheduler there within "
                          f"{connect_timeout:g} s ({_one_line(e)}); start one with 'dask "
                          "scheduler' or check the address", key="scheduler_address") from None
    try:
        try:
            client.wait_for_workers(1, timeout=worker_timeout)
        except (TimeoutError, OSError):
            raise SolverError(f"no Dask worker joined the scheduler {address} within "
                              f"{worker_timeout:g} s; start some with 'dask worker "
                              f"{address}'") from None
        try:
            client.register_plugin(plugin, name=plugin.name)
        except Exception as e:  # noqa: BLE001 - any worker-side failure, reported
            raise SolverError(f"the Dask workers of {address} cannot set the solver up "
                              f"({_one_line(e)}); is cm_bnb_ros, the same version, installed "
                              "on every worker?") from None
    except BaseException:
        client.close()
        raise
    return client
