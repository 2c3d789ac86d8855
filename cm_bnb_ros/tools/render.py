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
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import ConfigError, InputError

__all__ = ["PAD_PX", "TITLE_PX", "default_scale", "png_size", "run_render", "format_summary"]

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
    """The :class:`~cm_bnb_ros.estimate.WindowJob` asked for, and a description."""
    from cm_bnb_ros.pipeline.windows import cut_windows
    from cm_bnb_ros.tools.estimate import WindowJob, _check_window_options, make_jobs

    window_s, max_events, seed = _check_window_options(args)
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
        job = next(make_jobs([windows[int(k)]]))
        return job, f"window {int(k)} of {len(windows)}"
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
    if max_events is not None and sel.size > max_events:
        rng = np.random.default_rng(seed)
        sel = np.sort(rng.choice(sel, size=max_events, replace=False))
    ev = events[sel]
    job = WindowJob(index=0, start_ns=a, end_ns=b, frame_id=frame_id, n_total=n_total,
                    t=(ev.t - np.int64(a)).astype(np.float64) / 1e9,
                    x=np.ascontiguousarray(ev.x), y=np.ascontiguousarray(ev.y))
    return job, f"{start:g} s after the first event"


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
    from cm_bnb_ros.core.images import discrete_contrast, discrete_image
    from cm_bnb_ros.core.problem import Problem
    from cm_bnb_ros.tools.estimate import load_input, settings_from_args, solve_window
    from cm_bnb_ros.tools.solve import parse_floats

    out = Path(args.out).expanduser()
    if out.suffix.lower() != ".png":
        raise ConfigError(f"--out must name a .png file; got {str(out)!r}")
    if not out.parent.is_dir():
        raise ConfigError(f"cannot write {out}: the folder {out.parent} does not exist")
    omega_opt = parse_floats(getattr(args, "omega", None), 3, "--omega", "wx,wy,wz")
    method = getattr(args, "method", None)
    if (omega_opt is None) == (method is None):
        raise ConfigError("give --omega wx,wy,wz or --method (bnb, bnb-continuous, gd, rw), "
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
        rec, reason = solve_window(settings, cam, job, init)
        if reason:
            raise InputError(f"the window cannot be solved: {reason}")
        omega = np.asarray(rec.omega, np.float64)
        info = {"source": settings.method, "status": rec.status, "seconds": rec.seconds,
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
