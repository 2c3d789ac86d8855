"""``cm-bnb convert``: an Event Camera Dataset window or a dvs_msgs / EventPacket bag into a
rosbag2 MCAP that the node and ``cm-bnb estimate`` read.

:func:`add_parser` builds the subcommand's options; :func:`handle` runs
:func:`run_convert` (the work is :mod:`cm_bnb_ros.io.transcode`'s) and prints one
summary line (notes on stderr). Bad inputs or options raise
:class:`~cm_bnb_ros.errors.InputError` / :class:`~cm_bnb_ros.errors.ConfigError`: one
line on stderr, exit status 2, nothing written.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.tools.options import add_command

__all__ = ["add_parser", "handle", "run_convert", "format_summary"]

_DESCRIPTION = """\
Convert a recording into a rosbag2 MCAP (OUT.mcap: one file; any other name: a rosbag2
folder) that the rotation_estimator node (replayed) and 'cm-bnb estimate' read.

INPUT is either the Event Camera Dataset's text form -- a folder with events.txt and
calib.txt (and groundtruth.txt / imu.txt / gt_omega_window.txt, converted where
present), or an events.txt
(with --calib, default: the calib.txt beside it) -- or a bag with an event topic
(dvs_msgs/EventArray or event_camera_msgs/EventPacket: a ROS 1 .bag, a rosbag2 folder,
an .mcap or .db3, e.g. the dataset's own bags). The events are written as packets of
--packet-ms, stamped with their first event, on /event_camera/events (evt3 EventPacket)
or /dvs/events (dvs_msgs/EventArray); event times are kept to the microsecond (evt3's
resolution; rounded where they are not whole microseconds), so evt3 -> dvs -> evt3 keeps
every event. Text input adds /camera_info (sensor_msgs/CameraInfo, plumb_bob, from
calib.txt), /ground_truth/pose (geometry_msgs/PoseStamped, groundtruth.txt), /imu
(sensor_msgs/Imu, imu.txt) and /ground_truth/twist (geometry_msgs/TwistStamped, a
't wx wy wz' file); a bag's other topics are copied (ROS 1 ones converted to ROS 2)."""

_EPILOG = """\
exit status: 0 written, 2 bad input or options (one line on stderr; nothing written),
1 the bag could not be written.

examples:
  cm-bnb convert DATASET_FOLDER poster.mcap   (a folder with events.txt, calib.txt)
  cm-bnb convert events.txt --calib calib.txt --gt groundtruth.txt --gt imu.txt out.mcap
  cm-bnb convert shapes_rotation.bag shapes_evt3.mcap --encoding evt3
  cm-bnb convert shapes_evt3.mcap shapes_dvs.mcap --encoding dvs"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``convert`` subcommand: a dataset window or an event bag into an MCAP."""
    from cm_bnb_ros.io.transcode import ENCODINGS

    p = add_command(subparsers, "convert",
                    help="convert an Event Camera Dataset window or a dvs/EventPacket bag to MCAP",
                    description=_DESCRIPTION, epilog=_EPILOG, handler=handle)
    p.add_argument("input", metavar="INPUT", help="events.txt, dataset folder, or a bag")
    p.add_argument("out", metavar="OUT", help="output bag: OUT.mcap (one file) or a folder name")
    p.add_argument("--encoding", choices=ENCODINGS, default="evt3",
                   help="evt3 EventPacket (default) or dvs_msgs/EventArray")
    t = p.add_argument_group("text input")
    t.add_argument("--calib", metavar="CALIB_TXT", default=None,
                   help="calib.txt (default: the one beside events.txt / in the folder)")
    t.add_argument("--gt", action="append", default=None, metavar="FILE",
                   help="ground truth to add (repeatable): groundtruth.txt, imu.txt or a "
                        "'t wx wy wz' file (default for a folder: its groundtruth.txt, imu.txt and "
                        "gt_omega_window.txt)")
    b = p.add_argument_group("bag input")
    b.add_argument("--events-topic", metavar="T", default=None,
                   help="the event topic to convert (default: the bag's only one)")
    o = p.add_argument_group("output")
    o.add_argument("--topic", metavar="T", default=None,
                   help="the output event topic (default /event_camera/events for evt3, "
                        "/dvs/events for dvs)")
    o.add_argument("--packet-ms", type=float, default=4.0, metavar="MS",
                   help="packet length, milliseconds (default 4)")
    o.add_argument("--frame-id", metavar="F", default=None,
                   help="header.frame_id of the events (default: 'camera' for text input, the "
                        "input messages' for a bag)")
    o.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    o.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    return p


def run_convert(args: Any) -> dict:
    """Convert ``args.input`` into ``args.out``; returns the JSON-ready summary.

    Raises:
        ConfigError, InputError, BagError: bad options or input (nothing is written).
    """
    from pathlib import Path

    from cm_bnb_ros.io.transcode import FRAME_ID, convert_bag, convert_text
    from cm_bnb_ros.tools.recording import _input_kind

    topic = getattr(args, "topic", None)
    if topic is not None and (not topic.startswith("/") or len(topic) < 2):
        raise ConfigError(f"--topic must be a topic name starting with '/'; got {topic!r}")
    kind, _events = _input_kind(Path(args.input).expanduser())
    common = dict(encoding=args.encoding, packet_ms=args.packet_ms, topic=topic,
                  overwrite=bool(args.overwrite))
    if kind == "ecd":
        if getattr(args, "events_topic", None):
            raise ConfigError("--events-topic is for bags; this input is the dataset's text form")
        s = convert_text(args.input, args.out, calib=args.calib, gt=args.gt,
                         frame_id=args.frame_id or FRAME_ID, **common)
    else:
        for name, value in (("--calib", args.calib), ("--gt", args.gt)):
            if value is not None:
                raise ConfigError(f"{name} is for the dataset's text form; this input is a bag "
                                  "(its own topics are copied)")
        s = convert_bag(args.input, args.out, events_topic=args.events_topic,
                        frame_id=args.frame_id, **common)
    return {"out": str(s.out), "bytes": s.size_bytes, "input": s.source, "kind": s.kind,
            "encoding": s.encoding, "events_topic": s.events_topic, "events": s.n_events,
            "width": s.width, "height": s.height, "time_base_ns": s.time_base_ns,
            "messages": s.counts, "rounded_to_us": s.rounded, "reordered": s.reordered,
            "notes": s.notes}


def format_summary(s: dict) -> str:
    """One line: what was written where."""
    topics = ", ".join(f"{k} {v}" for k, v in s["messages"].items())
    return (f"wrote {s['out']} ({s['bytes']} bytes) from {s['input']}: {s['events']} events "
            f"({s['width']}x{s['height']}) as {s['encoding']} on {s['events_topic']}; "
            f"messages: {topics}")


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb convert``: the summary on stdout, the notes on stderr."""
    s = run_convert(args)
    for note in s["notes"]:
        print(f"cm-bnb convert: {note}", file=sys.stderr)
    if s["rounded_to_us"]:
        print(f"cm-bnb convert: {s['rounded_to_us']} event time(s) rounded to the microsecond",
              file=sys.stderr)
    print(json.dumps(s) if args.json else format_summary(s))
    return 0
