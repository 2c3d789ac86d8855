"""Tests of the batched bounds (ContinuousBounder.parts_batch / upper_batch and
TaylorBounder.upper_batch, and geometry._map_boxes under them): a batch's bounds are those
of its boxes one by one, to the bit, on one thread or several; the stop rule leaves exactly
the boxes not started unbounded; bad batches and thread counts are refused by name."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from bound_cases import SETTINGS, make_problem, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
from cm_bnb_ros.core.bounds.geometry import BoundParts, _map_boxes
from cm_bnb_ros.core.bounds.taylor import TaylorBounder
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import InputError
from bound_cases import CAM


def _batch(rng: np.random.Generator, m: int, spread: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """``m`` random boxes: centres in ``[-spread, spread]^3``, a few half-widths shared (as
    the children of a parent share theirs), one point box."""
    centres = rng.uniform(-spread, spread, (m, 3))
    halves = rng.choice([0.0, 0.004, 0.03, 0.3, 1.7, 6.0], m)
    return centres, halves


def _long_problem(seed: int) -> Problem:
    """A 0.25 s window: at large omega some cones reach behind the camera."""
    t, x, y, _ = synthetic_events(CAM, (3.0, -2.0, 1.0), 120, 0.25, n_segments=3,
                                  noise_fraction=0.2, seed=seed)
    return Problem.from_events(t, x, y, CAM, t_ref="middle")


@SETTINGS
@given(p=windows, seed=st.integers(0, 10_000), mass=st.booleans(), threads=st.sampled_from([1, 2, 3]))
def test_continuous_batch_is_the_boxes_one_by_one(p, seed, mass, threads):
    c, h = _batch(np.random.default_rng(seed), 7)
    one = ContinuousBounder(p, mass=mass)
    want = [one.parts(c[k], h[k]) for k in range(len(h))]
    b = ContinuousBounder(p, mass=mass)
    got = b.parts_batch(c, h, threads=threads)
    assert [got[k] for k in range(len(h))] == want
    assert np.array_equal(b.upper_batch(c, h, threads=threads), [w.upper for w in want])
    assert b.evaluations == 2 * len(h)
    # the same bounder, one box at a time again, after the batch used its thread scratch
    assert b.parts(c[0], h[0]) == want[0]


def test_continuous_batch_with_cones_behind_the_camera():
    p = _long_problem(3)
    rng = np.random.default_rng(4)
    c = np.vstack([[8.0, 8.0, 0.0], [0.0, 0.0, 0.0], rng.uniform(-8, 8, (6, 3))])
    h = np.array([0.5, 40.0, 0.5, 2.0, 6.0, 0.1, 0.0, 3.0])
    for mass in (True, False):
        one = ContinuousBounder(p, mass=mass)
        want = [one.parts(c[k], h[k]) for k in range(len(h))]
        if not mass:  # the plain bound is trivial where a cone crosses: some box has one
            assert any(w.block == 0 for w in want)
        got = ContinuousBounder(p, mass=mass).parts_batch(c, h, threads=2)
        assert [got[k] for k in range(len(h))] == want


@SETTINGS
@given(p=windows, seed=st.integers(0, 10_000), threads=st.sampled_from([1, 2]))
def test_taylor_batch_is_the_boxes_one_by_one(p, seed, threads):
    c, h = _batch(np.random.default_rng(seed), 6, spread=6.0)
    h = np.minimum(h, 0.3)  # the second-order bound's range (it is inf beyond it on these)
    one = TaylorBounder(p)
    want = np.array([one.upper(c[k], h[k]) for k in range(len(h))])
    b = TaylorBounder(p)
    got = b.upper_batch(c, h, threads=threads)
    assert np.array_equal(got, want)
    assert b.evaluations == len(h)
    assert b.upper(c[-1], h[-1]) == want[-1]


def test_taylor_batch_keeps_an_infinite_bound_and_clears_after_it():
    p = _long_problem(5)
    c = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, -0.5], [0.2, 0.1, 0.0]])
    h = np.array([30.0, 0.01, 0.02])  # the first box's cones reach 90 degrees: inf
    want = np.array([TaylorBounder(p).upper(c[k], h[k]) for k in range(3)])
    assert math.isinf(want[0]) and np.all(np.isfinite(want[1:]))
    assert np.array_equal(TaylorBounder(p).upper_batch(c, h), want)


def _stop_after(k: int):
    """A stop rule that is False for its first ``k`` reads, then True; counts its reads."""
    reads = [0]

    def stop() -> bool:
        reads[0] += 1
        return reads[0] > k

    return stop, reads


@pytest.mark.parametrize("threads", [1, 2, 4])
def test_stop_leaves_exactly_the_boxes_not_started_unbounded(threads):
    p = make_problem(2, 120, (1.0, -1.0, 0.5))
    c, h = _batch(np.random.default_rng(9), 10)
    want = ContinuousBounder(p).upper_batch(c, h)
    for k in (0, 3, 10):
        stop, reads = _stop_after(k)
        b = ContinuousBounder(p)
        got = b.parts_batch(c, h, threads=threads, stop=stop)
        assert np.array_equal(got.upper[:k], want[:k])  # the boxes are started in order
        assert np.all(np.isnan(got.upper[k:])) and np.all(got.block[k:] == -1)
        assert np.all(np.isnan(got.sos[k:])) and np.all(np.isnan(got.mean_lo[k:]))
        assert b.evaluations == k
        assert reads[0] == min(k + 1, 10)  # no read after the first True, none past the end
        stop, _ = _stop_after(k)
        tb = TaylorBounder(p).upper_batch(c, np.minimum(h, 0.3), threads=threads, stop=stop)
        assert np.all(np.isfinite(tb[:k])) and np.all(np.isnan(tb[k:]))


def test_map_boxes_runs_each_box_once_on_its_lanes_and_raises_a_failure():
    seen: list[tuple[int, int]] = []
    lock = threading.Lock()

    def work(lane: int, m: int) -> None:
        with lock:
            seen.append((lane, m))

    assert _map_boxes(9, 3, work) == 9
    assert sorted(m for _, m in seen) == list(range(9))
    assert {lane for lane, _ in seen} <= {0, 1, 2}
    seen.clear()
    assert _map_boxes(2, 8, work) == 2 and {lane for lane, _ in seen} <= {0, 1}  # lanes <= boxes
    assert _map_boxes(0, 2, work) == 0

    def failing(lane: int, m: int) -> None:
        if m == 4:
            raise ValueError("box 4 failed")

    for threads in (1, 2):
        with pytest.raises(ValueError, match="box 4 failed"):
            _map_boxes(20, threads, failing)


def test_bad_batches_and_threads_are_refused_by_name():
    p = make_problem(1, 20, (0, 0, 0))
    b, tb = ContinuousBounder(p), TaylorBounder(p)
    good_c, good_h = np.zeros((2, 3)), np.array([0.1, 0.2])
    for fn in (b.parts_batch, b.upper_batch, tb.upper_batch):
        with pytest.raises(InputError, match=r"box centres must be an \(M, 3\) array"):
            fn(np.zeros((2, 2)), good_h)
        with pytest.raises(InputError, match="one per centre"):
            fn(good_c, np.array([0.1]))
        with pytest.raises(InputError, match="box centre 1 must be 3 finite numbers"):
            fn(np.array([[0.0, 0, 0], [0, math.nan, 0]]), good_h)
        with pytest.raises(InputError, match="box half-width 0 must be finite and >= 0"):
            fn(good_c, np.array([-1.0, 0.2]))
        with pytest.raises(InputError, match="box half-width 1 must be finite and >= 0"):
            fn(good_c, np.array([0.1, math.inf]))
        for bad in (0, True, 1.5, "2"):
            with pytest.raises(InputError, match="threads must be an integer >= 1"):
                fn(good_c, good_h, threads=bad)
    assert b.evaluations == 0 and tb.evaluations == 0
    empty = b.parts_batch(np.zeros((0, 3)), np.zeros(0))
    assert empty.upper.shape == (0,) and isinstance(b.parts(good_c[0], 0.1), BoundParts)
