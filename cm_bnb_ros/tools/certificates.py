"""The certificates of a run's windows: how many are certified, their relative gaps and
certified radii (``cm-bnb estimate``'s summary line and JSON; ROS-free).

* :func:`relative_gap` -- a window's ``gap / |C|`` of its method's objective;
* :class:`CertificateTally` -- the windows' certificates added one by one, summarised;
* :func:`format_certificate` -- the summary's ``certified`` line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cm_bnb_ros.core.result import WindowResult

__all__ = ["relative_gap", "CertificateTally", "format_certificate"]


def relative_gap(record: WindowResult) -> float:
    """The relative gap ``gap / |C|`` of a window's certificate, ``C`` the value of the
    method's objective at its omega (the record's ``objective``; the record's ``contrast``
    may be another objective's); 0 for ``gap == 0``, inf for ``C == 0 < gap``, NaN
    without a certificate (local methods, unsolved windows) or without ``objective`` (a
    record read back from a results file, which keeps no objective)."""
    gap, ub, objective = float(record.gap), float(record.upper_bound), float(record.objective)
    if not (math.isfinite(gap) and math.isfinite(ub) and math.isfinite(objective)):
        return math.nan
    if gap == 0.0:
        return 0.0
    return math.inf if objective == 0.0 else gap / abs(objective)


@dataclass
class CertificateTally:
    """The certificates of a BnB run's windows, added one by one (:meth:`add`).

    Attributes:
        tol, rel_tol: the run's tolerances (a window is certified, status ``optimal``,
            when ``upper_bound <= C + max(tol, rel_tol * C)``).
        solved: windows with an estimate (not skipped / error).
        certified: of those, the certified ones.
        rel_gaps: the finite or infinite :func:`relative_gap` of every solved window that
            has one, in the order added.
        radii: the ``certified_radius`` (rad/s) of every solved window that has one.
    """

    tol: float
    rel_tol: float
    solved: int = 0
    certified: int = 0
    rel_gaps: list[float] = field(default_factory=list)
    radii: list[float] = field(default_factory=list)

    def add(self, record: WindowResult) -> None:
        """Count ``record`` (unsolved windows are not counted)."""
        if not record.ok:
            return
        self.solved += 1
        self.certified += int(record.certified)
        g = relative_gap(record)
        if not math.isnan(g):
            self.rel_gaps.append(g)
        if not math.isnan(record.certified_radius):
            self.radii.append(float(record.certified_radius))

    def summary(self) -> dict:
        """JSON-ready: ``solved``, ``certified``, ``tol``, ``rel_tol``, ``with_gap`` (windows
        with a gap), ``rel_gap_median`` and ``rel_gap_max`` (None where there is no gap or
        the value is not finite), ``with_radius`` (windows with a certified radius),
        ``certified_radius_median`` and ``certified_radius_max`` (rad/s; None without)."""
        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        g = np.asarray(self.rel_gaps, np.float64)
        r = np.asarray(self.radii, np.float64)
        return {"solved": self.solved, "certified": self.certified, "tol": self.tol,
                "rel_tol": self.rel_tol, "with_gap": int(g.size),
                "rel_gap_median": finite(float(np.median(g))) if g.size else None,
                "rel_gap_max": finite(float(g.max())) if g.size else None,
                "with_radius": int(r.size),
                "certified_radius_median": float(np.median(r)) if r.size else None,
                "certified_radius_max": float(r.max()) if r.size else None}


def _percent(v: float | None) -> str:
    if v is None:
        return "n/a"
    p = 100.0 * v
    return f"{p:.3g} %" if p < 100.0 else f"{p:,.0f} %"


def format_certificate(cert: dict | None, method: str) -> str:
    """What the summary's ``certified`` line says, e.g. ``3 of 120 windows at rel gap <= 1
    %; median rel gap 45 %, max 130 %; certified radius median 4.2 rad/s, max 9.1`` (no
    angular velocity farther than the radius from a window's estimate beats it beyond the
    tolerance); ``cert`` is :meth:`CertificateTally.summary`
    (None: ``method`` is a local one, without a certificate)."""
    if cert is None:
        return f"none ({method} is a local method: no certificate)"
    tol, rel = cert["tol"], cert["rel_tol"]
    if tol == 0:
        at = f"rel gap <= {_percent(rel)}"
    elif rel == 0:
        at = f"gap <= {tol:g}"
    else:
        at = f"gap <= max({tol:g}, {_percent(rel)} of the contrast)"
    line = f"{cert['certified']} of {cert['solved']} windows at {at}"
    if cert["with_gap"] == 0:
        return line + "; no gaps"
    med, top = cert["rel_gap_median"], cert["rel_gap_max"]
    line += (f"; median rel gap {'inf' if med is None else _percent(med)}, "
             f"max {'inf' if top is None else _percent(top)}")
    if cert.get("with_radius"):
        line += (f"; certified radius median {cert['certified_radius_median']:.3g} rad/s, "
                 f"max {cert['certified_radius_max']:.3g}")
    return line
