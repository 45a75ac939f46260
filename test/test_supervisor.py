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


"""The catch supervisor with a fake clock and the real planner: every decision, repeatably.

The clock only moves when a test moves it (or when a hook placed on it fires), so what the
supervisor decides does not depend on how fast this machine solves.
"""

from dataclasses import replace
import json
import time

import numpy as np
import pytest

from dcnlp_planner.core.execution import state_at
from dcnlp_planner.core.problem import PlannerConfig, Sphere, TargetRelease
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.supervisor.catch import (absorbed_ids, BallEstimate, CatchSupervisor,
                                            JointMeasurement, SupervisorSettings)
from dcnlp_planner.supervisor.decisions import MAX_PLAN_ATTEMPTS

PAPER = TargetRelease((1.0, 0.5, 0.0))
T0 = 1_000_000_000_000  # ns: the fake clock's epoch


class FakeClock:
    """Time (ns) that moves only when told; ``hooks`` run on the n-th reading."""

    def __init__(self, now_ns: int = T0):
        self.now_ns = now_ns
        self.readings = 0
        self.hooks: dict[int, object] = {}

    def __call__(self) -> int:
        self.readings += 1
        hook = self.hooks.pop(self.readings, None)
        if hook is not None:
            hook()
        return self.now_ns

    def advance(self, seconds: float) -> None:
        self.now_ns += int(round(seconds * 1e9))


@pytest.fixture(scope="module")
def planner():
    return InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0))


@pytest.fixture
def clock():
    return FakeClock()


def _supervisor(planner, clock, **settings):
    planner.reset()
    return CatchSupervisor(planner, clock, SupervisorSettings(
        latency_budget_s=settings.pop("latency_budget_s", 0.02),
        max_intercept_error_m=0.02, **settings))


def _estimate(seq, stamp_ns, release=PAPER, target_id="", sigma=None):
    return BallEstimate(seq, stamp_ns, release, target_id, sigma)


def _seen_at(release: TargetRelease, release_ns: int, stamp_ns: int, noise=(0.0, 0.0, 0.0)):
    """The ball ``release`` (released at ``release_ns``) as a tracker sees it at ``stamp_ns``."""
    seen = release.advanced((stamp_ns - release_ns) * 1e-9)
    return TargetRelease(tuple(np.add(seen.position_m, noise)), seen.velocity_m_s)


def test_estimates_with_one_id_are_one_target_and_another_id_is_a_new_one(planner, clock):
    sup = _supervisor(planner, clock)
    assert sup.on_estimate(_estimate(0, T0, target_id="a")) is None
    near = _seen_at(PAPER, T0, T0 + 10 ** 7, noise=(0.03, 0.0, 0.0))
    assert sup.on_estimate(_estimate(1, T0 + 10 ** 7, near, target_id="a")) is None
    assert sup.stats["targets"] == 1 and sup.stats["refined"] == 1
    # Another id is another ball, wherever it is.
    assert sup.on_estimate(_estimate(2, T0 + 2 * 10 ** 7, target_id="b")) is None
    assert sup.stats["targets"] == 2
    # With outliers not ignored, an id alone decides: a far estimate refines its ball.
    sup = _supervisor(planner, clock, outlier_window_s=0.0)
    sup.on_estimate(_estimate(0, T0, target_id="a"))
    far = TargetRelease((3.0, -2.0, 1.0))
    assert sup.on_estimate(_estimate(1, T0 + 10 ** 7, far, target_id="a")) is None
    assert sup.stats["targets"] == 1 and sup.stats["refined"] == 1


def _ball_position(sup) -> np.ndarray:
    return np.asarray(sup.track.newest.release.position_m)


def test_a_glitch_with_the_balls_id_is_ignored_and_a_lasting_jump_restarts_its_track(
        planner, clock):
    # 10 ms apart: the estimates 0, 10 and 20 ms after a jump's first are ignored.
    sup = _supervisor(planner, clock, outlier_window_s=0.025)
    period = 10_000_000
    stamps = [T0 + k * period for k in range(12)]
    for k in range(5):
        assert sup.on_estimate(_estimate(k, stamps[k], _seen_at(PAPER, T0, stamps[k]),
                                         "ball", 0.002)) is None
    fused = _ball_position(sup)
    glitch = _seen_at(PAPER, T0, stamps[5], noise=(0.3, 0.0, 0.0))
    out = sup.on_estimate(_estimate(5, stamps[5], glitch, "ball", 0.002))
    assert out.kind == "refuse" and out.level == "WARN" and out.status == "outlier"
    assert out.values["request_id"] == 5 and out.values["innovation_m"] == pytest.approx(
        0.3, abs=0.01)
    assert "outlier_window_s = 0.025 s" in out.message and "restarts the ball's track" in (
        out.message)
    # Nothing of it entered the ball's track, and the next good estimate refines it.
    assert np.array_equal(_ball_position(sup), fused) and sup.stats["targets"] == 1
    assert sup.on_estimate(_estimate(6, stamps[6], _seen_at(PAPER, T0, stamps[6]),
                                     "ball", 0.002)) is None
    assert np.allclose(_ball_position(sup), _seen_at(PAPER, T0, stamps[6]).position_m,
                       atol=1e-6)
    # A jump that lasts: three ignored, the fourth restarts the track from itself.
    moved = TargetRelease((1.3, 0.5, 0.0))
    outcomes = [sup.on_estimate(_estimate(k, stamps[k], _seen_at(moved, stamps[6], stamps[k]),
                                          "ball", 0.002)) for k in range(7, 11)]
    assert [o.status if o else None for o in outcomes] == ["outlier"] * 3 + [None]
    assert sup.stats["outliers"] == 4 and sup.stats["restarted"] == 1
    assert sup.stats["targets"] == 1  # the same ball, its track restarted
    assert np.allclose(_ball_position(sup), _seen_at(moved, stamps[6], stamps[10]).position_m)
    assert sup.on_estimate(_estimate(11, stamps[11], _seen_at(moved, stamps[6], stamps[11]),
                                     "ball", 0.002)) is None
    out = sup.step()  # planned from the restarted track
    assert out.kind == "publish" and out.values["request_id"] == 11, out.message
    assert np.allclose(json.loads(out.values["ball"])[:3],
                       _seen_at(moved, stamps[6], stamps[11]).position_m, atol=1e-3)


def test_without_ids_a_glitch_is_an_outlier_only_while_a_ball_is_being_caught(planner, clock):
    sup = _supervisor(planner, clock, outlier_window_s=0.025)
    sup.on_estimate(_estimate(0, T0))
    assert sup.step().kind == "publish"
    clock.advance(0.05)
    glitch = _seen_at(PAPER, T0, clock.now_ns, noise=(0.3, 0.0, 0.0))
    out = sup.on_estimate(_estimate(1, clock.now_ns, glitch))
    assert out.status == "outlier" and "is a new ball" in out.message
    assert sup.stats["targets"] == 1
    # The ball itself, next: the same target, and planned from.
    clock.advance(0.01)
    assert sup.on_estimate(_estimate(2, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns))) is None
    assert sup.stats["targets"] == 1 and sup.stats["refined"] == 1
    # Four in a row off the ball: the fourth is a new ball (two balls in the air).
    other = TargetRelease((1.3, 0.2, 0.0))
    seen = []
    for k in range(3, 7):
        clock.advance(0.01)
        seen.append(sup.on_estimate(_estimate(k, clock.now_ns, _seen_at(other, T0,
                                                                        clock.now_ns))))
    assert [o.status if o else None for o in seen] == ["outlier"] * 3 + [None]
    assert sup.stats["targets"] == 2
    # With no ball being caught, an estimate off the last one's track is a new ball at once.
    sup = _supervisor(planner, clock)
    sup.on_estimate(_estimate(0, clock.now_ns))
    clock.advance(0.01)
    assert sup.on_estimate(_estimate(1, clock.now_ns, TargetRelease((1.3, 0.2, 0.0)))) is None
    assert sup.stats["targets"] == 2


def test_without_an_id_the_gate_decides_and_covariance_widens_it(planner, clock):
    sup = _supervisor(planner, clock, gate_m=0.05, gate_sigmas=3.0)
    sup.on_estimate(_estimate(0, T0))
    later = T0 + 20_000_000
    near = _seen_at(PAPER, T0, later, noise=(0.03, 0.0, 0.0))
    sup.on_estimate(_estimate(1, later, near))
    assert sup.stats["targets"] == 1  # 3 cm from the prediction: the same ball
    off = _seen_at(PAPER, T0, later + 10 ** 7, noise=(0.2, 0.0, 0.0))
    sup.on_estimate(_estimate(2, later + 10 ** 7, off))
    assert sup.stats["targets"] == 2  # 20 cm off: another ball
    # The same 20 cm with a tracker that says it is 10 cm unsure: within 3 sigma.
    sup = _supervisor(planner, clock)
    sup.on_estimate(_estimate(0, T0, sigma=0.1))
    sup.on_estimate(_estimate(1, later + 10 ** 7, off, sigma=0.1))
    assert sup.stats["targets"] == 1


def test_stamps_going_backwards_and_far_future_stamps_are_refused(planner, clock):
    sup = _supervisor(planner, clock)
    sup.on_estimate(_estimate(0, T0 + 10 ** 8, target_id="a"))
    back = sup.on_estimate(_estimate(1, T0, target_id="a"))
    assert back.kind == "refuse" and back.status == "stale" and "backwards" in back.message
    future = sup.on_estimate(_estimate(2, T0 + 11 * 10 ** 9, target_id="a"))
    assert future.level == "ERROR" and "in the future" in future.message
    # The newer, valid estimate is the one kept.
    out = sup.step()
    assert out.values["request_id"] == 0


def test_first_estimate_gets_a_full_plan_starting_at_an_announced_release(planner, clock):
    sup = _supervisor(planner, clock)
    sup.on_estimate(_estimate(0, T0 + 10 ** 9))  # released one second from now
    out = sup.step()
    assert out.kind == "publish", out.message
    plan = out.plan
    assert plan.mode == "full" and plan.start_ns == T0 + 10 ** 9
    assert plan.start_source == "home" and out.values["start_delay_s"] == 0.0
    assert sup.step() is None and not sup.has_work()


def test_solve_times_are_measured_on_the_timer_passed_in(planner, clock):
    """A simulation's clock that runs slower than the machine needs its budgets to agree."""
    real = time.perf_counter()
    sup = _supervisor(planner, clock, latency_budget_s=0.0, max_latency_budget_s=1e6,
                      latency_margin_s=0.0)
    sup.timer = lambda: time.perf_counter() * 1000.0  # a machine 1000 x slower
    sup.on_estimate(_estimate(0, T0, target_id="ball"))
    sup.step()
    took_s = time.perf_counter() - real
    # Its one full solve, timed on that machine: 1000 x what it took here, to within the
    # time the test itself spent around it.
    assert 1000.0 * 0.5 * took_s < sup.latency_budget_s("full") / 1.5 < 1000.0 * took_s


def _thrown_and_planned(planner, clock, **settings):
    sup = _supervisor(planner, clock, **settings)
    sup.on_estimate(_estimate(0, T0, target_id="ball"))
    first = sup.step()
    assert first.kind == "publish", first.message
    return sup, first.plan


def test_an_update_splices_continuously_into_the_plan_in_force(planner, clock):
    sup, first = _thrown_and_planned(planner, clock)
    clock.advance(0.1)
    noisy = _seen_at(PAPER, T0, clock.now_ns, noise=(0.002, -0.001, 0.0))
    sup.on_estimate(_estimate(1, clock.now_ns, noisy, target_id="ball"))
    out = sup.step()
    assert out.kind == "publish", out.message
    plan = out.plan
    assert plan.mode == "update" and plan.start_source == "plan"
    assert plan.start_ns == clock.now_ns + 20_000_000  # the fixed latency budget
    # Positions and velocities continue the plan in force at the splice time.
    expected = state_at(first.solution, (plan.start_ns - first.start_ns) * 1e-9, first.braking)
    assert np.allclose(plan.solution.request.start_state, expected, atol=1e-12)
    # Warm from the shifted plan: a few iterations, and the catch moves by the noise only.
    assert plan.solution.iterations <= 8 and plan.solution.warm_started
    catch_first = first.start_ns * 1e-9 + first.solution.tf_s
    catch_new = plan.start_ns * 1e-9 + plan.solution.tf_s
    assert catch_new == pytest.approx(catch_first, abs=0.01)


def test_real_time_iterations_send_checked_iterates_and_refuse_the_rest(clock):
    rti = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0, update_iterations=1))
    # The 10 cm jump below is the ball's, not a tracker's glitch: no estimate is ignored.
    sup, first = _thrown_and_planned(rti, clock, outlier_window_s=0.0)
    assert first.solution.status == "solved"  # a new ball's full solve converges
    clock.advance(0.1)
    noisy = _seen_at(PAPER, T0, clock.now_ns, noise=(0.002, -0.001, 0.0))
    sup.on_estimate(_estimate(1, clock.now_ns, noisy, target_id="ball"))
    out = sup.step()
    # One fatrop iteration, not converged: sent as "iterated" at level OK, spliced on.
    assert out.kind == "publish" and out.level == "OK", out.message
    assert out.status == out.values["status"] == "iterated"
    assert out.plan.mode == "update" and out.plan.solution.iterations <= 2
    expected = state_at(first.solution, (out.plan.start_ns - first.start_ns) * 1e-9,
                        first.braking)
    assert np.allclose(out.plan.solution.request.start_state, expected, atol=1e-12)
    assert out.plan.solution.intercept_error_m <= 0.01
    # A 10 cm jump is more than one iteration can follow: that iterate fails its
    # open-loop check and is not sent; the plan in force no longer meets the ball, so a
    # full solve replaces it.
    clock.advance(0.01)
    jumped = _seen_at(PAPER, T0, clock.now_ns, noise=(0.1, 0.0, 0.0))
    sup.on_estimate(_estimate(2, clock.now_ns, jumped, target_id="ball"))
    out = sup.step()
    assert out.kind == "publish" and out.plan.mode == "full", out.message
    assert "real-time iterate" in out.values["fallback_reason"]
    assert out.status == "solved"


def test_the_obstacle_free_twin_plans_only_while_no_sphere_is_known(clock):
    main = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1, update_iterations=1))
    twin = InterceptPlanner(main.config.without_slots())
    sup = CatchSupervisor(main, clock, SupervisorSettings(latency_budget_s=0.02,
                                                          max_intercept_error_m=0.02),
                          free_planner=twin)
    sup.on_estimate(_estimate(0, T0, target_id="ball"))
    first = sup.step()
    # A new ball's full solve runs on the twin as well.
    assert first.plan.mode == "full" and first.values["obstacle_slots"] == 0
    for seq, spheres in ((1, ()), (2, (Sphere((0.761, -1.058, -1.486), 0.3),))):
        sup.settings = replace(sup.settings, obstacles=spheres)
        clock.advance(0.05)
        seen = _seen_at(PAPER, T0, clock.now_ns)
        sup.on_estimate(_estimate(seq, clock.now_ns, seen, target_id="ball"))
        out = sup.step()
        assert out.kind == "publish" and out.plan.mode == "update", out.message
        # The twin while no sphere is known; the main NLP, with its slot, once one is.
        assert out.values["obstacle_slots"] == (0 if not spheres else 1)
        assert out.plan.solution.request.obstacles == spheres
    # A new ball while the sphere is there: its full solve is the main NLP's.
    clock.advance(0.05)
    sup.on_estimate(_estimate(3, clock.now_ns, TargetRelease((1.2, 0.3, 0.2)), target_id="b2"))
    out = sup.step()
    assert out.plan.mode == "full" and out.values["obstacle_slots"] == 1, out.message


def test_fresh_joint_states_correct_the_start_and_stale_ones_do_not(planner, clock):
    sup, first = _thrown_and_planned(planner, clock, joint_state_max_age_s=0.05)
    clock.advance(0.1)
    t_meas = clock.now_ns - 10_000_000
    planned = state_at(first.solution, (t_meas - first.start_ns) * 1e-9, first.braking)
    offset = np.array([0.01, 0.0, -0.02, 0.0, 0.0, 0.05])  # the arm lags its plan a little
    sup.on_joint_state(JointMeasurement(t_meas, tuple(planned + offset)))
    sup.on_estimate(_estimate(1, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns), "ball"))
    out = sup.step()
    assert out.plan.start_source == "joint_states"
    # The measured state carried to the splice by MuJoCo (an engine of its own, 0.01 ms
    # steps) under the torques the plan in force commands meanwhile.
    from dcnlp_planner.sim.cell import ArmSimulator
    sim = ArmSimulator(timestep_s=1e-5)
    measured = planned + offset
    sim.reset(measured[0::2], measured[1::2])
    schedule, t = first.schedule, (t_meas - first.start_ns) * 1e-9
    while t < (out.plan.start_ns - first.start_ns) * 1e-9 - 1e-9:
        k = int(np.searchsorted(schedule.start_times_s, t + 1e-9, side="right")) - 1
        sim.hold(schedule.torques[k])
        sim.step()
        t += 1e-5
    expected = np.empty(6)
    expected[0::2], expected[1::2] = sim.q, sim.qd
    start = np.asarray(out.plan.solution.request.start_state)
    assert np.allclose(start, expected, atol=2e-4), start - expected
    # Not the plan's motion added to the offset: under held torques the offset grows.
    at_splice = state_at(first.solution, (out.plan.start_ns - first.start_ns) * 1e-9)
    assert np.abs(start - (at_splice + offset)).max() > 10 * np.abs(start - expected).max()
    clock.advance(0.2)  # the last measurement is now 0.21 s old
    sup.on_estimate(_estimate(2, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns), "ball"))
    assert sup.step().plan.start_source == "plan"


def test_a_plan_that_misses_a_newer_estimate_is_replanned_and_one_that_fits_is_kept(
        planner, clock):
    # The 5 cm move is the ball's (a tracker's correction), not a glitch to ignore.
    sup, first = _thrown_and_planned(planner, clock, outlier_window_s=0.0)
    clock.advance(0.05)
    sup.on_estimate(_estimate(1, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns), "ball"))
    # While estimate 1 is being solved, estimate 2 arrives: 5 cm off. Placed on the clock
    # reading the supervisor takes after the solve (its deadline check: the second reading
    # of a step without joint states, the splice time being the first).
    moved = _seen_at(PAPER, T0, clock.now_ns, noise=(0.05, 0.0, 0.0))
    readings = clock.readings
    clock.hooks[readings + 2] = lambda: sup.on_estimate(
        _estimate(2, clock.now_ns, moved, "ball"))
    out = sup.step()
    assert out.kind == "replan" and "misses estimate 2" in out.message
    assert sup.has_work()
    again = sup.step()
    assert again.kind == "publish" and again.values["request_id"] == 2
    # A newer estimate that agrees (1 mm) does not cost the finished plan.
    clock.advance(0.05)
    sup.on_estimate(_estimate(3, clock.now_ns, _seen_at(moved, clock.now_ns - 50_000_000,
                                                        clock.now_ns), "ball"))
    readings = clock.readings
    agree = _seen_at(moved, clock.now_ns - 50_000_000, clock.now_ns, noise=(0.001, 0, 0))
    clock.hooks[readings + 2] = lambda: sup.on_estimate(_estimate(4, clock.now_ns, agree, "ball"))
    kept = sup.step()
    assert kept.kind == "publish" and kept.values["newest_miss_m"] < 0.02


def test_a_late_plan_is_replanned_and_after_three_late_full_solves_refused(planner, clock):
    sup = _supervisor(planner, clock, latency_budget_s=0.02)
    sup.on_estimate(_estimate(0, T0))
    for attempt in range(1, MAX_PLAN_ATTEMPTS + 1):
        # Each solve "takes" 50 ms: the clock jumps while the planner runs.
        readings = clock.readings
        clock.hooks[readings + 2] = lambda: clock.advance(0.05)
        out = sup.step()
        if attempt < MAX_PLAN_ATTEMPTS:
            assert out.kind == "replan" and out.status == "late", out.message
            assert sup.has_work()
    assert out.kind == "refuse" and out.status == "deadline_missed"
    assert "3 attempts" in out.message and not sup.has_work()


def test_a_new_balls_late_plan_from_rest_starts_late_as_a_head_start_and_is_updated(
        planner, clock):
    """Ready 10 ms after its start, a new ball's plan from rest is started later as it is.

    The arm is still where the plan starts, so the plan is sent provisional (a head start)
    a head-start latency from now, and this estimate is planned again as an update spliced
    into it; solved again from scratch it would start a full solve's budget later. Without
    ``head_start``, or from an arm in motion, it is re-planned as before.
    """
    sup = _supervisor(planner, clock, latency_budget_s=0.02)
    sup.on_estimate(_estimate(0, T0, target_id="ball"))
    readings = clock.readings
    clock.hooks[readings + 2] = lambda: clock.advance(0.03)  # the solve "takes" 30 ms
    out = sup.step()
    assert out.kind == "publish" and out.status == "provisional", out.message
    assert out.plan.mode == "head_start" and "ready 10.0 ms after its start time" in out.message
    assert out.plan.start_ns == clock.now_ns + 20_000_000  # MIN_HEAD_START_LATENCY_S
    assert out.values["retimed_ms"] == pytest.approx(30.0)
    assert sup.has_work()  # the same estimate again, as an update
    update = sup.step()
    assert update.kind == "publish" and update.plan.mode == "update", update.message
    assert update.plan.solution.intercept_error_m <= 0.02

    sup = _supervisor(planner, clock, latency_budget_s=0.02, head_start=False)
    sup.on_estimate(_estimate(1, clock.now_ns, target_id="other"))
    readings = clock.readings
    clock.hooks[readings + 2] = lambda: clock.advance(0.03)
    out = sup.step()
    assert out.kind == "replan" and out.status == "late", out.message

    sup = _supervisor(planner, clock, latency_budget_s=0.02)
    # Measured now: joint 1 turning at 0.5 rad/s (a fresh measurement is the start state).
    sup.on_joint_state(JointMeasurement(clock.now_ns, (0.0, 0.5, 0.0, 0.0, 0.0, 0.0)))
    sup.on_estimate(_estimate(2, clock.now_ns, target_id="third"))
    readings = clock.readings
    clock.hooks[readings + 2] = lambda: clock.advance(0.03)
    out = sup.step()
    assert out.kind == "replan" and out.status == "late", out.message
    assert out.values["start_source"] == "joint_states"


def test_the_latency_budget_tracks_solves_is_bounded_and_can_be_fixed(planner, clock):
    sup = _supervisor(planner, clock, latency_budget_s=0.0, max_latency_budget_s=0.3,
                      latency_margin_s=0.005)
    for _ in range(20):
        sup.record_solve_time("update", 0.004)
    assert sup.latency_budget_s("update") == pytest.approx(1.2 * 0.004 + 0.005)
    for _ in range(10):
        sup.record_solve_time("full", 0.05)
    for _ in range(10):
        sup.record_solve_time("full", 0.1)
    # Full solves cover their slow tail: 1.5 x the 90th percentile.
    assert sup.latency_budget_s("full") == pytest.approx(1.5 * 0.1 + 0.005)
    for _ in range(20):
        sup.record_solve_time("full", 5.0)  # a stalled machine
    assert sup.latency_budget_s("full") == 0.3  # bounded: it cannot latch past the reach
    sup.settings = SupervisorSettings(latency_budget_s=0.07)
    assert sup.latency_budget_s("full") == sup.latency_budget_s("update") == 0.07


def test_a_ball_that_leaves_the_reach_drops_its_target_and_the_plan_runs_out(planner, clock):
    sup, first = _thrown_and_planned(planner, clock, outlier_window_s=0.0)
    clock.advance(0.1)
    gone = TargetRelease((40.0, 0.0, 0.0))  # the tracker now puts the ball far away
    sup.on_estimate(_estimate(1, clock.now_ns, gone, "ball"))
    out = sup.step()
    assert out.kind == "refuse" and out.status == "lost" and "brakes to rest" in out.message
    assert sup.plan_in_force is first  # still in force: it ends braked, at rest
    assert first.braking is not None and np.allclose(first.schedule.end_qd, 0.0)
    clock.advance(0.01)
    sup.on_estimate(_estimate(2, clock.now_ns, gone, "ball"))
    assert sup.step() is None  # the lost target is not re-planned at every estimate


def test_no_update_is_spliced_into_the_last_moments_before_the_catch(planner, clock):
    sup, first = _thrown_and_planned(planner, clock, min_update_lead_s=0.03)
    clock.advance(first.solution.tf_s - 0.03)
    sup.on_estimate(_estimate(1, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns), "ball"))
    out = sup.step()
    assert out.kind == "keep" and sup.plan_in_force is first


def test_every_estimate_is_accounted_for_by_its_own_outcome_or_a_later_ones_range(
        planner, clock):
    sup = _supervisor(planner, clock, outlier_window_s=0.0)  # the 5 cm move is the ball's
    for seq in range(5):  # a burst: five estimates of one ball before the first step
        sup.on_estimate(_estimate(seq, T0 + seq * 1_000_000, target_id="ball"))
    out = sup.step()
    assert out.values["request_id"] == 4 and out.values["absorbed"] == "0-3"
    assert list(absorbed_ids(out.values)) == [0, 1, 2, 3] and not absorbed_ids({})
    # A plan made obsolete by a newer estimate is not reported itself: the next one says so.
    clock.advance(0.05)
    sup.on_estimate(_estimate(5, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns), "ball"))
    moved = _seen_at(PAPER, T0, clock.now_ns, noise=(0.05, 0.0, 0.0))
    clock.hooks[clock.readings + 2] = lambda: sup.on_estimate(
        _estimate(6, clock.now_ns, moved, "ball"))
    assert sup.step().kind == "replan"
    after = sup.step()
    assert after.values["request_id"] == 6 and after.values["absorbed"] == "5-5"
    assert sup.step() is None


def test_refusals_walk_a_slow_budget_back_instead_of_freezing_it(planner, clock):
    sup = _supervisor(planner, clock, latency_budget_s=0.0, max_latency_budget_s=0.5,
                      latency_margin_s=0.0)
    for _ in range(5):
        sup.record_solve_time("full", 0.1)
    sup.record_solve_time("full", 2.0)  # one stalled solve
    sup.record_solve_time("full", 2.0)
    assert sup.latency_budget_s("full") == 0.5
    falling = TargetRelease((1.0, 0.5, -2.9))  # out of reach unless planned at once
    for seq in range(3):
        sup.on_estimate(_estimate(seq, clock.now_ns, falling.advanced(0.2 * seq)))
        out = sup.step()
        assert out.status == "rejected"
    assert sup.latency_budget_s("full") == pytest.approx(0.15)


def test_fusing_a_balls_estimates_sharpens_its_prediction():
    from dcnlp_planner.supervisor.catch import fuse
    rng = np.random.default_rng(11)
    ball = TargetRelease((1.2, 0.3, 0.1), (-0.4, 0.1, 2.5))
    history = []
    for k in range(40):  # 0.4 s at 100 Hz, 2 mm and 0.05 m/s of noise
        seen = ball.advanced(k * 0.01)
        noisy = TargetRelease(tuple(np.add(seen.position_m, rng.normal(0, 0.002, 3))),
                              tuple(np.add(seen.velocity_m_s, rng.normal(0, 0.05, 3))))
        history.append(BallEstimate(k, T0 + k * 10_000_000, noisy, "b", 0.002, 0.05))
    fused = fuse(history, 0.5, 9.81)
    truth = ball.advanced(0.39)
    raw = history[-1].release
    err = np.linalg.norm(np.subtract(fused.release.position_m, truth.position_m))
    err_raw = np.linalg.norm(np.subtract(raw.position_m, truth.position_m))
    verr = np.linalg.norm(np.subtract(fused.release.velocity_m_s, truth.velocity_m_s))
    verr_raw = np.linalg.norm(np.subtract(raw.velocity_m_s, truth.velocity_m_s))
    assert err < err_raw / 2 and verr < verr_raw / 3
    assert fused.position_sigma_m < 0.002 and fused.velocity_sigma_m_s < 0.05
    assert fuse(history, 0.0, 9.81) is history[-1]      # off
    assert fuse(history[:2], 0.5, 9.81) is history[1]   # too few to fit


def _weighted_ballistic_fit(history, window_s, g):
    """The fit of ``fuse`` stated as its least-squares problem and handed to lstsq."""
    newest = history[-1]
    used = [e for e in history if e.stamp_ns >= newest.stamp_ns - window_s * 1e9]
    t = np.array([(e.stamp_ns - newest.stamp_ns) * 1e-9 for e in used])
    sig = np.array([e.position_sigma_m or 1.0 for e in used])
    rows = [np.stack([np.ones_like(t), t], 1) / sig[:, None]]
    rhs = [(np.array([e.release.position_m for e in used])
            + np.outer(0.5 * g * t ** 2, [0, 0, 1])) / sig[:, None]]
    if all(e.position_sigma_m and e.velocity_sigma_m_s for e in used):
        vs = np.array([e.velocity_sigma_m_s for e in used])
        rows.append(np.stack([np.zeros_like(t), np.ones_like(t)], 1) / vs[:, None])
        rhs.append((np.array([e.release.velocity_m_s for e in used])
                    + np.outer(g * t, [0, 0, 1])) / vs[:, None])
    a, b = np.vstack(rows), np.vstack(rhs)
    x = np.linalg.lstsq(a, b, rcond=None)[0]
    return x[0], x[1], np.sqrt(np.diag(np.linalg.inv(a.T @ a)))


def test_fusion_is_the_weighted_ballistic_least_squares_fit_and_keeps_500_estimates():
    from dcnlp_planner.supervisor.catch import BallTrack, fuse
    rng = np.random.default_rng(5)
    ball = TargetRelease((0.9, -0.2, 0.3), (0.5, 0.2, 2.0))
    for sigmas in ((0.002, 0.03), (0.004, None), (None, None)):
        history = []
        for k in range(60):  # 30 Hz, jittered: 2 s, of which the fit takes 0.5 s
            stamp = T0 + int(k / 30 * 1e9) + int(rng.integers(0, 4_000_000))
            seen = ball.advanced((stamp - T0) * 1e-9)
            history.append(BallEstimate(k, stamp, TargetRelease(
                tuple(np.add(seen.position_m, rng.normal(0, 0.003, 3))),
                tuple(np.add(seen.velocity_m_s, rng.normal(0, 0.03, 3)))), "b", *sigmas))
        fused = fuse(history, 0.5, 9.81)
        position, velocity, std = _weighted_ballistic_fit(history, 0.5, 9.81)
        assert np.allclose(fused.release.position_m, position, atol=1e-9)
        assert np.allclose(fused.release.velocity_m_s, velocity, atol=1e-9)
        if sigmas[0] is None:
            assert fused.position_sigma_m is None and fused.velocity_sigma_m_s is None
        else:
            assert fused.position_sigma_m == pytest.approx(std[0], rel=1e-9)
            assert fused.velocity_sigma_m_s == pytest.approx(std[1], rel=1e-9)
    # A track holds the newest 500 estimates, however many came (a 1 kHz stream's 1.2 s).
    track, stream = BallTrack(500), []
    for k in range(1200):
        stamp = T0 + k * 1_000_000
        stream.append(BallEstimate(k, stamp, ball.advanced(k * 1e-3), "b", 0.002, 0.03))
        track.append(stream[-1])
    assert len(track) == 500
    ref = _weighted_ballistic_fit(stream[-500:], 1.0, 9.81)
    fused = track.fused(1.0, 9.81)  # the window reaches back past the 500 kept
    assert np.allclose(fused.release.position_m, ref[0], atol=1e-9)
    assert np.allclose(fused.release.position_m, ball.advanced(1.199).position_m, atol=1e-9)


def test_a_ball_that_never_comes_within_reach_is_refused_three_times_then_counted(
        planner, clock):
    sup = _supervisor(planner, clock)
    wide = TargetRelease((3.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # lands 3 m out: never in reach
    for seq in range(3):
        clock.advance(0.01)
        sup.on_estimate(_estimate(seq, clock.now_ns, _seen_at(wide, T0, clock.now_ns), "far"))
        out = sup.step()
        assert out.kind == "refuse" and out.status == "rejected"
    assert "its later estimates are planned only once one comes within reach" in out.message
    clock.advance(0.01)
    sup.on_estimate(_estimate(3, clock.now_ns, _seen_at(wide, T0, clock.now_ns), "far"))
    assert sup.step() is None and sup.stats["dropped"] >= 1
    # The same ball seen better: its track now comes within reach, and it is planned again
    # (a short track's velocity is the noisiest, and cost a catchable lob in the cell).
    toward = TargetRelease(wide.advanced(0.04).position_m, (-2.5, 0.0, 1.5))
    outcome, seq, stamp = None, 4, clock.now_ns
    while outcome is None or outcome.kind not in ("publish", "refuse"):
        assert seq < 30, "the ball was never planned again"
        clock.advance(0.01)
        sup.on_estimate(_estimate(seq, clock.now_ns, _seen_at(toward, stamp, clock.now_ns),
                                  "far"))
        outcome, seq = sup.step(), seq + 1
    assert outcome.kind == "publish", outcome.message
    # A ball the arm could reach but not in time is refused every time: a faster plan
    # (the budget walks down with each refusal) may still catch a later estimate.
    late = _supervisor(planner, clock, latency_budget_s=1.9)
    for seq in range(4):
        clock.advance(0.01)
        late.on_estimate(_estimate(seq, clock.now_ns, _seen_at(PAPER, T0, clock.now_ns), "b"))
        out = late.step()
        assert out is not None and out.kind == "refuse", out
    # The next ball is planned as usual.
    clock.advance(0.01)
    sup.on_estimate(_estimate(4, clock.now_ns, _seen_at(PAPER, clock.now_ns, clock.now_ns),
                              "near"))
    assert sup.step().kind == "publish"


def test_the_warm_up_loads_everything_a_first_plan_evaluates(clock):
    # What a first plan's schedule evaluates (the arm's inverse dynamics for braking, its
    # gravity for the hold) is compiled on first use: the warm-up must do it, or an empty
    # cache costs the first ball its head start (0.3 s, measured).
    planner = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=0))
    sup = _supervisor(planner, clock)
    assert "inverse_dynamics" not in planner.model._numeric
    line = sup.warm_up()
    assert "cold solve solved from a cold start" in line and "update solved" in line
    assert {"inverse_dynamics", "gravity"} <= set(planner.model._numeric)
    assert {name for name, _ in planner.model._buffered} >= {"inverse_dynamics", "gravity"}


@pytest.mark.parametrize("spheres", [(), (Sphere((0.761, -1.058, -1.486), 0.5),)],
                         ids=["none", "static"])
def test_the_warm_up_times_the_planner_that_will_plan(clock, spheres):
    """With static spheres the main NLP plans, around them; without, the twin.

    The warm-up solved the obstacle-free case only, and while no sphere is known its times
    are the twin's: with a static sphere every full plan then took 2-4x its budget (cold
    110-190 ms against the twin's 30-50 ms at n = 30), so a ball's first plan was late
    and re-planned, its first command 0.3-0.5 s after the release (planner_node, measured).
    """
    main = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1, update_iterations=3))
    twin = InterceptPlanner(main.config.without_slots())
    sup = CatchSupervisor(main, clock, SupervisorSettings(obstacles=spheres),
                          free_planner=twin)
    line = sup.warm_up()
    # The paper's drop, around the sphere where there is one (J = 31.07 without).
    cost = float(line.split("(J = ")[1].split(")")[0])
    if spheres:
        assert "cold solve around 1 static sphere(s) solved from a cold start" in line, line
        assert cost > 31.2
    else:
        assert "cold solve solved from a cold start" in line, line
        assert cost == pytest.approx(31.07, abs=0.01)
    # The budget's samples: two full solves and one update of the planner that will plan
    # (the twin's update sample only where the twin plans).
    assert len(sup.budget.samples("full")) == 2
    assert len(sup.budget.samples("update")) == (1 if spheres else 2)


def test_a_static_sphere_on_the_warm_ups_own_catch_does_not_stop_the_warm_up(clock):
    # A sphere around the home posture blocks the warm-up's own start, not the cell's balls
    # (the arm starts from joint_states): it warms up without it, and says so.
    planner = InterceptPlanner(PlannerConfig(segments=30, max_obstacles=1))
    sup = CatchSupervisor(planner, clock, SupervisorSettings(
        obstacles=(Sphere((0.0, 0.0, 0.0), 0.5),)))
    line = sup.warm_up()
    assert "cold solve solved" in line and "the static spheres block the warm-up's own " \
        "catch, so it ran without them: obstacle 0" in line, line


def test_the_budgets_percentile_is_numpys():
    from dcnlp_planner.supervisor.budget import percentile as _percentile
    rng = np.random.default_rng(0)
    for count in (1, 2, 3, 20):
        samples = list(rng.random(count))
        for q in (50, 90):
            assert _percentile(samples, q) == pytest.approx(np.percentile(samples, q), abs=1e-15)


def test_the_head_start_latency_tracks_head_starts_unless_it_is_set(planner, clock):
    sup = _supervisor(planner, clock)
    assert sup.settings.head_start_latency_s == 0.0  # the default: tracked
    assert sup.budget.head_start_latency_s() == 0.02       # no sample yet: the least
    for seconds in (0.004, 0.05, 0.006):
        sup.record_solve_time("head_start", seconds)
    assert sup.budget.head_start_latency_s() == pytest.approx(1.5 * np.percentile(
        [0.004, 0.05, 0.006], 90))
    sup.settings = SupervisorSettings(head_start_latency_s=0.01)
    assert sup.budget.head_start_latency_s() == 0.01       # set: fixed


def test_a_failed_update_whose_full_solve_cannot_start_in_time_keeps_the_plan(clock):
    """Not a refusal: the arm is on the plan in force either way, and the next update may do."""
    rti = InterceptPlanner(PlannerConfig(segments=40, max_obstacles=0, update_iterations=1))
    # Fusion off: the jump is the tracker's correction, not noise to average with.
    sup = _supervisor(rti, clock, latency_budget_s=0.0, max_latency_budget_s=2.0,
                      fusion_window_s=0.0, outlier_window_s=0.0)
    for _ in range(20):
        sup.record_solve_time("update", 0.01)
        sup.record_solve_time("full", 0.02)
    sup.on_estimate(_estimate(0, T0, target_id="ball"))
    first = sup.step().plan
    for _ in range(20):
        sup.record_solve_time("full", 1.0)  # now a full solve's budget is 1.5 s
    clock.advance(0.1)
    jumped = _seen_at(PAPER, T0, clock.now_ns, noise=(0.3, 0.0, 0.0))
    sup.on_estimate(_estimate(1, clock.now_ns, jumped, target_id="ball"))
    out = sup.step()
    assert out.kind == "keep" and out.status == "kept", out.message
    assert out.level == "ERROR" and "missing this estimate's ball by" in out.message
    assert "real-time iterate" in out.message and "tries an update again" in out.message
    assert sup.plan_in_force is first and sup.stats["refused"] == 0
    # The ball is still tracked: the next estimate's update (to convergence this time)
    # brings the arm onto it.
    rti.config = replace(rti.config, update_iterations=0)
    clock.advance(0.01)
    sup.on_estimate(_estimate(2, clock.now_ns, _seen_at(jumped, clock.now_ns - 10_000_000,
                                                        clock.now_ns), "ball"))
    out = sup.step()
    assert out.kind == "publish" and out.plan.mode == "update", out.message


def _first_plan_while_it_moved(planner, clock, noise):
    """A new ball's full solve, during which a newer estimate moves it by ``noise`` (m)."""
    sup = _supervisor(planner, clock, outlier_window_s=0.0)  # the ball's move, not a glitch
    sup.on_estimate(_estimate(0, T0, target_id="ball"))
    moved = _seen_at(PAPER, T0, T0 + 10_000_000, noise=noise)
    # It arrives while estimate 0 is solved (the clock reading after the solve).
    clock.hooks[clock.readings + 2] = lambda: sup.on_estimate(
        _estimate(1, T0 + 10_000_000, moved, "ball"))
    return sup, sup.step()


def test_a_new_balls_first_plan_is_sent_provisional_when_a_newer_estimate_moved(
        planner, clock):
    """Its re-plan would start a full solve's budget later; an update refines it at once."""
    sup, out = _first_plan_while_it_moved(planner, clock, (0.2, 0.0, 0.0))
    assert out.kind == "publish" and out.plan.mode == "full", out.message
    assert out.status == out.values["status"] == "provisional" and out.level == "WARN"
    assert "misses estimate 1's ball by" in out.message and out.values["newest_miss_m"] > 0.1
    assert sup.plan_in_force is out.plan and sup.has_work()
    update = sup.step()
    assert update.kind == "publish" and update.plan.mode == "update", update.message
    assert update.values["request_id"] == 1 and update.status in ("solved", "iterated")
    # Half a metre off is more than the updates are made to follow: re-planned, not sent.
    sup, out = _first_plan_while_it_moved(planner, FakeClock(), (0.0, 0.5, 0.0))
    assert out.kind == "replan" and "misses estimate 1" in out.message, out.message
    assert sup.plan_in_force is None


def test_fusing_uses_the_trackers_velocities_and_its_sigma_is_the_spread():
    """A ball's first 30 ms: positions alone leave its velocity 5-7 x less sure than its own."""
    from dcnlp_planner.supervisor.catch import fuse
    rng = np.random.default_rng(5)
    ball = TargetRelease((1.0, 0.5, 0.0), (0.3, -0.2, 1.0))
    errors = {"both": [], "positions": [], "raw": []}
    sigmas = []
    for _ in range(60):
        both, positions = [], []
        for k in range(4):
            seen = ball.advanced(k * 0.01)
            noisy = TargetRelease(tuple(np.add(seen.position_m, rng.normal(0, 0.002, 3))),
                                  tuple(np.add(seen.velocity_m_s, rng.normal(0, 0.02, 3))))
            stamp = T0 + k * 10_000_000
            both.append(BallEstimate(k, stamp, noisy, "b", 0.002, 0.02))
            positions.append(BallEstimate(k, stamp, noisy, "b", 0.002, None))
        truth = np.asarray(ball.advanced(0.03).velocity_m_s)
        fused = fuse(both, 0.5, 9.81)
        sigmas.append(fused.velocity_sigma_m_s)
        errors["both"].append(np.subtract(fused.release.velocity_m_s, truth))
        errors["positions"].append(np.subtract(
            fuse(positions, 0.5, 9.81).release.velocity_m_s, truth))
        errors["raw"].append(np.subtract(both[-1].release.velocity_m_s, truth))
    spread = {key: float(np.std(np.concatenate(e))) for key, e in errors.items()}
    assert spread["both"] < spread["positions"] / 4 and spread["both"] < spread["raw"]
    # The reported standard deviation is the one the errors show (150 samples: +-12 %).
    assert 0.75 < spread["both"] / sigmas[0] < 1.25 and np.allclose(sigmas, sigmas[0])


def test_the_feedback_hold_pulls_the_arm_back_and_lets_go_of_one_moved_away(planner, clock):
    """After the plan's last command: gravity compensation plus a PD around its posture.

    Before the plan ends there is no hold command (the stream's own are in force). An arm a
    little off the held posture is pulled back to it and damped; one more than
    HOLD_REACH_RAD away (a cell's homing, an operator) is held where it is, damped only.
    """
    from dcnlp_planner.supervisor.inforce import HOLD_REACH_RAD
    sup = _supervisor(planner, clock, hold_mode="feedback", latency_budget_s=0.05)
    sup.on_estimate(_estimate(0, clock.now_ns, _seen_at(PAPER, clock.now_ns, clock.now_ns)))
    out = sup.step()
    assert out.kind == "publish", out.message
    plan = out.plan
    end_ns = plan.start_ns + int(plan.schedule.hold_time_s * 1e9)
    end_q, hold = plan.schedule.end_q, plan.schedule.hold
    during = JointMeasurement(end_ns - 1_000_000, tuple(np.zeros(6)))
    assert sup.hold_torque(during) is None
    cfg = sup.settings
    off = np.array([0.02, -0.03, 0.01])
    rates = np.array([0.1, 0.0, -0.2])
    state = np.empty(6)
    state[0::2], state[1::2] = end_q + off, rates
    tau = sup.hold_torque(JointMeasurement(end_ns + 1_000_000, tuple(state)))
    assert np.allclose(tau, hold - cfg.hold_kp * off - cfg.hold_kd * rates, atol=1e-9)
    # Moved away: held where it is, by gravity compensation there and damping.
    moved = end_q + np.array([0.0, HOLD_REACH_RAD + 0.2, 0.0])
    state[0::2] = moved
    tau = sup.hold_torque(JointMeasurement(end_ns + 2_000_000, tuple(state)))
    gravity = planner.model.evaluate("gravity", moved, 9.81)[0][:, 0]
    assert np.allclose(tau, gravity - cfg.hold_kd * rates, atol=1e-9)
    # And it stays anchored there while the arm settles near it.
    state[0::2], state[1::2] = moved + 0.01, 0.0
    tau = sup.hold_torque(JointMeasurement(end_ns + 3_000_000, tuple(state)))
    assert np.allclose(tau, gravity - cfg.hold_kp * 0.01, atol=1e-9)
    # Other hold modes leave the last command as it is.
    plain = _supervisor(planner, clock, hold_mode="gravity")
    assert plain.hold_torque(JointMeasurement(end_ns + 1_000_000, tuple(state))) is None


def _sphere_near_tip(model, q, away_from, clearance_m, radius_m=0.1):
    """Return a sphere past ``q``'s end effector from ``away_from`` (m), ``clearance_m`` off."""
    from dcnlp_planner.core.problem import arm_clearances_along
    tip = model.end_effector(q)
    out = (tip - away_from) / np.linalg.norm(tip - away_from)
    centre = tip + out * (radius_m + 0.3)
    for _ in range(20):  # the closest point can move along the links: converge on it
        c = float(arm_clearances_along(model, [q], [Sphere(tuple(centre), radius_m)],
                                       "links").min())
        centre = centre - out * (c - clearance_m)
    return Sphere(tuple(float(v) for v in centre), radius_m)


def test_the_clearance_guard_abandons_a_plan_the_arm_has_left_and_brakes_it(planner, clock):
    """An arm off its plan near a sphere, or lost by it, brakes; on its plan it is left alone.

    The guard reads the spheres known now (here one that appears after the plan was made,
    away from it) and every measured joint state: the braking is computed torque that takes
    the rates down with time constant BRAKE_TIME_S, then the PD hold where the arm stopped.
    A later estimate of the abandoned ball is not planned, and nothing more is sent for it.
    """
    from dcnlp_planner.core.problem import arm_clearances_along
    from dcnlp_planner.supervisor.guard import BRAKE_TIME_S, GUARD_LOST_RAD
    sup = _supervisor(planner, clock, hold_mode="feedback", latency_budget_s=0.05)
    sup.on_estimate(_estimate(0, clock.now_ns, _seen_at(PAPER, clock.now_ns, clock.now_ns)))
    out = sup.step()
    assert out.kind == "publish", out.message
    plan, model = out.plan, planner.model
    t_ns = plan.start_ns + int(0.2 * 1e9)
    on_plan = state_at(plan.solution, 0.2, plan.braking)

    def measured(state, stamp_ns=t_ns):
        return JointMeasurement(stamp_ns, tuple(float(v) for v in state))

    # No sphere known: never trips, however far off the plan the arm is.
    far = on_plan.copy()
    far[0::2] += 1.0
    assert sup.on_joint_state(measured(far)) is None
    # A sphere 15 mm from an arm 0.3 rad off its plan (the margin is 20 mm).
    off = on_plan.copy()
    off[0] += 0.3
    sphere = _sphere_near_tip(model, off[0::2], model.end_effector(on_plan[0::2]), 0.015)
    assert abs(float(arm_clearances_along(model, [off[0::2]], [sphere], "links").min())
               - 0.015) < 1e-6
    planned_clear = float(arm_clearances_along(model, plan.solution.q, [sphere], "links").min())
    assert planned_clear > 0.02  # the plan itself stays clear of it
    sup.settings = replace(sup.settings, obstacles=(sphere,))
    assert sup.on_joint_state(measured(on_plan)) is None  # on its plan: trusted
    tripped = sup.on_joint_state(measured(off, t_ns + 1_000_000))
    assert tripped is not None and tripped.kind == "refuse" and tripped.status == "guarded"
    assert tripped.level == "ERROR" and "abandoned" in tripped.message
    assert tripped.values["min_clearance_m"] == pytest.approx(0.015, abs=1e-6)
    assert tripped.values["target"] == plan.target  # the ball whose plan it was
    assert sup.stats["guarded"] == 1
    # Once tripped it does not trip again, and it brakes: qdd = -qd / BRAKE_TIME_S.
    assert sup.on_joint_state(measured(off, t_ns + 2_000_000)) is None
    q, qd = off[0::2], off[1::2]
    expected = model.evaluate("inverse_dynamics", q, qd, -qd / BRAKE_TIME_S, 9.81)[0][:, 0]
    assert np.allclose(sup.hold_torque(measured(off, t_ns + 3_000_000)), expected, atol=1e-9)
    # At rest: held there by gravity compensation and the PD.
    rest = off.copy()
    rest[1::2] = 0.0
    gravity = model.evaluate("gravity", q, 9.81)[0][:, 0]
    assert np.allclose(sup.hold_torque(measured(rest, t_ns + 4_000_000)), gravity, atol=1e-9)
    # The ball's later estimates are not planned: nothing more goes out for it.
    clock.advance(0.01)
    seen = _seen_at(PAPER, T0, clock.now_ns)
    sup.on_estimate(_estimate(1, clock.now_ns, seen))
    assert sup.step() is None and not sup.has_work()

    # Lost: far off the plan while its commands are sent trips, sphere far away or not;
    # after its last command (a cell homing the arm) it does not.
    sup = _supervisor(planner, clock, hold_mode="feedback", latency_budget_s=0.05)
    sup.on_estimate(_estimate(0, clock.now_ns, _seen_at(PAPER, clock.now_ns, clock.now_ns)))
    plan = sup.step().plan
    remote = Sphere((-3.0, 0.0, 3.0), 0.2)
    sup.settings = replace(sup.settings, obstacles=(remote,))
    end_ns = plan.start_ns + int(plan.schedule.hold_time_s * 1e9)
    homed = np.zeros(6)
    homed[0::2] = plan.schedule.end_q + GUARD_LOST_RAD + 0.3
    assert sup.on_joint_state(measured(homed, end_ns + 1_000_000)) is None
    # Following the plan 80 ms late (a cell's transport and lag) is following it.
    late = state_at(plan.solution, 0.12, plan.braking)
    stamp = plan.start_ns + int(0.2 * 1e9)
    assert np.max(np.abs(late[0::2] - state_at(plan.solution, 0.2, plan.braking)[0::2])) > 0.05
    assert sup.on_joint_state(measured(late, stamp)) is None
    during = state_at(plan.solution, 0.1, plan.braking)
    during[0::2] += GUARD_LOST_RAD + 0.1
    lost = sup.on_joint_state(measured(during, plan.start_ns + int(0.1 * 1e9)))
    assert lost is not None and "(lost)" in lost.message


def test_a_plan_the_guard_could_not_brake_clear_of_a_sphere_is_unstoppable(planner):
    """Braking from any node of the approach must end clear: else the plan is not sent."""
    from types import SimpleNamespace

    from dcnlp_planner.core.problem import arm_clearances_along
    from dcnlp_planner.supervisor.guard import BRAKE_TIME_S, unstoppable
    model = planner.model
    q0 = np.array([0.0, 0.3, 0.5])
    rates = np.array([0.0, 0.0, 8.0])  # the elbow at 8 rad/s: 0.4 rad of braking
    braked = q0 + rates * BRAKE_TIME_S
    # A sphere 30 mm from where braking from q0 ends, 0.1 m beyond the tip's braked place.
    sphere = _sphere_near_tip(model, braked, model.end_effector(q0), 0.03)
    t = np.array([0.0, 0.1])
    slow = SimpleNamespace(t_s=t, q=np.stack([q0, q0]), qd=np.stack([rates, rates]) * 0.5)
    assert unstoppable(model, slow, (sphere,), "links") is None
    assert unstoppable(model, slow, (), "links") is None
    # Twice as fast: braking ends past the sphere's near side.
    fast = SimpleNamespace(t_s=t, q=np.stack([q0, q0]), qd=np.stack([rates, rates]) * 2.0)
    found = unstoppable(model, fast, (sphere,), "links")
    assert found is not None and found[0] == 0.0 and found[1] < 0.0 and found[2] == 0
    way = q0 + np.linspace(0.0, 1.0, 5)[:, None] * rates * 2.0 * BRAKE_TIME_S
    assert found[1] == pytest.approx(float(arm_clearances_along(
        model, way, (sphere,), "links").min()), abs=1e-12)
