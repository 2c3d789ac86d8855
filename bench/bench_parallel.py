"""One window's search on many workers: bounds/s with 1 and 2 workers, the overhead, 16-256 projected.

The window: the real 30k-event ``stppp_dynamic_rotation`` (``../shared/data/real``;
``--window`` picks another), ``t_ref`` middle, r_max 15 rad/s, CMBnB1 as ``cm-bnb solve``
runs it (tol 0, rel_tol 0.01, second-order bound radius 2, no pair bound), the local
ascent as the first incumbent (no multistart). Each run expands ``--boxes`` boxes
(``max_iterations``) and stops; its search time is the solve's seconds less the primal
heuristic's (``heuristic_seconds``), and bounds/s = bound evaluations / search time.

Runs (each engine started and warm before its solve; the farms' start is not timed):

* ``serial``: ``solve_bnb`` with the in-process CPU engine (one box per step);
* ``local 1`` and ``local 2``: a :class:`~cm_bnb_ros.pipeline.farm.LocalFarm` of 1 and 2
  spawn workers, both expanding ``--batch`` boxes per step (default 2), so both run the
  very same search (same boxes, same bounds): the parallel efficiency is
  ``(bounds/s with 2) / (2 x bounds/s with 1)``;
* ``dask 2`` (``--dask``): a :class:`~cm_bnb_ros.pipeline.farm.DaskFarm` on a
  ``LocalCluster`` of 2 single-thread workers on 127.0.0.1, the same batch.

Per step the driver sends two requests (the popped boxes' centres to value, then their
children to bound); the farm's ``extra["farm"]`` gives its wall time in the requests,
the workers' engine time and the per-request overhead (wall less the slowest worker:
pickling, pipes, the scheduler) and imbalance (slowest less mean worker).

Projection (how): one box, i.e. 8 children, per worker per step, so a step's time is
``T(W) = c * W + 2 * o(W) + 2 * i + w`` with ``w`` the engine time per worker per step
(measured, 2 workers), ``c`` the coordinator's own time per expanded box (search time
less the time inside requests, per box, 2 workers), ``i`` the imbalance per request and
``o(W)`` the overhead per request: fitted to the 1- and 2-worker runs, ``o1 + (o2 - o1)
(W - 1)``, or pessimistic, ``o2 * W / 2`` (all of it serial at the coordinator; also the
Dask column, the usual shape of a scheduler's per-task cost). Efficiency ``E(W) = w /
T(W)``; a search of ``S`` serial core-seconds of bounds takes ``S / (W * E(W))``. Wider
steps expand no extra boxes once the incumbent is final (see the search check).

Search overhead (``--no-search-check`` skips it): a simulated 1000-event window certified
in this process with 1 and with 256 boxes per step, boxes and bounds compared (the report
gives the argument why they agree once the incumbent is final).

Each kind of run is repeated ``--repeats`` times (default 2), interleaved, and the fastest
kept (the least disturbed by other load; the load average is recorded with each row).

Run:  .venv/bin/python bench/bench_parallel.py [--boxes 60] [--batch 2] [--repeats 2] [--dask]
      [--no-search-check] [--quick]
Writes ``bench/results/parallel.md`` and ``bench/results/parallel.json``.
"""

from __future__ import annotations

import os

from _harness import machine, machine_line, parser, use_this_tree, write_report

REPO = use_this_tree()
os.environ.setdefault("CM_BNB_NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

from _windows import REAL, bnb_config, real_events, real_problem, synthetic_window  # noqa: E402

#: Serial core-seconds of bounds projected for a 1 % certificate of a 30k real window
#: (issue 25's extrapolation of the measured gap-vs-time curve, t^-0.66): low and high.
CERTIFY_CORE_S = (1e4, 3e5)
WORKERS = (16, 32, 64, 128, 256)
#: Boxes per step of the search-overhead check.
SEARCH_BATCHES = (1, 256)


class _Wide:
    """A CPU engine that has the driver expand ``batch`` boxes per step (in this process)."""

    def __init__(self, engine, batch: int) -> None:
        self._engine = engine
        self.batch = batch

    def __getattr__(self, name: str):
        return getattr(self._engine, name)


def search_check(solve_bnb) -> list[dict]:
    """Boxes and bounds a certificate of a simulated 1000-event window (DAVIS240C, t_ref
    middle, r_max 4) takes with :data:`SEARCH_BATCHES` boxes per step."""
    from cm_bnb_ros.core.search.engine import cpu_engine

    problem = synthetic_window(1000, 1, t_ref="middle")
    cfg = bnb_config(r_max=4.0, objective="continuous", tol=0.0, rel_tol=0.01, taylor_radius=2.0,
                     pair_radius=0.0, local_incumbent=True, multistart=False)
    out = []
    for b in SEARCH_BATCHES:
        res = solve_bnb(problem, cfg, engine=lambda p, c, b=b: _Wide(cpu_engine(p, c), b))
        out.append({"batch": b, "status": str(res.status), "boxes": res.iterations,
                    "bounds": res.bound_evaluations, "contrast": res.contrast,
                    "upper_bound": res.upper_bound, "seconds": res.seconds})
        print(out[-1], flush=True)
    return out


def settings(boxes: int):
    """The BnBConfig of every run (``cm-bnb solve``'s CMBnB1 at r_max 15, ``boxes`` boxes)."""
    return bnb_config(r_max=15.0, objective="continuous", tol=0.0, rel_tol=0.01,
                      taylor_radius=2.0, pair_radius=0.0, local_incumbent=True,
                      multistart=False, max_iterations=boxes)


def row_of(name: str, workers: int, res, load_before) -> dict:
    """One run's figures."""
    search_s = res.seconds - res.extra["heuristic_seconds"]
    row = {"run": name, "workers": workers, "boxes": res.iterations,
           "bounds": res.bound_evaluations, "search_s": search_s,
           "bounds_per_s": res.bound_evaluations / search_s, "status": str(res.status),
           "upper_bound": res.upper_bound, "contrast": res.contrast,
           "heuristic_s": res.extra["heuristic_seconds"], "load_before": load_before,
           "load_after": [round(v, 2) for v in os.getloadavg()]}
    farm = res.extra.get("farm")
    if farm is not None:
        steps = max(farm["upper_calls"] - 1, 1)  # the root's bound is one request too
        row.update(batch=farm["batch"], requests=farm["calls"], steps=steps,
                   overhead_ms=farm["overhead_ms"], imbalance_ms=farm["imbalance_ms"],
                   in_requests_s=farm["seconds_in_calls"], worker_s=farm["worker_seconds"],
                   worker_cpu_s=farm["worker_cpu_seconds"],
                   coordinator_ms_per_box=1e3 * max(search_s - farm["seconds_in_calls"], 0.0)
                   / max(res.iterations, 1),
                   work_ms_per_worker_step=1e3 * farm["worker_seconds"] / (steps * farm["workers"]),
                   bounds_per_worker=farm["bounds_per_worker"])
    print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    return row


def project(one: dict, two: dict, dask: dict | None) -> list[dict]:
    """The 16-256 worker projection from the 1- and 2-worker runs (see the module docstring)."""
    w = two["work_ms_per_worker_step"]
    c = two["coordinator_ms_per_box"]
    i = two["imbalance_ms"]
    per = two["bounds"] / (two["steps"] * 2)  # bounds per worker and step
    o1, o2 = one["overhead_ms"], two["overhead_ms"]
    out = []
    for n in WORKERS:
        overheads = {"fit": o1 + max(o2 - o1, 0.0) * (n - 1), "serial": o2 * n / 2}
        if dask is not None:
            overheads["dask"] = dask["overhead_ms"] * n / 2
        row: dict = {"workers": n}
        for key, o in overheads.items():
            step = c * n + 2 * o + 2 * i + w
            row[key] = {"overhead_ms": o, "step_ms": step, "efficiency": w / step,
                        "bounds_per_s": 1e3 * n * per / step}
        row["certify_h"] = [s / (n * row["fit"]["efficiency"]) / 3600 for s in CERTIFY_CORE_S]
        out.append(row)
    return out


def farm_share(r: dict) -> float:
    """What the farm adds to a step, as a share of the step: two requests' overhead and
    imbalance, and the coordinator's time for the step's boxes."""
    add = 2 * (r["overhead_ms"] + r["imbalance_ms"]) + r["coordinator_ms_per_box"] * r["batch"]
    return add / r["step_ms"]


def free_core_estimate(one: dict, two: dict) -> float:
    """The 1 -> 2 worker efficiency on free cores, estimated from figures that depend little
    on other load: the workers' CPU seconds for the same bounds (1 worker / 2 workers) times
    the ratio of the steps' shares not spent on the farm's own costs."""
    return one["worker_cpu_s"] / two["worker_cpu_s"] * (1 - farm_share(two)) / (1 - farm_share(one))


def load_now() -> list[float]:
    """The load average now (1, 5, 15 min)."""
    return [round(v, 2) for v in os.getloadavg()]


def main() -> None:
    ap = parser(__doc__, "parallel", quick="20 boxes per run, no Dask run")
    ap.add_argument("--window", default="stppp_dynamic_rotation", choices=REAL)
    ap.add_argument("--boxes", type=int, default=60, help="boxes each run expands")
    ap.add_argument("--batch", type=int, default=2, help="boxes per step of the farm runs")
    ap.add_argument("--dask", action="store_true", help="also a Dask LocalCluster of 2 workers")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each kind (the fastest is kept)")
    ap.add_argument("--no-search-check", action="store_true",
                    help="skip the search-overhead check (a simulated window certified with 1 "
                         "and 256 boxes per step)")
    args = ap.parse_args()
    boxes = 20 if args.quick else args.boxes
    from cm_bnb_ros._numba import set_num_threads
    from cm_bnb_ros.core.search.bnb import solve_bnb
    from cm_bnb_ros.pipeline.farm import DaskFarm, LocalFarm

    d = real_events(args.window)
    if d is None:
        raise SystemExit(f"no data for {args.window} in ../shared/data/real")
    problem = real_problem(d, t_ref="middle")
    cfg = settings(boxes)
    m0 = machine()
    set_num_threads(1)  # one core per search, like each farm worker (threads=1)
    solve_bnb(problem, settings(2))  # compile / load the kernels here first (not timed)
    best: dict[str, dict] = {}

    def keep(row: dict) -> None:  # the fastest of the repeats (the least disturbed by load)
        if row["run"] not in best or row["search_s"] < best[row["run"]]["search_s"]:
            best[row["run"]] = row

    for _rep in range(args.repeats):  # interleaved, so the load falls on every run alike
        keep(row_of("serial", 1, solve_bnb(problem, cfg), load_now()))
        for n in (1, 2):
            with LocalFarm(n, batch=args.batch) as farm:
                keep(row_of(f"local {n}", n, solve_bnb(problem, cfg, engine=farm.engine),
                            load_now()))
    if args.dask and not args.quick:
        import distributed

        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=None) as cl:
            with DaskFarm(cl.scheduler_address, batch=args.batch) as farm:
                for _rep in range(args.repeats):
                    keep(row_of("dask 2", 2, solve_bnb(problem, cfg, engine=farm.engine),
                                load_now()))
    rows = list(best.values())
    one, two = best["local 1"], best["local 2"]
    assert one["bounds"] == two["bounds"] and one["upper_bound"] == two["upper_bound"], \
        "the 1- and 2-worker runs must be the same search"
    eff = two["bounds_per_s"] / (2 * one["bounds_per_s"])
    for r in rows[1:]:
        r["step_ms"] = 1e3 * r["search_s"] / r["steps"]
        r["farm_share"] = farm_share(r)
    proj = project(one, two, best.get("dask 2"))
    check = [] if args.no_search_check or args.quick else search_check(solve_bnb)
    m1 = machine()
    text = report(args.window, problem.n_events, boxes, args.batch, args.repeats, rows, eff, proj,
                  m0, m1, check)
    write_report(args.out, text, {"machine": m0, "machine_after": m1, "window": args.window,
                                  "events": problem.n_events, "boxes": boxes,
                                  "batch": args.batch, "repeats": args.repeats, "rows": rows,
                                  "efficiency_1_to_2": eff, "projection": proj,
                                  "certify_core_s": CERTIFY_CORE_S, "search_check": check,
                                  "free_core_estimate": free_core_estimate(one, two)})
    print(text)


def report(window, n_events, boxes, batch, repeats, rows, eff, proj, m0, m1, check) -> str:
    """The markdown report."""
    one = next(r for r in rows if r["run"] == "local 1")
    two = next(r for r in rows if r["run"] == "local 2")
    then = (f"load average (1, 5, 15 min) before {m0['load']}, after {m1['load']} (a shared "
            "machine: other work ran too, so the 2-worker figures are a floor; rerun quiet with "
            "`.venv/bin/python bench/bench_parallel.py --dask`).")
    lines = ["# One window's search on many workers", "", machine_line(m0, then=then), "",
             f"Window `{window}` ({n_events} events), t_ref middle, r_max 15 rad/s, CMBnB1 "
             f"(tol 0, rel_tol 0.01, second-order radius 2), {boxes} boxes per run (the fastest of "
             f"{repeats} interleaved repeats), one numba "
             f"thread per search or worker; the farm runs expand {batch} boxes per step, so "
             "`local 1` and `local 2` are the same search (the same boxes bounded). Search time "
             "excludes the first incumbent's local ascent. Two requests per step (centres, "
             "children); overhead = a request's wall time less its slowest worker's engine "
             "time; imbalance = slowest less mean.", "",
             "| run | workers | boxes | bounds | search s | bounds/s | ms/step | overhead "
             "ms/request | imbalance ms/request | coordinator ms/box | farm's share of a step | "
             "workers' CPU s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        tail = (f"{r['step_ms']:.1f} | {r['overhead_ms']:.2f} | {r['imbalance_ms']:.2f} | "
                f"{r['coordinator_ms_per_box']:.2f} | {100 * farm_share(r):.1f} % | "
                f"{r['worker_cpu_s']:.2f} |" if "batch" in r else "- | - | - | - | - | - |")
        lines.append(f"| {r['run']} | {r['workers']} | {r['boxes']} | {r['bounds']} | "
                     f"{r['search_s']:.2f} | {r['bounds_per_s']:.1f} | " + tail)
    has_dask = "dask" in proj[0]
    busy = m0["load"][0] > m0["cores"] / 2 or m1["load"][0] > m0["cores"] / 2
    lines += ["", f"Parallel efficiency 1 -> 2 local workers: **{100 * eff:.0f} %** (target >= "
              "90 %): bounds/s with 2 / (2 x bounds/s with 1). The farm's share of a step is "
              "what it adds to the workers' engine time: two requests' overhead and imbalance "
              "and the coordinator's time for the step's boxes. The workers' CPU seconds for the "
              f"same bounds, 1 worker / 2 workers: {one['worker_cpu_s'] / two['worker_cpu_s']:.2f} "
              "(1: splitting the work costs no extra computation; this ratio depends little on "
              "other load, the wall-clock efficiency does). An estimate for free cores, that "
              "ratio x (1 - share with 2) / (1 - share with 1): "
              f"{100 * free_core_estimate(one, two):.0f} % (the workers given whole cores; the "
              "shares measured under load are if anything too high)."
              + (f" The machine was busy (load average {m0['load'][0]}-{m1['load'][0]} on "
                 f"{m0['cores']} cores): the 2-worker run shared its cores with other work, so "
                 "its efficiency measures that load more than the farm; rerun on a quiet machine."
                 if busy else ""), "",
              "## Projection to 16-256 workers", "",
              "One box (8 children) per worker per step. Step time `T(W) = c W + 2 o(W) + 2 i + w` "
              "from the 2-worker run: `w` the engine time per worker and step, `c` the "
              "coordinator's time per expanded box, `i` the imbalance per request; the overhead "
              "per request `o(W)` either fitted to the 1- and 2-worker runs (`o1 + (o2 - o1)(W - "
              "1)`: a fixed latency plus a cost per worker) or, pessimistic, all of it serial at "
              "the coordinator (`o2 W / 2`; also the Dask column, from its 2-worker run: a "
              "scheduler's cost per task). Efficiency `E = w / T(W)`. The time of a 1 % "
              f"certificate of a 30k window, {CERTIFY_CORE_S[0]:.0e}-{CERTIFY_CORE_S[1]:.0e} "
              "serial core-seconds of bounds (issue 25's extrapolation of the measured gap "
              "curve, not measured here), is that over `W E` (fitted), with no extra boxes for "
              "the wider steps (next section).", "",
              "| workers | step ms (fit) | efficiency (fit) | efficiency (serial overhead) | "
              + ("efficiency (Dask) | " if has_dask else "") + "bounds/s (fit) | 1 % certificate, h |",
              "|---|---|---|---|" + ("---|" if has_dask else "") + "---|---|"]
    for p in proj:
        lo, hi = p["certify_h"]
        lines.append(f"| {p['workers']} | {p['fit']['step_ms']:.1f} | "
                     f"{100 * p['fit']['efficiency']:.0f} % | {100 * p['serial']['efficiency']:.0f} % | "
                     + (f"{100 * p['dask']['efficiency']:.0f} % | " if has_dask else "")
                     + f"{p['fit']['bounds_per_s']:.0f} | {lo:.2f}-{hi:.1f} |")
    lines += ["", "## Search overhead of wider steps", "",
              "A step of `W` boxes may expand boxes that one-at-a-time best-first would have "
              "pruned, but only while the incumbent still improves: once it is final (here the "
              "local ascent finds the optimum before the search starts, as on the real windows "
              "of issue 25), a box is expanded exactly when its bound (capped by its parent's) "
              "exceeds the final incumbent plus the tolerance, and its parent was expanded -- "
              "the same set of boxes in any order or step width (the driver only pops boxes "
              "whose bound beats the incumbent)."]
    if check:
        lines += ["", "A simulated 1000-event window (DAVIS240C, t_ref middle, r_max 4 rad/s, "
                  "rel_tol 0.01) certified in this process with the CPU engine:", "",
                  "| boxes per step | status | boxes | bounds | upper bound | s |",
                  "|---|---|---|---|---|---|"]
        for c in check:
            lines.append(f"| {c['batch']} | {c['status']} | {c['boxes']} | {c['bounds']} | "
                         f"{c['upper_bound']:.6g} | {c['seconds']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
