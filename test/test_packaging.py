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


def _parsed_package():
    """package.xml parsed and validated by catkin_pkg, the parser colcon and rosdep use."""
    package = pytest.importorskip("catkin_pkg.package", reason="no catkin_pkg (scripts/setup.sh "
                                  "installs it with the message build tools)")
    pkg = package.parse_package(str(REPO_ROOT / "package.xml"))
    pkg.validate()  # InvalidPackage on a missing or malformed field
    return pkg


#: The package's runtime imports (top-level modules outside the standard library, in
#: cm_bnb_ros/ and launch/) and the rosdep key package.xml declares for each: a ROS 2
#: package is its own key (rosdistro's jazzy/distribution.yaml), a Python library the
#: python3-* key of rosdistro's rosdep/python.yaml (``-pip``: installed by pip there).
ROSDEP_KEYS = {
    "rclpy": "rclpy", "rcl_interfaces": "rcl_interfaces", "geometry_msgs": "geometry_msgs",
    "sensor_msgs": "sensor_msgs", "diagnostic_msgs": "diagnostic_msgs",
    "event_camera_msgs": "event_camera_msgs", "launch": "launch", "launch_ros": "launch_ros",
    "ament_index_python": "ament_index_python",
    "numpy": "python3-numpy", "numba": "python3-numba", "scipy": "python3-scipy",
    "matplotlib": "python3-matplotlib", "yaml": "python3-yaml", "ruamel": "python3-ruamel.yaml",
    "rosbags": "python3-rosbags-pip",
}
#: Imports that rosdep has no key for (Jazzy): setup.py's install_requires must name their
#: distribution, and package.xml must not invent a key (``rosdep install`` would fail).
PIP_ONLY = {"mcap": "mcap", "distributed": "distributed", "lz4": "lz4", "zstandard": "zstandard"}
#: Imports of one optional input, declared nowhere: dvs_msgs (``input_type: dvs``) is not
#: released for Jazzy; scripts/build_msgs.sh builds it from its .msg files.
OPTIONAL = {"dvs_msgs"}
#: Declared without an import: the messages' own field types, and the ``ros2 launch``
#: command that runs the launch file.
DECLARED_UNIMPORTED = {"builtin_interfaces", "std_msgs", "ros2launch"}
#: Python libraries' distributions on PyPI where they differ from the module's name.
DISTRIBUTIONS = {"yaml": "pyyaml", "ruamel": "ruamel.yaml"}


def _runtime_imports() -> dict[str, set[str]]:
    """Top-level module -> the files importing it (anywhere in the file: lazy imports are
    runtime imports too), for the package's modules and its launch files."""
    import ast

    files = sorted((REPO_ROOT / "cm_bnb_ros").rglob("*.py")) + sorted((REPO_ROOT / "launch").glob("*.py"))
    found: dict[str, set[str]] = {}
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in ("cm_bnb_ros", "__future__"):
                    found.setdefault(top, set()).add(str(f.relative_to(REPO_ROOT)))
    return found


def _install_requires() -> set[str]:
    """setup.py's install_requires, read from its source (names, lower case)."""
    import ast
    import re

    tree = ast.parse((REPO_ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return {re.split(r"[<>=!~;\[ ]", req)[0].lower() for req in ast.literal_eval(node.value)}
    raise AssertionError("setup.py has no install_requires")


def test_package_xml_is_ament_python_format3():
    pkg = _parsed_package()
    assert pkg.package_format == 3
    assert pkg.name == "cm_bnb_ros" and pkg.licenses == ["Apache-2.0"]
    assert [e.content for e in pkg.exports if e.tagname == "build_type"] == ["ament_python"]
    root = _package_xml()
    assert root.get("format") == "3" and root.findtext("name") == pkg.name


def test_package_xml_declares_every_runtime_import():
    """Each runtime import is a declared rosdep key, or (no key) a requirement of setup.py,
    or the optional dvs input; nothing else is declared. A new import fails this until it
    is given its key here and in package.xml."""
    pkg = _parsed_package()
    imports = _runtime_imports()
    unmapped = set(imports) - set(ROSDEP_KEYS) - set(PIP_ONLY) - OPTIONAL
    assert not unmapped, f"imports with no rosdep key here: {({m: sorted(imports[m]) for m in unmapped})}"
    declared = {d.name for d in pkg.exec_depends}
    missing = {m: ROSDEP_KEYS[m] for m in imports if m in ROSDEP_KEYS and ROSDEP_KEYS[m] not in declared}
    assert not missing, f"package.xml lacks <exec_depend> of {missing}"
    extra = declared - set(ROSDEP_KEYS.values()) - DECLARED_UNIMPORTED
    assert not extra, f"package.xml declares {sorted(extra)}, which nothing imports (or no rosdep key)"
    assert not declared & (set(PIP_ONLY.values()) | OPTIONAL | {f"python3-{m}" for m in PIP_ONLY})
    # the Python libraries are also what pip installs outside ROS
    required = _install_requires()
    libraries = {m for m, key in ROSDEP_KEYS.items() if key.startswith("python3-")} | set(PIP_ONLY)
    lacking = {DISTRIBUTIONS.get(m, PIP_ONLY.get(m, m)) for m in libraries if m in imports} - required
    assert not lacking, f"setup.py's install_requires lacks {sorted(lacking)}"


def test_the_import_scan_sees_lazy_and_launch_imports():
    """The scan behind the test above finds imports inside functions and the launch file's
    (so a dependency used only lazily, or only by ``ros2 launch``, cannot go unnoticed)."""
    imports = _runtime_imports()
    assert "cm_bnb_ros/io/bags/mcap_scan.py" in imports["zstandard"]  # inside a function
    assert imports["launch_ros"] == {"launch/rotation_estimator.launch.py"}
    assert "os" not in imports and "cm_bnb_ros" not in imports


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
