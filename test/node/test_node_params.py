"""Parameters of the rotation_estimator node (cm_bnb_ros.node.params) and its files."""

from __future__ import annotations

import dataclasses
import math
import py_compile
from pathlib import Path

import pytest
import yaml

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.node.params import (CATCH_UP_SHARE, NODE_NAME, PARAMETERS, SETTING_PARAMETERS,
                                    WAIT_SHARE, NodeConfig,
                                    config_from_values)
from cm_bnb_ros.pipeline.pool import PoolConfig
from cm_bnb_ros.pipeline.solving import SolveSettings

REPO = Path(__file__).resolve().parents[2]
CAL = dict(fx=100.0, fy=100.0, cx=63.5, cy=47.5, width=128, height=96)
#: The shipped YAML's real-time overrides (everything but its calibration).
REAL_TIME = {k: v for k, v in yaml.safe_load(
    (REPO / "config" / "rotation_estimator.yaml").read_text())[NODE_NAME]["ros__parameters"].items()
    if k not in ("fx", "fy", "cx", "cy", "width", "height", "distortion")}
#: A calibration plus the real-time overrides: the configuration the tests below start from.
INTR = {**CAL, **REAL_TIME}
#: The same with one first-solve worker (the shipped two need two cores).
INTR1 = {**INTR, "pool_size": 1}


def test_defaults_need_a_calibration():
    with pytest.raises(ConfigError, match="no calibration"):
        config_from_values({})
    cfg = config_from_values({"camera_info_topic": "/cam/camera_info"})
    assert cfg.camera is None and cfg.window_s == 0.01
    assert cfg.solver.method == "bnb-continuous"  # the library's default: certified BnB


def test_shipped_overrides_are_the_real_time_configuration():
    """The shipped YAML's overrides are the real-time set-up: the smooth local path on
    capped windows, a global search seeded by it, a 100 ms deadline."""
    cfg = config_from_values(INTR, cores=4)
    s, g = cfg.solver, cfg.global_search
    assert (s.method, s.local_time_limit, s.covariance, s.t_ref, s.max_evaluations) == \
        ("gd", True, True, "middle", 20)
    assert cfg.max_events == 3000 and cfg.deadline_s == 0.1 and cfg.shutdown_timeout_s == 1.0
    assert (g.method, g.time_limit_s, g.local_incumbent, g.multistart, g.covariance) == \
        ("bnb-continuous", 0.03, False, False, False)
    assert (g.tol, g.rel_tol, g.r_max, g.t_ref) == (0.0, 0.01, s.r_max, "middle")
    # two first-solve workers; the global search on the cores they leave: none on 2 cores
    assert cfg.pool.global_workers == 2 and cfg.pool.pool_size == 2
    two = config_from_values(INTR, cores=2)
    assert two.pool.pool_size == 2 and two.pool.global_workers == 0 and two.global_search is None
    assert cfg.covariance_topic == "~/angular_velocity_cov"
    assert cfg.certificate_topic == "~/certificate" and cfg.scheduler_address == ""


def test_global_search_off_and_certified_only_settings():
    off = config_from_values({**INTR1, "global_method": "none"}, cores=1)
    assert off.global_search is None and off.pool.global_workers == 0
    assert config_from_values({**INTR1, "global_workers": 0}, cores=1).global_search is None
    # no covariance topic: no covariance computed either
    assert not config_from_values({**INTR, "covariance_topic": ""}, cores=2).solver.covariance
    # the README's certified-only offline settings: BnB first, no deadline, nothing dropped
    cert = config_from_values({**INTR, "method": "bnb-continuous", "global_method": "none",
                               "deadline_s": 0.0, "time_limit_s": 60.0, "max_events": 0,
                               "drop_policy": "block", "pool_size": 1}, cores=1)
    assert cert.solver.is_bnb and not cert.solver.local_time_limit and cert.solver.covariance
    assert cert.deadline_s == 0.0 and cert.global_search is None
    # a Dask scheduler: the first solves go there; no global search (it needs this pool)
    dask = config_from_values({**INTR1, "scheduler_address": "tcp://127.0.0.1:8786"}, cores=1)
    assert dask.scheduler_address == "tcp://127.0.0.1:8786" and dask.global_search is None
    assert dask.pool.global_workers == 0


def test_global_workers_auto_takes_the_cores_the_first_solves_leave():
    """global_workers -1 (the default and the shipped YAML): as many global-search workers
    as the cores left after the first solves; none on one core, where the node then runs
    without a global search instead of refusing to start."""
    assert next(p for p in PARAMETERS if p.name == "global_workers").default == -1
    one = config_from_values({**INTR1, "global_workers": -1}, cores=1)
    assert one.pool.global_workers == 0 and one.global_search is None
    two = config_from_values({**INTR1, "global_workers": -1}, cores=2)
    assert two.pool.global_workers == 1 and two.global_search.method == "bnb-continuous"
    four = config_from_values({**INTR, "pool_size": 2}, cores=4)
    assert four.pool.global_workers == 2 and four.global_search is not None
    threads = config_from_values({**INTR1, "numba_threads": 2}, cores=4)
    assert threads.pool.global_workers == 1
    assert config_from_values({**INTR, "numba_threads": 2}, cores=4).pool.global_workers == 0
    # no global search wanted (or a Dask scheduler): no workers for one, whatever the cores
    for off in ({"global_method": "none"}, {"scheduler_address": "tcp://127.0.0.1:8786"}):
        cfg = config_from_values({**INTR, **off}, cores=4)
        assert cfg.pool.global_workers == 0 and cfg.global_search is None
    # an explicit count is checked against the cores as before
    with pytest.raises(ConfigError, match=r"^parameter 'numba_threads' is too many: "
                                          r"\(pool_size \+ global_workers\) \* numba_threads "
                                          r"= \(1 \+ 1\) \* 1 = 2 exceeds the 1 available cores"):
        config_from_values({**INTR1, "global_workers": 1}, cores=1)
    # too many first solves is still refused (auto gives them no room)
    with pytest.raises(ConfigError, match=r"pool_size \* numba_threads = 2 \* 1 = 2 exceeds "
                                          "the 1 available cores"):
        config_from_values({**INTR, "pool_size": 2}, cores=1)


def test_valid_config_is_frozen():
    cfg = config_from_values({**INTR, "window_s": 1, "max_events": 5000, "method": "gd"})
    assert isinstance(cfg, NodeConfig)
    assert cfg.window_s == 1.0 and isinstance(cfg.window_s, float)
    assert isinstance(cfg.camera, CameraModel)
    assert cfg.camera.width == 128 and cfg.camera.dist == (0.0,) * 5
    assert cfg.solver.method == "gd"
    assert cfg.solver.t_ref == "middle" and cfg.solver.max_iterations == 1_000_000
    cfg = config_from_values({**INTR, "t_ref": "start", "max_iterations": 400}, cores=4)
    assert cfg.solver.t_ref == "start" and cfg.solver.max_iterations == 400
    assert cfg.global_search.t_ref == "start" and cfg.global_search.max_iterations == 400
    assert cfg.solver.multistart is False
    assert config_from_values({**INTR, "multistart": True}).solver.multistart is True
    cfg = config_from_values({**INTR, "pair_radius": 1.5, "pair_tile": 32, "taylor_radius": 0.0},
                             cores=4)
    for s in (cfg.solver, cfg.global_search):
        assert (s.pair_radius, s.pair_tile, s.taylor_radius) == (1.5, 32, 0.0)
    assert (config_from_values(INTR, cores=2).solver.pair_radius,
            config_from_values(INTR, cores=2).solver.pair_tile) \
        == (0.0, 16)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.window_s = 2.0


def test_config_holds_the_solve_settings_and_the_pool_config():
    cfg = config_from_values({**INTR, "method": "rw", "r_max": 4, "tol": 0.01, "rel_tol": 0.1,
                              "time_limit_s": 0.5, "publish_image": True, "max_in_flight": 7,
                              "drop_policy": "block", "max_evaluations": 12,
                              "global_time_limit_s": 0.25}, cores=4)
    assert cfg.solver == SolveSettings(method="rw", r_max=4.0, tol=0.01, rel_tol=0.1,
                                       time_limit_s=0.5, make_image=True, min_events=1,
                                       t_ref="middle", multistart=False, local_time_limit=True,
                                       max_evaluations=12, covariance=True,
                                       catch_up_s=CATCH_UP_SHARE * 0.1)  # of the 0.1 s deadline
    assert cfg.global_search == SolveSettings(
        method="bnb-continuous", r_max=4.0, tol=0.01, rel_tol=0.1, time_limit_s=0.25,
        min_events=1, t_ref="middle", multistart=False, local_incumbent=False,
        max_evaluations=12, catch_up_s=CATCH_UP_SHARE * 0.1)
    # no deadline: the first solve never skips its covariance
    assert config_from_values({**INTR, "deadline_s": 0.0}, cores=2).solver.catch_up_s == math.inf
    slow = config_from_values({**INTR, "deadline_s": 0.3}, cores=2)
    assert slow.solver.catch_up_s == pytest.approx(0.03)
    # a window that waited 80 % of the deadline for a worker is dropped; none without one
    assert slow.pool.max_wait_s == pytest.approx(0.24) and cfg.pool.max_wait_s == pytest.approx(0.08)
    assert config_from_values({**INTR, "deadline_s": 0.0}, cores=2).pool.max_wait_s == math.inf
    # the node solves every window, each from the latest estimate
    assert cfg.solver.min_events == 1 and cfg.pool.warm_start is True
    assert cfg.pool == PoolConfig(pool_size=2, numba_threads=1, max_in_flight=7,
                                  drop_policy="block", global_workers=2, cores=4,
                                  max_wait_s=WAIT_SHARE * 0.1)
    assert cfg.publish_image is True
    assert config_from_values(INTR, cores=2).publish_image is False
    # the search order reaches both searches; the adaptive cap's settings the config
    far = config_from_values({**INTR, "search_order": "farthest-first", "max_events_floor": 700,
                              "adapt_max_events": False}, cores=4)
    assert far.solver.order == far.global_search.order == "farthest-first"
    assert (far.adapt_max_events, far.max_events_floor) == (False, 700)
    assert (cfg.adapt_max_events, cfg.max_events_floor) == (True, 2000)


def test_setting_names_are_parameters():
    names = {p.name for p in PARAMETERS}
    fields = ({f.name for f in dataclasses.fields(SolveSettings)}
              | {f.name for f in dataclasses.fields(PoolConfig)})
    windows = {"window_s", "max_events", "seed", "adapt_max_events", "max_events_floor"}  # NodeConfig
    assert set(SETTING_PARAMETERS) <= fields | windows
    assert set(SETTING_PARAMETERS.values()) <= names
    # every SolveSettings / PoolConfig field the node sets from a parameter is mapped
    assert fields - set(SETTING_PARAMETERS) == {"min_events", "warm_start", "cores",
                                                "local_time_limit", "covariance",
                                                "local_incumbent", "catch_up_s", "threads",
                                                "max_wait_s"}


@pytest.mark.parametrize("values, match", [
    ({"method": "newton"}, "parameter 'method' must be one of"),
    ({"input_type": "ros1"}, "parameter 'input_type'"),
    ({"window_s": 0.0}, "'window_s' = 0.0 is out of range"),
    ({"window_s": "fast"}, "'window_s' must be a number"),
    ({"max_events": -1}, "'max_events' = -1 is out of range"),
    ({"max_events": 1.5}, "'max_events' must be an integer"),
    ({"publish_image": 1}, "'publish_image' must be true or false"),
    ({"drop_policy": "newest"}, "'drop_policy' must be one of"),
    ({"distortion": [0.1, 0.2]}, "'distortion' must be 5 numbers"),
    ({"pool_size": 2, "numba_threads": 2, "global_workers": 0},
     "^parameter 'numba_threads' .*pool_size \\* numba_threads = 2 \\* 2 = 4 exceeds the 2 "
     "available cores"),
    ({"pool_size": 2, "global_workers": 1},
     "^parameter 'numba_threads' is too many: \\(pool_size \\+ global_workers\\) \\* "
     "numba_threads = \\(2 \\+ 1\\) \\* 1 = 3 exceeds the 2 available cores; lower "
     "pool_size, global_workers"),
    ({"pool_size": 2, "max_in_flight": 1, "global_method": "none"},
     "^parameter 'max_in_flight' \\(1\\) must be at least pool_size \\(2\\)"),
    ({"tol": 0.0, "rel_tol": 0.0}, "^parameter 'tol' and parameter 'rel_tol' cannot both be "
                                   "0 .*\\(for the global search\\)"),
    ({"method": "bnb", "tol": 0.0, "rel_tol": 0.0, "global_method": "none"},
     "^parameter 'tol' .*cannot both be 0"),
    ({"method": "bnb"}, "^parameter 'global_method' must be 'none' when method is 'bnb'"),
    ({"global_method": "cmbnb"}, "^parameter 'global_method' must be one of 'bnb-continuous', "
                                 "'bnb', 'none'; got 'cmbnb'"),
    ({"deadline_s": -0.1}, "^parameter 'deadline_s' = -0.1 is out of range \\[0, 3600\\]"),
    ({"global_time_limit_s": 0.0}, "^parameter 'global_time_limit_s' = 0.0 is out of range"),
    ({"global_workers": -2}, "^parameter 'global_workers' = -2 is out of range \\[-1, 256\\]"),
    ({"global_workers": 1.0}, "^parameter 'global_workers' must be an integer"),
    ({"max_evaluations": 0}, "^parameter 'max_evaluations' = 0 is out of range"),
    ({"deadline_s": "soon"}, "^parameter 'deadline_s' must be a number; got 'soon'"),
    ({"events_topic": " "}, "'events_topic' must not be empty"),
    ({"windows_s": 0.01}, "unknown parameter"),
    ({"fx": -1.0}, "'fx' = -1.0 is out of range"),
    ({"max_iterations": 0}, "'max_iterations' = 0 is out of range"),
    ({"t_ref": "end"}, "parameter 't_ref' must be one of"),
    ({"device": "gpu"}, "parameter 'device' must be one of"),
    ({"pair_tile": 12}, "^parameter 'pair_tile' must be one of \\(4, 8, 16, 32, 64\\) pixels; got 12"),
    ({"pair_radius": -1.0}, "^parameter 'pair_radius' = -1.0 is out of range"),
    ({"taylor_radius": 1e4}, "^parameter 'taylor_radius' = 10000.0 is out of range"),
    ({"multistart": "yes"}, "'multistart' must be true or false"),
])
def test_bad_values_are_one_clear_line(values, match):
    with pytest.raises(ConfigError, match=match) as exc:
        # the cores checks on 2 cores; the others on 4 (the global search's settings too)
        config_from_values({**INTR, **values}, cores=2 if "available cores" in match else 4)
    assert "\n" not in str(exc.value)


def test_config_file_is_calibration_and_real_time_overrides():
    """The shipped YAML: every key a declared parameter, none equal to its default (the
    table's), the calibration, and the real-time overrides; valid as a whole."""
    doc = yaml.safe_load((REPO / "config" / "rotation_estimator.yaml").read_text())
    values = doc[NODE_NAME]["ros__parameters"]
    defaults = {p.name: p.default for p in PARAMETERS}
    assert set(values) <= set(defaults)
    assert not {k for k, v in values.items() if v == defaults[k]}, "values equal to defaults"
    calibration = {"fx", "fy", "cx", "cy", "width", "height", "distortion"}
    assert calibration <= set(values)
    cfg = config_from_values(values, cores=4)
    assert cfg.camera.width == 240
    assert cfg.solver.method == "gd" and cfg.solver.local_time_limit
    assert cfg.global_search is not None and cfg.global_search.method == "bnb-continuous"
    assert cfg.pool.pool_size == 2 and cfg.pool.global_workers == 2
    assert config_from_values(values, cores=2).global_search is None  # no core left for it
    assert cfg.max_events == 3000 and cfg.solver.max_evaluations == 20


def test_defaults_are_the_settings_table():
    """The node's solver, pool and window parameters default to the library's values."""
    from cm_bnb_ros.pipeline.settings import SETTINGS

    defaults = {p.name: p.default for p in PARAMETERS}
    for s in SETTINGS:
        if s.param:
            assert defaults[s.param] == s.default, s.key
    cfg = config_from_values(CAL, cores=2)
    assert (cfg.solver.method, cfg.solver.tol, cfg.solver.rel_tol) == ("bnb-continuous", 0.0, 0.01)
    assert cfg.global_search is None  # global_method none by default


def test_launch_file_compiles(tmp_path):
    py_compile.compile(str(REPO / "launch" / "rotation_estimator.launch.py"),
                       cfile=str(tmp_path / "launch.pyc"), doraise=True)


def test_declared_with_descriptors_and_ranges():
    rclpy = pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from cm_bnb_ros.node.params import declare_and_load

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, args=[])
    try:
        node = rclpy.create_node(NODE_NAME, context=ctx, parameter_overrides=[
            Parameter("window_s", value=1), Parameter("fx", value=100.0),
            Parameter("fy", value=100.0), Parameter("width", value=128),
            Parameter("height", value=96), Parameter("distortion", value=[0, 0, 0, 0, 0])])
        try:
            cfg = declare_and_load(node)
            assert cfg.window_s == 1.0 and cfg.camera.fx == 100.0
            d = node.describe_parameter("window_s")
            assert d.read_only and "window length" in d.description
            assert d.floating_point_range[0].from_value == pytest.approx(1e-4)
            assert node.describe_parameter("pool_size").integer_range[0].from_value == 1
            g = node.describe_parameter("global_workers")
            assert g.integer_range[0].from_value == -1 and "-1: auto" in g.description
            assert "one of: bnb" in node.describe_parameter("method").description
        finally:
            node.destroy_node()
        bad = rclpy.create_node(NODE_NAME, context=ctx,
                                parameter_overrides=[Parameter("pool_size", value=0)])
        try:
            with pytest.raises(ConfigError, match="'pool_size' = 0 is out of range"):
                declare_and_load(bad)
        finally:
            bad.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_parameters_doc_is_up_to_date():
    """docs/parameters.md is what the table generates (regenerate it with
    ``python -m cm_bnb_ros.node.params > docs/parameters.md``)."""
    from cm_bnb_ros.node.params import parameters_markdown

    text = parameters_markdown()
    assert all(f"| `{p.name}` |" in text for p in PARAMETERS)
    assert (REPO / "docs" / "parameters.md").read_text() == text


def test_executor_parameter_and_its_fallback(monkeypatch):
    """``executor``: events by default, single_threaded on request, nothing else; where the
    rclpy has no EventsExecutor the node warns and runs on the SingleThreadedExecutor."""
    import sys

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from cm_bnb_ros.node.rotation_estimator import make_executor

    assert config_from_values(INTR, cores=2).executor == "events"
    assert config_from_values({**INTR, "executor": "single_threaded"}, cores=2).executor \
        == "single_threaded"
    with pytest.raises(ConfigError, match=r"^parameter 'executor' must be one of"):
        config_from_values({**INTR, "executor": "multi_threaded"}, cores=2)
    rclpy.init(args=[])
    try:
        warned = []
        ev = make_executor("events", warned.append)
        assert type(ev).__name__ == "EventsExecutor" and not warned
        assert isinstance(make_executor("single_threaded", warned.append), SingleThreadedExecutor)
        assert not warned
        monkeypatch.setitem(sys.modules, "rclpy.experimental", None)  # an rclpy without it
        assert isinstance(make_executor("events", warned.append), SingleThreadedExecutor)
        assert len(warned) == 1 and "using single_threaded" in warned[0], warned
    finally:
        rclpy.shutdown()
