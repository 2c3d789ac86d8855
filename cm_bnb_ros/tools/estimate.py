"""``cm-bnb estimate``: estimate the angular velocity of every window of a recording.

Inputs (:func:`load_input`):

* a bag -- ROS 1 ``.bag``, rosbag2 folder, ``.mcap`` or ``.db3`` -- with an event topic
  (``event_camera_msgs/EventPacket``, ``event_array_msgs/EventArray`` or
  ``dvs_msgs/EventArray``: anything :func:`cm_bnb_ros.io.bags.read_events` decodes);
* an Event Camera Dataset folder (``events.txt`` and ``calib.txt``) or an ``events.txt``
  (then the ``calib.txt`` beside it is used unless a calibration is given).

The camera comes from ``--fx/--fy/--cx/--cy/--width/--height[/--dist]``, a ``calib.txt``
(``--calib``), a bag's ``sensor_msgs/CameraInfo`` topic (``--camera-info-topic``; the only
CameraInfo topic of the bag is used when none is named) or, for the dataset's text form,
the ``calib.txt`` beside the events.

The events are cut into fixed-duration windows (:func:`cm_bnb_ros.pipeline.windows.cut_windows`)
and each window is solved (:func:`solve_window`) by the chosen method. Windows that are
independent (``--start zero``) are solved in parallel in a
``concurrent.futures.ProcessPoolExecutor`` (``spawn`` start method; each worker gets the
frozen :class:`SolveSettings` and the camera once, sets numba to one thread and warms the
kernels up on a tiny window, then receives only numpy arrays); ``--start previous`` (each
window starts from -- or, for BnB, is seeded with -- the previous window's estimate) is
inherently sequential and runs in this process. Either way every window gives one
:class:`~cm_bnb_ros.io.results.EstimateRecord`, written in window order as soon as it and
every earlier window are done (:class:`~cm_bnb_ros.io.results.ResultsMcapWriter`, and a CSV
if asked), so an interrupted run keeps what it has. A window that cannot be solved is a
record too: status ``skipped`` (fewer than ``--min-events`` events) or ``error`` (the
solver failed), with omega NaN; the reasons are in the summary.

Every input problem is an :class:`~cm_bnb_ros.errors.InputError` /
:class:`~cm_bnb_ros.errors.ConfigError` raised *before* anything is written; the command
line turns them into one line on stderr and exit status 2.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from cm_bnb_ros.pipeline import solving
from cm_bnb_ros.errors import BagError, ConfigError, InputError
from cm_bnb_ros.pipeline.solving import METHODS, CameraParams, SolveSettings, WindowJob, available_cores

__all__ = [
    "METHODS", "START_MODES", "STATUS_SKIPPED", "STATUS_ERROR", "SolveSettings",
    "CameraParams", "WindowJob", "LoadedInput", "Progress", "EstimateOutput",
    "EstimateInterrupted", "available_cores", "load_input", "resolve_camera", "camera_from_info",
    "settings_from_args",
    "solve_window", "make_jobs", "run_estimate", "format_summary",
]

#: Values of ``--start``.
START_MODES = ("zero", "previous")
STATUS_SKIPPED = "skipped"
STATUS_ERROR = "error"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
DEFAULT_FRAME = "camera"
#: Windows queued per worker beyond the one it is solving.
_QUEUE_PER_WORKER = 2
_MAX_PROBLEMS_SHOWN = 5


# =============================================================================== solving
def _record(job: WindowJob, method: str, status: str, *, omega=(math.nan,) * 3,
            contrast: float = math.nan, upper_bound: float = math.nan, gap: float = math.nan,
            iterations: int = 0, bound_evaluations: int = 0, n_events: int | None = None,
            seconds: float = 0.0):
    from cm_bnb_ros.io.results import EstimateRecord

    return EstimateRecord(
        index=job.index, start_ns=job.start_ns, end_ns=job.end_ns, stamp_ns=job.stamp_ns,
        frame_id=job.frame_id, omega=np.asarray(omega, np.float64), contrast=float(contrast),
        upper_bound=float(upper_bound), gap=float(gap), status=status,
        iterations=int(iterations), bound_evaluations=int(bound_evaluations),
        n_events=int(len(job.t) if n_events is None else n_events),
        n_total=max(int(job.n_total), int(len(job.t))), seconds=float(seconds), method=method)


def solve_window(settings: SolveSettings, camera: Any, job: WindowJob, init=None):
    """Solve one window; never raises for a window that cannot be solved.

    Args:
        settings: :class:`SolveSettings`.
        camera: the :class:`~cm_bnb_ros.core.camera.CameraModel`.
        job: the window.
        init: (3,) rad/s: the local methods' start, BnB's initial incumbent; None: zero.
    Returns:
        ``(record, reason)``: the :class:`~cm_bnb_ros.io.results.EstimateRecord` and ``""``,
        or a record with status ``skipped`` / ``error`` (omega NaN) and why.
    """
    n = int(len(job.t))
    if n < settings.min_events:
        return (_record(job, settings.method, STATUS_SKIPPED),
                f"{n} event(s), fewer than --min-events {settings.min_events}")
    t0 = time.perf_counter()
    try:
        res, contrast, _image = solving.solve_window(settings, camera, job, init)
    except Exception as e:  # noqa: BLE001 - a failed window is a record, not a failed run
        return (_record(job, settings.method, STATUS_ERROR, seconds=time.perf_counter() - t0),
                " ".join(f"{type(e).__name__}: {e}".split()))
    return (_record(job, settings.method, str(res.status), omega=res.omega, contrast=contrast,
                    upper_bound=res.upper_bound, gap=res.gap, iterations=res.iterations,
                    bound_evaluations=res.bound_evaluations, n_events=res.n_events,
                    seconds=res.seconds), "")


# Worker-process state, set by _worker_init.
_WORKER: dict[str, Any] = {}


def _worker_init(settings: SolveSettings, camera: CameraParams) -> None:
    """ProcessPoolExecutor initializer: Ctrl-C is the parent's business, numba runs one
    thread, the camera model is built once and the kernels are warmed up."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from cm_bnb_ros._numba import set_num_threads

    set_num_threads(1)
    _WORKER["settings"] = settings
    _WORKER["camera"] = camera.model()
    try:
        solving.warm_up(settings)
    except Exception:  # noqa: BLE001,S110 - only a speed-up; a real failure shows per window
        pass


def _worker_solve(job: WindowJob):
    return solve_window(_WORKER["settings"], _WORKER["camera"], job, None)


# ================================================================================ inputs
@dataclass
class LoadedInput:
    """Events and calibration of one input (see :func:`load_input`).

    Attributes:
        path: the input as given; kind: ``"bag"`` or ``"ecd"`` (events.txt).
        events: :class:`~cm_bnb_ros.io.events.Events` (t int64 ns).
        camera: the :class:`~cm_bnb_ros.core.camera.CameraModel`; camera_source: where it
            came from (for the summary).
        frame_id: the camera frame (from the event messages, else ``"camera"``).
        read_report: the bag's :class:`~cm_bnb_ros.io.bags.ReadReport` (None for text).
        events_file: the events file read (text inputs).
        notes: remarks for the summary.
    """

    path: Path
    kind: str
    events: Any
    camera: Any
    camera_source: str
    frame_id: str = DEFAULT_FRAME
    read_report: Any = None
    events_file: Path | None = None
    notes: list[str] = field(default_factory=list)


def _input_kind(p: Path) -> tuple[str, Path | None]:
    """``("bag", None)`` or ``("ecd", events.txt path)``."""
    if not p.exists():
        raise InputError(f"no such input: {p}; pass a bag (.bag, .mcap, .db3, rosbag2 folder), "
                         "an Event Camera Dataset folder or an events.txt")
    if p.is_dir():
        if (p / "metadata.yaml").is_file() or any(
                c.suffix in (".mcap", ".db3") for c in p.iterdir() if c.is_file()):
            return "bag", None
        if (p / "events.txt").is_file():
            return "ecd", p / "events.txt"
        raise InputError(f"{p} is a folder with neither a rosbag2 recording (metadata.yaml, "
                         "*.mcap, *.db3) nor an events.txt; pass a bag or a dataset folder")
    if p.suffix.lower() == ".txt":
        return "ecd", p
    return "bag", None


def camera_from_info(msg: Any, where: str = "CameraInfo") -> Any:
    """The :class:`~cm_bnb_ros.core.camera.CameraModel` of a ``sensor_msgs/CameraInfo``
    (ROS 2 ``k``/``d`` or ROS 1 ``K``/``D`` fields; plumb_bob or no distortion).

    Raises:
        ConfigError: an unsupported distortion model, or a bad K / size.
    """
    from cm_bnb_ros.core.camera import CameraModel

    k = getattr(msg, "k", None)
    if k is None:
        k = getattr(msg, "K", None)
    d = getattr(msg, "d", None)
    if d is None:
        d = getattr(msg, "D", [])
    k = [float(v) for v in (k if k is not None else [])]
    d = [float(v) for v in d]
    model = str(getattr(msg, "distortion_model", "")).strip().lower()
    if len(k) != 9:
        raise ConfigError(f"{where}: K has {len(k)} values, not 9; the camera is not calibrated")
    if model not in ("", "plumb_bob", "rational_polynomial"):
        raise ConfigError(f"{where}: distortion_model {model!r} is not supported (plumb_bob "
                          "only); give the calibration with --fx ... --dist or --calib")
    if len(d) > 5 and any(v != 0.0 for v in d[5:]):
        raise ConfigError(f"{where}: {len(d)} distortion coefficients with non-zero rational "
                          "terms; only plumb_bob (k1, k2, p1, p2, k3) is supported")
    d = (d + [0.0] * 5)[:5]
    try:
        return CameraModel(k[0], k[4], k[2], k[5], int(msg.width), int(msg.height), tuple(d))
    except InputError as e:
        raise ConfigError(f"{where}: {e}") from None


def _bag_camera(bag: Any, topic: str | None) -> tuple[Any, str]:
    if topic is None:
        cands = [t for t in bag.topics.values() if t.msgtype == CAMERA_INFO_TYPE]
        if len(cands) != 1:
            what = "no CameraInfo topic" if not cands else \
                f"{len(cands)} CameraInfo topics ({', '.join(t.name for t in cands)})"
            raise ConfigError(f"no calibration: {bag.path} has {what}; pass --camera-info-topic, "
                              "--calib calib.txt or --fx --fy --cx --cy --width --height [--dist]")
        info = cands[0]
    else:
        info = bag.resolve_topic(topic)
        if info.msgtype != CAMERA_INFO_TYPE:
            raise ConfigError(f"--camera-info-topic {info.name} has type {info.msgtype}, not "
                              f"{CAMERA_INFO_TYPE}; topics: {bag.topic_list()}")
    for m in bag.messages([info.name]):
        return camera_from_info(m.message, f"{bag.path} {info.name}"), f"{info.name} (CameraInfo)"
    raise ConfigError(f"no calibration: the CameraInfo topic {info.name} of {bag.path} has no "
                      "messages; pass --calib or --fx ... instead")


def _explicit_camera(args: Any) -> Any | None:
    from cm_bnb_ros.core.camera import CameraModel
    from cm_bnb_ros.tools.solve import parse_floats

    names = ("fx", "fy", "cx", "cy", "width", "height")
    given = {n: getattr(args, n, None) for n in names}
    if all(v is None for v in given.values()):
        if getattr(args, "dist", None) is not None:
            raise ConfigError("--dist needs --fx --fy --cx --cy --width --height too")
        return None
    missing = [f"--{n}" for n, v in given.items() if v is None]
    if missing:
        raise ConfigError(f"an explicit calibration needs --fx --fy --cx --cy --width --height; "
                          f"missing {' '.join(missing)}")
    dist = parse_floats(getattr(args, "dist", None), 5, "--dist", "k1,k2,p1,p2,k3") or (0.0,) * 5
    try:
        return CameraModel(given["fx"], given["fy"], given["cx"], given["cy"], given["width"],
                           given["height"], dist=dist)
    except InputError as e:
        raise ConfigError(f"bad calibration options: {e}") from None


def resolve_camera(args: Any, kind: str, events_file: Path | None, bag: Any = None
                   ) -> tuple[Any, str]:
    """The camera from the options (explicit values, --calib, --camera-info-topic) or the
    input's own calibration; ``(model, description of the source)``."""
    from cm_bnb_ros.io.ecd import read_calib_txt

    explicit = _explicit_camera(args)
    calib = getattr(args, "calib", None)
    info_topic = getattr(args, "camera_info_topic", None)
    chosen = [n for n, v in (("--fx ...", explicit), ("--calib", calib),
                             ("--camera-info-topic", info_topic)) if v is not None]
    if len(chosen) > 1:
        raise ConfigError(f"give one calibration: {' and '.join(chosen)} were both given")
    if explicit is not None:
        return explicit, "options"
    if calib is not None:
        return read_calib_txt(calib), str(calib)
    if kind == "ecd":
        if info_topic is not None:
            raise ConfigError("--camera-info-topic is for bags; this input is an events.txt: "
                              "pass --calib or --fx ...")
        beside = events_file.parent / "calib.txt"
        if not beside.is_file():
            raise ConfigError(f"no calibration: {beside} does not exist; pass --calib "
                              "calib.txt or --fx --fy --cx --cy --width --height [--dist]")
        return read_calib_txt(beside), str(beside)
    return _bag_camera(bag, info_topic)


def _first_frame_id(bag: Any, topic: str) -> str:
    """header.frame_id of the first message on ``topic`` ("" if it has none)."""
    try:
        for m in bag.messages([topic]):
            return str(getattr(getattr(m.message, "header", None), "frame_id", "") or "")
    except BagError:
        return ""
    return ""


def load_input(args: Any) -> LoadedInput:
    """Read the events and the calibration named by ``args`` (``input``, ``events_topic``,
    camera options); check that every event lies on the camera's image.

    Raises:
        InputError / BagError: missing, corrupt or empty input, missing topic.
        ConfigError: missing or contradictory calibration.
    """
    from cm_bnb_ros.io.bags import open_bag, read_events
    from cm_bnb_ros.io.ecd import read_events_txt

    p = Path(args.input).expanduser()
    kind, events_file = _input_kind(p)
    notes: list[str] = []
    if kind == "ecd":
        if getattr(args, "events_topic", None):
            raise ConfigError("--events-topic is for bags; this input is an events.txt")
        camera, source = resolve_camera(args, kind, events_file)
        events = read_events_txt(events_file)
        report = None
        frame = getattr(args, "frame_id", None) or DEFAULT_FRAME
    else:
        with open_bag(p) as bag:
            # check the topic and the calibration before decoding every packet
            topic = getattr(args, "events_topic", None)
            if topic is not None:
                bag.resolve_topic(topic)
            camera, source = resolve_camera(args, kind, None, bag)
            events, report = read_events(p, topic)
            frame = getattr(args, "frame_id", None) or _first_frame_id(bag, report.topic) \
                or DEFAULT_FRAME
        if report.width and (report.width, report.height) != (camera.width, camera.height):
            notes.append(f"the event messages say the sensor is {report.width}x{report.height}; "
                         f"the calibration is {camera.width}x{camera.height}")
    if len(events) == 0:
        where = f"topic {report.topic} of {p}" if report is not None else str(events_file)
        extra = f" ({report.summary()})" if report is not None and report.n_messages else ""
        raise InputError(f"no events in {where}{extra}; nothing to estimate")
    xmax, ymax = int(events.x.max()), int(events.y.max())
    if xmax > camera.width - 1 or ymax > camera.height - 1:
        bad = int(np.count_nonzero((events.x > camera.width - 1) | (events.y > camera.height - 1)))
        said = (f" (the event messages say {report.width}x{report.height})"
                if report is not None and report.width else "")
        raise ConfigError(f"{bad} event(s) lie outside the {camera.width}x{camera.height} image of "
                          f"the calibration ({source}): x up to {xmax}, y up to {ymax}; the "
                          f"calibration does not match the sensor{said}")
    return LoadedInput(path=p, kind=kind, events=events, camera=camera, camera_source=source,
                       frame_id=frame, read_report=report, events_file=events_file, notes=notes)


# ================================================================================ windows
def make_jobs(windows: Iterable[Any]) -> Iterator[WindowJob]:
    """A :class:`WindowJob` per :class:`~cm_bnb_ros.pipeline.windows.Window` (partial windows end
    at their latest event + 1 ns)."""
    for w in windows:
        ev = w.events
        end = int(w.end_ns)
        if "partial" in w.flags and len(ev):
            end = min(end, int(ev.t.max()) + 1)
        yield WindowJob(index=int(w.index), start_ns=int(w.start_ns), end_ns=end,
                        frame_id=str(w.frame_id), n_total=int(w.n_total),
                        t=np.ascontiguousarray(w.t_rel_s()), x=np.ascontiguousarray(ev.x),
                        y=np.ascontiguousarray(ev.y))


# =============================================================================== progress
class Progress:
    """A one-line text progress bar on ``stream`` (redrawn with ``\\r``), shown only when
    the stream is a terminal (or ``enabled=True``) and not ``quiet``."""

    def __init__(self, total: int, *, stream: TextIO | None = None, enabled: bool | None = None,
                 quiet: bool = False, label: str = "windows", width: int = 30,
                 min_interval_s: float = 0.1) -> None:
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            try:
                enabled = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                enabled = False
        self.enabled = bool(enabled) and not quiet
        self.total = max(int(total), 0)
        self.label = label
        self.width = width
        self.min_interval_s = min_interval_s
        self.done = 0
        self._t0 = time.monotonic()
        self._last = -math.inf
        self._shown = False

    def line(self, extra: str = "") -> str:
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        el = time.monotonic() - self._t0
        s = (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {self.label} "
             f"{el:6.1f} s")
        if 0 < self.done < self.total:
            s += f", ~{el / self.done * (self.total - self.done):.0f} s left"
        return s + (f"  {extra}" if extra else "")

    def update(self, done: int, extra: str = "", *, force: bool = False) -> None:
        self.done = int(done)
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.min_interval_s and self.done < self.total:
            return
        self._last = now
        self.stream.write("\r" + self.line(extra) + "\x1b[K")
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self.enabled and self._shown:
            self.update(self.done, force=True)
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


# ================================================================================= output
class EstimateOutput:
    """The results bag (and CSV) of a run, written record by record.

    ``OUT.mcap`` becomes one MCAP file: the rosbag2 folder ``OUT.mcap.partial`` is written
    while the run goes and its MCAP file moved to ``OUT.mcap`` when it is closed
    (normally or after Ctrl-C); a run killed outright leaves ``OUT.mcap.partial``
    (readable with ``read_results_mcap(..., allow_partial=True)`` / ``cm-bnb evaluate
    --allow-partial``). Any other OUT is the rosbag2 folder itself.
    """

    def __init__(self, out: str | Path, csv: str | Path | None = None, *,
                 overwrite: bool = False) -> None:
        self.out = Path(out).expanduser()
        self.csv = None if csv is None else Path(csv).expanduser()
        self.single = self.out.suffix == ".mcap"
        self.bag_dir = self.out.with_name(self.out.name + ".partial") if self.single else self.out
        self.count = 0
        self._writer = None
        self._csv = None
        self.check(overwrite)

    @staticmethod
    def _remove(p: Path, what: str) -> None:
        if p.is_dir():
            files = [c for c in p.rglob("*") if c.is_file()]
            if any(c.suffix not in (".mcap", ".yaml") for c in files):
                raise ConfigError(f"{p} exists and is not a results bag (it holds other files); "
                                  f"not overwriting it: choose another {what}")
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()

    def check(self, overwrite: bool) -> None:
        """Refuse (ConfigError) existing outputs unless ``overwrite``; check the folders."""
        paths = [(self.out, "--out")] + ([(self.bag_dir, "--out")] if self.single else []) \
            + ([(self.csv, "--csv")] if self.csv is not None else [])
        if self.csv is not None and self.csv.resolve() == self.out.resolve():
            raise ConfigError("--csv and --out must be different files")
        for p, what in paths:
            if not p.parent.is_dir():
                raise ConfigError(f"cannot write {p}: the folder {p.parent} does not exist")
            if p.exists() or p.is_symlink():
                if not overwrite:
                    raise ConfigError(f"{p} already exists; pass --overwrite to replace it or "
                                      f"choose another {what}")
        self._overwrite = overwrite

    def open(self) -> None:
        from cm_bnb_ros.io.results import ResultsCsvWriter, ResultsMcapWriter

        if self._overwrite:
            self._remove(self.out, "--out")
            if self.single:
                self._remove(self.bag_dir, "--out")
            if self.csv is not None:
                self._remove(self.csv, "--csv")
        self._writer = ResultsMcapWriter(self.bag_dir, flush_every=1)
        if self.csv is not None:
            try:
                self._csv = ResultsCsvWriter(self.csv)
            except BaseException:
                self._writer._abort()
                shutil.rmtree(self.bag_dir, ignore_errors=True)
                raise

    def append(self, record: Any) -> None:
        self._writer.append(record)
        if self._csv is not None:
            self._csv.append(record)
        self.count += 1

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
        if self._writer is None:
            return
        w, self._writer = self._writer, None
        w.close()
        if self.single:
            inner = self.bag_dir / f"{self.bag_dir.name}.mcap"
            try:
                os.replace(inner, self.out)
                shutil.rmtree(self.bag_dir)
            except OSError as e:
                raise BagError(f"cannot move the results {inner} to {self.out}: "
                               f"{e.strerror or e}") from None


# ==================================================================================== run
def _opt(args: Any, name: str, default: Any = None) -> Any:
    v = getattr(args, name, default)
    return default if v is None else v


def settings_from_args(args: Any) -> SolveSettings:
    """:class:`SolveSettings` from the options (ConfigError on bad values, named as the
    options are)."""
    values = dict(method=_opt(args, "method", "bnb"), r_max=getattr(args, "rmax", None),
                  tol=float(_opt(args, "tol", 1e-3)), rel_tol=float(_opt(args, "rel_tol", 0.0)),
                  time_limit_s=float(_opt(args, "time_limit", math.inf)),
                  t_ref=_opt(args, "t_ref", "start"), min_events=_opt(args, "min_events", 10),
                  max_iterations=_opt(args, "max_iterations", 1_000_000))
    solving.check_settings(solving.OPTION_NAMES, **values)
    return SolveSettings(**values, multistart=not bool(getattr(args, "no_multistart", False)))


def _check_window_options(args: Any) -> tuple[float, int | None, int]:
    window = _opt(args, "window", 0.01)
    if not (isinstance(window, (int, float)) and math.isfinite(window) and window > 0):
        raise ConfigError(f"--window must be a positive number of seconds; got {window!r}")
    max_events = getattr(args, "max_events", None)
    if max_events is not None and (isinstance(max_events, bool) or int(max_events) != max_events
                                   or max_events < 1):
        raise ConfigError(f"--max-events must be an integer >= 1; got {max_events!r}")
    seed = _opt(args, "seed", 0)
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0; got {seed!r}")
    return float(window), (None if max_events is None else int(max_events)), int(seed)


def _note(quiet: bool, text: str) -> None:
    if not quiet:
        print(f"cm-bnb estimate: {text}", file=sys.stderr)


def run_estimate(args: Any) -> dict:
    """Run ``cm-bnb estimate`` (see the module docstring); returns the JSON-ready summary.

    ``args`` attributes: ``input``, ``events_topic``, camera options (``fx`` ... ``dist``,
    ``calib``, ``camera_info_topic``), ``method``, ``window``, ``max_events``, ``seed``,
    ``rmax``, ``tol``, ``rel_tol``, ``time_limit``, ``t_ref``, ``start``, ``min_events``,
    ``workers``, ``out``, ``csv``, ``overwrite``, ``quiet``, ``frame_id``.

    Raises:
        ConfigError, InputError, BagError: bad options or input (nothing is written).
        KeyboardInterrupt: after closing the outputs (they hold every finished window).
    """
    from cm_bnb_ros.pipeline.windows import cut_windows

    t_wall = time.perf_counter()
    quiet = bool(getattr(args, "quiet", False))
    settings = settings_from_args(args)
    start = _opt(args, "start", None) or ("zero" if settings.is_bnb else "previous")
    if start not in START_MODES:
        raise ConfigError(f"--start must be one of {', '.join(START_MODES)}; got {start!r}")
    window_s, max_events, seed = _check_window_options(args)
    workers_req = getattr(args, "workers", None)
    if workers_req is not None and (isinstance(workers_req, bool) or int(workers_req) != workers_req
                                    or workers_req < 1):
        raise ConfigError(f"--workers must be an integer >= 1; got {workers_req!r}")
    output = EstimateOutput(args.out, getattr(args, "csv", None),
                            overwrite=bool(getattr(args, "overwrite", False)))

    inp = load_input(args)
    windows, wreport = cut_windows(inp.events, window_s, frame_id=inp.frame_id,
                                   max_events=max_events, seed=seed)
    n_win = len(windows)
    if n_win == 0:  # pragma: no cover - load_input refuses an input without events
        raise InputError(f"{inp.path}: no windows (no events)")

    cores = available_cores()
    workers = min(cores, n_win) if workers_req is None else int(workers_req)
    if workers > cores:
        _note(quiet, f"--workers {workers} is more than the {cores} available core(s): using {cores}")
        workers = cores
    workers = max(1, min(workers, n_win))
    if start == "previous" and workers > 1:
        if workers_req is not None:
            _note(quiet, f"--start previous solves the windows in order, one at a time (each "
                         f"starts from the previous estimate): --workers {workers_req} is not "
                         "used; pass --start zero to solve windows in parallel")
        workers = 1

    for n in inp.notes:
        _note(quiet, n)
    output.open()
    progress = Progress(n_win, quiet=quiet)
    problems: list[dict] = []
    statuses: dict[str, int] = {}
    solver_s = 0.0
    interrupted = False

    def emit(rec: Any, reason: str) -> None:
        nonlocal solver_s
        output.append(rec)
        statuses[rec.status] = statuses.get(rec.status, 0) + 1
        solver_s += rec.seconds
        if reason:
            problems.append({"index": rec.index, "status": rec.status, "reason": reason})
        progress.update(output.count)

    jobs = make_jobs(windows)
    try:
        try:
            if workers == 1:
                _run_sequential(settings, inp.camera, jobs, start == "previous", emit)
            else:
                _run_parallel(settings, CameraParams.of(inp.camera), jobs, workers, emit)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            progress.close()
            output.close()
    except KeyboardInterrupt:  # a second Ctrl-C while closing
        interrupted = True
    summary = {
        "input": str(inp.path), "kind": inp.kind,
        "events_file": None if inp.events_file is None else str(inp.events_file),
        "camera": {"source": inp.camera_source, "fx": inp.camera.fx, "fy": inp.camera.fy,
                   "cx": inp.camera.cx, "cy": inp.camera.cy, "width": inp.camera.width,
                   "height": inp.camera.height, "dist": list(inp.camera.dist)},
        "frame_id": inp.frame_id, "method": settings.method, "start": start,
        "r_max": settings.r_max, "tol": settings.tol, "rel_tol": settings.rel_tol,
        "time_limit": settings.time_limit_s if math.isfinite(settings.time_limit_s) else None,
        "max_iterations": settings.max_iterations, "multistart": settings.multistart,
        "t_ref": settings.t_ref, "window": window_s, "max_events": max_events,
        "workers": workers, "out": str(output.out), "csv": None if output.csv is None else str(output.csv),
        "windows": n_win, "written": output.count,
        "solved": sum(v for k, v in statuses.items() if k not in (STATUS_SKIPPED, STATUS_ERROR)),
        "skipped": statuses.get(STATUS_SKIPPED, 0), "errors": statuses.get(STATUS_ERROR, 0),
        "statuses": dict(sorted(statuses.items())), "problems": problems,
        "solver_seconds": solver_s, "seconds": time.perf_counter() - t_wall,
        "interrupted": interrupted,
        "window_report": {k: getattr(wreport, k) for k in (
            "events_in", "events_windowed", "events_used", "windows", "capped", "partial",
            "empty_skipped", "late_dropped", "time_resets", "forward_gaps", "notes",
            "notes_left_out")} | {"summary": wreport.summary()},
        "read_report": None if inp.read_report is None else _read_report_dict(inp.read_report),
        "notes": inp.notes,
    }
    if interrupted:
        summary["partial_output_note"] = (f"interrupted: {output.out} holds the {output.count} "
                                          f"window(s) finished before the interruption")
        raise EstimateInterrupted(summary)
    return summary


class EstimateInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run; ``summary`` describes what was written."""

    def __init__(self, summary: dict) -> None:
        super().__init__("interrupted")
        self.summary = summary


def _read_report_dict(rep: Any) -> dict:
    return {"topic": rep.topic, "msgtype": rep.msgtype, "n_messages": rep.n_messages,
            "n_events": rep.n_events, "n_dropped": rep.n_dropped, "n_lost": rep.n_lost,
            "n_bad": rep.n_bad, "bad_packets": [f"seq {e.seq}: {e.reason}" for e in
                                               rep.bad_packets[:_MAX_PROBLEMS_SHOWN]],
            "encodings": list(rep.encodings), "width": rep.width, "height": rep.height,
            "summary": rep.summary()}


def _run_sequential(settings: SolveSettings, camera: Any, jobs: Iterable[WindowJob],
                    chain: bool, emit) -> None:
    """Solve in this process, in window order; ``chain``: start each window from the
    previous solved estimate."""
    prev = None
    for job in jobs:
        rec, reason = solve_window(settings, camera, job, prev if chain else None)
        emit(rec, reason)
        if chain and np.all(np.isfinite(rec.omega)):
            prev = np.array(rec.omega, np.float64)


def _run_parallel(settings: SolveSettings, camera: CameraParams, jobs: Iterable[WindowJob],
                  workers: int, emit) -> None:
    """Solve in ``workers`` spawned processes; emit the records in window order."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_worker_init, initargs=(settings, camera))
    it = iter(jobs)
    order: list[WindowJob] = []      # submitted jobs, in window order
    done: dict[int, tuple] = {}      # position -> (record, reason)
    pending: dict = {}               # future -> position
    next_out = 0
    broken = ""
    limit = workers * (1 + _QUEUE_PER_WORKER)
    try:
        while True:
            while not broken and len(pending) < limit:
                job = next(it, None)
                if job is None:
                    break
                order.append(job)
                try:
                    pending[ex.submit(_worker_solve, job)] = len(order) - 1
                except (BrokenProcessPool, RuntimeError) as e:
                    broken = f"the worker pool stopped ({type(e).__name__}: {e})"
                    done[len(order) - 1] = (_record(job, settings.method, STATUS_ERROR), broken)
            if broken:  # every window not yet submitted fails the same way
                for job in it:
                    order.append(job)
                    done[len(order) - 1] = (_record(job, settings.method, STATUS_ERROR), broken)
            if not pending and next_out >= len(order):
                break
            if pending:
                finished, _ = wait(list(pending), timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    pos = pending.pop(f)
                    try:
                        done[pos] = f.result()
                    except BrokenProcessPool as e:
                        broken = broken or (f"a worker process died ({e}); the windows it and "
                                            "the others were solving are marked as errors")
                        done[pos] = (_record(order[pos], settings.method, STATUS_ERROR), broken)
                    except Exception as e:  # noqa: BLE001 - e.g. an unpicklable result
                        done[pos] = (_record(order[pos], settings.method, STATUS_ERROR),
                                     f"{type(e).__name__}: {e}")
            while next_out in done:
                emit(*done.pop(next_out))
                next_out += 1
    except BaseException:
        # Ctrl-C (or a failure here): stop the workers now, keep what was written.
        for p in list(getattr(ex, "_processes", {}).values()):
            try:
                p.terminate()
            except Exception:  # noqa: BLE001,S110
                pass
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


# ================================================================================ summary
def format_summary(s: dict) -> str:
    """The human-readable end-of-run report of :func:`run_estimate`'s summary."""
    cam = s["camera"]
    lines = [
        f"input      {s['input']} ({'bag' if s['kind'] == 'bag' else 'events.txt'}), camera "
        f"{cam['width']}x{cam['height']} from {cam['source']}, frame {s['frame_id']!r}",
        f"method     {s['method']}, start {s['start']}, t_ref {s['t_ref']}"
        + (f", r_max {s['r_max']:g} rad/s" if s["r_max"] is not None else "")
        + (f", tol {s['tol']:g}, rel_tol {s['rel_tol']:g}" if s["method"].startswith("bnb") else "")
        + (f", time limit {s['time_limit']:g} s" if s["time_limit"] is not None
           and s["method"].startswith("bnb") else "")
        + (f", at most {s['max_iterations']} boxes" if s.get("max_iterations", 1_000_000)
           != 1_000_000 and s["method"].startswith("bnb") else "")
        + f"; {s['workers']} worker{'s' if s['workers'] != 1 else ''}",
        f"windows    {s['written']} of {s['windows']} written: {s['solved']} solved, "
        f"{s['skipped']} skipped, {s['errors']} errors; statuses "
        + (", ".join(f"{k} {v}" for k, v in s["statuses"].items()) or "none"),
        f"time       {s['seconds']:.1f} s wall, {s['solver_seconds']:.1f} s in the solver",
        f"results    {s['out']}" + (f" and {s['csv']}" if s["csv"] else ""),
        f"windowing  {s['window_report']['summary']}",
    ]
    for n in s["window_report"]["notes"][:_MAX_PROBLEMS_SHOWN]:
        lines.append(f"           {n}")
    if s["read_report"] is not None:
        lines.append(f"bag read   {s['read_report']['summary']}")
    for p in s["problems"][:_MAX_PROBLEMS_SHOWN]:
        lines.append(f"window {p['index']:<4} {p['status']}: {p['reason']}")
    if len(s["problems"]) > _MAX_PROBLEMS_SHOWN:
        lines.append(f"           ... and {len(s['problems']) - _MAX_PROBLEMS_SHOWN} more "
                     "windows skipped or failed")
    if s.get("interrupted"):
        lines.append(s.get("partial_output_note", "interrupted"))
    return "\n".join(lines)
