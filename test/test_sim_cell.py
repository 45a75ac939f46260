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


"""The sim_cell node over real DDS, and a short closed loop with the planner process.

In-process: a test node plays the planner's part (it reads ``target_release`` and sends
effort commands), so the cell's controller semantics, its topics and its report can be
checked without a solver. Across processes: the installed ``sim_cell`` refuses bad
parameters with exit 2, and ``dcnlp catch-bench`` closes the loop with ``planner_node``.
"""

import json
import os
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dcnlp_planner.ros.sim_cell import SimCellNode
from msg_adapters.conversions import diagnostic_values, time_to_ns
from ros_harness import fresh_domain_id, Spinner

BIN = os.path.dirname(sys.executable)
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class Controller:
    """Plays the planner: reads what the cell publishes and sends effort commands."""

    def __init__(self, context):
        self.node = rclpy.create_node("test_controller", context=context)
        self.lock = threading.Lock()
        self.joint_states, self.estimates, self.diagnostics = [], [], []
        self.node.create_subscription(JointState, "joint_states",
                                      lambda m: self._keep(self.joint_states, m), RELIABLE)
        self.node.create_subscription(Odometry, "target_release",
                                      lambda m: self._keep(self.estimates, m), RELIABLE)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      lambda m: self._keep(self.diagnostics, m), RELIABLE)
        self.effort = self.node.create_publisher(Float64MultiArray, "effort_commands",
                                                 RELIABLE)

    def _keep(self, where, msg):
        with self.lock:
            where.append(msg)

    def messages(self):
        with self.lock:
            return [d.status[0].message for d in self.diagnostics]


@pytest.fixture(scope="module")
def cell_run(tmp_path_factory):
    summary = tmp_path_factory.mktemp("cell") / "summary.json"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    controller = Controller(context)
    cell = SimCellNode(context=context, parameter_overrides=[
        Parameter("throws", value=2), Parameter("distribution", value="paper"),
        Parameter("lead_s", value=0.3), Parameter("settle_s", value=0.2),
        Parameter("tracker.rate_hz", value=50.0), Parameter("start_delay_s", value=0.3),
        Parameter("command_timeout_s", value=0.2), Parameter("summary_path", value=str(summary))])
    spinner = Spinner(context, cell, controller.node)
    try:
        end = time.monotonic() + 30
        # Until both directions are matched: the cell's estimates reaching the controller
        # does not mean the controller's commands reach the cell yet.
        while ((not controller.estimates or controller.effort.get_subscription_count() == 0)
               and time.monotonic() < end):
            time.sleep(0.01)
        # Mid-flight: two commands a controller must ignore, then one it must hold.
        controller.effort.publish(Float64MultiArray(data=[1.0, 2.0]))
        controller.effort.publish(Float64MultiArray(data=[0.0, float("nan"), 0.0]))
        time.sleep(0.05)
        controller.effort.publish(Float64MultiArray(data=[0.0, 0.0, 0.0]))
        assert cell.done.wait(30), "the cell did not finish its two throws"
        time.sleep(0.3)
        yield cell, controller, json.loads(summary.read_text())
    finally:
        cell.shutdown()
        spinner.stop()


def test_the_cell_publishes_joint_states_at_its_rate_from_the_simulated_arm(cell_run):
    _, controller, _ = cell_run
    with controller.lock:
        states = list(controller.joint_states)
    assert len(states) > 200
    stamps = np.array([time_to_ns(m.header.stamp) for m in states]) * 1e-9
    assert np.allclose(np.diff(stamps), 0.004, atol=2e-6), "250 Hz of simulated time"
    assert states[0].name.tolist() if hasattr(states[0].name, "tolist") else list(
        states[0].name) == ["joint1", "joint2", "joint3"]
    # Under zero torque the arm falls away from home; before any command it was held there.
    q = np.array([m.position for m in states])
    assert np.abs(q[0]).max() < 1e-6
    assert np.abs(q).max() > 0.1


def test_estimates_name_their_throw_and_carry_the_tracker_noise(cell_run):
    _, controller, _ = cell_run
    with controller.lock:
        estimates = list(controller.estimates)
    ids = {m.child_frame_id for m in estimates}
    assert ids == {"throw0", "throw1"}
    first = [m for m in estimates if m.child_frame_id == "throw0"]
    stamps = np.array([time_to_ns(m.header.stamp) for m in first]) * 1e-9
    assert np.allclose(np.diff(stamps), 0.02, atol=2e-6), "50 Hz"
    assert first[0].pose.covariance[0] == pytest.approx(0.002 ** 2)
    assert first[0].header.frame_id == "base_link"


def test_bad_commands_are_ignored_with_an_error_and_the_cell_goes_on(cell_run):
    _, controller, summary = cell_run
    messages = controller.messages()
    assert any("effort command ignored: it has 2 values, the arm has 3 joints" in m
               for m in messages)
    assert summary["throws"] == 2, "the cell went on after the bad commands"
    assert any("holding the last one" in m for m in messages)


def test_each_throw_is_scored_on_diagnostics_and_in_the_summary(cell_run):
    _, controller, summary = cell_run
    with controller.lock:
        scored = [diagnostic_values(d) for d in controller.diagnostics
                  if d.status[0].message.startswith("throw ")]
    assert [v["throw"] for v in scored] == ["0", "1"]
    assert all(v["catchable"] == "True" and v["caught"] == "False" for v in scored)
    assert summary["catchable"] == 2 and summary["caught"] == 0
    assert summary["catch_rate"] == 0.0
    assert summary["miss_m_max"] >= summary["miss_m_p50"] > 0.02
    assert [t["throw"] for t in summary["per_throw"]] == [0, 1]
    assert any(m.startswith("all 2 throws done: 0 of 2 catchable held, 0 met")
               for m in controller.messages())


@pytest.mark.parametrize("param, text", [
    ("distribution:=darts", "unknown throw distribution 'darts'"),
    ("throws:=many", "bad sim_cell parameter throws"),
    ("tracker.rate_hz:=0.0", "tracker_rate_hz must be a number in"),
    ("throws:=0", "number of throws must be a positive integer"),
])
def test_bad_parameters_stop_the_installed_cell_with_a_message(param, text):
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain_id()))
    proc = subprocess.run([os.path.join(BIN, "sim_cell"), "--ros-args", "-p", param],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert text in proc.stdout, proc.stdout
    assert "Traceback" not in proc.stdout + proc.stderr


def test_catch_bench_closes_the_loop_with_the_planner_process(tmp_path):
    """Two lobs through planner_node and the cell: the contract, and the loop really ran."""
    proc = subprocess.run(
        [os.path.join(BIN, "dcnlp"), "catch-bench", "--quick", "--throws", "2",
         "--distribution", "lobs", "--seed", "1", "--json", "--plot", str(tmp_path)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("throws", "catchable", "caught", "catch_rate", "miss_m_p50", "miss_m_max",
                "update_hz", "update_latency_p99_s"):
        assert key in res, key
    assert res["throws"] == 2 and res["catchable"] == 2
    assert res["catch_rate"] == res["caught"] / res["catchable"]
    assert res["plans"] >= 2, "the planner sent trajectories"
    # The arm moved under the planner's torques and came closer to the ball than from home.
    # Not for every lob on every machine: on one 3x slower than usual, where a full solve
    # takes 200-400 ms, the second lob was gone before its plan (0 commands).
    moved = [t for t in res["per_throw"] if t["commands"] > 10]
    assert moved, res["per_throw"]
    for throw in moved:
        assert throw["miss_m"] < 1.0, throw
    assert res["update_latency_p99_s"] is not None and res["update_latency_p99_s"] > 0
    assert (tmp_path / "catch_throw.png").stat().st_size > 10_000


def test_catch_bench_refuses_bad_options():
    dcnlp = os.path.join(BIN, "dcnlp")
    for args, text in ((["--distribution", "darts"], "unknown throw distribution"),
                       (["--rate", "0"], "tracker_rate_hz must be a number in"),
                       (["--outliers", "-0.1"], "is not a probability"),
                       (["--planner-param", "segments=30"], "is not NAME:=VALUE"),
                       (["-p", "segment:=30"], "is not a planner_node parameter")):
        proc = subprocess.run([dcnlp, "catch-bench", *args], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert text in proc.stderr, proc.stderr
