"""The live node over real DDS gives what ``cm-bnb estimate`` gives offline, on simulated data.

One simulated recording (``cm_bnb_ros.sim``: a DAVIS240C turning with the ``fast`` profile,
0.12 s, evt3, fixed seed) with ``/event_camera/events``, ``/camera_info`` and
``/ground_truth/twist`` is

* estimated offline by ``cm-bnb estimate --method gd --start previous`` (10 ms windows,
  ``--max-events`` cap, ``--rmax``, ``--t-ref middle`` as the node's default), and each
  window also solved offline, in order from the estimates before it (``WarmStart``, as the
  pool chains them), by the node's own first
  solve (:func:`cm_bnb_ros.pipeline.solving.solve_job` with the node's settings: the same
  local path with the node's budget);
* replayed (``cm-bnb replay``, separate process, loopback DDS) into the
  ``rotation_estimator`` node (same settings, one solver worker so every solve starts from
  the estimates of the windows just before whatever the timing; no global search and no deadline,
  so the published estimate is the first solve's; calibration from ``/camera_info``),
  whose ``TwistStamped`` output ``cm-bnb record`` records; the node is stopped with SIGINT.

Checks: one estimate per complete window, in window order, stamped at the offline windows'
centres; the same omegas (to 1e-9 rad/s) as the node's first solve offline, and to within
the ascent's tolerance as ``cm-bnb estimate``'s (its windows start from the previous
estimate, the node's from the pool's line through the latest ones); and ``cm-bnb
evaluate`` against the bag's ground truth gives the same AVG(eps) for both (to what that
difference allows), below a bound for this clean data.
The one systematic difference: the node never solves the last, partial window (no event
after its end ever arrives), while ``cm-bnb estimate`` does; exactly that window is left
out.

Skips without rclpy or the event message packages (``scripts/build_msgs.sh``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("event_camera_msgs.msg")

from cm_bnb_ros.core.result import Status, WindowResult  # noqa: E402
from cm_bnb_ros.io.bags import open_bag  # noqa: E402
from cm_bnb_ros.io.results import read_results_mcap, write_results_mcap  # noqa: E402
from cm_bnb_ros.pipeline.solving import LOCAL_XTOL  # noqa: E402
from ros_procs import Proc  # noqa: E402
from ros_procs import ros_env as make_ros_env  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
EVENTS_TOPIC = "/event_camera/events"
INFO_TOPIC = "/camera_info"
GT_TOPIC = "/ground_truth/twist"
TWIST_TOPIC = "/rotation_estimator/angular_velocity"
WINDOW_S = 0.01
WINDOW_NS = 10_000_000
MAX_EVENTS = 3000
R_MAX = 8.0
DURATION_S = 0.12
SEED = 7
# The replay rate: the bag's 0.12 s last 6 s, about what one worker needs for its 11 windows
# of 3000 events (~0.5 s each). Nothing depends on it: with drop_policy 'block' and
# max_in_flight above the window count no window is ever dropped, and on SIGINT the node
# finishes every window still in flight.
RATE = 0.02
# AVG(eps) of the 11 complete windows by the smooth path, measured at 12.31 deg/s (the old
# CG path: 17.07). The ground truth peaks at 300 deg/s: omega = 0 in every window would
# give AVG(eps) 239 deg/s.
MAX_AVG_EPS_DEG = 32.0

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def ros_env():
    return make_ros_env()


def cli(*args, env, timeout: float) -> subprocess.CompletedProcess:
    r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", *map(str, args)], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"cm-bnb {args[0]} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r


NODE_PARAMS = dict(input_type="event_packet", events_topic=EVENTS_TOPIC,
                   camera_info_topic=INFO_TOPIC, camera_info_timeout_s=120.0, window_s=WINDOW_S,
                   max_events=MAX_EVENTS, seed=0, method="gd", r_max=R_MAX, pool_size=1,
                   numba_threads=1, max_in_flight=64, drop_policy="block",
                   diagnostics_period_s=0.5, shutdown_timeout_s=90.0, global_method="none",
                   deadline_s=0.0, t_ref="middle", max_evaluations=20, multistart=False)


def node_solves(bag: Path) -> list:
    """Every complete window of ``bag`` solved offline, in order from the previous
    estimate, by the node's first solve (its settings from NODE_PARAMS, the bag's camera)."""
    from cm_bnb_ros.io.bags import open_bag, read_events
    from cm_bnb_ros.io.camera_info import camera_from_info
    from cm_bnb_ros.node.params import config_from_values
    from cm_bnb_ros.pipeline.jobs import WindowJob
    from cm_bnb_ros.pipeline.solving import solve_job, warm_up
    from cm_bnb_ros.pipeline.warm_start import WarmStart
    from cm_bnb_ros.pipeline.windows import WindowCutter

    cfg = config_from_values(NODE_PARAMS, cores=1)
    with open_bag(bag) as b:
        camera = camera_from_info(next(b.messages([INFO_TOPIC])).message)
    warm_up(cfg.solver)
    cutter = WindowCutter(WINDOW_S, max_events=cfg.max_events, seed=cfg.seed)
    out, chain = [], WarmStart()
    for w in cutter.push(read_events(bag, EVENTS_TOPIC)[0], "camera_optical_frame"):
        r = solve_job(cfg.solver, camera, WindowJob.from_window(w),
                      chain.start_for(w.index, cfg.solver.r_max))
        out.append(r)
        if r.ok:
            chain = chain.with_estimate(w.index, r.omega)
    return out


def params_file(tmp: Path) -> Path:
    lines = ["rotation_estimator:", "  ros__parameters:"]
    for k, v in NODE_PARAMS.items():
        lines.append(f'    {k}: "{v}"' if isinstance(v, str) else f"    {k}: {v}")
    p = tmp / "params.yaml"
    p.write_text("\n".join(lines) + "\n")
    return p


def simulated_bag(tmp: Path) -> Path:
    from cm_bnb_ros.sim.simulator import SimConfig, davis240c_like, simulate
    from cm_bnb_ros.sim.writer import write_bag

    res = simulate(SimConfig(duration=DURATION_S, profile="fast", camera=davis240c_like(240, 180),
                             seed=SEED))
    bag = tmp / "sim.mcap"
    summary = write_bag(res, bag, encoding="evt3")
    assert {EVENTS_TOPIC, INFO_TOPIC, GT_TOPIC} <= set(summary.counts), summary.counts
    return bag


def run_node(tmp: Path, env, bag: Path) -> tuple[str, list, dict]:
    """Recorder + node + replay; SIGINT to the node; (node log, twists, last diagnostics)."""
    out = tmp / "node_out.mcap"
    rec = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(out), "--topics", TWIST_TOPIC,
                "/diagnostics"], env, tmp / "record.log")
    node = Proc([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args", "--params-file",
                 str(params_file(tmp))], env, tmp / "node.log")
    try:
        node.wait_for("ready:", 90)
        rec.wait_for(f"subscribed to {TWIST_TOPIC}", 60)
        rec.wait_for("subscribed to /diagnostics", 60)
        # The replay waits for the node's event subscription, then a moment more so that
        # the data paths (events and camera info, both best effort) are matched too: a
        # lost first packet would shift every window, a lost CameraInfo drop them all.
        cli("replay", bag, "--topics", EVENTS_TOPIC, INFO_TOPIC, "--rate", RATE,
            "--wait-subscribers", 1, "--wait-timeout", 60, "--start-delay", 1.0,
            env=env, timeout=120)
        time.sleep(0.3)
        rc = node.stop(120)
        log = node.text()
        assert rc == 0, log
        time.sleep(1.0)
        assert rec.stop(30) == 0, rec.text()
    finally:
        node.kill()
        rec.kill()
    twists, diags = [], []
    with open_bag(out) as b:
        for m in b.messages():
            if m.topic == TWIST_TOPIC:
                st, a = m.message.header.stamp, m.message.twist.angular
                twists.append((st.sec * 10**9 + st.nanosec, m.message.header.frame_id,
                               np.array([a.x, a.y, a.z])))
            elif m.topic == "/diagnostics":
                for s in m.message.status:
                    if s.name.startswith("rotation_estimator"):
                        diags.append({kv.key: kv.value for kv in s.values})
    return log, twists, (diags[-1] if diags else {})


def test_node_matches_offline_estimate_and_ground_truth(tmp_path, ros_env):
    t_start = time.monotonic()
    bag = simulated_bag(tmp_path)

    # ---- offline: cm-bnb estimate, settings of the node
    offline_path = tmp_path / "OUT_offline.mcap"
    r = cli("estimate", bag, "--method", "gd", "--window", WINDOW_S, "--max-events", MAX_EVENTS,
            "--seed", 0, "--rmax", R_MAX, "--start", "previous", "--t-ref", "middle",
            "--out", offline_path,
            "--quiet", "--json", env=ros_env, timeout=180)
    summary = json.loads(r.stdout)
    offline = read_results_mcap(offline_path)
    assert summary["errors"] == summary["skipped"] == 0, summary
    assert len(offline) == summary["windows"] >= 10
    assert all(rec.n_events == MAX_EVENTS < rec.n_total for rec in offline)  # every window capped
    # The last window is partial: the recording ends inside it (it ends at its latest event).
    assert [rec.end_ns - rec.start_ns < WINDOW_NS for rec in offline] == \
        [False] * (len(offline) - 1) + [True]
    complete = offline[:-1]

    # ---- live: replay -> node -> record
    log, twists, diag = run_node(tmp_path, ros_env, bag)

    # (a) one estimate per complete window, in window order, at the windows' centres
    stamps = [t[0] for t in twists]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), stamps
    assert stamps == [rec.stamp_ns for rec in complete], (stamps, log)
    assert all(rec.stamp_ns - rec.start_ns == WINDOW_NS // 2 for rec in complete)
    assert {t[1] for t in twists} == {complete[0].frame_id} == {"camera_optical_frame"}
    assert diag.get("windows_received") == str(len(complete)), diag
    assert diag["windows_solved"] == str(len(complete)), diag
    assert diag["windows_dropped"] == diag["windows_failed"] == "0", diag
    assert diag["packets_lost"] == diag["packets_malformed"] == "0", diag
    assert diag["calibrated"] == "true", diag
    assert "calibration from /camera_info: 240x180" in log, log
    assert "event(s) of the unfinished last window were not solved" in log, log

    # (b) the same omegas as the node's first solve offline, window by window
    solved = node_solves(bag)
    assert [r.stamp_ns for r in solved] == stamps and all(r.ok for r in solved)
    node_omega = np.array([t[2] for t in twists])
    np.testing.assert_allclose(node_omega, np.array([r.omega for r in solved]), rtol=0, atol=1e-9)
    # ... which is cm-bnb estimate's gd (core.local.solve_local, the paper's CMGD2: each
    # window from the previous estimate) but for the node's budget (max_evaluations 20,
    # time_limit_s; never reached on these windows) and its start (the pool's WarmStart
    # line): the same optima, to within the ascent's tolerance (LOCAL_XTOL, 3e-3 rad/s)
    diff = np.abs(node_omega - np.array([rec.omega for rec in complete])).max()
    assert diff < 10 * LOCAL_XTOL, diff

    # (c) the same evaluation against the ground truth, by cm-bnb evaluate on both: the
    # node's estimates as results records over their windows [stamp - w/2, stamp + w/2).
    node_recs = [WindowResult(index=i, start_ns=s - WINDOW_NS // 2, end_ns=s + WINDOW_NS // 2,
                              stamp_ns=s, frame_id=f, method="gd", status=Status.CONVERGED,
                              omega=w, n_events=MAX_EVENTS, n_total=MAX_EVENTS, seconds=0.0)
                 for i, (s, f, w) in enumerate(twists)]
    assert [(n.start_ns, n.end_ns) for n in node_recs] == \
        [(c.start_ns, c.end_ns) for c in complete]
    node_path = write_results_mcap(tmp_path / "node_results", node_recs)
    complete_path = write_results_mcap(tmp_path / "offline_complete", complete)
    r = cli("evaluate", offline_path, complete_path, node_path, "--labels", "offline",
            "offline-complete", "node", "--ground-truth", bag, "--gt-topic", GT_TOPIC, "--json",
            env=ros_env, timeout=120)
    res = json.loads(r.stdout)
    assert res["ground_truth"]["type"] == "twist", res["ground_truth"]
    rows = {row["label"]: row for row in res["methods"]}
    full, comp, live = rows["offline"], rows["offline-complete"], rows["node"]
    assert full["n"] == len(offline) and comp["n"] == live["n"] == len(complete), rows
    # every window's error moves by at most |d omega| <= sqrt(3) diff: so do their means and
    # (the sample SD's sqrt(n / (n - 1)) < 1.1 here) their SDs
    bound = float(np.degrees(np.sqrt(3.0) * diff)) * 1.1 + 1e-9
    for key in ("avg_eps", "avg_phi", "sd_eps", "sd_phi"):
        assert live[key] == pytest.approx(comp[key], rel=0, abs=bound), (key, rows)
    print(f"\nAVG(eps) deg/s: node {live['avg_eps']:.3f} (N {live['n']}), offline "
          f"complete windows {comp['avg_eps']:.3f}, offline all {full['avg_eps']:.3f} "
          f"(N {full['n']}); SD(eps) node {live['sd_eps']:.3f}; "
          f"solve_time_ms_mean {diag.get('solve_time_ms_mean')}; "
          f"test {time.monotonic() - t_start:.1f} s")
    assert live["avg_eps"] < MAX_AVG_EPS_DEG, rows
    assert full["avg_eps"] < MAX_AVG_EPS_DEG, rows
