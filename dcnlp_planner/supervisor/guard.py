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

"""The clearance guard: an arm off its plan near a sphere stops where it is.

Every plan sent keeps ``clearance_m`` from every sphere, checked open loop over the whole
trajectory. What no plan can promise is the arm that leaves it: in the simulated cell a
ball that struck link 2 knocked the arm off its plan, the plan's torques, sent open loop,
then drove it 20-100 mm into the sphere beside it (the cell measured, 2026-12-24, 1-2
throws in 24 around ``(1.0, -0.3, -0.9) r 0.3``).

So on every joint state measured while a plan is in force and a sphere is known, the
guard compares the arm with the plan. It trips when

* a link is closer to a sphere than half of ``clearance_m``, plan or not (no plan sent
  comes that close), or
* the arm is more than :data:`GUARD_DEVIATION_RAD` off the plan (wherever the plan was
  over the last :data:`GUARD_LAG_S`) and a link is within
  ``clearance_m`` (at least :data:`GUARD_MIN_MARGIN_M`) of a sphere now or where the arm
  would be at rest after braking (the measured angles plus the rates times
  :data:`BRAKE_TIME_S`), or
* while the plan's commands are sent, the arm is more than :data:`GUARD_LOST_RAD` off it, or
* braking from where it is would take a link into a sphere (checked along the braking's way,
  :data:`BRAKE_WAY`), on the plan or not.

Tripped, the plan is abandoned (its ball is planned no more, ERROR ``guarded``), its stream
stops, and the arm brakes: computed torque that takes each joint rate down with time
constant :data:`BRAKE_TIME_S`, then, at rest, the feedback hold's PD where it stopped.
The next ball's plan ends the braking.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from dcnlp_planner.core.execution import states_at
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import arm_clearances_along, PlannerConfig
from dcnlp_planner.supervisor.data import JointMeasurement, Outcome, Plan, SupervisorSettings
from dcnlp_planner.supervisor.inforce import hold_command, HOLD_REACH_RAD

#: How far (rad, any joint) the measured arm may be from its plan before the guard asks
#: whether it is heading into a sphere: the cell's tracking of a plan stays within a few
#: hundredths of a rad until something strikes it.
GUARD_DEVIATION_RAD = 0.05
#: How far (rad, any joint) from its plan, while its commands are sent, the arm has lost
#: it: measured in the simulated cell, an arm struck by the ball was 2.6 rad off its plan
#: before it came within 0.1 m of the sphere it then entered.
GUARD_LOST_RAD = 0.5
#: How late (s) an arm may follow its plan and still be on it: compared with the plan
#: at the measurement's stamp alone, the DDS cell's arm was 0.5-0.7 rad "off" a fast plan
#: it was following 50 ms behind, and the guard stopped it for nothing (2026-12-24).
GUARD_LAG_S = 0.1
#: The braking's time constant (s): each joint rate decays as exp(-t / BRAKE_TIME_S), so
#: the arm comes to rest about ``qd * BRAKE_TIME_S`` from where it tripped.
BRAKE_TIME_S = 0.05
#: The least margin (m) the guard keeps, whatever ``clearance_m``: an arm off its plan is
#: braked before it touches a sphere even by a planner that keeps none.
GUARD_MIN_MARGIN_M = 0.02
#: The fractions of the braking's way (to ``q + qd * BRAKE_TIME_S``) checked for clearance.
BRAKE_WAY = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Joint rates (rad/s, every joint) below which the braking arm is at rest and held.
BRAKE_REST_RAD_S = 0.05


def braking_clearances(model: ArmModel, q_rows, qd_rows, spheres, collision: str) -> np.ndarray:
    """Return the clearances (m, N x len(BRAKE_WAY) x spheres) along each state's braking.

    The guard's braking takes the arm from ``q`` along ``q + qd * BRAKE_TIME_S * f`` for f
    from 0 to 1: :data:`BRAKE_WAY` samples that way for each of the N states (rows).
    """
    q, qd = np.atleast_2d(q_rows).astype(float), np.atleast_2d(qd_rows).astype(float)
    fractions = np.asarray(BRAKE_WAY)
    way = q[:, None, :] + fractions[None, :, None] * (qd * BRAKE_TIME_S)[:, None, :]
    clear = arm_clearances_along(model, way.reshape(-1, 3), spheres, collision)
    return clear.reshape(len(q), len(fractions), -1)


def unstoppable(model: ArmModel, sol, spheres, collision: str) -> tuple[float, float, int] | None:
    """Where the guard could not brake ``sol``'s approach clear of ``spheres``, or None.

    For each of its nodes, the braking's way from there (:data:`BRAKE_WAY`); returns the
    first node's time (s after the plan's start), how far inside a sphere that braking ends
    (its clearance, m, negative) and which sphere. A plan the guard could not stop clear
    at every instant has no room for any error near a sphere: in the DDS cell one (J =
    25,713, the elbow at 44 rad/s) passed the sphere, the arm drifted 0.03 rad off it, and
    braked from 0.5 m away it still went 86 mm in.
    """
    if not spheres:
        return None
    per_node = braking_clearances(model, sol.q, sol.qd, spheres, collision).min(axis=1)
    inside = np.flatnonzero(per_node.min(axis=1) < 0.0)
    if inside.size == 0:
        return None
    k = int(inside[0])
    return float(sol.t_s[k]), float(per_node[k].min()), int(np.argmin(per_node[k]))


class ClearanceGuard:
    """Watches the measured arm against the plan in force and the spheres; brakes it."""

    def __init__(self, model: ArmModel, limits: Callable[[], PlannerConfig],
                 settings: SupervisorSettings, lock) -> None:
        self.model, self._limits, self.settings, self._lock = model, limits, settings, lock
        #: The target whose plan the guard abandoned (0: none), and the posture it holds
        #: once at rest (with the gravity compensation there).
        self.target = 0
        self._anchor: tuple[np.ndarray, np.ndarray] | None = None
        self.counts = {"guarded": 0}

    def braking(self, plan: Plan | None) -> bool:
        """Whether ``plan`` (the plan in force) belongs to the ball the guard abandoned."""
        return plan is not None and self.target != 0 and plan.target == self.target

    def watch(self, plan: Plan | None, measurement: JointMeasurement) -> Outcome | None:
        """Trip on ``measurement`` against ``plan`` (see the module); its ERROR, or None."""
        spheres = self.settings.obstacles
        if plan is None or not spheres or self.braking(plan):
            return None
        if measurement.stamp_ns < plan.start_ns:
            return None  # before its start the arm is where the last plan left it
        config = self._limits()
        state = np.asarray(measurement.state, dtype=float)
        q, qd = state[0::2], state[1::2]
        t_s = (measurement.stamp_ns - plan.start_ns) * 1e-9
        streaming = t_s < plan.schedule.hold_time_s
        if streaming:
            # Off the plan at any time in the last GUARD_LAG_S: an arm that follows it late
            # (commands and joint states travel; a simulated cell falls behind the clock)
            # is on it.
            times = np.clip(t_s - np.arange(0.0, GUARD_LAG_S + 1e-9, 0.005), 0.0, None)
            planned = states_at(plan.solution, times, plan.braking)[:, 0::2]
        else:
            planned = np.asarray(plan.schedule.end_q, dtype=float)[None, :]
        off = float(np.min(np.max(np.abs(q[None, :] - planned), axis=1)))
        clear = braking_clearances(self.model, q, qd, spheres, config.collision)[0]
        now, ahead = float(clear[0].min()), float(clear.min())
        margin = max(config.clearance_m, GUARD_MIN_MARGIN_M)
        floor = 0.5 * config.clearance_m  # no plan sent passes closer
        # Lost: its torques, sent open loop, drive an arm that is elsewhere (only while
        # they are sent: between throws a cell homes the arm far from the last plan's end).
        lost = streaming and off > GUARD_LOST_RAD
        # Braking from here would end inside a sphere: on its plan or not, an arm this fast
        # this near has no room left for any error (the DDS cell: an arm 0.05 rad off a
        # plan it followed at 9 m/s past the sphere was tripped 30 ms before it, and braked
        # 53 mm into it).
        doomed = ahead < 0.0
        if not (lost or doomed or now < floor
                or (off > GUARD_DEVIATION_RAD and ahead < margin)):
            return None
        k = int(np.argmin(clear.min(axis=0)))
        with self._lock:
            self.target, self._anchor = plan.target, None
            self.counts["guarded"] += 1
        sphere = spheres[k]
        values = {"status": "guarded", "request_id": plan.estimate.sequence,
                  "target": plan.target, "target_id": plan.estimate.target_id,
                  "estimate_stamp_ns": plan.estimate.stamp_ns,
                  "min_clearance_m": now, "braked_clearance_m": ahead,
                  "off_plan_rad": off, "obstacle": k}
        return Outcome("refuse", "ERROR", "guarded", (
            f"the arm is {off:.3f} rad off its plan{' (lost)' if lost else ''} and "
            f"{now * 1e3:.1f} mm from obstacle {k} "
            f"(centre {tuple(round(c, 3) for c in sphere.center_m)} m, radius "
            f"{sphere.radius_m:g} m; {ahead * 1e3:.1f} mm once braked, margin {margin:g} m): "
            "its plan is abandoned and the arm brakes where it is"), values)

    def brake_torque(self, plan: Plan | None, measurement: JointMeasurement
                     ) -> np.ndarray | None:
        """Return the braking command (N m) while the guard holds ``plan``'s arm, else None."""
        if not self.braking(plan):
            return None
        state = np.asarray(measurement.state, dtype=float)
        q, qd = state[0::2], state[1::2]
        gravity = plan.solution.request.gravity_m_s2
        with self._lock:
            anchor = self._anchor
            # At rest it is held there; found far from there later, it was moved by
            # something else (a cell's homing between throws) and is held where it is,
            # as the feedback hold does: pulled back, it crossed the sphere again.
            if ((anchor is None and float(np.max(np.abs(qd))) < BRAKE_REST_RAD_S)
                    or (anchor is not None
                        and float(np.max(np.abs(q - anchor[0]))) > HOLD_REACH_RAD)):
                anchor = self._anchor = (q.copy(),
                                         self.model.evaluate("gravity", q, gravity)[0][:, 0])
        limit = self._limits().torque_limit_nm
        if anchor is not None:
            return hold_command(self.settings, anchor, q, qd, limit)
        (tau,) = self.model.evaluate("inverse_dynamics", q, qd, -qd / BRAKE_TIME_S, gravity)
        tau = np.asarray(tau, dtype=float)[:, 0]
        return tau if limit is None else np.clip(tau, -limit, limit)
