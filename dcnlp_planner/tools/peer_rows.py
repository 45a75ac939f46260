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


"""Peer rows of ``dcnlp bench``: Drake and Crocoddyl on our problem, each in its own Python.

A peer runs in its own environment, found as ``$DCNLP_DRAKE_PYTHON`` /
``$DCNLP_CROCODDYL_PYTHON`` or else as ``.venv-drake/bin/python`` /
``.venv-crocoddyl/bin/python`` in the working directory (:data:`INSTALL` says how to make
them). Its script (:mod:`dcnlp_planner.tools.peers`) gets the problem as JSON and returns its
plan; this module scores every plan with one rule, ours: the cost ``0.5 * integral |tau|^2
dt`` of the torques as the peer parametrises them, and the end effector's miss of the ball
when those torques drive the continuous dynamics (CVODES). A peer that is not installed
gives no row, and the bench says how to install it.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
import statistics

import numpy as np

from dcnlp_planner.core.problem import InterceptRequest, validate_request
from dcnlp_planner.core.solver import InterceptPlanner, Solution
from dcnlp_planner.core.verification import OpenLoopSimulator
from dcnlp_planner.sim.descriptions import urdf

PEERS = {"drake": "drake_dircol.py", "crocoddyl": "crocoddyl_fddp.py"}
#: How to give the bench a peer (crocoddyl 3.2.1 needs pinocchio 4.0.0: 4.1.0 crashes).
INSTALL = {
    "drake": "python3 -m venv .venv-drake && .venv-drake/bin/pip install drake",
    "crocoddyl": ("python3 -m venv .venv-crocoddyl && .venv-crocoddyl/bin/pip install "
                  "crocoddyl==3.2.1 pin==4.0.0 libpinocchio==4.0.0"),
}
#: Sub-steps per segment when a first-order-hold torque is checked by our ZOH simulator.
FOH_SUBSTEPS = 16


def peer_python(peer: str) -> str | None:
    """Return the peer's interpreter, or None when it is not installed."""
    given = os.environ.get(f"DCNLP_{peer.upper()}_PYTHON")
    path = Path(given) if given else Path.cwd() / f".venv-{peer}" / "bin" / "python"
    return str(path) if path.is_file() and os.access(path, os.X_OK) else None


def problem_for(planner: InterceptPlanner, request: InterceptRequest, *,
                tf_s: float | None = None, repeats: int = 3,
                start: Solution | None = None) -> dict:
    """Return the peer problem for ``request``: its arm, ball, window and our cold guess.

    ``tf_s`` fixes the final time (Crocoddyl's FDDP has no free final time); the guess is
    then the cold guess built for that time. ``start``: guess our plan instead (its knots,
    torques and final time), to time a peer that starts in our plan's basin.
    """
    window = validate_request(planner.model, planner.config, request)
    bounds = (tf_s, tf_s) if tf_s is not None else window
    if start is not None:
        q, qd, torques, tf_guess = start.q, start.qd, start.tau, start.tf_s
    else:
        states, torques, tf_guess = planner.nlp.unpack(planner.cold_guess(request, bounds).w)
        q, qd = states[:, 0::2], states[:, 1::2]
    start = np.asarray(request.start_state)
    return {"urdf": urdf(planner.model.params), "gravity_m_s2": request.gravity_m_s2,
            "q0_rad": start[0::2].tolist(), "v0_rad_s": start[1::2].tolist(),
            "release_position_m": list(request.release.position_m),
            "release_velocity_m_s": list(request.release.velocity_m_s),
            "segments": planner.config.segments, "tf_bounds_s": list(bounds),
            "guess": {"q_rad": np.asarray(q).tolist(), "v_rad_s": np.asarray(qd).tolist(),
                      "torques_nm": torques.tolist(), "tf_s": float(tf_guess)},
            "repeats": repeats}


def score(planner: InterceptPlanner, request: InterceptRequest, answer: dict) -> dict:
    """Our cost and open-loop miss of a peer's plan (see the module docstring)."""
    n, tf = planner.config.segments, float(answer["tf_s"])
    h = tf / n
    if "knot_torques_nm" in answer:
        # First-order hold: the exact integral of a linear torque over each segment, and
        # the check on FOH_SUBSTEPS held values per segment (each the sub-step's mean).
        knots = np.asarray(answer["knot_torques_nm"])
        a, b = knots[:-1], knots[1:]
        cost = 0.5 * h * float(np.sum(a * a + a * b + b * b)) / 3.0
        s = (np.arange(FOH_SUBSTEPS) + 0.5) / FOH_SUBSTEPS
        tau = (a[:, None, :] * (1 - s)[None, :, None] + b[:, None, :] * s[None, :, None])
        tau, segments = tau.reshape(-1, 3), n * FOH_SUBSTEPS
    else:
        tau = np.asarray(answer["torques_nm"])
        cost, segments = 0.5 * h * float(np.sum(tau * tau)), n
    sim = OpenLoopSimulator(planner.model, segments).simulate(
        request.start_state, tau, tf, request.gravity_m_s2)
    miss = float(np.linalg.norm(planner.model.end_effector(sim.final_state[0::2])
                                - request.release.position_at(tf, request.gravity_m_s2)))
    return {"s": statistics.median(answer["solve_s"]), "cost": cost, "tf_s": tf,
            "intercept_error_m": miss, "success": bool(answer["success"]),
            "status": answer["status"], "method": answer["method"],
            "version": answer.get("version"), "iterations": answer.get("iterations")}


def run_peer(peer: str, problem: dict, timeout_s: float = 600.0) -> dict:
    """Run ``peer``'s script on ``problem`` in its own interpreter; return its answer.

    Raises LookupError when the peer is not installed and RuntimeError when its script
    fails (with the script's last words).
    """
    python = peer_python(peer)
    if python is None:
        raise LookupError(f"{peer} is not installed; to add its row: {INSTALL[peer]}")
    script = Path(__file__).with_name("peers") / PEERS[peer]
    proc = subprocess.run([python, str(script)], input=json.dumps(problem),
                          capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"{peer} failed (exit {proc.returncode}): "
                           f"{proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
