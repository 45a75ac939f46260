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

"""What a plan becomes on the robot: braking phase, torque schedule, predicted arm state."""

import numpy as np
import pytest

from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.core.execution import braking_phase, command_schedule, limit_violation, state_at
from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver import InterceptPlanner


@pytest.fixture(scope="module")
def plan():
    planner = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0))
    return planner, planner.solve(paper_request(0.0))


def test_braking_phase_starts_at_the_intercept_and_ends_at_rest(plan):
    planner, sol = plan
    brake = braking_phase(planner.model, sol.q[-1], sol.qd[-1], 0.4, 20, 9.81)
    assert np.allclose(brake.q[0], sol.q[-1]) and np.allclose(brake.qd[0], sol.qd[-1])
    assert np.allclose(brake.qd[-1], 0.0, atol=1e-12)
    # The computed torques reproduce the cubic's acceleration through the dynamics.
    mid = 10
    x = np.empty(6)
    t_mid = 0.5 * (brake.t_s[mid] + brake.t_s[mid + 1])
    s = t_mid / 0.4
    dq = brake.q[-1] - sol.q[-1]
    q = sol.q[-1] + 0.4 * sol.qd[-1] * (s - 2 * s ** 2 + s ** 3) + dq * (3 * s ** 2 - 2 * s ** 3)
    qd = sol.qd[-1] * (1 - 4 * s + 3 * s ** 2) + dq * (6 * s - 6 * s ** 2) / 0.4
    x[0::2], x[1::2] = q, qd
    xdot = np.asarray(planner.model.forward_dynamics(x, brake.tau[mid], 9.81)).ravel()
    qdd = (sol.qd[-1] * (-4 + 6 * s) + dq * (6 - 12 * s) / 0.4) / 0.4
    assert np.allclose(xdot[1::2], qdd, atol=1e-8)
    with pytest.raises(ConfigurationError):
        braking_phase(planner.model, sol.q[-1], sol.qd[-1], 0.0, 20, 9.81)


def test_schedule_holds_gravity_or_zero(plan):
    planner, sol = plan
    brake = braking_phase(planner.model, sol.q[-1], sol.qd[-1], 0.4, 20, 9.81)
    sched = command_schedule(planner.model, sol, "gravity", brake)
    assert sched.torques.shape == (40 + 20, 3)
    assert np.all(np.diff(sched.start_times_s) > 0)
    assert sched.hold_time_s == pytest.approx(sol.tf_s + 0.4)
    assert np.allclose(sched.hold, np.asarray(planner.model.gravity(brake.q[-1], 9.81)).ravel())
    zero = command_schedule(planner.model, sol, "zero")
    assert np.allclose(zero.hold, 0.0) and zero.hold_time_s == pytest.approx(sol.tf_s)
    with pytest.raises(ConfigurationError):
        command_schedule(planner.model, sol, "float")


def test_state_at_interpolates_the_plan_and_rests_after_braking(plan):
    planner, sol = plan
    brake = braking_phase(planner.model, sol.q[-1], sol.qd[-1], 0.4, 20, 9.81)
    for k in (0, 7, 23, 40):
        x = state_at(sol, float(sol.t_s[k]), brake)
        assert np.allclose(x[0::2], sol.q[k], atol=1e-9)
        assert np.allclose(x[1::2], sol.qd[k], atol=1e-9)
    x = state_at(sol, sol.tf_s + 0.2, brake)
    assert np.allclose(x[0::2], brake.q[10], atol=1e-9)
    after = state_at(sol, sol.tf_s + 5.0, brake)
    assert np.allclose(after[0::2], brake.q[-1]) and np.allclose(after[1::2], 0.0)
    moving = state_at(sol, sol.tf_s + 5.0)
    assert np.allclose(moving[1::2], sol.qd[-1])


def test_limits_are_checked_on_braking_and_hold_commands(plan):
    planner, sol = plan
    brake = braking_phase(planner.model, sol.q[-1], sol.qd[-1], 0.4, 10, 9.81)
    schedule = command_schedule(planner.model, sol, "gravity", brake)
    hold = np.abs(schedule.hold).max()
    braking = np.abs(brake.tau).max()
    catch = np.abs(sol.tau).max()
    assert limit_violation(schedule, sol, None, None, brake) is None
    everything = max(hold, braking, catch)
    assert limit_violation(schedule, sol, everything * 1.001, None, brake) is None
    # Just below the largest command: refused, naming where it is.
    msg = limit_violation(schedule, sol, everything * 0.999, None, brake)
    biggest = ("hold" if hold >= everything else "braking" if braking >= everything
               else "catch")
    assert msg is not None and f"the {biggest} command needs" in msg
    # Without braking the hold is checked against the limit too: a limit the catch keeps
    # but the hold does not is refused as the hold's.
    no_brake = command_schedule(planner.model, sol, "gravity", None)
    held = np.abs(no_brake.hold).max()
    if held > catch:
        assert "the hold command needs" in limit_violation(no_brake, sol, 0.5 * (held + catch),
                                                           None)
    else:
        assert limit_violation(no_brake, sol, 0.5 * (held + catch), None).startswith(
            "the catch command needs")
    # Joint rates: the plan's own and the braking phase's (which only slows down).
    fastest = np.abs(sol.qd).max()
    assert np.abs(brake.qd).max() <= fastest + 1e-12
    assert limit_violation(schedule, sol, None, fastest * 1.001, brake) is None
    assert "rad/s" in limit_violation(schedule, sol, None, fastest * 0.9, brake)


def test_states_at_meets_every_node_and_is_continuous_between():
    from dcnlp_planner.core.execution import states_at
    planner = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=0))
    sol = planner.solve(paper_request(0.0), warm=False)
    brake = braking_phase(planner.model, sol.q[-1], sol.qd[-1], 0.3, 8, 9.81)
    at_nodes = states_at(sol, sol.t_s, brake)
    assert np.allclose(at_nodes[:, 0::2], sol.q, atol=1e-12)
    assert np.allclose(at_nodes[:-1, 1::2], sol.qd[:-1], atol=1e-12)
    braking_nodes = states_at(sol, sol.tf_s + brake.t_s[1:-1], brake)
    assert np.allclose(braking_nodes[:, 0::2], brake.q[1:-1], atol=1e-12)
    fine = states_at(sol, np.linspace(0.0, sol.tf_s, 3001), brake)
    assert np.abs(np.diff(fine[:, 0::2], axis=0)).max() < 0.01  # no jump anywhere
    assert np.allclose(states_at(sol, [sol.tf_s + 5.0], brake)[0, 1::2], 0.0)
