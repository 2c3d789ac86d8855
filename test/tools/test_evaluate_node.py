"""``cm-bnb evaluate`` on a real recording of the rotation_estimator node.

The node, ``cm-bnb record`` and ``cm-bnb replay`` run as separate processes over DDS on
loopback (private ROS domain, localhost discovery; :mod:`ros_procs`). The input is the
synthesised bag of :mod:`bag_factory` (four 0.1 s windows of a 64x48 camera turning at
known rates, with its TwistStamped ground truth); three recorders take the node's
estimates with their certificates and diagnostics, the estimates and diagnostics only,
and the diagnostics only. The last window never completes (no event follows it), so the
node publishes three.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("event_camera_msgs.msg")

from bag_factory import CAMERA, WINDOW_S, make_bag  # noqa: E402
from ros_procs import REPO, Proc, ros_env  # noqa: E402

from cm_bnb_ros.tools.cli import run_captured  # noqa: E402

PY = sys.executable
TWIST = "/rotation_estimator/angular_velocity"
CERT = "/rotation_estimator/certificate"
pytestmark = pytest.mark.timeout(240)


def params_file(tmp: Path) -> Path:
    """The node on the bag's /events with its camera, one worker, nothing dropped, no global
    search and no deadline (every complete window is published)."""
    vals = dict(input_type="event_packet", events_topic="/events", camera_info_topic="",
                fx=CAMERA.fx, fy=CAMERA.fy, cx=CAMERA.cx, cy=CAMERA.cy, width=CAMERA.width,
                height=CAMERA.height, window_s=WINDOW_S, method="gd", r_max=6.0, pool_size=1,
                numba_threads=1, max_in_flight=32, drop_policy="block",
                diagnostics_period_s=0.2, shutdown_timeout_s=20.0, global_method="none",
                deadline_s=0.0)
    lines = ["rotation_estimator:", "  ros__parameters:"]
    for k, v in vals.items():
        lines.append(f"    {k}: " + (f'"{v}"' if isinstance(v, str) else str(v)))
    p = tmp / "params.yaml"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Run node + recorders + replay once; the recordings and the synthesised bag."""
    tmp = tmp_path_factory.mktemp("node_run")
    env = ros_env()
    syn = make_bag(tmp / "syn")
    outs = {"full": (TWIST, CERT, "/diagnostics"), "twist": (TWIST, "/diagnostics"),
            "diag": ("/diagnostics",)}
    recs = {k: Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(tmp / f"{k}.mcap"),
                     "--topics", *topics], env, tmp / f"record_{k}.log")
            for k, topics in outs.items()}
    node = Proc([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args", "--params-file",
                 str(params_file(tmp))], env, tmp / "node.log")
    try:
        node.wait_for("ready:", 120)
        for k, topics in outs.items():
            for t in topics:
                recs[k].wait_for(f"subscribed to {t}", 60)
        time.sleep(0.5)  # the data path matches a moment after the graph shows the endpoints
        r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(syn.path), "--topics",
                            "/events", "--rate", "0.5", "--wait-subscribers", "1",
                            "--wait-timeout", "60"], env=env, cwd=REPO, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        assert node.stop(60) == 0, node.text()
        time.sleep(1.0)
        for k, rec in recs.items():
            assert rec.stop(30) == 0, rec.text()
    finally:
        node.kill()
        for rec in recs.values():
            rec.kill()
    return {"syn": syn, **{k: tmp / f"{k}.mcap" for k in outs}, "node_log": node.log}


def evaluate(*argv) -> tuple[int, str, str]:
    return run_captured(["evaluate", *argv])


def evaluate_json(*argv) -> dict:
    rc, out, err = evaluate(*argv, "--json")
    assert rc == 0, err
    return json.loads(out)


def test_evaluate_scores_the_recording_with_certificates(recordings):
    syn = recordings["syn"]
    row = evaluate_json(recordings["full"], "--ground-truth", syn.path)["methods"][0]
    src = row["source"]
    assert (src["kind"], src["topic"], src["report_topic"]) == ("recording", TWIST, CERT)
    assert row["n"] == row["records"] == src["reports_matched"] == syn.n_windows - 1
    assert row["left_out"] == {"unsolved": 0, "incomplete": 0, "outside_ground_truth": 0}
    cov = row["ground_truth_windows"]  # the published windows, each with its estimate
    assert cov["windows"] == cov["estimated"] == row["n"] and cov["missing"] == 0, cov
    assert math.isfinite(row["avg_eps"]) and math.isfinite(row["sd_eps"])
    assert row["avg_eps"] < 30.0  # deg/s: point scenes pin the optimum near the truth
    assert row["method"] == "gd" and sum(row["statuses"].values()) == row["n"]
    assert src["window_s"] == WINDOW_S and src["window_from"] == "reports"
    assert src["diagnostics"]["windows_solved"] == str(row["n"])
    assert math.isfinite(row["mean_seconds"])
    rc, table, err = evaluate(recordings["full"], "--ground-truth", syn.path, "--labels", "node")
    assert rc == 0, err
    assert f"node: node recording, {row['n']} estimate(s) on {TWIST}" in table
    assert "node: node diagnostics: windows_received" in table


def test_evaluate_scores_estimates_without_certificates_and_estimates_own_output(
        recordings, tmp_path):
    syn = recordings["syn"]
    full = evaluate_json(recordings["full"], "--ground-truth", syn.path)["methods"][0]
    est = tmp_path / "gd.mcap"
    rc, out, err = run_captured(["estimate", syn.path, "--events-topic", "/events", "--window",
                                 WINDOW_S, "--method", "gd", "--out", est, "--quiet"])
    assert rc == 0, err
    ev = evaluate_json(recordings["twist"], est, "--labels", "node", "estimate",
                       "--ground-truth", syn.path)
    node, mine = ev["methods"]
    src = node["source"]
    assert src["report_topic"] is None and src["window_from"] == "stamps"
    assert src["window_s"] == pytest.approx(WINDOW_S, abs=1e-12)
    assert node["n"] == full["n"] == syn.n_windows - 1 and node["statuses"] == {"published": 3}
    # the same estimates over the same spans: the same errors as with the certificates
    assert node["avg_eps"] == pytest.approx(full["avg_eps"], rel=1e-12)
    assert node["mean_seconds"] is None
    assert mine["source"]["kind"] == "results" and mine["n"] == syn.n_windows
    assert math.isfinite(mine["avg_eps"])


def test_a_recording_without_estimates_is_a_clear_error(recordings):
    syn = recordings["syn"]
    for args, needle in (
            ((recordings["diag"],), "no geometry_msgs/msg/TwistStamped topic of estimates"),
            ((syn.path,), "other than the ground truth's /gt/twist"),
            ((recordings["full"], "--estimate-topic", "/nope"), "has no topic /nope"),
            ((recordings["full"], "--estimate-topic", "/diagnostics"), "has type"),
            ((recordings["full"], "--report-topic", "/diagnostics"), "has type")):
        rc, out, err = evaluate(*args, "--ground-truth", syn.path)
        assert rc == 2, (out, err)
        assert err.count("\n") == 1 and err.startswith("cm-bnb evaluate: error: "), err
        assert needle in err and "Traceback" not in err
