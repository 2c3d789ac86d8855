"""The ROS-free solver process pool (cm_bnb_ros.pipeline.pool)."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.pool import AUTO_GLOBAL_WORKERS, PoolConfig, SolverPool, available_cores
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job
from cm_bnb_ros.pipeline.warm_start import WarmStart

CAM = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)
GD = SolveSettings(method="gd", r_max=6.0, min_events=1)
# a solve that takes its whole 1 s (a BnB that cannot reach tol 1e-9): windows stay in
# flight while later ones are submitted, whatever the machine (the local path takes ms)
SLOW = SolveSettings(rel_tol=0.0, method="bnb", r_max=6.0, tol=1e-9, time_limit_s=1.0, multistart=False,
                     min_events=1)

pytestmark = pytest.mark.timeout(120)


def job(index: int, n: int = 300, seed: int | None = None, camera: CameraModel | None = CAM
        ) -> WindowJob:
    t, x, y, _p = synthetic_events(CAM, (2.0, -3.0, 1.5), n, 0.01, seed=index if seed is None else seed)
    start = 1_000_000_000 + index * 10_000_000
    return WindowJob(index=index, start_ns=start, end_ns=start + 10_000_000, frame_id="cam", t=t,
                     x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=n, capped=False,
                     camera=camera, received_at=time.monotonic())


def without_seconds(r: WindowResult) -> dict:
    """The record fields but the seconds (NaN as None, so that equal records compare equal)."""
    d = r.to_dict()
    d.pop("seconds")
    return {k: None if isinstance(v, float) and v != v else v for k, v in d.items()}


def _gone(pid: int) -> bool:
    """No such process (not even a zombie)."""
    return not Path(f"/proc/{pid}").exists()


def pool_of(settings: SolveSettings = GD, **config) -> SolverPool:
    on = {k: config.pop(k) for k in ("camera", "on_drop", "on_event", "global_settings")
          if k in config}
    config = {"max_in_flight": 4, "global_workers": 0, **config}  # the tests' small pool
    return SolverPool(settings, PoolConfig(**config), **on)


def test_results_in_order_started_from_the_line_through_the_estimates_before():
    """One worker: each window starts where ``WarmStart`` of the windows before it says (the
    first from zero, the second from the first's estimate, then the fitted line)."""
    jobs = [job(i) for i in range(5)]
    with pool_of(pool_size=1, max_in_flight=8) as pool:
        out = []
        for j in jobs:
            out += pool.submit(j)
        out += pool.drain(60)
        pids = pool.worker_pids
    assert [r.index for r in out] == [0, 1, 2, 3, 4]
    assert all(isinstance(r, WindowResult) and r.ok for r in out)
    assert out[0].init is None and out[1].init == tuple(out[0].omega)
    chain = WarmStart()
    for j, r in zip(jobs, out):
        prev = chain.start_for(j.index, GD.r_max)
        assert r.init == prev
        want = solve_job(GD, CAM, j, prev)
        assert np.array_equal(r.omega, want.omega)  # same code, same inputs: bit for bit
        assert without_seconds(r) == without_seconds(want)
        assert r.objective == want.objective and r.covariance is None  # not asked for
        assert r.centre_ns == j.start_ns + 5_000_000 and r.worker_pid in pids
        assert r.latency_s >= r.seconds > 0
        chain = chain.with_estimate(j.index, r.omega)
    assert out[4].init != tuple(out[3].omega)  # a line, not the latest estimate
    assert all(_gone(p) for p in pids)
    assert mp.active_children() == []


def test_without_warm_start_every_window_starts_from_zero_and_camera_is_the_pools():
    """... and the covariance comes back from the worker with each result, bit for bit."""
    cov = SolveSettings(method="gd", r_max=6.0, min_events=1, covariance=True)
    jobs = [job(i, camera=None) for i in range(3)]
    with pool_of(cov, pool_size=1, max_in_flight=8, warm_start=False, camera=CAM) as pool:
        out = []
        for j in jobs:
            out += pool.submit(j)
        out += pool.drain(60)
    assert [r.index for r in out] == [0, 1, 2] and all(r.ok for r in out)
    for j, r in zip(jobs, out):
        assert r.init is None
        want = solve_job(cov, CAM, j)
        assert np.array_equal(r.omega, want.omega) and r.objective == want.objective
        assert r.covariance.shape == (3, 3) and np.array_equal(r.covariance, want.covariance)


def test_min_events_skips_small_windows_and_pool_keeps_going():
    settings = SolveSettings(method="gd", r_max=6.0, min_events=200)
    with pool_of(settings, pool_size=1, max_in_flight=8) as pool:
        out = pool.submit(job(0, n=100)) + pool.submit(job(1, n=300))
        out += pool.drain(60)
        st = pool.stats
    assert [r.status for r in out][0] == Status.SKIPPED and out[1].ok
    assert "fewer than min_events 200" in out[0].error and np.all(np.isnan(out[0].omega))
    assert out[0].n_events == 100 and st.skipped == 1 and st.failed == 1 and st.solved == 1
    assert out[1].init is None  # a skipped window gives no warm start


@pytest.mark.skipif(available_cores() < 2, reason="two workers need two cores")
def test_two_workers_keep_window_order():
    jobs = [job(i, n=150 + 150 * (i % 2)) for i in range(6)]
    with pool_of(pool_size=2, max_in_flight=6) as pool:
        out = []
        for j in jobs:
            out += pool.submit(j)
        out += pool.drain(60)
        assert len(set(r.worker_pid for r in out)) == 2
    assert [r.index for r in out] == list(range(6)) and all(r.ok for r in out)


def test_drop_oldest_counts_every_dropped_window():
    dropped = []
    with pool_of(SLOW, pool_size=1, max_in_flight=3, drop_policy="drop_oldest",
                 on_drop=lambda j, why: dropped.append(j.index)) as pool:
        out = []
        for i in range(6):
            out += pool.submit(job(i, n=600))
        out += pool.drain(60)
        st = pool.stats
    # window 0 is being solved and window 1 sent ahead to the worker; each new one pushes
    # the one waiting in the queue out
    assert dropped == [2, 3, 4]
    assert st.dropped == 3 and st.submitted == 6 and st.solved == 3
    assert [r.index for r in out] == [0, 1, 5]


def test_drop_policy_drops_the_new_window_when_all_are_running():
    dropped = []
    with pool_of(SLOW, pool_size=1, max_in_flight=1,
                 on_drop=lambda j, why: dropped.append(j.index)) as pool:
        out = pool.submit(job(0, n=600))
        out += pool.submit(job(1))
        out += pool.drain(60)
    assert dropped == [1] and [r.index for r in out] == [0]


def test_a_window_that_waited_longer_than_max_wait_is_dropped_before_it_is_solved():
    drops = []
    slow = replace(SLOW, time_limit_s=0.25)  # the worker stays busy while the queue waits
    with pool_of(slow, pool_size=1, max_in_flight=8, max_wait_s=0.5,
                 on_drop=lambda j, why: drops.append((j.index, why))) as pool:
        out = pool.submit(job(0, n=600)) + pool.submit(job(1))  # both with the worker
        old = replace(job(2), received_at=time.monotonic() - 2.0)  # complete 2 s ago
        out += pool.submit(old)  # waits: the worker has two already
        # the next submit finds window 2 too old; window 3 has no time: it never expires
        out += pool.submit(replace(job(3), received_at=0.0))
        out += pool.submit(job(4))
        out += pool.drain(60)
        st = pool.stats
    assert [i for i, _ in drops] == [2] and st.dropped == 1 and st.solved == 4
    assert "waited 2" in drops[0][1] and "more than 500 ms" in drops[0][1]
    assert "no longer meet its deadline" in drops[0][1]
    assert [r.index for r in out] == [0, 1, 3, 4] and all(r.ok for r in out)
    # a young window is never expired, however long the queue
    with pool_of(slow, pool_size=1, max_in_flight=8, max_wait_s=5.0,
                 on_drop=lambda j, why: drops.append((j.index, why))) as pool:
        out = []
        for i in range(5):
            out += pool.submit(job(i, n=600))
        out += pool.drain(60)
    assert len(drops) == 1 and [r.index for r in out] == list(range(5))


def test_block_policy_waits_and_loses_nothing():
    with pool_of(pool_size=1, max_in_flight=1, drop_policy="block") as pool:
        out = []
        for i in range(4):
            out += pool.submit(job(i))
            assert pool.in_flight <= 1
        out += pool.drain(60)
        assert pool.stats.dropped == 0
    assert [r.index for r in out] == [0, 1, 2, 3]


def test_solver_error_fails_the_window_not_the_worker():
    small = CameraModel(100.0, 100.0, 20.0, 20.0, 40, 40)  # events fall outside this image
    with pool_of(pool_size=1, max_in_flight=4) as pool:
        pid = pool.worker_pids[0]
        out = pool.submit(job(0, camera=small)) + pool.submit(job(1)) + pool.submit(job(2, camera=None))
        out += pool.drain(60)
        assert pool.worker_pids == [pid]
    assert [r.ok for r in out] == [False, True, False]
    assert [r.status for r in out] == [Status.ERROR, Status.CONVERGED, Status.ERROR]
    assert "outside" in out[0].error and "no camera" in out[2].error
    assert out[0].worker_pid == pid and np.all(np.isnan(out[0].omega))


def test_dead_worker_is_replaced_and_its_window_failed():
    slow = SolveSettings(rel_tol=0.0, method="bnb", r_max=6.0, tol=1e-9, time_limit_s=30.0)
    events = []
    with pool_of(slow, pool_size=1, max_in_flight=4, on_event=events.append) as pool:
        pid = pool.worker_pids[0]
        out = pool.submit(job(0, n=2000))
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while not out and time.monotonic() < deadline:
            out += pool.poll(0.2)
        assert len(out) == 1 and out[0].status == Status.ERROR and "died" in out[0].error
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
    slow = SolveSettings(rel_tol=0.0, method="bnb", r_max=6.0, tol=1e-9, time_limit_s=60.0)
    pool = pool_of(slow, pool_size=1, max_in_flight=4)
    pool.start()
    pids = pool.worker_pids
    for i in range(3):
        pool.submit(job(i, n=2000))
    assert pool.queued == 1  # 0 solving, 1 sent ahead, 2 waiting
    out = pool.drain(0.5)
    assert [(r.index, r.ok) for r in out] == [(0, False), (1, False), (2, False)]
    assert "shutdown" in out[0].error and "shutdown" in out[1].error
    assert "shut down" in out[2].error
    pool.close()
    pool.close()  # idempotent
    assert all(_gone(p) for p in pids) and mp.active_children() == []


def test_bad_pool_configuration():
    with pytest.raises(ConfigError, match="exceeds") as exc:
        PoolConfig(global_workers=0, pool_size=available_cores() + 1, max_in_flight=1000)
    assert exc.value.key == "numba_threads" and "pool_size * numba_threads" in str(exc.value)
    with pytest.raises(ConfigError, match="exceeds the 2 available cores"):
        PoolConfig(max_in_flight=4, global_workers=0, pool_size=2, numba_threads=2, cores=2)
    with pytest.raises(ConfigError, match="drop_policy") as exc:
        PoolConfig(max_in_flight=4, global_workers=0, drop_policy="newest")
    assert exc.value.key == "drop_policy"
    for key, bad in (("max_in_flight", 0), ("pool_size", 0), ("numba_threads", True),
                     ("pool_size", 1.5)):
        with pytest.raises(ConfigError, match="must be an integer >= 1") as exc:
            PoolConfig(**{key: bad})
        assert exc.value.key == key
    with pytest.raises(ConfigError, match=r"\(1\) must be at least pool_size \(2\)") as exc:
        PoolConfig(global_workers=0, pool_size=2, max_in_flight=1, cores=2)
    assert exc.value.key == "max_in_flight"
    with pytest.raises(ConfigError, match="warm_start"):
        PoolConfig(max_in_flight=4, global_workers=0, warm_start=1)
    for bad in (0.0, -1.0, math.nan, True, "1"):
        with pytest.raises(ConfigError, match="positive number of seconds") as exc:
            PoolConfig(max_in_flight=4, global_workers=0, max_wait_s=bad)
        assert exc.value.key == "max_wait_s"
    assert PoolConfig(max_in_flight=4, global_workers=0).max_wait_s == math.inf
    assert PoolConfig(max_in_flight=4, global_workers=0, pool_size=2.0, cores=2).pool_size == 2
    with pytest.raises(ConfigError, match="PoolConfig"):
        SolverPool(GD, {"pool_size": 1})
    with pytest.raises(ConfigError, match="SolveSettings"):
        cfg = PoolConfig(max_in_flight=4, global_workers=0)
        SolverPool(cfg, cfg)


# ------------------------------------------------------------------ global search
SMOOTH = SolveSettings(method="gd", r_max=6.0, min_events=1, local_time_limit=True, covariance=True,
                       t_ref="middle")
SEARCH = SolveSettings(method="bnb-continuous", r_max=6.0, tol=0.0, rel_tol=0.01,
                       time_limit_s=0.2, min_events=1, t_ref="middle", multistart=False,
                       local_incumbent=False)


def _nice(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


@pytest.mark.skipif(available_cores() < 2, reason="a global-search worker needs a second core")
def test_global_search_runs_in_a_low_priority_worker_seeded_by_the_first_estimate():
    with pool_of(SMOOTH, pool_size=1, max_in_flight=8, global_workers=1, cores=2,
                 global_settings=SEARCH) as pool:
        solve_pid, search_pid = pool.worker_pids
        assert _nice(search_pid) == _nice(solve_pid) + 19
        out = pool.submit(job(0)) + pool.drain(60)
        (first,) = out  # the covariance comes back with the result, from the worker
        assert first.ok and first.method == "gd" and first.covariance.shape == (3, 3)
        assert math.isfinite(first.objective) and math.isnan(first.init_objective)
        assert pool.can_search and pool.searching == []
        assert pool.search(job(0), first.omega)
        assert pool.searching == [0] and not pool.can_search
        assert not pool.search(job(1), first.omega)  # the only search worker is busy
        found = []
        deadline = time.monotonic() + 60
        while not found and time.monotonic() < deadline:
            assert pool.poll(0.05) == []  # searches never enter the in-order stream
            found = pool.take_searched()
        (r,) = found
        assert r.ok and r.method == "bnb-continuous" and r.index == 0
        assert r.init == tuple(first.omega) and r.worker_pid == search_pid
        assert r.upper_bound >= r.objective >= r.init_objective and r.covariance is None
        assert pool.stats.searched == 1 and pool.can_search


@pytest.mark.skipif(available_cores() < 2, reason="a global-search worker needs a second core")
def test_no_search_while_a_first_solve_waits_and_drain_reports_an_unfinished_one():
    slow = SolveSettings(method="bnb-continuous", r_max=6.0, tol=0.0, rel_tol=1e-9,
                         time_limit_s=60.0, min_events=1, multistart=False,
                         local_incumbent=False)
    with pool_of(SMOOTH, pool_size=1, max_in_flight=8, global_workers=1, cores=2,
                 global_settings=slow) as pool:
        for i in range(3):  # 0 solving (tens of ms), 1 sent ahead, 2 waiting
            pool.submit(job(i, n=30000 if i == 0 else 300))
        assert pool.queued == 1 and not pool.can_search
        assert not pool.search(job(0), (2.0, -3.0, 1.5))
        out = pool.drain(60)
        assert [r.index for r in out] == [0, 1, 2]
        assert pool.search(job(3, n=3000), (2.0, -3.0, 1.5))
        time.sleep(0.3)
        t0 = time.monotonic()
        assert pool.drain(0.2) == []
        assert time.monotonic() - t0 < 5.0
        (r,) = pool.take_searched()
        assert r.status == Status.ERROR and "shutdown allowance" in r.error
        pids = pool.worker_pids
    assert all(_gone(p) for p in pids)


def test_auto_global_workers_take_the_cores_the_first_solves_leave():
    assert AUTO_GLOBAL_WORKERS == -1
    # (cores, pool_size, numba_threads) -> max(0, cores // numba_threads - pool_size)
    for cores, n, k, want in ((2, 1, 1, 1), (1, 1, 1, 0), (2, 2, 1, 0), (4, 1, 1, 3),
                              (5, 1, 2, 1), (8, 2, 2, 2), (3, 1, 3, 0)):
        cfg = PoolConfig(pool_size=n, numba_threads=k, max_in_flight=8, cores=cores,
                         global_workers=AUTO_GLOBAL_WORKERS)
        assert cfg.global_workers == want, (cores, n, k)
        assert (cfg.pool_size + cfg.global_workers) * k <= cores
    # resolved once: the config equals the one with the explicit count
    assert PoolConfig(max_in_flight=4, global_workers=-1, cores=2) == \
        PoolConfig(max_in_flight=4, global_workers=1, cores=2)
    assert PoolConfig(max_in_flight=4, global_workers=-1).global_workers == max(0, available_cores() - 1)
    # auto never makes the first solves fit: too many of them is still the pool_size error
    with pytest.raises(ConfigError, match=r"pool_size \* numba_threads = 3 \* 1 = 3 exceeds "
                                          "the 2 available cores; lower pool_size or") as exc:
        PoolConfig(pool_size=3, max_in_flight=3, global_workers=-1, cores=2)
    assert exc.value.key == "numba_threads"
    # auto resolving to 0 needs no global-search settings; to 1 it does
    assert SolverPool(GD, PoolConfig(max_in_flight=4, global_workers=-1, cores=1)).global_settings is None
    with pytest.raises(ConfigError, match="global_settings must be SolveSettings"):
        SolverPool(GD, PoolConfig(max_in_flight=4, global_workers=-1, cores=2))


def test_global_workers_count_against_the_cores_and_need_settings():
    with pytest.raises(ConfigError, match=r"\(pool_size \+ global_workers\) \* numba_threads = "
                                          r"\(2 \+ 1\) \* 1 = 3 exceeds the 2") as exc:
        PoolConfig(max_in_flight=4, pool_size=2, global_workers=1, cores=2)
    assert exc.value.key == "numba_threads"
    for bad in (-2, 1.0, True, "auto"):
        with pytest.raises(ConfigError, match="global_workers must be an integer >= 0, or -1 "
                                              r"\(auto") as exc:
            PoolConfig(max_in_flight=4, global_workers=bad)
        assert exc.value.key == "global_workers"
    # an explicit count is checked as it is, also on one core
    with pytest.raises(ConfigError, match=r"^numba_threads is too many: \(pool_size \+ "
                                          r"global_workers\) \* numba_threads = \(1 \+ 1\) \* 1 "
                                          r"= 2 exceeds the 1 available cores; lower pool_size, "
                                          "global_workers or numba_threads$"):
        PoolConfig(max_in_flight=4, global_workers=1, cores=1)
    with pytest.raises(ConfigError, match="global_settings must be SolveSettings"):
        SolverPool(GD, PoolConfig(max_in_flight=4, global_workers=1, cores=2))
