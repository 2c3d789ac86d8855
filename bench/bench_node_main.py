#!/usr/bin/env python3
"""The node's main-thread data path per 10 ms window, offline: before and after, one run.

The ``rotation_estimator`` node's main thread does, per event packet and per window (no
DDS here, one process, the rclpy executor's own callbacks and the 5 ms poll timer not
counted):

* **intake**: the packet as DDS delivers it (the bag's serialised CDR bytes) -> its events
  -> the windows it completes: what the node's subscription callback does, through the
  node's own :class:`~cm_bnb_ros.node.intake.EventIntake` (a tree whose node subscribes
  raw and reads the CDR in place: ``PacketDecoder.decode_event_packet_cdr``; an older
  tree: ``rclpy.serialization.deserialize_message`` into an ``EventPacket``, then
  ``conversions.packet_view`` + ``PacketDecoder.decode``);
* **job**: ``WindowJob.from_window`` (with the bag's camera) and the bytes sent to the
  worker (``ForkingPickler.dumps`` of what ``SolverPool.submit`` sends, as
  ``Connection.send`` pickles it);
* **publish**: the node's :class:`~cm_bnb_ros.node.outputs.Outputs` publishing a window:
  its TwistStamped, TwistWithCovarianceStamped and certificate (DiagnosticStatus), each
  serialised (``rclpy.serialization.serialize_message``, what a publish costs before the
  DDS write), and the counters (``Stats.add_published``). The window's result is a
  synthetic one (omega, gap and covariance derived from the window's index), the same for
  both trees.

Each tree runs in its own process, ``--baseline REV``'s package extracted with ``git
archive`` into a temporary folder and put first on ``PYTHONPATH``; the working tree's as it
is. Both read the same bags and must give identical output: the same windows (every job's
index, span, events and subsample; compared as a digest of the job fields) and the same
messages (a digest of each message's fields); the script fails otherwise (``--subsets-differ``:
the windows' subsets may differ, for a baseline with another subsample rule). Times are per
complete window (the packets' intake divided by the windows), the best and the median of
``--repeats`` passes over the bag after one warm-up pass, ``time.perf_counter``, in two
processes per tree (before, after, before, after).

Live (``--live N``, default 2): each tree's node also runs for real, started as the README
says with the shipped YAML, on loopback DDS (the ROS domain of ``test/ros_procs.py``:
ROS_DOMAIN_ID or one derived from the pid), each bag's events replayed into it N times at
1x; its main thread's CPU (Linux schedstat, sampled every 5 ms) from the first packet
published to 0.5 s after the last, per window. That holds what the offline figures leave
out: the rclpy executor (a wake-up per packet or timer, ~0.3-0.5 ms of CPU each here), the
pool's dispatch and polling, the schedule and the global searches' bookkeeping. Per
second of bag: the CPU only while a replay plays (its first packet to ``TAIL_S`` after its
last) over the bag seconds played, the seconds between replays (each replay's start-up)
left out; and the main thread's idle CPU per second between replays (the executor's own
timeouts and timers).

Usage::

    .venv/bin/python bench/bench_node_main.py --baseline 3cad4f8     # both bags, ~1 min
    .venv/bin/python bench/bench_node_main.py --bags bags/sim_fast_dense.mcap --live 0

Writes ``bench/results/node_main.md`` (``--out``). The machine is shared: the figures are
inflated by whatever else runs (the load is printed with them).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _harness import REPO, machine, parser, write_report

#: This tree; it is not put first on sys.path: a child measures the tree it is given.
ROOT = REPO
BAGS = ["bags/sim_slow_dense.mcap", "bags/sim_fast_dense.mcap"]
EVENTS_TOPIC = "/event_camera/events"
STAGES = ("intake", "job", "publish")
TAIL_S = 0.3  # after a replay's last packet, s: the node's last windows and searches


# ------------------------------------------------------------------ measuring (child)
def _ros():
    global EventPacket, deserialize_message, serialize_message
    from event_camera_msgs.msg import EventPacket
    from rclpy.serialization import deserialize_message, serialize_message


EventPacket = deserialize_message = serialize_message = None


def _read_bag(bag: Path) -> tuple[list[bytes], object]:
    """The event topic's serialised messages and the bag's camera."""
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import CameraInfo

    from cm_bnb_ros.io.camera_info import camera_from_info

    raws, camera = [], None
    with AnyReader([bag]) as r:
        for c, _, raw in r.messages(connections=r.connections):
            if c.topic == EVENTS_TOPIC:
                raws.append(bytes(raw))
            elif c.msgtype == "sensor_msgs/msg/CameraInfo" and camera is None:
                camera = camera_from_info(deserialize_message(bytes(raw), CameraInfo))
    return raws, camera


class _Publisher:
    """Stands in for an rclpy publisher: serialises a message object (what publish costs
    before the DDS write; bytes are sent as they are) and keeps the bytes (bytes only, so
    that both trees leave the garbage collector the same objects)."""

    def __init__(self, msg_type, sent: list) -> None:
        self.msg_type, self.sent = msg_type, sent

    def publish(self, msg) -> None:
        self.sent.append((self.msg_type, msg if isinstance(msg, bytes)
                          else serialize_message(msg)))


class _Node:
    def __init__(self) -> None:
        self.sent: list = []

    def create_publisher(self, msg_type, _topic, _qos, **_kw):
        return _Publisher(msg_type, self.sent)


def _result_and_publication(job):
    """A synthetic first solve of ``job`` and its publication (with a certificate)."""
    import numpy as np

    from cm_bnb_ros.core.result import Status, WindowResult
    from cm_bnb_ros.node.schedule import Certificate, Publication

    i = job.index
    omega = np.array([0.1 * np.sin(i), 0.2 * np.cos(i), 0.01 * i])
    r = WindowResult(index=i, start_ns=job.start_ns, end_ns=job.end_ns, frame_id=job.frame_id,
                     method="fast", status=Status.OPTIMAL, omega=omega, contrast=1.0 + i,
                     upper_bound=1.01 + i, gap=0.01, objective=1.0 + i, iterations=3,
                     n_events=job.n_events, n_total=job.n_total, seconds=0.004,
                     capped=job.capped)
    cov = np.diag([1e-4, 2e-4, 3e-4]) + 1e-6 * i
    cert = Certificate(record=r, objective=r.objective, certified=True, rel_gap=0.01 / r.objective,
                       local=r, search=None, changed=False, by_deadline=False,
                       deadline_missed=False, latency_s=0.02)
    pub = Publication(result=r, covariance=cov, latency_s=0.02, by_deadline=False,
                      deadline_missed=False, certificate=cert)
    return pub, cert


def _job_digest(h, job) -> None:
    import numpy as np

    h.update(repr((job.index, job.start_ns, job.end_ns, job.frame_id, job.n_total, job.capped,
                   job.received_at)).encode())
    for a in (job.t, job.x, job.y):
        h.update(str(a.dtype).encode())
        h.update(np.ascontiguousarray(a).tobytes())


def measure(bag: Path, repeats: int) -> dict:
    """Time the main-thread path over ``bag`` (``repeats`` passes after a warm-up pass)."""
    _ros()
    from multiprocessing.reduction import ForkingPickler
    from types import SimpleNamespace

    from cm_bnb_ros.io.stream import PacketDecoder
    try:
        from cm_bnb_ros.node import messages as conv
    except ImportError:  # a tree from before node/conversions.py was renamed messages.py
        from cm_bnb_ros.node import conversions as conv
    from cm_bnb_ros.node.diagnostics import Stats
    from cm_bnb_ros.node.intake import EventIntake
    from cm_bnb_ros.node.outputs import Outputs
    from cm_bnb_ros.pipeline.jobs import WindowJob
    from cm_bnb_ros.pipeline.windows import WindowCutter

    raws, camera = _read_bag(bag)
    raw_path = hasattr(PacketDecoder, "decode_event_packet_cdr")
    EventIntake.warm_up()
    cfg = SimpleNamespace(twist_topic="t", covariance_topic="c", certificate_topic="k",
                          diagnostics_topic="d", image_topic="i", publish_image=False,
                          frame_id="")
    passes = []
    for rep in range(repeats + 1):
        stats = Stats()
        decoder = PacketDecoder(EVENTS_TOPIC, skip_bad=True, keep_triggers=False)
        cutter = WindowCutter(0.01, max_events=3000, seed=0)
        intake = EventIntake(decoder, cutter, stats, print)
        node = _Node()
        out = Outputs(node, cfg, stats)
        times = dict.fromkeys(STAGES, 0.0)
        h_jobs, n_jobs = hashlib.sha256(), 0
        clock = time.perf_counter
        for k, raw in enumerate(raws):
            now = 1000.0 + 0.001 * k  # stands for time.monotonic(), deterministic
            t0 = clock()
            if raw_path:
                windows = intake.push(lambda: decoder.decode_event_packet_cdr(raw),
                                      conv.cdr_frame_id(raw), now)
            else:
                msg = deserialize_message(raw, EventPacket)
                view = conv.packet_view(msg)
                windows = intake.push(lambda: decoder.decode(view), msg.header.frame_id, now)
            t1 = clock()
            times["intake"] += t1 - t0
            for w, _last in windows:
                t1 = clock()
                stats.windows += 1
                intake.check_size(camera)
                job = WindowJob.from_window(w, camera, received_at=now)
                ForkingPickler.dumps((job, None, -1, False))
                t2 = clock()
                pub, cert = _result_and_publication(job)
                t3 = clock()
                out.publish(pub)
                out.certificates([cert])
                t4 = clock()
                times["job"] += t2 - t1
                times["publish"] += t4 - t3
                _job_digest(h_jobs, job)
                n_jobs += 1
        if rep:
            passes.append({k: v / max(n_jobs, 1) for k, v in times.items()})
        made = node.sent
    h_msgs = hashlib.sha256()
    for msg_type, data in made:  # the fields of each message, however it was published
        h_msgs.update(repr(deserialize_message(data, msg_type)).encode())
    import cm_bnb_ros

    return {"package": str(Path(cm_bnb_ros.__file__).parent), "windows": n_jobs,
            "packets": len(raws), "raw_cdr": raw_path,
            "events": stats.events, "malformed": stats.malformed, "messages": len(made),
            "passes_ms": [{k: v * 1e3 for k, v in p.items()} for p in passes],
            "jobs_digest": h_jobs.hexdigest(), "messages_digest": h_msgs.hexdigest()}


# ------------------------------------------------------------- the live node (parent)
def _task_cpu_ns(pid: int) -> tuple[int, int]:
    """(main thread, all threads) CPU time of process ``pid`` so far, ns (schedstat)."""
    main = total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            ns = int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        total += ns
        if task.name == str(pid):
            main = ns
    return main, total


def live(tree: Path, bag: Path, replays: int, env: dict, log: Path) -> dict:
    """Start the node of ``tree`` as the README says (shipped YAML), replay ``bag``'s
    events into it ``replays`` times at 1x, and measure its CPU between the first
    published packet and 0.5 s after the last (main thread and whole process, sampled
    every 5 ms; the solver workers are other processes)."""
    import threading

    env = dict(env, PYTHONPATH=str(tree) + os.pathsep + env.get("PYTHONPATH", ""))
    bindir = Path(sys.executable).parent
    node_cmd = [str(bindir / "rotation_estimator"), "--ros-args", "--params-file",
                str(ROOT / "config" / "rotation_estimator.yaml")]
    samples: list[tuple[int, int, int]] = []
    with open(log, "wb") as out:
        node = subprocess.Popen(node_cmd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, cwd=tree)
        try:
            deadline = time.monotonic() + 180
            while b"ready:" not in log.read_bytes():
                if node.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit(f"the node of {tree} did not start:\n"
                                     f"{log.read_text(errors='replace')[-3000:]}")
                time.sleep(0.1)
            stop = threading.Event()

            def sample() -> None:
                while not stop.is_set():
                    samples.append((time.time_ns(), *_task_cpu_ns(node.pid)))
                    time.sleep(0.005)

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            first = last = None
            spans: list[tuple[int, int]] = []  # each replay's first and last packet, ns
            with tempfile.TemporaryDirectory() as tmp:
                for k in range(replays):
                    timing = Path(tmp) / f"timing{k}.csv"
                    subprocess.run([sys.executable, "-m", "cm_bnb_ros.tools.cli", "replay",
                                    str(bag), "--topics", EVENTS_TOPIC, "--rate", "1",
                                    "--wait-subscribers", "1", "--wait-timeout", "60",
                                    "--timing", str(timing), "--quiet"], env=dict(
                                        env, PYTHONPATH=os.environ.get("PYTHONPATH", "")),
                                   cwd=ROOT, check=True, capture_output=True, timeout=300)
                    walls = [int(r.split(",")[1]) for r in timing.read_text().splitlines()[1:]]
                    first = walls[0] if first is None else first
                    last = walls[-1]
                    spans.append((walls[0], walls[-1]))
                    time.sleep(TAIL_S + 0.1)  # the tail counted below ends before the next replay
            time.sleep(0.6)
            stop.set()
            sampler.join()
        finally:
            node.send_signal(2)
            try:
                node.wait(30)
            except subprocess.TimeoutExpired:
                node.kill()
                node.wait()

    def at(t_ns: int) -> tuple[float, float]:
        """CPU (main, all) at wall time ``t_ns``, linearly interpolated, ns."""
        for (t0, m0, a0), (t1, m1, a1) in zip(samples, samples[1:]):
            if t0 <= t_ns <= t1:
                f = (t_ns - t0) / max(t1 - t0, 1)
                return m0 + f * (m1 - m0), a0 + f * (a1 - a0)
        raise SystemExit("the CPU samples do not cover the replay")

    m0, a0 = at(first)
    m1, a1 = at(last + 500_000_000)
    # per second of bag: only while a replay plays (its first packet to TAIL_S after its
    # last), so that the gaps between replays (a replay's start-up, seconds) do not count
    tail = int(TAIL_S * 1e9)
    active_main = active_all = bag_ns = active_ns = 0.0
    for f, la in spans:
        (mf, af), (ml, al) = at(f), at(la + tail)
        active_main, active_all = active_main + ml - mf, active_all + al - af
        bag_ns, active_ns = bag_ns + la - f, active_ns + la + tail - f
    # idle: between a replay's tail and the next replay's first packet
    idle_main = idle_ns = 0.0
    for (_, la), (f, _) in zip(spans, spans[1:]):
        if f - (la + tail) > 200_000_000:
            idle_main += at(f)[0] - at(la + tail)[0]
            idle_ns += f - (la + tail)
    return {"main_cpu_s": (m1 - m0) / 1e9, "process_cpu_s": (a1 - a0) / 1e9,
            "span_s": (last + 500_000_000 - first) / 1e9, "replays": replays,
            "active_main_cpu_s": active_main / 1e9, "active_process_cpu_s": active_all / 1e9,
            "bag_s": bag_ns / 1e9, "active_s": active_ns / 1e9,
            "idle_main_cpu_s": idle_main / 1e9, "idle_s": idle_ns / 1e9}


# ---------------------------------------------------------------------- driving (parent)
def _run_child(tree: Path, bag: Path, repeats: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("CM_BNB_NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))
    out = subprocess.run([sys.executable, __file__, "--child", str(bag), "--repeats",
                          str(repeats)], env=env, cwd=tree, capture_output=True, text=True,
                         timeout=900)
    if out.returncode:
        raise SystemExit(f"measuring {bag} with the tree {tree} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _extract(rev: str, into: Path) -> str:
    """``git archive`` the package at ``rev`` into ``into``; returns the full commit."""
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", rev + "^{commit}"],
                            capture_output=True, text=True, check=True).stdout.strip()
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "cm_bnb_ros"],
                          capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=arch, check=True)
    return commit


def _ros_env() -> dict:
    sys.path.insert(0, str(ROOT / "test"))
    from ros_procs import ros_env

    return ros_env()


def _stat(passes: list[dict], key: str) -> tuple[float, float]:
    vals = sorted(p[key] if key != "total" else sum(p[s] for s in STAGES) for p in passes)
    return vals[0], vals[len(vals) // 2]


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, "node_main",
                out_help="results path without suffix (.md is written; a .md suffix is accepted)")
    ap.add_argument("--baseline", default="3cad4f8",
                    help="the commit to compare with (default 3cad4f8, before issue 11's "
                         "main-thread work)")
    ap.add_argument("--bags", nargs="+", default=BAGS)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--live", type=int, default=2, metavar="N",
                    help="also run each tree's node on real DDS, replaying each bag N times "
                         "at 1x (0: offline only; default 2)")
    ap.add_argument("--subsets-differ", action="store_true",
                    help="the two trees draw the event cap's subsets differently (the "
                         "baseline before 2026-12-25's subsample rule): compare their times; "
                         "the table still says whether the windows are identical")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(measure(Path(a.child), a.repeats)))
        return 0
    rows, ok = [], True
    with tempfile.TemporaryDirectory(prefix="cm_bnb_baseline_") as tmp:
        commit = _extract(a.baseline, Path(tmp))
        for bag in a.bags:
            bag_path = (ROOT / bag).resolve()
            load0 = os.getloadavg()[0]
            # the trees alternate (before, after, before, after): a burst of load from the
            # machine's other users hits both rather than one
            before = _run_child(Path(tmp), bag_path, a.repeats)
            after = _run_child(ROOT, bag_path, a.repeats)
            for r, tree in ((before, Path(tmp)), (after, ROOT)):
                again = _run_child(tree, bag_path, a.repeats)
                ok &= again["jobs_digest"] == r["jobs_digest"]
                r["passes_ms"] += again["passes_ms"]
            same_jobs = before["jobs_digest"] == after["jobs_digest"]
            same_msgs = before["messages_digest"] == after["messages_digest"]
            ok &= ((same_jobs or a.subsets_differ) and same_msgs
                   and before["windows"] == after["windows"])
            if a.live:
                env = _ros_env()
                for name, tree, r in (("before", Path(tmp), before), ("after", ROOT, after)):
                    r["live"] = live(tree, bag_path, a.live, env,
                                     Path(tmp).parent / f"cm_bnb_node_main_{name}.log")
            rows.append((bag, before, after, same_jobs, same_msgs, load0, os.getloadavg()[0]))
    m = machine()
    lines = [
        "# The node's main-thread data path per window (bench/bench_node_main.py)",
        "",
        f"Run {m['date']} on {m['host']} "
        f"({m['nproc']} CPUs, shared: figures inflated by the other users; load average "
        f"before each bag in the table), Python {m['python']}. ",
        f"Before: the package at {commit[:10]} (`git archive`); after: the working tree. "
        f"Per complete 10 ms window, ms: best / median of 2 x {a.repeats} passes over the "
        "bag (two processes per tree, alternating with the other tree's), each after a "
        "warm-up pass; offline (no DDS), the executor's callbacks and "
        "the 5 ms poll timer not counted (see the script's docstring for what each stage "
        "holds).",
        "",
        "| bag | windows | tree | intake (packet bytes -> windows) | job + pickle | "
        "publish 3 msgs | total | identical jobs / messages | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for bag, b, af, sj, sm, l0, l1 in rows:
        for name, r in (("before", b), ("after", af)):
            cells = [f"{_stat(r['passes_ms'], k)[0]:.3f} / {_stat(r['passes_ms'], k)[1]:.3f}"
                     for k in (*STAGES, "total")]
            same = "yes / yes" if sj and sm else f"{'yes' if sj else 'NO'} / {'yes' if sm else 'NO'}"
            lines.append(f"| {Path(bag).name} | {r['windows']} | {name} | " + " | ".join(cells)
                         + f" | {same if name == 'after' else ''} | "
                         + (f"{l0:.2f}" if name == "before" else f"{l1:.2f}") + " |")
        ratio = _stat(af["passes_ms"], "total")[1] / _stat(b["passes_ms"], "total")[1]
        lines.append(f"| | | after / before (median total) | | | | {ratio:.2f} | | |")
    if a.live:
        lines += ["", f"Live: the node started as the README says (shipped YAML; `.venv/bin/"
                  "rotation_estimator` with the tree first on PYTHONPATH), the bag's events "
                  f"replayed into it {a.live} times at 1x over loopback DDS (`cm-bnb replay "
                  "--topics /event_camera/events`); the node's CPU from the first packet "
                  "published to 0.5 s after the last (Linux schedstat, sampled every 5 ms), "
                  "per window of the bag (windows x replays). Main thread: everything above "
                  "plus the rclpy executor (each wake-up: a packet, the poll timer) and the "
                  "result handling; process: also the DDS threads (the solver workers are "
                  "other processes).", "",
                  "Per second of bag: the CPU only while a replay plays (its first packet "
                  f"to {TAIL_S:g} s after its last; a replay's start-up, seconds between "
                  "them, left out) over the bag's seconds played; idle: the main thread's "
                  "CPU between replays (nothing arriving: the executor's own wake-ups and "
                  "timers), per second.", "",
                  "| bag | tree | main thread ms/window | whole node process ms/window | "
                  "main thread CPU s per s of bag | whole process CPU s per s of bag | "
                  "idle main thread CPU s per s |",
                  "|---|---|---|---|---|---|---|"]
        for bag, b, af, *_ in rows:
            for name, r in (("before", b), ("after", af)):
                lv, n = r["live"], r["windows"] * r["live"]["replays"]
                idle = (f"{lv['idle_main_cpu_s'] / lv['idle_s']:.3f}" if lv["idle_s"] else "-")
                lines.append(f"| {Path(bag).name} | {name} | {lv['main_cpu_s'] / n * 1e3:.2f} | "
                             f"{lv['process_cpu_s'] / n * 1e3:.2f} | "
                             f"{lv['active_main_cpu_s'] / lv['bag_s']:.3f} | "
                             f"{lv['active_process_cpu_s'] / lv['bag_s']:.3f} | {idle} |")
            ratio = (af["live"]["main_cpu_s"] / b["live"]["main_cpu_s"])
            per_bag = (af["live"]["active_main_cpu_s"] / b["live"]["active_main_cpu_s"])
            lines.append(f"| | after / before (main thread) | {ratio:.2f} | | {per_bag:.2f} | | |")
    lines += ["", "Raw figures:", "", "```json",
              json.dumps({bag: {"before": b, "after": af} for bag, b, af, *_ in rows}, indent=1),
              "```", ""]
    text = "\n".join(lines)
    print(text)
    write_report(a.out, text)
    if not ok:
        print("the two trees gave different windows or messages", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
