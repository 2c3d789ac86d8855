"""Opening bags and reading their messages (ROS-free, built on ``rosbags``).

:func:`open_bag` gives a :class:`Bag`: its topics, and its messages in bag-time order,
serialised or deserialised (:func:`iter_messages` for a one-off pass). Decoding an event
topic into events is :func:`cm_bnb_ros.io.bags.events.read_events`.

Supported inputs:

* ROS 1 ``.bag`` files (indexed, uncompressed/bz2/lz4 chunks),
* rosbag2 folders (``metadata.yaml`` + sqlite3 ``.db3`` or ``.mcap`` files); a folder whose
  metadata rosbags rejects (e.g. an empty ``storage_identifier``) is read from its storage
  files directly,
* bare ``.mcap`` and ``.db3`` files.

A damaged ``.mcap`` or ``.db3`` (truncated, bytes appended, a bad summary or tail; in a
rosbag2 folder too) is read as far as it is readable (:mod:`cm_bnb_ros.io.bags.salvage`: every
message of its intact chunks, every readable row), whether ``rosbags`` refuses it at
opening or fails on it while reading (a chunk's CRC is checked where it has one);
:attr:`Bag.damage` then says in one line where the damage is (every damaged chunk, and
the messages lost in all), :meth:`Bag.lost_spans` gives the damaged chunks' time ranges.

Message definitions come from the bag where it embeds them; the event-camera types
(:mod:`cm_bnb_ros.io.msgs`) and the ROS 1 Noetic / ROS 2 Jazzy standard types fill in
whatever the bag lacks (:func:`cm_bnb_ros.io.bags.typestore.build_typestore`).

Every failure is a :class:`~cm_bnb_ros.errors.BagError` with a one-line message that
says what to do.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from cm_bnb_ros.errors import BagError, CmBnbError
from cm_bnb_ros.io.bags.mcap_scan import LostSpan
from cm_bnb_ros.io.bags.typestore import build_typestore
from cm_bnb_ros.io.decoders import EVENT_PACKET_TYPES
from cm_bnb_ros.io.dvs import DVS_ARRAY_TYPES
from cm_bnb_ros.io.msgs import event_type_defs

if TYPE_CHECKING:
    from rosbags.interfaces import Connection

__all__ = [
    "EVENT_TYPES",
    "Bag",
    "LostSpan",
    "BagMessage",
    "RawMessage",
    "TopicInfo",
    "open_bag",
    "iter_messages",
]

#: Message types :func:`~cm_bnb_ros.io.bags.events.read_events` can decode.
EVENT_TYPES: tuple[str, ...] = EVENT_PACKET_TYPES + DVS_ARRAY_TYPES

_MAGIC_ROS1 = b"#ROSBAG V2.0\n"
_MAGIC_MCAP = b"\x89MCAP"
_MAGIC_SQLITE = b"SQLite format 3\x00"


class TopicInfo(NamedTuple):
    """A topic of a bag: name, message type and number of messages."""

    name: str
    msgtype: str
    count: int


class BagMessage(NamedTuple):
    """One message: topic, message type, bag time stamp (ns) and the deserialised object."""

    topic: str
    msgtype: str
    timestamp_ns: int
    message: Any


class RawMessage(NamedTuple):
    """One message as stored: topic, message type, bag time stamp (ns) and its bytes."""

    topic: str
    msgtype: str
    timestamp_ns: int
    data: bytes | memoryview


def _sniff(path: Path) -> str:
    """'rosbag1', 'mcap' or 'sqlite3' from a file's first bytes (BagError otherwise)."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as e:
        raise BagError(f"cannot read {path}: {e.strerror}; check the file's permissions") from None
    if size == 0:
        raise BagError(f"{path} is empty (0 bytes); the recording was not written: "
                       "record it again")
    if head.startswith(_MAGIC_ROS1):
        return "rosbag1"
    if head.startswith(_MAGIC_MCAP):
        return "mcap"
    if head.startswith(_MAGIC_SQLITE):
        return "sqlite3"
    if head.startswith(b"#ROSBAG"):
        version = head.split(b"\n")[0].decode(errors="replace")
        raise BagError(f"{path} is a ROS 1 bag of an unsupported version ({version}); "
                       "only '#ROSBAG V2.0' bags can be read: migrate it with ROS 1 tools")
    raise BagError(f"{path} is not a ROS bag (expected a ROS 1 .bag, an .mcap or a rosbag2 "
                   "sqlite3 .db3 file, or a rosbag2 folder); pass the path of a recording")


class Bag:
    """An open bag (use :func:`open_bag`); a context manager.

    Attributes:
        path: the path given.
        format: ``"rosbag1"``, ``"rosbag2"`` (a folder), ``"mcap"`` or ``"sqlite3"`` (a file).
        topics: topic name -> :class:`TopicInfo`, sorted by name.
        typestore: the rosbags Typestore used to deserialise.
        is_ros1: messages are ROS 1 serialised.
        damage: one line saying where the damage of a damaged file starts (``""`` for an
            intact bag); set at opening or when a read runs into damage.
    """

    def __init__(self, path: Path, fmt: str, readers: list[Any], is_ros1: bool,
                 files: list[list[Path]] | None = None) -> None:
        self.path = path
        self.format = fmt
        self.is_ros1 = is_ros1
        self._readers = readers
        # the storage files of each reader (for reading a damaged one by salvage; [] none)
        self._files = files if files is not None else [[] for _ in readers]
        self.damage = "; ".join(d for d in (getattr(r, "damage", "") for r in readers) if d)
        self._closed = False
        self.connections: list[Connection] = [c for r in readers for c in r.connections]
        counts: dict[str, list] = {}
        for c in self.connections:
            entry = counts.setdefault(c.topic, [c.msgtype, 0])
            entry[1] += int(c.msgcount or 0)
        self.topics: dict[str, TopicInfo] = {
            k: TopicInfo(k, v[0], v[1]) for k, v in sorted(counts.items())}
        self.typestore = build_typestore(self.connections, is_ros1, path)

    # ----------------------------------------------------------------- topics
    def topic_list(self) -> str:
        """One-line description of the topics: ``/a (type, N msgs), ...``."""
        if not self.topics:
            return "(the bag has no topics)"
        return ", ".join(f"{t.name} ({t.msgtype}, {t.count} msgs)" for t in self.topics.values())

    def resolve_topic(self, topic: str) -> TopicInfo:
        """The :class:`TopicInfo` of ``topic`` (a missing leading '/' is tolerated).

        Raises:
            BagError: no such topic; the message lists the topics that exist.
        """
        if topic in self.topics:
            return self.topics[topic]
        alt = topic[1:] if topic.startswith("/") else "/" + topic
        if alt in self.topics:
            return self.topics[alt]
        raise BagError(f"topic {topic!r} is not in {self.path}; it has: {self.topic_list()}; "
                       "pass one of these")

    def standard_dvs_layout(self) -> bool:
        """True if the bag's dvs_msgs/EventArray, Event, Header and Time definitions are the
        standard ones, so serialised arrays can be decoded without deserialising them."""
        from rosbags.typesys import Stores, get_typestore

        ours = event_type_defs()
        base = get_typestore(Stores.ROS1_NOETIC if self.is_ros1 else Stores.ROS2_JAZZY).fielddefs
        have = self.typestore.fielddefs
        want = {k: ours[k] for k in ("dvs_msgs/msg/EventArray", "dvs_msgs/msg/Event")}
        for k in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
            want[k] = base[k]
        if any(have.get(k) != v for k, v in want.items()):
            return False
        return self.is_ros1 or all(
            getattr(c.ext, "serialization_format", "cdr") == "cdr" for c in self.connections
            if c.msgtype == "dvs_msgs/msg/EventArray")

    def event_topics(self) -> list[TopicInfo]:
        """Topics whose type :func:`~cm_bnb_ros.io.bags.events.read_events` decodes."""
        return [t for t in self.topics.values() if t.msgtype in EVENT_TYPES]

    # --------------------------------------------------------------- messages
    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path} is closed; open it again with open_bag()")

    def raw_messages(self, topics: Collection[str] | None = None, *,
                     start_ns: int | None = None, stop_ns: int | None = None
                     ) -> Iterator[RawMessage]:
        """Serialised messages in bag-time order: (topic, msgtype, timestamp_ns, data).

        Args:
            topics: topic names to read (None: all); unknown names raise BagError.
            start_ns: only messages with start_ns <= bag time (None: from the start).
            stop_ns: only messages with bag time < stop_ns (None: to the end).
        """
        self._check_open()
        if topics is not None:
            if isinstance(topics, str):
                topics = [topics]
            names = {self.resolve_topic(t).name for t in topics}
        else:
            names = None
        gens = [self._reader_messages(i, names, start_ns, stop_ns)
                for i in range(len(self._readers))]
        merged: Iterable[tuple[Any, int, Any]]
        merged = gens[0] if len(gens) == 1 else heapq.merge(*gens, key=lambda m: m[1])
        it = iter(merged)
        count = 0
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except CmBnbError:
                raise
            except Exception as e:  # noqa: BLE001  (any storage-layer failure)
                raise BagError(f"{self.path}: cannot read message {count} ({type(e).__name__}: "
                               f"{e}); the bag is damaged: repair it (ROS 1: `rosbag reindex`; "
                               "rosbag2: `ros2 bag reindex`) or re-record") from e
            conn, stamp, data = item
            count += 1
            yield RawMessage(conn.topic, conn.msgtype, int(stamp), data)

    def _reader_messages(self, i: int, names: set[str] | None, start_ns: int | None,
                         stop_ns: int | None) -> Iterator[tuple[Any, int, Any]]:
        """Reader ``i``'s messages; when the reader fails midway on a damaged file, the
        rest comes from :func:`~cm_bnb_ros.io.bags.salvage.salvage` of its files (the messages
        already given skipped) and the reader is replaced by the salvage."""
        reader = self._readers[i]
        conns = [c for c in reader.connections if names is None or c.topic in names]
        if not conns:
            return
        done = 0
        try:
            for item in reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                yield item
                done += 1
            return
        except CmBnbError:
            raise
        except Exception as e:  # noqa: BLE001  (any storage-layer failure)
            if not self._files[i] or hasattr(reader, "damage"):
                raise
            failure = e
        from cm_bnb_ros.io.bags.salvage import salvage

        rescue = salvage(self._files[i])
        if not rescue.connections:
            rescue.close()
            raise failure
        self._readers[i] = rescue
        self.damage = "; ".join(d for d in (self.damage, rescue.damage or (
            f"{self.path}: reading failed at message {done} ({type(failure).__name__}: "
            f"{failure})")) if d)
        conns = [c for c in rescue.connections if names is None or c.topic in names]
        for k, item in enumerate(rescue.messages(conns, start_ns, stop_ns)):
            if k >= done:
                yield item
        try:
            reader.close()
        except Exception:  # noqa: BLE001,S110  (the failed reader is dropped anyway)
            pass

    def lost_spans(self, topics: Collection[str] | None = None) -> list[LostSpan]:
        """The damaged chunks met so far (at opening, or by a read that ran into one) that
        held messages of ``topics`` (None: any): one
        :class:`~cm_bnb_ros.io.bags.mcap_scan.LostSpan` each (bag times and number of
        the lost messages of those topics, the chunk's byte offset), in file order; ``[]``
        for an intact bag, or one whose damage has no time range (a sqlite3 file)."""
        names = None if topics is None else {self.resolve_topic(t).name for t in
                                             ([topics] if isinstance(topics, str) else topics)}
        return [sp for r in self._readers if hasattr(r, "lost_spans")
                for sp in r.lost_spans(names)]

    def deserialize(self, data: bytes | memoryview, msgtype: str, topic: str = "") -> Any:
        """Deserialise one message (ROS 1 or CDR, as the bag).

        Raises:
            BagError: no definition of ``msgtype`` or the bytes do not match it.
        """
        if msgtype not in self.typestore.fielddefs:
            raise BagError(f"{self.path}: no message definition for {msgtype!r} (topic "
                           f"{topic or '?'}); the bag does not embed it and cm_bnb_ros does "
                           "not know it")
        try:
            if self.is_ros1:
                return self.typestore.deserialize_ros1(data, msgtype)
            return self.typestore.deserialize_cdr(data, msgtype)
        except Exception as e:  # noqa: BLE001  (any deserialiser failure)
            raise BagError(f"{self.path}: cannot deserialise a {msgtype} message on "
                           f"{topic or '?'} ({type(e).__name__}: {e}); the message is damaged "
                           "or its type definition differs from the recorder's") from None

    def messages(self, topics: Collection[str] | None = None, *,
                 start_ns: int | None = None, stop_ns: int | None = None
                 ) -> Iterator[BagMessage]:
        """Deserialised messages in bag-time order (see :meth:`raw_messages`)."""
        for m in self.raw_messages(topics, start_ns=start_ns, stop_ns=stop_ns):
            yield BagMessage(m.topic, m.msgtype, m.timestamp_ns,
                             self.deserialize(m.data, m.msgtype, m.topic))

    # ----------------------------------------------------------------- closing
    def close(self) -> None:
        """Close the underlying readers (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for r in self._readers:
            try:
                r.close()
            except Exception:  # noqa: BLE001,S110  (closing must not mask earlier errors)
                pass

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Bag({str(self.path)!r}, format={self.format!r}, topics={list(self.topics)})"


def _open_reader(reader: Any, path: Path) -> Any:
    """``reader`` opened; a damaged ``.mcap`` / ``.db3`` it refuses gives the
    :class:`~cm_bnb_ros.io.bags.salvage.SalvagedReader` of its readable part instead."""
    try:
        reader.open()
    except CmBnbError:
        raise
    except Exception as e:  # noqa: BLE001  (rosbags raises ReaderError, OSError, sqlite3 errors...)
        damage = ""
        if path.suffix in (".mcap", ".db3"):
            from cm_bnb_ros.io.bags.salvage import salvage

            rescue = salvage(path)
            if rescue.connections and rescue.damage:
                return rescue
            rescue.close()
            damage = rescue.damage
        msg = (str(e) or type(e).__name__).rstrip(".")
        hint = "the file is corrupt or not a complete recording: re-record or repair it"
        if "index" in msg.lower() and path.suffix == ".bag":
            hint = "its index is missing or damaged: run `rosbag reindex` on it first"
        elif damage:
            hint = f"nothing in it can be read ({damage}): re-record it"
        elif "magic" in msg.lower() and path.suffix == ".mcap":
            hint = "it is truncated or damaged: try `mcap recover` on it"
        raise BagError(f"cannot open {path}: {msg}; {hint}") from None
    return reader


def _storage_files(folder: Path) -> list[Path]:
    """A rosbag2 folder's storage files, from metadata.yaml if readable, else by suffix."""
    files: list[Path] = []
    meta = folder / "metadata.yaml"
    if meta.is_file():
        try:
            from ruamel.yaml import YAML  # a dependency of rosbags

            info = YAML(typ="safe").load(meta.read_text(encoding="utf-8")) or {}
            rel = (info.get("rosbag2_bagfile_information") or {}).get("relative_file_paths") or []
            files = [folder / r for r in rel if (folder / r).is_file()]
        except Exception:  # noqa: BLE001  (unreadable metadata: fall back to a listing)
            files = []
    if not files:
        files = sorted(p for p in folder.iterdir()
                       if p.is_file() and p.suffix in (".mcap", ".db3"))
    return files


def open_bag(path: str | Path) -> Bag:
    """Open a ROS 1 ``.bag``, a rosbag2 folder, or a bare ``.mcap`` / ``.db3`` file.

    Returns:
        An open :class:`Bag` (close it, or use it as a context manager).

    Raises:
        BagError: the path does not exist, is empty, is not a bag, or is corrupt.
    """
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    p = Path(path).expanduser()
    if not p.exists():
        parent = p.parent if p.parent.exists() else None
        hint = (f"check the path (the folder {parent} exists)" if parent
                else "check the path")
        raise BagError(f"no such bag: {p}; {hint}")

    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            reader = None
            try:
                reader = Reader2(p)
                reader.open()
            except Exception as e:  # noqa: BLE001  fall back to the storage files themselves
                first_error = f"{e}" or type(e).__name__
                reader = None
            if reader is not None:
                try:  # message / file compression: the storage files are not plain bags
                    plain = not reader.compression_mode
                except Exception:  # noqa: BLE001
                    plain = False
                salvageable = [f for f in _storage_files(p) if f.suffix in (".mcap", ".db3")]
                return _make_bag(p, "rosbag2", [reader], False, [salvageable if plain else []])
        else:
            first_error = "no metadata.yaml"
        files = _storage_files(p)
        if not files:
            raise BagError(f"{p} is a folder without a readable rosbag2 recording "
                           f"({first_error}) and holds no .mcap/.db3 files; pass a bag path")
        readers = []
        try:
            for f in files:
                _sniff(f)
                readers.append(_open_reader(Reader2(f), f))
        except BaseException:
            for r in readers:
                r.close()
            raise
        kinds = {f.suffix.lstrip(".") for f in files}
        return _make_bag(p, "mcap" if kinds == {"mcap"} else "sqlite3" if kinds == {"db3"}
                         else "rosbag2", readers, False, [[f] for f in files])

    kind = _sniff(p)
    if kind == "rosbag1":
        return _make_bag(p, "rosbag1", [_open_reader(Reader1(p), p)], True)
    expected = ".mcap" if kind == "mcap" else ".db3"
    if p.suffix != expected:
        raise BagError(f"{p} holds {kind} data but is named {p.suffix or '(no suffix)'}; "
                       f"rename it to *{expected}")
    try:
        reader = Reader2(p)
    except Exception as e:  # noqa: BLE001
        raise BagError(f"cannot open {p}: {e}; the file is corrupt") from None
    return _make_bag(p, kind, [_open_reader(reader, p)], False, [[p]])


def _make_bag(path: Path, fmt: str, readers: list[Any], is_ros1: bool,
              files: list[list[Path]] | None = None) -> Bag:
    """A :class:`Bag` over open readers; closes them if the set-up fails."""
    try:
        return Bag(path, fmt, readers, is_ros1, files)
    except BaseException:
        for r in readers:
            try:
                r.close()
            except Exception:  # noqa: BLE001,S110
                pass
        raise


def iter_messages(path: str | Path, topics: Collection[str] | None = None, *,
                  start_ns: int | None = None, stop_ns: int | None = None
                  ) -> Iterator[BagMessage]:
    """Yield :class:`BagMessage` (topic, msgtype, timestamp_ns, message) from a bag.

    The bag is closed when the iteration ends or the generator is closed.

    Raises:
        BagError: see :func:`open_bag`; unknown topics; damaged messages.
    """
    with open_bag(path) as bag:
        yield from bag.messages(topics, start_ns=start_ns, stop_ns=stop_ns)
