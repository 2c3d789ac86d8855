"""Tests of cm_bnb_ros.core.objective.smooth: the C1 cut Gaussian, its fused value / gradient /
Hessian kernels and the trust-region Newton ascent.

References: the kernel formula written out here, a fine-grid quadrature (unit mass), the
plain-numpy image of :func:`reference_image` below (value), central finite differences
(gradient, Hessian), SciPy's BFGS on the same value and gradient (optimum) and synthetic
windows made by a known rotation (accuracy).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from cm_bnb_ros.core.objective import smooth
from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.core.model.warp import warp_points
from cm_bnb_ros.errors import InputError, SolverError
from conftest import requires_shared, shared_dir

SMALL = CameraModel(fx=60.0, fy=62.0, cx=31.5, cy=23.5, width=64, height=48)
E45 = math.exp(-4.5)


def formula(d, sigma):
    """Issue 10's kernel, written out independently of the package."""
    q = np.asarray(d, float) ** 2 / sigma ** 2
    g = (np.exp(-q / 2) - E45 * (1 + (9 - q) / 2)) / (math.pi * sigma ** 2 * (2 - 31.25 * E45))
    return np.where(np.sqrt(q) <= 3.0, g, 0.0)


def reference_image(p: Problem, omega, sigma: float = 1.0) -> np.ndarray:
    """Plain numpy H(.; omega): warp_points, then :func:`formula` at every pixel centre within
    3 sigma + 1 px of each event (a Python loop over events; slow)."""
    cam = p.camera
    xy = warp_points(p.bearings, p.t, np.asarray(omega, float), cam.fx, cam.fy, cam.cx, cam.cy)
    img = np.zeros((cam.height, cam.width))
    reach = 3.0 * sigma + 1.0
    for x, y in xy:
        if not (np.isfinite(x) and np.isfinite(y)) or abs(x) > 1e6 or abs(y) > 1e6:
            continue
        c0, c1 = max(0, int(np.floor(x - reach))), min(cam.width, int(np.ceil(x + reach)) + 1)
        r0, r1 = max(0, int(np.floor(y - reach))), min(cam.height, int(np.ceil(y + reach)) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        cols, rows = np.arange(c0, c1, dtype=float), np.arange(r0, r1, dtype=float)
        img[r0:r1, c0:c1] += formula(np.hypot(cols[None, :] - x, rows[:, None] - y), sigma)
    return img


def reference_objective(p: Problem, omega, method: str = "gd", sigma: float = 1.0) -> float:
    """Variance of :func:`reference_image` over all pixels (+ mean(exp(-H) + exp(H)) for rw)."""
    img = reference_image(p, omega, sigma)
    c = float(np.mean((img - img.mean()) ** 2))
    return c + float(np.mean(np.exp(-img) + np.exp(img))) if method == "rw" else c


def window(cam: CameraModel, omega, n: int, seed: int, duration: float = 0.01, **kw) -> Problem:
    t, x, y, _ = synthetic_events(cam, omega, n, duration, seed=seed, **kw)
    return Problem.from_events(t, x, y, cam)


@pytest.fixture(scope="module")
def small() -> Problem:
    return window(SMALL, [1.5, -2.0, 3.0], 600, seed=4, n_segments=5)


@pytest.fixture(scope="module")
def wide() -> Problem:
    """A wide-angle camera turning fast: late events leave the image or end up behind it."""
    cam = CameraModel(fx=8.0, fy=8.0, cx=15.5, cy=11.5, width=32, height=24)
    rng = np.random.default_rng(7)
    xy = rng.uniform([0, 0], [31, 23], (300, 2))
    b = cam.bearings(xy[:, 0], xy[:, 1])
    t = np.sort(rng.uniform(0.0, 0.05, 300))
    return Problem(camera=cam, bearings=b, t=t, n_total=300)


# ----------------------------------------------------------------------------- kernel
@pytest.mark.parametrize("sigma", [0.7, 1.0, 2.0])
def test_kernel_unit_mass_and_formula(sigma):
    h = 0.004 * sigma
    ax = np.arange(-3.2 * sigma, 3.2 * sigma, h) + h / 2
    mass = smooth.cut_gaussian(np.hypot(ax[None, :], ax[:, None]), sigma).sum() * h * h
    assert mass == pytest.approx(1.0, abs=2e-5)
    d = np.linspace(0, 4 * sigma, 801)
    np.testing.assert_allclose(smooth.cut_gaussian(d, sigma), formula(d, sigma), rtol=1e-13, atol=1e-18)
    assert smooth.cut_gaussian(0.0, sigma) > 0
    assert np.all(smooth.cut_gaussian(d, sigma) >= 0)


@pytest.mark.parametrize("sigma", [0.5, 1.0, 3.0])
def test_kernel_value_and_slope_vanish_at_the_cut(sigma):
    cut = 3.0 * sigma
    assert smooth.cut_gaussian(cut, sigma) == pytest.approx(0.0, abs=1e-17)
    assert np.all(smooth.cut_gaussian(cut + np.array([1e-9, 0.1, 5.0]), sigma) == 0.0)
    peak = float(smooth.cut_gaussian(0.0, sigma))
    for eps in (1e-2 * sigma, 1e-3 * sigma, 1e-4 * sigma):
        # g(3 sigma - eps) = 4.5 e^-4.5 / (1 - 5.5 e^-4.5) (eps / sigma)^2 peak + O(eps^3):
        # the one-sided slope (g(cut) - g(cut - eps)) / eps is O(eps), so g is C1 there
        below = float(smooth.cut_gaussian(cut - eps, sigma))
        assert 0 < below <= 0.06 * peak * (eps / sigma) ** 2
        assert below >= 0.04 * peak * (eps / sigma) ** 2


def test_fused_image_of_one_event_is_the_kernel():
    cam = CameraModel(fx=50.0, fy=50.0, cx=10.0, cy=8.0, width=21, height=17)
    for x, y in [(10.3, 7.6), (0.2, 16.0), (20.9, 3.0), (4.0, 5.0)]:
        b = cam.bearings(np.array([x]), np.array([y]))
        p = Problem(camera=cam, bearings=b, t=np.zeros(1), n_total=1)
        img = smooth.smooth_image(p, [0.3, -0.2, 0.1], sigma=1.3)  # t = 0: no motion
        uv = cam.project(b)[0]
        gx, gy = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        np.testing.assert_allclose(img, formula(np.hypot(gx - uv[0], gy - uv[1]), 1.3), atol=1e-15)


# ----------------------------------------------------------------------------- value
@pytest.mark.parametrize("sigma", [0.6, 1.0, 1.7])
def test_fused_value_matches_numpy_reference(small, wide, sigma):
    rng = np.random.default_rng(11)
    for p, scale in ((small, 4.0), (wide, 30.0)):
        for w in rng.normal(0.0, scale, (4, 3)):
            ref = reference_image(p, w, sigma)
            img = smooth.smooth_image(p, w, sigma)
            np.testing.assert_allclose(img, ref, rtol=0, atol=1e-12 * max(ref.max(), 1.0))
            for m in ("gd", "rw"):
                v = smooth.smooth_objective(p, w, method=m, sigma=sigma)
                assert v == pytest.approx(reference_objective(p, w, m, sigma), rel=1e-11)
                vg, _ = smooth.smooth_objective_and_grad(p, w, method=m, sigma=sigma)
                vh, _, _ = smooth.smooth_objective_grad_hess(p, w, method=m, sigma=sigma)
                assert vg == pytest.approx(v, rel=1e-13) and vh == pytest.approx(v, rel=1e-13)


def test_events_leaving_the_image_count_nowhere(wide):
    w = np.array([0.0, 40.0, 0.0])  # up to 2 rad about y within the window
    cam = wide.camera
    xy = warp_points(wide.bearings, wide.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
    assert np.isnan(xy[:, 0]).sum() > 10  # some rays point behind the camera
    img = smooth.smooth_image(wide, w)
    assert img.sum() < 0.8 * wide.n_events
    np.testing.assert_allclose(img, reference_image(wide, w), atol=1e-12)


# ----------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("method", ["gd", "rw"])
def test_gradient_matches_central_differences(small, wide, method):
    rng = np.random.default_rng(5)
    for p, scale in ((small, 3.0), (wide, 20.0)):
        h = smooth.omega_scale(p, 1.0)
        for w in rng.normal(0.0, scale, (4, 3)):
            f, g = smooth.smooth_objective_and_grad(p, w, method=method)
            eps = 1e-4 * h
            fd = np.array([(smooth.smooth_objective(p, w + eps * e, method=method)
                            - smooth.smooth_objective(p, w - eps * e, method=method))
                           / (2 * eps) for e in np.eye(3)])
            # C1 kernel: the central difference error is O(eps * jump of f'') ~ 1e-4 of f / h
            assert np.max(np.abs(g - fd)) <= 1e-6 * np.max(np.abs(g)) + 1e-5 * (abs(f) + 1e-3) / h


@pytest.mark.parametrize("method", ["gd", "rw"])
def test_newton_hessian_is_close_to_differences_of_the_gradient(small, method):
    h = smooth.omega_scale(small, 1.0)

    def grad(w):
        return smooth.smooth_objective_and_grad(small, w, method=method)[1]

    for w in ([1.5, -2.0, 3.0], [0.5, 0.0, 2.0]):
        w = np.asarray(w, float)
        _, g, hess = smooth.smooth_objective_grad_hess(small, w, method=method)
        g2 = grad(w)
        np.testing.assert_allclose(g, g2, rtol=1e-10, atol=1e-12 * np.abs(g2).max())
        eps = 1e-3 * h
        fd = np.column_stack([(grad(w + eps * e) - grad(w - eps * e)) / (2 * eps) for e in np.eye(3)])
        np.testing.assert_allclose(hess, hess.T, rtol=0, atol=1e-12 * np.abs(hess).max())
        # exact but for the warp-curvature term, of relative size ~ sigma / f
        assert np.abs(hess - fd).max() <= 0.05 * np.abs(fd).max()


# ----------------------------------------------------------------------------- optimiser
def scipy_optimum(p: Problem, start, method="gd") -> np.ndarray:
    def neg(w):
        f, g = smooth.smooth_objective_and_grad(p, w, method=method)
        return -f, -g
    res = minimize(neg, np.asarray(start, float), jac=True, method="BFGS",
                   options={"gtol": 1e-12, "maxiter": 500})
    return res.x


@pytest.mark.parametrize("omega,seed", [([1.0, -2.0, 1.5], 1), ([-2.5, 0.5, 1.0], 2), ([0.3, 1.2, -3.0], 3)])
def test_ascent_finds_scipy_optimum_near_the_truth(omega, seed):
    p = window(DAVIS240C, omega, 15000, seed=seed, n_segments=40)
    r = smooth.smooth_ascent(p, None)
    assert r["converged"], r["message"]
    assert r["evaluations"] <= 25
    ref = scipy_optimum(p, np.zeros(3))
    assert np.linalg.norm(r["omega"] - ref) < 2e-4  # rad/s
    assert r["value"] >= smooth.smooth_objective(p, ref) - 1e-12
    assert r["value"] == pytest.approx(smooth.smooth_objective(p, r["omega"]), rel=1e-14)
    # the data's own bias (pixel rounding, noise) is 3-5 deg/s here, as for solve_local
    assert np.degrees(np.linalg.norm(r["omega"] - omega)) < 6.0  # deg/s
    # warm start near the optimum: a couple of evaluations
    near = smooth.smooth_ascent(p, r["omega"] + np.array([0.02, -0.02, 0.01]))
    assert near["converged"] and near["evaluations"] <= 5
    assert np.linalg.norm(near["omega"] - r["omega"]) < 1e-5
    at = smooth.smooth_ascent(p, r["omega"])
    assert at["evaluations"] <= 2 and at["iterations"] <= 1


def test_presolve_reaches_the_same_optimum():
    p = window(DAVIS240C, [-1.0, 2.0, 0.5], 12000, seed=9, n_segments=40)
    plain = smooth.smooth_ascent(p, None, presolve_events=0)
    auto = smooth.smooth_ascent(p, None)  # a cold start: presolve on 2000 events
    assert plain["presolve_evaluations"] == 0 and plain["start_value"] is not None
    assert auto["presolve_evaluations"] > 0 and auto["start_value"] is None
    assert auto["converged"] and plain["converged"]
    assert np.linalg.norm(auto["omega"] - plain["omega"]) < 1e-5
    assert auto["evaluations"] < plain["evaluations"]
    warm = smooth.smooth_ascent(p, plain["omega"] + 0.01)  # given start: no presolve by default
    assert warm["presolve_evaluations"] == 0


def test_last_short_step_reuses_the_hessian_and_keeps_the_optimum(monkeypatch):
    """With the pipeline's xtol (1e-4 rad/s) a step within 10 sqrt(xtol h) of the latest
    Hessian is evaluated without one (it lands within ~xtol: the trial only confirms);
    the end point is the fresh-Hessian ascent's to within xtol, and the BnB's xtol 1e-6
    keeps the 0.02 h radius (h ~ 1 rad/s here)."""
    p = window(DAVIS240C, [1.0, -2.0, 1.5], 12000, seed=5, n_segments=40)
    p = Problem(camera=p.camera, bearings=p.bearings, t=p.t - 0.005, n_total=p.n_total)  # middle
    h = smooth.omega_scale(p, 1.0)
    assert 0.9 < h < 1.1
    opt = smooth.smooth_ascent(p, None, xtol=1e-8)["omega"]
    starts = [opt + 0.03 * np.array([1.0, -1.0, 1.0]), opt + np.array([0.0, 0.05, -0.04])]
    saved = 0
    for start in starts:
        fresh = smooth.smooth_ascent(p, start, xtol=1e-4, hessian_reuse=0.0)
        short = smooth.smooth_ascent(p, start, xtol=1e-4)
        assert fresh["converged"] and short["converged"]
        assert fresh["hessian_evaluations"] == fresh["evaluations"]
        assert short["evaluations"] <= fresh["evaluations"]
        saved += fresh["hessian_evaluations"] - short["hessian_evaluations"]
        assert np.linalg.norm(short["omega"] - opt) < 1e-4
        assert np.linalg.norm(fresh["omega"] - opt) < 1e-4
    assert saved >= 2  # a 0.05 rad/s step is a chord step at xtol 1e-4 (0.02 h without the rule)
    # xtol 1e-6: 10 sqrt(1e-6 h) = 0.01 < 0.02 h, the ascent is the one without the rule
    a = smooth.smooth_ascent(p, starts[1], xtol=1e-6)
    monkeypatch.setattr(smooth, "_LAST_STEP", 0.0)
    b = smooth.smooth_ascent(p, starts[1], xtol=1e-6)
    assert a["hessian_evaluations"] == b["hessian_evaluations"] and np.array_equal(a["omega"], b["omega"])
    c = smooth.smooth_ascent(p, starts[1], xtol=1e-4)
    assert c["hessian_evaluations"] > short["hessian_evaluations"]  # the rule made the difference


def test_reward_ascent_matches_scipy():
    p = window(DAVIS240C, [0.3, 1.2, -3.0], 8000, seed=3, n_segments=30)
    start = smooth.smooth_ascent(p, None)["omega"]  # the contrast's optimum
    r = smooth.smooth_ascent(p, start, method="rw")
    assert r["converged"] and r["objective"] == "reward"
    ref = scipy_optimum(p, start, "rw")
    assert np.linalg.norm(r["omega"] - ref) < 1e-4
    assert r["value"] >= smooth.smooth_objective(p, ref, method="rw") * (1 - 1e-13)


@requires_shared
def test_ascent_on_a_real_window_matches_scipy():
    d = np.loadtxt(shared_dir() / "data" / "real" / "stppp_dynamic_rotation" / "events.txt")
    p = Problem.from_events(d[:, 0], d[:, 1].astype(np.int64), d[:, 2].astype(np.int64),
                            DAVIS240C, max_events=6000, seed=0)
    r = smooth.smooth_ascent(p, None)
    assert r["converged"], r["message"]
    ref = scipy_optimum(p, np.zeros(3))
    assert np.linalg.norm(r["omega"] - ref) < 2e-4
    assert r["value"] >= smooth.smooth_objective(p, ref) - 1e-12
    warm = smooth.smooth_ascent(p, r["omega"] + np.array([-0.03, 0.03, 0.02]))
    assert warm["evaluations"] <= 5 and np.linalg.norm(warm["omega"] - r["omega"]) < 1e-5


def test_limits_and_clipping(small):
    one = smooth.smooth_ascent(small, None, max_evaluations=1)
    assert one["evaluations"] == 1 and not one["converged"] and "evaluation limit" in one["message"]
    np.testing.assert_array_equal(one["omega"], np.zeros(3))
    fast = smooth.smooth_ascent(small, None, time_limit=1e-9)
    assert fast["evaluations"] == 1 and not fast["converged"] and "time limit" in fast["message"]
    free = smooth.smooth_ascent(small, None)
    assert free["value"] > free["start_value"]
    r = smooth.smooth_ascent(small, None, r_max=1.0)
    assert r["clipped"] and np.linalg.norm(r["omega"]) == pytest.approx(1.0)
    assert r["value"] == pytest.approx(smooth.smooth_objective(small, r["omega"]), rel=1e-13)
    assert r["evaluations"] == free["evaluations"] + 1


@pytest.mark.parametrize("kwargs", [
    {"sigma": 0}, {"sigma": -1.0}, {"sigma": float("nan")}, {"sigma": "one"}, {"sigma": True},
    {"sigma": 1e3}, {"start": [1.0, 2.0]}, {"start": [0.0, np.inf, 0.0]}, {"start": "abc"},
    {"method": "cg"}, {"method": None}, {"max_evaluations": 0}, {"max_evaluations": 2.5},
    {"xtol": -1.0}, {"gtol": float("nan")}, {"time_limit": 0.0}, {"r_max": -1.0},
    {"initial_radius": 0.0}, {"hessian_reuse": -0.1}, {"presolve_events": -1},
    {"presolve_events": 1.5},
])
def test_bad_inputs_raise_input_error(small, kwargs):
    with pytest.raises(InputError):
        smooth.smooth_ascent(small, **kwargs)


def test_bad_inputs_of_the_evaluators(small):
    with pytest.raises(InputError, match="Problem"):
        smooth.smooth_objective("not a problem", np.zeros(3))
    with pytest.raises(InputError, match="omega"):
        smooth.smooth_objective_and_grad(small, [0.0, 0.0])
    with pytest.raises(InputError, match="sigma"):
        smooth.smooth_image(small, np.zeros(3), sigma=0.0)
    with pytest.raises(InputError, match="method"):
        smooth.smooth_objective_grad_hess(small, np.zeros(3), method="bnb")


def test_reward_overflow_is_a_solver_error():
    cam = CameraModel(fx=50.0, fy=50.0, cx=5.0, cy=5.0, width=11, height=11)
    b = np.tile(cam.bearings(np.array([5.0]), np.array([5.0])), (20000, 1))
    p = Problem(camera=cam, bearings=b, t=np.zeros(20000), n_total=20000)
    with pytest.raises(SolverError, match="not finite"):
        smooth.smooth_ascent(p, None, method="rw")
    assert smooth.smooth_ascent(p, None, method="gd")["converged"]


def test_warm_up_runs():
    smooth.warm_up()


def test_hessian_scratch_is_left_zero_and_reused_exactly(small, wide):
    """The Hessian kernels leave dH/domega's scratch all zero (the next splat relies on it
    instead of clearing 1 MB), so repeated and interleaved evaluations give the same bits."""
    ws = smooth._Workspace(wide, 1.0, False)
    w, w2 = np.array([0.5, 2.0, -1.0]), np.array([0.4, 2.1, -0.9])
    first = ws.full(w)
    assert not ws.gimg.any()
    ws.groups(w2, 2)
    assert not ws.gimg.any()
    ws.full(w2)
    again = ws.full(w)
    assert again[0] == first[0]
    np.testing.assert_array_equal(again[1], first[1])
    np.testing.assert_array_equal(again[2], first[2])
    fresh = smooth._Workspace(wide, 1.0, False).full(w)
    np.testing.assert_array_equal(fresh[2], first[2])


# ----------------------------------------------------------------------------- the step
def numpy_trust_step(g, hess, radius):
    """Reference of _newton._trust_step: the saddle-free step, cut to the radius, its
    model's predicted increase and whether the Hessian is negative definite."""
    lam, vec = np.linalg.eigh(0.5 * (hess + hess.T))
    mag = np.maximum(np.abs(lam), max(float(np.abs(lam).max()) * 1e-8, 1e-300))
    p = vec @ ((vec.T @ g) / mag)
    pn = float(np.linalg.norm(p))
    d = p * min(1.0, radius / pn) if pn > 0 else p
    model = (vec * mag) @ vec.T
    return pn, d, float(g @ d - 0.5 * d @ model @ d), bool(np.all(lam < 0))


@pytest.mark.parametrize("seed", range(6))
def test_trust_step_matches_numpy_reference(seed):
    from cm_bnb_ros.core.objective._newton import _trust_step

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    hess = -(a @ a.T + 0.1 * np.eye(3)) if seed % 2 == 0 else a + a.T  # concave / indefinite
    hess[0, 1] += 0.01  # not exactly symmetric: the step symmetrises it
    g = rng.normal(size=3)
    for radius in (1e-3, 0.5, 1e3):
        d = np.empty(3)
        pn, dn, pred, concave = _trust_step(g, hess, radius, d)
        pn_ref, d_ref, pred_ref, concave_ref = numpy_trust_step(g, hess, radius)
        assert pn == pytest.approx(pn_ref, rel=1e-12) and concave == concave_ref
        np.testing.assert_allclose(d, d_ref, rtol=1e-11, atol=1e-14 * np.abs(d_ref).max())
        assert dn == pytest.approx(np.linalg.norm(d_ref), rel=1e-12) and dn <= radius * (1 + 1e-12)
        assert pred == pytest.approx(pred_ref, rel=1e-10) and pred > 0
    assert concave == (seed % 2 == 0)
    zero = np.empty(3)
    assert _trust_step(np.zeros(3), hess, 1.0, zero)[:2] == (0.0, 0.0)


# ----------------------------------------------------------------------------- subsets' terms
def subset(p: Problem, k: int, groups: int) -> Problem:
    """Events k, k + groups, ... of ``p`` as a problem of their own."""
    return Problem(camera=p.camera, bearings=np.ascontiguousarray(p.bearings[k::groups]),
                   t=np.ascontiguousarray(p.t[k::groups]), n_total=p.n_total, t_offset=p.t_offset)


@pytest.mark.parametrize("groups,sigma", [(2, 1.0), (3, 1.0), (2, 1.6)])
def test_group_terms_are_each_subsets_own_evaluation(small, wide, groups, sigma):
    """smooth_group_terms gives, bit for bit, what smooth_objective_grad_hess gives on each
    interleaved subset as a problem of its own (events leaving the image included)."""
    for p, w in ((small, [1.4, -2.1, 2.9]), (wide, [0.5, 2.0, -1.0])):
        values, grads, hesses = smooth.smooth_group_terms(p, w, groups, sigma=sigma)
        assert values.shape == (groups,) and grads.shape == (groups, 3)
        assert hesses.shape == (groups, 3, 3)
        for k in range(groups):
            v, g, h = smooth.smooth_objective_grad_hess(subset(p, k, groups), w, sigma=sigma)
            assert values[k] == v
            np.testing.assert_array_equal(grads[k], g)
            np.testing.assert_array_equal(hesses[k], h)


@pytest.mark.parametrize("kwargs", [dict(), dict(r_max=1.0), dict(method="rw"),
                                    dict(presolve_events=200)])
def test_ascent_returns_the_group_terms_at_its_end_point(small, kwargs):
    """With groups, the ascent's end point and values are unchanged, and its groups' terms
    are those at the end point (from the last evaluation's warp where that was there: the
    converged step, or the clipped point)."""
    plain = smooth.smooth_ascent(small, None, **kwargs)
    r = smooth.smooth_ascent(small, None, groups=2, **kwargs)
    np.testing.assert_array_equal(r["omega"], plain["omega"])
    assert r["value"] == plain["value"] and r["evaluations"] == plain["evaluations"]
    assert plain["group_gradients"] is None and not plain["group_warp_reused"]
    ref = smooth.smooth_group_terms(small, r["omega"], 2)
    for got, want in zip((r["group_values"], r["group_gradients"], r["group_hessians"]), ref):
        np.testing.assert_array_equal(got, want)
    # the warp is reused unless the last trial was rejected
    rejected = r["message"].startswith("no ascent") and not r["clipped"]
    assert r["group_warp_reused"] == (not rejected)


def test_group_terms_bad_inputs(small):
    for bad in (1, 0, -2, 2.5, True, "2"):
        with pytest.raises(InputError, match="groups"):
            smooth.smooth_group_terms(small, np.zeros(3), bad)
    for bad in (1, -1, 2.0, True):
        with pytest.raises(InputError, match="groups"):
            smooth.smooth_ascent(small, None, groups=bad)
    with pytest.raises(InputError, match="omega"):
        smooth.smooth_group_terms(small, [0.0, np.nan, 0.0])
    with pytest.raises(InputError, match="Problem"):
        smooth.smooth_group_terms("not a problem", np.zeros(3))
    with pytest.raises(InputError, match="sigma"):
        smooth.smooth_group_terms(small, np.zeros(3), sigma=0.0)
