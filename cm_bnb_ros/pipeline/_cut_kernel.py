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


@kernel
def _cut_kernel(t, count_mode, d, count, reset, max_gap, state, labels,
                c_start, c_end, c_flags, c_epoch, i_kind, i_t, i_tprev):
    """Assign each event of ``t`` (int64 ns, arrival order) to a window; see the module rules.

    ``labels[i]`` is -1 for a dropped (late) event, else the local number of its window:
    0 is the window open when the call starts (or the first one opened), and every window
    closed in the call increments it. Closed windows' start/end/flags/epoch go to
    ``c_*``; epoch changes (kind 1 forward gap, 2 time reset; new time; previous latest
    time) to ``i_*``. ``state`` is read and updated in place.

    Returns (n_closed, n_incidents, n_late, max_lateness_ns, n_empty_skipped).
    """
    n = t.shape[0]
    n_closed = 0
    n_inc = 0
    n_late = 0
    max_late = np.int64(0)
    n_empty = np.int64(0)
    lab = 0
    for i in range(n):
        ti = t[i]
        reason = 0
        if state[_HAVE] == 1:
            if max_gap >= 0 and ti - state[_TLAST] > max_gap:
                reason = 1
            elif ti < state[_FLOOR] - reset:
                reason = 2
            elif ti < state[_FLOOR]:
                labels[i] = -1
                n_late += 1
                late = state[_FLOOR] - ti
                if late > max_late:
                    max_late = late
                continue
            if reason != 0:
                i_kind[n_inc] = reason
                i_t[n_inc] = ti
                i_tprev[n_inc] = state[_TLAST]
                n_inc += 1
                if state[_OPEN] == 1:
                    fl = state[_WFLAGS]
                    if count_mode or ti < state[_END]:
                        fl |= _PARTIAL
                    c_start[n_closed] = state[_START]
                    c_end[n_closed] = state[_END]
                    c_flags[n_closed] = fl
                    c_epoch[n_closed] = state[_EPOCH]
                    n_closed += 1
                    lab += 1
                    state[_OPEN] = 0
                    state[_NOPEN] = 0
                state[_HAVE] = 0
        if state[_HAVE] == 0:
            # a new epoch, aligned to this event
            state[_HAVE] = 1
            state[_T0] = ti
            state[_K] = 0
            state[_FLOOR] = ti
            state[_TLAST] = ti
            state[_EPOCH] += 1
            state[_OPEN] = 1
            state[_NOPEN] = 0
            state[_WFLAGS] = _AFTER_GAP if reason == 1 else (_AFTER_RESET if reason == 2 else 0)
            state[_START] = ti
            state[_END] = ti + 1 if count_mode else ti + d
        if count_mode:
            if state[_OPEN] == 0:
                state[_OPEN] = 1
                state[_NOPEN] = 0
                state[_WFLAGS] = 0
                state[_START] = ti
                state[_END] = ti + 1
            labels[i] = lab
            state[_NOPEN] += 1
            if ti < state[_START]:
                state[_START] = ti
            if ti + 1 > state[_END]:
                state[_END] = ti + 1
            if ti > state[_TLAST]:
                state[_TLAST] = ti
            if state[_NOPEN] >= count:
                c_start[n_closed] = state[_START]
                c_end[n_closed] = state[_END]
                c_flags[n_closed] = state[_WFLAGS]
                c_epoch[n_closed] = state[_EPOCH]
                n_closed += 1
                lab += 1
                state[_OPEN] = 0
                state[_NOPEN] = 0
                state[_FLOOR] = state[_END] - 1
        else:
            if ti >= state[_END]:
                c_start[n_closed] = state[_START]
                c_end[n_closed] = state[_END]
                c_flags[n_closed] = state[_WFLAGS]
                c_epoch[n_closed] = state[_EPOCH]
                n_closed += 1
                lab += 1
                k2 = (ti - state[_T0]) // d
                skipped = k2 - state[_K] - 1
                n_empty += skipped
                state[_K] = k2
                state[_FLOOR] = state[_T0] + k2 * d
                state[_START] = state[_FLOOR]
                state[_END] = state[_FLOOR] + d
                state[_NOPEN] = 0
                state[_WFLAGS] = _GAP_BEFORE if skipped > 0 else 0
            labels[i] = lab
            state[_NOPEN] += 1
            if ti > state[_TLAST]:
                state[_TLAST] = ti
    return n_closed, n_inc, n_late, max_late, n_empty
