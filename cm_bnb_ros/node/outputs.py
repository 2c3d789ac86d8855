"""The node's publishers: estimates, covariances, certificates, images, diagnostics.

:class:`Outputs` creates the output publishers of a
:class:`~cm_bnb_ros.node.estimator.RotationEstimator` (RELIABLE, KeepLast: 100 for the
per-window topics, 10 for ``/diagnostics``), publishes one
:class:`~cm_bnb_ros.node.schedule.Publication` (its ``TwistStamped``, the
``TwistWithCovarianceStamped`` where a covariance is defined, the event image) and the
final certificates, counting them in the node's
:class:`~cm_bnb_ros.node.diagnostics.Stats`. The per-window messages are published
serialised (built by :mod:`cm_bnb_ros.node.messages` as CDR bytes, which rclpy sends
as they are), the image and the diagnostics as message objects.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSCompatibility, QoSProfile,
                       ReliabilityPolicy, qos_check_compatible)
from sensor_msgs.msg import Image

from cm_bnb_ros.node import messages as conv

__all__ = ["Outputs"]

_OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
_NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
#: The name the ROS graph gives an endpoint whose node it has not discovered yet.
_UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
_DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


class Outputs:
    """The publishers of ``node`` (an rclpy Node) for its ``config`` (a NodeConfig); counts
    into ``stats``.

    The publishers have no middleware event handlers (rclpy's default ones, which log an
    incompatible QoS, add waitables that every executor wake-up pays for, ~25 us each on
    these machines): :meth:`check_subscribers` (the node's 1 s check) logs the same.
    """

    def __init__(self, node: Any, config: Any, stats: Any) -> None:
        def pub(msg_type: Any, topic: str, qos: QoSProfile) -> Any:
            return node.create_publisher(msg_type, topic, qos, event_callbacks=_NO_EVENTS)

        self.config, self.stats = config, stats
        self.twist = pub(TwistStamped, config.twist_topic, _OUTPUT_QOS)
        self.cov = (pub(TwistWithCovarianceStamped, config.covariance_topic, _OUTPUT_QOS)
                    if config.covariance_topic else None)
        self.cert = (pub(DiagnosticStatus, config.certificate_topic, _OUTPUT_QOS)
                     if config.certificate_topic else None)
        self.diag = pub(DiagnosticArray, config.diagnostics_topic, _DIAG_QOS)
        self.image = pub(Image, config.image_topic, _OUTPUT_QOS) if config.publish_image else None
        self._incompatible: set[tuple[str, str]] = set()

    def check_subscribers(self, node: Any, warn: Any) -> None:
        """Warn once per (topic, subscriber node) whose QoS cannot receive from the
        publisher. Both profiles as the ROS graph reports them (``node``'s
        ``get_publishers_info_by_topic`` / ``get_subscriptions_info_by_topic``), so that
        their default durations compare alike. A subscriber whose node is not yet
        discovered (``_NODE_NAME_UNKNOWN_``) waits for the next check, so that it is
        named, and warned about, once."""
        me = (node.get_namespace().rstrip("/"), node.get_name())
        for p in (self.twist, self.cov, self.cert, self.diag, self.image):
            if p is None:
                continue
            subs = node.get_subscriptions_info_by_topic(p.topic_name)
            if not subs:
                continue
            mine = [i.qos_profile for i in node.get_publishers_info_by_topic(p.topic_name)
                    if (i.node_namespace.rstrip("/"), i.node_name) == me]
            for info in subs if mine else ():
                if info.node_name == _UNKNOWN_NODE:  # discovery not complete: next check
                    continue
                who = (p.topic_name, f"{info.node_namespace.rstrip('/')}/{info.node_name}")
                if who in self._incompatible:
                    continue
                compat, reason = qos_check_compatible(mine[0], info.qos_profile)
                if compat == QoSCompatibility.ERROR:
                    self._incompatible.add(who)
                    warn(f"the subscriber {who[1]} of {who[0]} requests a QoS incompatible "
                         f"with the node's (RELIABLE, VOLATILE, KeepLast): it receives "
                         f"nothing ({reason.strip().rstrip(';')})")

    def publish(self, p: Any) -> None:
        """Publish a window's estimate (and covariance, image); count it. The per-window
        messages go out serialised (:func:`~cm_bnb_ros.node.messages.twist_cdr`, ...:
        rclpy publishes bytes as they are)."""
        r, s = p.result, self.stats
        frame_id = self.config.frame_id or r.frame_id
        self.twist.publish(conv.twist_cdr(r, frame_id))
        if self.cov is not None and p.covariance is not None:
            self.cov.publish(conv.twist_covariance_cdr(r, frame_id, p.covariance))
        s.no_covariance += int(p.covariance is None and not p.caught_up)
        s.caught_up += int(p.caught_up)
        if self.image is not None and r.image is not None:
            self.image.publish(conv.image_message(r.image,
                                                  conv.twist_message(r, frame_id).header))
        s.add_published(r, p.latency_s)
        s.deadline_misses += int(p.deadline_missed)
        s.at_deadline += int(p.by_deadline)

    def certificates(self, certs: list) -> None:
        """Publish final certificates; count them."""
        s = self.stats
        for cert in certs:
            s.certificates += 1
            s.certified += int(cert.certified)
            s.changed += int(cert.changed)
            if self.cert is not None:
                self.cert.publish(conv.certificate_cdr(cert))

    def diagnostics(self, status: DiagnosticStatus, stamp: Any) -> None:
        """Publish the diagnostics status."""
        self.diag.publish(conv.diagnostic_array(status, stamp))

    def wait_acked(self, seconds: float) -> None:
        """Let the subscribers acknowledge the last samples before the publishers go away
        with the node (best effort, ``seconds`` for all publishers together)."""
        import time

        from rclpy.duration import Duration

        end = time.monotonic() + seconds
        for pub in (self.twist, self.cov, self.cert, self.diag, self.image):
            left = end - time.monotonic()
            if pub is not None and left > 0:
                try:
                    pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
                except Exception:  # noqa: BLE001 - best effort at shutdown
                    pass
