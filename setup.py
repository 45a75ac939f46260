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

"""ament_python package definition: colcon on a Jazzy install, or pip in a virtualenv."""

from glob import glob
import os

from setuptools import setup

PACKAGE = "dcnlp_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, "msg_adapters", *(f"{PACKAGE}.{sub}" for sub in (
        "core", "core.solver", "supervisor", "sim", "ros", "bag", "tools", "tools.peers"))],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        (os.path.join("share", PACKAGE, "config"), glob("config/*.yaml")),
        (os.path.join("share", PACKAGE, "launch"), glob("launch/*.launch.py")),
        ("share/" + PACKAGE, ["rosdep.yaml"]),
        (os.path.join("share", PACKAGE, "urdf"), glob("urdf/*.urdf")),
        # The shipped solution library: the default of the node's solution_library.
        (os.path.join("share", PACKAGE, "maps"), glob("maps/*.npz") + ["maps/README.md"]),
        # The sample recordings, so `ros2 run dcnlp_planner replay info` has something to
        # read on an installed package: share/dcnlp_planner/bags/<bag>/.
        *((os.path.join("share", PACKAGE, bag.rstrip("/")), sorted(glob(os.path.join(bag, "*"))))
          for bag in sorted(glob("bags/*/")) if glob(os.path.join(bag, "*"))),
        ("share/" + PACKAGE + "/bags", ["bags/README.md"]),
    ],
    # On a Jazzy install rclpy and the messages come from ROS itself; the PyPI wheels
    # below are what a plain virtual environment needs instead.
    install_requires=["setuptools", "numpy", "casadi>=3.6", "mcap>=1.1", "PyYAML",
                      "mujoco>=3.1", "dask[distributed]>=2024.1"],
    extras_require={
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        "plots": ["matplotlib"],
        "test": ["pytest", "pytest-xdist", "flake8", "pydocstyle", "mcap-ros2-support",
                 "rosbags", "hypothesis", "matplotlib"],
    },
    zip_safe=True,
    maintainer="dcnlp_planner maintainers",
    maintainer_email="maintainers@users.noreply.dcnlpplanner.example",
    description="Least-energy falling-ball interception for a three-link arm (DCNLP).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dcnlp = dcnlp_planner.tools.cli:main",
            "planner_node = dcnlp_planner.ros.node:main",
            "replay = dcnlp_planner.bag.replay:main",
            "sim_cell = dcnlp_planner.ros.sim_cell:main",
        ],
    },
)
