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

"""Figures of plans and sweeps (matplotlib, written as PNG; no display needed).

Each figure's title names the scheme, n and model, so a picture is never separated from
what made it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from dcnlp_planner.core.model import ArmModel  # noqa: E402

JOINTS = ("theta1", "theta2", "theta3")


def _tag(sol) -> str:
    return f"{sol.scheme}, n = {sol.segments}, {sol.collision} collision model"


def _sphere(ax, center, radius, color="tab:red", alpha=0.18) -> None:
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    ax.plot_surface(center[0] + radius * np.cos(u) * np.sin(v),
                    center[1] + radius * np.sin(u) * np.sin(v),
                    center[2] + radius * np.cos(v), color=color, alpha=alpha, linewidth=0)


def _arm_polyline(model: ArmModel, q) -> np.ndarray:
    return np.vstack([np.zeros(3), model.points(q)])


def _set_equal_3d(ax) -> None:
    ax.set_box_aspect((1, 1, 1))
    lims = np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])
    mid, half = lims.mean(axis=1), (lims[:, 1] - lims[:, 0]).max() / 2
    ax.set_xlim3d(mid[0] - half, mid[0] + half)
    ax.set_ylim3d(mid[1] - half, mid[1] + half)
    ax.set_zlim3d(mid[2] - half, mid[2] + half)


def plot_solution(sol, model: ArmModel, out_dir, stop=None, name: str = "plan") -> list[Path]:
    """Freeze-frames (as the paper's Fig. 2) and joint angles/torques against time.

    With a soft catch's ``stop`` (its plan, :mod:`dcnlp_planner.core.stop`) the stop is drawn
    after the catch, and one more figure shows the end effector's and the ball's speeds.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig = plt.figure(figsize=(7, 7))
    ax = fig.add_subplot(projection="3d")
    frames = np.linspace(0, sol.segments, 11).round().astype(int)
    for i, k in enumerate(frames):
        arm = _arm_polyline(model, sol.q[k])
        ax.plot(*arm.T, "-o", color=plt.cm.viridis(i / 10), ms=3, lw=2,
                label="arm (t = 0 ... t_f)" if i == 0 else None)
    trace = model.end_effectors(sol.q)
    ax.plot(*trace.T, "k--", lw=1, label="end-effector trace")
    if stop is not None:
        for i, k in enumerate(np.linspace(0, stop.segments, 4).round().astype(int)[1:]):
            arm = _arm_polyline(model, stop.q[k])
            ax.plot(*arm.T, "-o", color=plt.cm.autumn(i / 3), ms=3, lw=1.5,
                    label="stop, carrying the ball" if i == 0 else None)
        ax.plot(*model.end_effectors(stop.q).T, "r--", lw=1)
    ball = sol.request.release.position_at(sol.t_s, sol.request.gravity_m_s2)
    ax.plot(*ball.T, ":", color="tab:orange", lw=2, label="ball")
    ax.scatter(*sol.intercept_point_m, color="tab:orange", s=40, label="intercept")
    for s in sol.request.obstacles:
        _sphere(ax, s.center_m, s.radius_m)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    _set_equal_3d(ax)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"Freeze-frames, t_f = {sol.tf_s:.4f} s, J = {sol.cost:.2f}\n({_tag(sol)})",
                 fontsize=10)
    paths.append(out / f"{name}_frames.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    t_all, q_all, tau_all = sol.t_s, sol.q, sol.tau
    if stop is not None:
        t_all = np.concatenate([sol.t_s, sol.tf_s + stop.t_s[1:]])
        q_all = np.vstack([sol.q, stop.q[1:]])
        tau_all = np.vstack([sol.tau, stop.tau])
        for a in axes:
            a.axvline(sol.tf_s, color="k", ls=":", lw=1)
    for j in range(3):
        axes[0].plot(t_all, np.degrees(q_all[:, j]), label=JOINTS[j])
        axes[1].step(t_all[:-1], tau_all[:, j], where="post", label=f"tau{j + 1}")
    axes[0].set_ylabel("joint angle (deg)")
    axes[1].set_ylabel("torque (N m)")
    axes[1].set_xlabel("time (s)")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    axes[0].set_title(f"Joint angles and held torques ({_tag(sol)})", fontsize=10)
    paths.append(out / f"{name}_joints.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    t_mid = 0.5 * (sol.t_s[:-1] + sol.t_s[1:])
    labels = ("theta1", "omega1", "theta2", "omega2", "theta3", "omega3")
    for j in range(6):
        ax.plot(t_mid, sol.costates[:, j], label=f"lambda_{labels[j]}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("costate estimate (J per unit of state)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    ax.set_title(f"Costates: multipliers of the dynamics defects ({_tag(sol)})", fontsize=10)
    paths.append(out / f"{name}_costates.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    if stop is not None:
        paths.append(_plot_speeds(sol, stop, model, out / f"{name}_catch.png"))
    return paths


def _plot_speeds(sol, stop, model: ArmModel, path: Path) -> Path:
    """Draw the end effector's speed and the ball's up to the catch, then in the stop."""
    g = sol.request.gravity_m_s2
    tip = np.linalg.norm(model.tip_velocities(sol.q, sol.qd), axis=1)
    ball_v = sol.request.release.velocity_at(sol.t_s, g)
    rel = np.linalg.norm(model.tip_velocities(sol.q, sol.qd) - ball_v, axis=1)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(sol.t_s, tip, color="tab:blue", label="end effector")
    ax.plot(sol.t_s, np.linalg.norm(ball_v, axis=1), ":", color="tab:orange", lw=2,
            label="ball (falling)")
    ax.plot(sol.t_s, rel, color="tab:green", label="end effector relative to the ball")
    held = np.linalg.norm(model.tip_velocities(stop.q, stop.qd), axis=1)
    ax.plot(sol.tf_s + stop.t_s, held, color="tab:red", label="end effector with the ball")
    ax.axvline(sol.tf_s, color="k", ls=":", lw=1)
    ax.set_xlabel("time (s); dotted line: the catch")
    ax.set_ylabel("speed (m/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Soft catch: {sol.executed_relative_speed_m_s * 1e3:.2f} mm/s relative at "
                 f"t_f = {sol.tf_s:.3f} s, then to rest in {stop.tf_s:.2f} s\nJ = "
                 f"{sol.cost:.2f} + {stop.cost:.2f} ({_tag(sol)})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(cases: Sequence, out_dir, config) -> list[Path]:
    """Figs. 3-4 (J and t_f against Rs, with the paper's), 5-10 and 11 of the paper."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"{config.scheme}, n = {config.segments}, {config.collision} collision model"
    radii = np.array([c.radius_m for c in cases])
    ok = [c for c in cases if c.solution.converged]
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].plot(radii, [c.solution.cost for c in cases], "o-", label="ours")
    axes[0].plot(radii, [c.paper_cost for c in cases], "s--", label="paper (Table 2)")
    axes[0].set_ylabel("cost J (N^2 m^2 s)")
    axes[0].set_yscale("log")
    axes[1].plot(radii, [c.solution.tf_s for c in cases], "o-", label="ours")
    axes[1].plot(radii, [c.paper_tf_s for c in cases], "s--", label="paper (Table 2)")
    axes[1].set_ylabel("final time t_f (s)")
    for a, title in zip(axes, ("Fig. 3: cost against Rs", "Fig. 4: t_f against Rs")):
        a.set_xlabel("obstacle radius Rs (m)")
        a.set_title(f"{title}\n({tag})", fontsize=9)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "sweep_cost_tf.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for c in ok:
        s = c.solution
        color = plt.cm.plasma(c.radius_m / max(1.0, radii.max()))
        for j in range(3):
            axes[0, j].plot(s.t_s, np.degrees(s.q[:, j]), color=color,
                            label=f"Rs={c.radius_m:.1f}")
            axes[1, j].step(s.t_s[:-1], s.tau[:, j], where="post", color=color)
    for j in range(3):
        axes[0, j].set_title(f"Fig. {5 + j}: {JOINTS[j]} (deg)", fontsize=9)
        axes[1, j].set_title(f"Fig. {8 + j}: tau{j + 1} (N m)", fontsize=9)
        axes[1, j].set_xlabel("time (s)")
        for a in axes[:, j]:
            a.grid(alpha=0.3)
    axes[0, 0].set_ylabel("joint angle (deg)")
    axes[1, 0].set_ylabel("torque (N m)")
    axes[0, 2].legend(fontsize=7, ncol=2)
    fig.suptitle(f"Joint angles and torques for each Rs ({tag})", fontsize=10)
    fig.tight_layout()
    paths.append(out / "sweep_joints_torques.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    model = ArmModel()
    fig = plt.figure(figsize=(7, 7))
    ax = fig.add_subplot(projection="3d")
    for c in ok:
        if c.radius_m not in (0.0, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
            continue
        s = c.solution
        color = plt.cm.plasma(c.radius_m / max(1.0, radii.max()))
        trace = model.end_effectors(s.q)
        ax.plot(*trace.T, color=color, label=f"Rs = {c.radius_m:.1f} m")
        ax.plot(*_arm_polyline(model, s.q[-1]).T, "-o", color=color, ms=2, lw=1)
        for o in s.request.obstacles:
            _sphere(ax, o.center_m, o.radius_m, color=color, alpha=0.05)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    _set_equal_3d(ax)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"Fig. 11: end-effector paths and final arms\n({tag})", fontsize=10)
    paths.append(out / "sweep_paths.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


#: Marker and colour of each reason a map point is not catchable.
_NOT_CATCHABLE_STYLE = {"out_of_reach": ("x", "0.55"), "too_late": ("+", "tab:purple"),
                        "infeasible": ("s", "tab:red"), "inaccurate": ("D", "tab:orange")}


def plot_map(data, out_dir) -> list[Path]:
    """One figure per release velocity: x-y slices at each release height, J where catchable.

    Each panel also draws the arm's reach envelope at that height (the annulus between the
    base-axis hole of radius L1 and the outer sphere, both about the base axis).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = data.description["grid"]
    planner = data.description["planner"]
    lengths = data.description["arm"]["link_lengths_m"]
    xs, ys, zs = (np.asarray(grid[k]) for k in ("x_m", "y_m", "z_m"))
    velocities = grid["velocities_m_s"]
    shape = (len(velocities), zs.size, ys.size, xs.size)
    rows = data.rows
    cost = rows["cost"].reshape(shape)
    status = rows["status"].reshape(shape)
    finite = rows["cost"][data.catchable]
    vmin = max(float(finite.min()), 1e-2) if finite.size else 1.0
    vmax = max(float(finite.max()), vmin * 10) if finite.size else 10.0
    norm = matplotlib.colors.LogNorm(vmin=vmin, vmax=vmax)
    step = (xs[1] - xs[0]) if xs.size > 1 else 0.2
    steps = (ys[1] - ys[0]) if ys.size > 1 else 0.2
    extent = (xs[0] - step / 2, xs[-1] + step / 2, ys[0] - steps / 2, ys[-1] + steps / 2)
    angle = np.linspace(0, 2 * np.pi, 200)
    paths = []
    for v_index, velocity in enumerate(velocities):
        fig, axes = plt.subplots(1, zs.size, figsize=(3.3 * zs.size + 1.5, 4.2), squeeze=False,
                                 layout="constrained")
        image = None
        for z_index, z in enumerate(zs):
            ax = axes[0, z_index]
            image = ax.imshow(np.ma.masked_invalid(cost[v_index, z_index]), origin="lower",
                              extent=extent, cmap="viridis", norm=norm, aspect="equal")
            for reason, (marker, color) in _NOT_CATCHABLE_STYLE.items():
                yi, xi = np.nonzero(status[v_index, z_index] == reason)
                if yi.size:
                    ax.scatter(xs[xi], ys[yi], marker=marker, c=color, s=14, lw=0.8,
                               label=reason.replace("_", " "))
            l1, reach = lengths[0], lengths[1] + lengths[2]
            outer = np.sqrt(max(l1 ** 2 + reach ** 2 - z ** 2, 0.0)) if abs(z) <= reach else 0
            for radius, style in ((l1, ":"), (outer, "--")):
                if radius > 0:
                    ax.plot(radius * np.cos(angle), radius * np.sin(angle), "k" + style, lw=0.8)
            ax.plot(0, 0, "k^", ms=5)
            ax.set_xlim(min(extent[0], -0.3), max(extent[1], outer + 0.05))
            ax.set_ylim(extent[2], extent[3])
            ax.set_title(f"released at z = {z:+.1f} m", fontsize=9)
            ax.set_xlabel("x (m)")
            if z_index == 0:
                ax.set_ylabel("y (m)")
        handles, labels = axes[0, 0].get_legend_handles_labels()
        for ax in axes[0, 1:]:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        if handles:
            fig.legend(handles, labels, loc="outside lower center", ncol=len(handles),
                       fontsize=8)
        fig.colorbar(image, ax=axes[0, :].tolist(), label="J (N^2 m^2 s), catchable",
                     shrink=0.85)
        v = ", ".join(f"{c:+.1f}" for c in velocity)
        fig.suptitle(f"Catchability map, release velocity ({v}) m/s; n = {planner['segments']}, "
                     f"{planner['scheme']}; dashed: reach at that height, dotted: base-axis "
                     "hole", fontsize=9)
        name = "map_v" + "_".join(f"{c:+.1f}".replace("+", "p").replace("-", "m")
                                  for c in velocity) + ".png"
        paths.append(out / name)
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)
    return paths
