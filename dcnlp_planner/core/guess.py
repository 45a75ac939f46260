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


"""Cold initial guesses: a smooth joint motion from the start to an IK solution at the ball.

Pure numpy on an :class:`~dcnlp_planner.core.nlp.InterceptNlp`'s layout; multistart varies
the branch, the t_f fraction and a bump to get diverse guesses.
"""

from __future__ import annotations

import math

import numpy as np

from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import InterceptRequest


def cold_guess(nlp: InterceptNlp, request: InterceptRequest, tf_bounds: tuple[float, float],
               tf_fraction: float = 0.95, elbow: int | None = None,
               bump_rad=None) -> WarmStart:
    """Guess smoothly: cubic joint motion from the start to an IK solution at the ball.

    ``tf_fraction`` places the guessed t_f inside the reach window; ``elbow`` chooses the
    IK branch (None: the one nearer the start configuration); ``bump_rad`` (3) adds
    ``bump sin(pi t / t_f)`` to the joint angles, for diverse multistart guesses.
    """
    bump = np.zeros(3) if bump_rad is None else np.asarray(bump_rad, dtype=float)
    n = nlp.config.segments
    lo, hi = tf_bounds
    tf = lo + tf_fraction * (hi - lo)
    x0 = np.asarray(request.start_state)
    q0, qd0 = x0[0::2], x0[1::2]
    ball = request.release.position_at(tf, request.gravity_m_s2)
    options = []
    for e in ((1, -1) if elbow is None else (elbow,)):
        qf = nlp.model.inverse_kinematics(ball, theta1_hint=float(q0[0]), elbow=e)
        options.append(q0 + (qf - q0 + math.pi) % (2 * math.pi) - math.pi)
    qf = min(options, key=lambda v: float(np.linalg.norm(v - q0)))

    def cubic(s):
        """Cubic Hermite from (q0, qd0) to (qf, 0): angle, rate and acceleration."""
        s = np.atleast_1d(s)[:, None]
        q = ((2 * s ** 3 - 3 * s ** 2 + 1) * q0 + (s ** 3 - 2 * s ** 2 + s) * tf * qd0
             + (-2 * s ** 3 + 3 * s ** 2) * qf)
        qd = ((6 * s ** 2 - 6 * s) * q0 + (3 * s ** 2 - 4 * s + 1) * tf * qd0
              + (-6 * s ** 2 + 6 * s) * qf) / tf
        qdd = ((12 * s - 6) * q0 + (6 * s - 4) * tf * qd0 + (-12 * s + 6) * qf) / tf ** 2
        w = math.pi / tf
        q = q + bump * np.sin(math.pi * s)
        qd = qd + bump * w * np.cos(math.pi * s)
        qdd = qdd - bump * w * w * np.sin(math.pi * s)
        return q, qd, qdd

    def state(s):
        q, qd, _ = cubic(s)
        out = np.empty((q.shape[0], 6))
        out[:, 0::2], out[:, 1::2] = q, qd
        return out

    nodes = np.arange(n + 1) / n
    states = state(nodes)
    mid = (np.arange(n) + 0.5) / n
    qm, qdm, qddm = cubic(mid)
    g = request.gravity_m_s2
    torques = np.array([np.asarray(nlp.model.inverse_dynamics(
        qm[k], qdm[k], qddm[k], g)).ravel() for k in range(n)])
    extras = [state((np.arange(n) + f) / n) for f in nlp.interior_fractions]
    extras += [cubic((np.arange(n) + f) / n)[2] for f in nlp.acceleration_fractions]
    extra = np.hstack(extras) if extras else np.zeros((n, 0))
    w = nlp.pack(states, torques, extra, tf)
    return nlp.zero_multipliers(w)
