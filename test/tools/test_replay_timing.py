"""``cm-bnb replay`` over real DDS (loopback, a private domain): ``--timing`` (every
published message's bag and wall time, the summary's lateness figures, a bad path), and
the wait for subscribers: by default the replay publishes nothing until the events topic
has a subscriber (a recorder started after it receives every message), and gives up with
a message naming that topic (not another replayed one) and ``--no-wait``."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from bag_factory import make_bag
from ros_procs import Proc
from ros_procs import ros_env as make_ros_env
from rosbags.highlevel import AnyReader

from cm_bnb_ros.tools.replay import wait_topics

PY = sys.executable


@pytest.fixture(scope="module")
def ros_env():
    return make_ros_env(domain_offset=37)


def test_timing_lists_every_message_in_order_at_its_spacing(tmp_path, ros_env):
    bag = make_bag(tmp_path / "bag")
    with AnyReader([bag.path]) as r:
        expected = sorted((m[1], m[0].topic) for m in r.messages())
    out = tmp_path / "timing.csv"
    t0 = time.time_ns()
    r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag.path), "--timing",
                        str(out), "--json", "--quiet", "--no-wait"], env=ros_env, capture_output=True,
                       text=True, timeout=120)
    t1 = time.time_ns()
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == summary["total"] == len(expected)
    assert [(int(x["bag_ns"]), x["topic"]) for x in rows] == expected
    wall = [int(x["wall_ns"]) for x in rows]
    assert wall == sorted(wall) and t0 <= wall[0] and wall[-1] <= t1
    # published at the bag's spacing (rate 1): each message is late on its schedule by
    # 0..late_max, so against the first one it is off by at most late_max either way
    # (plus 2 ms: time.time_ns against the perf_counter schedule)
    bag_ns = [int(x["bag_ns"]) for x in rows]
    offsets = np.array([(w - wall[0]) - (b - bag_ns[0]) for w, b in zip(wall, bag_ns)]) / 1e9
    assert 0 <= summary["late_p95_s"] <= summary["late_max_s"]
    assert np.abs(offsets).max() <= summary["late_max_s"] + 0.002
    assert bag_ns[-1] - bag_ns[0] > 0.05e9  # a span the check means something on


def test_timing_path_is_checked_before_replaying(tmp_path, ros_env):
    bag = make_bag(tmp_path / "bag")
    r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag.path), "--timing",
                        str(tmp_path / "no" / "such" / "dir" / "t.csv"), "--no-wait"], env=ros_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "--timing" in r.stderr and "cannot write" in r.stderr
    assert "published" not in r.stderr  # refused before any message


def test_wait_topics_are_the_event_topics_else_those_told():
    types = {"/a/camera_info": "sensor_msgs/msg/CameraInfo", "/imu": "sensor_msgs/msg/Imu",
             "/ev": "event_camera_msgs/msg/EventPacket", "/dvs": "dvs_msgs/msg/EventArray"}
    assert wait_topics(types) == ["/ev", "/dvs"]
    assert wait_topics(types, ["/imu"]) == ["/ev", "/dvs"]  # event topics first
    plain = {k: v for k, v in types.items() if "Event" not in v}
    assert wait_topics(plain, ["/imu"]) == ["/imu"]
    assert wait_topics(plain) == []


def test_replay_waits_for_a_subscriber_on_the_events_topic(tmp_path, ros_env):
    """The plain command, started before anyone subscribes: nothing is lost."""
    bag = make_bag(tmp_path / "bag")
    with AnyReader([bag.path]) as r:
        n_events = sum(1 for m in r.messages() if m[0].topic == "/events")
    rep = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag.path), "--json"], ros_env,
               tmp_path / "replay.log")
    rec = None
    try:
        time.sleep(3.0)  # the replay is up and waiting: nothing published yet
        assert rep.p.poll() is None, rep.text()
        assert "published" not in rep.text()
        out = tmp_path / "rec.mcap"
        rec = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(out), "--topics", "/events",
                    "--json"], ros_env, tmp_path / "record.log")
        assert rep.p.wait(90) == 0, rep.text()
        assert "1 subscriber(s) on /events" in rep.text(), rep.text()
        time.sleep(0.5)
        assert rec.stop(30) == 0, rec.text()
    finally:
        rep.kill()
        if rec is not None:
            rec.kill()
    summary = json.loads(rec.text().strip().splitlines()[-1])
    assert summary["counts"] == {"/events": n_events}, rec.text()
    # the recording's chunks carry their CRC (cm-bnb record writes them)
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(out, "rb") as f:
        crcs = [r.uncompressed_crc for r in StreamReader(f, emit_chunks=True).records
                if isinstance(r, Chunk)]
    assert crcs and all(crcs), crcs
    with open(out, "rb") as f:  # and they hold: the mcap reader validates them
        from mcap.reader import make_reader

        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == n_events


def test_replay_without_subscriber_names_the_events_topic(tmp_path, ros_env):
    bag = make_bag(tmp_path / "bag")  # /camera_info sorts before /events
    r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag.path), "--wait-timeout",
                        "1"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    err = r.stderr.strip().splitlines()[-1]
    assert "subscriber(s) on /events (0) after 1 s" in err and "--no-wait" in err, r.stderr
    assert "camera_info" not in err and "published" not in r.stderr
    # --wait-topic names another one; a topic not replayed is refused before any wait
    r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(bag.path), "--wait-topic",
                        "/nope"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--wait-topic '/nope' is not a replayed topic" in r.stderr
