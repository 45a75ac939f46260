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

"""Drive a ``planner_node`` process over real DDS: used by ``bench`` and ``stress``.

:class:`NodeProcess` starts the installed executable on a private ROS domain (localhost
discovery only), and a client node that publishes releases and obstacles and records every
trajectory, effort command and diagnostic with its arrival time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Sequence

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.ros.node import LATCHED
from dcnlp_planner.ros.spinning import BackgroundSpinner, light_executor
from dcnlp_planner.supervisor.catch import absorbed_ids
from msg_adapters.conversions import ball_estimate_odometry

DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)


def rss_mb(pid: int) -> float:
    """Resident memory (MB) of process ``pid``."""
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024.0


class NodeProcess:
    """``with NodeProcess(["-p", "segments:=60"]) as node: node.release(...)``."""

    def __init__(self, ros_args: Sequence[str] = (), domain_id: int | None = None) -> None:
        self.domain = domain_id if domain_id is not None else 80 + os.getpid() % 20
        self.ros_args = list(ros_args)
        self.lock = threading.Lock()
        self.trajectories: list[tuple[float, JointTrajectory]] = []
        self.efforts: list[float] = []
        self.diagnostics: list[tuple[float, DiagnosticArray]] = []

    def __enter__(self) -> NodeProcess:
        exe = os.path.join(os.path.dirname(sys.executable), "planner_node")
        if not os.access(exe, os.X_OK):
            raise DcnlpError(f"{exe} not found: install the package (make venv)")
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain),
                   ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        # Its output goes to a file, not a pipe nobody reads while it runs: what it said is
        # there when it does not come up.
        self._output = tempfile.TemporaryFile()
        self.proc = subprocess.Popen([exe, "--ros-args", *self.ros_args], env=env,
                                     stdout=self._output, stderr=subprocess.STDOUT)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("dcnlp_client", context=self.context)
        self._subscriptions = [
            self.node.create_subscription(JointTrajectory, "joint_trajectory",
                                          lambda m: self._keep(self.trajectories, m), DEEP),
            self.node.create_subscription(Float64MultiArray, "effort_commands",
                                          lambda m: self._keep(self.efforts, None), DEEP),
            self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                          lambda m: self._keep(self.diagnostics, m), DEEP)]
        self.releases = self.node.create_publisher(Odometry, "target_release", DEEP)
        self.obstacles = self.node.create_publisher(MarkerArray, "obstacles", LATCHED)
        # The light executor: on two cores, what this client spends dispatching 100 Hz
        # of its own traffic is taken from the node it measures.
        self._spinner = BackgroundSpinner(self.context, [self.node],
                                          executor=light_executor(self.context))
        end = time.monotonic() + 120
        # Up when the node hears us and we hear it: discovery matches each pair on its
        # own, and a first plan sent before our subscription matched would be lost.
        while self.releases.get_subscription_count() == 0 or any(
                sub.get_publisher_count() == 0 for sub in self._subscriptions):
            if self.proc.poll() is not None or time.monotonic() > end:
                self._output.seek(0)
                said = [line for line in self._output.read().decode(errors="replace")
                        .splitlines() if line.strip()]
                self.__exit__(None, None, None)
                raise DcnlpError("planner_node did not come up" + (
                    f": {said[-1].strip()}" if said else ""))
            time.sleep(0.05)
        time.sleep(0.5)
        return self

    def _keep(self, where, msg) -> None:
        with self.lock:
            where.append((time.monotonic(), msg) if msg is not None else time.monotonic())

    def release(self, position, velocity=(0.0, 0.0, 0.0), frame: str = "base_link",
                stamp_ns: int | None = None, target_id: str = "", sigma_m: float = 0.0,
                sigma_m_s: float = 0.0) -> float:
        """Publish one ball estimate, stamped now unless given; return the send time.

        ``target_id`` goes to ``child_frame_id``; ``sigma_m`` (m) and ``sigma_m_s`` (m/s)
        to the position and linear-velocity variances of the pose and twist covariances.
        """
        ns = self.node.get_clock().now().nanoseconds if stamp_ns is None else stamp_ns
        msg = ball_estimate_odometry(position, velocity, ns, frame, target_id, sigma_m,
                                     sigma_m_s)
        sent = time.monotonic()
        self.releases.publish(msg)
        return sent

    def final_statuses(self) -> dict[int, tuple[float, str, int]]:
        """Last diagnostic of each request: id -> (arrival, status word, level).

        Estimates a plan's step skipped for a newer one (its ``absorbed`` range) count as
        "superseded" unless a diagnostic of their own says otherwise.
        """
        out: dict[int, tuple[float, str, int]] = {}
        absorbed: dict[int, tuple[float, str, int]] = {}
        with self.lock:
            for t, d in self.diagnostics:
                values = {kv.key: kv.value for kv in d.status[0].values}
                if "request_id" in values:
                    level = d.status[0].level
                    level = (int.from_bytes(level, "little") if isinstance(level, bytes)
                             else int(level))
                    out[int(values["request_id"])] = (t, values.get("status", "?"), level)
                    for i in absorbed_ids(values):
                        absorbed.setdefault(i, (t, "superseded", level))
        return {**absorbed, **out}

    def wait(self, predicate, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()

    def rss_mb(self) -> float:
        return rss_mb(self.proc.pid)

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._spinner.stop()
        self._output.close()


def percentiles(values: Sequence[float]) -> dict:
    """p50, p90, p99 and max of ``values`` (None when empty)."""
    import numpy as np
    if not values:
        return {"p50": None, "p90": None, "p99": None, "max": None}
    arr = np.asarray(values, dtype=float)
    return {"p50": float(np.percentile(arr, 50)), "p90": float(np.percentile(arr, 90)),
            "p99": float(np.percentile(arr, 99)), "max": float(arr.max())}
