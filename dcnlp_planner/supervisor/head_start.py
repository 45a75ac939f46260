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

"""Head starts: a new ball's arm moves at once, on a plan of a ball near it.

With a solution library (the node's ``solution_library``) and ``head_start``, a new ball
is not left waiting for its full solve: the nearest mapped plan (a ball within the
library's distance, same start state and spheres) is published at once, to start
``head_start_latency_s`` after the step (by default what head starts take here, at least
20 ms), as a *provisional* plan. The same estimate is then planned again at once, as an
update spliced into it. A head start whose checks end after its start is timed all the
same (so the tracked latency grows to what head starts take) and tried again, up to
MAX_HEAD_START_ATTEMPTS times, before the ball waits for its full solve. A new ball's full
plan that is ready after its start time, from an arm at rest, is a head start too, with or
without a library (:meth:`HeadStarts.retimed`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from dcnlp_planner.core.problem import validate_request
from dcnlp_planner.core.solver import InterceptPlanner, Solution
from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.supervisor.budget import LatencyBudget
from dcnlp_planner.supervisor.data import (Outcome, PROVISIONAL_MAX_MISS_M, request_for,
                                           SupervisorSettings)
from dcnlp_planner.supervisor.inforce import plan_values, PlanInForce

#: Head starts of one ball that may end after their start time before it waits for its
#: full solve instead (each late one lengthens the next one's latency).
MAX_HEAD_START_ATTEMPTS = 3
#: Why a ball got no head start when its checks ended too late (said in its diagnostic).
HEAD_START_LATE = "none: its checks ended after its start time (head_start_latency_s)"
#: The fastest joint rate (rad/s) of a start state "at rest": a late full plan from there
#: is started late as it is (a head start) instead of solved again.
RETIME_MAX_RATE_RAD_S = 1e-2


class HeadStarts:
    """A new ball's head starts, and how many of its own ended late."""

    def __init__(self, planner: InterceptPlanner, settings: SupervisorSettings,
                 clock_ns: Callable[[], int], timer: Callable[[], float],
                 budget: LatencyBudget, in_force: PlanInForce, lock) -> None:
        self.planner, self.settings = planner, settings
        self.clock_ns, self.timer = clock_ns, timer
        self.budget, self.in_force, self._lock = budget, in_force, lock
        self.late = 0  # head starts of the current target that ended late

    def first(self, est, target, in_force, joints, values,
              splice_ns: Callable[[], int]) -> Outcome | None:
        """Start a new ball's head start, or retry one that ended late; None: none now.

        ``splice_ns()``: when its full plan could start (asked only with a library). Only
        a ball already in flight by then needs a head start: one announced far enough ahead
        gets its full plan in time. Without one, ``values["head_start"]`` says why (in the
        full plan's diagnostic).
        """
        if not (self.settings.head_start and self.planner.library is not None
                and splice_ns() > est.stamp_ns):
            return None
        started = self._try(est, target, in_force, joints, dict(values))
        if isinstance(started, Outcome):
            return started
        if started == HEAD_START_LATE and self.settings.head_start_latency_s <= 0:
            with self._lock:
                self.late += 1
                again = self.late < MAX_HEAD_START_ATTEMPTS
            if again:
                # Another head start, with the latency this one's time lengthened,
                # is a few milliseconds away; a full solve starts 0.1-0.5 s later.
                return Outcome("replan", "DEBUG", "late", (
                    f"estimate {est.sequence}: its head start ended after its start "
                    "time; trying again with a longer head-start latency"), values, again=True)
        values["head_start"] = started
        return None

    def _try(self, est, target, in_force, joints, values) -> Outcome | str:
        """Start a new ball's arm at once on the nearest mapped plan; else say why not.

        A full solve's budget (50-100 ms at n = 30 here) is time the ball falls while the
        arm waits, and it costs the catch: the paper's drop planned 80 ms late takes J = 58
        where 31 was possible. The nearest mapped plan is at hand in about a millisecond
        and heads for a catch near this ball's. It is published as a provisional plan, and
        this estimate is planned again at once, as an update spliced into it.
        """
        began = self.timer()
        start_ns = max(self.clock_ns() + int(self.budget.head_start_latency_s() * 1e9),
                       est.stamp_ns)
        state, source = self.in_force.start_state(start_ns, in_force, joints, update=False)
        try:
            request = request_for(est, start_ns, state, self.settings)
            # A ball that cannot be caught gets no head start: the full path refuses it.
            validate_request(self.planner.model, self.planner.config, request)
            sol = self.planner.library_plan(request)
        except DcnlpError as err:
            return f"none: {err}"
        if sol is None:
            return f"none: {self.planner.library_why_not(request) or 'its mapped plan fails'}"
        late = HEAD_START_LATE
        if self.clock_ns() > start_ns:
            # A late one is a sample too: without it the latency never grows to what head
            # starts take here, and every later ball loses its head start the same way.
            self.budget.record("head_start", self.timer() - began)
            return late
        outcome = self.send(est, target, sol, start_ns, source, values, began)
        if outcome.kind != "publish":
            return late if self.clock_ns() > start_ns else f"none: {outcome.message}"
        return outcome

    def send(self, est, target, sol: Solution, start_ns: int, source: str,
             values: dict, began: float) -> Outcome:
        """Check a head start and put it in force, or say why not (a "replan" or "refuse").

        Timed as a head start from ``began`` (the ``timer``'s reading). Once it is in force,
        ``est`` is planned again at once, as an update spliced into it.
        """
        plan_values(est, sol, start_ns, source, "head_start", 1, values)
        outcome = self.in_force.put(est, target, sol, start_ns, source, "head_start", values,
                                    deadline_ns=start_ns)
        self.budget.record("head_start", self.timer() - began)
        return replace(outcome, again=True) if outcome.kind == "publish" else outcome

    def retimed(self, est, target, sol: Solution, start_ns: int, source: str,
                late_ms: float, values: dict) -> Outcome | None:
        """Start a new ball's late full plan as it is, later; None where it cannot be.

        Solved again from a later start, as a late plan was, it started one more full
        solve's budget later: in-process, an unmapped lob of ``dcnlp track`` (a 0.44 s
        window) was planned 20 ms late at J = 370, then re-planned to start 0.26-0.37 s
        into its window at J = 2,400-55,700. From an arm at rest the plan is as good a head
        start as a mapped plan: it misses this ball by the lateness only, and the updates
        spliced into it take a few milliseconds each. Not for a ball with a plan in force,
        an arm in motion at the start, a miss beyond PROVISIONAL_MAX_MISS_M or a check that
        ends after the new start; nor without ``head_start``.
        """
        if not self.settings.head_start:
            return None
        with self._lock:
            in_force = self.in_force.plan
        rates = np.abs(np.asarray(sol.request.start_state, dtype=float)[1::2])
        if ((in_force is not None and in_force.target == target)
                or not float(rates.max()) <= RETIME_MAX_RATE_RAD_S):
            return None
        began = self.timer()
        new_start = max(self.clock_ns() + int(self.budget.head_start_latency_s() * 1e9),
                        est.stamp_ns)
        miss, _ = self.in_force.miss(sol, new_start, est)
        if not miss <= PROVISIONAL_MAX_MISS_M:
            return None
        later_ms = (new_start - start_ns) * 1e-6
        sol = replace(sol, status="provisional", message=(
            f"its own full plan, ready {late_ms:.1f} ms after its start time, started "
            f"{later_ms:.1f} ms later as it is (it misses the ball by {miss * 1e3:.1f} mm): "
            "a head start, not a catch"))
        values["retimed_ms"] = later_ms
        # The start it was solved for, exactly: a replay repeats that solve.
        values["solved_start_ns"] = start_ns
        outcome = self.send(est, target, sol, new_start, source, values, began)
        return outcome if outcome.kind == "publish" else None
