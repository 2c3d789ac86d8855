"""The solver worker process (cm_bnb_ros.pipeline._worker) and its warm-up: a first-solve
worker warms up, then says ready (with the seconds its warm-up took); a global-search
worker lowers its priority (every thread's) and says ready at once, then warms up: nothing
waits for it but the node's start, which it would otherwise slow on a busy machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

PROBE = """
import json, os, sys, threading, time
from multiprocessing import Pipe
import cm_bnb_ros.pipeline._worker as w
from cm_bnb_ros.pipeline.solving import SolveSettings

nice = int(sys.argv[1])
seen = {"parent": os.nice(0)}
warmed = threading.Event()
parent, child = Pipe()
class Sent:  # the worker's end of the pipe, keeping what it sent
    def __init__(self, conn):
        self.conn, self.kinds = conn, []
    def send(self, msg):
        self.kinds.append(msg[0] if msg else msg)
        self.conn.send(msg)
    def recv(self):
        return self.conn.recv()
    def close(self):
        self.conn.close()
child = Sent(child)
def fake_warm_up(settings, camera):
    seen["warm_up_nice"] = os.nice(0)
    seen["ready_before_warm_up"] = child.kinds == ["ready"]
    time.sleep(0.2)
    warmed.set()
w.warm_up = fake_warm_up
def parent_side():
    kind, pid, took = parent.recv()
    warmed.wait(60)
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    seen.update(kind=kind, pid=pid == os.getpid(), took=took, threads=len(tids),
                after=sorted({os.getpriority(os.PRIO_PROCESS, t) for t in tids}))
    print(json.dumps(seen), flush=True)
    parent.send(None)  # stop: the worker flushes and exits 0
threading.Thread(target=parent_side).start()
w.worker_main(child, SolveSettings(method="gd", r_max=2.0, min_events=1), 1, True, None, nice=nice)
"""


def _probe(nice: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", PROBE, str(nice)], capture_output=True, text=True,
                         env=env, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_a_first_solve_worker_is_ready_once_warm():
    seen = _probe(0)
    assert not seen["ready_before_warm_up"] and seen["warm_up_nice"] == seen["parent"], seen
    assert seen["kind"] == "ready" and seen["pid"] and 0.2 <= seen["took"] < 60, seen
    assert seen["after"] == [seen["parent"]], seen


@pytest.mark.parametrize("nice", [19])
def test_a_global_worker_is_ready_at_once_then_warms_up_at_its_low_priority(nice):
    seen = _probe(nice)
    low = min(seen["parent"] + nice, 19)
    assert seen["ready_before_warm_up"] and seen["warm_up_nice"] == low, seen
    assert seen["kind"] == "ready" and seen["took"] < 0.2, seen
    # every thread (this probe's parent side too, started before) runs niced after it
    assert seen["threads"] >= 2 and seen["after"] == [low], seen
