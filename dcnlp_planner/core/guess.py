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

from dcnlp_planner.core.execution import states_at
from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import arm_clearances_along, InterceptRequest
from dcnlp_planner.errors import ConfigurationError


#: Joint 1's two solutions closer than this (rad) are one: a singular catch (cold_guess).
SINGULAR_BRANCHES_RAD = 1e-3
#: How far (rad) a cold guess's final joint 1 is moved off a singular catch.
SINGULAR_OFFSET_RAD = 1e-3
#: The fractions of a stop over which its cold guesses brake (:func:`clearest_guess`).
STOP_GUESS_FRACTIONS = (1.0, 0.5, 0.25)


def catch_posture(model, q0, ball, elbow: int | None = None,
                  far_branch: bool = False) -> tuple[np.ndarray, int]:
    """Joint angles (rad) with the end effector at ``ball``, each wrapped nearest ``q0``.

    ``elbow`` (+1 or -1) picks the elbow's solution, None the one nearer ``q0``;
    ``far_branch`` joint 1's solution farther from ``q0[0]``. Returns the angles and the
    elbow sign they have.
    """
    hint = float(q0[0])
    if far_branch:
        hint = model.joint1_branches(ball, hint)[1]
    options = []
    for e in ((1, -1) if elbow is None else (elbow,)):
        qf = model.inverse_kinematics(ball, theta1_hint=hint, elbow=e)
        options.append((q0 + (qf - q0 + math.pi) % (2 * math.pi) - math.pi, e))
    return min(options, key=lambda option: float(np.linalg.norm(option[0] - q0)))


def catch_rates(model, q, velocity_m_s) -> np.ndarray:
    """Joint rates (rad/s) that move the end effector at ``velocity_m_s`` at angles ``q``.

    Least squares through the end effector's Jacobian (a singular catch gets the
    least-norm rates that come closest).
    """
    q = np.asarray(q, dtype=float)
    jac = np.column_stack([model.tip_velocities(q, np.eye(3)[i])[0] for i in range(3)])
    return np.linalg.lstsq(jac, np.asarray(velocity_m_s, dtype=float), rcond=1e-9)[0]


def cold_guess(nlp: InterceptNlp, request: InterceptRequest, tf_bounds: tuple[float, float],
               tf_fraction: float = 0.95, elbow: int | None = None,
               bump_rad=None, far_branch: bool = False,
               rest_fraction: float = 1.0) -> WarmStart:
    """Guess smoothly: cubic joint motion from the start to an IK solution at the ball.

    ``tf_fraction`` places the guessed t_f inside the reach window; ``elbow`` chooses the
    IK branch (None: the one nearer the start configuration); ``bump_rad`` (3) adds
    ``bump sin(pi t / t_f)`` to the joint angles, for diverse multistart guesses.
    ``far_branch``: joint 1 turns to the other of its two solutions, the one farther from
    the start (the arm reaches the ball from the other side of the base axis).
    ``rest_fraction`` (a stop): the cubic braking takes this fraction of t_f, then the arm
    rests where it stopped.
    """
    bump = np.zeros(3) if bump_rad is None else np.asarray(bump_rad, dtype=float)
    n = nlp.config.segments
    lo, hi = tf_bounds
    tf = lo + tf_fraction * (hi - lo)
    x0 = np.asarray(request.start_state)
    q0, qd0 = x0[0::2], x0[1::2]
    qdf = np.zeros(3)
    span = 1.0
    if nlp.config.terminal == "rest":
        # A stop: to rest where the start's rates carry the arm in half the time, as a
        # cubic braking does (no ball to reach).
        span = float(rest_fraction)
        qf = q0 + qd0 * tf * span / 2.0
    else:
        ball = request.release.position_at(tf, request.gravity_m_s2)
        qf, _ = catch_posture(nlp.model, q0, ball, elbow, far_branch)
        near, far = nlp.model.joint1_branches(ball, float(qf[0]))
        if abs((near - far + math.pi) % (2 * math.pi) - math.pi) < SINGULAR_BRANCHES_RAD:
            # The ball falls L1 from the base axis, where joint 1's two solutions merge and
            # the end effector cannot move along link 1 to first order. A guess that meets
            # it exactly there took IPOPT 8 s to the CPU limit (MUMPS pivoting on near-zero
            # rows); joint 1 off by 1 mrad: 0.2-0.4 s, to the J of a ball 1 um away.
            qf = qf + np.array([SINGULAR_OFFSET_RAD, 0.0, 0.0])
        if nlp.config.terminal == "soft":
            qdf = catch_rates(nlp.model, qf, request.release.velocity_at(
                tf, request.gravity_m_s2))

    def cubic(s):
        """Cubic Hermite from (q0, qd0) to (qf, qdf): angle, rate and acceleration."""
        s = np.atleast_1d(s)[:, None]
        # Over the first ``span`` of t_f (u its share of it, t its length); at rest (qdf
        # is 0 then) after it.
        u, t = np.minimum(s / span, 1.0), tf * span
        q = ((2 * u ** 3 - 3 * u ** 2 + 1) * q0 + (u ** 3 - 2 * u ** 2 + u) * t * qd0
             + (-2 * u ** 3 + 3 * u ** 2) * qf + (u ** 3 - u ** 2) * t * qdf)
        qd = ((6 * u ** 2 - 6 * u) * q0 + (3 * u ** 2 - 4 * u + 1) * t * qd0
              + (-6 * u ** 2 + 6 * u) * qf + (3 * u ** 2 - 2 * u) * t * qdf) / t
        qdd = ((12 * u - 6) * q0 + (6 * u - 4) * t * qd0 + (-12 * u + 6) * qf
               + (6 * u - 2) * t * qdf) / t ** 2
        qdd = np.where(s > span, 0.0, qdd)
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
    torques = np.asarray(nlp.model.inverse_dynamics(qm.T, qdm.T, qddm.T, g),
                         dtype=float).T.reshape(n, 3)
    extras = [state((np.arange(n) + f) / n) for f in nlp.interior_fractions]
    extras += [cubic((np.arange(n) + f) / n)[2] for f in nlp.acceleration_fractions]
    extra = np.hstack(extras) if extras else np.zeros((n, 0))
    w = nlp.pack(states, torques, extra, tf)
    return nlp.zero_multipliers(w)


def clearest_guess(nlp: InterceptNlp, request: InterceptRequest,
                   tf_bounds: tuple[float, float], clearance_m: float,
                   postures: bool = True) -> WarmStart:
    """Return the cold guess or, where it runs into a sphere, the clearest posture's.

    The cold guess heads for the catch posture nearer the start, in a cubic that ignores
    the spheres; through one, IPOPT has to find its way around, and from home with the
    sphere (1.0, -0.3, -0.9) r 0.3 it did so for 12 of 20 catchable lobs, in 240 ms at
    the median (up to its 0.3 s CPU limit). The four catch postures (joint 1's two
    branches, the elbow's two) give four cubics; started from the one whose path keeps
    farthest from the spheres, the same NLP solved 18 of 20 in 24 ms at the median, at a J
    as low or lower (measured 2026-12-24, n = 30). A clear default guess is kept as it is.

    Not always the cheaper basin: on Table 2's obstacle case (Rs = 0.5) IPOPT went around
    the sphere from the default guess to J = 38.3, and from the clearest posture's to 118.8.
    So only with ``postures``, for a planner that must answer in time (the node); a stop's
    guesses (:func:`_clearest_stop`) are chosen either way.
    """
    default = cold_guess(nlp, request, tf_bounds)
    if nlp.config.terminal == "rest":
        return _clearest_stop(nlp, request, tf_bounds, clearance_m, default)
    if not (postures and request.obstacles):
        return default
    best, best_clear = default, _guess_clearance(nlp, request, default)
    if best_clear >= clearance_m:
        return default
    for far in (False, True):
        for elbow in (1, -1):
            guess = cold_guess(nlp, request, tf_bounds, elbow=elbow, far_branch=far)
            c = _guess_clearance(nlp, request, guess)
            if c > best_clear:
                best, best_clear = guess, c
    return best


def _guess_clearance(nlp: InterceptNlp, request: InterceptRequest, guess: WarmStart) -> float:
    """Return the least clearance (m) of ``guess``'s path from ``request``'s spheres."""
    if not request.obstacles:
        return math.inf
    states = nlp.unpack(guess.w)[0]
    return float(arm_clearances_along(nlp.model, states[:, 0::2], request.obstacles,
                                      nlp.config.collision).min())


def _clearest_stop(nlp: InterceptNlp, request: InterceptRequest,
                   tf_bounds: tuple[float, float], clearance_m: float,
                   default: WarmStart) -> WarmStart:
    """Return a stop's cold guess: the gentlest braking within the elbow's bounds and clear.

    The default brakes over the whole stop: from a soft catch at 18 rad/s at the elbow,
    measured in the simulated cell's lobs around a sphere, that guess ran 5 rad past the
    fold the elbow must not cross, or through the sphere, and IPOPT ended at its
    iteration cap on 6 of 18 stops (1 of 19 without the sphere). Braking over half or a
    quarter of the stop keeps such a guess within the bounds and off the sphere.
    """
    from dcnlp_planner.core.rows import elbow_bounds
    q0 = np.asarray(request.start_state)[0::2]
    bounds = elbow_bounds(nlp.model, "rest", float(q0[2]), nlp.config.self_clearance_m)

    def score(guess: WarmStart, fraction: float) -> tuple:
        q3 = nlp.unpack(guess.w)[0][:, 4]
        inside = bounds is None or bool(np.all((q3 >= bounds[0]) & (q3 <= bounds[1])))
        clear = _guess_clearance(nlp, request, guess)
        # Within the bounds first; then clear, the gentlest braking; else the clearest.
        return (inside, clear >= clearance_m, fraction if clear >= clearance_m else clear)

    best, best_score = default, score(default, 1.0)
    if best_score[:2] == (True, True):
        return default
    for fraction in STOP_GUESS_FRACTIONS[1:]:
        guess = cold_guess(nlp, request, tf_bounds, rest_fraction=fraction)
        mark = score(guess, fraction)
        if mark > best_score:
            best, best_score = guess, mark
    return best


def shifted_guess(nlp: InterceptNlp, sol, dt_s: float, *, duals: bool = True) -> WarmStart:
    """Return the rest of plan ``sol`` from ``dt_s`` (s after its start) on, resampled.

    The re-plan that splices into ``sol`` at ``dt_s`` starts where ``sol`` puts the arm then,
    with ``t_f' = t_f - dt_s``: what remains of ``sol`` is a near-optimal answer to it (for
    the same ball, exactly so in the continuous problem). Nodes and interior states come from
    ``sol``'s cubic Hermite interpolation, torques from the old segment holding each new
    segment's midpoint, accelerations from the forward dynamics. With ``duals`` the
    multipliers are carried over stage by stage as well (the nearest old stage), which lets
    the warm solver options (a small barrier) start right away.
    """
    n = nlp.config.segments
    tf = float(sol.tf_s) - float(dt_s)
    if not (0.0 <= dt_s and tf > 0.0):
        raise ConfigurationError(
            f"cannot splice at {dt_s:.4f} s into a plan of {sol.tf_s:.4f} s: it is over by then")
    h = tf / n
    old_h = float(sol.tf_s) / sol.segments
    mids = dt_s + h * (np.arange(n) + 0.5)
    old_k = np.minimum((mids / old_h).astype(int), sol.segments - 1)
    torques = np.asarray(sol.tau)[old_k]
    # Every state the stages need, from one interpolation: the nodes, then each fraction of
    # the segments (interior states, and where the accelerations are evaluated).
    fractions = sorted(set(nlp.interior_fractions) | set(nlp.acceleration_fractions))
    times = [dt_s + h * np.arange(n + 1)] + [dt_s + h * (np.arange(n) + f) for f in fractions]
    sampled = states_at(sol, np.concatenate(times))
    states = sampled[:n + 1]
    at = {f: sampled[n + 1 + i * n:n + 1 + (i + 1) * n] for i, f in enumerate(fractions)}
    extras = [at[f] for f in nlp.interior_fractions]
    if nlp.acceleration_fractions:
        # All fractions in one call on stacked columns, not a fresh .map(n): building a
        # mapped Function on every update cost more than evaluating it.
        x = np.vstack([at[f] for f in nlp.acceleration_fractions])
        u = np.tile(torques, (len(nlp.acceleration_fractions), 1))
        (xdot,) = nlp.model.evaluate("forward_dynamics", x.T, u.T, sol.request.gravity_m_s2)
        xdot = xdot.T
        extras += np.split(xdot[:, 1::2], len(nlp.acceleration_fractions))
    w = nlp.pack(states, torques, np.hstack(extras) if extras else np.zeros((n, 0)), tf)
    start = sol.warm_start
    if (not duals or start is None or sol.segments != n
            or np.shape(start.lam_w) != (nlp.n_w,)):
        return nlp.zero_multipliers(w)
    # A plan of the twin NLP with another number of obstacle slots (the node's
    # obstacle-free twin) has the same rows, with the slots' blocks resized.
    lam_g = nlp.adopt_multipliers(start.lam_g)
    if lam_g is None:
        return nlp.zero_multipliers(w)
    end = nlp.n_terminal
    stage_rows = (nlp.n_g - 6 - end) // n
    g_index = np.concatenate([np.arange(6), (6 + old_k[:, None] * stage_rows
                                             + np.arange(stage_rows)).ravel(),
                              np.arange(nlp.n_g - end, nlp.n_g)])
    w_index = np.concatenate([(old_k[:, None] * nlp.stage_size
                               + np.arange(nlp.stage_size)).ravel(),
                              np.arange(nlp.n_w - 7, nlp.n_w)])
    return WarmStart(w, np.asarray(start.lam_w)[w_index], lam_g[g_index])
