"""What can still be read of a damaged bag file: MCAP record by record, sqlite3 row by row
(ROS-free).

:func:`salvage` is the fallback of :func:`cm_bnb_ros.io.bags.reading.open_bag` when ``rosbags``
refuses a ``.mcap`` or ``.db3`` file (a truncated file, bytes appended, a damaged
summary or tail), and of :meth:`cm_bnb_ros.io.bags.reading.Bag.raw_messages` when one fails while
it is read. It returns a :class:`SalvagedReader` with the interface of a rosbags storage
reader (``connections``, ``messages(connections, start, stop)``, ``close``) over every
message still readable, in bag-time order, and :attr:`SalvagedReader.damage`: ONE line
saying where the damage starts.

* **MCAP** is scanned from its start magic, record by record (opcode, 8-byte length,
  content; :func:`cm_bnb_ros.io.bags.mcap_scan.scan_mcap`), without the summary and footer:
  every message of every intact chunk (and of unchunked message records) is kept; the
  scan stops at the first record that runs past the end of the file or is not an MCAP
  record (then, with an intact summary, it goes on from its chunk index), and a chunk
  that does not decompress or fails its CRC is left out (the scan goes on past it). The
  damage line names every damaged chunk (byte offset, bag times, messages lost) and the
  total; :meth:`SalvagedReader.lost_spans` gives them as
  :class:`~cm_bnb_ros.io.bags.mcap_scan.LostSpan` s.
* **sqlite3**: a truncated file is read from a temporary copy padded to the size its
  header gives; the ``messages`` rows are read in id order up to the first unreadable
  page, then the read resumes past it where the table's index still leads further.

Nothing here raises for damage: a file with nothing readable gives a reader without
connections (the caller reports the original error).
"""

from __future__ import annotations

import heapq
import os
import shutil
import sqlite3
import struct
import tempfile
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import Any

from cm_bnb_ros.io.bags.mcap_scan import (Block, LostSpan, decompress, iter_records, message_record,
                                          scan_mcap)

__all__ = ["SalvagedReader", "salvage"]

_SQLITE_MAGIC = b"SQLite format 3\x00"
_MAX_RANGE = 2**63 - 1


# ------------------------------------------------------------------------- reader
def _connection(cid: int, topic: str, msgtype: str, fmt: str, msgdef: str, count: int,
                encoding: str, qos: str, owner: object) -> Any:
    from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                    MessageDefinitionFormat)

    fmts = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL,
            "omgidl": MessageDefinitionFormat.IDL}
    profiles: list = []
    if qos:
        try:
            from rosbags.rosbag2.metadata import parse_qos

            profiles = parse_qos(qos)
        except Exception:  # noqa: BLE001  (unreadable QoS: none)
            profiles = []
    definition = MessageDefinition(fmts.get(fmt, MessageDefinitionFormat.NONE),
                                   msgdef if fmt in fmts else "")
    return Connection(cid, topic, msgtype, definition, "", count,
                      ConnectionExtRosbag2(encoding or "cdr", profiles), owner)


class _McapFile:
    """One scanned MCAP file: its connections and messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.scan = scan_mcap(path)
        s = self.scan
        self.connections = []
        for cid, (sid, topic, enc, meta) in sorted(s.channels.items()):
            name, fmt, data = s.schemas.get(sid, ("", "", ""))
            self.connections.append(_connection(cid, topic, name, fmt, data, s.counts.get(cid, 0),
                                                enc, meta.get("offered_qos_profiles", ""), self))

    def blocks(self, wanted: dict[int, Any], start: int, stop: int
               ) -> list[Iterator[tuple[int, int, int, Any, bytes | None]]]:
        """One iterator per block overlapping [start, stop): a sentinel at the block's
        start time (so a block is read only when the merge reaches it), then its messages
        ``(time, block offset, index, connection, data)`` sorted by time."""
        def run(b: Block) -> Iterator[tuple[int, int, int, Any, bytes | None]]:
            yield b.start, b.offset, -1, None, None
            if b.chunk is None:
                items = b.loose
            else:
                doff, dsize, crc, comp = b.chunk
                with open(self.path, "rb") as f:
                    f.seek(doff)
                    raw = decompress(f.read(dsize), comp, b.raw_size, crc)
                items = [message_record(body) for _p, op, body in iter_records(raw, "chunk") if op == 0x05]
            msgs = [(t, i, cid, data) for i, (cid, t, data) in enumerate(items)
                    if cid in wanted and start <= t < stop]
            msgs.sort(key=lambda m: (m[0], m[1]))
            for t, i, cid, data in msgs:
                yield t, b.offset, i, wanted[cid], bytes(data)

        return [run(b) for b in self.scan.blocks if b.end >= start and b.start < stop]


class _SqliteFile:
    """The readable rows of a (possibly truncated) rosbag2 sqlite3 file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.damage = ""
        self.connections: list[Any] = []
        self.rows: list[tuple[int, int, int]] = []  # (timestamp, id, topic id)
        self._tmp: Path | None = None
        self._con: sqlite3.Connection | None = None
        try:
            self._open()
        except (sqlite3.Error, OSError) as e:
            self.damage = self.damage or f"{path}: the sqlite3 file cannot be read ({e})"
            self.connections = []
            self.rows = []

    def _open(self) -> None:
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            head = f.read(100)
        if not head.startswith(_SQLITE_MAGIC) or len(head) < 100:
            self.damage = f"{self.path}: byte 0: expected the sqlite3 header; not a sqlite3 file"
            return
        page = struct.unpack(">H", head[16:18])[0]
        page = 65536 if page == 1 else page
        pages = struct.unpack(">I", head[28:32])[0]
        target = pages * page if pages else -(-size // page) * page
        src = self.path
        if size < target:
            self.damage = (f"{self.path}: truncated at byte {size} of the {target} its header "
                           "gives")
            fd, name = tempfile.mkstemp(suffix=".db3", prefix=".cm_bnb_salvage.")
            os.close(fd)
            self._tmp = Path(name)
            shutil.copyfile(self.path, self._tmp)
            with open(self._tmp, "r+b") as f:
                # the cut page is zeroed whole (its cells past the cut would read as zeros),
                # as are the missing ones: zero pages are unreadable, the read stops there
                f.truncate(size - size % page)
                f.truncate(target)
            src = self._tmp
        con = sqlite3.connect(f"{src.resolve().as_uri()}?mode=ro", uri=True)
        self._con = con
        cols = [r[1] for r in con.execute("PRAGMA table_info(topics)")]
        qos_col = "offered_qos_profiles" if "offered_qos_profiles" in cols else "''"
        defs: dict[str, tuple[str, str]] = {}
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if "message_definitions" in tables:
            for name, enc, text in con.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM "
                    "message_definitions"):
                defs[name] = (enc, text)
        topics = list(con.execute(f"SELECT id, name, type, serialization_format, {qos_col} "
                                  "FROM topics ORDER BY id"))
        self._read_rows({int(r[0]) for r in topics})
        counts: dict[int, int] = {}
        for _t, _i, tid in self.rows:
            counts[tid] = counts.get(tid, 0) + 1
        for tid, name, typ, fmt, qos in topics:
            enc, text = defs.get(typ, ("", ""))
            self.connections.append(_connection(int(tid), name, typ, enc, text,
                                                counts.get(int(tid), 0), fmt, qos or "", self))
        self.rows.sort()

    def _read_rows(self, topic_ids: set[int]) -> None:
        """Every readable (timestamp, id, topic id) row, in id order, skipping unreadable
        pages where a later row can still be found."""
        con = self._con
        assert con is not None
        last = 0
        first_error = ""
        resumed: list[int] = []
        # garbage pages can read as rows (or as cycles of them): ids must rise, and no
        # more rows are taken than the file has room for
        budget = self.path.stat().st_size // 8 + 1000
        while True:
            try:
                for rid, tid, t in con.execute("SELECT id, topic_id, timestamp FROM messages "
                                               "WHERE id > ? ORDER BY id", (last,)):
                    budget -= 1
                    if not isinstance(rid, int) or rid <= last or budget < 0:
                        raise sqlite3.DatabaseError("row ids out of order (damaged pages)")
                    last = int(rid)
                    if tid in topic_ids and isinstance(t, int) and 0 <= t <= _MAX_RANGE:
                        self.rows.append((int(t), last, int(tid)))
                break
            except sqlite3.DatabaseError as e:
                if budget < 0:
                    first_error = first_error or f"rows after message id {last} cannot be read"
                    break
                first_error = first_error or (f"rows after message id {last} cannot be read "
                                              f"(sqlite3: {e})")
                nxt = self._next_readable(last)
                if nxt is None or nxt <= last:
                    break
                resumed.append(nxt + 1)
                last = nxt
        if resumed:
            first_error += (f"; the read resumed past the damage at id {resumed[0]}"
                            + (f" (and {len(resumed) - 1} more gap(s))" if len(resumed) > 1 else ""))
        if first_error:
            self.damage = f"{self.damage}; {first_error}" if self.damage else \
                f"{self.path}: {first_error}"

    def _next_readable(self, last: int) -> int | None:
        """A restart point past the unreadable rows after id ``last`` (the id before the
        first row that can be reached), or None."""
        con = self._con
        assert con is not None

        def probe(skip: int) -> int | None | bool:
            try:
                r = con.execute("SELECT id FROM messages WHERE id > ? ORDER BY id LIMIT 1",
                                (last + skip,)).fetchone()
            except sqlite3.DatabaseError:
                return False
            if r is not None and (not isinstance(r[0], int) or r[0] <= last + skip):
                return False  # a garbage page
            return None if r is None else int(r[0])

        step = 1
        while step < 2**40:
            found = probe(step)
            if found is not False:
                lo, hi = step // 2, step  # probe(lo) failed (or lo = 0), probe(hi) did not
                while hi - lo > 1:
                    mid = (lo + hi) // 2
                    if probe(mid) is False:
                        lo = mid
                    else:
                        hi = mid
                r = probe(hi)
                return None if r is None or r is False else r - 1
            step *= 2
        return None

    def blocks(self, wanted: dict[int, Any], start: int, stop: int
               ) -> list[Iterator[tuple[int, int, int, Any, bytes | None]]]:
        """One iterator over the wanted rows in [start, stop), by (timestamp, id)."""
        def run() -> Iterator[tuple[int, int, int, Any, bytes | None]]:
            con = self._con
            assert con is not None
            for t, rid, tid in self.rows:
                if tid in wanted and start <= t < stop:
                    try:
                        r = con.execute("SELECT data FROM messages WHERE id = ?",
                                        (rid,)).fetchone()
                    except sqlite3.DatabaseError:
                        continue
                    if r is not None and isinstance(r[0], (bytes, memoryview)):
                        yield t, 0, rid, wanted[tid], bytes(r[0])

        return [run()] if self.rows else []

    def close(self) -> None:
        if self._con is not None:
            self._con.close()
            self._con = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None


class SalvagedReader:
    """The readable messages of one or more damaged bag files, as a rosbags storage reader.

    Attributes:
        paths: the files.
        connections: rosbags ``Connection`` objects of every channel/topic found, with the
            number of readable messages as ``msgcount``.
        damage: one line naming each damaged file and where its damage starts (``""``
            when every file is intact).
    """

    def __init__(self, paths: Sequence[Path]) -> None:
        self.paths = [Path(p) for p in paths]
        self._files: list[Any] = []
        for p in self.paths:
            with open(p, "rb") as f:
                head = f.read(16)
            self._files.append(_SqliteFile(p) if head.startswith(_SQLITE_MAGIC) else _McapFile(p))
        self.connections = [c for f in self._files for c in f.connections]
        self.damage = "; ".join(d for d in (getattr(f, "damage", "") or getattr(
            getattr(f, "scan", None), "damage", "") for f in self._files) if d)

    def messages(self, connections: Collection[Any] = (), start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[Any, int, bytes]]:
        """``(connection, bag time ns, data)`` of the messages of ``connections`` (all
        when empty) with ``start <= time < stop``, in time order (ties: file order)."""
        chosen = list(connections) or self.connections
        lo = 0 if start is None else int(start)
        hi = _MAX_RANGE if stop is None else int(stop)
        its = []
        for k, f in enumerate(self._files):
            wanted = {c.id: c for c in chosen if c.owner is f}
            if wanted:
                its.extend(((t, k, off, i, c, d) for t, off, i, c, d in it)
                           for it in f.blocks(wanted, lo, hi))
        for t, _k, _off, i, conn, data in heapq.merge(*its, key=lambda m: m[:4]):
            if conn is not None:  # not a block's sentinel
                yield conn, t, data

    def lost_spans(self, topics: Collection[str] | None = None) -> list[LostSpan]:
        """The :class:`~cm_bnb_ros.io.bags.mcap_scan.LostSpan` of every damaged MCAP chunk
        holding messages of ``topics`` (None: any), by file, in file order (sqlite3 files
        have none: their lost rows have no time range)."""
        out: list[LostSpan] = []
        for f in self._files:
            if isinstance(f, _McapFile):
                cids = None if topics is None else [
                    cid for cid, ch in f.scan.channels.items() if ch[1] in topics]
                out.extend(f.scan.lost_spans(cids))
        return out

    def close(self) -> None:
        """Release the files (idempotent)."""
        for f in self._files:
            if isinstance(f, _SqliteFile):
                f.close()


def salvage(paths: Path | Sequence[Path]) -> SalvagedReader:
    """A :class:`SalvagedReader` over ``paths`` (``.mcap`` and/or ``.db3`` files)."""
    return SalvagedReader([paths] if isinstance(paths, Path) else list(paths))
