"""GPU benchmark of CMBnB1: certified 50k-event windows per second on the GPU vs one CPU core.

Windows: synthetic DAVIS240C windows as bench/bench_solver.py builds them
(``synthetic_events(DAVIS240C, (1, -2, 1.5), N, 0.01, n_segments=40, noise_fraction=0.05,
seed=N + k)`` for window ``k``), N = 50k by default. Each is solved by
:func:`cm_bnb_ros.core.search.bnb.solve_bnb` with the engine
:class:`~cm_bnb_ros.core.bounds.cuda.CudaEngine` (GPU) and with its CPU engine (numba on one
thread), same
:class:`~cm_bnb_ros.core.search.bnb.BnBConfig` (continuous objective, ``--rel-tol`` 0.01, tol 0,
``--rmax`` 15 rad/s, the per-window time limits ``--gpu-time`` / ``--cpu-time``), for each of
``--bounds``: ``default`` (the mass-coupled and second-order bounds, taylor_radius 2, as the
command line solves) and ``plain`` (the paper's per-event bound alone: ``mass_bound=False``,
``taylor_radius=0``). A window counts as certified when its status is ``optimal``;
"certified windows/s" is certified windows over the summed solve time.

A second table gives the raw bound throughput, boxes bounded per second on both devices,
for a frontier of ``--boxes`` random boxes at each half-width (the CPU bounds the first
``--cpu-boxes`` of them, one by one), per bound: ``engine`` (what the search uses:
CudaEngine.upper_many vs ContinuousEngine.upper, default bounds), ``mass`` (mass-coupled
alone), ``plain`` and ``taylor`` (second-order alone, on half-widths up to its threshold
only); ``max_rel_diff`` is the largest difference between the two devices' bounds relative
to ``max(1, |CPU bound|)``.

Compilation (CPU and CUDA) is done before anything is timed. Runs without rclpy. The card's
name is printed; ``bench/results/gpu.md`` and ``gpu.json`` are written only when the kernels
ran on a real device (never under ``NUMBA_ENABLE_CUDASIM=1``, where a smoke run such as
``--sizes 300 --windows 1 --boxes 4 --cpu-boxes 4 --batch 16 --threads 1 --max-blocks 1
--gpu-time 5 --cpu-time 5`` checks that the script works).

``--ptx CC`` (e.g. ``90``) only compiles every device kernel to PTX for compute capability
``CC`` without a GPU or driver (NVVM found through ``CUDA_HOME``, e.g. the nvidia-nvvm
wheel's; NVRTC not needed), assembles each with ``ptxas`` if found (its registers and shared
memory are printed), and writes nothing.

Run on a machine with a GPU (numba-cuda installed):
    .venv/bin/python bench/bench_gpu.py            # ~3-6 min with the defaults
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
from cm_bnb_ros.core.search.engine import ContinuousEngine  # noqa: E402
from cm_bnb_ros.core.bounds.continuous import ContinuousBounder  # noqa: E402
from cm_bnb_ros.core.bounds.device import cuda_device_name, simulated  # noqa: E402
from cm_bnb_ros.core.bounds.taylor import TaylorBounder  # noqa: E402
from cm_bnb_ros.errors import ConfigError  # noqa: E402

#: The bound sets of ``--bounds``: BnBConfig settings.
BOUNDS = {"default": dict(), "plain": dict(mass_bound=False, taylor_radius=0.0)}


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
            for bounds, dev in ((b, d) for b in args.bounds.split(",") for d in args.devices.split(",")):
                limit = args.gpu_time if dev == "cuda" else args.cpu_time
                cfg = bnb_config(r_max=args.rmax, tol=0.0, rel_tol=args.rel_tol, objective="continuous",
                                 time_limit=limit, local_incumbent=not args.no_local,
                                 multistart=args.multistart, **BOUNDS[bounds])
                r = solve_bnb(p, cfg, engine=on_gpu) if dev == "cuda" else solve_bnb(p, cfg)
                add_row(rows, dict(device=dev, bounds=bounds, n=p.n_events, window=k, status=str(r.status),
                                   ms=round(1e3 * r.seconds, 2),
                                   heuristic_ms=round(1e3 * r.extra.get("heuristic_seconds", 0.0), 2),
                                   iterations=r.iterations, bound_evaluations=r.bound_evaluations,
                                   boxes_per_s=round(r.bound_evaluations / max(r.seconds, 1e-9)),
                                   rel_gap=r.extra.get("rel_gap"), contrast=r.contrast,
                                   upper_bound=r.upper_bound, omega=[round(float(v), 4) for v in r.omega],
                                   steps=r.extra.get("steps")))
    return rows


def bound_rows(args, cuda_config) -> list[dict]:
    """Boxes bounded per second, per bound: one frontier of ``--boxes`` random boxes per
    half-width (module docstring)."""
    from cm_bnb_ros.core.bounds.cuda import CudaContinuousBounder, CudaEngine, CudaTaylorBounder

    n = int(args.sizes.split(",")[0])
    p = window(n, 0, args.t_ref)
    cfg = bnb_config(r_max=args.rmax, tol=0.0, rel_tol=args.rel_tol, objective="continuous",
                     local_incumbent=False, multistart=False)
    engine = ContinuousEngine(p, cfg)
    th = engine._taylor_half  # boxes up to this half-width get the second-order bound
    pairs = {"engine": (CudaEngine(p, cfg, cuda_config=cuda_config).upper_many,
                        lambda c, h: engine.upper(None, c, h)),
             "mass": (CudaContinuousBounder(p, config=cuda_config).upper_many, ContinuousBounder(p).upper),
             "plain": (CudaContinuousBounder(p, config=cuda_config, mass=False).upper_many,
                       ContinuousBounder(p, mass=False).upper),
             "taylor": (CudaTaylorBounder(p, config=cuda_config).upper_many, TaylorBounder(p).upper)}
    rng = np.random.default_rng(0)
    rows = []
    for half in [float(v) for v in args.halves.split(",")]:
        c = np.asarray(SYN_TRUTH) + rng.uniform(-1.0, 1.0, (args.boxes, 3))
        h = np.full(args.boxes, half)
        m = min(args.boxes, args.cpu_boxes)
        for name, (gpu, cpu) in pairs.items():
            if name == "taylor" and half > th:
                continue  # the search never asks for it there
            t0 = time.perf_counter()
            up = gpu(c, h)
            g_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            ref = np.array([cpu(c[i], half) for i in range(m)])
            c_s = time.perf_counter() - t0
            fin = np.isfinite(ref)
            same_inf = bool(np.all(np.isfinite(up[:m]) == fin))
            worst = float(np.max(np.abs(up[:m][fin] - ref[fin]) / np.maximum(1.0, np.abs(ref[fin])),
                                 initial=0.0))
            add_row(rows, dict(n=p.n_events, half=half, bound=name, taylor_half=round(th, 4),
                               boxes=args.boxes, gpu_boxes_per_s=round(args.boxes / g_s),
                               cpu_boxes_per_s=round(m / c_s, 1),
                               speedup=round((args.boxes / g_s) / (m / c_s), 1),
                               max_rel_diff=worst if same_inf else "inf differs"))
    return rows


def _ptx_signatures() -> dict:
    """Example arguments (numpy, the dtypes and dimensions of the real ones) of every device
    kernel, by name, for :func:`ptx_check`."""
    f8 = lambda *s: np.zeros(s, np.float64)  # noqa: E731
    i4 = lambda *s: np.zeros(s, np.int32)  # noqa: E731
    i8 = lambda *s: np.zeros(s, np.int64)  # noqa: E731
    nb, n, cam, g = 4, 10, (200.0, 200.0, 120.0, 90.0), (1, 0.1, 1.0, 9.0, 0.01)
    img = f8(nb * 768)
    return {
        "reset": (nb, i4(nb, 8), f8(nb, 8), f8(nb, 8), i4(nb), f8(nb), f8(nb), f8(nb), f8(nb)),
        "radius_stats": (f8(n, 3), f8(n), f8(nb, 3), f8(nb), nb, *cam, f8(7), i4(nb, 8), f8(nb, 8),
                         f8(nb, 8), i4(nb)),
        "plan": (nb, n, 1, f8(7), i8(7), 0, i4(nb, 8), f8(nb, 8), f8(nb, 8), i4(nb), i8(nb)),
        "splat": (f8(n, 3), f8(n), f8(nb, 3), f8(nb), nb, *cam, 3.0, 32, 24, *g, 0.99, 1.01, 0.2, i8(nb),
                  img, f8(nb), f8(nb), f8(nb), f8(nb)),
        "reduce_bound": (nb, 32, 24, 1, i8(nb), img, f8(nb), f8(nb), f8(nb), f8(nb)),
        "taylor_splat": (f8(n, 3), f8(n), f8(nb, 3), f8(nb), nb, *cam, 1.0, 3.0, 0.16, 0.01, 9.0, f8(4097),
                         f8(4097), 0.001, 32, 24, img, f8(nb * 768 * 3), img, i4(nb)),
        "taylor_reduce": (nb, 768, f8(nb), img, f8(nb * 768 * 3), img, i4(nb), f8(nb)),
        "value_splat": (f8(n, 3), f8(n), f8(nb, 3), nb, *cam, 3.0, 32, 24, *g, img),
        "reduce_moment": (nb, 768, 0, img, f8(nb), f8(nb)),
        "fill": (f8(10), 10, 0.0),
        "fill int32": (i4(10), 10, 0),
    }


def ptx_check(cc: str, threads: int) -> int:
    """Compile every device kernel (blocks of ``threads``) to PTX for compute capability
    ``cc`` (``"90"``: sm_90) without a device, and assemble it with ptxas when there is one
    (module docstring); 0 when all compile."""
    import shutil
    import subprocess
    import tempfile
    from types import SimpleNamespace

    import numba.cuda.cuda_paths as paths
    import numba.cuda.dispatcher as dispatcher
    from numba import typeof
    from numba.cuda import compile_ptx
    from numba.cuda.cudadrv import nvrtc

    from cm_bnb_ros.core.bounds._cuda_kernels import _kernels

    major, minor = int(cc[:-1]), int(cc[-1])
    # without a driver and NVRTC: the architecture is the one asked for (NVRTC only lists
    # the supported ones), and the CPU functions the kernels call compile for it too
    nvrtc.get_arch_option = lambda a, b: f"compute_{a}{b}"
    paths._get_nvrtc_path = lambda: ("none", None)
    dispatcher.get_current_device = lambda: SimpleNamespace(compute_capability=(major, minor))
    k = _kernels(threads)
    sigs = _ptx_signatures()
    names = {name for name, v in vars(k).items() if name != "cuda" and hasattr(v, "py_func")}
    missing = names - {s.split()[0] for s in sigs}
    home = Path(os.environ.get("CUDA_HOME") or "/nonexistent") / "bin" / "ptxas"
    ptxas = shutil.which("ptxas") or (str(home) if home.exists() else None)
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, example in sigs.items():
            fn = getattr(k, name.split()[0])
            try:
                ptx, _ = compile_ptx(fn.py_func, tuple(typeof(a) for a in example), cc=(major, minor))
            except Exception as e:  # noqa: BLE001 (report every kernel)
                failed += 1
                print(f"{name}: FAILED {type(e).__name__}: {e}", flush=True)
                continue
            line = f"{name}: {len(ptx)} characters of PTX"
            if ptxas:
                src = Path(tmp) / "k.ptx"
                src.write_text(ptx)
                done = subprocess.run([ptxas, f"-arch=sm_{cc}", "-v", str(src), "-o", os.devnull],
                                      capture_output=True, text=True)
                used = [ln.split("info    : ")[-1] for ln in done.stderr.splitlines() if "Used" in ln]
                line += (f"; ptxas: {'; '.join(used)}" if done.returncode == 0
                         else f"; ptxas FAILED: {done.stderr[-500:]}")
                failed += done.returncode != 0
            print(line, flush=True)
    if missing:
        print(f"kernels without example arguments here: {', '.join(sorted(missing))}")
    print(f"{len(sigs) - failed} of {len(sigs)} compiled for sm_{cc} (threads {threads})"
          + ("" if ptxas else "; no ptxas found, PTX not assembled"))
    return 1 if failed or missing else 0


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
    ap.add_argument("--bounds", default="default",
                    help="bound sets of the solve table, comma-separated: default and/or plain")
    ap.add_argument("--halves", default="0.01,0.1,0.5,2.0",
                    help="half-widths of the bound-throughput table, rad/s, comma-separated")
    ap.add_argument("--ptx", metavar="CC", help="only compile the kernels to PTX for compute "
                    "capability CC (e.g. 90), without a GPU, and write nothing")
    ap.add_argument("--no-local", action="store_true", help="no local-ascent incumbent")
    ap.add_argument("--multistart", action="store_true", help="run the multistart heuristic")
    ap.add_argument("--boxes", type=int, default=4096, help="boxes of the bound-throughput table")
    ap.add_argument("--cpu-boxes", type=int, default=64, help="of which the CPU bounds at most")
    ap.add_argument("--batch", type=int, default=2048, help="CudaConfig.batch")
    ap.add_argument("--threads", type=int, default=128, help="CudaConfig.threads")
    ap.add_argument("--max-blocks", type=int, default=8192, help="CudaConfig.max_blocks")
    args = ap.parse_args()
    if args.ptx:
        if not (args.ptx.isdigit() and len(args.ptx) >= 2):
            ap.error(f"--ptx must be a compute capability such as 90; got {args.ptx!r}")
        return ptx_check(args.ptx, args.threads)
    for b in args.bounds.split(","):
        if b not in BOUNDS:
            ap.error(f"--bounds must name {' and/or '.join(BOUNDS)}; got {b!r}")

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
    for multistart in {False, args.multistart}:  # the heuristics the timed solves run, compiled
        solve_bnb(wp, bnb_config(r_max=2.0, rel_tol=0.05, tol=0, max_iterations=5, objective="continuous",
                                 local_incumbent=not args.no_local, multistart=multistart))
    rows = solve_rows(args, cuda_config)
    brows = bound_rows(args, cuda_config)
    summ = summary(rows)
    m = machine()
    meta = (f"GPU: {card}. CPU: {cpu_model()}, one core (NUMBA_NUM_THREADS="
            f"{os.environ.get('NUMBA_NUM_THREADS')}). python {m['python']}; "
            f"{m['date']}. CMBnB1 (continuous objective, C1 cut Gaussian, "
            f"sigma 1 px), r_max {args.rmax} rad/s, rel_tol {args.rel_tol}, tol 0, t_ref {args.t_ref}, "
            f"time limits GPU {args.gpu_time} s / CPU {args.cpu_time} s per window, local incumbent "
            f"{not args.no_local}, multistart {args.multistart}; bounds {args.bounds} (default: "
            f"mass-coupled + second-order, taylor_radius 2; plain: the per-event bound alone); "
            f"CudaConfig(batch={args.batch}, "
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
