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

"""A plan and how good it is: :class:`Solution`, the statuses, and their ranking."""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dcnlp_planner.core.nlp import WarmStart
from dcnlp_planner.core.problem import InterceptRequest

#: Statuses of a plan that may be sent (:attr:`Solution.usable`): solved, or a real-time
#: iterate that passed the open-loop check.
USABLE_STATUSES = ("solved", "iterated")

#: IPOPT's (and our solvers') return statuses in the words of :attr:`Solution.status`.
STATUS_WORDS = {
    "Solve_Succeeded": "solved",
    "Solved_To_Acceptable_Level": "solved",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Maximum_WallTime_Exceeded": "time_limit",
}


@dataclass(frozen=True)
class Solution:
    """A plan and how good it is.

    Arrays: ``t_s`` (n+1), ``q``/``qd`` (n+1 x 3, rad, rad/s), ``tau`` (n x 3, N m, one held
    torque per segment). Distances in m, times in s.
    """

    status: str
    message: str
    scheme: str
    collision: str
    segments: int
    tf_s: float
    cost: float
    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    intercept_point_m: np.ndarray
    intercept_error_m: float
    planned_miss_m: float
    min_clearance_m: float
    clearances_m: tuple[float, ...]
    max_constraint_violation: float
    solve_time_s: float
    iterations: int
    warm_started: bool
    request: InterceptRequest
    warm_start: WarmStart
    costates: np.ndarray
    obstacle_multipliers: np.ndarray
    fallback_used: bool = False
    #: dJ/dR of each obstacle (J per m), from the multipliers of its constraints.
    dcost_dradius: tuple[float, ...] = ()
    #: Which NLP solver produced the plan ("fatrop", or "ipopt" also after a fatrop failure).
    nlp_solver: str = "ipopt"
    #: The point the (final) solve started from. With ``warm_started`` it is all that
    #: :meth:`InterceptPlanner.solve_from_start` needs to reproduce this plan exactly.
    initial: WarmStart | None = None
    #: Where the (final) solve started: "library" (the nearest mapped solution), "warm" (the
    #: last solution, or a start the caller gave) or "cold" (the cold guess).
    start: str = "cold"
    #: What its last node meets (:data:`~dcnlp_planner.core.problem.TERMINALS`).
    terminal: str = "intercept"
    #: A soft catch's relative speed (m/s) of end effector and ball at t_f: as planned, and
    #: as its torques execute it (the open-loop check); NaN for other terminals.
    catch_relative_speed_m_s: float = math.nan
    executed_relative_speed_m_s: float = math.nan

    @property
    def succeeded(self) -> bool:
        """Solved: IPOPT converged *and* the open-loop check meets the ball."""
        return self.status == "solved"

    @property
    def usable(self) -> bool:
        """Solved, or a real-time iterate whose executed torques pass the open-loop check.

        "iterated" plans come from updates cut off after ``update_iterations``: not
        converged, so not optimal to the solver's tolerance, but their torques catch the
        ball within ``max_intercept_error_m``, clear every sphere and follow the planned
        joint path within :data:`ITERATE_MAX_PATH_ERROR_RAD` (InterceptPlanner._finish).
        """
        return self.status in USABLE_STATUSES

    @property
    def converged(self) -> bool:
        """The NLP converged, whether or not the plan meets the ball when executed."""
        return self.status in ("solved", "inaccurate")

    def to_dict(self) -> dict:
        """Return the public JSON contract of ``solve --json`` (names are kept stable)."""
        def finite_or_none(v: float):
            return float(v) if math.isfinite(v) else None
        return {
            "status": self.status,
            "message": self.message,
            "scheme": self.scheme,
            "collision": self.collision,
            "segments": self.segments,
            "tf": self.tf_s,
            "cost": self.cost,
            "t": self.t_s.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "tau": self.tau.tolist(),
            "intercept_point": self.intercept_point_m.tolist(),
            "intercept_error_m": self.intercept_error_m,
            "planned_miss_m": self.planned_miss_m,
            "min_clearance_m": finite_or_none(self.min_clearance_m),
            "clearances_m": [float(c) for c in self.clearances_m],
            "max_constraint_violation": self.max_constraint_violation,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "warm_started": self.warm_started,
            "start": self.start,
            "fallback_used": self.fallback_used,
            "nlp_solver": self.nlp_solver,
            "costates_layout": "segments x 6: multiplier of segment k's defect, paper state order",
            "costates": self.costates.tolist(),
            "obstacle_multipliers": self.obstacle_multipliers.tolist(),
            "dcost_dradius": [float(v) for v in self.dcost_dradius],
        }


def rank(sol: Solution) -> int:
    """0 for a solved plan, 1 for one that converged but misses, 2 for any other."""
    return 0 if sol.succeeded else 1 if sol.converged else 2
