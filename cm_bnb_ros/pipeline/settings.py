"""The one table of the solver's and the pool's settings (ROS-free, numba-free).

Each :class:`Setting` is written once here: its key (the field of
:class:`~cm_bnb_ros.pipeline.solving.SolveSettings` or
:class:`~cm_bnb_ros.pipeline.pool.PoolConfig`), default, declared range or choices, unit
and help, the ``cm-bnb`` option that sets it and the node parameter that sets it. Everything
else derives from it:

* the library's defaults: the dataclass fields default to :func:`default` (so the
  library's defaults are the product's);
* the command line's options: :func:`add_options` (``cm_bnb_ros.tools.options``) builds an
  argparse group from the rows, help text and default shown;
* the node's parameters: ``cm_bnb_ros.node.params`` declares one per row with a
  ``param``, with the row's description and range;
* the names in error messages: :data:`OPTION_NAMES` and :data:`PARAMETER_NAMES` rename a
  :class:`~cm_bnb_ros.errors.ConfigError`'s key for each front end.

The values' checks are the dataclasses' own (``__post_init__``, with the shared checks of
:mod:`cm_bnb_ros.core.checks`); the ranges here are what the node declares to ROS (a
parameter out of range is refused before it reaches them) and what the help texts show.
A shipped parameters file holds the calibration and the real-time overrides only: a value
equal to the default here does not belong in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from cm_bnb_ros.core.bounds.device import DEVICES  # numba-free: "cpu", "cuda"
from cm_bnb_ros.core.bounds.settings import PAIR_TILES  # numba-free: 4 ... 64 px
from cm_bnb_ros.core.search import ORDERS  # numba-free: best-first, farthest-first

__all__ = ["Setting", "METHODS", "T_REFS", "ORDERS", "DEVICES", "DROP_POLICIES", "AUTO_GLOBAL_WORKERS",
           "PAIR_TILES", "SOLVE_TIME_LIMIT_S", "SOLVER_SETTINGS", "POOL_SETTINGS",
           "WINDOW_SETTINGS", "SETTINGS", "setting", "default", "OPTION_NAMES", "PARAMETER_NAMES",
           "format_default"]

#: The solver methods: ``"bnb"`` (CMBnB2, discrete objective), ``"bnb-continuous"``
#: (CMBnB1), ``"gd"`` (CMGD, local) and ``"rw"`` (CMRW, local).
METHODS = ("bnb", "bnb-continuous", "gd", "rw")
#: Reference times of the warp (:meth:`~cm_bnb_ros.core.model.problem.Problem.from_events`).
T_REFS = ("start", "middle")
#: What a full pool does with a new window.
DROP_POLICIES = ("drop_oldest", "block")
#: ``global_workers``: the cores the first solves leave.
AUTO_GLOBAL_WORKERS = -1
#: ``cm-bnb solve``'s time limit (one window, not a stream of them), seconds.
SOLVE_TIME_LIMIT_S = 60.0

_BIG = 1e9


@dataclass(frozen=True)
class Setting:
    """One setting: where it lives, its default, range and meaning, and its front ends.

    Attributes:
        key: the field of SolveSettings / PoolConfig (and ``ConfigError.key``).
        default: the default (its type is the setting's: bool, int, float or str).
        help: what it does, one or two sentences (no default in it: shown from ``default``).
        unit: ``"s"``, ``"rad/s"``, ``"px"``, ... ("" for none).
        lo, hi: the declared range (inclusive), numbers only.
        choices: the allowed values of a string setting.
        option: the ``cm-bnb`` option (None: not on the command line).
        param: the node parameter (None: not a parameter).
        metavar: the option's value name in ``--help``.
        negated: the option is a ``--no-...`` flag that sets the setting to False.
    """

    key: str
    default: Any
    help: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    option: str | None = None
    param: str | None = None
    metavar: str | None = None
    negated: bool = False

    @property
    def kind(self) -> type:
        """The setting's type: ``bool``, ``int``, ``float`` or ``str``."""
        return type(self.default)

    def describe_unit(self) -> str:
        """``help`` with the unit where it has one (``"...; rad/s"``): a parameter's
        description (its range and choices are declared beside it)."""
        return f"{self.help}; {self.unit}" if self.unit else self.help


def format_default(value: Any) -> str:
    """A default as the front ends print it (``true``, ``1e+06``, ``inf``, ``cpu``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:g}"
    return str(value)


#: The solver's settings (SolveSettings), in the order the front ends list them.
SOLVER_SETTINGS: tuple[Setting, ...] = (
    Setting("method", "bnb-continuous",
            "the solver: 'bnb-continuous' (CMBnB1: certified branch-and-bound of the smooth "
            "C1 cut-Gaussian contrast), 'bnb' (CMBnB2, the discrete contrast), 'gd' (CMGD: "
            "trust-region Newton ascent of the smooth contrast, local) or 'rw' (CMRW, the "
            "same on the reward, local)", choices=METHODS, option="--method", param="method"),
    Setting("r_max", 10.0,
            "BnB: radius of the searched ball |omega| <= r_max; gd/rw: the estimate is clipped "
            "onto it", unit="rad/s", lo=1e-6, hi=1e4, option="--rmax", param="r_max",
            metavar="R"),
    Setting("tol", 0.0, "BnB absolute tolerance on the objective", lo=0.0, hi=_BIG,
            option="--tol", param="tol", metavar="T"),
    Setting("rel_tol", 0.01,
            "BnB relative tolerance: certified (status optimal) when upper_bound <= objective "
            "+ max(tol, rel_tol * |objective|); 0.01 is a 1 % relative gap", lo=0.0, hi=1.0,
            option="--rel-tol", param="rel_tol", metavar="T"),
    Setting("time_limit_s", 1.0,
            "time limit of a window's solve (BnB: the best estimate so far is kept, status "
            "time_limit; gd/rw in the node: their bound)", unit="s", lo=1e-3, hi=3600.0,
            option="--time-limit", param="time_limit_s", metavar="S"),
    Setting("max_iterations", 1_000_000,
            "BnB budget per window: boxes expanded at most (the best estimate so far is kept, "
            "status iteration_limit; unlike the time limit, the same result on any machine)",
            unit="boxes", lo=1, hi=2**31 - 1, option="--max-iterations", param="max_iterations",
            metavar="N"),
    Setting("multistart", True,
            "BnB's multistart heuristic: ascents from the best points of a coarse grid over "
            "the ball (~0.04 s per 5000-event window); off: faster, same certificate, but "
            "under a small budget only the basin of the ascent from 0",
            option="--no-multistart", param="multistart", negated=True),
    Setting("t_ref", "middle",
            "reference time of the warp: 'start' (the window start, the paper's) or 'middle' "
            "(half the motion per box: a much faster BnB; the image and its optimum are those "
            "at the middle time)", choices=T_REFS, option="--t-ref", param="t_ref"),
    Setting("device", "cpu",
            "where the BnB's bounds run: 'cpu' or 'cuda' (bnb-continuous on an NVIDIA GPU "
            "through numba-cuda; without one the error says what is missing)",
            choices=DEVICES, option="--device", param="device", metavar="D"),
    Setting("taylor_radius", 2.0,
            "bnb-continuous on the cpu: boxes whose typical event displacement is at most this "
            "many sigmas also get the second-order bound (0: off)", unit="sigmas", lo=0.0,
            hi=1e3, option="--taylor-radius", param="taylor_radius", metavar="R"),
    Setting("pair_radius", 0.0,
            "bnb-continuous on the cpu: boxes whose typical event displacement is at most this "
            "many sigmas also get the pair-coupled bound (0: off; tighter on mid-size boxes "
            "but ~30-150 per-event bounds each, seconds on 30k events; e.g. 1.5)",
            unit="sigmas", lo=0.0, hi=1e3, option="--pair-radius", param="pair_radius",
            metavar="R"),
    Setting("order", "best-first",
            "BnB search order: 'best-first' (the box of highest bound: the gap falls fastest) "
            "or 'farthest-first' (among the boxes not yet within the tolerance, the one "
            "farthest from the estimate: the certified radius falls fastest); the same "
            "certificate at the end", choices=ORDERS, option="--order", param="search_order",
            metavar="O"),
    Setting("threads", 1,
            "BnB bound threads in each solving process (threads x processes must not exceed "
            "the cores)", lo=1, hi=256, option="--threads", metavar="N"),
    Setting("pair_tile", 16, "the pair-coupled bound's image tile side: "
            f"{', '.join(map(str, PAIR_TILES))}",
            unit="px", lo=4, hi=64, option="--pair-tile", param="pair_tile", metavar="PX"),
    Setting("max_loss", 0.1,
            "a window that lost events (packets lost: seq gaps, undecodable packets, damaged "
            "bag chunks) over more than this fraction of its span is not solved: status "
            "incomplete, never published; below it, it is solved and flagged, its covariance "
            "inflated by 1 / (1 - fraction)", unit="of the window's span", lo=0.0, hi=1.0,
            option="--max-loss", param="max_loss", metavar="F"),
    Setting("min_events", 10,
            "windows with fewer events are not solved: status skipped (the node solves every "
            "window)", unit="events", lo=1, hi=2**31 - 1, option="--min-events", metavar="N"),
    Setting("max_evaluations", 60,
            "gd/rw: objective evaluations per window at most (the ascent usually converges "
            "in 3-6)", lo=1, hi=100_000, param="max_evaluations"),
    Setting("make_image", False,
            "also make each window's motion-compensated event image (node: publish it, "
            "sensor_msgs/Image mono8, on image_topic)", param="publish_image"),
    Setting("local_incumbent", True,
            "BnB: seed the incumbent with local ascents from 0 and from the initial one"),
    Setting("local_time_limit", False, "gd/rw: stop at time_limit_s too (real-time use)"),
    Setting("covariance", False, "also compute the curvature covariance of each estimate"),
    Setting("catch_up_s", math.inf,
            "gd/rw with the covariance: a window whose solve starts later than this after it "
            "was complete is solved without it (inf: never)", unit="s"),
)

#: The worker pool's settings (PoolConfig).
POOL_SETTINGS: tuple[Setting, ...] = (
    Setting("pool_size", 1, "solver worker processes (first solves)", lo=1, hi=256,
            option="--workers", param="pool_size", metavar="N"),
    Setting("numba_threads", 1,
            "numba threads per worker; (pool_size + global_workers) * numba_threads must not "
            "exceed the cores", lo=1, hi=256, param="numba_threads"),
    Setting("max_in_flight", 64,
            "windows queued or being solved at most; beyond that drop_policy applies (the "
            "node also drops a window that waited 80 % of deadline_s for a worker)", lo=1,
            hi=100_000, param="max_in_flight"),
    Setting("drop_policy", "drop_oldest",
            "when max_in_flight windows are in flight: 'drop_oldest' (discard the oldest "
            "waiting window; every drop is counted and logged) or 'block' (wait for the pool)",
            choices=DROP_POLICIES, param="drop_policy"),
    Setting("global_workers", AUTO_GLOBAL_WORKERS,
            "global-search worker processes (low priority, on what the first solves leave "
            "idle); 0: none; -1: auto, the cores left after the first solves (cores // "
            "numba_threads - pool_size, at least 0: 1 with pool_size 1 on two cores, none on "
            "one); an explicit number counts against the cores", lo=AUTO_GLOBAL_WORKERS,
            hi=256, param="global_workers"),
)

#: How a recording is cut into windows (the window cutter's, ``cm-bnb estimate``'s and the
#: node's): ``max_events`` 0 means no cap.
WINDOW_SETTINGS: tuple[Setting, ...] = (
    Setting("window_s", 0.01, "window length (the paper's 10 ms)", unit="s", lo=1e-4, hi=10.0,
            option="--window", param="window_s", metavar="S"),
    Setting("max_events", 0,
            "cap on a window's events (a uniform random subset); 0: no cap", unit="events",
            lo=0, hi=100_000_000, option="--max-events", param="max_events", metavar="N"),
    Setting("seed", 0, "seed of the max_events subsets (window k uses seed + k)", lo=0,
            hi=2**31 - 1, option="--seed", param="seed", metavar="N"),
    Setting("adapt_max_events", True,
            "node, with a max_events cap and a deadline_s: lower the cap while the first solves "
            "take longer "
            "than real time allows (80 % of window_s x pool_size per window: a loaded machine), "
            "and raise it back to max_events as they speed up (pipeline/event_cap.py)",
            param="adapt_max_events"),
    Setting("max_events_floor", 2000,
            "node: the least value the adaptive cap falls to (at most max_events; fewer "
            "events cost accuracy: AVG(eps) 12.6 / 15.7 / 36.8 deg/s at 3000 / 2000 / 1000 "
            "events on sim_slow_dense)",
            unit="events", lo=1, hi=100_000_000, param="max_events_floor"),
)

SETTINGS: tuple[Setting, ...] = SOLVER_SETTINGS + POOL_SETTINGS + WINDOW_SETTINGS
_BY_KEY = {s.key: s for s in SETTINGS}
assert len(_BY_KEY) == len(SETTINGS)

#: ``ConfigError.key`` -> its ``cm-bnb`` option (``"r_max"`` -> ``"--rmax"``).
OPTION_NAMES: dict[str, str] = {s.key: s.option for s in SETTINGS if s.option}
#: ``ConfigError.key`` -> its node parameter (``"make_image"`` -> ``"publish_image"``).
PARAMETER_NAMES: dict[str, str] = {s.key: s.param for s in SETTINGS if s.param}


def setting(key: str) -> Setting:
    """The :class:`Setting` of ``key`` (KeyError for an unknown key)."""
    return _BY_KEY[key]


def default(key: str) -> Any:
    """The default of ``key``: the one the library, the command line and the node share."""
    return _BY_KEY[key].default
