"""Converting recordings into rosbag2 MCAP event bags (ROS-free; ``cm-bnb convert``).

Two conversions, both written by :func:`cm_bnb_ros.io.bags.writing.write_streams` with
the conventions of the simulated bags (``bags/sim_*.mcap``: packets of ``packet_ms``
stamped with their first event, header.stamp = bag time, evt3 ``seq`` 0, 1, 2, ...):

* :func:`convert_text` -- an Event Camera Dataset window (``events.txt``, ``calib.txt``,
  and where present ``groundtruth.txt`` / ``imu.txt`` / ``t wx wy wz`` ground truth such
  as the shared windows' ``gt_omega_window.txt``) into

  ==========================  ====================================  ======================
  ``/event_camera/events``    ``event_camera_msgs/msg/EventPacket``  evt3 (``--encoding
                                                                    evt3``), or
  ``/dvs/events``             ``dvs_msgs/msg/EventArray``            (``--encoding dvs``)
  ``/camera_info``            ``sensor_msgs/msg/CameraInfo``         plumb_bob from
                                                                    calib.txt, 1 Hz
  ``/ground_truth/pose``      ``geometry_msgs/msg/PoseStamped``      groundtruth.txt
  ``/imu``                    ``sensor_msgs/msg/Imu``                imu.txt
  ``/ground_truth/twist``     ``geometry_msgs/msg/TwistStamped``     ``t wx wy wz`` files
  ==========================  ====================================  ======================

* :func:`convert_bag` -- a bag's event topic (dvs_msgs/EventArray, or any EventPacket
  encoding) re-encoded as evt3 EventPacket or dvs_msgs/EventArray; every other topic is
  copied (ROS 2 bags: the bytes as they are; ROS 1 bags: converted field by field into
  the ROS 2 Jazzy type of the same name, the Header's ``seq`` dropped; a topic that
  cannot be converted is left out and listed).

Times: event times are rounded to the microsecond (evt3's resolution; the dataset's
9-digit seconds are microseconds up to float noise), the same for both encodings, so a
conversion to evt3 and back to dvs keeps every event's ``x, y, t (us), p``. evt3 packets
carry ``time_base = 0`` (the decoded time is the events' clock, as in the simulated
bags) unless the first event is later than :data:`TIME_BASE_ZERO_LIMIT_S` (Unix-epoch
stamps): then ``time_base`` is that event's whole second. Events must lie in
``[0, 2**31 s)`` (a ROS time stamp). Ground-truth stamps keep their nanoseconds.

Every problem is a :class:`~cm_bnb_ros.errors.InputError` or
:class:`~cm_bnb_ros.errors.ConfigError` with a one-line message, raised before the
output is written (the output appears only when complete).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.io.events import Events

if TYPE_CHECKING:
    from cm_bnb_ros.io.bags.writing import Stream

__all__ = ["ENCODINGS", "EVENT_TOPICS", "FRAME_ID", "TIME_BASE_ZERO_LIMIT_S", "ConversionSummary",
           "to_microseconds", "convert_text", "convert_bag"]

#: Values of ``encoding``.
ENCODINGS = ("evt3", "dvs")
#: The event topic written for each encoding.
EVENT_TOPICS = {"evt3": "/event_camera/events", "dvs": "/dvs/events"}
CAMERA_INFO_TOPIC = "/camera_info"
POSE_TOPIC = "/ground_truth/pose"
IMU_TOPIC = "/imu"
TWIST_TOPIC = "/ground_truth/twist"
#: header.frame_id of the events and the calibration (the frame ``cm-bnb estimate`` gives
#: the estimates of the dataset's text form).
FRAME_ID = "camera"
#: header.frame_id of the ground-truth poses (the camera's pose in the motion-capture world).
WORLD_FRAME = "world"
#: evt3 packets get time_base 0 while the first event is before this many seconds.
TIME_BASE_ZERO_LIMIT_S = 3600
_MAX_NS = (2**31 - 1) * 10**9 + 999_999_999
#: The ground-truth files a dataset folder contributes where present.
_FOLDER_GT = ("groundtruth.txt", "imu.txt", "gt_omega_window.txt")
_PRIORITY = {"camera_info": 1, "twist": 2, "pose": 2, "imu": 3, "other": 3, "events": 4}
_TYPES = {"pose": "geometry_msgs/msg/PoseStamped", "imu": "sensor_msgs/msg/Imu",
          "twist": "geometry_msgs/msg/TwistStamped"}


@dataclass
class ConversionSummary:
    """What :func:`convert_text` / :func:`convert_bag` wrote.

    Attributes:
        out: the bag written; size_bytes: its size.
        source: the input; kind: ``"text"`` or ``"bag"``.
        encoding: ``evt3`` or ``dvs``; events_topic: where the events went.
        n_events: events written; width, height: the sensor size of the packets.
        time_base_ns: evt3 ``time_base`` (0 for dvs).
        counts: messages per topic.
        rounded: events whose time was not a whole microsecond (rounded).
        reordered: whether the events had to be sorted by time.
        notes: remarks (topics left out, bad packets skipped, damage).
    """

    out: Path
    size_bytes: int
    source: str
    kind: str
    encoding: str
    events_topic: str
    n_events: int
    width: int
    height: int
    time_base_ns: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    rounded: int = 0
    reordered: bool = False
    notes: list[str] = field(default_factory=list)


def to_microseconds(events: Events, where: str) -> tuple[Events, int, bool]:
    """``events`` in time order with times rounded to the nearest microsecond (halves up).

    Returns:
        ``(events, number of times changed by the rounding, whether they were reordered)``.

    Raises:
        InputError: a time outside ``[0, 2**31 s)`` (a ROS time stamp).
    """
    t = events.t
    t_r = (t + 500) // 1000 * 1000
    if len(events) and (int(t.min()) < 0 or int(t_r.max()) > _MAX_NS):
        i = int(np.flatnonzero((t < 0) | (t_r > _MAX_NS))[0])
        raise InputError(f"{where}: event {i} is at {int(t[i])} ns, outside a ROS time stamp's "
                         "range [0, 2**31 s); shift the clock first")
    rounded = int(np.count_nonzero(t_r != t))
    out = Events(events.x, events.y, np.ascontiguousarray(t_r), events.p)
    reordered = not out.is_sorted()
    return (out.sorted_by_time() if reordered else out), rounded, reordered


def _check_encoding(encoding: str, packet_ms: float) -> int:
    if encoding not in ENCODINGS:
        raise ConfigError(f"--encoding must be one of {', '.join(ENCODINGS)}; got {encoding!r}")
    if (isinstance(packet_ms, bool) or not isinstance(packet_ms, (int, float))
            or not math.isfinite(packet_ms) or not 0.01 <= packet_ms <= 1000.0):
        raise ConfigError(f"--packet-ms must be in [0.01, 1000] ms; got {packet_ms!r}")
    return max(1, int(round(packet_ms * 1e6)))


def _event_stream(store: Any, events: Events, encoding: str, packet_ns: int, width: int,
                  height: int, frame_id: str, topic: str | None) -> tuple[Stream, int]:
    """The event topic's :class:`~cm_bnb_ros.io.bags.writing.Stream` and its time_base."""
    from cm_bnb_ros.io.bags import writing as bw

    if encoding == "evt3" and (int(events.x.max()) > 2047 or int(events.y.max()) > 2047):
        raise ConfigError(f"evt3 holds x, y <= 2047; the events reach x = {int(events.x.max())}, "
                          f"y = {int(events.y.max())}: use --encoding dvs")
    t0 = int(events.t[0])
    bounds = bw.packet_bounds(events.t, t0, packet_ns)
    tb = 0
    if encoding == "evt3" and t0 >= TIME_BASE_ZERO_LIMIT_S * 10**9:
        tb = t0 // 10**9 * 10**9
    name = topic or EVENT_TOPICS[encoding]
    if encoding == "evt3":
        def msgs() -> Iterator[tuple[int, bytes]]:
            return bw.evt3_packets(store, events, bounds, width=width, height=height,
                                   frame_id=frame_id, time_base_ns=tb)
        return bw.Stream("events", name, bw.EVENT_PACKET_TYPE, _PRIORITY["events"], msgs), tb

    def dvs() -> Iterator[tuple[int, bytes]]:
        return bw.dvs_packets(events, bounds, width=width, height=height, frame_id=frame_id)
    return bw.Stream("events", name, bw.DVS_ARRAY_TYPE, _PRIORITY["events"], dvs), 0


def _listed(key: str, topic: str, msgtype: str, items: list[tuple[int, bytes]],
            typestore: Any = None) -> Stream:
    """A stream of the listed ``(bag time, bytes)`` messages (sorted here)."""
    from cm_bnb_ros.io.bags import writing as bw

    items.sort(key=lambda m: m[0])
    return bw.Stream(key, topic, msgtype, _PRIORITY.get(key, 3), lambda: iter(items), typestore)


# ======================================================================== text form
def _ground_truth_kind(path: Path) -> str:
    """``"pose"``, ``"imu"`` or ``"twist"`` from the file name, else its column count."""
    from cm_bnb_ros.io.text_tables import check_file, data_lines

    name = path.name.lower()
    if "groundtruth" in name:
        return "pose"
    if "imu" in name:
        return "imu"
    check_file(path, "ground-truth")
    for _lineno, _line, fields in data_lines(path):
        kinds = {8: "pose", 7: "imu", 4: "twist"}
        if len(fields) in kinds:
            return kinds[len(fields)]
        raise InputError(f"{path}: {len(fields)} columns; a ground-truth file is groundtruth.txt "
                         "'t px py pz qx qy qz qw', imu.txt 't ax ay az gx gy gz' or 't wx wy wz'")
    raise InputError(f"{path}: no data; expected a ground-truth table")


def _check_stamps(t_ns: np.ndarray, path: Path) -> None:
    if t_ns.size and (int(t_ns.min()) < 0 or int(t_ns.max()) > _MAX_NS):
        raise InputError(f"{path}: a time stamp lies outside a ROS time's range [0, 2**31 s)")


def _ground_truth_stream(store: Any, path: Path, kind: str, frame_id: str) -> Stream:
    """One ground-truth file as a stream (read and serialised at once)."""
    from cm_bnb_ros.io.bags import writing as bw
    from cm_bnb_ros.io.ecd import read_groundtruth_txt, read_imu_txt
    from cm_bnb_ros.io.text_tables import read_timed_table

    T = store.types
    items: list[tuple[int, bytes]] = []
    if kind == "pose":
        g = read_groundtruth_txt(path)
        _check_stamps(g.t_ns, path)
        for t, pos, q in zip(g.t_ns.tolist(), g.position, g.quaternion):
            msg = T[_TYPES["pose"]](header=bw.header(T, t, WORLD_FRAME), pose=T[
                "geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](
                    x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))))
            items.append((t, bytes(store.serialize_cdr(msg, _TYPES["pose"]))))
        return _listed("pose", POSE_TOPIC, _TYPES["pose"], items)
    if kind == "imu":
        imu = read_imu_txt(path)
        _check_stamps(imu.t_ns, path)
        cov_o = np.zeros(9)
        cov_o[0] = -1.0  # orientation unknown (REP 145); zero covariances: unknown
        quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        for t, a, g in zip(imu.t_ns.tolist(), imu.accel, imu.gyro):
            msg = T[_TYPES["imu"]](
                header=bw.header(T, t, frame_id), orientation=quat, orientation_covariance=cov_o,
                angular_velocity=bw.vector3(T, g), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=bw.vector3(T, a), linear_acceleration_covariance=np.zeros(9))
            items.append((t, bytes(store.serialize_cdr(msg, _TYPES["imu"]))))
        return _listed("imu", IMU_TOPIC, _TYPES["imu"], items)
    t_ns, w = read_timed_table(path, ("t", "wx", "wy", "wz"), "angular velocity")
    _check_stamps(t_ns, path)
    zero = bw.vector3(T, (0.0, 0.0, 0.0))
    for t, v in zip(t_ns.tolist(), w):
        msg = T[_TYPES["twist"]](header=bw.header(T, t, frame_id), twist=T[
            "geometry_msgs/msg/Twist"](linear=zero, angular=bw.vector3(T, v)))
        items.append((t, bytes(store.serialize_cdr(msg, _TYPES["twist"]))))
    return _listed("twist", TWIST_TOPIC, _TYPES["twist"], items)


def text_inputs(path: str | Path, calib: str | Path | None, gt: Sequence[str | Path] | None
                ) -> tuple[Path, Path, list[Path]]:
    """The events.txt, the calib.txt and the ground-truth files of a text input: a
    dataset folder (its ``events.txt``, ``calib.txt``, and ``groundtruth.txt`` /
    ``imu.txt`` / ``gt_omega_window.txt`` where present, unless ``gt`` is given) or an
    ``events.txt`` (the
    ``calib.txt`` beside it unless ``calib`` is given; only the ``gt`` files given).

    Raises:
        InputError: no events.txt; ConfigError: no calib.txt (the message says which).
    """
    p = Path(path).expanduser()
    folder = p if p.is_dir() else p.parent
    events = p / "events.txt" if p.is_dir() else p
    if not events.is_file():
        raise InputError(f"{p} holds no events.txt; pass the dataset folder or its events.txt")
    cal = Path(calib).expanduser() if calib is not None else folder / "calib.txt"
    if not cal.is_file():
        raise ConfigError(f"no calibration: {cal} does not exist; pass --calib calib.txt")
    if gt is None:
        found = [folder / n for n in _FOLDER_GT] if p.is_dir() else []
        gts = [f for f in found if f.is_file()]
    else:
        gts = [Path(g).expanduser() for g in gt]
    return events, cal, gts


def convert_text(path: str | Path, out: str | Path, *, calib: str | Path | None = None,
                 gt: Sequence[str | Path] | None = None, encoding: str = "evt3",
                 packet_ms: float = 4.0, frame_id: str = FRAME_ID, topic: str | None = None,
                 compress: bool = True, overwrite: bool = False) -> ConversionSummary:
    """Convert an Event Camera Dataset folder or ``events.txt`` (see the module docstring).

    Args:
        path: the folder or the events.txt; calib, gt: see :func:`text_inputs`.
        out: ``*.mcap`` (one file) or a rosbag2 folder name.
        encoding: ``evt3`` or ``dvs``; packet_ms: packet length, ms.
        frame_id: header.frame_id of the events, CameraInfo and IMU.
        topic: the event topic (default :data:`EVENT_TOPICS` of the encoding).
        compress: zstd MCAP chunks; overwrite: replace an existing ``out``.

    Raises:
        InputError: a missing or malformed file (the strict readers: the line number),
            events outside the calibration's image or a ROS time's range.
        ConfigError: bad encoding / packet length, no calibration, ``out`` exists.
        BagError: the bag cannot be written.
    """
    from cm_bnb_ros.io.bags import writing as bw
    from cm_bnb_ros.io.ecd import read_calib_txt, read_events_txt

    packet_ns = _check_encoding(encoding, packet_ms)
    target = bw.check_output(out, overwrite)
    events_file, cal, gts = text_inputs(path, calib, gt)
    camera = read_calib_txt(cal)
    kinds = [_ground_truth_kind(g) for g in gts]
    dup = {k for k in kinds if kinds.count(k) > 1}
    if dup:
        raise ConfigError(f"--gt gives two {dup.pop()} files; give one of each kind")
    raw = read_events_txt(events_file)
    if len(raw) == 0:  # pragma: no cover - the reader refuses a file without data
        raise InputError(f"{events_file}: no events")
    xmax, ymax = int(raw.x.max()), int(raw.y.max())
    if xmax >= camera.width or ymax >= camera.height:
        raise InputError(f"{events_file}: events reach x = {xmax}, y = {ymax}, outside the "
                         f"{camera.width}x{camera.height} image of {cal}; pass the right "
                         "calibration (its 'width height' line)")
    events, rounded, reordered = to_microseconds(raw, str(events_file))
    store = bw.message_store()
    ev_stream, tb = _event_stream(store, events, encoding, packet_ns, camera.width,
                                  camera.height, frame_id, topic)
    streams = [_ground_truth_stream(store, g, k, frame_id) for g, k in zip(gts, kinds)]
    firsts = [int(events.t[0])]
    for s in streams:
        m = next(s.messages(), None)
        if m is not None:
            firsts.append(m[0])
    first, last = min(firsts), int(events.t[-1])

    def infos() -> Iterator[tuple[int, bytes]]:
        for t in range(first, last + 1, 1_000_000_000):
            yield t, bw.camera_info(store, camera, t, frame_id)

    cam_stream = bw.Stream("camera_info", CAMERA_INFO_TOPIC, bw.CAMERA_INFO_TYPE,
                           _PRIORITY["camera_info"], infos)
    all_streams = [cam_stream, *streams, ev_stream]
    counts = bw.write_streams(target, all_streams, compress=compress)
    notes = []
    if reordered:
        notes.append(f"{events_file}: the events were not in time order; sorted (stable)")
    return ConversionSummary(target, bw.size_on_disk(target), str(events_file), "text", encoding,
                             ev_stream.topic, len(events), camera.width, camera.height, tb,
                             counts, rounded, reordered, notes)


# ============================================================================ bags
def _to_ros2(obj: Any, typename: str, store: Any) -> Any:
    """A rosbags ROS 1 message object as the ROS 2 type ``typename`` of ``store``: fields
    matched by name (case-insensitive: ``K`` -> ``k``), fields ROS 2 lacks (the Header's
    ``seq``) dropped.

    Raises:
        KeyError: a ROS 2 field the ROS 1 message lacks, or an unknown type.
    """
    from rosbags.interfaces import Nodetype

    _consts, fields = store.fielddefs[typename]
    have = {f.name.lower(): f.name for f in dataclasses.fields(obj)}
    kw = {}
    for name, (kind, desc) in fields:
        src = name if name in have.values() else have.get(name.lower())
        if src is None:
            raise KeyError(f"{typename} field {name!r} is not in the ROS 1 message")
        v = getattr(obj, src)
        if kind == Nodetype.NAME:
            v = _to_ros2(v, desc, store)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and desc[0][0] == Nodetype.NAME:
            v = [_to_ros2(x, desc[0][1], store) for x in v]
        kw[name] = v
    return store.types[typename](**kw)


def _copied(bag: Any, topics: list[Any], store: Any, notes: list[str]) -> list[Stream]:
    """The bag's other topics as streams (ROS 2: the bytes; ROS 1: converted)."""
    from cm_bnb_ros.io.bags import writing as bw

    if not topics:
        return []
    per: dict[str, list[tuple[int, bytes]]] = {t.name: [] for t in topics}
    bad: dict[str, str] = {}
    for m in bag.raw_messages([t.name for t in topics]):
        if m.topic in bad:
            continue
        if not bag.is_ros1:
            per[m.topic].append((m.timestamp_ns, bytes(m.data)))
            continue
        try:
            obj = _to_ros2(bag.deserialize(m.data, m.msgtype, m.topic), m.msgtype, store)
            per[m.topic].append((m.timestamp_ns, bytes(store.serialize_cdr(obj, m.msgtype))))
        except Exception as e:  # noqa: BLE001  (unknown type, missing field, bad value)
            bad[m.topic] = f"{type(e).__name__}: {e}"
    out = []
    for t in topics:
        if not bag.is_ros1 and t.msgtype not in bag.typestore.fielddefs:
            bad[t.name] = "the bag has no definition of its type"
        if t.name in bad:
            notes.append(f"topic {t.name} ({t.msgtype}) left out: it cannot be converted to "
                         f"ROS 2 ({bad[t.name]})")
            continue
        key = "camera_info" if t.msgtype == bw.CAMERA_INFO_TYPE else "other"
        out.append(_listed(key, t.name, t.msgtype, per[t.name],
                           None if bag.is_ros1 else bag.typestore))
    return out


def convert_bag(path: str | Path, out: str | Path, *, encoding: str = "evt3",
                events_topic: str | None = None, packet_ms: float = 4.0,
                frame_id: str | None = None, topic: str | None = None, compress: bool = True,
                overwrite: bool = False) -> ConversionSummary:
    """Re-encode a bag's event topic and copy the rest (see the module docstring).

    Args:
        path: a ROS 1 ``.bag``, rosbag2 folder, ``.mcap`` or ``.db3``.
        out: ``*.mcap`` (one file) or a rosbag2 folder name (not the input).
        encoding: ``evt3`` or ``dvs``; packet_ms: packet length, ms.
        events_topic: the event topic to convert (default: the bag's only one).
        frame_id: header.frame_id of the packets (default: the input messages').
        topic: the output event topic (default :data:`EVENT_TOPICS` of the encoding; it
            replaces the input's event topic).
        compress, overwrite: see :func:`convert_text`.

    Raises:
        BagError: an unreadable bag, no or several event topics.
        InputError: no events, times outside a ROS time's range.
        ConfigError: bad options, ``out`` exists, a copied topic named like the output's
            event topic.
    """
    from cm_bnb_ros.io.bags import writing as bw
    from cm_bnb_ros.io.bags import open_bag, read_events

    packet_ns = _check_encoding(encoding, packet_ms)
    src = Path(path).expanduser()
    target = bw.check_output(out, overwrite)
    if target.resolve() == src.resolve():
        raise ConfigError(f"the output {target} is the input; write to another path")
    events, rep = read_events(src, events_topic)
    notes = [rep.damage] if rep.damage else []
    if rep.n_bad:
        notes.append(f"{rep.n_bad} bad packet(s) skipped (first: {rep.bad_packets[0].reason})")
    if len(events) == 0:
        raise InputError(f"no events in topic {rep.topic} of {src} ({rep.summary()}); nothing "
                         "to convert")
    events, rounded, reordered = to_microseconds(events, f"{src} {rep.topic}")
    width = rep.width or int(events.x.max()) + 1
    height = rep.height or int(events.y.max()) + 1
    store = bw.message_store()
    with open_bag(src) as bag:
        frame = frame_id
        if frame is None:
            frame = next((str(getattr(getattr(m.message, "header", None), "frame_id", "") or "")
                          for m in bag.messages([rep.topic])), "") or FRAME_ID
        ev_stream, tb = _event_stream(store, events, encoding, packet_ns, width, height, frame,
                                      topic)
        others = [t for t in bag.topics.values() if t.name != rep.topic]
        clash = [t.name for t in others if t.name == ev_stream.topic]
        if clash:
            raise ConfigError(f"{src} already has a topic {clash[0]}; name the converted events "
                              "otherwise (--topic)")
        copied = _copied(bag, others, store, notes)
    counts = bw.write_streams(target, [*copied, ev_stream], compress=compress)
    if reordered:
        notes.append(f"{src} {rep.topic}: the events were not in time order; sorted (stable)")
    return ConversionSummary(target, bw.size_on_disk(target), str(src), "bag", encoding,
                             ev_stream.topic, len(events), width, height, tb, counts, rounded,
                             reordered, notes)
