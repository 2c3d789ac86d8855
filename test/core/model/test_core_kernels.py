"""Kernels against plain numpy references: camera, warp, event images, contrast; the
Problem checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel
from cm_bnb_ros.core.model.images import (binned_sums_of_squares, continuous_contrast,
                                          continuous_image, discrete_contrast, discrete_image,
                                          image_contrast)
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.core.model.warp import rotate_bearings, rotation_matrix, warp_points
from cm_bnb_ros.errors import InputError


def skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def expm_series(a):
    """Reference exp of a skew matrix by its power series (float64)."""
    m = skew(a)
    out = np.eye(3)
    term = np.eye(3)
    for k in range(1, 40):
        term = term @ m / k
        out = out + term
    return out


@pytest.fixture(scope="module")
def small_problem():
    cam = CameraModel(60.0, 62.0, 31.5, 23.2, 64, 48)
    t, x, y, _ = synthetic_events(cam, [0.5, -1.0, 2.0], 400, 0.01, seed=3)
    return Problem.from_events(t, x, y, cam)


def test_rotation_matches_series():
    rng = np.random.default_rng(0)
    for a in list(rng.normal(size=(20, 3))) + [np.array([1e-7, -2e-7, 3e-8]), np.zeros(3)]:
        np.testing.assert_allclose(rotation_matrix(a), expm_series(a), atol=1e-13)
    for bad in ([1.0, 2.0], [0.0, np.inf, 0.0], np.zeros((3, 1))):
        with pytest.raises(InputError, match="phi must be 3 finite numbers"):
            rotation_matrix(bad)


def test_warp_matches_numpy_reference(small_problem):
    p = small_problem
    cam = p.camera
    w = np.array([0.7, -2.0, 1.3])
    got = warp_points(p.bearings, p.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
    ref = np.empty_like(got)
    for i in range(p.n_events):
        v = expm_series(w * p.t[i]) @ p.bearings[i]
        ref[i] = [cam.fx * v[0] / v[2] + cam.cx, cam.fy * v[1] / v[2] + cam.cy]
    np.testing.assert_allclose(got, ref, atol=1e-9)
    np.testing.assert_allclose(rotate_bearings(p.bearings, np.zeros(p.n_events), w), p.bearings)


def test_sign_convention_positive_y_rotation_moves_scene_left():
    """A camera turning at +w about its optical y axis pans right: a static scene point
    drifts toward -x on the image; the warp brings the late event back toward +x."""
    cam = CameraModel(200.0, 200.0, 120.0, 90.0, 240, 180)
    w = np.array([0.0, 2.0, 0.0])
    t, x, y, _ = synthetic_events(cam, w, 2000, 0.01, n_segments=1, noise_fraction=0.0, seed=1)
    # the pattern's image drifts with time: events late in the window sit further left
    early = x[t < 0.002].mean()
    late = x[t > 0.008].mean()
    assert late < early - 1.0
    # direct check on one bearing: b(t) = exp(-[w t]x) b(0) moves toward -x
    b0 = np.array([[0.0, 0.0, 1.0]])
    bt = rotate_bearings(b0, np.array([0.01]), -w)
    assert bt[0, 0] < 0
    # and the warp with +w maps it back to the principal point
    back = warp_points(bt, np.array([0.01]), w, cam.fx, cam.fy, cam.cx, cam.cy)
    np.testing.assert_allclose(back[0], [cam.cx, cam.cy], atol=1e-9)


def test_undistortion_round_trip():
    xs = np.array([0.0, 239.0, 0.0, 239.0, 120.3, 17.0])
    ys = np.array([0.0, 0.0, 179.0, 179.0, 90.7, 150.0])
    xn, yn = DAVIS240C.undistort_normalised(xs, ys)
    xd, yd = DAVIS240C.distort_pixels(xn * DAVIS240C.fx + DAVIS240C.cx, yn * DAVIS240C.fy + DAVIS240C.cy)
    np.testing.assert_allclose(xd, xs, atol=1e-8)
    np.testing.assert_allclose(yd, ys, atol=1e-8)
    b = DAVIS240C.bearings(xs, ys)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0)
    tab = DAVIS240C.bearing_table
    np.testing.assert_allclose(tab[150, 17], b[5])


@pytest.mark.parametrize("kwargs", [dict(fx=0), dict(fy=-1), dict(width=0), dict(height=2.5),
                                    dict(cx=math.nan), dict(dist=(1, 2))])
def test_camera_rejects_bad_parameters(kwargs):
    base = dict(fx=100.0, fy=100.0, cx=10.0, cy=10.0, width=20, height=20)
    base.update(kwargs)
    with pytest.raises(InputError):
        CameraModel(**base)


def test_discrete_image_and_contrast_match_numpy(small_problem):
    p = small_problem
    cam = p.camera
    for w in ([0, 0, 0], [0.5, -1.0, 2.0], [5.0, 3.0, -40.0]):
        xy = warp_points(p.bearings, p.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
        ref = np.zeros((cam.height, cam.width), np.int64)
        for x, y in xy:
            i, j = math.floor(x + 0.5), math.floor(y + 0.5)
            if 0 <= i < cam.width and 0 <= j < cam.height:
                ref[j, i] += 1
        img = discrete_image(p, w)
        np.testing.assert_array_equal(img, ref)
        assert discrete_contrast(p, w) == pytest.approx(np.var(ref.astype(float)), rel=1e-12, abs=1e-15)
        assert image_contrast(img) == pytest.approx(np.var(ref.astype(float)))


@pytest.mark.parametrize("cell", [1, 3, 4, 7])
def test_binned_sums_of_squares_match_numpy(small_problem, cell):
    p = small_problem
    cam = p.camera
    omegas = np.array([[0, 0, 0], [0.5, -1.0, 2.0], [5.0, 3.0, -40.0], [-9.0, 2.0, 1.0]])
    s, n_in = binned_sums_of_squares(p, omegas, cell)
    assert s.shape == n_in.shape == (4,)
    for m, w in enumerate(omegas):
        img = discrete_image(p, w)  # its own numpy reference is the test above
        hc, wc = -(-cam.height // cell), -(-cam.width // cell)
        pad = np.zeros((hc * cell, wc * cell), np.int64)
        pad[:cam.height, :cam.width] = img
        bins = pad.reshape(hc, cell, wc, cell).sum(axis=(1, 3))
        assert s[m] == float((bins ** 2).sum())
        assert n_in[m] == float(img.sum())
    with pytest.raises(InputError, match="cell"):
        binned_sums_of_squares(p, omegas, 0)
    with pytest.raises(InputError, match="omegas"):
        binned_sums_of_squares(p, [[0.0, np.nan, 0.0]], 2)
    with pytest.raises(InputError, match="omegas"):
        binned_sums_of_squares(p, [0.0, 0.0, 0.0], 2)


def test_pixel_half_open_convention():
    """Pixel i covers [i - 0.5, i + 0.5): x = 0.5 belongs to pixel 1, x = -0.5 to pixel 0,
    and x = W - 0.5 is outside."""
    cam = CameraModel(8.0, 8.0, 0.0, 0.0, 4, 3)
    # unnormalised rays: exact projections 0.5, -0.5, (0, 2.5), 3.5
    b = np.array([[0.0625, 0.0, 1.0], [-0.0625, 0.0, 1.0], [0.0, 0.3125, 1.0], [0.4375, 0.0, 1.0]])
    p = Problem(cam, b, np.zeros(4), 4)
    img = discrete_image(p, [0, 0, 0])
    assert img[0, 1] == 1 and img[0, 0] == 1 and img[0, 3] == 0
    assert img[2, 0] == 0  # y = 2.5 is outside a 3-row image
    assert img.sum() == 2


def test_continuous_image_matches_numpy(small_problem):
    p = small_problem
    cam = p.camera
    w = np.array([0.5, -1.0, 2.0])
    xy = warp_points(p.bearings, p.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
    sigma, trunc = 1.3, 3.0
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    ref = np.zeros((cam.height, cam.width))
    for x, y in xy:
        d2 = (xx - x) ** 2 + (yy - y) ** 2
        # issue 10's C1 cut Gaussian (for the cut at 3 sigma), written out independently
        q = d2 / sigma ** 2
        g = ((np.exp(-q / 2) - np.exp(-4.5) * (1 + (9 - q) / 2))
             / (np.pi * sigma ** 2 * (2 - 31.25 * np.exp(-4.5))))
        ref += np.where(d2 <= (trunc * sigma) ** 2, g, 0)
    np.testing.assert_allclose(continuous_image(p, w, sigma, trunc), ref, atol=1e-12)
    assert continuous_contrast(p, w, sigma, trunc) == pytest.approx(ref.var(), rel=1e-10)


def test_cut_gaussian_is_c1_with_unit_mass():
    from cm_bnb_ros.core.model.images import cut_gaussian

    r = np.linspace(0.0, 3.0, 600_001)
    for sigma in (1.0, 0.7):
        g = cut_gaussian(r * sigma, sigma)
        mass = np.trapezoid(g * 2 * np.pi * r * sigma, r * sigma)
        assert mass == pytest.approx(1.0, abs=1e-9)
        assert np.all(np.diff(g) <= 0) and np.all(g >= 0)
    h = 1e-6
    assert cut_gaussian(3.0) == 0.0 and cut_gaussian(3.5) == 0.0
    assert abs(cut_gaussian(3.0 - h) - cut_gaussian(3.0)) / h < 1e-7  # zero slope at the cut
    # the old truncated Gaussian jumped by exp(-9/2)/(2 pi) there
    assert cut_gaussian(3.0 - h) < 1e-10


def test_problem_validation():
    cam = CameraModel(60.0, 60.0, 30.0, 20.0, 64, 48)
    with pytest.raises(InputError, match="no events"):
        Problem.from_events([], [], [], cam)
    with pytest.raises(InputError, match="outside"):
        Problem.from_events([0.0, 0.001], [3, 64], [3, 3], cam)
    with pytest.raises(InputError, match="non-finite"):
        Problem.from_events([0.0, math.nan], [3, 4], [3, 3], cam)
    with pytest.raises(InputError, match="equal lengths"):
        Problem.from_events([0.0], [3, 4], [3, 3], cam)
    p = Problem.from_events(np.linspace(1.0, 1.01, 100), np.full(100, 5), np.full(100, 6), cam,
                            max_events=10, seed=1)
    assert p.n_events == 10 and p.n_total == 100 and p.t.min() >= 0
    assert np.all(np.diff(p.t) >= 0)


@pytest.mark.parametrize("sigma, truncate, match", [
    ("wide", 3.0, "sigma and truncate must be numbers .*got sigma='wide', truncate=3.0"),
    (1.0, None, "sigma and truncate must be numbers .*truncate=None"),
    (0.0, 3.0, "sigma and truncate must be positive and finite"),
    (1.0, math.inf, "sigma and truncate must be positive and finite"),
])
def test_kernel_settings_are_checked_with_input_errors(sigma, truncate, match):
    from cm_bnb_ros.core.model.images import check_kernel

    with pytest.raises(InputError, match=match):
        check_kernel(sigma, truncate)
    p = Problem.from_events(np.array([0.0]), np.array([3]), np.array([4]),
                            CameraModel(10.0, 10.0, 4.5, 4.5, 10, 10))
    with pytest.raises(InputError, match=match):
        continuous_image(p, np.zeros(3), sigma, truncate)
