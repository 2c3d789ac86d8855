"""Tests of cm_bnb_ros.io.results and cm_bnb_ros.io.results_csv: WindowResult records and
their rows, the MCAP results bag (round trip, streaming, crash recovery, corrupt bags) and
the CSV form."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cm_bnb_ros.core.result import SolveResult, Status, WindowResult
from cm_bnb_ros.errors import BagError, InputError
from cm_bnb_ros.io.bags import iter_messages, open_bag
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.io.results import (
    CSV_COLUMNS,
    DEFAULT_REPORT_TOPIC,
    DEFAULT_TOPIC,
    REPORT_KEYS,
    ResultsMcapWriter,
    from_row,
    read_results_mcap,
    to_row,
    write_results_mcap,
)
from cm_bnb_ros.io.results_csv import ResultsCsvWriter, read_results_csv, write_results_csv
from cm_bnb_ros.pipeline.windows import Window

NAN = float("nan")


def rec(i: int, **kw) -> WindowResult:
    base = dict(index=i, start_ns=1_000_000_000 + i * 10_000_000,
                end_ns=1_000_000_000 + (i + 1) * 10_000_000,
                stamp_ns=1_005_000_000 + i * 10_000_000, frame_id="davis_optical",
                omega=np.array([0.1 * i, -2.0 / 3.0, 1e-300]), contrast=12.5 + i,
                upper_bound=13.0 + i, gap=0.5, status="optimal", iterations=40 + i,
                bound_evaluations=300, n_events=5000, n_total=7000, seconds=1.25,
                method="bnb")
    base.update(kw)
    return WindowResult(**base)


RECORDS = [rec(0, certified_radius=0.0), rec(1, status="time_limit", gap=0.75,
                                             certified_radius=3.25, lost_packets=2,
                                             lost_ns=1_500_000), rec(2, upper_bound=NAN, gap=NAN,
           status="converged", method="gd", omega=np.array([NAN, 1.0, -1.0])),
           rec(3, status="error", contrast=float("inf"), frame_id="a,b \"quoted\"")]


# ================================================================================ records
@pytest.mark.parametrize("kw, match", [
    (dict(index=1.0), "index must be an integer"), (dict(index=True), "index must be an integer"),
    (dict(n_events=-1), "n_events must be >= 0"), (dict(end_ns=0), "end_ns=0 is before"),
    (dict(omega=[1.0, 2.0]), "3 numbers"), (dict(omega="abc"), "3 numbers"),
    (dict(contrast="1"), "contrast must be a number"), (dict(status=3), "status 3 is not one of"),
    (dict(status="failed"), "status 'failed' is not one of"),
    (dict(frame_id=None), "frame_id must be a string"),
    (dict(certified_radius=-0.5), "certified_radius must be >= 0 rad/s or NaN"),
    (dict(certified_radius="0"), "certified_radius must be a number"),
])
def test_record_validation(kw: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        rec(0, **kw)


def test_record_equality_to_dict_and_solved() -> None:
    r = RECORDS[2]
    assert r == rec(2, upper_bound=NAN, gap=NAN, status="converged", method="gd",
                    omega=np.array([NAN, 1.0, -1.0]))            # NaN == NaN here
    assert r != RECORDS[1] and rec(0) != rec(0, seconds=1.5) and rec(0) != rec(0, frame_id="x")
    assert not r.omega.flags.writeable
    d = rec(1).to_dict()
    assert d["omega"] == [0.1, -2.0 / 3.0, 1e-300] and d["index"] == 1 and d["method"] == "bnb"
    assert d["status"] == "optimal" and type(d["status"]) is str
    w = Window(index=7, start_ns=100, end_ns=201, frame_id="cam",
               events=Events.from_arrays([1], [2], [150], [1]), n_total=900, capped=True)
    res = SolveResult(omega=np.array([1.0, 2.0, 3.0]), contrast=5.0, upper_bound=5.5, gap=0.5,
                      status="optimal", iterations=9, bound_evaluations=99, n_events=1,
                      n_total=1, seconds=0.1, method="bnb", objective="discrete")
    r = WindowResult.solved(index=w.index, start_ns=w.start_ns, end_ns=w.end_ns,
                            frame_id=w.frame_id, result=res, contrast=res.contrast,
                            n_total=w.n_total)
    assert (r.index, r.start_ns, r.end_ns, r.stamp_ns, r.frame_id) == (7, 100, 201, 150, "cam")
    assert r.stamp_ns == w.stamp_ns   # the window centre, as files stamp it
    assert (r.n_events, r.n_total, r.iterations, r.status) == (1, 900, 9, "optimal")
    assert r.omega.tolist() == [1.0, 2.0, 3.0]


def test_rows() -> None:
    row = to_row(RECORDS[1])
    assert list(row) == list(CSV_COLUMNS) and all(type(v) is str for v in row.values())
    assert (row["status"], row["gap"], row["omega_y"], row["omega_z"], row["stamp_ns"]) == (
        "time_limit", "0.75", "-0.6666666666666666", "1e-300", "1015000000")
    assert to_row(RECORDS[2])["upper_bound"] == "nan" and to_row(RECORDS[3])["contrast"] == "inf"
    assert (to_row(RECORDS[0])["certified_radius"], row["certified_radius"],
            to_row(RECORDS[2])["certified_radius"]) == ("0.0", "3.25", "nan")
    for r in RECORDS:
        back = from_row(to_row(r))
        assert back == r and isinstance(back, WindowResult) and back.status is r.status
    with pytest.raises(InputError, match="status 'failed' is not one of"):
        from_row({**to_row(RECORDS[0]), "status": "failed"})
    with pytest.raises(InputError, match="column 'method' is missing"):
        from_row({k: v for k, v in to_row(RECORDS[0]).items() if k != "method"})
    # an older row, without certified_radius: NaN (nothing known), the rest as written
    old = from_row({k: v for k, v in to_row(RECORDS[1]).items() if k != "certified_radius"})
    assert np.isnan(old.certified_radius) and old == replace(RECORDS[1], certified_radius=NAN)
    assert (old.lost_packets, old.lost_ns) == (2, 1_500_000)


# =================================================================================== MCAP
def test_mcap_round_trip_and_message_contents(tmp_path: Path) -> None:
    path = write_results_mcap(tmp_path / "res", RECORDS)
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "res.mcap"]
    assert read_results_mcap(path) == RECORDS
    assert read_results_mcap(path / "res.mcap") == RECORDS   # the bare file too
    with open_bag(path) as bag:
        assert bag.topics[DEFAULT_TOPIC].msgtype == "geometry_msgs/msg/TwistStamped"
        assert bag.topics[DEFAULT_REPORT_TOPIC].msgtype == "diagnostic_msgs/msg/DiagnosticStatus"
        assert bag.topics[DEFAULT_TOPIC].count == bag.topics[DEFAULT_REPORT_TOPIC].count == 4
    msgs = list(iter_messages(path))
    twists = [m for m in msgs if m.topic == DEFAULT_TOPIC]
    reports = [m for m in msgs if m.topic == DEFAULT_REPORT_TOPIC]
    t1 = twists[1]
    assert t1.timestamp_ns == RECORDS[1].stamp_ns
    assert (t1.message.header.stamp.sec, t1.message.header.stamp.nanosec) == (1, 15_000_000)
    assert t1.message.header.frame_id == "davis_optical"
    a, lin = t1.message.twist.angular, t1.message.twist.linear
    assert [a.x, a.y, a.z] == RECORDS[1].omega.tolist() and [lin.x, lin.y, lin.z] == [0, 0, 0]
    r = reports[1].message
    assert (r.name, r.message, r.hardware_id, r.level) == ("bnb", "time_limit",
                                                           "davis_optical", 1)
    assert [kv.key for kv in r.values] == list(REPORT_KEYS)
    assert {kv.key: kv.value for kv in r.values}["gap"] == "0.75"
    assert [m.message.level for m in reports] == [0, 1, 0, 2]   # OK, WARN, OK, ERROR


def test_every_status_has_its_report_level(tmp_path: Path) -> None:
    levels = {"optimal": 0, "converged": 0, "error": 2}   # diagnostic_msgs OK / ERROR; WARN else
    recs = [rec(i, status=s) for i, s in enumerate(Status)]
    path = write_results_mcap(tmp_path / "all", recs)
    reports = [m.message for m in iter_messages(path, [DEFAULT_REPORT_TOPIC])]
    assert [(r.message, r.level) for r in reports] == [(s.value, levels.get(s.value, 1))
                                                       for s in Status]
    assert read_results_mcap(path) == recs


def test_mcap_custom_topics(tmp_path: Path) -> None:
    path = write_results_mcap(tmp_path / "res", RECORDS[:2], topic="/a/twist",
                              report_topic="/a/report")
    assert read_results_mcap(path, topic="/a/twist", report_topic="/a/report") == RECORDS[:2]
    with pytest.raises(BagError, match="has no topic /cm_bnb/report"):
        read_results_mcap(path)


def test_streaming_writer_puts_every_record_on_disk(tmp_path: Path) -> None:
    path = tmp_path / "run"
    w = ResultsMcapWriter(path)
    for k, r in enumerate(RECORDS[:3]):
        w.append(r)
        snap = tmp_path / f"crash{k}"          # what a crash right now would leave behind
        shutil.copytree(path, snap)
        assert not (snap / "metadata.yaml").exists()
        with pytest.raises(BagError, match=f"was not closed .* holds {k + 1} complete record"):
            read_results_mcap(snap)
        assert read_results_mcap(snap, allow_partial=True) == RECORDS[:k + 1]
    w.close()
    w.close()  # idempotent
    assert w.count == 3 and read_results_mcap(path) == RECORDS[:3]
    with pytest.raises(BagError, match="is closed"):
        w.append(RECORDS[3])


def test_flush_every_batches_chunks(tmp_path: Path) -> None:
    path = tmp_path / "run"
    w = ResultsMcapWriter(path, flush_every=2)
    w.extend(RECORDS[:3])
    shutil.copytree(path, tmp_path / "snap")
    assert read_results_mcap(tmp_path / "snap", allow_partial=True) == RECORDS[:2]
    w.flush()
    shutil.copytree(path, tmp_path / "snap2")
    assert read_results_mcap(tmp_path / "snap2", allow_partial=True) == RECORDS[:3]
    w.close()
    assert read_results_mcap(path) == RECORDS[:3]


def test_context_manager_finishes_the_bag_on_an_exception(tmp_path: Path) -> None:
    path = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with ResultsMcapWriter(path) as w:
            w.append(RECORDS[0])
            raise RuntimeError("solver crashed")
    assert read_results_mcap(path) == RECORDS[:1]


def test_truncated_bag_recovers_complete_records(tmp_path: Path) -> None:
    path = tmp_path / "run"
    with ResultsMcapWriter(path) as w:
        w.extend(RECORDS)
    data = (path / "run.mcap").read_bytes()
    size = len(data)
    got_counts = []
    for cut in (size - 10, size // 2, size // 3, 40):
        bad = tmp_path / f"cut{cut}"
        bad.mkdir()
        (bad / "cut.mcap").write_bytes(data[:cut])
        with pytest.raises(BagError):
            read_results_mcap(bad)
        got = read_results_mcap(bad, allow_partial=True)
        assert got == RECORDS[:len(got)]
        got_counts.append(len(got))
    assert got_counts[0] == 4 and got_counts[-1] == 0 and got_counts[1] >= 1


def test_crash_between_twist_and_report_drops_the_unpaired_twist(tmp_path: Path) -> None:
    path = tmp_path / "run"
    w = ResultsMcapWriter(path)
    w.append(RECORDS[0])
    twist, _report = w._messages(RECORDS[1])
    w._writer.write(w._twist, RECORDS[1].stamp_ns, twist)  # the report never came
    w._pending = 1
    w.flush()
    shutil.copytree(path, tmp_path / "snap")
    assert read_results_mcap(tmp_path / "snap", allow_partial=True) == RECORDS[:1]
    w.close()
    with pytest.raises(BagError, match="1 twist message.* have no report"):
        read_results_mcap(path)   # a finished bag must pair exactly


def test_writer_errors(tmp_path: Path) -> None:
    write_results_mcap(tmp_path / "res", RECORDS[:1])
    with pytest.raises(BagError, match="already exists"):
        ResultsMcapWriter(tmp_path / "res")
    with pytest.raises(BagError, match="does not exist"):
        ResultsMcapWriter(tmp_path / "no" / "res")
    with pytest.raises(InputError, match="flush_every"):
        ResultsMcapWriter(tmp_path / "x", flush_every=0)
    with pytest.raises(InputError, match="must differ"):
        ResultsMcapWriter(tmp_path / "x", topic="/a", report_topic="/a")
    with ResultsMcapWriter(tmp_path / "y") as w:
        with pytest.raises(InputError, match="expected a WindowResult"):
            w.append({"index": 0})  # type: ignore[arg-type]
        with pytest.raises(InputError, match="does not fit a ROS time stamp"):
            w.append(rec(0, start_ns=-20, end_ns=0, stamp_ns=-10))
        w.append(RECORDS[0])
    assert read_results_mcap(tmp_path / "y") == RECORDS[:1]  # nothing lost by the errors


def test_disk_failures_are_bag_errors(tmp_path: Path, monkeypatch) -> None:
    from rosbags.rosbag2 import Writer

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    w = ResultsMcapWriter(tmp_path / "a")
    w.append(RECORDS[0])
    monkeypatch.setattr(w._writer, "write", boom)
    with pytest.raises(BagError, match="cannot write to .*No space left"):
        w.append(RECORDS[1])
    monkeypatch.setattr(w._writer, "close", boom)
    with pytest.raises(BagError, match="cannot finish .*allow_partial=True"):
        w.close()
    assert read_results_mcap(tmp_path / "a", allow_partial=True) == RECORDS[:1]
    monkeypatch.setattr(Writer, "open", boom)
    with pytest.raises(BagError, match="cannot create the results bag"):
        ResultsMcapWriter(tmp_path / "b")


def test_damaged_message_in_an_unfinished_bag(tmp_path: Path) -> None:
    w = ResultsMcapWriter(tmp_path / "a")
    w.append(RECORDS[0])
    w._writer.write(w._report, 5, b"\x00\x01garbage")
    w._pending = 1
    w.flush()
    shutil.copytree(tmp_path / "a", tmp_path / "snap")
    w.close()
    with pytest.raises(BagError, match="DiagnosticStatus message cannot be decoded"):
        read_results_mcap(tmp_path / "snap", allow_partial=True)


def _bag_with(path: Path, twists: list[WindowResult], reports: list[dict] | None,
              report_type: str = "diagnostic_msgs/msg/DiagnosticStatus") -> Path:
    """A bag with hand-made twist and report messages (reports as key/value dicts)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        ct = w.add_connection(DEFAULT_TOPIC, "geometry_msgs/msg/TwistStamped", typestore=ts)
        cr = w.add_connection(DEFAULT_REPORT_TOPIC, report_type, typestore=ts)
        V = T["geometry_msgs/msg/Vector3"]
        for r in twists:
            hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=r.stamp_ns // 10**9, nanosec=r.stamp_ns % 10**9), frame_id=r.frame_id)
            m = T["geometry_msgs/msg/TwistStamped"](header=hdr, twist=T["geometry_msgs/msg/Twist"](
                linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=float(r.omega[0]),
                                                         y=float(r.omega[1]),
                                                         z=float(r.omega[2]))))
            w.write(ct, r.stamp_ns, ts.serialize_cdr(m, "geometry_msgs/msg/TwistStamped"))
        for k, values in enumerate(reports or []):
            kvs = [T["diagnostic_msgs/msg/KeyValue"](key=a, value=b) for a, b in values.items()]
            m = T[report_type](level=0, name="bnb", message="optimal", hardware_id="",
                               values=kvs)
            w.write(cr, 10 + k, ts.serialize_cdr(m, report_type))
    return path


def test_corrupt_or_foreign_results_bags(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no such results bag"):
        read_results_mcap(tmp_path / "missing")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(BagError, match="not a ROS bag"):
        read_results_mcap(junk)
    good = {"format": "1", **to_row(rec(0))}
    # a report that is not ours
    p = _bag_with(tmp_path / "foreign", [], [{"a": "b"}])
    with pytest.raises(BagError, match="not a cm_bnb report"):
        read_results_mcap(p)
    # a value that does not parse
    p = _bag_with(tmp_path / "badvalue", [rec(0)], [{**good, "iterations": "many"}])
    with pytest.raises(BagError, match="column 'iterations' is 'many', not an integer"):
        read_results_mcap(p)
    missing = {k: v for k, v in good.items() if k != "seconds"}
    p = _bag_with(tmp_path / "missingkey", [rec(0)], [missing])
    with pytest.raises(BagError, match="column 'seconds' is missing"):
        read_results_mcap(p)
    # a report without its twist / a twist that disagrees
    p = _bag_with(tmp_path / "notwist", [], [good])
    with pytest.raises(BagError, match="window 0 .* no matching twist"):
        read_results_mcap(p)
    p = _bag_with(tmp_path / "othertwist", [rec(0, omega=np.zeros(3))], [good])
    with pytest.raises(BagError, match="no matching twist"):
        read_results_mcap(p)
    assert read_results_mcap(_bag_with(tmp_path / "ok", [rec(0)], [good])) == [rec(0)]
    # a bag of something else entirely
    p = _bag_with(tmp_path / "twists_only", [rec(0)], None)
    with open_bag(p) as bag:
        assert DEFAULT_REPORT_TOPIC in bag.topics   # the topic exists, with no messages
    with pytest.raises(BagError, match="1 twist message.* have no report"):
        read_results_mcap(p)
    # a damaged finished bag (bytes flipped in the middle of the data)
    path = write_results_mcap(tmp_path / "flip", RECORDS)
    data = bytearray((path / "flip.mcap").read_bytes())
    data[len(data) // 3: len(data) // 3 + 40] = b"\xff" * 40
    (path / "flip.mcap").write_bytes(bytes(data))
    with pytest.raises(BagError):
        read_results_mcap(path)


# ==================================================================================== CSV
def test_csv_round_trip_and_header(tmp_path: Path) -> None:
    p = write_results_csv(tmp_path / "r.csv", RECORDS)
    lines = p.read_text().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS) and len(lines) == 5
    assert read_results_csv(p) == RECORDS
    assert write_results_csv(tmp_path / "empty.csv", []) and \
        read_results_csv(tmp_path / "empty.csv") == []


# The bytes written before results had certified_radius (format 1; the same as the old
# EstimateRecord's CSV before results were WindowResult).
GOLDEN_CSV_V1 = (
    b"index,start_ns,end_ns,stamp_ns,frame_id,omega_x,omega_y,omega_z,contrast,upper_bound,gap,"
    b"status,iterations,bound_evaluations,n_events,n_total,seconds,method\n"
    b"0,1000000000,1010000000,1005000000,davis_optical,0.0,-0.6666666666666666,1e-300,12.5,13.0,"
    b"0.5,optimal,40,300,5000,7000,1.25,bnb\n"
    b"1,1010000000,1020000000,1015000000,davis_optical,0.1,-0.6666666666666666,1e-300,13.5,14.0,"
    b"0.75,time_limit,41,300,5000,7000,1.25,bnb\n"
    b"2,1020000000,1030000000,1025000000,davis_optical,nan,1.0,-1.0,14.5,nan,nan,converged,42,"
    b"300,5000,7000,1.25,gd\n"
    b'3,1030000000,1040000000,1035000000,"a,b ""quoted""",0.30000000000000004,'
    b"-0.6666666666666666,1e-300,inf,16.0,0.5,error,43,300,5000,7000,1.25,bnb\n")


# The bytes written now: the same with certified_radius after gap, and the loss.
GOLDEN_CSV = (
    b"index,start_ns,end_ns,stamp_ns,frame_id,omega_x,omega_y,omega_z,contrast,upper_bound,gap,"
    b"certified_radius,status,iterations,bound_evaluations,n_events,n_total,seconds,method,"
    b"lost_packets,lost_ns\n"
    b"0,1000000000,1010000000,1005000000,davis_optical,0.0,-0.6666666666666666,1e-300,12.5,13.0,"
    b"0.5,0.0,optimal,40,300,5000,7000,1.25,bnb,0,0\n"
    b"1,1010000000,1020000000,1015000000,davis_optical,0.1,-0.6666666666666666,1e-300,13.5,14.0,"
    b"0.75,3.25,time_limit,41,300,5000,7000,1.25,bnb,2,1500000\n"
    b"2,1020000000,1030000000,1025000000,davis_optical,nan,1.0,-1.0,14.5,nan,nan,nan,converged,"
    b"42,300,5000,7000,1.25,gd,0,0\n"
    b'3,1030000000,1040000000,1035000000,"a,b ""quoted""",0.30000000000000004,'
    b"-0.6666666666666666,1e-300,inf,16.0,0.5,nan,error,43,300,5000,7000,1.25,bnb,0,0\n")


def test_csv_bytes_are_unchanged(tmp_path: Path) -> None:
    assert write_results_csv(tmp_path / "r.csv", RECORDS).read_bytes() == GOLDEN_CSV


def test_older_results_files_without_certified_radius_are_read(tmp_path: Path) -> None:
    """A format-1 CSV (no certified_radius, lost_packets, lost_ns columns) and a format-1
    results bag (reports without those keys) read back with the radius NaN and no loss; a
    header with an optional column elsewhere, or another column missing, is still
    refused."""
    old = [replace(r, certified_radius=NAN, lost_packets=0, lost_ns=0) for r in RECORDS]
    p = tmp_path / "v1.csv"
    p.write_bytes(GOLDEN_CSV_V1)
    back = read_results_csv(p)
    assert back == old and all(np.isnan(r.certified_radius) for r in back)
    lines = GOLDEN_CSV.decode().splitlines()
    cols = lines[0].split(",")
    moved = cols[:11] + cols[12:] + ["certified_radius"]
    p.write_text(",".join(moved) + "\n")
    with pytest.raises(InputError, match="line 1 is not the results header"):
        read_results_csv(p)
    p.write_text(",".join(c for c in cols if c != "seconds") + "\n")
    with pytest.raises(InputError, match="line 1 is not the results header"):
        read_results_csv(p)
    v2 = ("certified_radius", "lost_packets", "lost_ns")
    reports = [{"format": "1", **{k: v for k, v in to_row(r).items() if k not in v2}}
               for r in RECORDS[:2]]
    bag = _bag_with(tmp_path / "v1", RECORDS[:2], reports)
    assert read_results_mcap(bag) == old[:2]


def test_objective_values_and_covariance_are_not_written(tmp_path: Path) -> None:
    """A result's ``objective``, ``init_objective`` and ``covariance`` change no byte of the
    CSV and no value of the MCAP bag's messages; records read back have them unset."""
    full = [replace(r, objective=0.25 * r.index + 1.0, init_objective=0.5,
                    covariance=np.diag([1e-4, 2e-4, 3e-4])) for r in RECORDS]
    assert write_results_csv(tmp_path / "r.csv", full).read_bytes() == GOLDEN_CSV
    plain = write_results_mcap(tmp_path / "plain", RECORDS)
    rich = write_results_mcap(tmp_path / "rich", full)

    def contents(path: Path) -> list:
        out = []
        for m in iter_messages(path):
            if m.topic == DEFAULT_REPORT_TOPIC:
                out.append((m.timestamp_ns, [(kv.key, kv.value) for kv in m.message.values]))
            else:
                a = m.message.twist.angular
                out.append((m.timestamp_ns, m.message.header.frame_id, repr([a.x, a.y, a.z])))
        return out

    assert contents(rich) == contents(plain)
    for back in (read_results_csv(tmp_path / "r.csv"), read_results_mcap(rich)):
        assert back == RECORDS
        assert all(np.isnan(b.objective) and np.isnan(b.init_objective) and b.covariance is None
                   for b in back)


def test_csv_streaming_writer_flushes_each_row(tmp_path: Path) -> None:
    p = tmp_path / "r.csv"
    with ResultsCsvWriter(p) as w:
        for k, r in enumerate(RECORDS):
            w.append(r)
            assert read_results_csv(p) == RECORDS[:k + 1]   # readable while being written
    assert w.count == 4
    with pytest.raises(InputError, match="is closed"):
        w.append(RECORDS[0])
    with pytest.raises(InputError, match="already exists"):
        ResultsCsvWriter(p)
    with pytest.raises(InputError, match="cannot create"):
        ResultsCsvWriter(tmp_path / "no" / "r.csv")
    with ResultsCsvWriter(tmp_path / "s.csv") as w2:
        with pytest.raises(InputError, match="expected a WindowResult"):
            w2.append(SimpleNamespace())  # type: ignore[arg-type]


def test_csv_errors(tmp_path: Path) -> None:
    header = ",".join(CSV_COLUMNS)
    row = ",".join(to_row(rec(0))[c] for c in CSV_COLUMNS)

    def put(text: str | bytes) -> Path:
        p = tmp_path / "bad.csv"
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return p

    with pytest.raises(InputError, match="no such results file"):
        read_results_csv(tmp_path / "none.csv")
    with pytest.raises(InputError, match="is a directory"):
        read_results_csv(tmp_path)
    with pytest.raises(InputError, match="is empty"):
        read_results_csv(put(""))
    with pytest.raises(InputError, match="line 1 is not the results header"):
        read_results_csv(put("a,b,c\n" + row + "\n"))
    with pytest.raises(InputError, match="line 3: expected 21 fields, got 3"):
        read_results_csv(put(f"{header}\n{row}\n1,2,3\n"))
    with pytest.raises(InputError, match="line 2: column 'seconds' is 'soon', not a number"):
        read_results_csv(put(f"{header}\n{row.replace(',1.25,', ',soon,')}\n"))
    with pytest.raises(InputError, match="line 2: WindowResult.n_events must be >= 0"):
        read_results_csv(put(f"{header}\n{row.replace(',5000,', ',-5,')}\n"))
    with pytest.raises(InputError, match="not UTF-8"):
        read_results_csv(put(b"\xff\xfe" + header.encode()))
    # a run that died mid-row: the last line has no newline and is incomplete
    p = put(f"{header}\n{row}\n{row[:25]}")
    with pytest.raises(InputError, match="line 3: .*unfinished.*allow_partial"):
        read_results_csv(p)
    assert read_results_csv(p, allow_partial=True) == [rec(0)]
    # a complete last row without its newline is fine
    assert read_results_csv(put(f"{header}\n{row}")) == [rec(0)]
