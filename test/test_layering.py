"""The package's layering: the ROS-free layers import without rclpy, the layers point one
way (io/pipeline/core never import node or tools), module-level imports form no circle,
and no module grows past a generous tripwire (800 lines: modules are cut by concept, not
by length; one that trips it has likely grown a second concept)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from conftest import REPO_ROOT

PKG = REPO_ROOT / "cm_bnb_ros"
ROS_FREE = ("core", "io", "pipeline", "sim")


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(REPO_ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _imports(path: Path, *, top_level_only: bool) -> set[str]:
    """cm_bnb_ros modules imported by ``path`` (module level only, or anywhere)."""
    tree = ast.parse(path.read_text(), str(path))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cm_bnb_ros"))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("cm_bnb_ros"):
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def test_ros_free_layers_import_without_rclpy():
    """Every module of core, io, pipeline and sim imports with rclpy unimportable."""
    names = [m for m in _modules() if m.split(".")[1:2] and m.split(".")[1] in ROS_FREE]
    assert len(names) > 20, names
    code = (
        "import importlib, sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'rclpy' or name.startswith('rclpy.') or name.endswith('_msgs') \\\n"
        "                or '_msgs.' in name:\n"
        "            raise ImportError('blocked for the test: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "assert not [m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')]\n"
        "print('ok', len(sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("ok")


def test_blocker_would_catch_an_rclpy_import():
    """The blocker of the test above does stop rclpy (so that test can fail)."""
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'rclpy' or name.startswith('rclpy.'):\n"
            "            raise ImportError('blocked')\n"
            "sys.meta_path.insert(0, Block())\n"
            "import cm_bnb_ros.node.estimator\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode != 0 and "blocked" in out.stderr


def test_layers_point_one_way():
    """io, pipeline, core and sim never import node or tools (anywhere in the file); core
    imports no other layer; io imports no pipeline."""
    upward = {
        "core": ("cm_bnb_ros.io", "cm_bnb_ros.pipeline", "cm_bnb_ros.node", "cm_bnb_ros.tools",
                 "cm_bnb_ros.sim"),
        "io": ("cm_bnb_ros.pipeline", "cm_bnb_ros.node", "cm_bnb_ros.tools"),
        "pipeline": ("cm_bnb_ros.node", "cm_bnb_ros.tools"),
        "sim": ("cm_bnb_ros.pipeline", "cm_bnb_ros.node", "cm_bnb_ros.tools"),
    }
    bad = []
    for name, path in _modules().items():
        layer = name.split(".")[1] if "." in name else ""
        for imp in _imports(path, top_level_only=False):
            if any(imp == u or imp.startswith(u + ".") for u in upward.get(layer, ())):
                bad.append(f"{name} imports {imp}")
    assert not bad, "\n".join(bad)


def test_no_module_level_import_circle():
    mods = _modules()
    graph = {m: {i for i in _imports(p, top_level_only=True) if i in mods and i != m}
             for m, p in mods.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                cyc = visit(n)
                if cyc:
                    return cyc
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            cyc = visit(m)
            assert cyc is None, " -> ".join(cyc)


MAX_MODULE_LINES = 800


def test_no_module_past_the_size_tripwire():
    big = {str(f.relative_to(REPO_ROOT)): n for f in PKG.rglob("*.py")
           if (n := len(f.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not big, (f"over {MAX_MODULE_LINES} lines: {big}; split such a module by concept "
                     "(not into halves)")
