"""The window cutter's numba kernel and its state layout (private to
:mod:`cm_bnb_ros.pipeline.windows`, which validates its inputs and documents the rules).

The state vector is int64 (``_STATE_SIZE``,); times are int64 ns; flag bits are the
``_GAP_BEFORE`` ... ``_PARTIAL`` constants (:data:`_FLAG_BITS` names them).
"""

from __future__ import annotations

import numpy as np

from cm_bnb_ros._numba import kernel

_GAP_BEFORE = 1
_AFTER_GAP = 2
_AFTER_RESET = 4
_PARTIAL = 8
_FLAG_BITS = ((_GAP_BEFORE, "gap_before"), (_AFTER_GAP, "after_gap"),
              (_AFTER_RESET, "after_time_reset"), (_PARTIAL, "partial"))

# Cutter state vector (int64[11]).
_HAVE = 0    # an epoch is active
_T0 = 1      # epoch origin, ns
_K = 2       # slot of the open window (duration mode)
_FLOOR = 3   # earliest time the open window accepts, ns
_TLAST = 4   # latest accepted time of the epoch, ns
_OPEN = 5    # a window is open
_NOPEN = 6   # events in the open window
_WFLAGS = 7  # flag bits of the open window
_EPOCH = 8   # epoch number (1 for the first)
_START = 9   # open window start, ns
_END = 10    # open window end (exclusive), ns
_STATE_SIZE = 11

# Rows of the kernel's output array (int64 (_OUT_ROWS, n)).
_LABELS = 0    # per event: its window (local number), -1 if dropped
_C_START = 1   # per closed window: start, end, flag bits, epoch
_C_END = 2
_C_FLAGS = 3
_C_EPOCH = 4
_I_KIND = 5    # per incident: kind (1 gap, 2 reset), new time, previous latest time
_I_T = 6
_I_TPREV = 7
_OUT_ROWS = 8


@kernel
def _record_closed(c_start, c_end, c_flags, c_epoch, n_closed, start, end, flags, epoch):
    """Write closed window number ``n_closed`` (start, end, flag bits, epoch) to the ``c_*``
    rows; returns the new count."""
    c_start[n_closed] = start
    c_end[n_closed] = end
    c_flags[n_closed] = flags
    c_epoch[n_closed] = epoch
    return n_closed + 1


@kernel
def _cut_kernel(t, count_mode, d, count, reset, max_gap, state, out):
    """Assign each event of ``t`` (int64 ns, arrival order) to a window; see the module rules.

    ``out`` is int64 (_OUT_ROWS, >= len(t)), its rows (:data:`_LABELS` ...) written from
    column 0. ``labels[i]`` is -1 for a dropped (late) event, else the local number of its
    window: 0 is the window open when the call starts (or the first one opened), and every
    window closed in the call increments it. Closed windows' start/end/flags/epoch go to
    the ``c_*`` rows; epoch changes (kind 1 forward gap, 2 time reset; new time; previous
    latest time) to the ``i_*`` rows. ``state`` is read at the start and written back at
    the end (the loop keeps it in locals: the outputs could alias it, which would force a
    reload of every field per event).

    Returns (n_closed, n_incidents, n_late, max_lateness_ns, n_empty_skipped).
    """
    labels = out[_LABELS]
    c_start = out[_C_START]
    c_end = out[_C_END]
    c_flags = out[_C_FLAGS]
    c_epoch = out[_C_EPOCH]
    i_kind = out[_I_KIND]
    i_t = out[_I_T]
    i_tprev = out[_I_TPREV]
    have = state[_HAVE]
    t0 = state[_T0]
    k = state[_K]
    floor = state[_FLOOR]
    tlast = state[_TLAST]
    is_open = state[_OPEN]
    nopen = state[_NOPEN]
    wflags = state[_WFLAGS]
    epoch = state[_EPOCH]
    start = state[_START]
    end = state[_END]
    n = t.shape[0]
    n_closed = 0
    n_inc = 0
    n_late = 0
    max_late = np.int64(0)
    n_empty = np.int64(0)
    lab = 0
    i = -1
    while i + 1 < n:
        i += 1
        if have == 1 and not count_mode:
            # fast path (duration mode): the run of events that fall in the open window,
            # in order, without a gap; each is what the general rules below would do
            j = i
            while j < n:
                tj = t[j]
                if tj < floor or tj >= end or (max_gap >= 0 and tj - tlast > max_gap):
                    break
                labels[j] = lab
                if tj > tlast:
                    tlast = tj
                j += 1
            nopen += j - i
            if j == n:
                break
            i = j
        ti = t[i]
        reason = 0
        if have == 1:
            if max_gap >= 0 and ti - tlast > max_gap:
                reason = 1
            elif ti < floor - reset:
                reason = 2
            elif ti < floor:
                labels[i] = -1
                n_late += 1
                late = floor - ti
                if late > max_late:
                    max_late = late
                continue
            if reason != 0:
                i_kind[n_inc] = reason
                i_t[n_inc] = ti
                i_tprev[n_inc] = tlast
                n_inc += 1
                if is_open == 1:
                    fl = wflags
                    if count_mode or ti < end:
                        fl |= _PARTIAL
                    n_closed = _record_closed(c_start, c_end, c_flags, c_epoch, n_closed, start,
                                              end, fl, epoch)
                    lab += 1
                    is_open = 0
                    nopen = 0
                have = 0
        if have == 0:
            # a new epoch, aligned to this event
            have = 1
            t0 = ti
            k = 0
            floor = ti
            tlast = ti
            epoch += 1
            is_open = 1
            nopen = 0
            wflags = _AFTER_GAP if reason == 1 else (_AFTER_RESET if reason == 2 else 0)
            start = ti
            end = ti + 1 if count_mode else ti + d
        if count_mode:
            if is_open == 0:
                is_open = 1
                nopen = 0
                wflags = 0
                start = ti
                end = ti + 1
            labels[i] = lab
            nopen += 1
            if ti < start:
                start = ti
            if ti + 1 > end:
                end = ti + 1
            if ti > tlast:
                tlast = ti
            if nopen >= count:
                n_closed = _record_closed(c_start, c_end, c_flags, c_epoch, n_closed, start, end,
                                          wflags, epoch)
                lab += 1
                is_open = 0
                nopen = 0
                floor = end - 1
        else:
            if ti >= end:
                n_closed = _record_closed(c_start, c_end, c_flags, c_epoch, n_closed, start, end,
                                          wflags, epoch)
                lab += 1
                k2 = (ti - t0) // d
                skipped = k2 - k - 1
                n_empty += skipped
                k = k2
                floor = t0 + k2 * d
                start = floor
                end = floor + d
                nopen = 0
                wflags = _GAP_BEFORE if skipped > 0 else 0
            labels[i] = lab
            nopen += 1
            if ti > tlast:
                tlast = ti
    state[_HAVE] = have
    state[_T0] = t0
    state[_K] = k
    state[_FLOOR] = floor
    state[_TLAST] = tlast
    state[_OPEN] = is_open
    state[_NOPEN] = nopen
    state[_WFLAGS] = wflags
    state[_EPOCH] = epoch
    state[_START] = start
    state[_END] = end
    return n_closed, n_inc, n_late, max_late, n_empty


@kernel
def _gather_part(src_x, src_y, src_t, src_p, keep, base, out_x, out_y, out_t, out_p, lo, hi):
    """Copy the events ``keep[lo:hi] - base`` of one part (uint16 x, y; int64 t; int8 p)
    into ``out_*[lo:hi]`` (``keep`` int64, the window's sorted indices; ``base`` the
    part's offset in the window)."""
    for j in range(lo, hi):
        s = keep[j] - base
        out_x[j] = src_x[s]
        out_y[j] = src_y[s]
        out_t[j] = src_t[s]
        out_p[j] = src_p[s]
