"""Where a window's solve starts: the latest estimates, extrapolated (ROS-free, picklable).

A pool with ``warm_start`` seeds each window's solve (the local methods' start, BnB's
initial incumbent) from the estimates of the windows before it. :class:`WarmStart` keeps
the latest :data:`KEPT` of them, by window index, and :meth:`WarmStart.start_for` turns
them into the start of window ``k``:

* none: None (the solver's zero);
* fewer than two of windows ``k - MAX_AGE .. k - 1`` (:data:`MAX_AGE`; e.g. after dropped
  windows): the latest estimate;
* otherwise the least-squares line through those estimates (each component against the
  window index), at ``k``; moved radially onto the ``r_max`` ball when it falls outside.

Why a line: the windows are consecutive 10 ms spans and the camera's angular velocity is
smooth over a few of them (a constant angular acceleration is a line through the
optima), so the line's value is nearer the next window's optimum than the latest estimate
whenever the motion accelerates. Why three: each estimate carries its window's noise
(``sigma`` per component, ~10 deg/s on 3000 events); at the next window the latest
estimate has ``sigma``, the line through the latest two ``sqrt(5) sigma``, the fitted
line through three ``sqrt(7/3) sigma`` (1.53). Measured (2026-12-25,
bench/results/first_solve.md; the node's first solves, evaluations per window, the
latest estimate -> this start): ``sim_fast_dense`` at 3000 events 4.13 -> 3.43, at 15k
3.96 -> 2.83; ``sim_slow_dense`` (slow motion: the latest estimate is already near) 2.76 ->
2.99 at 3000 and 2.08 -> 2.11 at 15k; the errors against the truth within 0.02 deg/s. A
start is only where an ascent begins: the local methods never return less than the
objective at it and BnB's certificate does not depend on it, so a poor start (a wrong
estimate before it) costs evaluations, never validity.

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

    @property
    def latest_index(self) -> int:
        """The window index of the latest estimate (-1: none)."""
        return self.estimates[-1][0] if self.estimates else -1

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
        near = [(i, w) for i, w in self.estimates if index - MAX_AGE <= i < index]
        start = self.estimates[-1][1]
        if len(near) >= 2:
            xm = sum(i for i, _ in near) / len(near)
            sxx = sum((i - xm) ** 2 for i, _ in near)
            line = []
            for c in range(3):
                ym = sum(w[c] for _, w in near) / len(near)
                slope = sum((i - xm) * (w[c] - ym) for i, w in near) / sxx
                line.append(ym + slope * (index - xm))
            start = tuple(line)
        norm = math.sqrt(sum(v * v for v in start))
        if r_max is not None and norm > r_max:
            start = tuple(v * (r_max / norm) for v in start)
        return start
