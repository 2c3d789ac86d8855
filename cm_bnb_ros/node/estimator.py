"""The ``rotation_estimator`` rclpy node (see :mod:`cm_bnb_ros.node.rotation_estimator`).

Data flow: event messages (BEST_EFFORT, KeepLast(1000)) -> :class:`PacketDecoder`
(malformed packets counted and skipped) -> :class:`WindowCutter` (``window_s`` windows,
``max_events`` cap) -> :class:`SolverPool` (worker processes; the previous estimate seeds
the next solve) -> ``geometry_msgs/TwistStamped`` on ``twist_topic`` in window order
(angular velocity in rad/s, camera optical frame, stamped at the window centre in the
events' clock), optionally the event image, and ``/diagnostics``.

This module imports rclpy at the top; import it only in the node's own process (the
solver workers must not, see :mod:`cm_bnb_ros.node.rotation_estimator`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.io.decoders import PacketDecoder
from cm_bnb_ros.pipeline.windows import WindowCutter
from cm_bnb_ros.node.params import NODE_NAME, NodeConfig, declare_and_load
from cm_bnb_ros.pipeline.pool import CameraParams, SolverPool, WindowJob, WindowResult

__all__ = ["RotationEstimator", "EVENTS_QOS", "camera_from_info"]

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


def camera_from_info(msg) -> CameraParams:
    """Calibration from a ``sensor_msgs/CameraInfo``.

    Raises:
        ConfigError: an unsupported distortion model, or a bad K / size.
    """
    k = list(msg.k)
    model = str(msg.distortion_model).strip().lower()
    d = [float(v) for v in msg.d]
    if model not in ("", "plumb_bob", "rational_polynomial"):
        raise ConfigError(f"CameraInfo distortion_model {msg.distortion_model!r} is not "
                          "supported (plumb_bob only); undistort upstream or give the "
                          "intrinsics as parameters")
    if len(d) == 0:
        d = [0.0] * 5
    elif len(d) > 5 and any(v != 0.0 for v in d[5:]):
        raise ConfigError(f"CameraInfo has {len(d)} distortion coefficients with non-zero "
                          "rational terms; only plumb_bob (k1, k2, p1, p2, k3) is supported")
    elif len(d) < 5:
        d = d + [0.0] * (5 - len(d))
    cam = CameraParams(float(k[0]), float(k[4]), float(k[2]), float(k[5]), int(msg.width),
                       int(msg.height), tuple(d[:5]))
    try:
        cam.model()
    except Exception as e:  # noqa: BLE001 - InputError from the camera model
        raise ConfigError(f"bad CameraInfo: {e}") from None
    return cam


def _cdr_frame_id(data: bytes) -> str:
    """header.frame_id of a little-endian CDR message that starts with a std_msgs/Header."""
    try:
        n = int.from_bytes(data[12:16], "little")
        return bytes(data[16:16 + max(n - 1, 0)]).decode("utf-8", "replace")
    except Exception:  # noqa: BLE001
        return ""


@dataclass
class _PacketView:
    """An EventPacket with ``events`` as a buffer the decoder accepts (rclpy gives an
    ``array.array``)."""

    header: object
    height: int
    width: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: memoryview


class _Stats:
    """Counters and running figures for /diagnostics."""

    def __init__(self) -> None:
        self.packets = 0
        self.malformed = 0
        self.events = 0
        self.windows = 0          # windows cut
        self.no_calibration = 0   # windows dropped before the calibration was known
        self.published = 0
        self.failed = 0
        self.time_limited = 0
        self.last_latency = math.nan
        self.sum_latency = 0.0
        self.last_solve = math.nan
        self.sum_solve = 0.0
        self.max_solve = 0.0
        self.last_gap = math.nan
        self.last_status = ""
        self.last_omega = (math.nan, math.nan, math.nan)
        self.reported_drops = 0
        self.reported_failed = 0
        self.reported_malformed = 0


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
        self.stats = _Stats()
        self.stopping = False
        self.camera: CameraParams | None = cfg.camera
        self._camera_warned = False
        self.decoder = PacketDecoder(cfg.events_topic, skip_bad=True, keep_triggers=False)
        self.cutter = WindowCutter(cfg.window_s, max_events=cfg.max_events or None,
                                   seed=cfg.seed)
        self.pool = SolverPool(cfg.solver, pool_size=cfg.pool_size,
                               numba_threads=cfg.numba_threads, max_in_flight=cfg.max_in_flight,
                               drop_policy=cfg.drop_policy, on_drop=self._on_drop,
                               on_event=lambda text: self.get_logger().error(text))
        self.twist_pub = self.create_publisher(TwistStamped, cfg.twist_topic, _OUTPUT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, cfg.diagnostics_topic, _DIAG_QOS)
        self.image_pub = (self.create_publisher(Image, cfg.image_topic, _OUTPUT_QOS)
                          if cfg.publish_image else None)
        self._events_sub = None
        self._info_sub = None
        self._timers = []
        self._t_start = time.monotonic()
        self._last_packet_at = 0.0

    # ------------------------------------------------------------------ start / stop
    def start(self) -> None:
        """Start the solver pool (waits for the workers' warm-up), then subscribe."""
        cfg = self.config
        log = self.get_logger()
        t0 = time.monotonic()
        self._warm_up()
        self.pool.start()
        log.info(f"solver pool ready: {cfg.pool_size} worker(s) x {cfg.numba_threads} numba "
                 f"thread(s), method {cfg.method}, r_max {cfg.r_max:g} rad/s, in "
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
        """Stop taking events, finish (or report) the windows in flight, stop the pool."""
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
        try:
            self.camera = camera_from_info(msg)
        except ConfigError as e:
            self.get_logger().fatal(str(e))
            self.exit_code = 1
            return
        c = self.camera
        self.get_logger().info(f"calibration from {self._info_sub.topic_name}: {c.width}x"
                               f"{c.height}, fx {c.fx:g} fy {c.fy:g} cx {c.cx:g} cy {c.cy:g}, "
                               f"distortion {list(c.dist)}")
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
        view = _PacketView(msg.header, msg.height, msg.width, msg.seq, msg.time_base,
                           msg.encoding, msg.is_bigendian, memoryview(msg.events))
        self._handle(lambda: self.decoder.decode(view), msg.header.frame_id)

    def _on_dvs_raw(self, data: bytes) -> None:
        self._handle(lambda: self.decoder.decode_dvs_bytes(data, ros1=False),
                     _cdr_frame_id(data))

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
            msg = TwistStamped()
            stamp = r.centre_ns
            msg.header.stamp.sec = int(stamp // 1_000_000_000)
            msg.header.stamp.nanosec = int(stamp % 1_000_000_000)
            msg.header.frame_id = self.config.frame_id or r.frame_id
            msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (
                float(v) for v in r.omega)
            self.twist_pub.publish(msg)
            if self.image_pub is not None and r.image is not None:
                img = Image()
                img.header = msg.header
                img.height, img.width = int(r.image.shape[0]), int(r.image.shape[1])
                img.encoding = "mono8"
                img.is_bigendian = 0
                img.step = img.width
                img.data = np.ascontiguousarray(r.image).tobytes()
                self.image_pub.publish(img)
            s.published += 1
            s.last_omega = r.omega
            s.last_latency = r.latency_s
            if math.isfinite(r.latency_s):
                s.sum_latency += r.latency_s
            s.last_solve = r.solve_s
            s.sum_solve += r.solve_s
            s.max_solve = max(s.max_solve, r.solve_s)
            s.last_gap = r.gap
            s.last_status = r.status
            if r.status == "time_limit":
                s.time_limited += 1

    def diagnostics_values(self) -> dict[str, str]:
        """The key/values of the diagnostics status (strings)."""
        s = self.stats
        p = self.pool.stats
        n = max(s.published, 1)

        def ms(v: float) -> str:
            return f"{v * 1e3:.3f}" if math.isfinite(v) else "nan"

        return {
            "windows_received": str(s.windows),
            "windows_solved": str(s.published),
            "windows_dropped": str(p.dropped + s.no_calibration),
            "windows_dropped_no_calibration": str(s.no_calibration),
            "windows_failed": str(s.failed),
            "windows_time_limited": str(s.time_limited),
            "queue_depth": str(self.pool.in_flight),
            "max_in_flight": str(self.config.max_in_flight),
            "packets_received": str(s.packets),
            "packets_malformed": str(s.malformed),
            "packets_lost": str(self.decoder.n_lost),
            "events_received": str(s.events),
            "events_outside_sensor": str(self.decoder.n_dropped),
            "events_late_dropped": str(self.cutter.report.late_dropped),
            "latency_ms_last": ms(s.last_latency),
            "latency_ms_mean": ms(s.sum_latency / n),
            "solve_time_ms_last": ms(s.last_solve),
            "solve_time_ms_mean": ms(s.sum_solve / n),
            "solve_time_ms_max": ms(s.max_solve),
            "gap_last": f"{s.last_gap:.6g}",
            "status_last": s.last_status,
            "omega_last": ",".join(f"{v:.6g}" for v in s.last_omega),
            "worker_restarts": str(p.restarts),
            "method": self.config.method,
            "calibrated": str(self.camera is not None).lower(),
        }

    def publish_diagnostics(self) -> None:
        s = self.stats
        p = self.pool.stats
        values = self.diagnostics_values()
        level, message = DiagnosticStatus.OK, "ok"
        problems = []
        if p.dropped + s.no_calibration > s.reported_drops:
            problems.append(f"{p.dropped + s.no_calibration - s.reported_drops} window(s) dropped")
        if s.failed > s.reported_failed:
            problems.append(f"{s.failed - s.reported_failed} window(s) failed")
        if s.malformed > s.reported_malformed:
            problems.append(f"{s.malformed - s.reported_malformed} malformed packet(s)")
        if self.camera is None:
            problems.append("waiting for the calibration")
        if problems:
            level, message = DiagnosticStatus.WARN, "; ".join(problems) + " since the last report"
        s.reported_drops = p.dropped + s.no_calibration
        s.reported_failed = s.failed
        s.reported_malformed = s.malformed
        st = DiagnosticStatus()
        st.level = level
        st.name = f"{self.get_name()}: angular velocity"
        st.message = message
        st.hardware_id = self.config.events_topic
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.diag_pub.publish(arr)

