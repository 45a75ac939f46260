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

"""Real-time iterations: exact-Hessian SQP steps on the gap-closing form, QPs by HPIPM.

An update of a plan in force starts next to an optimum (the previous plan, shifted), so one
or two full Newton steps of the KKT system bring it within 0.1 % of the new optimum. Each
step is one quadratic program with the problem's stage structure, which HPIPM (shipped in
the casadi wheel) solves by a Riccati recursion, instead of IPOPT's barrier iterations on
one sparse matrix.

What makes it work here, each measured on Case 0 at n = 50 (README, Speed):

- **Small stages.** Only the ``rk4`` multiple-shooting scheme is used: a stage holds
  ``[x_k (6), t_f, tau_k (3)]`` and its obstacle rows. With Hermite-Simpson the midpoint
  and acceleration rows are equalities among the stage's "controls", and HPIPM's interior
  point does not converge on them (50 of 50 iterations).
- **Exact Hessian, clipped per stage.** Gauss-Newton (the cost's Hessian alone) diverges:
  the intercept's curvature is as large as the cost's. The exact Lagrangian Hessian is
  indefinite in single stages (``t_f`` enters the cost bilinearly), and a Riccati
  recursion needs it definite, so each stage's block is projected on eigenvalues
  ``>= hessian_floor``.
- **Bounds at 1e4, not infinity.** HPIPM boxes every variable; with casadi's default of
  1e8 for "unbounded" the first QP took 200 iterations, with 1e4 five.

The multipliers of the gap form differ from the planner's only in the defect rows of
segments with active obstacles and in the copies of ``t_f`` (:meth:`to_gap`);
:attr:`GapClosingNlp.multipliers` maps them back exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import time

import casadi as ca
import numpy as np

from dcnlp_planner.core.gapclosing import GapClosingNlp
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.errors import ConfigurationError

LOG = logging.getLogger(__name__)

#: What HPIPM is told an unbounded variable's bound is (see the module docstring).
_QP_INF = 1e4


@dataclass(frozen=True)
class IterationReport:
    """What the real-time iterations did: steps, QP iterations, time (s), final sizes."""

    iterations: int
    qp_iterations: tuple[int, ...]
    qp_ok: bool
    step_norm: float        # max |step| of the last iteration (rad, rad/s, N m, s)
    violation: float        # max constraint violation at the returned point
    solve_time_s: float


class RealTimeIterations:
    """SQP steps for one built :class:`InterceptNlp` of the ``rk4`` scheme."""

    def __init__(self, nlp: InterceptNlp, gap: GapClosingNlp, hessian_floor: float = 1e-6,
                 qp_max_iter: int = 50) -> None:
        if nlp.n_z != 0 or nlp.config.scheme != "rk4":
            raise ConfigurationError(
                "real-time iterations need the rk4 scheme (stages of 6 states, t_f and 3 "
                f"torques); this NLP is {nlp.config.scheme!r}: set scheme to 'rk4' or use "
                "IPOPT for updates")
        self.nlp, self.gap = nlp, gap
        self.floor = float(hessian_floor)
        n = nlp.config.segments
        self.n = n
        fn = gap.functions
        self._jac_g, self._hess_l = fn["nlp_jac_g"], fn["nlp_hess_l"]
        self._grad_f, self._f, self._g = fn["nlp_grad_f"], fn["nlp_f"], fn["nlp_g"]
        n_w = gap.to_gap.size
        probe_w = np.zeros(n_w)
        probe_p = np.zeros(nlp.n_p)
        _, jac = self._jac_g(probe_w, probe_p)
        _, hess = self._hess_l(probe_w, probe_p, 1.0, np.zeros(gap.lbg.size))
        self._hsp = hess.sparsity() + ca.Sparsity.diag(n_w)
        self._jsp = jac.sparsity()
        opts = {key: gap.options[key] for key in ("N", "nx", "nu", "ng")}
        opts.update({"error_on_fail": False, "inf": _QP_INF,
                     "hpipm": {"iter_max": int(qp_max_iter), "mode": "robust"}})
        self._qp = ca.conic("dcnlp_rti_qp", "hpipm", {"h": self._hsp, "a": self._jsp}, opts)
        # Every Hessian nonzero belongs to one stage block (10 x 10; the last is 7 x 7).
        self._nv = gap.options["nx"][0] + gap.options["nu"][0]
        rows, cols = (np.array(a) for a in self._hsp.get_triplet())
        self._hk = np.minimum(rows // self._nv, n)
        self._hi, self._hj = rows - self._hk * self._nv, cols - self._hk * self._nv
        self._rows = _gap_rows(nlp, gap)

    # -- layouts ---------------------------------------------------------------------------

    def bounds(self, lbw: np.ndarray, ubw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the planner's bounds in the gap layout (t_f bounded on every copy)."""
        gap = self.gap
        lbx, ubx = lbw[gap.to_gap].copy(), ubw[gap.to_gap].copy()
        lbx[gap.tf_columns], ubx[gap.tf_columns] = lbw[-1], ubw[-1]
        return lbx, ubx

    def to_gap(self, start: WarmStart) -> tuple[np.ndarray, np.ndarray]:
        """Map a planner point to the gap layout.

        The multipliers only shape the first step's Hessian (HPIPM starts its own duals),
        so each gap row takes its segment's defect multiplier as it is. That is exact for
        segments without an active obstacle; the copies of t_f are linear and take 0. The
        exact map (stationarity solved backwards) cost 21 ms at n = 50 and changed nothing
        measurable after the first step.
        """
        gap, rows = self.gap, self._rows
        w = np.asarray(start.w, dtype=float)[gap.to_gap]
        lam = np.zeros(gap.lbg.size)
        known = rows >= 0
        lam[known] = np.asarray(start.lam_g, dtype=float)[rows[known]]
        return w, lam

    def to_standard(self, w: np.ndarray, lam: np.ndarray, p: np.ndarray) -> WarmStart:
        """Map a gap-layout point back to the planner's layout."""
        gap = self.gap
        lam_std = np.asarray(gap.multipliers(w, p, lam)).ravel()
        return WarmStart(w[gap.from_gap].copy(), np.zeros(self.nlp.n_w), lam_std)

    # -- iterating -------------------------------------------------------------------------

    def _convexified(self, hess: ca.DM) -> ca.DM:
        values = np.asarray(ca.project(hess, self._hsp).nonzeros())
        blocks = np.zeros((self.n + 1, self._nv, self._nv))
        blocks[self._hk, self._hi, self._hj] = values
        ev, vec = np.linalg.eigh(blocks)
        # The end block is 7 x 7 inside a 10 x 10 array: its padding must stay out.
        ev = np.maximum(ev, self.floor)
        fixed = np.einsum("kij,kj,klj->kil", vec, ev, vec)
        return ca.DM(self._hsp, fixed[self._hk, self._hi, self._hj])

    def iterate(self, w: np.ndarray, lam: np.ndarray, p: np.ndarray, lbx: np.ndarray,
                ubx: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, int, float]:
        """One full SQP step; returns (w, lam, QP converged, QP iterations, max |step|)."""
        gap = self.gap
        g, jac = self._jac_g(w, p)
        _, hess = self._hess_l(w, p, 1.0, lam)
        g = np.asarray(g).ravel()
        out = self._qp(h=self._convexified(hess), g=self._grad_f(w, p), a=jac,
                       lba=gap.lbg - g, uba=gap.ubg - g, lbx=lbx - w, ubx=ubx - w)
        stats = self._qp.stats()
        step = np.asarray(out["x"]).ravel()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(step)))
        if not ok:
            return w, lam, False, int(stats.get("iter_count", 0)), float("nan")
        return (w + step, np.asarray(out["lam_a"]).ravel(), True,
                int(stats.get("iter_count", 0)), float(np.max(np.abs(step))))

    def violation(self, w: np.ndarray, p: np.ndarray, lbx: np.ndarray,
                  ubx: np.ndarray) -> float:
        """Largest constraint or bound violation at ``w`` (gap layout)."""
        gap = self.gap
        g = np.asarray(self._g(w, p)).ravel()
        return float(max(0.0, np.max(gap.lbg - g), np.max(g - gap.ubg), np.max(lbx - w),
                         np.max(w - ubx)))

    def run(self, start: WarmStart, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
            max_iterations: int, step_tol: float, feasibility_tol: float
            ) -> tuple[dict, IterationReport]:
        """Take SQP steps from ``start`` until converged or ``max_iterations`` were taken.

        Converged: the last step is at most ``step_tol`` and the point feasible to
        ``feasibility_tol``. Returns the planner-layout result (``x``, ``f``, ``lam_x``,
        ``lam_g``) and a report.
        """
        began = time.perf_counter()
        lbx, ubx = self.bounds(lbw, ubw)
        w, lam = self.to_gap(start)
        w = np.clip(w, lbx, ubx)
        qp_iters: list[int] = []
        ok, step, violation = True, float("inf"), float("inf")
        for _ in range(max_iterations):
            w, lam, ok, qp_it, step = self.iterate(w, lam, p, lbx, ubx)
            qp_iters.append(qp_it)
            if not ok:
                break
            violation = self.violation(w, p, lbx, ubx)
            LOG.debug("rti step %.3g violation %.3g qp %d", step, violation, qp_it)
            if step <= step_tol and violation <= feasibility_tol:
                break
        point = self.to_standard(w, lam, p)
        result = {"x": point.w, "f": float(self._f(w, p)), "lam_x": point.lam_w,
                  "lam_g": point.lam_g}
        report = IterationReport(len(qp_iters), tuple(qp_iters), ok, step, violation,
                                 time.perf_counter() - began)
        return result, report


def _gap_rows(nlp: InterceptNlp, gap: GapClosingNlp) -> np.ndarray:
    """Planner row of each gap-closing row, -1 for a copy of t_f (orders: module docs)."""
    n = nlp.config.segments
    n_coll = nlp.n_eq - 6
    std = []
    row = 6
    for k in range(n):
        coll = list(range(row, row + n_coll))
        row += n_coll
        defect = list(range(row, row + 6))
        row += 6
        n_obs = len(nlp.obstacle_rows[k]) if nlp.obstacle_rows else 0
        obstacles = list(range(row, row + n_obs))
        row += n_obs
        std += defect + [-1]
        if k == 0:
            std += list(range(6))
        std += coll + obstacles
    std += list(range(row, row + 3))
    std_arr = np.array(std)
    if std_arr.size != gap.lbg.size:
        raise ConfigurationError(f"gap-closing rows ({gap.lbg.size}) do not match the "
                                 f"planner's ({std_arr.size}): the two layouts diverged")
    return std_arr
