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


"""The planner's catch loop closed around the MuJoCo cell in one process, without DDS.

The pure parts of the node, wired as the node wires them: the cell's estimates and joint
states go to a :class:`CatchSupervisor`, its plans' torque schedules go back to the cell as
a TorqueStreamer sends them (each command at its time, a new plan replacing the stream from
its own start), arriving ``transport_s`` later. Time is the cell's: it stands still while
nothing happens and runs at wall-clock speed during a solve (``time_scale`` times it: 0.5
is a machine twice as fast, 3 one three times slower), so the supervisor pays for its
solves as in the node, but no other process competes for the machine. What the
node adds on top (DDS, its threads, a second process beside it) is what ``dcnlp
catch-bench`` measures; the difference between the two is the cost of the cell's plumbing.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from dcnlp_planner.core.execution import TorqueStream
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.stop import StopPlanner
from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.sim.cell import CellRun, CellSettings
from dcnlp_planner.sim.throws import Throw
from dcnlp_planner.supervisor.catch import (BallEstimate, CatchSupervisor, JointMeasurement,
                                            SupervisorSettings)

#: One idle tick of the loop's clock (s).
IDLE_STEP_S = 0.001


def run_loop(throws: list[Throw], planner: InterceptPlanner,
             settings: CellSettings | None = None,
             supervisor_settings: SupervisorSettings | None = None, seed: int = 0,
             transport_s: float = 0.001, on_outcome: Callable | None = None,
             keep_paths: bool = False, time_scale: float = 1.0,
             stops: StopPlanner | None = None) -> tuple[CellRun, list]:
    """Throw ``throws`` at the supervisor; return the finished cell and the published plans.

    ``stops``: the stop planner of the supervisor (:mod:`dcnlp_planner.core.stop`); the
    supervisor's ``catch_mode`` says what it plans.
    """
    if not time_scale > 0 or not np.isfinite(time_scale):
        raise ConfigurationError(f"time_scale must be a positive number, got {time_scale!r}")
    cell = CellRun(throws, settings, seed, start_s=0.5, keep_paths=keep_paths)
    sup_settings = supervisor_settings or SupervisorSettings(latency_margin_s=0.02)
    clock = {"base_ns": 0, "wall": time.perf_counter(), "running": False}

    def now_ns() -> int:
        if clock["running"]:
            return clock["base_ns"] + int((time.perf_counter() - clock["wall"])
                                          * time_scale * 1e9)
        return clock["base_ns"]

    # The budgets' solve times scaled as the clock is, or they would not match it.
    sup = CatchSupervisor(planner, now_ns, sup_settings,
                          timer=lambda: time.perf_counter() * time_scale, stops=stops)
    sup.warm_up()
    pending: list[tuple[int, np.ndarray]] = []  # (ns, torque), as the streamer sends them
    plans, sequence = [], 0
    while not cell.done:
        now_s = now_ns() * 1e-9
        while pending and pending[0][0] * 1e-9 <= now_s:
            t_ns, tau = pending.pop(0)
            cell.command(tau, t_ns * 1e-9 + transport_s)
        out = cell.advance(now_s)
        for est in out["estimates"]:
            sup.on_estimate(BallEstimate(sequence, int(round(est.stamp_s * 1e9)),
                                         _release(est), est.target_id, est.sigma_m,
                                         est.sigma_m_s))
            sequence += 1
        if out["joint_states"]:
            stamp, q, qd, _ = out["joint_states"][-1]
            state = np.empty(6)
            state[0::2], state[1::2] = q, qd
            measured = JointMeasurement(int(round(stamp * 1e9)), tuple(state))
            tripped = sup.on_joint_state(measured)
            if tripped is not None:
                pending = []  # the guard stops the stream at once
                if on_outcome is not None:
                    on_outcome(tripped)
            hold = sup.hold_torque(measured)
            if hold is not None and not pending:  # the feedback hold, after the stream
                cell.command(hold, stamp + transport_s)
        if not sup.has_work():
            clock["base_ns"] += int(IDLE_STEP_S * 1e9)
            continue
        clock.update(wall=time.perf_counter(), running=True)
        outcome = sup.step()
        clock.update(base_ns=now_ns(), running=False)
        if on_outcome is not None and outcome is not None:
            on_outcome(outcome)
        if outcome is not None and outcome.kind == "publish":
            plan = outcome.plan
            plans.append(plan)
            stream = TorqueStream.of(plan.schedule, plan.start_ns)
            pending = [(t, tau) for t, tau in pending if t < plan.start_ns]
            pending += list(zip(stream.times_ns.tolist(), stream.torques))
    return cell, plans


def _release(est):
    from dcnlp_planner.core.problem import TargetRelease
    return TargetRelease(est.position_m, est.velocity_m_s)
