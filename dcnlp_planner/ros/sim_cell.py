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


"""The simulated cell as a ROS 2 node: ``ros2 run dcnlp_planner sim_cell``.

It is what a real cell publishes and listens to, with MuJoCo in place of the hardware:

* ``effort_commands`` (std_msgs/Float64MultiArray) in: a JointGroupEffortController. Each
  command of three finite torques (N m) is held from its arrival; any other is ignored with
  an ERROR diagnostic (at most one a second); when commands stop, the last one is held and a
  diagnostic says so.
* ``joint_states`` (sensor_msgs/JointState) out, at ``joint_state_rate_hz``, stamped with
  the simulated time of the state; MuJoCo steps at ``physics_rate_hz`` in real time.
* ``target_release`` (nav_msgs/Odometry) out: the tracker's estimates of each thrown ball,
  at ``tracker.rate_hz``, with ``tracker.noise_m`` of Gaussian position noise, published
  ``tracker.latency_s`` after their stamps, with the throw's id in ``child_frame_id``.
* ``/diagnostics`` out: one status per throw (caught or not, its closest approach), and
  ``summary_path`` (JSON) at the end.

Parameters are start-up only (read-only); bad ones stop the node with exit 2 and a message.
The arm, the throws and the score live in :mod:`dcnlp_planner.sim`; this node only keeps the
wall clock, the threads and the messages.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.ros.spinning import log_at, run_node, shorten_gil_switch
from dcnlp_planner.sim.cell import CellRun, CellSettings, ThrowResult
from dcnlp_planner.sim.throws import DISTRIBUTIONS, throws
from msg_adapters import conversions as conv

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: The planner reads estimates with a deep history; so does this publisher keep them.
ESTIMATES = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTIC_NAME = "dcnlp sim_cell: throw"
#: A physics loop that falls this far behind the wall clock (s) says so once.
BEHIND_S = 0.02


def _declarations() -> list[tuple[str, object, str]]:
    d = CellSettings()
    return [
        ("throws", 10, "balls to throw, one after another"),
        ("distribution", "mixed", f"throw distribution: {', '.join(DISTRIBUTIONS)}"),
        ("seed", 0, "seed of the throws and of the tracker noise"),
        ("tracker.rate_hz", d.tracker_rate_hz, "tracker estimates per second (Hz)"),
        ("tracker.noise_m", d.noise_m, "position noise, standard deviation (m)"),
        ("tracker.outlier_rate", d.outlier_rate, "probability that an estimate is a glitch, "
         "moved 0.3 m in a random direction"),
        ("tracker.latency_s", d.latency_s, "estimate stamp to its publication (s)"),
        ("tracker.ids", d.tracker_ids,
         "the tracker names each ball in child_frame_id (false: empty ids)"),
        ("catch_radius_m", d.catch_radius_m, "end effector this near the ball: caught (m)"),
        ("physics_rate_hz", d.physics_rate_hz, "MuJoCo steps (and controller updates) per s"),
        ("joint_state_rate_hz", d.joint_state_rate_hz, "joint_states per second (Hz)"),
        ("home_position", list(d.home_position), "the arm's reset posture (rad)"),
        ("lead_s", d.lead_s, "reset to release (s)"),
        ("settle_s", d.settle_s, "end of a throw to the next reset (s)"),
        ("command_timeout_s", d.command_timeout_s, "silence after which the cell says so (s)"),
        ("gravity_m_s2", d.gravity_m_s2, "along -z of base_frame (m/s^2)"),
        ("start_delay_s", 1.0, "start to the first reset, after a planner is seen (s)"),
        ("wait_for_planner_s", 120.0, "how long to wait for a target_release reader (s)"),
        ("summary_path", "", "write the throws' scores here as JSON ('' = do not)"),
        ("base_frame", "base_link", "frame of the estimates"),
        ("joint_names", ["joint1", "joint2", "joint3"], "names in joint_states"),
        ("ball.radius_m", d.ball_radius_m, "the ball's radius (m): a tennis ball's"),
        ("ball.mass_kg", d.ball_mass_kg, "the ball's mass (kg)"),
        ("capture_radius_m", d.capture_radius_m,
         "the gripper closes on a ball whose centre is this near the end effector (m)"),
        ("capture_speed_m_s", d.capture_speed_m_s,
         "... moving at most this fast relative to it (m/s)"),
        ("grip_force_n", d.grip_force_n, "the gripper lets go above this force (N)"),
        ("obstacles", [0.0] * 0, "spheres in the cell: flat [x, y, z, r, ...] (m)"),
    ]


class SimCellNode(Node):
    """MuJoCo arm under effort commands, a tracker of thrown balls, and their scores."""

    def __init__(self, keep_paths: bool = False, **kwargs) -> None:
        super().__init__("dcnlp_sim_cell", **kwargs)
        # An effort command is applied from when its callback runs: it must not wait 5 ms
        # for the GIL behind the physics thread.
        shorten_gil_switch()
        self._keep_paths = keep_paths
        for name, default, text in _declarations():
            if isinstance(default, list) and not default:
                # An empty list would be typed a byte array (rclpy types by the default).
                default = Parameter.Type.DOUBLE_ARRAY
            try:
                self.declare_parameter(name, default,
                                       ParameterDescriptor(description=text, read_only=True))
            except InvalidParameterTypeException as err:
                raise DcnlpError(f"bad sim_cell parameter {name}: {err}") from err
        p = {name: self._parameters[name].value for name, _, _ in _declarations()}
        try:
            settings = CellSettings(
                physics_rate_hz=float(p["physics_rate_hz"]),
                joint_state_rate_hz=float(p["joint_state_rate_hz"]),
                tracker_rate_hz=float(p["tracker.rate_hz"]), noise_m=float(p["tracker.noise_m"]),
                outlier_rate=float(p["tracker.outlier_rate"]),
                latency_s=float(p["tracker.latency_s"]), tracker_ids=bool(p["tracker.ids"]),
                catch_radius_m=float(p["catch_radius_m"]),
                home_position=tuple(float(v) for v in p["home_position"]),
                lead_s=float(p["lead_s"]), settle_s=float(p["settle_s"]),
                command_timeout_s=float(p["command_timeout_s"]),
                gravity_m_s2=float(p["gravity_m_s2"]),
                ball_radius_m=float(p["ball.radius_m"]), ball_mass_kg=float(p["ball.mass_kg"]),
                capture_radius_m=float(p["capture_radius_m"]),
                capture_speed_m_s=float(p["capture_speed_m_s"]),
                grip_force_n=float(p["grip_force_n"]),
                obstacles=conv.spheres_from_parameter(list(p["obstacles"] or [])))
        except (TypeError, ValueError) as err:
            raise DcnlpError(f"bad sim_cell parameter: {err}") from err
        if len(p["joint_names"]) != 3:
            raise DcnlpError(f"joint_names must name 3 joints, got {p['joint_names']!r}")
        self._throws = throws(p["throws"], p["distribution"], p["seed"],
                              gravity_m_s2=settings.gravity_m_s2, obstacles=settings.obstacles)
        self._params = p
        self._settings = settings
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.done = threading.Event()
        #: The cell's run (None until a planner is seen) and its clock's origin (ns, ROS time).
        self.run: CellRun | None = None
        self.t0_ns = 0
        self._last_ignored_s = -math.inf
        self.pub_js = self.create_publisher(JointState, "joint_states", RELIABLE)
        self.pub_est = self.create_publisher(Odometry, "target_release", ESTIMATES)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.sub_effort = self.create_subscription(Float64MultiArray, "effort_commands",
                                                   self._on_effort, RELIABLE)
        catchable = sum(t.catchable for t in self._throws)
        self.get_logger().info(
            f"{len(self._throws)} throws of '{p['distribution']}' (seed {p['seed']}), "
            f"{catchable} catchable; tracker {settings.tracker_rate_hz:g} Hz, "
            f"{settings.noise_m * 1e3:g} mm, {settings.latency_s * 1e3:g} ms")
        self._thread = threading.Thread(target=self._loop, name="dcnlp-sim", daemon=True)
        self._thread.start()

    @property
    def cell_settings(self) -> CellSettings:
        """What the cell's parameters set: its tracker, ball, gripper and physics."""
        return self._settings

    def _now_s(self) -> float:
        return (self.get_clock().now().nanoseconds - self.t0_ns) * 1e-9

    def _on_effort(self, msg: Float64MultiArray) -> None:
        with self._lock:
            run = self.run
            if run is None:
                return
            why = run.command(list(msg.data), self._now_s())
        if why is not None and run.time_s - self._last_ignored_s >= 1.0:
            self._last_ignored_s = run.time_s
            self._diag("ERROR", f"effort command ignored: {why}", {"values": len(msg.data)})

    def _diag(self, level: str, message: str, values: dict) -> None:
        log_at(self.get_logger(), level, message)
        self.pub_diag.publish(conv.diagnostic(level, message, values,
                                              self.get_clock().now().nanoseconds,
                                              name=DIAGNOSTIC_NAME))

    def _wait_for_planner(self) -> bool:
        """Wait until a planner reads the estimates *and* its commands can reach the arm.

        Discovery matches the two directions separately: measured in the test suite, a
        throw began before the planner's effort publisher had matched this subscription,
        and its commands (53 of them, on other runs) were lost: 0 reached the arm.
        """
        end = time.monotonic() + float(self._params["wait_for_planner_s"])
        while (self.pub_est.get_subscription_count() == 0
               or self.sub_effort.get_publisher_count() == 0):
            if self._stop.is_set() or time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def _loop(self) -> None:
        if not self._wait_for_planner():
            if not self._stop.is_set():
                self._diag("ERROR", "no planner reads target_release: nothing thrown", {})
            self.done.set()
            return
        self.t0_ns = self.get_clock().now().nanoseconds
        with self._lock:
            self.run = CellRun(self._throws, self._settings, self._params["seed"],
                               start_s=float(self._params["start_delay_s"]),
                               keep_paths=self._keep_paths)
        names = list(self._params["joint_names"])
        frame = self._params["base_frame"]
        behind_said = False
        while not self._stop.is_set():
            now = self._now_s()
            with self._lock:
                out = self.run.advance(now)
                done = self.run.done
            for stamp_s, q, qd, tau in out["joint_states"]:
                self.pub_js.publish(conv.joint_state_message(
                    names, self.t0_ns + int(stamp_s * 1e9), q, qd, tau))
            for est in out["estimates"]:
                self.pub_est.publish(conv.ball_estimate_odometry(
                    est.position_m, est.velocity_m_s, self.t0_ns + int(est.stamp_s * 1e9),
                    frame, est.target_id, est.sigma_m, est.sigma_m_s))
            for text in out["events"]:
                self._diag("OK", text, {})
            for result in out["results"]:
                self._report(result)
            if done:
                self._finish()
                return
            now = self._now_s()
            lag = now - self.run.time_s
            if lag > BEHIND_S and not behind_said:
                behind_said = True
                self.get_logger().warning(
                    f"the physics runs {lag * 1e3:.0f} ms behind the wall clock")
            # Commands carry their arrival time, so stepping in bursts up to the next
            # sample keeps each one applied from its own millisecond; waking every step
            # would cost the planner's core its time.
            with self._lock:
                due = self.run.next_event_s()
            time.sleep(min(max(due - now, 0.0), 0.01))

    def _report(self, r: ThrowResult) -> None:
        if r.collision:
            level, text = "ERROR", (f"throw {r.throw}: a link entered a sphere "
                                    f"({r.min_clearance_m * 1e3:.0f} mm)")
        elif r.held:
            level, text = "OK", (f"throw {r.throw} held: captured {r.capture_s:.3f} s after "
                                 f"release at {r.capture_speed_m_s:.2f} m/s relative")
        elif r.caught:
            level, text = ("WARN" if r.catchable else "OK"), (
                f"throw {r.throw} met {r.catch_s:.3f} s after release, not held: {r.grip}")
        elif r.catchable:
            level, text = "WARN", f"throw {r.throw} missed by {r.miss_m * 1e3:.1f} mm"
        else:
            level, text = "OK", (f"throw {r.throw} was out of reach and not caught (closest "
                                 f"{r.miss_m:.2f} m)")
        self._diag(level, text, r.as_dict())

    def _finish(self) -> None:
        results = self.run.results
        summary = summarize(results, self._settings, self._params)
        self._diag("OK", f"all {len(results)} throws done: {summary['held']} of "
                         f"{summary['catchable']} catchable held, {summary['caught']} met",
                   summary_values(summary))
        path = self._params["summary_path"]
        if path:
            try:
                os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
                with open(path, "w") as f:
                    json.dump(summary, f, indent=1)
            except OSError as err:
                self._diag("ERROR", f"could not write the summary to {path}: {err}", {})
        self.done.set()

    def shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.pub_diag.wait_for_all_acked(Duration(seconds=1.0))


def summarize(results: list[ThrowResult], settings: CellSettings, params: dict) -> dict:
    """Sum up a run: catch rate over the catchable throws, the misses, each throw."""
    import numpy as np
    catchable = [r for r in results if r.catchable]
    caught = [r for r in catchable if r.caught]
    held = [r for r in catchable if r.held]
    misses = [r.miss_m for r in catchable]
    # The relative speed a gripper had to take: at the capture, else where the end effector
    # came nearest the ball; over the catchable throws that came within the catch radius.
    speeds = [r.relative_speed_m_s for r in catchable
              if r.caught and math.isfinite(r.relative_speed_m_s)]
    energies = [r.energy_j for r in held if math.isfinite(r.energy_j)]
    clearances = [r.min_clearance_m for r in results if math.isfinite(r.min_clearance_m)]

    def stat(values, how):
        return float(how(values)) if values else None
    return {
        "throws": len(results), "catchable": len(catchable), "caught": len(caught),
        "catch_rate": len(caught) / len(catchable) if catchable else None,
        "held": len(held), "held_rate": len(held) / len(catchable) if catchable else None,
        "relative_speed_m_s_p50": stat(speeds, np.median),
        "relative_speed_m_s_max": stat(speeds, max),
        "energy_j_p50": stat(energies, np.median),
        "collisions": sum(r.collision for r in results),
        "min_clearance_m": stat(clearances, min),
        "obstacles": [[*o.center_m, o.radius_m] for o in settings.obstacles],
        "caught_uncatchable": sum(r.caught for r in results if not r.catchable),
        "miss_m_p50": float(np.median(misses)) if misses else None,
        "miss_m_max": float(max(misses)) if misses else None,
        "catch_radius_m": settings.catch_radius_m, "distribution": params["distribution"],
        "seed": params["seed"], "tracker_rate_hz": settings.tracker_rate_hz,
        "noise_m": settings.noise_m, "outlier_rate": settings.outlier_rate,
        "latency_s": settings.latency_s, "tracker_ids": settings.tracker_ids,
        "physics_rate_hz": settings.physics_rate_hz,
        "per_throw": [r.as_dict() for r in results]}


def summary_values(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "per_throw"}


def main(args=None) -> None:
    run_node(SimCellNode, "sim_cell", args, done=lambda node: node.done.is_set())


if __name__ == "__main__":
    main()
