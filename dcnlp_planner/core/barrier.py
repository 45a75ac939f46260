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

"""The primal-dual barrier on the spheres' rows of our SQP and Newton steps.

IPOPT's kind: each obstacle row ``c(x) >= 0`` (m^2) of an occupied slot gets a slack
``s > 0`` with ``c(x) - s = 0`` and a multiplier ``z > 0``. The compiled step
(:mod:`dcnlp_planner.core.rti`) takes their Newton terms, ``sig = z / s`` and
``r = mu / s - sig (c - s)``, one column per stage, and returns ``J_c dx``; from it this
module forms ``ds`` and ``dz``, keeps both positive by the fraction-to-boundary rule, and
lowers the barrier parameter ``mu`` by IPOPT's monotone rule. The parked slots' rows are
left out: a request without spheres has no barrier.

One :class:`ObstacleBarrier` is one solve's iterate, changed in place as the solve goes.

A start inside a sphere first has that sphere grown to its size (:class:`SphereGrowth`).
"""

from __future__ import annotations

import numpy as np

from dcnlp_planner.core.nlp import BALL_SLOT

#: The first barrier parameter of a start inside a sphere or without multipliers (IPOPT's
#: mu_init), and of a primal-dual start that clears every sphere (IPOPT's warm one here).
MU0, MU0_WARM = 0.1, 1e-5
#: A primal-dual start is warm while no row is below this (m^2; d^2 - r^2, so about 1 mm
#: inside a sphere of 0.5 m): a shifted plan's rows are a little inside where its ball
#: moved, and pushing their slacks off zero cost three steps of an update its accuracy.
WARM_ROW_M2 = -1e-3
#: The slacks' push off zero (IPOPT's bound_push), the fraction-to-boundary floor (tau_min),
#: the barrier decrease mu <- min(KAPPA mu, mu^THETA) once the barrier problem's error is
#: below EPS mu, and the dual safeguard's factor (kappa_sigma): IPOPT's constants.
PUSH, TAU, KAPPA, THETA, EPS, SIGMA = 1e-2, 0.99, 0.2, 1.5, 10.0, 1e10


#: A start inside a sphere: its radius (with the clearance) begins at GROW_START of the
#: start's least distance to it; after each step of at least GROW_STEP it moves GROW_SHARE
#: of the way to the new iterate's least distance, and to its own radius once within
#: GROW_SNAP of it (and clear of it). Measured on the Table 2 sweep by the SQP (two
#: interleaved runs each, 2026-12-20): shares 0.5 and 0.8 and starts 0.9 and 0.97 all
#: solved Rs = 0.7-0.9 at IPOPT's J; 0.97 and 0.8 took the fewest iterations (6.7-7.7 s
#: against 7.5-8.7 s for the sweep); a step of at least 0.9 was slower.
GROW_START, GROW_SHARE, GROW_STEP, GROW_SNAP = 0.97, 0.8, 0.5, 0.05
#: Growing stops after this many steps: then the spheres take their own size at once, and
#: the barrier starts as from any start inside them. Measured (n = 50, Rs = 1.0 from IPOPT's
#: unfinished plan at 0.9): the radius grew 0.80 -> 0.94 m in 40 steps, where the barrier
#: alone had converged in 41.
GROW_MAX_STEPS = 15


def to_boundary(value: np.ndarray, step: np.ndarray, share: float) -> float:
    """Return the largest step length in (0, 1] that keeps ``value`` above its share.

    That is ``value + a step >= (1 - share) value`` for positive slacks or multipliers
    (the fraction-to-boundary rule).
    """
    falling = step < 0.0
    if not np.any(falling):
        return 1.0
    return float(min(1.0, np.min(-share * value[falling] / step[falling])))


def chosen_rows(slots: np.ndarray, obstacles: int, ball: bool) -> np.ndarray:
    """Return which obstacle rows (by their ``slots``) a barrier holds.

    The ``obstacles`` occupied sphere slots' rows, the gripper's, and with ``ball`` the
    ball's (:meth:`InterceptNlp.obstacle_row_slots`).
    """
    return np.flatnonzero((slots < obstacles) & (ball | (slots != BALL_SLOT)))


class ObstacleBarrier:
    """The barrier's slacks, multipliers and parameter over one solve.

    ``kernels``: the planner's compiled step and its helpers (``gap_constraints``,
    ``obstacle_rows``, ``obstacle_slots``); ``obstacles``: how many slots hold spheres;
    ``x``, ``lam``: the start (gap layout) and its multipliers, ``dual`` when they are a
    solve's (a warm start). ``tol``: the solver tolerance, which sets the last ``mu``.
    """

    def __init__(self, kernels, p: np.ndarray, obstacles: int, x: np.ndarray,
                 lam: np.ndarray, dual: bool, tol: float, ball: bool = True) -> None:
        self._g, self._p = kernels.gap_constraints, p
        self.chosen = chosen_rows(kernels.obstacle_slots, obstacles, ball)
        self.rows = kernels.obstacle_rows[self.chosen]
        self.on = self.rows.size > 0
        self.sig_all = np.zeros(kernels.obstacle_rows.size)
        self.r_all = np.zeros(kernels.obstacle_rows.size)
        self.floor = tol / (EPS + 1.0)
        self.c = self.at(x)
        # A primal-dual start within WARM_ROW_M2 of every sphere is an optimum's neighbour
        # (a shifted plan, a close re-plan): IPOPT's warm barrier, with slacks and
        # multipliers on its central path (s z = mu) from the start's own multipliers
        # (IPOPT's sign: -z). Otherwise (a sphere grown into the start, a cold guess through
        # one) IPOPT's cold start: slacks pushed off zero, multipliers 1 or the start's.
        warm = dual and self.on and float(np.min(self.c)) > WARM_ROW_M2
        self.mu = 0.0 if not self.on else MU0_WARM if warm else MU0
        own = -lam[self.rows] if dual else np.zeros(self.rows.size)
        if warm:
            self.s = np.maximum(self.c, self.mu / np.maximum(own, 1.0))
            self.z = np.maximum(self.mu / self.s, own)
        else:
            self.s = np.maximum(self.c, PUSH * np.maximum(1.0, np.abs(self.c)))
            self.z = np.maximum(1.0, own)
        self.ds = self.dz = np.zeros(self.rows.size)
        self.alpha_z = 1.0

    def at(self, x: np.ndarray) -> np.ndarray:
        """Return the barrier's rows ``c(x)`` (m^2), of the gap form the step linearises."""
        return self._g(x, self._p)[0][self.rows] if self.on else np.zeros(0)

    def terms(self, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the step's ``sig`` and ``r_c`` inputs, and put ``-z`` into ``lam``."""
        if self.on:
            sig = self.z / self.s
            self.sig_all[self.chosen] = sig
            self.r_all[self.chosen] = self.mu / self.s - sig * (self.c - self.s)
            lam[self.rows] = -self.z
        return self.sig_all, self.r_all

    def direction(self, dc: np.ndarray) -> tuple[float, float]:
        """Take the step's ``J_c dx`` (all obstacle rows); return the largest primal step.

        Also the barrier's share of the barrier objective's directional derivative.
        """
        if not self.on:
            return 1.0, 0.0
        self.ds = dc[self.chosen] + (self.c - self.s)
        self.dz = self.mu / self.s - self.z - self.sig_all[self.chosen] * self.ds
        share = max(TAU, 1.0 - self.mu)
        self.alpha_z = to_boundary(self.z, self.dz, share)
        return (to_boundary(self.s, self.ds, share),
                -self.mu * float((self.ds / self.s).sum()))

    def trial(self, alpha: float, x: np.ndarray) -> tuple[float, float, tuple]:
        """Return the infeasibility ``|c - s|_1`` and the barrier term at a trial point.

        The third item goes to :meth:`accept` if the trial is taken.
        """
        if not self.on:
            return 0.0, 0.0, ()
        s, c = self.s + alpha * self.ds, self.at(x)
        return (float(np.abs(c - s).sum()), -self.mu * float(np.log(s).sum()), (s, c))

    def rebase(self, x: np.ndarray, cold: bool = False) -> None:
        """Put the slacks on the rows at ``x``, which the spheres' growth moved.

        ``cold``: as a cold start's, pushed off zero, with multipliers 1 (a sphere that
        took its own size at once, the arm still inside it).
        """
        if not self.on:
            return
        self.c = self.at(x)
        if cold:
            self.s = np.maximum(self.c, PUSH * np.maximum(1.0, np.abs(self.c)))
            self.z = np.ones(self.rows.size)
            return
        # Rows a grown sphere left positive; any other keeps its slack (a row that is
        # negative is the step's to fix, and a slack put on zero would stay there).
        self.s = np.where(self.c > 0.0, self.c, self.s)

    def accept(self, taken: tuple) -> None:
        """Move the slacks to a taken trial, and the multipliers by their own step."""
        if not self.on:
            return
        self.s, self.c = taken
        # IPOPT's safeguard keeps each multiplier within a factor of mu / s.
        self.z = np.clip(self.z + self.alpha_z * self.dz, self.mu / (SIGMA * self.s),
                         SIGMA * self.mu / self.s)

    def objective(self) -> float:
        """Return the barrier term ``-mu sum(log s)`` at the current slacks."""
        return -self.mu * float(np.log(self.s).sum()) if self.on else 0.0

    def lower(self, step_scaled: float, eq_max: float, full_step: bool) -> bool:
        """Lower ``mu`` where the barrier problem is solved to EPS mu; True if it was.

        Its error: the last step's length (relative, for the dual infeasibility: a Newton
        step's length is of its order), the largest equality and slack residuals, and the
        largest complementarity error. Only after a full step.
        """
        if not self.on or self.mu <= self.floor or not full_step:
            return False
        error = max(step_scaled, eq_max, float(np.max(np.abs(self.c - self.s))),
                    float(np.max(np.abs(self.s * self.z - self.mu))))
        if error > EPS * self.mu:
            return False
        self.mu = max(self.floor, min(KAPPA * self.mu, self.mu ** THETA))
        return True

    @property
    def settled(self) -> bool:
        """True when ``mu`` is at its last value (or there is no barrier)."""
        return not self.on or self.mu <= self.floor

    def multipliers(self, lam: np.ndarray) -> np.ndarray:
        """Write the spheres' multipliers into ``lam`` (``-z``, IPOPT's sign); return it."""
        if self.on:
            lam[self.rows] = -self.z
        return lam


class SphereGrowth:
    """The spheres of a start inside one, grown from what it clears to their own size.

    Why: from such a start (a cold guess through a sphere, the last plan where a sphere
    grew), the slacks of its rows shrank to 1e-8 while the rows stayed at -0.5 m^2, and
    the fraction-to-the-boundary rule cut every step to 1e-6 of its length: the Table 2
    sweep's Rs = 0.7-1.0 and most of the global strategy's continuations went to IPOPT.
    Here the radius of each such sphere in ``p`` (a copy, :attr:`p`, which the solve uses
    in place of its own) starts just inside the start's least distance to it, so every row
    starts feasible, and grows at each new iterate as the barrier pushes the arm out. The
    barrier parameter stays at its first value until every radius is its own
    (:attr:`growing` false); then the solve goes on as from any feasible point.

    ``radius_at``: where each slot's radius lies in ``p`` (:meth:`InterceptNlp.radius_parameters`).
    """

    def __init__(self, kernels, p: np.ndarray, obstacles: int, x: np.ndarray,
                 radius_at: np.ndarray) -> None:
        self.p = np.array(p, dtype=float)
        # The barrier's rows, in its order (ObstacleBarrier picks them alike), so that
        # grow() takes the values it evaluated.
        chosen = chosen_rows(kernels.obstacle_slots, obstacles, True)
        self._rows = kernels.obstacle_rows[chosen]
        self._slot = kernels.obstacle_slots[chosen]
        self._at = np.asarray(radius_at)[:obstacles]
        self._target = self.p[self._at].copy()
        least = self._least_distance2(kernels.gap_constraints(x, self.p)[0][self._rows])
        # Only a start well inside: one within WARM_ROW_M2 (a shifted plan, a neighbouring
        # optimum) is the warm barrier's, which from there converged where growing did not.
        inside = least - self._target ** 2 < WARM_ROW_M2
        self.p[self._at] = np.where(inside, GROW_START * np.sqrt(np.maximum(least, 0.0)),
                                    self._target)
        self.growing = bool(np.any(inside))
        self.gave_up = False
        self._steps = 0

    def _least_distance2(self, c: np.ndarray) -> np.ndarray:
        """Each sphere's least squared distance (m^2) to the arm, from its rows ``c``."""
        radius = self.p[self._at]
        return np.array([float(np.min(c[self._slot == j])) + radius[j] ** 2
                         for j in range(self._at.size)])

    def grow(self, c: np.ndarray, alpha: float) -> bool:
        """Grow the radii after a step of length ``alpha``; True if any changed.

        ``c``: the rows of the spheres at the new iterate, at the radii of :attr:`p` (the
        barrier's, which evaluated them there). After :data:`GROW_MAX_STEPS` steps the
        radii take their own size (:attr:`gave_up`).
        """
        if not self.growing:
            return False
        self._steps += 1
        if self._steps > GROW_MAX_STEPS:
            self.p[self._at] = self._target
            self.growing, self.gave_up = False, True
            return True
        if alpha < GROW_STEP:
            return False
        least = self._least_distance2(c)
        radius = self.p[self._at]
        grown = np.sqrt(radius ** 2 + GROW_SHARE * np.maximum(least - radius ** 2, 0.0))
        snap = (least >= self._target ** 2) & (self._target - grown <= GROW_SNAP * self._target)
        grown = np.where(snap, self._target, np.minimum(grown, self._target))
        self.p[self._at] = grown
        self.growing = bool(np.any(grown < self._target))
        return bool(np.any(grown != radius))
