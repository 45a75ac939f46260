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


"""The interception NLP of one structure: variables, constraints, derivatives. Built once.

Decision variables are ordered stage-wise, ``w = [x_0, u_0, z_0, x_1, ..., x_n, t_f]``
(``z_k``: the scheme's interior states and, with implicit dynamics, accelerations), and
constraints follow the same stages, so the constraint Jacobian is block-banded as the paper's
Table 1 shows (plus the dense ``t_f`` column). Every per-request value is an NLP parameter:

``p = [x_start (6), p0 (3, m), v0 (3, m/s), g (m/s^2), obstacles (4 x max_obstacles)]``

where each obstacle slot is ``[cx, cy, cz, r]`` with ``r`` the radius plus clearance (m); an
unused slot has ``r = 0`` and a far-away centre, which makes its constraints inactive.
Bounds on ``t_f``, torques and joint rates are passed at call time (:meth:`bounds`).

This module knows nothing of solvers' options or warm-start policy: that is
:mod:`dcnlp_planner.core.solver`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import hashlib
import json
import logging
import math

import casadi as ca
import numpy as np

from dcnlp_planner.core.compiled import build_compiled_nlp
from dcnlp_planner.core.gapclosing import build_gap_closing_nlp, GapClosingNlp
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig
from dcnlp_planner.core.rows import ball_terms, obstacle_terms
from dcnlp_planner.core.transcription import make_transcription
from dcnlp_planner.errors import ConfigurationError

LOG = logging.getLogger(__name__)

# Where unused obstacle slots sit (m): far from anything the arm can reach.
PARKED_CENTER = (0.0, 0.0, 1.0e3)
#: Version of the layout of ``w``, ``g`` and ``p`` documented above. Raise it whenever that
#: layout changes: stored primal-dual points (catchability maps) carry it in their key.
LAYOUT_VERSION = 1
#: Rows of each terminal constraint (:data:`~dcnlp_planner.core.problem.TERMINALS`).
TERMINAL_ROWS = {"intercept": 3, "soft": 6, "rest": 3}
#: Where the obstacle slots begin in ``p`` (after the start state, the ball's release
#: position and velocity, and gravity); each slot is its centre (3) and its radius.
OBSTACLE_PARAMETERS = 13
#: A stage's ball input: the release position (3, m) and velocity (3, m/s), and k.
BALL_STAGE_INPUTS = 7
#: The obstacle slot of a stage's ball rows and of its gripper rows (no sphere's).
BALL_SLOT, GRIP_SLOT = -2, -1


@dataclass(frozen=True)
class WarmStart:
    """A primal-dual point of the NLP: decision vector and its multipliers.

    ``parameters`` and ``tf_bounds`` (s) record the request it solved, so the planner can
    tell whether a new request is close enough for a full primal-dual warm start.
    """

    w: np.ndarray
    lam_w: np.ndarray
    lam_g: np.ndarray
    parameters: np.ndarray | None = None
    tf_bounds: tuple[float, float] | None = None


class InterceptNlp:
    """The NLP for one :class:`PlannerConfig` structure (segments, scheme, collision, slots).

    Attributes a solver uses: ``nlp`` (CasADi's ``{x, p, f, g}`` or the compiled oracle) with
    ``solver_options``, ``constraints(w, p)``, ``lbg``/``ubg``, ``n_w``/``n_g``, and the row
    and column indices of defects, obstacles, torques and rates.
    """

    def __init__(self, config: PlannerConfig, model: ArmModel) -> None:
        self.config, self.model = config, model
        cfg = config
        self.scheme = make_transcription(cfg.scheme)
        n, n_obs = cfg.segments, cfg.max_obstacles
        #: Rows of each stage's inequality block that bound the force on the gripper (a
        #: stop carrying the ball, with ``grip_force_n``), after its sphere rows.
        self.grip_rows_per_stage = (0 if not (cfg.terminal == "rest" and cfg.grip_force_n
                                              and model.params.payload_kg > 0
                                              and cfg.dynamics == "implicit")
                                    else len(self.scheme_calls()))
        #: Rows of each stage's inequality block that keep the links off the ball in flight
        #: (``ball_clearance_m``), after its sphere rows: three a path state.
        self.ball_rows_per_stage = 0
        stage = self.stage_function()
        n_z = stage.size1_in(2)
        self.n_z = n_z
        self.stage_size = 9 + n_z
        self.n_w = n * self.stage_size + 7
        n_eq, n_ineq = stage.size1_out(0), stage.size1_out(1)
        #: Path states whose clearance each stage checks (each with 3 body parts a slot).
        self.path_points_per_stage = ((len(self.interior_fractions)
                                       if cfg.collision == "links" else 0) + 1)
        kinds = ([("start", 6)]
                 + [("collocation", n_eq - 6), ("defect", 6), ("obstacle", n_ineq)] * n
                 + [("intercept", TERMINAL_ROWS[cfg.terminal])])
        #: Rows of the terminal constraint (last in g): 3 for an intercept or a stop, 6 for a
        #: soft catch (position, then velocity).
        self.n_terminal = TERMINAL_ROWS[cfg.terminal]
        lbg, ubg, self.defect_rows, self.obstacle_rows = [], [], [], []
        row = 0
        for kind, size in kinds:
            lo, hi = (0.0, math.inf) if kind == "obstacle" else (0.0, 0.0)
            lbg += [lo] * size
            ubg += [hi] * size
            if kind == "defect":
                self.defect_rows.append(np.arange(row, row + size))
            elif kind == "obstacle" and size:
                self.obstacle_rows.append(np.arange(row, row + size))
            row += size
        self.n_g = row
        #: Every obstacle row's index in g, in stage order: the Newton and SQP steps leave
        #: these out and check them after.
        self.obstacle_row_index = (np.concatenate(self.obstacle_rows) if self.obstacle_rows
                                   else np.zeros(0, dtype=int))
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        n_p = OBSTACLE_PARAMETERS + 4 * n_obs
        # Bounded columns of w, set per request by bounds(): torques, and the joint rates
        # of every node and interior (midpoint) state. x_0's rates are left out: the start
        # constraint fixes them, and validate_request checks them against the limit.
        k = np.arange(n)[:, None] * self.stage_size
        self.torque_columns = (k + np.arange(6, 9)).ravel()
        offsets = [0] + [9 + 6 * i for i in range(len(self.interior_fractions))]
        rates = (k + np.array([o + j for o in offsets for j in (1, 3, 5)])).ravel()
        self.rate_columns = np.concatenate([rates[3:],
                                            n * self.stage_size + np.array([1, 3, 5])])
        #: The elbow's angle q_3 at every node and interior state after x_0 (fold bounds).
        elbows = (k + np.array(offsets) + 4).ravel()
        self.elbow_columns = np.concatenate([elbows[1:], [n * self.stage_size + 4]])
        terminal = self.terminal_function(n_p)

        self.derivatives = cfg.derivatives
        self.derivatives_cached = False
        nlp, extra = None, {}
        self.stage, self.terminal, self.n_eq, self.n_p = stage, terminal, n_eq, n_p
        if cfg.derivatives == "compiled":
            try:
                compiled = build_compiled_nlp(self.segment_function(stage), terminal, n, n_p,
                                              self.library_name("dcnlp"))
            except ConfigurationError as err:
                LOG.warning("%s; evaluating derivatives in CasADi's virtual machine instead",
                            err)
                self.derivatives = "sx"
            else:
                nlp, extra, self.constraints = (compiled.nlp, compiled.options,
                                                compiled.constraints)
                self.derivatives_cached = compiled.cached
        if nlp is None:
            nlp = self.sx_nlp(stage, terminal, n_p)
            self.constraints = ca.Function("constraints", [nlp["x"], nlp["p"]], [nlp["g"]])
        self.nlp, self.solver_options = nlp, extra

    def scheme_calls(self) -> list[float]:
        """Return the fractions of a segment at which the scheme evaluates the dynamics."""
        calls: list[float] = []

        def probe(x, fraction):
            calls.append(fraction)
            return ca.SX.zeros(6)
        n_int = len(self.scheme.interior_fractions)
        self.scheme.segment(probe, ca.SX.sym("a", 6), [ca.SX.sym("b", 6)] * n_int,
                            ca.SX.sym("c", 6), ca.SX.sym("h"))
        return calls

    def stage_function(self) -> ca.Function:
        """One segment's residuals: ``(x_k, u_k, z_k, x_next, h, g, obs) -> (eq, ineq)``.

        ``z_k`` holds the scheme's interior states and, with implicit dynamics, one
        acceleration (3) per dynamics evaluation. The last 6 rows of ``eq`` are the defect.
        """
        cfg, model, scheme = self.config, self.model, self.scheme
        n_int = len(scheme.interior_fractions)
        calls = self.scheme_calls()
        n_acc = len(calls) if cfg.dynamics == "implicit" else 0
        self.interior_fractions = scheme.interior_fractions
        self.acceleration_fractions = tuple(calls) if n_acc else ()

        x_k, x_next, u = ca.SX.sym("x_k", 6), ca.SX.sym("x_next", 6), ca.SX.sym("u", 3)
        h, g = ca.SX.sym("h"), ca.SX.sym("g")
        obs = ca.SX.sym("obstacles", 4 * cfg.max_obstacles)
        # The ball's release (position m, velocity m/s) and the stage's index k: its path
        # states are at t = (k + fraction) h, where the ball is known.
        ball = ca.SX.sym("ball", BALL_STAGE_INPUTS)
        z = ca.SX.sym("z", 6 * n_int + 3 * n_acc)
        interior = [z[6 * i:6 * i + 6] for i in range(n_int)]
        accels = [z[6 * n_int + 3 * j:6 * n_int + 3 * j + 3] for j in range(n_acc)]
        id_residuals: list = []
        moving: list = []  # (state, acceleration) of each dynamics evaluation

        def f(x, fraction):
            if cfg.dynamics == "explicit":
                return model.forward_dynamics(x, u, g)
            a = accels[len(id_residuals)]
            id_residuals.append(model.inverse_dynamics(x[0::2], x[1::2], a, g) - u)
            moving.append((x, a))
            out = ca.SX.zeros(6)
            out[0::2], out[1::2] = x[1::2], a
            return out

        residuals = scheme.segment(f, x_k, interior, x_next, h)
        path_states = (interior if cfg.collision == "links" else []) + [x_next]
        ineq = [t for xp in path_states for t in obstacle_terms(model, cfg, xp, obs)]
        if cfg.ball_rows:
            fractions = (list(scheme.interior_fractions) if cfg.collision == "links"
                         else []) + [1.0]
            rows = [t for xp, fraction in zip(path_states, fractions)
                    for t in ball_terms(model, cfg, xp, (ball[6] + fraction) * h, ball, g)]
            self.ball_rows_per_stage = len(rows)
            ineq += rows
        if self.grip_rows_per_stage:
            # What the gripper must hold: the ball's acceleration against gravity, at every
            # dynamics evaluation, as 1 - (m |a - g| / F)^2 >= 0 (scaled to one).
            limit = cfg.grip_force_n / model.params.payload_kg
            for x, a in moving:
                q, qd = x[0::2], x[1::2]
                vel = model.tip_velocity(q, qd)
                acc = ca.jtimes(vel, q, qd) + ca.jtimes(vel, qd, a) - ca.vertcat(0, 0, -g)
                ineq.append(1.0 - ca.dot(acc, acc) / limit ** 2)
        eq = ca.vertcat(*id_residuals, *residuals)
        return ca.Function("stage", [x_k, u, z, x_next, h, g, obs, ball],
                           [eq, ca.vertcat(*ineq) if ineq else ca.SX(0, 1)],
                           ["x_k", "u_k", "z_k", "x_next", "h", "g", "obstacles", "ball"],
                           ["eq", "ineq"])

    @property
    def structure_hash(self) -> str:
        """Key of this NLP's layout: a stored ``w``/``lam_g`` fits only an NLP of equal key.

        It covers what selects the derivative cache's library (the structure key and the
        arm's parameters, which fix the code) but not the compiler and CasADi version, which
        change the binary and not the layout.
        """
        arm = self.model.params
        doc = {"layout": LAYOUT_VERSION, "structure": list(self.config.structure_key),
               "link_lengths_m": list(arm.link_lengths_m),
               "link_masses_kg": list(arm.link_masses_kg),
               "inertia_convention": arm.inertia_convention,
               "n_w": self.n_w, "n_g": self.n_g, "n_p": self.n_p}
        if arm.payload_kg:
            doc["payload_kg"] = arm.payload_kg
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]

    def library_name(self, prefix: str) -> str:
        """C-identifier name of this structure's compiled library."""
        key = "_".join(str(v) for v in self.config.structure_key)
        return f"{prefix}_{key}".replace("-", "_")

    def gap_closing(self) -> GapClosingNlp | None:
        """Build the gap-closing form fatrop solves; None (logged) where it cannot."""
        cfg = self.config
        if self.derivatives != "compiled":
            LOG.warning("fatrop needs compiled derivatives (derivatives is %r); using IPOPT",
                        self.derivatives)
            return None
        try:
            gap = build_gap_closing_nlp(self.stage, self.terminal, cfg.segments, self.n_p,
                                        self.n_eq, 6, self.library_name("dcnlp_gap"))
        except ConfigurationError as err:
            LOG.warning("%s; using IPOPT", err)
            return None
        return gap

    def segment_function(self, stage: ca.Function) -> ca.Function:
        """``stage`` over one segment's variables ``v = (x_k, u_k, z_k, x_{k+1}, t_f)``.

        Returns ``(v, [g, obstacles, ball]) -> (residuals, the segment's cost)``, the form
        :func:`build_compiled_nlp` differentiates.
        """
        n, size = self.config.segments, self.stage_size
        v = ca.SX.sym("v", size + 7)
        n_obs4 = 4 * self.config.max_obstacles
        ps = ca.SX.sym("ps", 1 + n_obs4 + BALL_STAGE_INPUTS)
        u, tf = v[6:9], v[size + 6]
        eq, ineq = stage(v[0:6], u, v[9:size], v[size:size + 6], tf / n, ps[0],
                         ps[1:1 + n_obs4], ps[1 + n_obs4:])
        cost = 0.5 * tf / n * ca.dot(u, u)
        return ca.Function("segment", [v, ps], [ca.vertcat(eq, ineq), cost])

    def terminal_function(self, n_p: int) -> ca.Function:
        """Return the last node's residual, by :attr:`PlannerConfig.terminal`.

        "intercept": end effector at ``x_N`` minus the ball at ``t_f`` (m); "soft": that,
        then the end effector's velocity minus the ball's (m/s); "rest": the joint rates
        (rad/s).
        """
        x_n, tf, p = ca.SX.sym("x_n", 6), ca.SX.sym("tf"), ca.SX.sym("p", n_p)
        q, qd = x_n[0::2], x_n[1::2]
        if self.config.terminal == "rest":
            return ca.Function("rest", [x_n, tf, p], [qd])
        ball = p[6:9] + p[9:12] * tf + 0.5 * ca.vertcat(0, 0, -p[12]) * tf ** 2
        miss = self.model.fk(q)[2] - ball
        if self.config.terminal == "intercept":
            return ca.Function("intercept", [x_n, tf, p], [miss])
        ball_velocity = p[9:12] + ca.vertcat(0, 0, -p[12]) * tf
        return ca.Function("soft_catch", [x_n, tf, p],
                           [ca.vertcat(miss, self.model.tip_velocity(q, qd) - ball_velocity)])

    def sx_nlp(self, stage: ca.Function, terminal: ca.Function, n_p: int) -> dict:
        """Build the whole NLP as one SX graph (the ``derivatives="sx"`` form)."""
        n = self.config.segments
        params = ca.SX.sym("p", n_p)
        x_start, g, obs = params[0:6], params[12], params[OBSTACLE_PARAMETERS:]
        xs = [ca.SX.sym(f"x{k}", 6) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", 3) for k in range(n)]
        zs = [ca.SX.sym(f"z{k}", self.n_z) for k in range(n)]
        tf = ca.SX.sym("tf")
        h = tf / n
        w: list = []
        cons: list = [xs[0] - x_start]
        cost = 0
        for k in range(n):
            w += [xs[k], us[k], zs[k]]
            cons += list(stage(xs[k], us[k], zs[k], xs[k + 1], h, g, obs,
                               ca.vertcat(params[6:12], k)))
            cost += 0.5 * h * ca.dot(us[k], us[k])
        w += [xs[n], tf]
        cons.append(terminal(xs[n], tf, params))
        return {"x": ca.vertcat(*w), "p": params, "f": cost, "g": ca.vertcat(*cons)}

    # -- packing -------------------------------------------------------------------------

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Split ``w`` into node states ((n+1) x 6), torques (n x 3, N m) and t_f (s)."""
        n, size = self.config.segments, self.stage_size
        body = w[:n * size].reshape(n, size)
        states = np.vstack([body[:, :6], w[n * size:n * size + 6][None, :]])
        return states, body[:, 6:9].copy(), float(w[-1])

    def pack(self, states: np.ndarray, torques: np.ndarray, extras: np.ndarray,
             tf: float) -> np.ndarray:
        """Inverse of :meth:`unpack`, with each stage's interior variables ``extras``."""
        body = np.hstack([states[:-1], torques, extras])
        return np.concatenate([body.ravel(), states[-1], [tf]])

    def parameter_vector(self, request: InterceptRequest, clearance_m: float) -> np.ndarray:
        """Return the NLP parameter vector for ``request`` (layout: module docstring).

        ``clearance_m`` is added to every sphere's radius: it may change between requests.
        """
        slots = []
        for j in range(self.config.max_obstacles):
            if j < len(request.obstacles):
                s = request.obstacles[j]
                slots += [*s.center_m, s.radius_m + clearance_m]
            else:
                slots += [*PARKED_CENTER, 0.0]
        return np.array([*request.start_state, *request.release.position_m,
                         *request.release.velocity_m_s, request.gravity_m_s2, *slots])

    def bounds(self, tf_bounds: tuple[float, float], torque_limit_nm: float | None,
               velocity_limit_rad_s: float | None,
               elbow_rad: tuple[float, float] | None = None,
               catch_rate_rad_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``w`` for one request: t_f window, torques, joint rates, elbow angle.

        In s, N m, rad/s and rad (:func:`~dcnlp_planner.core.rows.elbow_bounds`); a soft
        catch's last node's rates by ``catch_rate_rad_s`` too
        (:attr:`PlannerConfig.catch_rate_limit_rad_s`).
        """
        lbw = np.full(self.n_w, -np.inf)
        ubw = np.full(self.n_w, np.inf)
        lbw[-1], ubw[-1] = tf_bounds
        catch_rate = catch_rate_rad_s
        if catch_rate is not None and self.config.terminal == "soft":
            last = self.n_w - 7 + np.array([1, 3, 5])
            lbw[last], ubw[last] = -catch_rate, catch_rate
        if elbow_rad is not None:
            lbw[self.elbow_columns], ubw[self.elbow_columns] = elbow_rad
        if torque_limit_nm is not None:
            lbw[self.torque_columns] = -torque_limit_nm
            ubw[self.torque_columns] = torque_limit_nm
        if velocity_limit_rad_s is not None:
            lbw[self.rate_columns] = -velocity_limit_rad_s
            ubw[self.rate_columns] = velocity_limit_rad_s
        return lbw, ubw

    def radius_parameters(self) -> np.ndarray:
        """Return where each slot's radius (with the clearance, m) lies in ``p``."""
        return OBSTACLE_PARAMETERS + 4 * np.arange(self.config.max_obstacles) + 3

    def obstacle_row_slots(self) -> np.ndarray:
        """Return the obstacle slot of each row of one stage's obstacle block.

        The block is ordered (path state, slot, body part), three body parts a slot (joint
        2, joint 3 and the end effector, or links 1-3), as
        :func:`~dcnlp_planner.core.rows.obstacle_terms` writes it.
        """
        slots = self.config.max_obstacles
        # The ball's rows, after the spheres', and the gripper's belong to no slot
        # (BALL_SLOT, GRIP_SLOT).
        return np.concatenate([np.tile(np.repeat(np.arange(slots), 3),
                                       self.path_points_per_stage),
                               np.full(self.ball_rows_per_stage, BALL_SLOT),
                               np.full(self.grip_rows_per_stage, GRIP_SLOT)])

    @property
    def sphere_rows_per_stage(self) -> int:
        """Rows of each stage's inequality block that keep the arm off the spheres (first)."""
        return 3 * self.config.max_obstacles * self.path_points_per_stage

    def adopt_multipliers(self, lam_g: np.ndarray) -> np.ndarray | None:
        """Return constraint multipliers of this NLP or of a twin in this NLP's layout, or None.

        The twin differs from this NLP in ``max_obstacles`` only (same segments, scheme,
        collision and dynamics), so its rows are this one's with more or fewer obstacle
        slots in each stage's block. Shared slots keep their multipliers, slots this NLP
        adds get zero; None when ``lam_g`` cannot be such a twin's. Multipliers already in
        this layout come back as they are.
        """
        lam_g = np.asarray(lam_g, dtype=float).ravel()
        if lam_g.size == self.n_g:
            return lam_g
        if self.grip_rows_per_stage:
            return None  # a stop's NLP has no twin
        n, pts, slots = self.config.segments, self.path_points_per_stage, self.config.max_obstacles
        end = self.n_terminal
        body = lam_g.size - 6 - end
        if body < 0 or body % n:
            return None
        balls = self.ball_rows_per_stage
        rows = body // n - self.n_eq - balls
        if rows < 0 or rows % (3 * pts):
            return None
        theirs = rows // (3 * pts)
        stages = lam_g[6:lam_g.size - end].reshape(n, -1)
        # Each stage's obstacle block is ordered (path state, slot, body part), then the
        # ball's rows (the same in both).
        spheres = stages[:, self.n_eq:self.n_eq + 3 * pts * theirs]
        obstacle = spheres.reshape(n, pts, theirs, 3)
        mine = np.zeros((n, pts, slots, 3))
        shared = min(theirs, slots)
        mine[:, :, :shared] = obstacle[:, :, :shared]
        return np.concatenate([lam_g[:6], np.hstack([stages[:, :self.n_eq],
                                                     mine.reshape(n, -1),
                                                     stages[:, stages.shape[1] - balls:]
                                                     ]).ravel(),
                               lam_g[lam_g.size - end:]])

    def fit_start(self, start: WarmStart) -> WarmStart | None:
        """Return ``start`` in this NLP's layout, or None when it cannot be put there.

        A start of this NLP is returned as it is; one of a twin that differs only in
        ``max_obstacles`` (a library mapped with slots, used by the obstacle-free twin)
        gets its multipliers resized (:meth:`adopt_multipliers`).
        """
        if start.w.shape != (self.n_w,):
            return None
        if start.lam_g.shape == (self.n_g,):
            return start
        lam_g = self.adopt_multipliers(start.lam_g)
        # Its parameters are the twin's (another length): not comparable with this NLP's.
        return None if lam_g is None else replace(start, lam_g=lam_g, parameters=None)

    def zero_multipliers(self, w: np.ndarray) -> WarmStart:
        """Return a primal-only start at ``w``: IPOPT's default barrier start from it."""
        return WarmStart(np.asarray(w, dtype=float), np.zeros(self.n_w), np.zeros(self.n_g))
