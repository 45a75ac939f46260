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


"""The tracked catch over real DDS: a stream of estimates of one ball, re-planned.

An in-process planner node and a test tracker talk over DDS. The world is slowed down
(gravity 2.5 m/s^2, the node told so) so that the flight leaves room for several updates
on any machine; what is checked is the loop, not speed: plans keep coming from newer
estimates, each update splices into the trajectory in force continuously, and the plan in
force at the catch meets the true (noise-free) ball.
"""

import time

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from ros_harness import fresh_domain_id, Listener, release_msg, Spinner

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import TargetRelease
from dcnlp_planner.ros.node import PlannerNode
from dcnlp_planner.supervisor.catch import published_as
from msg_adapters.conversions import diagnostic_values, ns_to_time, time_to_ns

G = 2.5
BALL = TargetRelease((1.0, 0.5, 0.3))
RATE_HZ = 50.0


def _positions_at(traj, t_abs_s):
    """Joint angles of a received trajectory at absolute time ``t_abs_s`` (linear)."""
    start = time_to_ns(traj.header.stamp) * 1e-9
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in traj.points]) + start
    q = np.array([p.positions for p in traj.points])
    return np.array([np.interp(t_abs_s, times, q[:, j]) for j in range(3)])


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    bag_dir = tmp_path_factory.mktemp("bags")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = PlannerNode(context=context, parameter_overrides=[
        Parameter("segments", value=30), Parameter("gravity_m_s2", value=G),
        Parameter("start_from", value="home"), Parameter("max_intercept_error_m", value=0.02),
        Parameter("latency_budget_s", value=0.2), Parameter("tf_max_s", value=3.0),
        Parameter("record", value=True), Parameter("bag_dir", value=str(bag_dir)),
        Parameter("bag_name", value="tracked")])
    listener = Listener(context)
    spinner = Spinner(context, node, listener.node)
    time.sleep(1.0)
    rng = np.random.default_rng(3)
    release_ns = node.get_clock().now().nanoseconds + int(0.6e9)  # announced ahead
    sent = 0
    try:
        k = 0
        while True:
            stamp = release_ns + int(k * 1e9 / RATE_HZ)
            t = k / RATE_HZ
            if t > 2.2:
                break
            if k > 0:  # the stream: estimates from the release on, in real time
                while node.get_clock().now().nanoseconds < stamp:
                    time.sleep(0.001)
            seen = BALL.advanced(t, G)
            msg = release_msg(ns_to_time(stamp),
                              tuple(np.add(seen.position_m, rng.normal(0, 0.001, 3))),
                              tuple(np.add(seen.velocity_m_s, rng.normal(0, 0.005, 3))))
            msg.child_frame_id = "ball"
            listener.release_pub.publish(msg)
            sent += 1
            k += 1
        time.sleep(1.0)
        with listener.lock:
            trajs, diags = list(listener.trajectories), list(listener.diagnostics)
        node.shutdown()  # finalizes the bag
        yield node, trajs, diags, sent, release_ns, bag_dir / "tracked"
    finally:
        node.shutdown()
        spinner.stop()


def _published(diags) -> list[dict]:
    """The values of every diagnostic that came with a trajectory, in order.

    A plan ("planned", "updated") or a head start: here a late first plan started later as
    it is (on a loaded machine the ball's first full plan can be ready a few ms late).
    """
    return [diagnostic_values(d) for _, d in diags if published_as(d.status[0].message)]


def test_the_stream_is_planned_once_and_then_updated(tracked):
    node, trajs, diags, sent, _, _ = tracked
    assert node.stats["received"] == sent and node.stats["rejected"] == 0
    modes = [v.get("mode") for v in _published(diags)]
    # The ball's one full plan, sent late as a head start where it was ready late.
    assert modes[0] in ("full", "head_start") and modes.count(modes[0]) == 1, modes
    assert "full" not in modes[1:] and "head_start" not in modes[1:], modes
    # Usually 4-6; at least one splice is what the continuity test below needs. (From the
    # other local minimum of the first plan, a catch at t_f = 1.3 s, later updates can
    # fail to converge within update_max_iter: issue 11 keeps that open.)
    assert modes.count("update") >= 1, [d.status[0].message for _, d in diags]
    assert len(trajs) == len(modes)
    # Updates come from our Newton step (the default update solver), full plans from the
    # SQP (the node's default) or IPOPT, its fallback; a diagnostic names which.
    solvers = [(v.get("mode"), v.get("nlp_solver")) for v in _published(diags)]
    assert solvers[0][1] in ("sqp", "ipopt"), solvers
    assert ("update", "newton") in solvers, solvers
    # Each update comes from a newer estimate and starts later.
    stamps = [time_to_ns(t.header.stamp) for _, t in trajs]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_every_update_splices_continuously_into_the_trajectory_in_force(tracked):
    _, trajs, _, _, _, _ = tracked
    for (_, old), (_, new) in zip(trajs, trajs[1:]):
        t_s = time_to_ns(new.header.stamp) * 1e-9
        assert np.allclose(new.points[0].positions, _positions_at(old, t_s), atol=2e-3)


def test_the_plan_in_force_at_the_catch_meets_the_true_ball(tracked):
    node, trajs, diags, _, release_ns, _ = tracked
    final = _published(diags)[-1]
    traj = trajs[-1][1]
    tf = float(final["tf_s"])
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in traj.points])
    k = int(np.argmin(np.abs(times - tf)))
    catch_s = time_to_ns(traj.header.stamp) * 1e-9 + times[k]
    truth = BALL.position_at(catch_s - release_ns * 1e-9, G)
    miss = np.linalg.norm(ArmModel().end_effector(traj.points[k].positions) - truth)
    assert miss < 0.01, miss


def test_the_recorded_stream_replays_every_plan_update_exactly(tracked, capsys):
    """The bag holds the estimates and every plan; each replays from its recorded start."""
    import json
    from dcnlp_planner.bag.replay import main as replay_main
    from dcnlp_planner.bag.rosbag2 import read_bag
    _, trajs, _, sent, _, bag = tracked
    contents = read_bag(bag)
    counts = {t: 0 for t in contents.topics}
    for m in contents.messages:
        counts[m.topic] += 1
    assert counts["/target_release"] == sent
    assert counts["/joint_trajectory"] == counts["/dcnlp_planner/plan_start"] == len(trajs)
    capsys.readouterr()
    assert replay_main([str(bag), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["requests"]
    assert len(rows) == len(trajs)
    bad = [r for r in rows if not (r["ok"] and r["start"] == "recorded"
                                   and r["max_dq_rad"] == 0.0)]
    assert not bad, bad


def test_a_late_first_plan_sent_as_a_head_start_is_recorded_and_replays_exactly(
        tmp_path, capsys):
    """A new ball's full plan ready just after its start goes out later as a head start.

    The first solve is made to end 5 ms after the announced release (as on a loaded
    machine), so the supervisor starts that plan later as it is and splices an update into
    it. The bag holds both plans, and the replay repeats both solves: the head start's from
    the start it was solved for (``solved_start_ns``), not the later one it was sent with.
    """
    import json
    from dcnlp_planner.bag.replay import main as replay_main
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = PlannerNode(context=context, parameter_overrides=[
        Parameter("segments", value=30), Parameter("gravity_m_s2", value=G),
        Parameter("start_from", value="home"), Parameter("latency_budget_s", value=0.2),
        # Fixed, not tracked: under the parallel suite's load the tracked latency let the
        # retimed plan's checks end after its new start, and it was solved again instead
        # (seen in CI). 80 ms late, the drop's plan misses it by about 0.2 m, inside the
        # provisional bound.
        Parameter("head_start_latency_s", value=0.08),
        Parameter("tf_max_s", value=3.0), Parameter("record", value=True),
        Parameter("bag_dir", value=str(tmp_path)), Parameter("bag_name", value="late")])
    listener = Listener(context)
    spinner = Spinner(context, node, listener.node)
    connected = listener.wait_connected()
    release_ns = node.get_clock().now().nanoseconds + int(0.5e9)
    planners = [p for p in (node.planner, node.free_planner) if p is not None]
    real = {id(p): p.solve for p in planners}

    def late(planner):
        def solve(request, *args, **kwargs):
            sol = real[id(planner)](request, *args, **kwargs)
            for p in planners:
                p.solve = real[id(p)]  # the first full solve only
            while node.get_clock().now().nanoseconds < release_ns + 5_000_000:
                time.sleep(0.001)
            return sol
        return solve

    try:
        assert connected
        for p in planners:
            p.solve = late(p)
        listener.release_pub.publish(release_msg(ns_to_time(release_ns), BALL.position_m,
                                                 BALL.velocity_m_s))
        listener.wait_for(lambda lst: len(lst.trajectories) >= 2, 30.0)
        time.sleep(0.5)
        with listener.lock:
            trajs, diags = list(listener.trajectories), list(listener.diagnostics)
    finally:
        node.shutdown()  # finalizes the bag
        spinner.stop()
    plans = _published(diags)
    assert [v["mode"] for v in plans][:2] == ["head_start", "update"], [
        d.status[0].message for _, d in diags]
    head = plans[0]
    assert head["status"] == "provisional" and float(head["retimed_ms"]) > 5.0
    assert int(head["start_ns"]) - int(head["solved_start_ns"]) == pytest.approx(
        float(head["retimed_ms"]) * 1e6, abs=1.0)
    assert len(trajs) == len(plans)
    capsys.readouterr()
    assert replay_main([str(tmp_path / "late"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["requests"]
    assert len(rows) == len(trajs)
    assert all(r["ok"] and r["start"] == "recorded" and r["max_dq_rad"] == 0.0
               for r in rows), rows


def test_track_scores_update_latency_apart_from_a_balls_first_plan():
    from dcnlp_planner.core.paper import paper_request
    from dcnlp_planner.core.problem import PlannerConfig
    from dcnlp_planner.core.solver import InterceptPlanner
    from dcnlp_planner.tools.track import _score
    from msg_adapters.conversions import diagnostic, joint_trajectory
    sol = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=0)).solve(
        paper_request(0.0), warm=False)
    t0_ns = 1_000_000_000
    traj = joint_trajectory(sol, ["a", "b", "c"], t0_ns, "base_link")
    sends = [(t0_ns + k * 10_000_000, 1.0 + 0.01 * k) for k in range(4)]
    said = [(0, "full", "solved", 1.080), (1, "update", "iterated", 1.025),
            (2, "update", "solved", 1.032)]
    words = {"full": "planned", "update": "updated"}
    diags = [(arrival, diagnostic("OK", f"release {seq} {words[mode]}: ...",
                                  {"request_id": seq, "mode": mode, "status": status,
                                   "tf_s": sol.tf_s, "cost": sol.cost}, 0))
             for seq, mode, status, arrival in said]
    trajs = [(arrival, traj) for *_, arrival in said]
    # A refusal that says "planned" is not a plan (it has no t_f: this raised KeyError).
    diags.append((1.04, diagnostic("ERROR", "release 3 rejected: the ball's path never comes "
                                   "within the arm's reach (3 estimates in a row); its later "
                                   "estimates are planned only once one comes within reach",
                                   {"request_id": 3, "mode": "update"}, 0)))
    got = _score(TargetRelease((1.0, 0.5, 0.0)), t0_ns, 0, trajs, diags, sends, ArmModel())
    assert got["refusals"] == 1
    # Updates only in the update latency; the full solve's 80 ms apart.
    assert got["latencies_s"] == pytest.approx([0.015, 0.012])
    assert got["first_latencies_s"] == pytest.approx([0.080])
    assert got["iterated"] == 1 and got["updates"] == 2
    assert got["miss_true_m"] < 1e-3
