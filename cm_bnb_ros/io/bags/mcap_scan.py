"""Scanning an MCAP file record by record, without its summary or footer (ROS-free).

:func:`scan_mcap` reads an MCAP file from its start magic, one record (opcode, 8-byte
length, content) after the other, and returns an :class:`McapScan`: the schemas and
channels found (in chunks or not), the message counts per channel, the message
:class:`Block` s (each chunk that decompresses and passes its CRC, and the runs of
unchunked message records) and ONE line saying where the damage starts (byte offset and
what was expected there; ``""`` for an intact file). The scan stops at the first record
that runs past the end of the file or is not an MCAP record; a chunk that cannot be read
is left out and the scan goes on past it (its framing is intact).

The helpers :func:`decompress`, :func:`iter_records` and :func:`message_record` read a
block's messages again (:mod:`cm_bnb_ros.io.bags.salvage`). Nothing here raises for damage.
See https://mcap.dev/spec for the format.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Block", "McapScan", "scan_mcap", "decompress", "iter_records", "message_record"]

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


@dataclass
class McapScan:
    """What :func:`scan_mcap` found: schemas (id -> (name, encoding, data)), channels (id
    -> (schema id, topic, message encoding, metadata)), message counts per channel, the
    message blocks, the damage line ("" if none) and whether the footer was reached."""

    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, dict[str, str]]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    blocks: list[Block] = field(default_factory=list)
    damage: str = ""
    complete: bool = False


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


def scan_mcap(path: Path) -> McapScan:
    """Scan an MCAP file record by record (see the module docstring).

    Returns:
        The :class:`McapScan`; ``damage`` names the first damage found (byte offset,
        what was expected), ``""`` for an intact file.
    """
    scan = McapScan()
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(8) != _MCAP_MAGIC:
            scan.damage = f"{path}: byte 0: expected the MCAP magic; not an MCAP file"
            return scan
        off = 8
        loose: Block | None = None
        summary = False  # past the DataEnd record: the data section is complete

        def lost() -> str:
            return ("; the data section is complete (every message is read)" if summary
                    else "")

        while True:
            if off == size:
                scan.damage = (f"{path}: the file ends at byte {size} where a record was "
                               f"expected (truncated: no footer){lost()}")
                break
            if off + 9 > size:
                scan.damage = (f"{path}: byte {off}: expected a record header (opcode + 8-byte "
                               f"length), the file ends after {size - off} byte(s) "
                               f"(truncated){lost()}")
                break
            f.seek(off)
            op, length = struct.unpack("<BQ", f.read(9))
            name = _RECORDS.get(op)
            if name is None and op < 0x80:
                scan.damage = (f"{path}: byte {off}: expected an MCAP record, found opcode "
                               f"0x{op:02X} (damaged data){lost()}")
                break
            end = off + 9 + length
            if end > size:
                scan.damage = (f"{path}: byte {off}: a {name or 'private'} record of {length} "
                               f"bytes runs past the end of the file at byte {size} "
                               f"(truncated){lost()}")
                break
            if op == 0x0F:
                summary = True
            if op == 0x02:  # Footer, then the closing magic
                f.seek(end)
                tail = f.read(9)
                if tail[:8] != _MCAP_MAGIC:
                    scan.damage = (f"{path}: byte {end}: expected the closing MCAP magic after "
                                   "the footer (damaged or cut end)")
                elif len(tail) > 8:
                    scan.damage = (f"{path}: byte {end + 8}: {size - end - 8} byte(s) after the "
                                   "end of the MCAP data (appended; ignored)")
                else:
                    scan.complete = True
                break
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
                        start, stop, raw_size, crc, comp, doff, dsize = _chunk_head(body)
                        what = f"the Chunk at byte {off}"
                        raw = decompress(bytes(body[doff:doff + dsize]), comp, raw_size, crc)
                        lo, hi = _scan_chunk(scan, raw, what)
                        if lo <= hi:
                            where = (off + 9 + doff, dsize, crc, comp)
                            scan.blocks.append(Block(off, lo, hi, where, raw_size))
                except _Bad as e:
                    if not scan.damage:
                        scan.damage = (f"{path}: byte {off}: the {name} record cannot be read "
                                       f"({e.what}); its messages are left out")
                except Exception as e:  # noqa: BLE001  (zstd/lz4 errors, CRC, sizes)
                    if not scan.damage:
                        scan.damage = (f"{path}: byte {off}: the {name} record cannot be read "
                                       f"({type(e).__name__}: {e}); its messages are left out")
            off = end
    return scan
