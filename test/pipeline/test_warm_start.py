"""Tests of the warm start's line through the latest estimates (pipeline/warm_start.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cm_bnb_ros.pipeline.warm_start import KEPT, MAX_AGE, WarmStart


def chain_of(pairs) -> WarmStart:
    w = WarmStart()
    for index, omega in pairs:
        w = w.with_estimate(index, omega)
    return w


def reference_line(pairs, index: int) -> np.ndarray:
    """The least-squares line (numpy polyfit, degree 1) of each component, its slope shrunk by
    ``b^2 / (b^2 + var b)`` (``var b`` from the pooled residuals), at ``index``."""
    x = np.array([i for i, _ in pairs], float)
    y = np.array([w for _, w in pairs], float)
    fits = [np.polyfit(x, y[:, c], 1) for c in range(3)]
    res = np.concatenate([y[:, c] - np.polyval(f, x) for c, f in enumerate(fits)])
    var_b = (res @ res) / (3 * (len(x) - 2)) / np.sum((x - x.mean()) ** 2)
    out = []
    for c, (b, _a) in enumerate(fits):
        lam = b * b / (b * b + var_b)
        out.append(y[:, c].mean() + lam * b * (index - x.mean()))
    return np.array(out)


def test_no_estimate_is_no_start_and_one_is_that_estimate():
    assert WarmStart().start_for(0) is None and WarmStart().estimates == ()
    w = chain_of([(4, (0.1, -0.2, 0.3))])
    assert w.start_for(5) == (0.1, -0.2, 0.3) and w.estimates[-1][0] == 4


def test_a_constant_acceleration_is_continued_exactly():
    acc = np.array([0.3, -0.1, 0.05])  # rad/s per window
    pairs = [(i, tuple(1.0 + acc * i)) for i in range(6)]
    w = chain_of(pairs)
    assert len(w.estimates) == KEPT and w.estimates[-1][0] == 5
    assert np.allclose(w.start_for(6), 1.0 + acc * 6, atol=1e-12)
    assert np.allclose(w.start_for(7), 1.0 + acc * 7, atol=1e-12)  # a window dropped between


@pytest.mark.parametrize("seed", range(5))
def test_the_start_is_the_shrunk_least_squares_line_through_the_latest_three(seed):
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(20, size=6, replace=False))
    pairs = [(int(i), tuple(rng.normal(size=3))) for i in idx]
    w = chain_of(reversed(pairs))  # the order they arrive in does not matter
    kept = pairs[-KEPT:]
    assert [i for i, _ in w.estimates] == [i for i, _ in kept]
    k = kept[-1][0] + 1
    near = [(i, o) for i, o in kept if i >= k - MAX_AGE]
    got = np.array(w.start_for(k))
    if len(near) >= 3:
        assert np.allclose(got, reference_line(near, k), atol=1e-12)
    else:
        assert np.array_equal(got, kept[-1][1])


def test_old_estimates_are_not_extrapolated_from():
    w = chain_of([(0, (0.0, 0.0, 0.0)), (1, (1.0, 1.0, 1.0)), (2, (2.0, 2.0, 2.0))])
    assert w.start_for(3) == pytest.approx((3.0, 3.0, 3.0))
    # window 0 is more than MAX_AGE before: two estimates are left, the latest is the start
    assert w.start_for(MAX_AGE + 1) == (2.0, 2.0, 2.0)
    assert chain_of(w.estimates[1:]).start_for(3) == (2.0, 2.0, 2.0)  # two: the latest
    # only the estimates of earlier windows are fitted (a window started behind the latest)
    w4 = chain_of([(0, (0.0, 0.0, 0.0)), (1, (1.0, 0.0, 0.0)), (3, (9.0, 0.0, 0.0))])
    assert w4.start_for(2) == (1.0, 0.0, 0.0)
    assert chain_of([(5, (1.0, 2.0, 3.0))]).start_for(2) == (1.0, 2.0, 3.0)  # none before


def test_a_slope_lost_in_the_noise_is_shrunk_to_the_mean():
    # no trend in x, a clear one in z; noise in every component
    pairs = [(0, (0.10, 0.0, 0.0)), (1, (-0.12, 0.01, 1.0)), (2, (0.11, -0.01, 2.0))]
    s = chain_of(pairs).start_for(3)
    ref = reference_line(pairs, 3)
    assert np.allclose(s, ref, atol=1e-12)
    assert abs(s[0] - np.mean([0.10, -0.12, 0.11])) < 0.02  # near the mean, not the line
    assert s[2] == pytest.approx(3.0, abs=0.02)  # the trend is continued (lam ~ 0.99)


def test_the_start_is_kept_inside_the_r_max_ball():
    w = chain_of([(0, (0.0, 0.0, 5.0)), (1, (0.0, 0.0, 5.5)), (2, (0.0, 0.0, 6.0))])
    assert w.start_for(3) == pytest.approx((0.0, 0.0, 6.5))
    s = w.start_for(3, r_max=6.0)
    assert math.isclose(math.sqrt(sum(v * v for v in s)), 6.0) and s[2] > 0
    assert w.start_for(3, r_max=10.0) == pytest.approx((0.0, 0.0, 6.5))


def test_merged_keeps_the_latest_of_both_and_a_repeated_window_once():
    a = chain_of([(0, (0.0, 0.0, 0.0)), (1, (1.0, 0.0, 0.0))])
    b = chain_of([(1, (7.0, 0.0, 0.0)), (2, (2.0, 0.0, 0.0)), (3, (3.0, 0.0, 0.0))])
    m = a.merged(b)
    assert [i for i, _ in m.estimates] == [1, 2, 3]
    assert m.estimates[0][1] == (1.0, 0.0, 0.0)  # this one's estimate of window 1
    assert b.merged(a).estimates[0][1] == (7.0, 0.0, 0.0)
    assert a.with_estimate(1, (5.0, 5.0, 5.0)) is a
