"""Tests of cm_bnb_ros.core.bounds.geometry: the discs hold every warped position over a box and
are as small as the cone allows (numpy reference), the behind-the-camera flag, the box
checks and the automatic pixel-block rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.bounds.geometry import _auto_block, compute_discs
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.core.model.warp import warp_points
from cm_bnb_ros.errors import InputError


def skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


@pytest.fixture(scope="module")
def small_problem():
    cam = CameraModel(60.0, 62.0, 31.5, 23.2, 64, 48)
    t, x, y, _ = synthetic_events(cam, [0.5, -1.0, 2.0], 400, 0.01, seed=3)
    return Problem.from_events(t, x, y, cam)


def test_discs_contain_sampled_warps(small_problem):
    """Every warped position for omega in the box lies inside the event's disc, and the
    disc is as small as the cone allows (its radius is reached by some cone ray)."""
    p = small_problem
    cam = p.camera
    rng = np.random.default_rng(5)
    for _ in range(10):
        c = rng.uniform(-20, 20, 3)
        h = rng.uniform(0.01, 5.0)
        d = compute_discs(p, c, h)
        assert d.bounded
        for w in c + rng.uniform(-h, h, (30, 3)):
            xy = warp_points(p.bearings, p.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
            dist = np.hypot(xy[:, 0] - d.x, xy[:, 1] - d.y)
            assert np.all(dist <= d.r)
        # numpy reference of the disc: project the cone's generators
        i = int(np.argmax(p.t))
        v = expm(skew(c * p.t[i])) @ p.bearings[i]
        v /= np.linalg.norm(v)
        alpha = math.sqrt(3) * h * p.t[i]
        a = np.cross(v, [0.3, 0.5, 0.7])
        a /= np.linalg.norm(a)
        b = np.cross(v, a)
        ph = np.linspace(0, 2 * np.pi, 2001)
        g = np.cos(alpha) * v[None] + np.sin(alpha) * (np.cos(ph)[:, None] * a + np.sin(ph)[:, None] * b)
        qx = g[:, 0] / g[:, 2]
        qy = g[:, 1] / g[:, 2]
        cxn = (d.x[i] - cam.cx) / cam.fx
        cyn = (d.y[i] - cam.cy) / cam.fy
        reach = np.hypot(qx - cxn, qy - cyn).max() * max(cam.fx, cam.fy)
        assert reach == pytest.approx(d.r[i], rel=1e-6)


def test_point_box_discs_are_the_warped_points(small_problem):
    p = small_problem
    cam = p.camera
    w = np.array([1.0, -2.0, 0.5])
    d = compute_discs(p, w, 0.0)
    xy = warp_points(p.bearings, p.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
    assert d.bounded
    np.testing.assert_allclose(d.x, xy[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(d.y, xy[:, 1], rtol=0, atol=1e-9)
    assert np.all(d.r <= 2e-9)


def test_cone_behind_the_camera_is_flagged(small_problem):
    # 200 rad/s over 10 ms turns by ~3.5 rad: the cones reach behind the camera
    assert not compute_discs(small_problem, np.zeros(3), 200.0).bounded


@pytest.mark.parametrize("centre,half,match", [
    ([0.0, 0.0], 1.0, "box centre"), ([0.0, math.inf, 0.0], 1.0, "box centre"),
    ([0.0, 0.0, 0.0], -1.0, "half-width"), ([0.0, 0.0, 0.0], math.nan, "half-width"),
])
def test_bad_box_rejected(small_problem, centre, half, match):
    with pytest.raises(InputError, match=match):
        compute_discs(small_problem, centre, half)


@pytest.mark.parametrize("radius,expected", [
    (0.0, 1), (1.0, 1), (1.5, 1), (1.6, 1), (2.0, 2), (3.9, 2), (4.0, 4), (31.9, 16),
    (32.0, 32), (math.nan, 1),
])
def test_auto_block_rule(radius, expected):
    """Single pixels up to auto_radius, else the largest power of two <= the radius."""
    assert _auto_block(radius, 1.5) == expected


def test_auto_block_threshold():
    assert _auto_block(2.5, 3.0) == 1
    assert _auto_block(3.5, 3.0) == 2


def test_cone_table_discs_are_the_discs_to_the_bit():
    """The discs from a half-width's cone table (one tan per event for all the boxes of
    that size) are those of _discs_kernel / _discs_partial_kernel exactly, crossing cones
    included; the plain variant stops at the first crossing cone as _discs_kernel does."""
    import math

    from cm_bnb_ros.core.bounds.geometry import (_SQRT3, _cone_table, _discs_kernel,
                                                 _discs_partial_kernel, _discs_table_kernel)

    cam = CameraModel(60.0, 62.0, 31.5, 23.2, 64, 48)
    t, x, y, _ = synthetic_events(cam, [0.5, -1.0, 2.0], 300, 0.25, seed=4)
    p = Problem.from_events(t, x, y, cam, t_ref="middle")
    n = p.n_events
    rng = np.random.default_rng(7)
    crossed = 0
    for h in (0.0, 0.01, 0.7, 3.0, 9.0):
        alpha, ta = np.empty(n), np.empty(n)
        _cone_table(p.t, _SQRT3 * h, alpha, ta)
        assert np.array_equal(alpha, _SQRT3 * h * np.abs(p.t))
        assert np.allclose(ta[alpha < 1.5], np.tan(alpha[alpha < 1.5]), rtol=1e-14, atol=0)  # numpy's tan
        for c in rng.uniform(-12, 12, (4, 3)):
            want = [np.empty(n) for _ in range(3)]
            got = [np.full(n, 7.0) for _ in range(3)]
            n_bad = _discs_partial_kernel(p.bearings, p.t, c[0], c[1], c[2], _SQRT3 * h, cam.fx, cam.fy,
                                          cam.cx, cam.cy, *want)
            assert _discs_table_kernel(p.bearings, p.t, alpha, ta, c[0], c[1], c[2], cam.fx, cam.fy,
                                       cam.cx, cam.cy, *got, True) == n_bad
            for a, b in zip(want, got):
                assert np.array_equal(a, b)
            plain = [np.empty(n) for _ in range(3)]
            ok = _discs_kernel(p.bearings, p.t, c[0], c[1], c[2], _SQRT3 * h, cam.fx, cam.fy, cam.cx,
                               cam.cy, *plain)
            first = _discs_table_kernel(p.bearings, p.t, alpha, ta, c[0], c[1], c[2], cam.fx, cam.fy,
                                        cam.cx, cam.cy, *got, False)
            assert (first == 0) == ok and first <= 1
            crossed += n_bad > 0
            if ok:
                assert all(np.array_equal(a, b) for a, b in zip(plain, got))
    assert crossed > 0 and math.isfinite(float(np.sum(got[2])))
