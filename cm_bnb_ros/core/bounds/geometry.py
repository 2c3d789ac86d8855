"""Where can a warped event go over a box of angular velocities? (Sec. 3, eqs. 18-22.)

A box ``B`` is the cube ``centre + [-half, half]^3`` (rad/s). The bounds of
:mod:`cm_bnb_ros.core.bounds.discrete` and :mod:`cm_bnb_ros.core.bounds.continuous` all
start from the disc computed here, which holds
every position an event can be warped to by an ``omega`` of ``B``, and from the pixel
squares such a disc meets. This module also holds what those bounds share: the box check,
the pixel-block size rule and :class:`BoundParts`.

Every bound built on these discs satisfies

* (A1) validity: ``upper(B) >= C(omega)`` for every ``omega`` in ``B``;
* (A2) tightness: ``upper({omega}) == C(omega)`` when ``half == 0``.

Both are checked by property tests (``test/core/test_bounds_discrete.py``,
``test/core/test_bounds_continuous.py``).

The disc of one event (eqs. 18-22)
----------------------------------
Let ``omega_c`` be the box centre and ``d = sqrt(3) * half`` its half diagonal. For any
``omega`` in ``B``, ``|omega t - omega_c t| <= d |t|``. The angle between ``exp([a]x) b`` and
``exp([c]x) b`` is at most the rotation angle of ``exp(-[c]x) exp([a]x)``, which is at most
``|a - c|`` (Hartley & Kahl 2009, Lemma 3.2). So the rotated bearing of event ``i`` lies in
the circular cone of axis ``v_i = exp([omega_c t_i]x) b_i`` and half-angle
``alpha_i = d |t_i|`` (eq. 19-20; ``t_i`` may be negative when the reference time is the
window's middle, see :class:`~cm_bnb_ros.core.model.problem.Problem`).

We project that cone exactly. Let ``theta0`` be the angle between ``v_i`` and the optical
axis, ``T0 = tan(theta0)`` and ``Ta = tan(alpha_i)``. If ``theta0 + alpha_i < pi/2``
(``T0 * Ta < 1``) the cone lies in front of the camera and meets the plane ``z = 1`` in an
ellipse symmetric about the line through the principal point in the direction
``(v_x, v_y)``. Along that line its extreme points are the projections of the cone's
generators at angles ``theta0 -+ alpha`` from the axis, at radial distances
``tan(theta0 -+ alpha)``; hence its centre is at radial distance
``rc = T0 (1 + Ta^2) / (1 - T0^2 Ta^2)`` and its semi-axis along the line is
``A = Ta (1 + T0^2) / (1 - T0^2 Ta^2)``. The other semi-axis is
``Ta sqrt(1 + T0^2) / sqrt(1 - T0^2 Ta^2) = A sqrt(1 - T0^2 Ta^2) / sqrt(1 + T0^2) <= A``,
so the disc of radius ``A`` about the centre contains the ellipse (the paper's disc, eq. 22,
computed here in closed form instead of by the construction of its supplementary A). In
pixels, ``x = fx X + cx``, ``y = fy Y + cy`` maps that disc into the disc of radius
``max(fx, fy) A`` about the mapped centre. The radius is inflated by a relative 1e-9 and an
absolute 1e-9 pixel to absorb floating-point rounding of the warp. If ``T0 Ta >= 1`` the
cone reaches behind the camera: the event may land anywhere (or nowhere). The discrete
bounds and the plain continuous one then give the box a trivial bound; the mass-coupled
continuous bound bounds such events apart (:mod:`cm_bnb_ros.core.bounds.continuous`, from
``_discs_partial_kernel``, which marks them with radius -1).

Pixels and blocks
-----------------
Pixel ``(px, py)`` covers the half-open square ``[px - 0.5, px + 0.5) x [py - 0.5, py + 0.5)``
(see :mod:`cm_bnb_ros.core.model.camera`). A disc *meets* a pixel when the disc and the pixel's
closed square intersect. For large discs the bounds count discs per ``s x s`` block of
pixels instead (valid, coarser, cheaper); :func:`_auto_block` picks ``s`` from a typical
disc radius, and gives ``s = 1`` at small boxes, so (A2) is kept.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.warp import _rotate_one
from cm_bnb_ros.errors import InputError

__all__ = ["Discs", "compute_discs", "BoundParts", "BatchParts"]

_SQRT3 = math.sqrt(3.0)
_REL_INFLATE = 1e-9
_ABS_INFLATE = 1e-9


# ---------------------------------------------------------------------------- kernels
@kernel
def _disc_of(bx, by, bz, ti, wx, wy, wz, half_diag, fx, fy, cx, cy):
    """(ok, centre x, centre y, radius) in pixels of one event's disc for the box with
    centre omega_c = (wx, wy, wz) and half diagonal ``half_diag``; ok is False when the
    cone reaches behind the camera."""
    alpha = half_diag * abs(ti)
    return _disc_at(bx, by, bz, ti, alpha, math.tan(alpha) if alpha < 1.5 else 0.0,
                    wx, wy, wz, fx, fy, cx, cy)


@kernel
def _disc_at(bx, by, bz, ti, alpha, ta, wx, wy, wz, fx, fy, cx, cy):
    """:func:`_disc_of` with the cone's half-angle ``alpha = half_diag |t_i|`` and ``ta =
    tan(alpha)`` given (from :func:`_cone_table`, or :func:`_disc_of` itself; ``ta`` unused
    when ``alpha >= 1.5``): one code for both, so the same disc to the bit."""
    vx, vy, vz = _rotate_one(bx, by, bz, wx * ti, wy * ti, wz * ti)
    nrm = math.sqrt(vx * vx + vy * vy + vz * vz)
    vx /= nrm
    vy /= nrm
    vz /= nrm
    if vz <= 0.0 or alpha >= 1.5:
        return False, 0.0, 0.0, 0.0
    rho = math.sqrt(vx * vx + vy * vy)
    t0 = rho / vz
    den = 1.0 - t0 * t0 * ta * ta
    if den <= 1e-9:
        return False, 0.0, 0.0, 0.0
    rc = t0 * (1.0 + ta * ta) / den
    a = ta * (1.0 + t0 * t0) / den
    ux = vx / rho if rho > 0.0 else 0.0
    uy = vy / rho if rho > 0.0 else 0.0
    return (True, fx * rc * ux + cx, fy * rc * uy + cy,
            max(fx, fy) * a * (1.0 + _REL_INFLATE) + _ABS_INFLATE)


@kernel
def _cone_table(t, half_diag, alpha, ta):
    """The part of every event's disc that a box gives only through its size: the cone's
    half-angle ``alpha_i = half_diag |t_i|`` (rad) and ``tan(alpha_i)`` (0 where ``alpha_i
    >= 1.5``, where the disc is refused), into float64 (N,) ``alpha`` and ``ta``. Shared by
    all the boxes of one half-width in a batch (the children of a parent have one)."""
    for i in range(t.shape[0]):
        a = half_diag * abs(t[i])
        alpha[i] = a
        ta[i] = math.tan(a) if a < 1.5 else 0.0


@kernel
def _discs_table_kernel(bearings, t, alpha, ta, wx, wy, wz, fx, fy, cx, cy, out_x, out_y, out_r,
                        partial):
    """Fill the discs (pixels) of the box with centre ``(wx, wy, wz)`` whose cone table is
    ``alpha``, ``ta`` (:func:`_cone_table`). ``partial`` False: as :func:`_discs_kernel`
    (returns 0 if every cone is in front of the camera, else 1, leaving the rest unset);
    True: as :func:`_discs_partial_kernel` (radius -1 for a crossing cone; returns their
    number)."""
    n_bad = 0
    for i in range(t.shape[0]):
        ok, dxi, dyi, dri = _disc_at(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i],
                                     alpha[i], ta[i], wx, wy, wz, fx, fy, cx, cy)
        if ok:
            out_x[i] = dxi
            out_y[i] = dyi
            out_r[i] = dri
        else:
            n_bad += 1
            if not partial:
                return n_bad
            out_x[i] = 0.0
            out_y[i] = 0.0
            out_r[i] = -1.0
    return n_bad


@kernel
def _discs_kernel(bearings, t, wx, wy, wz, half_diag, fx, fy, cx, cy, out_x, out_y, out_r):
    """Fill disc centres/radii (pixels). Returns False if some cone reaches z <= 0."""
    for i in range(t.shape[0]):
        ok, dxi, dyi, dri = _disc_of(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i],
                                     wx, wy, wz, half_diag, fx, fy, cx, cy)
        if not ok:
            return False
        out_x[i] = dxi
        out_y[i] = dyi
        out_r[i] = dri
    return True


@kernel
def _discs_partial_kernel(bearings, t, wx, wy, wz, half_diag, fx, fy, cx, cy, out_x, out_y,
                          out_r):
    """As :func:`_discs_kernel`, but an event whose cone reaches z <= 0 gets radius -1 (its
    centre unset) and the others their discs. Returns the number of such events."""
    n_bad = 0
    for i in range(t.shape[0]):
        ok, dxi, dyi, dri = _disc_of(bearings[i, 0], bearings[i, 1], bearings[i, 2], t[i],
                                     wx, wy, wz, half_diag, fx, fy, cx, cy)
        if ok:
            out_x[i] = dxi
            out_y[i] = dyi
            out_r[i] = dri
        else:
            out_x[i] = 0.0
            out_y[i] = 0.0
            out_r[i] = -1.0
            n_bad += 1
    return n_bad


@kernel
def _pixel_range(cxi, cyi, ri, width, height):
    """Pixel index ranges [x0, x1] x [y0, y1] whose closed squares meet the disc's
    bounding box, clipped to the image (x0 > x1 when empty)."""
    x0 = max(0, int(math.ceil(cxi - ri - 0.5)))
    x1 = min(width - 1, int(math.floor(cxi + ri + 0.5)))
    y0 = max(0, int(math.ceil(cyi - ri - 0.5)))
    y1 = min(height - 1, int(math.floor(cyi + ri + 0.5)))
    return x0, x1, y0, y1


@kernel
def _meets(px, py, cxi, cyi, r2):
    """Does the closed pixel square of (px, py) meet the closed disc?"""
    dx = max(px - 0.5 - cxi, cxi - px - 0.5, 0.0)
    dy = max(py - 0.5 - cyi, cyi - py - 0.5, 0.0)
    return dx * dx + dy * dy <= r2


# ---------------------------------------------------------------------------- Python API
@dataclass(frozen=True, eq=False)
class Discs:
    """Discs ``D_i(B)`` containing every possible warped position of each event.

    Attributes:
        x, y: float64 (N,) centres, pixels.  r: float64 (N,) radii, pixels.
        bounded: False if some event's cone reaches behind the camera (x, y, r unusable).
    """

    x: np.ndarray
    y: np.ndarray
    r: np.ndarray
    bounded: bool


@dataclass(frozen=True)
class BoundParts:
    """Pieces of the upper bound of a box: ``upper = sos / P - mean_lo**2``.

    Attributes:
        upper: the contrast upper bound.
        sos: upper bound of the sum of squares.
        mean_lo: lower bound of the mean pixel value.
        block: block size used (pixels), 0 for the trivial bound.
    """

    upper: float
    sos: float
    mean_lo: float
    block: int


def _check_box(centre, half) -> tuple[np.ndarray, float]:
    """The box ``centre + [-half, half]^3`` as (float64 (3,) centre, half), rad/s.

    Raises:
        InputError: the centre is not 3 finite numbers, or half is negative / not finite.
    """
    c = np.asarray(centre, np.float64).reshape(-1)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise InputError(f"box centre must be 3 finite numbers (rad/s); got {centre!r}")
    h = float(half)
    if not (h >= 0 and math.isfinite(h)):
        raise InputError(f"box half-width must be finite and >= 0 (rad/s); got {half!r}")
    return c, h


@dataclass(frozen=True)
class BatchParts:
    """:class:`BoundParts` of a batch of ``M`` boxes, as arrays (NaN / -1 for a box left
    unbounded: see :func:`_map_boxes`).

    Attributes:
        upper, sos, mean_lo: float64 (M,), as in :class:`BoundParts`.
        block: int64 (M,), block size used (pixels), 0 for the trivial bound.
    """

    upper: np.ndarray
    sos: np.ndarray
    mean_lo: np.ndarray
    block: np.ndarray

    def __getitem__(self, m: int) -> BoundParts:
        """Box ``m``'s :class:`BoundParts`."""
        return BoundParts(float(self.upper[m]), float(self.sos[m]), float(self.mean_lo[m]),
                          int(self.block[m]))


def _check_boxes(centres, halves) -> tuple[np.ndarray, np.ndarray]:
    """A batch of boxes ``centres[m] + [-halves[m], halves[m]]^3`` as (float64 (M, 3)
    C-contiguous centres, float64 (M,) halves), rad/s.

    Raises:
        InputError: the centres are not an (M, 3) array of finite numbers, the halves not
            M finite numbers >= 0 (naming the first bad box).
    """
    c = np.ascontiguousarray(np.asarray(centres, np.float64))
    h = np.ascontiguousarray(np.asarray(halves, np.float64)).reshape(-1)
    if c.ndim != 2 or c.shape[1] != 3:
        raise InputError(f"box centres must be an (M, 3) array (rad/s); got shape {c.shape}")
    if h.shape[0] != c.shape[0]:
        raise InputError(f"box half-widths must be one per centre ({c.shape[0]}); got {h.shape[0]}")
    bad = np.flatnonzero(~np.all(np.isfinite(c), axis=1))
    if bad.size:
        raise InputError(f"box centre {int(bad[0])} must be 3 finite numbers (rad/s); got {c[bad[0]]!r}")
    bad = np.flatnonzero(~(np.isfinite(h) & (h >= 0)))
    if bad.size:
        raise InputError(f"box half-width {int(bad[0])} must be finite and >= 0 (rad/s); got "
                         f"{h[bad[0]]!r}")
    return c, h


def _check_threads(threads) -> int:
    """``threads`` as an int >= 1 (InputError otherwise)."""
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise InputError(f"threads must be an integer >= 1; got {threads!r}")
    return int(threads)


def _map_boxes(count: int, threads: int, work: Callable[[int, int], None],
               stop: Callable[[], bool] | None = None) -> int:
    """Run ``work(lane, m)`` for the boxes ``m = 0 .. count - 1`` on ``min(threads, count)``
    threads of this process (``lane``: the thread's index, so that ``work`` uses that
    thread's scratch; the kernels release the GIL). Each thread takes the next box not yet
    taken and, if ``stop`` is given, calls ``stop()`` before it: once it returns True no
    box is started any more (those already started finish), so the call returns at most
    one box bound per thread after ``stop`` turns True. One thread: the boxes in order,
    ``stop()`` read once before each (no thread is started).

    Returns:
        The number of boxes done (each ``work`` call that returned); an exception of a
        ``work`` call stops the others and is raised here.
    """
    lanes = max(1, min(int(threads), count))
    if count <= 0:
        return 0
    if lanes == 1:
        done = 0
        for m in range(count):
            if stop is not None and stop():
                break
            work(0, m)
            done += 1
        return done
    lock = threading.Lock()
    state = {"next": 0, "halt": False}
    done = [0] * lanes

    def run(lane: int) -> None:
        while True:
            with lock:
                m = state["next"]
                if state["halt"] or m >= count:
                    return
                if stop is not None and stop():
                    state["halt"] = True
                    return
                state["next"] = m + 1
            try:
                work(lane, m)
            except BaseException:
                with lock:
                    state["halt"] = True
                raise
            done[lane] += 1

    with ThreadPoolExecutor(max_workers=lanes, thread_name_prefix="cm-bnb-bound") as pool:
        futures = [pool.submit(run, k) for k in range(lanes)]
    for f in futures:
        f.result()
    return sum(done)


def _check_block(block) -> None:
    """Raise InputError unless ``block`` is ``"auto"`` or a positive int (pixels)."""
    if block != "auto" and (isinstance(block, bool) or not isinstance(block, int) or block < 1):
        raise InputError(f"block must be 'auto' or a positive int; got {block!r}")


def _auto_block(typical_radius: float, auto_radius: float) -> int:
    """The automatic pixel-block side ``s`` (pixels) for discs of ``typical_radius``.

    ``s = 1`` (single pixels) when ``typical_radius <= auto_radius`` (or is NaN), else the
    largest power of two ``<= typical_radius``. The plain bounders pass the median radius
    of all discs of the box, the incremental discrete one the mean radius of its maybe discs.
    """
    s = 1
    if typical_radius > auto_radius:
        while s * 2 <= typical_radius:
            s *= 2
    return s


def compute_discs(problem: Problem, centre: ArrayLike, half: float) -> Discs:
    """Discs of every event for the cube ``centre + [-half, half]^3`` (rad/s).

    Returns:
        :class:`Discs` with float64 (N,) centres and radii in pixels.

    Raises:
        InputError: a bad box (see :func:`_check_box`).
    """
    c, h = _check_box(centre, half)
    n = problem.n_events
    x, y, r = np.empty(n), np.empty(n), np.empty(n)
    cam = problem.camera
    ok = _discs_kernel(problem.bearings, problem.t, c[0], c[1], c[2], _SQRT3 * h,
                       cam.fx, cam.fy, cam.cx, cam.cy, x, y, r)
    return Discs(x, y, r, bool(ok))
