"""``cm-bnb estimate`` and ``cm-bnb evaluate`` on a bag that lost a chunk (issue 23).

A copy of the bundled ``bags/sim_fast_dense.mcap`` (25 windows of 10 ms, 8 MCAP chunks) in
tmp_path with the compressed bytes of one chunk changed: its ~28 ms of events are lost.
Every window that lost events is flagged (``lost_packets``, ``lost_ns``), those that lost
more than ``--max-loss`` of their span are ``incomplete`` (not solved, the reason in the
summary), the slots whose events are all gone have no record, and every other window is
estimated exactly as from the intact bag (``--start zero``: windows independent). The
evaluation says how many ground-truth windows have no estimate, and why.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import REPO_ROOT

from cm_bnb_ros.core.result import Status
from cm_bnb_ros.io.bags import read_events
from cm_bnb_ros.io.results import read_results_mcap
from cm_bnb_ros.tools.cli import run_captured

SIM = REPO_ROOT / "bags" / "sim_fast_dense.mcap"
# no --max-events: the cap's subsets are seeded by the window index, which the lost
# windows shift
ARGS = ["--events-topic", "/event_camera/events", "--method", "gd", "--start", "zero",
        "--workers", "1", "--quiet"]


def _damaged(tmp_path, chunk: int):
    from mcap.reader import make_reader

    data = bytearray(SIM.read_bytes())
    with open(SIM, "rb") as f:
        c = list(make_reader(f).get_summary().chunk_indexes)[chunk]
    mid = c.chunk_start_offset + c.chunk_length // 2
    data[mid:mid + 4] = bytes(b ^ 0x5A for b in data[mid:mid + 4])
    p = tmp_path / "damaged_bag.mcap"
    p.write_bytes(bytes(data))
    return p


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loss")
    bad = _damaged(tmp, 3)
    out = {}
    for name, bag in (("intact", SIM), ("damaged", bad)):
        rc, stdout, err = run_captured(["estimate", bag, *ARGS, "--out", tmp / f"{name}.mcap",
                                        "--json"])
        assert rc == 0, err
        out[name] = {"bag": bag, "summary": json.loads(stdout),
                     "records": read_results_mcap(tmp / f"{name}.mcap"), "out": tmp / f"{name}.mcap"}
    out["tmp"] = tmp
    return out


def test_a_damaged_chunk_flags_its_windows_and_leaves_the_others_as_they_were(runs):
    _ev, rep = read_events(runs["damaged"]["bag"])
    (span,) = rep.lost  # the damaged chunk: bag times and messages lost
    assert span.messages > 0
    intact = {r.start_ns: r for r in runs["intact"]["records"]}
    damaged = runs["damaged"]["records"]
    assert all(not r.lost for r in intact.values()) and len(intact) >= 20
    flagged = [r for r in damaged if r.lost]
    assert 1 <= len(flagged) <= 2, [(r.index, r.lost_packets, r.lost_ns) for r in damaged]
    for r in damaged:
        if not r.lost:  # an intact window: its estimate is the intact bag's
            ref = intact[r.start_ns]
            assert np.array_equal(r.omega, ref.omega) and r.status == ref.status
            continue
        assert r.lost_packets == span.messages and r.lost_ns > 0
        if r.loss_fraction > 0.1:
            assert r.status is Status.INCOMPLETE and np.all(np.isnan(r.omega))
            assert "more than max_loss 0.1" in r.error or r.error == ""  # files keep no error
        else:
            assert r.ok
    # the slots whose events are all in the lost chunk have no record
    lost_ms = (span.end_ns - span.start_ns) / 1e6
    missing = sorted(set(intact) - {r.start_ns for r in damaged})
    assert len(missing) >= int(lost_ms // 10) - 1 >= 1, (missing, lost_ms)
    s = runs["damaged"]["summary"]
    loss = s["loss"]
    assert (loss["spans"], loss["packets"]) == (1, span.messages)
    n_incomplete = sum(r.status is Status.INCOMPLETE for r in damaged)
    assert loss["incomplete"] == s["incomplete"] == n_incomplete
    assert loss["solved_with_loss"] == sum(r.ok and r.lost for r in damaged)
    assert loss["incomplete"] >= 1  # this chunk cuts a window by more than 10 %
    for p in s["problems"]:
        if p["status"] == "incomplete":
            assert p["reason"].startswith(f"lost {span.messages} packet(s) over ")
            assert p["reason"].endswith("more than max_loss 0.1 of it): not solved, not published")


def test_the_summary_names_the_loss_and_max_loss_moves_the_line(runs):
    tmp = runs["tmp"]
    rc, text, err = run_captured(["estimate", runs["damaged"]["bag"], *ARGS, "--out",
                                  tmp / "text.mcap"])
    assert rc == 0, err
    (line,) = [x for x in text.splitlines() if x.startswith("loss ")]
    s = runs["damaged"]["summary"]
    assert (f"{s['loss']['packets']} lost packet(s) placed in 1 span(s): "
            f"{s['incomplete']} window(s) incomplete (lost more than --max-loss 0.1") in line
    # --max-loss 1: nothing is incomplete, the same windows are flagged
    rc, out, err = run_captured(["estimate", runs["damaged"]["bag"], *ARGS, "--max-loss", "1",
                                 "--out", tmp / "all.mcap", "--json"])
    assert rc == 0, err
    recs = read_results_mcap(tmp / "all.mcap")
    assert json.loads(out)["incomplete"] == 0 and all(r.ok for r in recs)
    flagged = [r.start_ns for r in runs["damaged"]["records"] if r.lost]
    assert [r.start_ns for r in recs if r.lost] == flagged
    rc, out, err = run_captured(["estimate", runs["damaged"]["bag"], *ARGS, "--max-loss", "2",
                                 "--out", tmp / "bad.mcap"])
    assert rc == 2 and "--max-loss must be at most 1" in err, err


def test_evaluate_says_which_ground_truth_windows_have_no_estimate(runs):
    rc, out, err = run_captured(["evaluate", runs["damaged"]["out"], "--ground-truth", SIM,
                                 "--gt-topic", "/ground_truth/twist", "--json"])
    assert rc == 0, err
    (row,) = json.loads(out)["methods"]
    cov = row["ground_truth_windows"]
    damaged = runs["damaged"]["records"]
    n_inc = sum(r.status is Status.INCOMPLETE for r in damaged)
    assert row["left_out"]["incomplete"] == n_inc and cov["incomplete"] == n_inc
    assert cov["missing"] >= 1 and cov["estimated"] == row["n"]
    assert cov["windows"] == cov["estimated"] + cov["incomplete"] + cov["missing"] \
        + cov["skipped"] + cov["error"]
    rc, text, err = run_captured(["evaluate", runs["damaged"]["out"], "--ground-truth", SIM,
                                  "--gt-topic", "/ground_truth/twist"])
    assert rc == 0, err
    assert (f"{cov['windows'] - cov['estimated']} of the {cov['windows']} ground-truth windows "
            f"have no estimate: {n_inc} incomplete (lost events)") in text
    # the intact bag: every ground-truth window estimated, no such note
    rc, out, err = run_captured(["evaluate", runs["intact"]["out"], "--ground-truth", SIM,
                                 "--gt-topic", "/ground_truth/twist", "--json"])
    (row,) = json.loads(out)["methods"]
    assert row["ground_truth_windows"]["missing"] == 0 and row["left_out"]["incomplete"] == 0
    assert row["ground_truth_windows"]["estimated"] == row["ground_truth_windows"]["windows"]


def test_seq_gaps_in_a_bag_are_placed_and_flag_their_windows(runs):
    """A copy of the bag without event packets 20 and 41-42 (their seq numbers missing):
    the gaps are found again with their bag times, placed at the holes they left, and
    the windows there flagged (incomplete: a 4 ms packet is 40 % of a 10 ms window); the
    others are the intact bag's."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from cm_bnb_ros.io.bags import open_bag
    from cm_bnb_ros.pipeline.loss import bag_seq_gaps

    tmp = runs["tmp"]
    src, dst = SIM, tmp / "gaps_bag"
    drop = {20, 41, 42}
    with open_bag(src) as b, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=b.typestore)
                 for c in b.connections}
        k = 0
        for m in b.raw_messages():
            if m.topic == "/event_camera/events":
                k += 1
                if k - 1 in drop:
                    continue
            w.write(conns[m.topic], m.timestamp_ns, bytes(m.data))
    gaps = bag_seq_gaps(dst, "/event_camera/events")
    assert [g[2] for g in gaps] == [1, 2] and all(a <= b for a, b, _ in gaps)
    rc, out, err = run_captured(["estimate", dst, *ARGS, "--out", tmp / "gaps.mcap", "--json"])
    assert rc == 0, err
    s = json.loads(out)
    assert s["read_report"]["n_lost"] == 3
    assert (s["loss"]["spans"], s["loss"]["packets"], s["loss"]["unplaced_packets"]) == (2, 3, 0)
    intact = {r.start_ns: r for r in runs["intact"]["records"]}
    recs = read_results_mcap(tmp / "gaps.mcap")
    flagged = [r for r in recs if r.lost]
    assert 2 <= len(flagged) <= 4 and {r.lost_packets for r in flagged} == {1, 2}, flagged
    assert all(r.lost_ns > 0 for r in flagged)
    for r in recs:
        if not r.lost:
            assert np.array_equal(r.omega, intact[r.start_ns].omega)
        elif r.loss_fraction > 0.1:
            assert r.status is Status.INCOMPLETE
