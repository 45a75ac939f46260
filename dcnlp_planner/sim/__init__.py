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


"""The simulated cell: the arm in MuJoCo, thrown balls, a tracker, and the catch score.

numpy and MuJoCo, no rclpy (test/test_layout.py enforces it): the ``sim_cell`` node in
:mod:`dcnlp_planner.ros.sim_cell` is the thin ROS side. MuJoCo is an engine independent of
the planner's own model; test/test_sim.py holds its mass matrix and bias forces to it.
"""
