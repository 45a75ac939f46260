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

"""Multistart: many diverse cold guesses, the best plan, and the distinct local minima.

Guesses are deterministic for a seed: guess 0 is the planner's own cold guess; guess i > 0
alternates the IK elbow branch and, every second pair, joint 1's branch, draws the guessed
t_f inside the reach window and adds a random ``bump sin(pi t / t_f)`` (rad) to each
joint. Each guess is solved independently, so ``jobs > 1`` (worker processes) gives exactly
the serial results.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np

from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, validate_request
from dcnlp_planner.core.solver import InterceptPlanner, Solution
from dcnlp_planner.core.strategy import distinct_minima, LocalMinimum


def guess_parameters(starts: int, seed: int) -> list[dict]:
    """Return the deterministic recipe of each start (kwargs of ``cold_guess``)."""
    rng = np.random.default_rng(seed)
    out = [{}]
    for i in range(1, starts):
        out.append({"elbow": 1 if i % 2 else -1, "tf_fraction": float(rng.uniform(0.3, 0.99)),
                    "bump_rad": rng.normal(0.0, 0.6, size=3).tolist(),
                    "far_branch": bool((i // 2) % 2)})
    return out


def _solve_one(planner: InterceptPlanner, request: InterceptRequest, recipe: dict) -> Solution:
    bounds = validate_request(planner.model, planner.config, request)
    guess = planner.cold_guess(request, bounds, **recipe)
    # From the guess's primal point as a cold start (its multipliers are zero).
    return planner.solve_from_start(request, planner.nlp.zero_multipliers(guess.w), warm=False)


_WORKER: dict = {}


def _init_worker(config: PlannerConfig) -> None:
    _WORKER["planner"] = InterceptPlanner(config)


def _worker_task(args) -> tuple:
    request, recipe = args
    sol = _solve_one(_WORKER["planner"], request, recipe)
    return sol.status, sol.cost, sol.tf_s, tuple(sol.q[-1]), sol.intercept_error_m


def multistart(planner: InterceptPlanner, request: InterceptRequest, starts: int,
               seed: int = 0, jobs: int = 1) -> tuple[Solution, list[LocalMinimum], list[tuple]]:
    """Solve ``request`` from ``starts`` guesses; return (best, distinct minima, per start).

    The per-start rows are ``(status, J, t_f, final q, intercept error)``.
    """
    recipes = guess_parameters(starts, seed)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker,
                                 initargs=(planner.config,)) as pool:
            rows = list(pool.map(_worker_task, [(request, r) for r in recipes]))
    else:
        rows = []
        for r in recipes:
            sol = _solve_one(planner, request, r)
            rows.append((sol.status, sol.cost, sol.tf_s, tuple(sol.q[-1]),
                         sol.intercept_error_m))
    minima = distinct_minima([row[:4] for row in rows])
    best_index = minima[0].first_start if minima else 0
    best = _solve_one(planner, request, recipes[best_index])
    return best, minima, rows
