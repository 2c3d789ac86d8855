"""Tests of cm_bnb_ros._numba: the kernels' on-disk cache is the configured directory, also
when numba was imported first or NUMBA_CACHE_DIR is set empty, and never the source tree."""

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
