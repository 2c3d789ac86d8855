"""The trust-region saddle-free Newton run of :func:`cm_bnb_ros.core.objective.smooth.smooth_ascent`.

Python over a workspace of the objective (``value_grad(w)`` and ``full(w)``, each one
fused kernel call, and their ``evaluations`` count:
:class:`cm_bnb_ros.core.objective.smooth._Workspace`), with the step's 3x3 algebra in one
small compiled kernel (:func:`_trust_step`; a numpy reference of it is in
test/core/objective/test_smooth.py); the method is documented in
:func:`~cm_bnb_ros.core.objective.smooth.smooth_ascent`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from cm_bnb_ros._numba import kernel
from cm_bnb_ros.errors import SolverError


@kernel
def _trust_step(g, hess, radius, d):
    """The saddle-free Newton ascent step ``p = sum_k v_k (v_k . g) / |lambda_k|``
    (eigenpairs of the symmetrised Hessian (3, 3), ``|lambda|`` floored at 1e-8 of the
    largest), cut to ``radius``: ``d = p min(1, radius / |p|)`` is written to ``d`` (3,).
    Returns ``(|p|, |d|, pred, concave)``: ``pred = g . d - d^T V |Lambda| V^T d / 2`` (the
    model's predicted increase) and whether the Hessian is negative definite."""
    lam, vec = np.linalg.eigh(0.5 * (hess + hess.T))
    mag = np.abs(lam)
    floor = max(mag.max() * 1e-8, 1e-300)
    concave = True
    c = np.empty(3)
    for k in range(3):
        if not lam[k] < 0.0:
            concave = False
        mag[k] = max(mag[k], floor)
        c[k] = (vec[0, k] * g[0] + vec[1, k] * g[1] + vec[2, k] * g[2]) / mag[k]
    pn2 = 0.0
    for i in range(3):
        d[i] = vec[i, 0] * c[0] + vec[i, 1] * c[1] + vec[i, 2] * c[2]
        pn2 += d[i] * d[i]
    pn = math.sqrt(pn2)
    scale = min(1.0, radius / pn) if pn > 0.0 else 1.0
    gd = 0.0
    quad = 0.0  # d^T V |Lambda| V^T d = sum_k |lambda_k| (v_k . d)^2
    for i in range(3):
        d[i] *= scale
        gd += g[i] * d[i]
    for k in range(3):
        vd = vec[0, k] * d[0] + vec[1, k] * d[1] + vec[2, k] * d[2]
        quad += mag[k] * vd * vd
    dn = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    return pn, dn, gd - 0.5 * quad, concave


@kernel
def _all_finite(f, g, hess):
    """Whether the value, the gradient (3,) and the Hessian (3, 3) are all finite."""
    if not math.isfinite(f):
        return False
    for i in range(3):
        if not math.isfinite(g[i]):
            return False
        for j in range(3):
            if not math.isfinite(hess[i, j]):
                return False
    return True


class _Run:
    """State of one trust-region Newton run (see
    :func:`~cm_bnb_ros.core.objective.smooth.smooth_ascent`); ``run()`` leaves the end point in
    ``w``, its value and gradient in ``f``, ``g``."""

    def __init__(self, ws: Any, w0: np.ndarray, *, xtol: float, gtol: float,
                 max_evaluations: int, deadline: float, time_limit: float, radius: float,
                 reuse: float, h: float, reward: bool) -> None:
        self.ws, self.xt, self.gt, self.max_ev = ws, xtol, gtol, max_evaluations
        self.deadline, self.tl, self.radius, self.reuse = deadline, time_limit, radius, reuse
        self.stop_radius = max(xtol, 1e-12 * h)
        f, g, hess = ws.full(w0)
        if not _all_finite(f, g, hess):
            raise SolverError(
                f"the {'reward' if reward else 'contrast'} is not finite at the start omega="
                f"{w0.tolist()} (the reward's exp(H) overflows for pixels with H > ~709); use "
                "method='gd', a larger sigma, or fewer events")
        self.w, self.f, self.g, self.hess, self.f0 = w0.copy(), f, g, hess, f
        self.iterations, self.n_hess, self.converged, self.message = 0, 1, False, ""

    def run(self) -> "_Run":
        ws = self.ws
        since_full = 0.0  # distance moved since the Hessian was evaluated
        d = np.empty(3)
        while True:
            if self.gt > 0 and float(np.max(np.abs(self.g))) <= self.gt:
                self.converged, self.message = True, f"gradient below gtol={self.gt:g}"
                return self
            pn, dn, pred, concave = _trust_step(self.g, self.hess, self.radius, d)
            if concave and pn <= self.xt:
                self.converged, self.message = True, f"Newton step {pn:.3g} rad/s <= xtol"
                return self
            if not (pn > 0):
                self.converged, self.message = True, "zero gradient"
                return self
            if ws.evaluations >= self.max_ev:
                self.message = f"evaluation limit ({self.max_ev}) reached"
                return self
            if time.perf_counter() > self.deadline:
                self.message = f"time limit ({self.tl:g} s) reached"
                return self
            chord = concave and since_full + dn <= self.reuse
            w1 = self.w + d
            if chord:  # a short step: keep the Hessian, it barely changes there (a chord step)
                f1, g1 = ws.value_grad(w1)
                h1 = self.hess
            else:
                f1, g1, h1 = ws.full(w1)
                self.n_hess += 1
            ok = _all_finite(f1, g1, h1)
            rho = (f1 - self.f) / pred if ok and pred > 0 else -1.0
            if ok and f1 > self.f and rho > 1e-4:
                self.w, self.f, self.g, self.hess = w1, f1, g1, h1
                self.iterations += 1
                since_full = since_full + dn if chord else 0.0
                if rho > 0.75 and dn >= 0.99 * self.radius:
                    self.radius *= 2.0
                elif rho < 0.25:
                    self.radius = 0.5 * dn
                if dn <= self.xt:
                    self.converged, self.message = True, f"step {dn:.3g} rad/s <= xtol"
                    return self
            else:
                self.radius = 0.25 * dn
                if self.radius < self.stop_radius:
                    self.converged = True
                    self.message = (f"no ascent within {self.radius:.3g} rad/s of the current "
                                    "point (a numerical local maximum)")
                    return self
