"""``cm-bnb estimate``: estimate the angular velocity of every window of a recording.

The input (a bag or an Event Camera Dataset ``events.txt``) and its calibration are read
by :func:`cm_bnb_ros.tools.estimate_input.load_input`. The events are cut into
fixed-duration windows (:func:`cm_bnb_ros.pipeline.windows.cut_windows`), each becomes a
:class:`~cm_bnb_ros.pipeline.jobs.WindowJob` (``WindowJob.from_window``) and is solved by
:func:`cm_bnb_ros.pipeline.solving.solve_job` with the chosen method. Windows that are
independent (``--start zero``) are solved in parallel by THE worker pool
(:class:`cm_bnb_ros.pipeline.pool.SolverPool`: ``spawn``ed processes with one numba thread
each, kernels warmed up, no warm start, drop policy ``"block"``: no window is ever
dropped); ``--start previous`` (each window starts from -- or, for BnB, is seeded with --
the previous window's estimate) is inherently sequential and runs in this process, as
does any run with one worker. With ``--scheduler tcp://HOST:PORT`` the independent
windows are solved on that Dask cluster instead (:class:`cm_bnb_ros.pipeline.dask_pool.
DaskPool`, from :func:`~cm_bnb_ros.pipeline.dask_pool.make_pool`: the same semantics, up
to ``1 + _QUEUE_PER_WORKER`` windows in flight per worker thread of the cluster; a
scheduler that cannot be reached is an error before anything is written). Either way
every window gives one
:class:`~cm_bnb_ros.core.result.WindowResult`, written in window order as soon as it and
every earlier window are done (:class:`~cm_bnb_ros.tools.estimate_output.EstimateOutput`:
a results MCAP, and a CSV if asked), so an interrupted run keeps what it has. A window
that cannot be solved is a record too: status ``skipped`` (fewer than ``--min-events``
events) or ``error`` (the solver or its worker failed), with omega NaN; the reasons are
in the summary (:func:`format_summary`).

A damaged input is read as far as it is readable (the events before an events.txt's
first bad line, or past every bad line with ``--skip-bad``; a damaged bag's intact
chunks or rows): its windows are estimated and the damage is noted (stderr, and the
summary's ``read_report`` / ``text_report``).

Every input problem is an :class:`~cm_bnb_ros.errors.InputError` /
:class:`~cm_bnb_ros.errors.ConfigError` raised *before* anything is written (bad settings
are named by their options, :data:`cm_bnb_ros.tools.options.SETTING_OPTIONS`); the command
line turns them into one line on stderr and exit status 2.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from cm_bnb_ros.core.checks import check_count
from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.errors import ConfigError, InputError, SolverError
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.dask_pool import make_pool
from cm_bnb_ros.pipeline.pool import PoolConfig, available_cores
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job
from cm_bnb_ros.tools.estimate_input import load_input
from cm_bnb_ros.tools.estimate_output import (CertificateTally, EstimateOutput, Progress,
                                              format_certificate)
from cm_bnb_ros.tools.options import SETTING_OPTIONS, opt, settings_from_args

__all__ = ["START_MODES", "EstimateInterrupted", "settings_from_args", "run_estimate",
           "format_summary"]

#: Values of ``--start``.
START_MODES = ("zero", "previous")
#: Windows queued per worker beyond the one it is solving.
_QUEUE_PER_WORKER = 2
_MAX_PROBLEMS_SHOWN = 5
#: ``--scheduler``: seconds to reach the scheduler, and to wait for its first worker.
_CONNECT_TIMEOUT_S = 10.0
_WORKER_WAIT_S = 60.0

Emit = Callable[[WindowResult], None]


# ================================================================================ options
def _renamed(e: ConfigError) -> ConfigError:
    """``e`` with its setting named as ``cm-bnb`` names it (``--rmax``, ``--workers``)."""
    return ConfigError(e.renamed(SETTING_OPTIONS))


def window_options(args: Any) -> tuple[float, int | None, int]:
    """``--window`` (s), ``--max-events`` and ``--seed`` of ``args``, checked.

    Raises:
        ConfigError: a bad value (named by its option).
    """
    window = opt(args, "window", 0.01)
    if not (isinstance(window, (int, float)) and math.isfinite(window) and window > 0):
        raise ConfigError(f"--window must be a positive number of seconds; got {window!r}")
    max_events = getattr(args, "max_events", None)
    if max_events is not None and (isinstance(max_events, bool) or int(max_events) != max_events
                                   or max_events < 1):
        raise ConfigError(f"--max-events must be an integer >= 1; got {max_events!r}")
    seed = opt(args, "seed", 0)
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0; got {seed!r}")
    return float(window), (None if max_events is None else int(max_events)), int(seed)


def _note(quiet: bool, text: str) -> None:
    if not quiet:
        print(f"cm-bnb estimate: {text}", file=sys.stderr)


# ==================================================================================== run
def _check_workers(args: Any) -> int | None:
    """``--workers`` as given (None: not given); checked as :class:`PoolConfig` checks its
    ``pool_size``."""
    workers = getattr(args, "workers", None)
    if workers is None:
        return None
    try:
        return check_count(workers, "pool_size")
    except ConfigError as e:
        raise _renamed(e) from None


def run_estimate(args: Any) -> dict:
    """Run ``cm-bnb estimate`` (see the module docstring); returns the JSON-ready summary.

    ``args`` attributes: ``input``, ``events_topic``, camera options (``fx`` ... ``dist``,
    ``calib``, ``camera_info_topic``), ``method``, ``window``, ``max_events``, ``seed``,
    ``rmax``, ``tol``, ``rel_tol``, ``time_limit``, ``t_ref``, ``start``, ``min_events``,
    ``workers``, ``scheduler``, ``out``, ``csv``, ``overwrite``, ``quiet``, ``frame_id``.

    Raises:
        ConfigError, InputError, BagError: bad options or input (nothing is written).
        KeyboardInterrupt: after closing the outputs (they hold every finished window).
    """
    from cm_bnb_ros.pipeline.windows import cut_windows

    t_wall = time.perf_counter()
    quiet = bool(getattr(args, "quiet", False))
    settings = settings_from_args(args)
    start = opt(args, "start", None) or ("zero" if settings.is_bnb else "previous")
    if start not in START_MODES:
        raise ConfigError(f"--start must be one of {', '.join(START_MODES)}; got {start!r}")
    window_s, max_events, seed = window_options(args)
    workers_req = _check_workers(args)
    output = EstimateOutput(args.out, getattr(args, "csv", None),
                            overwrite=bool(getattr(args, "overwrite", False)))

    inp = load_input(args)
    windows, wreport = cut_windows(inp.events, window_s, frame_id=inp.frame_id,
                                   max_events=max_events, seed=seed)
    n_win = len(windows)
    if n_win == 0:  # pragma: no cover - load_input refuses an input without events
        raise InputError(f"{inp.path}: no windows (no events)")

    cores = available_cores()
    workers = min(cores, n_win) if workers_req is None else workers_req
    if workers > cores:
        _note(quiet, f"--workers {workers} is more than the {cores} available core(s): "
                     f"using {cores}")
        workers = cores
    workers = max(1, min(workers, n_win))
    if start == "previous" and workers > 1:
        if workers_req is not None:
            _note(quiet, f"--start previous solves the windows in order, one at a time (each "
                         f"starts from the previous estimate): --workers {workers_req} is not "
                         "used; pass --start zero to solve windows in parallel")
        workers = 1
    pool, pool_events = _cluster_pool(args, settings, inp.camera, start, workers_req, quiet)
    if pool is not None:
        workers = pool.total_threads

    for n in inp.notes:
        _note(quiet, n)
    try:
        output.open()
    except BaseException:
        if pool is not None:
            pool.close()
        raise
    progress = Progress(n_win, quiet=quiet)
    problems: list[dict] = []
    statuses: dict[str, int] = {}
    tally = CertificateTally(settings.tol, settings.rel_tol)
    solver_s = 0.0
    interrupted = False

    def emit(rec: WindowResult) -> None:
        nonlocal solver_s
        output.append(rec)
        status = str(rec.status)
        statuses[status] = statuses.get(status, 0) + 1
        tally.add(rec)
        solver_s += rec.seconds
        reason = unsolved_reason(rec, settings)
        if reason:
            problems.append({"index": rec.index, "status": status, "reason": reason})
        progress.update(output.count)

    jobs = (WindowJob.from_window(w) for w in windows)
    try:
        try:
            if pool is None and workers == 1:
                _run_sequential(settings, inp.camera, jobs, start == "previous", emit)
            else:
                _run_parallel(settings, inp.camera, jobs, workers, emit, pool, pool_events)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            progress.close()
            output.close()
    except KeyboardInterrupt:  # a second Ctrl-C while closing
        interrupted = True
    summary = _summary(inp, settings, wreport, output, start=start, window_s=window_s,
                       max_events=max_events, workers=workers, n_win=n_win, statuses=statuses,
                       problems=problems, solver_s=solver_s, interrupted=interrupted)
    summary["certificate"] = tally.summary() if settings.is_bnb else None
    summary["scheduler"] = None if pool is None else pool.address
    summary["seconds"] = time.perf_counter() - t_wall
    if interrupted:
        summary["partial_output_note"] = (f"interrupted: {output.out} holds the {output.count} "
                                          f"window(s) finished before the interruption")
        raise EstimateInterrupted(summary)
    return summary


def _summary(inp: Any, settings: SolveSettings, wreport: Any, output: EstimateOutput, *,
             start: str, window_s: float, max_events: int | None, workers: int, n_win: int,
             statuses: dict[str, int], problems: list[dict], solver_s: float,
             interrupted: bool) -> dict:
    """The JSON-ready summary of a run (``seconds`` is set by the caller)."""
    unsolved = (str(Status.SKIPPED), str(Status.ERROR))
    return {
        "input": str(inp.path), "kind": inp.kind,
        "events_file": None if inp.events_file is None else str(inp.events_file),
        "camera": {"source": inp.camera_source, "fx": inp.camera.fx, "fy": inp.camera.fy,
                   "cx": inp.camera.cx, "cy": inp.camera.cy, "width": inp.camera.width,
                   "height": inp.camera.height, "dist": list(inp.camera.dist)},
        "frame_id": inp.frame_id, "method": settings.method, "start": start,
        "r_max": settings.r_max, "tol": settings.tol, "rel_tol": settings.rel_tol,
        "time_limit": settings.time_limit_s if math.isfinite(settings.time_limit_s) else None,
        "max_iterations": settings.max_iterations, "multistart": settings.multistart,
        "t_ref": settings.t_ref, "window": window_s, "max_events": max_events,
        "workers": workers, "out": str(output.out),
        "csv": None if output.csv is None else str(output.csv),
        "windows": n_win, "written": output.count,
        "solved": sum(v for k, v in statuses.items() if k not in unsolved),
        "skipped": statuses.get(unsolved[0], 0), "errors": statuses.get(unsolved[1], 0),
        "statuses": dict(sorted(statuses.items())), "problems": problems,
        "solver_seconds": solver_s, "seconds": None,
        "interrupted": interrupted,
        "window_report": {k: getattr(wreport, k) for k in (
            "events_in", "events_windowed", "events_used", "windows", "capped", "partial",
            "empty_skipped", "late_dropped", "time_resets", "forward_gaps", "notes",
            "notes_left_out")} | {"summary": wreport.summary()},
        "read_report": None if inp.read_report is None else _read_report_dict(inp.read_report),
        "text_report": None if getattr(inp, "text_report", None) is None else {
            k: getattr(inp.text_report, k) for k in (
                "n_lines", "n_events", "n_bad", "bad_lines", "stopped_at")}
        | {"summary": inp.text_report.summary()},
        "notes": inp.notes,
    }


def unsolved_reason(rec: WindowResult, settings: SolveSettings) -> str:
    """Why ``rec`` has no estimate, for the summary (``""`` when it has one)."""
    if rec.ok:
        return ""
    if rec.status == Status.SKIPPED:
        return (f"{rec.n_events} event(s), fewer than {SETTING_OPTIONS['min_events']} "
                f"{settings.min_events}")
    return rec.error


class EstimateInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run; ``summary`` describes what was written."""

    def __init__(self, summary: dict) -> None:
        super().__init__("interrupted")
        self.summary = summary


def _read_report_dict(rep: Any) -> dict:
    return {"topic": rep.topic, "msgtype": rep.msgtype, "n_messages": rep.n_messages,
            "n_events": rep.n_events, "n_dropped": rep.n_dropped, "n_lost": rep.n_lost,
            "n_bad": rep.n_bad, "bad_packets": [f"seq {e.seq}: {e.reason}" for e in
                                                rep.bad_packets[:_MAX_PROBLEMS_SHOWN]],
            "encodings": list(rep.encodings), "width": rep.width, "height": rep.height,
            "damage": rep.damage, "summary": rep.summary()}


def _run_sequential(settings: SolveSettings, camera: Any, jobs: Iterable[WindowJob],
                    chain: bool, emit: Emit) -> None:
    """Solve in this process, in window order; ``chain``: start each window from the
    previous estimate (the latest with a finite omega)."""
    prev = None
    for job in jobs:
        rec = solve_job(settings, camera, job, prev if chain else None)
        emit(rec)
        if chain and np.all(np.isfinite(rec.omega)):
            prev = np.array(rec.omega, np.float64)


def _cluster_pool(args: Any, settings: SolveSettings, camera: Any, start: str,
                  workers_req: int | None, quiet: bool) -> tuple[Any, list[str]]:
    """``--scheduler``: the started :class:`~cm_bnb_ros.pipeline.dask_pool.DaskPool` and the
    list its messages go to; ``(None, [])`` without the option or with ``--start previous``.

    Raises:
        ConfigError: the scheduler cannot be reached (``--scheduler ...``).
        SolverError: no worker joined it, or the workers cannot set the solver up.
    """
    address = getattr(args, "scheduler", None)
    if not address:
        return None, []
    if start == "previous":
        _note(quiet, f"--start previous solves the windows in order in this process: --scheduler "
                     f"{address} is not used; pass --start zero to solve them on the cluster")
        return None, []
    if workers_req is not None:
        _note(quiet, f"--workers {workers_req} is not used with --scheduler (the cluster's "
                     "workers solve)")
    per_thread = 1 + _QUEUE_PER_WORKER
    config = PoolConfig(global_workers=0, pool_size=1, numba_threads=1, max_in_flight=per_thread,
                        drop_policy="block", warm_start=False)
    events: list[str] = []
    pool = make_pool(settings, config, scheduler_address=address, camera=camera,
                     on_event=events.append, connect_timeout=_CONNECT_TIMEOUT_S,
                     in_flight_per_thread=per_thread)
    try:
        pool.start(timeout=_WORKER_WAIT_S)
    except ConfigError as e:  # the address: named as the option names it
        raise ConfigError(e.renamed({"scheduler_address": "--scheduler"})) from None
    _note(quiet, f"solving on the Dask cluster {address}: {pool.total_threads} worker thread(s)")
    return pool, events


def _run_parallel(settings: SolveSettings, camera: Any, jobs: Iterable[WindowJob],
                  workers: int, emit: Emit, pool: Any = None, events: list[str] | None = None
                  ) -> None:
    """Solve in ``workers`` processes of a local pool, or in ``pool`` (a started
    :class:`~cm_bnb_ros.pipeline.dask_pool.DaskPool` whose messages go to ``events``): no
    warm start, nothing dropped; emit the results in window order. Ctrl-C stops the
    workers at once."""
    if pool is None:
        config = PoolConfig(global_workers=0, pool_size=workers, numba_threads=1,
                            max_in_flight=workers * (1 + _QUEUE_PER_WORKER), drop_policy="block",
                            warm_start=False)
        events = []  # the pool's messages about its workers (deaths, start failures)
        pool = make_pool(settings, config, camera=camera, on_event=events.append)
    events = [] if events is None else events
    waiting: deque[WindowJob] = deque()  # submitted, not yet emitted (window order)

    def out(results: list[WindowResult]) -> None:
        for r in results:
            waiting.popleft()
            emit(r)

    it = iter(jobs)
    try:
        try:
            pool.start()
            for job in it:
                waiting.append(job)
                out(pool.submit(job))
            out(pool.drain(math.inf))
        except SolverError as e:  # the workers cannot start: every window left fails
            reason = f"the worker pool stopped (SolverError: {e})" + "".join(
                f"; {text}" for text in events[-1:])
            for job in [*waiting, *it]:
                emit(job.unsolved(settings.method, Status.ERROR, reason))
    except BaseException:
        pool.close(timeout=0.0)
        raise
    pool.close()


# ================================================================================ summary
def format_summary(s: dict) -> str:
    """The human-readable end-of-run report of :func:`run_estimate`'s summary."""
    cam = s["camera"]
    lines = [
        f"input      {s['input']} ({'bag' if s['kind'] == 'bag' else 'events.txt'}), camera "
        f"{cam['width']}x{cam['height']} from {cam['source']}, frame {s['frame_id']!r}",
        f"method     {s['method']}, start {s['start']}, t_ref {s['t_ref']}"
        + (f", r_max {s['r_max']:g} rad/s" if s["r_max"] is not None else "")
        + (f", tol {s['tol']:g}, rel_tol {s['rel_tol']:g}" if s["method"].startswith("bnb") else "")
        + (f", time limit {s['time_limit']:g} s" if s["time_limit"] is not None
           and s["method"].startswith("bnb") else "")
        + (f", at most {s['max_iterations']} boxes" if s.get("max_iterations", 1_000_000)
           != 1_000_000 and s["method"].startswith("bnb") else "")
        + f"; {s['workers']} worker{'s' if s['workers'] != 1 else ''}"
        + (f" (threads of the Dask cluster {s['scheduler']})" if s.get("scheduler") else ""),
        f"windows    {s['written']} of {s['windows']} written: {s['solved']} solved, "
        f"{s['skipped']} skipped, {s['errors']} errors; statuses "
        + (", ".join(f"{k} {v}" for k, v in s["statuses"].items()) or "none"),
        f"certified  {format_certificate(s.get('certificate'), s['method'])}",
        f"time       {s['seconds']:.1f} s wall, {s['solver_seconds']:.1f} s in the solver",
        f"results    {s['out']}" + (f" and {s['csv']}" if s["csv"] else ""),
        f"windowing  {s['window_report']['summary']}",
    ]
    for n in s["window_report"]["notes"][:_MAX_PROBLEMS_SHOWN]:
        lines.append(f"           {n}")
    if s["read_report"] is not None:
        lines.append(f"bag read   {s['read_report']['summary']}")
    if (s.get("text_report") or {}).get("n_bad"):
        lines.append(f"text read  {s['text_report']['summary']}")
    for p in s["problems"][:_MAX_PROBLEMS_SHOWN]:
        lines.append(f"window {p['index']:<4} {p['status']}: {p['reason']}")
    if len(s["problems"]) > _MAX_PROBLEMS_SHOWN:
        lines.append(f"           ... and {len(s['problems']) - _MAX_PROBLEMS_SHOWN} more "
                     "windows skipped or failed")
    if s.get("interrupted"):
        lines.append(s.get("partial_output_note", "interrupted"))
    return "\n".join(lines)
