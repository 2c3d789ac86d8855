"""The ``cm-bnb`` command line (entry point :func:`main`).

Subcommands, each a module holding its work and, except for ``estimate`` and ``evaluate``
(whose parsers and handlers are in this module), its parser (``add_parser(subparsers)``)
and its handler (``handle(args) -> exit status``: runs it and prints the output):

* ``solve`` -- solve one window of events read from a file (:mod:`cm_bnb_ros.tools.solve`).
* ``simulate`` -- simulate a rotating event camera into a rosbag2 MCAP
  (:mod:`cm_bnb_ros.tools.simulate`).
* ``convert`` -- an Event Camera Dataset window or an event bag into a rosbag2 MCAP
  (:mod:`cm_bnb_ros.tools.convert`).
* ``replay`` -- publish a bag on live ROS 2 topics (:mod:`cm_bnb_ros.tools.replay`).
* ``record`` -- record live topics into MCAP (:mod:`cm_bnb_ros.tools.record`).
* ``estimate`` -- estimate omega in every window of a bag or events.txt
  (:mod:`cm_bnb_ros.tools.estimate`).
* ``evaluate`` -- compare estimates with ground truth, Table 1 / Fig. 5
  (:mod:`cm_bnb_ros.tools.evaluate`).
* ``render`` -- draw one window's motion-compensated event image
  (:mod:`cm_bnb_ros.tools.render`).

The options several commands share, and the value parsers, are in
:mod:`cm_bnb_ros.tools.options`. Adding a subcommand: give its module an ``add_parser``
that builds the parser with :func:`~cm_bnb_ros.tools.options.add_command` (which sets the
handler) and list it in :data:`_SUBCOMMANDS`. Every parser is built on each run (their
value-taking options feed :func:`~cm_bnb_ros.tools.options.join_negative_values`), so
the command modules import only light modules at their top; the solver (numba) and
rclpy are imported by the handlers, and ``--help`` and input errors stay fast.

Errors: a usage error, or any of the package's input/configuration errors
(:class:`~cm_bnb_ros.errors.InputError`, :class:`~cm_bnb_ros.errors.ConfigError`), prints
one line ``cm-bnb <command>: error: <message>`` on stderr and exits with status 2 (a
ConfigError that carries a setting's key names it by its option:
:data:`~cm_bnb_ros.tools.options.SETTING_OPTIONS`); another
:class:`~cm_bnb_ros.errors.CmBnbError` (e.g. a :class:`~cm_bnb_ros.errors.SolverError`)
prints the same kind of line and exits with 1. Anything else is a bug and raises.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from typing import Callable, NoReturn, Sequence

from cm_bnb_ros import __version__
from cm_bnb_ros.errors import CmBnbError, ConfigError, InputError
from cm_bnb_ros.tools import convert, evaluate, record, render, replay, simulate, solve
from cm_bnb_ros.tools.options import (SETTING_OPTIONS, SOLVER_OPTIONS, WINDOW_TIME_LIMIT_S,
                                      add_camera_arguments, add_command, add_setting_options,
                                      add_window_arguments, join_negative_values, value_options)

__all__ = ["PROG", "build_parser", "main", "run_captured"]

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


# ------------------------------------------------------------------ estimate, evaluate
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

_ESTIMATE_EPILOG = f"""\
methods:
  bnb-continuous  (the default) branch-and-bound on the smooth image (CMBnB1's Gaussian,
                  sigma 1 px, cut at 3 px with zero value and slope): certified (status
                  optimal) when upper_bound <= contrast + max(--tol, --rel-tol * contrast),
                  by default a 1 % relative gap (--tol 0 --rel-tol 0.01); a window stops
                  at --time-limit (default {WINDOW_TIME_LIMIT_S:g} s per window; none when
                  --max-iterations is given) with status time_limit and its gap
  bnb             branch-and-bound on the discrete event image (CMBnB2, the paper's),
                  same tolerances and limits
  gd, rw          local ascent of the smooth contrast (CMGD) or the reward (CMRW); no
                  certificate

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
  the counts, how many solved windows are certified and the median and max relative
  gap (upper_bound - contrast) / |contrast| of the method's objective, the windowing
  report (gaps, time resets, late events, capped windows) and the bag read report (bad
  packets skipped, lost packets).

progress: a one-line bar on stderr when it is a terminal; --quiet hides it and the notes.

exit status: 0 done (skipped or failed windows are in the report), 2 bad input or
options (one line on stderr, nothing written), 130 interrupted (OUT kept), 1 other failure.

examples:
  cm-bnb estimate bags/sim_slow_dense.mcap --events-topic /event_camera/events \\
      --method gd --max-events 20000 --out gd.mcap
  cm-bnb estimate bags/sim_steps_rapid.mcap --rmax 36 --max-iterations 20 \\
      --t-ref middle --max-events 5000 --out bnb.mcap --csv bnb.csv"""


def _add_estimate(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``estimate`` subcommand: every window of a recording."""
    p = add_command(subparsers, "estimate",
                    help="estimate omega in every window of a bag or events.txt",
                    description=_ESTIMATE_DESCRIPTION, epilog=_ESTIMATE_EPILOG,
                    handler=_cmd_estimate)
    p.add_argument("input", metavar="BAG", help="bag, dataset folder or events.txt")
    add_camera_arguments(p)
    p.add_argument("--frame-id", metavar="F", default=None,
                   help="frame of the estimates (default: the event messages' frame_id, "
                        "else 'camera')")
    p.add_argument("--skip-bad", action="store_true",
                   help="events.txt: skip bad lines and go on (default: keep the events before "
                        "the first bad line); the lines are reported")
    win = p.add_argument_group("windows")
    add_window_arguments(win)
    sol = p.add_argument_group("solver")
    add_setting_options(sol, SOLVER_OPTIONS + ("min_events",))
    sol.add_argument("--start", choices=("zero", "previous"), default=None,
                     help="warm start from the previous window, or from zero (see below)")
    run = p.add_argument_group("run and output")
    run.add_argument("--workers", type=int, default=None, metavar="N",
                     help="processes solving windows in parallel with --start zero (default: "
                          "the available cores)")
    run.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                     help="solve the windows (--start zero) on this Dask cluster instead of "
                          "local processes (see 'On a cluster' in the README)")
    run.add_argument("--out", required=True, metavar="OUT.mcap", help="results bag to write")
    run.add_argument("--csv", default=None, metavar="OUT.csv", help="also write the records as CSV")
    run.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    run.add_argument("--quiet", action="store_true", help="no progress bar or notes on stderr")
    run.add_argument("--json", action="store_true", help="print the report as one JSON object")
    return p


def _cmd_estimate(args: argparse.Namespace) -> int:
    """Run ``cm-bnb estimate``: print the end-of-run report (also when interrupted)."""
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
CSVs written by 'cm-bnb estimate', or recordings of the rotation_estimator node) with
ground truth, as in the paper's Table 1: for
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

node recordings ('cm-bnb record run.mcap --topics /rotation_estimator/angular_velocity
  /rotation_estimator/certificate /diagnostics' while the node runs): the estimates are
  the TwistStamped messages of --estimate-topic (default /cm_bnb/twist, else the only
  TwistStamped topic that is not the ground truth's), stamped at the window centres; a
  window's certificate (--report-topic; default <the estimates' namespace>/certificate,
  else the only DiagnosticStatus topic) gives its span, status and solver time. Without
  one, a window spans --window seconds around its stamp (default: the certificates'
  window length, else the smallest spacing of the stamps). The table notes the node's
  last /diagnostics counts (windows received, solved, dropped, failed, latency).

--plots DIR writes DIR/omega.png (wx, wy, wz of every method and the ground truth over
time) and DIR/eps.png (eps of every window over time, like the paper's Fig. 5).

exit status: 0 evaluated, 2 bad input (a results file without the estimate topics, no
window inside the ground truth's span, ...), 1 other failure.

example:
  cm-bnb evaluate gd.mcap bnb.mcap --labels CMGD2 CMBnB \\
      --ground-truth bags/sim_steps_rapid.mcap --plots plots/
  cm-bnb evaluate run.mcap --labels node --ground-truth bags/sim_slow_dense.mcap"""


def _add_evaluate(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``evaluate`` subcommand: Table 1 and Fig. 5 against ground truth."""
    p = add_command(subparsers, "evaluate",
                    help="compare estimates with ground truth (Table 1, Fig. 5)",
                    description=_EVALUATE_DESCRIPTION, epilog=_EVALUATE_EPILOG,
                    handler=_cmd_evaluate)
    p.add_argument("results", nargs="+", metavar="RESULTS",
                   help="results bags / .mcap files or .csv files of 'cm-bnb estimate', or "
                        "recordings of the node")
    e = p.add_argument_group("estimates")
    e.add_argument("--estimate-topic", metavar="T", default=None,
                   help="geometry_msgs/TwistStamped topic of the estimates (default: "
                        "/cm_bnb/twist, else the only TwistStamped topic but the ground truth's)")
    e.add_argument("--report-topic", metavar="T", default=None,
                   help="per-window reports: /cm_bnb/report of a results bag, or the node's "
                        "certificates (default: see below)")
    e.add_argument("--window", type=float, default=None, metavar="S",
                   help="node recordings: window length of estimates without a certificate, "
                        "seconds (default: see below)")
    g = p.add_argument_group("ground truth")
    g.add_argument("--ground-truth", required=True, metavar="BAG_OR_TXT",
                   help="a bag, a text file or a dataset folder")
    g.add_argument("--gt-topic", metavar="T", default=None, help="topic of a ground-truth bag")
    g.add_argument("--gt-type", default=None, choices=evaluate.GT_TYPES,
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
    return p


def _cmd_evaluate(args: argparse.Namespace) -> int:
    """Run ``cm-bnb evaluate``: print the table and the plots written (one JSON object with
    ``--json``)."""
    res = evaluate.run_evaluate(args)
    if args.json:
        print(json.dumps(res, allow_nan=False))
    else:
        print(evaluate.format_table(res["methods"], res["ground_truth"]))
        for path in res["plots"]:
            print(f"plot: {path}")
    return EXIT_OK


#: (name, function adding the subcommand's parser), in help order.
_SUBCOMMANDS: tuple[tuple[str, Callable[[argparse._SubParsersAction], argparse.ArgumentParser]], ...] = (
    ("solve", solve.add_parser),
    ("simulate", simulate.add_parser),
    ("convert", convert.add_parser),
    ("replay", replay.add_parser),
    ("record", record.add_parser),
    ("estimate", _add_estimate),
    ("evaluate", _add_evaluate),
    ("render", render.add_parser),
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
    argv = join_negative_values(sys.argv[1:] if argv is None else argv,
                                value_options(list(subparsers.values())))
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
    except ConfigError as exc:
        print(f"{prog}: error: {_one_line(exc.renamed(SETTING_OPTIONS))}", file=sys.stderr)
        return EXIT_USAGE
    except InputError as exc:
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
