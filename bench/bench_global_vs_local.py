"""Table 1 on simulated bags: CMBnB2 against the local baselines (CMGD/CMRW from 0 and
from the previous window), eps and phi in deg/s against the bags' ground truth.

Every method runs through ``cm-bnb estimate`` and ``cm-bnb evaluate`` (in this process),
on 10 ms windows capped at ``--max-events`` events. BnB runs with an iteration budget
(``--max-iterations``; no time limit), so every figure but the seconds is the same on
any machine; the windows are not certified at this size (see the gap column).

Run:  .venv/bin/python bench/bench_global_vs_local.py [BAG:RMAX ...] [--t-ref middle]
Default bags: bags/sim_steps_rapid.mcap (r_max 36 rad/s), bags/sim_fast_dense.mcap (8),
bags/sim_slow_dense.mcap (6). Writes ``bench/results/global_vs_local.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from _harness import machine, parser, use_this_tree, write_report

REPO = use_this_tree()

from cm_bnb_ros.io.results import read_results_mcap  # noqa: E402
from cm_bnb_ros.tools.cli import run_captured  # noqa: E402

DEFAULT_BAGS = ("bags/sim_steps_rapid.mcap:36", "bags/sim_fast_dense.mcap:8",
                "bags/sim_slow_dense.mcap:6")
#: label -> estimate options (the paper's names; CMBnB is CMBnB2, the discrete objective).
METHODS = {
    "CMGD1": ["--method", "gd", "--start", "zero"],
    "CMRW1": ["--method", "rw", "--start", "zero"],
    "CMGD2": ["--method", "gd", "--start", "previous"],
    "CMRW2": ["--method", "rw", "--start", "previous"],
    "CMBnB": ["--method", "bnb", "--rel-tol", "0.01"],
}


def cli(*argv: object) -> dict:
    """Run ``cm-bnb`` in-process with ``--json``; its JSON output."""
    rc, out, err = run_captured([*argv, "--json"])
    if rc != 0:
        raise SystemExit(f"cm-bnb {argv[0]} failed ({rc}): {err.strip()}")
    return json.loads(out)


def run_bag(bag: Path, r_max: float, args: argparse.Namespace, work: Path) -> dict:
    common = ["--max-events", args.max_events, "--t-ref", args.t_ref, "--rmax", r_max,
              "--quiet", "--overwrite"]
    outs, labels, extra = [], [], {}
    for label, opts in METHODS.items():
        if label == "CMBnB":
            opts = opts + ["--max-iterations", args.max_iterations]
        out = work / f"{bag.stem}_{label}.mcap"
        t0 = time.perf_counter()
        cli("estimate", bag, *opts, *common, "--out", out)
        recs = read_results_mcap(out)
        extra[label] = {"wall_s": time.perf_counter() - t0,
                        "statuses": sorted({r.status for r in recs}),
                        "median_rel_gap": (float(np.median([r.gap / max(r.contrast, 1e-12)
                                                            for r in recs]))
                                           if label == "CMBnB" else None)}
        outs.append(out)
        labels.append(label)
    table = cli("evaluate", *outs, "--ground-truth", bag, "--labels", *labels)
    return {"bag": str(bag.relative_to(REPO)) if bag.is_relative_to(REPO) else str(bag),
            "r_max": r_max, "table": table, "runs": extra}


def markdown(results: list[dict], args: argparse.Namespace) -> str:
    m = machine()
    lines = ["# CMBnB2 vs the local baselines on simulated bags (Table 1 form)", "",
             f"Measured {m['date'][:10]} on {m['arch']} "
             f"({m['python']}), {m['cores']} shared cores, by "
             "`.venv/bin/python bench/bench_global_vs_local.py"
             + (f" --t-ref {args.t_ref}" if args.t_ref != "middle" else "") + "`.",
             f"10 ms windows, at most {args.max_events} events each, t_ref {args.t_ref}; "
             f"CMBnB: `--method bnb --rel-tol 0.01 --max-iterations {args.max_iterations}` "
             "(no time limit: the figures but the seconds are machine-independent). "
             "eps = |w_gt - w|, phi = ||w_gt| - |w||, deg/s.", ""]
    for r in results:
        lines += [f"## `{r['bag']}` (r_max {r['r_max']:g} rad/s)", "",
                  "| method | N | AVG(eps) | AVG(phi) | SD(eps) | SD(phi) | max eps | "
                  "s/window | BnB status, median gap/contrast |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for m in r["table"]["methods"]:
            run = r["runs"][m["label"]]
            gap = (f"{', '.join(run['statuses'])}, {run['median_rel_gap']:.2f}"
                   if run["median_rel_gap"] is not None else "")
            lines.append(f"| {m['label']} | {m['n']} | {m['avg_eps']:.2f} | {m['avg_phi']:.2f} | "
                         f"{m['sd_eps']:.2f} | {m['sd_phi']:.2f} | {m['max_eps']:.1f} | "
                         f"{m['mean_seconds']:.3f} | {gap} |")
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    ap = parser(__doc__, "global_vs_local")
    ap.add_argument("bags", nargs="*", default=list(DEFAULT_BAGS), metavar="BAG:RMAX")
    ap.add_argument("--t-ref", choices=("start", "middle"), default="middle")
    ap.add_argument("--max-events", type=int, default=5000)
    ap.add_argument("--max-iterations", type=int, default=20)
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.bags:
            path, _, r = spec.rpartition(":")
            bag = (REPO / path) if not Path(path).is_absolute() else Path(path)
            res = run_bag(bag, float(r), args, Path(tmp))
            results.append(res)
            print(markdown([res], args).split("\n", 6)[-1], flush=True)
    write_report(args.out, markdown(results, args), {"args": vars(args), "results": results})
    print(f"wrote {args.out}.md and .json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
