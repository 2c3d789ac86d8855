"""Tests of ``cm-bnb estimate`` and ``cm-bnb evaluate`` on small synthetic recordings.

The recording (:mod:`bag_factory`): a rosbag2 MCAP folder of four 0.1 s windows of a
64x48 camera, 300 evt3 events each, window ``k`` turning at a known ``OMEGAS[k]``, with
CameraInfo, TwistStamped and Imu ground truth. BnB (r_max 4, tol 3e-3, t_ref middle)
solves a window in about a second. The CLI runs in-process (``main(argv)``) except where
the real entry path matters (--quiet and stderr).
"""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_factory import FRAME, N_EVENTS, OMEGAS, WINDOW_S, make_bag, write_ecd
from conftest import REPO_ROOT

from cm_bnb_ros.core.result import WindowResult
from cm_bnb_ros.errors import SolverError
from cm_bnb_ros.io.results import ResultsMcapWriter, read_results_mcap
from cm_bnb_ros.io.results_csv import read_results_csv
from cm_bnb_ros.pipeline.pool import available_cores
from cm_bnb_ros.tools.cli import run_captured
from cm_bnb_ros.tools.estimate import Progress

DEG = 180.0 / math.pi
WIN = ["--window", str(WINDOW_S)]
# The discrete BnB with the former defaults (no relative tolerance, no time limit).
BNB = ["--method", "bnb", "--rmax", "4", "--tol", "3e-3", "--rel-tol", "0", "--time-limit", "inf",
       "--t-ref", "middle"]
GD = ["--method", "gd", "--t-ref", "middle"]
TOL = 3e-3
#: Workers the "parallel" runs use: two, or one where only one core is available.
PAR = min(2, available_cores())
needs_two_cores = pytest.mark.skipif(available_cores() < 2,
                                     reason="a parallel run needs two available cores")


def cli(*argv) -> tuple[int, str, str]:
    """Run ``cm-bnb`` in this process; (exit status, stdout, stderr)."""
    return run_captured(argv)


def estimate_json(*argv) -> dict:
    rc, out, err = cli("estimate", *argv, "--quiet", "--json")
    assert rc == 0, err
    assert err == ""
    return json.loads(out)


def evaluate_json(*argv) -> dict:
    rc, out, err = cli("evaluate", *argv, "--json")
    assert rc == 0, err
    return json.loads(out)


def assert_one_line_error(rc: int, out: str, err: str, command: str, *needles: str) -> None:
    assert rc == 2, (out, err)
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(f"cm-bnb {command}: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err


def without_seconds(records: list[WindowResult]) -> list[dict]:
    out = []
    for r in records:
        d = r.to_dict()
        d.pop("seconds")
        d["omega"] = [None if math.isnan(v) else v for v in d["omega"]]
        out.append({k: None if isinstance(v, float) and math.isnan(v) else v
                    for k, v in d.items()})
    return out


def without_loss(records: list[WindowResult]) -> list[dict]:
    """:func:`without_seconds` with the loss fields zeroed (the estimates compared alone)."""
    return [d | {"lost_packets": 0, "lost_ns": 0} for d in without_seconds(records)]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("estimate")


@pytest.fixture(scope="module")
def bag(work):
    return make_bag(work / "syn_bag")


@pytest.fixture(scope="module")
def runs(bag, work) -> dict:
    """``gd`` (sequential, --start previous), bnb on 1 worker and bnb on 2 workers (1 where
    only one core is available)."""
    out = {}
    for name, args in (("gd", GD), ("bnb1", BNB + ["--workers", "1"]),
                       ("bnb2", BNB + ["--workers", str(PAR)])):
        mcap, csv = work / f"{name}.mcap", work / f"{name}.csv"
        s = estimate_json(bag.path, "--events-topic", "/events", *WIN, *args, "--out", mcap,
                          "--csv", csv)
        out[name] = {"summary": s, "mcap": mcap, "csv": csv,
                     "records": read_results_mcap(mcap)}
    return out


# ------------------------------------------------------------------------ estimates
def test_every_window_is_estimated_and_reported(runs, bag):
    for name, r in runs.items():
        s, recs = r["summary"], r["records"]
        assert s["windows"] == s["written"] == bag.n_windows == len(recs)
        assert s["solved"] == bag.n_windows and s["skipped"] == s["errors"] == 0
        assert [x.index for x in recs] == list(range(bag.n_windows))
        assert s["read_report"]["n_bad"] == 0 and s["read_report"]["n_events"] == 4 * N_EVENTS
        assert s["window_report"]["windows"] == bag.n_windows
        assert all(x.frame_id == FRAME and x.n_events == N_EVENTS for x in recs)
        assert s["camera"]["source"].startswith("/camera_info")
    assert runs["gd"]["summary"]["start"] == "previous" and runs["gd"]["summary"]["workers"] == 1
    assert runs["bnb1"]["summary"]["start"] == "zero"
    assert runs["bnb2"]["summary"]["workers"] == PAR


def test_bnb_is_optimal_near_the_truth_and_beats_gd(runs):
    bnb, gd = runs["bnb1"]["records"], runs["gd"]["records"]
    for k, (rb, rg) in enumerate(zip(bnb, gd)):
        assert rb.status == "optimal" and rb.gap <= TOL + 1e-12
        eps = np.linalg.norm(rb.omega - OMEGAS[k]) * DEG
        assert eps < 10.0, (k, eps)  # |omega| ~ 100 deg/s; a pixel of motion is ~7 deg/s
        assert rb.contrast >= rg.contrast - TOL  # global vs local, same (middle) images
        assert rb.upper_bound >= rg.contrast


def test_summary_says_how_many_windows_are_certified_and_at_what_gap(runs):
    from cm_bnb_ros.tools.estimate import format_summary

    recs = runs["bnb1"]["records"]
    cert = runs["bnb1"]["summary"]["certificate"]
    assert cert["solved"] == cert["certified"] == len(recs) == 4  # every window is optimal
    rel = [r.gap / abs(r.upper_bound - r.gap) for r in recs]  # discrete: contrast = ub - gap
    assert rel == pytest.approx([r.gap / abs(r.contrast) for r in recs])
    assert cert["rel_gap_median"] == pytest.approx(np.median(rel))
    assert cert["rel_gap_max"] == pytest.approx(max(rel))
    text = format_summary(runs["bnb1"]["summary"]).splitlines()
    assert "certified  4 of 4 windows at gap <= 0.003; median rel gap " in "\n".join(text)
    assert runs["gd"]["summary"]["certificate"] is None
    assert "certified  none (gd is a local method: no certificate)" in \
        format_summary(runs["gd"]["summary"]).splitlines()


def test_no_multistart_is_still_exact(runs, bag, work):
    assert runs["bnb1"]["summary"]["multistart"] is True
    s = estimate_json(bag.path, "--events-topic", "/events", *WIN, *BNB, "--workers", "1",
                      "--no-multistart", "--out", work / "bnb_plain.mcap")
    assert s["multistart"] is False
    plain = read_results_mcap(work / "bnb_plain.mcap")
    for rp, rm in zip(plain, runs["bnb1"]["records"]):
        assert rp.status == "optimal" and abs(rp.contrast - rm.contrast) <= TOL + 1e-12


@needs_two_cores
def test_parallel_and_sequential_give_identical_records(runs):
    assert without_seconds(runs["bnb1"]["records"]) == without_seconds(runs["bnb2"]["records"])


@needs_two_cores
def test_parallel_gd_with_start_zero_equals_sequential(bag, work):
    recs = {}
    for n in (1, 2):
        out = work / f"gd_zero_{n}.mcap"
        s = estimate_json(bag.path, *WIN, *GD, "--start", "zero", "--workers", n, "--out", out)
        assert s["workers"] == n
        recs[n] = read_results_mcap(out)
    assert without_seconds(recs[1]) == without_seconds(recs[2])


@needs_two_cores
def test_start_previous_is_sequential_and_says_so(bag, work):
    rc, out, err = cli("estimate", bag.path, *WIN, *GD, "--workers", "2", "--out",
                       work / "gd_prev.mcap", "--json")
    assert rc == 0, err
    assert json.loads(out)["workers"] == 1
    assert "--start previous solves the windows in order" in err
    _, help_text, _ = cli("estimate", "--help")
    assert "SEQUENTIAL" in help_text and "--workers is not used" in help_text


def test_results_round_trip_mcap_and_csv(runs):
    for r in runs.values():
        a = r["records"]
        b = read_results_csv(r["csv"])
        assert a == b
        assert r["mcap"].is_file()  # one MCAP file, no folder left behind
        assert not Path(str(r["mcap"]) + ".partial").exists()
        for x in a:
            assert x.stamp_ns == x.start_ns + (x.end_ns - x.start_ns) // 2
    last = runs["gd"]["records"][-1]  # the partial last window ends at its latest event
    assert last.end_ns - last.start_ns < int(WINDOW_S * 1e9)


def test_ecd_text_input_gives_the_same_estimates(bag, runs, work):
    folder = write_ecd(work / "ecd")
    s = estimate_json(folder, *WIN, *GD, "--out", work / "ecd_gd.mcap")
    assert s["kind"] == "ecd" and s["camera"]["source"].endswith("calib.txt")
    recs = read_results_mcap(work / "ecd_gd.mcap")
    ref = runs["gd"]["records"]
    assert [r.start_ns for r in recs] == [r.start_ns for r in ref]
    for a, b in zip(recs, ref):
        assert np.array_equal(a.omega, b.omega)
        assert a.frame_id == "camera"
    # explicit camera options give the same as calib.txt
    s2 = estimate_json(folder / "events.txt", "--fx", "80", "--fy", "80", "--cx", "31.5",
                       "--cy", "23.5", "--width", "64", "--height", "48", *WIN, *GD, "--out",
                       work / "ecd_gd2.mcap")
    assert s2["camera"]["source"] == "options"
    assert without_seconds(read_results_mcap(work / "ecd_gd2.mcap")) == without_seconds(recs)


def test_skipped_window_is_a_record_and_evaluation_leaves_it_out(work):
    b = make_bag(work / "few_bag", few_events_window=2)
    out = work / "few.mcap"
    s = estimate_json(b.path, *WIN, *GD, "--out", out)
    assert s["windows"] == 4 and s["skipped"] == 1 and s["solved"] == 3
    assert s["problems"][0]["index"] == 2 and "fewer than --min-events" in s["problems"][0]["reason"]
    recs = read_results_mcap(out)
    assert [r.status for r in recs].count("skipped") == 1
    assert recs[2].status == "skipped" and np.all(np.isnan(recs[2].omega))
    ev = evaluate_json(out, "--ground-truth", b.path)
    row = ev["methods"][0]
    assert row["n"] == 3 and row["left_out"]["unsolved"] == 1
    # the worker pool reports the skipped window the same way
    out_par = work / "few_par.mcap"
    s_par = estimate_json(b.path, *WIN, *GD, "--start", "zero", "--workers", str(PAR), "--out",
                          out_par)
    assert s_par["workers"] == PAR and s_par["problems"] == s["problems"]
    assert [r.status for r in read_results_mcap(out_par)] == [r.status for r in recs]


def test_failed_window_is_an_error_record(bag, work, monkeypatch):
    import cm_bnb_ros.core.local as local

    real = local.solve_local
    calls = {"n": 0}

    def flaky(problem, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise SolverError("synthetic failure")
        return real(problem, *a, **k)

    monkeypatch.setattr(local, "solve_local", flaky)
    out = work / "flaky.mcap"
    s = estimate_json(bag.path, *WIN, *GD, "--out", out)
    assert s["errors"] == 1 and s["solved"] == 3
    recs = read_results_mcap(out)
    assert recs[1].status == "error" and np.all(np.isnan(recs[1].omega))
    assert "SolverError: synthetic failure" in s["problems"][0]["reason"]


def test_bad_packet_is_skipped_and_every_window_still_solved(work):
    b = make_bag(work / "bad_packet_bag", bad_packet=True)
    rc, out, err = cli("estimate", b.path, *WIN, *GD, "--out", work / "badp.mcap")
    assert rc == 0, err
    assert "1 bad packets skipped" in out
    recs = read_results_mcap(work / "badp.mcap")
    assert len(recs) == 4 and all(r.status == "converged" for r in recs)


def test_interrupted_run_keeps_the_finished_windows(bag, work, monkeypatch):
    import cm_bnb_ros.tools.estimate as est

    real = est.solve_job
    calls = {"n": 0}

    def interrupting(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(est, "solve_job", interrupting)
    out = work / "interrupted.mcap"
    rc, stdout, err = cli("estimate", bag.path, *WIN, *GD, "--out", out)
    assert rc == 130
    assert "interrupted" in err and "holds the 2 window(s)" in stdout
    assert len(read_results_mcap(out)) == 2


def test_interrupted_parallel_run_keeps_the_finished_windows_and_stops_the_workers(
        bag, work, monkeypatch):
    import multiprocessing as mp

    import cm_bnb_ros.tools.estimate as est_out

    real = est_out.EstimateOutput.append

    def interrupting(self, record):
        if self.count == 2:
            raise KeyboardInterrupt
        real(self, record)

    monkeypatch.setattr(est_out.EstimateOutput, "append", interrupting)
    out = work / "interrupted_par.mcap"
    rc, stdout, err = cli("estimate", bag.path, *WIN, *GD, "--start", "zero", "--workers",
                          str(PAR), "--out", out)
    assert rc == 130 and "holds the 2 window(s)" in stdout
    assert [r.index for r in read_results_mcap(out)] == [0, 1]
    assert mp.active_children() == []


def test_quiet_keeps_stderr_clean_and_progress_bar(bag, work):
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "cm_bnb_ros.tools.cli", "estimate", str(bag.path),
                        *WIN, *GD, "--out", str(work / "quiet.mcap"), "--quiet"],
                       capture_output=True, text=True, cwd=REPO_ROOT, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert "4 of 4 written" in r.stdout

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    p = Progress(3, stream=tty, min_interval_s=0.0)
    for k in range(1, 4):
        p.update(k)
    p.close()
    text = tty.getvalue()
    assert text.count("\r[") >= 3 and "3/3 windows" in text and text.endswith("\n")
    for quiet, stream in ((True, Tty()), (False, io.StringIO())):
        p = Progress(3, stream=stream, quiet=quiet)
        p.update(1)
        p.close()
        assert stream.getvalue() == ""


# ------------------------------------------------------------------------- evaluate
def test_evaluate_table_json_and_plots(runs, bag, work):
    files = [runs["bnb1"]["mcap"], runs["gd"]["mcap"]]
    ev = evaluate_json(*files, "--ground-truth", bag.path, "--labels", "CMBnB", "CMGD2")
    gt = ev["ground_truth"]
    assert gt["type"] == "twist" and gt["topic"] == "/gt/twist"
    bnb, gd = ev["methods"]
    assert (bnb["label"], gd["label"]) == ("CMBnB", "CMGD2")
    assert bnb["n"] == gd["n"] == 4 and bnb["method"] == "bnb"
    assert bnb["avg_eps"] < 8.0 and bnb["avg_phi"] < 8.0  # deg/s, near 0 on clean data
    assert gd["avg_eps"] < 10.0
    # the certificates: bnb's windows (certified or not, with their radius in rad/s), none
    # for gd
    recs = runs["bnb1"]["records"]
    radii = [r.certified_radius for r in recs]
    assert bnb["certificates"] == {
        "solved": 4, "certified": sum(r.certified for r in recs), "with_radius": 4,
        "certified_radius_median": pytest.approx(float(np.median(radii))),
        "certified_radius_max": max(radii)}
    assert all((r.certified_radius == 0) == r.certified for r in recs)
    assert gd["certificates"] is None
    # eps and phi recomputed from the records agree with the table
    eps = [np.linalg.norm(r.omega - OMEGAS[k]) * DEG for k, r in enumerate(runs["bnb1"]["records"])]
    assert bnb["avg_eps"] == pytest.approx(np.mean(eps), abs=0.05)
    assert bnb["sd_eps"] == pytest.approx(np.std(eps, ddof=1), abs=0.05)

    plots = work / "plots"
    rc, out, err = cli("evaluate", *files, "--ground-truth", bag.path, "--plots", plots)
    assert rc == 0, err
    for col in ("Method", "AVG(eps)", "AVG(phi)", "SD(eps)", "SD(phi)"):
        assert col in out
    assert "bnb" in out and "gd" in out
    c = bnb["certificates"]
    assert (f"bnb: {c['certified']} of 4 solved window(s) certified; certified radius median "
            f"{c['certified_radius_median']:.3g} rad/s") in out
    assert "gd: " not in out  # a local method: no certificate line
    for name in ("omega.png", "eps.png"):
        assert (plots / name).stat().st_size > 5000
        assert (plots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_ground_truth_kinds_agree(runs, bag, work):
    f = runs["gd"]["mcap"]
    twist = evaluate_json(f, "--ground-truth", bag.path, "--gt-type", "twist")["methods"][0]
    imu = evaluate_json(f, "--ground-truth", bag.path, "--gt-topic", "/imu")
    assert imu["ground_truth"]["type"] == "imu"
    ecd = write_ecd(work / "ecd_gt")
    txt = evaluate_json(runs["gd"]["csv"], "--ground-truth", ecd / "gt_omega.txt")
    assert txt["ground_truth"]["type"] == "omega-txt"
    for other in (imu["methods"][0], txt["methods"][0]):
        assert other["n"] == twist["n"]
        assert other["avg_eps"] == pytest.approx(twist["avg_eps"], abs=0.01)
    # a time offset that keeps the overlap, and a rotation: changes the numbers, still runs
    rot = evaluate_json(f, "--ground-truth", bag.path, "--R-cam-gt", "-1,0,0,0,-1,0,0,0,1",
                        "--time-offset", "-0.001")["methods"][0]
    assert rot["avg_eps"] > 5 * twist["avg_eps"]


# ----------------------------------------------------------------------- bad inputs
def test_estimate_bad_inputs_exit_2_with_one_line(bag, work):
    out = work / "never.mcap"
    cases = [
        ((bag.path, "--events-topic", "/nope", *GD), "topic '/nope' is not in"),
        ((make_bag(work / "no_info", camera_info=False).path, *GD), "no calibration"),
        ((make_bag(work / "empty", events=False).path, *GD), "no events"),
        ((bag.path, "--method", "bnb"), "--rmax is required"),
        ((bag.path, "--calib", work / "missing_calib.txt", *GD), "does not exist"),
        ((bag.path, "--fx", "80", *GD), "missing --fy"),
        ((bag.path, "--fx", "80", "--fy", "80", "--cx", "31.5", "--cy", "23.5", "--width", "32",
          "--height", "48", *GD), "lie outside the 32x48 image"),
        ((work / "nothing_here.bag", *GD), "no such input"),
        ((bag.path, *GD, "--window", "0"), "--window must be a positive"),
        ((bag.path, *BNB, "--max-iterations", "0"), "--max-iterations must be an integer >= 1"),
    ]
    corrupt = work / "corrupt.mcap"
    corrupt.write_bytes(b"\x89MCAP0\r\n" + os.urandom(200))
    cases.append(((corrupt, *GD), "cannot open"))
    garbage = work / "garbage.bag"
    garbage.write_bytes(os.urandom(300))
    cases.append(((garbage, *GD), "not a ROS bag"))
    for args, needle in cases:
        rc, o, e = cli("estimate", *args, "--out", out)
        assert_one_line_error(rc, o, e, "estimate", needle)
        assert not out.exists() and not Path(str(out) + ".partial").exists()
    # an existing output is refused (and replaced with --overwrite)
    existing = work / "exists.mcap"
    existing.write_bytes(b"old")
    rc, o, e = cli("estimate", bag.path, *WIN, *GD, "--out", existing)
    assert_one_line_error(rc, o, e, "estimate", "already exists")
    assert existing.read_bytes() == b"old"
    s = estimate_json(bag.path, *WIN, *GD, "--out", existing, "--overwrite")
    assert len(read_results_mcap(existing)) == s["windows"] == 4


def test_evaluate_bad_inputs_exit_2_with_one_line(runs, bag, work):
    f = runs["gd"]["mcap"]
    no_twist = work / "no_twist"
    with ResultsMcapWriter(no_twist, topic="/somewhere/else") as w:
        w.extend(runs["gd"]["records"])
    cases = [
        ((no_twist, "--ground-truth", bag.path), "has no topic /cm_bnb/twist"),
        ((bag.path, "--ground-truth", bag.path), "has no topic /cm_bnb/report"),
        ((f, "--ground-truth", bag.path, "--time-offset", "100"), "lies inside it"),
        ((f, "--ground-truth", bag.path, "--gt-topic", "/events"), "has type"),
        ((f, "--ground-truth", work / "missing.txt"), "no such ground truth"),
        ((f, "--ground-truth", bag.path, "--labels", "a", "b"), "one per file"),
        ((f, "--ground-truth", bag.path, "--R-cam-gt", "1,2,3"), "9 comma-separated"),
        ((f, "--ground-truth", bag.path, "--pose-step", "0"),
         "--pose-step must be an integer >= 1; got 0"),
        ((work / "missing.mcap", "--ground-truth", bag.path), "no such results bag"),
    ]
    for args, needle in cases:
        rc, o, e = cli("evaluate", *args)
        assert_one_line_error(rc, o, e, "evaluate", needle)


# ------------------------------------------------------------- damaged inputs (issue 12)
def _records_of(*argv) -> list[dict]:
    out = Path(argv[-1])
    estimate_json(*argv[:-1], "--out", out)
    return without_seconds(read_results_mcap(out))


@pytest.mark.parametrize("bad", ["@@ garbage @@", "nan 3 4 1", "-5 3 4 1", "0.5 3 4 1"])
def test_events_txt_with_a_bad_line_keeps_the_windows_before_it(work, bad):
    """garbage, NaN, t = -5 and time going back 1.7 s: the windows before the bad line are
    those of the file cut there; --skip-bad gives those of the file without the line."""
    src = write_ecd(work / "ecd_src")
    lines = (src / "events.txt").read_text().splitlines()
    at = 2 * 300 + 150  # in the middle of window 2
    name = {"@": "garbage", "n": "nan", "-": "negative", "0": "backwards"}[bad[0]]
    folders = {}
    for key, body in (("bad", lines[:at] + [bad] + lines[at:]), ("cut", lines[:at]),
                      ("clean", lines)):
        d = work / f"ecd_{name}_{key}"
        d.mkdir()
        (d / "calib.txt").write_text((src / "calib.txt").read_text())
        (d / "events.txt").write_text("\n".join(body) + "\n")
        folders[key] = d
    got = _records_of(folders["bad"], *WIN, *GD, work / f"bad_{name}.mcap")
    assert got == _records_of(folders["cut"], *WIN, *GD, work / f"cut_{name}.mcap")
    assert len(got) == 3  # windows 0, 1 and the part of window 2 before the line
    rc, out, err = cli("estimate", folders["bad"], *WIN, *GD, "--out", work / f"n_{name}.mcap",
                       "--overwrite", "--json")
    assert rc == 0, err
    assert f"line {at + 1}" in err and "--skip-bad" in err and "Traceback" not in err
    tr = json.loads(out)["text_report"]
    assert tr["stopped_at"] == at + 1 and tr["n_bad"] == 1 and tr["n_events"] == at
    skipped = _records_of(folders["bad"], *WIN, *GD, "--skip-bad", work / f"skip_{name}.mcap")
    assert skipped == _records_of(folders["clean"], *WIN, *GD, work / f"clean_{name}.mcap")
    assert len(skipped) == len(OMEGAS)
    rc, out, _err = cli("estimate", folders["bad"], *WIN, *GD, "--skip-bad", "--quiet", "--out",
                        work / f"s_{name}.mcap")
    assert rc == 0 and f"text read  {folders['bad'] / 'events.txt'}: " in out
    assert "1 bad line(s) skipped (first: line" in out


def test_events_txt_bad_from_its_first_line_is_a_one_line_error(work):
    d = work / "ecd_all_bad"
    write_ecd(d)
    (d / "events.txt").write_text("t x y p\n" + (d / "events.txt").read_text())
    rc, o, e = cli("estimate", d, *WIN, *GD, "--out", work / "all_bad.mcap")
    assert_one_line_error(rc, o, e, "estimate", "no events in", "stopped at line 1",
                          "column t is 't', not a number")
    assert not (work / "all_bad.mcap").exists()


def _copy_bag(src: Path, dst: Path, extra: list[tuple[int, bytes]] = ()) -> Path:
    """``src``'s messages (rosbags' Writer, MCAP) plus ``extra`` serialised EventPackets on
    /events."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from cm_bnb_ros.io.bags import open_bag

    with open_bag(src) as bag, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=bag.typestore)
                 for c in bag.connections}
        msgs = [(m.timestamp_ns, m.topic, bytes(m.data)) for m in bag.raw_messages()]
        msgs += [(t, "/events", d) for t, d in extra]
        for t, topic, data in sorted(msgs, key=lambda m: m[0]):
            w.write(conns[topic], t, data)
    return dst


def test_a_packet_whose_times_do_not_fit_a_ros_time_is_skipped_not_fatal(bag, runs, work):
    from cm_bnb_ros.io.bags import open_bag

    with open_bag(bag.path) as b:
        m = list(b.messages(["/events"]))[20]
        store, msg = b.typestore, m.message
    mt = "event_camera_msgs/msg/EventPacket"
    bad = []
    for tb in (2**62, 2**63 - 10):  # beyond a ROS time; wraps int64
        pkt = type(msg)(header=msg.header, height=msg.height, width=msg.width, seq=77,
                        time_base=tb, encoding="evt3", is_bigendian=False, events=msg.events)
        bad.append((m.timestamp_ns + 1, bytes(store.serialize_cdr(pkt, mt))))
    dst = _copy_bag(bag.path, work / "bad_time_base", bad)
    s = estimate_json(dst, *WIN, *GD, "--out", work / "bad_tb.mcap")
    assert s["read_report"]["n_bad"] == 2 and s["windows"] == len(OMEGAS)
    assert all("seq 77" in r and "time_base" in r for r in s["read_report"]["bad_packets"])
    # the same estimates; the window the skipped packets came in (message 20: 40 ms into
    # window 0) is flagged: they may have held its events (the 2 packets, and the seq gap
    # their seq 77 opens, at most a packet's 2 ms of its 100 ms)
    got = read_results_mcap(work / "bad_tb.mcap")
    n = 2 + s["read_report"]["n_lost"]
    assert [r.lost_packets for r in got] == [n, 0, 0, 0] and 0 <= got[0].lost_ns <= 2_000_000
    assert s["loss"]["packets"] == n and s["loss"]["solved_with_loss"] == 1
    assert without_loss(got) == without_seconds(runs["gd"]["records"])


def test_a_truncated_bag_is_estimated_up_to_its_damage(work):
    from cm_bnb_ros.io.bags import open_bag

    big = make_bag(work / "long_bag", np.tile(OMEGAS, (3, 1)))  # 12 windows
    mcap = next(big.path.glob("*.mcap"))
    one = work / "one_chunk.mcap"
    one.write_bytes(mcap.read_bytes())
    with open_bag(one) as b:
        assert b.damage == ""
    # rosbags writes 1 MiB chunks: pad the bag with a big topic so it has several
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    S = ts.types["std_msgs/msg/String"]
    src = work / "chunked"
    with open_bag(big.path) as b, Writer(src, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=b.typestore)
                 for c in b.connections}
        pad = w.add_connection("/pad", "std_msgs/msg/String", typestore=ts)
        rng = np.random.default_rng(0)
        for k, m in enumerate(b.raw_messages()):
            w.write(conns[m.topic], m.timestamp_ns, bytes(m.data))
            if m.topic == "/events" and k % 10 == 0:
                blob = rng.integers(65, 90, 200_000, np.uint8).tobytes().decode()
                w.write(pad, m.timestamp_ns, bytes(ts.serialize_cdr(S(data=blob), "std_msgs/msg/String")))
    f = next(src.glob("*.mcap"))
    data = f.read_bytes()
    cut = work / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * 0.6)])
    with open_bag(cut) as b:
        assert b.damage and "runs past the end of the file" in b.damage
        kept = [(m.timestamp_ns, m.topic, bytes(m.data)) for m in b.raw_messages()]
    # the same messages in an intact bag: the same windows and estimates
    ref = work / "kept"
    with open_bag(cut) as b, Writer(ref, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=b.typestore)
                 for c in b.connections}
        for t, topic, d in kept:
            w.write(conns[topic], t, d)
    rc, out, err = cli("estimate", cut, *WIN, *GD, "--out", work / "cut_est.mcap", "--json")
    assert rc == 0, err
    assert err.count(f"{cut}: ") == 1 and "byte " in err and "Traceback" not in err
    s = json.loads(out)
    assert "runs past the end of the file" in s["read_report"]["damage"]
    assert 3 <= s["windows"] < 12
    got = without_seconds(read_results_mcap(work / "cut_est.mcap"))
    # the chunk cut by the end may have held events after the last one read: the last
    # window is flagged (one packet at least, no hole in the events to time it), the
    # others are the intact bag's
    assert [(r["lost_packets"], r["lost_ns"]) for r in got] == [(0, 0)] * (len(got) - 1) + [(1, 0)]
    assert s["loss"] == {"spans": 1, "packets": 1, "unplaced_packets": 0, "incomplete": 0,
                         "solved_with_loss": 1, "max_loss": 0.1}
    got[-1].update(lost_packets=0)
    assert got == _records_of(ref, *WIN, *GD, work / "kept_est.mcap")


def test_mean_solver_time_is_nan_where_nothing_was_measured(runs, bag):
    from dataclasses import replace

    from cm_bnb_ros.tools.evaluate import evaluate_records, format_table, load_ground_truth

    gt = load_ground_truth(bag.path, "twist")
    recs = runs["gd"]["records"]
    timed = evaluate_records(recs, gt, "gd", "f").row()
    assert timed["mean_seconds"] == pytest.approx(np.mean([r.seconds for r in recs]))
    untimed = evaluate_records([replace(r, seconds=math.nan) for r in recs], gt, "gd", "f").row()
    assert untimed["mean_seconds"] is None
    json.dumps(untimed, allow_nan=False)  # the --json output stays valid JSON
    gt_info = {"path": "gt", "topic": "", "type": "twist", "samples": 1, "start_s": 0.0,
               "end_s": 1.0, "frame": "camera", "time_offset_s": 0.0, "rotated": False}
    table = format_table([timed, untimed], gt_info).splitlines()
    assert table[-2].split()[-2] == f"{timed['mean_seconds']:.3f}"
    assert table[-1].split()[-2] == "nan" and "0.000" not in table[-1]


def test_an_unreadable_first_packet_does_not_lose_the_frame_id(bag, runs, work):
    """The first events message is garbage: the estimates are those of the bag without it,
    in the frame of the first readable message; with no readable message among the first
    ones, a note says the frame_id could not be read and the default frame is used."""
    from cm_bnb_ros.io.bags import open_bag
    from cm_bnb_ros.tools import recording as estimate_input

    with open_bag(bag.path) as b:
        first = next(iter(b.raw_messages(["/events"]))).timestamp_ns
    garbage = b"\x00\x01\x00\x00garbage"
    dst = _copy_bag(bag.path, work / "garbage_first", [(first - 1, garbage)])
    s = estimate_json(dst, *WIN, *GD, "--out", work / "garbage_first.mcap")
    assert s["read_report"]["n_bad"] == 1 and not any("frame_id" in n for n in s["notes"])
    got = read_results_mcap(work / "garbage_first.mcap")  # window 0 may have lost a packet
    assert [(r.lost_packets, r.lost_ns) for r in got] == [(1, 0)] + [(0, 0)] * 3
    assert without_loss(got) == without_seconds(runs["gd"]["records"])
    with open_bag(dst) as b:
        assert estimate_input._first_frame_id(b, "/events") == ("syn_optical", None)
        frame, why = estimate_input._first_frame_id(b, "/nowhere")
        assert frame == "" and "'/nowhere' is not in" in why
    many = _copy_bag(bag.path, work / "garbage_many",
                     [(first - 1 - k, garbage) for k in range(estimate_input._FRAME_TRIES)])
    s = estimate_json(many, *WIN, *GD, "--out", work / "garbage_many.mcap")
    assert s["frame_id"] == "camera"
    assert any("no frame_id could be read from the messages on /events" in n
               for n in s["notes"]), s["notes"]
    given = estimate_json(many, *WIN, *GD, "--frame-id", "cam0", "--out", work / "given.mcap")
    assert given["frame_id"] == "cam0" and not any("frame_id" in n for n in given["notes"])
