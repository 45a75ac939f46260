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


"""Catch a tracked ball over DDS: ``dcnlp track``.

A tracker is simulated beside an installed ``planner_node`` process: for each throw it
publishes estimates of the ball's state on ``target_release`` from the release on, at
``rate_hz``, each stamped at its sample time, with Gaussian position noise (``noise_m``,
standard deviation; velocity noise 10 x that per second, as a tracker's filter gives, not
raw differences) and published ``latency_s`` after its stamp, with the throw's id in
``child_frame_id`` and both standard deviations in the covariances. With ``outlier_rate``
each estimate is, with that probability, a tracker's glitch instead: moved
:data:`OUTLIER_M` in a random direction. The driver then measures:

* plan updates per second during the flight (trajectories received);
* update latency: an estimate's publication to the arrival of the diagnostic of the plan
  made from it (the diagnostic follows its trajectory on the same thread);
* the miss of the plan in force at the catch against the TRUE ball (not the last estimate):
  the distance from the plan's end-effector position at its catch time to where the noise-
  free ball is then.

The throws (documented, seeded, :func:`throws`): the paper's drop from (1, 0.5, 0) m, then
lobs that come down inside the reach.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import TargetRelease
from dcnlp_planner.share import PACKAGE_SCHEME
from dcnlp_planner.sim.cell import glitched, OUTLIER_M, VELOCITY_NOISE_PER_S
from dcnlp_planner.sim.throws import lobs


def throws(count: int, seed: int) -> list[TargetRelease]:
    """Return the paper's drop first, then seeded lobs (:func:`dcnlp_planner.sim.throws.lobs`).

    Each lob is in the air for 0.4-1 s inside the reach, as a ball tossed to a catcher.
    """
    return [TargetRelease((1.0, 0.5, 0.0)), *lobs(count - 1, seed)]


def _traj_catch(traj, tf_s: float, model: ArmModel) -> tuple[float, np.ndarray]:
    """Absolute catch time (s) and end-effector point of a received JointTrajectory."""
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in traj.points])
    k = int(np.argmin(np.abs(times - tf_s)))
    start = traj.header.stamp.sec + 1e-9 * traj.header.stamp.nanosec
    return start + times[k], model.end_effector(traj.points[k].positions)


def executed_cost(trajs, tf_s: float) -> float:
    """J = 0.5 * integral |tau|^2 dt of what the arm is commanded until the catch.

    ``trajs``: the (arrival, JointTrajectory) pairs of one ball, in order. Each plan is in
    force from its header stamp until the next one's (the replacement semantics of
    joint_trajectory_controller), the last until its catch at ``tf_s`` after its start;
    each point's effort is held until the next point.
    """
    def stamp(t):
        return t.sec + 1e-9 * t.nanosec
    total = 0.0
    for i, (_, traj) in enumerate(trajs):
        start = stamp(traj.header.stamp)
        end = stamp(trajs[i + 1][1].header.stamp) if i + 1 < len(trajs) else start + tf_s
        times = start + np.array([stamp(p.time_from_start) for p in traj.points])
        for k in range(len(traj.points) - 1):
            span = min(times[k + 1], end) - max(times[k], start)
            if span > 0:
                effort = np.asarray(traj.points[k].effort)
                total += 0.5 * span * float(effort @ effort)
    return total


def run(throw_count: int = 3, rate_hz: float = 100.0, noise_m: float = 0.002,
        latency_s: float = 0.01, seed: int = 0, ros_args=(), progress=print,
        outlier_rate: float = 0.0) -> dict:
    """Throw ``throw_count`` balls at a planner_node process; return the figures."""
    from dcnlp_planner.tools.harness import NodeProcess, percentiles
    model = ArmModel()
    rng = np.random.default_rng(seed + 1)
    # Apart from the noise's generator: the same seed gives the same noise with or without.
    glitches = np.random.default_rng(seed + 2)
    outliers = 0
    velocity_noise = VELOCITY_NOISE_PER_S * noise_m
    results, latencies, first_latencies, rates = [], [], [], []
    sent_total = 0
    with NodeProcess(["-p", "start_from:=home", *ros_args]) as node:
        for i, ball in enumerate(throws(throw_count, seed)):
            target = f"throw{i}"
            first_seq = sent_total
            before_traj = len(node.trajectories)
            sends: list[tuple[int, float]] = []
            t0_ns = node.node.get_clock().now().nanoseconds + int(0.05 * 1e9)
            period = 1.0 / rate_hz
            k = 0
            while True:
                stamp_ns = t0_ns + int(round(k * period * 1e9))
                due = stamp_ns * 1e-9 + latency_s
                wait = due - node.node.get_clock().now().nanoseconds * 1e-9
                if wait > 0:
                    time.sleep(wait)
                t = (stamp_ns - t0_ns) * 1e-9
                seen = ball.advanced(t)
                if seen.position_m[2] < -3.2:
                    break  # below anything the arm reaches
                pos = np.add(seen.position_m, rng.normal(0.0, noise_m, 3))
                vel = np.add(seen.velocity_m_s, rng.normal(0.0, velocity_noise, 3))
                pos, moved = glitched(pos, outlier_rate, glitches)
                outliers += moved
                sent = node.release(tuple(pos), tuple(vel), stamp_ns=stamp_ns,
                                    target_id=target, sigma_m=noise_m,
                                    sigma_m_s=velocity_noise)
                sends.append((stamp_ns, sent))
                k += 1
                if t > 2.0:
                    break
            time.sleep(1.0)  # the last plans and their diagnostics
            with node.lock:
                trajs = node.trajectories[before_traj:]
                diags = list(node.diagnostics)
            sent_total += len(sends)
            result = _score(ball, t0_ns, first_seq, trajs, diags, sends, model)
            result["throw"] = i
            results.append(result)
            latencies += result.pop("latencies_s")
            first_latencies += result.pop("first_latencies_s")
            if result["updates"] > 1:
                rates.append(result["update_hz"])
            progress(f"throw {i}: {result['plans']} plans ({result['updates']} updates, "
                     f"{result['update_hz']:.0f} Hz), miss of the plan in force against the "
                     f"true ball {result['miss_true_m'] * 1e3:.2f} mm, first command "
                     f"{result['first_start_delay_s'] * 1e3:.0f} ms after the release"
                     f"{' (head start)' if result['head_start'] else ''}, executed J = "
                     f"{result['executed_cost']:.2f}"
                     if result["plans"] else f"throw {i}: no plan ({result['why']})")
            time.sleep(1.5)  # the arm brakes to rest before the next throw
    lat, first = percentiles(latencies), percentiles(first_latencies)
    caught = [r for r in results if r["plans"] and r["miss_true_m"] <= 0.01]
    return {"throws": len(results), "rate_hz": rate_hz, "noise_m": noise_m,
            "latency_s": latency_s, "outlier_rate": outlier_rate, "outliers_sent": outliers,
            "planned": sum(1 for r in results if r["plans"]),
            "within_1cm": len(caught),
            "miss_true_m": [r.get("miss_true_m") for r in results],
            "update_hz": float(np.median(rates)) if rates else 0.0,
            "update_latency_p50_s": lat["p50"], "update_latency_p99_s": lat["p99"],
            "first_plan_latency_p50_s": first["p50"], "per_throw": results}


def _score(ball: TargetRelease, t0_ns: int, first_seq: int, trajs, diags, sends,
           model: ArmModel) -> dict:
    """Figures of one throw; the node numbered its estimates ``first_seq`` on."""
    from dcnlp_planner.supervisor.catch import published_as
    from msg_adapters.conversions import diagnostic_values
    plans = {}
    refusals = []
    head_starts = []
    for arrival, d in diags:
        values = diagnostic_values(d)
        seq = int(values.get("request_id", -1))
        if not first_seq <= seq < first_seq + len(sends):
            continue
        text = d.status[0].message
        kind = published_as(text)
        if kind in ("planned", "updated"):
            plans.setdefault(seq, (arrival, values))
        elif kind == "head start":
            # A ball's first plan, though not planned for it: its latency is the first's.
            head_starts.append(arrival - sends[seq - first_seq][1])
        else:
            refusals.append(text)
    # The update latency is of updates only: a new ball's first plan is a full solve (or a
    # head start) with a latency of its own, reported apart.
    latencies = [arrival - sends[seq - first_seq][1] for seq, (arrival, values) in plans.items()
                 if values.get("mode") == "update"]
    first = head_starts + [arrival - sends[seq - first_seq][1]
                           for seq, (arrival, values) in plans.items()
                           if values.get("mode") != "update"]
    if not trajs or not plans:
        return {"plans": 0, "updates": 0, "update_hz": 0.0, "miss_true_m": math.inf,
                "why": refusals[-1] if refusals else "no diagnostic", "latencies_s": latencies,
                "first_latencies_s": first}
    final_values = plans[max(plans)][1]
    catch_s, ee = _traj_catch(trajs[-1][1], float(final_values["tf_s"]), model)
    true_ball = ball.position_at(catch_s - t0_ns * 1e-9)
    span = trajs[-1][0] - trajs[0][0]
    return {"plans": len(trajs), "updates": len(trajs) - 1,
            "update_hz": (len(trajs) - 1) / span if span > 0 else 0.0,
            "miss_true_m": float(np.linalg.norm(ee - true_ball)),
            "final_cost": float(final_values["cost"]), "refusals": len(refusals),
            "executed_cost": executed_cost(trajs, float(final_values["tf_s"])),
            "first_start_delay_s": _stamp_s(trajs[0][1]) - t0_ns * 1e-9,
            "head_start": "head start" in _first_plan_text(diags, first_seq, len(sends)),
            "latencies_s": latencies, "first_latencies_s": first,
            "iterated": sum(1 for _, values in plans.values()
                            if values.get("status") == "iterated")}


def _stamp_s(traj) -> float:
    return traj.header.stamp.sec + 1e-9 * traj.header.stamp.nanosec


def _first_plan_text(diags, first_seq: int, count: int) -> str:
    """Return the message of this ball's first published plan (head start or full)."""
    from dcnlp_planner.core.solver import USABLE_STATUSES
    from msg_adapters.conversions import diagnostic_values
    for _, d in diags:
        values = diagnostic_values(d)
        if first_seq <= int(values.get("request_id", -1)) < first_seq + count and (
                values.get("mode") in ("head_start", "full", "update")
                and values.get("status") in ("provisional", *USABLE_STATUSES)):
            return d.status[0].message
    return ""


def main(args) -> int:
    ros_args = ()
    if args.library == "none":
        ros_args = ("-p", "solution_library:=''")
    elif args.library is not None:
        path = args.library if args.library.startswith(PACKAGE_SCHEME) else os.path.abspath(
            args.library)
        ros_args = ("-p", f"solution_library:={path}")
    for item in args.param or ():
        ros_args += ("-p", item)
    res = run(args.throws, args.rate, args.noise, args.latency, args.seed, ros_args,
              progress=lambda m: print(m, flush=True) if not args.json else None,
              outlier_rate=args.outliers)
    print(json.dumps(res) if args.json else summary(res))
    return 0


def summary(res: dict) -> str:
    """One line of figures; "n/a" where no throw got a plan to measure."""
    def ms(value):
        return "n/a" if value is None else f"{value * 1e3:.1f} ms"
    return (f"{res['planned']}/{res['throws']} throws planned, {res['within_1cm']} within "
            f"1 cm of the true ball; updates at {res['update_hz']:.0f} Hz (median), update "
            f"latency p50 {ms(res['update_latency_p50_s'])}, p99 "
            f"{ms(res['update_latency_p99_s'])}; a ball's first plan (head start or full) "
            f"{ms(res.get('first_plan_latency_p50_s'))} (p50)"
            + (f"; {res['outliers_sent']} glitches of {OUTLIER_M:g} m sent"
               if res.get("outliers_sent") else ""))
