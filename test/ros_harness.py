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

"""Helpers for tests with real rclpy nodes and real DDS traffic."""

import itertools
import os
import threading
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from dcnlp_planner.ros.node import LATCHED, RELIABLE
from dcnlp_planner.ros.spinning import BackgroundSpinner


def _domain_block() -> tuple[int, int]:
    """Return the first ROS_DOMAIN_ID and the count of them this test process may use.

    Under pytest-xdist every worker gets a block of its own (``PYTEST_XDIST_WORKER`` is
    ``gw0``, ``gw1``, ...), so two workers never share a domain and hear each other. A run
    of one process has the whole range 10..79, starting where its pid says, so that two
    runs side by side are unlikely to collide. 80..99 are left to the tools' own planner
    processes (:class:`dcnlp_planner.tools.harness.NodeProcess`), which some tests run.
    """
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or "1"))
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    size = 70 // workers
    if worker.startswith("gw") and worker[2:].isdigit():
        return 10 + (int(worker[2:]) % workers) * size, size
    return 10, 70


_FIRST, _SIZE = _domain_block()
_DOMAINS = itertools.count(os.getpid() % _SIZE)


def fresh_domain_id() -> int:
    """Return a ROS_DOMAIN_ID no other test of this run uses (10..79)."""
    return _FIRST + next(_DOMAINS) % _SIZE


class Listener:
    """A test node: publishes releases and obstacles, records every planner output."""

    def __init__(self, context, namespace: str = ""):
        self.node = rclpy.create_node("test_listener", namespace=namespace, context=context)
        self.lock = threading.Lock()
        self.trajectories, self.efforts, self.diagnostics, self.markers = [], [], [], []
        #: When each effort command was sent (s, the publisher's DDS source timestamp). The
        #: arrival times in ``efforts`` bunch up whenever this node's executor falls behind
        #: on a loaded machine, and then time the listener instead of the sender.
        self.effort_sent_s: list[float] = []
        n = self.node
        self._trajectory_sub = n.create_subscription(
            JointTrajectory, "joint_trajectory", lambda m: self._keep(self.trajectories, m),
            RELIABLE)
        # A deep history: a burst of commands must not overwrite unread ones.
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._effort_sub = n.create_subscription(
            Float64MultiArray, "effort_commands", self._keep_effort, deep)
        self._diagnostics_sub = n.create_subscription(
            DiagnosticArray, "/diagnostics", lambda m: self._keep(self.diagnostics, m),
            RELIABLE)
        n.create_subscription(MarkerArray, "dcnlp_planner/markers",
                              lambda m: self._keep(self.markers, m), LATCHED)
        self.release_pub = n.create_publisher(Odometry, "target_release", RELIABLE)
        self.obstacle_pub = n.create_publisher(MarkerArray, "obstacles", LATCHED)

    def wait_connected(self, planners: int = 1, timeout: float = 30.0) -> bool:
        """Wait until DDS discovery matched this node with ``planners`` planner nodes.

        A reliable, volatile release published before the planner's subscription matched
        is dropped, and a fixed sleep for discovery was too short under the parallel
        suite's load. ``/diagnostics`` is global, so it waits for every planner on it.
        """
        return self.wait_for(lambda lst: (
            lst.release_pub.get_subscription_count() >= 1
            and lst._trajectory_sub.get_publisher_count() >= 1
            and lst._effort_sub.get_publisher_count() >= 1
            and lst._diagnostics_sub.get_publisher_count() >= planners), timeout)

    def _keep_effort(self, msg, info):
        with self.lock:
            self.efforts.append((time.monotonic(), msg))
            self.effort_sent_s.append(info["source_timestamp"] * 1e-9)

    def _keep(self, where, msg):
        with self.lock:
            where.append((time.monotonic(), msg))

    def clear(self):
        with self.lock:
            for lst in (self.trajectories, self.efforts, self.diagnostics, self.markers,
                        self.effort_sent_s):
                lst.clear()

    def wait_for(self, predicate, timeout=20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if predicate(self):
                    return True
            time.sleep(0.02)
        return False

    def diag_by_request(self):
        out = {}
        for _, d in self.diagnostics:
            values = {kv.key: kv.value for kv in d.status[0].values}
            if "request_id" in values:
                out.setdefault(int(values["request_id"]), []).append(
                    (d.status[0].level, d.status[0].message, values))
        return out


def ahead(node, seconds=1.5):
    """Return a stamp ``seconds`` from now: a release announced ahead starts the arm at it."""
    ns = node.get_clock().now().nanoseconds + int(seconds * 1e9)
    return Time(sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)


#: The paper's release point: announced ahead, its 0.6 s catch is accurate at n = 50-60.
PAPER = (1.0, 0.5, 0.0)
#: How long a planner_node process may take to subscribe (s): on an empty derivative cache
#: it compiles its NLPs first, which took 75-85 s on a machine 3x slower than usual.
NODE_START_S = 240


def release_msg(stamp, position, velocity=(0.0, 0.0, 0.0), frame="base_link"):
    msg = Odometry()
    msg.header.frame_id = frame
    msg.header.stamp = stamp
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    p.x, p.y, p.z = position
    v.x, v.y, v.z = velocity
    return msg


def tear_down(context, nodes, spinner) -> None:
    """Shut the planner nodes down, then stop the spinner (or the context, if none spun)."""
    for n in nodes:
        n.shutdown()
    if spinner is not None:
        spinner.stop()
    else:
        rclpy.shutdown(context=context)


class Spinner(BackgroundSpinner):
    """Spins nodes in a background thread; ``stop()`` joins it, then tears everything down."""

    def __init__(self, context, *nodes):
        super().__init__(context, nodes, executor=MultiThreadedExecutor(context=context))
