"""Concavity study (issue 10, item 3): could a Hessian bound prove the contrast concave on
boxes around the optimum?

A concavity test certifies a box when ``lambda_max(Hess C(c)) + sqrt(3) h L3 < 0``, with
``L3 >= |D^3 C|`` over the box (Weyl's inequality; ``h`` the box's half-width, rad/s). At
each window's best known omega ``w*`` (the solver benchmark's estimate polished by a local
ascent) this measures, with the C1 cut Gaussian of sigma 1 px:

* the Hessian's eigenvalues (central differences of the exact gradient, step 1e-4 rad/s)
  and the true third derivative ``|D^3 C[v, v, v]|`` along 12 random unit directions
  (second differences of the directional gradient, step 2e-3 rad/s): what an ideal ``L3``
  would be;
* two triangle-inequality values of ``L3`` *at the point* ``w*`` (a rigorous bound over a
  box can only be larger): per pixel, ``(2/P) sum_p (3 S1_p S2_p + I_p S3_p)`` with ``Sk_p``
  the sum over events of the k-th derivative bounds of each event's kernel at the pixel
  (the kernel's derivative norms times the warp's: the exact Jacobian and Hessian, and
  ``_third_derivative_bound``); and over pairs of events, the same for each pair's overlap
  written in the pair's *relative* motion (the overlap approximated by the Gaussian of
  variance 2 sigma^2 that it is without the cut and the lattice; pairs within 8 px);
* the radius where the contrast drops by 1 % and 0.1 % along the flattest direction
  (``sqrt(2 tol C* / |lambda_max|)``): the region such a test would have to cover.

Not a rigorous bound and not used by the solver: it sizes item 3 before building it.

Run:  .venv/bin/python bench/bench_concavity.py [--windows stppp_dynamic_rotation,synthetic]
Writes ``bench/results/concavity.md`` and ``bench/results/concavity.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from _harness import heading, parser, use_this_tree, write_results

use_this_tree()

from bench_bounds import windows  # noqa: E402
from bench_pairs import STARTS  # noqa: E402

from cm_bnb_ros.core.bounds._warp_hessian import _third_derivative_bound, _warp_hessian  # noqa: E402
from cm_bnb_ros.core.bounds.taylor import _event_expansion  # noqa: E402
from cm_bnb_ros.core.objective.smooth import smooth_ascent, smooth_objective_and_grad  # noqa: E402

E45 = math.exp(-4.5)
Z = math.pi * (2.0 - 31.25 * E45)  # the cut Gaussian's normaliser (sigma 1)


def cubic_sup(x: np.ndarray) -> np.ndarray:
    """``max |z^3 - 3 z|`` over ``|z| <= x`` (the third directional derivative's Hermite
    factor of a Gaussian-type kernel)."""
    end = np.abs(x ** 3 - 3.0 * x)
    return np.where(x >= 1.0, np.maximum(2.0, end), end)


def hessian(p, w: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    H = np.zeros((3, 3))
    for a in range(3):
        e = np.zeros(3)
        e[a] = eps
        H[:, a] = (smooth_objective_and_grad(p, w + e)[1]
                   - smooth_objective_and_grad(p, w - e)[1]) / (2 * eps)
    return 0.5 * (H + H.T)


def third_fd(p, w: np.ndarray, rng, n: int = 12, eps: float = 2e-3) -> list[float]:
    out = []
    for _ in range(n):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)

        def gd(s: float) -> float:
            return float(np.dot(smooth_objective_and_grad(p, w + s * v)[1], v))
        out.append(abs(gd(eps) - 2.0 * gd(0.0) + gd(-eps)) / eps ** 2)
    return out


def expansions(p, w: np.ndarray):
    """Each event's warp at ``w``: positions (n, 2) px, Jacobians (n, 2, 3), Hessians
    (n, 2, 9), third-derivative bounds (n,), valid mask (n,)."""
    cam = p.camera
    n = p.n_events
    U, J, Hs = np.zeros((n, 2)), np.zeros((n, 2, 3)), np.zeros((n, 2, 9))
    c3, ok = np.zeros(n), np.zeros(n, bool)
    h = np.zeros((2, 9))
    for i in range(n):
        r = _event_expansion(p.bearings, i, p.t[i], w[0], w[1], w[2], 0.0, cam.fx, cam.fy, cam.cx,
                             cam.cy)
        if not r[0]:
            continue
        ok[i] = True
        U[i] = r[1], r[2]
        J[i] = [[r[3], r[4], r[5]], [r[6], r[7], r[8]]]
        _warp_hessian(p.bearings[i], p.t[i], w[0], w[1], w[2], cam.fx, cam.fy, h)
        Hs[i] = h
        c3[i] = _third_derivative_bound(p.t[i], r[11], max(cam.fx, cam.fy))
    return U, J, Hs, c3, ok


def pixel_triangle(p, U, J, Hs, c3, ok) -> float:
    cam = p.camera
    P = cam.n_pixels
    S1, S2, S3, img = (np.zeros(P) for _ in range(4))
    n1 = np.linalg.norm(J, ord=2, axis=(1, 2))
    n2 = np.linalg.norm(Hs.reshape(len(Hs), -1), axis=1)
    for i in np.flatnonzero(ok):
        x, y = U[i]
        xs = np.arange(math.ceil(x - 3), math.floor(x + 3) + 1)
        ys = np.arange(math.ceil(y - 3), math.floor(y + 3) + 1)
        xs, ys = xs[(xs >= 0) & (xs < cam.width)], ys[(ys >= 0) & (ys < cam.height)]
        if not len(xs) or not len(ys):
            continue
        X, Y = np.meshgrid(xs, ys)
        r2 = (X - x) ** 2 + (Y - y) ** 2
        m = r2 <= 9.0
        r = np.sqrt(r2[m])
        psi = np.exp(-r * r / 2) / Z
        phi = (np.exp(-r * r / 2) - E45) / Z
        g1, g2 = phi * r, np.maximum(np.abs(phi), np.abs(psi * r * r - phi))
        g3 = psi * cubic_sup(r)
        idx = (Y[m] * cam.width + X[m]).astype(np.int64)
        np.add.at(S1, idx, g1 * n1[i])
        np.add.at(S2, idx, g2 * n1[i] ** 2 + g1 * n2[i])
        np.add.at(S3, idx, g3 * n1[i] ** 3 + 3 * g2 * n1[i] * n2[i] + g1 * c3[i])
        np.add.at(img, idx, (np.exp(-r * r / 2) - E45 * (5.5 - r * r / 2)) / Z)
    return (2.0 / P) * float(np.sum(3 * S1 * S2 + img * S3))


def pair_triangle(p, U, J, Hs, c3, ok) -> tuple[float, int, float]:
    cam = p.camera
    idx = np.flatnonzero(ok & (U[:, 0] > -3) & (U[:, 0] < cam.width + 2) & (U[:, 1] > -3)
                         & (U[:, 1] < cam.height + 2))
    pairs = cKDTree(U[idx]).query_pairs(8.0, output_type="ndarray")
    a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
    r = np.linalg.norm(U[a] - U[b], axis=1)
    nA = np.linalg.norm(J[a] - J[b], ord=2, axis=(1, 2))
    nB = np.linalg.norm((Hs[a] - Hs[b]).reshape(len(a), -1), axis=1)
    s = math.sqrt(2.0)
    G = np.exp(-r * r / (2 * s * s)) / (2 * math.pi * s * s)
    x = r / s
    g1 = G * r / s ** 2
    g2 = G / s ** 2 * np.maximum(1.0, np.abs(x * x - 1))
    g3 = G / s ** 3 * cubic_sup(x)
    per = g3 * nA ** 3 + 3 * g2 * nA * nB + g1 * (c3[a] + c3[b])
    return 2.0 * float(per.sum()) / cam.n_pixels, len(a), float(np.median(nA))


def main() -> int:
    ap = parser(__doc__, "concavity")
    ap.add_argument("--windows", default="stppp_dynamic_rotation,synthetic")
    ap.add_argument("--t-refs", default="start,middle")
    args = ap.parse_args()
    rows = []
    for t_ref in args.t_refs.split(","):
        for name, p in windows(set(args.windows.split(",")), t_ref):
            t0 = time.perf_counter()
            w = np.asarray(smooth_ascent(p, STARTS[name])["omega"])
            c_star, g = smooth_objective_and_grad(p, w)
            lam = np.linalg.eigvalsh(hessian(p, w))
            d3 = third_fd(p, w, np.random.default_rng(0))
            ex = expansions(p, w)
            l3_pix = pixel_triangle(p, *ex)
            l3_pair, n_pairs, a_med = pair_triangle(p, *ex)
            lm = -float(lam[-1])
            row = dict(window=name, t_ref=t_ref, n=p.n_events, c_star=float(c_star),
                       grad=float(np.linalg.norm(g)), eig=[float(v) for v in lam],
                       d3_median=float(np.median(d3)), d3_max=float(max(d3)),
                       l3_pixel=l3_pix, l3_pair=l3_pair, pairs=n_pairs, rel_jac_median=a_med,
                       radius_ideal=lm / (math.sqrt(3) * max(d3)),
                       radius_pixel=lm / (math.sqrt(3) * l3_pix),
                       radius_pair=lm / (math.sqrt(3) * l3_pair),
                       drop_1=math.sqrt(2 * 0.01 * c_star / lm),
                       drop_01=math.sqrt(2 * 0.001 * c_star / lm),
                       seconds=time.perf_counter() - t0)
            rows.append(row)
            print(json.dumps(row), flush=True)
    lines = ["| window | t_ref | C* | Hessian eigenvalues | true \\|D3 C\\| (median / max of 12) "
             "| L3 per pixel | L3 over pairs | concave radius: true / pixel / pairs (rad/s) "
             "| 1 % / 0.1 % drop radius (rad/s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['window']} ({r['n']}) | {r['t_ref']} | {r['c_star']:.4g} "
            f"| {', '.join(f'{v:.3g}' for v in r['eig'])} | {r['d3_median']:.3g} / {r['d3_max']:.3g} "
            f"| {r['l3_pixel']:.3g} | {r['l3_pair']:.3g} "
            f"| {r['radius_ideal']:.3g} / {r['radius_pixel']:.2g} / {r['radius_pair']:.2g} "
            f"| {r['drop_1']:.3g} / {r['drop_01']:.3g} |")
    head = heading("Concavity study (issue 10, item 3): `bench/bench_concavity.py`",
                   "See the script's docstring for what each column is; the L3 columns are "
                   "point values at w* of triangle-inequality bounds (a rigorous box bound is "
                   "larger).")
    write_results(args.out, head, lines, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
