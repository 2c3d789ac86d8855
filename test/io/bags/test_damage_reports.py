"""Damage reports name every damaged chunk (issue 23): its byte offset, bag times and
messages lost, and the total; chunk CRCs are written by the project's writer and checked
by the readers; a read's lost time ranges are :class:`LostSpan` s (``ReadReport.lost``,
``Bag.lost_spans``).

The bags are made in tmp_path by the project's writer (``write_streams``) from the
messages of the bundled ``bags/sim_fast_dense.mcap`` (8 chunks), then damaged: two
chunks' compressed bytes changed, one byte of an uncompressed chunk's message flipped (a
CRC mismatch), and 100 bytes flipped at random. What must survive is checked against the
intact copy's messages and its chunk index (the ``mcap`` library's reader).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO_ROOT

from cm_bnb_ros.io.bags import LostSpan, open_bag, read_events
from cm_bnb_ros.io.bags.mcap_scan import scan_mcap
from cm_bnb_ros.io.bags.writing import Stream, write_chunk_crcs, write_streams

SIM = REPO_ROOT / "bags" / "sim_fast_dense.mcap"
EVENTS = "/event_camera/events"


def _msgs(path: Path) -> list[tuple[str, int, bytes]]:
    with open_bag(path) as bag:
        return [(m.topic, m.timestamp_ns, bytes(m.data)) for m in bag.raw_messages()]


def _rewrite(out: Path, *, compress: bool) -> Path:
    """The bundled bag's messages written by the project's writer."""
    with open_bag(SIM) as bag:
        topics = dict(bag.topics)
        msgs = _msgs(SIM)

    def stream(topic: str, k: int) -> Stream:
        return Stream(topic.strip("/"), topic, topics[topic].msgtype, k,
                      lambda: iter([(t, d) for tp, t, d in msgs if tp == topic]))

    write_streams(out, [stream(t, k) for k, t in enumerate(topics)], compress=compress)
    return out


def _chunks(path: Path) -> list[Any]:
    """The chunk index of an intact file, each entry with ``msgs``: its messages
    (topic, log time, data), read with the ``mcap`` library."""
    import io

    import zstandard
    from mcap.exceptions import EndOfFile
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        index = list(make_reader(f).get_summary().chunk_indexes)
        f.seek(0)
        chunks = [r for r in StreamReader(f, emit_chunks=True, record_size_limit=2**30).records
                  if isinstance(r, Chunk)]
    out, topics = [], {}
    for c, rec in zip(index, chunks):
        raw = (zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec.uncompressed_size)
               if rec.compression == "zstd" else rec.data)
        msgs = []
        try:
            for r in StreamReader(io.BytesIO(raw), skip_magic=True).records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    msgs.append((topics[r.channel_id], r.log_time, bytes(r.data)))
        except EndOfFile:  # the chunk's records end without a footer
            pass
        c.msgs = msgs
        out.append(c)
    assert len(out) == len(index)
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("written")
    p = _rewrite(d / "crc.mcap", compress=True)
    events, _ = read_events(p)
    return {"path": p, "data": p.read_bytes(), "msgs": _msgs(p), "chunks": _chunks(p),
            "events": events}


def _in_chunk(msgs: list, c: Any, topic: str | None = None) -> list:
    """The messages of chunk ``c`` (of ``topic``; ``msgs`` is unused: the chunk's own)."""
    return [m for m in c.msgs if topic is None or m[0] == topic]


def test_the_writer_writes_every_chunk_crc(written) -> None:
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    assert sorted(written["msgs"]) == sorted(_msgs(SIM))
    crcs = []
    with open(written["path"], "rb") as f:
        for rec in StreamReader(f, emit_chunks=True, record_size_limit=2**30).records:
            if isinstance(rec, Chunk):
                import zstandard

                raw = zstandard.ZstdDecompressor().decompress(rec.data,
                                                              max_output_size=rec.uncompressed_size)
                crcs.append((rec.uncompressed_crc, zlib.crc32(raw)))
    assert len(crcs) == len(written["chunks"]) > 1
    assert all(a == b != 0 for a, b in crcs), crcs
    assert write_chunk_crcs(written["path"]) == len(crcs)  # idempotent: the same CRCs
    assert written["path"].read_bytes() == written["data"]
    with open_bag(written["path"]) as bag:
        assert bag.damage == "" and bag.lost_spans() == []


def _spoil_chunk(data: bytearray, c: Any) -> None:
    """Change 4 bytes in the middle of a chunk's compressed records."""
    mid = c.chunk_start_offset + c.chunk_length // 2
    data[mid:mid + 4] = bytes(b ^ 0x5A for b in data[mid:mid + 4])


def test_two_damaged_chunks_are_each_named_with_their_messages(tmp_path: Path, written) -> None:
    data = bytearray(written["data"])
    chunks, msgs = written["chunks"], written["msgs"]
    hit = [chunks[1], chunks[4]]
    for c in hit:
        _spoil_chunk(data, c)
    p = tmp_path / "two.mcap"
    p.write_bytes(bytes(data))
    lost = [m for c in hit for m in _in_chunk(msgs, c)]
    assert sorted(_msgs(p), key=lambda m: (m[1], m[0])) == sorted(
        (m for m in msgs if m not in lost), key=lambda m: (m[1], m[0]))
    ev, rep = read_events(p)
    # every damaged chunk named: byte offset, bag times, messages lost; and the total
    assert rep.damage.startswith(f"{p}: 2 damaged chunk(s), {len(lost)} messages lost: ")
    for c in hit:
        n = len(_in_chunk(msgs, c))
        times = [m[1] for m in _in_chunk(msgs, c)]
        assert (f"byte {c.chunk_start_offset}: the Chunk record cannot be read" in rep.damage)
        assert (f"(bag time {min(times) / 1e9:.6f}..{max(times) / 1e9:.6f} s, {n} messages)"
                in rep.damage), rep.damage
    assert rep.damage.count("\n") == 0
    # the public spans: the event packets of each damaged chunk
    want = []
    for c in hit:
        t = [m[1] for m in _in_chunk(msgs, c, EVENTS)]
        want.append(LostSpan(min(t), max(t), len(t), c.chunk_start_offset))
    assert rep.lost == want and rep.n_lost_in_chunks == sum(s.messages for s in want) > 0
    assert f"{rep.n_lost_in_chunks} messages lost in 2 damaged chunk(s)" in rep.summary()
    assert rep.n_messages == sum(1 for m in msgs if m[0] == EVENTS) - rep.n_lost_in_chunks
    with open_bag(p) as bag:
        list(bag.raw_messages())
        assert [s.offset for s in bag.lost_spans()] == [c.chunk_start_offset for c in hit]
        assert sum(s.messages for s in bag.lost_spans()) == len(lost)
        assert bag.lost_spans("/imu")[0].messages == len(_in_chunk(msgs, hit[0], "/imu"))


def test_a_crc_mismatch_is_caught_where_the_decoder_would_not(tmp_path: Path) -> None:
    """One flipped byte in an event packet of an uncompressed chunk: with the CRC the chunk
    is lost and named; with CRC 0 (none, as rosbags writes) the flipped packet reaches the
    reader unnoticed."""
    p = _rewrite(tmp_path / "plain.mcap", compress=False)
    chunks, msgs = _chunks(p), _msgs(p)
    c = chunks[2]
    target = _in_chunk(msgs, c, EVENTS)[3][2]  # one packet's bytes
    data = bytearray(p.read_bytes())
    at = data.index(target, c.chunk_start_offset) + len(target) // 2
    data[at] ^= 0x10
    bad = tmp_path / "crc_mismatch.mcap"
    bad.write_bytes(bytes(data))
    ev, rep = read_events(bad)
    assert f"byte {c.chunk_start_offset}: the Chunk record cannot be read (ValueError: CRC " \
           "mismatch)" in rep.damage, rep.damage
    n = len(_in_chunk(msgs, c, EVENTS))
    assert [(s.offset, s.messages) for s in rep.lost] == [(c.chunk_start_offset, n)]
    assert rep.n_messages == sum(1 for m in msgs if m[0] == EVENTS) - n
    # the same damage without a CRC: every message comes back, one of them changed
    crc_at = c.chunk_start_offset + 9 + 24
    assert struct.unpack_from("<I", data, crc_at)[0] != 0
    data[crc_at:crc_at + 4] = b"\0\0\0\0"
    unchecked = tmp_path / "no_crc.mcap"
    unchecked.write_bytes(bytes(data))
    got = _msgs(unchecked)
    assert len(got) == len(msgs) and sum(a != b for a, b in zip(got, msgs)) == 1
    assert scan_mcap(unchecked).damage == ""


def test_a_chunk_whose_record_header_is_damaged_is_read_past_from_the_chunk_index(
        tmp_path: Path, written) -> None:
    """A chunk with a flipped opcode and damaged records: rosbags (which reads through the
    chunk index) fails on its CRC; the record-by-record scan stops at its opcode, and the
    summary's chunk index leads on to the chunks after it; the damaged one is named with
    its index's times."""
    data = bytearray(written["data"])
    chunks, msgs = written["chunks"], written["msgs"]
    c = chunks[3]
    data[c.chunk_start_offset] = 0x55  # not an MCAP opcode
    _spoil_chunk(data, c)
    p = tmp_path / "opcode.mcap"
    p.write_bytes(bytes(data))
    lost = _in_chunk(msgs, c)
    assert sorted(_msgs(p), key=lambda m: (m[1], m[0])) == sorted(
        (m for m in msgs if m not in lost), key=lambda m: (m[1], m[0]))
    ev, rep = read_events(p)
    assert f"byte {c.chunk_start_offset}: the Chunk record cannot be read (its record header " \
           "is damaged)" in rep.damage, rep.damage
    assert "the scan went on from the summary's chunk index" in rep.damage
    t = [m[1] for m in _in_chunk(msgs, c, EVENTS)]
    assert rep.lost == [LostSpan(min(t), max(t), len(t), c.chunk_start_offset)]


def test_flipped_bytes_lose_only_the_chunks_they_hit_and_every_loss_is_reported(
        tmp_path: Path, written) -> None:
    """100 bytes flipped at random, 50 in each of two chunks' records and the message index
    written after them (their head, compressed records, index: anywhere): no traceback; no
    changed message is read; every message of the other chunks is; every message that is
    not lies in a reported lost span; both chunks are named, with the total."""
    data = bytearray(written["data"])
    chunks, msgs = written["chunks"], written["msgs"]
    rng = np.random.default_rng(23)
    hit = [2, 5]
    where = []
    for k in hit:
        a, b = chunks[k].chunk_start_offset, chunks[k + 1].chunk_start_offset
        where += [int(x) for x in rng.choice(np.arange(a, b), 50, replace=False)]
    for w in where:
        data[w] ^= 1 << int(rng.integers(8))
    p = tmp_path / "flipped.mcap"
    p.write_bytes(bytes(data))
    got = _msgs(p)
    assert all(m in set(msgs) for m in got), "a damaged message was read as intact"
    kept = [m for k, c in enumerate(chunks) if k not in hit for m in c.msgs]
    assert sorted(got) == sorted(kept)
    with open_bag(p) as bag:
        list(bag.raw_messages())
        spans = bag.lost_spans()
        damage = bag.damage
    missing = [m for k in hit for m in chunks[k].msgs]
    assert all(any(s.start_ns <= m[1] <= s.end_ns for s in spans) for m in missing)
    assert [s.offset for s in spans] == [chunks[k].chunk_start_offset for k in hit]
    assert damage.startswith(f"{p}: 2 damaged chunk(s), {len(missing)} messages lost: ")
    ev, rep = read_events(p)  # no traceback; the events of the intact chunks
    assert rep.n_messages == sum(1 for m in kept if m[0] == EVENTS)
    assert rep.n_lost_in_chunks == sum(1 for m in missing if m[0] == EVENTS)
