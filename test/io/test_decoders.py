"""Tests of cm_bnb_ros.io.events, .decoders, .dvs and .stream on synthetic packets.

Each decoder is checked against a plain-Python reference decoder written here from the
format description (shared/notes/event-formats.md), on packets made by a tiny test encoder
and on random word streams. The upstream bag checksums are in bags/test_reading.py.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cm_bnb_ros.errors import DecodeError, InputError
from cm_bnb_ros.io.decoders import (
    DecodedPacket,
    Evt3State,
    decode_event_packet,
    decode_packet,
    warm_up,
)
from cm_bnb_ros.io.dvs import decode_dvs_event_array, decode_dvs_event_array_bytes
from cm_bnb_ros.io.events import Events, Triggers
from cm_bnb_ros.io.stream import PacketDecoder

HYP = settings(max_examples=60, deadline=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    warm_up()


# =============================================================== reference decoders
def ref_evt3(words: np.ndarray, width: int, height: int, time_base: int = 0,
             state: dict | None = None) -> tuple[list, list, int, dict]:
    """Plain-Python evt3 decoder: returns (events list, triggers list, dropped, state)."""
    s = dict(th=0, tl=0, roll=0, y=0, bx=0, pol=0, have_th=False, valid=False)
    if state:
        s.update(state)
    evs, trig, dropped = [], [], 0

    def now() -> int:
        return time_base + ((s["roll"] << 24) + (s["th"] << 12) + s["tl"]) * 1000

    def emit(x: int, p: int) -> None:
        nonlocal dropped
        if width > 0 and height > 0 and (x >= width or s["y"] >= height):
            dropped += 1
        else:
            evs.append((x, s["y"], now(), p))

    for w in (int(v) for v in words):
        code, pl = w >> 12, w & 0xFFF
        if code in (0x1, 0x9, 0xB, 0xC, 0xD):
            raise ValueError(code)
        if code == 0x0:
            s["y"] = pl & 0x7FF
        elif code == 0x2:
            if s["valid"]:
                emit(pl & 0x7FF, (pl >> 11) & 1)
        elif code == 0x3:
            s["bx"], s["pol"] = pl & 0x7FF, (pl >> 11) & 1
        elif code in (0x4, 0x5):
            n = 12 if code == 0x4 else 8
            if s["valid"]:
                for i in range(n):
                    if pl >> i & 1:
                        emit(s["bx"] + i, s["pol"])
            s["bx"] += n
        elif code == 0x6:
            s["tl"] = pl
            if s["have_th"]:
                s["valid"] = True
        elif code == 0x8:
            if pl + 10 < s["th"]:
                s["roll"] += 1
            s["th"] = pl
            s["have_th"] = True
        elif code == 0xA:
            if s["valid"]:
                trig.append((now(), pl & 1, (pl >> 8) & 0xF))
    return evs, trig, dropped, s


def ref_libcaer_cmp(words: np.ndarray, width: int, height: int,
                    time_base: int) -> tuple[list, int]:
    th = tl = x = by = pol = 0
    evs, dropped = [], 0

    def emit(yy: int, p: int) -> None:
        nonlocal dropped
        if x >= width or yy >= height:
            dropped += 1
        else:
            evs.append((x, yy, time_base + ((th << 12) + tl) * 1000, p))

    for w in (int(v) for v in words):
        code, pl = w >> 12, w & 0xFFF
        if code > 5:
            raise ValueError(code)
        if code == 0:
            th = pl
        elif code == 1:
            tl = pl
        elif code == 2:
            x = pl & 0x7FF
        elif code == 3:
            emit(pl & 0x7FF, (pl >> 11) & 1)
        elif code == 4:
            by, pol = pl & 0x7FF, (pl >> 11) & 1
        else:
            for i in range(8):
                if pl >> i & 1:
                    emit(by + i, pol)
            by += 8
    return evs, dropped


def ref_libcaer(data: bytes, time_base: int) -> list[tuple[int, int, int, int]]:
    out, wraps, last = [], 0, None
    for i in range(0, len(data), 8):
        d = int.from_bytes(data[i:i + 4], "little")
        ts = int.from_bytes(data[i + 4:i + 8], "little", signed=True)
        if last is not None and ts < last:
            wraps += 1
        last = ts
        out.append(((d >> 17) & 0x7FFF, (d >> 2) & 0x7FFF,
                    time_base + 1000 * (ts + wraps * 2**31), (d >> 1) & 1))
    return out


def ref_mono(data: bytes, time_base: int) -> list[tuple[int, int, int, int]]:
    out = []
    for i in range(0, len(data), 8):
        v = int.from_bytes(data[i:i + 8], "little")
        out.append(((v >> 32) & 0xFFFF, (v >> 48) & 0x7FFF, time_base + (v & 0xFFFFFFFF), v >> 63))
    return out


def as_tuples(ev: Events) -> list[tuple[int, int, int, int]]:
    return list(zip(ev.x.tolist(), ev.y.tolist(), ev.t.tolist(), ev.p.tolist()))


# ===================================================================== test encoders
def enc_evt3(events: list, triggers: Sequence = (), vectors: bool = False) -> np.ndarray:
    """Encode (t_us, x, y, p) events (sorted by t) and (t_us, edge, id) triggers as evt3.

    Writes TIME_HIGH / TIME_LOW when they change, ADDR_Y when y changes, then ADDR_X; with
    ``vectors`` runs of events with equal (t, y, p) become VECT_BASE_X + VECT_12/VECT_8.
    Also sprinkles ignored words (CONTINUED_4, OTHERS, CONTINUED_12).
    """
    words = []
    cur = dict(th=None, tl=None, y=None)
    items = sorted([(t, 0, e) for t, *e in events] + [(t, 1, e) for t, *e in triggers],
                   key=lambda a: (a[0], a[1]))

    def set_time(t: int) -> None:
        th, tl = (t >> 12) & 0xFFF, t & 0xFFF
        if th != cur["th"]:
            words.append(0x8000 | th)
            cur["th"], cur["tl"] = th, None
            words.append(0x7000 | 0x123)  # CONTINUED_4: ignored
        if tl != cur["tl"]:
            words.append(0x6000 | tl)
            cur["tl"] = tl

    i = 0
    while i < len(items):
        t, kind, e = items[i]
        set_time(t)
        if kind == 1:
            edge, tid = e
            words.append(0xA000 | (tid << 8) | edge)
            words.append(0xE000 | 0x0ABC)  # OTHERS: ignored
            i += 1
            continue
        x, y, p = e
        if y != cur["y"]:
            words.append(0x0000 | y)
            cur["y"] = y
        if not vectors:
            words.append(0x2000 | (p << 11) | x)
            i += 1
            continue
        # collect a run with equal t, y, p
        j = i
        xs = []
        while j < len(items) and items[j][1] == 0 and items[j][0] == t \
                and items[j][2][1] == y and items[j][2][2] == p:
            xs.append(items[j][2][0])
            j += 1
        base = min(xs)
        span = max(xs) - base + 1
        words.append(0x3000 | (p << 11) | base)
        bits = sum(1 << (xx - base) for xx in set(xs))
        off = 0
        while off < span:
            if span - off > 8:
                words.append(0x4000 | ((bits >> off) & 0xFFF))
                off += 12
            else:
                words.append(0x5000 | ((bits >> off) & 0xFF))
                off += 8
        words.append(0xF000 | 0x0FFF)  # CONTINUED_12: ignored
        i = j
    return np.array(words, np.uint16)


def enc_libcaer_cmp(events: list, t0_us: int) -> np.ndarray:
    """Encode (t_us, x, y, p) events (t sorted, t >= t0_us) as libcaer_cmp words."""
    words = []
    th = tl = x = 0
    for t, ex, ey, p in events:
        dt = t - t0_us
        if (dt >> 12) != th:
            th = dt >> 12
            words.append(0x0000 | th)
        if (dt & 0xFFF) != tl:
            tl = dt & 0xFFF
            words.append(0x1000 | tl)
        if ex != x:
            x = ex
            words.append(0x2000 | x)
        words.append(0x3000 | (p << 11) | ey)
    return np.array(words, np.uint16)


def enc_libcaer(events: list) -> bytes:
    """(ts_us, x, y, p) with 0 <= ts_us < 2**31 -> libcaer bytes."""
    raw = np.zeros((len(events), 2), np.uint32)
    for k, (ts, x, y, p) in enumerate(events):
        raw[k, 0] = (x << 17) | (y << 2) | (p << 1) | 1
        raw[k, 1] = ts
    return raw.astype("<u4").tobytes()


def enc_mono(events: list) -> bytes:
    """(dt_ns, x, y, p) -> mono bytes."""
    vals = [(p << 63) | (y << 48) | (x << 32) | dt for dt, x, y, p in events]
    return np.array(vals, np.uint64).astype("<u8").tobytes()


def evt3_events(draw_list: list) -> list[tuple[int, int, int, int]]:
    """Sorted (t_us, x, y, p) list from hypothesis tuples (dt, x, y, p)."""
    t = 1_000
    out = []
    for dt, x, y, p in draw_list:
        t += dt
        out.append((t, x, y, p))
    return out


# ============================================================================ Events
def test_events_container_basics() -> None:
    a = Events.from_arrays([1, 2], [3, 4], [10, 20], [True, False])
    b = Events.from_arrays(np.array([5.0]), [6], [30], [-1])
    c = Events.concatenate([a, Events.empty(), b])
    assert len(c) == 3
    assert c.x.dtype == np.uint16 and c.y.dtype == np.uint16
    assert c.t.dtype == np.int64 and c.p.dtype == np.int8
    assert c.p.tolist() == [1, 0, 0]
    assert c[1:].equals(Events.from_arrays([2, 5], [4, 6], [20, 30], [0, 0]))
    assert len(c[c.p == 1]) == 1
    assert c.is_sorted() and c.duration_ns == 20
    assert len(Events.concatenate([])) == 0
    c.validate(width=6, height=7, require_sorted=True)
    with pytest.raises(InputError, match="width"):
        c.validate(width=5)
    with pytest.raises(InputError, match="sort"):
        Events.from_arrays([0, 0], [0, 0], [5, 1], [0, 1]).validate(require_sorted=True)
    assert Events.from_arrays([0, 0], [0, 0], [5, 1], [0, 1]).sorted_by_time().t.tolist() == [1, 5]


def test_events_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="dtype"):
        Events(np.zeros(2, np.int32), np.zeros(2, np.uint16), np.zeros(2, np.int64),
               np.zeros(2, np.int8))
    with pytest.raises(InputError, match="equal lengths"):
        Events(np.zeros(2, np.uint16), np.zeros(1, np.uint16), np.zeros(2, np.int64),
               np.zeros(2, np.int8))
    with pytest.raises(InputError, match="range|lie in"):
        Events.from_arrays([70000], [0], [0], [0])
    with pytest.raises(InputError, match="whole numbers"):
        Events.from_arrays([1.5], [0], [0], [0])
    with pytest.raises(InputError, match="polarity"):
        Events.from_arrays([1], [0], [0], [2])
    bad_p = Events(np.zeros(1, np.uint16), np.zeros(1, np.uint16), np.zeros(1, np.int64),
                   np.full(1, 3, np.int8))
    with pytest.raises(InputError, match="0 \\(OFF\\) or 1"):
        bad_p.validate()


def test_events_are_stored_contiguous() -> None:
    """A strided array is copied into a C-contiguous one (the kernels take the arrays as they
    are); a contiguous one is kept, not copied."""
    base = np.arange(12, dtype=np.uint16)
    t = np.arange(6, dtype=np.int64)
    p = np.zeros(6, np.int8)
    ev = Events(base[::2], base[1::2], t, p)
    assert all(getattr(ev, k).flags.c_contiguous for k in "xytp")
    assert ev.x.tolist() == [0, 2, 4, 6, 8, 10] and ev.y.tolist() == [1, 3, 5, 7, 9, 11]
    assert ev.t is t and ev.p is p


@pytest.mark.parametrize("index", [slice(1, 4), slice(None, 2), slice(4, 2), slice(None, None, 2),
                                   slice(5, 0, -2), np.array([0, 3, 5]),
                                   np.array([True, False, True, True, False, True])])
def test_events_selections_are_contiguous_views_or_copies(index) -> None:
    """Every selection is an :class:`Events` of the right dtypes, C-contiguous, of equal
    lengths, with the values numpy's indexing gives; a unit-step slice (the cutter's, built
    without the constructor's checks) shares the arrays' memory, the rest are copies."""
    base = Events.from_arrays([1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 11, 12], [0, 1, 2, 3, 4, 5],
                              [1, 0, 1, 1, 0, 0])
    sel = base[index]
    for k in "xytp":
        a, full = getattr(sel, k), getattr(base, k)
        assert a.dtype == full.dtype and a.ndim == 1 and a.flags.c_contiguous
        assert a.tolist() == full[index].tolist()
        unit = isinstance(index, slice) and index.step in (None, 1)
        assert np.shares_memory(a, full) == (unit and a.size > 0)
    assert len({len(getattr(sel, k)) for k in "xytp"}) == 1


# ============================================================================== evt3
@HYP
@given(st.lists(st.tuples(st.integers(0, 3000), st.integers(0, 99), st.integers(0, 49),
                          st.integers(0, 1)), max_size=200),
       st.lists(st.tuples(st.integers(0, 2**24 - 1), st.integers(0, 1), st.integers(0, 15)),
                max_size=5),
       st.booleans())
def test_evt3_roundtrip_encoder(evs: list, trigs: list, vectors: bool) -> None:
    events = evt3_events(evs)
    if vectors:  # a few simultaneous runs on one row so vectors are used
        events += [(events[-1][0] if events else 5000, x, 7, 1) for x in range(20, 45, 2)]
        # a vector word holds one bit per column: it cannot carry duplicate events
        events = sorted(set(events), key=lambda e: e[0])
    trigs = sorted(trigs)
    words = enc_evt3(events, trigs, vectors=vectors)
    res = decode_packet("evt3", words.tobytes(), 100, 50, 0)
    got = as_tuples(res.events)
    ref_ev, ref_tr, ref_drop, _ = ref_evt3(words, 100, 50)
    assert got == ref_ev
    assert res.n_dropped == ref_drop == 0
    # the encoder's events, as (x, y, t_ns, p), are all recovered (vector runs: per time
    # stamp as a set, since a run is emitted in column order)
    want = sorted((x, y, t * 1000, p) for t, x, y, p in events)
    assert sorted(got) == want
    assert list(zip(res.triggers.t.tolist(), res.triggers.edge.tolist(),
                    res.triggers.id.tolist())) == ref_tr
    assert sorted(ref_tr) == sorted((t * 1000, e, i) for t, e, i in trigs)


VALID_EVT3 = [0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0xA, 0xE, 0xF]
payload = st.one_of(st.integers(0, 90), st.integers(0, 0xFFF))


@HYP
@given(st.lists(st.tuples(st.sampled_from(VALID_EVT3), payload), max_size=400),
       st.integers(0, 400), st.integers(0, 10**12))
def test_evt3_random_words_match_reference_and_split(pairs: list, cut: int,
                                                     time_base: int) -> None:
    words = np.array([(c << 12) | v for c, v in pairs], np.uint16)
    ref_ev, ref_tr, ref_drop, ref_state = ref_evt3(words, 80, 60, time_base)
    res = decode_packet("evt3", words, 80, 60, time_base)
    assert as_tuples(res.events) == ref_ev
    assert res.n_dropped == ref_drop
    assert len(res.triggers) == len(ref_tr)
    # the same stream cut in two packets, with the state carried, decodes identically
    cut = min(cut, len(words))
    state = Evt3State()
    a = decode_packet("evt3", words[:cut], 80, 60, time_base, state=state)
    b = decode_packet("evt3", words[cut:], 80, 60, time_base, state=state)
    assert as_tuples(Events.concatenate([a.events, b.events])) == ref_ev
    assert a.n_dropped + b.n_dropped == ref_drop
    assert state.rollovers == ref_state["roll"] and state.y == ref_state["y"]
    assert state.base_x == ref_state["bx"] and state.have_time == ref_state["valid"]


def test_evt3_rollover_and_small_time_high_regressions() -> None:
    # events across the 24-bit wrap (16.777216 s) keep increasing times
    t0 = 2**24 - 5000
    events = [(t0 + 997 * k, k % 64, k % 32, k & 1) for k in range(12)]
    words = enc_evt3(events)
    state = Evt3State()
    ev = decode_event_packet("evt3", words.tobytes(), 64, 32, 0, state=state)
    assert ev.t.tolist() == [t * 1000 for t, *_ in events]
    assert state.rollovers == 1
    # a TIME_HIGH at most 10 below the previous one is not a wrap (time goes back)
    # (100 -> 90 is 10 below: no wrap; 90 -> 79 is 11 below: a wrap)
    w = np.array([0x8000 | 100, 0x6000, 0x2001, 0x8000 | 90, 0x2002, 0x8000 | 79, 0x2003],
                 np.uint16)
    ev = decode_event_packet("evt3", w, 10, 10, 0)
    assert ev.t.tolist() == [(100 << 12) * 1000, (90 << 12) * 1000,
                             ((1 << 24) + (79 << 12)) * 1000]


def test_evt3_nothing_before_time_high_then_low() -> None:
    w = np.array([0x0003, 0x2001,            # no time yet: dropped silently
                  0x6005, 0x2002,            # TIME_LOW without TIME_HIGH: still nothing
                  0x8001, 0x2003,            # TIME_HIGH alone: still nothing
                  0x6007, 0x2804],           # now valid: one ON event at x=4
                 np.uint16)
    res = decode_packet("evt3", w, 10, 10, 5)
    assert as_tuples(res.events) == [(4, 3, 5 + ((1 << 12) + 7) * 1000, 1)]
    assert res.n_dropped == 0


def test_evt3_drops_and_counts_out_of_sensor_events() -> None:
    w = np.array([0x8000, 0x6000, 0x0005, 0x2009, 0x200A, 0x0006, 0x2001,
                  0x3008, 0x4FFF], np.uint16)  # VECT_12 at x=8..19 on y=6
    res = decode_packet("evt3", w, 10, 6, 0)
    # x=9 y=5 kept; x=10 dropped; y=6 row is outside (height 6): 1 + 12 dropped
    assert as_tuples(res.events) == [(9, 5, 0, 0)]
    assert res.n_dropped == 1 + 1 + 12
    # width/height 0: no check
    assert len(decode_event_packet("evt3", w, 0, 0, 0)) == 15


def test_evt3_outputs_grow_past_one_event_per_word() -> None:
    """The single-pass evt3 kernel allocates one slot per word and grows where vector
    words emit more (12 per VECT_12, 8 per VECT_8) and where triggers come: a packet of
    only vectors (12x the words), of vectors among plain events, and 40 triggers, each
    equal to the reference decoder's output, split anywhere or not."""
    rng = np.random.default_rng(11)
    head = [0x8003, 0x6010, 0x0002, 0x3000]
    packets = [
        head + [0x4FFF] * 200,  # 2400 events from 204 words
        head + [int(v) for v in rng.choice([0x4FFF, 0x50FF, 0x2005, 0x0004, 0x3001, 0x6011], 3000)],
        head + [0xA001 | (k % 16) << 8 for k in range(40)] + [0x2003],
    ]
    for words in packets:
        w = np.array(words, np.uint16)
        evs, trig, dropped, _s = ref_evt3(w, 4000, 4000)
        res = decode_packet("evt3", w, 4000, 4000, 0)
        assert as_tuples(res.events) == evs and res.n_dropped == dropped
        assert list(zip(res.triggers.t.tolist(), res.triggers.edge.tolist(),
                        res.triggers.id.tolist())) == trig
        state = Evt3State()
        cut = len(words) // 3
        a = decode_packet("evt3", w[:cut], 4000, 4000, 0, state=state)
        b = decode_packet("evt3", w[cut:], 4000, 4000, 0, state=state)
        assert as_tuples(a.events) + as_tuples(b.events) == evs
    assert len(decode_packet("evt3", np.array(packets[0], np.uint16), 0, 0, 0).events) == 2400


def test_evt3_time_range_in_and_out_of_order() -> None:
    """t_range is (min, max) of the times whether the kernel found them in order (then
    taken from the ends) or not (a TIME_LOW going back: the full check's range)."""
    ordered = np.array([0x8001, 0x6005, 0x0001, 0x2001, 0x6007, 0x2002, 0x8002, 0x6000, 0x2003],
                       np.uint16)
    back = np.array([0x8001, 0x6009, 0x0001, 0x2001, 0x6003, 0x2002, 0x600A, 0x2003], np.uint16)
    for w in (ordered, back):
        res = decode_packet("evt3", w, 10, 10, 5000)
        t = res.events.t
        assert len(t) == 3 and res.t_range == (int(t.min()), int(t.max()))
    assert list(decode_packet("evt3", back, 10, 10, 0).events.t) == [4105000, 4099000, 4106000]
    assert decode_packet("evt3", np.array([0x8001, 0x6005], np.uint16), 10, 10, 0).t_range is None


@pytest.mark.parametrize("code", [0x1, 0x9, 0xB, 0xC, 0xD])
def test_evt3_invalid_word_type(code: int) -> None:
    w = np.array([0x8000, 0x6000, 0x2001, (code << 12) | 5, 0x2002], np.uint16)
    state = Evt3State()
    with pytest.raises(DecodeError) as ei:
        decode_packet("evt3", w, 10, 10, 0, topic="/cam/events", seq=42, state=state)
    msg = str(ei.value)
    assert "/cam/events" in msg and "seq 42" in msg and "byte offset 6" in msg
    assert f"0x{code:X}" in msg and "the packet is damaged" in msg
    assert "skip_bad" not in msg  # the command line reads these messages too
    assert state == Evt3State()  # the state is not touched by a rejected packet


def test_truncated_packets() -> None:
    with pytest.raises(DecodeError, match=r"/e seq 7: truncated evt3 .*byte offset 4"):
        decode_packet("evt3", b"\x00\x80\x00\x60\x01", 10, 10, 0, topic="/e", seq=7)
    with pytest.raises(DecodeError, match=r"truncated libcaer_cmp .*offset 2"):
        decode_packet("libcaer_cmp", b"\x00\x00\x01", 10, 10, 0)
    for enc in ("libcaer", "mono"):
        with pytest.raises(DecodeError, match=rf"truncated {enc} .*8-byte.*offset 8"):
            decode_packet(enc, bytes(13), 10, 10, 0, topic="/e", seq=1)


def test_unknown_encoding_and_big_endian() -> None:
    with pytest.raises(DecodeError, match=r"/x seq 3: unknown event encoding 'evt2'.*evt3"):
        decode_packet("evt2", b"", 10, 10, 0, topic="/x", seq=3)
    with pytest.raises(DecodeError, match=r"/x seq 4: big-endian .*byte offset 0"):
        decode_packet("evt3", b"\x00\x80", 10, 10, 0, is_bigendian=True, topic="/x", seq=4)
    with pytest.raises(DecodeError, match="time_base"):
        decode_packet("evt3", b"", 10, 10, 2**64 - 1)


def test_empty_packets() -> None:
    for enc in ("evt3", "libcaer_cmp", "libcaer", "mono"):
        res = decode_packet(enc, b"", 10, 10, 0)
        assert isinstance(res, DecodedPacket) and len(res.events) == 0


def test_unaligned_and_readonly_input() -> None:
    words = enc_evt3([(5000, 1, 2, 1), (6000, 3, 4, 0)])
    buf = b"\x00" + words.tobytes()
    arr = np.frombuffer(buf, np.uint8)[1:]  # read-only, odd address
    ev = decode_event_packet("evt3", arr, 10, 10, 0)
    assert as_tuples(ev) == [(1, 2, 5_000_000, 1), (3, 4, 6_000_000, 0)]


# ======================================================================= libcaer_cmp
@HYP
@given(st.lists(st.tuples(st.sampled_from([0, 1, 2, 3, 4, 5]), payload), max_size=400),
       st.integers(0, 2**62))
def test_libcaer_cmp_random_words_match_reference(pairs: list, time_base: int) -> None:
    words = np.array([(c << 12) | v for c, v in pairs], np.uint16)
    ref_ev, ref_drop = ref_libcaer_cmp(words, 70, 50, time_base)
    res = decode_packet("libcaer_cmp", words.tobytes(), 70, 50, time_base)
    assert as_tuples(res.events) == ref_ev
    assert res.n_dropped == ref_drop


@HYP
@given(st.lists(st.tuples(st.integers(0, 5000), st.integers(0, 345), st.integers(0, 259),
                          st.integers(0, 1)), min_size=1, max_size=200))
def test_libcaer_cmp_roundtrip_encoder(evs: list) -> None:
    t0 = 1_744_227_144_732_712
    events, t = [], t0
    for dt, x, y, p in evs:
        events.append((t, x, y, p))
        t += dt
    words = enc_libcaer_cmp(events, t0)
    ev = decode_event_packet("libcaer_cmp", words, 346, 260, t0 * 1000)
    assert as_tuples(ev) == [(x, y, t * 1000, p) for t, x, y, p in events]


def test_libcaer_cmp_vectors_and_invalid_word() -> None:
    w = np.array([0x0001, 0x1002, 0x2005, 0x4803, 0x5081, 0x5001], np.uint16)
    ev = decode_event_packet("libcaer_cmp", w, 20, 20, 1000)
    t = 1000 + ((1 << 12) + 2) * 1000
    assert as_tuples(ev) == [(5, 3, t, 1), (5, 10, t, 1), (5, 11, t, 1)]
    with pytest.raises(DecodeError, match=r"/d seq 9: invalid libcaer_cmp word type 0x6 "
                                          r"\(word 0x6001\) at byte offset 2"):
        decode_packet("libcaer_cmp", np.array([0x2001, 0x6001], np.uint16).tobytes(),
                      10, 10, 0, topic="/d", seq=9)


# =========================================================================== libcaer
def test_libcaer_against_reference_with_rollover() -> None:
    rng = np.random.default_rng(1)
    ts = (np.cumsum(rng.integers(0, 50_000_000, 200)) + 2**31 - 3_000_000_000) % 2**31
    ev_in = [(int(t), int(rng.integers(0, 700)), int(rng.integers(0, 500)),
              int(rng.integers(0, 2))) for t in ts]
    data = enc_libcaer(ev_in)
    tb = 1_702_306_974_272_224_018
    want = [e for e in ref_libcaer(data, tb) if e[0] < 640 and e[1] < 480]
    res = decode_packet("libcaer", data, 640, 480, tb)
    assert as_tuples(res.events) == want
    assert res.n_dropped == 200 - len(want) > 0
    assert np.all(np.diff(res.events.t) >= 0)  # the wraps were undone


# ============================================================================== mono
def test_mono_against_reference() -> None:
    rng = np.random.default_rng(2)
    ev_in = [(int(rng.integers(0, 2**32)), int(rng.integers(0, 700)),
              int(rng.integers(0, 500)), int(rng.integers(0, 2))) for _ in range(300)]
    data = enc_mono(ev_in)
    want = [e for e in ref_mono(data, 77) if e[0] < 640 and e[1] < 480]
    res = decode_packet("mono", np.frombuffer(data, np.uint8), 640, 480, 77)
    assert as_tuples(res.events) == want
    assert res.n_dropped == 300 - len(want)


# ========================================================================= dvs_msgs
def _dvs_msg(events: list, ros1: bool = False, width: int = 240,
             height: int = 180) -> SimpleNamespace:
    if ros1:
        mk = lambda s, n: SimpleNamespace(secs=s, nsecs=n)  # noqa: E731
    else:
        mk = lambda s, n: SimpleNamespace(sec=s, nanosec=n)  # noqa: E731
    return SimpleNamespace(
        header=SimpleNamespace(frame_id="dvs"), width=width, height=height,
        events=[SimpleNamespace(x=x, y=y, ts=mk(s, n), polarity=bool(p))
                for x, y, s, n, p in events])


@pytest.mark.parametrize("ros1", [False, True])
def test_dvs_event_array(ros1: bool) -> None:
    evs = [(1, 2, 1468940145, 999_999_999, 1), (239, 179, 1468940146, 0, 0),
           (240, 3, 1468940146, 5, 1), (4, 180, 1468940146, 6, 1)]
    ev = decode_dvs_event_array(_dvs_msg(evs, ros1))
    assert as_tuples(ev) == [(1, 2, 1468940145_999_999_999, 1),
                             (239, 179, 1468940146_000_000_000, 0)]
    d = PacketDecoder("/dvs/events")
    assert len(d.decode(_dvs_msg(evs, ros1))) == 2
    assert d.n_dropped == 2 and d.encodings == {"dvs"} and (d.width, d.height) == (240, 180)
    assert len(decode_dvs_event_array(_dvs_msg([], ros1))) == 0


def test_dvs_event_array_from_rosbags_types() -> None:
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    for store_id, ros1 in ((Stores.ROS2_JAZZY, False), (Stores.ROS1_NOETIC, True)):
        ts = get_typestore(store_id)
        register_event_types(ts, ros1=ros1)
        T = ts.types
        Time = T["builtin_interfaces/msg/Time"]
        hdr_kw = dict(stamp=Time(sec=1, nanosec=2), frame_id="dvs")
        if ros1:
            hdr_kw["seq"] = 3
        msg = T["dvs_msgs/msg/EventArray"](
            header=T["std_msgs/msg/Header"](**hdr_kw), height=180, width=240,
            events=[T["dvs_msgs/msg/Event"](x=5, y=6, ts=Time(sec=10, nanosec=20), polarity=True),
                    T["dvs_msgs/msg/Event"](x=7, y=8, ts=Time(sec=11, nanosec=0), polarity=False)])
        if ros1:
            raw = ts.serialize_ros1(msg, "dvs_msgs/msg/EventArray")
            back = ts.deserialize_ros1(raw, "dvs_msgs/msg/EventArray")
        else:
            raw = ts.serialize_cdr(msg, "dvs_msgs/msg/EventArray")
            back = ts.deserialize_cdr(raw, "dvs_msgs/msg/EventArray")
        want = [(5, 6, 10_000_000_020, 1), (7, 8, 11_000_000_000, 0)]
        assert as_tuples(decode_dvs_event_array(back)) == want
        res = decode_dvs_event_array_bytes(bytes(raw), ros1=ros1)
        assert as_tuples(res.events) == want and (res.width, res.height) == (240, 180)
        with pytest.raises(DecodeError, match="truncated dvs_msgs/EventArray"):
            decode_dvs_event_array_bytes(bytes(raw)[:-2], ros1=ros1, topic="/dvs", seq=3)
        if not ros1:
            be = b"\x00\x00" + bytes(raw)[2:]
            with pytest.raises(DecodeError, match="big-endian CDR"):
                decode_dvs_event_array_bytes(be, ros1=False)


def test_dvs_malformed() -> None:
    bad = SimpleNamespace(width=10, height=10, events=[SimpleNamespace(x=1, y=2, ts=3,
                                                                       polarity=True)])
    with pytest.raises(DecodeError, match="sec/nanosec"):
        decode_dvs_event_array(bad)
    neg = _dvs_msg([(1, 2, 3, -1, 0)])
    with pytest.raises(DecodeError, match="out of range"):
        decode_dvs_event_array(neg)


# ===================================================================== PacketDecoder
def _packet(words: np.ndarray, seq: int, encoding: str = "evt3", width: int = 100,
            height: int = 50, time_base: int = 0, big: bool = False) -> SimpleNamespace:
    return SimpleNamespace(header=SimpleNamespace(frame_id="cam"), height=height, width=width,
                           seq=seq, time_base=time_base, encoding=encoding,
                           is_bigendian=big, events=np.asarray(words, np.uint16).view(np.uint8))


def test_packet_decoder_stream_state_and_errors() -> None:
    events = evt3_events([(400, k % 100, k % 50, k & 1) for k in range(300)])
    words = enc_evt3(events, [(events[10][0], 1, 3)])
    chunks = np.array_split(words, 7)
    d = PacketDecoder("/ev", skip_bad=True)
    got = Events.concatenate([d.decode(_packet(c, 100 + i)) for i, c in enumerate(chunks)])
    assert as_tuples(got) == [(x, y, t * 1000, p) for t, x, y, p in events]
    assert d.n_messages == 7 and d.n_events == 300 and not d.errors and d.n_lost == 0
    assert len(d.triggers) == 1 and int(d.triggers.id[0]) == 3
    # a bad packet is recorded and skipped; a seq gap is counted
    bad = np.array([0x9000], np.uint16)
    assert len(d.decode(_packet(bad, 107))) == 0
    assert d.errors[0].seq == 107 and d.errors[0].index == 7 and "0x9" in d.errors[0].reason
    assert "skip_bad" not in d.errors[0].reason  # reported to command-line users as it is
    assert not d.state.have_time  # resynchronised after the bad packet
    d.decode(_packet(enc_evt3([(10**6, 1, 1, 1)]), 110))
    assert d.n_lost == 2
    with pytest.raises(DecodeError, match="big-endian"):
        PacketDecoder("/ev").decode(_packet(words, 1, big=True))
    with pytest.raises(DecodeError, match="not an event message"):
        PacketDecoder("/ev").decode(SimpleNamespace(header=None))
    strict = PacketDecoder("/ev", skip_bad=False)
    with pytest.raises(DecodeError, match="/ev seq 5") as ei:
        strict.decode(_packet(bad, 5))
    assert "PacketDecoder(skip_bad=True)" in str(ei.value)  # a Python caller: how to skip
    assert len(strict.errors) == 1


def test_packet_decoder_other_encodings() -> None:
    d = PacketDecoder("/ev")
    ev = d.decode(_packet(np.frombuffer(enc_mono([(5, 1, 2, 1)]), np.uint16), 0,
                          encoding="mono", time_base=10))
    assert as_tuples(ev) == [(1, 2, 15, 1)]
    ev = d.decode(_packet(enc_libcaer_cmp([(0, 3, 4, 0)], 0), 1, encoding="libcaer_cmp",
                          time_base=10))
    assert as_tuples(ev) == [(3, 4, 10, 0)]
    assert d.encodings == {"mono", "libcaer_cmp"}
    assert len(d.triggers) == 0 and isinstance(d.triggers, Triggers)


def test_evt3_stream_split_into_packets_equals_one_packet() -> None:
    """A large stream decoded packet by packet (state carried over) gives exactly the
    events of the same words decoded in one go."""
    rng = np.random.default_rng(3)
    n = 300_000
    t = np.sort(rng.integers(0, 3_000_000, n))
    events = list(zip(t.tolist(), rng.integers(0, 640, n).tolist(),
                      rng.integers(0, 480, n).tolist(), rng.integers(0, 2, n).tolist()))
    words = enc_evt3(events)
    packets = [c.tobytes() for c in np.array_split(words, 300)]
    state = Evt3State()
    parts = [decode_event_packet("evt3", p, 640, 480, 0, state=state) for p in packets]
    whole = decode_event_packet("evt3", words.tobytes(), 640, 480, 0, state=Evt3State())
    assert sum(len(p) for p in parts) == n == len(whole)
    assert Events.concatenate(parts).equals(whole)
