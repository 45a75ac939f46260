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

"""The interception NLP: accuracy of each transcription, obstacles, warm start, Table 2."""

from dataclasses import replace

import numpy as np
import pytest

from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.core.paper import paper_request, run_sweep
from dcnlp_planner.core.problem import (InterceptRequest, PlannerConfig, Sphere, TargetRelease,
                                        arm_clearances, validate_request)
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.verification import min_clearance_along


@pytest.fixture(scope="module")
def hs():
    return InterceptPlanner(PlannerConfig(max_obstacles=1))


@pytest.fixture(scope="module")
def paper_planner():
    return InterceptPlanner(PlannerConfig(scheme="euler", collision="points", max_obstacles=1))


@pytest.fixture(scope="module")
def case0(hs):
    return hs.solve(paper_request(0.0), warm=False)


def _dense_link_clearance(planner, sol):
    sim = planner.simulator.simulate(sol.request.start_state, sol.tau, sol.tf_s, 9.81)
    return min_clearance_along(planner.model, sim.states, sol.request.obstacles, "links")


def test_case0_hermite_simpson_catches_the_ball(hs, case0):
    sol = case0
    assert sol.status == "solved"
    assert sol.max_constraint_violation < 1e-8
    assert 0.05 <= sol.tf_s <= 0.6285
    # The plan's torques, held per segment on the continuous dynamics, reach the ball.
    assert sol.intercept_error_m < 1e-4
    assert sol.planned_miss_m < 1e-8
    assert np.allclose(hs.model.end_effector(sol.q[-1]),
                       TargetRelease((1.0, 0.5, 0.0)).position_at(sol.tf_s), atol=1e-8)
    assert sol.tau.shape == (100, 3) and sol.q.shape == (101, 3) and sol.t_s.shape == (101,)
    assert np.allclose(sol.q[0], 0.0) and np.allclose(sol.qd[0], 0.0)
    # The cost is eq. (16) evaluated on the returned torques.
    assert sol.cost == pytest.approx(0.5 * np.sum(sol.tau ** 2) * sol.tf_s / 100, rel=1e-12)
    # The best local minimum we know for this model (NOTES.md: 29.54 for Euler).
    assert sol.cost == pytest.approx(31.0651, abs=1e-3)


def test_case0_paper_formulation_reproduces_notes_and_misses_by_centimetres(paper_planner):
    sol = paper_planner.solve(paper_request(0.0), warm=False)
    # IPOPT converges, but the plan misses when executed: "inaccurate", never "solved".
    assert sol.status == "inaccurate" and sol.converged and not sol.succeeded
    assert "would miss the ball" in sol.message and "more segments" in sol.message
    assert sol.cost == pytest.approx(29.54, abs=0.01)
    assert sol.tf_s == pytest.approx(0.6099, abs=1e-3)
    assert np.allclose(np.degrees(sol.q[-1]), [0.0, 86.4, 37.9], atol=0.1)
    # Euler's plan meets the ball only in its own discrete model.
    assert sol.planned_miss_m < 1e-8
    assert 0.02 < sol.intercept_error_m < 0.2


def test_transcriptions_converge_to_one_answer():
    costs = {}
    for scheme, n in [("euler", 50), ("euler", 200), ("trapezoidal", 50), ("hermite-simpson", 50),
                      ("hermite-simpson", 100)]:
        planner = InterceptPlanner(PlannerConfig(scheme=scheme, segments=n, max_obstacles=0))
        sol = planner.solve(paper_request(0.0))
        assert sol.converged, (scheme, n, sol.status)
        # Euler's plans miss the ball when executed (by centimetres): never "solved".
        assert sol.succeeded == (scheme != "euler"), (scheme, n, sol.status)
        costs[scheme, n] = sol
    ref = costs["hermite-simpson", 100]
    # Held torques are a coarser control at n = 50, so J differs slightly even though the
    # state integration is fourth order; Euler's error is two orders larger.
    assert abs(costs["hermite-simpson", 50].cost - ref.cost) < 2e-4 * ref.cost
    assert abs(costs["trapezoidal", 50].cost - ref.cost) < 0.5
    e50 = abs(costs["euler", 50].cost - ref.cost)
    e200 = abs(costs["euler", 200].cost - ref.cost)
    assert e200 < e50 / 2.5, (e50, e200)  # first order: four times the segments, ~1/4 error
    assert costs["euler", 200].intercept_error_m < costs["euler", 50].intercept_error_m / 2
    assert costs["hermite-simpson", 50].intercept_error_m < 1e-4


def test_explicit_and_implicit_dynamics_agree():
    req = paper_request(0.0)
    # One parked obstacle slot, as the CLI and the node always have: without any, the
    # explicit form's IPOPT path (MUMPS unscaled) ends in the early-fold minimum, J = 38.3.
    a = InterceptPlanner(PlannerConfig(segments=20, max_obstacles=1)).solve(req)
    explicit = PlannerConfig(segments=20, max_obstacles=1, dynamics="explicit")
    b = InterceptPlanner(explicit).solve(req)
    assert a.succeeded and b.succeeded
    assert a.cost == pytest.approx(b.cost, rel=1e-6)
    assert np.allclose(a.tau, b.tau, atol=1e-4)


def test_warm_start_after_small_change_matches_cold(hs, case0):
    moved = InterceptRequest(TargetRelease((1.0, 0.53, 0.0)))
    warm = hs.solve(moved, initial=case0.warm_start)
    cold = InterceptPlanner(hs.config).solve(moved, warm=False)
    assert warm.succeeded and cold.succeeded and warm.warm_started and not cold.warm_started
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    assert warm.iterations < cold.iterations


def test_links_model_keeps_every_link_outside_between_nodes(hs, case0):
    sol = hs.solve(paper_request(0.6), warm=False)
    assert sol.succeeded
    assert sol.cost > case0.cost + 1.0
    dense = _dense_link_clearance(hs, sol)
    assert dense.min() > -1e-3
    assert sol.min_clearance_m == pytest.approx(dense.min())
    assert sol.obstacle_multipliers.shape[1] == 1 and sol.obstacle_multipliers.max() > 0


def test_points_model_lets_a_link_cut_through(paper_planner, hs):
    """Eq. (8) guards three points only; between them a link can pass through the sphere."""
    nominal = paper_planner.solve(paper_request(0.0), warm=False)
    j2, j3, _ = paper_planner.model.points(nominal.q[50])
    # On the middle of link 2: 0.5 m from joints 2 and 3, which keep that distance (joint 3
    # circles joint 2), and the end effector never folds that close.
    sphere = Sphere(tuple((j2 + j3) / 2), 0.15)
    request = InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), (sphere,))
    sol = paper_planner.solve(request)
    assert sol.converged  # Euler's plans miss when executed (see above): not "solved"
    assert sol.cost == pytest.approx(nominal.cost, rel=1e-6)  # the points never get close
    links = [arm_clearances(paper_planner.model, q, (sphere,), "links")[0] for q in sol.q]
    assert min(links) < -0.1
    safe = hs.solve(request)
    assert safe.succeeded and safe.cost > nominal.cost
    assert _dense_link_clearance(hs, safe).min() > -1e-3


def test_clearance_margin_is_kept():
    planner = InterceptPlanner(PlannerConfig(max_obstacles=1, clearance_m=0.05))
    sol = planner.solve(paper_request(0.5))
    assert sol.succeeded
    assert sol.min_clearance_m > 0.05 - 1e-3


def test_several_obstacles_and_unused_slots():
    planner = InterceptPlanner(PlannerConfig(max_obstacles=3))
    spheres = (Sphere((0.761, -1.058, -1.486), 0.5), Sphere((-1.0, -1.0, -1.0), 0.3))
    sol = planner.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), spheres))
    assert sol.succeeded
    assert len(sol.clearances_m) == 2 and min(sol.clearances_m) > -1e-3


def test_torque_limit_is_enforced(hs):
    planner = InterceptPlanner(replace(hs.config, torque_limit_nm=20.0, max_obstacles=0))
    sol = planner.solve(paper_request(0.0))
    assert sol.succeeded
    assert np.abs(sol.tau).max() <= 20.0 + 1e-7


def test_velocity_limit_is_enforced_at_nodes_and_midpoints(hs, case0):
    free_max = np.abs(case0.qd).max()
    limit = 0.7 * free_max
    planner = InterceptPlanner(replace(hs.config, velocity_limit_rad_s=limit))
    sol = planner.solve(paper_request(0.0), warm=False)
    assert sol.succeeded and sol.intercept_error_m < 1e-4
    # IPOPT keeps bounds to its bound_relax_factor (1e-8 relative).
    assert np.abs(sol.qd).max() <= limit * (1 + 1e-7)
    # The midpoint states are bounded too (rows 1, 3, 5 of z_k's interior state).
    body = sol.warm_start.w[:100 * planner.nlp.stage_size].reshape(100, planner.nlp.stage_size)
    assert np.abs(body[:, [10, 12, 14]]).max() <= limit * (1 + 1e-7)
    assert sol.cost > case0.cost  # slower joints cost energy


def test_start_faster_than_the_velocity_limit_is_refused(hs):
    from dcnlp_planner.errors import InvalidInputError
    planner = InterceptPlanner(replace(hs.config, velocity_limit_rad_s=1.0, max_obstacles=0,
                                       segments=20))
    with pytest.raises(InvalidInputError, match="exceed velocity_limit_rad_s"):
        planner.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0)),
                                       start_state=(0.0, 2.0, 0.0, 0.0, 0.0, 0.0)))


def test_moving_start_state_and_thrown_ball():
    planner = InterceptPlanner(PlannerConfig(max_obstacles=0))
    req = InterceptRequest(TargetRelease((1.2, 0.2, 0.3), (0.0, -0.3, 1.0)),
                           start_state=(0.1, 0.5, 0.2, 0.0, 0.3, -0.5))
    sol = planner.solve(req)
    assert sol.succeeded
    assert np.allclose(sol.q[0], [0.1, 0.2, 0.3]) and np.allclose(sol.qd[0], [0.5, 0.0, -0.5])
    assert sol.intercept_error_m < 1e-4


def test_failed_warm_start_falls_back_to_cold(hs, case0):
    sol = hs.solve(paper_request(0.6), initial=case0.warm_start)
    assert sol.succeeded
    direct = InterceptPlanner(hs.config).solve(paper_request(0.6), warm=False)
    assert sol.cost == pytest.approx(direct.cost, rel=1e-5)


def test_solver_failure_is_reported_not_returned_as_plan(hs):
    planner = InterceptPlanner(replace(hs.config, max_iter=2))
    sol = planner.solve(paper_request(0.0), warm=False)
    assert sol.status == "max_iterations"
    assert not sol.succeeded
    assert "not usable" in sol.message
    assert planner.last_warm_start is None


def test_table2_structure(hs):
    cases = run_sweep(hs.config, radii=(0.0, 0.3, 0.4, 0.5, 0.8), planner=hs)
    costs = [c.solution.cost for c in cases]
    assert all(c.solution.succeeded for c in cases)
    assert costs[1] == pytest.approx(costs[0], rel=1e-7)  # Rs <= 0.3: obstacle inactive
    assert costs[2] > costs[1] + 0.1                      # Rs = 0.4: first active case
    assert costs[2] < costs[3] < costs[4]                 # J rises with Rs
    # Table 2 (docs/paper.md): at Rs = 0.5 the continuation from Rs = 0.4 finds the late
    # basin (J = 34.31); a continuation capped at the given planner's warm iteration
    # limit fell back to the cold guess's early basin (38.31).
    assert costs[3] == pytest.approx(34.3137, abs=1e-3)
    assert all(0.55 < c.solution.tf_s < 0.6285 for c in cases)


def test_a_plan_repeats_exactly_from_its_recorded_start():
    """``Solution.initial`` + ``warm_started`` is all a replay needs to repeat a solve.

    The warm start a planner holds depends on what it solved before (on a busy node, on
    timing); solved from the recorded start, a fresh planner gets the same plan bit for bit.
    """
    cfg = PlannerConfig(segments=40)
    node = InterceptPlanner(cfg)
    node.solve(paper_request(0.0))
    request = paper_request(0.0)
    request = replace(request, release=TargetRelease((1.02, 0.5, 0.0)))
    warm = node.solve(request)
    assert warm.succeeded and warm.warm_started and warm.initial is not None
    fresh = InterceptPlanner(cfg)
    again = fresh.solve_from_start(request, warm.initial, warm=warm.warm_started)
    assert again.iterations == warm.iterations
    assert np.array_equal(again.q, warm.q) and np.array_equal(again.tau, warm.tau)
    # Without it, the fresh planner starts cold: another path to (nearly) the same optimum.
    cold = fresh.solve(request, warm=False)
    assert cold.iterations != warm.iterations
    with pytest.raises(ConfigurationError, match="another structure"):
        InterceptPlanner(PlannerConfig(segments=30)).solve_from_start(
            request, warm.initial, warm=True)


def test_a_singular_catch_solves_to_the_best_of_eight_starts():
    """A ball falling 1 m (L1) from the base axis is caught where joint 1's two solutions
    merge. A cold guess ending exactly there stalled IPOPT (MUMPS pivoting on near-zero
    rows) and, at n = 40, ended at J = 42.2 where the best of 8 starts is 27.8."""
    from dcnlp_planner.tools.multistart import multistart
    planner = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0))
    singular = InterceptRequest(TargetRelease((1.0, 0.0, -0.4)))
    bounds = validate_request(planner.model, planner.config, singular)
    guess = planner.cold_guess(singular, bounds)
    states, _, _ = planner.nlp.unpack(guess.w)
    # The guess ends 1 mrad off the merged joint-1 solution (0 rad here).
    assert states[-1, 0] == pytest.approx(1e-3, abs=1e-9)
    sol = planner.solve(singular, warm=False, library=False)
    reference, _, _ = multistart(planner, singular, 8, 0, 1)
    assert sol.succeeded and reference.succeeded
    assert sol.cost <= 1.05 * reference.cost
