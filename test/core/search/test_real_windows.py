"""The solver on real event data (Event Camera Dataset windows in ../shared/data/real).

A full 240x180 window is beyond what the search certifies in test time (see
bench/results/solver.md), so this uses a real 64x48 crop of the shapes_rotation window: the
lens model is kept and the principal point shifted, so every event keeps its true bearing.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import requires_shared, shared_dir

from bound_cases import bnb_config, local_config
from cm_bnb_ros.core.search.bnb import solve_bnb
from cm_bnb_ros.core.result import Status
from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel
from cm_bnb_ros.core.model.images import discrete_contrast, discrete_image
from cm_bnb_ros.core.local import solve_local
from cm_bnb_ros.core.model.problem import Problem

X0, Y0, W, H, T = 80, 50, 64, 48, 0.01
R_MAX = 6.0
REL_TOL = 0.02


@pytest.fixture(scope="module")
def crop():
    d = np.loadtxt(shared_dir() / "data" / "real" / "stppp_shapes_rotation" / "events.txt")
    t0 = d[0, 0]
    m = (d[:, 0] < t0 + T) & (d[:, 1] >= X0) & (d[:, 1] < X0 + W) & (d[:, 2] >= Y0) & (d[:, 2] < Y0 + H)
    e = d[m]
    cam = CameraModel(DAVIS240C.fx, DAVIS240C.fy, DAVIS240C.cx - X0, DAVIS240C.cy - Y0, W, H, DAVIS240C.dist)
    return Problem.from_events(e[:, 0], (e[:, 1] - X0).astype(np.int64), (e[:, 2] - Y0).astype(np.int64), cam)


@requires_shared
def test_bnb_on_real_crop_beats_zero_and_local_baselines(crop):
    p = crop
    assert p.n_events > 300
    res = solve_bnb(p, bnb_config(r_max=R_MAX, tol=0.0, rel_tol=REL_TOL, local_incumbent=False))
    assert res.status == Status.OPTIMAL
    tol = REL_TOL * res.contrast
    c0 = discrete_contrast(p, [0, 0, 0])
    assert res.contrast > 1.2 * c0  # motion compensation is much sharper than none
    for method in ("gd", "rw"):
        loc = solve_local(p, local_config(method=method, r_max=R_MAX))
        assert loc.contrast <= res.contrast + tol
    # sharper image: the same events fall on fewer pixels than without compensation
    img_bnb = discrete_image(p, res.omega)
    img_0 = discrete_image(p, [0, 0, 0])
    assert np.count_nonzero(img_bnb) < np.count_nonzero(img_0)
    assert img_bnb.max() >= img_0.max()
