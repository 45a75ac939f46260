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

"""Record the sample bags in ``bags/`` with the node itself: ``dcnlp record-samples``.

``case0``: the paper's Case 0. ``sweep``: its obstacle sweep, one release per radius with
the sphere sent as a latched SPHERE marker first, the arm at rest at home for every case
(``start_from: home``), clearance 0 as in the paper. Releases are stamped LEAD_S ahead, so
the node starts each plan at the release instant, as the paper's arm does.
"""

from __future__ import annotations

from pathlib import Path
import shutil
import time
from typing import Mapping

from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
import rclpy
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker, MarkerArray

from dcnlp_planner.ros.node import LATCHED, PlannerNode, RELIABLE
from dcnlp_planner.ros.spinning import BackgroundSpinner
from dcnlp_planner.core.paper import OBSTACLE_CENTER_M, PAPER_RELEASE_M, SWEEP_RADII_M

#: How far ahead (s) a release is announced. 1.5 s until 2026-12-17: on a machine 2x
#: slower than usual, the sweep's full solves with the largest spheres took longer than
#: that, ended after the release, and their re-plans were refused (3 of 11 releases).
LEAD_S = 3.0


def _release(node) -> Odometry:
    msg = Odometry()
    msg.header.frame_id = "base_link"
    ns = node.get_clock().now().nanoseconds + int(LEAD_S * 1e9)
    msg.header.stamp = Time(sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = \
        PAPER_RELEASE_M
    return msg


def _obstacle(radius: float) -> MarkerArray:
    clear = Marker()
    clear.action = Marker.DELETEALL
    markers = [clear]
    if radius > 0:
        m = Marker()
        m.header.frame_id = "base_link"
        m.ns, m.id, m.type, m.action = "table2", 0, Marker.SPHERE, Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = OBSTACLE_CENTER_M
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 2 * radius
        markers.append(m)
    return MarkerArray(markers=markers)


def record(out_dir, name: str, radii, progress=print,
           overrides: Mapping[str, object] | None = None) -> Path:
    """Run the node with recording on through one release per radius; return the bag.

    ``overrides``: further node parameters (name -> value), e.g. fewer segments in tests.
    """
    out = Path(out_dir)
    if (out / name).exists():
        shutil.rmtree(out / name)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = PlannerNode(context=context, parameter_overrides=[
        Parameter("record", value=True), Parameter("bag_dir", value=str(out)),
        Parameter("bag_name", value=name), Parameter("max_obstacles", value=1),
        Parameter("clearance_m", value=0.0), Parameter("start_from", value="home"),
        # The paper's scenario at the CLI's resolution (the node's default is 30), with
        # no library: the shipped map is made for the default NLP.
        Parameter("segments", value=100), Parameter("solution_library", value=""),
        # The paper's problem: its intercept (braked to rest around the sphere after it).
        Parameter("catch_mode", value="intercept"),
        *(Parameter(k, value=v) for k, v in (overrides or {}).items())])
    driver = rclpy.create_node("sample_driver", context=context)
    releases = driver.create_publisher(Odometry, "target_release", RELIABLE)
    obstacles = driver.create_publisher(MarkerArray, "obstacles", LATCHED)
    spinner = BackgroundSpinner(context, [node, driver])
    try:
        time.sleep(1.0)
        for radius in radii:
            obstacles.publish(_obstacle(radius))
            # Wait for this very sphere, not just for a count of one: the previous radius
            # also counts one, and a release planned around it would record the wrong case.
            want = [radius] if radius > 0 else []
            end = time.monotonic() + 5
            while (sorted(o.radius_m for o in node._obstacles.values()) != want
                   and time.monotonic() < end):
                time.sleep(0.02)
            before = node.stats["planned"] + node.stats["failed"] + node.stats["rejected"]
            releases.publish(_release(node))
            end = time.monotonic() + 30
            while (node.stats["planned"] + node.stats["failed"] + node.stats["rejected"]
                   == before and time.monotonic() < end):
                time.sleep(0.02)
            time.sleep(LEAD_S + 1.2)  # the stream: 0.63 s of catch and 0.4 s of braking
            progress(f"{name}: Rs = {radius:.1f} m recorded ({node.stats})")
    finally:
        # The planner's own threads first (worker, torque stream, recorder), then the
        # spinning thread, the executor and the context, in that order.
        node.shutdown()
        spinner.stop()
    return out / name


def record_samples(out_dir, progress=print) -> list[Path]:
    """Record ``case0`` and ``sweep`` into ``out_dir``."""
    return [record(out_dir, "case0", (0.0,), progress),
            record(out_dir, "sweep", SWEEP_RADII_M, progress)]
