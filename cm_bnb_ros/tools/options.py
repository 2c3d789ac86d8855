"""Options and parsers the ``cm-bnb`` commands share (argument parsing only).

* The solver's options come from the settings table (:mod:`cm_bnb_ros.pipeline.settings`):
  :func:`add_setting_options` adds a group of them (option, help, default shown) and
  :func:`settings_from_args` turns the parsed options into
  :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` (the table's defaults for those not
  given; a time limit unless ``--max-iterations`` is given), its errors naming the options
  (:data:`SETTING_OPTIONS`, the table's option names).
* :func:`add_command`: a subcommand's parser (raw description / epilog text, its handler).
* Argument groups several commands share: :func:`add_camera_arguments` (``estimate``,
  ``render``), :func:`add_window_arguments` (``estimate``, ``render``).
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
from cm_bnb_ros.pipeline.settings import (OPTION_NAMES, SOLVE_TIME_LIMIT_S, SOLVER_SETTINGS,
                                          Setting, default, format_default, setting)
from cm_bnb_ros.pipeline.solving import SolveSettings

__all__ = [
    "SETTING_OPTIONS", "SOLVE_TIME_LIMIT_S", "WINDOW_TIME_LIMIT_S", "SOLVER_OPTIONS", "Handler",
    "add_command", "add_camera_arguments", "add_intrinsics", "add_setting_options", "settings_from_args",
    "add_window_arguments", "parse_floats", "check_number", "opt", "value_options",
    "join_negative_values",
]

#: How ``cm-bnb`` names each setting (``ConfigError.key`` -> option), from the table.
SETTING_OPTIONS: dict[str, str] = OPTION_NAMES
#: ``estimate`` / ``render``: the time limit per window where neither ``--time-limit`` nor
#: ``--max-iterations`` is given (the table's); ``solve``'s is :data:`SOLVE_TIME_LIMIT_S`.
WINDOW_TIME_LIMIT_S: float = default("time_limit_s")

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
    add_intrinsics(cam, required=False)


def add_intrinsics(g: argparse._ArgumentGroup, *, required: bool) -> None:
    """The pinhole + plumb_bob options ``--fx --fy --cx --cy --width --height`` (pixels) and
    ``--dist``; ``required``: the command needs them (``solve``), else they default to None
    (a calibration may come from elsewhere)."""
    for name, kind, metavar, what in (("--fx", float, "F", "focal length x"),
                                      ("--fy", float, "F", "focal length y"),
                                      ("--cx", float, "F", "principal point x"),
                                      ("--cy", float, "F", "principal point y"),
                                      ("--width", int, "W", "image width"),
                                      ("--height", int, "H", "image height")):
        g.add_argument(name, type=kind, metavar=metavar, help=f"{what}, pixels",
                       **({"required": True} if required else {"default": None}))
    g.add_argument("--dist", metavar="k1,k2,p1,p2,k3", default=None,
                   help="plumb_bob distortion of the raw pixels (default: none)")


#: The solver options of ``solve`` and the window commands, in the order ``--help`` lists
#: them (``--method`` first; ``--min-events`` for the window commands only).
SOLVER_OPTIONS = ("method", "r_max", "tol", "rel_tol", "time_limit_s", "max_iterations",
                  "multistart", "t_ref", "device", "taylor_radius", "pair_radius", "pair_tile",
                  "order", "threads")
#: Options whose argparse ``choices`` are the table's (the others are checked by the
#: settings, whose message says more: ``--device cuda`` says what is missing).
_ARGPARSE_CHOICES = ("method", "t_ref", "order")


def _dest(s: Setting) -> str:
    """The argparse attribute of a setting's option (``--rel-tol`` -> ``rel_tol``)."""
    return s.option[2:].replace("-", "_")


def _option_help(s: Setting, time_limit_s: float) -> str:
    """A setting's ``--help`` line: its help, then its default (from the table)."""
    if s.key == "r_max":
        return s.help + " (required for BnB; gd/rw: default no clipping)"
    if s.key == "time_limit_s":
        return (f"{s.help} (default {time_limit_s:g} s, or none when --max-iterations is given; "
                "inf: none)")
    if s.negated:
        return f"turn off the {s.help} (default: on)"
    unit = f" {s.unit}" if s.unit and s.unit not in ("events", "boxes") else ""
    return f"{s.help} (default {format_default(s.default)}{unit})"


def add_setting_options(g: argparse._ArgumentGroup, keys: Sequence[str], *,
                        time_limit_s: float = WINDOW_TIME_LIMIT_S,
                        required: Sequence[str] = ()) -> None:
    """Add the options of the settings ``keys`` to ``g``, each from its row of
    :mod:`cm_bnb_ros.pipeline.settings` (option, metavar, help, default shown).

    Every option but ``--method`` and ``--t-ref`` (which the commands read) defaults to
    None (not given), so :func:`settings_from_args` knows what was given; the defaults
    are the table's, applied there. ``time_limit_s``: the
    time limit the command applies where neither ``--time-limit`` nor
    ``--max-iterations`` is given (shown in the help). ``required``: keys whose option
    the command requires (``solve``: ``r_max``)."""
    for key in keys:
        s = setting(key)
        text = _option_help(s, time_limit_s).replace("%", "%%")
        if key in required:
            g.add_argument(s.option, type=s.kind, required=True, metavar=s.metavar,
                           help=f"{s.help} (required)")
            continue
        if s.negated:
            g.add_argument(s.option, action="store_true", help=text)
        elif key in _ARGPARSE_CHOICES:  # the value is read by the commands: never None
            g.add_argument(s.option, choices=s.choices, default=s.default, help=text)
        else:
            g.add_argument(s.option, type=s.kind, default=None, metavar=s.metavar, help=text)


def settings_from_args(args: Any, *, time_limit_s: float = WINDOW_TIME_LIMIT_S,
                       **fixed: Any) -> SolveSettings:
    """:class:`~cm_bnb_ros.pipeline.solving.SolveSettings` from the parsed options.

    Each setting with an option takes the value given (an attribute missing or None: not
    given, the table's default); ``--time-limit`` not given means ``time_limit_s`` seconds,
    or none when ``--max-iterations`` is given (a machine-independent budget stays one);
    ``--rmax`` not given is None (the BnB methods require it: the ball is the user's
    choice). ``fixed``: settings the command sets itself (``solve``: ``min_events=1``).

    Raises:
        ConfigError: a bad value, keyed by its setting (``cm-bnb`` prints it renamed with
            :data:`SETTING_OPTIONS`: ``--rmax must be ...``).
    """
    values: dict[str, Any] = {"r_max": None}
    for s in SOLVER_SETTINGS:
        if s.option is None:
            continue
        v = getattr(args, _dest(s), None)
        if s.negated:
            if v:
                values[s.key] = False
        elif v is not None:
            values[s.key] = v
    if "time_limit_s" not in values:
        values["time_limit_s"] = math.inf if "max_iterations" in values else float(time_limit_s)
    values.update(fixed)
    return SolveSettings(**values)


def add_window_arguments(g: argparse._ArgumentGroup) -> None:
    """How the window commands (``estimate``, ``render``) cut windows: ``--window``,
    ``--max-events``, ``--seed`` (their rows of the table; ``--max-events`` not given: all
    the events)."""
    for key in ("window_s", "max_events", "seed"):
        s = setting(key)
        shown = "all" if key == "max_events" else format_default(s.default)
        help_ = s.help.split("; 0: no cap")[0]
        g.add_argument(s.option, type=s.kind, default=None if key == "max_events" else s.default,
                       metavar=s.metavar, help=f"{help_} (default {shown}{' s' if s.unit == 's' else ''})")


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
