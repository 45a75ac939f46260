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
Updates spliced into a plan in force use a fixed-step RK4 instead (``method="rk4"``),
tested against CVODES.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dcnlp_planner.core.compiled import BufferedFunction, compiled_or_virtual
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import arm_clearances_along, Sphere
from dcnlp_planner.errors import ConfigurationError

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

    def __init__(self, model: ArmModel, segments: int, samples_per_segment: int = 4,
                 method: str = "cvodes") -> None:
        self.model = model
        self.segments = segments
        self.samples = samples_per_segment
        self.method = method
        x, p, ode = _held_torque_ode(model)
        grid = [(i + 1) / samples_per_segment for i in range(samples_per_segment)]
        if method == "cvodes":
            integ = ca.integrator("segment", "cvodes", {"x": x, "p": p, "ode": ode}, 0.0, grid,
                                  {"abstol": _SIM_TOL, "reltol": _SIM_TOL,
                                   "max_num_steps": 100000})
            xs = integ(x0=x, p=p)["xf"]
            seg = ca.Function("seg", [x, p], [xs[:, -1], xs])
        elif method == "rk4":
            # A fixed-step check for updates, where CVODES (about 20 ms at n = 50) would cost
            # more than the update: RK4_SUBSTEPS steps per sample, 16 a segment, within
            # 1e-6 of CVODES on the Table 2 motions (test_realtime.py). The whole segment
            # is compiled: 0.6 ms at n = 30, against 1.45 ms stepping a compiled RK4 step
            # from CasADi's virtual machine (its 480 calls were the cost).
            seg = compiled_or_virtual(
                _rk4_segment(_rk4_step(model), samples_per_segment,
                             f"dcnlp_check_rk4_segment_{samples_per_segment}"),
                "the open-loop check of updates")
        else:
            raise ConfigurationError(f"open-loop check method must be 'cvodes' or 'rk4', got "
                                     f"{method!r}")
        self._run = BufferedFunction(seg.mapaccum("plan", segments))

    def simulate(self, x0, tau: np.ndarray, tf_s: float, gravity_m_s2: float) -> OpenLoopResult:
        """Apply ``tau`` (segments x 3, N m) from ``x0`` over ``[0, tf_s]``."""
        tau = np.asarray(tau, dtype=float)
        h = tf_s / self.segments
        params = np.vstack([tau.T, np.full((1, self.segments), h),
                            np.full((1, self.segments), gravity_m_s2)])
        _, dense = self._run(np.asarray(x0, dtype=float), params)
        dense = dense.reshape(-1, 6)  # column-major (6 x samples): one state a row
        t = np.concatenate([[0.0], np.arange(1, dense.shape[0] + 1) * h / self.samples])
        return OpenLoopResult(t, np.vstack([np.asarray(x0, dtype=float)[None, :], dense]))


#: RK4 steps per sample of the fixed-step open-loop check. Measured at n = 30 on Table 2's
#: Case 0, Rs = 0.5 and 0.8 against CVODES: 8 steps agree to 6e-8 in 0.71 ms, 4 to 9e-7 in
#: 0.29 ms, 2 to 1.3e-5 in 0.18 ms. The check's tolerance is a centimetre; an update's
#: time is the arm's delay.
RK4_SUBSTEPS = 4


def _held_torque_ode(model: ArmModel):
    """``(x, p, xdot)``: the arm under torque ``p[:3]`` held for ``h = p[3]`` s, in unit time.

    ``p[4]`` is gravity (m/s^2). With ``h = 1`` the time is seconds.
    """
    x = ca.SX.sym("x", 6)
    p = ca.SX.sym("p", 5)  # torque (3), segment duration h (s), gravity (m/s^2)
    return x, p, p[3] * model.forward_dynamics(x, p[:3], p[4])


def held_torque_step(model: ArmModel) -> ca.Function:
    """``(x, p, dt) -> x``: one RK4 step of the held-torque ODE, compiled if possible.

    The supervisor's state predictor steps it (``h = 1``, ``dt`` in seconds). The
    open-loop check compiles its segments of the same step instead (0.7 s with gcc).
    """
    return compiled_or_virtual(_rk4_step(model), "the state prediction")


def _rk4_step(model: ArmModel) -> ca.Function:
    """``(x, p, dt) -> x``: the RK4 step of the held-torque ODE, as an SX function."""
    x, p, ode = _held_torque_ode(model)
    dt = ca.SX.sym("dt")
    k1 = ode
    k2 = ca.substitute(ode, x, x + 0.5 * dt * k1)
    k3 = ca.substitute(ode, x, x + 0.5 * dt * k2)
    k4 = ca.substitute(ode, x, x + dt * k3)
    return ca.Function("dcnlp_check_rk4_step", [x, p, dt],
                       [x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)])


def _rk4_segment(step: ca.Function, samples: int, name: str = "seg") -> ca.Function:
    """``(x, p) -> (x at the end, states at the samples)`` of one segment (unit time)."""
    x, p = ca.MX.sym("x", 6), ca.MX.sym("p", 5)
    dt = 1.0 / (samples * RK4_SUBSTEPS)
    out, state = [], x
    for _ in range(samples):
        for _ in range(RK4_SUBSTEPS):
            state = step(state, p, dt)
        out.append(state)
    return ca.Function(name, [x, p], [state, ca.horzcat(*out)])


def min_clearance_along(model: ArmModel, states: np.ndarray, spheres: tuple[Sphere, ...],
                        collision: str) -> np.ndarray:
    """Smallest clearance (m) from each sphere over all sampled states (inf if no spheres)."""
    if not spheres:
        return np.zeros(0)
    states = np.asarray(states, dtype=float).reshape(-1, 6)
    return arm_clearances_along(model, states[:, 0::2], spheres, collision).min(axis=0)
