"""Writing rosbag2 MCAP recordings from timed message streams (ROS-free, with ``rosbags``).

The one bag writer of the package's recordings (``cm-bnb simulate``'s
:func:`cm_bnb_ros.sim.writer.write_bag` and ``cm-bnb convert``'s
:mod:`cm_bnb_ros.io.transcode`):

* :class:`Stream` -- one topic: name, type, a tie-break priority and a function giving its
  serialised messages ``(bag time ns, CDR bytes)`` in time order;
* :func:`write_streams` -- every stream into ``*.mcap`` (one file) or a rosbag2 folder,
  messages merged by (bag time, priority), written into a temporary folder beside the
  output and moved into place only when complete (a failed run leaves nothing behind);
* message builders shared by the writers: :func:`message_store` (ROS 2 Jazzy types plus
  the event messages), :func:`header`, :func:`vector3`, :func:`packet_bounds` (events cut
  into packets of fixed duration), :func:`evt3_packets` / :func:`dvs_packets` (the
  packets as ``event_camera_msgs/EventPacket`` evt3 or ``dvs_msgs/EventArray``) and
  :func:`camera_info` (``sensor_msgs/CameraInfo``, plumb_bob).

Conventions (those of ``bags/sim_*.mcap``): every message is stamped in the events' clock,
``header.stamp`` = bag time; an event packet is stamped with its first event, ``seq``
counts 0, 1, 2, ... and evt3 packets carry ``time_base`` (ns; decoded time = time_base +
the encoded microseconds). MCAP chunks are zstd-compressed unless asked otherwise, and
carry the CRC-32 of their records (:func:`write_chunk_crcs`), so that a reader detects
damage inside a chunk.
"""

from __future__ import annotations

import heapq
import os
import shutil
import struct
import tempfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import BagError, CmBnbError, ConfigError
from cm_bnb_ros.io.encoders import Evt3EncoderState, encode_dvs_event_array, encode_evt3
from cm_bnb_ros.io.events import Events

__all__ = [
    "EVENT_PACKET_TYPE",
    "DVS_ARRAY_TYPE",
    "CAMERA_INFO_TYPE",
    "Stream",
    "message_store",
    "stamp",
    "header",
    "vector3",
    "packet_bounds",
    "evt3_packets",
    "dvs_packets",
    "camera_info",
    "check_output",
    "write_streams",
    "write_chunk_crcs",
    "size_on_disk",
]

EVENT_PACKET_TYPE = "event_camera_msgs/msg/EventPacket"
DVS_ARRAY_TYPE = "dvs_msgs/msg/EventArray"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"

#: Messages of one stream: ``(bag time ns, serialised CDR bytes)`` in time order.
Messages = Callable[[], Iterator[tuple[int, bytes]]]


@dataclass(frozen=True)
class Stream:
    """One topic of a bag to write.

    Attributes:
        key: a short name of the stream (the counts of :func:`write_streams` use the topic).
        topic: the topic name (``/...``).
        msgtype: the message type (``sensor_msgs/msg/Imu``).
        priority: order of messages with equal bag times (lower first).
        messages: a function returning the stream's messages in time order.
        typestore: the rosbags Typestore holding ``msgtype`` (None: the writer's
            :func:`message_store`).
    """

    key: str
    topic: str
    msgtype: str
    priority: int
    messages: Messages
    typestore: Any = None


def message_store() -> Any:
    """A rosbags Typestore of the ROS 2 Jazzy types plus the event messages."""
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    store = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(store)
    return store


def stamp(types: Any, t_ns: int) -> Any:
    """``builtin_interfaces/Time`` of ``t_ns`` (int ns >= 0)."""
    return types["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000),
                                                nanosec=int(t_ns % 1_000_000_000))


def header(types: Any, t_ns: int, frame_id: str) -> Any:
    """``std_msgs/Header`` stamped ``t_ns`` in ``frame_id``."""
    return types["std_msgs/msg/Header"](stamp=stamp(types, t_ns), frame_id=frame_id)


def vector3(types: Any, v: Sequence[float]) -> Any:
    """``geometry_msgs/Vector3`` of 3 numbers."""
    return types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def packet_bounds(t: np.ndarray, start_ns: int, packet_ns: int) -> list[tuple[int, int]]:
    """``(a, b)`` index ranges of the non-empty packets of ``packet_ns`` ns from ``start_ns``.

    Args:
        t: int64 (N,) sorted event times, ns.
        start_ns: the start of packet 0, ns (<= t[0]).
        packet_ns: the packet length, ns (>= 1).
    """
    if t.size == 0:
        return []
    k = (t - start_ns) // packet_ns
    cuts = np.flatnonzero(np.diff(k)) + 1
    edges = np.concatenate([[0], cuts, [t.size]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def evt3_packets(store: Any, events: Events, bounds: list[tuple[int, int]], *, width: int,
                 height: int, frame_id: str, time_base_ns: int = 0
                 ) -> Iterator[tuple[int, bytes]]:
    """The packets ``events[a:b]`` as serialised evt3 ``event_camera_msgs/EventPacket``.

    One encoder state runs through the packets (a decoder must see them all, in order, to
    count the 24-bit time wraps); each packet starts with its time and row words.

    Args:
        store: the Typestore (:func:`message_store`).
        events: time-sorted events; ``t - time_base_ns`` whole microseconds.
        bounds: the packets (:func:`packet_bounds`).
        width, height: the sensor size of every packet.
        frame_id: header.frame_id.
        time_base_ns: EventPacket.time_base of every packet.

    Yields:
        ``(stamp ns = the packet's first event, CDR bytes)``.

    Raises:
        InputError: events :func:`~cm_bnb_ros.io.encoders.encode_evt3` refuses.
    """
    types = store.types
    state = Evt3EncoderState()
    for seq, (a, b) in enumerate(bounds):
        part = events[a:b]
        data = encode_evt3(part, state=state, time_base_ns=time_base_ns)
        t0 = int(part.t[0])
        msg = types[EVENT_PACKET_TYPE](
            header=header(types, t0, frame_id), height=height, width=width, seq=seq,
            time_base=time_base_ns, encoding="evt3", is_bigendian=False,
            events=np.frombuffer(data, np.uint8))
        yield t0, bytes(store.serialize_cdr(msg, EVENT_PACKET_TYPE))


def dvs_packets(events: Events, bounds: list[tuple[int, int]], *, width: int, height: int,
                frame_id: str) -> Iterator[tuple[int, bytes]]:
    """The packets ``events[a:b]`` as serialised ``dvs_msgs/EventArray`` (stamp = first
    event; :func:`~cm_bnb_ros.io.encoders.encode_dvs_event_array`)."""
    for a, b in bounds:
        part = events[a:b]
        t0 = int(part.t[0])
        yield t0, encode_dvs_event_array(part, width=width, height=height, stamp_ns=t0,
                                         frame_id=frame_id)


def camera_info(store: Any, camera: Any, t_ns: int, frame_id: str) -> bytes:
    """A serialised ``sensor_msgs/CameraInfo`` of ``camera`` (a
    :class:`~cm_bnb_ros.core.model.camera.CameraModel`: K, plumb_bob ``dist``, size; P = [K | 0],
    R = I) stamped ``t_ns``."""
    types = store.types
    k = camera.K
    p = np.zeros((3, 4))
    p[:, :3] = k
    roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                    width=0, do_rectify=False)
    msg = types[CAMERA_INFO_TYPE](
        header=header(types, t_ns, frame_id), height=camera.height, width=camera.width,
        distortion_model="plumb_bob", d=np.array(camera.dist, np.float64),
        k=k.ravel(), r=np.eye(3).ravel(), p=p.ravel(), binning_x=0, binning_y=0, roi=roi)
    return bytes(store.serialize_cdr(msg, CAMERA_INFO_TYPE))


def check_output(path: str | Path, overwrite: bool) -> Path:
    """The output path, checked: it must not exist (unless ``overwrite``) and its folder
    must.

    Raises:
        ConfigError: ``path`` exists without ``overwrite``, or its folder does not exist.
    """
    out = Path(path).expanduser()
    if out.exists() and not overwrite:
        raise ConfigError(f"{out} exists; pass overwrite=True (--overwrite) to replace it")
    if not out.parent.is_dir():
        raise ConfigError(f"the folder {out.parent} does not exist; create it first")
    return out


def size_on_disk(path: Path) -> int:
    """Bytes of a file, or of every file under a folder."""
    if path.is_file():
        return int(path.stat().st_size)
    return int(sum(f.stat().st_size for f in path.rglob("*") if f.is_file()))


def write_chunk_crcs(path: Path) -> int:
    """Write the CRC-32 of each chunk's records into its Chunk record (``uncompressed_crc``;
    rosbags' MCAP writer leaves it 0, which means "none", so damage inside a chunk would
    reach the decoders unchecked). Readers check it: rosbags, ``mcap``, and
    :mod:`cm_bnb_ros.io.bags.mcap_scan`. The file is patched in place, nothing else of it
    changes; the scan stops at the end of the data section.

    Args:
        path: an ``.mcap`` file as rosbags writes it (chunks, each followed by its
            message index).

    Returns:
        The number of chunks.

    Raises:
        BagError: the file is not a readable MCAP data section.
    """
    from cm_bnb_ros.io.bags.mcap_scan import decompress

    n = 0
    size = path.stat().st_size
    with open(path, "r+b") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise BagError(f"{path} is not an MCAP file; cannot write its chunk CRCs")
        off = 8
        while off + 9 <= size:
            f.seek(off)
            op, length = struct.unpack("<BQ", f.read(9))
            if op in (0x0F, 0x02):  # DataEnd, Footer: the data section is over
                return n
            if op == 0x06:
                body = f.read(length)
                _start, _end, raw_size, crc = struct.unpack_from("<QQQI", body, 0)
                (clen,) = struct.unpack_from("<I", body, 28)
                comp = body[32:32 + clen].decode()
                (dsize,) = struct.unpack_from("<Q", body, 32 + clen)
                data = body[40 + clen:40 + clen + dsize]
                try:
                    raw = decompress(data, comp, raw_size, 0)
                except Exception as e:  # noqa: BLE001  (zstd/lz4 errors, sizes)
                    raise BagError(f"{path}: the chunk at byte {off} cannot be read "
                                   f"({type(e).__name__}: {e}); cannot write its CRC") from None
                f.seek(off + 9 + 24)
                f.write(struct.pack("<I", zlib.crc32(raw)))
                n += 1
            off += 9 + length
    raise BagError(f"{path}: the data section ends at byte {off} without a DataEnd record; "
                   "cannot write its chunk CRCs")


def write_streams(out: Path, streams: Sequence[Stream], *, compress: bool = True
                  ) -> dict[str, int]:
    """Write ``streams`` as a rosbag2 recording with MCAP storage, replacing ``out``.

    The connections are added in the order of ``streams``; the messages are merged by
    (bag time, priority), equal keys in stream order. Everything is written into a
    temporary folder beside ``out`` first, so ``out`` is either the complete recording or
    untouched.

    Args:
        out: ``*.mcap`` for a single MCAP file, anything else for a rosbag2 folder
            (``metadata.yaml`` + ``<name>.mcap``); checked by :func:`check_output`.
        streams: the topics.
        compress: zstd-compress the MCAP chunks.

    Returns:
        Messages written per topic.

    Raises:
        BagError: the bag cannot be written; errors of the streams' functions (e.g. an
            :class:`~cm_bnb_ros.errors.InputError`) propagate as they are.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    store = None
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as e:
        raise BagError(f"cannot write {out}: {e.strerror or e}; pick a folder you can write "
                       "to") from None
    counts = {s.topic: 0 for s in streams}
    try:
        bag_dir = tmp / (out.stem if out.suffix == ".mcap" else out.name)
        writer = Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        try:
            conns = []
            for s in streams:
                ts = s.typestore
                if ts is None:
                    store = store or message_store()
                    ts = store
                conns.append(writer.add_connection(s.topic, s.msgtype, typestore=ts))

            def tagged(i: int) -> Iterator[tuple[int, int, int, bytes]]:
                for t, data in streams[i].messages():
                    yield t, streams[i].priority, i, data

            for t, _prio, i, data in heapq.merge(*(tagged(i) for i in range(len(streams))),
                                                 key=lambda m: (m[0], m[1])):
                writer.write(conns[i], t, data)
                counts[streams[i].topic] += 1
        finally:
            writer.close()
        write_chunk_crcs(bag_dir / f"{bag_dir.name}.mcap")
        if out.exists():
            if out.is_dir():
                shutil.rmtree(out)
            else:
                out.unlink()
        if out.suffix == ".mcap":
            os.replace(bag_dir / f"{bag_dir.name}.mcap", out)
        else:
            os.replace(bag_dir, out)
    except CmBnbError:
        raise
    except Exception as e:  # noqa: BLE001  (OSError, rosbags WriterError and friends)
        raise BagError(f"cannot write {out}: {type(e).__name__}: {e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return counts
