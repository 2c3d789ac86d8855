"""Write a simulation as a rosbag2 MCAP recording (ROS-free, with ``rosbags``).

Topics (all stamped in the events' clock, header.stamp = bag time; frame
``camera_optical_frame``):

============================  ==================================  ============================
topic                         type                                content
============================  ==================================  ============================
``/event_camera/events``      ``event_camera_msgs/msg/EventPacket``  evt3 packets of ~4 ms (like
                                                                  metavision_driver): stamp =
                                                                  the packet's first event,
                                                                  ``time_base = 0`` (decoded
                                                                  time = the events' ns),
                                                                  ``seq`` 0, 1, 2, ...
``/dvs/events``               ``dvs_msgs/msg/EventArray``         the same packets as dvs_msgs
                                                                  (``--encoding dvs|both``)
``/imu``                      ``sensor_msgs/msg/Imu``             gyro (camera optical frame,
                                                                  with bias and noise) and
                                                                  accelerometer, 1 kHz
``/ground_truth/twist``       ``geometry_msgs/msg/TwistStamped``  true angular velocity, rad/s,
                                                                  camera optical frame, 200 Hz
``/camera_info``              ``sensor_msgs/msg/CameraInfo``      plumb_bob calibration, 1 Hz
``/sim/info``                 ``std_msgs/msg/String``             one JSON object: parameters,
                                                                  gyro bias, profile, counts
============================  ==================================  ============================

Empty packets are not written. The MCAP chunks are zstd-compressed by default (standard
MCAP chunk compression; rosbags, the mcap tools and ``ros2 bag`` read it). The packets,
the CameraInfo and the writing itself are :mod:`cm_bnb_ros.io.bags.writing`'s (shared with
``cm-bnb convert``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.io.bags import writing as bw
from cm_bnb_ros.sim.simulator import SimulationResult

__all__ = ["ENCODINGS", "DEFAULT_TOPICS", "FRAME_ID", "BagSummary", "write_bag"]

#: Values of ``encoding``.
ENCODINGS = ("evt3", "dvs", "both")
FRAME_ID = "camera_optical_frame"
#: Topic of each stream (keys: events, dvs, imu, twist, camera_info, info).
DEFAULT_TOPICS = {
    "events": "/event_camera/events",
    "dvs": "/dvs/events",
    "imu": "/imu",
    "twist": "/ground_truth/twist",
    "camera_info": "/camera_info",
    "info": "/sim/info",
}
_TYPES = {
    "events": "event_camera_msgs/msg/EventPacket",
    "dvs": "dvs_msgs/msg/EventArray",
    "imu": "sensor_msgs/msg/Imu",
    "twist": "geometry_msgs/msg/TwistStamped",
    "camera_info": "sensor_msgs/msg/CameraInfo",
    "info": "std_msgs/msg/String",
}
# Order of messages with equal time stamps.
_PRIORITY = {"info": 0, "camera_info": 1, "twist": 2, "imu": 3, "events": 4, "dvs": 5}


@dataclass
class BagSummary:
    """What :func:`write_bag` wrote.

    Attributes:
        path: the bag (a ``.mcap`` file or a rosbag2 folder).
        size_bytes: bytes on disk.
        counts: messages per topic.
        n_events: events written (per event topic).
        encoding: ``evt3``, ``dvs`` or ``both``.
    """

    path: Path
    size_bytes: int
    counts: dict[str, int] = field(default_factory=dict)
    n_events: int = 0
    encoding: str = "evt3"


def write_bag(result: SimulationResult, path: str | Path, *, encoding: str = "evt3",
              packet_ms: float = 4.0, frame_id: str = FRAME_ID, compress: bool = True,
              overwrite: bool = False, topics: dict[str, str] | None = None) -> BagSummary:
    """Write ``result`` as a rosbag2 recording with MCAP storage.

    Args:
        result: a :class:`~cm_bnb_ros.sim.simulator.SimulationResult`.
        path: ``*.mcap`` for a single MCAP file, anything else for a rosbag2 folder
            (``metadata.yaml`` + ``<name>.mcap``).
        encoding: ``evt3`` (EventPacket), ``dvs`` (dvs_msgs/EventArray) or ``both``.
        packet_ms: packet length, milliseconds (> 0).
        frame_id: header.frame_id of every message.
        compress: zstd-compress the MCAP chunks.
        overwrite: replace an existing ``path``.
        topics: topic names replacing :data:`DEFAULT_TOPICS` entries.

    Returns:
        :class:`BagSummary`.

    Raises:
        ConfigError: bad encoding, packet length, topics, or ``path`` exists without
            ``overwrite``; a sensor too large for evt3 (x, y <= 2047).
        BagError: the bag cannot be written.
    """
    if not isinstance(result, SimulationResult):
        raise ConfigError(f"write_bag expects a SimulationResult, got {type(result).__name__}")
    if encoding not in ENCODINGS:
        raise ConfigError(f"encoding must be one of {', '.join(ENCODINGS)}; got {encoding!r}")
    if (isinstance(packet_ms, bool) or not isinstance(packet_ms, (int, float))
            or not math.isfinite(packet_ms) or not 0.001 <= packet_ms <= 1000.0):
        raise ConfigError(f"packet length must be in [0.001, 1000] ms; got {packet_ms!r}")
    names = dict(DEFAULT_TOPICS)
    for k, v in (topics or {}).items():
        if k not in names:
            raise ConfigError(f"unknown topic key {k!r}; keys: {', '.join(names)}")
        if not isinstance(v, str) or not v.startswith("/") or len(v) < 2:
            raise ConfigError(f"topic names must start with '/'; got {v!r} for {k}")
        names[k] = v
    cam = result.camera
    use_evt3 = encoding in ("evt3", "both")
    use_dvs = encoding in ("dvs", "both")
    if use_evt3 and (cam.width > 2048 or cam.height > 2048):
        raise ConfigError(f"evt3 holds x, y <= 2047; the sensor is {cam.width}x{cam.height}: "
                          "use --encoding dvs")
    out = bw.check_output(path, overwrite)

    store = bw.message_store()
    types = store.types
    ev = result.events
    start_ns = result.start_ns
    packet_ns = max(1, int(round(packet_ms * 1e6)))
    bounds = bw.packet_bounds(ev.t, start_ns, packet_ns)

    def evt3_msgs() -> Iterator[tuple[int, bytes]]:
        return bw.evt3_packets(store, ev, bounds, width=cam.width, height=cam.height,
                               frame_id=frame_id)

    def dvs_msgs() -> Iterator[tuple[int, bytes]]:
        return bw.dvs_packets(ev, bounds, width=cam.width, height=cam.height,
                              frame_id=frame_id)

    def imu_msgs() -> Iterator[tuple[int, bytes]]:
        gv = result.config.gyro_noise ** 2
        av = result.config.accel_noise ** 2
        cov_o = np.zeros(9)
        cov_o[0] = -1.0  # orientation unknown (REP 145)
        quat = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        for i, t in enumerate(result.imu_t):
            msg = types[_TYPES["imu"]](
                header=bw.header(types, int(t), frame_id), orientation=quat,
                orientation_covariance=cov_o,
                angular_velocity=bw.vector3(types, result.imu_gyro[i]),
                angular_velocity_covariance=np.diag([gv, gv, gv]).ravel(),
                linear_acceleration=bw.vector3(types, result.imu_accel[i]),
                linear_acceleration_covariance=np.diag([av, av, av]).ravel())
            yield int(t), bytes(store.serialize_cdr(msg, _TYPES["imu"]))

    def twist_msgs() -> Iterator[tuple[int, bytes]]:
        zero = bw.vector3(types, (0.0, 0.0, 0.0))
        for i, t in enumerate(result.gt_t):
            msg = types[_TYPES["twist"]](
                header=bw.header(types, int(t), frame_id),
                twist=types["geometry_msgs/msg/Twist"](
                    linear=zero, angular=bw.vector3(types, result.gt_omega[i])))
            yield int(t), bytes(store.serialize_cdr(msg, _TYPES["twist"]))

    def info_msgs() -> Iterator[tuple[int, bytes]]:
        end = start_ns + int(round(result.duration_s * 1e9))
        for t in range(start_ns, end + 1, 1_000_000_000):
            yield t, bw.camera_info(store, cam, t, frame_id)

    def sim_info() -> Iterator[tuple[int, bytes]]:
        st = {k: v for k, v in result.stats.items() if "seconds" not in k}
        doc = {"config": result.config.to_dict(), "gyro_bias": result.gyro_bias.tolist(),
               "profile": result.profile.to_dict(), "stats": st, "encoding": encoding,
               "packet_ms": packet_ms, "topics": {k: names[k] for k in active},
               "convention": "omega: camera angular velocity, rad/s, camera optical frame "
                             "(x right, y down, z forward); R_wc(t+dt) = R_wc(t) exp([omega dt]x)"}
        msg = types[_TYPES["info"]](data=json.dumps(doc, sort_keys=True))
        yield start_ns, bytes(store.serialize_cdr(msg, _TYPES["info"]))

    gens = {"info": sim_info, "camera_info": info_msgs, "twist": twist_msgs, "imu": imu_msgs}
    if use_evt3:
        gens["events"] = evt3_msgs
    if use_dvs:
        gens["dvs"] = dvs_msgs
    active = list(gens)
    streams = [bw.Stream(k, names[k], _TYPES[k], _PRIORITY[k], gens[k], store) for k in active]
    counts = bw.write_streams(out, streams, compress=compress)
    n_ev = len(ev) if (use_evt3 or use_dvs) else 0
    return BagSummary(out, bw.size_on_disk(out), counts, n_ev, encoding)
