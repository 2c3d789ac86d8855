"""Neighbourhood-certificate study (issue 10): how large a region around the estimate can
the shipped bounds certify within a time limit?

The global certificate (the ball ``|omega| <= 15`` rad/s) does not close on these windows
(``bench/results/bounds.md``). This measures the local one that the same bounds give: for
each window, the local optimum ``w*`` of the smooth contrast (CMGD, C1 cut Gaussian,
sigma 1 px, ``LocalConfig(xtol=1e-6)`` from the window's start point), then a best-first
branch-and-bound over the cube ``w* + [-rho, rho]^3`` with CMBnB1's default bounds (the
mass-coupled per-event bound, and the second-order bound on small boxes, exactly as
:func:`cm_bnb_ros.core.search.bnb.solve_bnb` applies them: ``ContinuousEngine.upper`` of
:mod:`cm_bnb_ros.core.search.engine`),
boxes valued at their centres, stopped at a relative gap of 1 % or the time limit. A box
is pruned when its bound is within 1 % of the incumbent, so "certified" means: no point of
the cube has a contrast more than 1 % above the incumbent. It is a statement about the
cube only, not the ball: a study of what a re-scoped target would cost, not a product
path (the solver's ball is always centred at 0).

Run:  .venv/bin/python bench/bench_neighbourhood.py [--time-limit 60] [--radii 0.1,0.25,0.5,1]
Writes ``bench/results/neighbourhood.md`` and ``bench/results/neighbourhood.json``.
"""

from __future__ import annotations

import heapq
import json
import math
import sys
import time

import numpy as np

from _harness import heading, parser, use_this_tree, write_results

use_this_tree()

from bench_bounds import windows  # noqa: E402
from cm_bnb_ros.core.search.bnb import _OFFSETS, BnBConfig  # noqa: E402
from cm_bnb_ros.core.search.engine import ContinuousEngine, Deadline  # noqa: E402
from cm_bnb_ros.core.model.images import continuous_contrast  # noqa: E402
from cm_bnb_ros.core.local import LocalConfig, solve_local  # noqa: E402


def certify_cube(problem, centre: np.ndarray, rho: float, limit: float,
                 rel: float = 0.01) -> dict:
    """Best-first BnB over ``centre + [-rho, rho]^3`` (rad/s) to a relative gap ``rel``."""
    engine = ContinuousEngine(problem, BnBConfig(r_max=15.0, tol=0.0, rel_tol=rel,
                                                 objective="continuous", taylor_radius=2.0,
                                                 pair_radius=0.0, pair_tile=16,
                                                 local_incumbent=True, multistart=True))
    best = continuous_contrast(problem, centre)
    t0 = time.perf_counter()
    deadline = Deadline(time.perf_counter, t0, limit)
    heap = [(-engine.upper(None, centre, rho, best * (1 + rel), deadline), 0, rho, centre.copy())]
    count = iterations = 0
    pruned = -math.inf
    while heap and -heap[0][0] - best > rel * best and time.perf_counter() - t0 <= limit:
        neg, _, h, c = heapq.heappop(heap)
        iterations += 1
        best = max(best, continuous_contrast(problem, c))
        for k in range(8):
            cc = c + _OFFSETS[k] * (h / 2)
            ub = min(engine.upper(None, cc, h / 2, best * (1 + rel), deadline), -neg)
            if ub - best <= rel * best:
                pruned = max(pruned, ub)
            else:
                count += 1
                heapq.heappush(heap, (-ub, count, h / 2, cc))
    top = max(-heap[0][0] if heap else -math.inf, pruned, best)
    return dict(seconds=time.perf_counter() - t0, boxes=iterations, rel_gap=top / best - 1.0,
                certified=bool(top - best <= rel * best), contrast=float(best),
                smallest_half=min((e[2] for e in heap), default=None))


def main() -> int:
    ap = parser(__doc__, "neighbourhood")
    ap.add_argument("--windows", default="stppp_dynamic_rotation,synthetic")
    ap.add_argument("--radii", default="0.1,0.25,0.5,1.0", help="cube half-widths, rad/s")
    ap.add_argument("--time-limit", type=float, default=60.0, help="per cube, s")
    ap.add_argument("--t-ref", choices=("start", "middle"), default="middle")
    args = ap.parse_args()
    rows = []
    for name, p in windows(set(args.windows.split(",")), args.t_ref):
        w = np.asarray(solve_local(p, LocalConfig(method="gd", r_max=None, max_iterations=60,
                                                  time_limit=math.inf, xtol=1e-6)).omega,
                       np.float64)
        certify_cube(p, w, 0.01, 5.0)  # compile the engine's kernels outside the timing
        for rho in (float(r) for r in args.radii.split(",")):
            row = dict(window=name, n=p.n_events, t_ref=args.t_ref, omega=w.tolist(), rho=rho,
                       **certify_cube(p, w, rho, args.time_limit))
            rows.append(row)
            print(json.dumps(row), flush=True)
    lines = ["| window (events) | rho (rad/s) | certified at 1 % | s | boxes expanded "
             "| final rel gap | smallest half-width left (rad/s) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        left = "-" if r["smallest_half"] is None else f"{r['smallest_half']:.3g}"
        lines.append(f"| {r['window']} ({r['n']}) | {r['rho']:g} | {'yes' if r['certified'] else 'no'} "
                     f"| {r['seconds']:.1f} | {r['boxes']} | {100 * r['rel_gap']:.2f} % | {left} |")
    head = heading("Neighbourhood certificates (issue 10): `bench/bench_neighbourhood.py`",
                   f"t_ref {args.t_ref}, time limit {args.time_limit:g} s per cube. The cube "
                   "`w* + [-rho, rho]^3` around the local optimum, certified to a 1 % relative "
                   "gap by CMBnB1's default bounds (the script's docstring): a local "
                   "certificate, not the global one of the ball.")
    write_results(args.out, head, lines, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
