#!/usr/bin/env python3
"""Real-time benchmark of the ``rotation_estimator`` node over real DDS (loopback), end to end.

The node is started as the README says, with the shipped ``config/rotation_estimator.yaml``
and nothing else (``.venv/bin/rotation_estimator --ros-args --params-file
config/rotation_estimator.yaml``); the bags are replayed into it at 1x. Per run, as
separate processes on a private ROS domain limited to localhost (like the tests):

* a recorder (``cm-bnb record``) of the node's estimates, covariances, certificates and
  ``/diagnostics`` (only the node's topics: until 2026-12-15 it also recorded the bag's
  1 kHz ``/imu`` to map bag time to wall time, which cost the recorder ~0.35 core-s per
  second of bag on these 2 cores);
* the node; once it is ready, a replay (``cm-bnb replay BAG --rate 1 --timing CSV``) of
  the whole bag (every topic), which writes the wall time at which it published each
  message;
* ``SETTLE_S`` after the replay ends (the late certificates), SIGINT to the node; its exit
  status and the time it takes to exit are kept.

From the recording and the bag:

* **expected**: the complete 10 ms windows of the bag (the node's cutter run offline; the
  unfinished last one is never published); **published**: TwistStamped received;
  **dropped / failed / deadline misses / searched**: the node's last ``/diagnostics``.
* **latency** per published window: the recorder's receive time of its TwistStamped (the
  middleware's ``received_timestamp``, which ``cm-bnb record`` stamps since 2026-12-25:
  before, the time of its callback, which a recorder behind a 4x burst delayed by up to
  ~250 ms) minus the wall time at which the replay published the event packet holding the
  window's last event (the system clock in both processes, ``time.time_ns()`` for the
  replay's ``--timing`` CSV).
  **replay late**: how far behind its schedule the replay published (p95 / max over the
  messages, its ``--json`` summary): a starved replay delays the packets, and that delay is
  counted in neither latency.
  Beside it the node's own ``latency_ms_p95`` (last event's packet arrival -> publication,
  node clock).
* **AVG(eps)**: ``cm-bnb evaluate`` of the recording against the bag's
  ``/ground_truth/twist`` (the truth averaged over each window), deg/s; and, as a check,
  the same computed here against the truth at the window centres.
* **certified in 1 s**: the fraction of the expected windows whose certificate says
  ``certified`` (gap <= 1 % of the objective: the YAML's rel_tol) and reached the recorder
  within 1 s of the window's end (the replay's wall time of the window's end).
* **cov**: the windows with a TwistWithCovarianceStamped, whether every angular block is
  symmetric positive definite, and the mean of ``e^T cov^-1 e`` (``e`` the error against
  the truth at the centre; 3 for a calibrated covariance).
* load, the whole machine's CPU busy fraction during the run, and busy processes that are
  not ours (the machine is shared).

Usage::

    .venv/bin/python bench/bench_node.py                 # both bags, 2 rounds (~3 min)
    .venv/bin/python bench/bench_node.py --rounds 1 --bags bags/sim_fast_dense.mcap

Writes ``bench/results/node.md`` and ``node.json`` (``--out``) and a plot of one run's
estimates against the ground truth (``--plot``, default ``docs/node_vs_gt.png``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from _harness import machine, parser, use_this_tree, write_report

REPO = use_this_tree("test")

from ros_procs import Proc  # noqa: E402
from ros_procs import ros_env as make_ros_env  # noqa: E402

BIN = REPO / ".venv" / "bin"
PY = str(BIN / "python") if (BIN / "python").exists() else sys.executable
NODE = [str(BIN / "rotation_estimator"), "--ros-args", "--params-file",
        str(REPO / "config" / "rotation_estimator.yaml")]
EVENTS_TOPIC = "/event_camera/events"
NS = "/rotation_estimator"
TWIST, COV, CERT = f"{NS}/angular_velocity", f"{NS}/angular_velocity_cov", f"{NS}/certificate"
GT_TOPIC = "/ground_truth/twist"
WINDOW_S = 0.01
BAGS = ("bags/sim_slow_dense.mcap", "bags/sim_fast_dense.mcap")
START_DELAY_S = 1.5
SETTLE_S = 1.5
CERT_WITHIN_S = 1.0
LATENCY_TARGET_MS = 100.0
EPS_TARGET_DEG = 20.0


@dataclass
class BagInfo:
    """What the bag gives offline: windows, packet times, ground truth."""

    path: str
    duration_s: float
    events: int
    event_rate: float                   # events / s (bag clock)
    packets_ns: np.ndarray              # bag log time of each event packet (sorted)
    event_t_ns: np.ndarray              # every event's time (sorted)
    windows: list                       # (start_ns, end_ns) of the complete windows
    gt_t_ns: np.ndarray
    gt_w: np.ndarray                    # (M, 3) rad/s

    @property
    def expected(self) -> int:
        return len(self.windows)


@dataclass
class RunResult:
    bag: str
    round: int
    ok: bool = True
    error: str = ""
    mev_s: float = math.nan
    expected: int = 0
    received: int = 0
    published: int = 0
    dropped: int = 0
    failed: int = 0
    packets_lost: int = 0
    deadline_misses: int = 0
    at_deadline: int = 0
    searched: int = 0
    certified_diag: int = 0
    changed: int = 0
    latency_ms_median: float = math.nan
    latency_ms_p95: float = math.nan
    latency_ms_max: float = math.nan
    node_latency_ms_p95: float = math.nan
    solve_ms_mean: float = math.nan
    avg_eps_evaluate: float = math.nan
    sd_eps_evaluate: float = math.nan
    evaluate_n: int = 0
    avg_eps_centre: float = math.nan
    certified_in_1s: int = 0
    certificates: int = 0
    cov_n: int = 0
    cov_spd: bool = False
    cov_mahal2_mean: float = math.nan
    cov_sd_deg_median: list = field(default_factory=list)
    shutdown_s: float = math.nan
    exit_code: int | None = None
    startup_s: float = math.nan
    cpu_busy_frac: float = math.nan
    load_before: list = field(default_factory=list)
    load_after: list = field(default_factory=list)
    others: list = field(default_factory=list)
    process_cpu_s: dict = field(default_factory=dict)  # during the replay + settle
    replay_cpu_s: float = math.nan
    replay_late_ms: list = field(default_factory=list)  # p95, max
    twists: list = field(default_factory=list)  # (centre_ns, recv_ns, wx, wy, wz)

    def targets(self) -> dict[str, bool]:
        """Issue 11's targets for this run."""
        return {"all published": self.published == self.expected and self.received == self.expected,
                "none dropped or failed": self.dropped == 0 and self.failed == 0,
                "latency p95 <= 100 ms": (self.node_latency_ms_p95 <= LATENCY_TARGET_MS
                                          and self.latency_ms_p95 <= LATENCY_TARGET_MS),
                "AVG(eps) <= 20 deg/s": self.avg_eps_evaluate <= EPS_TARGET_DEG}


# ----------------------------------------------------------------------------- the bag
def load_bag(path: str) -> BagInfo:
    from cm_bnb_ros.io.bags import open_bag, read_events
    from cm_bnb_ros.pipeline.windows import WindowCutter

    ev = read_events(REPO / path, EVENTS_TOPIC)[0]
    wins = [(int(w.start_ns), int(w.end_ns)) for w in WindowCutter(WINDOW_S).push(ev, "")
            if w.n_total > 0]
    with open_bag(REPO / path) as b:
        pk = np.array([m.timestamp_ns for m in b.raw_messages([EVENTS_TOPIC])], np.int64)
        gt_t, gt_w = [], []
        for m in b.messages([GT_TOPIC]):
            st, a = m.message.header.stamp, m.message.twist.angular
            gt_t.append(st.sec * 10**9 + st.nanosec)
            gt_w.append((a.x, a.y, a.z))
    dur = (int(ev.t[-1]) - int(ev.t[0])) / 1e9
    return BagInfo(path=path, duration_s=dur, events=len(ev), event_rate=len(ev) / dur,
                   packets_ns=np.sort(pk), event_t_ns=np.asarray(ev.t, np.int64), windows=wins,
                   gt_t_ns=np.array(gt_t, np.int64), gt_w=np.array(gt_w, float))


def _gt_at(info: BagInfo, t_ns) -> np.ndarray:
    t = np.asarray(t_ns, float)
    return np.stack([np.interp(t, info.gt_t_ns, info.gt_w[:, i]) for i in range(3)], axis=-1)


# ----------------------------------------------------------------------------- processes
def _cpu_times() -> tuple[int, int]:
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    return sum(vals), vals[3] + vals[4]


def other_processes() -> list[str]:
    """Busy processes that are not ours (for the load note): 'pid cpu% command' (ps's %cpu:
    CPU time over the process's lifetime)."""
    try:
        out = subprocess.run(["ps", "-eo", "pid,ppid,pcpu,args", "--sort=-pcpu"],
                             capture_output=True, text=True, timeout=10).stdout.splitlines()[1:]
    except Exception:  # noqa: BLE001
        return []
    me, parent, rows = os.getpid(), {}, []
    for ln in out:
        parts = ln.split(None, 3)
        if len(parts) == 4:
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

    return [f"{p[0]} {float(p[2]):.0f}% {p[3][:100]}" for p in rows
            if float(p[2]) >= 20.0 and not ours(int(p[0]))][:5]


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) used so far by process ``pid`` (0 if gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _process_cpu(node_pid: int, rec_pid: int) -> dict[str, float]:
    """CPU seconds so far of the node process, its solver workers (by name) and the
    recorder."""
    out = {"node": _cpu_s(node_pid), "recorder": _cpu_s(rec_pid)}
    for c in _children(node_pid):
        try:
            name = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")[0].decode()
            comm = Path(f"/proc/{c}/comm").read_text().strip()
        except OSError:
            continue
        if "multiprocessing" in name or comm.startswith("python"):
            key = "workers"
        else:
            key = comm
        out[key] = out.get(key, 0.0) + _cpu_s(c)
    return out


def run_one(info: BagInfo, k: int, tmp: Path, env: dict, params: list[str],
            rate: float = 1.0) -> RunResult:
    res = RunResult(bag=Path(info.path).stem, round=k, mev_s=info.event_rate / 1e6,
                    expected=info.expected)
    res.load_before = list(os.getloadavg())
    tmp.mkdir(parents=True, exist_ok=True)
    out = tmp / "out.mcap"
    t0 = time.monotonic()
    rec = Proc([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(out), "--topics", TWIST, COV,
                CERT, "/diagnostics"], env, tmp / "record.log")
    node = Proc(NODE + [a for kv in params for a in ("-p", kv)], env, tmp / "node.log")
    try:
        node.wait_for("ready:", 120)
        for topic in (TWIST, COV, CERT, "/diagnostics"):
            rec.wait_for(f"subscribed to {topic}", 30)
        res.startup_s = time.monotonic() - t0
        cpu0 = _cpu_times()
        pc0 = _process_cpu(node.p.pid, rec.p.pid)
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "replay", str(REPO / info.path),
                            "--rate", f"{rate:g}", "--wait-subscribers", "1", "--wait-topic",
                            EVENTS_TOPIC, "--wait-timeout", "60", "--start-delay",
                            str(START_DELAY_S), "--timing", str(tmp / "timing.csv"), "--json",
                            "--quiet"], env=env, cwd=REPO,
                           capture_output=True, text=True, timeout=120 + info.duration_s / rate)
        if r.returncode != 0:
            raise RuntimeError(f"replay failed ({r.returncode}): {r.stderr[-2000:]}")
        time.sleep(SETTLE_S)
        pc1 = _process_cpu(node.p.pid, rec.p.pid)
        res.process_cpu_s = {key: round(pc1[key] - pc0.get(key, 0.0), 3) for key in pc1}
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        res.replay_cpu_s = round(ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime, 3)
        summary = json.loads(r.stdout)
        res.replay_late_ms = [summary["late_p95_s"] * 1e3, summary["late_max_s"] * 1e3]
        ts = time.monotonic()
        node.p.send_signal(signal.SIGINT)
        res.exit_code = node.p.wait(60)
        res.shutdown_s = time.monotonic() - ts
        cpu1 = _cpu_times()
        tot, idle = cpu1[0] - cpu0[0], cpu1[1] - cpu0[1]
        res.cpu_busy_frac = (tot - idle) / tot if tot else math.nan
        if res.exit_code != 0:
            raise RuntimeError(f"node exited {res.exit_code}:\n{node.text()[-2000:]}")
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
        res.load_after = list(os.getloadavg())
        res.others = other_processes()
    analyse(res, info, out, env)
    return res


# ----------------------------------------------------------------------------- analysis
def analyse(res: RunResult, info: BagInfo, out: Path, env: dict) -> None:
    from cm_bnb_ros.io.bags import open_bag

    twists, covs, certs, diags = [], [], [], []
    with open_bag(out) as b:
        for m in b.messages():
            msg = m.message
            if m.topic in (TWIST, COV):
                st = msg.header.stamp
                stamp = st.sec * 10**9 + st.nanosec
                if m.topic == TWIST:
                    a = msg.twist.angular
                    twists.append((stamp, m.timestamp_ns, a.x, a.y, a.z))
                else:
                    a = msg.twist.twist.angular
                    c = np.asarray(msg.twist.covariance, float).reshape(6, 6)[3:, 3:]
                    covs.append((stamp, np.array([a.x, a.y, a.z]), c))
            elif m.topic == CERT:
                certs.append((m.timestamp_ns, {kv.key: kv.value for kv in msg.values}))
            elif m.topic == "/diagnostics":
                for s in msg.status:
                    if s.name.startswith("rotation_estimator"):
                        diags.append({kv.key: kv.value for kv in s.values})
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
    res.packets_lost = num("packets_lost", int, 0)
    res.deadline_misses = num("deadline_misses", int, 0)
    res.at_deadline = num("windows_published_at_deadline", int, 0)
    res.searched = num("windows_searched", int, 0)
    res.certified_diag = num("windows_certified", int, 0)
    res.changed = num("certificates_changed", int, 0)
    res.node_latency_ms_p95 = num("latency_ms_p95")
    res.solve_ms_mean = num("solve_time_ms_mean")
    if res.received < info.expected:
        res.error += (f" only {res.received} of {info.expected} windows reached the node "
                      f"({res.packets_lost} packets counted lost);")
    stamps = [t[0] for t in twists]
    if stamps != sorted(stamps) or len(set(stamps)) != len(stamps):
        res.error += " the estimates are not in window order;"

    # bag time -> the replay's wall time, from its --timing CSV (every message it published)
    with open(out.parent / "timing.csv", newline="") as f:
        table = list(csv.DictReader(f))
    rows = np.array([(int(x["bag_ns"]), int(x["wall_ns"])) for x in table],
                    np.int64).reshape(-1, 2)
    is_packet = np.array([x["topic"] == EVENTS_TOPIC for x in table], bool)
    if not is_packet.any():
        res.error += " the replay's timing lists no event packet;"
        return
    packet_wall = dict(zip(rows[is_packet, 0].tolist(), rows[is_packet, 1].tolist()))
    order = np.argsort(rows[:, 0], kind="stable")
    tb, tw = rows[order, 0].astype(float), rows[order, 1].astype(float)

    def wall_of(bag_ns: float) -> float:
        """Wall time (ns) of bag time ``bag_ns``: interpolated between the published messages
        (the replay keeps the bag's spacing), extrapolated at the ends."""
        if bag_ns < tb[0]:
            return float(tw[0] - (tb[0] - bag_ns))
        if bag_ns > tb[-1]:
            return float(tw[-1] + (bag_ns - tb[-1]))
        return float(np.interp(bag_ns, tb, tw))

    half = int(round(WINDOW_S * 1e9)) // 2
    lat = []
    for centre, recv, *_ in twists:
        j = int(np.searchsorted(info.event_t_ns, centre + half, side="left")) - 1
        k = int(np.searchsorted(info.packets_ns, info.event_t_ns[max(j, 0)], side="right")) - 1
        pk = int(info.packets_ns[max(k, 0)])
        lat.append((recv - packet_wall.get(pk, wall_of(float(pk)))) / 1e6)
    if lat:
        lat = np.asarray(lat)
        res.latency_ms_median = float(np.median(lat))
        res.latency_ms_p95 = float(np.percentile(lat, 95))
        res.latency_ms_max = float(lat.max())
        est = np.array([t[2:] for t in twists])
        res.avg_eps_centre = float(np.degrees(np.linalg.norm(
            est - _gt_at(info, [t[0] for t in twists]), axis=1)).mean())
    res.certificates = len(certs)
    for recv, v in certs:
        end = int(v.get("end_ns", "0"))
        if v.get("certified") == "true" and (recv - wall_of(end)) / 1e9 <= CERT_WITHIN_S:
            res.certified_in_1s += 1
    if covs:
        res.cov_n = len(covs)
        m2, spd, sds = [], True, []
        for stamp, w, c in covs:
            spd &= bool(np.allclose(c, c.T) and np.linalg.eigvalsh(0.5 * (c + c.T)).min() > 0)
            e = w - _gt_at(info, [stamp])[0]
            m2.append(float(e @ np.linalg.solve(c, e)))
            sds.append(np.degrees(np.sqrt(np.abs(np.diag(c)))))
        res.cov_spd, res.cov_mahal2_mean = spd, float(np.mean(m2))
        res.cov_sd_deg_median = [float(v) for v in np.median(np.array(sds), axis=0)]
    ev = subprocess.run([PY, "-m", "cm_bnb_ros.tools.cli", "evaluate", str(out),
                         "--ground-truth", str(REPO / info.path), "--gt-topic", GT_TOPIC,
                         "--estimate-topic", TWIST, "--json"], env=env, cwd=REPO,
                        capture_output=True, text=True, timeout=300)
    if ev.returncode == 0:
        row = json.loads(ev.stdout)["methods"][0]
        res.avg_eps_evaluate, res.sd_eps_evaluate = row["avg_eps"], row["sd_eps"]
        res.evaluate_n = row["n"]
    else:
        res.error += f" cm-bnb evaluate failed ({ev.returncode}): {ev.stderr.strip()[-300:]};"
    res.error = res.error.strip()


# ------------------------------------------------------------------------------ output
def _f(v, fmt="{:.0f}"):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


HEADER = ("| bag | Mev/s | round | expected | published | dropped | failed | deadline misses "
          "| latency ms median / p95 / max (node p95) | AVG(eps) deg/s evaluate (N) / at centre "
          "| searched | certified in 1 s | cov: N, SPD, mean e'C^-1 e, median sd deg/s "
          "| replay late ms p95 / max "
          "| shutdown s (exit) | load 1m before/after | CPU busy | targets |")


def table(results: list[RunResult]) -> str:
    rows = [HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    for r in results:
        if not r.ok:
            rows.append(f"| {r.bag} | {r.mev_s:.2f} | {r.round} | FAILED: {r.error[:300]} |"
                        + " |" * 15)
            continue
        missed = [k for k, ok in r.targets().items() if not ok]
        sd = "/".join(f"{v:.1f}" for v in r.cov_sd_deg_median) or "-"
        rows.append(
            f"| {r.bag} | {r.mev_s:.2f} | {r.round} | {r.expected} | {r.published} "
            f"| {r.dropped} | {r.failed} | {r.deadline_misses} "
            f"| {_f(r.latency_ms_median)} / {_f(r.latency_ms_p95)} / {_f(r.latency_ms_max)} "
            f"({_f(r.node_latency_ms_p95)}) "
            f"| {_f(r.avg_eps_evaluate, '{:.2f}')} ({r.evaluate_n}) / {_f(r.avg_eps_centre, '{:.2f}')} "
            f"| {r.searched} | {r.certified_in_1s}/{r.expected} "
            f"| {r.cov_n}, {'yes' if r.cov_spd else 'no'}, {_f(r.cov_mahal2_mean, '{:.2f}')}, {sd} "
            f"| {' / '.join(_f(v, '{:.1f}') for v in r.replay_late_ms) or '-'} "
            f"| {_f(r.shutdown_s, '{:.2f}')} ({r.exit_code}) "
            f"| {_f(r.load_before[0], '{:.2f}')} / {_f(r.load_after[0], '{:.2f}')} "
            f"| {_f(r.cpu_busy_frac * 100, '{:.0f}%')} "
            f"| {'all met' if not missed else 'MISSED: ' + ', '.join(missed)} |")
    return "\n".join(rows)


def write_results(results: list[RunResult], out: Path, meta: dict) -> str:
    jr = []
    for r in results:
        dd = asdict(r)
        dd["twists"] = [list(map(float, t)) for t in r.twists]
        dd["targets"] = r.targets()
        jr.append(dd)
    notes = [f"- {r.bag} round {r.round}: {r.error}" for r in results if r.error]
    others = [f"- {r.bag} round {r.round}: " + "; ".join(f"`{p}`" for p in r.others)
              for r in results if r.others]
    lines = [
        "# Node benchmark: real time with the shipped configuration",
        "",
        f"Machine: {meta['machine']}, {meta['cores']} cores (shared with other work while "
        f"measured), python {meta['python']}; {meta['date']}; total {meta['total_s']:.0f} s. "
        "Written by `bench/bench_node.py` (its docstring defines every column).",
        "",
        "The node runs as the README says, `.venv/bin/rotation_estimator --ros-args "
        "--params-file config/rotation_estimator.yaml`, nothing overridden; each bag is "
        f"replayed at {meta.get('rate', 1.0):g}x by `cm-bnb replay`, recorded by `cm-bnb record` "
        "on the same 2 cores"
        + (f", **with {meta['hogs']} CPU-bound processes at nice 19 running throughout**"
           if meta.get("hogs") else "")
        + (f" (**node parameters over the YAML: {' '.join(meta['params'])}**)" if meta.get("params")
           else "") + ". "
        f"Targets (issue 11): every complete window published, none dropped or failed, "
        f"latency p95 <= {LATENCY_TARGET_MS:.0f} ms, AVG(eps) of `cm-bnb evaluate` <= "
        f"{EPS_TARGET_DEG:.0f} deg/s.",
        "",
        table(results),
        "",
        *(["Notes:", "", *notes, ""] if notes else []),
        *(["Busy processes not ours at the end of a run (the machine is shared):", "", *others, ""]
          if others else []),
        f"Load: 1-min load average {meta['load_start'][0]:.2f} at the start, "
        f"{meta['load_end'][0]:.2f} at the end.",
        "",
        *[line for note in meta.get("notes", []) for line in (note, "")],
    ]
    text = "\n".join(lines)
    write_report(out, text, {"meta": meta, "runs": jr})
    return text


def plot_run(r: RunResult, info: BagInfo, path: Path) -> None:
    """The run's published angular velocity against the bag's ground truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = info.gt_t_ns[0]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    tw = np.array(r.twists, float) if r.twists else np.zeros((0, 5))
    for i, (ax, lab) in enumerate(zip(axes, "xyz")):
        ax.plot((info.gt_t_ns - t0) / 1e9, info.gt_w[:, i], "k-", lw=1.2,
                label="/ground_truth/twist (bag)")
        if len(tw):
            ax.plot((tw[:, 0] - t0) / 1e9, tw[:, 2 + i], "o", color="tab:red", ms=4,
                    label=f"published estimate ({r.published} of {r.expected} windows)")
        ax.set_ylabel(f"omega_{lab} rad/s")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time since the first ground-truth sample, s (events' clock)")
    fig.suptitle(f"rotation_estimator, shipped YAML, {r.bag} replayed at 1x: AVG(eps) "
                 f"{r.avg_eps_evaluate:.2f} deg/s, latency p95 {r.latency_ms_p95:.0f} ms",
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = parser(__doc__, "node", description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bags", nargs="+", default=list(BAGS))
    ap.add_argument("--rounds", type=int, default=2, help="runs per bag (interleaved)")
    ap.add_argument("--plot", default=str(REPO / "docs" / "node_vs_gt.png"),
                    help="plot of the first run of the first bag ('' for none)")
    ap.add_argument("--keep", action="store_true", help="keep the run folders (logs, recordings)")
    ap.add_argument("--note", action="append", default=[], metavar="TEXT",
                    help="a paragraph added to the report (e.g. earlier runs' figures)")
    ap.add_argument("--hogs", type=int, default=0, metavar="N",
                    help="run N CPU-bound processes at nice 19 during the runs (a loaded "
                         "robot computer's mildest load; the targets: 2)")
    ap.add_argument("--rate", type=float, default=1.0, help="replay rate (default 1x)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="a node parameter over the shipped YAML (repeatable; the targets are "
                         "measured without any)")
    args = ap.parse_args(argv)

    t0 = time.monotonic()
    m = machine()
    meta = {"machine": m["cpu"], "cores": m["cores"], "python": m["python"], "date": m["date"],
            "load_start": m["load"], "others_start": other_processes()}
    env = make_ros_env()
    # a domain the test suite's (1..101, from the pid) never uses: another run's node on
    # the same domain would mix its estimates into the recording
    env["ROS_DOMAIN_ID"] = os.environ.get("ROS_DOMAIN_ID") or str(102 + os.getpid() % 100)
    env["AMENT_PREFIX_PATH"] = str(REPO / ".venv")
    meta["ros_domain_id"] = env["ROS_DOMAIN_ID"]
    meta["params"] = list(args.param)
    meta["notes"] = list(args.note)
    infos = {b: load_bag(b) for b in args.bags}
    for b, i in infos.items():
        print(f"[bench] {b}: {i.duration_s:.3f} s, {i.events} events "
              f"({i.event_rate / 1e6:.2f} Mev/s), {i.expected} complete windows", flush=True)
    root = Path(tempfile.mkdtemp(prefix="bench_node_"))
    results = []
    meta["hogs"], meta["rate"] = args.hogs, args.rate
    hogs = [subprocess.Popen(["nice", "-n", "19", PY, "-c", "while True: pass"])
            for _ in range(args.hogs)]
    try:
        for k in range(args.rounds):
            for b in args.bags:
                r = run_one(infos[b], k, root / f"{Path(b).stem}_{k}", env, args.param,
                            args.rate)
                results.append(r)
                print(f"[bench] {r.bag} round {k}: " + (
                    f"published {r.published}/{r.expected}, dropped {r.dropped}, failed "
                    f"{r.failed}, latency p95 {r.latency_ms_p95:.0f} ms (node "
                    f"{r.node_latency_ms_p95:.0f}), AVG(eps) {r.avg_eps_evaluate:.2f}, "
                    f"certified {r.certified_in_1s}, shutdown {r.shutdown_s:.2f} s"
                    + (f" [{r.error}]" if r.error else "") if r.ok else f"FAILED: {r.error}"),
                    flush=True)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        if args.keep:
            print(f"[bench] run folders kept in {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    meta["total_s"] = time.monotonic() - t0
    meta["load_end"] = machine()["load"]
    first = next((r for r in results if r.ok), None)
    if args.plot and first is not None:
        plot_run(first, infos[next(b for b in args.bags if Path(b).stem == first.bag)],
                 Path(args.plot))
        meta["plot"] = os.path.relpath(args.plot, REPO)
    print(write_results(results, Path(args.out), meta))
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
