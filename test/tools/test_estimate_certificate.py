"""``cm-bnb estimate``'s certificate summary: how many solved windows are certified and the
median and max relative gap ``(upper_bound - C) / |C|`` of the method's objective ``C`` (the
result's ``objective``).

Unit tests of :func:`relative_gap`, :class:`CertificateTally` and
:func:`format_certificate` on hand-made records, and one run of the default path
(``bnb-continuous``, ``--tol 0 --rel-tol 0.01``) on the small synthetic bag of
:mod:`bag_factory` (four 300-event windows), with a 2-box budget so that it is quick.
The discrete BnB's certified run is checked in ``test_estimate_evaluate.py``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from bag_factory import WINDOW_S, make_bag

from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.io.results import read_results_mcap
from cm_bnb_ros.tools.cli import run_captured
from cm_bnb_ros.tools.estimate import format_summary
from cm_bnb_ros.tools.estimate import CertificateTally, format_certificate, relative_gap


def rec(status: Status, ub: float = math.nan, gap: float = math.nan, contrast: float = 0.5,
        index: int = 0, objective: float | None = None, radius: float = math.nan
        ) -> WindowResult:
    """A record of ``status`` whose objective is ``objective`` (None: ``ub - gap``;
    ``contrast`` is another objective's, as a bnb-continuous record's discrete contrast is)."""
    omega = (math.nan,) * 3 if status in (Status.SKIPPED, Status.ERROR) else (0.1, 0.2, 0.3)
    return WindowResult(index=index, start_ns=0, end_ns=10, frame_id="c", method="bnb-continuous",
                        status=status, omega=omega, contrast=contrast, upper_bound=ub, gap=gap,
                        objective=ub - gap if objective is None else objective,
                        certified_radius=radius)


def test_relative_gap_is_of_the_methods_own_objective():
    assert relative_gap(rec(Status.TIME_LIMIT, ub=1.5, gap=0.5, contrast=9.0)) == pytest.approx(0.5)
    assert relative_gap(rec(Status.OPTIMAL, ub=-0.9, gap=0.1)) == pytest.approx(0.1)  # |C| = 1
    assert relative_gap(rec(Status.OPTIMAL, ub=0.0, gap=0.0)) == 0.0
    assert relative_gap(rec(Status.TIME_LIMIT, ub=0.5, gap=0.5)) == math.inf  # C = 0 < gap
    assert math.isnan(relative_gap(rec(Status.CONVERGED)))  # a local method: no certificate
    assert math.isnan(relative_gap(rec(Status.SKIPPED)))
    # the gap over the record's objective (inconsistent with the bound on purpose)
    assert relative_gap(rec(Status.TIME_LIMIT, ub=1.5, gap=0.5, objective=2.0)) == 0.25
    # a record read back from a results file keeps no objective: no relative gap
    assert math.isnan(relative_gap(rec(Status.TIME_LIMIT, ub=1.5, gap=0.5, objective=math.nan)))


def test_tally_counts_solved_and_certified_windows_and_their_gaps():
    tally = CertificateTally(tol=0.0, rel_tol=0.01)
    for r in (rec(Status.OPTIMAL, ub=2.02, gap=0.02), rec(Status.TIME_LIMIT, ub=1.5, gap=0.5),
              rec(Status.ITERATION_LIMIT, ub=3.0, gap=2.0), rec(Status.SKIPPED),
              rec(Status.ERROR), rec(Status.TIME_LIMIT, ub=5.0, gap=4.0)):
        tally.add(r)
    s = tally.summary()
    assert (s["solved"], s["certified"], s["with_gap"]) == (4, 1, 4)
    assert s["rel_gap_median"] == pytest.approx(np.median([0.01, 0.5, 2.0, 4.0]))  # 1.25
    assert s["rel_gap_max"] == pytest.approx(4.0)
    assert (s["tol"], s["rel_tol"]) == (0.0, 0.01)
    json.dumps(s, allow_nan=False)
    assert format_certificate(s, "bnb-continuous") == (
        "1 of 4 windows at rel gap <= 1 %; median rel gap 125 %, max 400 %")
    assert s["with_radius"] == 0 and s["certified_radius_median"] is None  # none known


def test_tally_reports_the_certified_radius():
    """The median and max certified radius (rad/s) over the windows that have one (records
    of older files have none: NaN, not counted)."""
    tally = CertificateTally(tol=0.0, rel_tol=0.01)
    for r in (rec(Status.OPTIMAL, ub=2.02, gap=0.02, radius=0.0),
              rec(Status.TIME_LIMIT, ub=1.5, gap=0.5, radius=3.0),
              rec(Status.TIME_LIMIT, ub=1.5, gap=0.5, radius=9.5),
              rec(Status.TIME_LIMIT, ub=1.5, gap=0.5), rec(Status.SKIPPED)):
        tally.add(r)
    s = tally.summary()
    assert (s["solved"], s["certified"], s["with_radius"]) == (4, 1, 3)
    assert (s["certified_radius_median"], s["certified_radius_max"]) == (3.0, 9.5)
    json.dumps(s, allow_nan=False)
    assert format_certificate(s, "bnb").endswith(
        "; certified radius median 3 rad/s, max 9.5")


def test_format_certificate_tolerances_and_edge_cases():
    t = CertificateTally(tol=1e-3, rel_tol=0.0)
    assert format_certificate(t.summary(), "bnb") == "0 of 0 windows at gap <= 0.001; no gaps"
    t.add(rec(Status.TIME_LIMIT, ub=0.5, gap=0.5))  # C = 0: an infinite relative gap
    t.add(rec(Status.OPTIMAL, ub=100.5, gap=0.0005))
    s = t.summary()
    assert s["rel_gap_max"] is None and s["with_gap"] == 2
    json.dumps(s, allow_nan=False)
    assert format_certificate(s, "bnb") == (
        "1 of 2 windows at gap <= 0.001; median rel gap inf, max inf")
    both = CertificateTally(tol=0.002, rel_tol=0.05)
    both.add(rec(Status.TIME_LIMIT, ub=301.0, gap=300.0))
    assert format_certificate(both.summary(), "bnb") == (
        "0 of 1 windows at gap <= max(0.002, 5 % of the contrast); median rel gap 30,000 %, "
        "max 30,000 %")
    assert format_certificate(None, "gd") == "none (gd is a local method: no certificate)"


def test_default_estimate_reports_its_certificate(tmp_path):
    bag = make_bag(tmp_path / "syn")
    out = tmp_path / "default.mcap"
    argv = ["estimate", bag.path, "--window", WINDOW_S, "--rmax", "4", "--t-ref", "middle",
            "--max-iterations", "2", "--workers", "1", "--out", out, "--quiet"]
    rc, stdout, err = run_captured([*argv, "--json"])
    assert rc == 0, err
    s = json.loads(stdout)
    settings = (s["method"], s["tol"], s["rel_tol"], s["time_limit"])
    assert settings == ("bnb-continuous", 0.0, 0.01, None)
    recs = read_results_mcap(out)
    assert len(recs) == bag.n_windows == 4 and all(r.method == "bnb-continuous" for r in recs)
    gaps = [r.gap / abs(r.upper_bound - r.gap) for r in recs]
    cert = s["certificate"]
    assert cert["solved"] == s["solved"] == 4 and cert["with_gap"] == 4
    assert cert["certified"] == sum(r.status == Status.OPTIMAL for r in recs)
    assert cert["rel_gap_median"] == pytest.approx(float(np.median(gaps)), rel=1e-12)
    assert cert["rel_gap_max"] == pytest.approx(max(gaps), rel=1e-12)
    for r in recs:  # certified exactly when the gap is within 1 % of the objective
        assert (r.status == Status.OPTIMAL) == (r.gap <= 0.01 * abs(r.upper_bound - r.gap))
        # ... and exactly when no better omega may lie away from the estimate (rad/s)
        assert 0 <= r.certified_radius <= np.linalg.norm(r.omega) + 4.0
        assert (r.certified_radius == 0) == (r.status == Status.OPTIMAL)
    radii = [r.certified_radius for r in recs]
    assert cert["with_radius"] == 4 and cert["certified_radius_max"] == max(radii)
    assert cert["certified_radius_median"] == pytest.approx(float(np.median(radii)), rel=1e-12)
    line = next(x for x in format_summary(s).splitlines() if x.startswith("certified"))
    assert line.startswith(f"certified  {cert['certified']} of 4 windows at rel gap <= 1 %; "
                           "median rel gap ")
    assert f"; certified radius median {cert['certified_radius_median']:.3g} rad/s" in line
    # the human summary (no --json) prints the same line
    rc, text, err = run_captured([*argv, "--overwrite"])
    assert rc == 0, err
    assert line in text.splitlines()


def test_readme_main_job_runs_the_certified_solver():
    """The Quick start's main job: its first command sets up and runs scripts/main_job.sh,
    whose ``cm-bnb estimate`` runs bnb-continuous at a 1 % gap on a bundled bag, with a box
    budget (machine-independent) and a time limit, and whose ``cm-bnb evaluate`` scores it
    against that bag's ground truth."""
    import shlex

    from conftest import REPO_ROOT

    from cm_bnb_ros.tools.cli import build_parser
    from cm_bnb_ros.tools.estimate import settings_from_args

    text = (REPO_ROOT / "README.md").read_text()
    start = text.index("## Quick start")
    quick = text[start:text.index("\n## ", start + 5)]
    block = quick[quick.index("```bash\n") + 8:]
    commands = block[:block.index("```")].splitlines()
    assert commands == ["bash scripts/setup.sh && bash scripts/main_job.sh",
                        "bash scripts/run_tests.sh"]
    assert "bash scripts/run_tests.sh" in (REPO_ROOT / ".ci" / "run").read_text()
    job = (REPO_ROOT / "scripts" / "main_job.sh").read_text().splitlines()
    line = next(x for x in job if x.startswith(".venv/bin/cm-bnb estimate "))
    argv = shlex.split(line.split(".venv/bin/cm-bnb estimate", 1)[1])
    _, subparsers = build_parser()
    args = subparsers["estimate"].parse_args(argv)
    s = settings_from_args(args)
    assert (s.method, s.tol, s.rel_tol) == ("bnb-continuous", 0.0, 0.01)
    assert s.max_iterations < 1_000_000 and math.isfinite(s.time_limit_s)
    assert (REPO_ROOT / args.input).is_file() and str(args.input).startswith("bags/")
    assert str(args.out).startswith("out/")
    evaluate = next(x for x in job if x.startswith(".venv/bin/cm-bnb evaluate "))
    ev = subparsers["evaluate"].parse_args(shlex.split(evaluate.split(" evaluate", 1)[1]))
    assert [str(p) for p in ev.results] == [str(args.out)] and ev.ground_truth == str(args.input)
