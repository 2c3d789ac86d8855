"""The package skeleton: metadata agrees across files, install plumbing is in place."""

from __future__ import annotations

import configparser
import sys
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

import pytest

import cm_bnb_ros
from conftest import REPO_ROOT, SHARED_REASON, shared_dir


def _installed_version():
    try:
        return metadata.version("cm_bnb_ros")
    except metadata.PackageNotFoundError:
        pytest.skip("cm_bnb_ros is not installed in this environment (run scripts/setup.sh)")


def _package_xml():
    return ET.parse(REPO_ROOT / "package.xml").getroot()


def test_package_xml_is_ament_python_format3():
    root = _package_xml()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "cm_bnb_ros"
    assert root.findtext("license") == "Apache-2.0"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    for dep in ("rclpy", "geometry_msgs", "sensor_msgs", "diagnostic_msgs", "std_msgs",
                "builtin_interfaces", "event_camera_msgs", "python3-numpy"):
        assert dep in deps


def test_versions_agree():
    assert _package_xml().findtext("version") == cm_bnb_ros.__version__
    assert _installed_version() == cm_bnb_ros.__version__


def test_ament_resource_marker_and_scripts_dir():
    assert (REPO_ROOT / "resource" / "cm_bnb_ros").is_file()
    cfg = configparser.ConfigParser()
    cfg.read(REPO_ROOT / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/cm_bnb_ros"
    assert cfg["install"]["install_scripts"] == "$base/lib/cm_bnb_ros"


def test_console_scripts_registered_and_installed():
    _installed_version()
    eps = {ep.name: ep.value for ep in metadata.entry_points(group="console_scripts")
           if ep.dist is not None and ep.dist.name.replace("-", "_") == "cm_bnb_ros"}
    assert eps == {
        "cm-bnb": "cm_bnb_ros.tools.cli:main",
        "rotation_estimator": "cm_bnb_ros.node.rotation_estimator:main",
    }
    if sys.prefix == sys.base_prefix:
        pytest.skip("not running inside a virtual environment")
    bindir = Path(sys.executable).parent
    for name in eps:
        assert (bindir / name).exists(), f"{bindir / name} missing"


def test_installed_share_files():
    """``pip``'s install of data_files makes the environment an ament prefix for the package."""
    share = Path(sys.prefix) / "share"
    if not (share / "cm_bnb_ros").is_dir():
        pytest.skip("package not installed into this environment's prefix")
    assert (share / "ament_index/resource_index/packages/cm_bnb_ros").is_file()
    assert (share / "cm_bnb_ros/package.xml").is_file()


def test_shared_data_tests_skip_with_the_reason_in_a_clone_without_shared(tmp_path):
    """A user's clone has no ../shared: each way of marking a test skips it, saying why."""
    import shutil
    import subprocess

    clone = tmp_path / "clone"
    (clone / "test").mkdir(parents=True)
    shutil.copy(REPO_ROOT / "test" / "conftest.py", clone / "test" / "conftest.py")
    (clone / "test" / "test_uses_shared.py").write_text(
        "import pytest\n"
        "from conftest import requires_shared\n\n"
        "@requires_shared\n"
        "def test_decorator():\n    raise AssertionError('ran without shared')\n\n"
        "@pytest.mark.requires_shared\n"
        "def test_marker():\n    raise AssertionError('ran without shared')\n\n"
        "def test_fixture(shared):\n    raise AssertionError('ran without shared')\n\n"
        "def test_plain():\n    pass\n")
    (clone / "pytest.ini").write_text("[pytest]\nmarkers =\n    requires_shared: needs shared\n")
    assert not (tmp_path / "shared").exists()
    out = subprocess.run([sys.executable, "-m", "pytest", "-rs", "-p", "no:cacheprovider",
                          "test"], cwd=clone, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 3 skipped" in out.stdout, out.stdout
    assert out.stdout.count(SHARED_REASON) == 3, out.stdout
    assert shared_dir() == REPO_ROOT.parent / "shared"
