"""Options and parsers the ``cm-bnb`` commands share (argument parsing only).

* :data:`SETTING_OPTIONS`: how ``cm-bnb`` names each setting of
  :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` /
  :class:`~cm_bnb_ros.pipeline.pool.PoolConfig`; a front end turns a
  :class:`~cm_bnb_ros.errors.ConfigError` into its message with
  ``error.renamed(SETTING_OPTIONS)``.
* :func:`add_command`: a subcommand's parser (raw description / epilog text, its handler).
* Argument groups several commands share: :func:`add_camera_arguments` (``estimate``,
  ``render``), :func:`add_bnb_arguments` (``solve``, and the window commands through
  :func:`add_solver_arguments`), :func:`add_window_arguments` (``estimate``, ``render``).
  The values of ``--method`` are :data:`cm_bnb_ros.pipeline.solving.METHODS`; the
  defaults of ``solve`` and ``estimate`` are :data:`DEFAULT_METHOD`, :data:`DEFAULT_TOL`,
  :data:`DEFAULT_REL_TOL`, and a time limit (:data:`SOLVE_TIME_LIMIT_S`,
  :data:`WINDOW_TIME_LIMIT_S` per window) unless ``--max-iterations`` is given
  (:func:`bnb_time_limit`, :func:`bnb_max_iterations`).
* Value parsers: :func:`parse_floats` (``"a,b,c"`` -> floats), :func:`check_number`,
  :func:`opt` (an attribute of the parsed options, with a default for a missing or None one).
* :func:`join_negative_values` / :func:`value_options`: let ``--init -0.1,0,0`` through
  argparse (which otherwise takes ``-0.1,0,0`` for an option).

Every bad value is a :class:`~cm_bnb_ros.errors.ConfigError` whose one-line message names
the option. Nothing heavy is imported here (no solver, no numba).
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from cm_bnb_ros.errors import ConfigError

__all__ = [
    "SETTING_OPTIONS", "DEFAULT_METHOD", "DEFAULT_TOL", "DEFAULT_REL_TOL",
    "DEFAULT_MAX_ITERATIONS", "SOLVE_TIME_LIMIT_S", "WINDOW_TIME_LIMIT_S", "Handler",
    "add_command", "add_camera_arguments", "add_bnb_arguments", "bnb_time_limit", "coupled_bounds",
    "bnb_max_iterations", "add_solver_arguments", "add_window_arguments", "parse_floats",
    "check_number", "opt", "value_options", "join_negative_values",
]

#: How ``cm-bnb`` names each setting of SolveSettings / PoolConfig (ConfigError.key).
SETTING_OPTIONS: dict[str, str] = {
    "method": "--method", "r_max": "--rmax", "tol": "--tol", "rel_tol": "--rel-tol",
    "time_limit_s": "--time-limit", "t_ref": "--t-ref", "min_events": "--min-events",
    "max_iterations": "--max-iterations", "multistart": "--no-multistart",
    "pool_size": "--workers", "device": "--device", "taylor_radius": "--taylor-radius",
    "pair_radius": "--pair-radius", "pair_tile": "--pair-tile",
}

#: The method of ``solve`` and ``estimate`` when ``--method`` is not given: the certified
#: branch-and-bound of the smooth objective (CMBnB1's C1 cut Gaussian).
DEFAULT_METHOD = "bnb-continuous"
#: Default BnB tolerances: relative, since the contrast's size depends on the event count
#: and the image size (certified at a 1 % relative gap).
DEFAULT_TOL = 0.0
DEFAULT_REL_TOL = 0.01
#: Default BnB budget of boxes expanded per window.
DEFAULT_MAX_ITERATIONS = 1_000_000
#: Default BnB time limits, seconds, where neither ``--time-limit`` nor ``--max-iterations``
#: is given: ``solve`` (one window) and per window of ``estimate`` / ``render``. A BnB of
#: a real window runs far longer than either without a certificate (issue 10).
SOLVE_TIME_LIMIT_S = 60.0
WINDOW_TIME_LIMIT_S = 1.0

#: A subcommand's handler: runs the command on the parsed options, prints its output and
#: returns the exit status.
Handler = Callable[[argparse.Namespace], int]


# ----------------------------------------------------------------------------- parsers
def add_command(subparsers: argparse._SubParsersAction, name: str, *, help: str,
                description: str, epilog: str, handler: Handler) -> argparse.ArgumentParser:
    """Add the subcommand ``name``: its ``description`` and ``epilog`` are printed as
    written (line breaks kept); ``handler`` runs it (``args.handler``), and
    ``args.command_prog`` (``"cm-bnb <name>"``) prefixes its error messages."""
    p = subparsers.add_parser(name, help=help, description=description, epilog=epilog,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(handler=handler, command_prog=p.prog)
    return p


def add_camera_arguments(p: argparse.ArgumentParser) -> None:
    """Input and calibration options shared by ``estimate`` and ``render``: ``--events-topic``
    and the group ``camera`` (``--camera-info-topic``, ``--calib``, ``--fx`` ... ``--dist``)."""
    p.add_argument("--events-topic", metavar="T", default=None,
                   help="event topic of a bag (default: its only topic of an event type)")
    cam = p.add_argument_group(
        "camera", "one of: --camera-info-topic, --calib, or --fx --fy --cx --cy --width --height\n"
        "[--dist]; default: the bag's only CameraInfo topic, or the calib.txt beside an\n"
        "events.txt")
    cam.add_argument("--camera-info-topic", metavar="T", default=None,
                     help="sensor_msgs/CameraInfo topic of the bag (its first message)")
    cam.add_argument("--calib", metavar="CALIB_TXT", default=None,
                     help="Event Camera Dataset calib.txt: 'fx fy cx cy k1 k2 p1 p2 k3' "
                          "[+ 'width height', default 240 180]")
    cam.add_argument("--fx", type=float, default=None, metavar="F", help="focal length x, pixels")
    cam.add_argument("--fy", type=float, default=None, metavar="F", help="focal length y, pixels")
    cam.add_argument("--cx", type=float, default=None, metavar="F", help="principal point x")
    cam.add_argument("--cy", type=float, default=None, metavar="F", help="principal point y")
    cam.add_argument("--width", type=int, default=None, metavar="W", help="image width, pixels")
    cam.add_argument("--height", type=int, default=None, metavar="H", help="image height, pixels")
    cam.add_argument("--dist", metavar="k1,k2,p1,p2,k3", default=None,
                     help="plumb_bob distortion of the raw pixels (default: none)")


def add_bnb_arguments(g: argparse._ArgumentGroup, per: str, default_time_limit: float) -> None:
    """The BnB options shared by ``solve`` (``per=""``) and the window commands
    (``per=" per window"``): tolerances, budgets, multistart and the reference time.

    ``--time-limit`` and ``--max-iterations`` default to None (not given):
    :func:`bnb_time_limit` and :func:`bnb_max_iterations` resolve them, the time limit to
    ``default_time_limit`` seconds unless ``--max-iterations`` is given."""
    g.add_argument("--tol", type=float, default=None, metavar="T",
                   help=f"BnB absolute tolerance on the contrast (default {DEFAULT_TOL:g})")
    g.add_argument("--rel-tol", type=float, default=None, metavar="T",
                   help="BnB relative tolerance: certified (status optimal) when upper_bound <= "
                        "contrast + max(tol, rel_tol * contrast) "
                        f"(default {DEFAULT_REL_TOL:g}: a 1 %% relative gap)")
    g.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help=f"BnB time limit{per}, seconds (default {default_time_limit:g} s, or "
                        "none when --max-iterations is given; inf: none); the best estimate so "
                        "far is kept, status time_limit")
    g.add_argument("--max-iterations", type=int, default=None, metavar="N",
                   help=f"BnB budget{per}: boxes expanded at most (default "
                        f"{DEFAULT_MAX_ITERATIONS}); the best estimate so far is kept, status "
                        "iteration_limit (unlike --time-limit, the same result on every machine)")
    g.add_argument("--no-multistart", action="store_true",
                   help="BnB: skip the multistart heuristic (ascents from the best points of a "
                        "coarse grid over the ball; ~0.04 s per 5000-event window); faster, same "
                        "certificate, but under a small budget only the basin of omega = 0")
    g.add_argument("--t-ref", choices=("start", "middle"), default="start",
                   help="reference time of the warp: the window start (default, the paper's) "
                        "or its middle (half the motion per box: a much faster BnB; the image "
                        "and its optimum are those at the middle time)")
    g.add_argument("--device", default="cpu", metavar="D",
                   help="where the BnB's bounds run: cpu (default) or cuda (bnb-continuous on "
                        "an NVIDIA GPU through numba-cuda; the error says what is missing)")
    g.add_argument("--taylor-radius", type=float, default=None, metavar="R",
                   help="bnb-continuous: also bound boxes whose typical event displacement is at "
                        "most R sigmas by the second-order bound (default 2; 0: off)")
    g.add_argument("--pair-radius", type=float, default=None, metavar="R",
                   help="bnb-continuous: also bound boxes whose typical event displacement is at "
                        "most R sigmas by the pair-coupled bound (default 0: off; it is tighter on "
                        "mid-size boxes but costs ~30-150 per-event bounds; e.g. 1.5)")
    g.add_argument("--pair-tile", type=int, default=None, metavar="PX",
                   help="the pair-coupled bound's image tile side, pixels: 4, 8, 16 (default), "
                        "32 or 64")


def bnb_time_limit(args: Any, default_s: float) -> Any:
    """The BnB time limit of ``args``: ``args.time_limit`` as given (unchecked: the
    settings check it); else none (``inf``) when ``args.max_iterations`` is given (a
    machine-independent budget stays one); else ``default_s`` seconds."""
    given = opt(args, "time_limit")
    if given is not None:
        return given
    return math.inf if opt(args, "max_iterations") is not None else float(default_s)


def coupled_bounds(args: Any) -> dict:
    """``--taylor-radius``, ``--pair-radius`` and ``--pair-tile`` of ``args`` as
    :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` keywords, those given only
    (unchecked: the settings check them)."""
    return {key: v for key in ("taylor_radius", "pair_radius", "pair_tile")
            if (v := opt(args, key)) is not None}


def bnb_max_iterations(args: Any) -> Any:
    """``args.max_iterations``, or :data:`DEFAULT_MAX_ITERATIONS` where not given."""
    return opt(args, "max_iterations", DEFAULT_MAX_ITERATIONS)


def add_solver_arguments(g: argparse._ArgumentGroup) -> None:
    """The solver options of the window commands (``estimate``, ``render``): ``--rmax``,
    the BnB options (:func:`add_bnb_arguments`, per window) and ``--min-events``."""
    g.add_argument("--rmax", type=float, default=None, metavar="R",
                   help="BnB: radius of the searched ball |omega| <= R, rad/s (required); "
                        "gd/rw: the estimate is clipped onto it (default: no clipping)")
    add_bnb_arguments(g, per=" per window", default_time_limit=WINDOW_TIME_LIMIT_S)
    g.add_argument("--min-events", type=int, default=10, metavar="N",
                   help="windows with fewer events are not solved: status skipped (default 10)")


def add_window_arguments(g: argparse._ArgumentGroup) -> None:
    """How the window commands (``estimate``, ``render``) cut windows: ``--window``,
    ``--max-events``, ``--seed``."""
    g.add_argument("--window", type=float, default=0.01, metavar="S",
                   help="window length, seconds (default 0.01, the paper's 10 ms)")
    g.add_argument("--max-events", type=int, default=None, metavar="N",
                   help="cap each window at N events, a uniform random subset (default: all)")
    g.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the --max-events subsets; window k uses seed + k (default 0)")


# ------------------------------------------------------------------------------ values
def opt(args: Any, name: str, default: Any = None) -> Any:
    """``args.<name>``, or ``default`` where it is missing or None (so a plain namespace
    with only some options behaves like the parsed command line)."""
    v = getattr(args, name, default)
    return default if v is None else v


def parse_floats(value: Any, n: int, option: str, names: str) -> tuple[float, ...] | None:
    """Parse ``n`` finite comma-separated numbers (or a sequence of them).

    Args:
        value: ``None`` (returned as is), a string ``"a,b,c"`` or a sequence of numbers.
        n: how many numbers are required.
        option: the option's name for messages (``"--init"``).
        names: what the numbers are, for messages (``"wx,wy,wz"``).

    Returns:
        ``n`` floats, or None for ``value`` None.

    Raises:
        ConfigError: not exactly ``n`` finite numbers.
    """
    if value is None:
        return None
    expected = f"{option} must be {n} comma-separated numbers {names}"
    if isinstance(value, str):
        parts = [s.strip() for s in value.split(",")]
    elif isinstance(value, Sequence) or isinstance(value, np.ndarray):
        parts = list(value)
    else:
        raise ConfigError(f"{expected}; got {value!r}")
    if len(parts) != n:
        raise ConfigError(f"{expected}; got {len(parts)} value(s) in {value!r}")
    out = []
    for s in parts:
        try:
            v = float(s)
        except (TypeError, ValueError):
            raise ConfigError(f"{expected}; {s!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"{expected}; {s!r} is not finite")
        out.append(v)
    return tuple(out)


def check_number(value: Any, option: str, *, positive: bool, allow_inf: bool = False) -> float:
    """``value`` as a float that is ``> 0`` (``positive``) or ``>= 0``, finite unless
    ``allow_inf``.

    Raises:
        ConfigError: not such a number (``"<option> must be a finite number > 0; got ..."``).
    """
    what = "> 0" if positive else ">= 0"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{option} must be a number {what}; got {value!r}") from None
    if math.isnan(v) or (math.isinf(v) and not allow_inf) or (v <= 0 if positive else v < 0):
        raise ConfigError(f"{option} must be a {'' if allow_inf else 'finite '}number {what}; "
                          f"got {value!r}")
    return v


# --------------------------------------------------------------------- negative values
# A value that starts with '-' and a digit: a negative number ("-1e-3") or a list of
# numbers ("-0.1,0,0"). argparse takes most of these for options ("expected one argument").
_NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def value_options(parsers: Sequence[argparse.ArgumentParser]) -> set[str]:
    """Long option strings that take a value (not flags) in any of ``parsers``."""
    return {o for p in parsers for a in p._actions if a.nargs != 0
            for o in a.option_strings if o.startswith("--")}


def join_negative_values(argv: Sequence[str], options: set[str]) -> list[str]:
    """Rewrite ``--init -0.1,0,0`` as ``--init=-0.1,0,0`` (and ``--tol -1e-3`` as
    ``--tol=-1e-3``) for the value-taking ``options``, so argparse reads the value;
    everything after ``--`` is left as it is."""
    argv = list(argv)
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out.extend(argv[i:])
            break
        if tok in options and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out
