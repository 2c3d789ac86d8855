"""The node's real-time behaviour over real DDS (loopback, separate processes; issue 11).

With the real-time settings (the defaults: the fast local first solve, a global search in
a low-priority worker where a core is left, a 100 ms deadline, a 1 s shutdown allowance)
on small synthetic bags (see test_node_e2e.py, whose helpers these tests use):

* every complete window is published, in order, never as zeros; a window whose solve
  fails is counted and not published; each published window has its
  TwistWithCovarianceStamped and its certificate; /diagnostics has the new keys;
* the node subscribes to the events only once its workers are warm, and warns once when
  the events topic's publishers have another type;
* SIGINT while packets still arrive: the node stops taking them at once and exits 0
  within its shutdown allowance (plus process teardown).
"""

from __future__ import annotations

import math
import signal
import subprocess
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("event_camera_msgs.msg")

from cm_bnb_ros.io.bags import open_bag  # noqa: E402
from cm_bnb_ros.io.events import Events  # noqa: E402
from cm_bnb_ros.io.results import CSV_COLUMNS, from_row  # noqa: E402
from cm_bnb_ros.pipeline.pool import available_cores  # noqa: E402
from cm_bnb_ros.pipeline.windows import WindowCutter  # noqa: E402
from test_node_e2e import (EVENTS_TOPIC, PY, R_MAX, REPO, TWIST_TOPIC, WINDOW_S,  # noqa: E402
                           packets_of, run_pipeline, start_node, synth_stream, write_bag)

COV_TOPIC = "/rotation_estimator/angular_velocity_cov"
CERT_TOPIC = "/rotation_estimator/certificate"
#: The node's own defaults for what the other tests pin (issue 11's real-time settings).
#: A search may use the first half of a window's deadline (schedule.SEARCH_SHARE): with
#: packets 16 ms apart at rate 0.25 a window is complete up to 16 ms after its last event,
#: so the tests give 0.3 s (searches up to 150 ms after it) to see searches run.
REAL_TIME = dict(global_method="bnb-continuous", deadline_s=0.3, shutdown_timeout_s=1.0)
TRUTH = np.array([2.0, -3.0, 1.5])

pytestmark = pytest.mark.timeout(180)


def _with_outside_event(ev: Events, window: int) -> Events:
    """``ev`` plus one event at x = 150 (outside the 128x96 calibration, inside a 160x120
    sensor) in the middle of window ``window``: that window's solve fails."""
    t = int(ev.t[0]) // 10_000_000 * 10_000_000 + window * 10_000_000 + 5_000_000
    bad = Events.from_arrays([150], [10], [t], [1])
    return Events.concatenate([ev, bad]).sorted_by_time()


def _records(bag):
    twists, covs, certs = [], [], []
    with open_bag(bag) as b:
        for m in b.messages([TWIST_TOPIC, COV_TOPIC, CERT_TOPIC]):
            msg = m.message
            if m.topic == TWIST_TOPIC:
                st, a = msg.header.stamp, msg.twist.angular
                twists.append((st.sec * 10**9 + st.nanosec, np.array([a.x, a.y, a.z]),
                               msg.header.frame_id))
            elif m.topic == COV_TOPIC:
                st, a = msg.header.stamp, msg.twist.twist.angular
                covs.append((st.sec * 10**9 + st.nanosec, np.array([a.x, a.y, a.z]),
                             np.asarray(msg.twist.covariance, float).reshape(6, 6),
                             msg.header.frame_id))
            else:
                certs.append((msg, {kv.key: kv.value for kv in msg.values}))
    return twists, covs, certs


def test_every_window_published_in_order_with_covariance_and_certificate(tmp_path):
    from ros_procs import ros_env

    env = ros_env()
    ev = _with_outside_event(synth_stream(8, 400, seed=60), window=3)
    pk = packets_of(ev)
    bag = tmp_path / "rt.mcap"
    write_bag(bag, pk, sensor=(160, 120))
    cutter = WindowCutter(WINDOW_S)
    windows = [w for p in pk for w in cutter.push(p, "cam_optical")]
    assert len(windows) == 7  # the last never completes
    (bad,) = [w.index for w in windows if w.events.x.max() >= 128]
    want = [(w.start_ns + w.end_ns) // 2 for w in windows if w.index != bad]
    rc, log, twists, diag = run_pipeline(tmp_path, env, bag, rate=0.25,
                                         extra_topics=(COV_TOPIC, CERT_TOPIC), **REAL_TIME)
    assert rc == 0, log
    # every complete window with an estimate, in order; window 3 failed and is not published
    assert [t[0] for t in twists] == want, log
    assert f"window {bad} failed (1 so far)" in log and "outside" in log
    assert diag["windows_failed"] == "1" and diag["windows_solved"] == str(len(want)), diag
    assert diag["windows_received"] == "7" and diag["windows_dropped"] == "0", diag
    twists, covs, certs = _records(tmp_path / "out.mcap")
    assert all(np.linalg.norm(w - TRUTH) < 2.0 and np.all(w != 0) for _, w, _ in twists)
    # the covariance message: the same estimate, SPD angular block, linear not estimated;
    # none for a window whose first solve caught up (it started after half the deadline)
    caught = {from_row(v).stamp_ns for _, v in certs if v["caught_up"] == "true"}
    assert diag["windows_caught_up"] == str(len(caught)), diag
    with_cov = [t for t in twists if t[0] not in caught]
    assert [(c[0], c[3]) for c in covs] == [(t[0], t[2]) for t in with_cov]
    for (_, w, _), (_, wc, full, _) in zip(with_cov, covs):
        assert np.array_equal(w, wc)
        ang = full[3:, 3:]
        assert np.array_equal(ang, ang.T) and np.linalg.eigvalsh(ang).min() > 0
        assert np.all(np.diag(full)[:3] == -1.0) and not full[:3, 3:].any()
    # one certificate per published window, in the results report format
    by_stamp = {}
    for msg, v in certs:
        rec = from_row(v)
        assert v["format"] == "2" and set(CSV_COLUMNS) <= set(v)
        assert msg.name == rec.method and msg.message == str(rec.status)
        assert v["certified"] in ("true", "false") and v["by_deadline"] in ("true", "false")
        assert v["global_status"] in ("none", "time_limit", "iteration_limit", "optimal",
                                      "error"), v
        if v["global_status"] not in ("none", "error"):
            ub, obj = float(v["upper_bound"]), float(v["objective"])
            assert ub >= obj > 0 and float(v["gap"]) == pytest.approx(ub - obj)
            assert float(v["rel_gap"]) == pytest.approx((ub - obj) / obj)
            assert (v["certified"] == "true") == (ub - obj <= 0.01 * obj)
            # the certificate in rad/s about the published omega: 0 iff certified, within
            # the ball (r_max 6 around it); the search's own about its estimate
            rho, own = rec.certified_radius, float(v["global_certified_radius"])
            assert (rho == 0) == (v["certified"] == "true"), v
            assert 0 <= rho <= np.linalg.norm(rec.omega) + R_MAX + 1e-9, v
            assert 0 <= own <= np.linalg.norm([float(v[f"global_omega_{a}"]) for a in "xyz"]) \
                + R_MAX + 1e-9, v
            if np.array_equal(rec.omega, [float(v[f"global_omega_{a}"]) for a in "xyz"]):
                assert rho == (0.0 if v["certified"] == "true" else own), v
        else:  # the local first solve alone certifies nothing
            assert v["certified_radius"] == "nan" and v["global_certified_radius"] == "nan", v
        by_stamp[rec.stamp_ns] = rec
    assert sorted(by_stamp) == want
    for stamp, w, _ in twists:
        assert np.array_equal(by_stamp[stamp].omega, w)
    # the new diagnostics
    assert math.isfinite(float(diag["latency_ms_p95"])) and float(diag["latency_ms_p95"]) > 0
    # global_workers auto (-1): one search worker where a core is left, none on one core
    assert int(diag["windows_searched"]) >= (1 if available_cores() >= 2 else 0), diag
    if available_cores() < 2:
        assert diag["windows_searched"] == "0", diag
    assert diag["certificates_published"] == str(len(want)), diag
    assert int(diag["windows_certified"]) == sum(v["certified"] == "true" for _, v in certs)
    assert int(diag["deadline_misses"]) >= 0 and diag["covariance_undefined"] == "0", diag


def test_subscribes_once_warm_and_warns_once_about_the_wrong_type(tmp_path):
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    from ros_procs import ros_env

    env = ros_env()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, args=[], domain_id=int(env["ROS_DOMAIN_ID"]))
    probe = rclpy.create_node("probe", context=ctx)
    node = start_node(tmp_path, env, **REAL_TIME)
    try:
        polls_unsubscribed = 0
        deadline = time.monotonic() + 120
        while probe.count_subscribers(EVENTS_TOPIC) == 0:
            assert node.p.poll() is None, node.text()
            assert time.monotonic() < deadline, node.text()
            polls_unsubscribed += 1
            time.sleep(0.02)
        log_then = node.text()
        # by the time the subscription exists, the workers have warmed up
        assert "solver pool ready" in log_then, log_then
        assert polls_unsubscribed > 5  # the node ran a while (warming up) unsubscribed
        # a publisher of another type on the events topic: one warning naming both types
        pub = probe.create_publisher(Imu, EVENTS_TOPIC, qos_profile_sensor_data)
        deadline = time.monotonic() + 30
        while "but the node expects" not in node.text():
            pub.publish(Imu())
            assert time.monotonic() < deadline, node.text()
            time.sleep(0.1)
        time.sleep(2.5)  # a few more checks: still one warning
        text = node.text()
        assert text.count("but the node expects") == 1, text
        line = next(ln for ln in text.splitlines() if "but the node expects" in ln)
        assert "sensor_msgs/msg/Imu" in line and "event_camera_msgs/msg/EventPacket" in line
        assert node.stop(30) == 0, node.text()
    finally:
        node.kill()
        probe.destroy_node()
        rclpy.shutdown(context=ctx)


def test_sigint_while_packets_arrive_exits_0_within_the_allowance(tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from ros_procs import Proc, ros_env

    env = ros_env()
    pk = packets_of(synth_stream(60, 400, seed=70))
    bag = tmp_path / "long.mcap"
    write_bag(bag, pk)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, args=[], domain_id=int(env["ROS_DOMAIN_ID"]))
    probe = rclpy.create_node("probe", context=ctx)
    received = {"n": 0}

    def on_diag(msg):
        for st in msg.status:
            for kv in st.values:
                if kv.key == "windows_received":
                    received["n"] = max(received["n"], int(kv.value))

    probe.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    node = start_node(tmp_path, env, **REAL_TIME)
    rep = None
    try:
        node.wait_for("ready:", 90)
        # 0.6 s of events at 0.1x: the replay runs for ~6 s
        rep = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag), "--rate", "0.1",
                    "--wait-subscribers", "1", "--wait-timeout", "60"], env,
                   tmp_path / "replay.log")
        deadline = time.monotonic() + 90
        while received["n"] < 10:  # mid-stream: the node has cut 10 of the 59 windows
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline and node.p.poll() is None, node.text()
        assert rep.p.poll() is None, "the replay ended before the signal"
        t0 = time.monotonic()
        node.p.send_signal(signal.SIGINT)
        rc = node.p.wait(30)
        took = time.monotonic() - t0
        assert rep.p.poll() is None, "packets were still arriving"
    finally:
        node.kill()
        if rep is not None:
            rep.kill()
        executor.shutdown()
        probe.destroy_node()
        rclpy.shutdown(context=ctx)
    log = node.text()
    assert rc == 0, log
    # shutdown_timeout_s 1 s for the windows in flight, plus stopping the workers and rclpy
    assert took < 3.5, (took, log)
    assert "signal received: no more packets taken" in log
    stopped = next(ln for ln in log.splitlines() if "stopped:" in ln)
    cut = int(stopped.split("stopped: ")[1].split(" windows cut")[0])
    published = int(stopped.split("cut, ")[1].split(" estimates")[0])
    assert 10 <= cut < 59 and published == cut, stopped


def test_bad_new_parameter_exits_2_with_one_clear_line(tmp_path):
    from ros_procs import ros_env

    from test_node_e2e import params_file

    pf = params_file(tmp_path)
    r = subprocess.run([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args",
                        "--params-file", str(pf), "-p", "global_workers:=-2"], env=ros_env(),
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if "global_workers" in ln]
    assert len(lines) == 1 and "parameter 'global_workers' = -2 is out of range" in lines[0]
