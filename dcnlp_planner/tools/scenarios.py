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

"""``dcnlp quality-bench``: obstacle scenarios of our own, a brute-force reference, and the score.

**The scenarios** (:func:`generate`, seeded). A ball is dropped at rest from x 0.9-1.6 m,
y -0.6-0.8 m, z -0.3-0.5 m (in front of the arm; the paper's drop is one such). Its
obstacle-free plan is solved, and each sphere (radius 0.15-0.35 m) is centred on a point of
that plan's arm (joint 2, joint 3, the end effector, or the middle of link 2 or 3) at a
random 30-85 % of its duration, moved by up to 0.1 m: it sits in the unobstructed path,
where it matters. A scenario is kept only if its request is valid (the start configuration
clear by 5 cm, some catch point outside the spheres) and the unobstructed plan collides.
Class ``one`` has one sphere, ``two`` two (at different times of the path). Class ``none``
(``--classes none``) is the drop alone: the obstacle-free catch, where the choice of posture
decides J as well.

**The reference** of each scenario is brute force: ``--starts`` (32 by default) diverse cold
guesses (:func:`dcnlp_planner.tools.multistart.guess_parameters`: both joint-1 branches and
both elbows, random t_f inside the reach window, random joint bumps), each solved to
convergence, the best J kept. It knows nothing of the strategy's continuation.

**The score**: the default ``dcnlp solve`` (the global strategy when there are obstacles)
succeeds on a scenario when its plan is "solved" with J within 5 % of the reference (or
below it). The obstacle-free cold solve of the same balls, timed in the same run, is the
baseline of the time target (median with obstacles <= 10 x).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
import time

import numpy as np

from dcnlp_planner.core.problem import (arm_clearances, InterceptRequest, Sphere, TargetRelease,
                                        validate_request)
from dcnlp_planner.core.verification import min_clearance_along
from dcnlp_planner.errors import InvalidInputError
from dcnlp_planner.tools.summary import distribution

#: A default solve "reaches" the reference when its J is at most this much above it.
J_TOLERANCE = 0.05
#: The default classes (the obstacle bench); :data:`ALL_CLASSES` adds the drop alone.
CLASSES = ("one", "two")
ALL_CLASSES = ("none", "one", "two")


@dataclass(frozen=True)
class Scenario:
    """One generated request and where it came from."""

    name: str
    kind: str
    request: InterceptRequest
    free_cost: float

    def to_dict(self) -> dict:
        """Return the JSON form: the release and the spheres, enough to run it again."""
        r = self.request
        return {"name": self.name, "kind": self.kind,
                "release": list(r.release.position_m), "velocity": list(r.release.velocity_m_s),
                "obstacles": [[*o.center_m, o.radius_m] for o in r.obstacles],
                "free_cost": self.free_cost}


def _body_points(model, q) -> list[np.ndarray]:
    pts = model.points(q)
    return [pts[0], pts[1], pts[2], 0.5 * (pts[0] + pts[1]), 0.5 * (pts[1] + pts[2])]


def generate(planner, count: int, seed: int = 0, kinds=CLASSES) -> list[Scenario]:
    """Return ``count`` scenarios, alternating ``kinds``; deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    clearance = planner.config.clearance_m
    out: list[Scenario] = []
    attempts = 0
    while len(out) < count:
        attempts += 1
        if attempts > 50 * count:
            raise RuntimeError("could not place obstacles for the scenarios: widen the ranges")
        kind = kinds[len(out) % len(kinds)]
        release = TargetRelease((float(rng.uniform(0.9, 1.6)), float(rng.uniform(-0.6, 0.8)),
                                 float(rng.uniform(-0.3, 0.5))))
        free = InterceptRequest(release)
        try:
            plan = planner.solve(free, warm=False, library=False)
        except InvalidInputError:
            continue
        if not plan.succeeded:
            continue
        if kind == "none":
            out.append(Scenario(f"{kind}-{len(out)}", kind, free, float(plan.cost)))
            continue
        spheres = []
        fractions = sorted(rng.uniform(0.3, 0.85, size=1 if kind == "one" else 2))
        for fraction in fractions:
            k = int(round(fraction * plan.segments))
            point = _body_points(planner.model, plan.q[k])[int(rng.integers(5))]
            center = point + rng.uniform(-0.1, 0.1, size=3)
            spheres.append(Sphere(tuple(float(c) for c in center),
                                  float(rng.uniform(0.15, 0.35))))
        request = replace(free, obstacles=tuple(spheres))
        q0 = np.asarray(request.start_state)[0::2]
        if np.min(arm_clearances(planner.model, q0, spheres, planner.config.collision)) < (
                clearance + 0.05):
            continue
        try:
            validate_request(planner.model, planner.config, request)
        except InvalidInputError:
            continue
        path = np.column_stack([plan.q[:, 0], plan.qd[:, 0], plan.q[:, 1], plan.qd[:, 1],
                                plan.q[:, 2], plan.qd[:, 2]])
        if min(min_clearance_along(planner.model, path, spheres,
                                   planner.config.collision)) >= clearance:
            continue
        out.append(Scenario(f"{kind}-{len(out)}", kind, request, float(plan.cost)))
    return out


def reference(planner, scenario: Scenario, starts: int, seed: int, jobs: int):
    """Brute force: the best of ``starts`` multistart guesses (see the module docstring)."""
    from dcnlp_planner.tools.multistart import multistart
    planner.reset()
    began = time.perf_counter()
    best, minima, _ = multistart(planner, scenario.request, starts, seed, jobs)
    return best, minima, time.perf_counter() - began


def run_bench(planner, count: int, seed: int, starts: int, jobs: int, budget_s: float,
              progress=None, kinds=CLASSES, obstacle_planner=None) -> dict:
    """Generate, solve by default and by brute force, and score (``quality-bench --json``).

    ``obstacle_planner`` (``planner``'s twin with another NLP solver) runs the default
    strategy of the scenarios with spheres, as ``dcnlp solve`` does; ``planner`` does all
    the rest (the obstacle-free solve, the single solve, the reference).
    """
    from dcnlp_planner.core.strategy import screening_planner, solve_global
    scenarios = generate(planner, count, seed, kinds)
    # As dcnlp solve does: the coarse twin ranks the postures of a request without spheres.
    screen = screening_planner(planner) if "none" in kinds else None
    rows = []
    for i, sc in enumerate(scenarios):
        free = replace(sc.request, obstacles=())
        planner.reset()
        free_sol = planner.solve(free, warm=False, library=False)
        planner.reset()
        single = planner.solve(sc.request, warm=False, library=False)
        strategist = (obstacle_planner if obstacle_planner is not None and sc.request.obstacles
                      else planner)
        strategist.reset()
        result = solve_global(strategist, sc.request, budget_s, screen)
        ref, minima, ref_s = reference(planner, sc, starts, seed, jobs)
        ref_cost = min(ref.cost if ref.succeeded else math.inf,
                       result.best.cost if result.best.succeeded else math.inf)
        row = {**sc.to_dict(),
               "free_s": free_sol.solve_time_s,
               "single": {"status": single.status, "cost": single.cost,
                          "seconds": single.solve_time_s,
                          "intercept_error_m": single.intercept_error_m},
               "default": {"status": result.best.status, "cost": result.best.cost,
                           "seconds": result.seconds, "minima": len(result.minima),
                           "intercept_error_m": result.best.intercept_error_m},
               "reference": {"status": ref.status, "cost": ref.cost, "seconds": ref_s,
                             "minima": len(minima), "starts": starts},
               "best_known_cost": ref_cost}
        for key in ("single", "default"):
            r = row[key]
            r["ratio"] = (r["cost"] / ref.cost if ref.succeeded and r["status"] == "solved"
                          else math.inf)
            r["reached"] = bool(r["status"] == "solved" and ref.succeeded
                                and r["cost"] <= (1 + J_TOLERANCE) * ref.cost)
        rows.append(row)
        if progress is not None:
            progress(i + 1, len(scenarios), row)
    return summarize(rows, seed, starts, budget_s)


def summarize(rows: list[dict], seed: int, starts: int, budget_s: float) -> dict:
    """Return the quality table (docs/solver.md): per class and in all, success, J, time."""
    table = {}
    free_median = float(np.median([r["free_s"] for r in rows])) if rows else math.nan
    for kind in (*ALL_CLASSES, "all"):
        sel = [r for r in rows if kind == "all" or r["kind"] == kind]
        if not sel:
            continue
        entry = {"scenarios": len(sel)}
        for key in ("default", "single"):
            entry[key] = {
                "reached": sum(r[key]["reached"] for r in sel),
                "rate": sum(r[key]["reached"] for r in sel) / len(sel),
                "solved": sum(r[key]["status"] == "solved" for r in sel),
                "ratio": distribution([r[key]["ratio"] for r in sel]),
                "seconds": distribution([r[key]["seconds"] for r in sel]),
            }
        entry["reference_seconds"] = distribution([r["reference"]["seconds"] for r in sel])
        table[kind] = entry
    default_median = table["all"]["default"]["seconds"].get("median", math.nan) if rows else 0
    return {"seed": seed, "starts": starts,
            "budget_s": budget_s if math.isfinite(budget_s) else None,
            "j_tolerance": J_TOLERANCE, "free_cold_median_s": free_median,
            "default_over_free": default_median / free_median if rows else math.nan,
            "table": table, "rows": rows}
