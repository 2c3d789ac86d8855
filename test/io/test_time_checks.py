"""Event times are checked (issue 12): a time_base or decoded time that would wrap int64 or
go negative is a DecodeError naming topic, packet, field and value, in every EventPacket
decoder and both dvs_msgs decoders; the stream decoder (the node's and read_events')
also refuses times outside a ROS time stamp, skips such a packet, counts it and goes on.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cm_bnb_ros.errors import DecodeError
from cm_bnb_ros.io.bags import read_events
from cm_bnb_ros.io.decoders import decode_packet, warm_up
from cm_bnb_ros.io.dvs import decode_dvs_event_array_bytes, decode_dvs_message
from cm_bnb_ros.io.encoders import encode_dvs_event_array, encode_evt3
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.stream import ROS_TIME_MAX_NS, PacketDecoder

I64 = 2**63 - 1
ONE = Events.from_arrays([3, 4], [5, 6], [1_000_000, 2_000_000], [1, 0])  # 1 ms and 2 ms


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    warm_up()


def _packets() -> dict[str, bytes]:
    """One packet of ONE's two events per encoding (packet times 1 and 2 ms)."""
    mono = np.array([(int(p) << 63) | (int(y) << 48) | (int(x) << 32) | int(t)  # ns
                     for x, y, t, p in zip(ONE.x, ONE.y, ONE.t, ONE.p)], np.uint64)
    libcaer = np.array([[(int(x) << 17) | (int(y) << 2) | (int(p) << 1) | 1, int(t) // 1000]
                        for x, y, t, p in zip(ONE.x, ONE.y, ONE.t, ONE.p)], np.uint32)
    # libcaer_cmp: TIME_HIGH 0, TIME_LOW 1000 (us), ADDR_X 3, ADDR_Y 5 (pol 1)
    cmp_ = np.array([0x0000, 0x1000 | 1000, 0x2003, 0x3000 | 0x800 | 5], np.uint16)
    return {"evt3": encode_evt3(ONE), "mono": mono.tobytes(), "libcaer": libcaer.tobytes(),
            "libcaer_cmp": cmp_.tobytes()}


@pytest.mark.parametrize("enc", ["evt3", "mono", "libcaer", "libcaer_cmp"])
def test_time_base_that_wraps_int64_is_refused(enc: str) -> None:
    data = _packets()[enc]
    ok = decode_packet(enc, data, 640, 480, 10**18, topic="/ev", seq=7)
    assert len(ok.events) > 0 and int(ok.events.t.min()) >= 10**18  # a large one is fine
    for tb in (I64, I64 - 500):
        with pytest.raises(DecodeError) as e:
            decode_packet(enc, data, 640, 480, tb, topic="/ev", seq=7)
        msg = str(e.value)
        assert msg.startswith("/ev seq 7: time_base ") and str(tb) in msg
        assert "wraps int64 or is negative" in msg and "event 0" in msg
    with pytest.raises(DecodeError, match=r"/ev seq 7: time_base -1 ns is outside \[0, 2\*\*63\)"):
        decode_packet(enc, data, 640, 480, -1, topic="/ev", seq=7)


def test_the_issue_example_no_longer_wraps() -> None:
    pkt = _packets()["mono"]
    with pytest.raises(DecodeError, match="wraps int64"):
        decode_packet("mono", pkt, 640, 480, 2**63 - 1)


def test_libcaer_negative_sensor_time_is_refused() -> None:
    words = np.array([[(3 << 17) | (5 << 2) | 1, 2**31 - 5]], np.uint32)  # the largest int32
    assert decode_packet("libcaer", words.tobytes(), 640, 480, 0).events.t[0] > 0
    neg = np.array([[(3 << 17) | (5 << 2) | 1, 0xFFFFFFF0]], np.uint32)  # ts = -16 us
    with pytest.raises(DecodeError, match=r"/c seq 2: time_base 0 ns \+ the packet's time "
                                          r"-16000 ns of event 0 = -16000 ns wraps int64 or is "
                                          "negative"):
        decode_packet("libcaer", neg.tobytes(), 640, 480, 0, topic="/c", seq=2)


def _dvs_msg(sec: int, nsec: int = 0) -> SimpleNamespace:
    ts = SimpleNamespace(sec=sec, nanosec=nsec)
    return SimpleNamespace(width=640, height=480, events=[
        SimpleNamespace(x=1, y=2, polarity=True, ts=SimpleNamespace(sec=1, nanosec=0)),
        SimpleNamespace(x=3, y=4, polarity=False, ts=ts)])


def test_dvs_decoders_refuse_negative_and_wrapping_times() -> None:
    assert decode_dvs_message(_dvs_msg(5), "/d", 3)[0].t.tolist() == [10**9, 5 * 10**9]
    for sec in (-1, 2**62):
        with pytest.raises(DecodeError, match=rf"/d seq 3: dvs_msgs/Event 1 has ts.sec = {sec}: "
                                              "its time in ns wraps int64 or is negative"):
            decode_dvs_message(_dvs_msg(sec), "/d", 3)
    # serialised CDR: ts.sec is int32 on the wire; a mutated message can hold a negative one
    good = encode_dvs_event_array(ONE, width=640, height=480, stamp_ns=0)
    assert decode_dvs_event_array_bytes(good, ros1=False).events.equals(ONE)
    bad = bytearray(good)
    start = len(good) - 15 - 14  # the first record (13 bytes + 1 pad) before the last (15)
    bad[start + 4:start + 8] = (-3).to_bytes(4, "little", signed=True)
    with pytest.raises(DecodeError, match=r"/d seq 9: dvs_msgs/Event 0 has ts.sec = -3"):
        decode_dvs_event_array_bytes(bytes(bad), ros1=False, topic="/d", seq=9)
    bad = bytearray(good)
    bad[start + 8:start + 12] = (10**9 + 5).to_bytes(4, "little")
    with pytest.raises(DecodeError, match=r"dvs_msgs/Event 0 has ts.nanosec = 1000000005"):
        decode_dvs_event_array_bytes(bytes(bad), ros1=False, topic="/d", seq=9)


def _packet_msg(seq: int, time_base: int, enc: str = "mono") -> SimpleNamespace:
    return SimpleNamespace(header=None, seq=seq, encoding=enc, events=_packets()[enc],
                           width=640, height=480, time_base=time_base, is_bigendian=False)


def test_stream_decoder_skips_counts_and_goes_on() -> None:
    d = PacketDecoder("/ev", skip_bad=True)
    stream = [(0, 10), (1, 2**62), (2, I64), (3, ROS_TIME_MAX_NS - 1_500_000), (4, 20)]
    got = [d.decode(_packet_msg(seq, tb)).t.tolist() for seq, tb in stream]
    assert got[0] == [1_000_010, 2_000_010] and got[4] == [1_000_020, 2_000_020]
    assert got[1] == got[2] == got[3] == []
    assert d.n_messages == 5 and d.n_events == 4
    assert [(e.seq, e.index) for e in d.errors] == [(1, 1), (2, 2), (3, 3)]
    r1, r2, r3 = (e.reason for e in d.errors)
    assert r1.startswith("/ev seq 1 (message 1): time_base 4611686018427387904 ns is outside a "
                         "ROS time stamp's range [0, 2**31 s)")
    assert r2.startswith("/ev seq 2: time_base 9223372036854775807 ns + the packet's time of "
                         "event 0 is -") and "wraps int64" in r2
    assert r3.startswith("/ev seq 3 (message 3): time_base ") and "of event 1 is " in r3
    assert "outside a ROS time stamp's range" in r3  # event 0 fits, event 1 does not
    strict = PacketDecoder("/ev", skip_bad=False)
    with pytest.raises(DecodeError, match=r"/ev seq 1 \(message 0\): time_base 4611686018427387904"):
        strict.decode(_packet_msg(1, 2**62))


def test_stream_decoder_checks_dvs_times_too() -> None:
    d = PacketDecoder("/dvs", skip_bad=True)
    # a ROS 1 dvs_msgs/EventArray (uint32 seconds) with one event at 3e9 s
    ros1_late = bytearray(12) + (0).to_bytes(4, "little")  # seq, stamp, empty frame_id
    ros1_late += (480).to_bytes(4, "little") + (640).to_bytes(4, "little")
    ros1_late += (1).to_bytes(4, "little")
    ros1_late += (3).to_bytes(2, "little") + (4).to_bytes(2, "little")
    ros1_late += (3_000_000_000).to_bytes(4, "little") + (0).to_bytes(4, "little") + b"\x01"
    assert len(d.decode_dvs_bytes(bytes(ros1_late), ros1=True)) == 0  # 3e9 s: ROS 1 only
    assert d.n_messages == 1 and len(d.errors) == 1
    assert "ts of event 0 is 3000000000000000000 ns: outside a ROS time stamp's range" \
        in d.errors[0].reason
    assert len(d.decode(_dvs_msg(7))) == 2  # and goes on


def test_read_events_skips_a_packet_with_a_bad_time_base(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    ts = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(ts)
    T = ts.types
    mt = "event_camera_msgs/msg/EventPacket"
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/ev", mt, typestore=ts)
        for seq, tb in enumerate((0, 5_000_000_000, I64 - 100, 2**62, 9_000_000_000)):
            msg = T[mt](header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=seq, nanosec=0), frame_id="c"),
                height=480, width=640, seq=seq, time_base=tb, encoding="evt3",
                is_bigendian=False, events=np.frombuffer(_packets()["evt3"], np.uint8))
            w.write(c, seq * 10**9, bytes(ts.serialize_cdr(msg, mt)))
    ev, rep = read_events(tmp_path / "b")
    assert ev.t.tolist() == [tb + t for tb in (0, 5_000_000_000, 9_000_000_000)
                             for t in (1_000_000, 2_000_000)]
    assert rep.n_messages == 5 and rep.n_bad == 2
    assert [(e.seq, e.index) for e in rep.bad_packets] == [(2, 2), (3, 3)]
    assert "time_base 9223372036854775707" in rep.bad_packets[0].reason
    assert "2 bad packets skipped (first: seq 2: /ev seq 2: time_base" in rep.summary()
    with pytest.raises(DecodeError, match="/ev seq 2: time_base 9223372036854775707"):
        read_events(tmp_path / "b", skip_bad=False)
