"""Where a recording lost events, in the events' clock (ROS-free, numba-free).

A bag tells what it lost in *bag time* (the recorder's clock: a damaged chunk's first and
last lost message, :class:`~cm_bnb_ros.io.bags.mcap_scan.LostSpan`; the position of a
packet that could not be decoded), while windows are cut in the *events'* clock. The two
differ by the recording's latency, so a lost span is placed where the events show it:

1. its bag times are moved into the events' clock by the offset of the first message
   (``t_first_bag - t_first_event``) and widened by one message period (a message's
   events run up to the next message);
2. the lost events leave a hole in the event times: within that span widened by one more
   period on each side, the largest gap between consecutive events is the lost span, if
   it is at least half the span's length (a hole of the right size where it should be);
   otherwise the events show no hole there (the lost messages held none, or their events
   overlap the kept ones' times): the packets are counted at the span's start, with no
   time lost.

A ``seq`` gap lies between the bag times of the messages on either side of it
(:func:`bag_seq_gaps`, which reads the topic's ``seq`` numbers again, only when the read
found gaps). A packet that could not be decoded is placed by its position among the
messages read (``t_first_bag + index * period``, then step 2: the hole it left). The result is a list
of ``(start_ns, end_ns, packets)`` for
:meth:`~cm_bnb_ros.pipeline.windows.WindowCutter.mark_loss` (``cut_windows(...,
losses=...)``). It locates what the bag's reports locate; packets lost to ``seq`` gaps in a
bag have no position in its report: :func:`bag_seq_gaps` finds it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from cm_bnb_ros.errors import InputError

__all__ = ["locate_losses", "bag_losses", "bag_seq_gaps"]


def locate_losses(t: np.ndarray, spans: Iterable[tuple[int, int, int]], *, t_first_bag: int,
                  t_last_bag: int, n_messages: int) -> list[tuple[int, int, int]]:
    """The lost spans of a recording in the events' clock (module docstring).

    Args:
        t: int64 (N,) the event times read, ns (any order).
        spans: ``(start_ns, end_ns, packets)`` in bag time: the first and last lost
            message's bag times and how many were lost (-1 or 0: unknown, counted as 1).
        t_first_bag, t_last_bag: bag times of the first and last message read, ns.
        n_messages: messages read (the period is ``(t_last_bag - t_first_bag) /
            (n_messages - 1)``; with fewer than 2, no widening).

    Returns:
        ``(start_ns, end_ns, packets)`` in the events' clock, ``start_ns <= end_ns``, one
        per span, in the order given.

    Raises:
        InputError: a span with ``end_ns < start_ns``.
    """
    t = np.sort(np.asarray(t, np.int64))
    spans = [(int(a), int(b), int(k)) for a, b, k in spans]
    if not spans:
        return []
    if t.size == 0:
        return [(a, b, max(k, 1)) for a, b, k in spans]
    offset = int(t_first_bag) - int(t[0])
    period = (int(t_last_bag) - int(t_first_bag)) // (n_messages - 1) if n_messages > 1 else 0
    out = []
    for a, b, k in spans:
        if b < a:
            raise InputError(f"a lost span ends before it starts: [{a}, {b}] ns (bag time)")
        lo, hi = a - offset, b - offset + period
        i, j = np.searchsorted(t, [lo - period, hi + period])
        i, j = max(int(i) - 1, 0), min(int(j) + 1, t.size)
        seg = t[i:j]
        if seg.size >= 2:
            gaps = np.diff(seg)
            g = int(np.argmax(gaps))
            if 2 * int(gaps[g]) >= hi - lo:
                out.append((int(seg[g]) + 1, int(seg[g + 1]), max(k, 1)))
                continue
        out.append((int(lo), int(lo), max(k, 1)))  # no hole: counted, no time lost
    return out


def bag_seq_gaps(path: object, topic: str) -> list[tuple[int, int, int]]:
    """The ``EventPacket.seq`` gaps of ``topic`` in the bag ``path``, counted as
    :class:`~cm_bnb_ros.io.stream.PacketDecoder` counts them (a ``seq`` above the last one
    plus 1; messages that do not deserialise are passed over): ``(start_ns, end_ns,
    packets)`` each, in order, the bag times the first and the last missing message would
    have had (spaced evenly between the messages on either side of the gap); ``[]`` for a
    topic without ``seq`` (dvs_msgs)."""
    from cm_bnb_ros.errors import BagError
    from cm_bnb_ros.io.bags import open_bag

    out: list[tuple[int, int, int]] = []
    last: tuple[int, int] | None = None
    with open_bag(path) as bag:
        for m in bag.raw_messages([topic]):
            try:
                seq = getattr(bag.deserialize(m.data, m.msgtype, m.topic), "seq", None)
            except BagError:
                continue
            if seq is None:
                return []
            seq = int(seq)
            if seq < 0:
                continue
            k = seq - last[0] - 1 if last is not None else 0
            if k > 0:  # k messages between: spaced evenly, the first and the last lost
                step = (int(m.timestamp_ns) - last[1]) // (k + 1)
                out.append((last[1] + step, int(m.timestamp_ns) - step, k))
            last = (seq, int(m.timestamp_ns))
    return out


def bag_losses(t: np.ndarray, report: object, seq_gaps: Iterable[tuple[int, int, int]] = ()
               ) -> tuple[list[tuple[int, int, int]], int]:
    """The lost spans a bag read's report names, in the events' clock, and the packets it
    names that have no position.

    Args:
        t: int64 (N,) the event times read, ns.
        report: a :class:`~cm_bnb_ros.io.bags.events.ReadReport` (its ``lost`` damaged
            chunks, ``bad_packets`` with their message ``index``, ``n_lost`` seq gaps,
            ``t_first_ns``, ``t_last_ns``, ``n_messages``).
        seq_gaps: the report's seq gaps with their bag times (:func:`bag_seq_gaps`).

    Returns:
        ``(spans, unplaced)``: the :func:`locate_losses` of the damaged chunks, the seq
        gaps (but those within a damaged chunk's span, its own messages) and the
        undecodable packets; ``unplaced``: packets lost to ``seq`` gaps
        without a position (``report.n_lost`` less those in ``seq_gaps``).
    """
    first, last = getattr(report, "t_first_ns", None), getattr(report, "t_last_ns", None)
    gaps = [(int(a), int(b), int(k)) for a, b, k in seq_gaps]
    unplaced = max(0, int(getattr(report, "n_lost", 0) or 0) - sum(k for _, _, k in gaps))
    n = int(getattr(report, "n_messages", 0) or 0)
    if first is None or last is None:
        return [], unplaced
    period = (int(last) - int(first)) // (n - 1) if n > 1 else 0
    spans = [(sp.start_ns, sp.end_ns, sp.messages) for sp in getattr(report, "lost", ())
             if sp.start_ns >= 0 and sp.end_ns >= sp.start_ns]
    # a damaged chunk's messages are a seq gap too: the chunk's span counts them once
    spans += [g for g in gaps if not any(a - period <= g[0] and g[1] <= b + period
                                         for a, b, _ in spans)]
    spans += [(int(first) + e.index * period,) * 2 + (1,)
              for e in getattr(report, "bad_packets", ())]
    return locate_losses(t, spans, t_first_bag=int(first), t_last_bag=int(last),
                         n_messages=n), unplaced
