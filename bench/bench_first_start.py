#!/usr/bin/env python3
"""First start of the ``rotation_estimator`` node after setup: launch -> ``ready``, in seconds.

What a robot waits for when its node starts after an install or an update: from the
process's launch to the node's ``ready:`` line (it has subscribed to the events), with the
shipped ``config/rotation_estimator.yaml`` (one first-solve worker and one global-search
worker on these 2 cores, each warming its kernels up). Each case starts from a fresh,
empty numba cache folder (``CM_BNB_NUMBA_CACHE_DIR``), so nothing measured earlier helps.
The checkout measured is a snapshot of the committed tree (``git archive HEAD``, its
``.venv`` a link to this one's, put first on ``PYTHONPATH``): on a checkout shared with
others' uncommitted edits, a kernel's source changing between the precompile and a start
would make that start compile it (the node's line says so), which is not what a start after
setup does.

* **after setup**: ``scripts/setup.sh``'s last step, ``python -m cm_bnb_ros.node.precompile
  --params-file config/rotation_estimator.yaml``, is run first (its time is the setup's
  cost, reported beside), then the node starts ``--rounds`` times, from the venv
  (``.venv/bin/rotation_estimator``, the checkout) and from a colcon workspace's install
  space (the README's workspace recipe: ``colcon build``, ``source install/setup.bash``,
  ``ros2 run cm_bnb_ros rotation_estimator`` with the installed YAML; a copy of the
  package at another path, which the cache serves as well);
* **no precompile** (before this step existed): the first start compiles every kernel; the
  second loads what the first cached.

Columns: **ready s** -- launch to the ``ready:`` line (``ros2 run`` included for the
install space); **CPU s** -- the CPU time (user + system) the node's process group (the
node, its workers, ``ros2 run``) had used by then: the work a start needs whatever the
load (on 2 idle cores a start takes at least half of it); **warm-up s** -- the node's own
``solver pool ready ... in X s`` (its workers' warm-up); **kernels** -- the line's note
(from the cache, or compiling N and why);
the 1-min load average before the start (the machine is shared with other work).
Target (issue 24): ready within 5 s after setup.

Usage::

    .venv/bin/python bench/bench_first_start.py            # 3 rounds (~3 min under load)
    .venv/bin/python bench/bench_first_start.py --quick    # 1 round

Writes ``bench/results/first_start.md`` and ``first_start.json`` (``--out``).
"""

from __future__ import annotations

import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _harness import machine, machine_line, parser, use_this_tree, write_report

REPO = use_this_tree("test")
VENV_BIN = REPO / ".venv" / "bin"
CONFIG = REPO / "config" / "rotation_estimator.yaml"
READY = "ready: "
TARGET_S = 5.0
POOL = re.compile(r"solver pool ready: .*, in ([0-9.]+) s(?: \((.*)\))?")


def _env(cache: Path, home: Path) -> dict:
    drop = ("NUMBA_CACHE_DIR", "VIRTUAL_ENV", "PYTHONPATH", "COLCON_PREFIX_PATH")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(CM_BNB_NUMBA_CACHE_DIR=str(cache), HOME=str(home), PYTHONUNBUFFERED="1",
               ROS_DOMAIN_ID=str(os.getpid() % 100 + 101), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def _snapshot(dest: Path) -> Path:
    """The committed tree (``git archive HEAD``) in ``dest``, with a link to the venv."""
    dest.mkdir()
    archive = subprocess.run(["git", "archive", "HEAD"], cwd=REPO, capture_output=True, check=True,
                             timeout=120).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True, timeout=120)
    (dest / ".venv").symlink_to(REPO / ".venv", target_is_directory=True)
    return dest


def _build_workspace(checkout: Path, home: Path, env: dict) -> Path:
    """The README's workspace of ``checkout``, built in ``home``; returns the workspace."""
    from test_workspace import ACTIVATE, BUILD, MAKE_WS

    script = "set -e\n" + "\n".join((ACTIVATE, MAKE_WS, BUILD))
    r = subprocess.run(["bash", "-c", script], cwd=checkout, env=env, capture_output=True,
                       text=True, timeout=600)
    if r.returncode != 0:
        raise SystemExit(f"colcon build failed:\n{r.stdout}\n{r.stderr}")
    return home / "ros2_ws"


def _group_cpu_s(pgid: int) -> float:
    """CPU seconds (user + system) used so far by the live processes of group ``pgid``."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        if int(fields[2]) == pgid:  # fields after the name: state, ppid, pgrp, ...
            total += int(fields[11]) + int(fields[12])  # utime, stime
    return total / tick


def _start(args: list[str], env: dict, log: Path, cwd: Path) -> dict:
    """Launch the node, time it to its ``ready:`` line, stop it (SIGINT to its group)."""
    load = os.getloadavg()[0]
    with open(log, "wb") as f:
        t0 = time.perf_counter()
        p = subprocess.Popen(args, env=env, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, cwd=cwd, start_new_session=True)
        ready = None
        try:
            while time.perf_counter() - t0 < 300:
                if READY in log.read_text(errors="replace").replace("solver pool ready: ", ""):
                    ready = time.perf_counter() - t0
                    cpu = _group_cpu_s(p.pid)
                    break
                if p.poll() is not None:
                    break
                time.sleep(0.02)
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
    text = log.read_text(errors="replace")
    if ready is None:
        raise SystemExit(f"the node did not get ready ({' '.join(args)}):\n{text}")
    m = POOL.search(text)
    return {"ready_s": round(ready, 2), "cpu_s": round(cpu, 2),
            "warm_up_s": float(m.group(1)) if m else None,
            "kernels": (m.group(2) or "") if m else "", "load_1m": round(load, 2),
            "exit": p.returncode}


def _precompile(checkout: Path, env: dict) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([str(VENV_BIN / "python"), "-m", "cm_bnb_ros.node.precompile",
                        "--params-file", str(checkout / "config" / CONFIG.name)], cwd=checkout,
                       env=env | {"PYTHONPATH": str(checkout)}, capture_output=True, text=True,
                       timeout=900)
    if r.returncode != 0:
        raise SystemExit(f"precompile failed:\n{r.stdout}\n{r.stderr}")
    return time.perf_counter() - t0


def main() -> None:
    ap = parser(__doc__, "first_start", quick="1 round of starts after setup")
    ap.add_argument("--rounds", type=int, default=3, help="starts per copy after setup (default 3)")
    args = ap.parse_args()
    rounds = 1 if args.quick else args.rounds
    m0 = machine()
    t_all = time.perf_counter()
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="cm_bnb_first_start_") as tmp_s:
        tmp = Path(tmp_s)
        home = tmp / "home"
        home.mkdir()
        checkout = _snapshot(tmp / "checkout")
        venv_cmd = [str(VENV_BIN / "rotation_estimator"), "--ros-args", "--params-file",
                    str(checkout / "config" / CONFIG.name)]
        # after setup: precompile into a fresh cache, then start from both copies
        env = _env(tmp / "cache_setup", home)
        ws = _build_workspace(checkout, home, env)
        from test_workspace import ACTIVATE, RUN

        ws_cmd = ["bash", "-c", f"{ACTIVATE}\ncd {ws} && source install/setup.bash\n{RUN}"]
        setup_s = _precompile(checkout, env)
        print(f"precompile (setup's last step): {setup_s:.1f} s", flush=True)
        venv_env = env | {"PYTHONPATH": str(checkout)}
        for k in range(rounds):
            for copy, cmd, e in (("venv", venv_cmd, venv_env), ("install space", ws_cmd, env)):
                row = {"case": "after setup", "copy": copy, "round": k,
                       **_start(cmd, e, tmp / "node.log", checkout)}
                rows.append(row)
                print(row, flush=True)
        # no precompile: the first start compiles, the second loads
        env = _env(tmp / "cache_cold", home) | {"PYTHONPATH": str(checkout)}
        for k in range(2):
            row = {"case": "no precompile", "copy": "venv", "round": k,
                   **_start(venv_cmd, env, tmp / "node.log", checkout)}
            rows.append(row)
            print(row, flush=True)
    total = time.perf_counter() - t_all
    after = [r["ready_s"] for r in rows if r["case"] == "after setup"]
    worst = max(after)
    cpu = statistics.median(r["cpu_s"] for r in rows if r["case"] == "after setup")
    lines = [
        "# First start after setup: launch to ready",
        "",
        machine_line(m0, then=f"load average (1, 5, 15 min) {m0['load']} at the start, "
                     f"{[round(v, 2) for v in os.getloadavg()]} at the end; total {total:.0f} s. "
                     "Written by `bench/bench_first_start.py` (its docstring defines every column)."),
        "",
        f"The node with the shipped YAML, each case from an empty numba cache. After setup "
        f"(the kernels compiled by `python -m cm_bnb_ros.node.precompile`, "
        f"{setup_s:.1f} s here), the node is ready in {statistics.median(after):.1f} s "
        f"(median of {len(after)}; at most {worst:.1f} s) from the venv and from a colcon "
        f"install space: target {TARGET_S:g} s {'met' if worst <= TARGET_S else 'NOT met'}. "
        f"Without the precompile its first start takes "
        f"{rows[-2]['ready_s']:.1f} s (compiling), its second {rows[-1]['ready_s']:.1f} s. "
        f"A start after setup uses {cpu:.1f} CPU s (median; the cores were shared with the "
        "other work the load column counts).",
        "",
        "| case | copy | round | ready s | CPU s | warm-up s | kernels | load 1m |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['case']} | {r['copy']} | {r['round']} | {r['ready_s']:.1f} | "
                     f"{r['cpu_s']:.1f} | "
                     f"{r['warm_up_s'] if r['warm_up_s'] is not None else '-'} | "
                     f"{r['kernels'].replace(str(tmp), '$TMP') or '-'} | {r['load_1m']:.2f} |")
    text = "\n".join(lines)
    print(text)
    write_report(args.out, text, {"machine": m0, "precompile_s": round(setup_s, 2),
                                  "total_s": round(total, 1), "rows": rows})


if __name__ == "__main__":
    sys.exit(main())
