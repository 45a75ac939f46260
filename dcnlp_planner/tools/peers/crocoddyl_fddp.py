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


"""Crocoddyl's FDDP on the catch with a fixed final time (runs where ``crocoddyl`` is).

Crocoddyl has no free final time and, in its own solvers, no terminal equality, so the
catch is posed as a Crocoddyl user would: n equal RK4 steps of the free forward dynamics
(pinocchio's ABA on the arm's URDF, torques held per step), the running cost
``0.5 |u|^2 dt`` and a stiff terminal cost on the end effector's distance from the ball at
the given final time. Solved by FDDP from the guess's torques (its states are rolled out
from them, as FDDP does). Nothing of ours is imported.
"""

from importlib import metadata
import json
import re
import sys
import time

import crocoddyl
import numpy as np
import pinocchio as pin

#: Weight of 0.5 |p_ee - p_ball|^2 at the end: the miss it leaves is about dJ/dp / W.
TERMINAL_WEIGHT = 1e7


def _model(urdf: str, gravity: float) -> pin.Model:
    # Pinocchio turns a URDF "continuous" joint into a unit-circle joint (nq = 2); the
    # catch never turns a joint a full circle, so a revolute joint without limits is the
    # same arm with the angles as coordinates.
    urdf = re.sub(r'type="continuous">', 'type="revolute">\n    <limit lower="-1e3" '
                  'upper="1e3" effort="1e6" velocity="1e6"/>', urdf)
    model = pin.buildModelFromXML(urdf)
    model.gravity.linear = np.array([0.0, 0.0, -gravity])
    return model


def solve(problem: dict) -> dict:
    n, g = int(problem["segments"]), float(problem["gravity_m_s2"])
    tf = float(problem["tf_bounds_s"][1])
    model = _model(problem["urdf"], g)
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    p0 = np.asarray(problem["release_position_m"])
    v0 = np.asarray(problem["release_velocity_m_s"])
    ball = p0 + v0 * tf + 0.5 * np.array([0.0, 0.0, -g]) * tf ** 2

    running_costs = crocoddyl.CostModelSum(state, actuation.nu)
    running_costs.addCost("torque", crocoddyl.CostModelResidual(
        state, crocoddyl.ResidualModelControl(state, actuation.nu)), 1.0)
    terminal_costs = crocoddyl.CostModelSum(state, actuation.nu)
    terminal_costs.addCost("catch", crocoddyl.CostModelResidual(
        state, crocoddyl.ResidualModelFrameTranslation(
            state, model.getFrameId("end_effector"), ball, actuation.nu)), TERMINAL_WEIGHT)

    def step(costs, dt):
        dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        return crocoddyl.IntegratedActionModelRK(dam, crocoddyl.RKType.four, dt)
    x0 = np.concatenate([problem["q0_rad"], problem["v0_rad_s"]])
    problem_ = crocoddyl.ShootingProblem(x0, [step(running_costs, tf / n)] * n,
                                         step(terminal_costs, 0.0))
    us0 = [np.asarray(u, dtype=float) for u in problem["guess"]["torques_nm"]]
    seconds, solver = [], None
    for _ in range(int(problem.get("repeats", 1))):
        solver = crocoddyl.SolverFDDP(problem_)
        solver.th_stop = 1e-12
        xs0 = problem_.rollout(us0)
        began = time.perf_counter()
        converged = solver.solve(xs0, us0, int(problem.get("max_iter", 500)), False)
        seconds.append(time.perf_counter() - began)
    return {"peer": "crocoddyl", "version": metadata.version("crocoddyl"),
            "method": f"FDDP, RK4 steps, terminal weight {TERMINAL_WEIGHT:g}, fixed t_f",
            "solve_s": seconds, "success": bool(converged),
            "status": "converged" if converged else "not converged",
            "iterations": int(solver.iter), "tf_s": tf,
            "torques_nm": np.asarray(solver.us).tolist(),
            "q_final_rad": np.asarray(solver.xs[-1])[:3].tolist(),
            "cost_reported": float(solver.cost)}


if __name__ == "__main__":
    print(json.dumps(solve(json.load(sys.stdin))))
