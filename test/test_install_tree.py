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

"""An install tree as colcon's ament_python build makes it, where ros2cli looks."""

import glob
import json
import os
import pathlib
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_setup_py_install_layout(tmp_path):
    prefix = tmp_path / "install"
    build = tmp_path / "build"
    # What colcon-ros runs for an ament_python package (setup.cfg sends scripts to lib/).
    proc = subprocess.run(
        [sys.executable, "setup.py", "-q", "build", "--build-base", str(build), "install",
         "--prefix", str(prefix), "--single-version-externally-managed", "--record",
         str(tmp_path / "record.txt")], cwd=ROOT, capture_output=True, text=True)
    for leftover in glob.glob(os.path.join(ROOT, "*.egg-info")):
        subprocess.run(["rm", "-rf", leftover])
    assert proc.returncode == 0, proc.stderr
    for exe in ("planner_node", "dcnlp", "replay", "sim_cell"):
        path = prefix / "lib" / "dcnlp_planner" / exe
        assert path.is_file() and os.access(path, os.X_OK), exe
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages"
            / "dcnlp_planner").is_file()
    assert (prefix / "share" / "dcnlp_planner" / "package.xml").is_file()
    assert (prefix / "share" / "dcnlp_planner" / "config" / "planner.yaml").is_file()
    share = prefix / "share" / "dcnlp_planner"
    for launch in ("planner.launch.py", "sim_cell.launch.py"):
        assert (share / "launch" / launch).is_file(), launch
    assert (share / "urdf" / "dcnlp_arm.urdf").read_text() == (
        pathlib.Path(ROOT) / "urdf" / "dcnlp_arm.urdf").read_text()
    for bag in ("case0", "sweep"):
        assert (share / "bags" / bag / "metadata.yaml").is_file(), bag
        assert (share / "bags" / bag / f"{bag}_0.mcap").is_file(), bag
    assert (share / "rosdep.yaml").is_file()
    empty = [str(d) for d, dirs, files in os.walk(share) if not dirs and not files]
    assert not empty, f"empty install folders: {empty}"
    site = glob.glob(str(prefix / "lib" / "python3*" / "site-packages"))
    assert site, "no site-packages in the install tree"
    env = dict(os.environ, PYTHONPATH=site[0])
    run = subprocess.run([str(prefix / "lib" / "dcnlp_planner" / "dcnlp"), "solve", "--json",
                          "--segments", "20"], cwd=str(tmp_path), env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["status"] == "solved"
    for sub in ("core", "supervisor", "sim", "ros", "bag", "tools"):
        assert (pathlib.Path(site[0]) / "dcnlp_planner" / sub / "__init__.py").is_file(), sub
    # The installed replay reads the installed sample bag (AMENT_PREFIX_PATH as a sourced
    # install sets it: this prefix first, then the one holding the message packages).
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), sys.prefix])
    info = subprocess.run([str(prefix / "lib" / "dcnlp_planner" / "replay"), "info",
                           str(share / "bags" / "case0"), "--json"], env=env, capture_output=True,
                          text=True, timeout=120)
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["messages"] > 100
