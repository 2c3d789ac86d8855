"""Numeric text tables: one record a line, whitespace-separated columns (ROS-free).

The format of the Event Camera Dataset's files (:mod:`cm_bnb_ros.io.ecd`) and of
``cm-bnb solve``'s events files: ``#`` starts a comment (whole-line or trailing), blank
lines are skipped, a UTF-8 byte-order mark is ignored. What lives here:

* :func:`load_table` -- the fast path, the whole file as a float64 array;
* :func:`data_lines`, :func:`first_bad_line`, :func:`line_of_row`, :func:`row_error` --
  the slow path that finds a problem's line and words it: ``"<file>: line N: ..."``
  (:func:`line_problem`: what is wrong with one line);
* :func:`seconds_to_ns` -- time tokens as exact int64 nanoseconds (the rule below);
* :func:`read_timed_table` -- a table whose first column is time in seconds, with the
  times as exact int64 nanoseconds: stamps with at most 9 decimals below 2e6 s by
  correctly rounded float parsing (exact there: the rounding error is below 0.5 ns),
  larger ones (Unix-epoch seconds) by decimal string arithmetic; more than 9 decimals are
  rounded to the nearest nanosecond (ties to even).

Every problem is an :class:`~cm_bnb_ros.errors.InputError` whose one-line message names
the file and, for a malformed record, its line number and what was expected.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from cm_bnb_ros.errors import InputError

__all__ = [
    "check_file",
    "load_table",
    "data_lines",
    "first_bad_line",
    "line_problem",
    "line_of_row",
    "row_error",
    "read_timed_table",
]

# Below this |t| (seconds) float parsing gives the exact nanosecond count for <= 9 decimals:
# |t| * 1e9 <= 2**51 keeps the two roundings (parse, multiply) under 0.5 ns in total.
_FLOAT_EXACT_LIMIT_S = 2.0e6
_INT64_LIMIT_S = 9.2e9


def check_file(path: Path, what: str) -> None:
    """Raise :class:`InputError` unless ``path`` exists and is not a directory (``what``
    names the file in the message: ``"IMU"`` -> ``"IMU file '...' does not exist"``)."""
    if not path.exists():
        raise InputError(f"{what} file {str(path)!r} does not exist; check the path")
    if path.is_dir():
        raise InputError(f"{what} file {str(path)!r} is a directory; pass the file itself")


def load_table(path: Path) -> np.ndarray:
    """The numbers of a table as float64 (M, C), ``M`` data lines of ``C`` columns
    (``np.loadtxt``: ``#`` comments, a UTF-8 byte-order mark allowed; (0, 1) for a file
    without data).

    Raises:
        ValueError: a line that is not numbers, a ragged table, or bytes that are not
            UTF-8 (:func:`first_bad_line` then says which line).
        OSError: the file cannot be read.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "input contained no data": the callers report it
        return np.loadtxt(path, dtype=np.float64, comments="#", ndmin=2, encoding="utf-8-sig")


def _snippet(line: str, limit: int = 60) -> str:
    s = line.strip()
    return repr(s if len(s) <= limit else s[:limit] + "...")


def data_lines(path: Path) -> Iterator[tuple[int, str | None, list[str]]]:
    """``(line number, text or None if not UTF-8, fields)`` of every line holding data
    (blank lines and ``#`` comments skipped; a UTF-8 byte-order mark is ignored)."""
    with open(path, "rb") as f:
        for lineno, raw in enumerate(f, 1):
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError:
                yield lineno, None, []
                continue
            if lineno == 1:
                line = line.lstrip("\ufeff")
            fields = line.split("#", 1)[0].split()
            if fields:
                yield lineno, line, fields


def first_bad_line(path: Path, names: Sequence[str], expected: str, *,
                   columns: str | None = None,
                   check: Callable[[list[str], list[float]], str | None] | None = None,
                   file: str | None = None) -> str | None:
    """Message naming the first data line that is not ``len(names)`` finite numbers (or
    that ``check`` rejects), or None if every line is good.

    Args:
        path: the file.
        names: the column names, in order (their number is the expected column count).
        expected: what a line should be; ends the messages about a line that is not UTF-8,
            a token that is not a number and (unless ``columns`` is given) a wrong column
            count.
        columns: how the column-count message names the columns (``"'t x y p'"`` gives
            ``"expected 4 columns 't x y p', got 3 (...)"``); None: ``"expected 4
            columns, got 3 (...); expected <expected>"``.
        check: a further test of a line of good numbers: ``check(fields, values)``
            returns what is wrong with it (the message then is ``"<path>: line N: "`` and
            that text) or None.
        file: how the message names a file that cannot be read (default: its path).
    """
    try:
        for lineno, line, fields in data_lines(path):
            problem = line_problem(line, fields, names, expected, columns=columns, check=check)
            if problem is not None:
                return f"{path}: line {lineno}: {problem}"
    except OSError as e:
        return f"cannot read {file or path}: {e.strerror or e}"
    return None


def line_problem(line: str | None, fields: list[str], names: Sequence[str], expected: str, *,
                 columns: str | None = None,
                 check: Callable[[list[str], list[float]], str | None] | None = None
                 ) -> str | None:
    """What is wrong with one data line (``line`` None: not UTF-8; ``fields`` its words),
    worded as :func:`first_bad_line` words it after ``"<path>: line N: "``; None if it is
    ``len(names)`` finite numbers that ``check`` accepts."""
    if line is None:
        return f"not UTF-8 text; expected {expected}"
    if len(fields) != len(names):
        if columns is None:
            return (f"expected {len(names)} columns, got {len(fields)} ({_snippet(line)}); "
                    f"expected {expected}")
        return f"expected {len(names)} columns {columns}, got {len(fields)} ({_snippet(line)})"
    values = []
    for name, tok in zip(names, fields):
        try:
            if "_" in tok:  # float() accepts 1_0, np.loadtxt does not
                raise ValueError
            v = float(tok)
        except ValueError:
            return f"column {name} is {tok!r}, not a number; expected {expected}"
        if not math.isfinite(v):
            return f"column {name} is {tok!r}, not a finite number"
        values.append(v)
    return check(fields, values) if check is not None else None


def line_of_row(path: Path, row: int) -> int | None:
    """Line number of the ``row``-th (0-based) data line."""
    for k, (lineno, _, _) in enumerate(data_lines(path)):
        if k == row:
            return lineno
    return None


def row_error(path: Path, row: int, message: str) -> InputError:
    """``InputError("<path>: line N: <message>")`` for the ``row``-th (0-based) data line
    (``"record <row>"`` if the file no longer has that line)."""
    lineno = line_of_row(path, row)
    where = f"{path}: line {lineno}" if lineno is not None else f"{path}: record {row}"
    return InputError(f"{where}: {message}")


def _decimal_ns(token: str) -> int:
    """Seconds as written -> int nanoseconds, exactly (ties to even beyond 9 decimals)."""
    return int(Decimal(token).scaleb(9).to_integral_value(rounding=ROUND_HALF_EVEN))


def seconds_to_ns(tokens: Sequence[str], t: np.ndarray) -> np.ndarray:
    """Exact int64 (M,) nanoseconds of time tokens as written (``tokens``, M strings of
    seconds) and their float64 (M,) values ``t`` (the module docstring's rule; |t| below
    9.2e9 s)."""
    if t.size == 0:
        return np.empty(0, np.int64)
    if float(np.max(np.abs(t))) < _FLOAT_EXACT_LIMIT_S:
        return np.rint(t * 1e9).astype(np.int64)
    return np.array([_decimal_ns(tok) for tok in tokens], np.int64)


def _exact_ns(path: Path, t: np.ndarray) -> np.ndarray:
    """int64 ns of the first column (float64 seconds ``t`` as parsed), exactly."""
    if t.size == 0:
        return np.empty(0, np.int64)
    big = np.abs(t) > _INT64_LIMIT_S
    if np.any(big):
        row = int(np.flatnonzero(big)[0])
        raise row_error(path, row, f"time {float(t[row])!r} s is outside the int64 "
                        "nanosecond range (+-9.2e9 s); check the time column")
    if float(np.max(np.abs(t))) < _FLOAT_EXACT_LIMIT_S:
        return np.rint(t * 1e9).astype(np.int64)
    out = np.empty(t.size, np.int64)
    k = 0
    try:
        for _lineno, _line, fields in data_lines(path):
            out[k] = _decimal_ns(fields[0])
            k += 1
    except (InvalidOperation, IndexError, OSError) as e:  # the file changed under us
        raise InputError(f"{path}: cannot re-read the time column ({e}); is the file being "
                         "written? read it again once it is complete") from None
    if k != t.size:
        raise InputError(f"{path}: the file changed while it was read; read it again")
    return out


def read_timed_table(path: str | Path, names: Sequence[str], what: str
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Read a text table whose first column is time in seconds.

    Args:
        path: the file (``#`` comments and blank lines allowed).
        names: the column names, time first (e.g. ``("t", "wx", "wy", "wz")``); also the
            number of columns.
        what: what the file is, for messages (``"imu.txt"``).

    Returns:
        ``(t_ns, values)``: int64 (M,) exact nanoseconds and float64 (M, len(names) - 1)
        of the other columns, in file order. ``M >= 1``.

    Raises:
        InputError: missing/unreadable file, no data lines, a line with the wrong number of
            columns or a non-numeric / non-finite value (message with its line number).
    """
    p = Path(path).expanduser()
    check_file(p, what)
    expected = f"lines of {len(names)} numbers '{' '.join(names)}'"
    try:
        data = load_table(p)
    except ValueError as e:  # includes UnicodeDecodeError
        raise InputError(first_bad_line(p, names, expected)
                         or f"{p}: cannot parse ({' '.join(str(e).split())}); expected "
                            f"{expected}") from None
    except OSError as e:
        raise InputError(f"cannot read {what} file {str(p)!r}: {e.strerror or e}") from None
    if data.shape[0] == 0:
        raise InputError(f"{p}: no data (the file is empty or holds only comments and blank "
                         f"lines); expected {expected}")
    if data.shape[1] != len(names):
        raise InputError(first_bad_line(p, names, expected)
                         or f"{p}: expected {len(names)} columns, got {data.shape[1]}")
    finite = np.isfinite(data).all(axis=1)
    if not finite.all():
        raise InputError(first_bad_line(p, names, expected)
                         or f"{p}: record {int(np.flatnonzero(~finite)[0])} is not finite")
    t_ns = _exact_ns(p, np.ascontiguousarray(data[:, 0]))
    return t_ns, np.ascontiguousarray(data[:, 1:])
