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


"""Peer solvers for ``dcnlp bench``: the same catch, solved by other people's tools.

Each module here is a script that runs in the peer's own environment (``python FILE``),
not in ours: it imports the peer and numpy, never ``dcnlp_planner``. It reads one problem
as JSON on stdin (the arm as URDF text, the start state, the ball, n, the time bounds and
the cold guess) and prints one JSON line: the solve times and the plan. The bench then
scores every plan with its own cost and its own open-loop check, so that all rows are
judged by one rule. :mod:`dcnlp_planner.tools.peer_rows` starts them.
"""
