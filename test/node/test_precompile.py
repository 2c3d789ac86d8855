"""``python -m cm_bnb_ros.node.precompile``: the node's parameters read from ROS 2 parameters
files (the node's own section and the wildcards, later ones winning, the node's parameters
only), every bad file or parameter one line naming it (exit 2), and the warm-ups run
without rclpy."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.node.precompile import main, parameters_from_yaml

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "config" / "rotation_estimator.yaml"


def test_the_shipped_file_gives_the_node_its_parameters():
    values = parameters_from_yaml(SHIPPED)
    assert values["method"] == "gd" and values["width"] == 240 and len(values["distortion"]) == 5


def test_wildcards_and_namespaces_apply_in_file_order(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    method: rw\n    r_max: 3.0\n    use_sim_time: false\n"
                 "other_node:\n  ros__parameters:\n    method: bnb\n"
                 "/robot/rotation_estimator:\n  ros__parameters:\n    method: gd\n"
                 "cam:\n  rotation_estimator:\n    ros__parameters:\n      max_events: 100\n"
                 "      no_such_parameter: 1\n")
    # only the node's parameters: other keys are the node's to report when it starts
    assert parameters_from_yaml(f) == {"method": "gd", "r_max": 3.0, "max_events": 100}
    assert parameters_from_yaml(f, "other_node") == {"method": "bnb", "r_max": 3.0}


@pytest.mark.parametrize("text, why", [
    (None, "cannot read it"),
    ("a: [1, 2\n", "not YAML"),
    ("other_node:\n  ros__parameters:\n    method: gd\n", "no ros__parameters for the node"),
    ("rotation_estimator:\n  ros__parameters: [1, 2]\n", "ros__parameters must be a mapping"),
])
def test_a_bad_file_is_named(tmp_path, text, why):
    f = tmp_path / "p.yaml"
    if text is not None:
        f.write_text(text)
    with pytest.raises(ConfigError) as e:
        parameters_from_yaml(f)
    assert str(f) in str(e.value) and why in str(e.value), e.value


@pytest.mark.parametrize("body, name", [
    ("    method: newton\n", "'method'"),
    ("    max_events: many\n", "'max_events'"),
])
def test_a_bad_parameter_exits_2_with_one_line(tmp_path, capsys, body, name):
    f = tmp_path / "p.yaml"
    f.write_text(SHIPPED.read_text().rstrip("\n") + "\n" + body)
    assert main(["--params-file", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("precompile: ") and name in err, err


def test_a_missing_file_exits_2(tmp_path, capsys):
    assert main(["--params-file", str(tmp_path / "none.yaml")]) == 2
    assert "none.yaml: cannot read it" in capsys.readouterr().err


BLOCK_RCLPY = """
import runpy, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "rclpy" or name.startswith("rclpy."):
            raise ImportError("blocked for the test: " + name)
sys.meta_path.insert(0, Block())
sys.argv = ["precompile", "--params-file", sys.argv[1]]
runpy.run_module("cm_bnb_ros.node.precompile", run_name="__main__")
"""


@pytest.mark.timeout(600)
def test_it_runs_the_node_warm_ups_without_rclpy():
    """The shipped file's warm-ups, rclpy unimportable; a second run compiles nothing (the
    first left every kernel it needs in the cache)."""
    # NUMBA_CACHE_DIR would win: this process's cm_bnb_ros._numba has set it to its own
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.setdefault("CM_BNB_NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", BLOCK_RCLPY, str(SHIPPED)], capture_output=True,
                             text=True, timeout=540, env=env, cwd=REPO)
        assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("precompile: 0 kernel(s) compiled"), out.stdout
    assert env["CM_BNB_NUMBA_CACHE_DIR"] in out.stdout and str(SHIPPED) in out.stdout
