"""Numba kernels of the packet decoders (private; called from :mod:`cm_bnb_ros.io.decoders`).

Each kernel takes a contiguous ``uint16`` word array (the packet's little-endian bytes
viewed as words) and scalars, allocates its outputs itself (``_decode_libcaer_cmp`` after
a cheap counting pass that bounds the number of events, ``_decode_evt3`` with one slot
per word, grown where vector words need more) and returns them sliced to the decoded
length, plus an error code and the index of the offending word. Kernels never raise: the Python wrapper
turns the error code into a :class:`~cm_bnb_ros.errors.DecodeError`.

Error code ``-1`` means success; otherwise it is the offending word's 4-bit type code.
"""

from __future__ import annotations

import numpy as np

from cm_bnb_ros._numba import kernel

# Indices into the evt3 state vector (int64[8]); mirrored by decoders.Evt3State.
EVT3_TIME_HIGH = 0   # last TIME_HIGH payload (12 bits)
EVT3_TIME_LOW = 1    # last TIME_LOW payload (12 bits)
EVT3_ROLLOVERS = 2   # number of 24-bit time wraps seen
EVT3_Y = 3           # current row (ADDR_Y)
EVT3_BASE_X = 4      # current vector base column (VECT_BASE_X, advanced by VECT_12/8)
EVT3_POL = 5         # current vector polarity (VECT_BASE_X)
EVT3_HAVE_HIGH = 6   # 1 once a TIME_HIGH has been seen
EVT3_HAVE_TIME = 7   # 1 once a TIME_LOW has followed a TIME_HIGH: events may be emitted
EVT3_STATE_SIZE = 8

# A new TIME_HIGH more than this far below the previous one is a 24-bit time wrap.
EVT3_ROLLOVER_MIN_DISTANCE = 10

# bit c set for the evt3 word types c decoded by selects: ADDR_Y (0), ADDR_X (2), TIME_LOW (6)
_PLAIN_CODES = (1 << 0x0) | (1 << 0x2) | (1 << 0x6)


@kernel
def _popcount16(v):
    c = 0
    while v:
        v &= v - 1
        c += 1
    return c


@kernel
def _grow(a, size, keep):
    """A new array of ``a``'s dtype, ``size`` long, holding ``a[:keep]``."""
    b = np.empty(size, a.dtype)
    b[:keep] = a[:keep]
    return b


@kernel
def _decode_evt3(words, width, height, time_base_ns, state):
    """Decode evt3 words; ``state`` (int64[8]) is read and updated in place.

    Returns (x u16, y u16, t i64 ns, p i8, trig_t i64, trig_edge u8, trig_id u8,
    n_dropped, err_code, err_index, ordered): ``ordered`` is 1 when the events' times do
    not decrease (then ``t[0]`` and ``t[-1]`` are their range; evt3 streams are in time
    order), else 0. ``width``/``height`` <= 0 disables the bounds check. On error the
    outputs are empty and ``state`` is unchanged.

    One pass over the words (no counting pass first). The three words of a plain event
    stream (ADDR_Y, ADDR_X, TIME_LOW) are told apart by one bit test and decoded without a
    branch between them: each updates the row, the time and a tentative output slot by
    selects, and the output count advances only for an ADDR_X that is kept (branches on
    the word type, mispredicted where a TIME_LOW breaks the Y/X alternation, cost more than
    the rest of the word's work); the slot is addressed by an unsigned index (no
    negative-index wraparound code). Every other word type takes the branch. The outputs
    are allocated with room for one event per word (``cap >= n + words left`` holds
    throughout: the tentative slot is always in bounds); a vector word grows them first
    if its bits could overflow that room.

    The loop stores two values per word: the event's column, row and polarity packed in
    one uint64 (``x | y << 16 | p << 32``) and its time. A second pass over the decoded
    events unpacks them into the returned arrays, of the decoded length (views of the
    larger buffers slowed the cutter's later concatenations and gathers by ~1 ms/Mev:
    bench/results/intake.md), and a third copies the times and finds whether they are in
    order. Both later passes are simple loops over arrays, and the word loop keeps fewer
    values live: 1.17-1.21x faster than four stores per word plus the order test in the
    word loop (bench/results/intake.md).
    """
    n_words = words.shape[0]
    cap = n_words + 1
    packed = np.empty(cap, np.uint64)  # x | y << 16 | p << 32
    ts = np.empty(cap, np.int64)
    cap_trig = 0
    tt = np.empty(0, np.int64)
    te = np.empty(0, np.uint8)
    ti = np.empty(0, np.uint8)

    time_high = state[EVT3_TIME_HIGH]
    time_low = state[EVT3_TIME_LOW]
    rollovers = state[EVT3_ROLLOVERS]
    cur_y = state[EVT3_Y]
    base_x = state[EVT3_BASE_X]
    pol = state[EVT3_POL]
    have_high = state[EVT3_HAVE_HIGH]
    have_time = state[EVT3_HAVE_TIME]
    # width/height <= 0: no bounds check (every coordinate is below 2**11 + 12)
    wlim = width if width > 0 and height > 0 else np.int64(1 << 30)
    hlim = height if width > 0 and height > 0 else np.int64(1 << 30)
    t_hi = (rollovers << 24) + (time_high << 12)  # the time's high part, us
    t_ns = time_base_ns + (t_hi + time_low) * 1000

    n = 0
    m = 0
    dropped = 0
    for i in range(n_words):
        w = np.int64(words[i])
        code = w >> 12
        if (_PLAIN_CODES >> code) & 1:  # ADDR_Y, ADDR_X, TIME_LOW (one test): selects
            is_x = np.int64(code == 0x2)
            is_y = code == 0x0
            is_tl = code == 0x6
            payload = w & 0x7FF
            cur_y = payload if is_y else cur_y
            time_low = (w & 0xFFF) if is_tl else time_low
            have_time = have_time | (np.int64(is_tl) & have_high)
            t_ns = time_base_ns + (t_hi + time_low) * 1000
            j = np.uint64(n)  # an unsigned index: no negative-index wraparound code
            packed[j] = np.uint64(payload | (cur_y << 16) | (((w >> 11) & 1) << 32))
            ts[j] = t_ns
            live = is_x & have_time
            inside = np.int64(payload < wlim) & np.int64(cur_y < hlim)
            keep = live & inside
            n += keep
            dropped += live - keep
        elif code == 0x3:  # VECT_BASE_X
            base_x = w & 0x7FF
            pol = (w >> 11) & 1
        elif code == 0x4 or code == 0x5:  # VECT_12 / VECT_8
            nbits = 12 if code == 0x4 else 8
            if have_time:
                need = n + nbits + (n_words - i)
                if need > cap:
                    cap = max(2 * cap, need)
                    packed = _grow(packed, cap, n)
                    ts = _grow(ts, cap, n)
                bits = w & ((1 << nbits) - 1)
                for b in range(nbits):
                    if (bits >> b) & 1:
                        x = base_x + b
                        if x >= wlim or cur_y >= hlim:
                            dropped += 1
                        else:
                            packed[n] = np.uint64(x | (cur_y << 16) | (pol << 32))
                            ts[n] = t_ns
                            n += 1
            base_x += nbits
        elif code == 0x8:  # TIME_HIGH
            th = w & 0xFFF
            if th + EVT3_ROLLOVER_MIN_DISTANCE < time_high:
                rollovers += 1
            time_high = th
            have_high = 1
            t_hi = (rollovers << 24) + (time_high << 12)
            t_ns = time_base_ns + (t_hi + time_low) * 1000
        elif code == 0xA:  # EXT_TRIGGER
            if have_time:
                if m == cap_trig:
                    cap_trig = max(16, 2 * cap_trig)
                    tt = _grow(tt, cap_trig, m)
                    te = _grow(te, cap_trig, m)
                    ti = _grow(ti, cap_trig, m)
                tt[m] = t_ns
                te[m] = w & 1
                ti[m] = (w >> 8) & 0xF
                m += 1
        elif code == 0x1 or code == 0x9 or code == 0xB or code == 0xC or code == 0xD:
            return (np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int64),
                    np.empty(0, np.int8), np.empty(0, np.int64), np.empty(0, np.uint8),
                    np.empty(0, np.uint8), 0, code, i, 0)
        # 0x7 CONTINUED_4, 0xE OTHERS, 0xF CONTINUED_12: ignored

    state[EVT3_TIME_HIGH] = time_high
    state[EVT3_TIME_LOW] = time_low
    state[EVT3_ROLLOVERS] = rollovers
    state[EVT3_Y] = cur_y
    state[EVT3_BASE_X] = base_x
    state[EVT3_POL] = pol
    state[EVT3_HAVE_HIGH] = have_high
    state[EVT3_HAVE_TIME] = have_time
    # arrays of the decoded length: the arrays a packet's events keep alive are no larger
    # than its events (the slots past n were never needed)
    xs = np.empty(n, np.uint16)
    ys = np.empty(n, np.uint16)
    ps = np.empty(n, np.int8)
    for k in range(n):
        v = packed[k]
        xs[k] = np.uint16(v & np.uint64(0xFFFF))
        ys[k] = np.uint16((v >> np.uint64(16)) & np.uint64(0xFFFF))
        ps[k] = np.int8((v >> np.uint64(32)) & np.uint64(1))
    t_out = np.empty(n, np.int64)
    back = np.int64(0)  # 1 once an event's time is below the one before it
    t_last = np.int64(-2**62)
    for k in range(n):
        tk = ts[k]
        t_out[k] = tk
        back |= np.int64(tk < t_last)
        t_last = tk
    return (xs, ys, t_out, ps, tt[:m].copy(), te[:m].copy(), ti[:m].copy(), dropped, -1, -1,
            1 - back)


@kernel
def _decode_libcaer_cmp(words, width, height, time_base_ns):
    """Decode libcaer_cmp words (time state starts at zero for every packet).

    Returns (x u16, y u16, t i64 ns, p i8, n_dropped, err_code, err_index); codes above 5
    are invalid. ``width``/``height`` <= 0 disables the bounds check.
    """
    n_words = words.shape[0]
    cap = 0
    for i in range(n_words):
        w = np.int64(words[i])
        code = w >> 12
        if code == 0x3:
            cap += 1
        elif code == 0x5:
            cap += _popcount16(w & 0xFF)
        elif code > 0x5:
            return (np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int64),
                    np.empty(0, np.int8), 0, code, i)

    xs = np.empty(cap, np.uint16)
    ys = np.empty(cap, np.uint16)
    ts = np.empty(cap, np.int64)
    ps = np.empty(cap, np.int8)
    check = width > 0 and height > 0
    time_high = np.int64(0)
    time_low = np.int64(0)
    cur_x = np.int64(0)
    base_y = np.int64(0)
    pol = np.int64(0)
    t_ns = time_base_ns
    n = 0
    dropped = 0
    for i in range(n_words):
        w = np.int64(words[i])
        code = w >> 12
        if code == 0x0:  # TIME_HIGH
            time_high = w & 0xFFF
            t_ns = time_base_ns + ((time_high << 12) + time_low) * 1000
        elif code == 0x1:  # TIME_LOW
            time_low = w & 0xFFF
            t_ns = time_base_ns + ((time_high << 12) + time_low) * 1000
        elif code == 0x2:  # ADDR_X
            cur_x = w & 0x7FF
        elif code == 0x3:  # ADDR_Y: one event
            y = w & 0x7FF
            if check and (cur_x >= width or y >= height):
                dropped += 1
            else:
                xs[n] = cur_x
                ys[n] = y
                ts[n] = t_ns
                ps[n] = (w >> 11) & 1
                n += 1
        elif code == 0x4:  # VECT_BASE_Y
            base_y = w & 0x7FF
            pol = (w >> 11) & 1
        else:  # 0x5 VECT_8
            bits = w & 0xFF
            for b in range(8):
                if (bits >> b) & 1:
                    y = base_y + b
                    if check and (cur_x >= width or y >= height):
                        dropped += 1
                    else:
                        xs[n] = cur_x
                        ys[n] = y
                        ts[n] = t_ns
                        ps[n] = pol
                        n += 1
            base_y += 8
    return xs[:n], ys[:n], ts[:n], ps[:n], dropped, -1, -1
