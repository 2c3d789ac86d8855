"""Property tests (hypothesis) of cm_bnb_ros.core.bounds.continuous: the continuous bound (the
mass-coupled one and the plain one) is valid over the box, exact at a point and a child is
never bounded above its parent; the mass-coupled bound is never looser than the plain one;
the knapsack kernel against a sorting reference; the lattice-mass range; the trivial bound
and the argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bound_cases import CAM, SETTINGS, centres, make_problem, sample_box, windows
from hypothesis import given
from hypothesis import strategies as st

from cm_bnb_ros.core.bounds.continuous import (_KNAPSACK_BINS, ContinuousBounder, _knapsack_sos,
                                               lattice_mass_range, self_energy_max)
from cm_bnb_ros.core.bounds.geometry import _discs_kernel, _discs_partial_kernel
from cm_bnb_ros.core.model.images import continuous_contrast, cut_gaussian
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.errors import InputError


@SETTINGS
@given(p=windows, c=centres, h=st.floats(1e-4, 3.0), seed=st.integers(0, 1000))
def test_continuous_bound_valid_tight_monotone(p, c, h, seed):
    b = ContinuousBounder(p, sigma=1.0)
    ub = b.upper(c, h)
    rng = np.random.default_rng(seed)
    best = max(continuous_contrast(p, w) for w in sample_box(rng, c, h, 15))
    assert ub >= best - 1e-9
    assert b.upper(c, 0.0) == pytest.approx(continuous_contrast(p, c), rel=1e-6, abs=1e-12)
    b1 = ContinuousBounder(p, sigma=1.0, block=1)
    assert b1.upper(c + h / 2, h / 2) <= b1.upper(c, h) + 1e-9


@SETTINGS
@given(p=windows, c=centres, h=st.floats(1e-4, 3.0), seed=st.integers(0, 1000))
def test_plain_bound_valid_tight_monotone_and_mass_bound_never_looser(p, c, h, seed):
    plain = ContinuousBounder(p, sigma=1.0, mass=False)
    ub = plain.upper(c, h)
    rng = np.random.default_rng(seed)
    best = max(continuous_contrast(p, w) for w in sample_box(rng, c, h, 15))
    assert ub >= best - 1e-9
    assert plain.upper(c, 0.0) == pytest.approx(continuous_contrast(p, c), rel=1e-6, abs=1e-12)
    assert ContinuousBounder(p, sigma=1.0).upper(c, h) <= ub + 1e-12


def _knapsack_reference(values: np.ndarray, weights: np.ndarray, budget: float) -> float:
    """Greedy fractional knapsack by sorting: fill the largest values first."""
    acc, left = 0.0, budget
    for j in np.argsort(-values, kind="stable"):
        take = min(weights[j], left)
        acc += take * values[j]
        left -= take
        if left <= 0:
            break
    return acc


@pytest.mark.parametrize("s", [1, 2, 4, 8])
@pytest.mark.parametrize("seed", range(6))
def test_knapsack_kernel_matches_sorting_reference(s, seed):
    rng = np.random.default_rng(seed)
    width, height = 37, 23
    bw, bh = (width + s - 1) // s, (height + s - 1) // s
    hbar = np.zeros(width * height)
    v = rng.exponential(1.0, bw * bh) * (rng.uniform(size=bw * bh) < 0.6)
    if seed == 0:
        v[: bw * bh // 2] = 0.7  # many ties in one bin
    hbar[: bw * bh] = v
    npix = np.array([min(s, height - by * s) * min(s, width - bx * s)
                     for by in range(bh) for bx in range(bw)], np.float64)
    weights = npix * v
    total = float(weights.sum())
    args = (np.empty(_KNAPSACK_BINS), np.empty(_KNAPSACK_BINS), np.empty(width * height),
            np.empty(width * height))
    for frac in (0.0, 0.01, 0.3, 0.77, 0.999):
        got = _knapsack_sos(hbar, width, height, s, frac * total, *args)
        assert got == pytest.approx(_knapsack_reference(v, weights, frac * total), rel=1e-12, abs=1e-12)
    # a budget that does not bind says so (the plain sum of squares is then the optimum)
    assert _knapsack_sos(hbar, width, height, s, 1.01 * total, *args) == -1.0


def test_lattice_mass_and_self_energy_ranges_hold_and_are_tight():
    lo, hi = lattice_mass_range(1.0)
    assert 0.99 < lo <= hi < 1.01
    rng = np.random.default_rng(3)
    z = np.arange(-6, 7, dtype=np.float64)
    zx, zy = np.meshgrid(z, z, indexing="ij")
    for u in rng.uniform(-3, 3, (200, 2)):
        mass = float(cut_gaussian(np.hypot(zx - u[0], zy - u[1])).sum())
        assert lo <= mass <= hi
    e_max = self_energy_max(1.0)
    energies = [float((cut_gaussian(np.hypot(zx - u[0], zy - u[1])) ** 2).sum())
                for u in rng.uniform(-3, 3, (200, 2))]
    assert max(energies) <= e_max < 1.02 * max(energies)
    wide_lo, wide_hi = lattice_mass_range(2.5, samples=51)
    assert wide_lo <= 1.0 <= wide_hi  # a wide kernel's lattice mass is its integral, 1
    with pytest.raises(InputError, match="sigma and truncate"):
        lattice_mass_range(0.0)
    with pytest.raises(InputError, match="samples"):
        lattice_mass_range(1.0, samples=1)
    with pytest.raises(InputError, match="samples"):
        self_energy_max(1.0, samples=True)


def test_mass_bound_is_much_tighter_on_wide_boxes():
    p = make_problem(7, 250, (1.0, -2.0, 0.5))
    c = np.array([1.0, -2.0, 0.5])
    for h, ratio in ((3.0, 0.6), (8.0, 0.3)):  # discs of ~2 and ~5.5 px on this camera
        plain = ContinuousBounder(p, mass=False).parts(c, h)
        coupled = ContinuousBounder(p).parts(c, h)
        assert coupled.upper < ratio * plain.upper
        assert coupled.sos < plain.sos and coupled.mean_lo > 1.5 * plain.mean_lo


def test_unbounded_cone_gives_trivial_bound():
    p = make_problem(1, 50, (0, 0, 0))
    parts = ContinuousBounder(p, sigma=1.0, mass=False).parts(np.zeros(3), 200.0)
    g0 = float(cut_gaussian(0.0))  # the kernel's maximum
    assert g0 == pytest.approx((1 - math.exp(-4.5) * 5.5) / (math.pi * (2 - 31.25 * math.exp(-4.5))))
    assert parts.block == 0 and parts.mean_lo == 0.0
    assert parts.upper == pytest.approx((50 * g0) ** 2)
    assert parts.sos == pytest.approx(CAM.n_pixels * (50 * g0) ** 2)
    # the mass-coupled bound bounds the crossing events apart (A1''), at most N^2 E_max
    coupled = ContinuousBounder(p, sigma=1.0).parts(np.zeros(3), 200.0)
    assert coupled.sos <= 50 ** 2 * self_energy_max(1.0) * (1 + 1e-9)
    assert coupled.sos < 0.01 * parts.sos
    # with no event at t = 0 every cone crosses: exactly the all-pairs cap, no mean term
    t, x, y, _ = synthetic_events(CAM, (0, 0, 0), 50, 0.01, seed=1)
    q = Problem.from_events(t + 0.001, x, y, CAM, t0=0.0)
    every = ContinuousBounder(q, sigma=1.0).parts(np.zeros(3), 2000.0)
    assert every.block == 0 and every.mean_lo == 0.0
    assert every.sos == pytest.approx(q.n_events ** 2 * self_energy_max(1.0), rel=1e-9)


def _long_problem(seed: int, n: int, w, duration: float, t_ref: str) -> Problem:
    """A window of ``duration`` s (long: at large omega some cones reach behind the camera)."""
    t, x, y, _ = synthetic_events(CAM, w, n, duration, n_segments=3, noise_fraction=0.2,
                                  seed=seed)
    return Problem.from_events(t, x, y, CAM, t_ref=t_ref)


long_windows = st.builds(_long_problem, seed=st.integers(0, 10_000), n=st.integers(5, 150),
                         w=st.tuples(*[st.floats(-6, 6)] * 3),
                         duration=st.floats(0.05, 0.3), t_ref=st.sampled_from(["start", "middle"]))


@SETTINGS
@given(p=long_windows, c=st.tuples(*[st.floats(-8, 8)] * 3).map(np.array),
       h=st.floats(0.5, 6.0), seed=st.integers(0, 1000))
def test_bound_with_cones_behind_the_camera_is_valid_and_below_the_trivial_one(p, c, h, seed):
    b = ContinuousBounder(p, sigma=1.0)
    n_bad = _discs_partial_kernel(p.bearings, p.t, c[0], c[1], c[2], math.sqrt(3.0) * h,
                                  CAM.fx, CAM.fy, CAM.cx, CAM.cy, np.empty(p.n_events),
                                  np.empty(p.n_events), np.empty(p.n_events))
    parts = b.parts(c, h)
    rng = np.random.default_rng(seed)
    best = max(continuous_contrast(p, w) for w in sample_box(rng, c, h, 25))
    assert parts.upper >= best - 1e-9
    plain = ContinuousBounder(p, sigma=1.0, mass=False).parts(c, h)
    assert parts.upper <= plain.upper + 1e-9
    if n_bad:  # the plain bound is the trivial one there; the partial one is not worse
        assert plain.block == 0
        assert parts.sos <= p.n_events ** 2 * self_energy_max(1.0) * (1 + 1e-9)


def test_partial_discs_kernel_marks_exactly_the_crossing_cones():
    p = _long_problem(3, 120, (3.0, -2.0, 1.0), 0.25, "start")
    c, h = np.array([8.0, 8.0, 0.0]), 2.0
    x, y, r = (np.empty(p.n_events) for _ in range(3))
    n_bad = _discs_partial_kernel(p.bearings, p.t, c[0], c[1], c[2], math.sqrt(3.0) * h,
                                  CAM.fx, CAM.fy, CAM.cx, CAM.cy, x, y, r)
    assert 0 < n_bad < p.n_events and n_bad == int((r < 0).sum())
    for i in range(p.n_events):  # one event at a time: the global kernel agrees
        one = (np.empty(1), np.empty(1), np.empty(1))
        ok = _discs_kernel(p.bearings[i:i + 1], p.t[i:i + 1], c[0], c[1], c[2],
                           math.sqrt(3.0) * h, CAM.fx, CAM.fy, CAM.cx, CAM.cy, *one)
        assert ok == (r[i] >= 0)
        if ok:
            assert (one[0][0], one[1][0], one[2][0]) == (x[i], y[i], r[i])


def test_few_crossing_cones_keep_most_of_the_bound():
    # the same box: with the crossing events bounded apart, the bound is far below both
    # the trivial one and the all-pairs cap
    p = _long_problem(3, 120, (3.0, -2.0, 1.0), 0.25, "start")
    c, h = np.array([8.0, 8.0, 0.0]), 0.5  # one cone of 120 crosses
    coupled = ContinuousBounder(p).parts(c, h)
    plain = ContinuousBounder(p, mass=False).parts(c, h)
    assert plain.block == 0 and coupled.block > 0
    assert coupled.sos < 0.2 * p.n_events ** 2 * self_energy_max(1.0)
    assert coupled.sos < 1e-3 * plain.sos


def test_continuous_bounder_rejects_bad_arguments():
    p = make_problem(1, 20, (0, 0, 0))
    with pytest.raises(InputError, match="sigma and truncate"):
        ContinuousBounder(p, sigma=0.0)
    with pytest.raises(InputError, match="sigma and truncate"):
        ContinuousBounder(p, truncate=math.inf)
    with pytest.raises(InputError, match="block must be"):
        ContinuousBounder(p, block=True)
    with pytest.raises(InputError, match="mass must be True or False"):
        ContinuousBounder(p, mass="yes")
    with pytest.raises(InputError, match="box centre"):
        ContinuousBounder(p).upper([0, 0, math.nan], 1.0)


def _bound_kernel_reference(x, y, r, width, height, l_min, l_max, e_max, radius=3.0):
    """Plain numpy (s = 1) of ``_continuous_bound_kernel``: (Sbar, sum of the evaluated
    (39) sums, M_lo, M_hi, excess); events with r < 0 are left out."""
    hbar = np.zeros((height, width))
    lo_sum = m_lo = m_hi = excess = 0.0
    px, py = np.meshgrid(np.arange(width), np.arange(height))
    for cx, cy, ri in zip(x, y, r):
        if ri < 0:
            continue
        reach = ri + radius
        d = np.hypot(px - cx, py - cy)
        box = ((px >= math.ceil(cx - reach)) & (px <= math.floor(cx + reach))
               & (py >= math.ceil(cy - reach)) & (py <= math.floor(cy + reach)))
        if not box.any():
            continue
        near = box & (d - ri <= radius)
        v = np.where(near, cut_gaussian(np.maximum(d - ri, 0.0)), 0.0)
        hbar += v
        up, sq = float(v.sum()), float((v ** 2).sum())
        m_hi += min(up, l_max)
        excess += max(sq - e_max, 0.0)
        interior = cx - reach > -1 and cx + reach < width and cy - reach > -1 and cy + reach < height
        if interior and l_min > 0 and ri > 0.05:
            m_lo += l_min
            continue
        lo = (float(np.where(box & (d + ri <= radius), cut_gaussian(d + ri), 0.0).sum())
              if ri < radius else 0.0)
        lo_sum += lo
        m_lo += max(lo, l_min) if interior else lo
    return float((hbar ** 2).sum()), lo_sum, m_lo, m_hi, excess


@pytest.mark.parametrize("mass", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bound_kernel_matches_numpy_reference(seed, mass):
    from cm_bnb_ros.core.bounds.continuous import _continuous_bound_kernel
    from cm_bnb_ros.core.model.images import cut_gaussian_constants

    rng = np.random.default_rng(seed)
    n, w, hgt = 40, 20, 14
    x, y = rng.uniform(-4, w + 3, n), rng.uniform(-4, hgt + 3, n)
    r = rng.choice([0.0, 0.01, 0.04, 0.06, 0.3, 1.5, 4.0], n)
    r[rng.random(n) < 0.15] = -1.0  # bounded apart
    (l_min, l_max), e_max = ((lattice_mass_range(1.0), self_energy_max(1.0)) if mass
                             else ((0.0, math.inf), math.inf))
    norm, tail, c2 = cut_gaussian_constants(1.0, 3.0)
    got = _continuous_bound_kernel(x, y, r, 1.0, 3.0, norm, tail, c2, w, hgt, 1,
                                   np.zeros(w * hgt), l_min, l_max, e_max)
    want = _bound_kernel_reference(x, y, r, w, hgt, l_min, l_max, e_max)
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
