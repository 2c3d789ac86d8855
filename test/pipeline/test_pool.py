"""The ROS-free solver process pool (cm_bnb_ros.pipeline.pool)."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.core.synthetic import synthetic_events
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.pipeline.pool import CameraParams, SolverPool, SolverSettings, WindowJob, solve_job

CP = CameraParams(100.0, 100.0, 63.5, 47.5, 128, 96)
CAM = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)
GD = SolverSettings(method="gd", r_max=6.0)

pytestmark = pytest.mark.timeout(120)


def job(index: int, n: int = 300, seed: int | None = None, camera: CameraParams = CP) -> WindowJob:
    t, x, y, _p = synthetic_events(CAM, (2.0, -3.0, 1.5), n, 0.01, seed=index if seed is None else seed)
    start = 1_000_000_000 + index * 10_000_000
    return WindowJob(index=index, start_ns=start, end_ns=start + 10_000_000, frame_id="cam", t=t,
                     x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=n, capped=False,
                     camera=camera, received_at=time.monotonic())


def _gone(pid: int) -> bool:
    """No such process (not even a zombie)."""
    return not Path(f"/proc/{pid}").exists()


def test_results_in_order_with_previous_estimate_as_init():
    jobs = [job(i) for i in range(5)]
    with SolverPool(GD, pool_size=1, max_in_flight=8) as pool:
        out = []
        for j in jobs:
            out += pool.submit(j)
        out += pool.drain(60)
        pids = pool.worker_pids
    assert [r.index for r in out] == [0, 1, 2, 3, 4]
    assert all(r.ok for r in out)
    assert out[0].init is None
    prev = None
    for j, r in zip(jobs, out):
        assert r.init == (None if prev is None else prev)
        want = solve_job(GD, CAM, j, prev)
        assert r.omega == want.omega  # same code, same inputs: bit for bit
        assert r.centre_ns == j.start_ns + 5_000_000
        assert r.latency_s >= r.solve_s > 0
        prev = r.omega
    assert all(_gone(p) for p in pids)
    assert mp.active_children() == []


def test_two_workers_keep_window_order():
    jobs = [job(i, n=150 + 150 * (i % 2)) for i in range(6)]
    with SolverPool(GD, pool_size=2, max_in_flight=6) as pool:
        out = []
        for j in jobs:
            out += pool.submit(j)
        out += pool.drain(60)
        assert len(set(r.worker_pid for r in out)) == 2
    assert [r.index for r in out] == list(range(6)) and all(r.ok for r in out)


def test_drop_oldest_counts_every_dropped_window():
    dropped = []
    with SolverPool(GD, pool_size=1, max_in_flight=2, drop_policy="drop_oldest",
                    on_drop=lambda j, why: dropped.append(j.index)) as pool:
        out = []
        for i in range(6):
            out += pool.submit(job(i, n=600))
        out += pool.drain(60)
        st = pool.stats
    # window 0 is being solved, each new one pushes the waiting one out
    assert dropped == [1, 2, 3, 4]
    assert st.dropped == 4 and st.submitted == 6 and st.solved == 2
    assert [r.index for r in out] == [0, 5]


def test_drop_policy_drops_the_new_window_when_all_are_running():
    dropped = []
    with SolverPool(GD, pool_size=1, max_in_flight=1, on_drop=lambda j, why: dropped.append(j.index)) as pool:
        out = pool.submit(job(0, n=600))
        out += pool.submit(job(1))
        out += pool.drain(60)
    assert dropped == [1] and [r.index for r in out] == [0]


def test_block_policy_waits_and_loses_nothing():
    with SolverPool(GD, pool_size=1, max_in_flight=1, drop_policy="block") as pool:
        out = []
        for i in range(4):
            out += pool.submit(job(i))
            assert pool.in_flight <= 1
        out += pool.drain(60)
        assert pool.stats.dropped == 0
    assert [r.index for r in out] == [0, 1, 2, 3]


def test_solver_error_fails_the_window_not_the_worker():
    small = CameraParams(100.0, 100.0, 20.0, 20.0, 40, 40)  # events fall outside this image
    with SolverPool(GD, pool_size=1, max_in_flight=4) as pool:
        pid = pool.worker_pids[0]
        out = pool.submit(job(0, camera=small)) + pool.submit(job(1))
        out += pool.drain(60)
        assert pool.worker_pids == [pid]
    assert [r.ok for r in out] == [False, True]
    assert "outside" in out[0].error


def test_dead_worker_is_replaced_and_its_window_failed():
    slow = SolverSettings(method="bnb", r_max=6.0, tol=1e-9, time_limit_s=30.0)
    events = []
    with SolverPool(slow, pool_size=1, max_in_flight=4, on_event=events.append) as pool:
        pid = pool.worker_pids[0]
        out = pool.submit(job(0, n=2000))
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while not out and time.monotonic() < deadline:
            out += pool.poll(0.2)
        assert len(out) == 1 and not out[0].ok and "died" in out[0].error
        assert "killed by signal 9" in out[0].error
        assert pool.stats.restarts == 1 and pool.stats.failed == 1
        assert any("died" in e for e in events)
        new = pool.worker_pids
        assert new and new[0] != pid and _gone(pid)
        # the replacement takes the next window once it has warmed up
        quick = job(1, n=100)
        out2 = pool.submit(quick)
        deadline = time.monotonic() + 60
        while not out2 and time.monotonic() < deadline:
            out2 += pool.poll(0.2)
        assert out2 and out2[0].index == 1 and out2[0].ok
    assert all(_gone(p) for p in new)


def test_drain_reports_unfinished_windows_and_close_leaves_no_process():
    slow = SolverSettings(method="bnb", r_max=6.0, tol=1e-9, time_limit_s=60.0)
    pool = SolverPool(slow, pool_size=1, max_in_flight=4)
    pool.start()
    pids = pool.worker_pids
    pool.submit(job(0, n=2000))
    pool.submit(job(1, n=2000))
    out = pool.drain(0.5)
    assert [(r.index, r.ok) for r in out] == [(0, False), (1, False)]
    assert "shutdown" in out[0].error and "shut down" in out[1].error
    pool.close()
    pool.close()  # idempotent
    assert all(_gone(p) for p in pids) and mp.active_children() == []


def test_bad_pool_configuration():
    with pytest.raises(ConfigError, match="exceeds"):
        SolverPool(GD, pool_size=os.cpu_count() + 1)
    with pytest.raises(ConfigError, match="drop_policy"):
        SolverPool(GD, drop_policy="newest")
    with pytest.raises(ConfigError, match="max_in_flight"):
        SolverPool(GD, max_in_flight=0)
    with pytest.raises(ConfigError, match="method"):
        SolverSettings(method="newton")
    with pytest.raises(ConfigError, match="both be 0"):
        SolverSettings(method="bnb", tol=0.0, rel_tol=0.0)
