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

"""Catchability maps on disk, and the solution library that warm-starts cold requests.

A map file is a NumPy ``.npz`` archive (``numpy.load(path)`` reads it without this package;
numpy is already a dependency, and every array is rectangular, so nothing needs pyarrow).
One row per grid point, in grid order:

=====================  ==========  =========================================================
array                  shape       meaning
=====================  ==========  =========================================================
``format``             ()          ``"dcnlp-map"``
``format_version``     ()          :data:`FORMAT_VERSION`
``structure_hash``     ()          :attr:`InterceptNlp.structure_hash` of the NLP it solved
``description``        ()          JSON: planner settings, arm, grid axes (for people)
``release_position_m`` N x 3       ball position at release, base frame
``release_velocity_m_s`` N x 3     ball velocity at release
``status``             N           :data:`STATUSES`
``catchable``          N           status == "catchable"
``cost``               N           J (N^2 m^2 s); NaN where not catchable, as below
``tf_s``               N           catch time after release
``catch_point_m``      N x 3       ball (and end effector) at the catch
``peak_torque_nm``     N           largest |tau| of any joint
``peak_rate_rad_s``    N           largest |dq/dt| of any joint
``intercept_error_m``  N           open-loop miss of the plan
``solve_time_s``       N           wall time of the solve; ``iterations`` N, its iterations
``w``, ``lam_w``       N x n_w     the primal-dual point (zeros where not catchable)
``lam_g``              N x n_g
``tf_bounds_s``        N x 2       reach window the solve used
``start_state``        6           the arm's start, paper order (rad, rad/s), for every row
``obstacles``          K x 4       spheres (centre m, radius m), for every row
``gravity_m_s2``       ()
=====================  ==========  =========================================================

The library (:class:`SolutionLibrary`) applies to a request with the map's start state,
obstacles and gravity. It picks the catchable row whose ball passes nearest the request's
ball at that row's catch time, ``|dp + dv t_f| + TAU_S |dv|``, and gives its primal-dual
point when that distance is at most ``max_distance_m``.

A map without spheres (the shipped one) applies to requests with spheres too: a cell's
static spheres are its own, and most mapped plans clear a sphere off to one side. Those
spheres are :meth:`SolutionLibrary.extra_spheres`, and the caller says which rows clear
them (``clear``, the planner's check on each row's path); only those are candidates.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
from pathlib import Path
import zipfile

import numpy as np

from dcnlp_planner.core.nlp import InterceptNlp, WarmStart
from dcnlp_planner.core.problem import InterceptRequest, Sphere, TargetRelease
from dcnlp_planner.errors import MapFileError

FORMAT = "dcnlp-map"
FORMAT_VERSION = 1
#: Why a grid point is or is not catchable. ``out_of_reach``: the ball never passes through
#: the reach within the t_f bounds. ``too_late``: it passes through only before tf_min_s.
#: ``infeasible``: the solver found no plan (infeasible, or not converged in its iteration
#: or time limit), or the obstacles wall off every catch. ``inaccurate``: it converged but
#: the open-loop check misses the ball by more than max_intercept_error_m.
STATUSES = ("catchable", "out_of_reach", "too_late", "infeasible", "inaccurate")
#: Weight (s) of a velocity difference in the library's distance: the ball's velocity at the
#: catch matters besides its position, a little.
TAU_S = 0.1
#: Default largest library distance (m). Measured on Case 0: from a solution 0.3 m away IPOPT
#: converges in 8-24 iterations, to the same J as the cold start or a better one.
MAX_DISTANCE_M = 0.3
#: How much farther (m) than the nearest row the library looks for a cheaper alternative.
ALTERNATIVE_M = 0.15
#: A request "has the map's" start state, obstacles and gravity within these (rad, rad/s,
#: m, m/s^2); otherwise the library does not apply. The start's is the default of
#: ``SolutionLibrary(start_tolerance=...)``: a measured arm at rest (joint_states) sits that
#: close to where it was told to be, encoder noise and a held posture's sag included, and a
#: mapped plan from a start that near is still a near start (the solve fixes the real one).
START_TOL = 1e-2
OBSTACLE_TOL_M = 1e-3
GRAVITY_TOL = 1e-6

#: Per-row arrays and their trailing shapes (None: the NLP's n_w or n_g).
ROW_ARRAYS = {
    "release_position_m": (3,), "release_velocity_m_s": (3,), "status": (), "catchable": (),
    "cost": (), "tf_s": (), "catch_point_m": (3,), "peak_torque_nm": (), "peak_rate_rad_s": (),
    "intercept_error_m": (), "solve_time_s": (), "iterations": (), "w": ("n_w",),
    "lam_w": ("n_w",), "lam_g": ("n_g",), "tf_bounds_s": (2,),
}
#: Per-row values that must be finite in a catchable row.
FINITE_WHEN_CATCHABLE = ("cost", "tf_s", "catch_point_m", "peak_torque_nm", "peak_rate_rad_s",
                         "intercept_error_m", "w", "lam_w", "lam_g", "tf_bounds_s")


@dataclass(frozen=True)
class MapData:
    """A loaded, checked map: ``rows`` holds every per-row array (see the module table)."""

    path: str
    structure_hash: str
    description: dict
    rows: dict
    start_state: np.ndarray
    obstacles: np.ndarray
    gravity_m_s2: float

    @property
    def points(self) -> int:
        """Number of grid points."""
        return int(self.rows["status"].shape[0])

    @property
    def catchable(self) -> np.ndarray:
        """Boolean mask of the catchable grid points."""
        return self.rows["catchable"]


def write_map(path: str | Path, structure_hash: str, description: dict, rows: dict,
              start_state, obstacles, gravity_m_s2: float) -> None:
    """Write a map atomically: a reader sees the whole file or the previous one, never half."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    arrays = {"format": np.array(FORMAT), "format_version": np.array(FORMAT_VERSION),
              "structure_hash": np.array(structure_hash),
              "description": np.array(json.dumps(description, sort_keys=True)),
              "start_state": np.asarray(start_state, dtype=float),
              "obstacles": np.asarray(obstacles, dtype=float).reshape(-1, 4),
              "gravity_m_s2": np.array(float(gravity_m_s2))}
    arrays.update({k: np.asarray(rows[k]) for k in ROW_ARRAYS})
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
        tmp.replace(path)
    except OSError as err:
        raise MapFileError(f"cannot write the map {path}: {err.strerror or err}") from err


def read_map(path: str | Path, nlp: InterceptNlp | None = None) -> MapData:
    """Load and check a map file; with ``nlp``, also check that it was made for that NLP.

    Raises :class:`MapFileError`, with one line saying what is wrong, for a missing, truncated
    or foreign file, another format version or NLP structure, and NaN where numbers belong.
    """
    path = Path(path)
    name = str(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError as err:
        raise MapFileError(f"map file {name} does not exist") from err
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise MapFileError(f"{name} is not a readable map file (truncated or not an .npz "
                           f"archive: {err}); compute it again with 'dcnlp map'") from err
    if str(arrays.get("format", "")) != FORMAT:
        raise MapFileError(f"{name} is not a dcnlp map (no format '{FORMAT}')")
    version = int(arrays.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise MapFileError(f"{name} has map format version {version}, this dcnlp_planner reads "
                           f"version {FORMAT_VERSION}: compute it again with 'dcnlp map'")
    missing = [k for k in (*ROW_ARRAYS, "structure_hash", "description", "start_state",
                           "obstacles", "gravity_m_s2") if k not in arrays]
    if missing:
        raise MapFileError(f"{name} lacks the arrays {missing}: it is damaged")
    structure = str(arrays["structure_hash"])
    try:
        description = json.loads(str(arrays["description"]))
    except ValueError as err:
        raise MapFileError(f"{name} has a damaged description: {err}") from err
    rows = {k: arrays[k] for k in ROW_ARRAYS}
    count = rows["status"].shape[0] if rows["status"].ndim == 1 else -1
    sizes = {"n_w": rows["w"].shape[-1], "n_g": rows["lam_g"].shape[-1]}
    for key, tail in ROW_ARRAYS.items():
        want = (count, *(sizes[t] if isinstance(t, str) else t for t in tail))
        if rows[key].shape != want:
            raise MapFileError(f"{name}: array {key} has shape {rows[key].shape}, expected "
                               f"{want}: the file is damaged")
    unknown = sorted(set(rows["status"].tolist()) - set(STATUSES))
    if unknown:
        raise MapFileError(f"{name} holds unknown statuses {unknown}")
    rows["catchable"] = rows["catchable"].astype(bool)
    if np.any(rows["catchable"] != (rows["status"] == "catchable")):
        raise MapFileError(f"{name}: 'catchable' disagrees with 'status': the file is damaged")
    for key in ("release_position_m", "release_velocity_m_s"):
        bad = ~np.all(np.isfinite(rows[key]), axis=1)
        if bad.any():
            raise MapFileError(f"{name}: {key} of grid point {int(np.flatnonzero(bad)[0])} is "
                               "not finite (NaN or infinite): the file is damaged")
    mask = rows["catchable"]
    for key in FINITE_WHEN_CATCHABLE:
        values = rows[key][mask].reshape(int(mask.sum()), -1)
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            point = int(np.flatnonzero(mask)[np.flatnonzero(bad)[0]])
            raise MapFileError(f"{name}: {key} of catchable grid point {point} is not finite "
                               "(NaN or infinite): the file is damaged")
    start = np.asarray(arrays["start_state"], dtype=float)
    obstacles = np.asarray(arrays["obstacles"], dtype=float)
    gravity = float(arrays["gravity_m_s2"])
    if (start.shape != (6,) or obstacles.ndim != 2 or obstacles.shape[1:] != (4,)
            or not (np.all(np.isfinite(start)) and np.all(np.isfinite(obstacles))
                    and math.isfinite(gravity))):
        raise MapFileError(f"{name}: its start state, obstacles or gravity are damaged")
    data = MapData(name, structure, description, rows, start, obstacles, gravity)
    if nlp is not None:
        check_fits(data, nlp)
    return data


def check_fits(data: MapData, nlp: InterceptNlp) -> None:
    """Raise :class:`MapFileError` unless ``data`` was computed for ``nlp``'s layout."""
    if data.structure_hash != nlp.structure_hash:
        made = data.description.get("planner", {})
        mode = made.get("terminal", "intercept")
        if mode != nlp.config.terminal:
            raise MapFileError(
                f"{data.path} holds {mode} catches and this planner makes "
                f"{nlp.config.terminal} ones (catch_mode): compute a map with --catch "
                f"{'soft' if nlp.config.terminal == 'soft' else 'intercept'}")
        raise MapFileError(
            f"{data.path} was computed for another NLP structure (segments "
            f"{made.get('segments')}, scheme {made.get('scheme')}, collision "
            f"{made.get('collision')}, max_obstacles {made.get('max_obstacles')}) than this "
            f"planner's ({nlp.config.segments}, {nlp.config.scheme}, {nlp.config.collision}, "
            f"{nlp.config.max_obstacles}, or another arm): compute a map for it")
    if data.rows["w"].shape[1:] != (nlp.n_w,) or data.rows["lam_g"].shape[1:] != (nlp.n_g,):
        raise MapFileError(f"{data.path}: its stored points do not have this NLP's size "
                           f"({nlp.n_w} variables, {nlp.n_g} constraints): it is damaged")


@dataclass(frozen=True)
class LibraryMatch:
    """The library's start for one request: the nearest row, its distance (m) and its point.

    ``alternative`` is the cheapest row near it (within :data:`ALTERNATIVE_M` farther), when
    that is another row: a plan from the nearest row whose J exceeds ``alternative_cost`` by
    far has likely found another basin than the map's neighbours, and the planner tries the
    alternative too (:data:`dcnlp_planner.core.solver.LIBRARY_RETRY_FACTOR`).
    """

    index: int
    distance_m: float
    start: WarmStart
    alternative: WarmStart | None = None
    alternative_index: int = -1
    alternative_cost: float = math.inf


class SolutionLibrary:
    """Nearest mapped solutions as warm starts for cold requests.

    >>> library = SolutionLibrary.load("map.npz", planner.nlp)
    >>> match = library.lookup(request)          # None when nothing is near
    """

    def __init__(self, data: MapData, max_distance_m: float = MAX_DISTANCE_M,
                 start_tolerance: float = START_TOL) -> None:
        if not (math.isfinite(max_distance_m) and max_distance_m > 0):
            raise MapFileError(f"max_distance_m must be a positive distance, got "
                               f"{max_distance_m!r}")
        if not (math.isfinite(start_tolerance) and start_tolerance >= 0):
            raise MapFileError(f"start_tolerance must be a non-negative angle (rad) and rate "
                               f"(rad/s), got {start_tolerance!r}")
        self.data = data
        self.max_distance_m = float(max_distance_m)
        #: How far (rad, rad/s, each joint) a request's start may be from the map's.
        self.start_tolerance = float(start_tolerance)
        mask = data.catchable
        self._index = np.flatnonzero(mask)
        rows = data.rows
        self._p = rows["release_position_m"][mask]
        self._v = rows["release_velocity_m_s"][mask]
        self._tf = rows["tf_s"][mask]
        self._cost = rows["cost"][mask]
        # The obstacles as the NLP sees them: sorted, so their order in a request does not
        # matter.
        self._obstacles = np.array(sorted(map(tuple, data.obstacles))).reshape(-1, 4)

    @classmethod
    def load(cls, path: str | Path, nlp: InterceptNlp, max_distance_m: float = MAX_DISTANCE_M,
             start_tolerance: float = START_TOL) -> SolutionLibrary:
        """Read ``path`` (see :func:`read_map`) for ``nlp``; raises :class:`MapFileError`."""
        return cls(read_map(path, nlp), max_distance_m, start_tolerance)

    def __len__(self) -> int:
        return int(self._index.size)

    def applies_to(self, request: InterceptRequest) -> str | None:
        """Return None when the map covers ``request``'s start, obstacles and gravity, else why."""
        data = self.data
        off = float(np.max(np.abs(np.asarray(request.start_state) - data.start_state)))
        if off > self.start_tolerance:
            return (f"the arm's start state differs from the map's by {off:.3g} (rad or "
                    f"rad/s; start tolerance {self.start_tolerance:g})")
        if abs(request.gravity_m_s2 - data.gravity_m_s2) > GRAVITY_TOL:
            return "gravity differs from the map's"
        if self.extra_spheres(request):
            return None  # the rows are checked against them (lookup's ``clear``)
        spheres = np.array(sorted((*o.center_m, o.radius_m) for o in request.obstacles))
        spheres = spheres.reshape(-1, 4)
        if spheres.shape != self._obstacles.shape or (
                spheres.size and np.max(np.abs(spheres - self._obstacles)) > OBSTACLE_TOL_M):
            return "the obstacles differ from the map's"
        return None

    def clearance_problem(self, clearance_m: float) -> str | None:
        """Return what a planner keeping ``clearance_m`` (m) loses with this map, or None.

        A map with spheres whose plans kept another margin: where they pass closer than
        ``clearance_m``, which the least-energy plans around a sphere do, they fail that
        planner's check and are no head start (measured: the paper's drop with Table 2's
        Rs = 0.5 sphere, mapped with no margin, got none from a node keeping 0.02 m).
        """
        made = self.data.description.get("planner", {}).get("clearance_m", 0.0)
        if not self._obstacles.size or abs(float(made) - clearance_m) <= 1e-9:
            return None
        return (f"it was mapped with a clearance of {float(made):g} m around its "
                f"{len(self._obstacles)} sphere(s), and this planner keeps {clearance_m:g} m: "
                "its plans that pass closer are no head start; map again with "
                f"'dcnlp map --clearance {clearance_m:g}'")

    def extra_spheres(self, request: InterceptRequest) -> tuple[Sphere, ...]:
        """Return ``request``'s spheres the map's plans were not solved around.

        All of them for a map without spheres, else none: a map with spheres applies only
        to requests with the same ones, since its rows' multipliers belong to their slots.
        """
        return tuple(request.obstacles) if self._obstacles.size == 0 else ()

    def distances(self, request: InterceptRequest) -> np.ndarray:
        """Library distance (m) from ``request``'s ball to every catchable row's ball."""
        dp = np.asarray(request.release.position_m) - self._p
        dv = np.asarray(request.release.velocity_m_s) - self._v
        at_catch = np.linalg.norm(dp + dv * self._tf[:, None], axis=1)
        return at_catch + TAU_S * np.linalg.norm(dv, axis=1)

    def why_not(self, request: InterceptRequest, clear=None) -> str | None:
        """Return None when :meth:`lookup` finds a start for ``request``, else why not."""
        return self._nearest(request, clear)[0]

    def _nearest(self, request: InterceptRequest, clear=None
                 ) -> tuple[str | None, np.ndarray | None]:
        """Apply the rule of :meth:`lookup` and :meth:`why_not`: (why not or None, distances).

        Rows that do not clear :meth:`extra_spheres` are at an infinite distance.
        """
        reason = self.applies_to(request) if len(self) else "the map has no catchable row"
        if reason is not None:
            return reason, None
        d = self.distances(request)
        nearest = float(d.min())
        if not nearest <= self.max_distance_m:
            return (f"no mapped ball within {self.max_distance_m:g} m (library distance; the "
                    f"nearest is {nearest:.3g} m)"), d
        extra = self.extra_spheres(request)
        if extra:
            near = np.flatnonzero(d <= self.max_distance_m)
            if clear is None:
                return ("the map has no spheres and no check of its plans against this "
                        "request's was given"), d
            blocked = near[~np.asarray(clear(request, self._index[near]), dtype=bool)]
            if blocked.size == near.size:
                return (f"all {near.size} mapped plans within {self.max_distance_m:g} m run "
                        f"into this request's {len(extra)} sphere(s), which the map was not "
                        "solved around"), d
            d = d.copy()
            d[blocked] = math.inf
        return None, d

    def lookup(self, request: InterceptRequest, clear=None) -> LibraryMatch | None:
        """Return the nearest catchable row's primal-dual point, or None when none is near.

        ``clear(request, rows)``: which of the map's ``rows`` (indices) keep clear of
        :meth:`extra_spheres`; required when there are any (else None is returned).
        """
        reason, d = self._nearest(request, clear)
        if reason is not None:
            return None
        best = int(np.argmin(d))
        near = np.flatnonzero(d <= min(d[best] + ALTERNATIVE_M, self.max_distance_m))
        cheapest = int(near[np.argmin(self._cost[near])])
        alternative = None
        if cheapest != best:
            alternative = self._point(cheapest)
        return LibraryMatch(int(self._index[best]), float(d[best]), self._point(best),
                            alternative, int(self._index[cheapest]),
                            float(self._cost[cheapest]) if alternative is not None else math.inf)

    def rows_clear(self, nlp: InterceptNlp, p: np.ndarray, rows, spheres: bool) -> np.ndarray:
        """Return which of ``rows`` keep clear of the spheres of the NLP parameters ``p``.

        Judged by ``nlp``'s own obstacle rows (the clearance included) at each row's point,
        as a solve's feasibility is: a head start from a row that fails here would be
        refused by its own check. ``spheres``: whether ``p`` holds any (else all are
        clear). About 0.1 ms a row at n = 30.
        """
        rows = np.asarray(rows, dtype=int)
        if not spheres or not nlp.obstacle_rows:
            return np.ones(rows.size, dtype=bool)
        obstacle = nlp.obstacle_row_index
        w_all = self.data.rows["w"]
        return np.array([float(np.min(np.asarray(nlp.constraints(w_all[k], p)).ravel()
                                      [obstacle] - nlp.lbg[obstacle])) >= 0.0
                         for k in rows], dtype=bool)

    def row_request(self, index: int) -> InterceptRequest:
        """Return the request row ``index`` was solved for: its ball, the map's start, spheres."""
        data, rows = self.data, self.data.rows
        return InterceptRequest(
            TargetRelease(tuple(float(v) for v in rows["release_position_m"][index]),
                          tuple(float(v) for v in rows["release_velocity_m_s"][index])),
            tuple(Sphere(tuple(float(v) for v in o[:3]), float(o[3])) for o in data.obstacles),
            tuple(float(v) for v in data.start_state), float(data.gravity_m_s2))

    def _point(self, k: int) -> WarmStart:
        row, rows = int(self._index[k]), self.data.rows
        return WarmStart(rows["w"][row].astype(float), rows["lam_w"][row].astype(float),
                         rows["lam_g"][row].astype(float),
                         tf_bounds=tuple(float(v) for v in rows["tf_bounds_s"][row]))
