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

"""The ROS 2 planner node: ``ros2 run dcnlp_planner planner_node``.

Thin by design: messages become typed data in :mod:`msg_adapters`, plans come from
:class:`~dcnlp_planner.core.solver.InterceptPlanner`, the torque schedule from
:mod:`dcnlp_planner.core.execution`. What lives here is threading and timing:

* Solving runs in a worker thread, never in the executor. Requests are latest-wins: a
  request still waiting when a newer one arrives is *superseded* (WARN diagnostic), and so is
  a plan that finishes after a newer release came in. Every request gets one diagnostic.
* Latency compensation: a plan starts at ``now + expected solve time + latency_margin_s``,
  from the ball state predicted for that instant and the arm state the running plan (if any)
  predicts for it. A plan that is ready after its own start time is refused (deadline).
* Torques stream from a separate thread, one command per segment at its start time, then a
  hold command. A new plan replaces the stream from its own start time on.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
import json
import os
import signal
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from dcnlp_planner.core.execution import (braking_phase, command_schedule, limit_violation,
                                          state_at)
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.errors import DcnlpError, InvalidInputError, UnreachableTargetError
from dcnlp_planner.ros import parameters
from dcnlp_planner.ros.streamer import TorqueStreamer
from msg_adapters import conversions as conv

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: Releases: a deep reader history, so a burst is answered request by request (latest
#: wins) instead of being cut down by DDS before the node sees it.
REQUESTS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A plan ready after its own start time is re-planned from a later start this often.
MAX_PLAN_ATTEMPTS = 3
#: A release stamped further ahead than this (s) is refused: a clock or unit mistake.
MAX_FUTURE_RELEASE_S = 10.0


class PlannerNode(Node):
    """Plans an interception for every ``target_release`` and streams its torques."""

    def __init__(self, **kwargs) -> None:
        super().__init__("dcnlp_planner", **kwargs)
        self._lock = threading.Lock()
        self._declare_parameters()
        self._recorder = None
        self._pending_errors: list[str] = []
        cfg = self._planner_config()
        started = time.perf_counter()
        self.planner = InterceptPlanner(cfg)
        self.get_logger().info(
            f"built the {cfg.scheme}/{cfg.collision} NLP (n = {cfg.segments}, up to "
            f"{cfg.max_obstacles} obstacles) in {time.perf_counter() - started:.2f} s")
        self._solve_times: deque[float] = deque(maxlen=20)
        self._warm_up()
        self._start_recording()

        self._obstacles: dict = {}
        self._pending = None
        self._next_id = 0
        self._active = None  # (start_ns, solution, braking) of the plan being executed
        self._stop = threading.Event()
        self._wake = threading.Condition(self._lock)
        self.stats = {"received": 0, "planned": 0, "superseded": 0, "rejected": 0, "failed": 0}

        self.pub_traj = self.create_publisher(JointTrajectory, "joint_trajectory", RELIABLE)
        self.pub_effort = self.create_publisher(Float64MultiArray, "effort_commands", RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, "~/markers", LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.create_subscription(Odometry, "target_release", self._on_release, REQUESTS)
        self.create_subscription(MarkerArray, "obstacles", self._on_obstacles, LATCHED)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._streamer = TorqueStreamer(self._publish_effort, self._now_ns)
        self._worker = threading.Thread(target=self._work, name="dcnlp-solver", daemon=True)
        self._worker.start()
        for message in self._pending_errors:
            self._diag("ERROR", message, {})
        self.get_logger().info("ready: waiting for target_release")

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        for name, default, descriptor in parameters.declarations():
            self.declare_parameter(name, default, descriptor)
        # Values declared above are checked once here; later changes go through the callback.
        reason = parameters.problem(self._parameters_as_dict())
        if reason is not None:
            raise InvalidInputError(f"bad parameter at start-up: {reason}")

    def _parameters_as_dict(self) -> dict:
        return {name: p.value for name, p in self._parameters.items()}

    def _on_set_parameters(self, params) -> SetParametersResult:
        values = self._parameters_as_dict()
        for p in params:
            if p.name in parameters.STRUCTURAL and p.value != values.get(p.name):
                return SetParametersResult(
                    successful=False, reason=f"{p.name} shapes the compiled NLP: set it at "
                                             f"start-up (launch file or --ros-args -p)")
            values[p.name] = p.value
        reason = parameters.problem(values)
        result = SetParametersResult(successful=reason is None, reason=reason or "")
        if result.successful:
            self.get_logger().info("parameters changed: " + ", ".join(p.name for p in params))
        else:
            self.get_logger().error(f"parameter change refused: {result.reason}")
        return result

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _planner_config(self) -> PlannerConfig:
        return parameters.planner_config(self._parameters_as_dict())

    def _warm_up(self) -> None:
        """Solve the paper's case cold, then a ball seen 0.1 s later (a typical new request).

        This primes the warm start and the latency estimate with representative times.
        """
        from dcnlp_planner.core.paper import paper_request
        cold = self.planner.solve(paper_request(0.0), warm=False)
        later = paper_request(0.0)
        later = replace(later, release=later.release.advanced(0.1))
        again = self.planner.solve(later)
        self._solve_times.extend([cold.solve_time_s, again.solve_time_s])
        self.get_logger().info(
            f"warm-up: cold solve {cold.status} in {cold.solve_time_s * 1e3:.0f} ms, new ball "
            f"{again.status} in {again.solve_time_s * 1e3:.0f} ms")

    def _start_recording(self) -> None:
        """Open the bag when ``record`` is on; a failure is reported, planning goes on."""
        if not self._param("record"):
            return
        from dcnlp_planner.ros.recorder import NodeRecorder
        name = self._param("bag_name") or (time.strftime("dcnlp_%Y%m%d_%H%M%S")
                                           + f"_{os.getpid()}")
        params = {k: json.dumps(v.tolist() if hasattr(v, "tolist") else v)
                  for k, v in self._parameters_as_dict().items()}
        try:
            self._recorder = NodeRecorder(self._param("bag_dir"), name, self.get_namespace(),
                                          self.get_name(), params)
        except DcnlpError as err:
            self._pending_errors.append(f"recording disabled: {err}")
            return
        self.get_logger().info(f"recording to {self._recorder.path}")

    # -- time and helpers --------------------------------------------------------------------

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def expected_solve_time_s(self) -> float:
        """Return what the next plan is expected to take (s).

        1.5 x the 75th percentile of the last 20 solves: one slow outlier does not push
        every later plan's start out of the ball's reach (a miss is re-planned anyway).
        """
        if not self._solve_times:
            return 0.5
        return 1.5 * float(np.percentile(np.asarray(self._solve_times), 75))

    def attach_recorder(self, recorder) -> None:
        """Record every input and output through ``recorder.write(topic, msg, t_ns)``."""
        self._recorder = recorder

    def _record(self, topic: str, msg) -> None:
        rec = self._recorder
        if rec is not None:
            try:
                rec.write(topic, msg, self._now_ns())
            except DcnlpError as err:
                self._recorder = None
                self.get_logger().error(f"recording stopped: {err}")
                self._diag("ERROR", f"recording stopped: {err}", {})

    def _diag(self, level: str, message: str, values: dict) -> None:
        msg = conv.diagnostic(level, message, values, self._now_ns(), self.get_name())
        self.pub_diag.publish(msg)
        self._record("/diagnostics", msg)
        # One call site per severity: rclpy refuses a call site whose severity changes.
        if level == "ERROR":
            self.get_logger().error(message)
        elif level == "WARN":
            self.get_logger().warning(message)
        else:
            self.get_logger().info(message)

    def _publish_effort(self, torques) -> None:
        msg = conv.effort_command(torques)
        self.pub_effort.publish(msg)
        self._record("effort_commands", msg)

    # -- inputs ------------------------------------------------------------------------------

    def _on_obstacles(self, msg: MarkerArray) -> None:
        self._record("obstacles", msg)
        try:
            with self._lock:
                statics = len(self._param("static_obstacles")) // 4
                self._obstacles = conv.apply_marker_array(
                    self._obstacles, msg, self._param("base_frame"),
                    self._param("max_obstacles") - statics)
                count = len(self._obstacles)
        except DcnlpError as err:
            self._diag("ERROR", f"obstacles refused, previous set kept: {err}", {})
            return
        self.get_logger().info(f"{count} obstacle(s) from markers")

    def _on_release(self, msg: Odometry) -> None:
        self._record("target_release", msg)
        with self._lock:
            request_id = self._next_id
            self._next_id += 1
            self.stats["received"] += 1
        now = self._now_ns()
        try:
            release, stamp = conv.release_from_odometry(msg, self._param("base_frame"))
        except DcnlpError as err:
            self._refuse("rejected", "rejected", f"release {request_id} rejected: {err}",
                         {"request_id": request_id})
            return
        if stamp and (stamp - now) * 1e-9 > MAX_FUTURE_RELEASE_S:
            self._refuse("rejected", "rejected", f"release {request_id} rejected: stamped "
                         f"{(stamp - now) * 1e-9:.1f} s in the future (more than "
                         f"{MAX_FUTURE_RELEASE_S:g} s): check the clock",
                         {"request_id": request_id})
            return
        with self._wake:
            old = self._pending
            self._pending = (request_id, release, stamp or now, now)
            self._wake.notify()
        if old is not None:
            self._count("superseded")
            self._diag("WARN", f"release {old[0]} superseded by release {request_id} before "
                               "its solve started", {"request_id": old[0], "status": "superseded"})

    def _count(self, key: str) -> None:
        with self._lock:
            self.stats[key] += 1

    def _refuse(self, counter: str, status: str, message: str, values: dict) -> None:
        """Count, label and report a request that gets no plan (ERROR, nothing sent)."""
        self._count(counter)
        values["status"] = status
        self._diag("ERROR", message, values)

    # -- planning ----------------------------------------------------------------------------

    def _work(self) -> None:
        while not self._stop.is_set():
            with self._wake:
                while self._pending is None and not self._stop.is_set():
                    self._wake.wait(0.2)
                if self._stop.is_set():
                    return
                job, self._pending = self._pending, None
            try:
                self._plan(*job)
            except Exception as err:  # noqa: BLE001  (the worker must survive anything)
                self._refuse("failed", "failed", f"release {job[0]} failed: internal error "
                             f"{err!r}", {"request_id": job[0]})

    def _plan(self, request_id: int, release, release_ns: int, received_ns: int) -> None:
        """Solve for one release in time for its own start, then check and send the plan."""
        values = {"request_id": request_id}
        planned = self._solve_in_time(request_id, release, release_ns, values)
        if planned is not None:
            self._send(request_id, *planned, values)

    def _solve_in_time(self, request_id: int, release, release_ns: int,
                       values: dict) -> tuple | None:
        """Return ``(solution, start_ns, params, obstacles)``, or None once refused."""
        with self._lock:
            params = self._parameters_as_dict()
            obstacles = conv.spheres_from_parameter(list(params["static_obstacles"] or []))
            obstacles += tuple(self._obstacles.values())
            active = self._active
        limit = params["torque_limit_nm"]
        rate_limit = params["velocity_limit_rad_s"]
        self.planner.config = replace(
            self.planner.config, clearance_m=params["clearance_m"], tf_min_s=params["tf_min_s"],
            tf_max_s=params["tf_max_s"], torque_limit_nm=limit if limit > 0 else None,
            velocity_limit_rad_s=rate_limit if rate_limit > 0 else None)
        g = params["gravity_m_s2"]
        # A plan that is ready after its own start time is re-planned from a later start;
        # the late plan is then a close warm start, so the retry is quick.
        for attempt in range(MAX_PLAN_ATTEMPTS):
            now = self._now_ns()
            expected = self.expected_solve_time_s()
            # A release announced ahead (a future stamp) starts the arm at the release.
            start_ns = max(now + int((expected + params["latency_margin_s"]) * 1e9), release_ns)
            delay_s = (start_ns - release_ns) * 1e-9
            values.update({"start_delay_s": delay_s, "release_ns": release_ns,
                           "start_ns": start_ns})
            if active is not None and params["start_from"] == "last_plan":
                a_start, a_sol, a_brake = active
                start_state = state_at(a_sol, (start_ns - a_start) * 1e-9, a_brake)
            else:
                start_state = np.zeros(6)
                start_state[0::2] = params["home_position"]
            values["start_state"] = json.dumps([round(float(v), 12) for v in start_state])
            try:
                request = InterceptRequest(release.advanced(max(0.0, delay_s), g), obstacles,
                                           tuple(start_state), g)
                began = time.perf_counter()
                sol = self.planner.solve(request)
                # The estimate covers everything before publishing, verification included.
                self._solve_times.append(time.perf_counter() - began)
            except UnreachableTargetError:
                self._refuse("rejected", "rejected", f"release {request_id} rejected: the ball "
                             "is out of the arm's reach by the time a plan can start "
                             f"({delay_s:.3f} s after its release), or never within it", values)
                return None
            except DcnlpError as err:
                self._refuse("rejected", "rejected", f"release {request_id} rejected: {err}",
                             values)
                return None
            values.update({"status": sol.status, "solve_time_s": sol.solve_time_s,
                           "iterations": sol.iterations, "cost": sol.cost, "tf_s": sol.tf_s,
                           "intercept_error_m": sol.intercept_error_m,
                           "min_clearance_m": sol.min_clearance_m,
                           "warm_started": sol.warm_started, "attempts": attempt + 1,
                           # What the offline replay needs to repeat this solve exactly.
                           "start": "warm" if sol.warm_started else "cold",
                           "obstacles": conv.spheres_json(obstacles)})
            if not sol.succeeded:
                self._refuse("failed", sol.status, f"release {request_id} failed: "
                             f"{sol.message}", values)
                return None
            if not sol.intercept_error_m <= params["max_intercept_error_m"]:
                self._refuse("failed", "inaccurate", f"release {request_id}: the plan would "
                             f"miss the ball by {sol.intercept_error_m:.3g} m when executed "
                             f"(more than max_intercept_error_m = "
                             f"{params['max_intercept_error_m']} m); nothing sent", values)
                return None
            with self._lock:
                newer = self._pending is not None
            if newer:
                self._count("superseded")
                values["status"] = "superseded"
                self._diag("WARN", f"release {request_id} planned but superseded by a newer "
                                   "release; not executed", values)
                return None
            late_ms = (self._now_ns() - start_ns) * 1e-6
            if late_ms <= 0:
                break
            self.get_logger().warning(
                f"release {request_id}: plan ready {late_ms:.1f} ms after its start time; "
                "re-planning from a later start")
        else:
            self._refuse("failed", "deadline_missed", f"release {request_id}: no plan was ready "
                         f"before its start time in {MAX_PLAN_ATTEMPTS} attempts; nothing sent "
                         "(raise latency_margin_s)", values)
            return None
        return sol, start_ns, params, obstacles

    def _send(self, request_id: int, sol, start_ns: int, params: dict, obstacles: tuple,
              values: dict) -> None:
        """Check the command stream against the limits, then publish and stream it."""
        g = params["gravity_m_s2"]
        brake = None
        if params["braking.enabled"]:
            brake = braking_phase(self.planner.model, sol.q[-1], sol.qd[-1],
                                  params["braking.duration_s"], params["braking.segments"], g)
        schedule = command_schedule(self.planner.model, sol, params["hold_mode"], brake)
        if not (np.all(np.isfinite(schedule.torques)) and np.all(np.isfinite(schedule.hold))):
            self._refuse("failed", "failed", f"release {request_id}: non-finite torques, "
                         "nothing sent", values)
            return
        broken = limit_violation(schedule, sol, self.planner.config.torque_limit_nm,
                                 self.planner.config.velocity_limit_rad_s, brake)
        if broken is not None:
            self._refuse("failed", "limit", f"release {request_id}: {broken}; nothing sent "
                         "(lengthen braking.duration_s or raise the limit)", values)
            return
        traj = conv.joint_trajectory(sol, params["joint_names"], start_ns, params["base_frame"],
                                     brake)
        markers = conv.plan_markers(sol, self.planner.model, params["base_frame"], start_ns,
                                    obstacles)
        with self._lock:
            self._active = (start_ns, sol, brake)
        if self._recorder is not None and sol.initial is not None:
            # Recorded only: the exact start makes the offline replay independent of which
            # warm start this node had (it depends on timing when the machine is busy).
            self._record("~/plan_start", conv.solver_start(sol.initial))
        self.pub_traj.publish(traj)
        self._record("joint_trajectory", traj)
        self._streamer.start(schedule, start_ns)
        self.pub_markers.publish(markers)
        self._record("~/markers", markers)
        self._count("planned")
        degraded = sol.fallback_used or values["attempts"] > 1
        level = "WARN" if degraded else "OK"
        note = ""
        if values["attempts"] > 1:
            note = " (degraded: re-planned after a missed start time)"
        if sol.fallback_used:
            note += " (warm start failed; solved cold)"
        self._diag(level, f"release {request_id} planned{note}: catch at t_f = {sol.tf_s:.3f} s,"
                          f" J = {sol.cost:.2f}, solved in {sol.solve_time_s * 1e3:.0f} ms, "
                          f"open-loop miss {sol.intercept_error_m * 1e3:.3f} mm", values)

    def shutdown(self) -> None:
        """Stop the worker, finish the torque stream with its hold command, close recording."""
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        self._worker.join(timeout=5.0)
        self._streamer.stop(send_hold=True)
        # The hold must reach the controller before the publisher goes away: a reliable
        # sample still unacknowledged when the process exits is lost.
        for pub in (self.pub_effort, self.pub_diag):
            pub.wait_for_all_acked(Duration(seconds=1.0))
        rec, self._recorder = self._recorder, None
        if rec is not None:
            try:
                rec.close()
            except DcnlpError as err:
                # What was flushed before stays readable; `replay recover` finalizes it.
                self.get_logger().error(f"closing the recording failed: {err}")


def main(args=None) -> None:
    # Our own SIGINT/SIGTERM handling: rclpy's would shut the context down first, and the
    # hold command that ends a running torque stream could no longer be published.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    try:
        node = PlannerNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DcnlpError as err:
        print(f"planner_node: error: {err}")
        raise SystemExit(2) from err
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
