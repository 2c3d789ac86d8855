"""The ``rotation_estimator`` rclpy node (see :mod:`cm_bnb_ros.node.rotation_estimator`).

Data flow: event messages (BEST_EFFORT, KeepLast(1000)) -> :class:`EventIntake` (decoding,
malformed packets counted and skipped; ``window_s`` windows, ``max_events`` cap) ->
:class:`SolverPool` (every window's first solve, the previous estimate seeding the next;
then a global search as far as capacity allows) -> :class:`WindowBook` (deadlines, window
order) -> outputs, built by :mod:`cm_bnb_ros.node.messages`:

* ``geometry_msgs/TwistStamped`` on ``twist_topic``, in window order (rad/s, camera optical
  frame, stamped at the window centre in the events' clock): the best estimate when the
  window's work is done or its deadline passes; a window without one is skipped, counted;
* ``geometry_msgs/TwistWithCovarianceStamped`` on ``covariance_topic`` (the covariance of
  :func:`~cm_bnb_ros.pipeline.solving.curvature_covariance`; where none is defined, the
  window is counted and not published there);
* each published window's certificate, once final, on ``certificate_topic``;
* optionally the event image, and ``/diagnostics`` (:mod:`cm_bnb_ros.node.diagnostics`).

It subscribes to the events once its workers are warm (raw: their CDR is read in place),
and warns once when the events topic's publishers have another type than it expects. It
imports rclpy at the top: import it only in the node's own process.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo

from cm_bnb_ros._numba import CacheState, warm_up_note
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.result import Status
from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.camera_info import camera_from_info
from cm_bnb_ros.io.stream import PacketDecoder
from cm_bnb_ros.node import messages as conv
from cm_bnb_ros.node.diagnostics import Stats
from cm_bnb_ros.node.intake import EventIntake, worth_logging
from cm_bnb_ros.node.params import NODE_NAME, NodeConfig, declare_and_load
from cm_bnb_ros.node.outputs import Outputs
from cm_bnb_ros.node.schedule import WindowBook
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.pool import SolverPool
from cm_bnb_ros.pipeline.event_cap import CAP_SHARE, AdaptiveCap
from cm_bnb_ros.pipeline.windows import WindowCutter

__all__ = ["RotationEstimator", "EVENTS_QOS", "EVENT_TYPES", "TimerGuard"]

#: QoS of the event drivers (metavision_driver, libcaer_driver): a RELIABLE subscriber
#: would not match them.
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
#: The events topic's message type per ``input_type``.
EVENT_TYPES = {"event_packet": "event_camera_msgs/msg/EventPacket",
               "dvs": "dvs_msgs/msg/EventArray"}
_CAMERA_INFO_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)
#: No event handlers (waitables each wake-up pays for): BEST_EFFORT VOLATILE matches any
#: publisher, and a wrong type is _check_type's warning.
_NO_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)
_POLL_PERIOD_S = 0.005
_POLL_RESET_NS = int(0.5e9 * _POLL_PERIOD_S)  # a packet resets the poll timer this close to firing
_DRAIN_MAX = 16      # packets taken in one callback at most
_TYPE_CHECK_PERIOD_S = 1.0


class TimerGuard:
    """A timer's callback, run at most once per half its period (the calls closer than
    that to the last one it ran are dropped, counted in :attr:`dropped`).

    rclpy's EventsExecutor (7.1) queues a timer's dispatch each time it re-checks its
    timers while that timer is due, and it re-checks them on every ``Timer.reset()`` --
    which the node called on its poll timer for each packet (now only near its firing).
    In a burst of packets the main thread is behind, many re-checks wait in the queue, and
    a due timer is dispatched once for each of them: a 1 s diagnostics timer was measured
    firing 224 times in 0.12 s during a 4x replay, each time building and publishing
    ``/diagnostics``. Every
    dispatch runs the callback (``rcl_timer_call`` only moves the next call time on), so
    the guard drops the extra ones here: a due timer's legitimate calls come a whole
    period apart.

    Args:
        period_s: the timer's period, s (> 0).
        fn: the callback (no arguments).
        clock: the clock read at each call, s (default ``time.monotonic``).
    """

    def __init__(self, period_s: float, fn: Callable[[], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.min_gap_s = 0.5 * float(period_s)
        self.fn, self.clock = fn, clock
        self.last = -math.inf
        self.dropped = 0

    def __call__(self) -> None:
        now = self.clock()
        if now - self.last < self.min_gap_s:
            self.dropped += 1
            return
        self.last = now
        self.fn()


class RotationEstimator(Node):
    """The node. Construct, :meth:`start` (pool + subscriptions), spin, :meth:`finish`.

    Raises (constructor):
        ConfigError: a bad parameter (the message names it).
    """

    def __init__(self, args: list[str] | None = None, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        # args: the command line rclpy was initialised with (its parameter sources are
        # checked; None: sys.argv)
        self.config: NodeConfig = declare_and_load(self, args)
        cfg = self.config
        self.exit_code: int | None = None  # set to request the main loop to stop
        self.stats = Stats()
        self.stopping = False
        self.camera: CameraModel | None = cfg.camera
        self.decoder = PacketDecoder(cfg.events_topic, skip_bad=True, keep_triggers=False)
        self.cutter = WindowCutter(cfg.window_s, max_events=cfg.max_events or None,
                                   seed=cfg.seed)
        # the cap follows the first solves' time (pipeline.event_cap); none without a cap
        # or a deadline (no real time asked for: every window gets max_events)
        self.cap = (AdaptiveCap(cfg.max_events, min(cfg.max_events_floor, cfg.max_events),
                                CAP_SHARE * cfg.window_s * cfg.pool.pool_size, cfg.pool.pool_size)
                    if cfg.max_events and cfg.adapt_max_events and cfg.deadline_s > 0 else None)
        self.intake = EventIntake(self.decoder, self.cutter, self.stats,
                                  lambda text: self.get_logger().warning(text),
                                  sequenced=cfg.input_type != "dvs")
        g = cfg.global_search
        self.book = WindowBook(cfg.deadline_s, cfg.solver.tol, cfg.solver.rel_tol,
                               search_limit_s=g.time_limit_s if g else 0.0,
                               tick_s=_POLL_PERIOD_S, r_max=cfg.solver.r_max)
        self.pool = self._make_pool()
        self.out = Outputs(self, cfg, self.stats)
        self._events_sub = self._info_sub = self._poll_timer = None
        self._timers = []

    def _make_pool(self):
        cfg = self.config
        kw = dict(on_drop=self._on_drop, on_event=lambda text: self.get_logger().error(text))
        if cfg.scheduler_address:
            from cm_bnb_ros.pipeline.dask_pool import make_pool

            return make_pool(cfg.solver, cfg.pool, scheduler_address=cfg.scheduler_address, **kw)
        # the camera (when known) lets the workers warm up on windows of its size
        return SolverPool(cfg.solver, cfg.pool, camera=cfg.camera,
                          global_settings=cfg.global_search, **kw)

    # ------------------------------------------------------------------ start / stop
    def start(self) -> None:
        """Start the solver pool (waits for the workers' warm-up), then subscribe."""
        cfg = self.config
        log = self.get_logger()
        t0, cache = time.monotonic(), CacheState.now()
        EventIntake.warm_up()
        self.pool.start()
        g, took = cfg.global_search, time.monotonic() - t0
        log.info(f"solver pool ready: {cfg.pool.pool_size} worker(s) x {cfg.pool.numba_threads} "
                 f"numba thread(s), method {cfg.solver.method}, r_max {cfg.solver.r_max:g} rad/s, "
                 + (f"global search {g.method} ({g.time_limit_s:g} s) in {cfg.pool.global_workers}"
                    " low-priority worker(s)" if g else "no global search")
                 + f", in {took:.1f} s"
                 + ("" if cfg.scheduler_address else f" ({warm_up_note(cache, CacheState.now(), took)})"))
        if self.camera is None:
            self._info_sub = self.create_subscription(CameraInfo, cfg.camera_info_topic,
                                                      self._on_camera_info, _CAMERA_INFO_QOS)
            self._timers.append(self.create_timer(cfg.camera_info_timeout_s,
                                                  self._camera_info_timeout))
            log.info(f"waiting for the calibration on {self._info_sub.topic_name} "
                     f"(up to {cfg.camera_info_timeout_s:g} s)")
        if cfg.input_type == "dvs":
            from dvs_msgs.msg import EventArray as msg_type

            decode = lambda data: self.decoder.decode_dvs_bytes(data, ros1=False)  # noqa: E731
        else:
            from event_camera_msgs.msg import EventPacket as msg_type

            decode = self.decoder.decode_event_packet_cdr
        # raw: the CDR is read in place (io.stream), no message object is built. The message
        # handed in comes without its info: rclpy 7.1.5's EventsExecutor fails (SystemError)
        # on a callback that takes two arguments; the ones drained after it carry theirs
        self._events_sub = self.create_subscription(
            msg_type, cfg.events_topic, lambda data: self._on_raw(data, None, decode),
            EVENTS_QOS, raw=True, event_callbacks=_NO_EVENTS)
        # each timer's callback behind a TimerGuard: the EventsExecutor may dispatch a due
        # timer many times over while packets reset the poll timer (TimerGuard)
        guarded = [(_POLL_PERIOD_S, self._poll),
                   (cfg.diagnostics_period_s, self.publish_diagnostics),
                   (_TYPE_CHECK_PERIOD_S, self._check_type)]
        timers = [self.create_timer(period, TimerGuard(period, fn)) for period, fn in guarded]
        self._poll_timer = timers[0]
        self._timers += timers
        log.info(f"ready: {cfg.input_type} events on {self._events_sub.topic_name}, "
                 f"{cfg.window_s * 1e3:g} ms windows, deadline {cfg.deadline_s * 1e3:g} ms; "
                 f"estimates on {self.out.twist.topic_name}")

    def finish(self, *, force=lambda: False) -> None:
        """Stop taking events at once; finish, or report, the windows in flight and their
        global searches within ``shutdown_timeout_s``; stop the pool."""
        self.stopping = True
        log = self.get_logger()
        if self._events_sub is not None:
            self.destroy_subscription(self._events_sub)
            self._events_sub = None
        for t in self._timers:
            self.destroy_timer(t)
        self._timers.clear()
        n = len(self.book)
        limit = self.config.shutdown_timeout_s
        if n:
            log.info(f"shutting down: finishing {n} window(s) in flight (up to {limit:g} s)")
        deadline = time.monotonic() + limit
        try:
            while len(self.book) and time.monotonic() < deadline and not force():
                self._tick(self.pool.poll(0.01))
            left = self.pool.drain(0.0)
            for r in left:
                if not r.ok:
                    log.warning(f"window {r.index} not solved at shutdown: {r.error}")
            self._tick(left, flush=True)
            self.book.abandon_searches()
            self.out.certificates(self.book.take_certificates())
        finally:
            self.pool.close(timeout=0.5)
        if self.cutter.pending:
            log.info(f"shutting down: {self.cutter.pending} event(s) of the unfinished last "
                     "window were not solved")
        self.publish_diagnostics()
        self.out.wait_acked(0.3)
        s = self.stats
        log.info(f"stopped: {s.windows} windows cut, {s.published} estimates published, "
                 f"{self.pool.stats.dropped + s.no_calibration} dropped, {s.failed} failed, "
                 f"{s.deadline_misses} deadline misses, {s.certified} certified; "
                 f"{s.packets} packets ({s.malformed} malformed)")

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
        self.get_logger().info(f"calibration from {topic}: {conv.describe_camera(self.camera)}")
        self.destroy_subscription(self._info_sub)
        self._info_sub = None

    def _camera_info_timeout(self) -> None:
        if self.camera is None and self.exit_code is None:
            self.get_logger().fatal(
                f"no sensor_msgs/CameraInfo on {self.config.camera_info_topic} within "
                f"{self.config.camera_info_timeout_s:g} s; publish the calibration there, or "
                "set camera_info_topic to '' and give fx, fy, cx, cy, width, height")
            self.exit_code = 1

    def _check_type(self) -> None:
        """Warn once about publishers of the events with another type than expected, and
        about subscribers of the outputs with an incompatible QoS."""
        self.out.check_subscribers(self, self.get_logger().warning)
        if self._events_sub is not None:
            self.intake.check_publishers(self.get_publishers_info_by_topic(
                self._events_sub.topic_name), self._events_sub.topic_name,
                EVENT_TYPES[self.config.input_type], self.config.input_type)

    def _on_raw(self, data: bytes, info: Any, decode) -> None:
        for d, at in self.intake.arrivals(data, info, self._events_sub, _DRAIN_MAX):
            self._handle(lambda: decode(d), conv.cdr_frame_id(d), at)

    def _handle(self, decode, frame_id: str, now: float) -> None:
        """Decode one message that arrived at ``now`` (``time.monotonic()``: the
        middleware's receive time, :func:`~cm_bnb_ros.node.intake.arrival_time`), submit the
        windows it completes, tick: the poll timer, restarted here, fires only when packets
        pause (an executor wake-up costs more main-thread CPU than a packet's data)."""
        if self.stopping:
            return
        ticked = False
        for w, last_event_at in self.intake.push(decode, frame_id, now):
            self.stats.windows += 1
            if self.cap is not None:  # how often windows come (a replay may be faster)
                self.cap.arrived(now)
            if self.camera is None:
                self.stats.no_calibration += 1
                self.get_logger().warning(
                    f"window {w.index} dropped: no calibration yet (waiting for "
                    f"{self.config.camera_info_topic})", throttle_duration_sec=1.0)
                continue
            self.intake.check_size(self.camera)
            job = WindowJob.from_window(w, self.camera, received_at=now)
            self.book.add(job, last_event_at, now)
            self._tick(self.pool.submit(job, stop=lambda: self.stopping))
            ticked = True
        if len(self.book) or self.pool.in_flight:
            if not ticked:
                self._tick(self.pool.poll(0.0))
            # restart its period (re-arm it if cancelled) once it is within half a period of
            # firing: it fires 2.5-5 ms after the packets pause. Each reset makes the
            # EventsExecutor re-check every timer and reschedule its timer thread, and a
            # reset per packet was 1,000 of them a second at 4x (TimerGuard)
            left = self._poll_timer.time_until_next_call()
            if left is None or left < _POLL_RESET_NS:
                self._poll_timer.reset()

    def _on_drop(self, job: WindowJob, reason: str) -> None:
        self.book.drop(job.index)
        # drops come in runs when the node falls behind: the first few, then every 100th
        n = self.pool.stats.dropped
        if worth_logging(n):
            self.get_logger().warning(f"window {job.index} dropped ({n} so far): {reason}")

    def _poll(self) -> None:  # 5 ms after the last packet or poll while windows are in flight
        if self.exit_code is None:
            self._tick(self.pool.poll(0.0))
        if not len(self.book) and not self.pool.in_flight:
            self._poll_timer.cancel()

    def _tick(self, results, *, flush: bool = False) -> None:
        """Take the first solves and global searches that came back, start searches while
        the pool has capacity, publish what is due (``flush``: all with an estimate)."""
        s, pool, book = self.stats, self.pool, self.book
        now = time.monotonic()
        for r in results:
            if r.status is Status.INCOMPLETE:  # lost too much: a certificate, no estimate
                s.incomplete += 1
                if worth_logging(s.incomplete):
                    self.get_logger().warning(f"window {r.index} incomplete ({s.incomplete} "
                                              f"so far): {r.error}")
            elif not r.ok:
                s.failed += 1
                if worth_logging(s.failed):
                    self.get_logger().error(f"window {r.index} failed ({s.failed} so far): "
                                            f"{r.error}")
            if self.cap is not None and r.ok:
                self.cutter.max_events = self.cap.observe(r.n_events, r.seconds)
            book.first_done(r, now)
        if hasattr(pool, "search"):
            for r in pool.take_searched():
                s.search_failed += int(not r.ok)
                book.search_done(r, now)
            while not self.stopping and pool.can_search:
                job = book.next_search(now)
                if job is None or not pool.search(job, book.first_estimate(job.index).omega):
                    break
                book.search_started(job.index, now)
                s.searched += 1
        for p in book.ready(now, flush=flush):
            self.out.publish(p)
        self.out.certificates(book.take_certificates())

    def diagnostics_values(self) -> dict[str, str]:
        """The key/values of the diagnostics status (strings)."""
        values = self.stats.values(pool=self.pool, decoder=self.decoder, cutter=self.cutter,
                                   max_in_flight=self.config.pool.max_in_flight,
                                   method=self.config.solver.method,
                                   calibrated=self.camera is not None)
        if self.cap is not None:  # the adaptive cap now, and the least it has been
            values["event_cap"] = str(self.cap.cap)
            values["event_cap_lowest"] = str(self.cap.lowest)
        return values

    def publish_diagnostics(self) -> None:
        """Publish the diagnostics status now (see :class:`~cm_bnb_ros.node.diagnostics.Stats`)."""
        status = self.stats.status(self.diagnostics_values(), pool_dropped=self.pool.stats.dropped,
                                   calibrated=self.camera is not None,
                                   name=f"{self.get_name()}: angular velocity",
                                   hardware_id=self.config.events_topic)
        self.out.diagnostics(status, self.get_clock().now().to_msg())
