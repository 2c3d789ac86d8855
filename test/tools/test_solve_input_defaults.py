"""``cm-bnb solve``'s defaults and its already-undistorted float input (``--undistorted``).

* Defaults: ``--method bnb-continuous`` with ``--tol 0 --rel-tol 0.01``, and a time limit
  (``SOLVE_TIME_LIMIT_S``; ``WINDOW_TIME_LIMIT_S`` per window for ``estimate``) unless
  ``--max-iterations`` is given. The settings a command builds are captured before any
  solving (``solve_problem`` is replaced by a stub that raises).
* ``--undistorted``: x, y are float pixels of an undistorted image. A window of raw
  integer pixels of a distorted camera, written once as it is and once undistorted (float
  pixels of the same camera without distortion), gives the same problem, hence the same
  answer; ``--dist`` with it, non-finite and out-of-image coordinates are one-line errors
  naming the option or the row.
"""

from __future__ import annotations

import argparse
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from test_cli_solve import CAM_ARGS, CX, CY, FX, FY, H, W, assert_one_line_error, make_window, run_main

import cm_bnb_ros.pipeline.solving as solving
from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.tools import options
from cm_bnb_ros.tools import solve as solve_mod
from cm_bnb_ros.tools.cli import build_parser
from cm_bnb_ros.tools.estimate import settings_from_args

DIST = (-0.05, 0.01, 0.0005, -0.0003, 0.0)
DIST_ARG = ",".join(repr(v) for v in DIST)


class _Captured(Exception):
    """Raised by the stub solver with the settings it was given."""

    def __init__(self, settings: solving.SolveSettings) -> None:
        super().__init__("captured")
        self.settings = settings


@pytest.fixture()
def capture_settings(monkeypatch):
    def stub(settings, problem, init=None, **kw):
        raise _Captured(settings)

    monkeypatch.setattr(solving, "solve_problem", stub)


@pytest.fixture(scope="module")
def raw_window(tmp_path_factory) -> dict:
    """The synthetic window as raw pixels of a distorted camera (text), and undistorted:
    float pixels of the same camera without distortion (text, %.17g, and npz)."""
    d = tmp_path_factory.mktemp("undistorted")
    t, x, y, p = make_window()
    cam = CameraModel(FX, FY, CX, CY, W, H, dist=DIST)
    xn, yn = cam.undistort_normalised(x, y)
    u, v = FX * xn + CX, FY * yn + CY
    assert np.all((u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1))
    assert np.abs(u - x).max() > 0.1  # the distortion matters
    raw = d / "raw.txt"
    raw.write_text("".join(f"{a:.6f} {b} {c} {e}\n" for a, b, c, e in zip(t, x, y, p)))
    und = d / "undistorted.txt"
    und.write_text("# t x y p, undistorted pixels\n"
                   + "".join(f"{a:.6f} {b:.17g} {c:.17g} {e}\n" for a, b, c, e in zip(t, u, v, p)))
    npz = d / "undistorted.npz"
    np.savez(npz, t=t, x=u, y=v, p=p)
    return {"dir": d, "raw": raw, "txt": und, "npz": npz, "u": u, "v": v, "t": t, "p": p}


# ---------------------------------------------------------------------------- defaults
def test_solve_defaults_are_the_certified_method_with_a_relative_tolerance_and_a_time_limit(
        raw_window, capsys, capture_settings):
    base = ["solve", raw_window["txt"], *CAM_ARGS, "--rmax", "3"]
    cases = [([], options.SOLVE_TIME_LIMIT_S, 1_000_000),
             (["--max-iterations", "7"], math.inf, 7),  # a budget given: no time limit
             (["--max-iterations", "7", "--time-limit", "2.5"], 2.5, 7),
             (["--time-limit", "inf"], math.inf, 1_000_000)]
    for extra, limit, iterations in cases:
        with pytest.raises(_Captured) as exc:
            run_main([*base, *extra], capsys)
        s = exc.value.settings
        assert (s.method, s.tol, s.rel_tol) == ("bnb-continuous", 0.0, 0.01), extra
        assert s.time_limit_s == limit and s.max_iterations == iterations, extra
    assert math.isfinite(options.SOLVE_TIME_LIMIT_S) and options.SOLVE_TIME_LIMIT_S > 0
    # the plain-namespace entry point has the same defaults
    with pytest.raises(_Captured) as exc:
        solve_mod.run_solve(SimpleNamespace(events=str(raw_window["txt"]), fx=FX, fy=FY, cx=CX,
                                            cy=CY, width=W, height=H, rmax=3.0))
    s = exc.value.settings
    assert (s.method, s.tol, s.rel_tol, s.time_limit_s) == (
        "bnb-continuous", 0.0, 0.01, options.SOLVE_TIME_LIMIT_S)
    # the former defaults, given explicitly
    with pytest.raises(_Captured) as exc:
        run_main([*base, "--method", "bnb", "--tol", "1e-3", "--rel-tol", "0"], capsys)
    s = exc.value.settings
    assert (s.method, s.tol, s.rel_tol) == ("bnb", 1e-3, 0.0)


def test_estimate_defaults_and_help():
    _, subparsers = build_parser()
    p = subparsers["estimate"]
    args = p.parse_args(["bag.mcap", "--rmax", "4", "--out", "o.mcap"])
    assert args.method == "bnb-continuous"
    s = settings_from_args(args)
    assert (s.method, s.tol, s.rel_tol) == ("bnb-continuous", 0.0, 0.01)
    assert s.time_limit_s == options.WINDOW_TIME_LIMIT_S and s.max_iterations == 1_000_000
    s = settings_from_args(p.parse_args(["b", "--rmax", "4", "--out", "o", "--max-iterations",
                                         "20"]))
    assert s.time_limit_s == math.inf and s.max_iterations == 20
    s = settings_from_args(argparse.Namespace(rmax=4.0, time_limit=0.5))
    assert s.time_limit_s == 0.5 and s.method == "bnb-continuous"
    text = p.format_help()
    assert "(default bnb-continuous)" in text and "--max-iterations is given" in text
    assert f"default {options.WINDOW_TIME_LIMIT_S:g} s" in text
    assert "1 % relative gap" in text


# ------------------------------------------------------------------------ undistorted
def test_undistorted_floats_give_the_same_answer_as_raw_pixels_with_their_distortion(
        raw_window, capsys):
    common = [*CAM_ARGS, "--rmax", "3", "--method", "gd", "--init", "0.5,-0.8,0.7", "--json"]
    rc, out, err = run_main(["solve", raw_window["raw"], *common, "--dist", DIST_ARG], capsys)
    assert rc == 0, err
    ref = json.loads(out)
    for path in (raw_window["txt"], raw_window["npz"]):
        rc, out, err = run_main(["solve", path, *common, "--undistorted"], capsys)
        assert rc == 0, err
        r = json.loads(out)
        np.testing.assert_allclose(r["omega"], ref["omega"], atol=1e-7)
        assert r["contrast_continuous"] == pytest.approx(ref["contrast_continuous"], rel=1e-8)
        assert r["n_events"] == ref["n_events"] == 200
    # without --undistorted (and without --dist) the same floats are raw pixels of a
    # distortion-free camera: the same bearings, so the same answer
    rc, out, err = run_main(["solve", raw_window["npz"], *common], capsys)
    assert rc == 0, err
    np.testing.assert_allclose(json.loads(out)["omega"], ref["omega"], atol=1e-7)
    # ... while reading the undistorted floats as raw pixels of the distorted camera does not
    rc, out, err = run_main(["solve", raw_window["npz"], *common, "--dist", DIST_ARG], capsys)
    assert rc == 0, err
    assert np.abs(np.array(json.loads(out)["omega"]) - ref["omega"]).max() > 1e-4


def test_undistorted_with_the_default_bnb(raw_window, capsys):
    rc, out, err = run_main(["solve", raw_window["txt"], *CAM_ARGS, "--rmax", "3", "--undistorted",
                             "--max-iterations", "3", "--json"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert r["method"] == "bnb-continuous" and r["objective"] == "continuous"
    assert r["iterations"] <= 3 and r["upper_bound"] >= r["contrast"]
    assert r["rel_gap"] == pytest.approx(r["gap"] / abs(r["contrast"]))


def test_undistorted_with_dist_is_an_error(raw_window, capsys):
    err = assert_one_line_error(*run_main(["solve", raw_window["txt"], *CAM_ARGS, "--rmax", "3",
                                           "--undistorted", "--dist", "0,0,0,0,0"], capsys),
                                ["--undistorted and --dist exclude each other", "drop --dist"])
    assert "--rmax" not in err
    with pytest.raises(ConfigError, match="exclude each other"):
        solve_mod.run_solve(SimpleNamespace(events=str(raw_window["txt"]), fx=FX, fy=FY, cx=CX,
                                            cy=CY, width=W, height=H, rmax=3.0, undistorted=True,
                                            dist=DIST))


GOOD_FLOATS = "0.001 1.25 2.5 1\n0.002 3.75 4.125 0\n"


@pytest.mark.parametrize("content,expected", [
    (GOOD_FLOATS + "# c\n0.003 nan 4.5 1\n", ["line 4", "column x", "finite"]),
    (GOOD_FLOATS + "0.003 2.5 inf 1\n", ["line 3", "column y", "finite"]),
    (GOOD_FLOATS + "0.003 63.25 4.5 1\n0.004 70.5 4.5 1\n",
     ["2 event(s)", "outside the 64x48 image", "line 3", "x=63.25", "larger --width/--height",
      "shift --cx/--cy"]),
    ("0.003 -0.25 4.5 1\n" + GOOD_FLOATS, ["outside", "line 1", "x=-0.25", "undistorted"]),
    (GOOD_FLOATS + "0.003 4.5 47.5 1\n", ["outside", "line 3", "y=47.5"]),
], ids=["nan", "inf", "right", "negative", "bottom"])
def test_bad_undistorted_rows_name_the_row(tmp_path, capsys, content, expected):
    path = tmp_path / "und.txt"
    path.write_text(content)
    assert_one_line_error(*run_main(["solve", path, *CAM_ARGS, "--rmax", "3", "--undistorted",
                                     "--json"], capsys), expected)


def test_bad_undistorted_npz_names_the_index(tmp_path, capsys):
    for name, x, needles in (("inf.npz", [1.5, 2.5, np.inf], ["array x", "non-finite", "index 2"]),
                             ("out.npz", [1.5, 63.5, 2.5], ["outside", "event index 1", "x=63.5"])):
        path = tmp_path / name
        np.savez(path, t=[0.1, 0.2, 0.3], x=np.array(x), y=np.array([1.5, 2.5, 3.5]), p=[1, 0, 1])
        assert_one_line_error(*run_main(["solve", path, *CAM_ARGS, "--rmax", "3",
                                         "--undistorted", "--json"], capsys), needles)
