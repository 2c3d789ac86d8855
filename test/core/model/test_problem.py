"""Tests of cm_bnb_ros.core.model.problem's one subsampling rule (subsample_indices) and of the
callers that use it: Problem.from_events (max_events) and the multistart's event subset."""

from __future__ import annotations

import numpy as np
import pytest

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.search.multistart import _subsample
from cm_bnb_ros.core.model.problem import Problem, subsample_indices
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import InputError

CAM = CameraModel(60.0, 60.0, 30.0, 20.0, 64, 48)


_M64 = (1 << 64) - 1


def _splitmix_ref(state: int) -> tuple[int, int]:
    """SplitMix64 in Python integers: the next (state, output)."""
    state = (state + 0x9E3779B97F4A7C15) & _M64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return state, z ^ (z >> 31)


def _subset_ref(n: int, k: int, seed: int) -> np.ndarray:
    """The documented rule in plain Python: Floyd's algorithm on SplitMix64 draws made
    uniform by Lemire's multiply-and-reject."""
    state, taken = seed & _M64, set()
    for j in range(n - k, n):
        bound = j + 1
        state, z = _splitmix_ref(state)
        prod = (z >> 32) * bound
        if (prod & 0xFFFFFFFF) < bound:
            floor = ((1 << 32) - bound) % bound
            while (prod & 0xFFFFFFFF) < floor:
                state, z = _splitmix_ref(state)
                prod = (z >> 32) * bound
        r = prod >> 32
        taken.add(j if r in taken else r)
    return np.array(sorted(taken), np.int64)


def test_the_reference_generator_is_splitmix64():
    """The reference's generator gives SplitMix64's published outputs for seed 1234567."""
    state, out = 1234567, []
    for _ in range(3):
        state, z = _splitmix_ref(state)
        out.append(z)
    assert out == [6457827717110365317, 3203168211198807973, 9817491932198370423]


@pytest.mark.parametrize("n,k,seed", [(10, 3, 0), (1000, 17, 5), (5000, 4999, 123), (2, 1, 7),
                                      (13000, 3000, 42), (71000, 3000, 2**63 + 5), (40, 7, -3)])
def test_subsample_indices_is_the_documented_rule(n, k, seed):
    """The compiled subset is the plain-Python reference's, index for index."""
    idx = subsample_indices(n, k, seed)
    assert idx.dtype == np.int64 and idx.shape == (k,)
    assert np.all(np.diff(idx) > 0) and idx[0] >= 0 and idx[-1] < n
    np.testing.assert_array_equal(idx, _subset_ref(n, k, seed))
    np.testing.assert_array_equal(subsample_indices(n, k, seed), idx)  # same seed, same subset


def test_subsample_indices_is_uniform():
    """Over many seeds every index is kept k/n of the time and every pair (k/n)(k-1)/(n-1):
    within 5 standard deviations of a uniform subset's frequencies."""
    n, k, runs = 12, 4, 30_000
    single, pair = np.zeros(n), np.zeros((n, n))
    for seed in range(runs):
        keep = np.zeros(n)
        keep[subsample_indices(n, k, seed)] = 1
        single += keep
        pair += np.outer(keep, keep)
    p1 = k / n
    assert np.all(np.abs(single / runs - p1) < 5 * np.sqrt(p1 * (1 - p1) / runs))
    p2 = p1 * (k - 1) / (n - 1)
    off = ~np.eye(n, dtype=bool)
    assert np.all(np.abs(pair[off] / runs - p2) < 5 * np.sqrt(p2 * (1 - p2) / runs))
    # a biased rule (always the first k) fails the same check
    assert not np.all(np.abs(np.r_[np.ones(k), np.zeros(n - k)] - p1) < 0.05)


def test_subsample_indices_rejects_a_window_too_large_and_a_bad_seed():
    """A window must hold fewer than 2**32 events (the draws are 32-bit); a seed must be an integer."""
    with pytest.raises(InputError, match="below 2"):
        subsample_indices(1 << 32, 3, 0)
    with pytest.raises(InputError, match="seed must be an integer"):
        subsample_indices(10, 3, 1.5)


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


# ----------------------------------------------------------------------------- from_events
@pytest.mark.parametrize("t_ref,t0", [("start", None), ("middle", None), ("middle", -0.002),
                                      ("start", 0.0)])
@pytest.mark.parametrize("dtype", [np.uint16, np.int64, np.int32])
def test_from_events_integer_pixels_match_the_numpy_rule(t_ref, t0, dtype):
    """Integer pixels (the compiled one-pass path): the bearings are the camera's table at
    the pixels and the times the documented shift, bit for bit as numpy computes them."""
    t, x, y, _ = synthetic_events(CAM, [0.5, -1.0, 2.0], 700, 0.01, seed=5)
    xi, yi = np.round(x).astype(dtype), np.round(y).astype(dtype)
    p = Problem.from_events(t, xi, yi, CAM, t0=t0, t_ref=t_ref, max_events=700)
    start = float(t.min()) if t0 is None else t0
    offset = 0.5 * float(t.max() - start) if t_ref == "middle" else 0.0
    np.testing.assert_array_equal(p.bearings, CAM.bearing_table[yi.astype(np.intp),
                                                                xi.astype(np.intp)])
    np.testing.assert_array_equal(p.t, t - start - offset)
    assert p.t_offset == offset and p.n_total == 700 and p.bearings.flags.c_contiguous
    # the same pixels as floats take the numpy path: the same window
    pf = Problem.from_events(t, xi.astype(np.float64), yi.astype(np.float64), CAM, t0=t0,
                             t_ref=t_ref)
    np.testing.assert_allclose(pf.bearings, p.bearings, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(pf.t, p.t)


@pytest.mark.parametrize("change,match", [
    (lambda t, x, y: (np.where(np.arange(t.size) == 3, np.nan, t), x, y), "non-finite"),
    (lambda t, x, y: (t, np.where(np.arange(t.size) == 5, CAM.width, x), y), "outside"),
    (lambda t, x, y: (t, x, np.where(np.arange(t.size) == 7, -1, y)), "outside"),
])
def test_from_events_integer_pixels_bad_events_raise(change, match):
    t, x, y, _ = synthetic_events(CAM, [0.5, -1.0, 2.0], 50, 0.01, seed=5)
    t, x, y = change(t, np.round(x).astype(np.int64), np.round(y).astype(np.int64))
    with pytest.raises(InputError, match=match):
        Problem.from_events(t, x, y, CAM)
    t2, x2, y2, _ = synthetic_events(CAM, [0.5, -1.0, 2.0], 50, 0.01, seed=5)
    with pytest.raises(InputError, match="precede the window start"):
        Problem.from_events(t2, np.round(x2).astype(np.uint16), np.round(y2).astype(np.uint16),
                            CAM, t0=float(t2.min()) + 1e-4)


def _good() -> dict:
    p = Problem.from_events([0.0, 0.004, 0.009], [3, 10, 20], [4, 5, 6], CAM)
    return dict(camera=CAM, bearings=p.bearings, t=p.t, n_total=3, t_offset=0.0)


@pytest.mark.parametrize("change, match", [
    (dict(camera="cam"), "camera must be a CameraModel; got str"),
    (dict(bearings=[[0.0, 0.0, 1.0]] * 3), "bearings must be a C-contiguous float64 array of "
                                           r"shape \(N, 3\); got list"),
    (dict(bearings=np.ones((3, 3), np.float32)), "got a float32 array of shape"),
    (dict(bearings=np.asfortranarray(np.ones((3, 3)))), "bearings must be a C-contiguous"),
    (dict(bearings=np.ones((3, 2))), r"bearings must be \(N, 3\) and t \(N,\) with the same N"),
    (dict(t=np.zeros(4)), r"same N; got shapes \(3, 3\) and \(4,\)"),
    (dict(t=np.zeros(6)[::2]), r"t must be a C-contiguous float64 array of shape \(N,\)"),
    (dict(t=np.array([0.0, np.nan, 0.0])), "bearings and t must be finite"),
    (dict(n_total=2), "n_total must be an integer >= the 3 events; got 2"),
    (dict(n_total=3.0), "n_total must be an integer"),
    (dict(t_offset=float("inf")), "t_offset must be finite"),
])
def test_a_problem_built_directly_is_checked(change, match):
    """The kernels take a Problem's arrays as they are: bad ones are refused at construction."""
    Problem(**_good())  # the unchanged arguments are fine
    with pytest.raises(InputError, match=match):
        Problem(**(_good() | change))


def test_from_events_gives_one_layout_for_any_integer_dtype_and_stride():
    t = np.linspace(0.0, 0.01, 40)
    x = np.arange(40) % 60
    y = (np.arange(40) * 7) % 45
    ref = Problem.from_events(t, x, y, CAM)
    wide = np.zeros(80)
    wide[::2] = t
    for xs, ys, ts in ((x.astype(np.uint16), y.astype(np.int16), t),
                       (np.repeat(x, 2)[::2], np.repeat(y, 2)[::2], wide[::2])):
        p = Problem.from_events(ts, xs, ys, CAM)
        np.testing.assert_array_equal(p.bearings, ref.bearings)
        np.testing.assert_array_equal(p.t, ref.t)
        assert p.t.flags.c_contiguous and p.bearings.flags.c_contiguous
    from cm_bnb_ros.core.model.problem import _integer_events

    assert all(sig[1].dtype.name == "int64" and sig[0].layout == "C"
               for sig in _integer_events.signatures)
