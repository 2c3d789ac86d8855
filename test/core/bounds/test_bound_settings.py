"""Tests of cm_bnb_ros.core.bounds.settings: the coupled bounds' settings checks (keyed
ConfigErrors, the same for BnBConfig and the pair bounder) and that the module imports no
numba (the front ends check settings before anything is solved)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from cm_bnb_ros.core.bounds.settings import PAIR_TILES, check_coupled_bounds, check_tile
from cm_bnb_ros.errors import ConfigError


@pytest.mark.parametrize("args, key, text", [
    ((-0.5, 0.0, 16), "taylor_radius",
     "taylor_radius must be a finite number >= 0 (pixels per sigma); got -0.5"),
    ((2.0, math.inf, 16), "pair_radius",
     "pair_radius must be a finite number >= 0 (pixels per sigma); got inf"),
    ((2.0, math.nan, 16), "pair_radius", "pair_radius must be a finite number >= 0"),
    ((True, 0.0, 16), "taylor_radius", "taylor_radius must be a finite number >= 0"),
    (("2", 0.0, 16), "taylor_radius", "taylor_radius must be a finite number >= 0"),
    ((2.0, 0.0, 12), "pair_tile", "pair_tile must be one of (4, 8, 16, 32, 64) pixels; got 12"),
    ((2.0, 0.0, True), "pair_tile", "pair_tile must be one of"),
    ((2.0, 0.0, 16.5), "pair_tile", "pair_tile must be one of"),
])
def test_bad_values_are_refused_with_their_key(args, key, text):
    with pytest.raises(ConfigError) as exc:
        check_coupled_bounds(*args)
    assert exc.value.key == key and str(exc.value).startswith(text), str(exc.value)


def test_good_values_pass():
    for tile in PAIR_TILES:
        check_coupled_bounds(0, np.float64(1.5), tile)
        check_tile(np.int64(tile))
    with pytest.raises(ConfigError, match="^tile must be one of"):
        check_tile(3)


def test_the_module_imports_no_numba():
    code = ("import sys; import cm_bnb_ros.core.bounds.settings, cm_bnb_ros.pipeline.solving; "
            "from cm_bnb_ros.pipeline.solving import SolveSettings; "
            "SolveSettings(method='bnb-continuous', pair_radius=1.5); "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
