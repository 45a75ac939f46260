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

"""Offline command line: ``python -m dcnlp_planner {solve,sweep,...}`` (no ROS needed).

Exit codes: 0 success, 1 the solver did not produce a usable plan, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import replace
from typing import Sequence

import numpy as np

from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.core.paper import (OBSTACLE_CENTER_M, PAPER_FORMULATION, PAPER_RELEASE_M,
                                      SWEEP_RADII_M, run_sweep)
from dcnlp_planner.core.problem import (CATCH_MODES, COLLISION_MODELS, DEFAULT_CLEARANCE_M,
                                        DERIVATIVE_MODES, InterceptRequest, NLP_SOLVERS,
                                        PlannerConfig, SCHEMES, Sphere, TargetRelease)

LOG = logging.getLogger("dcnlp_planner")
#: The NLP solver of ``dcnlp solve``'s global strategy with obstacles (and of
#: ``quality-bench``, which measures that default): see docs/solver.md, Obstacles.
GLOBAL_NLP_SOLVER = "sqp"


def finite_float(text: str) -> float:
    """Parse a finite float for argparse (NaN and infinities are refused)."""
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from err
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


def int_at_least(minimum: int, what: str):
    """Build an argparse type: an integer of at least ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from err
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} {what} is too few (need >= {minimum})")
        return value
    return parse


def probability(text: str) -> float:
    """Parse a probability in [0, 1] for argparse."""
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is not a probability (need 0-1)")
    return value


def _add_outliers_option(p: argparse.ArgumentParser) -> None:
    """``--outliers P`` of the commands that simulate a tracker (track, catch-bench)."""
    # 0.3 m is sim.cell.OUTLIER_M, written out: importing it would load MuJoCo for every
    # command line.
    p.add_argument("--outliers", type=probability, default=0.0, metavar="P",
                   help="each estimate is, with probability P, a tracker's glitch: moved "
                   "0.3 m in a random direction (seeded)")


positive_int = int_at_least(2, "segments")
positive_int_or_one = int_at_least(1, "")


def _add_formulation_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--accept-inaccurate", action="store_true",
                   help="exit 0 also for plans that converged but miss the ball when executed "
                        "(status inaccurate): for reproducing the paper's own formulation")
    p.add_argument("--scheme", choices=SCHEMES, default=None,
                   help="transcription (default hermite-simpson)")
    p.add_argument("--collision", choices=COLLISION_MODELS, default=None,
                   help="obstacle model: links (default) or points (the paper's eq. 8)")
    p.add_argument("--segments", type=positive_int, default=100, help="n (default 100)")
    p.add_argument("--clearance", type=finite_float, default=None,
                   help=f"margin kept from every sphere, m (default {DEFAULT_CLEARANCE_M:g}, "
                   "the node's; 0 with --paper and for sweep, the paper's)")
    p.add_argument("--paper", action="store_true",
                   help="the paper's own formulation: --scheme euler --collision points")
    p.add_argument("--tol", type=finite_float, default=1e-8, help="IPOPT tolerance")
    p.add_argument("--derivatives", choices=DERIVATIVE_MODES, default="compiled",
                   help="compiled C, cached on disk (default), or CasADi's SX virtual machine")
    p.add_argument("--torque-limit", type=finite_float, default=None, metavar="NM",
                   help="symmetric bound on every joint torque, N m (default none)")
    p.add_argument("--velocity-limit", type=finite_float, default=None, metavar="RAD_S",
                   help="symmetric bound on every joint rate, rad/s (default none)")
    p.add_argument("--nlp-solver", choices=NLP_SOLVERS, default=None,
                   help="ipopt, fatrop (stage-wise) or sqp (our compiled SQP); IPOPT is the "
                   "fallback of both. Default: sqp for 'solve' with obstacles under the "
                   "global strategy, ipopt otherwise")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _add_catch_options(p: argparse.ArgumentParser) -> None:
    """``--catch`` and its settings, of the commands that plan catches (solve, track, ...)."""
    p.add_argument("--catch", choices=CATCH_MODES, default=None, dest="catch_mode",
                   help="soft (default: the end effector moves with the ball at the catch, "
                   "then carries it to rest) or intercept (the paper's: position only)")
    p.add_argument("--catch-speed", type=finite_float, default=0.2, metavar="M_S",
                   help="a soft catch's largest relative speed of end effector and ball, m/s "
                   "(default 0.2; the plan matches them)")
    p.add_argument("--ball-mass", type=finite_float, default=0.057, metavar="KG",
                   help="the ball carried to rest after a soft catch, kg (default 0.057)")
    p.add_argument("--ball-radius", type=finite_float, default=0.0335, metavar="M",
                   help="the carried ball's radius, m (default 0.0335): the stop keeps it off "
                   "links 1 and 2")
    p.add_argument("--stop-time", type=finite_float, default=0.6, metavar="S",
                   help="the stop after a soft catch, s (default 0.6)")


def _catch_from(args: argparse.Namespace, paper: bool = False):
    """Return the catch settings of the options (``paper``: the paper's intercept by default)."""
    from dcnlp_planner.core.stop import CatchSettings
    mode = args.catch_mode or ("intercept" if paper else "soft")
    return CatchSettings(mode=mode, catch_speed_m_s=args.catch_speed,
                         ball_mass_kg=args.ball_mass, stop_time_s=args.stop_time,
                         ball_radius_m=args.ball_radius)


def _clearance(args: argparse.Namespace, paper: bool) -> float:
    """``--clearance``, by default the node's, or for the paper's reproduction the paper's 0."""
    return args.clearance if args.clearance is not None else (
        0.0 if paper else DEFAULT_CLEARANCE_M)


def _config_from(args: argparse.Namespace, max_obstacles: int,
                 paper: bool | None = None) -> PlannerConfig:
    scheme = args.scheme or (PAPER_FORMULATION["scheme"] if args.paper else "hermite-simpson")
    collision = args.collision or (PAPER_FORMULATION["collision"] if args.paper else "links")
    clearance = _clearance(args, args.paper if paper is None else paper)
    return PlannerConfig(segments=args.segments, scheme=scheme, collision=collision,
                         max_obstacles=max_obstacles, clearance_m=clearance, tol=args.tol,
                         derivatives=args.derivatives, nlp_solver=args.nlp_solver or "ipopt",
                         torque_limit_nm=args.torque_limit,
                         velocity_limit_rad_s=args.velocity_limit)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcnlp", description="Plan least-energy catches of a falling ball (DCNLP).")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True)

    solve = sub.add_parser("solve", help="plan one interception")
    solve.add_argument("--release", nargs=3, type=finite_float, metavar=("X", "Y", "Z"),
                       default=list(PAPER_RELEASE_M), help="release point, m (base frame)")
    solve.add_argument("--velocity", nargs=3, type=finite_float, metavar=("VX", "VY", "VZ"),
                       default=[0.0, 0.0, 0.0], help="release velocity, m/s")
    solve.add_argument("--obstacle", nargs=4, type=finite_float, action="append", default=[],
                       metavar=("X", "Y", "Z", "R"), help="sphere obstacle, m (repeatable)")
    solve.add_argument("--start", nargs=6, type=finite_float, default=[0.0] * 6,
                       metavar="S", help="start state th1 w1 th2 w2 th3 w3 (rad, rad/s)")
    _add_formulation_options(solve)
    _add_catch_options(solve)
    solve.add_argument("--starts", type=positive_int_or_one, default=1, metavar="K",
                       help="after the default strategy's candidates, solve from K "
                            "diverse initial guesses; keep the best (never dearer than the "
                            "plain call) and list the distinct local minima")
    solve.add_argument("--jobs", type=positive_int_or_one, default=1, metavar="J",
                       help="worker processes for --starts (results equal the serial run)")
    solve.add_argument("--seed", type=int, default=0, help="seed of the --starts guesses")
    solve.add_argument("--out", metavar="DIR", help="also write solution.json into DIR")
    solve.add_argument("--plot", metavar="DIR", help="write figures of the plan into DIR")
    solve.add_argument("--strategy", choices=("global", "single"), default="global",
                       help="global (default: each catch posture; with obstacles, its free "
                            "plan then the obstacles; keep the best) or single (one cold "
                            "solve). With --library and no obstacles: single, from the map")
    solve.add_argument("--budget", type=finite_float, default=None, metavar="S",
                       help="time budget of the global strategy's fallback, s (default: "
                            "none; a budget makes the answer depend on the machine's speed)")
    solve.add_argument("--library", metavar="FILE",
                       help="a map file ('dcnlp map'): start from its nearest solution when "
                            "one is near (the output's 'start' says: library, warm or cold)")

    sweep = sub.add_parser("sweep", help="reproduce Table 2 (Rs = 0 to 1.0 m)")
    sweep.add_argument("--center", nargs=3, type=finite_float, metavar=("X", "Y", "Z"),
                       default=list(OBSTACLE_CENTER_M), help="obstacle centre, m")
    _add_formulation_options(sweep)
    sweep.add_argument("--out", metavar="DIR", help="also write sweep.json into DIR")
    sweep.add_argument("--plot", metavar="DIR", help="write figures of the sweep into DIR")
    info = sub.add_parser("info", help="topics, types, counts and duration of a bag")
    info.add_argument("bag")
    info.add_argument("--json", action="store_true")
    replay = sub.add_parser("replay", help="replay a bag (see 'replay --help')",
                            add_help=False)
    replay.add_argument("rest", nargs=argparse.REMAINDER)

    stress = sub.add_parser("stress", help="burst and soak a planner_node process")
    stress.add_argument("--burst", type=positive_int_or_one, default=1000)
    stress.add_argument("--soak", type=finite_float, default=600.0, help="seconds")
    stress.add_argument("--json", action="store_true")

    track = sub.add_parser("track", help="catch tracked balls: a simulated tracker streams "
                           "estimates to a planner_node process")
    track.add_argument("--throws", type=positive_int_or_one, default=3)
    track.add_argument("--rate", type=finite_float, default=100.0, help="estimates per s")
    track.add_argument("--noise", type=finite_float, default=0.002,
                       help="position noise, m (standard deviation)")
    track.add_argument("--latency", type=finite_float, default=0.01,
                       help="tracker latency, s")
    track.add_argument("--seed", type=int, default=0)
    _add_outliers_option(track)
    track.add_argument("--library", metavar="FILE",
                       help="the node's solution_library (a head start for each new ball): a "
                       "map of 'dcnlp map --segments 30 --max-obstacles 4', or none; default: "
                       "the node's, the shipped map")
    track.add_argument("--planner-param", "-p", dest="param", metavar="NAME:=VALUE",
                       action="append", default=None,
                       help="a planner_node parameter for this run, as ros2 run's -p "
                       "(repeatable), e.g. solver.update_iterations:=2")
    track.add_argument("--json", action="store_true")

    catch = sub.add_parser(
        "catch-bench", help="score catches in the simulated MuJoCo cell over DDS")
    catch.add_argument("--throws", type=positive_int_or_one, default=None,
                       help="balls to throw (default 20; --quick: 5, at most 10)")
    catch.add_argument("--rate", type=finite_float, default=100.0, help="estimates per s")
    catch.add_argument("--noise", type=finite_float, default=0.002,
                       help="tracker position noise, m (standard deviation)")
    catch.add_argument("--latency", type=finite_float, default=0.01, help="tracker latency, s")
    catch.add_argument("--no-ids", action="store_true",
                       help="the tracker sends no ids (empty child_frame_id): the planner "
                       "tells balls apart by their tracks alone")
    _add_outliers_option(catch)
    catch.add_argument("--seed", type=int, default=0)
    catch.add_argument("--distribution", default="mixed",
                       help="throw distribution: mixed (default), lobs or paper")
    catch.add_argument("--catch-radius", type=finite_float, default=0.02,
                       help="the intercept score: met within this distance of the ball, m "
                       "(default 0.02)")
    _add_catch_options(catch)
    catch.add_argument("--obstacle", nargs=4, type=finite_float, action="append", default=[],
                       metavar=("X", "Y", "Z", "R"),
                       help="a sphere in the cell (a MuJoCo geom) and the planner's "
                       "static_obstacles, m (repeatable)")
    catch.add_argument("--planner-param", "-p", action="append", default=[],
                       metavar="NAME:=VALUE",
                       help="a planner_node parameter, as after -p (repeatable), e.g. "
                            "segments:=30")
    catch.add_argument("--quick", action="store_true", help="at most 10 throws (5 by default)")
    catch.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    catch.add_argument("--plot", metavar="DIR", default=None,
                       help="draw one throw: ball, end effector and each plan update")

    desc = sub.add_parser("urdf", help="write the arm's URDF (or MuJoCo MJCF) from its parameters")
    desc.add_argument("--out", default="-", help="file to write (default: stdout)")
    desc.add_argument("--mjcf", action="store_true", help="MuJoCo's MJCF instead of URDF")

    samples = sub.add_parser("record-samples", help="record the sample bags with the node")
    samples.add_argument("--out", default="bags", help="directory of the bags (default bags)")

    cmap = sub.add_parser("map", help="map where, when and at what cost the arm catches "
                                      "(on Dask; resumes an interrupted map)")
    cmap.add_argument("--out", required=True, metavar="FILE", help="the map file (.npz)")
    cmap.add_argument("--quick", action="store_true",
                      help="the small grid: 96 points, under a minute")
    cmap.add_argument("--workers", type=int_at_least(0, "workers"), default=None, metavar="N",
                      help="LocalCluster worker processes (default: one per core; 0 solves "
                           "serially in this process)")
    cmap.add_argument("--scheduler", metavar="ADDR",
                      help="an existing Dask scheduler, tcp://HOST:PORT (its workers need "
                           "dcnlp_planner installed)")
    cmap.add_argument("--plot", metavar="DIR", help="draw slices of the map into DIR")
    cmap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    cmap.add_argument("--segments", type=positive_int, default=None,
                      help="n of the NLP (default 100, as 'dcnlp solve'; the node's default "
                           "is 30, so map with --segments 30 for its solution_library)")
    cmap.add_argument("--max-obstacles", type=int_at_least(1, "obstacle slots"), default=None,
                      metavar="K", help="obstacle slots of the NLP (default: the obstacles "
                                        "given, at least 1; the node's default is 4)")
    cmap.add_argument("--obstacle", nargs=4, type=finite_float, action="append", default=[],
                      metavar=("X", "Y", "Z", "R"), help="sphere obstacle, m (repeatable)")
    cmap.add_argument("--clearance", type=finite_float, default=DEFAULT_CLEARANCE_M,
                      metavar="M", help=f"margin kept from every sphere, m (default "
                      f"{DEFAULT_CLEARANCE_M:g}, the node's and 'dcnlp solve''s)")
    _add_catch_options(cmap)
    cmap.add_argument("--start", nargs=6, type=finite_float, default=None, metavar="S",
                      help="the arm's start state th1 w1 th2 w2 th3 w3 (rad, rad/s)")
    cmap.add_argument("--velocity", nargs=3, type=finite_float, action="append", default=None,
                      metavar=("VX", "VY", "VZ"),
                      help="a release velocity, m/s (repeatable; replaces the grid's set)")
    for axis in ("x", "y", "z"):
        cmap.add_argument(f"--{axis}", nargs=3, type=finite_float, default=None,
                          metavar=("START", "STOP", "COUNT"),
                          help=f"release {axis} values, m: COUNT evenly from START to STOP")

    mcheck = sub.add_parser("map-check", help="probe a map off its grid: does it agree with "
                                              "direct solves, and how fast is its library")
    mcheck.add_argument("file", help="a map file")
    mcheck.add_argument("--probes", type=positive_int_or_one, default=100, help="default 100")
    mcheck.add_argument("--seed", type=int, default=0, help="seed of the probes")
    mcheck.add_argument("--json", action="store_true", help="print one JSON object")

    quality = sub.add_parser("quality-bench", help="generated obstacle scenarios: the default "
                                                   "solve against a brute-force reference")
    quality.add_argument("--scenarios", type=positive_int_or_one, default=20,
                         help="how many (default 20, alternating one and two spheres)")
    quality.add_argument("--seed", type=int, default=0, help="seed of the scenarios")
    quality.add_argument("--starts", type=int_at_least(1, "starts"), default=32,
                         help="multistart guesses of the reference (default 32)")
    quality.add_argument("--jobs", type=positive_int_or_one, default=2,
                         help="worker processes of the reference (default 2)")
    quality.add_argument("--segments", type=positive_int, default=100, help="n (default 100)")
    quality.add_argument("--clearance", type=finite_float, default=DEFAULT_CLEARANCE_M,
                         help=f"margin kept from every sphere, m (default "
                         f"{DEFAULT_CLEARANCE_M:g}, the node's)")
    quality.add_argument("--budget", type=finite_float, default=None, metavar="S",
                         help="time budget of the global strategy's fallback, s (default: "
                              "none; a budget makes the answer depend on the machine's speed)")
    quality.add_argument("--classes", default="one,two", metavar="LIST",
                         help="scenario classes, comma-separated, taken in turn: none (the "
                              "drop alone), one, two (spheres); default one,two")
    quality.add_argument("--json", action="store_true", help="print one JSON object")
    quality.add_argument("--out", metavar="DIR", help="also write quality.json into DIR")

    bench = sub.add_parser("bench", help="benchmark against a textbook baseline")
    bench.add_argument("--quick", action="store_true", help="a reduced run (< 1 min)")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--out", metavar="DIR", help="also write bench.json into DIR, and "
                       "append the run's row to DIR/history.jsonl")
    bench.add_argument("--markdown", metavar="JSON", help="measure nothing: print the "
                       "benchmark page (docs/benchmarks.md) of a bench JSON")
    return parser


def _write_json(directory: str, name: str, doc: dict) -> None:
    from pathlib import Path
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    (out / name).write_text(json.dumps(doc, indent=1))


def _summary(sol, plan, model) -> str:
    lines = [f"status: {plan.status} ({plan.message})",
             f"catch: {plan.mode}; scheme: {sol.scheme}, n = {sol.segments}, collision: "
             f"{sol.collision}"]
    if sol.succeeded:
        qf = np.degrees(sol.q[-1])
        lines += [
            f"t_f = {sol.tf_s:.4f} s, J = {plan.cost:.4f}" + (
                f" (approach {sol.cost:.4f} + stop {plan.stop.cost:.4f})" if plan.stop
                else ""),
            f"final angles: ({qf[0]:.2f}, {qf[1]:.2f}, {qf[2]:.2f}) deg",
            f"intercept point: {np.round(sol.intercept_point_m, 4).tolist()} m",
            f"open-loop intercept error: {sol.intercept_error_m * 1e3:.4f} mm",
            f"solve time: {sol.solve_time_s * 1e3:.1f} ms, {sol.iterations} iterations",
        ]
        if plan.stop is not None:
            lines += [
                f"relative speed at the catch: {sol.executed_relative_speed_m_s:.4f} m/s "
                f"(executed open loop; planned {sol.catch_relative_speed_m_s:.2g})",
                f"stop: {plan.stop.status}, to rest at t_f + {plan.stop.tf_s:.3f} s carrying "
                f"the ball, end rate {plan.stop.intercept_error_m:.2g} rad/s, solved in "
                f"{plan.stop.solve_time_s * 1e3:.1f} ms"]
        elif math.isfinite(sol.executed_relative_speed_m_s):
            lines.append(f"relative speed at the catch: {sol.executed_relative_speed_m_s:.4f} "
                         "m/s (executed open loop: an intercept goes through the ball)")
        least, phase = plan.clearance(model)
        if phase is not None:
            lines.append(f"min clearance: {least:.4f} m ({phase})")
    return "\n".join(lines)


def cmd_solve(args: argparse.Namespace) -> int:
    from dcnlp_planner.core.solver import InterceptPlanner

    obstacles = tuple(Sphere(tuple(o[:3]), o[3]) for o in args.obstacle)
    request = InterceptRequest(TargetRelease(tuple(args.release), tuple(args.velocity)),
                               obstacles, tuple(args.start))
    catch = _catch_from(args, paper=args.paper)
    config = catch.approach_config(_config_from(args, max_obstacles=max(1, len(obstacles))))
    if args.nlp_solver is None and obstacles and args.strategy == "global":
        # The strategy's candidates by our SQP (IPOPT where it gives up) reached the
        # best-known J on 25 of 30 generated scenarios, by IPOPT on 22, in the same time.
        config = replace(config, nlp_solver=GLOBAL_NLP_SOLVER)
    library = data = None
    if args.library:
        from dcnlp_planner.core.library import check_fits, read_map, SolutionLibrary
        from dcnlp_planner.share import resolve
        data = read_map(resolve(args.library))
        # The map fixes the obstacle slots of its NLP: adopt them when they hold this
        # request's obstacles, so that the library fits.
        slots = data.description.get("planner", {}).get("max_obstacles")
        if isinstance(slots, int) and slots >= len(obstacles):
            config = replace(config, max_obstacles=slots)
    # Refused before the NLP is built: a request no plan can serve (unreachable, walled
    # off by its spheres) gets its one-line error in milliseconds, not after a compile.
    from dcnlp_planner.core.model import ArmModel
    from dcnlp_planner.core.problem import validate_request
    validate_request(ArmModel(), config, request)
    planner = InterceptPlanner(config)
    if args.library:
        check_fits(data, planner.nlp)
        library = SolutionLibrary(data)
        why = library.applies_to(request)
        if why:
            LOG.warning("the library %s does not apply (%s): solving without it",
                        args.library, why)
        problem = library.clearance_problem(config.clearance_m)
        if problem:
            LOG.warning("the library %s: %s", args.library, problem)
        planner.library = library
    from dcnlp_planner.core import strategy
    minima, result = None, None
    if args.budget is not None and args.budget < 0:
        print("dcnlp solve: error: --budget must not be negative", file=sys.stderr)
        return 2
    if args.strategy == "global" and (obstacles or not args.library):
        # The coarse twin only serves a request without obstacles.
        screen = None if obstacles else strategy.screening_planner(planner)
        result = strategy.solve_global(planner, request, strategy.DEFAULT_BUDGET_S
                                       if args.budget is None else args.budget, screen)
        sol, minima = result.best, list(result.minima)
    else:
        sol = planner.solve(request)
    others = list(result.plans) if result is not None else []
    # Where each local minimum was first found: the default strategy's candidates, then
    # the multistart's guesses.
    sources = ([f"strategy: {c.name}" for c in result.candidates] if result is not None
               else ["single solve"])
    best = None
    if args.starts > 1:
        # More effort never gives a worse plan: the default's candidates run first, then K
        # diverse guesses, and the best plan that passes the open-loop check is kept (32
        # starts alone were dearer than the plain call on 6 of 10 scenarios, by 8-95 %).
        from dcnlp_planner.core.solver import rank
        from dcnlp_planner.tools.multistart import multistart
        best, _, rows = multistart(planner, request, args.starts, args.seed, args.jobs)
        plans = others if result is not None else [sol]
        rows = [(p.status, p.cost, p.tf_s, tuple(p.q[-1])) for p in plans] + [
            r[:4] for r in rows]
        if len(sources) != len(plans):
            sources = [f"strategy: candidate {k}" for k in range(len(plans))]
        sources += [f"start {k}" for k in range(args.starts)]
        minima = strategy.distinct_minima(rows)
        others.append(best)
        if (rank(best), best.cost) < (rank(sol), sol.cost):
            sol = best
    from dcnlp_planner.core.stop import plan_catch, StopPlanner
    stops = StopPlanner(config, planner.model, catch) if catch.mode == "soft" else None
    plan = plan_catch(planner, sol, catch, stops, others)
    sol = plan.approach
    doc = plan.to_dict(planner.model)
    doc["strategy"] = result.to_dict() if result is not None else {"name": "single"}
    if args.starts > 1:
        # What was kept, once the whole catch is chosen (a soft one ranks them with stops).
        doc["strategy"] = {"name": "default then multistart", "default": doc["strategy"],
                           "starts": args.starts,
                           "kept": "multistart" if plan.approach is best else "default"}
    if minima is not None:
        doc["local_minima"] = [dict(m.to_dict(), first_from=sources[m.first_start])
                               if m.first_start < len(sources) else m.to_dict()
                               for m in minima]
        doc["local_minima_tolerance"] = {"cost_rtol": strategy.COST_RTOL,
                                         "tf_s": strategy.TF_TOL_S,
                                         "final_q_rad": strategy.Q_TOL_RAD}
    if args.json:
        print(json.dumps(doc))
    else:
        print(_summary(sol, plan, planner.model))
        if result is not None:
            print(f"global strategy: {len(result.candidates)} candidates in "
                  f"{result.seconds:.2f} s" + (f" (budget {result.budget_s:g} s)"
                                               if math.isfinite(result.budget_s) else ""))
        if minima is not None:
            where = (f"{len(sources)} candidates and starts" if args.starts > 1
                     else f"{len(result.candidates)} candidates")
            print(f"{len(minima)} distinct local minima from {where}:")
            for m in minima:
                qf = np.degrees(m.final_q)
                print(f"  J = {m.cost:10.4f}  t_f = {m.tf_s:.4f} s  final angles "
                      f"({qf[0]:.2f}, {qf[1]:.2f}, {qf[2]:.2f}) deg  found {m.found}x")
    if args.out:
        _write_json(args.out, "solution.json", doc)
    if args.plot and sol.succeeded:
        from dcnlp_planner.tools import plots
        for path in plots.plot_solution(sol, planner.model, args.plot, plan.stop):
            LOG.info("wrote %s", path)
    if plan.stop_needs_s is not None:
        # The request asked for too short a stop: bad input, with what would do.
        print(f"dcnlp solve: error: --stop-time {catch.stop_time_s:g} s is too short to bring "
              f"the arm and the ball to rest within the limits; {plan.stop_needs_s:.2f} s "
              "does", file=sys.stderr)
        return 2
    return 0 if plan.succeeded or (args.accept_inaccurate and plan.converged) else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    # Table 2 is the paper's problem: its intercept, and its margin (none) unless given.
    config = _config_from(args, max_obstacles=1, paper=True)
    started = time.perf_counter()

    def progress(done: int, total: int, case) -> None:
        s = case.solution
        print(f"[{done}/{total}] Rs = {case.radius_m:.1f} m: {s.status}, J = {s.cost:.4f}, "
              f"t_f = {s.tf_s:.4f} s ({s.solve_time_s * 1e3:.0f} ms)", file=sys.stderr)
    cases = run_sweep(config, SWEEP_RADII_M, tuple(args.center), progress=progress)
    elapsed = time.perf_counter() - started
    doc = {"obstacle_center": list(args.center), "scheme": config.scheme,
           "collision": config.collision, "segments": config.segments,
           "elapsed_s": elapsed, "cases": [c.to_dict() for c in cases]}
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"Table 2 ({config.scheme}, {config.collision}, n = {config.segments}); "
              f"obstacle centre {list(args.center)} m")
        print(f"{'case':>4} {'Rs (m)':>7} {'J':>10} {'t_f (s)':>8} {'paper J':>10} "
              f"{'paper t_f':>9}  status")
        for c in cases:
            s = c.solution
            print(f"{c.case:>4} {c.radius_m:>7.1f} {s.cost:>10.4f} {s.tf_s:>8.4f} "
                  f"{c.paper_cost:>10.4f} {c.paper_tf_s:>9.4f}  {s.status}")
    if args.out:
        _write_json(args.out, "sweep.json", doc)
    if args.plot:
        from dcnlp_planner.tools import plots
        for path in plots.plot_sweep(cases, args.plot, config):
            LOG.info("wrote %s", path)
    inaccurate = [c for c in cases if c.solution.status == "inaccurate"]
    if inaccurate:
        worst = max(c.solution.intercept_error_m for c in inaccurate)
        print(f"dcnlp sweep: {len(inaccurate)} of {len(cases)} plans converged but would miss "
              f"the ball when executed (up to {worst:.3g} m in the open-loop check): status "
              "inaccurate", file=sys.stderr)
    if all(c.solution.succeeded for c in cases):
        return 0
    return 0 if args.accept_inaccurate and all(c.solution.converged for c in cases) else 1


def cmd_bench(args: argparse.Namespace) -> int:
    from dcnlp_planner.tools import bench
    return bench.main(args)


def cmd_map(args: argparse.Namespace) -> int:
    import os
    from dcnlp_planner.tools import mapping
    obstacles = tuple(Sphere(tuple(o[:3]), o[3]) for o in args.obstacle)
    if not 0.0 <= args.clearance <= 1.0:
        print(f"dcnlp map: error: --clearance must be in [0, 1] m, got {args.clearance:g}",
              file=sys.stderr)
        return 2
    axes = {}
    for axis in ("x", "y", "z"):
        values = getattr(args, axis)
        if values is not None:
            count = values[2]
            if count != int(count) or not 1 <= count <= 1000:
                print(f"dcnlp map: error: --{axis} COUNT must be an integer in [1, 1000], got "
                      f"{count:g}", file=sys.stderr)
                return 2
            axes[axis] = (values[0], values[1], int(count))
    spec = mapping.spec_from(args.quick, args.segments, obstacles, args.start,
                             args.max_obstacles, velocities=args.velocity, axes=axes,
                             clearance_m=args.clearance, terminal=_catch_from(args).terminal)
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    if not args.verbose:
        # Dask logs every worker's start and stop at INFO, and sets its level on import.
        import distributed  # noqa: F401
        logging.getLogger("distributed").setLevel(logging.ERROR)
    print(f"dcnlp map: {spec.grid.size} grid points ({'quick' if args.quick else 'default'} "
          f"grid) on " + (args.scheduler or (f"{workers} local workers" if workers
                                             else "this process")), file=sys.stderr)
    progress = mapping.Progress(spec.grid.size)
    try:
        run = mapping.compute_map(spec, args.out, workers=workers, scheduler=args.scheduler,
                                  progress=progress.advance)
    except KeyboardInterrupt:
        print(f"dcnlp map: interrupted; the finished batches are kept in {args.out}.partial: "
              "run the same command again to resume", file=sys.stderr)
        return 130
    doc = run.to_dict()
    if args.plot:
        from dcnlp_planner.core.library import read_map
        from dcnlp_planner.tools import plots
        paths = plots.plot_map(read_map(args.out), args.plot)
        doc["plots"] = [str(p) for p in paths]
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{run.points} points, {run.catchable} catchable "
              + ", ".join(f"{k} {v}" for k, v in run.statuses.items() if k != "catchable" and v)
              + f"; {run.seconds:.1f} s ({run.points_per_s:.2f} points/s on {run.engine}"
              + (f", {run.resumed} resumed" if run.resumed else "") + f") -> {run.file}")
    return 0


def cmd_map_check(args: argparse.Namespace) -> int:
    from dcnlp_planner.tools.map_check import check_map

    def progress(done: int, total: int) -> None:
        if done % 10 == 0 or done == total:
            print(f"[{done}/{total}] probes", file=sys.stderr)
    doc = check_map(args.file, args.probes, args.seed, progress)
    if args.json:
        print(json.dumps(doc))
        return 0
    a, lib = doc["agreement"], doc["library"]
    print(f"agreement with direct solves: {a['decided'] - a['disagreements']} of "
          f"{a['decided']} decided probes ({a['rate']:.1%}); {a['boundary']} in boundary cells")
    for c in a["cases"]:
        print(f"  disagrees at {np.round(c['position_m'], 3).tolist()} m, v = "
              f"{c['velocity_m_s']} m/s: map {c['map']}, direct {c['direct']} "
              f"({c.get('direct_status')})")

    def med(d):
        return f"{d['median'] * 1e3:.0f} ms" if d.get("count") else "n/a"
    print(f"library on {lib['catchable_probes']} catchable probes "
          f"({lib['started_from_library']} started from it, {lib['fallbacks']} fell back cold): "
          f"J no worse on {lib['j_no_worse_rate']:.1%} ({lib['j_better']} better, "
          f"{lib['j_worse']} worse)")
    print(f"median solve: library {med(lib['library_s'])}, cold {med(lib['cold_s'])}, warm "
          f"re-plan {med(lib['warm_replan_s'])}; library / re-plan = "
          f"{lib['library_over_replan']:.2f}")
    return 0


def cmd_quality_bench(args: argparse.Namespace) -> int:
    from dcnlp_planner.core import strategy
    from dcnlp_planner.core.solver import InterceptPlanner
    from dcnlp_planner.tools.scenarios import ALL_CLASSES, run_bench
    if args.seed < 0 or not 0 <= args.clearance <= 1:
        print("dcnlp quality-bench: error: --seed must not be negative and --clearance must be "
              "in [0, 1] m", file=sys.stderr)
        return 2
    kinds = tuple(k.strip() for k in args.classes.split(",") if k.strip())
    if not kinds or any(k not in ALL_CLASSES for k in kinds):
        print(f"dcnlp quality-bench: error: --classes must list some of {', '.join(ALL_CLASSES)}"
              f", comma-separated; got {args.classes!r}", file=sys.stderr)
        return 2
    config = PlannerConfig(segments=args.segments, max_obstacles=2, clearance_m=args.clearance)
    planner = InterceptPlanner(config)
    # The default column is dcnlp solve's: with spheres, the global strategy by the SQP.
    strategist = (InterceptPlanner(replace(config, nlp_solver=GLOBAL_NLP_SOLVER))
                  if any(k != "none" for k in kinds) else None)
    budget = strategy.DEFAULT_BUDGET_S if args.budget is None else args.budget

    def progress(done: int, total: int, row: dict) -> None:
        d, r = row["default"], row["reference"]
        print(f"[{done}/{total}] {row['name']}: default {d['status']} J = {d['cost']:.2f} in "
              f"{d['seconds']:.2f} s; reference J = {r['cost']:.2f} ({r['seconds']:.0f} s); "
              f"single J = {row['single']['cost']:.4g}", file=sys.stderr)
    doc = run_bench(planner, args.scenarios, args.seed, args.starts, args.jobs, budget,
                    progress, kinds, strategist)
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{'class':>5} {'n':>3} {'default within 5 %':>19} {'J / ref p50':>11} "
              f"{'p90':>7} {'time p50':>9} {'p90':>6}   single within 5 %")
        for kind, e in doc["table"].items():
            d, sg = e["default"], e["single"]
            print(f"{kind:>5} {e['scenarios']:>3} {d['reached']:>10} ({d['rate']:>5.0%}) "
                  f"{d['ratio'].get('median', math.inf):>11.3f} "
                  f"{d['ratio'].get('p90', math.inf):>7.3f} "
                  f"{d['seconds'].get('median', math.nan):>8.2f}s "
                  f"{d['seconds'].get('p90', math.nan):>5.2f}s   {sg['reached']} "
                  f"({sg['rate']:.0%})")
        print(f"obstacle-free cold solve: median {doc['free_cold_median_s'] * 1e3:.0f} ms; "
              f"default / that = {doc['default_over_free']:.1f}")
    if args.out:
        _write_json(args.out, "quality.json", doc)
    return 0


def cmd_record_samples(args: argparse.Namespace) -> int:
    from dcnlp_planner.tools.samples import record_samples
    for path in record_samples(args.out, progress=lambda m: print(m, file=sys.stderr)):
        print(path)
    return 0


def cmd_stress(args: argparse.Namespace) -> int:
    from dcnlp_planner.tools import stress
    return stress.main(args)


def planner_params_problem(items) -> str | None:
    """Return what is wrong with ``--planner-param`` values (NAME:=VALUE), or None.

    The planner_node would ignore an unknown name silently, as ROS 2 does an undeclared
    parameter, and an empty value ends it with rcl's error: both are refused here.
    """
    known = None
    for item in items:
        name, sep, value = item.partition(":=")
        if not (sep and name.strip() and value.strip()):
            return (f"--planner-param {item!r} is not NAME:=VALUE (e.g. "
                    "solver.update_iterations:=2)")
        if known is None:
            from dcnlp_planner.ros.parameters import declarations
            known = {declared for declared, _, _ in declarations()}
        if name not in known and not name.startswith("qos_overrides."):
            return (f"--planner-param {name!r} is not a planner_node parameter (see "
                    "config/planner.yaml)")
    return None


def cmd_track(args: argparse.Namespace) -> int:
    if not (0 < args.rate <= 2000):
        print("dcnlp track: error: --rate must be in (0, 2000] estimates per second",
              file=sys.stderr)
        return 2
    if args.noise < 0 or args.latency < 0:
        print("dcnlp track: error: --noise and --latency must not be negative", file=sys.stderr)
        return 2
    if args.library not in (None, "none"):
        from dcnlp_planner.core.library import read_map
        from dcnlp_planner.errors import DcnlpError
        from dcnlp_planner.share import resolve
        try:
            read_map(resolve(args.library))
        except DcnlpError as err:
            print(f"dcnlp track: error: --library: {err} (make one with 'dcnlp map "
                  "--segments 30 --max-obstacles 4 --out FILE', or say none)", file=sys.stderr)
            return 2
    problem = planner_params_problem(args.param or ())
    if problem:
        print(f"dcnlp track: error: {problem}", file=sys.stderr)
        return 2
    from dcnlp_planner.tools import track
    return track.main(args)


def cmd_catch_bench(args: argparse.Namespace) -> int:
    from dcnlp_planner.sim.cell import CellSettings
    from dcnlp_planner.sim.throws import DISTRIBUTIONS
    if args.distribution not in DISTRIBUTIONS:
        print(f"dcnlp catch-bench: error: unknown throw distribution {args.distribution!r}; "
              f"use one of {', '.join(DISTRIBUTIONS)}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print("dcnlp catch-bench: error: --seed must not be negative", file=sys.stderr)
        return 2
    problem = planner_params_problem(args.planner_param)
    if problem:
        print(f"dcnlp catch-bench: error: {problem}", file=sys.stderr)
        return 2
    # The cell's own checks, before a planner process is started for nothing.
    from dcnlp_planner.core.problem import Sphere
    spheres = tuple(Sphere(tuple(o[:3]), o[3]) for o in args.obstacle)
    CellSettings(tracker_rate_hz=args.rate, noise_m=args.noise, latency_s=args.latency,
                 catch_radius_m=args.catch_radius, outlier_rate=args.outliers,
                 obstacles=spheres)
    _catch_from(args)
    from dcnlp_planner.tools import catch_bench
    return catch_bench.main(args)


def cmd_urdf(args: argparse.Namespace) -> int:
    from dcnlp_planner.sim.descriptions import mjcf, urdf
    text = mjcf() if args.mjcf else urdf()
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    try:
        with open(args.out, "w") as f:
            f.write(text)
    except OSError as err:
        print(f"dcnlp urdf: error: cannot write {args.out}: {err.strerror}", file=sys.stderr)
        return 2
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from dcnlp_planner.bag.replay import main as replay_main
    return replay_main(["info", args.bag] + (["--json"] if args.json else []))


def cmd_replay(args: argparse.Namespace) -> int:
    from dcnlp_planner.bag.replay import main as replay_main
    return replay_main(args.rest)


COMMANDS = {"solve": cmd_solve, "sweep": cmd_sweep, "bench": cmd_bench,
            "record-samples": cmd_record_samples, "stress": cmd_stress, "track": cmd_track,
            "catch-bench": cmd_catch_bench, "urdf": cmd_urdf, "info": cmd_info,
            "map": cmd_map, "map-check": cmd_map_check, "quality-bench": cmd_quality_bench,
            "replay": cmd_replay}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(name)s: %(message)s", stream=sys.stderr)
    try:
        return COMMANDS[args.command](args)
    except DcnlpError as err:
        print(f"dcnlp {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dcnlp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
