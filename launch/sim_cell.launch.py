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


"""The planner in the simulated MuJoCo cell, and the arm drawn from its joint_states.

Usage: ``ros2 launch dcnlp_planner sim_cell.launch.py [throws:=20] [distribution:=mixed]
[rate_hz:=100.0] [noise_m:=0.002] [latency_s:=0.01] [robot_state_publisher:=true]``.

robot_state_publisher (where it is installed) publishes ``/tf`` and ``robot_description``
from ``share/dcnlp_planner/urdf/dcnlp_arm.urdf``, so RViz or Foxglove draws the arm.
"""

import os

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _robot_state_publisher(share: str) -> list:
    try:
        get_package_share_directory("robot_state_publisher")
    except PackageNotFoundError:
        return [LogInfo(msg="robot_state_publisher is not installed: the arm is not drawn")]
    with open(os.path.join(share, "urdf", "dcnlp_arm.urdf")) as f:
        description = f.read()
    return [Node(package="robot_state_publisher", executable="robot_state_publisher",
                 parameters=[{"robot_description": description}], output="screen",
                 condition=IfCondition(LaunchConfiguration("robot_state_publisher")))]


def generate_launch_description():
    share = get_package_share_directory("dcnlp_planner")
    args = {"throws": "20", "distribution": "mixed", "seed": "0", "rate_hz": "100.0",
            "noise_m": "0.002", "latency_s": "0.01", "robot_state_publisher": "true"}
    cell_params = {"throws": LaunchConfiguration("throws"),
                   "distribution": LaunchConfiguration("distribution"),
                   "seed": LaunchConfiguration("seed"),
                   "tracker.rate_hz": LaunchConfiguration("rate_hz"),
                   "tracker.noise_m": LaunchConfiguration("noise_m"),
                   "tracker.latency_s": LaunchConfiguration("latency_s")}
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=value) for name, value in args.items()),
        Node(package="dcnlp_planner", executable="planner_node", name="dcnlp_planner",
             parameters=[os.path.join(share, "config", "planner.yaml")], output="screen"),
        Node(package="dcnlp_planner", executable="sim_cell", name="dcnlp_sim_cell",
             parameters=[cell_params], output="screen"),
        *_robot_state_publisher(share),
    ])
