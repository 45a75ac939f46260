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


"""The simulated cell against the planner's model and an independent derivation.

MuJoCo is a physics engine of its own: its mass matrix, bias forces and kinematics of the
generated arm are held to the planner's model and to test/reference_dynamics.py; the URDF is
loaded by MuJoCo's own parser and held to the same. Then the effort controller's semantics,
the throws, the tracker, and one catch executed in MuJoCo from a plan of the planner.
"""

import math
import re
from pathlib import Path
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
import reference_dynamics as ref

from dcnlp_planner.core.model import ArmModel, ArmParameters
from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.sim.cell import ArmSimulator, CellRun, CellSettings, command_error
from dcnlp_planner.sim.descriptions import mjcf, ROD_AXIS_INERTIA, urdf
from dcnlp_planner.sim.throws import DISTRIBUTIONS, is_catchable, Throw, throws

ROOT = Path(__file__).resolve().parents[1]
RNG = np.random.default_rng(20261216)
STATES = [(RNG.uniform(-np.pi, np.pi, 3), RNG.uniform(-4, 4, 3)) for _ in range(20)]
#: The rods' own-axis inertia MuJoCo needs moves D by at most this (kg m^2).
TOL_D = 10 * ROD_AXIS_INERTIA


def _mujoco_dynamics(model, data, q, qd):
    data.qpos[:], data.qvel[:] = q, qd
    mujoco.mj_forward(model, data)
    full = np.zeros((3, 3))
    mujoco.mj_fullM(model, data, full)
    return full, data.qfrc_bias.copy()


@pytest.fixture(scope="module")
def arm():
    return ArmModel()


@pytest.mark.parametrize("params", [ArmParameters(),
                                    ArmParameters((0.8, 1.1, 0.6), (2.0, 0.7, 1.3))])
def test_mujoco_mass_matrix_and_bias_equal_the_planner_and_the_reference(params):
    arm = ArmModel(params)
    model = mujoco.MjModel.from_xml_string(mjcf(params, 9.81))
    data = mujoco.MjData(model)
    lengths, masses = params.link_lengths_m, params.link_masses_kg
    for q, qd in STATES:
        full, bias = _mujoco_dynamics(model, data, q, qd)
        planner_h = (np.asarray(arm.bias(q, qd)).ravel()
                     + np.asarray(arm.gravity(q, 9.81)).ravel())
        np.testing.assert_allclose(full, np.asarray(arm.mass_matrix(q)), atol=TOL_D)
        np.testing.assert_allclose(full, ref.mass_matrix(q, lengths, masses), atol=TOL_D)
        # qfrc_bias is C(q, qd) qd + g(q): the planner's bias plus its gravity torque.
        np.testing.assert_allclose(bias, planner_h, atol=1e-7)
        reference_h = (ref.bias(q, qd, lengths=lengths, masses=masses)
                       + ref.gravity(q, 9.81, lengths=lengths, masses=masses))
        np.testing.assert_allclose(bias, reference_h, atol=1e-6)
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        np.testing.assert_allclose(data.site_xpos[site], arm.end_effector(q), atol=1e-12)


def test_mujoco_free_motion_follows_the_planner_dynamics(arm):
    """No torque for 0.5 s: MuJoCo's RK4 at 1 kHz and a fine RK4 of the planner agree."""
    sim = ArmSimulator(timestep_s=0.001)
    q0, qd0 = np.array([0.3, 0.4, -0.5]), np.array([0.5, -1.0, 0.8])
    sim.reset(q0, qd0)
    sim.hold(np.zeros(3))
    x = np.empty(6)
    x[0::2], x[1::2] = q0, qd0

    def f(state):
        return np.asarray(arm.forward_dynamics(state, np.zeros(3), 9.81)).ravel()
    h = 1e-4
    for _ in range(5000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    for _ in range(500):
        sim.step()
    np.testing.assert_allclose(sim.q, x[0::2], atol=1e-6)
    np.testing.assert_allclose(sim.qd, x[1::2], atol=1e-5)


def test_the_shipped_urdf_is_the_generated_one():
    assert (ROOT / "urdf" / "dcnlp_arm.urdf").read_text() == urdf(), (
        "urdf/dcnlp_arm.urdf is stale: regenerate it with `dcnlp urdf > urdf/dcnlp_arm.urdf`")


def test_urdf_masses_and_inertias_are_the_planner_rods():
    tree = ET.fromstring((ROOT / "urdf" / "dcnlp_arm.urdf").read_text())
    params = ArmParameters()
    for name, length, mass in zip(("link1", "link2", "link3"), params.link_lengths_m,
                                  params.link_masses_kg):
        inertial = tree.find(f"./link[@name='{name}']/inertial")
        assert float(inertial.find("mass").get("value")) == mass
        assert inertial.find("origin").get("xyz").split() == [repr(length / 2), "0", "0"]
        inertia = {k: float(v) for k, v in inertial.find("inertia").attrib.items()}
        # A slim rod along x: m L^2 / 12 about y and z through its centre, none about x.
        assert inertia == {"ixx": 0.0, "ixy": 0.0, "ixz": 0.0, "iyy": mass * length ** 2 / 12,
                           "iyz": 0.0, "izz": mass * length ** 2 / 12}


def test_urdf_read_by_mujoco_has_the_planner_kinematics_and_dynamics(arm):
    text = (ROOT / "urdf" / "dcnlp_arm.urdf").read_text()
    # MuJoCo's URDF reader needs positive principal inertias, and would merge the fixed
    # end-effector link into link 3 unless told not to.
    text = text.replace('ixx="0"', f'ixx="{ROD_AXIS_INERTIA!r}"').replace(
        "<robot name=\"dcnlp_arm\">",
        "<robot name=\"dcnlp_arm\"><mujoco><compiler fusestatic=\"false\"/></mujoco>")
    model = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(model)
    assert [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(3)] == [
        "joint1", "joint2", "joint3"]
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "end_effector")
    for q, qd in STATES:
        full, bias = _mujoco_dynamics(model, data, q, qd)
        np.testing.assert_allclose(full, np.asarray(arm.mass_matrix(q)), atol=TOL_D)
        np.testing.assert_allclose(bias, np.asarray(arm.bias(q, qd)).ravel()
                                   + np.asarray(arm.gravity(q, 9.81)).ravel(), atol=1e-7)
        np.testing.assert_allclose(data.xpos[tip], arm.end_effector(q), atol=1e-12)
        np.testing.assert_allclose(data.xpos[tip], ref.chain_points(q)[-1], atol=1e-12)


def test_throws_are_seeded_labelled_and_checked(arm):
    first, again = throws(12, "mixed", 3), throws(12, "mixed", 3)
    assert first == again
    assert throws(12, "mixed", 4) != first
    kinds = [t.kind for t in first]
    assert kinds.count("wide") == 3 and kinds.count("lob") == 9
    assert not any(t.catchable for t in first if t.kind == "wide")
    assert all(t.catchable for t in throws(3, "paper"))
    assert sum(t.catchable for t in throws(100, "lobs", 0)) >= 90
    with pytest.raises(ConfigurationError, match="unknown throw distribution 'darts'"):
        throws(3, "darts")
    for count in (0, -1, 2.5, True):
        with pytest.raises(ConfigurationError, match="number of throws"):
            throws(count)
    with pytest.raises(ConfigurationError, match="seed"):
        throws(3, seed=-1)
    assert set(DISTRIBUTIONS) == {"mixed", "lobs", "paper"}


def test_a_ball_that_only_grazes_the_reach_is_not_catchable(arm):
    from dcnlp_planner.core.problem import TargetRelease
    # Dropped 2.1 m out at the shoulder's height: it falls through the reach's rim, inside
    # by 5 cm for well under 0.2 s.
    assert not is_catchable(TargetRelease((2.2, 0.0, -1.0)), arm)
    assert is_catchable(TargetRelease((1.0, 0.5, 0.0)), arm)
    assert Throw(TargetRelease((1.0, 0.5, 0.0)), "paper", True).flight_s(9.81) == pytest.approx(
        math.sqrt(2 * 3.2 / 9.81))


def test_a_ball_that_strikes_the_resting_arm_at_once_is_not_catchable(arm):
    """A lob that hits the arm at home before REACTION_S: MuJoCo's contacts say it does."""
    from dcnlp_planner.core.problem import TargetRelease
    from dcnlp_planner.sim.throws import REACTION_S, strikes_resting_arm
    # Seed 2's 17th mixed throw: it leaves 0.29 m under link 2 (home: the arm along x, then
    # -y), upward at 2.9 m/s. In reach and clear of the reach's rim, it was labelled
    # catchable; in the cell it hit link 2 0.1 s after its release, before any plan.
    lob = throws(17, "mixed", 2)[16]
    assert lob.kind == "lob" and not lob.catchable
    assert strikes_resting_arm(lob.release, arm)
    assert not strikes_resting_arm(TargetRelease((1.0, 0.5, 0.0)), arm)
    cell = CellRun([lob], CellSettings(), seed=0, start_s=0.0)
    now = 0.0
    while not cell.done:
        now += 0.005
        cell.advance(now)
    [result] = cell.results
    hit = re.search(r"hit (link\d) ([0-9.]+) s after the release", result.grip)
    assert hit is not None, result.grip
    assert float(hit.group(2)) < REACTION_S


def test_commands_are_held_from_arrival_and_bad_ones_are_ignored():
    cell = CellRun(throws(1, "paper"), CellSettings(lead_s=0.5), start_s=0.0)
    hold = cell.sim.torque.copy()
    # Until a command comes, the arm is held at home by the homing torque.
    cell.advance(0.1)
    np.testing.assert_allclose(cell.sim.q, [0.0, 0.0, 0.0], atol=1e-9)
    assert cell.command([1.0, 2.0], 0.1) == "it has 2 values, the arm has 3 joints"
    assert cell.command([1.0, float("nan"), 0.0], 0.1) == "it holds a NaN or infinite torque"
    assert cell.command("abc", 0.1) == "it is not a list of numbers"
    assert command_error([0.0, 1.0, 2.0]) is None
    cell.advance(0.2)
    np.testing.assert_array_equal(cell.sim.torque, hold)
    # A command that arrives mid-millisecond takes effect from the next step, then stays.
    assert cell.command([0.5, 0.0, 0.0], 0.2105) is None
    cell.advance(0.211)
    np.testing.assert_array_equal(cell.sim.torque, hold)
    cell.advance(0.212)
    np.testing.assert_array_equal(cell.sim.torque, [0.5, 0.0, 0.0])
    out = cell.advance(0.8)
    np.testing.assert_array_equal(cell.sim.torque, [0.5, 0.0, 0.0])
    assert any("no effort command for 0.50 s: holding the last one" in e for e in out["events"])


def test_joint_states_and_estimates_come_at_their_rates():
    settings = CellSettings(tracker_rate_hz=100.0, noise_m=0.002, latency_s=0.01,
                            joint_state_rate_hz=250.0, lead_s=0.2)
    cell = CellRun(throws(1, "paper"), settings, seed=7, start_s=0.0)
    estimates, samples = [], []
    now = 0.0
    while not cell.done:
        now += 0.003
        out = cell.advance(now)
        assert all(e.publish_s <= now for e in out["estimates"])
        estimates += out["estimates"]
        samples += out["joint_states"]
    stamps = np.array([e.stamp_s for e in estimates])
    np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-9)
    assert stamps[0] == pytest.approx(0.2)
    np.testing.assert_allclose([e.publish_s - e.stamp_s for e in estimates], 0.01)
    assert {e.target_id for e in estimates} == {"throw0"}
    ball = throws(1, "paper")[0].release
    errors = np.array([np.subtract(e.position_m, ball.position_at(e.stamp_s - 0.2))
                       for e in estimates])
    assert 0.0015 < errors.std() < 0.0025
    js = np.array([s[0] for s in samples])
    np.testing.assert_allclose(np.diff(js), 0.004, atol=1e-9)
    [result] = cell.results
    assert result.catchable and not result.caught and result.commands == 0


def test_a_glitching_tracker_moves_that_share_of_its_estimates_and_keeps_the_noise():
    from dcnlp_planner.sim.cell import OUTLIER_M

    def flight(rate):
        cell = CellRun(throws(1, "paper"), CellSettings(outlier_rate=rate, lead_s=0.2),
                       seed=3, start_s=0.0)
        out = []
        while not cell.done:
            out += cell.advance(cell.next_event_s())["estimates"]
        return np.array([e.position_m for e in out])

    clean, glitchy = flight(0.0), flight(0.2)
    moved = np.linalg.norm(glitchy - clean, axis=1)
    hit = moved > 0
    # The others carry the very same noise: the glitches are drawn apart from it.
    assert np.all(moved[~hit] == 0.0)
    np.testing.assert_allclose(moved[hit], OUTLIER_M, rtol=1e-9)
    assert 0.1 < hit.mean() < 0.3, hit.mean()  # 20 % of 60-odd estimates


def test_bad_cell_settings_are_refused():
    with pytest.raises(ConfigurationError, match="tracker_rate_hz must be a number in"):
        CellSettings(tracker_rate_hz=0.0)
    with pytest.raises(ConfigurationError, match="noise_m"):
        CellSettings(noise_m=float("nan"))
    with pytest.raises(ConfigurationError, match="outlier_rate must be a number in"):
        CellSettings(outlier_rate=1.5)
    with pytest.raises(ConfigurationError, match="home_position"):
        CellSettings(home_position=(0.0, 0.0))
    with pytest.raises(ConfigurationError, match="cannot exceed physics_rate_hz"):
        CellSettings(joint_state_rate_hz=2000.0, physics_rate_hz=1000.0)


def test_a_plan_streamed_into_mujoco_catches_the_ball():
    """The paper's drop, planned from the release, its torques applied at their times."""
    from dcnlp_planner.core.execution import command_schedule
    from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig
    from dcnlp_planner.core.solver import InterceptPlanner
    [throw] = throws(1, "paper")
    planner = InterceptPlanner(PlannerConfig(segments=50))
    sol = planner.solve(InterceptRequest(throw.release))
    assert sol.succeeded
    cell = CellRun([throw], CellSettings(lead_s=0.1, settle_s=0.0), start_s=0.0)
    schedule = command_schedule(planner.model, sol)
    for t, tau in zip(schedule.start_times_s, schedule.torques):
        cell.command(tau, 0.1 + t)
    cell.command(schedule.hold, 0.1 + schedule.hold_time_s)
    while not cell.done:
        cell.advance(cell.time_s + 0.05)
    [result] = cell.results
    assert result.caught, result
    assert result.commands == len(schedule.torques) + 1
    assert result.catch_s == pytest.approx(sol.tf_s, abs=0.02)


def test_the_catch_loop_closed_around_mujoco_catches_tracked_lobs():
    """Supervisor, planner and the MuJoCo cell in one process (sim/loop.py), 2 mm noise.

    The estimates stream at 100 Hz with 10 ms latency, the plans come from the real
    planner and are executed by MuJoCo's 1 kHz effort controller, and the joint states it
    publishes correct every update. Three seeded lobs: on this machine each is caught within
    2 cm (3-6 mm). The loop's clock runs during a solve, at half the wall clock's speed
    here (``time_scale``, a machine twice as fast): at full speed a loaded CI machine cost
    two of the three throws their catch (one missed by 5 cm), and what this test checks is the
    loop, not the machine (docs/bench/busy_machine.py measures that). Before the state predictor
    every throw missed by 5-70 cm, so two precise catches are the test.
    """
    from dcnlp_planner.core.problem import PlannerConfig
    from dcnlp_planner.core.solver import InterceptPlanner
    from dcnlp_planner.sim.loop import run_loop
    planner = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=4))
    chosen = [t for t in throws(4, "lobs", seed=0) if t.catchable]
    assert len(chosen) == 3
    cell, plans = run_loop(chosen, planner, CellSettings(noise_m=0.002), seed=0,
                           time_scale=0.5)
    assert sum(r.caught for r in cell.results) >= 2, cell.results
    assert sorted(r.miss_m for r in cell.results)[1] < 0.02, cell.results
    updates = [p for p in plans if p.mode == "update"]
    assert len(updates) >= 3 * 3, "each throw is refined by updates"
    assert all(p.start_source == "joint_states" for p in updates)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_the_loops_time_scale_must_be_a_positive_number(scale):
    from dcnlp_planner.errors import ConfigurationError
    from dcnlp_planner.sim.loop import run_loop
    with pytest.raises(ConfigurationError, match="time_scale must be a positive number"):
        run_loop([], None, time_scale=scale)


#: How much slower than this machine the head start's test runs the loop.
SLOWER = 3.0


def test_a_head_start_catches_the_paper_drop_in_mujoco_for_less(tmp_path):
    """The paper's drop streamed from its release on, executed by MuJoCo: head start or not.

    With a solution library the arm starts on a mapped plan 10 ms after the first estimate
    and is caught up by updates; without, it waits for a full solve. Both catch the ball;
    the cost MuJoCo's applied torques add up to from the release (holding included) was
    41-52 with the head start and 234-316 without, on a machine of 2026-12-16. What the
    wait costs depends on how long a full solve takes: on a faster one (2026-12-24) it
    was 46 against 77 only. So the loop's clock runs 3x as fast as this machine's
    (time_scale), as on a machine 3x slower: 46 against 523 there (intercepts; the map
    holds soft catches now, and with those it is 58 against 95).
    """
    from test_map import TINY

    from dcnlp_planner.core.library import SolutionLibrary
    from dcnlp_planner.core.solver import InterceptPlanner
    from dcnlp_planner.sim.loop import run_loop
    from dcnlp_planner.tools.mapping import compute_map
    compute_map(TINY, tmp_path / "map.npz", workers=0)
    planner = InterceptPlanner(TINY.config)
    drop = throws(1, "paper")
    waited, plans = run_loop(drop, planner, CellSettings(noise_m=0.002), seed=0,
                             time_scale=SLOWER)
    # No library, no head start from it. (A first plan ready after its start time may
    # still go out late as a head start of its own solve: that happened under the
    # parallel suite's load, and is the supervisor's rule, not the library's.)
    assert not any(p.mode == "head_start" and p.solution.start == "library" for p in plans)
    planner.library = SolutionLibrary.load(tmp_path / "map.npz", planner.nlp)
    started, plans = run_loop(drop, planner, CellSettings(noise_m=0.002), seed=0,
                              time_scale=SLOWER)
    assert [p.mode for p in plans[:2]] == ["head_start", "update"]
    (a,), (b,) = waited.results, started.results
    # Waiting costs the catch: dearer when both catch. On a machine 3x slower than usual,
    # where a full solve takes 200-400 ms and fatrop's updates 20-50 ms, either run could
    # miss (measured: the waited one by 2.6 cm, the head start's by 9.8 cm after its
    # updates came late), so the catch itself is asserted by the cell benches, not here.
    # Soft catches (the map's): 58 with the head start against 95 waiting (2026-12-24).
    assert b.cost < a.cost or not a.caught, (a.cost, b.cost)


def test_the_state_predictor_follows_mujoco_across_plan_boundaries():
    """A measured state carried through two plans' torques, the second replacing the first."""
    from dcnlp_planner.core.execution import command_schedule, StatePredictor, TorqueStream
    from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig
    from dcnlp_planner.core.solver import InterceptPlanner
    planner = InterceptPlanner(PlannerConfig(segments=30))
    first = planner.solve(InterceptRequest(throws(1, "paper")[0].release))
    second = planner.solve(InterceptRequest(throws(1, "lobs", seed=1)[0].release))
    a, b = command_schedule(planner.model, first), command_schedule(planner.model, second)
    stream = TorqueStream.of(a, 1_000_000_000).replaced_from(b, 1_150_000_000)
    assert stream.times_ns[0] == 1_000_000_000
    assert not np.any((stream.times_ns >= 1_150_000_000) & (stream.times_ns < 1_150_000_000))
    x0 = np.array([0.1, 0.5, -0.2, 0.3, 0.4, -0.6])
    # Waiting before the stream starts: the state is kept; then both plans' torques.
    predictor = StatePredictor(planner.model)
    np.testing.assert_array_equal(
        predictor.predict(x0, stream, 900_000_000, 1_000_000_000, 9.81), x0)
    predicted = predictor.predict(x0, stream, 1_050_000_000, 1_250_000_000, 9.81)
    sim = ArmSimulator(timestep_s=1e-5)
    sim.reset(x0[0::2], x0[1::2])
    t_ns = 1_050_000_000
    while t_ns < 1_250_000_000:
        k = int(np.searchsorted(stream.times_ns, t_ns, side="right")) - 1
        sim.hold(stream.torques[k])
        sim.step()
        t_ns += 10_000
    expected = np.empty(6)
    expected[0::2], expected[1::2] = sim.q, sim.qd
    np.testing.assert_allclose(predicted, expected, atol=1e-4)
