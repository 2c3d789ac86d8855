"""The node's ROS 2 messages: built from, and read into, the package's types.

* In: :func:`cdr_frame_id` (the ``header.frame_id`` of a raw, still serialised event
  message: the node subscribes to its events raw, and
  :meth:`~cm_bnb_ros.io.stream.PacketDecoder.decode_event_packet_cdr` /
  :meth:`~cm_bnb_ros.io.stream.PacketDecoder.decode_dvs_bytes` read the CDR in place) and
  :func:`describe_camera` (the log line of a calibration; the ``sensor_msgs/CameraInfo``
  -> :class:`~cm_bnb_ros.core.model.camera.CameraModel` conversion itself is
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

import struct
from functools import lru_cache
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from sensor_msgs.msg import Image

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.io.results import FORMAT_VERSION, to_row

__all__ = ["cdr_frame_id", "describe_camera", "twist_message",
           "twist_covariance_message", "certificate_values", "certificate_level",
           "certificate_status",
           "twist_cdr", "twist_covariance_cdr", "certificate_cdr",
           "image_message", "diagnostic_array", "NOT_ESTIMATED"]

_NS_PER_S = 1_000_000_000
#: Variance written for what the node does not estimate (the linear velocity), after
#: REP 145's convention for "no estimate" (-1).
NOT_ESTIMATED = -1.0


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
    full = np.zeros(36)
    full[[0, 7, 14]] = NOT_ESTIMATED
    full.reshape(6, 6)[3:, 3:] = np.asarray(covariance, np.float64).reshape(3, 3)
    msg.twist.covariance = full  # a float64 (36,) array: no per-element checks
    return msg


def _bool(v: bool) -> str:
    return "true" if v else "false"


def _omega(prefix: str, r: WindowResult | None) -> dict[str, str]:
    w = r.omega if r is not None else (float("nan"),) * 3
    return {f"{prefix}_omega_{a}": repr(float(v)) for a, v in zip("xyz", w)}


def certificate_values(cert: Any) -> dict[str, str]:
    """The certificate's key/values: ``format`` and the results report's columns of the
    published record (:func:`cm_bnb_ros.io.results.to_row`: omega, upper_bound, gap,
    certified_radius -- rad/s, about the published omega, see
    :mod:`cm_bnb_ros.node.schedule` --, status, ...), then ``certified``, ``objective``,
    ``rel_gap``, the first (``local_*``) and the global search's (``global_*``) status,
    omega, gap, ``global_certified_radius`` (about the search's own estimate) and seconds,
    ``changed``, ``by_deadline``, ``deadline_missed``, ``latency_ms``, ``caught_up`` (the
    first solve skipped the covariance to catch up), ``lost`` (the window lost events, or
    may have: its ``lost_packets`` / ``lost_ns`` columns say how much) and
    ``lost_fraction`` (of its span). Floats as ``repr``."""
    v = {"format": FORMAT_VERSION, **to_row(cert.record)}
    s = cert.search
    v.update({"certified": _bool(cert.certified), "objective": repr(float(cert.objective)),
              "rel_gap": repr(float(cert.rel_gap)), "local_status": str(cert.local.status),
              "local_method": cert.local.method, **_omega("local", cert.local),
              "global_status": "none" if s is None else str(s.status),
              "global_method": "" if s is None else s.method, **_omega("global", s),
              "global_gap": repr(float(s.gap)) if s is not None else "nan",
              "global_certified_radius": repr(float(s.certified_radius)) if s is not None
              else "nan",
              "global_seconds": repr(float(s.seconds)) if s is not None else "nan",
              "global_error": "" if s is None else s.error,
              "changed": _bool(cert.changed), "by_deadline": _bool(cert.by_deadline),
              "deadline_missed": _bool(cert.deadline_missed),
              "latency_ms": repr(float(cert.latency_s) * 1e3),
              "caught_up": _bool(cert.local.caught_up),
              "lost": _bool(cert.record.lost),
              "lost_fraction": repr(float(cert.record.loss_fraction))})
    return v


def certificate_level(cert: Any) -> int:
    """The certificate's diagnostic level: its status's (:attr:`Status.level`), at least
    WARN when the window lost events (``lost``: published flagged, or ``incomplete``)."""
    r = cert.record
    return max(r.status.level, 1) if r.lost else r.status.level


def certificate_status(cert: Any) -> DiagnosticStatus:
    """A window's :class:`~cm_bnb_ros.node.schedule.Certificate` as the results report
    of :mod:`cm_bnb_ros.io.results` (``name`` the method, ``message`` the status,
    ``hardware_id`` the frame, ``level`` :func:`certificate_level`) with
    :func:`certificate_values`."""
    r = cert.record
    st = DiagnosticStatus()
    st.level = bytes([certificate_level(cert)])
    st.name = r.method
    st.message = str(r.status)
    st.hardware_id = r.frame_id
    st.values = _key_values(certificate_values(cert))
    return st


def _key_values(values: dict[str, str]) -> list[KeyValue]:
    """``KeyValue`` messages of ``values`` (strings), built without keyword arguments (a
    third cheaper)."""
    out = []
    for k, v in values.items():
        kv = KeyValue()
        kv.key = k
        kv.value = v
        out.append(kv)
    return out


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


# ------------------------------------------------------- serialised (CDR) output messages
# What the node publishes per window, serialised here (little-endian CDR with its 4-byte
# encapsulation header, byte for byte the fields rclpy would serialise) and published raw
# (``Publisher.publish(bytes)``): building and converting the Python message objects cost
# about ten times as much. The tests compare each with the message objects above.
_ENCAPSULATION = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
_TWIST = struct.Struct("<6d")


def _cdr_string(text: str, pad: bool = True) -> bytes:
    """A CDR string that starts 4-aligned: its length (with the NUL), UTF-8 bytes, the NUL
    and (``pad``) the padding that aligns what follows to 4."""
    b = text.encode("utf-8")
    n = len(b) + 1
    return n.to_bytes(4, "little") + b + b"\x00" * (1 + (-n % 4 if pad else 0))


_cdr_key = lru_cache(maxsize=512)(_cdr_string)  # the certificate's keys recur every window


def _header8(result: WindowResult, frame_id: str) -> bytes:
    """A ``std_msgs/Header`` at offset 0 (stamp: the window centre) padded to 8."""
    stamp = result.centre_ns
    b = frame_id.encode("utf-8")
    n = len(b) + 1
    return (_STAMP.pack(stamp // _NS_PER_S, stamp % _NS_PER_S) + n.to_bytes(4, "little") + b
            + b"\x00" * (1 + (-(12 + n)) % 8))


def _twist(result: WindowResult) -> bytes:
    wx, wy, wz = (float(v) for v in result.omega)
    return _TWIST.pack(0.0, 0.0, 0.0, wx, wy, wz)


def twist_cdr(result: WindowResult, frame_id: str) -> bytes:
    """:func:`twist_message` serialised (``geometry_msgs/TwistStamped``, CDR bytes)."""
    return _ENCAPSULATION + _header8(result, frame_id) + _twist(result)


def twist_covariance_cdr(result: WindowResult, frame_id: str, covariance: Any) -> bytes:
    """:func:`twist_covariance_message` serialised
    (``geometry_msgs/TwistWithCovarianceStamped``, CDR bytes); ``covariance`` (3, 3)
    (rad/s)^2."""
    full = np.zeros((6, 6), "<f8")
    full[0, 0] = full[1, 1] = full[2, 2] = NOT_ESTIMATED
    full[3:, 3:] = np.asarray(covariance, np.float64).reshape(3, 3)
    return _ENCAPSULATION + _header8(result, frame_id) + _twist(result) + full.tobytes()


def certificate_cdr(cert: Any) -> bytes:
    """:func:`certificate_status` serialised (``diagnostic_msgs/DiagnosticStatus``, CDR
    bytes)."""
    r = cert.record
    values = certificate_values(cert)
    parts = [_ENCAPSULATION, bytes((certificate_level(cert), 0, 0, 0)), _cdr_string(r.method),
             _cdr_string(str(r.status)), _cdr_string(r.frame_id),
             len(values).to_bytes(4, "little")]
    for i, (k, v) in enumerate(values.items(), 1 - len(values)):
        parts += (_cdr_key(k), _cdr_string(v, pad=i < 0))
    return b"".join(parts)
