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


def test_window_coverage_says_which_windows_have_no_estimate_and_why():
    """Slots of the window length from the first record's start, wholly inside the
    ground truth; each slot's best record (an estimate over incomplete over error over
    skipped), or missing."""
    from types import SimpleNamespace

    from cm_bnb_ros.core.result import Status
    from cm_bnb_ros.tools.scoring import window_coverage

    nan3 = (float("nan"),) * 3

    def rec(k: int, status, omega=(1.0, 2.0, 3.0)):
        s = 1_000 + 100 * k
        return SimpleNamespace(start_ns=s, end_ns=s + 100, stamp_ns=s + 50, status=status,
                               omega=omega)

    recs = [rec(0, Status.CONVERGED), rec(1, Status.INCOMPLETE, nan3),
            rec(2, Status.SKIPPED, nan3), rec(4, Status.ERROR, nan3), rec(5, "published"),
            rec(6, Status.CONVERGED, nan3)]  # slot 3 has no record; 6's omega is not finite
    cov = window_coverage(recs, (1_000, 1_700), 100)
    assert cov == {"windows": 7, "estimated": 2, "incomplete": 1, "skipped": 1, "error": 2,
                   "missing": 1}
    # only the slots wholly inside the ground truth count
    assert window_coverage(recs, (1_050, 1_400), 100)["windows"] == 3  # slots 1, 2, 3
    assert window_coverage([], (0, 1), 100)["windows"] == 0
