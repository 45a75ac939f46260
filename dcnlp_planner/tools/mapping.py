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

"""``dcnlp map``: where, when and at what cost the arm catches, computed on Dask.

The grid (:class:`MapGrid`) is release positions on a box of x, y and z values times a set
of release velocities; the arm's start state, the obstacles and gravity are fixed per map.
Grid points are ordered velocity, z, y, x (x fastest), and a *batch* is one line of x values:
its points are solved in order, each from the previous one's optimum (primal-dual) and by
the global strategy (:mod:`dcnlp_planner.core.strategy`: every catch posture), and the
lower J is kept. A batch's result depends only on the batch, so a
map is the same whether it is computed serially, on a LocalCluster of any size, or on a
remote Dask cluster (test_map.py checks it).

Finished batches go to ``<out>.partial/`` as they come; an interrupted map computed again
with the same grid and planner resumes from them. The finished map is one ``.npz`` file
(:mod:`dcnlp_planner.core.library`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
import functools
import hashlib
import json
import logging
import math
import os
from pathlib import Path
import shutil
import sys
import time
from typing import Callable, Sequence

import numpy as np

from dcnlp_planner.core.library import FORMAT_VERSION, STATUSES, write_map
from dcnlp_planner.core.model import ArmModel, ArmParameters, STANDARD_GRAVITY_M_S2
from dcnlp_planner.core.solver import InterceptPlanner, rank
from dcnlp_planner.core.strategy import screening_planner, solve_global
from dcnlp_planner.core.problem import (arm_clearances, DEFAULT_CLEARANCE_M, InterceptRequest,
                                        PlannerConfig, reach_window, Sphere, TargetRelease)
from dcnlp_planner.errors import (ConfigurationError, MapFileError, ObstacleConflictError,
                                  UnreachableTargetError)

LOG = logging.getLogger(__name__)


def _axis(start: float, stop: float, count: int) -> tuple[float, ...]:
    return tuple(round(float(v), 9) for v in np.linspace(start, stop, count))


#: Release velocities of the default and quick maps (m/s): at rest (the paper's drop), a
#: toss straight up, a lob toward the arm, a lob across it, and a throw down.
THROW_VELOCITIES_M_S = ((0.0, 0.0, 0.0), (0.0, 0.0, 2.0), (-1.0, 0.0, 1.5), (0.0, -1.0, 1.5),
                        (0.0, 0.0, -1.5))


@dataclass(frozen=True)
class MapGrid:
    """Release states to map: positions x_m * y_m * z_m (m, base frame) times velocities."""

    x_m: tuple[float, ...]
    y_m: tuple[float, ...]
    z_m: tuple[float, ...]
    velocities_m_s: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)
    start_state: tuple[float, ...] = (0.0,) * 6
    obstacles: tuple[Sphere, ...] = ()
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.ndim != 1 or values.size < 1 or not np.all(np.isfinite(values)) or (
                    values.size > 1 and np.any(np.diff(values) <= 0)):
                raise ConfigurationError(f"grid axis {name} must be finite increasing values, "
                                         f"got {getattr(self, name)!r}")
        v = np.asarray(self.velocities_m_s, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
            raise ConfigurationError("grid velocities must be finite (vx, vy, vz) triples, got "
                                     f"{self.velocities_m_s!r}")

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Axis lengths in storage order: velocities, z, y, x."""
        return (len(self.velocities_m_s), len(self.z_m), len(self.y_m), len(self.x_m))

    @property
    def size(self) -> int:
        """Number of grid points."""
        return int(np.prod(self.shape))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Release positions and velocities (N x 3 each) in grid order."""
        v, z, y, x = np.meshgrid(np.arange(len(self.velocities_m_s)), self.z_m, self.y_m,
                                 self.x_m, indexing="ij")
        positions = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
        velocities = np.asarray(self.velocities_m_s, dtype=float)[v.ravel()]
        return positions, velocities

    def batches(self) -> list[range]:
        """Index ranges of the x lines, the units of work."""
        nx = len(self.x_m)
        return [range(k, k + nx) for k in range(0, self.size, nx)]

    def request(self, position, velocity) -> InterceptRequest:
        """Return the request of one grid point."""
        return InterceptRequest(TargetRelease(tuple(position), tuple(velocity)), self.obstacles,
                                self.start_state, self.gravity_m_s2)

    def to_dict(self) -> dict:
        """JSON-able description (the file's ``description`` and the resume key)."""
        doc = asdict(self)
        doc["obstacles"] = [[*o.center_m, o.radius_m] for o in self.obstacles]
        return doc


#: The default map: 9 x 11 x 4 positions, 0.2 m apart in x and y, 0.4 m in z, in front of
#: the arm and across it, times the five THROW_VELOCITIES_M_S: 1,980 points.
DEFAULT_GRID = MapGrid(x_m=_axis(0.4, 2.0, 9), y_m=_axis(-1.0, 1.0, 11),
                       z_m=_axis(-0.4, 0.8, 4), velocities_m_s=THROW_VELOCITIES_M_S)
#: ``--quick``: 4 x 4 x 3 positions (0.4 m apart) at rest and tossed up: 96 points.
QUICK_GRID = MapGrid(x_m=_axis(0.6, 1.8, 4), y_m=_axis(-0.6, 0.6, 4), z_m=_axis(-0.4, 0.4, 3),
                     velocities_m_s=THROW_VELOCITIES_M_S[:2])

#: The planner a map is computed with: the CLI's ``solve`` structure (n = 100, one obstacle
#: slot, soft catches, the node's clearance). Its solves stop on their iteration cap (500),
#: not on CPU time: a CPU-time cap made one of 1,980 points "infeasible" on a loaded
#: machine and "catchable" on an idle one
#: (4.4 s against 4.8 s), and a map must not depend on the load. 60 s is a safety net only.
MAP_CONFIG = PlannerConfig(max_obstacles=1, max_cpu_time_s=60.0, terminal="soft",
                           clearance_m=DEFAULT_CLEARANCE_M)


@dataclass(frozen=True)
class MapSpec:
    """Everything a worker needs to solve a batch: the grid, the planner and the arm."""

    grid: MapGrid
    config: PlannerConfig = MAP_CONFIG
    arm: ArmParameters = field(default_factory=ArmParameters)

    def description(self) -> dict:
        """Return the map file's description: planner settings, arm and grid."""
        cfg = asdict(self.config)
        cfg["ipopt_options"] = [list(kv) for kv in self.config.ipopt_options]
        return {"planner": cfg, "arm": asdict(self.arm), "grid": self.grid.to_dict(),
                "batch": "x lines; each point warm from its predecessor and by the global "
                         "strategy (every catch posture, ranked at n = 30), lower J kept"}

    def digest(self) -> str:
        """Key of an unfinished map's parts: they resume only the same spec."""
        doc = {"format_version": FORMAT_VERSION, **self.description()}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]


@functools.lru_cache(maxsize=2)
def _planner(config: PlannerConfig, arm: ArmParameters):
    # One planner per worker process and structure: building it costs 1-15 s, a solve 0.1 s.
    return InterceptPlanner(config, ArmModel(arm))


@functools.lru_cache(maxsize=2)
def _screen(config: PlannerConfig, arm: ArmParameters):
    return screening_planner(_planner(config, arm))


def _empty_rows(count: int, n_w: int, n_g: int) -> dict:
    nan = np.full(count, math.nan)
    return {"release_position_m": np.zeros((count, 3)),
            "release_velocity_m_s": np.zeros((count, 3)),
            "status": np.full(count, "infeasible", dtype="<U12"),
            "catchable": np.zeros(count, dtype=bool), "cost": nan.copy(), "tf_s": nan.copy(),
            "catch_point_m": np.full((count, 3), math.nan), "peak_torque_nm": nan.copy(),
            "peak_rate_rad_s": nan.copy(), "intercept_error_m": nan.copy(),
            "solve_time_s": np.zeros(count), "iterations": np.zeros(count, dtype=np.int64),
            "w": np.zeros((count, n_w)), "lam_w": np.zeros((count, n_w)),
            "lam_g": np.zeros((count, n_g)), "tf_bounds_s": np.full((count, 2), math.nan)}


def _unreachable_status(model: ArmModel, config: PlannerConfig, request: InterceptRequest) -> str:
    try:
        reach_window(model, request.release, request.gravity_m_s2, 0.0, config.tf_max_s)
    except UnreachableTargetError:
        return "out_of_reach"
    return "too_late"


def solve_batch(spec: MapSpec, indices: Sequence[int]) -> dict:
    """Solve the grid points ``indices`` (one x line) in order; return their rows.

    Deterministic: the planner's own warm start is never used, only the batch's own chain,
    so the rows do not depend on which worker ran the batch or what it ran before.
    """
    planner = _planner(spec.config, spec.arm)
    screen = _screen(spec.config, spec.arm)
    positions, velocities = spec.grid.arrays()
    indices = list(indices)
    rows = _empty_rows(len(indices), planner.nlp.n_w, planner.nlp.n_g)
    previous = None
    for k, i in enumerate(indices):
        rows["release_position_m"][k] = positions[i]
        rows["release_velocity_m_s"][k] = velocities[i]
        request = spec.grid.request(positions[i], velocities[i])
        began = time.perf_counter()
        try:
            # Every catch posture, not only the cold guess's own: a map row is what the
            # node starts from, and the nearer posture missed the cheapest catch by up to
            # 22x in J on random drops (core.strategy). No budget: a map must not depend
            # on the machine's load. With a neighbour's plan to continue from, the plain
            # cold guess at full n is skipped: ten default-grid batches took 39.9 s
            # without it and 47.9 s with it, to the same J.
            candidates = [solve_global(planner, request, math.inf, screen,
                                       plain=previous is None).best]
            if previous is not None:
                candidates.append(planner.solve(request, initial=previous.warm_start,
                                                fallback=False, library=False))
        except UnreachableTargetError:
            rows["status"][k] = _unreachable_status(planner.model, spec.config, request)
            previous = None
            continue
        except ObstacleConflictError:
            previous = None
            continue
        # Solved before inaccurate before failed, then the lower J; ties keep the cold one.
        sol = min(candidates, key=lambda s: (rank(s), s.cost))
        rows["solve_time_s"][k] = time.perf_counter() - began
        rows["iterations"][k] = sum(c.iterations for c in candidates)
        previous = sol if sol.succeeded else None
        if sol.status == "inaccurate":
            rows["status"][k] = "inaccurate"
        if not sol.succeeded:
            continue
        rows["status"][k] = "catchable"
        rows["catchable"][k] = True
        rows["cost"][k], rows["tf_s"][k] = sol.cost, sol.tf_s
        rows["catch_point_m"][k] = sol.intercept_point_m
        rows["peak_torque_nm"][k] = float(np.max(np.abs(sol.tau)))
        rows["peak_rate_rad_s"][k] = float(np.max(np.abs(sol.qd)))
        rows["intercept_error_m"][k] = sol.intercept_error_m
        point = sol.warm_start
        rows["w"][k], rows["lam_w"][k], rows["lam_g"][k] = point.w, point.lam_w, point.lam_g
        rows["tf_bounds_s"][k] = point.tf_bounds
    return rows


class Progress:
    """A progress bar on stderr: points done, points per second, time left."""

    def __init__(self, total: int, done: int = 0, stream=None, width: int = 30) -> None:
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.began = time.perf_counter()
        self._last_line = 0.0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def advance(self, points: int) -> None:
        """Count ``points`` more as done and redraw (on a terminal) or log every 10 s."""
        self.done += points
        now = time.perf_counter()
        if not self.tty and self.done < self.total and now - self._last_line < 10.0:
            return
        self._last_line = now
        rate = (self.done - self.start_done) / max(now - self.began, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        filled = int(self.width * self.done / max(self.total, 1))
        bar = "#" * filled + "." * (self.width - filled)
        eta = f"{left:4.0f} s left" if math.isfinite(left) else "   ? s left"
        line = (f"[{bar}] {self.done}/{self.total} points, {rate:5.1f} points/s, {eta}")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if self.done >= self.total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


@dataclass(frozen=True)
class MapRun:
    """What a map computation did (``dcnlp map --json``)."""

    file: str
    points: int
    catchable: int
    statuses: dict
    seconds: float
    points_per_s: float
    solved_now: int
    resumed: int
    workers: int
    engine: str
    structure_hash: str

    def to_dict(self) -> dict:
        """Return the JSON contract: points, catchable, seconds, points_per_s, file, more."""
        return asdict(self)


def _parts_dir(out: Path) -> Path:
    return out.with_name(out.name + ".partial")


def _save_part(parts: Path, number: int, rows: dict) -> None:
    tmp = parts / f"batch_{number:06d}.tmp.npz"
    np.savez(tmp, **rows)
    # Atomic: an interruption leaves a whole batch file or none.
    os.replace(tmp, parts / f"batch_{number:06d}.npz")


def _load_parts(parts: Path, batches: list[range]) -> dict[int, dict]:
    done = {}
    for number in range(len(batches)):
        path = parts / f"batch_{number:06d}.npz"
        if not path.is_file():
            continue
        try:
            with np.load(path, allow_pickle=False) as npz:
                rows = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, EOFError) as err:
            LOG.warning("unreadable part %s (%s): solving that batch again", path, err)
            continue
        if rows.get("status") is not None and rows["status"].shape == (len(batches[number]),):
            done[number] = rows
    return done


def _open_parts(out: Path, spec: MapSpec, structure_hash: str) -> Path:
    parts = _parts_dir(out)
    manifest = {"digest": spec.digest(), "structure_hash": structure_hash}
    try:
        if parts.is_dir():
            try:
                found = json.loads((parts / "manifest.json").read_text())
            except (OSError, ValueError):
                found = None
            if found != manifest:
                raise MapFileError(
                    f"{parts} holds an unfinished map of another grid or planner: remove it, or "
                    "use another --out")
        else:
            parts.mkdir(parents=True)
            (parts / "manifest.json").write_text(json.dumps(manifest))
    except OSError as err:
        raise MapFileError(f"cannot write next to {out}: {err.strerror or err}") from err
    return parts


def _client(workers: int, scheduler: str | None):
    """Connect a Dask client to the cluster at ``scheduler``, else to a new LocalCluster."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as err:  # pragma: no cover - dask is a dependency
        raise ConfigurationError("dcnlp map needs dask.distributed: pip install "
                                 "'dask[distributed]'") from err
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError, ValueError, TypeError) as err:
            raise ConfigurationError(f"cannot reach the Dask scheduler at {scheduler!r} "
                                     f"({type(err).__name__}: {err}): start it, or drop "
                                     "--scheduler to use a local cluster") from err
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _check_start(planner: InterceptPlanner, spec: MapSpec) -> None:
    """Refuse at once a map whose every point would be refused for its obstacles."""
    grid = spec.grid
    clear = arm_clearances(planner.model, np.asarray(grid.start_state)[0::2], grid.obstacles,
                           spec.config.collision)
    bad = np.flatnonzero(clear < spec.config.clearance_m)
    if bad.size:
        o = grid.obstacles[bad[0]]
        raise ObstacleConflictError(
            f"obstacle {bad[0]} (centre {o.center_m} m, radius {o.radius_m:g} m) contains the "
            "arm's start configuration: no grid point could be caught; move or shrink it")
    if len(grid.obstacles) > spec.config.max_obstacles:
        raise ConfigurationError(f"{len(grid.obstacles)} obstacles exceed the "
                                 f"{spec.config.max_obstacles} slots of the map's NLP")


def compute_map(spec: MapSpec, out: str | Path, *, workers: int = 0,
                scheduler: str | None = None,
                progress: Callable[[int], None] | None = None,
                on_batch: Callable[[int], None] | None = None) -> MapRun:
    """Compute (or resume) the map of ``spec`` into ``out``.

    ``workers = 0`` without ``scheduler`` solves in this process; otherwise on a LocalCluster
    of ``workers`` processes or the Dask cluster at ``scheduler``. ``progress(points)`` is
    called as batches finish; ``on_batch(number)`` after each is saved (tests interrupt there).
    """
    out = Path(out)
    began = time.perf_counter()
    client = cluster = None
    if workers > 0 or scheduler:
        # First, so that a scheduler that does not answer is said before minutes of work.
        client, cluster = _client(workers, scheduler)
    try:
        # Built here first, so the workers find its compiled derivatives in the cache.
        planner = _planner(spec.config, spec.arm)
        _check_start(planner, spec)
        structure = planner.nlp.structure_hash
        batches = spec.grid.batches()
        parts = _open_parts(out, spec, structure)
        done = _load_parts(parts, batches)
        resumed = sum(len(batches[b]) for b in done)
        todo = [b for b in range(len(batches)) if b not in done]
        if resumed:
            LOG.info("resuming %s: %d of %d points already done", out, resumed, spec.grid.size)

        def finished(number: int, rows: dict) -> None:
            _save_part(parts, number, rows)
            done[number] = rows
            if progress is not None:
                progress(len(batches[number]))
            if on_batch is not None:
                on_batch(number)

        engine = "serial"
        if client is not None:
            engine = "dask " + (scheduler or f"LocalCluster({workers})")
            from distributed import as_completed
            remote = client.scatter(spec, broadcast=True)
            futures = {client.submit(solve_batch, remote, batches[b], pure=False): b
                       for b in todo}
            for future in as_completed(futures):
                finished(futures[future], future.result())
        else:
            for b in todo:
                finished(b, solve_batch(spec, batches[b]))
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    rows = {k: np.concatenate([done[b][k] for b in range(len(batches))])
            for k in done[0]}
    write_map(out, structure, spec.description(), rows, spec.grid.start_state,
              [[*o.center_m, o.radius_m] for o in spec.grid.obstacles], spec.grid.gravity_m_s2)
    shutil.rmtree(parts, ignore_errors=True)
    seconds = time.perf_counter() - began
    solved_now = spec.grid.size - resumed
    counts = {s: int(np.sum(rows["status"] == s)) for s in STATUSES}
    return MapRun(file=str(out), points=spec.grid.size, catchable=counts["catchable"],
                  statuses=counts, seconds=seconds,
                  points_per_s=solved_now / seconds if seconds > 0 else 0.0,
                  solved_now=solved_now, resumed=resumed,
                  workers=workers if (workers or scheduler) else 0, engine=engine,
                  structure_hash=structure)


def spec_from(quick: bool, segments: int | None = None,
              obstacles: Sequence[Sphere] = (), start_state: Sequence[float] | None = None,
              max_obstacles: int | None = None,
              velocities: Sequence[Sequence[float]] | None = None,
              axes: dict | None = None, clearance_m: float = DEFAULT_CLEARANCE_M,
              terminal: str = "soft") -> MapSpec:
    """Return the spec of ``dcnlp map``'s options.

    ``axes`` maps "x", "y", "z" to (start, stop, count) and replaces that axis of the grid;
    ``velocities`` replaces its set of release velocities; ``clearance_m`` is the margin
    its plans keep from every sphere (a node's library needs the node's ``clearance_m``);
    ``terminal`` what its catches meet ("soft": the ball's position and velocity, the
    node's default; "intercept": its position).
    """
    grid = QUICK_GRID if quick else DEFAULT_GRID
    changes = {f"{k}_m": _axis(*v) for k, v in (axes or {}).items()}
    if velocities:
        changes["velocities_m_s"] = tuple(tuple(float(c) for c in v) for v in velocities)
    grid = replace(grid, obstacles=tuple(obstacles), **changes,
                   start_state=tuple(start_state) if start_state is not None else grid.start_state)
    config = replace(MAP_CONFIG, clearance_m=clearance_m, terminal=terminal)
    if segments is not None:
        config = replace(config, segments=segments)
    slots = max(1, len(obstacles)) if max_obstacles is None else max_obstacles
    if slots < len(obstacles):
        raise ConfigurationError(f"{len(obstacles)} obstacles need --max-obstacles "
                                 f"{len(obstacles)} or more, got {slots}")
    return MapSpec(grid=grid, config=replace(config, max_obstacles=slots))
