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

"""The NLP's solve interface: :class:`InterceptPlanner` over its solver backends.

It owns one :class:`~dcnlp_planner.core.nlp.InterceptNlp` (built once per structure) and
its solver instances, and decides per request where a solve starts (the last optimum when
the new request is close to it, the nearest mapped plan, else the cold guess of
:mod:`dcnlp_planner.core.guess`) and which backend solves it: IPOPT
(:mod:`~dcnlp_planner.core.solver.ipopt`), fatrop (:mod:`~dcnlp_planner.core.solver.fatrop`),
our SQP (:mod:`~dcnlp_planner.core.solver.sqp`) or our Newton steps
(:mod:`~dcnlp_planner.core.solver.newton`). Every result gets its status from
:mod:`~dcnlp_planner.core.solver.verdict`, which checks the plan open loop.
"""

from __future__ import annotations

from dataclasses import replace
import logging
import time

import numpy as np

from dcnlp_planner.core.guess import clearest_guess, cold_guess
from dcnlp_planner.core.library import SolutionLibrary
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, validate_request
from dcnlp_planner.core.rows import elbow_bounds
from dcnlp_planner.core.solver.fatrop import run_fatrop
from dcnlp_planner.core.solver.instances import SolverInstances, update_cap
from dcnlp_planner.core.solver.ipopt import run_ipopt
from dcnlp_planner.core.solver.mapped import mapped_plan
from dcnlp_planner.core.solver.newton import run_newton
from dcnlp_planner.core.solver.solution import rank, Solution
from dcnlp_planner.core.solver.sqp import run_sqp, SQP_BARRIER_MAX_ITER, SQP_MAX_ITER
from dcnlp_planner.core.solver.verdict import verdict
from dcnlp_planner.core.verification import OpenLoopSimulator
from dcnlp_planner.errors import ConfigurationError

LOG = logging.getLogger(__name__)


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
        self.derivatives = self.nlp.derivatives
        #: The solver objects of this NLP (:class:`~.instances.SolverInstances`).
        self.solvers = SolverInstances(self.nlp, self.config)

    @property
    def nlp_solver(self) -> str:
        """What solves full plans: "ipopt", "fatrop" or "sqp" (see :class:`SolverInstances`)."""
        return self.solvers.nlp_solver

    @property
    def derivatives_cached(self) -> bool:
        """Whether every derivative library built so far came from the disk cache."""
        return self.solvers.derivatives_cached

    def _build_updates(self) -> None:
        """Build the update solvers on first use (:meth:`SolverInstances.build_updates`)."""
        self.solvers.build_updates(self.config, self.model, self.simulator)

    @property
    def update_solver(self) -> str:
        """What solves updates: "newton", "fatrop" or "ipopt" (``PlannerConfig.update_solver``)."""
        self._build_updates()
        if self.solvers.newton is not None:
            return "newton"
        return "fatrop" if self.solvers.fatrop_update is not None else "ipopt"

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
              library: bool = True, clear_guess: bool = False) -> Solution:
        """Plan an interception for ``request``.

        Starts from ``initial`` if given, else from the last successful solution when
        ``warm`` (and one exists) and the request is close to it, else (with ``library``)
        from the nearest solution of :attr:`library`, else from :meth:`cold_guess` (with
        ``clear_guess``, around spheres the clearest catch posture's:
        :func:`~dcnlp_planner.core.guess.clearest_guess`, faster but not always as cheap).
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
            fitted = None if match is None else self.nlp.fit_start(match.start)
            match = None if fitted is None else replace(
                match, start=fitted, alternative=(None if match.alternative is None
                                                  else self.nlp.fit_start(match.alternative)))
            if match is not None:
                # With its multipliers, under the warm options: the primal point alone with the
                # cold options was slower (p90 2.7 s against 0.35 s, dcnlp map-check).
                start, warm_started, kind = match.start, True, "library"
        if start is None:
            start = clearest_guess(self.nlp, request, tf_bounds, self.config.clearance_m,
                                   clear_guess)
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
            cold = self._solve_from(request, tf_bounds, clearest_guess(
                self.nlp, request, tf_bounds, self.config.clearance_m, clear_guess), False)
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

    def solve_capped(self, request: InterceptRequest, guess: WarmStart,
                     max_iter: int) -> Solution:
        """Solve from ``guess``'s primal point with the cold options and ``max_iter`` at most.

        The global strategy's candidates use it: one that has not converged within the cap
        is not the cheap basin, and is given up rather than run to the full limit. Under
        ``nlp_solver: sqp`` the SQP tries first, capped alike.
        """
        bounds = validate_request(self.model, self.config, request)
        solver = self.solvers.capped_ipopt(self.config, max_iter)
        return self._solve_from(request, bounds, self.nlp.zero_multipliers(guess.w), False,
                                solver=solver, sqp_max_iter=min(max_iter, (
                                    SQP_BARRIER_MAX_ITER if request.obstacles
                                    else SQP_MAX_ITER)))

    def library_plan(self, request: InterceptRequest) -> Solution | None:
        """Return the nearest mapped plan as solved for its own ball (see :mod:`.mapped`)."""
        return mapped_plan(self, request)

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
        return self.library.rows_clear(self.nlp, self.parameter_vector(request), rows,
                                       bool(request.obstacles))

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
                         fatrop: bool = True, library: bool = False,
                         catch_rate_rad_s: float | None = None) -> Solution:
        """Solve from exactly ``start`` with the warm (or cold) solver options, no fallback.

        Given a plan's ``initial`` and ``warm_started``, this repeats its solve step for
        step: the offline replay uses it so that its verdict does not depend on which warm
        start a busy node happened to have. ``update``: the warm options with the iteration
        cap of an update spliced into a plan in force (``update_max_iter``). ``fallback``:
        when fatrop fails, solve again with IPOPT; without it, fatrop's failure is returned.
        ``fatrop=False``: IPOPT only, even for an update that fatrop would solve.
        ``library``: ``start`` is a mapped plan, as :meth:`solve` takes it (with ``warm``,
        its multipliers start the SQP under ``nlp_solver: sqp``). ``catch_rate_rad_s``: a
        soft catch's last node's joint rates bounded by this (rad/s), not the config's.
        """
        bounds = validate_request(self.model, self.config, request)
        fitted = self.nlp.fit_start(start)
        if fitted is None:
            raise ConfigurationError(
                f"a start of {start.w.size} variables and {start.lam_g.size} constraints does "
                f"not fit this NLP ({self.nlp.n_w} and {self.nlp.n_g}): it was recorded with "
                "another structure (segments, scheme or collision)")
        return replace(self._solve_from(request, bounds, fitted, warm, update, fallback,
                                        fatrop, library=library, catch_rate=catch_rate_rad_s),
                       start="library" if library else "warm" if warm else "cold")

    def _solve_from(self, request: InterceptRequest, tf_bounds: tuple[float, float],
                    start: WarmStart, warm_started: bool, update: bool = False,
                    fallback: bool = True, fatrop: bool = True, solver=None,
                    newton: bool = False, library: bool = False,
                    sqp_max_iter: int | None = None,
                    catch_rate: float | None = None) -> Solution:
        # Without multipliers a warm start is primal only: IPOPT's default barrier start.
        dual = warm_started and bool(np.any(start.lam_g) or np.any(start.lam_w))
        # A capped solver given is IPOPT's, by design (solve_capped).
        capped = solver is not None
        if not capped:
            solver = ((self.solvers.ipopt_update if update else self.solvers.ipopt_warm) if dual
                      else self.solvers.ipopt_cold)
        else:
            fatrop = False
        p = self.parameter_vector(request)
        lbw, ubw = self.nlp.bounds(tf_bounds, self.config.torque_limit_nm,
                                   self.config.velocity_limit_rad_s,
                                   elbow_bounds(self.model, self.config.terminal,
                                                request.start_state[4],
                                                self.config.self_clearance_m),
                                   catch_rate if catch_rate is not None
                                   else self.config.catch_rate_limit_rad_s)
        w0 = np.clip(start.w, lbw, ubw)
        spent = 0.0
        if update:
            self._build_updates()
        # Updates are checked by the fast fixed-step integration (see _build_updates).
        check = self.solvers.update_check if update else None
        fatrop_update = update and dual and fatrop and self.solvers.fatrop_update is not None
        iterate = fatrop_update and self.config.update_iterations > 0
        if newton and dual and not update and self.solvers.newton is not None:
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
        if fatrop_update and self.solvers.newton is not None:
            # Regularised steps converge linearly: only where a checked iterate may be sent.
            tried = time.perf_counter()
            run = self._run_newton(w0, p, lbw, ubw, start, update_cap(self.config),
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
        if self.solvers.sqp and not update and (not dual or library or request.obstacles):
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
                run = run_sqp(self.solvers.kernels, self.solvers.gap, self.nlp, self.config,
                              w0, p, lbw, ubw, start if dual else None, cap,
                              len(request.obstacles), grow)
                if run is not None:
                    done = self._finish(request, *run, warm_started, p, lbw, ubw, tf_bounds,
                                        start, check)
                    if done.succeeded:
                        return replace(done, solve_time_s=done.solve_time_s + spent)
                    LOG.debug("the SQP's plan is %s", done.status)
                spent += run[2] if run is not None else time.perf_counter() - tried
        if fatrop_update or (self.solvers.fatrop_all and not capped):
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
        result, stats, elapsed = run_ipopt(solver, self.nlp, w0, p, lbw, ubw, start)
        return self._finish(request, result, stats, elapsed + spent, warm_started, p, lbw,
                            ubw, tf_bounds, start, check)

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
        if self.solvers.gap is None or self.solvers.fatrop_update is None:
            raise ConfigurationError("real-time iterations need the gap-closing form for "
                                     "updates (update_solver: newton or fatrop, implicit "
                                     "dynamics)")
        solver = self.solvers.rti_fatrop(self.config, iterations)
        bounds = validate_request(self.model, self.config, request)
        p = self.parameter_vector(request)
        lbw, ubw = self.nlp.bounds(bounds, self.config.torque_limit_nm,
                                   self.config.velocity_limit_rad_s,
                                   elbow_bounds(self.model, self.config.terminal,
                                                request.start_state[4],
                                                self.config.self_clearance_m),
                                   self.config.catch_rate_limit_rad_s)
        w0 = np.clip(start.w, lbw, ubw)
        run = (self._run_newton(w0, p, lbw, ubw, start, iterations,
                                obstacles=len(request.obstacles))
               if self.solvers.newton is not None else None)
        if run is None:
            run = self._run_fatrop(w0, p, lbw, ubw, True, solver=solver, max_iter=iterations)
        result, stats, spent = run
        return replace(self._finish(request, result, stats, spent, True, p, lbw, ubw, bounds,
                                    start, self.solvers.update_check, accept_iterate=True),
                       start="warm")

    # -- backends ------------------------------------------------------------------------

    def _run_newton(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
                    start: WarmStart, max_iter: int, regularise: bool = True,
                    obstacles: int = 0) -> tuple[dict, dict, float] | None:
        """Our Newton steps from ``start`` (:func:`.newton.run_newton`)."""
        return run_newton(self.solvers.newton, self.solvers.gap, self.nlp, self.config, w0, p,
                          lbw, ubw, start, max_iter, regularise, obstacles)

    def _run_fatrop(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
                    warm: bool, update: bool = False, solver=None,
                    max_iter: int | None = None) -> tuple[dict, dict, float]:
        """Solve the gap-closing form by fatrop; the result comes back in the planner's layout."""
        if max_iter is None:
            max_iter = update_cap(self.config) if update else None
        if solver is None:
            solver = (self.solvers.fatrop_update if update else
                      self.solvers.fatrop_warm if warm else self.solvers.fatrop_cold)
        return run_fatrop(self.solvers.gap, self.config, solver, w0, p, lbw, ubw, warm, max_iter)

    def _finish(self, request, result, stats, elapsed, warm_started, p, lbw, ubw,
                tf_bounds, start: WarmStart, simulator: OpenLoopSimulator | None = None,
                accept_iterate: bool = False) -> Solution:
        """Return the verdict on a backend's result (:func:`.verdict.verdict`).

        A solved plan becomes the next warm start.
        """
        sol = verdict(self.nlp, self.model, self.config, request, result, stats, elapsed,
                      warm_started, p, lbw, ubw, tf_bounds, start,
                      simulator if simulator is not None else self.simulator, accept_iterate)
        if sol.status == "solved":
            self._last = sol.warm_start
        return sol
