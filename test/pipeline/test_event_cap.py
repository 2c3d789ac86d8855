"""The node's adaptive event cap (cm_bnb_ros.pipeline.event_cap)."""

from __future__ import annotations

import math

import pytest

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.pipeline.event_cap import CAP_SHARE, AdaptiveCap


def run(cap: AdaptiveCap, cost, windows: int = 60) -> list[int]:
    """Feed ``windows`` solves of a machine whose solve of n events takes ``cost(n)`` s."""
    caps = []
    for _ in range(windows):
        n = cap.cap
        cap.observe(n, cost(n))
        caps.append(cap.cap)
    return caps


def test_an_idle_machine_keeps_the_configured_cap():
    cap = AdaptiveCap(3000, 1000, 0.006)
    assert run(cap, lambda n: 0.0005 + 1e-6 * n)[-1] == 3000  # 3.5 ms for 3000: fits


def test_a_loaded_machine_lowers_the_cap_until_the_solves_fit_then_it_recovers():
    cap = AdaptiveCap(3000, 1000, 0.006)
    slow = lambda n: 0.0005 + 4e-6 * n  # noqa: E731 - four times slower: 12.5 ms for 3000
    caps = run(cap, slow)
    assert caps[0] < 3000 and caps[0] >= 1500  # at most halved per window
    assert 1000 <= caps[-1] < 1600 and slow(caps[-1]) <= 0.006 * 1.05  # fits the target
    assert cap.lowest == min(caps)
    back = run(cap, lambda n: 0.0005 + 1e-6 * n)
    assert back[-1] == 3000 and all(b <= a * 1.125 + 1 for a, b in zip([caps[-1]] + back, back))


def test_the_floor_holds_where_nothing_fits():
    cap = AdaptiveCap(3000, 1200, 0.006)
    assert run(cap, lambda n: 0.05)[-1] == 1200


def test_sparse_and_unsolved_windows_change_nothing():
    cap = AdaptiveCap(3000, 1000, 0.006)
    assert cap.observe(200, 0.05) == 3000  # a sparse window: its fixed cost dominates
    assert cap.observe(0, 0.0) == 3000 and cap.observe(3000, math.nan) == 3000
    assert math.isnan(cap.cost)


@pytest.mark.parametrize("args, key", [((0, 1, 0.01), "ceiling"), ((10, 0, 0.01), "floor"),
                                       ((10, 20, 0.01), "max_events_floor"),
                                       ((10, 5, 0.0), "target_s"), ((10, 5, math.inf), "target_s"),
                                       ((10.5, 5, 0.01), "ceiling")])
def test_bad_settings_are_refused(args, key):
    with pytest.raises(ConfigError) as e:
        AdaptiveCap(*args)
    assert e.value.key == key


def test_faster_windows_lower_the_target():
    """``pace``: windows every 2.5 ms (a 4x replay) leave a quarter of the time per window."""
    cap = AdaptiveCap(3000, 500, 0.008, workers=1)
    solve = lambda n: 1.3e-6 * n  # noqa: E731 - 3.9 ms for 3000 events
    assert run(cap, solve)[-1] == 3000  # fits 8 ms
    cap.pace(0.0025)
    assert cap.target_s == pytest.approx(0.002)
    caps = run(cap, solve)
    assert 1400 <= caps[-1] <= 1600  # 2 ms at 1.3 us per event
    cap.pace(float("nan"))
    cap.pace(-1.0)
    assert cap.target_s == pytest.approx(0.002)


def test_the_windows_arrival_paces_the_target():
    """``arrived``: the running mean of the wall time between windows, from the period the
    initial target stands for (10 ms here), moves the target towards a 4x replay's."""
    cap = AdaptiveCap(3000, 500, CAP_SHARE * 0.01 * 2, workers=2)
    assert cap.period_s == pytest.approx(0.01)
    cap.arrived(5.0)
    assert cap.target_s == pytest.approx(CAP_SHARE * 0.01 * 2)  # one window: no interval yet
    cap.arrived(5.0025)
    assert cap.period_s == pytest.approx(0.01 - 0.1 * 0.0075)
    for k in range(2, 80):
        cap.arrived(5.0 + 0.0025 * k)
    assert cap.period_s == pytest.approx(0.0025, rel=1e-3)
    assert cap.target_s == pytest.approx(CAP_SHARE * 0.0025 * 2, rel=1e-3)
