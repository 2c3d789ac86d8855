"""Decoding the event topic of a bag into :class:`~cm_bnb_ros.io.events.Events` (ROS-free).

:func:`read_events` opens a bag (:func:`cm_bnb_ros.io.bags.reading.open_bag`), picks its event
topic (any type of :data:`cm_bnb_ros.io.bags.reading.EVENT_TYPES`), decodes every message with a
:class:`~cm_bnb_ros.io.stream.PacketDecoder` -- standard ``dvs_msgs/EventArray`` straight
from the serialised bytes -- and says what it read in a :class:`ReadReport` (counts, bad
packets skipped, trigger pulses, sensor size, time span, and where a damaged file's
damage starts).

Every failure is a :class:`~cm_bnb_ros.errors.BagError` (or a
:class:`~cm_bnb_ros.errors.DecodeError` for a bad packet) with a one-line message that
says what to do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cm_bnb_ros.errors import BagError
from cm_bnb_ros.io.bags.reading import EVENT_TYPES, LostSpan, open_bag
from cm_bnb_ros.io.dvs import DVS_ARRAY_TYPES
from cm_bnb_ros.io.events import Events, Triggers
from cm_bnb_ros.io.stream import PacketDecoder, PacketError

__all__ = ["ReadReport", "read_events"]


@dataclass
class ReadReport:
    """What :func:`read_events` read.

    Attributes:
        path: the bag.
        topic, msgtype: the topic read and its message type.
        n_messages: messages read (good and bad).
        n_events: events returned.
        n_dropped: events dropped as outside the sensor (width x height).
        n_lost: packets missing according to gaps in EventPacket.seq.
        bad_packets: the :class:`PacketError` of each skipped message.
        triggers: evt3 trigger pulses (t int64 ns, edge, id).
        encodings: encodings seen (``"dvs"`` for dvs_msgs).
        width, height: sensor size from the messages (0 if unknown).
        t_first_ns, t_last_ns: bag time stamps of the first and last message read.
        damage: one line saying where the bag file's damage is, when it is damaged
            (every damaged chunk with its byte offset, bag times and messages lost, and the
            total; the messages read are those before a damage that stops the read, or of
            the intact chunks / rows; :attr:`cm_bnb_ros.io.bags.reading.Bag.damage`), else
            ``""``.
        lost: the damaged chunks that held messages of ``topic``, in file order: a
            :class:`~cm_bnb_ros.io.bags.mcap_scan.LostSpan` each (``start_ns``,
            ``end_ns``: bag times of the first and last lost message of the topic;
            ``messages``: how many, -1 unknown; ``offset``: the chunk's byte offset).
    """

    path: str
    topic: str
    msgtype: str
    n_messages: int = 0
    n_events: int = 0
    n_dropped: int = 0
    n_lost: int = 0
    bad_packets: list[PacketError] = field(default_factory=list)
    triggers: Triggers = field(default_factory=Triggers.empty)
    encodings: tuple[str, ...] = ()
    width: int = 0
    height: int = 0
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    damage: str = ""
    lost: list[LostSpan] = field(default_factory=list)

    @property
    def n_lost_in_chunks(self) -> int:
        """Messages of the topic lost in damaged chunks (those of unknown count left out)."""
        return sum(sp.messages for sp in self.lost if sp.messages > 0)

    @property
    def n_bad(self) -> int:
        """Number of skipped messages."""
        return len(self.bad_packets)

    def summary(self) -> str:
        """One line: counts, sensor size, encodings and bad packets."""
        s = (f"{self.topic} ({self.msgtype}, {'/'.join(self.encodings) or '-'}, "
             f"{self.width}x{self.height}): {self.n_messages} messages, {self.n_events} events")
        if self.n_dropped:
            s += f", {self.n_dropped} outside the sensor dropped"
        if self.n_lost:
            s += f", {self.n_lost} packets lost (seq gaps)"
        if self.lost:
            some = "at least " if any(sp.messages < 0 for sp in self.lost) else ""
            s += (f", {some}{self.n_lost_in_chunks} messages lost in {len(self.lost)} "
                  "damaged chunk(s)")
        if self.bad_packets:
            first = self.bad_packets[0]
            s += f", {self.n_bad} bad packets skipped (first: seq {first.seq}: {first.reason})"
        if self.damage:
            s += f"; damaged bag, read up to the damage: {self.damage}"
        return s


def read_events(path: str | Path, topic: str | None = None, *, skip_bad: bool = True,
                start_ns: int | None = None, stop_ns: int | None = None
                ) -> tuple[Events, ReadReport]:
    """Decode every event of one topic of a bag.

    Args:
        path: a bag (see :func:`~cm_bnb_ros.io.bags.reading.open_bag`).
        topic: the event topic; None picks the only topic of an event type.
        skip_bad: skip (and report) messages that cannot be deserialised or decoded;
            False raises on the first one.
        start_ns, stop_ns: only messages with start_ns <= bag time < stop_ns.

    Returns:
        (events, report): :class:`Events` in message order (x, y uint16; t int64 ns; p int8)
        and a :class:`ReadReport`.

    Raises:
        BagError: unreadable bag, missing topic, topic not of an event type, or (with
            ``skip_bad=False``) an undeserialisable message.
        DecodeError: with ``skip_bad=False``, a packet that cannot be decoded.
    """
    with open_bag(path) as bag:
        if topic is None:
            cands = bag.event_topics()
            if len(cands) != 1:
                what = "no topic" if not cands else f"{len(cands)} topics"
                raise BagError(f"{bag.path} has {what} of an event type ({', '.join(EVENT_TYPES)})"
                               f"; topics: {bag.topic_list()}; pass the event topic explicitly")
            info = cands[0]
        else:
            info = bag.resolve_topic(topic)
        if info.msgtype not in EVENT_TYPES:
            raise BagError(f"topic {info.name} of {bag.path} has type {info.msgtype}, not an "
                           f"event type ({', '.join(EVENT_TYPES)}); event topics: "
                           f"{', '.join(t.name for t in bag.event_topics()) or 'none'}")
        report = ReadReport(str(bag.path), info.name, info.msgtype)
        decoder = PacketDecoder(info.name, skip_bad=skip_bad)
        # dvs_msgs arrays hold one object per event once deserialised (slow): decode the
        # serialised bytes directly when the bag uses the standard definitions.
        fast_dvs = info.msgtype in DVS_ARRAY_TYPES and bag.standard_dvs_layout()
        parts: list[Events] = []
        for raw in bag.raw_messages([info.name], start_ns=start_ns, stop_ns=stop_ns):
            if report.t_first_ns is None:
                report.t_first_ns = raw.timestamp_ns
            report.t_last_ns = raw.timestamp_ns
            if fast_dvs:
                ev = decoder.decode_dvs_bytes(raw.data, ros1=bag.is_ros1)
                if len(ev):
                    parts.append(ev)
                continue
            try:
                msg = bag.deserialize(raw.data, raw.msgtype, raw.topic)
            except BagError as e:
                if not skip_bad:
                    raise
                decoder.record_error(-1, str(e))
                continue
            ev = decoder.decode(msg)  # raises DecodeError unless skip_bad
            if len(ev):
                parts.append(ev)
        events = Events.concatenate(parts)
        report.n_messages = decoder.n_messages
        report.n_events = len(events)
        report.n_dropped = decoder.n_dropped
        report.n_lost = decoder.n_lost
        report.bad_packets = list(decoder.errors)
        report.triggers = decoder.triggers
        report.encodings = tuple(sorted(decoder.encodings))
        report.width, report.height = decoder.width, decoder.height
        report.damage = bag.damage
        report.lost = bag.lost_spans([info.name])
        return events, report
