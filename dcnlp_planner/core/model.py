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

"""The paper's three-link arm: forward kinematics (eq. 9) and Lagrange-Euler dynamics (eqs. 1-6).

Frames (all right-handed, SI units):

* Frame 0 is the base: z up, so gravity acts along -z (eq. 3).
* Joint 1 turns about z0; link 1 lies in the horizontal plane.
* Joints 2 and 3 turn about an axis *collinear with link 1*; links 2 and 3 swing in the plane
  normal to link 1 through joint 2. That is what eq. (9) describes.
* Frame i is fixed to link i at its *distal* end with x_i along the link (proximal -> distal).

Because joint 2's axis is collinear with link 1, no strict Denavit-Hartenberg table can keep
link 1 on its frame's x axis (D-H demands x_i normal to z_i). The paper defines
``Q_i = d(A_i)/d(theta_i) * A_i^-1`` for general link transforms, so we use general
homogeneous transforms ``A_i(theta_i)``; the Lagrange-Euler sums are then exactly the paper's.

Pseudo-inertia (eq. 1): in a distal frame a slim uniform rod from joint i to joint i+1 spans
x in [-L, 0], so its first moment is ``-m L / 2``. Eq. (1) as printed (``+m L / 2``) places the
rod one link length *beyond* its joint; it is right only for a proximal frame. The physical
convention is the default; ``inertia_convention="printed"`` keeps the paper's literal matrix.

Sum limits: ``U_ij`` as printed (``0 <= j < i``) drops the diagonal terms and makes D singular;
we use ``j <= i`` as in Fu, Gonzalez and Lee, which the paper follows.

The state is ordered as in the paper: ``x = [theta1, w1, theta2, w2, theta3, w3]`` (rad, rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import casadi as ca
import numpy as np

from dcnlp_planner.core.compiled import BufferedFunction, compiled_or_virtual
from dcnlp_planner.errors import ConfigurationError, UnreachableTargetError

INERTIA_CONVENTIONS = ("physical", "printed")
STANDARD_GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class ArmParameters:
    """Geometry and mass of the arm (paper: every link 1 m and 1 kg)."""

    link_lengths_m: tuple[float, float, float] = (1.0, 1.0, 1.0)
    link_masses_kg: tuple[float, float, float] = (1.0, 1.0, 1.0)
    inertia_convention: str = "physical"
    #: A point mass (kg) at the end effector: the caught ball, carried to rest.
    payload_kg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("link_lengths_m", "link_masses_kg"):
            values = getattr(self, name)
            if len(values) != 3 or not all(
                    isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
                raise ConfigurationError(
                    f"{name} must be three positive finite numbers, got {values!r}")
        if (isinstance(self.payload_kg, bool) or not isinstance(self.payload_kg, (int, float))
                or not math.isfinite(self.payload_kg) or self.payload_kg < 0):
            raise ConfigurationError(
                f"payload_kg must be a finite mass >= 0 kg, got {self.payload_kg!r}")
        if self.inertia_convention not in INERTIA_CONVENTIONS:
            raise ConfigurationError(
                f"inertia_convention must be one of {INERTIA_CONVENTIONS}, "
                f"got {self.inertia_convention!r}")


def q_qd_to_paper_state(q, qd):
    """Interleave joint angles and rates into the paper's state order."""
    if isinstance(q, (ca.SX, ca.MX)):
        return ca.vertcat(q[0], qd[0], q[1], qd[1], q[2], qd[2])
    out = np.empty(np.shape(q)[:-1] + (6,))
    out[..., 0::2] = q
    out[..., 1::2] = qd
    return out


def _rot_z(angle):
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, -s, 0, 0), ca.horzcat(s, c, 0, 0),
                      ca.horzcat(0, 0, 1, 0), ca.horzcat(0, 0, 0, 1))


def _rot_y(angle):
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, 0, s, 0), ca.horzcat(0, 1, 0, 0),
                      ca.horzcat(-s, 0, c, 0), ca.horzcat(0, 0, 0, 1))


def _trans_x(length):
    out = ca.SX.eye(4)
    out[0, 3] = length
    return out


def _inverse_transform(a):
    rot, pos = a[:3, :3], a[:3, 3]
    out = ca.SX.eye(4)
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ pos
    return out


def link_transforms(q, lengths) -> list:
    """Return ``[0A1, 1A2, 2A3]``: each link transform depends on its own joint angle only."""
    # Rz(-pi/2) turns link 2's rest direction to -y1, as eq. (9) has at theta = 0. It is
    # written out exactly: cos(-pi/2) = 6e-17 in floating point would defeat every
    # structural zero downstream and multiply the size of the dynamics expressions.
    turn = ca.SX(np.array([[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0],
                           [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]))
    return [
        _rot_z(q[0]) @ _trans_x(lengths[0]),
        turn @ _rot_y(q[1]) @ _trans_x(lengths[1]),
        _rot_y(q[2]) @ _trans_x(lengths[2]),
    ]


def _lagrange_euler(q, qd, g, lengths, masses, sign, payload=0.0):
    """Eqs. (1)-(4) literally: D from traces of U_ij J_i U_ik^T, T and V of eq. (3)."""
    local = link_transforms(q, lengths)
    world = []
    acc = ca.SX.eye(4)
    for a in local:
        acc = acc @ a
        world.append(acc)
    # Q_j = d(A_j)/d(theta_j) * A_j^-1, as the paper defines it (constant for a z-axis
    # joint in strict D-H, a general 4x4 here).
    q_ops = [ca.jacobian(ca.vec(a), q[j]).reshape((4, 4)) @ _inverse_transform(a)
             for j, a in enumerate(local)]

    def partial(i: int, j: int):
        """U_ij = 0A_{j-1} Q_j {j-1}A_i, zero for j > i (0-based i, j)."""
        if j > i:
            return ca.SX.zeros(4, 4)
        before = ca.SX.eye(4) if j == 0 else world[j - 1]
        after = ca.SX.eye(4)
        for a in local[j:i + 1]:
            after = after @ a
        return before @ q_ops[j] @ after

    pseudo, com_local = [], []
    for length, mass in zip(lengths, masses):
        j_i = ca.SX(4, 4)
        j_i[0, 0] = mass * length ** 2 / 3.0
        j_i[0, 3] = j_i[3, 0] = sign * mass * length / 2.0
        j_i[3, 3] = mass
        pseudo.append(j_i)
        com_local.append(ca.vertcat(sign * length / 2.0, 0, 0, 1))
    if payload:
        # A point mass at frame 3's origin, the end effector: eq. (1)'s pseudo-inertia of a
        # point, added to link 3's.
        pseudo[2][3, 3] += payload
    u = [[partial(i, j) for j in range(3)] for i in range(3)]
    mass_matrix = ca.SX.zeros(3, 3)
    for i in range(3):
        for j in range(i + 1):
            for k in range(i + 1):
                mass_matrix[j, k] += ca.trace(u[i][j] @ pseudo[i] @ u[i][k].T)
    g_vec = ca.vertcat(0, 0, -g, 0)
    potential = 0
    for i in range(3):
        potential -= masses[i] * (g_vec.T @ world[i] @ com_local[i])
    potential -= payload * (g_vec.T @ world[2] @ ca.vertcat(0, 0, 0, 1))
    kinetic = 0.5 * qd.T @ mass_matrix @ qd
    return mass_matrix, kinetic, potential


def _in_plane(q, qd, g, lengths, masses, payload=0.0):
    """Write the same Lagrangian in the arm's own coordinates, with ~10x fewer operations.

    Links 2 and 3 move in the plane normal to link 1 through joint 2, with in-plane
    coordinates (rho along u = (S1, -C1, 0), zeta along -z). A point there moves with
    velocity (psi' rho, rho' - L1 psi', zeta') in the frame (link 1, u, -z), and a slim
    uniform rod between points P and Q has T = m/6 (vP^2 + vP.vQ + vQ^2).
    """
    l1, l2, l3 = lengths
    m1, m2, m3 = masses
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
    c23, s23 = ca.cos(q[1] + q[2]), ca.sin(q[1] + q[2])
    rod_ends = [(0.0, 0.0), (l2 * c2, l2 * s2), (l2 * c2 + l3 * c23, l2 * s2 + l3 * s23)]

    def rate(expr):
        return 0.0 if isinstance(expr, float) else ca.jtimes(expr, q, qd)
    psi_d = qd[0]
    kinetic = 0.5 * m1 * l1 ** 2 / 3.0 * psi_d ** 2
    potential = 0
    rods = ((m2, rod_ends[0], rod_ends[1]), (m3, rod_ends[1], rod_ends[2]))
    for mass, (rp, zp), (rq, zq) in rods:
        rpd, zpd, rqd, zqd = rate(rp), rate(zp), rate(rq), rate(zq)
        kinetic += mass / 6.0 * (
            psi_d ** 2 * (rp * rp + rp * rq + rq * rq + 3 * l1 ** 2)
            + (rpd ** 2 + rpd * rqd + rqd ** 2) + (zpd ** 2 + zpd * zqd + zqd ** 2)
            - 3 * l1 * psi_d * (rpd + rqd))
        potential += mass * g * (-(zp + zq) / 2.0)
    if payload:
        # A point mass at the end effector (rq, zq) of link 3.
        rq, zq = rod_ends[2]
        rqd, zqd = rate(rq), rate(zq)
        kinetic += 0.5 * payload * ((psi_d * rq) ** 2 + (rqd - l1 * psi_d) ** 2 + zqd ** 2)
        potential += payload * g * (-zq)
    mass_matrix = ca.hessian(kinetic, qd)[0]
    return mass_matrix, kinetic, potential


FORMULATIONS = ("in-plane", "lagrange-euler")


class ArmModel:
    """Symbolic kinematics and dynamics of the arm, built once in CasADi SX.

    Every function below is a :class:`casadi.Function`, usable both numerically (pass numpy
    arrays) and symbolically inside an NLP. Gravity ``g`` (m/s^2, acting along -z) is an input
    so that a planner can take it as a per-request parameter.

    ``formulation`` selects how ``mass_matrix``/``bias``/``gravity``/``*_dynamics`` are
    computed. ``"lagrange-euler"`` is the paper's route (eqs. 1-4), always available as the
    ``le_*`` functions; ``"in-plane"`` (default for the physical convention) writes the same
    Lagrangian in the arm's own coordinates with a tenth of the operations, which is what
    makes the NLP's derivatives cheap. The test suite holds both to an independent
    derivation and to each other. The printed convention exists only on the L-E route.
    """

    def __init__(self, params: ArmParameters | None = None,
                 formulation: str | None = None) -> None:
        self.params = params if params is not None else ArmParameters()
        if formulation is None:
            formulation = ("in-plane" if self.params.inertia_convention == "physical"
                           else "lagrange-euler")
        if formulation not in FORMULATIONS:
            raise ConfigurationError(
                f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
        if formulation == "in-plane" and self.params.inertia_convention != "physical":
            raise ConfigurationError(
                "the in-plane formulation models physical rods only; use "
                "formulation='lagrange-euler' with inertia_convention='printed'")
        self.formulation = formulation
        lengths = self.params.link_lengths_m
        masses = self.params.link_masses_kg
        sign = -1.0 if self.params.inertia_convention == "physical" else 1.0

        q, qd, qdd = ca.SX.sym("q", 3), ca.SX.sym("qd", 3), ca.SX.sym("qdd", 3)
        tau, g = ca.SX.sym("tau", 3), ca.SX.sym("g")
        x = q_qd_to_paper_state(q, qd)

        def functions(prefix, mass_matrix, kinetic, potential):
            # Eq. (2) with L = T - V: tau = D qdd + [d(D qd)/dq qd - dT/dq] + dV/dq.
            bias = ca.cse(ca.jacobian(mass_matrix @ qd, q) @ qd - ca.gradient(kinetic, q))
            grav = ca.cse(ca.gradient(potential, q))
            mass_matrix = ca.cse(mass_matrix)
            qdd_fwd = ca.solve(mass_matrix, tau - bias - grav)
            return {
                prefix + "mass_matrix": ca.Function(
                    prefix + "mass_matrix", [q], [mass_matrix], ["q"], ["D"]),
                prefix + "bias": ca.Function(prefix + "bias", [q, qd], [bias], ["q", "qd"], ["h"]),
                prefix + "gravity": ca.Function(
                    prefix + "gravity", [q, g], [grav], ["q", "g"], ["c"]),
                prefix + "inverse_dynamics": ca.Function(
                    prefix + "inverse_dynamics", [q, qd, qdd, g],
                    [ca.cse(mass_matrix @ qdd + bias + grav)], ["q", "qd", "qdd", "g"], ["tau"]),
                prefix + "forward_dynamics": ca.Function(
                    prefix + "forward_dynamics", [x, tau, g],
                    [q_qd_to_paper_state(qd, qdd_fwd)], ["x", "tau", "g"], ["xdot"]),
                prefix + "energy": ca.Function(
                    prefix + "energy", [q, qd, g], [kinetic, potential],
                    ["q", "qd", "g"], ["kinetic", "potential"]),
            }

        payload = float(self.params.payload_kg)
        built = functions("le_", *_lagrange_euler(q, qd, g, lengths, masses, sign, payload))
        if self.params.inertia_convention == "physical":
            built.update(functions("ip_", *_in_plane(q, qd, g, lengths, masses, payload)))
        for name, fn in built.items():
            setattr(self, name, fn)
        chosen = "le_" if formulation == "lagrange-euler" else "ip_"
        for name in ("mass_matrix", "bias", "gravity", "inverse_dynamics", "forward_dynamics",
                     "energy"):
            setattr(self, name, built[chosen + name])

        local = link_transforms(q, lengths)
        world = [local[0], local[0] @ local[1], local[0] @ local[1] @ local[2]]
        points = [world[0][:3, 3], world[1][:3, 3], world[2][:3, 3]]
        self.fk = ca.Function("fk", [q], points, ["q"], ["joint2", "joint3", "end_effector"])
        #: The end effector's velocity (m/s, base frame) at angles ``q`` and rates ``qd``.
        self.tip_velocity = ca.Function("tip_velocity", [q, qd],
                                        [ca.jtimes(points[2], q, qd)], ["q", "qd"], ["v"])
        self._numeric: dict[str, ca.Function] = {}
        self._buffered: dict[tuple[str, int], BufferedFunction] = {}

    # -- numeric conveniences -------------------------------------------------------------

    def numeric(self, name: str) -> ca.Function:
        """Return the function ``name`` (e.g. "forward_dynamics", "fk") compiled for numbers.

        The attributes stay SX functions, for building NLPs. An update evaluates the
        dynamics and kinematics on stacked columns a few times: in CasADi's virtual machine
        that took 0.1-0.3 ms a call at n = 30. Compiled on first use (about 0.5 s with gcc,
        then from the disk cache); without a compiler, the SX function itself.
        """
        fn = self._numeric.get(name)
        if fn is None:
            fn = self._numeric[name] = compiled_or_virtual(getattr(self, name),
                                                           f"the arm's {name}")
        return fn

    def evaluate(self, name: str, *args) -> tuple[np.ndarray, ...]:
        """Evaluate :meth:`numeric` ``name`` on ``m`` stacked columns; results ``(rows, m)``.

        The first argument's columns set ``m``; a scalar argument (gravity) serves every
        column. The mapped function is built once per ``(name, m)`` and called through its
        buffer (:class:`BufferedFunction`): on an update's path a plain call's DM
        conversions cost 0.1-0.3 ms each, many times the C they wrap.
        """
        first = np.asarray(args[0], dtype=float)
        m = first.shape[1] if first.ndim == 2 else 1
        fn = self._buffered.get((name, m))
        if fn is None:
            base = self.numeric(name)
            fn = self._buffered[(name, m)] = BufferedFunction(base if m == 1 else base.map(m))
        return tuple(out.reshape(-1, m, order="F") for out in fn(*args))

    def points(self, q) -> np.ndarray:
        """Positions (m, base frame) of joint 2, joint 3 and the end effector as a 3x3 array."""
        return np.array([out[:, 0] for out in self.evaluate("fk", np.asarray(q, dtype=float))])

    def end_effector(self, q) -> np.ndarray:
        """End-effector position (m, base frame)."""
        return self.evaluate("fk", np.asarray(q, dtype=float))[2][:, 0]

    def end_effectors(self, q_rows) -> np.ndarray:
        """End-effector positions (N x 3, m, base frame) of the N configurations in rows.

        One call of ``fk`` on the stacked columns (CasADi evaluates it column block by
        column block): 20x faster than a Python loop of :meth:`end_effector` at N = 31,
        which mattered on an update's path (plan markers, braking).
        """
        q_rows = np.asarray(q_rows, dtype=float).reshape(-1, 3)
        return self.evaluate("fk", q_rows.T)[2].T

    def tip_velocities(self, q_rows, qd_rows) -> np.ndarray:
        """End-effector velocities (N x 3, m/s, base frame) at N rows of angles and rates."""
        q_rows = np.asarray(q_rows, dtype=float).reshape(-1, 3)
        qd_rows = np.asarray(qd_rows, dtype=float).reshape(-1, 3)
        return self.evaluate("tip_velocity", q_rows.T, qd_rows.T)[0].T

    def reach_margin(self, point) -> float:
        """Signed distance-like margin (m) of ``point`` inside the workspace; >= 0 reachable.

        The end effector lies in the plane normal to link 1 at distance ``L1`` from the base
        axis, at a distance between ``|L2 - L3|`` and ``L2 + L3`` from joint 2.
        """
        l1, l2, l3 = self.params.link_lengths_m
        x, y, z = (float(v) for v in point)
        rho2 = x * x + y * y
        if rho2 < l1 * l1:
            return math.sqrt(rho2) - l1
        r = math.sqrt(rho2 - l1 * l1 + z * z)
        return min(l2 + l3 - r, r - abs(l2 - l3))

    def reach_margins(self, points) -> np.ndarray:
        """:meth:`reach_margin` of each row of ``points`` (N x 3, m), vectorized."""
        l1, l2, l3 = self.params.link_lengths_m
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        rho2 = pts[:, 0] ** 2 + pts[:, 1] ** 2
        r = np.sqrt(np.maximum(rho2 - l1 * l1, 0.0) + pts[:, 2] ** 2)
        inside = np.minimum(l2 + l3 - r, r - abs(l2 - l3))
        return np.where(rho2 < l1 * l1, np.sqrt(rho2) - l1, inside)

    def inverse_kinematics(self, point, theta1_hint: float = 0.0, elbow: int = 1) -> np.ndarray:
        """Joint angles (rad) that put the end effector at ``point`` (m, base frame).

        ``theta1_hint`` picks the nearer of the two joint-1 branches; ``elbow`` (+1 or -1)
        picks the sign of theta3. Raises :class:`UnreachableTargetError` outside the workspace.
        """
        l1, l2, l3 = self.params.link_lengths_m
        x, y, z = (float(v) for v in point)
        if self.reach_margin(point) < -1e-12:
            raise UnreachableTargetError(
                f"point {tuple(round(v, 4) for v in point)} m is outside the arm's workspace")
        rho = math.hypot(x, y)
        phi = math.atan2(y, x)
        spread = math.acos(max(-1.0, min(1.0, l1 / rho)))
        candidates = [phi + spread, phi - spread]
        theta1 = min(candidates, key=lambda a: abs(_wrap(a - theta1_hint)))
        theta1 = theta1_hint + _wrap(theta1 - theta1_hint)
        c1, s1 = math.cos(theta1), math.sin(theta1)
        rel = np.array([x - l1 * c1, y - l1 * s1, z])
        a = float(rel @ np.array([s1, -c1, 0.0]))
        b = float(rel @ np.array([0.0, 0.0, -1.0]))
        c3 = (a * a + b * b - l2 * l2 - l3 * l3) / (2 * l2 * l3)
        theta3 = math.copysign(math.acos(max(-1.0, min(1.0, c3))), elbow)
        theta2 = math.atan2(b, a) - math.atan2(l3 * math.sin(theta3), l2 + l3 * math.cos(theta3))
        return np.array([theta1, _wrap(theta2), theta3])

    def joint1_branches(self, point, theta1_hint: float = 0.0) -> tuple[float, float]:
        """Joint 1's two solutions (rad) for ``point``: the nearer to ``theta1_hint``, the other.

        They lie symmetric about the point's azimuth. Raises :class:`UnreachableTargetError`
        outside the workspace.
        """
        near = float(self.inverse_kinematics(point, theta1_hint=theta1_hint)[0])
        return near, 2.0 * math.atan2(float(point[1]), float(point[0])) - near


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def paper_fk_eq9(q, lengths=(1.0, 1.0, 1.0)) -> np.ndarray:
    """End-effector position exactly as the paper prints eq. (9) (numpy; for cross-checks)."""
    s1, s2, s3 = np.sin(q[0]), np.sin(q[1]), np.sin(q[2])
    c1, c2, c3 = np.cos(q[0]), np.cos(q[1]), np.cos(q[2])
    l1, l2, l3 = lengths
    return np.array([
        (s1 * c2 * c3 - s1 * s2 * s3) * l3 + s1 * c2 * l2 + c1 * l1,
        (-c1 * c2 * c3 + c1 * s2 * s3) * l3 - c1 * c2 * l2 + s1 * l1,
        (-s2 * c3 - c2 * s3) * l3 - s2 * l2,
    ])
