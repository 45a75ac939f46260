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

"""The paper's scenario (section III) and its Table 2, and the obstacle sweep that reproduces it.

The paper does not give the obstacle centre ("right in the pathway of the arm"). We place it
on the ray from joint 2 through the end effector of the nominal (obstacle-free) Hermite-
Simpson plan at node 75, where the folded arm unfolds toward the ball, at the distance that
leaves the nominal path 0.35 m clear: so, as in the paper, Rs <= 0.3 m leaves the nominal
path untouched and Rs = 0.4 m is the first active case (the paper-formulation path clears it
by 0.361 m). The same numbers are in ``config/paper_scenario.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, Sphere, TargetRelease
from dcnlp_planner.core.solver import InterceptPlanner, rank, Solution

PAPER_RELEASE_M = (1.0, 0.5, 0.0)
PAPER_VELOCITY_M_S = (0.0, 0.0, 0.0)
OBSTACLE_CENTER_M = (0.761, -1.058, -1.486)
SWEEP_RADII_M = tuple(round(0.1 * i, 1) for i in range(11))

#: Table 2 of the paper: (case, Rs m, cost J, t_f s).
PAPER_TABLE2 = (
    (0, 0.0, 191.6247, 0.6142), (1, 0.1, 191.6247, 0.6142), (2, 0.2, 191.6247, 0.6142),
    (3, 0.3, 191.6247, 0.6142), (4, 0.4, 203.4836, 0.6201), (5, 0.5, 283.8874, 0.6281),
    (6, 0.6, 398.5822, 0.6252), (7, 0.7, 540.0401, 0.6111), (8, 0.8, 765.6784, 0.6250),
    (9, 0.9, 916.0312, 0.6271), (10, 1.0, 1068.7668, 0.6283),
)

#: The paper's own formulation: explicit Euler (eq. 7) and point obstacles (eq. 8).
PAPER_FORMULATION = {"scheme": "euler", "collision": "points"}


def paper_request(radius_m: float = 0.0,
                  center_m: Sequence[float] = OBSTACLE_CENTER_M) -> InterceptRequest:
    """Return the paper's case for obstacle radius ``radius_m`` (no obstacle when 0)."""
    obstacles = (Sphere(tuple(center_m), radius_m),) if radius_m > 0 else ()
    return InterceptRequest(TargetRelease(PAPER_RELEASE_M, PAPER_VELOCITY_M_S), obstacles)


@dataclass(frozen=True)
class SweepCase:
    """One row of our Table 2 beside the paper's."""

    case: int
    radius_m: float
    solution: Solution
    paper_cost: float
    paper_tf_s: float

    def to_dict(self) -> dict:
        s = self.solution
        return {
            "case": self.case, "radius": self.radius_m, "status": s.status, "cost": s.cost,
            "tf": s.tf_s, "iterations": s.iterations, "solve_time_s": s.solve_time_s,
            "intercept_error_m": s.intercept_error_m,
            "min_clearance_m": s.min_clearance_m if np.isfinite(s.min_clearance_m) else None,
            "final_q_deg": np.degrees(s.q[-1]).tolist(),
            "paper_cost": self.paper_cost, "paper_tf": self.paper_tf_s,
        }


def run_sweep(config: PlannerConfig, radii: Sequence[float] = SWEEP_RADII_M,
              center_m: Sequence[float] = OBSTACLE_CENTER_M,
              planner: InterceptPlanner | None = None,
              progress: Callable[[int, int, SweepCase], None] | None = None) -> list[SweepCase]:
    """Solve the paper's cases for each radius and keep the least-energy plan found.

    Each case is solved twice: as a continuation from the previous case's optimum (primal
    and dual), and from the cold guess. The two often end in different local minima (at
    Rs = 0.5 the continuation is better, at Rs = 1.0 the cold start is); the lower J wins.
    A backward pass then re-solves a case from its larger neighbour's plan wherever that
    plan is cheaper, since it is feasible for the smaller sphere too.
    """
    config = replace(config, max_obstacles=max(1, config.max_obstacles),
                     warm_max_iter=config.max_iter)
    # A planner given is used only if its solvers were built with this config: its warm
    # solver's iteration cap is fixed at build time, and a capped continuation falls back
    # to the cold guess and its basin (the bench's sweep ended at J = 38.31 at Rs = 0.5,
    # where the continuation reaches 34.31).
    if planner is None or planner.config != config:
        planner = InterceptPlanner(config, planner.model if planner is not None else None)
    paper = {round(r, 3): (j, tf) for _, r, j, tf in PAPER_TABLE2}
    out: list[SweepCase] = []
    previous = None
    for i, radius in enumerate(radii):
        request = paper_request(radius, center_m)
        candidates = [planner.solve(request, warm=False)]
        if previous is not None:
            candidates.append(planner.solve(request, warm=False, initial=previous.warm_start))
        # Solved plans first; a formulation that never meets the ball when executed (the
        # paper's own explicit Euler) still gets its least-energy converged plan, labelled
        # "inaccurate", so that its Table 2 can be compared with the paper's.
        solved = ([c for c in candidates if c.succeeded]
                  or [c for c in candidates if c.converged])
        sol = min(solved, key=lambda c: c.cost) if solved else candidates[-1]
        sol = replace(sol, solve_time_s=sum(c.solve_time_s for c in candidates))
        j, tf = paper.get(round(radius, 3), (float("nan"), float("nan")))
        case = SweepCase(i, float(radius), sol, j, tf)
        out.append(case)
        if sol.converged:
            previous = sol
        if progress is not None:
            progress(i + 1, len(radii), case)
    # A smaller sphere only enlarges the feasible set, so J cannot rise as Rs falls: a case
    # whose neighbour at the next larger radius found a cheaper plan is re-solved from there.
    for i in range(len(out) - 2, -1, -1):
        bigger, case = out[i + 1].solution, out[i]
        if not (bigger.converged and (rank(bigger) < rank(case.solution) or (
                rank(bigger) == rank(case.solution)
                and bigger.cost < case.solution.cost - 1e-9))):
            continue
        again = planner.solve(case.solution.request, warm=False, initial=bigger.warm_start)
        if again.converged and (rank(again) < rank(case.solution) or (
                rank(again) == rank(case.solution) and again.cost < case.solution.cost)):
            total = case.solution.solve_time_s + again.solve_time_s
            out[i] = replace(case, solution=replace(again, solve_time_s=total))
    return out
