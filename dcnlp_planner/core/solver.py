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

"""Solving the interception NLP: IPOPT (or fatrop), warm starts, and an honest verdict.

:class:`InterceptPlanner` owns one :class:`~dcnlp_planner.core.nlp.InterceptNlp` (built
once per structure) and its solver instances, and decides per request where a solve starts:
the last optimum when the new request is close to it, else the cold guess of
:mod:`dcnlp_planner.core.guess`. Every plan is checked by an open-loop simulation before its
status is reported (:class:`Solution`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import logging
import math
import time

import casadi as ca
import numpy as np

from dcnlp_planner.core.barrier import ObstacleBarrier, SphereGrowth
from dcnlp_planner.core.compiled import BufferedFunction
from dcnlp_planner.core.guess import cold_guess
from dcnlp_planner.core.library import SolutionLibrary
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, validate_request
from dcnlp_planner.core.rti import END_PENALTY
from dcnlp_planner.core.verification import min_clearance_along, OpenLoopSimulator
from dcnlp_planner.errors import ConfigurationError

LOG = logging.getLogger(__name__)

#: Largest constraint violation of a "solved" plan (rad, rad/s, m^2 or m by row).
_FEASIBILITY_TOL = 1e-6
#: Largest gap (rad) between an "iterated" plan's joint path and the path its torques make
#: (the open-loop check at the nodes): the JointTrajectory and the torque stream must say
#: the same motion. Converged plans at n = 30 show 1.2e-3 (the discretization), one
#: real-time iteration 3.4e-3 along a noisy tracked drop (measured, 166 updates).
ITERATE_MAX_PATH_ERROR_RAD = 0.01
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

#: Iteration cap of the SQP (``nlp_solver: sqp``): from the cold guess it converged in 14-27
#: iterations on Case 0 and random lobs (measured 2026-12-17); one still going after this
#: many is left to IPOPT.
SQP_MAX_ITER = 40
#: Its cap where the request has spheres (their rows kept by a barrier, see _run_sqp): on
#: the Table 2 cases it converged in 28-47 iterations from cold guesses and 5-58 on the
#: continuation (measured 2026-12-19), 4-7 ms each at n = 100. With starts inside a sphere
#: grown first (SphereGrowth), Rs = 1.0 converged in 62 (2026-12-20).
SQP_BARRIER_MAX_ITER = 90
#: The SQP's filter line search (Waechter and Biegler's rules, IPOPT's constants): the
#: sufficient decrease of the infeasibility or of J, the Armijo factor, the switching
#: exponents, and the smallest step before it gives up.
_SQP_GAMMA, _SQP_ETA, _SQP_S_PHI, _SQP_S_THETA, _SQP_MIN_STEP = 1e-5, 1e-4, 2.3, 1.1, 1e-6
#: Its first primal regularisation where the step's recursion is not positive definite, and
#: the largest: past that it gives up (IPOPT's inertia correction has the same shape).
_SQP_FIRST_REG, _SQP_MAX_REG = 1e-4, 1e10
#: Each iteration starts from a third of the last regularisation, or from none (the Newton
#: step) below this. Measured on Case 0, 23 seeded lobs and an unmapped lob seen at three
#: delays (n = 30, 2026-12-19): with 1e-8 the regularisation lingered for 10-15 iterations
#: after the last that needed it, and 7 of the 27 went on to IPOPT; with 1e-5, 5 of 27,
#: 5 % fewer steps and 22 % fewer IPOPT iterations, at the same J on every one. Halving
#: instead of a third ended one lob in a minimum of J = 14.6 where IPOPT's is 2.25; trying
#: the Newton step first every iteration (IPOPT's rule) lost the lobs whose t_f is held on
#: a bound to IPOPT.
_SQP_REG_FLOOR = 1e-5


#: It gives up (to IPOPT) from iteration _SQP_STALL_FROM on once the last _SQP_STALL_RUN
#: iterations all held t_f on a bound with a regularisation of _SQP_STALL_REG or more: a
#: catch on the edge of the reach, the arm stretched out, which IPOPT's barrier approaches
#: from inside. Measured (the set above): such lobs regularised by 0.01-0.2 to the 40th
#: iteration without converging, 30-50 ms before IPOPT began; the held lobs the SQP
#: solves needed 1e-3 (median) and no such run after iteration 14.
_SQP_STALL_FROM, _SQP_STALL_RUN, _SQP_STALL_REG = 15, 5, 5e-3
#: The end penalty's largest value (END_PENALTY is the first): a large multiplier of the
#: catch makes the end stage's curvature indefinite across the intercept rows, which the
#: penalty covers without changing the step.
_SQP_MAX_RHO = 1e7
#: A free t_f step that leaves the reach window moves t_f this share of the way to the
#: bound, or onto it when it is within _SQP_TF_SNAP_S, as a fraction-to-boundary rule does.
_SQP_TF_SHARE, _SQP_TF_SNAP_S = 0.9, 1e-3

#: Statuses of a plan that may be sent (:attr:`Solution.usable`): solved, or a real-time
#: iterate that passed the open-loop check.
USABLE_STATUSES = ("solved", "iterated")

_STATUS_WORDS = {
    "Solve_Succeeded": "solved",
    "Solved_To_Acceptable_Level": "solved",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Maximum_WallTime_Exceeded": "time_limit",
}


#: A request whose NLP parameters (m, m/s, rad) all moved less than this, and whose t_f
#: window moved less than _CLOSE_TF_S, gets the full primal-dual warm start; any other starts
#: from the cold guess. Measured: a 3 cm move re-solves in 4 iterations primal-dual; the ball
#: seen 0.15 s later takes 235 iterations primal-dual, 18 primal-only and 21 cold.
_CLOSE_PARAMETERS = 0.05
_CLOSE_TF_S = 0.02
#: A plan from the library's nearest row whose J exceeds this many times the J of the
#: cheapest row near it is solved again from that row, and the better plan kept. Measured
#: on the default map (dcnlp map-check, 100 probes): tossed balls change their catch basin
#: between grid points, and the nearest row's basin was then 1.1-10x dearer.
LIBRARY_RETRY_FACTOR = 2.0


@dataclass(frozen=True)
class Solution:
    """A plan and how good it is.

    Arrays: ``t_s`` (n+1), ``q``/``qd`` (n+1 x 3, rad, rad/s), ``tau`` (n x 3, N m, one held
    torque per segment). Distances in m, times in s.
    """

    status: str
    message: str
    scheme: str
    collision: str
    segments: int
    tf_s: float
    cost: float
    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    intercept_point_m: np.ndarray
    intercept_error_m: float
    planned_miss_m: float
    min_clearance_m: float
    clearances_m: tuple[float, ...]
    max_constraint_violation: float
    solve_time_s: float
    iterations: int
    warm_started: bool
    request: InterceptRequest
    warm_start: WarmStart
    costates: np.ndarray
    obstacle_multipliers: np.ndarray
    fallback_used: bool = False
    #: dJ/dR of each obstacle (J per m), from the multipliers of its constraints.
    dcost_dradius: tuple[float, ...] = ()
    #: Which NLP solver produced the plan ("fatrop", or "ipopt" also after a fatrop failure).
    nlp_solver: str = "ipopt"
    #: The point the (final) solve started from. With ``warm_started`` it is all that
    #: :meth:`InterceptPlanner.solve_from_start` needs to reproduce this plan exactly.
    initial: WarmStart | None = None
    #: Where the (final) solve started: "library" (the nearest mapped solution), "warm" (the
    #: last solution, or a start the caller gave) or "cold" (the cold guess).
    start: str = "cold"

    @property
    def succeeded(self) -> bool:
        """Solved: IPOPT converged *and* the open-loop check meets the ball."""
        return self.status == "solved"

    @property
    def usable(self) -> bool:
        """Solved, or a real-time iterate whose executed torques pass the open-loop check.

        "iterated" plans come from updates cut off after ``update_iterations``: not
        converged, so not optimal to the solver's tolerance, but their torques catch the
        ball within ``max_intercept_error_m``, clear every sphere and follow the planned
        joint path within :data:`ITERATE_MAX_PATH_ERROR_RAD` (InterceptPlanner._finish).
        """
        return self.status in USABLE_STATUSES

    @property
    def converged(self) -> bool:
        """The NLP converged, whether or not the plan meets the ball when executed."""
        return self.status in ("solved", "inaccurate")

    def to_dict(self) -> dict:
        """Return the public JSON contract of ``solve --json`` (names are kept stable)."""
        def finite_or_none(v: float):
            return float(v) if math.isfinite(v) else None
        return {
            "status": self.status,
            "message": self.message,
            "scheme": self.scheme,
            "collision": self.collision,
            "segments": self.segments,
            "tf": self.tf_s,
            "cost": self.cost,
            "t": self.t_s.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "tau": self.tau.tolist(),
            "intercept_point": self.intercept_point_m.tolist(),
            "intercept_error_m": self.intercept_error_m,
            "planned_miss_m": self.planned_miss_m,
            "min_clearance_m": finite_or_none(self.min_clearance_m),
            "clearances_m": [float(c) for c in self.clearances_m],
            "max_constraint_violation": self.max_constraint_violation,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "warm_started": self.warm_started,
            "start": self.start,
            "fallback_used": self.fallback_used,
            "nlp_solver": self.nlp_solver,
            "costates_layout": "segments x 6: multiplier of segment k's defect, paper state order",
            "costates": self.costates.tolist(),
            "obstacle_multipliers": self.obstacle_multipliers.tolist(),
            "dcost_dradius": [float(v) for v in self.dcost_dradius],
        }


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


def _decayed_reg(last: float) -> float:
    """Return an iteration's first regularisation after ``last`` (the SQP's and updates')."""
    # A third of the last; none (the Newton step) below _SQP_REG_FLOOR.
    return last / 3.0 if last / 3.0 >= _SQP_REG_FLOOR else 0.0


def _row_violation(nlp: InterceptNlp, g: np.ndarray) -> float:
    """Largest violation (>= 0) of the NLP's constraint rows by their values ``g``."""
    return float(max(0.0, np.max(nlp.lbg - g), np.max(g - nlp.ubg)))


def rank(sol: Solution) -> int:
    """0 for a solved plan, 1 for one that converged but misses, 2 for any other."""
    return 0 if sol.succeeded else 1 if sol.converged else 2


def _ipopt_options(config: PlannerConfig, warm: bool, max_iter: int | None = None) -> dict:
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


def _fatrop_options(config: PlannerConfig, warm: bool, max_iter: int | None = None) -> dict:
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


class InterceptPlanner:
    """Builds the NLP for one :class:`PlannerConfig` and solves requests against it.

    >>> planner = InterceptPlanner(PlannerConfig())
    >>> sol = planner.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))))
    """

    def __init__(self, config: PlannerConfig | None = None, model: ArmModel | None = None,
                 *, verify: bool = True) -> None:
        self.config = config if config is not None else PlannerConfig()
        self.model = model if model is not None else ArmModel()
        self.verify = verify
        self._last: WarmStart | None = None
        #: Warm starts for cold requests (:class:`~dcnlp_planner.core.library.SolutionLibrary`
        #: of a map made for this NLP), or None.
        self.library: SolutionLibrary | None = None
        started = time.perf_counter()
        self.nlp = InterceptNlp(self.config, self.model)
        self.scheme = self.nlp.scheme
        self._build()
        self.simulator = (OpenLoopSimulator(self.model, self.config.segments,
                                            method=self.config.plan_check)
                          if verify else None)
        self.build_time_s = time.perf_counter() - started
        LOG.info("built %s/%s NLP with n=%d in %.2f s", self.config.scheme,
                 self.config.collision, self.config.segments, self.build_time_s)

    # -- construction ----------------------------------------------------------------------

    def _build(self) -> None:
        cfg, nlp = self.config, self.nlp
        self.derivatives = nlp.derivatives
        self.derivatives_cached = nlp.derivatives_cached
        self._solver_cold = ca.nlpsol("dcnlp_cold", "ipopt", nlp.nlp,
                                      {**_ipopt_options(cfg, False), **nlp.solver_options})
        self._solver_warm = ca.nlpsol("dcnlp_warm", "ipopt", nlp.nlp,
                                      {**_ipopt_options(cfg, True), **nlp.solver_options})
        self._solver_update = ca.nlpsol(
            "dcnlp_update", "ipopt", nlp.nlp,
            {**_ipopt_options(cfg, True, cfg.update_max_iter), **nlp.solver_options})
        self.nlp_solver = "ipopt"
        self._gap = nlp.gap_closing() if cfg.nlp_solver == "fatrop" else None
        self._fatrop_all = self._gap is not None
        if self._fatrop_all:
            gap = self._gap
            self.nlp_solver = "fatrop"
            self.derivatives_cached = self.derivatives_cached and gap.cached
            self._fatrop_cold = ca.nlpsol("dcnlp_fatrop_cold", "fatrop", gap.nlp,
                                          {**gap.options, **_fatrop_options(cfg, False)})
            self._fatrop_warm = ca.nlpsol("dcnlp_fatrop_warm", "fatrop", gap.nlp,
                                          {**gap.options, **_fatrop_options(cfg, True)})
        self._update_check: OpenLoopSimulator | None = None
        self._capped: dict = {}
        self._updates_built = False
        self._fatrop_update = None
        self._newton: NewtonKernels | None = None
        self._kernels: NewtonKernels | None = None
        # Every obstacle row's index in g: the steps leave these out and check them after.
        self._obstacle_rows = (np.concatenate(nlp.obstacle_rows) if nlp.obstacle_rows
                               else np.zeros(0, dtype=int))
        self._sqp = False
        if cfg.nlp_solver == "sqp":
            # Built now, not on the first solve: its library compiles in 9-27 s on an empty
            # cache, which belongs to start-up, not to a plan's latency.
            self._sqp = self._newton_kernels() is not None
            if self._sqp:
                self.nlp_solver = "sqp"
                self.derivatives_cached = self.derivatives_cached and self._gap.cached
            else:
                LOG.warning("nlp_solver sqp needs the gap-closing form (implicit dynamics, "
                            "compiled derivatives); solving with IPOPT")

    def _newton_kernels(self) -> NewtonKernels | None:
        """Return the compiled Newton step and its helpers (None: no gap-closing form)."""
        if self._kernels is None:
            if self._gap is None:
                self._gap = self.nlp.gap_closing()
            if self._gap is not None:
                fns = self._gap.functions
                rows = np.flatnonzero(np.isinf(self._gap.ubg))
                self._kernels = NewtonKernels(
                    BufferedFunction(fns["newton_step"]),
                    BufferedFunction(fns["to_gap_multipliers"]),
                    BufferedFunction(self.nlp.constraints),
                    BufferedFunction(self._gap.multipliers),
                    BufferedFunction(fns["nlp_g"]), rows,
                    np.tile(self.nlp.obstacle_row_slots(), self.config.segments))
        return self._kernels

    def _build_updates(self) -> None:
        """Build the update solver on first use.

        Lazily, because its gap-closing library takes 12-14 s to compile on an empty cache
        and a CLI solve or a sweep never updates; the node's warm-up makes one at start-up.
        """
        if self._updates_built:
            return
        self._updates_built = True
        cfg = self.config
        # An update's latency is the arm's delay: CVODES took 22 ms of it at n = 50, this
        # fixed-step check about 1 ms, and they agree to 1e-8 (test_realtime.py).
        if self.verify:
            self._update_check = (self.simulator if self.simulator.method == "rk4" else
                                  OpenLoopSimulator(self.model, cfg.segments, method="rk4"))
        if cfg.update_solver == "ipopt":
            return
        if self._gap is None:
            self._gap = self.nlp.gap_closing()
        if self._gap is not None:
            # fatrop stays built under "newton": it takes the updates the step cannot.
            self._fatrop_update = ca.nlpsol(
                "dcnlp_fatrop_update", "fatrop", self._gap.nlp,
                {**self._gap.options, **_fatrop_options(cfg, True, self._update_cap)})
            if cfg.update_solver == "newton":
                self._newton = self._newton_kernels()

    @property
    def _update_cap(self) -> int:
        """Return the update's fatrop iteration cap: real-time iterations, else convergence."""
        return self.config.update_iterations or self.config.update_max_iter

    @property
    def update_solver(self) -> str:
        """What solves updates: "newton", "fatrop" or "ipopt" (``PlannerConfig.update_solver``)."""
        self._build_updates()
        if self._newton is not None:
            return "newton"
        return "fatrop" if self._fatrop_update is not None else "ipopt"

    # -- layout ----------------------------------------------------------------------------

    def parameter_vector(self, request: InterceptRequest) -> np.ndarray:
        """Return the NLP parameter vector for ``request`` with this config's clearance."""
        return self.nlp.parameter_vector(request, self.config.clearance_m)

    def cold_guess(self, request: InterceptRequest, tf_bounds: tuple[float, float],
                   tf_fraction: float = 0.95, elbow: int | None = None,
                   bump_rad=None, far_branch: bool = False) -> WarmStart:
        """See :func:`dcnlp_planner.core.guess.cold_guess`."""
        return cold_guess(self.nlp, request, tf_bounds, tf_fraction, elbow, bump_rad,
                          far_branch)

    # -- solving ---------------------------------------------------------------------------

    @property
    def last_warm_start(self) -> WarmStart | None:
        """Primal-dual point of the last successful solve (None before the first)."""
        return self._last

    def reset(self) -> None:
        """Forget the warm start, so the next solve starts cold."""
        self._last = None

    def solve(self, request: InterceptRequest, *, warm: bool = True,
              initial: WarmStart | None = None, fallback: bool = True,
              library: bool = True) -> Solution:
        """Plan an interception for ``request``.

        Starts from ``initial`` if given, else from the last successful solution when
        ``warm`` (and one exists) and the request is close to it, else (with ``library``)
        from the nearest solution of :attr:`library`, else from :meth:`cold_guess`.
        ``Solution.start`` says which. A warm start far from the new optimum can stall
        IPOPT's small initial barrier; with ``fallback`` such a failure is retried once from
        the cold guess (``Solution.fallback_used`` says so). Invalid requests raise the
        package's errors; numerical failures come back as a Solution whose ``status`` says so.
        """
        tf_bounds = validate_request(self.model, self.config, request)
        warm_started = initial is not None or (warm and self._last is not None)
        start = initial if initial is not None else (
            self._last if warm_started else None)
        if initial is None and warm_started and not self._is_close(start, request, tf_bounds):
            # Measured: from another ball's optimum IPOPT needs 17-93 iterations, from the
            # cold guess built for this ball 20-34. Predictable latency wins.
            warm_started, start = False, None
        kind = "warm" if warm_started else "cold"
        match = None
        if start is None and library and self.library is not None:
            match = self.library.lookup(request, self.library_rows_clear)
            fitted = None if match is None else self.fit_start(match.start)
            match = None if fitted is None else replace(
                match, start=fitted, alternative=(None if match.alternative is None
                                                  else self.fit_start(match.alternative)))
            if match is not None:
                # With its multipliers, under the warm options: the primal point alone with the
                # cold options was slower (p90 2.7 s against 0.35 s, dcnlp map-check).
                start, warm_started, kind = match.start, True, "library"
        if start is None:
            start = self.cold_guess(request, tf_bounds)
        sol = replace(self._solve_from(request, tf_bounds, start, warm_started,
                                       newton=kind == "warm", library=kind == "library"),
                      start=kind)
        if match is not None and match.alternative is not None and not (
                sol.succeeded and sol.cost <= LIBRARY_RETRY_FACTOR * match.alternative_cost):
            other = self._solve_from(request, tf_bounds, match.alternative, True,
                                     library=True)
            spent = sol.solve_time_s + other.solve_time_s
            if (rank(other), other.cost) < (rank(sol), sol.cost):
                sol = replace(other, start=kind)
            sol = replace(sol, solve_time_s=spent)
        if fallback and warm_started and not sol.succeeded:
            LOG.info("%s start ended %s; retrying cold", kind, sol.status)
            cold = self._solve_from(request, tf_bounds, self.cold_guess(request, tf_bounds),
                                    False)
            # The better of the two: solved before inaccurate before failed, then lower J.
            if (rank(cold), cold.cost) <= (rank(sol), sol.cost):
                sol = replace(cold, solve_time_s=cold.solve_time_s + sol.solve_time_s,
                              fallback_used=True)
            else:
                sol = replace(sol, solve_time_s=cold.solve_time_s + sol.solve_time_s)
        return sol

    def _is_close(self, start: WarmStart, request: InterceptRequest,
                  tf_bounds: tuple[float, float]) -> bool:
        if start.parameters is None or start.tf_bounds is None:
            return False
        moved = np.max(np.abs(self.parameter_vector(request) - start.parameters))
        shifted = max(abs(a - b) for a, b in zip(tf_bounds, start.tf_bounds))
        return bool(moved < _CLOSE_PARAMETERS and shifted < _CLOSE_TF_S)

    def solve_from_guess(self, request: InterceptRequest, guess: WarmStart) -> Solution:
        """Solve from ``guess`` as a cold start (its multipliers are ignored)."""
        primal = self.nlp.zero_multipliers(guess.w)
        return self.solve_from_start(request, primal, warm=False)

    def solve_capped(self, request: InterceptRequest, guess: WarmStart,
                     max_iter: int) -> Solution:
        """Solve from ``guess``'s primal point with the cold options and ``max_iter`` at most.

        The global strategy's candidates use it: one that has not converged within the cap
        is not the cheap basin, and is given up rather than run to the full limit. Under
        ``nlp_solver: sqp`` the SQP tries first, capped alike.
        """
        bounds = validate_request(self.model, self.config, request)
        solver = self._capped.get(max_iter)
        if solver is None:
            solver = ca.nlpsol(f"dcnlp_capped_{max_iter}", "ipopt", self.nlp.nlp,
                               {**_ipopt_options(self.config, False, max_iter),
                                **self.nlp.solver_options})
            self._capped[max_iter] = solver
        return self._solve_from(request, bounds, self.nlp.zero_multipliers(guess.w), False,
                                solver=solver, sqp_max_iter=min(max_iter, (
                                    SQP_BARRIER_MAX_ITER if request.obstacles
                                    else SQP_MAX_ITER)))

    def library_plan(self, request: InterceptRequest) -> Solution | None:
        """Return the nearest mapped plan as solved for its own ball, without a solve (~1 ms).

        A head start for a new ball: the arm can move along the plan of a ball near this
        one while the plan for this one is solved, and that plan is spliced in. Its status
        is "provisional": it catches the map row's ball, ``Solution.request``, not
        ``request``'s; its message says how far apart the two are. None when the library
        has nothing near (see :meth:`SolutionLibrary.lookup`).
        """
        match = (self.library.lookup(request, self.library_rows_clear)
                 if self.library is not None else None)
        if match is None:
            return None
        own = self.library.row_request(match.index)
        if self.library.extra_spheres(request):
            # Checked against the cell's spheres, which the map was not solved around.
            own = replace(own, obstacles=request.obstacles)
        self._build_updates()
        start = match.start
        p = self.parameter_vector(own)
        lbw, ubw = self.nlp.bounds(start.tf_bounds, self.config.torque_limit_nm,
                                   self.config.velocity_limit_rad_s)
        result = {"x": start.w, "lam_x": start.lam_w, "lam_g": start.lam_g,
                  "f": float(self.library.data.rows["cost"][match.index])}
        keep = self._last  # evaluating a stored point is not a solve: no new warm start
        sol = self._finish(own, result, {"return_status": "Solve_Succeeded", "iter_count": 0,
                                         "solver": "library"}, 0.0, True, p, lbw, ubw,
                           start.tf_bounds, start, self._update_check)
        self._last = keep
        if sol.status != "solved":
            return None  # the row fails this arm's check now: no head start from it
        return replace(sol, status="provisional", start="library", message=(
            f"the mapped plan of a ball {match.distance_m:.3f} m away (library distance), "
            f"catching it at t_f = {sol.tf_s:.4f} s with J = {sol.cost:.4f}: a head start, "
            "not a catch of this ball"))

    def library_why_not(self, request: InterceptRequest) -> str | None:
        """Return None when the library has a start for ``request``, else why not."""
        if self.library is None:
            return "no solution library is loaded"
        return self.library.why_not(request, self.library_rows_clear)

    def library_rows_clear(self, request: InterceptRequest, rows: np.ndarray) -> np.ndarray:
        """Return which of the library's ``rows`` keep clear of ``request``'s spheres.

        Judged by this NLP's own obstacle rows (the clearance included) at each row's
        point, as a solve's feasibility is: a head start from a row that fails here would
        be refused by its own check. About 0.1 ms a row at n = 30.
        """
        rows = np.asarray(rows, dtype=int)
        if not request.obstacles or not self.nlp.obstacle_rows:
            return np.ones(rows.size, dtype=bool)
        p = self.parameter_vector(request)
        obstacle = np.concatenate(self.nlp.obstacle_rows)
        w_all = self.library.data.rows["w"]
        return np.array([float(np.min(np.asarray(self.nlp.constraints(w_all[k], p)).ravel()
                                      [obstacle] - self.nlp.lbg[obstacle])) >= 0.0
                         for k in rows], dtype=bool)

    def solve_fixed_time(self, request: InterceptRequest, tf_s: float) -> Solution:
        """Solve cold with the final time fixed at ``tf_s`` (s), inside the reach window.

        For comparison with solvers that have no free final time (the bench's Crocoddyl
        row): the same NLP with ``t_f``'s bounds closed on ``tf_s``.
        """
        lo, hi = validate_request(self.model, self.config, request)
        if not lo <= tf_s <= hi:
            raise ConfigurationError(f"a fixed final time of {tf_s:.4f} s is outside this "
                                     f"ball's reach window [{lo:.4f}, {hi:.4f}] s")
        bounds = (tf_s, tf_s)
        return replace(self._solve_from(request, bounds, self.cold_guess(request, bounds),
                                        False), start="cold")

    def solve_from_start(self, request: InterceptRequest, start: WarmStart, *,
                         warm: bool, update: bool = False, fallback: bool = True,
                         fatrop: bool = True, library: bool = False) -> Solution:
        """Solve from exactly ``start`` with the warm (or cold) solver options, no fallback.

        Given a plan's ``initial`` and ``warm_started``, this repeats its solve step for
        step: the offline replay uses it so that its verdict does not depend on which warm
        start a busy node happened to have. ``update``: the warm options with the iteration
        cap of an update spliced into a plan in force (``update_max_iter``). ``fallback``:
        when fatrop fails, solve again with IPOPT; without it, fatrop's failure is returned.
        ``fatrop=False``: IPOPT only, even for an update that fatrop would solve.
        ``library``: ``start`` is a mapped plan, as :meth:`solve` takes it (with ``warm``,
        its multipliers start the SQP under ``nlp_solver: sqp``).
        """
        bounds = validate_request(self.model, self.config, request)
        fitted = self.fit_start(start)
        if fitted is None:
            raise ConfigurationError(
                f"a start of {start.w.size} variables and {start.lam_g.size} constraints does "
                f"not fit this NLP ({self.nlp.n_w} and {self.nlp.n_g}): it was recorded with "
                "another structure (segments, scheme or collision)")
        return replace(self._solve_from(request, bounds, fitted, warm, update, fallback,
                                        fatrop, library=library),
                       start="library" if library else "warm" if warm else "cold")

    def fit_start(self, start: WarmStart) -> WarmStart | None:
        """Return ``start`` in this NLP's layout, or None when it cannot be put there.

        A start of this NLP is returned as it is; one of a twin that differs only in
        ``max_obstacles`` (a library mapped with slots, used by the obstacle-free twin)
        gets its multipliers resized (:meth:`InterceptNlp.adopt_multipliers`).
        """
        if start.w.shape != (self.nlp.n_w,):
            return None
        if start.lam_g.shape == (self.nlp.n_g,):
            return start
        lam_g = self.nlp.adopt_multipliers(start.lam_g)
        # Its parameters are the twin's (another length): not comparable with this NLP's.
        return None if lam_g is None else replace(start, lam_g=lam_g, parameters=None)

    def _solve_from(self, request: InterceptRequest, tf_bounds: tuple[float, float],
                    start: WarmStart, warm_started: bool, update: bool = False,
                    fallback: bool = True, fatrop: bool = True, solver=None,
                    newton: bool = False, library: bool = False,
                    sqp_max_iter: int | None = None) -> Solution:
        # Without multipliers a warm start is primal only: IPOPT's default barrier start.
        dual = warm_started and bool(np.any(start.lam_g) or np.any(start.lam_w))
        # A capped solver given is IPOPT's, by design (solve_capped).
        capped = solver is not None
        if not capped:
            solver = ((self._solver_update if update else self._solver_warm) if dual
                      else self._solver_cold)
        else:
            fatrop = False
        p = self.parameter_vector(request)
        lbw, ubw = self.nlp.bounds(tf_bounds, self.config.torque_limit_nm,
                                   self.config.velocity_limit_rad_s)
        w0 = np.clip(start.w, lbw, ubw)
        spent = 0.0
        if update:
            self._build_updates()
        # Updates are checked by the fast fixed-step integration (see _build_updates).
        check = self._update_check if update else None
        fatrop_update = update and dual and fatrop and self._fatrop_update is not None
        iterate = fatrop_update and self.config.update_iterations > 0
        if newton and dual and not update and self._newton is not None:
            # A warm re-plan of a close request (solve's "warm": its last solution, the
            # parameters within 5 cm) starts next to an optimum, as an update does: Newton
            # steps to convergence, checked as every full plan is (CVODES), where the
            # planner has built its update solvers (the node does at start-up).
            tried = time.perf_counter()
            run = self._run_newton(w0, p, lbw, ubw, start, self.config.update_max_iter,
                                   regularise=False, obstacles=len(request.obstacles))
            if run is not None and run[1]["success"]:
                done = self._finish(request, *run, warm_started, p, lbw, ubw, tf_bounds,
                                    start)
                if done.succeeded:
                    return done
            # A refused try's time is the plan's too (solve_time_s says what it cost).
            spent = run[2] if run is not None else time.perf_counter() - tried
        if fatrop_update and self._newton is not None:
            # Regularised steps converge linearly: only where a checked iterate may be sent.
            tried = time.perf_counter()
            run = self._run_newton(w0, p, lbw, ubw, start, self._update_cap,
                                   regularise=iterate, obstacles=len(request.obstacles))
            if run is None:
                spent = time.perf_counter() - tried
            else:
                result, stats, spent = run
                done = self._finish(request, result, stats, spent, warm_started, p, lbw, ubw,
                                    tf_bounds, start, check, accept_iterate=iterate)
                if done.usable:
                    return done
                LOG.debug("the Newton update ended %s; solving it with fatrop", done.status)
        if self._sqp and not update and (not dual or library or request.obstacles):
            # IPOPT below is the fallback, from the same start: the SQP's point is refused
            # where it did not converge or ends outside a bound or inside a sphere. A
            # capped candidate (solve_capped) caps the SQP too. A primal-dual start with
            # spheres (a continuation, a re-plan beside one) is the SQP's as well: IPOPT's
            # small warm barrier took 88-92 iterations where a growing sphere became active.
            cap = (sqp_max_iter if sqp_max_iter is not None else
                   SQP_BARRIER_MAX_ITER if request.obstacles else SQP_MAX_ITER)
            # With spheres a second try grows those the start is deep inside (SphereGrowth),
            # only where the first failed: first, at n = 30 with the node's clearance, it
            # lost Rs = 0.5 and 0.6 to IPOPT and Rs = 0.3 to a dearer minimum.
            for grow in ((False, True) if request.obstacles else (False,)):
                tried = time.perf_counter()
                run = self._run_sqp(w0, p, lbw, ubw, start if dual else None, cap,
                                    len(request.obstacles), grow)
                if run is not None:
                    done = self._finish(request, *run, warm_started, p, lbw, ubw, tf_bounds,
                                        start, check)
                    if done.succeeded:
                        return replace(done, solve_time_s=done.solve_time_s + spent)
                    LOG.debug("the SQP's plan is %s", done.status)
                spent += run[2] if run is not None else time.perf_counter() - tried
        if fatrop_update or (self._fatrop_all and not capped):
            result, stats, took = self._run_fatrop(w0, p, lbw, ubw, warm_started,
                                                   fatrop_update)
            spent += took
            if (stats["success"] or stats["return_status"] == "Maximum_CpuTime_Exceeded"
                    or not fallback or iterate):
                done = self._finish(request, result, stats, spent, warm_started, p, lbw, ubw,
                                    tf_bounds, start, check, accept_iterate=iterate)
                if done.usable or not fallback or not iterate:
                    return done
            LOG.info("fatrop ended %s after %d iterations; solving with IPOPT",
                     stats["return_status"], stats["iter_count"])
        began = time.perf_counter()
        result = solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=self.nlp.lbg, ubg=self.nlp.ubg,
                        lam_x0=start.lam_w, lam_g0=start.lam_g)
        elapsed = time.perf_counter() - began + spent
        stats = dict(solver.stats(), solver="ipopt")
        return self._finish(request, result, stats, elapsed, warm_started, p, lbw, ubw,
                            tf_bounds, start, check)

    def real_time_iteration(self, request: InterceptRequest, start: WarmStart,
                            iterations: int = 1) -> Solution:
        """At most ``iterations`` update iterations from ``start`` (e.g. a shifted plan).

        Newton steps of :mod:`dcnlp_planner.core.rti` under ``update_solver: newton`` (where
        they apply, else fatrop's), fatrop iterations under ``update_solver: fatrop``.

        An update's solve cut off after a fixed number of iterations, as ``dcnlp bench``
        measures it (the node's updates do the same with ``update_iterations``). A cut-off
        plan is never "solved": it is "iterated" when its torques pass the open-loop check
        (see :attr:`Solution.usable`), else "max_iterations";
        ``max_constraint_violation`` says how far it is from converged.
        """
        self._build_updates()
        if self._gap is None or self._fatrop_update is None:
            raise ConfigurationError("real-time iterations need the gap-closing form for "
                                     "updates (update_solver: newton or fatrop, implicit "
                                     "dynamics)")
        solver = self._capped.get(("rti", iterations))
        if solver is None:
            solver = ca.nlpsol(f"dcnlp_rti_{iterations}", "fatrop", self._gap.nlp,
                               {**self._gap.options,
                                **_fatrop_options(self.config, True, iterations)})
            self._capped[("rti", iterations)] = solver
        bounds = validate_request(self.model, self.config, request)
        p = self.parameter_vector(request)
        lbw, ubw = self.nlp.bounds(bounds, self.config.torque_limit_nm,
                                   self.config.velocity_limit_rad_s)
        w0 = np.clip(start.w, lbw, ubw)
        run = (self._run_newton(w0, p, lbw, ubw, start, iterations,
                                obstacles=len(request.obstacles))
               if self._newton is not None else None)
        if run is None:
            run = self._run_fatrop(w0, p, lbw, ubw, True, solver=solver, max_iter=iterations)
        result, stats, spent = run
        return replace(self._finish(request, result, stats, spent, True, p, lbw, ubw, bounds,
                                    start, self._update_check, accept_iterate=True),
                       start="warm")

    def _run_newton(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
                    start: WarmStart, max_iter: int, regularise: bool = True,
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
        kernels = self._newton
        step, to_gap, constraints = kernels.step, kernels.to_gap, kernels.constraints
        gap, nlp = self._gap, self.nlp
        inactive = NEWTON_INACTIVE_MULTIPLIER
        obstacle_rows = self._obstacle_rows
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
        barrier = ObstacleBarrier(kernels, p, obstacles if sphere else 0, x, lam, True,
                                  self.config.tol)
        if sphere and not barrier.on:
            LOG.debug("no Newton update: the start has an active sphere in no occupied slot")
            return None
        # Rows the steps leave out have no multiplier, and no curvature of theirs.
        lam[kernels.obstacle_rows] = 0.0
        converged, done, moved, g = False, 0, math.inf, None
        rho, reg_last = END_PENALTY, 0.0
        for done in range(1, max_iter + 1):
            reg = _decayed_reg(reg_last)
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
                    if rho < _SQP_MAX_RHO:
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
                    reg = _SQP_FIRST_REG if reg == 0.0 else 10.0 * reg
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
            if moved <= NEWTON_STEP_TOL * scale and inf_pr <= self.config.tol:
                converged = True
                break
            if reg == 0.0 and moved <= NEWTON_FINAL_STEP * scale:
                # Converged already if feasible: a further step would move it by ~moved^2
                # (a Newton step's; a regularised one converges linearly).
                (g,) = constraints(x[gap.from_gap], p)
                if _row_violation(nlp, g) <= self.config.tol:
                    converged = True
                    break
        result = self._step_result(x, barrier.multipliers(lam), lam_tf, p, lbw, ubw, g,
                                   "no Newton update")
        if result is None:
            return None
        stats = {"success": converged, "iter_count": done, "solver": "newton",
                 "return_status": ("Solve_Succeeded" if converged
                                   else "Maximum_Iterations_Exceeded")}
        return result, stats, time.perf_counter() - began

    def _step_result(self, x: np.ndarray, lam: np.ndarray, lam_tf: float, p: np.ndarray,
                     lbw: np.ndarray, ubw: np.ndarray, g: np.ndarray | None,
                     who: str) -> dict | None:
        """Return the Newton steps' point ``x`` (gap layout) as a result in the planner's layout.

        None where it crosses a bound or enters a sphere, which the steps leave out (``who``
        starts the log line saying so). ``g``: its constraint values, where known already.
        """
        kernels, nlp = self._kernels, self.nlp
        w = x[self._gap.from_gap]
        if np.any(w < lbw - _FEASIBILITY_TOL) or np.any(w > ubw + _FEASIBILITY_TOL):
            LOG.debug("%s: its result crosses a bound (variable %d)", who,
                      int(np.argmax(np.maximum(lbw - w, w - ubw))))
            return None
        if g is None:
            (g,) = kernels.constraints(w, p)
        rows = self._obstacle_rows
        if rows.size and np.any(g[rows] < -_FEASIBILITY_TOL):
            LOG.debug("%s: its result enters a sphere", who)
            return None
        (lam_g,) = kernels.to_standard(x, p, lam)
        tau = w[nlp.torque_columns]
        lam_w = np.zeros_like(w)
        lam_w[-1] = lam_tf
        return {"x": w, "f": 0.5 * w[-1] / self.config.segments * float(tau @ tau),
                "lam_x": lam_w, "lam_g": lam_g, "g_std": g}

    def _run_sqp(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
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
        its restoration phase). ``t_f`` keeps to its reach window as in :meth:`_run_newton`,
        approaching a bound by :data:`_SQP_TF_SHARE` of the way. The step leaves the
        other inequalities out, so a result that crosses a bound is refused
        (None): its caller solves with IPOPT instead, as it does when the line search or the
        regularisation gives up, or :data:`SQP_MAX_ITER` or the config's ``max_iter`` or
        ``max_cpu_time_s`` is reached.
        """
        kernels, gap, nlp = self._kernels, self._gap, self.nlp
        cfg = self.config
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

        began, cpu = time.perf_counter(), time.process_time()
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
            if time.process_time() - cpu > cfg.max_cpu_time_s:
                LOG.debug("SQP: out of CPU time (%g s) after %d iterations",
                          cfg.max_cpu_time_s, done - 1)
                return None
            reg = _decayed_reg(reg_last)
            target, changes = None, 0
            sig_all, r_all = barrier.terms(lam)
            while True:
                fixed = held if held is not None else target
                x_new, lam_new, out_tf, out_pivot, out_inf, dc = kernels.step(
                    x, p, lam, 0.0 if fixed is None else 1.0, 0.0 if fixed is None else fixed,
                    reg, rho, sig_all, r_all)
                pivot, inf_pr = float(out_pivot[0]), float(out_inf[0])
                if not (pivot > 0.0 and np.all(np.isfinite(x_new))):
                    if rho < _SQP_MAX_RHO:
                        rho *= 100.0
                        continue
                    reg = (_SQP_FIRST_REG if reg_last == 0.0 else max(1e-8, reg_last / 3.0)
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
            while alpha >= _SQP_MIN_STEP:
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
                    and _row_violation(nlp, g_x) <= cfg.tol):
                converged = True
                break
        if not converged:
            LOG.debug("SQP: not converged after %d iterations", done)
            return None
        p = request_p
        result = self._step_result(x, barrier.multipliers(lam), lam_tf, p, lbw, ubw, g_x,
                                   "SQP")
        if result is None:
            return None
        stats = {"success": True, "iter_count": done, "solver": "sqp",
                 "return_status": "Solve_Succeeded"}
        return result, stats, time.perf_counter() - began

    def _run_fatrop(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
                    warm: bool, update: bool = False, solver=None,
                    max_iter: int | None = None) -> tuple[dict, dict, float]:
        """Solve the gap-closing form; the result comes back in the planner's layout."""
        gap = self._gap
        lbx, ubx = lbw[gap.to_gap], ubw[gap.to_gap]
        # t_f is bounded on its first copy only: the gap rows tie the others to it.
        lbx[gap.tf_columns[1:]], ubx[gap.tf_columns[1:]] = -np.inf, np.inf
        if max_iter is None:
            max_iter = self._update_cap if update else None
        if solver is None:
            solver = (self._fatrop_update if update else
                      self._fatrop_warm if warm else self._fatrop_cold)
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
        if cpu > self.config.max_cpu_time_s:
            # fatrop has no CPU-time limit of its own: a plan that took longer is not used.
            success, status = False, "Maximum_CpuTime_Exceeded"
        elif success:
            status = "Solve_Succeeded"
        elif iterations >= _fatrop_options(self.config, warm, max_iter)["fatrop"]["max_iter"]:
            status = "Maximum_Iterations_Exceeded"
        else:
            status = f"fatrop_return_{raw.get('return_status', 'unknown')}"
        stats = {"success": success, "return_status": status, "iter_count": iterations,
                 "solver": "fatrop"}
        return result, stats, elapsed

    def _finish(self, request, result, stats, elapsed, warm_started, p, lbw, ubw,
                tf_bounds, start: WarmStart, simulator: OpenLoopSimulator | None = None,
                accept_iterate: bool = False) -> Solution:
        cfg = self.config
        simulator = simulator if simulator is not None else self.simulator
        w = np.asarray(result["x"]).ravel()
        lam_w = np.asarray(result["lam_x"]).ravel()
        lam_g = np.asarray(result["lam_g"]).ravel()
        states, torques, tf = self.nlp.unpack(w)
        # The Newton step's result carries them: it checked the spheres on them already.
        g_val = result.get("g_std")
        if g_val is None:
            g_val = np.asarray(self.nlp.constraints(w, p)).ravel()
        violation = max(_row_violation(self.nlp, g_val), float(np.max(lbw - w)),
                        float(np.max(w - ubw)))
        return_status = stats.get("return_status", "unknown")
        status = _STATUS_WORDS.get(return_status, "failed")
        if status == "solved" and violation > _FEASIBILITY_TOL:
            status = "failed"
        t = np.linspace(0.0, tf, cfg.segments + 1)
        ball = request.release.position_at(tf, request.gravity_m_s2)
        ee = self.model.end_effector(states[-1, 0::2])
        planned_miss = float(np.linalg.norm(ee - ball))
        error, clearances = math.nan, tuple(math.inf for _ in request.obstacles)
        path_error = math.nan
        if simulator is not None and np.all(np.isfinite(w)):
            sim = simulator.simulate(request.start_state, torques, tf, request.gravity_m_s2)
            error = float(np.linalg.norm(self.model.end_effector(sim.final_state[0::2]) - ball))
            clearances = tuple(float(c) for c in min_clearance_along(
                self.model, sim.states, request.obstacles, cfg.collision))
            path_error = float(np.abs(sim.states[::simulator.samples, 0::2]
                                      - states[:, 0::2]).max())
        costates = np.array([lam_g[rows] for rows in self.nlp.defect_rows])
        obstacle_mult = self._obstacle_multipliers(lam_g, len(request.obstacles))
        # Each constraint is d^2 - r^2 >= 0 with r = R + clearance, so dJ/dR = 2 r sum(mu).
        sensitivity = tuple(
            2.0 * (o.radius_m + cfg.clearance_m) * float(obstacle_mult[:, j].sum())
            for j, o in enumerate(request.obstacles))
        iterations = int(stats.get("iter_count", 0))
        solver_name = {"fatrop": "fatrop", "newton": "Newton", "sqp": "SQP"}.get(
            stats.get("solver"), "IPOPT")
        point = WarmStart(w, lam_w, lam_g, p, tuple(tf_bounds))
        if status == "solved" and simulator is not None and not (
                error <= cfg.max_intercept_error_m):
            # The NLP converged, but the dynamics do not do what its trajectory says: a
            # plan that misses when executed is not "solved", whatever IPOPT reports.
            status = "inaccurate"
            message = (f"{solver_name} converged (J = {float(result['f']):.4g}), but the plan "
                       f"would miss the ball by {error:.3g} m when executed (open-loop check; "
                       f"more than max_intercept_error_m = {cfg.max_intercept_error_m:g} m): the "
                       "transcription does not resolve this motion; use more segments")
        elif status == "solved":
            self._last = point
            message = (f"intercept at t_f = {tf:.4f} s with J = {float(result['f']):.4f} "
                       f"after {iterations} iterations")
        elif status == "max_iterations" and accept_iterate and simulator is not None:
            # A real-time iterate is judged by what its torques do, since it is not
            # converged: the catch, the spheres, and the joint path it publishes.
            clear = all(c >= 0.0 for c in clearances)
            if (error <= cfg.max_intercept_error_m and clear
                    and path_error <= ITERATE_MAX_PATH_ERROR_RAD):
                status = "iterated"
                message = (f"real-time iterate after {iterations} {solver_name} iterations "
                           f"(not converged: constraint violation {violation:.2g}): intercept "
                           f"at t_f = {tf:.4f} s with J = {float(result['f']):.4f}; its "
                           f"torques meet the ball within {error * 1e3:.3f} mm open loop")
            else:
                message = (f"real-time iterate after {iterations} {solver_name} iterations "
                           f"fails the open-loop check (miss {error:.3g} m, clearance "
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
            nlp_solver=stats.get("solver", "ipopt"), initial=start)

    def _obstacle_multipliers(self, lam_g: np.ndarray, count: int) -> np.ndarray:
        """Multipliers (>= 0) of the obstacle constraints: rows path points, cols obstacles."""
        if not self.nlp.obstacle_rows or count == 0:
            return np.zeros((0, count))
        n_obs = self.config.max_obstacles
        # Each stage's block is ordered (path state, obstacle slot, body part); the three
        # body parts are joint 2, joint 3, end effector (points) or links 1-3 (links).
        blocks = [np.asarray(lam_g[rows]).reshape(-1, n_obs, 3)[:, :count].sum(axis=2)
                  for rows in self.nlp.obstacle_rows]
        blocks = np.vstack(blocks)
        # IPOPT's sign: lam_g <= 0 at an active lower bound; report the magnitude.
        return -blocks
