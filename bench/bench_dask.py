"""Dask backend benchmark: windows/s of the Dask pool with 1 and 2 workers against the local
spawn pool with 1 and 2 workers, in the same run, on the same windows.

Windows: every 10 ms window of ``bags/sim_fast_dense.mcap`` (7.1 Mev/s), capped at
``--max-events`` events (default 2000), solved by ``--method`` (default gd) from zero (no
warm start), as ``cm-bnb estimate --start zero`` does. For each backend and worker count:

* ``pool``: the pool started (workers warm), then every window submitted with the
  ``block`` policy (3 windows in flight per worker, as estimate) and drained, the bag's
  windows ``--passes`` times over (renumbered); windows/s = windows / that time;
* ``estimate``: the whole ``cm-bnb estimate`` command (bag read, pool start and warm-up,
  solving, writing the results), ``--workers N`` or ``--scheduler``; windows/s = windows /
  its wall time.

The Dask cluster is a ``distributed.LocalCluster`` of N worker processes with one thread
each, bound to 127.0.0.1 (started outside the timings). The runs alternate backends, so
the load of a shared machine falls on both alike; the load average is recorded. Every run
must give the same records (every field but the solve time) as the first.

Run:  .venv/bin/python bench/bench_dask.py [--method gd] [--max-events 2000] [--passes 8]
      [--repeats 1]
Writes ``bench/results/dask.md`` and ``bench/results/dask.json``.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from _harness import machine, parser, use_this_tree, write_report

REPO = use_this_tree()
os.environ.setdefault("CM_BNB_NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

from cm_bnb_ros.io.results import read_results_mcap  # noqa: E402
from cm_bnb_ros.pipeline.dask_pool import make_pool  # noqa: E402
from cm_bnb_ros.pipeline.jobs import WindowJob  # noqa: E402
from cm_bnb_ros.pipeline.pool import PoolConfig, available_cores  # noqa: E402
from cm_bnb_ros.pipeline.solving import SolveSettings  # noqa: E402
from cm_bnb_ros.pipeline.windows import cut_windows  # noqa: E402
from cm_bnb_ros.tools.cli import run_captured  # noqa: E402
from cm_bnb_ros.tools.recording import load_input  # noqa: E402

BAG = REPO / "bags" / "sim_fast_dense.mcap"
TOPIC = "/event_camera/events"
PER_WORKER = 3  # windows in flight per worker (estimate's 1 + _QUEUE_PER_WORKER)


def record(r) -> dict:
    d = r.to_dict()
    d.pop("seconds")
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in d.items()}


def solve_all(settings: SolveSettings, camera, jobs: list[WindowJob], workers: int,
              address: str | None) -> tuple[float, list]:
    """Seconds to solve ``jobs`` in a started pool (local, or Dask at ``address``)."""
    config = PoolConfig(global_workers=0, pool_size=workers if address is None else 1, numba_threads=1,
                        max_in_flight=PER_WORKER * workers, drop_policy="block",
                        warm_start=False)
    pool = make_pool(settings, config, scheduler_address=address, camera=camera,
                     in_flight_per_thread=None if address is None else PER_WORKER)
    try:
        pool.start()
        t0 = time.perf_counter()
        out = []
        for j in jobs:
            out += pool.submit(j)
        out += pool.drain(math.inf)
        dt = time.perf_counter() - t0
    finally:
        pool.close()
    assert [r.index for r in out] == [j.index for j in jobs]
    return dt, out


def estimate_wall(args: argparse.Namespace, workers: int, address: str | None,
                  tmp: Path) -> tuple[float, list]:
    out = tmp / f"est_{workers}_{'dask' if address else 'local'}_{time.monotonic_ns()}.mcap"
    argv = ["estimate", BAG, "--events-topic", TOPIC, "--method", args.method, "--max-events",
            args.max_events, "--start", "zero", "--out", out, "--quiet", "--json",
            "--max-iterations", args.max_iterations]
    if args.method.startswith("bnb"):
        argv += ["--rmax", 10.0]
    argv += ["--scheduler", address] if address else ["--workers", workers]
    t0 = time.perf_counter()
    rc, stdout, err = run_captured(argv)
    dt = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"estimate failed: {err}")
    return dt, read_results_mcap(out)


def main() -> None:
    ap = parser(__doc__, "dask")
    ap.add_argument("--method", default="gd")
    ap.add_argument("--max-events", type=int, default=2000)
    ap.add_argument("--max-iterations", type=int, default=1_000_000,
                    help="BnB box budget per window (for --method bnb; default 1000000)")
    ap.add_argument("--passes", type=int, default=8, help="times over the bag's windows (pool)")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    import distributed

    workers_list = [w for w in (1, 2) if w <= available_cores()]
    inp = load_input(argparse.Namespace(input=str(BAG), events_topic=TOPIC))
    windows, _ = cut_windows(inp.events, 0.01, frame_id=inp.frame_id,
                             max_events=args.max_events, seed=0)
    base = [WindowJob.from_window(w) for w in windows]
    jobs = [replace(j, index=k * len(base) + j.index) for k in range(args.passes) for j in base]
    settings = SolveSettings(tol=1e-3, rel_tol=0.0, method=args.method,
                             r_max=None if args.method in ("gd", "rw") else 10.0,
                             time_limit_s=math.inf, max_iterations=args.max_iterations)
    m0 = machine()
    rows: list[dict] = []
    reference: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for workers in workers_list:
            with distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                          processes=True, host="127.0.0.1",
                                          dashboard_address=None) as cluster:
                address = cluster.scheduler_address
                for rep in range(args.repeats):
                    for backend, addr in (("local", None), ("dask", address)):
                        for kind in ("pool", "estimate"):
                            if kind == "pool":
                                dt, out = solve_all(settings, inp.camera, jobs, workers, addr)
                            else:
                                dt, out = estimate_wall(args, workers, addr, tmp)
                            recs = [record(r) for r in out]
                            same = reference.setdefault(kind, recs) == recs
                            rows.append({"backend": backend, "workers": workers, "kind": kind,
                                         "repeat": rep, "windows": len(out), "seconds": dt,
                                         "windows_per_s": len(out) / dt,
                                         "mean_solve_s": sum(r.seconds for r in out) / len(out),
                                         "same_records": same})
                            print(f"{backend:5s} {workers} worker(s) {kind:8s}: {len(out)} "
                                  f"windows in {dt:6.2f} s = {len(out) / dt:6.2f} windows/s "
                                  f"(mean solve {rows[-1]['mean_solve_s']:.3f} s; same "
                                  f"records: {same})", flush=True)
    meta = {"machine": f"{m0['arch']}, {m0['cores']} cores available, python "
                       f"{m0['python']}, distributed {distributed.__version__}",
            "date": m0["date"], "bag": str(BAG.relative_to(REPO)),
            "windows": len(base), "passes": args.passes, "method": args.method,
            "max_iterations": args.max_iterations, "max_events": args.max_events,
            "load_average_before": m0["load"], "load_average_after": machine()["load"]}
    lines = ["# Dask backend benchmark", "",
             f"Machine: {meta['machine']}; {meta['date']}. `{meta['bag']}`: {len(base)} windows "
             f"of 10 ms, --method {args.method} --max-events {args.max_events} --start zero"
             + (f" --rmax 10 --max-iterations {args.max_iterations}" if settings.is_bnb else "")
             + " "
             f"(`pool`: {args.passes} passes over them). "
             f"Load average (1, 5, 15 min) before {meta['load_average_before']}, after "
             f"{meta['load_average_after']} (a shared 2-core machine: other work ran too).", "",
             "`pool`: solving only, the pool started and warm; `estimate`: the whole "
             "`cm-bnb estimate` command (bag read, pool start and warm-up, results written). "
             "Dask: a LocalCluster of N single-thread worker processes on 127.0.0.1.", "",
             "Windows/s, best of the repeats:", "",
             "| workers | local pool | Dask pool | local estimate | Dask estimate |",
             "|---|---|---|---|---|"]
    for w in workers_list:
        best = {(b, k): max(r["windows_per_s"] for r in rows
                            if (r["backend"], r["workers"], r["kind"]) == (b, w, k))
                for b in ("local", "dask") for k in ("pool", "estimate")}
        lines.append(f"| {w} | {best['local', 'pool']:.2f} | {best['dask', 'pool']:.2f} | "
                     f"{best['local', 'estimate']:.2f} | {best['dask', 'estimate']:.2f} |")
    one = [(r["backend"], r["windows_per_s"]) for r in rows
           if r["workers"] == 1 and r["kind"] == "pool"]
    fast = {b: max(v for k, v in one if k == b) for b in ("local", "dask")}
    lines += ["", f"With one worker the Dask pool costs {1e3 / fast['dask'] - 1e3 / fast['local']:.1f} "
              "ms per window more than the local pool here (client -> scheduler -> worker and "
              "back, on loopback); `estimate` wall times include the local pool's process start "
              "and warm-up, which the running Dask workers have already done (with one local "
              "worker `estimate` solves in its own process)."]
    lines += ["", "Every run:", "",
              "| backend | workers | measured | windows | s | windows/s | mean solve s | "
              "records as the first run of its kind |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['backend']} | {r['workers']} | {r['kind']} | {r['windows']} | "
                     f"{r['seconds']:.2f} | {r['windows_per_s']:.2f} | {r['mean_solve_s']:.3f} | "
                     f"{'same' if r['same_records'] else 'DIFFERENT'} |")
    write_report(args.out, "\n".join(lines), {"meta": meta, "rows": rows})
    print(f"wrote {args.out}.md and {args.out}.json")


if __name__ == "__main__":
    main()
