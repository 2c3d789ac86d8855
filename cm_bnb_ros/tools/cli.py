"""The ``cm-bnb`` command line (entry point :func:`main`).

Subcommands:

* ``solve`` -- solve one window of events read from a file (:mod:`cm_bnb_ros.tools.solve`).
* ``simulate`` -- simulate a rotating event camera into a rosbag2 MCAP
  (:mod:`cm_bnb_ros.tools.simulate`).
* ``replay`` -- publish a bag on live ROS 2 topics (:mod:`cm_bnb_ros.tools.replay`).
* ``record`` -- record live topics into MCAP (:mod:`cm_bnb_ros.tools.record`).
* ``estimate`` -- estimate omega in every window of a bag or events.txt
  (:mod:`cm_bnb_ros.tools.estimate`).
* ``evaluate`` -- compare estimates with ground truth, Table 1 / Fig. 5
  (:mod:`cm_bnb_ros.tools.evaluate`).
* ``render`` -- draw one window's motion-compensated event image
  (:mod:`cm_bnb_ros.tools.render`).

Adding a subcommand: write ``_add_<name>(subparsers)`` that builds its parser and sets
``handler`` (a function ``(args) -> int``) with ``set_defaults``, and list it in
:data:`_SUBCOMMANDS`. Handlers import their heavy modules lazily, so ``--help`` and input
errors stay fast.

Errors: a usage error, or any of the package's input/configuration errors
(:class:`~cm_bnb_ros.errors.InputError`, :class:`~cm_bnb_ros.errors.ConfigError`), prints
one line ``cm-bnb <command>: error: <message>`` on stderr and exits with status 2; another
:class:`~cm_bnb_ros.errors.CmBnbError` (e.g. a :class:`~cm_bnb_ros.errors.SolverError`)
prints the same kind of line and exits with 1. Anything else is a bug and raises.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
from typing import Callable, NoReturn, Sequence

from cm_bnb_ros import __version__
from cm_bnb_ros.errors import CmBnbError, ConfigError, InputError

__all__ = ["PROG", "build_parser", "main"]

PROG = "cm-bnb"
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are ONE line (``<prog>: error: <message>``), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {_one_line(message)} (see '{self.prog} --help')\n")


# A value that starts with '-' and a digit: a negative number ("-1e-3") or a list of
# numbers ("-0.1,0,0"). argparse takes most of these for options ("expected one argument").
_NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def _value_options(parsers: Sequence[argparse.ArgumentParser]) -> set[str]:
    """Long option strings that take a value (not flags) in any of ``parsers``."""
    return {opt for p in parsers for a in p._actions if a.nargs != 0
            for opt in a.option_strings if opt.startswith("--")}


def _join_negative_values(argv: Sequence[str], options: set[str]) -> list[str]:
    """Rewrite ``--init -0.1,0,0`` as ``--init=-0.1,0,0`` (and ``--tol -1e-3`` as
    ``--tol=-1e-3``) for the value-taking ``options``, so argparse reads the value."""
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


# ----------------------------------------------------------------------------- solve
_SOLVE_DESCRIPTION = """\
Estimate the camera's angular velocity omega (rad/s, camera optical frame: x right,
y down, z forward) that maximises the contrast of the motion-compensated event image of
ONE window of events read from EVENTS, over the ball |omega| <= RMAX.

EVENTS is a text file of lines 't x y p' (the Event Camera Dataset's events.txt:
seconds, pixel column, pixel row, polarity 0/1; '#' comments and blank lines are
skipped) or an .npz archive with 1-D arrays t, x, y, p. The whole file is one window;
timestamps are taken relative to the earliest one."""

_SOLVE_EPILOG = """\
methods:
  bnb             branch-and-bound on the discrete event image (CMBnB2), globally
                  optimal to --tol/--rel-tol; --init is an initial incumbent
  bnb-continuous  branch-and-bound on the Gaussian-blurred image (CMBnB1)
  gd, rw          local conjugate gradient on the contrast (CMGD) or the reward (CMRW),
                  started at --init (default 0,0,0); the estimate is clipped onto
                  |omega| <= RMAX; no optimality certificate

output (--json): one JSON object with the keys
  omega [wx, wy, wz] rad/s; contrast: the DISCRETE contrast at omega, whatever the
  method; upper_bound, gap: the certificate of the solver's objective (see 'objective';
  null for gd/rw); status; iterations; bound_evaluations; n_events (used); n_total (in
  the file); seconds (solver time); method; objective ('discrete' or 'continuous').

exit status: 0 solved (also when a limit stopped the search: see status), 2 bad input
or options (one line on stderr), 1 the solver could not run.

example:
  cm-bnb solve events.txt --fx 199.09 --fy 198.83 --cx 132.19 --cy 110.71 \\
      --width 240 --height 180 --dist -0.3684,0.1509,-0.0003,-0.0008,0 \\
      --rmax 6 --max-events 20000 --json"""


def _add_solve(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``solve`` subcommand: one window from a file."""
    p = subparsers.add_parser(
        "solve", help="solve one window of events read from a file",
        description=_SOLVE_DESCRIPTION, epilog=_SOLVE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("events", metavar="EVENTS", help="events file: text 't x y p' lines or .npz (t, x, y, p)")
    cam = p.add_argument_group("camera (pinhole + plumb_bob distortion, pixels)")
    cam.add_argument("--fx", type=float, required=True, metavar="F", help="focal length x")
    cam.add_argument("--fy", type=float, required=True, metavar="F", help="focal length y")
    cam.add_argument("--cx", type=float, required=True, metavar="F", help="principal point x")
    cam.add_argument("--cy", type=float, required=True, metavar="F", help="principal point y")
    cam.add_argument("--width", type=int, required=True, metavar="W", help="image width")
    cam.add_argument("--height", type=int, required=True, metavar="H", help="image height")
    cam.add_argument("--dist", metavar="k1,k2,p1,p2,k3", default=None,
                     help="plumb_bob distortion of the raw pixels (default: none)")
    sol = p.add_argument_group("solver")
    sol.add_argument("--rmax", type=float, required=True, metavar="R",
                     help="radius of the search ball |omega| <= R, rad/s (> 0)")
    sol.add_argument("--method", choices=("bnb", "bnb-continuous", "gd", "rw"), default="bnb",
                     help="bnb (default): discrete BnB; bnb-continuous; gd, rw: local baselines")
    sol.add_argument("--init", metavar="wx,wy,wz", default=None,
                     help="rad/s: BnB initial incumbent, or gd/rw start (default 0,0,0)")
    sol.add_argument("--max-events", type=int, default=None, metavar="N",
                     help="use a uniform random subset of N events (default: all)")
    sol.add_argument("--seed", type=int, default=0, metavar="N",
                     help="seed of the --max-events subset (default 0)")
    _add_bnb_arguments(sol, per="")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(handler=_cmd_solve, command_prog=p.prog)
    return p


def _cmd_solve(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.solve import format_summary, run_solve

    result = run_solve(args)
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(format_summary(result))
    return EXIT_OK


# -------------------------------------------------------------------------- simulate
_SIMULATE_DESCRIPTION = """\
Simulate an event camera rotating about its optical centre, with a known time-varying
angular velocity, inside a photographic scene on a sphere, and write a rosbag2 MCAP
(OUT.mcap: one file; any other name: a rosbag2 folder) with the events
(/event_camera/events evt3 EventPacket and/or /dvs/events dvs_msgs), /imu, the
ground-truth angular velocity /ground_truth/twist (rad/s, camera optical frame, 200 Hz),
/camera_info (1 Hz) and /sim/info (the parameters as JSON). Deterministic given --seed.
The sensor is the DAVIS240C with its lens distortion (scaled to --width x --height)."""

_SIMULATE_EPILOG = """\
profiles (peak |omega| = --peak-rate): slow (default 60 deg/s) and fast (300 deg/s):
  sums of sinusoids per axis; pan / tilt / roll: constant about +y / +x / +z (60 deg/s);
  steps: random rates held 200 ms with 20 ms ramps (120 deg/s).
textures: dense (a photo, mirrored around the sphere), sparse (the photo as a few
  large dark/bright shapes), or the path of an image file.

exit status: 0 written, 2 bad options (one line on stderr), 1 the bag could not be written.

example:
  cm-bnb simulate bags/sim_slow_dense.mcap --duration 1 --profile slow --texture dense \\
      --encoding evt3 --seed 1"""


def _add_simulate(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``simulate`` subcommand: write a simulated recording."""
    p = subparsers.add_parser(
        "simulate", help="simulate a rotating event camera and write a rosbag2 MCAP",
        description=_SIMULATE_DESCRIPTION, epilog=_SIMULATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", metavar="OUT", help="output bag: OUT.mcap (one file) or a folder name")
    m = p.add_argument_group("motion and scene")
    m.add_argument("--duration", type=float, default=1.0, metavar="S",
                   help="seconds to simulate (default 1)")
    m.add_argument("--profile", choices=("slow", "fast", "pan", "tilt", "roll", "steps"),
                   default="slow", help="angular velocity profile (default slow)")
    m.add_argument("--peak-rate", type=float, default=None, metavar="DEG_S",
                   help="peak |omega|, deg/s (default: the profile's)")
    m.add_argument("--texture", default="dense", metavar="dense|sparse|IMAGE",
                   help="scene texture (default dense)")
    m.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    m.add_argument("--start", type=float, default=1.0, metavar="S",
                   help="clock time of the first instant, seconds (default 1)")
    s = p.add_argument_group("sensor")
    s.add_argument("--width", type=int, default=240, metavar="W", help="pixels (default 240)")
    s.add_argument("--height", type=int, default=180, metavar="H", help="pixels (default 180)")
    s.add_argument("--threshold", default="0.2", metavar="C[,C-]",
                   help="contrast threshold(s) C+ (and C-), log intensity (default 0.2)")
    s.add_argument("--threshold-noise", type=float, default=0.03, metavar="SIGMA",
                   help="per-pixel threshold sigma (default 0.03)")
    s.add_argument("--refractory-us", type=float, default=100.0, metavar="US",
                   help="refractory period, microseconds (default 100)")
    s.add_argument("--noise-rate", type=float, default=0.2, metavar="HZ",
                   help="background events per pixel per second (default 0.2)")
    s.add_argument("--hot-pixels", type=int, default=3, metavar="N",
                   help="number of hot pixels (default 3)")
    s.add_argument("--hot-pixel-rate", type=float, default=300.0, metavar="HZ",
                   help="events per second of each hot pixel (default 300)")
    s.add_argument("--max-step-px", type=float, default=0.5, metavar="PX",
                   help="largest image motion per simulation step, pixels (default 0.5)")
    i = p.add_argument_group("IMU and ground truth")
    i.add_argument("--imu-rate", type=float, default=1000.0, metavar="HZ", help="default 1000")
    i.add_argument("--gyro-noise", type=float, default=0.005, metavar="RAD_S",
                   help="gyro noise sigma per sample (default 0.005)")
    i.add_argument("--gyro-bias", type=float, default=0.01, metavar="RAD_S",
                   help="sigma of the constant gyro bias (default 0.01)")
    i.add_argument("--gt-rate", type=float, default=200.0, metavar="HZ", help="default 200")
    o = p.add_argument_group("output")
    o.add_argument("--encoding", choices=("evt3", "dvs", "both"), default="evt3",
                   help="event messages: evt3 EventPacket, dvs_msgs EventArray or both "
                        "(default evt3)")
    o.add_argument("--packet-ms", type=float, default=4.0, metavar="MS",
                   help="event packet length, ms (default 4)")
    o.add_argument("--no-compress", action="store_true", help="do not zstd-compress MCAP chunks")
    o.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(handler=_cmd_simulate, command_prog=p.prog)
    return p


def _cmd_simulate(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.simulate import format_summary, run_simulate

    summary = run_simulate(args)
    print(json.dumps(summary) if args.json else format_summary(summary))
    return EXIT_OK


# ----------------------------------------------------------------------------- replay / record
_REPLAY_DESCRIPTION = """\
Publish the messages of BAG (rosbag2 folder, .mcap, .db3 or ROS 1 .bag) on live ROS 2
topics, with their original types, in bag order, at their original spacing divided by
--rate. rosbag2/MCAP messages are published as their serialised bytes (nothing is
converted); ROS 1 messages are converted to ROS 2. QoS: the bag's recorded profile, else
BEST_EFFORT KeepLast(1000) for event topics (like the drivers) and RELIABLE for others."""


def _add_replay(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``replay`` subcommand: publish a bag on live topics."""
    p = subparsers.add_parser(
        "replay", help="publish a bag's messages on live ROS 2 topics",
        description=_REPLAY_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 done (or interrupted), 2 bad options or bag, 1 other failure")
    p.add_argument("bag", metavar="BAG", help="the recording")
    p.add_argument("--topics", nargs="+", default=[], metavar="TOPIC",
                   help="topics to publish (default: all)")
    p.add_argument("--rate", type=float, default=1.0, metavar="R",
                   help="speed factor: 2 plays twice as fast (default 1)")
    p.add_argument("--start-delay", type=float, default=0.0, metavar="S",
                   help="seconds to wait before the first message (default 0)")
    p.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                   help="first wait until N subscribers match the --wait-topic (default 0)")
    p.add_argument("--wait-topic", default="", metavar="TOPIC",
                   help="topic of --wait-subscribers (default: the first replayed topic)")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                   help="give up waiting for subscribers after S seconds (default 30)")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW",
                   help="publish topic OLD as NEW")
    p.add_argument("--limit", type=int, default=0, metavar="N",
                   help="stop after N messages (default: all)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    p.set_defaults(handler=_cmd_replay, command_prog=p.prog)
    return p


def _cmd_replay(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.replay import ReplayOptions, parse_remaps, run_replay

    rep = run_replay(ReplayOptions(
        bag=args.bag, topics=tuple(args.topics), rate=args.rate, start_delay_s=args.start_delay,
        wait_subscribers=args.wait_subscribers, wait_topic=args.wait_topic,
        wait_timeout_s=args.wait_timeout, remap=parse_remaps(args.remap), limit=args.limit,
        quiet=args.quiet))
    if args.json:
        print(json.dumps({"counts": rep.counts, "total": rep.total, "seconds": rep.seconds,
                          "interrupted": rep.interrupted}))
    return EXIT_OK


_RECORD_DESCRIPTION = """\
Record live ROS 2 topics into an MCAP recording (rosbags' rosbag2 writer). OUT ending in
.mcap is one self-contained MCAP file; any other OUT is a rosbag2 folder (metadata.yaml
and OUT/OUT.mcap). Each topic is subscribed when its first publisher appears, with its
published type and a QoS adapted to the publishers. Stops on SIGINT/SIGTERM, after
--duration or after --max-messages, then closes the bag and prints a summary."""


def _add_record(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``record`` subcommand: record live topics to MCAP."""
    p = subparsers.add_parser(
        "record", help="record live ROS 2 topics into an MCAP recording",
        description=_RECORD_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 recorded, 2 bad options (OUT exists, ...), 1 other failure")
    p.add_argument("out", metavar="OUT", help="OUT.mcap (one file) or a bag folder; must not exist")
    p.add_argument("--topics", nargs="+", required=True, metavar="TOPIC", help="topics to record")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (default: on SIGINT/SIGTERM)")
    p.add_argument("--max-messages", type=int, default=0, metavar="N",
                   help="stop after N messages in all (default: no limit)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    p.set_defaults(handler=_cmd_record, command_prog=p.prog)
    return p


def _cmd_record(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.record import RecordOptions, run_record

    rep = run_record(RecordOptions(out=args.out, topics=tuple(args.topics),
                                   duration_s=args.duration, max_messages=args.max_messages,
                                   quiet=args.quiet))
    if args.json:
        print(json.dumps({"path": rep.path, "counts": rep.counts, "types": rep.types,
                          "total": rep.total, "seconds": rep.seconds}))
    return EXIT_OK


# ----------------------------------------------------------- estimate / evaluate / render
def _add_camera_arguments(p: argparse.ArgumentParser) -> None:
    """Input and calibration options shared by ``estimate`` and ``render``."""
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


def _add_bnb_arguments(g: argparse._ArgumentGroup, per: str) -> None:
    """The BnB options shared by ``solve`` (``per=""``) and the window commands
    (``per=" per window"``): tolerances, budgets, multistart and the reference time."""
    g.add_argument("--tol", type=float, default=1e-3, metavar="T",
                   help="BnB absolute tolerance on the contrast (default 1e-3)")
    g.add_argument("--rel-tol", type=float, default=0.0, metavar="T",
                   help="BnB relative tolerance: the effective one is max(tol, rel_tol * "
                        "contrast) (default 0)")
    g.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help=f"BnB time limit{per}, seconds (default: none); the best estimate so "
                        "far is kept, status time_limit")
    g.add_argument("--max-iterations", type=int, default=1_000_000, metavar="N",
                   help=f"BnB budget{per}: boxes expanded at most (default 1000000); the best "
                        "estimate so far is kept, status iteration_limit (unlike --time-limit, "
                        "the same result on every machine)")
    g.add_argument("--no-multistart", action="store_true",
                   help="BnB: skip the multistart heuristic (ascents from the best points of a "
                        "coarse grid over the ball; ~1.7 s per 5000-event window); faster, same "
                        "certificate, but under a small budget only the basin of omega = 0")
    g.add_argument("--t-ref", choices=("start", "middle"), default="start",
                   help="reference time of the warp: the window start (default, the paper's) "
                        "or its middle (half the motion per box: a much faster BnB; the image "
                        "and its optimum are those at the middle time)")


def _add_solver_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--rmax", type=float, default=None, metavar="R",
                   help="BnB: radius of the searched ball |omega| <= R, rad/s (required); "
                        "gd/rw: the estimate is clipped onto it (default: no clipping)")
    _add_bnb_arguments(g, per=" per window")
    g.add_argument("--min-events", type=int, default=10, metavar="N",
                   help="windows with fewer events are not solved: status skipped (default 10)")


def _add_window_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--window", type=float, default=0.01, metavar="S",
                   help="window length, seconds (default 0.01, the paper's 10 ms)")
    g.add_argument("--max-events", type=int, default=None, metavar="N",
                   help="cap each window at N events, a uniform random subset (default: all)")
    g.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the --max-events subsets; window k uses seed + k (default 0)")


_ESTIMATE_DESCRIPTION = """\
Estimate the camera's angular velocity (rad/s, camera optical frame) in every window of
a recording, and write one estimate per window to a results bag (and a CSV).

BAG is a ROS 1 .bag, a rosbag2 folder, an .mcap or .db3 file with an event topic
(event_camera_msgs/EventPacket: evt3, libcaer_cmp, libcaer, mono; dvs_msgs/EventArray;
event_array_msgs/EventArray), or the Event Camera Dataset's text form: a folder with
events.txt and calib.txt, or an events.txt (the calib.txt beside it is used unless a
calibration is given). Packets that cannot be decoded are skipped and reported.

The events are cut into windows of --window seconds (slots without events are skipped;
the last, partial window ends at its latest event). Each window is solved by --method:
a window with fewer than --min-events events, or one the solver fails on, is written as
a record with status 'skipped' or 'error' (omega NaN) and listed in the report."""

_ESTIMATE_EPILOG = """\
methods:
  bnb             branch-and-bound on the discrete event image (CMBnB2): globally optimal
                  to --tol/--rel-tol unless --time-limit stops it (status time_limit)
  bnb-continuous  branch-and-bound on the Gaussian-blurred image (CMBnB1)
  gd, rw          local conjugate gradient on the contrast (CMGD) or the reward (CMRW)

--start (default: previous for gd/rw, zero for bnb/bnb-continuous):
  previous  gd/rw start from the previous window's estimate (the paper's CMGD2/CMRW2);
            BnB uses it as an initial incumbent (it only speeds the search up, or, under
            a time limit, seeds it). Inherently SEQUENTIAL: the windows are solved one
            after the other in this process and --workers is not used.
  zero      every window starts from omega = 0 (CMGD1/CMRW1; plain CMBnB): windows are
            independent and solved in parallel by --workers processes (default: one per
            available core, at most the number of windows; never more than the cores).

output: OUT.mcap is one MCAP file (ros2 bag play / info read it) with the topics
  /cm_bnb/twist   geometry_msgs/TwistStamped: omega at the window centre
  /cm_bnb/report  diagnostic_msgs/DiagnosticStatus: every field of the record (window
                  span, contrast, upper_bound, gap, status, iterations, events, seconds)
  (any other OUT is a rosbag2 folder). Records are written in window order as they are
  done: after Ctrl-C OUT holds every finished window; a run killed outright leaves the
  folder OUT.partial ('cm-bnb evaluate --allow-partial' reads it). --csv writes the
  same records as CSV. The end-of-run report (stdout; --json: one JSON object) gives
  the counts, the windowing report (gaps, time resets, late events, capped windows) and
  the bag read report (bad packets skipped, lost packets).

progress: a one-line bar on stderr when it is a terminal; --quiet hides it and the notes.

exit status: 0 done (skipped or failed windows are in the report), 2 bad input or
options (one line on stderr, nothing written), 130 interrupted (OUT kept), 1 other failure.

examples:
  cm-bnb estimate bags/sim_slow_dense.mcap --events-topic /event_camera/events \\
      --method gd --max-events 20000 --out gd.mcap
  cm-bnb estimate ../shared/data/real/stppp_dynamic_rotation --method bnb --rmax 10 \\
      --time-limit 10 --t-ref middle --out bnb.mcap --csv bnb.csv"""


def _add_estimate(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``estimate`` subcommand: every window of a recording."""
    p = subparsers.add_parser(
        "estimate", help="estimate omega in every window of a bag or events.txt",
        description=_ESTIMATE_DESCRIPTION, epilog=_ESTIMATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="BAG", help="bag, dataset folder or events.txt")
    _add_camera_arguments(p)
    p.add_argument("--frame-id", metavar="F", default=None,
                   help="frame of the estimates (default: the event messages' frame_id, "
                        "else 'camera')")
    win = p.add_argument_group("windows")
    _add_window_arguments(win)
    sol = p.add_argument_group("solver")
    sol.add_argument("--method", choices=("bnb", "bnb-continuous", "gd", "rw"), required=True,
                     help="bnb, bnb-continuous, gd or rw (see below)")
    _add_solver_arguments(sol)
    sol.add_argument("--start", choices=("zero", "previous"), default=None,
                     help="warm start from the previous window, or from zero (see below)")
    run = p.add_argument_group("run and output")
    run.add_argument("--workers", type=int, default=None, metavar="N",
                     help="processes solving windows in parallel with --start zero (default: "
                          "the available cores)")
    run.add_argument("--out", required=True, metavar="OUT.mcap", help="results bag to write")
    run.add_argument("--csv", default=None, metavar="OUT.csv", help="also write the records as CSV")
    run.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    run.add_argument("--quiet", action="store_true", help="no progress bar or notes on stderr")
    run.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(handler=_cmd_estimate, command_prog=p.prog)
    return p


def _cmd_estimate(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.estimate import EstimateInterrupted, format_summary, run_estimate

    try:
        summary = run_estimate(args)
    except EstimateInterrupted as exc:
        print(json.dumps(exc.summary) if args.json else format_summary(exc.summary), flush=True)
        raise KeyboardInterrupt from None
    print(json.dumps(summary) if args.json else format_summary(summary))
    return EXIT_OK


_EVALUATE_DESCRIPTION = """\
Compare the estimates of one or more results files (one method each: results bags or
CSVs written by 'cm-bnb estimate') with ground truth, as in the paper's Table 1: for
every solved window, the ground-truth angular velocity averaged over the window is
compared with the estimate by eps = |w_gt - w| and phi = ||w_gt| - |w||; the table gives
AVG and SD (N - 1) of both in deg/s per method, the number N of windows, the mean solver
time per window and the windows left out (skipped or failed, or not inside the ground
truth's time span)."""

_EVALUATE_EPILOG = """\
ground truth (--gt-type; default: guessed):
  twist            geometry_msgs/TwistStamped topic of a bag (twist.angular; e.g. the
                   simulator's /ground_truth/twist)
  imu              sensor_msgs/Imu topic (angular_velocity)
  pose             geometry_msgs/PoseStamped topic (orientations differenced over
                   --pose-step samples)
  omega-txt        text lines 't wx wy wz' (s, rad/s), e.g. gt_omega_window.txt
  imu-txt          the dataset's imu.txt (gyro columns)
  groundtruth-txt  the dataset's groundtruth.txt (poses, differenced over --pose-step)
  A bag without --gt-topic uses its only TwistStamped topic, else PoseStamped, else Imu;
  a text file is told by its name (imu.txt, groundtruth.txt) or its column count; a
  dataset folder uses groundtruth.txt, else gt_omega_window.txt, else imu.txt.
  --time-offset is added to the ground-truth stamps; --R-cam-gt rotates its vectors into
  the camera frame (w_cam = R w_gt).

--plots DIR writes DIR/omega.png (wx, wy, wz of every method and the ground truth over
time) and DIR/eps.png (eps of every window over time, like the paper's Fig. 5).

exit status: 0 evaluated, 2 bad input (a results file without the estimate topics, no
window inside the ground truth's span, ...), 1 other failure.

example:
  cm-bnb evaluate gd.mcap bnb.mcap --labels CMGD2 CMBnB \\
      --ground-truth ../shared/data/real/stppp_dynamic_rotation/gt_omega_window.txt \\
      --plots plots/"""


def _add_evaluate(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``evaluate`` subcommand: Table 1 and Fig. 5 against ground truth."""
    p = subparsers.add_parser(
        "evaluate", help="compare estimates with ground truth (Table 1, Fig. 5)",
        description=_EVALUATE_DESCRIPTION, epilog=_EVALUATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", nargs="+", metavar="RESULTS",
                   help="results bags / .mcap files or .csv files of 'cm-bnb estimate'")
    g = p.add_argument_group("ground truth")
    g.add_argument("--ground-truth", required=True, metavar="BAG_OR_TXT",
                   help="a bag, a text file or a dataset folder")
    g.add_argument("--gt-topic", metavar="T", default=None, help="topic of a ground-truth bag")
    g.add_argument("--gt-type", default=None,
                   choices=("twist", "imu", "pose", "omega-txt", "imu-txt", "groundtruth-txt"),
                   help="kind of ground truth (default: guessed, see below)")
    g.add_argument("--gt-stamp", choices=("header", "bag"), default="header",
                   help="bag ground truth: time of a message = its header stamp (default) or "
                        "its recording time")
    g.add_argument("--pose-step", type=int, default=2, metavar="N",
                   help="poses: difference over N samples (default 2: central difference)")
    g.add_argument("--time-offset", type=float, default=0.0, metavar="S",
                   help="seconds added to the ground-truth stamps (default 0)")
    g.add_argument("--R-cam-gt", dest="R_cam_gt", default=None, metavar="r11,...,r33",
                   help="9 comma-separated numbers, row-major: rotation of ground-truth "
                        "vectors into the camera frame (default: identity)")
    o = p.add_argument_group("output")
    o.add_argument("--labels", nargs="+", default=None, metavar="LABEL",
                   help="one name per results file (default: their methods)")
    o.add_argument("--plots", default=None, metavar="DIR", help="write omega.png and eps.png here")
    o.add_argument("--allow-partial", action="store_true",
                   help="read results bags left unclosed by a killed run")
    o.add_argument("--json", action="store_true", help="print the table as one JSON object")
    p.set_defaults(handler=_cmd_evaluate, command_prog=p.prog)
    return p


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.evaluate import format_table, run_evaluate

    res = run_evaluate(args)
    if args.json:
        print(json.dumps(res, allow_nan=False))
    else:
        print(format_table(res["methods"], res["ground_truth"]))
        for path in res["plots"]:
            print(f"plot: {path}")
    return EXIT_OK


_RENDER_DESCRIPTION = """\
Draw the motion-compensated discrete event image (events per pixel) of one window,
warped by --omega or by the estimate of --method, beside the image of the same events at
omega = 0, with omega and the contrast in each title (the paper's Figs. 1 and 4).
EVENTS_OR_BAG and the camera options are those of 'cm-bnb estimate'. The window is the
--window-index'th window 'cm-bnb estimate' cuts with the same --window (default 0), or
the --window seconds from --start seconds after the first event."""

_RENDER_EPILOG = """\
The PNG is (2 W s + 30) x (H s + 60) pixels for a W x H camera drawn at scale s
(--scale; default: the smallest integer with W s >= 320).

exit status: 0 written, 2 bad input or options (e.g. a window out of range), 1 other.

example:
  cm-bnb render ../shared/data/real/stppp_dynamic_rotation --window-index 0 \\
      --method gd --out docs/render_dynamic.png"""


def _add_render(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``render`` subcommand: the event image of one window."""
    p = subparsers.add_parser(
        "render", help="draw one window's motion-compensated event image (PNG)",
        description=_RENDER_DESCRIPTION, epilog=_RENDER_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="EVENTS_OR_BAG", help="bag, dataset folder or events.txt")
    _add_camera_arguments(p)
    win = p.add_argument_group("window")
    win.add_argument("--window-index", type=int, default=None, metavar="K",
                     help="the K-th window (0-based; default 0)")
    win.add_argument("--start", type=float, default=None, metavar="S",
                     help="or: the window starting S seconds after the first event")
    _add_window_arguments(win)
    sol = p.add_argument_group("omega (one of --omega, --method)")
    sol.add_argument("--omega", metavar="wx,wy,wz", default=None, help="rad/s, camera frame")
    sol.add_argument("--method", choices=("bnb", "bnb-continuous", "gd", "rw"), default=None,
                     help="estimate omega with this method (options as 'cm-bnb estimate')")
    sol.add_argument("--init", metavar="wx,wy,wz", default=None,
                     help="gd/rw start or BnB initial incumbent, rad/s (default 0)")
    _add_solver_arguments(sol)
    o = p.add_argument_group("output")
    o.add_argument("--out", required=True, metavar="IMAGE.png", help="the PNG to write")
    o.add_argument("--scale", type=int, default=None, metavar="S",
                   help="screen pixels per event-image pixel (default: auto)")
    o.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=_cmd_render, command_prog=p.prog)
    return p


def _cmd_render(args: argparse.Namespace) -> int:
    from cm_bnb_ros.tools.render import format_summary, run_render

    res = run_render(args)
    print(json.dumps(res, allow_nan=False) if args.json else format_summary(res))
    return EXIT_OK


#: (name, function adding the subcommand's parser), in help order. Later subcommands
#: (estimate, evaluate, replay, simulate, render) are added here.
_SUBCOMMANDS: tuple[tuple[str, Callable[[argparse._SubParsersAction], argparse.ArgumentParser]], ...] = (
    ("solve", _add_solve),
    ("simulate", _add_simulate),
    ("replay", _add_replay),
    ("record", _add_record),
    ("estimate", _add_estimate),
    ("evaluate", _add_evaluate),
    ("render", _add_render),
)


# ----------------------------------------------------------------------------- main
def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The top-level parser and the subcommands' parsers by name."""
    parser = _Parser(
        prog=PROG,
        description="Event-camera angular velocity by globally optimal contrast maximisation "
                    "(branch-and-bound).")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    subparsers = {name: add(sub) for name, add in _SUBCOMMANDS}
    return parser, subparsers


def _exit_code(exc: SystemExit) -> int:
    if exc.code is None:
        return EXIT_OK
    return exc.code if isinstance(exc.code, int) else EXIT_USAGE


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``cm-bnb`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    parser, subparsers = build_parser()
    argv = _join_negative_values(sys.argv[1:] if argv is None else argv,
                                 _value_options(list(subparsers.values())))
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # report unknown options against the subcommand, not the top level
            subparsers.get(getattr(args, "command", None), parser).error(
                f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # usage errors, --help, --version
        return _exit_code(exc)
    prog = getattr(args, "command_prog", PROG)
    try:
        return args.handler(args)
    except (InputError, ConfigError) as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except CmBnbError as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def run_captured(argv: Sequence[str]) -> tuple[int, str, str]:
    """Run ``cm-bnb`` in this process with ``argv`` (any objects; ``str`` is applied),
    capturing its output: ``(exit status, stdout, stderr)``. For scripts and tests."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


if __name__ == "__main__":
    raise SystemExit(main())
