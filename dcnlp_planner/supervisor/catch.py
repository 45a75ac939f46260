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

Targets, not requests
    The newest estimate of a ball is planned from after fusing the ball's estimates of the
    last ``fusion_window_s`` (a weighted ballistic fit, :func:`fuse`). An estimate refines
    the current target when it carries the same non-empty tracker id
    (``target_id``, the Odometry's ``child_frame_id``), or, without an id, when its position
    lies within the gate of the current target's prediction at its stamp: ``gate_m`` plus
    ``gate_sigmas`` standard deviations of both estimates' position uncertainty (from
    ``pose.covariance``). Anything else is a new ball and a new target.

The loop (:meth:`CatchSupervisor.step`, called by a worker whenever there is work)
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
    once, as after a head start);
    and when a failed update's full solve could not start before the ball leaves the
    reach, the plan in force stays ("kept") and the next estimate tries an update again.

A head start
    With a solution library (the node's ``solution_library``) and ``head_start``, a new
    ball is not left waiting for its full solve: the nearest mapped plan (a ball within the
    library's distance, same start state and spheres) is published at once, to start
    ``head_start_latency_s`` after the step (by default what head starts take here, at
    least 20 ms), as a *provisional* plan. The same estimate is
    then planned again at once, as an update spliced into it, and so on as for any plan in
    force. If no update converges, the full solve starts from the provisional plan's state.
    A head start whose checks end after its start is timed all the same (so the tracked
    latency grows to what head starts take) and tried again, up to
    MAX_HEAD_START_ATTEMPTS times, before the ball waits for its full solve.
    A new ball's full plan that is ready after its start time, from an arm at rest, is a
    head start too, with or without a library: the arm is still where the plan starts, so
    the plan is started as it is, a head-start latency from now, provisional (it catches
    the ball it was made for, the lateness too late), and updates spliced into it follow.

The latency budget
    By default it tracks what solves take now: 1.5 x the 90th percentile of the last 20
    full solves, or 1.2 x the 90th percentile of the last 20 updates, plus ``latency_margin_s``,
    clamped to
    ``[min_latency_budget_s, max_latency_budget_s]``. A refusal for reach removes the slowest
    sample, so a run of refusals walks the budget back instead of freezing it (the latch-up
    of a budget that only grows); ``latency_budget_s`` > 0 fixes it instead.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
import json
import logging
import math
import re
import threading
import time
from typing import Callable

import numpy as np

from dcnlp_planner.core.execution import (braking_phase, BrakingPhase, command_schedule,
                                          CommandSchedule, limit_violation, state_at,
                                          StatePredictor, TorqueStream)
from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.problem import (InterceptRequest, reach_window, Sphere, TargetRelease,
                                        validate_request)
from dcnlp_planner.core.solver import InterceptPlanner, Solution
from dcnlp_planner.errors import DcnlpError, UnreachableTargetError

LOG = logging.getLogger(__name__)

#: Full solves of one estimate that may miss their start time before it is refused.
MAX_PLAN_ATTEMPTS = 3

#: Head starts of one ball that may end after their start time before it waits for its
#: full solve instead (each late one lengthens the next one's latency).
MAX_HEAD_START_ATTEMPTS = 3
#: Why a ball got no head start when its checks ended too late (said in its diagnostic).
HEAD_START_LATE = "none: its checks ended after its start time (head_start_latency_s)"

#: A new ball's first plan that misses a newer estimate's ball by more than the gate is
#: sent provisional up to this miss (m), about a head start's (the library's 0.3 m): the
#: updates that follow converge from there. Beyond it, it is re-planned.
PROVISIONAL_MAX_MISS_M = 0.3

#: The fastest joint rate (rad/s) of a start state "at rest": a late full plan from there
#: is started late as it is (a head start) instead of solved again.
RETIME_MAX_RATE_RAD_S = 1e-2

#: Time (s) to the splice above which IPOPT retries an update fatrop failed.
IPOPT_RETRY_MIN_S = 0.15
#: Failed updates in a row after which a tracked ball gets a full solve.
MAX_UPDATE_FAILURES = 3
#: The least time (s) from a new ball's estimate to its head start's first command when
#: ``head_start_latency_s`` tracks what head starts take (its default, 0).
MIN_HEAD_START_LATENCY_S = 0.02
#: Estimates in a row of a new ball whose path never comes within reach, after which its
#: further estimates are counted, not planned.
MAX_NEVER_REACHABLE = 3

#: How the diagnostic of a published plan begins (see :meth:`CatchSupervisor._checked`'s
#: messages): "release N planned ...", "release N updated ..." or "release N head start:".
#: A refusal has other words after its number, though it may say "planned" later on
#: ("counted, not planned").
_PUBLISHED = re.compile(r"release \d+ (planned|updated|head start)\b")


def published_as(message: str) -> str | None:
    """Return "planned", "updated" or "head start" for a published plan's message, else None.

    The one reading of the supervisor's words, for the tools that score or replay what the
    node said (``dcnlp track``, ``replay``) and for the tests.
    """
    match = _PUBLISHED.match(message)
    return match.group(1) if match else None


@dataclass(frozen=True)
class BallEstimate:
    """One tracker estimate: the ball's state at ``stamp_ns``, in the planner's base frame.

    ``position_sigma_m`` is the square root of the largest position variance of
    ``pose.covariance`` (m), None when the tracker sends none (all zeros); ``sequence``
    numbers the estimates as the node received them.
    """

    sequence: int
    stamp_ns: int
    release: TargetRelease
    target_id: str = ""
    position_sigma_m: float | None = None
    velocity_sigma_m_s: float | None = None


@dataclass(frozen=True)
class JointMeasurement:
    """Measured joint state at ``stamp_ns``: ``state`` in paper order (rad, rad/s)."""

    stamp_ns: int
    state: tuple[float, ...]


@dataclass(frozen=True)
class SupervisorSettings:
    """What the node's parameters set; times in s, distances in m."""

    gravity_m_s2: float = 9.81
    obstacles: tuple[Sphere, ...] = ()
    gate_m: float = 0.05
    gate_sigmas: float = 3.0
    #: Estimates outside the gate of the ball being tracked are ignored as outliers for up
    #: to this long (s) from the first of them in a row; one after that restarts the ball's
    #: track (same target id) or is a new ball (no ids). 0: none ignored.
    outlier_window_s: float = 0.03
    latency_budget_s: float = 0.0
    latency_margin_s: float = 0.005
    min_latency_budget_s: float = 0.005
    max_latency_budget_s: float = 0.5
    joint_state_max_age_s: float = 0.05
    max_intercept_error_m: float = 0.01
    max_future_s: float = 10.0
    #: No update is spliced in closer than this to the plan in force's catch.
    min_update_lead_s: float = 0.03
    #: Estimates of one ball this far back (s) are fused into the one planned from; 0: none.
    fusion_window_s: float = 0.5
    start_from: str = "last_plan"
    home_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hold_mode: str = "gravity"
    braking_enabled: bool = True
    #: With a solution library: a new ball's arm starts at once on the nearest mapped plan,
    #: and the ball's own plan is spliced into it (CatchSupervisor._head_start).
    head_start: bool = True
    #: Time (s) from a new ball's estimate to its head start's first command; 0: what head
    #: starts take on this machine, at least MIN_HEAD_START_LATENCY_S.
    head_start_latency_s: float = 0.0
    braking_duration_s: float = 0.4
    braking_segments: int = 20


@dataclass(frozen=True)
class Plan:
    """A plan as published: its solution, from ``start_ns`` on, for one target."""

    target: int
    estimate: BallEstimate
    start_ns: int
    solution: Solution
    braking: BrakingPhase | None
    schedule: CommandSchedule
    #: "full" (a solve of its own), "update" (spliced into the plan in force) or
    #: "head_start" (a mapped plan of a nearby ball, provisional: an update follows).
    mode: str
    #: Where the start state came from: "plan", "joint_states" or "home".
    start_source: str


@dataclass(frozen=True)
class Outcome:
    """What one step (or one estimate) comes to.

    ``kind``: "publish" (``plan`` is the new plan in force), "refuse" (nothing is sent; a
    diagnostic at ``level`` says why), "replan" (a finished plan no longer fit the newest
    estimate or its start time; the next step plans again at once; logged, not reported)
    or "keep" (the plan in force stays, too close to its catch to splice; reported OK).
    """

    kind: str
    level: str
    status: str
    message: str
    values: dict = field(default_factory=dict)
    plan: Plan | None = None


class CatchSupervisor:
    """Keeps one plan in force per target and refines it as estimates arrive.

    Thread-safe: :meth:`on_estimate` and :meth:`on_joint_state` may run in subscription
    callbacks while a worker calls :meth:`step`.
    """

    def __init__(self, planner: InterceptPlanner, clock_ns: Callable[[], int],
                 settings: SupervisorSettings | None = None,
                 free_planner: InterceptPlanner | None = None,
                 timer: Callable[[], float] = time.perf_counter) -> None:
        self.planner = planner
        #: Seconds of a monotonic wall clock; the solves' durations (the budgets' samples)
        #: are measured on it. A simulation whose ``clock_ns`` runs faster or slower than the
        #: machine passes a timer scaled the same way, so budget and clock agree.
        self.timer = timer
        #: The same NLP without obstacle slots (``max_obstacles`` 0), or None: it solves the
        #: full solves and updates while no sphere is known (head starts stay on the main
        #: NLP, whose map they come from). Parked slots are not free: at n = 30, four of
        #: them took fatrop's iteration from 2.8 ms to 5.0 and a cold IPOPT solve from
        #: 45 ms to 31 (README, Behaviour).
        self.free_planner = free_planner
        self.clock_ns = clock_ns
        self.settings = settings if settings is not None else SupervisorSettings()
        self._lock = threading.Lock()
        self._target = 0            # serial of the current target (0: none yet)
        self._newest: BallEstimate | None = None
        self._planned = -1          # sequence of the newest estimate a step has taken
        self._attempts = 0          # late full solves of the current estimate
        self._update_failures = 0   # failed updates in a row
        self._never = 0             # estimates in a row whose ball never comes within reach
        self._head_starts_late = 0  # head starts of the current target that ended late
        self._retry = False         # plan the newest estimate again (its plan was late)
        self._lost = 0              # a target lost or past its catch: estimates dropped
        self._unreported = -1       # first estimate sequence no outcome has accounted for
        self._in_force: Plan | None = None
        self._joints: JointMeasurement | None = None
        self._times = {"full": deque(maxlen=20), "update": deque(maxlen=20),
                       "head_start": deque(maxlen=20)}
        # Built here, not on first use: compiling it mid-flight would cost a catch.
        self._predictor = StatePredictor(planner.model)
        self._stream: TorqueStream | None = None
        self._history = BallTrack(500)  # raw estimates of the ball
        self.stats = {"estimates": 0, "targets": 0, "refined": 0, "published": 0,
                      "updates": 0, "full": 0, "head_starts": 0, "replanned": 0,
                      "skipped": 0, "refused": 0, "dropped": 0, "outliers": 0,
                      "restarted": 0}
        self._outliers = 0  # estimates of the current ball ignored in a row
        self._outlier_since_ns: int | None = None  # the stamp of the first of them

    # -- inputs ------------------------------------------------------------------------------

    def on_estimate(self, est: BallEstimate) -> Outcome | None:
        """Take a new estimate; return a refusal to report, or None once it is accepted."""
        cfg = self.settings
        now = self.clock_ns()
        with self._lock:
            self.stats["estimates"] += 1
            if (est.stamp_ns - now) * 1e-9 > cfg.max_future_s:
                self.stats["refused"] += 1
                return Outcome("refuse", "ERROR", "rejected", (
                    f"estimate {est.sequence} rejected: stamped "
                    f"{(est.stamp_ns - now) * 1e-9:.1f} s in the future (more than "
                    f"{cfg.max_future_s:g} s): check the tracker's clock"),
                    {"request_id": est.sequence})
            old = self._newest
            same = old is not None and self._same_target(old, est)
            if same and est.stamp_ns < old.stamp_ns:
                self.stats["refused"] += 1
                return Outcome("refuse", "WARN", "stale", (
                    f"estimate {est.sequence} ignored: stamped "
                    f"{(old.stamp_ns - est.stamp_ns) * 1e-9:.3f} s before estimate "
                    f"{old.sequence} of the same ball (stamps going backwards); the newer "
                    "one is kept"), {"request_id": est.sequence})
            outlier, restart = self._outlier(old, est, same, now)
            if outlier is not None:
                return outlier
            self._outliers, self._outlier_since_ns = 0, None
            if self._unreported < 0:
                self._unreported = est.sequence
            if same and not restart:
                self.stats["refined"] += 1
            else:
                # A restart is outside the gate for as long as outlier_window_s: the ball
                # did move (hit, or the tracker's estimate jumped back after drifting, or
                # its first estimate was the glitch). Its track starts again from here as a
                # new target of the same id, so a refusal of the old track (a ball that
                # "never comes within reach") does not drop it.
                self._target += 1
                self.stats["restarted" if restart else "targets"] += 1
                self._attempts = 0
                self._never = 0
                self._head_starts_late = 0
                self._history.clear()
            self._history.append(est)
            self._newest = self._history.fused(cfg.fusion_window_s, cfg.gravity_m_s2)
        return None

    def _outlier(self, old: BallEstimate | None, est: BallEstimate, same: bool,
                 now_ns: int) -> tuple[Outcome | None, bool]:
        """Return ``est``'s refusal as the current ball's outlier (or None), and a restart.

        The second value says whether the ball's track restarts from ``est`` instead.

        One wild estimate of a tracker (a reflection, a mismatched blob) fused into a
        half-second fit moved it by centimetres: measured in-process, a 0.3 m glitch 0.3 s
        into the paper's drop left the plan in force 20-22 mm from the ball at the catch
        (1.4 mm without), three in a row 55-66 mm. So an estimate outside the gate is ignored
        when it carries the ball's target id, or, without ids, while the ball's plan is in
        force and its catch still ahead (without ids, three such glitches were a new ball,
        and the arm went for it, 0.3 m from the real one), for up to ``outlier_window_s``
        from the first such estimate in a row. In time, not in estimates, so that one glitch
        is ignored whatever the tracker's rate, and a jump that lasts is believed as soon.
        Called with the lock held.
        """
        cfg = self.settings
        if old is None or cfg.outlier_window_s <= 0 or self._target == self._lost:
            # A ball past its catch (or dropped) is not planned any more, wherever the
            # tracker sees it: in the hand it is not on its ballistic track.
            return None, False
        if old.target_id or est.target_id:
            if not (same and old.target_id):
                return None, False  # another id: another ball
            inside, miss_m, gate_m = self._gate(old, est)
        else:
            if same:
                return None, False
            plan = self._in_force
            if (plan is None or plan.target != self._target
                    or now_ns >= plan.start_ns + int(plan.solution.tf_s * 1e9)):
                return None, False  # no ball being caught: this one is a new ball
            inside, miss_m, gate_m = self._gate(old, est)
        if inside:
            return None, False
        since = self._outlier_since_ns if self._outliers else est.stamp_ns
        if (est.stamp_ns - since) * 1e-9 > cfg.outlier_window_s:
            # Without ids the caller makes it a new ball (it is not the same one).
            return None, bool(est.target_id)
        self._outliers += 1
        self._outlier_since_ns = since
        self.stats["outliers"] += 1
        self.stats["refused"] += 1
        ball = f"ball {est.target_id!r}" if est.target_id else "the ball being caught"
        return Outcome("refuse", "WARN", "outlier", (
            f"estimate {est.sequence} ignored as an outlier of {ball}: {miss_m * 1e3:.0f} mm "
            f"from its track predicted to its stamp (the gate is {gate_m * 1e3:.0f} mm: "
            f"gate_m plus gate_sigmas standard deviations); {self._outliers} in a row, "
            f"ignored for up to outlier_window_s = {cfg.outlier_window_s:g} s from the first; "
            "one outside the gate after that "
            + ("restarts the ball's track" if est.target_id else "is a new ball")),
            {"request_id": est.sequence, "target_id": est.target_id,
             "innovation_m": miss_m, "gate_m": gate_m}), False

    def _same_target(self, old: BallEstimate, new: BallEstimate) -> bool:
        if old.target_id or new.target_id:
            return old.target_id == new.target_id
        return self._gate(old, new)[0]

    def _gate(self, old: BallEstimate, new: BallEstimate) -> tuple[bool, float, float]:
        """Whether ``new`` is within the gate of ``old``'s track, its distance (m), the gate (m).

        ``old`` (the fused estimate) is carried ballistically to ``new``'s stamp; the gate is
        ``gate_m`` plus ``gate_sigmas`` standard deviations of the two positions' variances
        and of ``old``'s velocity's over the gap.
        """
        cfg = self.settings
        dt = (new.stamp_ns - old.stamp_ns) * 1e-9
        predicted = old.release.position_at(dt, cfg.gravity_m_s2)
        var = ((old.position_sigma_m or 0.0) ** 2 + (new.position_sigma_m or 0.0) ** 2
               + (dt * (old.velocity_sigma_m_s or 0.0)) ** 2)
        gate = cfg.gate_m + cfg.gate_sigmas * math.sqrt(var)
        miss = float(np.linalg.norm(np.asarray(new.release.position_m) - predicted))
        return miss <= gate, miss, gate

    def on_joint_state(self, measurement: JointMeasurement) -> None:
        """Keep the newest measured joint state (older stamps are ignored)."""
        with self._lock:
            if self._joints is None or measurement.stamp_ns >= self._joints.stamp_ns:
                self._joints = measurement

    # -- state -------------------------------------------------------------------------------

    @property
    def plan_in_force(self) -> Plan | None:
        with self._lock:
            return self._in_force

    def has_work(self) -> bool:
        """Whether the newest estimate still needs planning."""
        with self._lock:
            return self._newest is not None and (self._newest.sequence != self._planned
                                                 or self._retry)

    def latency_budget_s(self, kind: str) -> float:
        """Time (s) from the start of a ``kind`` solve ("full" or "update") to its plan's start."""
        cfg = self.settings
        if cfg.latency_budget_s > 0:
            return cfg.latency_budget_s
        with self._lock:
            samples = list(self._times[kind]) or list(self._times["full"])
        # A full solve that misses its start costs a second full solve: its budget covers
        # the slow tail (1.5 x p90). An update that misses costs its own time and a re-plan:
        # 1.2 x p90. (1.2 x p50 had a third of the updates miss on a busy machine, measured
        # in-process on a clock 4 x faster than this one: 28 updates sent and 44 re-planned
        # over 9 balls, against 97 and 24; the ball's path is predicted to the splice
        # either way.)
        quantile, factor = (90, 1.5) if kind == "full" else (90, 1.2)
        expected = factor * _percentile(samples, quantile) if samples else 0.5
        return min(max(expected + cfg.latency_margin_s, cfg.min_latency_budget_s),
                   cfg.max_latency_budget_s)

    def warm_up(self) -> str:
        """Solve the paper's case cold, a ball seen 0.1 s later, and one spliced update.

        This primes the warm start and the latency estimates (full solves and updates) with
        representative times; without it the first budget is the 0.5 s bound. Returns a
        line saying what each took.
        """
        from dcnlp_planner.core.paper import paper_request
        planner = self.planner
        # With the settings' spheres (static obstacles): a new ball's plan keeps clear of
        # them, which took a cold solve 110-190 ms at n = 30 against 30-50 ms for the
        # obstacle-free twin whose times had set the budget, so every first plan was late
        # (re-planned after a missed start, its first command 0.3-0.5 s after the release).
        case = replace(paper_request(0.0), obstacles=self.settings.obstacles)
        blocked = ""
        try:
            validate_request(planner.model, planner.config, case)
        except DcnlpError as err:
            # The warm-up's own ball and start (home) are not the cell's: a sphere that
            # blocks them says nothing about the balls to come, and must not stop the node.
            blocked = (f" (the static spheres block the warm-up's own catch, so it ran "
                       f"without them: {err})")
            case = paper_request(0.0)
        # The first solve of a process pays one-time costs (memory, the solver's set-up):
        # it is not a sample of what the next one takes.
        # Cold is cold: not from the solution library, whose plan of the paper's drop took
        # 6 ms where an unmapped ball's solve took 155 ms (in-process, a lob of `dcnlp
        # track`). That sample had put a full plan's budget at 87 ms, so an unmapped ball's
        # first plan was late, and its re-plan started 0.37 s into a 0.44 s window.
        planner.solve(case, warm=False, library=False)
        cold = planner.solve(case, warm=False, library=False)
        later = replace(case, release=case.release.advanced(0.1))
        again = planner.solve(later)
        samples = (cold.solve_time_s, again.solve_time_s)
        if self.free_planner is not None:
            # Full solves run on the twin while no sphere is known: its times are the
            # budget's samples then (its first solve is not one either).
            free = self.free_planner
            # The twin has no slots: the same balls without the spheres.
            bare = replace(case, obstacles=())
            free.solve(bare, warm=False, library=False)
            twin = [free.solve(bare, warm=False, library=False),
                    free.solve(replace(later, obstacles=()))]
            if self._planner_now() is free:
                samples = tuple(t.solve_time_s for t in twin)
            free.reset()
        for seconds in samples:
            self.record_solve_time("full", seconds)
        note = ""
        if again.succeeded:
            dt = 0.05
            spliced = replace(later, release=later.release.advanced(dt),
                              start_state=tuple(state_at(again, dt)))
            guess = shifted_guess(planner.nlp, again, dt)
            # The first update loads (or compiles) the update solver: not a sample either.
            # Counted, it put the update budget at its 0.5 s bound, so no update could
            # splice in before the catch and a ball was caught, or missed, by one plan.
            planner.solve_from_start(spliced, guess, warm=True, update=True)
            began = self.timer()
            update = planner.solve_from_start(spliced, guess, warm=True, update=True)
            self.record_solve_time("update", self.timer() - began)
            note = f", update {update.status} in {update.solve_time_s * 1e3:.0f} ms"
            if self.free_planner is not None:
                # The twin's update solver too, from the main NLP's plan (as a ball's
                # first update is): loaded now, not on a ball's time.
                free = self.free_planner
                guess = shifted_guess(free.nlp, again, dt)
                bare = replace(spliced, obstacles=())
                free.solve_from_start(bare, guess, warm=True, update=True)
                began = self.timer()
                update = free.solve_from_start(bare, guess, warm=True, update=True)
                if self._planner_now() is free:  # its times are the budget's then
                    self.record_solve_time("update", self.timer() - began)
                note += (f", obstacle-free update {update.status} in "
                         f"{update.solve_time_s * 1e3:.0f} ms")
                free.reset()
        # Every plan's schedule (braking, the hold torque) evaluates the arm's inverse
        # dynamics and gravity, compiled on first use: on an empty cache that took the first
        # ball's 0.3 s, and its head start, when it came after the warm-up.
        if cold.usable:
            TorqueStream.of(self._schedule(cold)[1], 0)
        if planner.library is not None and self.settings.head_start:
            # A head start's first run pays one-time costs too (26 ms against 7-8 ms after,
            # measured): more than its 10 ms latency, so the first ball after start-up
            # got a head start that began late.
            # The paper's drop, or the ball 0.1 s later: whichever a map has a row near,
            # around the static spheres as a cell's balls are (a map made around them
            # has no row for the bare drop), else without them.
            drop = next((r for r in (case, later, paper_request(0.0))
                         if planner.library_plan(r) is not None), None)
            if drop is not None:
                # The first run above paid the one-time costs; this one is a sample of
                # what a head start takes here (the head start's latency tracks them).
                began = self.timer()
                head = planner.library_plan(drop)
                TorqueStream.of(self._schedule(head)[1], 0)
                took_s = self.timer() - began
                self.record_solve_time("head_start", took_s)
                note += f", head start {took_s * 1e3:.0f} ms"
        planner.reset()
        spheres = (f" around {len(case.obstacles)} static sphere(s)" if case.obstacles
                   else "")
        return (f"cold solve{spheres} {cold.status} from a {cold.start} start in "
                f"{cold.solve_time_s * 1e3:.0f} ms (J = {cold.cost:.2f}), new ball "
                f"{again.status} in {again.solve_time_s * 1e3:.0f} ms{note}{blocked}")

    def record_solve_time(self, kind: str, seconds: float) -> None:
        """Add a sample to the latency estimate of ``kind`` (e.g. a warm-up solve)."""
        with self._lock:
            self._times[kind].append(float(seconds))

    # -- the loop ------------------------------------------------------------------------------

    def step(self) -> Outcome | None:
        """Plan from the newest estimate once; None when there is nothing new to plan.

        A reported outcome (publish, refuse, keep) names in ``values["absorbed"]`` the range
        of earlier estimates no outcome has reported yet ("a-b"): those a newer one
        superseded, or whose finished plan a newer one made obsolete. So every estimate is
        accounted for, by its own outcome or by a later one's range.
        """
        outcome = self._step_once()
        if outcome is None or outcome.kind == "replan":
            return outcome
        seq = int(outcome.values.get("request_id", -1))
        with self._lock:
            if 0 <= self._unreported < seq:
                outcome.values["absorbed"] = f"{self._unreported}-{seq - 1}"
            self._unreported = max(self._unreported, seq + 1)
        return outcome

    def _step_once(self) -> Outcome | None:
        with self._lock:
            est, target = self._newest, self._target
            if est is None or (est.sequence == self._planned and not self._retry):
                return None
            if est.sequence != self._planned and self._planned >= 0:
                self.stats["skipped"] += max(0, est.sequence - self._planned - 1)
            self._planned, self._retry = est.sequence, False
            if target == self._lost:
                # A ball that was lost or is past its last splice: its estimates (this one
                # and those it superseded since the last report) are counted, not planned.
                if 0 <= self._unreported <= est.sequence:
                    self.stats["dropped"] += est.sequence - self._unreported + 1
                    self._unreported = est.sequence + 1
                return None
            in_force, joints = self._in_force, self._joints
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
        meets, miss = self._still_meets(in_force, est)
        if not meets:
            return None
        values.update(status="kept", mode="update", newest_miss_m=miss)
        return Outcome("keep", "WARN", "kept", (
            f"estimate {est.sequence}: {values['fallback_reason']}; the plan in force still "
            f"meets this estimate's ball (within {miss * 1e3:.1f} mm) and is kept"), values)

    def _splice(self, kind: str, est: BallEstimate) -> int:
        return max(self.clock_ns() + int(self.latency_budget_s(kind) * 1e9), est.stamp_ns)

    def _request(self, est: BallEstimate, start_ns: int, start_state) -> InterceptRequest:
        cfg = self.settings
        ball = est.release.advanced(max(0.0, (start_ns - est.stamp_ns) * 1e-9), cfg.gravity_m_s2)
        return InterceptRequest(ball, cfg.obstacles, tuple(float(v) for v in start_state),
                                cfg.gravity_m_s2)

    def _start_state(self, start_ns: int, in_force: Plan | None, joints: JointMeasurement | None,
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
                return (self._predictor.predict(joints.state, stream, joints.stamp_ns,
                                                start_ns, cfg.gravity_m_s2), "joint_states")
            return planned(start_ns), "plan"
        if fresh and cfg.start_from == "last_plan":
            return np.asarray(joints.state, dtype=float), "joint_states"
        home = np.zeros(6)
        home[0::2] = cfg.home_position
        return home, "home"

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
            with self._lock:
                # Done with this ball: its later estimates are counted, not planned.
                self._lost = target
            return Outcome("keep", "OK", "final", (
                f"estimate {est.sequence}: the catch is {in_force.solution.tf_s - dt:.3f} s "
                "after the next splice time; the plan in force is kept to the end"), values)
        state, source = self._start_state(start_ns, in_force, joints, update=True)
        planner = self._planner_now()
        # Which NLP made it: the replay repeats a plan on the obstacle-free twin if so.
        values["obstacle_slots"] = planner.config.max_obstacles
        try:
            request = self._request(est, start_ns, state)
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
            meets, miss = self._still_meets(in_force, est)
            if meets:
                # No new plan fits any more (the ball leaves the reach right after the
                # catch), but the one in force still catches it: keep it.
                values.update(status="final", newest_miss_m=miss)
                return Outcome("keep", "OK", "final", (
                    f"estimate {est.sequence}: no later catch is possible, and the plan in "
                    f"force still meets this estimate's ball (within {miss * 1e3:.1f} mm); "
                    "kept to the end"), values)
            with self._lock:
                self._lost = target
                self.stats["refused"] += 1
            return Outcome("refuse", "ERROR", "lost", (
                f"estimate {est.sequence}: the ball can no longer be caught ({err}); the plan "
                "in force runs out and brakes to rest"), values)
        except DcnlpError as err:
            values["fallback_reason"] = str(err)
            return None
        self.record_solve_time("update", self.timer() - began)
        with self._lock:
            self._update_failures = 0 if sol.usable else self._update_failures
        if not sol.usable:
            values["fallback_reason"] = (
                f"the update ended {sol.status} after {sol.iterations} iterations "
                f"({sol.nlp_solver}, {sol.solve_time_s * 1e3:.0f} ms): {sol.message}")
            return None
        return self._finish(est, target, sol, start_ns, source, "update", values)

    def _planner_now(self) -> InterceptPlanner:
        """Return the planner of a solve: the obstacle-free twin while no sphere is known."""
        if self.free_planner is not None and not self.settings.obstacles:
            return self.free_planner
        return self.planner

    def _head_start(self, est, target, in_force, joints, values) -> Outcome | str:
        """Start a new ball's arm at once on the nearest mapped plan; else say why not.

        A full solve's budget (50-100 ms at n = 30 here) is time the ball falls while the
        arm waits, and it costs the catch: the paper's drop planned 80 ms late takes J = 58
        where 31 was possible. The nearest mapped plan is at hand in about a millisecond
        and heads for a catch near this ball's. It is published as a provisional plan, and
        this estimate is planned again at once, as an update spliced into it.
        """
        began = self.timer()
        start_ns = max(self.clock_ns() + int(self._head_start_latency_s() * 1e9), est.stamp_ns)
        state, source = self._start_state(start_ns, in_force, joints, update=False)
        try:
            request = self._request(est, start_ns, state)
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
            self.record_solve_time("head_start", self.timer() - began)
            return late
        outcome = self._send_head_start(est, target, sol, start_ns, source, values, began)
        if outcome.kind != "publish":
            return late if self.clock_ns() > start_ns else f"none: {outcome.message}"
        return outcome

    def _send_head_start(self, est, target, sol: Solution, start_ns: int, source: str,
                         values: dict, began: float) -> Outcome:
        """Check a head start and put it in force, or say why not (a "replan" or "refuse").

        Timed as a head start from ``began`` (the ``timer``'s reading). Once it is in force,
        ``est`` is planned again at once, as an update spliced into it.
        """
        self._plan_values(est, sol, start_ns, source, "head_start", 1, values)
        outcome = self._checked(est, target, sol, start_ns, source, "head_start", values,
                                deadline_ns=start_ns)
        self.record_solve_time("head_start", self.timer() - began)
        if outcome.kind == "publish":
            with self._lock:
                self._retry = self._retry or self._newest is est
        return outcome

    def _head_start_latency_s(self) -> float:
        """``head_start_latency_s`` when set, else what head starts take on this machine.

        A head start whose checks end after its start is dropped, so the fixed 10 ms of
        before, on a machine that needed 15, dropped every one (measured on one 3x slower:
        each run's first balls waited for their full solves). 1.5 x the 90th percentile of
        the head starts timed (the warm-up's among them), as the full solve's budget, and
        never less than MIN_HEAD_START_LATENCY_S.
        """
        if self.settings.head_start_latency_s > 0:
            return self.settings.head_start_latency_s
        with self._lock:
            samples = list(self._times["head_start"])
        need = 1.5 * _percentile(samples, 90) if samples else 0.0
        return max(MIN_HEAD_START_LATENCY_S, need)

    def _full(self, est, target, in_force, joints, values, tracking: bool) -> Outcome:
        # Only a ball already in flight by the time a full plan could start needs it: one
        # announced far enough ahead gets its full plan in time.
        if (not tracking and self.settings.head_start and self.planner.library is not None
                and self._splice("full", est) > est.stamp_ns):
            started = self._head_start(est, target, in_force, joints, dict(values))
            if isinstance(started, Outcome):
                return started
            if started == HEAD_START_LATE and self.settings.head_start_latency_s <= 0:
                with self._lock:
                    self._head_starts_late += 1
                    again = self._head_starts_late < MAX_HEAD_START_ATTEMPTS
                    self._retry = self._retry or (again and self._newest is est)
                if again:
                    # Another head start, with the latency this one's time lengthened,
                    # is a few milliseconds away; a full solve starts 0.1-0.5 s later.
                    return Outcome("replan", "DEBUG", "late", (
                        f"estimate {est.sequence}: its head start ended after its start "
                        "time; trying again with a longer head-start latency"), values)
            # Said in the full plan's diagnostic: why this ball waited for it.
            values["head_start"] = started
        began = self.timer()
        start_ns = self._splice("full", est)
        # Still the same ball: splice into the plan in force even when start_from is home.
        # The newest measurement: a failed update before this can have made the step's
        # one too old to use.
        with self._lock:
            joints = self._joints if self._joints is not None else joints
        state, source = self._start_state(start_ns, in_force, joints, update=tracking)
        values.update(mode="full", start_delay_s=(start_ns - est.stamp_ns) * 1e-9)
        planner = self._planner_now()
        values["obstacle_slots"] = planner.config.max_obstacles
        try:
            request = self._request(est, start_ns, state)
            # The fast path only. The global strategy (core/strategy.py) was tried here for
            # balls announced ahead with obstacles; its second or two per ball made later
            # plans start late in the sample recordings (3 of 11 releases refused), so the
            # node does not use it yet.
            sol = planner.solve(request)
            values["strategy"] = "fast"
            if sol.start == "cold" and planner.library is not None:
                # Why the map did not start it: a cell's engineer sees at once that, say,
                # the measured home posture is off the map's.
                values["library"] = planner.library_why_not(request) or "fell back cold"
        except UnreachableTargetError:
            if tracking:
                return self._keep_unreachable_fallback(est, in_force, values)
            values["status"] = "rejected"
            never = self._never_reachable(est)
            with self._lock:
                self.stats["refused"] += 1
                self._never = self._never + 1 if never else 0
                if self._never >= MAX_NEVER_REACHABLE:
                    # Its path misses the reach even from now: a tracker's next estimates
                    # of it (100 a second) would each be refused with an ERROR.
                    self._lost = target
                # Nothing is learned from a refusal, so forget the slowest sample: a run of
                # refusals walks the budget back toward typical solves instead of freezing
                # it at a slow one's.
                samples = self._times["full"]
                if len(samples) > 1:
                    samples.remove(max(samples))
            if self._lost == target:
                return Outcome("refuse", "ERROR", "rejected", (
                    f"release {est.sequence} rejected: the ball's path never comes within the "
                    f"arm's reach ({MAX_NEVER_REACHABLE} estimates in a row); its later "
                    "estimates are counted, not planned"), values)
            return Outcome("refuse", "ERROR", "rejected", (
                f"release {est.sequence} rejected: the ball is out of the arm's reach by the "
                f"time a plan can start ({values['start_delay_s']:.3f} s after its estimate), "
                "or never within it"), values)
        except DcnlpError as err:
            values["status"] = "rejected"
            self._count("refused")
            return Outcome("refuse", "ERROR", "rejected",
                           f"release {est.sequence} rejected: {err}", values)
        self.record_solve_time("full", self.timer() - began)
        return self._finish(est, target, sol, start_ns, source, "full", values)

    def _keep_unreachable_fallback(self, est, in_force: Plan, values) -> Outcome:
        """Keep the plan in force when a failed update's full solve cannot start in time.

        Refusing the ball would leave the arm on the same plan anyway, and the next
        estimate's update (milliseconds) may still succeed where this one failed; a full
        solve's budget (0.1-0.5 s) is what made this one too late. Said at ERROR when the
        plan in force misses this estimate's ball, else at WARN.
        """
        meets, miss = self._still_meets(in_force, est)
        values.update(status="kept", mode="update", newest_miss_m=miss)
        return Outcome("keep", "WARN" if meets else "ERROR", "kept", (
            f"estimate {est.sequence}: {values.get('fallback_reason', 'the update failed')}; "
            f"a full solve could not start ({values['start_delay_s']:.3f} s after the "
            "estimate) before the ball leaves the reach, so the plan in force stays "
            f"({'meeting' if meets else 'missing'} this estimate's ball by "
            f"{miss * 1e3:.1f} mm) and the next estimate tries an update again"), values)

    def _never_reachable(self, est: BallEstimate) -> bool:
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
            self.stats[key] += 1

    def _finish(self, est, target, sol: Solution, start_ns: int, source: str, mode: str,
                values: dict) -> Outcome:
        """Check a finished plan and decide: publish, re-plan at once, or refuse."""
        cfg = self.settings
        with self._lock:
            attempts = self._attempts = self._attempts + 1 if mode == "full" else 1
        self._plan_values(est, sol, start_ns, source, mode, attempts, values)
        # "iterated" comes from updates only (real-time iterations, checked open loop).
        if not sol.usable:
            self._count("refused")
            return Outcome("refuse", "ERROR", sol.status,
                           f"release {est.sequence} failed: {sol.message}", values)
        late_ms = (self.clock_ns() - start_ns) * 1e-6
        if late_ms > 0:
            if mode == "full":
                started = self._late_head_start(est, target, sol, start_ns, source, late_ms,
                                                values)
                if started is not None:
                    return started
            return self._late(est, mode, late_ms, attempts, values)
        with self._lock:
            newest = self._newest
        if newest is not None and newest.sequence != est.sequence:
            # A newer estimate came in while solving: keep the plan if it still catches the
            # ball that estimate predicts, else plan again from it right away. "Catches"
            # allows for that estimate's own uncertainty at the catch time; and a first
            # plan for a ball is published while within the identity gate, because the
            # updates that follow refine it in a few milliseconds each.
            miss, sigma = self._miss(sol, start_ns, newest)
            values["newest_miss_m"] = miss
            tolerance = self._meet_tolerance_m(sigma)
            with self._lock:
                first = self._in_force is None or self._in_force.target != target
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
        return self._checked(est, target, sol, start_ns, source, mode, values)

    @staticmethod
    def _plan_values(est, sol: Solution, start_ns: int, source: str, mode: str,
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

    def _late_head_start(self, est, target, sol: Solution, start_ns: int, source: str,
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
            in_force = self._in_force
        rates = np.abs(np.asarray(sol.request.start_state, dtype=float)[1::2])
        if ((in_force is not None and in_force.target == target)
                or not float(rates.max()) <= RETIME_MAX_RATE_RAD_S):
            return None
        began = self.timer()
        new_start = max(self.clock_ns() + int(self._head_start_latency_s() * 1e9),
                        est.stamp_ns)
        miss, _ = self._miss(sol, new_start, est)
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
        outcome = self._send_head_start(est, target, sol, new_start, source, values, began)
        return outcome if outcome.kind == "publish" else None

    def _late(self, est, mode: str, late_ms: float, attempts: int, values: dict) -> Outcome:
        retry = mode == "update" or attempts < MAX_PLAN_ATTEMPTS
        if retry:
            with self._lock:
                self._retry = self._retry or self._newest is est
            self._count("replanned")
            return Outcome("replan", "WARN", "late", (
                f"estimate {est.sequence}: plan ready {late_ms:.1f} ms after its start time; "
                "re-planning from a later start"), values)
        self._count("refused")
        values["status"] = "deadline_missed"
        return Outcome("refuse", "ERROR", "deadline_missed", (
            f"release {est.sequence}: no plan was ready before its start time in "
            f"{MAX_PLAN_ATTEMPTS} attempts; nothing sent (raise latency_margin_s or "
            "latency_budget_s)"), values)

    def _still_meets(self, plan: Plan, est: BallEstimate) -> tuple[bool, float]:
        """Whether ``plan`` meets ``est``'s ball (the tolerance plus its sigmas); the miss (m)."""
        miss, sigma = self._miss(plan.solution, plan.start_ns, est)
        return miss <= self._meet_tolerance_m(sigma), miss

    def _meet_tolerance_m(self, sigma_m: float) -> float:
        """How far (m) a plan may miss an estimate's ball whose catch-time sigma is given."""
        cfg = self.settings
        return cfg.max_intercept_error_m + cfg.gate_sigmas * sigma_m

    def _miss(self, sol: Solution, start_ns: int, est: BallEstimate) -> tuple[float, float]:
        """Return the plan's miss (m) of where ``est`` puts the ball at the catch, and its sigma.

        The standard deviation (m) of that prediction comes from ``est``'s covariance.
        """
        catch_ns = start_ns + int(round(sol.tf_s * 1e9))
        ahead_s = (catch_ns - est.stamp_ns) * 1e-9
        ball = est.release.position_at(ahead_s, self.settings.gravity_m_s2)
        sigma = math.hypot(est.position_sigma_m or 0.0,
                           ahead_s * (est.velocity_sigma_m_s or 0.0))
        return float(np.linalg.norm(self.planner.model.end_effector(sol.q[-1]) - ball)), sigma

    def _schedule(self, sol: Solution) -> tuple[BrakingPhase | None, CommandSchedule]:
        """Return ``sol``'s braking phase (None when braking is off) and command schedule."""
        cfg, model = self.settings, self.planner.model
        brake = None
        if cfg.braking_enabled:
            brake = braking_phase(model, sol.q[-1], sol.qd[-1], cfg.braking_duration_s,
                                  cfg.braking_segments, cfg.gravity_m_s2)
        return brake, command_schedule(model, sol, cfg.hold_mode, brake)

    def _checked(self, est, target, sol, start_ns, source, mode, values,
                 deadline_ns: int | None = None) -> Outcome:
        """Braking, the command schedule and the limits; then the plan is in force.

        With ``deadline_ns``, a plan whose checks end after it is not put in force (a
        "replan" outcome): a head start must begin on time or not at all.
        """
        brake, schedule = self._schedule(sol)
        if not (np.all(np.isfinite(schedule.torques)) and np.all(np.isfinite(schedule.hold))):
            self._count("refused")
            values["status"] = "failed"
            return Outcome("refuse", "ERROR", "failed", f"release {est.sequence}: non-finite "
                           "torques, nothing sent", values)
        broken = limit_violation(schedule, sol, self.planner.config.torque_limit_nm,
                                 self.planner.config.velocity_limit_rad_s, brake)
        if broken is not None:
            self._count("refused")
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
            same_ball = self._in_force is not None and self._in_force.target == target
            self._stream = (self._stream.replaced_from(schedule, start_ns,
                                                       self.clock_ns() - 1_000_000_000)
                            if same_ball and self._stream is not None
                            else TorqueStream.of(schedule, start_ns))
            self._in_force = plan
            self._attempts = 0
            self.stats["published"] += 1
            self.stats[{"full": "full", "update": "updates"}.get(mode, "head_starts")] += 1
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


def _percentile(samples, q: float) -> float:
    """``np.percentile(samples, q)`` (linear), in plain Python.

    Every update asks for its budget: numpy's took 0.2-0.3 ms of it for a few dozen samples.
    """
    ordered = sorted(samples)
    pos = (len(ordered) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return float(ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo))


def absorbed_ids(values) -> range:
    """Estimate numbers named by a diagnostic's ``absorbed`` value ("a-b"); empty if none."""
    text = values.get("absorbed")
    if not text:
        return range(0)
    first, last = (int(v) for v in text.split("-"))
    return range(first, last + 1)


def fuse(history, window_s: float, gravity_m_s2: float) -> BallEstimate:
    """Return the newest estimate of ``history`` refined by a fit of the ball's flight.

    A ballistic path ``p(t) = p0 + v0 t + g t^2 / 2`` (gravity known) is fitted by weighted
    least squares to the estimates within ``window_s`` of the newest: to their positions,
    weighted by their position variance, and, when every one of them carries both
    variances, to their velocities too, weighted by their velocity variance. Position,
    velocity and their standard deviations at the newest stamp come from the fit. Fewer
    than 3 estimates, a span under 20 ms, or ``window_s`` 0 leave the newest estimate as it
    is. Trackers that already filter (their estimates are correlated) should set the
    window to 0. ``history`` is in stamp order, as :class:`BallTrack` keeps it.

    Why the velocities: a fit of positions alone knows the velocity only from the span.
    Over a ball's first 20-30 ms (2 mm noise) that is 0.1-0.15 m/s of uncertainty, 5-7 x a
    tracker's own velocity's, and a ball's first plans came from it: measured in-process,
    an early fused velocity 0.25 m/s off sent the first update 1 m wide of the ball.
    """
    track = BallTrack(max(len(history), 1))
    for est in history:
        track.append(est)
    return track.fused(window_s, gravity_m_s2)


class BallTrack:
    """One ball's raw estimates as arrays, for :func:`fuse` at every new estimate.

    The fit runs in the subscription callback of every estimate (the executor's thread,
    holding the GIL the solver's Python needs). Gathered from the estimate objects and
    solved by lstsq, it took 0.40 ms at 50 estimates; from these rows, in closed form,
    0.20 ms (measured in one process). The stamps are kept apart, as int64 ns: a float
    loses 256 ns at today's stamps.
    """

    def __init__(self, capacity: int = 500) -> None:
        self.capacity = capacity
        # Twice the capacity: the oldest half is dropped in one copy when full.
        self._stamps = np.zeros(2 * capacity, dtype=np.int64)
        self._rows = np.zeros((2 * capacity, 8))
        self._n = 0
        self._newest: BallEstimate | None = None

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    def clear(self) -> None:
        self._n, self._newest = 0, None

    def append(self, est: BallEstimate) -> None:
        if self._n == 2 * self.capacity:
            keep = self.capacity
            self._stamps[:keep] = self._stamps[self._n - keep:self._n]
            self._rows[:keep] = self._rows[self._n - keep:self._n]
            self._n = keep
        k = self._n
        self._stamps[k] = est.stamp_ns
        self._rows[k, 0:3] = est.release.position_m
        self._rows[k, 3:6] = est.release.velocity_m_s
        self._rows[k, 6] = math.nan if est.position_sigma_m is None else est.position_sigma_m
        self._rows[k, 7] = est.velocity_sigma_m_s or math.nan
        self._n += 1
        self._newest = est

    def fused(self, window_s: float, gravity_m_s2: float) -> BallEstimate:
        """Return the newest estimate refined by the fit of :func:`fuse`."""
        newest = self._newest
        if newest is None:
            raise ValueError("fused() of an empty BallTrack: append an estimate first")
        if window_s <= 0:
            return newest
        lo = max(0, self._n - self.capacity)
        stamps = self._stamps[lo:self._n]
        # The window from the newest back (the stamps ascend: older ones are "stale").
        first = int(np.searchsorted(stamps, newest.stamp_ns - window_s * 1e9, side="left"))
        stamps, rows = stamps[first:], self._rows[lo + first:self._n]
        if len(stamps) < 3 or (newest.stamp_ns - int(stamps[0])) * 1e-9 < 0.02:
            return newest
        t = (stamps - newest.stamp_ns) * 1e-9
        sigma, vsigma = rows[:, 6], rows[:, 7]
        known = not np.isnan(sigma).any()
        # Weights 1/variance; without every position variance, equal weights and no sigma.
        w = 1.0 / sigma ** 2 if known else np.ones_like(t)
        # The weighted least squares of p(t) - g t^2 / 2 = p0 + v0 t, as the 2 x 2 normal
        # equations the three axes share, summed and solved in closed form: each numpy
        # call on a few dozen numbers costs what its arithmetic does a hundred times.
        wt = w * t
        wtt = wt * t
        a, b, d = float(w.sum()), float(wt.sum()), float(wtt.sum())
        p = rows[:, 0:3]
        r0, r1 = w @ p, wt @ p
        r0[2] += 0.5 * gravity_m_s2 * d
        r1[2] += 0.5 * gravity_m_s2 * float(wtt @ t)
        if known and not np.isnan(vsigma).any():
            # Each velocity is v0 + g t: a row [0, 1] per estimate, weighted by its variance.
            u = 1.0 / vsigma ** 2
            d += float(u.sum())
            r1 += u @ rows[:, 3:6]
            r1[2] += gravity_m_s2 * float(u @ t)
        det = a * d - b * b
        position, velocity = (d * r0 - b * r1) / det, (a * r1 - b * r0) / det
        pos_sigma = vel_sigma = None
        if known:
            pos_sigma, vel_sigma = math.sqrt(d / det), math.sqrt(a / det)
        return replace(newest, release=TargetRelease(tuple(position.tolist()),
                                                     tuple(velocity.tolist())),
                       position_sigma_m=pos_sigma, velocity_sigma_m_s=vel_sigma)
