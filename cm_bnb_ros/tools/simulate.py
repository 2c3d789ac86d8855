"""``cm-bnb simulate``: simulate a rotating event camera and write a rosbag2 MCAP.

:func:`run_simulate` turns the parsed options into a
:class:`~cm_bnb_ros.sim.simulator.SimConfig`, runs
:func:`~cm_bnb_ros.sim.simulator.simulate`, writes the bag with
:func:`~cm_bnb_ros.sim.writer.write_bag` and returns a JSON-ready summary;
:func:`format_summary` renders it as one line; :func:`add_parser` builds the subcommand's
options and :func:`handle` runs it and prints the summary. Bad options raise
:class:`~cm_bnb_ros.errors.ConfigError` (exit status 2) before anything is simulated.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.tools.options import add_command

__all__ = ["add_parser", "handle", "run_simulate", "format_summary", "parse_threshold",
           "SUMMARY_KEYS"]

#: Keys of the summary (the ``--json`` object), in output order.
SUMMARY_KEYS = ("path", "bytes", "events", "duration", "rate", "encoding", "messages",
                "profile", "peak_rate_deg", "texture", "width", "height", "seed",
                "seconds")


# ----------------------------------------------------------------------------- parser
_DESCRIPTION = """\
Simulate an event camera rotating about its optical centre, with a known time-varying
angular velocity, inside a photographic scene on a sphere, and write a rosbag2 MCAP
(OUT.mcap: one file; any other name: a rosbag2 folder) with the events
(/event_camera/events evt3 EventPacket and/or /dvs/events dvs_msgs), /imu, the
ground-truth angular velocity /ground_truth/twist (rad/s, camera optical frame, 200 Hz),
/camera_info (1 Hz) and /sim/info (the parameters as JSON). Deterministic given --seed.
The sensor is the DAVIS240C with its lens distortion (scaled to --width x --height)."""

_EPILOG = """\
profiles (peak |omega| = --peak-rate): slow (default 60 deg/s) and fast (300 deg/s):
  sums of sinusoids per axis; pan / tilt / roll: constant about +y / +x / +z (60 deg/s);
  steps: random rates held 200 ms with 20 ms ramps (120 deg/s).
textures: dense (a photo, mirrored around the sphere), sparse (the photo as a few
  large dark/bright shapes), or the path of an image file.

exit status: 0 written, 2 bad options (one line on stderr), 1 the bag could not be written.

example:
  cm-bnb simulate bags/sim_slow_dense.mcap --duration 1 --profile slow --texture dense \\
      --encoding evt3 --seed 1"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``simulate`` subcommand: write a simulated recording."""
    p = add_command(subparsers, "simulate",
                    help="simulate a rotating event camera and write a rosbag2 MCAP",
                    description=_DESCRIPTION, epilog=_EPILOG, handler=handle)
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
    return p


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb simulate``: print the summary (one JSON object with ``--json``)."""
    summary = run_simulate(args)
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


# ---------------------------------------------------------------------------- running
def parse_threshold(text: str) -> tuple[float, float]:
    """``"C"`` or ``"C+,C-"`` -> (C+, C-), each a finite number > 0.

    Raises:
        ConfigError: anything else.
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(f"--threshold must be C or C+,C- (log-intensity contrast, > 0); "
                          f"got {text!r}") from None
    if len(vals) not in (1, 2) or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ConfigError(f"--threshold must be C or C+,C- with each > 0; got {text!r}")
    return (vals[0], vals[-1])


def _texture(spec: str) -> str:
    from cm_bnb_ros.sim.scene import SCENES

    if spec in SCENES:
        return spec
    p = Path(spec).expanduser()
    if not p.is_file():
        raise ConfigError(f"--texture must be {', '.join(SCENES)} or an image file; {spec!r} "
                          "is neither")
    return str(p)


def run_simulate(args: argparse.Namespace) -> dict[str, Any]:
    """Simulate and write the bag; returns the summary (keys :data:`SUMMARY_KEYS`).

    Raises:
        ConfigError: bad options (checked before simulating).
        InputError: an unreadable texture image.
        BagError: the bag cannot be written.
    """
    import time

    from cm_bnb_ros.sim.simulator import SimConfig, davis240c_like
    from cm_bnb_ros.sim.writer import ENCODINGS

    t0 = time.perf_counter()
    out = Path(args.out).expanduser()
    if out.exists() and not args.overwrite:
        raise ConfigError(f"{out} exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise ConfigError(f"the folder {out.parent} does not exist; create it first")
    if args.encoding not in ENCODINGS:
        raise ConfigError(f"--encoding must be one of {', '.join(ENCODINGS)}")
    cpos, cneg = parse_threshold(args.threshold)
    start = args.start
    if not (math.isfinite(start) and 0 <= start <= 1e9):
        raise ConfigError(f"--start must be a time in seconds >= 0; got {start!r}")
    camera = davis240c_like(args.width, args.height)
    cfg = SimConfig(
        duration=args.duration, profile=args.profile, peak_rate_deg=args.peak_rate,
        texture=_texture(args.texture), camera=camera, seed=args.seed,
        threshold_pos=cpos, threshold_neg=cneg, threshold_noise=args.threshold_noise,
        refractory_us=args.refractory_us, noise_rate=args.noise_rate,
        hot_pixels=args.hot_pixels, hot_pixel_rate=args.hot_pixel_rate,
        start_ns=int(round(start * 1e6)) * 1000, gyro_noise=args.gyro_noise,
        gyro_bias=args.gyro_bias, imu_rate=args.imu_rate, gt_rate=args.gt_rate,
        max_step_px=args.max_step_px)
    if not (math.isfinite(args.packet_ms) and 0.001 <= args.packet_ms <= 1000):
        raise ConfigError(f"--packet-ms must be in [0.001, 1000]; got {args.packet_ms!r}")

    from cm_bnb_ros.sim.simulator import simulate
    from cm_bnb_ros.sim.writer import write_bag

    result = simulate(cfg)
    bag = write_bag(result, out, encoding=args.encoding, packet_ms=float(args.packet_ms),
                    compress=not args.no_compress, overwrite=args.overwrite)
    n = len(result.events)
    return {
        "path": str(bag.path), "bytes": bag.size_bytes, "events": n,
        "duration": cfg.duration, "rate": n / cfg.duration, "encoding": args.encoding,
        "messages": bag.counts, "profile": args.profile,
        "peak_rate_deg": math.degrees(cfg.peak_rate), "texture": args.texture,
        "width": camera.width, "height": camera.height, "seed": cfg.seed,
        "seconds": time.perf_counter() - t0,
    }


def format_summary(s: dict[str, Any]) -> str:
    """One line: path, size, events, duration, rate, topics."""
    msgs = ", ".join(f"{k} {v}" for k, v in s["messages"].items())
    return (f"wrote {s['path']} ({s['bytes'] / 1e6:.2f} MB): {s['events']} events in "
            f"{s['duration']:.3f} s ({s['rate'] / 1e6:.3f} Mev/s), {s['profile']} "
            f"{s['peak_rate_deg']:.0f} deg/s over {s['texture']}, {s['width']}x{s['height']}, "
            f"{s['encoding']}; messages: {msgs}; {s['seconds']:.1f} s")
