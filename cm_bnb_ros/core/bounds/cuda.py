"""CMBnB1 on a GPU: the continuous bound of many boxes per launch, and the search's engine.

The bound is the plain per-event one of
:class:`~cm_bnb_ros.core.bounds.continuous.ContinuousBounder` (``mass=False``; read its proof
there; the CPU's default mass-coupled bound is not ported yet, so the GPU search is looser):
per event the disc ``(c_i, r_i)`` of :mod:`cm_bnb_ros.core.bounds.geometry` over the box; per pixel
(or ``s x s`` block) ``Hbar_j = sum_i g(max(|x_j - c_i| - r_i, 0))``;
``S <= sum_j npix_j Hbar_j^2``; ``mean_lo = (1/P) sum_j sum_i g(|x_j - c_i| + r_i)``;
``upper = S / P - mean_lo^2``; the trivial ``(N g(0))^2`` where a cone reaches behind the
camera. The block side follows the same rule from the median disc radius (found on the
device from per-box radius brackets; within a relative 1e-12 of a threshold the larger
block is taken, which only loosens the bound), so the bound equals the CPU's up to
floating-point summation order.

The kernel profile ``g`` is a small device function, :data:`PROFILES`: ``"truncated"`` (the
Gaussian ``exp(-d^2 / (2 sigma^2)) / (2 pi sigma^2)`` cut at ``truncate * sigma``) or
``"c1"`` (issue 10's C1 cut Gaussian, zero with zero slope at ``3 sigma``); ``"auto"``
(:func:`kernel_profile`) picks the one :func:`cm_bnb_ros.core.model.images.continuous_contrast`
uses, so the bound always bounds the objective the search values.

Device layout (numba-cuda; the kernels are in :mod:`._cuda_kernels`; ``numba.cuda`` is
imported and they compile at the first use, never at import): the window's bearings (N, 3)
and times (N,) stay on the device; a launch bounds up to ``batch`` boxes (centres (B, 3),
half diagonals (B,)): a radius-statistics kernel over (box, event) pairs (trivial flag,
bracket counts / min / max), a per-box plan kernel (block side), a splat kernel over (box,
event) pairs adding each disc's ``g`` to the box's row of a (batch, P) float64 image with
atomics (and its lower-bound mass), and a reduction kernel (one thread block per box) for
``S`` that clears the rows for the next launch. Candidate incumbents are valued on the
device the same way (warp, splat the exact image, two-pass variance) to screen them; an
incumbent is always valued on the CPU. The device buffers are kept between windows of the
same size (one solve at a time per process).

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

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros.core.bounds._cuda_kernels import (_EV_CHUNK, _MAX_BRACKETS, _block_thresholds,
                                                  _g, _kernels, _profile_args)
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.bounds.geometry import _SQRT3, _check_block
from cm_bnb_ros.core.model.images import DEFAULT_TRUNCATE, check_kernel, continuous_contrast
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import ConfigError, InputError, SolverError

__all__ = ["PROFILES", "CudaConfig", "CudaContinuousBounder", "CudaEngine", "kernel_profile",
           "warm_up"]

#: Kernel profiles of the continuous image (see the module docstring).
PROFILES = ("truncated", "c1")
_OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.float64) * 2.0 - 1.0


@dataclass(frozen=True)
class CudaConfig:
    """Launch settings of the CUDA path.

    Attributes:
        batch: boxes bounded (and candidates valued) per launch, >= 8; the device holds a
            (batch, width * height) float64 image (240x180: 345 kB per box).
        threads: threads per block, a power of two in [1, 1024].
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
    return SimpleNamespace(
        clean=False, img=dev(rows * npix, np.float64), cnt=dev((rows, brackets), np.int32),
        bmax=dev((rows, brackets), np.float64), bmin=dev((rows, brackets), np.float64),
        bad=dev(rows, np.int32), sblk=dev(rows, np.int64), sos=dev(rows, np.float64),
        lo=dev(rows, np.float64), cen=dev((rows, 3), np.float64), hd=dev(rows, np.float64))


class CudaContinuousBounder:
    """The CMBnB1 upper bound of many boxes per launch, and the exact contrast of many
    angular velocities, on the GPU (the bound of
    :class:`~cm_bnb_ros.core.bounds.continuous.ContinuousBounder`; see the module docstring).

    Args:
        problem: the window; its bearings and times are copied to the device once.
        sigma: kernel bandwidth, pixels.  truncate: kernel support in sigmas.
        block: ``"auto"`` (median disc radius rule) or a fixed positive int (pixels).
        auto_radius: median radius (pixels) up to which ``"auto"`` uses single pixels.
        config: :class:`CudaConfig`.

    The device buffers are shared by the bounders of one process (one at a time).

    Raises:
        ConfigError: no usable CUDA device (:func:`cm_bnb_ros.core.bounds.device.resolve_device`).
        InputError: a bad sigma, truncate or block.
        SolverError: ``profile="auto"`` and the CPU image's kernel is not one of
            :data:`PROFILES`.
    """

    def __init__(self, problem: Problem, sigma: float = 1.0, truncate: float = DEFAULT_TRUNCATE,
                 block: str | int = "auto", auto_radius: float = 1.5,
                 config: CudaConfig = CudaConfig()) -> None:
        from cm_bnb_ros.core.bounds.device import resolve_device

        check_kernel(sigma, truncate)
        _check_block(block)
        resolve_device("cuda")
        self.problem = problem
        self.config = config
        self.sigma = float(sigma)
        self.radius = float(truncate) * float(sigma)
        self.profile = kernel_profile(self.sigma, float(truncate)) if config.profile == "auto" \
            else config.profile
        self._g = _profile_args(self.profile, self.sigma, float(truncate))
        #: the kernel's maximum g(0), 1/pixel^2
        self.g0 = float(_g(0.0, *self._g))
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

    def _launch(self, fn, items: int, per_block: bool = False):
        """``fn[blocks, threads]``: enough blocks for ``items`` work items (one block per item
        with ``per_block``), at most ``config.max_blocks``."""
        self.launches += 1
        t = int(self.config.threads)
        blocks = int(items) if per_block else -(-int(items) // t)
        return fn[max(1, min(int(self.config.max_blocks), blocks)), t]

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
        c = np.ascontiguousarray(np.asarray(centres, np.float64))
        h = np.asarray(halves, np.float64).reshape(-1)
        shaped = c.ndim == 2 and c.shape[1] == 3 and h.shape[0] == c.shape[0]
        if not (shaped and np.all(np.isfinite(c)) and np.all(np.isfinite(h)) and np.all(h >= 0)):
            raise InputError(f"boxes must be finite centres (M, 3) and half-widths (M,) >= 0, "
                             f"rad/s; got shapes {np.shape(centres)} and {np.shape(halves)}")
        out = [np.empty(c.shape[0]) for _ in range(3)] + [np.empty(c.shape[0], np.int64)]
        step = int(self.config.batch)
        for a in range(0, c.shape[0], step):
            for o, g in zip(out, self._bound_batch(c[a:a + step], h[a:a + step])):
                o[a:a + g.shape[0]] = g
        return tuple(out)

    def upper_many(self, centres: ArrayLike, halves: ArrayLike) -> np.ndarray:
        """float64 (M,): the continuous-contrast upper bound of each cube (see
        :meth:`parts_many`)."""
        return self.parts_many(centres, halves)[0]

    def _bound_batch(self, c: np.ndarray, h: np.ndarray):
        k, ws, nb, n, P = self._k, self._ws, c.shape[0], self.problem.n_events, self._P
        fx, fy, cx, cy, width, height = self._cam
        ws.clean = False
        dc, dhd = ws.cen[:nb], ws.hd[:nb]
        dc.copy_to_device(c)
        dhd.copy_to_device(_SQRT3 * h)
        pairs = nb * -(-n // _EV_CHUNK)
        self._launch(k.reset, nb)(nb, ws.cnt, ws.bmax, ws.bmin, ws.bad, ws.lo)
        self._launch(k.radius_stats, pairs)(self._bear, self._t, dc, dhd, nb, fx, fy, cx, cy, self._thr,
                                            ws.cnt, ws.bmax, ws.bmin, ws.bad)
        self._launch(k.plan, nb)(nb, n, self._thr, self._pw, self._fixed, ws.cnt, ws.bmax,
                                 ws.bmin, ws.bad, ws.sblk)
        self._launch(k.splat, pairs)(self._bear, self._t, dc, dhd, nb, fx, fy, cx, cy, self.radius,
                                     width, height, *self._g, ws.sblk, ws.img, ws.lo)
        self._launch(k.reduce_sos, nb, True)(nb, width, height, ws.sblk, ws.img, ws.sos)
        sos = ws.sos[:nb].copy_to_host()
        mean_lo = ws.lo[:nb].copy_to_host() / P
        block = ws.sblk[:nb].copy_to_host()
        ws.clean = True  # the reduction has cleared the rows
        upper = sos / P - mean_lo * mean_lo
        bad = block == 0
        if np.any(bad):  # every pixel value is at most N g(0): S <= P (N g0)^2, mu >= 0
            upper[bad] = (n * self.g0) ** 2
            sos[bad] = P * (n * self.g0) ** 2
            mean_lo[bad] = 0.0
        self.evaluations += nb
        return upper, sos, mean_lo, block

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


class CudaEngine:
    """CMBnB1's engine on a GPU: the :class:`~cm_bnb_ros.core.search.engine.Engine` of
    :func:`cm_bnb_ros.core.search.bnb.solve_bnb` with the bounds of
    :class:`CudaContinuousBounder` (``solve_bnb(problem, config, engine=CudaEngine)``).

    Each step of the search expands the ``cuda_config.batch // 8`` boxes of highest upper
    bound (:attr:`batch`): their centres are valued on the device in one launch and the
    best of them, if its device value beats the incumbent, is valued on the CPU
    (:func:`~cm_bnb_ros.core.model.images.continuous_contrast`), so an incumbent, the
    contrast returned and the certificate are always the CPU's; their children are bounded
    in one launch (the clock is read between steps, never inside one). The device bound is
    the plain per-event one: ``config.mass_bound``, ``config.taylor_radius`` and
    ``config.pair_radius`` (the CPU's coupled bounds) are not used here, so the CPU search
    is the tighter one. ``extra``: ``device`` ("cuda"), ``launches`` (kernel launches),
    ``steps`` (batched expansions), ``profile``.

    Args:
        problem: the window.
        config: :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` with ``objective="continuous"``.
        cuda_config: :class:`CudaConfig`.

    Raises:
        InputError: a discrete objective.
        ConfigError: no usable CUDA device.
    """

    def __init__(self, problem: Problem, config, *, cuda_config: CudaConfig = CudaConfig()) -> None:
        if config.objective != "continuous":
            raise InputError(f"the CUDA path bounds the continuous objective only (CMBnB1, "
                             f"objective='continuous'); got objective={config.objective!r}")
        self.problem, self.config = problem, config
        self.bounder = CudaContinuousBounder(problem, sigma=config.sigma, truncate=config.truncate,
                                             config=cuda_config)
        #: boxes expanded per step: their children fill one launch
        self.batch = max(1, int(cuda_config.batch) // 8)
        self.steps = 0

    @property
    def evaluations(self) -> int:
        return self.bounder.evaluations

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

    def children_upper(self, nodes, centres: np.ndarray, halves: np.ndarray, target: float,
                       deadline, timed: bool = True) -> np.ndarray:
        return self.bounder.upper_many(centres, halves)  # one launch: no clock inside

    def extra(self) -> dict:
        return {"device": "cuda", "launches": self.bounder.launches, "steps": self.steps,
                "profile": self.bounder.profile}


def warm_up(cuda_config: CudaConfig = CudaConfig()) -> None:
    """Compile every CUDA kernel (a few boxes and values on a tiny window).

    Raises:
        ConfigError: no usable CUDA device.
    """
    from cm_bnb_ros.core.model.synthetic import synthetic_events

    cam = CameraModel(40.0, 40.0, 15.5, 11.5, 32, 24)
    t, x, y, _p = synthetic_events(cam, (0.5, -0.3, 0.2), 40, 0.01, seed=1)
    b = CudaContinuousBounder(Problem.from_events(t, x, y, cam), config=cuda_config)
    b.upper_many([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.0, 8.0])
    b.contrast_many([[0.0, 0.0, 0.0]])
