"""``cm-bnb replay --timing``: every published message's bag and wall time, over real DDS
(loopback, a private domain); its summary's lateness figures; a bad ``--timing`` path."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from bag_factory import make_bag
from ros_procs import ros_env as make_ros_env
from rosbags.highlevel import AnyReader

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
                        str(out), "--json", "--quiet"], env=ros_env, capture_output=True,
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
                        str(tmp_path / "no" / "such" / "dir" / "t.csv")], env=ros_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "--timing" in r.stderr and "cannot write" in r.stderr
    assert "published" not in r.stderr  # refused before any message
