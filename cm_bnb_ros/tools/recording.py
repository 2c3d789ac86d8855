"""``cm-bnb estimate``'s (and ``cm-bnb render``'s) input: events and calibration.

:func:`load_input` reads

* a bag -- ROS 1 ``.bag``, rosbag2 folder, ``.mcap`` or ``.db3`` -- with an event topic
  (``event_camera_msgs/EventPacket``, ``event_array_msgs/EventArray`` or
  ``dvs_msgs/EventArray``: anything :func:`cm_bnb_ros.io.bags.events.read_events` decodes);
* an Event Camera Dataset folder (``events.txt`` and ``calib.txt``) or an ``events.txt``
  (then the ``calib.txt`` beside it is used unless a calibration is given), read by
  :func:`cm_bnb_ros.io.events_text.read_events_text`: the events before its first bad
  line, or (``skip_bad``, ``--skip-bad``) every good line; the bad lines are noted.

A damaged bag is read as far as it is readable (:mod:`cm_bnb_ros.io.bags.salvage`); where its
damage starts is noted too. The notes are printed on stderr by ``cm-bnb estimate``.

The camera (:func:`resolve_camera`) comes from ``--fx/--fy/--cx/--cy/--width/--height
[/--dist]``, a ``calib.txt`` (``--calib``), a bag's ``sensor_msgs/CameraInfo`` topic
(``--camera-info-topic``; the only CameraInfo topic of the bag is used when none is named;
converted by :func:`cm_bnb_ros.io.camera_info.camera_from_info`) or, for the dataset's
text form, the ``calib.txt`` beside the events. Every problem is an
:class:`~cm_bnb_ros.errors.InputError` / :class:`~cm_bnb_ros.errors.ConfigError` raised
before anything is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import BagError, ConfigError, InputError

__all__ = ["CAMERA_INFO_TYPE", "DEFAULT_FRAME", "LoadedInput", "load_input", "resolve_camera"]

CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
#: The frame of the estimates when the input names none.
DEFAULT_FRAME = "camera"


@dataclass
class LoadedInput:
    """Events and calibration of one input (see :func:`load_input`).

    Attributes:
        path: the input as given; kind: ``"bag"`` or ``"ecd"`` (events.txt).
        events: :class:`~cm_bnb_ros.io.events.Events` (t int64 ns).
        camera: the :class:`~cm_bnb_ros.core.model.camera.CameraModel`; camera_source: where it
            came from (for the summary).
        frame_id: the camera frame (from the event messages, else ``"camera"``).
        read_report: the bag's :class:`~cm_bnb_ros.io.bags.events.ReadReport` (None for text).
        events_file: the events file read (text inputs).
        text_report: its :class:`~cm_bnb_ros.io.events_text.TextReadReport` (None for bags).
        notes: remarks for the summary.
    """

    path: Path
    kind: str
    events: Any
    camera: Any
    camera_source: str
    frame_id: str = DEFAULT_FRAME
    read_report: Any = None
    events_file: Path | None = None
    notes: list[str] = field(default_factory=list)
    text_report: Any = None


def _input_kind(p: Path) -> tuple[str, Path | None]:
    """``("bag", None)`` or ``("ecd", events.txt path)``."""
    if not p.exists():
        raise InputError(f"no such input: {p}; pass a bag (.bag, .mcap, .db3, rosbag2 folder), "
                         "an Event Camera Dataset folder or an events.txt")
    if p.is_dir():
        if (p / "metadata.yaml").is_file() or any(
                c.suffix in (".mcap", ".db3") for c in p.iterdir() if c.is_file()):
            return "bag", None
        if (p / "events.txt").is_file():
            return "ecd", p / "events.txt"
        raise InputError(f"{p} is a folder with neither a rosbag2 recording (metadata.yaml, "
                         "*.mcap, *.db3) nor an events.txt; pass a bag or a dataset folder")
    if p.suffix.lower() == ".txt":
        return "ecd", p
    return "bag", None


def _bag_camera(bag: Any, topic: str | None) -> tuple[Any, str]:
    if topic is None:
        cands = [t for t in bag.topics.values() if t.msgtype == CAMERA_INFO_TYPE]
        if len(cands) != 1:
            what = "no CameraInfo topic" if not cands else \
                f"{len(cands)} CameraInfo topics ({', '.join(t.name for t in cands)})"
            raise ConfigError(f"no calibration: {bag.path} has {what}; pass --camera-info-topic, "
                              "--calib calib.txt or --fx --fy --cx --cy --width --height [--dist]")
        info = cands[0]
    else:
        info = bag.resolve_topic(topic)
        if info.msgtype != CAMERA_INFO_TYPE:
            raise ConfigError(f"--camera-info-topic {info.name} has type {info.msgtype}, not "
                              f"{CAMERA_INFO_TYPE}; topics: {bag.topic_list()}")
    from cm_bnb_ros.io.camera_info import camera_from_info

    for m in bag.messages([info.name]):
        return camera_from_info(m.message, f"{bag.path} {info.name}"), f"{info.name} (CameraInfo)"
    raise ConfigError(f"no calibration: the CameraInfo topic {info.name} of {bag.path} has no "
                      "messages; pass --calib or --fx ... instead")


def _explicit_camera(args: Any) -> Any | None:
    from cm_bnb_ros.core.model.camera import CameraModel
    from cm_bnb_ros.tools.options import parse_floats

    names = ("fx", "fy", "cx", "cy", "width", "height")
    given = {n: getattr(args, n, None) for n in names}
    if all(v is None for v in given.values()):
        if getattr(args, "dist", None) is not None:
            raise ConfigError("--dist needs --fx --fy --cx --cy --width --height too")
        return None
    missing = [f"--{n}" for n, v in given.items() if v is None]
    if missing:
        raise ConfigError(f"an explicit calibration needs --fx --fy --cx --cy --width --height; "
                          f"missing {' '.join(missing)}")
    dist = parse_floats(getattr(args, "dist", None), 5, "--dist", "k1,k2,p1,p2,k3") or (0.0,) * 5
    try:
        return CameraModel(given["fx"], given["fy"], given["cx"], given["cy"], given["width"],
                           given["height"], dist=dist)
    except InputError as e:
        raise ConfigError(f"bad calibration options: {e}") from None


def resolve_camera(args: Any, kind: str, events_file: Path | None, bag: Any = None
                   ) -> tuple[Any, str]:
    """The camera from the options (explicit values, --calib, --camera-info-topic) or the
    input's own calibration; ``(model, description of the source)``."""
    from cm_bnb_ros.io.ecd import read_calib_txt

    explicit = _explicit_camera(args)
    calib = getattr(args, "calib", None)
    info_topic = getattr(args, "camera_info_topic", None)
    chosen = [n for n, v in (("--fx ...", explicit), ("--calib", calib),
                             ("--camera-info-topic", info_topic)) if v is not None]
    if len(chosen) > 1:
        raise ConfigError(f"give one calibration: {' and '.join(chosen)} were both given")
    if explicit is not None:
        return explicit, "options"
    if calib is not None:
        return read_calib_txt(calib), str(calib)
    if kind == "ecd":
        if info_topic is not None:
            raise ConfigError("--camera-info-topic is for bags; this input is an events.txt: "
                              "pass --calib or --fx ...")
        beside = events_file.parent / "calib.txt"
        if not beside.is_file():
            raise ConfigError(f"no calibration: {beside} does not exist; pass --calib "
                              "calib.txt or --fx --fy --cx --cy --width --height [--dist]")
        return read_calib_txt(beside), str(beside)
    return _bag_camera(bag, info_topic)


#: events messages :func:`_first_frame_id` tries before it gives up
_FRAME_TRIES = 100


def _first_frame_id(bag: Any, topic: str) -> tuple[str, str | None]:
    """``(header.frame_id of the first readable message on topic, None)`` (``""`` if it has
    none), skipping messages that cannot be deserialised (the packet reader reports them);
    ``("", why)`` if none of the first :data:`_FRAME_TRIES` can be, or the bag cannot be read."""
    why = None
    try:
        for k, m in enumerate(bag.raw_messages([topic])):
            if k >= _FRAME_TRIES:
                break
            try:
                msg = bag.deserialize(m.data, m.msgtype, m.topic)
            except BagError as e:
                why = why or str(e)
                continue
            return str(getattr(getattr(msg, "header", None), "frame_id", "") or ""), None
    except BagError as e:
        return "", str(e)
    return "", why


def load_input(args: Any) -> LoadedInput:
    """Read the events and the calibration named by ``args`` (``input``, ``events_topic``,
    camera options, ``skip_bad``); check that every event lies on the camera's image.

    Raises:
        InputError / BagError: missing, corrupt or empty input, missing topic.
        ConfigError: missing or contradictory calibration.
    """
    from cm_bnb_ros.io.bags import open_bag, read_events
    from cm_bnb_ros.io.events_text import read_events_text

    p = Path(args.input).expanduser()
    kind, events_file = _input_kind(p)
    notes: list[str] = []
    if kind == "ecd":
        if getattr(args, "events_topic", None):
            raise ConfigError("--events-topic is for bags; this input is an events.txt")
        camera, source = resolve_camera(args, kind, events_file)
        events, text_report = read_events_text(events_file,
                                               skip_bad=bool(getattr(args, "skip_bad", False)))
        if text_report.n_bad:
            notes.append(text_report.summary())
        report = None
        frame = getattr(args, "frame_id", None) or DEFAULT_FRAME
    else:
        with open_bag(p) as bag:
            # check the topic and the calibration before decoding every packet
            topic = getattr(args, "events_topic", None)
            if topic is not None:
                bag.resolve_topic(topic)
            camera, source = resolve_camera(args, kind, None, bag)
            events, report = read_events(p, topic)
            frame = getattr(args, "frame_id", None)
            if not frame:
                frame, why = _first_frame_id(bag, report.topic)
                if why is not None:
                    notes.append(f"no frame_id could be read from the messages on "
                                 f"{report.topic} ({why}); the estimates are in frame "
                                 f"'{DEFAULT_FRAME}' (--frame-id sets it)")
                frame = frame or DEFAULT_FRAME
        text_report = None
        if report.damage:
            notes.append(report.damage)
        if report.width and (report.width, report.height) != (camera.width, camera.height):
            notes.append(f"the event messages say the sensor is {report.width}x{report.height}; "
                         f"the calibration is {camera.width}x{camera.height}")
    if len(events) == 0:
        where = f"topic {report.topic} of {p}" if report is not None else str(events_file)
        extra = f" ({report.summary()})" if report is not None and report.n_messages else ""
        if text_report is not None and text_report.n_bad:
            extra = f" ({text_report.summary()})"
        raise InputError(f"no events in {where}{extra}; nothing to estimate")
    xmax, ymax = int(events.x.max()), int(events.y.max())
    if xmax > camera.width - 1 or ymax > camera.height - 1:
        bad = int(np.count_nonzero((events.x > camera.width - 1) | (events.y > camera.height - 1)))
        said = (f" (the event messages say {report.width}x{report.height})"
                if report is not None and report.width else "")
        raise ConfigError(f"{bad} event(s) lie outside the {camera.width}x{camera.height} image of "
                          f"the calibration ({source}): x up to {xmax}, y up to {ymax}; the "
                          f"calibration does not match the sensor{said}")
    return LoadedInput(path=p, kind=kind, events=events, camera=camera, camera_source=source,
                       frame_id=frame, read_report=report, events_file=events_file, notes=notes,
                       text_report=text_report)
