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

"""The installed ``planner_node`` executable in its own process, over real DDS."""

import json
import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
import rclpy
from ros_harness import (ahead, fresh_domain_id, Listener, NODE_START_S, PAPER, release_msg,
                         Spinner)

from dcnlp_planner.core.model import ArmModel, ArmParameters
from dcnlp_planner.core.problem import TargetRelease
from msg_adapters.conversions import time_to_ns

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXECUTABLE = os.path.join(os.path.dirname(sys.executable), "planner_node")
HIGH = (1.0, 0.5, 12.0)


@pytest.fixture
def planner_process():
    assert os.access(EXECUTABLE, os.X_OK), (
        f"{EXECUTABLE} is missing: install the package into this environment (make test)")
    domain = fresh_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen(
        [EXECUTABLE, "--ros-args", "--params-file", os.path.join(ROOT, "config", "planner.yaml"),
         "-r", "__ns:=/arm", "-p", "segments:=30", "-p", "latency_margin_s:=0.3",
         "-p", "max_intercept_error_m:=0.05"], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    listener = Listener(context, namespace="/arm")
    spinner = Spinner(context, listener.node)
    try:
        yield proc, listener
    finally:
        if proc.poll() is None:
            proc.kill()
        spinner.stop()


def test_installed_node_plans_streams_and_stops_cleanly(planner_process):
    proc, listener = planner_process
    # The node subscribes once its NLP is built and warmed up.
    assert listener.wait_for(lambda lst: lst.release_pub.get_subscription_count() > 0,
                             NODE_START_S), (
        proc.stdout.read() if proc.poll() is not None else "planner_node never subscribed")
    time.sleep(0.5)
    stamp = ahead(listener.node)
    listener.release_pub.publish(release_msg(stamp, PAPER))
    assert listener.wait_for(lambda lst: lst.trajectories and lst.diagnostics, 30)
    _, diag = listener.diagnostics[-1]
    status = diag.status[0]
    assert status.level == DiagnosticStatus.OK, status.message
    values = {kv.key: kv.value for kv in status.values}
    _, traj = listener.trajectories[-1]
    assert len(traj.points) == 30 + 1 + 20  # the catch, then the stop carrying the ball
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in traj.points])
    tf = float(values["tf_s"])
    k = int(np.argmin(np.abs(times - tf)))
    start = (time_to_ns(traj.header.stamp) - time_to_ns(stamp)) * 1e-9
    assert start == pytest.approx(0.0, abs=1e-9)  # announced ahead: starts at the release
    ball = TargetRelease(PAPER).position_at(start + tf)
    assert np.linalg.norm(ArmModel().end_effector(traj.points[k].positions) - ball) < 1e-3
    count = 30 + 20 + 1
    assert listener.wait_for(lambda lst: len(lst.efforts) >= count, times[-1] + 5)
    gaps = np.diff(listener.effort_sent_s[:30])
    assert np.median(gaps) == pytest.approx(tf / 30, rel=0.25)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0


def _planner(ros_args, namespace=None, **popen):
    """Start planner_node with ``ros_args`` in a domain of its own, and a listener beside it."""
    domain = fresh_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen([EXECUTABLE, "--ros-args", *ros_args], env=env, **popen)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    listener = Listener(context) if namespace is None else Listener(context, namespace=namespace)
    return proc, listener, Spinner(context, listener.node)


def _stop(proc, spinner) -> None:
    """Stop the node as a user does (SIGINT), then the listener."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    spinner.stop()


def test_static_obstacles_given_at_start_up_are_planned_around():
    """``-p static_obstacles:=[...]``, as a user starts the node in a cell.

    rclpy typed the parameter by its empty default, a byte array, and refused any list of
    doubles: the node did not come up. Table 2's Rs = 0.5 sphere lies across the paper's
    obstacle-free catch, so the plan must go around it.
    """
    proc, listener, spinner = _planner(
        ["-p", "segments:=30", "-p", "latency_margin_s:=0.3", "-p", "max_intercept_error_m:=0.05",
         "-p", "static_obstacles:=[0.761, -1.058, -1.486, 0.5]"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert listener.wait_for(lambda lst: lst.release_pub.get_subscription_count() > 0,
                                 NODE_START_S), (
            proc.stdout.read() if proc.poll() is not None else "planner_node never subscribed")
        time.sleep(0.5)
        listener.release_pub.publish(release_msg(ahead(listener.node), PAPER))
        assert listener.wait_for(lambda lst: lst.trajectories and lst.diagnostics, 30)
        status = listener.diagnostics[-1][1].status[0]
        # WARN where the mapped start (made without spheres) failed and a cold solve planned.
        assert status.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN), status.message
        assert "planned" in status.message, status.message
        values = {kv.key: kv.value for kv in status.values}
        assert json.loads(values["obstacles"]) == [[0.761, -1.058, -1.486, 0.5]]
        assert int(values["obstacle_slots"]) >= 1
        # Clear by the 0.02 m margin at least (less the discretisation's): the sphere
        # took it out of the obstacle-free catch (J = 31.07).
        assert float(values["min_clearance_m"]) > 0.01
        assert float(values["cost"]) > 31.1
    finally:
        _stop(proc, spinner)


def test_sigterm_mid_stream_ends_with_the_hold_command(planner_process):
    proc, listener = planner_process
    assert listener.wait_for(lambda lst: lst.release_pub.get_subscription_count() > 0,
                             NODE_START_S)
    time.sleep(0.5)
    listener.release_pub.publish(release_msg(ahead(listener.node), PAPER))
    assert listener.wait_for(lambda lst: len(lst.efforts) >= 1, 30)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0
    time.sleep(0.3)
    _, traj = listener.trajectories[-1]
    # Cut short or not (a loaded machine may finish the stream first), the last command
    # the controller got is the hold at the plan's final configuration.
    # The hold of the arm carrying the ball (a soft catch).
    hold = np.asarray(ArmModel(ArmParameters(payload_kg=0.057)).gravity(
        traj.points[-1].positions, 9.81)).ravel()
    assert np.allclose(listener.efforts[-1][1].data, hold)
    assert len(listener.efforts) <= 30 + 20 + 1


@pytest.mark.parametrize("limit, ipopt_status", [
    ("solver.max_iter:=2", "Maximum_Iterations_Exceeded"),
    # 1 ms of CPU is less than one IPOPT iteration of this problem takes.
    ("solver.max_cpu_time_s:=0.001", "Maximum_CpuTime_Exceeded")], ids=["iterations", "cpu"])
def test_solver_limit_is_reported_and_nothing_is_sent(limit, ipopt_status):
    proc, listener, spinner = _planner(
        ["-p", "segments:=30", "-p", limit, "-p", "latency_margin_s:=0.3"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert listener.wait_for(lambda lst: lst.release_pub.get_subscription_count() > 0,
                                 NODE_START_S)
        time.sleep(0.5)
        listener.release_pub.publish(release_msg(listener.node.get_clock().now().to_msg(), HIGH))
        assert listener.wait_for(lambda lst: lst.diagnostics, 30)
        status = listener.diagnostics[-1][1].status[0]
        assert status.level == DiagnosticStatus.ERROR
        assert ipopt_status in status.message, status.message
        time.sleep(0.5)
        assert not listener.trajectories and not listener.efforts
    finally:
        _stop(proc, spinner)


def test_shipped_parameter_file_applies_under_a_namespace(tmp_path):
    """The shipped config, one value changed, reaches a node launched under a namespace.

    Launch's ``namespace:=ns1`` and ``ros2 run ... -r __ns:=/ns1`` give the node the same
    fully qualified name; a file keyed ``dcnlp_planner:`` would silently not apply to it.
    """
    import yaml
    from rclpy.parameter_client import AsyncParameterClient
    doc = yaml.safe_load(open(os.path.join(ROOT, "config", "planner.yaml")))
    params = next(iter(doc.values()))["ros__parameters"]
    params.update({"segments": 30, "tf_max_s": 1.75, "joint_names": ["a1", "a2", "a3"]})
    path = tmp_path / "planner.yaml"
    path.write_text(yaml.safe_dump(doc))
    proc, listener, spinner = _planner(
        ["--params-file", str(path), "-r", "__ns:=/ns1"], namespace="/ns1",
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert listener.wait_for(lambda lst: lst.release_pub.get_subscription_count() > 0,
                                 NODE_START_S)
        client = AsyncParameterClient(listener.node, "/ns1/dcnlp_planner")
        assert client.wait_for_services(timeout_sec=10.0)
        future = client.get_parameters(["segments", "tf_max_s", "joint_names", "scheme"])
        end = time.monotonic() + 10
        while not future.done() and time.monotonic() < end:
            time.sleep(0.02)
        values = [v for v in future.result().values]
        assert values[0].integer_value == 30
        assert values[1].double_value == pytest.approx(1.75)
        assert list(values[2].string_array_value) == ["a1", "a2", "a3"]
        assert values[3].string_value == params["scheme"]
    finally:
        _stop(proc, spinner)


@pytest.mark.parametrize("param", ["solver.update_iterations:=20", "segments:=1",
                                   "solver.update_iterations:=one",
                                   "library_start_tolerance:=-0.1",
                                   # rcl itself refuses this one, before any node exists.
                                   "solution_library:=",
                                   "qos_overrides./target_release.subscription.reliability"
                                   ":=maybe"])
def test_a_start_up_parameter_out_of_range_exits_2_with_one_line(param):
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain_id()))
    done = subprocess.run([EXECUTABLE, "--ros-args", "-p", param], env=env,
                          capture_output=True, text=True, timeout=120)
    name = param.split(":=")[0]
    assert done.returncode == 2, done.stdout + done.stderr
    assert "planner_node: error:" in done.stdout and name in done.stdout
    assert "Traceback" not in done.stdout + done.stderr
