"""One window's branch-and-bound on many workers (cm_bnb_ros.pipeline.farm): the driver's
search with its bounds computed by local spawn workers or by the workers of a Dask
``LocalCluster`` bound to 127.0.0.1 (no traffic leaves loopback).

Checked against the serial search (bit for bit with one worker and one box per step; the
same status, an optimum within the tolerance and a valid bound with two) and against a
dense search of the ball; the time and iteration limits; the deadline sent as seconds
left; a worker that dies or fails; and that nothing is left running afterwards.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import time
from dataclasses import replace

import numpy as np
import pytest
from bound_cases import bnb_config, make_problem

from cm_bnb_ros.core.model.images import continuous_contrast, discrete_contrast
from cm_bnb_ros.core.result import Status
from cm_bnb_ros.core.search import bnb
from cm_bnb_ros.core.search.bnb import solve_bnb
from cm_bnb_ros.core.search.engine import Deadline, cpu_engine
from cm_bnb_ros.errors import ConfigError, InputError, SolverError
from cm_bnb_ros.pipeline import _farm_worker
from cm_bnb_ros.pipeline.farm import DaskFarm, FarmEngine, LocalFarm, make_farm
from cm_bnb_ros.pipeline.pool import available_cores

pytestmark = pytest.mark.timeout(300)
needs_two_cores = pytest.mark.skipif(available_cores() < 2, reason="two workers need two cores")

R_MAX = 3.0
#: CMBnB1 with the second-order and the pair-coupled bounds (both engines' bound types)
CONT = bnb_config(r_max=R_MAX, objective="continuous", tol=1e-3, pair_radius=2.0)
DISC = bnb_config(r_max=2.0, objective="discrete", tol=1e-3)


@pytest.fixture(scope="module")
def window():
    return make_problem(3, 150, (1.0, -1.5, 0.5), t_ref="middle")


@pytest.fixture(scope="module")
def small():
    return make_problem(5, 80, (1.0, -0.8, 0.5), t_ref="middle")


@pytest.fixture(scope="module")
def serial(window):
    return solve_bnb(window, CONT)


@pytest.fixture(scope="module")
def farm2():
    if available_cores() < 2:
        pytest.skip("two workers need two cores")
    with LocalFarm(2) as farm:
        yield farm


@pytest.fixture(scope="module")
def farm1():
    with LocalFarm(1, batch=1) as farm:
        yield farm


def ball_points(r_max: float, n: int = 11, seed: int = 0) -> np.ndarray:
    """A dense grid of the ball ``|w| <= r_max`` (plus random points in it), rad/s."""
    g = np.linspace(-r_max, r_max, n)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    pts = np.vstack([pts, rng.uniform(-r_max, r_max, (400, 3))])
    return pts[np.einsum("ij,ij->i", pts, pts) <= r_max * r_max]


def dense_max(problem, config, points=None) -> float:
    pts = ball_points(config.r_max) if points is None else points
    if config.objective == "continuous":
        return max(continuous_contrast(problem, w, config.sigma, config.truncate) for w in pts)
    return max(discrete_contrast(problem, w) for w in pts)


def check_certificate(res, ref, problem, config) -> None:
    """``res`` certifies like the serial ``ref``: same status, optimum within the
    tolerance, a bound no point of a dense search of the ball beats."""
    tol = config.tolerance
    assert res.status == ref.status == Status.OPTIMAL
    assert abs(res.contrast - ref.contrast) <= tol.allowance(ref.contrast) + 1e-12
    assert res.upper_bound >= dense_max(problem, config) - 1e-12
    assert res.upper_bound >= ref.contrast - 1e-12
    assert tol.certifies(res.contrast, res.upper_bound)
    assert np.linalg.norm(res.omega) <= config.r_max + 1e-9
    assert res.extra["certified_radius"] == 0.0


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def gone(pids: list[int], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while any(alive(p) for p in pids) and time.monotonic() < end:
        time.sleep(0.05)
    return not any(alive(p) for p in pids)


def same(a, b) -> None:
    assert (a.status, a.iterations, a.bound_evaluations) == (b.status, b.iterations, b.bound_evaluations)
    assert a.contrast == b.contrast and a.upper_bound == b.upper_bound
    assert np.array_equal(a.omega, b.omega)
    for key in ("objective_evaluations", "queue_size", "certified_radius", "pair_bounds"):
        assert a.extra[key] == b.extra[key], key


# ------------------------------------------------------------------ local workers
def test_one_worker_one_box_per_step_is_the_serial_search(window, serial, farm1):
    res = solve_bnb(window, CONT, engine=farm1.engine)
    same(res, serial)
    f = res.extra["farm"]
    assert (f["backend"], f["workers"], f["batch"], f["processes"]) == ("local", 1, 1, 1)
    assert f["bounds_per_worker"] == [serial.bound_evaluations]
    assert f["upper_calls"] == serial.iterations + 1  # one per step, and the root's
    assert serial.extra["pair_bounds"] > 0  # the pair-coupled bound was farmed too


def test_one_worker_discrete_records_travel(small, farm1):
    ref = solve_bnb(small, DISC)
    res = solve_bnb(small, DISC, engine=farm1.engine)
    same(res, ref)
    assert ref.iterations > 20


@needs_two_cores
def test_two_workers_certify_like_the_serial_search(window, serial, farm2):
    res = solve_bnb(window, CONT, engine=farm2.engine)
    check_certificate(res, serial, window, CONT)
    f = res.extra["farm"]
    assert (f["workers"], f["batch"], f["processes"]) == (2, 2, 2)
    assert min(f["bounds_per_worker"]) > 0.3 * res.bound_evaluations  # both worked, balanced
    assert sum(f["bounds_per_worker"]) == res.bound_evaluations
    assert f["overhead_ms"] >= 0 and f["seconds_in_calls"] > 0
    assert 0 < f["worker_cpu_seconds"] <= f["worker_seconds"] + 0.05  # one thread each


@needs_two_cores
def test_two_workers_discrete(small, farm2):
    ref = solve_bnb(small, DISC)
    res = solve_bnb(small, DISC, engine=farm2.engine)
    check_certificate(res, ref, small, DISC)


@needs_two_cores
def test_iteration_limit(window, farm2):
    cfg = replace(CONT, max_iterations=5)
    res = solve_bnb(window, cfg, engine=farm2.engine)
    assert res.status == Status.ITERATION_LIMIT
    assert res.iterations == 5
    assert res.upper_bound >= dense_max(window, cfg) - 1e-12
    assert res.extra["farm"]["upper_calls"] == 4  # the root's bound, then steps of 1, 2 and 2 boxes


@needs_two_cores
def test_time_limit(farm2):
    big = make_problem(11, 3000, (2.0, -1.0, 1.5), t_ref="middle")
    cfg = bnb_config(r_max=8.0, objective="continuous", tol=1e-9, taylor_radius=2.0,
                     time_limit=1.0, local_incumbent=False, multistart=False)
    res = solve_bnb(big, cfg, engine=farm2.engine)
    assert res.status == Status.TIME_LIMIT
    assert res.seconds < 1.0 + 10.0  # at most one step's bounds late (generous: shared cores)
    assert res.upper_bound >= dense_max(big, cfg, ball_points(8.0, 7)) - 1e-12
    assert res.extra["certified_radius"] > 0


@needs_two_cores
def test_deadline_travels_as_seconds_left(window, serial, farm2, monkeypatch):
    """A driver clock far from the workers' (a million seconds behind) changes nothing: the
    workers get the seconds left, not the driver's time of the limit."""
    monkeypatch.setattr(bnb, "_clock", lambda: time.perf_counter() - 1e6)
    cfg = replace(CONT, time_limit=600.0)
    res = solve_bnb(window, cfg, engine=farm2.engine)
    assert res.extra["unbounded_children"] == 0
    check_certificate(res, serial, window, CONT)


@needs_two_cores
def test_children_upper_values_and_late_children(window, farm2):
    eng = farm2.engine(window, CONT)
    assert isinstance(eng, FarmEngine) and eng.batch == 2
    ref = cpu_engine(window, CONT)
    rng = np.random.default_rng(4)
    halves = np.array([3.0, 1.0, 0.3, 0.1, 0.03, 0.01, 0.003])
    centres = rng.uniform(-2, 2, (halves.size, 3))
    none = [None] * halves.size
    now = Deadline(time.perf_counter, time.perf_counter(), math.inf)
    want = ref.children_upper(none, centres, halves, -math.inf, now)
    got = eng.children_upper(none, centres, halves, -math.inf, now)
    assert np.array_equal(got, want) and np.all(np.isfinite(got))
    assert eng.evaluations == ref.evaluations
    late = Deadline(time.perf_counter, time.perf_counter() - 10.0, 1.0)
    assert np.all(np.isnan(eng.children_upper(none, centres, halves, -math.inf, late)))
    want = ref.children_upper(none, centres, halves, -math.inf, late, timed=False)
    got = eng.children_upper(none, centres, halves, -math.inf, late, timed=False)
    assert np.array_equal(got, want) and np.all(np.isfinite(got))
    k, v, n = eng.best_point(none, centres, [True] * halves.size, -math.inf)
    assert (k, v, n) == ref.best_point(none, centres, [True] * halves.size, -math.inf)
    farm2.engine(window, CONT)  # a newer solve: this engine's workers now hold that one
    with pytest.raises(SolverError, match="solve is over"):
        eng.children_upper(none, centres, halves, -math.inf, now)


# --------------------------------------------------------------------- failures
@needs_two_cores
def test_a_dying_worker_is_a_clear_error_and_nothing_is_left(window):
    farm = LocalFarm(2)
    farm.start()
    pids = farm.worker_pids
    victim = pids[1]

    def kill(iterations, lower, upper):
        if iterations >= 3 and alive(victim):
            os.kill(victim, signal.SIGKILL)

    with pytest.raises(SolverError, match=rf"search worker 1 \(pid {victim}\) died \(killed by "
                                          r"signal 9\)"):
        solve_bnb(window, CONT, callback=kill, engine=farm.engine)
    assert gone(pids) and farm.worker_pids == []
    with pytest.raises(SolverError, match="closed"):
        farm.engine(window, CONT)


def test_a_failing_worker_is_a_clear_error_and_nothing_is_left(window):
    farm = LocalFarm(1)
    eng = farm.engine(window, CONT)
    pids = farm.worker_pids
    now = Deadline(time.perf_counter, time.perf_counter(), math.inf)
    with pytest.raises(SolverError, match=rf"search worker 0 \(pid {pids[0]}\) failed: InputError"):
        eng.children_upper([None], np.array([[0.0, 0.0, np.nan]]), np.array([1.0]), 0.0, now)
    assert gone(pids) and farm.worker_pids == []
    farm.close()  # idempotent


def test_bad_settings_are_named():
    for kw, key in ((dict(workers=0), "workers"), (dict(workers=3, cores=2), "workers"),
                    (dict(threads=0), "threads"), (dict(workers=1, threads=2, cores=1), "workers"),
                    (dict(batch=0), "batch"), (dict(boxes_per_worker=0), "boxes_per_worker"),
                    (dict(start_timeout=0), "start_timeout")):
        with pytest.raises(ConfigError) as e:
            LocalFarm(**kw)
        assert e.value.key == key, kw
    for bad in (5, "", "  "):
        with pytest.raises(ConfigError) as e:
            DaskFarm(bad)
        assert e.value.key == "scheduler_address"
    with pytest.raises(ConfigError) as e:
        make_farm(2, scheduler_address="tcp://127.0.0.1:1")
    assert e.value.key == "workers"
    assert isinstance(make_farm(1), LocalFarm) and isinstance(make_farm(scheduler_address="tcp://h:1"),
                                                              DaskFarm)


def test_engine_checks_its_arguments(window):
    farm = LocalFarm(1)
    with pytest.raises(InputError, match="problem must be a Problem"):
        farm.engine("window", CONT)
    with pytest.raises(ConfigError) as e:
        farm.engine(window, {"r_max": 3})
    assert e.value.key == "config"
    assert farm.worker_pids == [] and farm.workers == 1  # nothing started for bad arguments
    farm.close()


# ------------------------------------------------------------------------- Dask
@pytest.fixture(scope="module")
def distributed():
    return pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster(distributed):
    if available_cores() < 2:
        pytest.skip("a cluster of two worker processes needs two cores")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as c:
        yield c


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_unreachable_scheduler_is_a_config_error(distributed):
    for address in (f"tcp://127.0.0.1:{closed_port()}", "nonsense://x:1"):
        farm = DaskFarm(address, connect_timeout=1.0)
        with pytest.raises(ConfigError) as e:
            farm.start()
        assert e.value.key == "scheduler_address"
        with pytest.raises(SolverError, match="closed"):
            farm.start()


def test_dask_two_workers_certify_and_leave_nothing(window, serial, cluster, distributed):
    address = cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    with DaskFarm(address, boxes_per_worker=4) as farm:  # fewer steps: Dask's are slower
        res = solve_bnb(window, CONT, engine=farm.engine)
        again = solve_bnb(window, replace(CONT, max_iterations=10), engine=farm.engine)  # reused
        name = farm.name
        held = farm.client.run(_farm_worker.dask_held, name)
    check_certificate(res, serial, window, CONT)
    assert again.status == Status.ITERATION_LIMIT and again.upper_bound >= res.contrast
    f = res.extra["farm"]
    assert (f["backend"], f["workers"], f["processes"], f["batch"]) == ("dask", 2, 2, 8)
    assert min(f["bounds_per_worker"]) > 0
    assert sorted(held.values()) == [1, 1]  # one engine per worker, the older solve's dropped
    assert farm.client is None
    with distributed.Client(address, set_as_default=False) as c:
        assert set(c.run(_farm_worker.dask_held, name).values()) == {0}
        assert not any(c.has_what().values())  # the window was released


def test_dask_failing_task_is_a_clear_error(window, cluster):
    farm = DaskFarm(cluster.scheduler_address)
    eng = farm.engine(window, CONT)
    now = Deadline(time.perf_counter, time.perf_counter(), math.inf)
    with pytest.raises(SolverError, match=r"Dask worker tcp://127\.0\.0\.1:\d+ failed while "
                                          r"bounding: InputError"):
        eng.children_upper([None], np.array([[0.0, 0.0, np.nan]]), np.array([1.0]), 0.0, now)
    assert farm.client is None


def test_dask_worker_leaving_is_a_clear_error(window, cluster):
    """(Last: its nanny restarts the killed worker, under another address.)"""
    farm = DaskFarm(cluster.scheduler_address)
    farm.start()
    victim = sorted(cluster.scheduler_info["workers"])[1]
    pid = farm.client.run(os.getpid, workers=[victim])[victim]

    def kill(iterations, lower, upper):
        if iterations >= 3 and alive(pid):
            os.kill(pid, signal.SIGKILL)

    with pytest.raises(SolverError, match=rf"Dask worker {victim} (left the cluster|failed)"):
        solve_bnb(window, CONT, callback=kill, engine=farm.engine)
    assert farm.client is None
