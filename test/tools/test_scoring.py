"""Tests of cm_bnb_ros.tools.scoring: the ground-truth track as a function of time (linear
interpolation, exact window means) and the paper's errors eps and phi."""

from __future__ import annotations

import numpy as np
import pytest

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.groundtruth import AngularVelocitySamples
from cm_bnb_ros.tools.scoring import AngularVelocityTrack, angular_errors


def track(t, w, **kw) -> AngularVelocityTrack:
    return AngularVelocityTrack(np.asarray(t, np.int64), np.asarray(w, np.float64), **kw)


def test_interpolate_linear_nan_outside_and_clamp() -> None:
    tr = track([0, 10, 30], [[0, 0, 0], [1, 2, 3], [3, 2, 1]])
    got = tr.interpolate(np.array([0, 5, 10, 20, 30]))
    np.testing.assert_allclose(got, [[0, 0, 0], [0.5, 1, 1.5], [1, 2, 3], [2, 2, 2], [3, 2, 1]])
    out = tr.interpolate([-1, 31])
    assert np.all(np.isnan(out))
    np.testing.assert_array_equal(tr.interpolate([-1, 31], clamp=True), [[0, 0, 0], [3, 2, 1]])
    assert tr.interpolate(5).shape == (3,)
    with pytest.raises(InputError, match="integer nanoseconds"):
        tr.interpolate(np.array([0.5]))
    assert tr.span_ns == (0, 30) and len(tr) == 3


def test_interpolation_keeps_nanosecond_precision_at_large_stamps() -> None:
    t0 = 1_700_000_000_000_000_000
    tr = track([t0, t0 + 2], [[0, 0, 0], [2, 0, 0]])
    assert tr.interpolate(t0 + 1)[0] == 1.0   # float64 seconds would blur 1 ns away


def test_mean_over_is_the_exact_integral_of_the_interpolant() -> None:
    tr = track([0, 10, 30], [[0, 0, 0], [10, 0, 0], [-10, 4, 0]])
    # integral over [5, 20]: 5..10 from 5 to 10 (avg 7.5, 5 ns), 10..20 from 10 to 0 (avg 5)
    # wy: 0 until 10, then 0 -> 2 at 20 (avg 1 over 10 ns)
    np.testing.assert_allclose(tr.mean_over(5, 20), [(7.5 * 5 + 5 * 10) / 15, 10 / 15, 0])
    np.testing.assert_allclose(tr.mean_over(0, 30), [(50 + 0) / 30, 40 / 30, 0])
    np.testing.assert_allclose(tr.mean_over(10, 10), [10, 0, 0])
    assert np.all(np.isnan(tr.mean_over(-5, 10)))
    np.testing.assert_allclose(tr.mean_over(-10, 0, clamp=True), [0, 0, 0])
    np.testing.assert_allclose(tr.mean_over(30, 40, clamp=True), [-10, 4, 0])
    with pytest.raises(InputError, match="before start_ns"):
        tr.mean_over(20, 10)
    with pytest.raises(InputError, match="integer nanoseconds"):
        tr.mean_over(0.5, 10)  # type: ignore[arg-type]


def test_builders_and_transforms_give_a_track() -> None:
    tr = AngularVelocityTrack.from_samples([20, 10], [[2, 0, 0], [1, 0, 0]])
    assert type(tr) is AngularVelocityTrack and isinstance(tr, AngularVelocitySamples)
    np.testing.assert_allclose(tr.mean_over(10, 20), [1.5, 0, 0])
    moved = tr.transformed(time_offset_s=1e-9)
    assert type(moved) is AngularVelocityTrack and moved.t_ns.tolist() == [11, 21]
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    assert type(AngularVelocityTrack.from_poses([0, 1, 2], q)) is AngularVelocityTrack
    assert not hasattr(AngularVelocitySamples.from_samples([1], [[0, 0, 0]]), "mean_over")


def test_angular_errors_are_eqs_42_and_43() -> None:
    gt = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]])
    w = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    eps, phi = angular_errors(gt, w)
    np.testing.assert_allclose(eps, [5.0, 2.0])   # |gt - w|
    np.testing.assert_allclose(phi, [5.0, 0.0])   # ||gt| - |w||
