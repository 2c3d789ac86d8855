"""The node's counters and its ``/diagnostics`` status.

:class:`Stats` counts packets, events and windows and keeps running figures of the
published estimates. :meth:`Stats.values` gives the status's key/values (strings; the
keys, their order and their formats are the node's interface, which tools and tests read),
:meth:`Stats.status` the ``diagnostic_msgs/DiagnosticStatus``: WARN when windows were
dropped, failed or incomplete, or packets were malformed or lost, since the previous
report, while the calibration is missing, or while the events topic has publishers of
another type and no event arrived (``input_problem``); OK otherwise.

Loss: ``packets_lost`` counts the packets missing by ``EventPacket.seq`` gaps,
``event_time_jumps`` the jumps in the events' clock of a stream without ``seq`` (dvs:
:class:`~cm_bnb_ros.node.intake.EventIntake`),
``windows_incomplete`` the windows not solved nor published because they lost events over
more than ``max_loss`` of their span, ``windows_published_with_loss`` those published with
a smaller loss (flagged in their certificates, their covariance inflated).

Latencies (``latency_ms_*``) run from the arrival of the event packet holding a window's
last event to the publication of its estimate (node's monotonic clock); the p95 is over
the latest :data:`LATENCY_WINDOWS` published windows. ``deadline_misses`` counts windows
with no estimate by their deadline (published late), ``windows_published_at_deadline``
those published at their deadline while their global search still ran,
``windows_certified`` the certificates that certify their published estimate,
``windows_caught_up`` those whose first solve started later than a tenth of the deadline after
the window was complete and so skipped the covariance
(:attr:`~cm_bnb_ros.core.result.WindowResult.caught_up`), ``covariance_undefined`` the
others published without a covariance (the curvature defines none).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from cm_bnb_ros.core.result import Status, WindowResult

__all__ = ["Stats", "LATENCY_WINDOWS"]

#: Published windows over which ``latency_ms_p95`` is taken (the latest ones).
LATENCY_WINDOWS = 1000


def _ms(seconds: float) -> str:
    """``seconds`` in ms with 3 decimals, or ``"nan"``."""
    return f"{seconds * 1e3:.3f}" if math.isfinite(seconds) else "nan"


class Stats:
    """Counters and running figures for ``/diagnostics`` (times in seconds)."""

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
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOWS)
        self.deadline_misses = 0
        self.at_deadline = 0
        self.searched = 0
        self.search_failed = 0
        self.certified = 0
        self.certificates = 0
        self.changed = 0
        self.no_covariance = 0
        self.caught_up = 0
        self.incomplete = 0
        self.lossy = 0
        self.reported_incomplete = 0
        self.reported_lost = 0
        self.time_jumps = 0       # possible losses of a stream without seq (the intake's)
        self.reported_jumps = 0
        self.input_problem = ""   # why no events arrive (the intake's; WARN while set)

    def add_published(self, r: WindowResult, latency_s: float = math.nan) -> None:
        """Count the published estimate of a solved window (latency from its last event
        to its publication, s; solve time, gap, status, omega)."""
        self.published += 1
        self.last_omega = r.omega
        self.last_latency = latency_s
        if math.isfinite(latency_s):
            self.sum_latency += latency_s
            self.latencies.append(latency_s)
        self.last_solve = r.seconds
        self.sum_solve += r.seconds
        self.max_solve = max(self.max_solve, r.seconds)
        self.last_gap = r.gap
        self.last_status = str(r.status)
        self.lossy += int(r.lost)
        if r.status is Status.TIME_LIMIT:
            self.time_limited += 1

    def values(self, *, pool: Any, decoder: Any, cutter: Any, max_in_flight: int, method: str,
               calibrated: bool) -> dict[str, str]:
        """The status's key/values, as strings.

        Args:
            pool: the :class:`~cm_bnb_ros.pipeline.pool.SolverPool` (its ``stats`` and
                ``in_flight``).
            decoder: the :class:`~cm_bnb_ros.io.decoders.PacketDecoder` (``n_lost``,
                ``n_dropped``).
            cutter: the :class:`~cm_bnb_ros.pipeline.windows.WindowCutter` (its report).
            max_in_flight: the configured value.
            method: the configured value.
            calibrated: whether the calibration is known.
        """
        p = pool.stats
        n = self.published  # means are nan until something was measured
        n_lat = len(self.latencies)
        return {
            "windows_received": str(self.windows),
            "windows_solved": str(self.published),
            "windows_dropped": str(p.dropped + self.no_calibration),
            "windows_dropped_no_calibration": str(self.no_calibration),
            "windows_failed": str(self.failed),
            "windows_time_limited": str(self.time_limited),
            "queue_depth": str(pool.in_flight),
            "max_in_flight": str(max_in_flight),
            "packets_received": str(self.packets),
            "packets_malformed": str(self.malformed),
            "packets_lost": str(decoder.n_lost),
            "event_time_jumps": str(self.time_jumps),
            "events_received": str(self.events),
            "events_outside_sensor": str(decoder.n_dropped),
            "events_late_dropped": str(cutter.report.late_dropped),
            "latency_ms_last": _ms(self.last_latency),
            "latency_ms_mean": _ms(self.sum_latency / n_lat if n_lat else math.nan),
            "solve_time_ms_last": _ms(self.last_solve),
            "solve_time_ms_mean": _ms(self.sum_solve / n if n else math.nan),
            "solve_time_ms_max": _ms(self.max_solve if n else math.nan),
            "gap_last": f"{self.last_gap:.6g}",
            "status_last": self.last_status,
            "omega_last": ",".join(f"{v:.6g}" for v in self.last_omega),
            "worker_restarts": str(p.restarts),
            "method": method,
            "calibrated": str(calibrated).lower(),
            "latency_ms_p95": _ms(float(np.percentile(self.latencies, 95))
                                  if self.latencies else math.nan),
            "deadline_misses": str(self.deadline_misses),
            "windows_published_at_deadline": str(self.at_deadline),
            "windows_searched": str(self.searched),
            "windows_search_failed": str(self.search_failed),
            "windows_certified": str(self.certified),
            "certificates_published": str(self.certificates),
            "certificates_changed": str(self.changed),
            "covariance_undefined": str(self.no_covariance),
            "windows_caught_up": str(self.caught_up),
            "windows_incomplete": str(self.incomplete),
            "windows_published_with_loss": str(self.lossy),
        }

    def status(self, values: dict[str, str], *, pool_dropped: int, calibrated: bool,
               name: str, hardware_id: str) -> DiagnosticStatus:
        """The ``DiagnosticStatus`` with ``values``; WARN (the message lists what) when
        windows were dropped (``pool_dropped`` by the pool, plus those without calibration)
        or failed or incomplete, or packets were malformed or lost (``values``'
        ``packets_lost``), since the previous call, or while not ``calibrated``; OK
        (``"ok"``) otherwise. Marks those counts as reported."""
        dropped = pool_dropped + self.no_calibration
        level, message = DiagnosticStatus.OK, "ok"
        problems = []
        if dropped > self.reported_drops:
            problems.append(f"{dropped - self.reported_drops} window(s) dropped")
        if self.failed > self.reported_failed:
            problems.append(f"{self.failed - self.reported_failed} window(s) failed")
        if self.malformed > self.reported_malformed:
            problems.append(f"{self.malformed - self.reported_malformed} malformed packet(s)")
        lost = int(values.get("packets_lost", "0"))
        if lost > self.reported_lost:
            problems.append(f"{lost - self.reported_lost} packet(s) lost")
        if self.time_jumps > self.reported_jumps:
            problems.append(f"{self.time_jumps - self.reported_jumps} jump(s) in the events' "
                            "time (packets may be lost)")
        if self.incomplete > self.reported_incomplete:
            problems.append(f"{self.incomplete - self.reported_incomplete} window(s) "
                            "incomplete (lost events, not published)")
        if not calibrated:
            problems.append("waiting for the calibration")
        if self.input_problem:
            problems.append(self.input_problem)
        if problems:
            level, message = DiagnosticStatus.WARN, "; ".join(problems) + " since the last report"
        self.reported_drops = dropped
        self.reported_failed = self.failed
        self.reported_malformed = self.malformed
        self.reported_lost, self.reported_incomplete = lost, self.incomplete
        self.reported_jumps = self.time_jumps
        st = DiagnosticStatus()
        st.level = level
        st.name = name
        st.message = message
        st.hardware_id = hardware_id
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return st
