"""Bags (ROS-free, built on ``rosbags``): reading, writing, their message types, and what
can still be read of a damaged one.

* :mod:`cm_bnb_ros.io.bags.reading` -- :func:`open_bag`: ROS 1 ``.bag``, rosbag2 (sqlite3,
  mcap) and ``.mcap`` files; a :class:`Bag`'s topics and messages (:func:`iter_messages`
  for a one-off pass).
* :mod:`cm_bnb_ros.io.bags.events` -- :func:`read_events`: a bag's event topic as events,
  with a :class:`ReadReport` of what was read (``lost``: the
  :class:`~cm_bnb_ros.io.bags.mcap_scan.LostSpan` of each damaged chunk of the topic).
* :mod:`cm_bnb_ros.io.bags.typestore` -- the message types a bag is deserialised with (its
  embedded definitions, completed by the event types of :mod:`cm_bnb_ros.io.msgs` and the
  ROS standard types).
* :mod:`cm_bnb_ros.io.bags.writing` -- the one rosbag2 MCAP writer (timed streams, event
  packets, CameraInfo), shared by the simulator and ``cm-bnb convert``.
* :mod:`cm_bnb_ros.io.bags.salvage` -- what can still be read of a damaged ``.mcap`` /
  ``.db3`` (the fallback of ``reading``), and where the damage starts;
  :mod:`cm_bnb_ros.io.bags.mcap_scan` -- the record-by-record scanner of a damaged MCAP.

The reading side is importable from here (``from cm_bnb_ros.io.bags import open_bag,
read_events``); the writer, the type set-up and the salvage are imported from their
modules. Modules of this package import each other by module, never through here.
"""

from cm_bnb_ros.io.bags.events import ReadReport, read_events
from cm_bnb_ros.io.bags.reading import (EVENT_TYPES, Bag, BagMessage, LostSpan, RawMessage,
                                        TopicInfo, iter_messages, open_bag)

__all__ = ["EVENT_TYPES", "Bag", "BagMessage", "LostSpan", "RawMessage", "TopicInfo", "open_bag",
           "iter_messages", "ReadReport", "read_events"]
