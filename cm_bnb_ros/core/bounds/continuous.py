"""Bounds of the continuous-image contrast over a box (CMBnB1; Sec. 3, eqs. 23, 39-40).

A box ``B`` is the cube ``centre + [-half, half]^3`` (rad/s); each event's disc
``D_i = (c_i, r_i)`` holds every position ``u'_i`` it can be warped to by an ``omega`` of
``B`` (:mod:`cm_bnb_ros.core.bounds.geometry`). The image is the C1 cut Gaussian one of
:func:`cm_bnb_ros.core.model.images.continuous_image`, ``H_j = sum_i g(|x_j - u'_i|)``, with ``g``
non-negative and non-increasing in the distance (proved in :mod:`cm_bnb_ros.core.model.images`).

The bound
---------
With ``g`` non-increasing in distance, ``g(|x_j - u'_i|) <= g(max(|x_j - c_i| - r_i, 0))``
(the warped point is in the disc) and ``>= g(|x_j - c_i| + r_i)``. Summing over events
bounds every pixel from above (``Hbar``) and below (``Hlo``); ``H_j >= 0`` gives
``S <= sum_j Hbar_j^2``, and ``mu >= mean_j Hlo_j >= 0``, so
``C = S / P - mu^2 <= sum_j Hbar_j^2 / P - (mean_j Hlo_j)^2`` (A1). At a point box
``r_i = 0`` and both are ``H`` (A2). With blocks, the distance from ``c_i`` to the
rectangle spanned by the block's pixel centres replaces ``|x_j - c_i|`` in ``Hbar`` (a lower
bound on every pixel's distance), and each block contributes ``npix * Hbar_b^2``. If some
event's cone reaches behind the camera, every pixel value is at most ``N g(0)``.

The mass-coupled bound (default, ``mass=True``)
-----------------------------------------------
(A1) lets every event put its upper value ``g(max(d - r, 0))`` on every pixel of its
dilated disc at once, i.e. spend far more than its unit mass. Two facts about the *true*
image couple the events again:

* Lattice mass. For an event at ``u``, its mass on the pixel lattice is
  ``L(u) = sum_{z in Z^2} g(|z - u|)``, a 1-periodic function with
  ``L_min <= L(u) <= L_max`` (:func:`lattice_mass_range`: ``g`` sampled on a grid of
  offsets plus a Lipschitz margin; ``~1 -+ 0.3 %`` for sigma = 1 px). Its mass *in the grid*
  ``m_i = sum_j g(|x_j - u_i|)`` is at most ``min(L_max, up_i)``, with
  ``up_i = sum_j g(max(|x_j - c_i| - r_i, 0))`` its (A1) contribution (per block: ``npix``
  times the block value), and at least ``lo_i = sum_j g(|x_j - c_i| + r_i)`` (the (39)
  terms); when every point of the disc is farther than the kernel's support from the
  grid's outside (``c_i -+ (r_i + c sigma)`` strictly inside ``(-1, width) x (-1, height)``)
  every lattice point the kernel reaches is a pixel, so ``m_i = L(u_i) >= L_min``.
  Hence ``M = sum_j H_j`` lies in ``[M_lo, M_hi]`` with ``M_lo = sum_i max(lo_i, L_min
  [interior])`` and ``M_hi = sum_i min(L_max, up_i)``, and ``mu = M / P >= M_lo / P``.
* Knapsack. ``0 <= H_j <= Hbar_j`` gives ``H_j^2 <= H_j Hbar_j``, so
  ``S <= max {sum_j h_j Hbar_j : 0 <= h_j <= Hbar_j, sum_j h_j <= M_hi}``, a fractional
  knapsack whose optimum fills the largest ``Hbar_j`` first. :func:`_knapsack_sos` bounds
  it without sorting: the values are binned; bins above the cut are filled whole (as the
  greedy does) and the remaining mass is valued at the upper edge of the cut bin, which is
  at least the value of every item left. The result is also capped by ``sum_j Hbar_j^2``.

* Self-energy. ``S = sum_i E_i + sum_j sum_{i != k} g_ij g_kj`` with ``g_ij = g(|x_j -
  u_i|)`` and ``E_i = sum_j g_ij^2``. With ``gbar_ij = g(max(|x_j - c_i| - r_i, 0)) >= g_ij``
  the cross terms are at most ``sum_j (Hbar_j^2 - sum_i gbar_ij^2)``, and ``E_i <=
  min(sq_i, E_max)`` with ``sq_i = sum_j gbar_ij^2`` (per block: ``npix`` times) and
  ``E_max`` the maximum of the lattice sum of ``g^2`` (:func:`self_energy_max`: the grid's
  sum has fewer non-negative terms). So ``S <= Sbar - sum_i max(sq_i - E_max, 0)``: an event
  cannot sit at its best place for every pixel at once.

So ``C <= min(Sbar - excess, K(M_hi)) / P - (M_lo / P)^2`` (A1'; ``M_lo >= sum_j Hlo_j``), each
piece an upper bound of ``S`` or a lower bound of ``mu`` for every ``omega`` of the box.

* Events whose cone reaches behind the camera. Such an event ``k`` (``n_b`` of them, set
  ``K``) may land anywhere or nowhere, but ``0 <= g_kj <= g(0)``, its mass on the grid is
  at most ``L_max`` and its self-energy at most ``E_max``. Split ``H_j = G_j + Q_j`` into
  the other events' part ``G`` and theirs ``Q``. The bound above, over the other events
  alone, gives ``S_G >= sum_j G_j^2`` and ``M_lo`` (``mu >= M_lo / P``, as ``Q >= 0``);
  ``Hbar_max = max_j Hbar_j >= G_j``. Then ``sum_j Q_j^2 = sum_{k, l in K} sum_j g_kj
  g_lj <= n_b^2 E_max`` (Cauchy-Schwarz per pair), ``sum_j G_j Q_j <= Hbar_max sum_k
  sum_j g_kj <= n_b L_max Hbar_max`` and, by Cauchy-Schwarz, ``sum_j G_j Q_j <= sqrt(S_G)
  n_b sqrt(E_max)``. Hence ``S <= S_G + n_b^2 E_max + 2 min(n_b L_max Hbar_max, n_b
  sqrt(S_G E_max))`` (A1''), also capped by the trivial ``P (N g(0))^2`` and by
  ``N^2 E_max`` (the same argument over all pairs). Instead of a trivial bound as soon as
  one cone crosses, a box keeps most of its bound while few do (long windows, large
  ``r_max``). A child's cones are narrower, so fewer of its events cross; the
  branch-and-bound caps a child at its parent's bound all the same. At a
point box ``r_i = 0``: ``up_i = lo_i = m_i <= L_max``, ``sq_i = E_i <= E_max`` and the
knapsack holds all the mass, so the bound is ``C`` again up to rounding (A2; ``M_hi`` is
inflated by a relative 1e-12 against the different summation order). A child box has
smaller discs, hence smaller ``Hbar``, ``up_i`` and ``sq_i`` and larger ``lo_i``, so every
piece is at least as tight (the knapsack optimum shrinks with its caps and budget); the
branch-and-bound also caps a child at its parent's bound.
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.bounds.geometry import (_SQRT3, BatchParts, BoundParts, _auto_block,
                                             _check_block, _check_box, _check_boxes,
                                             _check_threads, _cone_table, _discs_table_kernel,
                                             _map_boxes)
from cm_bnb_ros.core.model.images import (DEFAULT_TRUNCATE, _cut_gaussian, check_kernel,
                                          cut_gaussian, cut_gaussian_constants)
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError

__all__ = ["ContinuousBounder", "lattice_mass_range", "self_energy_max"]


#: Disc radius (pixels) above which the bound takes ``L_min`` for an interior event's mass
#: without evaluating its (39) sum: that sum is then below ``L_min`` (it falls by about the
#: kernel's mean slope, ~1.25 / sigma, per pixel of radius, while ``L_max - L_min`` is
#: ~0.008), and either is a valid lower bound.
_LO_SKIP_RADIUS = 0.05


@kernel
def _continuous_bound_kernel(dx, dy, dr, sigma, radius, norm, tail, c2, width, height, s, hbar,
                             l_min, l_max, e_max):
    """Returns (Sbar, sum of Hlo over pixels (those (39) sums it evaluates: all with
    ``l_min == 0``), M_lo, M_hi, self excess) (module docstring;
    ``l_min``, ``l_max`` the lattice-mass range, ``e_max`` the self-energy maximum) of the
    events with ``dr >= 0`` (the others are left out).
    ``hbar`` float64 scratch >= blocks, left holding the block values ``Hbar_b``."""
    bw = (width + s - 1) // s
    bh = (height + s - 1) // s
    hbar[: bw * bh] = 0.0
    inv_s2 = 1.0 / (sigma * sigma)
    lo_sum = 0.0
    m_lo = 0.0
    m_hi = 0.0
    excess = 0.0
    for i in range(dx.shape[0]):
        cxi = dx[i]
        cyi = dy[i]
        ri = dr[i]
        if ri < 0.0:
            continue  # an event bounded apart (its cone reaches behind the camera)
        reach = ri + radius
        x0 = max(0, int(math.ceil(cxi - reach)))
        x1 = min(width - 1, int(math.floor(cxi + reach)))
        y0 = max(0, int(math.ceil(cyi - reach)))
        y1 = min(height - 1, int(math.floor(cyi + reach)))
        if x0 > x1 or y0 > y1:
            continue
        up = 0.0
        sq = 0.0
        if s == 1:
            for py in range(y0, y1 + 1):
                ddy = py - cyi
                for px in range(x0, x1 + 1):
                    ddx = px - cxi
                    d = math.sqrt(ddx * ddx + ddy * ddy)
                    e = d - ri
                    if e <= radius:
                        if e < 0.0:
                            e = 0.0
                        v = _cut_gaussian(e * e * inv_s2, norm, tail, c2)
                        hbar[py * width + px] += v
                        up += v
                        sq += v * v
        else:
            for by in range(y0 // s, y1 // s + 1):
                ya = by * s
                yb = min(ya + s - 1, height - 1)
                ey = max(ya - cyi, cyi - yb, 0.0)
                for bx in range(x0 // s, x1 // s + 1):
                    xa = bx * s
                    xb = min(xa + s - 1, width - 1)
                    ex = max(xa - cxi, cxi - xb, 0.0)
                    e = math.sqrt(ex * ex + ey * ey) - ri
                    if e <= radius:
                        if e < 0.0:
                            e = 0.0
                        v = _cut_gaussian(e * e * inv_s2, norm, tail, c2)
                        hbar[by * bw + bx] += v
                        npix = (yb - ya + 1) * (xb - xa + 1)
                        up += v * npix
                        sq += v * v * npix
        lo = 0.0
        interior = (cxi - reach > -1.0 and cxi + reach < width and cyi - reach > -1.0
                    and cyi + reach < height)
        if interior and l_min > 0.0 and ri > _LO_SKIP_RADIUS:
            m_lo += l_min  # (39) is below L_min at such radii; L_min is the bound used
            m_hi += min(up, l_max)
            if sq > e_max:
                excess += sq - e_max
            continue
        if ri < radius:  # lower bound (39): pixels with d + r <= radius
            inner = radius - ri
            lx0 = max(0, int(math.ceil(cxi - inner)))
            lx1 = min(width - 1, int(math.floor(cxi + inner)))
            ly0 = max(0, int(math.ceil(cyi - inner)))
            ly1 = min(height - 1, int(math.floor(cyi + inner)))
            for py in range(ly0, ly1 + 1):
                ddy = py - cyi
                for px in range(lx0, lx1 + 1):
                    ddx = px - cxi
                    e = math.sqrt(ddx * ddx + ddy * ddy) + ri
                    if e <= radius:
                        lo += _cut_gaussian(e * e * inv_s2, norm, tail, c2)
        lo_sum += lo
        m_hi += min(up, l_max)
        if sq > e_max:
            excess += sq - e_max
        if interior:
            lo = max(lo, l_min)  # every lattice point the kernel reaches is a pixel
        m_lo += lo
    sos = 0.0
    for by in range(bh):
        nyy = min(s, height - by * s)
        for bx in range(bw):
            nxx = min(s, width - bx * s)
            v = hbar[by * bw + bx]
            sos += nxx * nyy * v * v
    return sos, lo_sum, m_lo, m_hi, excess


@kernel
def _knapsack_sos(hbar, width, height, s, budget, bin_mass, bin_sos, buf_v, buf_w):
    """Maximum of sum_b h_b Hbar_b over 0 <= h <= npix_b Hbar_b, sum h <= budget (module
    docstring): exact greedy, the items binned by value and only the cut bin sorted.
    ``bin_mass``/``bin_sos``: float64 scratch (NB,); ``buf_v``/``buf_w``: float64 scratch
    >= blocks."""
    bw = (width + s - 1) // s
    bh = (height + s - 1) // s
    nb = bin_mass.shape[0]
    vmax = 0.0
    total = 0.0
    for b in range(bw * bh):
        v = hbar[b]
        if v > vmax:
            vmax = v
    if vmax <= 0.0:
        return 0.0
    bin_mass[:] = 0.0
    bin_sos[:] = 0.0
    scale = nb / vmax
    for by in range(bh):
        nyy = min(s, height - by * s)
        for bx in range(bw):
            nxx = min(s, width - bx * s)
            v = hbar[by * bw + bx]
            if v <= 0.0:
                continue
            k = min(int(v * scale), nb - 1)
            w = nxx * nyy * v
            bin_mass[k] += w
            bin_sos[k] += w * v
            total += w
    if total <= budget:
        return -1.0  # the budget does not bind: the plain sum of squares is the optimum
    acc = 0.0
    left = budget
    cut = -1
    for k in range(nb - 1, -1, -1):
        if bin_mass[k] <= left:
            acc += bin_sos[k]
            left -= bin_mass[k]
        else:
            cut = k
            break
    if cut < 0 or left <= 0.0:
        return acc
    m = 0
    for by in range(bh):
        nyy = min(s, height - by * s)
        for bx in range(bw):
            v = hbar[by * bw + bx]
            if v > 0.0 and min(int(v * scale), nb - 1) == cut:
                nxx = min(s, width - bx * s)
                buf_v[m] = v
                buf_w[m] = nxx * nyy * v
                m += 1
    order = np.argsort(-buf_v[:m])
    for a in range(m):
        j = order[a]
        if buf_w[j] <= left:
            acc += buf_w[j] * buf_v[j]
            left -= buf_w[j]
        else:
            acc += left * buf_v[j]
            break
    return acc


def lattice_mass_range(sigma: float, truncate: float = DEFAULT_TRUNCATE,
                       samples: int = 401) -> tuple[float, float]:
    """Rigorous ``(L_min, L_max)`` of the lattice mass ``L(u) = sum_{z in Z^2} g(|z - u|)``.

    ``L`` is 1-periodic and symmetric under ``u_x -> -u_x``, ``u_y -> -u_y`` and the swap
    of the axes, so its range is that over ``u`` in ``[0, 1/2]^2``. It is sampled on a
    ``samples x samples`` grid of that square (spacing ``delta``); every ``u`` of the square
    lies within ``rho = delta / sqrt 2`` of a sample ``u_s``, and there
    ``|L(u) - L(u_s)| <= rho * sum_{z : |z - u_s| < c sigma + rho} max|g'|`` (mean value
    theorem: only lattice points within the support of some point of the segment
    contribute), with ``max|g'| <= norm exp(-1/2) / sigma`` (``|g'(d)| <= norm (d/sigma^2)
    exp(-d^2 / 2 sigma^2)``, whose maximum over ``d`` is at ``d = sigma``). Hence the
    sampled minimum minus and maximum plus that margin.

    Args:
        sigma: kernel bandwidth, pixels (> 0); truncate: the cut, in sigmas (> 0).
        samples: grid points per axis (>= 2).

    Returns:
        ``(L_min, L_max)``, float.
    """
    sigma, truncate, samples = _check_lattice_args(sigma, truncate, samples)
    return _lattice_ranges(sigma, truncate, samples)[0]


def self_energy_max(sigma: float, truncate: float = DEFAULT_TRUNCATE, samples: int = 401) -> float:
    """Rigorous maximum of an event's self-energy ``E(u) = sum_{z in Z^2} g(|z - u|)^2``.

    As :func:`lattice_mass_range`, with ``g^2`` for ``g`` and the slope bound
    ``|d g^2 / dd| = 2 g |g'| <= 2 g(0) max|g'|``. An event's share of the sum of squares
    on the grid, ``sum_j g(|x_j - u|)^2``, is at most ``E(u)`` (fewer, non-negative terms).
    """
    sigma, truncate, samples = _check_lattice_args(sigma, truncate, samples)
    return _lattice_ranges(sigma, truncate, samples)[1][1]


def _check_lattice_args(sigma, truncate, samples) -> tuple[float, float, int]:
    sigma, truncate = check_kernel(sigma, truncate)
    if isinstance(samples, bool) or int(samples) != samples or samples < 2:
        raise InputError(f"samples must be an integer >= 2; got {samples!r}")
    return sigma, truncate, int(samples)


@functools.lru_cache(maxsize=16)
def _lattice_ranges(sigma: float, truncate: float, samples: int
                    ) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((min, max) of sum_z g(|z - u|), (min, max) of sum_z g(|z - u|)^2)`` over all ``u``
    (see lattice_mass_range and self_energy_max), from one pass over the samples."""
    norm, tail, c2 = cut_gaussian_constants(sigma, truncate)
    radius = truncate * sigma
    delta = 0.5 / (samples - 1)
    rho = delta / math.sqrt(2.0)
    grid = np.linspace(0.0, 0.5, samples)
    ux, uy = np.meshgrid(grid, grid, indexing="ij")
    reach = int(math.ceil(radius + rho)) + 1
    lat = np.arange(-reach, reach + 1, dtype=np.float64)
    mass = np.zeros_like(ux)
    energy = np.zeros_like(ux)
    count = np.zeros_like(ux)
    for zx in lat:
        dx2 = (zx - ux) ** 2
        for zy in lat:
            d = np.sqrt(dx2 + (zy - uy) ** 2)
            g = cut_gaussian(d, sigma, truncate)
            mass += g
            energy += g ** 2
            count += d < radius + rho
    slope = norm * math.exp(-0.5) / sigma  # max |g'|
    margin = rho * count * slope
    # |d g^2 / dd| = 2 g |g'| <= 2 g(0) max|g'|
    margin2 = margin * (2.0 * norm * (1.0 - tail * (1.0 + 0.5 * c2)))
    return ((float(np.min(mass - margin)), float(np.max(mass + margin))),
            (float(np.min(energy - margin2)), float(np.max(energy + margin2))))


_KNAPSACK_BINS = 4096


class _Scratch:
    """One thread's working arrays of :class:`ContinuousBounder`: the discs (float64 (N,)
    centres and radii, pixels), the block values ``Hbar`` (float64 (P,)) and the knapsack's
    bins and buffers."""

    def __init__(self, n_events: int, n_pixels: int) -> None:
        self.x, self.y, self.r = np.empty(n_events), np.empty(n_events), np.empty(n_events)
        self.hbar = np.zeros(n_pixels, np.float64)
        self.bins = (np.empty(_KNAPSACK_BINS), np.empty(_KNAPSACK_BINS))
        self.buf = (np.empty(n_pixels), np.empty(n_pixels))


class _Cones:
    """The cone tables (:func:`~cm_bnb_ros.core.bounds.geometry._cone_table`) of a batch's
    half-widths, each computed once and shared (read-only) by the batch's boxes and threads."""

    def __init__(self, t: np.ndarray, halves) -> None:
        self._t = t
        self.tables: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        for h in halves:
            self.get(float(h))

    def get(self, half: float) -> tuple[np.ndarray, np.ndarray]:
        """``(alpha, tan alpha)``, float64 (N,), of the boxes of half-width ``half`` (rad/s)."""
        tab = self.tables.get(half)
        if tab is None:
            n = self._t.shape[0]
            tab = (np.empty(n), np.empty(n))
            _cone_table(self._t, _SQRT3 * half, tab[0], tab[1])
            self.tables[half] = tab
        return tab


class ContinuousBounder:
    """Upper bounds of the continuous-image contrast over boxes (CMBnB1, eqs. 23, 39-40).

    One box (:meth:`parts`, :meth:`upper`) or a batch (:meth:`parts_batch`,
    :meth:`upper_batch`: the cone tables of each half-width computed once for the batch,
    the boxes shared among threads, each with its own scratch); a box's bound is the same
    to the bit either way.

    Args:
        problem: the window.
        sigma: Gaussian bandwidth, pixels.  truncate: kernel support in sigmas.
        block: ``"auto"`` (:func:`~cm_bnb_ros.core.bounds.geometry._auto_block` of the median disc
            radius) or a fixed positive int (pixel blocks for the upper image).
        auto_radius: median disc radius (pixels) up to which ``"auto"`` uses single pixels.
        mass: use the mass-coupled bound (A1') of the module docstring (default); False:
            the plain per-event bound (A1) (the paper's, and the CUDA bounder's).

    Raises:
        InputError: a bad sigma, truncate, block or mass; a bad box in :meth:`parts`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 block: str | int = "auto", auto_radius: float = 1.5, mass: bool = True) -> None:
        check_kernel(sigma, truncate)
        _check_block(block)
        if not isinstance(mass, (bool, np.bool_)):
            raise InputError(f"mass must be True or False; got {mass!r}")
        self.problem = problem
        self.mass = bool(mass)
        self._l_range = lattice_mass_range(sigma, truncate) if self.mass else (0.0, math.inf)
        self._e_max = self_energy_max(sigma, truncate) if self.mass else math.inf
        self.sigma = float(sigma)
        self.radius = float(truncate) * float(sigma)
        self._kernel = cut_gaussian_constants(self.sigma, float(truncate))
        self.block = block
        self.auto_radius = float(auto_radius)
        self._P = float(problem.camera.n_pixels)
        self._lanes: list[_Scratch] = []
        self._lane(0)
        self.evaluations = 0

    def _lane(self, k: int) -> _Scratch:
        """Thread ``k``'s scratch (made on first use; call from the calling thread only)."""
        while len(self._lanes) <= k:
            self._lanes.append(_Scratch(self.problem.n_events, self.problem.camera.n_pixels))
        return self._lanes[k]

    def contrast_bound(self, sos: float, mean_lo: float) -> float:
        """The contrast bound from a bound ``sos`` of ``S = sum_j H_j^2`` over a box and a
        lower bound ``mean_lo >= 0`` of the mean pixel value ``mu`` there:
        ``C = S / P - mu^2 <= sos / P - mean_lo^2`` (P pixels)."""
        return sos / self._P - mean_lo * mean_lo

    def parts(self, centre, half: float) -> BoundParts:
        """Bound pieces of the cube ``centre + [-half, half]^3`` (rad/s)."""
        c, h = _check_box(centre, half)
        self.evaluations += 1
        return self._parts_on(self._lanes[0], c, h, _Cones(self.problem.t, (h,)))

    def upper(self, centre, half: float) -> float:
        """The continuous-contrast upper bound of the cube."""
        return self.parts(centre, half).upper

    def parts_batch(self, centres, halves, threads: int = 1,
                    stop: Callable[[], bool] | None = None) -> BatchParts:
        """Bound pieces of the boxes ``centres[m] + [-halves[m], halves[m]]^3`` (centres
        (M, 3), halves (M,), rad/s), the same as :meth:`parts` of each, on ``threads``
        threads of this process (:func:`~cm_bnb_ros.core.bounds.geometry._map_boxes`;
        ``stop``: read before each box, once True the boxes not started are left NaN,
        block -1).

        Raises:
            InputError: bad boxes or threads.
        """
        c, h = _check_boxes(centres, halves)
        threads = _check_threads(threads)
        m = c.shape[0]
        out = BatchParts(np.full(m, np.nan), np.full(m, np.nan), np.full(m, np.nan),
                         np.full(m, -1, np.int64))
        cones = _Cones(self.problem.t, np.unique(h))
        lanes = [self._lane(k) for k in range(max(1, min(threads, m)))]

        def work(lane: int, k: int) -> None:
            bp = self._parts_on(lanes[lane], c[k], float(h[k]), cones)
            out.upper[k], out.sos[k], out.mean_lo[k], out.block[k] = bp.upper, bp.sos, bp.mean_lo, bp.block

        self.evaluations += _map_boxes(m, threads, work, stop)
        return out

    def upper_batch(self, centres, halves, threads: int = 1,
                    stop: Callable[[], bool] | None = None) -> np.ndarray:
        """float64 (M,): :meth:`upper` of each box (see :meth:`parts_batch`)."""
        return self.parts_batch(centres, halves, threads, stop).upper

    def _parts_on(self, sc: _Scratch, c: np.ndarray, h: float, cones: _Cones) -> BoundParts:
        """:meth:`parts` of one checked box with thread scratch ``sc`` (no counting)."""
        p = self.problem
        cam = p.camera
        norm, tail, c2 = self._kernel
        g0 = norm * (1.0 - tail * (1.0 + 0.5 * c2))  # g(0), the kernel's maximum
        n = p.n_events
        trivial = self._P * (n * g0) ** 2  # every pixel value is at most N g(0); mu >= 0
        alpha, ta = cones.get(h)
        n_bad = _discs_table_kernel(p.bearings, p.t, alpha, ta, c[0], c[1], c[2], cam.fx, cam.fy,
                                    cam.cx, cam.cy, sc.x, sc.y, sc.r, self.mass)
        if n_bad and self.mass:
            return self._partial_parts(sc, n_bad, trivial)
        if n_bad:
            return BoundParts(trivial / self._P, trivial, 0.0, 0)
        sos, lo_sum, s = self._sum_of_squares(sc, 0)
        if self.mass:
            sos = min(sos, n * n * self._e_max * (1.0 + 1e-12))  # (A1''), all pairs
        mean_lo = lo_sum / self._P
        return BoundParts(self.contrast_bound(sos, mean_lo), sos, mean_lo, s)

    def _sum_of_squares(self, sc: _Scratch, n_bad: int) -> tuple[float, float, int]:
        """``(S bound, lower bound of sum_j H_j, block)`` of the events with a disc in the
        filled disc arrays of ``sc`` (all but the ``n_bad`` of radius -1; (A1) or (A1'))."""
        cam = self.problem.camera
        norm, tail, c2 = self._kernel
        radii = sc.r
        if self.block == "auto":
            good = radii[radii >= 0.0] if n_bad else radii
            r_median = float(np.median(good)) if good.size else 0.0
            s = _auto_block(r_median, self.auto_radius)
        else:
            s = int(self.block)
        l_min, l_max = self._l_range
        sos, lo_sum, m_lo, m_hi, excess = _continuous_bound_kernel(
            sc.x, sc.y, radii, self.sigma, self.radius, norm, tail, c2, cam.width,
            cam.height, s, sc.hbar, l_min, l_max, self._e_max)
        if self.mass:
            plain = sos
            sos = plain - excess
            knap = _knapsack_sos(sc.hbar, cam.width, cam.height, s, m_hi * (1.0 + 1e-12),
                                 sc.bins[0], sc.bins[1], sc.buf[0], sc.buf[1])
            if knap >= 0.0:
                sos = min(sos, knap)
            sos = min(max(sos, 0.0), plain)
            lo_sum = m_lo  # >= the plain sum of Hlo: every term is max(lo_i, ...)
        return sos, lo_sum, s

    def _partial_parts(self, sc: _Scratch, n_bad: int, trivial: float) -> BoundParts:
        """(A1'') of the module docstring: ``n_bad`` events' cones reach behind the camera
        (radius -1 in the disc arrays of ``sc``), the others' bound is (A1')."""
        cam = self.problem.camera
        n = self.problem.n_events
        e_max, l_max = self._e_max, self._l_range[1]
        cap = min(trivial, n * n * e_max * (1.0 + 1e-12))
        if n_bad == n:
            return BoundParts(cap / self._P, cap, 0.0, 0)
        s_g, m_lo, s = self._sum_of_squares(sc, n_bad)
        blocks = ((cam.width + s - 1) // s) * ((cam.height + s - 1) // s)
        h_max = float(sc.hbar[:blocks].max())
        cross = n_bad * min(l_max * h_max, math.sqrt(max(s_g, 0.0) * e_max))
        sos = min(cap, (s_g + n_bad * n_bad * e_max + 2.0 * cross) * (1.0 + 1e-12))
        mean_lo = m_lo / self._P
        return BoundParts(self.contrast_bound(sos, mean_lo), sos, mean_lo, s)
