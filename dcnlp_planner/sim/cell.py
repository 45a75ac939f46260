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


"""The simulated cell, driven by a clock passed in: MuJoCo arm, tracker, catch score.

:class:`CellRun` is pure: the ``sim_cell`` node feeds it effort commands with their arrival
times and calls :meth:`CellRun.advance` with the time now; it steps MuJoCo up to that time
and says what a real cell would publish. The effort controller is JointGroupEffortController's:
each command of three finite torques (N m) is applied from its arrival until the next one;
anything else is ignored with a reason; when commands stop, the last one is held.

A throw runs in three phases: at ``reset`` the arm is put at rest at ``home_position`` and
held there (a cell's homing controller: MuJoCo's own gravity torque) until the first effort
command after it; ``lead_s`` later the ball is released and the tracker starts; the throw
ends at the catch, or when the ball is below the reach, and ``settle_s`` later the next
throw is reset. A throw is caught when the end effector comes within ``catch_radius_m`` of
the ball's centre; its miss is the closest approach over the flight.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import mujoco
import numpy as np

from dcnlp_planner.core.model import ArmParameters
from dcnlp_planner.errors import ConfigurationError
from dcnlp_planner.sim.descriptions import mjcf
from dcnlp_planner.sim.throws import Throw

#: Velocity noise (m/s) per metre of position noise: a tracker's filter, not raw differences.
VELOCITY_NOISE_PER_S = 10.0
#: How far (m) a simulated tracker's glitch (``outlier_rate``) moves an estimate: a
#: reflection or a mismatched blob, well outside the planner's 5 cm gate.
OUTLIER_M = 0.3


def glitched(position_m, rate: float, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """Return ``position_m``, moved OUTLIER_M in a random direction with probability ``rate``.

    ``rng`` draws nothing at ``rate`` 0, so a run without glitches is the run it was before
    they existed. The second value says whether it was moved.
    """
    if not (rate > 0 and rng.random() < rate):
        return np.asarray(position_m, dtype=float), False
    way = rng.normal(size=3)
    return np.add(position_m, OUTLIER_M * way / np.linalg.norm(way)), True


@dataclass(frozen=True)
class CellSettings:
    """What the cell simulates (SI units; rates in Hz, times in s)."""

    physics_rate_hz: float = 1000.0
    joint_state_rate_hz: float = 250.0
    tracker_rate_hz: float = 100.0
    noise_m: float = 0.002
    #: The probability that an estimate is a glitch instead: moved OUTLIER_M in a random
    #: direction (drawn apart from the noise: a seed gives the same noise either way).
    outlier_rate: float = 0.0
    latency_s: float = 0.01
    catch_radius_m: float = 0.02
    home_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lead_s: float = 0.5
    settle_s: float = 1.0
    command_timeout_s: float = 0.5
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        limits = {"physics_rate_hz": (100.0, 20000.0), "joint_state_rate_hz": (1.0, 2000.0),
                  "tracker_rate_hz": (1.0, 2000.0), "noise_m": (0.0, 0.5),
                  "outlier_rate": (0.0, 1.0),
                  "latency_s": (0.0, 1.0), "catch_radius_m": (1e-4, 1.0),
                  "lead_s": (0.0, 10.0), "settle_s": (0.0, 10.0),
                  "command_timeout_s": (0.01, 60.0), "gravity_m_s2": (0.1, 100.0)}
        for name, (low, high) in limits.items():
            value = getattr(self, name)
            if (not isinstance(value, (int, float)) or isinstance(value, bool)
                    or not math.isfinite(value) or not low <= value <= high):
                raise ConfigurationError(
                    f"cell setting {name} must be a number in [{low}, {high}], got {value!r}")
        if (len(self.home_position) != 3
                or not all(math.isfinite(float(v)) for v in self.home_position)):
            raise ConfigurationError(
                f"home_position must be three finite joint angles (rad), got "
                f"{self.home_position!r}")
        if self.joint_state_rate_hz > self.physics_rate_hz:
            raise ConfigurationError("joint_state_rate_hz cannot exceed physics_rate_hz")


@dataclass(frozen=True)
class Estimate:
    """One tracker estimate: sample time and publication time (s, cell clock), ball state."""

    throw: int
    stamp_s: float
    publish_s: float
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    sigma_m: float
    sigma_m_s: float

    @property
    def target_id(self) -> str:
        """The tracker's id of the ball (``child_frame_id``)."""
        return f"throw{self.throw}"


@dataclass(frozen=True)
class ThrowResult:
    """The score of one throw; times (s) from its release."""

    throw: int
    kind: str
    catchable: bool
    caught: bool
    miss_m: float
    closest_s: float
    catch_s: float | None
    release_s: float
    commands: int
    release_position_m: tuple[float, float, float]
    release_velocity_m_s: tuple[float, float, float]
    #: The paper's cost, 0.5 * integral |tau|^2 dt, of the torques the arm was given from
    #: the release to the catch (to the closest approach when missed), holding included.
    cost: float = math.nan

    def as_dict(self) -> dict:
        return {"throw": self.throw, "kind": self.kind, "catchable": self.catchable,
                "caught": self.caught, "miss_m": self.miss_m, "closest_s": self.closest_s,
                "catch_s": self.catch_s, "release_s": self.release_s,
                "commands": self.commands,
                "release_position_m": list(self.release_position_m),
                "release_velocity_m_s": list(self.release_velocity_m_s),
                "cost": self.cost}


def command_error(values) -> str | None:
    """Why an effort command is ignored, or None when it is three finite torques."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return "it is not a list of numbers"
    if arr.shape != (3,):
        return f"it has {arr.size} values, the arm has 3 joints"
    if not np.all(np.isfinite(arr)):
        return "it holds a NaN or infinite torque"
    return None


class ArmSimulator:
    """The arm in MuJoCo: torques held between steps, state in the planner's terms."""

    def __init__(self, params: ArmParameters | None = None, gravity_m_s2: float = 9.81,
                 timestep_s: float = 0.001) -> None:
        self.model = mujoco.MjModel.from_xml_string(mjcf(params, gravity_m_s2, timestep_s))
        self.data = mujoco.MjData(self.model)
        self.timestep_s = timestep_s
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")

    def reset(self, q, qd=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Put the arm at ``q`` (rad) moving at ``qd`` (rad/s); return the torque that holds it."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q
        self.data.qvel[:] = qd
        mujoco.mj_forward(self.model, self.data)
        return self.data.qfrc_bias.copy()

    def hold(self, torque_nm) -> None:
        """Apply ``torque_nm`` from the next step on."""
        self.data.ctrl[:] = torque_nm

    def step(self) -> None:
        mujoco.mj_step(self.model, self.data)
        mujoco.mj_kinematics(self.model, self.data)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel.copy()

    @property
    def torque(self) -> np.ndarray:
        return self.data.ctrl.copy()

    def end_effector(self) -> np.ndarray:
        """End-effector position (m, base frame) of the current state."""
        return self.data.site_xpos[self._site].copy()


@dataclass
class _Flight:
    index: int
    throw: Throw
    reset_s: float
    release_s: float
    end_s: float
    estimates: list[Estimate]
    next_estimate: int = 0
    started: bool = False
    released: bool = False
    commands: int = 0
    miss_m: float = math.inf
    closest_s: float = 0.0
    catch_s: float | None = None
    path: list = field(default_factory=list)
    cost: float = 0.0
    cost_at_closest: float = 0.0


class CellRun:
    """Throws ``throws`` one after another from ``start_s`` (cell clock, s) on."""

    def __init__(self, throws: list[Throw], settings: CellSettings | None = None,
                 seed: int = 0, params: ArmParameters | None = None, start_s: float = 0.0,
                 keep_paths: bool = False) -> None:
        self.settings = settings or CellSettings()
        self.throws = list(throws)
        self.sim = ArmSimulator(params, self.settings.gravity_m_s2,
                                1.0 / self.settings.physics_rate_hz)
        self._rng = np.random.default_rng(seed + 1)
        self._glitches = np.random.default_rng(seed + 2)
        self.keep_paths = keep_paths
        self.time_s = start_s
        self.results: list[ThrowResult] = []
        self.paths: list[dict] = []
        self._pending: list[tuple[float, np.ndarray]] = []
        self._last_command_s: float | None = None
        self._silence_reported = False
        self.ignored: list[str] = []
        self._next_js_s = start_s + 1.0 / self.settings.joint_state_rate_hz
        self._flight = self._plan_flight(0, start_s) if self.throws else None
        self.sim.hold(self.sim.reset(self.settings.home_position))

    @property
    def done(self) -> bool:
        return self._flight is None

    def _plan_flight(self, index: int, reset_s: float) -> _Flight:
        cfg, throw = self.settings, self.throws[index]
        release_s = reset_s + cfg.lead_s
        flight = throw.flight_s(cfg.gravity_m_s2)
        sigma_v = VELOCITY_NOISE_PER_S * cfg.noise_m
        estimates = []
        period = 1.0 / cfg.tracker_rate_hz
        for k in range(int(flight / period) + 1):
            t = k * period
            seen = throw.release.advanced(t, cfg.gravity_m_s2)
            pos = np.add(seen.position_m, self._rng.normal(0.0, cfg.noise_m, 3))
            vel = np.add(seen.velocity_m_s, self._rng.normal(0.0, sigma_v, 3))
            pos, _ = glitched(pos, cfg.outlier_rate, self._glitches)
            estimates.append(Estimate(index, release_s + t, release_s + t + cfg.latency_s,
                                      tuple(float(v) for v in pos),
                                      tuple(float(v) for v in vel), cfg.noise_m, sigma_v))
        return _Flight(index, throw, reset_s, release_s, release_s + flight, estimates)

    def next_event_s(self) -> float:
        """When (s) something is next due: a joint-state sample or an estimate."""
        due = self._next_js_s
        f = self._flight
        if f is not None and f.next_estimate < len(f.estimates) and f.catch_s is None:
            due = min(due, f.estimates[f.next_estimate].publish_s)
        return due

    def command(self, values, arrival_s: float) -> str | None:
        """Take an effort command that arrived at ``arrival_s``; return why it is ignored."""
        why = command_error(values)
        if why is not None:
            self.ignored.append(why)
            return why
        self._pending.append((arrival_s, np.asarray(values, dtype=float)))
        return None

    def advance(self, now_s: float) -> dict:
        """Step the arm up to ``now_s``; return what is due.

        Keys: ``estimates`` (to publish, in order), ``joint_states`` (``(stamp_s, q, qd,
        torque)`` samples), ``results`` (throws just scored), ``events`` (messages about
        the controller, such as commands that stopped arriving).
        """
        out = {"estimates": [], "joint_states": [], "results": [], "events": []}
        cfg, dt = self.settings, self.sim.timestep_s
        js_period = 1.0 / cfg.joint_state_rate_hz
        while self.time_s + dt <= now_s + 1e-12:
            t = self.time_s
            if self._flight is not None:
                self._flight_step(t, out)
            self._apply_commands(t, out)
            self.sim.step()
            self.time_s = t + dt
            if self.time_s >= self._next_js_s - 1e-9:
                out["joint_states"].append((self.time_s, self.sim.q, self.sim.qd,
                                            self.sim.torque))
                self._next_js_s += js_period * max(1, math.ceil(
                    (self.time_s - self._next_js_s) / js_period + 1e-9))
            self._score(self.time_s)
        if self._flight is not None:
            f = self._flight
            while (f.next_estimate < len(f.estimates)
                   and f.estimates[f.next_estimate].publish_s <= now_s
                   and f.catch_s is None):
                out["estimates"].append(f.estimates[f.next_estimate])
                f.next_estimate += 1
        return out

    def _apply_commands(self, t: float, out: dict) -> None:
        due = [c for c in self._pending if c[0] <= t]
        if due:
            self._pending = [c for c in self._pending if c[0] > t]
            self.sim.hold(due[-1][1])
            self._last_command_s = due[-1][0]
            self._silence_reported = False
            if self._flight is not None and self._flight.started:
                self._flight.commands += len(due)
        elif (self._last_command_s is not None and not self._silence_reported
              and t - self._last_command_s > self.settings.command_timeout_s):
            self._silence_reported = True
            out["events"].append(
                f"no effort command for {t - self._last_command_s:.2f} s: holding the last "
                f"one, {np.round(self.sim.torque, 3).tolist()} N m")

    def _flight_step(self, t: float, out: dict) -> None:
        f, cfg = self._flight, self.settings
        if not f.started and t >= f.reset_s:
            f.started = True
            self.sim.hold(self.sim.reset(cfg.home_position))
            # Commands sent before the reset (the previous throw's) are not this one's.
            self._pending = [c for c in self._pending if c[0] >= f.reset_s]
        if not f.released and t >= f.release_s:
            f.released = True
        over = f.end_s if f.catch_s is None else min(f.end_s, f.release_s + f.catch_s + 0.3)
        if f.released and t >= over:
            result = ThrowResult(
                f.index, f.throw.kind, f.throw.catchable, f.catch_s is not None,
                float(f.miss_m), f.closest_s, f.catch_s, f.release_s, f.commands,
                f.throw.release.position_m, f.throw.release.velocity_m_s,
                f.cost if f.catch_s is not None else f.cost_at_closest)
            self.results.append(result)
            out["results"].append(result)
            if self.keep_paths:
                self.paths.append({"throw": f.index, "path": np.array(f.path)})
            nxt = f.index + 1
            self._flight = (self._plan_flight(nxt, over + cfg.settle_s)
                            if nxt < len(self.throws) else None)

    def _score(self, t: float) -> None:
        f = self._flight
        if f is None or not f.released or t < f.release_s:
            return
        rel = t - f.release_s
        ball = f.throw.release.position_at(rel, self.settings.gravity_m_s2)
        ee = self.sim.end_effector()
        dist = float(np.linalg.norm(ee - ball))
        if f.catch_s is None:
            torque = self.sim.torque
            f.cost += 0.5 * self.sim.timestep_s * float(torque @ torque)
        if dist < f.miss_m:
            f.miss_m, f.closest_s, f.cost_at_closest = dist, rel, f.cost
        if f.catch_s is None and dist <= self.settings.catch_radius_m:
            f.catch_s = rel
        if self.keep_paths:
            f.path.append((rel, *ball, *ee, *self.sim.q, *self.sim.qd))
