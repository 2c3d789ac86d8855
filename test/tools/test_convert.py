"""Tests of ``cm-bnb convert`` (issue 12): the Event Camera Dataset's text form, and
dvs_msgs / EventPacket bags, into rosbag2 MCAP that ``cm-bnb estimate`` and the node read.

Synthetic inputs are written in tmp_path (bag_factory's dataset folder; ROS 1 and ROS 2
dvs_msgs bags written with rosbags); the real windows of ../shared/data/real are used
where present. Every conversion is checked by decoding what it wrote (x, y, t to the
microsecond, p exactly), and estimate's records from a converted bag are compared with
those from the text it came from.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_factory import OMEGAS, WINDOW_S, write_ecd
from conftest import REPO_ROOT, requires_shared, shared_dir

from cm_bnb_ros.io.bags import open_bag, read_events
from cm_bnb_ros.io.camera_info import camera_from_info
from cm_bnb_ros.io.ecd import read_calib_txt, read_events_txt
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.groundtruth import AngularVelocitySamples
from cm_bnb_ros.io.msgs import register_event_types
from cm_bnb_ros.io.results import read_results_mcap
from cm_bnb_ros.io.stream import PacketDecoder
from cm_bnb_ros.io.text_tables import read_timed_table
from cm_bnb_ros.tools.cli import run_captured

GD = ["--method", "gd", "--t-ref", "middle", "--window", str(WINDOW_S)]
REAL = ["stppp_dynamic_rotation", "stppp_shapes_rotation", "eventemin_poster_6dof",
        "eventemin_poster_translation"]


def convert(*argv: Any) -> dict:
    rc, out, err = run_captured(["convert", *argv, "--json"])
    assert rc == 0, err
    assert "Traceback" not in err
    return json.loads(out)


def estimate_records(*argv: Any) -> list[dict]:
    out = Path(argv[-1])
    rc, _out, err = run_captured(["estimate", *argv[:-1], "--out", out, "--quiet", "--json"])
    assert rc == 0, err
    recs = []
    for r in read_results_mcap(out):
        d = r.to_dict()
        d.pop("seconds")
        recs.append(json.dumps(d, sort_keys=True, default=str))
    return recs


def us(t_ns: np.ndarray) -> np.ndarray:
    """Nanoseconds rounded to the nearest microsecond (halves up), as convert rounds."""
    return (t_ns + 500) // 1000


def same_events(a: Events, b: Events) -> bool:
    return (np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y) and np.array_equal(a.p, b.p)
            and np.array_equal(us(a.t), us(b.t)))


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("convert")


@pytest.fixture(scope="module")
def ecd(work) -> Path:
    return write_ecd(work / "ecd")


# ============================================================================ text form
@pytest.mark.parametrize("encoding", ["evt3", "dvs"])
def test_dataset_folder_to_mcap_and_estimate_gives_the_same_records(ecd, work, encoding):
    out = work / f"syn_{encoding}.mcap"
    s = convert(ecd, out, "--encoding", encoding, "--gt", ecd / "gt_omega.txt")
    topic = "/event_camera/events" if encoding == "evt3" else "/dvs/events"
    assert s["events_topic"] == topic and s["events"] == 4 * 300 and out.is_file()
    assert s["rounded_to_us"] == 0 and not s["reordered"] and s["time_base_ns"] == 0
    assert set(s["messages"]) == {"/camera_info", "/ground_truth/twist", topic}
    text = read_events_txt(ecd / "events.txt")
    ev, rep = read_events(out)
    assert ev.equals(text)  # whole microseconds: exactly the text's events
    assert rep.n_bad == 0 and (rep.width, rep.height) == (64, 48)
    with open_bag(out) as bag:
        pk = [m.message for m in bag.messages([topic])]
        info = next(bag.messages(["/camera_info"])).message
        assert info.header.frame_id == "camera" and info.distortion_model == "plumb_bob"
    assert camera_from_info(info) == read_calib_txt(ecd / "calib.txt")
    # packets of 4 ms from the first event, stamped with their first event (as simulated)
    d = PacketDecoder(topic, skip_bad=True)
    parts = [d.decode(p) for p in pk]
    t0 = int(text.t[0])
    for p, part in zip(pk, parts):
        assert p.header.stamp.sec * 10**9 + p.header.stamp.nanosec == int(part.t[0])
        assert len(set(((part.t - t0) // 4_000_000).tolist())) == 1
    assert len(pk) == len(set(((text.t - t0) // 4_000_000).tolist()))
    # the node's own decoding (PacketDecoder, camera_from_info) reads it the same way
    assert Events.concatenate(parts).equals(text) and not d.errors
    if encoding == "evt3":
        assert [p.seq for p in pk] == list(range(len(pk))) and {p.time_base for p in pk} == {0}
    a = estimate_records(ecd, *GD, work / f"text_{encoding}.mcap")
    b = estimate_records(out, *GD, work / f"bag_{encoding}.mcap")
    assert len(a) == len(OMEGAS) and a == b
    # the ground truth: the text file's samples, to the nanosecond and bit
    t_ns, w = read_timed_table(ecd / "gt_omega.txt", ("t", "wx", "wy", "wz"), "gt")
    with open_bag(out) as bag:
        tw = [m.message for m in bag.messages(["/ground_truth/twist"])]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in tw] == t_ns.tolist()
    assert np.array_equal([[m.twist.angular.x, m.twist.angular.y, m.twist.angular.z]
                           for m in tw], w)


def test_events_txt_with_calib_and_ground_truth_files(ecd, work):
    gt = work / "groundtruth.txt"
    t0 = 2_000_000_000
    q = [(0.0, 0.0, math.sin(0.01 * k), math.cos(0.01 * k)) for k in range(30)]
    gt.write_text("".join(f"{(t0 + k * 5_000_000) / 1e9:.9f} {0.1 * k} 0 1 {q[k][0]!r} "
                          f"{q[k][1]!r} {q[k][2]!r} {q[k][3]!r}\n" for k in range(30)))
    imu = work / "imu.txt"
    imu.write_text("".join(f"{(t0 + k * 1_000_000) / 1e9:.9f} 0 0 9.81 0.1 0.2 {0.01 * k!r}\n"
                           for k in range(100)))
    out = work / "with_gt"  # not *.mcap: a rosbag2 folder
    s = convert(ecd / "events.txt", "--calib", ecd / "calib.txt", "--gt", gt, "--gt", imu, out)
    assert (out / "metadata.yaml").is_file()
    assert s["messages"]["/ground_truth/pose"] == 30 and s["messages"]["/imu"] == 100
    a = AngularVelocitySamples.from_bag_poses(out, "/ground_truth/pose", step=2)
    b = AngularVelocitySamples.from_groundtruth_txt(gt, step=2)
    assert np.array_equal(a.t_ns, b.t_ns) and np.array_equal(a.omega, b.omega)
    c = AngularVelocitySamples.from_bag_imu(out, "/imu")
    d = AngularVelocitySamples.from_imu_txt(imu)
    assert np.array_equal(c.t_ns, d.t_ns) and np.array_equal(c.omega, d.omega)
    with open_bag(out) as bag:
        first = next(bag.messages())
        assert first.topic == "/camera_info"  # before anything else, for a replay's subscribers
        pose = next(bag.messages(["/ground_truth/pose"])).message
        assert pose.header.frame_id == "world" and pose.pose.position.x == 0.0


def test_sub_microsecond_times_are_rounded_and_reported(ecd, work):
    lines = (ecd / "events.txt").read_text().splitlines()
    noisy = work / "noisy"
    noisy.mkdir()
    (noisy / "calib.txt").write_text((ecd / "calib.txt").read_text())
    # the dataset's 9-digit seconds: float noise of a nanosecond either way
    out_lines = []
    for k, line in enumerate(lines):
        t, rest = line.split(" ", 1)
        ns = int(t.replace(".", "")) + (1 if k % 3 == 1 else -1 if k % 3 == 2 else 0)
        out_lines.append(f"{ns // 10**9}.{ns % 10**9:09d} {rest}")
    (noisy / "events.txt").write_text("\n".join(out_lines) + "\n")
    rc, out, err = run_captured(["convert", noisy, work / "noisy.mcap"])
    assert rc == 0, err
    assert out.startswith(f"wrote {work / 'noisy.mcap'} (") and "1200 events" in out
    assert err == "cm-bnb convert: 800 event time(s) rounded to the microsecond\n"
    assert read_events(work / "noisy.mcap")[0].equals(read_events_txt(ecd / "events.txt"))


# ================================================================================ bags
def _dvs_bag(path: Path, ros1: bool, ev: Events) -> Path:
    """A dvs_msgs bag (ROS 1 .bag or ROS 2 sqlite3) of ``ev`` in arrays of 50 events, with
    CameraInfo and Imu topics."""
    from rosbags.rosbag1 import Writer as W1
    from rosbags.rosbag2 import Writer as W2
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    register_event_types(ts, ros1=ros1)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]

    def hdr(t: int, frame: str = "davis") -> Any:
        h = dict(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)
        return T["std_msgs/msg/Header"](**(h | {"seq": 0} if ros1 else h))

    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    info = dict(header=hdr(int(ev.t[0])), height=180, width=240, distortion_model="plumb_bob",
                binning_x=0, binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    cal = dict(D=np.array([-0.3, 0.1, 0.0, 0.0, 0.0]), K=np.array([200.0, 0, 120, 0, 201, 90, 0, 0, 1]),
               R=np.eye(3).ravel(), P=np.array([200.0, 0, 120, 0, 0, 201, 90, 0, 0, 0, 1, 0]))
    info |= cal if ros1 else {k.lower(): v for k, v in cal.items()}
    V = T["geometry_msgs/msg/Vector3"]
    with (W1(path) if ros1 else W2(path, version=8)) as w:
        ce = w.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=ts)
        ci = w.add_connection("/dvs/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        cm = w.add_connection("/dvs/imu", "sensor_msgs/msg/Imu", typestore=ts)
        w.write(ci, int(ev.t[0]), ser(T["sensor_msgs/msg/CameraInfo"](**info),
                                      "sensor_msgs/msg/CameraInfo"))
        for k in range(5):
            t = int(ev.t[0]) + k * 1_000_000
            imu = T["sensor_msgs/msg/Imu"](
                header=hdr(t, "imu"), orientation=T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=np.zeros(9),
                angular_velocity=V(x=0.1 * k, y=0.2, z=0.3), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=V(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9))
            w.write(cm, t, ser(imu, "sensor_msgs/msg/Imu"))
        for a in range(0, len(ev), 50):
            part = ev[a:a + 50]
            msg = T["dvs_msgs/msg/EventArray"](header=hdr(int(part.t[0])), height=180, width=240,
                                               events=[T["dvs_msgs/msg/Event"](
                                                   x=int(x), y=int(y), polarity=bool(p),
                                                   ts=Time(sec=int(t) // 10**9, nanosec=int(t) % 10**9))
                                                   for x, y, t, p in zip(part.x, part.y, part.t, part.p)])
            w.write(ce, int(part.t[0]), ser(msg, "dvs_msgs/msg/EventArray"))
    return path


def _some_events(n: int = 1000, start_ns: int = 1_468_939_993_000_000_000) -> Events:
    """Unix-epoch times (like the dataset's own bags) with nanosecond parts."""
    rng = np.random.default_rng(4)
    t = start_ns + np.sort(rng.integers(0, 50_000_000, n))
    return Events.from_arrays(rng.integers(0, 240, n), rng.integers(0, 180, n), t,
                              rng.integers(0, 2, n))


@pytest.mark.parametrize("ros1", [True, False])
def test_dvs_bag_to_evt3_and_back_keeps_every_event(work, ros1):
    ev = _some_events()
    src = _dvs_bag(work / ("dvs.bag" if ros1 else "dvs2"), ros1, ev)
    e3 = work / f"e3_{ros1}.mcap"
    s = convert(src, e3, "--encoding", "evt3")
    assert s["events"] == 1000 and s["rounded_to_us"] > 0
    assert s["time_base_ns"] == 1_468_939_993_000_000_000  # Unix-epoch stamps: whole seconds
    assert s["messages"]["/dvs/camera_info"] == 1 and s["messages"]["/dvs/imu"] == 5
    back = work / f"back_{ros1}.mcap"
    s2 = convert(e3, back, "--encoding", "dvs")
    assert s2["events_topic"] == "/dvs/events" and s2["rounded_to_us"] == 0
    again = work / f"again_{ros1}.mcap"
    convert(back, again, "--encoding", "evt3")
    orig = read_events(src)[0]
    for p in (e3, back, again):
        got = read_events(p)[0]
        assert same_events(got, orig), p
        assert np.array_equal(got.t, us(orig.t) * 1000)
    with open_bag(src) as a, open_bag(e3) as b:
        ca = camera_from_info(next(a.messages(["/dvs/camera_info"])).message)
        mb = next(b.messages(["/dvs/camera_info"])).message
        assert camera_from_info(mb) == ca and mb.header.frame_id == "davis"
        ia = [m.message.angular_velocity.x for m in a.messages(["/dvs/imu"])]
        ib = [m.message.angular_velocity.x for m in b.messages(["/dvs/imu"])]
        assert ia == ib and len(ib) == 5
        pk = next(b.messages(["/event_camera/events"])).message
        assert pk.header.frame_id == "davis" and pk.encoding == "evt3"


def test_a_bag_whose_other_topic_cannot_be_converted_is_noted(work):
    from rosbags.rosbag1 import Writer as W1
    from rosbags.typesys import Stores, get_typestore

    src = work / "odd.bag"
    ev = _some_events(200)
    _dvs_bag(work / "base_odd.bag", True, ev)
    ts = get_typestore(Stores.ROS1_NOETIC)
    register_event_types(ts, ros1=True)
    ts.register({"my_pkg/msg/Odd": ([], [("Value", (1, ("int32", 0)))])})
    with open_bag(work / "base_odd.bag") as bag, W1(src) as w:
        conns = {}
        for c in bag.connections:
            conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=bag.typestore)
        odd = w.add_connection("/odd", "my_pkg/msg/Odd", typestore=ts)
        for m in bag.raw_messages():
            w.write(conns[m.topic], m.timestamp_ns, bytes(m.data))
        w.write(odd, int(ev.t[0]), ts.serialize_ros1(ts.types["my_pkg/msg/Odd"](Value=3),
                                                     "my_pkg/msg/Odd"))
    rc, out, err = run_captured(["convert", src, work / "odd.mcap"])
    assert rc == 0, err
    assert "topic /odd (my_pkg/msg/Odd) left out: it cannot be converted to ROS 2" in err
    assert "/odd" not in json.loads(run_captured(["convert", src, work / "odd2.mcap",
                                                  "--json"])[1])["messages"]


# ============================================================================ real data
@requires_shared
@pytest.mark.parametrize("name", REAL)
def test_real_windows_keep_every_event_to_the_microsecond(work, name):
    folder = shared_dir() / "data" / "real" / name
    text = read_events_txt(folder / "events.txt")
    out = work / f"{name}.mcap"
    s = convert(folder, out)
    assert s["events"] == len(text) and s["kind"] == "text"
    ev, rep = read_events(out)
    assert np.array_equal(ev.x, text.x) and np.array_equal(ev.y, text.y)
    assert np.array_equal(ev.p, text.p) and np.array_equal(ev.t, us(text.t) * 1000)
    assert int(np.abs(ev.t - text.t).max()) <= 500  # the dataset's times are microseconds
    n_omega = sum(1 for line in (folder / "gt_omega_window.txt").read_text().splitlines()
                  if line.strip() and not line.startswith("#"))
    assert s["messages"]["/ground_truth/twist"] == n_omega > 0
    if (folder / "groundtruth.txt").is_file():
        assert s["messages"]["/ground_truth/pose"] > 1000
        a = AngularVelocitySamples.from_bag_poses(out, "/ground_truth/pose", step=2)
        b = AngularVelocitySamples.from_groundtruth_txt(folder / "groundtruth.txt", step=2)
        assert np.array_equal(a.t_ns, b.t_ns) and np.array_equal(a.omega, b.omega)
    back = work / f"{name}_dvs.mcap"
    convert(out, back, "--encoding", "dvs")
    assert read_events(back)[0].equals(ev)


@requires_shared
def test_real_window_estimates_equal_those_of_its_text(work):
    folder = shared_dir() / "data" / "real" / "stppp_dynamic_rotation"
    out = work / "real_dyn.mcap"
    convert(folder, out)
    # the text with its times rounded to the microsecond, as the bag holds them
    rounded = work / "dyn_us"
    rounded.mkdir()
    (rounded / "calib.txt").write_text((folder / "calib.txt").read_text())
    text = read_events_txt(folder / "events.txt")
    t_us = us(text.t)
    (rounded / "events.txt").write_text("".join(
        f"{t // 10**6}.{t % 10**6:06d}000 {x} {y} {p}\n"
        for t, x, y, p in zip(t_us.tolist(), text.x.tolist(), text.y.tolist(), text.p.tolist())))
    args = ["--method", "gd", "--window", "0.005", "--max-events", "2000"]
    a = estimate_records(rounded, *args, work / "dyn_text.mcap")
    b = estimate_records(out, *args, work / "dyn_bag.mcap")
    assert len(a) == 4 and a == b


# ============================================================================== errors
def _one_line_error(argv: list, *needles: str) -> str:
    rc, out, err = run_captured(["convert", *argv])
    assert rc == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("cm-bnb convert: error: "), err
    assert "Traceback" not in err and out == ""
    for n in needles:
        assert n in err, err
    return err


def test_bad_inputs_give_one_line_errors_and_write_nothing(ecd, work, tmp_path):
    out = tmp_path / "o.mcap"
    nocal = tmp_path / "nocal"
    nocal.mkdir()
    (nocal / "events.txt").write_text((ecd / "events.txt").read_text())
    _one_line_error([nocal, out], "no calibration", "calib.txt does not exist", "--calib")
    _one_line_error([ecd / "events.txt", "--calib", tmp_path / "nope.txt", out], "nope.txt")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "calib.txt").write_text((ecd / "calib.txt").read_text())
    lines = (ecd / "events.txt").read_text().splitlines()
    (bad / "events.txt").write_text("\n".join(lines[:10] + ["2.0001 x 3 1"] + lines[10:]) + "\n")
    _one_line_error([bad, out], "line 11", "column x is 'x', not a number")
    (bad / "events.txt").write_text("\n".join(["-5.0 3 4 1"] + lines) + "\n")
    _one_line_error([bad, out], "event 0 is at -5000000000 ns, outside a ROS time stamp's range")
    _one_line_error([ecd, out, "--encoding", "evt2"], "invalid choice: 'evt2'")
    out.write_bytes(b"keep")
    _one_line_error([ecd, out], "exists", "--overwrite")
    assert out.read_bytes() == b"keep"
    _one_line_error([tmp_path / "missing", tmp_path / "x.mcap"], "no such input")
    _one_line_error([REPO_ROOT / "bags" / "sim_fast_dense.mcap", tmp_path / "y.mcap", "--gt",
                     ecd / "gt_omega.txt"],
                    "--gt is for the dataset's text form")
    small = tmp_path / "small"
    small.mkdir()
    (small / "events.txt").write_text((ecd / "events.txt").read_text())
    (small / "calib.txt").write_text("80 80 31.5 23.5 0 0 0 0 0\n32 24\n")
    _one_line_error([small, tmp_path / "z.mcap"], "outside the 32x24 image")
    _one_line_error([ecd, tmp_path / "w.mcap", "--packet-ms", "0"], "--packet-ms")
    _one_line_error([ecd, tmp_path / "v.mcap", "--topic", "events"], "--topic")
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".mcap" or
                       p.name.startswith("."))
    assert leftovers == ["o.mcap"]  # nothing else written, no temporary folder left


def test_readme_documents_convert():
    text = (REPO_ROOT / "README.md").read_text()
    sim = text.index("## Simulated recordings: `cm-bnb simulate`")
    conv = text.index("## Converting recordings: `cm-bnb convert`")
    nxt = text.index("\n## ", sim + 10)
    assert nxt + 1 == conv  # the section right after cm-bnb simulate
    _, help_text, _ = run_captured(["convert", "--help"])
    assert "--encoding {evt3,dvs}" in help_text and "--gt FILE" in help_text
