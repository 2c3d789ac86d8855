"""Ground-truth angular velocity samples, read from files and messages (ROS-free).

:class:`AngularVelocitySamples` holds ``M`` samples ``omega(t)`` (rad/s, int64 ns stamps,
strictly increasing) and the frame they are in; its builders (class methods) read them,
each taking the options ``time_offset_s`` (seconds added to the ground-truth stamps, e.g.
an IMU delay) and ``R_cam_gt`` (3x3 rotation taking ground-truth frame vectors into the
camera frame, ``omega_cam = R_cam_gt @ omega_gt``), and ``frame`` (the label of the
result's frame):

* :meth:`~AngularVelocitySamples.from_samples` -- arrays;
* :meth:`~AngularVelocitySamples.from_imu_messages`,
  :meth:`~AngularVelocitySamples.from_bag_imu` -- ``sensor_msgs/Imu`` ``angular_velocity``
  (rosbags or rclpy message objects);
* :meth:`~AngularVelocitySamples.from_bag_twist` -- ``geometry_msgs/TwistStamped``
  ``twist.angular``;
* :meth:`~AngularVelocitySamples.from_poses`, :meth:`~AngularVelocitySamples.from_bag_poses`
  (``geometry_msgs/PoseStamped``), :meth:`~AngularVelocitySamples.from_groundtruth_txt` --
  from orientations ``R_i`` (body to world): ``omega = log(R_i^T R_{i+s}) / (t_{i+s} - t_i)``
  in the body frame, stamped at the midpoint ``(t_i + t_{i+s}) / 2``; ``step`` ``s = 1``
  differences consecutive poses, ``s = 2`` is the central difference over ``i-1 .. i+1``
  (10 ms at the dataset's 200 Hz: the form of the shared ``gt_omega_window.txt`` files);
* :meth:`~AngularVelocitySamples.from_imu_txt` (ECD ``imu.txt`` gyro),
  :meth:`~AngularVelocitySamples.from_omega_txt` (lines ``t wx wy wz``).

Builders sort samples by time and drop samples with a duplicate stamp (the first is kept)
or non-finite values, counting them in ``n_dropped``. Builders construct the class they
are called on: the samples as a function of time (interpolation, window means), which an
evaluation asks for, are :class:`cm_bnb_ros.tools.scoring.AngularVelocityTrack`, a subclass.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np
import numpy.typing as npt

from cm_bnb_ros.errors import BagError, ConfigError, InputError
from cm_bnb_ros.io.ecd import read_groundtruth_txt, read_imu_txt
from cm_bnb_ros.io.text_tables import read_timed_table

__all__ = ["AngularVelocitySamples", "IMU_TYPE", "POSE_TYPE", "TWIST_STAMPED_TYPE"]

#: Message type read by :meth:`AngularVelocitySamples.from_bag_imu`.
IMU_TYPE = "sensor_msgs/msg/Imu"
#: Message type read by :meth:`AngularVelocitySamples.from_bag_poses`.
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
#: Message type read by :meth:`AngularVelocitySamples.from_bag_twist`.
TWIST_STAMPED_TYPE = "geometry_msgs/msg/TwistStamped"


def _check_rotation(R: npt.ArrayLike | None) -> np.ndarray | None:
    if R is None:
        return None
    try:
        m = np.asarray(R, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"R_cam_gt must be a 3x3 rotation matrix, got {R!r}") from None
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ConfigError(f"R_cam_gt must be a finite 3x3 rotation matrix, got shape {m.shape}")
    err = float(np.max(np.abs(m @ m.T - np.eye(3))))
    if err > 1e-6 or np.linalg.det(m) < 0:
        raise ConfigError(f"R_cam_gt is not a rotation (|R R^T - I| = {err:.3g}, det = "
                          f"{np.linalg.det(m):.3g}); give an orthonormal matrix with det +1")
    return m


def _offset_ns(time_offset_s: float) -> int:
    if isinstance(time_offset_s, bool) or not isinstance(time_offset_s, (int, float, np.number)):
        raise ConfigError(f"time_offset_s must be a number of seconds, got {time_offset_s!r}")
    v = float(time_offset_s)
    if not math.isfinite(v):
        raise ConfigError(f"time_offset_s must be finite, got {time_offset_s!r}")
    return int(round(v * 1e9))


def _int_times(name: str, t: npt.ArrayLike) -> np.ndarray:
    a = np.asarray(t)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"{name} must be integer nanoseconds (int64), got dtype {a.dtype}; "
                         "convert seconds with np.rint(t_s * 1e9).astype(np.int64)")
    return a.astype(np.int64, copy=False)


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _quat_xyzw(q: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(q, axis=1)
    if np.any(~np.isfinite(n)) or np.any(n < 1e-9):
        i = int(np.flatnonzero(~np.isfinite(n) | (n < 1e-9))[0])
        raise InputError(f"quaternion {i} ({q[i].tolist()}) is zero or not finite; expected "
                         "unit quaternions x y z w")
    return q / n[:, None]


@dataclass(frozen=True, eq=False)
class AngularVelocitySamples:
    """Angular velocity samples over time (build them with the class methods).

    Attributes:
        t_ns: int64 (M,) strictly increasing stamps, ns (the events' clock, once offset).
        omega: float64 (M, 3) angular velocity, rad/s, in ``frame``.
        frame: label of the frame of ``omega`` (e.g. ``"camera"``, ``"body"``, a ROS frame id).
        n_dropped: samples a builder dropped (duplicate stamps, non-finite values).

    Raises:
        InputError: no samples, wrong shapes/dtypes, stamps not strictly increasing,
            non-finite values.
    """

    t_ns: np.ndarray
    omega: np.ndarray
    frame: str = "camera"
    n_dropped: int = 0

    def __post_init__(self) -> None:
        t, w = self.t_ns, self.omega
        if not isinstance(t, np.ndarray) or t.dtype != np.int64 or t.ndim != 1:
            name = type(self).__name__
            raise InputError(f"{name}.t_ns must be a 1-D int64 array of ns; build it with "
                             f"{name}.from_samples()")
        if not isinstance(w, np.ndarray) or w.dtype != np.float64 or w.shape != (t.size, 3):
            raise InputError(f"{type(self).__name__}.omega must be float64 ({t.size}, 3), got "
                             f"{getattr(w, 'dtype', type(w).__name__)} {getattr(w, 'shape', '')}")
        if t.size == 0:
            raise InputError("angular velocity samples need at least one sample; the source "
                             "held none")
        if t.size > 1 and not np.all(t[1:] > t[:-1]):
            i = int(np.flatnonzero(t[1:] <= t[:-1])[0])
            raise InputError(f"sample stamps must increase strictly; t[{i}]={int(t[i])} ns, "
                             f"t[{i + 1}]={int(t[i + 1])} ns; build it with from_samples()")
        if not np.all(np.isfinite(w)):
            raise InputError("sample omega holds non-finite values; build it with from_samples()")

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def span_ns(self) -> tuple[int, int]:
        """``(first stamp, last stamp)`` in ns."""
        return int(self.t_ns[0]), int(self.t_ns[-1])

    # ------------------------------------------------------------------ transforms
    def transformed(self, *, time_offset_s: float = 0.0, R_cam_gt: npt.ArrayLike | None = None,
                    frame: str | None = None) -> Self:
        """A copy with ``time_offset_s`` added to the stamps and omega rotated by
        ``R_cam_gt`` (``omega' = R_cam_gt @ omega``); ``frame`` relabels it (default: kept,
        or ``"camera"`` when ``R_cam_gt`` is given).

        Raises:
            ConfigError: a non-finite offset or a matrix that is not a rotation.
        """
        off = _offset_ns(time_offset_s)
        R = _check_rotation(R_cam_gt)
        w = self.omega if R is None else np.ascontiguousarray(self.omega @ R.T)
        label = frame if frame is not None else ("camera" if R is not None else self.frame)
        return type(self)(self.t_ns + np.int64(off), w, str(label), self.n_dropped)

    # -------------------------------------------------------------------- builders
    @classmethod
    def from_samples(cls, t_ns: npt.ArrayLike, omega: npt.ArrayLike, *, frame: str | None = None,
                     time_offset_s: float = 0.0, R_cam_gt: npt.ArrayLike | None = None,
                     n_dropped: int = 0) -> Self:
        """Build from arrays: sorts by time, drops duplicate stamps (keeps the first) and
        non-finite rows, then applies the offset and rotation.

        Args:
            t_ns: int (M,) stamps, ns.
            omega: (M, 3) rad/s.
            frame: label of the result (default ``"camera"``).
            time_offset_s, R_cam_gt: see the module docstring.
            n_dropped: samples already dropped by the caller (added to the count).

        Raises:
            InputError: bad shapes, non-integer stamps, no usable sample.
            ConfigError: bad ``time_offset_s`` / ``R_cam_gt``.
        """
        t = _int_times("t_ns", t_ns).reshape(-1)
        try:
            w = np.asarray(omega, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("omega must be a numeric (M, 3) array of rad/s") from None
        if w.shape != (t.size, 3):
            raise InputError(f"omega must have shape ({t.size}, 3) to match t_ns, got {w.shape}")
        off = _offset_ns(time_offset_s)
        R = _check_rotation(R_cam_gt)
        good = np.all(np.isfinite(w), axis=1)
        dropped = int(n_dropped) + int(np.count_nonzero(~good))
        t, w = t[good], w[good]
        order = np.argsort(t, kind="stable")
        t, w = t[order], w[order]
        if t.size > 1:
            keep = np.concatenate([[True], t[1:] != t[:-1]])
            dropped += int(np.count_nonzero(~keep))
            t, w = t[keep], w[keep]
        if t.size == 0:
            raise InputError(f"no usable angular velocity samples ({dropped} dropped as "
                             "non-finite); check the source")
        if R is not None:
            w = w @ R.T
        return cls(np.ascontiguousarray(t + np.int64(off)), np.ascontiguousarray(w),
                   "camera" if frame is None else str(frame), dropped)

    @classmethod
    def from_imu_messages(cls, messages: Iterable[Any], *, frame: str | None = None,
                          time_offset_s: float = 0.0, R_cam_gt: npt.ArrayLike | None = None,
                          stamps_ns: npt.ArrayLike | None = None) -> Self:
        """Build from ``sensor_msgs/Imu`` messages (rosbags or rclpy objects).

        Args:
            messages: the messages.
            frame: label of the result; default ``"camera"`` with ``R_cam_gt``, else the
                first message's ``header.frame_id`` (``"imu"`` if empty).
            time_offset_s, R_cam_gt: see the module docstring.
            stamps_ns: int (M,) stamps to use instead of ``header.stamp`` (e.g. bag times).

        Raises:
            InputError: an object without ``header.stamp`` / ``angular_velocity``, no
                messages, or ``stamps_ns`` of another length.
        """
        ts: list[int] = []
        ws: list[tuple[float, float, float]] = []
        first_frame = ""
        for i, m in enumerate(messages):
            try:
                ts.append(_stamp_ns(m.header.stamp))
                av = m.angular_velocity
                ws.append((float(av.x), float(av.y), float(av.z)))
                if i == 0:
                    first_frame = str(m.header.frame_id)
            except (AttributeError, TypeError, ValueError) as e:
                raise InputError(f"IMU message {i} is not a sensor_msgs/Imu ({e}); pass Imu "
                                 "messages") from None
        if not ts:
            raise InputError("no IMU messages were given; nothing to build a track from")
        t = np.array(ts, np.int64)
        if stamps_ns is not None:
            t = _int_times("stamps_ns", stamps_ns).reshape(-1)
            if t.size != len(ws):
                raise InputError(f"stamps_ns has {t.size} stamps for {len(ws)} messages")
        if frame is None:
            frame = "camera" if R_cam_gt is not None else (first_frame or "imu")
        return cls.from_samples(t, np.array(ws, np.float64), frame=frame,
                                time_offset_s=time_offset_s, R_cam_gt=R_cam_gt)

    @staticmethod
    def _bag_messages(path: str | Path, topic: str, msgtype: str) -> list[tuple[int, Any]]:
        from cm_bnb_ros.io.bags import open_bag

        with open_bag(path) as bag:
            info = bag.resolve_topic(topic)
            if info.msgtype != msgtype:
                raise BagError(f"topic {info.name} of {bag.path} has type {info.msgtype}, not "
                               f"{msgtype}; topics: {bag.topic_list()}")
            out = [(m.timestamp_ns, m.message) for m in bag.messages([info.name])]
            if not out:
                raise BagError(f"topic {info.name} of {bag.path} has no messages; pick a "
                               "recording with that topic")
            return out

    @classmethod
    def from_bag_imu(cls, path: str | Path, topic: str, *, stamp: str = "header",
                     frame: str | None = None, time_offset_s: float = 0.0,
                     R_cam_gt: npt.ArrayLike | None = None) -> Self:
        """Build from a bag's ``sensor_msgs/msg/Imu`` topic.

        Args:
            path, topic: the bag (see :func:`cm_bnb_ros.io.bags.open_bag`) and IMU topic.
            stamp: ``"header"`` (message header stamps) or ``"bag"`` (recording times).
            frame, time_offset_s, R_cam_gt: as in :meth:`from_imu_messages`.

        Raises:
            BagError: unreadable bag, missing topic, wrong type, no messages.
            ConfigError: ``stamp`` not ``"header"``/``"bag"``.
        """
        if stamp not in ("header", "bag"):
            raise ConfigError(f"stamp must be 'header' or 'bag', got {stamp!r}")
        items = cls._bag_messages(path, topic, IMU_TYPE)
        stamps = np.array([ts for ts, _ in items], np.int64) if stamp == "bag" else None
        return cls.from_imu_messages([m for _, m in items], frame=frame,
                                     time_offset_s=time_offset_s, R_cam_gt=R_cam_gt,
                                     stamps_ns=stamps)

    @classmethod
    def from_bag_twist(cls, path: str | Path, topic: str, *, stamp: str = "header",
                       frame: str | None = None, time_offset_s: float = 0.0,
                       R_cam_gt: npt.ArrayLike | None = None) -> Self:
        """Build from a bag's ``geometry_msgs/msg/TwistStamped`` topic (``twist.angular``).

        Args:
            path, topic, stamp: as in :meth:`from_bag_imu`.
            frame: label of the result; default ``"camera"`` with ``R_cam_gt``, else the
                first non-empty ``header.frame_id`` (``"camera"`` if none).
            time_offset_s, R_cam_gt: see the module docstring.

        Raises:
            BagError: unreadable bag, missing topic, wrong type, no messages.
            ConfigError: ``stamp`` not ``"header"``/``"bag"``.
        """
        if stamp not in ("header", "bag"):
            raise ConfigError(f"stamp must be 'header' or 'bag', got {stamp!r}")
        items = cls._bag_messages(path, topic, TWIST_STAMPED_TYPE)
        t = np.array([ts if stamp == "bag" else _stamp_ns(m.header.stamp) for ts, m in items],
                     np.int64)
        w = np.array([(m.twist.angular.x, m.twist.angular.y, m.twist.angular.z)
                      for _, m in items], np.float64)
        if frame is None:
            first = next((str(m.header.frame_id) for _, m in items if str(m.header.frame_id)), "")
            frame = "camera" if R_cam_gt is not None else (first or "camera")
        return cls.from_samples(t, w, frame=frame, time_offset_s=time_offset_s, R_cam_gt=R_cam_gt)

    @classmethod
    def from_poses(cls, t_ns: npt.ArrayLike, quaternions_xyzw: npt.ArrayLike, *, step: int = 1,
                   frame: str | None = None, time_offset_s: float = 0.0,
                   R_cam_gt: npt.ArrayLike | None = None) -> Self:
        """Angular velocity from orientations (body to world, Hamilton ``x y z w``).

        ``omega_j = log(R_j^T R_{j+step}) / (t_{j+step} - t_j)`` (body frame, rad/s),
        stamped at ``t_j + (t_{j+step} - t_j) // 2``. Poses are sorted by time first and
        duplicate stamps dropped.

        Args:
            t_ns: int (M,) stamps, ns.
            quaternions_xyzw: (M, 4) orientations (any norm > 0; sign-invariant).
            step: pose spacing of the difference (>= 1); 2 is the central difference.
            frame: label of the result; default ``"camera"`` with ``R_cam_gt``, else
                ``"body"``.
            time_offset_s, R_cam_gt: see the module docstring.

        Raises:
            InputError: bad shapes, zero/non-finite quaternions, fewer than ``step + 1``
                poses.
            ConfigError: a bad ``step``.
        """
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
            raise ConfigError(f"step must be an integer >= 1, got {step!r}")
        s = int(step)
        t = _int_times("t_ns", t_ns).reshape(-1)
        try:
            q = np.asarray(quaternions_xyzw, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("quaternions must be a numeric (M, 4) array x y z w") from None
        if q.shape != (t.size, 4):
            raise InputError(f"quaternions must have shape ({t.size}, 4) (x y z w), got {q.shape}")
        q = _quat_xyzw(q)
        order = np.argsort(t, kind="stable")
        t, q = t[order], q[order]
        dropped = 0
        if t.size > 1:
            keep = np.concatenate([[True], t[1:] != t[:-1]])
            dropped = int(np.count_nonzero(~keep))
            t, q = t[keep], q[keep]
        if t.size < s + 1:
            raise InputError(f"{t.size} pose(s) with distinct stamps: at least {s + 1} are "
                             f"needed for step={s}")
        a, b = q[:-s], q[s:]
        av, aw = a[:, :3], a[:, 3]
        bv, bw = b[:, :3], b[:, 3]
        # relative rotation conj(a) * b (Hamilton): R(a)^T R(b)
        w = aw * bw + np.einsum("ij,ij->i", av, bv)
        v = aw[:, None] * bv - bw[:, None] * av - np.cross(av, bv)
        neg = w < 0
        w[neg] = -w[neg]
        v[neg] = -v[neg]
        nv = np.linalg.norm(v, axis=1)
        angle = 2.0 * np.arctan2(nv, w)
        scale = np.where(nv > 1e-12, angle / np.where(nv > 1e-12, nv, 1.0), 2.0)
        dt_ns = t[s:] - t[:-s]
        omega = v * (scale / (dt_ns.astype(np.float64) * 1e-9))[:, None]
        mid = t[:-s] + dt_ns // 2
        if frame is None:
            frame = "camera" if R_cam_gt is not None else "body"
        return cls.from_samples(mid, omega, frame=frame, time_offset_s=time_offset_s,
                                R_cam_gt=R_cam_gt, n_dropped=dropped)

    @classmethod
    def from_bag_poses(cls, path: str | Path, topic: str, *, step: int = 1,
                       stamp: str = "header", frame: str | None = None, time_offset_s: float = 0.0,
                       R_cam_gt: npt.ArrayLike | None = None) -> Self:
        """Build from a bag's ``geometry_msgs/msg/PoseStamped`` topic (see
        :meth:`from_poses`; ``stamp`` as in :meth:`from_bag_imu`).

        Raises:
            BagError: unreadable bag, missing topic, wrong type, no messages.
            InputError: too few poses, bad quaternions.
        """
        if stamp not in ("header", "bag"):
            raise ConfigError(f"stamp must be 'header' or 'bag', got {stamp!r}")
        items = cls._bag_messages(path, topic, POSE_TYPE)
        t = np.array([ts if stamp == "bag" else _stamp_ns(m.header.stamp) for ts, m in items],
                     np.int64)
        q = np.array([(m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                       m.pose.orientation.w) for _, m in items], np.float64)
        return cls.from_poses(t, q, step=step, frame=frame, time_offset_s=time_offset_s,
                              R_cam_gt=R_cam_gt)

    @classmethod
    def from_imu_txt(cls, path: str | Path, *, frame: str = "camera", time_offset_s: float = 0.0,
                     R_cam_gt: npt.ArrayLike | None = None) -> Self:
        """Build from an ECD ``imu.txt`` (gyro columns ``gx gy gz``; the DAVIS driver gives
        them in the camera's axes, hence the default ``frame``).

        Raises:
            InputError: see :func:`cm_bnb_ros.io.ecd.read_imu_txt`.
        """
        imu = read_imu_txt(path)
        return cls.from_samples(imu.t_ns, imu.gyro, frame=frame, time_offset_s=time_offset_s,
                                R_cam_gt=R_cam_gt)

    @classmethod
    def from_groundtruth_txt(cls, path: str | Path, *, step: int = 1, frame: str = "camera",
                             time_offset_s: float = 0.0, R_cam_gt: npt.ArrayLike | None = None
                             ) -> Self:
        """Build from an ECD ``groundtruth.txt`` (camera poses) via :meth:`from_poses`;
        ``step=2`` reproduces the shared ``gt_omega_window.txt`` samples.

        Raises:
            InputError: see :func:`cm_bnb_ros.io.ecd.read_groundtruth_txt`.
        """
        gt = read_groundtruth_txt(path)
        return cls.from_poses(gt.t_ns, gt.quaternion, step=step, frame=frame,
                              time_offset_s=time_offset_s, R_cam_gt=R_cam_gt)

    @classmethod
    def from_omega_txt(cls, path: str | Path, *, frame: str = "camera", time_offset_s: float = 0.0,
                       R_cam_gt: npt.ArrayLike | None = None) -> Self:
        """Build from lines ``t wx wy wz`` (seconds, rad/s; ``#`` comments), the form of the
        shared ``gt_omega_window.txt`` and ``rotation_ground_truth/*.txt``.

        Raises:
            InputError: see :func:`cm_bnb_ros.io.text_tables.read_timed_table`.
        """
        t_ns, w = read_timed_table(path, ("t", "wx", "wy", "wz"), "angular velocity")
        return cls.from_samples(t_ns, w, frame=frame, time_offset_s=time_offset_s,
                                R_cam_gt=R_cam_gt)
