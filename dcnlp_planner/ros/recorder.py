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

"""The node's recorder: ROS messages in, a rosbag2-layout MCAP bag out, off the hot path.

``write`` serializes with rclpy's own CDR serializer and queues; a writer thread appends to
the bag, so recording never blocks planning. A write failure (full disk, removed directory)
stops the recording and is reported by the next ``write`` as a :class:`BagError`.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Mapping

from rclpy.serialization import serialize_message

from dcnlp_planner.bag.rosbag2 import BagWriter, QosInfo
from dcnlp_planner.errors import BagError

#: What the node records: topic name as stored in the bag -> (type, offered QoS).
RECORDED_TOPICS = {
    "target_release": ("nav_msgs/msg/Odometry", QosInfo("reliable", "volatile", 10)),
    "obstacles": ("visualization_msgs/msg/MarkerArray", QosInfo("reliable", "transient_local", 1)),
    "joint_trajectory": ("trajectory_msgs/msg/JointTrajectory", QosInfo()),
    "effort_commands": ("std_msgs/msg/Float64MultiArray", QosInfo()),
    "joint_states": ("sensor_msgs/msg/JointState", QosInfo("best_effort", "volatile", 5)),
    "~/markers": ("visualization_msgs/msg/MarkerArray", QosInfo("reliable", "transient_local", 1)),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", QosInfo()),
    # Not published: the primal-dual point each published plan's solve started from.
    "~/plan_start": ("std_msgs/msg/Float64MultiArray", QosInfo()),
}


def qos_info(profile) -> QosInfo:
    """Return the bag's record of an rclpy ``QoSProfile`` (reliability, durability, depth)."""
    return QosInfo(profile.reliability.name.lower(), profile.durability.name.lower(),
                   int(profile.depth))


def resolve(topic: str, namespace: str, node_name: str) -> str:
    """Fully qualified name of a node-relative topic, as ``ros2 bag record`` stores it."""
    ns = namespace.rstrip("/")
    if topic.startswith("/"):
        return topic
    if topic.startswith("~/"):
        return f"{ns}/{node_name}/{topic[2:]}"
    return f"{ns}/{topic}"


class NodeRecorder:
    """Records a node's topics to ``bag_dir/<name>`` from a background thread."""

    def __init__(self, bag_dir, name: str, namespace: str, node_name: str,
                 parameters: dict[str, str], offered: Mapping[str, QosInfo] | None = None
                 ) -> None:
        """``offered``: the QoS the node's own publishers really offer, by topic (overrides)."""
        self.writer = BagWriter(f"{bag_dir}/{name}", name, metadata=parameters)
        self._names = {}
        for topic, (type_name, qos) in RECORDED_TOPICS.items():
            full = resolve(topic, namespace, node_name)
            self._names[topic] = full
            self.writer.add_topic(full, type_name, (offered or {}).get(topic, qos))
        self._queue: queue.Queue = queue.Queue(maxsize=100000)
        self._error: str | None = None
        self._thread = threading.Thread(target=self._run, name="dcnlp-recorder", daemon=True)
        self._thread.start()

    @property
    def path(self):
        return self.writer.directory

    def write(self, topic: str, msg, log_time_ns: int) -> None:
        """Queue ``msg`` for ``topic`` (a key of :data:`RECORDED_TOPICS`)."""
        if self._error is not None:
            raise BagError(self._error)
        try:
            self._queue.put_nowait((self._names[topic], serialize_message(msg), log_time_ns))
        except queue.Full as err:
            raise BagError("the recorder fell 100000 messages behind the disk") from err

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue
            try:
                self.writer.write(*item)
            except BagError as err:
                self._error = str(err)

    def close(self, timeout_s: float = 10.0) -> None:
        """Drain the queue and finalize the bag (summary and metadata.yaml)."""
        self._queue.put(None)
        self._thread.join(timeout=timeout_s)
        began = time.monotonic()
        while self._thread.is_alive() and time.monotonic() - began < timeout_s:
            time.sleep(0.01)
        if self._error is not None:
            # A summary appended after a half-written record would not make the file valid.
            raise BagError(f"{self._error}; the bag was left unfinalized: everything before "
                           f"the failure reads back, and `replay recover` finalizes a copy")
        self.writer.close()
