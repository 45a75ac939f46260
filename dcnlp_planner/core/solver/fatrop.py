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

"""fatrop on the gap-closing form: its options and one run, in the planner's layout."""

from __future__ import annotations

import time

import numpy as np

from dcnlp_planner.core.gapclosing import GapClosingNlp
from dcnlp_planner.core.problem import PlannerConfig


def fatrop_options(config: PlannerConfig, warm: bool, max_iter: int | None = None) -> dict:
    """Return fatrop's options for a cold solve or a warm-started one (capped at ``max_iter``)."""
    # A larger first barrier than fatrop's 0.1: measured on the Table 2 cases and 36 random
    # requests, it needs fewer iterations and, with 4 slots at Rs = 0.8, it no longer ends in
    # a minimum 3x above IPOPT's.
    opts = {"tol": config.tol, "max_iter": config.max_iter, "print_level": 0, "mu_init": 1.0}
    if warm:
        # As for IPOPT: start near the previous optimum with a small barrier.
        opts.update({"mu_init": 1e-6, "bound_push": 1e-9, "bound_frac": 1e-9,
                     "max_iter": min(config.max_iter, config.warm_max_iter)})
    if max_iter is not None:
        opts["max_iter"] = min(opts["max_iter"], max_iter)
    return {"print_time": False, "fatrop": opts}


def run_fatrop(gap: GapClosingNlp, cfg: PlannerConfig, solver, w0: np.ndarray, p: np.ndarray,
               lbw: np.ndarray, ubw: np.ndarray, warm: bool,
               max_iter: int | None) -> tuple[dict, dict, float]:
    """Solve the gap-closing form with ``solver``; the result comes back in the planner's layout.

    ``max_iter``: the cap ``solver`` was built with (None: the config's), which tells an
    iteration limit from another failure.
    """
    lbx, ubx = lbw[gap.to_gap], ubw[gap.to_gap]
    # t_f is bounded on its first copy only: the gap rows tie the others to it.
    lbx[gap.tf_columns[1:]], ubx[gap.tf_columns[1:]] = -np.inf, np.inf
    began, cpu = time.perf_counter(), time.process_time()
    out = solver(x0=w0[gap.to_gap], p=p, lbx=lbx, ubx=ubx, lbg=gap.lbg, ubg=gap.ubg)
    elapsed, cpu = time.perf_counter() - began, time.process_time() - cpu
    raw = solver.stats()
    x_gap = np.asarray(out["x"]).ravel()
    lam_x_gap = np.asarray(out["lam_x"]).ravel()
    lam_x = lam_x_gap[gap.from_gap]
    lam_x[-1] = lam_x_gap[gap.tf_columns].sum()
    result = {"x": x_gap[gap.from_gap], "f": out["f"], "lam_x": lam_x,
              "lam_g": np.asarray(gap.multipliers(x_gap, p, out["lam_g"])).ravel()}
    iterations = int(raw.get("iter_count", 0))
    success = bool(raw.get("success", False))
    if cpu > cfg.max_cpu_time_s:
        # fatrop has no CPU-time limit of its own: a plan that took longer is not used.
        success, status = False, "Maximum_CpuTime_Exceeded"
    elif success:
        status = "Solve_Succeeded"
    elif iterations >= fatrop_options(cfg, warm, max_iter)["fatrop"]["max_iter"]:
        status = "Maximum_Iterations_Exceeded"
    else:
        status = f"fatrop_return_{raw.get('return_status', 'unknown')}"
    stats = {"success": success, "return_status": status, "iter_count": iterations,
             "solver": "fatrop"}
    return result, stats, elapsed
