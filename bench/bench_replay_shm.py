#!/usr/bin/env python3
"""Packets lost by a subscriber held up for a moment, by the replay's shared-memory segment.

``cm-bnb replay bags/sim_fast_dense.mcap --topics /event_camera/events`` (63 EventPackets
of ~118 KB, BEST_EFFORT, 250 per second at 1x) into ``cm-bnb record`` on loopback DDS (a
private domain, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``); while the replay publishes,
the recorder is stopped (SIGSTOP) for ``--stalls`` seconds and let go (SIGCONT), as a
loaded machine or a pause holds a subscriber's receive thread up. Per ``--shm-mib`` value
(the replay's option; 0: the middleware's 512 KiB segment) and stall, ``--rounds`` runs,
alternating: the packets the recorder got, and how many were published during the stop
(from the replay's ``--timing``: a run whose stop missed the publishing is marked).

Usage::

    .venv/bin/python bench/bench_replay_shm.py [--rounds 3] [--stalls 0.1 0.25]
        [--shm 0 32] [--rate 1] [--out bench/results/replay_shm]

Writes ``OUT.md`` and ``OUT.json``.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _harness import machine, machine_line, parser, use_this_tree, write_report

REPO = use_this_tree()
PY = sys.executable
BAG = str(REPO / "bags" / "sim_fast_dense.mcap")
TOPIC = "/event_camera/events"


def one_run(folder: Path, env: dict, shm_mib: int, stall_s: float, rate: float) -> dict:
    """One replay into a recorder stopped for ``stall_s`` while it publishes."""
    folder.mkdir(parents=True)
    timing = folder / "timing.csv"
    with open(folder / "record.log", "wb") as rlog, open(folder / "replay.log", "wb") as plog:
        rec = subprocess.Popen([PY, "-m", "cm_bnb_ros.tools.cli", "record", str(folder / "rec.mcap"),
                                "--topics", TOPIC, "--json"], env=env, stdout=rlog,
                               stderr=subprocess.STDOUT, cwd=REPO)
        rep = subprocess.Popen([PY, "-m", "cm_bnb_ros.tools.cli", "replay", BAG, "--topics", TOPIC,
                                "--rate", str(rate), "--timing", str(timing), "--shm-mib",
                                str(shm_mib)], env=env, stdout=plog, stderr=subprocess.STDOUT,
                               cwd=REPO)
        try:
            deadline = time.monotonic() + 90
            while b"publishing in 1 s" not in (folder / "replay.log").read_bytes():
                if rep.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError((folder / "replay.log").read_text())
                time.sleep(0.02)
            # the replay publishes from 1 s after that line for 0.25 s / rate: stop mid-way
            time.sleep(1.0 + max(0.0, 0.125 / rate - stall_s / 2))
            t_stop = time.time_ns()
            rec.send_signal(signal.SIGSTOP)
            time.sleep(stall_s)
            t_cont = time.time_ns()
            rec.send_signal(signal.SIGCONT)
            rep.wait(90)
            time.sleep(0.5)
            rec.send_signal(signal.SIGINT)
            rec.wait(30)
        finally:
            for p in (rec, rep):
                if p.poll() is None:
                    p.send_signal(signal.SIGCONT)
                    p.kill()
                    p.wait(5)
    with open(timing, newline="") as f:
        wall = [int(x["wall_ns"]) for x in csv.DictReader(f)]
    summary = json.loads((folder / "record.log").read_text().strip().splitlines()[-1])
    return {"shm_mib": shm_mib, "stall_s": stall_s, "published": len(wall),
            "during_stop": sum(t_stop <= w <= t_cont for w in wall),
            "recorded": summary["counts"].get(TOPIC, 0)}


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, "replay_shm")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--stalls", type=float, nargs="+", default=[0.1, 0.25])
    ap.add_argument("--shm", type=int, nargs="+", default=[0, 32])
    ap.add_argument("--rate", type=float, default=1.0)
    args = ap.parse_args(argv)
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    m = machine()
    t0 = time.time()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_replay_shm_") as tmp:
        for k in range(args.rounds):
            for stall in args.stalls:
                for shm in args.shm:
                    r = one_run(Path(tmp) / f"{k}_{stall}_{shm}", env, shm, stall, args.rate)
                    r["round"] = k
                    rows.append(r)
                    print(f"[bench] round {k} stall {stall} s --shm-mib {shm}: recorded "
                          f"{r['recorded']} of {r['published']} ({r['during_stop']} published "
                          "during the stop)", flush=True)
    lines = ["# Packets lost by a subscriber held up for a moment (bench/bench_replay_shm.py)", "",
             machine_line(m, then=f"{time.time() - t0:.0f} s"), "",
             f"`cm-bnb replay bags/sim_fast_dense.mcap --topics {TOPIC} --rate {args.rate:g}` "
             "into `cm-bnb record`, the recorder stopped (SIGSTOP) for the stall while the "
             "replay publishes (loopback DDS, Fast DDS). Recorded of published (published "
             "during the stop); a run whose stop missed the publishing is marked `missed`.", "",
             "| stall s | --shm-mib | " + " | ".join(f"round {k}" for k in range(args.rounds))
             + " | lost in all |", "|---|---|" + "---|" * args.rounds + "---|"]
    for stall in args.stalls:
        for shm in args.shm:
            rs = [r for r in rows if r["stall_s"] == stall and r["shm_mib"] == shm]
            cells = [f"{r['recorded']}/{r['published']} ({r['during_stop']})"
                     + ("" if r["during_stop"] else " missed") for r in rs]
            lost = sum(r["published"] - r["recorded"] for r in rs)
            lines.append(f"| {stall:g} | {shm} | " + " | ".join(cells) + f" | {lost} |")
    write_report(args.out, "\n".join(lines) + "\n", {"meta": m, "rows": rows})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
