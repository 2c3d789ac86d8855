"""Decoders of ``dvs_msgs/msg/EventArray`` into :class:`~cm_bnb_ros.io.events.Events`
(ROS-free).

Two ways in, with identical results:

* :func:`decode_dvs_event_array` -- a deserialised message object (ROS 1 or ROS 2 form:
  ``ts`` with ``secs``/``nsecs`` or ``sec``/``nanosec``);
* :func:`decode_dvs_event_array_bytes` -- the serialised message (ROS 1 or little-endian
  CDR) read in place with numpy, about 100x faster than building one object per event.

Time stamps are int64 nanoseconds ``ts.sec * 1e9 + ts.nanosec``; a negative ``ts.sec``
(or one whose nanoseconds would wrap int64) is a :class:`~cm_bnb_ros.errors.DecodeError`
naming the event and the value. Events outside ``width x height`` are dropped and
counted; a width or height of 0 means "unknown" and disables that check. Every failure is
a :class:`~cm_bnb_ros.errors.DecodeError` whose message names the topic and sequence
number.
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any

import numpy as np

from cm_bnb_ros.errors import DecodeError
from cm_bnb_ros.io.decoders import (INT64_MAX, SKIP_HINT, DecodedPacket, inside_sensor,
                                    message_where)
from cm_bnb_ros.io.events import Events, Triggers

__all__ = ["DVS_ARRAY_TYPES", "decode_dvs_event_array", "decode_dvs_event_array_bytes",
           "decode_dvs_message"]

#: Message types carrying a list of dvs_msgs/Event.
DVS_ARRAY_TYPES: tuple[str, ...] = ("dvs_msgs/msg/EventArray",)


_MAX_SEC = INT64_MAX // 1_000_000_000 - 1


def _check_sec(sec: np.ndarray, topic: str, seq: int) -> None:
    """``ts.sec`` (int64 (N,)) must be >= 0 and small enough for int64 nanoseconds."""
    if sec.size and (int(sec.min()) < 0 or int(sec.max()) > _MAX_SEC):
        i = int(np.flatnonzero((sec < 0) | (sec > _MAX_SEC))[0])
        raise DecodeError(f"{message_where(topic, seq)}: dvs_msgs/Event {i} has ts.sec = "
                          f"{int(sec[i])}: its time in ns wraps int64 or is negative; {SKIP_HINT}")


def _time_getters(first_ts: Any) -> tuple[attrgetter, attrgetter]:
    if hasattr(first_ts, "sec") and hasattr(first_ts, "nanosec"):
        return attrgetter("ts.sec"), attrgetter("ts.nanosec")
    if hasattr(first_ts, "secs") and hasattr(first_ts, "nsecs"):
        return attrgetter("ts.secs"), attrgetter("ts.nsecs")
    raise DecodeError(f"dvs_msgs/Event.ts must have sec/nanosec (ROS 2) or secs/nsecs (ROS 1), "
                      f"got {type(first_ts).__name__}")


def decode_dvs_message(msg: Any, topic: str = "", seq: int = -1) -> tuple[Events, int]:
    """:func:`decode_dvs_event_array` plus the number of events dropped as outside the
    sensor; ``topic`` and ``seq`` name the message in errors.

    Returns:
        ``(events, n_dropped)``.

    Raises:
        DecodeError: the message lacks the fields or holds out-of-range values.
    """
    try:
        evs = msg.events
        width = int(getattr(msg, "width", 0) or 0)
        height = int(getattr(msg, "height", 0) or 0)
    except (AttributeError, TypeError, ValueError):
        raise DecodeError(f"{message_where(topic, seq)}: not a dvs_msgs/EventArray (needs events, "
                          "width, height)") from None
    n = len(evs)
    if n == 0:
        return Events.empty(), 0
    try:
        get_sec, get_nsec = _time_getters(evs[0].ts)
        x = np.fromiter(map(attrgetter("x"), evs), np.int64, n)
        y = np.fromiter(map(attrgetter("y"), evs), np.int64, n)
        sec = np.fromiter(map(get_sec, evs), np.int64, n)
        nsec = np.fromiter(map(get_nsec, evs), np.int64, n)
        pol = np.fromiter(map(attrgetter("polarity"), evs), np.bool_, n)
    except DecodeError as e:
        raise DecodeError(f"{message_where(topic, seq)}: {e}") from None
    except (AttributeError, TypeError, ValueError, OverflowError) as e:
        raise DecodeError(f"{message_where(topic, seq)}: malformed dvs_msgs/Event ({e}); "
                          f"{SKIP_HINT}") from None
    if (x.min() < 0 or y.min() < 0 or x.max() > 65535 or y.max() > 65535
            or nsec.min() < 0 or nsec.max() >= 1_000_000_000):
        raise DecodeError(f"{message_where(topic, seq)}: dvs_msgs/Event field out of range "
                          f"(x, y must be uint16, 0 <= nsec < 1e9); {SKIP_HINT}")
    _check_sec(sec, topic, seq)
    t = sec * 1_000_000_000 + nsec
    dropped = 0
    keep = inside_sensor(width, height, x, y)
    if keep is not None and not keep.all():
        dropped = int(n - np.count_nonzero(keep))
        x, y, t, pol = x[keep], y[keep], t[keep], pol[keep]
    return Events(x.astype(np.uint16), y.astype(np.uint16), np.ascontiguousarray(t),
                  pol.astype(np.int8)), dropped


def decode_dvs_event_array(msg: Any) -> Events:
    """Decode a ``dvs_msgs/msg/EventArray`` message object (ROS 1 or ROS 2 form).

    Args:
        msg: an object with ``width``, ``height`` (uint32; 0 disables the bounds check) and
            ``events``, a sequence of objects with ``x``, ``y`` (uint16), ``polarity``
            (bool) and ``ts`` (a Time with ``sec``/``nanosec`` or ``secs``/``nsecs``).

    Returns:
        :class:`Events` in message order (t int64 ns = sec * 1e9 + nanosec); events outside
        ``width x height`` are dropped.

    Raises:
        DecodeError: the message lacks these fields or holds out-of-range values.
    """
    return decode_dvs_message(msg)[0]


# Serialised dvs_msgs/Event layouts (see decode_dvs_event_array_bytes).
_DVS_ROS1 = np.dtype([("x", "<u2"), ("y", "<u2"), ("s", "<u4"), ("ns", "<u4"), ("p", "u1")])
_DVS_CDR_FIRST = np.dtype({"names": ["x", "y", "s", "ns", "p"],
                           "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
                           "offsets": [0, 2, 4, 8, 12], "itemsize": 13})
_DVS_CDR_NEXT = np.dtype({"names": ["x", "y", "s", "ns", "p"],
                          "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
                          "offsets": [0, 2, 6, 10, 14], "itemsize": 15})


def _u32(buf: memoryview, off: int, what: str, topic: str, seq: int) -> int:
    if off + 4 > len(buf):
        raise DecodeError(f"{message_where(topic, seq)}: truncated dvs_msgs/EventArray: {what} at byte "
                          f"offset {off} lies past the end ({len(buf)} bytes); {SKIP_HINT}")
    return int.from_bytes(buf[off:off + 4], "little")


def decode_dvs_event_array_bytes(data: bytes | bytearray | memoryview, *, ros1: bool,
                                 topic: str = "", seq: int = -1) -> DecodedPacket:
    """Decode a *serialised* ``dvs_msgs/msg/EventArray`` without building message objects.

    About 100x faster than deserialising the message (one Python object per event) and
    then calling :func:`decode_dvs_event_array`; the result is identical. Only the standard
    layouts are understood: ROS 1 serialisation (Header with seq), or little-endian CDR
    (ROS 2 Header). Use it only when the bag's definitions are the standard ones.

    Args:
        data: the serialised message (for CDR, including the 4-byte encapsulation header).
        ros1: ROS 1 serialisation, else CDR.
        topic, seq: only used in error messages.

    Returns:
        :class:`DecodedPacket` (no triggers) with the message's width and height.

    Raises:
        DecodeError: truncated data, or big-endian CDR.
    """
    buf = memoryview(data).cast("B")
    if ros1:
        base = 0
        off = 12  # seq, stamp.secs, stamp.nsecs
    else:
        if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
            raise DecodeError(f"{message_where(topic, seq)}: not a CDR message (bad encapsulation "
                              f"header at byte offset 0); {SKIP_HINT}")
        if buf[1] == 0:
            raise DecodeError(f"{message_where(topic, seq)}: big-endian CDR dvs_msgs/EventArray at byte "
                              "offset 0; only little-endian data is supported: re-record it")
        base = 4
        off = 8  # stamp.sec, stamp.nanosec
    flen = _u32(buf, base + off, "frame_id length", topic, seq)
    off += 4 + flen
    if not ros1:
        off = (off + 3) & ~3
    height = _u32(buf, base + off, "height", topic, seq)
    width = _u32(buf, base + off + 4, "width", topic, seq)
    n = _u32(buf, base + off + 8, "event count", topic, seq)
    start = base + off + 12
    if ros1:
        need = start + 13 * n  # packed records
    elif n == 0:
        need = start
    else:  # first record 13 bytes (+1 pad), then 16-byte strides, the last without pad
        need = start + 13 if n == 1 else start + 14 + 16 * (n - 2) + 15
    if need > len(buf):
        raise DecodeError(f"{message_where(topic, seq)}: truncated dvs_msgs/EventArray: {n} events need "
                          f"{need} bytes, got {len(buf)} (events start at byte offset {start}); "
                          f"{SKIP_HINT}")
    if n == 0:
        return DecodedPacket(Events.empty(), Triggers.empty(), 0, width, height)
    if ros1:
        rec = np.frombuffer(buf, _DVS_ROS1, count=n, offset=start)
        parts = [rec]
    else:
        first = np.frombuffer(buf, _DVS_CDR_FIRST, count=1, offset=start)
        parts = [first]
        if n > 1:
            rest = np.ndarray((n - 1,), _DVS_CDR_NEXT, buffer=buf, offset=start + 14,
                              strides=(16,))
            parts.append(rest)
    x = np.concatenate([r["x"] for r in parts]).astype(np.uint16)
    y = np.concatenate([r["y"] for r in parts]).astype(np.uint16)
    sec = np.concatenate([r["s"] for r in parts]).astype(np.int64)
    nsec = np.concatenate([r["ns"] for r in parts]).astype(np.int64)
    pol = np.concatenate([r["p"] for r in parts]) != 0
    _check_sec(sec, topic, seq)
    if int(nsec.max()) >= 1_000_000_000:
        i = int(np.flatnonzero(nsec >= 1_000_000_000)[0])
        raise DecodeError(f"{message_where(topic, seq)}: dvs_msgs/Event {i} has ts.nanosec = "
                          f"{int(nsec[i])}, not below 1e9; {SKIP_HINT}")
    t = sec * 1_000_000_000 + nsec
    dropped = 0
    keep = inside_sensor(width, height, x, y)
    if keep is not None and not keep.all():
        dropped = int(n - np.count_nonzero(keep))
        x, y, t, pol = x[keep], y[keep], t[keep], pol[keep]
    return DecodedPacket(Events(np.ascontiguousarray(x), np.ascontiguousarray(y),
                                np.ascontiguousarray(t), pol.astype(np.int8)),
                         Triggers.empty(), dropped, width, height)
