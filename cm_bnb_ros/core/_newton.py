"""The trust-region saddle-free Newton run of :func:`cm_bnb_ros.core.smooth.smooth_ascent`.

Pure Python over a workspace of the objective (``value_grad(w)`` and ``full(w)``, each one
fused kernel call, and their ``evaluations`` count: :class:`cm_bnb_ros.core.smooth._Workspace`
or :class:`cm_bnb_ros.core._smooth_blur.BlurWorkspace`); the method is documented in
:func:`~cm_bnb_ros.core.smooth.smooth_ascent`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from cm_bnb_ros.errors import SolverError


def _newton_step(g: np.ndarray, hess: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Saddle-free Newton ascent step ``sum_k v_k (v_k . g) / |lambda_k|`` and the matrix
    ``V |Lambda| V^T`` of its model; whether the Hessian is negative definite."""
    lam, vec = np.linalg.eigh(0.5 * (hess + hess.T))
    mag = np.abs(lam)
    floor = max(float(mag.max()) * 1e-8, 1e-300)
    mag = np.maximum(mag, floor)
    step = vec @ ((vec.T @ g) / mag)
    return step, (vec * mag) @ vec.T, bool(np.all(lam < 0))


class _Run:
    """State of one trust-region Newton run (see
    :func:`~cm_bnb_ros.core.smooth.smooth_ascent`); ``run()`` leaves the end point in
    ``w``, its value and gradient in ``f``, ``g``."""

    def __init__(self, ws: Any, w0: np.ndarray, *, xtol: float, gtol: float,
                 max_evaluations: int, deadline: float, time_limit: float, radius: float,
                 reuse: float, h: float, reward: bool) -> None:
        self.ws, self.xt, self.gt, self.max_ev = ws, xtol, gtol, max_evaluations
        self.deadline, self.tl, self.radius, self.reuse = deadline, time_limit, radius, reuse
        self.stop_radius = max(xtol, 1e-12 * h)
        f, g, hess = ws.full(w0)
        if not (math.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(hess))):
            raise SolverError(
                f"the {'reward' if reward else 'contrast'} is not finite at the start omega="
                f"{w0.tolist()} (the reward's exp(H) overflows for pixels with H > ~709); use "
                "method='gd', a larger sigma, or fewer events")
        self.w, self.f, self.g, self.hess, self.f0 = w0.copy(), f, g, hess, f
        self.iterations, self.n_hess, self.converged, self.message = 0, 1, False, ""

    def run(self) -> "_Run":
        ws = self.ws
        since_full = 0.0  # distance moved since the Hessian was evaluated
        while True:
            if self.gt > 0 and float(np.max(np.abs(self.g))) <= self.gt:
                self.converged, self.message = True, f"gradient below gtol={self.gt:g}"
                return self
            p, model, concave = _newton_step(self.g, self.hess)
            pn = float(np.linalg.norm(p))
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
            d = p * min(1.0, self.radius / pn)
            dn = float(np.linalg.norm(d))
            pred = float(self.g @ d - 0.5 * d @ model @ d)
            chord = concave and since_full + dn <= self.reuse
            if chord:  # a short step: keep the Hessian, it barely changes there (a chord step)
                f1, g1 = ws.value_grad(self.w + d)
                h1 = self.hess
            else:
                f1, g1, h1 = ws.full(self.w + d)
                self.n_hess += 1
            ok = math.isfinite(f1) and np.all(np.isfinite(g1)) and np.all(np.isfinite(h1))
            rho = (f1 - self.f) / pred if ok and pred > 0 else -1.0
            if ok and f1 > self.f and rho > 1e-4:
                self.w, self.f, self.g, self.hess = self.w + d, f1, g1, h1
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
