"""What the bench scripts share: this tree on ``sys.path``, the parser with ``--out`` (and
``--quick``), the machine a run was measured on, and writing the results.

* :func:`use_this_tree` -- the repository (and ``bench/``, for the scripts that borrow
  each other's windows) first on ``sys.path``, so ``cm_bnb_ros`` is this tree's; call it
  before importing the package (a script that measures another tree does not call it).
* :func:`parser` -- an ``argparse`` parser described by the script docstring's first line,
  with ``--out`` (the results path without its suffix, default ``bench/results/NAME``) and,
  where the script has a quick mode, ``--quick``.
* :func:`machine` -- the machine, cores, python, date and load average of a run;
  :func:`machine_line` -- the same as the sentence a report opens with; :func:`cpu_model`
  -- the processor's model name.
* :func:`add_row` -- a result row kept and printed as one JSON line (a long run's progress).
* :func:`heading` and :func:`write_results` -- a report that is a heading and one table
  (``OUT.md``, the rows as ``OUT.json``, the table on stdout); :func:`write_table` -- the
  same under a title and one paragraph (the paragraph printed too); :func:`write_report` --
  any markdown text as ``OUT.md`` and, given data, ``OUT.json``.

What the solver benchmarks share beyond this (their windows and solver settings) is in
``_windows.py``.

Run a script as ``.venv/bin/python bench/bench_<name>.py`` (its folder is then on
``sys.path``, which is how ``from _harness import ...`` resolves).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "bench"
RESULTS = BENCH / "results"

__all__ = ["REPO", "BENCH", "RESULTS", "use_this_tree", "parser", "machine", "machine_line",
           "cpu_model", "add_row", "heading", "write_results", "write_table", "write_report"]


def use_this_tree(*extra: str | Path) -> Path:
    """Put the repository, ``bench/`` and the ``extra`` folders (relative to the repository,
    e.g. ``"test"`` for its process helpers) first on ``sys.path``, in that order, once
    each; returns the repository."""
    for p in reversed([REPO, BENCH, *(REPO / e for e in extra)]):
        s = str(p)
        if s in sys.path:
            sys.path.remove(s)
        sys.path.insert(0, s)
    return REPO


def parser(doc: str | None, name: str | None, *, quick: str | None = None,
           out_help: str | None = None, description: str | None = None,
           **kwargs: Any) -> argparse.ArgumentParser:
    """A parser with ``--out`` (default ``bench/results/<name>``; none if ``name`` is None,
    for a script that only prints) and, if ``quick`` (its help text) is given, ``--quick``;
    described by ``description``, else the first line of ``doc`` (the script's
    ``__doc__``). ``kwargs`` go to ``ArgumentParser``."""
    text = description if description is not None else (doc or "").strip().splitlines()[0]
    ap = argparse.ArgumentParser(description=text, **kwargs)
    if name is not None:
        ap.add_argument("--out", default=str(RESULTS / name),
                        help=out_help or "results path without suffix (.md and .json are written)")
    if quick:
        ap.add_argument("--quick", action="store_true", help=quick)
    return ap


def machine() -> dict:
    """The machine of a run: ``cpu`` (processor, else architecture), ``arch``, ``host``,
    ``cores`` (this process may run on), ``nproc`` (the machine's), ``python``, ``date``
    (local, minutes) and ``load`` (1, 5, 15 min load average)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cores = os.cpu_count() or 1
    return {"cpu": platform.processor() or platform.machine(), "arch": platform.machine(),
            "host": platform.node(), "cores": cores, "nproc": os.cpu_count(),
            "python": platform.python_version(), "date": time.strftime("%Y-%m-%d %H:%M"),
            "load": [round(v, 2) for v in os.getloadavg()]}


def machine_line(m: dict | None = None, cores: str | None = None, then: str | None = None) -> str:
    """``Machine: CPU, N cores (shared), python X; DATE.`` of :func:`machine` ``m`` (None:
    now); ``cores`` replaces the cores part (e.g. ``"1 core (numba serial)"``); ``then``, if
    given, follows the date after a semicolon (``...; DATE; THEN``) in place of the full stop."""
    m = m or machine()
    return (f"Machine: {m['cpu']}, {cores or str(m['cores']) + ' cores (shared)'}, python "
            f"{m['python']}; {m['date']}" + (f"; {then}" if then is not None else "."))


def cpu_model(fallback: str | None = None) -> str:
    """The processor's model name (``/proc/cpuinfo``); where there is none, ``fallback``, else
    :func:`machine`'s ``cpu``."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return fallback if fallback is not None else platform.processor() or platform.machine()


def add_row(rows: list[dict], row: dict) -> dict:
    """Append ``row`` to ``rows`` and print it as one JSON line, flushed (a long run's
    progress); returns it."""
    rows.append(row)
    print(json.dumps(row), flush=True)
    return row


def heading(title: str, text: str) -> list[str]:
    """``# title``, then one paragraph: the time (UTC), the machine, "one core", ``text``."""
    stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    return [f"# {title}", "", f"{stamp}, {platform.processor() or platform.machine()}, one "
            f"core. {text}", ""]


def _stem(out: str | Path) -> Path:
    p = Path(out)
    return p.with_suffix("") if p.suffix in (".md", ".json") else p


def write_report(out: str | Path, text: str, data: Any = None) -> list[str]:
    """Write ``text`` as ``OUT.md`` and, if ``data`` is not None, ``data`` as ``OUT.json``
    (indented; numpy scalars as floats); ``out`` may end in ``.md``. Creates the folder;
    returns the paths written."""
    stem = _stem(out)
    stem.parent.mkdir(parents=True, exist_ok=True)
    md = Path(f"{stem}.md")
    md.write_text(text.rstrip("\n") + "\n")
    paths = [str(md)]
    if data is not None:
        js = Path(f"{stem}.json")
        js.write_text(json.dumps(data, indent=1, default=float) + "\n")
        paths.append(str(js))
    return paths


def write_results(out: str, head: list[str], table: list[str], rows: list[dict]) -> None:
    """Write ``out + ".md"`` (``head`` then ``table``, one line each) and ``out + ".json"``
    (``rows``), and print the table."""
    write_report(out, "\n".join(head + table), rows)
    print("\n".join(table))


def write_table(out: str, title: str, paragraph: str, table: list[str], rows: list[dict]) -> None:
    """Print ``paragraph`` and :func:`write_results` ``# title``, the paragraph and ``table``
    (``rows`` as ``out + ".json"``)."""
    print(paragraph)
    write_results(out, [f"# {title}", "", paragraph, ""], table, rows)
