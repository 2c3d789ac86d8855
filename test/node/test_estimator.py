"""Tests of cm_bnb_ros.node.estimator's TimerGuard (the node's timers behind it)."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from cm_bnb_ros.node.estimator import TimerGuard  # noqa: E402


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_guard_drops_a_burst_of_dispatches():
    """Many dispatches of a due timer in one burst run its callback once."""
    clock, calls = _Clock(), []
    guard = TimerGuard(1.0, lambda: calls.append(clock.now), clock=clock)
    for _ in range(224):  # the burst measured on a 4x replay, 0.5 ms apart
        guard()
        clock.now += 0.0005
    assert calls == [100.0]
    assert guard.dropped == 223


def test_guard_keeps_every_call_a_period_apart():
    """Calls a whole period apart all run, the first one at once."""
    clock, calls = _Clock(), []
    guard = TimerGuard(0.005, lambda: calls.append(clock.now), clock=clock)
    for _ in range(10):
        guard()
        clock.now += 0.005
    assert len(calls) == 10 and guard.dropped == 0


def test_guard_threshold_is_half_the_period():
    """A call just under half a period after the last is dropped, just over it runs."""
    clock, calls = _Clock(), []
    guard = TimerGuard(1.0, lambda: calls.append(clock.now), clock=clock)
    guard()
    clock.now += 0.499
    guard()
    assert len(calls) == 1
    clock.now += 0.002
    guard()
    assert len(calls) == 2
