"""Primal heuristics of the branch-and-bound: local ascents and the multistart grid.

:func:`~cm_bnb_ros.core.search.bnb.solve_bnb` seeds its incumbent with local ascents (CMGD of
:mod:`cm_bnb_ros.core.local`, at most 50 iterations each, within the time left) from 0 and
from its ``init`` (:func:`_best_ascent`), and, with ``multistart``, from the best points
of a coarse grid over the ball (:func:`_multistart`): the grid is spaced so that the latest
event moves about :data:`MULTISTART_CELL` pixels between neighbours, its points are ranked
by the sum of squares of the image binned into such cells, on a fixed subset of the events
with the times centred on the window. Every proposed point is projected onto the ball and
valued exactly on all events by the search's engine; the heuristics only ever raise the
incumbent, so they never change the search's guarantee.

Time: together they get ``heuristic_share * time_limit`` seconds from the solve's start.
Each ascent gets what is left of it (it stops before an evaluation once that is spent);
the grid is ranked in chunks of :data:`_GRID_CHUNK` points with the clock read between
them, and nothing new starts once the share is spent: they end at most an ascent's first
evaluation and its end point's value (or one chunk of the ranking) after it.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Protocol

import numpy as np

from cm_bnb_ros.core.model.images import binned_sums_of_squares
from cm_bnb_ros.core.local import LocalConfig, solve_local
from cm_bnb_ros.core.model.problem import Problem, subsample_indices
from cm_bnb_ros.errors import InputError

__all__ = ["MULTISTART_CELL", "seed_incumbent"]

#: Pixels an event at the window's extreme time moves between neighbouring points of the
#: multistart grid (also the side of the cells of its ranking score).
MULTISTART_CELL = 4
#: Grid points ranked per kernel call; the clock is read between calls.
_GRID_CHUNK = 2048


class _Settings(Protocol):
    """The settings the heuristics read (those of :class:`~cm_bnb_ros.core.search.bnb.BnBConfig`)."""

    r_max: float
    sigma: float
    truncate: float
    time_limit: float
    heuristic_share: float
    local_incumbent: bool
    multistart: bool
    multistart_events: int
    multistart_starts: int
    multistart_grid: int


def _to_ball(w: np.ndarray, r_max: float) -> np.ndarray:
    """``w`` (3,), rad/s, projected radially onto the ball ``|omega| <= r_max`` (``w``
    itself when inside)."""
    n = float(np.linalg.norm(w))
    return w if n <= r_max else w * (r_max / n)


def _subsample(problem: Problem, n: int) -> Problem:
    """A fixed (seed 0) uniform subset of ``n`` events of ``problem``, in time order (or
    ``problem`` itself when it has at most ``n``); see
    :func:`~cm_bnb_ros.core.model.problem.subsample_indices`."""
    if problem.n_events <= n:
        return problem
    keep = subsample_indices(problem.n_events, int(n), 0)
    return Problem(camera=problem.camera, bearings=np.ascontiguousarray(problem.bearings[keep]),
                   t=np.ascontiguousarray(problem.t[keep]), n_total=problem.n_total,
                   t_offset=problem.t_offset)


def _ball_grid(r_max: float, step: float) -> np.ndarray:
    """float64 (M, 3): the points ``step * (i, j, k)`` (integers) with norm <= ``r_max``."""
    m = int(math.floor(r_max / step))
    k = np.arange(-m, m + 1, dtype=np.float64) * step
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.ascontiguousarray(g[np.einsum("ij,ij->i", g, g) <= r_max * r_max])


def _time_left(config: _Settings, t_start: float, clock: Callable[[], float]) -> float:
    """Seconds left to the heuristics: ``heuristic_share * time_limit`` from ``t_start``."""
    return config.heuristic_share * config.time_limit - (clock() - t_start)


def _grid_starts(sub: Problem, config: _Settings, n_total: int,
                 left: Callable[[], float] | None = None) -> np.ndarray:
    """(K, 3) start points: the best-ranked points of a coarse grid over the ball, each more
    than two grid steps from the ones ranked above it; none (shape (0, 3)) when ``left()``
    (seconds left, read between chunks of the ranking) falls to 0 before it is done."""
    r_max = float(config.r_max)
    cam = sub.camera
    t_abs = float(np.max(np.abs(sub.t))) if sub.n_events else 0.0
    if t_abs <= 0.0:
        return np.zeros((0, 3))
    step = MULTISTART_CELL / (max(cam.fx, cam.fy) * t_abs)
    step = max(step, r_max * (4.19 / float(config.multistart_grid)) ** (1.0 / 3.0))
    step = min(step, r_max)
    grid = _ball_grid(r_max, step)
    while grid.shape[0] > config.multistart_grid:  # the cube-root estimate can fall short
        step *= 1.1
        grid = _ball_grid(r_max, step)
    s, n_in = np.empty(grid.shape[0]), np.empty(grid.shape[0])
    for a in range(0, grid.shape[0], _GRID_CHUNK):
        if left is not None and left() <= 0:
            return np.zeros((0, 3))
        s[a:a + _GRID_CHUNK], n_in[a:a + _GRID_CHUNK] = binned_sums_of_squares(
            sub, grid[a:a + _GRID_CHUNK], MULTISTART_CELL)
    # Rank by the estimated sum of squares of ALL events: a fraction f of the events keeps
    # each pair of them with probability ~f^2 but each single one with f, so the subset's
    # own S (n_in + 2 pairs) would overweight points that keep events inside the image.
    f = sub.n_events / max(float(n_total), 1.0)
    score = n_in / f + (s - n_in) / (f * f)
    chosen: list[np.ndarray] = []
    for i in np.argsort(-score, kind="stable"):
        g = grid[i]
        if all(float(np.linalg.norm(g - c)) > 2.0 * step for c in chosen):
            chosen.append(g)
            if len(chosen) >= config.multistart_starts:
                break
    return np.array(chosen, np.float64).reshape(-1, 3)


def _ascend(p: Problem, start: np.ndarray, config: _Settings, engine, root_node,
            t_start: float, clock: Callable[[], float]) -> tuple[np.ndarray, float] | None:
    """One local ascent (CMGD, at most 50 iterations, within the heuristics' time left) on
    ``p`` from ``start``: its end point, projected onto the ball, and that point's objective
    on ALL events (the engine's root node); None when no time is left.

    The heuristics together get ``heuristic_share * time_limit`` seconds at most (counted
    from the solve's start on ``clock``), so they never consume the search's budget."""
    left = _time_left(config, t_start, clock)
    if left <= 0:
        return None
    local = LocalConfig(method="gd", sigma=config.sigma, truncate=config.truncate,
                        r_max=float(config.r_max), max_iterations=50, time_limit=left,
                        xtol=1e-6)
    loc = solve_local(p, local, start=start)
    w = _to_ball(np.asarray(loc.omega, np.float64), float(config.r_max))
    return w, engine.value(root_node, w, True)


def _best_ascent(p: Problem, starts, config: _Settings, engine, root_node, t_start: float,
                 best_w: np.ndarray, best_v: float, clock: Callable[[], float]
                 ) -> tuple[np.ndarray, float, int]:
    """Ascend (:func:`_ascend`) from each of ``starts`` in turn while time is left; the best
    of ``(best_w, best_v)`` and the end points, and the number of ascents run."""
    n = 0
    for s0 in starts:
        got = _ascend(p, s0, config, engine, root_node, t_start, clock)
        if got is None:
            break
        n += 1
        if got[1] > best_v:
            best_w, best_v = got
    return best_w, best_v, n


def _multistart(problem: Problem, config: _Settings, engine, root_node, t_start: float,
                clock: Callable[[], float]) -> tuple[np.ndarray, float, int]:
    """The multistart heuristic (see :class:`~cm_bnb_ros.core.search.bnb.BnBConfig`):
    ``(omega, objective, evaluations)`` of its best point, a point of the ball valued on
    all events (``-inf`` if none ran, e.g. no time was left for it)."""
    if _time_left(config, t_start, clock) <= 0:
        return np.zeros(3), -math.inf, 0
    sub = _subsample(problem, int(config.multistart_events))
    # The ascents run with the times centred on the window (t_ref "middle"): the same
    # constant-omega model, with every event moving at most half as far, so the basins are
    # wider. Their end points are valued, and the best is polished, on ``problem`` itself.
    mid = 0.0 if problem.t_offset > 0 else 0.5 * (float(problem.t.max()) + float(problem.t.min()))
    if mid != 0.0:  # a window-start problem (a "middle" one is left as it is)
        sub = Problem(camera=sub.camera, bearings=sub.bearings,
                      t=np.ascontiguousarray(sub.t - mid), n_total=sub.n_total,
                      t_offset=sub.t_offset + mid)
    starts = _grid_starts(sub, config, problem.n_events,
                          lambda: _time_left(config, t_start, clock))
    best_w, best_v, n_obj = _best_ascent(sub, starts, config, engine, root_node, t_start,
                                         np.zeros(3), -math.inf, clock)
    if math.isfinite(best_v) and (sub.n_events < problem.n_events or mid != 0.0):
        got = _ascend(problem, best_w.copy(), config, engine, root_node, t_start, clock)
        if got is not None:
            n_obj += 1
            if got[1] > best_v:
                best_w, best_v = got
    return best_w, best_v, n_obj


def seed_incumbent(problem: Problem, config: _Settings, engine, root_node, init, t_start: float,
                   *, clock: Callable[[], float] = time.perf_counter
                   ) -> tuple[np.ndarray, float, int]:
    """The BnB's starting incumbent: ``omega = 0``, ``init`` (projected onto the ball), and,
    with ``local_incumbent``, the ascents from them and (with ``multistart``) the
    multistart's best point -- ``(omega, objective, evaluations)``, every candidate a point
    of the ball valued exactly by ``engine.value(root_node, w, True)`` on all events.
    ``t_start``: the solve's start on ``clock`` (seconds; the heuristics' time counts from
    it, see the module docstring).

    Raises:
        InputError: ``init`` is not 3 finite numbers.
    """
    r_max = float(config.r_max)
    best_w = np.zeros(3)
    best = engine.value(root_node, best_w, True)
    n_obj = 1
    if init is not None:
        w0 = np.asarray(init, np.float64).reshape(-1)
        if w0.shape != (3,) or not np.all(np.isfinite(w0)):
            raise InputError(f"init must be 3 finite numbers (rad/s); got {init!r}")
        w0 = _to_ball(w0, r_max)
        v = engine.value(root_node, w0, True)
        n_obj += 1
        if v > best:
            best, best_w = v, w0
    if config.local_incumbent:
        starts = [np.zeros(3)] + ([best_w] if init is not None else [])
        best_w, best, n = _best_ascent(problem, starts, config, engine, root_node, t_start,
                                       best_w, best, clock)
        n_obj += n
        if config.multistart:
            w_ms, v_ms, n_ms = _multistart(problem, config, engine, root_node, t_start, clock)
            n_obj += n_ms
            if v_ms > best:
                best, best_w = v_ms, w_ms
    return best_w, best, n_obj
