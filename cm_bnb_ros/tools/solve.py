"""``cm-bnb solve``: solve one window of events read from a file.

The events file (read by :func:`cm_bnb_ros.io.ecd.read_event_file`) is either

* a text file of lines ``t x y p`` -- the Event Camera Dataset's ``events.txt``: time in
  seconds, pixel column and row, polarity 0/1, separated by whitespace; ``#`` starts a
  comment (whole-line or trailing) and blank lines are skipped; or
* an ``.npz`` archive (``numpy.savez``) with 1-D arrays ``t``, ``x``, ``y``, ``p`` of equal
  length.

``x, y`` are raw sensor pixels (integers, or sub-pixel floats), undistorted with
``--dist``; with ``--undistorted`` they are float pixels of an already undistorted
(pinhole) image, as the paper authors' demo data comes: no distortion is applied (and
``--dist`` is refused), the camera is ``fx, fy, cx, cy, width, height`` only.

Defaults: ``--method bnb-continuous`` (the certified method) with ``--tol 0 --rel-tol
0.01`` and a time limit of :data:`~cm_bnb_ros.tools.options.SOLVE_TIME_LIMIT_S` seconds
unless ``--max-iterations`` is given.

:func:`add_parser` builds the subcommand's options and :func:`handle` runs it;
:func:`run_solve` checks the options, builds the camera, the
:class:`~cm_bnb_ros.pipeline.solving.SolveSettings` and the
:class:`~cm_bnb_ros.core.model.problem.Problem`, solves it through the pipeline's dispatch
(:func:`cm_bnb_ros.pipeline.solving.solve_problem`) and returns the JSON-ready result;
:func:`format_summary` renders that result for people.

Every input problem is reported as an :class:`~cm_bnb_ros.errors.InputError` (events
file) or :class:`~cm_bnb_ros.errors.ConfigError` (options) with a one-line message that
names the file, the line and what was expected; the command line turns them into exit
code 2. The solver modules (numba) are imported only once the input has been validated.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.tools.long_search import LongSearch, add_search_options
from cm_bnb_ros.tools.options import (SOLVE_TIME_LIMIT_S, SOLVER_OPTIONS, add_command,
                                      add_intrinsics, add_setting_options, opt, parse_floats,
                                      settings_from_args)

__all__ = ["RESULT_KEYS", "add_parser", "handle", "run_solve", "format_summary"]

#: Keys of the result of :func:`run_solve` (the ``--json`` object), in output order.
RESULT_KEYS = ("omega", "contrast", "upper_bound", "gap", "rel_gap", "certified", "status",
               "iterations", "bound_evaluations", "n_events", "n_total", "seconds", "method",
               "objective", "contrast_discrete", "contrast_continuous", "pair_bounds",
               "pair_bounds_abandoned", "certified_radius", "order", "runs")

# ----------------------------------------------------------------------------- parser
_DESCRIPTION = """\
Estimate the camera's angular velocity omega (rad/s, camera optical frame: x right,
y down, z forward) that maximises the contrast of the motion-compensated event image of
ONE window of events read from EVENTS, over the ball |omega| <= RMAX.

EVENTS is a text file of lines 't x y p' (the Event Camera Dataset's events.txt:
seconds, pixel column, pixel row, polarity 0/1; '#' comments and blank lines are
skipped) or an .npz archive with 1-D arrays t, x, y, p. The whole file is one window;
timestamps are taken relative to the earliest one. x, y are raw sensor pixels
(undistorted with --dist), or, with --undistorted, float pixels of an already
undistorted (pinhole) image."""

_EPILOG = f"""\
methods:
  bnb-continuous  (the default) branch-and-bound on the smooth image (CMBnB1's Gaussian,
                  sigma 1 px, cut at 3 px with zero value and slope); certified (status
                  optimal) when upper_bound <= contrast + max(--tol, --rel-tol * contrast),
                  by default a 1 % relative gap (--tol 0 --rel-tol 0.01); it stops at
                  --time-limit (default {SOLVE_TIME_LIMIT_S:g} s; none when --max-iterations
                  is given) with status time_limit and its gap; --init is an initial
                  incumbent
  bnb             branch-and-bound on the discrete event image (CMBnB2, the paper's),
                  same tolerances and limits
  gd, rw          local ascent of the smooth contrast (CMGD) or the reward (CMRW),
                  started at --init (default 0,0,0); the estimate is clipped onto
                  |omega| <= RMAX; no optimality certificate

undistorted input (--undistorted): x, y are float pixel coordinates of an already
  undistorted pinhole image (e.g. the paper authors' demo data, columns t x y p); the
  camera is --fx --fy --cx --cy --width --height of that image, --dist is refused, and
  every event must lie in [0, width - 1] x [0, height - 1] (a wide lens pushes
  undistorted corners out: give a larger image and shift --cx/--cy by the same margin).

output (--json): one JSON object with the keys
  omega [wx, wy, wz] rad/s; contrast: the value of the method's objective at omega
  ('objective': 'discrete' for bnb, 'continuous' for the others); upper_bound, gap,
  rel_gap (gap / contrast): its certificate (null for gd/rw); certified (status optimal);
  status; iterations; bound_evaluations; n_events (used); n_total (in the file); seconds
  (solver time); method; objective; contrast_discrete, contrast_continuous (both
  contrasts at omega); pair_bounds, pair_bounds_abandoned: pair-coupled bounds computed
  (--pair-radius) and given up at the time limit (0 for a BnB without them, null for
  gd/rw); certified_radius (rad/s): no omega farther than it from the estimate beats it
  by more than the tolerance (0 when certified, null for gd/rw); order (the BnB's search
  order, null for gd/rw); runs (how many runs a resumed search took, null for gd/rw).

long searches: --checkpoint FILE saves the search every --checkpoint-every seconds, at
  the end and on SIGINT/SIGTERM (which end the search: status interrupted); --resume FILE
  continues it (same events, camera and settings, or it is refused saying what differs);
  --progress FILE writes JSON lines (seconds, boxes, bounds, lower, upper, rel_gap,
  certified_radius), and a terminal gets a progress line on stderr; --workers N or
  --scheduler tcp://HOST:PORT bound the boxes on local worker processes or a Dask
  cluster (the same certificate as one process); --order farthest-first shrinks the
  certified radius first.

exit status: 0 solved (also when a limit stopped the search: see status), 2 bad input
or options (one line on stderr), 1 the solver could not run, 130 interrupted by a signal
(the result so far is printed).

example:
  cm-bnb solve events.txt --fx 199.09 --fy 198.83 --cx 132.19 --cy 110.71 \\
      --width 240 --height 180 --dist -0.3684,0.1509,-0.0003,-0.0008,0 \\
      --rmax 6 --max-events 20000 --json
  cm-bnb solve undistorted.txt --undistorted --fx 199.09 --fy 198.83 --cx 132.19 \\
      --cy 110.71 --width 240 --height 180 --rmax 6 --time-limit 10"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``solve`` subcommand: one window from a file."""
    p = add_command(subparsers, "solve", help="solve one window of events read from a file",
                    description=_DESCRIPTION, epilog=_EPILOG, handler=handle)
    p.add_argument("events", metavar="EVENTS", help="events file: text 't x y p' lines or .npz (t, x, y, p)")
    cam = p.add_argument_group("camera (pinhole + plumb_bob distortion, pixels)")
    cam.add_argument("--undistorted", action="store_true",
                     help="x, y are float pixels of an already undistorted (pinhole) image: "
                          "no distortion is applied (not with --dist)")
    add_intrinsics(cam, required=True)
    sol = p.add_argument_group("solver")
    add_setting_options(sol, ("method", "r_max"), required=("r_max",))
    sol.add_argument("--init", metavar="wx,wy,wz", default=None,
                     help="rad/s: BnB initial incumbent, or gd/rw start (default 0,0,0)")
    sol.add_argument("--max-events", type=int, default=None, metavar="N",
                     help="use a uniform random subset of N events (default: all)")
    sol.add_argument("--seed", type=int, default=0, metavar="N",
                     help="seed of the --max-events subset (default 0)")
    add_setting_options(sol, SOLVER_OPTIONS[2:], time_limit_s=SOLVE_TIME_LIMIT_S)
    add_search_options(p.add_argument_group("long searches (bnb, bnb-continuous)"))
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


#: Exit status of a search ended by SIGINT/SIGTERM (its result is printed all the same).
EXIT_INTERRUPTED = 130


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb solve``: print the result (one JSON object with ``--json``)."""
    with LongSearch.from_args(args) as search:
        result = run_solve(args, search)
    print(json.dumps(result, allow_nan=False) if args.json else format_summary(result))
    return EXIT_INTERRUPTED if result["status"] == "interrupted" else 0


def _json_float(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# ----------------------------------------------------------------------------- solving
def run_solve(args: Any, search: LongSearch | None = None) -> dict:
    """Solve one window read from ``args.events``.

    Args:
        args: an ``argparse.Namespace`` (or any object) with attributes ``events`` (path),
            ``fx, fy, cx, cy`` (pixels), ``width, height`` (pixels), ``rmax`` (rad/s), and
            optionally ``dist`` ("k1,k2,p1,p2,k3" or 5 numbers), ``undistorted`` (False:
            ``x, y`` are float pixels of an undistorted image; not with ``dist``), ``tol``
            (default 0), ``rel_tol`` (0.01), ``method`` (one of
            :data:`~cm_bnb_ros.pipeline.solving.METHODS`, default ``"bnb-continuous"``),
            ``init`` ("wx,wy,wz" or 3 numbers), ``max_events``, ``time_limit`` (seconds;
            default :data:`~cm_bnb_ros.tools.options.SOLVE_TIME_LIMIT_S`, or none when
            ``max_iterations`` is given), ``max_iterations`` (BnB boxes, default 1000000),
            ``no_multistart`` (False), ``t_ref`` (``"middle"``), ``seed`` (0), ``order``,
            ``threads``.
        search: the long-search options (checkpoint, resume, progress, workers:
            :class:`~cm_bnb_ros.tools.long_search.LongSearch`, entered); None: none (a
            ``--resume``/``--checkpoint``/``--workers`` given with a local method is refused).

    Returns:
        A JSON-ready dict with exactly the keys :data:`RESULT_KEYS`: ``omega`` (3 floats,
        rad/s), ``contrast`` (the value at ``omega`` of the objective the method optimises,
        named by ``objective``: ``"discrete"`` for ``bnb``, ``"continuous"`` -- the C1
        cut-Gaussian image -- for the others), ``upper_bound``, ``gap`` and ``rel_gap``
        (``gap / |contrast|``) of that objective (None for the local methods, which certify
        nothing), ``certified`` (status ``optimal``: ``upper_bound <= contrast +
        max(tol, rel_tol * contrast)``), ``status``, ``iterations``,
        ``bound_evaluations``, ``n_events`` (used), ``n_total`` (in the file),
        ``seconds`` (solver wall time), ``method``, ``objective``, and both contrasts at
        ``omega``: ``contrast_discrete`` and ``contrast_continuous``.

    Raises:
        ConfigError: a bad option (unknown method, ``rmax <= 0``, negative tolerance, bad
            ``dist``/``init``, ``undistorted`` with ``dist``, ...); a setting of SolveSettings carries its key
            (``cm-bnb`` names it with :data:`~cm_bnb_ros.tools.options.SETTING_OPTIONS`).
        InputError: a bad events file or camera (a non-finite value: its line or index),
            events outside the image (the first one's line or index).
        SolverError: the local solver cannot start (reward overflow).
    """
    from cm_bnb_ros.core.model.camera import CameraModel
    from cm_bnb_ros.core.model.images import continuous_contrast
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.io.ecd import read_event_file
    from cm_bnb_ros.pipeline.solving import bnb_config, solve_problem

    # The whole file is one window: min_events 1 (nothing is skipped).
    settings = settings_from_args(args, time_limit_s=SOLVE_TIME_LIMIT_S, min_events=1)
    t_ref = settings.t_ref
    max_events = opt(args, "max_events")
    if max_events is not None:
        if isinstance(max_events, bool) or not isinstance(max_events, (int, np.integer)) \
                or max_events < 1:
            raise ConfigError(f"--max-events must be a positive integer; got {max_events!r}")
        max_events = int(max_events)
    seed = opt(args, "seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(f"--seed must be an integer; got {seed!r}")
    undistorted = bool(opt(args, "undistorted", False))
    if undistorted and opt(args, "dist") is not None:
        raise ConfigError("--undistorted and --dist exclude each other: --undistorted says the "
                          "events' x, y are pixels of an already undistorted image, so no "
                          "distortion is applied; drop --dist, or drop --undistorted for raw "
                          "sensor pixels")
    dist = parse_floats(opt(args, "dist"), 5, "--dist", "k1,k2,p1,p2,k3") or (0.0,) * 5
    init = parse_floats(opt(args, "init"), 3, "--init", "wx,wy,wz")
    camera = CameraModel(args.fx, args.fy, args.cx, args.cy, args.width, args.height, dist=dist)

    path = Path(args.events)
    t, x, y, _p = read_event_file(path)
    _check_in_image(path, x, y, camera, undistorted)
    problem = Problem.from_events(t, x, y, camera, max_events=max_events, seed=int(seed),
                                  t_ref=t_ref)
    engine = control = None
    if search is not None and settings.is_bnb:
        config = bnb_config(settings)
        control = search.control(problem, config)
        engine = search.engine(problem, config)
    elif search is not None and (search.checkpoint or search.workers or search.scheduler):
        raise ConfigError(f"--checkpoint, --resume, --workers and --scheduler apply to the "
                          f"branch-and-bound methods, not --method {settings.method}")
    res, contrast_d = solve_problem(settings, problem, init, engine=engine, control=control)
    omega = np.asarray(res.omega, np.float64)
    # ``contrast`` and the certificate are of the objective the method optimises (named by
    # ``objective``); both contrasts are given under their own keys as well.
    if res.objective == "discrete":
        contrast_c = continuous_contrast(problem, omega)
    else:
        contrast_c = float(res.contrast)
    rel_gap = math.nan
    if math.isfinite(res.gap):
        rel_gap = (res.gap / abs(res.contrast) if res.contrast != 0
                   else (0.0 if res.gap == 0 else math.inf))
    return {
        "omega": [float(v) for v in omega],
        "contrast": float(res.contrast),
        "upper_bound": _json_float(res.upper_bound),
        "gap": _json_float(res.gap),
        "rel_gap": _json_float(rel_gap),
        "certified": bool(res.status.certified),
        "status": str(res.status),
        "iterations": int(res.iterations),
        "bound_evaluations": int(res.bound_evaluations),
        "n_events": int(res.n_events),
        "n_total": int(res.n_total),
        "seconds": float(res.seconds),
        "method": settings.method,
        "objective": str(res.objective),
        "contrast_discrete": float(contrast_d),
        "contrast_continuous": float(contrast_c),
        "pair_bounds": _json_count(res.extra.get("pair_bounds")),
        "pair_bounds_abandoned": _json_count(res.extra.get("pair_bounds_abandoned")),
        "certified_radius": (_json_float(res.extra["certified_radius"])
                             if "certified_radius" in res.extra else None),
        "order": res.extra.get("order"),
        "runs": _json_count(res.extra.get("runs")),
    }


def _json_count(v: Any) -> int | None:
    return None if v is None else int(v)


def _check_in_image(path: Path, x: np.ndarray, y: np.ndarray, camera: Any,
                    undistorted: bool = False) -> None:
    """Report events outside the image with the file's line number (text) or index (npz).

    Args:
        path: the events file.
        x, y: (N,) pixel coordinates (int64 or float64).
        camera: its ``width`` and ``height`` (pixels) bound them: ``0 <= x <= width - 1``,
            ``0 <= y <= height - 1``.
        undistorted: the coordinates are of an undistorted image (the message says how
            to make room for them).

    Raises:
        InputError: an event outside, naming the first one's line (text) or index (npz).
    """
    from cm_bnb_ros.io.ecd import is_npz_file
    from cm_bnb_ros.io.text_tables import line_of_row

    w, h = camera.width, camera.height
    bad = (x < 0) | (x > w - 1) | (y < 0) | (y > h - 1)
    if not bad.any():
        return
    i = int(np.flatnonzero(bad)[0])
    lineno = None if is_npz_file(path) else line_of_row(path, i)
    where = f"line {lineno}" if lineno is not None else f"event index {i}"
    hint = ("undistorted coordinates can leave the sensor's frame: give a larger "
            "--width/--height and shift --cx/--cy by the same margin, or drop those events"
            if undistorted else "check --width/--height")
    raise InputError(
        f"{path}: {int(bad.sum())} event(s) lie outside the {w}x{h} image (x must be in "
        f"[0, {w - 1}], y in [0, {h - 1}]); first at {where}: x={x[i]:g}, y={y[i]:g}; {hint}")


def format_summary(result: dict) -> str:
    """A short human-readable rendering of a :func:`run_solve` result."""
    w = result["omega"]
    norm = math.sqrt(sum(v * v for v in w))

    def num(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.6g}"

    lines = [
        f"method     {result['method']} ({result['objective']} objective), "
        f"{result['n_events']} of {result['n_total']} events",
        f"omega      [{w[0]:+.6f}, {w[1]:+.6f}, {w[2]:+.6f}] rad/s  (|omega| = {norm:.6f})",
        f"contrast   {result['contrast']:.6g} ({result['objective']}; discrete "
        f"{result['contrast_discrete']:.6g}, continuous {result['contrast_continuous']:.6g})",
    ]
    if result["upper_bound"] is None:
        lines.append("bound      none (local method: no optimality certificate)")
    else:
        rel = result["rel_gap"]
        lines.append(f"bound      {num(result['upper_bound'])} (gap {num(result['gap'])}, "
                     f"relative {'n/a' if rel is None else f'{100 * rel:.3g} %'}, "
                     f"{result['objective']} objective; "
                     f"{'certified' if result['certified'] else 'NOT certified'})")
    radius = result.get("certified_radius")
    if radius is not None:
        lines.append(f"radius     {radius:.4g} rad/s: no omega farther than this from the "
                     "estimate beats it by more than the tolerance")
    lines.append(f"status     {result['status']}: {result['iterations']} iterations, "
                 f"{result['bound_evaluations']} bound evaluations, {result['seconds']:.3f} s")
    if result.get("pair_bounds"):
        lines.append(f"pairs      {result['pair_bounds']} pair-coupled bounds "
                     f"({result['pair_bounds_abandoned']} given up at the time limit)")
    return "\n".join(lines)
