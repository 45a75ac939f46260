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

"""The plan in force: what the arm is commanded, where it is, and the checks before a plan.

A plan goes in force here (:meth:`PlanInForce.put`) once its braking phase, its command
schedule and the limits pass; the torque stream it commands across plan boundaries, and
the newest ``joint_states``, give the state a new plan starts from
(:meth:`PlanInForce.start_state`).
"""

from __future__ import annotations

import bisect
import collections
import json
import math
from typing import Callable

import numpy as np

from dcnlp_planner.core.execution import (braking_phase, BrakingPhase, command_schedule,
                                          CommandSchedule, limit_violation, state_at,
                                          StatePredictor, TorqueStream)
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver import Solution
from dcnlp_planner.core.stop import braking_of, StopPlanner
from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.supervisor.data import (BallEstimate, JointMeasurement, Outcome, Plan,
                                           SupervisorSettings)


#: An update's catch at least this far ahead (s) may plan its stop cold where the stop's
#: update fails.
COLD_STOP_MIN_LEAD_S = 0.25
#: How far (rad, any joint) from its held posture the feedback hold still pulls the arm back.
HOLD_REACH_RAD = 0.3
#: A joint state this near (s) an estimate's stamp says where the end effector was then.
END_EFFECTOR_AGE_S = 0.02
#: How far back (s) the measured joint angles are kept, for :meth:`end_effector_at_locked`:
#: a tracker's latency, with margin.
RECENT_JOINTS_S = 0.3


def hold_command(settings: SupervisorSettings, anchor: tuple[np.ndarray, np.ndarray], q, qd,
                 limit_nm: float | None) -> np.ndarray:
    """Return the feedback hold's torque (N m) at ``anchor`` (posture rad, its hold N m).

    The hold plus a joint-space PD (``hold_kp``, ``hold_kd``) toward the posture, within
    the torque limit. The clearance guard holds a braked arm so too.
    """
    target, hold = anchor
    tau = hold + settings.hold_kp * (target - q) - settings.hold_kd * qd
    return tau if limit_nm is None else np.clip(tau, -limit_nm, limit_nm)


class PlanInForce:
    """The plan in force, the torque stream it is part of, and the measured joint state.

    ``limits``: the planner's configuration now (its torque and rate limits are checked
    on every plan's commands). ``lock``: the one lock of the supervisor's parts.
    """

    def __init__(self, model: ArmModel, limits: Callable[[], PlannerConfig],
                 settings: SupervisorSettings, clock_ns: Callable[[], int], lock,
                 stops: StopPlanner | None = None) -> None:
        self.model, self._limits = model, limits
        #: Plans the stop after every catch (the braking of an intercept), around the
        #: spheres; None: an unplanned computed-torque cubic (:func:`braking_phase`).
        self.stops = stops
        self.settings, self.clock_ns, self._lock = settings, clock_ns, lock
        self.plan: Plan | None = None
        self.joints: JointMeasurement | None = None
        # (stamp ns, joint angles rad) measured over the last RECENT_JOINTS_S, in order.
        self._recent: collections.deque = collections.deque()
        # Built here, not on first use: compiling it mid-flight would cost a catch.
        self._predictor = StatePredictor(model)
        # After a catch the arm carries the ball: its predictions carry it too.
        self._carrying = (StatePredictor(stops.model)
                          if stops is not None and stops.model.params.payload_kg else None)
        self._stream: TorqueStream | None = None
        # The posture the feedback hold holds, once it is not the plan's own (the plan it
        # was taken for, joint angles rad, gravity compensation there N m).
        self._anchor: tuple[Plan, np.ndarray, np.ndarray] | None = None
        self.counts = {"published": 0, "updates": 0, "full": 0, "head_starts": 0,
                       "refused": 0}

    def _count_refused(self) -> None:
        with self._lock:
            self.counts["refused"] += 1

    def on_joint_state(self, measurement: JointMeasurement) -> None:
        """Keep the newest measured joint state (older stamps are ignored), and recent angles."""
        with self._lock:
            if self.joints is None or measurement.stamp_ns >= self.joints.stamp_ns:
                self.joints = measurement
                recent = self._recent
                recent.append((measurement.stamp_ns,
                               np.asarray(measurement.state, dtype=float)[0::2]))
                horizon = measurement.stamp_ns - int(RECENT_JOINTS_S * 1e9)
                while recent and recent[0][0] < horizon:
                    recent.popleft()

    def hold_torque(self, measurement: JointMeasurement) -> np.ndarray | None:
        """Return the feedback hold's torque (N m) for ``measurement``, or None for none.

        Once the plan in force has ended (its hold command is out), under ``hold_mode``
        "feedback": its hold (gravity compensation at its final posture, with what the arm
        carries) plus a joint-space PD that pulls the arm back to that posture, within the
        torque limit. Why: the stop ends at rest only to a few hundredths of a rad/s, and an
        arm held by gravity compensation alone swings on undamped, or falls off an unstable
        posture (measured in the simulated cell: 0.5-2.6 rad/s a second after the catch).

        An arm found more than :data:`HOLD_REACH_RAD` from the held posture was moved by
        something else (an operator, a homing motion, a collision): the hold then holds it
        where it is now rather than drag it back across the cell.
        """
        cfg = self.settings
        if cfg.hold_mode != "feedback":
            return None
        with self._lock:
            plan = self.plan
        if plan is None or measurement.stamp_ns < plan.start_ns + int(
                plan.schedule.hold_time_s * 1e9):
            return None
        state = np.asarray(measurement.state, dtype=float)
        q, qd = state[0::2], state[1::2]
        anchor = self._anchor if self._anchor is not None and self._anchor[0] is plan else None
        target, hold = ((anchor[1], anchor[2]) if anchor is not None
                        else (plan.schedule.end_q, plan.schedule.hold))
        if np.max(np.abs(q - target)) > HOLD_REACH_RAD:
            gravity = plan.solution.request.gravity_m_s2
            target, hold = q.copy(), self.model.evaluate("gravity", q, gravity)[0][:, 0]
            self._anchor = (plan, target, hold)
        return hold_command(cfg, (target, hold), q, qd, self._limits().torque_limit_nm)

    def end_effector_at_locked(self, stamp_ns: int) -> list[np.ndarray]:
        """Where the end effector was at ``stamp_ns`` (m, base frame), as far as is known.

        Up to two positions: by the plan in force, if it had started by then, and by the
        joint state measured nearest then, if within :data:`END_EFFECTOR_AGE_S`. Both,
        because a stop planned again from joint_states starts after the estimates of its
        first milliseconds, and a tracker's estimates arrive tens of ms after their stamps,
        when the newest joint state is that much later. Called with the lock held.
        """
        out, plan = [], self.plan
        if plan is not None and stamp_ns >= plan.start_ns:
            t_s = (stamp_ns - plan.start_ns) * 1e-9
            out.append(self.model.end_effector(state_at(plan.solution, t_s,
                                                        plan.braking)[0::2]))
        recent = self._recent
        if recent:
            k = bisect.bisect_left(recent, (stamp_ns,))
            near = min((recent[i] for i in (k - 1, k) if 0 <= i < len(recent)),
                       key=lambda m: abs(m[0] - stamp_ns))
            if abs(near[0] - stamp_ns) * 1e-9 <= END_EFFECTOR_AGE_S:
                out.append(self.model.end_effector(near[1]))
        return out

    def start_state(self, start_ns: int, in_force: Plan | None, joints: JointMeasurement | None,
                    update: bool) -> tuple[np.ndarray, str]:
        """Arm state (paper order) at ``start_ns`` and where it came from."""
        cfg = self.settings
        fresh = (joints is not None
                 and (self.clock_ns() - joints.stamp_ns) * 1e-9 <= cfg.joint_state_max_age_s)
        if in_force is not None and (update or cfg.start_from == "last_plan"):
            def planned(t_ns: int) -> np.ndarray:
                return state_at(in_force.solution, (t_ns - in_force.start_ns) * 1e-9,
                                in_force.braking)
            measured_s = (joints.stamp_ns - in_force.start_ns) * 1e-9 if fresh else 0.0
            if fresh and measured_s >= in_force.schedule.hold_time_s:
                # The plan in force is over: the arm is where it was measured, held there
                # (by the hold command, or by a cell's homing between throws).
                return np.asarray(joints.state, dtype=float), "joint_states"
            if fresh:
                # Measured, then carried to start_ns through the arm's dynamics under the
                # torques the plan in force commands meanwhile (StatePredictor says why).
                with self._lock:
                    stream = self._stream
                caught = in_force.mode == "stop" or (
                    joints.stamp_ns >= in_force.start_ns + int(in_force.solution.tf_s * 1e9))
                predictor = (self._carrying if caught and self._carrying is not None
                             else self._predictor)
                return (predictor.predict(joints.state, stream, joints.stamp_ns, start_ns,
                                          cfg.gravity_m_s2), "joint_states")
            return planned(start_ns), "plan"
        if fresh and cfg.start_from == "last_plan":
            return np.asarray(joints.state, dtype=float), "joint_states"
        home = np.zeros(6)
        home[0::2] = cfg.home_position
        return home, "home"

    def still_meets(self, plan: Plan, est: BallEstimate) -> tuple[bool, float]:
        """Whether ``plan`` meets ``est``'s ball (the tolerance plus its sigmas); the miss (m).

        A soft catch meets it only moving with it too: its end effector's speed relative to
        the ball as ``est`` has it at the catch within ``catch_speed_m_s`` and its sigmas
        (a plan kept that meets the ball's position at 3 m/s batted it away, measured).
        """
        sol = plan.solution
        miss, sigma = self.miss(sol, plan.start_ns, est)
        meets = miss <= self.meet_tolerance_m(sigma)
        if meets and sol.terminal == "soft":
            ahead_s = (plan.start_ns + int(round(sol.tf_s * 1e9)) - est.stamp_ns) * 1e-9
            ball = est.release.velocity_at(ahead_s, self.settings.gravity_m_s2)
            tip = self.model.tip_velocities(sol.q[-1], sol.qd[-1])[0]
            meets = float(np.linalg.norm(tip - ball)) <= (
                self._limits().catch_speed_m_s
                + self.settings.gate_sigmas * (est.velocity_sigma_m_s or 0.0))
        return meets, miss

    def meet_tolerance_m(self, sigma_m: float) -> float:
        """How far (m) a plan may miss an estimate's ball whose catch-time sigma is given."""
        cfg = self.settings
        return cfg.max_intercept_error_m + cfg.gate_sigmas * sigma_m

    def miss(self, sol: Solution, start_ns: int, est: BallEstimate) -> tuple[float, float]:
        """Return how far (m) the plan misses where ``est`` puts the ball at the catch, and sigma.

        The standard deviation (m) of that prediction comes from ``est``'s covariance.
        """
        catch_ns = start_ns + int(round(sol.tf_s * 1e9))
        ahead_s = (catch_ns - est.stamp_ns) * 1e-9
        ball = est.release.position_at(ahead_s, self.settings.gravity_m_s2)
        sigma = math.hypot(est.position_sigma_m or 0.0,
                           ahead_s * (est.velocity_sigma_m_s or 0.0))
        return float(np.linalg.norm(self.model.end_effector(sol.q[-1]) - ball)), sigma

    def schedule(self, sol: Solution, target: int | None = None, update: bool = False
                 ) -> tuple[BrakingPhase | None, CommandSchedule | None, str]:
        """Return ``sol``'s stop (None when braking is off), its command schedule, and why not.

        With a stop planner the stop is planned from ``sol``'s catch (from the stop of the
        plan in force, for the same ``target``); one that is not usable leaves no schedule
        and says why. The hold after it holds the arm with what it carries. An ``update``'s
        stop within :data:`COLD_STOP_MIN_LEAD_S` of its catch is an update of the plan in
        force's only.
        """
        cfg, model = self.settings, self.model
        soft = cfg.catch_mode == "soft"
        if not (soft or cfg.braking_enabled):
            return None, command_schedule(model, sol, cfg.hold_mode, None), ""
        if self.stops is None:
            brake = braking_phase(model, sol.q[-1], sol.qd[-1], cfg.braking_duration_s,
                                  cfg.braking_segments, cfg.gravity_m_s2)
            return brake, command_schedule(model, sol, cfg.hold_mode, brake), ""
        with self._lock:
            plan = self.plan
        previous = (plan.braking.solution if plan is not None and plan.target == target
                    and plan.braking is not None else None)
        # An update close to its catch has no time for a cold stop (20-80 ms measured, the
        # flight's last corrections); further out, one that rescues the update is worth it
        # (without it 63 updates of 1200 failed in the simulated cell, and 3 of 23 catches).
        cold = not update or previous is None or sol.tf_s > COLD_STOP_MIN_LEAD_S
        try:
            stop = self.stops.plan(sol, self._limits(), previous,
                                   cfg.stop_time_s if soft else cfg.braking_duration_s,
                                   cold=cold)
        except DcnlpError as err:  # a stop that cannot start (its catch beside a sphere)
            return None, None, f"no clear way to stop after the catch ({err})"
        if not stop.usable:
            return None, None, (f"no clear way to stop after the catch ({stop.status}: "
                                f"{stop.message})")
        brake = braking_of(stop, self.stops.model)
        return brake, command_schedule(self.stops.model, sol, cfg.hold_mode, brake), ""

    def put(self, est, target, sol, start_ns, source, mode, values,
            deadline_ns: int | None = None) -> Outcome:
        """Braking, the command schedule and the limits; then the plan is in force.

        With ``deadline_ns``, a plan whose checks end after it is not put in force (a
        "replan" outcome): a head start must begin on time or not at all.
        """
        brake, schedule, why = self.schedule(sol, target, update=mode == "update")
        if schedule is None:
            self._count_refused()
            values["status"] = "no_stop"
            return Outcome("refuse", "ERROR", "no_stop",
                           f"release {est.sequence}: {why}; nothing sent", values)
        stop_values(sol, brake, values)
        if not (np.all(np.isfinite(schedule.torques)) and np.all(np.isfinite(schedule.hold))):
            self._count_refused()
            values["status"] = "failed"
            return Outcome("refuse", "ERROR", "failed", f"release {est.sequence}: non-finite "
                           "torques, nothing sent", values)
        limits = self._limits()
        broken = limit_violation(schedule, sol, limits.torque_limit_nm,
                                 limits.velocity_limit_rad_s, brake)
        if broken is not None:
            self._count_refused()
            values["status"] = "limit"
            return Outcome("refuse", "ERROR", "limit", f"release {est.sequence}: {broken}; "
                           "nothing sent (lengthen braking.duration_s or raise the limit)",
                           values)
        if deadline_ns is not None and self.clock_ns() > deadline_ns:
            return Outcome("replan", "DEBUG", "late", (
                f"estimate {est.sequence}: its {mode} was ready "
                f"{(self.clock_ns() - deadline_ns) * 1e-6:.1f} ms after its start"), values)
        plan = Plan(target, est, start_ns, sol, brake, schedule, mode, source)
        with self._lock:
            # What the arm is commanded across plan boundaries, for the state predictor.
            # A new ball's stream starts afresh: the last one's ended holding, and until
            # the new plan starts the arm waits where it is measured. A second back is
            # all a prediction reaches.
            same_ball = self.plan is not None and self.plan.target == target
            self._stream = (self._stream.replaced_from(schedule, start_ns,
                                                       self.clock_ns() - 1_000_000_000)
                            if same_ball and self._stream is not None
                            else TorqueStream.of(schedule, start_ns))
            self.plan = plan
            self.counts["published"] += 1
            self.counts[{"full": "full", "update": "updates"}.get(mode, "head_starts")] += 1
        note = ""
        if values["attempts"] > 1:
            note = " (degraded: re-planned after a missed start time)"
        if sol.fallback_used:
            note += " (warm start failed; solved cold)"
        if "fallback_reason" in values:
            note += f" (full solve: {values['fallback_reason']})"
        if "provisional" in values:
            note += f" (provisional: {values['provisional']})"
        if mode == "head_start":
            return Outcome("publish", "OK", sol.status, (
                f"release {est.sequence} head start: {sol.message}; this ball's own plan "
                "follows, spliced into it"), values, plan)
        level = "WARN" if note else "OK"
        what = "planned" if mode == "full" else "updated"
        return Outcome("publish", level, sol.status, (
            f"release {est.sequence} {what}{note}: catch at t_f = {sol.tf_s:.3f} s, "
            f"J = {sol.cost:.2f}, solved in {sol.solve_time_s * 1e3:.0f} ms, open-loop miss "
            f"{sol.intercept_error_m * 1e3:.3f} mm"), values, plan)

    def put_stop(self, plan: Plan, sol: Solution, start_ns: int, source: str,
                 values: dict) -> Outcome:
        """Put ``sol``, the stop of ``plan``'s catch planned again, in force from ``start_ns``.

        Its commands are checked against the limits as any plan's; it replaces the stream
        from its start, and it ends in the hold of what the arm carries.
        """
        schedule = command_schedule(self.stops.model, sol, self.settings.hold_mode, None)
        limits = self._limits()
        broken = limit_violation(schedule, sol, limits.torque_limit_nm,
                                 limits.velocity_limit_rad_s)
        if broken is not None or self.clock_ns() > start_ns:
            return Outcome("replan", "DEBUG", "late" if broken is None else "limit", (
                f"the stop's update is not sent: {broken or 'ready after its start'}"), values)
        new = Plan(plan.target, plan.estimate, start_ns, sol, None, schedule, "stop", source)
        with self._lock:
            if self.plan is not plan:
                return Outcome("replan", "DEBUG", "stale", "another plan went in force",
                               values)
            self._stream = self._stream.replaced_from(schedule, start_ns,
                                                      self.clock_ns() - 1_000_000_000)
            self.plan = new
            self.counts["published"] += 1
        return Outcome("publish", "OK", sol.status, (
            f"release {plan.estimate.sequence} stop: planned again from {source}, to rest in "
            f"{sol.tf_s:.3f} s (J = {sol.cost:.2f}, {sol.solve_time_s * 1e3:.1f} ms)"),
            values, new)


def plan_values(est: BallEstimate, sol: Solution, start_ns: int, source: str, mode: str,
                attempts: int, values: dict) -> None:
    """Fill a plan's diagnostic values (what the replay needs to repeat it, too)."""
    values.update({
        "status": sol.status, "mode": mode, "start_source": source,
        "solve_time_s": sol.solve_time_s, "iterations": sol.iterations, "cost": sol.cost,
        "nlp_solver": sol.nlp_solver,
        "tf_s": sol.tf_s, "intercept_error_m": sol.intercept_error_m,
        "min_clearance_m": sol.min_clearance_m, "warm_started": sol.warm_started,
        "start": sol.start, "attempts": attempts,
        "start_ns": start_ns, "release_ns": est.stamp_ns,
        "start_delay_s": (start_ns - est.stamp_ns) * 1e-9,
        # Full precision (JSON floats round-trip): the replay repeats this very solve.
        "start_state": json.dumps([float(v) for v in sol.request.start_state]),
        # The ball as planned from (fused), at the estimate's stamp: position, velocity.
        "ball": json.dumps([*map(float, est.release.position_m),
                            *map(float, est.release.velocity_m_s)])})


def stop_values(sol: Solution, brake: BrakingPhase | None, values: dict) -> None:
    """Add the catch's mode, speed and stop to a plan's diagnostic values.

    ``min_clearance_m`` covers the whole published motion: the approach, the stop and the
    hold at its end (``min_clearance_phase`` says which is closest).
    """
    stop = brake.solution if brake is not None else None
    values["catch_mode"] = "soft" if sol.terminal == "soft" else "intercept"
    if math.isfinite(sol.catch_relative_speed_m_s):
        values["catch_relative_speed_m_s"] = sol.catch_relative_speed_m_s
    phases = [("approach", sol.min_clearance_m)]
    if stop is not None:
        values.update(stop_end_s=sol.tf_s + stop.tf_s, cost_stop=stop.cost)
        phases.append(("stop", stop.min_clearance_m))
    least, phase = min(((v, p) for p, v in phases), key=lambda vp: vp[0])
    values["min_clearance_m"] = least
    if math.isfinite(least):
        values["min_clearance_phase"] = phase
