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

Thin by design: messages become typed data in :mod:`msg_adapters`; what to plan, when, from
where, and whether a finished plan is sent is decided by the pure-Python
:class:`~dcnlp_planner.supervisor.catch.CatchSupervisor`. What lives here is threading,
publishing and recording:

* Estimates on ``target_release`` and measured ``joint_states`` go to the supervisor as
  they arrive. A worker thread (never the executor) runs its planning steps whenever the
  newest estimate has not been planned from yet, so a tracker stream is re-planned
  continuously, as fast as the solver allows, and a burst costs no more than its newest
  estimate.
* Every published plan (a full solve, or an update spliced into the plan in force at its
  start time) gets one diagnostic; so does every refusal. Estimates absorbed by a newer one
  are counted, not reported.
* Torques stream from a separate thread, one command per segment at its start time, then a
  hold command. A new plan replaces the stream from its own start time on.
"""

from __future__ import annotations

import json
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.library import SolutionLibrary
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.stop import StopPlanner
from dcnlp_planner import share
from dcnlp_planner.errors import ConfigurationError, DcnlpError, InvalidInputError, MapFileError
from dcnlp_planner.ros import cell_io, parameters
from dcnlp_planner.ros.cell_io import LATCHED, RELIABLE, REQUESTS  # noqa: F401 (theirs)
from dcnlp_planner.ros.spinning import log_at, run_node, shorten_gil_switch
from dcnlp_planner.ros.streamer import TorqueStreamer
from dcnlp_planner.supervisor.catch import CatchSupervisor, Outcome, Plan, SupervisorSettings
from msg_adapters import conversions as conv

#: Markers of updates go out at most this often (s): they are for people (RViz renders
#: at 30-60 Hz), and building and sending them cost 0.5 ms of each 100 Hz update (measured
#: at n = 30). Full plans and head starts always send theirs.
MARKER_PERIOD_S = 0.1

#: The feedback hold sends a command that differs from its last by more than this (N m).
HOLD_DEADBAND_NM = 1e-3

#: Niceness of the solver thread, above the node's other threads: the torque stream must
#: go out on time, and a solve that takes a millisecond longer costs less. Measured in the
#: simulated cell on two cores, the stream's commands went out up to 52 ms late (p99 10-14
#: ms) while the solver had the CPU.
SOLVER_NICENESS = 5


def _yield_cpu(niceness: int) -> None:
    """Raise this thread's niceness (Linux schedules threads by their own; no root needed)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(),
                       os.getpriority(os.PRIO_PROCESS, 0) + niceness)
    except (AttributeError, OSError):  # not Linux, or not permitted: a slower stream
        pass


class PlannerNode(Node):
    """Plans an interception for every ``target_release`` and streams its torques."""

    def __init__(self, **kwargs) -> None:
        super().__init__("dcnlp_planner", **kwargs)
        # In a process of its own or in someone else's: the torque stream must not wait
        # 5 ms for the GIL.
        shorten_gil_switch()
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
        self.free_planner = None
        if self._param("solver.obstacle_free_twin") and cfg.max_obstacles > 0:
            started = time.perf_counter()
            self.free_planner = InterceptPlanner(cfg.without_slots())
            self.get_logger().info(f"built its obstacle-free twin (plans while no sphere "
                                   f"is known) in {time.perf_counter() - started:.2f} s")
        self._load_library()
        if self.free_planner is not None:
            # The map's starts fit the twin too (its multipliers resized on use).
            self.free_planner.library = self.planner.library
        started = time.perf_counter()
        catch = parameters.catch_settings(self._parameters_as_dict())
        # The stop after every catch, planned around the spheres (soft: carrying the ball).
        self.stops = StopPlanner(cfg, self.planner.model, catch)
        self.get_logger().info(
            f"catch mode {catch.mode}: built its stop NLP (n = {catch.stop_segments}"
            + (f", carrying {catch.ball_mass_kg:g} kg" if catch.payload_kg else "")
            + f") in {time.perf_counter() - started:.2f} s")
        self.supervisor = CatchSupervisor(self.planner, self._now_ns,
                                          free_planner=self.free_planner, stops=self.stops)
        self._obstacles: dict = {}
        # The warm-up samples the solve times of the planner that will plan: the one with
        # slots when static obstacles are set, the twin otherwise.
        self.supervisor.settings = self._settings(self._parameters_as_dict())
        self._warm_up()

        self._markers_ns: int | None = None  # when the last plan markers went out
        self._next_id = 0
        self._throttled: dict[str, int] = {}
        self._stop = threading.Event()
        self._wake = threading.Condition(self._lock)
        self.stats = {"received": 0, "planned": 0, "updated": 0, "superseded": 0,
                      "rejected": 0, "failed": 0}

        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self._create_cell_io()
        # After the topics: the recording stores their QoS as overridden, and the overrides
        # among the node's parameters.
        self._start_recording()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._streamer = TorqueStreamer(self._publish_effort, self._now_ns)
        self._held: np.ndarray | None = None  # the feedback hold's last command
        self._worker = threading.Thread(target=self._work, name="dcnlp-solver", daemon=True)
        self._worker.start()
        for message in self._pending_errors:
            self._diag("ERROR", message, {})
        self.get_logger().info("ready: waiting for target_release")

    def _create_cell_io(self) -> None:
        """Create the topics a cell connects to (:func:`.cell_io.create_cell_io`)."""
        self.pub_traj, self.pub_effort, self.pub_markers = cell_io.create_cell_io(
            self, self._on_release, self._on_obstacles, self._on_joint_states,
            self._throttled_error)

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        for name, default, descriptor in parameters.declarations():
            if isinstance(default, list) and not default:
                # rclpy types a parameter by its default and ignores the descriptor's type;
                # an empty list is a BYTE_ARRAY, which refused every list of doubles given
                # at start-up. Declared by its type instead: unset (None) until given.
                default = Parameter.Type(descriptor.type)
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
        # As _parameters_as_dict reads them: get_parameter raises for a typed parameter
        # that was never given a value (static_obstacles), which is None here.
        return self._parameters[name].value

    def _planner_config(self) -> PlannerConfig:
        return parameters.planner_config(self._parameters_as_dict())

    def _load_library(self) -> None:
        """Attach ``solution_library``; an unusable file is a WARN, and planning goes on."""
        path = self._param("solution_library")
        if not path:
            return
        try:
            library = SolutionLibrary.load(
                share.resolve(path), self.planner.nlp,
                start_tolerance=self._param("library_start_tolerance"))
        except (ConfigurationError, MapFileError) as err:
            hint = (" (the shipped map is made for the default segments and max_obstacles: "
                    "set solution_library to a map made for this NLP, or to '' for none)"
                    if path == parameters.SHIPPED_MAP else "")
            self.get_logger().warning(f"solution_library not used: {err}; new balls start "
                                      f"from the cold guess{hint}")
            return
        self.planner.library = library
        problem = library.clearance_problem(self.planner.config.clearance_m)
        if problem:
            self.get_logger().warning(f"solution_library {path}: {problem}")
        self.get_logger().info(f"solution_library {path}: {len(library)} mapped catches; "
                               "diagnostics say start: library when a plan started from one")

    def _warm_up(self) -> None:
        self.get_logger().info(f"warm-up: {self.supervisor.warm_up()}")
        if self.supervisor.warm_up_warning:
            self.get_logger().warning(self.supervisor.warm_up_warning)

    def _start_recording(self) -> None:
        """Open the bag when ``record`` is on; a failure is reported, planning goes on."""
        if not self._param("record"):
            return
        from dcnlp_planner.ros.recorder import NodeRecorder, qos_info
        name = self._param("bag_name") or (time.strftime("dcnlp_%Y%m%d_%H%M%S")
                                           + f"_{os.getpid()}")
        params = {k: json.dumps(v.tolist() if hasattr(v, "tolist") else v)
                  for k, v in self._parameters_as_dict().items()}
        try:
            self._recorder = NodeRecorder(
                self._param("bag_dir"), name, self.get_namespace(), self.get_name(), params,
                offered={"joint_trajectory": qos_info(self.pub_traj.qos_profile),
                         "effort_commands": qos_info(self.pub_effort.qos_profile)})
        except DcnlpError as err:
            self._pending_errors.append(f"recording disabled: {err}")
            return
        self.get_logger().info(f"recording to {self._recorder.path}")

    # -- time and helpers --------------------------------------------------------------------

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def expected_solve_time_s(self) -> float:
        """Return the latency budget (s) of a full solve (the supervisor's estimate)."""
        return self.supervisor.latency_budget_s("full")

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

    def _diag(self, level: str, message: str, values: dict, log: bool = True) -> None:
        msg = conv.diagnostic(level, message, values, self._now_ns(), self.get_name())
        self.pub_diag.publish(msg)
        self._record("/diagnostics", msg)
        if log:
            log_at(self.get_logger(), level, message)
        else:
            self.get_logger().debug(message)

    def _publish_effort(self, torques) -> None:
        msg = conv.effort_command(torques)
        self.pub_effort.publish(msg)
        self._record("effort_commands", msg)

    # -- inputs ------------------------------------------------------------------------------

    def _on_obstacles(self, msg: MarkerArray) -> None:
        self._record("obstacles", msg)
        try:
            with self._lock:
                statics = len(self._param("static_obstacles") or []) // 4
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
        try:
            est = conv.estimate_from_odometry(msg, self._param("base_frame"), request_id,
                                              self._now_ns())
        except DcnlpError as err:
            self._refuse("rejected", "rejected", f"release {request_id} rejected: {err}",
                         {"request_id": request_id})
            return
        refusal = self.supervisor.on_estimate(est)
        if refusal is not None:
            self._report(refusal)
            return
        with self._wake:
            self._wake.notify()

    def _on_joint_states(self, msg: JointState) -> None:
        self._record("joint_states", msg)
        try:
            measured = conv.joint_measurement(msg, self._param("joint_names"))
        except DcnlpError as err:
            # A robot publishes joint_states at 100-1000 Hz: one ERROR a second is enough.
            self._throttled_error("joint_states", f"joint_states ignored: {err}")
            return
        tripped = self.supervisor.on_joint_state(measured)
        if tripped is not None:
            # The clearance guard: no more of this plan's commands; the braking follows.
            self._streamer.cancel()
            self._held = None
            self._report(tripped)
        hold = self.supervisor.hold_torque(measured)
        if hold is not None and self._streamer.idle:
            # The feedback hold, once the stream has sent its last command; a command that
            # changes by less than HOLD_DEADBAND_NM is not sent again.
            last = self._held
            if last is None or float(np.max(np.abs(hold - last))) > HOLD_DEADBAND_NM:
                self._held = hold
                self._publish_effort(hold)

    def _throttled_error(self, key: str, message: str, period_s: float = 1.0) -> None:
        now = self._now_ns()
        if now - self._throttled.get(key, -10 ** 18) >= period_s * 1e9:
            self._throttled[key] = now
            self._diag("ERROR", message, {"status": "rejected"})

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
        _yield_cpu(SOLVER_NICENESS)
        while not self._stop.is_set():
            with self._wake:
                while not self.supervisor.has_work() and not self._stop.is_set():
                    self._wake.wait(0.2)
                if self._stop.is_set():
                    return
            try:
                self._step()
            except Exception as err:  # noqa: BLE001  (the worker must survive anything)
                self._refuse("failed", "failed", f"planning failed: internal error {err!r}",
                             {})

    def _settings(self, params: dict) -> SupervisorSettings:
        obstacles = conv.spheres_from_parameter(list(params["static_obstacles"] or []))
        with self._lock:
            obstacles += tuple(self._obstacles.values())
        return parameters.supervisor_settings(params, obstacles)

    def _step(self) -> None:
        """Bring the planner and supervisor up to the parameters, plan once, act on it."""
        with self._lock:
            params = self._parameters_as_dict()
        # The parameters that shape the NLP are read-only, so this changes only the
        # per-request values (clearance, t_f window, limits, tolerance).
        self.planner.config = parameters.planner_config(params)
        if self.free_planner is not None:
            self.free_planner.config = self.planner.config.without_slots()
        self.supervisor.settings = self._settings(params)
        before = self.supervisor.stats["skipped"]
        outcome = self.supervisor.step()
        skipped = self.supervisor.stats["skipped"] - before
        if skipped:
            with self._lock:
                self.stats["superseded"] += skipped
        if outcome is not None:
            if outcome.values:
                outcome.values["obstacles"] = conv.spheres_json(
                    self.supervisor.settings.obstacles)
            self._report(outcome, params)

    def _report(self, outcome: Outcome, params: dict | None = None) -> None:
        """Publish a plan, report a refusal, or log a re-plan."""
        if outcome.kind == "publish":
            params = params or self._parameters_as_dict()
            plan = outcome.plan
            self._publish_plan(plan, params)
            self._count("planned" if plan.mode == "full" else "updated")
            # An OK update (up to 100 a second) is logged at DEBUG: a console line and a
            # /rosout message cost 0.35 ms each (measured); its diagnostic says it all.
            routine = plan.mode == "update" and outcome.level == "OK"
            self._diag(outcome.level, outcome.message, outcome.values, log=not routine)
            # Markers last, since they are for people; an update's at most every
            # MARKER_PERIOD_S.
            now = self._now_ns()
            if (plan.mode != "update" or self._markers_ns is None
                    or now - self._markers_ns >= MARKER_PERIOD_S * 1e9):
                self._markers_ns = now
                self._publish_markers(plan, params)
        elif outcome.kind == "refuse":
            counter = ("rejected" if outcome.status in ("rejected", "stale", "outlier")
                       else "failed")
            self._count(counter)
            # An estimate's refusal says which (rejected, stale, outlier), as a plan's does.
            outcome.values.setdefault("status", outcome.status)
            self._diag(outcome.level, outcome.message, outcome.values)
        elif outcome.kind == "keep":
            self._diag(outcome.level, outcome.message, outcome.values)
        else:
            self.get_logger().debug(outcome.message)

    def _publish_plan(self, plan: Plan, params: dict) -> None:
        sol, start_ns = plan.solution, plan.start_ns
        traj = conv.joint_trajectory(sol, params["joint_names"], start_ns, params["base_frame"],
                                     plan.braking)
        if self._recorder is not None and sol.initial is not None:
            # Recorded only: the exact start makes the offline replay independent of which
            # warm start this node had (it depends on timing when the machine is busy).
            self._record("~/plan_start", conv.solver_start(sol.initial))
        self.pub_traj.publish(traj)
        self._record("joint_trajectory", traj)
        self._held = None  # the feedback hold starts again after this plan's stream
        self._streamer.start(plan.schedule, start_ns)

    def _publish_markers(self, plan: Plan, params: dict) -> None:
        sol = plan.solution
        markers = conv.plan_markers(sol, self.planner.model, params["base_frame"],
                                    plan.start_ns, sol.request.obstacles, plan.braking)
        self.pub_markers.publish(markers)
        self._record("~/markers", markers)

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
    run_node(PlannerNode, "planner_node", args)


if __name__ == "__main__":
    main()
