"""What the solver benchmarks share beyond ``_harness.py``: the windows they bound and the
solver settings they state.

* :data:`BNB_SETTINGS` and :func:`bnb_config`, :data:`LOCAL_SETTINGS` and
  :func:`local_config` -- what ``BnBConfig`` / ``LocalConfig``'s (now required) front-end
  settings defaulted to; a run gives the ones it sets.
* :data:`SHARED`, :data:`REAL`, :data:`REAL_R_MAX` -- the real Event Camera Dataset windows
  in ``../shared/data/real`` and the r_max of each (the paper's, Sec. 4.3.1);
  :func:`real_events` and :func:`real_problem` -- one of them read and as a ``Problem``
  (DAVIS240C intrinsics).
* :data:`SYN_TRUTH` and :func:`synthetic_window` -- the solver benchmark's simulated
  DAVIS240C windows (40 segments, 5 % noise, 10 ms); :func:`warm_up_problem` -- the small
  window the scripts compile on before anything is timed.
* :func:`bound_windows` -- the bound benchmarks' windows (every real one whole, and the 50k
  synthetic one).

The package is imported only when a function is called (after the script's
``use_this_tree()``), so ``bench_local.py``'s runner of another tree can import this module.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from _harness import REPO

__all__ = ["BNB_SETTINGS", "LOCAL_SETTINGS", "bnb_config", "local_config", "DEG", "SHARED", "REAL",
           "REAL_R_MAX", "real_events", "real_problem", "SYN_TRUTH", "synthetic_window",
           "warm_up_problem", "bound_windows"]

#: What BnBConfig's (now required) front-end settings defaulted to; the runs give the ones
#: they set.
BNB_SETTINGS = dict(tol=1e-3, rel_tol=0.0, objective="discrete", taylor_radius=2.0, pair_radius=0.0,
                    pair_tile=16, local_incumbent=True, multistart=True)
#: Likewise LocalConfig's.
LOCAL_SETTINGS = dict(r_max=None, max_iterations=60, time_limit=math.inf, xtol=1e-6)


def bnb_config(**kw):
    """A ``BnBConfig`` of :data:`BNB_SETTINGS` updated by ``kw``."""
    from cm_bnb_ros.core.search.bnb import BnBConfig

    return BnBConfig(**{**BNB_SETTINGS, **kw})


def local_config(**kw):
    """A ``LocalConfig`` of :data:`LOCAL_SETTINGS` updated by ``kw``."""
    from cm_bnb_ros.core.local import LocalConfig

    return LocalConfig(**{**LOCAL_SETTINGS, **kw})


DEG = np.pi / 180.0  # radians per degree
SHARED = REPO.parent / "shared" / "data" / "real"
#: the real sequences, in the order the tables list them
REAL = ("stppp_dynamic_rotation", "stppp_shapes_rotation", "eventemin_poster_6dof",
        "eventemin_poster_translation")
#: r_max per real sequence: the maximum angular rates the paper quotes (Sec. 4.3.1); shapes
#: (and translation) are not in the paper and get poster's 1000 deg/s.
REAL_R_MAX = {"stppp_dynamic_rotation": 500 * DEG, "stppp_shapes_rotation": 1000 * DEG,
              "eventemin_poster_6dof": 1000 * DEG, "eventemin_poster_translation": 1000 * DEG}


def real_events(name: str) -> np.ndarray | None:
    """The ``(N, 4)`` rows ``t x y p`` of real window ``name``; None where the data are not here."""
    f = SHARED / name / "events.txt"
    return np.loadtxt(f) if f.exists() else None


def real_problem(d: np.ndarray, *, t_ref: str = "start", max_events: int | None = None):
    """The ``Problem`` of real events ``d`` (:func:`real_events`; DAVIS240C), uniformly
    subsampled (seed 0) to ``max_events`` if that is smaller."""
    from cm_bnb_ros.core.model.camera import DAVIS240C
    from cm_bnb_ros.core.model.problem import Problem

    return Problem.from_events(d[:, 0], d[:, 1].astype(np.int64), d[:, 2].astype(np.int64), DAVIS240C,
                               max_events=max_events, seed=0, t_ref=t_ref)


SYN_TRUTH = (1.0, -2.0, 1.5)  # rad/s, the synthetic windows' angular velocity


def synthetic_window(n: int, seed: int, *, truth=SYN_TRUTH, t_ref: str = "start", camera=None,
                     duration: float = 0.01, n_segments: int = 40):
    """The ``Problem`` of a simulated window of ``n`` events (``synthetic_events`` on
    ``camera``, default DAVIS240C: ``n_segments`` segments, 5 % noise, ``duration`` s,
    ``seed``) rotating at ``truth``."""
    from cm_bnb_ros.core.model.camera import DAVIS240C
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.core.model.synthetic import synthetic_events

    camera = camera or DAVIS240C
    t, x, y, _ = synthetic_events(camera, truth, n, duration, n_segments=n_segments,
                                  noise_fraction=0.05, seed=seed)
    return Problem.from_events(t, x, y, camera, t_ref=t_ref)


def warm_up_problem():
    """The 500-event window (1, 0, 0) rad/s, seed 1, the scripts solve first (compilation is
    not timed)."""
    from cm_bnb_ros.core.model.camera import DAVIS240C
    from cm_bnb_ros.core.model.problem import Problem
    from cm_bnb_ros.core.model.synthetic import synthetic_events

    t, x, y, _ = synthetic_events(DAVIS240C, [1, 0, 0], 500, 0.01, seed=1)
    return Problem.from_events(t, x, y, DAVIS240C)


def bound_windows(names: set[str] | None, t_ref: str) -> Iterator[tuple[str, object]]:
    """Yield the bound benchmarks' windows as ``(name, Problem)``: every real window (all its
    events, where the data exist) and ``synthetic``, the solver benchmark's 50k-event window;
    only those in ``names`` unless it is empty or None."""
    for name in REAL:
        if names and name not in names:
            continue
        d = real_events(name)
        if d is not None:
            yield name, real_problem(d, t_ref=t_ref)
    if not names or "synthetic" in names:
        yield "synthetic", synthetic_window(50_000, 50_000, t_ref=t_ref)
