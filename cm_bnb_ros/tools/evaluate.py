"""``cm-bnb evaluate``: compare per-window estimates with ground truth (Table 1 / Fig. 5).

For every results file (one method each: a results bag written by ``cm-bnb estimate`` or
its CSV, or a recording of the ``rotation_estimator`` node; read by :func:`load_estimates`,
see below) and every window solved in it, the ground-truth angular velocity is averaged
over the window (:meth:`~cm_bnb_ros.tools.scoring.AngularVelocityTrack.mean_over`, the
exact mean of the linearly interpolated track over ``[start, end]``) and compared with
the estimate by the paper's two errors (eqs. 42, 43;
:func:`~cm_bnb_ros.tools.scoring.angular_errors`)::

    eps = |w_gt - w|          (the error of the vector)
    phi = ||w_gt| - |w||      (the error of the angular rate)

reported in deg/s as AVG and SD over the windows (SD: the sample standard deviation,
N - 1, like Matlab's ``std``), with N, the windows left out (skipped or failed windows,
windows not fully inside the ground truth's time span) and the mean solver time.

Ground truth (:func:`load_ground_truth`, read by
:class:`~cm_bnb_ros.io.groundtruth.AngularVelocitySamples`' builders), with its type from
``--gt-type`` or guessed:

* a bag: ``geometry_msgs/TwistStamped`` (``twist``: ``twist.angular``), ``sensor_msgs/Imu``
  (``imu``: ``angular_velocity``) or ``geometry_msgs/PoseStamped`` (``pose``: differenced
  orientations) on ``--gt-topic`` (default: the only topic of the first of these types
  the bag has, in that order);
* text: ``t wx wy wz`` (``omega-txt``), the dataset's ``imu.txt`` (``imu-txt``, gyro) or
  ``groundtruth.txt`` (``groundtruth-txt``, poses differenced over ``--pose-step`` samples,
  2 = the 10 ms central difference of the shared ``gt_omega_window.txt``), guessed from
  the file name and column count; a dataset folder uses its groundtruth.txt, else
  gt_omega_window.txt, else imu.txt.

``--time-offset`` is added to the ground-truth stamps and ``--R-cam-gt`` rotates its
vectors into the camera frame (``w_cam = R w_gt``).

Estimates (:func:`load_estimates`), per-window records of one file:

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
  status with ``windows_received``) are kept for the table (:func:`recording_notes`).

Every problem is an :class:`~cm_bnb_ros.errors.InputError` (a :class:`BagError` for a
bag) or a :class:`~cm_bnb_ros.errors.ConfigError` with a one-line message naming the
file, the topic and the option to pass.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cm_bnb_ros.core.result import Status
from cm_bnb_ros.errors import BagError, ConfigError, InputError
from cm_bnb_ros.tools.options import parse_floats

if TYPE_CHECKING:
    from cm_bnb_ros.tools.scoring import AngularVelocityTrack

__all__ = ["GT_TYPES", "TWIST_TYPE", "GroundTruth", "PublishedWindow", "LoadedEstimates",
           "MethodEvaluation", "load_ground_truth", "load_results", "load_estimates",
           "certificate_summary", "evaluate_records", "run_evaluate", "format_table",
           "recording_notes"]

#: Values of ``--gt-type``.
GT_TYPES = ("twist", "imu", "pose", "omega-txt", "imu-txt", "groundtruth-txt")
#: The message type of a node recording's estimates (and of ``twist`` ground truth).
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
_BAG_TYPES = {"twist": TWIST_TYPE, "imu": "sensor_msgs/msg/Imu",
              "pose": "geometry_msgs/msg/PoseStamped"}
_TEXT_TYPES = ("omega-txt", "imu-txt", "groundtruth-txt")
_STATUS_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"
_ARRAY_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
DEG = 180.0 / math.pi
_NS = 1_000_000_000


# =========================================================================== ground truth
@dataclass
class GroundTruth:
    """A loaded ground-truth track and where it came from."""

    track: AngularVelocityTrack
    path: str
    gt_type: str
    topic: str | None = None
    time_offset_s: float = 0.0
    rotated: bool = False

    def describe(self) -> dict:
        a, b = self.track.span_ns
        return {"path": self.path, "type": self.gt_type, "topic": self.topic,
                "samples": len(self.track), "start_s": a / 1e9, "end_s": b / 1e9,
                "frame": self.track.frame, "time_offset_s": self.time_offset_s,
                "rotated": self.rotated, "dropped": self.track.n_dropped}


def _is_bag(p: Path) -> bool:
    if p.is_dir():
        return (p / "metadata.yaml").is_file() or any(
            c.suffix in (".mcap", ".db3") for c in p.iterdir() if c.is_file())
    return p.suffix.lower() != ".txt"


def _guess_text_type(p: Path) -> str:
    name = p.name.lower()
    if name == "imu.txt":
        return "imu-txt"
    if name == "groundtruth.txt":
        return "groundtruth-txt"
    try:
        with open(p, "rb") as f:
            for raw in f:
                fields = raw.decode("utf-8", "replace").split("#", 1)[0].split()
                if fields:
                    break
            else:
                fields = []
    except OSError as e:
        raise InputError(f"cannot read ground truth {p}: {e.strerror or e}") from None
    guess = {4: "omega-txt", 7: "imu-txt", 8: "groundtruth-txt"}.get(len(fields))
    if guess is None:
        raise InputError(f"cannot tell the kind of ground truth {p}: its first data line has "
                         f"{len(fields)} columns (4: 't wx wy wz', 7: imu.txt, 8: "
                         "groundtruth.txt); pass --gt-type")
    return guess


def load_ground_truth(path: str | Path, gt_type: str | None = None, topic: str | None = None, *,
                      time_offset_s: float = 0.0, R_cam_gt: Any = None, pose_step: int = 2,
                      stamp: str = "header") -> GroundTruth:
    """Load a ground-truth angular velocity track (see the module docstring).

    Raises:
        InputError / BagError: missing or unreadable source, unknown kind, missing topic.
        ConfigError: a ``gt_type`` that does not fit the source, bad offset / rotation.
    """
    from cm_bnb_ros.io.bags import open_bag
    from cm_bnb_ros.tools.scoring import AngularVelocityTrack

    p = Path(path).expanduser()
    if gt_type is not None and gt_type not in GT_TYPES:
        raise ConfigError(f"--gt-type must be one of {', '.join(GT_TYPES)}; got {gt_type!r}")
    if stamp not in ("header", "bag"):
        raise ConfigError(f"--gt-stamp must be 'header' or 'bag'; got {stamp!r}")
    if not p.exists():
        raise InputError(f"no such ground truth: {p}; pass a bag or a text file")
    if p.is_dir() and not _is_bag(p):
        for name in ("groundtruth.txt", "gt_omega_window.txt", "imu.txt"):
            if (p / name).is_file():
                p = p / name
                break
        else:
            raise InputError(f"{p} is a folder with neither a bag nor groundtruth.txt, "
                             "gt_omega_window.txt or imu.txt; pass the ground-truth file")
    opts = {"time_offset_s": time_offset_s, "R_cam_gt": R_cam_gt}
    if not _is_bag(p):
        if topic is not None:
            raise ConfigError(f"--gt-topic is for bags; {p} is a text file")
        kind = gt_type or _guess_text_type(p)
        if kind not in _TEXT_TYPES:
            raise ConfigError(f"--gt-type {kind} needs a bag; {p} is a text file (text types: "
                              f"{', '.join(_TEXT_TYPES)})")
        if kind == "omega-txt":
            track = AngularVelocityTrack.from_omega_txt(p, **opts)
        elif kind == "imu-txt":
            track = AngularVelocityTrack.from_imu_txt(p, **opts)
        else:
            track = AngularVelocityTrack.from_groundtruth_txt(p, step=pose_step, **opts)
        return GroundTruth(track, str(p), kind, None, float(time_offset_s), R_cam_gt is not None)

    if gt_type in _TEXT_TYPES:
        raise ConfigError(f"--gt-type {gt_type} is a text format; {p} is a bag (bag types: "
                          f"{', '.join(_BAG_TYPES)})")
    with open_bag(p) as bag:
        if topic is not None:
            info = bag.resolve_topic(topic)
            kinds = [k for k, v in _BAG_TYPES.items() if v == info.msgtype]
            if not kinds or (gt_type is not None and gt_type != kinds[0]):
                want = _BAG_TYPES[gt_type] if gt_type else " / ".join(_BAG_TYPES.values())
                raise ConfigError(f"--gt-topic {info.name} has type {info.msgtype}, not {want}")
            kind, name = kinds[0], info.name
        else:
            order = [gt_type] if gt_type else list(_BAG_TYPES)
            kind = name = None
            for k in order:
                cands = [t for t in bag.topics.values() if t.msgtype == _BAG_TYPES[k]]
                if len(cands) > 1:
                    raise ConfigError(f"{p} has {len(cands)} {_BAG_TYPES[k]} topics "
                                      f"({', '.join(t.name for t in cands)}); pass --gt-topic")
                if cands:
                    kind, name = k, cands[0].name
                    break
            if kind is None:
                want = " / ".join(_BAG_TYPES[k] for k in order)
                raise BagError(f"{p} has no ground-truth topic ({want}); topics: "
                               f"{bag.topic_list()}; pass --gt-topic or another --ground-truth")
    if kind == "twist":
        track = AngularVelocityTrack.from_bag_twist(p, name, stamp=stamp, **opts)
    elif kind == "imu":
        track = AngularVelocityTrack.from_bag_imu(p, name, stamp=stamp, **opts)
    else:
        track = AngularVelocityTrack.from_bag_poses(p, name, step=pose_step, stamp=stamp, **opts)
    return GroundTruth(track, str(p), kind, name, float(time_offset_s), R_cam_gt is not None)


# ============================================================================== estimates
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
    lost = [r for r in reports.values() if r.status == Status.INCOMPLETE]
    out.records.extend(lost)  # not published (lost events): left out, and said so
    if len(reports) > len(lost):
        out.notes.append(f"{len(reports) - len(lost)} report(s) on {report} match no "
                         "published estimate")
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


# ============================================================================= evaluation
@dataclass
class MethodEvaluation:
    """The evaluation of one results file.

    Attributes (arrays over the K evaluated windows): index; t_ns window centres; omega
    and gt (K, 3) rad/s; eps, phi (K,) rad/s; seconds (K,) solver time; start_ns (K,)
    window starts; certificates: :func:`certificate_summary` of the solved records (None
    where none has a certificate: a local method); n_incomplete: records not solved because
    they lost events; coverage: the ground truth's windows and which have no estimate and
    why (:func:`~cm_bnb_ros.tools.scoring.window_coverage`).
    """

    label: str
    path: str
    method: str
    n_records: int
    n_unsolved: int
    n_outside: int
    index: np.ndarray
    t_ns: np.ndarray
    omega: np.ndarray
    gt: np.ndarray
    eps: np.ndarray
    phi: np.ndarray
    seconds: np.ndarray
    start_ns: np.ndarray
    statuses: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)
    certificates: dict | None = None
    n_incomplete: int = 0
    coverage: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.eps.size)

    @staticmethod
    def _sd(a: np.ndarray) -> float:
        return float(np.std(a, ddof=1)) if a.size > 1 else 0.0

    def row(self) -> dict:
        """The table row: errors in deg/s; ``mean_seconds`` over the windows whose solver
        time is known (None -- ``nan`` in the table -- where none is)."""
        e, f = self.eps * DEG, self.phi * DEG
        timed = self.seconds[np.isfinite(self.seconds)]
        return {"label": self.label, "file": self.path, "method": self.method, "n": self.n,
                "avg_eps": float(e.mean()), "avg_phi": float(f.mean()),
                "sd_eps": self._sd(e), "sd_phi": self._sd(f),
                "median_eps": float(np.median(e)), "max_eps": float(e.max()),
                "windows_eps_over_100": int(np.count_nonzero(e > 100.0)),
                "mean_seconds": float(timed.mean()) if timed.size else None,
                "left_out": {"unsolved": self.n_unsolved, "incomplete": self.n_incomplete,
                             "outside_ground_truth": self.n_outside},
                "ground_truth_windows": self.coverage,
                "records": self.n_records, "statuses": self.statuses,
                "certificates": self.certificates, "source": self.source}


def certificate_summary(records: list) -> dict | None:
    """The certificates of the solved ``records``: ``solved``, ``certified`` (status
    ``optimal``), ``with_radius`` (records with a ``certified_radius``; older results
    files keep none), ``certified_radius_median`` and ``certified_radius_max`` (rad/s: no
    omega farther than it from a window's estimate beats it beyond the tolerance; None
    without); None when no record has a BnB certificate (a finite upper bound or a radius)."""
    solved = [r for r in records if isinstance(r.status, Status) and r.status.solved]
    if not any(math.isfinite(r.upper_bound) or not math.isnan(r.certified_radius)
               for r in solved):
        return None
    radii = np.array([r.certified_radius for r in solved if not math.isnan(r.certified_radius)])
    return {"solved": len(solved), "certified": sum(int(r.certified) for r in solved),
            "with_radius": int(radii.size),
            "certified_radius_median": float(np.median(radii)) if radii.size else None,
            "certified_radius_max": float(radii.max()) if radii.size else None}


def evaluate_records(records: list, gt: GroundTruth, label: str, path: str) -> MethodEvaluation:
    """Compare ``records`` (:class:`~cm_bnb_ros.core.result.WindowResult`, or
    :class:`PublishedWindow` of a node recording) with
    ``gt`` (see the module docstring); a record whose
    :class:`~cm_bnb_ros.core.result.Status` is not ``solved`` (skipped, error), or whose
    omega is not finite, is left out as unsolved.

    Raises:
        InputError: no window of the file can be evaluated (none solved, or none inside the
            ground truth's span: the message gives both spans).
    """
    from cm_bnb_ros.tools.scoring import angular_errors

    track = gt.track
    rows = []
    n_unsolved = n_outside = n_incomplete = 0
    statuses: dict[str, int] = {}
    for r in records:
        statuses[str(r.status)] = statuses.get(str(r.status), 0) + 1
        solved = r.status.solved if isinstance(r.status, Status) else True  # "published"
        if r.status == Status.INCOMPLETE:
            n_incomplete += 1
            continue
        if not solved or not np.all(np.isfinite(r.omega)):
            n_unsolved += 1
            continue
        g = track.mean_over(r.start_ns, r.end_ns)
        if not np.all(np.isfinite(g)):
            n_outside += 1
            continue
        rows.append((r.index, r.stamp_ns, np.asarray(r.omega, np.float64), g, r.seconds,
                     r.start_ns))
    if not rows:
        if n_unsolved + n_incomplete == len(records):
            raise InputError(f"{path}: none of its {len(records)} windows was solved "
                             f"(statuses: {', '.join(f'{k} {v}' for k, v in statuses.items())}); "
                             "nothing to evaluate")
        a, b = track.span_ns
        s0 = min(r.start_ns for r in records) / 1e9
        s1 = max(r.end_ns for r in records) / 1e9
        raise InputError(f"the ground truth {gt.path} covers {a / 1e9:.6f} .. {b / 1e9:.6f} s but "
                         f"no solved window of {path} ({s0:.6f} .. {s1:.6f} s) lies inside it; "
                         "are they the same recording? check --time-offset")
    idx = np.array([r[0] for r in rows], np.int64)
    t = np.array([r[1] for r in rows], np.int64)
    w = np.array([r[2] for r in rows], np.float64)
    g = np.array([r[3] for r in rows], np.float64)
    secs = np.array([r[4] for r in rows], np.float64)
    starts = np.array([r[5] for r in rows], np.int64)
    eps, phi = angular_errors(g, w)
    methods = sorted({r.method for r in records})
    from cm_bnb_ros.tools.scoring import window_coverage

    d_ns = Counter(int(r.end_ns) - int(r.start_ns) for r in records).most_common(1)[0][0]
    return MethodEvaluation(label, str(path), "/".join(methods), len(records), n_unsolved,
                            n_outside, idx, t, w, g, eps, phi, secs, starts,
                            dict(sorted(statuses.items())),
                            certificates=certificate_summary(records), n_incomplete=n_incomplete,
                            coverage=window_coverage(records, track.span_ns, d_ns))


def _labels(paths: list[str], records: list[list], given: list[str] | None) -> list[str]:
    if given:
        if len(given) != len(paths):
            raise ConfigError(f"--labels gives {len(given)} label(s) for {len(paths)} results "
                              "file(s); give one per file")
        return list(given)
    base = ["/".join(sorted({r.method for r in recs})) for recs in records]
    out = []
    for i, (b, p) in enumerate(zip(base, paths)):
        lab = b if base.count(b) == 1 else f"{b} ({Path(p).stem})"
        if lab in out:
            lab = f"{lab} #{i + 1}"
        out.append(lab)
    return out


# ================================================================================= output
def _seconds(v: float | None) -> str:
    """A mean solver time for the table: 3 decimals, ``nan`` where nothing was measured."""
    return "nan" if v is None else f"{v:.3f}"


def format_table(rows: list[dict], gt: dict) -> str:
    """The Table 1 style text table (deg/s)."""
    src = gt["path"] + (f" {gt['topic']}" if gt["topic"] else "")
    lines = [f"ground truth  {src} ({gt['type']}): {gt['samples']} samples, "
             f"{gt['start_s']:.6f} .. {gt['end_s']:.6f} s, frame {gt['frame']}"
             + (f", time offset {gt['time_offset_s']:+g} s" if gt["time_offset_s"] else "")
             + (", rotated by --R-cam-gt" if gt["rotated"] else ""),
             "errors in deg/s: eps = |w_gt - w|, phi = ||w_gt| - |w||; AVG and SD (N - 1) over "
             "the N windows with ground truth", ""]
    wl = max([len("Method")] + [len(r["label"]) for r in rows])
    head = (f"{'Method':<{wl}}  {'N':>5}  {'AVG(eps)':>9}  {'AVG(phi)':>9}  {'SD(eps)':>9}  "
            f"{'SD(phi)':>9}  {'s/window':>9}  {'left out':>8}")
    lines += [head, "-" * len(head)]
    for r in rows:
        lo = sum(r["left_out"].values())
        lines.append(f"{r['label']:<{wl}}  {r['n']:>5}  {r['avg_eps']:>9.2f}  {r['avg_phi']:>9.2f}  "
                     f"{r['sd_eps']:>9.2f}  {r['sd_phi']:>9.2f}  {_seconds(r['mean_seconds']):>9}  "
                     f"{lo:>8}")
    notes = []
    for r in rows:
        lo = r["left_out"]
        if lo["unsolved"] or lo["outside_ground_truth"] or lo.get("incomplete"):
            notes.append(f"{r['label']}: {lo['unsolved']} window(s) skipped or failed, "
                         + (f"{lo['incomplete']} incomplete (lost events), "
                            if lo.get("incomplete") else "")
                         + f"{lo['outside_ground_truth']} not inside the ground truth's span")
        cov = r.get("ground_truth_windows") or {}
        if cov.get("windows", 0) > cov.get("estimated", 0):
            notes.append(f"{r['label']}: {cov['windows'] - cov['estimated']} of the "
                         f"{cov['windows']} ground-truth windows have no estimate: "
                         f"{cov['incomplete']} incomplete (lost events), {cov['skipped']} "
                         f"skipped, {cov['error']} failed, {cov['missing']} without a record "
                         "(no events, events lost whole, or dropped / not received by the node)")
    for r in rows:
        c = r.get("certificates")
        if c:
            notes.append(f"{r['label']}: {c['certified']} of {c['solved']} solved window(s) "
                         "certified" + (f"; certified radius median "
                                        f"{c['certified_radius_median']:.3g} rad/s, max "
                                        f"{c['certified_radius_max']:.3g}" if c["with_radius"]
                                        else ""))
    for r in rows:
        notes.extend(recording_notes(r))
    if notes:
        lines += [""] + notes
    return "\n".join(lines)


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


# ==================================================================================== run
def _parse_rotation(value: Any) -> np.ndarray | None:
    v = parse_floats(value, 9, "--R-cam-gt", "r11,r12,r13,r21,r22,r23,r31,r32,r33 (row-major)")
    return None if v is None else np.array(v, np.float64).reshape(3, 3)


def run_evaluate(args: Any) -> dict:
    """Run ``cm-bnb evaluate``; returns the JSON-ready result (``ground_truth``, ``methods``
    rows, ``plots``)."""
    results = list(args.results)
    if not results:
        raise ConfigError("give at least one results file")
    offset = getattr(args, "time_offset", None) or 0.0
    if not math.isfinite(offset):
        raise ConfigError(f"--time-offset must be finite; got {offset!r}")
    step = getattr(args, "pose_step", None)
    step = 2 if step is None else step  # 0 is refused below, not taken for the default
    if isinstance(step, bool) or int(step) != step or step < 1:
        raise ConfigError(f"--pose-step must be an integer >= 1; got {step!r}")
    R = _parse_rotation(getattr(args, "R_cam_gt", None))
    allow_partial = bool(getattr(args, "allow_partial", False))
    gt = load_ground_truth(args.ground_truth, getattr(args, "gt_type", None),
                           getattr(args, "gt_topic", None), time_offset_s=float(offset),
                           R_cam_gt=R, pose_step=int(step),
                           stamp=getattr(args, "gt_stamp", None) or "header")
    loaded = [load_estimates(p, estimate_topic=getattr(args, "estimate_topic", None),
                             report_topic=getattr(args, "report_topic", None),
                             window_s=getattr(args, "window", None),
                             exclude=(gt.topic,) if gt.topic else (), allow_partial=allow_partial)
              for p in results]
    records = [x.records for x in loaded]
    labels = _labels(results, records, getattr(args, "labels", None))
    evals = [evaluate_records(recs, gt, lab, p) for recs, lab, p in zip(records, labels, results)]
    for e, x in zip(evals, loaded):
        e.source = x.describe()
    out = {"ground_truth": gt.describe(), "units": "deg/s",
           "sd": "sample standard deviation (N - 1)",
           "methods": [e.row() for e in evals], "plots": []}
    plots = getattr(args, "plots", None)
    if plots:
        from cm_bnb_ros.tools.plots import write_plots

        out["plots"] = write_plots(evals, gt, plots)
    return out
