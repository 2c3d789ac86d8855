"""Property tests (hypothesis) of the discrete bounds of cm_bnb_ros.core.bounds.discrete:
the sure/maybe bound is valid over the box and exact at a point, a child box is never
bounded above its parent; the trivial bound and the argument checks; and the bounds with an
inherited sure/maybe classification (IncrementalDiscreteBounder) stay valid in the
sub-boxes and exact at points."""

from __future__ import annotations

import numpy as np
import pytest
from bound_cases import CAM, OFFSETS, SETTINGS, centres, halves, make_problem, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds.discrete import DiscreteBounder, IncrementalDiscreteBounder
from cm_bnb_ros.core.model.images import discrete_contrast
from cm_bnb_ros.errors import InputError


@SETTINGS
@given(p=windows, c=centres, h=halves, seed=st.integers(0, 1000))
def test_discrete_bound_valid(p, c, h, seed):
    b = DiscreteBounder(p)
    ub = b.upper(c, h)
    rng = np.random.default_rng(seed)
    best = max(discrete_contrast(p, w) for w in sample_box(rng, c, h))
    assert ub >= best - 1e-12


@SETTINGS
@given(p=windows, c=centres)
def test_discrete_bound_tight_at_point(p, c):
    b = DiscreteBounder(p)
    assert b.upper(c, 0.0) == pytest.approx(discrete_contrast(p, c), abs=1e-12)


@SETTINGS
@given(p=windows, c=centres, h=halves, k=st.integers(0, 7))
def test_discrete_child_not_above_parent(p, c, h, k):
    b = DiscreteBounder(p, block=1)
    assert b.upper(c + OFFSETS[k] * h / 2, h / 2) <= b.upper(c, h) + 1e-12


def test_unbounded_cone_gives_trivial_bound():
    p = make_problem(1, 50, (0, 0, 0))
    b = DiscreteBounder(p)
    parts = b.parts(np.zeros(3), 200.0)  # 200 rad/s * 10 ms: cones reach behind the camera
    assert parts.block == 0
    assert parts.upper == pytest.approx(50 * 50 / CAM.n_pixels)


def test_bounder_rejects_bad_arguments():
    p = make_problem(1, 20, (0, 0, 0))
    with pytest.raises(InputError, match="block must be"):
        DiscreteBounder(p, block=0)
    b = DiscreteBounder(p)
    with pytest.raises(InputError, match="box centre"):
        b.upper([0, 0], 1.0)
    with pytest.raises(InputError, match="half-width"):
        b.upper([0, 0, 0], -1.0)


# ------------------------------------------------------------ inherited classification
@SETTINGS
@given(p=windows, c=centres, h=halves, seed=st.integers(0, 1000))
def test_incremental_bound_valid_and_exact_at_points(p, c, h, seed):
    """The incremental bounder (inherited classification) bounds every sampled point of
    each child box; at a point (the box centre) its contrast and its point-box bound equal
    the discrete contrast and the plain bounder's point-box bound."""
    inc = IncrementalDiscreteBounder(p)
    root = inc.root_record()
    node = inc.expand(root, c, h)
    rng = np.random.default_rng(seed)
    for k in range(8):
        cc = c + OFFSETS[k] * h / 2
        ub = inc.child_upper(node, cc, h / 2)
        best = max(discrete_contrast(p, w) for w in sample_box(rng, cc, h / 2, 15))
        assert ub >= best - 1e-12
    exact = discrete_contrast(p, c)
    assert inc.centre_contrast(node, c) == pytest.approx(exact, abs=1e-12)
    at_point = inc.child_upper(node, c, 0.0)
    assert at_point == pytest.approx(exact, abs=1e-12)
    assert at_point == pytest.approx(DiscreteBounder(p).upper(c, 0.0), abs=1e-12)


@SETTINGS
@given(p=windows, c=centres, h=halves, seed=st.integers(0, 1000))
def test_incremental_bound_valid_two_levels_down(p, c, h, seed):
    """Inheritance over two expansions: a grandchild's bound still holds over its box."""
    inc = IncrementalDiscreteBounder(p)
    node = inc.expand(inc.root_record(), c, h)
    rng = np.random.default_rng(seed)
    k1, k2 = rng.integers(0, 8, 2)
    c1 = c + OFFSETS[k1] * h / 2
    child = inc.expand(node, c1, h / 2)
    c2 = c1 + OFFSETS[k2] * h / 4
    ub = inc.child_upper(child, c2, h / 4)
    best = max(discrete_contrast(p, w) for w in sample_box(rng, c2, h / 4, 15))
    assert ub >= best - 1e-12
    assert inc.centre_contrast(child, c1) == pytest.approx(discrete_contrast(p, c1), abs=1e-12)


def test_incremental_bounder_refuses_bad_input_with_what_is_wrong():
    p = make_problem(3, 200, [0.5, -0.3, 0.2])
    with pytest.raises(InputError, match="problem must be a Problem; got str"):
        IncrementalDiscreteBounder("p")
    for bad in (0.0, -1.0, float("inf"), True, "1.5"):
        with pytest.raises(InputError, match="auto_radius must be a positive finite radius"):
            IncrementalDiscreteBounder(p, auto_radius=bad)
    b = IncrementalDiscreteBounder(p)
    root = b.root_record()
    with pytest.raises(InputError, match="box centre must be 3 finite numbers"):
        b.expand(root, [0.0, np.nan, 0.0], 1.0)
    node = b.expand(root, np.zeros(3), 1.0)
    with pytest.raises(InputError, match="box half-width must be finite and >= 0"):
        b.child_upper(node, np.zeros(3), -0.5)
    with pytest.raises(InputError, match="omega must be 3 finite numbers"):
        b.centre_contrast(node, [0.0, 0.0])
    # the checked calls give the same values as before on good input
    w = np.array([0.1, -0.2, 0.05])
    assert b.centre_contrast(node, w) == pytest.approx(discrete_contrast(p, w), rel=1e-12)
