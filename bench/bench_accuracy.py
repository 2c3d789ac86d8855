"""Accuracy benchmark (issue 10): error against the exact truth on simulated windows.

Six simulated 10 ms DAVIS240C windows (``core.synthetic``: segment scenes, integer pixels,
10k-60k events, |omega| 1-14 rad/s, exact truth). Compared, same run:

* CMBnB1 (``bnb-continuous``, the C1 cut-Gaussian H_c, r_max 15 rad/s, tol 0, rel_tol 0.01)
  under a time limit: its estimate, status and certified relative gap (an estimate that
  stopped on the limit is *not* certified: read the gap);
* CMGD from zero (CMGD1) and from the truth's neighbourhood (truth + 0.3 rad/s per axis,
  seeded): the local ascent of the same objective;
* H_c at the truth vs at each estimate (is the estimate's contrast above the truth's?).

Second table, where certification is within reach today: six small simulated windows like
the README's demo window (128x96, f = 100 px, 400 events over 20 ms, six edges, 5 % noise,
t_ref middle, r_max 6 rad/s): the *certified* optimum of CMBnB1 (smooth H_c) and of CMBnB2
(discrete, the paper's) at a 1 % gap, each with its status, next to CMGD from zero and from
the truth's neighbourhood.

Run:  .venv/bin/python bench/bench_accuracy.py [--time-limit 10]
Writes ``bench/results/accuracy.md`` and ``bench/results/accuracy.json``.
"""

from __future__ import annotations

import numpy as np

from _harness import add_row, machine_line, parser, use_this_tree, write_report
from _windows import bnb_config, local_config, synthetic_window, warm_up_problem

use_this_tree()

from cm_bnb_ros.core.search.bnb import solve_bnb  # noqa: E402
from cm_bnb_ros.core.model.camera import CameraModel  # noqa: E402
from cm_bnb_ros.core.model.images import continuous_contrast  # noqa: E402
from cm_bnb_ros.core.local import solve_local  # noqa: E402


DEG = 180.0 / np.pi
#: (events, truth rad/s) of the six windows.
CASES = ((10_000, (0.6, -0.8, 0.3)), (20_000, (2.0, 1.0, -1.5)), (30_000, (-3.5, 2.5, 1.0)),
         (40_000, (5.0, -4.0, 3.0)), (50_000, (1.0, -2.0, 1.5)), (60_000, (-8.0, 9.0, -6.0)))
#: truths (rad/s) of the small certified windows (128x96, 400 events, 20 ms)
SMALL = ((2.0, -3.0, 1.5), (0.5, 1.0, -0.8), (-2.5, 0.5, 2.0), (1.0, 2.5, 3.0),
         (-1.5, -2.0, -1.0), (3.0, 1.0, 0.5))
SMALL_CAM = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)


def small_rows(rng: np.random.Generator, time_limit: float) -> list[dict]:
    """The second table's rows: certified CMBnB1 / CMBnB2 and CMGD on the small windows."""
    rows = []
    for k, w in enumerate(SMALL):
        truth = np.asarray(w, np.float64)
        p = synthetic_window(400, 300 + k, truth=truth, t_ref="middle", camera=SMALL_CAM, duration=0.02,
                             n_segments=6)
        near = truth + rng.uniform(-0.3, 0.3, 3)
        bnb = dict(r_max=6.0, tol=0.0, rel_tol=0.01, time_limit=time_limit)
        runs = {
            "CMBnB1 (H_c)": solve_bnb(p, bnb_config(objective="continuous", **bnb)),
            "CMBnB2 (H_d)": solve_bnb(p, bnb_config(objective="discrete", **bnb)),
            "CMGD from 0": solve_local(p, local_config(method="gd", r_max=6.0)),
            "CMGD from truth+-0.3": solve_local(p, local_config(method="gd", r_max=6.0), start=near),
        }
        for label, r in runs.items():
            add_row(rows, dict(window=f"small{k}", n=400, truth=list(w), method=label, status=str(r.status),
                               seconds=round(r.seconds, 2),
                               error_deg_s=round(float(np.linalg.norm(r.omega - truth)) * DEG, 2),
                               rel_gap=float(r.extra.get("rel_gap", float("nan"))),
                               omega=[round(float(v), 4) for v in r.omega]))
    return rows


def main() -> int:
    ap = parser(__doc__, "accuracy")
    ap.add_argument("--time-limit", type=float, default=10.0, help="CMBnB1 per window, s")
    ap.add_argument("--rmax", type=float, default=15.0)
    ap.add_argument("--small-time-limit", type=float, default=120.0,
                    help="CMBnB1/CMBnB2 per small window, s")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    wp = warm_up_problem()
    solve_bnb(wp, bnb_config(r_max=2.0, tol=0, rel_tol=0.05, objective="continuous", max_iterations=5))
    solve_local(wp, local_config(method="gd"))
    rows = []
    for k, (n, w) in enumerate(CASES):
        truth = np.asarray(w, np.float64)
        p = synthetic_window(n, 100 + k, truth=truth)
        c_truth = continuous_contrast(p, truth)
        near = truth + rng.uniform(-0.3, 0.3, 3)
        runs = {
            "CMBnB1": solve_bnb(p, bnb_config(r_max=args.rmax, tol=0.0, rel_tol=0.01,
                                              objective="continuous", time_limit=args.time_limit)),
            "CMGD from 0": solve_local(p, local_config(method="gd", r_max=args.rmax)),
            "CMGD from truth+-0.3": solve_local(p, local_config(method="gd", r_max=args.rmax), start=near),
        }
        for label, r in runs.items():
            err = float(np.linalg.norm(r.omega - truth)) * DEG
            add_row(rows, dict(window=f"sim{k}", n=n, truth=list(w), method=label, status=str(r.status),
                               seconds=round(r.seconds, 2), error_deg_s=round(err, 2),
                               contrast=float(r.contrast), contrast_truth=float(c_truth),
                               rel_gap=float(r.extra.get("rel_gap", float("nan"))),
                               omega=[round(float(v), 4) for v in r.omega]))
    head = ("| window | N | truth rad/s | method | status | s | error deg/s | H_c(est) / H_c(truth) "
            "| rel gap |\n|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        gap = "" if np.isnan(r["rel_gap"]) else f"{100 * r['rel_gap']:.4g} %"
        lines.append(f"| {r['window']} | {r['n']} | {r['truth']} | {r['method']} | {r['status']} "
                     f"| {r['seconds']} | {r['error_deg_s']} | {r['contrast'] / r['contrast_truth']:.5f} "
                     f"| {gap} |")
    for label in ("CMBnB1", "CMGD from 0", "CMGD from truth+-0.3"):
        errs = [r["error_deg_s"] for r in rows if r["method"] == label]
        lines.append(f"| median | | | {label} | | | {np.median(errs):.2f} | | |")
    meta = machine_line(cores="1 core", then=(
        f"CMBnB1 time limit {args.time_limit} s, r_max {args.rmax} rad/s, tol 0, rel_tol 0.01; errors "
        "are |omega - truth| in deg/s."))
    table = "\n".join(lines)
    small = small_rows(rng, args.small_time_limit)
    lines = ["| window | truth rad/s | method | status | s | error deg/s | rel gap |",
             "|---|---|---|---|---|---|---|"]
    for r in small:
        gap = "" if np.isnan(r["rel_gap"]) else f"{100 * r['rel_gap']:.3g} %"
        lines.append(f"| {r['window']} | {r['truth']} | {r['method']} | {r['status']} | {r['seconds']} "
                     f"| {r['error_deg_s']} | {gap} |")
    for label in ("CMBnB1 (H_c)", "CMBnB2 (H_d)", "CMGD from 0", "CMGD from truth+-0.3"):
        errs = [r["error_deg_s"] for r in small if r["method"] == label]
        ok = sum(r["status"] == "optimal" for r in small if r["method"] == label)
        lines.append(f"| median | | {label} | {ok} optimal | | {np.median(errs):.2f} | |")
    small_table = "\n".join(lines)
    print(meta)
    print(table)
    print(small_table)
    write_report(args.out,
                 "# Accuracy on simulated windows (exact truth)\n\n" + meta + "\n\n" + table + "\n\n"
                 "## Small windows where the optimum is certified (128x96, f = 100 px, 400 events, "
                 f"20 ms, t_ref middle, r_max 6 rad/s, 1 % gap, time limit {args.small_time_limit} s)"
                 "\n\n" + small_table + "\n", rows + small)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
