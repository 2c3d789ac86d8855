"""Where the node's parameters come from, checked (cm_bnb_ros.node.params): a key of its own
params-file section (or a ``-p`` name) that it does not declare is a mistake naming the
nearest parameter, a file without a section for it lists the names it has, keys of
wildcard sections are notes; then the node itself over DDS: exit status 2 for a mistake,
a warning with ``strict_parameters: false``, /diagnostics WARN while the events topic
carries another type.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cm_bnb_ros.node.params import (NODE_NAME, PARAMETERS, check_parameter_sources,
                                    nearest_parameter, ros_arg_sources)

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
FQN = f"/{NODE_NAME}"
SHIPPED = REPO / "config" / "rotation_estimator.yaml"


def _yaml(tmp: Path, tree: dict, name: str = "p.yaml") -> str:
    p = tmp / name
    p.write_text(yaml.safe_dump(tree, sort_keys=False))
    return str(p)


def test_nearest_parameter():
    assert nearest_parameter("windw_s") == "window_s"
    assert nearest_parameter("dead_line") == "deadline_s"
    assert nearest_parameter("strict_parameter") == "strict_parameters"
    assert "strict_parameters" in {p.name for p in PARAMETERS}


def test_ros_arg_sources_reads_only_the_ros_args():
    args = ["rotation_estimator", "--params-file", "not_ros.yaml", "--ros-args", "--params-file",
            "a.yaml", "-p", "window_s:=0.02", "--param", "fx:=3", "-r", "__node:=x", "--",
            "-p", "nope:=1", "--ros-args", "--params-file", "b.yaml"]
    assert ros_arg_sources(args) == (["a.yaml", "b.yaml"], ["window_s", "fx"])
    assert ros_arg_sources([]) == ([], [])


def test_the_shipped_file_is_clean():
    assert check_parameter_sources([str(SHIPPED)], [], FQN) == ([], [])


def test_own_section_keys_are_mistakes_wildcard_keys_notes(tmp_path):
    f = _yaml(tmp_path, {
        NODE_NAME: {"ros__parameters": {"windw_s": 0.01, "fx": 1.0, "qos": {"depht": 3}}},
        "/**": {"ros__parameters": {"use_sim_time": False, "shared_thing": 1}},
        "other_node": {"ros__parameters": {"whatever": 1}}})
    mistakes, notes = check_parameter_sources([f], ["deadline", "method"], FQN)
    assert mistakes == [
        f"params file {f}, section {NODE_NAME}: 'windw_s' is not a parameter of {NODE_NAME} "
        "(the nearest is 'window_s')",
        f"params file {f}, section {NODE_NAME}: 'qos.depht' is not a parameter of {NODE_NAME} "
        f"(the nearest is '{nearest_parameter('qos.depht')}')",
        f"-p deadline:=...: 'deadline' is not a parameter of {NODE_NAME} (the nearest is "
        "'deadline_s')"]
    assert notes == [f"params file {f}, section /**: 'shared_thing' is not a parameter of "
                     f"{NODE_NAME} (the nearest is '{nearest_parameter('shared_thing')}') "
                     "(ignored)"]


def test_a_file_without_a_section_for_the_node_lists_its_names(tmp_path):
    f = _yaml(tmp_path, {"rotaton_estimator": {"ros__parameters": {"fx": 1.0}},
                         "ns": {"cam": {"ros__parameters": {"a": 1}}}})
    mistakes, notes = check_parameter_sources([f], [], FQN)
    assert mistakes == [f"params file {f} has no section for this node ({FQN}); its node "
                        "names: rotaton_estimator, ns/cam: correct the name at the top of its "
                        "section (or add a /** section)"] and notes == []
    # a namespaced node finds its nested section; a wildcard section is a section too
    g = _yaml(tmp_path, {"ns": {NODE_NAME: {"ros__parameters": {"fx": 1.0}}}}, "g.yaml")
    assert check_parameter_sources([g], [], f"/ns/{NODE_NAME}") == ([], [])
    assert check_parameter_sources([g], [], FQN)[0]  # not this node's
    w = _yaml(tmp_path, {"/ns/*": {"ros__parameters": {"fx": 1.0}}}, "w.yaml")
    assert check_parameter_sources([w], [], f"/ns/{NODE_NAME}") == ([], [])
    assert check_parameter_sources([w], [], FQN)[0]  # /ns/* does not match /rotation_estimator


# ------------------------------------------------------------------ the node, over DDS
@pytest.fixture(scope="module")
def ros_env():
    pytest.importorskip("rclpy")
    from ros_procs import ros_env as make

    return make(domain_offset=53)


def _shipped_with(tmp: Path, own: dict, wild: dict | None = None, name: str = NODE_NAME) -> Path:
    tree = yaml.safe_load(SHIPPED.read_text())
    section = tree.pop(NODE_NAME)["ros__parameters"]
    section.update(own)
    tree[name] = {"ros__parameters": section}
    if wild:
        tree["/**"] = {"ros__parameters": wild}
    p = tmp / "params.yaml"
    p.write_text(yaml.safe_dump(tree))
    return p


def _run_node(env, pf: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args",
                           "--params-file", str(pf)], env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_a_misspelt_key_stops_the_node_naming_the_nearest(tmp_path, ros_env):
    r = _run_node(ros_env, _shipped_with(tmp_path, {"windw_s": 0.02}))
    assert r.returncode == 2, r.stdout + r.stderr
    out = r.stdout + r.stderr
    assert "'windw_s' is not a parameter of rotation_estimator (the nearest is 'window_s')" in out
    assert "strict_parameters: false makes this a warning" in out


def test_a_misspelt_node_name_stops_the_node_listing_the_names(tmp_path, ros_env):
    r = _run_node(ros_env, _shipped_with(tmp_path, {}, name="rotaton_estimator"))
    assert r.returncode == 2, r.stdout + r.stderr
    out = r.stdout + r.stderr
    assert "has no section for this node (/rotation_estimator); its node names: " \
           "rotaton_estimator" in out
    assert "no calibration" not in out


@pytest.mark.timeout(240)
def test_not_strict_warns_and_wildcard_keys_warn_and_a_wrong_type_is_a_warn_status(
        tmp_path, ros_env):
    """``strict_parameters: false``: the misspelt key is a warning and the node runs; a
    ``/**`` key is a warning; events_topic carrying another type (a String publisher):
    /diagnostics is WARN, saying so, until events arrive there (a replay remapped onto it)."""
    from bag_factory import make_bag
    from ros_procs import Proc

    pf = _shipped_with(tmp_path, {"windw_s": 0.02, "strict_parameters": False,
                                  "events_topic": "/not_events", "diagnostics_period_s": 0.2},
                       wild={"shared_knob": 1})
    bag = make_bag(tmp_path / "bag")
    node = Proc([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args", "--params-file",
                 str(pf)], ros_env, tmp_path / "node.log")
    listener = None
    try:
        node.wait_for("ready:", 120)
        listener = Proc([PY, "-c", _WRONG_TYPE_AND_LISTEN], ros_env, tmp_path / "listener.log")
        listener.wait_for("WARN_SEEN", 90)
        r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag.path), "--topics",
                            "/events", "--remap", "/events:=/not_events"], env=ros_env,
                           cwd=REPO, capture_output=True, text=True, timeout=90)
        assert r.returncode == 0, r.stderr
        assert listener.p.wait(60) == 0, listener.text()
        assert node.stop(60) == 0, node.text()
    finally:
        node.kill()
        if listener is not None:
            listener.kill()
    log = node.text()
    assert "'windw_s' is not a parameter of rotation_estimator (the nearest is 'window_s')" in log
    assert "section /**: 'shared_knob' is not a parameter" in log and "(ignored)" in log
    lines = listener.text().strip().splitlines()
    level, message = lines[0].split(" ", 2)[1:]
    assert level == "1", lines  # WARN
    assert "no events: the publishers of /not_events have type std_msgs/msg/String, not " \
           "event_camera_msgs/msg/EventPacket" in message, message
    assert lines[-1].startswith("CLEARED "), lines  # events arrived: no longer said


#: Publishes std_msgs/String on /not_events; prints ``WARN_SEEN level message`` of the
#: node's first /diagnostics status that mentions /not_events, then ``CLEARED level`` of
#: the first one with events received that no longer does (within 60 s each).
_WRONG_TYPE_AND_LISTEN = """
import time, rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String
rclpy.init()
n = rclpy.create_node("wrong_type_driver")
pub = n.create_publisher(String, "/not_events", 10)
seen, cleared = [], []
def level(st):
    return int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level)
def on_diag(msg):
    for st in msg.status:
        values = {kv.key: kv.value for kv in st.values}
        if "/not_events" in st.message and not seen:
            seen.append(st)
            print("WARN_SEEN", level(st), st.message, flush=True)
        elif seen and "/not_events" not in st.message and int(values.get("events_received", 0)):
            cleared.append(st)
n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
for phase in (seen, cleared):
    end = time.monotonic() + 60
    while not phase and time.monotonic() < end:
        pub.publish(String(data="x"))
        rclpy.spin_once(n, timeout_sec=0.1)
if cleared:
    print("CLEARED", level(cleared[0]), flush=True)
raise SystemExit(0 if cleared else 1)
"""
