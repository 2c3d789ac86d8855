"""Tests of cm_bnb_ros.core.search.engine's CPU engines with threads: a step's children
bounded as one batch on several threads are bounded exactly as one by one (both
objectives; the continuous engine with its second-order and pair bounds); the clock is read
before each box and, once the limit has passed, the boxes not started are left NaN (the
overrun is the bounds in flight); the counts add up over the threads; a whole search is the
same with 1 or 2 threads."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bound_cases import OFFSETS, bnb_config, make_problem

from cm_bnb_ros.core.search.bnb import solve_bnb
from cm_bnb_ros.core.search.engine import ContinuousEngine, Deadline, DiscreteEngine, cpu_engine
from cm_bnb_ros.errors import InputError

NEVER = Deadline(lambda: 0.0, 0.0, math.inf)


def _engine(objective: str, threads: int, problem, pair_radius: float = 0.0):
    cfg = bnb_config(r_max=8.0, objective=objective, threads=threads,
                     pair_radius=pair_radius if objective == "continuous" else 0.0)
    return cpu_engine(problem, cfg)


def _children(eng, rng: np.random.Generator, parents: int, half: float):
    """The 8 children (centres (8 parents, 3), halves, nodes) of ``parents`` boxes expanded
    from the root (each child's node: its parent's record)."""
    nodes, centres = [], []
    for _ in range(parents):
        c = rng.uniform(-4, 4, 3)
        node = eng.expand(eng.root(), c, 2.0 * half)
        for k in range(8):
            nodes.append(node)
            centres.append(c + OFFSETS[k] * half)
    return nodes, np.array(centres), np.full(len(centres), half)


@pytest.mark.parametrize("objective, pair_radius", [("continuous", 0.0), ("continuous", 1.5),
                                                    ("discrete", 0.0)])
@pytest.mark.parametrize("half", [0.02, 0.15, 1.0, 3.0])
def test_threaded_children_bounds_are_the_one_by_one_bounds(objective, pair_radius, half):
    p = make_problem(11, 200, (2.0, -1.0, 0.5), t_ref="middle")
    rng = np.random.default_rng(int(half * 100))
    one = _engine(objective, 1, p, pair_radius)
    nodes, centres, halves = _children(one, rng, 3, half)
    target = -math.inf if pair_radius == 0 else 0.0
    want = np.array([one.upper(n, c, h, target, NEVER) for n, c, h in zip(nodes, centres, halves)])
    assert np.all(np.isfinite(want))
    for threads in (1, 2, 3):
        eng = _engine(objective, threads, p, pair_radius)
        rng = np.random.default_rng(int(half * 100))
        nodes, centres, halves = _children(eng, rng, 3, half)
        got = eng.children_upper(nodes, centres, halves, target, NEVER)
        assert np.array_equal(got, want)
        assert eng.evaluations == one.evaluations
        assert eng.extra() == one.extra()
        assert len(eng._lanes) == threads


def _clock_of_reads(k: int):
    """A clock that reads 0 for its first ``k`` reads and 10 after: a Deadline of limit 1
    on it passes at read ``k + 1``."""
    reads = [0]

    def clock() -> float:
        reads[0] += 1
        return 0.0 if reads[0] <= k else 10.0

    return Deadline(clock, 0.0, 1.0), reads


@pytest.mark.parametrize("objective", ["continuous", "discrete"])
@pytest.mark.parametrize("threads", [1, 2])
def test_a_passed_deadline_leaves_exactly_the_boxes_not_started_unbounded(objective, threads):
    p = make_problem(5, 150, (1.0, 1.0, -1.0), t_ref="middle")
    one = _engine(objective, 1, p)
    nodes, centres, halves = _children(one, np.random.default_rng(2), 2, 0.5)
    want = one.children_upper(nodes, centres, halves, -math.inf, NEVER)
    for k in (0, 5, 16):
        eng = _engine(objective, threads, p)
        nodes, centres, halves = _children(eng, np.random.default_rng(2), 2, 0.5)
        deadline, reads = _clock_of_reads(k)
        got = eng.children_upper(nodes, centres, halves, -math.inf, deadline)
        assert np.array_equal(got[:k], want[:k]) and np.all(np.isnan(got[k:]))
        assert reads[0] == min(k + 1, 16)  # one read before each box started, none after
        alone = _engine(objective, 1, p)  # the bounds of the k boxes started, counted alike
        for n, c, h in zip(nodes[:k], centres[:k], halves[:k]):
            alone.upper(n, c, h, -math.inf, NEVER)
        assert eng.evaluations == alone.evaluations
        # not timed: every box, whatever the clock says
        deadline, reads = _clock_of_reads(0)
        assert np.array_equal(eng.children_upper(nodes, centres, halves, -math.inf, deadline, timed=False),
                              want)
        assert reads[0] == 0


def test_counts_add_up_over_threads_and_empty_or_bad_batches():
    p = make_problem(3, 120, (0.5, -0.5, 1.0))
    eng = _engine("continuous", 2, p)
    assert isinstance(eng, ContinuousEngine)
    nodes, centres, halves = _children(eng, np.random.default_rng(1), 2, 0.05)
    eng.children_upper(nodes, centres, halves, -math.inf, NEVER)
    # every box of half 0.05 is below a quarter of the second-order bound's range here:
    # one (second-order) bound each, spread over the two threads
    assert eng._taylor_half > 4 * 0.05
    assert eng.evaluations == 16 == sum(ln.n_taylor + ln.n_parts for ln in eng._lanes)
    assert len(eng._lanes) == 2 and all(ln.n_parts == 0 for ln in eng._lanes)
    assert eng.children_upper([], np.zeros((0, 3)), np.zeros(0), 0.0, NEVER).shape == (0,)
    with pytest.raises(InputError, match="box half-width 1 must be finite and >= 0"):
        eng.children_upper([None, None], np.zeros((2, 3)), np.array([0.1, -0.1]), 0.0, NEVER)
    disc = _engine("discrete", 2, p)
    assert isinstance(disc, DiscreteEngine)
    nodes, centres, halves = _children(disc, np.random.default_rng(1), 2, 0.05)
    disc.children_upper(nodes, centres, halves, -math.inf, NEVER)
    assert disc.evaluations == 16 == sum(b.evaluations for b in disc._lanes)


@pytest.mark.parametrize("objective", ["continuous", "discrete"])
def test_a_search_is_the_same_on_two_threads(objective):
    p = make_problem(8, 250, (1.5, -2.0, 0.5), t_ref="middle")
    runs = [solve_bnb(p, bnb_config(r_max=6.0, objective=objective, max_iterations=40, threads=t))
            for t in (1, 2)]
    a, b = runs
    assert np.array_equal(a.omega, b.omega)
    assert (a.contrast, a.upper_bound, a.iterations, a.bound_evaluations, a.extra["queue_size"]) == \
        (b.contrast, b.upper_bound, b.iterations, b.bound_evaluations, b.extra["queue_size"])


def test_floor_settled_boxes_get_the_minimum_of_both_bounds():
    """Where both bounds are taken, a second-order bound settled by its floor is not
    computed, and each box's bound is still exactly min(second-order, mass-coupled)."""
    from cm_bnb_ros.core.bounds.continuous import ContinuousBounder
    from cm_bnb_ros.core.bounds.taylor import TaylorBounder
    from cm_bnb_ros.core.model.camera import DAVIS240C
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.core.model.synthetic import synthetic_events

    t, x, y, _ = synthetic_events(DAVIS240C, (1.0, -2.0, 1.5), 2000, 0.01, n_segments=40,
                                  noise_fraction=0.05, seed=5)
    p = Problem.from_events(t, x, y, DAVIS240C, t_ref="middle")
    eng = _engine("continuous", 2, p)
    th = eng._taylor_half
    rng = np.random.default_rng(3)
    centres = np.vstack([[1.0, -2.0, 1.5] + rng.normal(0, 0.5, (6, 3)), rng.uniform(-5, 5, (6, 3))])
    halves = np.repeat([0.3 * th, 0.6 * th, 0.95 * th], 4)
    got = eng.children_upper([None] * 12, centres, halves, -math.inf, NEVER)
    tb, mass = TaylorBounder(p), ContinuousBounder(p)
    want = [min(tb.upper(c, h), mass.upper(c, h)) for c, h in zip(centres, halves)]
    assert np.array_equal(got, want)
    assert 0 < eng.floored <= 12 and eng.evaluations == 24
