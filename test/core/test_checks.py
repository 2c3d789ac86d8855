"""Tests of cm_bnb_ros.core.checks: the shared settings checks (keyed ConfigErrors, one
message per kind of value, normalised values) and that the module imports no numba."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from cm_bnb_ros.core.checks import (check_count, check_flag, check_nonnegative, check_rate,
                                    check_seconds, check_tolerances)
from cm_bnb_ros.errors import ConfigError


@pytest.mark.parametrize("call, key, text", [
    (lambda: check_rate(0.0, "r_max"), "r_max", "r_max must be a positive finite rate (rad/s); got 0.0"),
    (lambda: check_rate(-2, "r_max"), "r_max", "r_max must be a positive finite rate"),
    (lambda: check_rate(math.inf, "r"), "r", "r must be a positive finite rate (rad/s); got inf"),
    (lambda: check_rate(math.nan, "r"), "r", "r must be a positive finite rate"),
    (lambda: check_rate(True, "r"), "r", "r must be a positive finite rate (rad/s); got True"),
    (lambda: check_rate("3", "r"), "r", "r must be a positive finite rate (rad/s); got '3'"),
    (lambda: check_nonnegative(-1e-9, "gtol"), "gtol", "gtol must be a finite number >= 0; got"),
    (lambda: check_nonnegative(math.inf, "x", " (px)"), "x", "x must be a finite number >= 0 (px); got inf"),
    (lambda: check_nonnegative(None, "x"), "x", "x must be a finite number >= 0; got None"),
    (lambda: check_tolerances(-1.0, 0.1), "tol", "tol must be a finite number >= 0; got -1.0"),
    (lambda: check_tolerances(0.1, math.nan), "rel_tol", "rel_tol must be a finite number >= 0"),
    (lambda: check_tolerances(0, 0.0), "tol", "tol and rel_tol cannot both be 0 (the search"),
    (lambda: check_seconds(0.0, "time_limit"), "time_limit", "time_limit must be > 0 seconds; got 0.0"),
    (lambda: check_seconds(math.nan, "t"), "t", "t must be > 0 seconds; got nan"),
    (lambda: check_seconds(-math.inf, "t"), "t", "t must be > 0 seconds"),
    (lambda: check_seconds(True, "t", " (inf: never)"), "t", "t must be > 0 seconds (inf: never); got True"),
    (lambda: check_seconds("1", "t"), "t", "t must be > 0 seconds; got '1'"),
    (lambda: check_seconds(math.inf, "w", finite=True), "w",
     "w must be a finite number of seconds > 0; got inf"),
    (lambda: check_seconds(0, "w", finite=True), "w", "w must be a finite number of seconds > 0"),
    (lambda: check_count(0, "n"), "n", "n must be an integer >= 1; got 0"),
    (lambda: check_count(2.5, "n"), "n", "n must be an integer >= 1; got 2.5"),
    (lambda: check_count(math.inf, "n"), "n", "n must be an integer >= 1; got inf"),
    (lambda: check_count(True, "n"), "n", "n must be an integer >= 1; got True"),
    (lambda: check_count(np.bool_(True), "n"), "n", "n must be an integer >= 1"),
    (lambda: check_count("5", "n"), "n", "n must be an integer >= 1; got '5'"),
    (lambda: check_count(9, "n", 10, " (events)"), "n", "n must be an integer >= 10 (events); got 9"),
    (lambda: check_flag(1, "f"), "f", "f must be true or false; got 1"),
    (lambda: check_flag("yes", "f"), "f", "f must be true or false; got 'yes'"),
])
def test_bad_values_are_refused_with_their_key(call, key, text):
    with pytest.raises(ConfigError) as exc:
        call()
    assert exc.value.key == key and str(exc.value).startswith(text), str(exc.value)


def test_tolerances_name_the_other_setting_as_a_front_end_does():
    with pytest.raises(ConfigError) as exc:
        check_tolerances(0.0, 0.0)
    assert exc.value.renamed({"tol": "--tol", "rel_tol": "--rel-tol"}).startswith(
        "--tol and --rel-tol cannot both be 0")


def test_good_values_pass_normalised():
    assert check_rate(np.float32(2.5), "r") == 2.5 and type(check_rate(3, "r")) is float
    assert check_nonnegative(0, "x") == 0.0 and type(check_nonnegative(np.int64(2), "x")) is float
    assert check_tolerances(0, 0, both_zero=True) == (0.0, 0.0)
    assert check_tolerances(np.float64(1e-3), 0) == (1e-3, 0.0)
    assert check_seconds(math.inf, "t") == math.inf and type(check_seconds(2, "t")) is float
    assert check_seconds(np.float32(0.5), "w", finite=True) == 0.5
    for v in (7, np.int64(7), 7.0, np.float32(7.0)):
        assert check_count(v, "n") == 7 and type(check_count(v, "n")) is int
    assert check_count(10, "n", 10) == 10
    assert check_flag(np.bool_(False), "f") is False and check_flag(True, "f") is True


def test_the_module_imports_no_numba():
    code = "import sys; import cm_bnb_ros.core.checks; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
