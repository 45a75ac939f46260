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

"""The plan decisions: update or full solve, publish, re-plan, keep or refuse.

Each step plans from the newest estimate. The plan starts at the splice time
``t_s = now + latency budget`` (or at the estimate's stamp, if that is later: a release
announced ahead). With a plan in force for the same target, the new plan is an *update*:
it starts from the state the plan in force commands at ``t_s`` (corrected by
``joint_states`` when they are fresh), so positions, velocities and torques stay
continuous, and it is warm-started from the rest of the plan in force, shifted to ``t_s``
(:func:`~dcnlp_planner.core.guess.shifted_guess`): a few fatrop iterations, or at most
``update_iterations`` real-time iterations, an unconverged one sent only when its
torques pass the open-loop check ("iterated"). While no sphere is known, full solves
and updates run on ``free_planner``, the NLP's twin without obstacle slots. A new
ball, or an update that fails, gets a *full* solve. A finished plan is published if it is
ready before ``t_s`` and still catches the newest estimate's prediction within
``max_intercept_error_m``; otherwise the step re-plans at once. Two exceptions: a new
ball's first plan is published *provisional* even when a newer estimate has moved
beyond the gate, by up to PROVISIONAL_MAX_MISS_M (an update spliced into it follows at
once, as after a head start); and when a failed update's full solve could not start
before the ball leaves the reach, the plan in force stays ("kept") and the next estimate
tries an update again.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.problem import reach_window
from dcnlp_planner.core.solver import InterceptPlanner, Solution
from dcnlp_planner.errors import DcnlpError, UnreachableTargetError
from dcnlp_planner.supervisor.budget import LatencyBudget
from dcnlp_planner.supervisor.data import (BallEstimate, Outcome, Plan, PROVISIONAL_MAX_MISS_M,
                                           request_for, SupervisorSettings)
from dcnlp_planner.supervisor.guard import unstoppable
from dcnlp_planner.supervisor.head_start import HeadStarts
from dcnlp_planner.supervisor.inforce import plan_values, PlanInForce
from dcnlp_planner.supervisor.track import TargetTracker

#: Full solves of one estimate that may miss their start time before it is refused.
MAX_PLAN_ATTEMPTS = 3


#: Time (s) to the splice above which IPOPT retries an update fatrop failed.
IPOPT_RETRY_MIN_S = 0.15
#: Failed updates in a row after which a tracked ball gets a full solve.
MAX_UPDATE_FAILURES = 3
#: The least time (s) from a new ball's estimate to its head start's first command when
#: Estimates in a row of a new ball whose path never comes within reach, after which its
#: further estimates are checked for the reach alone, and planned once one is within it.
MAX_NEVER_REACHABLE = 3


class PlanDecisions:
    """What to plan from an estimate, and what a finished plan comes to.

    Its own state: the late full solves of the current estimate, the failed updates in a
    row, and the estimates in a row whose ball never comes within reach. It plans with
    ``planner`` (or its obstacle-free twin ``free_planner``), times its solves into
    ``budget``, puts plans in force through ``in_force`` (head starts through
    ``head_starts``) and tells ``track`` when a ball is done with.
    """

    def __init__(self, planner: InterceptPlanner, free_planner: InterceptPlanner | None,
                 settings: SupervisorSettings, clock_ns: Callable[[], int],
                 timer: Callable[[], float], budget: LatencyBudget, in_force: PlanInForce,
                 head_starts: HeadStarts, track: TargetTracker, lock) -> None:
        self.planner, self.free_planner, self.settings = planner, free_planner, settings
        self.clock_ns, self.timer, self.budget = clock_ns, timer, budget
        self.in_force, self.head_starts, self.track = in_force, head_starts, track
        self._lock = lock
        self._attempts = 0          # late full solves of the current estimate
        self._update_failures = 0   # failed updates in a row
        self._never = 0             # estimates in a row whose ball never comes within reach
        self.counts = {"replanned": 0, "refused": 0}

    def new_ball_locked(self) -> None:
        """Forget the last ball's counts: a new target begins (called with the lock held)."""
        self._attempts = 0
        self._never = 0
        self.head_starts.late = 0

    def published(self) -> None:
        """Note that a plan went in force: its estimate's late attempts are over."""
        with self._lock:
            self._attempts = 0

    def plan(self, est: BallEstimate, target: int, in_force: Plan | None,
             joints) -> Outcome:
        """Plan from ``est`` (of ``target``): an update of the plan in force, or a full solve."""
        values: dict = {"request_id": est.sequence, "target": target,
                        "target_id": est.target_id, "estimate_stamp_ns": est.stamp_ns}
        tracking = in_force is not None and in_force.target == target
        if tracking:
            outcome = self._update(est, target, in_force, joints, values)
            if outcome is not None:
                return outcome
            values.setdefault("fallback_reason", "the update did not converge")
            kept = self._keep_after_failed_update(est, in_force, values)
            if kept is not None:
                return kept
        return self._full(est, target, in_force, joints, values, tracking)

    def _keep_after_failed_update(self, est, in_force: Plan, values) -> Outcome | None:
        """Keep the plan in force through a failed update while it still meets the ball.

        A full solve in its place starts a full solve's budget later (0.2-0.5 s measured in
        the simulated cell), which costs the catch more often than the update's miss does;
        the next estimate tries an update again. After MAX_UPDATE_FAILURES in a row the
        full solve goes ahead.
        """
        with self._lock:
            self._update_failures += 1
            failures = self._update_failures
        if failures > MAX_UPDATE_FAILURES:
            return None
        meets, miss = self.in_force.still_meets(in_force, est)
        if not meets:
            return None
        values.update(status="kept", mode="update", newest_miss_m=miss)
        return Outcome("keep", "WARN", "kept", (
            f"estimate {est.sequence}: {values['fallback_reason']}; the plan in force still "
            f"meets this estimate's ball (within {miss * 1e3:.1f} mm) and is kept"), values)

    def _splice(self, kind: str, est: BallEstimate) -> int:
        return max(self.clock_ns() + int(self.budget.budget_s(kind) * 1e9), est.stamp_ns)

    def _update(self, est, target, in_force: Plan, joints, values) -> Outcome | None:
        """Splice into the plan in force; None when a full solve should be tried instead."""
        cfg = self.settings
        began = self.timer()
        # A plan that has not started yet (a full solve's budget is longer than an
        # update's) is replaced from its own start: the arm waits at its first state.
        start_ns = max(self._splice("update", est), in_force.start_ns)
        dt = (start_ns - in_force.start_ns) * 1e-9
        # An update needs its own t_f >= tf_min_s: closer to the catch, keep the plan.
        lead = max(cfg.min_update_lead_s, self.planner.config.tf_min_s + 0.01)
        if in_force.solution.tf_s - dt < lead:
            values.update(status="final", mode="update")
            # Done with this ball: its later estimates are counted, not planned.
            self.track.drop(target)
            return Outcome("keep", "OK", "final", (
                f"estimate {est.sequence}: the catch is {in_force.solution.tf_s - dt:.3f} s "
                "after the next splice time; the plan in force is kept to the end"), values)
        state, source = self.in_force.start_state(start_ns, in_force, joints, update=True)
        planner = self.planner_now()
        # Which NLP made it: the replay repeats a plan on the obstacle-free twin if so.
        values["obstacle_slots"] = planner.config.max_obstacles
        try:
            request = request_for(est, start_ns, state, self.settings)
            guess = shifted_guess(planner.nlp, in_force.solution, dt)
            # IPOPT retries a failed fatrop update only when the splice is far enough
            # away: measured in the simulated cell, the capped retry took 230-320 ms and
            # failed too, a dozen estimates' time, where the next estimate's update is the
            # better retry; a plan announced ahead has the time.
            sol = planner.solve_from_start(request, guess, warm=True, update=True,
                                           fallback=False)
            if (not sol.usable and sol.nlp_solver == "fatrop"
                    and (start_ns - self.clock_ns()) * 1e-9 > IPOPT_RETRY_MIN_S):
                retry = planner.solve_from_start(request, guess, warm=True, update=True,
                                                 fatrop=False)
                sol = replace(retry, solve_time_s=retry.solve_time_s + sol.solve_time_s)
        except UnreachableTargetError as err:
            values.update(status="lost", mode="update", start_delay_s=dt)
            meets, miss = self.in_force.still_meets(in_force, est)
            if meets:
                # No new plan fits any more (the ball leaves the reach right after the
                # catch), but the one in force still catches it: keep it.
                values.update(status="final", newest_miss_m=miss)
                return Outcome("keep", "OK", "final", (
                    f"estimate {est.sequence}: no later catch is possible, and the plan in "
                    f"force still meets this estimate's ball (within {miss * 1e3:.1f} mm); "
                    "kept to the end"), values)
            self.track.drop(target)
            self._count("refused")
            return Outcome("refuse", "ERROR", "lost", (
                f"estimate {est.sequence}: the ball can no longer be caught ({err}); the plan "
                "in force runs out and brakes to rest"), values)
        except DcnlpError as err:
            values["fallback_reason"] = str(err)
            return None
        with self._lock:
            self._update_failures = 0 if sol.usable else self._update_failures
        if not sol.usable:
            self.budget.record("update", self.timer() - began)
            values["fallback_reason"] = (
                f"the update ended {sol.status} after {sol.iterations} iterations "
                f"({sol.nlp_solver}, {sol.solve_time_s * 1e3:.0f} ms): {sol.message}")
            return None
        outcome = self._finish(est, target, sol, start_ns, source, "update", values)
        self.budget.record("update", self.timer() - began)  # its stop included, as a full's
        return outcome

    def planner_now(self) -> InterceptPlanner:
        """Return the planner of a solve: the obstacle-free twin while no sphere is known."""
        if self.free_planner is not None and not self.settings.obstacles:
            return self.free_planner
        return self.planner

    def _full(self, est, target, in_force, joints, values, tracking: bool) -> Outcome:
        if not tracking:
            # A head start first, where one applies (values["head_start"] says why not).
            started = self.head_starts.first(est, target, in_force, joints, values,
                                             lambda: self._splice("full", est))
            if started is not None:
                return started
        began = self.timer()
        start_ns = self._splice("full", est)
        # Still the same ball: splice into the plan in force even when start_from is home.
        # The newest measurement: a failed update before this can have made the step's
        # one too old to use.
        with self._lock:
            joints = self.in_force.joints if self.in_force.joints is not None else joints
        state, source = self.in_force.start_state(start_ns, in_force, joints, update=tracking)
        values.update(mode="full", start_delay_s=(start_ns - est.stamp_ns) * 1e-9)
        planner = self.planner_now()
        values["obstacle_slots"] = planner.config.max_obstacles
        try:
            request = request_for(est, start_ns, state, self.settings)
            # The fast path only. The global strategy (core/strategy.py) was tried here for
            # balls announced ahead with obstacles; its second or two per ball made later
            # plans start late in the sample recordings (3 of 11 releases refused), so the
            # node does not use it yet.
            # Around spheres a cold start heads for the clearest catch posture: the
            # default guess's way through the sphere took IPOPT to its CPU limit on 8 of 20
            # lobs (core/guess.py, clearest_guess).
            sol = planner.solve(request, clear_guess=True)
            values["strategy"] = "fast"
            if sol.start == "cold" and planner.library is not None:
                # Why the map did not start it: a cell's engineer sees at once that, say,
                # the measured home posture is off the map's.
                values["library"] = planner.library_why_not(request) or "fell back cold"
        except UnreachableTargetError:
            if tracking:
                return self._keep_unreachable_fallback(est, in_force, values)
            values["status"] = "rejected"
            never = self.never_reachable(est)
            with self._lock:
                self.counts["refused"] += 1
                self._never = self._never + 1 if never else 0
                if self._never >= MAX_NEVER_REACHABLE:
                    # Its path misses the reach even from now: a tracker's next estimates
                    # of it (100 a second) would each be refused with an ERROR. They are
                    # checked for the reach alone, as a track of a few estimates may
                    # miss it where a longer one does not (measured: 1 catchable lob of 28).
                    self.track.lost = self.track.unreachable = target
                # Nothing is learned from a refusal, so forget the slowest sample.
                self.budget.forget_slowest_full_locked()
            if self.track.lost == target:
                return Outcome("refuse", "ERROR", "rejected", (
                    f"release {est.sequence} rejected: the ball's path never comes within the "
                    f"arm's reach ({MAX_NEVER_REACHABLE} estimates in a row); its later "
                    "estimates are planned only once one comes within reach"), values)
            return Outcome("refuse", "ERROR", "rejected", (
                f"release {est.sequence} rejected: the ball is out of the arm's reach by the "
                f"time a plan can start ({values['start_delay_s']:.3f} s after its estimate), "
                "or never within it"), values)
        except DcnlpError as err:
            values["status"] = "rejected"
            self._count("refused")
            return Outcome("refuse", "ERROR", "rejected",
                           f"release {est.sequence} rejected: {err}", values)
        outcome = self._finish(est, target, sol, start_ns, source, "full", values)
        # Timed to the end of its checks and its stop: a sample of the solve alone left
        # the stop's 30-250 ms out of the budget, and plans went out after their start
        # (85 ms late in the DDS cell around a sphere; the stream then sent the missed
        # commands at once and the arm never followed the plan).
        self.budget.record("full", self.timer() - began)
        return outcome

    def _keep_unreachable_fallback(self, est, in_force: Plan, values) -> Outcome:
        """Keep the plan in force when a failed update's full solve cannot start in time.

        Refusing the ball would leave the arm on the same plan anyway, and the next
        estimate's update (milliseconds) may still succeed where this one failed; a full
        solve's budget (0.1-0.5 s) is what made this one too late. Said at ERROR when the
        plan in force misses this estimate's ball, else at WARN.
        """
        meets, miss = self.in_force.still_meets(in_force, est)
        values.update(status="kept", mode="update", newest_miss_m=miss)
        return Outcome("keep", "WARN" if meets else "ERROR", "kept", (
            f"estimate {est.sequence}: {values.get('fallback_reason', 'the update failed')}; "
            f"a full solve could not start ({values['start_delay_s']:.3f} s after the "
            "estimate) before the ball leaves the reach, so the plan in force stays "
            f"({'meeting' if meets else 'missing'} this estimate's ball by "
            f"{miss * 1e3:.1f} mm) and the next estimate tries an update again"), values)

    def never_reachable(self, est: BallEstimate) -> bool:
        """Whether the ball's path from ``est``'s stamp on misses the reach altogether."""
        cfg = self.planner.config
        try:
            reach_window(self.planner.model, est.release, self.settings.gravity_m_s2,
                         cfg.tf_min_s, cfg.tf_max_s)
        except UnreachableTargetError:
            return True
        return False

    def _count(self, key: str) -> None:
        with self._lock:
            self.counts[key] += 1

    def _finish(self, est, target, sol: Solution, start_ns: int, source: str, mode: str,
                values: dict) -> Outcome:
        """Check a finished plan and decide: publish, re-plan at once, or refuse."""
        cfg = self.settings
        with self._lock:
            attempts = self._attempts = self._attempts + 1 if mode == "full" else 1
        plan_values(est, sol, start_ns, source, mode, attempts, values)
        # "iterated" comes from updates only (real-time iterations, checked open loop).
        if not sol.usable:
            self._count("refused")
            return Outcome("refuse", "ERROR", sol.status,
                           f"release {est.sequence} failed: {sol.message}", values)
        late_ms = (self.clock_ns() - start_ns) * 1e-6
        if late_ms > 0:
            if mode == "full":
                started = self.head_starts.retimed(est, target, sol, start_ns, source,
                                                   late_ms, values)
                if started is not None:
                    return started
            return self._late(est, mode, late_ms, attempts, values)
        with self._lock:
            newest = self.track.newest
        if newest is not None and newest.sequence != est.sequence:
            # A newer estimate came in while solving: keep the plan if it still catches the
            # ball that estimate predicts, else plan again from it right away. "Catches"
            # allows for that estimate's own uncertainty at the catch time; and a first
            # plan for a ball is published while within the identity gate, because the
            # updates that follow refine it in a few milliseconds each.
            miss, sigma = self.in_force.miss(sol, start_ns, newest)
            values["newest_miss_m"] = miss
            tolerance = self.in_force.meet_tolerance_m(sigma)
            with self._lock:
                plan = self.in_force.plan
                first = plan is None or plan.target != target
            if first:
                tolerance = max(tolerance, cfg.gate_m)
            if not miss <= tolerance and first and miss <= PROVISIONAL_MAX_MISS_M:
                # A new ball's first plan is sent all the same, as a head start is: its
                # re-plan would start a full solve's budget later (0.1-0.5 s), with the arm
                # idle, while an update spliced into it refines it in milliseconds. Measured
                # in-process on a clock 4 x faster than this machine, the re-plans of such
                # first plans ended refused as out of reach.
                sol = replace(sol, status="provisional")
                values["status"] = "provisional"
                values["provisional"] = (f"it misses estimate {newest.sequence}'s ball by "
                                         f"{miss * 1e3:.1f} mm; an update follows")
            elif not miss <= tolerance:
                self._count("replanned")
                values["status"] = "replan"
                return Outcome("replan", "DEBUG", "replan", (
                    f"estimate {est.sequence}'s plan misses estimate {newest.sequence}'s ball "
                    f"by {miss * 1e3:.1f} mm; re-planning from it"), values)
        outcome = self._put(est, target, sol, start_ns, source, mode, attempts, values)
        if outcome.status != "no_stop" or mode == "update":
            return outcome  # an update has no time for it: the next estimate's may stop
        bounded = self._bounded_catch(sol, mode)
        if bounded is None:
            return outcome
        limit = self.in_force.stops.settings.catch_rate_limit_rad_s
        values["catch_rate_limit_rad_s"] = limit  # the replay solves it so too
        values["catch_rate_bounded"] = (
            f"planned again with every joint rate at the catch within {limit:g} rad/s: the "
            f"least-energy plan's stop failed ({outcome.message})")
        late_ms = (self.clock_ns() - start_ns) * 1e-6
        if late_ms > 0:
            return self._late(est, mode, late_ms, attempts, values)
        plan_values(est, bounded, start_ns, source, mode, attempts, values)
        return self._put(est, target, bounded, start_ns, source, mode, attempts, values)

    def _put(self, est, target, sol: Solution, start_ns: int, source: str, mode: str,
             attempts: int, values: dict) -> Outcome:
        """Put ``sol`` in force unless its stop and checks end after its start (then late).

        Not one the clearance guard could not brake clear of a sphere (:func:`.unstoppable`).
        """
        spheres = sol.request.obstacles
        fast = unstoppable(self.planner.model, sol, spheres, self.planner.config.collision)
        if fast is not None:
            t_s, clear_m, k = fast
            self._count("refused")
            values["status"] = "unstoppable"
            return Outcome("refuse", "ERROR", "unstoppable", (
                f"release {est.sequence}: its plan passes obstacle {k} too fast to stop clear "
                f"of it: braked {t_s:.3f} s after its start, the arm would end "
                f"{-clear_m * 1e3:.0f} mm inside; nothing sent (a later estimate is planned "
                "again)"), values)
        outcome = self.in_force.put(est, target, sol, start_ns, source, mode, values,
                                    deadline_ns=start_ns)
        if outcome.kind == "replan" and outcome.status == "late":
            return self._late(est, mode, (self.clock_ns() - start_ns) * 1e-6, attempts,
                              values)
        return outcome

    def _bounded_catch(self, sol: Solution, mode: str) -> Solution | None:
        """Return ``sol`` planned again with its catch's joint rates bounded, or None.

        For a soft catch whose stop failed from a joint spinning faster than
        :attr:`CatchSettings.catch_rate_limit_rad_s` at the catch: from its own plan, under
        an update's cap (an update) or the warm options. None where that does not apply or
        is not usable.
        """
        stops = self.in_force.stops
        if stops is None or sol.terminal != "soft":
            return None
        limit = stops.settings.catch_rate_limit_rad_s
        if float(np.max(np.abs(sol.qd[-1]))) <= limit:
            return None
        bounded = self.planner_now().solve_from_start(
            sol.request, sol.warm_start, warm=True, update=mode == "update", fallback=False,
            catch_rate_rad_s=limit)
        return bounded if bounded.usable else None

    def _late(self, est, mode: str, late_ms: float, attempts: int, values: dict) -> Outcome:
        retry = mode == "update" or attempts < MAX_PLAN_ATTEMPTS
        if retry:
            self._count("replanned")
            return Outcome("replan", "WARN", "late", (
                f"estimate {est.sequence}: plan ready {late_ms:.1f} ms after its start time; "
                "re-planning from a later start"), values, again=True)
        self._count("refused")
        values["status"] = "deadline_missed"
        return Outcome("refuse", "ERROR", "deadline_missed", (
            f"release {est.sequence}: no plan was ready before its start time in "
            f"{MAX_PLAN_ATTEMPTS} attempts; nothing sent (raise latency_margin_s or "
            "latency_budget_s)"), values)
