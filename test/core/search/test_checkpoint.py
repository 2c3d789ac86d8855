"""Long searches: checkpoints and resuming, progress reports, stop requests, search order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bound_cases import bnb_config
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.images import continuous_contrast, discrete_contrast
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.core.result import Status, Tolerance
from cm_bnb_ros.core.search.bnb import SearchControl, solve_bnb
from cm_bnb_ros.core.search.checkpoint import load_checkpoint, save_checkpoint
from cm_bnb_ros.errors import ConfigError, InputError

CAM = CameraModel(40.0, 42.0, 15.3, 11.7, 32, 24, dist=(-0.2, 0.05, 0.001, -0.001, 0.0))
R_MAX = 4.0
TOL = 3e-3


def window(seed: int = 14, n: int = 150, w=(1.5, -1.0, 2.0)) -> Problem:
    t, x, y, _ = synthetic_events(CAM, w, n, 0.01, n_segments=3, noise_fraction=0.1, seed=seed)
    return Problem.from_events(t, x, y, CAM, t_ref="middle")


def same_result(a, b) -> None:
    assert np.array_equal(a.omega, b.omega)
    assert a.contrast == b.contrast and a.upper_bound == b.upper_bound
    assert a.status is b.status and a.iterations == b.iterations
    assert a.bound_evaluations == b.bound_evaluations
    assert a.extra["certified_radius"] == b.extra["certified_radius"]
    assert a.extra["queue_size"] == b.extra["queue_size"]


@pytest.mark.parametrize("objective", ["continuous", "discrete"])
def test_a_resumed_search_reaches_the_uninterrupted_certificate(tmp_path, objective):
    """Stopped after 25 boxes and resumed from its checkpoint (twice), the search ends with
    exactly the result of the search that ran through: the same boxes in the same order."""
    p = window()
    whole = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective))
    assert whole.status is Status.OPTIMAL and whole.iterations > 60
    ck = tmp_path / "search.npz"
    part = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective, max_iterations=25),
                     control=SearchControl(checkpoint=ck))
    assert part.status is Status.ITERATION_LIMIT and part.iterations == 25
    state = load_checkpoint(ck, p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective))
    assert state.iterations == 25 and state.n_open == part.extra["queue_size"]
    assert state.best == part.contrast and state.runs == 1
    again = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective, max_iterations=20),
                      control=SearchControl(checkpoint=ck, resume=state))
    assert again.iterations == 45 and again.extra["runs"] == 2  # 20 more boxes
    state = load_checkpoint(ck, p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective))
    final = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective),
                      control=SearchControl(resume=state))
    same_result(final, whole)
    assert final.extra["runs"] == 3
    assert final.extra["objective_evaluations"] == whole.extra["objective_evaluations"]


def test_checkpoints_are_written_while_the_search_runs(tmp_path):
    """``checkpoint_every``: the file on disk during the search is a loadable state of an
    earlier step (its counters at most the search's now)."""
    p = window()
    cfg = bnb_config(r_max=R_MAX, tol=TOL)
    ck = tmp_path / "c.npz"
    seen = []

    def progress(pr):
        if ck.exists() and not pr.final:
            st = load_checkpoint(ck, p, cfg)
            assert st.iterations <= pr.iterations
            seen.append(st.iterations)

    res = solve_bnb(p, cfg, control=SearchControl(checkpoint=ck, checkpoint_every=1e-9,
                                                  progress=progress, progress_every=1e-9))
    assert res.status is Status.OPTIMAL
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] > seen[0]
    assert load_checkpoint(ck, p, cfg).n_open == res.extra["queue_size"]


def test_a_checkpoint_of_another_search_is_refused(tmp_path):
    p = window()
    cfg = bnb_config(r_max=R_MAX, tol=TOL, max_iterations=5)
    ck = tmp_path / "c.npz"
    solve_bnb(p, cfg, control=SearchControl(checkpoint=ck))
    with pytest.raises(InputError, match="another window"):
        load_checkpoint(ck, window(seed=15), cfg)
    with pytest.raises(InputError, match=r"other settings: r_max 4\.0 \(now 5\.0\)"):
        load_checkpoint(ck, p, bnb_config(r_max=5.0, tol=TOL))
    with pytest.raises(InputError, match="rel_tol"):
        load_checkpoint(ck, p, bnb_config(r_max=R_MAX, tol=TOL, rel_tol=0.02))
    # budgets, order and threads may change between runs
    st = load_checkpoint(ck, p, bnb_config(r_max=R_MAX, tol=TOL, time_limit=3.0, threads=2,
                                           order="farthest-first"))
    assert st.iterations == 5


def test_damaged_or_foreign_checkpoint_files_are_refused(tmp_path):
    p = window()
    cfg = bnb_config(r_max=R_MAX, tol=TOL, max_iterations=5)
    ck = tmp_path / "c.npz"
    solve_bnb(p, cfg, control=SearchControl(checkpoint=ck))
    with pytest.raises(InputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "none.npz", p, cfg)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    with pytest.raises(InputError, match="cut.npz: not a readable cm-bnb checkpoint"):
        load_checkpoint(cut, p, cfg)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(InputError, match="not a cm-bnb checkpoint"):
        load_checkpoint(other, p, cfg)
    st = load_checkpoint(ck, p, cfg)
    st.half[0] = -1.0
    save_checkpoint(tmp_path / "bad.npz", st)
    with pytest.raises(InputError, match="damaged checkpoint"):
        load_checkpoint(tmp_path / "bad.npz", p, cfg)
    with pytest.raises(InputError, match="cannot write the checkpoint"):
        save_checkpoint(tmp_path / "no" / "dir.npz", st)


def test_progress_reports_a_falling_gap_and_a_final_report():
    p = window()
    cfg = bnb_config(r_max=R_MAX, tol=TOL)
    reports = []
    res = solve_bnb(p, cfg, control=SearchControl(progress=reports.append, progress_every=1e-9))
    assert len(reports) > 10 and reports[-1].final and not any(r.final for r in reports[:-1])
    last = reports[-1]
    assert last.iterations == res.iterations and last.upper == res.upper_bound
    assert last.certified_radius == res.extra["certified_radius"] == 0.0
    assert last.bound_evaluations == res.bound_evaluations
    uppers = [r.upper for r in reports]
    assert all(b <= a for a, b in zip(uppers, uppers[1:]))  # best first: never rises
    assert [r.iterations for r in reports] == sorted(r.iterations for r in reports)
    assert all(r.rel_gap == pytest.approx((r.upper - r.lower) / r.lower) for r in reports)
    d = reports[0].as_dict()
    assert set(d) == {"seconds", "iterations", "bound_evaluations", "lower", "upper", "rel_gap",
                      "certified_radius", "open_boxes", "omega", "final"}


def test_a_stop_request_interrupts_with_a_valid_bound(tmp_path):
    """``stop``: the search ends with status interrupted, its bound still valid (at least the
    certified optimum), and its checkpoint resumes it to that optimum."""
    p = window()
    cfg = bnb_config(r_max=R_MAX, tol=TOL)
    whole = solve_bnb(p, cfg)
    calls = []
    ck = tmp_path / "c.npz"
    res = solve_bnb(p, cfg, control=SearchControl(stop=lambda: len(calls) > 8 or calls.append(1),
                                                  checkpoint=ck))
    assert res.status is Status.INTERRUPTED and 0 < res.iterations < whole.iterations
    assert res.upper_bound >= whole.contrast - 1e-12 and not res.status.certified
    final = solve_bnb(p, cfg, control=SearchControl(resume=load_checkpoint(ck, p, cfg)))
    same_result(final, whole)


@pytest.mark.parametrize("kw", [{"progress_every": 0}, {"checkpoint_every": -1.0},
                                {"progress_every": math.inf}, {"checkpoint_every": True}])
def test_control_rejects_bad_periods(kw):
    with pytest.raises(ConfigError, match="positive number of seconds"):
        SearchControl(**kw)


@pytest.mark.parametrize("objective", ["continuous", "discrete"])
def test_farthest_first_certifies_and_shrinks_the_radius_early(objective):
    """Farthest first reaches a certificate of the same optimum (within the tolerance) and,
    at a budget where best first still has the far boxes open (radius ``|omega| + r_max``),
    has a smaller radius, confirmed by dense samples of the ball."""
    p = window()
    value = ((lambda w: continuous_contrast(p, w)) if objective == "continuous"
             else (lambda w: discrete_contrast(p, w)))
    best = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective))
    far = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective,
                                  order="farthest-first"))
    assert far.status is Status.OPTIMAL and far.extra["order"] == "farthest-first"
    allowance = Tolerance(TOL, 0.01).allowance
    assert far.contrast >= best.contrast - allowance(best.contrast)
    assert far.upper_bound <= far.contrast + allowance(far.contrast)
    budget = max(10, best.iterations // 3)
    b = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective, max_iterations=budget))
    f = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective, max_iterations=budget,
                                order="farthest-first"))
    rb, rf = b.extra["certified_radius"], f.extra["certified_radius"]
    assert rf < rb
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(3000, 3))
    pts *= (R_MAX * rng.random(3000) ** (1 / 3) / np.linalg.norm(pts, axis=1))[:, None]
    bar = f.contrast + allowance(f.contrast)
    assert all(value(w) <= bar for w in pts[np.linalg.norm(pts - f.omega, axis=1) > rf])
