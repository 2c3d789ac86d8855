"""The node's publishers: estimates, covariances, certificates, images, diagnostics.

:class:`Outputs` creates the output publishers of a
:class:`~cm_bnb_ros.node.estimator.RotationEstimator` (RELIABLE, KeepLast: 100 for the
per-window topics, 10 for ``/diagnostics``), publishes one
:class:`~cm_bnb_ros.node.schedule.Publication` (its ``TwistStamped``, the
``TwistWithCovarianceStamped`` where a covariance is defined, the event image) and the
final certificates, counting them in the node's
:class:`~cm_bnb_ros.node.diagnostics.Stats`.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from cm_bnb_ros.node import conversions as conv

__all__ = ["Outputs"]

_OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
_DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


class Outputs:
    """The publishers of ``node`` (an rclpy Node) for its ``config`` (a NodeConfig); counts
    into ``stats``."""

    def __init__(self, node: Any, config: Any, stats: Any) -> None:
        pub = node.create_publisher
        self.config, self.stats = config, stats
        self.twist = pub(TwistStamped, config.twist_topic, _OUTPUT_QOS)
        self.cov = (pub(TwistWithCovarianceStamped, config.covariance_topic, _OUTPUT_QOS)
                    if config.covariance_topic else None)
        self.cert = (pub(DiagnosticStatus, config.certificate_topic, _OUTPUT_QOS)
                     if config.certificate_topic else None)
        self.diag = pub(DiagnosticArray, config.diagnostics_topic, _DIAG_QOS)
        self.image = pub(Image, config.image_topic, _OUTPUT_QOS) if config.publish_image else None

    def publish(self, p: Any) -> None:
        """Publish a window's estimate (and covariance, image); count it."""
        r, s = p.result, self.stats
        msg = conv.twist_message(r, self.config.frame_id or r.frame_id)
        self.twist.publish(msg)
        if self.cov is not None and p.covariance is not None:
            self.cov.publish(conv.twist_covariance_message(r, msg.header.frame_id,
                                                           p.covariance))
        s.no_covariance += int(p.covariance is None)
        if self.image is not None and r.image is not None:
            self.image.publish(conv.image_message(r.image, msg.header))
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
                self.cert.publish(conv.certificate_status(cert))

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
