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

"""The planner node's topics toward a cell, each with its QoS overridable at start-up.

ROS 2's own mechanism (``qos_overrides.<topic>.<publisher|subscription>.<policy>``
parameters): a tracker that publishes with the sensor-data profile (best effort) never
reaches a reliable subscription, and an obstacle publisher with the default profile
(volatile) never reaches a transient-local one. Such a peer is named in an ERROR
diagnostic with the override that connects it (:func:`incompatible`).
"""

from __future__ import annotations

import copy
import re
from typing import Callable

from nav_msgs.msg import Odometry
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSPolicyKind, QoSProfile,
                       ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from dcnlp_planner.errors import InvalidInputError

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: Releases: a deep reader history, so a burst is answered request by request (latest
#: wins) instead of being cut down by DDS before the node sees it.
REQUESTS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The policies a cell may override at start-up on its topics (qos_overrides parameters).
OVERRIDABLE = QoSOverridingOptions(policy_kinds=(
    QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY, QoSPolicyKind.HISTORY,
    QoSPolicyKind.DEPTH))


def create_cell_io(node: Node, on_release: Callable, on_obstacles: Callable,
                   on_joint_states: Callable, report: Callable[[str, str], None]) -> tuple:
    """Create ``node``'s topics toward the cell; return its trajectory, effort, markers publishers.

    ``report(key, message)``: how an incompatible peer is said (an ERROR, throttled by key).
    """
    def overridden(entity, topic, create):
        try:
            return create()
        except RuntimeError as err:  # rclpy's error for a bad qos_overrides value
            if "QoS override" not in str(err):
                raise
            policy = re.search(r"policy `(\w+)`", str(err))
            name = (f"qos_overrides.{node.resolve_topic_name(topic)}.{entity}."
                    f"{policy.group(1) if policy else '<policy>'}")
            raise InvalidInputError(
                f"bad {name} parameter at start-up: {err} (reliability: reliable or "
                "best_effort; durability: volatile or transient_local; history: keep_last "
                "or keep_all; depth: a positive integer)") from err

    # Copies: rclpy applies the overrides to the profile it is given, in place, and the
    # module's profiles are shared by every node of the process.
    def pub(kind, topic, qos):
        return overridden("publisher", topic, lambda: node.create_publisher(
            kind, topic, copy.copy(qos), qos_overriding_options=OVERRIDABLE,
            event_callbacks=PublisherEventCallbacks(incompatible_qos=lambda info: incompatible(
                node, report, topic, "publisher", info))))

    def sub(kind, topic, callback, qos):
        return overridden("subscription", topic, lambda: node.create_subscription(
            kind, topic, callback, copy.copy(qos), qos_overriding_options=OVERRIDABLE,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=lambda info: incompatible(
                node, report, topic, "subscription", info))))

    trajectory = pub(JointTrajectory, "joint_trajectory", RELIABLE)
    effort = pub(Float64MultiArray, "effort_commands", RELIABLE)
    markers = node.create_publisher(MarkerArray, "~/markers", LATCHED)
    sub(Odometry, "target_release", on_release, REQUESTS)
    sub(MarkerArray, "obstacles", on_obstacles, LATCHED)
    # Best effort receives from reliable and best-effort publishers alike.
    sub(JointState, "joint_states", on_joint_states, qos_profile_sensor_data)
    return trajectory, effort, markers


def incompatible(node: Node, report: Callable[[str, str], None], topic: str, entity: str,
                 info) -> None:
    """Say which peer cannot connect, and which start-up override would connect it."""
    kind = QoSPolicyKind(info.last_policy_kind)
    name = node.resolve_topic_name(topic)
    mine = node.publishers if entity == "publisher" else node.subscriptions
    qos = next(e.qos_profile for e in mine if e.topic_name == name)
    policy = kind.name.lower()
    ours = {QoSPolicyKind.RELIABILITY: qos.reliability.name.lower(),
            QoSPolicyKind.DURABILITY: qos.durability.name.lower()}.get(kind, "?")
    fix = {("subscription", QoSPolicyKind.RELIABILITY): "best_effort",
           ("subscription", QoSPolicyKind.DURABILITY): "volatile",
           ("publisher", QoSPolicyKind.RELIABILITY): "reliable",
           ("publisher", QoSPolicyKind.DURABILITY): "transient_local"}.get((entity, kind))
    peer = "publisher" if entity == "subscription" else "subscription"
    advice = (f"start the node with -p qos_overrides.{name}.{entity}.{policy}:={fix}, or "
              f"give the {peer} {ours} {policy}") if fix else (
              f"give the {peer} a {policy} compatible with this {entity}'s")
    report(
        f"qos {name} {policy}", f"a {peer} on {name} "
        f"{'offers' if peer == 'publisher' else 'requests'} a {policy} incompatible "
        f"with this node's {entity} ({ours}), so no message passes between them: "
        f"{advice} ({info.total_count} incompatible so far)")
