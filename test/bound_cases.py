"""Shared cases of the bound property tests (test_bounds_*.py): random windows, boxes and
points sampled in a box (hypothesis strategies and plain helpers); and the settings the
core's tests give the solvers' configs (:func:`bnb_config`, :func:`local_config`)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.problem import Problem
from cm_bnb_ros.core.model.synthetic import synthetic_events

CAM = CameraModel(40.0, 42.0, 15.3, 11.7, 32, 24, dist=(-0.2, 0.05, 0.001, -0.001, 0.0))
SETTINGS = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: The eight child offsets of a box, in units of the child's half-width.
OFFSETS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)]) * 2.0 - 1.0


def make_problem(seed: int, n: int, w, t_ref: str = "start") -> Problem:
    """A synthetic 10 ms window of ``n`` events of :data:`CAM` turning at ``w`` (rad/s)."""
    t, x, y, _ = synthetic_events(CAM, w, n, 0.01, n_segments=3, noise_fraction=0.2, seed=seed)
    return Problem.from_events(t, x, y, CAM, t_ref=t_ref)


windows = st.builds(
    make_problem,
    seed=st.integers(0, 10_000),
    n=st.integers(5, 250),
    w=st.tuples(*[st.floats(-15, 15)] * 3),
    t_ref=st.sampled_from(["start", "middle"]),
)
centres = st.tuples(*[st.floats(-20, 20)] * 3).map(np.array)
halves = st.floats(1e-4, 8.0)


def sample_box(rng: np.random.Generator, c: np.ndarray, h: float, k: int = 40) -> np.ndarray:
    """float64 (k + 9, 3): ``k`` uniform points of the box ``c + [-h, h]^3``, its corners
    and its centre (rad/s)."""
    pts = c + rng.uniform(-h, h, (k, 3))
    return np.vstack([pts, c + h * OFFSETS, c[None]])


#: The front-end settings of BnBConfig (required there) as the core's tests give them: the
#: values its defaults held before they became required.
BNB_SETTINGS = dict(tol=1e-3, rel_tol=0.0, objective="discrete", taylor_radius=2.0,
                    pair_radius=0.0, pair_tile=16, local_incumbent=True, multistart=True)
#: Likewise for LocalConfig (``r_max`` None: no clipping).
LOCAL_SETTINGS = dict(method="gd", r_max=None, max_iterations=60, time_limit=math.inf,
                      xtol=1e-6)


def bnb_config(**kw):
    """A :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` of :data:`BNB_SETTINGS` and ``kw``."""
    from cm_bnb_ros.core.search.bnb import BnBConfig

    return BnBConfig(**{**BNB_SETTINGS, **kw})


def local_settings(**kw) -> dict:
    """Give :data:`LOCAL_SETTINGS` updated by ``kw``, as solve_local's keywords."""
    return {**LOCAL_SETTINGS, **kw}


def local_config(**kw):
    """A :class:`~cm_bnb_ros.core.local.LocalConfig` of :data:`LOCAL_SETTINGS` and ``kw``."""
    from cm_bnb_ros.core.local import LocalConfig

    return LocalConfig(**local_settings(**kw))
