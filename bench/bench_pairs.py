"""Box benchmark of the pair-coupled bound (issue 10): how wide a box each bound prunes.

Same windows as ``bench_bounds.py`` (the real ``stppp_dynamic_rotation`` window and the
50k-event synthetic one by default), t_ref start (``--t-ref``), all events. Around the window's best
known omega ``w*`` (a local ascent polished from the solver benchmark's estimate; ``C*`` its
contrast), boxes of half-width ``h`` are centred at ``w*`` and at points ``dist`` rad/s
from it in fixed random directions. For each box: the true contrast's maximum over 20
sampled points (a lower estimate), the mass-coupled per-event bound, the second-order
(Taylor) bound, and the pair-coupled one (its sum of squares combined with the mass
bound's, ``core/bounds/pairs.py``), with seconds per bound; and whether each would prune
the box at a 1 % gap (upper bound <= 1.01 C*).

Run:  .venv/bin/python bench/bench_pairs.py [--windows stppp_dynamic_rotation,synthetic] [--t-ref start]
Writes ``bench/results/pairs.md`` and ``bench/results/pairs.json``.
"""

from __future__ import annotations

import time

import numpy as np

from _harness import add_row, machine_line, parser, use_this_tree, write_table
from _windows import bound_windows

use_this_tree()

from cm_bnb_ros.core.bounds.continuous import ContinuousBounder  # noqa: E402
from cm_bnb_ros.core.bounds.pairs import PairBounder  # noqa: E402
from cm_bnb_ros.core.bounds.taylor import TaylorBounder  # noqa: E402
from cm_bnb_ros.core.model.images import continuous_contrast  # noqa: E402
from cm_bnb_ros.core.objective.smooth import smooth_ascent  # noqa: E402

#: the solver benchmark's estimates (t_ref start), polished here by a local ascent
STARTS = {"stppp_dynamic_rotation": [0.4918, -2.1268, -0.6579],
          "stppp_shapes_rotation": [1.8165, -0.647, 1.4227],
          "eventemin_poster_6dof": [1.2606, 0.0176, -1.4388],
          "eventemin_poster_translation": [0.031, 0.817, -0.0061],
          "synthetic": [1.0016, -1.9898, 1.4903]}


def timed(fn, *args):
    t0 = time.perf_counter()
    v = fn(*args)
    return v, time.perf_counter() - t0


def main() -> int:
    ap = parser(__doc__, "pairs")
    ap.add_argument("--windows", default="stppp_dynamic_rotation,synthetic")
    ap.add_argument("--halves", default="0.125,0.25,0.5")
    ap.add_argument("--dists", default="0,1,2,4")
    ap.add_argument("--directions", type=int, default=3)
    ap.add_argument("--tile", type=int, default=16)
    ap.add_argument("--t-ref", choices=("start", "middle"), default="start")
    args = ap.parse_args()
    halves = [float(v) for v in args.halves.split(",")]
    dists = [float(v) for v in args.dists.split(",")]
    rows = []
    for name, p in bound_windows(set(args.windows.split(",")), args.t_ref):
        w = np.asarray(smooth_ascent(p, STARTS[name])["omega"])
        c_star = continuous_contrast(p, w)
        mass, taylor, pairs = ContinuousBounder(p), TaylorBounder(p), PairBounder(p, tile=args.tile)
        P = float(p.camera.n_pixels)
        pairs.sos(w, 0.01)  # compile outside the timings
        taylor.upper(w, 0.01)
        rng = np.random.default_rng(7)
        dirs = rng.normal(size=(args.directions, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        for dist in dists:
            for k, d in enumerate(dirs if dist > 0 else dirs[:1]):
                c = w + dist * d
                for h in halves:
                    parts, t_mass = timed(mass.parts, c, h)
                    t_ub, t_taylor = timed(taylor.upper, c, h)
                    sos, t_pairs = timed(pairs.sos, c, h)
                    pair_ub = min(sos, parts.sos) / P - parts.mean_lo ** 2
                    pts = c + h * rng.uniform(-1, 1, (20, 3))
                    true = max(continuous_contrast(p, x) for x in np.vstack([pts, c[None]]))
                    add_row(rows, dict(window=name, n=p.n_events, c_star=c_star, dist=dist, direction=k,
                                       half=h, sampled_max=true, mass=parts.upper, taylor=t_ub,
                                       pairs=pair_ub, s_mass=t_mass, s_taylor=t_taylor, s_pairs=t_pairs))
    lines = ["| window | dist from w* (rad/s) | h (rad/s) | boxes | sampled max / C* | mass UB / C* "
             "| Taylor UB / C* | pair UB / C* | pruned at 1 %: mass / Taylor / pairs "
             "| s per bound: mass / Taylor / pairs |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name in dict.fromkeys(r["window"] for r in rows):
        for dist in dists:
            for h in halves:
                g = [r for r in rows if r["window"] == name and r["dist"] == dist and r["half"] == h]
                if not g:
                    continue
                cs = g[0]["c_star"]

                def rng_of(key):
                    v = [r[key] / cs for r in g]
                    return f"{min(v):.3g}-{max(v):.3g}" if len(v) > 1 else f"{v[0]:.3g}"

                pruned = " / ".join(str(sum(r[key] <= 1.01 * cs for r in g))
                                    for key in ("mass", "taylor", "pairs"))
                secs = " / ".join(f"{np.median([r[key] for r in g]):.3f}"
                                  for key in ("s_mass", "s_taylor", "s_pairs"))
                lines.append(f"| {name} | {dist:g} | {h:g} | {len(g)} | {rng_of('sampled_max')} "
                             f"| {rng_of('mass')} | {rng_of('taylor')} | {rng_of('pairs')} "
                             f"| {pruned} | {secs} |")
    meta = machine_line(cores="1 core (numba serial)", then=(
        f"CMBnB1 (C1 cut Gaussian, sigma 1 px), t_ref {args.t_ref}, all events; pair bound: tile "
        f"{args.tile} px, best-first flow search of {pairs.budget} cells per tile (the default), "
        f"{pairs.levels} levels deep at most."))
    write_table(args.out, "Box benchmark: how wide a box each CMBnB1 bound prunes", meta, lines, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
