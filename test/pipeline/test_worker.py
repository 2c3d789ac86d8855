"""The solver worker process (cm_bnb_ros.pipeline._worker): a global-search worker warms up
at its parent's priority and lowers it only then, before it says ready, with the seconds
its warm-up took (a niced warm-up on a busy machine would hold the node's start back)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

PROBE = """
import json, os, threading, time
from multiprocessing import Pipe
import cm_bnb_ros.pipeline._worker as w
from cm_bnb_ros.pipeline.solving import SolveSettings

seen = {"parent": os.nice(0)}
def fake_warm_up(settings, camera):
    seen["warm_up"] = os.nice(0)
    time.sleep(0.2)
w.warm_up = fake_warm_up
parent, child = Pipe()
def parent_side():
    kind, pid, took = parent.recv()
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    seen.update(kind=kind, pid=pid == os.getpid(), took=took, threads=len(tids),
                after=sorted({os.getpriority(os.PRIO_PROCESS, t) for t in tids}))
    print(json.dumps(seen), flush=True)
    parent.send(None)  # stop: the worker flushes and exits 0
threading.Thread(target=parent_side).start()
w.worker_main(child, SolveSettings(method="gd", r_max=2.0, min_events=1), 1, True, None,
              nice=w.GLOBAL_NICE)
"""


def test_a_global_worker_warms_up_at_normal_priority_then_lowers_it():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                         cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout)
    assert seen["warm_up"] == seen["parent"], seen
    # every thread (this probe's parent side too, started before) runs niced after it
    assert seen["threads"] >= 2 and seen["after"] == [min(seen["parent"] + 19, 19)], seen
    assert seen["kind"] == "ready" and seen["pid"] and 0.2 <= seen["took"] < 60, seen
