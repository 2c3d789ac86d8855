"""Property tests (hypothesis) of cm_bnb_ros.core.bounds.incremental: the bounds with an
inherited sure/maybe classification stay valid in the sub-boxes and exact at points."""

from __future__ import annotations

import numpy as np
import pytest
from bound_cases import OFFSETS, SETTINGS, centres, halves, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds.discrete import DiscreteBounder
from cm_bnb_ros.core.bounds.incremental import IncrementalDiscreteBounder
from cm_bnb_ros.core.model.images import discrete_contrast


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


def test_bad_input_is_refused_with_what_is_wrong():
    from bound_cases import make_problem

    from cm_bnb_ros.errors import InputError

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
