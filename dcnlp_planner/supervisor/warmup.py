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

"""The warm-up: the solves that prime a supervisor's budgets before the first ball."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from dcnlp_planner.core.execution import state_at, TorqueStream
from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.problem import validate_request
from dcnlp_planner.errors import DcnlpError

if TYPE_CHECKING:
    from dcnlp_planner.supervisor.catch import CatchSupervisor


def warm_up(sup: CatchSupervisor) -> str:
    """Solve the paper's case cold, a ball seen 0.1 s later, and one spliced update.

    This primes the warm start and the latency estimates (full solves and updates) with
    representative times; without it the first budget is the 0.5 s bound. Returns a
    line saying what each took.
    """
    from dcnlp_planner.core.paper import paper_request
    planner = sup.planner
    # With the settings' spheres (static obstacles): a new ball's plan keeps clear of
    # them, which took a cold solve 110-190 ms at n = 30 against 30-50 ms for the
    # obstacle-free twin whose times had set the budget, so every first plan was late
    # (re-planned after a missed start, its first command 0.3-0.5 s after the release).
    case = replace(paper_request(0.0), obstacles=sup.settings.obstacles)
    blocked = ""
    try:
        validate_request(planner.model, planner.config, case)
    except DcnlpError as err:
        # The warm-up's own ball and start (home) are not the cell's: a sphere that
        # blocks them says nothing about the balls to come, and must not stop the node.
        blocked = (f" (the static spheres block the warm-up's own catch, so it ran "
                   f"without them: {err})")
        case = paper_request(0.0)
    # The first solve of a process pays one-time costs (memory, the solver's set-up):
    # it is not a sample of what the next one takes.
    # Cold is cold: not from the solution library, whose plan of the paper's drop took
    # 6 ms where an unmapped ball's solve took 155 ms (in-process, a lob of `dcnlp
    # track`). That sample had put a full plan's budget at 87 ms, so an unmapped ball's
    # first plan was late, and its re-plan started 0.37 s into a 0.44 s window.
    # As a new ball's full solve is (decisions.py): around spheres, from the clearest
    # catch posture (the default guess's cold solve around the sphere hit the CPU
    # limit, 320 ms, and its sample held every later ball's budget at the 0.5 s bound).
    planner.solve(case, warm=False, library=False, clear_guess=True)
    cold = planner.solve(case, warm=False, library=False, clear_guess=True)
    later = replace(case, release=case.release.advanced(0.1))
    again = planner.solve(later, clear_guess=True)
    samples = (cold.solve_time_s, again.solve_time_s)
    if sup.free_planner is not None:
        # Full solves run on the twin while no sphere is known: its times are the
        # budget's samples then (its first solve is not one either).
        free = sup.free_planner
        # The twin has no slots: the same balls without the spheres.
        bare = replace(case, obstacles=())
        free.solve(bare, warm=False, library=False)
        twin = [free.solve(bare, warm=False, library=False),
                free.solve(replace(later, obstacles=()))]
        if sup.decisions.planner_now() is free:
            samples = tuple(t.solve_time_s for t in twin)
        free.reset()
    for seconds in samples:
        sup.budget.record("full", seconds)
    note, stop_failed = "", False
    if again.succeeded:
        dt = 0.05
        spliced = replace(later, release=later.release.advanced(dt),
                          start_state=tuple(state_at(again, dt)))
        guess = shifted_guess(planner.nlp, again, dt)
        # The first update loads (or compiles) the update solver: not a sample either.
        # Counted, it put the update budget at its 0.5 s bound, so no update could
        # splice in before the catch and a ball was caught, or missed, by one plan.
        planner.solve_from_start(spliced, guess, warm=True, update=True)
        began = sup.timer()
        update = planner.solve_from_start(spliced, guess, warm=True, update=True)
        sup.budget.record("update", sup.timer() - began)
        note = f", update {update.status} in {update.solve_time_s * 1e3:.0f} ms"
        if sup.free_planner is not None:
            # The twin's update solver too, from the main NLP's plan (as a ball's
            # first update is): loaded now, not on a ball's time.
            free = sup.free_planner
            guess = shifted_guess(free.nlp, again, dt)
            bare = replace(spliced, obstacles=())
            free.solve_from_start(bare, guess, warm=True, update=True)
            began = sup.timer()
            update = free.solve_from_start(bare, guess, warm=True, update=True)
            if sup.decisions.planner_now() is free:  # its times are the budget's then
                sup.budget.record("update", sup.timer() - began)
            note += (f", obstacle-free update {update.status} in "
                     f"{update.solve_time_s * 1e3:.0f} ms")
            free.reset()
    # Every plan's schedule (braking, the hold torque) evaluates the arm's inverse
    # dynamics and gravity, compiled on first use: on an empty cache that took the first
    # ball's 0.3 s, and its head start, when it came after the warm-up.
    if cold.usable:
        brake, schedule, why = sup.in_force.schedule(cold)
        if schedule is not None:
            TorqueStream.of(schedule, 0)
        stop = brake.solution if brake is not None else None
        if stop is not None:
            # Its update too (the next estimate's stop, warm from this one's): built now.
            again_stop = sup.in_force.stops.plan(cold, planner.config, stop,
                                                 stop.tf_s)
            note += (f", stop {stop.status} in {stop.solve_time_s * 1e3:.0f} ms (updated "
                     f"{again_stop.status} in {again_stop.solve_time_s * 1e3:.0f} ms)")
        elif why:
            note += f", {why}"
            stop_failed = True
    if planner.library is not None and sup.settings.head_start:
        # A head start's first run pays one-time costs too (26 ms against 7-8 ms after,
        # measured): more than its 10 ms latency, so the first ball after start-up
        # got a head start that began late.
        # The paper's drop, or the ball 0.1 s later: whichever a map has a row near,
        # around the static spheres as a cell's balls are (a map made around them
        # has no row for the bare drop), else without them.
        drop = next((r for r in (case, later, paper_request(0.0))
                     if planner.library_plan(r) is not None), None)
        if drop is not None:
            # The first run above paid the one-time costs; this one is a sample of
            # what a head start takes here (the head start's latency tracks them).
            began = sup.timer()
            head = planner.library_plan(drop)
            schedule = sup.in_force.schedule(head)[1]
            if schedule is not None:
                TorqueStream.of(schedule, 0)
            took_s = sup.timer() - began
            sup.budget.record("head_start", took_s)
            note += f", head start {took_s * 1e3:.0f} ms"
    planner.reset()
    spheres = (f" around {len(case.obstacles)} static sphere(s)" if case.obstacles
               else "")
    problems = [f"its {name} ended {sol.status}" for name, sol in
                (("cold solve", cold), ("new ball's solve", again)) if not sol.succeeded]
    if stop_failed:
        problems.append("the stop after its catch failed")
    sup.warm_up_warning = None if not problems else (
        f"warm-up{spheres}: {', '.join(problems)}. The first balls' budgets start from "
        f"these times ({max(samples) * 1e3:.0f} ms the slowest), and balls whose plans "
        "fail the same way are refused with the reason; a solution_library mapped around "
        "the cell's spheres ('dcnlp map --obstacle ...') gives their plans a start")
    return (f"cold solve{spheres} {cold.status} from a {cold.start} start in "
            f"{cold.solve_time_s * 1e3:.0f} ms (J = {cold.cost:.2f}), new ball "
            f"{again.status} in {again.solve_time_s * 1e3:.0f} ms{note}{blocked}")
