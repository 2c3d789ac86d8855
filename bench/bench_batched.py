"""Batched bounds (issue 25 item 1): one-box vs batched vs batched on threads, bounds per second per core.

The window: the real 30k-event ``stppp_dynamic_rotation`` window of ``../shared/data/real``
(``--window``), all events, as ``bench/_windows.py`` loads it, t_ref middle; the engine of
a certificate run (``cm-bnb solve --method bnb-continuous``: mass-coupled bound, the
second-order bound on boxes of typical displacement <= ``taylor_radius`` = 2 sigma, no
pair bound), r_max 15 rad/s. At each half-width ``h`` (the search's levels ``15 / 2^k``),
``--parents`` parent boxes are drawn in the ball (seed 0) and their 8 children of half
``h`` are bounded, the way a step of the search bounds them:

* ``today``: the engine of commit ``--baseline`` (a ``git archive`` of it, imported by a
  subprocess; its own numba cache), ``engine.upper`` box after box (its children_upper);
* ``one-box``: this tree's ``engine.upper`` box after box;
* ``batched``: this tree's ``engine.children_upper`` on the whole batch, 1 thread;
* ``batched xT``: the same with ``BnBConfig.threads = T`` (``--threads``).

Each mode runs ``--repeats`` times, ``today`` (a subprocess each time) and this tree's
modes in turn; the best wall and CPU times are kept. Bounds per second = boxes / wall; per core =
that / threads; CPU seconds (``time.process_time``, all threads) are given too, since the
machine is shared. Every mode's bounds are checked equal (to the bit) to ``today``'s.
A profile of one box per half-width (which part of a bound takes the time) precedes the
table.

With ``--search N`` the first ``N`` boxes of a certificate run (``solve_bnb``, heuristics
included) are timed too: ``today`` in the subprocess, this tree on 1 and ``--threads``
threads, the results compared.

Run:  .venv/bin/python bench/bench_batched.py [--quick] [--threads 2] [--baseline 44974c4] [--search 200]
Writes ``bench/results/batched.md`` and ``bench/results/batched.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _harness import REPO, add_row, machine, machine_line, parser, use_this_tree, write_report

R_MAX = 15.0
#: Half-widths whose kernels a run loads before it is timed (rad/s).
WARM = (3.75, 1.875, 0.9375, 0.46875, 0.234375, 0.1171875)
OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.float64) * 2.0 - 1.0


def _config(threads: int = 1):
    from _windows import bnb_config

    return bnb_config(r_max=R_MAX, tol=0.0, rel_tol=0.01, objective="continuous", threads=threads)


def _problem(name: str):
    from _windows import real_events, real_problem

    d = real_events(name)
    if d is None:
        raise SystemExit(f"no data for window {name!r} under ../shared/data/real")
    return real_problem(d, t_ref="middle")


def boxes(half: float, parents: int, seed: int = 0) -> np.ndarray:
    """float64 (8 * parents, 3): the children centres of ``parents`` boxes of half ``2 half``
    whose centres are drawn uniformly in the ball of radius ``R_MAX - 2 half`` (rad/s)."""
    rng = np.random.default_rng(seed + int(round(1e6 * half)))
    out = []
    while len(out) < parents:
        c = rng.uniform(-R_MAX, R_MAX, 3)
        if np.linalg.norm(c) <= max(R_MAX - 2.0 * half, 0.0):
            out.append(c)
    return np.vstack([c + OFFSETS * half for c in out])


def _timed(fn) -> tuple[float, float, object]:
    w0, c0 = time.perf_counter(), time.process_time()
    v = fn()
    return time.perf_counter() - w0, time.process_time() - c0, v


def keep(best: dict, key, wall: float, cpu: float, values) -> None:
    """Keep the best wall and CPU seconds of ``key``'s runs (and its last values)."""
    w, c, _ = best.get(key, (math.inf, math.inf, None))
    best[key] = [min(w, wall), min(c, cpu), values]


def _one_box(eng, cs: np.ndarray, half: float, deadline) -> np.ndarray:
    return np.array([eng.upper(None, c, half, -math.inf, deadline) for c in cs])


def _deadline():
    from cm_bnb_ros.core.search.engine import Deadline

    return Deadline(time.perf_counter, time.perf_counter(), math.inf)


def search(name: str, iterations: int, threads: int = 1) -> dict:
    """A certificate run's first ``iterations`` boxes (``solve_bnb``, the settings of
    :func:`_config`, compiled on a 2-box run first): wall and CPU seconds, the result."""
    from cm_bnb_ros.core.search.bnb import solve_bnb

    p = _problem(name)
    solve_bnb(p, dataclasses.replace(_config(threads), max_iterations=2))
    cfg = dataclasses.replace(_config(threads), max_iterations=iterations)
    w0, c0 = time.perf_counter(), time.process_time()
    r = solve_bnb(p, cfg)
    return {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0,
            "bound_evaluations": r.bound_evaluations, "iterations": r.iterations,
            "heuristic_s": r.extra["heuristic_seconds"],
            "result": [float(v) for v in (*r.omega, r.contrast, r.upper_bound, r.extra["queue_size"])]}


# ---------------------------------------------------------------------------- today's side
def old_runner(task: dict) -> None:
    """Entry of the baseline subprocess: the baseline tree's engine, one box after another."""
    sys.path.insert(0, task["tree"])
    import cm_bnb_ros

    if not Path(cm_bnb_ros.__file__).resolve().is_relative_to(Path(task["tree"]).resolve()):
        raise SystemExit(f"baseline imported {cm_bnb_ros.__file__}, not {task['tree']}")
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    p = _problem(task["window"])
    eng = ContinuousEngine(p, _config())
    dl = _deadline()
    for half in task["halves"] or WARM:  # load (or compile) every level's kernels before timing
        _one_box(eng, boxes(half, 1)[:1], half, dl)
    res = {}
    for half in task["halves"]:
        cs = boxes(half, task["parents"])
        best, vals, cpu = math.inf, None, math.inf
        for _ in range(task["repeats"]):
            w, c, v = _timed(lambda: _one_box(eng, cs, half, dl))
            best, cpu, vals = min(best, w), min(cpu, c), v
        res[str(half)] = {"wall": best, "cpu": cpu, "values": [float(x) for x in vals]}
    res["evaluations"] = eng.evaluations
    if task["search"]:
        res["search"] = search(task["window"], task["search"])
    print(json.dumps(res))


def run_baseline(commit: str, window: str, halves: list[float], parents: int, repeats: int,
                 iterations: int = 0) -> dict:
    """``today``'s timings and bounds, from the baseline tree in a subprocess."""
    with tempfile.TemporaryDirectory(prefix="cm-bnb-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        tree.mkdir()
        arch = subprocess.run(["git", "-C", str(REPO), "archive", commit], check=True,
                              capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=arch, check=True)
        env = dict(os.environ)
        env["NUMBA_CACHE_DIR"] = str(REPO / ".cache" / f"numba-baseline-{commit}")
        env.pop("CM_BNB_NUMBA_CACHE_DIR", None)
        task = {"tree": str(tree), "window": window, "halves": halves, "parents": parents,
                "repeats": repeats, "search": iterations}
        me = str(Path(__file__).resolve())
        out = subprocess.run([sys.executable, me, "--old-runner", json.dumps(task)],
                             check=True, capture_output=True, text=True, cwd=tmp, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


# ---------------------------------------------------------------------------- profile
def profile(p, halves: list[float]) -> list[dict]:
    """One box per half-width: the time of each part of the engine's bound, seconds."""
    from cm_bnb_ros._numba import kernel
    from cm_bnb_ros.core.bounds.continuous import _Cones, _continuous_bound_kernel, _knapsack_sos
    from cm_bnb_ros.core.bounds.geometry import _SQRT3, _auto_block, _cone_table, _discs_table_kernel
    from cm_bnb_ros.core.bounds.taylor import _event_expansion, _taylor_corners, _taylor_fields
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    @kernel
    def expansions(bearings, t, wx, wy, wz, half, fx, fy, cx, cy):
        acc = 0.0
        for i in range(t.shape[0]):
            r = _event_expansion(bearings, i, t[i], wx, wy, wz, _SQRT3 * half, fx, fy, cx, cy)
            acc += r[1] + r[9]
        return acc

    def best(fn, k=3):
        fn()
        return min(_timed(fn)[0] for _ in range(k))

    eng = ContinuousEngine(p, _config())
    b, tb, cam = eng.bounder, eng.taylor, p.camera
    sc, f = b._lanes[0], tb._lanes[0]
    norm, tail, c2 = b._kernel
    (l_min, l_max), e_max = b._l_range, b._e_max
    rows = []
    for half in halves:
        c = boxes(half, 1)[0]
        cones = _Cones(p.t, (half,))
        alpha, ta = cones.get(half)
        row = {"half": half, "taylor_used": bool(half <= eng._taylor_half),
               "parts_used": bool(half > 0.25 * eng._taylor_half)}
        row["engine_s"] = best(lambda: eng.upper(None, c, half))
        row["cone_table_s"] = best(lambda: _cone_table(p.t, _SQRT3 * half, alpha, ta))
        row["discs_s"] = best(lambda: _discs_table_kernel(p.bearings, p.t, alpha, ta, c[0], c[1], c[2],
                                                          cam.fx, cam.fy, cam.cx, cam.cy, sc.x, sc.y, sc.r,
                                                          True))
        good = sc.r[sc.r >= 0]
        row["median_s"] = best(lambda: np.median(good))
        s = _auto_block(float(np.median(good)), b.auto_radius)
        row["block"] = s
        row["kernel_s"] = best(lambda: _continuous_bound_kernel(sc.x, sc.y, sc.r, b.sigma, b.radius, norm,
                                                                tail, c2, cam.width, cam.height, s, sc.hbar,
                                                                l_min, l_max, e_max))
        m_hi = _continuous_bound_kernel(sc.x, sc.y, sc.r, b.sigma, b.radius, norm, tail, c2, cam.width,
                                        cam.height, s, sc.hbar, l_min, l_max, e_max)[3]
        row["knapsack_s"] = best(lambda: _knapsack_sos(sc.hbar, cam.width, cam.height, s, m_hi, *sc.bins,
                                                       *sc.buf))
        row["parts_s"] = best(lambda: b._parts_on(sc, c, half, cones))
        if s == 1:  # pixels of the clipped bounding squares the kernel visits ((39) pass aside)
            ok = sc.r >= 0
            reach = sc.r[ok] + b.radius
            x, y = sc.x[ok], sc.y[ok]
            nx = np.minimum(cam.width - 1, np.floor(x + reach)) - np.maximum(0, np.ceil(x - reach)) + 1
            ny = np.minimum(cam.height - 1, np.floor(y + reach)) - np.maximum(0, np.ceil(y - reach)) + 1
            row["pixel_updates"] = int(np.sum(np.maximum(nx, 0) * np.maximum(ny, 0)))
            row["ns_per_update"] = round(1e9 * row["kernel_s"] / max(row["pixel_updates"], 1), 2)
        if tb is not None:
            args = (p.bearings, p.t, c[0], c[1], c[2], half, cam.fx, cam.fy, cam.cx, cam.cy)
            row["taylor_s"] = best(lambda: tb._upper_on(f, c, half))
            row["taylor_expansion_s"] = best(lambda: expansions(*args))
            row["taylor_fields_s"] = best(lambda: _taylor_fields(
                *args, tb.sigma, tb.radius, *tb._kernel, tb._phi1, tb._phi2, tb._step, cam.width,
                cam.height, f.a, f.g, f.r, f.touched, f.mark))
            row["taylor_corners_s"] = best(lambda: _taylor_corners(f.a, f.g, f.r, f.touched, half))
        if tb is not None and row["taylor_used"] and row["parts_used"]:
            kids = boxes(half, 2)  # where both are computed: how often is the second-order one smaller?
            both = [(tb._upper_on(f, k, half), b._parts_on(sc, k, half, cones).upper) for k in kids]
            row["taylor_smaller"] = f"{sum(t < q for t, q in both)}/{len(both)}"
        rows.append(row)
    return rows


#: Near the optimum of the bench windows (bench_pairs.py's estimates).
NEAR_NAME = "stppp_dynamic_rotation"
NEAR = {"stppp_dynamic_rotation": (0.4918, -2.1268, -0.6579),
        "stppp_shapes_rotation": (1.8165, -0.647, 1.4227)}


def taylor_vs_mass(p, name: str = "stppp_dynamic_rotation", k: int = 3) -> list[dict]:
    """Where the engine takes the second-order bound (``h <= taylor_half``): at fractions of
    ``taylor_half``, ``k`` boxes around the window's optimum (0, 1 and 3 rad/s off, seed 1)
    -- the second-order bound, its floor and the mass-coupled bound, and whether the floor
    settles the box (so its pixel loop is skipped)."""
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    eng = ContinuousEngine(p, _config())
    tb, b = eng.taylor, eng.bounder
    th = eng._taylor_half
    w = np.array(NEAR.get(name, (0.0, 0.0, 0.0)))
    rng = np.random.default_rng(1)
    rows = []
    for f in (0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.8, 1.0):
        h = f * th
        r = {"fraction": f, "half": round(h, 4), "taylor_over_mass": [], "floor_over_mass": [], "settled": 0}
        for d in (0.0, 1.0, 3.0)[:k]:
            c = w + d * rng.normal(size=3) / math.sqrt(3.0) + rng.uniform(-h, h, 3)
            q = b.upper(c, h)
            r["taylor_over_mass"].append(round(tb.upper(c, h) / q, 3))
            r["floor_over_mass"].append(round(tb.floor(c, h) / q, 3))
            r["settled"] += bool(tb.settles(c, h, q))
        rows.append(r)
    return rows


def floor_ab(p, halves: list[float], parents: int, repeats: int = 3) -> list[dict]:
    """The floor's gain alone, in one process: ``engine.upper`` on each level's children with
    the floor and with it switched off (``TaylorBounder._settles`` always False: both bounds
    computed, as before it), interleaved, best CPU seconds of ``repeats``; the bounds compared."""
    from cm_bnb_ros.core.bounds.taylor import TaylorBounder
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    eng = ContinuousEngine(p, _config())
    orig = TaylorBounder._settles
    rows = []
    try:
        for half in halves:
            cs = boxes(half, parents)
            cpu = {"floor": math.inf, "off": math.inf}
            vals = {}
            for _ in range(repeats):
                for k in cpu:
                    TaylorBounder._settles = orig if k == "floor" else (lambda self, c, h, b: False)
                    c0 = time.process_time()
                    vals[k] = [eng.upper(None, c, half) for c in cs]
                    cpu[k] = min(cpu[k], time.process_time() - c0)
            TaylorBounder._settles = orig
            rows.append({"half": half, "ms_per_box_floor": round(1e3 * cpu["floor"] / len(cs), 2),
                         "ms_per_box_off": round(1e3 * cpu["off"] / len(cs), 2),
                         "speedup": round(cpu["off"] / cpu["floor"], 2),
                         "same": vals["floor"] == vals["off"]})
    finally:
        TaylorBounder._settles = orig
    return rows


# ---------------------------------------------------------------------------- main
def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "--old-runner":
        use_this_tree()  # bench/ for _windows; the baseline tree is put first by old_runner
        sys.path.remove(str(REPO))
        old_runner(json.loads(sys.argv[2]))
        return 0
    ap = parser(__doc__, "batched", quick="two half-widths, one parent, one repeat, no baseline")
    ap.add_argument("--window", default="stppp_dynamic_rotation")
    ap.add_argument("--halves", default="3.75,1.875,0.9375,0.46875,0.234375,0.1171875",
                    help="comma-separated half-widths, rad/s")
    ap.add_argument("--parents", type=int, default=2, help="parent boxes per half-width (8 children each)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--baseline", default="44974c4", help="today's commit ('' for none)")
    ap.add_argument("--search", type=int, default=0,
                    help="also time a certificate run's first N boxes (today, 1 and --threads threads)")
    args = ap.parse_args()
    halves = [float(v) for v in args.halves.split(",")]
    if args.quick:
        halves, args.parents, args.repeats, args.baseline = halves[1:3], 1, 1, ""
    use_this_tree()
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    m0 = machine()
    p = _problem(args.window)
    prof = profile(p, halves)
    engines = {1: ContinuousEngine(p, _config(1)), args.threads: ContinuousEngine(p, _config(args.threads))}
    dl = _deadline()
    sets = {half: boxes(half, args.parents) for half in halves}
    best: dict = {}  # (half, mode) -> [wall, cpu, values]
    floored = {half: {} for half in halves}
    names = (["today"] if args.baseline else []) + ["one-box", "batched", f"batched x{args.threads}"]
    threads_of = {"today": 1, "one-box": 1, "batched": 1, f"batched x{args.threads}": args.threads}
    for _ in range(args.repeats):  # the baseline and this tree in turn, so that both see the load
        if args.baseline:
            base = run_baseline(args.baseline, args.window, halves, args.parents, 1)
            for half in halves:
                b = base[str(half)]
                keep(best, (half, "today"), b["wall"], b["cpu"], np.array(b["values"]))
        for half in halves:
            cs = sets[half]
            hs = np.full(cs.shape[0], half)
            nodes = [None] * cs.shape[0]
            modes = {"one-box": (engines[1], lambda e: _one_box(e, cs, half, dl)),
                     "batched": (engines[1], lambda e: e.children_upper(nodes, cs, hs, -math.inf, dl)),
                     f"batched x{args.threads}": (engines[args.threads], lambda e: e.children_upper(
                         nodes, cs, hs, -math.inf, dl))}
            for k, (eng, fn) in modes.items():
                f0 = eng.floored
                w, c, v = _timed(lambda: fn(eng))
                keep(best, (half, k), w, c, v)
                floored[half][k] = eng.floored - f0
    rows: list[dict] = []
    for half in halves:
        n_boxes = sets[half].shape[0]
        ref = best[(half, names[0])][2]
        for k in names:
            wall, cpu, vals = best[(half, k)]
            threads = threads_of[k]
            add_row(rows, dict(half=half, mode=k, threads=threads, boxes=int(n_boxes),
                               wall_s=round(wall, 4), cpu_s=round(cpu, 4),
                               ms_per_box=round(1e3 * wall / n_boxes, 2),
                               bounds_per_s=round(n_boxes / wall, 2),
                               bounds_per_s_per_core=round(n_boxes / wall / threads, 2),
                               bounds_per_cpu_s=round(n_boxes / cpu, 2),
                               same_values=bool(np.array_equal(np.asarray(vals), ref, equal_nan=True)),
                               taylor_floored=floored[half].get(k)))
    near = taylor_vs_mass(p)
    ab = floor_ab(p, halves, args.parents)
    runs = {}
    if args.search:
        if args.baseline:
            today = run_baseline(args.baseline, args.window, [], args.parents, 1, args.search)
            runs["today"] = today["search"]
        for t in dict.fromkeys((1, args.threads)):
            runs[f"this tree, {t} thread{'s' if t > 1 else ''}"] = search(args.window, args.search, t)
        for k, v in runs.items():
            print(json.dumps({"search": k, **v}), flush=True)
    m1 = machine()
    write(args, p, halves, prof, rows, m0, m1, near, runs, ab)
    return 0 if all(r["same_values"] for r in rows) and all(r["same"] for r in ab) else 1


def write(args, p, halves, prof, rows, m0, m1, near, runs, ab) -> None:
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    lines = ["# Batched bounds: one-box vs batched vs batched on threads (bench/bench_batched.py)", ""]
    then = f"load average {m0['load']} at the start, {m1['load']} at the end"
    lines.append(
        f"{machine_line(m0, then=then)}. "
        f"Window `{args.window}` ({p.n_events} events, t_ref middle), the certificate run's engine "
        f"(mass-coupled + second-order bounds, r_max {R_MAX:g}); at each half-width the 8 children of "
        f"{args.parents} random parent boxes, best of {args.repeats} runs; `today` is commit "
        f"{args.baseline or '(not run)'}'s engine, box after box. Bounds/s = boxes / wall seconds; "
        f"per core = "
        f"/ threads. The machine is shared by several agents (2 cores): wall times are inflated and "
        f"the threaded ones most of all; CPU seconds count all threads.")
    lines.append("")
    lines += ["| h (rad/s) | mode | threads | boxes | ms / box | bounds/s | bounds/s per core | "
              "bounds per CPU s | vs today per core | same bounds | floor settled |", "|" + "---|" * 11]
    for r in rows:
        base = next((q for q in rows if q["half"] == r["half"] and q["mode"] == modes[0]), r)
        ratio = r["bounds_per_s_per_core"] / base["bounds_per_s_per_core"]
        fl = "-" if r["taylor_floored"] is None else f"{r['taylor_floored']:g}"
        lines.append(f"| {r['half']:g} | {r['mode']} | {r['threads']} | {r['boxes']} | {r['ms_per_box']} | "
                     f"{r['bounds_per_s']} | {r['bounds_per_s_per_core']} | {r['bounds_per_cpu_s']} | "
                     f"{ratio:.2f} | {'yes' if r['same_values'] else 'NO'} | "
                     f"{fl} |")
    lines += ["", "## The floor's gain alone (one process, interleaved, CPU seconds)", "",
              "The same children as above, `engine.upper` box after box with the second-order floor and "
              "with it switched off (both bounds computed, as before it); best CPU seconds of 3.", "",
              "| h (rad/s) | ms / box with the floor | ms / box without | speed-up | same bounds |",
              "|---|---|---|---|---|"]
    for r in ab:
        lines.append(f"| {r['half']:g} | {r['ms_per_box_floor']} | {r['ms_per_box_off']} | {r['speedup']} | "
                     f"{'yes' if r['same'] else 'NO'} |")
    if runs:
        first = next(iter(runs.values()))
        lines += ["", f"## A certificate run's first {args.search} boxes", "",
                  "`solve_bnb` on the same window and settings, `max_iterations` "
                  f"{args.search} (heuristics included, compiled first): the same search on every row "
                  "(same estimate, bound, queue) or it says so.", "",
                  "| run | wall s | CPU s | bound evaluations | evaluations per CPU s | "
                  "per CPU s vs first row | same result |", "|---|---|---|---|---|---|---|"]
        for k, v in runs.items():
            rate = v["bound_evaluations"] / v["cpu"]
            base = first["bound_evaluations"] / first["cpu"]
            same = "yes" if v["result"] == first["result"] else "NO"
            lines.append(f"| {k} | {v['wall']:.1f} | {v['cpu']:.1f} | {v['bound_evaluations']} | "
                         f"{rate:.1f} | {rate / base:.2f} | {same} |")
    lines += ["", "## Profile: one box per half-width (seconds, best of 3)", ""]
    lines += ["| h | block | engine | Taylor (expansion / fields / corners) | parts | discs | cone table | "
              "median | kernel | knapsack | Python in parts | px updates | ns / update | Taylor < parts |",
              "|" + "---|" * 14]
    for r in prof:
        tay = (f"{r['taylor_s'] * 1e3:.1f} ({r['taylor_expansion_s'] * 1e3:.1f} / "
               f"{r['taylor_fields_s'] * 1e3:.1f} / {r['taylor_corners_s'] * 1e3:.2f})" if r["taylor_used"]
               else "not used")
        py = r["parts_s"] - r["discs_s"] - r["median_s"] - r["kernel_s"] - r["knapsack_s"]
        lines.append(f"| {r['half']:g} | {r['block']} | {r['engine_s'] * 1e3:.1f} ms | {tay} | "
                     f"{r['parts_s'] * 1e3:.1f}{'' if r['parts_used'] else ' (not used)'} | "
                     f"{r['discs_s'] * 1e3:.2f} | {r['cone_table_s'] * 1e3:.2f} | "
                     f"{r['median_s'] * 1e3:.2f} | "
                     f"{r['kernel_s'] * 1e3:.1f} | {r['knapsack_s'] * 1e3:.2f} | {py * 1e3:.2f} | "
                     f"{r.get('pixel_updates', '-')} | {r.get('ns_per_update', '-')} | "
                     f"{r.get('taylor_smaller', '-')} |")
    lines += ["", "## Where both bounds are taken: second-order vs mass-coupled near the optimum", "",
              f"Window `{NEAR_NAME}`, boxes of half-width `fraction x taylor_half` at the optimum and 1 "
              "and 3 rad/s from it (the engine takes the second-order bound alone up to 0.25 "
              "taylor_half, both above it up to taylor_half): ratios to the mass-coupled bound, and how "
              "many boxes the floor settles.", "",
              "| fraction of taylor_half | h (rad/s) | second-order / mass | floor / mass | floor settles |",
              "|---|---|---|---|---|"]
    for r in near:
        lines.append(f"| {r['fraction']:g} | {r['half']:g} | {', '.join(map(str, r['taylor_over_mass']))} | "
                     f"{', '.join(map(str, r['floor_over_mass']))} | "
                     f"{r['settled']}/{len(r['floor_over_mass'])} |")
    lines += ["", "## Findings", ""] + FINDINGS
    write_report(args.out, "\n".join(lines), {"machine_start": m0, "machine_end": m1, "window": args.window,
                                              "n_events": p.n_events, "baseline": args.baseline,
                                              "rows": rows, "profile": prof, "near_optimum": near,
                                              "search": runs, "floor_ab": ab})
    print("\n".join(lines))


#: What the profile and the kernel experiments showed (kept with the tables they explain).
FINDINGS = [
    "- Where a bound's time goes (profile): the pixel loops. The mass-coupled bound is 85-95 % its kernel "
    "over each event's dilated disc (discs ~1 ms, their median 0.2 ms, knapsack <= 0.1 ms, Python < 0.5 ms "
    "per bound); at s = 1 the kernel spends ~6-12 ns per pixel of the bounding squares on this loaded "
    "machine, about 40 % of it in `exp` (a cheap stand-in made the kernel 1.6x faster). The second-order "
    "bound is ~2.5 ms of event expansions per box and its pixel loop (reach 3 sigma + r_i: ~100 px per "
    "event at h ~ 1 rad/s here); its corner maximum <= 0.4 ms.",
    "- Where the engine takes both bounds (half-widths in (0.25, 1] taylor_half: the 0.94 and 0.47 rad/s "
    "levels of this window, the most populous of a search's first minutes), the second-order bound was "
    "never the smaller (table above and the profile's last column: 1.4-195x the mass-coupled bound), "
    "so its pixel loop was wasted work. The engine now computes the mass-coupled bound first and skips "
    "the second-order one where its floor (no pixel loop; proof in core/bounds/taylor.py) already "
    "exceeds it: from ~0.38 taylor_half on, the same bounds to the bit. That is this change's per-core "
    "gain (the 0.94 and 0.47 rad/s rows: 1.7-2x; the floor alone, in one process: 1.8x and 1.24x); "
    "elsewhere one core bounds as fast as before.",
    "- Not changed (it would change bounds; the driver's policy): just below 0.25 taylor_half, where the "
    "engine takes the second-order bound alone, it is looser than the mass-coupled one (1.04-1.4x at "
    "0.2-0.25 taylor_half in the table above), and tighter only from ~0.15-0.2 down (0.72-0.85x). Taking "
    "it alone up to ~0.2 taylor_half and not at all above would be cheaper and tighter on these windows.",
    "- Shared across a batch: the cone tables (alpha_i and tan alpha_i per half-width, one `tan` per "
    "event per box before): ~0.3 ms of a 12-50 ms bound. The rotated bearings at a box centre differ "
    "per box (exp([w t]x) of another w), so nothing larger is shared without changing values.",
    "- Kernel experiments (not kept): a vectorisable polynomial exp (Cody-Waite, degree 13, 3e-16 relative "
    "to math.exp) ran 3.5x faster than math.exp in a long flat loop, but the event-pixel loops are short "
    "rows (6-10 px) that LLVM does not vectorise (a fixed 8-lane row was not vectorised either), the same "
    "polynomial in the scalar loop was 2x slower than libm's exp, and a two-stage layout (pixels gathered "
    "into buffers, values in one vector loop, then accumulated) spent more in gathering and accumulating "
    "than the fused loop saved; pruning each row to the disc's exact span (bit-identical) did not help "
    "(branches were not the cost).",
    "- Threads: a batch's boxes run on `BnBConfig.threads` threads (the kernels release the GIL). On this "
    "2-core machine shared with other jobs (load 4-8) the second thread adds little to bounds/s and "
    "halves bounds/s per core; its gain needs free cores (the CPU-seconds column shows the work per "
    "bound unchanged).",
]


if __name__ == "__main__":
    sys.exit(main())
