"""``cm-bnb solve``'s long searches (cm_bnb_ros.tools.long_search): checkpoints, resuming,
progress lines, signals, and the refusals of options that do not fit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import REPO_ROOT

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.synthetic import synthetic_events
from cm_bnb_ros.tools.cli import run_captured

CAM = CameraModel(40.0, 42.0, 15.3, 11.7, 32, 24)
CAM_ARGS = ["--fx", "40", "--fy", "42", "--cx", "15.3", "--cy", "11.7", "--width", "32",
            "--height", "24"]
ERR = "cm-bnb solve: error: "


@pytest.fixture(scope="module")
def events(tmp_path_factory):
    t, x, y, p = synthetic_events(CAM, (1.5, -1.0, 2.0), 150, 0.01, n_segments=3,
                                  noise_fraction=0.1, seed=14)
    path = tmp_path_factory.mktemp("ls") / "events.npz"
    np.savez(path, t=t, x=x, y=y, p=p)
    return path


def solve(*argv):
    rc, out, err = run_captured(["solve", *argv])
    return rc, out, err


def test_checkpoint_then_resume_reaches_the_uninterrupted_result(events, tmp_path):
    base = [str(events), *CAM_ARGS, "--rmax", "4", "--tol", "3e-3", "--json"]
    rc, out, _ = solve(*base, "--max-iterations", "100000")
    whole = json.loads(out)
    assert rc == 0 and whole["status"] == "optimal" and whole["runs"] == 1
    ck = tmp_path / "c.npz"
    rc, out, _ = solve(*base, "--max-iterations", "20", "--checkpoint", ck)
    part = json.loads(out)
    assert rc == 0 and part["status"] == "iteration_limit" and ck.exists()
    rc, out, _ = solve(*base, "--max-iterations", "100000", "--resume", ck)
    final = json.loads(out)
    assert rc == 0 and final["runs"] == 2
    for k in ("omega", "contrast", "upper_bound", "status", "iterations", "bound_evaluations",
              "certified_radius"):
        assert final[k] == whole[k], k


def test_resume_is_refused_for_other_settings_or_a_missing_file(events, tmp_path):
    ck = tmp_path / "c.npz"
    base = [str(events), *CAM_ARGS, "--tol", "3e-3", "--max-iterations", "5"]
    assert solve(*base, "--rmax", "4", "--checkpoint", ck)[0] == 0
    rc, _, err = solve(*base, "--rmax", "5", "--resume", ck)
    assert rc == 2 and err.startswith(ERR) and "other settings: r_max 4.0 (now 5.0)" in err
    rc, _, err = solve(*base, "--rmax", "4", "--t-ref", "start", "--resume", ck)
    assert rc == 2 and "another window" in err and "--t-ref" in err
    rc, _, err = solve(*base, "--rmax", "4", "--resume", tmp_path / "none.npz")
    assert rc == 2 and "none.npz: no such checkpoint file" in err


@pytest.mark.parametrize("extra, text", [
    (["--method", "gd", "--checkpoint", "x.npz"], "apply to the branch-and-bound methods"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
    (["--workers", "0"], "--workers must be a positive integer"),
    (["--progress-every", "0"], "--progress-every must be a positive number"),
    (["--checkpoint-every", "nan"], "--checkpoint-every must be a positive number"),
    (["--order", "random"], "invalid choice: 'random'"),
    (["--threads", "0"], "--threads must be an integer >= 1"),
])
def test_bad_long_search_options(events, tmp_path, extra, text):
    rc, _, err = solve(str(events), *CAM_ARGS, "--rmax", "4", "--max-iterations", "5", *extra)
    assert rc == 2 and text in err, err


def test_progress_lines_fall_to_the_certificate(events, tmp_path):
    pr = tmp_path / "p.jsonl"
    rc, out, _ = solve(str(events), *CAM_ARGS, "--rmax", "4", "--tol", "3e-3", "--json",
                       "--max-iterations", "100000", "--progress", pr, "--progress-every", "1e-6")
    res = json.loads(out)
    lines = [json.loads(s) for s in pr.read_text().splitlines()]
    assert rc == 0 and len(lines) > 5 and lines[-1]["final"] and not lines[0]["final"]
    assert lines[-1]["iterations"] == res["iterations"]
    assert lines[-1]["upper"] == res["upper_bound"] and lines[-1]["certified_radius"] == 0.0
    assert [d["iterations"] for d in lines] == sorted(d["iterations"] for d in lines)
    assert all(a["upper"] >= b["upper"] for a, b in zip(lines, lines[1:]))


def test_sigint_interrupts_with_the_result_and_a_checkpoint(events, tmp_path):
    """A real process: SIGINT mid-search ends it with status interrupted (exit 130), its
    result printed and its checkpoint saved; resuming certifies."""
    big = tmp_path / "big.npz"
    t, x, y, p = synthetic_events(CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96), (1.0, -2.0, 1.5),
                                  3000, 0.01, n_segments=3, noise_fraction=0.1, seed=3)
    np.savez(big, t=t, x=x, y=y, p=p)
    ck = tmp_path / "c.npz"
    cam = ["--fx", "100", "--fy", "100", "--cx", "63.5", "--cy", "47.5", "--width", "128",
           "--height", "96"]
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "cm_bnb_ros.tools.cli", "solve", str(big), *cam,
                             "--rmax", "8", "--rel-tol", "1e-4", "--time-limit", "600",
                             "--checkpoint", str(ck), "--progress", "-", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=REPO_ROOT)
    try:
        deadline = time.monotonic() + 120
        line = ""
        while time.monotonic() < deadline and '"iterations"' not in line:
            line = proc.stderr.readline()  # a progress line: the search itself is running
        assert '"iterations"' in line, "no progress line within 120 s"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    res = json.loads(out)
    assert proc.returncode == 130 and res["status"] == "interrupted" and not res["certified"]
    assert ck.exists()
    rc, out, _ = solve(str(big), *cam, "--rmax", "8", "--rel-tol", "1e-4", "--max-iterations", "1",
                       "--resume", ck, "--json")
    again = json.loads(out)
    assert rc == 0 and again["runs"] == 2 and again["iterations"] == res["iterations"] + 1
    assert again["upper_bound"] <= res["upper_bound"]


def test_workers_search_the_window_with_the_same_certificate(events):
    """``--workers 2``: the boxes' bounds on two local processes; the search certifies the
    same optimum as one process (within the tolerance) and its bound is valid."""
    base = [str(events), *CAM_ARGS, "--rmax", "4", "--tol", "3e-3", "--json",
            "--max-iterations", "100000"]
    rc, out, err = solve(*base)
    one = json.loads(out)
    rc2, out2, err2 = solve(*base, "--workers", "2")
    two = json.loads(out2)
    assert rc == rc2 == 0, err2
    assert one["status"] == two["status"] == "optimal" and two["certified_radius"] == 0.0
    assert abs(two["contrast"] - one["contrast"]) <= 3e-3
    assert two["upper_bound"] >= one["contrast"] - 1e-12


def test_an_unreachable_scheduler_is_a_clear_error(events):
    rc, _, err = solve(str(events), *CAM_ARGS, "--rmax", "4", "--max-iterations", "5",
                       "--scheduler", "tcp://127.0.0.1:9")
    assert rc == 2 and err.startswith(ERR + "--scheduler 'tcp://127.0.0.1:9': cannot reach"), err
