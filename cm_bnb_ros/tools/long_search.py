"""The command line's long searches: checkpoints, resuming, progress, signals, workers.

``cm-bnb solve`` (one window) and ``cm-bnb certify`` (every window of a recording) share
these options (:func:`add_search_options`) and :class:`LongSearch`, which turns them into
a :class:`~cm_bnb_ros.core.search.bnb.SearchControl` for each search:

* ``--checkpoint FILE`` (every ``--checkpoint-every`` seconds and when the search ends,
  also on SIGINT/SIGTERM) and ``--resume FILE`` (continue a checkpointed search: refused,
  with what differs, for another window or other settings; it keeps saving to the same file
  unless ``--checkpoint`` names another);
* progress: a line on the terminal (stderr, when it is one) and ``--progress FILE``: one
  JSON object per report (``-``: stderr), every ``--progress-every`` seconds and at the end;
* SIGINT / SIGTERM end the search between steps with status ``interrupted`` (its result is
  printed and its checkpoint saved); a second signal acts as usual (ends the process);
* ``--workers N`` / ``--scheduler tcp://HOST:PORT``: the search's bounds on N local worker
  processes or on a Dask cluster (:mod:`cm_bnb_ros.pipeline.farm`).

Light at import (argparse only); the solver is imported when a search starts.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path
from typing import IO, Any

from cm_bnb_ros.errors import ConfigError

__all__ = ["add_search_options", "LongSearch", "format_progress"]


def add_search_options(g: argparse._ArgumentGroup, *, per_window: bool = False) -> None:
    """The long-search options (see the module docstring) in group ``g``; ``per_window``:
    ``--checkpoint``/``--resume`` name a directory (one file per window)."""
    what = "DIR" if per_window else "FILE"
    g.add_argument("--checkpoint", metavar=what, default=None,
                   help=("save each window's search state in DIR (window-INDEX.npz)" if per_window
                         else "save the search's state to FILE (an .npz) every --checkpoint-every "
                              "seconds, at the end and on SIGINT/SIGTERM"))
    g.add_argument("--checkpoint-every", type=float, default=60.0, metavar="S",
                   help="seconds between checkpoints (default 60)")
    if per_window:
        g.add_argument("--resume", action="store_true",
                       help="continue an interrupted run: skip the windows already in --out, "
                            "continue the interrupted one from --checkpoint DIR")
    else:
        g.add_argument("--resume", metavar="FILE", default=None,
                       help="continue the search saved in FILE (same events, camera and "
                            "settings; it keeps saving there unless --checkpoint is given)")
    g.add_argument("--progress", metavar="FILE", default=None,
                   help="write a JSON line of progress (seconds, boxes, bounds, lower, upper, "
                        "rel_gap, certified_radius) every --progress-every seconds to FILE "
                        "('-': stderr)")
    g.add_argument("--progress-every", type=float, default=1.0, metavar="S",
                   help="seconds between progress reports (default 1)")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="bound the search's boxes on N local worker processes (default: in "
                        "this process)")
    g.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="bound the search's boxes on the workers of this Dask scheduler")


def format_progress(p: Any) -> str:
    """A one-line rendering of a :class:`~cm_bnb_ros.core.search.bnb.Progress`."""
    gap = "n/a" if not math.isfinite(p.rel_gap) else f"{100 * p.rel_gap:.3g} %"
    return (f"{p.seconds:8.1f} s  {p.iterations} boxes  {p.bound_evaluations} bounds  "
            f"contrast {p.lower:.6g}  bound {p.upper:.6g}  gap {gap}  "
            f"radius {p.certified_radius:.3g} rad/s")


class LongSearch:
    """The long-search options of one command, checked once (:meth:`from_args`), and what
    each search of it gets (:meth:`control`). Use as a context manager around the searches:
    it installs the signal handlers and closes the progress file and the workers."""

    def __init__(self, *, checkpoint: str | None, checkpoint_every: float, resume: str | None,
                 progress: str | None, progress_every: float, workers: int | None,
                 scheduler: str | None, terminal: IO[str] | None) -> None:
        for name, v in (("--checkpoint-every", checkpoint_every),
                        ("--progress-every", progress_every)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number of seconds; got {v!r}")
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or workers < 1):
            raise ConfigError(f"--workers must be a positive integer; got {workers!r}")
        if workers is not None and scheduler is not None:
            raise ConfigError("--workers and --scheduler exclude each other: --workers starts "
                              "local worker processes, --scheduler uses a Dask cluster's")
        self.checkpoint = checkpoint if checkpoint is not None else resume
        self.checkpoint_every = float(checkpoint_every)
        self.resume = resume
        self.progress_path = progress
        self.progress_every = float(progress_every)
        self.workers = workers
        self.scheduler = scheduler
        self.terminal = terminal
        self.stopped = False
        self._file: IO[str] | None = None
        self._farm: Any = None
        self._line = 0  # length of the terminal line written last

    @classmethod
    def from_args(cls, args: Any) -> LongSearch:
        """From the parsed options of :func:`add_search_options` (missing ones: unset; with
        ``per_window`` options, ``--checkpoint DIR`` and ``--resume`` are the command's to
        apply per search: :meth:`control`'s arguments)."""
        err = sys.stderr
        per_window = isinstance(getattr(args, "resume", None), bool)
        return cls(checkpoint=None if per_window else getattr(args, "checkpoint", None),
                   checkpoint_every=getattr(args, "checkpoint_every", 60.0),
                   resume=None if per_window else getattr(args, "resume", None),
                   progress=getattr(args, "progress", None),
                   progress_every=getattr(args, "progress_every", 1.0),
                   workers=getattr(args, "workers", None),
                   scheduler=getattr(args, "scheduler", None),
                   terminal=err if getattr(err, "isatty", lambda: False)() else None)

    # ------------------------------------------------------------------ context
    def __enter__(self) -> LongSearch:
        if self.progress_path == "-":
            self._file = sys.stderr
        elif self.progress_path is not None:
            try:
                self._file = open(self.progress_path, "a", encoding="utf-8")
            except OSError as e:
                raise ConfigError(f"--progress {self.progress_path}: cannot open: "
                                  f"{e.strerror or e}") from None
        self._old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread: no handlers (stop only by the caller)
                break
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        if self._file is not None and self._file is not sys.stderr:
            self._file.close()
        if self._farm is not None:
            self._farm.close()
            self._farm = None
        self._end_line()

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.stopped = True
        for sig, old in self._old.items():  # a second signal acts as it would have
            signal.signal(sig, old)

    # ------------------------------------------------------------------ per search
    def control(self, problem: Any, config: Any, *, checkpoint: str | Path | None = None,
                resume: str | Path | None = None, label: str = "") -> Any:
        """The :class:`~cm_bnb_ros.core.search.bnb.SearchControl` of one search of
        ``problem`` with ``config`` (a BnBConfig); ``checkpoint``/``resume``: this search's
        files (default: the command's); ``label`` prefixes its progress (``window 3``).

        Raises:
            InputError: the checkpoint to resume is missing, damaged or of another search.
        """
        from cm_bnb_ros.core.search.bnb import SearchControl
        from cm_bnb_ros.core.search.checkpoint import load_checkpoint

        ck = self.checkpoint if checkpoint is None else checkpoint
        res = self.resume if resume is None else resume
        state = load_checkpoint(res, problem, config) if res is not None else None

        def progress(p: Any) -> None:
            if self._file is not None:
                d = p.as_dict()
                if label:
                    d = {"search": label, **d}
                self._file.write(json.dumps(d, allow_nan=False) + "\n")
                self._file.flush()
            if self.terminal is not None:
                text = f"{label + ': ' if label else ''}{format_progress(p)}"
                self.terminal.write("\r" + text.ljust(self._line))
                self.terminal.flush()
                self._line = len(text)
                if p.final:
                    self._end_line()

        want = self._file is not None or self.terminal is not None
        return SearchControl(progress=progress if want else None,
                             progress_every=self.progress_every, checkpoint=ck,
                             checkpoint_every=self.checkpoint_every, resume=state,
                             stop=lambda: self.stopped)

    def _end_line(self) -> None:
        if self.terminal is not None and self._line:
            self.terminal.write("\n")
            self.terminal.flush()
            self._line = 0

    def engine(self, problem: Any, config: Any) -> Any:
        """The engine factory of ``--workers``/``--scheduler`` (None: the default, in this
        process). The workers start on the first call and serve every later search."""
        if self.workers is None and self.scheduler is None:
            return None
        from cm_bnb_ros.pipeline import farm

        if self._farm is None:
            try:
                self._farm = farm.make_farm(self.workers, scheduler_address=self.scheduler,
                                            threads=int(config.threads))
                self._farm.start()  # its errors name the options, before the search's time
            except ConfigError as e:
                raise ConfigError(e.renamed({"workers": "--workers",
                                             "scheduler_address": "--scheduler"})) from None
        return self._farm.engine
