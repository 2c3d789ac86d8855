"""Writing a benchmark's results: ``OUT.md`` (a heading and a markdown table) and
``OUT.json`` (the rows), and the table on stdout."""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path


def heading(title: str, text: str) -> list[str]:
    """``# title``, then one paragraph: the time (UTC), the machine, "one core", ``text``."""
    stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    return [f"# {title}", "", f"{stamp}, {platform.processor() or platform.machine()}, one "
            f"core. {text}", ""]


def write_results(out: str, head: list[str], table: list[str], rows: list[dict]) -> None:
    """Write ``out + ".md"`` (``head`` then ``table``, one line each) and ``out + ".json"``
    (``rows``), and print the table."""
    Path(out + ".md").write_text("\n".join(head + table) + "\n")
    Path(out + ".json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n".join(table))
