"""Docstring conventions through ament_pep257 (the ROS 2 ament_python template's linter
test), with the project's configuration (setup.cfg [pep257])."""

from __future__ import annotations

import configparser

import pytest

from conftest import REPO_ROOT

ament_pep257 = pytest.importorskip("ament_pep257.main")

PATHS = ["cm_bnb_ros", "test", "bench", "scripts", "launch", "setup.py"]


def _argv() -> list[str]:
    cfg = configparser.ConfigParser()
    cfg.read(REPO_ROOT / "setup.cfg")
    sec = cfg["pep257"]
    argv = [str(REPO_ROOT / p) for p in PATHS] + ["--convention", sec["convention"].strip()]
    ignores = [c.strip() for c in sec.get("add-ignore", "").split(",") if c.strip()]
    if ignores:
        argv += ["--add-ignore", *ignores]
    return argv


@pytest.mark.linter
def test_pep257():
    rc = ament_pep257.main(argv=_argv())
    assert rc == 0, "pep257 found docstring problems (listed above)"
