"""Tests of cm_bnb_ros.io.camera_info.camera_from_info: sensor_msgs/CameraInfo (ROS 2 and
ROS 1 field spellings, duck-typed) to a CameraModel, and every error."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.camera_info import camera_from_info

K = [200.0, 0.0, 63.5, 0.0, 201.0, 47.5, 0.0, 0.0, 1.0]
D = [-0.3, 0.1, 0.001, -0.002, 0.01]


def ros2(**kw) -> SimpleNamespace:
    base = dict(k=list(K), d=list(D), distortion_model="plumb_bob", width=128, height=96)
    base.update(kw)
    return SimpleNamespace(**base)


def ros1(**kw) -> SimpleNamespace:
    base = dict(K=tuple(K), D=tuple(D), distortion_model="plumb_bob", width=128, height=96)
    base.update(kw)
    return SimpleNamespace(**base)


def test_ros2_and_ros1_spellings_give_the_same_camera() -> None:
    want = CameraModel(200.0, 201.0, 63.5, 47.5, 128, 96, tuple(D))
    assert camera_from_info(ros2()) == want
    assert camera_from_info(ros1()) == want
    # numpy arrays (as rclpy and rosbags give them) are fine too
    assert camera_from_info(ros2(k=np.array(K), d=np.array(D))) == want


def test_distortion_forms() -> None:
    cam = camera_from_info(ros2(d=[], distortion_model=""))           # no distortion
    assert cam.dist == (0.0,) * 5
    assert camera_from_info(ros1(D=[])).dist == (0.0,) * 5
    assert camera_from_info(SimpleNamespace(k=K, width=10, height=8)).dist == (0.0,) * 5
    assert camera_from_info(ros2(d=[0.1, 0.2])).dist == (0.1, 0.2, 0.0, 0.0, 0.0)  # padded
    cam = camera_from_info(ros2(d=D + [0.0, 0.0, 0.0], distortion_model="rational_polynomial"))
    assert cam.dist == tuple(D)                                        # zero rational terms
    assert camera_from_info(ros2(distortion_model=" Plumb_Bob ")).dist == tuple(D)


@pytest.mark.parametrize("msg, message", [
    (ros2(k=[]), "cam0: K has 0 values, not 9; the camera is not calibrated"),
    (ros2(k=K[:6]), "cam0: K has 6 values, not 9; the camera is not calibrated"),
    (SimpleNamespace(d=D, width=1, height=1), "cam0: K has 0 values, not 9"),
    (ros1(K=K + [1.0]), "cam0: K has 10 values, not 9"),
    (ros2(distortion_model="equidistant"),
     "cam0: distortion_model 'equidistant' is not supported (plumb_bob only); give the "
     "calibration with --fx ... --dist or --calib"),
    (ros2(d=D + [0.0, 0.5, 0.0], distortion_model="rational_polynomial"),
     "cam0: 8 distortion coefficients with non-zero rational terms; only plumb_bob "
     "(k1, k2, p1, p2, k3) is supported"),
    (ros2(k=[0.0] + K[1:]), "cam0: focal lengths must be positive (fx=0.0, fy=201.0)"),
    (ros1(width=0), "cam0: image width=0 must be a positive integer number of pixels"),
    (ros2(d=[float("nan")]), "cam0: camera parameter dist[0]=nan is not finite"),
])
def test_bad_calibrations(msg: SimpleNamespace, message: str) -> None:
    with pytest.raises(InputError) as info:
        camera_from_info(msg, "cam0")
    assert str(info.value).startswith(message)


def test_default_where() -> None:
    with pytest.raises(InputError, match="^CameraInfo: K has 0 values"):
        camera_from_info(SimpleNamespace(width=4, height=4))
