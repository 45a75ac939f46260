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


"""A catch as a whole motion, judged by MuJoCo: moving with the ball, carrying it to rest.

The planner's claims (the end effector matches the ball's velocity at t_f, the stop ends at
rest within the gripper's force, the links keep off the ball in flight and the carried ball
off the elbow's fold) are each executed in MuJoCo, an engine of its own, and measured there:
its site velocity, its weld's constraint force, its contacts. Each claim is also shown to
fail without the constraint that makes it true, so that the measurement can tell.
"""

from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest

from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import (ball_clearances_along, InterceptRequest,
                                        PlannerConfig, self_clearances_along, TargetRelease)
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.core.stop import CatchSettings, StopPlanner, TENNIS_BALL_KG
from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.sim.cell import ArmSimulator, CellSettings
from dcnlp_planner.sim.throws import throws

SETTINGS = CatchSettings()
BASE = PlannerConfig(segments=30, max_obstacles=4, clearance_m=0.02, nlp_solver="sqp",
                     plan_check="rk4")
SOFT = SETTINGS.approach_config(BASE)
#: Steps of MuJoCo's RK4 in each segment: its clock then lands on every torque change.
STEPS = 10
BALL = (CellSettings().ball_radius_m, TENNIS_BALL_KG)


@pytest.fixture(scope="module")
def soft():
    planner = InterceptPlanner(SOFT)
    return planner, StopPlanner(SOFT, planner.model, SETTINGS)


@pytest.fixture(scope="module")
def case0(soft):
    planner, stops = soft
    sol = planner.solve(paper_request(0.0), warm=False, library=False)
    assert sol.succeeded, sol.message
    stop = stops.plan(sol, planner.config)
    assert stop.succeeded, stop.message
    return sol, stop


def _run(sim: ArmSimulator, sol, each=None) -> None:
    """Hold each of ``sol``'s torques for its segment in ``sim``; ``each(sim)`` every step."""
    for tau in sol.tau:
        sim.hold(tau)
        for _ in range(STEPS):
            sim.step()
            if each is not None:
                each(sim)


def _simulator(sol, ball=None) -> ArmSimulator:
    return ArmSimulator(timestep_s=sol.tf_s / sol.segments / STEPS, ball=ball)


def test_a_soft_catch_moves_with_the_ball_in_mujoco_and_an_intercept_does_not(case0):
    """Case 0 both ways, executed by MuJoCo from the release: where the tip is and how fast.

    Soft: at the ball within millimetres, within catch_speed_m_s of its velocity (the plan
    matches them). Intercept (the paper's problem): at the ball, but through it at metres a
    second. Softness costs energy, not the catch.
    """
    soft_sol, _ = case0
    paper = InterceptPlanner(replace(BASE, terminal="intercept")).solve(
        paper_request(0.0), warm=False, library=False)
    assert paper.succeeded, paper.message
    release = paper_request(0.0).release
    relative = {}
    for name, sol in (("soft", soft_sol), ("intercept", paper)):
        sim = _simulator(sol)
        sim.hold(sim.reset(sol.q[0], sol.qd[0]))
        _run(sim, sol)
        ball = release.position_at(sol.tf_s, 9.81)
        assert np.linalg.norm(sim.end_effector() - ball) < 0.005, name
        relative[name] = float(np.linalg.norm(sim.end_effector_velocity()
                                              - release.velocity_at(sol.tf_s, 9.81)))
    assert relative["soft"] <= SETTINGS.catch_speed_m_s, relative
    assert relative["intercept"] > 5.0, relative
    assert soft_sol.catch_relative_speed_m_s < 1e-6
    assert paper.cost < soft_sol.cost < 3.0 * paper.cost


def _carry(sol, stop, welded: bool = True) -> dict:
    """Execute ``stop`` in MuJoCo from ``sol``'s catch with the ball in the gripper."""
    sim = _simulator(stop, ball=BALL)
    sim.hold(sim.reset(sol.q[-1], sol.qd[-1]))
    sim.throw_ball(sim.end_effector(), sim.end_effector_velocity())
    if welded:
        sim.grip()
    seen = {"force": 0.0, "touched": set()}

    def each(s):
        seen["force"] = max(seen["force"], s.grip_force())
        seen["touched"].update(s.ball_touches())
    _run(sim, stop, each)
    seen["end_rate"] = float(np.max(np.abs(sim.qd)))
    seen["end_q"] = sim.q
    return seen


def test_the_stop_carries_the_ball_to_rest_in_mujoco_within_the_grip(case0):
    """The stop's torques, the ball welded at the tip (mass and all), in MuJoCo: at rest.

    The stop NLP's payload is a point mass at the end effector; MuJoCo's is a tennis ball
    welded there. It ends at rest (within 0.1 rad/s), where the plan ends, and the weld never
    carries more than the simulated gripper holds (10 N), nor does the ball touch a link.
    """
    sol, stop = case0
    seen = _carry(sol, stop)
    assert seen["end_rate"] < 0.1, seen
    assert np.max(np.abs(seen["end_q"] - stop.q[-1])) < 0.02, seen
    assert seen["force"] <= CellSettings().grip_force_n, seen
    assert not seen["touched"], seen


def test_the_stop_keeps_the_carried_ball_off_the_elbows_fold(soft):
    """An elbow closing at 12 rad/s when the ball is caught, 0.74 rad short of its fold.

    Unbounded, the least-energy stop lets link 3 swing through the fold: the ball's centre
    passes through link 2's axis (in MuJoCo, the welded ball is pressed into links 1 and
    2). With the elbow bound of self_clearance_m it brakes short of it, for more energy.
    """
    planner, stops = soft
    state = (0.0, 0.0, 0.5, 2.0, 2.4, 12.0)
    request = InterceptRequest(TargetRelease((1.0, 0.0, 0.0)), (), state)
    plans = {}
    for clearance in (SETTINGS.self_clearance_m, None):
        stops.planner.config = replace(stops.stop_config(planner.config),
                                       self_clearance_m=clearance)
        plans[clearance] = stops.planner.solve(request, warm=False, library=False)
        assert plans[clearance].succeeded, plans[clearance].message
    bounded, folded = plans[SETTINGS.self_clearance_m], plans[None]

    def least(stop):
        from dcnlp_planner.core.execution import states_at
        x = states_at(stop, np.linspace(0.0, stop.tf_s, 600))
        return float(self_clearances_along(stops.model, x[:, 0::2]).min())
    assert least(folded) < 0.01
    assert least(bounded) > SETTINGS.self_clearance_m - 0.005
    assert folded.cost < bounded.cost

    class Caught:  # the catch these stops follow, as _carry takes it
        q, qd = np.array([state[0::2]]), np.array([state[1::2]])
    assert {"link1", "link2"} & _carry(Caught, folded)["touched"]
    assert not _carry(Caught, bounded)["touched"]


def _flight_touches(sol, release) -> set:
    """The links the free ball touches in MuJoCo before the catch, the arm on ``sol``."""
    sim = _simulator(sol, ball=BALL)
    sim.hold(sim.reset(sol.q[0], sol.qd[0]))
    sim.throw_ball(release.position_m, release.velocity_m_s)
    touched: set = set()
    steps = {"n": 0}
    last = sol.segments * STEPS - 2 * STEPS  # the ball is not yet at the catcher

    def each(s):
        steps["n"] += 1
        if steps["n"] <= last:
            touched.update(n for n in s.ball_touches() if n.startswith("link"))
    _run(sim, sol, each)
    return touched


def test_the_soft_approach_keeps_its_links_off_the_ball_in_flight(soft):
    """A lob whose least-energy soft catch sweeps a link through the ball's path on its way.

    Without ball_clearance_m the free ball in MuJoCo hits that link before the catch (it
    would be batted away); with it, the links keep their clearance from the ball at every
    sampled instant, and MuJoCo sees no contact until the catcher.
    """
    planner, _ = soft
    free = InterceptPlanner(replace(SOFT, ball_clearance_m=None))
    for throw in throws(60, "lobs", seed=11):
        if not throw.catchable:
            continue
        request = InterceptRequest(throw.release, (), (0.0,) * 6)
        crossing = free.solve(request, warm=False, library=False)
        if crossing.succeeded and _flight_touches(crossing, throw.release):
            break
    else:
        pytest.fail("no lob of the seeded set sweeps a link through its ball")
    kept = planner.solve(request, warm=False, library=False)
    assert kept.succeeded, kept.message
    from dcnlp_planner.core.execution import states_at
    t = np.linspace(0.0, kept.tf_s, 900)
    x = states_at(kept, t)
    clear = ball_clearances_along(planner.model, x[:, 0::2], t, throw.release, 9.81)
    assert clear.min() > SOFT.ball_clearance_m - 0.005
    assert not _flight_touches(kept, throw.release)


def test_a_soft_catch_is_held_in_the_physical_cell_and_an_intercept_of_the_same_ball_is_not():
    """The paper's drop, tracked at 100 Hz with 2 mm noise, caught in the closed loop.

    MuJoCo's gripper closes on a ball within 2 cm of the tip at 0.5 m/s relative at most,
    and lets go above 10 N. The soft catch is held at rest a second later; the paper's
    intercept meets the ball (within the 2 cm score) but at metres a second: not closed.
    """
    from dcnlp_planner.sim.loop import run_loop
    from dcnlp_planner.supervisor.catch import SupervisorSettings
    [throw] = throws(1, "paper")
    results = {}
    for mode in ("soft", "intercept"):
        settings = CatchSettings(mode=mode)
        config = settings.approach_config(BASE)
        planner = InterceptPlanner(config)
        cell, _ = run_loop([throw], planner, CellSettings(noise_m=0.002),
                           SupervisorSettings(latency_margin_s=0.02, catch_mode=mode,
                                              hold_mode="feedback"),
                           seed=0, time_scale=0.5,
                           stops=StopPlanner(config, planner.model, settings))
        [results[mode]] = cell.results
    soft_result, paper = results["soft"], results["intercept"]
    assert soft_result.held, soft_result
    assert soft_result.capture_speed_m_s <= 0.5
    assert paper.caught and not paper.held, paper
    assert "not closed" in paper.grip, paper.grip


def test_a_tracker_without_ids_gets_its_ball_held_and_the_cell_says_it_sent_none():
    """A tracker that leaves ``child_frame_id`` empty: the supervisor tells balls apart itself."""
    from dcnlp_planner.ros.sim_cell import summarize
    from dcnlp_planner.sim.cell import CellRun
    from dcnlp_planner.sim.loop import run_loop
    from dcnlp_planner.supervisor.catch import SupervisorSettings
    [throw] = throws(1, "paper")
    anonymous = CellSettings(noise_m=0.002, tracker_ids=False)
    probe = CellRun([throw], anonymous, start_s=0.0)
    seen = []
    while not probe.done and len(seen) < 5:
        seen += probe.advance(probe.time_s + 0.05)["estimates"]
    assert seen and {e.target_id for e in seen} == {""}
    settings = CatchSettings()
    config = settings.approach_config(BASE)
    planner = InterceptPlanner(config)
    cell, _ = run_loop([throw], planner, anonymous,
                       SupervisorSettings(latency_margin_s=0.02, hold_mode="feedback"),
                       seed=0, time_scale=0.5, stops=StopPlanner(config, planner.model, settings))
    [result] = cell.results
    assert result.held, result
    summary = summarize(cell.results, anonymous, {"distribution": "paper", "seed": 0})
    assert summary["tracker_ids"] is False and summary["held"] == 1


@pytest.mark.parametrize("field, value", [
    ("catch_speed_m_s", -0.1), ("ball_mass_kg", -1.0), ("stop_time_s", 0.0),
    ("ball_radius_m", float("nan")), ("grip_force_n", 0.0),
    ("catch_rate_limit_rad_s", -1.0)])
def test_bad_catch_settings_are_refused(field, value):
    with pytest.raises(ConfigurationError, match=field):
        CatchSettings(**{field: value})


@pytest.mark.parametrize("field, value", [
    ("ball_clearance_m", 0.2), ("ball_clearance_m", -0.01), ("catch_rate_limit_rad_s", 0.0),
    ("self_clearance_m", 1.5)])
def test_bad_catch_bounds_of_the_planner_are_refused(field, value):
    with pytest.raises(ConfigurationError, match=field):
        PlannerConfig(**{field: value})


@pytest.mark.parametrize("args, text", [
    (["--ball-radius", "-1"], "ball_radius_m must be"),
    (["--catch-speed", "nan"], "catch-speed"),
    (["--stop-time", "0"], "stop_time_s must be positive"),
    (["--ball-mass", "-0.1"], "ball_mass_kg must be"),
    (["--stop-time", "0.03", "--torque-limit", "40"], "is too short to bring the arm")])
def test_bad_catch_options_are_one_line_and_exit_2(args, text):
    proc = subprocess.run([sys.executable, "-m", "dcnlp_planner", "solve", *args],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert text in lines[-1], proc.stderr
    assert "Traceback" not in proc.stderr


def test_the_cell_says_which_link_a_ball_hit_before_any_capture():
    """A ball dropped onto the arm at rest (link 2 lies along y at home): batted, not caught."""
    from dcnlp_planner.sim.cell import CellRun
    from dcnlp_planner.sim.throws import Throw
    drop = Throw(TargetRelease((1.0, -0.5, 0.4)), "drop", False)
    cell = CellRun([drop], CellSettings(), start_s=0.0)
    while not cell.done:
        cell.advance(cell.time_s + 0.05)
    [result] = cell.results
    assert not result.held and result.capture_s is None
    assert result.grip.startswith("the ball hit link2 "), result.grip


def test_a_map_of_soft_catches_is_refused_by_an_intercept_planner_saying_so():
    from pathlib import Path

    from dcnlp_planner.core.library import SolutionLibrary
    from dcnlp_planner.errors import MapFileError
    shipped = Path(__file__).resolve().parents[1] / "maps" / "cell_map.npz"
    paper = InterceptPlanner(replace(BASE, terminal="intercept"))
    with pytest.raises(MapFileError, match="holds soft catches and this planner makes "
                                           "intercept ones.*--catch intercept"):
        SolutionLibrary.load(shipped, paper.nlp)


def test_make_demos_side_by_side_shows_case0_soft_moving_with_the_ball_and_the_intercept_not(
        tmp_path, capsys):
    from dcnlp_planner.tools import cli, modes
    soft, paper = tmp_path / "case0", tmp_path / "case0_intercept"
    assert cli.main(["solve", "--out", str(soft)]) == 0
    assert cli.main(["solve", "--catch", "intercept", "--out", str(paper)]) == 0
    capsys.readouterr()
    assert modes.main([str(soft), str(paper)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    rows = {cells[0]: cells for cells in
            ([c.strip() for c in line.strip("|").split("|")] for line in lines[2:])}
    assert set(rows) == {"soft", "intercept"}
    speed = modes.COLUMNS.index("relative speed at the catch (m/s)")
    assert float(rows["soft"][speed]) < SETTINGS.catch_speed_m_s
    assert float(rows["intercept"][speed]) > 1.0  # through the ball
    j, approach, stop = (modes.COLUMNS.index(k) for k in ("J", "J approach", "J stop"))
    assert float(rows["soft"][j]) == pytest.approx(
        float(rows["soft"][approach]) + float(rows["soft"][stop]), abs=0.02)
    assert modes.main([str(tmp_path / "nothing")]) == 2
