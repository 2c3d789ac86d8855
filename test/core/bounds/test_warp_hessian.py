"""The warp's exact second derivatives (core/bounds/_warp_hessian.py) against a numpy reference
(Richardson-extrapolated finite differences), and the third-derivative bound's claim, the
Taylor remainder one order further, at sampled omegas. Helpers shared with
test_bounds_pairs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bound_cases import make_problem, sample_box
from test_bounds_taylor import _rotated

from cm_bnb_ros.core.bounds._warp_hessian import _warp_hessian
from cm_bnb_ros.core.model.warp import warp_points


def _motion(p, c):
    """Warped positions (N, 2) and central-difference Jacobians (N, 2, 3) at ``c``."""
    cam = p.camera
    u = warp_points(p.bearings, p.t, c, cam.fx, cam.fy, cam.cx, cam.cy)
    jac = np.empty((p.n_events, 2, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-6
        jac[:, :, j] = (warp_points(p.bearings, p.t, c + e, cam.fx, cam.fy, cam.cx, cam.cy)
                        - warp_points(p.bearings, p.t, c - e, cam.fx, cam.fy, cam.cx, cam.cy)) / 2e-6
    return u, jac


def _hessians(p, c) -> np.ndarray:
    """The warp's second derivatives at ``c`` from the kernel: (N, 2, 3, 3)."""
    cam = p.camera
    out = np.empty((p.n_events, 2, 9))
    for i in range(p.n_events):
        _warp_hessian(p.bearings[i], p.t[i], c[0], c[1], c[2], cam.fx, cam.fy, out[i])
    return out.reshape(-1, 2, 3, 3)


def _hessians_fd(p, c, e=0.02) -> np.ndarray:
    """Numpy reference of :func:`_hessians`: Richardson-extrapolated central differences."""
    cam = p.camera

    def fd(step):
        h = np.empty((p.n_events, 2, 3, 3))
        for a in range(3):
            for b in range(3):
                ea, eb = np.eye(3)[a] * step, np.eye(3)[b] * step
                f = [warp_points(p.bearings, p.t, c + sa * ea + sb * eb, cam.fx, cam.fy, cam.cx, cam.cy)
                     for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
                h[:, :, a, b] = (f[0] - f[1] - f[2] + f[3]) / (4 * step * step)
        return h
    return (4 * fd(e / 2) - fd(e)) / 3


def _third_order(p, c, h) -> np.ndarray:
    """Numpy reference of the proof's c_i (P2'), pixels per (rad/s)^3."""
    f = max(p.camera.fx, p.camera.fy)
    theta = np.array([math.atan2(math.hypot(v[0], v[1]), v[2]) for v in _rotated(p, c)])
    rho = np.tan(theta + math.sqrt(3) * h * np.abs(p.t))
    one = 1 + rho ** 2
    s2 = math.sqrt(2)
    return f * np.abs(p.t) ** 3 * one * (1 + 3 * s2 * (rho + np.sqrt(one)) + 6 * s2 * one)


@pytest.mark.parametrize("seed", range(3))
def test_warp_hessian_matches_finite_differences(seed):
    rng = np.random.default_rng(40 + seed)
    # omega = 0 (the series at s = 0), moderate, and large enough that |omega t| > 1 (closed forms)
    w = [np.zeros(3), rng.uniform(-15, 15, 3), rng.uniform(-60, 60, 3) + 50][seed]
    p = make_problem(seed, 80, rng.uniform(-5, 5, 3), t_ref="middle" if seed == 1 else "start")
    if seed == 2:
        p = type(p)(camera=p.camera, bearings=p.bearings, t=p.t * 5, n_total=p.n_total, t_offset=p.t_offset)
        assert np.max(np.linalg.norm(w) * np.abs(p.t)) > 1.5
    got, want = _hessians(p, w), _hessians_fd(p, w)
    scale = np.abs(want).max(axis=(1, 2, 3), keepdims=True) + 1e-9
    assert np.all(np.abs(got - want) <= 1e-4 * scale + 1e-9)
    assert np.all(got == np.swapaxes(got, 2, 3))


@pytest.mark.parametrize("seed", range(4))
def test_third_order_remainder_holds_at_sampled_omegas(seed):
    """P2': |u(c + d) - u(c) - G d - d^T H d / 2| <= c_i |d|^3 / 6, event by event."""
    rng = np.random.default_rng(50 + seed)
    p = make_problem(seed, 80, rng.uniform(-5, 5, 3), t_ref="middle" if seed % 2 else "start")
    c, h = rng.uniform(-8, 8, 3), [0.1, 0.5, 1.0, 3.0][seed]
    u, jac = _motion(p, c)
    hess = _hessians(p, c)
    ci = _third_order(p, c, h)
    cam = p.camera
    for w in sample_box(rng, c, h, 20):
        d = w - c
        uw = warp_points(p.bearings, p.t, w, cam.fx, cam.fy, cam.cx, cam.cy)
        rem = uw - u - jac @ d - 0.5 * np.einsum("nrab,a,b->nr", hess, d, d)
        assert np.all(np.linalg.norm(rem, axis=1) <= ci * np.linalg.norm(d) ** 3 / 6 + 1e-7)
