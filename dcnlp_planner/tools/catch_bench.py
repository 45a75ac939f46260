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


"""Score the planner in the simulated cell over DDS: ``dcnlp catch-bench``.

It starts the installed ``planner_node`` as a process of its own on a private ROS domain
(localhost discovery), and runs the ``sim_cell`` node in this process: MuJoCo executes the
torque stream the planner sends, the simulated tracker streams estimates of each throw, and
the planner re-plans from them and from the cell's ``joint_states``. It prints:

* the catch rate over the catchable throws, and the closest approach of each (``miss_m``);
* plan updates per second during a flight (trajectories received, median over throws);
* update latency: an estimate's publication by the cell to the arrival of the diagnostic
  of the plan made from it (which the planner publishes right after the trajectory).

``--quick`` throws at most 10 balls (5 by default).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time

import numpy as np

LOG = logging.getLogger(__name__)
QUICK_THROWS = 5


def _cell_parameters(args, summary_path: str) -> list:
    from rclpy.parameter import Parameter
    values = {"throws": args.throws, "distribution": args.distribution, "seed": args.seed,
              "tracker.rate_hz": float(args.rate), "tracker.noise_m": float(args.noise),
              "tracker.outlier_rate": float(args.outliers),
              "tracker.latency_s": float(args.latency), "summary_path": summary_path,
              "tracker.ids": not args.no_ids,
              "catch_radius_m": float(args.catch_radius), "start_delay_s": 0.5,
              # The cell throws the ball the planner is told of.
              "ball.mass_kg": float(args.ball_mass), "ball.radius_m": float(args.ball_radius)}
    if args.obstacle:  # an empty list would be typed a byte array
        values["obstacles"] = [float(v) for o in args.obstacle for v in o]
    return [Parameter(k, value=v) for k, v in values.items()]


def planner_parameters(args) -> list[str]:
    """Return the planner_node's ``-p`` arguments: the catch's options, the cell's spheres.

    Then ``--planner-param``'s, which win, as the later ``-p`` does.
    """
    params = []
    if getattr(args, "catch_mode", None):
        params.append(f"catch_mode:={args.catch_mode}")
    for name, option in (("catch_speed_m_s", "catch_speed"), ("ball_mass_kg", "ball_mass"),
                         ("stop_time_s", "stop_time"), ("ball_radius_m", "ball_radius")):
        params.append(f"{name}:={float(getattr(args, option))!r}")
    if getattr(args, "obstacle", None):
        flat = ", ".join(repr(float(v)) for o in args.obstacle for v in o)
        params.append(f"static_obstacles:=[{flat}]")
    return [arg for param in (*params, *args.planner_param) for arg in ("-p", param)]


class _Published:
    """Wraps the cell's estimate publisher to note when each estimate went out."""

    def __init__(self, publisher) -> None:
        self._publisher = publisher
        self.sent: dict[int, float] = {}

    def publish(self, msg) -> None:
        from msg_adapters.conversions import time_to_ns
        self.sent[time_to_ns(msg.header.stamp)] = time.monotonic()
        self._publisher.publish(msg)

    def __getattr__(self, name):
        return getattr(self._publisher, name)


def run(args, progress=print) -> dict:
    """Throw ``args.throws`` balls at a planner_node process; return the figures."""
    import tempfile

    from dcnlp_planner.ros.sim_cell import SimCellNode
    from dcnlp_planner.ros.spinning import BackgroundSpinner, light_executor
    from dcnlp_planner.tools.harness import NodeProcess, percentiles
    from msg_adapters.conversions import diagnostic_values

    with tempfile.TemporaryDirectory() as tmp:
        summary_path = os.path.join(tmp, "summary.json")
        ros_args = planner_parameters(args)
        with NodeProcess(ros_args) as planner:
            cell = SimCellNode(context=planner.context, keep_paths=bool(args.plot),
                               parameter_overrides=_cell_parameters(args, summary_path))
            cell.pub_est = _Published(cell.pub_est)
            # The cell's controller takes a command when its callback runs: the light
            # executor keeps that close to the command's arrival.
            spinner = BackgroundSpinner(planner.context, [cell],
                                        executor=light_executor(planner.context))
            started = time.monotonic()
            reported = 0
            try:
                while not cell.done.wait(0.2):
                    run_ = cell.run
                    if run_ is not None and len(run_.results) > reported:
                        for r in run_.results[reported:]:
                            progress(_line(r))
                        reported = len(run_.results)
                    if time.monotonic() - started > 60 + 6 * args.throws:
                        raise TimeoutError("the cell did not finish its throws in time")
                for r in cell.run.results[reported:]:
                    progress(_line(r))
                time.sleep(0.3)
                paths = cell.run.paths
            finally:
                cell.shutdown()
                spinner.stop(shutdown_context=False)
            with open(summary_path) as f:
                summary = json.load(f)
            with planner.lock:
                trajs = list(planner.trajectories)
                diags = list(planner.diagnostics)
    latencies = []
    for arrival, d in diags:
        values = diagnostic_values(d)
        text = d.status[0].message
        stamp = values.get("estimate_stamp_ns")
        if stamp is None or not ("planned" in text or "updated" in text):
            continue
        sent = cell.pub_est.sent.get(int(stamp))
        if sent is not None:
            latencies.append(arrival - sent)
    rates = _update_rates(summary["per_throw"], trajs, cell)
    _planner_outcomes(summary["per_throw"], diags)
    firsts = _first_commands(summary["per_throw"], trajs, cell)
    lat = percentiles(latencies)
    summary.update({
        "update_hz": float(np.median(rates)) if rates else 0.0,
        "update_latency_p50_s": lat["p50"], "update_latency_p99_s": lat["p99"],
        "plans": len(trajs),
        "first_command_s_p50": float(np.median(firsts)) if firsts else None,
        "first_commanded": len(firsts)})
    if args.plot:
        _plot(args.plot, summary, trajs, paths, cell)
    return summary


def _planner_outcomes(per_throw, diags) -> None:
    """Add to each throw what the planner said of it: plans, and its last word if not a plan."""
    from dcnlp_planner.core.solver import USABLE_STATUSES
    from msg_adapters.conversions import diagnostic_values
    by_target: dict[str, list] = {}
    for _, d in diags:
        values = diagnostic_values(d)
        if "target_id" in values:
            by_target.setdefault(values["target_id"], []).append(
                (values.get("status"), d.status[0].message))
    for r in per_throw:
        said = by_target.get(f"throw{r['throw']}", [])
        r["planner_plans"] = sum(1 for status, _ in said if status in USABLE_STATUSES)
        others = [text for status, text in said if status not in USABLE_STATUSES]
        r["planner_last_refusal"] = others[-1] if others else None


def _first_commands(per_throw, trajs, cell) -> list[float]:
    """Add to each throw when its first plan's first command was due (s after the release).

    The first trajectory whose start (its header's stamp, when its first command is sent)
    falls between the throw's release and the next one's; returned for the catchable
    throws that got one.
    """
    from msg_adapters.conversions import time_to_ns
    stamps = sorted(time_to_ns(t.header.stamp) for _, t in trajs)
    releases = sorted(r["release_s"] for r in per_throw)
    out = []
    for r in per_throw:
        begin = cell.t0_ns + r["release_s"] * 1e9
        later = [t for t in releases if t > r["release_s"]]
        end = cell.t0_ns + later[0] * 1e9 if later else math.inf
        first = next((s for s in stamps if begin <= s < end), None)
        r["first_command_s"] = None if first is None else (first - begin) * 1e-9
        if first is not None and r["catchable"]:
            out.append(r["first_command_s"])
    return out


def _update_rates(per_throw, trajs, cell) -> list[float]:
    """Trajectories per second over each throw's flight (release to its catch or end)."""
    from msg_adapters.conversions import time_to_ns
    t0_ns = cell.t0_ns
    stamps = [time_to_ns(t.header.stamp) for _, t in trajs]
    out = []
    for r in per_throw:
        begin = t0_ns + r["release_s"] * 1e9
        end = begin + (r["catch_s"] if r["catch_s"] is not None else r["closest_s"]) * 1e9
        n = sum(1 for s in stamps if begin <= s <= end)
        span = (end - begin) * 1e-9
        if n > 1 and span > 0:
            out.append((n - 1) / span)
    return out


def _line(r) -> str:
    label = "catchable" if r.catchable else "out of reach"
    if r.held:
        verdict = (f"held, captured {r.capture_s:.3f} s after release at "
                   f"{r.capture_speed_m_s:.2f} m/s relative")
    elif r.caught:
        verdict = f"met {r.catch_s:.3f} s after release, not held ({r.grip})"
    else:
        verdict = f"missed, closest {r.miss_m * 1e3:.1f} mm"
    clear = ("" if not math.isfinite(r.min_clearance_m) else
             f", {'COLLISION' if r.collision else 'clearance'} {r.min_clearance_m * 1e3:.0f} mm")
    return (f"throw {r.throw} ({r.kind}, {label}): {verdict}, {r.commands} torque commands, "
            f"J = {r.energy_j:.1f}{clear}")


def _plot(folder: str, summary, trajs, paths, cell) -> None:
    """One throw (the first catchable): ball, end effector, and each plan over time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dcnlp_planner.core.model import ArmModel
    from msg_adapters.conversions import time_to_ns
    os.makedirs(folder, exist_ok=True)
    pick = next((r for r in summary["per_throw"] if r["catchable"]), None)
    if pick is None or not paths:
        return
    path = next(p["path"] for p in paths if p["throw"] == pick["throw"])
    model = ArmModel()
    t = path[:, 0]
    # The MuJoCo ball (columns 13-15): in the gripper after a capture, not on its parabola.
    ee, ball = path[:, 4:7], path[:, 13:16]
    release_ns = cell.t0_ns + pick["release_s"] * 1e9
    fig = plt.figure(figsize=(17, 5))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*ball.T, color="tab:orange", label="ball (MuJoCo)")
    ax.plot(*ee.T, color="tab:blue", lw=2, label="end effector (MuJoCo)")
    ax2 = fig.add_subplot(1, 3, 2)
    ax2.semilogy(t, np.linalg.norm(ee - ball, axis=1), color="tab:blue",
                 label="end effector to ball")
    ax2.axhline(summary["catch_radius_m"], color="k", ls=":", label="catch radius")
    plans = 0
    for _, traj in trajs:
        rel = (time_to_ns(traj.header.stamp) - release_ns) * 1e-9
        if not 0 <= rel <= t[-1]:
            continue
        plans += 1
        pts = np.array([model.end_effector(p.positions) for p in traj.points])
        ax.plot(*pts.T, color="tab:green", lw=0.6, alpha=0.5,
                label="plans" if plans == 1 else None)
        ax2.axvline(rel, color="tab:green", lw=0.5, alpha=0.4)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax2.set_xlabel("time from release (s); green: a plan update starts")
    ax2.set_ylabel("distance (m)")
    ax2.legend(fontsize=8)
    # What a gripper at the tip has to take: the speed relative to the ball around the catch.
    ax3 = fig.add_subplot(1, 3, 3)
    relative = np.linalg.norm(np.gradient(ee - ball, t, axis=0), axis=1)
    met = pick.get("capture_s") or pick.get("catch_s")
    window = (t >= met - 0.3) & (t <= met + 0.3) if met is not None else np.ones_like(t, bool)
    ax3.plot(t[window], relative[window], color="tab:purple",
             label="end effector relative to the ball")
    ax3.axhline(cell.cell_settings.capture_speed_m_s, color="k", ls=":",
                label="the gripper closes below this")
    if pick.get("capture_s") is not None:
        ax3.axvline(pick["capture_s"], color="tab:red", lw=1,
                    label=f"capture at {pick['capture_speed_m_s']:.2f} m/s")
    ax3.set_xlabel("time from release (s)")
    ax3.set_ylabel("relative speed (m/s)")
    ax3.set_ylim(0, max(2.0, 1.1 * cell.cell_settings.capture_speed_m_s))
    ax3.legend(fontsize=8)
    verdict = ("held" if pick.get("held") else "caught, not held" if pick["caught"]
               else "missed")
    fig.suptitle(f"throw {pick['throw']}: {verdict}, closest {pick['miss_m'] * 1e3:.1f} mm, "
                 f"{plans} plans; tracker {summary['tracker_rate_hz']:g} Hz, "
                 f"{summary['noise_m'] * 1e3:g} mm, {summary['latency_s'] * 1e3:g} ms")
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "catch_throw.png"), dpi=110)
    plt.close(fig)


def summary_line(res: dict) -> str:
    def ms(value):
        return "n/a" if value is None else f"{value * 1e3:.0f} ms"

    def pct(value):
        return "n/a" if value is None else f"{value * 100:.0f} %"
    miss = ("n/a" if res["miss_m_p50"] is None else
            f"{res['miss_m_p50'] * 1e3:.1f} mm median, {res['miss_m_max'] * 1e3:.1f} mm max")
    speed = ("n/a" if res["relative_speed_m_s_p50"] is None else
             f"{res['relative_speed_m_s_p50']:.2f} m/s median, "
             f"{res['relative_speed_m_s_max']:.2f} max")
    cost = (f"J of a held catch {res['energy_j_p50']:.1f} median; "
            if res["energy_j_p50"] is not None else "")
    first = ("" if res.get("first_command_s_p50") is None else
             f"; first command {ms(res['first_command_s_p50'])} after the release (median of "
             f"{res['first_commanded']} catchable throws)")
    spheres = (f"; {res['collisions']} collision(s), least link clearance "
               f"{res['min_clearance_m'] * 1e3:.0f} mm" if res["obstacles"] else "")
    return (f"held {res['held']} of {res['catchable']} catchable throws "
            f"({pct(res['held_rate'])}; met {res['caught']}, {pct(res['catch_rate'])}; "
            f"{res['throws']} thrown); closest approach {miss}; relative speed {speed}; "
            f"{cost}updates at {res['update_hz']:.0f} Hz, latency p50 "
            f"{ms(res['update_latency_p50_s'])}, p99 {ms(res['update_latency_p99_s'])}"
            f"{first}{spheres}")


def main(args) -> int:
    if args.quick:
        args.throws = min(args.throws or QUICK_THROWS, 10)
    elif args.throws is None:
        args.throws = 20
    res = run(args, progress=(lambda m: print(m, flush=True)) if not args.json else LOG.info)
    if args.json:
        print(json.dumps(res))
    else:
        print(summary_line(res))
        if args.plot:
            print(f"figure: {os.path.join(args.plot, 'catch_throw.png')}")
    return 0
