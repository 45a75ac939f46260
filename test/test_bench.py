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
           "warm_newton_s": 0.006, "warm_newton_s_p99": 0.008, "warm_newton_share": 1.0,
           "warm_newton_cost_gap_max": 2e-9,
           "sweep_s": 10.0, "sweep_all_solved": True, "node_p50_s": 0.3, "node_p99_s": None,
           "node_rss_mb": 400.0, "startup_s": 3.0, "startup_cached_s": 3.0,
           "speedup_cold": 50.0, "speedup_warm": 200.0,
           "update_s": 0.004, "update_s_p99": 0.005, "update_share": {"newton": 1.0},
           "update_fatrop_s": 0.02, "update_fatrop_s_p99": 0.03,
           "update_fatrop_share": {"fatrop": 1.0}, "update_fatrop_cost_gap_max": 1e-6,
           "update_cost_gap_max": 1e-6, "update_ipopt_s": 0.03, "update_ipopt_s_p99": 0.04,
           "update_ipopt_share": {"ipopt": 1.0}, "update_ipopt_cost_gap_max": None,
           "check_cvodes_s": 0.022, "check_rk4_s": 0.0013,
           "cold_mumps_scaling_s": 0.25, "cold_mumps_scaling_cost": 31.0,
           "cold_mumps_scaling_iterations": 17, "fixed_tf_s": 0.08, "fixed_tf_cost": 31.0,
           "fixed_tf_intercept_error_m": 1e-6, "fixed_tf_iterations": 15,
           "rti_s": 0.01, "rti_s_p99": 0.012, "rti_cost_gap_max": 8e-4,
           "rti_cost_gap_median": 2e-5, "rti_violation_max": 0.2,
           "rti_updates_to_0p1pct_after_3cm": 1, "rti_step_s": 0.0009,
           "rti_fatrop_s": 0.009, "rti_fatrop_s_p99": 0.011, "rti_fatrop_cost_gap_max": 8e-4,
           "rti_fatrop_cost_gap_median": 2e-5, "rti_fatrop_violation_max": 0.2,
           "rti_fatrop_updates_to_0p1pct_after_3cm": 2,
           "drake_s": 2.0, "drake_ours_s": 0.1, "drake_cost": 38.3, "drake_tf_s": 0.587,
           "drake_intercept_error_m": 9e-7, "drake_success": True, "drake_status": "ok",
           "drake_from_ours_error": "drake failed (exit 1): boom",
           "crocoddyl_s": 0.06, "crocoddyl_ours_s": 0.08, "crocoddyl_cost": 31.06,
           "crocoddyl_tf_s": 0.6087, "crocoddyl_intercept_error_m": 1e-5,
           "crocoddyl_iterations": 23, "crocoddyl_success": False,
           "crocoddyl_status": "not converged", "node_update_hz": 95.0,
           "node_update_p50_s": 0.011, "node_update_p99_s": 0.023,
           "node_update_within_1cm": 3, "node_update_throws": 3,
           "cold_sqp_s": 0.05, "cold_sqp_s_p99": 0.06, "cold_sqp_ipopt_s": 0.15,
           "cold_sqp_cost": 31.0651, "cold_sqp_tf_s": 0.6087,
           "cold_sqp_intercept_error_m": 1e-6, "cold_sqp_iterations": 16,
           "cold_sqp_solver": "sqp", "fixed_tf_sqp_s": 0.04, "fixed_tf_sqp_cost": 31.0651,
           "fixed_tf_sqp_iterations": 13, "lobs_sqp_count": 12, "lobs_sqp_by_sqp": 10,
           "lobs_sqp_solved": 12, "lobs_ipopt_solved": 11, "lobs_sqp_lower": 4,
           "lobs_sqp_higher": 1, "lobs_sqp_s": 0.06, "lobs_ipopt_s": None,
           "sweep_sqp_s": 4.0, "sweep_sqp_all_solved": True, "sweep_sqp_by_sqp": 7,
           "sweep_sqp_cost_gap_max": 2e-9, "cold_active_obstacle_sqp_s": 0.2,
           "cold_active_obstacle_sqp_cost": 38.3055, "cold_active_obstacle_sqp_solver": "sqp",
           "update_sphere_s": 0.0075, "update_sphere_s_p99": 0.011,
           "update_sphere_share": {"newton": 1.0}, "update_sphere_cost_gap_max": 0.005}
    text = table(res)
    assert "| Table 2 sweep by the SQP (spheres by its barrier) | 4000.0 ms | all solved: True, " \
        "7 of 11 by the SQP, J within 2.0e-09 of IPOPT's |" in text
    assert "| ours cold by the SQP, Rs = 0.5 | 200.0 ms | J = 38.3055 (sqp) |" in text
    assert "3 Newton steps (the node's) p50 / p99 | 7.5 ms / 11.0 ms | J within 0.500% of " \
        "IPOPT's; newton 100% |" in text
    assert "ours 20.0x faster (100 ms)" in text and "J = 38.3000, t_f = 0.5870 s" in text
    assert "ours 1.3x slower (80 ms)" in text and "23 iterations (not converged)" in text
    assert "| peer: Drake, started from our optimum | n/a | drake failed (exit 1): boom |" in text
    assert "after a 3 cm jump, within 0.1 % after 1 iterations" in text
    assert "J within 0.000% of IPOPT's; fatrop 100%" in text and "ipopt 100%" in text
    assert "newton 100%" in text and "| 4.0 ms / 5.0 ms |" in text
    assert "real-time iteration (1 Newton step, the default)" in text
    assert "real-time iteration (1 fatrop iteration), same stream, with its check, p50 / p99 | " \
        "9.0 ms / 11.0 ms" in text and "within 0.1 % after 2 iterations" in text
    assert "Riccati), n = 50 | 0.9 ms |" in text
    assert "| 6.0 ms / 8.0 ms | J within 2.0e-09 of IPOPT's warm re-plans; Newton 100% |" in text
    assert "22.0 ms / 1.3 ms" in text
    assert "50.0x" in text and "200.0x" in text and "n/a" in text and "400.00 MB" in text
    assert "25.0x" in text  # the SX-derivative variant against the same baseline
    assert "95.00 Hz / 11.0 ms / 23.0 ms | 3 of 3 throws within 1 cm" in text
    assert "| 50.0 ms | J = 31.0651, t_f = 0.6087 s, miss 0.0010 mm, 16 iterations (sqp) | " \
        "200.0x; 3.0x IPOPT's 150 ms interleaved |" in text
    assert "| 60.0 ms / n/a | 10 solved by the SQP itself; solved 12 / 11; SQP's J lower on " \
        "4, higher on 1 |" in text


def test_update_stream_reports_what_each_update_used():
    planner = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1))
    res = update_stream(planner, 4)
    assert res["count"] == 4
    assert res["share"] == {"newton": 1.0}
    assert res["cost_gap_max"] is not None and res["cost_gap_max"] < 1e-3
    assert 0 < res["s"] <= res["s_p99"]
