"""``cm-bnb certify``: certify the windows of a recording offline, one long search each.

Where ``cm-bnb estimate`` gives every window a budget that keeps up with the recording,
``certify`` runs each chosen window's branch-and-bound to its certificate or to its own
budget (``--time-limit``, default :data:`CERTIFY_TIME_LIMIT_S` seconds per window), one
window after the other, each search on this process or, with ``--workers N`` /
``--scheduler tcp://HOST:PORT``, on a search farm (:mod:`cm_bnb_ros.pipeline.farm`: one
window's boxes bounded by many workers). The windows are cut as ``estimate`` cuts them
(``--window``, ``--max-events``, ``--seed``); ``--windows 3,7-9`` picks some.

Results stream to ``--out FILE`` as JSON lines, one per window as it ends
(:data:`RECORD_KEYS`), flushed at once. Interrupted (SIGINT / SIGTERM, or killed), a run
continues with ``--resume``: the windows already in ``--out`` are not searched again, and
the window that was being searched continues from its checkpoint in ``--checkpoint DIR``
(``window-INDEX.npz``, saved every ``--checkpoint-every`` seconds, at the end of each
search and on the signal). An interrupted window writes no line (it is not finished).

Progress: a terminal line on stderr, and ``--progress FILE`` JSON lines (each with the
window's ``search`` label), as ``cm-bnb solve`` gives them.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.tools.long_search import LongSearch, add_search_options
from cm_bnb_ros.tools.options import (SOLVER_OPTIONS, add_camera_arguments, add_command,
                                      add_setting_options, add_window_arguments,
                                      settings_from_args)

__all__ = ["CERTIFY_TIME_LIMIT_S", "RECORD_KEYS", "add_parser", "handle", "run_certify",
           "parse_selection", "format_summary"]

#: ``cm-bnb certify``'s time limit per window, seconds (a certificate, not real time).
CERTIFY_TIME_LIMIT_S = 600.0

#: Keys of each ``--out`` line, in order.
RECORD_KEYS = ("index", "start_ns", "end_ns", "n_events", "n_total", "omega", "contrast",
               "upper_bound", "rel_gap", "certified", "status", "certified_radius",
               "iterations", "bound_evaluations", "seconds", "runs", "method")

_DESCRIPTION = """\
Certify the global optimum of the contrast in windows of a recording (a bag, a dataset
folder or an events.txt, read as cm-bnb estimate reads them): each chosen window's
branch-and-bound runs to its certificate (status optimal: upper_bound <= contrast +
max(--tol, --rel-tol * contrast)) or to --time-limit, and its result is written to --out
as one JSON line. Interrupted, the run continues with --resume."""

_EPILOG = f"""\
each --out line: {', '.join(RECORD_KEYS)}
  (omega rad/s; contrast/upper_bound of the method's objective; certified_radius rad/s:
  no omega farther than it from the estimate beats it by more than the tolerance, 0 when
  certified; seconds: search time over every run; runs: runs of a resumed search).

defaults: --method bnb-continuous, --tol 0 --rel-tol 0.01, --time-limit {CERTIFY_TIME_LIMIT_S:g}
  s per window; every window (--windows picks some: 0,4-6).

resuming: --resume skips the windows already in --out and continues the interrupted
  window from --checkpoint DIR (same input, windows and settings: a checkpoint of other
  settings is refused, saying what differs).

exit status: 0 done (also when windows ended at their limit: see status), 2 bad input or
options, 1 the solver failed, 130 interrupted (finished windows are in --out).

example:
  cm-bnb certify bags/sim_slow_dense.mcap --rmax 6 --windows 10-11 --time-limit 30 \\
      --out cert.jsonl --checkpoint ck/"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``certify`` subcommand."""
    p = add_command(subparsers, "certify", help="certify windows of a recording (long searches)",
                    description=_DESCRIPTION, epilog=_EPILOG, handler=handle)
    p.add_argument("input", metavar="BAG", help="bag, dataset folder or events.txt")
    add_camera_arguments(p)
    p.add_argument("--skip-bad", action="store_true",
                   help="events.txt: skip bad lines and go on (they are reported)")
    win = p.add_argument_group("windows")
    add_window_arguments(win)
    win.add_argument("--windows", metavar="LIST", default=None,
                     help="the windows to certify: indices and ranges, e.g. 0,4-6 (default all)")
    sol = p.add_argument_group("solver")
    add_setting_options(sol, SOLVER_OPTIONS, time_limit_s=CERTIFY_TIME_LIMIT_S, required=("r_max",))
    add_search_options(p.add_argument_group("long searches"), per_window=True)
    run = p.add_argument_group("output")
    run.add_argument("--out", required=True, metavar="FILE.jsonl",
                     help="results, one JSON line per finished window")
    run.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    run.add_argument("--json", action="store_true", help="print the report as one JSON object")
    return p


def parse_selection(text: str | None, n_windows: int) -> list[int]:
    """The window indices of ``--windows`` (``"0,4-6"``), sorted, each < ``n_windows``;
    None: all.

    Raises:
        ConfigError: a malformed item or an index beyond the recording's windows.
    """
    if text is None:
        return list(range(n_windows))
    chosen: set[int] = set()
    for item in text.split(","):
        item = item.strip()
        try:
            lo, _, hi = item.partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
        except ValueError:
            raise ConfigError(f"--windows: {item!r} is not an index or a range like 4-6") from None
        if a < 0 or b < a:
            raise ConfigError(f"--windows: {item!r} is not an index or a range like 4-6")
        if b >= n_windows:
            raise ConfigError(f"--windows: {item!r} is beyond the recording's {n_windows} "
                              f"window(s) (indices 0-{n_windows - 1})")
        chosen.update(range(a, b + 1))
    return sorted(chosen)


def _finished(out: Path) -> dict[int, dict]:
    """The windows already written to ``out`` (index -> record). A torn last line (a run
    killed while writing it) is cut off the file, so the run appends after the last whole
    record.

    Raises:
        InputError: a line before the last that is not a record.
    """
    done: dict[int, dict] = {}
    text = out.read_text(encoding="utf-8")
    lines = text.split("\n")
    kept = 0  # characters of the whole records
    for k, line in enumerate(lines):
        if not line and k == len(lines) - 1:
            break
        try:
            rec = json.loads(line)
            done[int(rec["index"])] = rec
            if k == len(lines) - 1:
                raise ValueError("no newline: torn")
            kept += len(line) + 1
        except (ValueError, KeyError, TypeError):
            if k == len(lines) - 1:
                break  # torn by a kill
            raise InputError(f"{out}: line {k + 1} is not a cm-bnb certify record; "
                             "--resume needs the file a certify run wrote") from None
    if kept != len(text):
        out.write_text(text[:kept], encoding="utf-8")
    return done


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def run_certify(args: Any, search: LongSearch) -> dict:
    """Run ``cm-bnb certify`` (see the module docstring); returns the JSON-ready report.

    Raises:
        ConfigError, InputError, BagError: bad options or input (before any search).
    """
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.pipeline.jobs import WindowJob
    from cm_bnb_ros.pipeline.solving import bnb_config, solve_problem
    from cm_bnb_ros.pipeline.windows import cut_windows
    from cm_bnb_ros.tools.estimate import window_options
    from cm_bnb_ros.tools.recording import load_input

    t_wall = time.perf_counter()
    settings = settings_from_args(args, time_limit_s=CERTIFY_TIME_LIMIT_S)
    if not settings.is_bnb:
        raise ConfigError(f"certify runs the branch-and-bound methods (bnb-continuous, bnb); "
                          f"got --method {settings.method}")
    out = Path(args.out)
    resume = bool(getattr(args, "resume", False))
    ck_dir = Path(args.checkpoint) if getattr(args, "checkpoint", None) else None
    if out.exists() and not (resume or getattr(args, "overwrite", False)):
        raise ConfigError(f"--out {out} exists: --resume continues its run, --overwrite "
                          "replaces it")
    if resume and ck_dir is None:
        raise ConfigError("--resume needs --checkpoint DIR (where the interrupted window's "
                          "search was saved)")
    window_s, max_events, seed = window_options(args)
    inp = load_input(args)
    windows, _report = cut_windows(inp.events, window_s, frame_id=inp.frame_id,
                                   max_events=max_events, seed=seed)
    chosen = parse_selection(getattr(args, "windows", None), len(windows))
    done = _finished(out) if resume and out.exists() else {}
    if ck_dir is not None:
        ck_dir.mkdir(parents=True, exist_ok=True)
    config = bnb_config(settings)
    statuses: dict[str, int] = {}
    records: list[dict] = []
    interrupted = None
    with open(out, "a" if resume else "w", encoding="utf-8") as f:
        for i in chosen:
            if i in done:
                records.append(done[i])
                continue
            job = WindowJob.from_window(windows[i])
            problem = Problem.from_events(job.t, job.x, job.y, inp.camera, t0=0.0,
                                          t_ref=settings.t_ref)
            if problem.n_events < settings.min_events:
                continue
            path = ck_dir / f"window-{i:06d}.npz" if ck_dir is not None else None
            control = search.control(problem, config, checkpoint=path,
                                     resume=path if resume and path and path.exists() else None,
                                     label=f"window {i}")
            res, _ = solve_problem(settings, problem, engine=search.engine(problem, config),
                                   control=control)
            if res.status == "interrupted":
                interrupted = i
                break
            rec = {"index": i, "start_ns": job.start_ns, "end_ns": job.end_ns,
                   "n_events": res.n_events, "n_total": int(job.n_total),
                   "omega": [float(v) for v in res.omega], "contrast": float(res.contrast),
                   "upper_bound": _num(res.upper_bound), "rel_gap": _num(res.extra["rel_gap"]),
                   "certified": bool(res.status.certified), "status": str(res.status),
                   "certified_radius": _num(res.extra["certified_radius"]),
                   "iterations": int(res.iterations), "bound_evaluations": int(res.bound_evaluations),
                   "seconds": float(res.seconds), "runs": int(res.extra["runs"]),
                   "method": settings.method}
            f.write(json.dumps(rec, allow_nan=False) + "\n")
            f.flush()
            records.append(rec)
    for rec in records:
        statuses[rec["status"]] = statuses.get(rec["status"], 0) + 1
    radii = sorted(r["certified_radius"] for r in records if r["certified_radius"] is not None)
    return {"input": str(inp.path), "out": str(out), "windows": len(windows),
            "chosen": len(chosen), "finished": len(records),
            "certified": sum(1 for r in records if r["certified"]), "statuses": statuses,
            "certified_radius_max": radii[-1] if radii else None,
            "search_seconds": sum(r["seconds"] for r in records),
            "interrupted_window": interrupted, "seconds": time.perf_counter() - t_wall,
            "checkpoint": None if ck_dir is None else str(ck_dir)}


def format_summary(s: dict) -> str:
    """The report for people."""
    lines = [f"certify    {s['input']}: {s['finished']} of {s['chosen']} chosen window(s) "
             f"finished ({s['windows']} in the recording), {s['certified']} certified",
             "statuses   " + (", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items()))
                              or "none"),
             f"time       {s['search_seconds']:.1f} s of search; results in {s['out']}"]
    if s["certified_radius_max"] is not None:
        lines.append(f"radius     at most {s['certified_radius_max']:.4g} rad/s (0 where certified)")
    if s["interrupted_window"] is not None:
        where = f" from {s['checkpoint']}" if s["checkpoint"] else ""
        lines.append(f"interrupted during window {s['interrupted_window']}: --resume continues "
                     f"it{where}")
    return "\n".join(lines)


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb certify``: print the report (also when interrupted: exit 130)."""
    with LongSearch.from_args(args) as search:
        s = run_certify(args, search)
    print(json.dumps(s) if args.json else format_summary(s))
    return 130 if s["interrupted_window"] is not None else 0
