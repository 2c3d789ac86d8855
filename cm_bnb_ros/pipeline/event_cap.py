"""An event cap that keeps the first solves within their time (the node's real-time rule).

A window's first solve costs about ``a + b n`` seconds for ``n`` events; ``b`` grows when the
machine is loaded (other processes take the cores). A fixed ``max_events`` that meets the
deadline on an idle machine misses it on a busy one: windows queue, the latency grows and
the pool drops them. :class:`AdaptiveCap` measures the cost per event of the first solves
as they come back (an exponentially weighted mean of ``seconds / n``, over windows that
were subsampled or near the cap: their solve time says what the cap costs) and sets the
cap to what fits ``target_s`` (:data:`CAP_SHARE` of the wall time between windows, per
worker: ``window_s`` live, less in a fast replay; :meth:`AdaptiveCap.pace`):

    ``cap = clamp(target_s / cost, floor, ceiling)``

with ``ceiling`` the configured ``max_events`` and ``floor`` the least it may fall to (a
window is never cut below it: a floor that cannot be met shows as latency, not as a
window of a handful of events). The cap moves at most by ``1 / 2`` down and ``1 / 8`` up per
window, so one slow solve (a page fault, a preemption) does not halve it, and it climbs
back as the load goes away.

Accuracy cost: a window subsampled to ``n`` of its ``N`` events is estimated from a
uniform random subset, and the optimum of a subset's contrast moves with its noise.
Measured on ``bags/sim_slow_dense.mcap`` (~18k events per window; ``cm-bnb estimate
--method gd --start previous``, AVG(eps) against the bag's truth, seed 0): 12.6 deg/s at
3000 events, 15.7 at 2000, 24.6 at 1500, 36.8 at 1000 -- hence the node's floor of 2000.
The subset's draw moves these by about a degree per second: 11.2-12.8 at 3000 over seeds
0-4 (with numpy's ``choice``, the rule before 2026-12-25, 10.7-12.0).

ROS-free and numba-free: the node calls :meth:`AdaptiveCap.arrived` with each window it
cuts and :meth:`AdaptiveCap.observe` with each first solve's result, and gives
:attr:`AdaptiveCap.cap` to its window cutter.
"""

from __future__ import annotations

import math

from cm_bnb_ros.errors import ConfigError

__all__ = ["AdaptiveCap", "CAP_SHARE"]

#: The node's target for a first solve: this share of ``window_s x pool_size`` (the rest is
#: the margin for intake, publishing and the solves' spread).
CAP_SHARE = 0.8

#: Weight of the newest window in the cost mean.
_ALPHA = 0.3
#: Largest change of the cap per window: down (factor) and up (factor).
_DOWN, _UP = 0.5, 1.125
#: Windows with fewer events than this fraction of the cap do not inform the cost (their
#: fixed part dominates).
_NEAR_CAP = 0.5
#: Weight of the newest interval in the mean wall time between windows (:meth:`arrived`).
_PERIOD_WEIGHT = 0.1


class AdaptiveCap:
    """The event cap of the next windows (see the module docstring).

    Args:
        ceiling: the configured cap, events (>= 1).
        floor: the least cap, events (1 <= floor <= ceiling).
        target_s: the first solve's time to fit, s (> 0), until :meth:`pace` or
            :meth:`arrived` says how often windows come.
        workers: the processes solving the first solves (what :meth:`pace` multiplies by).
    """

    def __init__(self, ceiling: int, floor: int, target_s: float, workers: int = 1) -> None:
        for name, v in (("ceiling", ceiling), ("floor", floor)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"must be an integer >= 1; got {v!r}", key=name)
        if floor > ceiling:
            raise ConfigError(f"must be at most the cap max_events ({ceiling}); got {floor}",
                              key="max_events_floor")
        if not (isinstance(target_s, (int, float)) and math.isfinite(target_s) and target_s > 0):
            raise ConfigError(f"must be a positive number of seconds; got {target_s!r}",
                              key="target_s")
        self.ceiling, self.floor, self.target_s = int(ceiling), int(floor), float(target_s)
        self.workers = max(1, int(workers))
        self.cost = math.nan  # s per event, the weighted mean
        self._cap = float(ceiling)
        self.lowest = int(ceiling)  # the least cap set so far (reported)
        # the mean wall time between windows, s (arrived), from the one target_s stands for
        self.period_s = self.target_s / (CAP_SHARE * self.workers)
        self._arrived_at: float | None = None

    def arrived(self, now: float) -> None:
        """A window was cut at ``now`` (``time.monotonic()``, s): the running mean of the
        wall time between windows (the newest interval weighted :data:`_PERIOD_WEIGHT`)
        paces the target (:meth:`pace`)."""
        if self._arrived_at is not None:
            self.period_s += _PERIOD_WEIGHT * (now - self._arrived_at - self.period_s)
            self.pace(self.period_s)
        self._arrived_at = now

    def pace(self, period_s: float) -> None:
        """The windows now arrive every ``period_s`` seconds of wall time (a mean): the
        target becomes :data:`CAP_SHARE` of it per worker, as the node sets it (a replay at
        4x brings a 10 ms window every 2.5 ms). Non-positive or non-finite: ignored."""
        if period_s > 0 and math.isfinite(period_s):
            self.target_s = CAP_SHARE * float(period_s) * self.workers

    @property
    def cap(self) -> int:
        """The cap for the next window, events."""
        return int(self._cap)

    def observe(self, n_events: int, seconds: float) -> int:
        """Take one first solve: ``n_events`` solved in ``seconds``; returns the new cap.

        Results with no events or no time (skipped, failed) change nothing."""
        if n_events <= 0 or not (seconds > 0 and math.isfinite(seconds)):
            return self.cap
        if n_events < _NEAR_CAP * self._cap:
            return self.cap  # a sparse window: says little of what the cap costs
        c = seconds / n_events
        self.cost = c if math.isnan(self.cost) else (1 - _ALPHA) * self.cost + _ALPHA * c
        want = self.target_s / self.cost
        new = min(max(want, self._cap * _DOWN), self._cap * _UP)
        self._cap = min(max(new, float(self.floor)), float(self.ceiling))
        self.lowest = min(self.lowest, self.cap)
        return self.cap
