"""Branch-and-bound against brute force, local baselines, limits and input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bound_cases import BNB_SETTINGS, bnb_config, local_config
from cm_bnb_ros.core.search.bnb import BnBConfig, solve_bnb
from cm_bnb_ros.core.result import Status
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.images import continuous_contrast, discrete_contrast
from cm_bnb_ros.core.local import solve_local
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import ConfigError, InputError

CAM = CameraModel(40.0, 42.0, 15.3, 11.7, 32, 24, dist=(-0.2, 0.05, 0.001, -0.001, 0.0))
R_MAX = 4.0
TOL = 3e-3  # above one pixel-pair step (2/P = 2.6e-3) of the 32x24 image


def window(seed, n, w, t_ref="start"):
    t, x, y, _ = synthetic_events(CAM, w, n, 0.01, n_segments=3, noise_fraction=0.1, seed=seed)
    return Problem.from_events(t, x, y, CAM, t_ref=t_ref)


CASES = [(11, 120, (1.0, -2.0, 2.5), "start"), (12, 200, (-2.5, 1.0, 0.5), "start"),
         (13, 300, (0.5, 0.5, -3.0), "start"), (13, 300, (0.5, 0.5, -3.0), "middle")]


def brute_force(problem, objective, r_max, n_grid=17, n_refine=6, keep=6):
    """Dense grid over the ball, then repeated finer grids around the best points."""
    g = np.linspace(-r_max, r_max, n_grid)
    pts = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    pts = pts[np.linalg.norm(pts, axis=1) <= r_max]
    vals = np.array([objective(w) for w in pts])
    best_val = vals.max()
    step = g[1] - g[0]
    cand = pts[np.argsort(vals)[-keep:]]
    for _ in range(n_refine):
        step /= 2.5
        loc = np.linspace(-step * 2, step * 2, 5)
        offs = np.array(np.meshgrid(loc, loc, loc, indexing="ij")).reshape(3, -1).T
        new_pts = (cand[:, None, :] + offs[None]).reshape(-1, 3)
        new_pts = new_pts[np.linalg.norm(new_pts, axis=1) <= r_max]
        new_vals = np.array([objective(w) for w in new_pts])
        best_val = max(best_val, new_vals.max())
        cand = new_pts[np.argsort(new_vals)[-keep:]]
    return best_val


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"seed{c[0]}-n{c[1]}-{c[3]}")
def solved(request):
    seed, n, w, t_ref = request.param
    p = window(seed, n, w, t_ref)
    res = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL))
    return p, res


def test_bnb_is_optimal_and_certified(solved):
    p, res = solved
    assert res.status == Status.OPTIMAL
    assert res.gap <= TOL + 1e-12
    assert res.upper_bound >= res.contrast
    assert np.linalg.norm(res.omega) <= R_MAX + 1e-12
    assert res.contrast == pytest.approx(discrete_contrast(p, res.omega), abs=1e-12)
    assert res.n_events == p.n_events and res.iterations > 0 and res.bound_evaluations > 0


def test_bnb_beats_brute_force(solved):
    p, res = solved
    best = brute_force(p, lambda w: discrete_contrast(p, w), R_MAX)
    assert best <= res.contrast + TOL + 1e-12
    assert best <= res.upper_bound + 1e-12


def test_bnb_not_below_local_baselines_from_any_start(solved):
    p, res = solved
    rng = np.random.default_rng(0)
    starts = [np.zeros(3)] + list(rng.uniform(-R_MAX / 2, R_MAX / 2, (3, 3)))
    for method in ("gd", "rw"):
        for s in starts:
            loc = solve_local(p, local_config(method=method, r_max=R_MAX), start=s)
            assert loc.contrast <= res.contrast + TOL + 1e-12


def test_initial_incumbent_keeps_global_optimum(solved):
    p, res = solved
    for init in ([0.0, 0.0, 0.0], [3.0, -3.0, 3.0], list(res.omega)):
        r2 = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, local_incumbent=False), init=init)
        assert r2.status == Status.OPTIMAL
        assert abs(r2.contrast - res.contrast) <= TOL + 1e-12


def test_continuous_bnb_against_brute_force():
    p = window(15, 60, (1.0, -1.0, 1.5))
    tol = 2e-3
    r = solve_bnb(p, bnb_config(r_max=3.0, tol=tol, objective="continuous"))
    assert r.status == Status.OPTIMAL and r.method == "bnb-continuous"
    assert r.contrast == pytest.approx(continuous_contrast(p, r.omega), rel=1e-9)
    best = brute_force(p, lambda w: continuous_contrast(p, w), 3.0, n_grid=11, n_refine=4, keep=4)
    assert best <= r.contrast + tol + 1e-9


def test_iteration_limit_reports_gap():
    p = window(16, 300, (2.0, 1.0, 0.0))
    r = solve_bnb(p, bnb_config(r_max=R_MAX, tol=1e-9, max_iterations=5, local_incumbent=False))
    assert r.status == Status.ITERATION_LIMIT
    assert r.iterations == 5
    assert r.gap > 0 and r.upper_bound > r.contrast


@pytest.mark.parametrize("kwargs, key, text", [
    (dict(r_max=0.0), "r_max", "r_max must be a positive finite rate (rad/s); got 0.0"),
    (dict(r_max=-1.0), "r_max", "r_max must be a positive finite rate"),
    (dict(r_max=float("nan")), "r_max", "r_max must be a positive finite rate"),
    (dict(r_max="1"), "r_max", "r_max must be a positive finite rate"),
    (dict(r_max=1.0, tol=-1.0), "tol", "tol must be a finite number >= 0; got -1.0"),
    (dict(r_max=1.0, tol=0.0), "tol", "tol and rel_tol cannot both be 0"),
    (dict(r_max=1.0, rel_tol=math.inf), "rel_tol", "rel_tol must be a finite number >= 0"),
    (dict(r_max=1.0, objective="x"), "objective", "objective must be 'discrete' or"),
    (dict(r_max=1.0, sigma=0.0), None, "sigma and truncate must be positive and finite"),
    (dict(r_max=1.0, truncate="3"), None, "sigma and truncate must be numbers"),
    (dict(r_max=1.0, sigma="x"), None, "sigma and truncate must be numbers"),
    (dict(r_max=1.0, max_iterations=0), "max_iterations", "max_iterations must be an integer >= 1"),
    (dict(r_max=1.0, max_iterations=2.5), "max_iterations", "max_iterations must be an integer"),
    (dict(r_max=1.0, time_limit=0.0), "time_limit", "time_limit must be > 0 seconds; got 0.0"),
    (dict(r_max=1.0, heuristic_share=1.5), "heuristic_share", "heuristic_share must be in (0, 1]"),
    (dict(r_max=1.0, mass_bound=1), "mass_bound", "mass_bound must be true or false; got 1"),
    (dict(r_max=1.0, multistart="no"), "multistart", "multistart must be true or false"),
    (dict(r_max=1.0, local_incumbent=None), "local_incumbent", "local_incumbent must be true"),
    (dict(r_max=1.0, multistart_events=5), "multistart_events",
     "multistart_events must be an integer >= 10; got 5"),
    (dict(r_max=1.0, multistart_starts=0), "multistart_starts", "multistart_starts must be an"),
    (dict(r_max=1.0, multistart_grid=2), "multistart_grid", "multistart_grid must be an integer >= 8"),
])
def test_config_validation(kwargs, key, text):
    """Each bad setting is a ConfigError keyed by its field, worded as SolveSettings words it
    (the shared checks of cm_bnb_ros.core.checks)."""
    with pytest.raises(ConfigError) as exc:
        bnb_config(**kwargs)
    assert exc.value.key == key and str(exc.value).startswith(text), str(exc.value)


def test_config_requires_the_front_end_settings():
    """The BnBConfig holds no front-end defaults: each of them is a required keyword; the
    algorithm's constants keep theirs, and the limits default to none."""
    from cm_bnb_ros.core.search.bnb import NO_LIMIT

    required = dict(r_max=1.0, **BNB_SETTINGS)
    assert set(BNB_SETTINGS) == {"tol", "rel_tol", "objective", "taylor_radius", "pair_radius",
                                 "pair_tile", "local_incumbent", "multistart"}
    BnBConfig(**required)
    for name in required:
        with pytest.raises(TypeError, match=name):
            BnBConfig(**{k: v for k, v in required.items() if k != name})
    with pytest.raises(TypeError):
        BnBConfig(1.0, 1e-3, 0.0, "discrete", 2.0, 0.0, 16, True, True)  # keywords only
    cfg = bnb_config(r_max=1.0)
    assert (cfg.max_iterations, cfg.time_limit) == (NO_LIMIT, math.inf)
    assert (cfg.sigma, cfg.truncate, cfg.mass_bound, cfg.heuristic_share) == (1.0, 3.0, True, 0.25)
    assert (cfg.multistart_events, cfg.multistart_starts, cfg.multistart_grid) == (1500, 4, 20_000)
    tol = bnb_config(r_max=1.0, tol=0.01, rel_tol=0.1).tolerance
    assert (tol.tol, tol.rel_tol) == (0.01, 0.1) and tol.allowance(-2.0) == 0.2


def test_config_stores_numbers_as_float_and_int():
    cfg = bnb_config(r_max=np.float32(2), tol=0, rel_tol=np.float64(0.01), max_iterations=7.0,
                     time_limit=5, multistart_events=np.int64(100))
    assert (cfg.r_max, cfg.tol, cfg.rel_tol, cfg.time_limit) == (2.0, 0.0, 0.01, 5.0)
    assert all(type(v) is float for v in (cfg.r_max, cfg.tol, cfg.rel_tol, cfg.time_limit))
    assert (cfg.max_iterations, cfg.multistart_events) == (7, 100)
    assert type(cfg.max_iterations) is int and type(cfg.multistart_events) is int


def test_bad_init_rejected():
    p = window(17, 30, (0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="init"):
        solve_bnb(p, bnb_config(r_max=1.0), init=[1.0, float("inf"), 0.0])


def test_middle_reference_time():
    """t_ref='middle' centres the times on the window (|t| <= T/2); the search stays exact."""
    p = window(18, 150, (1.0, -1.0, 2.0), "middle")
    assert p.t.min() == pytest.approx(-p.t.max()) and p.t_offset > 0
    r = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL))
    assert r.status == Status.OPTIMAL
    best = brute_force(p, lambda w: discrete_contrast(p, w), R_MAX, n_grid=13, n_refine=4)
    assert best <= r.contrast + TOL + 1e-12
    with pytest.raises(InputError, match="t_ref"):
        Problem.from_events([0.0, 0.001], [1, 2], [1, 2], CAM, t_ref="end")


def test_multistart_only_raises_the_incumbent_and_keeps_the_certificate():
    """The multistart heuristic changes where the search starts, never the answer's
    guarantee: optimal runs agree within tol with and without it, a budgeted run with it
    is never worse than the same budget without it, and its point is valued correctly."""
    p = window(19, 250, (3.0, -2.0, 1.0), "middle")
    on = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL))
    off = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, multistart=False))
    assert on.status == off.status == Status.OPTIMAL
    assert abs(on.contrast - off.contrast) <= TOL + 1e-12
    assert on.upper_bound >= off.contrast and off.upper_bound >= on.contrast
    for budget in (1, 3):
        b_on = solve_bnb(p, bnb_config(r_max=R_MAX, tol=1e-9, max_iterations=budget,
                                       multistart_events=100))
        b_off = solve_bnb(p, bnb_config(r_max=R_MAX, tol=1e-9, max_iterations=budget,
                                        multistart=False))
        assert b_on.contrast >= b_off.contrast - 1e-12
        assert b_on.contrast == pytest.approx(discrete_contrast(p, b_on.omega), rel=1e-12)
        assert np.linalg.norm(b_on.omega) <= R_MAX + 1e-12
        assert b_on.upper_bound >= b_on.contrast


def test_heuristics_never_consume_the_time_limit():
    """With a time limit, the ascents and the multistart stop at heuristic_share of it, so
    the branch-and-bound still expands boxes (a 240x180 window whose multistart alone takes
    longer than the limit on any machine: 4 ascents on 1500 events + a polish on 20000)."""
    from cm_bnb_ros.core.model.camera import DAVIS240C

    t, x, y, _ = synthetic_events(DAVIS240C, [1.0, -2.0, 1.5], 20000, 0.01, n_segments=40,
                                  noise_fraction=0.05, seed=3)
    p = Problem.from_events(t, x, y, DAVIS240C)
    solve_bnb(p, bnb_config(r_max=8.0, rel_tol=0.5, max_iterations=1, multistart=False))  # compile
    limit = 0.4
    cfg = bnb_config(r_max=8.0, rel_tol=0.01, tol=0.0, time_limit=limit, heuristic_share=0.25)
    r = solve_bnb(p, cfg)
    assert r.extra["heuristic_seconds"] <= 0.25 * limit + 0.3  # one evaluation may overrun
    assert r.iterations >= 1 and r.status is Status.TIME_LIMIT
    assert r.extra["rel_gap"] == pytest.approx(r.gap / r.contrast)
    with pytest.raises(ConfigError, match="heuristic_share"):
        bnb_config(r_max=1.0, heuristic_share=0.0)


# ----------------------------------------------------------------------------- the time limit
def _fake_clock(monkeypatch, engine_cls):
    """Run solve_bnb on a clock that advances by 1 s per child bound of ``engine_cls``;
    returns the list of the clock's readings at which bounds started."""
    from cm_bnb_ros.core.search import bnb

    now, starts = [0.0], []
    orig = engine_cls.upper

    def upper(self, node, centre, half, target=-math.inf, deadline=None):
        starts.append(now[0])
        now[0] += 1.0
        return orig(self, node, centre, half, target, deadline)

    monkeypatch.setattr(engine_cls, "upper", upper)
    monkeypatch.setattr(bnb, "_clock", lambda: now[0])
    return starts


@pytest.mark.parametrize("objective", ["discrete", "continuous"])
def test_time_limit_is_checked_before_each_child_bound(monkeypatch, objective):
    """The limit passes in the middle of the second expansion (root bound at t = 0, the
    root's 8 children at 1..8, the next box's children from 9 on): no bound starts after
    it, the search ends within one bound of it, and the children left unbounded carry their
    parent's bound, so the upper bound stays valid (against a brute-force search)."""
    from cm_bnb_ros.core.search import engine

    p = window(16, 300, (2.0, 1.0, 0.0))
    value = discrete_contrast if objective == "discrete" else continuous_contrast
    best = brute_force(p, lambda w: value(p, w), R_MAX, n_grid=11, n_refine=4, keep=4)
    cls = engine.ContinuousEngine if objective == "continuous" else engine.DiscreteEngine
    starts = _fake_clock(monkeypatch, cls)
    limit = 11.5
    r = solve_bnb(p, bnb_config(r_max=R_MAX, tol=1e-9, time_limit=limit, objective=objective,
                                local_incumbent=False))
    assert r.status is Status.TIME_LIMIT and r.iterations == 2
    assert starts == [float(k) for k in range(12)]  # nothing started after the limit
    assert r.seconds <= limit + 1.0  # one bound (1 s on this clock) past it at most
    assert 1 <= r.extra["unbounded_children"] <= 8 - 3
    assert r.extra["queue_size"] >= r.extra["unbounded_children"]
    assert r.upper_bound >= best - 1e-12 and r.upper_bound >= r.contrast


def _ball_points(rng, r_max: float, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (r_max * rng.uniform(size=(n, 1)) ** (1.0 / 3.0))


@pytest.mark.parametrize("objective", ["discrete", "continuous"])
def test_time_limit_mid_expansion_keeps_the_bound_valid_on_a_real_size_window(
        monkeypatch, objective):
    """A DAVIS240C window of 3000 events (the node's cap), stopped by a tiny limit in the
    middle of an expansion: the upper bound is above the objective at random points of the
    ball, near the true motion, and above a 40-box run's incumbent."""
    from cm_bnb_ros.core.search import engine
    from cm_bnb_ros.core.model.camera import DAVIS240C

    truth = np.array([1.0, -2.0, 1.5])
    t, x, y, _ = synthetic_events(DAVIS240C, truth, 3000, 0.01, n_segments=40,
                                  noise_fraction=0.05, seed=3)
    p = Problem.from_events(t, x, y, DAVIS240C, t_ref="middle")
    r_max = 6.0
    value = ((lambda w: discrete_contrast(p, w)) if objective == "discrete"
             else (lambda w: continuous_contrast(p, w)))
    longer = solve_bnb(p, bnb_config(r_max=r_max, tol=0.0, rel_tol=1e-3, objective=objective,
                                     max_iterations=40, multistart=False), init=truth)
    rng = np.random.default_rng(5)
    pts = np.vstack([_ball_points(rng, r_max, 150), truth + rng.normal(0, 0.05, (50, 3))])
    best_seen = max(max(value(w) for w in pts), longer.contrast)
    # real clock, a limit far below one expansion: valid, and stopped
    quick = solve_bnb(p, bnb_config(r_max=r_max, tol=0.0, rel_tol=1e-3, objective=objective,
                                    time_limit=1e-4, local_incumbent=False), init=truth)
    assert quick.status is Status.TIME_LIMIT and quick.iterations <= 1
    assert quick.upper_bound >= best_seen - 1e-12
    # a clock of bounds: the limit passes after the 3rd child of the 2nd expansion
    cls = engine.ContinuousEngine if objective == "continuous" else engine.DiscreteEngine
    starts = _fake_clock(monkeypatch, cls)
    r = solve_bnb(p, bnb_config(r_max=r_max, tol=0.0, rel_tol=1e-3, objective=objective,
                                time_limit=11.5, local_incumbent=False), init=truth)
    assert r.status is Status.TIME_LIMIT and r.iterations == 2 and len(starts) == 12
    assert r.extra["unbounded_children"] >= 1 and r.seconds <= 11.5 + 1.0
    assert r.upper_bound >= best_seen - 1e-12
    assert r.upper_bound >= r.contrast >= value(truth) - 1e-12  # init is the incumbent at least


@pytest.mark.parametrize("objective, budget", [("continuous", 40), ("continuous", 400),
                                               ("discrete", 60)])
def test_certified_radius_against_brute_force(objective, budget):
    """``extra["certified_radius"]`` at any stop: no point of the ball farther than it from
    the estimate beats the estimate by more than the tolerance (dense random samples of
    the ball, valued exactly: with the radius 0 of a certified search, every sample); 0
    exactly when certified; it never exceeds ``|omega| + r_max`` and shrinks with a larger
    budget. (Best first, the far boxes stay open until the end: the radius is ``|omega| +
    r_max`` until the search certifies, on these windows.)"""
    from cm_bnb_ros.core.result import Tolerance

    p = window(14, 150, (1.5, -1.0, 2.0), "middle")
    cfg = bnb_config(r_max=R_MAX, tol=TOL, objective=objective, max_iterations=budget)
    res = solve_bnb(p, cfg)
    rho = res.extra["certified_radius"]
    assert 0.0 <= rho <= float(np.linalg.norm(res.omega)) + R_MAX + 1e-12
    assert (rho == 0.0) == (res.status is Status.OPTIMAL)
    if objective == "continuous":
        value = lambda w: continuous_contrast(p, w, cfg.sigma, cfg.truncate)  # noqa: E731
    else:
        value = lambda w: discrete_contrast(p, w)  # noqa: E731
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(4000, 3))
    pts *= (R_MAX * rng.random(4000) ** (1 / 3) / np.linalg.norm(pts, axis=1))[:, None]
    far = pts[np.linalg.norm(pts - res.omega, axis=1) > rho]
    bar = res.contrast + Tolerance(cfg.tol, cfg.rel_tol).allowance(res.contrast)
    assert all(value(w) <= bar for w in far)
    if budget == 40:  # a bigger budget proves more: the radius never grows
        more = solve_bnb(p, bnb_config(r_max=R_MAX, tol=TOL, objective=objective,
                                       max_iterations=400))
        assert more.extra["certified_radius"] <= rho


def test_certified_radius_of_open_boxes():
    """The radius is the farthest corner of an open box from the estimate, capped by
    ``|omega| + r_max``; no open box: 0."""
    from cm_bnb_ros.core.search.bnb import certified_radius

    w = np.array([1.0, 0.0, 0.0])
    assert certified_radius(w, 4.0, []) == 0.0
    box = (1.0, np.array([1.0, 0.0, 0.0]), 0.5)  # corners at distance sqrt(3) * 0.5
    assert certified_radius(w, 4.0, [box]) == pytest.approx(math.sqrt(3) * 0.5)
    wide = (1.0, np.array([-3.0, 0.0, 0.0]), 3.0)
    assert certified_radius(w, 4.0, [box, wide]) == pytest.approx(5.0)  # capped: |w| + r_max
