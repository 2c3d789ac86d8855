"""The ROS 2 workspace way in: the README's workspace recipe, run as written.

A ROS 2 user clones a package into a workspace's ``src/`` and runs ``colcon build``. The
README's recipe (:data:`WORKSPACE_RECIPES`, which test/test_docs.py requires there
verbatim) does that from the checkout's root in a shell whose ``~`` is a temporary
folder: the venv activated as the ament prefix (a ROS 2 install's ``setup.bash`` plays that
part on a robot), a workspace ``~/ros2_ws`` whose ``src/cm_bnb_ros`` links to the checkout,
``colcon build``, its ``install/setup.bash`` sourced, and then ``ros2 run`` with the
installed YAML, or ``ros2 launch`` (the block's last two lines are the two ways to start
the node: each run here is the block with one of them).

``colcon build`` has no flags: a plain build copies the package into
``install/cm_bnb_ros/lib/python3.11/site-packages`` (``--symlink-install`` would link it
to ``src/``), so these tests show the install space works on its own (its data files, the
packaged ``.msg`` definitions, the console scripts in ``lib/cm_bnb_ros``), without the
checkout on ``sys.path``. The event message packages are not in the workspace: they are
generated from their ``.msg`` files and built against the pip wheels with a CMake fix-up
(scripts/build_msgs.sh), not from a source package colcon could crawl; the venv (or a ROS 2
install's binary packages) provides them as the workspace's underlay.

Each node run replays the bundled ``bags/sim_slow_dense.mcap`` (the README's replay
recipe) over real DDS on loopback (a private ROS domain, localhost discovery), records the
estimates and scores them. Before it, the node's kernels are compiled from the checkout
(``python -m cm_bnb_ros.node.precompile``, as scripts/setup.sh does) into the tests' numba
cache: the installed copy, at another path, must find them there (its log says "kernels
from the cache"), as the node's first start after setup does.

Without colcon or ros2 in the venv (scripts/setup.sh installs both) the tests skip, saying so.
"""

from __future__ import annotations

import importlib.util
import subprocess
import time
from pathlib import Path

import pytest

from conftest import REPO_ROOT

VENV_BIN = REPO_ROOT / ".venv" / "bin"
#: The README's workspace recipe, line by line (run from the checkout's root).
ACTIVATE = 'source .venv/bin/activate && export AMENT_PREFIX_PATH="$VIRTUAL_ENV"'
MAKE_WS = 'mkdir -p ~/ros2_ws/src && ln -sfn "$PWD" ~/ros2_ws/src/cm_bnb_ros'
BUILD = "cd ~/ros2_ws && colcon build && source install/setup.bash"
RUN = ("ros2 run cm_bnb_ros rotation_estimator --ros-args --params-file "
       "install/cm_bnb_ros/share/cm_bnb_ros/config/rotation_estimator.yaml")
LAUNCH = "ros2 launch cm_bnb_ros rotation_estimator.launch.py"
WORKSPACE_RECIPES = (ACTIVATE, MAKE_WS, BUILD, RUN, LAUNCH)
#: The lines before the node's (the shell the node starts in).
PREFIX = (ACTIVATE, MAKE_WS, BUILD)

BAG = "bags/sim_slow_dense.mcap"
REPLAY = f".venv/bin/cm-bnb replay {BAG}"  # the README's replay recipe (it waits for the node)
TWIST = "/rotation_estimator/angular_velocity"
#: Complete 10 ms windows of the bag (the last, partial one is not solved).
SLOW_DENSE_WINDOWS = 99


def _needs_the_tools() -> None:
    for tool in ("colcon", "ros2"):
        if not (VENV_BIN / tool).exists():
            pytest.skip(f"no .venv/bin/{tool} (scripts/setup.sh installs it)")
    for mod in ("rclpy", "event_camera_msgs"):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f"no {mod} (scripts/setup.sh installs it)")


@pytest.fixture(scope="module")
def home(tmp_path_factory) -> Path:
    """The shell's ``~``: the workspace is built there (shared by this module's tests)."""
    return tmp_path_factory.mktemp("home")


def _env(home: Path, offset: int) -> dict:
    from ros_procs import ros_env

    env = ros_env(offset)
    env["HOME"] = str(home)
    for var in ("VIRTUAL_ENV", "PYTHONPATH", "COLCON_PREFIX_PATH"):  # a clean user shell
        env.pop(var, None)
    return env


def _script(*lines: str) -> list[str]:
    """Bash running ``lines`` in one shell, stopping at the first that fails."""
    return ["bash", "-c", "set -e\n" + "\n".join(lines)]


def _shell(home: Path, *lines: str, timeout: float = 300) -> str:
    out = subprocess.run(_script(*lines), cwd=REPO_ROOT, env=_env(home, 0), capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


@pytest.mark.timeout(300)
def test_colcon_build_installs_a_package_that_runs_on_its_own(home):
    _needs_the_tools()
    out = _shell(home, *PREFIX, "echo '--- checks'", "ros2 pkg prefix cm_bnb_ros",
                 "ros2 pkg executables cm_bnb_ros",
                 'python -c "import cm_bnb_ros.io.msgs as m; print(m.__file__)"',
                 "python -m cm_bnb_ros.tools.cli --help | head -n 1")
    assert "Finished <<< cm_bnb_ros" in out, out
    got = out.split("--- checks\n", 1)[1].splitlines()
    install = home / "ros2_ws" / "install" / "cm_bnb_ros"
    assert got[0] == str(install), got
    assert got[1:3] == ["cm_bnb_ros cm-bnb", "cm_bnb_ros rotation_estimator"], got
    # the installed copy is what imports, not the checkout (the venv's editable install)
    msgs = Path(got[3]).parent
    assert msgs.is_relative_to(install / "lib"), got
    assert sorted(p.name for p in (msgs / "event_camera_msgs" / "msg").glob("*.msg")), msgs
    assert got[4].startswith("usage: cm-bnb"), got
    share = install / "share" / "cm_bnb_ros"
    for f in ("package.xml", "config/rotation_estimator.yaml", "launch/rotation_estimator.launch.py"):
        assert (share / f).is_file() and not (share / f).is_symlink(), f
    assert (install / "lib" / "cm_bnb_ros" / "rotation_estimator").is_file()
    assert (home / "ros2_ws" / "src" / "cm_bnb_ros").resolve() == REPO_ROOT


def _evaluate(recording: Path, env: dict) -> tuple[int, float]:
    """Windows and AVG(eps) (deg/s) of ``cm-bnb evaluate`` of the node's recording."""
    ev = subprocess.run([str(VENV_BIN / "cm-bnb"), "evaluate", str(recording), "--ground-truth",
                         BAG], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=180)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    lines = ev.stdout.splitlines()
    head = next(i for i, x in enumerate(lines) if x.startswith("Method"))
    row = lines[head + 2].split()
    return int(row[1]), float(row[2])


@pytest.mark.timeout(420)
@pytest.mark.parametrize("start", ["run", "launch"])
def test_the_installed_node_estimates_a_replayed_bag(home, tmp_path, start):
    """The recipe with ``ros2 run`` (the installed YAML) or ``ros2 launch`` (its default,
    the same file); the README's replay from the checkout; the estimates recorded."""
    from ros_procs import GroupProc, Proc

    _needs_the_tools()
    env = _env(home, {"run": 53, "launch": 59}[start])
    pre = subprocess.run([str(VENV_BIN / "python"), "-m", "cm_bnb_ros.node.precompile",
                          "--params-file", "config/rotation_estimator.yaml"], cwd=REPO_ROOT,
                         env=env, capture_output=True, text=True, timeout=300)
    assert pre.returncode == 0, pre.stdout + pre.stderr
    node = GroupProc(_script(*PREFIX, RUN if start == "run" else LAUNCH), env, tmp_path / "node.log")
    rec = Proc([str(VENV_BIN / "cm-bnb"), "record", str(tmp_path / "node.mcap"), "--topics", TWIST],
               env, tmp_path / "record.log")
    try:
        node.wait_for("ready: ", 240)
        rec.wait_for(f"subscribed to {TWIST}", 60)
        r = subprocess.run(REPLAY.split(), cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                           timeout=180)
        assert r.returncode == 0, r.stdout + r.stderr
        time.sleep(1.0)  # the last windows' deadlines
        assert node.stop(60) == 0, node.text()  # Ctrl-C in the node's shell
        time.sleep(1.0)
        assert rec.stop(60) == 0, rec.text()
    finally:
        node.kill()
        rec.kill()
    text = node.text()
    assert "Finished <<< cm_bnb_ros" in text, text  # colcon built it, in this shell
    # the checkout's precompile serves the installed copy (the cache is keyed by module)
    ready = next(x for x in text.splitlines() if "solver pool ready" in x)
    assert "(kernels from the cache at " in ready, ready
    if start == "launch":
        assert "process has finished cleanly" in text, text
    n, avg_eps = _evaluate(tmp_path / "node.mcap", env)
    # every complete window is published on a quiet machine; allow for a busy one
    assert SLOW_DENSE_WINDOWS // 2 <= n <= SLOW_DENSE_WINDOWS, (n, text)
    assert avg_eps < 30.0, avg_eps  # deg/s; ~11 on this bag
