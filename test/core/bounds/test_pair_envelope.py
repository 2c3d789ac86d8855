"""The pair-coupled bound's overlap envelope (core/bounds/pair_envelope.py) against brute-force
lattice sums: at least the overlap everywhere, non-increasing, zero from 2R, tight near 0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cm_bnb_ros.core.model.images import cut_gaussian
from cm_bnb_ros.core.bounds.pair_envelope import pair_overlap_envelope
from cm_bnb_ros.errors import InputError


def _phi(a, b, sigma=1.0) -> float:
    """Brute-force lattice overlap sum_z g(|z - a|) g(|z - b|)."""
    z = np.arange(-12, 13)
    zx, zy = np.meshgrid(z, z, indexing="ij")
    ga = cut_gaussian(np.hypot(zx - a[0], zy - a[1]), sigma)
    gb = cut_gaussian(np.hypot(zx - b[0], zy - b[1]), sigma)
    return float(np.sum(ga * gb))


@pytest.mark.parametrize("sigma", [1.0, 0.7])
def test_overlap_envelope_bounds_the_lattice_overlap_and_does_not_increase(sigma):
    table, step = pair_overlap_envelope(sigma)
    assert np.all(np.diff(table) <= 0) and table[-1] == 0.0
    rng = np.random.default_rng(1)
    worst_gap = math.inf
    for _ in range(3000):
        a = rng.uniform(-2, 2, 2)
        d = rng.uniform(0, 6.2 * sigma) if rng.random() < 0.9 else rng.uniform(0, 0.2)
        th = rng.uniform(0, 2 * math.pi)
        b = a + d * np.array([math.cos(th), math.sin(th)])
        k = min(int(d / step), table.size - 1)
        phi = _phi(a, b, sigma)
        assert table[k] >= phi, (a, b, d)
        if d < 0.3 * sigma:
            worst_gap = min(worst_gap, table[k] - phi)
    # tight to a few per cent near the origin (a looser table would still be valid)
    assert worst_gap <= 0.06 * table[0]
    # no overlap from 2R = 6 sigma (plus the squares' diagonals)
    assert table[int((6.0 * sigma + 2 * math.sqrt(2) / 32) / step) + 1] == 0.0
    with pytest.raises(InputError, match="sigma and truncate"):
        pair_overlap_envelope(-1.0)
