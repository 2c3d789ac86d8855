"""The checks that settings of several owners share (imports no numba).

A setting such as the search radius or the time limit appears in more than one frozen
config: :class:`~cm_bnb_ros.pipeline.solving.SolveSettings` (the front ends' settings,
checked before any solver module loads), :class:`~cm_bnb_ros.core.search.bnb.BnBConfig` and
:class:`~cm_bnb_ros.core.local.LocalConfig`. Each kind of value is checked here, once,
with one message, so that every owner says the same thing about it:

* :func:`check_rate` -- a positive finite angular rate (rad/s), e.g. ``r_max``;
* :func:`check_nonnegative` -- a finite number >= 0, e.g. a tolerance;
* :func:`check_tolerances` -- a BnB's ``tol`` and ``rel_tol`` (not both 0);
* :func:`check_seconds` -- a duration > 0 seconds, inf allowed (a time limit) or not;
* :func:`check_count` -- an integer >= a least value (a budget);
* :func:`check_flag` -- True or False.

Each raises :class:`~cm_bnb_ros.errors.ConfigError` keyed by the setting's name in its
owner (front ends rename it: :meth:`~cm_bnb_ros.errors.ConfigError.renamed`) and returns
the value normalised (``float``, ``int`` or ``bool``).
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np

from cm_bnb_ros.errors import ConfigError

__all__ = ["check_rate", "check_nonnegative", "check_tolerances", "check_seconds",
           "check_count", "check_flag"]


def _real(value) -> bool:
    return isinstance(value, Real) and not isinstance(value, (bool, np.bool_))


def check_rate(value, key: str) -> float:
    """A positive finite angular rate, rad/s (an int or float, not a bool or a string)."""
    if not (_real(value) and math.isfinite(value) and value > 0):
        raise ConfigError(f"must be a positive finite rate (rad/s); got {value!r}", key=key)
    return float(value)


def check_nonnegative(value, key: str, note: str = "") -> float:
    """A finite number >= 0; ``note`` (e.g. ``" (pixels per sigma)"``) follows the rule in
    the message."""
    if not (_real(value) and math.isfinite(value) and value >= 0):
        raise ConfigError(f"must be a finite number >= 0{note}; got {value!r}", key=key)
    return float(value)


def check_tolerances(tol, rel_tol, *, both_zero: bool = False) -> tuple[float, float]:
    """A BnB's absolute and relative tolerances (keys ``tol`` and ``rel_tol``): each finite
    and >= 0, and not both 0 (the search would not terminate) unless ``both_zero``."""
    t = check_nonnegative(tol, "tol")
    r = check_nonnegative(rel_tol, "rel_tol")
    if not both_zero and t == 0 and r == 0:
        raise ConfigError("and {rel_tol} cannot both be 0 (the search would not terminate)",
                          key="tol")
    return t, r


def check_seconds(value, key: str, note: str = "", *, finite: bool = False) -> float:
    """A duration > 0 seconds; ``inf`` is allowed (no limit; ``note`` may say what it
    means, e.g. ``" (inf: never)"``) unless ``finite`` (a length, such as a window's)."""
    if finite:
        if not (_real(value) and math.isfinite(value) and value > 0):
            raise ConfigError(f"must be a finite number of seconds > 0{note}; got {value!r}",
                              key=key)
    elif not (_real(value) and value > 0):  # nan fails the comparison
        raise ConfigError(f"must be > 0 seconds{note}; got {value!r}", key=key)
    return float(value)


def check_count(value, key: str, least: int = 1, note: str = "") -> int:
    """An integer >= ``least`` (an integral float such as ``7.0`` is accepted; a bool is
    not); ``note`` (e.g. ``" (boxes expanded per window)"``) follows the rule."""
    if isinstance(value, Integral) and not isinstance(value, (bool, np.bool_)):
        ok = value >= least
    else:
        ok = _real(value) and math.isfinite(value) and float(value).is_integer() and value >= least
    if not ok:
        raise ConfigError(f"must be an integer >= {least}{note}; got {value!r}", key=key)
    return int(value)


def check_flag(value, key: str) -> bool:
    """True or False (a numpy bool too; not 0/1 or a string)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"must be true or false; got {value!r}", key=key)
    return bool(value)
