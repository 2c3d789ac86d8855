"""``cm-bnb replay BAG``: publish a bag's messages on live ROS 2 topics (rclpy + rosbags).

Every message of the chosen topics (default: all) is published with its original type,
in bag order, at its original spacing (bag time stamps) divided by ``--rate``; the
messages due within :data:`BATCH_S` of the one the replay woke up for go out with it
(up to 1 ms early), not after a sleep each: a sleep costs ~34 us of CPU here, and at 4x
``sim_slow_dense`` (1,455 messages a second of bag, its IMU at 1 kHz) one per message took a
fifth of a core from the node the replay feeds.

* rosbag2 / MCAP bags hold CDR: the serialised bytes are published as they are
  (``Publisher.publish(bytes)``, rclpy's raw publishing), so nothing is deserialised and
  every field survives bit for bit.
* ROS 1 bags are converted: ``dvs_msgs/EventArray`` by re-encoding the events (fast), any
  other type field by field into the rclpy message class (the ROS 1 Header's ``seq`` is
  dropped; ``D``/``K``/... fields map to ROS 2's lower-case names).

Before the first message the replay waits (unless ``--no-wait``) until every *events
topic* has ``--wait-subscribers`` subscribers (default 1), then ``--settle`` seconds more
for discovery to settle (the subscriber's side of a BEST_EFFORT match can come a moment
after the publisher sees it, and anything published before is lost). The events topics
are the replayed topics of an event type (:data:`EVENT_MSG_TYPES`); without one, the
topics named by ``--topics``; ``--wait-topic`` names one instead. Nobody subscribing
within ``--wait-timeout`` is a :class:`NoSubscriberError` (exit status 1) naming the
topic and what to check.

QoS: a rosbag2 bag's recorded ``offered_qos_profiles`` where present; otherwise the
drivers' profile for event topics (BEST_EFFORT, KeepLast(1000), VOLATILE) and RELIABLE
KeepLast(100) VOLATILE for the rest (a RELIABLE publisher serves RELIABLE and BEST_EFFORT
subscribers alike).

Transport (Fast DDS, the default RMW): a publisher on the same machine hands each message
to its subscribers through its participant's shared-memory segment, 512 KiB by default.
A message's buffer stays taken until every subscriber's receive thread has copied it out,
so a subscriber held up for a moment (a loaded machine, a GC pause) fills the segment
within four packets of ``sim_fast_dense`` (118 KB each, 250 per second): the next
BEST_EFFORT samples are not sent to anyone and are lost. Measured here
(bench/results/replay_shm.md, 3 runs each): a recorder stopped for 100 ms during a 1x
replay of ``sim_fast_dense`` got 41 of its 63 packets with the default segment, 63 with
32 MiB; stopped for 250 ms, 3-8 against 63. So the replay gives its own participant a
``--shm-mib`` segment (default :data:`SHM_MIB`; 0 keeps the middleware's):
:func:`fastdds_profile` writes a Fast DDS profile (the shared-memory transport with that
segment and UDPv4, as Fast DDS's built-in pair) and points
``FASTRTPS_DEFAULT_PROFILES_FILE`` at it for this process -- unless the
user has a profile of their own (``FASTRTPS_DEFAULT_PROFILES_FILE`` or
``FASTDDS_DEFAULT_PROFILES_FILE`` set) or another RMW is chosen (``RMW_IMPLEMENTATION``).
Discovery is unchanged (``ROS_AUTOMATIC_DISCOVERY_RANGE`` is applied by the RMW on top of
the profile). The segment's pages are taken as it fills: up to ``--shm-mib`` MiB of
``/dev/shm`` while the replay runs.

Reading: the bag's first :data:`READ_AHEAD_MIB` MiB of messages are read before the first
one is published (while the replay waits for its subscribers), the rest as the replay
goes. Reading a chunked MCAP bag costs CPU (zstd, records parsed in Python: ~35 ms per
second of ``sim_slow_dense``): read while publishing, it takes cores from the node the
replay feeds, most at a high ``--rate``. A bag that cannot be read further fails where it
fails, after the messages before it are published, as without the read-ahead.

:func:`add_parser` builds the subcommand's options and :func:`handle` runs it. rclpy is
imported by :func:`run_replay` only (``replay`` and ``record`` are the tools that use it).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from cm_bnb_ros.core.checks import check_count, check_nonnegative
from cm_bnb_ros.errors import BagError, CmBnbError, ConfigError, DecodeError
from cm_bnb_ros.tools.options import add_command

__all__ = ["ReplayOptions", "ReplayReport", "NoSubscriberError", "run_replay", "message_class",
           "EVENT_MSG_TYPES", "wait_topics", "parse_remaps", "ros_session", "add_parser", "handle",
           "SHM_MIB", "READ_AHEAD_MIB", "BATCH_S", "fastdds_profile", "read_ahead"]

#: Types published with the drivers' event QoS.
EVENT_MSG_TYPES = ("event_camera_msgs/msg/EventPacket", "event_array_msgs/msg/EventArray",
                   "dvs_msgs/msg/EventArray")


#: The replay's default shared-memory segment, MiB (module docstring, "Transport").
SHM_MIB = 32
#: A message due within this many seconds is published now, without a sleep (module
#: docstring): never more than this early.
BATCH_S = 0.001
#: Messages read before the first is published, MiB of their data (module docstring,
#: "Reading").
READ_AHEAD_MIB = 64

#: The environment variables that name a Fast DDS profile file of the user's own.
_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")

#: The RMW implementations that are Fast DDS ("" : the default RMW, Fast DDS in Jazzy).
_FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")

_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cm_bnb_replay_shm</transport_id>
      <type>SHM</type>
      <segment_size>{segment}</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cm_bnb_replay_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cm_bnb_replay" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cm_bnb_replay_shm</transport_id>
        <transport_id>cm_bnb_replay_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def fastdds_profile(environ: dict[str, str], shm_mib: int, folder: str) -> tuple[str, str]:
    """The Fast DDS profile for the replay's participant (module docstring, "Transport").

    Args:
        environ: the environment the replay runs in (read only).
        shm_mib: the shared-memory segment, MiB (an integer >= 0; 0: none written).
        folder: where to write the profile file.

    Returns:
        ``(path, why)``: the profile written (``path``; ``why`` says what it sets), or
        ``("", why)`` with the reason none is (the user's own profile, another RMW, 0).

    Raises:
        ConfigError: ``shm_mib`` is not an integer >= 0 (``--shm-mib``).
    """
    check_count(shm_mib, "--shm-mib", 0, " MiB (0: the middleware's segment)")
    if shm_mib == 0:
        return "", "--shm-mib 0: the middleware's shared-memory segment"
    own = next((v for v in _PROFILE_VARS if environ.get(v)), "")
    if own:
        return "", f"{own} is set: its Fast DDS profile is used as it is"
    rmw = environ.get("RMW_IMPLEMENTATION", "")
    if rmw not in _FASTDDS_RMWS:
        return "", f"RMW_IMPLEMENTATION is {rmw}, not Fast DDS: no transport profile"
    path = os.path.join(folder, "cm_bnb_replay_fastdds.xml")
    with open(path, "w", encoding="utf-8") as f:
        f.write(_PROFILE_XML.format(segment=int(shm_mib) << 20))
    return path, f"a {shm_mib} MiB shared-memory segment (Fast DDS profile {path})"


class NoSubscriberError(CmBnbError):
    """Nobody subscribed to an events topic within ``--wait-timeout`` (exit status 1)."""


@dataclass(frozen=True)
class ReplayOptions:
    """Options of :func:`run_replay` (see ``cm-bnb replay --help``).

    ``wait`` False (``--no-wait``) or ``wait_subscribers`` 0 publishes at once; otherwise
    the replay first waits for ``wait_subscribers`` subscribers on each topic of
    :func:`wait_topics` (``wait_topic``: that one), at most ``wait_timeout_s`` seconds,
    then ``settle_s`` seconds more.
    """

    bag: str
    topics: tuple[str, ...] = ()
    rate: float = 1.0
    start_delay_s: float = 0.0
    wait_subscribers: int = 1
    wait_topic: str = ""
    wait_timeout_s: float = 30.0
    wait: bool = True
    settle_s: float = 1.0
    remap: tuple[tuple[str, str], ...] = ()
    limit: int = 0
    quiet: bool = False
    timing: str = ""            # CSV of every message's publication time ("": none)
    shm_mib: int = SHM_MIB      # the participant's shared-memory segment, MiB (0: the RMW's)


@dataclass
class ReplayReport:
    """What was published: per-topic counts, the wall time taken, and how far behind its
    schedule (bag spacing / rate) the replay published: ``late_max_s`` and
    ``late_p95_s`` over the messages (s; a replay starved of CPU publishes late)."""

    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    interrupted: bool = False
    late_max_s: float = 0.0
    late_p95_s: float = 0.0
    skipped: int = 0          # damaged messages that could not be converted (ROS 1 bags)
    first_skipped: str = ""   # why the first one could not

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name``.

    Raises:
        BagError: the package does not import (event packages: run scripts/build_msgs.sh).
    """
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    pkg, sub, name = parts
    try:
        mod = importlib.import_module(f"{pkg}.{sub}")
        return getattr(mod, name)
    except (ImportError, AttributeError) as e:
        hint = (" (build the event message packages: bash scripts/build_msgs.sh)"
                if pkg in ("event_camera_msgs", "event_array_msgs", "dvs_msgs") else "")
        raise BagError(f"message type {msgtype} is not available to rclpy ({e}){hint}") from None


def _qos_for(conn, msgtype: str):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    profiles = list(getattr(getattr(conn, "ext", None), "offered_qos_profiles", None) or [])
    if profiles:
        q = profiles[0]
        rel = {"RELIABLE": ReliabilityPolicy.RELIABLE,
               "BEST_EFFORT": ReliabilityPolicy.BEST_EFFORT}.get(q.reliability.name)
        dur = {"VOLATILE": DurabilityPolicy.VOLATILE,
               "TRANSIENT_LOCAL": DurabilityPolicy.TRANSIENT_LOCAL}.get(q.durability.name)
        depth = int(q.depth) if int(q.depth) > 0 else (1000 if msgtype in EVENT_MSG_TYPES else 100)
        if rel is not None and dur is not None:
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel,
                              durability=dur)
    if msgtype in EVENT_MSG_TYPES:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


# ------------------------------------------------------------------ ROS 1 conversion
def _to_rclpy(obj: Any, cls):
    """Copy a rosbags message object into a new ``cls`` instance, field by field."""
    import numpy as np

    msg = cls()
    src = {f.lower(): f for f in getattr(obj, "__dataclass_fields__", {})}
    for name, typ in cls.get_fields_and_field_types().items():
        sname = name if hasattr(obj, name) else src.get(name.lower())
        if sname is None:
            continue
        value = getattr(obj, sname)
        current = getattr(msg, name)
        if hasattr(type(current), "get_fields_and_field_types"):
            setattr(msg, name, _to_rclpy(value, type(current)))
        elif "/" in typ:  # sequence / array of messages
            inner = typ.split("<", 1)[1].rstrip(">").split(",")[0] if "<" in typ else typ.split("[")[0]
            elem = message_class(inner)
            setattr(msg, name, [_to_rclpy(v, elem) for v in value])
        elif isinstance(value, np.ndarray):
            if value.dtype == np.uint8 and typ in ("sequence<uint8>", "sequence<octet>"):
                setattr(msg, name, value.tobytes())
            else:
                setattr(msg, name, value.tolist())
        else:
            setattr(msg, name, value)
    return msg


def _ros1_header(data: bytes) -> tuple[int, str]:
    """(stamp ns, frame_id) of a ROS 1 message that starts with a Header."""
    secs = int.from_bytes(data[4:8], "little")
    nsecs = int.from_bytes(data[8:12], "little")
    n = int.from_bytes(data[12:16], "little")
    return secs * 1_000_000_000 + nsecs, bytes(data[16:16 + n]).decode("utf-8", "replace")


def _converter(bag, msgtype: str, cls):
    """A function turning the bag's serialised message into what to publish."""
    if not bag.is_ros1:
        return lambda data: bytes(data)
    if msgtype == "dvs_msgs/msg/EventArray" and bag.standard_dvs_layout():
        from cm_bnb_ros.io.dvs import decode_dvs_event_array_bytes
        from cm_bnb_ros.io.encoders import encode_dvs_event_array

        def dvs(data):
            res = decode_dvs_event_array_bytes(data, ros1=True)
            stamp, frame = _ros1_header(data)
            return encode_dvs_event_array(res.events, width=res.width, height=res.height,
                                          stamp_ns=stamp, frame_id=frame)
        return dvs
    return lambda data: _to_rclpy(bag.deserialize(data, msgtype), cls)


# ------------------------------------------------------------------------- replay
def wait_topics(msgtypes: dict[str, str], told: Sequence[str] = ()) -> list[str]:
    """The topics a replay waits on for subscribers: those of ``msgtypes`` (replayed topic
    -> message type) of an event type (:data:`EVENT_MSG_TYPES`); without one, the topics
    ``told`` (the bag's names of ``--topics``); else none."""
    events = [t for t, typ in msgtypes.items() if typ in EVENT_MSG_TYPES]
    if events:
        return events
    return [t for t in told if t in msgtypes]


def _resolve_wait_topic(wt: str, pubs: dict[str, Any], remap: dict[str, str]) -> str:
    """The bag topic of ``--wait-topic`` (a bag name or a published, remapped one).

    Raises:
        ConfigError: not a replayed topic.
    """
    if wt not in pubs:
        wt = next((k for k, v in remap.items() if v == wt), wt)
    if wt not in pubs and ("/" + wt.lstrip("/")) in pubs:
        wt = "/" + wt.lstrip("/")
    if wt not in pubs:
        raise ConfigError(f"--wait-topic {wt!r} is not a replayed topic; replayed: "
                          f"{', '.join(sorted(remap.get(k, k) for k in pubs))}")
    return wt


def _wait_for_subscribers(node: Any, pubs: list[Any], opts: ReplayOptions, stop: dict) -> bool:
    """Spin ``node`` until each publisher of ``pubs`` has ``opts.wait_subscribers``
    subscribers, then ``opts.settle_s`` seconds more; False if interrupted.

    Raises:
        NoSubscriberError: ``opts.wait_timeout_s`` passed first (the message names the
            topics short of subscribers and what to check).
    """
    import rclpy

    need = opts.wait_subscribers
    deadline = time.monotonic() + opts.wait_timeout_s
    while True:
        short = [p for p in pubs if p.get_subscription_count() < need]
        if not short:
            break
        if stop["n"]:
            return False
        if time.monotonic() > deadline:
            names = ", ".join(f"{p.topic_name} ({p.get_subscription_count()})" for p in short)
            raise NoSubscriberError(
                f"fewer than {need} subscriber(s) on {names} after {opts.wait_timeout_s:g} s "
                "(--wait-subscribers, --wait-timeout): is the node running and ready, on the "
                "same ROS_DOMAIN_ID, subscribed to that topic (--remap OLD:=NEW publishes it "
                "under another name)? --no-wait publishes at once")
        rclpy.spin_once(node, timeout_sec=0.05)
    _log(opts, ", ".join(f"{p.get_subscription_count()} subscriber(s) on {p.topic_name}"
                         for p in pubs) + f"; publishing in {opts.settle_s:g} s")
    end = time.monotonic() + opts.settle_s
    while time.monotonic() < end:
        if stop["n"]:
            return False
        rclpy.spin_once(node, timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
    return True


def _log(opts: ReplayOptions, text: str) -> None:
    if not opts.quiet:
        print(f"[replay] {text}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def ros_session(name: str) -> Iterator[dict]:
    """``rclpy`` initialised (as ``name``) without its own signal handlers; SIGINT and SIGTERM
    are counted in the yielded dict's ``"n"`` instead, for the caller to poll and stop
    cleanly. On exit rclpy is shut down and the previous handlers are restored, also when
    the body (or ``rclpy.init``) raises."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    stop = {"n": 0}

    def on_signal(signum, _frame):
        stop["n"] += 1

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rclpy.init(args=[name], signal_handler_options=SignalHandlerOptions.NO)
        yield stop
    finally:
        if rclpy.ok():
            rclpy.shutdown()
        for s, h in old.items():
            signal.signal(s, h)


def run_replay(opts: ReplayOptions) -> ReplayReport:
    """Publish the bag (blocks until done or SIGINT/SIGTERM).

    Raises:
        ConfigError: bad options; BagError: the bag cannot be read, a type is unavailable.
    """
    if not (opts.rate > 0 and math.isfinite(opts.rate)):
        raise ConfigError(f"--rate must be a finite number > 0; got {opts.rate!r}")
    check_nonnegative(opts.start_delay_s, "--start-delay", " seconds")
    check_nonnegative(opts.wait_timeout_s, "--wait-timeout", " seconds")
    check_nonnegative(opts.settle_s, "--settle", " seconds")
    check_count(opts.wait_subscribers, "--wait-subscribers", 0, " (0: do not wait)")
    check_count(opts.limit, "--limit", 0, " (0: every message)")
    if opts.timing:
        _write_timing(opts.timing, [], {})  # fail now, not after the whole replay
    from cm_bnb_ros.io.bags import open_bag

    with tempfile.TemporaryDirectory(prefix="cm_bnb_replay_") as folder:
        # checks --shm-mib; a profile is only written where none of the user's is set, so
        # the variable is unset before and is unset again after
        profile, why = fastdds_profile(dict(os.environ), opts.shm_mib, folder)
        bag = open_bag(opts.bag)
        _log(opts, f"transport: {why}")
        if profile:
            os.environ[_PROFILE_VARS[0]] = profile  # read when the participant is made
        try:
            return _replay(opts, bag)
        finally:
            if profile:
                os.environ.pop(_PROFILE_VARS[0], None)


def read_ahead(messages: Iterator[Any], limit_bytes: int) -> Iterator[Any]:
    """``messages`` (raw bag messages, each with ``data``), the first of them read now, up to
    ``limit_bytes`` of data (at least one message), and the rest as they are asked for.
    An error reading ahead (:class:`~cm_bnb_ros.errors.BagError`: a damaged bag) is raised
    where it happened, after the messages read before it."""
    ahead: list[Any] = []
    size, failure = 0, None
    try:
        for m in messages:
            ahead.append(m)
            size += len(m.data)
            if size >= limit_bytes:
                break
    except BagError as e:
        failure = e

    def rest() -> Iterator[Any]:
        yield from ahead
        ahead.clear()
        if failure is not None:
            raise failure
        yield from messages

    return rest()


def _replay(opts: ReplayOptions, bag: Any) -> ReplayReport:
    """:func:`run_replay` once the options are checked, the bag open and the transport set."""
    import rclpy

    with ros_session("cm-bnb-replay") as stop:
        report = ReplayReport()
        node = None
        try:
            with bag:
                names = [bag.resolve_topic(t).name for t in opts.topics] if opts.topics else list(bag.topics)
                if not names:
                    raise BagError(f"{opts.bag} has no topics to replay")
                remap = dict(opts.remap)
                node = rclpy.create_node("cm_bnb_replay")
                pubs: dict[str, tuple[Any, Any]] = {}
                for name in names:
                    info = bag.topics[name]
                    conn = next(c for c in bag.connections if c.topic == name)
                    cls = message_class(info.msgtype)
                    out = remap.get(name, name)
                    pub = node.create_publisher(cls, out, _qos_for(conn, info.msgtype))
                    pubs[name] = (pub, _converter(bag, info.msgtype, cls))
                    report.counts[out] = 0
                    best_effort = pub.qos_profile.reliability.name == "BEST_EFFORT"
                    _log(opts, f"{name} -> {out} ({info.msgtype}, {info.count} msgs, "
                               f"{'best effort' if best_effort else 'reliable'})")
                messages = read_ahead(bag.raw_messages(names), READ_AHEAD_MIB << 20)
                if opts.wait and opts.wait_subscribers > 0:
                    if opts.wait_topic:
                        waits = [_resolve_wait_topic(opts.wait_topic, pubs, remap)]
                    else:
                        told = names if opts.topics else []
                        waits = wait_topics({n: bag.topics[n].msgtype for n in names}, told)
                    if not waits:
                        _log(opts, "no event topic to wait for subscribers on: publishing at "
                                   "once (--wait-topic TOPIC names one)")
                    elif not _wait_for_subscribers(node, [pubs[w][0] for w in waits], opts, stop):
                        report.interrupted = True
                        return report
                if opts.start_delay_s:
                    time.sleep(opts.start_delay_s)
                t_wall0 = time.perf_counter()
                t_bag0 = None
                n = 0
                late: list[float] = []
                timing: list[tuple[int, int, str]] = []
                for m in messages:
                    if stop["n"]:
                        report.interrupted = True
                        break
                    if t_bag0 is None:
                        t_bag0 = m.timestamp_ns
                    due = t_wall0 + (m.timestamp_ns - t_bag0) / 1e9 / opts.rate
                    while True:
                        left = due - time.perf_counter()
                        if left <= BATCH_S or stop["n"]:
                            break
                        time.sleep(min(left, 0.05))
                    pub, conv = pubs[m.topic]
                    try:
                        data = conv(m.data)
                    except (BagError, DecodeError) as e:  # a damaged message: skip it
                        report.skipped += 1
                        report.first_skipped = report.first_skipped or f"{m.topic}: {e}"
                        continue
                    late.append(time.perf_counter() - due)
                    if opts.timing:
                        timing.append((m.timestamp_ns, time.time_ns(), m.topic))
                    pub.publish(data)
                    report.counts[remap.get(m.topic, m.topic)] += 1
                    n += 1
                    if opts.limit and n >= opts.limit:
                        break
                report.seconds = time.perf_counter() - t_wall0
                if late:
                    lat = sorted(late)
                    report.late_max_s = max(0.0, lat[-1])
                    report.late_p95_s = max(0.0, lat[min(len(lat) - 1, int(0.95 * len(lat)))])
                if opts.timing:
                    _write_timing(opts.timing, timing, remap)
                # Let the middleware hand the last samples over before the node goes away.
                end = time.monotonic() + 0.5
                while time.monotonic() < end and not stop["n"]:
                    rclpy.spin_once(node, timeout_sec=0.05)
                _log(opts, f"published {report.total} messages in {report.seconds:.2f} s"
                           f"{' (interrupted)' if report.interrupted else ''}")
                if report.skipped:
                    _log(opts, f"skipped {report.skipped} damaged message(s) (first: "
                               f"{report.first_skipped})")
                if bag.damage:
                    _log(opts, f"the bag is damaged, replayed as far as readable: {bag.damage}")
                return report
        finally:
            if node is not None:
                node.destroy_node()


def _write_timing(path: str, rows: list[tuple[int, int, str]], remap: dict[str, str]) -> None:
    """Write ``--timing``: one CSV row per published message, in publication order:
    ``bag_ns`` (its bag timestamp, ns), ``wall_ns`` (``time.time_ns()`` just before it was
    handed to the middleware), ``topic`` (as published, after ``--remap``).

    Raises:
        ConfigError: the file cannot be written.
    """
    try:
        with open(path, "w", encoding="utf-8") as f:
            f.write("bag_ns,wall_ns,topic\n")
            for bag_ns, wall_ns, topic in rows:
                f.write(f"{bag_ns},{wall_ns},{remap.get(topic, topic)}\n")
    except OSError as e:
        raise ConfigError(f"--timing {path}: cannot write it ({e.strerror or e})") from None


def parse_remaps(items: Sequence[str]) -> tuple[tuple[str, str], ...]:
    """``OLD:=NEW`` strings -> pairs.

    Raises:
        ConfigError: an item without ``:=``.
    """
    out = []
    for it in items:
        if ":=" not in it:
            raise ConfigError(f"--remap expects OLD:=NEW, got {it!r}")
        a, b = it.split(":=", 1)
        if not a or not b:
            raise ConfigError(f"--remap expects OLD:=NEW, got {it!r}")
        out.append((a, b))
    return tuple(out)


# ----------------------------------------------------------------------- command line
_DESCRIPTION = """\
Publish the messages of BAG (rosbag2 folder, .mcap, .db3 or ROS 1 .bag) on live ROS 2
topics, with their original types, in bag order, at their original spacing divided by
--rate. rosbag2/MCAP messages are published as their serialised bytes (nothing is
converted); ROS 1 messages are converted to ROS 2. QoS: the bag's recorded profile, else
BEST_EFFORT KeepLast(1000) for event topics (like the drivers) and RELIABLE for others.
Before the first message it waits until the events topics (the replayed topics of an
event type; without one, those of --topics) have a subscriber, then --settle seconds
more: start the node first, then the replay (--no-wait publishes at once)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``replay`` subcommand: publish a bag on live topics."""
    p = add_command(subparsers, "replay", help="publish a bag's messages on live ROS 2 topics",
                    description=_DESCRIPTION, handler=handle,
                    epilog="exit status: 0 done (or interrupted), 2 bad options or bag, 1 no "
                           "subscriber within --wait-timeout, or another failure")
    p.add_argument("bag", metavar="BAG", help="the recording")
    p.add_argument("--topics", nargs="+", default=[], metavar="TOPIC",
                   help="topics to publish (default: all)")
    p.add_argument("--rate", type=float, default=1.0, metavar="R",
                   help="speed factor: 2 plays twice as fast (default 1)")
    p.add_argument("--start-delay", type=float, default=0.0, metavar="S",
                   help="seconds to wait before the first message (default 0)")
    p.add_argument("--no-wait", action="store_true",
                   help="publish at once, without waiting for subscribers")
    p.add_argument("--wait-subscribers", type=int, default=1, metavar="N",
                   help="first wait until each events topic has N subscribers (default 1; "
                        "0: do not wait)")
    p.add_argument("--wait-topic", default="", metavar="TOPIC",
                   help="wait for subscribers on TOPIC instead (default: the replayed topics "
                        "of an event type, else those of --topics)")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                   help="give up waiting for subscribers after S seconds (default 30; exit "
                        "status 1)")
    p.add_argument("--settle", type=float, default=1.0, metavar="S",
                   help="once subscribed, wait S seconds more for discovery to settle "
                        "(default 1)")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW",
                   help="publish topic OLD as NEW")
    p.add_argument("--limit", type=int, default=0, metavar="N",
                   help="stop after N messages (default: all)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    p.add_argument("--shm-mib", type=int, default=SHM_MIB, metavar="MIB",
                   help=f"the replay's Fast DDS shared-memory segment, MiB (default {SHM_MIB}: "
                        "a subscriber held up for a moment loses no packet; 0: the "
                        "middleware's, 512 KiB; a profile of your own "
                        "(FASTRTPS_DEFAULT_PROFILES_FILE) is used as it is)")
    p.add_argument("--timing", default="", metavar="CSV",
                   help="write every message's publication time to CSV (bag_ns, wall_ns: "
                        "time.time_ns() as it was published, topic), e.g. to measure latency")
    return p


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb replay``: print one JSON summary with ``--json`` (the progress lines go
    to stderr)."""
    rep = run_replay(ReplayOptions(
        bag=args.bag, topics=tuple(args.topics), rate=args.rate, start_delay_s=args.start_delay,
        wait_subscribers=args.wait_subscribers, wait_topic=args.wait_topic,
        wait_timeout_s=args.wait_timeout, wait=not args.no_wait, settle_s=args.settle,
        remap=parse_remaps(args.remap), limit=args.limit,
        quiet=args.quiet, timing=args.timing, shm_mib=args.shm_mib))
    if args.json:
        print(json.dumps({"counts": rep.counts, "total": rep.total, "seconds": rep.seconds,
                          "interrupted": rep.interrupted, "late_max_s": rep.late_max_s,
                          "late_p95_s": rep.late_p95_s, "skipped": rep.skipped}))
    return 0
