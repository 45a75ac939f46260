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

"""IPOPT, the reference and fallback of every solve: its options and one run."""

from __future__ import annotations

import time

import numpy as np

from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import PlannerConfig


def ipopt_options(config: PlannerConfig, warm: bool, max_iter: int | None = None) -> dict:
    """Return IPOPT's options for a cold solve or a warm-started one (capped at ``max_iter``)."""
    opts = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "ipopt.tol": config.tol,
        "ipopt.max_iter": config.max_iter,
        "ipopt.max_cpu_time": config.max_cpu_time_s,
        "ipopt.linear_solver": "mumps",
        # MUMPS's scaling (IPOPT's defaults: MC64 permuting scaling and its own scaling) is
        # recomputed at every factorisation, and our KKT systems do not need it: the same
        # iterates and J on the Table 2 sweep (5.8 s instead of 9.6 s), 20 % off a cold
        # Case 0 solve measured in one process (dcnlp bench's lever row).
        "ipopt.mumps_permuting_scaling": 0,
        "ipopt.mumps_scaling": 0,
    }
    if warm:
        # Start close to the previous optimum: keep its multipliers and a small barrier.
        opts.update({
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-5,
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_bound_frac": 1e-9,
            "ipopt.warm_start_slack_bound_push": 1e-9,
            "ipopt.warm_start_slack_bound_frac": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            # A warm start that has not converged by then is not going to be quick: fall
            # back to the cold guess instead (InterceptPlanner.solve does).
            "ipopt.max_iter": min(config.max_iter, config.warm_max_iter),
        })
    if max_iter is not None:
        opts["ipopt.max_iter"] = min(opts["ipopt.max_iter"], max_iter)
    for key, value in config.ipopt_options:
        opts[key if key.startswith("ipopt.") else "ipopt." + key] = value
    return opts


def run_ipopt(solver, nlp: InterceptNlp, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray,
              ubw: np.ndarray, start: WarmStart) -> tuple[dict, dict, float]:
    """Solve with ``solver`` (an IPOPT nlpsol of ``nlp``) from ``w0`` and ``start``'s duals."""
    began = time.perf_counter()
    result = solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=nlp.lbg, ubg=nlp.ubg,
                    lam_x0=start.lam_w, lam_g0=start.lam_g)
    elapsed = time.perf_counter() - began
    return result, dict(solver.stats(), solver="ipopt"), elapsed
