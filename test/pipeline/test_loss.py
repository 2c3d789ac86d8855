"""Tests of cm_bnb_ros.pipeline.loss: a bag's lost spans (bag time) placed in the events'
clock by the hole they left, and the bag report's losses (damaged chunks, undecodable
packets; seq gaps have no position)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.pipeline.loss import bag_losses, locate_losses
from cm_bnb_ros.pipeline.windows import cut_windows

MS = 1_000_000
OFFSET = 7 * MS + 123  # the recorder's latency: bag time = event time + OFFSET


def stream(holes=()) -> np.ndarray:
    """Events every 0.1 ms over 0 .. 100 ms, less the ``holes`` ([a, b) ms)."""
    t = np.arange(0, 100 * MS, 100_000, dtype=np.int64)
    for a, b in holes:
        t = t[(t < a * MS) | (t >= b * MS)]
    return t


def test_a_lost_span_is_placed_at_the_hole_it_left():
    t = stream([(30, 42)])  # messages of 2 ms: those of 30 .. 40 ms lost
    spans = locate_losses(t, [(30 * MS + OFFSET, 40 * MS + OFFSET, 6)],
                          t_first_bag=OFFSET, t_last_bag=98 * MS + OFFSET, n_messages=50)
    assert spans == [(int(29.9 * MS) + 1, 42 * MS, 6)]  # after the last event, to the next
    # an unknown count is one packet at least; no events at all: the span as given
    assert locate_losses(t, [(30 * MS + OFFSET, 40 * MS + OFFSET, -1)], t_first_bag=OFFSET,
                         t_last_bag=98 * MS + OFFSET, n_messages=50)[0][2] == 1
    assert locate_losses(np.zeros(0, np.int64), [(5, 9, 2)], t_first_bag=0, t_last_bag=0,
                         n_messages=0) == [(5, 9, 2)]


def test_no_hole_means_counted_without_lost_time():
    """A lost message whose events left no hole (it held none) is counted, no time lost."""
    t = stream()
    (span,) = locate_losses(t, [(50 * MS + OFFSET,) * 2 + (1,)], t_first_bag=OFFSET,
                            t_last_bag=98 * MS + OFFSET, n_messages=50)
    assert span == (50 * MS, 50 * MS, 1)
    with pytest.raises(InputError, match="ends before it starts"):
        locate_losses(t, [(5, 4, 1)], t_first_bag=0, t_last_bag=1, n_messages=2)


def test_bag_losses_places_damaged_chunks_and_bad_packets_not_seq_gaps():
    t = stream([(30, 42), (70, 72)])
    report = SimpleNamespace(
        t_first_ns=OFFSET, t_last_ns=98 * MS + OFFSET, n_messages=50, n_lost=3,
        lost=[SimpleNamespace(start_ns=30 * MS + OFFSET, end_ns=40 * MS + OFFSET, messages=6,
                              offset=1234)],
        bad_packets=[SimpleNamespace(index=35, seq=35)])  # message 35: 70 ms
    spans, unplaced = bag_losses(t, report)
    assert unplaced == 3
    assert spans == [(int(29.9 * MS) + 1, 42 * MS, 6), (int(69.9 * MS) + 1, 72 * MS, 1)]
    # the windows they fall in carry them (10 ms windows)
    ev = Events.from_arrays(np.zeros(t.size), np.zeros(t.size), t, np.zeros(t.size))
    windows, rep = cut_windows(ev, 0.01, losses=spans)
    lost = {w.start_ns // MS: (w.lost_packets, w.lost_ns) for w in windows if w.lost_packets}
    assert lost == {20: (6, 100_000 - 1), 40: (6, 2 * MS), 60: (1, 100_000 - 1),
                    70: (1, 2 * MS)}
    assert 30 not in {w.start_ns // MS for w in windows}  # no events left: no window
    assert rep.lost_packets == 7 and rep.lossy == 4
    assert bag_losses(t, SimpleNamespace(t_first_ns=None, t_last_ns=None, n_lost=2)) == ([], 2)


def test_seq_gaps_are_placed_and_a_damaged_chunks_own_gap_counted_once():
    t = stream([(30, 42), (60, 64)])
    chunk = SimpleNamespace(start_ns=30 * MS + OFFSET, end_ns=40 * MS + OFFSET, messages=6,
                            offset=1)
    report = SimpleNamespace(t_first_ns=OFFSET, t_last_ns=98 * MS + OFFSET, n_messages=44,
                             n_lost=8, lost=[chunk], bad_packets=[])
    gaps = [(30 * MS + OFFSET, 40 * MS + OFFSET, 6),   # the chunk's messages, again
            (60 * MS + OFFSET, 62 * MS + OFFSET, 2)]   # a gap of its own
    spans, unplaced = bag_losses(t, report, gaps)
    assert unplaced == 0
    assert spans == [(int(29.9 * MS) + 1, 42 * MS, 6), (int(59.9 * MS) + 1, 64 * MS, 2)]
    # without the gaps' times, the seq-gap packets cannot be placed
    assert bag_losses(t, report)[1] == 8
