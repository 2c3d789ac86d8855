"""Writing and reading per-window results as CSV (ROS-free).

One header line (:data:`~cm_bnb_ros.io.results.CSV_COLUMNS`), then one row per
:class:`~cm_bnb_ros.core.result.WindowResult`, in the strings of
:func:`cm_bnb_ros.io.results.to_row` (the same columns as the MCAP results bag's reports;
floats as ``repr``, so they read back bit-exact).

:class:`ResultsCsvWriter` writes as a run goes (``append``; a context manager) and flushes
each row; :func:`read_results_csv` reads a file back, and with ``allow_partial=True``
drops the unfinished last row of a run that stopped mid-write.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from pathlib import Path

from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.results import CSV_COLUMNS, OPTIONAL_COLUMNS, from_row, to_row

__all__ = ["ResultsCsvWriter", "write_results_csv", "read_results_csv"]


class ResultsCsvWriter:
    """Streaming CSV writer: a header line, then one row per :meth:`append` (flushed).

    Args:
        path: the file to create (must not exist).

    Raises:
        InputError: the file exists or cannot be created.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser()
        try:
            self._f = open(self.path, "x", newline="", encoding="utf-8")
        except FileExistsError:
            raise InputError(f"{self.path} already exists; choose a new path for the results "
                             "or delete the old file") from None
        except OSError as e:
            raise InputError(f"cannot create {self.path}: {e.strerror or e}") from None
        self._w = csv.DictWriter(self._f, fieldnames=CSV_COLUMNS, lineterminator="\n")
        self._w.writeheader()
        self._f.flush()
        self.count = 0

    def append(self, record: WindowResult) -> None:
        """Write one row and flush it.

        Raises:
            InputError: not a :class:`WindowResult`, or the writer is closed.
        """
        if self._f.closed:
            raise InputError(f"{self.path} is closed; open a new ResultsCsvWriter")
        if not isinstance(record, WindowResult):
            raise InputError(f"expected a WindowResult, got {type(record).__name__}")
        self._w.writerow(to_row(record))
        self._f.flush()
        self.count += 1

    def extend(self, records: Iterable[WindowResult]) -> None:
        """:meth:`append` each record."""
        for r in records:
            self.append(r)

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._f.close()

    def __enter__(self) -> ResultsCsvWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_results_csv(path: str | Path, records: Iterable[WindowResult]) -> Path:
    """Write ``records`` to a new CSV file (see :class:`ResultsCsvWriter`); returns the path."""
    with ResultsCsvWriter(path) as w:
        w.extend(records)
    return w.path


def _columns(p: Path, header: list[str] | None) -> tuple[str, ...]:
    """The columns of a results CSV's ``header``: :data:`CSV_COLUMNS`, or those of an older
    format, which lacks some of :data:`~cm_bnb_ros.io.results.OPTIONAL_COLUMNS` (read as
    their defaults). Raises InputError for any other header."""
    cols = tuple(header or ())
    if cols != CSV_COLUMNS and cols != tuple(c for c in CSV_COLUMNS if c in cols
                                             or c not in OPTIONAL_COLUMNS):
        got = ",".join(cols)[:80]
        raise InputError(f"{p}: line 1 is not the results header (expected "
                         f"{','.join(CSV_COLUMNS)}; got {got!r})")
    return cols


def read_results_csv(path: str | Path, *, allow_partial: bool = False) -> list[WindowResult]:
    """Read a CSV written by :class:`ResultsCsvWriter` / :func:`write_results_csv`.

    Args:
        path: the file.
        allow_partial: drop an incomplete last row (a run that crashed mid-write: no final
            newline) instead of failing.

    Returns:
        The records in file order.

    A file of an older format, without some of the
    :data:`~cm_bnb_ros.io.results.OPTIONAL_COLUMNS` (e.g. ``certified_radius``), is read
    with their defaults (NaN).

    Raises:
        InputError: missing file, no header or a different header, a row with the wrong
            number of fields or a bad value (with its line number).
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError(f"no such results file: {p}; check the path")
    if p.is_dir():
        raise InputError(f"{p} is a directory, not a results CSV (a results bag? use "
                         "read_results_mcap)")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{p} is not UTF-8 text; is it a results CSV?") from None
    except OSError as e:
        raise InputError(f"cannot read {p}: {e.strerror or e}") from None
    if not text.strip():
        raise InputError(f"{p} is empty; expected a header line {','.join(CSV_COLUMNS)}")
    cut = text.rfind("\n") + 1        # everything after the last newline is an unfinished line
    body, tail = text[:cut], text[cut:]
    reader = csv.reader(io.StringIO(body))
    header = next(reader, None) if body else next(csv.reader([tail]))
    columns = _columns(p, header)
    out: list[WindowResult] = []

    def parse(row: list[str], lineno: int, hint: str = "") -> None:
        try:
            if len(row) != len(columns):
                raise InputError(f"expected {len(columns)} fields, got {len(row)}")
            out.append(from_row(dict(zip(columns, row))))
        except InputError as e:
            raise InputError(f"{p}: line {lineno}: {e}{hint}") from None

    if body:
        for row in reader:
            if row:
                parse(row, reader.line_num)
    if tail.strip() and body:
        lineno = body.count("\n") + 1
        row = next(csv.reader([tail]))
        try:
            parse(row, lineno, " (the last line is unfinished: the writing run stopped early? "
                               "pass allow_partial=True to drop it)")
        except InputError:
            if not allow_partial:
                raise
    return out
