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


"""Balls thrown at the arm: documented, seeded distributions, each throw labelled catchable.

Distributions (:data:`DISTRIBUTIONS`):

* ``lobs``: tossed to a catcher. Each leaves 1.3-1.9 m out (within 0.8 rad of the x axis),
  0.3 m below to 0.3 m above the shoulder, at 2-3.2 m/s upward and up to 0.8 m/s toward
  the arm: 0.4-1 s in the air inside the reach.
* ``mixed`` (the default): lobs, and one throw in four ``wide``: it leaves 2.6-3.2 m out
  with at most 0.3 m/s toward the arm and comes down outside the reach.
* ``paper``: the paper's ball, dropped at rest from (1, 0.5, 0) m.

A throw is *catchable* when the ball stays inside the reach, by :data:`REACH_MARGIN_M` at
least, for :data:`WINDOW_S` without a break, from :data:`REACTION_S` after its release on: the
arm needs that long to see the ball, plan and get there, and a window of a few milliseconds
(a ball that only grazes the reach, or flies into the hole around the base axis) is no
catch. Nor is a ball that strikes the arm resting at home (``home_q``) before
:data:`REACTION_S`: in the simulated cell one lob, labelled catchable, hit link 2 0.1 s after
its release, before any plan could move the arm. The label is geometry only; it does not
ask the planner, so the catch rate is measured against a definition the planner cannot bend.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import (arm_clearances_along, DEFAULT_CLEARANCE_M,
                                        InterceptRequest, PlannerConfig, posture_is_clear,
                                        Sphere, TargetRelease)
from dcnlp_planner.core.stop import LINK_RADIUS_M, TENNIS_BALL_RADIUS_M
from dcnlp_planner.errors import ConfigurationError

DISTRIBUTIONS = ("mixed", "lobs", "paper")
#: Earliest catch after release (s) that a throw's label counts.
REACTION_S = 0.35
#: How long (s) the ball must stay inside the reach, from REACTION_S on.
WINDOW_S = 0.2
#: How deep inside the reach (m) the ball must come to be catchable.
REACH_MARGIN_M = 0.05
#: A throw is over when the ball is this far below the base (m): nothing reaches it there.
FLOOR_Z_M = -3.2
#: Longest flight the cell follows (s).
MAX_FLIGHT_S = 2.0


@dataclass(frozen=True)
class Throw:
    """One ball: its release (base frame, at the throw's release time) and its label."""

    release: TargetRelease
    kind: str
    catchable: bool

    def flight_s(self, gravity_m_s2: float) -> float:
        """Time (s) from release until the ball is below :data:`FLOOR_Z_M` (capped)."""
        z0, vz = self.release.position_m[2], self.release.velocity_m_s[2]
        # z0 + vz t - g t^2 / 2 = FLOOR_Z_M, the later root.
        disc = vz * vz + 2.0 * gravity_m_s2 * (z0 - FLOOR_Z_M)
        return min(MAX_FLIGHT_S, (vz + math.sqrt(max(disc, 0.0))) / gravity_m_s2)


def strikes_resting_arm(release: TargetRelease, model: ArmModel, gravity_m_s2: float = 9.81,
                        home_q=(0.0, 0.0, 0.0), until_s: float = REACTION_S) -> bool:
    """Whether the ball touches a link of the arm at rest at ``home_q`` within ``until_s``.

    Touching: its centre within :data:`TENNIS_BALL_RADIUS_M` + :data:`LINK_RADIUS_M` of a
    link's axis, sampled every 5 ms (the ball's places as spheres the arm's links clear).
    """
    points = release.position_at(np.arange(0.0, until_s, 0.005), gravity_m_s2)
    balls = [Sphere(tuple(p), TENNIS_BALL_RADIUS_M + LINK_RADIUS_M) for p in points]
    return bool(arm_clearances_along(model, [home_q], balls, "links").min() < 0.0)


def is_catchable(release: TargetRelease, model: ArmModel, gravity_m_s2: float = 9.81,
                 obstacles=(), clearance_m: float = DEFAULT_CLEARANCE_M,
                 home_q=(0.0, 0.0, 0.0)) -> bool:
    """Apply the documented label to ``release`` (sampled every 5 ms of its flight).

    With ``obstacles`` (spheres) an instant counts only where the ball is clear of them and
    the arm can hold the end effector there clear of them by ``clearance_m``, in one of its
    four catch postures: what any catch then needs. A ball that strikes the arm resting at
    ``home_q`` before :data:`REACTION_S` is not catchable (:func:`strikes_resting_arm`).
    """
    if strikes_resting_arm(release, model, gravity_m_s2, home_q):
        return False
    step = 0.005
    probe = Throw(release, "", False)
    times = np.arange(REACTION_S, probe.flight_s(gravity_m_s2), step)
    points = release.position_at(times, gravity_m_s2)
    inside = model.reach_margins(points) >= REACH_MARGIN_M
    if obstacles:
        config = PlannerConfig(clearance_m=clearance_m, max_obstacles=len(obstacles))
        request = InterceptRequest(release, tuple(obstacles))
        centres = np.array([o.center_m for o in obstacles])
        radii = np.array([o.radius_m for o in obstacles])
        for k in np.flatnonzero(inside):
            inside[k] = bool(np.all(np.linalg.norm(centres - points[k], axis=1)
                                    > radii + clearance_m)
                             and posture_is_clear(model, config, request, points[k:k + 1]))
    run = longest = 0
    for flag in inside:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    return bool(longest * step >= WINDOW_S)


def _toss(rng: np.random.Generator, distance_m: tuple[float, float],
          toward_m_s: tuple[float, float], up_m_s: tuple[float, float]) -> TargetRelease:
    """Toss a ball from ``distance_m`` out (within 0.8 rad of x), toward the base axis."""
    angle, dist = rng.uniform(-0.8, 0.8), rng.uniform(*distance_m)
    speed, up = rng.uniform(*toward_m_s), rng.uniform(*up_m_s)
    return TargetRelease(
        (dist * math.cos(angle), dist * math.sin(angle), rng.uniform(-0.3, 0.3)),
        (-speed * math.cos(angle), -speed * math.sin(angle), up))


def _lob(rng: np.random.Generator) -> TargetRelease:
    return _toss(rng, (1.3, 1.9), (0.0, 0.8), (2.0, 3.2))


def _wide(rng: np.random.Generator) -> TargetRelease:
    return _toss(rng, (2.6, 3.2), (0.0, 0.3), (1.0, 2.5))


def lobs(count: int, seed: int) -> list[TargetRelease]:
    """``count`` seeded lobs of the ``lobs`` distribution (their releases only)."""
    rng = np.random.default_rng(seed)
    return [_lob(rng) for _ in range(count)]


def throws(count: int, distribution: str = "mixed", seed: int = 0,
           model: ArmModel | None = None, gravity_m_s2: float = 9.81,
           obstacles=()) -> list[Throw]:
    """``count`` throws of ``distribution``, the same for the same seed, each labelled.

    ``obstacles``: the cell's spheres, which the labels take into account.
    """
    if distribution not in DISTRIBUTIONS:
        raise ConfigurationError(
            f"unknown throw distribution {distribution!r}; use one of {DISTRIBUTIONS}")
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise ConfigurationError(f"the number of throws must be a positive integer, got {count!r}")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigurationError(f"the seed must be a non-negative integer, got {seed!r}")
    model = model or ArmModel()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        if distribution == "paper":
            kind, release = "paper", TargetRelease((1.0, 0.5, 0.0))
        elif distribution == "mixed" and i % 4 == 3:
            kind, release = "wide", _wide(rng)
        else:
            kind, release = "lob", _lob(rng)
        out.append(Throw(release, kind, is_catchable(release, model, gravity_m_s2, obstacles)))
    return out
