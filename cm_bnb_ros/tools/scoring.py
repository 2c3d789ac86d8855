"""Scoring estimates against ground truth (ROS-free): the truth as a function of time and
the paper's two errors.

* :class:`AngularVelocityTrack` -- the ground-truth samples
  (:class:`~cm_bnb_ros.io.groundtruth.AngularVelocitySamples`, whose readers it inherits:
  ``AngularVelocityTrack.from_bag_imu(...)`` and the others build a track) as a function
  of time: the value at given times (:meth:`~AngularVelocityTrack.interpolate`, linear)
  and the mean over a window (:meth:`~AngularVelocityTrack.mean_over`, the exact integral
  of the linear interpolant), which is what an estimate of that window is compared with;
* :func:`angular_errors` -- eqs. 42, 43: ``eps = |w_gt - w|`` (the error of the vector)
  and ``phi = ||w_gt| - |w||`` (the error of the angular rate);
* :func:`window_coverage` -- the ground truth's windows, and which have no estimate and
  why.

Used by ``cm-bnb evaluate`` (:mod:`cm_bnb_ros.tools.evaluate`) and the benchmarks.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.groundtruth import AngularVelocitySamples

__all__ = ["AngularVelocityTrack", "angular_errors", "window_coverage"]


def _query_ns(t_ns: npt.ArrayLike) -> np.ndarray:
    a = np.asarray(t_ns)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"query t_ns must be integer nanoseconds (int64), got dtype {a.dtype}; "
                         "convert seconds with np.rint(t_s * 1e9).astype(np.int64)")
    return a.astype(np.int64, copy=False)


class AngularVelocityTrack(AngularVelocitySamples):
    """Ground-truth angular velocity samples as a function of time (see the module
    docstring; fields, validation and builders are
    :class:`~cm_bnb_ros.io.groundtruth.AngularVelocitySamples`')."""

    def interpolate(self, t_ns: npt.ArrayLike, *, clamp: bool = False) -> np.ndarray:
        """Linear interpolation of omega.

        Args:
            t_ns: int (K,) query stamps in ns (or one int).
            clamp: hold the first/last sample outside the track's span instead of NaN.

        Returns:
            float64 (K, 3) rad/s (shape (3,) for a scalar query); NaN rows outside
            ``[t_ns[0], t_ns[-1]]`` unless ``clamp``.

        Raises:
            InputError: non-integer query stamps.
        """
        q = _query_ns(t_ns)
        scalar = q.ndim == 0
        q = q.reshape(-1)
        t0 = self.t_ns[0]
        x = (q - t0).astype(np.float64)
        xp = (self.t_ns - t0).astype(np.float64)
        out = np.empty((q.size, 3), np.float64)
        for k in range(3):
            out[:, k] = np.interp(x, xp, self.omega[:, k])
        if not clamp:
            out[(q < self.t_ns[0]) | (q > self.t_ns[-1])] = np.nan
        return out[0] if scalar else out

    def mean_over(self, start_ns: int, end_ns: int, *, clamp: bool = False) -> np.ndarray:
        """Mean of the linearly interpolated omega over ``[start_ns, end_ns]`` (exact
        trapezoid integral over the samples inside plus the interpolated ends).

        Args:
            start_ns, end_ns: the window, int ns (``end_ns >= start_ns``; equal: the value
                at that time).
            clamp: as in :meth:`interpolate`.

        Returns:
            float64 (3,) rad/s; NaN if the window leaves the track's span (without clamp).

        Raises:
            InputError: ``end_ns < start_ns`` or non-integer stamps.
        """
        for name, v in (("start_ns", start_ns), ("end_ns", end_ns)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"{name} must be integer nanoseconds, got {v!r}")
        a, b = int(start_ns), int(end_ns)
        if b < a:
            raise InputError(f"mean_over: end_ns={b} is before start_ns={a}; pass the window "
                             "start first")
        if a == b:
            return self.interpolate(np.int64(a), clamp=clamp)
        inside = self.t_ns[(self.t_ns > a) & (self.t_ns < b)]
        knots = np.concatenate([[a], inside, [b]]).astype(np.int64)
        vals = self.interpolate(knots, clamp=clamp)
        if np.any(np.isnan(vals)):
            return np.full(3, np.nan)
        dt = np.diff(knots).astype(np.float64)
        integral = (0.5 * (vals[1:] + vals[:-1]) * dt[:, None]).sum(axis=0)
        return integral / float(b - a)


def angular_errors(gt: npt.ArrayLike, omega: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The paper's errors of estimates ``omega`` against the truth ``gt`` (both (K, 3),
    rad/s): ``(eps, phi)``, each (K,) rad/s, ``eps = |gt - omega|`` and
    ``phi = ||gt| - |omega||``."""
    g = np.asarray(gt, np.float64)
    w = np.asarray(omega, np.float64)
    eps = np.linalg.norm(g - w, axis=1)
    phi = np.abs(np.linalg.norm(g, axis=1) - np.linalg.norm(w, axis=1))
    return eps, phi


def window_coverage(records: list, span_ns: tuple[int, int], window_ns: int) -> dict[str, int]:
    """The windows of the ground truth and what the records say of each.

    The windows are the slots of ``window_ns`` aligned to the first record's start, from
    there to the last record's end (the last slot ends there), that lie wholly inside the
    ground truth's ``span_ns``; a record belongs to the slot holding its stamp (a recording whose time
    jumped re-aligns its windows, so near a jump a slot may be counted as missing).

    Args:
        records: per-window records with ``start_ns``, ``end_ns``, ``stamp_ns``, ``omega``
            and ``status`` (a :class:`~cm_bnb_ros.core.result.Status`, or a string for an
            estimate without its report).
        span_ns: the ground truth's ``(first, last)`` sample times, ns.
        window_ns: the window length, ns (> 0).

    Returns:
        ``windows`` (slots), ``estimated`` (a record with a finite omega), ``incomplete``
        (not solved: it lost events), ``skipped``, ``error`` (not solved for those
        reasons), ``missing`` (no record: no events, events lost whole, or a window the
        node dropped or never received).
    """
    out = {"windows": 0, "estimated": 0, "incomplete": 0, "skipped": 0, "error": 0,
           "missing": 0}
    if not records or window_ns <= 0:
        return out
    t0 = min(int(r.start_ns) for r in records)
    t1 = max(int(r.end_ns) for r in records)
    a, b = int(span_ns[0]), int(span_ns[1])
    best: dict[int, str] = {}
    rank = {"estimated": 3, "incomplete": 2, "error": 1, "skipped": 0}
    for r in records:
        k = (int(r.stamp_ns) - t0) // window_ns
        status = str(r.status)
        kind = ("estimated" if status not in ("incomplete", "error", "skipped")
                and np.all(np.isfinite(np.asarray(r.omega, np.float64))) else
                status if status in rank else "error")
        if rank[kind] > rank.get(best.get(k, ""), -1):
            best[k] = kind
    for k in range(-(-(t1 - t0) // window_ns)):
        start, end = t0 + k * window_ns, min(t0 + (k + 1) * window_ns, t1)
        if a <= start and end <= b:  # the last slot ends with the records (a partial one)
            out["windows"] += 1
            out[best.get(k, "missing")] += 1
    return out
