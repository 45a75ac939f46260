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


"""Drake's DirectCollocation + IPOPT on the catch (runs in an environment with ``drake``).

Drake's own Hermite-Simpson transcription (cubic states, first-order-hold torques) of a
MultibodyPlant parsed from the arm's URDF, with equal time steps, free final time in the
request's window, the end effector on the ball at the final time (through the plant's own
kinematics, symbolic) and the running cost 0.5 |u|^2. This is how a Drake user would write
the problem; nothing of ours is imported. Solved by Drake's IpoptSolver, cold, from the
guess given.
"""

from importlib import metadata
import json
import sys
import time

import numpy as np
from pydrake.all import (DirectCollocation, IpoptSolver, MultibodyPlant, Parser,
                         PiecewisePolynomial, SolverOptions)


def _plant(urdf: str, gravity: float) -> MultibodyPlant:
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromString(urdf, "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link"))
    # The URDF has no transmissions, so Drake would make no actuators: one per joint.
    for name in ("joint1", "joint2", "joint3"):
        plant.AddJointActuator(f"{name}_motor", plant.GetJointByName(name))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -gravity])
    plant.Finalize()
    return plant


def solve(problem: dict) -> dict:
    n, g = int(problem["segments"]), float(problem["gravity_m_s2"])
    plant = _plant(problem["urdf"], g)
    dircol = DirectCollocation(
        plant, plant.CreateDefaultContext(), num_time_samples=n + 1,
        minimum_time_step=problem["tf_bounds_s"][0] / n,
        maximum_time_step=problem["tf_bounds_s"][1] / n,
        input_port_index=plant.get_actuation_input_port().get_index())
    prog = dircol.prog()
    dircol.AddEqualTimeIntervalsConstraints()
    u = dircol.input()
    dircol.AddRunningCost(0.5 * u.dot(u))
    x0 = np.concatenate([problem["q0_rad"], problem["v0_rad_s"]])
    prog.AddBoundingBoxConstraint(x0, x0, dircol.initial_state())

    sym = plant.ToSymbolic()
    ctx = sym.CreateDefaultContext()
    sym.SetPositions(ctx, dircol.final_state()[:3])
    ee = sym.CalcPointsPositions(ctx, sym.GetFrameByName("end_effector"), np.zeros(3),
                                 sym.world_frame())[:, 0]
    tf = n * dircol.time_step(0)[0]
    p0 = np.asarray(problem["release_position_m"])
    v0 = np.asarray(problem["release_velocity_m_s"])
    ball = p0 + v0 * tf + 0.5 * np.array([0.0, 0.0, -g]) * tf ** 2
    for i in range(3):
        prog.AddConstraint(ee[i] - ball[i] == 0)

    guess = problem["guess"]
    times = np.linspace(0.0, guess["tf_s"], n + 1)
    knots_u = np.vstack([guess["torques_nm"], guess["torques_nm"][-1:]]).T
    knots_x = np.hstack([guess["q_rad"], guess["v_rad_s"]]).T
    options = SolverOptions()
    options.SetOption(IpoptSolver.id(), "print_level", 0)
    options.SetOption(IpoptSolver.id(), "tol", 1e-8)
    solver = IpoptSolver()
    seconds, result = [], None
    for _ in range(int(problem.get("repeats", 1))):
        dircol.SetInitialTrajectory(PiecewisePolynomial.FirstOrderHold(times, knots_u),
                                    PiecewisePolynomial.FirstOrderHold(times, knots_x))
        began = time.perf_counter()
        result = solver.Solve(prog, None, options)
        seconds.append(time.perf_counter() - began)
    x = dircol.GetStateSamples(result)
    return {"peer": "drake", "version": metadata.version("drake"),
            "method": "DirectCollocation (Hermite-Simpson, first-order-hold torques) + IPOPT",
            "solve_s": seconds, "success": bool(result.is_success()),
            "status": str(result.get_solution_result()),
            "tf_s": float(dircol.GetSampleTimes(result)[-1]),
            "knot_torques_nm": dircol.GetInputSamples(result).T.tolist(),
            "q_final_rad": x[:3, -1].tolist(),
            "cost_reported": float(result.get_optimal_cost())}


if __name__ == "__main__":
    print(json.dumps(solve(json.load(sys.stdin))))
