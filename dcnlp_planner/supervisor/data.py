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

"""The data that crosses the supervisor's parts and its callers, and the shared constants.

Estimates and joint measurements in, plans and outcomes out; times in ns on the caller's
clock (the estimates' stamps), distances in m, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import re

from dcnlp_planner.core.execution import BrakingPhase, CommandSchedule
from dcnlp_planner.core.problem import InterceptRequest, Sphere, TargetRelease
from dcnlp_planner.core.solver import Solution

#: A new ball's first plan that misses a newer estimate's ball by more than the gate is
#: sent provisional up to this miss (m), about a head start's (the library's 0.3 m): the
#: updates that follow converge from there. Beyond it, it is re-planned.
PROVISIONAL_MAX_MISS_M = 0.3


#: How the diagnostic of a published plan begins (see :meth:`PlanInForce.put`'s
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
    #: The feedback hold's gains (``hold_mode`` "feedback"): N m per rad, N m per rad/s.
    hold_kp: float = 40.0
    hold_kd: float = 10.0
    braking_enabled: bool = True
    #: With a solution library: a new ball's arm starts at once on the nearest mapped plan,
    #: and the ball's own plan is spliced into it (CatchSupervisor._head_start).
    head_start: bool = True
    #: Time (s) from a new ball's estimate to its head start's first command; 0: what head
    #: starts take on this machine, at least MIN_HEAD_START_LATENCY_S.
    head_start_latency_s: float = 0.0
    braking_duration_s: float = 0.4
    braking_segments: int = 20
    #: How a catch ends (:data:`~dcnlp_planner.core.problem.CATCH_MODES`): "soft" plans the
    #: stop after it (``stop_time_s``) carrying the ball, always; "intercept" brakes after
    #: it (``braking_duration_s``) when ``braking_enabled``. With a stop planner both are
    #: planned around the spheres (:mod:`dcnlp_planner.core.stop`).
    catch_mode: str = "intercept"
    stop_time_s: float = 0.6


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
    #: The estimate planned is to be planned again at once (a head start went in force, to
    #: be refined by an update; a plan was late): the supervisor's step says so.
    again: bool = False


def request_for(est: BallEstimate, start_ns: int, start_state,
                settings: SupervisorSettings) -> InterceptRequest:
    """Return the planning request of ``est``'s ball for a plan that starts at ``start_ns``."""
    ball = est.release.advanced(max(0.0, (start_ns - est.stamp_ns) * 1e-9),
                                settings.gravity_m_s2)
    return InterceptRequest(ball, settings.obstacles, tuple(float(v) for v in start_state),
                            settings.gravity_m_s2)


def absorbed_ids(values) -> range:
    """Estimate numbers named by a diagnostic's ``absorbed`` value ("a-b"); empty if none."""
    text = values.get("absorbed")
    if not text:
        return range(0)
    first, last = (int(v) for v in text.split("-"))
    return range(first, last + 1)
