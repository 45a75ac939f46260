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

"""Replay of recorded runs: ``replay BAG``, ``replay BAG --publish``, ``replay info BAG``.

Offline (default): every recorded request that produced a trajectory is planned again by a
fresh planner built with the recorded parameters, from the same ball state, start state and
obstacles, and compared with what was recorded. Exit status 1 on a regression.

What "the same" means. The node records, with each published plan, the obstacles it planned
around (diagnostic value ``obstacles``) and the exact primal-dual point its solve started
from (topic ``~/plan_start``). The replay solves from that point with the same options, so
the solve repeats step for step: a difference is a change in the code or the libraries,
never the warm start a busy machine happened to leave, a re-planned attempt or a warm start
that fell back to cold. Bags recorded before ``~/plan_start`` existed are replayed as
before, with the replaying planner's own warm starts (row ``start`` "own"), which can differ
from the node's when it was busy.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
import importlib
import json
import math
import sys
import time
from typing import Sequence

import numpy as np

from dcnlp_planner.bag.rosbag2 import bag_summary, read_bag, recover_bag, require_valid_schemas
from dcnlp_planner.errors import BagError, DcnlpError
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, TargetRelease

#: What counts as the same plan: joint angles (rad), torques (N m), t_f (s), relative J.
TOLERANCES = {"q_rad": 1e-3, "tau_nm": 1e-2, "tf_s": 1e-4, "cost_rel": 1e-4}


def message_class(type_name: str):
    """Return the Python class of a ROS message type such as ``nav_msgs/msg/Odometry``."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


#: The type each topic the offline replay reads must have (by the topic's last name part).
EXPECTED_TYPES = {
    "target_release": "nav_msgs/msg/Odometry",
    "obstacles": "visualization_msgs/msg/MarkerArray",
    "joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def _decode(m):
    from rclpy.serialization import deserialize_message
    try:
        return deserialize_message(m.data, message_class(m.type_name))
    except Exception as err:  # noqa: BLE001  (the C deserializer raises several kinds)
        raise BagError(f"message on {m.topic} at log time {m.log_time_ns} ns does not decode "
                       f"as {m.type_name} ({type(err).__name__}: {err}): the bag is damaged "
                       "or its schema does not describe its data") from err


@dataclass(frozen=True)
class ReplayRow:
    """One replayed request and how it compares with the recording."""

    request_id: int
    recorded_tf_s: float
    replayed_tf_s: float
    recorded_cost: float
    replayed_cost: float
    max_dq_rad: float
    max_dtau_nm: float
    status: str
    ok: bool
    #: "recorded": solved from the node's own start point; "own": this replay's warm start.
    start: str = "recorded"


def _params(contents) -> dict:
    raw = contents.metadata.get("dcnlp_planner")
    if not raw:
        raise DcnlpError(f"{contents.path} holds no dcnlp_planner parameters: not recorded by "
                         "planner_node, so it cannot be replayed offline (try --publish)")
    return {k: json.loads(v) for k, v in raw.items()}


def replay_offline(path) -> tuple[list[ReplayRow], object]:
    """Plan every recorded request again and compare (rows, bag contents)."""
    from dcnlp_planner.core.solver import InterceptPlanner, USABLE_STATUSES
    from dcnlp_planner.supervisor.catch import published_as
    from msg_adapters import conversions as conv

    contents = read_bag(path)
    require_valid_schemas(contents)
    for topic, (type_name, _) in contents.topics.items():
        expected = EXPECTED_TYPES.get(topic.rsplit("/", 1)[-1])
        if expected is not None and type_name != expected:
            raise BagError(f"{topic} is recorded as {type_name}, but planner_node's "
                           f"{topic.rsplit('/', 1)[-1]} is {expected}: not a planner_node bag")
    params = _params(contents)
    limit = params.get("torque_limit_nm", 0.0)
    planner = InterceptPlanner(PlannerConfig(
        segments=params["segments"], scheme=params["scheme"], collision=params["collision"],
        max_obstacles=params["max_obstacles"], clearance_m=params["clearance_m"],
        tf_min_s=params["tf_min_s"], tf_max_s=params["tf_max_s"],
        torque_limit_nm=limit if limit > 0 else None, tol=params["solver.tol"],
        velocity_limit_rad_s=params.get("velocity_limit_rad_s", 0.0) or None,
        max_iter=params["solver.max_iter"], max_cpu_time_s=params["solver.max_cpu_time_s"],
        derivatives=params.get("solver.derivatives", "compiled"),
        nlp_solver=params.get("solver.nlp_solver", "ipopt"),
        update_solver=params.get("solver.update_solver", "fatrop"),
        update_iterations=params.get("solver.update_iterations", 0),
        # A recording made before the parameter existed was checked by CVODES.
        plan_check=params.get("solver.plan_check", "cvodes"),
        # Recordings from before the catch modes planned the paper's intercept.
        terminal="soft" if params.get("catch_mode", "intercept") == "soft" else "intercept",
        catch_speed_m_s=params.get("catch_speed_m_s", 0.2)))
    free = None  # the obstacle-free twin, built when a recorded update used one
    statics = conv.spheres_from_parameter(params.get("static_obstacles") or [])
    obstacles: dict = {}
    releases, rows = [], []
    last_traj, obstacles_at_traj, last_start = None, (), None
    base_frame, g = params["base_frame"], params["gravity_m_s2"]
    for m in contents.messages:
        name = m.topic.rsplit("/", 1)[-1]
        if name == "obstacles":
            try:
                obstacles = conv.apply_marker_array(obstacles, _decode(m), base_frame,
                                                    params["max_obstacles"] - len(statics))
            except DcnlpError:
                pass  # the node refused it too and kept its set
        elif name == "target_release":
            releases.append(_decode(m))
        elif name == "plan_start":
            try:
                last_start = conv.solver_start_from(_decode(m))
            except DcnlpError as err:
                raise BagError(f"{m.topic} at log time {m.log_time_ns} ns: {err}") from err
        elif name == "joint_trajectory":
            last_traj, obstacles_at_traj = _decode(m), statics + tuple(obstacles.values())
        elif name == "diagnostics" and last_traj is not None:
            diag = _decode(m)
            values = conv.diagnostic_values(diag)
            kind = published_as(diag.status[0].message)
            # A late full plan started later as it is (a head start): its solve is replayed.
            # A mapped head start is a library plan, not a solve, and has nothing to repeat.
            retimed = kind == "head start" and "solved_start_ns" in values
            if not retimed and (kind not in ("planned", "updated")
                                or values.get("status") not in USABLE_STATUSES):
                continue
            rid, request = _recorded_request(values, releases, base_frame, g,
                                             obstacles_at_traj, retimed)
            if last_start is not None:
                solver = planner
                if values.get("obstacle_slots") == "0" and planner.config.max_obstacles:
                    # A plan the node solved on its obstacle-free twin.
                    if free is None:
                        free = InterceptPlanner(planner.config.without_slots())
                    solver = free
                # As the node solved it: a mapped plan is a start with multipliers.
                kind = values.get("start")
                # A catch planned again with its joint rates bounded (its first stop failed).
                bound = values.get("catch_rate_limit_rad_s")
                extra = ({"catch_rate_rad_s": float(bound), "fallback": False}
                         if bound is not None else {})
                sol = solver.solve_from_start(request, last_start,
                                              warm=kind in ("warm", "library"),
                                              update=values.get("mode") == "update",
                                              library=kind == "library", **extra)
            else:
                sol = planner.solve(request)
            row = _compare(rid, values, last_traj, sol)
            rows.append(row if last_start is not None else replace(row, start="own"))
            last_traj, last_start = None, None
    return rows, contents


def _recorded_request(values: dict, releases: list, base_frame: str, g: float,
                      obstacles_at_traj: tuple, retimed: bool) -> tuple[int, InterceptRequest]:
    """Return the request id and the request a recorded plan's diagnostic says was solved.

    Raises :class:`BagError` for a diagnostic whose values are missing or not numbers (a
    damaged or forged bag), instead of a traceback.
    """
    from msg_adapters import conversions as conv

    try:
        rid = int(values["request_id"])
        if not 0 <= rid < len(releases):
            raise BagError(f"a diagnostic names request {rid}, but the bag holds "
                           f"{len(releases)} releases before it: the bag is damaged")
        release, _ = conv.release_from_odometry(releases[rid], base_frame)
        if "ball" in values:  # the (fused) ball state the plan was made from
            ball = json.loads(values["ball"])
            release = TargetRelease(tuple(ball[:3]), tuple(ball[3:]))
        delay = float(values["start_delay_s"])
        if "start_ns" in values and "release_ns" in values:
            # Exact: the diagnostic's seconds carry 9 significant digits only.
            delay = (int(values["start_ns"]) - int(values["release_ns"])) * 1e-9
        if retimed:
            # A late plan started later as it is: solved for the start it had before.
            delay = (int(values["solved_start_ns"]) - int(values["release_ns"])) * 1e-9
        start_state = tuple(json.loads(values["start_state"]))
        used = (conv.spheres_from_json(values["obstacles"]) if "obstacles" in values
                else obstacles_at_traj)
        return rid, InterceptRequest(release.advanced(max(0.0, delay), g), used,
                                     start_state, g)
    except (KeyError, ValueError, TypeError, IndexError) as err:
        raise BagError(f"a plan's diagnostic (request {values.get('request_id', '?')}) has a "
                       f"missing or malformed value ({type(err).__name__}: {err}): the bag is "
                       "damaged") from err


def _compare(rid: int, values: dict, traj, sol) -> ReplayRow:
    n = sol.segments
    q_rec = np.array([p.positions for p in traj.points[:n + 1]])
    tau_rec = np.array([p.effort for p in traj.points[:n]])
    rec_tf, rec_cost = float(values["tf_s"]), float(values["cost"])
    if not sol.usable or q_rec.shape != sol.q.shape:
        return ReplayRow(rid, rec_tf, sol.tf_s, rec_cost, sol.cost, math.inf, math.inf,
                         sol.status, False)
    dq = float(np.abs(q_rec - sol.q).max())
    dtau = float(np.abs(tau_rec - sol.tau).max())
    # Recorded figures went through the diagnostic's 9 significant digits.
    ok = (dq <= TOLERANCES["q_rad"] and dtau <= TOLERANCES["tau_nm"]
          and abs(rec_tf - sol.tf_s) <= TOLERANCES["tf_s"] + 1e-6 * rec_tf
          and abs(rec_cost - sol.cost) <= TOLERANCES["cost_rel"] * abs(rec_cost) + 1e-5)
    return ReplayRow(rid, rec_tf, sol.tf_s, rec_cost, sol.cost, dq, dtau, sol.status, ok)


def publish(path, rate: float, topics: Sequence[str] | None) -> int:
    """Republish recorded messages on DDS with their original timing (scaled by ``rate``)."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    contents = read_bag(path)
    require_valid_schemas(contents)
    chosen = [m for m in contents.messages if not topics or m.topic in topics]
    if not chosen:
        raise DcnlpError(f"no messages on {list(topics or [])} in {path}")
    rclpy.init()
    try:
        node = rclpy.create_node("dcnlp_replay")
        pubs = {}
        for name, (type_name, qos_text) in contents.topics.items():
            if topics and name not in topics:
                continue
            latched = "transient_local" in qos_text
            # A deep history: a reliable sample is only safe until the reader acknowledges it.
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                             else DurabilityPolicy.VOLATILE)
            pubs[name] = node.create_publisher(message_class(type_name), name, qos)
        # Discovery: give every publisher up to 3 s to meet a subscriber (RViz, a planner),
        # since volatile messages sent before that are lost.
        end = time.monotonic() + 3.0
        while time.monotonic() < end and not all(p.get_subscription_count() for p in
                                                 pubs.values()):
            time.sleep(0.05)
        # Discovery is two-sided: a writer counts a reader before that reader has matched
        # it back, and reliable samples sent in between arrive later, in one burst (seen
        # in test_bag's timing check when discovery was slow). A second lets it finish.
        time.sleep(1.0)
        t0, wall0 = chosen[0].log_time_ns, time.monotonic()
        for m in chosen:
            due = wall0 + (m.log_time_ns - t0) * 1e-9 / rate
            time.sleep(max(0.0, due - time.monotonic()))
            pubs[m.topic].publish(m.data)  # the recorded CDR bytes, as rosbag2 plays them
        time.sleep(0.5)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    print(f"published {len(chosen)} messages from {path}")
    return 0


def print_info(path, as_json: bool) -> int:
    info = bag_summary(read_bag(path))
    if as_json:
        print(json.dumps(info))
        return 0
    print(f"Files:        {info['path']}")
    print(f"Duration:     {info['duration_s']:.3f} s")
    print(f"Start:        {info['start_ns'] * 1e-9:.3f} s since the epoch")
    print(f"Messages:     {info['messages']}")
    if info["recovered"]:
        print(f"Note:         {info['note']}")
    for topic, why in sorted(info["schema_problems"].items()):
        print(f"Warning:      {topic}: {why}")
    print("Topics:")
    for t in info["topics"]:
        print(f"  {t['name']:<36} {t['type']:<42} {t['count']:>6} msgs")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="replay", description="Replay, inspect or recover a dcnlp_planner recording. "
        "Forms: 'replay BAG [--publish]', 'replay info BAG', 'replay recover BAG OUT'.")
    p.add_argument("args", nargs="+", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--publish", action="store_true", help="republish on DDS instead")
    p.add_argument("--rate", type=float, default=1.0, help="time scale of --publish")
    p.add_argument("--topics", nargs="+", help="topics to --publish (default: all)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    words = list(args.args)
    try:
        if words[0] == "info" and len(words) == 2:
            return print_info(words[1], args.json)
        if words[0] == "recover" and len(words) == 3:
            contents = recover_bag(words[1], words[2])
            print(f"recovered {len(contents.messages)} messages into {words[2]}"
                  + (f" ({contents.note})" if contents.note else ""))
            return 0
        if len(words) != 1:
            print("replay: error: expected 'BAG', 'info BAG' or 'recover BAG OUT'",
                  file=sys.stderr)
            return 2
        if args.publish:
            if not (math.isfinite(args.rate) and args.rate > 0):
                print("replay: error: --rate must be a positive number", file=sys.stderr)
                return 2
            return publish(words[0], args.rate, args.topics)
        rows, contents = replay_offline(words[0])
    except DcnlpError as err:
        print(f"replay: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    if contents.recovered:
        print(f"note: {contents.note}", file=sys.stderr)
    if args.json:
        print(json.dumps({"requests": [r.__dict__ for r in rows],
                          "ok": all(r.ok for r in rows)}, default=float))
    else:
        print(f"{'request':>7} {'t_f rec':>9} {'t_f new':>9} {'J rec':>10} {'J new':>10} "
              f"{'max dq':>9} {'max dtau':>9} {'start':>8}  verdict")
        for r in rows:
            print(f"{r.request_id:>7} {r.recorded_tf_s:>9.5f} {r.replayed_tf_s:>9.5f} "
                  f"{r.recorded_cost:>10.4f} {r.replayed_cost:>10.4f} {r.max_dq_rad:>9.2e} "
                  f"{r.max_dtau_nm:>9.2e} {r.start:>8}  {'same' if r.ok else 'REGRESSION'}")
        print(f"{len(rows)} requests replayed, {sum(not r.ok for r in rows)} regressions "
              f"(tolerances: {TOLERANCES})")
    if not rows:
        print("replay: error: the bag holds no planned request", file=sys.stderr)
        return 1
    return 0 if all(r.ok for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
