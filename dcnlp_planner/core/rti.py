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

"""Our own real-time iteration: one exact-Hessian Newton (SQP) step, compiled to C.

An update spliced into a plan in force starts next to the optimum, where no inequality is
active in the common case (no sphere near the arm, no torque or rate limit reached). There
the step of the equality-constrained QP is the SQP step, and it needs no interior point:

1. **Condense** each stage. The gap-closing stage holds ``v = [x_k (6), t_f, tau_k (3),
   z_k]`` and its path equalities (collocation) determine ``dz`` from ``(dx, dtau)``:
   ``dz = Z [dx; dtau] + c`` with a solve of their ``z``-block. What is left is an optimal
   control QP with 7 states (``t_f`` one of them) and 3 controls a stage.
2. **Riccati.** A backward recursion on the condensed stages (exact Hessian of the
   Lagrangian, indefinite per stage, positive definite where the step is a Newton step).
   The intercept equality ``C dx_N + c = 0`` is taken exactly: its multiplier enters the
   recursion as three extra right-hand sides, solved for after the forward pass. A penalty
   ``rho |C dx_N + c|^2`` convexifies the end stage without moving the solution (it is
   zero on the constraint). The start state is fixed, its ``t_f`` copy free.
3. **Multipliers.** The costates of the recursion are the gap rows' multipliers; the
   collocation rows' follow from stationarity in ``z``, the start rows' from stationarity
   in ``x_0``. They are full-step SQP multipliers, so the next step uses the right Hessian.

The obstacle rows are the caller's: its primal-dual barrier (slacks, multipliers, the
barrier parameter; ``InterceptPlanner._run_sqp``) passes their eliminated Newton terms in
per stage, which keeps the recursion's structure (``_barrier``), and gets ``J_c dx`` back.

Everything is built from the same stage expressions as the gap-closing NLP and compiled
with it, so a step is one C call (``newton_step``). Its ``pivot`` output is the smallest
pivot of the recursion's 3x3 (and ``t_f``) factorisations: not positive means the step is
not a Newton step toward a minimum, and the caller must solve otherwise (fatrop).
``to_gap_multipliers`` maps the planner's multipliers (of the standard layout) to the
gap-closing rows, the inverse of :attr:`GapClosingNlp.multipliers`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dcnlp_planner.core.compiled import stage_parameters

#: Weight of the end penalty (1/m^2 scale of the intercept rows): large enough that the end
#: stage's Hessian is positive definite, small against 1/eps. It does not change the step.
END_PENALTY = 1.0e3


@dataclass(frozen=True)
class StageExpressions:
    """One gap-closing stage, symbolically, as :func:`build_gap_closing_nlp` writes it."""

    #: The gap-closing library's stage functions of (v, ps): "F", "path", "jac" (of
    #: [-F; path]) and "hess" (of the Lagrangian; (v, ps, lam_gap, lam_path, sigma)).
    functions: dict
    v: ca.SX             # [x_k (6), t_f, tau_k (3), z_k]
    ps: ca.SX            # [g, obstacles]
    f_next: ca.SX        # x_{k+1} = F(v)
    path: ca.SX          # collocation equalities (n_path_eq rows), then obstacle rows
    cost: ca.SX          # the stage's share of J
    n_path_eq: int
    nilpotent_a: ca.SX   # A = d defect / d x_{k+1} at x_{k+1} = F (the defect = A (x_{k+1} - F))
    jac_next: ca.SX      # d (the planner's path rows) / d x_{k+1} at x_{k+1} = F
    end: ca.SX           # [x_N (6), t_f]
    p: ca.SX             # the NLP parameters
    intercept: ca.SX     # c(x_N, t_f, p)


@dataclass(frozen=True)
class StageLayout:
    """Where each stage's variables and rows lie in the gap-closing vectors."""

    v_index: np.ndarray      # (n_v, n)
    next_index: np.ndarray   # (7, n): x_{k+1} and its t_f copy
    end_index: np.ndarray    # (7,)
    gap_rows: np.ndarray     # (7, n)
    path_rows: np.ndarray    # (n_path, n)
    start_rows: np.ndarray   # (6,)
    end_rows: np.ndarray     # (m,): the terminal constraint's rows
    n_g: int


def _barrier(j_c: ca.SX, hess: ca.SX, grad: ca.SX, sig: ca.SX, r_c: ca.SX
             ) -> tuple[ca.SX, ca.SX]:
    """Return a stage's Hessian and gradient with its obstacle rows' barrier terms.

    For rows ``c(v) - s = 0``, ``s >= 0`` with multipliers ``z`` (the primal-dual barrier
    of IPOPT), eliminating ``ds`` and ``dz`` from the Newton system leaves
    ``H + J_c^T diag(sig) J_c`` and ``grad - J_c^T r_c`` with ``sig = z / s`` and
    ``r_c = mu / s - sig (c - s)``; the caller keeps ``s``, ``z`` and ``mu``. Zero ``sig``
    and ``r_c`` leave the step as it was (no obstacle row in it).
    """
    return (hess + ca.mtimes([j_c.T, ca.diag(sig), j_c]),
            grad - ca.mtimes(j_c.T, r_c))


def _condense(e: StageExpressions) -> ca.Function:
    """Stage k's condensed QP data from its values and derivatives: A, B, b, Q, S, R, q, r.

    The derivatives come in from the gap-closing library's own stage functions (``jac``,
    ``hess``), so their code is generated once for fatrop and for this step.
    """
    fns = e.functions
    n_v, n_eq = e.v.shape[0], e.n_path_eq
    v, f_next = ca.SX.sym("v", n_v), ca.SX.sym("F", 6)
    path_eq, x_next = ca.SX.sym("path_eq", n_eq), ca.SX.sym("x_next", 7)
    jac = ca.SX.sym("jac", fns["jac"].sparsity_out(0))
    hess_in = hess = ca.SX.sym("hess", fns["hess"].sparsity_out(0))
    grad_in = grad = ca.SX.sym("grad", n_v)
    reg = ca.SX.sym("reg")
    n_ineq = e.path.shape[0] - n_eq
    sig, r_c = ca.SX.sym("sig", n_ineq), ca.SX.sym("r_c", n_ineq)
    d_f = -jac[0:6, :]
    d_path = jac[6:6 + n_eq, :]
    # The obstacle rows' barrier (see _barrier): their Newton terms, after the slacks and
    # their multipliers are eliminated, are a stage Hessian and gradient term.
    hess, grad = _barrier(jac[6 + n_eq:, :], hess, grad, sig, r_c)
    p_z = d_path[:, 10:]
    # dz = Z dy + c: the collocation rows of the linearised stage, solved for z.
    zc = -ca.solve(p_z, ca.horzcat(d_path[:, :10], path_eq))
    t_mat = ca.vertcat(ca.SX.eye(10), zc[:, :10])
    t_vec = ca.vertcat(ca.SX.zeros(10), zc[:, 10])
    # reg adds reg |dv|^2 / 2 to the stage's QP (a cold solve's inertia correction; 0 for an
    # update): on the full stage, so that the condensed step is the regularised QP's.
    h_y = ca.mtimes([t_mat.T, hess, t_mat]) + reg * ca.mtimes(t_mat.T, t_mat)
    g_y = ca.mtimes(t_mat.T, ca.mtimes(hess, t_vec) + reg * t_vec + grad)
    ab = ca.vertcat(ca.mtimes(d_f, t_mat), ca.horzcat(ca.SX.zeros(1, 6), 1, ca.SX.zeros(1, 3)))
    b = ca.vertcat(f_next + ca.mtimes(d_f, t_vec) - x_next[:6], v[6] - x_next[6])
    return ca.Function(
        "rti_condense", [v, f_next, path_eq, x_next, jac, hess_in, grad_in, reg, sig, r_c],
        [ab[:, :7], ab[:, 7:], b, h_y[:7, :7], h_y[7:, :7], h_y[7:, 7:], g_y[:7], g_y[7:],
         t_mat, t_vec, d_f[:, 10:], p_z,
         ca.vertcat(ca.mmax(ca.fabs(f_next - x_next[:6])), ca.mmax(ca.fabs(path_eq)))])


def _backward(m: int) -> ca.Function:
    """One step of the Riccati recursion, stage k+1's value function to stage k's.

    ``m``: the terminal constraint's rows, each a right-hand side of its multiplier.
    """
    p_mat, p_rhs = ca.SX.sym("P", 7, 7), ca.SX.sym("p", 7, 1 + m)
    a, b_mat, b = ca.SX.sym("A", 7, 7), ca.SX.sym("B", 7, 3), ca.SX.sym("b", 7)
    q_mat, s_mat, r_mat = ca.SX.sym("Q", 7, 7), ca.SX.sym("S", 3, 7), ca.SX.sym("R", 3, 3)
    q, r = ca.SX.sym("q", 7), ca.SX.sym("r", 3)
    pa, pb = ca.mtimes(p_mat, a), ca.mtimes(p_mat, b_mat)
    r_bar = r_mat + ca.mtimes(b_mat.T, pb)
    s_bar = s_mat + ca.mtimes(b_mat.T, pa)
    q_bar = q_mat + ca.mtimes(a.T, pa)
    # Column 0: the step's own right-hand side; 1..m: the terminal multiplier's.
    rhs = ca.horzcat(ca.mtimes(p_mat, b) + p_rhs[:, 0], p_rhs[:, 1:])
    r_rhs = ca.mtimes(b_mat.T, rhs) + ca.horzcat(r, ca.SX.zeros(3, m))
    q_rhs = ca.mtimes(a.T, rhs) + ca.horzcat(q, ca.SX.zeros(7, m))
    gains = -ca.solve(r_bar, ca.horzcat(s_bar, r_rhs))
    k_mat, k_rhs = gains[:, :7], gains[:, 7:]
    p_new = q_bar + ca.mtimes(s_bar.T, k_mat)
    p_new = 0.5 * (p_new + p_new.T)
    # LDL^T pivots of R_bar: all positive iff it is positive definite.
    d1 = r_bar[0, 0]
    det2 = r_bar[0, 0] * r_bar[1, 1] - r_bar[0, 1] * r_bar[1, 0]
    pivot = ca.fmin(ca.fmin(d1, det2 / d1), ca.det(r_bar) / det2)
    return ca.Function("rti_backward", [p_mat, p_rhs, a, b_mat, b, q_mat, s_mat, r_mat, q, r],
                       [p_new, q_rhs + ca.mtimes(s_bar.T, k_rhs), k_mat, k_rhs, pivot])


def _forward(m: int) -> ca.Function:
    dx = ca.SX.sym("dx", 7, 1 + m)
    k_mat, k_rhs = ca.SX.sym("K", 3, 7), ca.SX.sym("k", 3, 1 + m)
    a, b_mat, b = ca.SX.sym("A", 7, 7), ca.SX.sym("B", 7, 3), ca.SX.sym("b", 7)
    du = ca.mtimes(k_mat, dx) + k_rhs
    dx_next = ca.mtimes(a, dx) + ca.mtimes(b_mat, du) + ca.horzcat(b, ca.SX.zeros(7, m))
    return ca.Function("rti_forward", [dx, k_mat, k_rhs, a, b_mat, b], [dx_next, du])


def _recover(e: StageExpressions, condense: ca.Function) -> ca.Function:
    """Stage k's full step, its collocation rows' multipliers and its obstacle rows' change.

    From the condensed step; the change ``J_c dv`` is what the caller's slacks need.
    """
    def sym(name: str, output: int) -> ca.SX:
        # The condensing's own sparsity: the solve below is generated for it alone.
        return ca.SX.sym(name, condense.sparsity_out(output))
    fns, n_eq = e.functions, e.n_path_eq
    n_v, n_ineq = e.v.shape[0], e.path.shape[0] - e.n_path_eq
    dy, t_mat, t_vec = ca.SX.sym("dy", 10), sym("T", 8), sym("t", 9)
    hess, grad = ca.SX.sym("H", fns["hess"].sparsity_out(0)), ca.SX.sym("g", n_v)
    jac = ca.SX.sym("jac", fns["jac"].sparsity_out(0))
    sig, r_c = ca.SX.sym("sig", n_ineq), ca.SX.sym("r_c", n_ineq)
    d_fz, p_z, costate = sym("DFz", 10), sym("Pz", 11), ca.SX.sym("lam", 6)
    reg = ca.SX.sym("reg")
    j_c = jac[6 + n_eq:, :]
    hess_b, grad_b = _barrier(j_c, hess, grad, sig, r_c)
    dv = ca.mtimes(t_mat, dy) + t_vec
    stat_z = (ca.mtimes(hess_b, dv)[10:] + reg * dv[10:] + grad_b[10:]
              + ca.mtimes(d_fz.T, costate))
    return ca.Function("rti_recover",
                       [dy, t_mat, t_vec, hess, grad, jac, sig, r_c, d_fz, p_z, costate, reg],
                       [dv, -ca.solve(p_z.T, stat_z), ca.mtimes(j_c, dv)])


def _columns(mx: ca.MX, n: int) -> list[ca.MX]:
    """Split a mapped output (rows x (cols * n)) into its n stage blocks."""
    cols = mx.shape[1] // n
    return [mx[:, j * cols:(j + 1) * cols] for j in range(n)]


def build_newton_step(e: StageExpressions, lay: StageLayout, n: int,
                      w: ca.MX, pm: ca.MX, lam_g: ca.MX) -> list[ca.Function]:
    """Return ``newton_step`` and ``to_gap_multipliers`` over the gap-closing vectors.

    ``newton_step(x, p, lam_g, tf_fixed, tf_value, reg, rho, sig, r_c) -> (x', lam_g',
    lam_tf, pivot, inf_pr, dc)``: one SQP step of the equality-constrained problem (bounds
    left out), with ``t_f`` free or, for ``tf_fixed`` = 1, held at ``tf_value`` (s) with
    ``lam_tf`` its bound's multiplier; ``reg`` >= 0 adds ``reg |dx|^2 / 2`` to the QP (0 is
    the Newton step); ``rho`` the end penalty; ``inf_pr`` the largest equality residual
    before the step. The obstacle rows enter through a caller's barrier (see
    :func:`_barrier`): ``sig`` and ``r_c`` (one column per stage, the rows in stage
    order), their multipliers in ``lam_g`` (returned unchanged), and ``dc = J_c dx`` their
    linearised change. Zero ``sig``, ``r_c`` and multipliers leave them out.
    ``to_gap_multipliers(x, p, lam_std, lam_tf) -> lam_g``: the standard layout's row
    multipliers (and ``t_f``'s bound multiplier) as the gap-closing rows'.
    """
    n_v = e.v.shape[0]
    n_path = e.path.shape[0]
    n_eq = e.n_path_eq
    big_v = ca.reshape(w[lay.v_index.ravel(order="F").tolist()], n_v, n)
    nxt = ca.reshape(w[lay.next_index.ravel(order="F").tolist()], 7, n)
    p_stage = stage_parameters(pm, n)
    lam_gaps = ca.reshape(lam_g[lay.gap_rows[0:6, :].ravel(order="F").tolist()], 6, n)
    lam_eqs = ca.reshape(lam_g[lay.path_rows[:n_eq, :].ravel(order="F").tolist()], n_eq, n)
    # The obstacle rows' multipliers are the caller's (-z of its barrier; zero for a step
    # that leaves them out): they enter the Hessian and come back unchanged.
    obstacle_rows = lay.path_rows[n_eq:, :].ravel(order="F").tolist()
    lam_obs = ca.reshape(lam_g[obstacle_rows], n_path - n_eq, n)
    lam_paths = ca.vertcat(lam_eqs, lam_obs)
    sig = ca.MX.sym("sig", n_path - n_eq, n)
    r_c = ca.MX.sym("r_c", n_path - n_eq, n)
    fns = e.functions
    f_all = fns["F"].map(n)(big_v, p_stage)
    path_all = fns["path"].map(n)(big_v, p_stage)
    jac_all = fns["jac"].map(n)(big_v, p_stage)
    h_all = fns["hess"].map(n)(big_v, p_stage, lam_gaps, lam_paths, 1.0)
    g_all = ca.Function("rti_grad", [e.v], [ca.gradient(e.cost, e.v)]).map(n)(big_v)
    condense = _condense(e)
    reg = ca.MX.sym("reg")
    cond = condense.map(n)(big_v, f_all, path_all[:n_eq, :], nxt, jac_all, h_all, g_all, reg,
                           sig, r_c)
    a_all, b_all, bv_all, q_all, s_all, r_all, qv_all, rv_all = cond[:8]
    t_all, tv_all, dfz_all, pz_all, resid = cond[8:]

    w_end = w[lay.end_index.tolist()]
    lam_c = lam_g[lay.end_rows.tolist()]
    m = e.intercept.shape[0]
    lc = ca.SX.sym("lam_c", m)
    end_fn = ca.Function("rti_end", [e.end, e.p, lc],
                         [e.intercept, ca.jacobian(e.intercept, e.end),
                          ca.hessian(ca.dot(lc, e.intercept), e.end)[0]])
    c_val, c_jac, c_hess = end_fn(w_end, pm, lam_c)
    rho = ca.MX.sym("rho")
    p_end = c_hess + rho * ca.mtimes(c_jac.T, c_jac) + reg * ca.MX.eye(7)
    p_rhs_end = ca.horzcat(rho * ca.mtimes(c_jac.T, c_val), c_jac.T)

    # Backward over the stages in reverse order: mapaccum folds left to right.
    def reverse(mx: ca.MX) -> ca.MX:
        return ca.horzcat(*_columns(mx, n)[::-1])

    back = _backward(m).mapaccum("rti_backward_all", n, [0, 1], [0, 1])
    p_acc, prhs_acc, k_rev, krhs_rev, pivots = back(
        p_end, p_rhs_end, reverse(a_all), reverse(b_all), reverse(bv_all), reverse(q_all),
        reverse(s_all), reverse(r_all), reverse(qv_all), reverse(rv_all))
    # p_acc holds P_{n-1}, ..., P_0; P_k for k = 0..n in stage order:
    p_list = list(reversed(_columns(p_acc, n))) + [p_end]
    prhs_list = list(reversed(_columns(prhs_acc, n))) + [p_rhs_end]
    k_all, krhs_all = reverse(k_rev), reverse(krhs_rev)

    # The start: x_0 fixed at the request's, its t_f copy chosen by stage 0's value function,
    # or held at a bound (tf_fixed): then the bound's multiplier is what stationarity needs.
    p0, prhs0 = p_list[0], prhs_list[0]
    tf_fixed, tf_value = ca.MX.sym("tf_fixed"), ca.MX.sym("tf_value")
    dx0_state = ca.horzcat(pm[0:6] - w[0:6], ca.MX.zeros(6, m))
    dtf_free = -(ca.mtimes(p0[6, :6], dx0_state) + prhs0[6, :]) / p0[6, 6]
    dtf_held = ca.horzcat(tf_value - w[6], ca.MX.zeros(1, m))
    dx0 = ca.vertcat(dx0_state, ca.if_else(tf_fixed > 0.5, dtf_held, dtf_free))
    fwd = _forward(m).mapaccum("rti_forward_all", n, [0], [0])
    dx_acc, du_all = fwd(dx0, k_all, krhs_all, a_all, b_all, bv_all)
    dx_list = [dx0] + _columns(dx_acc, n)
    dx_end = dx_list[n]
    nu = ca.solve(ca.mtimes(c_jac, dx_end[:, 1:]), -(ca.mtimes(c_jac, dx_end[:, 0]) + c_val))
    mix = ca.vertcat(1, nu)
    dxs = [ca.mtimes(d, mix) for d in dx_list]
    dus = [ca.mtimes(d, mix) for d in _columns(du_all, n)]
    costates = [ca.mtimes(p_list[k + 1], dxs[k + 1]) + ca.mtimes(prhs_list[k + 1], mix)
                for k in range(n)]
    dy_all = ca.horzcat(*[ca.vertcat(dxs[k], dus[k]) for k in range(n)])
    costate_all = ca.horzcat(*costates)
    recover = _recover(e, condense)
    dv_all, lam_eq_new, dc_all = recover.map(n)(dy_all, t_all, tv_all, h_all, g_all, jac_all,
                                                sig, r_c, dfz_all, pz_all, costate_all[:6, :],
                                                reg)

    # Stage 0's stationarity in x_0 gives the start rows' multipliers.
    ab0 = ca.horzcat(_columns(a_all, n)[0], _columns(b_all, n)[0])
    hy0 = ca.vertcat(ca.horzcat(_columns(q_all, n)[0], _columns(s_all, n)[0].T),
                     ca.horzcat(_columns(s_all, n)[0], _columns(r_all, n)[0]))
    gy0 = ca.vertcat(qv_all[:, 0], rv_all[:, 0])
    stat0 = ca.mtimes(hy0, dy_all[:, 0]) + gy0 + ca.mtimes(ab0.T, costates[0])

    n_w = w.shape[0]
    v_flat = lay.v_index.ravel(order="F")
    step = ca.MX.zeros(n_w)
    step[v_flat.tolist()] = ca.vec(dv_all)
    step[lay.end_index.tolist()] = dxs[n]
    w_new = w + step
    lam_new = ca.MX.zeros(lay.n_g)
    lam_new[lay.gap_rows.ravel(order="F").tolist()] = -ca.vec(costate_all)
    lam_new[lay.path_rows[:n_eq, :].ravel(order="F").tolist()] = ca.vec(lam_eq_new)
    lam_new[lay.end_rows.tolist()] = nu
    if obstacle_rows:
        lam_new[obstacle_rows] = lam_g[obstacle_rows]
    lam_new[lay.start_rows.tolist()] = -stat0[:6]
    lam_tf = -(ca.mtimes(p0[6, :], dxs[0]) + ca.mtimes(prhs0[6, :], mix))
    pivot = ca.fmin(ca.mmin(pivots), ca.if_else(tf_fixed > 0.5, 1.0, p0[6, 6]))
    inf_pr = ca.fmax(ca.mmax(resid), ca.mmax(ca.fabs(c_val)))
    inf_pr = ca.fmax(inf_pr, ca.mmax(ca.fabs(w[0:6] - pm[0:6])))
    newton = ca.Function("newton_step", [w, pm, lam_g, tf_fixed, tf_value, reg, rho, sig, r_c],
                         [w_new, lam_new, lam_tf, pivot, inf_pr, dc_all],
                         ["x", "p", "lam_g", "tf_fixed", "tf_value", "reg", "rho", "sig", "r_c"],
                         ["x_next", "lam_g_next", "lam_tf", "pivot", "inf_pr", "dc"])
    return [newton, _to_gap_multipliers(e, lay, n, w, pm)]


def _to_gap_multipliers(e: StageExpressions, lay: StageLayout, n: int, w: ca.MX,
                        pm: ca.MX) -> ca.Function:
    """Map the standard layout's multipliers to the gap-closing rows' (see the module doc)."""
    n_v = e.v.shape[0]
    n_path = e.path.shape[0]
    n_eq = e.n_path_eq
    stage_rows = n_path + 6
    m = e.intercept.shape[0]
    n_std = 6 + n * stage_rows + m
    lam_std, lam_tf = ca.MX.sym("lam_std", n_std), ca.MX.sym("lam_tf")
    mu, lam_eq = ca.SX.sym("mu", 6), ca.SX.sym("lam_eq", n_eq)
    # The defect's multiplier mu = A^-T (nu - J^T lam_path), so nu = A^T mu + J^T lam_path;
    # the obstacle rows' part is left out, as in the step (their multipliers are ~0 there).
    nu = ca.mtimes(e.nilpotent_a.T, mu) + ca.mtimes(e.jac_next[:n_eq, :].T, lam_eq)
    # d l / d t_f at fixed multipliers: nu depends on v, but only its value enters.
    nu_fixed = ca.SX.sym("nu", 6)
    lagrangian = e.cost - ca.dot(nu_fixed, e.f_next) + ca.dot(lam_eq, e.path[:n_eq])
    dl_dtf = ca.substitute(ca.gradient(lagrangian, e.v)[6], nu_fixed, nu)
    stage_fn = ca.Function("rti_to_gap", [e.v, e.ps, mu, lam_eq], [nu, dl_dtf])
    body = ca.reshape(lam_std[6:6 + n * stage_rows], stage_rows, n)
    lam_paths = ca.vertcat(body[:n_eq, :], body[n_eq + 6:, :])
    mus = body[n_eq:n_eq + 6, :]
    big_v = ca.reshape(w[lay.v_index.ravel(order="F").tolist()], n_v, n)
    nus, dl_dtf = stage_fn.map(n)(big_v, stage_parameters(pm, n), mus, lam_paths[:n_eq, :])
    # The t_f copies' rows: mu_j = mu_{j-1} + d l_j / d t_f, mu_{-1} = t_f's bound multiplier.
    tf_rows = lam_tf + ca.mtimes(dl_dtf, ca.DM(np.triu(np.ones((n, n)))))
    lam = ca.MX.zeros(lay.n_g)
    lam[lay.gap_rows[0:6, :].ravel(order="F").tolist()] = ca.vec(nus)
    lam[lay.gap_rows[6, :].tolist()] = tf_rows.T
    lam[lay.path_rows.ravel(order="F").tolist()] = ca.vec(lam_paths)
    lam[lay.start_rows.tolist()] = lam_std[0:6]
    lam[lay.end_rows.tolist()] = lam_std[n_std - m:]
    return ca.Function("to_gap_multipliers", [w, pm, lam_std, lam_tf], [lam],
                       ["x", "p", "lam_std", "lam_tf"], ["lam_g"])
