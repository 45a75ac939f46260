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

"""Levers of the real-time solver issue: the rk4 scheme, the fast check, the SQP updates."""

import numpy as np
import pytest

from dcnlp_planner.core.execution import state_at
from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, Sphere, TargetRelease
from dcnlp_planner.core.rti import RealTimeIterations
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.verification import OpenLoopSimulator
from dcnlp_planner.errors import ConfigurationError

OBSTACLE = Sphere((0.761, -1.058, -1.486), 0.5)


@pytest.fixture(scope="module")
def rk4():
    return InterceptPlanner(PlannerConfig(segments=50, scheme="rk4", max_obstacles=1,
                                          update_solver="rti"))


@pytest.fixture(scope="module")
def hs50():
    return InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1))


def test_rk4_scheme_matches_hermite_simpson_and_the_continuous_dynamics(rk4, hs50):
    for radius in (0.0, 0.5):
        req = paper_request(radius)
        a = rk4.solve(req, warm=False)
        b = hs50.solve(req, warm=False)
        assert a.status == b.status == "solved"
        assert a.cost == pytest.approx(b.cost, rel=1e-3)
        assert a.tf_s == pytest.approx(b.tf_s, abs=1e-3)
        # Multiple shooting: the plan's own states are RK4's, so CVODES (the planner's
        # check) finds the integrator's error alone.
        assert a.intercept_error_m < 1e-4


def test_fixed_step_check_agrees_with_cvodes(rk4):
    sol = rk4.solve(paper_request(0.5), warm=False)
    fast = OpenLoopSimulator(rk4.model, 50, method="rk4")
    ref = rk4.simulator.simulate(sol.request.start_state, sol.tau, sol.tf_s, 9.81)
    got = fast.simulate(sol.request.start_state, sol.tau, sol.tf_s, 9.81)
    assert np.array_equal(ref.t_s, got.t_s)
    assert np.max(np.abs(ref.states - got.states)) < 1e-6
    with pytest.raises(ConfigurationError, match="cvodes"):
        OpenLoopSimulator(rk4.model, 50, method="euler")


def _update(planner, radius, moved, dt=0.03):
    """Plan, then splice an update at ``dt`` for a ball that moved by ``moved`` (m)."""
    obstacles = (Sphere(OBSTACLE.center_m, radius),) if radius else ()
    first = planner.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), obstacles),
                          warm=False)
    ball = TargetRelease((1.0, 0.5, 0.0)).advanced(dt)
    ball = TargetRelease(tuple(np.add(ball.position_m, moved)), ball.velocity_m_s)
    req = InterceptRequest(ball, obstacles, tuple(state_at(first, dt)))
    guess = shifted_guess(planner.nlp, first, dt)
    return req, guess, planner.solve_from_start(req, guess, warm=True, update=True)


@pytest.mark.parametrize("radius, moved", [(0.0, (0.0, 0.0, 0.0)), (0.5, (0.0, 0.0, 0.0)),
                                           (0.0, (0.002, -0.001, 0.001))])
def test_real_time_iterations_reach_ipopts_answer(rk4, radius, moved):
    req, guess, upd = _update(rk4, radius, moved)
    assert upd.status == "solved"
    ref = rk4.solve_from_start(req, guess, warm=True)  # IPOPT, converged to 1e-8
    assert ref.nlp_solver == "ipopt" and ref.status == "solved"
    assert upd.nlp_solver == "rti", upd.message
    assert upd.cost == pytest.approx(ref.cost, rel=1e-3)
    assert upd.tf_s == pytest.approx(ref.tf_s, abs=1e-3)
    assert np.max(np.abs(upd.q - ref.q)) < 1e-2
    assert upd.max_constraint_violation <= 1e-6
    assert upd.intercept_error_m < 1e-3
    assert upd.min_clearance_m >= -1e-6


def test_real_time_iterations_fall_back_to_ipopt_when_not_feasible(rk4):
    # Measured: after a 1.5 cm jump the clipped-Hessian steps shrink only linearly, and
    # five leave the point 2e-6 infeasible: the update must come from IPOPT, solved, not
    # from the unfinished steps.
    _, _, upd = _update(rk4, 0.0, (0.01, -0.01, 0.005))
    assert upd.status == "solved" and upd.nlp_solver == "ipopt"
    assert upd.max_constraint_violation <= 1e-6


@pytest.mark.parametrize("radius, moved", [(0.0, (0.01, -0.01, 0.005)),
                                           (0.5, (-0.02, 0.01, 0.0))])
def test_fatrop_updates_reach_ipopts_answer(hs50, radius, moved):
    # The default update solver: fatrop on the Hermite-Simpson gap-closing form.
    assert hs50.update_solver == "fatrop"
    req, guess, upd = _update(hs50, radius, moved)
    ref = hs50.solve_from_start(req, guess, warm=True)  # IPOPT
    assert upd.status == ref.status == "solved"
    assert upd.nlp_solver == "fatrop" and ref.nlp_solver == "ipopt"
    assert upd.cost == pytest.approx(ref.cost, rel=1e-4)
    assert upd.tf_s == pytest.approx(ref.tf_s, abs=1e-4)
    assert np.max(np.abs(upd.q - ref.q)) < 1e-3
    assert upd.intercept_error_m < 1e-3


def test_update_solver_falls_back_where_a_scheme_has_no_gap_form():
    explicit = InterceptPlanner(PlannerConfig(segments=20, scheme="trapezoidal",
                                              dynamics="explicit"))
    assert explicit.update_solver == "ipopt"
    assert InterceptPlanner(PlannerConfig(segments=20, update_solver="ipopt")
                            ).update_solver == "ipopt"


def test_rti_needs_small_stages(hs50):
    with pytest.raises(ConfigurationError, match="rk4"):
        RealTimeIterations(hs50.nlp, None)
    with pytest.raises(ConfigurationError, match="update_solver"):
        PlannerConfig(update_solver="acados")
