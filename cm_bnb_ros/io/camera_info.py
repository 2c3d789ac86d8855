"""The calibration of a ``sensor_msgs/CameraInfo`` message as a
:class:`~cm_bnb_ros.core.model.camera.CameraModel` (ROS-free).

:func:`camera_from_info` is the one conversion, used by the node (live CameraInfo) and by
``cm-bnb estimate`` (a bag's CameraInfo topic). The message is duck-typed: anything with
the fields, whether an rclpy message, a rosbags-deserialised one (ROS 1 or ROS 2) or a
plain object.
"""

from __future__ import annotations

from typing import Any

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import InputError

__all__ = ["camera_from_info"]

# ``distortion_model`` values accepted (``rational_polynomial`` only with its rational
# terms zero, i.e. plumb_bob).
_SUPPORTED_MODELS: tuple[str, ...] = ("", "plumb_bob", "rational_polynomial")


def _field(msg: Any, ros2: str, ros1: str, default: Any) -> Any:
    """``msg.<ros2>``, else ``msg.<ros1>`` (ROS 1 spells K, D in capitals), else default."""
    v = getattr(msg, ros2, None)
    if v is None:
        v = getattr(msg, ros1, None)
    return default if v is None else v


def camera_from_info(msg: Any, where: str = "CameraInfo") -> CameraModel:
    """The camera of a ``sensor_msgs/CameraInfo``.

    Args:
        msg: an object with ``k`` (ROS 2) or ``K`` (ROS 1): the 3x3 intrinsic matrix, row
            major, 9 numbers in pixels; ``d`` / ``D``: the distortion coefficients
            ``k1, k2, p1, p2, k3[, ...]`` (missing or shorter: zero-padded to five);
            ``distortion_model`` (optional: ``""``, ``plumb_bob``, or
            ``rational_polynomial`` whose terms beyond the fifth are zero); ``width``,
            ``height`` (pixels).
        where: what the message is, for errors (e.g. ``"<bag> /camera_info"``).

    Returns:
        ``CameraModel(fx=K[0], fy=K[4], cx=K[2], cy=K[5], width, height, d[:5])``.

    Raises:
        InputError: starting with ``where``: K not 9 values (an uncalibrated camera), an
            unsupported distortion model, non-zero rational distortion terms, or values
            the camera model rejects (e.g. ``fx <= 0``, a zero size).
    """
    k = [float(v) for v in _field(msg, "k", "K", [])]
    d = [float(v) for v in _field(msg, "d", "D", [])]
    model = str(getattr(msg, "distortion_model", "")).strip().lower()
    if len(k) != 9:
        raise InputError(f"{where}: K has {len(k)} values, not 9; the camera is not calibrated")
    if model not in _SUPPORTED_MODELS:
        raise InputError(f"{where}: distortion_model {model!r} is not supported (plumb_bob "
                         "only); give the calibration with --fx ... --dist or --calib")
    if len(d) > 5 and any(v != 0.0 for v in d[5:]):
        raise InputError(f"{where}: {len(d)} distortion coefficients with non-zero rational "
                         "terms; only plumb_bob (k1, k2, p1, p2, k3) is supported")
    d = (d + [0.0] * 5)[:5]
    try:
        return CameraModel(k[0], k[4], k[2], k[5], int(msg.width), int(msg.height), tuple(d))
    except InputError as e:
        raise InputError(f"{where}: {e}") from None
