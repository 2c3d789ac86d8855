"""Tests of cm_bnb_ros.core.problem's one subsampling rule (subsample_indices) and of the
callers that use it: Problem.from_events (max_events) and the multistart's event subset."""

from __future__ import annotations

import numpy as np
import pytest

from cm_bnb_ros.core.camera import CameraModel
from cm_bnb_ros.core.multistart import _subsample
from cm_bnb_ros.core.problem import Problem, subsample_indices
from cm_bnb_ros.core.synthetic import synthetic_events
from cm_bnb_ros.errors import InputError

CAM = CameraModel(60.0, 60.0, 30.0, 20.0, 64, 48)


@pytest.mark.parametrize("n,k,seed", [(10, 3, 0), (1000, 17, 5), (5000, 4999, 123), (2, 1, 7)])
def test_subsample_indices_is_the_documented_rule(n, k, seed):
    idx = subsample_indices(n, k, seed)
    assert idx.dtype == np.int64 and idx.shape == (k,)
    assert np.all(np.diff(idx) > 0) and idx[0] >= 0 and idx[-1] < n
    ref = np.sort(np.random.default_rng(seed).choice(n, size=k, replace=False))
    np.testing.assert_array_equal(idx, ref)
    np.testing.assert_array_equal(subsample_indices(n, k, seed), idx)  # same seed, same subset


def test_subsample_indices_differs_with_the_seed():
    assert not np.array_equal(subsample_indices(1000, 50, 0), subsample_indices(1000, 50, 1))


@pytest.mark.parametrize("n,k", [(5, 5), (5, 9), (0, 3)])
def test_subsample_indices_keeps_all_when_k_covers_n(n, k):
    idx = subsample_indices(n, k, 0)
    assert idx.dtype == np.int64
    np.testing.assert_array_equal(idx, np.arange(n))


@pytest.mark.parametrize("n,k", [(-1, 3), (10, 0), (10, 2.5), (True, 1), (10, None)])
def test_subsample_indices_rejects_bad_sizes(n, k):
    with pytest.raises(InputError, match="subsample_indices"):
        subsample_indices(n, k, 0)


def test_from_events_max_events_uses_the_rule():
    t, x, y, _ = synthetic_events(CAM, [0.5, -1.0, 2.0], 900, 0.01, seed=3)
    full = Problem.from_events(t, x, y, CAM)
    capped = Problem.from_events(t, x, y, CAM, max_events=100, seed=4)
    keep = subsample_indices(full.n_events, 100, 4)
    assert capped.n_events == 100 and capped.n_total == full.n_events
    np.testing.assert_array_equal(capped.bearings, full.bearings[keep])
    # the window start is the earliest event of all, before the cap
    np.testing.assert_array_equal(capped.t, full.t[keep])


def test_multistart_subset_uses_the_rule_with_seed_0():
    t, x, y, _ = synthetic_events(CAM, [0.5, -1.0, 2.0], 600, 0.01, seed=3)
    p = Problem.from_events(t, x, y, CAM)
    sub = _subsample(p, 50)
    keep = subsample_indices(p.n_events, 50, 0)
    np.testing.assert_array_equal(sub.t, p.t[keep])
    np.testing.assert_array_equal(sub.bearings, p.bearings[keep])
    assert sub.n_total == p.n_total and sub.t_offset == p.t_offset
    assert _subsample(p, 600) is p
