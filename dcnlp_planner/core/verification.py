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

"""Checks a plan against the continuous dynamics, independently of the transcription.

The planned torques are applied as a zero-order hold to the arm's ODE and integrated with
CVODES at tight tolerances; the end effector's miss distance from the ball at ``t_f`` is the
*open-loop intercept error* a user would see if the plan were executed perfectly.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import Sphere, arm_clearances

_SIM_TOL = 1e-12


@dataclass(frozen=True)
class OpenLoopResult:
    """Dense samples of the simulated motion: times (s) and paper-ordered states."""

    t_s: np.ndarray
    states: np.ndarray

    @property
    def final_state(self) -> np.ndarray:
        return self.states[-1]


class OpenLoopSimulator:
    """Integrates the held-torque plan; built once per (model, segments, samples)."""

    def __init__(self, model: ArmModel, segments: int, samples_per_segment: int = 4) -> None:
        self.model = model
        self.segments = segments
        self.samples = samples_per_segment
        x = ca.SX.sym("x", 6)
        p = ca.SX.sym("p", 5)  # torque (3), segment duration h (s), gravity (m/s^2)
        ode = p[3] * model.forward_dynamics(x, p[:3], p[4])
        grid = [(i + 1) / samples_per_segment for i in range(samples_per_segment)]
        integ = ca.integrator("segment", "cvodes", {"x": x, "p": p, "ode": ode}, 0.0, grid,
                              {"abstol": _SIM_TOL, "reltol": _SIM_TOL, "max_num_steps": 100000})
        xs = integ(x0=x, p=p)["xf"]
        seg = ca.Function("seg", [x, p], [xs[:, -1], xs])
        self._run = seg.mapaccum("plan", segments)

    def simulate(self, x0, tau: np.ndarray, tf_s: float, gravity_m_s2: float) -> OpenLoopResult:
        """Apply ``tau`` (segments x 3, N m) from ``x0`` over ``[0, tf_s]``."""
        tau = np.asarray(tau, dtype=float)
        h = tf_s / self.segments
        params = np.vstack([tau.T, np.full((1, self.segments), h),
                            np.full((1, self.segments), gravity_m_s2)])
        _, dense = self._run(np.asarray(x0, dtype=float), params)
        dense = np.asarray(dense).T
        t = np.concatenate([[0.0], np.arange(1, dense.shape[0] + 1) * h / self.samples])
        return OpenLoopResult(t, np.vstack([np.asarray(x0, dtype=float)[None, :], dense]))


def min_clearance_along(model: ArmModel, states: np.ndarray, spheres: tuple[Sphere, ...],
                        collision: str) -> np.ndarray:
    """Smallest clearance (m) from each sphere over all sampled states (inf if no spheres)."""
    if not spheres:
        return np.zeros(0)
    out = np.full(len(spheres), np.inf)
    for x in states:
        out = np.minimum(out, arm_clearances(model, x[0::2], spheres, collision))
    return out
