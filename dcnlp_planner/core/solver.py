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

"""The interception NLP, built once per structure and solved many times, warm-started.

Decision variables are ordered stage-wise, ``w = [x_0, u_0, x_1, u_1, ..., x_n, t_f]``, and
constraints follow the same stages, so the constraint Jacobian is block-banded as the paper's
Table 1 shows (plus the dense ``t_f`` column). Every per-request value is an NLP parameter:

``p = [x_start (6), p0 (3, m), v0 (3, m/s), g (m/s^2), obstacles (4 x max_obstacles)]``

where each obstacle slot is ``[cx, cy, cz, r]`` with ``r`` the radius plus clearance (m); an
unused slot has ``r = 0`` and a far-away centre, which makes its constraints inactive.
Bounds on ``t_f`` and on torques are passed at call time, so they are per-request too.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import logging
import math
import time

import casadi as ca
import numpy as np

from dcnlp_planner.core.compiled import build_compiled_nlp
from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.core.gapclosing import build_gap_closing_nlp
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, validate_request
from dcnlp_planner.core.transcription import make_transcription
from dcnlp_planner.core.verification import OpenLoopSimulator, min_clearance_along

LOG = logging.getLogger(__name__)

# Where unused obstacle slots sit (m): far from anything the arm can reach.
_PARKED_CENTER = (0.0, 0.0, 1.0e3)
_STATUS_WORDS = {
    "Solve_Succeeded": "solved",
    "Solved_To_Acceptable_Level": "solved",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Maximum_WallTime_Exceeded": "time_limit",
}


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


#: A request whose NLP parameters (m, m/s, rad) all moved less than this, and whose t_f
#: window moved less than _CLOSE_TF_S, gets the full primal-dual warm start; any other starts
#: from the cold guess. Measured: a 3 cm move re-solves in 4 iterations primal-dual; the ball
#: seen 0.15 s later takes 235 iterations primal-dual, 18 primal-only and 21 cold.
_CLOSE_PARAMETERS = 0.05
_CLOSE_TF_S = 0.02


@dataclass(frozen=True)
class Solution:
    """A plan and how good it is.

    Arrays: ``t_s`` (n+1), ``q``/``qd`` (n+1 x 3, rad, rad/s), ``tau`` (n x 3, N m, one held
    torque per segment). Distances in m, times in s.
    """

    status: str
    message: str
    scheme: str
    collision: str
    segments: int
    tf_s: float
    cost: float
    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    intercept_point_m: np.ndarray
    intercept_error_m: float
    planned_miss_m: float
    min_clearance_m: float
    clearances_m: tuple[float, ...]
    max_constraint_violation: float
    solve_time_s: float
    iterations: int
    warm_started: bool
    request: InterceptRequest
    warm_start: WarmStart
    costates: np.ndarray
    obstacle_multipliers: np.ndarray
    fallback_used: bool = False
    #: dJ/dR of each obstacle (J per m), from the multipliers of its constraints.
    dcost_dradius: tuple[float, ...] = ()
    #: Which NLP solver produced the plan ("fatrop", or "ipopt" also after a fatrop failure).
    nlp_solver: str = "ipopt"
    #: The point the (final) solve started from. With ``warm_started`` it is all that
    #: :meth:`InterceptPlanner.solve_from_start` needs to reproduce this plan exactly.
    initial: WarmStart | None = None

    @property
    def succeeded(self) -> bool:
        return self.status == "solved"

    def to_dict(self) -> dict:
        """Return the public JSON contract of ``solve --json`` (names are kept stable)."""
        def finite_or_none(v: float):
            return float(v) if math.isfinite(v) else None
        return {
            "status": self.status,
            "message": self.message,
            "scheme": self.scheme,
            "collision": self.collision,
            "segments": self.segments,
            "tf": self.tf_s,
            "cost": self.cost,
            "t": self.t_s.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "tau": self.tau.tolist(),
            "intercept_point": self.intercept_point_m.tolist(),
            "intercept_error_m": self.intercept_error_m,
            "planned_miss_m": self.planned_miss_m,
            "min_clearance_m": finite_or_none(self.min_clearance_m),
            "clearances_m": [float(c) for c in self.clearances_m],
            "max_constraint_violation": self.max_constraint_violation,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "warm_started": self.warm_started,
            "fallback_used": self.fallback_used,
            "nlp_solver": self.nlp_solver,
            "costates_layout": "segments x 6: multiplier of segment k's defect, paper state order",
            "costates": self.costates.tolist(),
            "obstacle_multipliers": self.obstacle_multipliers.tolist(),
            "dcost_dradius": [float(v) for v in self.dcost_dradius],
        }


def _ipopt_options(config: PlannerConfig, warm: bool) -> dict:
    opts = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "ipopt.tol": config.tol,
        "ipopt.max_iter": config.max_iter,
        "ipopt.max_cpu_time": config.max_cpu_time_s,
        "ipopt.linear_solver": "mumps",
    }
    if warm:
        # Start close to the previous optimum: keep its multipliers and a small barrier.
        opts.update({
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-5,
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_bound_frac": 1e-9,
            "ipopt.warm_start_slack_bound_push": 1e-9,
            "ipopt.warm_start_slack_bound_frac": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            # A warm start that has not converged by then is not going to be quick: fall
            # back to the cold guess instead (InterceptPlanner.solve does).
            "ipopt.max_iter": min(config.max_iter, config.warm_max_iter),
        })
    for key, value in config.ipopt_options:
        opts[key if key.startswith("ipopt.") else "ipopt." + key] = value
    return opts


def _fatrop_options(config: PlannerConfig, warm: bool) -> dict:
    # A larger first barrier than fatrop's 0.1: measured on the Table 2 cases and 36 random
    # requests, it needs fewer iterations and, with 4 slots at Rs = 0.8, it no longer ends in
    # a minimum 3x above IPOPT's.
    opts = {"tol": config.tol, "max_iter": config.max_iter, "print_level": 0, "mu_init": 1.0}
    if warm:
        # As for IPOPT: start near the previous optimum with a small barrier.
        opts.update({"mu_init": 1e-6, "bound_push": 1e-9, "bound_frac": 1e-9,
                     "max_iter": min(config.max_iter, config.warm_max_iter)})
    return {"print_time": False, "fatrop": opts}


class InterceptPlanner:
    """Builds the NLP for one :class:`PlannerConfig` and solves requests against it.

    >>> planner = InterceptPlanner(PlannerConfig())
    >>> sol = planner.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))))
    """

    def __init__(self, config: PlannerConfig | None = None, model: ArmModel | None = None,
                 *, verify: bool = True) -> None:
        self.config = config if config is not None else PlannerConfig()
        self.model = model if model is not None else ArmModel()
        self.scheme = make_transcription(self.config.scheme)
        self.verify = verify
        self._last: WarmStart | None = None
        started = time.perf_counter()
        self._build()
        self.simulator = OpenLoopSimulator(self.model, self.config.segments) if verify else None
        self.build_time_s = time.perf_counter() - started
        LOG.info("built %s/%s NLP with n=%d in %.2f s", self.config.scheme,
                 self.config.collision, self.config.segments, self.build_time_s)

    # -- construction ----------------------------------------------------------------------

    def _obstacle_terms(self, x, obs) -> list:
        """Squared distance minus squared radius (m^2) for each obstacle slot and body part."""
        cfg, model = self.config, self.model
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

    def _stage_function(self) -> ca.Function:
        """One segment's residuals: ``(x_k, u_k, z_k, x_next, h, g, obs) -> (eq, ineq)``.

        ``z_k`` holds the scheme's interior states and, with implicit dynamics, one
        acceleration (3) per dynamics evaluation. The last 6 rows of ``eq`` are the defect.
        """
        cfg, model, scheme = self.config, self.model, self.scheme
        n_int = len(scheme.interior_fractions)
        calls: list[float] = []

        def probe(x, fraction):
            calls.append(fraction)
            return ca.SX.zeros(6)
        scheme.segment(probe, ca.SX.sym("a", 6), [ca.SX.sym("b", 6)] * n_int,
                       ca.SX.sym("c", 6), ca.SX.sym("h"))
        n_acc = len(calls) if cfg.dynamics == "implicit" else 0
        self._interior_fractions = scheme.interior_fractions
        self._acceleration_fractions = tuple(calls) if n_acc else ()

        x_k, x_next, u = ca.SX.sym("x_k", 6), ca.SX.sym("x_next", 6), ca.SX.sym("u", 3)
        h, g = ca.SX.sym("h"), ca.SX.sym("g")
        obs = ca.SX.sym("obstacles", 4 * cfg.max_obstacles)
        z = ca.SX.sym("z", 6 * n_int + 3 * n_acc)
        interior = [z[6 * i:6 * i + 6] for i in range(n_int)]
        accels = [z[6 * n_int + 3 * j:6 * n_int + 3 * j + 3] for j in range(n_acc)]
        id_residuals: list = []

        def f(x, fraction):
            if cfg.dynamics == "explicit":
                return model.forward_dynamics(x, u, g)
            a = accels[len(id_residuals)]
            id_residuals.append(model.inverse_dynamics(x[0::2], x[1::2], a, g) - u)
            out = ca.SX.zeros(6)
            out[0::2], out[1::2] = x[1::2], a
            return out

        residuals = scheme.segment(f, x_k, interior, x_next, h)
        path_states = (interior if cfg.collision == "links" else []) + [x_next]
        ineq = [t for xp in path_states for t in self._obstacle_terms(xp, obs)]
        eq = ca.vertcat(*id_residuals, *residuals)
        return ca.Function("stage", [x_k, u, z, x_next, h, g, obs],
                           [eq, ca.vertcat(*ineq) if ineq else ca.SX(0, 1)],
                           ["x_k", "u_k", "z_k", "x_next", "h", "g", "obstacles"], ["eq", "ineq"])

    def _build(self) -> None:
        cfg = self.config
        n, n_obs = cfg.segments, cfg.max_obstacles
        stage = self._stage_function()
        n_z = stage.size1_in(2)
        self._n_z = n_z
        self._stage_size = 9 + n_z
        self._n_w = n * self._stage_size + 7
        n_eq, n_ineq = stage.size1_out(0), stage.size1_out(1)
        kinds = ([("start", 6)]
                 + [("collocation", n_eq - 6), ("defect", 6), ("obstacle", n_ineq)] * n
                 + [("intercept", 3)])
        lbg, ubg, self._defect_rows, self._obstacle_rows = [], [], [], []
        row = 0
        for kind, size in kinds:
            lo, hi = (0.0, math.inf) if kind == "obstacle" else (0.0, 0.0)
            lbg += [lo] * size
            ubg += [hi] * size
            if kind == "defect":
                self._defect_rows.append(np.arange(row, row + size))
            elif kind == "obstacle" and size:
                self._obstacle_rows.append(np.arange(row, row + size))
            row += size
        self._n_g = row
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        n_p = 13 + 4 * n_obs
        # Bounded columns of w, set per request in _solve_from: torques, and the joint rates
        # of every node and interior (midpoint) state. x_0's rates are left out: the start
        # constraint fixes them, and validate_request checks them against the limit.
        k = np.arange(n)[:, None] * self._stage_size
        self._torque_columns = (k + np.arange(6, 9)).ravel()
        offsets = [0] + [9 + 6 * i for i in range(len(self._interior_fractions))]
        rates = (k + np.array([o + j for o in offsets for j in (1, 3, 5)])).ravel()
        self._rate_columns = np.concatenate([rates[3:],
                                             n * self._stage_size + np.array([1, 3, 5])])
        terminal = self._terminal_function(n_p)

        self.derivatives = cfg.derivatives
        self.derivatives_cached = False
        nlp, extra = None, {}
        if cfg.derivatives == "compiled":
            try:
                compiled = build_compiled_nlp(self._segment_function(stage), terminal, n, n_p,
                                              self._library_name("dcnlp"))
            except ConfigurationError as err:
                LOG.warning("%s; evaluating derivatives in CasADi's virtual machine instead",
                            err)
                self.derivatives = "sx"
            else:
                nlp, extra, self._constraints = (compiled.nlp, compiled.options,
                                                 compiled.constraints)
                self.derivatives_cached = compiled.cached
        if nlp is None:
            nlp = self._sx_nlp(stage, terminal, n_p)
            self._constraints = ca.Function("constraints", [nlp["x"], nlp["p"]], [nlp["g"]])
        self._solver_cold = ca.nlpsol("dcnlp_cold", "ipopt", nlp,
                                      {**_ipopt_options(cfg, False), **extra})
        self._solver_warm = ca.nlpsol("dcnlp_warm", "ipopt", nlp,
                                      {**_ipopt_options(cfg, True), **extra})
        self.nlp_solver = "ipopt"
        self._gap = None
        if cfg.nlp_solver == "fatrop":
            self._build_fatrop(stage, terminal, n_eq, n_p)

    def _library_name(self, prefix: str) -> str:
        """C-identifier name of this structure's compiled library."""
        key = "_".join(str(v) for v in self.config.structure_key)
        return f"{prefix}_{key}".replace("-", "_")

    def _build_fatrop(self, stage: ca.Function, terminal: ca.Function, n_eq: int,
                      n_p: int) -> None:
        """Build the gap-closing form for fatrop; IPOPT (built above) stays the fallback."""
        cfg = self.config
        if self.derivatives != "compiled":
            LOG.warning("fatrop needs compiled derivatives (derivatives is %r); using IPOPT",
                        self.derivatives)
            return
        try:
            gap = build_gap_closing_nlp(stage, terminal, cfg.segments, n_p, n_eq, 6,
                                        self._library_name("dcnlp_gap"))
        except ConfigurationError as err:
            LOG.warning("%s; using IPOPT", err)
            return
        self._gap = gap
        self.nlp_solver = "fatrop"
        self.derivatives_cached = self.derivatives_cached and gap.cached
        self._fatrop_cold = ca.nlpsol("dcnlp_fatrop_cold", "fatrop", gap.nlp,
                                      {**gap.options, **_fatrop_options(cfg, False)})
        self._fatrop_warm = ca.nlpsol("dcnlp_fatrop_warm", "fatrop", gap.nlp,
                                      {**gap.options, **_fatrop_options(cfg, True)})

    def _segment_function(self, stage: ca.Function) -> ca.Function:
        """``stage`` over one segment's variables ``v = (x_k, u_k, z_k, x_{k+1}, t_f)``.

        Returns ``(v, [g, obstacles]) -> (residuals, the segment's cost)``, the form
        :func:`build_compiled_nlp` differentiates.
        """
        n, size = self.config.segments, self._stage_size
        v = ca.SX.sym("v", size + 7)
        ps = ca.SX.sym("ps", 1 + 4 * self.config.max_obstacles)
        u, tf = v[6:9], v[size + 6]
        eq, ineq = stage(v[0:6], u, v[9:size], v[size:size + 6], tf / n, ps[0], ps[1:])
        cost = 0.5 * tf / n * ca.dot(u, u)
        return ca.Function("segment", [v, ps], [ca.vertcat(eq, ineq), cost])

    def _terminal_function(self, n_p: int) -> ca.Function:
        """Intercept residual (m): end effector at ``x_N`` minus the ball at ``t_f``."""
        x_n, tf, p = ca.SX.sym("x_n", 6), ca.SX.sym("tf"), ca.SX.sym("p", n_p)
        ball = p[6:9] + p[9:12] * tf + 0.5 * ca.vertcat(0, 0, -p[12]) * tf ** 2
        return ca.Function("intercept", [x_n, tf, p], [self.model.fk(x_n[0::2])[2] - ball])

    def _sx_nlp(self, stage: ca.Function, terminal: ca.Function, n_p: int) -> dict:
        """Build the whole NLP as one SX graph (the ``derivatives="sx"`` form)."""
        n = self.config.segments
        params = ca.SX.sym("p", n_p)
        x_start, g, obs = params[0:6], params[12], params[13:]
        xs = [ca.SX.sym(f"x{k}", 6) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", 3) for k in range(n)]
        zs = [ca.SX.sym(f"z{k}", self._n_z) for k in range(n)]
        tf = ca.SX.sym("tf")
        h = tf / n
        w: list = []
        cons: list = [xs[0] - x_start]
        cost = 0
        for k in range(n):
            w += [xs[k], us[k], zs[k]]
            cons += list(stage(xs[k], us[k], zs[k], xs[k + 1], h, g, obs))
            cost += 0.5 * h * ca.dot(us[k], us[k])
        w += [xs[n], tf]
        cons.append(terminal(xs[n], tf, params))
        return {"x": ca.vertcat(*w), "p": params, "f": cost, "g": ca.vertcat(*cons)}

    # -- packing ---------------------------------------------------------------------------

    def _unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        n, size = self.config.segments, self._stage_size
        body = w[:n * size].reshape(n, size)
        states = np.vstack([body[:, :6], w[n * size:n * size + 6][None, :]])
        return states, body[:, 6:9].copy(), float(w[-1])

    def _pack(self, states: np.ndarray, torques: np.ndarray, extras: np.ndarray,
              tf: float) -> np.ndarray:
        body = np.hstack([states[:-1], torques, extras])
        return np.concatenate([body.ravel(), states[-1], [tf]])

    def parameter_vector(self, request: InterceptRequest) -> np.ndarray:
        """Return the NLP parameter vector for ``request`` (layout: module docstring)."""
        slots = []
        for j in range(self.config.max_obstacles):
            if j < len(request.obstacles):
                s = request.obstacles[j]
                slots += [*s.center_m, s.radius_m + self.config.clearance_m]
            else:
                slots += [*_PARKED_CENTER, 0.0]
        return np.array([*request.start_state, *request.release.position_m,
                         *request.release.velocity_m_s, request.gravity_m_s2, *slots])

    # -- initial guesses ---------------------------------------------------------------------

    def cold_guess(self, request: InterceptRequest, tf_bounds: tuple[float, float],
                   tf_fraction: float = 0.95, elbow: int | None = None,
                   bump_rad=None) -> WarmStart:
        """Guess smoothly: cubic joint motion from the start to an IK solution at the ball.

        ``tf_fraction`` places the guessed t_f inside the reach window; ``elbow`` chooses the
        IK branch (None: the one nearer the start configuration); ``bump_rad`` (3) adds
        ``bump sin(pi t / t_f)`` to the joint angles, for diverse multistart guesses.
        """
        bump = np.zeros(3) if bump_rad is None else np.asarray(bump_rad, dtype=float)
        n = self.config.segments
        lo, hi = tf_bounds
        tf = lo + tf_fraction * (hi - lo)
        x0 = np.asarray(request.start_state)
        q0, qd0 = x0[0::2], x0[1::2]
        ball = request.release.position_at(tf, request.gravity_m_s2)
        options = []
        for e in ((1, -1) if elbow is None else (elbow,)):
            qf = self.model.inverse_kinematics(ball, theta1_hint=float(q0[0]), elbow=e)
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
        torques = np.array([np.asarray(self.model.inverse_dynamics(
            qm[k], qdm[k], qddm[k], g)).ravel() for k in range(n)])
        extras = [state((np.arange(n) + f) / n) for f in self._interior_fractions]
        extras += [cubic((np.arange(n) + f) / n)[2] for f in self._acceleration_fractions]
        extra = np.hstack(extras) if extras else np.zeros((n, 0))
        w = self._pack(states, torques, extra, tf)
        return WarmStart(w, np.zeros(self._n_w), np.zeros(self._n_g))

    # -- solving ---------------------------------------------------------------------------

    @property
    def last_warm_start(self) -> WarmStart | None:
        """Primal-dual point of the last successful solve (None before the first)."""
        return self._last

    def reset(self) -> None:
        """Forget the warm start, so the next solve starts cold."""
        self._last = None

    def solve(self, request: InterceptRequest, *, warm: bool = True,
              initial: WarmStart | None = None, fallback: bool = True) -> Solution:
        """Plan an interception for ``request``.

        Starts from ``initial`` if given, else from the last successful solution when
        ``warm`` (and one exists), else from :meth:`cold_guess`. A warm start far from the
        new optimum can stall IPOPT's small initial barrier; with ``fallback`` such a failure
        is retried once from the cold guess (``Solution.fallback_used`` says so). Invalid
        requests raise the package's errors; numerical failures come back as a Solution whose
        ``status`` says so.
        """
        tf_bounds = validate_request(self.model, self.config, request)
        warm_started = initial is not None or (warm and self._last is not None)
        start = initial if initial is not None else (
            self._last if warm_started else self.cold_guess(request, tf_bounds))
        if initial is None and warm_started and not self._is_close(start, request, tf_bounds):
            # Measured: from another ball's optimum IPOPT needs 17-93 iterations, from the
            # cold guess built for this ball 20-34. Predictable latency wins.
            warm_started = False
            start = self.cold_guess(request, tf_bounds)
        sol = self._solve_from(request, tf_bounds, start, warm_started)
        if fallback and warm_started and not sol.succeeded:
            LOG.info("warm start ended %s; retrying cold", sol.status)
            cold = self._solve_from(request, tf_bounds, self.cold_guess(request, tf_bounds),
                                    False)
            sol = replace(cold, solve_time_s=cold.solve_time_s + sol.solve_time_s,
                          fallback_used=True)
        return sol

    def _is_close(self, start: WarmStart, request: InterceptRequest,
                  tf_bounds: tuple[float, float]) -> bool:
        if start.parameters is None or start.tf_bounds is None:
            return False
        moved = np.max(np.abs(self.parameter_vector(request) - start.parameters))
        shifted = max(abs(a - b) for a, b in zip(tf_bounds, start.tf_bounds))
        return bool(moved < _CLOSE_PARAMETERS and shifted < _CLOSE_TF_S)

    def solve_from_guess(self, request: InterceptRequest, guess: WarmStart) -> Solution:
        """Solve from ``guess`` as a cold start (its multipliers are ignored)."""
        primal = WarmStart(guess.w, np.zeros(self._n_w), np.zeros(self._n_g))
        return self.solve_from_start(request, primal, warm=False)

    def solve_from_start(self, request: InterceptRequest, start: WarmStart, *,
                         warm: bool) -> Solution:
        """Solve from exactly ``start`` with the warm (or cold) solver options, no fallback.

        Given a plan's ``initial`` and ``warm_started``, this repeats its solve step for
        step: the offline replay uses it so that its verdict does not depend on which warm
        start a busy node happened to have.
        """
        bounds = validate_request(self.model, self.config, request)
        if start.w.shape != (self._n_w,) or start.lam_g.shape != (self._n_g,):
            raise ConfigurationError(
                f"a start of {start.w.size} variables and {start.lam_g.size} constraints does "
                f"not fit this NLP ({self._n_w} and {self._n_g}): it was recorded with "
                "another structure (segments, scheme, collision or max_obstacles)")
        return self._solve_from(request, bounds, start, warm)

    def _solve_from(self, request: InterceptRequest, tf_bounds: tuple[float, float],
                    start: WarmStart, warm_started: bool) -> Solution:
        # Without multipliers a warm start is primal only: IPOPT's default barrier start.
        dual = warm_started and bool(np.any(start.lam_g) or np.any(start.lam_w))
        solver = self._solver_warm if dual else self._solver_cold
        p = self.parameter_vector(request)
        lbw = np.full(self._n_w, -np.inf)
        ubw = np.full(self._n_w, np.inf)
        lbw[-1], ubw[-1] = tf_bounds
        if self.config.torque_limit_nm is not None:
            lbw[self._torque_columns] = -self.config.torque_limit_nm
            ubw[self._torque_columns] = self.config.torque_limit_nm
        if self.config.velocity_limit_rad_s is not None:
            lbw[self._rate_columns] = -self.config.velocity_limit_rad_s
            ubw[self._rate_columns] = self.config.velocity_limit_rad_s
        w0 = np.clip(start.w, lbw, ubw)
        spent = 0.0
        if self._gap is not None:
            result, stats, spent = self._run_fatrop(w0, p, lbw, ubw, warm_started)
            if stats["success"] or stats["return_status"] == "Maximum_CpuTime_Exceeded":
                return self._finish(request, result, stats, spent, warm_started, p, lbw, ubw,
                                    tf_bounds, start)
            LOG.info("fatrop ended %s after %d iterations; solving with IPOPT",
                     stats["return_status"], stats["iter_count"])
        began = time.perf_counter()
        result = solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=self._lbg, ubg=self._ubg,
                        lam_x0=start.lam_w, lam_g0=start.lam_g)
        elapsed = time.perf_counter() - began + spent
        stats = dict(solver.stats(), solver="ipopt")
        return self._finish(request, result, stats, elapsed, warm_started, p, lbw, ubw,
                            tf_bounds, start)

    def _run_fatrop(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
                    warm: bool) -> tuple[dict, dict, float]:
        """Solve the gap-closing form; the result comes back in the planner's layout."""
        gap = self._gap
        lbx, ubx = lbw[gap.to_gap], ubw[gap.to_gap]
        # t_f is bounded on its first copy only: the gap rows tie the others to it.
        lbx[gap.tf_columns[1:]], ubx[gap.tf_columns[1:]] = -np.inf, np.inf
        solver = self._fatrop_warm if warm else self._fatrop_cold
        began, cpu = time.perf_counter(), time.process_time()
        out = solver(x0=w0[gap.to_gap], p=p, lbx=lbx, ubx=ubx, lbg=gap.lbg, ubg=gap.ubg)
        elapsed, cpu = time.perf_counter() - began, time.process_time() - cpu
        raw = solver.stats()
        x_gap = np.asarray(out["x"]).ravel()
        lam_x_gap = np.asarray(out["lam_x"]).ravel()
        lam_x = lam_x_gap[gap.from_gap]
        lam_x[-1] = lam_x_gap[gap.tf_columns].sum()
        result = {"x": x_gap[gap.from_gap], "f": out["f"], "lam_x": lam_x,
                  "lam_g": np.asarray(gap.multipliers(x_gap, p, out["lam_g"])).ravel()}
        iterations = int(raw.get("iter_count", 0))
        success = bool(raw.get("success", False))
        if cpu > self.config.max_cpu_time_s:
            # fatrop has no CPU-time limit of its own: a plan that took longer is not used.
            success, status = False, "Maximum_CpuTime_Exceeded"
        elif success:
            status = "Solve_Succeeded"
        elif iterations >= (min(self.config.max_iter, self.config.warm_max_iter) if warm
                            else self.config.max_iter):
            status = "Maximum_Iterations_Exceeded"
        else:
            status = f"fatrop_return_{raw.get('return_status', 'unknown')}"
        stats = {"success": success, "return_status": status, "iter_count": iterations,
                 "solver": "fatrop"}
        return result, stats, elapsed

    def _finish(self, request, result, stats, elapsed, warm_started, p, lbw, ubw,
                tf_bounds, start: WarmStart) -> Solution:
        cfg = self.config
        w = np.asarray(result["x"]).ravel()
        lam_w = np.asarray(result["lam_x"]).ravel()
        lam_g = np.asarray(result["lam_g"]).ravel()
        states, torques, tf = self._unpack(w)
        g_val = np.asarray(self._constraints(w, p)).ravel()
        violation = float(max(0.0, np.max(self._lbg - g_val), np.max(g_val - self._ubg),
                              np.max(lbw - w), np.max(w - ubw)))
        return_status = stats.get("return_status", "unknown")
        status = _STATUS_WORDS.get(return_status, "failed")
        if status == "solved" and violation > 1e-6:
            status = "failed"
        t = np.linspace(0.0, tf, cfg.segments + 1)
        ball = request.release.position_at(tf, request.gravity_m_s2)
        ee = self.model.end_effector(states[-1, 0::2])
        planned_miss = float(np.linalg.norm(ee - ball))
        error, clearances = math.nan, tuple(math.inf for _ in request.obstacles)
        if self.simulator is not None and np.all(np.isfinite(w)):
            sim = self.simulator.simulate(request.start_state, torques, tf, request.gravity_m_s2)
            error = float(np.linalg.norm(self.model.end_effector(sim.final_state[0::2]) - ball))
            clearances = tuple(float(c) for c in min_clearance_along(
                self.model, sim.states, request.obstacles, cfg.collision))
        costates = np.array([lam_g[rows] for rows in self._defect_rows])
        obstacle_mult = self._obstacle_multipliers(lam_g, len(request.obstacles))
        # Each constraint is d^2 - r^2 >= 0 with r = R + clearance, so dJ/dR = 2 r sum(mu).
        sensitivity = tuple(
            2.0 * (o.radius_m + cfg.clearance_m) * float(obstacle_mult[:, j].sum())
            for j, o in enumerate(request.obstacles))
        iterations = int(stats.get("iter_count", 0))
        point = WarmStart(w, lam_w, lam_g, p, tuple(tf_bounds))
        if status == "solved":
            self._last = point
            message = (f"intercept at t_f = {tf:.4f} s with J = {float(result['f']):.4f} "
                       f"after {iterations} iterations")
        else:
            message = f"IPOPT returned {return_status}; the plan is not usable"
        return Solution(
            status=status, message=message, scheme=cfg.scheme, collision=cfg.collision,
            segments=cfg.segments, tf_s=tf, cost=float(result["f"]), t_s=t,
            q=states[:, 0::2].copy(), qd=states[:, 1::2].copy(), tau=torques,
            intercept_point_m=ball, intercept_error_m=error, planned_miss_m=planned_miss,
            min_clearance_m=min(clearances, default=math.inf), clearances_m=clearances,
            max_constraint_violation=violation, solve_time_s=elapsed,
            iterations=iterations, warm_started=warm_started,
            request=request, warm_start=point, costates=costates,
            obstacle_multipliers=obstacle_mult, dcost_dradius=sensitivity,
            nlp_solver=stats.get("solver", "ipopt"), initial=start)

    def _obstacle_multipliers(self, lam_g: np.ndarray, count: int) -> np.ndarray:
        """Multipliers (>= 0) of the obstacle constraints: rows path points, cols obstacles."""
        if not self._obstacle_rows or count == 0:
            return np.zeros((0, count))
        n_obs = self.config.max_obstacles
        # Each stage's block is ordered (path state, obstacle slot, body part); the three
        # body parts are joint 2, joint 3, end effector (points) or links 1-3 (links).
        blocks = [np.asarray(lam_g[rows]).reshape(-1, n_obs, 3)[:, :count].sum(axis=2)
                  for rows in self._obstacle_rows]
        blocks = np.vstack(blocks)
        # IPOPT's sign: lam_g <= 0 at an active lower bound; report the magnitude.
        return -blocks
