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

"""Updates spliced into a plan in force: the fatrop update solver and the fast check."""

import numpy as np
import pytest

from dcnlp_planner.core.execution import state_at
from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, Sphere, TargetRelease
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.verification import OpenLoopSimulator
from dcnlp_planner.errors import ConfigurationError

OBSTACLE = Sphere((0.761, -1.058, -1.486), 0.5)


@pytest.fixture(scope="module")
def hs50():
    return InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1))


def test_fixed_step_check_agrees_with_cvodes(hs50):
    sol = hs50.solve(paper_request(0.5), warm=False)
    fast = OpenLoopSimulator(hs50.model, 50, method="rk4")
    ref = hs50.simulator.simulate(sol.request.start_state, sol.tau, sol.tf_s, 9.81)
    got = fast.simulate(sol.request.start_state, sol.tau, sol.tf_s, 9.81)
    assert np.array_equal(ref.t_s, got.t_s)
    assert np.max(np.abs(ref.states - got.states)) < 1e-6
    with pytest.raises(ConfigurationError, match="cvodes"):
        OpenLoopSimulator(hs50.model, 50, method="euler")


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


@pytest.mark.parametrize("radius, moved", [(0.0, (0.01, -0.01, 0.005)),
                                           (0.5, (-0.02, 0.01, 0.0))])
def test_fatrop_updates_reach_ipopts_answer(hs50, radius, moved):
    # The default update solver: fatrop on the Hermite-Simpson gap-closing form.
    assert hs50.update_solver == "fatrop"
    req, guess, upd = _update(hs50, radius, moved)
    ref = hs50.solve_from_start(req, guess, warm=True)  # IPOPT, the full solver
    assert upd.status == ref.status == "solved"
    assert upd.nlp_solver == "fatrop" and ref.nlp_solver == "ipopt"
    assert upd.cost == pytest.approx(ref.cost, rel=1e-4)
    assert upd.tf_s == pytest.approx(ref.tf_s, abs=1e-4)
    assert np.max(np.abs(upd.q - ref.q)) < 1e-3
    assert upd.intercept_error_m < 1e-3 and upd.max_constraint_violation <= 1e-6
    assert upd.min_clearance_m >= -1e-6


def test_a_capped_fatrop_update_falls_back_to_ipopt():
    planner = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, update_max_iter=1))
    _, _, upd = _update(planner, 0.0, (0.01, -0.01, 0.005))
    # fatrop stops after one iteration; IPOPT, with the same cap, is what reports.
    assert upd.nlp_solver == "ipopt" and upd.status == "max_iterations"


def test_update_solver_falls_back_where_a_scheme_has_no_gap_form():
    explicit = InterceptPlanner(PlannerConfig(segments=20, scheme="trapezoidal",
                                              dynamics="explicit"))
    assert explicit.update_solver == "ipopt"
    assert InterceptPlanner(PlannerConfig(segments=20, update_solver="ipopt")
                            ).update_solver == "ipopt"
    with pytest.raises(ConfigurationError, match="update_solver"):
        PlannerConfig(update_solver="rti")
