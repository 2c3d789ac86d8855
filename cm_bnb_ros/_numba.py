"""Numba set-up shared by every kernel module.

Import numba only through this module: it fixes the on-disk cache directory before numba
is first imported, so compiled kernels are reused across processes (worker pools) and
sessions. Nothing is compiled at import time: kernels are lazily typed (``njit`` without
signatures) and compile at their first call, or in :func:`warm_up`-style initialisers
(``python -m cm_bnb_ros.node.precompile`` runs the node's ahead of its first start).

Environment:
    ``CM_BNB_NUMBA_CACHE_DIR``: cache directory (default
    ``$XDG_CACHE_HOME/cm_bnb_ros/numba``, ``~/.cache/cm_bnb_ros/numba`` without it): a
    per-user cache, never the source tree or an install space (which may be read-only).
    ``NUMBA_CACHE_DIR`` set (non-empty) by the user takes precedence.

The directory also holds when numba was imported before this module (numba reads its
environment once, at its own import): numba's config is set to it before any kernel is
decorated, which is when a kernel's cache location is fixed.

**One cache for every copy of the package.** Numba files a kernel's cache under a hash of
its source folder's absolute path, so the venv's editable install, a colcon install space
(a copy) and a ``--symlink-install`` one (links under ``build/``) would each compile
everything again. The package's kernels are filed by module instead
(``<dir>/cm_bnb_ros/core/model/images.<kernel>-<line>.py311.nbi``, :class:`_PackageLocator`),
so a cache compiled from one copy serves the others. This is safe because numba checks
an index's stamp of the source file (numba 0.68: the SHA-256 of its content; older ones:
its mtime and size) and keys each compiled overload by its signature, the target CPU and
the function's bytecode: a copy with other content misses (and recompiles, rewriting the
index), and an equal copy loads what the first compiled.

:class:`CacheState` and :func:`warm_up_note` say, after a warm-up, whether its kernels came
from this cache or were compiled, and why (the node logs it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

_XDG = os.environ.get("XDG_CACHE_HOME", "")
_DEFAULT_CACHE = (Path(_XDG) if os.path.isabs(_XDG) else Path.home() / ".cache") / "cm_bnb_ros" / "numba"
CACHE_DIR = Path(os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("CM_BNB_NUMBA_CACHE_DIR")
                 or _DEFAULT_CACHE)
os.environ["NUMBA_CACHE_DIR"] = str(CACHE_DIR)  # for numba's first import, and workers

import numba  # noqa: E402  (must follow the cache-dir set-up)
from numba import njit as _njit  # noqa: E402

if numba.config.CACHE_DIR != str(CACHE_DIR):  # numba was imported first, with another
    numba.config.CACHE_DIR = str(CACHE_DIR)

__all__ = ["CACHE_DIR", "PACKAGE", "numba", "kernel", "set_num_threads", "CacheState",
           "warm_up_note"]

#: The package whose kernels are filed by module (the top folder of their cache).
PACKAGE = __name__.split(".")[0]


def _module_folder(module: str | None) -> Path | None:
    """The cache sub-folder of a kernel defined in ``module`` (``cm_bnb_ros/core/model``
    for ``cm_bnb_ros.core.model.images``); None outside the package."""
    if not module or not module.startswith(PACKAGE + "."):
        return None
    return Path(*module.split(".")[:-1])


try:
    from numba.core import caching as _caching

    class _PackageLocator(_caching.UserProvidedCacheLocator):
        """Numba's locator for ``numba.config.CACHE_DIR``, filing the package's kernels by
        module rather than by the hash of their folder's absolute path (see the module
        docstring); for functions outside the package it declines (numba's own apply)."""

        def __init__(self, py_func, py_file) -> None:
            super().__init__(py_func, py_file)
            self._cache_path = os.path.join(numba.config.CACHE_DIR,
                                            str(_module_folder(py_func.__module__)))

        @classmethod
        def from_function(cls, py_func, py_file):
            if _module_folder(getattr(py_func, "__module__", None)) is None:
                return None
            return super().from_function(py_func, py_file)

    if not any(getattr(c, "__name__", "") == "_PackageLocator"
               for c in _caching.CacheImpl._locator_classes):
        _caching.CacheImpl._locator_classes.insert(0, _PackageLocator)
    LOCATOR_INSTALLED = True
except (ImportError, AttributeError):  # pragma: no cover - a numba without this API
    LOCATOR_INSTALLED = False  # numba's path-keyed cache: each copy compiles its own


def kernel(fn=None, *, parallel: bool = False):
    """Decorate a private kernel: ``njit(cache=True, nogil=True)``, compiled lazily."""

    def wrap(f):
        return _njit(cache=True, nogil=True, parallel=parallel, fastmath=False)(f)

    return wrap(fn) if fn is not None else wrap


def set_num_threads(n: int) -> None:
    """Limit numba's parallel threads (never more than numba's configured maximum)."""
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))


# ------------------------------------------------------------------ what the cache holds
@dataclass(frozen=True)
class CacheState:
    """The package's kernel indexes in the cache at one moment.

    Attributes:
        directory: the cache directory (``numba.config.CACHE_DIR``).
        indexes: each index file (``*.nbi``, one per kernel, relative to ``directory``)
            -> its ``(st_mtime_ns, st_size)``; numba rewrites a kernel's index whenever it
            compiles (and caches) one of its signatures.
    """

    directory: Path
    indexes: dict[str, tuple[int, int]] = field(default_factory=dict)

    @classmethod
    def now(cls) -> CacheState:
        """Read the cache at this moment; an absent directory has no indexes."""
        directory = Path(numba.config.CACHE_DIR)
        found: dict[str, tuple[int, int]] = {}
        root = directory / PACKAGE
        if root.is_dir():
            for f in root.rglob("*.nbi"):
                try:
                    st = f.stat()
                except OSError:  # removed meanwhile
                    continue
                found[str(f.relative_to(directory))] = (st.st_mtime_ns, st.st_size)
        return cls(directory, found)

    def written_since(self, earlier: CacheState) -> int:
        """Kernels whose index is new or rewritten since ``earlier``: those compiled in
        between (by this process, or by another sharing the directory)."""
        return len(self._rewritten(earlier))

    def modules_written_since(self, earlier: CacheState) -> list[str]:
        """The modules of the kernels :meth:`written_since` counts (``core.model.images``),
        sorted."""
        return sorted({".".join(Path(k).parts[1:-1] + (Path(k).name.split(".", 1)[0],))
                       for k in self._rewritten(earlier)})

    def _rewritten(self, earlier: CacheState) -> list[str]:
        return [k for k, v in self.indexes.items() if earlier.indexes.get(k) != v]


def warm_up_note(before: CacheState, after: CacheState, seconds: float,
                 slow_s: float = 5.0) -> str:
    """Why a warm-up from ``before`` to ``after`` took ``seconds``, in a few words.

    ``"kernels from the cache at DIR"`` when nothing was compiled (``"..., yet slow: load
    average L"`` past ``slow_s``), else ``"compiling N kernel(s) of MODULES: no cache at
    DIR"`` or ``"compiling N kernel(s) of MODULES: the cache at DIR lacked them (other
    sources, numba version, CPU or settings)"`` (the first three modules named), with the
    command that compiles them ahead."""
    n = after.written_since(before)
    where = str(after.directory)
    if n == 0:
        note = f"kernels from the cache at {where}"
        if seconds > slow_s:
            try:
                note += f", yet slow: load average {os.getloadavg()[0]:.1f}"
            except OSError:  # pragma: no cover - no load average here
                note += ", yet slow"
        return note
    why = (f"no cache at {where}" if not before.indexes else
           f"the cache at {where} lacked them (other sources, numba version, CPU or settings)")
    mods = after.modules_written_since(before)
    of = ", ".join(mods[:_NAMED]) + (f" and {len(mods) - _NAMED} more" if len(mods) > _NAMED else "")
    return (f"compiling {n} kernel(s) of {of}: {why}; python -m cm_bnb_ros.node.precompile "
            "compiles them ahead")


#: Modules a note names at most.
_NAMED = 3
