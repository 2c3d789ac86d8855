"""Tests of cm_bnb_ros.core.local: the continuous contrast / reward (C1 cut Gaussian) with
its analytic gradient, and the CMGD / CMRW local solvers (the smooth Newton ascent).

References used here: the numpy-path image of cm_bnb_ros.core.model.images (value), central and
one-sided finite differences (gradient), a plain-numpy reward, and synthetic windows made
by a known rotation (solver).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cm_bnb_ros.core.model import images, warp

from cm_bnb_ros.core import local
from cm_bnb_ros.core.local import LocalConfig
from bound_cases import LOCAL_SETTINGS, local_config, local_settings
from cm_bnb_ros.core.result import SolveResult, Status
from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import ConfigError, InputError
from conftest import requires_shared

CAM = CameraModel(fx=60.0, fy=62.0, cx=31.5, cy=23.5, width=64, height=48)


def random_problem(n: int = 300, seed: int = 0, cam: CameraModel = CAM, t_max: float = 0.01) -> Problem:
    """Events on a few lines and blobs of ``cam``'s image, random times in [0, t_max]."""
    rng = np.random.default_rng(seed)
    w, h = cam.width - 1, cam.height - 1
    k = rng.integers(0, 5, n)
    s = rng.uniform(0.0, 1.0, n)
    segs = np.array([((0.1, 0.2), (0.8, 0.3)), ((0.2, 0.9), (0.5, 0.1)), ((0.6, 0.8), (0.95, 0.5))])
    xy = np.empty((n, 2))
    for i in range(n):
        if k[i] < 3:
            a, b = segs[k[i]]
            xy[i] = (a + s[i] * (b - a)) * (w, h)
        else:
            xy[i] = np.array([(0.3, 0.6), (0.75, 0.15)][k[i] - 3]) * (w, h) + rng.normal(0, 1.0, 2)
    xy = np.clip(xy, 0, (w, h))
    b = cam.bearings(xy[:, 0], xy[:, 1])
    t = np.sort(rng.uniform(0.0, t_max, n))
    return Problem(camera=cam, bearings=b, t=t, n_total=n)


def rotated_problem(w_true, n: int = 4000, seed: int = 1, quantise: bool = False) -> Problem:
    """A static pattern of line segments seen by a camera turning at ``w_true`` (rad/s):
    the events' bearings are ``exp(-[w t]x) b0``, so the warp with ``w_true`` aligns them."""
    cam = CameraModel(fx=100.0, fy=100.0, cx=63.5, cy=47.5, width=128, height=96)
    rng = np.random.default_rng(seed)
    segs = np.array([((0.1, 0.1), (0.9, 0.25)), ((0.15, 0.9), (0.45, 0.08)), ((0.6, 0.9), (0.95, 0.45)),
                     ((0.05, 0.4), (0.4, 0.92)), ((0.55, 0.15), (0.92, 0.85))]) * (127, 95)
    k = rng.integers(0, len(segs), n)
    s = rng.uniform(0.0, 1.0, n)[:, None]
    p0 = segs[k, 0] + s * (segs[k, 1] - segs[k, 0])
    t = np.sort(rng.uniform(0.0, 0.01, n))
    b = warp.rotate_bearings(cam.bearings(p0[:, 0], p0[:, 1]), t, -np.asarray(w_true, float))
    uv = cam.project(b)
    if quantise:
        uv = np.round(uv)
    keep = (uv[:, 0] >= 0) & (uv[:, 0] <= 127) & (uv[:, 1] >= 0) & (uv[:, 1] <= 95)
    return Problem(camera=cam, bearings=cam.bearings(uv[keep, 0], uv[keep, 1]),
                   t=np.ascontiguousarray(t[keep]), n_total=int(keep.sum()))


def numpy_reward(problem: Problem, omega, sigma=1.0, truncate=3.0) -> float:
    h = images.continuous_image(problem, omega, sigma, truncate)
    return float(np.mean((h - h.mean()) ** 2) + np.mean(np.exp(-h) + np.exp(h)))


OMEGAS = [np.zeros(3), np.array([3.0, -2.0, 5.0]), np.array([-20.0, 12.0, -30.0]),
          np.array([0.4, 60.0, -7.0])]


@pytest.fixture(scope="module")
def prob() -> Problem:
    p = random_problem()
    local.continuous_contrast_and_grad(p, np.zeros(3))  # compile once
    return p


# ----------------------------------------------------------------------------- values
@pytest.mark.parametrize("sigma,truncate", [(1.0, 3.0), (1.5, 3.0), (0.7, 3.0)])
def test_value_matches_numpy_image(prob, sigma, truncate):
    for w in OMEGAS:
        v, g = local.continuous_contrast_and_grad(prob, w, sigma, truncate)
        ref = images.continuous_contrast(prob, w, sigma, truncate)
        assert v == pytest.approx(ref, rel=1e-11, abs=1e-15)
        assert g.shape == (3,) and g.dtype == np.float64 and np.all(np.isfinite(g))


def test_value_at_pixel_centres_and_far_warps():
    # integer pixels, no distortion: at omega = 0 every support boundary passes through
    # pixel centres (d = 3 exactly), the worst case for the <= test of the support
    rng = np.random.default_rng(3)
    x = rng.integers(0, CAM.width, 200)
    y = rng.integers(0, CAM.height, 200)
    p = Problem.from_events(rng.uniform(0, 0.01, 200), x, y, CAM)
    for w in [np.zeros(3), np.array([0.0, 0.0, 1e-9]), np.array([300.0, -250.0, 0.0])]:
        v, _ = local.continuous_contrast_and_grad(p, w)
        assert v == pytest.approx(images.continuous_contrast(p, w), rel=1e-11, abs=1e-15)
    # everything warped off the image (and partly behind the camera): empty image
    v, g = local.continuous_contrast_and_grad(p, [0.0, 2000.0, 0.0])
    assert v == pytest.approx(images.continuous_contrast(p, [0.0, 2000.0, 0.0]), abs=1e-15)
    r, gr = local.reward_and_grad(p, [0.0, 2000.0, 0.0])
    assert r == pytest.approx(numpy_reward(p, [0.0, 2000.0, 0.0]), rel=1e-12)


def test_reward_value_matches_numpy_reference(prob):
    for w in OMEGAS:
        for sigma, truncate in [(1.0, 3.0), (1.3, 3.0)]:
            r, _ = local.reward_and_grad(prob, w, sigma, truncate)
            assert r == pytest.approx(numpy_reward(prob, w, sigma, truncate), rel=1e-12)
    # the reward adds (1/P) sum (e^-H + e^H) >= 2 to the contrast
    c, _ = local.continuous_contrast_and_grad(prob, OMEGAS[1])
    r, _ = local.reward_and_grad(prob, OMEGAS[1])
    assert r >= c + 2.0


# ----------------------------------------------------------------------------- gradients
def _central_fd(f, w, h):
    return np.array([(f(w + h * e) - f(w - h * e)) / (2 * h) for e in np.eye(3)])


@pytest.mark.parametrize("sigma", [1.0, 1.6])
def test_contrast_gradient_matches_central_differences(prob, sigma):
    # the C1 cut Gaussian has no support jump: central differences agree everywhere
    rng = np.random.default_rng(7)
    f = lambda w: local.continuous_contrast_and_grad(prob, w, sigma, 3.0)[0]  # noqa: E731
    for w in [np.zeros(3)] + list(rng.normal(0.0, 15.0, (4, 3))):
        _, g = local.continuous_contrast_and_grad(prob, w, sigma, 3.0)
        fd = _central_fd(f, w, 1e-5)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_reward_gradient_matches_differences_of_numpy_reference(prob):
    rng = np.random.default_rng(8)
    f = lambda w: numpy_reward(prob, w, 1.0, 3.0)  # noqa: E731
    for w in list(rng.normal(0.0, 15.0, (3, 3))):
        _, g = local.reward_and_grad(prob, w, 1.0, 3.0)
        fd = _central_fd(f, w, 1e-4)  # values ~2: a larger step beats the rounding
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-5 * np.abs(fd).max())


@pytest.mark.parametrize("fn", [local.continuous_contrast_and_grad, local.reward_and_grad])
def test_gradient_with_default_truncation(prob, fn):
    """With the default cut (3 sigma), one-sided differences agree with the gradient (the
    C1 kernel has no jump where a pixel centre crosses the support circle)."""
    rng = np.random.default_rng(9)
    h = 1e-7
    for w in list(rng.normal(0.0, 10.0, (4, 3))):
        v0, g = fn(prob, w)
        tol = 1e-4 * np.linalg.norm(g) + 1e-9
        for k, e in enumerate(np.eye(3)):
            fwd = (fn(prob, w + h * e)[0] - v0) / h
            bwd = (v0 - fn(prob, w - h * e)[0]) / h
            assert min(abs(fwd - g[k]), abs(bwd - g[k])) <= tol, (w, k, g, fwd, bwd)


def test_gradient_of_the_rotation_is_exact_for_large_angles():
    # |omega t| up to ~1 rad: the right Jacobian must not be approximated by I
    p = random_problem(n=200, seed=4, t_max=0.05)
    w = np.array([8.0, -12.0, 15.0])
    f = lambda w: local.continuous_contrast_and_grad(p, w, 1.0, 3.0)[0]  # noqa: E731
    _, g = local.continuous_contrast_and_grad(p, w, 1.0, 3.0)
    fd = _central_fd(f, w, 1e-6)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_constant_objective_when_all_events_at_time_zero():
    p0 = random_problem(n=50, seed=5)
    p = Problem(camera=p0.camera, bearings=p0.bearings, t=np.zeros(50), n_total=50)
    for fn in (local.continuous_contrast_and_grad, local.reward_and_grad):
        v, g = fn(p, [10.0, -3.0, 2.0])
        assert np.all(g == 0.0)
        assert v == pytest.approx(fn(p, np.zeros(3))[0], rel=1e-14)
    r = local.solve_local(p, **LOCAL_SETTINGS, start=[1.0, 2.0, 3.0])
    assert r.status == Status.CONVERGED
    np.testing.assert_array_equal(r.omega, [1.0, 2.0, 3.0])


# ----------------------------------------------------------------------------- solver
@pytest.mark.parametrize("method", ["gd", "rw"])
@pytest.mark.parametrize("start", [None, [4.0, -6.0, 9.0]])
def test_solve_local_increases_objective(prob, method, start):
    r = local.solve_local(prob, **local_settings(method=method), start=start)
    fn = local.continuous_contrast_and_grad if method == "gd" else local.reward_and_grad
    w0 = np.zeros(3) if start is None else np.asarray(start, float)
    f0 = fn(prob, w0)[0]
    assert isinstance(r, SolveResult)
    assert r.method == method and r.objective == "continuous"
    assert r.status in (Status.CONVERGED, Status.NOT_CONVERGED)
    assert r.extra["start"] == [float(v) for v in w0]
    assert r.extra["start_objective_value"] == pytest.approx(f0, rel=1e-14)
    assert r.extra["objective_value"] == pytest.approx(fn(prob, r.omega)[0], rel=1e-12)
    assert r.extra["objective_value"] > f0
    assert r.extra["objective_name"] == ("contrast" if method == "gd" else "reward")
    assert r.contrast == pytest.approx(images.continuous_contrast(prob, r.omega), rel=1e-10)
    assert r.extra["contrast_discrete"] == pytest.approx(images.discrete_contrast(prob, r.omega),
                                                         rel=1e-14)
    assert math.isnan(r.upper_bound) and math.isnan(r.gap)
    assert r.n_events == prob.n_events and r.n_total == prob.n_total
    assert r.bound_evaluations >= 2 and r.iterations >= 1 and r.seconds > 0
    assert r.to_dict()["omega"] == [float(v) for v in r.omega]


@pytest.mark.parametrize("quantise", [False, True])
def test_gd_started_near_truth_converges_to_it(quantise):
    w_true = np.array([10.0, -15.0, 20.0])
    p = rotated_problem(w_true, quantise=quantise)
    assert images.continuous_contrast(p, w_true) > 2 * images.continuous_contrast(p, np.zeros(3))
    r = local.solve_local(p, local_config(method="gd"), start=w_true + [0.8, -0.8, 0.8])
    assert r.status == Status.CONVERGED
    assert np.linalg.norm(r.omega - w_true) < 0.2, r.omega


def test_gd_from_zero_on_pixel_centred_events_leaves_the_start():
    # omega = 0 on integer pixels without distortion: every support boundary passes through
    # pixel centres; the smooth objective has no spike there and the ascent leaves it
    w_true = np.array([-8.0, 12.0, -25.0])
    p = rotated_problem(w_true, n=2000, seed=2, quantise=True)
    r = local.solve_local(p, local_config(method="gd"))
    assert np.linalg.norm(r.omega - w_true) < 0.5, r.omega


def test_r_max_clips_the_result(prob):
    free = local.solve_local(prob, local_config(), start=[4.0, -6.0, 9.0])
    r_max = 0.5 * float(np.linalg.norm(free.omega))
    r = local.solve_local(prob, local_config(r_max=r_max), start=[4.0, -6.0, 9.0])
    assert r.extra["clipped"] is True
    assert np.linalg.norm(r.omega) == pytest.approx(r_max, rel=1e-12)
    np.testing.assert_allclose(r.omega / r_max, free.omega / np.linalg.norm(free.omega), rtol=1e-12)
    assert r.contrast == pytest.approx(images.continuous_contrast(prob, r.omega), rel=1e-10)
    assert r.extra["objective_value"] == pytest.approx(
        local.continuous_contrast_and_grad(prob, r.omega)[0], rel=1e-12)
    big = local.solve_local(prob, local_config(r_max=1e6), start=[4.0, -6.0, 9.0])
    assert big.extra["clipped"] is False
    np.testing.assert_array_equal(big.omega, free.omega)


def test_max_iterations_is_respected(prob):
    r = local.solve_local(prob, local_config(max_iterations=1), start=[30.0, 20.0, -10.0])
    assert r.iterations <= 1


# ----------------------------------------------------------------------------- validation
KERNEL = "sigma and truncate must be positive and finite"


@pytest.mark.parametrize("kwargs,error,match", [
    ({"method": "bnb"}, ConfigError, "method must be one of"),
    ({"method": None}, ConfigError, "method must be one of"),
    ({"start": [0.0, np.nan, 0.0]}, InputError, "start must be 3 finite numbers"),
    ({"start": [0.0, 1.0]}, InputError, "start must be 3 finite numbers"),
    ({"sigma": 0.0}, ConfigError, KERNEL),
    ({"sigma": -1.0}, ConfigError, KERNEL),
    ({"sigma": float("inf")}, ConfigError, KERNEL),
    ({"truncate": 0.0}, ConfigError, KERNEL),
    ({"truncate": 2.5}, ConfigError, "truncate must be 3"),
    ({"max_iterations": 0}, ConfigError, "max_iterations must be an integer >= 1"),
    ({"max_iterations": 2.5}, ConfigError, "max_iterations must be an integer >= 1"),
    ({"gtol": -1.0}, ConfigError, "gtol must be a finite number >= 0"),
    ({"r_max": 0.0}, ConfigError, "r_max must be a positive finite rate"),
    ({"r_max": float("nan")}, ConfigError, "r_max must be a positive finite rate"),
])
def test_solve_local_rejects_bad_input(prob, kwargs, error, match):
    """Bad settings are ConfigErrors (LocalConfig's), a bad start an InputError."""
    with pytest.raises(error, match=match):
        local.solve_local(prob, **local_settings(**kwargs))


def test_objective_functions_reject_bad_input(prob):
    for fn in (local.continuous_contrast_and_grad, local.reward_and_grad):
        with pytest.raises(InputError, match="omega must be 3 finite numbers"):
            fn(prob, [1.0, np.inf, 0.0])
        with pytest.raises(InputError, match="omega must be 3 finite numbers"):
            fn(prob, np.zeros(4))
        with pytest.raises(InputError, match=KERNEL):
            fn(prob, np.zeros(3), sigma=0.0)
        with pytest.raises(InputError, match=KERNEL):
            fn(prob, np.zeros(3), truncate=-3.0)
        with pytest.raises(InputError, match="problem must be"):
            fn("not a problem", np.zeros(3))


# ----------------------------------------------------------------------------- real data
@requires_shared
def test_real_window_with_distortion(shared):
    d = np.loadtxt(shared / "data" / "real" / "stppp_dynamic_rotation" / "events.txt", max_rows=30000)
    p = Problem.from_events(d[:, 0], d[:, 1].astype(int), d[:, 2].astype(int), DAVIS240C,
                            max_events=4000)
    w = np.array([0.1, -1.9, -0.77])
    v, g = local.continuous_contrast_and_grad(p, w)
    assert v == pytest.approx(images.continuous_contrast(p, w), rel=1e-11)
    f = lambda w: local.continuous_contrast_and_grad(p, w, 1.0, 3.0)[0]  # noqa: E731
    _, g8 = local.continuous_contrast_and_grad(p, w, 1.0, 3.0)
    np.testing.assert_allclose(g8, _central_fd(f, w, 1e-5), rtol=1e-5, atol=1e-6 * np.abs(g8).max())
    r = local.solve_local(p, local_config(method="gd"))
    assert r.extra["objective_value"] > r.extra["start_objective_value"]
    assert r.contrast > images.continuous_contrast(p, np.zeros(3))
    assert r.extra["contrast_discrete"] > images.discrete_contrast(p, np.zeros(3))


def test_time_limit_stops_early_with_best_point():
    """A tiny time limit stops the ascent after the first evaluations; the result is the
    best point evaluated (never worse than the start) and is reported not converged."""
    from cm_bnb_ros.core.model.camera import CameraModel
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.core.model.synthetic import synthetic_events
    from cm_bnb_ros.core.local import continuous_contrast_and_grad, solve_local

    cam = CameraModel(80.0, 80.0, 40.0, 30.0, 80, 60)
    t, x, y, _ = synthetic_events(cam, [2.0, -1.0, 1.0], 800, 0.02, seed=4)
    p = Problem.from_events(t, x, y, cam)
    full = solve_local(p, local_config(method="gd"))
    quick = solve_local(p, local_config(method="gd", time_limit=1e-9))
    assert quick.status == "not_converged" and "time" in quick.extra["message"]
    assert quick.bound_evaluations < full.bound_evaluations
    v0, _ = continuous_contrast_and_grad(p, [0.0, 0.0, 0.0])
    assert quick.extra["objective_value"] >= v0 - 1e-12
    with pytest.raises(ConfigError, match="time_limit must be > 0"):
        local_config(method="gd", time_limit=0.0)


# ----------------------------------------------------------------------------- LocalConfig
@pytest.mark.parametrize("kwargs,key,match", [
    ({"method": "bnb"}, "method", "method must be one of gd, rw"),
    ({"method": 3}, "method", "method must be one of"),
    ({"sigma": "x"}, None, "sigma and truncate must be numbers"),
    ({"sigma": 0.0}, None, KERNEL),
    ({"sigma": 50.5}, None, "sigma must be at most 50 pixels"),
    ({"truncate": float("nan")}, None, KERNEL),
    ({"max_iterations": 0}, "max_iterations", "max_iterations must be an integer >= 1; got 0"),
    ({"max_iterations": True}, "max_iterations", "max_iterations must be an integer >= 1"),
    ({"max_iterations": "many"}, "max_iterations", "max_iterations must be an integer >= 1"),
    ({"gtol": "x"}, "gtol", "gtol must be a finite number >= 0; got 'x'"),
    ({"gtol": float("inf")}, "gtol", "gtol must be a finite number >= 0"),
    ({"r_max": "x"}, "r_max", "r_max must be a positive finite rate"),
    ({"r_max": -1.0}, "r_max", "r_max must be a positive finite rate .rad/s.; got -1.0"),
    ({"time_limit": 0.0}, "time_limit", "time_limit must be > 0 seconds"),
    ({"time_limit": float("nan")}, "time_limit", "time_limit must be > 0 seconds"),
    ({"xtol": -1.0}, "xtol", "xtol must be a finite number >= 0"),
])
def test_local_config_checks(kwargs, key, match):
    """Each bad setting is a ConfigError keyed by its field (the kernel's names both)."""
    with pytest.raises(ConfigError, match=match) as exc:
        local_config(**kwargs)
    assert exc.value.key == key


def test_local_config_normalises_numbers():
    cfg = LocalConfig(method="rw", sigma=2, truncate=3, r_max=4, time_limit=5, max_iterations=7.0,
                      gtol=0, xtol=np.float32(1e-3))
    assert (cfg.sigma, cfg.truncate, cfg.r_max, cfg.time_limit, cfg.gtol) == (2.0, 3.0, 4.0, 5.0, 0.0)
    assert all(type(v) is float for v in (cfg.sigma, cfg.truncate, cfg.r_max, cfg.time_limit,
                                          cfg.gtol))
    assert cfg.max_iterations == 7 and type(cfg.max_iterations) is int
    assert type(cfg.xtol) is float
    d = LocalConfig(method="gd", r_max=None, max_iterations=60, time_limit=math.inf, xtol=1e-6)
    assert (d.method, d.sigma, d.truncate, d.r_max, d.max_iterations, d.gtol, d.xtol) == (
        "gd", 1.0, 3.0, None, 60, 0.0, 1e-6)
    assert math.isinf(d.time_limit)


def test_local_config_requires_the_front_end_settings():
    """The LocalConfig holds no front-end defaults: method, r_max, max_iterations, time_limit
    and xtol are required keywords; the kernel and gtol keep theirs."""
    assert set(LOCAL_SETTINGS) == {"method", "r_max", "max_iterations", "time_limit", "xtol"}
    for name in LOCAL_SETTINGS:
        with pytest.raises(TypeError, match=name):
            LocalConfig(**{k: v for k, v in LOCAL_SETTINGS.items() if k != name})
    with pytest.raises(TypeError):
        LocalConfig("gd", None, 60, math.inf, 1e-6)  # keywords only


def test_coarse_xtol_stops_within_it_of_the_fine_optimum():
    """A tolerance xtol of 1e-4 rad/s (the pipeline's) ends within about xtol of the optimum
    that a much finer tolerance reaches, on fewer (or as many) evaluations."""
    w_true = np.array([10.0, -15.0, 20.0])
    p = rotated_problem(w_true)
    for start in (w_true + [0.8, -0.8, 0.8], w_true + [0.05, 0.02, -0.03]):
        coarse = local.solve_local(p, **local_settings(xtol=1e-4), start=start)
        fine = local.solve_local(p, **local_settings(xtol=1e-9), start=start)
        assert coarse.status == Status.CONVERGED and fine.status == Status.CONVERGED
        assert np.linalg.norm(coarse.omega - fine.omega) < 2e-4  # rad/s
        assert coarse.bound_evaluations <= fine.bound_evaluations
        assert coarse.extra["objective_value"] <= fine.extra["objective_value"] * (1 + 1e-12)


def test_solve_local_config_and_keywords_agree(prob):
    """A LocalConfig and the same settings by keyword give the same numbers."""
    start = [4.0, -6.0, 9.0]
    a = local.solve_local(prob, local_config(method="rw", r_max=3.0, max_iterations=20), start=start)
    b = local.solve_local(prob, **local_settings(method="rw", r_max=3.0, max_iterations=20),
                          start=start)
    np.testing.assert_array_equal(a.omega, b.omega)
    assert (a.contrast, a.iterations, a.bound_evaluations, a.status) == (
        b.contrast, b.iterations, b.bound_evaluations, b.status)
    assert a.extra == b.extra


def test_solve_local_rejects_a_non_config():
    p = random_problem(n=30, seed=6)
    with pytest.raises(TypeError, match="config must be a LocalConfig"):
        local.solve_local(p, "gd")
    with pytest.raises(TypeError, match="not both"):
        local.solve_local(p, local_config(), method="rw")


@pytest.mark.parametrize("method", ["gd", "rw"])
def test_covariance_groups_come_back_exact_and_change_nothing(prob, method):
    """covariance_groups=K adds the K subsets' contrast gradients and Hessians at omega
    (nested lists of floats, equal to smooth_group_terms there); the solve is unchanged."""
    from cm_bnb_ros.core.objective.smooth import smooth_group_terms

    start = np.array([0.3, -0.2, 0.4])
    plain = local.solve_local(prob, **local_settings(method=method), start=start)
    r = local.solve_local(prob, **local_settings(method=method), start=start, covariance_groups=3)
    np.testing.assert_array_equal(r.omega, plain.omega)
    assert r.contrast == plain.contrast and "group_hessians" not in plain.extra
    _v, grads, hesses = smooth_group_terms(prob, r.omega, 3)
    assert np.array(r.extra["group_gradients"]).shape == (3, 3)
    np.testing.assert_array_equal(np.array(r.extra["group_gradients"]), grads)
    np.testing.assert_array_equal(np.array(r.extra["group_hessians"]), hesses)
    assert isinstance(r.extra["group_hessians"][0][0][0], float)  # JSON-ready
    assert isinstance(r.extra["group_warp_reused"], bool)
    with pytest.raises(InputError, match="groups"):
        local.solve_local(prob, **local_settings(method=method), covariance_groups=1)


def test_jackknife_covariance_checks_its_terms():
    from cm_bnb_ros.core.local import jackknife_covariance

    grads = np.array([[1.0, -2.0, 0.5], [-0.5, 1.0, 2.0]])
    hesses = -np.array([np.diag([3.0, 2.0, 1.0]), np.diag([2.5, 2.0, 1.5])])
    cov = jackknife_covariance(grads, hesses)
    assert cov.shape == (3, 3) and np.linalg.eigvalsh(cov).min() > 0
    assert jackknife_covariance(grads, -hesses) is None  # a minimum: none
    for g, h in ((grads[:1], hesses[:1]), (grads[:, :2], hesses), (grads, hesses[:, :2])):
        with pytest.raises(InputError, match=r"\(K, 3\).*K >= 2"):
            jackknife_covariance(g, h)
