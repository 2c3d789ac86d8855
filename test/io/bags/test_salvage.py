"""Damaged bags are read as far as they are readable (issue 12): cm_bnb_ros.io.bags.salvage
through open_bag / read_events.

The damaged files are made in tmp_path from real recordings: the bundled
``bags/sim_fast_dense.mcap`` (8 zstd chunks) cut at several offsets or with bytes
appended, a rosbag2 folder written with rosbags from its messages, and rosbag2 sqlite3
files whose tail is cut or overwritten. What must survive is checked against the mcap
library's own stream reader and the intact file's chunk index.
"""

from __future__ import annotations

import os
import shutil
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO_ROOT

from cm_bnb_ros.errors import BagError
from cm_bnb_ros.io.bags import LostSpan, open_bag, read_events
from cm_bnb_ros.io.bags.mcap_scan import scan_mcap
from cm_bnb_ros.io.bags.salvage import salvage

SIM = REPO_ROOT / "bags" / "sim_fast_dense.mcap"
EVENTS = "/event_camera/events"


def _msgs(path: Path) -> list[tuple[str, int, bytes]]:
    with open_bag(path) as bag:
        return [(m.topic, m.timestamp_ns, bytes(m.data)) for m in bag.raw_messages()]


def _mcap_stream_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """The oracle: what the mcap library's stream reader yields before the damage."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out, channels = [], {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, record_size_limit=2**30).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((channels[rec.channel_id], rec.log_time, bytes(rec.data)))
        except Exception:  # noqa: BLE001  the damage: keep what came before
            pass
    return out


@pytest.fixture(scope="module")
def intact() -> dict[str, Any]:
    from mcap.reader import make_reader

    with open(SIM, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    ends = [c.chunk_start_offset + c.chunk_length for c in chunks]
    # the simulator writes in time order: chunk k holds exactly the messages up to its end time
    assert all(a.message_end_time < b.message_start_time for a, b in zip(chunks, chunks[1:]))
    events, _ = read_events(SIM)
    return {"data": SIM.read_bytes(), "msgs": _msgs(SIM), "chunks": chunks, "ends": ends,
            "events": events}


def _by_time(msgs: list) -> list:
    return sorted(msgs, key=lambda m: (m[1], m[0], m[2]))


@pytest.mark.parametrize("where", ["summary", 3, "chunk2", 1_400_000, "chunk1"])
def test_truncated_mcap_keeps_every_message_of_its_intact_chunks(tmp_path: Path, intact,
                                                                 where) -> None:
    data, ends, chunks = intact["data"], intact["ends"], intact["chunks"]
    cut = {"summary": len(data) - 300, "chunk2": ends[1] + 9, "chunk1": ends[0] + 2000}.get(where, where)
    if where == 3:
        cut = ends[2] - 1  # one byte short of the third chunk's end
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:cut])
    got = _msgs(p)
    whole = [k for k, e in enumerate(ends) if e <= cut]
    t_end = chunks[whole[-1]].message_end_time if whole else -1
    want = [m for m in intact["msgs"] if m[1] <= t_end]
    assert _by_time(got) == _by_time(want) == _by_time(_mcap_stream_messages(p))
    assert len(got) == len(want) > 0
    with open_bag(p) as bag:
        assert bag.damage.count("\n") == 0 and f"{p}: " in bag.damage
        assert ("truncated" in bag.damage) or ("runs past" in bag.damage)
        # the damage line names the record the file ends in: a chunk, or the message
        # index written after each chunk
        inside = [c for c in chunks if c.chunk_start_offset < cut < c.chunk_start_offset
                  + c.chunk_length]
        if inside:
            c = inside[0]
            assert f"byte {c.chunk_start_offset}: a Chunk record of" in bag.damage
            # the cut chunk is a lost span: its head's times, the count unknown
            assert bag.damage.startswith(f"{p}: 1 damaged chunk(s), messages lost (how many "
                                         f"is unknown): byte {c.chunk_start_offset}: ")
            assert bag.lost_spans() == [LostSpan(c.message_start_time, c.message_end_time, -1,
                                                 c.chunk_start_offset)]
        else:
            assert bag.damage.startswith(f"{p}: byte ") and bag.lost_spans() == []
            if cut < ends[-1]:
                assert f"byte {ends[whole[-1]]}: a MessageIndex record of" in bag.damage
            else:
                assert "the data section is complete (every message is read)" in bag.damage
    # decoded events: exactly the first packets of the intact recording
    ev, rep = read_events(p)
    n_packets = sum(1 for m in want if m[0] == EVENTS)
    assert rep.n_messages == n_packets and len(ev) > 0
    assert ev.equals(intact["events"][:len(ev)])
    assert "damaged bag, read up to the damage" in rep.summary() and rep.damage == bag.damage


def test_mcap_with_bytes_appended_reads_every_message(tmp_path: Path, intact) -> None:
    p = tmp_path / "extra.mcap"
    p.write_bytes(intact["data"] + b"\x00garbage appended by a copy tool" * 3)
    assert _by_time(_msgs(p)) == _by_time(intact["msgs"])
    ev, rep = read_events(p)
    assert ev.equals(intact["events"])
    assert rep.damage == (f"{p}: byte {len(intact['data'])}: 96 byte(s) after the end of the "
                          "MCAP data (appended; ignored)")


def test_mcap_with_a_corrupt_chunk_keeps_the_others(tmp_path: Path, intact) -> None:
    """Rosbags opens it (the summary is intact) and fails on the chunk while reading: the
    read goes on from the salvage, skipping the messages already given."""
    data = bytearray(intact["data"])
    c = intact["chunks"][1]
    head = c.chunk_start_offset + 9 + 8 + 8 + 8 + 4
    comp_len = struct.unpack_from("<I", data, head)[0]
    data[head + 4 + comp_len + 8:head + 4 + comp_len + 12] = b"\x00\x00\x00\x00"  # zstd magic
    p = tmp_path / "bad_chunk.mcap"
    p.write_bytes(bytes(data))
    got = _msgs(p)
    lost = [m for m in intact["msgs"] if c.message_start_time <= m[1] <= c.message_end_time]
    assert _by_time(got) == _by_time([m for m in intact["msgs"] if m not in lost])
    with open_bag(p) as bag:
        list(bag.raw_messages())
        assert f"byte {c.chunk_start_offset}: the Chunk record cannot be read" in bag.damage
    ev, rep = read_events(p)
    assert rep.n_lost == sum(1 for m in lost if m[0] == EVENTS) > 0  # seq gaps counted


def test_mcap_cut_before_any_message_is_an_error(tmp_path: Path, intact) -> None:
    for cut in (8, 40, 500, 600_000):
        p = tmp_path / f"c{cut}.mcap"
        p.write_bytes(intact["data"][:cut])
        with pytest.raises(BagError, match=rf"nothing in it can be read \(.*c{cut}\.mcap: "):
            open_bag(p)
    scan = scan_mcap(tmp_path / "c8.mcap")
    assert scan.damage.endswith("where a record was expected (truncated: no footer)")


def _rosbag2_copy(src: Path, dst: Path, plugin: str) -> Path:
    """A rosbag2 folder (rosbags' Writer) holding every message of ``src``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    with open_bag(src) as bag:
        w = Writer(dst, version=9, storage_plugin=getattr(StoragePlugin, plugin))
        with w:
            conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=bag.typestore)
                     for c in bag.connections}
            for m in bag.raw_messages():
                w.write(conns[m.topic], m.timestamp_ns, bytes(m.data))
    return dst


def test_rosbag2_folder_with_a_damaged_mcap(tmp_path: Path, intact) -> None:
    folder = _rosbag2_copy(SIM, tmp_path / "folder", "MCAP")
    f = next(folder.glob("*.mcap"))
    full = _msgs(folder)
    assert _by_time(full) == _by_time(intact["msgs"])
    data = f.read_bytes()
    f.write_bytes(data[:len(data) // 2])
    got = _msgs(folder)
    assert 0 < len(got) < len(full)
    assert _by_time(got) == _by_time(_mcap_stream_messages(f))
    ev, rep = read_events(folder)
    assert ev.equals(intact["events"][:len(ev)]) and str(f) in rep.damage


def _sqlite_bag(tmp_path: Path) -> tuple[Path, list[tuple[str, int, bytes]]]:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    S = ts.types["std_msgs/msg/String"]
    folder = tmp_path / "db"
    with Writer(folder, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        a = w.add_connection("/a", "std_msgs/msg/String", typestore=ts)
        b = w.add_connection("/b", "std_msgs/msg/String", typestore=ts)
        for i in range(3000):
            data = bytes(ts.serialize_cdr(S(data=f"{i:05d}" + "x" * 200), "std_msgs/msg/String"))
            w.write(a if i % 3 else b, 10**9 + i * 1000, data)
    return folder, _msgs(folder)


@pytest.mark.parametrize("how", ["truncated", "overwritten"])
@pytest.mark.parametrize("frac", [0.3, 0.9])
def test_sqlite_bag_with_a_damaged_tail_keeps_the_readable_rows(tmp_path: Path, how: str,
                                                                frac: float) -> None:
    folder, full = _sqlite_bag(tmp_path)
    db = next(folder.glob("*.db3"))
    data = db.read_bytes()
    cut = int(len(data) * frac)
    rng = np.random.default_rng(3)
    db.write_bytes(data[:cut] if how == "truncated"
                   else data[:cut] + rng.integers(0, 256, len(data) - cut, np.uint8).tobytes())
    for path in (folder, db):
        got = _msgs(path)
        # a prefix of the messages in bag-time order (rows are written in time order)
        assert 0.5 * frac * len(full) < len(got) < len(full)
        assert got == full[:len(got)]
        with open_bag(path) as bag:
            assert str(db) in bag.damage and "\n" not in bag.damage
            assert sum(t.count for t in bag.topics.values()) == len(got)
            if how == "truncated":
                assert f"truncated at byte {cut}" in bag.damage
            assert "cannot be read (sqlite3: " in bag.damage
    assert db.read_bytes()[:cut] == data[:cut]  # the damaged file itself is left alone


def test_sqlite_bag_with_a_damaged_page_inside_reads_past_it(tmp_path: Path) -> None:
    folder, full = _sqlite_bag(tmp_path)
    db = next(folder.glob("*.db3"))
    data = bytearray(db.read_bytes())
    page = struct.unpack(">H", data[16:18])[0]
    k = len(data) // page // 2  # a page in the middle of the messages table
    data[k * page:(k + 1) * page] = np.random.default_rng(5).integers(0, 256, page, np.uint8).tobytes()
    db.write_bytes(bytes(data))
    got = _msgs(folder)
    lost = [m for m in full if m not in got]
    assert 0 < len(lost) < 40  # one page of rows (~20), not everything after it
    assert all(m in full for m in got) and got == sorted(got, key=lambda m: m[1])
    assert got[-1] == full[-1]  # the read went on to the end
    with open_bag(folder) as bag:
        assert "cannot be read (sqlite3: " in bag.damage
        assert "the read resumed past the damage at id" in bag.damage


def test_salvage_of_an_intact_file_reads_it_all_and_reports_nothing() -> None:
    r = salvage(SIM)
    try:
        assert r.damage == ""
        with open_bag(SIM) as bag:
            want = [(m.topic, m.timestamp_ns, bytes(m.data)) for m in bag.raw_messages()]
        got = [(c.topic, t, d) for c, t, d in r.messages()]
        assert got == want  # the same order as rosbags' reader, not only the same set
        counts = {c.topic: c.msgcount for c in r.connections}
        with open_bag(SIM) as bag:
            assert counts == {t.name: t.count for t in bag.topics.values()}
        start, stop = 1_050_000_000, 1_100_000_000
        sub = [(c.topic, t) for c, t, _ in r.messages(start=start, stop=stop)]
        assert sub == [(m[0], m[1]) for m in want if start <= m[1] < stop]
    finally:
        r.close()


def test_salvage_leaves_no_temporary_copy(tmp_path: Path) -> None:
    import tempfile

    folder, _ = _sqlite_bag(tmp_path)
    db = next(folder.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:200_000])
    before = set(os.listdir(tempfile.gettempdir()))
    with open_bag(db) as bag:
        assert bag.damage and len(list(bag.raw_messages())) > 0
    after = {n for n in os.listdir(tempfile.gettempdir()) if n.startswith(".cm_bnb_salvage.")}
    assert not (after - before)
    shutil.rmtree(folder)
