"""flake8 through ament_flake8 (the ROS 2 ament_python template's linter test), with the
project's configuration (setup.cfg [flake8])."""

from __future__ import annotations

import pytest

from conftest import REPO_ROOT

ament_flake8 = pytest.importorskip("ament_flake8.main")

PATHS = ["cm_bnb_ros", "test", "bench", "scripts", "launch", "setup.py"]


@pytest.mark.linter
def test_flake8():
    rc, errors = ament_flake8.main_with_errors(
        argv=["--config", str(REPO_ROOT / "setup.cfg"), *[str(REPO_ROOT / p) for p in PATHS]])
    assert rc == 0, f"flake8 found {len(errors)} problem(s):\n" + "\n".join(errors)
