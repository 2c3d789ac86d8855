"""Tests of cm_bnb_ros.pipeline.windows: alignment, gaps, time resets, late packets, the cap, and
the streaming property (a stream cut in packets gives the windows of the events in one go)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.core.model.problem import subsample_indices
from cm_bnb_ros.pipeline.windows import FLAGS, Window, WindowCutter, WindowReport, cut_windows

HYP = settings(max_examples=60, deadline=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
MS = 1_000_000  # ns


def ev(t, x=None) -> Events:
    """Events at times ``t`` (ns); ``x`` defaults to the event's position (to trace it)."""
    t = np.asarray(t, np.int64)
    n = t.size
    x = np.arange(n) % 65536 if x is None else x
    return Events.from_arrays(x, np.zeros(n), t, np.arange(n) % 2)


def split(e: Events, cuts) -> list[Events]:
    b = [0, *sorted(cuts), len(e)]
    return [e[b[i]:b[i + 1]] for i in range(len(b) - 1)]


def stream(cutter: WindowCutter, packets, frame_id: str = "") -> list[Window]:
    out: list[Window] = []
    for p in packets:
        out.extend(cutter.push(p, frame_id))
    return out + cutter.flush()


def check_invariants(wins: list[Window], rep: WindowReport) -> None:
    for w in wins:
        assert len(w.events) > 0
        assert np.all(w.events.t >= w.start_ns) and np.all(w.events.t < w.end_ns)
        assert w.flags <= set(FLAGS)
    assert [w.index for w in wins] == list(range(len(wins)))
    assert rep.windows == len(wins)
    assert rep.events_windowed == sum(w.n_total for w in wins)
    assert rep.events_used == sum(w.n_events for w in wins)


# =================================================================== parameters / input
@pytest.mark.parametrize("kw, what", [
    (dict(duration_s=0), "duration_s"), (dict(duration_s=-0.01), "duration_s"),
    (dict(duration_s=float("nan")), "duration_s"), (dict(duration_s="0.01"), "duration_s"),
    (dict(duration_s=True), "duration_s"), (dict(duration_s=1e-12), "shorter than 1 ns"),
    (dict(count=0), "count"), (dict(count=-3), "count"), (dict(count=2.5), "count"),
    (dict(count=True), "count"), (dict(max_events=0), "max_events"),
    (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"), (dict(max_gap_s=0), "max_gap_s"),
    (dict(max_gap_s=float("inf")), "max_gap_s"), (dict(reset_s=-1.0), "reset_s"),
])
def test_bad_parameters_raise_config_error(kw, what) -> None:
    with pytest.raises(ConfigError, match=what) as exc:
        WindowCutter(**kw)
    if "shorter" not in what:  # the shared checks: keyed by the parameter, with its value
        assert exc.value.key == what and f"got {next(iter(kw.values()))!r}" in str(exc.value)


def test_push_rejects_non_events_and_bad_frame_id() -> None:
    c = WindowCutter(0.01)
    with pytest.raises(InputError, match="expects Events"):
        c.push(np.arange(5))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="frame_id"):
        c.push(ev([1, 2]), frame_id=3)  # type: ignore[arg-type]
    assert c.push(Events.empty()) == [] and c.report.events_in == 0
    with pytest.raises(InputError, match="expects Events"):
        cut_windows([ev([1]), "not events"])  # type: ignore[list-item]


# ======================================================================== duration mode
def test_windows_align_to_first_event_and_cut_across_packets() -> None:
    t0 = 5_000_000_123
    t = t0 + np.array([0, 3, 9, 10, 14, 19, 20, 29, 31]) * MS
    e = ev(t)
    c = WindowCutter(0.01)
    got = c.push(e[:4], "cam") + c.push(e[4:6], "cam")
    assert [w.start_ns for w in got] == [t0]  # window 1 is complete only at t = t0 + 20 ms
    got += c.push(e[6:], "cam") + c.flush()
    assert [(w.start_ns - t0, w.end_ns - t0) for w in got] == [
        (0, 10 * MS), (10 * MS, 20 * MS), (20 * MS, 30 * MS), (30 * MS, 40 * MS)]
    assert [w.events.x.tolist() for w in got] == [[0, 1, 2], [3, 4, 5], [6, 7], [8]]
    assert [w.flags for w in got] == [frozenset()] * 3 + [frozenset({"partial"})]
    assert all(w.frame_id == "cam" and w.epoch == 1 and not w.capped for w in got)
    w = got[0]
    assert w.t_rel_s().dtype == np.float64
    np.testing.assert_array_equal(w.t_rel_s(), [0.0, 0.003, 0.009])
    assert w.stamp_ns == t0 + 5 * MS and w.duration_s == pytest.approx(0.01)
    assert w.n_events == w.n_total == 3 and "n=3/3" in repr(w)
    check_invariants(got, c.report)


def test_empty_windows_are_skipped_counted_and_flagged() -> None:
    t = np.array([0, 1, 45, 46, 51]) * MS
    wins, rep = cut_windows(ev(t), 0.01)
    assert [w.start_ns // MS for w in wins] == [0, 40, 50]
    assert rep.empty_skipped == 3  # slots 10, 20, 30 ms
    assert [w.flags for w in wins] == [frozenset(), frozenset({"gap_before"}),
                                       frozenset({"partial"})]
    assert "3 empty windows skipped" in rep.summary()
    check_invariants(wins, rep)


def test_time_going_backwards_starts_a_new_epoch_never_mixing_windows() -> None:
    a = np.array([100, 103, 108, 112]) * MS          # first pass of a looping bag
    b = np.array([0, 4, 11, 12]) * MS                # time jumps back 112 ms
    c = WindowCutter(0.01)
    wins = stream(c, [ev(a), ev(b, x=np.arange(10, 14))])
    assert [(w.start_ns // MS, w.epoch) for w in wins] == [(100, 1), (110, 1), (0, 2), (10, 2)]
    assert [w.events.x.tolist() for w in wins] == [[0, 1, 2], [3], [10, 11], [12, 13]]
    assert "partial" in wins[1].flags  # cut short by the reset
    assert wins[2].flags == frozenset({"after_time_reset"})
    rep = c.report
    assert rep.time_resets == 1 and rep.late_dropped == 0
    assert any("time went backwards by 0.112 s" in n for n in rep.notes)
    check_invariants(wins, rep)


def test_late_packet_within_the_previous_window_is_dropped_and_reported() -> None:
    c = WindowCutter(0.01)
    out = c.push(ev(np.array([0, 5, 12]) * MS))           # window [10, 20) open
    late = ev(np.array([7, 9]) * MS, x=[50, 51])          # older than 10 ms, within [0, 10)
    out += c.push(late)
    out += c.push(ev(np.array([15, 21]) * MS, x=[60, 61]))
    out += c.flush()
    assert [w.events.x.tolist() for w in out] == [[0, 1], [2, 60], [61]]
    assert all(50 not in w.events.x for w in out)
    rep = c.report
    assert rep.late_dropped == 2 and rep.time_resets == 0
    assert rep.events_in == rep.events_windowed + rep.late_dropped == 7
    assert any("packet 2: 2 late" in n for n in rep.notes)
    assert "2 late/out-of-order events dropped" in rep.summary()
    check_invariants(out, rep)


def test_reset_threshold_is_one_window_by_default_and_settable() -> None:
    t = np.array([0, 25, 14]) * MS   # 14 ms: 6 ms into the previous slot [10, 20): late
    wins, rep = cut_windows(ev(t), 0.01)
    assert rep.late_dropped == 1 and rep.time_resets == 0
    t = np.array([0, 25, 9]) * MS    # 9 ms: before the previous slot: a reset
    wins, rep = cut_windows(ev(t), 0.01)
    assert rep.late_dropped == 0 and rep.time_resets == 1
    assert [w.epoch for w in wins] == [1, 1, 2]
    wins, rep = cut_windows(ev(t), 0.01, reset_s=0.5)   # a 16 ms step back is now late
    assert rep.late_dropped == 1 and rep.time_resets == 0


def test_gap_longer_than_max_gap_realigns() -> None:
    t = np.array([0, 3, 2503, 2504, 2517]) * MS
    wins, rep = cut_windows(ev(t), 0.01, max_gap_s=1.0)
    assert [w.start_ns // MS for w in wins] == [0, 2503, 2513]   # aligned to 2503 ms
    assert wins[0].flags == frozenset() and wins[1].flags == frozenset({"after_gap"})
    assert rep.forward_gaps == 1 and rep.empty_skipped == 0
    assert [w.epoch for w in wins] == [1, 2, 2]
    assert any("no events for 2.5 s" in n for n in rep.notes)
    wins, rep = cut_windows(ev(t), 0.01, max_gap_s=None)          # keep the alignment
    assert [w.start_ns // MS for w in wins] == [0, 2500, 2510]
    assert rep.forward_gaps == 0 and rep.empty_skipped == 249
    assert "gap_before" in wins[1].flags


def test_unsorted_events_inside_a_window_are_kept() -> None:
    t = np.array([1, 5, 2, 8, 3, 12]) * MS
    wins, rep = cut_windows(ev(t), 0.01)
    assert wins[0].events.x.tolist() == [0, 1, 2, 3, 4] and rep.late_dropped == 0
    assert wins[0].start_ns == 1 * MS
    wins, rep = cut_windows(ev(t[1:]), 0.01)   # aligned to 5 ms: 2 and 3 ms are late
    assert wins[0].events.x.tolist() == [0, 2, 4] and rep.late_dropped == 2


def test_frame_id_is_that_of_the_opening_packet_and_flush_allows_reuse() -> None:
    c = WindowCutter(0.01)
    out = c.push(ev([0, 1 * MS]), "a") + c.push(ev([2 * MS, 11 * MS]), "b")
    assert [w.frame_id for w in out] == ["a"]
    out += c.flush()
    assert out[-1].frame_id == "b" and c.pending == 0
    out += c.push(ev([0, 1]), "c") + c.flush()   # time is back at 0: a fresh stream, no reset
    assert out[-1].index == 2 and out[-1].epoch == 2 and out[-1].start_ns == 0
    assert "after_time_reset" not in out[-1].flags and c.report.time_resets == 0


# =========================================================================== count mode
def test_count_windows() -> None:
    t = np.arange(10) * MS
    c = WindowCutter(count=4)
    wins = stream(c, split(ev(t), [3, 5]))
    assert [w.events.x.tolist() for w in wins] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert [(w.start_ns, w.end_ns) for w in wins] == [(0, 3 * MS + 1), (4 * MS, 7 * MS + 1),
                                                      (8 * MS, 9 * MS + 1)]
    assert [w.flags for w in wins] == [frozenset(), frozenset(), frozenset({"partial"})]
    check_invariants(wins, c.report)
    wins, _ = cut_windows(ev(t), count=1)
    assert [w.n_events for w in wins] == [1] * 10 and not any(w.flags for w in wins)


def test_count_windows_late_reset_and_gap() -> None:
    t = np.array([20, 21, 22, 23, 24, 21, 25, 26, 0, 1, 2000, 2001]) * MS
    #             w0 ------- | w1 -- | late | w1 | w2 | reset | gap (> 1 s)
    wins, rep = cut_windows(ev(t), 0.01, count=3)
    assert [w.events.x.tolist() for w in wins] == [[0, 1, 2], [3, 4, 6], [7], [8, 9],
                                                   [10, 11]]
    assert rep.late_dropped == 1 and rep.time_resets == 1 and rep.forward_gaps == 1
    assert wins[2].flags == frozenset({"partial"})
    assert wins[3].flags == frozenset({"after_time_reset", "partial"})
    assert wins[4].flags == frozenset({"after_gap", "partial"})
    check_invariants(wins, rep)


# ================================================================================= cap
def test_cap_subsamples_with_fixed_seed() -> None:
    t = np.sort(np.random.default_rng(1).integers(0, 30 * MS, 500))
    e = ev(t)
    full, _ = cut_windows(e, 0.01)
    wins, rep = cut_windows(e, 0.01, max_events=50, seed=7)
    for f, w in zip(full, wins, strict=True):
        assert w.n_total == f.n_total and w.n_events == min(50, f.n_total)
        assert w.capped == (f.n_total > 50)
        keep = subsample_indices(f.n_total, 50, 7 + w.index)  # the one rule, window k: seed + k
        assert w.events.equals(f.events[keep])
        assert np.all(np.diff(w.events.x.astype(int)) > 0)   # arrival order kept
    assert rep.capped == sum(w.capped for w in wins) >= 2
    assert rep.events_used == sum(w.n_events for w in wins) < rep.events_windowed
    again, _ = cut_windows(e, 0.01, max_events=50, seed=7)
    assert all(a.equals(b) for a, b in zip(again, wins, strict=True))
    other, _ = cut_windows(e, 0.01, max_events=50, seed=8)
    assert not all(a.equals(b) for a, b in zip(other, wins, strict=True))


def test_capped_windows_over_many_packets_are_the_subsample_of_their_events() -> None:
    """A capped window is gathered from its packets' parts, never concatenated whole: the
    same events as subsampling the concatenation, for windows spanning 1 to 6 packets."""
    from cm_bnb_ros.core.model.problem import subsample_indices

    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 80 * MS, 4000))
    e = Events.from_arrays(rng.integers(0, 60000, 4000), rng.integers(0, 60000, 4000), t,
                           rng.integers(0, 2, 4000))
    full, _ = cut_windows(e, 0.01)
    sizes = [1, 7, 300, 13, 900, 2, 50, 5, 1500, 40, 4000]  # packets of varying sizes
    cuts = np.cumsum([0] + sizes)
    packets = [e[int(a):int(b)] for a, b in zip(cuts[:-1], cuts[1:]) if a < len(e)]
    c = WindowCutter(0.01, max_events=100, seed=11)
    wins = stream(c, packets)
    assert len(wins) == len(full) and sum(w.capped for w in wins) == len(wins)
    for f, w in zip(full, wins, strict=True):
        keep = subsample_indices(f.n_total, 100, 11 + w.index)
        assert w.n_total == f.n_total and w.events.equals(f.events[keep])
        for a in (w.events.x, w.events.y, w.events.t, w.events.p):
            assert a.flags.c_contiguous and a.flags.owndata  # its own arrays, not a view
    # the windows outlive the cutter's reused work arrays: pushing more changes nothing
    before = [w.events.t.copy() for w in wins]
    c.push(ev(np.arange(90, 200) * MS))
    assert all(np.array_equal(b, w.events.t) for b, w in zip(before, wins))


# ============================================================= streaming vs one go (property)
def reference(t: np.ndarray, d: int, count: int | None, reset: int, gap: int | None):
    """Plain per-event implementation of the module's rules: (start, end, idx, flags, epoch)."""
    wins: list[tuple[int, int, list[int], set[str], int]] = []
    have, epoch, late = False, 0, 0
    cur: dict | None = None
    t0 = k = floor = tlast = 0

    def close(partial: bool) -> None:
        nonlocal cur
        if cur is not None and cur["idx"]:
            fl = set(cur["flags"]) | ({"partial"} if partial else set())
            wins.append((cur["start"], cur["end"], cur["idx"], fl, cur["epoch"]))
        cur = None

    for i, ti in enumerate(int(v) for v in t):
        reason = None
        if have:
            if gap is not None and ti - tlast > gap:
                reason = "after_gap"
            elif ti < floor - reset:
                reason = "after_time_reset"
            elif ti < floor:
                late += 1
                continue
            if reason:
                close(partial=count is not None or ti < cur["end"] if cur else False)
                have = False
        if not have:
            have, epoch, t0, k, floor, tlast = True, epoch + 1, ti, 0, ti, ti
            cur = dict(start=ti, end=ti + (1 if count else d), idx=[], epoch=epoch,
                       flags={reason} if reason else set())
        if count:
            if cur is None:
                cur = dict(start=ti, end=ti + 1, idx=[], epoch=epoch, flags=set())
            cur["idx"].append(i)
            cur["start"], cur["end"] = min(cur["start"], ti), max(cur["end"], ti + 1)
            tlast = max(tlast, ti)
            if len(cur["idx"]) == count:
                floor = cur["end"] - 1
                close(partial=False)
        else:
            if ti >= cur["end"]:
                close(partial=False)
                k2 = (ti - t0) // d
                skipped = k2 - k - 1
                k, floor = k2, t0 + k2 * d
                cur = dict(start=floor, end=floor + d, idx=[], epoch=epoch,
                           flags={"gap_before"} if skipped > 0 else set())
            cur["idx"].append(i)
            tlast = max(tlast, ti)
    close(partial=True)
    return wins, late


@st.composite
def event_stream(draw):
    """Times with forward steps, small steps back (late), big steps back (resets), gaps."""
    n = draw(st.integers(1, 120))
    steps = draw(st.lists(st.one_of(
        st.integers(0, 3 * MS),                       # ordinary
        st.integers(-12 * MS, -1),                    # back: late or reset
        st.integers(-300 * MS, -20 * MS),             # a reset
        st.integers(900 * MS, 1500 * MS),             # a gap around max_gap_s
    ), min_size=n, max_size=n))
    t = 10**12 + np.cumsum(np.array(steps, np.int64))
    cuts = draw(st.lists(st.integers(0, n), max_size=8))
    mode = draw(st.sampled_from(["duration", "count"]))
    return t, cuts, mode


@HYP
@given(event_stream(), st.sampled_from([None, 5]))
def test_stream_equals_one_go_and_reference(data, max_events) -> None:
    t, cuts, mode = data
    e = ev(t)
    kw = dict(count=7) if mode == "count" else {}
    one, rep1 = cut_windows(e, 0.01, max_events=max_events, **kw)
    c = WindowCutter(0.01, max_events=max_events, **kw)
    streamed = stream(c, split(e, cuts), "cam")
    assert len(one) == len(streamed)
    for a, b in zip(one, streamed):
        assert a.frame_id == "" and b.frame_id == "cam"
        assert a.equals(Window(**{**b.__dict__, "frame_id": ""}))
    rep2 = c.report
    for f in ("events_in", "events_windowed", "events_used", "windows", "empty_skipped",
              "late_dropped", "time_resets", "forward_gaps", "capped", "partial"):
        assert getattr(rep1, f) == getattr(rep2, f), f
    assert rep1.events_in == rep1.events_windowed + rep1.late_dropped == len(e)
    check_invariants(one, rep1)
    # the kernel agrees with a plain per-event implementation of the documented rules
    ref, late = reference(t, 10 * MS, 7 if mode == "count" else None, 10 * MS, 1000 * MS)
    assert late == rep1.late_dropped
    assert [(s, en, fl, ep) for s, en, _, fl, ep in ref] == [
        (w.start_ns, w.end_ns, set(w.flags), w.epoch) for w in one]
    if max_events is None:
        assert [idx for _, _, idx, _, _ in ref] == [w.events.x.tolist() for w in one]


def test_report_summary_and_note_limit() -> None:
    rep = WindowReport()
    for i in range(60):
        rep.note(f"n{i}")
    assert len(rep.notes) == 50 and rep.notes_left_out == 10
    t = np.concatenate([np.arange(100, 120) * MS, np.arange(0, 20) * MS])  # one reset
    wins, rep = cut_windows(ev(t), 0.01, max_events=5)
    s = rep.summary()
    assert s.startswith(f"{len(wins)} windows, 40 of 40 events windowed")
    assert "1 time resets" in s and "windows capped" in s


# =================================================================================== loss
def test_packets_lost_before_a_packet_mark_the_span_between_its_neighbours():
    """``lost_before``: the lost packets' events lay between the latest accepted event and
    the packet's earliest; every window that span overlaps carries it (its packets, the
    time it covers of the window), flag "lost"; the others carry nothing."""
    c = WindowCutter(0.01)
    wins = c.push(ev([0, 2 * MS, 4 * MS]))
    wins += c.push(ev([23 * MS, 25 * MS, 31 * MS]), lost_before=3)  # 4 .. 23 ms lost
    wins += c.push(ev([45 * MS]))
    wins += c.flush()
    by = {(w.start_ns // MS): w for w in wins}
    assert sorted(by) == [0, 20, 30, 40]  # the 10-20 ms slot had no events left
    assert (by[0].lost_packets, by[0].lost_ns) == (3, 6 * MS)  # 4 .. 10 ms
    assert (by[20].lost_packets, by[20].lost_ns) == (3, 3 * MS)  # 20 .. 23 ms
    assert "lost" in by[0].flags and "lost" in by[20].flags
    for k in (30, 40):
        assert (by[k].lost_packets, by[k].lost_ns) == (0, 0) and "lost" not in by[k].flags
    rep = c.report
    assert (rep.lost_packets, rep.lossy) == (3, 2)
    assert "3 packets lost, 2 windows with lost events" in rep.summary()
    check_invariants(wins, rep)


def test_a_loss_reported_with_an_empty_packet_waits_for_the_next_events():
    c = WindowCutter(0.01)
    c.push(ev([MS, 2 * MS]))
    assert c.push(Events.empty(), lost_before=2) == []  # a skipped (undecodable) packet
    wins = c.push(ev([5 * MS, 12 * MS]), lost_before=1) + c.flush()
    assert (wins[0].lost_packets, wins[0].lost_ns) == (3, 3 * MS)  # 2 .. 5 ms
    assert wins[1].lost_packets == 0


def test_mark_loss_spans_union_and_a_loss_before_the_first_event():
    c = WindowCutter(0.01)
    c.mark_loss(3 * MS, 6 * MS, 2)
    c.mark_loss(5 * MS, 8 * MS, 1)   # overlapping: the union, 3 .. 8 ms, counted once
    c.mark_loss(15 * MS, 15 * MS, 4)  # no length: where it lies
    wins = c.push(ev([0, 9 * MS, 11 * MS, 19 * MS, 21 * MS])) + c.flush()
    assert [(w.lost_packets, w.lost_ns) for w in wins] == [(3, 5 * MS), (4, 0), (0, 0)]
    assert "lost" in wins[1].flags  # packets, though no time is known
    # lost before the first event: no span, the packets go to the first window
    first = WindowCutter(0.01)
    wins = first.push(ev([MS, 2 * MS]), lost_before=5) + first.flush()
    assert (wins[0].lost_packets, wins[0].lost_ns) == (5, 0)


def test_the_same_loss_gives_the_same_windows_however_the_stream_is_split():
    """Loss marked by a span gives the windows what ``lost_before`` at the packet after
    it gives (the span between its neighbours), in one go or in packets."""
    e = ev(np.array([0, 3, 6, 9, 30, 33, 41, 52]) * MS)
    whole = WindowCutter(0.01)
    whole.mark_loss(9 * MS, 30 * MS, 2)
    a = whole.push(e) + whole.flush()
    parts = WindowCutter(0.01)
    b = parts.push(e[:4]) + parts.push(e[4:], lost_before=2) + parts.flush()
    assert (a[0].lost_packets, a[0].lost_ns) == (2, MS) and a[1].lost_packets == 0
    assert len(a) == len(b) and all(x.equals(y) for x, y in zip(a, b))


@pytest.mark.parametrize("call, match", [
    (lambda c: c.mark_loss(5, 4, 1), "start_ns <= end_ns"),
    (lambda c: c.mark_loss(1, 4, -1), "packets >= 0"),
    (lambda c: c.mark_loss(1.0, 4, 1), "start_ns must be an integer"),
    (lambda c: c.push(ev([1]), lost_before=-2), "lost_before must be an integer >= 0"),
    (lambda c: c.push(ev([1]), lost_before=1.5), "lost_before must be an integer >= 0"),
])
def test_loss_input_errors(call, match):
    with pytest.raises(InputError, match=match):
        call(WindowCutter(0.01))
