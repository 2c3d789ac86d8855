"""The Dask backend of the worker pool (cm_bnb_ros.pipeline.dask_pool) and ``cm-bnb estimate
--scheduler``, on a real ``distributed.LocalCluster`` of two worker processes bound to
127.0.0.1 (started once for the module; no traffic leaves loopback).

Results are compared bit for bit (every record field but the solve time) with the local
spawn pool, on synthetic windows, on a synthesised bag through ``cm-bnb estimate`` and on
the first windows of a bundled bag; a worker process killed while it holds windows must
cost none of them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import time

import numpy as np
import pytest
from bag_factory import CAM_ARGS, WINDOW_S, make_bag
from conftest import REPO_ROOT

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.io.results import read_results_mcap
from cm_bnb_ros.pipeline.dask_pool import DaskPool, make_pool
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.pool import PoolConfig, SolverPool, available_cores
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job
from cm_bnb_ros.tools.cli import run_captured

distributed = pytest.importorskip("distributed")

CAM = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)
GD = SolveSettings(method="gd", r_max=6.0, min_events=1)
#: About half a second per 1000-event window, the same result on every machine.
SLOW = SolveSettings(rel_tol=0.0, method="bnb", r_max=6.0, tol=1e-9, max_iterations=150, multistart=False,
                     time_limit_s=math.inf, min_events=1)
BLOCK = PoolConfig(global_workers=0, pool_size=1, max_in_flight=4, drop_policy="block", warm_start=False)
needs_two_cores = pytest.mark.skipif(available_cores() < 2,
                                     reason="a cluster of two worker processes needs two cores")
pytestmark = pytest.mark.timeout(240)


def job(index: int, n: int = 300, camera: CameraModel | None = None) -> WindowJob:
    t, x, y, _p = synthetic_events(CAM, (2.0, -3.0, 1.5), n, 0.01, seed=index)
    start = 1_000_000_000 + index * 10_000_000
    return WindowJob(index=index, start_ns=start, end_ns=start + 10_000_000, frame_id="cam", t=t,
                     x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=n, camera=camera,
                     received_at=time.monotonic())


def record(r: WindowResult) -> dict:
    """The record fields but the seconds (NaN as None, so equal records compare equal)."""
    d = r.to_dict()
    d.pop("seconds")
    d["omega"] = [None if math.isnan(v) else v for v in d["omega"]]
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in d.items()}


def run_all(pool, jobs: list[WindowJob], timeout: float = 120.0) -> list[WindowResult]:
    out: list[WindowResult] = []
    for j in jobs:
        out += pool.submit(j)
    return out + pool.drain(timeout)


def closed_port() -> int:
    """A loopback TCP port nothing listens on (just released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    if available_cores() < 2:
        pytest.skip("a cluster of two worker processes needs two cores")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as c:
        yield c


@pytest.fixture
def address(cluster) -> str:
    addr = cluster.scheduler_address
    assert addr.startswith("tcp://127.0.0.1:")
    with distributed.Client(addr, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=120)
        workers = client.scheduler_info(n_workers=-1)["workers"]
    assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers)
    return addr


# ------------------------------------------------------------------- without a cluster
def test_make_pool_picks_the_backend_and_checks_its_arguments():
    assert isinstance(make_pool(GD, BLOCK), SolverPool)
    assert isinstance(make_pool(GD, BLOCK, scheduler_address=""), SolverPool)
    pool = make_pool(GD, BLOCK, scheduler_address=" tcp://127.0.0.1:8786 ", camera=CAM)
    assert isinstance(pool, DaskPool) and pool.address == "tcp://127.0.0.1:8786"
    assert pool.in_flight == 0 and pool.poll() == [] and pool.drain(1.0) == []
    pool.close()  # never started: nothing to do
    for kw, key in (({"scheduler_address": 8786}, "scheduler_address"),
                    ({"scheduler_address": "tcp://h:1", "connect_timeout": 0}, "connect_timeout"),
                    ({"scheduler_address": "tcp://h:1", "in_flight_per_thread": 0},
                     "in_flight_per_thread")):
        with pytest.raises(ConfigError) as exc:
            DaskPool(GD, BLOCK, **kw)
        assert exc.value.key == key
    with pytest.raises(ConfigError, match="PoolConfig"):
        make_pool(GD, {"pool_size": 1}, scheduler_address="tcp://h:1")
    with pytest.raises(ConfigError, match="runs no global search") as exc:
        make_pool(GD, PoolConfig(max_in_flight=4, global_workers=1, cores=2), scheduler_address="tcp://h:1")
    assert exc.value.key == "global_workers"


def test_unreachable_or_malformed_scheduler_is_a_config_error():
    addr = f"tcp://127.0.0.1:{closed_port()}"
    pool = DaskPool(GD, BLOCK, scheduler_address=addr, connect_timeout=1.0)
    with pytest.raises(ConfigError, match="cannot reach a Dask scheduler there within 1 s") as e:
        pool.start()
    assert e.value.key == "scheduler_address" and addr in str(e.value)
    with pytest.raises(ConfigError, match="unknown address scheme 'nonsense'") as e:
        DaskPool(GD, BLOCK, scheduler_address="nonsense://host:1").start()
    assert e.value.key == "scheduler_address"
    with pytest.raises(ConfigError, match="names no host"):
        DaskPool(GD, BLOCK, scheduler_address="tcp://").start()


def test_estimate_with_a_bad_scheduler_exits_2_with_one_line(tmp_path, monkeypatch):
    import cm_bnb_ros.tools.estimate as estimate

    monkeypatch.setattr(estimate, "_CONNECT_TIMEOUT_S", 1.0)
    bag = make_bag(tmp_path / "syn").path
    out = tmp_path / "out.mcap"
    for addr, needle in ((f"tcp://127.0.0.1:{closed_port()}", "cannot reach a Dask scheduler"),
                         ("nonsense://x:1", "is not a Dask scheduler address")):
        rc, stdout, err = run_captured(["estimate", bag, *CAM_ARGS, "--window", WINDOW_S,
                                        "--method", "gd", "--start", "zero", "--scheduler", addr,
                                        "--out", out, "--quiet"])
        assert rc == 2, (stdout, err)
        assert err.count("\n") == 1 and err.startswith("cm-bnb estimate: error: --scheduler "), err
        assert needle in err and addr in err and "Traceback" not in err
        assert not out.exists() and stdout == ""


# ---------------------------------------------------------------------- on the cluster
@needs_two_cores
def test_results_in_window_order_bit_identical_to_the_local_pool(address):
    jobs = [job(i, n=150 + 150 * (i % 3)) for i in range(8)]
    with SolverPool(GD, BLOCK, camera=CAM) as pool:
        local = run_all(pool, jobs)
    events: list[str] = []
    with DaskPool(GD, BLOCK, scheduler_address=address, camera=CAM, on_event=events.append) as pool:
        assert pool.total_threads == 2 and len(pool.workers) == 2
        remote = run_all(pool, jobs)
        st = pool.stats
        assert not pool.can_search and pool.searching == [] and not pool.search(jobs[0], (0, 0, 0))
        assert pool.take_searched() == []
    assert all(math.isfinite(r.objective) for r in remote)  # the whole result came back
    assert [r.objective for r in remote] == [r.objective for r in local]
    assert [r.index for r in remote] == list(range(8)) and all(r.ok for r in remote)
    assert [record(r) for r in remote] == [record(r) for r in local]
    assert all(np.array_equal(a.omega, b.omega) for a, b in zip(remote, local))
    assert len({r.worker_pid for r in remote}) == 2 and all(r.init is None for r in remote)
    assert all(r.latency_s >= r.seconds > 0 for r in remote)
    assert (st.submitted, st.solved, st.failed, st.dropped) == (8, 8, 0, 0) and events == []


@needs_two_cores
def test_job_cameras_warm_start_and_failed_windows(address):
    small = CameraModel(100.0, 100.0, 20.0, 20.0, 40, 40)  # the events fall outside it
    warm = PoolConfig(global_workers=0, pool_size=1, max_in_flight=4, drop_policy="block", warm_start=True)
    jobs = [job(0, camera=CAM), job(1, camera=small), job(2), job(3, camera=CAM)]
    with DaskPool(GD, warm, scheduler_address=address) as pool:
        out = pool.submit(jobs[0])
        deadline = time.monotonic() + 60
        while not out and time.monotonic() < deadline:
            out += pool.poll(0.2)
        out += run_all(pool, jobs[1:])
    assert [r.status for r in out] == [Status.CONVERGED, Status.ERROR, Status.ERROR,
                                       Status.CONVERGED]
    assert "outside" in out[1].error and "no camera" in out[2].error
    # warm start: windows handed out after window 0's estimate came back start from it
    # (the failed windows give none)
    w0 = tuple(float(v) for v in out[0].omega)
    assert out[0].init is None and out[1].init == out[3].init == w0
    assert record(out[3]) == record(solve_job(GD, CAM, jobs[3], out[3].init))


@needs_two_cores
def test_estimate_scheduler_matches_the_local_pool_on_a_synthesised_bag(tmp_path, address):
    bag = make_bag(tmp_path / "syn").path
    common = [bag, *CAM_ARGS, "--window", WINDOW_S, "--method", "bnb", "--rmax", "4",
              "--tol", "3e-3", "--t-ref", "middle", "--max-iterations", "300", "--quiet", "--json"]
    rc, out, err = run_captured(["estimate", *common, "--workers", "2", "--out",
                                 tmp_path / "local.mcap"])
    assert rc == 0, err
    rc, out, err = run_captured(["estimate", *common, "--scheduler", address, "--out",
                                 tmp_path / "dask.mcap"])
    assert rc == 0, err
    summary = json.loads(out)
    assert summary["scheduler"] == address and summary["workers"] == 2
    assert summary["written"] == summary["solved"] == 4
    local = read_results_mcap(tmp_path / "local.mcap")
    remote = read_results_mcap(tmp_path / "dask.mcap")
    assert [r.index for r in remote] == [0, 1, 2, 3]
    assert [record(r) for r in remote] == [record(r) for r in local]


@needs_two_cores
def test_first_windows_of_a_bundled_bag_bit_identical(address):
    from cm_bnb_ros.pipeline.windows import cut_windows
    from cm_bnb_ros.tools.recording import load_input

    inp = load_input(argparse.Namespace(input=str(REPO_ROOT / "bags" / "sim_fast_dense.mcap"),
                                        events_topic="/event_camera/events"))
    windows, _ = cut_windows(inp.events, 0.01, frame_id=inp.frame_id, max_events=2000, seed=0)
    jobs = [WindowJob.from_window(w) for w in windows[:6]]
    with SolverPool(GD, BLOCK, camera=inp.camera) as pool:
        local = run_all(pool, jobs)
    with DaskPool(GD, BLOCK, scheduler_address=address, camera=inp.camera) as pool:
        remote = run_all(pool, jobs)
    assert [r.index for r in remote] == list(range(6)) and all(r.ok for r in remote)
    assert [record(r) for r in remote] == [record(r) for r in local]


@needs_two_cores
def test_a_worker_killed_while_holding_windows_costs_no_window(address):
    jobs = [job(i, n=1000) for i in range(12)]
    config = PoolConfig(global_workers=0, pool_size=1, max_in_flight=8, drop_policy="block", warm_start=False)
    events: list[str] = []
    with distributed.Client(address, set_as_default=False) as watcher, \
            DaskPool(SLOW, config, scheduler_address=address, camera=CAM,
                     on_event=events.append) as pool:
        pids = watcher.run(os.getpid)
        out: list[WindowResult] = []
        lost: list[str] = []
        for j in jobs:
            out += pool.submit(j)
            if out and not lost:  # some windows solved; kill a worker that holds others
                held = {w: ks for w, ks in watcher.processing().items() if ks}
                if held:
                    victim = sorted(held)[0]
                    lost = [str(k) for k in held[victim]]
                    os.kill(pids[victim], signal.SIGKILL)
        out += pool.drain(180)
        deadline = time.monotonic() + 10  # the pool looks at the cluster once a second
        while not any("left the cluster" in e for e in events) and time.monotonic() < deadline:
            pool.poll(0.2)
        restarts = pool.stats.restarts
    assert lost, "no worker held a window when one had been solved"
    assert [r.index for r in out] == list(range(12)) and all(r.ok for r in out), \
        [(r.index, r.error) for r in out if not r.ok]
    held_windows = {int(k.rsplit("-", 1)[1]) for k in lost}
    # solved again elsewhere (one it was running may have finished just before the kill)
    assert any(out[i].worker_pid != pids[victim] for i in held_windows)
    for j, r in zip(jobs, out):
        assert record(r) == record(solve_job(SLOW, CAM, j))
    assert restarts >= 1 and any(f"{victim} left the cluster" in e for e in events), events


@needs_two_cores
def test_drop_oldest_counts_every_window(address):
    dropped: list[int] = []
    config = PoolConfig(global_workers=0, pool_size=1, max_in_flight=2, drop_policy="drop_oldest",
                        warm_start=False)
    with DaskPool(SLOW, config, scheduler_address=address, camera=CAM,
                  on_drop=lambda j, why: dropped.append(j.index)) as pool:
        out = run_all(pool, [job(i, n=1000) for i in range(6)])
        st = pool.stats
    assert dropped and st.dropped == len(dropped) and st.solved == len(out)
    assert sorted(dropped + [r.index for r in out]) == list(range(6))
    assert [r.index for r in out] == sorted(r.index for r in out) and 0 in [r.index for r in out]


@needs_two_cores
def test_drain_reports_windows_not_finished_in_time(address):
    slow = SolveSettings(rel_tol=0.0, method="bnb", r_max=6.0, tol=1e-9, time_limit_s=3.0, min_events=1)
    with DaskPool(slow, BLOCK, scheduler_address=address, camera=CAM) as pool:
        pool.submit(job(0, n=2000))
        pool.submit(job(1, n=2000))
        out = pool.drain(0.5)
        assert pool.in_flight == 0
    assert [(r.index, r.status) for r in out] == [(0, Status.ERROR), (1, Status.ERROR)]
    assert all("shutdown allowance" in r.error for r in out)


def test_estimate_start_previous_runs_here_and_says_the_scheduler_is_not_used(tmp_path):
    bag = make_bag(tmp_path / "syn").path
    addr = f"tcp://127.0.0.1:{closed_port()}"  # never contacted
    rc, out, err = run_captured(["estimate", bag, *CAM_ARGS, "--window", WINDOW_S, "--method",
                                 "gd", "--scheduler", addr, "--out", tmp_path / "gd.mcap",
                                 "--json"])
    assert rc == 0, err
    assert f"--scheduler {addr} is not used; pass --start zero" in err
    summary = json.loads(out)
    assert summary["scheduler"] is None and summary["start"] == "previous"
    assert summary["written"] == summary["solved"] == 4
