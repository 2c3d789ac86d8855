"""The ``cm-bnb`` command line (entry point :func:`main`).

Subcommands, each a module holding its work and, except for ``evaluate`` (whose parser
and handler are in this module), its parser (``add_parser(subparsers)``) and its handler
(``handle(args) -> exit status``: runs it and prints the output):

* ``solve`` -- solve one window of events read from a file (:mod:`cm_bnb_ros.tools.solve`).
* ``simulate`` -- simulate a rotating event camera into a rosbag2 MCAP
  (:mod:`cm_bnb_ros.tools.simulate`).
* ``convert`` -- an Event Camera Dataset window or an event bag into a rosbag2 MCAP
  (:mod:`cm_bnb_ros.tools.convert`).
* ``replay`` -- publish a bag on live ROS 2 topics (:mod:`cm_bnb_ros.tools.replay`).
* ``record`` -- record live topics into MCAP (:mod:`cm_bnb_ros.tools.record`).
* ``estimate`` -- estimate omega in every window of a bag or events.txt
  (:mod:`cm_bnb_ros.tools.estimate`).
* ``certify`` -- certify windows of a recording offline, one long search each, resumable
  (:mod:`cm_bnb_ros.tools.certify`).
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
from cm_bnb_ros.tools import (certify, convert, estimate, evaluate, record, render, replay,
                              simulate, solve)
from cm_bnb_ros.tools.options import (SETTING_OPTIONS, add_command, join_negative_values,
                                      value_options)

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


# ------------------------------------------------------------------------- evaluate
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
    ("estimate", estimate.add_parser),
    ("certify", certify.add_parser),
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
