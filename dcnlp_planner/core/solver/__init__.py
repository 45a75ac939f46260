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

"""Solving the interception NLP: the planner, its backends, and an honest verdict.

:class:`InterceptPlanner` (:mod:`.planner`) is the solve interface: it owns the NLP of one
structure and its solver instances, and decides where each solve starts and which backend
runs it. One module per backend: :mod:`.ipopt` (the reference and fallback), :mod:`.fatrop`,
:mod:`.sqp` (our compiled SQP) and :mod:`.newton` (our Newton steps, the updates' real-time
iteration). :mod:`.verdict` turns any backend's result into a :class:`Solution` whose status
is checked open loop (:mod:`.solution`).
"""

from dcnlp_planner.core.solver.planner import InterceptPlanner, LIBRARY_RETRY_FACTOR
from dcnlp_planner.core.solver.solution import rank, Solution, USABLE_STATUSES

__all__ = ["InterceptPlanner", "LIBRARY_RETRY_FACTOR", "rank", "Solution", "USABLE_STATUSES"]
