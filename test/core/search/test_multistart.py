"""Tests of cm_bnb_ros.core.search.multistart: the grid over the ball, the projection onto it, and
the grid's start points (spacing, count, order)."""

from __future__ import annotations

import numpy as np
import pytest

from bound_cases import bnb_config
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.images import binned_sums_of_squares
from cm_bnb_ros.core.search.multistart import MULTISTART_CELL, _ball_grid, _grid_starts, _to_ball
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events

CAM = CameraModel(40.0, 42.0, 15.3, 11.7, 32, 24)


def test_ball_grid_is_the_lattice_inside_the_ball():
    g = _ball_grid(1.0, 0.25)
    assert g.dtype == np.float64 and g.flags.c_contiguous and g.shape[1] == 3
    assert np.all(np.linalg.norm(g, axis=1) <= 1.0 + 1e-15)
    np.testing.assert_allclose(g / 0.25, np.round(g / 0.25), atol=1e-12)
    k = np.arange(-4, 5) * 0.25
    cube = np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3)
    assert g.shape[0] == int(np.sum(np.einsum("ij,ij->i", cube, cube) <= 1.0))


def test_to_ball_projects_radially():
    w = np.array([3.0, 4.0, 0.0])
    np.testing.assert_allclose(_to_ball(w, 2.5), [1.5, 2.0, 0.0])
    inside = np.array([0.1, 0.2, 0.3])
    assert _to_ball(inside, 1.0) is inside


def test_grid_starts_are_spaced_and_best_first():
    r_max, n_grid = 20.0, 1000
    t, x, y, _ = synthetic_events(CAM, [1.0, -2.0, 1.5], 300, 0.05, seed=2)
    p = Problem.from_events(t, x, y, CAM, t_ref="middle")
    cfg = bnb_config(r_max=r_max, multistart_starts=4, multistart_grid=n_grid)
    starts = _grid_starts(p, cfg, p.n_events)
    assert starts.shape == (4, 3)
    assert np.all(np.linalg.norm(starts, axis=1) <= r_max + 1e-12)
    d = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(4, 1)]
    assert np.all(d > 0)
    # the first start has the best score of all grid points (all events: f = 1, score = S)
    s0, _ = binned_sums_of_squares(p, starts[:1], MULTISTART_CELL)
    step = MULTISTART_CELL / (max(CAM.fx, CAM.fy) * float(np.max(np.abs(p.t))))
    step = min(max(step, r_max * (4.19 / n_grid) ** (1 / 3)), r_max)
    grid = _ball_grid(r_max, step)
    while grid.shape[0] > n_grid:
        step *= 1.1
        grid = _ball_grid(r_max, step)
    assert 100 < grid.shape[0] <= n_grid
    s_all, _ = binned_sums_of_squares(p, grid, MULTISTART_CELL)
    assert s0[0] == pytest.approx(s_all.max())
    assert np.all(d > 2.0 * step)


def test_no_starts_without_time_spread():
    p = Problem(camera=CAM, bearings=np.array([[0.0, 0.0, 1.0]]), t=np.zeros(1), n_total=1)
    assert _grid_starts(p, bnb_config(r_max=1.0), 1).shape == (0, 3)


def test_grid_ranking_stops_between_chunks_when_the_time_is_spent():
    """The ranking runs in chunks with the clock read between them: with time left it gives
    the same starts as in one go; once the time is spent, no starts (nothing new begins)."""
    from cm_bnb_ros.core.search import multistart

    t, x, y, _ = synthetic_events(CAM, [1.0, -2.0, 1.5], 300, 0.05, seed=2)
    p = Problem.from_events(t, x, y, CAM, t_ref="middle")
    cfg = bnb_config(r_max=60.0, multistart_starts=4, multistart_grid=3 * multistart._GRID_CHUNK)
    whole = _grid_starts(p, cfg, p.n_events)
    calls = []

    def left_until(n):
        def left():
            calls.append(1)
            return 1.0 if len(calls) <= n else 0.0
        return left

    np.testing.assert_array_equal(_grid_starts(p, cfg, p.n_events, left_until(10 ** 6)), whole)
    n_chunks = len(calls)
    assert n_chunks >= 2  # the grid is ranked in several chunks
    calls.clear()
    assert _grid_starts(p, cfg, p.n_events, left_until(1)).shape == (0, 3)
    assert len(calls) == 2  # stopped at the second chunk


def test_spent_heuristic_share_runs_no_heuristic():
    """seed_incumbent on a clock past ``heuristic_share * time_limit``: no ascent, no grid,
    only the values at 0 and at init; with time left the heuristics run."""
    from cm_bnb_ros.core.search.engine import DiscreteEngine
    from cm_bnb_ros.core.model.images import discrete_contrast
    from cm_bnb_ros.core.search.multistart import seed_incumbent

    t, x, y, _ = synthetic_events(CAM, [1.0, -2.0, 1.5], 300, 0.01, seed=4)
    p = Problem.from_events(t, x, y, CAM, t_ref="middle")
    cfg = bnb_config(r_max=4.0, time_limit=1.0, heuristic_share=0.25)
    eng = DiscreteEngine(p, cfg)
    root = eng.expand(eng.root(), np.zeros(3), cfg.r_max)
    init = [0.5, -0.5, 0.5]
    w, v, n = seed_incumbent(p, cfg, eng, root, init, t_start=0.0, clock=lambda: 0.2501)
    assert n == 2 and v == max(discrete_contrast(p, np.zeros(3)), discrete_contrast(p, init))
    _w, v_on, n_on = seed_incumbent(p, cfg, eng, root, init, t_start=0.0, clock=lambda: 0.0)
    assert n_on > 2 and v_on >= v
