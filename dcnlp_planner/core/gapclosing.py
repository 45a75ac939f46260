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

"""The same NLP in gap-closing form, for the structure-exploiting solver fatrop.

fatrop factors the KKT system stage by stage (a Riccati recursion) instead of as one sparse
matrix, but it needs each segment's dynamics as ``x_{k+1} = F(x_k, u_k)`` and every other
constraint on one stage's variables only. The collocation defects of this package are
affine in ``x_{k+1}`` (with implicit dynamics the end-point slope is ``[qd_{k+1}, a]``), so
``defect = A (x_{k+1} - F)`` with ``A = I - N``, ``N`` nilpotent: ``F`` is exact, not an
approximation, and substituting it into the segment's other constraints leaves the feasible
set, the optimum and the cost unchanged. ``t_f`` becomes a state copied along the horizon.

Stage ``k`` holds ``[x_k (6), t_f, tau_k (3), z_k]``; its constraints are the gap
``[x_{k+1} - F, t_f' - t_f]`` then its path rows (start state at ``k = 0``, the segment's
other residuals, obstacles); the last stage holds ``[x_N, t_f]`` and the intercept.
:class:`GapClosingNlp` maps points and multipliers to and from the planner's own layout, so
warm starts, costates and obstacle multipliers mean the same whichever solver ran.

CasADi's fatrop interface takes no user derivative functions, but it loads ``nlp_jac_g``,
``nlp_hess_l`` and the rest from the oracle's shared library when they are there. So the
oracle and all its derivatives (block-diagonal Hessian, since every stage's functions see
only that stage's variables) are generated and compiled together, cached like
:mod:`dcnlp_planner.core.compiled`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dcnlp_planner.core.compiled import (compile_functions, hessian_triplets, sparse_from_triplets,
                                         stage_parameters)
from dcnlp_planner.core.rti import build_newton_step, StageExpressions, StageLayout
from dcnlp_planner.errors import ConfigurationError


@dataclass(frozen=True)
class GapClosingNlp:
    """The gap-closing NLP for ``nlpsol('fatrop', ...)`` and its maps to the planner layout."""

    nlp: ca.Function          # the compiled oracle (x, p) -> (f, g)
    options: dict
    lbg: np.ndarray
    ubg: np.ndarray
    to_gap: np.ndarray        # w_gap = w_std[to_gap]
    from_gap: np.ndarray      # w_std = w_gap[from_gap]
    tf_columns: np.ndarray    # every copy of t_f in w_gap
    multipliers: ca.Function  # (w_gap, p, lam_g_gap) -> lam_g_std
    cached: bool
    #: Every compiled function by name (``newton_step``, ``to_gap_multipliers``, ...), for
    #: the solver of our own that steps on the same stage functions fatrop loads.
    functions: dict | None = None


def build_gap_closing_nlp(stage: ca.Function, terminal: ca.Function, segments: int,
                          n_params: int, n_eq: int, start_rows: int, name: str
                          ) -> GapClosingNlp:
    """Assemble the gap-closing NLP from the planner's stage and terminal functions.

    ``stage(x_k, u_k, z_k, x_next, h, g, obstacles, ball) -> (eq, ineq)`` is the planner's segment
    (the last 6 rows of ``eq`` the defect); ``terminal(x_N, t_f, p)`` its intercept residual.
    Raises :class:`ConfigurationError` for a transcription whose defect is not affine in
    ``x_{k+1}`` (explicit dynamics with trapezoidal or Hermite-Simpson).
    """
    n = segments
    n_z = stage.size1_in(2)
    n_obs4, n_ball = stage.size1_in(6), stage.size1_in(7)
    x_k, u, z, x_next = (ca.SX.sym(s, k) for s, k in
                         (("x_k", 6), ("u", 3), ("z", n_z), ("x_next", 6)))
    tf, ps = ca.SX.sym("tf"), ca.SX.sym("ps", 1 + n_obs4 + n_ball)
    h = tf / n
    eq, ineq = stage(x_k, u, z, x_next, h, ps[0], ps[1:1 + n_obs4], ps[1 + n_obs4:])
    defect = eq[n_eq - 6:]
    a_mat = ca.jacobian(defect, x_next)
    nil = ca.SX.eye(6) - a_mat
    affine = not ca.depends_on(a_mat, x_next)
    if affine:
        probe = ca.Function("probe", [tf, x_k, u, z, ps], [ca.mtimes(nil, nil)])
        nil2 = probe(0.37, np.linspace(0.1, 0.6, 6), [0.3, -0.2, 0.1], np.linspace(-1, 1, n_z),
                     np.linspace(0.0, 9.81, 1 + n_obs4 + n_ball))
        affine = float(ca.mmax(ca.fabs(nil2))) == 0.0
    if not affine:
        raise ConfigurationError(
            "fatrop needs segment dynamics x_{k+1} = F(x_k, u_k); this transcription's defect "
            "is not affine in x_{k+1}: use dynamics 'implicit' or the euler scheme")
    b_vec = ca.substitute(defect, x_next, ca.SX.zeros(6))
    f_next = -ca.mtimes(ca.SX.eye(6) + nil, b_vec)
    path_old = ca.vertcat(eq[:n_eq - 6], ineq)
    path = ca.substitute(path_old, x_next, f_next)
    n_path = path.shape[0]

    v = ca.vertcat(x_k, tf, u, z)
    n_v = v.shape[0]
    lam_gap = ca.SX.sym("lam_gap", 6)
    lam_path = ca.SX.sym("lam_path", n_path)
    sigma = ca.SX.sym("sigma")
    cost = 0.5 * h * ca.dot(u, u)
    lagrangian = sigma * cost - ca.dot(lam_gap, f_next) + ca.dot(lam_path, path)
    x_n, tf_n, p = ca.SX.sym("x_n", 6), ca.SX.sym("tf_n"), ca.SX.sym("p", n_params)
    c = terminal(x_n, tf_n, p)
    lam_c = ca.SX.sym("lam_c", c.shape[0])
    end = ca.vertcat(x_n, tf_n)
    fns = [
        ca.Function(f"{name}_F", [v, ps], [f_next]),
        ca.Function(f"{name}_path", [v, ps], [path]),
        ca.Function(f"{name}_jac", [v, ps], [ca.jacobian(ca.vertcat(-f_next, path), v)]),
        ca.Function(f"{name}_hess", [v, ps, lam_gap, lam_path, sigma],
                    [ca.hessian(lagrangian, v)[0]]),
        ca.Function(f"{name}_end_g", [end, p], [c]),
        ca.Function(f"{name}_end_jac", [end, p], [ca.jacobian(c, end)]),
        ca.Function(f"{name}_end_hess", [end, p, lam_c], [ca.hessian(ca.dot(lam_c, c), end)[0]]),
    ]
    ext = {f.name(): f for f in fns}
    sp = {f.name(): f.sparsity_out(0) for f in fns}

    # -- layout -------------------------------------------------------------------------------
    s_std = 9 + n_z
    k = np.arange(n)
    to_gap = np.concatenate([np.concatenate([np.arange(j * s_std, j * s_std + 6),
                                             [n * s_std + 6],
                                             np.arange(j * s_std + 6, (j + 1) * s_std)])
                             for j in k] + [np.arange(n * s_std, n * s_std + 7)])
    n_wg = to_gap.size
    from_gap = np.empty(n * s_std + 7, dtype=int)
    for j in range(n):
        base = j * n_v
        from_gap[j * s_std:j * s_std + 6] = np.arange(base, base + 6)
        from_gap[j * s_std + 6:(j + 1) * s_std] = np.arange(base + 7, base + n_v)
    from_gap[n * s_std:n * s_std + 7] = np.arange(n * n_v, n * n_v + 7)
    tf_columns = np.array([j * n_v + 6 for j in range(n)] + [n * n_v + 6])
    v_index = np.vstack([j * n_v + np.arange(n_v) for j in k]).T          # (n_v, n)
    next_index = np.vstack([(j + 1) * n_v + np.arange(7) for j in k]).T   # x_{k+1}, t_f'
    end_index = np.arange(n * n_v, n * n_v + 7)

    row_start = np.zeros(n + 1, dtype=int)
    for j in range(n):
        row_start[j + 1] = row_start[j] + 7 + n_path + (start_rows if j == 0 else 0)
    n_g = int(row_start[n]) + c.shape[0]
    gap_rows = np.vstack([row_start[j] + np.arange(7) for j in k]).T       # (7, n)
    path_rows = np.vstack([row_start[j] + 7 + (start_rows if j == 0 else 0) + np.arange(n_path)
                           for j in k]).T                                  # (n_path, n)
    lbg = np.zeros(n_g)
    ubg = np.zeros(n_g)
    n_path_eq = n_eq - 6
    ubg[path_rows[n_path_eq:, :].ravel()] = np.inf

    # -- functions ------------------------------------------------------------------------------
    w = ca.MX.sym("w", n_wg)
    pm = ca.MX.sym("p", n_params)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", n_g)
    big_v = ca.reshape(w[v_index.ravel(order="F").tolist()], n_v, n)
    nxt = ca.reshape(w[next_index.ravel(order="F").tolist()], 7, n)
    p_stage = stage_parameters(pm, n)
    w_end = w[end_index.tolist()]
    f_all = ext[f"{name}_F"].map(n)(big_v, p_stage)
    path_all = ext[f"{name}_path"].map(n)(big_v, p_stage)
    gap_all = ca.vertcat(nxt[0:6, :] - f_all, nxt[6, :] - big_v[6, :])
    pieces = []
    for j in range(n):  # row order: stage by stage
        pieces.append(gap_all[:, j])
        if j == 0:
            pieces.append(w[0:start_rows] - pm[0:start_rows])
        pieces.append(path_all[:, j])
    pieces.append(ext[f"{name}_end_g"](w_end, pm))
    g_all = ca.vertcat(*pieces)
    u_all = big_v[7:10, :]
    cost_all = 0.5 * ca.sum2(big_v[6, :] / n * ca.sum1(u_all ** 2))

    # Jacobian: compiled blocks (-dF/dv and dpath/dv) plus constant +-1 entries.
    jb = sp[f"{name}_jac"]
    jr, jc = (np.array(a, dtype=int) for a in jb.get_triplet())
    stage_rows = np.where(jr[:, None] < 6, gap_rows[np.minimum(jr, 5), :],
                          path_rows[np.maximum(jr - 6, 0), :])             # (nnz, n)
    rows = [stage_rows.T.ravel()]
    cols = [v_index[jc, :].T.ravel()]
    const_rows, const_cols, const_vals = [], [], []
    for j in range(n):
        const_rows += list(gap_rows[:, j])
        const_cols += list(next_index[:, j])
        const_vals += [1.0] * 7
        const_rows.append(gap_rows[6, j])
        const_cols.append(v_index[6, j])
        const_vals.append(-1.0)
    const_rows += list(row_start[0] + 7 + np.arange(start_rows))
    const_cols += list(np.arange(start_rows))
    const_vals += [1.0] * start_rows
    eb = sp[f"{name}_end_jac"]
    er, ec = (np.array(a, dtype=int) for a in eb.get_triplet())
    rows += [np.array(const_rows), row_start[n] + er]
    cols += [np.array(const_cols), end_index[ec]]
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    jac_blocks = ext[f"{name}_jac"].map(n)(big_v, p_stage)
    values = ca.vertcat(jac_blocks.nz[:], ca.DM(const_vals),
                        ext[f"{name}_end_jac"](w_end, pm).nz[:])
    jac = sparse_from_triplets(n_g, n_wg, rows, cols, values)

    # Hessian: block diagonal (every stage's functions see only that stage's variables).
    h_rows, h_cols = hessian_triplets(sp[f"{name}_hess"], v_index, sp[f"{name}_end_hess"],
                                      end_index)
    lam_gaps = ca.reshape(lam_g[gap_rows[0:6, :].ravel(order="F").tolist()], 6, n)
    lam_paths = ca.reshape(lam_g[path_rows.ravel(order="F").tolist()], n_path, n)
    hess_blocks = ext[f"{name}_hess"].map(n)(big_v, p_stage, lam_gaps, lam_paths, lam_f)
    h_values = ca.vertcat(hess_blocks.nz[:], ext[f"{name}_end_hess"](
        w_end, pm, lam_g[int(row_start[n]):]).nz[:])
    hess = sparse_from_triplets(n_wg, n_wg, h_rows, h_cols, h_values)
    grad_f = ca.gradient(cost_all, w)
    grad_lag = lam_f * grad_f + ca.mtimes(jac.T, lam_g)

    # Multipliers in the planner's layout: path rows keep theirs, and the defect's follows
    # from stationarity, mu = A^-T (nu - J^T lam_path) with J = d path / d x_{k+1}.
    lam_p_s = ca.SX.sym("lam_p", n_path)
    nu_s = ca.SX.sym("nu", 6)
    jac_next = ca.substitute(ca.jacobian(path_old, x_next), x_next, f_next)
    a_at = ca.substitute(a_mat, x_next, f_next)
    mu = ca.solve(a_at.T, nu_s - ca.mtimes(jac_next.T, lam_p_s))
    recover = ca.Function("recover", [v, ps, nu_s, lam_p_s], [mu])
    lam_defects = recover.map(n)(big_v, p_stage, lam_gaps, lam_paths)
    lam_std = []
    for j in range(n):
        lam_std += [lam_paths[:n_path_eq, j], lam_defects[:, j], lam_paths[n_path_eq:, j]]
    lam_std_vec = ca.vertcat(lam_g[int(row_start[0]) + 7:int(row_start[0]) + 7 + start_rows],
                             *lam_std, lam_g[int(row_start[n]):])
    # Compiled with the oracle: it runs after every update, 0.1-0.25 ms in the VM.
    multipliers = ca.Function("to_standard_multipliers", [w, pm, lam_g], [lam_std_vec])

    # The oracle and every derivative fatrop asks for, compiled together: fatrop loads
    # "nlp_<what>" from the oracle's library instead of differentiating it.
    oracle_fns = [
        ca.Function("nlp", [w, pm], [cost_all, g_all], ["x", "p"], ["f", "g"]),
        ca.Function("nlp_f", [w, pm], [cost_all], ["x", "p"], ["f"]),
        ca.Function("nlp_g", [w, pm], [g_all], ["x", "p"], ["g"]),
        ca.Function("nlp_grad_f", [w, pm], [grad_f], ["x", "p"], ["grad_f_x"]),
        ca.Function("nlp_jac_g", [w, pm], [g_all, jac], ["x", "p"], ["g", "jac_g_x"]),
        ca.Function("nlp_hess_l", [w, pm, lam_f, lam_g], [grad_lag, hess],
                    ["x", "p", "lam_f", "lam_g"], ["grad_gamma_x", "hess_gamma_x_x"]),
        # What the base class evaluates after the solve (f, g and lam_x); the gradient in p
        # is never asked for (calc_lam_p is off), so it is left zero.
        ca.Function("nlp_grad", [w, pm, lam_f, lam_g],
                    [cost_all, g_all, grad_lag, ca.MX.zeros(n_params)],
                    ["x", "p", "lam_f", "lam_g"], ["f", "g", "grad_gamma_x", "grad_gamma_p"]),
        multipliers,
    ]
    # Our own real-time iteration (dcnlp_planner.core.rti) on the same stages.
    oracle_fns += build_newton_step(
        StageExpressions({key: ext[f"{name}_{key}"] for key in ("F", "path", "jac", "hess")},
                         v, ps, f_next, path, cost, n_path_eq, a_at, jac_next, end, p, c),
        StageLayout(v_index, next_index, end_index, gap_rows, path_rows,
                    row_start[0] + 7 + np.arange(start_rows),
                    int(row_start[n]) + np.arange(c.shape[0]), n_g),
        n, w, pm, lam_g)
    # -O1: the Newton step's long straight-line stage kernels take gcc -O2 1.5x as long
    # (12.7 against 8.4 s at n = 30), and ran no faster (0.70 against 0.66 ms a step).
    compiled, cached = compile_functions(name, oracle_fns, "-O1")
    nx = [7] * (n + 1)
    nu = [3 + n_z] * n + [0]
    ng = [start_rows + n_path] + [n_path] * (n - 1) + [c.shape[0]]
    options = {
        "calc_lam_p": False, "calc_lam_x": True, "structure_detection": "manual",
        "N": n, "nx": nx, "nu": nu, "ng": ng,
        "equality": [bool(lo == hi) for lo, hi in zip(lbg, ubg)],
    }

    return GapClosingNlp(compiled["nlp"], options, lbg, ubg, to_gap, from_gap, tf_columns,
                         compiled["to_standard_multipliers"], cached, compiled)
