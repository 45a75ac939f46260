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

"""Property-based fuzzing: no input makes the adapters or validation raise a foreign error."""

from hypothesis import given, HealthCheck, settings, strategies as st
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from visualization_msgs.msg import Marker, MarkerArray

from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import (InterceptRequest, PlannerConfig, Sphere, TargetRelease,
                                        validate_request)
from msg_adapters import conversions as conv

MODEL = ArmModel()
CONFIG = PlannerConfig(max_obstacles=3)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
WILD = st.one_of(ANY_FLOAT, st.floats(-1e3, 1e3), st.sampled_from([0.0, -0.0, 1e-300, 1e300]))
FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(st.lists(WILD, min_size=6, max_size=6), st.sampled_from(["base_link", "", "world"]),
       st.integers(0, 2 ** 31 - 1), st.integers(0, 10 ** 9 - 1))
def test_release_adapter_accepts_or_refuses_cleanly(values, frame, sec, nsec):
    msg = Odometry()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    p.x, p.y, p.z, v.x, v.y, v.z = values
    try:
        release, stamp = conv.release_from_odometry(msg, "base_link")
    except DcnlpError:
        return
    assert frame == "base_link" and np.all(np.isfinite(release.position_m))
    assert stamp == sec * 10 ** 9 + nsec


def _marker(draw_values):
    mtype, action, scale, pos, frame, mid = draw_values
    m = Marker()
    m.type, m.action, m.ns, m.id = mtype, action, "fuzz", mid
    m.header.frame_id = frame
    m.scale.x, m.scale.y, m.scale.z = scale
    m.pose.position.x, m.pose.position.y, m.pose.position.z = pos
    m.pose.orientation.w = 1.0
    return m


MARKERS = st.lists(st.tuples(
    st.sampled_from([Marker.SPHERE, Marker.SPHERE, Marker.CUBE, Marker.ARROW]),
    st.sampled_from([Marker.ADD, Marker.DELETE, Marker.DELETEALL, 1, 5]),
    st.one_of(st.tuples(WILD, WILD, WILD),
              st.floats(0.0, 3.0).map(lambda d: (d, d, d))),
    st.tuples(WILD, WILD, WILD),
    st.sampled_from(["base_link", "", "map"]),
    st.integers(-3, 3)), max_size=8)


@FAST
@given(MARKERS)
def test_marker_adapter_is_atomic_and_raises_only_its_own_errors(items):
    current = {("keep", 0): Sphere((0.0, 0.0, 5.0), 0.1)}
    before = dict(current)
    try:
        out = conv.apply_marker_array(current, MarkerArray(markers=[_marker(i) for i in items]),
                                      "base_link", 4)
    except DcnlpError:
        assert current == before
        return
    assert current == before and len(out) <= 4
    for sphere in out.values():
        assert sphere.radius_m > 0 and np.all(np.isfinite(sphere.center_m))


@FAST
@given(st.lists(WILD, min_size=3, max_size=3), st.lists(WILD, min_size=3, max_size=3),
       st.lists(st.tuples(WILD, WILD, WILD, WILD), max_size=4),
       st.lists(WILD, min_size=6, max_size=6), WILD)
def test_request_validation_raises_only_package_errors(pos, vel, spheres, start, g):
    try:
        request = InterceptRequest(TargetRelease(pos, vel),
                                   tuple(Sphere(s[:3], s[3]) for s in spheres), start, g)
        lo, hi = validate_request(MODEL, CONFIG, request)
    except DcnlpError:
        return
    assert 0 < lo <= hi


@FAST
@given(st.lists(WILD, max_size=13))
def test_static_obstacle_parameter(values):
    try:
        spheres = conv.spheres_from_parameter(values)
    except DcnlpError:
        return
    assert len(spheres) * 4 == len(values)


@FAST
@given(st.dictionaries(st.sampled_from(["segments", "scheme", "collision", "max_obstacles",
                                        "clearance_m", "tf_min_s", "tf_max_s",
                                        "torque_limit_nm", "tol", "max_iter", "dynamics"]),
                       st.one_of(WILD, st.integers(-5, 5000), st.text(max_size=5),
                                 st.none())))
def test_planner_config_raises_only_configuration_errors(kwargs):
    try:
        PlannerConfig(**kwargs)
    except DcnlpError:
        pass
    except TypeError as err:  # e.g. comparing a str with a number: must not happen
        pytest.fail(f"PlannerConfig({kwargs}) raised {err!r}")


@pytest.mark.parametrize("torques", [[1.0, float("nan"), 0.0], [1.0, 2.0], [0.0] * 4,
                                     [float("inf")] * 3])
def test_effort_command_is_never_nan_or_wrong_length(torques):
    with pytest.raises(DcnlpError):
        conv.effort_command(torques)
