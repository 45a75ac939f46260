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

"""The arm model against an independent derivation (test/reference_dynamics.py)."""

import casadi as ca
import numpy as np
import pytest
import reference_dynamics as ref

from dcnlp_planner.errors import ConfigurationError, UnreachableTargetError
from dcnlp_planner.core.model import ArmModel, ArmParameters, paper_fk_eq9

RNG = np.random.default_rng(20261212)
STATES = [RNG.uniform(-np.pi, np.pi, size=(3, 3)) * [[1], [2], [5]] for _ in range(25)]


@pytest.fixture(scope="module")
def model():
    return ArmModel()


@pytest.fixture(scope="module")
def printed():
    return ArmModel(ArmParameters(inertia_convention="printed"))


def test_fk_is_eq9(model):
    for q, _, _ in STATES:
        ee = model.end_effector(q)
        assert np.allclose(ee, paper_fk_eq9(q), atol=1e-14)
        pts = model.points(q)
        ref_pts = ref.chain_points(q)
        assert np.allclose(pts, np.array(ref_pts[1:]), atol=1e-14)
    assert np.allclose(model.points([0, 0, 0]), [[1, 0, 0], [1, -1, 0], [1, -2, 0]])


@pytest.mark.parametrize("prefix", ["le_", "ip_"])
def test_dynamics_match_energy_derivation(model, prefix):
    mass, bias, grav = (getattr(model, prefix + n) for n in ("mass_matrix", "bias", "gravity"))
    inv = getattr(model, prefix + "inverse_dynamics")
    for q, qd, qdd in STATES:
        g = 9.81
        assert np.allclose(np.array(mass(q)), ref.mass_matrix(q).real, atol=1e-9, rtol=0)
        assert np.allclose(np.array(bias(q, qd)).ravel(), ref.bias(q, qd), atol=1e-9, rtol=0)
        assert np.allclose(np.array(grav(q, g)).ravel(), ref.gravity(q, g), atol=1e-9, rtol=0)
        assert np.allclose(np.array(inv(q, qd, qdd, g)).ravel(),
                           ref.inverse_dynamics(q, qd, qdd, g), atol=1e-9, rtol=0)


def test_formulations_agree_to_rounding(model):
    for q, qd, qdd in STATES:
        a = np.array(model.le_inverse_dynamics(q, qd, qdd, 3.7)).ravel()
        b = np.array(model.ip_inverse_dynamics(q, qd, qdd, 3.7)).ravel()
        assert np.abs(a - b).max() < 1e-11 * max(1.0, np.abs(a).max())


def test_forward_inverts_inverse(model):
    for q, qd, _ in STATES:
        tau = RNG.normal(size=3) * 10
        x = np.empty(6)
        x[0::2], x[1::2] = q, qd
        xdot = np.array(model.forward_dynamics(x, tau, 9.81)).ravel()
        assert np.allclose(xdot[0::2], qd)
        back = np.array(model.inverse_dynamics(q, qd, xdot[1::2], 9.81)).ravel()
        assert np.allclose(back, tau, atol=1e-9)


def test_mass_matrix_symmetric_positive_definite(model):
    for q, _, _ in STATES:
        d = np.array(model.le_mass_matrix(q))
        assert np.allclose(d, d.T, atol=1e-14)
        assert np.linalg.eigvalsh(d).min() > 1e-6


def test_energy_conserved_without_torque(model):
    x = ca.SX.sym("x", 6)
    ode = model.forward_dynamics(x, ca.DM.zeros(3), 9.81)
    sim = ca.integrator("free", "cvodes", {"x": x, "ode": ode}, 0.0, list(np.linspace(0.1, 2, 20)),
                        {"abstol": 1e-12, "reltol": 1e-12})
    x0 = np.array([0.3, 1.0, -0.5, -2.0, 1.2, 3.0])
    traj = np.array(sim(x0=x0)["xf"]).T

    def total(state):
        kin, pot = model.energy(state[0::2], state[1::2], 9.81)
        return float(kin) + float(pot)
    e0 = total(x0)
    drift = max(abs(total(s) - e0) for s in traj)
    assert drift < 1e-8 * max(1.0, abs(e0))
    kin, pot = ref.energy(x0[0::2], x0[1::2], 9.81)
    assert abs(kin + pot - e0) < 1e-10


def test_printed_inertia_puts_each_rod_beyond_its_joint(model, printed):
    """Eq. (1) as printed in a distal frame: each rod spans one link length past its joint."""
    for q, qd, qdd in STATES[:10]:
        got = np.array(printed.inverse_dynamics(q, qd, qdd, 9.81)).ravel()
        assert np.allclose(got, ref.inverse_dynamics(q, qd, qdd, 9.81, beyond=True), atol=1e-9)
        physical = np.array(model.inverse_dynamics(q, qd, qdd, 9.81)).ravel()
        assert np.abs(got - physical).max() > 1e-3


def test_printed_convention_needs_lagrange_euler():
    with pytest.raises(ConfigurationError, match="lagrange-euler"):
        ArmModel(ArmParameters(inertia_convention="printed"), formulation="in-plane")


@pytest.mark.parametrize("bad", [
    {"link_lengths_m": (1.0, -1.0, 1.0)}, {"link_masses_kg": (1.0, float("nan"), 1.0)},
    {"link_lengths_m": (1.0, 1.0)}, {"inertia_convention": "other"}])
def test_bad_parameters_are_refused(bad):
    with pytest.raises(ConfigurationError):
        ArmParameters(**bad)


def test_other_link_lengths_and_masses():
    params = ArmParameters((0.8, 1.2, 0.5), (2.0, 1.5, 0.7))
    model = ArmModel(params)
    kw = {"lengths": params.link_lengths_m, "masses": params.link_masses_kg}
    for q, qd, qdd in STATES[:10]:
        got = np.array(model.le_inverse_dynamics(q, qd, qdd, 9.81)).ravel()
        assert np.allclose(got, ref.inverse_dynamics(q, qd, qdd, 9.81, **kw), atol=1e-9)
        got = np.array(model.inverse_dynamics(q, qd, qdd, 9.81)).ravel()
        assert np.allclose(got, ref.inverse_dynamics(q, qd, qdd, 9.81, **kw), atol=1e-9)


def test_inverse_kinematics_round_trip(model):
    for q, _, _ in STATES:
        target = model.end_effector(q)
        for elbow in (1, -1):
            sol = model.inverse_kinematics(target, theta1_hint=float(q[0]), elbow=elbow)
            assert np.allclose(model.end_effector(sol), target, atol=1e-9)
    with pytest.raises(UnreachableTargetError):
        model.inverse_kinematics([0.0, 0.0, 5.0])


def test_paper_reported_angles_miss_its_own_target(model):
    """NOTES.md: the paper's final angles put the end effector 1.8 cm off the ball."""
    ee = model.end_effector(np.radians([0.0, 88.1012, 32.9495]))
    assert ee[1] == pytest.approx(0.4827, abs=1e-4)
    assert ee[2] == pytest.approx(-1.8562, abs=1e-4)


def test_vectorized_reach_margin_matches_the_scalar_one(model):
    rng = np.random.default_rng(11)
    # Around the workspace: inside the base cylinder, inside the shell, beyond and above.
    points = rng.uniform(-3.0, 3.0, size=(2000, 3))
    points[:50, :2] *= 0.05
    expected = np.array([model.reach_margin(p) for p in points])
    assert np.allclose(model.reach_margins(points), expected, rtol=0, atol=1e-12)
    assert (expected >= 0).any() and (expected < 0).any()
