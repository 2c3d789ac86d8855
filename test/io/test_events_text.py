"""cm_bnb_ros.io.events_text: an events.txt read up to, or (skip_bad) past, its bad lines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import requires_shared, shared_dir

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.ecd import read_events_txt
from cm_bnb_ros.io.events_text import BACKWARD_TOLERANCE_S, read_events_text

GOOD = [f"{1.5 + 1e-4 * k:.9f} {k % 50} {k % 40} {k % 2}" for k in range(200)]

#: (bad line, what the report says about it)
BAD = {
    "garbage": ("@!garbage here", "expected 4 columns 't x y p', got 2"),
    "nan": ("nan 3 4 1", "column t is 'nan', not a finite number"),
    "negative": ("-5 3 4 1", "time t = -5 s is negative"),
    "future": ("3000000000.5 3 4 1", "beyond a ROS time stamp's range"),
    "backwards": ("0.9 3 4 1", "time t = 0.9 s goes back 0.6"),
    "pixel": ("1.5106 3.5 4 1", "pixel x = 3.5 is not a whole number"),
    "polarity": ("1.5106 3 4 2", "polarity p is '2'"),
    "word": ("1.5106 three 4 1", "column x is 'three', not a number"),
    "columns": ("1.5106 3 4 1 9", "expected 4 columns 't x y p', got 5"),
}


def _write(tmp_path: Path, lines: list[str], name: str = "events.txt") -> Path:
    p = tmp_path / name
    p.write_text("# t x y p\n" + "\n".join(lines) + "\n")
    return p


def test_a_good_file_reads_as_the_strict_reader_reads_it(tmp_path: Path) -> None:
    p = _write(tmp_path, GOOD)
    ev, rep = read_events_text(p)
    assert ev.equals(read_events_txt(p))
    assert (rep.n_lines, rep.n_events, rep.n_bad, rep.stopped_at) == (200, 200, 0, None)
    assert rep.summary() == f"{p}: 200 lines, 200 events"
    # a small step back is not a bad line (the window cutter drops late events)
    lines = GOOD[:10] + [f"{1.5009 - BACKWARD_TOLERANCE_S / 2:.9f} 1 1 1"] + GOOD[10:]
    ev2, rep2 = read_events_text(_write(tmp_path, lines, "jitter.txt"))
    assert rep2.n_bad == 0 and len(ev2) == 201


@pytest.mark.parametrize("kind", sorted(BAD))
def test_a_bad_line_stops_the_read_or_is_skipped(tmp_path: Path, kind: str) -> None:
    bad, what = BAD[kind]
    lines = GOOD[:120] + [bad] + GOOD[120:]
    p = _write(tmp_path, lines)
    ev, rep = read_events_text(p)
    want_before = read_events_txt(_write(tmp_path, GOOD[:120], "before.txt"))
    assert ev.equals(want_before)  # exactly the file as if it ended before the bad line
    assert rep.stopped_at == 122 and rep.n_bad == 1 and rep.n_lines == 121  # + a comment line
    assert rep.bad_lines == [f"line 122: {rep.bad_lines[0].split(': ', 1)[1]}"]
    assert what in rep.bad_lines[0], rep.bad_lines
    assert "stopped at line 122" in rep.summary() and "--skip-bad" in rep.summary()
    ev2, rep2 = read_events_text(p, skip_bad=True)
    assert ev2.equals(read_events_txt(_write(tmp_path, GOOD, "without.txt")))
    assert rep2.stopped_at is None and rep2.n_bad == 1 and rep2.n_events == 200
    assert "1 bad line(s) skipped (first: line 122: " in rep2.summary()


def test_many_bad_lines_are_counted_and_the_first_few_listed(tmp_path: Path) -> None:
    lines = []
    for k, line in enumerate(GOOD):
        lines.append(line)
        if k % 20 == 5:
            lines.append("junk")
    ev, rep = read_events_text(_write(tmp_path, lines), skip_bad=True)
    assert len(ev) == 200 and rep.n_bad == 10 and len(rep.bad_lines) == 5
    ev1, rep1 = read_events_text(_write(tmp_path, lines, "b.txt"))
    assert len(ev1) == 6 and rep1.stopped_at == 8


def test_not_utf8_and_big_times_and_nothing_good(tmp_path: Path) -> None:
    p = tmp_path / "bin.txt"
    p.write_bytes(("\n".join(GOOD[:5]) + "\n").encode() + b"\xff\xfe 1 2 3\n"
                  + ("\n".join(GOOD[5:9]) + "\n").encode())
    ev, rep = read_events_text(p, skip_bad=True)
    assert len(ev) == 9 and "line 6: not UTF-8 text" in rep.bad_lines[0]
    # Unix-epoch stamps: exact nanoseconds on the line-by-line path too
    epoch = ["1468939993.123456789 1 2 1", "1468939993.123457001 3 4 0", "x"]
    ev, rep = read_events_text(_write(tmp_path, epoch, "epoch.txt"))
    assert ev.t.tolist() == [1468939993123456789, 1468939993123457001] and rep.n_bad == 1
    ev, rep = read_events_text(_write(tmp_path, ["junk", "-1 2 3 1"], "none.txt"), skip_bad=True)
    assert len(ev) == 0 and rep.n_bad == 2 and ev.t.dtype == np.int64
    with pytest.raises(InputError, match="does not exist"):
        read_events_text(tmp_path / "missing.txt")


@requires_shared
def test_real_events_read_identically() -> None:
    p = shared_dir() / "data" / "real" / "stppp_dynamic_rotation" / "events.txt"
    ev, rep = read_events_text(p)
    assert ev.equals(read_events_txt(p)) and rep.n_bad == 0 and len(ev) == 30_000
