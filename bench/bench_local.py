"""Local-path benchmark: today's CMGD (SciPy CG, truncated kernel) against the C1-kernel
trust-region Newton ascent of :mod:`cm_bnb_ros.core.objective.smooth`, ms per window, one core.

OLD is the package at commit ``--old-commit`` (default 046c6b5): a temporary
``git worktree`` that a subprocess imports (its cwd is a temporary folder and the worktree
comes first on ``sys.path``; the subprocess checks that ``cm_bnb_ros`` comes from there).
NEW is this checkout's :func:`cm_bnb_ros.core.objective.smooth.smooth_ascent`. Both processes run
with ``NUMBA_NUM_THREADS=1``; compilation is done before anything is timed.

Windows (identical arrays for both: written once to ``.npz`` files):

* synthetic DAVIS240C windows of 5k, 15k, 50k events (``synthetic_events`` as
  bench/bench_solver.py builds them, truth (1, -2, 1.5) rad/s);
* the real windows of ``../shared/data/real`` subsampled to each size they hold, and whole;
* consecutive 10 ms windows of ``bags/sim_fast_dense.mcap`` capped at each size (decoded by
  the OLD package), truth = the mean of ``/ground_truth/twist`` over the window.

Starts: ``zero``; ``warm`` = for single windows, OLD's optimum from zero moved by 0.05 rad/s
along (1, -1, 1)/sqrt(3) (the same start for OLD and NEW); for the bag, the previous
window's estimate of the same solver (window 0 from zero; its row covers windows 1...).

NEW is the C1 cut Gaussian's ascent. (The APPROXIMATE ``mode="blurred"`` that earlier runs
reported beside it left the package in issue 22; the blurred rows of
``bench/results/local.md`` are from those runs, and a new run writes none.)

Timings are medians over repeats (``--repeats`` NEW, ``--old-repeats`` OLD; a bag sequence
is repeated as a whole) because the machine's cores are shared. Contrasts reported at each
omega: ``C1`` (the C1 cut Gaussian's contrast, NEW's objective) and ``Ctr`` (the truncated
Gaussian's, OLD's objective), both sigma = 1 px.

Run:  .venv/bin/python bench/bench_local.py [--sizes 5000,15000,50000] [--bag-windows 10]
Writes ``bench/results/local.md`` and ``bench/results/local.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["NUMBA_NUM_THREADS"] = "1"

import numpy as np  # noqa: E402

# Neither imports the package: the OLD runner imports its own tree's.
from _harness import REPO, cpu_model, machine, parser, use_this_tree, write_report  # noqa: E402
from _windows import DEG, REAL_R_MAX, SYN_TRUTH, real_events, real_problem, synthetic_window  # noqa: E402

PERTURB = 0.05 * np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)  # rad/s
BAG_R_MAX = 8.0


# ----------------------------------------------------------------------------- windows
def _save(path: Path, p, truth, r_max: float, label: str, **extra) -> dict:
    cam = p.camera
    np.savez(path, bearings=p.bearings, t=p.t, cam=np.array([cam.fx, cam.fy, cam.cx, cam.cy]),
             size=np.array([cam.width, cam.height]), n_total=p.n_total,
             truth=np.full(3, np.nan) if truth is None else np.asarray(truth, float))
    return {"file": str(path), "label": label, "n": int(p.n_events), "r_max": float(r_max),
            "truth": None if truth is None else [float(v) for v in truth], **extra}


def _load(path: str, problem_cls, camera_cls):
    d = np.load(path)
    cam = camera_cls(*[float(v) for v in d["cam"]], int(d["size"][0]), int(d["size"][1]))
    return problem_cls(camera=cam, bearings=np.ascontiguousarray(d["bearings"]),
                       t=np.ascontiguousarray(d["t"]), n_total=int(d["n_total"]))


def static_windows(sizes: list[int], out: Path) -> list[dict]:
    """Synthetic and real windows (this checkout's Problem; arrays saved to ``out``)."""
    wins = []
    for n in sizes:
        p = synthetic_window(n, n)
        wins.append(_save(out / f"syn_{n}.npz", p, SYN_TRUTH, 500 * DEG, "synthetic"))
    for name, r_max in REAL_R_MAX.items():
        d = real_events(name)
        if d is None:
            continue
        for n in [s for s in sizes if s < len(d)] + [len(d)]:
            wins.append(_save(out / f"{name}_{n}.npz", real_problem(d, max_events=n), None, r_max, name))
    return wins


# ----------------------------------------------------------------------------- OLD side
def _old_import(worktree: str):
    sys.path.insert(0, worktree)
    import cm_bnb_ros

    if not Path(cm_bnb_ros.__file__).resolve().is_relative_to(Path(worktree).resolve()):
        raise SystemExit(f"OLD runner imported {cm_bnb_ros.__file__}, not the worktree {worktree}")
    # the OLD tree's module paths (046c6b5: core/ before its rooms), not this checkout's
    from cm_bnb_ros.core.camera import CameraModel
    from cm_bnb_ros.core.local import solve_local
    from cm_bnb_ros.core.problem import Problem

    return CameraModel, Problem, solve_local


def _old_dump_bag(bag: str, n_windows: int, sizes: list[int], out: Path) -> list[dict]:
    """Consecutive 10 ms windows of ``bag`` (decoded by the OLD package), one list per size."""
    # the OLD tree's module paths (046c6b5), as in _old_import
    from cm_bnb_ros.core.problem import Problem
    from cm_bnb_ros.io.bags import open_bag, read_events
    from cm_bnb_ros.io.groundtruth import AngularVelocityTrack
    from cm_bnb_ros.tools.estimate import _bag_camera

    events, _ = read_events(bag)
    with open_bag(bag) as b:
        cam, _ = _bag_camera(b, None)
        tw = [(int(m.message.header.stamp.sec) * 10**9 + int(m.message.header.stamp.nanosec),
               [m.message.twist.angular.x, m.message.twist.angular.y, m.message.twist.angular.z])
              for m in b.messages(["/ground_truth/twist"])]
    track = AngularVelocityTrack.from_samples(np.array([s for s, _ in tw], np.int64),
                                              np.array([w for _, w in tw], np.float64))
    order = np.argsort(events.t, kind="stable")
    t_ns, x, y = events.t[order], events.x[order].astype(np.int64), events.y[order].astype(np.int64)
    d = 10_000_000
    seqs = []
    for n in sizes:
        wins = []
        for k in range(n_windows):
            s = int(t_ns[0]) + k * d
            sel = (t_ns >= s) & (t_ns < s + d)
            if sel.sum() < 100:
                break
            p = Problem.from_events((t_ns[sel] - s) / 1e9, x[sel], y[sel], cam, t0=0.0,
                                    max_events=n, seed=k)
            wins.append(_save(out / f"bag_{n}_{k}.npz", p, track.mean_over(s, s + d - 1), BAG_R_MAX,
                              Path(bag).stem, window=k))
        seqs.append(wins)
    return seqs


def _timed(fn, repeats: int):
    """(last result, [(wall s, process CPU s)] per repeat)."""
    secs, res = [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = fn()
        secs.append((time.perf_counter() - t0, time.process_time() - c0))
    return res, secs


def _ms(secs) -> dict:
    return {"ms": [1e3 * w for w, _ in secs], "cpu_ms": [1e3 * c for _, c in secs]}


def _old_record(r, secs) -> dict:
    return {"omega": [float(v) for v in r.omega], **_ms(secs),
            "evaluations": int(r.bound_evaluations), "iterations": int(r.iterations),
            "status": str(r.status), "message": str(r.extra.get("message", ""))}


def old_runner(task_file: str, out_file: str) -> None:
    """Entry of the OLD subprocess: solve the listed windows with the old solve_local."""
    task = json.loads(Path(task_file).read_text())
    CameraModel, Problem, solve_local = _old_import(task["worktree"])
    if task.get("dump_bag"):
        seqs = _old_dump_bag(task["dump_bag"], task["bag_windows"], task["bag_sizes"], Path(task["dir"]))
        Path(out_file).write_text(json.dumps(seqs))
        return
    if task.get("contrasts"):  # the truncated Gaussian's contrast (OLD objective) at given omegas
        from cm_bnb_ros.core.images import continuous_contrast  # the OLD tree's path

        out = [[continuous_contrast(_load(f, Problem, CameraModel), w) for w in oms]
               for f, oms in task["contrasts"]]
        Path(out_file).write_text(json.dumps(out))
        return
    from cm_bnb_ros.core.local import warm_up

    warm_up()
    method, rep = task["method"], task["repeats"]
    res = {"static": [], "sequences": []}
    for w in task["static"]:
        p = _load(w["file"], Problem, CameraModel)
        r0, s0 = _timed(lambda: solve_local(p, method, r_max=w["r_max"]), rep)
        start = np.asarray(r0.omega) + PERTURB
        r1, s1 = _timed(lambda: solve_local(p, method, start=start, r_max=w["r_max"]), rep)
        res["static"].append({"zero": _old_record(r0, s0), "warm": {**_old_record(r1, s1),
                                                                    "start": start.tolist()}})
        print(f"  OLD {w['label']} {w['n']}: {np.median(s0) * 1e3:.0f} / {np.median(s1) * 1e3:.0f} ms",
              file=sys.stderr, flush=True)
    for seq in task["sequences"]:
        ps = [_load(w["file"], Problem, CameraModel) for w in seq]
        zero = [_old_record(*_timed(lambda: solve_local(p, method, r_max=w["r_max"]), 1))
                for p, w in zip(ps, seq)]
        warm, prev = [], None
        for p, w in zip(ps, seq):
            r, s = _timed(lambda: solve_local(p, method, start=prev, r_max=w["r_max"]), 1)
            warm.append({**_old_record(r, s), "start": None if prev is None else [float(v) for v in prev]})
            prev = r.omega
        res["sequences"].append({"zero": zero, "warm": warm})
        print(f"  OLD sequence {seq[0]['n']} done", file=sys.stderr, flush=True)
    Path(out_file).write_text(json.dumps(res))


def run_old(worktree: Path, tmp: Path, task: dict) -> object:
    tf, of = tmp / f"task_{len(list(tmp.glob('task_*')))}.json", tmp / "old_out.json"
    tf.write_text(json.dumps({**task, "worktree": str(worktree), "dir": str(tmp)}))
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "CM_BNB_NUMBA_CACHE_DIR": str(tmp / "numba_old"),
           "NUMBA_CACHE_DIR": str(tmp / "numba_old"), "PYTHONPATH": str(worktree)}
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--old-runner", str(tf), str(of)],
                   cwd=tmp, env=env, check=True)
    return json.loads(of.read_text())


# ----------------------------------------------------------------------------- NEW side
def _new_record(r, secs) -> dict:
    return {"omega": [float(v) for v in r["omega"]], **_ms(secs),
            "evaluations": r["evaluations"], "hessian_evaluations": r["hessian_evaluations"],
            "presolve_evaluations": r["presolve_evaluations"], "iterations": r["iterations"],
            "converged": r["converged"], "message": r["message"]}


def run_new(static: list[dict], seqs: list[list[dict]], old: dict | None, method: str,
            rep: int) -> dict:
    """NEW runs: every window from zero and from the warm start, ``rep`` times."""
    from cm_bnb_ros.core.model.camera import CameraModel
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.core.objective.smooth import smooth_ascent, warm_up

    warm_up()
    res: dict = {"static": [], "sequences": []}

    def solve(p, start, w):
        r, secs = _timed(lambda: smooth_ascent(p, start, method=method, r_max=w["r_max"]), 1)
        return r, secs[0]

    for i, w in enumerate(static):
        p = _load(w["file"], Problem, CameraModel)
        got: dict = {"zero": [], "warm": []}
        start = None
        for _ in range(rep):
            got["zero"].append(solve(p, None, w))
            start = (np.asarray(old["static"][i]["warm"]["start"]) if old
                     else np.asarray(got["zero"][0][0]["omega"]) + PERTURB)
            got["warm"].append(solve(p, start, w))
        rec = {k: _new_record(got[k][-1][0], [s for _, s in got[k]]) for k in ("zero", "warm")}
        rec["warm"]["start"] = start.tolist()
        res["static"].append(rec)
    for seq in seqs:
        ps = [_load(w["file"], Problem, CameraModel) for w in seq]
        zero: list[list] = [[] for _ in seq]
        warm: list[list] = [[] for _ in seq]
        for _ in range(rep):
            prev = None
            for k, (p, w) in enumerate(zip(ps, seq)):
                zero[k].append(solve(p, None, w))
                warm[k].append(solve(p, prev, w))
                prev = warm[k][-1][0]["omega"]
        res["sequences"].append({
            key: [_new_record(runs[-1][0], [s for _, s in runs]) for runs in d]
            for key, d in (("zero", zero), ("warm", warm))})
    return res


# ----------------------------------------------------------------------------- report
_CTR: dict = {}  # (file, omega) -> the truncated Gaussian's contrast, computed by the OLD package


def old_contrasts(worktree: Path, tmp: Path, results: list[dict]) -> None:
    """Fill :data:`_CTR` for every omega of ``results`` (one OLD subprocess call)."""
    want: dict = {}

    def walk(x):
        if isinstance(x, dict):
            if "file" in x and "omegas" in x:
                want.setdefault(x["file"], set()).update(tuple(o) for o in x["omegas"])
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(results)
    items = [(f, sorted(oms)) for f, oms in want.items()]
    vals = run_old(worktree, tmp, {"contrasts": [[f, [list(o) for o in oms]] for f, oms in items]})
    for (f, oms), vs in zip(items, vals):
        for o, v in zip(oms, vs):
            _CTR[f, o] = v


def contrasts(w: dict, omegas: list) -> list[tuple[float, float | None]]:
    """(C1, Ctr) at each omega: C1 by this checkout's smooth_objective, Ctr from :data:`_CTR`."""
    from cm_bnb_ros.core.model.camera import CameraModel
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.core.objective.smooth import smooth_objective

    p = _load(w["file"], Problem, CameraModel)
    return [(smooth_objective(p, o), _CTR.get((w["file"], tuple(o)))) for o in omegas]


def omegas_to_score(static: list[dict], seqs: list[list[dict]], runs: list[dict]) -> list[dict]:
    """``{"file", "omegas"}`` of every window and every solver's omegas in ``runs``."""
    out = []
    for i, w in enumerate(static):
        out.append({"file": w["file"], "omegas": [r["static"][i][k]["omega"] for r in runs
                                                  for k in ("zero", "warm")]})
    for j, seq in enumerate(seqs):
        for k, w in enumerate(seq):
            out.append({"file": w["file"], "omegas": [r["sequences"][j][key][k]["omega"] for r in runs
                                                      for key in ("zero", "warm")]})
    return out


def _err(w: dict, om) -> float | None:
    return None if w["truth"] is None else float(np.linalg.norm(np.subtract(om, w["truth"])) / DEG)


def rows_static(static: list[dict], new: dict, old: dict | None) -> list[dict]:
    rows = []
    for i, w in enumerate(static):
        for start in ("zero", "warm"):
            nr = new["static"][i][start]
            orr = old["static"][i][start] if old else None
            oms = [nr["omega"]] + ([orr["omega"]] if orr else [])
            cs = contrasts(w, oms)
            rows.append({
                "window": w["label"], "n": w["n"], "start": start,
                "old_ms": float(np.median(orr["ms"])) if orr else None,
                "old_cpu_ms": float(np.median(orr["cpu_ms"])) if orr else None,
                "old_evals": orr["evaluations"] if orr else None,
                "new_ms": float(np.median(nr["ms"])), "new_ms_min": float(min(nr["ms"])),
                "new_cpu_ms": float(np.median(nr["cpu_ms"])),
                "new_evals": nr["evaluations"],
                "new_hess": nr["hessian_evaluations"], "new_pre": nr["presolve_evaluations"],
                "new_converged": nr["converged"],
                "d_omega_deg": (float(np.linalg.norm(np.subtract(nr["omega"], orr["omega"])) / DEG)
                                if orr else None),
                "c1_new": cs[0][0], "ctr_new": cs[0][1],
                "c1_old": cs[1][0] if orr else None, "ctr_old": cs[1][1] if orr else None,
                "err_new_deg": _err(w, nr["omega"]), "err_old_deg": _err(w, orr["omega"]) if orr else None,
                "omega_new": nr["omega"], "omega_old": orr["omega"] if orr else None})
    return rows


def rows_seq(seqs: list[list[dict]], new: dict, old: dict | None) -> list[dict]:
    rows = []
    for j, seq in enumerate(seqs):
        for start in ("zero", "warm"):
            ks = range(1, len(seq)) if start == "warm" else range(len(seq))
            nr = [new["sequences"][j][start][k] for k in ks]
            orr = [old["sequences"][j][start][k] for k in ks] if old else None
            d = [float(np.linalg.norm(np.subtract(a["omega"], b["omega"])) / DEG)
                 for a, b in zip(nr, orr)] if orr else None
            c1n, c1o = [], []
            for k, a in zip(ks, nr):
                omegas = [a["omega"]] + ([orr[k - ks[0]]["omega"]] if orr else [])
                cs = contrasts(seq[k], omegas)
                c1n.append(cs[0][0])
                if orr:
                    c1o.append(cs[1][0])
            rows.append({
                "window": f"{seq[0]['label']} x{len(list(ks))}", "n": seq[0]["n"], "start": start,
                "old_ms": float(np.median([np.median(r["ms"]) for r in orr])) if orr else None,
                "old_cpu_ms": float(np.median([np.median(r["cpu_ms"]) for r in orr])) if orr else None,
                "old_ms_max": float(max(np.median(r["ms"]) for r in orr)) if orr else None,
                "old_evals": float(np.mean([r["evaluations"] for r in orr])) if orr else None,
                "new_ms": float(np.median([np.median(r["ms"]) for r in nr])),
                "new_ms_min": float(np.median([min(r["ms"]) for r in nr])),
                "new_cpu_ms": float(np.median([np.median(r["cpu_ms"]) for r in nr])),
                "new_ms_max": float(max(np.median(r["ms"]) for r in nr)),
                "new_evals": float(np.mean([r["evaluations"] for r in nr])),
                "new_hess": float(np.mean([r["hessian_evaluations"] for r in nr])),
                "new_pre": float(np.mean([r["presolve_evaluations"] for r in nr])),
                "new_converged": all(r["converged"] for r in nr),
                "d_omega_deg": float(np.median(d)) if d else None,
                "d_omega_deg_max": float(max(d)) if d else None,
                "c1_new_minus_old_rel_median": (
                    float(np.median([(a - b) / abs(b) for a, b in zip(c1n, c1o)])) if orr else None),
                "err_new_deg": float(np.mean([_err(seq[k], a["omega"]) for k, a in zip(ks, nr)])),
                "err_old_deg": (float(np.mean([_err(seq[k], a["omega"]) for k, a in zip(ks, orr)]))
                                if orr else None)})
    return rows


def _f(v, fmt: str = "{:.1f}") -> str:
    return "-" if v is None else fmt.format(v)


def markdown(rows_s: list[dict], rows_q: list[dict], meta: dict) -> str:
    out = ["# Local path: OLD solve_local (CG, truncated kernel) vs NEW smooth_ascent (C1 kernel, Newton)",
           "", meta["text"], "",
           "## Single windows", "",
           "| window | N | start | OLD ms (CPU) | OLD evals | NEW ms (CPU) | NEW evals (Hessian; presolve) | "
           "speed-up | "
           "abs(w_new - w_old) deg/s | C1 at w_old / w_new | Ctr at w_old / w_new | "
           "err old / new deg/s |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows_s:
        sp = r["old_ms"] / r["new_ms"] if r["old_ms"] else None
        conv = "" if r["new_converged"] else " (not converged)"
        out.append(
            f"| {r['window']} | {r['n']} | {r['start']} | {_f(r['old_ms'], '{:.0f}')} "
            f"({_f(r['old_cpu_ms'], '{:.0f}')}) | {_f(r['old_evals'], '{}')} | "
            f"{r['new_ms']:.1f} ({r['new_cpu_ms']:.1f}) | "
            f"{r['new_evals']} ({r['new_hess']}; {r['new_pre']}){conv} | "
            f"{_f(sp, '{:.0f}x')} | "
            f"{_f(r['d_omega_deg'], '{:.3f}')} | {_f(r['c1_old'], '{:.6g}')} / {r['c1_new']:.6g} | "
            f"{_f(r['ctr_old'], '{:.6g}')} / {_f(r['ctr_new'], '{:.6g}')} | "
            f"{_f(r['err_old_deg'], '{:.2f}')} / "
            f"{_f(r['err_new_deg'], '{:.2f}')} |")
    if rows_q:
        out += ["", "## Consecutive 10 ms windows of a bag (warm = previous window's estimate)", "",
                "| windows | N cap | start | OLD ms median (max; CPU) | OLD evals mean | "
                "NEW ms median (max; CPU) | "
                "NEW evals mean (Hessian; presolve) | abs(w_new - w_old) deg/s median (max) | "
                "C1(w_new) - C1(w_old), relative, median | mean err old / new deg/s |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows_q:
            out.append(
                f"| {r['window']} | {r['n']} | {r['start']} | {_f(r['old_ms'], '{:.0f}')} "
                f"({_f(r['old_ms_max'], '{:.0f}')}; {_f(r['old_cpu_ms'], '{:.0f}')}) | "
                f"{_f(r['old_evals'])} | {r['new_ms']:.1f} ({r['new_ms_max']:.1f}; {r['new_cpu_ms']:.1f}) | "
                f"{r['new_evals']:.1f} ({r['new_hess']:.1f}; {r['new_pre']:.1f}) | "
                f"{_f(r['d_omega_deg'], '{:.3f}')} ({_f(r['d_omega_deg_max'], '{:.3f}')}) | "
                f"{_f(r['c1_new_minus_old_rel_median'], '{:.2e}')} | {_f(r['err_old_deg'], '{:.2f}')} / "
                f"{r['err_new_deg']:.2f} |")
    out += ["", "## Targets (issue 9; ms per window, one core)", ""] + meta["targets"]
    return "\n".join(out) + "\n"


def targets(rows_s: list[dict], rows_q: list[dict]) -> list[str]:
    lines = []
    for key, name in (("new_ms", "NEW exact"),):
        for n, lim in ((15000, 10.0), (50000, 30.0)):
            for start, mult in (("warm", 1), ("zero", 3)):
                rows = [r for r in rows_s + rows_q if r["start"] == start and r["n"] == n and key in r]
                if rows:
                    got = [r[key] for r in rows]
                    cpu = [r[key.replace("_ms", "_cpu_ms")] for r in rows]
                    met, met_cpu = sum(v <= lim * mult for v in got), sum(v <= lim * mult for v in cpu)
                    lines.append(f"- {name}, {n // 1000}k events, {start}: target <= {lim * mult:g} ms; "
                                 f"wall medians {min(got):.1f}-{max(got):.1f} ms, {met} of {len(got)} rows "
                                 f"within ({'MET' if met == len(got) else 'MISSED'}); CPU medians "
                                 f"{min(cpu):.1f}-{max(cpu):.1f} ms, {met_cpu} of {len(cpu)} within "
                                 f"({'MET' if met_cpu == len(cpu) else 'MISSED'})")
    return lines


def local_machine() -> dict:
    """The machine as this report gives it: ``nproc``, ``cpu`` (the model name), ``python``,
    ``loadavg``."""
    m = machine()
    return {"nproc": m["nproc"], "cpu": cpu_model("unknown"), "python": m["python"], "loadavg": m["load"]}


def main() -> int:
    ap = parser(__doc__, "local")
    ap.add_argument("--sizes", default="5000,15000,50000")
    ap.add_argument("--method", choices=("gd", "rw"), default="gd")
    ap.add_argument("--repeats", type=int, default=7, help="NEW repeats per window (median)")
    ap.add_argument("--old-repeats", type=int, default=3, help="OLD repeats per single window")
    ap.add_argument("--bag", default=str(REPO / "bags" / "sim_fast_dense.mcap"))
    ap.add_argument("--bag-windows", type=int, default=10)
    ap.add_argument("--bag-sizes", default="15000,50000")
    ap.add_argument("--old-commit", default="046c6b5")
    ap.add_argument("--no-old", action="store_true", help="skip OLD's solves (NEW alone)")
    ap.add_argument("--old-runner", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.old_runner:
        old_runner(*args.old_runner)
        return 0
    use_this_tree()
    sizes = [int(s) for s in args.sizes.split(",")]
    bag_sizes = [int(s) for s in args.bag_sizes.split(",")] if args.bag_sizes else []
    m0 = local_machine()
    tmp = Path(tempfile.mkdtemp(prefix="bench_local_"))
    wt = tmp / "old"
    have_wt = False
    t_start = time.time()
    try:
        static = static_windows(sizes, tmp)
        old, seqs = None, []
        # the OLD package also decodes the bag and scores the truncated Gaussian's contrast
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(wt), args.old_commit],
                       check=True, capture_output=True)
        have_wt = True
        if bag_sizes:
            seqs = run_old(wt, tmp, {"dump_bag": args.bag, "bag_windows": args.bag_windows,
                                     "bag_sizes": bag_sizes})
        if not args.no_old:
            print("OLD ...", file=sys.stderr, flush=True)
            old = run_old(wt, tmp, {"method": args.method, "repeats": args.old_repeats,
                                    "static": static, "sequences": seqs})
        print("NEW ...", file=sys.stderr, flush=True)
        new = run_new(static, seqs, old, args.method, args.repeats)
        if have_wt:
            old_contrasts(wt, tmp, omegas_to_score(static, seqs, [r for r in (new, old) if r]))
        rs, rq = rows_static(static, new, old), rows_seq(seqs, new, old)
    finally:
        if have_wt:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(wt)],
                           check=False, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
    m1 = local_machine()
    text = (f"Measured {time.strftime('%Y-%m-%d %H:%M')} by `.venv/bin/python bench/bench_local.py"
            f"{' ' + ' '.join(sys.argv[1:]) if sys.argv[1:] else ''}` "
            f"({time.time() - t_start:.0f} s): "
            f"{m0['cpu']}, nproc {m0['nproc']} (shared with other work: load average "
            f"{m0['loadavg'][0]:.1f} at the start, {m1['loadavg'][0]:.1f} at the end), "
            f"python {m0['python']}, "
            f"NUMBA_NUM_THREADS=1 in both processes. Method {args.method}, sigma 1 px. OLD = "
            f"`solve_local` at {args.old_commit} (SciPy CG, Gaussian truncated at 3 sigma, gtol 1e-6), "
            f"NEW = `smooth_ascent` (C1 cut Gaussian, trust-region saddle-free Newton, xtol 1e-6 rad/s; "
            "from zero it presolves on 2000 of the events, the presolve's evaluations are counted "
            "apart). "
            f"ms = median of {args.repeats} (NEW) / {args.old_repeats} (OLD, single windows; 1 for the bag) "
            "repeats, in one run, wall clock, with the process CPU time beside it in brackets (less "
            "sensitive to the other work on the shared cores); evaluations = objective(+gradient) "
            "kernel calls (OLD: "
            "`bound_evaluations`). warm start: OLD's optimum + 0.05 rad/s (single windows) or the previous "
            "window's estimate (bag). err = abs(w - truth) (synthetic: the simulated omega; bag: the mean "
            "ground-truth twist over the window).")
    meta = {"text": text, "targets": targets(rs, rq)}
    md = markdown(rs, rq, meta)
    print(md)
    write_report(args.out, md, {"machine": m0, "machine_end": m1, "args": vars(args), "static": rs,
                                "sequences": rq, "targets": meta["targets"]})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
