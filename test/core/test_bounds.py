"""Property tests of every bound (hypothesis): valid over the box, tight at a point, and a
child box never bounded above its parent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds import (ContinuousBounder, DiscreteBounder, IncrementalDiscreteBounder,
                                    riqp_from_densities)
from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.core.images import continuous_contrast, discrete_contrast
from cm_bnb_ros.core.problem import Problem
from cm_bnb_ros.core.synthetic import synthetic_events

CAM = CameraModel(40.0, 42.0, 15.3, 11.7, 32, 24, dist=(-0.2, 0.05, 0.001, -0.001, 0.0))
SETTINGS = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def make_problem(seed: int, n: int, w, t_ref: str = "start") -> Problem:
    t, x, y, _ = synthetic_events(CAM, w, n, 0.01, n_segments=3, noise_fraction=0.2, seed=seed)
    return Problem.from_events(t, x, y, CAM, t_ref=t_ref)


windows = st.builds(
    make_problem,
    seed=st.integers(0, 10_000),
    n=st.integers(5, 250),
    w=st.tuples(*[st.floats(-15, 15)] * 3),
    t_ref=st.sampled_from(["start", "middle"]),
)
centres = st.tuples(*[st.floats(-20, 20)] * 3).map(np.array)
halves = st.floats(1e-4, 8.0)


def sample_box(rng, c, h, k=40):
    pts = c + rng.uniform(-h, h, (k, 3))
    corners = c + h * (np.array([[(q >> 0) & 1, (q >> 1) & 1, (q >> 2) & 1] for q in range(8)]) * 2 - 1)
    return np.vstack([pts, corners, c[None]])


@pytest.mark.parametrize("sos", ["sure_maybe", "disc_max", "riqp", "min"])
@SETTINGS
@given(p=windows, c=centres, h=halves, seed=st.integers(0, 1000))
def test_discrete_bound_valid(sos, p, c, h, seed):
    b = DiscreteBounder(p, sos=sos)
    ub = b.upper(c, h)
    rng = np.random.default_rng(seed)
    best = max(discrete_contrast(p, w) for w in sample_box(rng, c, h))
    assert ub >= best - 1e-12


@pytest.mark.parametrize("sos", ["sure_maybe", "disc_max", "riqp", "min"])
@SETTINGS
@given(p=windows, c=centres)
def test_discrete_bound_tight_at_point(sos, p, c):
    b = DiscreteBounder(p, sos=sos)
    assert b.upper(c, 0.0) == pytest.approx(discrete_contrast(p, c), abs=1e-12)


@pytest.mark.parametrize("sos", ["sure_maybe", "disc_max"])
@SETTINGS
@given(p=windows, c=centres, h=halves, k=st.integers(0, 7))
def test_discrete_child_not_above_parent(sos, p, c, h, k):
    b = DiscreteBounder(p, sos=sos, block=1)
    off = np.array([(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1]) * 2.0 - 1.0
    assert b.upper(c + off * h / 2, h / 2) <= b.upper(c, h) + 1e-12


@SETTINGS
@given(p=windows, c=centres, h=halves)
def test_sure_maybe_never_above_disc_max(p, c, h):
    a = DiscreteBounder(p, sos="sure_maybe", block=1).parts(c, h)
    b = DiscreteBounder(p, sos="disc_max", block=1).parts(c, h)
    assert a.sos <= b.sos


@SETTINGS
@given(p=windows, c=centres, h=halves, seed=st.integers(0, 1000))
def test_incremental_bound_valid_and_matches_plain(p, c, h, seed):
    """The incremental bounder (inherited classification) bounds every sampled point of a
    child box, is exact at the centre, and is never looser than the plain bound there."""
    inc = IncrementalDiscreteBounder(p)
    root = inc.root_record()
    node = inc.expand(root, c, h)
    rng = np.random.default_rng(seed)
    for k in range(8):
        off = np.array([(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1]) * 2.0 - 1.0
        cc = c + off * h / 2
        ub = inc.child_upper(node, cc, h / 2)
        best = max(discrete_contrast(p, w) for w in sample_box(rng, cc, h / 2, 15))
        assert ub >= best - 1e-12
    assert inc.centre_contrast(node, c) == pytest.approx(discrete_contrast(p, c), abs=1e-12)
    assert inc.child_upper(node, c, 0.0) == pytest.approx(discrete_contrast(p, c), abs=1e-12)


@SETTINGS
@given(p=windows, c=centres, h=st.floats(1e-4, 3.0), seed=st.integers(0, 1000))
def test_continuous_bound_valid_tight_monotone(p, c, h, seed):
    b = ContinuousBounder(p, sigma=1.0)
    ub = b.upper(c, h)
    rng = np.random.default_rng(seed)
    best = max(continuous_contrast(p, w) for w in sample_box(rng, c, h, 15))
    assert ub >= best - 1e-9
    assert b.upper(c, 0.0) == pytest.approx(continuous_contrast(p, c), rel=1e-6, abs=1e-12)
    b1 = ContinuousBounder(p, sigma=1.0, block=1)
    assert b1.upper(c + h / 2, h / 2) <= b1.upper(c, h) + 1e-9


def test_riqp_greedy_matches_definition():
    # densities 5, 3, 3, 1 with N = 9: take 5 + 3 (< 9), remainder 1 -> 25 + 9 + 1
    assert riqp_from_densities(np.array([3, 1, 5, 3]), 9) == 35
    # a single column holding every disc gives N^2
    assert riqp_from_densities(np.array([7]), 7) == 49
    assert riqp_from_densities(np.array([], np.int64), 0) == 0


def test_unbounded_cone_gives_trivial_bound():
    p = make_problem(1, 50, (0, 0, 0))
    b = DiscreteBounder(p)
    parts = b.parts(np.zeros(3), 200.0)  # 200 rad/s * 10 ms: cones reach behind the camera
    assert parts.block == 0
    assert parts.upper == pytest.approx(50 * 50 / CAM.n_pixels)


def test_bounder_rejects_bad_arguments():
    p = make_problem(1, 20, (0, 0, 0))
    with pytest.raises(ValueError):
        DiscreteBounder(p, sos="nope")
    with pytest.raises(ValueError):
        DiscreteBounder(p, block=0)
    b = DiscreteBounder(p)
    with pytest.raises(ValueError):
        b.upper([0, 0], 1.0)
    with pytest.raises(ValueError):
        b.upper([0, 0, 0], -1.0)
