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


"""ROS packaging conventions: package.xml declares what the code imports; the shipped
parameter file applies under any namespace."""

import ast
from pathlib import Path
import xml.etree.ElementTree as ET

import yaml

ROOT = Path(__file__).resolve().parents[1]
#: Python import name -> package.xml key, for what is not a ROS package of the same name.
PYTHON_KEYS = {"numpy": "python3-numpy", "yaml": "python3-yaml", "casadi": "python3-casadi-pip",
               "mcap": "python3-mcap-pip", "matplotlib": "python3-matplotlib",
               "mujoco": "python3-mujoco-pip", "distributed": "python3-dask-distributed-pip"}
#: Imported by the code but shipped by this package or Python itself.
NOT_DEPENDENCIES = {"dcnlp_planner", "msg_adapters", "__future__", "setuptools"}


def _declared() -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for e in root if e.tag in ("depend", "exec_depend")}


def _third_party_imports() -> set[str]:
    import sys
    stdlib = set(sys.stdlib_module_names)
    names = set()
    # The bench's peer scripts run in the peers' own environments (tools/peers/__init__.py),
    # so what they import is not a dependency of this package.
    peers = ROOT / "dcnlp_planner" / "tools" / "peers"
    sources = [*(p for p in (ROOT / "dcnlp_planner").rglob("*.py") if peers not in p.parents),
               *(ROOT / "msg_adapters").rglob("*.py"), *(ROOT / "launch").glob("*.py")]
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in stdlib and n not in NOT_DEPENDENCIES}


def _launched_packages() -> set[str]:
    """Packages whose executables the launch files start (``Node(package=...)``)."""
    names = set()
    for path in (ROOT / "launch").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.keyword) and node.arg == "package" and isinstance(
                    node.value, ast.Constant):
                names.add(node.value.value)
    return names - {"dcnlp_planner"}


def test_every_import_is_declared_in_package_xml():
    declared = _declared()
    missing = sorted(PYTHON_KEYS.get(n, n) for n in _third_party_imports()
                     if PYTHON_KEYS.get(n, n) not in declared)
    missing += sorted(_launched_packages() - declared)
    assert not missing, f"imported or launched but not in package.xml: {missing}"


def test_package_xml_declares_nothing_unused():
    used = {PYTHON_KEYS.get(n, n) for n in _third_party_imports()} | _launched_packages()
    assert _declared() - used == set()


def test_pip_keys_are_defined_in_the_shipped_rosdep_file():
    rules = yaml.safe_load((ROOT / "rosdep.yaml").read_text())
    for key in (k for k in _declared() if k.endswith("-pip")):
        assert key in rules, key
        for os_name in ("ubuntu", "debian"):
            assert rules[key][os_name]["pip"]["packages"], (key, os_name)


def test_shipped_parameter_file_applies_to_any_namespace():
    doc = yaml.safe_load((ROOT / "config" / "planner.yaml").read_text())
    assert list(doc) == ["/**"], "the file must be keyed /** to apply under a namespace"
    assert "ros__parameters" in doc["/**"]


def test_every_key_of_the_shipped_parameter_file_is_a_declared_parameter():
    from dcnlp_planner.ros.parameters import declarations, problem
    declared = {name: default for name, default, _ in declarations()}
    shipped = yaml.safe_load((ROOT / "config" / "planner.yaml").read_text())["/**"][
        "ros__parameters"]
    assert set(shipped) <= set(declared), set(shipped) - set(declared)
    assert problem({**declared, **shipped}) is None


def test_every_subpackage_is_installed_by_setup_py():
    """A package missing from setup.py's list works from the source tree, not installed."""
    text = (ROOT / "setup.py").read_text()
    for init in (ROOT / "dcnlp_planner").rglob("__init__.py"):
        sub = ".".join(init.parent.relative_to(ROOT / "dcnlp_planner").parts)
        assert not sub or f'"{sub}"' in text, f"setup.py does not install dcnlp_planner.{sub}"
