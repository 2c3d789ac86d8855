"""Tests of cm_bnb_ros.io.bags.reading and .events: the upstream checksums, synthetic bags and error paths.

The upstream bags (ros-event-camera test data, Apache-2.0) are read from ../shared; their
checksums are listed in shared/notes/event-formats.md.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import requires_shared, shared_dir

from cm_bnb_ros.errors import BagError, DecodeError, InputError
from cm_bnb_ros.io.bags import Bag, iter_messages, open_bag, read_events
from cm_bnb_ros.io.decoders import warm_up
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.msgs import register_event_types

TOPIC = "/event_camera/events"


def upstream(*parts: str) -> Path:
    return shared_dir() / "data" / "upstream" / Path(*parts)


def sums(ev: Events) -> tuple[int, int, int, int, int]:
    """(n, sum t mod 2**64, sum x, sum y, sum p)."""
    return (len(ev), int(ev.t.astype(np.uint64).sum(dtype=np.uint64)),
            int(ev.x.sum(dtype=np.int64)), int(ev.y.sum(dtype=np.int64)),
            int(ev.p.sum(dtype=np.int64)))


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    warm_up()


# ================================================================ upstream checksums
@requires_shared
def test_upstream_evt3_trigger_checksums() -> None:
    ev, rep = read_events(upstream("test_data_evt3_trigger"), TOPIC, skip_bad=False)
    assert rep.n_messages == 105 and rep.encodings == ("evt3",)
    assert (rep.width, rep.height) == (1280, 720)
    assert sums(ev) == (82_469, 1_222_326_831_810_000, 42_078_718, 31_656_267, 41_439)
    tr = rep.triggers
    assert (int(tr.t.sum()), int(tr.edge.sum()), int(tr.id.sum())) == (29_096_982_000, 1, 0)
    assert rep.n_bad == 0 and rep.n_dropped == 0


@requires_shared
def test_upstream_libcaer_rollover_checksums() -> None:
    ev, rep = read_events(upstream("test_data_libcaer_rollover"), TOPIC, skip_bad=False)
    assert rep.n_messages == 201 and rep.encodings == ("libcaer",)
    assert sums(ev) == (334_331, 15_762_826_572_202_229_126, 111_651_612, 82_801_007, 181_908)


@requires_shared
def test_upstream_mono_checksums() -> None:
    ev, rep = read_events(upstream("test_data_mono_cd"), skip_bad=False)  # topic auto-picked
    assert rep.msgtype == "event_array_msgs/msg/EventArray" and rep.n_messages == 2
    assert rep.encodings == ("mono",)
    assert sums(ev)[1:] == (4_950_000, 34_450, 26_450, 50)


@requires_shared
@pytest.mark.parametrize("path", ["event_camera_py/test_events_2/test_events_2_0.mcap",
                                  "event_camera_py/test_events_2"])
def test_upstream_libcaer_cmp_checksums(path: str) -> None:
    # the folder's metadata.yaml has an empty storage_identifier: read via its .mcap
    ev, rep = read_events(upstream(path), TOPIC, skip_bad=False)
    assert rep.n_messages == 100 and rep.encodings == ("libcaer_cmp",)
    assert (rep.width, rep.height) == (346, 260)
    t0 = int(ev.t[0])
    assert t0 // 1000 == 1_744_227_144_732_712 and t0 % 1000 == 0
    assert int(np.count_nonzero(ev.p == 0)) == 360_223
    assert int(np.count_nonzero(ev.p == 1)) == 211_043
    assert int(((ev.t - t0) // 1000).sum()) == 335_555_680_277


@requires_shared
def test_upstream_test_events_1_ros1_and_rosbag2_identical() -> None:
    ev1, rep1 = read_events(upstream("event_camera_py/test_events_1.bag"), TOPIC, skip_bad=False)
    ev2, rep2 = read_events(upstream("event_camera_py/test_events_1"), TOPIC, skip_bad=False)
    ev3, _ = read_events(upstream("event_camera_py/test_events_1/test_events_1.db3"), TOPIC)
    assert rep1.n_messages == rep2.n_messages == 517
    assert (rep1.width, rep1.height) == (640, 480) and rep1.encodings == ("evt3",)
    assert len(ev1) > 300_000  # 343,474 with this decoder (not an upstream figure)
    assert ev1.equals(ev2) and ev2.equals(ev3)
    assert np.array_equal(rep1.triggers.t, rep2.triggers.t)
    ev1.validate(640, 480)


@requires_shared
def test_event_packet_definition_matches_recorded_hash() -> None:
    # test_events_1/metadata.yaml records the type hash of the recorder's EventPacket
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(ts)
    meta = upstream("event_camera_py/test_events_1/metadata.yaml").read_text()
    assert ts.hash_rihs01("event_camera_msgs/msg/EventPacket") in meta


@requires_shared
def test_open_bag_topics_and_iter_messages() -> None:
    with open_bag(upstream("event_camera_py/test_events_1.bag")) as bag:
        assert isinstance(bag, Bag) and bag.format == "rosbag1" and bag.is_ros1
        info = bag.topics[TOPIC]
        assert info.msgtype == "event_camera_msgs/msg/EventPacket" and info.count == 517
        assert bag.resolve_topic("event_camera/events") == info  # leading '/' optional
    items = list(iter_messages(upstream("test_data_mono_cd"), [TOPIC]))
    assert len(items) == 2
    topic, msgtype, stamp, msg = items[0]
    assert topic == TOPIC and msgtype == "event_array_msgs/msg/EventArray"
    assert isinstance(stamp, int) and msg.encoding == "mono"


@requires_shared
def test_upstream_libcaer_cmp_event_count() -> None:
    ev, rep = read_events(upstream("event_camera_py/test_events_2/test_events_2_0.mcap"), TOPIC)
    assert len(ev) == 571_266 == rep.n_events


# ==================================================================== synthetic bags
def _store(ros1: bool = False) -> Any:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    register_event_types(ts, ros1=ros1)
    return ts


def _evt3_words(k: int) -> np.ndarray:
    """A self-contained evt3 packet: TIME_HIGH k, TIME_LOW 0, then 3 events on row k."""
    return np.array([0x8000 | k, 0x6000, 0x0000 | k, 0x2000 | 1, 0x2800 | 2, 0x2000 | 3],
                    np.uint16)


def _packet(ts: Any, k: int, words: np.ndarray, ros1: bool = False) -> Any:
    T = ts.types
    hdr = dict(stamp=T["builtin_interfaces/msg/Time"](sec=100 + k, nanosec=0), frame_id="cam")
    if ros1:
        hdr["seq"] = k
    return T["event_camera_msgs/msg/EventPacket"](
        header=T["std_msgs/msg/Header"](**hdr), height=480, width=640, seq=k, time_base=0,
        encoding="evt3", is_bigendian=False, events=words.view(np.uint8).copy())


def _write_bag(path: Path, fmt: str, packets: list[tuple[int, np.ndarray | bytes]],
               extra_topic: bool = True) -> Path:
    """Write an EventPacket bag; a ``bytes`` entry is written raw (an undeserialisable msg)."""
    ros1 = fmt == "rosbag1"
    ts = _store(ros1)
    msgtype = "event_camera_msgs/msg/EventPacket"
    if ros1:
        from rosbags.rosbag1 import Writer as W1

        writer = W1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer as W2

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = W2(path, version=8, storage_plugin=plugin)
    with writer:
        conn = writer.add_connection(TOPIC, msgtype, typestore=ts)
        if extra_topic:
            other = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
            s = ts.types["std_msgs/msg/String"](data="hello")
            writer.write(other, 1, ts.serialize_ros1(s, "std_msgs/msg/String") if ros1
                         else ts.serialize_cdr(s, "std_msgs/msg/String"))
        for k, words in packets:
            stamp = (100 + k) * 10**9
            if isinstance(words, bytes):
                writer.write(conn, stamp, words)
                continue
            msg = _packet(ts, k, words, ros1)
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conn, stamp, raw)
    return path


def _expected(ks: list[int]) -> list[tuple[int, int, int, int]]:
    return [(x, k, (k << 12) * 1000, p) for k in ks for x, p in ((1, 0), (2, 1), (3, 0))]


def _tuples(ev: Events) -> list[tuple[int, int, int, int]]:
    return list(zip(ev.x.tolist(), ev.y.tolist(), ev.t.tolist(), ev.p.tolist()))


@pytest.mark.parametrize("fmt", ["rosbag1", "sqlite3", "mcap"])
def test_bag_with_one_bad_packet_skips_and_counts_it(tmp_path: Path, fmt: str) -> None:
    bad = _evt3_words(3).copy()
    bad[4] = 0xB123  # invalid evt3 word type, at byte offset 8
    packets = [(k, _evt3_words(k)) for k in range(1, 6)]
    packets[2] = (3, bad)
    path = _write_bag(tmp_path / ("b.bag" if fmt == "rosbag1" else "b"), fmt, packets)
    ev, rep = read_events(path, TOPIC)
    assert _tuples(ev) == _expected([1, 2, 4, 5])
    assert rep.n_messages == 5 and rep.n_events == 12 and rep.n_bad == 1
    err = rep.bad_packets[0]
    assert (err.topic, err.seq, err.index) == (TOPIC, 3, 2)
    assert "0xB" in err.reason and "byte offset 8" in err.reason
    assert "1 bad packets skipped" in rep.summary()
    with pytest.raises(DecodeError, match=r"/event_camera/events seq 3: invalid evt3 .*offset 8"):
        read_events(path, TOPIC, skip_bad=False)
    # the topic is picked automatically: it is the only event topic
    assert len(read_events(path)[0]) == 12


def test_bag_with_undeserialisable_message(tmp_path: Path) -> None:
    packets = [(1, _evt3_words(1)), (2, b"\x00\x01\x00\x00\xff"), (3, _evt3_words(3))]
    path = _write_bag(tmp_path / "u", "sqlite3", packets)
    ev, rep = read_events(path, TOPIC)
    assert _tuples(ev) == _expected([1, 3])
    assert rep.n_bad == 1 and "cannot deserialise" in rep.bad_packets[0].reason
    with pytest.raises(BagError, match="cannot deserialise"):
        read_events(path, TOPIC, skip_bad=False)


def test_bag_time_window_and_seq_gaps(tmp_path: Path) -> None:
    path = _write_bag(tmp_path / "w", "mcap", [(k, _evt3_words(k)) for k in (1, 2, 3, 6, 7)])
    ev, rep = read_events(path, TOPIC, start_ns=102 * 10**9, stop_ns=107 * 10**9)
    assert _tuples(ev) == _expected([2, 3, 6])
    assert rep.n_lost == 2 and rep.t_first_ns == 102 * 10**9


def test_dvs_bags_ros1_and_ros2(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer as W1
    from rosbags.rosbag2 import Writer as W2

    want = [(5, 6, 10_000_000_020, 1), (7, 8, 11_000_000_000, 0)]
    for ros1, path in ((True, tmp_path / "dvs.bag"), (False, tmp_path / "dvs2")):
        ts = _store(ros1)
        T = ts.types
        Time = T["builtin_interfaces/msg/Time"]
        hdr = dict(stamp=Time(sec=1, nanosec=0), frame_id="dvs")
        if ros1:
            hdr["seq"] = 0
        msg = T["dvs_msgs/msg/EventArray"](
            header=T["std_msgs/msg/Header"](**hdr), height=180, width=240,
            events=[T["dvs_msgs/msg/Event"](x=5, y=6, ts=Time(sec=10, nanosec=20), polarity=True),
                    T["dvs_msgs/msg/Event"](x=7, y=8, ts=Time(sec=11, nanosec=0),
                                            polarity=False),
                    T["dvs_msgs/msg/Event"](x=300, y=8, ts=Time(sec=11, nanosec=1),
                                            polarity=False)])
        mt = "dvs_msgs/msg/EventArray"
        with (W1(path) if ros1 else W2(path, version=8)) as w:
            c = w.add_connection("/dvs/events", mt, typestore=ts)
            w.write(c, 10**9, ts.serialize_ros1(msg, mt) if ros1 else ts.serialize_cdr(msg, mt))
        ev, rep = read_events(path, "/dvs/events")
        assert _tuples(ev) == want
        assert rep.n_dropped == 1 and rep.encodings == ("dvs",)
        assert (rep.width, rep.height) == (240, 180)
        with open_bag(path) as bag:
            assert bag.standard_dvs_layout()  # so read_events took the fast path
            # the generic path (deserialise, then decode the objects) agrees
            from cm_bnb_ros.io.dvs import decode_dvs_event_array
            (_, _, _, m), = bag.messages(["/dvs/events"])
            assert _tuples(decode_dvs_event_array(m)) == want


# ======================================================================= error paths
def test_nonexistent_path(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r"no such bag: .*nope\.bag; check the path"):
        read_events(tmp_path / "nope.bag", TOPIC)
    with pytest.raises(BagError):
        list(iter_messages(tmp_path / "nope"))
    assert issubclass(BagError, InputError)


def test_empty_file(tmp_path: Path) -> None:
    for name in ("e.bag", "e.mcap", "e.db3"):
        (tmp_path / name).write_bytes(b"")
        with pytest.raises(BagError, match=r"is empty \(0 bytes\)"):
            open_bag(tmp_path / name)


def test_not_a_bag_and_corrupt_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bag"
    junk.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(BagError, match="is not a ROS bag"):
        read_events(junk, TOPIC)
    hdr = tmp_path / "hdr.bag"
    hdr.write_bytes(b"#ROSBAG V2.0\n\x05\x00\x00garbage")
    with pytest.raises(BagError, match="cannot open .*hdr.bag"):
        read_events(hdr, TOPIC)
    old = tmp_path / "old.bag"
    old.write_bytes(b"#ROSBAG V1.2\nxxxxxxxx")
    with pytest.raises(BagError, match="unsupported version"):
        open_bag(old)
    empty_dir = tmp_path / "folder"
    empty_dir.mkdir()
    with pytest.raises(BagError, match="folder without a readable rosbag2 recording"):
        open_bag(empty_dir)


def test_truncated_bags(tmp_path: Path) -> None:
    good = _write_bag(tmp_path / "g.bag", "rosbag1", [(k, _evt3_words(k)) for k in range(1, 40)])
    data = good.read_bytes()
    (tmp_path / "t.bag").write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=r"t\.bag.*(reindex|corrupt)"):
        read_events(tmp_path / "t.bag", TOPIC)
    gm = _write_bag(tmp_path / "m", "mcap", [(k, _evt3_words(k)) for k in range(1, 40)])
    mcap = next(gm.glob("*.mcap"))
    # issue 12: an MCAP cut in its summary keeps every message (see test_salvage.py)
    (tmp_path / "t.mcap").write_bytes(mcap.read_bytes()[:-100])
    ev, rep = read_events(tmp_path / "t.mcap", TOPIC)
    assert _tuples(ev) == _expected(list(range(1, 40)))
    assert "t.mcap: byte " in rep.damage and "truncated" in rep.damage
    # cut before its first message: nothing to read, the original error stands
    (tmp_path / "t0.mcap").write_bytes(mcap.read_bytes()[:30])
    with pytest.raises(BagError, match=r"t0\.mcap.*nothing in it can be read .*byte 8: a Header record"):
        read_events(tmp_path / "t0.mcap", TOPIC)


def test_wrong_suffix(tmp_path: Path) -> None:
    gm = _write_bag(tmp_path / "m", "mcap", [(1, _evt3_words(1))])
    renamed = tmp_path / "x.bin"
    shutil.copy(next(gm.glob("*.mcap")), renamed)
    with pytest.raises(BagError, match=r"holds mcap data .* rename it to \*\.mcap"):
        open_bag(renamed)


def test_missing_topic_lists_topics(tmp_path: Path) -> None:
    path = _write_bag(tmp_path / "t", "sqlite3", [(1, _evt3_words(1))])
    with pytest.raises(BagError) as ei:
        read_events(path, "/dvs/events")
    msg = str(ei.value)
    assert "'/dvs/events' is not in" in msg and "/event_camera/events" in msg
    assert "/chatter" in msg and "pass one of these" in msg and "\n" not in msg
    with pytest.raises(BagError, match="has type std_msgs/msg/String, not an event type"):
        read_events(path, "/chatter")


def test_no_or_ambiguous_event_topic(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer as W2

    ts = _store()
    path = tmp_path / "two"
    with W2(path, version=8) as w:
        for name in ("/a/events", "/b/events"):
            c = w.add_connection(name, "event_camera_msgs/msg/EventPacket", typestore=ts)
            w.write(c, 1, ts.serialize_cdr(_packet(ts, 1, _evt3_words(1)),
                                           "event_camera_msgs/msg/EventPacket"))
    with pytest.raises(BagError, match="has 2 topics of an event type.*pass the event topic"):
        read_events(path)
    assert len(read_events(path, "/b/events")[0]) == 3


@pytest.mark.parametrize("ros1", [True, False])
def test_dvs_fast_path_matches_deserialisation(tmp_path: Path, ros1: bool,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from rosbags.rosbag1 import Writer as W1
    from rosbags.rosbag2 import Writer as W2

    rng = np.random.default_rng(5)
    ts = _store(ros1)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    mt = "dvs_msgs/msg/EventArray"
    path = tmp_path / ("d.bag" if ros1 else "d")
    with (W1(path) if ros1 else W2(path, version=8)) as w:
        c = w.add_connection("/dvs/events", mt, typestore=ts)
        for k, (flen, n) in enumerate([(0, 0), (1, 1), (2, 2), (3, 3), (4, 50), (5, 7)]):
            hdr = dict(stamp=Time(sec=k, nanosec=0), frame_id="f" * flen)
            if ros1:
                hdr["seq"] = k
            evs = [T["dvs_msgs/msg/Event"](
                x=int(rng.integers(0, 250)), y=int(rng.integers(0, 190)),
                ts=Time(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9))),
                polarity=bool(rng.integers(0, 2))) for _ in range(n)]
            msg = T[mt](header=T["std_msgs/msg/Header"](**hdr), height=180, width=240,
                        events=evs)
            raw = ts.serialize_ros1(msg, mt) if ros1 else ts.serialize_cdr(msg, mt)
            w.write(c, (k + 1) * 10**9, raw)
        w.write(c, 10 * 10**9, bytes(raw)[:-3])  # a truncated message
    fast, rep_fast = read_events(path)
    monkeypatch.setattr(Bag, "standard_dvs_layout", lambda self: False)
    slow, rep_slow = read_events(path)
    assert len(fast) > 40 and fast.equals(slow)
    assert rep_fast.n_dropped == rep_slow.n_dropped > 0
    assert rep_fast.n_bad == rep_slow.n_bad == 1 and rep_fast.n_messages == 7
    assert "truncated" in rep_fast.bad_packets[0].reason
