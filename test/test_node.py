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

"""The planner node in-process, with real rclpy nodes and real DDS traffic."""

import json
import math
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from ros_harness import (ahead, fresh_domain_id, Listener, PAPER, release_msg, Spinner,
                         tear_down)
from visualization_msgs.msg import Marker, MarkerArray

from dcnlp_planner.core.model import ArmModel, ArmParameters
from dcnlp_planner.ros.node import PlannerNode
from dcnlp_planner.supervisor.catch import absorbed_ids
from dcnlp_planner.core.problem import TargetRelease
from msg_adapters.conversions import diagnostic_values, ns_to_time, time_to_ns

# Released 12 m above the paper's point: in reach from 1.43 s to 1.69 s after release, so
# a plan may start up to ~1.4 s late: room for the latency of a loaded test machine.
HIGH = (1.0, 0.5, 12.0)
SEGMENTS = 30
#: The stop NLP's segments after each catch (braking.segments' default).
STOP = 20
#: The arm carrying the ball after a soft catch (the node's default catch_mode).
CARRYING = ArmModel(ArmParameters(payload_kg=0.057))
MODEL = ArmModel()


@pytest.fixture(scope="module")
def ros():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = PlannerNode(context=context, parameter_overrides=[
        # The node's default n = 30, whose libraries the other tests compile too.
        Parameter("segments", value=SEGMENTS),
        # A loaded test machine solves slower than the latency estimate expects; these tests
        # check behaviour, the benchmark checks speed.
        Parameter("latency_margin_s", value=0.3),
        # A long catch at this n misses by a few cm open loop: accepted here.
        Parameter("max_intercept_error_m", value=0.05),
        # Every test starts from the same arm state, whatever the previous catch left.
        Parameter("start_from", value="home")])
    listener = Listener(context)
    spinner = Spinner(context, node, listener.node)
    try:
        assert listener.wait_connected()
        yield node, listener
    finally:
        node.shutdown()
        spinner.stop()


def _now(node):
    return node.get_clock().now().to_msg()


def _wait_idle(listener, node, quiet=0.3, timeout=15.0):
    """Wait until the previous plan's torque stream has ended (streamer and wire)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with listener.lock:
            last = max([t for t, _ in listener.efforts], default=0.0)
        if not node._streamer._events and time.monotonic() - last > quiet:
            return
        time.sleep(0.05)
    raise AssertionError("the torque stream did not end")


def _send_and_wait(node, listener, msg, request_count=1, timeout=20.0):
    before = set(listener.diag_by_request())
    listener.release_pub.publish(msg)
    ok = listener.wait_for(lambda lst: len(set(lst.diag_by_request()) - before) >= request_count,
                           timeout)
    assert ok, "no diagnostic for the request"
    new = sorted(set(listener.diag_by_request()) - before)
    return [listener.diag_by_request()[i] for i in new]


def test_release_gives_trajectory_torque_stream_and_diagnostic(ros):
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    stamp = ahead(node)
    (diag,) = _send_and_wait(node, listener, release_msg(stamp, PAPER))
    level, message, values = diag[-1]
    # WARN is a plan re-planned after a missed start (a loaded machine): still a catch.
    assert level in (DiagnosticStatus.OK, DiagnosticStatus.WARN), message
    assert values["status"] == "solved" and "planned" in message
    for key in ("solve_time_s", "iterations", "cost", "tf_s", "intercept_error_m"):
        assert key in values
    assert listener.wait_for(lambda lst: lst.trajectories, 5)
    _, traj = listener.trajectories[-1]
    assert traj.joint_names == ["joint1", "joint2", "joint3"]
    assert traj.header.frame_id == "base_link"
    assert len(traj.points) == SEGMENTS + 1 + STOP
    times = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in traj.points]
    assert np.all(np.diff(times) > 0)
    # The point at t_f puts the end effector on the ball, as predicted from the release.
    tf = float(values["tf_s"])
    k = int(np.argmin(np.abs(np.array(times) - tf)))
    assert abs(times[k] - tf) < 1e-6
    start_after_release = (time_to_ns(traj.header.stamp) - time_to_ns(stamp)) * 1e-9
    assert start_after_release == pytest.approx(0.0, abs=1e-9)  # announced: starts at release
    ball = TargetRelease(PAPER).position_at(start_after_release + tf)
    ee = MODEL.end_effector(traj.points[k].positions)
    assert np.linalg.norm(ee - ball) < 1e-3
    # The stream ends at rest (the stop, carrying the ball) with the gravity-compensation
    # hold of the arm and the ball.
    assert np.allclose(traj.points[-1].velocities, 0.0, atol=1e-6)
    count = SEGMENTS + STOP + 1
    assert listener.wait_for(lambda lst: len(lst.efforts) >= count, times[-1] + 3.0)
    sent = np.array(listener.effort_sent_s[:count])
    span = sent[-1] - sent[0]
    assert span == pytest.approx(times[-1], abs=0.25)
    hold = listener.efforts[count - 1][1].data
    expected = np.asarray(CARRYING.gravity(traj.points[-1].positions, 9.81)).ravel()
    assert np.allclose(hold, expected, atol=1e-9)
    first = np.array(listener.efforts[0][1].data)
    assert np.allclose(first, traj.points[0].effort)
    time.sleep(0.3)
    assert len(listener.efforts) == count  # nothing after the hold
    # RViz markers: the ball's path, the planned end-effector path and the intercept point.
    assert listener.wait_for(lambda lst: lst.markers, 5)
    _, markers = listener.markers[-1]
    spaces = {m.ns for m in markers.markers if m.action == Marker.ADD}
    assert {"ball_path", "end_effector_path", "intercept", "stop_path", "catch"} <= spaces
    label = next(m for m in markers.markers if m.ns == "catch").text
    assert label.startswith("soft catch at t_f = ") and "m/s relative" in label, label
    assert "at rest" in label, label
    stop = next(m for m in markers.markers if m.ns == "stop_path")
    end = MODEL.end_effector(traj.points[-1].positions)
    assert np.allclose([stop.points[-1].x, stop.points[-1].y, stop.points[-1].z], end,
                       atol=1e-6)
    hit = next(m for m in markers.markers if m.ns == "intercept")
    assert np.allclose([hit.pose.position.x, hit.pose.position.y, hit.pose.position.z], ball,
                       atol=1e-6)
    assert all(m.header.frame_id == "base_link" for m in markers.markers
               if m.action == Marker.ADD)


def _marker(mid, position, diameter, mtype=Marker.SPHERE, action=Marker.ADD, scale=None):
    m = Marker()
    m.header.frame_id = "base_link"
    m.ns, m.id, m.type, m.action = "obstacles", mid, mtype, action
    m.pose.position.x, m.pose.position.y, m.pose.position.z = position
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = scale or (diameter,) * 3
    return m


def _with_covariance(msg, value):
    cov = [0.0] * 36
    cov[7] = value
    msg.pose.covariance = cov
    return msg


BAD_RELEASES = [
    ("wrong frame", release_msg(Time(), HIGH, frame="world"), "frame"),
    ("NaN position", release_msg(Time(), (math.nan, 0.5, 12.0)), "NaN"),
    ("infinite velocity", release_msg(Time(), HIGH, (0.0, math.inf, 0.0)), "NaN or infinite"),
    ("absurd velocity", release_msg(Time(), HIGH, (0.0, 500.0, 0.0)), "100 m/s"),
    ("out of reach", release_msg(Time(), (6.0, 6.0, 0.0)), "reach"),
    ("already fallen", release_msg(Time(), (1.0, 0.5, -5.0)), "reach"),
    ("stamped long ago", release_msg(Time(sec=1), HIGH), "reach"),
    ("stamped far in the future", release_msg(Time(sec=2 ** 31 - 1), HIGH), "in the future"),
    ("NaN covariance", _with_covariance(release_msg(Time(), HIGH), math.nan),
     "pose.covariance holds a NaN"),
]


@pytest.mark.parametrize("name, msg, words", BAD_RELEASES, ids=[b[0] for b in BAD_RELEASES])
def test_bad_release_gets_error_and_publishes_nothing(ros, name, msg, words):
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    (diag,) = _send_and_wait(node, listener, msg)
    level, message, _ = diag[-1]
    assert level == DiagnosticStatus.ERROR
    assert words in message
    time.sleep(0.2)
    assert not listener.trajectories and not listener.efforts


def _clear_obstacles(node, listener):
    clear = Marker()
    clear.action = Marker.DELETEALL
    listener.obstacle_pub.publish(MarkerArray(markers=[clear]))
    assert listener.wait_for(lambda lst: not node._obstacles, 5)


BAD_MARKERS = [
    ("cube", _marker(1, (0.0, 0.0, 3.0), 0.2, mtype=Marker.CUBE), "only SPHERE"),
    ("unequal scale", _marker(1, (0.0, 0.0, 3.0), 0.2, scale=(0.2, 0.3, 0.2)), "unequal"),
    ("zero scale", _marker(1, (0.0, 0.0, 3.0), 0.0), "radius"),
    ("negative scale", _marker(1, (0.0, 0.0, 3.0), -0.4), "radius"),
    ("huge scale", _marker(1, (0.0, 0.0, 3.0), 1e6), "radius"),
    ("NaN pose", _marker(1, (math.nan, 0.0, 3.0), 0.2), "NaN"),
    ("too many", None, "at most"),
]


@pytest.mark.parametrize("name, marker, words", BAD_MARKERS, ids=[b[0] for b in BAD_MARKERS])
def test_bad_obstacles_are_refused_and_previous_set_kept(ros, name, marker, words):
    node, listener = ros
    listener.clear()
    good = _marker(0, (0.0, 0.0, 4.0), 0.2)
    listener.obstacle_pub.publish(MarkerArray(markers=[good]))
    assert listener.wait_for(lambda lst: len(node._obstacles) == 1, 5)
    markers = [marker] if marker else [_marker(i, (0.0, 0.0, 5.0 + i), 0.1) for i in range(9)]
    listener.obstacle_pub.publish(MarkerArray(markers=markers))
    assert listener.wait_for(lambda lst: any(
        d.status[0].level == DiagnosticStatus.ERROR and words in d.status[0].message
        for _, d in lst.diagnostics), 5)
    assert list(node._obstacles) == [("obstacles", 0)]
    _clear_obstacles(node, listener)


def test_obstacles_are_avoided_deleted_and_an_engulfing_one_rejected(ros):
    node, listener = ros
    listener.clear()
    center = (0.761, -1.058, -1.486)
    listener.obstacle_pub.publish(MarkerArray(markers=[_marker(7, center, 1.0)]))
    assert listener.wait_for(lambda lst: ("obstacles", 7) in node._obstacles, 5)
    (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
    level, message, values = diag[-1]
    assert level in (DiagnosticStatus.OK, DiagnosticStatus.WARN), message
    assert values["status"] == "solved"
    assert float(values["min_clearance_m"]) > 0.02 - 1e-3
    # A sphere around the base contains link 1 whatever the arm's state: rejected.
    listener.obstacle_pub.publish(MarkerArray(markers=[_marker(8, (0.0, 0.0, 0.0), 0.4)]))
    assert listener.wait_for(lambda lst: ("obstacles", 8) in node._obstacles, 5)
    _wait_idle(listener, node)
    listener.clear()
    (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
    assert diag[-1][0] == DiagnosticStatus.ERROR and "start configuration" in diag[-1][1]
    assert not listener.trajectories
    delete = _marker(8, (0, 0, 0), 0.1, action=Marker.DELETE)
    unknown = _marker(99, (0, 0, 0), 0.1, action=Marker.DELETE)
    listener.obstacle_pub.publish(MarkerArray(markers=[delete, unknown]))
    assert listener.wait_for(lambda lst: list(node._obstacles) == [("obstacles", 7)], 5)
    _clear_obstacles(node, listener)


def test_a_burst_of_one_ball_is_planned_from_its_newest_estimate(ros):
    """Six estimates of one ball at once: no plan is thrown away for being older, every
    estimate is accounted for, and the plan that ends up in force is the newest one's."""
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    before = dict(node.stats)
    stamp = ahead(node)
    for i in range(6):
        msg = release_msg(stamp, (1.0, 0.5 + 0.01 * i, 0.0))
        msg.child_frame_id = "burst"
        listener.release_pub.publish(msg)
    assert listener.wait_for(lambda lst: lst.trajectories, 30)
    time.sleep(1.5)
    got = {k: node.stats[k] - before[k] for k in before}
    assert got["received"] == 6 and got["rejected"] == got["failed"] == 0
    assert got["planned"] == 1  # one ball: one full solve, then updates of it
    final = [v for _, m in listener.diagnostics for v in [m.status[0]]
             if "planned" in v.message or "updated" in v.message][-1]
    values = {kv.key: kv.value for kv in final.values}
    assert values["target_id"] == "burst"
    plan = node.supervisor.plan_in_force
    assert plan.estimate.sequence == node._next_id - 1  # the newest estimate's plan
    assert plan.estimate.release.position_m[1] == pytest.approx(0.55)


def test_parameters_are_validated(ros):
    node, _ = ros
    bad = [Parameter("hold_mode", value="float"), Parameter("joint_names", value=["a", "b"]),
           Parameter("segments", value=80), Parameter("clearance_m", value=-1.0),
           Parameter("tf_min_s", value=5.0), Parameter("static_obstacles", value=[1.0, 2.0]),
           Parameter("catch_speed_m_s", value=-0.1), Parameter("stop_time_s", value=0.0),
           Parameter("hold.kp_nm_rad", value=-1.0), Parameter("catch_mode", value="gentle")]
    for p in bad:
        result = node.set_parameters([p])[0]
        assert not result.successful, p.name
        assert result.reason
    assert node.get_parameter("hold_mode").value == "feedback"
    assert node.get_parameter("catch_speed_m_s").value == pytest.approx(0.2)
    ok = node.set_parameters([Parameter("clearance_m", value=0.03)])[0]
    assert ok.successful
    node.set_parameters([Parameter("clearance_m", value=0.02)])


def test_duplicate_marker_ids_keep_the_last(ros):
    node, listener = ros
    a = _marker(3, (0.0, 0.0, 4.0), 0.2)
    b = _marker(3, (0.0, 0.0, 5.0), 0.4)
    listener.obstacle_pub.publish(MarkerArray(markers=[a, b]))
    assert listener.wait_for(lambda lst: ("obstacles", 3) in node._obstacles, 5)
    assert node._obstacles[("obstacles", 3)].radius_m == pytest.approx(0.2)
    assert node._obstacles[("obstacles", 3)].center_m[2] == pytest.approx(5.0)
    _clear_obstacles(node, listener)


def test_parameters_set_while_a_plan_streams(ros):
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
    assert diag[-1][2]["status"] == "solved"
    assert listener.wait_for(lambda lst: len(lst.efforts) >= 3, 5)
    assert node.set_parameters([Parameter("clearance_m", value=0.05)])[0].successful
    assert not node.set_parameters([Parameter("segments", value=30)])[0].successful
    assert listener.wait_for(lambda lst: len(lst.efforts) >= SEGMENTS + STOP + 1, 10)
    time.sleep(0.3)
    assert len(listener.efforts) == SEGMENTS + STOP + 1  # the stream ran to its hold, unchanged
    node.set_parameters([Parameter("clearance_m", value=0.02)])


def test_release_stamped_now_plans_from_a_later_start(ros):
    """Latency compensation: a plan never starts before its own solve could have ended."""
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    stamp = _now(node)
    (diag,) = _send_and_wait(node, listener, release_msg(stamp, HIGH))
    level, message, values = diag[-1]
    if level == DiagnosticStatus.ERROR:  # a loaded machine: too late for a good catch
        # A 16 m/s catch (a soft one moves with the ball) that cannot be stopped, too.
        assert ("out of the arm's reach by the time a plan can start" in message
                or "would miss the ball" in message
                or "no clear way to stop after the catch" in message), message
        assert not listener.trajectories
        return
    assert listener.wait_for(lambda lst: lst.trajectories, 5)
    _, traj = listener.trajectories[-1]
    delay = (time_to_ns(traj.header.stamp) - time_to_ns(stamp)) * 1e-9
    assert delay >= float(values["solve_time_s"])
    assert delay == pytest.approx(float(values["start_delay_s"]), abs=1e-6)


def test_plan_ready_after_its_start_time_is_reported_and_nothing_is_sent(ros):
    """The deadline path: every solve ends after the start time it was planned for.

    The planner is slowed from outside (it sleeps past the start before solving, as an
    overloaded CPU would), so each attempt is late; the node re-plans from later starts until
    it runs out of attempts, the ball leaves the arm's reach, or the only catch left would
    miss; each is an ERROR, and nothing is sent.
    """
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    margin = node.get_parameter("latency_margin_s").value
    # Both NLPs: without spheres the full solves run on the obstacle-free twin.
    planners = [p for p in (node.planner, node.free_planner) if p is not None]
    real = [p.solve for p in planners]

    def slowed(real_solve):
        def late_solve(request, *args, **kwargs):
            time.sleep(node.expected_solve_time_s() + margin + 0.2)
            return real_solve(request, *args, **kwargs)
        return late_solve

    for p, solve in zip(planners, real):
        p.solve = slowed(solve)
    try:
        (diag,) = _send_and_wait(node, listener, release_msg(_now(node), HIGH), timeout=60)
    finally:
        for p, solve in zip(planners, real):
            p.solve = solve
    # No latch-up: the slow solves raised the latency budget, but never past its bound.
    assert node.expected_solve_time_s() <= node.get_parameter("max_latency_budget_s").value
    level, message, values = diag[-1]
    assert level == DiagnosticStatus.ERROR, message
    if values["status"] == "deadline_missed":
        assert "no plan was ready before its start time in 3 attempts" in message
        assert values["attempts"] == "3"
    elif values["status"] == "rejected":  # re-planned until the ball was gone
        assert "out of the arm's reach by the time a plan can start" in message
        assert float(values["start_delay_s"]) > margin + 0.2  # a later start was tried
    else:  # re-planned into a catch so late that it would miss
        assert values["status"] == "inaccurate", message
        assert "would miss the ball" in message and int(values["attempts"]) >= 2
    time.sleep(0.5)
    assert not listener.trajectories and not listener.efforts
    # The node plans the next good release as before.
    (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
    assert diag[-1][0] in (DiagnosticStatus.OK, DiagnosticStatus.WARN), diag[-1][1]
    assert listener.wait_for(lambda lst: lst.trajectories, 5)


def test_torque_and_velocity_limits_are_enforced_on_every_command(ros):
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    # A torque limit bounds the catch and its stop, both planned within it (the stop's
    # braking was a computed-torque cubic, which needed more than 20 N m here, and was
    # refused); the hold is checked too. Unbounded, this soft catch takes 14.1 N m.
    assert node.set_parameters([Parameter("torque_limit_nm", value=12.0)])[0].successful
    try:
        (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
        level, message, values = diag[-1]
        assert level in (DiagnosticStatus.OK, DiagnosticStatus.WARN), message
        assert listener.wait_for(lambda lst: len(lst.efforts) >= SEGMENTS + STOP + 1, 10)
        sent = np.array([e.data for _, e in listener.efforts])
        assert np.abs(sent).max() <= 12.0 * (1 + 1e-6)
        assert np.abs(sent).max() > 11.9  # the limit is active, not trivially kept
        _wait_idle(listener, node)
        listener.clear()
        # 5 N m does not even hold the arm up: no catch is planned, nothing is sent.
        assert node.set_parameters([Parameter("torque_limit_nm", value=5.0)])[0].successful
        (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
        assert diag[-1][0] == DiagnosticStatus.ERROR, diag[-1][1]
        time.sleep(0.3)
        assert not listener.trajectories and not listener.efforts
    finally:
        node.set_parameters([Parameter("torque_limit_nm", value=0.0)])
    # A joint-rate limit shapes the plan itself; every published point keeps it.
    assert node.set_parameters([Parameter("velocity_limit_rad_s", value=15.0)])[0].successful
    try:
        (diag,) = _send_and_wait(node, listener, release_msg(ahead(node), PAPER))
        assert diag[-1][0] in (DiagnosticStatus.OK, DiagnosticStatus.WARN), diag[-1][1]
        assert listener.wait_for(lambda lst: lst.trajectories, 5)
        _, traj = listener.trajectories[-1]
        rates = np.array([p.velocities for p in traj.points])
        assert np.abs(rates).max() <= 15.0 * (1 + 1e-6)
        assert np.abs(rates).max() > 10.0  # the limit is active, not trivially kept
    finally:
        node.set_parameters([Parameter("velocity_limit_rad_s", value=0.0)])


def _joint_state(names, position, velocity, stamp):
    msg = JointState()
    msg.header.stamp = stamp
    msg.name, msg.position, msg.velocity = list(names), list(position), list(velocity)
    return msg


def test_bad_joint_states_get_an_error_and_nothing_is_sent(ros):
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    pub = listener.node.create_publisher(JointState, "joint_states", 10)
    stamp = listener.node.get_clock().now().to_msg()
    # Not destroyed at the end: destroying an entity while the spinning thread builds its
    # wait set kills that thread (rclpy InvalidHandle), and every later test hears nothing.
    assert listener.wait_for(lambda lst: pub.get_subscription_count() > 0, 10)
    node._throttled.clear()
    pub.publish(_joint_state(["joint1", "elbow", "joint3"], [0.0] * 3, [0.0] * 3, stamp))
    assert listener.wait_for(lambda lst: any(
        "joint_states ignored" in d.status[0].message and "lacks joint" in d.status[0].message
        for _, d in lst.diagnostics), 5)
    node._throttled.clear()
    pub.publish(_joint_state(["joint1", "joint2", "joint3"], [0.0, math.nan, 0.0],
                             [0.0] * 3, stamp))
    assert listener.wait_for(lambda lst: any(
        "NaN or infinite" in d.status[0].message for _, d in lst.diagnostics), 5)
    time.sleep(0.2)
    assert not listener.trajectories and not listener.efforts
    assert node.supervisor.in_force.joints is None  # nothing bad was taken as the arm's state


def test_estimates_going_back_in_time_are_ignored_with_a_warning(ros):
    node, listener = ros
    _wait_idle(listener, node)
    listener.clear()
    later = ahead(node, 1.5)
    earlier = ahead(node, 1.0)
    for stamp in (later, earlier):
        msg = release_msg(stamp, PAPER)
        msg.child_frame_id = "backwards"
        listener.release_pub.publish(msg)
    assert listener.wait_for(lambda lst: any(
        d.status[0].level == DiagnosticStatus.WARN and "going backwards" in d.status[0].message
        for _, d in lst.diagnostics), 10)
    assert listener.wait_for(lambda lst: lst.trajectories, 20)
    # The plan is the newer estimate's: it starts at that estimate's (later) release.
    assert time_to_ns(listener.trajectories[-1][1].header.stamp) == time_to_ns(later)


def _new_stream(node, listener) -> tuple[int, int, int]:
    """Once the node is idle: its next estimate's id, its rejections, a release 1.5 s ahead."""
    _wait_idle(listener, node)
    listener.clear()
    return (node._next_id, node.stats["rejected"],
            node.get_clock().now().nanoseconds + int(1.5e9))


def test_a_trackers_glitch_gets_a_warning_and_no_plan_goes_for_it(ros):
    """One estimate 0.3 m off its ball's track: a WARN, and the plans follow the ball."""
    node, listener = ros
    first, rejected, release_ns = _new_stream(node, listener)
    ball = TargetRelease(PAPER)
    glitch = 4
    for k in range(8):
        seen = ball.advanced(k * 0.01)
        position = np.add(seen.position_m, (0.3, 0.0, 0.0) if k == glitch else 0.0)
        msg = release_msg(ns_to_time(release_ns + k * 10_000_000), tuple(position),
                          seen.velocity_m_s)
        msg.child_frame_id = "glitchy"
        listener.release_pub.publish(msg)
        time.sleep(0.03)
    assert listener.wait_for(lambda lst: first + 7 in lst.diag_by_request(), 30)
    by_request = listener.diag_by_request()
    (level, message, values), = by_request[first + glitch]
    assert level == DiagnosticStatus.WARN and values["status"] == "outlier", message
    assert "ignored as an outlier of ball 'glitchy'" in message
    assert node.stats["rejected"] == rejected + 1
    # Every plan is of the ball on its track: none was made from the glitch.
    plans = [v for seq, rows in by_request.items() if seq >= first for _, _, v in rows
             if v.get("status") in ("solved", "iterated", "provisional")]
    assert plans and all(int(v["request_id"]) != first + glitch for v in plans)
    for v in plans:
        seen = json.loads(v["ball"])[:3]
        k = int(v["request_id"]) - first
        assert np.linalg.norm(np.subtract(seen, ball.position_at(k * 0.01))) < 0.02, v


def test_a_tracker_flooding_at_1khz_is_planned_from_its_newest_estimates(ros):
    """1000 estimates of one ball in one second: each is accounted for, the node goes on."""
    node, listener = ros
    first, rejected, release_ns = _new_stream(node, listener)
    began = time.monotonic()
    for k in range(1000):
        msg = release_msg(ns_to_time(release_ns + k * 1_000_000),
                          TargetRelease(PAPER).position_at(k * 1e-3))
        msg.twist.twist.linear.z = -9.81 * k * 1e-3
        msg.child_frame_id = "flood"
        listener.release_pub.publish(msg)
        while time.monotonic() < began + (k + 1) * 1e-3:
            pass
    last = first + 999
    assert listener.wait_for(lambda lst: node._next_id == last + 1, 20)

    def accounted(lst):
        seen = set()
        for _, d in lst.diagnostics:
            values = diagnostic_values(d)
            if "request_id" in values:
                seen.add(int(values["request_id"]))
            seen.update(absorbed_ids(values))
        return seen
    sup = node.supervisor

    def settled(lst):
        # Every estimate is reported, absorbed by a reported one, or counted as dropped
        # (the ball was past its last splice time when the worker reached it).
        return sup.stats["dropped"] + len(accounted(lst) & set(range(first, last + 1))) == 1000
    assert listener.wait_for(settled, 60), (sup.stats, len(accounted(listener)))
    assert node.stats["rejected"] == rejected and listener.trajectories
    got = accounted(listener) & set(range(first, last + 1))
    top = max(got)
    assert set(range(first, top + 1)) <= got  # no gap up to the newest reported
    assert top - first + 1 + sup.stats["dropped"] >= 1000


def test_incompatible_qos_peers_are_named_with_the_override_that_connects_them():
    """A best-effort tracker, a volatile obstacle publisher, a latched trajectory reader.

    ROS 2 connects none of them to the node's defaults, silently but for a WARN. The node
    names each in an ERROR diagnostic with the start-up ``qos_overrides`` parameter that
    connects it, and a node started with that override plans the best-effort estimates.
    """
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    common = [Parameter("latency_margin_s", value=0.3),
              Parameter("start_from", value="home"), Parameter("solution_library", value="")]
    nodes, spinner = [], None
    try:
        strict = PlannerNode(context=context, parameter_overrides=common)
        nodes.append(strict)
        loose = PlannerNode(context=context, namespace="loose", parameter_overrides=[
            *common, Parameter("qos_overrides./loose/target_release.subscription.reliability",
                               value="best_effort")])
        nodes.append(loose)
        # One node's override is its own: rclpy applies overrides to the profile given.
        from dcnlp_planner.ros import node as node_module
        assert node_module.REQUESTS.reliability == ReliabilityPolicy.RELIABLE
        reliability = {s.topic_name: s.qos_profile.reliability
                       for n in (strict, loose) for s in n.subscriptions}
        assert reliability["/target_release"] == ReliabilityPolicy.RELIABLE
        assert reliability["/loose/target_release"] == ReliabilityPolicy.BEST_EFFORT
        cell = rclpy.create_node("cell", context=context)
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        tracker = cell.create_publisher(Odometry, "target_release", best_effort)
        loose_tracker = cell.create_publisher(Odometry, "loose/target_release", best_effort)
        cell.create_publisher(MarkerArray, "obstacles", QoSProfile(depth=1))
        cell.create_subscription(JointTrajectory, "joint_trajectory", lambda m: None,
                                 QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        listener, there = Listener(context), Listener(context, namespace="loose")
        spinner = Spinner(context, strict, loose, cell, listener.node, there.node)
        wanted = ["qos_overrides./target_release.subscription.reliability:=best_effort",
                  "qos_overrides./obstacles.subscription.durability:=volatile",
                  "qos_overrides./joint_trajectory.publisher.durability:=transient_local"]

        def errors(lst):
            return [d.status[0].message for _, d in lst.diagnostics
                    if d.status[0].level == DiagnosticStatus.ERROR]
        assert listener.wait_for(lambda lst: all(any(w in e for e in errors(lst))
                                                 for w in wanted), 20), errors(listener)
        assert not any("/loose/target_release" in e for e in errors(listener))
        time.sleep(0.5)
        tracker.publish(release_msg(ahead(strict), PAPER))
        loose_tracker.publish(release_msg(ahead(loose), PAPER))
        assert there.wait_for(lambda lst: lst.trajectories, 20)
        assert loose.stats["received"] == 1 and strict.stats["received"] == 0
    finally:
        tear_down(context, nodes, spinner)
