"""The ``cm-bnb`` command line: argument parsing and printing (the work is done by
:mod:`cm_bnb_ros.pipeline`, :mod:`cm_bnb_ros.io`, :mod:`cm_bnb_ros.core` and
:mod:`cm_bnb_ros.sim`).

* :mod:`cm_bnb_ros.tools.cli` -- the entry point ``main``: the top-level parser, the
  subcommand table, the error-to-exit-status rules; the ``evaluate`` parser and handler.
* :mod:`cm_bnb_ros.tools.options` -- what the commands share: the solver's options from
  the settings table (``add_setting_options``, ``settings_from_args``), the camera and
  window groups, value parsers, the negative-value joining.
* :mod:`cm_bnb_ros.tools.solve` -- ``cm-bnb solve``: one window of events from an
  events.txt / .npz file.
* :mod:`cm_bnb_ros.tools.estimate` -- ``cm-bnb estimate``: every window of a recording into
  a results bag / CSV, with its outputs, progress bar and report.
* :mod:`cm_bnb_ros.tools.recording` -- the window commands' input (events and calibration
  of a bag or events.txt), shared by ``estimate`` and ``render``.
* :mod:`cm_bnb_ros.tools.evaluate` -- ``cm-bnb evaluate``: estimates (results files and
  node recordings) against ground truth (Table 1, Fig. 5); how an estimate is scored (the
  ground truth's window means, the errors eps and phi) is :mod:`cm_bnb_ros.tools.scoring`.
* :mod:`cm_bnb_ros.tools.render` -- ``cm-bnb render``: one window's motion-compensated
  event image (PNG).
* :mod:`cm_bnb_ros.tools.convert` -- ``cm-bnb convert``: Event Camera Dataset text and
  dvs_msgs bags to EventPacket MCAP (and back).
* :mod:`cm_bnb_ros.tools.simulate` -- ``cm-bnb simulate``: a simulated recording (MCAP).
* :mod:`cm_bnb_ros.tools.replay` -- ``cm-bnb replay``: publish a bag on live ROS 2 topics.
* :mod:`cm_bnb_ros.tools.record` -- ``cm-bnb record``: record live ROS 2 topics into MCAP.

``replay`` and ``record`` are the only tools that use rclpy, and import it only when they
run. Nothing heavy is imported here: the solver (numba) is loaded only when a command runs.
"""

__all__ = ["cli", "options", "solve", "estimate", "recording", "evaluate",
           "scoring", "convert", "render", "simulate", "replay", "record"]
