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

"""dcnlp_planner: least-energy interception of a falling ball by a three-link arm.

One subpackage a concern, so the folder names say where each part lives:

* ``core``: the arm model, the problem, the transcriptions, the NLP and its solvers, the
  open-loop verification and the torque schedule. numpy and CasADi only, no ROS.
* ``ros``: the planner node, its parameters, the torque streamer and the recorder hook.
* ``bag``: rosbag2-layout MCAP bags (schemas, writer, reader, recovery) and their replay.
* ``tools``: the ``dcnlp`` command line, the bench, stress, plots, multistart, samples.

``msg_adapters`` (beside this package) turns ROS messages into the core's typed data and back.
"""

__version__ = "0.1.0"
