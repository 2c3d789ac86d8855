"""An ``events.txt`` read up to, or past, its bad lines (ROS-free).

:func:`read_events_text` reads the Event Camera Dataset's ``t x y p`` lines (seconds,
pixel column and row, polarity 0/1; :mod:`cm_bnb_ros.io.ecd`) and, unlike the strict
:func:`~cm_bnb_ros.io.ecd.read_events_txt`, does not give up on a bad line: it keeps
every event before the first one (``skip_bad=False``: the stream as if the file ended
there) or skips every bad line and goes on (``skip_bad=True``), and says which lines in a
:class:`TextReadReport`. A line is bad when it is not four numbers, holds a non-finite
value, a pixel that is not a whole number in [0, 65535], a polarity other than 0/1, a
negative time or one beyond a ROS time stamp (2**31 s: the estimates are stamped in the
events' clock), or a time more than :data:`BACKWARD_TOLERANCE_S` before the latest time
kept so far (the dataset's files are sorted; smaller steps back are left to the window
cutter, which drops late events).

Times are exact int64 nanoseconds, as the strict reader gives them
(:func:`~cm_bnb_ros.io.text_tables.seconds_to_ns`): a file without bad lines reads
identically with both. The good file is read at numpy speed; only a file with a bad line
is read line by line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.text_tables import check_file, data_lines, line_problem, load_table, seconds_to_ns

__all__ = ["BACKWARD_TOLERANCE_S", "TextReadReport", "read_events_text"]

#: A time more than this (seconds) before the latest kept time makes its line bad.
BACKWARD_TOLERANCE_S = 1e-3
_NAMES = ("t", "x", "y", "p")
_EXPECTED = "'t x y p' (seconds, pixel x, pixel y, polarity 0/1)"
#: The latest time a ROS time stamp holds (int32 seconds), s.
_ROS_LIMIT_S = 2.0**31
_MAX_LISTED = 5


@dataclass
class TextReadReport:
    """What :func:`read_events_text` read.

    Attributes:
        path: the file.
        n_lines: data lines read (comments and blank lines not counted).
        n_events: events returned.
        n_bad: bad lines (skipped, or the one the reading stopped at).
        bad_lines: the first few ``"line N: what is wrong"``.
        stopped_at: the line number the reading stopped at (``skip_bad=False``), or None.
    """

    path: str
    n_lines: int = 0
    n_events: int = 0
    n_bad: int = 0
    bad_lines: list[str] = field(default_factory=list)
    stopped_at: int | None = None

    def summary(self) -> str:
        """One line: what was read, and the bad lines."""
        s = f"{self.path}: {self.n_lines} lines, {self.n_events} events"
        if self.stopped_at is not None:
            s += (f"; stopped at line {self.stopped_at} ({self.bad_lines[0]}): the events "
                  "before it are kept (--skip-bad reads past bad lines)")
        elif self.n_bad:
            s += f"; {self.n_bad} bad line(s) skipped (first: {self.bad_lines[0]})"
        return s


def _line_check(tol_s: float) -> tuple[object, list[float]]:
    """The per-line event check and its running latest time (a one-element list)."""
    latest = [-np.inf]

    def check(fields: list[str], v: list[float]) -> str | None:
        t, x, y, p = v
        for name, c in (("x", x), ("y", y)):
            if c != int(c) or not 0 <= c <= 65535:
                return (f"pixel {name} = {fields[_NAMES.index(name)]} is not a whole number "
                        "in [0, 65535]")
        if p not in (0.0, 1.0):
            return f"polarity p is {fields[3]!r}; expected 0 (OFF) or 1 (ON)"
        if t < 0:
            return f"time t = {fields[0]} s is negative; expected seconds >= 0"
        if t >= _ROS_LIMIT_S:
            return f"time t = {fields[0]} s is beyond a ROS time stamp's range (2**31 s)"
        if t < latest[0] - tol_s:
            return (f"time t = {fields[0]} s goes back {latest[0] - t:.6f} s from the latest "
                    f"time {latest[0]:.9f} s (more than {tol_s:g} s)")
        return None

    return check, latest


def _fast(path: Path, tol_s: float) -> Events | None:
    """The whole file at numpy speed, or None if any line is bad (or it cannot be parsed)."""
    try:
        data = load_table(path)
    except ValueError:
        return None
    if data.shape[0] == 0 or data.shape[1] != 4 or not np.isfinite(data).all():
        return None
    t, x, y, p = (data[:, k] for k in range(4))
    if (np.any((x != np.floor(x)) | (x < 0) | (x > 65535))
            or np.any((y != np.floor(y)) | (y < 0) | (y > 65535))
            or np.any((p != 0.0) & (p != 1.0)) or np.any(t < 0) or np.any(t >= _ROS_LIMIT_S)
            or np.any(t < np.maximum.accumulate(t) - tol_s)):
        return None
    if float(t.max()) < 2.0e6:
        t_ns = seconds_to_ns([], np.ascontiguousarray(t))
    else:
        t_ns = seconds_to_ns([f[0] for _n, _l, f in data_lines(path)], np.ascontiguousarray(t))
    return Events(x.astype(np.uint16), y.astype(np.uint16), t_ns, p.astype(np.int8))


def read_events_text(path: str | Path, *, skip_bad: bool = False,
                     backward_tolerance_s: float = BACKWARD_TOLERANCE_S
                     ) -> tuple[Events, TextReadReport]:
    """Read an ``events.txt``, keeping what comes before its first bad line or skipping
    every bad line (see the module docstring).

    Args:
        path: the file.
        skip_bad: skip bad lines and go on (False: stop at the first).
        backward_tolerance_s: how far (s) a time may go back before its line is bad.

    Returns:
        ``(events, report)``: :class:`Events` of the good lines in file order (x, y
        uint16; t int64 ns, exact; p int8) -- possibly none -- and the
        :class:`TextReadReport`.

    Raises:
        InputError: the file does not exist, is a directory or cannot be read.
    """
    p = Path(path).expanduser()
    check_file(p, "events")
    report = TextReadReport(str(p))
    try:
        ev = _fast(p, backward_tolerance_s)
        if ev is not None:
            report.n_lines = report.n_events = len(ev)
            return ev, report
        check, latest = _line_check(backward_tolerance_s)
        tokens: list[str] = []
        rows: list[tuple[float, float, float, float]] = []
        for lineno, line, fields in data_lines(p):
            report.n_lines += 1
            problem = line_problem(line, fields, _NAMES, _EXPECTED, columns="'t x y p'",
                                   check=check)  # type: ignore[arg-type]
            if problem is not None:
                report.n_bad += 1
                if len(report.bad_lines) < _MAX_LISTED:
                    report.bad_lines.append(f"line {lineno}: {problem}")
                if not skip_bad:
                    report.stopped_at = lineno
                    break
                continue
            t = float(fields[0])
            tokens.append(fields[0])
            rows.append((t, float(fields[1]), float(fields[2]), float(fields[3])))
            latest[0] = max(latest[0], t)
    except OSError as e:
        raise InputError(f"cannot read events file {str(p)!r}: {e.strerror or e}") from None
    v = np.array(rows, np.float64).reshape(-1, 4)
    ev = Events(v[:, 1].astype(np.uint16), v[:, 2].astype(np.uint16),
                seconds_to_ns(tokens, np.ascontiguousarray(v[:, 0])), v[:, 3].astype(np.int8))
    report.n_events = len(ev)
    return ev, report
