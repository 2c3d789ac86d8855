"""``cm-bnb render``: the motion-compensated event image of one window (Figs. 1 and 4).

One window of the input (a bag or the Event Camera Dataset's text form, read as by
``cm-bnb estimate``), chosen by ``--window-index K`` (the K-th window ``cm-bnb estimate``
would cut with the same ``--window``) or by ``--start S`` (seconds after the first event)
and ``--window``, is warped with a given ``--omega`` or the estimate of ``--method`` and
drawn as the discrete event image (events per pixel) beside the image of the same events
at ``omega = 0`` (no compensation). Each panel's title gives omega and the contrast
(variance of the image, the objective of the paper). The PNG is ``2 W s + 30`` by
``H s + 60`` pixels for a ``W x H`` camera at scale ``s`` (``--scale``, default the
smallest integer with ``W s >= 320``).

The window becomes a job through :meth:`cm_bnb_ros.pipeline.jobs.WindowJob.from_window`
and is solved by :func:`cm_bnb_ros.pipeline.solving.solve_job`, as in ``cm-bnb estimate``.
:func:`add_parser` builds the subcommand's options and :func:`handle` runs it.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.pipeline.solving import METHODS
from cm_bnb_ros.tools.options import (SOLVER_OPTIONS, add_camera_arguments, add_command,
                                      add_setting_options, add_window_arguments, parse_floats,
                                      settings_from_args)

__all__ = ["PAD_PX", "TITLE_PX", "default_scale", "png_size", "run_render", "format_summary",
           "add_parser", "handle"]

#: Margin around and between the panels, pixels.
PAD_PX = 10
#: Height of the title band above the panels, pixels.
TITLE_PX = 50
_DPI = 100


def default_scale(width: int) -> int:
    """Smallest integer scale that draws an image of ``width`` pixels at least 320 wide."""
    return max(1, math.ceil(320 / int(width)))


def png_size(width: int, height: int, scale: int) -> tuple[int, int]:
    """``(png width, png height)`` in pixels for a ``width x height`` camera."""
    return 2 * width * scale + 3 * PAD_PX, height * scale + TITLE_PX + PAD_PX


def _select_window(args: Any, events: Any, frame_id: str) -> tuple[Any, str]:
    """The :class:`~cm_bnb_ros.pipeline.jobs.WindowJob` asked for, and a description.

    ``--window-index K``: the K-th window of :func:`~cm_bnb_ros.pipeline.windows.cut_windows`
    (as ``cm-bnb estimate`` cuts them). ``--start S``: the window ``[S, S + --window)``
    seconds after the first event, index 0; with ``--max-events`` its events are
    subsampled by the cutter's rule for window 0
    (:func:`~cm_bnb_ros.core.model.problem.subsample_indices` with ``--seed + 0``).
    """
    from cm_bnb_ros.core.model.problem import subsample_indices
    from cm_bnb_ros.pipeline.jobs import WindowJob
    from cm_bnb_ros.pipeline.windows import Window, cut_windows
    from cm_bnb_ros.tools.estimate import window_options

    window_s, max_events, seed = window_options(args)
    k = getattr(args, "window_index", None)
    start = getattr(args, "start", None)
    if k is not None and start is not None:
        raise ConfigError("give --window-index or --start, not both")
    if start is None:
        k = 0 if k is None else k
        if isinstance(k, bool) or int(k) != k:
            raise ConfigError(f"--window-index must be an integer; got {k!r}")
        windows, _rep = cut_windows(events, window_s, frame_id=frame_id, max_events=max_events,
                                    seed=seed)
        if not 0 <= k < len(windows):
            raise InputError(f"--window-index {k} is out of range: the input has {len(windows)} "
                             f"window(s) of {window_s:g} s (indices 0 .. {len(windows) - 1})")
        return WindowJob.from_window(windows[int(k)]), f"window {int(k)} of {len(windows)}"
    if not math.isfinite(start) or start < 0:
        raise ConfigError(f"--start must be a number of seconds >= 0 after the first event; "
                          f"got {start!r}")
    t_first = int(events.t.min())
    a = t_first + int(round(start * 1e9))
    b = a + int(round(window_s * 1e9))
    sel = np.flatnonzero((events.t >= a) & (events.t < b))
    if sel.size == 0:
        span = (int(events.t.max()) - t_first) / 1e9
        raise InputError(f"no events in [{start:g}, {start + window_s:g}) s after the first event; "
                         f"the input spans {span:.6g} s")
    n_total = int(sel.size)
    capped = max_events is not None and n_total > max_events
    if capped:
        sel = sel[subsample_indices(n_total, max_events, seed + 0)]  # window index 0
    window = Window(index=0, start_ns=a, end_ns=b, frame_id=frame_id, events=events[sel],
                    n_total=n_total, capped=capped)
    return WindowJob.from_window(window), f"{start:g} s after the first event"


def _draw(out: Path, img0: np.ndarray, img1: np.ndarray, title0: str, title1: str,
          scale: int) -> tuple[int, int]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = img0.shape
    W, H = png_size(w, h, scale)
    fig = plt.figure(figsize=(W / _DPI, H / _DPI), dpi=_DPI)
    nz = img1[img1 > 0]
    vmax = float(max(1.0, np.percentile(nz, 99.5))) if nz.size else 1.0
    pw, ph = w * scale, h * scale
    for i, (img, title) in enumerate(((img0, title0), (img1, title1))):
        left = PAD_PX + i * (pw + PAD_PX)
        ax = fig.add_axes((left / W, PAD_PX / H, pw / W, ph / H))
        ax.imshow(img, cmap="gray_r", vmin=0.0, vmax=vmax, interpolation="nearest",
                  aspect="auto")
        ax.set_xticks([])
        ax.set_yticks([])
        fig.text((left + pw / 2) / W, 1.0 - 4.0 / H, title, ha="center", va="top", fontsize=9)
    try:
        fig.savefig(out, dpi=_DPI)
    except OSError as e:
        raise ConfigError(f"cannot write {out}: {e.strerror or e}") from None
    finally:
        plt.close(fig)
    return W, H


def _vec(w: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in w) + ")"


def run_render(args: Any) -> dict:
    """Run ``cm-bnb render``; returns a JSON-ready summary (omega, contrasts, window, PNG
    path and size).

    Raises:
        ConfigError / InputError: bad options or input, a window out of range.
    """
    from cm_bnb_ros.core.model.images import discrete_contrast, discrete_image
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.pipeline.solving import solve_job
    from cm_bnb_ros.tools.estimate import unsolved_reason
    from cm_bnb_ros.tools.recording import load_input

    out = Path(args.out).expanduser()
    if out.suffix.lower() != ".png":
        raise ConfigError(f"--out must name a .png file; got {str(out)!r}")
    if not out.parent.is_dir():
        raise ConfigError(f"cannot write {out}: the folder {out.parent} does not exist")
    omega_opt = parse_floats(getattr(args, "omega", None), 3, "--omega", "wx,wy,wz")
    method = getattr(args, "method", None)
    if (omega_opt is None) == (method is None):
        raise ConfigError(f"give --omega wx,wy,wz or --method ({', '.join(METHODS)}), "
                          "one of the two")
    settings = settings_from_args(args) if method is not None else None
    scale = getattr(args, "scale", None)
    if scale is not None and (isinstance(scale, bool) or int(scale) != scale or not 1 <= scale <= 64):
        raise ConfigError(f"--scale must be an integer in 1 .. 64; got {scale!r}")

    inp = load_input(args)
    job, where = _select_window(args, inp.events, inp.frame_id)
    cam = inp.camera
    t_ref = getattr(args, "t_ref", None) or "start"
    problem = Problem.from_events(job.t, job.x, job.y, cam, t0=0.0, t_ref=t_ref)
    info: dict[str, Any] = {"source": "--omega"}
    if settings is not None:
        init = parse_floats(getattr(args, "init", None), 3, "--init", "wx,wy,wz")
        rec = solve_job(settings, cam, job, init)
        if not rec.ok:
            raise InputError(f"the window cannot be solved: {unsolved_reason(rec, settings)}")
        omega = np.asarray(rec.omega, np.float64)
        info = {"source": settings.method, "status": str(rec.status), "seconds": rec.seconds,
                "upper_bound": None if math.isnan(rec.upper_bound) else rec.upper_bound}
    else:
        omega = np.asarray(omega_opt, np.float64)
    zero = np.zeros(3)
    img0, img1 = discrete_image(problem, zero), discrete_image(problem, omega)
    c0, c1 = discrete_contrast(problem, zero), discrete_contrast(problem, omega)
    s = default_scale(cam.width) if scale is None else int(scale)
    label = info["source"] if settings is None else f"{settings.method}, {info['status']}"
    t0 = f"$\\omega$ = 0 (no compensation)\ncontrast {c0:.4g}"
    t1 = (f"$\\omega$ = {_vec(omega)} rad/s ({label})\ncontrast {c1:.4g}"
          + (f"  ({c1 / c0:.2f}x that at 0)" if c0 > 0 else ""))
    size = _draw(out, img0, img1, t0, t1, s)
    return {"out": str(out), "size": list(size), "window": where, "start_ns": job.start_ns,
            "end_ns": job.end_ns, "n_events": problem.n_events, "n_total": job.n_total,
            "omega": [float(v) for v in omega], "contrast": float(c1), "contrast_zero": float(c0),
            "t_ref": t_ref, "solver": info, "camera_source": inp.camera_source}


def format_summary(s: dict) -> str:
    w = s["omega"]
    return (f"{s['out']} ({s['size'][0]}x{s['size'][1]} px): {s['window']}, "
            f"{s['n_events']} events; omega ({w[0]:+.4f}, {w[1]:+.4f}, {w[2]:+.4f}) rad/s "
            f"[{s['solver']['source']}]: contrast {s['contrast']:.6g} vs {s['contrast_zero']:.6g} "
            "at omega = 0")


# ----------------------------------------------------------------------- command line
_DESCRIPTION = """\
Draw the motion-compensated discrete event image (events per pixel) of one window,
warped by --omega or by the estimate of --method, beside the image of the same events at
omega = 0, with omega and the contrast in each title (the paper's Figs. 1 and 4).
EVENTS_OR_BAG and the camera options are those of 'cm-bnb estimate'. The window is the
--window-index'th window 'cm-bnb estimate' cuts with the same --window (default 0), or
the --window seconds from --start seconds after the first event."""

_EPILOG = """\
The PNG is (2 W s + 30) x (H s + 60) pixels for a W x H camera drawn at scale s
(--scale; default: the smallest integer with W s >= 320).

exit status: 0 written, 2 bad input or options (e.g. a window out of range), 1 other.

example:
  cm-bnb render bags/sim_slow_dense.mcap --window-index 3 --method gd --rmax 10 \\
      --out window3.png"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``render`` subcommand: the event image of one window."""
    p = add_command(subparsers, "render",
                    help="draw one window's motion-compensated event image (PNG)",
                    description=_DESCRIPTION, epilog=_EPILOG, handler=handle)
    p.add_argument("input", metavar="EVENTS_OR_BAG", help="bag, dataset folder or events.txt")
    add_camera_arguments(p)
    win = p.add_argument_group("window")
    win.add_argument("--window-index", type=int, default=None, metavar="K",
                     help="the K-th window (0-based; default 0)")
    win.add_argument("--start", type=float, default=None, metavar="S",
                     help="or: the window starting S seconds after the first event")
    add_window_arguments(win)
    sol = p.add_argument_group("omega (one of --omega, --method)")
    sol.add_argument("--omega", metavar="wx,wy,wz", default=None, help="rad/s, camera frame")
    sol.add_argument("--method", choices=METHODS, default=None,
                     help="estimate omega with this method (options as 'cm-bnb estimate')")
    sol.add_argument("--init", metavar="wx,wy,wz", default=None,
                     help="gd/rw start or BnB initial incumbent, rad/s (default 0)")
    add_setting_options(sol, SOLVER_OPTIONS[1:] + ("min_events",))
    o = p.add_argument_group("output")
    o.add_argument("--out", required=True, metavar="IMAGE.png", help="the PNG to write")
    o.add_argument("--scale", type=int, default=None, metavar="S",
                   help="screen pixels per event-image pixel (default: auto)")
    o.add_argument("--json", action="store_true", help="print a JSON summary")
    return p


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb render``: write the PNG, print its summary (a JSON object with ``--json``)."""
    res = run_render(args)
    print(json.dumps(res, allow_nan=False) if args.json else format_summary(res))
    return 0
