"""Property tests (hypothesis) of cm_bnb_ros.core.bounds_continuous: the continuous bound is
valid over the box, exact at a point and a child is never bounded above its parent; the
trivial bound and the argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bound_cases import CAM, SETTINGS, centres, make_problem, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds_continuous import ContinuousBounder
from cm_bnb_ros.core.images import continuous_contrast, cut_gaussian
from cm_bnb_ros.errors import InputError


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


def test_unbounded_cone_gives_trivial_bound():
    p = make_problem(1, 50, (0, 0, 0))
    parts = ContinuousBounder(p, sigma=1.0).parts(np.zeros(3), 200.0)
    g0 = float(cut_gaussian(0.0))  # the kernel's maximum
    assert g0 == pytest.approx((1 - math.exp(-4.5) * 5.5) / (math.pi * (2 - 31.25 * math.exp(-4.5))))
    assert parts.block == 0 and parts.mean_lo == 0.0
    assert parts.upper == pytest.approx((50 * g0) ** 2)
    assert parts.sos == pytest.approx(CAM.n_pixels * (50 * g0) ** 2)


def test_continuous_bounder_rejects_bad_arguments():
    p = make_problem(1, 20, (0, 0, 0))
    with pytest.raises(InputError, match="sigma and truncate"):
        ContinuousBounder(p, sigma=0.0)
    with pytest.raises(InputError, match="sigma and truncate"):
        ContinuousBounder(p, truncate=math.inf)
    with pytest.raises(InputError, match="block must be"):
        ContinuousBounder(p, block=True)
    with pytest.raises(InputError, match="box centre"):
        ContinuousBounder(p).upper([0, 0, math.nan], 1.0)
