"""``cm-bnb estimate``'s output: the results bag (and CSV) and the progress bar.

* :class:`EstimateOutput` -- ``OUT.mcap`` (or a rosbag2 folder) and an optional CSV,
  written window by window (:class:`~cm_bnb_ros.io.results.ResultsMcapWriter`,
  :class:`~cm_bnb_ros.io.results.ResultsCsvWriter`) from
  :class:`~cm_bnb_ros.core.result.WindowResult` records, so an interrupted run keeps what
  it has; existing outputs are refused unless ``--overwrite``.
* :class:`Progress` -- a one-line text progress bar on stderr (terminals only).
* :class:`CertificateTally` -- how many solved windows are certified, and the median and
  max relative gap (:func:`relative_gap`) of a BnB run, for the end-of-run summary
  (:meth:`CertificateTally.summary`, :func:`format_certificate`).
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import BagError, ConfigError

__all__ = ["EstimateOutput", "Progress", "CertificateTally", "relative_gap",
           "format_certificate"]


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


def relative_gap(record: WindowResult) -> float:
    """The relative gap ``gap / |C|`` of a window's certificate, ``C`` the value of the
    method's objective at its omega (the record's ``objective``; the record's ``contrast``
    may be another objective's); 0 for ``gap == 0``, inf for ``C == 0 < gap``, NaN
    without a certificate (local methods, unsolved windows) or without ``objective`` (a
    record read back from a results file, which keeps no objective)."""
    gap, ub, objective = float(record.gap), float(record.upper_bound), float(record.objective)
    if not (math.isfinite(gap) and math.isfinite(ub) and math.isfinite(objective)):
        return math.nan
    if gap == 0.0:
        return 0.0
    return math.inf if objective == 0.0 else gap / abs(objective)


@dataclass
class CertificateTally:
    """The certificates of a BnB run's windows, added one by one (:meth:`add`).

    Attributes:
        tol, rel_tol: the run's tolerances (a window is certified, status ``optimal``,
            when ``upper_bound <= C + max(tol, rel_tol * C)``).
        solved: windows with an estimate (not skipped / error).
        certified: of those, the certified ones.
        rel_gaps: the finite or infinite :func:`relative_gap` of every solved window that
            has one, in the order added.
    """

    tol: float
    rel_tol: float
    solved: int = 0
    certified: int = 0
    rel_gaps: list[float] = field(default_factory=list)

    def add(self, record: WindowResult) -> None:
        """Count ``record`` (unsolved windows are not counted)."""
        if not record.ok:
            return
        self.solved += 1
        self.certified += int(record.certified)
        g = relative_gap(record)
        if not math.isnan(g):
            self.rel_gaps.append(g)

    def summary(self) -> dict:
        """JSON-ready: ``solved``, ``certified``, ``tol``, ``rel_tol``, ``with_gap`` (windows
        with a gap), ``rel_gap_median`` and ``rel_gap_max`` (None where there is no gap or
        the value is not finite)."""
        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        g = np.asarray(self.rel_gaps, np.float64)
        return {"solved": self.solved, "certified": self.certified, "tol": self.tol,
                "rel_tol": self.rel_tol, "with_gap": int(g.size),
                "rel_gap_median": finite(float(np.median(g))) if g.size else None,
                "rel_gap_max": finite(float(g.max())) if g.size else None}


def _percent(v: float | None) -> str:
    if v is None:
        return "n/a"
    p = 100.0 * v
    return f"{p:.3g} %" if p < 100.0 else f"{p:,.0f} %"


def format_certificate(cert: dict | None, method: str) -> str:
    """What the summary's ``certified`` line says, e.g. ``3 of 120 windows at rel gap <= 1
    %; median rel gap 45 %, max 130 %``; ``cert`` is :meth:`CertificateTally.summary`
    (None: ``method`` is a local one, without a certificate)."""
    if cert is None:
        return f"none ({method} is a local method: no certificate)"
    tol, rel = cert["tol"], cert["rel_tol"]
    if tol == 0:
        at = f"rel gap <= {_percent(rel)}"
    elif rel == 0:
        at = f"gap <= {tol:g}"
    else:
        at = f"gap <= max({tol:g}, {_percent(rel)} of the contrast)"
    line = f"{cert['certified']} of {cert['solved']} windows at {at}"
    if cert["with_gap"] == 0:
        return line + "; no gaps"
    med, top = cert["rel_gap_median"], cert["rel_gap_max"]
    return (line + f"; median rel gap {'inf' if med is None else _percent(med)}, "
            f"max {'inf' if top is None else _percent(top)}")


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
