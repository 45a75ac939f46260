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

"""A head start: the nearest mapped plan, judged by this planner as if just solved."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from dcnlp_planner.core.problem import InterceptRequest
from dcnlp_planner.core.solver.solution import Solution
from dcnlp_planner.core.solver.verdict import verdict

if TYPE_CHECKING:
    from dcnlp_planner.core.solver.planner import InterceptPlanner


def mapped_plan(planner: InterceptPlanner, request: InterceptRequest) -> Solution | None:
    """Return the nearest mapped plan as solved for its own ball, without a solve (~1 ms).

    A head start for a new ball: the arm can move along the plan of a ball near this
    one while the plan for this one is solved, and that plan is spliced in. Its status
    is "provisional": it catches the map row's ball, ``Solution.request``, not
    ``request``'s; its message says how far apart the two are. None when the library
    has nothing near (see :meth:`SolutionLibrary.lookup`).
    """
    match = (planner.library.lookup(request, planner.library_rows_clear)
             if planner.library is not None else None)
    if match is None:
        return None
    own = planner.library.row_request(match.index)
    if planner.library.extra_spheres(request):
        # Checked against the cell's spheres, which the map was not solved around.
        own = replace(own, obstacles=request.obstacles)
    solvers = planner.solvers
    solvers.build_updates(planner.config, planner.model, planner.simulator)
    start = match.start
    p = planner.parameter_vector(own)
    lbw, ubw = planner.nlp.bounds(start.tf_bounds, planner.config.torque_limit_nm,
                                  planner.config.velocity_limit_rad_s)
    result = {"x": start.w, "lam_x": start.lam_w, "lam_g": start.lam_g,
              "f": float(planner.library.data.rows["cost"][match.index])}
    # Judged as a solve's result is, but evaluating a stored point is not a solve: the
    # planner's warm start stays as it was.
    sol = verdict(planner.nlp, planner.model, planner.config, own, result,
                  {"return_status": "Solve_Succeeded", "iter_count": 0, "solver": "library"},
                  0.0, True, p, lbw, ubw, start.tf_bounds, start, solvers.update_check)
    if sol.status != "solved":
        return None  # the row fails this arm's check now: no head start from it
    return replace(sol, status="provisional", start="library", message=(
        f"the mapped plan of a ball {match.distance_m:.3f} m away (library distance), "
        f"catching it at t_f = {sol.tf_s:.4f} s with J = {sol.cost:.4f}: a head start, "
        "not a catch of this ball"))
