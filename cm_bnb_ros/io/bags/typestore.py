"""The message types of a bag: its embedded definitions, completed (ROS-free, rosbags).

:func:`build_typestore` gives the rosbags Typestore a :class:`~cm_bnb_ros.io.bags.reading.Bag`
deserialises with: the definitions the bag embeds where rosbags parses them (the first of
conflicting ones), then whatever they lack from the event-camera types
(:mod:`cm_bnb_ros.io.msgs`) and the ROS 1 Noetic / ROS 2 Jazzy standard types.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cm_bnb_ros.errors import BagError
from cm_bnb_ros.io.msgs import event_type_defs, register_event_types

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

__all__ = ["build_typestore"]


def _type_refs(desc: Any) -> Iterator[str]:
    """Every message type name referenced in a rosbags field description."""
    if isinstance(desc, str):
        if "/" in desc:
            yield desc
    elif isinstance(desc, (tuple, list)):
        for d in desc:
            yield from _type_refs(d)


def _fill_missing(store: Typestore, names: Iterable[str], sources: list[dict]) -> None:
    """Register ``names`` and their dependencies that ``store`` lacks, from ``sources``."""
    todo = [n for n in names if n not in store.fielddefs]
    add: dict = {}
    while todo:
        name = todo.pop()
        if name in add or name in store.fielddefs:
            continue
        for src in sources:
            if name in src:
                add[name] = src[name]
                for _fname, fdesc in src[name][1]:
                    todo.extend(_type_refs(fdesc))
                break
    if add:
        store.register(add)


def _bag_types(connections: Iterable[Connection]) -> dict:
    """Type definitions embedded in a bag (connections whose definitions rosbags parses)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    typs: dict = {}
    for c in connections:
        fmt, data = c.msgdef.format, c.msgdef.data
        try:
            if fmt == MessageDefinitionFormat.MSG and data:
                new = get_types_from_msg(data, c.msgtype)
            elif fmt == MessageDefinitionFormat.IDL and data:
                new = {}
                sep = "=" * 80 + "\n"
                parts = data.split(sep)[1:] if data.startswith(f"{sep}IDL: ") else [data]
                for part in parts:
                    idl = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
                    new.update(get_types_from_idl(idl))
            else:
                continue
        except Exception:  # noqa: BLE001  (unparseable definition: fall back to known types)
            continue
        if any(k in typs and typs[k] != v for k, v in new.items()):
            continue  # conflicting definitions in one bag: keep the first
        typs.update(new)
    return typs


def build_typestore(connections: Iterable[Connection], is_ros1: bool, path: Path) -> Typestore:
    """The Typestore of a bag's ``connections`` (ROS 1 serialised: ``is_ros1``).

    Raises:
        BagError: the definitions cannot be set up (the message names ``path``).
    """
    from rosbags.typesys import Stores, get_typestore

    connections = list(connections)
    store = get_typestore(Stores.EMPTY)
    bag_typs = _bag_types(connections)
    if bag_typs:
        try:
            store.register({k: v for k, v in bag_typs.items() if k not in store.fielddefs})
        except Exception:  # noqa: BLE001  (inconsistent embedded types: ignore them)
            store = get_typestore(Stores.EMPTY)
    base = get_typestore(Stores.ROS1_NOETIC if is_ros1 else Stores.ROS2_JAZZY)
    needed = {c.msgtype for c in connections}
    try:
        _fill_missing(store, needed | {"std_msgs/msg/Header"},
                      [event_type_defs(), base.fielddefs])
        register_event_types(store, ros1=is_ros1)
    except Exception as e:  # noqa: BLE001
        raise BagError(f"{path}: cannot set up message types ({e}); the bag's "
                       "embedded definitions are inconsistent") from None
    return store
