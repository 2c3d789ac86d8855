"""Conversions between ROS 2 messages and the package's types, for the node.

* In: :func:`packet_view` (an ``event_camera_msgs/EventPacket`` as rclpy delivers it ->
  what :class:`~cm_bnb_ros.io.decoders.PacketDecoder` decodes), :func:`cdr_frame_id` (the
  ``header.frame_id`` of a raw, still serialised ``dvs_msgs/EventArray``) and
  :func:`describe_camera` (the log line of a calibration; the ``sensor_msgs/CameraInfo``
  -> :class:`~cm_bnb_ros.core.camera.CameraModel` conversion itself is
  :func:`cm_bnb_ros.io.camera_info.camera_from_info`).
* Out: :func:`twist_message` (``geometry_msgs/TwistStamped`` of a window's estimate),
  :func:`image_message` (``sensor_msgs/Image``, mono8, of its event image) and
  :func:`diagnostic_array` (``diagnostic_msgs/DiagnosticArray``).

Imports the ROS message packages (not rclpy itself); used only by :mod:`cm_bnb_ros.node`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import Image

from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.core.result import WindowResult

__all__ = ["PacketView", "packet_view", "cdr_frame_id", "describe_camera", "twist_message",
           "image_message", "diagnostic_array"]

_NS_PER_S = 1_000_000_000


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
