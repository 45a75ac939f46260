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


"""Message adapters for the tracked catch: messages built directly, nothing spins."""

import math

from nav_msgs.msg import Odometry
import pytest
from sensor_msgs.msg import JointState

from dcnlp_planner.errors import InvalidInputError
from msg_adapters.conversions import (estimate_from_odometry, joint_measurement, ns_to_time,
                                      solver_start, solver_start_from)

NAMES = ("joint1", "joint2", "joint3")


def _odometry(stamp_ns=5 * 10 ** 9, child="", pose_var=0.0, twist_var=0.0):
    msg = Odometry()
    msg.header.frame_id = "base_link"
    msg.header.stamp = ns_to_time(stamp_ns)
    msg.child_frame_id = child
    msg.pose.pose.position.x, msg.pose.pose.position.y = 1.0, 0.5
    msg.twist.twist.linear.z = -2.0
    cov = [0.0] * 36
    for i in range(3):
        cov[7 * i] = pose_var
    msg.pose.covariance = cov
    tcov = [0.0] * 36
    tcov[0] = twist_var
    msg.twist.covariance = tcov
    return msg


def test_estimate_carries_id_stamp_state_and_covariance():
    est = estimate_from_odometry(_odometry(child="ball7", pose_var=4e-6, twist_var=1e-4),
                                 "base_link", 3, now_ns=1)
    assert (est.sequence, est.stamp_ns, est.target_id) == (3, 5 * 10 ** 9, "ball7")
    assert est.release.position_m == (1.0, 0.5, 0.0)
    assert est.release.velocity_m_s == (0.0, 0.0, -2.0)
    assert est.position_sigma_m == pytest.approx(2e-3)
    assert est.velocity_sigma_m_s == pytest.approx(1e-2)


def test_zero_covariance_means_unknown_and_a_zero_stamp_means_now():
    est = estimate_from_odometry(_odometry(stamp_ns=0), "base_link", 0, now_ns=42)
    assert est.position_sigma_m is None and est.velocity_sigma_m_s is None
    assert est.stamp_ns == 42 and est.target_id == ""


@pytest.mark.parametrize("field, words", [("pose", "pose.covariance holds a NaN"),
                                          ("twist", "twist.covariance holds a NaN")])
def test_a_covariance_with_nan_is_refused(field, words):
    msg = _odometry()
    cov = list(getattr(msg, field).covariance)
    cov[14] = math.nan
    getattr(msg, field).covariance = cov
    with pytest.raises(InvalidInputError, match=words):
        estimate_from_odometry(msg, "base_link", 0, now_ns=0)


def test_a_negative_variance_is_refused():
    with pytest.raises(InvalidInputError, match="negative variance"):
        estimate_from_odometry(_odometry(pose_var=-1.0), "base_link", 0, now_ns=0)


def _joints(names=NAMES, position=(0.1, 0.2, 0.3), velocity=(1.0, 2.0, 3.0)):
    msg = JointState()
    msg.header.stamp = ns_to_time(7 * 10 ** 9)
    msg.name, msg.position, msg.velocity = list(names), list(position), list(velocity)
    return msg


def test_joint_states_are_read_by_name_in_paper_order_and_extra_joints_ignored():
    msg = _joints(names=("gripper", "joint3", "joint1", "joint2"), position=(9, 0.3, 0.1, 0.2),
                  velocity=(9, 3.0, 1.0, 2.0))
    m = joint_measurement(msg, NAMES)
    assert m.stamp_ns == 7 * 10 ** 9
    assert m.state == (0.1, 1.0, 0.2, 2.0, 0.3, 3.0)


@pytest.mark.parametrize("msg, words", [
    (_joints(names=("joint1", "joint2", "elbow")), "lacks joint"),
    (_joints(names=("a", "b", "c")), "lacks joint"),
    (_joints(velocity=()), "positions and velocities are both needed"),
    (_joints(position=(0.1, math.nan, 0.3)), "NaN or infinite"),
    (_joints(velocity=(1.0, math.inf, 3.0)), "NaN or infinite"),
], ids=["missing", "unknown", "no velocity", "nan", "inf"])
def test_bad_joint_states_are_refused_with_what_is_wrong(msg, words):
    with pytest.raises(InvalidInputError, match=words):
        joint_measurement(msg, NAMES)


def test_a_solver_start_round_trips_and_another_layout_is_refused():
    import numpy as np
    from dcnlp_planner.core.nlp import WarmStart
    start = WarmStart(np.arange(5.0), np.arange(5.0) * 2, np.arange(3.0) - 1)
    back = solver_start_from(solver_start(start))
    assert np.array_equal(back.w, start.w) and np.array_equal(back.lam_g, start.lam_g)
    msg = solver_start(start)
    msg.layout.dim[0].label = "x"
    with pytest.raises(InvalidInputError, match="dimensions"):
        solver_start_from(msg)


def test_trajectory_points_built_in_their_slots_equal_the_constructors_and_serialise_alike():
    """joint_trajectory fills each point's slots directly (for speed): the same message.

    Compared with points from the generated constructor, field by field and after a round
    trip through rclpy's serialisation, so a change of the generated classes' layout fails
    here.
    """
    from types import SimpleNamespace

    import numpy as np
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectoryPoint

    from msg_adapters.conversions import joint_trajectory, seconds_to_duration
    rng = np.random.default_rng(4)
    n = 7
    t = np.linspace(0.0, 0.6123456789, n + 1)
    sol = SimpleNamespace(segments=n, tf_s=float(t[-1]), t_s=t, q=rng.normal(size=(n + 1, 3)),
                          qd=rng.normal(size=(n + 1, 3)), tau=rng.normal(size=(n, 3)))
    k = 4
    braking = SimpleNamespace(t_s=np.linspace(0.0, 0.4, k + 1), q=rng.normal(size=(k + 1, 3)),
                              qd=rng.normal(size=(k + 1, 3)), qdd=rng.normal(size=(k + 1, 3)),
                              tau=rng.normal(size=(k, 3)))
    msg = joint_trajectory(sol, ["a", "b", "c"], 1_500_000_123, "base_link", braking)
    assert len(msg.points) == n + 1 + k
    expected = []
    for p in msg.points:
        seconds = p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
        expected.append(JointTrajectoryPoint(
            positions=list(p.positions), velocities=list(p.velocities),
            accelerations=list(p.accelerations), effort=list(p.effort),
            time_from_start=seconds_to_duration(seconds)))
    assert msg.points == expected
    stamps = [seconds_to_duration(v) for v in t]
    assert [p.time_from_start for p in msg.points[:n + 1]] == stamps
    assert np.allclose([p.positions for p in msg.points[:n + 1]], sol.q, rtol=0, atol=0)
    # Through rclpy's C conversion and back (the bytes themselves differ in their
    # alignment padding, which CDR leaves uninitialised).
    back = deserialize_message(serialize_message(msg), type(msg))
    assert back.points == expected and back.header == msg.header
