"""Decoders of ``EventPacket`` payloads into :class:`~cm_bnb_ros.io.events.Events` (ROS-free).

``event_camera_msgs/msg/EventPacket`` (and the legacy ``event_array_msgs/msg/EventArray``,
same fields) with ``encoding`` one of ``evt3``, ``libcaer_cmp``, ``libcaer``, ``mono``:
:func:`decode_packet` / :func:`decode_event_packet` decode one packet's bytes;
:class:`Evt3State` is the evt3 time state a stream carries from packet to packet.

The other event messages and the stream bookkeeping live beside this module:
``dvs_msgs/msg/EventArray`` in :mod:`cm_bnb_ros.io.dvs`, and
:class:`~cm_bnb_ros.io.stream.PacketDecoder` (one topic's messages in order, both kinds,
with the state, counts and bad-packet records) in :mod:`cm_bnb_ros.io.stream`. The small
helpers those share (message location, sensor bounds, the skip hint) are defined here.

Time stamps are int64 nanoseconds: ``time_base + decoded time`` (the evt3 sensor clock
when ``time_base`` is 0, as metavision_driver writes). A ``time_base`` outside
``[0, 2**63)`` ns, or a packet whose times would wrap int64 or go negative, is a
:class:`~cm_bnb_ros.errors.DecodeError` naming the topic, ``seq``, the field and its value
(:func:`check_event_times`; whether the times fit a ROS time stamp is the stream's check,
:mod:`cm_bnb_ros.io.stream`). Events outside ``width x height`` are dropped and counted;
a width or height of 0 means "unknown" and disables that check.

Nothing is compiled at import: the numba kernels compile (or load from the cache) at
their first call; :func:`warm_up` forces that.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cm_bnb_ros.errors import DecodeError
from cm_bnb_ros.io import _decode_kernels as _k
from cm_bnb_ros.io.events import Events, Triggers

__all__ = [
    "ENCODINGS",
    "EVENT_PACKET_TYPES",
    "Evt3State",
    "DecoderState",
    "DecodedPacket",
    "decode_packet",
    "decode_event_packet",
    "warm_up",
    "SKIP_HINT",
    "PYTHON_SKIP_HINT",
    "message_where",
    "inside_sensor",
    "check_event_times",
    "INT64_MAX",
]

#: Encodings of EventPacket that :func:`decode_packet` understands.
ENCODINGS: tuple[str, ...] = ("evt3", "libcaer_cmp", "libcaer", "mono")

#: Message types carrying an encoded packet (fields header, height, width, seq, time_base,
#: encoding, is_bigendian, events).
EVENT_PACKET_TYPES: tuple[str, ...] = (
    "event_camera_msgs/msg/EventPacket",
    "event_array_msgs/msg/EventArray",
)

# Evt3State.to_array / load_array write the kernel's state vector in this order
assert (_k.EVT3_TIME_HIGH, _k.EVT3_TIME_LOW, _k.EVT3_ROLLOVERS, _k.EVT3_Y, _k.EVT3_BASE_X,
        _k.EVT3_POL, _k.EVT3_HAVE_HIGH, _k.EVT3_HAVE_TIME) == tuple(range(_k.EVT3_STATE_SIZE))
_NO_TRIGGERS = Triggers.empty()  # shared by the packets without triggers (arrays of size 0)

_WORD_BYTES = {"evt3": 2, "libcaer_cmp": 2, "libcaer": 8, "mono": 8}
#: The advice that ends the message of a damaged packet (shared with the dvs_msgs decoders).
#: The command line and the node always skip (and report) such packets; a Python caller
#: that raises on them is told how to skip by PacketDecoder (``PYTHON_SKIP_HINT``).
SKIP_HINT = "the packet is damaged; re-record the data if its loss matters"
#: Added to a DecodeError that a ``PacketDecoder(skip_bad=False)`` raises.
PYTHON_SKIP_HINT = ("PacketDecoder(skip_bad=True) / read_events(..., skip_bad=True) skip "
                    "and report such packets")
#: The largest int64 (ns): decoded times beyond it would wrap.
INT64_MAX = 2**63 - 1
_MAX_TIME_BASE = INT64_MAX


def message_where(topic: str, seq: int) -> str:
    """How error messages name a message: ``"<topic> seq <seq>"``."""
    return f"{topic or '<no topic>'} seq {seq}"


# ---------------------------------------------------------------------------- state
@dataclass
class Evt3State:
    """Decoder state carried across the evt3 packets of one stream.

    Attributes:
        time_high: last TIME_HIGH payload (bits 23..12 of the microsecond time).
        time_low: last TIME_LOW payload (bits 11..0).
        rollovers: number of 24-bit time wraps (2**24 us, about 16.8 s each) seen so far.
        y: current row (last ADDR_Y).
        base_x: current vector base column (VECT_BASE_X, advanced by VECT_12 / VECT_8).
        polarity: polarity of vector events (from VECT_BASE_X).
        have_time_high: a TIME_HIGH has been seen since the last (re)synchronisation.
        have_time: a TIME_LOW has followed a TIME_HIGH: events are emitted.
    """

    time_high: int = 0
    time_low: int = 0
    rollovers: int = 0
    y: int = 0
    base_x: int = 0
    polarity: int = 0
    have_time_high: bool = False
    have_time: bool = False

    def to_array(self) -> np.ndarray:
        """The state as the kernel's int64 (8,) vector (a new array)."""
        return np.array((self.time_high, self.time_low, self.rollovers, self.y, self.base_x,
                         self.polarity, int(self.have_time_high), int(self.have_time)),
                        np.int64)

    def load_array(self, a: np.ndarray) -> None:
        """Set the fields from a kernel state vector, int64 (8,)."""
        (self.time_high, self.time_low, self.rollovers, self.y, self.base_x, self.polarity,
         high, have) = a.tolist()
        self.have_time_high, self.have_time = bool(high), bool(have)

    def resync(self) -> None:
        """Stop emitting until the next TIME_HIGH + TIME_LOW (after a lost/bad packet).

        The last TIME_HIGH and the rollover count are kept so wraps are still detected.
        """
        self.have_time_high = False
        self.have_time = False

    def reset(self) -> None:
        """Back to the start-of-stream state."""
        self.__init__()  # type: ignore[misc]

    @property
    def time_us(self) -> int | None:
        """Current sensor time in microseconds, or None before the time is known."""
        if not self.have_time:
            return None
        return (self.rollovers << 24) + (self.time_high << 12) + self.time_low


#: The per-stream state object a stream decoder keeps (only evt3 has cross-packet state).
DecoderState = Evt3State


@dataclass(frozen=True)
class DecodedPacket:
    """Result of :func:`decode_packet`.

    Attributes:
        events: the packet's CD events inside the sensor.
        triggers: evt3 EXT_TRIGGER pulses (empty for other encodings).
        n_dropped: events outside ``width x height`` that were dropped.
        width, height: the sensor size the packet was decoded with (0: unknown).
        t_range: ``(min, max)`` of ``events.t`` in ns where the decoder found it (so a
            caller checking the times needs no pass of its own), else None.
    """

    events: Events
    triggers: Triggers
    n_dropped: int = 0
    width: int = 0
    height: int = 0
    t_range: tuple[int, int] | None = None


# ------------------------------------------------------------------------- helpers
def _as_bytes_array(data: Any, topic: str, seq: int) -> np.ndarray:
    """``data`` as a uint8 (B,) array.

    Accepts bytes-likes, uint8/int8 arrays, and 1-D unsigned-integer word arrays (e.g. the
    uint16 words of an evt3 packet), which are taken as their little-endian bytes.
    """
    if isinstance(data, np.ndarray):
        if data.ndim != 1 or data.dtype.kind not in "ui" or (
                data.dtype.kind == "i" and data.dtype.itemsize != 1):
            raise DecodeError(f"{message_where(topic, seq)}: packet data must be a 1-D uint8 array "
                              f"(or unsigned words), got {data.dtype} {data.shape}; pass the "
                              "message's events bytes")
        if data.dtype.itemsize == 1:
            arr = data.view(np.uint8)
        else:
            arr = np.ascontiguousarray(data, dtype=data.dtype.newbyteorder("<")).view(np.uint8)
    elif isinstance(data, (bytes, bytearray, memoryview)):
        arr = np.frombuffer(data, np.uint8)
    elif isinstance(data, (list, tuple)):
        arr = np.asarray(data, np.uint8)
    else:
        raise DecodeError(f"{message_where(topic, seq)}: packet data must be bytes or a uint8 array, "
                          f"got {type(data).__name__}")
    return arr


def _words(arr: np.ndarray, dtype: str) -> np.ndarray:
    """View little-endian bytes as native words.

    Copies only when the view would be unaligned or non-native; a read-only view (of
    ``bytes``, e.g. a raw subscription's message) is decoded in place (the kernels are
    compiled for read-only and writable words, :func:`warm_up` compiles both).
    """
    if not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr)
    w = arr.view(dtype)
    native = w.dtype.newbyteorder("=")
    if w.dtype != native or not w.flags.aligned:
        w = w.astype(native)
    return w


def inside_sensor(width: int, height: int, x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """A bool (N,) mask of the events (integer (N,) pixel columns ``x``, rows ``y``) inside
    ``width x height``, or None when the size is unknown (0)."""
    if width <= 0 or height <= 0:
        return None
    return (x < width) & (y < height)


def check_event_times(t: np.ndarray, where: str, what: str, *, low: int = 0,
                      high: int = INT64_MAX, rule: str = "wraps int64 or is negative"
                      ) -> tuple[int, int] | None:
    """Raise :class:`DecodeError` unless every time of ``t`` (int64 (N,) ns) lies in
    ``[low, high]``; return ``(min, max)`` of ``t`` in ns (None when ``t`` is empty).

    The message is ``"<where>: <what> of event <i> is <t> ns: <rule>; <skip hint>"``
    (``what`` names the field, e.g. ``"time_base 5 ns + the packet's time"``).
    """
    if t.size == 0:
        return None
    lo, hi = int(t.min()), int(t.max())
    if lo >= low and hi <= high:
        return lo, hi
    i = int(np.flatnonzero((t < low) | (t > high))[0])
    raise DecodeError(f"{where}: {what} of event {i} is {int(t[i])} ns: {rule}; {SKIP_HINT}")


def _check_dims(width: Any, height: Any, time_base: Any, topic: str, seq: int
                ) -> tuple[int, int, int]:
    try:
        w, h, tb = int(width), int(height), int(time_base)
    except (TypeError, ValueError):
        raise DecodeError(f"{message_where(topic, seq)}: width, height and time_base must be integers, "
                          f"got {width!r}, {height!r}, {time_base!r}") from None
    if w < 0 or h < 0:
        raise DecodeError(f"{message_where(topic, seq)}: negative sensor size {w}x{h}")
    if not 0 <= tb <= _MAX_TIME_BASE:
        raise DecodeError(f"{message_where(topic, seq)}: time_base {tb} ns is outside [0, 2**63); "
                          "the message header is damaged")
    return w, h, tb


# ------------------------------------------------------------------------ decoders
def decode_packet(encoding: str, data: bytes | bytearray | memoryview | np.ndarray,
                  width: int, height: int, time_base: int, *, is_bigendian: bool = False,
                  topic: str = "", seq: int = 0, state: Evt3State | None = None
                  ) -> DecodedPacket:
    """Decode one EventPacket payload into events (and evt3 triggers).

    Args:
        encoding: ``"evt3"``, ``"libcaer_cmp"``, ``"libcaer"`` or ``"mono"``.
        data: the packet's ``events`` bytes, uint8 (B,).
        width, height: sensor size in pixels; events outside are dropped (0: no check).
        time_base: ns added to every decoded time (EventPacket.time_base).
        is_bigendian: EventPacket.is_bigendian; big-endian packets are rejected.
        topic, seq: only used in error messages.
        state: evt3 stream state, read and (on success only) updated; None decodes the
            packet on its own (events before its first TIME_HIGH + TIME_LOW are lost).

    Returns:
        :class:`DecodedPacket` with ``events`` (x, y uint16; t int64 ns; p int8 0/1, in
        packet order), ``triggers`` (evt3 only) and ``n_dropped``.

    Raises:
        DecodeError: unknown encoding, big-endian data, truncated packet, invalid evt3 /
            libcaer_cmp word (the message names topic, seq and byte offset); a
            ``time_base`` outside ``[0, 2**63)`` or times that would wrap int64 or go
            negative (it names the field, the event and the value).
    """
    enc = str(encoding).strip().lower()
    if enc not in _WORD_BYTES:
        raise DecodeError(f"{message_where(topic, seq)}: unknown event encoding {encoding!r}; "
                          f"supported: {', '.join(ENCODINGS)} (convert the recording with "
                          "the camera driver's tools)")
    if is_bigendian:
        raise DecodeError(f"{message_where(topic, seq)}: big-endian {enc} packet (is_bigendian=true) at "
                          "byte offset 0; only little-endian packets are supported: re-record "
                          "on a little-endian host or byte-swap the words")
    w, h, tb = _check_dims(width, height, time_base, topic, seq)
    arr = _as_bytes_array(data, topic, seq)
    size = _WORD_BYTES[enc]
    nbytes = arr.shape[0]
    if nbytes % size:
        whole = nbytes - nbytes % size
        raise DecodeError(f"{message_where(topic, seq)}: truncated {enc} packet: {nbytes} bytes is not "
                          f"a multiple of the {size}-byte word; incomplete word at byte offset "
                          f"{whole}; {SKIP_HINT}")

    if enc == "evt3":
        if state is not None and not isinstance(state, Evt3State):
            raise DecodeError(f"{message_where(topic, seq)}: evt3 state must be an Evt3State, got "
                              f"{type(state).__name__}")
        words = _words(arr, "<u2")
        st = (state or Evt3State()).to_array()
        x, y, t, p, tt, te, ti, dropped, err, idx, ordered = _k._decode_evt3(
            words, np.int64(w), np.int64(h), np.int64(tb), st)
        if err >= 0:
            raise DecodeError(f"{message_where(topic, seq)}: invalid evt3 word type 0x{int(err):X} "
                              f"(word 0x{int(words[idx]):04X}) at byte offset {2 * int(idx)}; "
                              f"{SKIP_HINT}")
        # the packet's own times are >= 0: a time below time_base wrapped int64. Times in
        # order (the kernel says so): their range is the first and the last, and the check's
        # two passes over t are needed only where that range fails
        where = message_where(topic, seq)
        t_range = (int(t[0]), int(t[-1])) if ordered and t.size else None
        if t_range is None or t_range[0] < tb:
            t_range = check_event_times(t, where, f"time_base {tb} ns + the packet's time", low=tb)
        if tt.size:
            check_event_times(tt, where, f"time_base {tb} ns + the trigger time", low=tb)
        if state is not None:
            state.load_array(st)
        trig = Triggers(tt, te, ti) if tt.size else _NO_TRIGGERS
        # the kernel's arrays have the dtypes, shape and length of Events: no checks
        return DecodedPacket(Events._of_checked(x, y, t, p), trig, int(dropped), w, h,
                             t_range)

    if enc == "libcaer_cmp":
        words = _words(arr, "<u2")
        x, y, t, p, dropped, err, idx = _k._decode_libcaer_cmp(
            words, np.int64(w), np.int64(h), np.int64(tb))
        if err >= 0:
            raise DecodeError(f"{message_where(topic, seq)}: invalid libcaer_cmp word type "
                              f"0x{int(err):X} (word 0x{int(words[idx]):04X}) at byte offset "
                              f"{2 * int(idx)}; {SKIP_HINT}")
        t_range = check_event_times(t, message_where(topic, seq),
                                    f"time_base {tb} ns + the packet's time", low=tb)
        return DecodedPacket(Events(x, y, t, p), _NO_TRIGGERS, int(dropped), w, h,
                             t_range)

    if enc == "libcaer":
        raw = _words(arr, "<u4").reshape(-1, 2)
        data32 = raw[:, 0]
        ts = raw[:, 1].view(np.int32).astype(np.int64)
        x = ((data32 >> 17) & 0x7FFF).astype(np.uint16)
        y = ((data32 >> 2) & 0x7FFF).astype(np.uint16)
        p = ((data32 >> 1) & 1).astype(np.int8)
        if ts.shape[0] > 1:
            wraps = np.zeros(ts.shape[0], np.int64)
            np.cumsum(ts[1:] < ts[:-1], out=wraps[1:])
            ts = ts + wraps * (2**31)
        rel = ts * 1000
        if rel.size and not 0 <= tb + int(rel.min()) <= tb + int(rel.max()) <= INT64_MAX:
            bad = [i for i in (int(rel.argmin()), int(rel.argmax()))
                   if not 0 <= tb + int(rel[i]) <= INT64_MAX][0]
            raise DecodeError(f"{message_where(topic, seq)}: time_base {tb} ns + the packet's "
                              f"time {int(rel[bad])} ns of event {bad} = {tb + int(rel[bad])} "
                              f"ns wraps int64 or is negative; {SKIP_HINT}")
        t = tb + rel
    else:  # mono
        raw = _words(arr, "<u8")
        p = (raw >> np.uint64(63)).astype(np.int8)
        y = ((raw >> np.uint64(48)) & np.uint64(0x7FFF)).astype(np.uint16)
        x = ((raw >> np.uint64(32)) & np.uint64(0xFFFF)).astype(np.uint16)
        t = (raw & np.uint64(0xFFFFFFFF)).astype(np.int64) + tb
        check_event_times(t, message_where(topic, seq), f"time_base {tb} ns + the packet's time",
                          low=tb)

    keep = inside_sensor(w, h, x, y)
    dropped = 0
    if keep is not None and not keep.all():
        dropped = int(keep.shape[0] - np.count_nonzero(keep))
        x, y, t, p = x[keep], y[keep], t[keep], p[keep]
    return DecodedPacket(Events(np.ascontiguousarray(x), np.ascontiguousarray(y),
                                np.ascontiguousarray(t, dtype=np.int64),
                                np.ascontiguousarray(p)),
                         _NO_TRIGGERS, dropped, w, h)


def decode_event_packet(encoding: str, data: bytes | bytearray | memoryview | np.ndarray,
                        width: int, height: int, time_base: int, *,
                        is_bigendian: bool = False, topic: str = "", seq: int = 0,
                        state: Evt3State | None = None) -> Events:
    """Decode one EventPacket payload into :class:`Events` (see :func:`decode_packet`).

    Triggers and the dropped count are discarded; use :func:`decode_packet` for them.
    """
    return decode_packet(encoding, data, width, height, time_base, is_bigendian=is_bigendian,
                         topic=topic, seq=seq, state=state).events


def warm_up() -> None:
    """Compile (or load from the cache) the decoder kernels with tiny inputs, for writable
    and for read-only words (a view of ``bytes``)."""
    for writeable in (True, False):
        w = np.array([0x8000, 0x6000, 0x0001, 0x2001], np.uint16)
        c = np.array([0x2001, 0x3001], np.uint16)
        w.flags.writeable = c.flags.writeable = writeable
        _k._decode_evt3(w, np.int64(4), np.int64(4), np.int64(0), Evt3State().to_array())
        _k._decode_libcaer_cmp(c, np.int64(4), np.int64(4), np.int64(0))
