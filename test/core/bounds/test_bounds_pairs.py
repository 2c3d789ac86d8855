"""Tests of cm_bnb_ros.core.bounds.pairs, the pair-coupled bound of the continuous image's
sum of squares: the bound holds over the box (hypothesis, dense samples); the proof's
relative-displacement remainder at sampled omegas (the envelope and the warp's derivatives
have their own tests: test_pair_envelope, test_warp_hessian); the kernel against a plain
numpy reference (one flow cell per tile); a finer flow search never raises it; far pairs
outside the search cost little; it is far tighter than the per-event bounds on mid-size
boxes; the argument checks; and in the branch-and-bound the certificate stays valid with
it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bound_cases import SETTINGS, bnb_config, centres, make_problem, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st
from test_bounds_taylor import _derivative_bounds
from test_warp_hessian import _hessians, _motion, _third_order

from cm_bnb_ros.core.search.bnb import solve_bnb
from cm_bnb_ros.core.bounds.continuous import ContinuousBounder, self_energy_max
from cm_bnb_ros.core.bounds.pairs import _Q_MIN, PairBounder
from cm_bnb_ros.core.model.images import continuous_contrast, continuous_image
from cm_bnb_ros.core.bounds.pair_envelope import pair_overlap_envelope
from cm_bnb_ros.core.result import Status
from cm_bnb_ros.errors import ConfigError, InputError


def _sos(p, w) -> float:
    return float(np.sum(continuous_image(p, w) ** 2))


@SETTINGS
@given(p=windows, c=centres, h=st.floats(1e-4, 1.5), seed=st.integers(0, 1000),
       tile=st.sampled_from([4, 8, 16]))
def test_pair_bound_holds_over_the_box(p, c, h, seed, tile):
    ub = PairBounder(p, tile=tile).sos(c, h)
    rng = np.random.default_rng(seed)
    pts = sample_box(rng, c, h, 25)
    faces = c + h * np.clip(rng.uniform(-1.5, 1.5, (12, 3)), -1, 1)
    best = max(_sos(p, w) for w in np.vstack([pts, faces]))
    assert ub >= best * (1 - 1e-12) - 1e-12


def _pair_remainder(h, b, ci, hess, i, k, skip_below: float = 0.0) -> np.ndarray:
    """The proof's pair remainder min(q_ik, 1.5 h^2 (b_i + b_k)) (P2, P2'), pixels, from the
    events' b_i, c_i and Hessians; where 1.5 h^2 (b_i + b_k) <= ``skip_below`` that alone
    (as the kernel does below ``_Q_MIN``)."""
    dh = np.abs(hess[i] - hess[k]).sum((2, 3))
    q = 0.5 * h * h * np.hypot(dh[:, 0], dh[:, 1]) + 0.5 * math.sqrt(3) * h ** 3 * (ci[i] + ci[k])
    old = 1.5 * h * h * (b[i] + b[k])
    return np.where(old > skip_below, np.minimum(q, old), old)


@pytest.mark.parametrize("seed", range(4))
def test_relative_displacement_remainder_holds_at_sampled_omegas(seed):
    """The proof's P2-P3 claim, pair by pair: |D(w)| >= |D + dt J d| - e (any J)."""
    rng = np.random.default_rng(seed)
    p = make_problem(seed, 60, rng.uniform(-5, 5, 3))
    c, h = rng.uniform(-5, 5, 3), [0.05, 0.3, 1.0, 2.0][seed]
    u, jac = _motion(p, c)
    J = rng.normal(size=(2, 3)) * 20
    i, k = np.triu_indices(p.n_events, 1)
    dt = p.t[i] - p.t[k]
    E = jac[i] - jac[k] - dt[:, None, None] * J
    rem = _pair_remainder(h, _derivative_bounds(p, c, h)[1], _third_order(p, c, h), _hessians(p, c), i, k)
    e = h * np.linalg.norm(E, axis=1).sum(1) + rem
    for w in sample_box(rng, c, h, 15):
        uw, _ = _motion(p, w)
        d = w - c
        lhs = np.linalg.norm(uw[i] - uw[k], axis=1)
        rhs = np.linalg.norm(u[i] - u[k] + dt[:, None] * (J @ d), axis=1) - e
        assert np.all(lhs >= rhs - 1e-6)


def _reference_one_cell(p, c, h, tile):
    """Plain numpy reference of the bound with one flow cell per tile (levels = 0)."""
    cam = p.camera
    table, step = pair_overlap_envelope(1.0)
    u, jac = _motion(p, c)
    b, ci, hess = _derivative_bounds(p, c, h)[1], _third_order(p, c, h), _hessians(p, c)
    sq = np.abs(hess).sum((2, 3))
    own = 0.5 * h * h * np.hypot(sq[:, 0], sq[:, 1]) + 0.5 * math.sqrt(3) * h ** 3 * ci
    reach = h * np.linalg.norm(jac, axis=1).sum(1) + np.minimum(1.5 * h * h * b, own)
    R = 3.0
    inside = ((u[:, 0] + reach + R > 0) & (u[:, 0] - reach - R < cam.width - 1)
              & (u[:, 1] + reach + R > 0) & (u[:, 1] - reach - R < cam.height - 1))
    margin, cell = 8, 4
    ncx = (cam.width + 2 * margin + cell - 1) // cell
    ncy = (cam.height + 2 * margin + cell - 1) // cell
    gx = np.clip(np.floor((u[:, 0] + margin) / cell).astype(int), 0, ncx - 1)
    gy = np.clip(np.floor((u[:, 1] + margin) / cell).astype(int), 0, ncy - 1)
    key = np.where(inside, gy * ncx + gx, -1)
    idx = np.flatnonzero(inside)
    order = idx[np.argsort(key[idx], kind="stable")]
    rank = np.full(p.n_events, -1)
    rank[order] = np.arange(order.size)
    tc = tile // cell
    tid = (gy // tc) * ((ncx + tc - 1) // tc) + gx // tc
    total = 0.0
    for t_k in np.unique(tid[idx]):
        mem = idx[tid[idx] == t_k]
        w2 = np.sum(p.t[mem] ** 2)
        J = np.einsum("i,ijk->jk", p.t[mem], jac[mem]) / w2 if w2 > 0 else np.zeros((2, 3))
        vx, vy = h * np.abs(J[0]).sum(), h * np.abs(J[1]).sum()
        s = 0.0
        for i in mem:
            for k in idx:
                if rank[k] <= rank[i]:
                    continue
                D = u[i] - u[k]
                if np.hypot(*D) - reach[i] - reach[k] >= 2 * R:
                    continue
                dt = p.t[i] - p.t[k]
                E = jac[i] - jac[k] - dt * J
                e = h * np.linalg.norm(E, axis=0).sum() + _pair_remainder(h, b, ci, hess, [i], [k], _Q_MIN)[0]
                # the exact minimum of |D + dt v| over the rectangle, less e
                dm = max(math.hypot(max(abs(D[0]) - abs(dt) * vx, 0.0), max(abs(D[1]) - abs(dt) * vy, 0.0))
                         - e, 0.0)
                j = int(dm / step)
                s += table[j] if j < table.size - 1 else 0.0
        total += s
    return inside.sum() * self_energy_max(1.0) + 2 * total


@pytest.mark.parametrize("seed,tile", [(0, 4), (1, 8), (2, 16), (3, 8)])
def test_kernel_matches_the_numpy_reference_with_one_cell(seed, tile):
    rng = np.random.default_rng(20 + seed)
    p = make_problem(seed, 70, rng.uniform(-4, 4, 3))
    c, h = rng.uniform(-4, 4, 3), [0.01, 0.2, 0.6, 1.2][seed]
    got = PairBounder(p, tile=tile, levels=0).sos(c, h)
    assert got == pytest.approx(_reference_one_cell(p, c, h, tile), rel=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_finer_flow_search_never_raises_the_bound(seed):
    rng = np.random.default_rng(30 + seed)
    p = make_problem(seed, 200, rng.uniform(-4, 4, 3))
    c, h = rng.uniform(-4, 4, 3), 0.4
    values = [PairBounder(p, levels=lv, budget=10_000).sos(c, h) for lv in range(5)]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(values, values[1:]))
    assert values[-1] < values[0]


@pytest.mark.parametrize("seed", range(3))
def test_far_pairs_outside_the_search_cost_little_and_keep_the_bound_valid(seed):
    rng = np.random.default_rng(60 + seed)
    p = make_problem(seed, 250, rng.uniform(-4, 4, 3))
    c, h = rng.uniform(-4, 4, 3), [0.1, 0.3, 0.6][seed]
    with_far, without = PairBounder(p), PairBounder(p)
    without._far = 0.0
    a, b = with_far.sos(c, h), without.sos(c, h)
    assert a == pytest.approx(b, rel=0.02) and a != b  # some pairs were far, at a small price
    best = max(_sos(p, w) for w in sample_box(rng, c, h, 30))
    assert a >= best * (1 - 1e-12)


def test_far_tighter_than_the_per_event_bound_on_mid_size_boxes():
    p = make_problem(5, 250, (1.0, -2.0, 0.5))
    c = np.array([1.0, -2.0, 0.5])
    s_true = _sos(p, c)
    for h in (0.5, 1.0):
        pair = PairBounder(p).sos(c, h) - s_true
        mass = ContinuousBounder(p).parts(c, h).sos - s_true
        assert 0 <= pair < 0.5 * mass


def test_cone_reaching_ninety_degrees_gives_inf_and_bad_settings_are_refused():
    p = make_problem(1, 50, (0, 0, 0))
    assert PairBounder(p).sos(np.zeros(3), 500.0) == math.inf
    with pytest.raises(InputError, match="box centre"):
        PairBounder(p).sos([0, 0, math.nan], 1.0)
    with pytest.raises(ConfigError, match="tile must be one of"):
        PairBounder(p, tile=12)
    with pytest.raises(InputError, match="levels must be"):
        PairBounder(p, levels=-1)
    with pytest.raises(InputError, match="budget must be"):
        PairBounder(p, budget=0)
    with pytest.raises(ConfigError, match="pair_radius"):
        bnb_config(r_max=1.0, pair_radius=math.inf)
    with pytest.raises(ConfigError, match="pair_tile"):
        bnb_config(r_max=1.0, pair_tile=3)


def test_bnb_with_the_pair_bound_keeps_a_valid_certificate():
    p = make_problem(3, 150, (1.0, -2.0, 0.5), t_ref="middle")
    r_max = 3.0
    cfg = dict(r_max=r_max, tol=0.0, rel_tol=0.01, objective="continuous", max_iterations=400)
    with_pairs = solve_bnb(p, bnb_config(pair_radius=4.0, **cfg))
    without = solve_bnb(p, bnb_config(**cfg))
    assert with_pairs.extra["pair_bounds"] > 0 and without.extra["pair_bounds"] == 0
    rng = np.random.default_rng(0)
    pts = rng.uniform(-r_max, r_max, (3000, 3))
    pts = pts[np.linalg.norm(pts, axis=1) <= r_max]
    assert max(continuous_contrast(p, w) for w in pts) <= with_pairs.upper_bound
    assert with_pairs.upper_bound >= with_pairs.contrast


def test_a_bound_past_its_deadline_is_abandoned_between_tiles():
    p = make_problem(2, 200, (1.0, -2.0, 0.5))
    c = np.array([1.0, -2.0, 0.5])
    b = PairBounder(p, tile=16)
    full = b.sos(c, 0.5)
    assert b.sos(c, 0.5, deadline=math.inf) == full and b.abandoned == 0
    reads = []

    def clock() -> float:  # past the deadline from its third reading on
        reads.append(1)
        return 0.0 if len(reads) <= 2 else 2.0

    assert b.sos(c, 0.5, deadline=1.0, clock=clock) == math.inf
    assert len(reads) == 3 and b.abandoned == 1  # two tiles bounded, then given up
    assert b.sos(c, 0.5, deadline=1.0, clock=lambda: 0.0) == full  # never late: the same bound


def test_bnb_time_limit_stops_a_pair_bound_after_one_tile(monkeypatch):
    import cm_bnb_ros.core.search.bnb as bnb
    import cm_bnb_ros.core.bounds.pairs as bp

    tiles = []
    kernel = bp._pair_sum_kernel

    def one_tile(*args):  # the real kernel; the clock jumps once the first tile is bounded
        tiles.append(args[-10:-8])  # (k0, k1), before the 8 scratch arrays
        return kernel(*args)

    monkeypatch.setattr(bp, "_pair_sum_kernel", one_tile)
    monkeypatch.setattr(bnb, "_clock", lambda: 1e6 if tiles else 0.0)
    p = make_problem(3, 150, (1.0, -2.0, 0.5), t_ref="middle")
    r_max = 3.0
    res = solve_bnb(p, bnb_config(r_max=r_max, tol=0.0, rel_tol=0.01, objective="continuous",
                                  pair_radius=4.0, time_limit=100.0, max_iterations=400))
    assert res.status is Status.TIME_LIMIT
    assert tiles == [(0, 1)]  # one tile, then the bound was given up
    assert res.extra["pair_bounds"] == 1 and res.extra["pair_bounds_abandoned"] == 1
    rng = np.random.default_rng(1)
    pts = rng.uniform(-r_max, r_max, (3000, 3))
    pts = pts[np.linalg.norm(pts, axis=1) <= r_max]
    assert max(continuous_contrast(p, w) for w in pts) <= res.upper_bound
