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

"""The global strategy around obstacles, the status rule, generated scenarios, refusals."""

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import (arm_clearances, InterceptRequest, PlannerConfig, Sphere,
                                        TargetRelease, validate_request)
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.strategy import screening_planner, solve_global
from dcnlp_planner.errors import ObstacleConflictError
from dcnlp_planner.tools.multistart import multistart
from dcnlp_planner.tools.scenarios import generate

#: The issue's cases: one sphere in the direct path, and two. Their brute-force references
#: (32 starts of our multistart, and the issue's own 12-start reference) are J = 127.2 and
#: J = 139.8 or below; a single cold solve ends at J ~ 1e6 with a 2.6 m open-loop miss.
ONE = ("1.0", "-0.3", "-0.9", "0.35")
TWO = (("1.0", "-0.3", "-0.9", "0.3"), ("1.6", "0.2", "-0.5", "0.25"))


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "dcnlp_planner", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("obstacles, reference", [((ONE,), 127.2), (TWO, 139.8)])
def test_default_solve_finds_the_good_basin_around_obstacles(obstacles, reference):
    args = [a for o in obstacles for a in ("--obstacle", *o)]
    proc = run("solve", "--json", "--catch", "intercept", "--clearance", "0.02", "--release",
               "1.0", "0.5", "0.0", *args)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["status"] == "solved" and doc["strategy"]["name"] == "global"
    assert doc["cost"] <= 1.05 * reference
    # Clearance is enforced at the collocation points; between them the executed arm may
    # pass a fraction of a millimetre closer.
    assert doc["intercept_error_m"] <= 0.01 and doc["min_clearance_m"] >= 0.02 - 1e-3
    # The distinct minima it met are listed, cheapest first, the plan's own among them.
    costs = [m["cost"] for m in doc["local_minima"]]
    assert costs == sorted(costs) and costs[0] == pytest.approx(doc["cost"], rel=1e-9)
    assert all({"cost", "tf", "final_q_deg", "found"} <= m.keys() for m in doc["local_minima"])
    assert len(doc["strategy"]["candidates"]) >= 2


def test_with_obstacles_the_default_strategy_runs_on_the_sqp_and_finds_a_cheaper_basin():
    """Generated scenario one-4 of seed 1: by IPOPT the strategy ends at J = 25.57.

    Its best-known J, 0.895, is the 16-start reference's, which the strategy reaches when
    its candidates are solved by our SQP (IPOPT where the SQP gives up), the CLI's default
    with obstacles since 2026-12-20.
    """
    proc = run("solve", "--json", "--catch", "intercept", "--clearance", "0.02", "--release",
               "1.0339267482400403",
               "-0.4858263356910822", "0.3841815794296562", "--obstacle", "0.9592466576176155",
               "-0.6474204064704148", "-0.990703118951984", "0.15141836572063325")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["status"] == "solved" and doc["cost"] <= 1.05 * 0.895, doc["cost"]
    assert doc["nlp_solver"] == "sqp"  # the winning candidate's solver


def test_a_single_solve_that_misses_is_never_called_solved():
    proc = run("solve", "--json", "--strategy", "single", "--clearance", "0.02", "--release",
               "1.0", "0.5", "0.0", "--obstacle", *ONE)
    doc = json.loads(proc.stdout)
    # Whatever the solver reports, the open-loop check decides: a miss is not "solved".
    if doc["status"] == "solved":
        assert proc.returncode == 0 and doc["intercept_error_m"] <= 0.01
    else:
        assert proc.returncode == 1
        # time_limit: its 408 iterations (2.7 s here) pass the 10 s CPU limit on a machine
        # three times slower.
        assert doc["status"] in ("inaccurate", "infeasible", "max_iterations", "time_limit",
                                 "failed")
    assert doc["strategy"]["name"] == "single"


@pytest.fixture(scope="module")
def planner():
    return InterceptPlanner(PlannerConfig(segments=40, max_obstacles=2, clearance_m=0.02))


def test_scenarios_are_seeded_and_put_spheres_in_the_unobstructed_path(planner):
    a = generate(planner, 4, seed=3)
    b = generate(planner, 4, seed=3)
    assert [s.to_dict() for s in a] == [s.to_dict() for s in b]
    assert [s.kind for s in a] == ["one", "two", "one", "two"]
    assert [len(s.request.obstacles) for s in a] == [1, 2, 1, 2]
    for s in a:
        bounds = validate_request(planner.model, planner.config, s.request)
        assert bounds[0] < bounds[1]
        free = planner.solve(InterceptRequest(s.request.release), warm=False, library=False)
        assert free.cost == pytest.approx(s.free_cost, rel=1e-9)
        # The obstacle-free plan collides: the spheres matter.
        clear = [arm_clearances(planner.model, q, s.request.obstacles, "links").min()
                 for q in free.q]
        assert min(clear) < 0.02


def test_strategy_reaches_a_brute_force_reference_on_generated_scenarios(planner):
    for scenario in generate(planner, 2, seed=5):
        planner.reset()
        single = planner.solve(scenario.request, warm=False, library=False)
        result = solve_global(planner, scenario.request)
        reference, _, _ = multistart(planner, scenario.request, 8, seed=0)
        best = result.best
        assert best.succeeded and best.intercept_error_m <= 0.01
        assert best.cost <= 1.05 * reference.cost
        # Never worse than the plain cold solve it replaces.
        if single.succeeded:
            assert best.cost <= single.cost * (1 + 1e-6)
        assert [m.cost for m in result.minima] == sorted(m.cost for m in result.minima)


def test_no_collision_free_catch_is_refused_fast():
    # Joint 1 can reach the ball's vertical line at 0 or 53 deg only, and a sphere sits on
    # joint 2 in each: no catch posture is clear, whatever the time.
    spheres = (Sphere((1.0, 0.0, 0.0), 0.2), Sphere((0.6, 0.8, 0.0), 0.2))
    request = InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), spheres,
                               start_state=(3.14159, 0, 0, 0, 0, 0))
    model, config = ArmModel(), PlannerConfig(max_obstacles=2, clearance_m=0.02)
    began = time.perf_counter()
    with pytest.raises(ObstacleConflictError, match="no collision-free catch"):
        validate_request(model, config, request)
    assert time.perf_counter() - began < 5.0  # a geometric check, not a search
    proc = run("solve", "--start", "3.14159", "0", "0", "0", "0", "0", "--clearance", "0.02",
               "--obstacle", "1", "0", "0", "0.2", "--obstacle", "0.6", "0.8", "0", "0.2")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no collision-free catch" in lines[0]


def test_a_sphere_on_the_ball_path_at_every_catchable_instant_is_refused():
    # The ball falls at x = 1, y = 0.5; the sphere's surface passes 1 cm from that line over
    # the whole reach window, inside the 2 cm clearance.
    spheres = tuple(Sphere((1.3, 0.5, round(float(z), 3)), 0.29)
                    for z in np.arange(-2.1, 0.21, 0.1))
    request = InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), spheres)
    config = PlannerConfig(max_obstacles=len(spheres), clearance_m=0.02)
    with pytest.raises(ObstacleConflictError, match="every reachable intercept point"):
        validate_request(ArmModel(), config, request)


def test_overlapping_spheres_around_the_start_are_refused_in_the_cli():
    proc = run("solve", "--obstacle", "1.0", "0.0", "0.0", "0.3", "--obstacle", "1.3", "0.0",
               "0.0", "0.3")
    assert proc.returncode == 2 and "start configuration" in proc.stderr


def test_without_obstacles_the_default_finds_the_cheaper_catch_posture():
    """The plain cold guess's posture catches (1, -0.3, 0) at J ~ 17; turning joint 1 the
    other way catches it at J ~ 0.8. The strategy keeps the best posture, within 5 % of a
    32-start brute-force reference, and never ends above the single solve."""
    planner = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0))
    request = InterceptRequest(TargetRelease((1.0, -0.3, 0.0)))
    single = planner.solve(request, warm=False, library=False)
    result = solve_global(planner, request)
    reference, _, _ = multistart(planner, request, 32, 0, 1)
    assert single.succeeded and result.best.succeeded and reference.succeeded
    assert result.best.cost <= 1.05 * reference.cost
    assert result.best.cost < 0.2 * single.cost
    # The cheap catch turns joint 1 to its far solution (negative), the single solve's not.
    assert result.best.q[-1][0] < -0.3 < single.q[-1][0]
    assert [c.name for c in result.candidates][0].startswith("near joint 1")
    assert len(result.minima) >= 2 and result.minima[0].cost == pytest.approx(result.best.cost)


def test_the_strategys_answer_does_not_depend_on_its_budget():
    # The budget bounds the fallback only: a slow machine (or a zero budget) gets the same
    # postures, so the same answer. On a machine 3x slower than usual the 4 s default had
    # cut two of the four postures, and its case ended unsolved.
    planner = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0))
    request = InterceptRequest(TargetRelease((1.0, -0.3, 0.0)))
    none, ample = solve_global(planner, request, 0.0), solve_global(planner, request, 60.0)
    assert [c.name for c in none.candidates] == [c.name for c in ample.candidates]
    assert len(none.candidates) == 4 and none.skipped == 0 and none.best.succeeded
    assert none.best.cost == pytest.approx(ample.best.cost, rel=1e-9)


def test_the_default_has_no_time_budget_and_says_so_in_strict_json():
    # A time budget makes the answer depend on the machine (scenario two-17 ended unsolved
    # on a slower one); the iteration caps bound the work instead. JSON has no infinity.
    from dcnlp_planner.core.strategy import DEFAULT_BUDGET_S
    assert DEFAULT_BUDGET_S == math.inf
    proc = run("solve", "--release", "1.0", "0.5", "0.0", "--segments", "30", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout, parse_constant=lambda name: pytest.fail(name))
    assert doc["strategy"]["name"] == "global" and doc["strategy"]["budget_s"] is None
    timed = run("solve", "--release", "1.0", "0.5", "0.0", "--segments", "30", "--budget",
                "2.5", "--json")
    assert json.loads(timed.stdout)["strategy"]["budget_s"] == 2.5


def test_quality_bench_scores_the_drop_alone_and_refuses_unknown_classes():
    proc = run("quality-bench", "--classes", "none", "--scenarios", "2", "--starts", "4",
               "--segments", "40", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout, parse_constant=lambda name: pytest.fail(name))
    assert [r["kind"] for r in doc["rows"]] == ["none", "none"] and doc["budget_s"] is None
    assert all(r["obstacles"] == [] for r in doc["rows"])
    assert set(doc["table"]) == {"none", "all"}
    for r in doc["rows"]:
        # The postures are a superset of the single solve's own: never above it.
        assert r["default"]["cost"] <= r["single"]["cost"] * (1 + 1e-6)
    bad = run("quality-bench", "--classes", "none,three", "--scenarios", "1")
    lines = bad.stderr.strip().splitlines()
    assert bad.returncode == 2 and len(lines) == 1 and "--classes" in lines[0]


def test_a_coarse_twin_ranks_the_postures_and_the_pick_is_refined_at_full_n():
    planner = InterceptPlanner(PlannerConfig(segments=60, max_obstacles=0))
    screen = screening_planner(planner)
    assert screen.config.segments == 30 and screening_planner(screen) is None
    request = InterceptRequest(TargetRelease((1.0, -0.3, 0.0)))
    full = solve_global(planner, request)
    screened = solve_global(planner, request, screen=screen)
    names = [c.name for c in screened.candidates]
    assert sum(n.startswith("screen n = 30") for n in names) == 4
    # The pick (far joint 1) is not the plain guess's posture: refined, and the plain
    # cold guess solved at full n beside it.
    assert names[-2:] == ["refined from the screen's best", "direct, default guess"]
    best = screened.best
    # The full-n plan, verified, in the same basin as the four postures solved at full n.
    assert best.succeeded and best.segments == 60 and best.intercept_error_m <= 0.01
    assert best.cost == pytest.approx(full.best.cost, rel=1e-3)
    assert np.allclose(best.q[-1], full.best.q[-1], atol=1e-2)
