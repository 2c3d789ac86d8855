"""Where a window's solve starts: the latest estimates, extrapolated (ROS-free, picklable).

A pool with ``warm_start`` seeds each window's solve (the local methods' start, BnB's
initial incumbent) from the estimates of the windows before it. :class:`WarmStart` keeps
the latest :data:`KEPT` of them, by window index, and :meth:`WarmStart.start_for` turns
them into the start of window ``k``:

* none: None (the solver's zero);
* fewer than three of windows ``k - MAX_AGE .. k - 1`` (:data:`MAX_AGE`; e.g. after
  dropped windows): the latest estimate of a window before ``k`` (the latest of all when
  none is before ``k``);
* otherwise the least-squares line through those estimates (each component against the
  window index: mean ``m``, slope ``b``, at the mean index ``i0``), its slope shrunk by
  how far it stands out of the estimates' noise, at ``k``:
  ``m + lam * b * (k - i0)``, ``lam = b^2 / (b^2 + var(b))`` per component, ``var(b)``
  from the fit's residuals (pooled over the three components); moved radially onto the
  ``r_max`` ball when it falls outside.

Why a line: the windows are consecutive 10 ms spans and the camera's angular velocity is
smooth over a few of them (a constant angular acceleration is a line through the
optima), so the line's value is nearer the next window's optimum than the latest estimate
when the motion accelerates. Why shrunk: each estimate carries its window's noise
(``sigma`` per component, ~10 deg/s on 3000 events), which the line carries on
(``sqrt(7/3) sigma`` at the next window from three estimates, against ``sigma`` for the
latest); where the trend does not stand out of that noise (slow motion) ``lam`` goes to 0
and the start is the mean of the three (``sigma / sqrt(3)``), where it does (fast motion)
to 1, the line. Measured (2026-12-25, bench/results/first_solve.md; the node's first
solves, evaluations per window, the latest estimate -> this start): ``sim_fast_dense``
at 3000 events 4.13 -> 3.48, at 15k 3.96 -> 2.83; ``sim_slow_dense`` (slow motion: the
latest estimate is already near) 2.76 -> 2.84 at 3000 and 2.08 -> 2.07 at 15k (the
unshrunk line: 2.99 and 2.11); the errors against the truth within 0.01 deg/s. A start is
only where an ascent begins: the local methods never return less than the objective at
it and BnB's certificate does not depend on it, so a poor start (a wrong estimate before
it) costs evaluations, never validity.

The pool's parent keeps one, updated from the results it records; a worker merges it
with its own (:meth:`WarmStart.merged`: a job queued behind another in its pipe starts
from the estimate of the window just before).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["KEPT", "MAX_AGE", "WarmStart"]

#: How many of the latest estimates are kept (and fitted).
KEPT = 3

#: The oldest estimate fitted for window ``k`` is of window ``k - MAX_AGE`` (40 ms back at
#: 10 ms windows).
MAX_AGE = 4

Estimate = tuple[int, tuple[float, float, float]]


@dataclass(frozen=True)
class WarmStart:
    """The latest :data:`KEPT` estimates, ``((index, (wx, wy, wz)), ...)`` by window index,
    rad/s, oldest first (immutable: each update is a new one)."""

    estimates: tuple[Estimate, ...] = ()

    def with_estimate(self, index: int, omega: Any) -> WarmStart:
        """This with window ``index``'s estimate ``omega`` ((3,) rad/s) added (unless one of
        that window is here; the latest :data:`KEPT` kept)."""
        item = (int(index), tuple(float(v) for v in omega))
        if any(i == item[0] for i, _ in self.estimates):
            return self
        return WarmStart(tuple(sorted(self.estimates + (item,)))[-KEPT:])

    def merged(self, other: WarmStart) -> WarmStart:
        """The latest :data:`KEPT` of both (a window in both: this one's estimate)."""
        out = self
        for index, omega in other.estimates:
            out = out.with_estimate(index, omega)
        return out

    def start_for(self, index: int, r_max: float | None = None) -> tuple[float, float, float] | None:
        """The start of window ``index`` ((3,) rad/s, see the module docstring; None: no
        estimate), inside the ``r_max`` ball (rad/s; None: no ball)."""
        if not self.estimates:
            return None
        earlier = [(i, w) for i, w in self.estimates if i < index] or [self.estimates[-1]]
        near = [(i, w) for i, w in earlier if i >= index - MAX_AGE]
        start = _shrunk_line(near, index) if len(near) >= 3 else earlier[-1][1]
        norm = math.sqrt(sum(v * v for v in start))
        if r_max is not None and norm > r_max:
            start = tuple(v * (r_max / norm) for v in start)
        return start


def _shrunk_line(points: list[Estimate], index: int) -> tuple[float, float, float]:
    """The shrunk least-squares line through ``points`` (three or more ``(index, omega)``
    of distinct windows), at ``index`` (the module docstring)."""
    n = len(points)
    i0 = sum(i for i, _ in points) / n
    sxx = sum((i - i0) ** 2 for i, _ in points)
    means = [sum(w[c] for _, w in points) / n for c in range(3)]
    slopes = [sum((i - i0) * (w[c] - means[c]) for i, w in points) / sxx for c in range(3)]
    rss = sum((w[c] - means[c] - slopes[c] * (i - i0)) ** 2 for i, w in points for c in range(3))
    var_b = rss / (3 * (n - 2)) / sxx
    out = []
    for m, b in zip(means, slopes):
        lam = 1.0 if var_b == 0.0 else b * b / (b * b + var_b)
        out.append(m + lam * b * (index - i0))
    return tuple(out)
