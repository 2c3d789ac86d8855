"""Parameters of the rotation_estimator node (cm_bnb_ros.node.params) and its files."""

from __future__ import annotations

import dataclasses
import py_compile
from pathlib import Path

import pytest
import yaml

from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.node.params import (NODE_NAME, PARAMETERS, SETTING_PARAMETERS, NodeConfig,
                                    config_from_values)
from cm_bnb_ros.pipeline.pool import PoolConfig
from cm_bnb_ros.pipeline.solving import SolveSettings

REPO = Path(__file__).resolve().parents[2]
INTR = dict(fx=100.0, fy=100.0, cx=63.5, cy=47.5, width=128, height=96)


def test_defaults_need_a_calibration():
    with pytest.raises(ConfigError, match="no calibration"):
        config_from_values({})
    cfg = config_from_values({"camera_info_topic": "/cam/camera_info"})
    assert cfg.camera is None and cfg.window_s == 0.01 and cfg.solver.method == "bnb"


def test_valid_config_is_frozen():
    cfg = config_from_values({**INTR, "window_s": 1, "max_events": 5000, "method": "gd"})
    assert isinstance(cfg, NodeConfig)
    assert cfg.window_s == 1.0 and isinstance(cfg.window_s, float)
    assert isinstance(cfg.camera, CameraModel)
    assert cfg.camera.width == 128 and cfg.camera.dist == (0.0,) * 5
    assert cfg.solver.method == "gd"
    assert cfg.solver.t_ref == "start" and cfg.solver.max_iterations == 1_000_000
    cfg = config_from_values({**INTR, "t_ref": "middle", "max_iterations": 400})
    assert cfg.solver.t_ref == "middle" and cfg.solver.max_iterations == 400
    assert cfg.solver.multistart is True
    assert config_from_values({**INTR, "multistart": False}).solver.multistart is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.window_s = 2.0


def test_config_holds_the_solve_settings_and_the_pool_config():
    cfg = config_from_values({**INTR, "method": "rw", "r_max": 4, "tol": 0.01, "rel_tol": 0.1,
                              "time_limit_s": 0.5, "publish_image": True, "max_in_flight": 7,
                              "drop_policy": "block"})
    assert cfg.solver == SolveSettings(method="rw", r_max=4.0, tol=0.01, rel_tol=0.1,
                                       time_limit_s=0.5, make_image=True, min_events=1)
    # the node solves every window, each from the latest estimate
    assert cfg.solver.min_events == 1 and cfg.pool.warm_start is True
    assert cfg.pool == PoolConfig(pool_size=1, numba_threads=1, max_in_flight=7,
                                  drop_policy="block")
    assert cfg.publish_image is True
    assert config_from_values(INTR).publish_image is False


def test_setting_names_are_parameters():
    names = {p.name for p in PARAMETERS}
    fields = ({f.name for f in dataclasses.fields(SolveSettings)}
              | {f.name for f in dataclasses.fields(PoolConfig)})
    assert set(SETTING_PARAMETERS) <= fields
    assert set(SETTING_PARAMETERS.values()) <= names
    # every SolveSettings / PoolConfig field the node sets from a parameter is mapped
    assert fields - set(SETTING_PARAMETERS) == {"min_events", "warm_start", "cores"}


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
    ({"pool_size": 2, "numba_threads": 2}, "^parameter 'numba_threads' .*pool_size \\* "
                                           "numba_threads = 2 \\* 2 = 4 exceeds the 2 "
                                           "available cores"),
    ({"pool_size": 2, "max_in_flight": 1}, "^parameter 'max_in_flight' \\(1\\) must be at "
                                           "least pool_size \\(2\\)"),
    ({"tol": 0.0, "rel_tol": 0.0}, "^parameter 'tol' .*cannot both be 0"),
    ({"events_topic": " "}, "'events_topic' must not be empty"),
    ({"windows_s": 0.01}, "unknown parameter"),
    ({"fx": -1.0}, "'fx' = -1.0 is out of range"),
    ({"max_iterations": 0}, "'max_iterations' = 0 is out of range"),
    ({"t_ref": "end"}, "parameter 't_ref' must be one of"),
    ({"multistart": "yes"}, "'multistart' must be true or false"),
])
def test_bad_values_are_one_clear_line(values, match):
    with pytest.raises(ConfigError, match=match) as exc:
        config_from_values({**INTR, **values}, cores=2)
    assert "\n" not in str(exc.value)


def test_config_file_lists_every_parameter_and_is_valid():
    doc = yaml.safe_load((REPO / "config" / "rotation_estimator.yaml").read_text())
    values = doc[NODE_NAME]["ros__parameters"]
    assert set(values) == {p.name for p in PARAMETERS}
    cfg = config_from_values(values)
    assert cfg.camera.width == 240 and cfg.max_events == 20000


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
