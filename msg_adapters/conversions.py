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

"""ROS 2 messages <-> dcnlp_planner's typed data. Pure functions: no node, no spinning.

Inputs are validated here and refused with :class:`~dcnlp_planner.errors.InvalidInputError`
and a message saying what was wrong, so the node only has to turn the error into an ERROR
diagnostic.
"""

from __future__ import annotations

from array import array
import json
import math
from typing import Mapping, Sequence

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from nav_msgs.msg import Odometry
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from dcnlp_planner.errors import InvalidInputError
from dcnlp_planner.core.problem import Sphere, TargetRelease
from dcnlp_planner.core.nlp import WarmStart
from dcnlp_planner.supervisor.catch import BallEstimate, JointMeasurement

ObstacleKey = tuple[str, int]
#: Largest sphere radius (m) accepted from a marker: anything larger is a unit mistake.
MAX_MARKER_RADIUS_M = 100.0
#: Scale components of a SPHERE marker must agree to this (m).
SCALE_TOLERANCE_M = 1e-6
DIAGNOSTIC_NAME = "dcnlp_planner: interception plan"


def time_to_ns(stamp: Time) -> int:
    """Nanoseconds since the epoch of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_time(ns: int) -> Time:
    """``builtin_interfaces/Time`` of a nanosecond count (>= 0)."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def seconds_to_duration(seconds: float) -> Duration:
    """``builtin_interfaces/Duration`` of a non-negative number of seconds."""
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _finite(values: Sequence[float], what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) for v in out):
        raise InvalidInputError(f"{what} has a NaN or infinite component: {out}")
    return out


def release_from_odometry(msg, base_frame: str) -> tuple[TargetRelease, int]:
    """Read a planning request from ``nav_msgs/Odometry``: (release, stamp in ns).

    ``header.frame_id`` must be ``base_frame`` (no tf2 here); a zero stamp means "now" and
    comes back as 0. The pose's orientation and the twist's angular part are ignored.
    """
    frame = msg.header.frame_id
    if frame != base_frame:
        raise InvalidInputError(
            f"target_release is in frame {frame!r} but the planner works in {base_frame!r}: "
            f"express the release in {base_frame!r} (there is no tf2 lookup)")
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    position = _finite((p.x, p.y, p.z), "target_release position")
    velocity = _finite((v.x, v.y, v.z), "target_release velocity")
    if max(abs(c) for c in velocity) > 100.0:
        raise InvalidInputError(
            f"target_release velocity {velocity} m/s is beyond 100 m/s: check the units")
    if max(abs(c) for c in position) > 1000.0:
        raise InvalidInputError(
            f"target_release position {position} m is beyond 1 km: check the units")
    return TargetRelease(position, velocity), time_to_ns(msg.header.stamp)


def _largest_variance(covariance, what: str) -> float | None:
    """Return the largest position (or linear) variance of a 6x6 row-major covariance.

    In m^2 or (m/s)^2; None when the tracker sends none (all zeros, ROS's "unknown").
    """
    values = [float(v) for v in covariance]
    if not all(math.isfinite(v) for v in values):
        raise InvalidInputError(f"{what} holds a NaN or infinite entry: the estimate is "
                                "refused (send zeros for an unknown covariance)")
    if not any(values):
        return None
    diagonal = [values[7 * i] for i in range(3)]
    if min(diagonal) < 0.0:
        raise InvalidInputError(f"{what} has a negative variance on its diagonal: {diagonal}")
    return max(diagonal)


def estimate_from_odometry(msg, base_frame: str, sequence: int, now_ns: int) -> BallEstimate:
    """Read a tracker estimate from ``nav_msgs/Odometry``.

    The ball's state at ``header.stamp`` (zero: ``now_ns``) from ``pose.pose.position`` and
    ``twist.twist.linear``; ``child_frame_id`` is the tracker's target id (empty: none);
    the position and linear-velocity blocks of ``pose.covariance`` and
    ``twist.covariance`` widen the identity gate.
    """
    release, stamp = release_from_odometry(msg, base_frame)
    pos_var = _largest_variance(msg.pose.covariance, "pose.covariance")
    vel_var = _largest_variance(msg.twist.covariance, "twist.covariance")
    return BallEstimate(
        sequence=sequence, stamp_ns=stamp or now_ns, release=release,
        target_id=str(msg.child_frame_id),
        position_sigma_m=None if pos_var is None else math.sqrt(pos_var),
        velocity_sigma_m_s=None if vel_var is None else math.sqrt(vel_var))


def ball_estimate_odometry(position_m: Sequence[float], velocity_m_s: Sequence[float],
                           stamp_ns: int, frame_id: str = "base_link", target_id: str = "",
                           sigma_m: float = 0.0, sigma_m_s: float = 0.0) -> Odometry:
    """Build a tracker's estimate as the planner reads it on ``target_release``.

    ``target_id`` goes to ``child_frame_id``; ``sigma_m`` (m) and ``sigma_m_s`` (m/s) to the
    position and linear-velocity variances of the pose and twist covariances (left all
    zero, "unknown", when 0).
    """
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.header.stamp = ns_to_time(stamp_ns)
    msg.child_frame_id = target_id
    for sigma, cov_of in ((sigma_m, msg.pose), (sigma_m_s, msg.twist)):
        if sigma > 0:
            cov = [0.0] * 36
            for i in range(3):
                cov[7 * i] = float(sigma) ** 2
            cov_of.covariance = cov
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    p.x, p.y, p.z = (float(c) for c in position_m)
    v.x, v.y, v.z = (float(c) for c in velocity_m_s)
    msg.pose.pose.orientation.w = 1.0
    return msg


def joint_state_message(joint_names: Sequence[str], stamp_ns: int, q, qd, effort) -> JointState:
    """Measured joint positions (rad), rates (rad/s) and efforts (N m) as a JointState."""
    msg = JointState()
    msg.header.stamp = ns_to_time(stamp_ns)
    msg.name = list(joint_names)
    msg.position = [float(v) for v in q]
    msg.velocity = [float(v) for v in qd]
    msg.effort = [float(v) for v in effort]
    return msg


def joint_measurement(msg: JointState, joint_names: Sequence[str]) -> JointMeasurement:
    """Read our three joints from ``sensor_msgs/JointState`` (other joints are ignored).

    Every joint of ``joint_names`` must be present with a finite position and velocity.
    """
    names = list(msg.name)
    missing = [n for n in joint_names if n not in names]
    if missing:
        raise InvalidInputError(
            f"joint_states lacks joint(s) {missing} (it names {names}): check joint_names")
    if len(msg.position) != len(names) or len(msg.velocity) != len(names):
        raise InvalidInputError(
            f"joint_states has {len(names)} names but {len(msg.position)} positions and "
            f"{len(msg.velocity)} velocities: positions and velocities are both needed")
    state = []
    for n in joint_names:
        i = names.index(n)
        state += [float(msg.position[i]), float(msg.velocity[i])]
    if not all(math.isfinite(v) for v in state):
        raise InvalidInputError(f"joint_states has a NaN or infinite value: {state}")
    return JointMeasurement(time_to_ns(msg.header.stamp), tuple(state))


def _sphere_from_marker(marker: Marker, base_frame: str) -> Sphere:
    where = f"marker ({marker.ns!r}, {marker.id})"
    if marker.type != Marker.SPHERE:
        raise InvalidInputError(f"{where} has type {marker.type}; only SPHERE (2) is an obstacle")
    if marker.header.frame_id not in ("", base_frame):
        raise InvalidInputError(
            f"{where} is in frame {marker.header.frame_id!r}, expected {base_frame!r}")
    scale = _finite((marker.scale.x, marker.scale.y, marker.scale.z), f"{where} scale")
    if max(scale) - min(scale) > SCALE_TOLERANCE_M:
        raise InvalidInputError(
            f"{where} has unequal scale {scale}: an obstacle must be a sphere (x = y = z)")
    radius = scale[0] / 2.0
    if not 0.0 < radius <= MAX_MARKER_RADIUS_M:
        raise InvalidInputError(
            f"{where} radius {radius} m (scale.x / 2) must be in (0, {MAX_MARKER_RADIUS_M}] m")
    o = marker.pose.orientation
    _finite((o.x, o.y, o.z, o.w), f"{where} orientation")
    p = marker.pose.position
    return Sphere(_finite((p.x, p.y, p.z), f"{where} position"), radius)


def apply_marker_array(current: Mapping[ObstacleKey, Sphere], msg: MarkerArray,
                       base_frame: str, max_obstacles: int) -> dict[ObstacleKey, Sphere]:
    """Return the obstacle set after ``msg``; ``current`` is not modified.

    ADD/MODIFY insert or replace by (ns, id), DELETE removes (an unknown id is ignored, as
    RViz does), DELETEALL clears everything before the markers after it. The message is
    applied whole or not at all: one bad marker refuses it and the previous set stays.
    """
    out = dict(current)
    for marker in msg.markers:
        key = (marker.ns, int(marker.id))
        if marker.action == Marker.DELETEALL:
            out.clear()
        elif marker.action == Marker.DELETE:
            out.pop(key, None)
        elif marker.action == Marker.ADD:  # ADD and MODIFY share the value 0
            out[key] = _sphere_from_marker(marker, base_frame)
        else:
            raise InvalidInputError(
                f"marker ({marker.ns!r}, {marker.id}) has unknown action {marker.action}")
    if len(out) > max_obstacles:
        raise InvalidInputError(
            f"{len(out)} obstacles after this MarkerArray, but the planner holds at most "
            f"{max_obstacles}: delete some or raise max_obstacles")
    return out


def spheres_from_parameter(values: Sequence[float]) -> tuple[Sphere, ...]:
    """Read static obstacles from a flat ``[x, y, z, r, ...]`` parameter (m)."""
    if len(values) % 4:
        raise InvalidInputError(
            f"static_obstacles needs groups of four numbers (x, y, z, r), got {len(values)}")
    return tuple(Sphere(tuple(values[i:i + 3]), values[i + 3]) for i in range(0, len(values), 4))


def joint_trajectory(sol, joint_names: Sequence[str], start_ns: int, frame_id: str = "",
                     braking=None) -> JointTrajectory:
    """One point per node, with positions, velocities, accelerations, effort and time.

    The acceleration and effort at a node are those of the segment that starts there (the
    last node repeats the last segment's torque, whose acceleration it reached). With a
    braking phase its nodes follow the intercept.
    """
    msg = JointTrajectory()
    msg.header.stamp = ns_to_time(start_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = list(joint_names)
    n = sol.segments
    tau = np.asarray(sol.tau)[np.minimum(np.arange(n + 1), n - 1)]
    rows = [(sol.q, sol.qd, _node_accelerations(sol), tau, np.asarray(sol.t_s))]
    if braking is not None:
        k = np.arange(1, len(braking.t_s))
        rows.append((braking.q[k], braking.qd[k], braking.qdd[k],
                     braking.tau[np.minimum(k, len(braking.tau) - 1)],
                     sol.tf_s + np.asarray(braking.t_s)[k]))
    points = msg.points
    for q, qd, qdd, effort, t in rows:
        ns = np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64).tolist()
        for values in zip(q.tolist(), qd.tolist(), np.asarray(qdd).tolist(),
                          np.asarray(effort).tolist(), ns):
            points.append(_trajectory_point(*values))
    return msg


def _trajectory_point(positions, velocities, accelerations, effort,
                      ns: int) -> JointTrajectoryPoint:
    """Build a JointTrajectoryPoint of finite floats straight into its fields' slots.

    Every update publishes a trajectory of about 50 points. The generated constructor and
    setters (type checks, a Duration built twice, an import per point) took 20 us a point,
    1-2 ms of an update's 10 ms budget; the slots take 3 us. ``test_adapters`` checks that
    the result equals the constructor's, field for field, so a change of the generated
    classes' layout fails a test instead of a message.
    """
    point = object.__new__(JointTrajectoryPoint)
    point._check_fields = False
    point._positions = array("d", positions)
    point._velocities = array("d", velocities)
    point._accelerations = array("d", accelerations)
    point._effort = array("d", effort)
    stamp = object.__new__(Duration)
    stamp._check_fields = False
    stamp._sec, stamp._nanosec = divmod(ns, 1_000_000_000)
    point._time_from_start = stamp
    return point


def _node_accelerations(sol) -> np.ndarray:
    """Joint accelerations at the nodes, from the node velocities (central differences)."""
    return np.gradient(sol.qd, sol.t_s, axis=0)


def effort_command(torques: Sequence[float]) -> Float64MultiArray:
    """Build a ``JointGroupEffortController`` command: one torque (N m) per joint."""
    values = [float(v) for v in torques]
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise InvalidInputError(f"an effort command needs 3 finite torques, got {values}")
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="joints", size=3, stride=3)]
    msg.data = values
    return msg


#: Labels of a recorded solver start, in the order its vectors are concatenated.
START_LAYOUT = ("w", "lam_w", "lam_g")


def solver_start(start: WarmStart) -> Float64MultiArray:
    """Pack a solver's primal-dual start point into one array, a labelled dimension a part.

    The parts: the decision vector, its bound multipliers, the constraint multipliers.
    """
    parts = [np.asarray(getattr(start, name), dtype=float).ravel() for name in START_LAYOUT]
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=int(p.size), stride=int(p.size))
                      for label, p in zip(START_LAYOUT, parts)]
    msg.data = np.concatenate(parts).tolist()
    return msg


def solver_start_from(msg: Float64MultiArray) -> WarmStart:
    """Read back what :func:`solver_start` packed; refuse any other layout."""
    labels = tuple(d.label for d in msg.layout.dim)
    sizes = [int(d.size) for d in msg.layout.dim]
    data = np.asarray(msg.data, dtype=float)
    if labels != START_LAYOUT or sum(sizes) != data.size:
        raise InvalidInputError(
            f"a solver start needs dimensions {list(START_LAYOUT)} adding up to its data, got "
            f"{list(labels)} of sizes {sizes} for {data.size} values")
    w, lam_w, lam_g = np.split(data, np.cumsum(sizes)[:2])
    return WarmStart(w, lam_w, lam_g)


def spheres_json(spheres: Sequence[Sphere]) -> str:
    """Spheres as JSON ``[[x, y, z, r], ...]`` (m), exactly as planned (17 digits)."""
    return json.dumps([[*map(float, s.center_m), float(s.radius_m)] for s in spheres])


def spheres_from_json(text: str) -> tuple[Sphere, ...]:
    """Read what :func:`spheres_json` wrote."""
    return tuple(Sphere(tuple(v[:3]), v[3]) for v in json.loads(text))


def _marker(ns: str, mid: int, mtype: int, frame_id: str, stamp_ns: int) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = ns_to_time(stamp_ns)
    m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
    m.pose.orientation.w = 1.0
    return m


def _points(rows) -> list[Point]:
    """Rows of x, y, z (m) as marker points."""
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in rows]


def plan_markers(sol, model, frame_id: str, stamp_ns: int,
                 obstacles: Sequence[Sphere], braking=None) -> MarkerArray:
    """Ball path, planned end-effector path, intercept point and obstacles, for RViz.

    With ``braking`` (the stop after the catch: its ``t_s`` and ``q``), also the end
    effector's path to rest (``stop_path``) and a label at the catch (``catch``) that says
    which mode planned, the relative speed at the catch (m/s) and when the arm is at rest.
    """
    clear = Marker()
    clear.action = Marker.DELETEALL
    out = MarkerArray(markers=[clear])
    ball = _marker("ball_path", 0, Marker.LINE_STRIP, frame_id, stamp_ns)
    ball.scale.x = 0.01
    ball.color.r, ball.color.g, ball.color.a = 1.0, 0.6, 1.0
    ball.points = _points(sol.request.release.position_at(sol.t_s, sol.request.gravity_m_s2))
    ee = _marker("end_effector_path", 0, Marker.LINE_STRIP, frame_id, stamp_ns)
    ee.scale.x = 0.01
    ee.color.b, ee.color.g, ee.color.a = 1.0, 0.4, 1.0
    ee.points = _points(model.end_effectors(sol.q))
    hit = _marker("intercept", 0, Marker.SPHERE, frame_id, stamp_ns)
    hit.pose.position = Point(x=float(sol.intercept_point_m[0]), y=float(sol.intercept_point_m[1]),
                              z=float(sol.intercept_point_m[2]))
    hit.scale.x = hit.scale.y = hit.scale.z = 0.06
    hit.color.r, hit.color.a = 1.0, 1.0
    out.markers += [ball, ee, hit]
    label = _marker("catch", 0, Marker.TEXT_VIEW_FACING, frame_id, stamp_ns)
    label.pose.position = Point(x=hit.pose.position.x, y=hit.pose.position.y,
                                z=hit.pose.position.z + 0.15)
    label.scale.z = 0.06
    label.color.r = label.color.g = label.color.b = label.color.a = 1.0
    speed = sol.catch_relative_speed_m_s
    label.text = f"{sol.terminal} catch at t_f = {sol.tf_s:.3f} s" + (
        f", {speed:.2f} m/s relative" if math.isfinite(speed) else "")
    if braking is not None:
        stop = _marker("stop_path", 0, Marker.LINE_STRIP, frame_id, stamp_ns)
        stop.scale.x = 0.01
        stop.color.g, stop.color.a = 0.8, 1.0
        stop.points = _points(model.end_effectors(braking.q))
        out.markers.append(stop)
        label.text += f"; at rest {sol.tf_s + float(braking.t_s[-1]):.3f} s after the start"
    out.markers.append(label)
    for i, s in enumerate(obstacles):
        m = _marker("obstacles", i, Marker.SPHERE, frame_id, stamp_ns)
        m.pose.position = Point(x=s.center_m[0], y=s.center_m[1], z=s.center_m[2])
        m.scale.x = m.scale.y = m.scale.z = 2.0 * s.radius_m
        m.color.r, m.color.a = 0.8, 0.35
        out.markers.append(m)
    return out


LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR}


def diagnostic(level: str, message: str, values: Mapping[str, object], stamp_ns: int,
               hardware_id: str = "", name: str = DIAGNOSTIC_NAME) -> DiagnosticArray:
    """One status (OK, WARN or ERROR) for one request, with its figures as key/values."""
    status = DiagnosticStatus()
    status.level = LEVELS[level]
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    out = DiagnosticArray()
    out.header.stamp = ns_to_time(stamp_ns)
    out.status = [status]
    return out


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.9g}"  # enough for replay to compare plans to 1e-8
    return str(value)


def diagnostic_values(msg: DiagnosticArray) -> dict[str, str]:
    """Key/values of the first status of a DiagnosticArray (for tests and replay)."""
    return {kv.key: kv.value for kv in msg.status[0].values}
