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

"""Request validation: every bad input gets the package's own error with a clear message."""

import math

import numpy as np
import pytest

from dcnlp_planner.errors import (ConfigurationError, InvalidInputError, ObstacleConflictError,
                                  UnreachableTargetError)
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import (arm_clearances, arm_clearances_along, InterceptRequest,
                                        PlannerConfig, Sphere, TargetRelease, reach_window,
                                        validate_request)

from reference_dynamics import chain_points

MODEL = ArmModel()
PAPER = TargetRelease((1.0, 0.5, 0.0))


def test_ball_falls_toward_minus_z():
    p = PAPER.position_at(0.6142)
    assert p[2] == pytest.approx(-0.5 * 9.81 * 0.6142 ** 2)
    assert p[2] == pytest.approx(-1.8504, abs=1e-4)
    moved = PAPER.advanced(0.1)
    assert np.allclose(moved.position_at(0.2), PAPER.position_at(0.3))


def test_reach_window_of_paper_case():
    lo, hi = reach_window(MODEL, PAPER, 9.81, 0.05, 2.0)
    assert lo == pytest.approx(0.05)
    # NOTES.md: the ball leaves the arm's reach at t = 0.6283 s.
    assert hi == pytest.approx(0.6283, abs=1e-3)


@pytest.mark.parametrize("values", [(math.nan, 0, 0), (0, math.inf, 0), (1, 2), ("a", 0, 0)])
def test_release_rejects_bad_numbers(values):
    with pytest.raises(InvalidInputError):
        TargetRelease(values)


@pytest.mark.parametrize("radius", [-0.1, math.nan, math.inf])
def test_sphere_rejects_bad_radius(radius):
    with pytest.raises(InvalidInputError, match="radius"):
        Sphere((0, 0, 0), radius)


def test_request_rejects_bad_gravity_and_state():
    with pytest.raises(InvalidInputError, match="gravity"):
        InterceptRequest(PAPER, gravity_m_s2=-9.81)
    with pytest.raises(InvalidInputError, match="start state"):
        InterceptRequest(PAPER, start_state=(0.0,) * 5)


def test_unreachable_target():
    req = InterceptRequest(TargetRelease((5.0, 5.0, 0.0)))
    with pytest.raises(UnreachableTargetError, match="never enters the arm's reach"):
        validate_request(MODEL, PlannerConfig(), req)
    fallen = InterceptRequest(TargetRelease((1.0, 0.5, -3.0)))
    with pytest.raises(UnreachableTargetError):
        validate_request(MODEL, PlannerConfig(), fallen)


def test_obstacle_containing_start_configuration():
    req = InterceptRequest(PAPER, (Sphere((1.0, -1.5, 0.0), 0.2),))
    with pytest.raises(ObstacleConflictError, match="start configuration"):
        validate_request(MODEL, PlannerConfig(max_obstacles=1), req)
    # The points model (eq. 8) only sees joints and the end effector: a sphere on the
    # middle of link 3 is no conflict there.
    validate_request(MODEL, PlannerConfig(max_obstacles=1, collision="points"), req)


def test_obstacle_swallowing_the_ball_path():
    req = InterceptRequest(PAPER, (Sphere((1.0, 0.5, -0.98), 1.0),))
    with pytest.raises(ObstacleConflictError, match="intercept point"):
        validate_request(MODEL, PlannerConfig(max_obstacles=1), req)


def test_too_many_obstacles():
    req = InterceptRequest(PAPER, tuple(Sphere((5.0, 5.0, float(i)), 0.1) for i in range(3)))
    with pytest.raises(InvalidInputError, match="at most 2"):
        validate_request(MODEL, PlannerConfig(max_obstacles=2), req)


@pytest.mark.parametrize("bad", [
    {"segments": 1}, {"scheme": "rk7"}, {"collision": "mesh"}, {"clearance_m": -1.0},
    {"tf_min_s": 1.0, "tf_max_s": 0.5}, {"torque_limit_nm": 0.0}, {"dynamics": "magic"},
    {"max_iter": 0}])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ConfigurationError):
        PlannerConfig(**bad)


def _brute_clearances(q, spheres, collision):
    """The arm's points from the tests' own kinematics (reference_dynamics, eq. 9), each
    link sampled at 2001 points for ``links``: the clearance of the nearest point."""
    base, j2, j3, ee = chain_points(q, MODEL.params.link_lengths_m)
    if collision == "points":
        samples = np.array([j2, j3, ee])
    else:
        u = np.linspace(0.0, 1.0, 2001)[:, None]
        samples = np.vstack([a + u * (b - a) for a, b in ((base, j2), (j2, j3), (j3, ee))])
    return np.array([np.linalg.norm(samples - np.asarray(s.center_m), axis=1).min() - s.radius_m
                     for s in spheres])


@pytest.mark.parametrize("collision", ["links", "points"])
def test_clearances_of_many_configurations_agree_with_a_brute_force(collision):
    rng = np.random.default_rng(4)
    qs = rng.uniform(-math.pi, math.pi, (40, 3))
    spheres = tuple(Sphere(tuple(rng.uniform(-1.5, 1.5, 3)), float(rng.uniform(0.1, 0.6)))
                    for _ in range(3))
    many = arm_clearances_along(MODEL, qs, spheres, collision)
    assert many.shape == (40, 3)
    brute = np.array([_brute_clearances(q, spheres, collision) for q in qs])
    if collision == "points":
        assert np.max(np.abs(many - brute)) < 1e-12
    else:
        # Samples 0.5 mm apart on links of 1 m overestimate a distance by at most 0.25 mm.
        assert np.all(many <= brute + 1e-12) and np.max(brute - many) < 2.5e-4
    one = np.array([arm_clearances(MODEL, q, spheres, collision) for q in qs])
    assert np.allclose(one, many, rtol=0.0, atol=1e-14)
    assert arm_clearances_along(MODEL, qs, (), collision).shape == (40, 0)


@pytest.mark.parametrize("clearance, accepted", [(0.02 - 0.0005, True), (0.02 - 0.005, False)])
def test_a_stop_may_start_where_its_catch_kept_the_clearance_to_the_solvers_tolerance(
        clearance, accepted):
    """A catch beside a sphere ends with its row active: at clearance_m, within a hair.

    The stop after it starts there; one refused at "+0.020 m (0.02 m required)" cost the
    simulated cell a catch. A start clearly inside the margin is still refused.
    """
    from dcnlp_planner.core.problem import PlannerConfig, TargetRelease, validate_request
    model = ArmModel()
    tip = model.end_effector(np.zeros(3))
    radius = 0.3
    sphere = Sphere(tuple(tip + np.array([0.0, 0.0, radius + clearance])), radius)
    assert arm_clearances(model, np.zeros(3), [sphere], "links")[0] == pytest.approx(clearance)
    config = PlannerConfig(terminal="rest", clearance_m=0.02, max_obstacles=1,
                           tf_min_s=0.3, tf_max_s=0.6)
    request = InterceptRequest(TargetRelease(tuple(tip)), (sphere,))
    if accepted:
        assert validate_request(model, config, request) == (0.6, 0.6)
    else:
        with pytest.raises(ObstacleConflictError, match="no clear way to stop after the catch"):
            validate_request(model, config, request)
