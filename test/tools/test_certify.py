"""``cm-bnb certify`` (cm_bnb_ros.tools.certify): long searches over a recording's windows,
streamed JSON lines, resuming, window selection, and its refusals."""

from __future__ import annotations

import json

import pytest
from bag_factory import WINDOW_S, make_bag

from cm_bnb_ros.errors import ConfigError
from cm_bnb_ros.tools.certify import RECORD_KEYS, parse_selection
from cm_bnb_ros.tools.cli import run_captured

ERR = "cm-bnb certify: error: "


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return make_bag(tmp_path_factory.mktemp("cert") / "syn")


def certify(bag, out, *extra):
    return run_captured(["certify", bag.path, "--window", WINDOW_S, "--rmax", "4",
                         "--max-events", "120", "--out", out, *extra])


def lines(path):
    return [json.loads(s) for s in path.read_text().splitlines()]


def test_certify_streams_one_record_per_chosen_window(bag, tmp_path):
    out = tmp_path / "c.jsonl"
    rc, stdout, err = certify(bag, out, "--windows", "1-2", "--max-iterations", "100000",
                              "--json")
    assert rc == 0, err
    s = json.loads(stdout)
    recs = lines(out)
    assert [r["index"] for r in recs] == [1, 2] and all(list(r) == list(RECORD_KEYS) for r in recs)
    assert s["finished"] == 2 and s["chosen"] == 2 and s["windows"] == bag.n_windows
    for r in recs:  # every window searched to its certificate (no time or box limit hit)
        assert r["status"] == "optimal" and r["certified"] and r["certified_radius"] == 0.0
        assert r["upper_bound"] <= r["contrast"] * 1.01 + 1e-15 and r["runs"] == 1
    assert s["certified"] == 2 and s["statuses"] == {"optimal": 2}


def test_certify_resumes_an_interrupted_run(bag, tmp_path):
    """Window 0 finished, window 1 stopped by its box budget and rerun: with --resume the
    finished window is not searched again and the other continues from its checkpoint,
    reaching what an uninterrupted search reaches."""
    out, ck = tmp_path / "c.jsonl", tmp_path / "ck"
    rc, _, err = certify(bag, out, "--windows", "0-1", "--max-iterations", "100000",
                         "--checkpoint", ck)
    assert rc == 0, err
    whole = lines(out)
    out2 = tmp_path / "d.jsonl"
    out2.write_text(json.dumps(whole[0]) + "\n" + '{"index": 1, "tor')  # torn by a kill
    # the interrupted window's state: its search after 15 boxes
    rc, _, err = certify(bag, tmp_path / "e.jsonl", "--windows", "1", "--max-iterations", "15",
                         "--checkpoint", tmp_path / "ck2")
    assert rc == 0, err
    rc, stdout, err = certify(bag, out2, "--windows", "0-1", "--max-iterations", "100000",
                              "--checkpoint", tmp_path / "ck2", "--resume", "--json")
    assert rc == 0, err
    recs = lines(out2)  # the torn line is cut; window 0's record is kept, not redone
    assert [r["index"] for r in recs] == [0, 1] and recs[0] == whole[0] and recs[1]["runs"] == 2
    for k in ("omega", "contrast", "upper_bound", "status", "iterations", "bound_evaluations"):
        assert recs[1][k] == whole[1][k], k
    assert json.loads(stdout)["finished"] == 2


@pytest.mark.parametrize("extra, text", [
    (["--method", "gd"], "certify runs the branch-and-bound methods"),
    (["--windows", "9"], "beyond the recording's 4 window(s)"),
    (["--windows", "2-1"], "is not an index or a range"),
    (["--resume"], "--resume needs --checkpoint DIR"),
])
def test_certify_refuses_bad_options(bag, tmp_path, extra, text):
    rc, _, err = certify(bag, tmp_path / "c.jsonl", *extra)
    assert rc == 2 and err.startswith(ERR) and text in err, err


def test_certify_refuses_to_overwrite_without_asking(bag, tmp_path):
    out = tmp_path / "c.jsonl"
    out.write_text("")
    rc, _, err = certify(bag, out, "--windows", "0", "--max-iterations", "2")
    assert rc == 2 and "exists: --resume continues its run, --overwrite replaces it" in err
    rc, _, err = certify(bag, out, "--windows", "0", "--max-iterations", "2", "--overwrite")
    assert rc == 0 and len(lines(out)) == 1


def test_parse_selection():
    assert parse_selection(None, 3) == [0, 1, 2]
    assert parse_selection("4,0-2, 2", 5) == [0, 1, 2, 4]
    with pytest.raises(ConfigError, match="'x' is not an index"):
        parse_selection("x", 5)
