"""Tests of cm_bnb_ros.core.bounds.taylor, the second-order bound of the continuous contrast:
the bound is valid over the box and exact at a point (hypothesis); each claim of its proof
is checked on its own (the warp's derivative bounds, the kernel's envelopes, the per-pixel
remainder); the kernel's fields against a plain numpy reference; the trivial bound; the
argument checks; and in the branch-and-bound it certifies small windows that the per-event
bounds alone do not."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bound_cases import CAM, SETTINGS, bnb_config, centres, make_problem, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.search.bnb import solve_bnb
from cm_bnb_ros.core.bounds.taylor import TaylorBounder, derivative_envelopes
from cm_bnb_ros.core.model.images import continuous_contrast, continuous_image, cut_gaussian
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.core.model.warp import warp_points
from cm_bnb_ros.errors import ConfigError, InputError


@SETTINGS
@given(p=windows, c=centres, h=st.floats(1e-4, 3.0), seed=st.integers(0, 1000))
def test_taylor_bound_valid_and_exact_at_a_point(p, c, h, seed):
    b = TaylorBounder(p)
    ub = b.upper(c, h)
    rng = np.random.default_rng(seed)
    pts = sample_box(rng, c, h, 25)
    faces = c + h * np.clip(rng.uniform(-1.5, 1.5, (12, 3)), -1, 1)  # points on faces/edges
    best = max(continuous_contrast(p, w) for w in np.vstack([pts, faces]))
    assert ub >= best - 1e-12
    assert b.upper(c, 0.0) == pytest.approx(continuous_contrast(p, c), rel=1e-9, abs=1e-13)


def _warp(p: Problem, w) -> np.ndarray:
    cam = p.camera
    return warp_points(p.bearings, p.t, np.asarray(w, np.float64), cam.fx, cam.fy, cam.cx, cam.cy)


def _derivative_bounds(p: Problem, c, h):
    """Numpy reference of the proof's a_i, b_i, r_i (pixels per rad/s, per (rad/s)^2, px)."""
    cam = p.camera
    f = max(cam.fx, cam.fy)
    theta = np.array([math.atan2(math.hypot(v[0], v[1]), v[2]) for v in _rotated(p, c)])
    rmax = np.tan(theta + math.sqrt(3) * h * np.abs(p.t))
    one = 1 + rmax ** 2
    a = np.abs(p.t) * f * one
    b = p.t ** 2 * f * one * (1 + math.sqrt(2) * (rmax + np.sqrt(one)))
    return a, b, math.sqrt(3) * h * a


def _rotated(p: Problem, c) -> np.ndarray:
    from cm_bnb_ros.core.model.warp import rotate_bearings
    return rotate_bearings(p.bearings, p.t, np.asarray(c, np.float64))


@pytest.mark.parametrize("seed", range(5))
def test_warp_derivative_bounds_hold(seed):
    rng = np.random.default_rng(seed)
    p = make_problem(seed, 60, rng.uniform(-10, 10, 3), t_ref="middle" if seed % 2 else "start")
    c, h = rng.uniform(-8, 8, 3), 0.5
    a, b, r = _derivative_bounds(p, c, h)
    u_c = _warp(p, c)
    eps = 1e-4
    for _ in range(20):
        w = c + rng.uniform(-h, h, 3)
        e = rng.normal(size=3)
        e /= np.linalg.norm(e)
        up, u0, um = _warp(p, w + eps * e), _warp(p, w), _warp(p, w - eps * e)
        d1 = np.linalg.norm((up - um) / (2 * eps), axis=1)
        d2 = np.linalg.norm((up - 2 * u0 + um) / eps ** 2, axis=1)
        assert np.all(d1 <= a * (1 + 1e-6) + 1e-9)
        assert np.all(d2 <= b * (1 + 1e-3) + 1e-4)  # finite differences of order eps^2
        assert np.all(np.linalg.norm(u0 - u_c, axis=1) <= r + 1e-9)


def test_derivative_envelopes_bound_the_derivatives_and_do_not_increase():
    phi1, phi2, step = derivative_envelopes(1.3)
    assert np.all(np.diff(phi1) <= 0) and np.all(np.diff(phi2) <= 0)
    eps = 1e-5
    d = np.random.default_rng(0).uniform(0, 3 * 1.3 - 2 * eps, 20_000)
    g = lambda x: cut_gaussian(x, sigma=1.3)  # noqa: E731
    g1 = np.abs(g(d + eps) - g(d - eps)) / (2 * eps)
    g2 = np.abs(g(d + eps) - 2 * g(d) + g(d - eps)) / eps ** 2
    k = np.minimum((d / step).astype(int), len(phi1) - 1)
    assert np.all(g1 <= phi1[k] * (1 + 1e-6))
    assert np.all(g2 <= phi2[k] * (1 + 1e-3) + 1e-6)
    assert np.all(g1 / np.maximum(d, 1e-3) <= phi2[k] * (1 + 1e-6) + 1e-6)
    assert phi1[-1] < 0.01 * phi1[0] + 1e-3  # the envelope decays (it is not a constant)
    with pytest.raises(InputError, match="sigma and truncate"):
        derivative_envelopes(-1.0)


def _fields_reference(p: Problem, c, h):
    """A_j, G_j (central differences) and sum_i K_ij, by plain numpy loops."""
    cam = p.camera
    A = continuous_image(p, c)
    eps = 1e-6
    G = np.stack([(continuous_image(p, c + eps * e) - continuous_image(p, c - eps * e)) / (2 * eps)
                  for e in np.eye(3)], -1)
    phi1, phi2, step = derivative_envelopes(1.0)
    a, b, r = _derivative_bounds(p, c, h)
    u = _warp(p, c)
    R = np.zeros((cam.height, cam.width))
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    for i in range(p.n_events):
        dmin = np.maximum(np.hypot(xx - u[i, 0], yy - u[i, 1]) - r[i], 0.0)
        k = np.minimum((dmin / step).astype(int), len(phi1) - 1)
        R += np.where(dmin < 3.0, phi2[k] * a[i] ** 2 + phi1[k] * b[i], 0.0)
    return A, G, R


@pytest.mark.parametrize("seed", range(4))
def test_fields_match_the_numpy_reference_and_the_remainder_holds_per_pixel(seed):
    rng = np.random.default_rng(10 + seed)
    p = make_problem(seed, 80, rng.uniform(-6, 6, 3))
    c, h = rng.uniform(-6, 6, 3), [0.05, 0.3, 1.0, 2.0][seed]
    A, G, R = TaylorBounder(p).fields(c, h)
    A_ref, G_ref, R_ref = _fields_reference(p, c, h)
    assert np.allclose(A, A_ref, atol=1e-12)
    assert np.allclose(G, G_ref, rtol=1e-5, atol=1e-7)
    assert np.allclose(R, R_ref, rtol=1e-9, atol=1e-12)
    # the proof's per-pixel claim: |H_j(c + d) - A_j - G_j . d| <= 1.5 h^2 sum_i K_ij
    for w in sample_box(rng, c, h, 20):
        d = w - c
        err = np.abs(continuous_image(p, w) - A - G @ d)
        assert np.all(err <= 1.5 * h * h * R * (1 + 1e-9) + 1e-12)


def test_small_boxes_much_tighter_than_the_per_event_bound():
    from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
    p = make_problem(5, 250, (1.0, -2.0, 0.5), t_ref="middle")
    c = np.array([1.0, -2.0, 0.5])
    cc = continuous_contrast(p, c)
    for h in (0.01, 0.05):
        taylor = TaylorBounder(p).upper(c, h) - cc
        per_event = ContinuousBounder(p).upper(c, h) - cc
        assert 0 <= taylor < 0.1 * per_event


def test_cone_reaching_ninety_degrees_gives_inf_and_bad_boxes_are_refused():
    p = make_problem(1, 50, (0, 0, 0))
    assert TaylorBounder(p).upper(np.zeros(3), 500.0) == math.inf
    with pytest.raises(InputError, match="box centre"):
        TaylorBounder(p).upper([0, 0, math.nan], 1.0)
    with pytest.raises(InputError, match="sigma and truncate"):
        TaylorBounder(p, sigma=0.0)
    with pytest.raises(ConfigError, match="taylor_radius"):
        bnb_config(r_max=1.0, taylor_radius=-1.0)


@pytest.mark.parametrize("n,r_max", [(100, 3.0), (200, 3.0)])
def test_bnb_certifies_small_windows_only_with_the_taylor_bound(n, r_max):
    t, x, y, _ = synthetic_events(CAM, (1.0, -2.0, 0.5), n, 0.01, n_segments=3, noise_fraction=0.1,
                                  seed=3)
    p = Problem.from_events(t, x, y, CAM, t_ref="middle")
    cfg = dict(r_max=r_max, tol=0.0, rel_tol=0.01, objective="continuous", max_iterations=3000)
    with_taylor = solve_bnb(p, bnb_config(**cfg))
    without = solve_bnb(p, bnb_config(taylor_radius=0.0, **cfg))
    assert with_taylor.status == "optimal" and without.status == "iteration_limit"
    assert with_taylor.upper_bound - with_taylor.contrast <= 0.01 * with_taylor.contrast
    # the certificate holds against an independent dense search of the ball
    rng = np.random.default_rng(0)
    pts = rng.uniform(-r_max, r_max, (3000, 3))
    pts = pts[np.linalg.norm(pts, axis=1) <= r_max]
    assert max(continuous_contrast(p, w) for w in pts) <= with_taylor.upper_bound
    assert np.linalg.norm(with_taylor.omega) <= r_max + 1e-12


@SETTINGS
@given(p=windows, c=centres, h=st.floats(1e-3, 3.0))
def test_floor_is_below_the_bound_and_settles_only_what_it_shows(p, c, h):
    """The floor (no pixel loop) never exceeds the bound; ``settles(b)`` is True only when
    the bound is at least ``b`` (so the engine's minimum is ``b`` without the bound)."""
    tb = TaylorBounder(p)
    ub = tb.upper(c, h)
    floor = tb.floor(c, h)
    assert floor <= ub or (math.isinf(floor) and math.isinf(ub))
    for bound in (0.0, 0.5 * abs(floor), abs(floor), 2.0 * abs(floor) + 1e-9, ub):
        if tb.settles(c, h, bound):
            assert ub >= bound


def test_floor_pieces_and_where_it_settles():
    """Each layer of the floor: the lattice counts are lower counts of the pixels within a
    radius (brute force), and on a real-size window the floor settles the wide boxes where
    the second-order bound is far above the mass-coupled one, not the small ones."""
    from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
    from cm_bnb_ros.core.bounds.taylor import _lattice_count
    from cm_bnb_ros.core.model.camera import DAVIS240C

    rng = np.random.default_rng(0)
    for x, y, rr in zip(rng.uniform(-3, 35, 200), rng.uniform(-3, 27, 200), rng.uniform(0, 6, 200)):
        px, py = np.meshgrid(np.arange(32), np.arange(24))
        inside = int(np.sum(np.hypot(px - x, py - y) <= rr))
        assert _lattice_count(x, y, rr, 0, 31, 0, 23) == inside  # none within 1e-9 of the circle
        tile = (px >= 8) & (px <= 15) & (py >= 4) & (py <= 11)
        assert _lattice_count(x, y, rr, 8, 15, 4, 11) == int(np.sum(tile & (np.hypot(px - x, py - y) <= rr)))
    # pixels exactly on the circle may be left out (a lower count), never one outside it
    assert _lattice_count(5.0, 5.0, 2.0, 0, 31, 0, 23) in (9, 13)
    assert _lattice_count(5.0, 5.0, -1.0, 0, 31, 0, 23) == 0
    assert _lattice_count(-9.0, 5.0, 3.0, 0, 31, 0, 23) == 0
    t, x, y, _ = synthetic_events(DAVIS240C, (1.0, -2.0, 1.5), 3000, 0.01, n_segments=40,
                                  noise_fraction=0.05, seed=3)
    p = Problem.from_events(t, x, y, DAVIS240C, t_ref="middle")
    tb, mass = TaylorBounder(p), ContinuousBounder(p)
    typical = 200 * float(np.median(np.abs(p.t))) * math.sqrt(3)  # px per rad/s of half-width
    c = np.array([1.0, -2.0, 1.5])
    wide, small = 2.0 / typical, 0.05 / typical  # displacements of 2 and 0.05 sigma
    assert tb.settles(c, wide, mass.upper(c, wide)) and tb.upper(c, wide) > mass.upper(c, wide)
    assert not tb.settles(c, small, mass.upper(c, small))
    assert not tb.settles(c, 0.0, 0.0) and not tb.settles(c, wide, math.inf)
    with pytest.raises(InputError, match="box half-width"):
        tb.settles(c, -1.0, 0.0)
