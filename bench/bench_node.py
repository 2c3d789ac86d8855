#!/usr/bin/env python3
"""Benchmark of the ``rotation_estimator`` node over real DDS (loopback), end to end.

For each configuration (bag, replay rate, pool size, method, event cap) this script runs,
as separate processes on a private ROS domain limited to localhost (like
``test/node/test_node_e2e.py``):

* the node (``python -m cm_bnb_ros.node.rotation_estimator --ros-args --params-file P``,
  the calibration of ``config/rotation_estimator.yaml``, which is the bags' camera),
* a recorder (``cm-bnb record``) of ``/rotation_estimator/angular_velocity``,
  ``/diagnostics`` and ``/imu``,
* a replay (``cm-bnb replay BAG --rate R``) of the whole bag (events, IMU, ground truth,
  camera info), started once the node is ready and the recorder has subscribed,

then stops the node with SIGINT (it finishes the windows in flight and publishes them),
stops the recorder and computes, from the recording and the bag:

* ``expected``: the complete 10 ms windows of the bag (the node's own ``WindowCutter``
  run offline on the bag's events; the last, unfinished window is never published), next
  to ``bag duration / 10 ms``;
* ``received / published / dropped / failed``: the node's last ``/diagnostics``
  (``windows_received``, ``windows_dropped``, ``windows_failed``) and the number of
  ``TwistStamped`` the recorder got (= ``windows_solved``);
* ``throughput`` (windows/s): published / (wall time from the replay's first event
  packet to the recorder's receipt of the last estimate);
* ``latency`` per published window (median, p95): the recorder's receive time of the
  estimate minus the wall time at which the replay published the event packet holding the
  window's last event. That publish time is not logged by the replay; it is interpolated
  from the recorder's receive times of the bag's ``/imu`` messages (1 kHz, tiny, published
  by the same replay loop in bag order) at that packet's bag time -- within about one IMU
  spacing (1 ms of bag time, i.e. 1 ms / rate of wall time) plus the loopback delivery of
  an IMU message. Both times are read on the recorder's clock. It covers transport,
  decoding, cutting, queueing in the pool, solving and publishing. The node's own figure,
  ``latency_ms_mean`` of ``/diagnostics`` (monotonic clock, from the moment the window was
  cut to the moment its result came back from the worker; queueing + solving only), is
  reported beside it;
* ``RTF`` (real-time factor) = bag duration / the wall time needed to solve every window
  at the measured throughput (= throughput * duration / expected); ``>= 1`` means the node
  can keep up with the recording at 1x. ``kept up`` = nothing dropped or failed and every
  window published (at that replay rate).

Windows the pool cannot take are dropped (``drop_policy: drop_oldest``,
``max_in_flight: 4``), as on a live camera; so the runs last about as long as the replay
(plus the start-up and the windows still in flight), whatever the solver's speed.

Usage::

    .venv/bin/python bench/bench_node.py                # full matrix (~8-10 min on 2 cores)
    .venv/bin/python bench/bench_node.py --quick        # 3 runs, to check the set-up
    .venv/bin/python bench/bench_node.py --bags bags/sim_slow_sparse.mcap --rates 1 --pools 2

Writes ``bench/results/node.md`` and ``node.json`` (``--out``) and the plot of one run's
estimates against the ground truth (``--plot``, default ``docs/node_vs_gt.png``; the run
sim_slow_dense, 0.5x, pool 2, gd).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "test"))

from ros_procs import Proc  # noqa: E402
from ros_procs import ros_env as make_ros_env  # noqa: E402

PY = str(REPO / ".venv" / "bin" / "python") if (REPO / ".venv" / "bin" / "python").exists() \
    else sys.executable
EVENTS_TOPIC = "/event_camera/events"
TWIST_TOPIC = "/rotation_estimator/angular_velocity"
IMU_TOPIC = "/imu"
GT_TOPIC = "/ground_truth/twist"
WINDOW_S = 0.01
BAGS = ("bags/sim_slow_sparse.mcap", "bags/sim_slow_dense.mcap", "bags/sim_fast_dense.mcap")
RATES = (0.25, 0.5, 1.0)
POOLS = (1, 2)
START_DELAY_S = 1.5
PLOT_RUN = ("sim_slow_dense", 0.5, 2, "gd", 0)  # bag stem, rate, pool, method, max_events


@dataclass(frozen=True)
class RunConfig:
    bag: str
    rate: float
    pool: int
    method: str = "gd"
    max_events: int = 0          # 0: no cap
    time_limit_s: float = 1.0    # BnB only
    rel_tol: float = 0.0

    @property
    def name(self) -> str:
        s = f"{Path(self.bag).stem} {self.rate:g}x pool{self.pool} {self.method}"
        if self.method.startswith("bnb"):
            s += f" tl{self.time_limit_s:g}s"
        if self.max_events:
            s += f" cap{self.max_events}"
        return s


@dataclass
class BagInfo:
    """What the bag gives offline: windows, packet times, ground truth."""

    path: str
    duration_s: float                   # last event - first event
    events: int
    event_rate: float                   # events / s (bag clock)
    packets_ns: np.ndarray              # bag log time of each event packet (sorted)
    event_t_ns: np.ndarray              # every event's time (sorted), events' clock
    windows: list[tuple[int, int, int, int]]  # (start_ns, end_ns, last_event_ns, n_events)
    gt_t_ns: np.ndarray
    gt_w: np.ndarray                    # (M, 3) rad/s

    @property
    def expected(self) -> int:
        return len(self.windows)


@dataclass
class RunResult:
    config: dict
    name: str
    ok: bool = True
    error: str = ""
    bag_duration_s: float = math.nan
    bag_event_rate_mev_s: float = math.nan
    replayed_event_rate_mev_s: float = math.nan
    expected: int = 0
    duration_windows: int = 0
    received: int = 0
    published: int = 0
    dropped: int = 0
    failed: int = 0
    time_limited: int = 0
    packets_lost: int = 0
    throughput_wps: float = math.nan
    needed_wps: float = math.nan        # windows per wall second the replay delivers
    capacity_wps: float = math.nan      # pool_size * 1000 / solve_ms_mean
    latency_ms_median: float = math.nan
    latency_ms_p95: float = math.nan
    latency_ms_max: float = math.nan
    node_latency_ms_mean: float = math.nan
    solve_ms_mean: float = math.nan
    solve_ms_max: float = math.nan
    rtf: float = math.nan
    kept_up: bool = False
    replay_s: float = math.nan
    wall_span_s: float = math.nan
    run_wall_s: float = math.nan
    startup_s: float = math.nan
    load_before: list = field(default_factory=list)
    load_after: list = field(default_factory=list)
    cpu_busy_frac: float = math.nan     # whole machine, during the replay + drain
    others: list = field(default_factory=list)  # busy processes not ours, at the run's end
    rms_err_rad_s: float = math.nan     # |omega - gt| RMS over the published windows
    twists: list = field(default_factory=list)  # (centre_ns, recv_ns, wx, wy, wz)


# ----------------------------------------------------------------------------- the bag
def load_bag(path: str) -> BagInfo:
    from cm_bnb_ros.io.bag_events import read_events
    from cm_bnb_ros.io.bags import open_bag
    from cm_bnb_ros.pipeline.windows import WindowCutter

    ev = read_events(REPO / path, EVENTS_TOPIC)[0]
    cutter = WindowCutter(WINDOW_S)
    wins = [(int(w.start_ns), int(w.end_ns), int(w.events.t[-1]), int(w.n_total))
            for w in cutter.push(ev, "") if w.n_total > 0]
    with open_bag(REPO / path) as b:
        pk = np.array([m.timestamp_ns for m in b.raw_messages([EVENTS_TOPIC])], np.int64)
        gt_t, gt_w = [], []
        for m in b.messages([GT_TOPIC]):
            st = m.message.header.stamp
            a = m.message.twist.angular
            gt_t.append(st.sec * 10**9 + st.nanosec)
            gt_w.append((a.x, a.y, a.z))
    dur = (int(ev.t[-1]) - int(ev.t[0])) / 1e9
    return BagInfo(path=path, duration_s=dur, events=len(ev), event_rate=len(ev) / dur,
                   packets_ns=np.sort(pk), event_t_ns=np.asarray(ev.t, np.int64), windows=wins,
                   gt_t_ns=np.array(gt_t, np.int64),
                   gt_w=np.array(gt_w, float))


# ----------------------------------------------------------------------------- processes
def ros_env() -> dict:
    # Domain ids 1..101 (see scripts/run_tests.sh); a different one from the test suite's
    # (pid % 101 + 1 of *its* shell) is likely but not guaranteed: pass ROS_DOMAIN_ID to pin.
    env = make_ros_env(domain_offset=50)
    env["AMENT_PREFIX_PATH"] = str(REPO / ".venv")
    return env


def calibration() -> dict:
    """The intrinsics of config/rotation_estimator.yaml (the bags' DAVIS240C)."""
    import yaml

    p = yaml.safe_load((REPO / "config" / "rotation_estimator.yaml").read_text())
    p = p["rotation_estimator"]["ros__parameters"]
    return {k: p[k] for k in ("fx", "fy", "cx", "cy", "width", "height", "distortion")}


def params_file(tmp: Path, cfg: RunConfig) -> Path:
    vals = dict(input_type="event_packet", events_topic=EVENTS_TOPIC, camera_info_topic="",
                **calibration(), window_s=WINDOW_S, max_events=cfg.max_events, seed=0,
                method=cfg.method, r_max=10.0, tol=1e-3, rel_tol=cfg.rel_tol,
                time_limit_s=cfg.time_limit_s, pool_size=cfg.pool, numba_threads=1,
                max_in_flight=4, drop_policy="drop_oldest", diagnostics_period_s=0.5,
                shutdown_timeout_s=30.0)
    lines = ["rotation_estimator:", "  ros__parameters:"]
    for k, v in vals.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, str):
            v = f'"{v}"'
        elif isinstance(v, list):
            v = "[" + ", ".join(repr(float(x)) for x in v) + "]"
        lines.append(f"    {k}: {v}")
    p = tmp / "params.yaml"
    p.write_text("\n".join(lines) + "\n")
    return p


def _cpu_times() -> tuple[int, int]:
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    idle = vals[3] + vals[4]
    return sum(vals), idle


# ---------------------------------------------------------------------------- one run
def run_one(cfg: RunConfig, info: BagInfo, tmp: Path, env: dict) -> RunResult:
    res = RunResult(config=asdict(cfg), name=cfg.name)
    res.bag_duration_s = info.duration_s
    res.bag_event_rate_mev_s = info.event_rate / 1e6
    res.replayed_event_rate_mev_s = info.event_rate * cfg.rate / 1e6
    res.expected = info.expected
    res.duration_windows = int(round(info.duration_s / WINDOW_S))
    res.needed_wps = cfg.rate / WINDOW_S
    res.load_before = list(os.getloadavg())
    t_run0 = time.monotonic()
    tmp.mkdir(parents=True, exist_ok=True)
    out = tmp / "out.mcap"
    rec = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(out), "--topics", TWIST_TOPIC,
                "/diagnostics", IMU_TOPIC], env, tmp / "record.log")
    node = Proc([PY, "-m", "cm_bnb_ros.node.rotation_estimator", "--ros-args", "--params-file",
                 str(params_file(tmp, cfg))], env, tmp / "node.log")
    try:
        node.wait_for("ready:", 120)
        rec.wait_for(f"subscribed to {TWIST_TOPIC}", 30)
        rec.wait_for("subscribed to /diagnostics", 30)
        res.startup_s = time.monotonic() - t_run0
        cpu0 = _cpu_times()
        # The replay waits until the node's events subscription has matched its publisher,
        # then gives the recorder (which subscribes to /imu once it sees the replay's
        # publisher) START_DELAY_S more; whatever /imu it still misses is extrapolated.
        r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(REPO / cfg.bag),
                            "--rate", str(cfg.rate), "--wait-subscribers", "1", "--wait-topic",
                            EVENTS_TOPIC, "--wait-timeout", "60", "--start-delay",
                            str(START_DELAY_S), "--json", "--quiet"], env=env, cwd=REPO,
                           capture_output=True, text=True,
                           timeout=120 + info.duration_s / cfg.rate)
        if r.returncode != 0:
            raise RuntimeError(f"replay failed ({r.returncode}): {r.stderr[-2000:]}")
        res.replay_s = json.loads(r.stdout.strip().splitlines()[-1])["seconds"]
        time.sleep(0.3)
        rc = node.stop(60)
        cpu1 = _cpu_times()
        tot, idle = cpu1[0] - cpu0[0], cpu1[1] - cpu0[1]
        res.cpu_busy_frac = (tot - idle) / tot if tot else math.nan
        if rc != 0:
            raise RuntimeError(f"node exited {rc}:\n{node.text()[-2000:]}")
        time.sleep(1.0)
        if rec.stop(30) != 0:
            raise RuntimeError(f"recorder failed:\n{rec.text()[-2000:]}")
    except Exception as e:  # noqa: BLE001 - reported in the table
        res.ok = False
        res.error = " ".join(str(e).split())[:500]
        return res
    finally:
        node.kill()
        rec.kill()
        res.run_wall_s = time.monotonic() - t_run0
        res.load_after = list(os.getloadavg())
        res.others = other_processes()
    analyse(res, info, out)
    return res


def analyse(res: RunResult, info: BagInfo, out: Path) -> None:
    from cm_bnb_ros.io.bags import open_bag

    twists, diags, imu_recv, imu_bag = [], [], [], []
    with open_bag(out) as b:
        for m in b.messages():
            if m.topic == TWIST_TOPIC:
                st = m.message.header.stamp
                a = m.message.twist.angular
                twists.append((st.sec * 10**9 + st.nanosec, m.timestamp_ns, a.x, a.y, a.z))
            elif m.topic == "/diagnostics":
                for s in m.message.status:
                    if s.name.startswith("rotation_estimator"):
                        diags.append({kv.key: kv.value for kv in s.values})
            elif m.topic == IMU_TOPIC:
                st = m.message.header.stamp
                imu_bag.append(st.sec * 10**9 + st.nanosec)
                imu_recv.append(m.timestamp_ns)
    res.twists = twists
    res.published = len(twists)
    d = diags[-1] if diags else {}

    def num(key, cast=float, default=math.nan):
        try:
            return cast(d[key])
        except (KeyError, ValueError):
            return default

    res.received = num("windows_received", int, 0)
    res.dropped = num("windows_dropped", int, 0)
    res.failed = num("windows_failed", int, 0)
    res.time_limited = num("windows_time_limited", int, 0)
    res.packets_lost = num("packets_lost", int, 0)
    res.node_latency_ms_mean = num("latency_ms_mean")
    res.solve_ms_mean = num("solve_time_ms_mean")
    res.solve_ms_max = num("solve_time_ms_max")
    if math.isfinite(res.solve_ms_mean) and res.solve_ms_mean > 0:
        res.capacity_wps = res.config["pool"] * 1000.0 / res.solve_ms_mean
    if res.received < info.expected:
        res.error += (f" only {res.received} of {info.expected} windows reached the node "
                      f"({res.packets_lost} packets counted lost);")
    if int(d.get("windows_solved", -1)) not in (-1, res.published):
        res.error += (f" recorder got {res.published} estimates, diagnostics say "
                      f"{d.get('windows_solved')} solved;")

    # bag time -> replay wall time (recorder clock), from the IMU messages
    if len(imu_bag) < 2:
        res.error += " too few /imu messages recorded to map bag time to wall time;"
        return
    ib = np.asarray(imu_bag, np.int64)
    ir = np.asarray(imu_recv, np.int64)
    order = np.argsort(ib, kind="stable")
    ib, ir = ib[order], ir[order]
    if ib[0] > info.packets_ns[0] + 5_000_000:
        res.error += (f" the first {(ib[0] - info.packets_ns[0]) / 1e6:.0f} ms (bag) of /imu "
                      "were not recorded (extrapolated at the replay rate);")
    rate = res.config["rate"]

    def wall_of(bag_ns: int) -> float:
        """Replay wall time (recorder clock, ns) of bag time ``bag_ns``: interpolated
        between the recorded /imu messages, extrapolated at the replay rate outside."""
        if bag_ns < ib[0]:
            return float(ir[0] - (ib[0] - bag_ns) / rate)
        if bag_ns > ib[-1]:
            return float(ir[-1] + (bag_ns - ib[-1]) / rate)
        return float(np.interp(float(bag_ns), ib.astype(float), ir.astype(float)))

    half = int(round(WINDOW_S * 1e9)) // 2
    lat = []
    for centre, recv, *_ in twists:
        # the window [centre - 5 ms, centre + 5 ms): its last event, and the packet holding it
        j = int(np.searchsorted(info.event_t_ns, centre + half, side="left")) - 1
        k = int(np.searchsorted(info.packets_ns, info.event_t_ns[max(j, 0)], side="right")) - 1
        lat.append((recv - wall_of(int(info.packets_ns[max(k, 0)]))) / 1e6)
    if lat:
        lat = np.asarray(lat)
        res.latency_ms_median = float(np.median(lat))
        res.latency_ms_p95 = float(np.percentile(lat, 95))
        res.latency_ms_max = float(lat.max())
    if twists:
        first_pub = wall_of(info.packets_ns[0])
        span = (max(t[1] for t in twists) - first_pub) / 1e9
        res.wall_span_s = float(span)
        res.throughput_wps = res.published / span if span > 0 else math.nan
        res.rtf = res.throughput_wps * info.duration_s / info.expected
        gt = np.stack([np.interp([t[0] for t in twists], info.gt_t_ns, info.gt_w[:, i])
                       for i in range(3)], axis=1)
        est = np.array([t[2:] for t in twists])
        res.rms_err_rad_s = float(np.sqrt(np.mean(np.sum((est - gt) ** 2, axis=1))))
    res.kept_up = (res.dropped == 0 and res.failed == 0 and res.published == info.expected
                   and res.received == info.expected)
    res.error = res.error.strip()


# ------------------------------------------------------------------------------ output
def _f(v, fmt="{:.0f}"):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


HEADER = ("| bag | Mev/s replayed | rate | pool | method | cap | expected (dur/10ms) | received "
          "| published | dropped | failed | throughput w/s (needed) | capacity w/s | latency ms median / p95 "
          "| node latency ms mean | solve ms mean | RTF | kept up | RMS err rad/s | load 1m "
          "before/after | CPU busy |")


def table(results: list[RunResult]) -> str:
    rows = [HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    for r in results:
        c = r.config
        meth = c["method"]
        if meth.startswith("bnb"):
            meth += f" (tl {c['time_limit_s']:g}s)"
        if not r.ok:
            rows.append(f"| {Path(c['bag']).stem} | {_f(r.replayed_event_rate_mev_s, '{:.3f}')} "
                        f"| {c['rate']:g}x | {c['pool']} | {meth} | {c['max_events'] or '-'} "
                        f"| FAILED: {r.error[:200]} |" + " |" * 15)
            continue
        rows.append(
            f"| {Path(c['bag']).stem} | {_f(r.replayed_event_rate_mev_s, '{:.3f}')} | {c['rate']:g}x "
            f"| {c['pool']} | {meth} | {c['max_events'] or '-'} | {r.expected} ({r.duration_windows}) "
            f"| {r.received} | {r.published} | {r.dropped} | {r.failed} "
            f"| {_f(r.throughput_wps, '{:.2f}')} ({_f(r.needed_wps)}) "
            f"| {_f(r.capacity_wps, '{:.2f}')} "
            f"| {_f(r.latency_ms_median)} / {_f(r.latency_ms_p95)} | {_f(r.node_latency_ms_mean)} "
            f"| {_f(r.solve_ms_mean)} | {_f(r.rtf, '{:.3f}')} | {'yes' if r.kept_up else 'no'} "
            f"| {_f(r.rms_err_rad_s, '{:.3f}')} "
            f"| {_f(r.load_before[0], '{:.2f}')} / {_f(r.load_after[0], '{:.2f}')} "
            f"| {_f(r.cpu_busy_frac * 100, '{:.0f}%')} |")
    return "\n".join(rows)


def other_processes() -> list[str]:
    """Busy processes that are not ours (for the load note): 'pid cpu% command'."""
    try:
        out = subprocess.run(["ps", "-eo", "pid,ppid,pcpu,etimes,args", "--sort=-pcpu"],
                             capture_output=True, text=True, timeout=10).stdout.splitlines()[1:]
    except Exception:  # noqa: BLE001
        return []
    me = os.getpid()
    parent = {}
    rows = []
    for ln in out:
        parts = ln.split(None, 4)
        if len(parts) == 5:
            parent[int(parts[0])] = int(parts[1])
            rows.append(parts)

    def ours(pid: int) -> bool:
        for _ in range(64):
            if pid == me:
                return True
            if pid not in parent or pid <= 1:
                return False
            pid = parent[pid]
        return False

    lines = []
    for parts in rows:
        pid, pcpu = int(parts[0]), float(parts[2])
        if pcpu < 20.0 or ours(pid):  # ps's %cpu: CPU time / lifetime
            continue
        lines.append(f"{pid} {pcpu:.0f}% {parts[4][:110]}")
    return lines[:5]


def conclusion(results: list[RunResult]) -> str:
    ok = [r for r in results if r.ok]
    rt = [r for r in ok if r.kept_up]
    best = max(ok, key=lambda r: r.rtf if math.isfinite(r.rtf) else -1, default=None)
    if rt:
        s = ("Real time (no window dropped at that replay rate): "
             + "; ".join(f"{r.name} ({r.replayed_event_rate_mev_s:.3f} Mev/s)" for r in rt) + ". ")
    else:
        s = ("**None of the event rates tried runs in real time**: in every run the node "
             "dropped windows (drop_oldest), even at 0.25x of the sparsest bag "
             f"(~{min(r.replayed_event_rate_mev_s for r in ok):.2f} Mev/s). ")
    if best is not None:
        s += (f"The best real-time factor is {best.rtf:.3f} ({best.name}: "
              f"{best.throughput_wps:.2f} windows/s against the 100 windows/s a 1x stream of "
              "10 ms windows needs); the solver, ~"
              f"{best.solve_ms_mean:.0f} ms per window there, is the limit, not the transport "
              f"(real time needs <= {WINDOW_S * 1e3:g} ms x pool_size per window). ")
    full = [r for r in ok if r.config["method"] == "gd" and not r.config["max_events"]]
    if full:
        s += (f"With all events gd takes {min(r.solve_ms_mean for r in full):.0f}-"
              f"{max(r.solve_ms_mean for r in full):.0f} ms per window (mean per run), so the "
              f"node sustains {min(r.throughput_wps for r in full):.2f}-"
              f"{max(r.throughput_wps for r in full):.2f} windows/s (RTF "
              f"{min(r.rtf for r in full):.3f}-{max(r.rtf for r in full):.3f}) and publishes "
              "a few windows per run, the rest dropped. ")
    pairs = []
    for r in full:
        if r.config["pool"] == 2:
            one = next((q for q in full if q.config["pool"] == 1
                        and (q.config["bag"], q.config["rate"]) == (r.config["bag"], r.config["rate"])),
                       None)
            if one is not None and one.throughput_wps > 0:
                pairs.append(r.throughput_wps / one.throughput_wps)
    if pairs:
        s += (f"Pool 2 vs pool 1: throughput x{min(pairs):.2f}-x{max(pairs):.2f} (median "
              f"x{float(np.median(pairs)):.2f}): on 2 cores the second worker competes with the "
              "node's own process, the replay and the recorder, and each solve gets slower. ")
    lost = [r for r in ok if r.packets_lost or r.received < r.expected]
    if lost:
        s += ("Event packets were lost by the middleware (BEST_EFFORT) only in "
              + ", ".join(f"{r.name} ({r.packets_lost} packets)" for r in lost) + ". ")
    capped = [r for r in ok if r.config["max_events"] and r.config["method"] == "gd"]
    if capped:
        s += ("Capping the events speeds the solve up but costs accuracy: "
              + "; ".join(f"cap {r.config['max_events']} ({r.name}): {r.solve_ms_mean:.0f} ms, "
                          f"RMS err {r.rms_err_rad_s:.2f} rad/s" for r in capped)
              + " (all events: RMS err "
              + (f"{min(r.rms_err_rad_s for r in full):.2f}-"
                 f"{max(r.rms_err_rad_s for r in full):.2f}" if full else "-") + " rad/s). ")
    return s


def write_results(results: list[RunResult], out: Path, meta: dict) -> str:
    out.parent.mkdir(parents=True, exist_ok=True)
    jr = []
    for r in results:
        d = asdict(r)
        d["twists"] = [list(map(float, t)) for t in r.twists]
        jr.append(d)
    (out.with_suffix(".json")).write_text(json.dumps({"meta": meta, "runs": jr}, indent=1,
                                                     default=float) + "\n")
    notes = [f"- {r.name}: {r.error}" for r in results if r.error]
    if notes:
        notes = ["Notes on single runs:", "", *notes, ""]
    lines = [
        "# Node benchmark (rotation_estimator over DDS, loopback)",
        "",
        f"Machine: {meta['machine']}, {meta['cores']} cores, python {meta['python']}; "
        f"{meta['date']}; total {meta['total_s']:.0f} s. Written by `bench/bench_node.py` "
        "(its docstring defines every column).",
        "",
        f"**Load**: 1-min load average {meta['load_start'][0]:.2f} at the start, "
        f"{meta['load_end'][0]:.2f} at the end; busy processes not ours at the start: "
        + ("; ".join(f"`{p}`" for p in meta["others_start"]) or "none")
        + "; at the end: " + ("; ".join(f"`{p}`" for p in meta["others_end"]) or "none")
        + ". Each run's load and whole-machine CPU busy fraction (replay + drain) are in the "
        "table: with another job on one of the 2 cores, pool 2 shares a core. Runs with a "
        "busy process not ours at their end: "
        + (", ".join(f"{r.name} (`{r.others[0][:60]}`)" for r in results if r.others)
           or "none") + ".",
        "",
        "Node settings: 10 ms windows, r_max 10 rad/s, numba_threads 1, max_in_flight 4, "
        "drop_policy drop_oldest, calibration of config/rotation_estimator.yaml; 'cap' = "
        "max_events (uniform random subset of each window; '-' = all events). Replay of the "
        "whole bag with `cm-bnb replay --rate R`; recorder `cm-bnb record`.",
        "",
        "- **expected**: complete 10 ms windows of the bag (the node's WindowCutter offline; "
        "the unfinished last one is never published), in brackets bag duration / 10 ms.",
        "- **throughput**: published / (wall time from the replay's first event packet to the "
        "last estimate received); **needed**: windows per wall second the replay delivers "
        "(100 x rate); **capacity**: pool_size / mean solve time (the node's "
        "`solve_time_ms_mean`), the rate the workers alone could sustain.",
        "- **latency** (per published window): recorder receive time of the TwistStamped "
        "minus the wall time at which the replay published the event packet holding the "
        "window's last event (interpolated from the recorder's receive times of the bag's 1 "
        "kHz /imu, same replay loop; error ~1 ms / rate). Includes waiting in the pool's "
        "queue. **node latency**: the node's /diagnostics `latency_ms_mean` (window cut -> "
        "result back from the worker).",
        "- **RTF** = bag duration / wall time needed to solve all windows at the measured "
        "throughput = throughput x duration / expected (1 = keeps up at 1x). **kept up**: no "
        "window dropped or failed, all published, at that replay rate.",
        "- **RMS err**: |published omega - /ground_truth/twist at the window centre|, RMS over "
        "the published windows (rad/s).",
        "",
        table(results),
        "",
        *notes,
        "## Reading it",
        "",
        conclusion(results),
        "",
        f"Plot of one run against the ground truth: `{meta.get('plot', '')}`.",
        "",
    ]
    text = "\n".join(lines)
    out.with_suffix(".md").write_text(text)
    return text


def plot_run(r: RunResult, info: BagInfo, path: Path, also: RunResult | None = None) -> None:
    """The run's published angular velocity against the bag's ground truth; ``also``: the
    same configuration with an event cap, drawn as a second series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = info.gt_t_ns[0]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    tw = np.array(r.twists, float) if r.twists else np.zeros((0, 5))
    for i, (ax, lab) in enumerate(zip(axes, ("x", "y", "z"))):
        ax.plot((info.gt_t_ns - t0) / 1e9, info.gt_w[:, i], "k-", lw=1.2,
                label="/ground_truth/twist (bag)")
        if len(tw):
            ax.plot((tw[:, 0] - t0) / 1e9, tw[:, 2 + i], "o", color="tab:red", ms=6,
                    label=f"published estimate, all events ({r.published} windows)")
        if also is not None and also.twists:
            ta = np.array(also.twists, float)
            ax.plot((ta[:, 0] - t0) / 1e9, ta[:, 2 + i], "x", color="tab:blue", ms=5,
                    label=f"same run, max_events {also.config['max_events']} "
                          f"({also.published} windows, RMS err {also.rms_err_rad_s:.3f})")
        ax.set_ylabel(f"omega_{lab} rad/s")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time since the first ground-truth sample, s (events' clock)")
    c = r.config
    fig.suptitle(f"rotation_estimator, {Path(c['bag']).stem} replayed at {c['rate']:g}x, pool "
                 f"{c['pool']}, {c['method']}: {r.published} of {r.expected} windows published "
                 f"({r.dropped} dropped, drop_oldest), RMS err {r.rms_err_rad_s:.3f} rad/s",
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -------------------------------------------------------------------------------- main
def configs(args) -> list[RunConfig]:
    if args.quick:
        return [RunConfig("bags/sim_slow_sparse.mcap", 1.0, 2),
                RunConfig("bags/sim_slow_dense.mcap", 0.5, 2),
                RunConfig("bags/sim_slow_dense.mcap", 1.0, 2, max_events=250)]
    out = [RunConfig(b, r, p, max_events=cap) for b in args.bags for r in args.rates
           for p in args.pools for cap in args.max_events]
    if not args.no_extra:
        # the best case: a small cap (the solver's cost grows with the events it warps)
        # 2000 events keep the estimates about as accurate as all of them (offline: RMS
        # error 0.31 rad/s on sim_slow_dense) at ~1/4 of the solve time; 250 is the speed
        # floor of gd (~50 ms per window) but its estimates are poor.
        out += [RunConfig("bags/sim_slow_dense.mcap", 0.5, 2, max_events=2000),
                RunConfig("bags/sim_slow_dense.mcap", 1.0, 2, max_events=2000),
                RunConfig("bags/sim_fast_dense.mcap", 1.0, 2, max_events=2000),
                RunConfig("bags/sim_slow_dense.mcap", 1.0, 2, max_events=250)]
        # the exact solver, stopped at a per-window time limit
        out += [RunConfig("bags/sim_slow_dense.mcap", 0.5, 2, method="bnb", time_limit_s=0.05,
                          rel_tol=0.01)]
    return out


def _plot_key(r: RunResult) -> tuple:
    return (Path(r.config["bag"]).stem, r.config["rate"], r.config["pool"],
            r.config["method"], r.config["max_events"])


def make_plot(results: list[RunResult], infos: dict, plot: str, meta: dict) -> None:
    run = next((r for r in results if r.ok and _plot_key(r) == PLOT_RUN), None)
    also = next((r for r in results if r.ok and _plot_key(r) == PLOT_RUN[:4] + (2000,)), None)
    if run is not None and plot:
        if run.config["bag"] not in infos:
            infos[run.config["bag"]] = load_bag(run.config["bag"])
        plot_run(run, infos[run.config["bag"]], Path(plot), also=also)
        meta["plot"] = os.path.relpath(plot, REPO)
        print(f"[bench] plot: {plot}")


def rewrite(src: Path, out: Path, plot: str) -> int:
    """Rewrite the report (and the plot) from a node.json of an earlier run."""
    data = json.loads(src.read_text())
    names = set(RunResult.__dataclass_fields__)
    results = [RunResult(**{k: v for k, v in d.items() if k in names}) for d in data["runs"]]
    meta = data["meta"]
    make_plot(results, {}, plot, meta)
    print(write_results(results, out, meta))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bags", nargs="+", default=list(BAGS))
    ap.add_argument("--rates", nargs="+", type=float, default=list(RATES))
    ap.add_argument("--pools", nargs="+", type=int, default=list(POOLS))
    ap.add_argument("--max-events", nargs="+", type=int, default=[0],
                    help="max_events caps of the matrix (0: none; default 0)")
    ap.add_argument("--no-extra", action="store_true",
                    help="skip the capped and BnB extra runs")
    ap.add_argument("--quick", action="store_true", help="3 runs only")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "node"),
                    help="results path without suffix (.md and .json are written)")
    ap.add_argument("--plot", default=str(REPO / "docs" / "node_vs_gt.png"))
    ap.add_argument("--keep", action="store_true", help="keep the run folders (logs, recordings)")
    ap.add_argument("--from-json", metavar="JSON", default=None,
                    help="run nothing: rewrite the .md and the plot from an earlier node.json")
    args = ap.parse_args(argv)
    if args.from_json:
        return rewrite(Path(args.from_json), Path(args.out), args.plot)

    cfgs = configs(args)
    cores = len(os.sched_getaffinity(0))
    too_big = [c for c in cfgs if c.pool > cores]
    if too_big:
        # the node refuses pool_size * numba_threads above the cores (exit status 2)
        print(f"[bench] skipping {len(too_big)} run(s) with pool > {cores} available core(s): "
              + "; ".join(c.name for c in too_big), flush=True)
        cfgs = [c for c in cfgs if c.pool <= cores]
    t0 = time.monotonic()
    meta = {"machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "cores": cores, "python": platform.python_version(),
            "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"),
            "load_start": list(os.getloadavg()), "others_start": other_processes()}
    env = ros_env()
    meta["ros_domain_id"] = env["ROS_DOMAIN_ID"]
    print(f"[bench] {len(cfgs)} runs, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, load "
          f"{meta['load_start'][0]:.2f}; others: {meta['others_start']}", flush=True)
    infos: dict[str, BagInfo] = {}
    for c in cfgs:
        if c.bag not in infos:
            infos[c.bag] = load_bag(c.bag)
            i = infos[c.bag]
            print(f"[bench] {c.bag}: {i.duration_s:.3f} s, {i.events} events "
                  f"({i.event_rate / 1e6:.2f} Mev/s), {i.expected} complete windows", flush=True)
    root = Path(tempfile.mkdtemp(prefix="bench_node_"))
    results = []
    try:
        for k, c in enumerate(cfgs):
            r = run_one(c, infos[c.bag], root / f"run{k:02d}", env)
            results.append(r)
            print(f"[bench] {k + 1}/{len(cfgs)} {c.name}: "
                  + (f"published {r.published}/{r.expected}, dropped {r.dropped}, "
                     f"{r.throughput_wps:.2f} w/s, latency median {r.latency_ms_median:.0f} ms "
                     f"p95 {r.latency_ms_p95:.0f} ms, RTF {r.rtf:.3f}, {r.run_wall_s:.0f} s"
                     + (f" [{r.error}]" if r.error else "") if r.ok else f"FAILED: {r.error}"),
                  flush=True)
    finally:
        if args.keep:
            print(f"[bench] run folders kept in {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    meta["total_s"] = time.monotonic() - t0
    meta["load_end"] = list(os.getloadavg())
    meta["others_end"] = other_processes()
    make_plot(results, infos, args.plot, meta)
    text = write_results(results, Path(args.out), meta)
    print(text)
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
