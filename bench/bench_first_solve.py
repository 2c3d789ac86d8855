#!/usr/bin/env python3
"""The node's first solve per window, timed in one process on a bag's windows.

The windows are cut as the node cuts them (``WindowCutter`` with the shipped YAML's
``window_s``, ``max_events`` cap and ``seed``; the unfinished last window is left out, the
node never publishes it), and solved one after another with the node's first-solve
settings (``config_from_values`` of the YAML: ``SolveSettings`` of method ``gd``, its
``max_evaluations``, ``time_limit_s``, ``t_ref``, the covariance on) by
:func:`~cm_bnb_ros.pipeline.solving.solve_job`, each started where the pool's warm start
says (:class:`~cm_bnb_ros.pipeline.warm_start.WarmStart` of the estimates before it; a
tree without it: the previous estimate; the first window from zero), after
:func:`~cm_bnb_ros.pipeline.solving.warm_up` and one untimed pass over the windows.
``NUMBA_NUM_THREADS=1`` (the YAML's ``numba_threads``).

Per window the wall time (``time.perf_counter``) and the process CPU time
(``time.process_time``: less sensitive to other work on shared cores) of the median of
``--repeats`` passes; printed: median, p95 and max over the windows, and the parts of one
window's solve (the ascent's evaluations: with / without the Hessian; the covariance).
With ``--parts`` the pieces are also timed apart on every window: the problem, the
ascent (``solve_local``), and the covariance computed from scratch
(``curvature_covariance`` without the ascent's terms). With ``--search`` also the YAML's
global search (``global_method``, ``global_time_limit_s``, seeded with the first estimate,
as the node's low-priority worker runs it; one pass): its wall time and how far it ran
past its limit. With ``--kernels`` one more pass with the smooth objective's kernels
wrapped in timers: their calls and time per window (what dominates the first solve).
With ``--accuracy`` (no timing) one chained pass over each of ``--accuracy-bags``
(default ``sim_slow_dense`` and ``sim_fast_dense``): the mean and median error of the first
solves against the bag's ground truth (``cm-bnb evaluate``'s: the mean of
``/ground_truth/twist`` over each window, deg/s), and the mean of ``e^T C^-1 e`` (``e`` that
error, ``C`` the window's covariance; 3 for a calibrated one) with the windows that have one.

With ``--sizes 15000,50000`` (no other timing) the warm local solve alone, issue 23's
target (<= 10 ms on 15k events, <= 30 ms on 50k; one core, in process):
:func:`~cm_bnb_ros.core.local.solve_local` with the YAML's first-solve settings (method,
``max_evaluations``, ``time_limit_s``, ``r_max``, ``t_ref``) and the pipeline's
``LOCAL_XTOL``, no covariance, on windows of each size: the real windows of
``../shared/data/real`` uniformly subsampled to it (seed 0; those that hold it) and the
synthetic DAVIS240C window of that many events, each started at its own optimum (from
zero, xtol 1e-8) moved by 0.05 rad/s along (1, -1, 1)/sqrt(3) (bench_local.py's warm
start); and ``sim_fast_dense``'s 10 ms windows capped at that size, chained as the node
chains them (``WarmStart``; the first from zero, not counted). Per
solve the minimum and the median over ``--repeats`` of the CPU time (``process_time``)
and the wall time, with the evaluations (those with the Hessian); the end points are
written to ``--omega-out`` (``.npz``) so two trees' runs can be compared.

Usage::

    .venv/bin/python bench/bench_first_solve.py [--bag bags/sim_slow_dense.mcap]
        [--windows 60] [--repeats 5] [--parts] [--search] [--kernels] [--accuracy]
        [--sizes 15000,50000 [--omega-out FILE.npz]]
"""

from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from _harness import machine, parser, use_this_tree  # noqa: E402

REPO = use_this_tree()

try:  # the pool's warm start of the tree measured
    from cm_bnb_ros.pipeline.warm_start import WarmStart  # noqa: E402
except ImportError:  # a tree before it: every window started from the latest estimate
    class WarmStart:  # type: ignore[no-redef]
        """The latest estimate (the rule of the trees before ``pipeline/warm_start.py``)."""

        def __init__(self, latest=None):
            self.latest = latest

        def with_estimate(self, _index, omega):
            return WarmStart(tuple(float(v) for v in omega))

        def start_for(self, _index, _r_max=None):
            return self.latest


def load(bag: str, config: str, n_windows: int | None):
    """``(settings, camera, jobs)`` of the node's first solve on ``bag``'s windows."""
    import yaml

    from cm_bnb_ros.io.bags import read_events
    from cm_bnb_ros.node.params import config_from_values
    from cm_bnb_ros.pipeline.jobs import WindowJob
    from cm_bnb_ros.pipeline.windows import WindowCutter

    values = yaml.safe_load(Path(config).read_text())["rotation_estimator"]["ros__parameters"]
    cfg = config_from_values(values, cores=2)
    global SEARCH
    SEARCH = cfg.global_search
    ev = read_events(bag, cfg.events_topic)[0]
    cutter = WindowCutter(cfg.window_s, max_events=cfg.max_events or None, seed=cfg.seed)
    wins = [w for w in cutter.push(ev, "") if w.n_events > 0]
    if n_windows:
        wins = wins[:n_windows]
    jobs = [WindowJob.from_window(w, cfg.camera) for w in wins]
    return cfg.solver, cfg.camera, jobs, [w.n_total for w in wins]


def one_pass(settings, camera, jobs) -> tuple[list[float], list[float], list]:
    """Solve every job in order, chained; (wall s, CPU s, result) per job."""
    from cm_bnb_ros.pipeline.solving import solve_job

    wall, cpu, out = [], [], []
    chain = WarmStart()
    for job in jobs:
        init = chain.start_for(job.index, settings.r_max)
        c0, t0 = time.process_time(), time.perf_counter()
        res = solve_job(settings, camera, job, init)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        out.append(res)
        if res.ok:
            chain = chain.with_estimate(job.index, res.omega)
    return wall, cpu, out


def stats(xs: list[float]) -> str:
    a = np.asarray(xs) * 1e3
    return (f"median {np.median(a):.2f} ms, p95 {np.percentile(a, 95):.2f} ms, "
            f"max {a.max():.2f} ms")


def parts(settings, camera, jobs, results) -> None:
    """Time the problem, the ascent and the covariance from scratch, apart (medians)."""
    from cm_bnb_ros.core.local import LocalConfig, solve_local
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.pipeline import solving

    curvature_covariance = solving.curvature_covariance
    t_prob, t_loc, t_cov = [], [], []
    cfg = LocalConfig(method=settings.method, r_max=settings.r_max,
                      max_iterations=int(settings.max_evaluations),
                      time_limit=settings.time_limit_s,
                      xtol=getattr(solving, "LOCAL_XTOL", 1e-6))  # the tree's first solve
    chain = WarmStart()
    for job, res in zip(jobs, results):
        init = chain.start_for(job.index, settings.r_max)
        t0 = time.perf_counter()
        p = Problem.from_events(job.t, job.x, job.y, camera, t0=0.0, t_ref=settings.t_ref)
        t1 = time.perf_counter()
        loc = solve_local(p, cfg, start=None if init is None else np.asarray(init))
        t2 = time.perf_counter()
        curvature_covariance(p, loc.omega)
        t3 = time.perf_counter()
        t_prob.append(t1 - t0)
        t_loc.append(t2 - t1)
        t_cov.append(t3 - t2)
        chain = chain.with_estimate(job.index, res.omega) if res.ok else chain
    print(f"  problem:                        {stats(t_prob)}")
    print(f"  solve_local (ascent):           {stats(t_loc)}")
    print(f"  covariance from scratch:        {stats(t_cov)}")


SEARCH = None  # the YAML's global search settings (set by load)


def searches(camera, jobs, results) -> None:
    """Time the global search of every window, seeded with its first estimate."""
    from cm_bnb_ros.pipeline.solving import solve_job, warm_up

    if SEARCH is None:
        print("  (the YAML runs no global search)")
        return
    warm_up(SEARCH, camera)
    wall, over, statuses = [], [], []
    for job, res in zip(jobs, results):
        t0 = time.perf_counter()
        r = solve_job(SEARCH, camera, job, tuple(float(v) for v in res.omega))
        wall.append(time.perf_counter() - t0)
        over.append(r.seconds - SEARCH.time_limit_s)
        statuses.append(str(r.status))
    print(f"  global search {SEARCH.method}, limit {SEARCH.time_limit_s * 1e3:g} ms: wall "
          f"{stats(wall)}; solver past its limit: {stats(over)}; statuses "
          f"{ {k: statuses.count(k) for k in sorted(set(statuses))} }")


def kernels(settings, camera, jobs) -> None:
    """One more pass with the smooth kernels timed: calls and ms per window of each."""
    from cm_bnb_ros.core.objective import _smooth_kernels

    try:
        from cm_bnb_ros.core.objective import _smooth_hessian
    except ImportError:
        print("  (--kernels needs the grouped covariance kernels of core/objective/_smooth_hessian.py)")
        return
    names = [(_smooth_hessian, "_value_grad_hess", "evaluation with the Hessian"),
             (_smooth_kernels, "_value_grad", "evaluation without (chord step)"),
             (_smooth_hessian, "_group_grad_hess", "covariance terms (2 subsets)")]
    took = {label: [0, 0.0] for _m, _n, label in names}
    orig = {}
    for mod, name, label in names:
        orig[(mod, name)] = fn = getattr(mod, name)

        def timed(*args, _fn=fn, _label=label):
            t0 = time.perf_counter()
            out = _fn(*args)
            took[_label][0] += 1
            took[_label][1] += time.perf_counter() - t0
            return out
        setattr(mod, name, timed)
    try:
        t0 = time.perf_counter()
        one_pass(settings, camera, jobs)
        total = time.perf_counter() - t0
    finally:
        for (mod, name), fn in orig.items():
            setattr(mod, name, fn)
    n = len(jobs)
    for label, (calls, sec) in took.items():
        print(f"  {label:32s} {calls / n:4.2f} calls, {1e3 * sec / n:5.2f} ms per window "
              f"({1e3 * sec / max(calls, 1):.2f} ms each)")
    rest = total - sum(sec for _c, sec in took.values())
    print(f"  {'the rest (Python, problem, ...)':32s} {1e3 * rest / n:5.2f} ms per window")


def accuracy(bags: list[str], config: str) -> None:
    """Error of the chained first solves against each bag's ground truth, and the covariance's
    calibration (mean ``e^T C^-1 e``); prints one line per bag."""
    from cm_bnb_ros.pipeline.solving import warm_up
    from cm_bnb_ros.tools.evaluate import load_ground_truth

    for bag in bags:
        settings, camera, jobs, _totals = load(bag, config, None)
        warm_up(settings, camera)
        _wall, _cpu, results = one_pass(settings, camera, jobs)
        track = load_ground_truth(bag, "twist").track
        err, m2, n_cov, n_bad = [], [], 0, 0
        for job, r in zip(jobs, results):
            if not r.ok:
                n_bad += 1
                continue
            e = np.asarray(r.omega, np.float64) - track.mean_over(job.start_ns, job.end_ns)
            err.append(float(np.degrees(np.linalg.norm(e))))
            if r.covariance is not None:
                n_cov += 1
                m2.append(float(e @ np.linalg.solve(np.asarray(r.covariance, np.float64), e)))
        ev = [r.bound_evaluations for r in results if r.ok]
        print(f"{Path(bag).name}: {len(jobs)} windows ({n_bad} unsolved); error of the first "
              f"solve mean {np.mean(err):.4f} deg/s, median {np.median(err):.4f}, max "
              f"{np.max(err):.3f}; covariance on {n_cov}, mean e'C^-1 e {np.mean(m2):.3f}; "
              f"evaluations per window mean {np.mean(ev):.2f}")


def warm_sizes(sizes: list[int], config: str, repeats: int, omega_out: str | None) -> None:
    """The warm local solve on windows of each size (see the module docstring): one line
    per window or chain."""
    import tempfile

    import yaml

    from _windows import REAL, real_events, real_problem, synthetic_window
    from cm_bnb_ros.core.local import LocalConfig, solve_local
    from cm_bnb_ros.core.local import warm_up as local_warm_up
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.pipeline import solving

    settings, camera, _jobs, _t = load(str(REPO / "bags" / "sim_slow_dense.mcap"), config, 1)
    xtol = getattr(solving, "LOCAL_XTOL", 1e-6)
    cfg = LocalConfig(method=settings.method, r_max=settings.r_max,
                      max_iterations=int(settings.max_evaluations),
                      time_limit=settings.time_limit_s, xtol=xtol)
    local_warm_up()
    perturb = 0.05 * np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)
    cases = []
    for n in sizes:
        for name in REAL:
            d = real_events(name)
            if d is not None and len(d) >= n:
                cases.append((f"{name} {n // 1000}k", [real_problem(d, max_events=n, t_ref=settings.t_ref)],
                              False))
        cases.append((f"synthetic {n // 1000}k", [synthetic_window(n, 0, t_ref=settings.t_ref)], False))
        values = yaml.safe_load(Path(config).read_text())
        values["rotation_estimator"]["ros__parameters"]["max_events"] = n
        with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
            yaml.safe_dump(values, f)
        _s, cam, jobs, _t = load(str(REPO / "bags" / "sim_fast_dense.mcap"), f.name, None)
        os.unlink(f.name)
        cases.append((f"sim_fast_dense x{len(jobs) - 1} chained, cap {n // 1000}k",
                      [Problem.from_events(j.t, j.x, j.y, cam, t0=0.0, t_ref=settings.t_ref)
                       for j in jobs], True))
    m = machine()
    print(f"warm local solve: method {cfg.method}, xtol {cfg.xtol:g} rad/s, max_evaluations "
          f"{cfg.max_iterations}, t_ref {settings.t_ref}, r_max {cfg.r_max}; {repeats} passes; "
          f"{m['cpu']}, nproc {m['nproc']}, load average {m['load'][0]:.1f}")
    omegas = {}
    for label, probs, chained in cases:
        if chained:
            starts = None
        else:
            ref = solve_local(probs[0], LocalConfig(method=cfg.method, r_max=cfg.r_max,
                                                    max_iterations=200, time_limit=math.inf,
                                                    xtol=1e-8), start=None).omega
            starts = [ref + perturb]

        def one_pass():
            cpu, wall, res, chain = [], [], [], WarmStart()
            for k, p in enumerate(probs):
                st = starts[k] if starts is not None else chain.start_for(k, cfg.r_max)
                c0, t0 = time.process_time(), time.perf_counter()
                r = solve_local(p, cfg, start=None if st is None else np.asarray(st))
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                res.append(r)
                chain = chain.with_estimate(k, r.omega)
            return cpu, wall, res

        one_pass()
        runs = [one_pass() for _ in range(max(1, repeats))]
        skip = 1 if chained else 0  # the chain's first window starts from zero
        cpu = np.array([r[0] for r in runs])[:, skip:] * 1e3
        wall = np.array([r[1] for r in runs])[:, skip:] * 1e3
        res = runs[-1][2][skip:]
        ev = np.mean([r.bound_evaluations for r in res])
        hs = np.mean([r.extra["hessian_evaluations"] for r in res])
        n_ev = int(np.median([p.n_events for p in probs]))
        per = "per window, median over the windows of " if chained else ""
        print(f"  {label:44s} N {n_ev:6d}: CPU {per}min {np.median(cpu.min(axis=0)):6.2f} ms, median "
              f"{np.median(np.median(cpu, axis=0)):6.2f}; wall min {np.median(wall.min(axis=0)):6.2f}, "
              f"median {np.median(np.median(wall, axis=0)):6.2f}; evaluations {ev:.2f} "
              f"(Hessian {hs:.2f})", flush=True)
        omegas[label] = np.array([r.omega for r in res])
    if omega_out:
        np.savez(omega_out, **omegas)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, None)  # it prints, writes nothing: no --out
    ap.add_argument("--bag", default=str(REPO / "bags" / "sim_slow_dense.mcap"))
    ap.add_argument("--config", default=str(REPO / "config" / "rotation_estimator.yaml"))
    ap.add_argument("--windows", type=int, default=0, help="first N windows (0: all)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--parts", action="store_true", help="also time the pieces apart")
    ap.add_argument("--search", action="store_true", help="also time the global search")
    ap.add_argument("--kernels", action="store_true", help="also time the smooth kernels")
    ap.add_argument("--accuracy", action="store_true",
                    help="only the first solves' error against the bags' ground truth")
    ap.add_argument("--accuracy-bags", nargs="+",
                    default=[str(REPO / "bags" / f"sim_{k}_dense.mcap") for k in ("slow", "fast")])
    ap.add_argument("--sizes", default="",
                    help="only the warm local solve on windows of these sizes (e.g. 15000,50000)")
    ap.add_argument("--omega-out", default=None, help="with --sizes: the end points as .npz")
    a = ap.parse_args(argv)
    import cm_bnb_ros

    print(f"package: {Path(cm_bnb_ros.__file__).parent}")
    if a.sizes:
        warm_sizes([int(v) for v in a.sizes.split(",")], a.config, a.repeats, a.omega_out)
        return 0
    if a.accuracy:
        accuracy(a.accuracy_bags, a.config)
        return 0
    from cm_bnb_ros.pipeline.solving import warm_up

    settings, camera, jobs, totals = load(a.bag, a.config, a.windows or None)
    warm_up(settings, camera)
    one_pass(settings, camera, jobs)  # warm: scratch, caches
    walls, cpus = [], []
    for _ in range(max(1, a.repeats)):
        w, c, results = one_pass(settings, camera, jobs)
        walls.append(w)
        cpus.append(c)
    wall = [statistics.median(v) for v in zip(*walls)]
    cpu = [statistics.median(v) for v in zip(*cpus)]
    m = machine()
    n_ev = [j.n_events for j in jobs]
    print(f"{Path(a.bag).name}: {len(jobs)} windows, events per window median "
          f"{int(np.median(totals))} -> {int(np.median(n_ev))} after the cap; method "
          f"{settings.method}, max_evaluations {settings.max_evaluations}, t_ref "
          f"{settings.t_ref}, covariance {settings.covariance}; {a.repeats} passes, per-window "
          f"median; {m['cpu']}, nproc {m['nproc']}, load average {m['load'][0]:.1f}")
    print(f"  first solve wall: {stats(wall)}")
    print(f"  first solve CPU:  {stats(cpu)}")
    ok = [r for r in results if r.ok]
    n_cov = sum(r.covariance is not None for r in ok)
    ev = [r.bound_evaluations for r in ok]
    print(f"  solved {len(ok)}/{len(results)}, covariance on {n_cov}; statuses "
          f"{sorted({str(r.status) for r in ok})}; evaluations per window median "
          f"{np.median(ev):g}, max {max(ev)}")
    if a.parts:
        parts(settings, camera, jobs, results)
    if a.kernels:
        kernels(settings, camera, jobs)
    if a.search:
        searches(camera, jobs, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
