"""Tests of cm_bnb_ros.io.ecd (Event Camera Dataset text files), cm_bnb_ros.io.text_tables
and cm_bnb_ros.io.groundtruth (angular velocity samples and their readers), with every
error path (the samples as a function of time: test/tools/test_scoring.py)."""

from __future__ import annotations

from decimal import Decimal
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from conftest import requires_shared, shared_dir

from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel
from cm_bnb_ros.errors import BagError, ConfigError, InputError
from cm_bnb_ros.io.ecd import (
    read_calib_txt,
    read_events_txt,
    read_groundtruth_txt,
    read_imu_txt,
)
from cm_bnb_ros.io.groundtruth import AngularVelocitySamples as Samples
from cm_bnb_ros.io.text_tables import read_timed_table


def real(*parts: str) -> Path:
    return shared_dir() / "data" / "real" / Path(*parts)


def write(tmp_path: Path, text: str | bytes, name: str = "f.txt") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


# ================================================================================ events
def test_read_events_txt_values_comments_and_exact_ns(tmp_path: Path) -> None:
    p = write(tmp_path, "\ufeff# t x y p\n29.693900000 187 9 0\n\n"
                        "29.693901001 216 123 1  # trailing comment\n   \n0.000000001 0 0 1\n")
    ev = read_events_txt(p)
    assert ev.t.tolist() == [29_693_900_000, 29_693_901_001, 1]
    assert ev.x.tolist() == [187, 216, 0] and ev.y.tolist() == [9, 123, 0]
    assert ev.p.tolist() == [0, 1, 1]
    assert (ev.x.dtype, ev.y.dtype, ev.t.dtype, ev.p.dtype) == (
        np.uint16, np.uint16, np.int64, np.int8)


def test_time_conversion_is_exact_on_both_paths(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    secs = rng.integers(0, 1_999_999, 2000)
    nanos = rng.integers(0, 10**9, 2000)
    lines = [f"{s}.{n:09d} 1 2 1" for s, n in zip(secs, nanos)]
    ev = read_events_txt(write(tmp_path, "\n".join(lines) + "\n"))
    assert ev.t.tolist() == [int(s) * 10**9 + int(n) for s, n in zip(secs, nanos)]
    # Unix-epoch seconds: beyond float64's nanosecond resolution, parsed as decimals
    big = ["1700000000.123456789 1 2 0", "1700000000.000000001 1 2 0",
           "1700000000.0000000025 1 2 0", "1700000000.5 3 4 1"]
    ev = read_events_txt(write(tmp_path, "\n".join(big), "big.txt"))
    assert ev.t.tolist() == [1_700_000_000_123_456_789, 1_700_000_000_000_000_001,
                             1_700_000_000_000_000_002, 1_700_000_000_500_000_000]
    assert float(Decimal("1700000000.123456789")) * 1e9 != 1_700_000_000_123_456_789


@pytest.mark.parametrize("text, match", [
    ("", "no data"),
    ("# only a comment\n\n", "no data"),
    ("0.1 1 2 0\n0.2 1 2\n", "line 2: expected 4 columns, got 3"),
    ("0.1 1 2 0\n0.2 1 2 0 5\n", "line 2: expected 4 columns, got 5"),
    ("0.1 1 2 0\n0.2 a 2 0\n", "line 2: column x is 'a', not a number"),
    ("0.1 1 2 0\n\n# c\n0.3 1 nan 0\n", "line 4: column y is 'nan', not a finite number"),
    ("0.1 1 2 0\n0.2 1 2 2\n", "line 2: polarity p = 2.0; expected 0"),
    ("0.1 1 2 0\n0.2 1 2 -1\n", "line 2: polarity"),
    ("0.1 1.5 2 0\n", "line 1: pixel x = 1.5 is not a whole number"),
    ("0.1 -1 2 0\n", "line 1: pixel x = -1.0"),
    ("# x\n0.1 1 70000 0\n", "line 2: pixel y = 70000.0"),
    ("1e11 1 2 0\n", "line 1: time 100000000000.0 s is outside the int64"),
])
def test_malformed_events_files(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(InputError, match=match):
        read_events_txt(write(tmp_path, text))


def test_events_file_not_utf8_missing_or_a_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="line 2: not UTF-8"):
        read_events_txt(write(tmp_path, b"0.1 1 2 0\n\xff\xfe 1 2 0\n"))
    with pytest.raises(InputError, match="does not exist"):
        read_events_txt(tmp_path / "nope.txt")
    with pytest.raises(InputError, match="is a directory"):
        read_events_txt(tmp_path)


def test_events_file_with_a_constant_wrong_column_count(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="line 2: expected 4 columns, got 3"):
        read_events_txt(write(tmp_path, "# t x y\n0.1 1 2\n0.2 1 2\n"))


def test_events_file_changing_while_read(tmp_path: Path, monkeypatch) -> None:
    import cm_bnb_ros.io.text_tables as text_tables

    p = write(tmp_path, "1700000000.1 1 2 0\n1700000000.2 1 2 0\n")
    real_lines = text_tables.data_lines
    monkeypatch.setattr(text_tables, "data_lines", lambda path: list(real_lines(path))[:1])
    with pytest.raises(InputError, match="changed while it was read"):
        read_events_txt(p)
    monkeypatch.setattr(text_tables, "data_lines",
                        lambda path: [(1, "x", ["1.x"]), (2, "y", ["2"])])
    with pytest.raises(InputError, match="cannot re-read the time column"):
        read_events_txt(p)


@requires_shared
def test_read_real_events_txt() -> None:
    ev = read_events_txt(real("eventemin_poster_6dof", "events.txt"))
    assert len(ev) == 38_139 and int(ev.t[0]) == 29_693_900_000
    assert int(ev.t[1]) == 29_693_901_001
    ev.validate(240, 180, require_sorted=True)


# ================================================================================= calib
@requires_shared
def test_read_real_calib_files() -> None:
    cam = read_calib_txt(real("eventemin_poster_6dof", "calib.txt"))   # with 'width height'
    assert cam == DAVIS240C
    cam = read_calib_txt(real("stppp_shapes_rotation", "calib.txt"))   # without: default
    assert cam == DAVIS240C


def test_calib_forms(tmp_path: Path) -> None:
    cam = read_calib_txt(write(tmp_path, "# K\n100 101 63.5 47.5\n128 96\n"))
    assert cam == CameraModel(100, 101, 63.5, 47.5, 128, 96)
    cam = read_calib_txt(write(tmp_path, "100 100 5 6 0.1 0.01 0.001 0.002 0.3 20 10\n"))
    assert (cam.width, cam.height, cam.dist) == (20, 10, (0.1, 0.01, 0.001, 0.002, 0.3))
    cam = read_calib_txt(write(tmp_path, "100 100 5 6 0.1 0.01 0.001 0.002\n"),
                         default_size=(64, 48))
    assert (cam.width, cam.height, cam.dist) == (64, 48, (0.1, 0.01, 0.001, 0.002, 0.0))


@pytest.mark.parametrize("text, match", [
    ("", "no calibration"),
    ("# nothing\n", "no calibration"),
    ("100 100 5\n", "line 1: expected 9 numbers .* got 3"),
    ("100 100 5 6 x 0 0 0 0\n", "line 1: 'x' is not a number"),
    ("100 100 5 6 inf 0 0 0 0\n", "line 1: 'inf' is not a finite number"),
    ("100 100 5 6 0 0 0 0 0\n240\n", "line 2: expected 'width height'"),
    ("100 100 5 6 0 0 0 0 0\n240.5 180\n", "line 2: the image size .* positive integers"),
    ("100 100 5 6 0 0 0 0 0\n0 180\n", "line 2: the image size"),
    ("100 100 5 6 0 0 0 0 0\n240 180\n1 2\n", "line 3: unexpected extra data"),
    ("-100 100 5 6 0 0 0 0 0\n", "line 1: focal lengths must be positive"),
])
def test_malformed_calib_files(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(InputError, match=match):
        read_calib_txt(write(tmp_path, text))


def test_calib_missing_and_not_utf8(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        read_calib_txt(tmp_path / "calib.txt")
    with pytest.raises(InputError, match="line 1: not UTF-8"):
        read_calib_txt(write(tmp_path, b"\xff 1 2\n"))


# ===================================================================== imu / groundtruth
def test_read_imu_txt(tmp_path: Path) -> None:
    imu = read_imu_txt(write(tmp_path, "0.001 0 0 9.81 0.1 0.2 0.3\n0.002 1 2 3 4 5 6\n"))
    assert imu.t_ns.tolist() == [1_000_000, 2_000_000] and len(imu) == 2
    np.testing.assert_array_equal(imu.accel, [[0, 0, 9.81], [1, 2, 3]])
    np.testing.assert_array_equal(imu.gyro, [[0.1, 0.2, 0.3], [4, 5, 6]])
    with pytest.raises(InputError, match="line 2: expected 7 columns, got 6"):
        read_imu_txt(write(tmp_path, "0.001 0 0 9.81 0.1 0.2 0.3\n0.002 1 2 3 4 5\n"))


def test_read_groundtruth_txt_and_its_errors(tmp_path: Path) -> None:
    gt = read_groundtruth_txt(write(tmp_path, "1.5 1 2 3 0 0 0 1\n1.6 1 2 3 0 0 0.6 0.8\n"))
    assert gt.t_ns.tolist() == [1_500_000_000, 1_600_000_000] and len(gt) == 2
    np.testing.assert_array_equal(gt.position[1], [1, 2, 3])
    np.testing.assert_allclose(gt.quaternion[1], [0, 0, 0.6, 0.8])
    with pytest.raises(InputError, match="line 3: quaternion .* has norm 2"):
        read_groundtruth_txt(write(tmp_path, "# t px\n1.5 1 2 3 0 0 0 1\n1.6 1 2 3 0 0 0 2\n"))
    with pytest.raises(InputError, match="line 1: column qw is 'w'"):
        read_groundtruth_txt(write(tmp_path, "1.5 1 2 3 0 0 0 w\n"))


def test_read_timed_table_reports_what(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="angular velocity file .* does not exist"):
        read_timed_table(tmp_path / "x.txt", ("t", "a"), "angular velocity")


@requires_shared
def test_read_real_groundtruth() -> None:
    gt = read_groundtruth_txt(real("eventemin_poster_6dof", "groundtruth.txt"))
    assert len(gt) == 11_610 and int(gt.t_ns[0]) == 43_352_770
    np.testing.assert_allclose(np.linalg.norm(gt.quaternion, axis=1), 1.0, atol=1e-12)


# ============================================================== the samples themselves
def samples(t, w, **kw) -> Samples:
    return Samples(np.asarray(t, np.int64), np.asarray(w, np.float64), **kw)


def test_track_validation() -> None:
    with pytest.raises(InputError, match="at least one sample"):
        samples(np.empty(0), np.empty((0, 3)))
    with pytest.raises(InputError, match="int64"):
        Samples(np.array([1.0]), np.zeros((1, 3)))
    with pytest.raises(InputError, match=r"float64 \(2, 3\)"):
        samples([1, 2], np.zeros((2, 2)))
    with pytest.raises(InputError, match="increase strictly; t\\[1\\]=5"):
        samples([1, 5, 5], np.zeros((3, 3)))
    with pytest.raises(InputError, match="non-finite"):
        samples([1, 2], [[0, 0, 0], [np.nan, 0, 0]])
    s = samples([0, 10, 30], np.zeros((3, 3)))
    assert s.span_ns == (0, 30) and len(s) == 3


def test_from_samples_sorts_drops_and_transforms() -> None:
    t = np.array([30, 10, 10, 20, 40], np.int64)
    w = np.array([[3, 0, 0], [1, 0, 0], [9, 9, 9], [2, 0, 0], [np.nan, 0, 0]])
    tr = Samples.from_samples(t, w)
    assert tr.t_ns.tolist() == [10, 20, 30] and tr.omega[:, 0].tolist() == [1, 2, 3]
    assert tr.n_dropped == 2 and tr.frame == "camera"
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)  # +90 deg about z
    tr2 = Samples.from_samples(t, w, time_offset_s=0.0024, R_cam_gt=Rz, frame="cam_optical")
    assert tr2.t_ns.tolist() == [2_400_010, 2_400_020, 2_400_030]
    np.testing.assert_allclose(tr2.omega[0], [0, 1, 0])  # x axis -> y axis
    assert tr2.frame == "cam_optical"
    tr3 = tr.transformed(time_offset_s=-1e-8, R_cam_gt=Rz)
    assert tr3.t_ns.tolist() == [0, 10, 20] and tr3.frame == "camera"
    np.testing.assert_allclose(tr3.omega[2], [0, 3, 0])


@pytest.mark.parametrize("kw, match", [
    (dict(R_cam_gt=np.eye(2)), "3x3"),
    (dict(R_cam_gt=np.diag([1.0, 1.0, -1.0])), "not a rotation"),
    (dict(R_cam_gt=2 * np.eye(3)), "not a rotation"),
    (dict(R_cam_gt="eye"), "rotation matrix"),
    (dict(time_offset_s=float("nan")), "finite"),
    (dict(time_offset_s="1"), "number of seconds"),
])
def test_bad_transform_options(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        Samples.from_samples([1, 2], np.zeros((2, 3)), **kw)


def test_from_samples_input_errors() -> None:
    with pytest.raises(InputError, match="integer nanoseconds"):
        Samples.from_samples([0.5, 1.0], np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"shape \(2, 3\)"):
        Samples.from_samples([1, 2], np.zeros((3, 3)))
    with pytest.raises(InputError, match="no usable"):
        Samples.from_samples([1], [[np.inf, 0, 0]])
    with pytest.raises(InputError, match="numeric"):
        Samples.from_samples([1], "fast")


# =================================================================================== poses
def quat_of(R: np.ndarray) -> np.ndarray:
    """The xyzw quaternion of a rotation matrix (via the axis-angle)."""
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 0 else np.array([1.0, 0, 0])
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def expm(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    if th == 0:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def test_from_poses_recovers_a_constant_body_rate() -> None:
    w = np.array([0.3, -1.2, 2.0])                  # body-frame rate, rad/s
    R0 = expm(np.array([0.5, 0.2, -0.9]))           # a non-trivial start: body != world
    t = (np.arange(12) * 5_000_000 + 123).astype(np.int64)   # 200 Hz
    q = np.array([quat_of(R0 @ expm(w * ti * 1e-9)) for ti in t])
    q[3] *= -1                                       # sign flips must not matter
    tr = Samples.from_poses(t, q)
    np.testing.assert_allclose(tr.omega, np.tile(w, (11, 1)), atol=1e-9)
    assert tr.t_ns.tolist() == (t[:-1] + 2_500_000).tolist() and tr.frame == "body"
    tr2 = Samples.from_poses(t, q, step=2)
    np.testing.assert_allclose(tr2.omega, np.tile(w, (10, 1)), atol=1e-9)
    assert tr2.t_ns.tolist() == t[1:-1].tolist()
    # a world-frame difference (R_{i+1} R_i^T) would give R0 w instead: make sure it is not
    assert not np.allclose(R0 @ w, w, atol=1e-3)
    # fast rotation: 2.5 rad per step still recovered (log map, not small-angle)
    wf = np.array([0.0, 0.0, 500.0])
    qf = np.array([quat_of(expm(wf * ti * 1e-9)) for ti in t[:3]])
    np.testing.assert_allclose(Samples.from_poses(t[:3], qf).omega[:, 2], 500.0, rtol=1e-9)


def test_from_poses_errors() -> None:
    t = np.array([0, 10, 20], np.int64)
    q = np.tile([0, 0, 0, 1.0], (3, 1))
    with pytest.raises(ConfigError, match="step"):
        Samples.from_poses(t, q, step=0)
    with pytest.raises(InputError, match="at least 4 are needed"):
        Samples.from_poses(t, q, step=3)
    with pytest.raises(InputError, match=r"shape \(3, 4\)"):
        Samples.from_poses(t, q[:, :3])
    with pytest.raises(InputError, match="numeric"):
        Samples.from_poses(t, [["a", "b", "c", "d"]] * 3)
    q0 = q.copy()
    q0[1] = 0
    with pytest.raises(InputError, match="quaternion 1 .* zero"):
        Samples.from_poses(t, q0)
    with pytest.raises(InputError, match="2 pose.* at least 3"):
        Samples.from_poses(np.array([0, 10, 10]), q, step=2)   # the duplicate stamp is dropped


@requires_shared
@pytest.mark.parametrize("seq", ["eventemin_poster_6dof", "eventemin_poster_translation"])
def test_groundtruth_reproduces_gt_omega_window(seq: str) -> None:
    """The shared gt_omega_window.txt is the 10 ms central difference (step=2: poses i-1 and
    i+1 at 200 Hz), stamped at the midpoint of those poses and printed with 9 decimals."""
    ref = Samples.from_omega_txt(real(seq, "gt_omega_window.txt"))
    gt = Samples.from_groundtruth_txt(real(seq, "groundtruth.txt"), step=2)
    i = np.searchsorted(gt.t_ns, ref.t_ns - 1)
    assert np.all(np.abs(gt.t_ns[i] - ref.t_ns) <= 1)          # 0.5 ns rounding of the print
    np.testing.assert_allclose(gt.omega[i], ref.omega, rtol=0, atol=1e-8)
    # consecutive differences (step=1) are other samples: they do not reproduce the file
    from cm_bnb_ros.tools.scoring import AngularVelocityTrack

    g1 = AngularVelocityTrack.from_groundtruth_txt(real(seq, "groundtruth.txt"), step=1)
    j = np.searchsorted(g1.t_ns, ref.t_ns)
    assert np.all(np.abs(g1.t_ns[j] - ref.t_ns) > 2_000_000)   # stamps half a period away
    assert np.max(np.abs(g1.interpolate(ref.t_ns) - ref.omega)) > 1e-4


@requires_shared
def test_from_omega_txt_real_rotation_ground_truth() -> None:
    tr = Samples.from_omega_txt(real("rotation_ground_truth",
                                     "poster_rotation_omega_body_reconstructed.txt"))
    assert len(tr) > 10_000 and tr.frame == "camera" and tr.n_dropped == 0
    assert int(tr.t_ns[0]) == 51_970_250
    np.testing.assert_allclose(tr.omega[0], [0.017519055, -0.000291563, 0.070065344])


def test_from_txt_builders(tmp_path: Path) -> None:
    p = write(tmp_path, "# t wx wy wz\n0.5 1 2 3\n0.6 4 5 6\n", "omega.txt")
    tr = Samples.from_omega_txt(p, time_offset_s=0.1)
    assert tr.t_ns.tolist() == [600_000_000, 700_000_000]
    p = write(tmp_path, "0.001 0 0 9.81 0.1 0.2 0.3\n0.002 1 2 3 4 5 6\n", "imu.txt")
    tr = Samples.from_imu_txt(p)
    assert tr.frame == "camera" and tr.omega.tolist() == [[0.1, 0.2, 0.3], [4, 5, 6]]
    p = write(tmp_path, "0 0 0 0 0 0 0 1\n"
                        "0.01 0 0 0 0 0 0.004999979166692708 0.9999875000260416\n", "gt.txt")
    tr = Samples.from_groundtruth_txt(p)
    np.testing.assert_allclose(tr.omega, [[0, 0, 1.0]], atol=1e-6)
    assert tr.t_ns.tolist() == [5_000_000]
    with pytest.raises(InputError, match="line 2: expected 4 columns"):
        Samples.from_omega_txt(write(tmp_path, "0.5 1 2 3\n0.6 4 5\n", "bad.txt"))
    with pytest.raises(InputError, match="no data"):
        Samples.from_omega_txt(write(tmp_path, "# header only\n", "empty.txt"))


# ========================================================================== IMU messages
def imu_msg(sec: int, nsec: int, w, frame: str = "imu_link") -> SimpleNamespace:
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nsec),
                                                  frame_id=frame),
                           angular_velocity=SimpleNamespace(x=w[0], y=w[1], z=w[2]))


def test_from_imu_messages() -> None:
    msgs = [imu_msg(1, 5, (1, 2, 3)), imu_msg(1, 0, (0, 0, 0)), imu_msg(2, 0, (np.nan, 0, 0))]
    tr = Samples.from_imu_messages(msgs)
    assert tr.t_ns.tolist() == [10**9, 10**9 + 5] and tr.frame == "imu_link"
    assert tr.n_dropped == 1
    tr = Samples.from_imu_messages(msgs, R_cam_gt=np.eye(3))
    assert tr.frame == "camera"
    tr = Samples.from_imu_messages(msgs[:2], stamps_ns=[7, 8], frame="x")
    assert tr.t_ns.tolist() == [7, 8] and tr.omega[0].tolist() == [1, 2, 3]
    with pytest.raises(InputError, match="no IMU messages"):
        Samples.from_imu_messages([])
    with pytest.raises(InputError, match="IMU message 1 is not a sensor_msgs/Imu"):
        Samples.from_imu_messages([msgs[0], SimpleNamespace(header=msgs[0].header)])
    with pytest.raises(InputError, match="2 stamps for 3 messages"):
        Samples.from_imu_messages(msgs, stamps_ns=[1, 2])


# ==================================================================================== bags
def _write_bag(path: Path, topic: str, msgtype: str, msgs: list[tuple[int, Any]],
               storage: str = "mcap") -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, msgtype, typestore=ts)
        other = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(other, 1, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="x"),
                                           "std_msgs/msg/String"))
        for stamp, m in msgs:
            w.write(conn, stamp, ts.serialize_cdr(m, msgtype))
    return path


def _ros_imu(ts: Any, t_ns: int, w) -> Any:
    T = ts.types
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="davis")
    z9 = np.zeros(9)
    return T["sensor_msgs/msg/Imu"](header=hdr, orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                                    orientation_covariance=z9,
                                    angular_velocity=V(x=w[0], y=w[1], z=w[2]),
                                    angular_velocity_covariance=z9,
                                    linear_acceleration=V(x=0.0, y=0.0, z=9.81),
                                    linear_acceleration_covariance=z9)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_from_bag_imu(tmp_path: Path, storage: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    msgs = [(5_000_000_000 + k * 1000, _ros_imu(ts, 1_000_000_000 + k * 1_000_000,
                                                (0.1 * k, -0.2, 0.3))) for k in range(5)]
    bag = _write_bag(tmp_path / "imu_bag", "/dvs/imu", "sensor_msgs/msg/Imu", msgs, storage)
    tr = Samples.from_bag_imu(bag, "/dvs/imu")
    assert tr.t_ns.tolist() == [1_000_000_000 + k * 1_000_000 for k in range(5)]
    np.testing.assert_allclose(tr.omega[:, 0], [0, 0.1, 0.2, 0.3, 0.4])
    assert tr.frame == "davis"
    tr = Samples.from_bag_imu(bag, "dvs/imu", stamp="bag", time_offset_s=-5.0)
    assert tr.t_ns.tolist() == [k * 1000 for k in range(5)]
    with pytest.raises(BagError, match="topic '/nope' is not in"):
        Samples.from_bag_imu(bag, "/nope")
    with pytest.raises(BagError, match="has type std_msgs/msg/String, not sensor_msgs/msg/Imu"):
        Samples.from_bag_imu(bag, "/chatter")
    with pytest.raises(ConfigError, match="stamp must be"):
        Samples.from_bag_imu(bag, "/dvs/imu", stamp="receive")
    with pytest.raises(BagError, match="no such bag"):
        Samples.from_bag_imu(tmp_path / "missing", "/dvs/imu")


def test_from_bag_imu_topic_without_messages(tmp_path: Path) -> None:
    bag = _write_bag(tmp_path / "empty_imu", "/dvs/imu", "sensor_msgs/msg/Imu", [])
    with pytest.raises(BagError, match="has no messages"):
        Samples.from_bag_imu(bag, "/dvs/imu")


def test_from_bag_poses(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    w = np.array([0.0, 1.5, -0.5])
    msgs = []
    for k in range(6):
        t_ns = 2_000_000_000 + k * 5_000_000
        qx, qy, qz, qw = quat_of(expm(w * k * 0.005))
        hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="world")
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(k), y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
        msgs.append((t_ns, T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose)))
    bag = _write_bag(tmp_path / "poses", "/optitrack/davis", "geometry_msgs/msg/PoseStamped",
                     msgs)
    tr = Samples.from_bag_poses(bag, "/optitrack/davis", step=2)
    np.testing.assert_allclose(tr.omega, np.tile(w, (4, 1)), atol=1e-9)
    assert tr.frame == "body" and tr.t_ns[0] == 2_005_000_000
    with pytest.raises(BagError, match="not geometry_msgs/msg/PoseStamped"):
        Samples.from_bag_poses(bag, "/chatter")
    with pytest.raises(ConfigError, match="stamp must be"):
        Samples.from_bag_poses(bag, "/optitrack/davis", stamp="x")


def test_from_bag_twist(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    msgs = []
    for k in range(4):
        t_ns = 3_000_000_000 + k * 1_000_000
        hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="" if k == 0 else "cam")
        V = T["geometry_msgs/msg/Vector3"]
        tw = T["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0),
                                          angular=V(x=0.5 * k, y=-1.0, z=2.0))
        msgs.append((7_000_000_000 + k, T["geometry_msgs/msg/TwistStamped"](header=hdr, twist=tw)))
    bag = _write_bag(tmp_path / "twist", "/gt/twist", "geometry_msgs/msg/TwistStamped", msgs)
    tr = Samples.from_bag_twist(bag, "/gt/twist")
    assert tr.t_ns.tolist() == [3_000_000_000 + k * 1_000_000 for k in range(4)]
    np.testing.assert_array_equal(tr.omega, [[0.5 * k, -1.0, 2.0] for k in range(4)])
    assert tr.frame == "cam"   # the first non-empty frame id
    tr = Samples.from_bag_twist(bag, "gt/twist", stamp="bag", R_cam_gt=np.eye(3))
    assert tr.t_ns.tolist() == [7_000_000_000 + k for k in range(4)] and tr.frame == "camera"
    with pytest.raises(BagError, match="not geometry_msgs/msg/TwistStamped"):
        Samples.from_bag_twist(bag, "/chatter")
    with pytest.raises(ConfigError, match="stamp must be"):
        Samples.from_bag_twist(bag, "/gt/twist", stamp="x")
    empty = _write_bag(tmp_path / "no_twist", "/gt/twist", "geometry_msgs/msg/TwistStamped", [])
    with pytest.raises(BagError, match="has no messages"):
        Samples.from_bag_twist(empty, "/gt/twist")
