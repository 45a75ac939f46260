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


"""The geometry of the NLP's inequality rows: spheres, the ball in flight, the elbow's fold.

Plain functions of the arm (``model``) and the configuration, on CasADi symbols: the NLP
(:mod:`dcnlp_planner.core.nlp`) writes them into every stage's inequality block.
"""

from __future__ import annotations

import math

import casadi as ca

from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import CATCHER_LENGTH_M, PlannerConfig


def obstacle_terms(model: ArmModel, cfg: PlannerConfig, x, obs) -> list:
    """Squared distance minus squared radius (m^2) for each obstacle slot and body part."""
    lengths = model.params.link_lengths_m
    j2, j3, ee = model.fk(x[0::2])
    terms = []
    for j in range(cfg.max_obstacles):
        c = obs[4 * j:4 * j + 3]
        r2 = obs[4 * j + 3] ** 2
        if cfg.collision == "points":
            for pt in (j2, j3, ee):
                e = pt - c
                terms.append(ca.dot(e, e) - r2)
        else:
            chain = [ca.SX.zeros(3), j2, j3, ee]
            for i in range(3):
                # Closest point of the link to the centre; the link length is fixed,
                # so no division by a decision variable.
                a, d = chain[i], chain[i + 1] - chain[i]
                s = ca.fmin(ca.fmax(ca.dot(c - a, d) / lengths[i] ** 2, 0.0), 1.0)
                e = a + s * d - c
                terms.append(ca.dot(e, e) - r2)
    return terms


def ball_terms(model: ArmModel, cfg: PlannerConfig, x, t, ball, g) -> list:
    """Squared distance minus squared clearance (m^2) of the ball at ``t`` from the links.

    Links 1 and 2, and link 3 short of its catcher: the ball may come to the end
    effector, never through the arm on its way there.
    """
    lengths = model.params.link_lengths_m
    j2, j3, ee = model.fk(x[0::2])
    centre = ball[0:3] + ball[3:6] * t + 0.5 * ca.vertcat(0, 0, -g) * t ** 2
    short = 1.0 - CATCHER_LENGTH_M / lengths[2]
    terms = []
    for a, d, length in ((ca.SX.zeros(3), j2, lengths[0]), (j2, j3 - j2, lengths[1]),
                         (j3, short * (ee - j3), short * lengths[2])):
        # The link's length is fixed: no division by a decision variable.
        s = ca.fmin(ca.fmax(ca.dot(centre - a, d) / length ** 2, 0.0), 1.0)
        e = a + s * d - centre
        terms.append(ca.dot(e, e) - cfg.ball_clearance_m ** 2)
    return terms


def elbow_bounds(model: ArmModel, terminal: str, start_q3_rad: float,
                 clearance_m: float | None) -> tuple[float, float] | None:
    """Where (rad) the elbow may turn in a stop carrying the ball; None: anywhere.

    Link 3 folds onto link 2 at q_3 = pi (mod 2 pi), and the end effector then lies on
    links 1 and 2: the carried ball would be pressed against them. The ball's centre
    keeps ``self_clearance_m`` from link 2's axis while the fold angle pi - |q_3|
    stays above asin(self_clearance_m / l_3), so the elbow keeps to the open interval
    around its start between two folds, by that angle. As a bound, unlike rows at
    the path states, a plan cannot step over the fold between two of them.
    """
    clearance = clearance_m  # a stop's self_clearance_m
    if not clearance or terminal != "rest":
        return None
    margin = math.asin(min(1.0, clearance / model.params.link_lengths_m[2]))
    centre = 2.0 * math.pi * round(start_q3_rad / (2.0 * math.pi))
    low, high = centre - math.pi + margin, centre + math.pi - margin
    # A start already inside the margin is let out, not made infeasible.
    return min(low, start_q3_rad), max(high, start_q3_rad)
