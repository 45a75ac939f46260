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


"""The bench's peer rows: one scoring rule for every plan, and peers that are missing or fail.

The peers themselves (Drake, Crocoddyl) are not installed in the test environment; their
rows are measured by ``dcnlp bench`` where they are (docs/benchmarks.md).
"""

import sys

import numpy as np
import pytest

from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.tools import bench, peer_rows


@pytest.fixture(scope="module")
def planner():
    return InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1))


@pytest.fixture(scope="module")
def case0(planner):
    return planner.solve(paper_request(0.0), warm=False)


def _answer(**plan):
    return {"solve_s": [0.5, 0.25, 1.0], "success": True, "status": "ok", "method": "m",
            **plan}


def test_a_held_torque_plan_scores_as_our_own_solution(planner, case0):
    """Our plan given as a peer's zero-order-hold answer gets our J and our miss back."""
    got = peer_rows.score(planner, case0.request,
                          _answer(torques_nm=case0.tau.tolist(), tf_s=case0.tf_s))
    assert got["cost"] == pytest.approx(case0.cost, rel=1e-9)
    assert got["intercept_error_m"] == pytest.approx(case0.intercept_error_m, abs=1e-9)
    assert got["s"] == 0.5  # the median of the peer's repeats


def test_a_first_order_hold_is_scored_by_its_exact_integral(planner, case0):
    """A linear torque tau(t) = c0 + c1 t: 0.5 * integral |tau|^2 in closed form."""
    n, tf = planner.config.segments, case0.tf_s
    c0, c1 = np.array([1.0, -2.0, 0.5]), np.array([3.0, 1.0, -4.0])
    knots = c0 + np.outer(np.linspace(0.0, tf, n + 1), c1)
    exact = 0.5 * (c0 @ c0 * tf + c0 @ c1 * tf ** 2 + c1 @ c1 * tf ** 3 / 3)
    got = peer_rows.score(planner, case0.request, _answer(knot_torques_nm=knots.tolist(),
                                                          tf_s=tf))
    assert got["cost"] == pytest.approx(exact, rel=1e-12)
    # A constant torque is the same plan held or first-order held: the same miss.
    held = np.tile(c0, (n, 1))
    foh = peer_rows.score(planner, case0.request,
                          _answer(knot_torques_nm=np.tile(c0, (n + 1, 1)).tolist(), tf_s=tf))
    zoh = peer_rows.score(planner, case0.request, _answer(torques_nm=held.tolist(), tf_s=tf))
    assert foh["intercept_error_m"] == pytest.approx(zoh["intercept_error_m"], abs=1e-8)
    assert zoh["intercept_error_m"] > 0.1  # a constant torque misses: the check is live


def test_the_fixed_time_problem_keeps_its_time_and_our_optimum(planner, case0):
    fixed = planner.solve_fixed_time(case0.request, case0.tf_s)
    assert fixed.succeeded and fixed.tf_s == pytest.approx(case0.tf_s, abs=1e-12)
    assert fixed.cost == pytest.approx(case0.cost, rel=1e-6)
    later = planner.solve_fixed_time(case0.request, case0.tf_s + 0.01)
    assert later.cost > case0.cost * 1.001
    with pytest.raises(ConfigurationError, match="outside this ball's reach window"):
        planner.solve_fixed_time(case0.request, 5.0)


def test_the_problem_sent_to_a_peer_holds_the_arm_the_ball_and_the_guess(planner, case0):
    free = peer_rows.problem_for(planner, case0.request)
    assert "<robot name=\"dcnlp_arm\">" in free["urdf"]
    assert free["tf_bounds_s"][0] < case0.tf_s < free["tf_bounds_s"][1]
    assert np.shape(free["guess"]["q_rad"]) == (31, 3)
    assert np.shape(free["guess"]["torques_nm"]) == (30, 3)
    ours = peer_rows.problem_for(planner, case0.request, start=case0, tf_s=case0.tf_s)
    assert ours["tf_bounds_s"] == [case0.tf_s, case0.tf_s]
    assert np.array_equal(ours["guess"]["torques_nm"], case0.tau)


def test_a_missing_peer_says_how_to_install_it(planner, case0, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # no .venv-drake here
    monkeypatch.setenv("DCNLP_DRAKE_PYTHON", str(tmp_path / "no-such-python"))
    assert peer_rows.peer_python("drake") is None
    with pytest.raises(LookupError, match="pip install drake"):
        peer_rows.run_peer("drake", {})


def test_a_failing_peer_is_reported_with_its_last_words(planner, case0, monkeypatch):
    # Our own interpreter has no crocoddyl: the script starts and fails on its import.
    monkeypatch.setenv("DCNLP_CROCODDYL_PYTHON", sys.executable)
    with pytest.raises(RuntimeError, match="(?s)crocoddyl failed .*No module named 'crocoddyl'"):
        peer_rows.run_peer("crocoddyl", peer_rows.problem_for(planner, case0.request))


def test_the_bench_keeps_its_other_figures_without_peers(planner, case0, monkeypatch,
                                                         tmp_path):
    monkeypatch.chdir(tmp_path)
    for peer in peer_rows.PEERS:
        monkeypatch.delenv(f"DCNLP_{peer.upper()}_PYTHON", raising=False)
    out = bench.peer_figures(planner, case0.request, case0, True, lambda m: None)
    assert set(out) == {"drake_error", "drake_from_ours_error", "crocoddyl_error"}
    assert "speedup_vs_drake" not in out
    rows = bench._peer_rows(out, lambda key: "x")
    assert [r[1] for r in rows] == ["n/a"] * 3 and "pip install" in rows[2][2]
