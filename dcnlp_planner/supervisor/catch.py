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

"""The catch supervisor: from a stream of ball estimates to a plan in force, refined.

Pure Python over the core; the clock is passed in (``clock_ns() -> int``, ns on the same
time base as the estimates' stamps), so every decision can be driven deterministically.

:class:`CatchSupervisor` is the coordinator, and the only one that sees all its parts,
each of which owns one concern and its state:

* :mod:`.track`: which ball an estimate is of, its fused state, the gate and outliers;
* :mod:`.budget`: the latency budgets of full solves, updates and head starts;
* :mod:`.inforce`: the plan in force, the torque stream, the measured joint state, and
  the checks before a plan goes in force;
* :mod:`.decisions`: update or full solve, publish, re-plan, keep or refuse;
* :mod:`.head_start`: a new ball's arm on a mapped plan at once;
* :mod:`.stopping`: the stop after a catch, planned again from the measured state;
* :mod:`.guard`: an arm off its plan near a sphere abandons it and brakes;
* :mod:`.warmup`: the solves that prime the budgets at start-up.

The loop: a worker calls :meth:`CatchSupervisor.step` whenever :meth:`has_work`; each
step plans from the newest estimate once (see :mod:`.decisions`).
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.stop import StopPlanner
from dcnlp_planner.supervisor.budget import LatencyBudget
from dcnlp_planner.supervisor.data import (absorbed_ids, BallEstimate, JointMeasurement,
                                           Outcome, Plan, published_as, SupervisorSettings)
from dcnlp_planner.supervisor.decisions import PlanDecisions
from dcnlp_planner.supervisor.guard import ClearanceGuard
from dcnlp_planner.supervisor.head_start import HEAD_START_LATE, HeadStarts
from dcnlp_planner.supervisor.inforce import PlanInForce
from dcnlp_planner.supervisor.stopping import StopUpdates
from dcnlp_planner.supervisor.track import BallTrack, fuse, TargetTracker
from dcnlp_planner.supervisor.warmup import warm_up

__all__ = ["absorbed_ids", "BallEstimate", "BallTrack", "CatchSupervisor", "fuse",
           "HEAD_START_LATE", "JointMeasurement", "Outcome", "Plan", "published_as",
           "SupervisorSettings"]


class CatchSupervisor:
    """Keeps one plan in force per target and refines it as estimates arrive.

    Thread-safe: :meth:`on_estimate` and :meth:`on_joint_state` may run in subscription
    callbacks while a worker calls :meth:`step`. Its parts share one lock.
    """

    def __init__(self, planner: InterceptPlanner, clock_ns: Callable[[], int],
                 settings: SupervisorSettings | None = None,
                 free_planner: InterceptPlanner | None = None,
                 timer: Callable[[], float] = time.perf_counter,
                 stops: StopPlanner | None = None) -> None:
        self.planner = planner
        #: The same NLP without obstacle slots (``max_obstacles`` 0), or None: it solves the
        #: full solves and updates while no sphere is known (head starts stay on the main
        #: NLP, whose map they come from). Parked slots are not free: at n = 30, four of
        #: them took fatrop's iteration from 2.8 ms to 5.0 and a cold IPOPT solve from
        #: 45 ms to 31 (docs/node.md, Behaviour).
        self.free_planner = free_planner
        self.clock_ns = clock_ns
        settings = settings if settings is not None else SupervisorSettings()
        self._lock = threading.Lock()
        self.track = TargetTracker(settings, self._lock)
        self.budget = LatencyBudget(settings, self._lock)
        #: ``stops`` plans the stop after every catch (:mod:`dcnlp_planner.core.stop`).
        self.in_force = PlanInForce(planner.model, lambda: planner.config, settings, clock_ns,
                                    self._lock, stops)
        self.head_starts = HeadStarts(planner, settings, clock_ns, timer, self.budget,
                                      self.in_force, self._lock)
        self.decisions = PlanDecisions(planner, free_planner, settings, clock_ns, timer,
                                       self.budget, self.in_force, self.head_starts,
                                       self.track, self._lock)
        self.stopping = StopUpdates(settings, clock_ns, timer, self.budget, self.in_force,
                                    self._lock)
        self.guard = ClearanceGuard(planner.model, lambda: planner.config, settings,
                                    self._lock)
        self._settings, self._timer = settings, timer
        self._planned = -1          # sequence of the newest estimate a step has taken
        self._retry = False         # plan the newest estimate again (its plan was late)
        self._unreported = -1       # first estimate sequence no outcome has accounted for
        self._counts = {"skipped": 0, "dropped": 0}
        #: What went wrong in :meth:`warm_up`, and what it means for the first balls (None:
        #: nothing); the node logs it at WARN.
        self.warm_up_warning: str | None = None

    @property
    def settings(self) -> SupervisorSettings:
        """What the node's parameters set (the node replaces them before every step)."""
        return self._settings

    @settings.setter
    def settings(self, settings: SupervisorSettings) -> None:
        self._settings = settings
        for part in (self.track, self.budget, self.in_force, self.head_starts, self.decisions,
                     self.stopping, self.guard):
            part.settings = settings

    @property
    def timer(self) -> Callable[[], float]:
        """Seconds of a monotonic wall clock, on which solves are timed (the budgets' samples).

        A simulation whose ``clock_ns`` runs faster or slower than the machine passes a
        timer scaled the same way, so budget and clock agree.
        """
        return self._timer

    @timer.setter
    def timer(self, timer: Callable[[], float]) -> None:
        self._timer = self.head_starts.timer = self.decisions.timer = timer
        self.stopping.timer = timer

    @property
    def stats(self) -> dict:
        """What the supervisor has counted: estimates, targets, plans, refusals, ..."""
        with self._lock:
            out = dict(self.track.counts)
            for part in (self.in_force, self.decisions, self.stopping, self.guard):
                for key, value in part.counts.items():
                    out[key] = out.get(key, 0) + value
            out.update(self._counts)
            return out

    # -- inputs ------------------------------------------------------------------------------

    def on_estimate(self, est: BallEstimate) -> Outcome | None:
        """Take a new estimate; return a refusal to report, or None once it is accepted."""
        now = self.clock_ns()
        with self._lock:
            refusal, new_ball = self.track.accept_locked(
                est, now, self.in_force.plan, self.in_force.end_effector_at_locked)
            if refusal is not None:
                return refusal
            if self._unreported < 0:
                self._unreported = est.sequence
            if new_ball:
                self.decisions.new_ball_locked()
        return None

    def on_joint_state(self, measurement: JointMeasurement) -> Outcome | None:
        """Keep the newest measured joint state (older stamps are ignored); guard the arm.

        Returns the clearance guard's ERROR when the arm, off its plan, is heading into a
        sphere (:mod:`.guard`): the caller stops the torque stream at once, and sends
        :meth:`hold_torque` from then on. None otherwise.
        """
        self.in_force.on_joint_state(measurement)
        with self._lock:
            plan = self.in_force.plan
        tripped = self.guard.watch(plan, measurement)
        if tripped is not None:
            self.track.drop(plan.target)
        return tripped

    def hold_torque(self, measurement: JointMeasurement):
        """Return the command (N m) for ``measurement`` once no stream runs, or None for none.

        The guard's braking while it holds an abandoned plan's arm, else the feedback hold.
        """
        with self._lock:
            plan = self.in_force.plan
        brake = self.guard.brake_torque(plan, measurement)
        return brake if brake is not None else self.in_force.hold_torque(measurement)

    # -- state -------------------------------------------------------------------------------

    @property
    def plan_in_force(self) -> Plan | None:
        with self._lock:
            return self.in_force.plan

    def has_work(self) -> bool:
        """Whether the newest estimate still needs planning, or the stop in force again."""
        with self._lock:
            newest = self.track.newest
            if newest is not None and (newest.sequence != self._planned or self._retry):
                return True
        return self._stop_due()

    def _stop_due(self) -> bool:
        """Whether the stop in force is planned again now (not while the guard brakes it)."""
        return self.stopping.due() and not self.guard.braking(self.plan_in_force)

    def latency_budget_s(self, kind: str) -> float:
        """Time (s) from the start of a ``kind`` solve ("full" or "update") to its plan's start."""
        return self.budget.budget_s(kind)

    def warm_up(self) -> str:
        """Prime the warm start and the budgets (:func:`.warmup.warm_up`); say what it took."""
        return warm_up(self)

    def record_solve_time(self, kind: str, seconds: float) -> None:
        """Add a sample to the latency estimate of ``kind`` (e.g. a warm-up solve)."""
        self.budget.record(kind, seconds)

    # -- the loop ------------------------------------------------------------------------------

    def step(self) -> Outcome | None:
        """Plan from the newest estimate once; None when there is nothing new to plan.

        A reported outcome (publish, refuse, keep) names in ``values["absorbed"]`` the range
        of earlier estimates no outcome has reported yet ("a-b"): those a newer one
        superseded, or whose finished plan a newer one made obsolete. So every estimate is
        accounted for, by its own outcome or by a later one's range.
        """
        outcome, est = self._step_once()
        if outcome is None:
            # The stop after a catch, planned again from the measured state: it accounts
            # for no estimate.
            return self.stopping.update(self.planner.config) if self._stop_due() else None
        if outcome.again:
            with self._lock:
                self._retry = self._retry or self.track.newest is est
        if outcome.kind == "publish" and self.guard.braking(outcome.plan):
            # Solved while the guard tripped on its ball: never sent, the arm stays braked.
            outcome = Outcome("refuse", "ERROR", "guarded", (
                f"{outcome.message.split(':')[0]}: not sent, the clearance guard abandoned "
                "this ball's plan while it was solved"), {**outcome.values, "status": "guarded"})
        if outcome.kind == "publish":
            self.decisions.published()
        if outcome.kind == "replan":
            return outcome
        seq = int(outcome.values.get("request_id", -1))
        with self._lock:
            if 0 <= self._unreported < seq:
                outcome.values["absorbed"] = f"{self._unreported}-{seq - 1}"
            self._unreported = max(self._unreported, seq + 1)
        return outcome

    def _step_once(self) -> tuple[Outcome | None, BallEstimate | None]:
        with self._lock:
            est, target = self.track.newest, self.track.target
            if est is None or (est.sequence == self._planned and not self._retry):
                return None, est
            if est.sequence != self._planned and self._planned >= 0:
                self._counts["skipped"] += max(0, est.sequence - self._planned - 1)
            self._planned, self._retry = est.sequence, False
            lost = target == self.track.lost
            recheck = lost and target == self.track.unreachable
        if recheck and not self.decisions.never_reachable(est):
            with self._lock:  # its path comes within reach after all: planned again
                if self.track.lost == target:
                    self.track.lost = self.track.unreachable = 0
            lost = False
        with self._lock:
            if lost:
                # A ball that was lost or is past its last splice: its estimates (this one
                # and those it superseded since the last report) are counted, not planned.
                if 0 <= self._unreported <= est.sequence:
                    self._counts["dropped"] += est.sequence - self._unreported + 1
                    self._unreported = est.sequence + 1
                return None, est
            in_force, joints = self.in_force.plan, self.in_force.joints
        return self.decisions.plan(est, target, in_force, joints), est
