"""When the node publishes a window and what its certificate says (cm_bnb_ros.node.schedule;
ROS-free: the book is driven with hand-made results on a hand-made clock)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cm_bnb_ros.core.result import Status, WindowResult
from cm_bnb_ros.node.schedule import WindowBook
from cm_bnb_ros.pipeline.jobs import WindowJob

W = 10_000_000
COV = np.diag([1e-4, 2e-4, 3e-4])


def job(i: int) -> WindowJob:
    z = np.zeros(1)
    return WindowJob(index=i, start_ns=i * W, end_ns=(i + 1) * W, frame_id="cam", t=z,
                     x=z.astype(np.uint16), y=z.astype(np.uint16), n_total=1)


def first(i: int, omega=(1.0, 2.0, 3.0), status=Status.CONVERGED, covariance=None
          ) -> WindowResult:
    return WindowResult(index=i, start_ns=i * W, end_ns=(i + 1) * W, frame_id="cam",
                        method="gd", status=status, omega=omega, contrast=0.5, objective=0.6,
                        covariance=covariance)


def found(i: int, omega, ub: float, value: float, status=Status.TIME_LIMIT,
          init_value: float = math.nan, radius: float = math.nan) -> WindowResult:
    """A search's result: its objective ``value`` at ``omega``, ``init_value`` at its seed,
    ``radius`` its certified radius about ``omega`` (rad/s)."""
    return WindowResult(index=i, start_ns=i * W, end_ns=(i + 1) * W, frame_id="cam",
                        method="bnb-continuous", status=status, omega=omega, contrast=0.4,
                        upper_bound=ub, gap=ub - value, objective=value,
                        init_objective=init_value, seconds=0.02, certified_radius=radius)


def book_with(n: int, deadline: float = 0.1) -> WindowBook:
    b = WindowBook(deadline, tol=0.0, rel_tol=0.01)
    for i in range(n):
        b.add(job(i), last_event_at=float(i) * 0.01, completed_at=float(i) * 0.01 + 0.002)
    return b


def test_published_in_order_as_soon_as_the_first_solve_is_back():
    b = book_with(3)
    b.first_done(first(1, covariance=COV), now=0.02)
    assert b.ready(0.02) == []  # window 0 first, in order
    b.first_done(first(0, covariance=COV), now=0.021)
    out = b.ready(0.021)
    assert [p.result.index for p in out] == [0, 1]
    assert [p.latency_s for p in out] == pytest.approx([0.021, 0.011])
    assert not any(p.by_deadline or p.deadline_missed for p in out)
    assert all(p.certificate is not None and not p.certificate.certified for p in out)
    assert np.array_equal(out[0].covariance, COV) and len(b) == 1 and b.waiting == 1
    certs = b.take_certificates()
    assert [c.record.index for c in certs] == [0, 1] and b.take_certificates() == []
    c = certs[0]
    assert c.search is None and math.isnan(c.objective) and math.isnan(c.rel_gap)
    assert c.record.status == Status.CONVERGED and not c.changed


def test_a_failed_first_solve_is_never_published_and_does_not_block():
    b = book_with(3)
    b.first_done(first(0), now=0.01)
    b.first_done(first(1).__class__(index=1, start_ns=W, end_ns=2 * W, frame_id="cam",
                                    method="gd", status=Status.ERROR, error="boom"),
                 now=0.02)
    b.first_done(first(2), now=0.03)
    assert [p.result.index for p in b.ready(0.03)] == [0, 2]
    assert len(b) == 0


def test_a_pending_search_holds_the_window_until_done_or_deadline():
    b = book_with(2)
    for i in (0, 1):
        b.first_done(first(i, covariance=COV), now=0.015)
    assert b.next_search(0.015).index == 1  # the newest unpublished window
    b.search_started(1, 0.015)
    assert b.next_search(0.015).index == 0
    out = b.ready(0.02)
    assert [p.result.index for p in out] == [0]  # 1 waits for its search
    assert b.ready(0.05) == []
    # the search ends before the deadline (0.01 + 0.1): its estimate is published
    b.search_done(found(1, (1.1, 2.0, 3.0), ub=1.0, value=0.995, init_value=0.99), now=0.055)
    (p,) = b.ready(0.06)
    assert p.result.method == "bnb-continuous" and p.result.omega[0] == 1.1
    cert = p.certificate
    assert cert.certified and cert.record.status == Status.OPTIMAL  # 0.005 <= 1 % of 0.995
    assert cert.objective == 0.995 and cert.rel_gap == pytest.approx(0.005 / 0.995)
    assert not cert.changed and not cert.by_deadline


def test_the_deadline_counts_from_the_last_event_and_one_tick_early():
    b = WindowBook(0.1, tol=0.0, rel_tol=0.01, tick_s=0.005)
    # last event at 0.0, the window completed (next window's first event) only at 0.05
    b.add(job(0), last_event_at=0.0, completed_at=0.05)
    b.first_done(first(0), now=0.06)
    b.search_started(0, 0.06)
    assert b.ready(0.094) == []  # the search still holds it
    (p,) = b.ready(0.0951)  # 0.1 after the last event, less the 5 ms tick
    assert p.by_deadline and p.latency_s == pytest.approx(0.0951)
    with pytest.raises(ValueError, match="tick_s"):
        WindowBook(0.1, tol=0.0, rel_tol=0.01, tick_s=-1.0)


def test_at_the_deadline_the_first_estimate_goes_out_and_the_certificate_comes_later():
    b = book_with(2)
    b.first_done(first(0), now=0.01)
    b.search_started(0, 0.015)
    b.first_done(first(1), now=0.02)
    assert b.ready(0.05) == []  # window 0 waits for its search, 1 waits for 0
    out = b.ready(0.103)  # past window 0's deadline, 0.0 + 0.1 (from its last event)
    assert [p.result.index for p in out] == [0, 1]
    assert out[0].by_deadline and out[0].certificate is None and out[0].result.method == "gd"
    assert out[1].certificate is not None  # no search for 1: final at once
    assert [c.record.index for c in b.take_certificates()] == [1]
    # the search ends later with another estimate; it bounds the published one too
    b.search_done(found(0, (5.0, 0.0, 0.0), ub=2.0, value=1.5, init_value=1.0), now=0.2)
    (cert,) = b.take_certificates()
    assert cert.changed and cert.by_deadline and not cert.certified
    assert cert.record.omega.tolist() == [1.0, 2.0, 3.0]  # what was published
    assert (cert.record.upper_bound, cert.record.gap, cert.objective) == (2.0, 1.0, 1.0)
    assert cert.record.objective == 1.0  # the search's value at its seed, the published omega
    assert cert.record.status == Status.TIME_LIMIT and cert.rel_gap == 1.0
    assert cert.search.omega.tolist() == [5.0, 0.0, 0.0] and len(b) == 0


def test_a_bnb_first_solve_without_search_is_certified_by_its_own_bound():
    """The first solve's own certificate: gap over its ``objective`` (not its ``contrast``,
    the discrete one)."""
    b = book_with(1)
    bnb = replace(found(0, (1.0, 2.0, 3.0), ub=1.0, value=0.8, status=Status.ITERATION_LIMIT),
                  covariance=COV)
    b.first_done(bnb, now=0.01)
    (p,) = b.ready(0.01)
    cert = p.certificate
    assert p.result is bnb and np.array_equal(p.covariance, COV) and cert.search is None
    assert cert.objective == 0.8 and cert.rel_gap == pytest.approx(0.2 / 0.8)
    assert not cert.certified and cert.record.status == Status.ITERATION_LIMIT


def test_no_estimate_by_the_deadline_is_a_miss_published_when_it_comes():
    b = book_with(1)
    assert b.ready(0.5) == []
    b.first_done(first(0), now=0.6)
    (p,) = b.ready(0.6)
    assert p.deadline_missed and not p.by_deadline and p.latency_s == pytest.approx(0.6)


def test_no_deadline_waits_for_every_search_and_flush_publishes_all():
    b = book_with(2, deadline=0.0)
    b.first_done(first(0), now=0.01)
    b.search_started(0, 0.015)
    assert b.ready(1e6) == []
    b.drop(1)
    out = b.ready(1e6, flush=True)
    assert [p.result.index for p in out] == [0] and out[0].by_deadline
    b.abandon_searches()
    (cert,) = b.take_certificates()
    assert cert.search is None and not cert.certified and len(b) == 0


def test_a_failed_search_keeps_the_first_estimate():
    b = book_with(1)
    b.first_done(first(0), now=0.01)
    b.search_started(0, 0.015)
    bad = WindowResult(index=0, start_ns=0, end_ns=W, frame_id="cam", method="bnb-continuous",
                       status=Status.ERROR, error="the solver worker 7 died")
    b.search_done(bad, now=0.02)
    (p,) = b.ready(0.02)
    assert p.result.method == "gd" and p.certificate.search is bad
    assert not p.certificate.certified and math.isnan(p.certificate.record.gap)


def test_a_search_starts_only_when_the_first_half_of_the_deadline_leaves_it_time():
    from cm_bnb_ros.node.schedule import SEARCH_SHARE

    assert SEARCH_SHARE == 0.5
    b = WindowBook(0.1, tol=0.0, rel_tol=0.01, search_limit_s=0.03)
    assert b.search_wall_s == 0.03  # the limit, until a search has been measured
    for i in range(3):
        b.add(job(i), last_event_at=0.0, completed_at=0.0)  # deadlines at 0.1
    b.first_done(first(2), now=0.01)
    assert b.next_search(0.015).index == 2  # ends by 0.045 <= 0.05, half the deadline
    assert b.next_search(0.025) is None  # would end at 0.055, in the second half
    # without a deadline, every window may be searched
    nb = WindowBook(0.0, tol=0.0, rel_tol=0.01, search_wall_s=1e6)
    nb.add(job(0), last_event_at=0.0, completed_at=0.0)
    nb.first_done(first(0), now=0.01)
    assert nb.next_search(100.0).index == 0


def timed(i: int, seconds: float, ok: bool = True) -> WindowResult:
    """A search's result with its solver time ``seconds``; ``ok=False``: a failed one."""
    if not ok:
        return WindowResult(index=i, start_ns=i * W, end_ns=(i + 1) * W, frame_id="cam",
                            method="bnb-continuous", status=Status.ERROR, error="died",
                            seconds=seconds)
    return replace(found(i, (1.0, 2.0, 3.0), ub=1.0, value=0.5, init_value=0.5), seconds=seconds)


def search(b: WindowBook, i: int, start: float, wall: float, seconds: float, ok=True) -> None:
    b.add(job(i), last_event_at=start, completed_at=start)
    b.first_done(first(i), now=start)
    b.search_started(i, start)
    b.search_done(timed(i, seconds, ok), now=start + wall)


def test_expected_search_time_is_the_limit_plus_the_largest_recent_overrun():
    """A search to its limit (0.03 s) that took 0.036 s overran by 6 ms; one that ended
    early (0.01 s of solver time, 0.014 s of wall) shows 4 ms; a failed one says nothing;
    the largest of the latest OVERRUNS_KEPT counts, so an old slow one is forgotten."""
    from cm_bnb_ros.node.schedule import OVERRUNS_KEPT

    b = WindowBook(0.1, tol=0.0, rel_tol=0.01, search_limit_s=0.03)
    search(b, 0, 0.0, wall=0.036, seconds=0.0305)
    assert b.search_wall_s == pytest.approx(0.036)
    search(b, 1, 1.0, wall=0.014, seconds=0.01)  # ended early: 4 ms past its solver time
    assert b.search_wall_s == pytest.approx(0.036)
    search(b, 2, 2.0, wall=0.5, seconds=0.0, ok=False)  # a failure is not a sample
    assert b.search_wall_s == pytest.approx(0.036)
    search(b, 3, 3.0, wall=0.08, seconds=0.031)  # a loaded moment: 50 ms past the limit
    assert b.search_wall_s == pytest.approx(0.08)
    for k in range(OVERRUNS_KEPT - 1):
        search(b, 4 + k, 4.0 + k, wall=0.033, seconds=0.0302)
    assert b.search_wall_s == pytest.approx(0.08)  # still among the latest
    search(b, 20, 20.0, wall=0.033, seconds=0.0302)
    assert b.search_wall_s == pytest.approx(0.033)  # the slow one has left the window
    # a search quicker than its solver time says (clock skew, a poll at once): overrun 0
    c = WindowBook(0.1, tol=0.0, rel_tol=0.01, search_limit_s=0.03, search_wall_s=0.09)
    assert c.search_wall_s == 0.09  # the initial expectation, until measured
    search(c, 0, 0.0, wall=0.02, seconds=0.025)
    assert c.search_wall_s == pytest.approx(0.03)
    # the expectation decides: with 0.036 expected, 0.035 s left (of the first half of
    # the deadline) is too little
    d = WindowBook(0.1, tol=0.0, rel_tol=0.01, search_limit_s=0.03)
    search(d, 0, 0.0, wall=0.036, seconds=0.0305)
    d.add(job(1), last_event_at=1.0, completed_at=1.0)
    d.first_done(first(1), now=1.0)
    assert d.next_search(1.0 + 0.05 - 0.037).index == 1
    assert d.next_search(1.0 + 0.05 - 0.035) is None
    with pytest.raises(ValueError, match="search_limit_s"):
        WindowBook(0.1, tol=0.0, rel_tol=0.01, search_limit_s=-1.0)


def test_one_slow_search_stops_the_searches_only_until_its_overrun_ages_out():
    """The first search pays the global worker's warm-up (1.2 s): while that overrun
    counts, no window leaves a search its time; OVERRUN_TTL_S after it was measured it no
    longer does, and the next window is searched again."""
    from cm_bnb_ros.node.schedule import OVERRUN_TTL_S

    b = WindowBook(0.1, tol=0.0, rel_tol=0.01, search_limit_s=0.03)
    search(b, 0, 0.0, wall=1.23, seconds=0.0305)  # measured at t = 1.23 s
    assert b.search_wall_s == pytest.approx(1.23)

    def window(i: int, at: float):
        b.add(job(i), last_event_at=at, completed_at=at)
        b.first_done(first(i), now=at + 0.003)
        return b.next_search(at + 0.003)

    assert window(1, 1.3) is None and window(2, 1.23 + OVERRUN_TTL_S - 0.01) is None
    assert b.search_wall_s == pytest.approx(1.23)  # still counted
    got = window(3, 1.23 + OVERRUN_TTL_S + 0.01)
    assert got is not None and got.index == 3
    assert b.search_wall_s == 0.03  # back to the limit until the next one is measured


def test_the_publication_says_whether_the_first_solve_caught_up():
    b = WindowBook(0.1, tol=0.0, rel_tol=0.01)
    for i in range(2):
        b.add(job(i), last_event_at=0.0, completed_at=0.0)
    b.first_done(first(0), now=0.01)
    b.first_done(replace(first(1), caught_up=True), now=0.02)
    pubs = b.ready(0.03)
    assert [p.caught_up for p in pubs] == [False, True]
    assert pubs[1].certificate.local.caught_up


def _certificate_after(search_result: WindowResult, *, publish_first: bool,
                       r_max: float = 6.0):
    """The certificate of window 0 whose first estimate is ``first(0)`` (omega (1, 2, 3))
    and whose search returns ``search_result``; ``publish_first``: the deadline passes
    before the search ends (the seed is published)."""
    b = WindowBook(0.1, tol=0.0, rel_tol=0.01, r_max=r_max)
    b.add(job(0), last_event_at=0.0, completed_at=0.0)
    b.first_done(first(0), now=0.01)
    b.search_started(0, 0.015)
    if publish_first:
        (p,) = b.ready(0.2)
        assert p.result.method == "gd"
        b.search_done(search_result, now=0.3)
    else:
        b.search_done(search_result, now=0.05)
        (p,) = b.ready(0.05)
        assert p.result is search_result
    (cert,) = b.take_certificates()
    return cert


def test_the_certified_radius_is_about_the_published_omega():
    """rad/s, see the schedule's docstring: the search's own radius when its estimate is
    published; 0 when certified; for a published seed, the search's radius plus the
    distance moved when the seed is as good within the tolerance, else the whole ball's
    |w| + r_max; NaN without a search."""
    seed = np.array([1.0, 2.0, 3.0])
    own = found(0, (1.1, 2.0, 3.0), ub=2.0, value=1.5, init_value=1.4, radius=0.75)
    cert = _certificate_after(own, publish_first=False)
    assert not cert.certified and cert.record.certified_radius == 0.75
    done = found(0, (1.1, 2.0, 3.0), ub=1.0, value=0.995, init_value=0.99, radius=0.0,
                 status=Status.OPTIMAL)
    assert _certificate_after(done, publish_first=False).record.certified_radius == 0.0
    # the seed published, the search moved to a point no better than it: rho + |moved|
    same = found(0, (1.0, 2.0, 3.4), ub=2.0, value=1.0, init_value=1.0, radius=0.5)
    cert = _certificate_after(same, publish_first=True)
    assert cert.changed and cert.record.omega.tolist() == seed.tolist()
    assert cert.record.certified_radius == pytest.approx(0.5 + 0.4)
    # ... capped by the ball: every point is within |seed| + r_max of it
    wide = replace(same, certified_radius=12.0)
    cert = _certificate_after(wide, publish_first=True)
    assert cert.record.certified_radius == pytest.approx(np.linalg.norm(seed) + 6.0)
    # a search that found better than the seed proves nothing near the seed: the ball
    better = found(0, (5.0, 0.0, 0.0), ub=2.0, value=1.5, init_value=1.0, radius=0.1)
    cert = _certificate_after(better, publish_first=True)
    assert cert.record.certified_radius == pytest.approx(np.linalg.norm(seed) + 6.0)
    # the seed certified by the search's bound: 0, whatever the search's own radius
    tight = found(0, (1.0, 2.0, 3.1), ub=1.005, value=1.0, init_value=1.0, radius=0.3)
    cert = _certificate_after(tight, publish_first=True)
    assert cert.certified and cert.record.certified_radius == 0.0
    # no search: none
    b = book_with(1)
    b.first_done(first(0), now=0.01)
    (p,) = b.ready(0.01)
    assert math.isnan(p.certificate.record.certified_radius)
    with pytest.raises(ValueError, match="r_max must be > 0"):
        WindowBook(0.1, tol=0.0, rel_tol=0.01, r_max=0.0)


def test_an_incomplete_window_is_not_published_and_its_certificate_says_why():
    """A window that lost too much (status incomplete, no estimate) is never published and
    does not hold the later ones; its certificate is final at once, with its loss."""
    b = book_with(3)
    b.first_done(first(0), now=0.01)
    inc = WindowResult(index=1, start_ns=W, end_ns=2 * W, frame_id="cam", method="gd",
                       status=Status.INCOMPLETE, lost_packets=3, lost_ns=4_000_000,
                       error="lost 3 packet(s)")
    b.first_done(inc, now=0.02)
    b.first_done(replace(first(2), lost_packets=1, lost_ns=500_000), now=0.03)
    pubs = b.ready(0.03)
    assert [p.result.index for p in pubs] == [0, 2]
    assert pubs[1].result.lost and pubs[1].certificate.record.lost_ns == 500_000
    certs = b.take_certificates()
    assert [c.record.index for c in certs] == [1, 0, 2]
    c = certs[0]
    assert c.record is inc and not c.certified and c.search is None
    assert c.latency_s == pytest.approx(0.02 - 0.01) and len(b) == 0
