"""Property tests (hypothesis) of the discrete bounds of cm_bnb_ros.core.bounds.discrete:
every SoS bound is valid over the box and exact at a point, a child box is never bounded
above its parent, sure/maybe is never above disc-max; the R-IQP greedy value, the trivial
bound and the argument checks."""

from __future__ import annotations

import numpy as np
import pytest
from bound_cases import CAM, OFFSETS, SETTINGS, centres, halves, make_problem, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds.discrete import SOS_BOUNDS, DiscreteBounder, riqp_from_densities
from cm_bnb_ros.core.model.images import discrete_contrast
from cm_bnb_ros.errors import InputError


@pytest.mark.parametrize("sos", SOS_BOUNDS)
@SETTINGS
@given(p=windows, c=centres, h=halves, seed=st.integers(0, 1000))
def test_discrete_bound_valid(sos, p, c, h, seed):
    b = DiscreteBounder(p, sos=sos)
    ub = b.upper(c, h)
    rng = np.random.default_rng(seed)
    best = max(discrete_contrast(p, w) for w in sample_box(rng, c, h))
    assert ub >= best - 1e-12


@pytest.mark.parametrize("sos", SOS_BOUNDS)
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
    assert b.upper(c + OFFSETS[k] * h / 2, h / 2) <= b.upper(c, h) + 1e-12


@SETTINGS
@given(p=windows, c=centres, h=halves)
def test_sure_maybe_never_above_disc_max(p, c, h):
    a = DiscreteBounder(p, sos="sure_maybe", block=1).parts(c, h)
    b = DiscreteBounder(p, sos="disc_max", block=1).parts(c, h)
    assert a.sos <= b.sos


def test_default_is_sure_maybe():
    """The default SoS bound (the first of SOS_BOUNDS) is sure/maybe: same value."""
    p = make_problem(3, 120, (1.0, -2.0, 0.5))
    assert SOS_BOUNDS[0] == "sure_maybe" and DiscreteBounder(p).sos == "sure_maybe"
    c = np.array([0.5, -1.0, 0.2])
    assert DiscreteBounder(p).parts(c, 0.3) == DiscreteBounder(p, sos="sure_maybe").parts(c, 0.3)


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
    with pytest.raises(InputError, match="unknown SoS bound"):
        DiscreteBounder(p, sos="nope")
    with pytest.raises(InputError, match="block must be"):
        DiscreteBounder(p, block=0)
    b = DiscreteBounder(p)
    with pytest.raises(InputError, match="box centre"):
        b.upper([0, 0], 1.0)
    with pytest.raises(InputError, match="half-width"):
        b.upper([0, 0, 0], -1.0)
