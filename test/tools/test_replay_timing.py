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

from cm_bnb_ros.errors import BagError
from cm_bnb_ros.tools.replay import BATCH_S, read_ahead, wait_topics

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
    # published at the bag's spacing (rate 1): each message is off its schedule by
    # -BATCH_S..late_max (up to BATCH_S early: the messages due just after the one the
    # replay woke up for go out with it), so against the first one it is off by at most
    # late_max + BATCH_S either way (plus 2 ms: time.time_ns against the perf_counter
    # schedule)
    bag_ns = [int(x["bag_ns"]) for x in rows]
    offsets = np.array([(w - wall[0]) - (b - bag_ns[0]) for w, b in zip(wall, bag_ns)]) / 1e9
    assert 0 <= summary["late_p95_s"] <= summary["late_max_s"]
    assert np.abs(offsets).max() <= summary["late_max_s"] + BATCH_S + 0.002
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


class _Msg:
    def __init__(self, k: int, size: int) -> None:
        self.k, self.data = k, bytes(size)


def _source(n: int, size: int, log: list, fail_at: int = -1):
    for k in range(n):
        if k == fail_at:
            raise BagError(f"message {k} is damaged")
        log.append(k)
        yield _Msg(k, size)


def test_read_ahead_reads_the_first_messages_now_and_the_rest_later():
    """Messages up to the byte limit are read before the first is asked for; every
    message comes out once, in order."""
    log: list[int] = []
    out = read_ahead(_source(10, 100, log), 350)
    assert log == [0, 1, 2, 3]  # 400 bytes: the one that reaches the limit is read too
    got = [m.k for m in out]
    assert got == list(range(10)) and log == list(range(10))


def test_read_ahead_raises_a_damage_after_the_messages_before_it():
    """A read error met while reading ahead comes where it happened, not at once."""
    log: list[int] = []
    out = read_ahead(_source(10, 100, log, fail_at=2), 10_000)
    assert log == [0, 1]
    assert next(out).k == 0 and next(out).k == 1
    with pytest.raises(BagError, match="message 2 is damaged"):
        next(out)


def test_read_ahead_reads_at_least_one_message():
    """A limit below one message's size still reads that message ahead."""
    log: list[int] = []
    out = read_ahead(_source(3, 100, log), 1)
    assert log == [0]
    assert [m.k for m in out] == [0, 1, 2]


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


def test_fastdds_profile_gives_the_segment_unless_the_user_chose_otherwise(tmp_path):
    import xml.etree.ElementTree as ET

    from cm_bnb_ros.errors import ConfigError
    from cm_bnb_ros.tools.replay import SHM_MIB, fastdds_profile

    path, why = fastdds_profile({}, SHM_MIB, str(tmp_path))
    assert path and f"{SHM_MIB} MiB" in why and path in why
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(path).getroot()
    shm = [d for d in root.iterfind("f:transport_descriptors/f:transport_descriptor", ns)
           if d.findtext("f:type", namespaces=ns) == "SHM"]
    assert [int(d.findtext("f:segment_size", namespaces=ns)) for d in shm] == [SHM_MIB << 20]
    part = root.find("f:participant", ns)
    assert part.get("is_default_profile") == "true"
    assert part.findtext("f:rtps/f:useBuiltinTransports", namespaces=ns) == "false"
    used = [t.text for t in part.iterfind("f:rtps/f:userTransports/f:transport_id", ns)]
    kinds = {d.findtext("f:transport_id", namespaces=ns): d.findtext("f:type", namespaces=ns)
             for d in root.iterfind("f:transport_descriptors/f:transport_descriptor", ns)}
    assert sorted(kinds[t] for t in used) == ["SHM", "UDPv4"]  # Fast DDS's built-in pair
    assert fastdds_profile({"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, 4, str(tmp_path))[0]
    for env, needle in (({"FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"}, "FASTRTPS_DEFAULT"),
                        ({"FASTDDS_DEFAULT_PROFILES_FILE": "/x.xml"}, "FASTDDS_DEFAULT"),
                        ({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, "rmw_cyclonedds_cpp")):
        got, why = fastdds_profile(env, SHM_MIB, str(tmp_path / "none"))  # nothing written
        assert got == "" and needle in why
    assert fastdds_profile({}, 0, str(tmp_path / "none")) == (
        "", "--shm-mib 0: the middleware's shared-memory segment")
    for bad in (-1, 1.5, "8", True):
        with pytest.raises(ConfigError, match="--shm-mib"):
            fastdds_profile({}, bad, str(tmp_path))


def _replay_with_a_stalled_recorder(tmp_path, ros_env, extra, stall_s):
    """The bundled ``sim_fast_dense`` events (63 packets of ~118 KB) replayed at 0.5x into
    ``cm-bnb record``, the recorder stopped (SIGSTOP) for ``stall_s`` while the replay
    publishes: ``(recorded, overlapped)``, the packets recorded and whether the stop fell
    within the publishing (by the replay's ``--timing`` wall times)."""
    import signal

    bag = "bags/sim_fast_dense.mcap"
    tmp_path.mkdir()
    timing = tmp_path / "timing.csv"
    rec = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(tmp_path / "rec.mcap"), "--topics",
                "/event_camera/events", "--json"], ros_env, tmp_path / "record.log")
    rep = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "replay", bag, "--topics", "/event_camera/events",
                "--rate", "0.5", "--timing", str(timing), *extra], ros_env, tmp_path / "replay.log")
    try:
        rep.wait_for("publishing in 1 s", 90)
        time.sleep(1.15)  # the replay publishes from ~1 s to ~1.5 s after that line
        t_stop = time.time_ns()
        rec.p.send_signal(signal.SIGSTOP)
        time.sleep(stall_s)
        t_cont = time.time_ns()
        rec.p.send_signal(signal.SIGCONT)
        assert rep.p.wait(90) == 0, rep.text()
        time.sleep(0.5)
        assert rec.stop(30) == 0, rec.text()
    finally:
        rec.p.send_signal(signal.SIGCONT)
        rep.kill()
        rec.kill()
    with open(timing, newline="") as f:
        wall = [int(x["wall_ns"]) for x in csv.DictReader(f)]
    summary = json.loads(rec.text().strip().splitlines()[-1])
    overlapped = sum(t_stop <= w <= t_cont for w in wall) >= 10
    return summary["counts"].get("/event_camera/events", 0), overlapped, rep.text()


def test_a_subscriber_held_up_for_a_moment_loses_no_packet(tmp_path, ros_env):
    """The plain replay (its 32 MiB shared-memory segment) into a recorder stopped for
    0.25 s while ~30 packets (3.7 MB) are published: every packet arrives. With the
    middleware's 512 KiB segment (``--shm-mib 0``) the same stall loses packets: the
    check above is not one that passes anyway."""
    n, overlapped, log = _replay_with_a_stalled_recorder(tmp_path / "a", ros_env, [], 0.25)
    assert overlapped, log  # the stall fell within the publishing
    assert "transport: a 32 MiB shared-memory segment" in log, log
    assert n == 63, log
    n0, overlapped0, log0 = _replay_with_a_stalled_recorder(tmp_path / "b", ros_env,
                                                            ["--shm-mib", "0"], 0.25)
    assert overlapped0 and "--shm-mib 0" in log0, log0
    assert n0 < 63, log0
