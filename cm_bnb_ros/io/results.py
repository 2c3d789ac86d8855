"""Writing and reading per-window estimates: rosbag2 MCAP and CSV (ROS-free).

One :class:`EstimateRecord` per solved window. Two file forms:

* a **rosbag2 MCAP** folder (``rosbags.rosbag2.Writer``, storage plugin MCAP) with two
  topics, both stamped (bag time and header) at the window centre:

  - ``/cm_bnb/twist`` -- ``geometry_msgs/msg/TwistStamped``: ``header.stamp`` = window
    centre, ``header.frame_id`` = the camera frame, ``twist.angular`` = omega (rad/s),
    ``twist.linear`` = 0;
  - ``/cm_bnb/report`` -- ``diagnostic_msgs/msg/DiagnosticStatus``: ``name`` = method,
    ``message`` = status, ``hardware_id`` = frame id, ``level`` OK (``optimal`` /
    ``converged``), ERROR (``error`` / ``failed``) or WARN (anything else), and ``values``:
    every field of the record as ``key: value`` strings (:data:`REPORT_KEYS`; floats
    written with ``repr`` so they read back bit-exact).

  ``ros2 bag play``/``info`` read it; :func:`read_results_mcap` rebuilds the records from
  the report topic and checks them against the twist topic.
* a **CSV** file, one header line (:data:`CSV_COLUMNS`) then one row per window.

:class:`ResultsMcapWriter` / :class:`ResultsCsvWriter` write as a run goes (``append``;
context managers): every record is on disk when ``append`` returns (the MCAP writer closes
a chunk per ``flush_every`` records and flushes the file), so a crash loses nothing
appended before it. An MCAP bag left unclosed by a crash lacks its index and
``metadata.yaml``; :func:`read_results_mcap` says so and, with ``allow_partial=True``,
returns every complete record of it.
"""

from __future__ import annotations

import csv
import io
import math
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import BagError, InputError

__all__ = [
    "EstimateRecord",
    "CSV_COLUMNS",
    "REPORT_KEYS",
    "DEFAULT_TOPIC",
    "DEFAULT_REPORT_TOPIC",
    "ResultsMcapWriter",
    "ResultsCsvWriter",
    "write_results_mcap",
    "read_results_mcap",
    "write_results_csv",
    "read_results_csv",
]

DEFAULT_TOPIC = "/cm_bnb/twist"
DEFAULT_REPORT_TOPIC = "/cm_bnb/report"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
REPORT_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"
#: Format version written in every report (key ``format``).
FORMAT_VERSION = "1"

_INT_FIELDS = ("index", "start_ns", "end_ns", "stamp_ns", "iterations", "bound_evaluations",
               "n_events", "n_total")
_FLOAT_FIELDS = ("contrast", "upper_bound", "gap", "seconds")
_STR_FIELDS = ("frame_id", "status", "method")

#: CSV header (and column order).
CSV_COLUMNS: tuple[str, ...] = (
    "index", "start_ns", "end_ns", "stamp_ns", "frame_id", "omega_x", "omega_y", "omega_z",
    "contrast", "upper_bound", "gap", "status", "iterations", "bound_evaluations", "n_events",
    "n_total", "seconds", "method")
#: Keys of the report's ``values`` (``format`` first, then the CSV columns).
REPORT_KEYS: tuple[str, ...] = ("format",) + CSV_COLUMNS

_OK_STATUSES = ("optimal", "converged")
_ERROR_STATUSES = ("error", "failed")
# builtin_interfaces/Time: int32 seconds, uint32 nanoseconds.
_MAX_STAMP_NS = (2**31 - 1) * 10**9 + 999_999_999


@dataclass(frozen=True, eq=False)
class EstimateRecord:
    """The estimate of one window.

    Attributes:
        index: window index (:attr:`cm_bnb_ros.pipeline.windows.Window.index`).
        start_ns, end_ns: window span ``[start_ns, end_ns)``, int ns (events' clock).
        stamp_ns: stamp of the estimate, int ns: the window centre.
        frame_id: camera frame of omega.
        omega: float64 (3,) angular velocity, rad/s, camera optical frame (read-only).
        contrast: objective at omega; upper_bound, gap: BnB certificate (NaN for local
            methods).
        status: solver status (``"optimal"``, ``"time_limit"``, ...).
        iterations, bound_evaluations: search counts.
        n_events: events the solver used; n_total: events in the window before the cap.
        seconds: solve wall time, s.
        method: ``"bnb"``, ``"bnb-continuous"``, ``"gd"``, ``"rw"``, ...

    Equality (``==``) compares every field, NaN equal to NaN.

    Raises:
        InputError: a field of the wrong type, ``omega`` not 3 numbers, negative counts,
            ``end_ns < start_ns``.
    """

    index: int
    start_ns: int
    end_ns: int
    stamp_ns: int
    frame_id: str
    omega: np.ndarray
    contrast: float
    upper_bound: float
    gap: float
    status: str
    iterations: int
    bound_evaluations: int
    n_events: int
    n_total: int
    seconds: float
    method: str

    def __post_init__(self) -> None:
        for name in _INT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"EstimateRecord.{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("index", "iterations", "bound_evaluations", "n_events", "n_total"):
            if getattr(self, name) < 0:
                raise InputError(f"EstimateRecord.{name} must be >= 0, got {getattr(self, name)}")
        if self.end_ns < self.start_ns:
            raise InputError(f"EstimateRecord: end_ns={self.end_ns} is before "
                             f"start_ns={self.start_ns}")
        for name in _FLOAT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InputError(f"EstimateRecord.{name} must be a number, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in _STR_FIELDS:
            v = getattr(self, name)
            if not isinstance(v, str):
                raise InputError(f"EstimateRecord.{name} must be a string, got {v!r}")
        try:
            w = np.array(self.omega, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"EstimateRecord.omega must be 3 numbers, got "
                             f"{self.omega!r}") from None
        if w.shape != (3,):
            raise InputError(f"EstimateRecord.omega must be 3 numbers (wx, wy, wz), got {w.size}")
        w.setflags(write=False)
        object.__setattr__(self, "omega", w)

    @classmethod
    def from_result(cls, window: Any, result: Any) -> EstimateRecord:
        """Combine a :class:`~cm_bnb_ros.pipeline.windows.Window` and the solver's
        :class:`~cm_bnb_ros.core.bnb.SolveResult` (``n_total`` from the window: its events
        before the cap; ``stamp_ns`` its centre)."""
        return cls(index=window.index, start_ns=window.start_ns, end_ns=window.end_ns,
                   stamp_ns=window.stamp_ns, frame_id=window.frame_id, omega=result.omega,
                   contrast=result.contrast, upper_bound=result.upper_bound, gap=result.gap,
                   status=result.status, iterations=result.iterations,
                   bound_evaluations=result.bound_evaluations, n_events=result.n_events,
                   n_total=max(int(window.n_total), int(result.n_total)),
                   seconds=result.seconds, method=result.method)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``omega`` a list of 3 floats)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["omega"] = [float(v) for v in self.omega]
        return d

    def to_row(self) -> dict[str, str]:
        """The CSV / report strings of every column (:data:`CSV_COLUMNS`)."""
        row: dict[str, str] = {}
        for col in CSV_COLUMNS:
            if col.startswith("omega_"):
                row[col] = repr(float(self.omega["xyz".index(col[-1])]))
            else:
                v = getattr(self, col)
                row[col] = repr(v) if isinstance(v, float) else str(v)
        return row

    @classmethod
    def from_row(cls, row: dict[str, str]) -> EstimateRecord:
        """Inverse of :meth:`to_row`.

        Raises:
            InputError: a missing column or a value that does not parse (the message names
                the column).
        """
        kw: dict[str, Any] = {}
        omega = [0.0, 0.0, 0.0]
        for col in CSV_COLUMNS:
            if col not in row or row[col] is None:
                raise InputError(f"column {col!r} is missing")
            s = row[col]
            try:
                if col.startswith("omega_"):
                    omega["xyz".index(col[-1])] = float(s)
                elif col in _INT_FIELDS:
                    kw[col] = int(s)
                elif col in _FLOAT_FIELDS:
                    kw[col] = float(s)
                else:
                    kw[col] = s
            except ValueError:
                kind = "an integer" if col in _INT_FIELDS else "a number"
                raise InputError(f"column {col!r} is {s!r}, not {kind}") from None
        return cls(omega=np.array(omega), **kw)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EstimateRecord):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if f.name == "omega":
                if not np.array_equal(a, b, equal_nan=True):
                    return False
            elif isinstance(a, float):
                if not (a == b or (math.isnan(a) and math.isnan(b))):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


def _check_record(rec: Any) -> EstimateRecord:
    if not isinstance(rec, EstimateRecord):
        raise InputError(f"expected an EstimateRecord, got {type(rec).__name__}")
    if not 0 <= rec.stamp_ns <= _MAX_STAMP_NS:
        raise InputError(f"record {rec.index}: stamp_ns={rec.stamp_ns} does not fit a ROS time "
                         "stamp (0 .. 2**31 s); shift the events' clock")
    return rec


def _level(status: str) -> int:
    if status in _OK_STATUSES:
        return 0
    if status in _ERROR_STATUSES:
        return 2
    return 1


# ==================================================================================== MCAP
class ResultsMcapWriter:
    """Streaming writer of a results bag (rosbag2 folder, MCAP storage).

    Args:
        path: the bag folder to create (must not exist; its parent must).
        topic, report_topic: topic names.
        flush_every: records per MCAP chunk (>= 1); each chunk is written and flushed to
            the file when complete, so at most ``flush_every - 1`` records are only in
            memory.

    Use as a context manager, or call :meth:`close`. :meth:`append` writes one record.

    Raises:
        BagError: the path exists or cannot be created.
        InputError: ``flush_every`` < 1.
    """

    def __init__(self, path: str | Path, *, topic: str = DEFAULT_TOPIC,
                 report_topic: str = DEFAULT_REPORT_TOPIC, flush_every: int = 1) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        if isinstance(flush_every, bool) or not isinstance(flush_every, int) or flush_every < 1:
            raise InputError(f"flush_every must be an integer >= 1, got {flush_every!r}")
        if topic == report_topic:
            raise InputError(f"topic and report_topic must differ (both {topic!r})")
        self.path = Path(path).expanduser()
        if self.path.exists():
            raise BagError(f"{self.path} already exists; choose a new path for the results bag "
                           "or delete the old one")
        if not self.path.parent.is_dir():
            raise BagError(f"cannot create {self.path}: the folder {self.path.parent} does not "
                           "exist")
        self.topic, self.report_topic = topic, report_topic
        self.flush_every = flush_every
        self.count = 0
        self._pending = 0
        self._ts = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
            self._twist = self._writer.add_connection(topic, TWIST_TYPE, typestore=self._ts)
            self._report = self._writer.add_connection(report_topic, REPORT_TYPE,
                                                       typestore=self._ts)
        except Exception as e:  # noqa: BLE001  (rosbags WriterError, OSError)
            self._abort()
            raise BagError(f"cannot create the results bag {self.path}: {e}") from None
        self._closed = False

    def _messages(self, rec: EstimateRecord) -> tuple[bytes, bytes]:
        T = self._ts.types
        sec, nsec = divmod(rec.stamp_ns, 10**9)
        header = T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=rec.frame_id)
        V = T["geometry_msgs/msg/Vector3"]
        twist = T[TWIST_TYPE](header=header, twist=T["geometry_msgs/msg/Twist"](
            linear=V(x=0.0, y=0.0, z=0.0),
            angular=V(x=float(rec.omega[0]), y=float(rec.omega[1]), z=float(rec.omega[2]))))
        KV = T["diagnostic_msgs/msg/KeyValue"]
        values = [KV(key="format", value=FORMAT_VERSION)]
        values += [KV(key=k, value=v) for k, v in rec.to_row().items()]
        report = T[REPORT_TYPE](level=_level(rec.status), name=rec.method, message=rec.status,
                                hardware_id=rec.frame_id, values=values)
        return (self._ts.serialize_cdr(twist, TWIST_TYPE),
                self._ts.serialize_cdr(report, REPORT_TYPE))

    def append(self, record: EstimateRecord) -> None:
        """Write one record (twist and report, bag time = ``stamp_ns``).

        Raises:
            InputError: not an :class:`EstimateRecord`, or a stamp outside ROS time.
            BagError: the writer is closed or the disk write fails.
        """
        if self._closed:
            raise BagError(f"{self.path} is closed; open a new ResultsMcapWriter")
        rec = _check_record(record)
        twist, report = self._messages(rec)
        try:
            self._writer.write(self._twist, rec.stamp_ns, twist)
            self._writer.write(self._report, rec.stamp_ns, report)
            self.count += 1
            self._pending += 1
            if self._pending >= self.flush_every:
                self.flush()
        except OSError as e:
            raise BagError(f"cannot write to {self.path}: {e.strerror or e}; check the "
                           "disk") from None

    def extend(self, records: Iterable[EstimateRecord]) -> None:
        """:meth:`append` each record."""
        for r in records:
            self.append(r)

    def flush(self) -> None:
        """Write the records appended so far to the file (closes the current MCAP chunk)."""
        storage = getattr(self._writer, "storage", None)
        # rosbags' MCAP storage keeps messages in a pending in-memory chunk until it
        # reaches 1 MiB; closing it early puts every record on disk as it is appended.
        if self._pending and all(hasattr(storage, a) for a in ("close_chunk", "chunk", "bio")):
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        self._pending = 0

    def close(self) -> None:
        """Finish the bag (index, summary and metadata.yaml); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        except OSError as e:
            raise BagError(f"cannot finish {self.path}: {e.strerror or e}; the records "
                           "written so far can be read with "
                           "read_results_mcap(allow_partial=True)") from None

    def _abort(self) -> None:
        self._closed = True
        try:
            self._writer.abort()
        except Exception:  # noqa: BLE001,S110  (clean-up must not mask the first error)
            pass

    def __enter__(self) -> ResultsMcapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_results_mcap(path: str | Path, records: Iterable[EstimateRecord], *,
                       topic: str = DEFAULT_TOPIC, report_topic: str = DEFAULT_REPORT_TOPIC
                       ) -> Path:
    """Write ``records`` to a new results bag (see :class:`ResultsMcapWriter`).

    Returns:
        The bag folder.
    """
    with ResultsMcapWriter(path, topic=topic, report_topic=report_topic, flush_every=1000) as w:
        w.extend(records)
    return w.path


def _mcap_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.is_file() and p.suffix == ".mcap")
    return [path] if path.is_file() else []


def _scan_unfinished(path: Path) -> tuple[list[tuple[str, int, bytes]], bool] | None:
    """Messages ``(topic, log_time, data)`` of complete chunks of an MCAP file read
    sequentially, and whether it ends properly; None if it is not MCAP at all."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message
    from mcap.stream_reader import StreamReader

    out: list[tuple[str, int, bytes]] = []
    channels: dict[int, str] = {}
    complete = False
    try:
        with open(path, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                return None
            f.seek(0)
            try:
                for rec in StreamReader(f, record_size_limit=2**30).records:
                    if isinstance(rec, Channel):
                        channels[rec.id] = rec.topic
                    elif isinstance(rec, Message) and rec.channel_id in channels:
                        out.append((channels[rec.channel_id], rec.log_time, rec.data))
                    elif isinstance(rec, Footer):
                        complete = True
            except (McapError, struct.error, EOFError, ValueError, MemoryError):
                pass  # truncated or damaged from here on: keep what came before
    except OSError:
        return None
    return out, complete


def _records_from_messages(where: str, msgs: Iterator[tuple[str, Any]], topic: str,
                           report_topic: str) -> list[EstimateRecord]:
    records: list[EstimateRecord] = []
    twists: dict[tuple[int, str], list[np.ndarray]] = {}
    for k, (top, msg) in enumerate(msgs):
        if top == report_topic:
            values = {kv.key: kv.value for kv in msg.values}
            if "format" not in values:
                raise BagError(f"{where}: report message {k} on {report_topic} is not a cm_bnb "
                               "report (no 'format' value); pass the right report_topic")
            try:
                records.append(EstimateRecord.from_row(values))
            except InputError as e:
                raise BagError(f"{where}: report message {k} on {report_topic}: {e}; the bag "
                               "is damaged or not a cm_bnb results bag") from None
        elif top == topic:
            st = msg.header.stamp
            key = (int(st.sec) * 10**9 + int(st.nanosec), str(msg.header.frame_id))
            a = msg.twist.angular
            twists.setdefault(key, []).append(np.array([a.x, a.y, a.z], np.float64))
    for r in records:
        cands = twists.get((r.stamp_ns, r.frame_id), [])
        for i, w in enumerate(cands):
            if np.array_equal(w, r.omega, equal_nan=True):
                del cands[i]
                break
        else:
            raise BagError(f"{where}: window {r.index} (stamp {r.stamp_ns} ns) has a report but "
                           f"no matching twist on {topic}; the bag is damaged or was edited")
    extra = sum(len(v) for v in twists.values())
    if extra:
        raise BagError(f"{where}: {extra} twist message(s) on {topic} have no report on "
                       f"{report_topic}; the bag is damaged or was edited")
    records.sort(key=lambda r: r.index)
    return records


def read_results_mcap(path: str | Path, *, topic: str = DEFAULT_TOPIC,
                      report_topic: str = DEFAULT_REPORT_TOPIC, allow_partial: bool = False
                      ) -> list[EstimateRecord]:
    """Read a results bag written by :class:`ResultsMcapWriter` / :func:`write_results_mcap`.

    Args:
        path: the bag folder (or its ``.mcap`` file).
        topic, report_topic: the topic names used when writing.
        allow_partial: read a bag left unclosed (a crashed run): every complete record.

    Returns:
        The records, sorted by window index.

    Raises:
        BagError: no such bag; not a bag; a bag without the report topic; reports that do
            not parse or disagree with the twists; an unclosed bag without
            ``allow_partial`` (the message says how many records it holds).
    """
    from cm_bnb_ros.io.bags import open_bag

    p = Path(path).expanduser()
    if not p.exists():
        raise BagError(f"no such results bag: {p}; check the path")
    try:
        bag = open_bag(p)
    except BagError as first:
        files = _mcap_files(p)
        scans = [s for s in (_scan_unfinished(f) for f in files) if s is not None]
        if not scans or all(done for _, done in scans):
            raise
        return _read_partial(p, scans, topic, report_topic, allow_partial, first)
    with bag:
        for name in (report_topic, topic):
            if name not in bag.topics:
                raise BagError(f"{p} has no topic {name}; it has: {bag.topic_list()}; is it a "
                               "cm_bnb results bag? pass topic/report_topic if renamed")
        msgs = ((m.topic, m.message) for m in bag.messages([topic, report_topic]))
        return _records_from_messages(str(p), msgs, topic, report_topic)


def _read_partial(p: Path, scans: list, topic: str, report_topic: str, allow_partial: bool,
                  first: BagError) -> list[EstimateRecord]:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    raw = [m for msgs, _ in scans for m in msgs if m[0] in (topic, report_topic)]

    def decoded() -> Iterator[tuple[str, Any]]:
        for top, _stamp, data in raw:
            typ = TWIST_TYPE if top == topic else REPORT_TYPE
            try:
                yield top, ts.deserialize_cdr(data, typ)
            except Exception as e:  # noqa: BLE001  (any deserialiser failure)
                raise BagError(f"{p}: a {typ} message cannot be decoded ({e}); the bag is "
                               "damaged") from None

    # A crash can fall between a record's twist and its report: drop an unpaired last twist.
    n_reports = sum(1 for m in raw if m[0] == report_topic)
    n_twists = len(raw) - n_reports
    if n_twists == n_reports + 1 and raw and raw[-1][0] == topic:
        raw = raw[:-1]
    records = _records_from_messages(str(p), decoded(), topic, report_topic)
    if not allow_partial:
        raise BagError(f"{p} was not closed (the writing run stopped early?): it lacks its "
                       f"index ({first}); it holds {len(records)} complete record(s): read them "
                       "with allow_partial=True") from None
    return records


# ===================================================================================== CSV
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

    def append(self, record: EstimateRecord) -> None:
        """Write one row and flush it.

        Raises:
            InputError: not an :class:`EstimateRecord`, or the writer is closed.
        """
        if self._f.closed:
            raise InputError(f"{self.path} is closed; open a new ResultsCsvWriter")
        if not isinstance(record, EstimateRecord):
            raise InputError(f"expected an EstimateRecord, got {type(record).__name__}")
        self._w.writerow(record.to_row())
        self._f.flush()
        self.count += 1

    def extend(self, records: Iterable[EstimateRecord]) -> None:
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


def write_results_csv(path: str | Path, records: Iterable[EstimateRecord]) -> Path:
    """Write ``records`` to a new CSV file (see :class:`ResultsCsvWriter`); returns the path."""
    with ResultsCsvWriter(path) as w:
        w.extend(records)
    return w.path


def read_results_csv(path: str | Path, *, allow_partial: bool = False) -> list[EstimateRecord]:
    """Read a CSV written by :class:`ResultsCsvWriter` / :func:`write_results_csv`.

    Args:
        path: the file.
        allow_partial: drop an incomplete last row (a run that crashed mid-write: no final
            newline) instead of failing.

    Returns:
        The records in file order.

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
    if header is None or tuple(header) != CSV_COLUMNS:
        got = ",".join(header or [])[:80]
        raise InputError(f"{p}: line 1 is not the results header (expected "
                         f"{','.join(CSV_COLUMNS)}; got {got!r})")
    out: list[EstimateRecord] = []

    def parse(row: list[str], lineno: int, hint: str = "") -> None:
        try:
            if len(row) != len(CSV_COLUMNS):
                raise InputError(f"expected {len(CSV_COLUMNS)} fields, got {len(row)}")
            out.append(EstimateRecord.from_row(dict(zip(CSV_COLUMNS, row))))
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
