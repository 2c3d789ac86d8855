"""The ``rotation_estimator`` rclpy node (see :mod:`cm_bnb_ros.node.rotation_estimator`).

Data flow: event messages (BEST_EFFORT, KeepLast(1000)) -> :class:`PacketDecoder`
(malformed packets counted and skipped) -> :class:`WindowCutter` (``window_s`` windows,
``max_events`` cap) -> :class:`SolverPool` (worker processes; the previous estimate seeds
the next solve) -> ``geometry_msgs/TwistStamped`` on ``twist_topic`` in window order
(angular velocity in rad/s, camera optical frame, stamped at the window centre in the
events' clock), optionally the event image, and ``/diagnostics``.

The messages are built by :mod:`cm_bnb_ros.node.conversions`, the counters and the
diagnostics status by :mod:`cm_bnb_ros.node.diagnostics`; this module wires them to rclpy.
It imports rclpy at the top; import it only in the node's own process (the solver
workers must not, see :mod:`cm_bnb_ros.node.rotation_estimator`).
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.camera_info import camera_from_info
from cm_bnb_ros.io.stream import PacketDecoder
from cm_bnb_ros.node.conversions import (cdr_frame_id, describe_camera, diagnostic_array,
                                         image_message, packet_view, twist_message)
from cm_bnb_ros.node.diagnostics import Stats
from cm_bnb_ros.node.params import NODE_NAME, NodeConfig, declare_and_load
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.pool import SolverPool
from cm_bnb_ros.pipeline.windows import WindowCutter

__all__ = ["RotationEstimator", "EVENTS_QOS"]

#: QoS of the event drivers (metavision_driver, libcaer_driver): a RELIABLE subscriber
#: would not match them.
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
_CAMERA_INFO_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)
_OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
_DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
_POLL_PERIOD_S = 0.005
_LOG_FIRST = 10      # log the first N malformed packets / failed windows, then every Nth
_LOG_EVERY = 100


class RotationEstimator(Node):
    """The node. Construct, :meth:`start` (pool + subscriptions), spin, :meth:`finish`.

    Raises (constructor):
        ConfigError: a bad parameter (the message names it).
    """

    def __init__(self, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self.config: NodeConfig = declare_and_load(self)
        cfg = self.config
        self.exit_code: int | None = None  # set to request the main loop to stop
        self.stats = Stats()
        self.stopping = False
        self.camera: CameraModel | None = cfg.camera
        self._camera_warned = False
        self.decoder = PacketDecoder(cfg.events_topic, skip_bad=True, keep_triggers=False)
        self.cutter = WindowCutter(cfg.window_s, max_events=cfg.max_events or None,
                                   seed=cfg.seed)
        self.pool = SolverPool(cfg.solver, cfg.pool, on_drop=self._on_drop,
                               on_event=lambda text: self.get_logger().error(text))
        self.twist_pub = self.create_publisher(TwistStamped, cfg.twist_topic, _OUTPUT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, cfg.diagnostics_topic, _DIAG_QOS)
        self.image_pub = (self.create_publisher(Image, cfg.image_topic, _OUTPUT_QOS)
                          if cfg.publish_image else None)
        self._events_sub = None
        self._info_sub = None
        self._timers = []
        self._last_packet_at = 0.0

    # ------------------------------------------------------------------ start / stop
    def start(self) -> None:
        """Start the solver pool (waits for the workers' warm-up), then subscribe."""
        cfg = self.config
        log = self.get_logger()
        t0 = time.monotonic()
        self._warm_up()
        self.pool.start()
        log.info(f"solver pool ready: {cfg.pool.pool_size} worker(s) x {cfg.pool.numba_threads} "
                 f"numba thread(s), method {cfg.solver.method}, r_max {cfg.solver.r_max:g} rad/s, in "
                 f"{time.monotonic() - t0:.1f} s")
        if self.camera is None:
            self._info_sub = self.create_subscription(CameraInfo, cfg.camera_info_topic,
                                                      self._on_camera_info, _CAMERA_INFO_QOS)
            self._timers.append(self.create_timer(cfg.camera_info_timeout_s,
                                                  self._camera_info_timeout))
            log.info(f"waiting for the calibration on {self._info_sub.topic_name} "
                     f"(up to {cfg.camera_info_timeout_s:g} s)")
        if cfg.input_type == "dvs":
            from dvs_msgs.msg import EventArray

            self._events_sub = self.create_subscription(EventArray, cfg.events_topic,
                                                        self._on_dvs_raw, EVENTS_QOS, raw=True)
        else:
            from event_camera_msgs.msg import EventPacket

            self._events_sub = self.create_subscription(EventPacket, cfg.events_topic,
                                                        self._on_packet, EVENTS_QOS)
        self._timers.append(self.create_timer(_POLL_PERIOD_S, self._poll))
        self._timers.append(self.create_timer(cfg.diagnostics_period_s,
                                              self.publish_diagnostics))
        log.info(f"ready: {cfg.input_type} events on {self._events_sub.topic_name}, "
                 f"{cfg.window_s * 1e3:g} ms windows; estimates on {self.twist_pub.topic_name}")

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) this process's kernels: the decoders and
        the window cutter, so the first packets are not held up."""
        from cm_bnb_ros.io import decoders
        from cm_bnb_ros.io.events import Events

        decoders.warm_up()
        WindowCutter(0.001).push(Events.from_arrays([1, 2], [1, 2], [0, 2_000_000], [0, 1]))

    @property
    def last_packet_at(self) -> float:
        """``time.monotonic()`` of the latest event message (0 before any)."""
        return self._last_packet_at

    def finish(self, *, force=lambda: False) -> None:
        """Stop taking events; finish, or report, the windows in flight; stop the pool."""
        self.stopping = True
        log = self.get_logger()
        if self._events_sub is not None:
            self.destroy_subscription(self._events_sub)
            self._events_sub = None
        for t in self._timers:
            self.destroy_timer(t)
        self._timers.clear()
        n = self.pool.in_flight
        if n:
            log.info(f"shutting down: finishing {n} window(s) in flight (up to "
                     f"{self.config.shutdown_timeout_s:g} s)")
        deadline = time.monotonic() + self.config.shutdown_timeout_s
        try:
            while self.pool.in_flight and time.monotonic() < deadline and not force():
                self._publish_results(self.pool.poll(0.05))
            left = self.pool.drain(0.0)
            for r in left:
                if not r.ok:
                    log.warning(f"window {r.index} not solved at shutdown: {r.error}")
            self._publish_results(left)
        finally:
            self.pool.close()
        if self.cutter.pending:
            log.info(f"shutting down: {self.cutter.pending} event(s) of the unfinished last "
                     "window were not solved")
        self.publish_diagnostics()
        # Reliable outputs: let the subscribers acknowledge the last samples before the
        # publishers go away with the node.
        from rclpy.duration import Duration

        for pub in (self.twist_pub, self.diag_pub, self.image_pub):
            if pub is not None:
                try:
                    pub.wait_for_all_acked(Duration(seconds=2.0))
                except Exception:  # noqa: BLE001 - best effort at shutdown
                    pass
        s = self.stats
        log.info(f"stopped: {s.windows} windows cut, {s.published} estimates published, "
                 f"{self.pool.stats.dropped + s.no_calibration} dropped, "
                 f"{s.failed} failed; {s.packets} packets ({s.malformed} malformed)")

    # ------------------------------------------------------------------- callbacks
    def _on_camera_info(self, msg) -> None:
        if self.camera is not None:
            return
        topic = self._info_sub.topic_name
        try:
            self.camera = camera_from_info(msg, f"CameraInfo on {topic}")
        except InputError as e:
            self.get_logger().fatal(str(e))
            self.exit_code = 1
            return
        self.get_logger().info(f"calibration from {topic}: {describe_camera(self.camera)}")
        self.destroy_subscription(self._info_sub)
        self._info_sub = None

    def _camera_info_timeout(self) -> None:
        if self.camera is None and self.exit_code is None:
            self.get_logger().fatal(
                f"no sensor_msgs/CameraInfo on {self.config.camera_info_topic} within "
                f"{self.config.camera_info_timeout_s:g} s; publish the calibration there, or "
                "set camera_info_topic to '' and give fx, fy, cx, cy, width, height")
            self.exit_code = 1

    def _on_packet(self, msg) -> None:
        view = packet_view(msg)
        self._handle(lambda: self.decoder.decode(view), msg.header.frame_id)

    def _on_dvs_raw(self, data: bytes) -> None:
        self._handle(lambda: self.decoder.decode_dvs_bytes(data, ros1=False),
                     cdr_frame_id(data))

    def _handle(self, decode, frame_id: str) -> None:
        if self.stopping:
            return
        s = self.stats
        s.packets += 1
        self._last_packet_at = time.monotonic()
        n_err = len(self.decoder.errors)
        try:
            events = decode()
        except Exception as e:  # noqa: BLE001 - the node keeps going whatever the packet
            self.decoder.record_error(-1, f"{type(e).__name__}: {e}")
            events = None
        if len(self.decoder.errors) > n_err:
            for err in self.decoder.errors[n_err:]:
                s.malformed += 1
                if s.malformed <= _LOG_FIRST or s.malformed % _LOG_EVERY == 0:
                    self.get_logger().warning(
                        f"malformed packet skipped ({s.malformed} so far): {err.reason}")
            self.decoder.errors.clear()
        if events is None or len(events) == 0:
            return
        s.events += len(events)
        windows = self.cutter.push(events, frame_id)
        now = time.monotonic()
        for w in windows:
            s.windows += 1
            if self.camera is None:
                s.no_calibration += 1
                self.get_logger().warning(
                    f"window {w.index} dropped: no calibration yet (waiting for "
                    f"{self.config.camera_info_topic})", throttle_duration_sec=1.0)
                continue
            self._check_size()
            job = WindowJob.from_window(w, self.camera, received_at=now)
            self._publish_results(self.pool.submit(job, stop=lambda: self.stopping))

    def _check_size(self) -> None:
        c = self.camera
        dw, dh = self.decoder.width, self.decoder.height
        if not self._camera_warned and dw and dh and (dw, dh) != (c.width, c.height):
            self._camera_warned = True
            self.get_logger().warning(
                f"the events are {dw}x{dh} but the calibration is {c.width}x{c.height}; "
                "events outside the calibrated image make their windows fail")

    def _on_drop(self, job: WindowJob, reason: str) -> None:
        self.get_logger().warning(f"window {job.index} dropped ({self.pool.stats.dropped} so "
                                  f"far): {reason}")

    def _poll(self) -> None:
        if self.exit_code is not None:
            return
        self._publish_results(self.pool.poll(0.0))

    # -------------------------------------------------------------------- outputs
    def _publish_results(self, results: list[WindowResult]) -> None:
        s = self.stats
        for r in results:
            if not r.ok:
                s.failed += 1
                if s.failed <= _LOG_FIRST or s.failed % _LOG_EVERY == 0:
                    self.get_logger().error(f"window {r.index} failed ({s.failed} so far): "
                                            f"{r.error}")
                continue
            msg = twist_message(r, self.config.frame_id or r.frame_id)
            self.twist_pub.publish(msg)
            if self.image_pub is not None and r.image is not None:
                self.image_pub.publish(image_message(r.image, msg.header))
            s.add_published(r)

    def diagnostics_values(self) -> dict[str, str]:
        """The key/values of the diagnostics status (strings)."""
        return self.stats.values(pool=self.pool, decoder=self.decoder, cutter=self.cutter,
                                 max_in_flight=self.config.pool.max_in_flight,
                                 method=self.config.solver.method,
                                 calibrated=self.camera is not None)

    def publish_diagnostics(self) -> None:
        """Publish the diagnostics status now (see :class:`~cm_bnb_ros.node.diagnostics.Stats`)."""
        status = self.stats.status(self.diagnostics_values(), pool_dropped=self.pool.stats.dropped,
                                   calibrated=self.camera is not None,
                                   name=f"{self.get_name()}: angular velocity",
                                   hardware_id=self.config.events_topic)
        self.diag_pub.publish(diagnostic_array(status, self.get_clock().now().to_msg()))
