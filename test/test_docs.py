"""The documentation: README.md is a short manual whose every recipe a test runs exactly as
written, docs/benchmarks.md is the index that bench/write_benchmarks_doc.py writes from
bench/results/, and the docs' relative links resolve.

The README's recipes are the ``bash`` blocks; each of their commands must be one of the
recipes below, and each recipe below must be in the README verbatim:

* the Quick start's two commands: ``test/tools/test_estimate_certificate.py::
  test_readme_main_job_runs_the_certified_solver`` checks the first (and the main job it
  runs), ``.ci/run`` runs the second;
* the certified demo (``cm-bnb solve`` of the bundled 400-event window), run here;
* the node's bag-replay recipe (node, ``cm-bnb record``, ``cm-bnb replay``, ``cm-bnb
  evaluate``) and its live-driver recipe (``ros2 run``, a stand-in driver publishing a
  bundled bag's events and a CameraInfo), run here over DDS on loopback in a sandbox
  folder that holds links to the checkout's ``.venv``, ``config`` and ``bags`` and the
  ``out`` folder the main job creates;
* the workspace recipe (``colcon build``, ``ros2 run`` and ``ros2 launch`` from the install
  space): test/test_workspace.py runs it (its ``WORKSPACE_RECIPES``).

Command synopses (``text`` blocks starting with ``cm-bnb COMMAND``) may name only options
that the command's ``--help`` lists.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO_ROOT
from test_workspace import WORKSPACE_RECIPES

README = REPO_ROOT / "README.md"
MAX_README_LINES = 250
#: The pages whose relative links must resolve.
PAGES = ["README.md", "docs/design.md", "docs/node.md", "docs/cluster.md", "config/README.md"]

QUICK_START = ("bash scripts/setup.sh && bash scripts/main_job.sh", "bash scripts/run_tests.sh")
DEMO = (".venv/bin/cm-bnb solve bags/synthetic_window_128x96.txt --fx 100 --fy 100 --cx 63.5 "
        "--cy 47.5 --width 128 --height 96 --rmax 6 --t-ref middle --max-iterations 5000")
LIVE = ("ros2 run cm_bnb_ros rotation_estimator --ros-args --params-file "
        "config/rotation_estimator.yaml -p camera_info_topic:=/event_camera/camera_info")
NODE = ".venv/bin/rotation_estimator --ros-args --params-file config/rotation_estimator.yaml"
RECORD = (".venv/bin/cm-bnb record out/node.mcap --topics /rotation_estimator/angular_velocity "
          "/rotation_estimator/certificate /diagnostics")
REPLAY = ".venv/bin/cm-bnb replay bags/sim_slow_dense.mcap"
EVALUATE = ".venv/bin/cm-bnb evaluate out/node.mcap --ground-truth bags/sim_slow_dense.mcap"
CERTIFY = (".venv/bin/cm-bnb certify bags/sim_slow_dense.mcap --rmax 6 --windows 10-11 "
           "--max-events 400 --max-iterations 300 --workers 2 --checkpoint out/ck "
           "--out out/cert.jsonl")
RECIPES = {*QUICK_START, DEMO, CERTIFY, LIVE, NODE, RECORD, REPLAY, EVALUATE, *WORKSPACE_RECIPES}
#: Complete 10 ms windows of bags/sim_slow_dense.mcap (the last, partial one is not solved).
SLOW_DENSE_WINDOWS = 99
#: Event packets of bags/sim_slow_dense.mcap: the plain replay delivers every one.
SLOW_DENSE_PACKETS = 250


def _blocks(text: str, lang: str) -> list[list[str]]:
    """The lines of every fenced block of ``lang``."""
    return [m.group(1).splitlines() for m in
            re.finditer(rf"^```{lang}\n(.*?)^```$", text, flags=re.S | re.M)]


def _commands(lines: list[str]) -> list[str]:
    """A block's commands: continuation lines (a trailing backslash) joined with one space."""
    out: list[str] = []
    cur = ""
    for line in lines:
        part = line.strip() if cur else line.rstrip()
        if part.endswith("\\"):
            cur += part[:-1].rstrip() + " "
            continue
        if cur or part:
            out.append(cur + part)
        cur = ""
    return out


def test_readme_is_a_short_manual():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_README_LINES
    assert "../shared" not in text
    assert not re.search(r"issue\s*#?\d", text, flags=re.I), "no issue numbers in the README"
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "no dates in the README"
    assert "Liu, Parra & Chin" in text and "CVPR 2020" in text


def test_readme_recipes_are_the_tested_ones():
    commands = [c for block in _blocks(README.read_text(), "bash") for c in _commands(block)]
    assert set(commands) <= RECIPES, f"untested recipes: {set(commands) - RECIPES}"
    assert RECIPES <= set(commands), f"recipes missing from the README: {RECIPES - set(commands)}"


def test_readme_synopses_name_real_options():
    from cm_bnb_ros.tools.cli import run_captured

    synopses: dict[str, str] = {}
    for block in _blocks(README.read_text(), "text"):
        cmd = None
        for line in block:
            if line.startswith("cm-bnb "):
                cmd = line.split()[1]
                synopses[cmd] = synopses.get(cmd, "") + " " + line
            elif cmd and line.startswith(" "):
                synopses[cmd] += " " + line
    assert {"solve", "simulate", "convert", "estimate", "evaluate", "render"} <= set(synopses)
    for cmd, synopsis in synopses.items():
        rc, help_text, err = run_captured([cmd, "--help"])
        assert rc == 0, err
        for opt in set(re.findall(r"--[a-z][a-z-]*", synopsis)):
            assert re.search(rf"{re.escape(opt)}(?![\w-])", help_text), f"cm-bnb {cmd}: no {opt}"


def test_docs_links_resolve():
    for page in PAGES:
        path = REPO_ROOT / page
        text = path.read_text()
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+://", target):
                assert page != "README.md", f"README links outside the repository: {target}"
                continue
            dest = (path.parent / target.split("#", 1)[0]).resolve()
            assert dest.is_relative_to(REPO_ROOT), f"{page}: {target} is outside the repository"
            assert dest.exists(), f"{page}: {target} does not exist"
    text = README.read_text()
    for ref in re.findall(r"`((?:bags|scripts|config|docs|bench|cm_bnb_ros|test|launch|\.ci)/[^`*\s]*)`",
                          text):
        assert (REPO_ROOT / ref).exists(), f"README names {ref}, which does not exist"


def test_benchmarks_doc_is_up_to_date(tmp_path):
    out = tmp_path / "benchmarks.md"
    r = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "write_benchmarks_doc.py"),
                        "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    for results in sorted((REPO_ROOT / "bench" / "results").glob("*.md")):
        assert f"](../bench/results/{results.name})" in text
    assert text == (REPO_ROOT / "docs" / "benchmarks.md").read_text(), (
        "docs/benchmarks.md is out of date: run `python3 bench/write_benchmarks_doc.py`")


def test_readme_certified_demo_is_certified():
    """The demo, exactly as the README gives it (a box budget: the same on any machine)."""
    if not (REPO_ROOT / ".venv" / "bin" / "cm-bnb").exists():
        pytest.skip("no .venv/bin/cm-bnb (scripts/setup.sh makes it)")
    r = subprocess.run(shlex.split(DEMO), cwd=REPO_ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert any(re.match(r"status\s+optimal: ", x) for x in lines), r.stdout
    bound = next(x for x in lines if x.startswith("bound"))
    assert bound.endswith("certified)") and "relative 1 %" in bound, bound


def test_readme_certify_recipe(tmp_path):
    """The long-search recipe as written (two windows, two local workers, checkpoints), then
    the same with ``--resume`` as the README says: nothing is searched again."""
    if not (REPO_ROOT / ".venv" / "bin" / "cm-bnb").exists():
        pytest.skip("no .venv/bin/cm-bnb (scripts/setup.sh makes it)")
    box = _sandbox(tmp_path)
    r = subprocess.run(shlex.split(CERTIFY), cwd=box, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(x) for x in (box / "out" / "cert.jsonl").read_text().splitlines()]
    assert [x["index"] for x in recs] == [10, 11]
    assert all(x["certified_radius"] is not None and x["iterations"] <= 300 for x in recs)
    assert sorted(p.name for p in (box / "out" / "ck").iterdir()) == [
        "window-000010.npz", "window-000011.npz"]
    assert "certify    bags/sim_slow_dense.mcap: 2 of 2 chosen window(s) finished" in r.stdout
    again = subprocess.run(shlex.split(CERTIFY) + ["--resume"], cwd=box, capture_output=True,
                           text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert [json.loads(x) for x in (box / "out" / "cert.jsonl").read_text().splitlines()] == recs


# ------------------------------------------------------------------ the node's recipes
def _sandbox(tmp: Path) -> Path:
    """A folder laid out as the checkout is for the README's commands: links to its .venv,
    config and bags, and an empty out/ (the main job's output folder)."""
    for name in (".venv", "config", "bags"):
        (tmp / name).symlink_to(REPO_ROOT / name, target_is_directory=True)
    (tmp / "out").mkdir()
    return tmp


_CAMERA_INFO_DRIVER = """
import json, sys
import rclpy
from sensor_msgs.msg import CameraInfo
c = json.loads(sys.argv[1])
rclpy.init()
node = rclpy.create_node("stand_in_driver")
pub = node.create_publisher(CameraInfo, "/event_camera/camera_info", 10)
msg = CameraInfo(width=c["width"], height=c["height"], distortion_model="plumb_bob",
                 d=[float(v) for v in c["distortion"]],
                 k=[c["fx"], 0.0, c["cx"], 0.0, c["fy"], c["cy"], 0.0, 0.0, 1.0])
msg.header.frame_id = "camera_optical_frame"
node.create_timer(0.1, lambda: pub.publish(msg))
rclpy.spin(node)
"""


def _node_env(offset: int) -> dict:
    from ros_procs import ros_env

    env = ros_env(offset)
    venv = REPO_ROOT / ".venv"
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(venv), *prefixes])
    return env


def _needs_the_node() -> None:
    if not (REPO_ROOT / ".venv" / "bin" / "rotation_estimator").exists():
        pytest.skip("no .venv/bin/rotation_estimator (scripts/setup.sh makes it)")
    for mod in ("rclpy", "event_camera_msgs.msg"):
        if importlib.util.find_spec(mod.split(".")[0]) is None:
            pytest.skip(f"no {mod}")


def _run_node_recipe(node_cmd: str, box: Path, env: dict, driver: list[str] | None = None,
                     replay: str = REPLAY) -> str:
    """Run ``node_cmd`` and the README's record recipe, then ``replay`` (the README's) once
    the node and the recorder are ready, as a user does; Ctrl-C the node and then the
    recorder, check what the README's evaluate recipe says of the recording, and return
    the node's output. ``driver``: a stand-in driver's command, run beside the node."""
    from ros_procs import GroupProc  # each recipe command in its own process group

    node = GroupProc(shlex.split(node_cmd), env, box / "node.log", cwd=box)
    rec = GroupProc(shlex.split(RECORD), env, box / "record.log", cwd=box)
    drv = GroupProc(driver, env, box / "driver.log", cwd=box) if driver else None
    try:
        node.wait_for("ready:", 180)
        for topic in RECORD.split("--topics", 1)[1].split():
            rec.wait_for(f"subscribed to {topic}", 60)
        r = subprocess.run(shlex.split(replay), cwd=box, env=env, capture_output=True, text=True,
                           timeout=180)
        assert r.returncode == 0, r.stdout + r.stderr
        time.sleep(1.0)  # the last windows' deadlines and certificates
        assert node.stop(60) == 0, node.text()  # Ctrl-C
        time.sleep(1.0)
        assert rec.stop(60) == 0, rec.text()
    finally:
        for p in (node, rec, drv):
            if p is not None:
                p.kill()
    ev = subprocess.run(shlex.split(EVALUATE), cwd=box, env=env, capture_output=True, text=True,
                        timeout=180)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    lines = ev.stdout.splitlines()
    head = next(i for i, x in enumerate(lines) if x.startswith("Method"))
    row = lines[head + 2].split()
    n, avg_eps = int(row[1]), float(row[2])
    # every complete window is published on a quiet machine; allow for a busy one
    assert SLOW_DENSE_WINDOWS // 2 <= n <= SLOW_DENSE_WINDOWS, ev.stdout
    assert avg_eps < 30.0, ev.stdout  # deg/s; ~11 on this bag
    packets = re.findall(r"; (\d+) packets \(", node.text())
    assert packets == [str(SLOW_DENSE_PACKETS)], node.text()  # every packet received
    return node.text()


@pytest.mark.timeout(420)
def test_readme_bag_replay_recipe(tmp_path):
    _needs_the_node()
    text = _run_node_recipe(NODE, _sandbox(tmp_path), _node_env(37))
    assert "events on /event_camera/events" in text


@pytest.mark.timeout(420)
def test_readme_live_driver_recipe(tmp_path):
    """``ros2 run`` exactly as the README gives it, where a ``ros2`` command is installed
    (a ROS 2 install, or the venv: scripts/setup.sh installs it from the vendored sources),
    with a stand-in driver: a CameraInfo publisher at 10 Hz, and the bag's events replayed
    a second after the node is ready (a driver streams before the node starts; without the
    delay the first windows come before the calibration and are dropped)."""
    import yaml

    _needs_the_node()
    env = _node_env(41)
    if shutil.which("ros2", path=env["PATH"]) is None:
        pytest.skip("no ros2 command (scripts/setup.sh installs it where the vendored sources are)")
    box = _sandbox(tmp_path)
    cfg = yaml.safe_load((REPO_ROOT / "config" / "rotation_estimator.yaml").read_text())
    cal = {k: cfg["rotation_estimator"]["ros__parameters"][k]
           for k in ("fx", "fy", "cx", "cy", "width", "height", "distortion")}
    driver = [sys.executable, "-c", _CAMERA_INFO_DRIVER, json.dumps(cal)]
    text = _run_node_recipe(LIVE, box, env, driver, replay=REPLAY + " --start-delay 1")
    assert "calibration from /event_camera/camera_info" in text, text
