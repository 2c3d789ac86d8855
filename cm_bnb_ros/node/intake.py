"""The node's event intake: packets in, complete windows out (ROS-free).

:class:`EventIntake` decodes each event message with a
:class:`~cm_bnb_ros.io.stream.PacketDecoder` (malformed ones counted, logged -- the first
few, then every 100th -- and skipped), cuts the events into windows with a
:class:`~cm_bnb_ros.pipeline.windows.WindowCutter`, and remembers when each recent packet
arrived, so that every complete window comes with the arrival time of the packet that
held its last event (the start of its latency). It tells the cutter of every packet lost
before a decoded one -- ``EventPacket.seq`` gaps (the decoder's ``n_lost``) and the
malformed packets skipped since the last packet with events -- so that the windows that
may have lost their events carry it (:class:`~cm_bnb_ros.pipeline.windows.WindowCutter`,
``lost_before``; a malformed message whose ``seq`` could not be read may also be in the
next gap, so a loss can be counted once too often, never missed).

A stream without sequence numbers (``dvs_msgs/EventArray``: a ROS 2 header has no ``seq``)
shows its lost packets only as a jump in the events' clock: where the earliest event of a
packet comes more than :data:`_JUMP_PERIODS` packet periods (at least
:data:`_JUMP_MIN_NS`) after the latest event before it, about ``round(step / period) - 1``
packets are taken as lost over that span (``step``: from the previous packet's earliest
event to this one's; ``period``: the running mean of those steps, trusted after
:data:`_PERIOD_PACKETS` packets; a jump does not enter it). A scene that goes quiet for
that long is flagged too: its windows may have lost events, and a window without events
over most of its span says little of the motion anyway. A stream with ``seq`` numbers is
not judged by its times: its gaps say what it lost.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

from cm_bnb_ros.io.stream import PacketDecoder, receive_time_ns
from cm_bnb_ros.pipeline.windows import WindowCutter

__all__ = ["EventIntake", "arrival_time", "worth_logging"]

_LOG_FIRST = 10      # log the first N of a kind of incident, then every Nth (worth_logging)
_LOG_EVERY = 100
_PACKETS_KEPT = 256  # recent packets whose arrival times are kept
#: A stream without ``seq``: a gap of more than this many packet periods between packets'
#: events is a possible loss (module docstring) ...
_JUMP_PERIODS = 5
#: ... and of at least this much, ns.
_JUMP_MIN_NS = 1_000_000
#: Packets whose steps make the period before a jump is judged by it.
_PERIOD_PACKETS = 8
_PERIOD_WEIGHT = 0.1  # of the newest step in the running period
#: A receive time older than this (s) is not believed (a clock step): the callback's time
_MAX_AGE_S = 10.0


def worth_logging(n: int) -> bool:
    """Whether the ``n``-th incident of a kind (``n`` >= 1: a malformed packet, a dropped
    window, ...) is logged: the first :data:`_LOG_FIRST`, then every :data:`_LOG_EVERY`-th.
    A node that falls behind has them in runs, and each rclpy log call costs ~1 ms of the
    main thread (it inspects the caller's frame); /diagnostics counts every one."""
    return n <= _LOG_FIRST or n % _LOG_EVERY == 0


def arrival_time(info: Any, now: float | None = None, now_ns: int | None = None) -> float:
    """When a message arrived, on ``time.monotonic()``: the middleware's receive time of it
    (``info``, rclpy's message info: :func:`~cm_bnb_ros.io.stream.receive_time_ns`),
    moved onto the monotonic clock by the age it had at ``now`` / ``now_ns`` (default: the
    clocks read here). A message that waited in the subscription's queue while the node was
    busy arrived when the middleware received it, not when the node took it: its window's
    latency and deadline count from then (for the messages the node drains from the queue,
    :meth:`EventIntake.waiting`; the one the executor hands to the callback comes without
    its info, see ``RotationEstimator.start``). Without a receive time (no info, 0: an RMW that
    does not fill it in), or with one in the future or more than :data:`_MAX_AGE_S` old
    (the system clock stepped), ``now``."""
    mono = time.monotonic() if now is None else now
    t = receive_time_ns(info)
    if t is None:
        return mono
    age = ((time.time_ns() if now_ns is None else now_ns) - t) * 1e-9
    return mono - age if 0.0 <= age <= _MAX_AGE_S else mono


class EventIntake:
    """Decode packets and cut windows, counting into ``stats``.

    Args:
        decoder: the packet decoder (``skip_bad=True``).
        cutter: the window cutter.
        stats: the node's :class:`~cm_bnb_ros.node.diagnostics.Stats` (``packets``,
            ``malformed``, ``events`` are counted here, ``input_problem`` set).
        warn: logs one warning line.
        sequenced: the packets carry sequence numbers (``EventPacket.seq``); False: their
            losses are found by the jumps in the events' clock (module docstring;
            ``stats.time_jumps`` counts them).
    """

    def __init__(self, decoder: PacketDecoder, cutter: WindowCutter, stats: Any,
                 warn: Callable[[str], None], *, sequenced: bool = True) -> None:
        self.decoder, self.cutter, self.stats, self.warn = decoder, cutter, stats, warn
        self.sequenced = bool(sequenced)
        self._packets: deque[tuple[int, float]] = deque(maxlen=_PACKETS_KEPT)
        self._size_warned = self._type_warned = False
        self._lost = 0  # packets lost since the last packet with events
        self._first = self._last = None  # the previous packet's earliest, the latest event, ns
        self._period = 0.0  # running mean step between packets' earliest events, ns
        self._steps = 0  # steps in it
        # the arrival of the last message of a drain that stopped at its limit (arrivals)
        self._drain_cut_at: float | None = None

    def check_publishers(self, publishers: Any, topic: str, want: str, input_type: str) -> None:
        """Warn once when ``publishers`` (the ROS graph's endpoint infos of ``topic``, with
        ``topic_type``) have another type than ``want`` (the node's ``input_type``); until
        events arrive, ``stats.input_problem`` says so (``/diagnostics`` is WARN while it
        is set)."""
        other = sorted({i.topic_type for i in publishers} - {want})
        if other and not self.stats.events:
            self.stats.input_problem = (f"no events: the publishers of {topic} have type "
                                        f"{', '.join(other)}, not {want}")
        if other and not self._type_warned:
            self._type_warned = True
            self.warn(f"the publishers of {topic} have type {', '.join(other)}, but the node "
                      f"expects {want} (input_type {input_type}): their messages never "
                      "arrive; check events_topic and input_type")

    def check_size(self, camera: Any) -> None:
        """Warn once when the packets' sensor size is not the calibration's."""
        dw, dh = self.decoder.width, self.decoder.height
        if not self._size_warned and dw and dh and (dw, dh) != (camera.width, camera.height):
            self._size_warned = True
            self.warn(f"the events are {dw}x{dh} but the calibration is {camera.width}x"
                      f"{camera.height}; events outside the calibrated image make their windows fail")

    def arrivals(self, first: bytes, info: Any, sub: Any, limit: int,
                 clock: Callable[[], float] = time.monotonic) -> Iterator[tuple[bytes, float]]:
        """:meth:`waiting`'s messages with the time each arrived (:func:`arrival_time`, on
        ``clock``, ``time.monotonic()``).

        The first message comes without its info where the executor took it (see
        ``RotationEstimator.start``), and :func:`arrival_time` then says "now". That is
        close to the truth when the previous drain ended on an empty queue: the message
        came after it, and the executor hands it over as soon as it can. It is not when the
        previous drain stopped at ``limit`` with messages still waiting: the first of them
        waited in the queue (measured: 10-15 ms during a 4x replay, so the window ending in
        it showed that much less latency than the ones around it, and its deadline came
        late). Such a message arrived after the last one that drain took (the queue is in
        order), so it is given that one's arrival time. The latency can then be too long by
        at most the time between the two packets, never too short."""
        behind, self._drain_cut_at = self._drain_cut_at, None
        n, last = 0, 0.0
        for data, i in self.waiting(first, info, sub, limit):
            at = arrival_time(i, clock())
            if n == 0 and i is None and behind is not None:
                at = min(at, behind)
            n, last = n + 1, at
            yield data, at
        if n >= limit:  # stopped at the limit: more may be waiting
            self._drain_cut_at = last

    @staticmethod
    def waiting(first: bytes, info: Any, sub: Any, limit: int) -> Iterator[tuple[bytes, Any]]:
        """``(first, info)``, then the raw messages already waiting on ``sub`` (an rclpy
        subscription made with ``raw=True``) with their message infos, ``limit`` in all, in
        order: a node that fell behind catches up without an executor wake-up per message."""
        yield first, info
        for _ in range(limit - 1):
            if sub is None:
                return
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, True)
            if taken is None:
                return
            yield taken[0], taken[1]

    @staticmethod
    def warm_up() -> None:
        """Compile (or load from numba's cache) the decoders' and the cutter's kernels, so
        the first packets are not held up."""
        from cm_bnb_ros.io import decoders
        from cm_bnb_ros.io.events import Events

        decoders.warm_up()
        # three events: the first window (two) is capped to one, compiling the gather too
        WindowCutter(0.001, max_events=1).push(
            Events.from_arrays([1, 2, 3], [1, 2, 3], [0, 1, 2_000_000], [0, 1, 0]))

    def push(self, decode: Callable[[], Any], frame_id: str, now: float) -> list[tuple[Any, float]]:
        """Decode one message (``decode()`` returns its events) that arrived at ``now``
        (``time.monotonic()``); returns the windows it completed, each with the arrival
        time of the packet holding its last event."""
        s = self.stats
        s.packets += 1
        n_err, gaps = len(self.decoder.errors), self.decoder.n_lost
        try:
            events = decode()
        except Exception as e:  # noqa: BLE001 - the node keeps going whatever the packet
            self.decoder.record_error(-1, f"{type(e).__name__}: {e}")
            events = None
        for err in self.decoder.errors[n_err:]:
            s.malformed += 1
            if worth_logging(s.malformed):
                self.warn(f"malformed packet skipped ({s.malformed} so far): {err.reason}")
        self._lost += self.decoder.n_lost - gaps + len(self.decoder.errors) - n_err
        self.decoder.errors.clear()
        if events is None or len(events) == 0:
            return []
        s.events += len(events)
        s.input_problem = ""  # events arrive: whatever else publishes there, the input works
        self._packets.append((int(events.t[0]), now))
        out = []
        lost, self._lost = self._lost, 0
        if not self.sequenced:
            lost += self._jump(int(events.t.min()), int(events.t.max()))
        for w in self.cutter.push(events, frame_id, lost_before=lost):
            # the window's last event came in the latest packet that began before its end
            last = next((at for t0, at in reversed(self._packets) if t0 < w.end_ns), now)
            out.append((w, last))
        return out

    def _jump(self, first: int, last: int) -> int:
        """The packets probably lost just before one whose events run from ``first`` to
        ``last`` (ns), by the jump in the events' clock (module docstring); 0: none."""
        prev_first, prev_last = self._first, self._last
        self._first, self._last = first, (last if prev_last is None else max(last, prev_last))
        if prev_first is None:
            return 0
        gap, step, p = first - prev_last, first - prev_first, self._period
        if self._steps >= _PERIOD_PACKETS and gap > max(_JUMP_MIN_NS, _JUMP_PERIODS * p):
            k = max(1, round(step / p) - 1)
            s = self.stats
            s.time_jumps += 1
            if worth_logging(s.time_jumps):
                self.warn(f"the events jump {gap / 1e6:.1f} ms between two packets ({s.time_jumps} "
                          f"so far; packets come every {p / 1e6:.2f} ms and carry no sequence "
                          f"numbers): about {k} packet(s) may be lost there; the windows over "
                          "that span carry the loss")
            return k
        if step > 0:
            self._period = float(step) if not self._steps else p + _PERIOD_WEIGHT * (step - p)
            self._steps += 1
        return 0
