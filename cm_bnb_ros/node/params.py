"""Parameters of the ``rotation_estimator`` node, converted once into a frozen config.

Every parameter is declared with a ``ParameterDescriptor`` (description, and a
``FloatingPointRange`` / ``IntegerRange`` where it has one) and is read-only: the node
reads them once at start-up into a :class:`NodeConfig` and never again. Floating-point
parameters also accept integers (``window_s: 1`` means 1.0).

:data:`PARAMETERS` is the table of names, defaults, ranges and descriptions (ROS-free);
:func:`config_from_values` validates a plain mapping (ROS-free, used by the tests);
:func:`declare_and_load` declares them on an rclpy node and returns the config. Every
problem raises :class:`~cm_bnb_ros.errors.ConfigError` with a one-line message naming the
parameter; the node logs it and exits with status 2.

Types and ranges are checked here; the solver's and the pool's checks are those of
:class:`~cm_bnb_ros.pipeline.solving.SolveSettings` and
:class:`~cm_bnb_ros.pipeline.pool.PoolConfig`, which the config holds, their errors
renamed into parameter names by :data:`SETTING_PARAMETERS`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.pipeline.pool import PoolConfig
from cm_bnb_ros.pipeline.settings import (PARAMETER_NAMES, POOL_SETTINGS, SOLVER_SETTINGS,
                                          WINDOW_SETTINGS, Setting)
from cm_bnb_ros.pipeline.solving import SolveSettings

__all__ = ["INPUT_TYPES", "EXECUTORS", "GLOBAL_METHODS", "ParamSpec", "PARAMETERS",
           "SETTING_PARAMETERS", "NodeConfig", "config_from_values", "declare_and_load",
           "NODE_NAME", "nearest_parameter", "ros_arg_sources", "check_parameter_sources",
           "CATCH_UP_SHARE", "WAIT_SHARE"]

NODE_NAME = "rotation_estimator"
INPUT_TYPES = ("event_packet", "dvs")
#: Values of the ``executor`` parameter: rclpy's executor that runs the node's callbacks.
EXECUTORS = ("events", "single_threaded")

#: The node's parameter of each SolveSettings / PoolConfig field (``ConfigError.key``),
#: from the settings table: their checks' errors are renamed with it
#: (``ConfigError.renamed``, as ``parameter 'name'``). ``min_events``, ``warm_start``,
#: ``cores``, ``local_time_limit``, ``covariance``, ``local_incumbent`` and ``catch_up_s``
#: have no parameter (the node solves every window, each seeded with the latest estimate,
#: on the cores it may run on; its gd/rw stop at time_limit_s, with the covariance unless
#: the window's solve starts later than :data:`CATCH_UP_SHARE` of ``deadline_s`` after it
#: was complete; its global search is seeded by that solve). ``max_wait_s`` has none either:
#: a window that waited :data:`WAIT_SHARE` of ``deadline_s`` for a worker is dropped.
SETTING_PARAMETERS: Mapping[str, str] = PARAMETER_NAMES
#: A window whose first solve starts later than this share of ``deadline_s`` after it was
#: complete is solved without the covariance (``SolveSettings.catch_up_s``): one 10 ms
#: window late at the shipped 0.1 s. A worker that fell behind by a window sheds ~25 % of
#: its solve per window until it has caught up (a 4x replay: a window every 2.5 ms).
CATCH_UP_SHARE = 0.1
#: A window that has waited this share of ``deadline_s`` for a worker is dropped
#: (``PoolConfig.max_wait_s``): its solve and release would come after its deadline.
WAIT_SHARE = 0.8
#: Values of the ``global_method`` parameter (``"none"``: no global search).
GLOBAL_METHODS = ("bnb-continuous", "bnb", "none")
#: SolveSettings.min_events of the node: every window the cutter emits (it never emits an
#: empty one) is solved.
_MIN_EVENTS = 1


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (its type is the parameter's), description, range.

    ``lo``/``hi`` bound numbers (inclusive); ``choices`` the allowed strings.
    """

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "int"
        if isinstance(d, float):
            return "double"
        if isinstance(d, str):
            return "string"
        return "double_array"


_BIG = 1e9


def _from_table(rows: tuple[Setting, ...]) -> tuple[ParamSpec, ...]:
    """The node parameters of the settings table's ``rows`` that have one: name, default,
    description and range as the table (:mod:`cm_bnb_ros.pipeline.settings`) writes them."""
    return tuple(ParamSpec(r.param, r.default, r.describe_unit(), lo=r.lo, hi=r.hi,
                           choices=tuple(r.choices) if r.kind is str else ())
                 for r in rows if r.param)


PARAMETERS: tuple[ParamSpec, ...] = (
    # input
    ParamSpec("input_type", "event_packet",
              "message type of events_topic: 'event_packet' (event_camera_msgs/EventPacket: "
              "evt3, libcaer_cmp, libcaer, mono) or 'dvs' (dvs_msgs/EventArray)",
              choices=INPUT_TYPES),
    ParamSpec("events_topic", "/event_camera/events",
              "topic of the event packets (subscribed BEST_EFFORT, KeepLast(1000))"),
    ParamSpec("camera_info_topic", "",
              "sensor_msgs/CameraInfo topic giving the calibration; empty: use the parameters "
              "fx, fy, cx, cy, width, height, distortion"),
    ParamSpec("camera_info_timeout_s", 10.0,
              "seconds to wait for the first CameraInfo before giving up (exit status 1)",
              lo=0.1, hi=3600.0),
    # intrinsics (used when camera_info_topic is empty)
    ParamSpec("fx", 0.0, "focal length x, pixels (> 0; used when camera_info_topic is empty)",
              lo=0.0, hi=_BIG),
    ParamSpec("fy", 0.0, "focal length y, pixels (> 0; used when camera_info_topic is empty)",
              lo=0.0, hi=_BIG),
    ParamSpec("cx", 0.0, "principal point x, pixels", lo=-_BIG, hi=_BIG),
    ParamSpec("cy", 0.0, "principal point y, pixels", lo=-_BIG, hi=_BIG),
    ParamSpec("width", 0, "sensor width, pixels (> 0; used when camera_info_topic is empty)",
              lo=0, hi=65535),
    ParamSpec("height", 0, "sensor height, pixels (> 0; used when camera_info_topic is empty)",
              lo=0, hi=65535),
    ParamSpec("distortion", [0.0, 0.0, 0.0, 0.0, 0.0],
              "plumb_bob distortion k1, k2, p1, p2, k3 of the raw pixels (5 numbers, or empty "
              "for none)"),
    # windows
    *_from_table(WINDOW_SETTINGS),
    # solver (the first solve of every window; the global search's too, with its own
    # method and time limit)
    *_from_table(SOLVER_SETTINGS),
    # pool
    *_from_table(POOL_SETTINGS),
    # global search and deadlines
    ParamSpec("global_method", "none",
              "the global search run after the first solve of a window, as far as the pool "
              "has capacity (a global_workers process is idle and no first solve waits), "
              "seeded with the first estimate: 'bnb-continuous' (anytime CMBnB1: the best "
              "estimate and a certified gap), 'bnb' (CMBnB2) or 'none'", choices=GLOBAL_METHODS),
    ParamSpec("global_time_limit_s", 0.03,
              "time limit of one global search, seconds (it stops with the best estimate and "
              "its certified gap)", lo=1e-3, hi=3600.0),
    ParamSpec("deadline_s", 0.1,
              "a window's estimate is published as soon as its work is done, or at the latest "
              "this many seconds after its last event arrived (node clock) with the best "
              "estimate available then; 0: no deadline (wait for all the work)",
              lo=0.0, hi=3600.0),
    # output
    ParamSpec("frame_id", "", "frame_id of the estimates; empty: the events' frame_id"),
    ParamSpec("twist_topic", "~/angular_velocity",
              "output: geometry_msgs/TwistStamped, angular velocity in rad/s in the camera "
              "optical frame, stamped at the window centre in the events' clock"),
    ParamSpec("covariance_topic", "~/angular_velocity_cov",
              "output: geometry_msgs/TwistWithCovarianceStamped, the estimate with the "
              "covariance of omega from the curvature of the contrast (linear part not "
              "estimated: variances -1); empty: not published, nor computed (saves ~0.9 ms "
              "per window)"),
    ParamSpec("certificate_topic", "~/certificate",
              "output: diagnostic_msgs/DiagnosticStatus per window, its certificate (status, "
              "gap, relative gap, certified, the first and the global estimate) in the results "
              "report format of cm-bnb estimate; empty: not published"),
    ParamSpec("image_topic", "~/image", "output: the event images (when publish_image)"),
    ParamSpec("diagnostics_topic", "/diagnostics", "output: diagnostic_msgs/DiagnosticArray"),
    ParamSpec("diagnostics_period_s", 1.0, "seconds between diagnostics messages",
              lo=0.01, hi=3600.0),
    ParamSpec("scheduler_address", "",
              "a Dask scheduler (e.g. tcp://10.0.0.5:8786) to solve the first solves on its "
              "cluster instead of the embedded pool (with their covariances); the global "
              "search then stays off; empty: the embedded spawn pool"),
    ParamSpec("executor", "events",
              "rclpy executor of the node's callbacks: 'events' (rclpy.experimental."
              "EventsExecutor: the middleware's events dispatched in C++, ~0.07 ms of the main "
              "thread per packet here against ~0.35 ms; where the rclpy lacks it, the node "
              "warns and uses single_threaded) or 'single_threaded' (rclpy's "
              "SingleThreadedExecutor)", choices=EXECUTORS),
    ParamSpec("strict_parameters", True,
              "a key of this node's own section of a params file (or a -p override) that is "
              "not one of its parameters stops the node (exit status 2, naming the nearest "
              "parameter), as does a params file without a section for this node; false: "
              "both are warnings. Keys of wildcard sections (/**) are always warnings"),
    ParamSpec("shutdown_timeout_s", 1.0,
              "on SIGINT/SIGTERM (packets are no longer taken): seconds to finish the windows "
              "in flight and their global searches before they are reported", lo=0.0, hi=3600.0),
)
_BY_NAME = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class NodeConfig:
    """The node's validated configuration (see :data:`PARAMETERS` for the meanings).

    ``solver`` holds the solver parameters (``method``, ``r_max``, ``tol``, ``rel_tol``,
    ``time_limit_s``, ``max_iterations``, ``multistart``, ``t_ref``, ``max_evaluations``;
    ``publish_image`` is its ``make_image``; gd/rw are bounded by ``time_limit_s``; the
    covariance is computed when ``covariance_topic`` is set), ``pool`` the pool's
    (``pool_size``, ``numba_threads``, ``max_in_flight``, ``drop_policy``,
    ``global_workers``), ``global_search`` the global
    search's settings (``global_method``, ``global_time_limit_s``, the rest as ``solver``;
    None: no global search: ``global_method`` none, no ``global_workers`` (0, or -1 with no
    core left for one), or a Dask ``scheduler_address``).
    """

    input_type: str
    events_topic: str
    camera_info_topic: str
    camera_info_timeout_s: float
    camera: CameraModel | None  # None: from camera_info_topic
    window_s: float
    max_events: int  # 0: no cap
    seed: int
    solver: SolveSettings
    pool: PoolConfig
    frame_id: str
    twist_topic: str
    image_topic: str
    diagnostics_topic: str
    diagnostics_period_s: float
    shutdown_timeout_s: float
    global_search: SolveSettings | None = None
    deadline_s: float = 0.1
    covariance_topic: str = ""
    certificate_topic: str = ""
    scheduler_address: str = ""
    adapt_max_events: bool = True  # pipeline.event_cap: the cap follows the solve time
    max_events_floor: int = 2000
    executor: str = "events"  # EXECUTORS: rclpy's executor of the node's callbacks

    @property
    def publish_image(self) -> bool:
        """Whether each window's event image is published (the solver makes it)."""
        return self.solver.make_image


def _convert(spec: ParamSpec, value: Any) -> Any:
    """Type-check and range-check one value; returns it in the parameter's type."""
    kind = spec.kind
    name = spec.name
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"parameter '{name}' must be true or false; got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"parameter '{name}' must be an integer; got {value!r}")
        v = value
    elif kind == "double":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"parameter '{name}' must be a number; got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ConfigError(f"parameter '{name}' must be finite; got {value!r}")
    elif kind == "string":
        if not isinstance(value, str):
            raise ConfigError(f"parameter '{name}' must be a string; got {value!r}")
        if spec.choices and value not in spec.choices:
            raise ConfigError(f"parameter '{name}' must be one of "
                              f"{', '.join(repr(c) for c in spec.choices)}; got {value!r}")
        return value
    else:  # double_array
        try:
            vals = [float(x) for x in value]
        except (TypeError, ValueError):
            raise ConfigError(f"parameter '{name}' must be a list of numbers; got {value!r}") from None
        if any(isinstance(x, bool) for x in value) or not all(math.isfinite(x) for x in vals):
            raise ConfigError(f"parameter '{name}' must be finite numbers; got {value!r}")
        return vals
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise ConfigError(f"parameter '{name}' = {value!r} is out of range "
                          f"[{spec.lo:g}, {spec.hi:g}] ({spec.description})")
    return v


_SETTING_NAMES = {key: f"parameter '{name}'" for key, name in SETTING_PARAMETERS.items()}


def _settings(cls: type, **values: Any) -> Any:
    """``cls(**values)`` (SolveSettings or PoolConfig), its ConfigError naming the parameter
    (``"parameter 'tol' ..."``, as the node's own checks do)."""
    try:
        return cls(**values)
    except ConfigError as e:
        raise ConfigError(e.renamed(_SETTING_NAMES)) from None


def config_from_values(values: Mapping[str, Any], *, cores: int | None = None) -> NodeConfig:
    """Validate parameter values (defaults for those missing) into a :class:`NodeConfig`.

    The types and ranges of :data:`PARAMETERS` are checked here; the solver's and the
    pool's own checks (tolerances, ``pool_size * numba_threads`` against the cores this
    process may use, ...) are those of :class:`SolveSettings` and :class:`PoolConfig`,
    their errors naming the parameter (:data:`SETTING_PARAMETERS`).

    Args:
        values: parameter name -> value; unknown names raise.
        cores: the cores ``pool_size * numba_threads`` may use (``PoolConfig.cores``; also
            what ``global_workers`` -1 is resolved against); None: this process's affinity.

    Raises:
        ConfigError: an unknown name, a wrong type, a value out of range, or an
            inconsistent combination (intrinsics missing, too many threads, ...).
    """
    unknown = sorted(set(values) - set(_BY_NAME))
    if unknown:
        raise ConfigError(f"unknown parameter(s) {', '.join(unknown)} (nearest: "
                          f"{', '.join(nearest_parameter(n) for n in unknown)}); known: "
                          f"{', '.join(_BY_NAME)}")
    v = {p.name: _convert(p, values[p.name] if p.name in values else p.default)
         for p in PARAMETERS}

    if not v["events_topic"].strip():
        raise ConfigError("parameter 'events_topic' must not be empty")
    for name in ("twist_topic", "diagnostics_topic"):
        if not v[name].strip():
            raise ConfigError(f"parameter '{name}' must not be empty")
    if v["publish_image"] and not v["image_topic"].strip():
        raise ConfigError("parameter 'image_topic' must not be empty when publish_image is true")

    camera = None
    if not v["camera_info_topic"].strip():
        missing = [n for n in ("fx", "fy", "width", "height") if not v[n] > 0]
        if missing:
            raise ConfigError(
                "no calibration: camera_info_topic is empty, so the parameters fx, fy, cx, cy, "
                f"width, height (and distortion) must be set; {', '.join(missing)} "
                f"{'is' if len(missing) == 1 else 'are'} not > 0")
        dist = v["distortion"]
        if len(dist) == 0:
            dist = [0.0] * 5
        if len(dist) != 5:
            raise ConfigError(f"parameter 'distortion' must be 5 numbers k1, k2, p1, p2, k3 "
                              f"(plumb_bob) or empty; got {len(dist)}")
        try:
            camera = CameraModel(v["fx"], v["fy"], v["cx"], v["cy"], v["width"], v["height"],
                                 tuple(dist))
        except InputError as e:
            raise ConfigError(f"bad intrinsics parameters: {e}") from None

    local = v["method"] in ("gd", "rw")
    glob = v["global_method"]
    if not local and glob != "none":
        raise ConfigError(f"parameter 'global_method' must be 'none' when method is "
                          f"'{v['method']}' (that first solve is the global search already); "
                          f"got '{glob}'")
    dask = bool(v["scheduler_address"].strip())
    # global_workers -1 (auto) is resolved by PoolConfig against the cores (0 on one core
    # with pool_size 1): whether there is a global search is read from the resolved count
    pool = _settings(PoolConfig, pool_size=v["pool_size"], numba_threads=v["numba_threads"],
                     max_in_flight=v["max_in_flight"], drop_policy=v["drop_policy"],
                     warm_start=True, cores=cores,
                     max_wait_s=WAIT_SHARE * v["deadline_s"] if v["deadline_s"] > 0 else math.inf,
                     global_workers=0 if glob == "none" or dask else v["global_workers"])
    searching = pool.global_workers > 0
    solver = _settings(SolveSettings, method=v["method"], r_max=v["r_max"], tol=v["tol"],
                       rel_tol=v["rel_tol"], time_limit_s=v["time_limit_s"], t_ref=v["t_ref"],
                       min_events=_MIN_EVENTS, make_image=v["publish_image"],
                       max_iterations=v["max_iterations"], multistart=v["multistart"],
                       local_time_limit=local, max_evaluations=v["max_evaluations"],
                       covariance=bool(v["covariance_topic"].strip()),
                       catch_up_s=CATCH_UP_SHARE * v["deadline_s"] if v["deadline_s"] > 0 else math.inf,
                       device=v["device"] if v["method"] == "bnb-continuous" else "cpu",
                       taylor_radius=v["taylor_radius"], pair_radius=v["pair_radius"],
                       pair_tile=v["pair_tile"], max_loss=v["max_loss"],
                       order=v["search_order"])
    search = None
    if searching:
        try:
            search = replace(solver, method=glob, time_limit_s=v["global_time_limit_s"],
                             local_time_limit=False, covariance=False, make_image=False,
                             local_incumbent=False,
                             device=v["device"] if glob == "bnb-continuous" else "cpu")
        except ConfigError as e:
            raise ConfigError(e.renamed(_SETTING_NAMES) + " (for the global search)") from None
    return NodeConfig(
        global_search=search, deadline_s=v["deadline_s"],
        covariance_topic=v["covariance_topic"].strip(),
        certificate_topic=v["certificate_topic"].strip(),
        scheduler_address=v["scheduler_address"].strip(),
        input_type=v["input_type"], events_topic=v["events_topic"],
        camera_info_topic=v["camera_info_topic"].strip(),
        camera_info_timeout_s=v["camera_info_timeout_s"], camera=camera,
        window_s=v["window_s"], max_events=v["max_events"], seed=v["seed"],
        adapt_max_events=v["adapt_max_events"], max_events_floor=v["max_events_floor"],
        solver=solver, pool=pool, frame_id=v["frame_id"],
        twist_topic=v["twist_topic"], image_topic=v["image_topic"],
        diagnostics_topic=v["diagnostics_topic"],
        diagnostics_period_s=v["diagnostics_period_s"],
        shutdown_timeout_s=v["shutdown_timeout_s"], executor=v["executor"])


# ------------------------------------------------------------------- parameter sources
#: Parameters every rclpy node has.
_NODE_BUILTINS = ("use_sim_time", "start_type_description_service")


def nearest_parameter(name: str) -> str:
    """The declared parameter whose name is nearest to ``name`` (difflib's ratio)."""
    import difflib

    names = [p.name for p in PARAMETERS]
    return max(names, key=lambda n: difflib.SequenceMatcher(None, name, n).ratio())


def ros_arg_sources(args: Sequence[str]) -> tuple[list[str], list[str]]:
    """The ``--params-file`` paths and the ``-p``/``--param`` names given in the
    ``--ros-args`` parts of ``args`` (a node's command line), in order."""
    files: list[str] = []
    names: list[str] = []
    inside = False
    it = iter(args)
    for a in it:
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a == "--params-file":
            files.append(next(it, ""))
        elif inside and a in ("-p", "--param"):
            item = next(it, "")
            if ":=" in item:
                names.append(item.split(":=", 1)[0])
    return files, names


def _sections(tree: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, dict]]:
    """``(node key, ros__parameters)`` of a params file's YAML, nested namespaces joined
    (``/ns/node``)."""
    if not isinstance(tree, dict):
        return
    for k, v in tree.items():
        if k == "ros__parameters":
            yield "/" + "/".join(x.strip("/") for x in path), v if isinstance(v, dict) else {}
        elif isinstance(v, dict):
            yield from _sections(v, (*path, str(k)))


def _flat(params: dict, prefix: str = "") -> list[str]:
    """The parameter names of a ros__parameters mapping (nested names joined by '.')."""
    out = []
    for k, v in params.items():
        name = f"{prefix}{k}"
        out.extend(_flat(v, name + ".") if isinstance(v, dict) else [name])
    return out


def _matches(pattern: str, fqn: str) -> bool:
    """Whether a wildcard node key (``/**``, ``/ns/*``) matches the node ``fqn``."""
    import re

    rx = "".join(".*" if part == "**" else "[^/]*" if part == "*" else re.escape(part)
                 for part in re.split(r"(\*\*|\*)", pattern))
    return re.fullmatch(rx, fqn) is not None


def check_parameter_sources(files: Sequence[str], cli_names: Sequence[str], fqn: str
                            ) -> tuple[list[str], list[str]]:
    """What is wrong with the parameters given to the node ``fqn`` (``/rotation_estimator``).

    Args:
        files: its ``--params-file`` paths (rclpy has read them already).
        cli_names: its ``-p NAME:=VALUE`` names.
        fqn: the node's fully qualified name.

    Returns:
        ``(mistakes, notes)``: one line each. Mistakes (an error with ``strict_parameters``,
        else a warning): a key of the node's own section (or a ``-p`` name) that is not a
        parameter of the node, naming the nearest one; a file with no section for the node
        (neither its name nor a wildcard), listing the names it has. Notes (warnings): a key
        of a wildcard section that matches the node (``/**``: files shared by several nodes)
        that is not one of its parameters.
    """
    import yaml

    known = {p.name for p in PARAMETERS} | set(_NODE_BUILTINS)
    mistakes: list[str] = []
    notes: list[str] = []

    def unknown(name: str, where: str) -> str:
        return (f"{where}: '{name}' is not a parameter of {NODE_NAME} (the nearest is "
                f"'{nearest_parameter(name)}')")

    for path in files:
        try:
            tree = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError):
            continue  # rclpy read it already; it reports what it cannot
        sections = list(_sections(tree))
        own = [(k, v) for k, v in sections if k == fqn]
        wild = [(k, v) for k, v in sections if "*" in k and _matches(k, fqn)]
        if not own and not wild:
            names = ", ".join(k.lstrip("/") for k, _ in sections) or "none"
            mistakes.append(f"params file {path} has no section for this node ({fqn}); its "
                            f"node names: {names}: correct the name at the top of its section "
                            "(or add a /** section)")
        for k, v in own:
            mistakes += [unknown(n, f"params file {path}, section {k.lstrip('/')}")
                         for n in _flat(v) if n not in known]
        for k, v in wild:
            notes += [unknown(n, f"params file {path}, section {k}") + " (ignored)"
                      for n in _flat(v) if n not in known]
    mistakes += [unknown(n, f"-p {n}:=...") for n in cli_names if n not in known]
    return mistakes, notes


# ------------------------------------------------------------------------------ rclpy
def _descriptor(spec: ParamSpec):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

    types = {"bool": ParameterType.PARAMETER_BOOL, "int": ParameterType.PARAMETER_INTEGER,
             "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
             "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY}
    desc = spec.description
    if spec.choices:
        desc += f" [one of: {', '.join(spec.choices)}]"
    d = ParameterDescriptor(name=spec.name, type=types[spec.kind], description=desc,
                            read_only=True)
    if spec.kind == "int" and spec.lo is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    elif spec.kind in ("double", "double_array"):
        # Integers are accepted for doubles (converted in config_from_values), so the type
        # is dynamic; the range is still declared (rclpy checks it for double values).
        d.dynamic_typing = True
        if spec.kind == "double" and spec.lo is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo),
                                                         to_value=float(spec.hi), step=0.0)]
    return d


def declare_and_load(node, args: Sequence[str] | None = None) -> NodeConfig:
    """Declare every parameter on ``node`` (an rclpy Node) and build the config.

    The parameters given on ``args`` (the node's command line; None: ``sys.argv``) are
    checked by :func:`check_parameter_sources`: with ``strict_parameters`` (the default)
    a key of the node's own params-file section or a ``-p`` name that is not a parameter,
    or a params file without a section for the node, is an error; otherwise, and for the
    keys of wildcard sections, a warning. Other overrides of names the node does not have
    are warned about.

    Raises:
        ConfigError: a parameter has a wrong type or value, or a mistake above (one line,
            naming it).
    """
    import sys

    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter

    values: dict[str, Any] = {}
    for spec in PARAMETERS:
        try:
            param = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except InvalidParameterTypeException as e:
            raise ConfigError(f"parameter '{spec.name}' has the wrong type ({e}); expected "
                              f"{spec.kind}") from None
        except InvalidParameterValueException as e:
            given = getattr(node, "_parameter_overrides", {}).get(spec.name)
            given = f" = {given.value!r}" if given is not None else ""
            if spec.lo is not None:
                raise ConfigError(f"parameter '{spec.name}'{given} is out of range "
                                  f"[{spec.lo:g}, {spec.hi:g}] ({spec.description})") from None
            raise ConfigError(f"parameter '{spec.name}'{given} is invalid: "
                              f"{' '.join(str(e).split())}") from None
        value = param.value
        if param.type_ == Parameter.Type.NOT_SET:
            value = spec.default
        elif spec.kind == "double_array" and param.type_ == Parameter.Type.INTEGER_ARRAY:
            value = [float(x) for x in value]
        elif spec.kind == "double_array":
            value = list(value)
        values[spec.name] = value
    files, cli_names = ros_arg_sources(sys.argv if args is None else args)
    mistakes, notes = check_parameter_sources(files, cli_names, node.get_fully_qualified_name())
    if mistakes and values["strict_parameters"]:
        more = f" (and {len(mistakes) - 1} more)" if len(mistakes) > 1 else ""
        raise ConfigError(f"{mistakes[0]}{more}; strict_parameters: false makes this a "
                          "warning")
    log = node.get_logger()
    for line in mistakes + notes:
        log.warning(line)
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    known = set(_BY_NAME) | set(_NODE_BUILTINS)
    told = " ".join(mistakes + notes)
    for name in sorted(set(overrides) - known):
        if f"'{name}' is not a parameter" not in told:
            log.warning(f"ignoring unknown parameter '{name}' (not a parameter of {NODE_NAME}; "
                        f"the nearest is '{nearest_parameter(name)}')")
    return config_from_values(values)


# --------------------------------------------------------------------------- reference
def parameters_markdown() -> str:
    """docs/parameters.md: every parameter of the node with its type, default, range and
    description, from :data:`PARAMETERS` (the solver's, the pool's and the windows' rows
    come from the settings table). ``python -m cm_bnb_ros.node.params > docs/parameters.md``
    writes it; a test checks that the file is up to date."""
    from cm_bnb_ros.pipeline.settings import format_default

    lines = [f"# Parameters of the `{NODE_NAME}` node", "",
             "Generated by `python -m cm_bnb_ros.node.params` from the node's parameter "
             "table (the solver's, the pool's and the windows' rows are the settings table of "
             "`cm_bnb_ros/pipeline/settings.py`, which the `cm-bnb` options share). Every "
             "parameter is read-only, read once at start-up; `ros2 param describe "
             f"/{NODE_NAME} NAME` shows the same. `config/rotation_estimator.yaml` holds a "
             "calibration and the real-time overrides.", "",
             "| name | type | default | range | description |", "|---|---|---|---|---|"]
    for p in PARAMETERS:
        d = p.default
        shown = ("[" + ", ".join(format_default(x) for x in d) + "]" if isinstance(d, list)
                 else format_default(d) if d != "" else '""')
        rng = (" / ".join(p.choices) if p.choices else
               f"{p.lo:g} .. {p.hi:g}" if p.lo is not None else "")
        desc = p.description.replace("|", "\\|")
        lines.append(f"| `{p.name}` | {p.kind} | `{shown}` | {rng} | {desc} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(parameters_markdown(), end="")
