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


"""The planner node's parameters: declarations, validation and the PlannerConfig they make.

Kept apart from the node so the checks are plain functions of a ``{name: value}`` dict.
Parameters in :data:`STRUCTURAL` shape the compiled NLP (or the recording) and are fixed at
start-up; the others are validated on every set and used from the next request on.
"""

from __future__ import annotations

import math
from typing import Mapping

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)

from dcnlp_planner.core.execution import HOLD_MODES
from dcnlp_planner.core.problem import (CATCH_MODES, COLLISION_MODELS,
                                        DEFAULT_CATCH_RATE_LIMIT_RAD_S, DEFAULT_CLEARANCE_M,
                                        DERIVATIVE_MODES, NLP_SOLVERS, PlannerConfig,
                                        PLAN_CHECKS, SCHEMES, UPDATE_SOLVERS)
from dcnlp_planner.core.stop import (ball_clearance_of, CatchSettings, TENNIS_BALL_KG,
                                     TENNIS_BALL_RADIUS_M)
from dcnlp_planner.errors import DcnlpError
from dcnlp_planner.supervisor.catch import SupervisorSettings
from msg_adapters import conversions as conv

START_MODES = ("last_plan", "home")
#: The solution library shipped with the package, made for the default NLP (n = 30, four
#: obstacle slots, the arm at rest at zero): ``make cell-map`` makes it again.
SHIPPED_MAP = "package://dcnlp_planner/maps/cell_map.npz"
#: Parameters fixed at start-up: they shape the compiled NLP (or its IPOPT options).
STRUCTURAL = ("segments", "scheme", "collision", "max_obstacles", "catch_mode", "ball_mass_kg",
              "ball_radius_m", "braking.segments", "solver.tol",
              "solver.max_iter", "solver.max_cpu_time_s", "solver.derivatives",
              "solver.nlp_solver", "solver.update_solver", "solver.update_iterations",
              "solver.obstacle_free_twin", "solver.plan_check",
              "solution_library", "library_start_tolerance", "record",
              "bag_dir", "bag_name")


def _float_range(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]


def desc(text: str, read_only: bool = False, **ranges) -> ParameterDescriptor:
    """Build a descriptor; ``read_only`` for start-up parameters (see :data:`STRUCTURAL`)."""
    return ParameterDescriptor(description=text, read_only=read_only, **ranges)


def declarations() -> list[tuple[str, object, ParameterDescriptor]]:
    """Every parameter as ``(name, default, descriptor)``, in declaration order."""
    return [
        ("base_frame", "base_link", desc("frame of releases, obstacles and outputs")),
        ("joint_names", ["joint1", "joint2", "joint3"],
         desc("names in JointTrajectory, joint 1 to 3")),
        ("segments", 30, desc(
            "collocation segments n", True, integer_range=[IntegerRange(
                from_value=4, to_value=400, step=1)])),
        ("scheme", "hermite-simpson", desc(f"transcription: {', '.join(SCHEMES)}", True)),
        ("collision", "links",
         desc(f"obstacle model: {', '.join(COLLISION_MODELS)}", True)),
        ("max_obstacles", 4, desc(
            "obstacle slots in the NLP", True, integer_range=[IntegerRange(
                from_value=0, to_value=32, step=1)])),
        ("catch_mode", "soft", desc(
            f"how a catch ends: {', '.join(CATCH_MODES)} (soft: the end effector moves with "
            "the ball at the catch, then carries it to rest within stop_time_s; intercept: "
            "the paper's, position only, then braking.*)", True)),
        ("catch_speed_m_s", 0.2, desc(
            "a soft catch's largest relative speed of end effector and ball at the catch, "
            "in its open-loop check (m/s; the plan matches them)",
            floating_point_range=_float_range(0.0, 10.0))),
        ("ball_mass_kg", TENNIS_BALL_KG, desc(
            "the ball carried to rest after a soft catch: a point mass at the end effector "
            "(kg)", True, floating_point_range=_float_range(0.0, 100.0))),
        ("ball_radius_m", TENNIS_BALL_RADIUS_M, desc(
            "the carried ball's radius (m): the stop keeps it off links 1 and 2 by this, the "
            "links' radius and a margin", True, floating_point_range=_float_range(0.0, 1.0))),
        ("catch_rate_limit_rad_s", DEFAULT_CATCH_RATE_LIMIT_RAD_S, desc(
            "a soft catch whose stop fails is planned again with every joint rate at the "
            "catch within this (rad/s), so that the stop can bring the arm and the ball to "
            "rest", floating_point_range=_float_range(0.1, 1e3))),
        ("stop_time_s", 0.6, desc(
            "how long the stop after a soft catch takes (s)",
            floating_point_range=_float_range(0.01, 10.0))),
        ("clearance_m", DEFAULT_CLEARANCE_M, desc(
            "margin kept from every sphere (m)", floating_point_range=_float_range(0.0, 1.0))),
        ("tf_min_s", 0.05, desc(
            "shortest allowed intercept time (s)", floating_point_range=_float_range(0.01, 10.0))),
        ("tf_max_s", 2.0, desc(
            "longest allowed intercept time (s)", floating_point_range=_float_range(0.02, 60.0))),
        ("torque_limit_nm", 0.0, desc(
            "symmetric torque bound, 0 = none (N m)",
            floating_point_range=_float_range(0.0, 1e4))),
        ("velocity_limit_rad_s", 0.0, desc(
            "symmetric joint-rate bound, 0 = none (rad/s)",
            floating_point_range=_float_range(0.0, 1e4))),
        ("solver.tol", 1e-8, desc(
            "IPOPT tolerance", True, floating_point_range=_float_range(1e-12, 1e-2))),
        ("solver.max_iter", 200, desc(
            "iteration limit of a full solve (IPOPT's; the SQP stops at 40 or this)", True,
            integer_range=[IntegerRange(from_value=1, to_value=10000, step=1)])),
        ("solver.max_cpu_time_s", 0.3, desc(
            "CPU time limit (s) of a full solve's IPOPT, and of its SQP before IPOPT: a ball "
            "in flight has no use for a longer one (failing solves of 0.4 s grew the latency "
            "budget until the next balls were refused, measured)", True,
            floating_point_range=_float_range(0.001, 600.0))),
        ("solver.derivatives", "compiled", desc(
            f"derivative evaluation: {', '.join(DERIVATIVE_MODES)} (compiled C, cached "
            "on disk; falls back to sx without a C compiler)", True)),
        ("solver.nlp_solver", "sqp", desc(
            f"NLP solver of full plans: {', '.join(NLP_SOLVERS)} (sqp: our compiled SQP, "
            "IPOPT where it does not converge or a bound or sphere is active; fatrop falls "
            "back to IPOPT on failure)", True)),
        ("solver.update_solver", "newton", desc(
            f"solver of updates spliced into a plan in force: {', '.join(UPDATE_SOLVERS)} "
            "(newton: our compiled Newton step, fatrop where an inequality is active or "
            "the step fails; fatrop falls back to IPOPT)", True)),
        ("solver.update_iterations", 3, desc(
            "real-time iterations: at most this many Newton steps (or fatrop iterations) "
            "per update, a plan not converged by then sent when its torques pass the "
            "open-loop check; 0 = solve each update to convergence", True,
            integer_range=[IntegerRange(from_value=0, to_value=12, step=1)])),
        ("solver.plan_check", "rk4", desc(
            f"open-loop check of full plans: {', '.join(PLAN_CHECKS)} (rk4: compiled fixed "
            "step, within 1e-6 of CVODES, a millisecond; cvodes: 30 ms more a plan at "
            "n = 30; updates always use rk4)", True)),
        ("solver.obstacle_free_twin", True, desc(
            "solve full plans and updates on a twin NLP without obstacle slots while no "
            "sphere is known (parked slots cost fatrop half its time; one more NLP in "
            "memory)", True)),
        ("latency_margin_s", 0.02, desc(
            "added to the expected solve time before a plan starts (s)",
            floating_point_range=_float_range(0.0, 5.0))),
        ("start_from", "last_plan", desc(
            "arm state a plan starts from: last_plan (where the running or last plan puts the "
            "arm) or home (at rest at home_position: an arm reset between throws)")),
        ("home_position", [0.0, 0.0, 0.0], desc(
            "joint angles of the home configuration (rad)")),
        ("max_intercept_error_m", 0.01, desc(
            "largest open-loop miss of a plan that is still sent (m)",
            floating_point_range=_float_range(1e-6, 10.0))),
        ("hold_mode", "feedback", desc(
            "after the last planned command: feedback (gravity compensation at the final "
            "posture plus a joint-space PD around it, on every joint_states), gravity (that "
            "compensation alone, held open loop) or zero")),
        ("hold.kp_nm_rad", 40.0, desc(
            "the feedback hold's stiffness (N m / rad)",
            floating_point_range=_float_range(0.0, 1e5))),
        ("hold.kd_nm_s_rad", 10.0, desc(
            "the feedback hold's damping (N m s / rad)",
            floating_point_range=_float_range(0.0, 1e5))),
        ("braking.enabled", True, desc(
            "intercept mode: plan a stop after the intercept (around the spheres) so the "
            "trajectory ends at rest")),
        ("braking.duration_s", 0.4, desc(
            "intercept mode: length of the braking phase (s)",
            floating_point_range=_float_range(0.01, 10.0))),
        ("braking.segments", 20, desc(
            "segments of the stop after a catch, soft or intercept (its NLP's)", True,
            integer_range=[IntegerRange(from_value=2, to_value=400, step=1)])),
        ("static_obstacles", [0.0] * 0, ParameterDescriptor(
            description="spheres always present: flat [x, y, z, r, ...] (m)",
            type=ParameterType.PARAMETER_DOUBLE_ARRAY)),
        ("gravity_m_s2", 9.81, desc(
            "gravity along -z of base_frame (m/s^2)",
            floating_point_range=_float_range(0.1, 100.0))),
        ("gate_m", 0.05, desc(
            "an estimate within this distance of the current ball's prediction (plus "
            "gate_sigmas of its covariance) refines it; outside, one without a target id "
            "is a new ball, one with the ball's id an outlier (m)",
            floating_point_range=_float_range(0.0, 10.0))),
        ("gate_sigmas", 3.0, desc(
            "standard deviations of the estimates' position covariance added to gate_m",
            floating_point_range=_float_range(0.0, 100.0))),
        ("outlier_window_s", 0.03, desc(
            "estimates outside the gate of the ball being tracked are ignored as outliers "
            "(a WARN diagnostic each) for up to this long from the first in a row; one "
            "after that restarts the track (with the ball's id) or is a new ball (without "
            "ids) (s); 0: none ignored", floating_point_range=_float_range(0.0, 10.0))),
        ("latency_budget_s", 0.0, desc(
            "time from the start of a solve to its plan's start (s); 0: track what solves "
            "take now", floating_point_range=_float_range(0.0, 5.0))),
        ("max_latency_budget_s", 0.5, desc(
            "upper bound of the tracked latency budget (s)",
            floating_point_range=_float_range(0.001, 5.0))),
        ("fusion_window_s", 0.5, desc(
            "estimates of one ball this far back are fused (weighted ballistic fit) into the "
            "one planned from (s); 0 for a tracker that filters already",
            floating_point_range=_float_range(0.0, 10.0))),
        ("joint_state_max_age_s", 0.05, desc(
            "plans start from joint_states measured at most this long ago (s); older, from "
            "the plan in force", floating_point_range=_float_range(0.0, 10.0))),
        ("solution_library", SHIPPED_MAP, desc(
            "a map file of 'dcnlp map' made for this NLP (--segments and --max-obstacles as "
            "here), a path or package://<pkg>/<path>: a new ball starts from its nearest "
            "mapped solution; empty: none. The default is the map shipped for the default "
            "NLP (maps/README.md)", True)),
        ("library_start_tolerance", 0.01, desc(
            "the library applies to a start state within this of the map's, each joint's "
            "angle (rad) and rate (rad/s): a measured arm at rest is never exactly there",
            True, floating_point_range=_float_range(0.0, 1.0))),
        ("head_start", True, desc(
            "with a solution_library: a new ball's arm starts at once on the nearest mapped "
            "plan (provisional), and the ball's own plan is spliced into it")),
        ("head_start_latency_s", 0.0, desc(
            "time from a new ball's estimate to its head start's first command (s); 0: "
            "1.5 x what head starts take on this machine (90th percentile), at least 20 ms",
            floating_point_range=_float_range(0.0, 1.0))),
        ("record", False, desc(
            "record every run to an MCAP bag (rosbag2 layout)", True)),
        ("bag_dir", "bags/recordings", desc(
            "directory that receives one bag per run", True)),
        ("bag_name", "", desc(
            "name of this run's bag; empty: dcnlp_<date>_<time>_<pid>", True)),
    ]


def problem(values: Mapping[str, object]) -> str | None:
    """Say what is wrong with ``values`` (checks descriptors cannot express), or None."""
    if values.get("scheme") not in SCHEMES:
        return f"scheme must be one of {SCHEMES}"
    if values.get("collision") not in COLLISION_MODELS:
        return f"collision must be one of {COLLISION_MODELS}"
    if values.get("solver.derivatives") not in DERIVATIVE_MODES:
        return f"solver.derivatives must be one of {DERIVATIVE_MODES}"
    if values.get("solver.nlp_solver") not in NLP_SOLVERS:
        return f"solver.nlp_solver must be one of {NLP_SOLVERS}"
    if values.get("solver.plan_check") not in PLAN_CHECKS:
        return f"solver.plan_check must be one of {PLAN_CHECKS}"
    if values.get("catch_mode") not in CATCH_MODES:
        return f"catch_mode must be one of {CATCH_MODES}"
    if values.get("solver.update_solver") not in UPDATE_SOLVERS:
        return f"solver.update_solver must be one of {UPDATE_SOLVERS}"
    if values.get("start_from") not in START_MODES:
        return f"start_from must be one of {START_MODES}"
    home = list(values.get("home_position") or [])
    if len(home) != 3 or not all(math.isfinite(v) for v in home):
        return "home_position must be three finite joint angles (rad)"
    if values.get("hold_mode") not in HOLD_MODES:
        return f"hold_mode must be one of {HOLD_MODES}"
    names = list(values.get("joint_names") or [])
    if len(names) != 3 or len(set(names)) != 3 or not all(names):
        return "joint_names must be three distinct non-empty names"
    if not values.get("base_frame"):
        return "base_frame must not be empty"
    if not values["tf_min_s"] < values["tf_max_s"]:
        return "tf_min_s must be smaller than tf_max_s"
    try:
        statics = conv.spheres_from_parameter(list(values.get("static_obstacles") or []))
    except DcnlpError as err:
        return str(err)
    if values.get("max_latency_budget_s", 1.0) < values.get("latency_margin_s", 0.0):
        return "max_latency_budget_s must not be smaller than latency_margin_s"
    if len(statics) > values["max_obstacles"]:
        return f"{len(statics)} static obstacles exceed max_obstacles"
    return None


def planner_config(values: Mapping[str, object]) -> PlannerConfig:
    """Build the planner's configuration from the node's parameter values."""
    limit, rate_limit = values["torque_limit_nm"], values["velocity_limit_rad_s"]
    return PlannerConfig(
        segments=values["segments"], scheme=values["scheme"], collision=values["collision"],
        max_obstacles=values["max_obstacles"], clearance_m=values["clearance_m"],
        tf_min_s=values["tf_min_s"], tf_max_s=values["tf_max_s"],
        torque_limit_nm=limit if limit > 0 else None,
        velocity_limit_rad_s=rate_limit if rate_limit > 0 else None,
        tol=values["solver.tol"], max_iter=values["solver.max_iter"],
        max_cpu_time_s=values["solver.max_cpu_time_s"],
        derivatives=values["solver.derivatives"], nlp_solver=values["solver.nlp_solver"],
        update_solver=values["solver.update_solver"],
        update_iterations=values["solver.update_iterations"],
        plan_check=values["solver.plan_check"],
        max_intercept_error_m=values["max_intercept_error_m"],
        terminal="soft" if values["catch_mode"] == "soft" else "intercept",
        catch_speed_m_s=values["catch_speed_m_s"],
        ball_clearance_m=ball_clearance_of(values["ball_radius_m"]))


def catch_settings(values: Mapping[str, object]) -> CatchSettings:
    """Build the catch's settings (its stop NLP's, fixed at start-up) from the parameters."""
    return CatchSettings(mode=values["catch_mode"], catch_speed_m_s=values["catch_speed_m_s"],
                         ball_mass_kg=values["ball_mass_kg"], stop_time_s=values["stop_time_s"],
                         ball_radius_m=values["ball_radius_m"],
                         catch_rate_limit_rad_s=values["catch_rate_limit_rad_s"],
                         braking_s=values["braking.duration_s"],
                         stop_segments=values["braking.segments"])


def supervisor_settings(values: Mapping[str, object], obstacles) -> SupervisorSettings:
    """Build the catch supervisor's settings from the parameter values and the obstacles."""
    return SupervisorSettings(
        gravity_m_s2=values["gravity_m_s2"], obstacles=tuple(obstacles),
        gate_m=values["gate_m"], gate_sigmas=values["gate_sigmas"],
        outlier_window_s=values["outlier_window_s"], latency_budget_s=values["latency_budget_s"],
        latency_margin_s=values["latency_margin_s"],
        max_latency_budget_s=values["max_latency_budget_s"],
        joint_state_max_age_s=values["joint_state_max_age_s"],
        fusion_window_s=values["fusion_window_s"],
        max_intercept_error_m=values["max_intercept_error_m"],
        start_from=values["start_from"], home_position=tuple(values["home_position"]),
        hold_mode=values["hold_mode"], hold_kp=values["hold.kp_nm_rad"],
        hold_kd=values["hold.kd_nm_s_rad"], braking_enabled=values["braking.enabled"],
        braking_duration_s=values["braking.duration_s"],
        braking_segments=values["braking.segments"], head_start=values["head_start"],
        head_start_latency_s=values["head_start_latency_s"], catch_mode=values["catch_mode"],
        stop_time_s=values["stop_time_s"])
