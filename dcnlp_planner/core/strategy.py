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

"""The global strategy: the least-energy catch around obstacles, without being asked.

A single cold solve with an obstacle in the arm's direct path often ends in a poor basin
(or none): measured on the issue's case, J = 1.2e6 and a 2.6 m open-loop miss, where the
best of 32 starts is J = 127. What finds the good basin is the catch posture: joint 1 has
two solutions for a ball (symmetric about its azimuth), and the elbow two. So, for each
of the four postures, :func:`solve_global`

1. solves the request *without* its obstacles from a cold guess ending in that posture
   (cheap and reliable). Measured: the same plans from a coarse twin (n = 30, resampled)
   led the next step into other, 2-10x dearer basins on two of six scenarios;
2. solves the request with its obstacles from that plan (a one-step continuation in the
   obstacles, primal start with IPOPT's cold options: the warm options' small barrier
   stalls when constraints become active), cheapest free plan first;

then the plain cold guess, and, only when nothing converged, a direct cold solve from each
other posture, and, past the budget too, the planner's own cold solve to its full limits.
It keeps the best plan (solved before inaccurate before failed, then the lower J) and the
distinct minima it met. Each candidate
is capped at :data:`CANDIDATE_MAX_ITER` iterations: a basin that has not converged by then
is not the cheap one, and a failing solve would otherwise take 5 s. A capped candidate that
is feasible and cheaper than every solved plan is let finish. There is no time budget by
default (:data:`DEFAULT_BUDGET_S`), so the answer does not depend on the machine's speed
and never ends worse than the single solve. A budget given bounds the fallback only (the
direct solves from the other postures when nothing converged): the postures, the plain
cold guess, that finish and the full-limits fallback run whatever it is.

A request without obstacles has a choice of posture too, and the plain cold guess's own is
often not the cheapest: on 13 random reachable drops it missed the least-energy catch on
11, by 1.04-22x in J (J = 52.2 where 2.35 was there). For such a request each posture is
solved and the best kept. With a coarse twin (``screen``) the four are solved there and
only the best, when it is not the plain cold guess's own, is solved again at full n from
its resampled plan, beside the plain cold guess at full n; if nothing succeeds, the single
solve to its full limits follows.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
import time

import numpy as np

from dcnlp_planner.core.guess import catch_posture, shifted_guess
from dcnlp_planner.core.problem import InterceptRequest, validate_request

#: Iteration caps: a candidate with the obstacles at the planner's n (the good basins took
#: 15-31 iterations on the generated scenarios; a failing candidate costs its whole cap,
#: 8-16 ms an iteration at n = 100), an obstacle-free plan, and the finish of a promising
#: candidate.
CANDIDATE_MAX_ITER = 40
DIRECT_MAX_ITER = 150
FREE_MAX_ITER = 150
FINISH_MAX_ITER = 100
#: A candidate that stopped on its cap is promising when its constraints hold this well
#: (rad, m, m^2 by row) and its J is below every solved plan's.
PROMISING_VIOLATION = 1e-3
#: n of the coarse twin that ranks an obstacle-free request's postures. Its ranking agreed
#: with n = 100's on 14 of 14 random drops (n = 20: 13). On the quality bench's 20 drops
#: (``--classes none``) the screened default reached 16 within 5 % of the reference in
#: 0.43 s (median), the four postures at n = 100 12 in 0.76 s.
SCREEN_SEGMENTS = 30
#: Iteration caps on the twin and of the refinement at full n. Good postures converged in
#: 14-50 iterations on the twin and refined in 7-11; a failing one ran to 150 (0.7-0.9 s)
#: at a default map's edge.
SCREEN_MAX_ITER = 60
REFINE_MAX_ITER = 40
#: Default time budget (s) of :func:`solve_global`: none. Every candidate is capped in
#: iterations, which bounds the work on any machine; a time budget (no fallback candidate
#: starts after it) makes the answer depend on the machine's speed. Measured on a scenario
#: (two-17) on a machine 1.8x slower than the day before: the 4 s default skipped the
#: fallback's direct solves (one converges in 0.7 s, at the reference's J), and the
#: full-limits solve that runs in their place ended unsolved after 10 s.
DEFAULT_BUDGET_S = math.inf
#: Two solutions are one local minimum when J agrees to this relative amount, t_f to
#: TF_TOL_S and every final joint angle to Q_TOL_RAD.
COST_RTOL = 1e-5
TF_TOL_S = 1e-4
Q_TOL_RAD = 1e-3


@dataclass(frozen=True)
class LocalMinimum:
    """One distinct local minimum: its J, t_f (s), final angles (rad) and how often found."""

    cost: float
    tf_s: float
    final_q: tuple[float, float, float]
    found: int
    first_start: int

    def to_dict(self) -> dict:
        """Return the JSON form of ``local_minima`` (angles in degrees)."""
        return {"cost": self.cost, "tf": self.tf_s,
                "final_q_deg": [float(np.degrees(v)) for v in self.final_q],
                "found": self.found, "first_start": self.first_start}


def distinct_minima(rows) -> list[LocalMinimum]:
    """Group solved ``(status, J, t_f, final q)`` rows into distinct minima, cheapest first."""
    minima: list[LocalMinimum] = []
    for i, (status, cost, tf, qf) in enumerate(rows):
        if status != "solved":
            continue
        for j, m in enumerate(minima):
            if _one_minimum(cost, tf, qf, m.cost, m.tf_s, m.final_q):
                minima[j] = LocalMinimum(m.cost, m.tf_s, m.final_q, m.found + 1, m.first_start)
                break
        else:
            minima.append(LocalMinimum(cost, tf, tuple(float(v) for v in qf), 1, i))
    minima.sort(key=lambda m: m.cost)
    return minima


@dataclass(frozen=True)
class Candidate:
    """What one candidate of the strategy gave."""

    name: str
    status: str
    cost: float
    tf_s: float
    seconds: float
    iterations: int

    @classmethod
    def of(cls, name: str, sol, extra_s: float = 0.0) -> Candidate:
        """Return what solution ``sol`` gave, ``extra_s`` (s) added to its time."""
        return cls(name, sol.status, float(sol.cost), float(sol.tf_s),
                   float(sol.solve_time_s) + extra_s, int(sol.iterations))

    def to_dict(self) -> dict:
        """Return the JSON form (``strategy.candidates`` of ``solve --json``)."""
        return {"name": self.name, "status": self.status,
                "cost": self.cost if math.isfinite(self.cost) else None, "tf": self.tf_s,
                "seconds": self.seconds, "iterations": self.iterations}


@dataclass(frozen=True)
class GlobalResult:
    """The strategy's plan, its candidates, the distinct minima and the time it took (s)."""

    best: object
    candidates: tuple[Candidate, ...]
    minima: tuple[LocalMinimum, ...]
    seconds: float
    budget_s: float
    skipped: int
    #: Every candidate's plan, in the order they ran (a soft catch ranks them whole, with
    #: their stops: :func:`dcnlp_planner.core.stop.best_catch`).
    plans: tuple = ()

    def to_dict(self) -> dict:
        """Return the JSON form (``strategy`` of ``solve --json``)."""
        # JSON has no infinity: no budget is null.
        budget = self.budget_s if math.isfinite(self.budget_s) else None
        return {"name": "global", "seconds": self.seconds, "budget_s": budget,
                "skipped_candidates": self.skipped,
                "candidates": [c.to_dict() for c in self.candidates]}


#: The four catch postures: (joint-1 branch farther from the start, elbow sign or None for
#: the nearer one).
POSTURES = ((False, None), (True, 1), (True, -1), (False, "other"))


def _rank(sol) -> int:
    return 0 if sol.succeeded else 1 if sol.converged else 2


def solve_global(planner, request: InterceptRequest, budget_s: float = DEFAULT_BUDGET_S,
                 screen=None, plain: bool = True) -> GlobalResult:
    """Plan ``request`` with the global strategy (module docstring) within ``budget_s``.

    Invalid requests raise the package's errors before any solve, as
    :meth:`InterceptPlanner.solve` does. Every candidate with the obstacles is capped at
    :data:`CANDIDATE_MAX_ITER` iterations (the plain cold guess :data:`DIRECT_MAX_ITER`).
    The postures and the plain cold guess always run, so the answer does not depend on the
    machine's speed; the budget bounds only the fallback when none of them converged.
    ``screen`` (:func:`screening_planner`) ranks an obstacle-free request's postures on a
    coarse twin; it is not used with obstacles. ``plain=False`` drops, with a twin, the
    plain cold guess at full n (a map's point has its neighbour's plan as a full-n
    candidate already); the twin's pick is then refined whichever posture it is.
    """
    began = time.perf_counter()
    bounds = validate_request(planner.model, planner.config, request)
    if not request.obstacles:
        return _solve_free(planner, request, bounds, budget_s, screen, began, plain)
    free = replace(request, obstacles=())
    free_bounds = validate_request(planner.model, planner.config, free)
    postures = catch_postures(planner, request, bounds)
    plans, candidates = [], []
    skipped = 0

    def run(name, start, cap, extra_s=0.0):
        sol = planner.solve_capped(request, start, cap)
        plans.append(sol)
        candidates.append(Candidate.of(name, sol, extra_s))
        return sol

    # Phase 1: the obstacle-free plan of each posture (distinct ones only).
    starts = []
    for far, elbow, label in postures:
        guess = planner.cold_guess(free, free_bounds, elbow=elbow, far_branch=far)
        sol = planner.solve_capped(free, guess, FREE_MAX_ITER)
        if sol.succeeded and not any(_same(sol, other) for other, _, _ in starts):
            starts.append((sol, label, sol.solve_time_s))
    # Phase 2: each free plan, cheapest first, continued into the obstacles; then the plain
    # cold guess. Phase 3, only when none of those converged: a direct cold solve from each
    # other posture, then the planner's own cold solve to its full limits.
    jobs = [(f"free then obstacles, {label}", start.warm_start, spent)
            for start, label, spent in sorted(starts, key=lambda t: t[0].cost)]
    jobs.append(("direct, default guess", planner.cold_guess(request, bounds), 0.0))
    primary = len(jobs)
    for far, elbow, label in postures[1:]:
        jobs.append((f"direct, {label}", planner.cold_guess(
            request, bounds, elbow=elbow, far_branch=far), 0.0))
    for k, (name, guess, spent) in enumerate(jobs):
        fallback_only = k >= primary and any(p.succeeded for p in plans)
        # The budget bounds the fallback only: the postures' continuations and the plain
        # cold guess run whatever it is, so the answer does not depend on how fast the
        # machine is (on one 3x slower, a 4 s budget cut two of the four postures, and
        # the case ended unsolved), and never worse than the single solve's.
        over = time.perf_counter() - began >= budget_s and k >= primary
        if plans and (fallback_only or over):
            skipped += 1
            continue
        # The plain cold guess, last, gets the longer cap: it is the single solve this
        # strategy replaces, and on 6 of 20 generated scenarios it converged (in up to 120
        # iterations) to the reference's J. First, it spent the budget the winning
        # continuation of the case needed.
        run(name, guess, DIRECT_MAX_ITER if k == primary - 1 else CANDIDATE_MAX_ITER, spent)
    # A candidate stopped by its cap but feasible and cheaper than every solved plan was on
    # its way into a better basin: let it finish.
    solved = min((p.cost for p in plans if p.succeeded), default=math.inf)
    going = [p for p in plans if not p.converged and p.cost < solved
             and p.max_constraint_violation <= PROMISING_VIOLATION]
    if going:
        # Also past the budget: measured, such a candidate at J = 64 was 5 % from the
        # reference when the budget ran out, and the fallback below found nothing.
        run("continued", min(going, key=lambda p: p.cost).warm_start, FINISH_MAX_ITER)
    return _finish(planner, request, began, budget_s, plans, candidates, skipped)


def screening_planner(planner):
    """Return a coarse twin of ``planner`` (n = :data:`SCREEN_SEGMENTS`), or None.

    None when ``planner`` is that coarse already. The twin shares the model and every
    setting but n; with its derivatives cached it builds in about 0.1 s.
    """
    from dcnlp_planner.core.solver import InterceptPlanner
    if planner.config.segments <= SCREEN_SEGMENTS:
        return None
    # Unverified: the twin only ranks the postures by J; the refined plan at full n gets
    # the open-loop check, which cost 10-20 ms of each twin solve's 30-60.
    return InterceptPlanner(replace(planner.config, segments=SCREEN_SEGMENTS), planner.model,
                            verify=False)


def _solve_free(planner, request: InterceptRequest, bounds: tuple[float, float],
                budget_s: float, screen, began: float, plain: bool = True) -> GlobalResult:
    """Without obstacles: the best posture, ranked on ``screen`` when given (module doc)."""
    plans, candidates, skipped = [], [], 0

    def record(name, sol):
        candidates.append(Candidate.of(name, sol))

    def postures_on(p, tag, cap):
        out = []
        # The twin shares every setting but n, so the request's t_f bounds hold for it.
        # All four whatever the budget (see solve_global): they are the strategy.
        for far, elbow, label in catch_postures(p, request, bounds):
            sol = p.solve_capped(request, p.cold_guess(request, bounds, elbow=elbow,
                                                       far_branch=far), cap)
            record(tag + label, sol)
            out.append(sol)
        return out

    if screen is None:
        plans += postures_on(planner, "", FREE_MAX_ITER)
    else:
        coarse = postures_on(screen, f"screen n = {screen.config.segments}, ",
                             SCREEN_MAX_ITER)
        converged = [c for c in coarse if c.converged]
        best = min(converged, key=lambda c: (_rank(c), c.cost)) if converged else None
        if best is not None and (best is not coarse[0] or not plain):
            guess = shifted_guess(planner.nlp, best, 0.0, duals=False)
            sol = planner.solve_capped(request, guess, REFINE_MAX_ITER)
            record("refined from the screen's best", sol)
            plans.append(sol)
        # The plain cold guess at full n always: the strategy must not end worse than the
        # single solve it replaces. When the screen picks that posture, it is the whole
        # answer: refining the twin's plan of it ended 4-10 % above the single solve on 2
        # of 20 drops (a neighbouring minimum).
        if plain:
            sol = planner.solve_capped(request, planner.cold_guess(request, bounds),
                                       DIRECT_MAX_ITER)
            record("direct, default guess", sol)
            plans.append(sol)
    return _finish(planner, request, began, budget_s, plans, candidates, skipped)


def _finish(planner, request: InterceptRequest, began: float, budget_s: float, plans: list,
            candidates: list, skipped: int) -> GlobalResult:
    """Keep the best plan; with none solved, first the planner's cold solve to its limits."""
    if not any(p.succeeded for p in plans):
        # Whatever the budget: the strategy must never end worse than the
        # single solve it replaces (measured: one of 20 scenarios converged only after 150
        # iterations).
        sol = planner.solve(request, warm=False, library=False)
        plans.append(sol)
        candidates.append(Candidate.of("direct, full limits", sol))
    best = min(plans, key=lambda s: (_rank(s), s.cost))
    minima = distinct_minima([(s.status, s.cost, s.tf_s, tuple(s.q[-1])) for s in plans])
    seconds = time.perf_counter() - began
    best = replace(best, solve_time_s=seconds)
    return GlobalResult(best, tuple(candidates), tuple(minima), seconds, budget_s, skipped,
                        tuple(plans))


def catch_postures(planner, request: InterceptRequest,
                   bounds: tuple[float, float]) -> list[tuple[bool, int, str]]:
    """Return the four catch postures of ``request``: (far joint-1 branch, elbow, label).

    The first is the plain cold guess's own posture (the one nearer the start).
    """
    q0 = np.asarray(request.start_state)[0::2]
    default_elbow = _nearer_elbow(planner, request, bounds, q0)
    postures = []
    for far, elbow in POSTURES:
        e = (default_elbow if elbow is None else -default_elbow if elbow == "other"
             else elbow)
        postures.append((far, e, f"{'far' if far else 'near'} joint 1, elbow {e:+d}"))
    return postures


def _same(a, b) -> bool:
    return _one_minimum(b.cost, b.tf_s, b.q[-1], a.cost, a.tf_s, a.q[-1])


def _one_minimum(cost, tf_s, final_q, other_cost, other_tf_s, other_final_q) -> bool:
    """Whether two solutions are one local minimum (COST_RTOL, TF_TOL_S, Q_TOL_RAD)."""
    return bool(abs(other_cost - cost) <= COST_RTOL * abs(cost)
                and abs(other_tf_s - tf_s) <= TF_TOL_S
                and max(abs(a - b) for a, b in zip(other_final_q, final_q)) <= Q_TOL_RAD)


def _nearer_elbow(planner, request, bounds, q0) -> int:
    """Return the elbow sign of the cold guess's own posture (the one nearer the start)."""
    tf = bounds[0] + 0.95 * (bounds[1] - bounds[0])
    ball = request.release.position_at(tf, request.gravity_m_s2)
    return catch_posture(planner.model, q0, ball)[1]
