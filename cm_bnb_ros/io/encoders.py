"""Encoders of :class:`~cm_bnb_ros.io.events.Events` into event-camera messages (ROS-free).

The inverse of :mod:`cm_bnb_ros.io.decoders`, for writing synthetic recordings:

* :func:`encode_evt3` -- one ``event_camera_msgs/msg/EventPacket`` payload in Prophesee's
  evt3 format (little-endian uint16 words), with an :class:`Evt3EncoderState` carried
  from packet to packet of one stream;
* :func:`encode_dvs_event_array` -- one serialised (little-endian CDR) ROS 2
  ``dvs_msgs/msg/EventArray``, written directly without building a message object per
  event (the layout of :func:`cm_bnb_ros.io.decoders.decode_dvs_event_array_bytes`).

evt3 words written (see ``shared/notes/event-formats.md``): like the upstream encoder,
``TIME_HIGH`` when bits 23..12 of the microsecond time change, ``TIME_LOW`` when bits
11..0 change, ``ADDR_Y`` when the row changes, then one ``ADDR_X`` (with the polarity) per
event. No vector words. The 24-bit time wraps every 2**24 us (16.78 s); the decoder counts
a wrap when a TIME_HIGH is more than 10 below the previous one, so the encoder writes
filler TIME_HIGH words (at most :data:`EVT3_MAX_HIGH_STEP` apart) across any gap longer
than 2048 * 4096 us (8.4 s): every wrap is then inferred correctly, between packets too,
as long as the decoder sees every packet of the stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io import _encode_kernels as _k
from cm_bnb_ros.io.events import Events

__all__ = [
    "EVT3_MAX_COORD",
    "EVT3_MAX_HIGH_STEP",
    "Evt3EncoderState",
    "encode_evt3",
    "encode_dvs_event_array",
    "warm_up",
]

#: Largest x or y an evt3 address word holds (11 bits).
EVT3_MAX_COORD = 2047
EVT3_MAX_HIGH_STEP = _k.EVT3_MAX_HIGH_STEP
# Refuse packets that would need more filler TIME_HIGH words than this (a gap of ~9.5 h).
_MAX_FILLERS = 4096


@dataclass
class Evt3EncoderState:
    """What the decoder of the stream knows after the packets encoded so far.

    A fresh state matches a fresh :class:`~cm_bnb_ros.io.decoders.Evt3State` (TIME_HIGH
    0, no time, no row).

    Attributes:
        time_high: the full (un-wrapped) TIME_HIGH last written, ``t_us >> 12``.
        time_low: the TIME_LOW payload last written.
        have_time: TIME_HIGH and TIME_LOW have been written.
        y: the row of the last ADDR_Y.
        have_y: an ADDR_Y has been written.
        last_t_us: the microsecond time of the last event written (-1: none yet).
    """

    time_high: int = 0
    time_low: int = 0
    have_time: bool = False
    y: int = 0
    have_y: bool = False
    last_t_us: int = -1

    def to_array(self) -> np.ndarray:
        """The state as the kernels take it: int64 (ENC_STATE_SIZE,)."""
        a = np.zeros(_k.ENC_STATE_SIZE, np.int64)
        a[_k.ENC_TIME_HIGH] = self.time_high
        a[_k.ENC_TIME_LOW] = self.time_low
        a[_k.ENC_HAVE_TIME] = int(self.have_time)
        a[_k.ENC_Y] = self.y
        a[_k.ENC_HAVE_Y] = int(self.have_y)
        a[_k.ENC_LAST_T] = self.last_t_us
        return a

    def load_array(self, a: np.ndarray) -> None:
        """Take the state back from a kernel's int64 (ENC_STATE_SIZE,) array."""
        self.time_high = int(a[_k.ENC_TIME_HIGH])
        self.time_low = int(a[_k.ENC_TIME_LOW])
        self.have_time = bool(a[_k.ENC_HAVE_TIME])
        self.y = int(a[_k.ENC_Y])
        self.have_y = bool(a[_k.ENC_HAVE_Y])
        self.last_t_us = int(a[_k.ENC_LAST_T])


def _check_events(events: Events, what: str) -> None:
    if not isinstance(events, Events):
        raise InputError(f"{what} expects Events, got {type(events).__name__}; build them with "
                         "Events.from_arrays()")
    events.validate(require_sorted=True)


def encode_evt3(events: Events, *, state: Evt3EncoderState | None = None,
                time_base_ns: int = 0, sync: bool = True) -> bytes:
    """Encode one packet of events as evt3 (the bytes of ``EventPacket.events``).

    Args:
        events: time-sorted events; ``t - time_base_ns`` must be whole microseconds, >= 0,
            and (with a carried ``state``) not before the previous packet's last event;
            ``x, y <= 2047``.
        state: the stream's encoder state, read and updated (only on success); None
            encodes a packet for a fresh decoder (the first packet of a stream).
        time_base_ns: ``EventPacket.time_base`` of the packet: the encoded sensor time is
            ``(t - time_base_ns) / 1000`` microseconds (metavision_driver writes 0).
        sync: start the packet with TIME_HIGH, TIME_LOW and ADDR_Y even if the state says
            the decoder knows them, so a decoder that lost earlier packets resumes at the
            packet's first event (3 words per packet; wraps are still inferred from the
            state). With False only changes are written, exactly like a continuous stream.

    Returns:
        Little-endian uint16 words as bytes (empty for no events).

    Raises:
        InputError: unsorted events, times that are not whole microseconds after
            ``time_base_ns`` or go back before the state's last event, coordinates above
            2047, or a gap of hours (too many filler words).
    """
    _check_events(events, "encode_evt3")
    if state is not None and not isinstance(state, Evt3EncoderState):
        raise InputError(f"encode_evt3: state must be an Evt3EncoderState, got "
                         f"{type(state).__name__}")
    try:
        tb = int(time_base_ns)
    except (TypeError, ValueError):
        raise InputError(f"encode_evt3: time_base_ns must be an integer (ns), got "
                         f"{time_base_ns!r}") from None
    if tb < 0:
        raise InputError(f"encode_evt3: time_base_ns must be >= 0, got {tb}")
    n = len(events)
    st = (state or Evt3EncoderState()).to_array()
    if n == 0:
        return b""
    rel = events.t - np.int64(tb)
    if int(rel[0]) < 0:
        raise InputError(f"encode_evt3: event time {int(events.t[0])} ns precedes time_base "
                         f"{tb} ns; evt3 times are unsigned microseconds after time_base")
    if np.any(rel % 1000):
        i = int(np.flatnonzero(rel % 1000)[0])
        raise InputError(f"encode_evt3: event {i} at {int(events.t[i])} ns is not a whole "
                         "microsecond after time_base; evt3 has 1 us resolution: round the "
                         "times first")
    if int(events.x.max()) > EVT3_MAX_COORD or int(events.y.max()) > EVT3_MAX_COORD:
        raise InputError(f"encode_evt3: evt3 addresses hold x, y <= {EVT3_MAX_COORD}; got "
                         f"x <= {int(events.x.max())}, y <= {int(events.y.max())}")
    t_us = np.ascontiguousarray(rel // 1000)
    last = int(st[_k.ENC_LAST_T])
    if last >= 0 and int(t_us[0]) < last:
        raise InputError(f"encode_evt3: the packet starts at {int(t_us[0])} us, before the "
                         f"previous packet's last event at {last} us; encode a stream in "
                         "time order")
    fillers = int(np.sum(np.maximum(np.diff(t_us >> 12, prepend=st[_k.ENC_TIME_HIGH])
                                    - 1, 0) // EVT3_MAX_HIGH_STEP))
    if fillers > _MAX_FILLERS:
        raise InputError(f"encode_evt3: the packet's time gaps need {fillers} filler TIME_HIGH "
                         "words (gaps of hours); split the stream or pass a later time_base_ns")
    if sync:
        st[_k.ENC_HAVE_TIME] = 0
        st[_k.ENC_HAVE_Y] = 0
    x = np.ascontiguousarray(events.x)
    y = np.ascontiguousarray(events.y)
    p = np.ascontiguousarray(events.p)
    count_state = st.copy()
    n_words = _k._evt3_words(x, y, t_us, p, count_state, np.empty(0, np.uint16), False)
    out = np.empty(n_words, np.uint16)
    _k._evt3_words(x, y, t_us, p, st, out, True)
    if state is not None:
        state.load_array(st)
    return out.astype("<u2", copy=False).tobytes()


# ------------------------------------------------------------------------ dvs_msgs
# Little-endian CDR of dvs_msgs/Event inside the sequence: the first record starts 4-byte
# aligned (13 bytes + 1 pad), the others at 16-byte strides (x, y, pad 2, sec, nanosec, p).
_DVS_FIRST = np.dtype({"names": ["x", "y", "s", "ns", "p"],
                       "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
                       "offsets": [0, 2, 4, 8, 12], "itemsize": 14})
_DVS_NEXT = np.dtype({"names": ["x", "y", "s", "ns", "p"],
                      "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
                      "offsets": [0, 2, 6, 10, 14], "itemsize": 16})
_INT32_MAX = 2**31 - 1


def _cdr_u32(v: int) -> bytes:
    return int(v).to_bytes(4, "little")


def encode_dvs_event_array(events: Events, *, width: int, height: int, stamp_ns: int,
                           frame_id: str = "") -> bytes:
    """Serialise a ROS 2 ``dvs_msgs/msg/EventArray`` (little-endian CDR, with the 4-byte
    encapsulation header), byte for byte what ``rosbags`` ``serialize_cdr`` writes.

    Args:
        events: the events (any order; written as given); ``ts = t`` split into
            sec / nanosec.
        width, height: the sensor size (uint32).
        stamp_ns: ``header.stamp`` in ns (>= 0).
        frame_id: ``header.frame_id``.

    Returns:
        The serialised message.

    Raises:
        InputError: not Events, negative times or times beyond 2**31 s, a bad size.
    """
    if not isinstance(events, Events):
        raise InputError(f"encode_dvs_event_array expects Events, got {type(events).__name__}")
    events.validate()
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) < 2**32:
            raise InputError(f"encode_dvs_event_array: {name} must be a uint32, got {v!r}")
    if not isinstance(stamp_ns, (int, np.integer)) or not 0 <= int(stamp_ns) <= _INT32_MAX * 10**9:
        raise InputError(f"encode_dvs_event_array: stamp_ns must be an integer in [0, 2**31 s), "
                         f"got {stamp_ns!r}")
    n = len(events)
    if n and (int(events.t.min()) < 0 or int(events.t.max()) > _INT32_MAX * 10**9):
        raise InputError("encode_dvs_event_array: event times must lie in [0, 2**31 s) (ns)")
    fid = str(frame_id).encode("utf-8")
    head = bytearray(b"\x00\x01\x00\x00")
    head += int(stamp_ns // 10**9).to_bytes(4, "little", signed=True)
    head += _cdr_u32(stamp_ns % 10**9)
    head += _cdr_u32(len(fid) + 1) + fid + b"\x00"
    while (len(head) - 4) % 4:
        head += b"\x00"
    head += _cdr_u32(height) + _cdr_u32(width) + _cdr_u32(n)
    if n == 0:
        return bytes(head)
    sec = events.t // 10**9
    nsec = events.t % 10**9
    first = np.zeros(1, _DVS_FIRST)
    first["x"], first["y"], first["s"], first["ns"], first["p"] = (
        events.x[0], events.y[0], sec[0], nsec[0], events.p[0])
    body = first.tobytes()
    if n == 1:
        return bytes(head) + body[:13]
    rest = np.zeros(n - 1, _DVS_NEXT)
    rest["x"] = events.x[1:]
    rest["y"] = events.y[1:]
    rest["s"] = sec[1:]
    rest["ns"] = nsec[1:]
    rest["p"] = events.p[1:]
    return bytes(head) + body + rest.tobytes()[:-1]


def warm_up() -> None:
    """Compile (or load from the cache) the encoder kernel."""
    encode_evt3(Events.from_arrays([1], [2], [5000], [1]))
