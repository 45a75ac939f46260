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

"""What a plan becomes on the robot: a torque schedule, an optional braking phase, a hold.

Pure numpy/CasADi, no ROS: the node streams what :class:`CommandSchedule` says.

An intercept ends moving. A stock ``joint_trajectory_controller`` refuses a trajectory that
ends with non-zero velocity, and ``JointGroupEffortController`` keeps applying its last
command forever. So after the intercept the schedule can append a *braking phase*: a cubic
joint-space motion from the intercept state to rest over ``duration_s``, with computed
torques (inverse dynamics, held per segment), and it always ends with a *hold* command:
gravity compensation at the final configuration, or zero.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.core.compiled import BufferedFunction
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.verification import held_torque_step

#: The last command: gravity compensation at the final posture (held as it is, open loop),
#: that and a joint-space PD around the final posture on every joint_states after the plan
#: ("feedback": the supervisor's hold_torque), or zero.
HOLD_MODES = ("feedback", "gravity", "zero")


@dataclass(frozen=True)
class BrakingPhase:
    """Joint-space stop after the catch: nodes at ``t_s`` (s, from the catch)."""

    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    #: The stop NLP's plan it comes from (:mod:`dcnlp_planner.core.stop`), or None for a
    #: computed-torque cubic (:func:`braking_phase`).
    solution: object | None = None


def braking_phase(model: ArmModel, q_f, qd_f, duration_s: float, segments: int,
                  gravity_m_s2: float) -> BrakingPhase:
    """Cubic from ``(q_f, qd_f)`` to rest at ``q_f + qd_f T / 2`` over ``T = duration_s``."""
    if not (math.isfinite(duration_s) and duration_s > 0) or segments < 1:
        raise ConfigurationError(
            f"braking needs a positive duration and segments, got {duration_s!r}, {segments!r}")
    q_f, qd_f = np.asarray(q_f, float), np.asarray(qd_f, float)
    t = np.linspace(0.0, duration_s, segments + 1)
    s = (t / duration_s)[:, None]
    q_end = q_f + qd_f * duration_s / 2.0
    # Hermite cubic, end slope zero:
    # q(s) = q_f + T qd_f (s - 2 s^2 + s^3) + dq (3 s^2 - 2 s^3).
    dq = q_end - q_f
    tt = duration_s
    q = q_f + tt * qd_f * (s - 2 * s ** 2 + s ** 3) + dq * (3 * s ** 2 - 2 * s ** 3)
    qd = qd_f * (1 - 4 * s + 3 * s ** 2) + dq * (6 * s - 6 * s ** 2) / tt
    qdd = (qd_f * (-4 + 6 * s) + dq * (6 - 12 * s) / tt) / tt
    mid = 0.5 * (t[:-1] + t[1:])
    sm = (mid / duration_s)[:, None]
    qm = q_f + tt * qd_f * (sm - 2 * sm ** 2 + sm ** 3) + dq * (3 * sm ** 2 - 2 * sm ** 3)
    qdm = qd_f * (1 - 4 * sm + 3 * sm ** 2) + dq * (6 * sm - 6 * sm ** 2) / tt
    qddm = (qd_f * (-4 + 6 * sm) + dq * (6 - 12 * sm) / tt) / tt
    # All midpoints in one call (CasADi evaluates stacked columns block by block).
    (tau,) = model.evaluate("inverse_dynamics", qm.T, qdm.T, qddm.T, gravity_m_s2)
    tau = tau.T
    return BrakingPhase(t, q, qd, qdd, tau)


@dataclass(frozen=True)
class CommandSchedule:
    """Effort commands: ``torques[k]`` from ``start_times_s[k]`` (s after the planned start).

    ``hold`` is sent at ``hold_time_s`` and stays in force; ``end_q`` is where the arm is then.
    """

    start_times_s: np.ndarray
    torques: np.ndarray
    hold_time_s: float
    hold: np.ndarray
    end_q: np.ndarray
    end_qd: np.ndarray


def command_schedule(model: ArmModel, sol, hold_mode: str = "gravity",
                     braking: BrakingPhase | None = None) -> CommandSchedule:
    """Turn a solved plan (and optional braking phase) into a timed torque schedule."""
    if hold_mode not in HOLD_MODES:
        raise ConfigurationError(f"hold mode must be one of {HOLD_MODES}, got {hold_mode!r}")
    times = [sol.t_s[:-1]]
    torques = [sol.tau]
    end_q, end_qd, end_t = sol.q[-1], sol.qd[-1], sol.tf_s
    if braking is not None:
        times.append(sol.tf_s + braking.t_s[:-1])
        torques.append(braking.tau)
        end_q, end_qd, end_t = braking.q[-1], braking.qd[-1], sol.tf_s + braking.t_s[-1]
    if hold_mode in ("gravity", "feedback"):
        hold = model.evaluate("gravity", np.asarray(end_q, dtype=float),
                              sol.request.gravity_m_s2)[0][:, 0]
    else:
        hold = np.zeros(3)
    return CommandSchedule(np.concatenate(times), np.vstack(torques), float(end_t), hold,
                           np.asarray(end_q), np.asarray(end_qd))


def state_at(sol, t_s: float, braking: BrakingPhase | None = None) -> np.ndarray:
    """Paper-ordered state ``t_s`` after the plan's start, by cubic Hermite between nodes.

    Past the end of the plan (and its braking phase) the arm is taken to stay where it ended,
    at rest if it braked.
    """
    return states_at(sol, [t_s], braking)[0]


def states_at(sol, times_s, braking: BrakingPhase | None = None) -> np.ndarray:
    """:func:`state_at` at many times at once: (len(times_s), 6), paper order.

    Before the start the arm is at the plan's first node; from the end on, at its last,
    at rest if it braked.
    """
    times_s = np.atleast_1d(np.asarray(times_s, dtype=float))
    out = np.empty((times_s.size, 6))
    t_all = [sol.t_s]
    q_all, qd_all = [sol.q], [sol.qd]
    if braking is not None:
        t_all.append(sol.tf_s + braking.t_s[1:])
        q_all.append(braking.q[1:])
        qd_all.append(braking.qd[1:])
    times, q, qd = np.concatenate(t_all), np.vstack(q_all), np.vstack(qd_all)
    t = np.clip(times_s, 0.0, times[-1])
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    h = (times[k + 1] - times[k])[:, None]
    s = ((t - times[k])[:, None]) / h
    h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
    h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
    out[:, 0::2] = h00 * q[k] + h10 * h * qd[k] + h01 * q[k + 1] + h11 * h * qd[k + 1]
    d00, d10 = (6 * s ** 2 - 6 * s) / h, 3 * s ** 2 - 4 * s + 1
    d01, d11 = (-6 * s ** 2 + 6 * s) / h, 3 * s ** 2 - 2 * s
    out[:, 1::2] = d00 * q[k] + d10 * qd[k] + d01 * q[k + 1] + d11 * qd[k + 1]
    past = times_s >= times[-1]
    if np.any(past):
        out[past, 0::2] = q[-1]
        out[past, 1::2] = 0.0 if braking is not None else qd[-1]
    return out


def limit_violation(schedule: CommandSchedule, sol, torque_limit_nm: float | None,
                    velocity_limit_rad_s: float | None, braking: BrakingPhase | None = None,
                    tolerance: float = 1e-6) -> str | None:
    """Say which command or rate would break a set limit, or None when all are within.

    The NLP bounds the catch's torques and node rates; the braking phase and the hold come
    after it and are checked here, so a stream never carries more than the limits allow.
    """
    if torque_limit_nm is not None:
        worst = float(np.max(np.abs(np.vstack([schedule.torques, schedule.hold[None, :]]))))
        if worst > torque_limit_nm * (1 + tolerance) + tolerance:
            where = ("hold" if np.max(np.abs(schedule.hold)) >= worst
                     else "braking" if braking is not None
                     and np.max(np.abs(braking.tau)) >= worst else "catch")
            return (f"the {where} command needs {worst:.3f} N m, more than torque_limit_nm = "
                    f"{torque_limit_nm:g}")
    if velocity_limit_rad_s is not None:
        rates = [np.abs(sol.qd)] + ([np.abs(braking.qd)] if braking is not None else [])
        worst = float(max(np.max(r) for r in rates))
        if worst > velocity_limit_rad_s * (1 + tolerance) + tolerance:
            return (f"the plan moves a joint at {worst:.3f} rad/s, more than "
                    f"velocity_limit_rad_s = {velocity_limit_rad_s:g}")
    return None


#: Steps of one call of the state predictor (a prediction of more takes several calls).
PREDICT_CHUNK = 128


class StatePredictor:
    """Carries a measured arm state forward under a schedule's held torques.

    A joint-state measurement is tens of milliseconds older than the splice time of the
    update that starts from it. Adding the plan's own motion over that interval (what the
    supervisor did first) keeps the measured deviation constant, but this arm is unstable
    under held torques: measured in the simulated cell, plans then started 3-77 cm from
    where the arm really was. Integrating the dynamics under the torques actually commanded
    (RK4, steps of at most ``max_step_s`` and never across a torque change) predicts it.
    """

    def __init__(self, model: ArmModel, max_step_s: float = 0.002) -> None:
        # All steps of a prediction in one call (dt = 0 pads a chunk): a call per step
        # cost 50 us of Python each, 4-5 ms a prediction.
        self._chunk = BufferedFunction(held_torque_step(model).mapaccum(
            "dcnlp_predict", PREDICT_CHUNK, [0], [0]))
        self.max_step_s = max_step_s

    def predict(self, state, stream: TorqueStream, from_ns: int, to_ns: int,
                gravity_m_s2: float) -> np.ndarray:
        """Paper-ordered state at ``to_ns`` from ``state`` at ``from_ns`` under ``stream``."""
        times = (stream.times_ns - from_ns) * 1e-9
        end = (to_ns - from_ns) * 1e-9
        # Before the stream's first command the arm waits where it was measured (held at
        # rest by the command before it, or by a cell's homing).
        t = min(max(0.0, float(times[0])), max(end, 0.0))
        taus, dts = [], []
        while end - t > 1e-12:
            k = max(int(np.searchsorted(times, t + 1e-12, side="right")) - 1, 0)
            change = times[k + 1] if k + 1 < len(times) else math.inf
            dt = min(self.max_step_s, change - t, end - t)
            taus.append(stream.torques[k])
            dts.append(dt)
            t = change if change - t <= dt + 1e-12 else t + dt
        x = np.asarray(state, dtype=float)
        for begin in range(0, len(dts), PREDICT_CHUNK):
            # Held-torque parameters (torque, h = 1 s, gravity) of each step.
            p = np.zeros((5, PREDICT_CHUNK))
            p[3], p[4] = 1.0, gravity_m_s2
            dt = np.zeros((1, PREDICT_CHUNK))
            part = slice(begin, begin + PREDICT_CHUNK)
            n = len(dts[part])
            p[:3, :n] = np.asarray(taus[part]).T
            dt[0, :n] = dts[part]
            (states,) = self._chunk(x, p, dt)
            x = states.reshape(6, PREDICT_CHUNK, order="F")[:, n - 1]
        return x


@dataclass(frozen=True)
class TorqueStream:
    """The torques commanded over time: ``torques[k]`` from ``times_ns[k]`` on (ROS time).

    A new plan replaces the stream from its own start (as the node's streamer does), so
    this is what the arm gets across plan boundaries: a plan that has not started yet
    leaves the one before it in force until then.
    """

    times_ns: np.ndarray
    torques: np.ndarray

    @staticmethod
    def of(schedule: CommandSchedule, start_ns: int) -> TorqueStream:
        times = np.append(schedule.start_times_s, schedule.hold_time_s)
        return TorqueStream(start_ns + np.round(times * 1e9).astype(np.int64),
                            np.vstack([schedule.torques, schedule.hold[None, :]]))

    def replaced_from(self, schedule: CommandSchedule, start_ns: int,
                      keep_after_ns: int | None = None) -> TorqueStream:
        """Return this stream up to ``start_ns``, then ``schedule``'s.

        Entries before ``keep_after_ns``, except the one in force then, are dropped.
        """
        new = TorqueStream.of(schedule, start_ns)
        keep = self.times_ns < start_ns
        if keep_after_ns is not None:
            first = max(int(np.searchsorted(self.times_ns, keep_after_ns, side="right")) - 1, 0)
            keep[:first] = False
        return TorqueStream(np.concatenate([self.times_ns[keep], new.times_ns]),
                            np.vstack([self.torques[keep], new.torques]))
