"""Tests of cm_bnb_ros._numba: the kernels' on-disk cache is the configured directory, also
when numba was imported first or NUMBA_CACHE_DIR is set empty, and never the source tree;
copies of the package at other paths (an install space) share it, filed by module; and
what a warm-up wrote to it is counted and explained (the node's "solver pool ready" line)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

PROBE = """
import json, sys
if sys.argv[1] == "numba-first":
    import numba  # noqa: F401  (before the package: numba reads its environment now)
import cm_bnb_ros._numba as nb
import cm_bnb_ros.core.model.images as im
print(json.dumps({"cache": str(im._cut_gaussian._cache._cache_path),
                  "config": nb.numba.config.CACHE_DIR, "dir": str(nb.CACHE_DIR)}))
"""


def probe(order: str, **env: str) -> dict:
    base = {k: v for k, v in os.environ.items()
            if k not in ("NUMBA_CACHE_DIR", "CM_BNB_NUMBA_CACHE_DIR")}
    out = subprocess.run([sys.executable, "-c", PROBE, order], capture_output=True, text=True,
                         env=base | {"PYTHONPATH": str(REPO)} | env, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.parametrize("order", ["package-first", "numba-first"])
def test_kernels_cache_in_the_configured_directory(tmp_path, order):
    mine = tmp_path / "cache"
    for env in ({"CM_BNB_NUMBA_CACHE_DIR": str(mine)},
                {"CM_BNB_NUMBA_CACHE_DIR": str(mine), "NUMBA_CACHE_DIR": ""}):
        got = probe(order, **env)
        assert got["dir"] == got["config"] == str(mine), got
        assert Path(got["cache"]).is_relative_to(mine), got
        assert not Path(got["cache"]).is_relative_to(REPO / "cm_bnb_ros"), got


def test_a_users_numba_cache_dir_takes_precedence(tmp_path):
    theirs = tmp_path / "theirs"
    got = probe("numba-first", CM_BNB_NUMBA_CACHE_DIR=str(tmp_path / "mine"),
                NUMBA_CACHE_DIR=str(theirs))
    assert got["dir"] == got["config"] == str(theirs) and Path(got["cache"]).is_relative_to(theirs)


# ---------------------------------------------------- one cache for every copy of the package
KERNEL_PROBE = """
import json
import cm_bnb_ros._numba as nb
import cm_bnb_ros.io._decode_kernels as k
assert k._popcount16(11) == 3
st = k._popcount16.stats
print(json.dumps({"file": k.__file__, "locator": nb.LOCATOR_INSTALLED, "path": st.cache_path,
                  "hits": sum(st.cache_hits.values()), "misses": sum(st.cache_misses.values())}))
"""


def _copy_package(dest: Path) -> Path:
    import shutil

    shutil.copytree(REPO / "cm_bnb_ros", dest / "cm_bnb_ros",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _run_kernel(copy: Path, cache: Path) -> dict:
    base = {k: v for k, v in os.environ.items()
            if k not in ("NUMBA_CACHE_DIR", "CM_BNB_NUMBA_CACHE_DIR", "PYTHONPATH")}
    out = subprocess.run([sys.executable, "-c", KERNEL_PROBE], capture_output=True, text=True,
                         env=base | {"PYTHONPATH": str(copy), "CM_BNB_NUMBA_CACHE_DIR": str(cache)},
                         cwd=copy.parent, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert Path(got["file"]).is_relative_to(copy), got  # this copy, not the checkout
    return got


def test_copies_of_the_package_share_one_cache_keyed_by_module(tmp_path):
    """A kernel compiled from one copy (the checkout, say) is loaded by another at another
    path (an install space), filed under its module's folder; a copy whose source differs
    compiles its own (numba's stamp of the source)."""
    cache = tmp_path / "cache"
    a = _copy_package(tmp_path / "a")
    b = _copy_package(tmp_path / "b")
    first = _run_kernel(a, cache)
    assert first["locator"] and first["misses"] == 1 and first["hits"] == 0, first
    assert Path(first["path"]) == cache / "cm_bnb_ros" / "io", first
    second = _run_kernel(b, cache)
    assert second["hits"] == 1 and second["misses"] == 0, second
    src = b / "cm_bnb_ros" / "io" / "_decode_kernels.py"
    src.write_text(src.read_text() + "\n# edited: other content, the same lines\n")
    edited = _run_kernel(b, cache)
    assert edited["misses"] == 1 and edited["hits"] == 0, edited
    # the numba index holds one copy's stamp at a time: a is compiled again, and loads after
    assert _run_kernel(a, cache)["misses"] == 1
    assert _run_kernel(a, cache)["hits"] == 1


def test_cache_state_counts_rewritten_indexes(tmp_path, monkeypatch):
    from cm_bnb_ros import _numba as nb

    monkeypatch.setattr(nb.numba.config, "CACHE_DIR", str(tmp_path / "cache"))
    empty = nb.CacheState.now()
    assert empty.indexes == {} and empty.directory == tmp_path / "cache"
    folder = tmp_path / "cache" / "cm_bnb_ros" / "core" / "model"
    folder.mkdir(parents=True)
    (folder / "images._k-10.py311.nbi").write_bytes(b"1")
    (folder / "images._k-10.py311.1.nbc").write_bytes(b"data")  # data files are not counted
    (tmp_path / "cache" / "other_pkg").mkdir()
    (tmp_path / "cache" / "other_pkg" / "x.f-1.py311.nbi").write_bytes(b"1")  # not ours
    one = nb.CacheState.now()
    assert list(one.indexes) == ["cm_bnb_ros/core/model/images._k-10.py311.nbi"]
    assert one.written_since(empty) == 1 and one.written_since(one) == 0
    (folder / "images._k-10.py311.nbi").write_bytes(b"12")  # rewritten: another size
    assert nb.CacheState.now().written_since(one) == 1


def test_warm_up_note_says_why(tmp_path):
    from cm_bnb_ros._numba import CacheState, warm_up_note

    d = tmp_path / "c"
    empty, one = CacheState(d), CacheState(d, {"cm_bnb_ros/a.nbi": (1, 1)})
    two = CacheState(d, {"cm_bnb_ros/a.nbi": (2, 1), "cm_bnb_ros/b.nbi": (1, 1)})
    assert warm_up_note(one, one, 1.0) == f"kernels from the cache at {d}"
    assert warm_up_note(one, one, 9.0).startswith(f"kernels from the cache at {d}, yet slow")
    cold = warm_up_note(empty, one, 20.0)
    assert cold.startswith(f"compiling 1 kernel(s) of a: no cache at {d}; ") and "precompile" in cold
    assert warm_up_note(one, two, 20.0).startswith(f"compiling 2 kernel(s) of a, b: the cache at {d} lacked")
    many = CacheState(d, {f"cm_bnb_ros/io/m{k}.f-1.py311.nbi": (1, 1) for k in range(5)})
    assert many.modules_written_since(empty) == [f"io.m{k}" for k in range(5)]
    assert warm_up_note(empty, many, 20.0).startswith("compiling 5 kernel(s) of io.m0, io.m1, io.m2 "
                                                      "and 2 more: no cache")


@pytest.mark.parametrize("xdg", [None, "", "relative/cache", "ABS"])
def test_the_default_cache_is_the_users_not_the_source_tree(tmp_path, xdg):
    """Without CM_BNB_NUMBA_CACHE_DIR: ``$XDG_CACHE_HOME/cm_bnb_ros/numba`` when that is an
    absolute path (the XDG rule), else ``~/.cache/cm_bnb_ros/numba``."""
    home = tmp_path / "home"
    env = {"HOME": str(home)}
    if xdg is not None:
        env["XDG_CACHE_HOME"] = str(tmp_path / "xdg") if xdg == "ABS" else xdg
    base = {k: v for k, v in os.environ.items() if k not in ("XDG_CACHE_HOME", "HOME")}
    out = subprocess.run([sys.executable, "-c", "import cm_bnb_ros._numba as nb; print(nb.CACHE_DIR)"],
                         capture_output=True, text=True, timeout=120, cwd=REPO,
                         env={k: v for k, v in base.items()
                              if k not in ("NUMBA_CACHE_DIR", "CM_BNB_NUMBA_CACHE_DIR")}
                         | {"PYTHONPATH": str(REPO)} | env)
    assert out.returncode == 0, out.stderr
    want = (tmp_path / "xdg" if xdg == "ABS" else home / ".cache") / "cm_bnb_ros" / "numba"
    assert out.stdout.strip() == str(want)
