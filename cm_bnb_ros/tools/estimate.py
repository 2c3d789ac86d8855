"""``cm-bnb estimate``: estimate the angular velocity of every window of a recording.

The input (a bag or an Event Camera Dataset ``events.txt``) and its calibration are read
by :func:`cm_bnb_ros.tools.recording.load_input`. The events are cut into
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
every earlier window are done (:class:`EstimateOutput`:
a results MCAP, and a CSV if asked), so an interrupted run keeps what it has. A window
that cannot be solved is a record too: status ``skipped`` (fewer than ``--min-events``
events), ``error`` (the solver or its worker failed) or ``incomplete`` (it lost events
over more than ``--max-loss`` of its span: a bag's damaged chunks and undecodable packets,
placed in time by :func:`cm_bnb_ros.pipeline.loss.bag_losses`), with omega NaN; the
reasons are in the summary (:func:`format_summary`, its ``loss`` line).

A damaged input is read as far as it is readable (the events before an events.txt's
first bad line, or past every bad line with ``--skip-bad``; a damaged bag's intact
chunks or rows): its windows are estimated and the damage is noted (stderr, and the
summary's ``read_report`` / ``text_report``).

Every input problem is an :class:`~cm_bnb_ros.errors.InputError` /
:class:`~cm_bnb_ros.errors.ConfigError` raised *before* anything is written (bad settings
are named by their options, :data:`cm_bnb_ros.tools.options.SETTING_OPTIONS`); the command
line turns them into one line on stderr and exit status 2.

This module holds the command whole: its parser and handler (:func:`add_parser`,
:func:`handle`), the run (:func:`run_estimate`), its outputs (:class:`EstimateOutput`,
the results bag and CSV written window by window; :class:`Progress`, the progress bar)
and its report (:func:`format_summary`; the certificates' tally,
:class:`~cm_bnb_ros.tools.certificates.CertificateTally`, is re-exported here).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from cm_bnb_ros.core.checks import check_count
from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.errors import BagError, ConfigError, InputError, SolverError
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.pipeline.dask_pool import make_pool
from cm_bnb_ros.pipeline.pool import PoolConfig, available_cores
from cm_bnb_ros.pipeline.settings import default
from cm_bnb_ros.pipeline.solving import SolveSettings, solve_job
from cm_bnb_ros.tools.certificates import CertificateTally, format_certificate, relative_gap
from cm_bnb_ros.tools.options import (SETTING_OPTIONS, SOLVER_OPTIONS, WINDOW_TIME_LIMIT_S,
                                      add_camera_arguments, add_command, add_setting_options,
                                      add_window_arguments, opt, settings_from_args)
from cm_bnb_ros.tools.recording import load_input

__all__ = ["START_MODES", "EstimateInterrupted", "settings_from_args", "run_estimate",
           "format_summary", "EstimateOutput", "Progress", "CertificateTally", "relative_gap",
           "format_certificate", "add_parser", "handle"]


# ================================================================ outputs and report
class Progress:
    r"""A one-line text progress bar on ``stream`` (redrawn with ``\r``), shown only when
    the stream is a terminal (or ``enabled=True``) and not ``quiet``."""

    def __init__(self, total: int, *, stream: TextIO | None = None, enabled: bool | None = None,
                 quiet: bool = False, label: str = "windows", width: int = 30,
                 min_interval_s: float = 0.1) -> None:
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            try:
                enabled = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                enabled = False
        self.enabled = bool(enabled) and not quiet
        self.total = max(int(total), 0)
        self.label = label
        self.width = width
        self.min_interval_s = min_interval_s
        self.done = 0
        self._t0 = time.monotonic()
        self._last = -math.inf
        self._shown = False

    def line(self, extra: str = "") -> str:
        """The bar's text: ``[###...] done/total label  elapsed s, ~left s left  extra``."""
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        el = time.monotonic() - self._t0
        s = (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {self.label} "
             f"{el:6.1f} s")
        if 0 < self.done < self.total:
            s += f", ~{el / self.done * (self.total - self.done):.0f} s left"
        return s + (f"  {extra}" if extra else "")

    def update(self, done: int, extra: str = "", *, force: bool = False) -> None:
        """Set the count done and redraw (at most every ``min_interval_s`` unless
        ``force`` or finished)."""
        self.done = int(done)
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.min_interval_s and self.done < self.total:
            return
        self._last = now
        self.stream.write("\r" + self.line(extra) + "\x1b[K")
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        """Draw the final state and end the line (if anything was shown)."""
        if self.enabled and self._shown:
            self.update(self.done, force=True)
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


class EstimateOutput:
    """The results bag (and CSV) of a run, written record by record.

    ``OUT.mcap`` becomes one MCAP file: the rosbag2 folder ``OUT.mcap.partial`` is written
    while the run goes and its MCAP file moved to ``OUT.mcap`` when it is closed
    (normally or after Ctrl-C); a run killed outright leaves ``OUT.mcap.partial``
    (readable with ``read_results_mcap(..., allow_partial=True)`` / ``cm-bnb evaluate
    --allow-partial``). Any other OUT is the rosbag2 folder itself.
    """

    def __init__(self, out: str | Path, csv: str | Path | None = None, *,
                 overwrite: bool = False) -> None:
        self.out = Path(out).expanduser()
        self.csv = None if csv is None else Path(csv).expanduser()
        self.single = self.out.suffix == ".mcap"
        self.bag_dir = self.out.with_name(self.out.name + ".partial") if self.single else self.out
        self.count = 0
        self._writer = None
        self._csv = None
        self.check(overwrite)

    @staticmethod
    def _remove(p: Path, what: str) -> None:
        if p.is_dir():
            files = [c for c in p.rglob("*") if c.is_file()]
            if any(c.suffix not in (".mcap", ".yaml") for c in files):
                raise ConfigError(f"{p} exists and is not a results bag (it holds other files); "
                                  f"not overwriting it: choose another {what}")
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()

    def check(self, overwrite: bool) -> None:
        """Refuse (ConfigError) existing outputs unless ``overwrite``; check the folders."""
        paths = [(self.out, "--out")] + ([(self.bag_dir, "--out")] if self.single else []) \
            + ([(self.csv, "--csv")] if self.csv is not None else [])
        if self.csv is not None and self.csv.resolve() == self.out.resolve():
            raise ConfigError("--csv and --out must be different files")
        for p, what in paths:
            if not p.parent.is_dir():
                raise ConfigError(f"cannot write {p}: the folder {p.parent} does not exist")
            if p.exists() or p.is_symlink():
                if not overwrite:
                    raise ConfigError(f"{p} already exists; pass --overwrite to replace it or "
                                      f"choose another {what}")
        self._overwrite = overwrite

    def open(self) -> None:
        """Remove what ``--overwrite`` replaces, then open the writers."""
        from cm_bnb_ros.io.results import ResultsMcapWriter
        from cm_bnb_ros.io.results_csv import ResultsCsvWriter

        if self._overwrite:
            self._remove(self.out, "--out")
            if self.single:
                self._remove(self.bag_dir, "--out")
            if self.csv is not None:
                self._remove(self.csv, "--csv")
        self._writer = ResultsMcapWriter(self.bag_dir, flush_every=1)
        if self.csv is not None:
            try:
                self._csv = ResultsCsvWriter(self.csv)
            except BaseException:
                self._writer._abort()
                shutil.rmtree(self.bag_dir, ignore_errors=True)
                raise

    def append(self, record: WindowResult) -> None:
        """Write one window's :class:`~cm_bnb_ros.core.result.WindowResult`."""
        self._writer.append(record)
        if self._csv is not None:
            self._csv.append(record)
        self.count += 1

    def close(self) -> None:
        """Close the writers; move ``OUT.mcap.partial``'s MCAP file to ``OUT.mcap``."""
        if self._csv is not None:
            self._csv.close()
        if self._writer is None:
            return
        w, self._writer = self._writer, None
        w.close()
        if self.single:
            inner = self.bag_dir / f"{self.bag_dir.name}.mcap"
            try:
                os.replace(inner, self.out)
                shutil.rmtree(self.bag_dir)
            except OSError as e:
                raise BagError(f"cannot move the results {inner} to {self.out}: "
                               f"{e.strerror or e}") from None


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
    window = opt(args, "window", default("window_s"))
    if not (isinstance(window, (int, float)) and math.isfinite(window) and window > 0):
        raise ConfigError(f"--window must be a positive number of seconds; got {window!r}")
    max_events = getattr(args, "max_events", None)
    if max_events is not None and (isinstance(max_events, bool) or int(max_events) != max_events
                                   or max_events < 1):
        raise ConfigError(f"--max-events must be an integer >= 1; got {max_events!r}")
    seed = opt(args, "seed", default("seed"))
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
    losses, unplaced = [], 0  # a bag's lost chunks and bad packets, in the events' clock
    if inp.read_report is not None:
        from cm_bnb_ros.pipeline.loss import bag_losses, bag_seq_gaps

        rep = inp.read_report
        gaps = bag_seq_gaps(inp.path, rep.topic) if rep.n_lost else []
        losses, unplaced = bag_losses(inp.events.t, rep, gaps)
    windows, wreport = cut_windows(inp.events, window_s, frame_id=inp.frame_id,
                                   max_events=max_events, seed=seed, losses=losses)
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
    lossy = 0

    def emit(rec: WindowResult) -> None:
        nonlocal solver_s, lossy
        output.append(rec)
        lossy += int(rec.ok and rec.lost)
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
    summary["loss"] = {"spans": len(losses), "packets": sum(k for _, _, k in losses),
                       "unplaced_packets": unplaced,
                       "incomplete": statuses.get(str(Status.INCOMPLETE), 0),
                       "solved_with_loss": lossy, "max_loss": settings.max_loss}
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
    unsolved = (str(Status.SKIPPED), str(Status.ERROR), str(Status.INCOMPLETE))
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
        "incomplete": statuses.get(unsolved[2], 0),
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


def loss_line(loss: dict) -> str:
    """The summary's ``loss`` line of the summary's ``loss`` dict."""
    text = (f"{loss['packets']} lost packet(s) placed in {loss['spans']} span(s): "
            f"{loss['incomplete']} window(s) incomplete (lost more than --max-loss "
            f"{loss['max_loss']:g} of their span: not solved), {loss['solved_with_loss']} solved "
            "with a smaller loss (flagged in their records: lost_packets, lost_ns)")
    if loss["unplaced_packets"]:
        text += (f"; {loss['unplaced_packets']} packet(s) lost to seq gaps could not be placed "
                 "in time: the windows they fell in are not flagged")
    return text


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
        f"{s['skipped']} skipped, {s['errors']} errors"
        + (f", {s['incomplete']} incomplete" if s.get("incomplete") else "") + "; statuses "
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
    loss = s.get("loss") or {}
    if loss.get("spans") or loss.get("unplaced_packets"):
        lines.append(f"loss       {loss_line(loss)}")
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


# ================================================================= the command line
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
a record with status 'skipped' or 'error' (omega NaN) and listed in the report. A window
that lost events (a damaged chunk, an undecodable packet of a bag) over more than
--max-loss of its span is not solved: status 'incomplete'; one that lost less is solved
and flagged (its record's lost_packets and lost_ns)."""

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
                  span, contrast, upper_bound, gap, certified_radius, status, iterations,
                  events, seconds)
  (any other OUT is a rosbag2 folder). Records are written in window order as they are
  done: after Ctrl-C OUT holds every finished window; a run killed outright leaves the
  folder OUT.partial ('cm-bnb evaluate --allow-partial' reads it). --csv writes the
  same records as CSV. The end-of-run report (stdout; --json: one JSON object) gives
  the counts, how many solved windows are certified, the median and max relative
  gap (upper_bound - contrast) / |contrast| of the method's objective and of the
  certified radius (rad/s: no omega farther than it from the estimate is better than
  it beyond the tolerance; 0 when certified; also in each record), the loss (windows
  incomplete or flagged, the lost packets placed in time), the windowing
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


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """The ``estimate`` subcommand: every window of a recording."""
    p = add_command(subparsers, "estimate",
                    help="estimate omega in every window of a bag or events.txt",
                    description=_ESTIMATE_DESCRIPTION, epilog=_ESTIMATE_EPILOG,
                    handler=handle)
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
    add_setting_options(sol, SOLVER_OPTIONS + ("min_events", "max_loss"))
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


def handle(args: argparse.Namespace) -> int:
    """Run ``cm-bnb estimate``: print the end-of-run report (also when interrupted)."""
    try:
        summary = run_estimate(args)
    except EstimateInterrupted as exc:
        print(json.dumps(exc.summary) if args.json else format_summary(exc.summary), flush=True)
        raise KeyboardInterrupt from None
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0
