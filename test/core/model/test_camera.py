"""CameraModel pickles as its fields only (what the worker pool sends), without its cached
bearing table."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from cm_bnb_ros.core.model.camera import DAVIS240C, CameraModel


def fresh_davis() -> CameraModel:
    d = DAVIS240C
    return CameraModel(d.fx, d.fy, d.cx, d.cy, d.width, d.height, d.dist)


def test_pickle_round_trip_leaves_out_the_cached_table():
    cam = fresh_davis()
    table = cam.bearing_table  # fills the cache (180 x 240 x 3 float64, ~1 MB)
    assert "bearing_table" in cam.__dict__
    state = cam.__getstate__()
    assert set(state) == {"fx", "fy", "cx", "cy", "width", "height", "dist"}
    blob = pickle.dumps(cam)
    assert len(blob) < 1000
    back = pickle.loads(blob)
    assert back == cam and type(back) is CameraModel
    assert (back.fx, back.dist, back.width) == (cam.fx, cam.dist, cam.width)
    assert "bearing_table" not in back.__dict__
    np.testing.assert_array_equal(back.bearing_table, table)  # rebuilt on first use


def test_copies_share_the_fields_not_the_cache():
    cam = fresh_davis()
    _ = cam.bearing_table
    for other in (copy.copy(cam), copy.deepcopy(cam)):
        assert other == cam and "bearing_table" not in other.__dict__


def test_unpickled_model_stays_frozen():
    back = pickle.loads(pickle.dumps(fresh_davis()))
    with pytest.raises(dataclasses.FrozenInstanceError):
        back.fx = 1.0  # type: ignore[misc]
