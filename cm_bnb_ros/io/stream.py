"""Decoding one topic's stream of event messages, in order (ROS-free).

:class:`PacketDecoder` takes the messages of one topic -- ``EventPacket`` (decoded by
:mod:`cm_bnb_ros.io.decoders`, carrying the evt3 time state from packet to packet) and
``dvs_msgs/EventArray`` (:mod:`cm_bnb_ros.io.dvs`), as message objects or, for dvs_msgs,
serialised bytes -- and keeps the counts (messages, events, events outside the sensor,
packets lost to ``seq`` gaps), the evt3 trigger pulses and a :class:`PacketError` for
every message that could not be decoded -- including one whose ``time_base`` or event
times do not fit a ROS time stamp (``[0, 2**31 s)``: :data:`ROS_TIME_MAX_NS`), so that
every time it returns can stamp a ROS message. The node decodes its subscriptions with it, and
:func:`cm_bnb_ros.io.bags.events.read_events` a bag's event topic.

:func:`read_event_packet_cdr` reads a serialised ``EventPacket`` (little-endian CDR, as a
raw subscription delivers it) in place, without the message object; malformed CDR is a
:class:`~cm_bnb_ros.errors.DecodeError` naming the field and its byte offset, which
:meth:`PacketDecoder.decode_event_packet_cdr` records like any bad message.
:func:`receive_time_ns` reads when the middleware received a message from the message info
a raw subscription's take gives with it (the node's arrival times, ``cm-bnb record``'s
stamps).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from cm_bnb_ros.errors import DecodeError
from cm_bnb_ros.io.decoders import (PYTHON_SKIP_HINT, SKIP_HINT, Evt3State, check_event_times, decode_packet,
                                    message_where)
from cm_bnb_ros.io.dvs import decode_dvs_event_array_bytes, decode_dvs_message
from cm_bnb_ros.io.events import Events, Triggers

__all__ = ["ROS_TIME_MAX_NS", "PacketError", "PacketDecoder", "CdrEventPacket",
           "read_event_packet_cdr", "receive_time_ns"]

#: The latest time a ROS ``builtin_interfaces/Time`` holds (int32 seconds), ns.
ROS_TIME_MAX_NS = (2**31 - 1) * 10**9 + 999_999_999
_ROS_RANGE = "outside a ROS time stamp's range [0, 2**31 s)"


@dataclass(frozen=True)
class PacketError:
    """A message that could not be decoded (recorded by :class:`PacketDecoder`).

    Attributes:
        topic: the topic name ("" if unknown).
        seq: the message's sequence number (EventPacket.seq, else header.seq, else -1).
        index: 0-based position of the message in the decoder's stream.
        reason: the one-line error message.
    """

    topic: str
    seq: int
    index: int
    reason: str


@dataclass(frozen=True)
class CdrEventPacket:
    """The fields of a serialised ``event_camera_msgs/msg/EventPacket`` (see
    :func:`read_event_packet_cdr`), named as the message's, so :class:`PacketDecoder`
    decodes it like the message object.

    Attributes:
        stamp_ns: ``header.stamp`` in ns; frame_id: ``header.frame_id``.
        height, width: sensor size, pixels; seq: the packet's sequence number;
        time_base: ns; encoding: as written; is_bigendian: the words' byte order.
        events: uint8 (B,) the encoded events, a read-only view of the serialised data.
    """

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: np.ndarray


_CDR_LE = b"\x00\x01"   # encapsulation: plain CDR, little-endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_SIZE = struct.Struct("<II")
_SEQ_BASE = struct.Struct("<QQ")
_BOOL = struct.Struct("<B")


def _cdr_string(buf: memoryview, off: int, what: str, topic: str) -> tuple[str, int]:
    """The CDR string at ``off`` (4-aligned, relative to ``buf``) and the offset after it."""
    off = (off + 3) & ~3
    n = _cdr_field(_U32, buf, off, f"{what} length", topic)[0]
    if n < 1 or off + 4 + n > len(buf) or buf[off + 3 + n] != 0:
        raise DecodeError(f"{message_where(topic, -1)}: malformed EventPacket CDR: {what} of "
                          f"length {n} at byte offset {off + 4 + 4} does not fit the "
                          f"{len(buf) + 4}-byte message or is not NUL-terminated; {SKIP_HINT}")
    try:
        return str(buf[off + 4:off + 3 + n], "utf-8"), off + 4 + n
    except UnicodeDecodeError:
        raise DecodeError(f"{message_where(topic, -1)}: malformed EventPacket CDR: {what} at byte "
                          f"offset {off + 4 + 4} is not UTF-8; {SKIP_HINT}") from None


def _cdr_field(fmt: struct.Struct, buf: memoryview, off: int, what: str,
               topic: str) -> tuple[Any, ...]:
    if off + fmt.size > len(buf):
        raise DecodeError(f"{message_where(topic, -1)}: malformed EventPacket CDR: truncated, "
                          f"{what} at byte offset {off + 4} lies past the end of the "
                          f"{len(buf) + 4}-byte message; {SKIP_HINT}")
    return fmt.unpack_from(buf, off)


def receive_time_ns(info: Any) -> int | None:
    """When the middleware received a message, ns since the epoch (the system clock that
    ``time.time_ns()`` reads): ``info``'s ``received_timestamp`` (rclpy's message info, a
    dict); None where there is no info or it is missing or 0 (an RMW that does not fill it
    in)."""
    t = info.get("received_timestamp") if isinstance(info, dict) else None
    return int(t) if isinstance(t, int) and t > 0 else None


def read_event_packet_cdr(data: bytes | bytearray | memoryview, topic: str = ""
                          ) -> CdrEventPacket:
    """Read a serialised ``event_camera_msgs/msg/EventPacket`` (little-endian CDR with its
    4-byte encapsulation header, as a raw ROS 2 subscription delivers it) without building
    the message object; ``events`` is a view of ``data`` (no copy).

    Raises:
        DecodeError: not little-endian CDR, or a field (named, with its byte offset) that
            lies past the end of the data, a string that is not NUL-terminated UTF-8.
    """
    whole = memoryview(data).cast("B")
    if len(whole) < 4 or whole[:2] != _CDR_LE:
        raise DecodeError(f"{message_where(topic, -1)}: malformed EventPacket CDR: the "
                          f"encapsulation header {bytes(whole[:4])!r} at byte offset 0 is not "
                          f"little-endian CDR (00 01 ..); {SKIP_HINT}")
    buf = whole[4:]  # CDR alignment counts from here
    sec, nsec = _cdr_field(_STAMP, buf, 0, "header.stamp", topic)
    frame_id, off = _cdr_string(buf, 8, "header.frame_id", topic)
    off = (off + 3) & ~3
    height, width = _cdr_field(_SIZE, buf, off, "height", topic)
    off = (off + 8 + 7) & ~7
    seq, time_base = _cdr_field(_SEQ_BASE, buf, off, "seq", topic)
    encoding, off = _cdr_string(buf, off + 16, "encoding", topic)
    is_big = _cdr_field(_BOOL, buf, off, "is_bigendian", topic)[0]
    off = (off + 1 + 3) & ~3
    n = _cdr_field(_U32, buf, off, "events length", topic)[0]
    if off + 4 + n > len(buf):
        raise DecodeError(f"{message_where(topic, seq)}: malformed EventPacket CDR: truncated, "
                          f"{n} bytes of events from byte offset {off + 8} but the message has "
                          f"{len(whole)} bytes; {SKIP_HINT}")
    events = np.frombuffer(whole, np.uint8, count=n, offset=off + 8)
    return CdrEventPacket(sec * 1_000_000_000 + nsec, frame_id, height, width, seq, time_base,
                          encoding, bool(is_big), events)


def _msg_seq(msg: Any) -> int:
    seq = getattr(msg, "seq", None)
    if seq is None:
        seq = getattr(getattr(msg, "header", None), "seq", None)
    try:
        return int(seq) if seq is not None else -1
    except (TypeError, ValueError):
        return -1


class PacketDecoder:
    """Decode the event messages of one topic, in order, keeping the stream state.

    Accepts deserialised ``EventPacket`` / legacy ``event_array_msgs/EventArray`` objects
    (attributes header, height, width, seq, time_base, encoding, is_bigendian, events) and
    ``dvs_msgs/EventArray`` objects (header, height, width, events).

    With ``skip_bad=True`` a message that cannot be decoded (or whose ``time_base`` or
    event times lie outside a ROS time stamp's range) is recorded in :attr:`errors` and
    yields no events; the evt3 time state is then resynchronised (events resume at the
    next TIME_HIGH + TIME_LOW). With ``skip_bad=False`` the :class:`DecodeError` propagates.

    Attributes:
        topic: the topic (used in error messages).
        skip_bad: see above.
        keep_triggers: collect evt3 trigger pulses in :attr:`triggers`.
        state: the evt3 :class:`Evt3State` carried between packets.
        errors: the :class:`PacketError` of every skipped message.
        n_messages, n_events, n_dropped: counts so far (messages seen, events returned,
            events dropped as outside the sensor).
        n_lost: messages missing according to gaps in EventPacket.seq.
        width, height: the sensor size of the last message (0 before any).
        encodings: the encodings seen (``"dvs"`` for dvs_msgs arrays).
    """

    def __init__(self, topic: str = "", *, skip_bad: bool = False,
                 keep_triggers: bool = True) -> None:
        self.topic = topic
        self.skip_bad = skip_bad
        self.keep_triggers = keep_triggers
        self.state = Evt3State()
        self.errors: list[PacketError] = []
        self.n_messages = 0
        self.n_events = 0
        self.n_dropped = 0
        self.n_lost = 0
        self.width = 0
        self.height = 0
        self.encodings: set[str] = set()
        self._last_seq: int | None = None
        self._last_encoding: str | None = None
        self._triggers: list[Triggers] = []

    def reset(self) -> None:
        """Forget all state and counts (start of a new stream)."""
        self.__init__(self.topic, skip_bad=self.skip_bad,  # type: ignore[misc]
                      keep_triggers=self.keep_triggers)

    @property
    def triggers(self) -> Triggers:
        """All evt3 trigger pulses decoded so far, in stream order."""
        if len(self._triggers) > 1:
            self._triggers = [Triggers.concatenate(self._triggers)]
        return self._triggers[0] if self._triggers else Triggers.empty()

    def record_error(self, seq: int, reason: str) -> None:
        """Record a bad message (also used by bag readers for undeserialisable messages)."""
        self.errors.append(PacketError(self.topic, seq, self.n_messages, reason))
        self.n_messages += 1
        self.state.resync()

    def decode(self, msg: Any) -> Events:
        """Decode one message object; returns its events (empty if skipped).

        Raises:
            DecodeError: the message is malformed and ``skip_bad`` is False.
        """
        seq = _msg_seq(msg)
        try:
            if hasattr(msg, "encoding"):
                ev, triggers, dropped = self._decode_packet_msg(msg, seq)
            elif hasattr(msg, "events"):
                ev, dropped = decode_dvs_message(msg, self.topic, seq)
                self._check_ros_times(ev.t, seq, "ts")
                triggers = None
                self.encodings.add("dvs")
                self.width = int(getattr(msg, "width", 0) or 0)
                self.height = int(getattr(msg, "height", 0) or 0)
            else:
                raise DecodeError(f"{message_where(self.topic, seq)}: {type(msg).__name__} is not an "
                                  "event message (expected EventPacket or dvs_msgs/EventArray)")
        except DecodeError as e:
            self.record_error(seq, str(e))  # recorded in both modes
            if not self.skip_bad:
                raise DecodeError(f"{e} ({PYTHON_SKIP_HINT})") from None
            return Events.empty()
        self.n_messages += 1
        self.n_events += len(ev)
        self.n_dropped += dropped
        if triggers is not None and self.keep_triggers and len(triggers):
            self._triggers.append(triggers)
        return ev

    def decode_dvs_bytes(self, data: bytes | bytearray | memoryview, *, ros1: bool) -> Events:
        """Decode a serialised ``dvs_msgs/msg/EventArray`` (see
        :func:`decode_dvs_event_array_bytes`) with this decoder's bookkeeping.

        Raises:
            DecodeError: malformed data and ``skip_bad`` is False.
        """
        seq = -1
        if ros1 and len(data) >= 4:
            seq = int.from_bytes(bytes(memoryview(data).cast("B")[:4]), "little")
        try:
            res = decode_dvs_event_array_bytes(data, ros1=ros1, topic=self.topic, seq=seq)
            self._check_ros_times(res.events.t, seq, "ts")
        except DecodeError as e:
            self.record_error(seq, str(e))
            if not self.skip_bad:
                raise DecodeError(f"{e} ({PYTHON_SKIP_HINT})") from None
            return Events.empty()
        self.n_messages += 1
        self.n_events += len(res.events)
        self.n_dropped += res.n_dropped
        self.encodings.add("dvs")
        self.width, self.height = res.width, res.height
        return res.events

    def decode_event_packet_cdr(self, data: bytes | bytearray | memoryview) -> Events:
        """Decode a serialised ``event_camera_msgs/msg/EventPacket`` (see
        :func:`read_event_packet_cdr`) with this decoder's bookkeeping, as :meth:`decode`
        does the message object: malformed CDR is a bad message like any other.

        Raises:
            DecodeError: malformed data and ``skip_bad`` is False.
        """
        try:
            packet = read_event_packet_cdr(data, self.topic)
        except DecodeError as e:
            self.record_error(-1, str(e))
            if not self.skip_bad:
                raise DecodeError(f"{e} ({PYTHON_SKIP_HINT})") from None
            return Events.empty()
        return self.decode(packet)

    def _where(self, seq: int) -> str:
        return f"{message_where(self.topic, seq)} (message {self.n_messages})"

    def _check_ros_times(self, t: Any, seq: int, what: str) -> None:
        """Raise a DecodeError unless every time of ``t`` (int64 ns) fits a ROS time stamp."""
        check_event_times(t, self._where(seq), what, high=ROS_TIME_MAX_NS, rule=_ROS_RANGE)

    def _decode_packet_msg(self, msg: Any, seq: int) -> tuple[Events, Triggers, int]:
        try:
            encoding = str(msg.encoding)
            data = msg.events
            width, height = msg.width, msg.height
            time_base = getattr(msg, "time_base", 0)
            is_big = bool(getattr(msg, "is_bigendian", False))
        except AttributeError as e:
            raise DecodeError(f"{message_where(self.topic, seq)}: not an EventPacket ({e})") from None
        enc = encoding.strip().lower()
        if self._last_encoding is not None and enc != self._last_encoding:
            self.state.reset()
        self._last_encoding = enc
        if self._last_seq is not None and seq >= 0 and hasattr(msg, "seq"):
            gap = seq - self._last_seq - 1
            if gap > 0:
                self.n_lost += gap
        if seq >= 0 and hasattr(msg, "seq"):
            self._last_seq = seq
        res = decode_packet(enc, data, width, height, time_base, is_bigendian=is_big,
                            topic=self.topic, seq=seq, state=self.state)
        tb = int(time_base)
        if tb > ROS_TIME_MAX_NS:
            raise DecodeError(f"{self._where(seq)}: time_base {tb} ns is {_ROS_RANGE}; "
                              f"{SKIP_HINT}")
        if res.t_range is None or res.t_range[1] > ROS_TIME_MAX_NS:  # else: known to fit
            self._check_ros_times(res.events.t, seq, f"time_base {tb} ns + the packet's time")
        if res.triggers.t.size:
            self._check_ros_times(res.triggers.t, seq, f"time_base {tb} ns + the trigger time")
        self.encodings.add(enc)
        self.width, self.height = int(width), int(height)
        return res.events, res.triggers, res.n_dropped
