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

"""Cold solves by our SQP (``nlp_solver: sqp``), checked against IPOPT's answers."""

from dataclasses import replace
import logging

import numpy as np
import pytest

from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, validate_request
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.sim.throws import throws


@pytest.fixture(scope="module")
def sqp50():
    return InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, nlp_solver="sqp"))


@pytest.fixture(scope="module")
def ipopt50():
    return InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1))


def test_the_sqp_reaches_ipopts_answer_on_case_0(sqp50, ipopt50):
    sqp50.reset()
    ipopt50.reset()
    sol = sqp50.solve(paper_request(), warm=False)
    ref = ipopt50.solve(paper_request(), warm=False)
    assert sqp50.nlp_solver == "sqp"
    assert sol.status == ref.status == "solved" and sol.nlp_solver == "sqp"
    assert sol.cost == pytest.approx(ref.cost, rel=1e-7)
    assert sol.tf_s == pytest.approx(ref.tf_s, abs=1e-6)
    assert np.max(np.abs(sol.q - ref.q)) < 1e-5
    assert np.max(np.abs(sol.costates - ref.costates)) < 1e-3 * np.max(np.abs(ref.costates))
    assert sol.max_constraint_violation < 1e-8 and sol.intercept_error_m < 1e-3
    # No sphere in the request: its parked slot has no barrier, and no multiplier.
    assert not np.any(sol.obstacle_multipliers)


def test_the_sqps_plans_are_optima_that_ipopt_keeps(sqp50, ipopt50):
    # Independent of the SQP's own test of convergence: IPOPT started from its primal-dual
    # point stops there at once (its KKT conditions hold), on lobs the SQP solved itself,
    # with t_f free or held at the reach window's end.
    lobs = [t.release for t in throws(12, "lobs", seed=3) if t.catchable]
    solved = 0
    for release in lobs:
        req = InterceptRequest(release)
        sqp50.reset()
        sol = sqp50.solve(req, warm=False)
        if sol.nlp_solver != "sqp":
            continue
        solved += 1
        assert sol.status == "solved"
        ref = ipopt50.solve_from_start(req, sol.warm_start, warm=True, fatrop=False)
        assert ref.status == "solved" and ref.iterations <= 3
        assert ref.cost == pytest.approx(sol.cost, rel=1e-6)
        assert ref.tf_s == pytest.approx(sol.tf_s, abs=1e-6)
    assert solved >= len(lobs) // 2


def test_the_sqp_holds_tf_at_the_window_bound_with_ipopts_multiplier():
    # tf_max below the free optimum (0.61 s): t_f ends on its bound.
    sqp = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, tf_max_s=0.55,
                                         nlp_solver="sqp"))
    ref = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, tf_max_s=0.55)
                           ).solve(paper_request(), warm=False)
    sol = sqp.solve(paper_request(), warm=False)
    assert sol.status == ref.status == "solved" and sol.nlp_solver == "sqp"
    assert sol.tf_s == 0.55 and ref.tf_s == pytest.approx(0.55, abs=1e-7)
    assert sol.cost == pytest.approx(ref.cost, rel=1e-7)
    assert sol.warm_start.lam_w[-1] == pytest.approx(ref.warm_start.lam_w[-1], rel=1e-4)
    assert sol.warm_start.lam_w[-1] > 0  # IPOPT's sign: an upper bound


def test_a_cold_guess_through_a_sphere_is_solved_by_the_sqps_barrier(sqp50, ipopt50):
    # Rs = 0.5 lies across the cold guess's path and the unobstructed optimum. The SQP
    # left spheres out and gave this to IPOPT; its barrier on their rows now ends where
    # IPOPT does, from the same cold guess.
    sqp50.reset()
    ipopt50.reset()
    sol = sqp50.solve(paper_request(0.5), warm=False)
    ref = ipopt50.solve(paper_request(0.5), warm=False)
    assert sol.status == ref.status == "solved" and sol.nlp_solver == "sqp"
    assert sol.cost == pytest.approx(ref.cost, rel=1e-7)
    assert sol.tf_s == pytest.approx(ref.tf_s, abs=1e-6)
    assert sol.min_clearance_m >= -1e-6


def test_a_start_deep_inside_a_sphere_is_grown_out_of_it_to_ipopts_optimum(sqp50, ipopt50):
    """Table 2's largest spheres from the cold guess, and by continuation into Rs = 1.0.

    The cold guess's arm passes 0.1 m or more inside them. There the barrier's slacks fell
    on zero while the rows stayed negative, every step was cut to 1e-6 of its length, and
    these went to IPOPT (n = 100: Rs = 0.7-1.0, 1.5-1.8 s each). Now each such sphere
    grows to its size from what the start clears (SphereGrowth).
    """
    from reference_dynamics import link_clearance

    sqp50.reset()
    ipopt50.reset()
    previous = None
    for radius in (0.8, 0.9, 1.0):
        req = paper_request(radius)
        (centre, r), = ((o.center_m, o.radius_m) for o in req.obstacles)
        guess = sqp50.cold_guess(req, validate_request(sqp50.model, sqp50.config, req))
        assert link_clearance(sqp50.nlp.unpack(guess.w)[0][:, 0::2], centre, r) < -0.1
        runs = [(sqp50.solve(req, warm=False), ipopt50.solve(req, warm=False))]
        if previous is not None:
            inside = link_clearance(previous.q, centre, r)
            assert inside < -0.05  # the last optimum lies well inside the grown sphere
            runs.append((sqp50.solve_from_start(req, previous.warm_start, warm=True),
                         ipopt50.solve_from_start(req, previous.warm_start, warm=True,
                                                  fatrop=False)))
        for sol, ref in runs:
            assert sol.status == "solved" and sol.nlp_solver == "sqp", sol.message
            if ref.succeeded:
                assert sol.cost == pytest.approx(ref.cost, rel=1e-6)
                assert sol.tf_s == pytest.approx(ref.tf_s, abs=1e-5)
            # Independent of the SQP's own test and of IPOPT's start: IPOPT from the
            # SQP's primal-dual point stops there at once, and the arm clears the sphere.
            again = ipopt50.solve_from_start(req, sol.warm_start, warm=True, fatrop=False)
            assert again.status == "solved" and again.iterations <= 3
            assert again.cost == pytest.approx(sol.cost, rel=1e-7)
            assert link_clearance(sol.q, centre, r) >= -1e-6
        previous = runs[0][0]


def test_growing_a_sphere_is_the_sqps_second_try_not_its_first():
    """The node's NLP (n = 30, four slots, 0.02 m): Table 2's Rs = 0.3 and 0.5 from cold.

    The plain barrier solves these. Growing the sphere on the first try lost Rs = 0.5 to
    IPOPT (the node's warm-up took 574 ms instead of 106) and ended Rs = 0.3 in a dearer
    minimum (J = 39.72 against 38.32).
    """
    config = PlannerConfig(segments=30, max_obstacles=4, clearance_m=0.02, plan_check="rk4")
    sqp = InterceptPlanner(replace(config, nlp_solver="sqp"))
    ipopt = InterceptPlanner(config)
    for radius in (0.3, 0.5):
        sol = sqp.solve(paper_request(radius), warm=False, library=False)
        ref = ipopt.solve(paper_request(radius), warm=False, library=False)
        assert sol.status == ref.status == "solved" and sol.nlp_solver == "sqp"
        assert sol.cost <= ref.cost * (1 + 1e-6)


def test_an_active_sphere_is_kept_by_the_sqps_barrier_at_ipopts_optimum(sqp50, ipopt50):
    # Table 2's continuation from Rs = 0 to 0.4 and 0.5: the sphere grows into the last
    # optimum, so the start is inside it and the new optimum presses on it. IPOPT's warm
    # barrier took 20-31 iterations here (88-92 at n = 100).
    ipopt50.reset()
    previous = ipopt50.solve(paper_request(), warm=False)
    for radius in (0.4, 0.5):
        req = paper_request(radius)
        sol = sqp50.solve_from_start(req, previous.warm_start, warm=True)
        ref = ipopt50.solve_from_start(req, previous.warm_start, warm=True, fatrop=False)
        assert sol.status == ref.status == "solved" and sol.nlp_solver == "sqp"
        assert ref.dcost_dradius[0] > 10.0  # active: J rises with the radius
        assert sol.cost == pytest.approx(ref.cost, rel=1e-7)
        assert sol.tf_s == pytest.approx(ref.tf_s, abs=1e-6)
        assert np.max(np.abs(sol.q - ref.q)) < 1e-5
        # Its sphere's multipliers are IPOPT's: dJ/dR from them agrees.
        assert sol.dcost_dradius[0] == pytest.approx(ref.dcost_dradius[0], rel=1e-4)
        # Independent of the SQP's own test of convergence: IPOPT from its primal-dual
        # point (the sphere's multipliers included) stops there at once.
        again = ipopt50.solve_from_start(req, sol.warm_start, warm=True, fatrop=False)
        assert again.status == "solved" and again.iterations <= 3
        assert again.cost == pytest.approx(sol.cost, rel=1e-7)
        previous = ref


def test_a_sphere_away_from_the_sqps_plan_keeps_it(sqp50):
    # Rs = 0.2 does not reach the unobstructed optimum: that plan is the optimum with the
    # sphere too (its rows inactive), and the open-loop check says it stays clear.
    sqp50.reset()
    free = sqp50.solve(paper_request(), warm=False)
    sqp50.reset()
    sol = sqp50.solve(paper_request(0.2), warm=False)
    assert sol.status == "solved" and sol.nlp_solver == "sqp"
    assert sol.cost == pytest.approx(free.cost, rel=1e-9)
    assert sol.min_clearance_m > 0.0


def test_the_sqp_leaves_an_active_torque_limit_to_ipopt():
    # The unlimited optimum needs 14 N m: the SQP's result crosses a 12 N m bound.
    cfg = PlannerConfig(segments=50, max_obstacles=1, torque_limit_nm=12.0)
    sol = InterceptPlanner(replace(cfg, nlp_solver="sqp")).solve(paper_request(), warm=False)
    ref = InterceptPlanner(cfg).solve(paper_request(), warm=False)
    assert sol.status == ref.status == "solved" and sol.nlp_solver == "ipopt"
    assert np.max(np.abs(sol.tau)) == pytest.approx(12.0, abs=1e-5)
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)


def test_a_fixed_final_time_by_the_sqp_is_ipopts(sqp50, ipopt50):
    sol = sqp50.solve_fixed_time(paper_request(), 0.6)
    ref = ipopt50.solve_fixed_time(paper_request(), 0.6)
    assert sol.status == ref.status == "solved" and sol.nlp_solver == "sqp"
    assert sol.tf_s == 0.6
    assert sol.cost == pytest.approx(ref.cost, rel=1e-7)


def test_sqp_without_a_gap_closing_form_solves_with_ipopt(caplog):
    with caplog.at_level(logging.WARNING, logger="dcnlp_planner.core.solver"):
        planner = InterceptPlanner(PlannerConfig(segments=20, scheme="trapezoidal",
                                                 dynamics="explicit", nlp_solver="sqp"))
    assert "nlp_solver sqp needs the gap-closing form" in caplog.text
    assert planner.nlp_solver == "ipopt"
    sol = planner.solve(paper_request(), warm=False)
    assert sol.converged and sol.nlp_solver == "ipopt"  # n = 20 misses by a few cm


def test_the_solver_limits_bind_the_sqp_and_ipopt_reports_them():
    # Two iterations are not enough for either: IPOPT, solving after the SQP, says so.
    sol = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, nlp_solver="sqp",
                                         max_iter=2)).solve(paper_request(), warm=False)
    assert sol.status == "max_iterations" and sol.nlp_solver == "ipopt"
    assert "Maximum_Iterations_Exceeded" in sol.message


def test_capped_candidates_try_the_sqp_first_capped_alike(sqp50, ipopt50):
    # The global strategy's candidates (solve_capped): the SQP within the cap, else IPOPT.
    req = paper_request()
    guess = sqp50.cold_guess(req, validate_request(sqp50.model, sqp50.config, req))
    sol = sqp50.solve_capped(req, guess, 40)
    ref = ipopt50.solve_capped(req, guess, 40)
    assert sol.nlp_solver == "sqp" and ref.nlp_solver == "ipopt"
    assert sol.cost == pytest.approx(ref.cost, rel=1e-7)
    short = sqp50.solve_capped(req, guess, 3)
    assert short.nlp_solver == "ipopt" and short.status == "max_iterations"


def test_a_catch_on_the_edge_of_the_reach_leaves_the_sqp_early_for_ipopt(caplog):
    """An unmapped lob of ``dcnlp track`` seen 0.09 s into its flight, at the node's n = 30.

    It leaves the reach 0.35 s later, and its least-energy catch is there, t_f on its
    bound with the arm stretched out. The SQP regularised every step by 0.01-0.2 there and
    ran to its 40th iteration (30-50 ms) before IPOPT solved it; it now gives up at the
    15th, and IPOPT's answer is the same.
    """
    from dcnlp_planner.tools.track import throws as track_throws
    cfg = PlannerConfig(segments=30, max_obstacles=0)
    sqp, ref = InterceptPlanner(replace(cfg, nlp_solver="sqp")), InterceptPlanner(cfg)
    request = InterceptRequest(track_throws(4, 0)[3].advanced(0.09))
    with caplog.at_level(logging.DEBUG, logger="dcnlp_planner.core.solver"):
        sol = sqp.solve(request, warm=False, library=False)
    assert "a degenerate catch" in caplog.text
    expected = ref.solve(request, warm=False, library=False)
    assert sol.status == expected.status == "solved" and sol.nlp_solver == "ipopt"
    assert sol.cost == pytest.approx(expected.cost, rel=1e-9)
    _, tf_hi = validate_request(sqp.model, sqp.config, request)
    assert sol.tf_s == pytest.approx(tf_hi, abs=1e-6)
