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

"""The paper's analysis: sensitivities from multipliers, costates, local minima, figures."""

import json
import subprocess
import sys

import numpy as np
import pytest

from dcnlp_planner.tools.multistart import multistart
from dcnlp_planner.core.paper import paper_request, run_sweep
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver import InterceptPlanner


def test_multipliers_predict_dj_drs():
    """dJ/dRs = 2 Rs sum(mu) matches a central difference of J at an active case."""
    planner = InterceptPlanner(PlannerConfig(max_obstacles=1, warm_max_iter=500))
    start = planner.solve(paper_request(0.0), warm=False)
    step = planner.solve(paper_request(0.4), initial=start.warm_start)
    sol = planner.solve(paper_request(0.5), initial=step.warm_start)
    assert sol.succeeded and sol.obstacle_multipliers.max() > 0  # the sphere is active
    d = 3e-3
    up = planner.solve(paper_request(0.5 + d), initial=sol.warm_start)
    down = planner.solve(paper_request(0.5 - d), initial=sol.warm_start)
    finite_difference = (up.cost - down.cost) / (2 * d)
    assert finite_difference > 1.0
    assert sol.dcost_dradius[0] == pytest.approx(finite_difference, rel=0.05)


def test_inactive_obstacle_has_zero_sensitivity():
    planner = InterceptPlanner(PlannerConfig(max_obstacles=1))
    sol = planner.solve(paper_request(0.2))
    assert sol.succeeded and abs(sol.dcost_dradius[0]) < 1e-4


def _costates_on_grid(sol, grid):
    t = 0.5 * (sol.t_s[1:] + sol.t_s[:-1]) / sol.tf_s
    return np.array([np.interp(grid, t, sol.costates[:, j]) for j in range(6)]).T


def test_costates_of_euler_converge_to_hermite_simpson():
    """Measured: relative gap 9.6 %, 5.1 %, 2.6 % at n = 50, 100, 200 (first order)."""
    grid = np.linspace(0.05, 0.95, 19)
    runs = {}
    for scheme, n in [("hermite-simpson", 100), ("hermite-simpson", 50), ("euler", 50),
                      ("euler", 100), ("euler", 200)]:
        sol = InterceptPlanner(PlannerConfig(scheme=scheme, segments=n, max_obstacles=0)).solve(
            paper_request(0.0))
        assert sol.converged and sol.costates.shape == (n, 6)
        runs[scheme, n] = _costates_on_grid(sol, grid)
    ref = runs["hermite-simpson", 100]
    scale = np.abs(ref).max()
    gaps = [np.abs(runs["euler", n] - ref).max() / scale for n in (50, 100, 200)]
    assert gaps[0] > gaps[1] > gaps[2]
    assert 1.6 < gaps[0] / gaps[1] < 2.5 and 1.6 < gaps[1] / gaps[2] < 2.5
    assert np.abs(runs["hermite-simpson", 50] - ref).max() / scale < 0.01


def test_multistart_finds_several_minima_and_parallel_equals_serial():
    planner = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=1))
    request = paper_request(0.7)
    best, minima, rows = multistart(planner, request, 6, seed=1)
    _, minima2, rows2 = multistart(planner, request, 6, seed=1, jobs=2)
    assert rows == rows2 and minima == minima2
    assert len(minima) >= 2
    assert best.succeeded and best.cost == pytest.approx(minima[0].cost, rel=1e-9)
    assert [m.cost for m in minima] == sorted(m.cost for m in minima)
    assert sum(m.found for m in minima) == sum(r[0] == "solved" for r in rows)


def test_cli_starts_lists_local_minima():
    proc = subprocess.run([sys.executable, "-m", "dcnlp_planner", "solve", "--json",
                           "--segments", "30", "--starts", "3", "--obstacle", "0.761",
                           "-1.058", "-1.486", "0.7"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["local_minima"] and {"cost", "tf", "final_q_deg", "found"} <= set(
        doc["local_minima"][0])
    # The minima are the approach's (a soft catch's stop follows the best one).
    assert doc["cost_approach"] == pytest.approx(doc["local_minima"][0]["cost"])
    assert doc["cost"] == pytest.approx(doc["cost_approach"] + doc["cost_stop"])
    assert len(doc["dcost_dradius"]) == 1


def test_figures_are_written(tmp_path):
    from dcnlp_planner.tools import plots
    planner = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1))
    sol = planner.solve(paper_request(0.5))
    files = plots.plot_solution(sol, planner.model, tmp_path / "one")
    cases = run_sweep(planner.config, radii=(0.0, 0.5), planner=planner)
    files += plots.plot_sweep(cases, tmp_path / "sweep", planner.config)
    names = sorted(p.name for p in files)
    assert names == ["plan_costates.png", "plan_frames.png", "plan_joints.png",
                     "sweep_cost_tf.png", "sweep_joints_torques.png", "sweep_paths.png"]
    for p in files:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
