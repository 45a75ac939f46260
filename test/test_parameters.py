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


"""The node's parameter checks, as plain functions of a ``{name: value}`` dict."""

import pytest

from dcnlp_planner.ros.parameters import declarations, planner_config, problem, STRUCTURAL

DEFAULTS = {name: default for name, default, _ in declarations()}


def test_defaults_are_valid_and_make_the_default_planner_config():
    assert problem(DEFAULTS) is None
    cfg = planner_config(DEFAULTS)
    assert (cfg.segments, cfg.scheme, cfg.collision) == (30, "hermite-simpson", "links")
    assert cfg.torque_limit_nm is None and cfg.velocity_limit_rad_s is None
    assert planner_config({**DEFAULTS, "torque_limit_nm": 50.0}).torque_limit_nm == 50.0


def test_every_structural_parameter_is_declared_read_only():
    read_only = {name for name, _, d in declarations() if d.read_only}
    assert read_only == set(STRUCTURAL)


@pytest.mark.parametrize("change, reason", [
    ({"scheme": "rk4"}, "scheme must be one of"),
    ({"collision": "mesh"}, "collision must be one of"),
    ({"solver.derivatives": "jit"}, "solver.derivatives must be one of"),
    ({"solver.nlp_solver": "snopt"}, "solver.nlp_solver must be one of"),
    ({"solver.update_solver": "acados"}, "solver.update_solver must be one of"),
    ({"start_from": "nowhere"}, "start_from must be one of"),
    ({"home_position": [0.0, float("nan"), 0.0]}, "home_position"),
    ({"home_position": [0.0, 0.0]}, "home_position"),
    ({"hold_mode": "limp"}, "hold_mode must be one of"),
    ({"joint_names": ["a", "a", "b"]}, "three distinct"),
    ({"base_frame": ""}, "base_frame must not be empty"),
    ({"tf_min_s": 2.0, "tf_max_s": 1.0}, "tf_min_s must be smaller"),
    ({"static_obstacles": [1.0, 2.0, 3.0]}, "groups of four"),
    ({"static_obstacles": [0.0, 0.0, 5.0, 0.1] * 5}, "exceed max_obstacles"),
])
def test_each_bad_combination_is_refused_with_its_reason(change, reason):
    assert reason in problem({**DEFAULTS, **change})
