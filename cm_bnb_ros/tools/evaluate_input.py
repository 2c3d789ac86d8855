"""``cm-bnb evaluate``'s estimates: a results file of ``cm-bnb estimate``, or a node recording.

:func:`load_estimates` reads one file into per-window records for
:func:`cm_bnb_ros.tools.evaluate.evaluate_records`:

* a results **CSV**, or a results **bag** of ``cm-bnb estimate`` (a bag with its
  ``/cm_bnb/report`` topic, and ``/cm_bnb/twist`` or the ``--estimate-topic``): the
  :class:`~cm_bnb_ros.core.result.WindowResult` of every window
  (:func:`cm_bnb_ros.io.results.read_results_mcap`, strict: reports and twists must pair);
* a **recording** of the ``rotation_estimator`` node (``cm-bnb record OUT.mcap --topics
  /rotation_estimator/angular_velocity /rotation_estimator/certificate /diagnostics``):
  its ``geometry_msgs/TwistStamped`` estimates (``--estimate-topic``; default
  ``/cm_bnb/twist``, else the bag's only TwistStamped topic that is not the ground truth's),
  stamped at the window centres. A window whose per-window report is in the recording
  (``--report-topic``; default: ``<the estimates' namespace>/certificate``, else the only
  ``diagnostic_msgs/DiagnosticStatus`` topic; the node's certificates carry the results
  report's columns) is that report's record with the published omega; any other is a
  :class:`PublishedWindow` (status ``published``, solver time unknown) whose span is one
  window length around its stamp: ``--window``, else the reports' window length, else the
  smallest spacing of the stamps (noted). The node's last ``/diagnostics`` values (the
  status with ``windows_received``) are kept for the table.

Every problem is an :class:`~cm_bnb_ros.errors.InputError` (a :class:`BagError` for a
bag) or a :class:`~cm_bnb_ros.errors.ConfigError` with a one-line message naming the
file, the topic and the option to pass.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import BagError, ConfigError, InputError

__all__ = ["TWIST_TYPE", "PublishedWindow", "LoadedEstimates", "load_results", "load_estimates",
           "recording_notes"]

TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
_STATUS_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"
_ARRAY_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
_NS = 1_000_000_000


@dataclass(frozen=True, eq=False)
class PublishedWindow:
    """A published estimate without its window's report (a node recording's twist).

    Attributes:
        index: its position among the recording's estimates.
        start_ns, end_ns: the window span, int ns (one window length around the stamp).
        stamp_ns: the message's header stamp (the window centre), int ns.
        frame_id: the message's frame.
        omega: float64 (3,) rad/s.
        method: the node's method (from its diagnostics), or ``"unknown"``.
        status: ``"published"`` (the solve's status is not known).
        seconds: NaN (the solver time is not known).
    """

    index: int
    start_ns: int
    end_ns: int
    stamp_ns: int
    frame_id: str
    omega: np.ndarray
    method: str = "unknown"
    status: str = "published"
    seconds: float = math.nan


@dataclass
class LoadedEstimates:
    """The records of one file and where they came from (see :func:`load_estimates`)."""

    path: str
    kind: str  # "results" or "recording"
    records: list
    topic: str | None = None
    report_topic: str | None = None
    reports: int = 0
    window_s: float | None = None
    window_from: str = ""
    diagnostics: dict[str, str] | None = None
    notes: list[str] = field(default_factory=list)

    def describe(self) -> dict:
        """JSON-ready: kind, topics, reports matched, window length and its source,
        the node's last diagnostics values, notes."""
        return {"kind": self.kind, "topic": self.topic, "report_topic": self.report_topic,
                "reports_matched": self.reports, "window_s": self.window_s,
                "window_from": self.window_from, "diagnostics": self.diagnostics,
                "notes": list(self.notes)}


def load_results(path: str | Path, *, allow_partial: bool = False, topic: str | None = None,
                 report_topic: str | None = None) -> list:
    """The :class:`~cm_bnb_ros.core.result.WindowResult` records of a results bag / MCAP
    file (its topics ``topic`` / ``report_topic``, default estimate's), or of a results CSV
    (``*.csv``).

    Raises:
        InputError, BagError: unreadable, not a results file, or no windows.
    """
    from cm_bnb_ros.io.results import DEFAULT_REPORT_TOPIC, DEFAULT_TOPIC, read_results_mcap
    from cm_bnb_ros.io.results_csv import read_results_csv

    p = Path(path).expanduser()
    if p.suffix.lower() == ".csv":
        recs = read_results_csv(p, allow_partial=allow_partial)
    else:
        recs = read_results_mcap(p, allow_partial=allow_partial, topic=topic or DEFAULT_TOPIC,
                                 report_topic=report_topic or DEFAULT_REPORT_TOPIC)
    if not recs:
        raise InputError(f"{p} holds no estimates (0 windows)")
    return recs


def load_estimates(path: str | Path, *, estimate_topic: str | None = None,
                   report_topic: str | None = None, window_s: float | None = None,
                   exclude: tuple[str, ...] = (), allow_partial: bool = False
                   ) -> LoadedEstimates:
    """The records of a results file or a node recording (see the module docstring).

    Args:
        path: the file.
        estimate_topic: the TwistStamped topic of the estimates (None: see above).
        report_topic: the per-window report topic (None: see above).
        window_s: window length of estimates without a report, seconds (None: see above).
        exclude: topics that are not estimates (the ground truth's).
        allow_partial: read results bags left unclosed by a killed run.

    Raises:
        InputError, BagError, ConfigError: see the module docstring.
    """
    from cm_bnb_ros.io.bags import open_bag
    from cm_bnb_ros.io.results import DEFAULT_REPORT_TOPIC, DEFAULT_TOPIC

    if window_s is not None and not (math.isfinite(window_s) and window_s > 0):
        raise ConfigError(f"--window must be a positive number of seconds; got {window_s!r}")
    p = Path(path).expanduser()
    if p.suffix.lower() == ".csv" or not p.exists():
        return LoadedEstimates(str(path), "results", load_results(p, allow_partial=allow_partial))
    try:
        with open_bag(p) as bag:
            topics = dict(bag.topics)
    except BagError:  # damaged or unfinished: the results reader says how (or salvages it)
        return LoadedEstimates(str(path), "results", load_results(
            p, allow_partial=allow_partial, topic=estimate_topic, report_topic=report_topic))
    if (report_topic or DEFAULT_REPORT_TOPIC) == DEFAULT_REPORT_TOPIC \
            and DEFAULT_REPORT_TOPIC in topics:  # estimate's results bag: read strictly
        recs = load_results(p, allow_partial=allow_partial, topic=estimate_topic)
        return LoadedEstimates(str(path), "results", recs, estimate_topic or DEFAULT_TOPIC,
                               DEFAULT_REPORT_TOPIC, len(recs))
    return _load_recording(p, str(path), topics, estimate_topic, report_topic, window_s, exclude)


def _twist_topic(where: str, topics: dict, given: str | None, exclude: tuple[str, ...]) -> str:
    from cm_bnb_ros.io.results import DEFAULT_REPORT_TOPIC, DEFAULT_TOPIC

    listing = ", ".join(f"{t.name} ({t.msgtype}, {t.count} msgs)" for t in topics.values())
    if given is not None:
        info = topics.get(given) or topics.get(given[1:] if given.startswith("/") else "/" + given)
        if info is None:
            raise BagError(f"{where} has no topic {given}; it has: {listing or 'no topics'}; "
                           "pass another --estimate-topic")
        if info.msgtype != TWIST_TYPE:
            raise ConfigError(f"--estimate-topic {info.name} of {where} has type {info.msgtype}, "
                              f"not {TWIST_TYPE}")
        return info.name
    if DEFAULT_TOPIC in topics and topics[DEFAULT_TOPIC].msgtype == TWIST_TYPE:
        return DEFAULT_TOPIC
    cands = [t.name for t in topics.values() if t.msgtype == TWIST_TYPE and t.name not in exclude]
    if not cands:
        truth = [t for t in exclude if t in topics]
        raise InputError(
            f"{where} has no topic {DEFAULT_REPORT_TOPIC} (it is not a results bag of cm-bnb "
            f"estimate) and no {TWIST_TYPE} topic of estimates"
            + (f" other than the ground truth's {', '.join(truth)}" if truth else "")
            + f"; it has: {listing or 'no topics'}; record the node's "
            "/rotation_estimator/angular_velocity, or pass --estimate-topic")
    if len(cands) > 1:
        raise ConfigError(f"{where} has {len(cands)} {TWIST_TYPE} topics ({', '.join(cands)}); "
                          "pass --estimate-topic")
    return cands[0]


def _report_topic(where: str, topics: dict, given: str | None, twist: str) -> str | None:
    if given is not None:
        info = topics.get(given)
        if info is None:
            raise BagError(f"{where} has no topic {given}; pass another --report-topic")
        if info.msgtype != _STATUS_TYPE:
            raise ConfigError(f"--report-topic {given} of {where} has type {info.msgtype}, not "
                              f"{_STATUS_TYPE}")
        return given
    sibling = twist.rsplit("/", 1)[0] + "/certificate"
    if sibling in topics and topics[sibling].msgtype == _STATUS_TYPE:
        return sibling
    cands = [t.name for t in topics.values() if t.msgtype == _STATUS_TYPE]
    return cands[0] if len(cands) == 1 else None


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)


def _load_recording(p: Path, where: str, topics: dict, estimate_topic: str | None,
                    report_topic: str | None, window_s: float | None,
                    exclude: tuple[str, ...]) -> LoadedEstimates:
    from cm_bnb_ros.io.bags import open_bag
    from cm_bnb_ros.io.results import from_row

    twist = _twist_topic(where, topics, estimate_topic, exclude)
    report = _report_topic(where, topics, report_topic, twist)
    diag_topics = [t.name for t in topics.values() if t.msgtype == _ARRAY_TYPE]
    twists: list[tuple[int, str, np.ndarray]] = []
    reports: dict[int, Any] = {}
    diagnostics: dict[str, str] | None = None
    bad_reports = 0
    with open_bag(p) as bag:
        for m in bag.messages([twist] + ([report] if report else []) + diag_topics):
            msg = m.message
            if m.topic == twist:
                a = msg.twist.angular
                twists.append((_stamp(msg.header), str(msg.header.frame_id),
                               np.array([a.x, a.y, a.z], np.float64)))
            elif m.topic == report:
                values = {kv.key: kv.value for kv in msg.values}
                try:
                    rec = from_row(values)
                except InputError:
                    bad_reports += 1
                    continue
                reports[rec.stamp_ns] = rec
            else:
                for st in msg.status:
                    values = {kv.key: kv.value for kv in st.values}
                    if "windows_received" in values:
                        diagnostics = values
    if not twists:
        raise InputError(f"{where}: topic {twist} has no messages (nothing was published while "
                         "it was recorded); nothing to evaluate")
    if report_topic is not None and not reports:
        raise InputError(f"{where}: no message of --report-topic {report} is a per-window report "
                         "(the results report's columns, as the node's certificates have)")
    out = LoadedEstimates(where, "recording", [], twist, report if reports else None,
                          diagnostics=diagnostics)
    if bad_reports:
        out.notes.append(f"{bad_reports} message(s) of {report} are not per-window reports")
    d_ns = _window_ns(out, window_s, reports, twists)
    method = (diagnostics or {}).get("method") or "unknown"
    for i, (stamp, frame, omega) in enumerate(twists):
        rec = reports.pop(stamp, None)
        if rec is not None:
            out.reports += 1
            if not np.array_equal(rec.omega, omega):
                out.notes.append(f"window {rec.index}: its report's omega differs from the "
                                 "published one; the published one is evaluated")
                rec = replace(rec, omega=omega)
            out.records.append(rec)
            continue
        if d_ns is None:
            raise ConfigError(f"{where}: cannot tell the window length of the estimates on "
                              f"{twist} (one estimate, no report); pass --window")
        start = stamp - d_ns // 2
        out.records.append(PublishedWindow(i, start, start + d_ns, stamp, frame, omega, method))
    if reports:
        out.notes.append(f"{len(reports)} report(s) on {report} match no published estimate")
    return out


def _window_ns(out: LoadedEstimates, window_s: float | None, reports: dict,
               twists: list) -> int | None:
    """The window length of estimates without a report, ns (sets ``out.window_*``)."""
    if window_s is not None:
        out.window_s, out.window_from = float(window_s), "--window"
        return int(round(window_s * _NS))
    if reports:
        d = Counter(r.end_ns - r.start_ns for r in reports.values()).most_common(1)[0][0]
        out.window_s, out.window_from = d / _NS, "reports"
        return int(d)
    stamps = np.unique(np.array([t[0] for t in twists], np.int64))
    if stamps.size < 2:
        return None
    d = int(np.diff(stamps).min())
    out.window_s, out.window_from = d / _NS, "stamps"
    out.notes.append(f"window length {d / 1e6:g} ms inferred from the spacing of the stamps on "
                     f"{out.topic}; pass --window if the node used another")
    return d


def recording_notes(row: dict) -> list[str]:
    """The evaluation table's notes on a row of a node recording (its ``source``: topics,
    window length, the node's diagnostics, notes); none for a results file."""
    src = row.get("source") or {}
    if src.get("kind") != "recording":
        return []
    lines = [f"{row['label']}: node recording, {row['records']} estimate(s) on {src['topic']}"
             + (f", {src['reports_matched']} with their certificate on {src['report_topic']}"
                if src["report_topic"] else ", no per-window certificates")
             + (f"; window {src['window_s'] * 1e3:g} ms (from {src['window_from']})"
                if src["window_s"] else "")]
    d = src.get("diagnostics")
    if d:
        keys = ("windows_received", "windows_solved", "windows_dropped", "windows_failed",
                "windows_certified", "deadline_misses", "latency_ms_p95")
        lines.append(f"{row['label']}: node diagnostics: "
                     + ", ".join(f"{k} {d[k]}" for k in keys if k in d))
    lines += [f"{row['label']}: {n}" for n in src.get("notes", [])]
    return lines
