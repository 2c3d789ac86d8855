"""Solve settings, window jobs and the one solve-a-window function (cm_bnb_ros.pipeline.solving,
cm_bnb_ros.pipeline.jobs)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.pipeline.jobs import WindowJob
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.pipeline.solving import SolveSettings, curvature_covariance, solve_job, warm_up
from cm_bnb_ros.pipeline.windows import cut_windows

CAM = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)
START = 1_000_000_000


def job(n: int = 300, camera: CameraModel | None = CAM, **kw) -> WindowJob:
    t, x, y, _p = synthetic_events(CAM, (2.0, -3.0, 1.5), n, 0.01, seed=3)
    return WindowJob(index=4, start_ns=START, end_ns=START + 10_000_000, frame_id="cam", t=t,
                     x=x.astype(np.uint16), y=y.astype(np.uint16), n_total=kw.pop("n_total", n),
                     camera=camera, **kw)


@pytest.mark.parametrize("values, key, text", [
    ({"method": "newton"}, "method", "method must be one of bnb, bnb-continuous, gd, rw; got"),
    ({"r_max": -1.0}, "r_max", "r_max must be a positive finite rate (rad/s); got -1.0"),
    ({"r_max": None}, "r_max", "r_max is required for method bnb-continuous (the radius"),
    ({"tol": math.nan}, "tol", "tol must be a finite number >= 0; got nan"),
    ({"rel_tol": -1.0}, "rel_tol", "rel_tol must be a finite number >= 0; got -1.0"),
    ({"tol": 0.0, "rel_tol": 0.0}, "tol", "tol and rel_tol cannot both be 0"),
    ({"time_limit_s": 0.0}, "time_limit_s", "time_limit_s must be > 0 seconds; got 0.0"),
    ({"t_ref": "end"}, "t_ref", "t_ref must be 'start' or 'middle'; got 'end'"),
    ({"min_events": 0}, "min_events", "min_events must be an integer >= 1; got 0"),
    ({"max_iterations": 2.5}, "max_iterations", "max_iterations must be an integer >= 1 (boxes"),
    ({"multistart": "yes"}, "multistart", "multistart must be true or false; got 'yes'"),
    ({"local_incumbent": 1}, "local_incumbent", "local_incumbent must be true or false; got 1"),
    ({"local_time_limit": True}, "local_time_limit",
     "local_time_limit applies to the local methods gd and rw, not method bnb-continuous"),
    ({"method": "gd", "max_evaluations": 0}, "max_evaluations",
     "max_evaluations must be an integer >= 1 (objective evaluations per window); got 0"),
    ({"covariance": "no"}, "covariance", "covariance must be true or false; got 'no'"),
    ({"catch_up_s": 0.0}, "catch_up_s", "catch_up_s must be > 0 seconds (inf: never); got 0.0"),
    ({"catch_up_s": True}, "catch_up_s", "catch_up_s must be > 0 seconds (inf: never); got True"),
    ({"method": "bnb-continuous", "pair_radius": -1.0}, "pair_radius",
     "pair_radius must be a finite number >= 0 (pixels per sigma); got -1.0"),
    ({"method": "bnb-continuous", "taylor_radius": math.inf}, "taylor_radius",
     "taylor_radius must be a finite number >= 0 (pixels per sigma); got inf"),
    ({"method": "bnb-continuous", "pair_tile": 12}, "pair_tile",
     "pair_tile must be one of (4, 8, 16, 32, 64) pixels; got 12"),
])
def test_settings_checks_carry_the_field_as_key(values, key, text):
    with pytest.raises(ConfigError) as exc:
        SolveSettings(**values)
    assert exc.value.key == key and str(exc.value).startswith(text), str(exc.value)
    assert exc.value.renamed({key: "--opt"}).startswith("--opt ")


def test_coupled_bound_settings_reach_the_bnb_config():
    from cm_bnb_ros.pipeline.solving import bnb_config

    cfg = bnb_config(SolveSettings(tol=1e-3, rel_tol=0.0, method="bnb-continuous",
                                   pair_radius=1.5, pair_tile=32, taylor_radius=0.0))
    assert (cfg.pair_radius, cfg.pair_tile, cfg.taylor_radius) == (1.5, 32, 0.0)
    default = bnb_config(SolveSettings(method="bnb-continuous"))
    assert (default.pair_radius, default.pair_tile, default.taylor_radius) == (0.0, 16, 2.0)


def test_local_methods_need_no_radius_and_zero_tolerances_are_fine_for_them():
    assert SolveSettings(method="gd", r_max=None, tol=0.0, rel_tol=0.0).r_max is None
    assert not SolveSettings(method="rw").is_bnb and SolveSettings(method="bnb-continuous").is_bnb


def test_solve_job_solved_skipped_and_error_results():
    gd = SolveSettings(method="gd", r_max=6.0, min_events=10)
    r = solve_job(gd, CAM, job(n_total=500), init=(0.1, 0.2, 0.3))
    assert isinstance(r, WindowResult) and r.ok and r.status in (Status.CONVERGED,
                                                                 Status.NOT_CONVERGED)
    assert r.n_events == 300 and r.n_total == 500 and r.init == (0.1, 0.2, 0.3)
    assert r.method == "gd" and r.stamp_ns == START + 5_000_000 and r.seconds > 0
    assert np.linalg.norm(r.omega - (2.0, -3.0, 1.5)) < 0.5

    skipped = solve_job(gd, CAM, job(n=9))
    assert skipped.status == Status.SKIPPED and np.all(np.isnan(skipped.omega))
    assert skipped.error == "9 event(s), fewer than min_events 10" and skipped.n_events == 9

    small = CameraModel(100.0, 100.0, 20.0, 20.0, 40, 40)  # the events lie outside it
    err = solve_job(gd, small, job())
    assert err.status == Status.ERROR and "outside" in err.error and "\n" not in err.error
    assert err.n_events == 300 and np.all(np.isnan(err.omega)) and not err.ok
    for u in (skipped, err):  # no estimate: no objective values, no covariance
        assert math.isnan(u.objective) and math.isnan(u.init_objective) and u.covariance is None

    # the camera may come with the job; without any, the window is an error, not a raise
    assert np.array_equal(solve_job(gd, None, job()).omega, solve_job(gd, CAM, job()).omega)
    none = solve_job(gd, None, job(camera=None))
    assert none.status == Status.ERROR and "no camera" in none.error


def test_solve_job_image_and_bnb():
    bnb = SolveSettings(rel_tol=0.0, method="bnb", r_max=6.0, tol=0.05, max_iterations=50, make_image=True,
                        multistart=False, min_events=1)
    r = solve_job(bnb, CAM, job())
    assert r.ok and r.upper_bound >= r.contrast and r.iterations <= 50
    # bnb's own objective is the discrete contrast; no start, so no objective there
    assert r.objective == r.contrast and r.gap == r.upper_bound - r.objective
    assert math.isnan(r.init_objective)
    assert r.image.dtype == np.uint8 and r.image.shape == (96, 128) and r.image.max() == 255
    warm_up(bnb)  # raises on failure


def test_solve_job_carries_the_certified_radius():
    """The BnB's certificate in rad/s reaches the window's result: the search's own
    ``extra["certified_radius"]`` (0 iff certified, else within |omega| + r_max); the local
    methods and unsolved windows have none (NaN)."""
    from cm_bnb_ros.pipeline.solving import solve_problem

    tight = SolveSettings(method="bnb-continuous", r_max=6.0, tol=0.0, rel_tol=1e-6,
                          max_iterations=4, multistart=False, min_events=1, t_ref="middle",
                          time_limit_s=3600.0)  # the same search on any machine, compiling or not
    r = solve_job(tight, CAM, job())
    assert r.status is Status.ITERATION_LIMIT and not r.certified
    assert 0 < r.certified_radius <= np.linalg.norm(r.omega) + 6.0
    prob = Problem.from_events(job().t, job().x, job().y, CAM, t0=0.0, t_ref="middle")
    res, _c = solve_problem(tight, prob)
    assert r.certified_radius == res.extra["certified_radius"]
    loose = replace(tight, tol=1e6, rel_tol=0.0)  # any gap certifies
    c = solve_job(loose, CAM, job())
    assert c.certified and c.certified_radius == 0.0
    gd = solve_job(SolveSettings(method="gd", r_max=6.0), CAM, job())
    assert gd.ok and math.isnan(gd.certified_radius)
    skipped = solve_job(replace(tight, min_events=1000), CAM, job())
    assert skipped.status is Status.SKIPPED and math.isnan(skipped.certified_radius)


def test_from_window_ends_partial_windows_at_their_latest_event():
    t = START + np.array([0, 3_000_000, 12_000_000, 14_000_000], np.int64)
    ev = Events.from_arrays([1, 2, 3, 4], [5, 6, 7, 8], t, [0, 1, 0, 1])
    windows, _rep = cut_windows(ev, 0.01, frame_id="cam")
    full, last = (WindowJob.from_window(w, CAM, received_at=2.5) for w in windows)
    assert "partial" not in windows[0].flags and "partial" in windows[1].flags
    assert (full.start_ns, full.end_ns) == (START, START + 10_000_000)
    assert (last.start_ns, last.end_ns) == (START + 10_000_000, START + 14_000_001)
    assert windows[1].end_ns == START + 20_000_000  # the slot's end, not the job's
    assert np.allclose(last.t, [0.002, 0.004]) and last.t.dtype == np.float64
    assert list(last.x) == [3, 4] and last.camera is CAM and last.received_at == 2.5
    assert last.n_total == 2 and last.n_events == 2 and not last.capped
    u = last.unsolved("gd", Status.ERROR, "a\n  b", seconds=1.5, worker_pid=7)
    assert u.error == "a b" and u.seconds == 1.5 and u.worker_pid == 7
    assert u.stamp_ns == last.stamp_ns == START + 12_000_000


SMOOTH = SolveSettings(method="gd", r_max=6.0, min_events=1, local_time_limit=True, covariance=True,
                       t_ref="middle")


def test_smooth_path_result_objective_and_covariance():
    r = solve_job(SMOOTH, CAM, job(n=400), init=(1.8, -2.8, 1.2))
    assert r.ok and r.method == "gd" and r.status in (Status.CONVERGED, Status.NOT_CONVERGED)
    assert np.linalg.norm(r.omega - (2.0, -3.0, 1.5)) < 0.5
    assert math.isnan(r.upper_bound) and math.isnan(r.gap) and 0 < r.iterations
    assert r.bound_evaluations <= SMOOTH.max_evaluations
    # contrast: the discrete one (every result's); objective: the method's own (smooth) one
    from cm_bnb_ros.core.model.images import discrete_contrast
    from cm_bnb_ros.core.objective.smooth import smooth_objective

    prob = Problem.from_events(job(n=400).t, job(n=400).x, job(n=400).y, CAM, t0=0.0,
                               t_ref="middle")
    assert r.contrast == discrete_contrast(prob, r.omega)
    assert r.objective == pytest.approx(smooth_objective(prob, r.omega), rel=1e-12)
    assert r.objective != r.contrast and math.isnan(r.init_objective)
    c = r.covariance
    assert c.shape == (3, 3) and np.array_equal(c, c.T) and np.linalg.eigvalsh(c).min() > 0
    # without it asked for, no covariance; the budget stops the ascent
    r1 = solve_job(SolveSettings(method="gd", r_max=6.0, local_time_limit=True, max_evaluations=1,
                                 t_ref="middle"), CAM, job(n=400), init=(1.0, -2.0, 1.0))
    assert r1.covariance is None and r1.bound_evaluations == 1
    assert r1.status == Status.NOT_CONVERGED and np.allclose(r1.omega, (1.0, -2.0, 1.0))


def test_bnb_result_gives_the_objective_at_the_start():
    bnb = SolveSettings(method="bnb-continuous", r_max=6.0, tol=0.0, rel_tol=0.01,
                        max_iterations=3, multistart=False, local_incumbent=False,
                        min_events=1, t_ref="middle")
    init = (2.1, -2.9, 1.4)
    r = solve_job(bnb, CAM, job(n=300), init=init)
    assert r.ok and r.upper_bound >= r.objective >= r.init_objective > 0 and r.covariance is None
    from cm_bnb_ros.core.model.images import continuous_contrast, discrete_contrast

    prob = Problem.from_events(job(n=300).t, job(n=300).x, job(n=300).y, CAM, t0=0.0,
                               t_ref="middle")
    assert r.init_objective == pytest.approx(continuous_contrast(prob, init), rel=1e-12)
    assert r.objective == pytest.approx(continuous_contrast(prob, r.omega), rel=1e-12)
    assert r.gap == pytest.approx(r.upper_bound - r.objective)
    assert r.contrast == discrete_contrast(prob, r.omega)  # the discrete one, whatever the method
    # a start outside the ball is valued where the BnB puts it: on the sphere
    far = (30.0, 0.0, 0.0)
    r2 = solve_job(bnb, CAM, job(n=300), init=far)
    assert r2.init_objective == pytest.approx(continuous_contrast(prob, (6.0, 0.0, 0.0)),
                                              rel=1e-12)


def _window(n: int, seed: int = 3) -> Problem:
    t, x, y, _p = synthetic_events(CAM, (2.0, -3.0, 1.5), n, 0.01, seed=seed)
    return Problem.from_events(t, x, y, CAM, t0=0.0, t_ref="middle")


def test_curvature_covariance_is_spd_and_shrinks_with_more_events():
    """SPD; its size falls with the events (median over windows: one window's jackknife
    scale is a single noisy sample); errors against the truth are of its size (the mean of
    e^T C^-1 e is 3 for a calibrated covariance, measured 2.4 / 6.0 here)."""
    from cm_bnb_ros.core.objective.smooth import smooth_ascent

    truth = np.array([2.0, -3.0, 1.5])
    traces, m2 = {}, []
    for n in (500, 4000):
        for seed in range(4):
            prob = _window(n, seed)
            w = smooth_ascent(prob, truth)["omega"]
            c = curvature_covariance(prob, w)
            assert np.array_equal(c, c.T) and np.linalg.eigvalsh(c).min() > 0
            traces.setdefault(n, []).append(np.trace(c))
            m2.append((w - truth) @ np.linalg.solve(c, w - truth))
    assert np.median(traces[4000]) < 0.3 * np.median(traces[500]), traces
    assert 0.3 < np.mean(m2) < 15.0, m2
    assert curvature_covariance(_window(15), truth) is None  # too few events
    assert curvature_covariance(_window(500), truth, groups=1) is None


def old_covariance(problem: Problem, omega, groups: int = 2):
    """curvature_covariance as it was computed before the ascent returned its inputs: each
    subset k::K copied into a problem of its own, evaluated by smooth_objective_grad_hess,
    then the algebra of reference_covariance."""
    from cm_bnb_ros.core.objective.smooth import smooth_objective_grad_hess

    w = np.asarray(omega, np.float64)
    grads, hesses = [], []
    for k in range(groups):
        sub = Problem(camera=problem.camera,
                      bearings=np.ascontiguousarray(problem.bearings[k::groups]),
                      t=np.ascontiguousarray(problem.t[k::groups]), n_total=problem.n_total,
                      t_offset=problem.t_offset)
        _v, gk, hk = smooth_objective_grad_hess(sub, w)
        grads.append(gk)
        hesses.append(hk)
    return reference_covariance(np.array(grads), np.array(hesses))


@pytest.mark.parametrize("groups", [2, 3])
def test_covariance_from_the_ascent_equals_the_recomputed_one(groups):
    """The terms the local solve hands over give the covariance computed from scratch (and
    the old per-subset computation) to rounding, on warm and cold starts."""
    from cm_bnb_ros.core.local import solve_local

    for seed, start in ((0, None), (1, [2.1, -2.9, 1.4]), (2, [1.0, -1.0, 1.0])):
        prob = _window(3000, seed)
        r = solve_local(prob, method="gd", r_max=None, max_iterations=60, time_limit=math.inf,
                        xtol=1e-6, start=start, covariance_groups=groups)
        terms = (r.extra["group_gradients"], r.extra["group_hessians"])
        got = curvature_covariance(prob, r.omega, groups=groups, terms=terms)
        ref = old_covariance(prob, r.omega, groups)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)
        np.testing.assert_allclose(curvature_covariance(prob, r.omega, groups=groups), ref,
                                   rtol=1e-12, atol=0)
    with pytest.raises(InputError, match="terms"):
        bad = (np.zeros((2, 3)), np.zeros((3, 3, 3)))
        curvature_covariance(prob, r.omega, groups=groups, terms=bad)


def test_covariance_is_none_where_the_terms_define_none():
    """Terms that are not finite, or whose summed Hessian is not negative definite (not at a
    maximum), give no covariance; a zero gradient (no jackknife spread) gives none either."""
    prob = _window(3000, 0)
    w = np.array([2.0, -3.0, 1.5])
    grads = np.array([[1.0, -2.0, 0.5], [-0.5, 1.0, 2.0]])
    concave = -np.array([np.diag([3.0, 2.0, 1.0]), np.diag([2.5, 2.0, 1.5])])
    good = curvature_covariance(prob, w, terms=(grads, concave))
    assert good is not None and np.array_equal(good, good.T)
    np.testing.assert_allclose(good, reference_covariance(grads, concave), rtol=1e-12)
    for bad in (np.where(np.arange(3) == 1, np.nan, grads), np.where(np.arange(3) == 2, np.inf, grads)):
        assert curvature_covariance(prob, w, terms=(bad, concave)) is None
    assert curvature_covariance(prob, w, terms=(grads, -concave)) is None  # convex: a minimum
    saddle = concave.copy()
    saddle[:, 2, 2] = 5.0
    assert curvature_covariance(prob, w, terms=(grads, saddle)) is None
    assert curvature_covariance(prob, w, terms=(np.zeros((2, 3)), concave)) is None


def reference_covariance(grads, hesses):
    """The numpy reference of the covariance's algebra from the subsets' terms."""
    k_sub = len(grads)
    steps, hess = [], np.zeros((3, 3))
    for gk, hk in zip(grads, hesses):
        hk = 0.5 * (hk + hk.T)
        hess += k_sub * hk
        lk, vk = np.linalg.eigh(hk)
        mag = np.maximum(np.abs(lk), max(float(np.abs(lk).max()) * 1e-8, 1e-300))
        steps.append(vk @ ((vk.T @ gk) / mag))
    s2 = sum(float(d @ -hess @ d) for d in steps) / (3.0 * k_sub * (k_sub - 1))
    cov = s2 * np.linalg.inv(-hess)
    return 0.5 * (cov + cov.T)


def test_solve_job_covariance_uses_the_ascent_and_matches_the_old_one():
    """The node's first solve (gd with the covariance): the published covariance is the old
    computation's at the estimate; without the covariance nothing extra is computed."""
    from cm_bnb_ros.pipeline.solving import solve_problem

    s = SolveSettings(method="gd", r_max=10.0, t_ref="middle", min_events=1, covariance=True)
    j = job(3000)
    res = solve_job(s, None, j, (2.1, -2.9, 1.4))
    prob = Problem.from_events(j.t, j.x, j.y, CAM, t0=0.0, t_ref="middle")
    np.testing.assert_allclose(res.covariance, old_covariance(prob, res.omega), rtol=1e-12)
    r_cov, _c = solve_problem(s, prob, (2.1, -2.9, 1.4))
    assert len(r_cov.extra["group_hessians"]) == 2
    r_off, _c = solve_problem(replace(s, covariance=False), prob, (2.1, -2.9, 1.4))
    assert "group_hessians" not in r_off.extra
    np.testing.assert_array_equal(r_off.omega, r_cov.omega)


def test_local_methods_converge_to_the_pipeline_xtol():
    """gd/rw through solve_problem run the ascent to LOCAL_XTOL (3e-3 rad/s): the same
    result as solve_local with that xtol, within it of the 1e-9 optimum, in fewer or as
    many evaluations."""
    from cm_bnb_ros.core.local import solve_local
    from cm_bnb_ros.pipeline.solving import LOCAL_XTOL, solve_problem

    assert LOCAL_XTOL == 3e-3
    prob = _window(3000, 1)
    start = np.array([2.3, -2.7, 1.2])
    for method in ("gd", "rw"):
        s = SolveSettings(tol=1e-3, rel_tol=0.0, method=method, r_max=10.0, t_ref="middle", min_events=1)
        res, _c = solve_problem(s, prob, start)
        budget = dict(max_iterations=60, time_limit=math.inf)  # the settings' gd/rw budget
        same = solve_local(prob, method=method, r_max=10.0, start=start, xtol=LOCAL_XTOL, **budget)
        fine = solve_local(prob, method=method, r_max=10.0, start=start, xtol=1e-9, **budget)
        np.testing.assert_array_equal(res.omega, same.omega)
        assert np.linalg.norm(res.omega - fine.omega) < 2 * LOCAL_XTOL
        assert res.bound_evaluations <= fine.bound_evaluations


def test_a_late_first_solve_catches_up_without_the_covariance():
    """A window whose solve starts later than catch_up_s after it was complete is solved
    the same way but without the covariance, and says so; on time, or without a
    completion time, it gets its covariance."""
    import time

    s = replace(SMOOTH, catch_up_s=0.05)
    on_time = solve_job(s, CAM, job(n=400, received_at=time.monotonic()), init=(1.8, -2.8, 1.2))
    late = solve_job(s, CAM, job(n=400, received_at=time.monotonic() - 0.2), init=(1.8, -2.8, 1.2))
    unknown = solve_job(s, CAM, job(n=400), init=(1.8, -2.8, 1.2))
    assert not on_time.caught_up and on_time.covariance is not None
    assert not unknown.caught_up and unknown.covariance is not None
    assert late.caught_up and late.covariance is None and late.ok
    np.testing.assert_array_equal(late.omega, on_time.omega)
    assert late.objective == on_time.objective
    # the default (inf) never catches up; nor does a method without the covariance
    assert not solve_job(SMOOTH, CAM, job(n=400, received_at=1.0), init=(1.8, -2.8, 1.2)).caught_up
    bare = replace(s, covariance=False)
    assert not solve_job(bare, CAM, job(n=400, received_at=1.0), init=(1.8, -2.8, 1.2)).caught_up


def test_a_window_that_lost_too_much_is_incomplete_and_below_it_flagged_and_inflated():
    """``max_loss`` (a fraction of the span): above it the window is not solved (status
    incomplete, the reason names the loss and the setting); at or below it, it is solved,
    carries its loss, and its covariance is the intact one over (1 - fraction)."""
    from cm_bnb_ros.pipeline.solving import loss_reason

    s = SolveSettings(method="gd", r_max=6.0, min_events=1, covariance=True, t_ref="middle")
    intact = solve_job(s, CAM, job(n=400))
    heavy = solve_job(s, CAM, replace(job(n=400), lost_packets=4, lost_ns=2_500_000))
    assert heavy.status is Status.INCOMPLETE and not heavy.ok
    assert np.all(np.isnan(heavy.omega)) and heavy.covariance is None
    assert (heavy.lost_packets, heavy.lost_ns) == (4, 2_500_000)
    assert heavy.error == ("lost 4 packet(s) over 2.5 ms of its 10 ms span (25 %, more than "
                           "max_loss 0.1 of it): not solved, not published")
    assert heavy.error == loss_reason(replace(job(n=400), lost_packets=4, lost_ns=2_500_000), s)
    light = solve_job(s, CAM, replace(job(n=400), lost_packets=1, lost_ns=500_000))
    assert light.ok and light.lost and light.loss_fraction == 0.05
    assert np.array_equal(light.omega, intact.omega)  # the same events, the same estimate
    np.testing.assert_allclose(light.covariance, intact.covariance / 0.95, rtol=1e-12)
    # a looser max_loss solves the heavy one too; packets without a span are only flagged
    assert solve_job(replace(s, max_loss=0.3), CAM,
                     replace(job(n=400), lost_packets=4, lost_ns=2_500_000)).ok
    flagged = solve_job(s, CAM, replace(job(n=400), lost_packets=2))
    assert flagged.ok and flagged.lost_packets == 2
    np.testing.assert_array_equal(flagged.covariance, intact.covariance)
    with pytest.raises(ConfigError, match="max_loss must be at most 1"):
        SolveSettings(max_loss=1.5)
    with pytest.raises(ConfigError, match="max_loss must be a finite number >= 0"):
        SolveSettings(max_loss=-0.1)


def test_a_windows_loss_reaches_its_job():
    from cm_bnb_ros.pipeline.windows import WindowCutter

    c = WindowCutter(0.01)
    t = START + np.array([0, 2_000_000, 9_000_000, 13_000_000], np.int64)
    e = Events.from_arrays([1, 2, 3, 4], [5, 6, 7, 8], t, [0, 1, 0, 1])
    (w,) = c.push(e[:2]) + c.push(e[2:], lost_before=2)
    j = WindowJob.from_window(w, CAM)
    assert (j.lost_packets, j.lost_ns) == (2, 7_000_000)  # 2 .. 9 ms
    u = j.unsolved("gd", Status.ERROR, "x")
    assert (u.lost_packets, u.lost_ns) == (2, 7_000_000)
