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

Each mode runs ``--repeats`` times (the modes interleaved; ``today`` in its subprocess
before them); the best wall time is kept. Bounds per second = boxes / wall; per core =
that / threads; CPU seconds (``time.process_time``, all threads) are given too, since the
machine is shared. Every mode's bounds are checked equal (to the bit) to ``today``'s.
A profile of one box per half-width (which part of a bound takes the time) precedes the
table.

Run:  .venv/bin/python bench/bench_batched.py [--quick] [--threads 2] [--baseline 44974c4]
Writes ``bench/results/batched.md`` and ``bench/results/batched.json``.
"""

from __future__ import annotations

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


def _one_box(eng, cs: np.ndarray, half: float, deadline) -> np.ndarray:
    return np.array([eng.upper(None, c, half, -math.inf, deadline) for c in cs])


def _deadline():
    from cm_bnb_ros.core.search.engine import Deadline

    return Deadline(time.perf_counter, time.perf_counter(), math.inf)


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
    _one_box(eng, boxes(task["halves"][0], 1)[:1], task["halves"][0], dl)  # compile
    res = {}
    for half in task["halves"]:
        cs = boxes(half, task["parents"])
        best, vals, cpu = math.inf, None, math.inf
        for _ in range(task["repeats"]):
            w, c, v = _timed(lambda: _one_box(eng, cs, half, dl))
            best, cpu, vals = min(best, w), min(cpu, c), v
        res[str(half)] = {"wall": best, "cpu": cpu, "values": [float(x) for x in vals]}
    res["evaluations"] = eng.evaluations
    print(json.dumps(res))


def run_baseline(commit: str, window: str, halves: list[float], parents: int, repeats: int) -> dict:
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
                "repeats": repeats}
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
    args = ap.parse_args()
    halves = [float(v) for v in args.halves.split(",")]
    if args.quick:
        halves, args.parents, args.repeats, args.baseline = halves[1:3], 1, 1, ""
    use_this_tree()
    from cm_bnb_ros.core.search.engine import ContinuousEngine

    m0 = machine()
    p = _problem(args.window)
    baseline = (run_baseline(args.baseline, args.window, halves, args.parents, args.repeats)
                if args.baseline else None)
    prof = profile(p, halves)
    engines = {1: ContinuousEngine(p, _config(1)), args.threads: ContinuousEngine(p, _config(args.threads))}
    dl = _deadline()
    rows: list[dict] = []
    for half in halves:
        cs = boxes(half, args.parents)
        hs = np.full(cs.shape[0], half)
        nodes = [None] * cs.shape[0]
        modes = {"one-box": (1, lambda: _one_box(engines[1], cs, half, dl)),
                 "batched": (1, lambda: engines[1].children_upper(nodes, cs, hs, -math.inf, dl)),
                 f"batched x{args.threads}": (args.threads, lambda: engines[args.threads].children_upper(
                     nodes, cs, hs, -math.inf, dl))}
        res = {k: [math.inf, math.inf, None] for k in modes}
        for _ in range(args.repeats):
            for k, (_t, fn) in modes.items():
                w, c, v = _timed(fn)
                r = res[k]
                r[0], r[1], r[2] = min(r[0], w), min(r[1], c), v
        ref = np.array(baseline[str(half)]["values"]) if baseline else res["one-box"][2]
        if baseline:
            res = {"today": [baseline[str(half)]["wall"], baseline[str(half)]["cpu"], ref], **res}
            modes = {"today": (1, None), **modes}
        for k, (threads, _fn) in modes.items():
            wall, cpu, vals = res[k]
            same = bool(np.array_equal(np.asarray(vals), ref, equal_nan=True))
            add_row(rows, dict(half=half, mode=k, threads=threads, boxes=int(cs.shape[0]),
                               wall_s=round(wall, 4), cpu_s=round(cpu, 4),
                               ms_per_box=round(1e3 * wall / cs.shape[0], 2),
                               bounds_per_s=round(cs.shape[0] / wall, 2),
                               bounds_per_s_per_core=round(cs.shape[0] / wall / threads, 2),
                               bounds_per_cpu_s=round(cs.shape[0] / cpu, 2), same_values=same))
    m1 = machine()
    write(args, p, halves, prof, rows, baseline, m0, m1)
    return 0 if all(r["same_values"] for r in rows) else 1


def write(args, p, halves, prof, rows, baseline, m0, m1) -> None:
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
              "bounds per CPU s | vs today per core | same bounds |", "|" + "---|" * 10]
    for r in rows:
        base = next((q for q in rows if q["half"] == r["half"] and q["mode"] == modes[0]), r)
        ratio = r["bounds_per_s_per_core"] / base["bounds_per_s_per_core"]
        lines.append(f"| {r['half']:g} | {r['mode']} | {r['threads']} | {r['boxes']} | {r['ms_per_box']} | "
                     f"{r['bounds_per_s']} | {r['bounds_per_s_per_core']} | {r['bounds_per_cpu_s']} | "
                     f"{ratio:.2f} | {'yes' if r['same_values'] else 'NO'} |")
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
    lines += ["", "## Findings", ""] + FINDINGS
    write_report(args.out, "\n".join(lines), {"machine_start": m0, "machine_end": m1, "window": args.window,
                                              "n_events": p.n_events, "baseline": args.baseline,
                                              "rows": rows, "profile": prof})
    print("\n".join(lines))


#: What the profile and the kernel experiments showed (kept with the table they explain).
FINDINGS = [
    "- Where a bound's time goes: the pixel loops. In the mass-coupled bound the kernel over each event's "
    "dilated disc is 85-90 % of the bound at every half-width (discs 1.2 ms, their median 0.2 ms, the "
    "knapsack 0.01-0.1 ms, Python 0.1-0.3 ms per bound); at s = 1 it costs ~6 ns per pixel of the "
    "bounding squares (the issue's ~13 ns per update counted both bounds). The second-order bound is "
    "about half event expansion (rotation, atan2/tan and two Jacobian rows per event, ~7 ms on 30k "
    "events) and half its pixel loop; the corner maximum is 0.5-1.7 ms.",
    "- At large half-widths (blocks of 2-8 px) the kernel visits fewer, coarser cells but every event; "
    "at h <= 1.2 rad/s the engine computes both bounds (the costliest boxes, ~40-50 ms on this machine), "
    "below 0.3 rad/s only the second-order one.",
    "- Shared across a batch: only the cone tables (alpha_i and tan alpha_i per half-width, one `tan` "
    "per event per box before): ~0.3-0.5 ms of a 12-50 ms bound. The rotated bearings at a box centre "
    "differ per box (exp([w t]x) of another w), so nothing larger is shared without changing values.",
    "- Kernel experiments (not kept): the `exp` of the cut Gaussian is ~40 % of the kernel (the kernel "
    "with a cheap stand-in for it ran 1.6x faster); a vectorisable polynomial exp (Cody-Waite, degree 13, "
    "3e-16 relative to math.exp) ran 3.5x faster than math.exp in a long flat loop, but the event-pixel "
    "loops are short rows (6-8 px) that LLVM does not vectorise, and a two-stage layout (pixels gathered "
    "into buffers, values in one vector loop, then accumulated) spent more in gathering and "
    "accumulating than the fused loop saved; pruning each row to the disc's exact span (bit-identical) "
    "did not help either (branches were not the cost). So one core bounds about as fast as before; the "
    "batch's gain is its threads.",
]


if __name__ == "__main__":
    sys.exit(main())
