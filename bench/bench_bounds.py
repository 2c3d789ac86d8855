"""Bound benchmark (issue 10): CMBnB1's plain per-event bound vs the coupled ones.

Same windows, same run, one core: every real window in ``../shared/data/real`` (all its
events, DAVIS240C intrinsics as in bench_solver.py) and the solver benchmark's 50k-event
synthetic window; r_max 15 rad/s, ``--tol 0 --rel-tol 0.01`` (the certification target),
the same time limit for each bound: ``plain`` (the paper's per-event bound, eqs. 23,
39-40), ``mass`` (the mass-coupled per-event bound of ``core/bounds/continuous.py``) and
``mass+taylor`` (also the second-order bound of ``core/bounds/taylor.py`` on small boxes,
the default), and ``mass+taylor+pairs`` (also the pair-coupled sum of squares of
``core/bounds/pairs.py`` on boxes of typical displacement <= 1.5 sigma). For each: boxes
expanded, bound evaluations, seconds, the root bound, the final upper bound and relative gap,
and whether it certified.

Run:  .venv/bin/python bench/bench_bounds.py [--time-limit 20] [--windows all] [--t-ref start]
Writes ``bench/results/bounds.md`` and ``bench/results/bounds.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cm_bnb_ros.core.search.bnb import BnBConfig, solve_bnb  # noqa: E402
from cm_bnb_ros.core.model.camera import DAVIS240C  # noqa: E402
from cm_bnb_ros.core.model.problem import Problem  # noqa: E402
from cm_bnb_ros.core.model.synthetic import synthetic_events  # noqa: E402


#: What BnBConfig's (now required) front-end settings defaulted to; the runs below give the
#: ones they set.
BNB_SETTINGS = dict(tol=1e-3, rel_tol=0.0, objective="discrete", taylor_radius=2.0, pair_radius=0.0,
                    pair_tile=16, local_incumbent=True, multistart=True)


def bnb_config(**kw) -> BnBConfig:
    return BnBConfig(**{**BNB_SETTINGS, **kw})


SHARED = REPO.parent / "shared" / "data" / "real"
REAL = ("stppp_dynamic_rotation", "stppp_shapes_rotation", "eventemin_poster_6dof",
        "eventemin_poster_translation")


#: bound variants: label -> BnBConfig fields
VARIANTS = {"plain": dict(mass_bound=False, taylor_radius=0.0),
            "mass": dict(mass_bound=True, taylor_radius=0.0),
            "mass+taylor": dict(mass_bound=True),
            "mass+taylor+pairs": dict(mass_bound=True, pair_radius=1.5)}


def windows(names: set[str] | None, t_ref: str):
    """Yield the benchmark windows as ``(name, Problem)`` (real ones where the data exist)."""
    for name in REAL:
        f = SHARED / name / "events.txt"
        if (names and name not in names) or not f.exists():
            continue
        d = np.loadtxt(f)
        yield name, Problem.from_events(d[:, 0], d[:, 1].astype(np.int64), d[:, 2].astype(np.int64),
                                        DAVIS240C, t_ref=t_ref)
    if not names or "synthetic" in names:
        t, x, y, _ = synthetic_events(DAVIS240C, [1.0, -2.0, 1.5], 50_000, 0.01, n_segments=40,
                                      noise_fraction=0.05, seed=50_000)
        yield "synthetic", Problem.from_events(t, x, y, DAVIS240C, t_ref=t_ref)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-limit", type=float, default=20.0, help="per run, s")
    ap.add_argument("--rmax", type=float, default=15.0, help="search radius, rad/s")
    ap.add_argument("--rel-tol", type=float, default=0.01)
    ap.add_argument("--windows", default="all", help="comma-separated names, or all")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated bound variants")
    ap.add_argument("--t-ref", choices=("start", "middle"), default="start")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "bounds"))
    args = ap.parse_args()
    names = None if args.windows == "all" else set(args.windows.split(","))
    t, x, y, _ = synthetic_events(DAVIS240C, [1, 0, 0], 500, 0.01, seed=1)  # warm-up
    variants = args.variants.split(",")
    for v in variants:
        solve_bnb(Problem.from_events(t, x, y, DAVIS240C),
                  bnb_config(r_max=2.0, tol=0, rel_tol=0.05, objective="continuous",
                             max_iterations=5, **VARIANTS[v]))
    rows = []
    for name, p in windows(names, args.t_ref):
        for v in variants:
            cfg = bnb_config(r_max=args.rmax, tol=0.0, rel_tol=args.rel_tol, objective="continuous",
                             time_limit=args.time_limit, **VARIANTS[v])
            r = solve_bnb(p, cfg)
            row = dict(window=name, n=p.n_events, bound=v,
                       status=str(r.status), seconds=round(r.seconds, 2), boxes=r.iterations,
                       bound_evaluations=r.bound_evaluations,
                       heuristic_s=round(r.extra["heuristic_seconds"], 2),
                       root_upper=float(r.extra["root_upper_bound"]), contrast=float(r.contrast),
                       upper_bound=float(r.upper_bound), rel_gap=float(r.extra["rel_gap"]),
                       queue=int(r.extra["queue_size"]), pair_bounds=int(r.extra["pair_bounds"]),
                       pairs_abandoned=int(r.extra["pair_bounds_abandoned"]),
                       omega=[round(float(v), 4) for v in r.omega])
            rows.append(row)
            print(json.dumps(row), flush=True)
    head = ("| window | N | bound | status | s | boxes expanded | bound evals | root UB / C | "
            "final UB | C (H_c) | rel gap | pair bounds (given up) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        lines.append(f"| {r['window']} | {r['n']} | {r['bound']} | {r['status']} | {r['seconds']} "
                     f"| {r['boxes']} | {r['bound_evaluations']} "
                     f"| {r['root_upper'] / r['contrast']:.4g} | {r['upper_bound']:.5g} "
                     f"| {r['contrast']:.5g} | {100 * r['rel_gap']:.4g} % | {r['pair_bounds']} "
                     f"({r['pairs_abandoned']}) |")
    meta = (f"Machine: {platform.processor() or platform.machine()}, 1 core (numba serial), python "
            f"{platform.python_version()}; {time.strftime('%Y-%m-%d %H:%M')}; CMBnB1 (C1 cut Gaussian, "
            f"sigma 1 px), r_max {args.rmax} rad/s, tol 0, rel_tol {args.rel_tol}, time limit "
            f"{args.time_limit} s per run (heuristics <= 25 % of it), t_ref {args.t_ref}.")
    table = "\n".join(lines)
    print(meta)
    print(table)
    Path(args.out + ".md").write_text("# Bound benchmark: CMBnB1's plain vs coupled bounds\n\n"
                                      + meta + "\n\n" + table + "\n")
    Path(args.out + ".json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
