"""``cm-bnb record OUT --topics ...``: record live topics into an MCAP rosbag2 (rclpy + rosbags).

OUT ending in ``.mcap`` is one self-contained MCAP file (written as a rosbag2 folder
``OUT.recording`` by rosbags' writer, whose ``.mcap`` is moved to OUT when the recording
closes); any other OUT is the rosbag2 bag folder itself (like
``ros2 bag record -s mcap -o OUT``: ``metadata.yaml`` and ``OUT/OUT.mcap``). Each topic is
subscribed once its first publisher is discovered, with its published type and a QoS
adapted to the publishers (RELIABLE only if every publisher is reliable, TRANSIENT_LOCAL
only if every one is; KeepLast(1000)), and the serialised messages are written as they
arrive (no deserialisation), each stamped with the time the middleware received it (the
``received_timestamp`` of its message info, on the system clock that ``time.time_ns()``
reads; the time of the callback where the middleware gives none: :func:`received_ns`), so
a recorder that falls behind a burst does not shift the times it records; when the bag
closes, each MCAP chunk gets the CRC of its records
(:func:`~cm_bnb_ros.io.bags.writing.write_chunk_crcs`). The recording loop waits
on a wait set of every subscription (rclpy's ``WaitSet``, as ``rclpy.wait_for_message``
uses it) and, at each wake-up, takes every message waiting on each (a burst costs one
wake-up, not one per message). No executor: a wake-up of rclpy's SingleThreadedExecutor
cost ~0.75 ms of CPU here (its wait set built again in Python), and at the former 50
wake-ups per second the idle recorder took 4 % of a core from the node it records.

Recording stops on SIGINT/SIGTERM, after ``--duration`` seconds, or after
``--max-messages`` messages; the bag is then closed (its metadata written) and a summary
printed. :func:`add_parser` builds the subcommand's options and :func:`handle` runs it.
rclpy is imported by :func:`run_record` only (``replay`` and ``record`` are the tools that
use it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cm_bnb_ros.errors import BagError, ConfigError
from cm_bnb_ros.tools.options import add_command

__all__ = ["RecordOptions", "RecordReport", "run_record", "received_ns", "add_parser", "handle"]


@dataclass(frozen=True)
class RecordOptions:
    """Options of :func:`run_record` (see ``cm-bnb record --help``)."""

    out: str
    topics: tuple[str, ...]
    duration_s: float = 0.0     # 0: until a signal
    max_messages: int = 0       # 0: no limit
    quiet: bool = False


@dataclass
class RecordReport:
    """Messages written per topic, and the bag folder."""

    path: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def received_ns(info: Any) -> int:
    """When the middleware received a message, ns since the epoch
    (:func:`~cm_bnb_ros.io.stream.receive_time_ns` of ``info``, rclpy's message info passed
    to a subscription callback that takes two arguments), or ``time.time_ns()`` where it
    gives none."""
    from cm_bnb_ros.io.stream import receive_time_ns

    t = receive_time_ns(info)
    return time.time_ns() if t is None else t


#: The recording loop's longest wait for a message, s: how soon it notices a signal,
#: ``--duration`` or a new topic's publisher when nothing arrives.
_WAKE_S = 0.1
_WAKE_NS = int(_WAKE_S * 1e9)
#: Messages taken from one subscription after a wake-up at most (:func:`_drain`).
_DRAIN_MAX = 64


def _drain(sub: Any, callback: Any) -> None:
    """Write the messages already waiting on ``sub`` (an rclpy subscription made with
    ``raw=True``) through ``callback`` (``(data, info)``), :data:`_DRAIN_MAX` at most: a
    burst costs one wake-up, not one per message."""
    for _ in range(_DRAIN_MAX):
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, True)
        if taken is None:
            return
        callback(taken[0], taken[1])


def _log(opts: RecordOptions, text: str) -> None:
    if not opts.quiet:
        print(f"[record] {text}", file=sys.stderr, flush=True)


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    store = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(store)
    return store


def _ensure_type(store, msgtype: str) -> None:
    """Register ``msgtype`` (and what it uses) from installed ``.msg`` files if unknown."""
    from rosbags.typesys import get_types_from_msg

    todo = [msgtype]
    seen = set()
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    while todo:
        name = todo.pop()
        if name in store.fielddefs or name in seen:
            continue
        seen.add(name)
        pkg, sub, typ = name.split("/")
        for pre in prefixes:
            f = Path(pre) / "share" / pkg / sub / f"{typ}.msg"
            if f.is_file():
                new = get_types_from_msg(f.read_text(encoding="utf-8"), name)
                missing = set()
                for fields in new.values():
                    for _fname, desc in fields[1]:
                        missing.update(_refs(desc))
                unknown = [m for m in missing if m not in store.fielddefs and m != name]
                if unknown:
                    todo.append(name)
                    seen.discard(name)
                    todo.extend(unknown)
                    break
                store.register(new)
                break
        else:
            raise BagError(f"no message definition for {name} (looked in "
                           f"{', '.join(prefixes)}/share/{pkg}/{sub}); cannot record it")


def _refs(desc) -> set[str]:
    out = set()
    try:
        kind, rest = desc
    except (TypeError, ValueError):
        return out
    if getattr(kind, "name", "") == "NAME":
        out.add(rest)
    elif getattr(kind, "name", "") in ("ARRAY", "SEQUENCE"):
        out |= _refs(rest[0])
    return out


def _rosbags_qos(info):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    q = info.qos_profile

    def enum(cls, value, default):
        try:
            return cls[value.name]
        except (KeyError, AttributeError):
            return default

    zero = QosTime(0, 0)
    return Qos(history=enum(QosHistory, q.history, QosHistory.KEEP_LAST), depth=int(q.depth),
               reliability=enum(QosReliability, q.reliability, QosReliability.RELIABLE),
               durability=enum(QosDurability, q.durability, QosDurability.VOLATILE),
               deadline=zero, lifespan=zero,
               liveliness=enum(QosLiveliness, q.liveliness, QosLiveliness.AUTOMATIC),
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


def run_record(opts: RecordOptions) -> RecordReport:
    """Record until stopped (see the module docstring).

    Raises:
        ConfigError: bad options or OUT exists; BagError: a type cannot be recorded.
    """
    topics = []
    for t in opts.topics:
        t = t.strip()
        if not t:
            raise ConfigError("--topics: empty topic name")
        topics.append(t if t.startswith("/") else "/" + t)
    if not topics:
        raise ConfigError("--topics: give at least one topic to record")
    if opts.duration_s < 0 or not math.isfinite(opts.duration_s):
        raise ConfigError(f"--duration must be >= 0 seconds; got {opts.duration_s!r}")
    if opts.max_messages < 0:
        raise ConfigError(f"--max-messages must be >= 0; got {opts.max_messages!r}")
    out = Path(opts.out).expanduser()
    if out.exists():
        raise ConfigError(f"{out} exists already; choose a new bag folder (nothing is "
                          "overwritten)")
    if not out.parent.is_dir():
        raise ConfigError(f"the folder {out.parent} of {out} does not exist")
    # OUT.mcap: one file. The writer makes a rosbag2 folder; its .mcap (self-contained:
    # schemas, channels with their QoS) is moved to OUT when the recording is closed.
    single = out.suffix == ".mcap"
    folder = out.with_name(out.name + ".recording") if single else out
    if folder.exists():
        raise ConfigError(f"{folder} exists already (a previous recording?); remove it")

    from rosbags.rosbag2 import StoragePlugin, Writer

    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from cm_bnb_ros.tools.replay import message_class, ros_session

    with ros_session("cm-bnb-record") as stop:
        store = _typestore()
        report = RecordReport(path=str(out))
        node = None
        writer = Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        try:
            node = rclpy.create_node("cm_bnb_record")
            subs = {}
            wait_set = None  # over every subscription; made again when one is added
            pending = list(topics)
            _log(opts, f"recording {', '.join(topics)} into {out} (MCAP)")
            t0 = time.monotonic()
            total = {"n": 0}
            last_scan = 0.0
            while not stop["n"]:
                now = time.monotonic()
                if opts.duration_s and now - t0 >= opts.duration_s:
                    break
                if opts.max_messages and total["n"] >= opts.max_messages:
                    break
                if pending and now - last_scan >= 0.1:
                    last_scan = now
                    for name in list(pending):
                        infos = node.get_publishers_info_by_topic(name)
                        if not infos:
                            continue
                        msgtype = infos[0].topic_type
                        if any(i.topic_type != msgtype for i in infos):
                            raise BagError(f"{name} is published with several types "
                                           f"({sorted({i.topic_type for i in infos})})")
                        _ensure_type(store, msgtype)
                        cls = message_class(msgtype)
                        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                                       for i in infos)
                        latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                      for i in infos)
                        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                         reliability=ReliabilityPolicy.RELIABLE if reliable
                                         else ReliabilityPolicy.BEST_EFFORT,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                                         else DurabilityPolicy.VOLATILE)
                        conn = writer.add_connection(name, msgtype, typestore=store,
                                                     offered_qos_profiles=[_rosbags_qos(i) for i in infos])
                        report.counts[name] = 0
                        report.types[name] = msgtype

                        def callback(data, info, *, _conn=conn, _name=name):
                            if opts.max_messages and total["n"] >= opts.max_messages:
                                return
                            writer.write(_conn, received_ns(info), bytes(data))
                            report.counts[_name] += 1
                            total["n"] += 1

                        subs[name] = (node.create_subscription(cls, name, callback, qos, raw=True),
                                      callback)
                        wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
                        pending.remove(name)
                        _log(opts, f"subscribed to {name} ({msgtype}, "
                                   f"{'reliable' if reliable else 'best effort'}, {len(infos)} "
                                   "publisher(s))")
                if wait_set is None:  # nothing subscribed yet
                    time.sleep(_WAKE_S)
                    continue
                wait_set.clear_entities()
                for sub, _callback in subs.values():
                    wait_set.add_subscription(sub.handle)
                wait_set.wait(_WAKE_NS)
                for sub, callback in subs.values():
                    _drain(sub, callback)
            report.seconds = time.monotonic() - t0
        finally:
            try:
                writer.close()
                from cm_bnb_ros.io.bags.writing import write_chunk_crcs

                write_chunk_crcs(folder / f"{folder.name}.mcap")
                if single:
                    (folder / f"{folder.name}.mcap").replace(out)
                    (folder / "metadata.yaml").unlink(missing_ok=True)
                    folder.rmdir()
            finally:
                if node is not None:
                    node.destroy_node()
    missing = [t for t in topics if t not in report.counts]
    _log(opts, f"wrote {report.total} messages to {out}: "
               + ", ".join(f"{k} {v}" for k, v in report.counts.items())
               + (f"; never published: {', '.join(missing)}" if missing else ""))
    return report


# ----------------------------------------------------------------------- command line
_DESCRIPTION = """\
Record live ROS 2 topics into an MCAP recording (rosbags' rosbag2 writer). OUT ending in
.mcap is one self-contained MCAP file; any other OUT is a rosbag2 folder (metadata.yaml
and OUT/OUT.mcap). Each topic is subscribed when its first publisher appears, with its
published type and a QoS adapted to the publishers. Stops on SIGINT/SIGTERM, after
--duration or after --max-messages, then closes the bag and prints a summary."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``record`` subcommand: record live topics to MCAP."""
    p = add_command(subparsers, "record", help="record live ROS 2 topics into an MCAP recording",
                    description=_DESCRIPTION, handler=handle,
                    epilog="exit status: 0 recorded, 2 bad options (OUT exists, ...), 1 other failure")
    p.add_argument("out", metavar="OUT", help="OUT.mcap (one file) or a bag folder; must not exist")
    p.add_argument("--topics", nargs="+", required=True, metavar="TOPIC", help="topics to record")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (default: on SIGINT/SIGTERM)")
    p.add_argument("--max-messages", type=int, default=0, metavar="N",
                   help="stop after N messages in all (default: no limit)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    return p


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb record``: print one JSON summary with ``--json`` (the progress lines go
    to stderr)."""
    rep = run_record(RecordOptions(out=args.out, topics=tuple(args.topics),
                                   duration_s=args.duration, max_messages=args.max_messages,
                                   quiet=args.quiet))
    if args.json:
        print(json.dumps({"path": rep.path, "counts": rep.counts, "types": rep.types,
                          "total": rep.total, "seconds": rep.seconds}))
    return 0
