"""Scanning an MCAP file record by record, without its summary or footer (ROS-free).

:func:`scan_mcap` reads an MCAP file from its start magic, one record (opcode, 8-byte
length, content) after the other, and returns an :class:`McapScan`: the schemas and
channels found (in chunks or not), the message counts per channel, the message
:class:`Block` s (each chunk that decompresses and passes its CRC, and the runs of
unchunked message records), every :class:`LostChunk` (a chunk that does not decompress,
has the wrong size or fails its CRC -- checked where the chunk has one, ``crc`` 0 meaning
none -- with the bag times and count of its messages from the MessageIndex records
written after it, else from the summary's ChunkIndex) and ONE line naming every damaged
chunk (byte offset, bag times, messages lost), the total, and where a damage that stops
the scan lies (``""`` for an intact file). The scan stops at the first record that runs
past the end of the file or is not an MCAP record; when the file's footer and summary are
intact it then goes on from the summary's chunk index, chunk by chunk (a chunk whose
record is damaged is lost). A chunk that cannot be read is left out and the scan goes on
past it (its framing is intact).

The helpers :func:`decompress`, :func:`iter_records` and :func:`message_record` read a
block's messages again (:mod:`cm_bnb_ros.io.bags.salvage`). Nothing here raises for damage.
See https://mcap.dev/spec for the format.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

__all__ = ["Block", "LostChunk", "LostSpan", "McapScan", "scan_mcap", "decompress",
           "iter_records", "message_record"]

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORDS = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
            0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
            0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata",
            0x0D: "MetadataIndex", 0x0E: "SummaryOffset", 0x0F: "DataEnd"}
_MAX_RANGE = 2**63 - 1


class _Bad(Exception):
    """A malformed record (internal): ``offset`` into the buffer parsed, what is wrong."""

    def __init__(self, offset: int, what: str) -> None:
        super().__init__(what)
        self.offset = offset
        self.what = what


# ---------------------------------------------------------------------------- MCAP
class _Buf:
    """Little-endian fields of one record's content, bounds-checked (raises :class:`_Bad`)."""

    def __init__(self, data: bytes | memoryview, what: str) -> None:
        self.data = memoryview(data)
        self.pos = 0
        self.what = what

    def take(self, n: int, field_name: str) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise _Bad(self.pos, f"{self.what} {field_name} runs past its record")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self, name: str) -> int:
        return struct.unpack("<H", self.take(2, name))[0]

    def u32(self, name: str) -> int:
        return struct.unpack("<I", self.take(4, name))[0]

    def u64(self, name: str) -> int:
        return struct.unpack("<Q", self.take(8, name))[0]

    def string(self, name: str) -> str:
        return bytes(self.take(self.u32(name), name)).decode("utf-8", "replace")


@dataclass
class Block:
    """A run of messages: one chunk (``raw`` None: decompressed when read) or unchunked
    message records (``loose``)."""

    offset: int
    start: int
    end: int
    chunk: tuple[int, int, int, str] | None = None  # (data offset, size, crc, compression)
    raw_size: int = 0
    loose: list[tuple[int, int, bytes]] = field(default_factory=list)  # (channel, time, data)


class LostSpan(NamedTuple):
    """The messages of one damaged chunk, left out of a read.

    Attributes:
        start_ns, end_ns: bag times of its first and last lost message (ns; of the topics
            asked for where the message index says which, else the chunk's own range).
        messages: how many were lost (-1: unknown, the chunk's message index is damaged).
        offset: the byte offset of its Chunk record in the file.
    """

    start_ns: int
    end_ns: int
    messages: int
    offset: int


@dataclass
class LostChunk:
    """A chunk that cannot be read: where, why, its time range (ns; -1 unknown) and the log
    times of its messages per channel id (from its MessageIndex records; ``indexed`` False
    when none could be read)."""

    offset: int
    reason: str
    start_ns: int = -1
    end_ns: int = -1
    index: dict[int, list[int]] = field(default_factory=dict)
    indexed: bool = False

    def span(self, channels: Collection[int] | None = None) -> LostSpan | None:
        """The :class:`LostSpan` of the messages of ``channels`` (None: all) in this chunk;
        None when its index says it held none of them."""
        if not self.indexed:
            return LostSpan(self.start_ns, self.end_ns, -1, self.offset)
        times = [t for c, ts in self.index.items() if channels is None or c in channels
                 for t in ts]
        if not times:
            return None
        return LostSpan(min(times), max(times), len(times), self.offset)

    def describe(self) -> str:
        """``byte N: ... (bag time a..b s, k messages)`` of the damage line."""
        sp = self.span()
        a, b = (sp.start_ns, sp.end_ns) if sp is not None else (self.start_ns, self.end_ns)
        when = f"bag time {a / 1e9:.6f}..{b / 1e9:.6f} s" if a >= 0 else "bag time unknown"
        n = "messages unknown" if sp is None or sp.messages < 0 else f"{sp.messages} messages"
        return (f"byte {self.offset}: the Chunk record cannot be read ({self.reason}); its "
                f"messages are left out ({when}, {n})")


@dataclass
class McapScan:
    """What :func:`scan_mcap` found: schemas (id -> (name, encoding, data)), channels (id
    -> (schema id, topic, message encoding, metadata)), message counts per channel, the
    message blocks, the chunks lost, the damage line ("" if none) and whether the footer
    was reached."""

    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, dict[str, str]]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    blocks: list[Block] = field(default_factory=list)
    damage: str = ""
    complete: bool = False
    lost: list[LostChunk] = field(default_factory=list)

    def lost_spans(self, channels: Collection[int] | None = None) -> list[LostSpan]:
        """The :class:`LostSpan` of every lost chunk holding messages of ``channels``
        (None: any), in file order."""
        spans = (c.span(channels) for c in self.lost)
        return [sp for sp in spans if sp is not None]


def decompress(data: bytes, compression: str, size: int, crc: int) -> bytes:
    if size > 2**32:  # a damaged header: do not allocate it
        raise ValueError(f"implausible decompressed size {size}")
    if compression == "":
        raw = data
    elif compression == "zstd":
        import zstandard

        raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        raw = lz4.frame.decompress(data)
    else:
        raise ValueError(f"unknown chunk compression {compression!r}")
    if len(raw) != size:
        raise ValueError(f"decompressed to {len(raw)} bytes, the chunk says {size}")
    if crc and zlib.crc32(raw) != crc:
        raise ValueError("CRC mismatch")
    return raw


def iter_records(data: bytes | memoryview, what: str) -> Iterator[tuple[int, int, memoryview]]:
    """``(offset, opcode, content)`` of the records of a chunk's decompressed data."""
    view = memoryview(data)
    pos = 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise _Bad(pos, f"{what}: a record header is cut")
        op, length = struct.unpack_from("<BQ", view, pos)
        if pos + 9 + length > len(view):
            raise _Bad(pos, f"{what}: a record of {length} bytes runs past the chunk")
        yield pos, op, view[pos + 9:pos + 9 + length]
        pos += 9 + length


def _parse_schema(scan: McapScan, body: memoryview) -> None:
    b = _Buf(body, "Schema")
    sid = b.u16("id")
    name, enc = b.string("name"), b.string("encoding")
    data = bytes(b.take(b.u32("data"), "data")).decode("utf-8", "replace")
    scan.schemas.setdefault(sid, (name, enc, data))


def _parse_channel(scan: McapScan, body: memoryview) -> None:
    b = _Buf(body, "Channel")
    cid, sid = b.u16("id"), b.u16("schema id")
    topic, enc = b.string("topic"), b.string("message encoding")
    meta_len = b.u32("metadata")
    mb = _Buf(b.take(meta_len, "metadata"), "Channel metadata")
    meta = {}
    while mb.pos < len(mb.data):
        k = mb.string("key")
        meta[k] = mb.string("value")
    scan.channels.setdefault(cid, (sid, topic, enc, meta))


def message_record(body: memoryview) -> tuple[int, int, memoryview]:
    """``(channel id, log time, data)`` of a Message record."""
    if len(body) < 22:
        raise _Bad(0, f"a Message record of {len(body)} bytes is shorter than its 22-byte head")
    cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
    return cid, log_time, body[22:]


def _message_index(body: memoryview) -> tuple[int, list[int]]:
    """``(channel id, log times)`` of a MessageIndex record."""
    b = _Buf(body, "MessageIndex")
    cid = b.u16("channel id")
    n = b.u32("records")
    if n % 16:
        raise _Bad(2, f"MessageIndex records of {n} bytes are not 16-byte entries")
    entries = b.take(n, "records")
    return cid, [struct.unpack_from("<Q", entries, k)[0] for k in range(0, n, 16)]


def _chunk_index(body: memoryview) -> tuple[int, int, int, int, dict[int, int]]:
    """``(start, end, chunk offset, chunk length, channel id -> MessageIndex offset)`` of
    a ChunkIndex record."""
    b = _Buf(body, "ChunkIndex")
    start, end = b.u64("start time"), b.u64("end time")
    off, length = b.u64("chunk offset"), b.u64("chunk length")
    mb = _Buf(b.take(b.u32("message index offsets"), "message index offsets"), "ChunkIndex")
    offsets = {}
    while mb.pos < len(mb.data):
        cid = mb.u16("channel id")
        offsets[cid] = mb.u64("offset")
    return start, end, off, length, offsets


def _chunk_head(body: memoryview) -> tuple[int, int, int, int, str, int, int]:
    """(start, end, raw size, crc, compression, data offset in body, data size)."""
    b = _Buf(body, "Chunk")
    start, end, raw_size = b.u64("start time"), b.u64("end time"), b.u64("size")
    crc = b.u32("crc")
    compression = b.string("compression")
    size = b.u64("records size")
    if b.pos + size > len(body):
        raise _Bad(b.pos, f"Chunk records ({size} bytes) run past the chunk record")
    return start, end, raw_size, crc, compression, b.pos, size


def _scan_chunk(scan: McapScan, raw: bytes, what: str) -> tuple[int, int]:
    """Register the schemas and channels of a decompressed chunk and count its messages;
    returns the (min, max) log time of its messages."""
    lo, hi = _MAX_RANGE, 0
    for _pos, op, body in iter_records(raw, what):
        if op == 0x03:
            _parse_schema(scan, body)
        elif op == 0x04:
            _parse_channel(scan, body)
        elif op == 0x05:
            cid, t, _ = message_record(body)
            scan.counts[cid] = scan.counts.get(cid, 0) + 1
            lo, hi = min(lo, t), max(hi, t)
    return lo, hi


def _read_chunk(scan: McapScan, off: int, body: memoryview) -> bool:
    """Register the chunk record at byte ``off`` (content ``body``): a :class:`Block`, or a
    :class:`LostChunk` (False) with the reason and the times its head gives."""
    start = stop = -1
    try:
        start, stop, raw_size, crc, comp, doff, dsize = _chunk_head(body)
        raw = decompress(bytes(body[doff:doff + dsize]), comp, raw_size, crc)
        lo, hi = _scan_chunk(scan, raw, f"the Chunk at byte {off}")
    except _Bad as e:
        reason = e.what
    except Exception as e:  # noqa: BLE001  (zstd/lz4 errors, CRC, sizes)
        reason = f"{type(e).__name__}: {e}"
    else:
        if lo <= hi:
            scan.blocks.append(Block(off, lo, hi, (off + 9 + doff, dsize, crc, comp), raw_size))
        return True
    scan.lost.append(LostChunk(off, reason, int(start), int(stop)))
    return False


def _footer_summary(scan: McapScan, f, size: int
                    ) -> list[tuple[int, int, int, int, dict[int, int]]]:
    """The ChunkIndex records of the summary the footer points to ([] when the footer or
    the summary is unreadable); its schemas and channels are registered in ``scan`` (those
    of a lost chunk are known only from there)."""
    tail = 8 + 9 + 20
    if size < 8 + tail:
        return []
    f.seek(size - tail)
    rec = f.read(tail)
    op, length = struct.unpack_from("<BQ", rec, 0)
    if rec[-8:] != _MCAP_MAGIC or op != 0x02 or length != 20:
        return []
    start = struct.unpack_from("<Q", rec, 9)[0]
    end = size - tail
    if not 8 <= start < end:
        return []
    out = []
    f.seek(start)
    try:
        for _pos, op, body in iter_records(f.read(end - start), "the summary"):
            if op == 0x08:
                out.append(_chunk_index(body))
            elif op == 0x03:
                _parse_schema(scan, body)
            elif op == 0x04:
                _parse_channel(scan, body)
    except _Bad:
        return out
    return out


def _resync(scan: McapScan, f, chunks: list[tuple[int, int, int, int, dict[int, int]]],
            stop: int) -> bool:
    """After the scan stopped at byte ``stop``: the chunks of the summary's chunk index
    (``chunks``) that end past it, read from their offsets (each one lost or a block);
    False when there are none."""
    chunks = [c for c in chunks if c[2] + c[3] > stop]
    seen = {c.offset for c in scan.lost}
    for start, end, off, length, _index in chunks:
        if off in seen:
            continue
        f.seek(off)
        head = f.read(9)
        if len(head) == 9 and struct.unpack_from("<BQ", head) == (0x06, length - 9):
            _read_chunk(scan, off, memoryview(f.read(length - 9)))
        else:
            scan.lost.append(LostChunk(off, "its record header is damaged", start, end))
    return bool(chunks)


def _from_chunk_index(scan: McapScan, f, chunks: list[tuple[int, int, int, int, dict[int, int]]]
                      ) -> None:
    """The times of the lost chunks from the summary's chunk index (``chunks``), and their
    message index where it was not read after them."""
    by_offset = {c[2]: c for c in chunks}
    for lost in scan.lost:
        c = by_offset.get(lost.offset)
        if c is None:
            continue
        lost.start_ns, lost.end_ns = c[0], c[1]
        if not lost.indexed:
            _index_lost(lost, f, c[4].values())


def _index_lost(lost: LostChunk, f, offsets: Collection[int]) -> None:
    """Fill ``lost.index`` from the MessageIndex records at ``offsets`` (bytes)."""
    for off in offsets:
        f.seek(off)
        head = f.read(9)
        if len(head) < 9:
            continue
        op, length = struct.unpack_from("<BQ", head)
        if op != 0x07 or length > 2**32:
            continue
        try:
            cid, times = _message_index(memoryview(f.read(length)))
        except _Bad:
            continue
        lost.index[cid] = times
        lost.indexed = True


def _damage_line(path: Path, scan: McapScan, stopped: str) -> str:
    """The one damage line: every lost chunk and the total, then where the scan stopped."""
    parts = []
    if scan.lost:
        known = [c.span() for c in scan.lost]
        n = sum(sp.messages for sp in known if sp is not None and sp.messages > 0)
        unknown = any(sp is None or sp.messages < 0 for sp in known)
        total = (f"{n} messages lost" if not unknown else f"at least {n} messages lost" if n
                 else "messages lost (how many is unknown)")
        parts.append(f"{len(scan.lost)} damaged chunk(s), {total}: "
                     + "; ".join(c.describe() for c in scan.lost))
    if stopped:
        parts.append(stopped)
    return f"{path}: " + "; ".join(parts) if parts else ""


def scan_mcap(path: Path) -> McapScan:
    """Scan an MCAP file record by record (see the module docstring).

    Returns:
        The :class:`McapScan`; ``damage`` names every damaged chunk and where a damage
        that stops the scan lies (byte offsets, what was expected), ``""`` for an intact
        file.
    """
    scan = McapScan()
    size = path.stat().st_size
    stopped = ""
    with open(path, "rb") as f:
        if f.read(8) != _MCAP_MAGIC:
            scan.damage = f"{path}: byte 0: expected the MCAP magic; not an MCAP file"
            return scan
        off = 8
        loose: Block | None = None
        last_lost: LostChunk | None = None  # the MessageIndex records after it are its own
        summary = False  # past the DataEnd record: the data section is complete
        framing = False  # the scan stopped on a damaged record, not at the end of the file
        notes: list[str] = []  # damaged schema, channel and message records

        def lost() -> str:
            return ("; the data section is complete (every message is read)" if summary
                    else "")

        while True:
            if off == size:
                stopped = (f"the file ends at byte {size} where a record was expected "
                           f"(truncated: no footer){lost()}")
                break
            if off + 9 > size:
                stopped = (f"byte {off}: expected a record header (opcode + 8-byte length), "
                           f"the file ends after {size - off} byte(s) (truncated){lost()}")
                break
            f.seek(off)
            op, length = struct.unpack("<BQ", f.read(9))
            name = _RECORDS.get(op)
            if name is None and op < 0x80:
                stopped = (f"byte {off}: expected an MCAP record, found opcode 0x{op:02X} "
                           f"(damaged data){lost()}")
                framing = True
                break
            end = off + 9 + length
            if end > size:
                stopped = (f"byte {off}: a {name or 'private'} record of {length} bytes runs "
                           f"past the end of the file at byte {size} (truncated){lost()}")
                framing = True
                if op == 0x06 and size - off >= 9 + 16:  # its head: the times of the lost
                    start, stop = struct.unpack("<QQ", f.read(16))
                    if start <= stop <= _MAX_RANGE:
                        scan.lost.append(LostChunk(off, "cut by the end of the file", start, stop))
                break
            if op == 0x0F:
                summary = True
            if op == 0x02:  # Footer, then the closing magic
                f.seek(end)
                tail = f.read(9)
                if tail[:8] != _MCAP_MAGIC:
                    stopped = (f"byte {end}: expected the closing MCAP magic after the footer "
                               "(damaged or cut end)")
                elif len(tail) > 8:
                    stopped = (f"byte {end + 8}: {size - end - 8} byte(s) after the end of the "
                               "MCAP data (appended; ignored)")
                else:
                    scan.complete = True
                break
            if op == 0x07 and last_lost is not None:
                try:
                    cid, times = _message_index(memoryview(f.read(length)))
                    last_lost.index[cid] = times
                    last_lost.indexed = True
                except _Bad:
                    pass
            elif op != 0x07:
                last_lost = None
            if op in (0x03, 0x04, 0x05, 0x06):
                body = memoryview(f.read(length))
                try:
                    if op == 0x03:
                        _parse_schema(scan, body)
                    elif op == 0x04:
                        _parse_channel(scan, body)
                    elif op == 0x05:
                        cid, t, data = message_record(body)
                        if loose is None:
                            loose = Block(off, t, t)
                            scan.blocks.append(loose)
                        loose.loose.append((cid, t, bytes(data)))
                        loose.start, loose.end = min(loose.start, t), max(loose.end, t)
                        scan.counts[cid] = scan.counts.get(cid, 0) + 1
                    else:
                        loose = None
                        if not _read_chunk(scan, off, body):
                            last_lost = scan.lost[-1]
                except _Bad as e:
                    notes.append(f"byte {off}: the {name} record cannot be read ({e.what}); "
                                 "its messages are left out")
            off = end
        chunks = _footer_summary(scan, f, size) if framing or scan.lost else []
        if framing and _resync(scan, f, chunks, off):
            stopped += "; the scan went on from the summary's chunk index"
        _from_chunk_index(scan, f, chunks)
    scan.damage = _damage_line(path, scan, "; ".join([*notes, stopped] if stopped else notes))
    return scan
