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

from _harness import add_row, machine_line, parser, use_this_tree, write_table
from _windows import bnb_config, warm_up_problem
from _windows import bound_windows as windows  # also bench_concavity's and bench_neighbourhood's

use_this_tree()

from cm_bnb_ros.core.search.bnb import solve_bnb  # noqa: E402


#: bound variants: label -> BnBConfig fields
VARIANTS = {"plain": dict(mass_bound=False, taylor_radius=0.0),
            "mass": dict(mass_bound=True, taylor_radius=0.0),
            "mass+taylor": dict(mass_bound=True),
            "mass+taylor+pairs": dict(mass_bound=True, pair_radius=1.5)}


def main() -> int:
    ap = parser(__doc__, "bounds")
    ap.add_argument("--time-limit", type=float, default=20.0, help="per run, s")
    ap.add_argument("--rmax", type=float, default=15.0, help="search radius, rad/s")
    ap.add_argument("--rel-tol", type=float, default=0.01)
    ap.add_argument("--windows", default="all", help="comma-separated names, or all")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated bound variants")
    ap.add_argument("--t-ref", choices=("start", "middle"), default="start")
    args = ap.parse_args()
    names = None if args.windows == "all" else set(args.windows.split(","))
    wp = warm_up_problem()
    variants = args.variants.split(",")
    for v in variants:
        solve_bnb(wp, bnb_config(r_max=2.0, tol=0, rel_tol=0.05, objective="continuous",
                                 max_iterations=5, **VARIANTS[v]))
    rows = []
    for name, p in windows(names, args.t_ref):
        for v in variants:
            cfg = bnb_config(r_max=args.rmax, tol=0.0, rel_tol=args.rel_tol, objective="continuous",
                             time_limit=args.time_limit, **VARIANTS[v])
            r = solve_bnb(p, cfg)
            add_row(rows, dict(window=name, n=p.n_events, bound=v,
                               status=str(r.status), seconds=round(r.seconds, 2), boxes=r.iterations,
                               bound_evaluations=r.bound_evaluations,
                               heuristic_s=round(r.extra["heuristic_seconds"], 2),
                               root_upper=float(r.extra["root_upper_bound"]), contrast=float(r.contrast),
                               upper_bound=float(r.upper_bound), rel_gap=float(r.extra["rel_gap"]),
                               queue=int(r.extra["queue_size"]), pair_bounds=int(r.extra["pair_bounds"]),
                               pairs_abandoned=int(r.extra["pair_bounds_abandoned"]),
                               omega=[round(float(v), 4) for v in r.omega]))
    lines = ["| window | N | bound | status | s | boxes expanded | bound evals | root UB / C | "
             "final UB | C (H_c) | rel gap | pair bounds (given up) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['window']} | {r['n']} | {r['bound']} | {r['status']} | {r['seconds']} "
                     f"| {r['boxes']} | {r['bound_evaluations']} "
                     f"| {r['root_upper'] / r['contrast']:.4g} | {r['upper_bound']:.5g} "
                     f"| {r['contrast']:.5g} | {100 * r['rel_gap']:.4g} % | {r['pair_bounds']} "
                     f"({r['pairs_abandoned']}) |")
    meta = machine_line(cores="1 core (numba serial)", then=(
        f"CMBnB1 (C1 cut Gaussian, sigma 1 px), r_max {args.rmax} rad/s, tol 0, rel_tol {args.rel_tol}, "
        f"time limit {args.time_limit} s per run (heuristics <= 25 % of it), t_ref {args.t_ref}."))
    write_table(args.out, "Bound benchmark: CMBnB1's plain vs coupled bounds", meta, lines, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
