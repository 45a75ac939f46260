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

"""An independent derivation of the arm's dynamics, for the tests only.

Plain numpy, no CasADi and no D-H: positions straight from eq. (9), point velocity Jacobians
from joint axes (``axis x (point - pivot)``), the kinetic energy of uniform slim rods
``T = m/6 (vP^2 + vP.vQ + vQ^2)``, and derivatives by complex-step differentiation (exact to
rounding). Coriolis terms from Christoffel symbols of the mass matrix.
"""

import numpy as np

H = 1e-30  # complex step


def chain_points(q, lengths=(1.0, 1.0, 1.0)):
    """Return base, joint 2, joint 3 and end effector from eq. (9) (complex-safe)."""
    l1, l2, l3 = lengths
    s1, c1 = np.sin(q[0]), np.cos(q[0])
    s2, c2 = np.sin(q[1]), np.cos(q[1])
    s23, c23 = np.sin(q[1] + q[2]), np.cos(q[1] + q[2])
    j2 = np.array([c1 * l1, s1 * l1, 0.0 * c1])
    j3 = j2 + l2 * np.array([s1 * c2, -c1 * c2, -s2])
    ee = j3 + l3 * np.array([s1 * c23, -c1 * c23, -s23])
    return [np.zeros(3, dtype=j2.dtype), j2, j3, ee]


def link_clearance(q_rows, center_m, radius_m, lengths=(1.0, 1.0, 1.0)) -> float:
    """Least distance (m) of the three links to a sphere's surface, over ``q_rows``.

    Each link is the segment between its chain points (eq. 9); negative inside the sphere.
    """
    centre = np.asarray(center_m, dtype=float)
    least = np.inf
    for q in q_rows:
        pts = chain_points(q, lengths)
        for a, b in zip(pts[:-1], pts[1:]):
            t = np.clip(np.dot(centre - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            least = min(least, float(np.linalg.norm(a + t * (b - a) - centre)))
    return least - radius_m


def point_jacobians(q, lengths=(1.0, 1.0, 1.0)):
    """3x3 velocity Jacobians of the four chain points, from the joint axes."""
    pts = chain_points(q, lengths)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.array([np.cos(q[0]), np.sin(q[0]), 0.0 * q[0]])  # joints 2 and 3: along link 1
    jac = []
    for i, p in enumerate(pts):
        cols = [np.cross(z, p)]
        cols.append(np.cross(axis, p - pts[1]) if i >= 2 else np.zeros(3, dtype=p.dtype))
        cols.append(np.cross(axis, p - pts[2]) if i >= 3 else np.zeros(3, dtype=p.dtype))
        jac.append(np.stack(cols, axis=1))
    return pts, jac


def rods(q, lengths, beyond=False):
    """(P, Q, J_P, J_Q) of each rod; ``beyond`` shifts each rod one length past its joint."""
    pts, jac = point_jacobians(q, lengths)
    out = []
    for i in range(3):
        p, qq, jp, jq = pts[i], pts[i + 1], jac[i], jac[i + 1]
        if beyond:  # the printed eq. (1) in a distal frame: rod from joint i+1 outwards
            p, qq, jp, jq = qq, 2 * qq - p, jq, 2 * jq - jp
        out.append((p, qq, jp, jq))
    return out


def mass_matrix(q, lengths=(1.0, 1.0, 1.0), masses=(1.0, 1.0, 1.0), beyond=False):
    q = np.asarray(q)
    m = np.zeros((3, 3), dtype=np.result_type(q, float))
    for mass, (_, _, jp, jq) in zip(masses, rods(q, lengths, beyond)):
        m = m + mass / 3.0 * (jp.T @ jp + jq.T @ jq) + mass / 6.0 * (jp.T @ jq + jq.T @ jp)
    return m


def potential(q, g, lengths=(1.0, 1.0, 1.0), masses=(1.0, 1.0, 1.0), beyond=False):
    return sum(mass * g * (p[2] + qq[2]) / 2.0
               for mass, (p, qq, _, _) in zip(masses, rods(np.asarray(q), lengths, beyond)))


def _dq(fun, q, k):
    qc = np.asarray(q, dtype=complex).copy()
    qc[k] += 1j * H
    return np.imag(fun(qc)) / H


def gravity(q, g, **kw):
    return np.array([_dq(lambda v: potential(v, g, **kw), q, k) for k in range(3)])


def bias(q, qd, **kw):
    """Coriolis and centrifugal torques: h_i = sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) qd_j qd_k."""
    dm = [_dq(lambda v: mass_matrix(v, **kw), q, k) for k in range(3)]
    h = np.zeros(3)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                h[i] += (dm[k][i, j] - 0.5 * dm[i][j, k]) * qd[j] * qd[k]
    return h


def inverse_dynamics(q, qd, qdd, g, **kw):
    return np.real(mass_matrix(q, **kw)) @ qdd + bias(q, qd, **kw) + gravity(q, g, **kw)


def energy(q, qd, g, **kw):
    m = np.real(mass_matrix(q, **kw))
    return 0.5 * qd @ m @ qd, float(np.real(potential(q, g, **kw)))
