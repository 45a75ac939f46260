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


"""The simulated cell, driven by a clock passed in: MuJoCo arm, ball, tracker, scores.

:class:`CellRun` is pure: the ``sim_cell`` node feeds it effort commands with their arrival
times and calls :meth:`CellRun.advance` with the time now; it steps MuJoCo up to that time
and says what a real cell would publish. The effort controller is JointGroupEffortController's:
each command of three finite torques (N m) is applied from its arrival until the next one;
anything else is ignored with a reason; when commands stop, the last one is held.

A throw runs in three phases: at ``reset`` the arm is put at rest at ``home_position`` and
held there (a cell's homing controller: MuJoCo's own gravity torque) until the first effort
command after it; ``lead_s`` later the ball is released and the tracker starts; the throw
ends ``hold_s`` after the ball was met (caught or captured), or when the ball is below the
reach, and ``settle_s`` later the next throw is reset.

The ball is a free body with contacts (``ball_radius_m``, ``ball_mass_kg``): the links bat
it away, and the cell's spheres (``obstacles``), static geoms, stop the links and the ball
alike. The tracker sees it, noisy. The end effector carries a catcher: when the ball's
centre comes within ``capture_radius_m`` of it at a relative speed of ``capture_speed_m_s``
at most, the gripper closes (a weld between ball and link 3, switched on); faster, it does
not close, and the contacts decide where the ball goes. The weld lets go when the force it
carries exceeds ``grip_force_n``. Each throw is scored two ways, by the same cell:

* **held**: the ball is still in the gripper ``hold_s`` after the capture, with the arm at
  rest (every joint rate under ``rest_rate_rad_s``): a catch;
* **caught** (the intercept score): the end effector came within ``catch_radius_m`` of the
  ball's free-flight path; its miss is the closest approach.

Every step the cell also measures each link's clearance from every sphere: a throw's least
over its whole time (the approach, the stop, the hold), and a *collision* when a link enters
a sphere.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import mujoco
import numpy as np

from dcnlp_planner.core.model import ArmParameters
from dcnlp_planner.core.problem import Sphere
from dcnlp_planner.core.stop import TENNIS_BALL_RADIUS_M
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
    #: Whether the tracker gives each ball its id (``child_frame_id``); without, "".
    tracker_ids: bool = True
    catch_radius_m: float = 0.02
    home_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lead_s: float = 0.5
    settle_s: float = 1.0
    command_timeout_s: float = 0.5
    gravity_m_s2: float = 9.81
    #: The ball: a tennis ball's radius (m) and mass (kg).
    ball_radius_m: float = TENNIS_BALL_RADIUS_M
    ball_mass_kg: float = 0.057
    #: The catcher closes on a ball whose centre is this near the end effector (m) ...
    capture_radius_m: float = 0.02
    #: ... moving at most this fast relative to it (m/s).
    capture_speed_m_s: float = 0.5
    #: The weld lets go of the ball above this force (N).
    grip_force_n: float = 10.0
    #: A captured ball is held if still gripped this long after the capture (s), the arm
    #: at rest then: every joint rate under rest_rate_rad_s.
    hold_s: float = 1.0
    rest_rate_rad_s: float = 0.05
    #: A throw's executed J counts from the release to this long after the ball was met (s):
    #: the stop that follows a catch.
    energy_after_s: float = 0.6
    #: Spheres in the cell, MuJoCo geoms the links and the ball hit.
    obstacles: tuple = ()

    def __post_init__(self) -> None:
        limits = {"physics_rate_hz": (100.0, 20000.0), "joint_state_rate_hz": (1.0, 2000.0),
                  "tracker_rate_hz": (1.0, 2000.0), "noise_m": (0.0, 0.5),
                  "outlier_rate": (0.0, 1.0),
                  "latency_s": (0.0, 1.0), "catch_radius_m": (1e-4, 1.0),
                  "lead_s": (0.0, 10.0), "settle_s": (0.0, 10.0),
                  "command_timeout_s": (0.01, 60.0), "gravity_m_s2": (0.1, 100.0),
                  "ball_radius_m": (0.005, 0.2), "ball_mass_kg": (0.001, 10.0),
                  "capture_radius_m": (0.0, 0.5), "capture_speed_m_s": (0.0, 100.0),
                  "grip_force_n": (0.0, 1e6), "hold_s": (0.0, 10.0),
                  "rest_rate_rad_s": (0.0, 10.0), "energy_after_s": (0.0, 10.0)}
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
        if not all(isinstance(o, Sphere) for o in self.obstacles):
            raise ConfigurationError("the cell's obstacles must be Sphere instances")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))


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
    #: Whether the tracker names its balls (a tracker without ids sends "").
    named: bool = True

    @property
    def target_id(self) -> str:
        """The tracker's id of the ball (``child_frame_id``; "" for a tracker without ids)."""
        return f"throw{self.throw}" if self.named else ""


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
    #: Held: the gripper closed (``capture_s`` after the release, at ``capture_speed_m_s``
    #: relative) and still held the ball ``hold_s`` later, the arm at rest. ``grip`` says
    #: why not, when not.
    held: bool = False
    capture_s: float | None = None
    capture_speed_m_s: float = math.nan
    grip: str = ""
    #: The end effector's speed relative to the ball (m/s) where it came nearest the ball's
    #: centre (the capture, if any): what a gripper there had to take.
    relative_speed_m_s: float = math.nan
    #: The cost of the torques from the release to energy_after_s after the ball was met.
    energy_j: float = math.nan
    #: The least clearance (m) of any link from any sphere over the whole throw, and whether
    #: a link entered one.
    min_clearance_m: float = math.inf
    collision: bool = False

    def as_dict(self) -> dict:
        def finite(v):
            return float(v) if v is not None and math.isfinite(v) else None
        return {"throw": self.throw, "kind": self.kind, "catchable": self.catchable,
                "caught": self.caught, "miss_m": self.miss_m, "closest_s": self.closest_s,
                "catch_s": self.catch_s, "release_s": self.release_s,
                "commands": self.commands,
                "release_position_m": list(self.release_position_m),
                "release_velocity_m_s": list(self.release_velocity_m_s),
                "cost": self.cost, "held": self.held, "capture_s": self.capture_s,
                "capture_speed_m_s": finite(self.capture_speed_m_s), "grip": self.grip,
                "relative_speed_m_s": finite(self.relative_speed_m_s),
                "energy_j": finite(self.energy_j),
                "min_clearance_m": finite(self.min_clearance_m), "collision": self.collision}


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
    """The arm in MuJoCo: torques held between steps, state in the planner's terms.

    ``ball`` (radius m, mass kg): a free ball with contacts, a gripper, and ``spheres``
    (:class:`~dcnlp_planner.core.problem.Sphere`) in the cell; None: the arm alone, no
    contacts.
    """

    def __init__(self, params: ArmParameters | None = None, gravity_m_s2: float = 9.81,
                 timestep_s: float = 0.001, ball: tuple[float, float] | None = None,
                 spheres: tuple = ()) -> None:
        self.model = mujoco.MjModel.from_xml_string(mjcf(
            params, gravity_m_s2, timestep_s, ball,
            [(s.center_m, s.radius_m) for s in spheres]))
        self.data = mujoco.MjData(self.model)
        self.timestep_s = timestep_s
        self.spheres = tuple(spheres)
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        self.physical = ball is not None
        if self.physical:
            self._ball = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "ball")
            self._link3 = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "link3")
            self._bodies = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
                            for name in ("link2", "link3")]
            self._centres = np.array([s.center_m for s in spheres], dtype=float).reshape(-1, 3)
            self._radii = np.array([s.radius_m for s in spheres], dtype=float)
        self._twist = np.zeros(6)

    def reset(self, q, qd=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Put the arm at ``q`` (rad) moving at ``qd`` (rad/s); return the torque that holds it.

        The ball, if any, is parked far away and let go of.
        """
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:3] = q
        self.data.qvel[:3] = qd
        if self.physical:
            self.park_ball()
        mujoco.mj_forward(self.model, self.data)
        return self.data.qfrc_bias[:3].copy()

    def hold(self, torque_nm) -> None:
        """Apply ``torque_nm`` from the next step on."""
        self.data.ctrl[:] = torque_nm

    def step(self) -> None:
        mujoco.mj_step(self.model, self.data)
        mujoco.mj_kinematics(self.model, self.data)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[:3].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel[:3].copy()

    @property
    def torque(self) -> np.ndarray:
        return self.data.ctrl.copy()

    def end_effector(self) -> np.ndarray:
        """End-effector position (m, base frame) of the current state."""
        return self.data.site_xpos[self._site].copy()

    def end_effector_velocity(self) -> np.ndarray:
        """End-effector velocity (m/s, base frame) of the current state."""
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._site,
                                 self._twist, 0)
        return self._twist[3:].copy()

    # -- the ball and the gripper ----------------------------------------------------------

    def park_ball(self) -> None:
        """Hold the ball far from everything, at rest (before its release)."""
        self.data.qpos[3:6] = (0.0, 0.0, 10.0)
        self.data.qpos[6:10] = (1.0, 0.0, 0.0, 0.0)
        self.data.qvel[3:9] = 0.0
        self.data.eq_active[0] = 0

    def throw_ball(self, position_m, velocity_m_s) -> None:
        """Put the ball at ``position_m`` moving at ``velocity_m_s``: its release."""
        self.data.qpos[3:6] = position_m
        self.data.qpos[6:10] = (1.0, 0.0, 0.0, 0.0)
        self.data.qvel[3:6] = velocity_m_s
        self.data.qvel[6:9] = 0.0
        mujoco.mj_kinematics(self.model, self.data)

    @property
    def ball_position(self) -> np.ndarray:
        return self.data.qpos[3:6].copy()

    @property
    def ball_velocity(self) -> np.ndarray:
        return self.data.qvel[3:6].copy()

    @property
    def gripped(self) -> bool:
        return self.physical and bool(self.data.eq_active[0])

    def grip(self) -> None:
        """Close the gripper: weld the ball to link 3 where it is now."""
        d = self.data
        rot = d.xmat[self._link3].reshape(3, 3)
        rel_pos = rot.T @ (d.xpos[self._ball] - d.xpos[self._link3])
        inverse, rel_quat = np.zeros(4), np.zeros(4)
        mujoco.mju_negQuat(inverse, d.xquat[self._link3])
        mujoco.mju_mulQuat(rel_quat, inverse, d.xquat[self._ball])
        self.model.eq_data[0][3:6] = rel_pos
        self.model.eq_data[0][6:10] = rel_quat
        d.eq_active[0] = 1

    def let_go(self) -> None:
        self.data.eq_active[0] = 0

    def grip_force(self) -> float:
        """Return the force (N) the gripper's weld carries now (0 when open)."""
        if not self.gripped:
            return 0.0
        d = self.data
        rows = np.flatnonzero((d.efc_type[:d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
                              & (d.efc_id[:d.nefc] == 0))
        return float(np.linalg.norm(d.efc_force[rows[:3]])) if rows.size >= 3 else 0.0

    def ball_touches(self) -> list[str]:
        """Return the names of the bodies the ball touches now (links, "world" for a sphere)."""
        d, m = self.data, self.model
        names = []
        for i in range(d.ncon):
            c = d.contact[i]
            bodies = (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2])
            if self._ball in bodies:
                other = bodies[1] if bodies[0] == self._ball else bodies[0]
                names.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, other) or "world")
        return sorted(set(names))

    def link_clearance(self) -> float:
        """Return the least distance (m) of the links from the spheres' surfaces now."""
        if not self.spheres:
            return math.inf
        chain = np.vstack([np.zeros(3), self.data.xpos[self._bodies[0]],
                           self.data.xpos[self._bodies[1]], self.data.site_xpos[self._site]])
        a, seg = chain[:-1], chain[1:] - chain[:-1]
        rel = self._centres[None, :, :] - a[:, None, :]                        # (3, S, 3)
        share = np.clip(np.einsum("lsj,lj->ls", rel, seg)
                        / np.maximum(np.einsum("lj,lj->l", seg, seg), 1e-300)[:, None],
                        0.0, 1.0)
        nearest = a[:, None, :] + share[..., None] * seg[:, None, :]
        dist = np.linalg.norm(nearest - self._centres[None], axis=-1) - self._radii[None]
        return float(dist.min())


@dataclass
class _Flight:
    index: int
    throw: Throw
    reset_s: float
    release_s: float
    end_s: float
    #: The tracker's draws for each of its samples: position noise, velocity noise and the
    #: glitch's offset (m), drawn when the flight is planned, applied to the ball as seen.
    noise: list
    estimates: list[Estimate] = field(default_factory=list)
    next_sample: int = 0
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
    energy: float = 0.0
    ball_miss_m: float = math.inf
    relative_m_s: float = math.nan
    capture_s: float | None = None
    capture_speed_m_s: float = math.nan
    grip: str = ""
    held: bool | None = None
    clearance_m: float = math.inf

    @property
    def met_s(self) -> float | None:
        """When (s after the release) the ball was met: its capture, else the catch."""
        return self.capture_s if self.capture_s is not None else self.catch_s


class CellRun:
    """Throws ``throws`` one after another from ``start_s`` (cell clock, s) on."""

    def __init__(self, throws: list[Throw], settings: CellSettings | None = None,
                 seed: int = 0, params: ArmParameters | None = None, start_s: float = 0.0,
                 keep_paths: bool = False) -> None:
        self.settings = settings or CellSettings()
        cfg = self.settings
        self.throws = list(throws)
        self.sim = ArmSimulator(params, cfg.gravity_m_s2, 1.0 / cfg.physics_rate_hz,
                                (cfg.ball_radius_m, cfg.ball_mass_kg), cfg.obstacles)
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
        self._next_js_s = start_s + 1.0 / cfg.joint_state_rate_hz
        self._flight = self._plan_flight(0, start_s) if self.throws else None
        self.sim.hold(self.sim.reset(cfg.home_position))

    @property
    def done(self) -> bool:
        return self._flight is None

    def _plan_flight(self, index: int, reset_s: float) -> _Flight:
        cfg, throw = self.settings, self.throws[index]
        release_s = reset_s + cfg.lead_s
        flight = throw.flight_s(cfg.gravity_m_s2)
        sigma_v = VELOCITY_NOISE_PER_S * cfg.noise_m
        period = 1.0 / cfg.tracker_rate_hz
        # Drawn now, in the order the cell always drew them, so that a seed gives the same
        # noise whatever happens to the ball; the ball itself is seen when it gets there.
        noise = []
        for _ in range(int((flight + cfg.hold_s) / period) + 1):
            pos = self._rng.normal(0.0, cfg.noise_m, 3)
            vel = self._rng.normal(0.0, sigma_v, 3)
            moved, _ = glitched(np.zeros(3), cfg.outlier_rate, self._glitches)
            noise.append((pos, vel, moved))
        return _Flight(index, throw, reset_s, release_s, release_s + flight, noise)

    def next_event_s(self) -> float:
        """When (s) something is next due: a joint-state sample or an estimate."""
        due = self._next_js_s
        f = self._flight
        if f is not None and f.released:
            if f.next_estimate < len(f.estimates):
                due = min(due, f.estimates[f.next_estimate].publish_s)
            elif f.next_sample < len(f.noise):
                due = min(due, f.release_s + f.next_sample / self.settings.tracker_rate_hz
                          + self.settings.latency_s)
        elif f is not None:
            due = min(due, f.release_s + self.settings.latency_s)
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
                   and f.estimates[f.next_estimate].publish_s <= now_s):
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
            ball = f.throw.release.advanced(t - f.release_s, cfg.gravity_m_s2)
            self.sim.throw_ball(ball.position_m, ball.velocity_m_s)
        over = f.end_s if f.met_s is None else f.release_s + f.met_s + cfg.hold_s + 0.05
        if f.released and t >= over:
            self._end_flight(f, over, out)

    def _end_flight(self, f: _Flight, over: float, out: dict) -> None:
        cfg = self.settings
        if f.capture_s is None:
            grip = f.grip or "the ball never came within capture_radius_m of the catcher"
        elif f.held:
            grip = ""
        else:
            grip = f.grip or "the arm was not at rest when the ball was still held"
        result = ThrowResult(
            f.index, f.throw.kind, f.throw.catchable, f.catch_s is not None,
            float(f.miss_m), f.closest_s, f.catch_s, f.release_s, f.commands,
            f.throw.release.position_m, f.throw.release.velocity_m_s,
            f.cost if f.catch_s is not None else f.cost_at_closest,
            held=bool(f.held), capture_s=f.capture_s, capture_speed_m_s=f.capture_speed_m_s,
            grip=grip, relative_speed_m_s=f.relative_m_s, energy_j=f.energy,
            min_clearance_m=f.clearance_m, collision=f.clearance_m < 0.0)
        self.results.append(result)
        out["results"].append(result)
        if self.keep_paths:
            self.paths.append({"throw": f.index, "path": np.array(f.path)})
        nxt = f.index + 1
        self._flight = (self._plan_flight(nxt, over + cfg.settle_s)
                        if nxt < len(self.throws) else None)

    def _track(self, f: _Flight, t: float) -> None:
        """Take the tracker's samples of the ball as it is, with their noise, to publish late."""
        cfg = self.settings
        period = 1.0 / cfg.tracker_rate_hz
        sigma_v = VELOCITY_NOISE_PER_S * cfg.noise_m
        while (f.next_sample < len(f.noise)
               and f.release_s + f.next_sample * period <= t + 1e-9):
            pos_noise, vel_noise, moved = f.noise[f.next_sample]
            stamp = f.release_s + f.next_sample * period
            # The ball at the sample's own time: the state stepped to (within a step after
            # it) carried back on its flight; a ball in the gripper moves with the arm.
            back = 0.0 if self.sim.gripped else t - stamp
            g = np.array([0.0, 0.0, -cfg.gravity_m_s2])
            vel_now = self.sim.ball_velocity
            pos = (self.sim.ball_position - vel_now * back + 0.5 * g * back * back
                   + pos_noise + moved)
            vel = vel_now - g * back + vel_noise
            f.estimates.append(Estimate(f.index, stamp, stamp + cfg.latency_s,
                                        tuple(float(v) for v in pos),
                                        tuple(float(v) for v in vel), cfg.noise_m, sigma_v,
                                        cfg.tracker_ids))
            f.next_sample += 1

    def _score(self, t: float) -> None:
        f, cfg = self._flight, self.settings
        if f is None or not f.released or t < f.release_s:
            return
        rel = t - f.release_s
        self._track(f, t)
        ball = f.throw.release.position_at(rel, cfg.gravity_m_s2)
        ee = self.sim.end_effector()
        dist = float(np.linalg.norm(ee - ball))
        torque = self.sim.torque
        work = 0.5 * self.sim.timestep_s * float(torque @ torque)
        if f.catch_s is None:
            f.cost += work
        met = f.met_s if f.met_s is not None else (f.closest_s if f.miss_m < math.inf else None)
        if met is None or rel <= met + cfg.energy_after_s:
            f.energy += work
        if dist < f.miss_m:
            f.miss_m, f.closest_s, f.cost_at_closest = dist, rel, f.cost
        if f.catch_s is None and dist <= cfg.catch_radius_m:
            f.catch_s = rel
        self._grip(f, rel, ee)
        f.clearance_m = min(f.clearance_m, self.sim.link_clearance())
        if self.keep_paths:
            f.path.append((rel, *ball, *ee, *self.sim.q, *self.sim.qd,
                           *self.sim.ball_position, f.relative_m_s))

    def _grip(self, f: _Flight, rel: float, ee: np.ndarray) -> None:
        """Close the catcher on a slow ball at the end effector; let go of a pulling one."""
        cfg, sim = self.settings, self.sim
        if f.capture_s is None:
            gap = float(np.linalg.norm(sim.ball_position - ee))
            speed = float(np.linalg.norm(sim.ball_velocity - sim.end_effector_velocity()))
            if gap < f.ball_miss_m:
                f.ball_miss_m, f.relative_m_s = gap, speed
            touched = [n for n in sim.ball_touches() if n.startswith("link")]
            if touched and not f.grip:
                f.grip = (f"the ball hit {', '.join(touched)} {rel:.3f} s after the release, "
                          f"before any capture")
            if gap <= cfg.capture_radius_m:
                if speed <= cfg.capture_speed_m_s:
                    sim.grip()
                    f.capture_s, f.capture_speed_m_s, f.relative_m_s = rel, speed, speed
                elif not f.grip:
                    f.grip = (f"the ball came at {speed:.2f} m/s relative, more than "
                              f"capture_speed_m_s = {cfg.capture_speed_m_s:g}: not closed")
            return
        if sim.gripped:
            force = sim.grip_force()
            if force > cfg.grip_force_n:
                touched = sim.ball_touches()
                sim.let_go()
                f.grip = (f"it slipped {rel - f.capture_s:.3f} s after the capture, pulled "
                          f"with {force:.1f} N (more than grip_force_n = {cfg.grip_force_n:g})"
                          + (f", pressed against {', '.join(touched)}" if touched else ""))
        if f.held is None and rel >= f.capture_s + cfg.hold_s:
            rate = float(np.max(np.abs(sim.qd)))
            f.held = sim.gripped and rate < cfg.rest_rate_rad_s
            if sim.gripped and not f.held:
                f.grip = (f"the arm still moved at {rate:.3f} rad/s {cfg.hold_s:g} s after "
                          f"the capture (more than rest_rate_rad_s = {cfg.rest_rate_rad_s:g})")
