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

"""The stop after a catch, closed around the measured joint state until the arm is at rest.

A stop planned at the catch runs open loop from the state the catch was planned to end in.
The arm really ends it elsewhere: the gripper closes a few milliseconds early and takes the
ball's last relative speed, the last approach update was 30 ms or more before the catch.
Measured in the simulated cell, lobs came to rest still turning at 0.06-0.16 rad/s, and an
arm hanging at rest swings on undamped. So while a stop runs, every ``STOP_UPDATE_PERIOD_S``
with a fresh ``joint_states``, it is planned again from the measured state carried to its
splice time, over what is left of it (a Newton update of the stop NLP, warm from the stop in
force), and spliced in as the plan in force ("stop" mode).
"""

from __future__ import annotations

from typing import Callable

from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.problem import InterceptRequest, TargetRelease
from dcnlp_planner.core.solver import Solution
from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.supervisor.budget import LatencyBudget
from dcnlp_planner.supervisor.data import Outcome, Plan, SupervisorSettings
from dcnlp_planner.supervisor.inforce import PlanInForce

#: A stop is planned again at most this often (s), from joint_states newer than the last.
STOP_UPDATE_PERIOD_S = 0.01
#: No stop is planned again in its last this long (s): the hold takes over.
MIN_STOP_LEFT_S = 0.05


def running_stop(plan: Plan | None) -> tuple[Solution, int] | None:
    """Return the stop ``plan`` commands (its plan and start, ns), or None without one."""
    if plan is None:
        return None
    if plan.mode == "stop":
        return plan.solution, plan.start_ns
    stop = plan.braking.solution if plan.braking is not None else None
    if stop is None:
        return None
    return stop, plan.start_ns + int(round(plan.solution.tf_s * 1e9))


class StopUpdates:
    """Plans the stop in force again from the measured state while it runs."""

    def __init__(self, settings: SupervisorSettings, clock_ns: Callable[[], int],
                 timer: Callable[[], float], budget: LatencyBudget, in_force: PlanInForce,
                 lock) -> None:
        self.settings, self.clock_ns, self.timer = settings, clock_ns, timer
        self.budget, self.in_force, self._lock = budget, in_force, lock
        self._measured_ns = -1      # the joint_states stamp the last stop update started from
        self._last_ns = -10 ** 18   # when the last stop update was made
        self.counts = {"stop_updates": 0}

    def due(self) -> bool:
        """Whether the stop in force should be planned again now."""
        if self.in_force.stops is None:
            return False
        with self._lock:
            plan, joints = self.in_force.plan, self.in_force.joints
        running = running_stop(plan)
        if running is None or joints is None or joints.stamp_ns <= self._measured_ns:
            return False
        stop, start_ns = running
        now = self.clock_ns()
        end_ns = start_ns + int(stop.tf_s * 1e9)
        return (start_ns <= joints.stamp_ns
                and now - self._last_ns >= STOP_UPDATE_PERIOD_S * 1e9
                and (end_ns - now) * 1e-9 > MIN_STOP_LEFT_S + self.budget.budget_s("update"))

    def update(self, config) -> Outcome | None:
        """Plan the stop in force again from the measured state; None where none is made.

        ``config``: the approach planner's configuration now (its limits and clearance).
        """
        began = self.timer()
        with self._lock:
            plan, joints = self.in_force.plan, self.in_force.joints
        running = running_stop(plan)
        if running is None or joints is None:
            return None
        stop, stop_ns = running
        self._measured_ns, self._last_ns = joints.stamp_ns, self.clock_ns()
        start_ns = self.clock_ns() + int(self.budget.budget_s("update") * 1e9)
        dt = (start_ns - stop_ns) * 1e-9
        left = stop.tf_s - dt
        if not (dt >= 0.0 and left > MIN_STOP_LEFT_S):
            return None
        state, source = self.in_force.start_state(start_ns, plan, joints, update=True)
        if source != "joint_states":
            return None
        stops = self.in_force.stops
        request = InterceptRequest(TargetRelease(stop.request.release.position_m),
                                   self.settings.obstacles, tuple(float(v) for v in state),
                                   self.settings.gravity_m_s2)
        planner = stops.planner
        planner.config = stops.stop_config(config, left)
        try:
            guess = shifted_guess(planner.nlp, stop, dt)
            sol = planner.solve_from_start(request, guess, warm=True, update=True,
                                           fallback=False)
        except DcnlpError:
            return None
        if not sol.usable:
            return None
        self.budget.record("update", self.timer() - began)
        values = {"target": plan.target, "target_id": plan.estimate.target_id,
                  "mode": "stop", "status": sol.status, "start_ns": start_ns,
                  "start_source": source, "solve_time_s": sol.solve_time_s,
                  "iterations": sol.iterations, "cost": sol.cost, "tf_s": sol.tf_s,
                  "rest_rate_rad_s": sol.intercept_error_m, "nlp_solver": sol.nlp_solver,
                  "min_clearance_m": sol.min_clearance_m}
        outcome = self.in_force.put_stop(plan, sol, start_ns, source, values)
        if outcome.kind == "publish":
            with self._lock:
                self.counts["stop_updates"] += 1
        return outcome
