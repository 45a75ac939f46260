# Copyright 2026 The dcnlp_planner Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.


"""The package layout's dependency rule, read from the import statements themselves.

``core`` is the numerical core: it imports no ROS runtime, no message package, and nothing
of ``ros``, ``bag``, ``tools`` or ``msg_adapters``. ``supervisor`` is pure Python over the
core, with the same rule. ``msg_adapters`` converts messages and
never spins: no rclpy at all. ``bag`` works without a ROS runtime except where it
republishes (``replay --publish``) or decodes, which it does through lazy imports.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "dcnlp_planner"
#: Python packages of ROS that a module may import only outside the core.
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "geometry_msgs",
                "nav_msgs", "trajectory_msgs", "visualization_msgs", "diagnostic_msgs",
                "sensor_msgs", "ament_index_python", "launch", "launch_ros"}


def _imports(path: Path, top_level_only: bool = False) -> set[str]:
    """Dotted names a module imports (``top_level_only``: not inside functions)."""
    tree = ast.parse(path.read_text(), str(path))
    nodes = tree.body if top_level_only else ast.walk(tree)
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def _modules(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*.py"))


def test_every_concern_has_its_folder():
    assert {p.name for p in PKG.iterdir() if (p / "__init__.py").is_file()} == {
        "core", "supervisor", "sim", "ros", "bag", "tools"}
    loose = {p.name for p in PKG.glob("*.py")}
    assert loose == {"__init__.py", "__main__.py", "errors.py", "share.py"}, loose


def test_the_package_file_lookup_needs_only_the_standard_library():
    """``share`` finds installed package files for the bags, the node and the CLI alike."""
    import sys
    names = _imports(PKG / "share.py")
    assert all(n.split(".")[0] in sys.stdlib_module_names or n == "__future__"
               or n == "dcnlp_planner.errors" for n in names), names


#: Pure folders and what of the package each may import (besides errors): no ROS at all.
PURE = {"core": ("dcnlp_planner.core",),
        "supervisor": ("dcnlp_planner.core", "dcnlp_planner.supervisor"),
        "sim": ("dcnlp_planner.core", "dcnlp_planner.sim", "dcnlp_planner.supervisor")}


def _folder(path: Path) -> str:
    """The package folder (concern) a module belongs to, through any subpackage."""
    return path.relative_to(PKG).parts[0]


@pytest.mark.parametrize("path", [p for folder in PURE for p in _modules(PKG / folder)],
                         ids=lambda p: str(p.relative_to(PKG)))
def test_pure_folders_import_no_ros_and_only_what_they_build_on(path):
    allowed = PURE[_folder(path)]
    for name in _imports(path):
        top = name.split(".")[0]
        assert top not in ROS_PACKAGES and top != "msg_adapters", (path.name, name)
        if top == "dcnlp_planner":
            assert name == "dcnlp_planner.errors" or name.startswith(allowed), (path.name, name)


@pytest.mark.parametrize("path", _modules(ROOT / "msg_adapters"), ids=lambda p: p.name)
def test_adapters_never_spin(path):
    for name in _imports(path):
        assert name.split(".")[0] != "rclpy", (path.name, name)
        assert not name.startswith(("dcnlp_planner.ros", "dcnlp_planner.tools",
                                    "dcnlp_planner.bag")), (path.name, name)


@pytest.mark.parametrize("path", _modules(PKG / "bag"), ids=lambda p: p.name)
def test_bag_needs_no_ros_runtime_to_import(path):
    for name in _imports(path, top_level_only=True):
        assert name.split(".")[0] != "rclpy", (path.name, name)
        assert not name.startswith(("dcnlp_planner.ros", "dcnlp_planner.tools")), \
            (path.name, name)


def test_core_imports_in_a_fresh_interpreter_without_ros():
    """Importing every core module loads no ROS module at all."""
    import subprocess
    import sys
    names = [".".join(("dcnlp_planner",) + p.relative_to(PKG).with_suffix("").parts)
             for p in _modules(PKG / "core") if p.stem != "__init__"]
    code = ("import importlib, sys\n"
            f"for n in {names!r}: importlib.import_module(n)\n"
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {sorted(ROS_PACKAGES)!r}"
            " or m.startswith('msg_adapters'))\n"
            "print(bad); sys.exit(1 if bad else 0)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
