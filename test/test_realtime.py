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

"""Updates spliced into a plan in force: our Newton step, fatrop, and the fast check."""

from dataclasses import replace

import numpy as np
import pytest

from dcnlp_planner.core.execution import state_at
from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import (InterceptRequest, PlannerConfig, Sphere, TargetRelease,
                                        validate_request)
from dcnlp_planner.core.rti import END_PENALTY
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.verification import OpenLoopSimulator
from dcnlp_planner.errors import ConfigurationError

OBSTACLE = Sphere((0.761, -1.058, -1.486), 0.5)


@pytest.fixture(scope="module")
def hs50():
    return InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1,
                                          update_solver="fatrop"))


@pytest.fixture(scope="module")
def newton50():
    # The default update solver: our Newton step, fatrop where it does not apply.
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
    # fatrop on the Hermite-Simpson gap-closing form.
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


@pytest.mark.parametrize("radius, moved", [(0.0, (0.01, -0.01, 0.005)),
                                           (0.5, (-0.02, 0.01, 0.0))])
def test_newton_updates_reach_ipopts_answer(newton50, radius, moved):
    # With no inequality active (the 0.5 m sphere is near, but its multipliers are ~1e-8),
    # our Newton steps converge to IPOPT's optimum on the standard form.
    assert newton50.update_solver == "newton"
    req, guess, upd = _update(newton50, radius, moved)
    ref = newton50.solve_from_start(req, guess, warm=True)
    assert upd.status == ref.status == "solved"
    assert upd.nlp_solver == "newton" and ref.nlp_solver == "ipopt"
    assert upd.iterations <= 5  # quadratic convergence from the shifted plan
    assert upd.cost == pytest.approx(ref.cost, rel=1e-8)
    assert upd.tf_s == pytest.approx(ref.tf_s, abs=1e-8)
    assert np.max(np.abs(upd.q - ref.q)) < 1e-7
    assert upd.max_constraint_violation <= 1e-8 and upd.min_clearance_m >= 0.0
    # Its multipliers are the optimum's too: the costates, and the obstacle's (zero).
    assert np.max(np.abs(upd.costates - ref.costates)) < 1e-5 * np.max(np.abs(ref.costates))
    assert np.all(np.abs(upd.obstacle_multipliers) < 1e-6)


def test_three_newton_steps_are_a_converged_update(newton50):
    # The node's default (update_iterations: 3): quadratic convergence makes the third
    # step's point a KKT point to the tolerance, and the status says so ("solved"), while
    # one step is an iterate.
    req, guess, _ = _update(newton50, 0.0, (0.01, -0.01, 0.005))
    ref = newton50.solve_from_start(req, guess, warm=True)
    three = newton50.real_time_iteration(req, guess, 3)
    one = newton50.real_time_iteration(req, guess, 1)
    assert three.status == "solved" and three.nlp_solver == "newton"
    assert three.iterations == 3 and three.max_constraint_violation <= 1e-8
    assert three.cost == pytest.approx(ref.cost, rel=1e-8)
    assert one.status in ("iterated", "max_iterations") and one.iterations == 1


def test_multipliers_on_unbounded_variables_do_not_stop_newton(newton50):
    # fatrop's answers carry 1e-5-1e-3 on some variables that have no bounds (the start
    # state's): no bound is active there, so the update is Newton's still; the same value
    # on a torque's finite bound is an active limit, and fatrop's.
    req, guess, _ = _update(newton50, 0.0, (0.01, -0.01, 0.005))
    lbw, ubw = newton50.nlp.bounds(validate_request(newton50.model, newton50.config, req),
                                   12.0, None)
    free = np.flatnonzero(~(np.isfinite(lbw[:-1]) | np.isfinite(ubw[:-1])))
    assert free.size
    lam_w = guess.lam_w.copy()
    lam_w[free[:6]] = 1e-3
    upd = newton50.solve_from_start(req, replace(guess, lam_w=lam_w), warm=True, update=True)
    assert upd.nlp_solver == "newton" and upd.status == "solved"
    torque = newton50.nlp.torque_columns[0]
    lam_w[torque] = 1e-3
    assert np.isfinite(lbw[torque])  # the bounds of a 12 N m limit
    assert newton50._run_newton(np.clip(guess.w, lbw, ubw),
                                newton50.parameter_vector(req), lbw, ubw,
                                replace(guess, lam_w=lam_w), 3) is None


def test_a_warm_replan_takes_newton_steps_once_the_update_solvers_are_built(newton50):
    # solve()'s "warm" (the last solution, the request within 5 cm): Newton steps to
    # convergence with the full plan's check, IPOPT's answer from the same start.
    newton50.update_solver  # built, as the node's are at start-up
    first = newton50.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))), warm=False)
    moved = InterceptRequest(TargetRelease((1.0, 0.53, 0.0)))
    sol = newton50.solve(moved)
    ref = newton50.solve_from_start(moved, first.warm_start, warm=True)  # IPOPT
    assert sol.start == "warm" and sol.succeeded and sol.nlp_solver == "newton"
    assert ref.succeeded and ref.nlp_solver == "ipopt"
    assert sol.cost == pytest.approx(ref.cost, rel=1e-8)
    assert np.max(np.abs(sol.q - ref.q)) < 1e-7 and sol.intercept_error_m < 1e-3


def test_newton_holds_tf_at_an_active_bound_with_ipopts_multiplier():
    # tf_max below the free optimum (0.58 s): t_f sits on its bound, and the step holds it
    # there with the multiplier IPOPT finds.
    planner = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, tf_max_s=0.55))
    req, guess, upd = _update(planner, 0.0, (0.01, -0.01, 0.005))
    ref = planner.solve_from_start(req, guess, warm=True)
    assert upd.status == ref.status == "solved" and upd.nlp_solver == "newton"
    assert upd.tf_s == 0.55 and ref.tf_s == pytest.approx(0.55, abs=1e-7)
    assert upd.cost == pytest.approx(ref.cost, rel=1e-7)
    assert upd.warm_start.lam_w[-1] == pytest.approx(ref.warm_start.lam_w[-1], rel=1e-5)
    assert upd.warm_start.lam_w[-1] > 0  # IPOPT's sign: an upper bound


def test_newton_leaves_active_inequalities_to_fatrop():
    # A torque limit the optimum reaches (its |tau| is 14 N m unlimited): the step, which
    # has no inequalities, is not taken, and fatrop's interior point solves the update.
    planner = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, torque_limit_nm=12.0))
    req, guess, upd = _update(planner, 0.0, (0.01, -0.01, 0.005))
    ref = planner.solve_from_start(req, guess, warm=True)
    assert upd.status == ref.status == "solved" and upd.nlp_solver == "fatrop"
    assert np.max(np.abs(upd.tau)) == pytest.approx(12.0, abs=1e-5)
    assert upd.cost == pytest.approx(ref.cost, rel=1e-4)


def test_a_newton_step_keeps_an_optimum_and_its_multipliers(newton50):
    # The step's fixed point is the KKT point of the gap-closing NLP, multipliers included,
    # and the multiplier maps between the two layouts are inverse to each other.
    sol = newton50.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))), warm=False)
    newton50._build_updates()
    step, to_gap = newton50.solvers.newton.step, newton50.solvers.newton.to_gap
    gap = newton50.solvers.gap
    p = newton50.parameter_vector(sol.request)
    x = sol.warm_start.w[gap.to_gap]
    lam = np.asarray(to_gap(x, p, sol.warm_start.lam_g, 0.0)).ravel()
    back = np.asarray(gap.multipliers(x, p, lam)).ravel()
    assert np.max(np.abs(back - sol.warm_start.lam_g)) < 1e-9 * np.max(np.abs(back))
    # t_f free, no regularisation, the updates' end penalty: the Newton step.
    none = np.zeros(newton50.solvers.newton.obstacle_rows.size)  # no barrier on the spheres
    plain = (0.0, 0.0, 0.0, END_PENALTY, none, none)
    x_next, lam_next, _, pivot, inf_pr, _ = (np.asarray(a).ravel() for a in
                                             step(x, p, lam, *plain))
    assert pivot.item() > 0 and inf_pr.item() < 1e-8
    # IPOPT stopped at its tolerance; one step takes that point to the exact one, and the
    # next stays put.
    scale = np.max(np.abs(x))
    assert np.max(np.abs(x_next - x)) < 1e-7 * scale
    assert np.max(np.abs(lam_next - lam)) < 1e-5 * np.max(np.abs(lam))
    again, lam_again = (np.asarray(a).ravel() for a in step(x_next, p, lam_next, *plain)[:2])
    assert np.max(np.abs(again - x_next)) < 1e-10 * scale  # rounding (KKT cond. ~1e7)
    assert np.max(np.abs(lam_again - lam_next)) < 1e-8 * np.max(np.abs(lam))


def test_newton_converges_quadratically(newton50):
    # Residuals before each step: each at most a constant times the square of the last.
    req, guess, _ = _update(newton50, 0.0, (0.02, -0.01, 0.01))
    step, to_gap = newton50.solvers.newton.step, newton50.solvers.newton.to_gap
    gap = newton50.solvers.gap
    p = newton50.parameter_vector(req)
    x = guess.w[gap.to_gap]
    lam = np.asarray(to_gap(x, p, guess.lam_g, 0.0)).ravel()
    none = np.zeros(newton50.solvers.newton.obstacle_rows.size)
    residuals = []
    for _ in range(5):
        x, lam, _, _, inf_pr, _ = (np.asarray(a).ravel() for a in
                                   step(x, p, lam, 0.0, 0.0, 0.0, END_PENALTY, none, none))
        residuals.append(inf_pr.item())
    # Measured: 0.30 (the shifted plan), 0.17, 4.5e-4, 4.2e-9, then rounding.
    assert residuals[-1] < 1e-11
    for before, after in zip(residuals[1:3], residuals[2:4]):
        assert after <= 0.1 * before ** 2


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


_RTI30 = {}


def _rti30(solver: str) -> InterceptPlanner:
    if solver not in _RTI30:
        _RTI30[solver] = InterceptPlanner(PlannerConfig(
            segments=30, max_obstacles=1, update_iterations=1, update_solver=solver))
    return _RTI30[solver]


@pytest.fixture(scope="module")
def rti30():
    return _rti30("newton")


@pytest.mark.parametrize("solver", ["newton", "fatrop"])
@pytest.mark.parametrize("radius", [0.0, 0.5])
def test_one_real_time_iteration_is_a_plan_judged_by_what_its_torques_do(solver, radius):
    rti30 = _rti30(solver)
    req, guess, upd = _update(rti30, radius, (0.01, -0.01, 0.005))
    # Cut off after one iteration (one Newton step, or one fatrop iteration): not
    # converged, so never "solved", but usable.
    assert upd.status == "iterated" and upd.usable and not upd.succeeded
    assert upd.nlp_solver == solver and upd.max_constraint_violation > 1e-6
    # Its torques, integrated by CVODES (not the fixed-step check that accepted it), catch
    # the ball and clear the sphere.
    sim = rti30.simulator.simulate(req.start_state, upd.tau, upd.tf_s, 9.81)
    ball = req.release.position_at(upd.tf_s)
    assert np.linalg.norm(rti30.model.end_effector(sim.final_state[0::2]) - ball) < 2e-3
    if radius:
        gap = np.linalg.norm(rti30.model.points(sim.final_state[0::2]) - OBSTACLE.center_m,
                             axis=1)
        assert np.all(gap > radius)
    # Near the converged answer from the same start (IPOPT).
    ref = rti30.solve_from_start(req, guess, warm=True)
    assert ref.succeeded and upd.cost == pytest.approx(ref.cost, rel=5e-3)
    # The next estimate's iteration carries on from this iterate (shifted), and is usable.
    dt = 0.01
    ball = TargetRelease(req.release.position_m, req.release.velocity_m_s).advanced(dt)
    nxt = InterceptRequest(ball, req.obstacles, tuple(state_at(upd, dt)))
    again = rti30.solve_from_start(nxt, shifted_guess(rti30.nlp, upd, dt), warm=True,
                                   update=True, fallback=False)
    assert again.usable
    ref = rti30.solve_from_start(nxt, shifted_guess(rti30.nlp, upd, dt), warm=True)
    assert again.cost == pytest.approx(ref.cost, rel=5e-3)


def test_a_real_time_iterate_that_would_miss_is_not_usable(rti30):
    first = rti30.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))), warm=False)
    dt = 0.03
    ball = TargetRelease((1.0, 0.5, 0.0)).advanced(dt)
    ball = TargetRelease(tuple(np.add(ball.position_m, (0.1, 0.0, 0.0))), ball.velocity_m_s)
    req = InterceptRequest(ball, (), tuple(state_at(first, dt)))
    guess = shifted_guess(rti30.nlp, first, dt)
    # A 10 cm jump: one iteration is not enough, and the open-loop check says so.
    cut = rti30.solve_from_start(req, guess, warm=True, update=True, fallback=False)
    assert cut.status == "max_iterations" and not cut.usable
    assert "fails the open-loop check" in cut.message
    # With the fallback, IPOPT solves the same update.
    full = rti30.solve_from_start(req, guess, warm=True, update=True)
    assert full.succeeded and full.nlp_solver == "ipopt"


def test_update_iterations_must_fit_under_the_update_cap():
    for bad in (-1, 13, 1.5, True):
        with pytest.raises(ConfigurationError, match="update_iterations"):
            PlannerConfig(update_iterations=bad)
    assert PlannerConfig(update_iterations=12).update_iterations == 12


@pytest.fixture(scope="module")
def free30(rti30):
    return InterceptPlanner(rti30.config.without_slots())


def test_multipliers_pass_between_an_nlp_and_its_twin_without_slots(rti30, free30):
    one, none = rti30.nlp, free30.nlp
    rng = np.random.default_rng(0)
    lam = rng.normal(size=one.n_g)
    down = none.adopt_multipliers(lam)
    assert down.shape == (none.n_g,)
    up = one.adopt_multipliers(down)
    obstacle = np.concatenate(one.obstacle_rows)
    rest = np.setdiff1d(np.arange(one.n_g), obstacle)
    # Every row but the slot's keeps its multiplier; the slot comes back as zero.
    assert np.array_equal(up[rest], lam[rest]) and not np.any(up[obstacle])
    assert np.array_equal(one.adopt_multipliers(lam), lam)
    # Not a twin's (another segment count): refused, not misread.
    assert none.adopt_multipliers(np.zeros(one.n_g + 5)) is None


def test_the_twin_without_slots_gives_the_same_update_from_the_main_nlps_plan(rti30, free30):
    first = rti30.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))), warm=False)
    dt = 0.03
    ball = TargetRelease((1.0, 0.5, 0.0)).advanced(dt)
    ball = TargetRelease(tuple(np.add(ball.position_m, (0.01, -0.01, 0.005))),
                         ball.velocity_m_s)
    req = InterceptRequest(ball, (), tuple(state_at(first, dt)))
    main = rti30.solve_from_start(req, shifted_guess(rti30.nlp, first, dt), warm=True,
                                  update=True, fallback=False)
    guess = shifted_guess(free30.nlp, first, dt)
    assert np.any(guess.lam_g)  # the dual warm start survives the change of layout
    twin = free30.solve_from_start(req, guess, warm=True, update=True, fallback=False)
    assert twin.usable and twin.nlp_solver == main.nlp_solver == "newton"
    # A parked slot constrains nothing, so both NLPs have the same optimum (IPOPT, to
    # convergence), and the same Newton step, which leaves inactive slots out.
    converged = [p.solve_from_start(req, shifted_guess(p.nlp, first, dt), warm=True)
                 for p in (rti30, free30)]
    assert all(c.succeeded for c in converged)
    assert converged[1].cost == pytest.approx(converged[0].cost, rel=1e-7)
    assert np.max(np.abs(converged[1].q - converged[0].q)) < 1e-6
    assert twin.cost == pytest.approx(main.cost, rel=1e-9)
    assert np.max(np.abs(twin.q - main.q)) < 1e-9


def test_full_plans_checked_by_the_fixed_step_rk4_report_what_cvodes_does():
    # The node's default (solver.plan_check: rk4): the same plan, the same status, and
    # figures within the RK4's 1e-6 of CVODES's.
    req = InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), (Sphere(OBSTACLE.center_m, 0.5),))
    ref = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1)).solve(req, warm=False)
    fast = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1, plan_check="rk4"))
    sol = fast.solve(req, warm=False)
    assert fast.simulator.method == "rk4" and sol.status == ref.status == "solved"
    assert np.array_equal(sol.tau, ref.tau)
    assert abs(sol.intercept_error_m - ref.intercept_error_m) < 1e-6
    assert abs(sol.min_clearance_m - ref.min_clearance_m) < 1e-6
    fast._build_updates()
    assert fast.solvers.update_check is fast.simulator  # one compiled check for both
    with pytest.raises(ConfigurationError, match="plan_check"):
        PlannerConfig(plan_check="euler")


@pytest.mark.parametrize("factor", [1e2, 1e4, 1e5])
def test_a_newton_update_with_large_catch_multipliers_raises_the_end_penalty(factor):
    """The catch's multipliers 100-100,000 times larger make the end stage indefinite.

    As on the edge of the reach, where the catch's multipliers are large: there the step's
    pivot was negative (-1e5 to -2e6, in-process along an unmapped lob of ``dcnlp track``)
    and every update went to fatrop (15-20 ms). The end penalty, which does not change the
    step, is raised until the pivots are positive: the same Newton update, the same J.
    """
    planner = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=0))
    request = paper_request(0.0)
    plan = planner.solve(request, warm=False)
    dt = 0.02
    spliced = replace(request, release=request.release.advanced(dt),
                      start_state=tuple(state_at(plan, dt)))
    guess = shifted_guess(planner.nlp, plan, dt)
    expected = planner.solve_from_start(spliced, guess, warm=True, update=True,
                                        fallback=False)
    assert expected.nlp_solver == "newton" and expected.status == "solved"
    lam_g = guess.lam_g.copy()
    lam_g[-3:] *= factor  # the intercept rows, the last three
    sol = planner.solve_from_start(spliced, replace(guess, lam_g=lam_g), warm=True,
                                   update=True, fallback=False)
    assert sol.nlp_solver == "newton" and sol.status == "solved", sol.message
    assert sol.cost == pytest.approx(expected.cost, rel=1e-10)
    assert np.allclose(sol.q, expected.q, atol=1e-8)


def test_an_update_on_the_edge_of_the_reach_is_a_regularised_newton_iterate(monkeypatch):
    """Catches with t_f on the window's upper bound, the arm stretched out.

    There the step's recursion is a little short of positive definite even with the end
    penalty raised. Unregularised, every such update went to fatrop, and fatrop's capped
    iterations missed the ball (in-process along the unmapped lob of ``dcnlp track``: 25 of
    26 updates, 21-26 ms each). A small primal regularisation makes the step a descent
    step: three of them give a plan that passes its check, with IPOPT's J and t_f.
    """
    from dcnlp_planner.core.solver import newton as solver_module
    from dcnlp_planner.core.model import ArmModel
    from dcnlp_planner.core.problem import validate_request
    from dcnlp_planner.tools.track import throws
    cfg = dict(segments=30, max_obstacles=0)
    planner = InterceptPlanner(PlannerConfig(**cfg, update_iterations=3))
    request = InterceptRequest(throws(4, 0)[3].advanced(0.28))
    plan = planner.solve(request, warm=False, library=False)
    window = validate_request(ArmModel(), planner.config, request)
    assert plan.status == "solved" and plan.tf_s == pytest.approx(window[1], abs=1e-6)
    dt = 0.02
    spliced = replace(request, release=request.release.advanced(dt),
                      start_state=tuple(state_at(plan, dt)))
    guess = shifted_guess(planner.nlp, plan, dt)
    update = planner.solve_from_start(spliced, guess, warm=True, update=True, fallback=False)
    assert update.nlp_solver == "newton" and update.status == "iterated", update.message
    assert update.usable and update.intercept_error_m < 1e-4
    reference = InterceptPlanner(PlannerConfig(**cfg, update_solver="ipopt")).solve_from_start(
        spliced, guess, warm=True, update=True)
    assert reference.status == "solved"
    assert update.cost == pytest.approx(reference.cost, rel=2e-3)
    assert update.tf_s == pytest.approx(reference.tf_s, abs=1e-4)
    # Without the regularisation the same update is not a Newton step.
    monkeypatch.setattr(solver_module, "NEWTON_MAX_REG", 0.0)
    plain = planner.solve_from_start(spliced, guess, warm=True, update=True, fallback=False)
    assert plain.nlp_solver != "newton"


@pytest.mark.parametrize("iterations", [3, 0])
def test_an_update_beside_an_active_sphere_is_newtons_kept_clear_by_its_barrier(iterations):
    """The paper's drop at n = 30 with Table 2's Rs = 0.5 sphere, seen 10 ms later.

    The plan in force presses on the sphere (dJ/dR = 51), so the update's start has an
    active sphere row. Those went to fatrop (or IPOPT); the Newton steps now keep the rows
    by the SQP's barrier: with the node's 3 steps an iterate within 1 % of IPOPT's J that
    clears the sphere by about its margin, converged (``update_iterations`` 0) IPOPT's
    optimum, the sphere's multipliers included (measured 2026-12-19: 0.19 % and 1.4e-8).
    """
    cfg = PlannerConfig(segments=30, max_obstacles=1, clearance_m=0.02,
                        update_iterations=iterations)
    planner = InterceptPlanner(cfg)
    free = planner.solve(paper_request(), warm=False)
    first = planner.solve_from_start(paper_request(0.5), free.warm_start, warm=True)
    assert first.status == "solved" and first.dcost_dradius[0] > 10.0
    ball = paper_request().release.advanced(0.01)
    req = InterceptRequest(ball, paper_request(0.5).obstacles, tuple(state_at(first, 0.01)))
    guess = shifted_guess(planner.nlp, first, 0.01)
    upd = planner.solve_from_start(req, guess, warm=True, update=True)
    ref = planner.solve_from_start(req, guess, warm=True, fatrop=False)  # IPOPT converged
    assert ref.status == "solved" and ref.nlp_solver == "ipopt"
    assert upd.nlp_solver == "newton"
    assert upd.min_clearance_m > 0.01  # the 0.02 m margin, less the discretisation's
    if iterations:
        assert upd.status == "iterated" and upd.iterations == 3
        assert upd.cost == pytest.approx(ref.cost, rel=1e-2)
        assert upd.dcost_dradius[0] == pytest.approx(ref.dcost_dradius[0], rel=0.2)
    else:
        assert upd.status == "solved"
        assert upd.cost == pytest.approx(ref.cost, rel=1e-7)
        assert upd.tf_s == pytest.approx(ref.tf_s, abs=1e-6)
        assert np.max(np.abs(upd.q - ref.q)) < 1e-6
        assert upd.dcost_dradius[0] == pytest.approx(ref.dcost_dradius[0], rel=1e-5)
