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

"""Benchmark: ``dcnlp bench [--quick] [--json]``. Figures, never pass/fail.

Everything is measured in one run on this machine: a textbook baseline (CasADi Opti, IPOPT
defaults, explicit forward dynamics of eq. 5 from the Lagrange-Euler route, compressed
Hermite-Simpson, same n, cold) and our planner cold, warm, over the Table 2 sweep, inside the
node (release in to JointTrajectory out, over DDS) and at start-up. Each solver figure comes
with the cost and open-loop intercept error it reached, so speed is never bought with a worse
answer.
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import casadi as ca
import numpy as np

from dcnlp_planner.core.execution import state_at
from dcnlp_planner.core.guess import shifted_guess
from dcnlp_planner.core.model import ArmModel
from dcnlp_planner.core.paper import paper_request, run_sweep
from dcnlp_planner.core.problem import (InterceptRequest, PlannerConfig, TargetRelease,
                                        validate_request)
from dcnlp_planner.core.rti import END_PENALTY
from dcnlp_planner.core.solver import InterceptPlanner, Solution
from dcnlp_planner.core.verification import OpenLoopSimulator
from dcnlp_planner.tools import peer_rows

LOG = logging.getLogger(__name__)


def cpu_name() -> str:
    """Return the CPU model as /proc/cpuinfo names it, and the core count."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} ({os.cpu_count()} cores)"


def _median_p99(values):
    values = sorted(values)
    return statistics.median(values), float(np.percentile(values, 99)), max(values)


def baseline_solve(request: InterceptRequest, segments: int, model: ArmModel,
                   guess) -> dict:
    """Solve as a user would first write it: Opti, MX, explicit D^-1, IPOPT defaults."""
    n = segments
    opti = ca.Opti()
    x = opti.variable(6, n + 1)
    u = opti.variable(3, n)
    tf = opti.variable()
    g = request.gravity_m_s2
    h = tf / n

    def f(xx, uu):
        return model.le_forward_dynamics(xx, uu, g)
    for k in range(n):
        fk, fn = f(x[:, k], u[:, k]), f(x[:, k + 1], u[:, k])
        xm = 0.5 * (x[:, k] + x[:, k + 1]) + h / 8 * (fk - fn)
        opti.subject_to(x[:, k + 1] == x[:, k] + h / 6 * (fk + 4 * f(xm, u[:, k]) + fn))
    opti.subject_to(x[:, 0] == np.asarray(request.start_state))
    p0, v0 = np.asarray(request.release.position_m), np.asarray(request.release.velocity_m_s)
    ball = p0 + v0 * tf + 0.5 * ca.vertcat(0, 0, -g) * tf ** 2
    opti.subject_to(model.fk(x[0::2, n])[2] == ball)
    lo, hi = guess["tf_bounds"]
    opti.subject_to(opti.bounded(lo, tf, hi))
    opti.minimize(0.5 * h * ca.sumsqr(u))
    opti.set_initial(x, guess["states"].T)
    opti.set_initial(u, guess["torques"].T)
    opti.set_initial(tf, guess["tf"])
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
    began = time.perf_counter()
    try:
        sol = opti.solve()
        status = "solved"
    except RuntimeError:
        sol, status = opti.debug, "failed"
    elapsed = time.perf_counter() - began
    tau = np.asarray(sol.value(u)).T
    tf_val = float(sol.value(tf))
    sim = OpenLoopSimulator(model, n).simulate(request.start_state, tau, tf_val, g)
    err = float(np.linalg.norm(model.end_effector(sim.final_state[0::2])
                               - request.release.position_at(tf_val, g)))
    return {"time_s": elapsed, "cost": float(sol.value(opti.f)), "intercept_error_m": err,
            "status": status, "iterations": int(opti.stats()["iter_count"])}


def _guess_for_baseline(planner: InterceptPlanner, request: InterceptRequest) -> dict:
    bounds = validate_request(planner.model, planner.config, request)
    w = planner.cold_guess(request, bounds).w
    states, torques, tf = planner.nlp.unpack(w)
    return {"states": states, "torques": torques, "tf": tf, "tf_bounds": bounds}


def node_latency(requests: int, segments: int) -> dict:
    """Release in to JointTrajectory out through a ``planner_node`` process, and its RSS.

    Releases are sent one at a time (the next after the previous one's diagnostic), 6 m
    above the paper's point with the y coordinate varied by up to 5 cm, stamped "now".
    """
    from dcnlp_planner.tools.harness import NodeProcess

    rng = np.random.default_rng(3)
    latencies, answered = [], 0
    with NodeProcess(["-p", f"segments:={segments}"]) as node:
        for i in range(requests):
            count = len(node.trajectories)
            sent = node.release((1.0, 0.5 + rng.uniform(-0.05, 0.05), 6.0))
            if node.wait(lambda: i in node.final_statuses(), 10.0):
                answered += 1
            if len(node.trajectories) > count:
                latencies.append(node.trajectories[count][0] - sent)
        rss = node.rss_mb()
    if not latencies:
        raise RuntimeError("no trajectory came back")
    p50, p99, worst = _median_p99(latencies)
    return {"node_p50_s": p50, "node_p99_s": p99, "node_max_s": worst, "node_rss_mb": rss,
            "node_requests": requests, "node_planned": len(latencies),
            "node_answered": answered}


_BUILD_SCRIPT = """
import json, time
from dcnlp_planner.core.problem import PlannerConfig
from dcnlp_planner.core.solver import InterceptPlanner
t = time.perf_counter()
planner = InterceptPlanner(PlannerConfig(max_obstacles=1))
print(json.dumps([time.perf_counter() - t, planner.derivatives_cached]))
"""


def _build_in_new_process() -> tuple[float, bool]:
    """Build time (s) of the planner in a fresh interpreter, and whether the cache served."""
    proc = subprocess.run([sys.executable, "-c", _BUILD_SCRIPT], capture_output=True,
                          text=True, timeout=600, check=True)
    seconds, cached = json.loads(proc.stdout.strip().splitlines()[-1])
    return float(seconds), bool(cached)


def _splice(planner: InterceptPlanner, sol: Solution, true: TargetRelease, now_s: float,
            splice_s: float, rng, noise_m: float, noise_m_s: float):
    """Return the request and start of a plan spliced into ``sol`` at ``splice_s`` (s).

    The ball is the estimate at ``now_s`` of the ``true`` ball, with Gaussian noise; the
    spheres are ``sol``'s.
    """
    ball = true.advanced(now_s)
    ball = TargetRelease(tuple(np.add(ball.position_m, rng.normal(0, noise_m, 3))),
                         tuple(np.add(ball.velocity_m_s, rng.normal(0, noise_m_s, 3))))
    return (InterceptRequest(ball, sol.request.obstacles, tuple(state_at(sol, splice_s))),
            shifted_guess(planner.nlp, sol, splice_s))


def update_stream(planner: InterceptPlanner, count: int, seed: int = 3,
                  sphere_m: float = 0.0) -> dict:
    """Splice ``count`` updates into a plan of Case 0, one per 10 ms of a tracked fall.

    Each update plans from the state the plan in force commands at the splice, for the ball
    estimate then (2 mm and 1 cm/s noise, seeded), from the shifted plan, as the catch
    supervisor does. Returns the update times (s) with the open-loop check included, the
    solver each came from, and the largest relative J gap to IPOPT converged from the same
    start. ``sphere_m`` > 0: Table 2's sphere of that radius (m) is there, and the plan
    presses on it (the continuation's minimum from the obstacle-free plan, J = 34.3 at
    0.5 m), so every update starts with it active.
    """
    rng = np.random.default_rng(seed)
    true = TargetRelease((1.0, 0.5, 0.0))
    sol = planner.solve(InterceptRequest(true), warm=False)
    if sphere_m > 0.0:
        sol = planner.solve_from_start(InterceptRequest(true, paper_request(sphere_m).obstacles),
                                       sol.warm_start, warm=True)
    planner.update_solver  # built on first use: as in the node's warm-up, not timed here
    planned_at, times, solvers, gaps = 0.0, [], [], []
    for i in range(1, count + 1):
        now = 0.01 * i
        splice = now - planned_at
        if splice >= sol.tf_s - 0.05:
            break
        req, guess = _splice(planner, sol, true, now, splice, rng, 0.002, 0.01)
        t = time.perf_counter()
        new = planner.solve_from_start(req, guess, warm=True, update=True)
        times.append(time.perf_counter() - t)
        solvers.append(new.nlp_solver)
        ref = planner.solve_from_start(req, guess, warm=True)
        # A checked real-time iterate is sent as a converged plan is (the node's 3 steps).
        if new.usable and ref.succeeded:
            gaps.append(abs(new.cost - ref.cost) / ref.cost)
            sol, planned_at = new, now
    p50, p99, _ = _median_p99(times)
    return {"s": p50, "s_p99": p99, "count": len(times),
            "share": {name: solvers.count(name) / len(solvers) for name in set(solvers)},
            "cost_gap_max": max(gaps, default=None)}


def peer_figures(planner: InterceptPlanner, request: InterceptRequest, ours: Solution,
                 quick: bool, progress) -> dict:
    """Drake's and Crocoddyl's rows on ``request``, each scored by our rule (peer_rows).

    Drake solves the free-time problem cold from our cold guess, and again from our plan
    (so that its time in our plan's basin is known even when its cold solve ends in
    another minimum). Crocoddyl solves with the final time fixed at our optimum's. Our
    own solve of the same problem (cold, or with ``t_f`` fixed) is timed right before and
    right after each peer, and the median of those is the ratio's denominator
    (``<peer>_ours_s``): this machine's speed drifts by 2x within minutes. A peer that is
    not installed leaves ``<peer>_error`` saying how to install it.
    """
    out: dict = {}
    repeats = 1 if quick else 3

    def ours_cold() -> float:
        planner.reset()
        return planner.solve(request, warm=False).solve_time_s

    def ours_fixed() -> float:
        return planner.solve_fixed_time(request, ours.tf_s).solve_time_s
    jobs = {"drake": (peer_rows.problem_for(planner, request, repeats=repeats), ours_cold),
            "drake_from_ours": (peer_rows.problem_for(planner, request, repeats=repeats,
                                                      start=ours), ours_cold),
            "crocoddyl": (peer_rows.problem_for(planner, request, repeats=repeats,
                                                tf_s=ours.tf_s), ours_fixed)}
    for key, (problem, mine) in jobs.items():
        peer = key.split("_")[0]
        progress(f"peer: {key.replace('_', ' ')} ...")
        before = [mine() for _ in range(repeats)]
        try:
            answer = peer_rows.run_peer(peer, problem)
        except (LookupError, RuntimeError, subprocess.TimeoutExpired) as err:
            LOG.warning("no %s row: %s", key, err)
            out[f"{key}_error"] = str(err)
            continue
        after = [mine() for _ in range(repeats)]
        out[f"{key}_ours_s"] = statistics.median(before + after)
        for name, value in peer_rows.score(planner, request, answer).items():
            out[f"{key}_{name}" if name != "s" else f"{key}_s"] = value
    for key, ratio in (("drake", "speedup_vs_drake"),
                       ("drake_from_ours", "speedup_vs_drake_same_minimum"),
                       ("crocoddyl", "speedup_vs_crocoddyl")):
        if f"{key}_s" in out:
            out[ratio] = out[f"{key}_s"] / out[f"{key}_ours_s"]
    return out


def sqp_lobs(sqp: InterceptPlanner, ipopt: InterceptPlanner, count: int, progress) -> dict:
    """Cold solves of seeded lobs by the SQP and by IPOPT: who solved, the J, the time.

    Both are local solvers from the same cold guess, so they can end in different minima;
    the figures say how often the SQP solved a lob itself, and whose J was lower.
    """
    from dcnlp_planner.sim.throws import throws
    progress(f"ours, cold on {count} seeded lobs: the SQP and IPOPT ...")
    rows = []
    for throw in throws(count, "lobs", seed=3):
        if not throw.catchable:
            continue
        req = InterceptRequest(throw.release)
        sqp.reset()
        ipopt.reset()
        a, b = sqp.solve(req, warm=False), ipopt.solve(req, warm=False)
        rows.append((a, b))
    both = [(a, b) for a, b in rows if a.succeeded and b.succeeded]
    return {
        "lobs_sqp_count": len(rows),
        "lobs_sqp_by_sqp": sum(a.nlp_solver == "sqp" for a, _ in rows),
        "lobs_sqp_solved": sum(a.succeeded for a, _ in rows),
        "lobs_ipopt_solved": sum(b.succeeded for _, b in rows),
        "lobs_sqp_lower": sum(a.cost < b.cost * (1 - 1e-6) for a, b in both),
        "lobs_sqp_higher": sum(a.cost > b.cost * (1 + 1e-6) for a, b in both),
        "lobs_sqp_s": statistics.median(a.solve_time_s for a, _ in rows) if rows else None,
        "lobs_ipopt_s": statistics.median(b.solve_time_s for _, b in rows) if rows else None,
    }


def _warm_replans(planner: InterceptPlanner, case0: InterceptRequest,
                  count: int) -> list[Solution]:
    """Solve Case 0 cold, then warm for its release moved 1-5 cm in y, ``count`` times.

    Seeded, so that two calls re-plan the same requests (compared one by one).
    """
    rng = np.random.default_rng(7)
    warms = []
    for _ in range(count):
        planner.solve(case0, warm=False)
        step = rng.uniform(0.01, 0.05) * rng.choice([-1, 1])
        warms.append(planner.solve(InterceptRequest(TargetRelease((1.0, 0.5 + step, 0.0)))))
    return warms


def _newton_step_time(planner: InterceptPlanner, repeats: int = 200) -> float:
    """Median time (s) of the compiled Newton step alone, at Case 0's optimum."""
    sol = planner.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0))), warm=False)
    planner.update_solver  # builds it
    kernels, gap = planner.solvers.newton, planner.solvers.gap
    p = planner.parameter_vector(sol.request)
    x = sol.warm_start.w[gap.to_gap]
    (lam,) = kernels.to_gap(x, p, sol.warm_start.lam_g, 0.0)
    no_barrier = np.zeros(kernels.obstacle_rows.size)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        kernels.step(x, p, lam, 0.0, 0.0, 0.0, END_PENALTY, no_barrier, no_barrier)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def rti_stream(planner: InterceptPlanner, count: int, noise_m: float = 0.002,
               offset_m: float = 0.0, seed: int = 3) -> dict:
    """Real-time iterations along a tracked fall of Case 0, one per 10 ms estimate.

    Each is one iteration of the planner's update solver (one Newton step, or one fatrop
    iteration; :meth:`InterceptPlanner.real_time_iteration`) from the previous one's plan
    shifted to the splice, as an RTI scheme chains them; each is
    compared with an update converged from the same start. ``offset_m``: the first plan is
    for a ball that much off in y (the convergence figure: after how many iterations J is
    within 0.1 % of the converged update's). Returns times (s), J gaps, violations, misses.
    """
    rng = np.random.default_rng(seed)
    true = TargetRelease((1.0, 0.5, 0.0))
    sol = planner.solve(InterceptRequest(TargetRelease((1.0, 0.5 + offset_m, 0.0))),
                        warm=False)
    planner.real_time_iteration(InterceptRequest(true), sol.warm_start)  # build: not timed
    planned_at, times, gaps, violations, misses = 0.0, [], [], [], []
    for i in range(1, count + 1):
        now = 0.01 * i
        splice = now - planned_at
        if splice >= sol.tf_s - 0.05:
            break
        req, guess = _splice(planner, sol, true, now, splice, rng, noise_m, 5 * noise_m)
        t = time.perf_counter()
        new = planner.real_time_iteration(req, guess)
        times.append(time.perf_counter() - t)
        ref = planner.solve_from_start(req, guess, warm=True, update=True)
        gaps.append(abs(new.cost - ref.cost) / ref.cost if ref.succeeded else math.inf)
        violations.append(new.max_constraint_violation)
        misses.append(new.intercept_error_m)
        sol, planned_at = new, now
    p50, p99, _ = _median_p99(times)
    within = [k for k, gap in enumerate(gaps, 1) if gap <= 1e-3]
    return {"s": p50, "s_p99": p99, "count": len(times), "cost_gap_max": max(gaps),
            "cost_gap_median": statistics.median(gaps), "violation_max": max(violations),
            "intercept_error_m_max": max(misses),
            "updates_to_0p1pct": within[0] if within else None}


def run(quick: bool = False, progress=print) -> dict:
    out: dict = {"cpu": cpu_name(), "date": time.strftime("%Y-%m-%d"),
                 "python": platform.python_version(), "casadi": ca.__version__,
                 "quick": quick, "segments": 100, "scheme": "hermite-simpson"}
    model = ArmModel()
    case0 = paper_request(0.0)

    progress("start-up: building the NLP (empty derivative cache, then cached) ...")
    saved = os.environ.get("DCNLP_CACHE_DIR")
    with tempfile.TemporaryDirectory() as fresh:
        os.environ["DCNLP_CACHE_DIR"] = fresh
        try:
            t = time.perf_counter()
            planner = InterceptPlanner(PlannerConfig(max_obstacles=1), model)
            out["startup_s"] = time.perf_counter() - t
            # In a new process, as a restarted node would: only the disk cache is shared.
            out["startup_cached_s"], out["startup_cached_hit"] = _build_in_new_process()
        finally:
            if saved is None:
                os.environ.pop("DCNLP_CACHE_DIR", None)
            else:
                os.environ["DCNLP_CACHE_DIR"] = saved
    out["derivatives"] = planner.derivatives
    t = time.perf_counter()
    planner_sx = InterceptPlanner(PlannerConfig(max_obstacles=1, derivatives="sx"), model)
    out["startup_sx_s"] = time.perf_counter() - t

    progress("baseline: Opti + IPOPT defaults, explicit dynamics, cold ...")
    base_runs = [baseline_solve(case0, 100, model, _guess_for_baseline(planner, case0))
                 for _ in range(1 if quick else 3)]
    out["baseline_cold_s"] = statistics.median(r["time_s"] for r in base_runs)
    out["baseline_cost"] = base_runs[0]["cost"]
    out["baseline_intercept_error_m"] = base_runs[0]["intercept_error_m"]
    out["baseline_iterations"] = base_runs[0]["iterations"]

    progress("ours, cold, and with IPOPT's MUMPS scaling (the lever, interleaved) ...")
    scaled = InterceptPlanner(replace(planner.config, ipopt_options=(
        ("mumps_permuting_scaling", 7), ("mumps_scaling", 77))), model)
    colds, scaled_colds = [], []
    for _ in range(3 if quick else 10):
        planner.reset()
        colds.append(planner.solve(case0, warm=False))
        scaled_colds.append(scaled.solve(case0, warm=False))
    out["cold_mumps_scaling_s"] = statistics.median(s.solve_time_s for s in scaled_colds)
    out["cold_mumps_scaling_cost"] = scaled_colds[0].cost
    out["cold_mumps_scaling_iterations"] = scaled_colds[0].iterations
    del scaled
    out["cold_s"], out["cold_s_p99"], out["cold_s_max"] = _median_p99(
        [s.solve_time_s for s in colds])
    out["cold_cost"] = colds[0].cost
    out["cold_intercept_error_m"] = colds[0].intercept_error_m
    out["cold_iterations"] = colds[0].iterations
    # The lever: the same NLP with derivatives from CasADi's virtual machine.
    sx_colds = [planner_sx.solve(case0, warm=False) for _ in range(3 if quick else 10)]
    out["cold_sx_s"] = statistics.median(s.solve_time_s for s in sx_colds)
    out["cold_sx_cost"] = sx_colds[0].cost
    out["cold_sx_iterations"] = sx_colds[0].iterations
    out["cold_sx_intercept_error_m"] = sx_colds[0].intercept_error_m
    del planner_sx
    progress("ours, cold with the final time fixed at the optimum (Crocoddyl's problem) ...")
    fixed = [planner.solve_fixed_time(case0, colds[0].tf_s) for _ in range(3 if quick else 10)]
    out["fixed_tf_s"] = statistics.median(s.solve_time_s for s in fixed)
    out["fixed_tf_cost"] = fixed[0].cost
    out["fixed_tf_intercept_error_m"] = fixed[0].intercept_error_m
    out["fixed_tf_iterations"] = fixed[0].iterations
    progress("ours, cold by our SQP (nlp_solver: sqp), interleaved with IPOPT ...")
    sqp = InterceptPlanner(replace(planner.config, nlp_solver="sqp"), model)
    sqp_colds, ipopt_colds = [], []
    for _ in range(3 if quick else 10):
        sqp.reset()
        planner.reset()
        sqp_colds.append(sqp.solve(case0, warm=False))
        ipopt_colds.append(planner.solve(case0, warm=False))
    out["cold_sqp_s"], out["cold_sqp_s_p99"], _ = _median_p99(
        [s.solve_time_s for s in sqp_colds])
    out["cold_sqp_ipopt_s"] = statistics.median(s.solve_time_s for s in ipopt_colds)
    out["cold_sqp_cost"] = sqp_colds[0].cost
    out["cold_sqp_tf_s"] = sqp_colds[0].tf_s
    out["cold_sqp_intercept_error_m"] = sqp_colds[0].intercept_error_m
    out["cold_sqp_iterations"] = sqp_colds[0].iterations
    out["cold_sqp_solver"] = sqp_colds[0].nlp_solver
    fixed_sqp = [sqp.solve_fixed_time(case0, colds[0].tf_s) for _ in range(3 if quick else 10)]
    out["fixed_tf_sqp_s"] = statistics.median(s.solve_time_s for s in fixed_sqp)
    out["fixed_tf_sqp_cost"] = fixed_sqp[0].cost
    out["fixed_tf_sqp_iterations"] = fixed_sqp[0].iterations
    out.update(sqp_lobs(sqp, planner, 4 if quick else 16, progress))
    # The peers race our fastest cold path, the SQP (the node's default).
    out.update(peer_figures(sqp, case0, sqp_colds[0], quick, progress))
    active = planner.solve(paper_request(0.5), warm=False)
    out["cold_active_obstacle_s"] = active.solve_time_s
    out["cold_active_obstacle_cost"] = active.cost
    out["cold_active_obstacle_intercept_error_m"] = active.intercept_error_m
    # The same by the SQP, whose barrier keeps the sphere (IPOPT where it gives up).
    active_sqp = sqp.solve(paper_request(0.5), warm=False)
    out["cold_active_obstacle_sqp_s"] = active_sqp.solve_time_s
    out["cold_active_obstacle_sqp_cost"] = active_sqp.cost
    out["cold_active_obstacle_sqp_solver"] = active_sqp.nlp_solver

    progress("ours, warm re-plans (release moved 1-5 cm) ...")
    warms = _warm_replans(planner, case0, 5 if quick else 40)
    out["warm_s"], out["warm_s_p99"], out["warm_s_max"] = _median_p99(
        [s.solve_time_s for s in warms])
    out["warm_cost"] = warms[-1].cost
    out["warm_intercept_error_m"] = warms[-1].intercept_error_m
    out["warm_iterations_median"] = statistics.median(s.iterations for s in warms)
    # The same re-plans once the planner has its update solvers, as the node's has: Newton
    # steps to convergence, IPOPT where they do not apply.
    progress("ours, the same warm re-plans by Newton steps ...")
    planner.update_solver  # builds them (compiled once, then cached): not timed
    newton_warms = _warm_replans(planner, case0, 5 if quick else 40)
    out["warm_newton_s"], out["warm_newton_s_p99"], _ = _median_p99(
        [s.solve_time_s for s in newton_warms])
    out["warm_newton_share"] = statistics.mean(s.nlp_solver == "newton" for s in newton_warms)
    out["warm_newton_cost_gap_max"] = max(abs(a.cost - b.cost) / b.cost
                                          for a, b in zip(newton_warms, warms))

    progress("lever: fatrop on the gap-closing form ...")
    fat = InterceptPlanner(PlannerConfig(max_obstacles=1, nlp_solver="fatrop"), model)
    out["fatrop_used"] = fat.nlp_solver == "fatrop"
    fat_colds = [fat.solve(case0, warm=False) for _ in range(3 if quick else 10)]
    out["fatrop_cold_s"] = statistics.median(s.solve_time_s for s in fat_colds)
    out["fatrop_cold_cost"] = fat_colds[0].cost
    out["fatrop_cold_iterations"] = fat_colds[0].iterations
    out["fatrop_cold_intercept_error_m"] = fat_colds[0].intercept_error_m
    fat_active = fat.solve(paper_request(0.5), warm=False)
    out["fatrop_cold_active_obstacle_s"] = fat_active.solve_time_s
    out["fatrop_cold_active_obstacle_cost"] = fat_active.cost
    out["fatrop_cold_active_obstacle_intercept_error_m"] = fat_active.intercept_error_m
    fat_warms = []
    rng = np.random.default_rng(7)
    for _ in range(5 if quick else 20):
        fat.solve(case0, warm=False)
        step = rng.uniform(0.01, 0.05) * rng.choice([-1, 1])
        fat_warms.append(fat.solve(InterceptRequest(TargetRelease((1.0, 0.5 + step, 0.0)))))
    out["fatrop_warm_s"] = statistics.median(s.solve_time_s for s in fat_warms)
    out["fatrop_warm_all_fatrop"] = all(s.nlp_solver == "fatrop" for s in fat_warms)
    out["fatrop_warm_cost"] = fat_warms[-1].cost
    out["fatrop_warm_intercept_error_m"] = fat_warms[-1].intercept_error_m
    del fat

    progress("updates spliced into a plan, n = 50: our Newton steps (the default), fatrop, "
             "IPOPT; then beside an active sphere, n = 30, three Newton steps (the node's) ...")
    count = 10 if quick else 40
    for key, cfg, sphere_m in (
            ("update", PlannerConfig(segments=50, max_obstacles=1), 0.0),
            ("update_fatrop", PlannerConfig(segments=50, max_obstacles=1,
                                            update_solver="fatrop"), 0.0),
            ("update_ipopt", PlannerConfig(segments=50, max_obstacles=1,
                                           update_solver="ipopt"), 0.0),
            ("update_sphere", PlannerConfig(segments=30, max_obstacles=1, clearance_m=0.02,
                                            update_iterations=3), 0.5)):
        stream = update_stream(InterceptPlanner(cfg, model), count, sphere_m=sphere_m)
        out[f"{key}_s"], out[f"{key}_s_p99"] = stream["s"], stream["s_p99"]
        out[f"{key}_share"], out[f"{key}_cost_gap_max"] = stream["share"], stream["cost_gap_max"]
    progress("real-time iterations (one Newton step per estimate; one fatrop iteration), "
             "n = 50 ...")
    for prefix, solver in (("rti", "newton"), ("rti_fatrop", "fatrop")):
        rti_planner = InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1,
                                                     update_solver=solver), model)
        rti = rti_stream(rti_planner, count)
        out.update({f"{prefix}_{k}" if k != "s" else f"{prefix}_s": v for k, v in rti.items()})
        jump = rti_stream(rti_planner, count, noise_m=0.0, offset_m=0.03)
        out[f"{prefix}_updates_to_0p1pct_after_3cm"] = jump["updates_to_0p1pct"]
        out[f"{prefix}_cost_gap_first_after_3cm"] = jump["cost_gap_max"]
        if solver == "newton":
            out["rti_step_s"] = _newton_step_time(rti_planner)
        del rti_planner
    checks = {}
    sol = colds[0]
    for method in ("cvodes", "rk4"):
        sim = OpenLoopSimulator(model, sol.segments, method=method)
        t = time.perf_counter()
        for _ in range(10):
            sim.simulate(sol.request.start_state, sol.tau, sol.tf_s, 9.81)
        checks[method] = (time.perf_counter() - t) / 10
    out["check_cvodes_s"], out["check_rk4_s"] = checks["cvodes"], checks["rk4"]

    progress("ours, Table 2 sweep end to end ...")
    t = time.perf_counter()
    cases = run_sweep(planner.config, planner=planner)
    out["sweep_s"] = time.perf_counter() - t
    out["sweep_cost_case10"] = cases[-1].solution.cost
    out["sweep_intercept_error_m_max"] = max(c.solution.intercept_error_m for c in cases)
    out["sweep_all_solved"] = all(c.solution.succeeded for c in cases)
    steps = [c.solution.solve_time_s for c in cases[1:]]
    out["warm_next_rs_s"] = statistics.median(steps)
    progress("ours, Table 2 sweep end to end by the SQP (the node's solver) ...")
    t = time.perf_counter()
    cases_sqp = run_sweep(sqp.config, planner=sqp)
    out["sweep_sqp_s"] = time.perf_counter() - t
    out["sweep_sqp_all_solved"] = all(c.solution.succeeded for c in cases_sqp)
    out["sweep_sqp_by_sqp"] = sum(c.solution.nlp_solver == "sqp" for c in cases_sqp)
    out["sweep_sqp_cost_gap_max"] = max(abs(a.solution.cost - b.solution.cost)
                                        for a, b in zip(cases, cases_sqp))

    progress("node: release -> JointTrajectory through planner_node ...")
    try:
        out.update(node_latency(20 if quick else 200, 100))
    except Exception as err:  # noqa: BLE001  (report what failed, keep the other figures)
        LOG.error("node benchmark failed: %s", err)
        out.update({"node_p50_s": None, "node_p99_s": None, "node_rss_mb": None,
                    "node_error": str(err)})
    progress("node: a tracked stream at 100 Hz, 2 mm noise (as dcnlp track) ...")
    try:
        out.update(node_update_figures(1 if quick else 3))
    except Exception as err:  # noqa: BLE001  (report what failed, keep the other figures)
        LOG.error("tracked-stream benchmark failed: %s", err)
        out.update({"node_update_hz": None, "node_update_p50_s": None,
                    "node_update_p99_s": None, "node_update_error": str(err)})
    out["speedup_cold"] = out["baseline_cold_s"] / out["cold_s"]
    out["speedup_warm"] = out["baseline_cold_s"] / out["warm_s"]
    return out


def node_update_figures(throws: int) -> dict:
    """Measure the node's updates along tracked throws over DDS (``dcnlp track``'s stream).

    Issue 11's and 12's node targets are of updates, not of a release's first plan: how
    many a second, and the latency from an estimate's publication to its plan.
    """
    from dcnlp_planner.tools.track import run as track_run
    res = track_run(throws, 100.0, 0.002, 0.01, 0, progress=lambda _: None)
    return {"node_update_hz": res["update_hz"],
            "node_update_p50_s": res["update_latency_p50_s"],
            "node_update_p99_s": res["update_latency_p99_s"],
            "node_update_within_1cm": res["within_1cm"], "node_update_throws": res["throws"]}


TARGETS = (("cold_sqp_s", 0.030), ("warm_s", 0.003), ("rti_s", 0.001), ("rti_s_p99", 0.002),
           ("sweep_sqp_s", 0.3), ("node_p99_s", 0.020), ("node_update_p99_s", 0.010),
           ("node_rss_mb", 300.0), ("startup_s", 10.0), ("startup_cached_s", 2.0))
#: Figures to reach at least: against the peers (issue 12), and updates a second (issue 11).
MIN_TARGETS = (("speedup_vs_drake", 50.0), ("speedup_vs_crocoddyl", 1.0),
               ("node_update_hz", 100.0))


def _gap(res: dict, key: str) -> str:
    gap, share = res.get(f"{key}_cost_gap_max"), res.get(f"{key}_share") or {}
    used = ", ".join(f"{name} {frac:.0%}" for name, frac in sorted(share.items()))
    return f"J within {gap:.3%} of IPOPT's; {used}" if gap is not None else used


def _answer(res: dict, key: str) -> str:
    text = (f"J = {res[f'{key}_cost']:.4f}, t_f = {res[f'{key}_tf_s']:.4f} s, "
            f"miss {res[f'{key}_intercept_error_m'] * 1e3:.4f} mm")
    if res.get(f"{key}_iterations") is not None:
        text += f", {res[f'{key}_iterations']} iterations"
    return text if res.get(f"{key}_success") else text + f" ({res[f'{key}_status']})"


def _peer_rows(res: dict, fmt) -> list[tuple[str, str, str, str]]:
    """Return the peers' rows, each against our time on the same problem, timed around it."""
    rows = []
    for key, what in (
            ("drake", "peer: Drake DirectCollocation + IPOPT, cold from our guess"),
            ("drake_from_ours", "peer: Drake, started from our optimum"),
            ("crocoddyl", "peer: Crocoddyl FDDP, t_f fixed at our optimum")):
        if f"{key}_s" in res:
            ratio = res[f"{key}_s"] / res[f"{key}_ours_s"]
            mine = f" ({res[f'{key}_ours_s'] * 1e3:.0f} ms)"
            rows.append((what, fmt(f"{key}_s"), _answer(res, key),
                         (f"ours {ratio:.1f}x faster" if ratio >= 1
                          else f"ours {1 / ratio:.1f}x slower") + mine))
        else:
            rows.append((what, "n/a", res.get(f"{key}_error", ""), ""))
    return rows


def table(res: dict) -> str:
    """Format the benchmark table of docs/benchmarks.md."""
    def fmt(key, unit="ms"):
        v = res.get(key)
        if v is None:
            return "n/a"
        return f"{v * 1e3:.1f} ms" if unit == "ms" else f"{v:.2f} {unit}"
    rows = [
        ("baseline cold (Opti, defaults, explicit D^-1)", fmt("baseline_cold_s"),
         f"J = {res['baseline_cost']:.4f}, miss {res['baseline_intercept_error_m'] * 1e3:.4f} mm",
         "1.0x"),
        ("ours cold, Case 0", fmt("cold_s"),
         f"J = {res['cold_cost']:.4f}, miss {res['cold_intercept_error_m'] * 1e3:.4f} mm, "
         f"{res['cold_iterations']} iterations",
         f"{res['speedup_cold']:.1f}x"),
        ("lever: ours cold with IPOPT's MUMPS scaling (its default; ours is off)",
         fmt("cold_mumps_scaling_s"), f"J = {res['cold_mumps_scaling_cost']:.4f}, "
         f"{res['cold_mumps_scaling_iterations']} iterations", ""),
        ("ours cold, t_f fixed at the optimum (for Crocoddyl's row)", fmt("fixed_tf_s"),
         f"J = {res['fixed_tf_cost']:.4f}, miss {res['fixed_tf_intercept_error_m'] * 1e3:.4f} "
         f"mm, {res['fixed_tf_iterations']} iterations", ""),
        ("ours cold, derivatives in CasADi's SX VM (the previous default)", fmt("cold_sx_s"),
         f"J = {res['cold_sx_cost']:.4f}, {res['cold_sx_iterations']} iterations",
         f"{res['baseline_cold_s'] / res['cold_sx_s']:.1f}x"),
        ("ours cold by our SQP (nlp_solver: sqp, the node's default), Case 0",
         fmt("cold_sqp_s"),
         f"J = {res['cold_sqp_cost']:.4f}, t_f = {res['cold_sqp_tf_s']:.4f} s, miss "
         f"{res['cold_sqp_intercept_error_m'] * 1e3:.4f} mm, {res['cold_sqp_iterations']} "
         f"iterations ({res['cold_sqp_solver']})",
         f"{res['baseline_cold_s'] / res['cold_sqp_s']:.1f}x; "
         f"{res['cold_sqp_ipopt_s'] / res['cold_sqp_s']:.1f}x IPOPT's "
         f"{res['cold_sqp_ipopt_s'] * 1e3:.0f} ms interleaved"),
        ("ours, t_f fixed at the optimum, by the SQP", fmt("fixed_tf_sqp_s"),
         f"J = {res['fixed_tf_sqp_cost']:.4f}, {res['fixed_tf_sqp_iterations']} iterations",
         ""),
        (f"ours cold on {res['lobs_sqp_count']} seeded lobs, SQP / IPOPT (median)",
         f"{fmt('lobs_sqp_s')} / {fmt('lobs_ipopt_s')}",
         f"{res['lobs_sqp_by_sqp']} solved by the SQP itself; solved {res['lobs_sqp_solved']}"
         f" / {res['lobs_ipopt_solved']}; SQP's J lower on {res['lobs_sqp_lower']}, higher "
         f"on {res['lobs_sqp_higher']}", ""),
        *_peer_rows(res, fmt),
        ("ours cold, Rs = 0.5 (active obstacle)", fmt("cold_active_obstacle_s"),
         f"J = {res['cold_active_obstacle_cost']:.4f}", ""),
        ("lever: fatrop cold, Case 0", fmt("fatrop_cold_s"),
         f"J = {res['fatrop_cold_cost']:.4f}, {res['fatrop_cold_iterations']} iterations",
         f"{res['baseline_cold_s'] / res['fatrop_cold_s']:.1f}x"),
        ("ours cold by the SQP, Rs = 0.5", fmt("cold_active_obstacle_sqp_s"),
         f"J = {res.get('cold_active_obstacle_sqp_cost', math.nan):.4f} "
         f"({res.get('cold_active_obstacle_sqp_solver')})", ""),
        ("lever: fatrop cold, Rs = 0.5", fmt("fatrop_cold_active_obstacle_s"),
         f"J = {res['fatrop_cold_active_obstacle_cost']:.4f}", ""),
        ("lever: fatrop warm, release moved 1-5 cm", fmt("fatrop_warm_s"), "", ""),
        ("ours warm, release moved 1-5 cm", fmt("warm_s"),
         f"J = {res['warm_cost']:.4f}, miss {res['warm_intercept_error_m'] * 1e3:.4f} mm",
         f"{res['speedup_warm']:.1f}x"),
        ("ours warm, the same re-plans by Newton steps (once update solvers are built)",
         f"{fmt('warm_newton_s')} / {fmt('warm_newton_s_p99')}",
         (f"J within {res['warm_newton_cost_gap_max']:.1e} of IPOPT's warm re-plans; "
          f"Newton {res['warm_newton_share']:.0%}") if "warm_newton_s" in res else "", ""),
        ("ours warm, next Rs of the sweep (median)", fmt("warm_next_rs_s"), "", ""),
        ("update spliced every 10 ms, n = 50, Newton steps (the update default) p50 / p99",
         f"{fmt('update_s')} / {fmt('update_s_p99')}", _gap(res, "update"), ""),
        ("the same updates with fatrop (the previous default)", f"{fmt('update_fatrop_s')} / "
         f"{fmt('update_fatrop_s_p99')}", _gap(res, "update_fatrop"), ""),
        ("the same updates with IPOPT", f"{fmt('update_ipopt_s')} / "
         f"{fmt('update_ipopt_s_p99')}", _gap(res, "update_ipopt"), ""),
        ("updates beside Table 2's Rs = 0.5 sphere, pressed on, n = 30, 3 Newton steps (the "
         "node's) p50 / p99", f"{fmt('update_sphere_s')} / {fmt('update_sphere_s_p99')}",
         _gap(res, "update_sphere"), ""),
        *[(f"real-time iteration ({what}), same stream, with its check, p50 / p99",
           f"{fmt(f'{key}_s')} / {fmt(f'{key}_s_p99')}",
           f"J within {res[f'{key}_cost_gap_max']:.3%} of the converged update's (median "
           f"{res[f'{key}_cost_gap_median']:.4%}); constraint violation up to "
           f"{res[f'{key}_violation_max']:.2g}; after a 3 cm jump, within 0.1 % after "
           f"{res[f'{key}_updates_to_0p1pct_after_3cm']} iterations", "")
          for key, what in (("rti", "1 Newton step, the default"),
                            ("rti_fatrop", "1 fatrop iteration"))
          if f"{key}_s" in res],
        ("one Newton step alone (compiled condensing + Riccati), n = 50", fmt("rti_step_s"),
         "", ""),
        ("open-loop check, n = 100: CVODES / fixed-step RK4 (updates)",
         f"{fmt('check_cvodes_s')} / {fmt('check_rk4_s')}", "", ""),
        ("Table 2 sweep, 11 cases", fmt("sweep_s"), f"all solved: {res['sweep_all_solved']}",
         ""),
        ("Table 2 sweep by the SQP (spheres by its barrier)", fmt("sweep_sqp_s"),
         f"all solved: {res.get('sweep_sqp_all_solved')}, {res.get('sweep_sqp_by_sqp')} of 11 "
         f"by the SQP, J within {res.get('sweep_sqp_cost_gap_max', math.nan):.1e} of IPOPT's",
         ""),
        ("node release -> trajectory p50 / p99",
         f"{fmt('node_p50_s')} / {fmt('node_p99_s')}", "", ""),
        ("node: tracked stream (100 Hz, 2 mm), updates a second / update latency p50 / p99",
         f"{fmt('node_update_hz', 'Hz')} / {fmt('node_update_p50_s')} / "
         f"{fmt('node_update_p99_s')}",
         f"{res.get('node_update_within_1cm', 'n/a')} of {res.get('node_update_throws', 'n/a')} "
         "throws within 1 cm of the true ball", ""),
        ("node RSS", fmt("node_rss_mb", "MB"), "", ""),
        ("start-up: build with compile / from the cache / SX build",
         f"{fmt('startup_s', 's')} / {fmt('startup_cached_s', 's')} / "
         f"{fmt('startup_sx_s', 's')}", "", ""),
    ]
    lines = ["| what | median | answer | vs baseline |", "|---|---:|---|---:|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


#: The figures of a run that its row in the history (``history.jsonl``) keeps.
HISTORY_KEYS = ("baseline_cold_s", "cold_s", "cold_sqp_s", "warm_s", "warm_newton_s",
                "update_s", "update_s_p99", "rti_s", "rti_s_p99", "sweep_s", "sweep_sqp_s",
                "node_p50_s", "node_p99_s", "node_update_hz", "node_update_p50_s",
                "node_update_p99_s", "node_rss_mb", "startup_s", "startup_cached_s",
                "speedup_cold", "speedup_vs_drake", "speedup_vs_crocoddyl")


def history_row(res: dict, source: str) -> dict:
    """One dated row of the benchmark history: the run's machine and its headline figures."""
    row = {"date": res.get("date"), "source": source, "cpu": res.get("cpu"),
           "casadi": res.get("casadi"), "quick": bool(res.get("quick", False))}
    row.update({k: res[k] for k in HISTORY_KEYS if res.get(k) is not None})
    return row


class _Figures(dict):
    """A run's figures; one an older run did not measure reads as NaN (printed "nan")."""

    def __missing__(self, key):
        return math.nan


def markdown(res: dict, source: str) -> str:
    """Write the benchmark page (``docs/benchmarks.md``) of one run from its JSON."""
    res = _Figures(res)
    lines = [
        "# Benchmarks", "",
        f"Written by `dcnlp bench --markdown {source}` from that run's JSON; do not edit by "
        "hand. Earlier runs: [bench/history.jsonl](bench/history.jsonl) (one dated row "
        "each) and [bench/notes.md](bench/notes.md) (the lab notes); what each lever gave: "
        "[solver.md](solver.md).", "",
        f"**{res.get('date')}**, {res.get('cpu')}, Python {res.get('python')}, casadi "
        f"{res.get('casadi')}, {'`dcnlp bench --quick`' if res.get('quick') else '`dcnlp bench`'}"
        f"; n = {res.get('segments')}, {res.get('scheme')}.", "",
        "This machine's speed varies 2-3x between runs: compare figures of one run with "
        "each other (the ratios), not across runs.", "",
        table(res), "", "| target | measured | met? |", "|---|---:|---|"]
    lines += [f"| {key} {op} {target:g} | {value:.4g} | {'yes' if met else 'no'} |"
              for key, op, target, value, met in targets(res)]
    missing = [f"- no {peer} row: {why}" for peer, why in missing_peers(res)]
    return "\n".join(lines + ([""] + missing if missing else [])) + "\n"


def targets(res: dict) -> list[tuple[str, str, float, float, bool]]:
    """Return the run's figures against the targets: (key, "<=" or ">=", target, value, met)."""
    out = []
    for bounds, op in ((TARGETS, "<="), (MIN_TARGETS, ">=")):
        for key, target in bounds:
            value = res.get(key)
            if value is not None:
                out.append((key, op, target, value,
                            value <= target if op == "<=" else value >= target))
    return out


def missing_peers(res: dict) -> list[tuple[str, str]]:
    """Return the peers without a row in this run, and why (not installed, failed)."""
    return [(peer, res[f"{peer}_error"]) for peer in peer_rows.PEERS if f"{peer}_error" in res]


def main(args) -> int:
    if getattr(args, "markdown", None):
        from dcnlp_planner.errors import ConfigurationError
        try:
            with open(args.markdown) as f:
                res = json.load(f)
        except (OSError, ValueError) as exc:
            raise ConfigurationError(f"--markdown {args.markdown}: not a readable bench JSON "
                                     f"({exc}); give a file written by dcnlp bench --json "
                                     "or --out") from exc
        if not isinstance(res, dict) or "date" not in res:
            raise ConfigurationError(f"--markdown {args.markdown}: not a bench JSON (no "
                                     "date); give a file written by dcnlp bench --json")
        sys.stdout.write(markdown(res, args.markdown))
        return 0
    res = run(quick=args.quick, progress=lambda m: print(m, file=sys.stderr, flush=True))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "bench.json"), "w") as f:
            json.dump(res, f, indent=1)
        with open(os.path.join(args.out, "history.jsonl"), "a") as f:
            f.write(json.dumps(history_row(res, "bench.json")) + "\n")
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{res['date']}, {res['cpu']}, casadi {res['casadi']}")
        print(table(res))
        for key, op, target, value, met in targets(res):
            print(f"target {key} {op} {target:g}: {value:.4g} ({'met' if met else 'NOT met'})")
        for peer, why in missing_peers(res):
            print(f"no {peer} row: {why}")
    return 0
