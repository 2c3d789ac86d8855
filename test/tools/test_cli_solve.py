"""Tests of ``cm-bnb solve`` (cm_bnb_ros.tools.cli / cm_bnb_ros.tools.solve).

A small synthetic window (64x48 camera, 200 events from 12 scene points, seen by a camera
turning at a known omega) is written as an ``events.txt``-style text file and as an
``.npz``; both must give the same answer. The CLI runs as a subprocess (the real entry
path) for a few cases and in-process (``main(argv)``) for the rest, to stay fast.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO_ROOT

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.images import continuous_contrast, discrete_contrast
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.ecd import EventFileError, read_event_file
from cm_bnb_ros.pipeline.solving import METHODS
from cm_bnb_ros.tools import solve as solve_mod
from cm_bnb_ros.tools.cli import PROG, build_parser, main
from cm_bnb_ros.pipeline.settings import default
from cm_bnb_ros.tools.options import SETTING_OPTIONS, join_negative_values, value_options
from cm_bnb_ros.tools.solve import RESULT_KEYS

W, H, FX, FY, CX, CY = 64, 48, 40.0, 40.0, 31.5, 23.5
OMEGA = np.array([0.6, -1.0, 0.8])
CAMERA = CameraModel(FX, FY, CX, CY, W, H)
CAM_ARGS = ["--fx", "40", "--fy", "40", "--cx", "31.5", "--cy", "23.5",
            "--width", str(W), "--height", str(H)]
# The discrete BnB with the former defaults (no time limit, no relative tolerance): these
# tests are about the command, not its defaults (test_solve_input_defaults.py).
OLD_BNB = ["--method", "bnb", "--rel-tol", "0", "--time-limit", "inf"]
SOLVE_ARGS = CAM_ARGS + ["--rmax", "3", "--tol", "1e-2", *OLD_BNB]
ERR_PREFIX = "cm-bnb solve: error: "
#: The command's reference time when --t-ref is not given (the settings table's): the
#: in-process problems the outputs are checked against use it too.
T_REF = default("t_ref")
DETERMINISTIC = [k for k in RESULT_KEYS if k != "seconds"]


def _rodrigues(phi: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(phi))
    if th < 1e-12:
        return np.eye(3)
    k = phi / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def make_window(n: int = 200, duration: float = 0.15, seed: int = 1, n_points: int = 12):
    """Events of ``n_points`` static scene points seen while turning at ``OMEGA``.

    A point at pixel ``u`` at time 0 is seen along ``exp(-[OMEGA t]x) b(u)`` at time t (the
    warp's convention), rounded to the nearest pixel; times are whole microseconds (so
    they survive a ``%.6f`` text round trip exactly) offset by 1.5 s.
    """
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(10, 54, n_points), rng.uniform(8, 40, n_points)]
    t = np.sort(rng.uniform(0, duration, n))
    x = np.empty(n, np.int64)
    y = np.empty(n, np.int64)
    for i, ti in enumerate(t):
        u, v = pts[rng.integers(n_points)]
        b = _rodrigues(-OMEGA * ti) @ np.array([(u - CX) / FX, (v - CY) / FY, 1.0])
        x[i] = math.floor(FX * b[0] / b[2] + CX + 0.5)
        y[i] = math.floor(FY * b[1] / b[2] + CY + 0.5)
    assert np.all((x >= 0) & (x < W) & (y >= 0) & (y < H))
    t = np.round((t + 1.5) * 1e6) / 1e6
    return t, x, y, rng.integers(0, 2, n)


def write_txt(path: Path, t, x, y, p, header: str = "# t x y p (synthetic)\n\n") -> Path:
    lines = [f"{a:.6f} {b} {c} {d}" for a, b, c, d in zip(t, x, y, p)]
    lines[3] += "   # a trailing comment"
    lines.insert(5, "")
    lines.insert(9, "# a comment line")
    path.write_text(header + "\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def window(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_solve")
    t, x, y, p = make_window()
    txt = write_txt(d / "events.txt", t, x, y, p)
    npz = d / "events.npz"
    np.savez(npz, t=t, x=x, y=y, p=p)
    problem = Problem.from_events(t, x, y, CAMERA, t_ref=T_REF)
    return {"dir": d, "txt": txt, "npz": npz, "t": t, "x": x, "y": y, "p": p, "problem": problem}


def run_main(argv, capsys) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def run_subprocess(argv) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    return subprocess.run([sys.executable, "-m", "cm_bnb_ros.tools.cli", *map(str, argv)],
                          capture_output=True, text=True, env=env, timeout=120, cwd=REPO_ROOT)


def check_result_schema(r: dict, local: bool) -> None:
    assert list(r) == list(RESULT_KEYS) and set(r) == {
        "omega", "contrast", "upper_bound", "gap", "rel_gap", "certified", "status", "iterations",
        "bound_evaluations", "n_events", "seconds", "method", "n_total", "objective",
        "contrast_discrete", "contrast_continuous", "pair_bounds", "pair_bounds_abandoned",
        "certified_radius", "order", "runs"}
    assert isinstance(r["omega"], list) and len(r["omega"]) == 3
    assert all(isinstance(v, float) and math.isfinite(v) for v in r["omega"])
    assert isinstance(r["contrast"], float)
    assert isinstance(r["certified"], bool) and r["certified"] == (r["status"] == "optimal")
    for k in ("upper_bound", "gap", "rel_gap"):
        if local:
            assert r[k] is None
        else:
            assert isinstance(r[k], float) and math.isfinite(r[k])
    if not local:
        assert r["gap"] >= 0
        assert isinstance(r["certified_radius"], float) and r["certified_radius"] >= 0
        assert (r["certified_radius"] == 0) == r["certified"]
        assert r["order"] == "best-first" and r["runs"] == 1
    else:
        assert r["certified_radius"] is None and r["order"] is None and r["runs"] is None
    for k in ("iterations", "bound_evaluations", "n_events", "n_total"):
        assert isinstance(r[k], int) and not isinstance(r[k], bool) and r[k] >= 0
    assert isinstance(r["seconds"], float) and r["seconds"] >= 0
    for k in ("status", "method", "objective"):
        assert isinstance(r[k], str)
    assert r["objective"] in ("discrete", "continuous")
    if not local:
        assert r["rel_gap"] == pytest.approx(r["gap"] / abs(r["contrast"]))
    # contrast is the method's own objective; both contrasts under their own keys
    key = "contrast_discrete" if r["objective"] == "discrete" else "contrast_continuous"
    assert r["contrast"] == r[key]
    for k in ("pair_bounds", "pair_bounds_abandoned"):  # counts of the cpu BnB only
        assert r[k] is None if local else (isinstance(r[k], int) and r[k] >= 0)


def check_contrast(r: dict, problem: Problem) -> None:
    w = np.array(r["omega"])
    assert r["contrast_discrete"] == pytest.approx(discrete_contrast(problem, w), rel=1e-12,
                                                   abs=1e-12)
    assert r["contrast_continuous"] == pytest.approx(continuous_contrast(problem, w), rel=1e-10,
                                                     abs=1e-12)


# ----------------------------------------------------------------------------- solving
def test_bnb_txt_subprocess_and_npz_in_process_agree(window, capsys):
    proc = run_subprocess(["solve", window["txt"], *SOLVE_ARGS, "--json"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n") == 1  # exactly one JSON object on one line
    r_txt = json.loads(proc.stdout)
    rc, out, _ = run_main(["solve", window["npz"], *SOLVE_ARGS, "--json"], capsys)
    assert rc == 0
    r_npz = json.loads(out)
    for r in (r_txt, r_npz):
        check_result_schema(r, local=False)
    assert {k: r_txt[k] for k in DETERMINISTIC} == {k: r_npz[k] for k in DETERMINISTIC}

    r = r_npz
    problem = window["problem"]
    assert r["method"] == "bnb" and r["objective"] == "discrete" and r["status"] == "optimal"
    assert r["n_events"] == r["n_total"] == 200
    check_contrast(r, problem)
    # Globally optimal to tol: nothing in the ball (the true omega included) beats it by more.
    c_true = discrete_contrast(problem, OMEGA)
    assert r["contrast"] >= c_true - 1e-2
    assert r["upper_bound"] >= c_true
    assert r["gap"] <= 1e-2 + 1e-12
    assert r["upper_bound"] - r["contrast"] == pytest.approx(r["gap"])
    assert np.linalg.norm(np.array(r["omega"]) - OMEGA) < 0.5
    assert np.linalg.norm(r["omega"]) <= 3 + 1e-12


@pytest.mark.parametrize("method", ["gd", "rw"])
def test_local_methods(window, capsys, method):
    rc, out, _ = run_main(["solve", window["npz"], *SOLVE_ARGS, "--method", method,
                           "--init", "0.5,-0.8,0.7", "--json"], capsys)
    assert rc == 0
    r = json.loads(out)
    check_result_schema(r, local=True)
    assert r["method"] == method and r["objective"] == "continuous"
    assert r["status"] in ("converged", "not_converged")
    check_contrast(r, window["problem"])
    assert np.linalg.norm(np.array(r["omega"]) - OMEGA) < 0.5  # started near the truth


def test_local_negative_init_and_subset(window, capsys):
    # "--init -0.5,..." would look like an option to argparse; the CLI accepts it.
    rc, out, err = run_main(["solve", window["txt"], *SOLVE_ARGS, "--method", "gd",
                             "--init", "-0.5,0.2,0.1", "--max-events", "120", "--seed", "3",
                             "--json"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert r["n_events"] == 120 and r["n_total"] == 200
    t, x, y = window["t"], window["x"], window["y"]
    sub = Problem.from_events(t, x, y, CAMERA, t_ref=T_REF, max_events=120, seed=3)
    check_contrast(r, sub)


def test_bnb_continuous_reports_its_own_objective_and_both_contrasts(window, capsys):
    rc, out, _ = run_main(["solve", window["npz"], *CAM_ARGS, "--rmax", "3", "--tol", "1e-2",
                           "--method", "bnb-continuous", "--max-events", "60",
                           "--time-limit", "1", "--json"], capsys)
    assert rc == 0
    r = json.loads(out)
    check_result_schema(r, local=False)
    assert r["method"] == "bnb-continuous" and r["objective"] == "continuous"
    assert r["status"] in ("optimal", "time_limit")
    assert r["n_events"] == 60
    sub = Problem.from_events(window["t"], window["x"], window["y"], CAMERA, t_ref=T_REF,
                              max_events=60)
    check_contrast(r, sub)


def test_coupled_bound_options_reach_the_search(window, capsys, monkeypatch):
    """--pair-radius, --pair-tile and --taylor-radius reach the BnB's config, and the pair
    bound then runs (its count in the search's extra) with the certificate still valid."""
    import cm_bnb_ros.core.search.bnb as bnb

    seen = []
    solve_bnb = bnb.solve_bnb

    def spy(problem, config, init=None, **kw):
        seen.append(res := solve_bnb(problem, config, init=init, **kw))
        seen.append(config)
        return res

    monkeypatch.setattr(bnb, "solve_bnb", spy)
    base = ["solve", window["npz"], *CAM_ARGS, "--rmax", "3", "--method", "bnb-continuous",
            "--t-ref", "middle", "--max-iterations", "30", "--json"]
    for extra, want, pair_bounds in (([], (0.0, 16, 2.0), False),
                                     (["--pair-radius", "4", "--pair-tile", "8",
                                       "--taylor-radius", "1"], (4.0, 8, 1.0), True)):
        rc, out, err = run_main(base + extra, capsys)
        assert rc == 0, err
        r = json.loads(out)
        check_result_schema(r, local=False)
        res, config = seen[-2:]
        assert (config.pair_radius, config.pair_tile, config.taylor_radius) == want
        assert (res.extra["pair_bounds"] > 0) == pair_bounds
        assert r["pair_bounds"] == res.extra["pair_bounds"]
        assert r["pair_bounds_abandoned"] == res.extra["pair_bounds_abandoned"] == 0
        assert r["upper_bound"] == res.upper_bound >= r["contrast"]
        rc, out, err = run_main([a for a in base + extra if a != "--json"], capsys)
        assert rc == 0 and ("pair-coupled bounds" in out) == pair_bounds, out


def test_middle_reference_time(window, capsys):
    rc, out, _ = run_main(["solve", window["npz"], *CAM_ARGS, "--rmax", "3", "--tol", "1e-2",
                           *OLD_BNB, "--t-ref", "middle", "--json"], capsys)
    assert rc == 0
    r = json.loads(out)
    check_result_schema(r, local=False)
    assert r["status"] == "optimal" and r["gap"] <= 1e-2
    mid = Problem.from_events(window["t"], window["x"], window["y"], CAMERA, t_ref="middle")
    check_contrast(r, mid)


def test_iteration_budget_stops_the_search_the_same_way_every_time(window, capsys):
    argv = ["solve", window["npz"], *CAM_ARGS, "--rmax", "3", "--tol", "1e-6", *OLD_BNB,
            "--max-iterations", "5", "--json"]
    runs = []
    for _ in range(2):
        rc, out, err = run_main(argv, capsys)
        assert rc == 0, err
        runs.append(json.loads(out))
    r = runs[0]
    check_result_schema(r, local=False)
    assert r["status"] == "iteration_limit" and r["iterations"] == 5
    assert r["gap"] > 1e-6 and r["upper_bound"] >= r["contrast"]
    assert {k: v for k, v in runs[1].items() if k != "seconds"} == \
        {k: v for k, v in r.items() if k != "seconds"}
    check_contrast(r, Problem.from_events(window["t"], window["x"], window["y"], CAMERA,
                                          t_ref=T_REF))
    # the same budget without the multistart heuristic: never a better point
    rc, out, err = run_main(argv[:-1] + ["--no-multistart", "--json"], capsys)
    assert rc == 0, err
    plain = json.loads(out)
    assert plain["status"] == "iteration_limit" and plain["contrast"] <= r["contrast"] + 1e-12


def test_human_summary(window, capsys):
    rc, out, _ = run_main(["solve", window["npz"], *SOLVE_ARGS, "--method", "rw"], capsys)
    assert rc == 0
    assert "omega" in out and "rad/s" in out and "contrast" in out and "rw" in out
    assert not out.lstrip().startswith("{")
    assert len(out.strip().splitlines()) <= 8


def test_help_and_parser(capsys):
    rc, out, _ = run_main(["solve", "--help"], capsys)
    assert rc == 0
    for opt in ("--fx", "--fy", "--cx", "--cy", "--width", "--height", "--dist", "--rmax",
                "--tol", "--rel-tol", "--method", "--init", "--max-events", "--time-limit",
                "--seed", "--json", "--undistorted"):
        assert opt in out
    rc, out, _ = run_main(["--help"], capsys)
    assert rc == 0 and "solve" in out
    _, subparsers = build_parser()
    assert list(subparsers)[0] == "solve"  # later subcommands follow it
    method = next(a for a in subparsers["solve"]._actions if a.dest == "method")
    assert tuple(method.choices) == METHODS and method.default == "bnb-continuous"
    assert PROG == "cm-bnb"
    opts = value_options([subparsers["solve"]])
    assert {"--init", "--dist", "--tol", "--rmax", "--fx"} <= opts and "--json" not in opts
    assert join_negative_values(["--init", "-1,2,3", "--dist", "-.3,0,0,0,0", "--tol", "-1e-3",
                                 "--json", "-1", "--", "--tol", "-1"], opts) == \
        ["--init=-1,2,3", "--dist=-.3,0,0,0,0", "--tol=-1e-3", "--json", "-1", "--", "--tol", "-1"]


# ----------------------------------------------------------------------------- loading
def test_read_event_file_types(window, tmp_path):
    t, x, y, p = read_event_file(window["txt"])
    assert t.dtype == np.float64 and x.dtype == np.int64 and y.dtype == np.int64
    assert p.dtype == np.int8
    np.testing.assert_array_equal(t, window["t"])
    np.testing.assert_array_equal(x, window["x"])
    np.testing.assert_array_equal(p, window["p"])
    t2, x2, y2, p2 = read_event_file(window["npz"])
    for a, b in ((t, t2), (x, x2), (y, y2), (p, p2)):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    # Non-integer pixel coordinates stay float; CRLF line ends and tabs are fine.
    f = tmp_path / "float.txt"
    f.write_bytes(b"0.1\t3.5 4 1\r\n0.2 5 6 0\r\n")
    t3, x3, y3, p3 = read_event_file(f)
    assert x3.dtype == np.float64 and y3.dtype == np.int64 and list(p3) == [1, 0]
    assert read_event_file(str(f))[0].shape == (2,)


# ----------------------------------------------------------------------------- bad input
GOOD = "0.001 1 2 1\n0.002 3 4 0\n"


def _bad_txt(name: str, text: str):
    return ("txt", name, text)


BAD_FILES = [
    # (kind, file name, content, substrings expected in the message)
    (_bad_txt("malformed.txt", GOOD + "0.003 abc 4 1\n"), ["line 3", "column x", "'abc'", "t x y p"]),
    (_bad_txt("columns3.txt", "# h\n" + GOOD + "\n0.003 4 1\n"), ["line 5", "4 columns", "got 3"]),
    (_bad_txt("columns5.txt", "0.1 1 2 1 7\n0.2 1 2 1 7\n"), ["line 1", "4 columns", "got 5"]),
    (_bad_txt("nan.txt", GOOD + "nan 1 2 1\n"), ["line 3", "column t", "finite"]),
    (_bad_txt("inf.txt", GOOD + "0.003 inf 2 1\n"), ["line 3", "column x", "finite"]),
    (_bad_txt("polarity.txt", GOOD + "0.003 1 2 2\n"), ["line 3", "polarity", "0 or 1"]),
    (_bad_txt("polarity_neg.txt", GOOD + "0.003 1 2 -1\n"), ["line 3", "polarity"]),
    (_bad_txt("empty.txt", ""), ["no events"]),
    (_bad_txt("comments.txt", "# only a comment\n\n   \n"), ["no events"]),
    (_bad_txt("outside.txt", GOOD + "# c\n0.003 64 2 1\n0.004 70 2 1\n"),
     ["2 event(s)", "outside", "64x48", "line 4", "x=64"]),
    (_bad_txt("outside_neg.txt", "0.003 1 -1 1\n"), ["outside", "line 1", "y=-1"]),
    (("bin", "binary.txt", b"0.1 1 2 1\n\xff\xfe\x00 1\n"), ["line 2", "UTF-8"]),
    (("npz", "missing.npz", {"t": [0.1], "x": [1]}), ["lacks", "y, p"]),
    (("npz", "ragged.npz", {"t": [0.1, 0.2], "x": [1], "y": [1], "p": [1]}), ["equal lengths"]),
    (("npz", "npz_nan.npz", {"t": [0.1, np.nan], "x": [1, 2], "y": [1, 2], "p": [1, 0]}),
     ["array t", "non-finite", "index 1"]),
    (("npz", "npz_pol.npz", {"t": [0.1, 0.2], "x": [1, 2], "y": [1, 2], "p": [1, 3]}),
     ["polarity", "0 or 1"]),
    (("npz", "npz_empty.npz", {"t": [], "x": [], "y": [], "p": []}), ["no events"]),
    (("npz", "npz_2d.npz", {"t": [[0.1]], "x": [[1]], "y": [[1]], "p": [[1]]}), ["1-D"]),
    (("npz", "npz_outside.npz", {"t": [0.1, 0.2], "x": [1, 2], "y": [1, 48], "p": [1, 0]}),
     ["outside", "event index 1"]),
    (("bin", "fake.npz", b"not a zip archive"), ["not a readable .npz"]),
]


def _make_bad(tmp_path: Path, spec) -> Path:
    kind, name, content = spec
    path = tmp_path / name
    if kind == "txt":
        path.write_text(content)
    elif kind == "bin":
        path.write_bytes(content)
    else:
        np.savez(path, **{k: np.asarray(v) for k, v in content.items()})
    return path


def assert_one_line_error(rc: int, out: str, err: str, expected=()) -> str:
    assert rc == 2
    assert out == ""
    assert "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(ERR_PREFIX), err
    for s in expected:
        assert s in err, (s, err)
    return err


@pytest.mark.parametrize("spec,expected", BAD_FILES, ids=[s[1] for s, _ in BAD_FILES])
def test_bad_event_files(tmp_path, capsys, spec, expected):
    path = _make_bad(tmp_path, spec)
    rc, out, err = run_main(["solve", path, *SOLVE_ARGS, "--json"], capsys)
    assert_one_line_error(rc, out, err, expected)
    if spec[1] not in ("outside.txt", "outside_neg.txt", "npz_outside.npz"):
        with pytest.raises(EventFileError) as exc:
            read_event_file(path)
        assert isinstance(exc.value, InputError) and str(exc.value) in err


BAD_OPTIONS = [
    (["--rmax", "0"], ["--rmax", "positive"]),
    (["--rmax", "-1"], ["--rmax"]),
    (["--rmax", "inf"], ["--rmax"]),
    (["--rmax", "abc"], ["--rmax", "invalid float"]),
    (["--tol", "-1e-3"], ["--tol", ">= 0"]),
    (["--rel-tol", "-0.1"], ["--rel-tol", ">= 0"]),
    (["--tol", "0"], ["cannot both be 0"]),
    (["--dist", "0.1,0.2,0.3"], ["--dist", "5", "k1,k2,p1,p2,k3"]),
    (["--dist", "-0.1,0,0,0,x"], ["--dist", "'x'"]),
    (["--init", "1,2"], ["--init", "3", "wx,wy,wz"]),
    (["--init", "1,2,nan"], ["--init", "finite"]),
    (["--init", "-1,2,a"], ["--init"]),
    (["--max-events", "0"], ["--max-events"]),
    (["--time-limit", "0"], ["--time-limit"]),
    (["--max-iterations", "0"], ["--max-iterations", "integer >= 1"]),
    (["--max-iterations", "2.5"], ["--max-iterations", "invalid int"]),
    (["--method", "newton"], ["--method", "invalid choice"]),
    (["--bogus"], ["unrecognized arguments: --bogus"]),
    (["--width", "64.5"], ["--width"]),
    (["--t-ref", "end"], ["--t-ref", "invalid choice"]),
    (["--pair-radius", "-1"], ["--pair-radius must be a finite number >= 0"]),
    (["--taylor-radius", "nan"], ["--taylor-radius must be a finite number >= 0"]),
    (["--pair-tile", "12"], ["--pair-tile must be one of (4, 8, 16, 32, 64)"]),
    (["--pair-tile", "1.5"], ["--pair-tile", "invalid int"]),
]


@pytest.mark.parametrize("extra,expected", BAD_OPTIONS, ids=[" ".join(e) for e, _ in BAD_OPTIONS])
def test_bad_options(window, capsys, extra, expected):
    rc, out, err = run_main(["solve", window["txt"], *SOLVE_ARGS, *extra, "--json"], capsys)
    assert_one_line_error(rc, out, err, expected)


def test_bad_camera_and_missing_arguments(window, capsys):
    argv = ["solve", window["txt"], "--fx", "-40", *SOLVE_ARGS[2:], "--json"]
    assert_one_line_error(*run_main(argv, capsys), ["focal"])
    assert_one_line_error(*run_main(["solve", window["txt"], "--rmax", "1"], capsys),
                          ["required", "--fx"])
    rc, _, err = run_main([], capsys)
    assert rc == 2 and err.startswith("cm-bnb: error: ") and err.count("\n") == 1


def test_missing_and_directory(tmp_path, capsys):
    missing = tmp_path / "nope.txt"
    assert_one_line_error(*run_main(["solve", missing, *SOLVE_ARGS], capsys),
                          ["does not exist", "nope.txt"])
    assert_one_line_error(*run_main(["solve", tmp_path, *SOLVE_ARGS], capsys), ["directory"])


def test_errors_in_subprocess_have_no_traceback(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text(GOOD + "0.003 1 2\n")
    for argv, expected in (
        (["solve", tmp_path / "nope.txt", *SOLVE_ARGS, "--json"], "does not exist"),
        (["solve", bad, *SOLVE_ARGS, "--json"], "line 3"),
        (["solve", bad, *CAM_ARGS, "--rmax", "0", "--json"], "--rmax"),
        (["solve", bad, *SOLVE_ARGS, "--init", "1,2", "--json"], "--init"),
    ):
        proc = run_subprocess(argv)
        assert_one_line_error(proc.returncode, proc.stdout, proc.stderr, [expected])


def test_run_solve_accepts_plain_namespace(window):
    from types import SimpleNamespace

    args = SimpleNamespace(events=str(window["npz"]), fx=FX, fy=FY, cx=CX, cy=CY, width=W,
                           height=H, rmax=3.0, method="gd", init=(0.5, -0.8, 0.7), dist=None)
    r = solve_mod.run_solve(args)
    assert list(r) == list(RESULT_KEYS) and r["method"] == "gd"
    json.dumps(r, allow_nan=False)


def test_settings_errors_carry_their_key_and_are_named_by_option(window):
    from types import SimpleNamespace

    from cm_bnb_ros.errors import ConfigError

    args = SimpleNamespace(events=str(window["npz"]), fx=FX, fy=FY, cx=CX, cy=CY, width=W,
                           height=H, rmax=3.0, method="bnb", tol=0.0, rel_tol=0.0)
    with pytest.raises(ConfigError) as exc:
        solve_mod.run_solve(args)
    assert exc.value.key == "tol"
    assert exc.value.renamed(SETTING_OPTIONS).startswith("--tol and --rel-tol cannot both be 0")
    args.tol, args.max_iterations = 1e-2, 0
    with pytest.raises(ConfigError) as exc:
        solve_mod.run_solve(args)
    assert exc.value.key == "max_iterations"
    assert exc.value.renamed(SETTING_OPTIONS).startswith("--max-iterations must be an integer")


def test_setting_options_are_options_of_the_window_commands():
    from dataclasses import fields

    from cm_bnb_ros.pipeline.pool import PoolConfig
    from cm_bnb_ros.pipeline.solving import SolveSettings

    keys = {f.name for f in fields(SolveSettings)} | {f.name for f in fields(PoolConfig)}
    assert set(SETTING_OPTIONS) <= keys | {"window_s", "max_events", "seed"}  # + the cutter's
    _, subparsers = build_parser()
    estimate = {o for a in subparsers["estimate"]._actions for o in a.option_strings}
    assert set(SETTING_OPTIONS.values()) <= estimate


def test_device_option(window, capsys):
    """--device cpu is the default path; --device cuda on a machine without a usable GPU
    (or with another method) is one clear line and exit 2, naming the option."""
    from cm_bnb_ros.core.bounds import device

    base = ["solve", window["npz"], *CAM_ARGS, "--rmax", "3", "--tol", "1e-2", "--max-events", "60",
            "--max-iterations", "5", "--method", "bnb", "--json"]
    rc, out, _ = run_main(base + ["--device", "cpu"], capsys)
    assert rc == 0 and json.loads(out)["method"] == "bnb"
    rc, _, err = run_main(base + ["--device", "gpu"], capsys)
    assert rc == 2 and "--device must be one of cpu, cuda" in err
    rc, _, err = run_main(base + ["--device", "cuda"], capsys)  # bnb
    assert rc == 2 and "--device cuda runs the bounds of --method bnb-continuous only" in err
    if device._driver_error() is not None or not device._have_numba_cuda():
        rc, _, err = run_main(base + ["--method", "bnb-continuous", "--device", "cuda"], capsys)
        assert rc == 2 and "--device is cuda but" in err and err.count("\n") == 1
