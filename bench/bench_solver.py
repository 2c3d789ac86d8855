"""Solver benchmark: CMBnB2, CMBnB1 and the local baselines on 240x180 windows.

Windows: the real Event Camera Dataset windows in ``../shared/data/real`` (uniformly
subsampled to each size that they hold) and synthetic DAVIS240C windows of 5k-50k events.
Every BnB run has a time limit, so the table reports its status and the gap it reached.

Run:  .venv/bin/python bench/bench_solver.py [--bnb-time 20] [--cont-time 10]
      [--sizes 5000,10000,25000,50000]
Writes ``bench/results/solver.md`` and ``bench/results/solver.json``.
"""

from __future__ import annotations

import numpy as np

from _harness import add_row, machine_line, parser, use_this_tree, write_table
from _windows import (DEG, REAL, REAL_R_MAX, bnb_config, local_config, real_events, real_problem,
                      synthetic_window, warm_up_problem)

use_this_tree()

from cm_bnb_ros.core.search.bnb import solve_bnb  # noqa: E402
from cm_bnb_ros.core.model.images import discrete_contrast  # noqa: E402
from cm_bnb_ros.core.local import solve_local  # noqa: E402

#: the real sequences of this benchmark (not poster_translation)
SEQUENCES = REAL[:3]
#: r_max per window: the paper's (Sec. 4.3.1, see _windows.REAL_R_MAX); synthetic 500 deg/s.
R_MAX = {**{name: REAL_R_MAX[name] for name in SEQUENCES}, "synthetic": 500 * DEG}
PAPER_BNB_S = 300.0  # ~300 s for 50k events (CMBnB, Sec. 3.4 / 4.3.1)
PAPER_LOCAL_S = 30.0  # ~30 s for the local solver (fmincon CG)


def windows(sizes: list[int], t_ref: str = "start"):
    """``(name, N, Problem)`` of every benchmark window (real ones where the data exist)."""
    for name in SEQUENCES:
        d = real_events(name)
        if d is None:
            continue
        for n in sizes:
            if n <= len(d):
                yield name, n, real_problem(d, max_events=n, t_ref=t_ref)
    for n in sizes:
        yield "synthetic", n, synthetic_window(n, n, t_ref=t_ref)


def main() -> int:
    ap = parser(__doc__, "solver")
    ap.add_argument("--bnb-time", type=float, default=20.0,
                    help="time limit of each CMBnB2 run, s")
    ap.add_argument("--cont-time", type=float, default=10.0,
                    help="time limit of each CMBnB1 run, s")
    ap.add_argument("--sizes", default="5000,10000,25000,50000")
    ap.add_argument("--rel-tol", type=float, default=0.01, help="BnB relative tolerance")
    ap.add_argument("--t-ref", choices=("start", "middle"), default="start",
                    help="warp reference time (see Problem.from_events)")
    ap.add_argument("--methods", default="CMBnB2,CMBnB1,CMGD1,CMRW1")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    # warm-up (compilation is not timed)
    wp = warm_up_problem()
    solve_bnb(wp, bnb_config(r_max=2.0, rel_tol=0.05, tol=0, max_iterations=30))
    solve_bnb(wp, bnb_config(r_max=2.0, rel_tol=0.05, tol=0, max_iterations=5,
                             objective="continuous"))
    solve_local(wp, local_config(method="gd"))
    solve_local(wp, local_config(method="rw"))
    rows = []
    wanted = set(args.methods.split(","))
    for name, n, p in windows(sizes, args.t_ref):
        r_max = R_MAX[name]
        runs = [
            ("CMBnB2", lambda: solve_bnb(p, bnb_config(r_max=r_max, tol=0.0, rel_tol=args.rel_tol,
                                                       time_limit=args.bnb_time))),
            ("CMBnB1", lambda: solve_bnb(p, bnb_config(r_max=r_max, tol=0.0, rel_tol=args.rel_tol,
                                                       objective="continuous",
                                                       time_limit=args.cont_time,
                                                       local_incumbent=False))),
            ("CMGD1", lambda: solve_local(p, local_config(method="gd", r_max=r_max))),
            ("CMRW1", lambda: solve_local(p, local_config(method="rw", r_max=r_max))),
        ]
        for label, fn in runs:
            if label not in wanted:
                continue
            r = fn()
            c_disc = discrete_contrast(p, r.omega)
            objective = (r.contrast if r.objective == "discrete"
                         else r.extra.get("objective_value", r.contrast))
            paper_s = PAPER_BNB_S if label.startswith("CMBnB") else PAPER_LOCAL_S
            add_row(rows, dict(
                window=name, n=p.n_events, r_max=round(r_max, 3), method=label,
                status=str(r.status), seconds=round(r.seconds, 3),
                iterations=r.iterations, bound_evaluations=r.bound_evaluations,
                contrast_discrete=round(c_disc, 5), objective=round(objective, 5),
                upper_bound=None if np.isnan(r.upper_bound) else round(r.upper_bound, 5),
                rel_gap=(None if np.isnan(r.gap) else round(r.gap / max(abs(r.contrast), 1e-12), 4)),
                omega=[round(float(v), 3) for v in r.omega],
                paper_ratio=(round(paper_s / max(r.seconds, 1e-9), 1)
                             if r.status in ("optimal", "converged") else None)))
    lines = ["| window | N | r_max rad/s | method | status | s | iters | bound evals | C_d(omega) "
             "| rel gap | omega rad/s | paper s / ours |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['window']} | {r['n']} | {r['r_max']} | {r['method']} | {r['status']} "
                     f"| {r['seconds']} | {r['iterations']} | {r['bound_evaluations']} "
                     f"| {r['contrast_discrete']} | {r['rel_gap']} | {r['omega']} "
                     f"| {r['paper_ratio']} |")
    meta = machine_line(cores="1 core used (numba serial)", then=(
        f"t_ref={args.t_ref}; BnB rel_tol={args.rel_tol}, CMBnB2 time limit {args.bnb_time} s, "
        f"CMBnB1 {args.cont_time} s. 'paper s / ours' compares with ~300 s (CMBnB, 50k events) "
        "or ~30 s (local); a BnB that stopped on its time limit is NOT exact: read its gap."))
    write_table(args.out, "Solver benchmark", meta, lines, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
