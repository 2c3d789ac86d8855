"""End-to-end tests of the rotation_estimator node over real DDS (loopback, separate processes).

Each test synthesises a small rosbag2 MCAP of evt3 EventPacket messages (events of a
rotating camera, ``cm_bnb_ros.core.model.synthetic``), starts the node
(``python -m cm_bnb_ros.node.rotation_estimator --ros-args --params-file ...``), a
recorder (``cm-bnb record``) of its outputs and a replay (``cm-bnb replay``) of the bag,
then stops the node with SIGINT and reads the recording.

The ROS domain is the one ``scripts/run_tests.sh`` sets (ROS_DOMAIN_ID, localhost
discovery); the tests skip without rclpy or the event message packages
(``scripts/build_msgs.sh``).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("event_camera_msgs.msg")

from cm_bnb_ros.core.model.camera import CameraModel  # noqa: E402
from cm_bnb_ros.core.model.synthetic import synthetic_events  # noqa: E402
from cm_bnb_ros.io.bags import open_bag  # noqa: E402
from cm_bnb_ros.io.events import Events  # noqa: E402
from cm_bnb_ros.node.params import config_from_values  # noqa: E402
from cm_bnb_ros.pipeline.jobs import WindowJob  # noqa: E402
from cm_bnb_ros.pipeline.pool import available_cores  # noqa: E402
from cm_bnb_ros.pipeline.solving import solve_job, warm_up  # noqa: E402
from cm_bnb_ros.pipeline.warm_start import WarmStart  # noqa: E402
from cm_bnb_ros.pipeline.windows import WindowCutter  # noqa: E402

from cm_bnb_ros.io.encoders import Evt3EncoderState, encode_evt3  # noqa: E402
from ros_procs import Proc  # noqa: E402
from ros_procs import ros_env as make_ros_env  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
CAM = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)
EVENTS_TOPIC = "/cam/events"
TWIST_TOPIC = "/rotation_estimator/angular_velocity"
WINDOW_S = 0.01
R_MAX = 6.0
T0_NS = 2_000_000_000  # events start at 2 s (evt3 sensor clock, time_base 0)

pytestmark = pytest.mark.timeout(120)


# ---------------------------------------------------------------------- synthetic bags
def synth_stream(n_windows: int, events_per_window: int, *, seed: int = 0) -> Events:
    """Events of ``n_windows`` consecutive 10 ms stretches, each at its own omega."""
    parts = []
    rng = np.random.default_rng(seed)
    for k in range(n_windows):
        omega = np.array([2.0, -3.0, 1.5]) + rng.normal(0, 0.3, 3)
        t, x, y, p = synthetic_events(CAM, omega, events_per_window, WINDOW_S, seed=seed + k)
        tn = T0_NS + k * 10_000_000 + np.round(t * 1e6).astype(np.int64) * 1000
        parts.append(Events.from_arrays(x, y, tn, p))
    return Events.concatenate(parts).sorted_by_time()


def packets_of(ev: Events, packet_s: float = 0.0025) -> list[Events]:
    """Split the stream into consecutive packets of ``packet_s`` seconds."""
    edges = np.arange(int(ev.t[0]), int(ev.t[-1]) + 1, int(packet_s * 1e9))
    idx = np.searchsorted(ev.t, edges[1:])
    bounds = [0, *idx.tolist(), len(ev)]
    return [ev[slice(a, b)] for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def write_bag(path: Path, packets: list[Events], *, bad_after: set[int] = frozenset(),
              bad_cdr_after: set[int] = frozenset(), camera_info: bool = False,
              dvs: bool = False, sensor: tuple[int, int] | None = None,
              skip: set[int] = frozenset()) -> int:
    """A rosbag2 MCAP with EventPacket messages (evt3) on EVENTS_TOPIC; returns #bad.

    ``skip``: packet indices left out (lost: their ``seq`` numbers are not written, a gap).
    ``bad_after``: packet indices after which a malformed packet (truncated evt3) follows;
    ``bad_cdr_after``: the same with a malformed message (its CDR cut in the events).
    ``dvs``: dvs_msgs/EventArray messages instead. ``camera_info``: also a CameraInfo on
    /cam/camera_info after every 4th packet. ``sensor``: the packets' (width, height)
    (default: CAM's).
    """
    width, height = sensor or (CAM.width, CAM.height)
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    store = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(store)
    Packet = store.types["event_camera_msgs/msg/EventPacket"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    state = Evt3EncoderState()
    n_bad = 0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(EVENTS_TOPIC, "dvs_msgs/msg/EventArray" if dvs
                                else "event_camera_msgs/msg/EventPacket", typestore=store)
        if camera_info:
            ci = w.add_connection("/cam/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store)
        seq = 0
        for i, ev in enumerate(packets):
            stamp = int(ev.t[0])
            if dvs:
                from cm_bnb_ros.io.encoders import encode_dvs_event_array

                w.write(conn, stamp, encode_dvs_event_array(ev, width=CAM.width, height=CAM.height,
                                                            stamp_ns=stamp, frame_id="cam_optical"))
                data = None
            else:
                data = encode_evt3(ev, state=state)  # each packet starts with its time
            if i in skip:
                seq += 1
                continue
            msgs = [] if dvs else [data]
            if i in bad_after and not dvs:
                msgs.append(data[:-1] if len(data) > 2 else b"\x00")  # odd length: truncated
                n_bad += 1
            if i in bad_cdr_after and not dvs:
                msgs.append(None)
                n_bad += 1
            good_cdr = b""
            for j, payload in enumerate(msgs):
                if payload is None:  # the good packet's serialisation, cut short
                    w.write(conn, stamp + 1000 * j, good_cdr[:len(good_cdr) // 2])
                    seq += 1
                    continue
                hdr = Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9),
                             frame_id="cam_optical")
                msg = Packet(header=hdr, height=height, width=width, seq=seq, time_base=0,
                             encoding="evt3", is_bigendian=False,
                             events=np.frombuffer(payload, np.uint8))
                # a bad packet follows its good one by 1 us of bag time
                cdr = store.serialize_cdr(msg, conn.msgtype)
                if j == 0:
                    good_cdr = cdr
                w.write(conn, stamp + 1000 * j, cdr)
                seq += 1
            if camera_info and i % 4 == 0:
                CI = store.types["sensor_msgs/msg/CameraInfo"]
                RoI = store.types["sensor_msgs/msg/RegionOfInterest"]
                hdr = Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9),
                             frame_id="cam_optical")
                m = CI(header=hdr,
                       height=CAM.height, width=CAM.width, distortion_model="plumb_bob",
                       d=np.zeros(5), k=np.array([CAM.fx, 0, CAM.cx, 0, CAM.fy, CAM.cy, 0, 0, 1.0]),
                       r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
                       roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
                w.write(ci, stamp, store.serialize_cdr(m, "sensor_msgs/msg/CameraInfo"))
    return n_bad


def offline_estimates(packets: list[Events], **params) -> list[tuple[int, np.ndarray]]:
    """(window centre ns, omega) of every complete window, solved in order, each started
    where :class:`~cm_bnb_ros.pipeline.warm_start.WarmStart` of the estimates before it says
    (as the pool chains them), with the first solve of the node's configuration (``params``
    over :func:`params_values`): what the node publishes with one worker and no global
    search."""
    cfg = config_from_values(params_values(**params), cores=2)
    warm_up(cfg.solver)  # as the node's workers do: compiling must not eat the time limit
    cutter = WindowCutter(WINDOW_S, max_events=cfg.max_events or None, seed=cfg.seed)
    out = []
    chain = WarmStart()
    for ev in packets:
        for w in cutter.push(ev, "cam_optical"):
            res = solve_job(cfg.solver, CAM, WindowJob.from_window(w),
                            chain.start_for(w.index, cfg.solver.r_max))
            if res.ok:
                chain = chain.with_estimate(w.index, res.omega)
            out.append(((w.start_ns + w.end_ns) // 2, np.array(res.omega)))
    return out


# ----------------------------------------------------------------------------- processes
@pytest.fixture(scope="module")
def ros_env():
    return make_ros_env()


def params_values(**over) -> dict:
    """The tests' node parameters: the test camera, one worker, ``block`` (nothing dropped),
    no global search and no deadline (the published estimate is the first solve's, so it
    does not depend on timing), a shutdown allowance for slow CI machines; ``over`` on top."""
    vals = dict(input_type="event_packet", events_topic=EVENTS_TOPIC, camera_info_topic="",
                fx=CAM.fx, fy=CAM.fy, cx=CAM.cx, cy=CAM.cy, width=CAM.width, height=CAM.height,
                window_s=WINDOW_S, method="gd", r_max=R_MAX, pool_size=1, numba_threads=1,
                max_in_flight=32, drop_policy="block", diagnostics_period_s=0.2,
                shutdown_timeout_s=20.0, global_method="none", deadline_s=0.0,
                t_ref="middle", max_evaluations=20, multistart=False, max_events=3000)
    vals.update(over)
    return vals


def params_file(tmp: Path, **over) -> Path:
    lines = ["rotation_estimator:", "  ros__parameters:"]
    for k, v in params_values(**over).items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, str):
            v = f'"{v}"'
        lines.append(f"    {k}: {v}")
    p = tmp / "params.yaml"
    p.write_text("\n".join(lines) + "\n")
    return p


def start_node(tmp: Path, env, **params) -> Proc:
    pf = params_file(tmp, **params)
    return Proc([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args", "--params-file",
                 str(pf)], env, tmp / "node.log")


def start_record(tmp: Path, env, out: Path, topics) -> Proc:
    return Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(out), "--topics", *topics],
                env, tmp / f"record_{out.stem}.log")


def replay(tmp: Path, env, bag: Path, *extra, timeout: float = 60.0) -> str:
    r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag), "--wait-subscribers", "1",
                        "--wait-timeout", "60", *extra], env=env, cwd=REPO, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r.stderr


def read_outputs(bag: Path):
    """(twists [(stamp ns, frame, omega)], last diagnostics values dict) of a recording."""
    twists, diags = [], []
    with open_bag(bag) as b:
        for m in b.messages():
            if m.topic == TWIST_TOPIC:
                st = m.message.header.stamp
                a = m.message.twist.angular
                twists.append((st.sec * 10**9 + st.nanosec, m.message.header.frame_id,
                               np.array([a.x, a.y, a.z])))
            elif m.topic == "/diagnostics":
                for s in m.message.status:
                    if s.name.startswith("rotation_estimator"):
                        diags.append({kv.key: kv.value for kv in s.values})
    return twists, (diags[-1] if diags else {})


def diagnostics_stamps(bag: Path) -> np.ndarray:
    """The node's /diagnostics messages' header stamps in a recording, s, in order."""
    out = []
    with open_bag(bag) as b:
        for m in b.messages(["/diagnostics"]):
            if any(s.name.startswith("rotation_estimator") for s in m.message.status):
                st = m.message.header.stamp
                out.append(st.sec + st.nanosec * 1e-9)
    return np.sort(np.array(out))


#: The flood test's diagnostics period, s (short: several periods while the node is behind).
DIAG_PERIOD_S = 0.25


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def run_pipeline(tmp: Path, env, bag: Path, *, rate: float, sig: int = signal.SIGINT,
                 extra_topics=(), **params):
    """Node + recorder + replay; stop the node with ``sig`` after the replay; return outputs
    (and check that the node's solver workers are gone with it)."""
    out = tmp / "out.mcap"
    rec = start_record(tmp, env, out, [TWIST_TOPIC, "/diagnostics", *extra_topics])
    node = start_node(tmp, env, **params)
    try:
        node.wait_for("ready:", 90)
        rec.wait_for(f"subscribed to {TWIST_TOPIC}", 30)
        rec.wait_for("subscribed to /diagnostics", 30)
        for t in extra_topics:
            rec.wait_for(f"subscribed to {t}", 30)
        time.sleep(0.5)  # the data path matches a moment after the graph shows the endpoints
        # and the node's best-effort subscription may match the replay's new publisher only
        # after the publisher sees it: a start delay keeps the first packet from being lost
        replay(tmp, env, bag, "--rate", str(rate), "--start-delay", "1.0")
        time.sleep(0.3)
        workers = _children(node.p.pid)
        assert workers, "the node has no solver worker processes"
        rc = node.stop(60, sig)
        deadline = time.monotonic() + 5.0  # multiprocessing's resource tracker exits after it
        while any(Path(f"/proc/{w}").exists() for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [(w, Path(f"/proc/{w}/cmdline").read_bytes()[:120]) for w in workers
                if Path(f"/proc/{w}").exists()]
        assert not left, f"processes left behind: {left}"
        log = node.text()
        time.sleep(1.0)
        assert rec.stop(30) == 0, rec.text()
    finally:
        node.kill()
        rec.kill()
    twists, diag = read_outputs(out)
    return rc, log, twists, diag


# ------------------------------------------------- the node's messages, without DDS
def _solved(index: int, start_ns: int, end_ns: int, *, status="converged", seconds=0.25,
            latency_s=0.5):
    from cm_bnb_ros.core.result import WindowResult

    return WindowResult(index=index, start_ns=start_ns, end_ns=end_ns, frame_id="cam",
                        method="gd", status=status, omega=(0.5, -1.25, 3.0), gap=0.125,
                        seconds=seconds, latency_s=latency_s)


def test_messages_of_a_window_result():
    from cm_bnb_ros.io.encoders import encode_dvs_event_array
    from cm_bnb_ros.node.messages import cdr_frame_id, image_message, twist_message

    r = _solved(3, 1_999_999_999, 2_010_000_000)
    msg = twist_message(r, "optical")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 4_999_999)
    assert msg.header.frame_id == "optical"
    a, lin = msg.twist.angular, msg.twist.linear
    assert (a.x, a.y, a.z, lin.x, lin.y, lin.z) == (0.5, -1.25, 3.0, 0.0, 0.0, 0.0)
    img = np.arange(12, dtype=np.uint8).reshape(3, 4)
    im = image_message(img, msg.header)
    assert (im.height, im.width, im.step, im.encoding) == (3, 4, 4, "mono8")
    assert bytes(im.data) == img.tobytes() and im.header.frame_id == "optical"
    ev = Events.from_arrays([1, 2], [3, 4], [10, 20], [0, 1])
    data = encode_dvs_event_array(ev, width=8, height=6, stamp_ns=5, frame_id="dvs_frame")
    assert cdr_frame_id(data) == "dvs_frame"
    assert cdr_frame_id(b"\x00\x01") == ""


def test_covariance_and_certificate_messages():
    from cm_bnb_ros.node.messages import (NOT_ESTIMATED, certificate_status,
                                          certificate_values, twist_covariance_message)
    from cm_bnb_ros.node.schedule import Certificate

    r = _solved(3, 1_999_999_999, 2_010_000_000)
    cov = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]]) * 1e-4
    m = twist_covariance_message(r, "optical", cov)
    c = np.asarray(m.twist.covariance).reshape(6, 6)
    np.testing.assert_array_equal(c[3:, 3:], cov)
    np.testing.assert_array_equal(c[:3, :3], np.diag([NOT_ESTIMATED] * 3))
    assert not c[:3, 3:].any() and not c[3:, :3].any()
    assert (m.header.frame_id, m.twist.twist.angular.z) == ("optical", 3.0)
    cert = Certificate(record=r, objective=2.0, certified=True, rel_gap=0.0625, local=r,
                       search=None, changed=False, by_deadline=False, deadline_missed=False,
                       latency_s=0.02)
    st = certificate_status(cert)
    assert [(kv.key, kv.value) for kv in st.values] == list(certificate_values(cert).items())
    assert (st.name, st.hardware_id) == ("gd", "cam")
    v = certificate_values(cert)  # no search: no radius
    assert (v["format"], v["certified_radius"], v["global_certified_radius"]) == ("2", "nan",
                                                                                  "nan")
    # the radius about the published omega (the record's) and about the search's own
    from dataclasses import replace

    search = replace(r, method="bnb-continuous", status="time_limit", certified_radius=1.5)
    v = certificate_values(replace(cert, record=replace(r, certified_radius=2.25),
                                   search=search))
    assert (v["certified_radius"], v["global_certified_radius"]) == ("2.25", "1.5")
    # the loss: flagged, and at least WARN (the window converged: OK otherwise)
    from cm_bnb_ros.node.messages import certificate_level

    assert (v["lost"], v["lost_fraction"], certificate_level(cert)) == ("false", "0.0", 0)
    lossy = replace(cert, record=replace(r, lost_packets=2, lost_ns=1_000_000))
    v = certificate_values(lossy)
    assert (v["lost"], v["lost_packets"], v["lost_ns"]) == ("true", "2", "1000000")
    assert float(v["lost_fraction"]) == pytest.approx(1e6 / (2_010_000_000 - 1_999_999_999))
    assert certificate_level(lossy) == 1 and certificate_status(lossy).level == bytes([1])


@pytest.mark.parametrize("frame_len", range(9))  # every padding of the strings
def test_serialised_outputs_equal_the_message_objects(frame_len):
    """What the node publishes (CDR bytes, published raw) deserialises to the message
    objects of the same window, field for field."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
    from rclpy.serialization import deserialize_message

    from cm_bnb_ros.core.result import Status, WindowResult
    from cm_bnb_ros.node import messages as conv
    from cm_bnb_ros.node.schedule import Certificate

    frame = ("\u00e9" * (frame_len % 3) + "f" * frame_len)[:frame_len]
    r = WindowResult(index=frame_len, start_ns=1_999_999_999, end_ns=2_010_000_000 + frame_len,
                     frame_id=frame, method="m" * frame_len, omega=(0.5, -1.25, np.nan),
                     status=Status.TIME_LIMIT if frame_len % 2 else Status.OPTIMAL, gap=0.125)
    cov = np.arange(1.0, 10.0).reshape(3, 3) * 1e-3 * (frame_len + 1)
    t = deserialize_message(conv.twist_cdr(r, frame), TwistStamped)
    assert repr(t) == repr(conv.twist_message(r, frame))  # repr: omega_z is NaN
    c = deserialize_message(conv.twist_covariance_cdr(r, frame, cov), TwistWithCovarianceStamped)
    assert repr(c) == repr(conv.twist_covariance_message(r, frame, cov))
    for search in (None, r):
        cert = Certificate(record=r, objective=2.0, certified=bool(frame_len % 2),
                           rel_gap=0.0625, local=r, search=search, changed=False,
                           by_deadline=True, deadline_missed=False, latency_s=0.02)
        d = deserialize_message(conv.certificate_cdr(cert), DiagnosticStatus)
        assert d == conv.certificate_status(cert) and len(d.values) > 30


def test_intake_counts_malformed_cdr_and_goes_on(tmp_path):
    from cm_bnb_ros.io.stream import PacketDecoder
    from cm_bnb_ros.node.messages import cdr_frame_id
    from cm_bnb_ros.node.diagnostics import Stats
    from cm_bnb_ros.node.intake import EventIntake

    bag = tmp_path / "b.mcap"
    pk = packets_of(synth_stream(3, 200, seed=4))
    write_bag(bag, pk)
    with open_bag(bag) as b:
        raws = [m[3] for m in b.raw_messages([EVENTS_TOPIC])]
    stats, warned = Stats(), []
    dec = PacketDecoder(EVENTS_TOPIC, skip_bad=True, keep_triggers=False)
    intake = EventIntake(dec, WindowCutter(WINDOW_S), stats, warned.append)
    wins = []
    for k, data in enumerate(raws):
        wins += intake.push(lambda: dec.decode_event_packet_cdr(data), cdr_frame_id(data), k)
        if k == 1:
            assert intake.push(lambda: dec.decode_event_packet_cdr(data[:30]), "", k) == []
    assert stats.malformed == 1 and stats.packets == len(raws) + 1
    assert len(warned) == 1 and "malformed EventPacket CDR" in warned[0], warned
    assert stats.events == sum(len(p) for p in pk)
    assert len(wins) == 2 and all(w.frame_id == "cam_optical" for w, _ in wins)
    # the skipped packet may have held window 0's events: its span, between packet 1's
    # last event and packet 2's first, is that window's loss (issue 23)
    w0, w1 = (w for w, _ in wins)
    assert (w0.lost_packets, w0.lost_ns) == (1, int(pk[2].t.min()) - int(pk[1].t.max()))
    assert "lost" in w0.flags and (w1.lost_packets, w1.lost_ns) == (0, 0)


def test_diagnostics_values_and_level():
    from types import SimpleNamespace

    from diagnostic_msgs.msg import DiagnosticStatus

    from cm_bnb_ros.node.diagnostics import Stats

    s = Stats()
    pool = SimpleNamespace(stats=SimpleNamespace(dropped=0, restarts=1), in_flight=2)
    decoder = SimpleNamespace(n_lost=3, n_dropped=4)
    cutter = SimpleNamespace(report=SimpleNamespace(late_dropped=5))
    kw = dict(pool=pool, decoder=decoder, cutter=cutter, max_in_flight=8, method="gd")
    v = s.values(**kw, calibrated=False)
    assert v["latency_ms_last"] == v["solve_time_ms_last"] == "nan" and v["status_last"] == ""
    # nothing published yet: nan, not 0.000
    assert v["latency_ms_mean"] == v["solve_time_ms_mean"] == v["solve_time_ms_max"] == "nan"
    assert v["omega_last"] == "nan,nan,nan" and v["calibrated"] == "false"
    st = s.status(v, pool_dropped=0, calibrated=False, name="n", hardware_id="/ev")
    assert st.level == DiagnosticStatus.WARN and st.message == \
        "3 packet(s) lost; waiting for the calibration since the last report"
    # latencies (issue 11): from the window's last event to its publication, given apart
    s.add_published(_solved(0, 0, 10, status="time_limit", seconds=0.25), 0.5)
    s.add_published(_solved(1, 10, 20, seconds=0.75), float("nan"))
    s.windows, s.failed = 3, 1
    v = s.values(**kw, calibrated=True)
    assert list(v) == [
        "windows_received", "windows_solved", "windows_dropped",
        "windows_dropped_no_calibration", "windows_failed", "windows_time_limited",
        "queue_depth", "max_in_flight", "packets_received", "packets_malformed",
        "packets_lost", "event_time_jumps", "events_received", "events_outside_sensor", "events_late_dropped",
        "latency_ms_last", "latency_ms_mean", "solve_time_ms_last", "solve_time_ms_mean",
        "solve_time_ms_max", "gap_last", "status_last", "omega_last", "worker_restarts",
        "method", "calibrated", "latency_ms_p95", "deadline_misses",
        "windows_published_at_deadline", "windows_searched", "windows_search_failed",
        "windows_certified", "certificates_published", "certificates_changed",
        "covariance_undefined", "windows_caught_up", "windows_incomplete",
        "windows_published_with_loss"]
    assert v["latency_ms_p95"] == "500.000" and v["deadline_misses"] == "0"
    assert (v["windows_solved"], v["windows_time_limited"], v["queue_depth"]) == ("2", "1", "2")
    assert (v["packets_lost"], v["events_outside_sensor"], v["events_late_dropped"]) == \
        ("3", "4", "5")
    # the mean over the measured latencies only (the second window's is unknown)
    assert v["latency_ms_last"] == "nan" and v["latency_ms_mean"] == "500.000"
    assert (v["solve_time_ms_mean"], v["solve_time_ms_max"]) == ("500.000", "750.000")
    assert v["status_last"] == "converged" and v["omega_last"] == "0.5,-1.25,3"
    assert v["gap_last"] == "0.125" and v["worker_restarts"] == "1"
    st = s.status(v, pool_dropped=2, calibrated=True, name="n", hardware_id="/ev")
    assert st.level == DiagnosticStatus.WARN
    assert st.message == "2 window(s) dropped; 1 window(s) failed since the last report"
    assert [(kv.key, kv.value) for kv in st.values] == list(v.items())
    st = s.status(v, pool_dropped=2, calibrated=True, name="n", hardware_id="/ev")
    assert (st.level, st.message) == (DiagnosticStatus.OK, "ok")  # nothing new since
    assert (st.name, st.hardware_id) == ("n", "/ev")
    # loss: a window published with a loss is counted; an incomplete one, or packets lost
    # since the last report, make it WARN
    from dataclasses import replace

    s.add_published(replace(_solved(2, 20, 30), lost_packets=1, lost_ns=2), 0.01)
    s.incomplete = 1
    decoder.n_lost = 5
    v = s.values(**kw, calibrated=True)
    assert (v["windows_incomplete"], v["windows_published_with_loss"]) == ("1", "1")
    st = s.status(v, pool_dropped=2, calibrated=True, name="n", hardware_id="/ev")
    assert st.level == DiagnosticStatus.WARN and st.message == (
        "2 packet(s) lost; 1 window(s) incomplete (lost events, not published) since the last "
        "report")
    assert s.status(v, pool_dropped=2, calibrated=True, name="n",
                    hardware_id="/ev").level == DiagnosticStatus.OK
    s.time_jumps = 2  # a stream without seq jumped in time twice
    st = s.status(s.values(**kw, calibrated=True), pool_dropped=2, calibrated=True, name="n",
                  hardware_id="/ev")
    assert st.level == DiagnosticStatus.WARN and st.message == (
        "2 jump(s) in the events' time (packets may be lost) since the last report")
    assert dict((kv.key, kv.value) for kv in st.values)["event_time_jumps"] == "2"


def _steady_packets(n: int, period_ns: int, *, skip: range = range(0), slow_from: int = 0):
    """``n`` packets of 50 events every ``period_ns`` (from 1 s; the period doubles from
    packet ``slow_from`` on, 0: never), leaving out the packets in ``skip``."""
    out, t0 = [], 1_000_000_000
    for k in range(n):
        if k not in skip:
            t = t0 + np.linspace(0, period_ns - 1000, 50).astype(np.int64)
            out.append(Events.from_arrays(np.full(50, 10), np.full(50, 20), t, np.zeros(50)))
        t0 += period_ns * (2 if slow_from and k >= slow_from else 1)
    return out


@pytest.mark.parametrize("sequenced", [False, True])
def test_intake_takes_a_jump_in_a_stream_without_seq_as_a_loss(sequenced):
    """A dvs EventArray carries no seq: the 10 packets missing between packets 29 and 40 show
    only as a 10 ms jump in the events' time, and the windows over it carry the loss; a
    stream with seq numbers is judged by them only."""
    from cm_bnb_ros.io.stream import PacketDecoder
    from cm_bnb_ros.node.diagnostics import Stats
    from cm_bnb_ros.node.intake import EventIntake

    stats, warned = Stats(), []
    intake = EventIntake(PacketDecoder("/ev", skip_bad=True), WindowCutter(WINDOW_S), stats,
                         warned.append, sequenced=sequenced)
    wins = [w for p in _steady_packets(100, 1_000_000, skip=range(30, 40))
            for w, _ in intake.push(lambda p=p: p, "cam", 0.0)]
    lossy = [(w.index, w.lost_packets, w.lost_ns) for w in wins if w.lost_packets or w.lost_ns]
    if sequenced:
        assert lossy == [] and stats.time_jumps == 0 and warned == []
        return
    assert stats.time_jumps == 1 and len(warned) == 1, warned
    assert "jump 10.0 ms" in warned[0] and "about 10 packet(s) may be lost" in warned[0]
    # the span runs from packet 29's last event (29.999 ms) to packet 40's first (40 ms):
    # window 2 carries its last microsecond; 30-40 ms lost every event, so no window is cut
    # there: the next one starts where the events resume
    assert lossy == [(2, 10, 1000)], lossy
    assert [w.start_ns - 1_000_000_000 for w in wins[2:4]] == [20_000_000, 40_000_000]
    # a stream that slows down gradually (its period doubling once) is no jump
    stats2 = Stats()
    intake = EventIntake(PacketDecoder("/ev", skip_bad=True), WindowCutter(WINDOW_S), stats2,
                         warned.append, sequenced=False)
    for p in _steady_packets(100, 1_000_000, slow_from=50):
        intake.push(lambda p=p: p, "cam", 0.0)
    assert stats2.time_jumps == 0 and len(warned) == 1


def test_a_packet_arrives_when_the_middleware_received_it():
    """A packet that waited in the subscription's queue arrived when the middleware
    received it (its window's latency and deadline count from then); without a receive
    time, or with one the clocks cannot place (future, over 10 s old), when it is taken.
    The drain yields each waiting message with its info, after the first."""
    from cm_bnb_ros.node.intake import EventIntake, arrival_time

    now, now_ns = 1000.0, 5_000_000_000_000
    assert arrival_time({"received_timestamp": now_ns - 50_000_000}, now, now_ns) == \
        pytest.approx(now - 0.05, abs=1e-9)
    for info in (None, {}, {"received_timestamp": 0}, {"received_timestamp": now_ns + 10},
                 {"received_timestamp": now_ns - 20 * 10**9}):
        assert arrival_time(info, now, now_ns) == now, info
    # the clocks read when not given: a message received just now arrived just now
    t0 = time.monotonic()
    assert t0 - 0.01 <= arrival_time({"received_timestamp": time.time_ns()}) <= time.monotonic()

    class Handle:  # an rclpy subscription handle holding two more raw messages
        def __init__(self):
            self.left = [(b"b", {"received_timestamp": 2}), (b"c", {"received_timestamp": 3})]

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def take_message(self, msg_type, raw):
            assert raw
            return self.left.pop(0) if self.left else None

    class Sub:
        handle, msg_type = Handle(), object

    got = list(EventIntake.waiting(b"a", {"received_timestamp": 1}, Sub(), 16))
    assert got == [(b"a", {"received_timestamp": 1}), (b"b", {"received_timestamp": 2}),
                   (b"c", {"received_timestamp": 3})]
    assert list(EventIntake.waiting(b"a", None, Sub(), 1)) == [(b"a", None)]


def test_a_drain_cut_at_its_limit_dates_the_next_first_message_back(monkeypatch):
    """After a drain that stopped at its limit, the next callback's first message (no info:
    the executor took it) waited in the queue: it gets the arrival of the last message that
    drain took, not the time it is handed over; after a drain that emptied the queue it
    gets the time it is handed over."""
    from cm_bnb_ros.node.intake import EventIntake

    mono, wall = 1000.0, 5_000_000_000_000  # the node's clocks when the messages are taken
    shift = wall - int(mono * 1e9)  # wall - monotonic, ns

    def info(at):  # the middleware received the message at monotonic time `at`
        return {"received_timestamp": int(at * 1e9) + shift}

    class Handle:
        def __init__(self, left):
            self.left = list(left)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def take_message(self, msg_type, raw):
            return self.left.pop(0) if self.left else None

    def sub(*left):
        s = type("Sub", (), {})()
        s.handle, s.msg_type = Handle(left), object
        return s

    intake = EventIntake(None, None, None, print)
    clock = lambda: mono  # noqa: E731
    monkeypatch.setattr(time, "time_ns", lambda: wall)
    # 1 handed over + 2 drained = the limit 3: cut, more were waiting
    got = list(intake.arrivals(b"a", None, sub((b"b", info(999.990)), (b"c", info(999.992))),
                               3, clock))
    assert [d for d, _ in got] == [b"a", b"b", b"c"]
    assert got[0][1] == mono and got[1][1] == pytest.approx(999.990, abs=1e-6)
    assert got[2][1] == pytest.approx(999.992, abs=1e-6)
    # the next callback's first message: dated back to the cut drain's last one
    got = list(intake.arrivals(b"d", None, sub(), 3, clock))
    assert got == [(b"d", pytest.approx(999.992, abs=1e-6))]
    # that drain emptied the queue: the next first message is dated when handed over
    assert list(intake.arrivals(b"e", None, sub(), 3, clock)) == [(b"e", mono)]
    # with its info, a first message keeps its own receive time even after a cut drain
    list(intake.arrivals(b"f", None, sub((b"g", info(999.995)), (b"h", info(999.996))), 3,
                         clock))
    got = list(intake.arrivals(b"i", info(999.997), sub(), 3, clock))
    assert got == [(b"i", pytest.approx(999.997, abs=1e-6))]


# ------------------------------------------------------------------------------- tests
def test_replay_into_node_matches_offline_solve(tmp_path, ros_env):
    ev = synth_stream(6, 400, seed=10)
    pk = packets_of(ev)
    bag = tmp_path / "events.mcap"
    write_bag(bag, pk)
    expected = offline_estimates(pk)
    assert len(expected) == 5  # the last window never completes
    rc, log, twists, diag = run_pipeline(tmp_path, ros_env, bag, rate=0.25)
    assert rc == 0, log
    assert [t[0] for t in twists] == [e[0] for e in expected], log
    for (stamp, frame, omega), (_, want) in zip(twists, expected):
        assert frame == "cam_optical"
        np.testing.assert_allclose(omega, want, rtol=0, atol=1e-9)
    assert diag["windows_solved"] == "5" and diag["windows_dropped"] == "0", diag
    assert diag["windows_failed"] == "0" and diag["packets_malformed"] == "0", diag
    assert diag["queue_depth"] == "0", diag
    # the estimates are close to the true rates (2, -3, 1.5) +- noise
    assert all(np.linalg.norm(o - np.array([2.0, -3.0, 1.5])) < 2.0 for _, _, o in twists)


def test_dvs_input_with_camera_info_topic(tmp_path, ros_env):
    ev = synth_stream(4, 300, seed=50)
    pk = packets_of(ev)
    bag = tmp_path / "dvs.mcap"
    write_bag(bag, pk, dvs=True, camera_info=True)
    expected = offline_estimates(pk)
    rc, log, twists, diag = run_pipeline(
        tmp_path, ros_env, bag, rate=0.25, input_type="dvs", camera_info_topic="/cam/camera_info",
        fx=0.0, fy=0.0, width=0, height=0, frame_id="camera_optical_frame", publish_image=True,
        extra_topics=("/rotation_estimator/image",))
    assert rc == 0, log
    with open_bag(tmp_path / "out.mcap") as b:
        images = [m.message for m in b.messages(["/rotation_estimator/image"])]
    assert len(images) == len(expected)
    assert all((im.width, im.height, im.encoding, im.step) == (128, 96, "mono8", 128) for im in images)
    assert all(len(im.data) == 128 * 96 and im.data.max() == 255 for im in images)
    assert "calibration from /cam/camera_info: 128x96" in log
    assert [t[0] for t in twists] == [e[0] for e in expected], log
    for (_, frame, omega), (_, want) in zip(twists, expected):
        assert frame == "camera_optical_frame"
        np.testing.assert_allclose(omega, want, rtol=0, atol=1e-9)
    assert diag["windows_dropped"] == "0" and diag["calibrated"] == "true", diag


def test_malformed_packets_are_counted_and_skipped(tmp_path, ros_env):
    ev = synth_stream(5, 300, seed=20)
    pk = packets_of(ev)
    bag = tmp_path / "bad.mcap"
    n_bad = write_bag(bag, pk, bad_after={1, 5, 9}, bad_cdr_after={3, 11})
    expected = offline_estimates(pk)
    # on rclpy's Python executor (the other tests run the default EventsExecutor)
    rc, log, twists, diag = run_pipeline(tmp_path, ros_env, bag, rate=0.25,
                                         executor="single_threaded")
    assert rc == 0, log
    assert diag["packets_malformed"] == str(n_bad), diag
    assert "malformed packet skipped" in log and "malformed EventPacket CDR" in log
    assert [t[0] for t in twists] == [e[0] for e in expected], log
    for (_, _, omega), (_, want) in zip(twists, expected):
        np.testing.assert_allclose(omega, want, rtol=0, atol=1e-9)


def test_flood_triggers_drop_policy(tmp_path, ros_env):
    ev = synth_stream(40, 400, seed=30)
    pk = packets_of(ev)
    bag = tmp_path / "flood.mcap"
    write_bag(bag, pk)
    cutter = WindowCutter(WINDOW_S)
    n_windows = sum(len(cutter.push(p)) for p in pk)
    # a first solve of 50 ms (a BnB stopped by its time limit) for windows every 10 ms: the
    # real-time local path (a few ms on these windows) would keep up
    rc, log, twists, diag = run_pipeline(tmp_path, ros_env, bag, rate=1.0, max_in_flight=2,
                                         drop_policy="drop_oldest", sig=signal.SIGTERM,
                                         method="bnb", time_limit_s=0.05,
                                         diagnostics_period_s=DIAG_PERIOD_S)
    assert rc == 0, log
    # a node behind its packets still publishes /diagnostics once a period: rclpy's
    # EventsExecutor may dispatch a due timer once per poll-timer reset (TimerGuard). The
    # last message is the shutdown's own, at any time
    stamps = diagnostics_stamps(tmp_path / "out.mcap")[:-1]
    assert len(stamps) >= 3, stamps
    assert min(np.diff(stamps)) >= 0.5 * DIAG_PERIOD_S - 1e-3, np.diff(stamps)
    dropped = int(diag["windows_dropped"])
    solved = int(diag["windows_solved"])
    received = int(diag["windows_received"])
    # every packet arrives on loopback; should the middleware drop one under load, the
    # decoder counts it from the sequence numbers
    assert received == n_windows or int(diag["packets_lost"]) > 0, diag
    assert dropped > 0 and solved > 0, diag
    assert solved + dropped + int(diag["windows_failed"]) == received, diag
    assert diag["queue_depth"] == "0", diag
    assert len(twists) == solved
    # the first 10 drops are logged, then every 100th (intake.worth_logging)
    assert log.count("dropped (") == sum(1 for k in range(1, dropped + 1) if k <= 10 or k % 100 == 0)
    stamps = [t[0] for t in twists]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


@pytest.mark.parametrize("override, needle", [
    (["-p", "method:=nope"], "parameter 'method'"),
    (["-p", "window_s:=50.0"], "parameter 'window_s' = 50.0 is out of range"),
    (["-p", "pool_size:=64", "-p", "max_in_flight:=64"], "pool_size * numba_threads"),
    (["-p", "fx:=0.0"], "no calibration"),
    (["-p", "deadline_s:=-1.0"], "parameter 'deadline_s' = -1.0 is out of range [0, 3600]"),
    (["-p", "global_method:=cmbnb"], "parameter 'global_method' must be one of"),
    (["-p", "method:=bnb", "-p", "global_method:=bnb-continuous"],
     "parameter 'global_method' must be 'none' when method is 'bnb'"),
    (["-p", "global_time_limit_s:=0.0"], "parameter 'global_time_limit_s' = 0.0 is out of range"),
    (["-p", f"pool_size:={available_cores()}", "-p", "max_in_flight:=256", "-p",
      "global_method:=bnb-continuous", "-p", "global_workers:=1"],
     "(pool_size + global_workers) * numba_threads"),
])
def test_bad_parameters_exit_nonzero(tmp_path, ros_env, override, needle):
    pf = params_file(tmp_path)
    r = subprocess.run([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args",
                        "--params-file", str(pf), *override], env=ros_env, cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert needle in r.stderr + r.stdout


_LATCHED_SUBSCRIBER = """
import sys, time, rclpy
from geometry_msgs.msg import TwistStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
rclpy.init()
nodes = [rclpy.create_node(name) for name in ("latched_listener", "plain_listener")]
for n, durability in zip(nodes, (DurabilityPolicy.TRANSIENT_LOCAL, DurabilityPolicy.VOLATILE)):
    n.create_subscription(TwistStamped, sys.argv[1], lambda m: None, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=durability))
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    for n in nodes:
        rclpy.spin_once(n, timeout_sec=0.05)
"""


def test_incompatible_subscriber_of_an_output_is_warned_once(tmp_path, ros_env):
    """The output publishers have no middleware event handlers (a cost per executor
    wake-up); the node's 1 s check warns about an incompatible subscriber instead."""
    node = start_node(tmp_path, ros_env)
    try:
        node.wait_for("ready:", 90)
        listener = subprocess.run([PY, "-c", _LATCHED_SUBSCRIBER, TWIST_TOPIC, "4"],
                                  env=ros_env, cwd=REPO, capture_output=True, text=True,
                                  timeout=60)
        assert listener.returncode == 0, listener.stderr
        assert node.stop(60) == 0
        log = node.text()
    finally:
        node.kill()
    lines = [ln for ln in log.splitlines() if "requests a QoS incompatible" in ln]
    assert len(lines) == 1, log
    assert "/latched_listener" in lines[0] and TWIST_TOPIC in lines[0]
    assert "transient local" in lines[0].lower() and "plain_listener" not in log, lines[0]


def test_no_camera_info_in_time_exits_1(tmp_path, ros_env):
    pf = params_file(tmp_path, camera_info_topic="/nobody/camera_info", camera_info_timeout_s=1.0)
    r = subprocess.run([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args",
                        "--params-file", str(pf)], env=ros_env, cwd=REPO, capture_output=True,
                       text=True, timeout=90)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "no sensor_msgs/CameraInfo on /nobody/camera_info within 1 s" in r.stderr + r.stdout


def test_replay_record_round_trip_keeps_types_and_bytes(tmp_path, ros_env):
    ev = synth_stream(2, 200, seed=40)
    pk = packets_of(ev)
    bag = tmp_path / "src.mcap"
    write_bag(bag, pk, camera_info=True)
    out = tmp_path / "copy.mcap"
    rec = start_record(tmp_path, ros_env, out, [EVENTS_TOPIC, "/cam/camera_info"])
    try:
        # the recorder subscribes when it sees the replay's publishers: replay waits for it
        began = time.time_ns()
        r = subprocess.Popen([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag), "--rate", "0.5",
                              "--start-delay", "1.5", "--wait-subscribers", "1", "--wait-timeout", "60"],
                             env=ros_env, cwd=REPO, stderr=subprocess.PIPE, text=True)
        _, err = r.communicate(timeout=90)
        ended = time.time_ns()
        assert r.returncode == 0, err
        time.sleep(0.5)
        assert rec.stop(30) == 0, rec.text()
    finally:
        rec.kill()
    with open_bag(out) as b:  # stamped when received: while the replay ran, in order
        for topic in (EVENTS_TOPIC, "/cam/camera_info"):
            stamps = [m.timestamp_ns for m in b.raw_messages([topic])]
            assert stamps and began < stamps[0] and stamps[-1] < ended, (topic, began, stamps, ended)
            assert stamps == sorted(stamps), topic
    with open_bag(bag) as a, open_bag(out) as b:
        assert ({t.name: t.msgtype for t in a.topics.values()}
                == {t.name: t.msgtype for t in b.topics.values()})
        src = {}
        for m in a.raw_messages():
            src.setdefault(m.topic, []).append(bytes(m.data))
        dst = {}
        for m in b.raw_messages():
            dst.setdefault(m.topic, []).append(bytes(m.data))
    # The middleware pads serialised payloads to a multiple of 4 bytes; rosbags does not.
    for topic in ("/cam/camera_info", EVENTS_TOPIC):
        assert len(dst[topic]) == len(src[topic]), topic
        for a_, b_ in zip(src[topic], dst[topic]):
            assert b_[:len(a_)] == a_ and set(b_[len(a_):]) <= {0} and len(b_) - len(a_) < 4


@pytest.mark.requires_shared
def test_replay_converts_a_ros1_bag(tmp_path, ros_env, shared):
    """A ROS 1 bag is converted to ROS 2 messages: the recording decodes to the same events
    as the rosbag2 copy of the same recording."""
    from cm_bnb_ros.io.bags import read_events

    src = shared / "data" / "upstream" / "event_camera_py"
    out = tmp_path / "ros1.mcap"
    rec = start_record(tmp_path, ros_env, out, ["/event_camera/events"])
    try:
        r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(src / "test_events_1.bag"),
                            "--rate", "2", "--start-delay", "1.5", "--wait-subscribers", "1",
                            "--wait-timeout", "60"], env=ros_env, cwd=REPO, capture_output=True,
                           text=True, timeout=90)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        assert rec.stop(30) == 0, rec.text()
    finally:
        rec.kill()
    want = read_events(src / "test_events_1")[0]
    got = read_events(out)[0]
    assert len(got) == len(want) == 343474 and got.equals(want)
    with open_bag(out) as b:
        first = next(b.messages()).message
    assert first.encoding == "evt3" and first.header.frame_id == "0293" and first.seq == 5590


def test_replay_converts_ros1_dvs_and_imu(tmp_path, ros_env):
    """ROS 1 dvs_msgs/EventArray (fast path) and sensor_msgs/Imu (field by field)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    store = get_typestore(Stores.ROS1_NOETIC)
    register_event_types(store, ros1=True)
    T = store.types
    Hdr, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    src = tmp_path / "ros1.bag"
    with Writer(src) as w:
        ce = w.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        ci = w.add_connection("/dvs/imu", "sensor_msgs/msg/Imu", typestore=store)
        for k in range(4):
            stamp = Time(sec=10, nanosec=k * 1_000_000)
            evs = [T["dvs_msgs/msg/Event"](x=k + i, y=2 * i, ts=Time(sec=10, nanosec=k * 1_000_000 + i),
                                           polarity=bool(i % 2)) for i in range(20)]
            m = T["dvs_msgs/msg/EventArray"](header=Hdr(seq=k, stamp=stamp, frame_id="dvs"),
                                             height=180, width=240, events=evs)
            w.write(ce, 10 * 10**9 + k * 10**6, store.serialize_ros1(m, ce.msgtype))
            imu = T["sensor_msgs/msg/Imu"](
                header=Hdr(seq=k, stamp=stamp, frame_id="imu"), orientation=Quat(x=0, y=0, z=0, w=1),
                orientation_covariance=np.zeros(9), angular_velocity=Vec(x=0.1 * k, y=0, z=0),
                angular_velocity_covariance=np.zeros(9), linear_acceleration=Vec(x=0, y=0, z=9.8),
                linear_acceleration_covariance=np.arange(9.0))
            w.write(ci, 10 * 10**9 + k * 10**6 + 1, store.serialize_ros1(imu, ci.msgtype))
    out = tmp_path / "ros2.mcap"
    rec = start_record(tmp_path, ros_env, out, ["/dvs/events", "/dvs/imu"])
    try:
        r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(src), "--start-delay", "1.5",
                            "--wait-subscribers", "1", "--wait-timeout", "60"], env=ros_env, cwd=REPO,
                           capture_output=True, text=True, timeout=90)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        assert rec.stop(30) == 0, rec.text()
    finally:
        rec.kill()
    with open_bag(out) as b:
        assert not b.is_ros1
        msgs = {}
        for m in b.messages():
            msgs.setdefault(m.topic, []).append(m.message)
    ev, imu = msgs["/dvs/events"], msgs["/dvs/imu"]
    assert len(ev) == len(imu) == 4
    assert ev[2].header.frame_id == "dvs" and ev[2].header.stamp.nanosec == 2_000_000
    e = ev[2].events[3]
    assert (e.x, e.y, e.ts.sec, e.ts.nanosec, e.polarity) == (5, 6, 10, 2_000_003, True)
    assert imu[3].angular_velocity.x == pytest.approx(0.3) and imu[3].header.frame_id == "imu"
    np.testing.assert_array_equal(imu[1].linear_acceleration_covariance, np.arange(9.0))
