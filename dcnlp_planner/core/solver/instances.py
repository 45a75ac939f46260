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

"""The solver objects of one NLP, each built once: IPOPT's, fatrop's, and our steps' kernels.

Built at construction where a full solve needs them (IPOPT always; fatrop's or the SQP's
under that ``nlp_solver``), and the updates' on first use (:meth:`build_updates`), so that
a CLI solve never compiles what only the node's updates run.
"""

from __future__ import annotations

import logging

import casadi as ca

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.nlp import InterceptNlp
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver.fatrop import fatrop_options
from dcnlp_planner.core.solver.ipopt import ipopt_options
from dcnlp_planner.core.solver.newton import newton_kernels, NewtonKernels
from dcnlp_planner.core.verification import OpenLoopSimulator

LOG = logging.getLogger(__name__)


def update_cap(cfg: PlannerConfig) -> int:
    """Return an update's fatrop iteration cap: real-time iterations, else convergence."""
    return cfg.update_iterations or cfg.update_max_iter


class SolverInstances:
    """IPOPT's cold, warm and update solvers, fatrop's, the gap-closing form and its kernels.

    ``nlp_solver``: what solves full plans ("ipopt", "fatrop" or "sqp": what the config
    asked for, where this NLP has the gap-closing form it needs). ``derivatives_cached``:
    every library built so far came from the cache.
    """

    def __init__(self, nlp: InterceptNlp, cfg: PlannerConfig) -> None:
        self.nlp = nlp
        self.derivatives_cached = nlp.derivatives_cached
        self.ipopt_cold = ca.nlpsol("dcnlp_cold", "ipopt", nlp.nlp,
                                    {**ipopt_options(cfg, False), **nlp.solver_options})
        self.ipopt_warm = ca.nlpsol("dcnlp_warm", "ipopt", nlp.nlp,
                                    {**ipopt_options(cfg, True), **nlp.solver_options})
        self.ipopt_update = ca.nlpsol(
            "dcnlp_update", "ipopt", nlp.nlp,
            {**ipopt_options(cfg, True, cfg.update_max_iter), **nlp.solver_options})
        self.nlp_solver = "ipopt"
        self.gap = nlp.gap_closing() if cfg.nlp_solver == "fatrop" else None
        #: fatrop solves every full plan (``nlp_solver: fatrop``).
        self.fatrop_all = self.gap is not None
        if self.fatrop_all:
            gap = self.gap
            self.nlp_solver = "fatrop"
            self.derivatives_cached = self.derivatives_cached and gap.cached
            self.fatrop_cold = ca.nlpsol("dcnlp_fatrop_cold", "fatrop", gap.nlp,
                                         {**gap.options, **fatrop_options(cfg, False)})
            self.fatrop_warm = ca.nlpsol("dcnlp_fatrop_warm", "fatrop", gap.nlp,
                                         {**gap.options, **fatrop_options(cfg, True)})
        #: The open-loop check of updates (the fixed-step RK4), once updates are built.
        self.update_check: OpenLoopSimulator | None = None
        self._capped: dict = {}
        self._updates_built = False
        self.fatrop_update = None
        #: The Newton kernels of updates (None: updates are not solved by Newton steps).
        self.newton: NewtonKernels | None = None
        self.kernels: NewtonKernels | None = None
        #: Our SQP solves full plans (``nlp_solver: sqp``).
        self.sqp = False
        if cfg.nlp_solver == "sqp":
            # Built now, not on the first solve: its library compiles in 9-27 s on an empty
            # cache, which belongs to start-up, not to a plan's latency.
            self.sqp = self.newton_kernels(cfg) is not None
            if self.sqp:
                self.nlp_solver = "sqp"
                self.derivatives_cached = self.derivatives_cached and self.gap.cached
            else:
                LOG.warning("nlp_solver sqp needs the gap-closing form (implicit dynamics, "
                            "compiled derivatives); solving with IPOPT")

    def newton_kernels(self, cfg: PlannerConfig) -> NewtonKernels | None:
        """Return the compiled Newton step and its helpers (None: no gap-closing form)."""
        if self.kernels is None:
            if self.gap is None:
                self.gap = self.nlp.gap_closing()
            if self.gap is not None:
                self.kernels = newton_kernels(self.gap, self.nlp, cfg)
        return self.kernels

    def build_updates(self, cfg: PlannerConfig, model: ArmModel,
                      simulator: OpenLoopSimulator | None) -> None:
        """Build the update solver on first use.

        Lazily, because its gap-closing library takes 12-14 s to compile on an empty cache
        and a CLI solve or a sweep never updates; the node's warm-up makes one at start-up.
        ``simulator``: the full plans' open-loop check (None: plans are not checked).
        """
        if self._updates_built:
            return
        self._updates_built = True
        # An update's latency is the arm's delay: CVODES took 22 ms of it at n = 50, this
        # fixed-step check about 1 ms, and they agree to 1e-8 (test_realtime.py).
        if simulator is not None:
            self.update_check = (simulator if simulator.method == "rk4" else
                                 OpenLoopSimulator(model, cfg.segments, method="rk4"))
        if cfg.update_solver == "ipopt":
            return
        if self.gap is None:
            self.gap = self.nlp.gap_closing()
        if self.gap is not None:
            # fatrop stays built under "newton": it takes the updates the step cannot.
            self.fatrop_update = ca.nlpsol(
                "dcnlp_fatrop_update", "fatrop", self.gap.nlp,
                {**self.gap.options, **fatrop_options(cfg, True, update_cap(cfg))})
            if cfg.update_solver == "newton":
                self.newton = self.newton_kernels(cfg)

    def capped_ipopt(self, cfg: PlannerConfig, max_iter: int):
        """Return IPOPT with the cold options and ``max_iter`` at most (built once per cap)."""
        solver = self._capped.get(max_iter)
        if solver is None:
            solver = ca.nlpsol(f"dcnlp_capped_{max_iter}", "ipopt", self.nlp.nlp,
                               {**ipopt_options(cfg, False, max_iter),
                                **self.nlp.solver_options})
            self._capped[max_iter] = solver
        return solver

    def rti_fatrop(self, cfg: PlannerConfig, iterations: int):
        """Return fatrop with the warm options, ``iterations`` at most (built once per count)."""
        solver = self._capped.get(("rti", iterations))
        if solver is None:
            solver = ca.nlpsol(f"dcnlp_rti_{iterations}", "fatrop", self.gap.nlp,
                               {**self.gap.options, **fatrop_options(cfg, True, iterations)})
            self._capped[("rti", iterations)] = solver
        return solver
