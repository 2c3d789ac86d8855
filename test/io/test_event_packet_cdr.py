"""Reading serialised EventPacket CDR in place (io.stream.read_event_packet_cdr) and decoding
it with PacketDecoder.decode_event_packet_cdr, as the node's raw subscription does."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cm_bnb_ros.errors import DecodeError
from cm_bnb_ros.io.decoders import _words, decode_packet
from cm_bnb_ros.io.encoders import Evt3EncoderState, encode_evt3
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.stream import ROS_TIME_MAX_NS, PacketDecoder, read_event_packet_cdr

rosbags_typesys = pytest.importorskip("rosbags.typesys")


def _store():
    from cm_bnb_ros.io.msgs import register_event_types

    store = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
    register_event_types(store)
    return store


STORE = _store()


def packet_cdr(payload: bytes, *, frame_id: str = "cam_optical", seq: int = 7,
               time_base: int = 0, encoding: str = "evt3", width: int = 64, height: int = 48,
               stamp_ns: int = 2_000_000_123, big: bool = False) -> bytes:
    """An EventPacket serialised by rosbags (little-endian CDR with its header)."""
    T = STORE.types
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id)
    msg = T["event_camera_msgs/msg/EventPacket"](
        header=hdr, height=height, width=width, seq=seq, time_base=time_base,
        encoding=encoding, is_bigendian=big, events=np.frombuffer(payload, np.uint8))
    return bytes(STORE.serialize_cdr(msg, "event_camera_msgs/msg/EventPacket"))


def evt3_payload(n: int = 40, seed: int = 0, t0_ns: int = 2_000_000_000) -> tuple[bytes, Events]:
    rng = np.random.default_rng(seed)
    ev = Events.from_arrays(rng.integers(0, 64, n), rng.integers(0, 48, n),
                            t0_ns + np.sort(rng.integers(0, 5_000, n)) * 1000, rng.integers(0, 2, n))
    return encode_evt3(ev, state=Evt3EncoderState()), ev


@pytest.mark.parametrize("frame_id", ["", "a", "cam_optical", "kamera_\u00e9"])
def test_fields_read_in_place_equal_the_message(frame_id) -> None:
    payload, _ = evt3_payload()
    data = packet_cdr(payload, frame_id=frame_id, seq=2**40 + 3, time_base=17, width=64,
                      height=48)
    p = read_event_packet_cdr(data, "/e")
    assert (p.frame_id, p.seq, p.time_base, p.width, p.height, p.encoding, p.is_bigendian) == (
        frame_id, 2**40 + 3, 17, 64, 48, "evt3", False)
    assert p.stamp_ns == 2_000_000_123
    assert p.events.dtype == np.uint8 and bytes(p.events) == payload
    assert np.shares_memory(p.events, np.frombuffer(data, np.uint8))  # a view, no copy


def test_decoding_the_cdr_equals_decoding_the_message_object() -> None:
    d_obj, d_cdr = PacketDecoder("/e"), PacketDecoder("/e")
    state = Evt3EncoderState()
    for k in range(4):
        _, ev = evt3_payload(30 + k, seed=k, t0_ns=2_000_000_000 + k * 6_000_000)
        payload = encode_evt3(ev, state=state)
        data = packet_cdr(payload, seq=k)
        msg = STORE.deserialize_cdr(data, "event_camera_msgs/msg/EventPacket")
        a = d_obj.decode(SimpleNamespace(header=msg.header, height=msg.height, width=msg.width,
                                         seq=msg.seq, time_base=msg.time_base,
                                         encoding=msg.encoding,
                                         is_bigendian=msg.is_bigendian, events=msg.events))
        b = d_cdr.decode_event_packet_cdr(data)
        assert a.equals(b) and len(b) == len(ev) and b.equals(ev)
    assert (d_cdr.n_messages, d_cdr.n_events, d_cdr.n_lost) == (4, d_obj.n_events, 0)


def test_every_truncation_is_a_clear_decode_error() -> None:
    payload, _ = evt3_payload(6)
    data = packet_cdr(payload)
    for n in range(len(data)):
        with pytest.raises(DecodeError, match="malformed EventPacket CDR") as e:
            read_event_packet_cdr(data[:n], "/cam/events")
        assert "/cam/events" in str(e.value) and "byte offset" in str(e.value)


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: b"\x00\x00" + d[2:], "not little-endian CDR"),
    (lambda d: b"\x01\x01" + d[2:], "not little-endian CDR"),
    (lambda d: d[:12] + (2**31).to_bytes(4, "little") + d[16:], "header.frame_id of length"),
    (lambda d: d[:12] + (0).to_bytes(4, "little") + d[16:], "header.frame_id of length"),
    (lambda d: d[:16 + 11] + b"X" + d[16 + 12:], "not NUL-terminated"),  # frame_id's NUL
    (lambda d: d[:16] + b"\xff" + d[17:], "not UTF-8"),
    (lambda d: d[:-len(b"0123")], "truncated"),
])
def test_malformed_fields_name_the_field_and_offset(mutate, needle) -> None:
    data = packet_cdr(b"0123", frame_id="cam_optical")
    with pytest.raises(DecodeError, match=needle):
        read_event_packet_cdr(mutate(data), "/e")


def test_decoder_counts_malformed_cdr_and_goes_on() -> None:
    good, ev = evt3_payload(20)
    ok = packet_cdr(good, seq=0)
    later, ev2 = evt3_payload(20, seed=3, t0_ns=2_010_000_000)
    dec = PacketDecoder("/cam/events", skip_bad=True)
    assert dec.decode_event_packet_cdr(ok).equals(ev)
    assert len(dec.decode_event_packet_cdr(ok[:40])) == 0
    assert len(dec.decode_event_packet_cdr(b"\x00\x00garbage")) == 0
    assert [e.reason.split(":")[1].strip() for e in dec.errors] == [
        "malformed EventPacket CDR", "malformed EventPacket CDR"]
    assert dec.n_messages == 3 and dec.n_events == len(ev)
    # each new packet starts with TIME_HIGH + TIME_LOW: decoding resumes
    assert dec.decode_event_packet_cdr(packet_cdr(encode_evt3(ev2, state=Evt3EncoderState()),
                                                  seq=3)).equals(ev2)
    strict = PacketDecoder("/cam/events")
    with pytest.raises(DecodeError, match="malformed EventPacket CDR"):
        strict.decode_event_packet_cdr(ok[:40])
    assert len(strict.errors) == 1


def test_bad_packets_inside_good_cdr_keep_their_errors() -> None:
    payload, _ = evt3_payload(5)
    dec = PacketDecoder("/e", skip_bad=True)
    for data, needle in ((packet_cdr(payload[:-1]), "truncated evt3 packet"),
                         (packet_cdr(payload, encoding="evt9"), "unknown event encoding"),
                         (packet_cdr(payload, big=True), "big-endian"),
                         (packet_cdr(payload, time_base=ROS_TIME_MAX_NS), "ROS time stamp")):
        assert len(dec.decode_event_packet_cdr(data)) == 0
        assert needle in dec.errors[-1].reason
    assert len(dec.errors) == 4


@pytest.mark.parametrize("enc", ["evt3", "libcaer_cmp"])
def test_read_only_words_are_decoded_in_place_like_writable_ones(enc) -> None:
    if enc == "evt3":
        payload, _ = evt3_payload(50)
    else:
        words = np.array([0x0001, 0x1002, 0x2005, 0x3803, 0x4802, 0x5081], np.uint16)
        payload = words.tobytes()
    ro = np.frombuffer(payload, np.uint8)
    assert not ro.flags.writeable
    assert np.shares_memory(_words(ro, "<u2"), ro)  # no copy
    a = decode_packet(enc, ro, 64, 48, 5)
    b = decode_packet(enc, bytearray(payload), 64, 48, 5)
    assert a.events.equals(b.events) and len(a.events) > 0
    assert a.t_range == b.t_range == (int(a.events.t.min()), int(a.events.t.max()))


def test_receive_time_is_read_from_the_message_info():
    """The middleware's receive time where the info has one (ns); None without info, without
    the key, with 0 (an RMW that does not fill it in) or a non-integer."""
    from cm_bnb_ros.io.stream import receive_time_ns

    assert receive_time_ns({"received_timestamp": 1_700_000_000_000_000_001,
                            "source_timestamp": 5}) == 1_700_000_000_000_000_001
    for info in (None, {}, {"received_timestamp": 0}, {"received_timestamp": None},
                 {"received_timestamp": 1.5}, ("b", 1)):
        assert receive_time_ns(info) is None, info
