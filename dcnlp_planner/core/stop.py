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

"""What follows a catch: the stop phase, planned as an NLP of its own.

A soft catch ends with the end effector moving with the ball; the arm, now carrying it (a
point mass at the end effector), must come to rest, within its limits and clear of every
sphere, and be held there by its last command. An intercept ends moving too, and its
braking must keep clear of the spheres as well. Both are the same problem: the *stop* NLP,
an :class:`~dcnlp_planner.core.nlp.InterceptNlp` whose last node is at rest
(``terminal="rest"``), over a fixed duration, from the catch's last state, with the
least energy (J of eq. 16 over the stop). Its transcription, obstacle rows and solvers are
the catch's own, so it is checked open loop like every plan.

The approach and the stop are solved one after the other: the approach's least-energy
catch, then the least-energy stop from the state it ends in. A catch with the velocity
matched leaves a three-joint arm no freedom at t_f but t_f itself (position and velocity
fix every joint angle and rate), so a joint solve could only move t_f.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math

import numpy as np

from dcnlp_planner.core.execution import BrakingPhase
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import (CATCH_MODES, DEFAULT_CATCH_RATE_LIMIT_RAD_S,
                                        InterceptRequest, PlannerConfig,
                                        TargetRelease)
from dcnlp_planner.core.solver import InterceptPlanner, rank, Solution
from dcnlp_planner.errors import ConfigurationError

#: A tennis ball's mass (kg; the ITF's 56.0-59.4 g).
TENNIS_BALL_KG = 0.057
#: A tennis ball's radius (m).
TENNIS_BALL_RADIUS_M = 0.0335
#: The radius (m) of the arm's links, as the simulated cell builds them.
LINK_RADIUS_M = 0.03
#: What a carried ball keeps from links 1 and 2 beyond touching them (m).
SELF_MARGIN_M = 0.02
#: What the links keep from the ball in flight beyond touching it (m).
BALL_MARGIN_M = 0.01
#: A stop's IPOPT iterations and CPU time (s) at most. Cold from the shipped map's 171
#: catches, stops converged in 38 iterations at the 90th percentile (18 ms median, 66 ms
#: p90), and as many converged with 200 iterations as with 40; one that does not is
#: infeasible in the common case (a catch whose elbow spins too fast to stop short of its
#: fold), and IPOPT's 200 iterations then held the node's solver 370 ms, measured, while
#: the plan in force drifted uncorrected. A margin for a loaded machine's CPU time.
STOP_MAX_ITER, STOP_MAX_CPU_S = 60, 0.15


@dataclass(frozen=True)
class CatchSettings:
    """How a catch ends: its mode, the speed match, the ball carried, the stop phase.

    ``mode``: "soft" (the end effector moves with the ball at the catch, within
    ``catch_speed_m_s``, then carries it, ``ball_mass_kg``, to rest within
    ``stop_time_s``) or "intercept" (the paper's: position only, then braking to rest
    within ``braking_s`` carrying nothing). ``stop_segments``: segments of the stop NLP.
    """

    mode: str = "soft"
    catch_speed_m_s: float = 0.2
    ball_mass_kg: float = TENNIS_BALL_KG
    stop_time_s: float = 0.6
    braking_s: float = 0.4
    stop_segments: int = 20
    #: The largest force (N) the stop may ask of the gripper that holds the ball: 80 % of
    #: the simulated cell's 10 N, for what the capture itself adds.
    grip_force_n: float = 8.0
    #: The carried ball's radius (m): the stop keeps it this, the links' radius and a
    #: margin off links 1 and 2 (:attr:`self_clearance_m`).
    ball_radius_m: float = TENNIS_BALL_RADIUS_M
    #: A soft catch's largest joint rate at the catch (rad/s) when its first plan's stop
    #: fails: the catch is planned again within it (:attr:`PlannerConfig.
    #: catch_rate_limit_rad_s`, :func:`plan_catch`).
    catch_rate_limit_rad_s: float = DEFAULT_CATCH_RATE_LIMIT_RAD_S

    def __post_init__(self) -> None:
        if self.mode not in CATCH_MODES:
            raise ConfigurationError(f"catch mode must be one of {CATCH_MODES}, got "
                                     f"{self.mode!r}")
        for name in ("catch_speed_m_s", "ball_mass_kg", "stop_time_s", "braking_s",
                     "grip_force_n", "ball_radius_m", "catch_rate_limit_rad_s"):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not math.isfinite(value) or value < 0):
                raise ConfigurationError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("stop_time_s", "braking_s", "grip_force_n", "catch_rate_limit_rad_s"):
            if not getattr(self, name) > 0:
                raise ConfigurationError(f"{name} must be positive, got "
                                         f"{getattr(self, name)!r}")
        if (isinstance(self.stop_segments, bool) or not isinstance(self.stop_segments, int)
                or not 2 <= self.stop_segments <= 400):
            raise ConfigurationError(f"stop_segments must be an integer in [2, 400], got "
                                     f"{self.stop_segments!r}")

    @property
    def terminal(self) -> str:
        """Return what the approach NLP's last node meets: one of the problem's TERMINALS."""
        return "soft" if self.mode == "soft" else "intercept"

    @property
    def duration_s(self) -> float:
        """How long the stop after the catch takes (s)."""
        return self.stop_time_s if self.mode == "soft" else self.braking_s

    @property
    def payload_kg(self) -> float:
        """What the arm carries during the stop (kg): the ball, after a soft catch."""
        return self.ball_mass_kg if self.mode == "soft" else 0.0

    @property
    def self_clearance_m(self) -> float | None:
        """How far (m) the stop keeps the end effector from links 1 and 2; None: no ball."""
        if not self.payload_kg:
            return None
        return self.ball_radius_m + LINK_RADIUS_M + SELF_MARGIN_M

    @property
    def ball_clearance_m(self) -> float:
        """How far (m) a soft approach keeps the links from the ball in flight."""
        return ball_clearance_of(self.ball_radius_m)

    def approach_config(self, config: PlannerConfig) -> PlannerConfig:
        """Return ``config`` with this mode's terminal, speed bound and ball clearance."""
        return replace(config, terminal=self.terminal, catch_speed_m_s=self.catch_speed_m_s,
                       ball_clearance_m=self.ball_clearance_m)


def ball_clearance_of(ball_radius_m: float) -> float:
    """Return how far (m) the links keep from a ball of ``ball_radius_m`` in flight."""
    return ball_radius_m + LINK_RADIUS_M + BALL_MARGIN_M


class StopPlanner:
    """Plans the stop after catches of one approach NLP (its spheres, limits and solvers).

    ``config``: the approach's configuration (the stop takes its collision model, obstacle
    slots, clearance, limits and solver choice); ``model``: the arm without the ball.
    """

    def __init__(self, config: PlannerConfig, model: ArmModel, settings: CatchSettings) -> None:
        self.settings = settings
        self.arm = model
        self.model = ArmModel(replace(model.params, payload_kg=settings.payload_kg),
                              model.formulation)
        self.planner = InterceptPlanner(self.stop_config(config), self.model)

    def stop_config(self, config: PlannerConfig,
                    duration_s: float | None = None) -> PlannerConfig:
        """Return the stop NLP's configuration after an approach configured by ``config``.

        ``duration_s``: how long the stop takes (s; default: the settings').
        """
        duration = self.settings.duration_s if duration_s is None else duration_s
        return replace(config, segments=self.settings.stop_segments, terminal="rest",
                       max_iter=min(config.max_iter, STOP_MAX_ITER),
                       warm_max_iter=min(config.warm_max_iter, STOP_MAX_ITER),
                       max_cpu_time_s=min(config.max_cpu_time_s, STOP_MAX_CPU_S),
                       tf_min_s=min(config.tf_min_s, 0.5 * duration), tf_max_s=duration,
                       grip_force_n=(self.settings.grip_force_n if self.settings.payload_kg
                                     else None),
                       self_clearance_m=self.settings.self_clearance_m)

    def request(self, catch: Solution) -> InterceptRequest:
        """Return the stop's request: from ``catch``'s last state, around its spheres."""
        state = np.empty(6)
        state[0::2], state[1::2] = catch.q[-1], catch.qd[-1]
        req = catch.request
        return InterceptRequest(TargetRelease(req.release.position_m), req.obstacles,
                                tuple(float(v) for v in state), req.gravity_m_s2)

    def plan(self, catch: Solution, config: PlannerConfig, previous: Solution | None = None,
             duration_s: float | None = None, cold: bool = True) -> Solution:
        """Plan the stop after ``catch``, from ``previous`` (a stop of a catch near it) if given.

        ``config``: the approach's configuration now (its clearance and limits may change
        between requests); ``duration_s``: the stop's (s; default: the settings'). From
        ``previous`` the stop is an update (Newton steps or fatrop, checked by the
        fixed-step RK4), and a full solve where that fails (unless not ``cold``: an update
        spliced into a flight has no time for one, 20-80 ms measured); without one, a full
        solve from the cold guess.
        """
        self.planner.config = self.stop_config(config, duration_s)
        request = self.request(catch)
        if (previous is not None and previous.segments == self.settings.stop_segments
                and abs(previous.tf_s - self.planner.config.tf_max_s) < 1e-12):
            sol = self.planner.solve_from_start(request, previous.warm_start, warm=True,
                                                update=True)
            if sol.usable or not cold:
                return sol
        return self.planner.solve(request, warm=False, library=False)


def braking_of(stop: Solution, model: ArmModel) -> BrakingPhase:
    """Return the stop plan ``stop`` as the braking phase that follows its catch.

    ``model``: the stop's (the arm carrying what it caught); the accelerations at the nodes
    are its forward dynamics under each segment's held torque.
    """
    tau_at_nodes = np.vstack([stop.tau, stop.tau[-1:]])
    x = np.empty((len(stop.t_s), 6))
    x[:, 0::2], x[:, 1::2] = stop.q, stop.qd
    (xdot,) = model.evaluate("forward_dynamics", x.T, tau_at_nodes.T, stop.request.gravity_m_s2)
    return BrakingPhase(stop.t_s, stop.q, stop.qd, xdot.T[:, 1::2], stop.tau, stop)


@dataclass(frozen=True)
class CatchPlan:
    """A whole catch: the approach to the ball, then (after a soft catch) the stop.

    Its status is the approach's until that is solved, then the stop's: a plan whose stop
    fails its own checks is not "solved" (its message says why: "no clear way to stop after
    the catch"). J is the sum of both phases' (eq. 16 over each).
    """

    mode: str
    approach: Solution
    stop: Solution | None = None
    #: Where the stop failed: the shortest of a few longer stops (s) that one is found for
    #: (None: none tried, or none found).
    stop_needs_s: float | None = None

    @property
    def status(self) -> str:
        if not self.approach.succeeded or self.stop is None:
            return self.approach.status
        return self.stop.status

    @property
    def succeeded(self) -> bool:
        """Solved: both phases converged and passed their open-loop checks."""
        return self.status == "solved"

    @property
    def converged(self) -> bool:
        return self.approach.converged and (self.stop is None or self.stop.converged)

    @property
    def message(self) -> str:
        if not self.approach.succeeded or self.stop is None:
            return self.approach.message
        if self.stop.succeeded:
            return (f"{self.approach.message}; then to rest in {self.stop.tf_s:.3f} s with "
                    f"J = {self.stop.cost:.4f}")
        needs = ("" if self.stop_needs_s is None else
                 f"; a stop of {self.stop_needs_s:.2f} s brings the arm and the ball to rest "
                 "within the limits: raise stop_time_s (--stop-time)")
        if self.stop.converged:
            return f"the stop after the catch is not usable: {self.stop.message}{needs}"
        return f"no clear way to stop after the catch: {self.stop.message}{needs}"

    @property
    def cost(self) -> float:
        """J of the whole catch (eq. 16 over the approach, then over the stop)."""
        return self.approach.cost + (self.stop.cost if self.stop is not None else 0.0)

    def clearance(self, model: ArmModel | None = None) -> tuple[float, str | None]:
        """Return the least distance (m) from any sphere over every phase, and that phase.

        The phases: "approach", "stop" and "hold" (the stop's last posture, where the arm is
        held by its last command). Without spheres: inf and None.
        """
        phases = [("approach", self.approach.min_clearance_m)]
        if self.stop is not None:
            phases.append(("stop", self.stop.min_clearance_m))
            if model is not None and self.stop.request.obstacles:
                from dcnlp_planner.core.problem import arm_clearances
                held = arm_clearances(model, self.stop.q[-1], self.stop.request.obstacles,
                                      self.stop.collision)
                phases.append(("hold", float(np.min(held))))
        value, phase = min(((v, p) for p, v in phases), key=lambda vp: vp[0])
        return (value, phase) if math.isfinite(value) else (math.inf, None)

    def to_dict(self, model: ArmModel | None = None) -> dict:
        """``solve --json``'s document: the approach's keys, then the catch's."""
        doc = self.approach.to_dict()
        least, phase = self.clearance(model)
        doc.update({
            "status": self.status, "message": self.message, "catch_mode": self.mode,
            "cost": self.cost, "cost_approach": self.approach.cost,
            "cost_stop": self.stop.cost if self.stop is not None else 0.0,
            "catch_relative_speed_m_s": _finite(self.approach.catch_relative_speed_m_s),
            "executed_relative_speed_m_s": _finite(
                self.approach.executed_relative_speed_m_s),
            "min_clearance_m": _finite(least), "min_clearance_phase": phase,
            "stop": None if self.stop is None else {
                "status": self.stop.status, "message": self.stop.message,
                "tf": self.stop.tf_s, "cost": self.stop.cost, "t": self.stop.t_s.tolist(),
                "q": self.stop.q.tolist(), "qd": self.stop.qd.tolist(),
                "tau": self.stop.tau.tolist(),
                "end_rate_rad_s": _finite(self.stop.intercept_error_m),
                "min_clearance_m": _finite(self.stop.min_clearance_m),
                "nlp_solver": self.stop.nlp_solver, "solve_time_s": self.stop.solve_time_s},
        })
        return doc


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def plan_catch(planner: InterceptPlanner, approach: Solution, settings: CatchSettings,
               stops: StopPlanner | None, others=()) -> CatchPlan:
    """Return ``approach`` as a whole catch: with its stop planned by ``stops`` when soft.

    ``others``: more approaches to the same ball (a strategy's candidates); the whole
    catch kept is the best (solved first, then the least J of approach and stop): the least
    energy approach may end where no stop keeps clear of a sphere, while another one's does.
    """
    if settings.mode != "soft" or stops is None:
        return CatchPlan(settings.mode, approach)
    wholes = []
    for sol in sorted({id(s): s for s in (approach, *others)}.values(),
                      key=lambda s: (rank(s), s.cost)):
        if not sol.succeeded:
            continue
        whole = CatchPlan(settings.mode, sol, stops.plan(sol, planner.config))
        wholes.append(whole)
        if whole.succeeded and sol is approach:
            break  # the best approach stops clear: the usual case, one stop planned
    if not wholes:
        return CatchPlan(settings.mode, approach)
    solved = [w for w in wholes if w.succeeded]
    if not solved:
        # No stop after any: a catch whose joints spin too fast to stop is planned again
        # with its rates bounded, as the node does (PlanDecisions._bounded_catch).
        best = wholes[0].approach
        limit = settings.catch_rate_limit_rad_s
        if float(np.max(np.abs(best.qd[-1]))) > limit:
            bounded = planner.solve_from_start(best.request, best.warm_start, warm=True,
                                               fallback=False, catch_rate_rad_s=limit)
            if bounded.succeeded:
                whole = CatchPlan(settings.mode, bounded, stops.plan(bounded, planner.config))
                if whole.succeeded:
                    return whole
        return replace(wholes[0], stop_needs_s=stop_time_needed(
            stops, wholes[0].approach, planner.config))
    return min(solved, key=lambda w: w.cost)


#: The longer stops :func:`stop_time_needed` tries: the settings' duration times this
#: factor, again and again, up to STOP_TIME_MAX_S.
STOP_TIME_FACTOR, STOP_TIME_MAX_S = 1.5, 3.0


def stop_time_needed(stops: StopPlanner, approach: Solution,
                     config: PlannerConfig) -> float | None:
    """Return the shortest of a few longer stops (s) planned after ``approach``, or None.

    What a user asks of a stop that fails: how long it would need, within the limits and
    clear of the spheres (``stop_time_s`` times :data:`STOP_TIME_FACTOR`, again and again,
    up to :data:`STOP_TIME_MAX_S`).
    """
    duration = stops.settings.duration_s * STOP_TIME_FACTOR
    while duration <= STOP_TIME_MAX_S:
        if stops.plan(approach, config, duration_s=duration).succeeded:
            return duration
        duration *= STOP_TIME_FACTOR
    return None
