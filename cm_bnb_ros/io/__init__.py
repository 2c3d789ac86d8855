"""ROS-free input/output: event containers, decoders, bags, text files, results.

Import the submodules directly (kept light on purpose: nothing heavy is imported here):

* :mod:`cm_bnb_ros.io.events` -- :class:`Events`, :class:`Triggers`.
* :mod:`cm_bnb_ros.io.decoders` -- EventPacket payloads: evt3 / libcaer_cmp / libcaer /
  mono (numba kernels in ``_decode_kernels``).
* :mod:`cm_bnb_ros.io.dvs` -- dvs_msgs/EventArray, as message objects or serialised bytes.
* :mod:`cm_bnb_ros.io.stream` -- :class:`PacketDecoder`: one topic's event messages in
  order, with its state, counts and bad packets.
* :mod:`cm_bnb_ros.io.encoders` -- evt3 packet and dvs_msgs/EventArray encoders (for writing
  synthetic recordings; numba kernels in ``_encode_kernels``).
* :mod:`cm_bnb_ros.io.bags` -- bags, one subpackage: ``reading`` (:func:`open_bag`: ROS 1
  ``.bag``, rosbag2 (sqlite3, mcap) and ``.mcap`` files; topics and messages), ``events``
  (:func:`read_events`: a bag's event topic as events), ``typestore`` (the message types a
  bag is read with), ``writing`` (the one rosbag2 MCAP writer, shared by the simulator and
  ``cm-bnb convert``), ``salvage`` and ``mcap_scan`` (what can still be read of a damaged
  ``.mcap`` / ``.db3``, and where the damage starts).
* :mod:`cm_bnb_ros.io.transcode` -- ``cm-bnb convert``: the dataset's text form, and
  dvs_msgs / EventPacket bags, into rosbag2 MCAP event bags.
* :mod:`cm_bnb_ros.io.msgs` -- the event message definitions for bags lacking them.
* :mod:`cm_bnb_ros.io.camera_info` -- :func:`camera_from_info`: sensor_msgs/CameraInfo to a
  camera model.
* :mod:`cm_bnb_ros.io.text_tables` -- numeric text tables with line-numbered errors.
* :mod:`cm_bnb_ros.io.ecd` -- the Event Camera Dataset's text files (events, calib, IMU,
  ground truth) and :func:`read_event_file` (``events.txt`` or ``.npz``, for
  ``cm-bnb solve``); :mod:`cm_bnb_ros.io.events_text` -- an ``events.txt`` read up to, or
  past, its bad lines (``cm-bnb estimate``).
* :mod:`cm_bnb_ros.io.groundtruth` -- :class:`AngularVelocitySamples`: ground-truth angular
  velocity samples read from poses, IMU, twist or omega samples, in bags or text files
  (scoring estimates against them is :mod:`cm_bnb_ros.tools.scoring`'s).
* :mod:`cm_bnb_ros.io.results` -- per-window results as a rosbag2 MCAP bag, and their row
  format; :mod:`cm_bnb_ros.io.results_csv` -- the same rows as CSV.
"""
