"""The overlap envelope of two events' kernels on the pixel lattice (for
:mod:`cm_bnb_ros.core.bounds.pairs`).

Two events at image positions ``a`` and ``b`` overlap on the pixel centres by ``Phi(a, b) =
sum_{z in Z^2} g(|z - a|) g(|z - b|)`` (``g`` the C1 cut Gaussian of
:mod:`cm_bnb_ros.core.model.images`). :func:`pair_overlap_envelope` tabulates a rigorous
non-increasing function of their distance alone that is at least ``Phi``; its proof is in
its docstring.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.model.images import DEFAULT_TRUNCATE, _cut_gaussian, check_kernel, cut_gaussian_constants

__all__ = ["pair_overlap_envelope"]

_SQ_PER_PX = 32  # squares of side 1/32 px for both points
_STEP = 1.0 / 64.0  # table step, in sigmas


@kernel
def _square_gauss_table(sigma, norm, tail, c2, k, q_max):
    """``tab[q + q_max, r + q_max] = g(dist(((q - 1/2) / k, (r - 1/2) / k), Q0))``, ``Q0`` the
    square of side ``1 / k`` centred at the origin (``g`` is non-increasing in distance, so
    this is its maximum over the square)."""
    n = 2 * q_max + 2
    tab = np.zeros((n, n))
    eps = 1.0 / k
    inv_s2 = 1.0 / (sigma * sigma)
    for a in range(n):
        dx = max(abs((a - q_max - 0.5) * eps) - 0.5 * eps, 0.0)
        for b in range(n):
            dy = max(abs((b - q_max - 0.5) * eps) - 0.5 * eps, 0.0)
            tab[a, b] = _cut_gaussian((dx * dx + dy * dy) * inv_s2, norm, tail, c2)
    return tab


@kernel
def _overlap_bins(tab, q_max, k, radius, step, out):
    """``out[b]`` = max of ``sum_z sup_A g(|z - a|) sup_B g(|z - b|)`` over pairs of squares
    (side ``1 / k``: ``A`` over the fundamental triangle ``0 <= a_y <= a_x <= 1/2``, ``B`` at
    every grid offset) whose largest possible ``|a - b|`` falls in bin ``b`` (``floor(. /
    step)``, the last bin taking everything beyond)."""
    eps = 1.0 / k
    na = k // 2
    nb = out.shape[0]
    lat = int(math.ceil(radius + 1.0)) + 1
    diag = eps * math.sqrt(2.0)
    m_max = int(math.ceil((2.0 * radius + diag) / eps)) + 1
    nz = (2 * lat + 1) * (2 * lat + 1)
    zq = np.empty(nz, np.int64)
    zr = np.empty(nz, np.int64)
    ga = np.empty(nz)
    for ia in range(na):
        for ja in range(ia + 1):
            m = 0
            for zx in range(-lat, lat + 1):
                for zy in range(-lat, lat + 1):
                    qa = zx * k - ia
                    ra = zy * k - ja
                    if abs(qa) > q_max or abs(ra) > q_max:
                        continue
                    v = tab[qa + q_max, ra + q_max]
                    if v > 0.0:
                        zq[m] = qa
                        zr[m] = ra
                        ga[m] = v
                        m += 1
            for mx in range(-m_max, m_max + 1):
                for my in range(-m_max, m_max + 1):
                    off = math.sqrt(float(mx * mx + my * my)) * eps
                    if off - diag >= 2.0 * radius:
                        continue
                    u = 0.0
                    for a in range(m):
                        qb = zq[a] - mx
                        rb = zr[a] - my
                        if abs(qb) <= q_max and abs(rb) <= q_max:
                            u += ga[a] * tab[qb + q_max, rb + q_max]
                    b = min(int((off + diag) / step), nb - 1)
                    if u > out[b]:
                        out[b] = u


def pair_overlap_envelope(sigma: float, truncate: float = DEFAULT_TRUNCATE) -> tuple[np.ndarray, float]:
    """Rigorous non-increasing envelope ``T`` of the lattice overlap of two events.

    ``T(delta) >= Phi(a, b) = sum_{z in Z^2} g(|z - a|) g(|z - b|)`` for all ``a, b`` with
    ``|a - b| >= delta``. Proof: a symmetry of the lattice (an integer shift, a reflection of
    an axis, the swap of the axes) applied to both points leaves ``Phi`` and ``|a - b|``
    unchanged, so ``a`` may be taken in the triangle ``0 <= a_y <= a_x <= 1/2``. That
    triangle is covered by squares ``A`` of side ``eps = 1/32`` pixel, and the plane around
    each by squares ``B`` of the same grid; for ``a`` in ``A`` and ``b`` in ``B``, ``g(|z - a|)
    <= g(dist(z, A))`` (non-increasing ``g``), so ``Phi(a, b) <= U(A, B) = sum_z g(dist(z,
    A)) g(dist(z, B))``, and ``|a - b|`` is at most the centres' distance plus ``eps
    sqrt 2``. Entry ``j`` is the maximum of ``U`` over the square pairs whose largest
    distance is at least ``j step``; pairs farther than ``2 R`` apart have ``Phi = 0``.

    Args:
        sigma: kernel bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).

    Returns:
        ``(T, step)``: float64 (n,) read-only table (``T[j]`` for ``delta >= j step``; the
        last entry is 0) and the step, pixels.
    """
    sigma, truncate = check_kernel(sigma, truncate)
    return _envelope(sigma, truncate)


@functools.lru_cache(maxsize=8)
def _envelope(sigma: float, truncate: float) -> tuple[np.ndarray, float]:
    norm, tail, c2 = cut_gaussian_constants(sigma, truncate)
    radius = truncate * sigma
    k = _SQ_PER_PX
    q_max = int(math.ceil((radius + 1.0) * k)) + 2
    tab = _square_gauss_table(sigma, norm, tail, c2, k, q_max)
    step = _STEP * sigma
    bins = np.zeros(int(math.ceil((2.0 * radius + 2.0 * math.sqrt(2.0) / k) / step)) + 2)
    _overlap_bins(tab, q_max, k, radius, step, bins)
    table = np.append(np.maximum.accumulate(bins[::-1])[::-1] * (1.0 + 1e-9), 0.0)
    table.setflags(write=False)
    return table, step
