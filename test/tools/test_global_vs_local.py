"""Issue check: on a simulated bag with known ground truth, ``cm-bnb estimate`` +
``cm-bnb evaluate`` with CMBnB2 reach a mean eps well below the local baselines started
at 0 (CMGD1, CMRW1).

The bag is the bundled ``bags/sim_steps_rapid.mcap`` (steps of constant angular velocity
up to 2000 deg/s, 40 windows of 10 ms; bags/README.md). Every run caps windows at 5000
events and warps to the window middle; BnB has an iteration budget and no time limit, so
the outcome does not depend on the machine's speed. The full table (and the CMGD2/CMRW2
rows) is bench/results/global_vs_local.md.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO_ROOT

from cm_bnb_ros.io.results import read_results_mcap
from cm_bnb_ros.tools.cli import run_captured
from cm_bnb_ros.tools.evaluate import load_ground_truth

BAG = REPO_ROOT / "bags" / "sim_steps_rapid.mcap"
COMMON = ["--max-events", "5000", "--t-ref", "middle", "--rmax", "36", "--quiet"]
RUNS = {
    "CMGD1": ["--method", "gd", "--start", "zero"],
    "CMRW1": ["--method", "rw", "--start", "zero"],
    "CMBnB": ["--method", "bnb", "--tol", "1e-3", "--rel-tol", "0.01", "--max-iterations", "20"],
}


def cli_json(*argv) -> dict:
    rc, out, err = run_captured([*argv, "--json"])
    assert rc == 0, err
    return json.loads(out)


@pytest.fixture(scope="module")
def table(tmp_path_factory) -> dict:
    work: Path = tmp_path_factory.mktemp("global_vs_local")
    outs = {}
    for label, opts in RUNS.items():
        outs[label] = work / f"{label}.mcap"
        s = cli_json("estimate", BAG, *opts, *COMMON, "--out", outs[label])
        assert s["windows"] == s["solved"] == 40 and s["errors"] == 0
    t = cli_json("evaluate", *outs.values(), "--ground-truth", BAG, "--labels", *outs)
    rows = {m["label"]: m for m in t["methods"]}
    print("\n" + "\n".join(f"{k}: AVG(eps) {v['avg_eps']:.2f}, SD(eps) {v['sd_eps']:.2f}, "
                           f"max {v['max_eps']:.1f} deg/s" for k, v in rows.items()))
    return {"rows": rows, "records": {k: read_results_mcap(p) for k, p in outs.items()}}


def test_every_window_is_evaluated(table):
    for row in table["rows"].values():
        assert row["n"] == 40 and row["left_out"] == {"unsolved": 0, "incomplete": 0,
                                                      "outside_ground_truth": 0}


def test_local_baselines_from_zero_fail_on_some_windows(table):
    # the scenario has to be one where the start matters, or the comparison says nothing
    for label in ("CMGD1", "CMRW1"):
        assert table["rows"][label]["windows_eps_over_100"] >= 1, label


def test_bnb_mean_eps_is_well_below_the_local_baselines_from_zero(table):
    rows = table["rows"]
    bnb = rows["CMBnB"]
    for label in ("CMGD1", "CMRW1"):
        assert bnb["avg_eps"] < 0.5 * rows[label]["avg_eps"], (label, bnb, rows[label])
        assert bnb["sd_eps"] < 0.5 * rows[label]["sd_eps"], label
    assert bnb["windows_eps_over_100"] < rows["CMGD1"]["windows_eps_over_100"]


def test_where_gd_from_zero_fails_bnb_finds_a_higher_contrast_near_the_truth(table):
    """Window by window: every window where CMGD1 ends far off (eps > 100 deg/s), CMBnB's
    point has a higher discrete contrast (the objective both are judged by) and lies near
    the ground truth."""
    gd = {r.index: r for r in table["records"]["CMGD1"]}
    bnb = {r.index: r for r in table["records"]["CMBnB"]}
    failed = [k for k in gd if np.linalg.norm(gd[k].omega - bnb[k].omega) > np.radians(100)]
    assert failed, "CMGD1 and CMBnB agree everywhere: the scenario tests nothing"
    track = load_ground_truth(BAG).track
    for k in failed:
        assert bnb[k].contrast > gd[k].contrast, k
        gt = track.mean_over(bnb[k].start_ns, bnb[k].end_ns)
        assert np.degrees(np.linalg.norm(bnb[k].omega - gt)) < 100.0, k
        assert np.degrees(np.linalg.norm(gd[k].omega - gt)) > 100.0, k


def test_bnb_reports_its_budget_and_certificate(table):
    # 5000-event windows are not certified within 20 boxes: the records say so
    for r in table["records"]["CMBnB"]:
        assert r.status in ("optimal", "iteration_limit")
        assert r.iterations <= 20
        assert np.isfinite(r.upper_bound) and r.upper_bound >= r.contrast
        assert r.gap == pytest.approx(r.upper_bound - r.contrast)
