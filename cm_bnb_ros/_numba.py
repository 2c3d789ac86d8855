"""Numba set-up shared by every kernel module.

Import numba only through this module: it fixes the on-disk cache directory before numba
is first imported, so compiled kernels are reused across processes (worker pools) and
sessions. Nothing is compiled at import time: kernels are lazily typed (``njit`` without
signatures) and compile at their first call, or in :func:`warm_up`-style initialisers.

Environment:
    ``CM_BNB_NUMBA_CACHE_DIR``: cache directory (default
    ``$XDG_CACHE_HOME/cm_bnb_ros/numba``, ``~/.cache/cm_bnb_ros/numba`` without it).
    ``NUMBA_CACHE_DIR`` set (non-empty) by the user takes precedence.

The directory also holds when numba was imported before this module (numba reads its
environment once, at its own import): numba's config is set to it before any kernel is
decorated, which is when a kernel's cache location is fixed.
"""

from __future__ import annotations

import os
from pathlib import Path

_DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cm_bnb_ros" / "numba"
CACHE_DIR = Path(os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("CM_BNB_NUMBA_CACHE_DIR")
                 or _DEFAULT_CACHE)
os.environ["NUMBA_CACHE_DIR"] = str(CACHE_DIR)  # for numba's first import, and workers

import numba  # noqa: E402  (must follow the cache-dir set-up)
from numba import njit as _njit  # noqa: E402

if numba.config.CACHE_DIR != str(CACHE_DIR):  # numba was imported first, with another
    numba.config.CACHE_DIR = str(CACHE_DIR)

__all__ = ["CACHE_DIR", "numba", "kernel", "set_num_threads"]


def kernel(fn=None, *, parallel: bool = False):
    """Decorate a private kernel: ``njit(cache=True, nogil=True)``, compiled lazily."""

    def wrap(f):
        return _njit(cache=True, nogil=True, parallel=parallel, fastmath=False)(f)

    return wrap(fn) if fn is not None else wrap


def set_num_threads(n: int) -> None:
    """Limit numba's parallel threads (never more than numba's configured maximum)."""
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
