"""Tests of cm_bnb_ros.core.result: the Status vocabulary (values, solved / certified /
level) and WindowResult (checks, equality with NaN, default stamp, the solved() constructor,
to_dict, the objective values and covariance, pickling)."""

from __future__ import annotations

import math
import pickle
from dataclasses import replace

import numpy as np
import pytest

from cm_bnb_ros.core.result import SolveResult, Status, WindowResult
from cm_bnb_ros.errors import InputError

VALUES = {"OPTIMAL": "optimal", "ITERATION_LIMIT": "iteration_limit", "TIME_LIMIT": "time_limit",
          "INTERRUPTED": "interrupted",
          "CONVERGED": "converged", "NOT_CONVERGED": "not_converged", "SKIPPED": "skipped",
          "ERROR": "error", "INCOMPLETE": "incomplete"}


def unsolved(**kw) -> WindowResult:
    args = dict(index=3, start_ns=1_000, end_ns=2_001, frame_id="cam", method="bnb",
                status=Status.SKIPPED, n_events=4, n_total=4, seconds=0.0)
    args.update(kw)
    return WindowResult(**args)


def solve_result(**kw) -> SolveResult:
    args = dict(omega=np.array([0.1, -0.2, 0.3]), contrast=0.5, upper_bound=0.52, gap=0.02,
                status="optimal", iterations=12, bound_evaluations=90, n_events=800,
                n_total=900, seconds=0.25, method="bnb", objective="discrete",
                extra={"queue_size": 3})
    args.update(kw)
    return SolveResult(**args)


# ----------------------------------------------------------------------------- Status
def test_status_values_are_the_output_strings():
    assert {s.name: s.value for s in Status} == VALUES
    for name, value in VALUES.items():
        s = Status[name]
        assert s == value and str(s) == value and f"{s}" == value
        assert Status(value) is s


@pytest.mark.parametrize("status,solved,certified,level", [
    (Status.OPTIMAL, True, True, 0), (Status.CONVERGED, True, False, 0),
    (Status.ITERATION_LIMIT, True, False, 1), (Status.TIME_LIMIT, True, False, 1),
    (Status.NOT_CONVERGED, True, False, 1), (Status.SKIPPED, False, False, 1),
    (Status.ERROR, False, False, 2), (Status.INCOMPLETE, False, False, 1),
])
def test_status_properties(status, solved, certified, level):
    assert status.solved is solved
    assert status.certified is certified
    assert status.level == level


def test_unknown_status_string_is_rejected():
    with pytest.raises(ValueError):
        Status("Optimal")


# ----------------------------------------------------------------------------- SolveResult
def test_solve_result_coerces_status_and_dumps_json_types():
    r = solve_result()
    assert r.status is Status.OPTIMAL
    d = r.to_dict()
    assert d["status"] == "optimal" and type(d["status"]) is str
    assert d["omega"] == [0.1, -0.2, 0.3] and all(type(v) is float for v in d["omega"])
    assert d["extra"] == {"queue_size": 3}


# ----------------------------------------------------------------------------- WindowResult
def test_stamp_defaults_to_the_centre():
    w = unsolved(start_ns=1_000, end_ns=2_001)
    assert w.stamp_ns == w.centre_ns == 1_500 and type(w.stamp_ns) is int
    assert unsolved(stamp_ns=1_234).stamp_ns == 1_234
    assert unsolved(start_ns=7, end_ns=7).stamp_ns == 7


def test_unsolved_window_carries_no_estimate():
    w = unsolved(status=Status.ERROR, error="boom")
    assert not w.ok and not w.certified and w.error == "boom"
    assert np.all(np.isnan(w.omega)) and math.isnan(w.contrast) and math.isnan(w.gap)
    assert math.isnan(w.objective) and math.isnan(w.init_objective) and w.covariance is None
    assert w.status is Status.ERROR and math.isnan(w.certified_radius)


@pytest.mark.parametrize("kw,match", [
    ({"index": 1.0}, "index must be an integer"),
    ({"index": True}, "index must be an integer"),
    ({"start_ns": "5"}, "start_ns must be an integer"),
    ({"stamp_ns": 2.5}, "stamp_ns must be an integer"),
    ({"index": -1}, "index must be >= 0"),
    ({"n_events": -3}, "n_events must be >= 0"),
    ({"end_ns": 999}, "end_ns=999 is before start_ns=1000"),
    ({"contrast": "high"}, "contrast must be a number"),
    ({"seconds": False}, "seconds must be a number"),
    ({"frame_id": 5}, "frame_id must be a string"),
    ({"method": None}, "method must be a string"),
    ({"status": "done"}, "status 'done' is not one of optimal, iteration_limit"),
    ({"omega": (1.0, 2.0)}, "omega must be 3 numbers"),
    ({"omega": "abc"}, "omega must be 3 numbers"),
    ({"objective": "0.5"}, "objective must be a number"),
    ({"init_objective": None}, "init_objective must be a number"),
    ({"certified_radius": -1e-9}, "certified_radius must be >= 0 rad/s or NaN, got -1e-09"),
    ({"certified_radius": "0"}, "certified_radius must be a number"),
    ({"covariance": np.eye(2)}, r"covariance must be None or a \(3, 3\) matrix, got shape \(2, 2\)"),
    ({"covariance": np.zeros(9)}, r"covariance must be None or a \(3, 3\) matrix, got shape \(9,\)"),
    ({"covariance": "abc"}, r"covariance must be None or a \(3, 3\) matrix, got 'abc'"),
])
def test_window_result_validation(kw, match):
    with pytest.raises(InputError, match=match):
        unsolved(**kw)


def test_window_result_normalises_types():
    w = unsolved(index=np.int64(3), contrast=1, status="skipped", omega=[1, 2, 3])
    assert type(w.index) is int and type(w.contrast) is float and w.status is Status.SKIPPED
    assert w.omega.dtype == np.float64 and not w.omega.flags.writeable
    with pytest.raises(ValueError):
        w.omega[0] = 5.0
    cov = np.diag([1, 2, 3])  # ints: stored as a float64 copy, read-only
    c = unsolved(covariance=cov, objective=np.float32(0.5), init_objective=1).covariance
    assert c.dtype == np.float64 and np.array_equal(c, cov) and not c.flags.writeable
    assert type(unsolved(objective=np.float32(0.5)).objective) is float
    cov[0, 0] = 9
    assert c[0, 0] == 1.0


def test_equality_compares_record_fields_with_nan_equal():
    a, b = unsolved(), unsolved()
    assert a == b  # NaN omega, contrast, upper_bound, gap on both sides
    assert a == unsolved(latency_s=0.5, worker_pid=42, image=np.zeros((2, 2), np.uint8),
                         error="not a record field")
    assert a != unsolved(index=4)
    assert a != unsolved(omega=[math.nan, math.nan, 0.0])
    assert a != unsolved(contrast=0.0)
    assert a != unsolved(status=Status.ERROR)
    # the objective values and the covariance are not written to results files
    assert a == unsolved(objective=1.0, init_objective=0.5, covariance=np.eye(3))
    assert a != "not a window"
    with pytest.raises(TypeError):
        hash(a)


def test_solved_constructor_copies_the_solve_result():
    r = solve_result()
    w = WindowResult.solved(index=2, start_ns=10, end_ns=30, frame_id="cam", result=r,
                            contrast=0.49, n_total=1000, capped=True, latency_s=0.1, init=(0, 0, 1),
                            objective=0.5, init_objective=0.45, covariance=np.eye(3) * 1e-4)
    assert w.ok and w.certified and w.status is Status.OPTIMAL
    np.testing.assert_array_equal(w.omega, r.omega)
    assert (w.contrast, w.upper_bound, w.gap) == (0.49, r.upper_bound, r.gap)
    assert (w.iterations, w.bound_evaluations, w.n_events, w.n_total) == (12, 90, 800, 1000)
    assert (w.seconds, w.method, w.stamp_ns, w.capped, w.latency_s) == (0.25, "bnb", 20, True, 0.1)
    assert w.init == (0, 0, 1)
    assert (w.objective, w.init_objective) == (0.5, 0.45)
    np.testing.assert_array_equal(w.covariance, np.eye(3) * 1e-4)
    d = w.to_dict()
    assert list(d) == list(WindowResult.RECORD_FIELDS)  # the objective stays out of the JSON
    assert d["status"] == "optimal" and d["omega"] == [0.1, -0.2, 0.3]
    local = WindowResult.solved(index=0, start_ns=0, end_ns=2, frame_id="f",
                                result=solve_result(status="not_converged", upper_bound=math.nan,
                                                    gap=math.nan, method="gd"),
                                contrast=0.3, n_total=800)
    assert local.ok and not local.certified and local.status.level == 1
    assert math.isnan(local.upper_bound) and local.method == "gd"
    assert math.isnan(w.certified_radius) and math.isnan(local.certified_radius)  # none given


def test_solved_takes_the_certified_radius_of_the_search():
    """``certified_radius`` (rad/s) comes from the search's ``extra``, a record field (files
    keep it, equality compares it); a value given explicitly wins."""
    kw = dict(index=0, start_ns=0, end_ns=10, frame_id="c", contrast=0.4, n_total=900)
    open_ = WindowResult.solved(result=solve_result(status="time_limit", upper_bound=0.9, gap=0.4,
                                                    extra={"certified_radius": 2.5}), **kw)
    assert open_.certified_radius == 2.5 and type(open_.certified_radius) is float
    assert open_.to_dict()["certified_radius"] == 2.5
    assert open_ != replace(open_, certified_radius=0.0)
    done = WindowResult.solved(result=solve_result(extra={"certified_radius": 0.0}), **kw)
    assert done.certified and done.certified_radius == 0.0
    assert WindowResult.solved(result=solve_result(extra={"certified_radius": 2.5}),
                               certified_radius=1.0, **kw).certified_radius == 1.0


def test_objective_values_and_covariance_survive_pickling_and_replace():
    """What a spawn worker or a Dask task sends back: every field, the covariance bit-exact."""
    cov = np.array([[2e-4, 1e-5, 0.0], [1e-5, 3e-4, -2e-6], [0.0, -2e-6, 1e-4]])
    w = unsolved(status=Status.CONVERGED, omega=(0.1, 0.2, 0.3), contrast=0.4, objective=0.61,
                 init_objective=math.nan, covariance=cov, worker_pid=12)
    back = pickle.loads(pickle.dumps(w, protocol=pickle.HIGHEST_PROTOCOL))
    assert back == w and back.objective == 0.61 and math.isnan(back.init_objective)
    assert back.covariance.dtype == np.float64 and np.array_equal(back.covariance, cov)
    assert back.worker_pid == 12 and back.status is Status.CONVERGED
    later = replace(back, latency_s=0.02)  # what the pool does on arrival: re-checked, kept
    assert np.array_equal(later.covariance, cov) and not later.covariance.flags.writeable
    assert later.objective == 0.61 and later.latency_s == 0.02
    assert replace(later, covariance=None).covariance is None


def test_the_loss_of_a_window_is_carried_and_checked():
    """``lost_packets`` / ``lost_ns`` (record fields, >= 0) and what they give: ``lost``,
    ``loss_fraction`` of the span (capped at 1)."""
    w = unsolved(lost_packets=3, lost_ns=250)  # a 1001 ns span
    assert w.lost and w.loss_fraction == pytest.approx(250 / 1001)
    assert not unsolved().lost and unsolved().loss_fraction == 0.0
    assert unsolved(lost_ns=5000).loss_fraction == 1.0
    assert unsolved(start_ns=7, end_ns=7, lost_packets=1).loss_fraction == 0.0
    assert w != unsolved() and "lost_ns" in w.to_dict()
    for kw, match in (({"lost_packets": -1}, "lost_packets must be >= 0"),
                      ({"lost_ns": 1.5}, "lost_ns must be an integer")):
        with pytest.raises(InputError, match=match):
            unsolved(**kw)
    inc = unsolved(status="incomplete", error="lost 3 packet(s)")
    assert not inc.ok and inc.status.level == 1
