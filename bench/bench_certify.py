"""Certificates of real windows over time (issue 25): the gap and the certified radius as
a long search runs, best first vs farthest first, and where a search's time goes.

Real 30k-40k-event DAVIS240C windows of ``../shared/data/real`` (the "held-out boxes"
window of the issue is not among them), all events, ``--t-ref middle``, ``--rmax 15``,
``--tol 0 --rel-tol 0.01`` (the product's defaults except r_max), by default. Three parts:

* ``curve``: one window (``--curve-window``, default stppp_dynamic_rotation) searched best
  first for ``--curve-seconds`` (600) on ``--workers`` (2) local worker processes (the
  search farm), its progress every 5 s: the relative gap and the certified radius against
  time; a power law ``gap = a t^-b`` fitted to the second half of the curve extrapolates
  the time of a 1 % gap, and the projected time on 64 workers divides it by 32 times the
  measured parallel efficiency (``bench/results/parallel.json``: 1 -> 2 workers) -- a
  projection that assumes the efficiency holds to 64 workers, which the per-step overhead
  there bounds (see parallel.md).
* ``orders``: every window, best first and farthest first, ``--order-seconds`` (60) each on
  the same workers: upper bound / contrast, relative gap and certified radius at the end.
* ``zones``: one window in this process (one core) for ``--zone-seconds`` (300), every
  child bound timed and filed by the box's half-width and by its distance from the
  incumbent (far bulk: the box's nearest point farther than 1 rad/s from it; near: within),
  and by the bound the engine applies at that half-width (second-order only, second-order
  + mass-coupled, mass-coupled only): where the time goes, and hence the most a tighter
  bound in each zone could save (its time share: a bound that pruned every box there at
  its parent would save at most all of it).

Run:  .venv/bin/python bench/bench_certify.py [--quick] [--parts curve,orders,zones]
Writes ``bench/results/certify.md`` and ``bench/results/certify.json``.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from _harness import RESULTS, machine, machine_line, parser, use_this_tree, write_report
from _windows import real_events, real_problem

use_this_tree()

from cm_bnb_ros.core.search.bnb import BnBConfig, SearchControl, solve_bnb  # noqa: E402
from cm_bnb_ros.core.search.engine import cpu_engine  # noqa: E402

WINDOWS = ("stppp_dynamic_rotation", "stppp_shapes_rotation", "eventemin_poster_6dof")


def config(r_max: float, seconds: float, order: str = "best-first") -> BnBConfig:
    return BnBConfig(r_max=r_max, tol=0.0, rel_tol=0.01, objective="continuous",
                     taylor_radius=2.0, pair_radius=0.0, pair_tile=16, local_incumbent=True,
                     multistart=True, time_limit=seconds, order=order)


def farm_engine(workers: int):
    if workers <= 1:
        return None, cpu_engine
    from cm_bnb_ros.pipeline.farm import LocalFarm

    farm = LocalFarm(workers)
    farm.start()
    return farm, farm.engine


def run(problem, cfg, engine, every: float) -> tuple[object, list[dict]]:
    reports: list[dict] = []

    def progress(p) -> None:
        d = p.as_dict()
        reports.append(d)
        print(json.dumps({k: d[k] for k in ("seconds", "iterations", "bound_evaluations",
                                            "rel_gap", "certified_radius")}), flush=True)

    res = solve_bnb(problem, cfg, engine=engine,
                    control=SearchControl(progress=progress, progress_every=every))
    return res, reports


def at(reports: list[dict], t: float) -> dict | None:
    """The last report at or before ``t`` seconds."""
    best = None
    for r in reports:
        if r["seconds"] <= t + 1e-9:
            best = r
    return best


def fit_power(reports: list[dict]) -> tuple[float, float] | None:
    """``(a, b)`` of ``gap = a t^-b`` fitted (log-log least squares) to the second half."""
    pts = [(r["seconds"], r["rel_gap"]) for r in reports
           if r["rel_gap"] and r["rel_gap"] > 0 and r["seconds"] > 0]
    pts = pts[len(pts) // 2:]
    if len(pts) < 3:
        return None
    lt, lg = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    slope, icpt = np.polyfit(lt, lg, 1)
    return float(math.exp(icpt)), float(-slope)


def sliced(d: np.ndarray, span_ms: float | None) -> np.ndarray:
    """The events of the first ``span_ms`` milliseconds of ``d`` (all: None)."""
    return d if span_ms is None else d[d[:, 0] < d[0, 0] + span_ms * 1e-3]


def part_curve(args, out: dict) -> list[str]:
    d = sliced(real_events(args.curve_window), args.span_ms)
    p = real_problem(d, t_ref="middle")
    span = 1e3 * float(d[-1, 0] - d[0, 0])
    farm, engine = farm_engine(args.workers)
    try:
        res, reps = run(p, config(args.rmax, args.curve_seconds), engine, 5.0)
    finally:
        if farm is not None:
            farm.close()
    fit = fit_power(reps)
    t1 = None if fit is None or fit[1] <= 0 else (fit[0] / 0.01) ** (1.0 / fit[1])
    eff = None
    try:
        par = json.loads((RESULTS / "parallel.json").read_text())
        eff = par.get("efficiency_2") if isinstance(par, dict) else None
    except (OSError, ValueError):
        pass
    t64 = None if t1 is None else t1 * args.workers / 64 / (eff or 1.0)
    out["curve"] = {"window": args.curve_window, "span_ms": span, "n_events": p.n_events,
                    "workers": args.workers,
                    "seconds": args.curve_seconds, "status": str(res.status),
                    "iterations": res.iterations, "bound_evaluations": res.bound_evaluations,
                    "rel_gap": res.extra["rel_gap"], "certified_radius": res.extra["certified_radius"],
                    "fit_a": fit and fit[0], "fit_b": fit and fit[1], "t_1pct_s": t1,
                    "efficiency_2": eff, "t_1pct_64_workers_s": t64, "reports": reps}
    lines = [f"## The gap over time: {args.curve_window} ({p.n_events} events, {span:.1f} ms), "
             f"best first, {args.workers} worker(s), {args.curve_seconds:g} s", "",
             "| s | boxes | bounds | rel gap | certified radius (rad/s) |", "|---|---|---|---|---|"]
    marks = sorted({t for t in (10, 30, 60, 120, 300, 600, 1200, args.curve_seconds)
                    if t <= args.curve_seconds})
    for t in marks:
        r = at(reps, t)
        if r is not None:
            lines.append(f"| {r['seconds']:.0f} | {r['iterations']} | {r['bound_evaluations']} | "
                         f"{100 * r['rel_gap']:.1f} % | {r['certified_radius']:.3g} |")
    lines.append("")
    if fit is not None:
        lines.append(f"Fitted over the second half: gap = {fit[0]:.3g} t^-{fit[1]:.2f}; a 1 % "
                     f"gap at ~{t1:.3g} s on {args.workers} worker(s)"
                     + (f", ~{t64:.3g} s projected on 64 (efficiency {eff:.2f} assumed to hold)"
                        if t64 is not None and eff else
                        f", ~{t64:.3g} s on 64 at perfect efficiency" if t64 is not None else "")
                     + ".")
    lines.append(f"Status at the end: {res.status}, rel gap {100 * res.extra['rel_gap']:.1f} %, "
                 f"radius {res.extra['certified_radius']:.3g} rad/s.")
    return lines + [""]


def part_orders(args, out: dict) -> list[str]:
    farm, engine = farm_engine(args.workers)
    rows = []
    try:
        for name in args.windows.split(","):
            d = real_events(name)
            if d is None:
                continue
            p = real_problem(d, t_ref="middle")
            for order in ("best-first", "farthest-first"):
                res, reps = run(p, config(args.rmax, args.order_seconds, order), engine, 5.0)
                rows.append({"window": name, "n_events": p.n_events, "order": order,
                             "seconds": res.seconds, "iterations": res.iterations,
                             "ub_over_c": res.upper_bound / res.contrast,
                             "rel_gap": res.extra["rel_gap"],
                             "certified_radius": res.extra["certified_radius"],
                             "status": str(res.status)})
    finally:
        if farm is not None:
            farm.close()
    out["orders"] = rows
    lines = [f"## Best first vs farthest first, {args.order_seconds:g} s each, {args.workers} "
             "worker(s)", "",
             "| window | events | order | boxes | UB / C | rel gap | certified radius (rad/s) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['window']} | {r['n_events']} | {r['order']} | {r['iterations']} | "
                     f"{r['ub_over_c']:.3g} | {100 * r['rel_gap']:.1f} % | "
                     f"{r['certified_radius']:.3g} |")
    return lines + [""]


class _ZoneEngine:
    """The CPU engine, each child bound timed and filed (see the module docstring)."""

    def __init__(self, problem, cfg):
        self.inner = cpu_engine(problem, cfg)
        self.batch = self.inner.batch
        self.omega = np.zeros(3)
        self.cells: dict[tuple[str, str, float], list[float]] = {}

    def __getattr__(self, name):
        return getattr(self.inner, name)

    @property
    def evaluations(self):
        return self.inner.evaluations

    def kind(self, half: float) -> str:
        th = getattr(self.inner, "_taylor_half", 0.0)
        if half <= 0.25 * th:
            return "second-order"
        return "second-order + mass" if half <= th else "mass-coupled"

    def children_upper(self, nodes, centres, halves, target, deadline, timed=True):
        out = np.full(len(nodes), np.nan)
        for m in range(len(nodes)):
            if timed and deadline.passed():
                break
            t0 = time.perf_counter()
            out[m] = self.inner.children_upper([nodes[m]], centres[m:m + 1], halves[m:m + 1],
                                               target, deadline, timed)[0]
            dt = time.perf_counter() - t0
            h = float(halves[m])
            near = np.maximum(np.abs(centres[m] - self.omega) - h, 0.0)
            zone = "far" if float(np.sqrt(near @ near)) > 1.0 else "near"
            hb = 2.0 ** math.floor(math.log2(h))
            cell = self.cells.setdefault((zone, self.kind(h), hb), [0, 0.0])
            cell[0] += 1
            cell[1] += dt
        return out


def part_zones(args, out: dict) -> list[str]:
    d = sliced(real_events(args.curve_window), args.span_ms)
    p = real_problem(d, t_ref="middle")
    holder: dict = {}

    def factory(problem, cfg):
        holder["eng"] = _ZoneEngine(problem, cfg)
        return holder["eng"]

    def progress(pr):
        holder["eng"].omega = np.asarray(pr.omega)

    res = solve_bnb(p, config(args.rmax, args.zone_seconds), engine=factory,
                    control=SearchControl(progress=progress, progress_every=1.0))
    cells = holder["eng"].cells
    total = sum(c[1] for c in cells.values()) or 1.0
    rows = [{"zone": z, "bound": k, "half": h, "bounds": c[0], "seconds": c[1],
             "ms_per_bound": 1e3 * c[1] / c[0], "share": c[1] / total}
            for (z, k, h), c in sorted(cells.items(), key=lambda kv: (kv[0][0], -kv[0][2]))]
    out["zones"] = {"window": args.curve_window, "seconds": args.zone_seconds,
                    "rel_gap": res.extra["rel_gap"], "rows": rows}
    lines = [f"## Where the time goes: {args.curve_window}, one core, {args.zone_seconds:g} s "
             f"(rel gap {100 * res.extra['rel_gap']:.1f} % at the end)", "",
             "Far: the box's nearest point more than 1 rad/s from the incumbent. A bound that "
             "pruned every box of a row at its parent would save at most that row's share.", "",
             "| zone | bound | half-width (rad/s) | bounds | ms/bound | share of bound time |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['zone']} | {r['bound']} | {r['half']:.3g}-{2 * r['half']:.3g} | "
                     f"{r['bounds']} | {r['ms_per_bound']:.1f} | {100 * r['share']:.1f} % |")
    far = sum(r["share"] for r in rows if r["zone"] == "far")
    lines += ["", f"Far bulk: {100 * far:.0f} % of the bound time; near the optimum: "
              f"{100 * (1 - far):.0f} %.", ""]
    return lines


def main() -> int:
    ap = parser(__doc__, "certify", quick="10/5/10 s runs on one window: a check of the script")
    ap.add_argument("--parts", default="curve,orders,zones")
    ap.add_argument("--windows", default=",".join(WINDOWS))
    ap.add_argument("--curve-window", default="stppp_dynamic_rotation")
    ap.add_argument("--span-ms", type=float, default=None,
                    help="curve and zones: only the first S ms of the window (default: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rmax", type=float, default=15.0)
    ap.add_argument("--curve-seconds", type=float, default=600.0)
    ap.add_argument("--order-seconds", type=float, default=60.0)
    ap.add_argument("--zone-seconds", type=float, default=300.0)
    args = ap.parse_args()
    if args.quick:
        args.curve_seconds, args.order_seconds, args.zone_seconds = 10.0, 5.0, 10.0
        args.windows = args.curve_window
    if real_events(args.curve_window) is None:
        print("no real windows here (../shared/data/real): nothing to measure")
        return 0
    parts = args.parts.split(",")
    before = machine()
    data: dict = {"machine": before, "rmax": args.rmax}
    body: list[str] = []
    if "curve" in parts:
        body += part_curve(args, data)
    if "orders" in parts:
        body += part_orders(args, data)
    if "zones" in parts:
        body += part_zones(args, data)
    head = ["# Certificates of real windows over time (issue 25)", "",
            machine_line(before, then=f"load average before {before['load']}, after "
                                      f"{machine()['load']}.") + " Settings: all events, t_ref "
            f"middle, r_max {args.rmax:g} rad/s, tol 0, rel_tol 0.01, CMBnB1 (mass-coupled + "
            "second-order bounds), multistart incumbent.", ""]
    for p in write_report(args.out, "\n".join(head + body), data):
        print("wrote", p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
