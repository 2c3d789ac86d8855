"""``cm-bnb replay`` / ``cm-bnb record``: option and input errors (no ROS traffic).

The live behaviour (publishing, recording, round trip) is tested in test_node_e2e.py.
"""

from __future__ import annotations

import pytest

from cm_bnb_ros.tools.cli import build_parser, main


def run(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_subcommands_listed(capsys):
    _, subs = build_parser()
    assert "replay" in subs and "record" in subs
    rc, out, _ = run(["replay", "--help"], capsys)
    assert rc == 0 and "--rate" in out and "--wait-subscribers" in out and "--no-wait" in out
    rc, out, _ = run(["record", "--help"], capsys)
    assert rc == 0 and "--topics" in out and "--duration" in out


@pytest.mark.parametrize("argv, needle", [
    (["replay", "/nonexistent/bag.mcap"], "no such bag"),
    (["replay", "/nonexistent/bag.mcap", "--rate", "0"], "--rate must be"),
    (["replay", "/nonexistent/bag.mcap", "--start-delay", "nan"],
     "--start-delay must be a finite number >= 0 seconds; got nan"),
    (["replay", "/nonexistent/bag.mcap", "--wait-timeout", "-1"],
     "--wait-timeout must be a finite number >= 0 seconds; got -1.0"),
    (["replay", "/nonexistent/bag.mcap", "--wait-subscribers", "-2"],
     "--wait-subscribers must be an integer >= 0 (0: do not wait); got -2"),
    (["replay", "/nonexistent/bag.mcap", "--settle", "-0.5"],
     "--settle must be a finite number >= 0 seconds; got -0.5"),
    (["replay", "/nonexistent/bag.mcap", "--limit", "-1"],
     "--limit must be an integer >= 0 (0: every message); got -1"),
    (["replay", "x.mcap", "--remap", "a-b"], "--remap expects OLD:=NEW"),
    (["record", "/nonexistent/dir/out.mcap", "--topics", "/a"], "does not exist"),
    (["record", "out.mcap"], "--topics"),
])
def test_bad_input_exits_2_with_one_line(argv, needle, capsys):
    rc, _, err = run(argv, capsys)
    assert rc == 2
    assert needle in err and err.count("\n") == 1


def test_record_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"x")
    rc, _, err = run(["record", str(out), "--topics", "/a"], capsys)
    assert rc == 2 and "exists already" in err
    rc, _, err = run(["record", str(tmp_path), "--topics", "/a"], capsys)
    assert rc == 2 and "exists already" in err


def test_record_stamps_a_message_with_the_middlewares_receive_time():
    """The middleware's receive time when its message info has one; the time of the call
    where it has none (0, missing, or no info at all)."""
    import time

    from cm_bnb_ros.tools.record import received_ns

    assert received_ns({"received_timestamp": 1_700_000_000_123_456_789,
                        "source_timestamp": 1}) == 1_700_000_000_123_456_789
    for info in ({"received_timestamp": 0}, {}, None, {"received_timestamp": None}):
        before = time.time_ns()
        assert before <= received_ns(info) <= time.time_ns()
