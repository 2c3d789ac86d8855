"""``rotation_estimator``: the node's entry point (console script and ``python -m``).

    rotation_estimator --ros-args --params-file config/rotation_estimator.yaml
    python -m cm_bnb_ros.node.rotation_estimator --ros-args -p method:=gd ...

Exit status: 0 after SIGINT/SIGTERM (packets are no longer taken from that moment; the
windows in flight are finished or reported within ``shutdown_timeout_s``, 1 s by default;
a second signal skips that), 2 for a bad parameter (one line on the log naming it), 1 when
the node cannot run (no calibration in time, the solver workers cannot start).

The callbacks run on rclpy's EventsExecutor (parameter ``executor``, :func:`make_executor`).
rclpy is imported only inside :func:`main`: the solver workers are ``spawn`` processes,
which import this module again as ``__mp_main__``, and must stay free of ROS.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["main", "make_executor"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2


def make_executor(kind: str, warn: Callable[[str], None]) -> Any:
    """The rclpy executor of ``kind`` (``node.params.EXECUTORS``): ``"events"``,
    rclpy.experimental.EventsExecutor (the middleware's events dispatched in C++: a packet
    costs the main thread a fifth of what the Python executor's wait-set rebuild costs), or,
    where this rclpy has none (``warn`` says so), and for ``"single_threaded"``, rclpy's
    SingleThreadedExecutor."""
    from rclpy.executors import SingleThreadedExecutor

    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError as e:
            warn(f"executor 'events' is not available in this rclpy ({e}); using "
                 "single_threaded")
        else:
            return EventsExecutor()
    return SingleThreadedExecutor()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; returns (and, as a script, exits with) the status."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from cm_bnb_ros.errors import CmBnbError, ConfigError

    args = list(sys.argv if argv is None else argv)
    # Our own signal handlers: rclpy's would shut the context down at once, and the
    # windows in flight could then no longer be published.
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:  # noqa: BLE001 - RCLError: bad --ros-args (params file, ...)
        print(f"[FATAL] [rotation_estimator]: bad arguments: {' '.join(str(e).split())}",
              file=sys.stderr)
        return EXIT_CONFIG
    signals = {"n": 0}
    node = None

    def on_signal(signum, _frame):
        signals["n"] += 1
        if node is not None:
            node.stopping = True  # the packet callbacks take nothing from now on

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = EXIT_OK
    try:
        from cm_bnb_ros.node.estimator import RotationEstimator

        try:
            node = RotationEstimator(args)
        except ConfigError as e:
            import rclpy.logging

            rclpy.logging.get_logger("rotation_estimator").fatal(
                f"bad configuration: {e}")
            return EXIT_CONFIG
        try:
            node.start()
        except CmBnbError as e:
            node.get_logger().fatal(f"cannot start: {e}")
            node.pool.close()
            return EXIT_FAILURE
        executor = make_executor(node.config.executor, node.get_logger().warning)
        executor.add_node(node)
        try:
            while signals["n"] == 0 and node.exit_code is None and rclpy.ok():
                executor.spin_once(timeout_sec=0.05)
        except CmBnbError as e:  # the pool broke (workers cannot start)
            node.get_logger().fatal(f"stopping: {e}")
            node.exit_code = EXIT_FAILURE
        if signals["n"]:
            node.get_logger().info("signal received: no more packets taken; shutting down "
                                   "(again to skip the windows in flight)")
        code = node.exit_code if node.exit_code is not None else EXIT_OK
        node.finish(force=lambda: signals["n"] > 1)
        executor.remove_node(node)
        return code
    finally:
        if node is not None:
            try:
                node.pool.close()
            finally:
                node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for s, h in old.items():
            signal.signal(s, h)


if __name__ == "__main__":
    raise SystemExit(main())
