"""Writing and reading per-window results as a rosbag2 MCAP bag, and the row format
shared with the CSV form (ROS-free).

One :class:`~cm_bnb_ros.core.result.WindowResult` per window; files keep its record fields
(:attr:`WindowResult.RECORD_FIELDS`), each as a string: :func:`to_row` /
:func:`from_row` (floats written with ``repr`` so they read back bit-exact; the status as
its :class:`~cm_bnb_ros.core.result.Status` string). Two file forms:

* a **rosbag2 MCAP** folder (``rosbags.rosbag2.Writer``, storage plugin MCAP), written
  here, with two topics, both stamped (bag time and header) at the window centre:

  - ``/cm_bnb/twist`` -- ``geometry_msgs/msg/TwistStamped``: ``header.stamp`` = window
    centre, ``header.frame_id`` = the camera frame, ``twist.angular`` = omega (rad/s),
    ``twist.linear`` = 0;
  - ``/cm_bnb/report`` -- ``diagnostic_msgs/msg/DiagnosticStatus``: ``name`` = method,
    ``message`` = status, ``hardware_id`` = frame id, ``level`` = :attr:`Status.level`
    (OK for ``optimal`` / ``converged``, ERROR for ``error``, WARN otherwise), and
    ``values``: every column as ``key: value`` strings (:data:`REPORT_KEYS`).

  ``ros2 bag play``/``info`` read it; :func:`read_results_mcap` rebuilds the results from
  the report topic and checks them against the twist topic.
* a **CSV** file, one header line (:data:`CSV_COLUMNS`) then one row per window:
  :mod:`cm_bnb_ros.io.results_csv`.

:class:`ResultsMcapWriter` writes as a run goes (``append``; a context manager): every
result is on disk when ``append`` returns (it closes a chunk per ``flush_every`` results
and flushes the file), so a crash loses nothing appended before it. An MCAP bag left
unclosed by a crash lacks its index and ``metadata.yaml``; :func:`read_results_mcap` says
so and, with ``allow_partial=True``, returns every complete result of it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import BagError, InputError

__all__ = [
    "CSV_COLUMNS",
    "OPTIONAL_COLUMNS",
    "REPORT_KEYS",
    "DEFAULT_TOPIC",
    "DEFAULT_REPORT_TOPIC",
    "to_row",
    "from_row",
    "ResultsMcapWriter",
    "write_results_mcap",
    "read_results_mcap",
]

DEFAULT_TOPIC = "/cm_bnb/twist"
DEFAULT_REPORT_TOPIC = "/cm_bnb/report"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
REPORT_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"
#: Format version written in every report (key ``format``): ``"2"`` added the
#: :data:`OPTIONAL_COLUMNS`; format ``"1"`` files (without them) are still read.
FORMAT_VERSION = "2"

_INT_COLUMNS = ("index", "start_ns", "end_ns", "stamp_ns", "iterations", "bound_evaluations",
                "n_events", "n_total", "lost_packets", "lost_ns")
_FLOAT_COLUMNS = ("contrast", "upper_bound", "gap", "certified_radius", "seconds")

#: CSV header (and column order): the record fields, ``omega`` as three columns.
CSV_COLUMNS: tuple[str, ...] = (
    "index", "start_ns", "end_ns", "stamp_ns", "frame_id", "omega_x", "omega_y", "omega_z",
    "contrast", "upper_bound", "gap", "certified_radius", "status", "iterations",
    "bound_evaluations", "n_events", "n_total", "seconds", "method", "lost_packets", "lost_ns")
#: Columns that older results files lack, with the value a record read from such a file
#: gets (``certified_radius``: NaN, none known; ``lost_packets``, ``lost_ns``: 0, no loss
#: known).
OPTIONAL_COLUMNS: dict[str, str] = {"certified_radius": "nan", "lost_packets": "0",
                                    "lost_ns": "0"}
#: Keys of the report's ``values`` (``format`` first, then the CSV columns).
REPORT_KEYS: tuple[str, ...] = ("format",) + CSV_COLUMNS

# builtin_interfaces/Time: int32 seconds, uint32 nanoseconds.
_MAX_STAMP_NS = (2**31 - 1) * 10**9 + 999_999_999


# ==================================================================================== rows
def to_row(result: WindowResult) -> dict[str, str]:
    """The CSV / report strings of every column (:data:`CSV_COLUMNS`, in order) of a
    result: floats (omega in rad/s, contrast, bound, gap, seconds) as their ``repr``,
    integers and strings as ``str`` (the status as its :class:`Status` value)."""
    row: dict[str, str] = {}
    for col in CSV_COLUMNS:
        if col.startswith("omega_"):
            row[col] = repr(float(result.omega["xyz".index(col[-1])]))
        else:
            v = getattr(result, col)
            row[col] = repr(v) if isinstance(v, float) else str(v)
    return row


def from_row(row: dict[str, str]) -> WindowResult:
    """The :class:`WindowResult` of a row (inverse of :func:`to_row`; fields no file keeps
    get their defaults, and a column of :data:`OPTIONAL_COLUMNS` that an older file lacks
    its value there).

    Raises:
        InputError: a missing column or a value that does not parse (the message names
            the column), or values :class:`WindowResult` rejects (an unknown status, a
            negative count, ...).
    """
    kw: dict[str, Any] = {}
    omega = [0.0, 0.0, 0.0]
    for col in CSV_COLUMNS:
        s = row.get(col)
        if s is None:
            s = OPTIONAL_COLUMNS.get(col)
            if s is None:
                raise InputError(f"column {col!r} is missing")
        try:
            if col.startswith("omega_"):
                omega["xyz".index(col[-1])] = float(s)
            elif col in _INT_COLUMNS:
                kw[col] = int(s)
            elif col in _FLOAT_COLUMNS:
                kw[col] = float(s)
            else:
                kw[col] = s
        except ValueError:
            kind = "an integer" if col in _INT_COLUMNS else "a number"
            raise InputError(f"column {col!r} is {s!r}, not {kind}") from None
    return WindowResult(omega=np.array(omega), **kw)


def _check_record(rec: Any) -> WindowResult:
    if not isinstance(rec, WindowResult):
        raise InputError(f"expected a WindowResult, got {type(rec).__name__}")
    if not 0 <= rec.stamp_ns <= _MAX_STAMP_NS:
        raise InputError(f"record {rec.index}: stamp_ns={rec.stamp_ns} does not fit a ROS time "
                         "stamp (0 .. 2**31 s); shift the events' clock")
    return rec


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

    def _messages(self, rec: WindowResult) -> tuple[bytes, bytes]:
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
        values += [KV(key=k, value=v) for k, v in to_row(rec).items()]
        report = T[REPORT_TYPE](level=rec.status.level, name=rec.method, message=str(rec.status),
                                hardware_id=rec.frame_id, values=values)
        return (self._ts.serialize_cdr(twist, TWIST_TYPE),
                self._ts.serialize_cdr(report, REPORT_TYPE))

    def append(self, record: WindowResult) -> None:
        """Write one record (twist and report, bag time = ``stamp_ns``).

        Raises:
            InputError: not a :class:`WindowResult`, or a stamp outside ROS time.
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

    def extend(self, records: Iterable[WindowResult]) -> None:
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


def write_results_mcap(path: str | Path, records: Iterable[WindowResult], *,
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
                           report_topic: str) -> list[WindowResult]:
    records: list[WindowResult] = []
    twists: dict[tuple[int, str], list[np.ndarray]] = {}
    for k, (top, msg) in enumerate(msgs):
        if top == report_topic:
            values = {kv.key: kv.value for kv in msg.values}
            if "format" not in values:
                raise BagError(f"{where}: report message {k} on {report_topic} is not a cm_bnb "
                               "report (no 'format' value); pass the right report_topic")
            try:
                records.append(from_row(values))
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
                      ) -> list[WindowResult]:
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
        if bag.damage:  # read as far as readable: a results bag says how, with allow_partial
            bag.close()
            raise BagError(bag.damage)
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
                  first: BagError) -> list[WindowResult]:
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
