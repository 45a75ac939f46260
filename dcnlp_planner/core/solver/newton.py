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

"""Our Newton steps (:mod:`dcnlp_planner.core.rti`), run as an update's real-time iteration.

From a primal-dual start next to an optimum (a plan in force, shifted; a close re-plan)
with no bound active, each iteration is one compiled Newton step. ``t_f`` is an active set
of one, and spheres that the start presses on are kept by the SQP's barrier
(:mod:`dcnlp_planner.core.barrier`). Where the steps do not apply, :func:`run_newton`
says so (None) and the planner solves with fatrop or IPOPT.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import math
import time

import numpy as np

from dcnlp_planner.core.barrier import ObstacleBarrier
from dcnlp_planner.core.compiled import BufferedFunction
from dcnlp_planner.core.gapclosing import GapClosingNlp
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.rti import END_PENALTY
from dcnlp_planner.core.solver.verdict import FEASIBILITY_TOL, row_violation

LOG = logging.getLogger(__name__)

#: Our Newton step leaves inequalities out (dcnlp_planner.core.rti): it is taken only from a
#: start whose obstacle rows and bounds all have multipliers below this (an interior-point
#: optimum leaves about 1e-8 on an inactive one), and its result must satisfy them all.
NEWTON_INACTIVE_MULTIPLIER = 1.0e-5
#: A Newton step this small (relative to the largest entry of w) from a point whose equality
#: residuals are below the solver tolerance ends the iteration as converged.
NEWTON_STEP_TOL = 1.0e-9
#: A last step at most this (relative) that ends feasible to the solver tolerance is
#: converged too: Newton's KKT residual after a step is of the order of the step squared.
NEWTON_FINAL_STEP = 1.0e-4

#: The largest primal regularisation of an update's Newton step (the SQP's first one times
#: 1000), where its recursion is not positive definite; past it the update goes to fatrop.
NEWTON_MAX_REG = 1.0e-1

#: The first primal regularisation of a step whose recursion is not positive definite
#: (the SQP's and the updates'; IPOPT's inertia correction has the same shape).
FIRST_REG = 1e-4
#: Each iteration starts from a third of the last regularisation, or from none (the Newton
#: step) below this. Measured on Case 0, 23 seeded lobs and an unmapped lob seen at three
#: delays (n = 30, 2026-12-19): with 1e-8 the regularisation lingered for 10-15 iterations
#: after the last that needed it, and 7 of the 27 went on to IPOPT; with 1e-5, 5 of 27,
#: 5 % fewer steps and 22 % fewer IPOPT iterations, at the same J on every one. Halving
#: instead of a third ended one lob in a minimum of J = 14.6 where IPOPT's is 2.25; trying
#: the Newton step first every iteration (IPOPT's rule) lost the lobs whose t_f is held on
#: a bound to IPOPT.
REG_FLOOR = 1e-5
#: The end penalty's largest value (END_PENALTY is the first): a large multiplier of the
#: catch makes the end stage's curvature indefinite across the intercept rows, which the
#: penalty covers without changing the step.
MAX_RHO = 1e7


@dataclass(frozen=True)
class NewtonKernels:
    """The compiled functions of an update by Newton steps, called through their buffers.

    Through ``Function.__call__`` their DM conversions took a third of an update's time.
    """

    step: BufferedFunction         # newton_step (dcnlp_planner.core.rti)
    to_gap: BufferedFunction       # the standard layout's multipliers as the gap rows'
    constraints: BufferedFunction  # the planner's g(w, p)
    to_standard: BufferedFunction  # the gap rows' multipliers as the standard layout's
    gap_constraints: BufferedFunction  # the gap-closing form's g(w_gap, p)
    #: The gap form's obstacle rows (stage by stage, each stage's ordered (path point,
    #: slot, body part)) and each one's obstacle slot.
    obstacle_rows: np.ndarray
    obstacle_slots: np.ndarray


def decayed_reg(last: float) -> float:
    """Return an iteration's first regularisation after ``last`` (the SQP's and updates')."""
    # A third of the last; none (the Newton step) below REG_FLOOR.
    return last / 3.0 if last / 3.0 >= REG_FLOOR else 0.0


def newton_kernels(gap: GapClosingNlp, nlp: InterceptNlp, cfg: PlannerConfig) -> NewtonKernels:
    """Return the compiled Newton step of ``gap`` (the gap-closing form of ``nlp``) and helpers."""
    fns = gap.functions
    rows = np.flatnonzero(np.isinf(gap.ubg))
    return NewtonKernels(
        BufferedFunction(fns["newton_step"]), BufferedFunction(fns["to_gap_multipliers"]),
        BufferedFunction(nlp.constraints), BufferedFunction(gap.multipliers),
        BufferedFunction(fns["nlp_g"]), rows,
        np.tile(nlp.obstacle_row_slots(), cfg.segments))


def run_newton(kernels: NewtonKernels, gap: GapClosingNlp, nlp: InterceptNlp,
               cfg: PlannerConfig, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray,
               ubw: np.ndarray, start: WarmStart, max_iter: int, regularise: bool = True,
               obstacles: int = 0) -> tuple[dict, dict, float] | None:
    """At most ``max_iter`` of our Newton steps from ``start``; None where they do not apply.

    They apply from a primal-dual start with no bound active (see
    :data:`NEWTON_INACTIVE_MULTIPLIER`) but ``t_f``'s, while every step's
    factorisation is positive definite (with ``regularise``, a step whose
    factorisation is not is regularised into a descent step, up to
    :data:`NEWTON_MAX_REG`: for updates whose checked iterates may be sent; where the
    steps must converge, regularised ones would do so only linearly), and when the result
    satisfies every bound and obstacle row: otherwise the caller solves with fatrop.
    ``t_f`` is an active set of one: held at the bound its multiplier says is active,
    released when the multiplier changes sign, and held at a bound that a free step
    would cross. The result is in the planner's layout, as fatrop's.

    A start with an active sphere (of the ``obstacles`` occupied slots) keeps the
    spheres' rows by the SQP's barrier (:mod:`dcnlp_planner.core.barrier`) from its own
    multipliers and a warm barrier parameter, each step cut to the fraction-to-boundary
    length; without one they are left out, and the result is checked against them.
    """
    step, to_gap, constraints = kernels.step, kernels.to_gap, kernels.constraints
    inactive = NEWTON_INACTIVE_MULTIPLIER
    obstacle_rows = nlp.obstacle_row_index
    # Only a finite bound can be active: fatrop leaves 1e-5-1e-3 on some free variables
    # (the start state's), which sent a twentieth of the updates to fatrop.
    bounded = np.isfinite(lbw[:-1]) | np.isfinite(ubw[:-1])
    if (start.lam_g.shape != (nlp.n_g,)
            or np.max(np.abs(start.lam_w[:-1][bounded]), initial=0.0) > inactive):
        LOG.debug("no Newton update: the start has an active bound")
        return None
    sphere = bool(obstacle_rows.size) and float(
        np.max(np.abs(start.lam_g[obstacle_rows]))) > inactive
    began = time.perf_counter()
    tf_lo, tf_hi = float(lbw[-1]), float(ubw[-1])
    lam_tf = float(start.lam_w[-1])
    # IPOPT's sign: negative at an active lower bound, positive at an active upper one.
    held = None if abs(lam_tf) <= inactive else (tf_lo if lam_tf < 0 else tf_hi)
    x = w0[gap.to_gap]
    (lam,) = to_gap(x, p, start.lam_g, lam_tf)
    # A row inactive at the start (a sphere's, the ball's) is left out of the steps, and
    # their result is checked against it.
    barrier = ObstacleBarrier(kernels, p, obstacles if sphere else 0, x, lam, True,
                              cfg.tol, ball=sphere)
    if sphere and not barrier.on:
        LOG.debug("no Newton update: the start has an active sphere in no occupied slot")
        return None
    # Rows the steps leave out have no multiplier, and no curvature of theirs.
    lam[kernels.obstacle_rows] = 0.0
    converged, done, moved, g = False, 0, math.inf, None
    rho, reg_last = END_PENALTY, 0.0
    for done in range(1, max_iter + 1):
        reg = decayed_reg(reg_last)
        sig_all, r_all = barrier.terms(lam)
        for _ in range(2):  # at most one change of t_f's active set per step
            while True:
                x_new, lam_new, out_tf, out_pivot, out_inf, dc = step(
                    x, p, lam, 0.0 if held is None else 1.0,
                    0.0 if held is None else held, reg, rho, sig_all, r_all)
                new_lam_tf, pivot, inf_pr = (float(v[0])
                                             for v in (out_tf, out_pivot, out_inf))
                if pivot > 0.0:
                    break
                if rho < MAX_RHO:
                    # The end penalty convexifies the end stage across the intercept
                    # rows without changing the step (it is zero on them): a catch
                    # with a large multiplier (on the edge of the reach) needed it,
                    # and went to fatrop (15-20 ms an update) without.
                    rho *= 100.0
                    continue
                if not regularise or reg >= NEWTON_MAX_REG:
                    break
                # What is left is a stage curvature a little short of positive (the
                # arm stretched out at the catch): a small primal regularisation makes
                # the step a descent step, as the SQP's does.
                reg = FIRST_REG if reg == 0.0 else 10.0 * reg
            tf_new = float(x_new[6])
            if held is None and not tf_lo <= tf_new <= tf_hi:
                held = tf_lo if tf_new < tf_lo else tf_hi
            elif held is not None and new_lam_tf * (1.0 if held == tf_hi else -1.0) < 0:
                held = None
            else:
                break
        else:
            LOG.debug("no Newton update: t_f's active set does not settle")
            return None  # fatrop's interior point decides it
        if not (pivot > 0.0 and np.all(np.isfinite(x_new))):
            LOG.debug("no Newton update: step %d is not one toward a minimum (pivot %.3g)",
                      done, pivot)
            return None  # fatrop's inertia correction is
        # The slacks stay positive: a step cut short moves the multipliers as far.
        alpha, _ = barrier.direction(dc)
        if alpha < 1.0:
            x_new = x + alpha * (x_new - x)
            lam_new = lam + alpha * (lam_new - lam)
        barrier.accept(barrier.trial(alpha, x_new)[2])
        moved = float(np.max(np.abs(x_new - x)))
        x, lam, g, reg_last = x_new, lam_new, None, reg
        lam_tf = new_lam_tf if held is not None else 0.0
        scale = 1.0 + float(np.max(np.abs(x)))
        if barrier.lower(moved / scale, inf_pr, alpha == 1.0) or not barrier.settled:
            continue
        if moved <= NEWTON_STEP_TOL * scale and inf_pr <= cfg.tol:
            converged = True
            break
        if reg == 0.0 and moved <= NEWTON_FINAL_STEP * scale:
            # Converged already if feasible: a further step would move it by ~moved^2
            # (a Newton step's; a regularised one converges linearly).
            (g,) = constraints(x[gap.from_gap], p)
            if row_violation(nlp, g) <= cfg.tol:
                converged = True
                break
    result = step_result(kernels, gap, nlp, cfg, x, barrier.multipliers(lam), lam_tf, p,
                         lbw, ubw, g, "no Newton update")
    if result is None:
        return None
    stats = {"success": converged, "iter_count": done, "solver": "newton",
             "return_status": ("Solve_Succeeded" if converged
                               else "Maximum_Iterations_Exceeded")}
    return result, stats, time.perf_counter() - began


def step_result(kernels: NewtonKernels, gap: GapClosingNlp, nlp: InterceptNlp,
                cfg: PlannerConfig, x: np.ndarray, lam: np.ndarray, lam_tf: float,
                p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray, g: np.ndarray | None,
                who: str) -> dict | None:
    """Return the Newton steps' point ``x`` (gap layout) as a result in the planner's layout.

    None where it crosses a bound or enters a sphere, which the steps leave out (``who``
    starts the log line saying so). ``g``: its constraint values, where known already.
    """
    w = x[gap.from_gap]
    if np.any(w < lbw - FEASIBILITY_TOL) or np.any(w > ubw + FEASIBILITY_TOL):
        LOG.debug("%s: its result crosses a bound (variable %d)", who,
                  int(np.argmax(np.maximum(lbw - w, w - ubw))))
        return None
    if g is None:
        (g,) = kernels.constraints(w, p)
    rows = nlp.obstacle_row_index
    if rows.size and np.any(g[rows] < -FEASIBILITY_TOL):
        LOG.debug("%s: its result enters a sphere", who)
        return None
    (lam_g,) = kernels.to_standard(x, p, lam)
    tau = w[nlp.torque_columns]
    lam_w = np.zeros_like(w)
    lam_w[-1] = lam_tf
    return {"x": w, "f": 0.5 * w[-1] / cfg.segments * float(tau @ tau),
            "lam_x": lam_w, "lam_g": lam_g, "g_std": g}
