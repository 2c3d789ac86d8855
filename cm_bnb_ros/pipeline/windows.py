"""Cutting an event stream into solver windows (ROS-free, streaming).

:class:`WindowCutter` takes :class:`~cm_bnb_ros.io.events.Events` packets as they arrive
(``push``) and returns the :class:`Window` objects that are complete; ``flush`` returns the
last, unfinished one. :func:`cut_windows` does the same for events read in one go. Both
give the same windows for the same events, however the stream is split into packets.

Two kinds of windows:

* **fixed duration** (default, ``duration_s``): window ``k`` of an *epoch* covers
  ``[t0 + k*d, t0 + (k+1)*d)`` ns, where ``t0`` is the time of the epoch's first event. A
  window is complete (returned by ``push``) once an event at or after its end arrives.
  Slots without events are not emitted; they are counted (``WindowReport.empty_skipped``)
  and the next window carries the flag ``"gap_before"``.
* **fixed count** (``count=N``): each window holds the next ``N`` accepted events;
  ``start_ns`` / ``end_ns`` are its earliest event time and its latest event time + 1.

Every event is handled in arrival order by these rules (``floor`` is the earliest time the
open window accepts: its start in duration mode; in count mode the latest event time of
the previous window; ``t_last`` is the latest event time accepted in the epoch):

1. ``t > t_last + max_gap_s`` (a forward jump, e.g. a paused recording): the open window is
   emitted and a new epoch starts, aligned to this event (flag ``"after_gap"``).
2. ``t < floor - reset_s`` (time went backwards: a looping bag, a driver restart): the open
   window is emitted and a new epoch starts at this event (flag ``"after_time_reset"``).
   Events of the old and new epochs are never merged into one window.
3. ``floor - reset_s <= t < floor`` (a late or out-of-order packet): the event is dropped
   and counted (``WindowReport.late_dropped``); it is never put into a wrong window.
4. otherwise the event is accepted into its window.

A window emitted before its natural end (by ``flush`` or by an epoch change in rule 1/2,
or a count window with fewer than ``N`` events) carries the flag ``"partial"``.

``max_events`` caps the events of a window by uniform subsampling without replacement
(``numpy.random.default_rng(seed + window.index)``, kept in arrival order);
``Window.n_total`` and ``Window.capped`` report it.

**Loss.** The cutter is told where events were lost (or may have been): ``push(...,
lost_before=k)`` says that ``k`` packets were lost just before this one (an
``EventPacket.seq`` gap, packets that could not be decoded), so their events lay between
the latest event the cutter accepted and this packet's earliest one;
:meth:`WindowCutter.mark_loss` gives a span directly (a bag's damaged chunk, in the events'
clock). Each emitted window carries the loss that overlaps its span: ``lost_ns``, the
length of the union of the loss spans within ``[start_ns, end_ns)``, and ``lost_packets``,
the packets of every span that overlaps it (a span over several windows counts its packets
in each: each may have lost them); such a window has the flag ``"lost"``. A loss before
the first accepted event has no span (its packets go to the first window, ``lost_ns``
0). What a window's loss means for its estimate (the ``max_loss`` setting) is the
solver's (:func:`cm_bnb_ros.pipeline.solving.solve_job`).

The per-event rules run in a numba kernel (:mod:`cm_bnb_ros.pipeline._cut_kernel`, compiled
at the first ``push``); a window becomes a solver job with
:meth:`cm_bnb_ros.pipeline.jobs.WindowJob.from_window`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from cm_bnb_ros.core.checks import check_count, check_seconds
from cm_bnb_ros.core.model.problem import subsample_indices
from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.pipeline.settings import default
from cm_bnb_ros.pipeline._cut_kernel import (_C_END, _C_EPOCH, _C_FLAGS, _C_START, _END,
                                             _EPOCH, _FLAG_BITS, _HAVE, _I_KIND, _I_T,
                                             _I_TPREV, _LABELS, _NOPEN, _OPEN, _OUT_ROWS,
                                             _PARTIAL, _START, _STATE_SIZE, _TLAST, _WFLAGS,
                                             _cut_kernel, _gather_part)

__all__ = ["FLAGS", "Window", "WindowReport", "WindowCutter", "cut_windows"]

#: Flags a :class:`Window` may carry.
FLAGS: tuple[str, ...] = ("gap_before", "after_gap", "after_time_reset", "partial", "lost")

_MAX_NOTES = 50


@dataclass(frozen=True, eq=False)
class Window:
    """One window of events, ready to become a solver problem.

    Attributes:
        index: sequence number of the window among those emitted by its cutter (0, 1, ...;
            unique across epochs). The subsampling seed is ``seed + index``.
        start_ns, end_ns: the window's span ``[start_ns, end_ns)``, int ns in the events'
            clock. Duration mode: the slot's bounds; count mode: earliest event time and
            latest event time + 1.
        frame_id: the frame of the packet that opened the window.
        events: the window's events (after the ``max_events`` cap), arrival order, ``t``
            absolute int64 ns (``start_ns <= t < end_ns``).
        n_total: events the window held before the cap (``>= len(events)``).
        capped: True if the cap removed events (``n_total > len(events)``).
        flags: a subset of :data:`FLAGS`.
        epoch: the epoch the window belongs to (1 for the first; a forward gap or a time
            reset starts a new one).
        lost_packets: packets lost (or that may have been) in or next to its span (module
            docstring, "Loss"); lost_ns: the time of its span they covered, int ns.
    """

    index: int
    start_ns: int
    end_ns: int
    frame_id: str
    events: Events
    n_total: int
    capped: bool
    flags: frozenset[str] = frozenset()
    epoch: int = 1
    lost_packets: int = 0
    lost_ns: int = 0

    @property
    def n_events(self) -> int:
        """Events in :attr:`events` (after the cap)."""
        return len(self.events)

    @property
    def stamp_ns(self) -> int:
        """The window's centre, ``start_ns + (end_ns - start_ns) // 2`` ns (the stamp of its
        estimate)."""
        return self.start_ns + (self.end_ns - self.start_ns) // 2

    @property
    def duration_s(self) -> float:
        """``(end_ns - start_ns) / 1e9`` seconds."""
        return (self.end_ns - self.start_ns) / 1e9

    def t_rel_s(self) -> np.ndarray:
        """float64 (n_events,) seconds since ``start_ns`` (all in ``[0, duration_s)``)."""
        return (self.events.t - np.int64(self.start_ns)).astype(np.float64) / 1e9

    def equals(self, other: object) -> bool:
        """True if ``other`` is a :class:`Window` with equal fields and identical events."""
        return (isinstance(other, Window) and self.index == other.index
                and self.start_ns == other.start_ns and self.end_ns == other.end_ns
                and self.frame_id == other.frame_id and self.n_total == other.n_total
                and self.capped == other.capped and self.flags == other.flags
                and self.epoch == other.epoch and self.lost_packets == other.lost_packets
                and self.lost_ns == other.lost_ns and self.events.equals(other.events))

    def __repr__(self) -> str:
        fl = f", flags={sorted(self.flags)}" if self.flags else ""
        return (f"Window(index={self.index}, [{self.start_ns}, {self.end_ns}) ns, "
                f"n={self.n_events}/{self.n_total}{fl})")


@dataclass
class WindowReport:
    """What a :class:`WindowCutter` did so far (updated in place as it runs).

    Attributes:
        events_in: events pushed.
        events_windowed: events in emitted windows, before the cap (sum of ``n_total``).
        events_used: events in emitted windows after the cap.
        windows: windows emitted.
        capped: windows the cap subsampled.
        partial: windows emitted with the ``"partial"`` flag.
        empty_skipped: fixed-duration slots without events (not emitted).
        late_dropped: events dropped as late / out of order (rule 3).
        time_resets: epochs started because time went backwards (rule 2).
        forward_gaps: epochs started after a gap longer than ``max_gap_s`` (rule 1).
        lost_packets: packets reported lost (``push``'s ``lost_before``, ``mark_loss``).
        lossy: windows emitted with a loss (flag ``"lost"``).
        notes: one line per incident (time resets, gaps, late events), the first 50.
        notes_left_out: incidents beyond those 50.

    ``events_in == events_windowed + late_dropped + (events still pending)``.
    """

    events_in: int = 0
    events_windowed: int = 0
    events_used: int = 0
    windows: int = 0
    capped: int = 0
    partial: int = 0
    empty_skipped: int = 0
    late_dropped: int = 0
    time_resets: int = 0
    forward_gaps: int = 0
    lost_packets: int = 0
    lossy: int = 0
    notes: list[str] = field(default_factory=list)
    notes_left_out: int = 0

    def note(self, text: str) -> None:
        """Record one incident line (the first 50 are kept, the rest counted)."""
        if len(self.notes) < _MAX_NOTES:
            self.notes.append(text)
        else:
            self.notes_left_out += 1

    def summary(self) -> str:
        """One line: windows, events and every non-zero incident count."""
        s = f"{self.windows} windows, {self.events_windowed} of {self.events_in} events windowed"
        if self.events_used != self.events_windowed:
            s += f" ({self.events_used} used after the cap, {self.capped} windows capped)"
        for n, what in ((self.empty_skipped, "empty windows skipped"),
                        (self.late_dropped, "late/out-of-order events dropped"),
                        (self.time_resets, "time resets (time went backwards)"),
                        (self.forward_gaps, "gaps longer than max_gap_s"),
                        (self.partial, "partial windows"),
                        (self.lost_packets, "packets lost"),
                        (self.lossy, "windows with lost events")):
            if n:
                s += f", {n} {what}"
        return s


def _seconds(name: str, value: object) -> float | None:
    return None if value is None else check_seconds(value, name, finite=True)


def _count(name: str, value: object) -> int | None:
    return None if value is None else check_count(value, name, 1, " (or None)")


def _to_ns(name: str, seconds: float) -> int:
    ns = int(round(seconds * 1e9))
    if ns < 1:
        raise ConfigError(f"{name}={seconds!r} s is shorter than 1 ns; give a longer time")
    return ns


class WindowCutter:
    """Streaming window cutter (see the module docstring for the rules).

    Args:
        duration_s: window length in seconds (> 0), fixed-duration mode.
        count: if given, fixed-count windows of this many events (>= 1) instead.
        max_events: cap per window (>= 1), uniform subsampling without replacement.
        seed: subsampling seed (>= 0); window ``i`` uses ``default_rng(seed + i)``.
        max_gap_s: a gap longer than this (> 0; None: never) between consecutive accepted
            events starts a new, re-aligned epoch.
        reset_s: a step back in time of more than this (> 0) below the open window's floor
            is a time reset; smaller steps back are late events, dropped. Default:
            ``duration_s`` (one window in duration mode).

    Raises:
        ConfigError: a parameter out of range.
    """

    def __init__(self, duration_s: float = default("window_s"), *, count: int | None = None,
                 max_events: int | None = None, seed: int = 0, max_gap_s: float | None = 1.0,
                 reset_s: float | None = None) -> None:
        self.duration_s = check_seconds(duration_s, "duration_s", finite=True)
        self.count = _count("count", count)
        self.max_events = _count("max_events", max_events)
        self.seed = check_count(seed, "seed", 0)
        self.max_gap_s = _seconds("max_gap_s", max_gap_s)
        rs = _seconds("reset_s", reset_s)
        self.reset_s = self.duration_s if rs is None else rs
        self._d_ns = _to_ns("duration_s", self.duration_s)
        self._reset_ns = _to_ns("reset_s", self.reset_s)
        self._gap_ns = -1 if self.max_gap_s is None else _to_ns("max_gap_s", self.max_gap_s)
        self._state = np.zeros(_STATE_SIZE, np.int64)
        # the kernel's outputs, reused from push to push (rows: labels, the closed
        # windows' start/end/flags/epoch, the incidents' kind/time/previous time)
        self._scratch = np.empty((_OUT_ROWS, 0), np.int64)
        self._buffer: list[Events] = []
        self._buffer_frame = ""
        self._next_index = 0
        self._n_push = 0
        self._losses: list[tuple[int, int, int]] = []  # (start_ns, end_ns, packets)
        self._lost_before = 0  # packets lost before the next packet with events
        self.report = WindowReport()

    # ----------------------------------------------------------------- properties
    @property
    def pending(self) -> int:
        """Events held in the open (not yet emitted) window."""
        return int(sum(len(e) for e in self._buffer))

    # ------------------------------------------------------------------- streaming
    def mark_loss(self, start_ns: int, end_ns: int, packets: int = 0) -> None:
        """Events in ``[start_ns, end_ns)`` (the events' clock, int ns) were lost, or may
        have been (``packets`` of them, >= 0; 0: not known): the windows this span
        overlaps carry it (module docstring, "Loss"). Give it before the windows it
        overlaps are emitted (before the packets after it are pushed).

        Raises:
            InputError: not integers, ``end_ns < start_ns`` or ``packets < 0``.
        """
        for name, v in (("start_ns", start_ns), ("end_ns", end_ns), ("packets", packets)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"WindowCutter.mark_loss: {name} must be an integer, got {v!r}")
        if end_ns < start_ns or packets < 0:
            raise InputError(f"WindowCutter.mark_loss: needs start_ns <= end_ns and packets >= 0"
                             f"; got [{start_ns}, {end_ns}) ns, {packets} packet(s)")
        self._losses.append((int(start_ns), int(end_ns), int(packets)))
        self.report.lost_packets += int(packets)

    def push(self, events: Events, frame_id: str = "", *, lost_before: int = 0) -> list[Window]:
        """Add a packet; return the windows it completed (possibly none).

        Args:
            events: the packet (any order; ``t`` int64 ns).
            frame_id: the camera frame of the packet (stored on the windows it opens).
            lost_before: packets lost just before this one (>= 0): their span runs from
                the latest accepted event to this packet's earliest (module docstring).
                An empty packet keeps it for the next one that has events.

        Raises:
            InputError: ``events`` is not an :class:`Events`, ``frame_id`` not a string,
                ``lost_before`` not an integer >= 0.
        """
        if not isinstance(events, Events):
            raise InputError(f"WindowCutter.push expects Events, got {type(events).__name__}; "
                             "decode the packet first (cm_bnb_ros.io.decoders)")
        if not isinstance(frame_id, str):
            raise InputError(f"frame_id must be a string, got {type(frame_id).__name__}")
        if lost_before:
            if (isinstance(lost_before, bool) or not isinstance(lost_before, (int, np.integer))
                    or lost_before < 0):
                raise InputError(f"lost_before must be an integer >= 0, got {lost_before!r}")
            self._lost_before += int(lost_before)
        self._n_push += 1
        n = len(events)
        if n == 0:
            return []
        if self._lost_before:
            first = int(events.t.min())
            st = self._state
            after = int(st[_TLAST]) if st[_HAVE] and int(st[_TLAST]) < first else first
            self.mark_loss(after, first, self._lost_before)
            self._lost_before = 0
        rep = self.report
        rep.events_in += n
        carried = bool(self._buffer)
        t = np.ascontiguousarray(events.t)
        work = self._scratch
        if work.shape[1] < n:  # grown, never shrunk: no fresh pages per packet
            work = self._scratch = np.empty((_OUT_ROWS, max(n, 2 * work.shape[1])), np.int64)
        n_closed, n_inc, n_late, max_late, n_empty = _cut_kernel(
            t, self.count is not None, np.int64(self._d_ns), np.int64(self.count or 0),
            np.int64(self._reset_ns), np.int64(self._gap_ns), self._state, work)
        labels = work[_LABELS, :n]
        c_start, c_end, c_flags, c_epoch = (work[_C_START], work[_C_END], work[_C_FLAGS],
                                            work[_C_EPOCH])
        i_kind, i_t, i_tprev = work[_I_KIND], work[_I_T], work[_I_TPREV]
        n_closed, n_inc, n_late = int(n_closed), int(n_inc), int(n_late)
        rep.empty_skipped += int(n_empty)
        for j in range(n_inc):
            self._note_incident(int(i_kind[j]), int(i_t[j]), int(i_tprev[j]))
        if n_late:
            rep.late_dropped += n_late
            rep.note(f"packet {self._n_push}: {n_late} late/out-of-order event(s) dropped "
                     f"(up to {int(max_late) / 1e9:.6g} s before their window's start)")
            keep = labels >= 0
            labels = labels[keep]
            events = events[keep]
        bounds = labels.searchsorted(np.arange(n_closed + 1), side="left")
        out: list[Window] = []
        for j in range(n_closed):
            part = events[int(bounds[j]):int(bounds[j + 1])]
            if j == 0 and carried:
                parts, frame = self._buffer + [part], self._buffer_frame
                self._buffer = []
            else:
                parts, frame = [part], frame_id
            out.append(self._emit(parts, int(c_start[j]), int(c_end[j]), int(c_flags[j]),
                                  int(c_epoch[j]), frame))
        rest = events[int(bounds[n_closed]):]
        if len(rest):
            if not self._buffer:
                self._buffer_frame = frame_id
            self._buffer.append(rest)
        return out

    def flush(self) -> list[Window]:
        """End the stream: return the open window (flag ``"partial"``), if any.

        The cutter can be reused afterwards; the next event starts a new epoch (window
        indices continue).
        """
        st = self._state
        out: list[Window] = []
        if st[_OPEN] == 1 and self._buffer:
            out.append(self._emit(self._buffer, int(st[_START]), int(st[_END]),
                                  int(st[_WFLAGS]) | _PARTIAL, int(st[_EPOCH]),
                                  self._buffer_frame))
        self._buffer = []
        st[_HAVE] = 0
        st[_OPEN] = 0
        st[_NOPEN] = 0
        return out

    # --------------------------------------------------------------------- helpers
    def _note_incident(self, kind: int, t_new: int, t_prev: int) -> None:
        rep = self.report
        if kind == 1:
            rep.forward_gaps += 1
            rep.note(f"no events for {(t_new - t_prev) / 1e9:.6g} s (from {t_prev} to {t_new} "
                     f"ns; more than max_gap_s={self.max_gap_s:g}): new epoch, windows "
                     "re-aligned")
        else:
            rep.time_resets += 1
            rep.note(f"time went backwards by {(t_prev - t_new) / 1e9:.6g} s (from {t_prev} to "
                     f"{t_new} ns; a looping bag or a restarted driver?): new epoch")

    def _emit(self, parts: list[Events], start: int, end: int, flag_bits: int, epoch: int,
              frame_id: str) -> Window:
        index = self._next_index
        self._next_index += 1
        n_total = sum(len(e) for e in parts)
        capped = self.max_events is not None and n_total > self.max_events
        if capped:
            # the indices into the window's events (its packets' parts in order), gathered
            # from the parts: the window is never concatenated whole
            ev = _gather(parts, subsample_indices(n_total, self.max_events, self.seed + index))
        else:
            ev = Events.concatenate(parts)
        lost_packets, lost_ns = self._loss_in(start, end)
        flags = frozenset([name for bit, name in _FLAG_BITS if flag_bits & bit]
                          + (["lost"] if lost_packets or lost_ns else []))
        rep = self.report
        rep.lossy += int("lost" in flags)
        rep.windows += 1
        rep.events_windowed += n_total
        rep.events_used += len(ev)
        rep.capped += int(capped)
        rep.partial += int("partial" in flags)
        return Window(index=index, start_ns=start, end_ns=end, frame_id=frame_id, events=ev,
                      n_total=n_total, capped=capped, flags=flags, epoch=epoch,
                      lost_packets=lost_packets, lost_ns=lost_ns)

    def _loss_in(self, start: int, end: int) -> tuple[int, int]:
        """``(packets, ns)`` of the loss spans overlapping ``[start, end)`` (a span without
        length counts where it lies, or, before any window, in the first); forgets the
        spans that end by ``end`` (the windows come in time order within an epoch)."""
        if not self._losses:
            return 0, 0
        packets = 0
        cuts: list[tuple[int, int]] = []
        keep = []
        for a, b, k in self._losses:
            lo, hi = max(a, start), min(b, end)
            if lo < hi or (a == b and (a < end)):
                packets += k
                if lo < hi:
                    cuts.append((lo, hi))
            if b > end or (a == b and a >= end):
                keep.append((a, b, k))
        self._losses = keep
        covered, reach = 0, start
        for lo, hi in sorted(cuts):
            if hi > reach:
                covered += hi - max(lo, reach)
                reach = hi
        return packets, covered


def _gather(parts: list[Events], keep: np.ndarray) -> Events:
    """The events at ``keep`` (int64 (K,) sorted indices into the concatenation of
    ``parts``), as new contiguous arrays."""
    k = keep.shape[0]
    x, y = np.empty(k, np.uint16), np.empty(k, np.uint16)
    t, p = np.empty(k, np.int64), np.empty(k, np.int8)
    lo = off = 0
    for part in parts:
        off += len(part)
        hi = int(np.searchsorted(keep, off, side="left"))
        if hi > lo:
            _gather_part(part.x, part.y, part.t, part.p, keep, np.int64(off - len(part)),
                         x, y, t, p, lo, hi)
        lo = hi
    return Events._of_checked(x, y, t, p)  # made here: the dtypes and length of Events


def cut_windows(events: Events | Iterable[Events], duration_s: float = default("window_s"), *,
                frame_id: str = "", losses: Iterable[tuple[int, int, int]] = (),
                **options: object) -> tuple[list[Window], WindowReport]:
    """Cut events read in one go (or an iterable of packets) into windows.

    Args:
        events: one :class:`Events`, or an iterable of packets.
        duration_s, options: as for :class:`WindowCutter` (``count``, ``max_events``,
            ``seed``, ``max_gap_s``, ``reset_s``).
        frame_id: stored on every window.
        losses: ``(start_ns, end_ns, packets)`` spans where events were lost, in the
            events' clock (:meth:`WindowCutter.mark_loss`; a bag's:
            :func:`cm_bnb_ros.pipeline.loss.bag_losses`).

    Returns:
        (windows, report): every window (the last one flushed) and the cutter's report.

    Raises:
        ConfigError: bad options; InputError: an item that is not :class:`Events`.
    """
    cutter = WindowCutter(duration_s, **options)  # type: ignore[arg-type]
    for start, end, packets in losses:
        cutter.mark_loss(start, end, packets)
    packets = [events] if isinstance(events, Events) else events
    out: list[Window] = []
    for ev in packets:
        out.extend(cutter.push(ev, frame_id))
    out.extend(cutter.flush())
    return out, cutter.report
