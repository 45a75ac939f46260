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

"""The benchmark's baseline solves the same problem to the same answer (speed is not tested)."""

import pytest

from dcnlp_planner.tools.bench import _guess_for_baseline, baseline_solve, table, update_stream
from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver import InterceptPlanner


def test_baseline_reaches_our_answer():
    planner = InterceptPlanner(PlannerConfig(segments=20, max_obstacles=0))
    request = paper_request(0.0)
    ours = planner.solve(request, warm=False)
    base = baseline_solve(request, 20, planner.model, _guess_for_baseline(planner, request))
    assert base["status"] == "solved" and ours.succeeded
    assert base["cost"] == pytest.approx(ours.cost, rel=1e-6)
    assert base["intercept_error_m"] == pytest.approx(ours.intercept_error_m, rel=1e-2,
                                                      abs=1e-7)


def test_table_reports_every_figure():
    res = {"baseline_cold_s": 10.0, "baseline_cost": 31.0, "baseline_intercept_error_m": 1e-6,
           "cold_s": 0.2, "cold_cost": 31.0, "cold_intercept_error_m": 1e-6,
           "cold_iterations": 17, "cold_sx_s": 0.4, "cold_sx_cost": 31.0,
           "cold_sx_iterations": 18, "startup_sx_s": 3.0, "fatrop_cold_s": 0.1,
           "fatrop_cold_cost": 31.0, "fatrop_cold_iterations": 14,
           "fatrop_cold_active_obstacle_s": 0.2, "fatrop_cold_active_obstacle_cost": 38.0,
           "fatrop_warm_s": 0.03,
           "cold_active_obstacle_s": 0.5, "cold_active_obstacle_cost": 38.0, "warm_s": 0.05,
           "warm_cost": 30.0, "warm_intercept_error_m": 1e-6, "warm_next_rs_s": 0.9,
           "sweep_s": 10.0, "sweep_all_solved": True, "node_p50_s": 0.3, "node_p99_s": None,
           "node_rss_mb": 400.0, "startup_s": 3.0, "startup_cached_s": 3.0,
           "speedup_cold": 50.0, "speedup_warm": 200.0,
           "update_s": 0.02, "update_s_p99": 0.03, "update_share": {"fatrop": 1.0},
           "update_cost_gap_max": 1e-6, "update_ipopt_s": 0.03, "update_ipopt_s_p99": 0.04,
           "update_ipopt_share": {"ipopt": 1.0}, "update_ipopt_cost_gap_max": None,
           "check_cvodes_s": 0.022, "check_rk4_s": 0.0013}
    text = table(res)
    assert "J within 0.000% of IPOPT's; fatrop 100%" in text and "ipopt 100%" in text
    assert "22.0 ms / 1.3 ms" in text
    assert "50.0x" in text and "200.0x" in text and "n/a" in text and "400.00 MB" in text
    assert "25.0x" in text  # the SX-derivative variant against the same baseline


def test_update_stream_reports_what_each_update_used():
    planner = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1))
    res = update_stream(planner, 4)
    assert res["count"] == 4
    assert res["share"] == {"fatrop": 1.0}
    assert res["cost_gap_max"] is not None and res["cost_gap_max"] < 1e-3
    assert 0 < res["s"] <= res["s_p99"]
