"""CMBnB1 on a GPU: the default bounds of many boxes per launch, and the search's engine.

The device computes the CPU engine's bounds
(:class:`~cm_bnb_ros.core.search.engine.ContinuousEngine`, less the CPU-only pair-coupled
bound): read their proofs in :mod:`cm_bnb_ros.core.bounds.continuous` and
:mod:`cm_bnb_ros.core.bounds.taylor`; this docstring says only how the device gets the same
numbers, and where they may differ.

The per-event bounds (:class:`CudaContinuousBounder`)
------------------------------------------------------
Per event the disc ``(c_i, r_i)`` of :mod:`cm_bnb_ros.core.bounds.geometry` over the box
(the CPU's own ``_disc_of``); per pixel (or ``s x s`` block) ``Hbar_j = sum_i g(max(|x_j -
c_i| - r_i, 0))``, added into the box's row of a (batch, P) image with atomics.

* Plain (A1, ``mass=False``, the paper's): ``S <= sum_j npix_j Hbar_j^2``, ``mean_lo =
  (1/P) sum_j sum_i g(|x_j - c_i| + r_i)``, ``upper = S / P - mean_lo^2``; the trivial
  ``(N g(0))^2`` where a cone reaches behind the camera.
* Mass-coupled (A1' and A1'', the default, as ``ContinuousBounder(mass=True)``): the
  events whose cone reaches behind the camera are counted apart (``n_b``); for each other
  event the splat kernel also sums, in the CPU kernel's order, its ``up_i`` and ``sq_i``
  and its (39) sum ``lo_i`` (skipped, ``L_min`` taken, where the CPU skips it), and adds
  per box ``M_lo``, ``M_hi = sum_i min(up_i, L_max)`` and the self excess ``sum_i max(sq_i -
  E_max, 0)``. One thread block per box then sums ``S_plain = sum_j npix_j Hbar_j^2``,
  ``max_j Hbar_j`` and the knapsack bound ``K(M_hi (1 + 1e-12))`` (below); the host
  combines them exactly as ``ContinuousBounder.parts`` does (self-energy, knapsack, the
  clamp to ``[0, S_plain]``, the all-pairs cap ``N^2 E_max``, and (A1'') with ``n_b``).
* The knapsack without sorting. The CPU's ``_knapsack_sos`` returns the optimum ``K`` of
  the fractional knapsack (items: cells of value ``v_b = Hbar_b`` and mass ``npix_b v_b``,
  the largest values first). The device gets it by refining: the cells whose value lies in
  ``[lo, hi]`` (first ``[0, max]``) go into 512 bins by ``q = min(floor((v - lo) 512 / (hi
  - lo)), 511)``. In floating point ``q`` is non-decreasing in ``v`` (a subtraction, a
  product with a positive number and ``floor`` are monotone), so every cell of a higher bin
  has a larger value than every cell of a lower one, and filling whole bins from the top
  while they fit is what the greedy does. The bin where the budget runs out holds exactly
  the cells with value in its ``[min, max]`` (by the same order), so the next level re-bins
  those alone. When ``min == max`` the cells left have one value ``v``, and the mass left
  is worth exactly ``left * v``; after the last level (8; 512^7 > 2^53, so by then a bin
  holds one value) it is valued at the bin's ``max``, at least every value left: the result
  is never below ``K``. So the device's knapsack equals the CPU's up to summation order,
  and the bound stays valid in any case.
* The block side follows the CPU's rule from the median disc radius of the box's good
  events (found on the device from per-box radius brackets; within a relative 1e-12 of a
  threshold the larger block is taken, which only loosens the bound).

So these bounds equal the CPU's up to floating-point summation order (the tests compare
them to 1e-12 relative), except where a float lands exactly on a branch of the CPU kernel
(a pixel at the kernel's cut, an event on the interior test, a radius on the block rule),
where either side's value is a valid bound.

The second-order bound (:class:`CudaTaylorBounder`)
----------------------------------------------------
Per (box, event) pair: the event's warp and derivative bounds at the box centre
(``_expansion_of``, the same operations as ``taylor._event_expansion``), then per pixel
``A_j``, ``G_j`` (3) and ``sum_i K_ij`` added into the box's rows with atomics, as
``taylor._taylor_fields`` sums them; one thread block per box sums the 8 corners' ``F``
terms and the means (``taylor._taylor_corners``) and keeps the largest, inflated by a
relative 1e-12; ``inf`` where some cone reaches pi/2.

The engine (:class:`CudaEngine`) combines them as ``ContinuousEngine.upper`` does: boxes up
to :func:`taylor_half` get the second-order bound, the smallest of them (a quarter of it,
bound finite) that alone, the others also the per-event bound, the smaller kept. Each is
an upper bound of the contrast over the box, so their minimum is one.

The kernel profile ``g`` is a small device function, :data:`PROFILES`: ``"truncated"`` (the
Gaussian ``exp(-d^2 / (2 sigma^2)) / (2 pi sigma^2)`` cut at ``truncate * sigma``) or
``"c1"`` (issue 10's C1 cut Gaussian, zero with zero slope at ``3 sigma``); ``"auto"``
(:func:`kernel_profile`) picks the one :func:`cm_bnb_ros.core.model.images.continuous_contrast`
uses, so the bound always bounds the objective the search values. The mass-coupled and
second-order bounds need ``"c1"`` (their constants are the C1 kernel's).

Device layout (numba-cuda; the kernels are in :mod:`._cuda_kernels`; ``numba.cuda`` is
imported and they compile at the first use, never at import): the window's bearings (N, 3)
and times (N,) stay on the device; a launch bounds up to ``batch`` boxes (centres (B, 3),
half diagonals (B,)): a radius-statistics kernel over (box, event) pairs (bad-cone count,
bracket counts / min / max), a per-box plan kernel (block side), the splat kernel over
(box, event) pairs, and the per-box reduction, which clears the rows for the next launch;
the second-order bound has its own rows (``A``, ``G``, ``sum K``: 5 per pixel), splat and
reduction. Candidate incumbents are valued on the device the same way (warp, splat the
exact image, two-pass variance) to screen them; an incumbent is always valued on the CPU.
The device buffers are kept between windows of the same size (one solve at a time per
process).

:class:`CudaEngine` is the engine (:mod:`cm_bnb_ros.core.search.engine`) that makes
:func:`cm_bnb_ros.core.search.bnb.solve_bnb` (the one driver: same tolerances, limits,
primal heuristics, ball handling, ``min(child, parent)`` bounds and final upper bound)
run on the device, expanding up to ``batch / 8`` best boxes per step instead of one.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros.core.bounds._cuda_kernels import (_EV_CHUNK, _MAX_BRACKETS, _block_thresholds,
                                                  _g, _kernels, _profile_args)
from cm_bnb_ros.core.bounds.continuous import lattice_mass_range, self_energy_max
from cm_bnb_ros.core.bounds.geometry import _SQRT3, BatchParts, _check_block, _check_threads
from cm_bnb_ros.core.bounds.taylor import derivative_envelopes
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.images import (DEFAULT_TRUNCATE, check_kernel, continuous_contrast,
                                          cut_gaussian_constants)
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import ConfigError, InputError, SolverError

__all__ = ["PROFILES", "CudaConfig", "CudaContinuousBounder", "CudaTaylorBounder", "CudaEngine",
           "kernel_profile", "taylor_half", "warm_up"]

#: Kernel profiles of the continuous image (see the module docstring).
PROFILES = ("truncated", "c1")
_OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.float64) * 2.0 - 1.0


@dataclass(frozen=True)
class CudaConfig:
    """Launch settings of the CUDA path.

    Attributes:
        batch: boxes bounded (and candidates valued) per launch, >= 8; the device holds a
            (batch, width * height) float64 image (240x180: 345 kB per box), and five more
            for the second-order bound when the engine uses it (1.7 MB per box).
        threads: threads per block, a power of two in [1, 1024] (the bounds' reductions
            use ~110 registers per thread on sm_90: at most 512 fit one block).
        max_blocks: blocks per launch at most (work items are grid-strided), >= 1.
        profile: ``"auto"`` or one of :data:`PROFILES`.

    Raises:
        ConfigError: a bad value (key: the field name).
    """

    batch: int = 2048
    threads: int = 128
    max_blocks: int = 8192
    profile: str = "auto"

    def __post_init__(self) -> None:
        for key, lo, hi in (("batch", 8, 1 << 24), ("threads", 1, 1024), ("max_blocks", 1, 1 << 31)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ConfigError(f"must be an integer in [{lo}, {hi}]; got {v!r}", key=key)
        if self.threads & (self.threads - 1):
            raise ConfigError(f"must be a power of two; got {self.threads!r}", key="threads")
        if self.profile != "auto" and self.profile not in PROFILES:
            raise ConfigError(f"must be 'auto' or one of {', '.join(PROFILES)}; got {self.profile!r}",
                              key="profile")


def _probe_contrast(profile: str, sigma: float, radius: float, cam: CameraModel) -> float:
    """The contrast a one-event image at (cx, cy) of ``cam`` has with ``profile``."""
    args = _profile_args(profile, sigma, radius / sigma)
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    d2 = (xs - cam.cx) ** 2 + (ys - cam.cy) ** 2
    img = np.zeros(d2.shape)
    for j in zip(*np.nonzero(d2 <= radius * radius)):
        img[j] = _g(float(d2[j]), *args)
    return float(np.mean((img - img.mean()) ** 2))


@functools.lru_cache(maxsize=32)
def kernel_profile(sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE) -> str:
    """Which of :data:`PROFILES` :func:`cm_bnb_ros.core.model.images.continuous_contrast` uses,
    found by valuing a one-event image (pixel distances 0..3 sigma) both ways.

    Raises:
        SolverError: neither profile reproduces it (to 1e-9, relative).
    """
    half = int(math.ceil(truncate * sigma)) + 2
    cam = CameraModel(100.0, 100.0, half + 0.3, half + 0.6, 2 * half + 1, 2 * half + 1)
    p = Problem(camera=cam, bearings=np.array([[0.0, 0.0, 1.0]]), t=np.zeros(1), n_total=1)
    got = continuous_contrast(p, np.zeros(3), sigma, truncate)
    for name in PROFILES:
        want = _probe_contrast(name, sigma, truncate * sigma, cam)
        if abs(got - want) <= 1e-9 * abs(want):
            return name
    raise SolverError(f"the CPU continuous image (sigma={sigma}, truncate={truncate}) uses a kernel "
                      f"that is none of {', '.join(PROFILES)}; the CUDA bounds would not match it")


# ------------------------------------------------------------------------ host side
@functools.lru_cache(maxsize=2)
def _workspace(threads: int, rows: int, npix: int, brackets: int) -> SimpleNamespace:
    """Device buffers for ``rows`` boxes of ``npix`` pixels (see :mod:`._cuda_kernels`), kept
    for the next window of the same size (no re-allocation per window). ``clean``: whether
    ``img`` is known to be all zero (False from a launch's start to its end, so that a
    launch that failed is cleared by the next bounder). One solve at a time per process."""
    dev = _kernels(threads).cuda.device_array
    names = ("sos", "lo", "mlo", "mhi", "exc", "hmax", "knap", "hd")
    per_box = {name: dev(rows, np.float64) for name in names}
    return SimpleNamespace(
        clean=False, img=dev(rows * npix, np.float64), cnt=dev((rows, brackets), np.int32),
        bmax=dev((rows, brackets), np.float64), bmin=dev((rows, brackets), np.float64),
        bad=dev(rows, np.int32), sblk=dev(rows, np.int64), cen=dev((rows, 3), np.float64), **per_box)


@functools.lru_cache(maxsize=1)
def _taylor_workspace(threads: int, rows: int, npix: int) -> SimpleNamespace:
    """The second-order bound's device buffers (``a``, ``g``, ``r``: float64 (rows * npix,),
    (rows * npix * 3,), (rows * npix,), all zero between launches; per box ``bad`` int32,
    ``out`` float64, centres ``cen`` (rows, 3) and half-widths ``hh``), kept as
    :func:`_workspace`'s are."""
    dev = _kernels(threads).cuda.device_array
    return SimpleNamespace(clean=False, a=dev(rows * npix, np.float64), g=dev(rows * npix * 3, np.float64),
                           r=dev(rows * npix, np.float64), bad=dev(rows, np.int32), out=dev(rows, np.float64),
                           cen=dev((rows, 3), np.float64), hh=dev(rows, np.float64))


def _check_boxes(centres: ArrayLike, halves: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The boxes ``centres[m] + [-halves[m], halves[m]]^3`` as float64 (M, 3) and (M,), rad/s.

    Raises:
        InputError: centres not finite (M, 3), halves not finite >= 0 (M,).
    """
    c = np.ascontiguousarray(np.asarray(centres, np.float64))
    h = np.asarray(halves, np.float64).reshape(-1)
    shaped = c.ndim == 2 and c.shape[1] == 3 and h.shape[0] == c.shape[0]
    if not (shaped and np.all(np.isfinite(c)) and np.all(np.isfinite(h)) and np.all(h >= 0)):
        raise InputError(f"boxes must be finite centres (M, 3) and half-widths (M,) >= 0, "
                         f"rad/s; got shapes {np.shape(centres)} and {np.shape(halves)}")
    return c, h


def taylor_half(problem: Problem, taylor_radius: float, sigma: float) -> float:
    """The largest half-width (rad/s) of the boxes that get the second-order bound: those
    whose typical event displacement ``max(fx, fy) * median|t| * sqrt(3) * half`` (pixels)
    is at most ``taylor_radius * sigma`` (0: none), as
    :class:`~cm_bnb_ros.core.search.engine.ContinuousEngine` has it."""
    cam = problem.camera
    typical = (max(cam.fx, cam.fy) * float(np.median(np.abs(problem.t))) * math.sqrt(3.0)
               if problem.n_events else 0.0)  # pixels per rad/s of half-width
    return taylor_radius * sigma / typical if taylor_radius > 0 and typical > 0 else 0.0


class _DeviceBounder:
    """What the device bounders share: the launch shape and the counters."""

    config: CudaConfig
    #: boxes bounded; kernel launches
    evaluations = 0
    launches = 0

    def _launch(self, fn, items: int, per_block: bool = False):
        """``fn[blocks, threads]``: enough blocks for ``items`` work items (one block per item
        with ``per_block``), at most ``config.max_blocks``."""
        self.launches += 1
        t = int(self.config.threads)
        blocks = int(items) if per_block else -(-int(items) // t)
        return fn[max(1, min(int(self.config.max_blocks), blocks)), t]


def _profile_of(config: CudaConfig, sigma: float, truncate: float, need_c1: str) -> str:
    """The profile the bounds use; ``need_c1`` (the bound's name, or ``""``): it must be the
    C1 cut Gaussian, whose constants the bound's proof uses.

    Raises:
        ConfigError: (key ``profile``) another profile where ``need_c1`` asks for c1.
        SolverError: ``"auto"`` and the CPU image's kernel is none of :data:`PROFILES`.
    """
    profile = kernel_profile(sigma, truncate) if config.profile == "auto" else config.profile
    if need_c1 and profile != "c1":
        raise ConfigError(f"must be c1 (or auto) for the {need_c1}, whose constants are those of "
                          f"the C1 cut Gaussian; got {profile!r}", key="profile")
    return profile


class CudaContinuousBounder(_DeviceBounder):
    """The CMBnB1 upper bound of many boxes per launch, and the exact contrast of many
    angular velocities, on the GPU (the bound of
    :class:`~cm_bnb_ros.core.bounds.continuous.ContinuousBounder`; see the module docstring).

    Args:
        problem: the window; its bearings and times are copied to the device once.
        sigma: kernel bandwidth, pixels.  truncate: kernel support in sigmas.
        block: ``"auto"`` (median disc radius rule) or a fixed positive int (pixels).
        auto_radius: median radius (pixels) up to which ``"auto"`` uses single pixels.
        config: :class:`CudaConfig`.
        mass: the mass-coupled bound (A1', default, as the CPU's); False: the plain (A1).

    The device buffers are shared by the bounders of one process (one at a time).

    Raises:
        ConfigError: no usable CUDA device (:func:`cm_bnb_ros.core.bounds.device.resolve_device`);
            ``mass`` with a profile other than c1 (key ``profile``).
        InputError: a bad sigma, truncate, block or mass.
        SolverError: ``profile="auto"`` and the CPU image's kernel is not one of
            :data:`PROFILES`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 block: str | int = "auto", auto_radius: float = 1.5,
                 config: CudaConfig = CudaConfig(), mass: bool = True) -> None:
        from cm_bnb_ros.core.bounds.device import resolve_device

        check_kernel(sigma, truncate)
        _check_block(block)
        if not isinstance(mass, (bool, np.bool_)):
            raise InputError(f"mass must be True or False; got {mass!r}")
        resolve_device("cuda")
        self.problem = problem
        self.config = config
        self.mass = bool(mass)
        self.sigma = float(sigma)
        self.radius = float(truncate) * float(sigma)
        self.profile = _profile_of(config, self.sigma, float(truncate),
                                   "mass-coupled bound (mass=True)" if self.mass else "")
        self._g = _profile_args(self.profile, self.sigma, float(truncate))
        #: the kernel's maximum g(0), 1/pixel^2
        self.g0 = float(_g(0.0, *self._g))
        self._l_range = lattice_mass_range(sigma, truncate) if self.mass else (0.0, math.inf)
        self._e_max = self_energy_max(sigma, truncate) if self.mass else math.inf
        cam = problem.camera
        thr, pw, self._fixed = _block_thresholds(block, auto_radius, cam.width, cam.height)
        if thr.size + 1 > _MAX_BRACKETS:
            raise InputError(f"the {cam.width}x{cam.height} image needs {thr.size + 1} radius "
                             f"brackets; the CUDA kernels hold {_MAX_BRACKETS}")
        #: boxes bounded; candidates valued; kernel launches
        self.evaluations = 0
        self.values = 0
        self.launches = 0
        self._k = k = _kernels(int(config.threads))
        self._P = cam.n_pixels
        self._cam = (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
        rows = int(config.batch)
        to = k.cuda.to_device
        self._bear, self._t = to(problem.bearings), to(problem.t)
        self._thr, self._pw = to(thr), to(pw)
        self._ws = ws = _workspace(int(config.threads), rows, self._P, thr.size + 1)
        if not ws.clean:
            self._launch(k.fill, rows * self._P)(ws.img, rows * self._P, 0.0)
            ws.clean = True

    def parts_many(self, centres: ArrayLike, halves: ArrayLike
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bound pieces of the cubes ``centres[m] + [-halves[m], halves[m]]^3`` (rad/s).

        Args:
            centres: float (M, 3) box centres, rad/s.  halves: float (M,) half-widths, rad/s.

        Returns:
            ``(upper, sos, mean_lo, block)``: float64 (M,) each, block int64 (M,) (0: trivial),
            as :class:`~cm_bnb_ros.core.bounds.geometry.BoundParts` of the CPU bounder.

        Raises:
            InputError: centres not finite (M, 3), halves not finite >= 0 (M,).
        """
        b = self.parts_batch(centres, halves)
        return b.upper, b.sos, b.mean_lo, b.block

    def upper_many(self, centres: ArrayLike, halves: ArrayLike) -> np.ndarray:
        """float64 (M,): the continuous-contrast upper bound of each cube (see
        :meth:`parts_many`)."""
        return self.parts_batch(centres, halves).upper

    def parts_batch(self, centres: ArrayLike, halves: ArrayLike, threads: int = 1,
                    stop: Callable[[], bool] | None = None) -> BatchParts:
        """The batch interface of the CPU's
        :meth:`~cm_bnb_ros.core.bounds.continuous.ContinuousBounder.parts_batch`: the pieces of
        :meth:`parts_many`, one launch per ``config.batch`` boxes. ``threads`` (an int >= 1)
        is the CPU's and unused here (the device's are ``config.threads``); ``stop`` is read
        before each launch: once True the boxes not yet bounded are left NaN, block -1.

        Raises:
            InputError: bad boxes or threads.
        """
        c, h = _check_boxes(centres, halves)
        _check_threads(threads)
        m = c.shape[0]
        out = BatchParts(np.full(m, np.nan), np.full(m, np.nan), np.full(m, np.nan),
                         np.full(m, -1, np.int64))
        step = int(self.config.batch)
        for a in range(0, m, step):
            if stop is not None and stop():
                break
            for o, g in zip((out.upper, out.sos, out.mean_lo, out.block),
                            self._bound_batch(c[a:a + step], h[a:a + step])):
                o[a:a + g.shape[0]] = g
        return out

    def upper_batch(self, centres: ArrayLike, halves: ArrayLike, threads: int = 1,
                    stop: Callable[[], bool] | None = None) -> np.ndarray:
        """float64 (M,): the bounds of :meth:`parts_batch` (NaN: not bounded)."""
        return self.parts_batch(centres, halves, threads, stop).upper

    def _bound_batch(self, c: np.ndarray, h: np.ndarray):
        k, ws, nb, n = self._k, self._ws, c.shape[0], self.problem.n_events
        fx, fy, cx, cy, width, height = self._cam
        mass = int(self.mass)
        ws.clean = False
        dc, dhd = ws.cen[:nb], ws.hd[:nb]
        dc.copy_to_device(c)
        dhd.copy_to_device(_SQRT3 * h)
        pairs = nb * -(-n // _EV_CHUNK)
        self._launch(k.reset, nb)(nb, ws.cnt, ws.bmax, ws.bmin, ws.bad, ws.lo, ws.mlo, ws.mhi, ws.exc)
        self._launch(k.radius_stats, pairs)(self._bear, self._t, dc, dhd, nb, fx, fy, cx, cy, self._thr,
                                            ws.cnt, ws.bmax, ws.bmin, ws.bad)
        self._launch(k.plan, nb)(nb, n, mass, self._thr, self._pw, self._fixed, ws.cnt, ws.bmax,
                                 ws.bmin, ws.bad, ws.sblk)
        self._launch(k.splat, pairs)(self._bear, self._t, dc, dhd, nb, fx, fy, cx, cy, self.radius,
                                     width, height, *self._g, *self._l_range, self._e_max, ws.sblk,
                                     ws.img, ws.lo, ws.mlo, ws.mhi, ws.exc)
        self._launch(k.reduce_bound, nb, True)(nb, width, height, mass, ws.sblk, ws.img, ws.mhi,
                                               ws.sos, ws.hmax, ws.knap)
        got = {name: getattr(ws, name)[:nb].copy_to_host()
               for name in ("sos", "lo", "sblk", "bad", "mlo", "exc", "hmax", "knap")}
        ws.clean = True  # the reduction has cleared the rows
        self.evaluations += nb
        return self._mass_parts(**got) if self.mass else self._plain_parts(**got)

    def _plain_parts(self, sos, lo, sblk, **_):
        """(A1) from the device's sums (the module docstring)."""
        n, P = self.problem.n_events, self._P
        mean_lo = lo / P
        upper = sos / P - mean_lo * mean_lo
        bad = sblk == 0
        if np.any(bad):  # every pixel value is at most N g(0): S <= P (N g0)^2, mu >= 0
            upper[bad] = (n * self.g0) ** 2
            sos[bad] = P * (n * self.g0) ** 2
            mean_lo[bad] = 0.0
        return upper, sos, mean_lo, sblk

    def _mass_parts(self, sos, sblk, bad, mlo, exc, hmax, knap, **_):
        """(A1') and (A1'') from the device's sums, as ContinuousBounder.parts combines its
        kernel's (same operations, in numpy, box by box; the module docstring)."""
        n, P = self.problem.n_events, self._P
        e_max, l_max = self._e_max, self._l_range[1]
        full = n * n * e_max * (1.0 + 1e-12)  # (A1''), all pairs
        cap = min(P * (n * self.g0) ** 2, full)
        plain = sos
        s_g = plain - exc  # self-energy
        s_g = np.where(knap >= 0.0, np.minimum(s_g, knap), s_g)  # knapsack where it binds
        s_g = np.minimum(np.maximum(s_g, 0.0), plain)
        n_bad = bad.astype(np.int64)
        cross = n_bad * np.minimum(l_max * hmax, np.sqrt(np.maximum(s_g, 0.0) * e_max))
        partial = np.minimum(cap, (s_g + n_bad * n_bad * e_max + 2.0 * cross) * (1.0 + 1e-12))
        out = np.where(n_bad > 0, partial, np.minimum(s_g, full))
        mean_lo = mlo / P
        upper = out / P - mean_lo * mean_lo
        block = sblk.copy()
        none = n_bad >= n  # every cone reaches behind the camera
        upper[none], out[none], mean_lo[none], block[none] = cap / P, cap, 0.0, 0
        return upper, out, mean_lo, block

    def contrast_many(self, omegas: ArrayLike) -> np.ndarray:
        """float64 (M,): the continuous contrast (variance over all pixels of the image of
        :func:`~cm_bnb_ros.core.model.images.continuous_image`) at each of ``omegas`` (M, 3),
        rad/s; equal to the CPU's up to summation order.

        Raises:
            InputError: omegas not finite (M, 3).
        """
        w = np.ascontiguousarray(np.asarray(omegas, np.float64))
        if w.ndim != 2 or w.shape[1] != 3 or not np.all(np.isfinite(w)):
            raise InputError(f"omegas must be a finite (M, 3) array (rad/s); got shape {w.shape}")
        k, ws, n, P = self._k, self._ws, self.problem.n_events, self._P
        out = np.empty(w.shape[0])
        ws.clean = False
        step = int(self.config.batch)
        for a in range(0, w.shape[0], step):
            nk = min(step, w.shape[0] - a)
            dw = ws.cen[:nk]
            dw.copy_to_device(w[a:a + nk])
            self._launch(k.value_splat, nk * -(-n // _EV_CHUNK))(self._bear, self._t, dw, nk, *self._cam[:4],
                                                                 self.radius, *self._cam[4:], *self._g,
                                                                 ws.img)
            for second in (0, 1):
                self._launch(k.reduce_moment, nk, True)(nk, P, second, ws.img, ws.sos, ws.lo)
            out[a:a + nk] = ws.lo[:nk].copy_to_host() / P
        ws.clean = True
        self.values += w.shape[0]
        return out


class CudaTaylorBounder(_DeviceBounder):
    """The second-order bound of :class:`~cm_bnb_ros.core.bounds.taylor.TaylorBounder` for
    many boxes per launch on the GPU (read its proof there; the module docstring says how
    the device computes it).

    Args:
        problem: the window; its bearings and times are copied to the device once.
        sigma: kernel bandwidth, pixels.  truncate: kernel support in sigmas.
        config: :class:`CudaConfig` (the profile must be c1 or auto).

    Raises:
        ConfigError: no usable CUDA device; a profile other than c1 (key ``profile``).
        InputError: a bad sigma or truncate.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 config: CudaConfig = CudaConfig()) -> None:
        from cm_bnb_ros.core.bounds.device import resolve_device

        check_kernel(sigma, truncate)
        resolve_device("cuda")
        self.problem = problem
        self.config = config
        self.sigma = float(sigma)
        self.radius = float(truncate) * self.sigma
        _profile_of(config, self.sigma, float(truncate), "second-order bound")
        self._kernel = cut_gaussian_constants(self.sigma, float(truncate))
        phi1, phi2, self._step = derivative_envelopes(self.sigma, float(truncate))
        self.evaluations = 0
        self.launches = 0
        self._k = k = _kernels(int(config.threads))
        cam = problem.camera
        self._P = cam.n_pixels
        self._cam = (cam.fx, cam.fy, cam.cx, cam.cy)
        self._size = (cam.width, cam.height)
        to = k.cuda.to_device
        self._bear, self._t = to(problem.bearings), to(problem.t)
        self._phi1, self._phi2 = to(np.ascontiguousarray(phi1)), to(np.ascontiguousarray(phi2))
        rows = int(config.batch)
        self._ws = ws = _taylor_workspace(int(config.threads), rows, self._P)
        if not ws.clean:
            for arr, size in ((ws.a, rows * self._P), (ws.g, 3 * rows * self._P), (ws.r, rows * self._P)):
                self._launch(k.fill, size)(arr, size, 0.0)
            ws.clean = True

    def upper_many(self, centres: ArrayLike, halves: ArrayLike) -> np.ndarray:
        """float64 (M,): the second-order bound of each cube ``centres[m] + [-halves[m],
        halves[m]]^3`` (rad/s), ``inf`` where some event's cone reaches 90 degrees from the
        optical axis.

        Raises:
            InputError: centres not finite (M, 3), halves not finite >= 0 (M,).
        """
        return self.upper_batch(centres, halves)

    def upper_batch(self, centres: ArrayLike, halves: ArrayLike, threads: int = 1,
                    stop: Callable[[], bool] | None = None) -> np.ndarray:
        """The batch interface of the CPU's
        :meth:`~cm_bnb_ros.core.bounds.taylor.TaylorBounder.upper_batch`: float64 (M,), the
        bounds of :meth:`upper_many`, one launch per ``config.batch`` boxes; ``threads``
        (an int >= 1) is unused here; ``stop`` is read before each launch: once True the
        boxes not yet bounded are left NaN.

        Raises:
            InputError: bad boxes or threads.
        """
        c, h = _check_boxes(centres, halves)
        _check_threads(threads)
        out = np.full(c.shape[0], np.nan)
        k, ws, n = self._k, self._ws, self.problem.n_events
        norm, tail, c2 = self._kernel
        step = int(self.config.batch)
        done = 0
        for a in range(0, c.shape[0], step):
            if stop is not None and stop():
                break
            nb = min(step, c.shape[0] - a)
            ws.clean = False
            dc, dh = ws.cen[:nb], ws.hh[:nb]
            dc.copy_to_device(c[a:a + nb])
            dh.copy_to_device(h[a:a + nb])
            self._launch(k.fill, nb)(ws.bad, nb, 0)
            self._launch(k.taylor_splat, nb * -(-n // _EV_CHUNK))(
                self._bear, self._t, dc, dh, nb, *self._cam, self.sigma, self.radius, norm, tail, c2,
                self._phi1, self._phi2, self._step, *self._size, ws.a, ws.g, ws.r, ws.bad)
            self._launch(k.taylor_reduce, nb, True)(nb, self._P, dh, ws.a, ws.g, ws.r, ws.bad, ws.out)
            out[a:a + nb] = ws.out[:nb].copy_to_host()
            ws.clean = True  # the reduction has cleared the rows
            done += nb
        self.evaluations += done
        return out


class CudaEngine:
    """CMBnB1's engine on a GPU: the :class:`~cm_bnb_ros.core.search.engine.Engine` of
    :func:`cm_bnb_ros.core.search.bnb.solve_bnb` with the bounds of
    :class:`~cm_bnb_ros.core.search.engine.ContinuousEngine` computed on the device
    (``solve_bnb(problem, config, engine=CudaEngine)``).

    Each step of the search expands the ``cuda_config.batch // 8`` boxes of highest upper
    bound (:attr:`batch`): their centres are valued on the device in one launch and the
    best of them, if its device value beats the incumbent, is valued on the CPU
    (:func:`~cm_bnb_ros.core.model.images.continuous_contrast`), so an incumbent, the
    contrast returned and the certificate are always the CPU's; their children are bounded
    in one launch per bound (the clock is read between steps, never inside one). The bound
    of a box is the CPU engine's (module docstring): the mass-coupled bound
    (:class:`CudaContinuousBounder`; ``config.mass_bound=False``: the plain one) and, on
    boxes up to :func:`taylor_half` of ``config.taylor_radius``, the second-order bound
    (:class:`CudaTaylorBounder`), the smaller kept, the second-order one alone on boxes a
    quarter that size where it is finite. ``config.pair_radius`` (the pair-coupled bound)
    is CPU-only: not used here, so with it the CPU's bounds can be the tighter.
    ``extra``: ``device`` ("cuda"), ``launches`` (kernel launches), ``steps`` (batched
    expansions), ``profile``.

    Args:
        problem: the window.
        config: :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` with ``objective="continuous"``.
        cuda_config: :class:`CudaConfig`.

    Raises:
        InputError: a discrete objective.
        ConfigError: no usable CUDA device.
    """

    taylor: CudaTaylorBounder | None = None  # the second-order bound
    _taylor_half = 0.0  # boxes up to this half-width (rad/s) also get it

    def __init__(self, problem: Problem, config, *, cuda_config: CudaConfig = CudaConfig()) -> None:
        if config.objective != "continuous":
            raise InputError(f"the CUDA path bounds the continuous objective only (CMBnB1, "
                             f"objective='continuous'); got objective={config.objective!r}")
        self.problem, self.config = problem, config
        self.bounder = CudaContinuousBounder(problem, sigma=config.sigma, truncate=config.truncate,
                                             config=cuda_config, mass=config.mass_bound)
        half = taylor_half(problem, config.taylor_radius, config.sigma)
        if half > 0:
            self.taylor = CudaTaylorBounder(problem, sigma=config.sigma, truncate=config.truncate,
                                            config=cuda_config)
            self._taylor_half = half
        #: boxes expanded per step: their children fill one launch
        self.batch = max(1, int(cuda_config.batch) // 8)
        self.steps = 0

    @property
    def evaluations(self) -> int:
        return self.bounder.evaluations + (self.taylor.evaluations if self.taylor else 0)

    def root(self):
        return None

    def expand(self, parent, centre: np.ndarray, half: float):
        return None

    def value(self, node, w: np.ndarray, in_box: bool) -> float:
        return continuous_contrast(self.problem, w, self.config.sigma, self.config.truncate)

    def best_point(self, nodes, points: np.ndarray, inside, best: float) -> tuple[int, float, int]:
        self.steps += 1
        vals = self.bounder.contrast_many(points)  # the device screens, the CPU values
        k = int(np.argmax(vals))
        if vals[k] > best:
            return k, self.value(None, points[k], True), len(nodes) + 1
        return k, -math.inf, len(nodes)

    def upper_many(self, centres: ArrayLike, halves: ArrayLike) -> np.ndarray:
        """float64 (M,): the engine's upper bound of each cube ``centres[m] + [-halves[m],
        halves[m]]^3`` (rad/s), as ContinuousEngine.upper gives it box by box (without the
        pair-coupled bound).

        Raises:
            InputError: centres not finite (M, 3), halves not finite >= 0 (M,).
        """
        c, h = _check_boxes(centres, halves)
        ub = np.full(h.shape[0], math.inf)
        need = np.ones(h.shape[0], bool)
        if self.taylor is not None:
            small = h <= self._taylor_half
            if np.any(small):
                ub[small] = self.taylor.upper_many(c[small], h[small])
                # on the smallest boxes the second-order bound alone (far tighter)
                need = ~(small & (h <= 0.25 * self._taylor_half) & np.isfinite(ub))
        if np.any(need):
            ub[need] = np.minimum(ub[need], self.bounder.upper_many(c[need], h[need]))
        return ub

    def children_upper(self, nodes, centres: np.ndarray, halves: np.ndarray, target: float,
                       deadline, timed: bool = True) -> np.ndarray:
        return self.upper_many(centres, halves)  # a launch per bound: no clock inside

    def extra(self) -> dict:
        launches = self.bounder.launches + (self.taylor.launches if self.taylor else 0)
        return {"device": "cuda", "launches": launches, "steps": self.steps,
                "profile": self.bounder.profile}


def warm_up(cuda_config: CudaConfig = CudaConfig()) -> None:
    """Compile every CUDA kernel (a few boxes and values on a tiny window).

    Raises:
        ConfigError: no usable CUDA device.
    """
    from cm_bnb_ros.core.model.synthetic import synthetic_events

    cam = CameraModel(40.0, 40.0, 15.5, 11.5, 32, 24)
    t, x, y, _p = synthetic_events(cam, (0.5, -0.3, 0.2), 40, 0.01, seed=1)
    p = Problem.from_events(t, x, y, cam)
    b = CudaContinuousBounder(p, config=cuda_config)
    b.upper_many([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.0, 8.0])
    b.contrast_many([[0.0, 0.0, 0.0]])
    CudaTaylorBounder(p, config=cuda_config).upper_many([[0.0, 0.0, 0.0]], [1e-3])
