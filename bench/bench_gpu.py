"""GPU benchmark of CMBnB1: certified 50k-event windows per second on the GPU vs one CPU core.

Windows: synthetic DAVIS240C windows as bench/bench_solver.py builds them
(``synthetic_events(DAVIS240C, (1, -2, 1.5), N, 0.01, n_segments=40, noise_fraction=0.05,
seed=N + k)`` for window ``k``), N = 50k by default. Each is solved by
:func:`cm_bnb_ros.core.search.bnb.solve_bnb` with the engine
:class:`~cm_bnb_ros.core.bounds.cuda.CudaEngine` (GPU) and with its CPU engine (numba on one
thread), same
:class:`~cm_bnb_ros.core.search.bnb.BnBConfig` (continuous objective, ``--rel-tol`` 0.01, tol 0,
``--rmax`` 15 rad/s, the per-window time limits ``--gpu-time`` / ``--cpu-time``). A window
counts as certified when its status is ``optimal``; "certified windows/s" is certified
windows over the summed solve time. A second table gives the raw bound throughput: boxes
bounded per second on both, for a frontier of ``--boxes`` random boxes at each half-width.

Compilation (CPU and CUDA) is done before anything is timed. Runs without rclpy. The card's
name is printed; ``bench/results/gpu.md`` and ``gpu.json`` are written only when the kernels
ran on a real device (never under ``NUMBA_ENABLE_CUDASIM=1``, where a smoke run such as
``--sizes 300 --windows 1 --boxes 16 --batch 16 --threads 1 --max-blocks 1 --gpu-time 5
--cpu-time 5`` checks that the script works).

Run on a machine with a GPU (numba-cuda installed):
    .venv/bin/python bench/bench_gpu.py            # ~2-4 min with the defaults
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from functools import partial
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # the CPU side is one core

import numpy as np  # noqa: E402

from _harness import add_row, cpu_model, machine, parser, use_this_tree, write_report  # noqa: E402
from _windows import SYN_TRUTH, bnb_config, synthetic_window  # noqa: E402

use_this_tree()

from cm_bnb_ros.core.search.bnb import solve_bnb  # noqa: E402
from cm_bnb_ros.core.bounds.continuous import ContinuousBounder  # noqa: E402
from cm_bnb_ros.core.bounds.device import cuda_device_name, simulated  # noqa: E402
from cm_bnb_ros.errors import ConfigError  # noqa: E402


def window(n: int, k: int, t_ref: str):
    """Synthetic DAVIS240C window ``k`` of ``n`` events (bench_solver's, seed ``n + k``)."""
    return synthetic_window(n, n + k, t_ref=t_ref)


def solve_rows(args, cuda_config) -> list[dict]:
    from cm_bnb_ros.core.bounds.cuda import CudaEngine

    on_gpu = partial(CudaEngine, cuda_config=cuda_config)

    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        for k in range(args.windows):
            p = window(n, k, args.t_ref)
            for dev in args.devices.split(","):
                limit = args.gpu_time if dev == "cuda" else args.cpu_time
                cfg = bnb_config(r_max=args.rmax, tol=0.0, rel_tol=args.rel_tol, objective="continuous",
                                 time_limit=limit, local_incumbent=not args.no_local,
                                 multistart=args.multistart)
                r = solve_bnb(p, cfg, engine=on_gpu) if dev == "cuda" else solve_bnb(p, cfg)
                add_row(rows, dict(device=dev, n=p.n_events, window=k, status=str(r.status),
                                   ms=round(1e3 * r.seconds, 2),
                                   heuristic_ms=round(1e3 * r.extra.get("heuristic_seconds", 0.0), 2),
                                   iterations=r.iterations, bound_evaluations=r.bound_evaluations,
                                   boxes_per_s=round(r.bound_evaluations / max(r.seconds, 1e-9)),
                                   rel_gap=r.extra.get("rel_gap"), contrast=r.contrast,
                                   upper_bound=r.upper_bound, omega=[round(float(v), 4) for v in r.omega],
                                   steps=r.extra.get("steps")))
    return rows


def bound_rows(args, cuda_config) -> list[dict]:
    """Boxes bounded per second: one frontier of ``--boxes`` random boxes per half-width."""
    from cm_bnb_ros.core.bounds.cuda import CudaContinuousBounder

    n = int(args.sizes.split(",")[0])
    p = window(n, 0, args.t_ref)
    gpu = CudaContinuousBounder(p, config=cuda_config)
    cpu = ContinuousBounder(p, mass=False)
    rng = np.random.default_rng(0)
    rows = []
    for half in (0.01, 0.1, 0.5, 2.0):
        c = np.asarray(SYN_TRUTH) + rng.uniform(-1.0, 1.0, (args.boxes, 3))
        h = np.full(args.boxes, half)
        t0 = time.perf_counter()
        up = gpu.upper_many(c, h)
        g_s = time.perf_counter() - t0
        m = min(args.boxes, args.cpu_boxes)
        t0 = time.perf_counter()
        ref = [cpu.upper(c[i], half) for i in range(m)]
        c_s = time.perf_counter() - t0
        worst = float(np.max(np.abs(up[:m] - ref) / np.maximum(1.0, np.abs(ref))))
        add_row(rows, dict(n=p.n_events, half=half, boxes=args.boxes, gpu_boxes_per_s=round(args.boxes / g_s),
                           cpu_boxes_per_s=round(m / c_s), speedup=round((args.boxes / g_s) / (m / c_s), 1),
                           max_rel_diff=worst))
    return rows


def summary(rows: list[dict]) -> list[dict]:
    out = []
    for dev in sorted({r["device"] for r in rows}):
        for n in sorted({r["n"] for r in rows}):
            rr = [r for r in rows if r["device"] == dev and r["n"] == n]
            if not rr:
                continue
            cert = sum(r["status"] == "optimal" for r in rr)
            total_s = sum(r["ms"] for r in rr) / 1e3
            out.append(dict(device=dev, n=n, windows=len(rr), certified=cert,
                            certified_per_s=round(cert / max(total_s, 1e-9), 3),
                            median_ms=statistics.median(r["ms"] for r in rr),
                            median_rel_gap=statistics.median(
                                r["rel_gap"] if r["rel_gap"] is not None else float("nan") for r in rr),
                            median_boxes_per_s=statistics.median(r["boxes_per_s"] for r in rr)))
    return out


def table(rows: list[dict]) -> str:
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main() -> int:
    ap = parser(__doc__, "gpu")
    ap.add_argument("--sizes", default="50000", help="events per window, comma-separated")
    ap.add_argument("--windows", type=int, default=3, help="windows per size")
    ap.add_argument("--devices", default="cuda,cpu", help="cuda and/or cpu")
    ap.add_argument("--rmax", type=float, default=15.0, help="search radius, rad/s")
    ap.add_argument("--rel-tol", type=float, default=0.01)
    ap.add_argument("--gpu-time", type=float, default=10.0, help="GPU time limit per window, s")
    ap.add_argument("--cpu-time", type=float, default=10.0, help="CPU time limit per window, s")
    ap.add_argument("--t-ref", choices=("start", "middle"), default="start")
    ap.add_argument("--no-local", action="store_true", help="no local-ascent incumbent")
    ap.add_argument("--multistart", action="store_true", help="run the multistart heuristic")
    ap.add_argument("--boxes", type=int, default=4096, help="boxes of the bound-throughput table")
    ap.add_argument("--cpu-boxes", type=int, default=64, help="of which the CPU bounds at most")
    ap.add_argument("--batch", type=int, default=2048, help="CudaConfig.batch")
    ap.add_argument("--threads", type=int, default=128, help="CudaConfig.threads")
    ap.add_argument("--max-blocks", type=int, default=8192, help="CudaConfig.max_blocks")
    args = ap.parse_args()

    from cm_bnb_ros.core.bounds.cuda import CudaConfig, warm_up

    try:
        card = cuda_device_name()
        cuda_config = CudaConfig(batch=args.batch, threads=args.threads, max_blocks=args.max_blocks)
        warm_up(cuda_config)
    except ConfigError as e:
        names = {"batch": "--batch", "threads": "--threads", "max_blocks": "--max-blocks"}
        print(f"bench_gpu: {e.renamed(names)}", file=sys.stderr)
        return 2
    print(f"GPU: {card}; CPU: {cpu_model()} (one core)", flush=True)
    wp = window(500, 0, args.t_ref)
    solve_bnb(wp, bnb_config(r_max=2.0, rel_tol=0.05, tol=0, max_iterations=5, objective="continuous"))
    rows = solve_rows(args, cuda_config)
    brows = bound_rows(args, cuda_config)
    summ = summary(rows)
    m = machine()
    meta = (f"GPU: {card}. CPU: {cpu_model()}, one core (NUMBA_NUM_THREADS="
            f"{os.environ.get('NUMBA_NUM_THREADS')}). python {m['python']}; "
            f"{m['date']}. CMBnB1 (continuous objective, C1 cut Gaussian, "
            f"sigma 1 px), r_max {args.rmax} rad/s, rel_tol {args.rel_tol}, tol 0, t_ref {args.t_ref}, "
            f"time limits GPU {args.gpu_time} s / CPU {args.cpu_time} s per window, local incumbent "
            f"{not args.no_local}, multistart {args.multistart}; CudaConfig(batch={args.batch}, "
            f"threads={args.threads}, max_blocks={args.max_blocks}).\n\nCommand: "
            f"`{' '.join([Path(sys.executable).name] + sys.argv)}`")
    text = ("# GPU benchmark (CMBnB1 bounds on the device)\n\n" + meta + "\n\n## Summary\n\n"
            + table(summ) + "\n\n## Windows\n\n" + table(rows) + "\n\n## Bound throughput\n\n"
            + table(brows) + "\n")
    print(text)
    if simulated():
        print("(simulator: nothing written)")
        return 0
    write_report(args.out, text, dict(meta=meta, summary=summ, windows=rows, bounds=brows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
