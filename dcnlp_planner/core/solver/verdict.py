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

"""The verdict on a solver's result: what a plan's status may promise.

Every backend's result (IPOPT's, fatrop's, our SQP's or Newton steps') ends here. The
status says what the solver reported, and then what the plan does when executed: its
torques are integrated through the arm's dynamics (the open-loop check of
:mod:`dcnlp_planner.core.verification`), and a converged plan that misses the ball is
"inaccurate", never "solved". A real-time iterate, not converged, is "iterated" only when
its torques catch the ball, clear every sphere and follow its own joint path.
"""

from __future__ import annotations

import math

import numpy as np

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import (ball_clearances_along, InterceptRequest,
                                        PlannerConfig, self_clearances_along)
from dcnlp_planner.core.solver.solution import Solution, STATUS_WORDS
from dcnlp_planner.core.verification import min_clearance_along, OpenLoopSimulator

#: Largest constraint violation of a "solved" plan (rad, rad/s, m^2 or m by row).
FEASIBILITY_TOL = 1e-6
#: Largest gap (rad) between an "iterated" plan's joint path and the path its torques make
#: (the open-loop check at the nodes): the JointTrajectory and the torque stream must say
#: the same motion. Converged plans at n = 30 show 1.2e-3 (the discretization), one
#: real-time iteration 3.4e-3 along a noisy tracked drop (measured, 166 updates).
ITERATE_MAX_PATH_ERROR_RAD = 0.01
#: The names of the solvers in a plan's message.
_SOLVER_NAMES = {"fatrop": "fatrop", "newton": "Newton", "sqp": "SQP"}


def row_violation(nlp: InterceptNlp, g: np.ndarray) -> float:
    """Largest violation (>= 0) of the NLP's constraint rows by their values ``g``."""
    return float(max(0.0, np.max(nlp.lbg - g), np.max(g - nlp.ubg)))


def verdict(nlp: InterceptNlp, model: ArmModel, cfg: PlannerConfig, request: InterceptRequest,
            result: dict, stats: dict, elapsed: float, warm_started: bool, p: np.ndarray,
            lbw: np.ndarray, ubw: np.ndarray, tf_bounds, start: WarmStart,
            simulator: OpenLoopSimulator | None, accept_iterate: bool = False) -> Solution:
    """Return the :class:`Solution` of a solver's ``result`` for ``request``, checked.

    ``result``: the solver's ``x``, ``f``, ``lam_x`` and ``lam_g`` in the planner's layout
    (and ``g_std``, its constraint values, where a backend has them); ``stats``: its
    ``return_status``, ``iter_count`` and ``solver``. ``simulator``: the open-loop check
    (None: unchecked). ``accept_iterate``: an unconverged real-time iterate may be
    "iterated" when its torques pass the check.
    """
    w = np.asarray(result["x"]).ravel()
    lam_w = np.asarray(result["lam_x"]).ravel()
    lam_g = np.asarray(result["lam_g"]).ravel()
    states, torques, tf = nlp.unpack(w)
    # The Newton step's result carries them: it checked the spheres on them already.
    g_val = result.get("g_std")
    if g_val is None:
        g_val = np.asarray(nlp.constraints(w, p)).ravel()
    violation = max(row_violation(nlp, g_val), float(np.max(lbw - w)),
                    float(np.max(w - ubw)))
    return_status = stats.get("return_status", "unknown")
    status = STATUS_WORDS.get(return_status, "failed")
    if status == "solved" and violation > FEASIBILITY_TOL:
        status = "failed"
    t = np.linspace(0.0, tf, cfg.segments + 1)
    terminal = cfg.terminal
    ball = request.release.position_at(tf, request.gravity_m_s2)
    ball_velocity = request.release.velocity_at(tf, request.gravity_m_s2)
    if terminal == "rest":
        # A stop has no ball: its miss is how fast a joint still turns at its end (rad/s).
        ball = model.end_effector(states[-1, 0::2])
        planned_miss = float(np.max(np.abs(states[-1, 1::2])))
    else:
        ee = model.end_effector(states[-1, 0::2])
        planned_miss = float(np.linalg.norm(ee - ball))
    relative = executed_relative = math.nan
    if terminal != "rest":
        # An intercept's too: what a gripper at the end effector would have to take.
        relative = _relative_speed(model, states[-1], ball_velocity)
    error, clearances = math.nan, tuple(math.inf for _ in request.obstacles)
    path_error, self_clear, ball_clear = math.nan, math.inf, math.inf
    if simulator is not None and np.all(np.isfinite(w)):
        sim = simulator.simulate(request.start_state, torques, tf, request.gravity_m_s2)
        end_state = sim.final_state
        if terminal == "rest":
            error = float(np.max(np.abs(end_state[1::2])))
        else:
            error = float(np.linalg.norm(model.end_effector(end_state[0::2]) - ball))
        if terminal != "rest":
            executed_relative = _relative_speed(model, end_state, ball_velocity)
        clearances = tuple(float(c) for c in min_clearance_along(
            model, sim.states, request.obstacles, cfg.collision))
        path_error = float(np.abs(sim.states[::simulator.samples, 0::2]
                                  - states[:, 0::2]).max())
        if terminal == "rest" and cfg.self_clearance_m:
            self_clear = float(self_clearances_along(model, sim.states[:, 0::2]).min())
        if cfg.ball_rows:
            times = np.linspace(0.0, tf, sim.states.shape[0])
            ball_clear = float(ball_clearances_along(
                model, sim.states[:, 0::2], times, request.release,
                request.gravity_m_s2).min())
    missed = _missed(cfg, error, executed_relative, self_clear, ball_clear)
    costates = np.array([lam_g[rows] for rows in nlp.defect_rows])
    obstacle_mult = obstacle_multipliers(nlp, cfg, lam_g, len(request.obstacles))
    # Each constraint is d^2 - r^2 >= 0 with r = R + clearance, so dJ/dR = 2 r sum(mu).
    sensitivity = tuple(
        2.0 * (o.radius_m + cfg.clearance_m) * float(obstacle_mult[:, j].sum())
        for j, o in enumerate(request.obstacles))
    iterations = int(stats.get("iter_count", 0))
    solver_name = _SOLVER_NAMES.get(stats.get("solver"), "IPOPT")
    point = WarmStart(w, lam_w, lam_g, p, tuple(tf_bounds))
    what = {"intercept": "intercept", "soft": "soft catch", "rest": "at rest"}[terminal]
    if status == "solved" and simulator is not None and missed:
        # The NLP converged, but the dynamics do not do what its trajectory says: a
        # plan that misses when executed is not "solved", whatever IPOPT reports.
        status = "inaccurate"
        message = (f"{solver_name} converged (J = {float(result['f']):.4g}), but the plan "
                   f"would {missed} when executed (open-loop check): the transcription "
                   "does not resolve this motion; use more segments")
    elif status == "solved":
        message = (f"{what} at t_f = {tf:.4f} s with J = {float(result['f']):.4f} "
                   f"after {iterations} iterations")
    elif status == "max_iterations" and accept_iterate and simulator is not None:
        # A real-time iterate is judged by what its torques do, since it is not
        # converged: the catch, the spheres, and the joint path it publishes.
        clear = all(c >= 0.0 for c in clearances)
        if not missed and clear and path_error <= ITERATE_MAX_PATH_ERROR_RAD:
            status = "iterated"
            met = (f"come to rest within {error:.3g} rad/s" if terminal == "rest" else
                   f"meet the ball within {error * 1e3:.3f} mm")
            message = (f"real-time iterate after {iterations} {solver_name} iterations "
                       f"(not converged: constraint violation {violation:.2g}): {what} "
                       f"at t_f = {tf:.4f} s with J = {float(result['f']):.4f}; its "
                       f"torques {met} open loop")
        else:
            message = (f"real-time iterate after {iterations} {solver_name} iterations "
                       f"fails the open-loop check (miss {error:.3g}, clearance "
                       f"{min(clearances, default=math.inf):.3g} m, joint path "
                       f"{path_error:.3g} rad from the planned one); the plan is not usable")
    else:
        message = f"{solver_name} returned {return_status}; the plan is not usable"
    return Solution(
        status=status, message=message, scheme=cfg.scheme, collision=cfg.collision,
        segments=cfg.segments, tf_s=tf, cost=float(result["f"]), t_s=t,
        q=states[:, 0::2].copy(), qd=states[:, 1::2].copy(), tau=torques,
        intercept_point_m=ball, intercept_error_m=error, planned_miss_m=planned_miss,
        min_clearance_m=min(clearances, default=math.inf), clearances_m=clearances,
        max_constraint_violation=violation, solve_time_s=elapsed,
        iterations=iterations, warm_started=warm_started,
        request=request, warm_start=point, costates=costates,
        obstacle_multipliers=obstacle_mult, dcost_dradius=sensitivity,
        nlp_solver=stats.get("solver", "ipopt"), initial=start, terminal=terminal,
        catch_relative_speed_m_s=relative, executed_relative_speed_m_s=executed_relative)


def _relative_speed(model: ArmModel, state: np.ndarray, ball_velocity: np.ndarray) -> float:
    """Return how fast (m/s) the end effector moves relative to the ball at ``state``."""
    tip = model.tip_velocities(state[0::2], state[1::2])[0]
    return float(np.linalg.norm(tip - ball_velocity))


#: How much closer (m) than ``self_clearance_m`` (``ball_clearance_m``) an executed plan
#: may bring the ball to the links: its bounds (rows) hold at the path states, the check
#: samples between them.
SELF_CLEARANCE_TOL_M = 0.005


def _missed(cfg: PlannerConfig, error: float, relative: float,
            self_clear: float = math.inf, ball_clear: float = math.inf) -> str:
    """Say what an executed plan does wrong ("" when it meets its terminal, or unchecked)."""
    if cfg.terminal == "rest":
        if error > cfg.rest_rate_rad_s:
            return (f"still move a joint at {error:.3g} rad/s at its end (more than "
                    f"{cfg.rest_rate_rad_s:g} rad/s)")
        if cfg.self_clearance_m and self_clear < cfg.self_clearance_m - SELF_CLEARANCE_TOL_M:
            return (f"bring the ball it carries within {self_clear:.3g} m of links 1-2 (less "
                    f"than self_clearance_m = {cfg.self_clearance_m:g} m)")
        return ""
    if error > cfg.max_intercept_error_m:
        return (f"miss the ball by {error:.3g} m (more than max_intercept_error_m = "
                f"{cfg.max_intercept_error_m:g} m)")
    if cfg.terminal == "soft" and relative > cfg.catch_speed_m_s:
        return (f"meet the ball at {relative:.3g} m/s relative speed (more than "
                f"catch_speed_m_s = {cfg.catch_speed_m_s:g} m/s)")
    if cfg.ball_rows and ball_clear < cfg.ball_clearance_m - SELF_CLEARANCE_TOL_M:
        return (f"pass a link {ball_clear:.3g} m from the ball in flight, before the catch "
                f"(less than ball_clearance_m = {cfg.ball_clearance_m:g} m): it would bat "
                "the ball away")
    return ""


def obstacle_multipliers(nlp: InterceptNlp, cfg: PlannerConfig, lam_g: np.ndarray,
                         count: int) -> np.ndarray:
    """Multipliers (>= 0) of the obstacle constraints: rows path points, cols obstacles."""
    if not nlp.obstacle_rows or count == 0:
        return np.zeros((0, count))
    n_obs = cfg.max_obstacles
    # Each stage's block is ordered (path state, obstacle slot, body part); the three
    # body parts are joint 2, joint 3, end effector (points) or links 1-3 (links).
    spheres = nlp.sphere_rows_per_stage
    blocks = [np.asarray(lam_g[rows[:spheres]]).reshape(-1, n_obs, 3)[:, :count].sum(axis=2)
              for rows in nlp.obstacle_rows]
    blocks = np.vstack(blocks)
    # IPOPT's sign: lam_g <= 0 at an active lower bound; report the magnitude.
    return -blocks
