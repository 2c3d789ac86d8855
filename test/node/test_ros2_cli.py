"""The ROS 2 ways in: ``ros2 run``, ``ros2 launch``, ``ros2 param describe`` and
``ros2 topic echo`` against the installed package, over real DDS on loopback.

``scripts/setup.sh`` installs the ROS 2 command line and launch into the venv from the
vendored upstream sources in ``../shared/vendor/ros2-jazzy`` (or finds them in a ROS 2
install). Each test starts the node the way a user does, replays a bundled recording
(``bags/sim_fast_dense.mcap``: DAVIS240C, the calibration of the shipped YAML) with
``cm-bnb replay`` and checks what the node publishes. Without ``ros2`` (no ROS install and
no ../shared) the tests skip with the reason.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("event_camera_msgs.msg")

from conftest import SHARED_REASON, have_shared  # noqa: E402
from ros_procs import GroupProc, Proc, ros_env  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
ROS2 = shutil.which("ros2", path=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
BAG = REPO / "bags" / "sim_fast_dense.mcap"
TWIST = "/rotation_estimator/angular_velocity"
# Fast settings on top of the installed YAML: a local solve on a capped window.
FAST = ["-p", "method:=gd", "-p", "max_events:=1500", "-p", "r_max:=8.0"]

if ROS2 is None:
    pytestmark = pytest.mark.skip(
        reason="no ros2 command: scripts/setup.sh installs it from ../shared/vendor/ros2-jazzy"
        + ("" if have_shared() else f" ({SHARED_REASON})"))
else:
    pytestmark = pytest.mark.timeout(240)


def _env(offset: int) -> dict:
    env = ros_env(offset)
    prefix = str(Path(sys.prefix))
    paths = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if prefix not in paths:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([prefix, *paths])
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


@pytest.fixture(autouse=True, scope="module")
def _stop_ros2_daemons():
    """``ros2 param`` / ``ros2 topic`` start a ros2cli daemon per ROS domain; stop those of
    this module's domains afterwards, so that no process outlives the tests."""
    yield
    for offset in (0, 11, 23, 29):
        subprocess.run([ROS2, "daemon", "stop"], env=_env(offset), capture_output=True,
                       timeout=60)


def _share_config() -> Path:
    """The YAML as installed into the ament prefix (share/cm_bnb_ros/config)."""
    out = subprocess.run([ROS2, "pkg", "prefix", "cm_bnb_ros"], env=_env(0), capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    cfg = Path(out.stdout.strip()) / "share" / "cm_bnb_ros" / "config" / "rotation_estimator.yaml"
    assert cfg.is_file(), f"{cfg} is not installed"
    return cfg


def _replay(env: dict, tmp: Path, *, remap: str | None = None) -> Proc:
    # at 0.05x: the bag's 0.25 s last 5 s, so that `ros2 topic echo`, started beside the
    # replay, is subscribed before the (real-time) node has published every window
    args = [str(BIN / "cm-bnb"), "replay", str(BAG), "--topics", "/event_camera/events",
            "--rate", "0.05", "--wait-subscribers", "1", "--wait-timeout", "60", "--quiet"]
    if remap:
        args += ["--remap", f"/event_camera/events:={remap}"]
    return Proc(args, env, tmp / "replay.log")


def _echo_once(env: dict, topic: str, timeout: float = 90.0) -> str:
    out = subprocess.run([ROS2, "topic", "echo", "--once", topic,
                          "geometry_msgs/msg/TwistStamped"],
                         env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def _angular(echo: str) -> list[float]:
    """x, y, z of ``twist.angular`` in ``ros2 topic echo``'s YAML."""
    import yaml

    doc = yaml.safe_load(echo.split("---")[0])
    ang = doc["twist"]["angular"]
    return [float(ang[k]) for k in "xyz"]


def _ros2_retry(env: dict, *args: str, tries: int = 20) -> subprocess.CompletedProcess:
    """``ros2 ARGS``, retried while the node is not discovered yet ("Node not found": the
    ros2cli daemon may see a node that just started a few seconds later)."""
    for _ in range(tries):
        out = subprocess.run([ROS2, *args], env=env, capture_output=True, text=True, timeout=60)
        if out.returncode == 0 or "Node not found" not in out.stderr:
            return out
        time.sleep(1.0)
    return out


def _wait_ready(node: Proc) -> None:
    node.wait_for("; estimates on", 120)


def test_ros2_run_with_the_installed_config_publishes_estimates(tmp_path):
    env = _env(11)
    cfg = _share_config()
    node = GroupProc([ROS2, "run", "cm_bnb_ros", "rotation_estimator", "--ros-args",
                      "--params-file", str(cfg), *FAST], env, tmp_path / "node.log")
    try:
        _wait_ready(node)
        # ros2 param describe shows the declared descriptor (description and range)
        desc = _ros2_retry(env, "param", "describe", "/rotation_estimator", "window_s", "method")
        assert desc.returncode == 0, desc.stdout + desc.stderr
        assert "Parameter name: window_s" in desc.stdout
        assert "Min value:" in desc.stdout or "Floating point range" in desc.stdout.replace(
            "\n", " "), desc.stdout
        assert "Parameter name: method" in desc.stdout and "Description:" in desc.stdout
        got = _ros2_retry(env, "param", "get", "/rotation_estimator", "method")
        assert "gd" in got.stdout, got.stdout + got.stderr
        replay = _replay(env, tmp_path)
        try:
            w = _angular(_echo_once(env, TWIST))
        finally:
            replay.stop(30)
        # sim_fast_dense turns at up to 300 deg/s: a real estimate, not zeros
        assert any(abs(v) > 0.05 for v in w), w
        assert all(abs(v) <= 8.0 + 1e-9 for v in w), w
    finally:
        rc = node.stop(30)
    assert rc == 0, node.text()
    assert "estimates published" in node.text()


@pytest.mark.parametrize("override", ["defaults", "overridden", "file"])
def test_ros2_launch_starts_the_node_and_stops_it_cleanly(tmp_path, override):
    """The shipped launch file with its defaults; with a params file of our own and another
    events topic as launch arguments; and with a params file whose events_topic holds
    because no launch argument overrides it."""
    env = _env({"defaults": 29, "overridden": 23, "file": 27}[override])
    args = [ROS2, "launch", "cm_bnb_ros", "rotation_estimator.launch.py"]
    topic = "/event_camera/events"
    if override != "defaults":
        topic = "/cam_left/events" if override == "overridden" else "/from_file/events"
        cfg = tmp_path / "fast.yaml"
        text = _share_config().read_text()
        edits = [("method", "gd"), ("max_events", "1500"), ("r_max", "8.0")]
        if override == "file":
            edits.append(("events_topic", f'"{topic}"'))
        for key, value in edits:  # replaced where the file sets it, else added at its end
            lines = [ln if not ln.strip().startswith(f"{key}:") else
                     f"    {key}: {value}" for ln in text.splitlines()]
            if not any(ln.strip().startswith(f"{key}:") for ln in lines):
                lines.append(f"    {key}: {value}")  # the file ends in ros__parameters
            text = "\n".join(lines) + "\n"
        assert f"events_topic: \"{topic}\"" in text or override == "overridden"
        cfg.write_text(text)
        args += [f"params_file:={cfg}"]
        if override == "overridden":
            args += [f"events_topic:={topic}"]
    launch = GroupProc(args, env, tmp_path / "launch.log")
    try:
        launch.wait_for("; estimates on", 150)
        assert f"events on {topic}" in launch.text(), launch.text()
        if override != "defaults":
            assert "method gd" in launch.text(), launch.text()
        replay = _replay(env, tmp_path, remap=None if topic == "/event_camera/events" else topic)
        try:
            w = _angular(_echo_once(env, TWIST, timeout=150))
        finally:
            replay.stop(30)
        assert any(abs(v) > 0.05 for v in w), w
    finally:
        # ros2 launch forwards SIGINT to the node; the node finishes its windows and exits 0
        # before launch's escalation (SIGTERM after sigterm_timeout) would kill it.
        t0 = time.monotonic()
        rc = launch.stop(60, sig=signal.SIGINT)
        took = time.monotonic() - t0
    text = launch.text()
    assert rc == 0, text
    assert "process has finished cleanly" in text, text
    assert "sending signal 'SIGTERM'" not in text, text
    assert took < 30, f"launch took {took:.1f} s to stop"
