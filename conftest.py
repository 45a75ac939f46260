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

"""Shared pytest set-up: the test helpers on sys.path, DDS discovery kept on this machine."""

import os
import sys

# AMENT_PREFIX_PATH is deliberately left as the user's shell has it (usually unset): the
# package finds the ROS wheels' ament index at the interpreter's prefix by itself.
os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "test"))
# ROS tests talk over real DDS: keep discovery on this machine. Each test module picks its
# own ROS_DOMAIN_ID (test/ros_harness.py) so parallel runs do not hear each other.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
