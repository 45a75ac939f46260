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

"""Typed data of one interception request and the planner's configuration.

All positions are metres in the arm's base frame (z up), velocities m/s, times s, angles rad.
Validation happens here, at the boundary: a request that passes :func:`validate_request` is
well-formed and geometrically possible, so the solver only reports numerical outcomes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from typing import Sequence

import numpy as np

from dcnlp_planner.errors import (ConfigurationError, InvalidInputError, ObstacleConflictError,
                                  UnreachableTargetError)
from dcnlp_planner.core.model import STANDARD_GRAVITY_M_S2, ArmModel

SCHEMES = ("hermite-simpson", "trapezoidal", "euler")
DYNAMICS_FORMS = ("implicit", "explicit")
UPDATE_SOLVERS = ("newton", "fatrop", "ipopt")
PLAN_CHECKS = ("cvodes", "rk4")
COLLISION_MODELS = ("links", "points")
DERIVATIVE_MODES = ("compiled", "sx")
NLP_SOLVERS = ("fatrop", "ipopt", "sqp")
#: What the NLP's last node must meet (:attr:`PlannerConfig.terminal`): the ball's position
#: (the paper's intercept), its position and velocity (a soft catch), or rest (a stop).
TERMINALS = ("intercept", "soft", "rest")
#: How a catch ends, as users choose it: matched to the ball and carried to rest, or the
#: paper's intercept.
CATCH_MODES = ("soft", "intercept")
#: The margin (m) kept from every sphere by the node, the CLI, the map and the benches: one
#: value, so that a plan checked with ``dcnlp solve`` is the plan the node makes for the
#: same ball. 2 cm: a tracker's noise and the discretisation's error between nodes
#: (measured under 1 cm at n = 30) stay outside the sphere. The paper's reproduction
#: (``dcnlp sweep``, ``solve --paper``) keeps the paper's, none (:class:`PlannerConfig`'s).
DEFAULT_CLEARANCE_M = 0.02
# Time step (s) used to find when the ball is inside the workspace.
_REACH_SCAN_STEP_S = 5e-4


def _finite_tuple(values, size: int, what: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"{what} must be {size} numbers, got {values!r}") from err
    if len(out) != size:
        raise InvalidInputError(f"{what} must have {size} components, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise InvalidInputError(f"{what} must be finite, got {out}")
    return out


@dataclass(frozen=True)
class Sphere:
    """A spherical obstacle: centre (m, base frame) and radius (m, >= 0)."""

    center_m: tuple[float, float, float]
    radius_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _finite_tuple(self.center_m, 3, "obstacle centre"))
        radius = float(self.radius_m)
        if not math.isfinite(radius) or radius < 0:
            raise InvalidInputError(
                f"obstacle radius must be a finite number >= 0 m, got {self.radius_m!r}")
        object.__setattr__(self, "radius_m", radius)


@dataclass(frozen=True)
class TargetRelease:
    """The falling ball: position (m) and velocity (m/s) at its release, base frame."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m",
                           _finite_tuple(self.position_m, 3, "release position"))
        object.__setattr__(self, "velocity_m_s",
                           _finite_tuple(self.velocity_m_s, 3, "release velocity"))

    def position_at(self, t_s, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> np.ndarray:
        """Ball position (m) ``t_s`` after release (eqs. 10-12, falling toward -z)."""
        t = np.asarray(t_s, dtype=float)[..., None]
        accel = np.array([0.0, 0.0, -gravity_m_s2])
        p0, v0 = np.asarray(self.position_m), np.asarray(self.velocity_m_s)
        return p0 + v0 * t + 0.5 * accel * t * t

    def velocity_at(self, t_s, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> np.ndarray:
        """Ball velocity (m/s) ``t_s`` after release."""
        t = np.asarray(t_s, dtype=float)[..., None]
        return np.asarray(self.velocity_m_s) + np.array([0.0, 0.0, -gravity_m_s2]) * t

    def advanced(self, dt_s: float, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> TargetRelease:
        """Return the same ball seen ``dt_s`` later, to plan from a delayed start."""
        vel = np.asarray(self.velocity_m_s) + np.array([0.0, 0.0, -gravity_m_s2]) * dt_s
        return TargetRelease(tuple(self.position_at(dt_s, gravity_m_s2)), tuple(vel))


@dataclass(frozen=True)
class InterceptRequest:
    """One planning request: the ball, the obstacles and the arm's start state.

    ``start_state`` is in the paper's order ``[th1, w1, th2, w2, th3, w3]`` (rad, rad/s).
    """

    release: TargetRelease
    obstacles: tuple[Sphere, ...] = ()
    start_state: tuple[float, ...] = (0.0,) * 6
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if not all(isinstance(o, Sphere) for o in self.obstacles):
            raise InvalidInputError("obstacles must be Sphere instances")
        object.__setattr__(self, "start_state", _finite_tuple(self.start_state, 6, "start state"))
        g = float(self.gravity_m_s2)
        if not math.isfinite(g) or g <= 0 or g > 100:
            raise InvalidInputError(f"gravity must be in (0, 100] m/s^2, got {g!r}")
        object.__setattr__(self, "gravity_m_s2", g)


def _require_number(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigurationError(f"{name} must be a number, got {value!r}")


#: The catcher: the last this much (m) of link 3, where a caught ball sits; the rest of the
#: link must keep off the ball in flight (:attr:`PlannerConfig.ball_clearance_m`).
CATCHER_LENGTH_M = 0.1
#: A soft catch's default ball clearance (m): a tennis ball's radius (0.0335 m), the links'
#: (0.03 m, as the simulated cell builds them) and 1 cm.
DEFAULT_BALL_CLEARANCE_M = 0.0735
#: A soft catch's default largest joint rate at the catch (rad/s).
DEFAULT_CATCH_RATE_LIMIT_RAD_S = 10.0


@dataclass(frozen=True)
class PlannerConfig:
    """Structure of the NLP (fixed at build time) and solver settings.

    ``segments``, ``scheme``, ``collision`` and ``max_obstacles`` fix the NLP's structure;
    everything in an :class:`InterceptRequest` is a parameter of the built NLP.
    """

    segments: int = 100
    scheme: str = "hermite-simpson"
    collision: str = "links"
    max_obstacles: int = 4
    dynamics: str = "implicit"
    clearance_m: float = 0.0
    tf_min_s: float = 0.05
    tf_max_s: float = 2.0
    torque_limit_nm: float | None = None
    #: Symmetric bound on every joint rate (rad/s) at the nodes and midpoints; None = none.
    velocity_limit_rad_s: float | None = None
    tol: float = 1e-8
    max_iter: int = 500
    #: Iteration cap of a warm-started solve before it falls back to the cold guess.
    warm_max_iter: int = 40
    #: A converged plan whose open-loop check misses the ball by more than this (m) is
    #: "inaccurate", not "solved": one tolerance for the CLI, sweep, multistart, bench and
    #: the node (its parameter of the same name).
    max_intercept_error_m: float = 0.01
    #: Iteration cap of an update spliced into a plan in force (it converges in about 4
    #: from the shifted plan; one that does not is better replaced by a full solve soon).
    update_max_iter: int = 12
    #: Real-time iterations: 0 solves an update to convergence (at most ``update_max_iter``
    #: fatrop iterations); k >= 1 stops it after k, and a plan not converged by then is
    #: "iterated", usable like "solved" when its executed torques pass the open-loop check
    #: (InterceptPlanner._finish). Each estimate's update then carries the iteration on
    #: from the last one's plan, as a real-time iteration scheme does.
    update_iterations: int = 0
    max_cpu_time_s: float = 10.0
    ipopt_options: tuple[tuple[str, object], ...] = field(default_factory=tuple)
    #: How the NLP's derivatives are evaluated: "compiled" (stage-wise C, cached on disk;
    #: falls back to "sx" without a C compiler) or "sx" (CasADi's virtual machine).
    derivatives: str = "compiled"
    #: The NLP solver of full plans: "ipopt" (sparse LDL^T with MUMPS), "sqp" (our compiled
    #: Newton step globalised by a filter line search, InterceptPlanner._run_sqp; IPOPT
    #: where it does not converge or a bound or sphere is active at its result; about 3x
    #: faster than IPOPT on Case 0, and its library compiles at construction, 9-27 s on an
    #: empty cache) or "fatrop" (stage-wise Riccati on the gap-closing form, IPOPT as its
    #: fallback; it can end in another local minimum when obstacles are active).
    nlp_solver: str = "ipopt"
    #: How an update spliced into a plan in force is solved: "newton" (our own exact-Hessian
    #: SQP step, condensed and compiled, :mod:`dcnlp_planner.core.rti`; fatrop where an
    #: inequality is active or the step fails, then IPOPT), "fatrop" (its stage-wise
    #: Riccati recursion on the gap-closing form, IPOPT its fallback) or "ipopt". Schemes
    #: without a gap-closing form (explicit dynamics with trapezoidal or Hermite-Simpson)
    #: use IPOPT.
    update_solver: str = "newton"
    #: How a full plan's open-loop check integrates its torques: "cvodes" (variable step,
    #: 1e-12) or "rk4" (compiled fixed step, 16 a segment, within 1e-6 of CVODES on the
    #: Table 2 motions; what updates always use). CVODES took 33 ms of a 94 ms full solve
    #: at n = 30, so the node, which plans against a falling ball, checks with "rk4".
    plan_check: str = "cvodes"
    #: What the last node meets (:data:`TERMINALS`): "intercept" (the paper's eqs. 13-15,
    #: the end effector at the ball), "soft" (also moving with it: the end effector's
    #: velocity equals the ball's) or "rest" (every joint rate zero: a stop phase, whose
    #: t_f is fixed at ``tf_max_s``).
    terminal: str = "intercept"
    #: A soft catch's largest relative speed of end effector and ball (m/s) that its
    #: open-loop check accepts; the NLP plans them equal.
    catch_speed_m_s: float = 0.2
    #: A stop's largest joint rate (rad/s) at its end, in its open-loop check.
    rest_rate_rad_s: float = 0.05
    #: A stop carrying a payload: the largest force (N) its acceleration against gravity may
    #: ask of the gripper, at every dynamics evaluation; None: unbounded.
    grip_force_n: float | None = None
    #: A stop carrying the ball: the least distance (m) of the end effector (the ball's
    #: centre) from the axes of links 1 and 2: the ball's radius, the links' and a margin.
    #: It bounds the elbow's angle (:func:`~dcnlp_planner.core.rows.elbow_bounds`), and the
    #: open-loop check measures it. Without it a least-energy stop may fold link 3 onto the
    #: ball it carries (measured in the simulated cell: 17-79 N on the gripper). None:
    #: unchecked.
    self_clearance_m: float | None = None
    #: A soft catch: the least distance (m) of the ball in flight, at every path state
    #: before the catch, from links 1 and 2 and from link 3 short of its catcher
    #: (:data:`CATCHER_LENGTH_M`): the ball's radius, the links' and a margin. Without it a
    #: least-energy approach may sweep a link through the ball's path before meeting it
    #: (9 % of the soft catches of a lob distribution, measured): a ball batted away.
    #: None: unchecked; an intercept (the paper's problem) has none.
    ball_clearance_m: float | None = DEFAULT_BALL_CLEARANCE_M
    #: A soft catch: the largest joint rate (rad/s) at the catch, a bound on the last node
    #: (None: unbounded; an intercept has none). The stop after the catch carries the ball
    #: to rest within ``stop_time_s``, off the elbow's fold and within the gripper's force;
    #: least-energy catches that whipped a joint to 17-20 rad/s left no such stop (22 plans
    #: refused in a 60-throw catch-bench run; bounded by 10 rad/s, 21 of those 22 had one).
    #: Unbounded by default, since the bound slowed the common solve (p50 27 ms against 15
    #: on 120 lobs) that it did not change: the supervisor and ``solve`` plan a catch again
    #: with :attr:`CatchSettings.catch_rate_limit_rad_s` only when its stop fails.
    catch_rate_limit_rad_s: float | None = None

    def without_slots(self) -> PlannerConfig:
        """Return this config without obstacle slots: the twin NLP for when none is known.

        Its rows are this NLP's without the slots' blocks, so plans and multipliers pass
        between the two (:meth:`InterceptNlp.adopt_multipliers`).
        """
        return replace(self, max_obstacles=0)

    def __post_init__(self) -> None:
        for name in ("clearance_m", "tf_min_s", "tf_max_s", "tol", "max_cpu_time_s",
                     "max_intercept_error_m"):
            _require_number(name, getattr(self, name))
        if self.torque_limit_nm is not None:
            _require_number("torque_limit_nm", self.torque_limit_nm)
        if self.velocity_limit_rad_s is not None:
            _require_number("velocity_limit_rad_s", self.velocity_limit_rad_s)
        if self.terminal not in TERMINALS:
            raise ConfigurationError(f"terminal must be one of {TERMINALS}, got "
                                     f"{self.terminal!r}")
        for name in ("catch_speed_m_s", "rest_rate_rad_s"):
            value = getattr(self, name)
            _require_number(name, value)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.grip_force_n is not None:
            _require_number("grip_force_n", self.grip_force_n)
            if not (math.isfinite(self.grip_force_n) and self.grip_force_n > 0):
                raise ConfigurationError(f"grip_force_n must be a positive force (N) or None, "
                                         f"got {self.grip_force_n!r}")
        if self.catch_rate_limit_rad_s is not None:
            _require_number("catch_rate_limit_rad_s", self.catch_rate_limit_rad_s)
            if not (math.isfinite(self.catch_rate_limit_rad_s)
                    and self.catch_rate_limit_rad_s > 0):
                raise ConfigurationError(f"catch_rate_limit_rad_s must be a positive rate "
                                         f"(rad/s) or None, got {self.catch_rate_limit_rad_s!r}")
        if self.ball_clearance_m is not None:
            _require_number("ball_clearance_m", self.ball_clearance_m)
            if not (math.isfinite(self.ball_clearance_m)
                    and 0 < self.ball_clearance_m < CATCHER_LENGTH_M):
                raise ConfigurationError(
                    f"ball_clearance_m must be a distance in (0, {CATCHER_LENGTH_M:g}) m (the "
                    f"catcher's length) or None, got {self.ball_clearance_m!r}")
        if self.self_clearance_m is not None:
            _require_number("self_clearance_m", self.self_clearance_m)
            if not (math.isfinite(self.self_clearance_m) and 0 < self.self_clearance_m < 1):
                raise ConfigurationError(f"self_clearance_m must be a distance in (0, 1) m or "
                                         f"None, got {self.self_clearance_m!r}")
        if self.plan_check not in PLAN_CHECKS:
            raise ConfigurationError(f"plan_check must be one of {PLAN_CHECKS}, got "
                                     f"{self.plan_check!r}")
        if self.update_solver not in UPDATE_SOLVERS:
            raise ConfigurationError(f"update_solver must be one of {UPDATE_SOLVERS}, got "
                                     f"{self.update_solver!r}")
        for name in ("segments", "max_obstacles", "max_iter", "warm_max_iter", "update_max_iter",
                     "update_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigurationError(f"{name} must be an integer, got {value!r}")
        if not isinstance(self.segments, int) or not 2 <= self.segments <= 2000:
            raise ConfigurationError(f"segments must be an integer in [2, 2000], got "
                                     f"{self.segments!r}")
        if self.scheme not in SCHEMES:
            raise ConfigurationError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.collision not in COLLISION_MODELS:
            raise ConfigurationError(
                f"collision must be one of {COLLISION_MODELS}, got {self.collision!r}")
        if self.dynamics not in DYNAMICS_FORMS:
            raise ConfigurationError(
                f"dynamics must be one of {DYNAMICS_FORMS}, got {self.dynamics!r}")
        if self.nlp_solver not in NLP_SOLVERS:
            raise ConfigurationError(f"nlp_solver must be one of {NLP_SOLVERS}, got "
                                     f"{self.nlp_solver!r}")
        if self.derivatives not in DERIVATIVE_MODES:
            raise ConfigurationError(f"derivatives must be one of {DERIVATIVE_MODES}, got "
                                     f"{self.derivatives!r}")
        if not isinstance(self.max_obstacles, int) or not 0 <= self.max_obstacles <= 64:
            raise ConfigurationError(
                f"max_obstacles must be an integer in [0, 64], got {self.max_obstacles!r}")
        if not math.isfinite(self.clearance_m) or not 0 <= self.clearance_m <= 1:
            raise ConfigurationError(f"clearance_m must be in [0, 1] m, got {self.clearance_m!r}")
        if not (math.isfinite(self.tf_min_s) and math.isfinite(self.tf_max_s)
                and 0 < self.tf_min_s < self.tf_max_s <= 60):
            raise ConfigurationError(
                f"t_f bounds must satisfy 0 < tf_min_s < tf_max_s <= 60 s, got "
                f"({self.tf_min_s!r}, {self.tf_max_s!r})")
        if self.velocity_limit_rad_s is not None and not (
                math.isfinite(self.velocity_limit_rad_s) and self.velocity_limit_rad_s > 0):
            raise ConfigurationError(f"velocity_limit_rad_s must be positive or None, got "
                                     f"{self.velocity_limit_rad_s!r}")
        if self.torque_limit_nm is not None and not (
                math.isfinite(self.torque_limit_nm) and self.torque_limit_nm > 0):
            raise ConfigurationError(
                f"torque_limit_nm must be positive or None, got {self.torque_limit_nm!r}")
        if not (math.isfinite(self.tol) and 0 < self.tol < 1):
            raise ConfigurationError(f"tol must be in (0, 1), got {self.tol!r}")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ConfigurationError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        for name in ("warm_max_iter", "update_max_iter"):
            if getattr(self, name) < 1:
                raise ConfigurationError(
                    f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not 0 <= self.update_iterations <= self.update_max_iter:
            raise ConfigurationError(
                f"update_iterations must be in [0, update_max_iter = {self.update_max_iter}] "
                f"(0: converge), got {self.update_iterations!r}")
        if not self.max_intercept_error_m > 0:
            raise ConfigurationError("max_intercept_error_m must be a positive distance (m), "
                                     f"got {self.max_intercept_error_m!r}")
        if not (math.isfinite(self.max_cpu_time_s) and self.max_cpu_time_s > 0):
            raise ConfigurationError(
                f"max_cpu_time_s must be positive, got {self.max_cpu_time_s!r}")

    @property
    def ball_rows(self) -> bool:
        """Whether the NLP keeps the links off the ball in flight (a soft catch's)."""
        return self.terminal == "soft" and self.ball_clearance_m is not None

    @property
    def structure_key(self) -> tuple:
        """What fixes the NLP's sparsity: requests differing elsewhere share one build."""
        key = (self.segments, self.scheme, self.collision, self.max_obstacles, self.dynamics)
        if self.terminal == "rest" and self.grip_force_n:
            key += (f"grip{self.grip_force_n:g}",)
        if self.ball_rows:
            key += (f"ball{round(self.ball_clearance_m * 1e4):d}",)  # 0.1 mm, a C name
        # The paper's intercept keeps the key it always had (its cached libraries and maps).
        return key if self.terminal == "intercept" else key + (self.terminal,)


def reach_window(model: ArmModel, release: TargetRelease, gravity_m_s2: float,
                 tf_min_s: float, tf_max_s: float) -> tuple[float, float]:
    """First time interval within ``[tf_min_s, tf_max_s]`` (s) in which the ball is reachable.

    Raises :class:`UnreachableTargetError` when the ball never enters the workspace then.
    """
    times = np.arange(0.0, tf_max_s + _REACH_SCAN_STEP_S, _REACH_SCAN_STEP_S)
    pts = release.position_at(times, gravity_m_s2)
    inside = model.reach_margins(pts) >= 0.0
    inside &= times >= tf_min_s - 1e-12
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        p0 = tuple(round(v, 3) for v in release.position_m)
        raise UnreachableTargetError(
            f"the ball released at {p0} m never enters the arm's reach between "
            f"{tf_min_s:g} s and {tf_max_s:g} s: release it closer to the arm")
    first = idx[0]
    gaps = np.flatnonzero(np.diff(idx) > 1)
    last = idx[gaps[0]] if gaps.size else idx[-1]
    return float(times[first]), float(min(times[last], tf_max_s))


def arm_clearances(model: ArmModel, q: Sequence[float], spheres: Sequence[Sphere],
                   collision: str) -> np.ndarray:
    """Clearance (m) of the arm at angles ``q`` from each sphere's surface (negative inside).

    ``points`` measures joint 2, joint 3 and the end effector (eq. 8); ``links`` the three
    link segments, base to joint 2 included.
    """
    return arm_clearances_along(model, np.asarray(q, dtype=float).reshape(1, 3), spheres,
                                collision)[0]


def arm_clearances_along(model: ArmModel, q_rows, spheres: Sequence[Sphere],
                         collision: str) -> np.ndarray:
    """Clearances (m, N x spheres) of the arm at the N configurations in rows ``q_rows``.

    As :func:`arm_clearances` for each row, in one forward-kinematics call and array
    arithmetic: a Python loop over an update's 121 checked states took 16 ms, which each
    update with a sphere paid (its open-loop check).
    """
    q_rows = np.asarray(q_rows, dtype=float).reshape(-1, 3)
    if not spheres:
        return np.zeros((q_rows.shape[0], 0))
    pts = np.stack([p.T for p in model.evaluate("fk", q_rows.T)], axis=1)  # (N, 3, 3)
    centres = np.array([s.center_m for s in spheres], dtype=float)           # (S, 3)
    radii = np.array([s.radius_m for s in spheres], dtype=float)
    if collision == "points":
        d = np.linalg.norm(pts[:, :, None, :] - centres[None, None], axis=-1).min(axis=1)
        return d - radii
    chain = np.concatenate([np.zeros((q_rows.shape[0], 1, 3)), pts], axis=1)  # (N, 4, 3)
    a, seg = chain[:, :3], chain[:, 1:] - chain[:, :3]                        # (N, 3, 3)
    rel = centres[None, None] - a[:, :, None]                                 # (N, 3, S, 3)
    length2 = np.maximum(np.einsum("nij,nij->ni", seg, seg), 1e-300)[:, :, None]
    share = np.clip(np.einsum("nisj,nij->nis", rel, seg) / length2, 0.0, 1.0)
    nearest = a[:, :, None] + share[..., None] * seg[:, :, None]
    d = np.linalg.norm(nearest - centres[None, None], axis=-1).min(axis=1)     # (N, S)
    return d - radii


def self_clearances_along(model: ArmModel, q_rows) -> np.ndarray:
    """Distances (m, N x 2) of the end effector from the axes of links 1 and 2.

    What a carried ball keeps from the arm's own links (:attr:`PlannerConfig.
    self_clearance_m`), at the N configurations in rows ``q_rows``.
    """
    q_rows = np.asarray(q_rows, dtype=float).reshape(-1, 3)
    pts = np.stack([p.T for p in model.evaluate("fk", q_rows.T)], axis=1)  # (N, 3, 3)
    ee = pts[:, 2]
    out = np.empty((q_rows.shape[0], 2))
    for i, (a, b) in enumerate(((np.zeros_like(ee), pts[:, 0]), (pts[:, 0], pts[:, 1]))):
        seg = b - a
        share = np.clip(np.einsum("ni,ni->n", ee - a, seg)
                        / np.maximum(np.einsum("ni,ni->n", seg, seg), 1e-300), 0.0, 1.0)
        out[:, i] = np.linalg.norm(a + share[:, None] * seg - ee, axis=1)
    return out


def ball_clearances_along(model: ArmModel, q_rows, times_s, release: TargetRelease,
                          gravity_m_s2: float) -> np.ndarray:
    """Distances (m, N) of the ball in flight from the links at the N configurations.

    The ball at ``times_s`` after ``release``; links 1 and 2, and link 3 short of its
    catcher (:data:`CATCHER_LENGTH_M`), as :attr:`PlannerConfig.ball_clearance_m` keeps.
    """
    q_rows = np.asarray(q_rows, dtype=float).reshape(-1, 3)
    pts = np.stack([p.T for p in model.evaluate("fk", q_rows.T)], axis=1)  # (N, 3, 3)
    j2, j3, ee = pts[:, 0], pts[:, 1], pts[:, 2]
    ball = release.position_at(np.asarray(times_s, dtype=float), gravity_m_s2)
    short = 1.0 - CATCHER_LENGTH_M / model.params.link_lengths_m[2]
    out = np.full(q_rows.shape[0], np.inf)
    for a, b in ((np.zeros_like(j2), j2), (j2, j3), (j3, j3 + short * (ee - j3))):
        seg = b - a
        share = np.clip(np.einsum("ni,ni->n", ball - a, seg)
                        / np.maximum(np.einsum("ni,ni->n", seg, seg), 1e-300), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(a + share[:, None] * seg - ball, axis=1))
    return out


def validate_request(model: ArmModel, config: PlannerConfig,
                     request: InterceptRequest) -> tuple[float, float]:
    """Check that ``request`` can be planned; return the t_f bounds (s) to use.

    Raises the package's errors for too many obstacles, an unreachable ball, or an obstacle
    that contains the start configuration or every reachable intercept point.
    """
    if len(request.obstacles) > config.max_obstacles:
        raise InvalidInputError(
            f"{len(request.obstacles)} obstacles given but the planner was built for at most "
            f"{config.max_obstacles}: raise max_obstacles")
    if config.terminal == "rest":
        return _validate_stop(model, config, request)
    lo, hi = reach_window(model, request.release, request.gravity_m_s2,
                          config.tf_min_s, config.tf_max_s)
    q0 = np.asarray(request.start_state)[0::2]
    rates = np.abs(np.asarray(request.start_state)[1::2])
    if config.velocity_limit_rad_s is not None and rates.max() > config.velocity_limit_rad_s:
        raise InvalidInputError(
            f"the start state's joint rates {np.round(rates, 3).tolist()} rad/s exceed "
            f"velocity_limit_rad_s = {config.velocity_limit_rad_s:g}: no plan can start there")
    if request.obstacles:
        start = arm_clearances(model, q0, request.obstacles, config.collision)
        bad = np.flatnonzero(start < config.clearance_m)
        if bad.size:
            s = request.obstacles[bad[0]]
            raise ObstacleConflictError(
                f"obstacle {bad[0]} (centre {s.center_m} m, radius {s.radius_m:g} m) contains "
                f"the arm's start configuration ({start[bad[0]]:+.3f} m clearance, "
                f"{config.clearance_m:g} m required): move or shrink it")
        times = np.linspace(lo, hi, 50)
        ball = request.release.position_at(times, request.gravity_m_s2)
        free = np.ones(times.size, dtype=bool)
        for i, s in enumerate(request.obstacles):
            dist = np.linalg.norm(ball - np.asarray(s.center_m), axis=1)
            free &= dist > s.radius_m + config.clearance_m
        if not free.any():
            raise ObstacleConflictError(
                "every reachable intercept point lies inside an obstacle: the ball falls "
                "through an obstacle while in reach; move or shrink the obstacles")
        if not posture_is_clear(model, config, request, ball[free]):
            raise ObstacleConflictError(
                f"no collision-free catch: at every instant the ball is in reach "
                f"({lo:.2f}-{hi:.2f} s) each of the arm's four catch postures (two for joint "
                f"1, two for the elbow) comes within {config.clearance_m:g} m of a sphere; "
                "move or shrink the obstacles")
    return lo, hi


#: How much nearer (m) than ``clearance_m`` a stop may start: its catch's end, which keeps
#: the clearance to the solver's tolerance.
STOP_START_TOL_M = 1e-3


def _validate_stop(model: ArmModel, config: PlannerConfig,
                   request: InterceptRequest) -> tuple[float, float]:
    """Check a stop: its start (a catch's end) clear of every sphere; return t_f = tf_max_s."""
    if request.obstacles:
        q0 = np.asarray(request.start_state)[0::2]
        start = arm_clearances(model, q0, request.obstacles, config.collision)
        # A catch beside a sphere ends with its row active: at clearance_m to the solver's
        # tolerance, which refused one at +0.020 m ("0.02 m required") in the cell.
        bad = np.flatnonzero(start < config.clearance_m - STOP_START_TOL_M)
        if bad.size:
            raise ObstacleConflictError(
                f"no clear way to stop after the catch: the catch itself leaves the arm "
                f"{start[bad[0]]:+.3f} m from obstacle {bad[0]} ({config.clearance_m:g} m "
                "required)")
    return config.tf_max_s, config.tf_max_s


def posture_is_clear(model: ArmModel, config: PlannerConfig, request: InterceptRequest,
                     points: np.ndarray) -> bool:
    """Whether the arm can hold the end effector at one of ``points`` clear of every sphere.

    A necessary condition of any catch (the arm must be somewhere at t_f): it refuses in
    milliseconds spheres that wall the catch off, which a solver would search for seconds.
    """
    for point in points:
        try:
            branches = model.joint1_branches(point)
        except UnreachableTargetError:
            continue
        for hint in branches:
            for elbow in (1, -1):
                q = model.inverse_kinematics(point, theta1_hint=hint, elbow=elbow)
                clear = arm_clearances(model, q, request.obstacles, config.collision)
                if np.all(clear >= config.clearance_m):
                    return True
    return False
