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

"""Our SQP (``nlp_solver: sqp``): compiled Newton steps globalised by a filter line search.

Each iteration is one compiled step (:mod:`dcnlp_planner.core.rti`), regularised into a
descent step where its recursion is not positive definite, and accepted by a filter line
search on J and the equality rows' violation (IPOPT's rules, without its restoration
phase). The spheres' rows are kept by a primal-dual barrier
(:mod:`dcnlp_planner.core.barrier`). Where it gives up, :func:`run_sqp` returns None and the
planner solves with IPOPT from the same start.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from dcnlp_planner.core.barrier import ObstacleBarrier, SphereGrowth
from dcnlp_planner.core.gapclosing import GapClosingNlp
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.rti import END_PENALTY
from dcnlp_planner.core.solver.newton import (decayed_reg, FIRST_REG, MAX_RHO,
                                              NEWTON_FINAL_STEP, NewtonKernels, step_result)
from dcnlp_planner.core.solver.verdict import row_violation

LOG = logging.getLogger(__name__)

#: Iteration cap of the SQP (``nlp_solver: sqp``): from the cold guess it converged in 14-27
#: iterations on Case 0 and random lobs (measured 2026-12-17); one still going after this
#: many is left to IPOPT.
SQP_MAX_ITER = 40
#: Its cap where the request has spheres (their rows kept by a barrier, see run_sqp): on
#: the Table 2 cases it converged in 28-47 iterations from cold guesses and 5-58 on the
#: continuation (measured 2026-12-19), 4-7 ms each at n = 100. With starts inside a sphere
#: grown first (SphereGrowth), Rs = 1.0 converged in 62 (2026-12-20).
SQP_BARRIER_MAX_ITER = 90
#: The SQP's filter line search (Waechter and Biegler's rules, IPOPT's constants): the
#: sufficient decrease of the infeasibility or of J, the Armijo factor, the switching
#: exponents, and the smallest step before it gives up.
_SQP_GAMMA, _SQP_ETA, _SQP_S_PHI, _SQP_S_THETA, _SQP_MIN_STEP = 1e-5, 1e-4, 2.3, 1.1, 1e-6
#: Its largest primal regularisation: past that it gives up.
_SQP_MAX_REG = 1e10
#: It gives up (to IPOPT) from iteration _SQP_STALL_FROM on once the last _SQP_STALL_RUN
#: iterations all held t_f on a bound with a regularisation of _SQP_STALL_REG or more: a
#: catch on the edge of the reach, the arm stretched out, which IPOPT's barrier approaches
#: from inside. Measured (the set above): such lobs regularised by 0.01-0.2 to the 40th
#: iteration without converging, 30-50 ms before IPOPT began; the held lobs the SQP
#: solves needed 1e-3 (median) and no such run after iteration 14.
_SQP_STALL_FROM, _SQP_STALL_RUN, _SQP_STALL_REG = 15, 5, 5e-3
#: A free t_f step that leaves the reach window moves t_f this share of the way to the
#: bound, or onto it when it is within _SQP_TF_SNAP_S, as a fraction-to-boundary rule does.
_SQP_TF_SHARE, _SQP_TF_SNAP_S = 0.9, 1e-3


def run_sqp(kernels: NewtonKernels, gap: GapClosingNlp, nlp: InterceptNlp, cfg: PlannerConfig,
            w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
            start: WarmStart | None = None, max_iter: int = SQP_MAX_ITER,
            obstacles: int = 0, grow: bool = False) -> tuple[dict, dict, float] | None:
    """Solve from ``w0`` by our SQP; None where it does not converge.

    Its multipliers start at zero, or at ``start``'s (a mapped plan's) where given.
    ``obstacles``: how many of the NLP's slots hold the request's spheres. Their rows
    ``c >= 0`` are kept by IPOPT's primal-dual barrier: slacks ``s`` and multipliers
    ``z`` held here, their Newton terms eliminated into each stage's Hessian and
    gradient inside the step (:func:`dcnlp_planner.core.rti._barrier`), the slacks kept
    positive by a fraction-to-boundary rule, the filter on the barrier objective, and
    the barrier parameter decreased by IPOPT's monotone rule. The parked slots' rows
    are left out, so a request without spheres takes the same steps as before.
    ``grow``: a sphere the start is deep inside is grown to its size first
    (:class:`dcnlp_planner.core.barrier.SphereGrowth`); None at once where none is.

    Each iteration is one compiled Newton step (:mod:`dcnlp_planner.core.rti`), made a
    descent step where it is not one by a primal regularisation (IPOPT's inertia
    correction: the step's recursion must be positive definite) and accepted by a
    filter line search on J and the equality rows' l1 violation (IPOPT's rules, without
    its restoration phase). ``t_f`` keeps to its reach window as in
    :func:`.newton.run_newton`, approaching a bound by :data:`_SQP_TF_SHARE` of the way.
    The step leaves the other inequalities out, so a result that crosses a bound is
    refused (None): its caller solves with IPOPT instead, as it does when the line search or the
    regularisation gives up, or :data:`SQP_MAX_ITER` or the config's ``max_iter`` or
    ``max_cpu_time_s`` is reached.
    """
    eq = nlp.lbg == nlp.ubg
    n = cfg.segments
    tf_lo, tf_hi = float(lbw[-1]), float(ubw[-1])
    tau_cols = nlp.torque_columns

    def cost(x: np.ndarray) -> float:
        tau = x[gap.from_gap][tau_cols]
        return 0.5 * float(x[6]) / n * float(tau @ tau)

    def theta(x: np.ndarray) -> tuple[float, np.ndarray]:
        """Return the equality rows' l1 violation at ``x`` and every row's value there."""
        (g,) = kernels.constraints(x[gap.from_gap], p)
        return float(np.abs(g[eq] - nlp.lbg[eq]).sum()), g

    # This thread's CPU time: a node's other threads (its executor, the torque stream) and
    # other nodes of its process would spend the limit otherwise.
    began, cpu = time.perf_counter(), time.thread_time()
    # The solver limits bind it as they bind IPOPT (which then reports them).
    max_iter = min(max_iter, cfg.max_iter)
    x = w0[gap.to_gap]
    if start is not None and start.lam_g.shape == (nlp.n_g,):
        (lam,) = kernels.to_gap(x, p, start.lam_g, float(start.lam_w[-1]))
    else:
        lam = np.zeros(gap.lbg.size)
    # A start inside a sphere solves with it grown to its size first (SphereGrowth): the
    # solve's parameters are then the growth's, the result is judged with the request's.
    growth = None
    if grow:
        growth = (SphereGrowth(kernels, p, obstacles, x, nlp.radius_parameters())
                  if obstacles else None)
        if growth is None or not growth.growing:
            return None  # no sphere to grow: the plain try, which gave up, again
    request_p, p = p, (growth.p if growth is not None else p)
    (theta_x, g_x), cost_x = theta(x), cost(x)
    # Growing, the barrier is IPOPT's cold one: its warm one (mu = 1e-5) with slacks put
    # on a shrunk sphere's rows stalled 60 iterations short of converging.
    barrier = ObstacleBarrier(kernels, p, obstacles, x, lam,
                              start is not None and growth is None, cfg.tol)
    theta_x += float(np.abs(barrier.c - barrier.s).sum())
    phi_x = cost_x + barrier.objective()
    theta_max = 1e4 * max(1.0, theta_x)
    filter_pts: list[tuple[float, float]] = []
    # A closed window (solve_fixed_time) holds t_f from the start, for good.
    held = tf_lo if tf_lo == tf_hi else None
    reg_last, rho, lam_tf = 0.0, END_PENALTY, 0.0
    converged, done, stalled = False, 0, 0
    for done in range(1, max_iter + 1):
        if time.thread_time() - cpu > cfg.max_cpu_time_s:
            LOG.debug("SQP: out of CPU time (%g s) after %d iterations",
                      cfg.max_cpu_time_s, done - 1)
            return None
        reg = decayed_reg(reg_last)
        target, changes = None, 0
        sig_all, r_all = barrier.terms(lam)
        while True:
            fixed = held if held is not None else target
            x_new, lam_new, out_tf, out_pivot, out_inf, dc = kernels.step(
                x, p, lam, 0.0 if fixed is None else 1.0, 0.0 if fixed is None else fixed,
                reg, rho, sig_all, r_all)
            pivot, inf_pr = float(out_pivot[0]), float(out_inf[0])
            if not (pivot > 0.0 and np.all(np.isfinite(x_new))):
                if rho < MAX_RHO:
                    rho *= 100.0
                    continue
                reg = (FIRST_REG if reg_last == 0.0 else max(1e-8, reg_last / 3.0)
                       ) if reg == 0.0 else reg * (100.0 if reg_last == 0.0 else 8.0)
                if reg > _SQP_MAX_REG:
                    LOG.debug("SQP: no descent step after %d iterations", done)
                    return None
                continue
            tf_new, new_lam_tf = float(x_new[6]), float(out_tf[0])
            if changes < 2 and fixed is None and not tf_lo <= tf_new <= tf_hi:
                bound = tf_lo if tf_new < tf_lo else tf_hi
                if abs(x[6] - bound) <= _SQP_TF_SNAP_S:
                    held = bound
                else:
                    target = x[6] + _SQP_TF_SHARE * (bound - x[6])
                changes += 1
            elif (changes < 2 and held is not None and tf_lo < tf_hi
                  and new_lam_tf * (1.0 if held == tf_hi else -1.0) < 0.0):
                held = None  # the multiplier says t_f wants back inside
                changes += 1
            else:
                break
        reg_last = reg
        stalled = stalled + 1 if held is not None and reg >= _SQP_STALL_REG else 0
        if done >= _SQP_STALL_FROM and stalled >= _SQP_STALL_RUN:
            LOG.debug("SQP: t_f held on its bound needs a regularisation of %.2g or more "
                      "for %d iterations (a degenerate catch): left to IPOPT", _SQP_STALL_REG,
                      stalled)
            return None
        d = x_new - x
        tau = x[gap.from_gap][tau_cols]
        d_w = d[gap.from_gap]
        d_cost = (float(x[6]) / n * float(tau @ d_w[tau_cols])
                  + 0.5 / n * float(tau @ tau) * float(d[6]))
        # Fraction to the boundary: the slacks stay positive.
        alpha_max, d_barrier = barrier.direction(dc)
        d_cost += d_barrier
        alpha, accepted, f_type = alpha_max, False, False
        # IPOPT's tiny step: a full Newton step at the last barrier parameter from a point
        # feasible to the tolerance, too small to change J or the residuals beyond
        # round-off, is taken without the line search, which cannot tell its trial from the
        # point (measured: Table 2's Rs = 0.5 at n = 30 reached a 1e-10 step at
        # iteration 39, the search then cut it to 3e-5 of its length and gave up at 43).
        if (barrier.settled and reg == 0.0 and alpha_max == 1.0 and inf_pr <= 1e2 * cfg.tol
                and float(np.max(np.abs(d))) <= NEWTON_FINAL_STEP * (
                    1.0 + float(np.max(np.abs(x))))
                and row_violation(nlp, g_x) <= cfg.tol):
            trial = x + d
            (theta_t, g_t), cost_t = theta(trial), cost(trial)
            slack_gap, barrier_t, taken = barrier.trial(alpha, trial)
            theta_t += slack_gap
            phi_t = cost_t + barrier_t
            accepted = f_type = True
        while not accepted and alpha >= _SQP_MIN_STEP:
            trial = x + alpha * d
            (theta_t, g_t), cost_t = theta(trial), cost(trial)
            slack_gap, barrier_t, taken = barrier.trial(alpha, trial)
            theta_t += slack_gap
            phi_t = cost_t + barrier_t
            if theta_t <= theta_max and not any(
                    theta_t >= ft and phi_t >= fc for ft, fc in filter_pts):
                f_type = (d_cost < 0.0 and alpha * (-d_cost) ** _SQP_S_PHI
                          > theta_x ** _SQP_S_THETA)
                accepted = (phi_t <= phi_x + _SQP_ETA * alpha * d_cost if f_type else
                            theta_t <= (1.0 - _SQP_GAMMA) * theta_x
                            or phi_t <= phi_x - _SQP_GAMMA * theta_x)
            if accepted:
                break
            alpha *= 0.5
        if not accepted:
            LOG.debug("SQP: the line search found no acceptable step at iteration %d", done)
            return None
        if not f_type:
            filter_pts.append(((1.0 - _SQP_GAMMA) * theta_x, phi_x - _SQP_GAMMA * theta_x))
        moved = float(np.max(np.abs(alpha * d)))
        x, lam, theta_x, g_x, cost_x, phi_x = trial, lam_new, theta_t, g_t, cost_t, phi_t
        lam_tf = float(out_tf[0]) if held is not None else 0.0
        scale = 1.0 + float(np.max(np.abs(x)))
        barrier.accept(taken)
        if growth is not None and growth.growing:
            if growth.grow(barrier.c, alpha):
                # A new problem: its rows and slacks, objective and filter.
                barrier.rebase(x, cold=growth.gave_up)
                theta_x, g_x = theta(x)
                theta_x += float(np.abs(barrier.c - barrier.s).sum())
                phi_x = cost_x + barrier.objective()
                filter_pts = []
                theta_max = max(theta_max, 1e4 * max(1.0, theta_x))
            continue
        if barrier.lower(float(np.max(np.abs(d))) / scale,
                         float(np.max(np.abs(g_x[eq] - nlp.lbg[eq]))), alpha == 1.0):
            # A new barrier problem: its own objective, and a new filter.
            phi_x = cost_x + barrier.objective()
            filter_pts = []
            continue
        if not barrier.settled:
            continue
        # A full, unregularised step this small from a point this feasible is Newton's
        # last: its KKT residual is of the order of the step squared.
        if (alpha == alpha_max and reg == 0.0 and inf_pr <= 1e2 * cfg.tol
                and moved <= NEWTON_FINAL_STEP * scale
                and row_violation(nlp, g_x) <= cfg.tol):
            converged = True
            break
    if not converged:
        LOG.debug("SQP: not converged after %d iterations", done)
        return None
    p = request_p
    result = step_result(kernels, gap, nlp, cfg, x, barrier.multipliers(lam), lam_tf, p,
                         lbw, ubw, g_x, "SQP")
    if result is None:
        return None
    stats = {"success": True, "iter_count": done, "solver": "sqp",
             "return_status": "Solve_Succeeded"}
    return result, stats, time.perf_counter() - began
