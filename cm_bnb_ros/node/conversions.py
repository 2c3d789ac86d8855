"""Conversions between ROS 2 messages and the package's types, for the node.

* In: :func:`packet_view` (an ``event_camera_msgs/EventPacket`` as rclpy delivers it ->
  what :class:`~cm_bnb_ros.io.decoders.PacketDecoder` decodes), :func:`cdr_frame_id` (the
  ``header.frame_id`` of a raw, still serialised ``dvs_msgs/EventArray``) and
  :func:`describe_camera` (the log line of a calibration; the ``sensor_msgs/CameraInfo``
  -> :class:`~cm_bnb_ros.core.camera.CameraModel` conversion itself is
  :func:`cm_bnb_ros.io.camera_info.camera_from_info`).
* Out: :func:`twist_message` (``geometry_msgs/TwistStamped`` of a window's estimate),
  :func:`twist_covariance_message` (``geometry_msgs/TwistWithCovarianceStamped``: the
  same with the covariance of omega), :func:`certificate_status` (a window's certificate
  as a ``diagnostic_msgs/DiagnosticStatus`` in the results report format of
  :mod:`cm_bnb_ros.io.results`), :func:`image_message` (``sensor_msgs/Image``, mono8, of
  its event image) and :func:`diagnostic_array` (``diagnostic_msgs/DiagnosticArray``).

Imports the ROS message packages (not rclpy itself); used only by :mod:`cm_bnb_ros.node`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from sensor_msgs.msg import Image

from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.io.results import FORMAT_VERSION, to_row

__all__ = ["PacketView", "packet_view", "cdr_frame_id", "describe_camera", "twist_message",
           "twist_covariance_message", "certificate_values", "certificate_status",
           "image_message", "diagnostic_array", "NOT_ESTIMATED"]

_NS_PER_S = 1_000_000_000
#: Variance written for what the node does not estimate (the linear velocity), after
#: REP 145's convention for "no estimate" (-1).
NOT_ESTIMATED = -1.0


@dataclass
class PacketView:
    """An ``EventPacket`` whose ``events`` is a buffer the decoder accepts (rclpy gives an
    ``array.array`` of uint8)."""

    header: object
    height: int
    width: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: memoryview


def packet_view(msg: Any) -> PacketView:
    """The :class:`PacketView` of an rclpy ``event_camera_msgs/EventPacket`` (no copy)."""
    return PacketView(msg.header, msg.height, msg.width, msg.seq, msg.time_base,
                      msg.encoding, msg.is_bigendian, memoryview(msg.events))


def cdr_frame_id(data: bytes) -> str:
    """``header.frame_id`` of a little-endian CDR message that starts with a
    ``std_msgs/Header`` (4 bytes encapsulation, 8 bytes stamp, then the string); ``""`` if
    it cannot be read."""
    try:
        n = int.from_bytes(data[12:16], "little")
        return bytes(data[16:16 + max(n - 1, 0)]).decode("utf-8", "replace")
    except Exception:  # noqa: BLE001
        return ""


def describe_camera(camera: CameraModel) -> str:
    """``"WxH, fx .. fy .. cx .. cy .., distortion [k1, k2, p1, p2, k3]"`` (pixels)."""
    c = camera
    return (f"{c.width}x{c.height}, fx {c.fx:g} fy {c.fy:g} cx {c.cx:g} cy {c.cy:g}, "
            f"distortion {list(c.dist)}")


def twist_message(result: WindowResult, frame_id: str) -> TwistStamped:
    """The estimate of a solved window: ``twist.angular`` = ``result.omega`` (rad/s, camera
    optical frame), stamped at the window centre (events' clock), ``frame_id`` as given;
    ``twist.linear`` zero."""
    msg = TwistStamped()
    stamp = result.centre_ns
    msg.header.stamp.sec = int(stamp // _NS_PER_S)
    msg.header.stamp.nanosec = int(stamp % _NS_PER_S)
    msg.header.frame_id = frame_id
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (
        float(v) for v in result.omega)
    return msg


def twist_covariance_message(result: WindowResult, frame_id: str,
                             covariance: Any) -> TwistWithCovarianceStamped:
    """The estimate with its covariance: ``twist.twist`` as :func:`twist_message`;
    ``twist.covariance`` (6x6 row-major, order vx vy vz wx wy wz): the angular block is
    ``covariance`` ((3, 3) (rad/s)^2, see
    :func:`~cm_bnb_ros.pipeline.solving.curvature_covariance`), the linear velocity is not
    estimated (its variances :data:`NOT_ESTIMATED`, its cross terms 0)."""
    t = twist_message(result, frame_id)
    msg = TwistWithCovarianceStamped()
    msg.header = t.header
    msg.twist.twist = t.twist
    full = np.zeros((6, 6))
    full[0, 0] = full[1, 1] = full[2, 2] = NOT_ESTIMATED
    full[3:, 3:] = np.asarray(covariance, np.float64).reshape(3, 3)
    msg.twist.covariance = [float(v) for v in full.ravel()]
    return msg


def _bool(v: bool) -> str:
    return "true" if v else "false"


def _omega(prefix: str, r: WindowResult | None) -> dict[str, str]:
    w = r.omega if r is not None else (float("nan"),) * 3
    return {f"{prefix}_omega_{a}": repr(float(v)) for a, v in zip("xyz", w)}


def certificate_values(cert: Any) -> dict[str, str]:
    """The certificate's key/values: ``format`` and the results report's columns of the
    published record (:func:`cm_bnb_ros.io.results.to_row`: omega, upper_bound, gap,
    status, ...), then ``certified``, ``objective``, ``rel_gap``, the first (``local_*``)
    and the global search's (``global_*``) status, omega, gap and seconds, ``changed``,
    ``by_deadline``, ``deadline_missed`` and ``latency_ms``. Floats as ``repr``."""
    v = {"format": FORMAT_VERSION, **to_row(cert.record)}
    s = cert.search
    v.update({"certified": _bool(cert.certified), "objective": repr(float(cert.objective)),
              "rel_gap": repr(float(cert.rel_gap)), "local_status": str(cert.local.status),
              "local_method": cert.local.method, **_omega("local", cert.local),
              "global_status": "none" if s is None else str(s.status),
              "global_method": "" if s is None else s.method, **_omega("global", s),
              "global_gap": repr(float(s.gap)) if s is not None else "nan",
              "global_seconds": repr(float(s.seconds)) if s is not None else "nan",
              "global_error": "" if s is None else s.error,
              "changed": _bool(cert.changed), "by_deadline": _bool(cert.by_deadline),
              "deadline_missed": _bool(cert.deadline_missed),
              "latency_ms": repr(float(cert.latency_s) * 1e3)})
    return v


def certificate_status(cert: Any) -> DiagnosticStatus:
    """A window's :class:`~cm_bnb_ros.node.schedule.Certificate` as the results report
    of :mod:`cm_bnb_ros.io.results` (``name`` the method, ``message`` the status,
    ``hardware_id`` the frame, ``level`` the status's) with :func:`certificate_values`."""
    r = cert.record
    st = DiagnosticStatus()
    st.level = bytes([r.status.level])
    st.name = r.method
    st.message = str(r.status)
    st.hardware_id = r.frame_id
    st.values = [KeyValue(key=k, value=v) for k, v in certificate_values(cert).items()]
    return st


def image_message(image: np.ndarray, header: Any) -> Image:
    """A mono8 ``sensor_msgs/Image`` of ``image`` (uint8 (H, W)) with ``header``."""
    img = Image()
    img.header = header
    img.height, img.width = int(image.shape[0]), int(image.shape[1])
    img.encoding = "mono8"
    img.is_bigendian = 0
    img.step = img.width
    img.data = np.ascontiguousarray(image).tobytes()
    return img


def diagnostic_array(status: DiagnosticStatus, stamp: Any) -> DiagnosticArray:
    """A ``DiagnosticArray`` holding ``status``, stamped ``stamp`` (a
    ``builtin_interfaces/Time``)."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [status]
    return arr
