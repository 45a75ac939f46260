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

"""``dcnlp map-check``: whether a map tells the truth, and how fast its library makes cold solves.

Random off-grid probes are drawn inside the map's box, each with one of the map's release
velocities (seeded). For each probe:

* a **direct solve** (the cold guess, no library: ``dcnlp solve --strategy single``) says whether
  the ball is catchable, at what J, in what time;
* the **map's prediction** is the label its grid cell's corners (8 points, fewer on a flat
  axis) agree on. Where they disagree the probe lies in a boundary cell, which the map
  marks as "boundary" rather than guessing; those probes are counted apart;
* a **library solve** starts from the nearest mapped solution (a fresh planner state each
  time, so it is a cold request);
* a **warm re-plan**, the bench's: the same ball moved 3 cm, solved from the direct solve's
  optimum. The issue's target is library median <= 2 x warm re-plan median.
"""

from __future__ import annotations

from dataclasses import replace
import logging
import math
import time

import numpy as np

from dcnlp_planner.core.library import check_fits, read_map, SolutionLibrary
from dcnlp_planner.core.model import ArmModel, ArmParameters
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, Sphere, TargetRelease
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.errors import DcnlpError, MapFileError
from dcnlp_planner.tools.mapping import MapGrid
from dcnlp_planner.tools.summary import distribution

LOG = logging.getLogger(__name__)

#: A library plan is "no worse" when its J is at most this much (relative) above the direct.
J_RTOL = 1e-3
#: What ``--json`` says of each disagreement.
CASE_KEYS = ("position_m", "velocity_m_s", "map", "direct", "direct_status")
#: The warm re-plan's move (m), as in ``dcnlp bench``.
REPLAN_MOVE_M = 0.03


def spec_of(data) -> tuple[PlannerConfig, ArmParameters, MapGrid]:
    """Return the planner settings, arm and grid a map was computed with (its description)."""
    try:
        cfg = dict(data.description["planner"])
        cfg["ipopt_options"] = tuple(tuple(kv) for kv in cfg.get("ipopt_options", ()))
        config = PlannerConfig(**cfg)
        arm = data.description["arm"]
        arm = ArmParameters(tuple(arm["link_lengths_m"]), tuple(arm["link_masses_kg"]),
                            arm["inertia_convention"])
        g = dict(data.description["grid"])
        grid = MapGrid(tuple(g["x_m"]), tuple(g["y_m"]), tuple(g["z_m"]),
                       tuple(tuple(v) for v in g["velocities_m_s"]), tuple(g["start_state"]),
                       tuple(Sphere(tuple(o[:3]), o[3]) for o in g["obstacles"]),
                       g["gravity_m_s2"])
    except (KeyError, TypeError, ValueError, DcnlpError) as err:
        raise MapFileError(f"{data.path}: its description does not say how it was computed "
                           f"({type(err).__name__}: {err})") from err
    return config, arm, grid


def _cell_label(grid: MapGrid, catchable: np.ndarray, position, v_index: int) -> str:
    """Return the label the probe's cell corners agree on: "catchable", "not" or "boundary"."""
    shape = grid.shape
    labels = catchable.reshape(shape)[v_index]
    corners = []
    for axis, value in zip((grid.z_m, grid.y_m, grid.x_m), (position[2], position[1],
                                                            position[0])):
        ax = np.asarray(axis)
        if ax.size == 1:
            corners.append([0])
            continue
        i = int(np.clip(np.searchsorted(ax, value) - 1, 0, ax.size - 2))
        corners.append([i, i + 1])
    values = {bool(labels[a, b, c]) for a in corners[0] for b in corners[1] for c in corners[2]}
    if len(values) > 1:
        return "boundary"
    return "catchable" if values.pop() else "not"


def check_map(path: str, probes: int = 100, seed: int = 0, progress=None) -> dict:
    """Probe the map at ``path``; return the figures (``dcnlp map-check --json``)."""
    data = read_map(path)
    config, arm, grid = spec_of(data)
    planner = InterceptPlanner(config, ArmModel(arm))
    check_fits(data, planner.nlp)
    library = SolutionLibrary(data)
    rng = np.random.default_rng(seed)
    lo = np.array([grid.x_m[0], grid.y_m[0], grid.z_m[0]])
    hi = np.array([grid.x_m[-1], grid.y_m[-1], grid.z_m[-1]])
    velocities = np.asarray(grid.velocities_m_s, dtype=float)
    rows = []
    for k in range(probes):
        position = lo + (hi - lo) * rng.random(3)
        v_index = int(rng.integers(len(velocities)))
        request = InterceptRequest(TargetRelease(tuple(position), tuple(velocities[v_index])),
                                   grid.obstacles, grid.start_state, grid.gravity_m_s2)
        predicted = _cell_label(grid, data.catchable, position, v_index)
        row = {"position_m": position.tolist(), "velocity_m_s": velocities[v_index].tolist(),
               "map": predicted}
        planner.library = None
        planner.reset()
        try:
            direct = planner.solve(request, warm=False)
        except DcnlpError as err:
            row.update(direct="not", direct_reason=type(err).__name__)
            rows.append(row)
            continue
        row.update(direct="catchable" if direct.succeeded else "not",
                   direct_status=direct.status, direct_cost=direct.cost,
                   direct_s=direct.solve_time_s)
        if direct.succeeded:
            moved = replace(request, release=TargetRelease(
                tuple(position + np.array([0.0, REPLAN_MOVE_M, 0.0])),
                request.release.velocity_m_s))
            try:
                warm = planner.solve(moved)
                row.update(replan_s=warm.solve_time_s, replan_start=warm.start)
            except DcnlpError:
                pass
        planner.reset()
        planner.library = library
        began = time.perf_counter()
        lib = planner.solve(request, warm=False)
        row.update(library_start=lib.start, library_status=lib.status, library_cost=lib.cost,
                   library_s=lib.solve_time_s, library_wall_s=time.perf_counter() - began,
                   library_fallback=lib.fallback_used)
        rows.append(row)
        if progress is not None:
            progress(k + 1, probes)
    planner.library = None
    return summarize(rows, probes, seed, path)


def summarize(rows: list[dict], probes: int, seed: int, path: str) -> dict:
    """Figures of the probes: agreement, J, and the time distributions."""
    decided = [r for r in rows if r["map"] != "boundary"]
    disagree = [r for r in decided if (r["map"] == "catchable") != (r["direct"] == "catchable")]
    both = [r for r in rows if r.get("direct") == "catchable" and "library_cost" in r]
    worse = [r for r in both if not (r["library_status"] == "solved" and r["library_cost"] <=
                                     r["direct_cost"] * (1 + J_RTOL))]
    better = [r for r in both if r["library_status"] == "solved"
              and r["library_cost"] < r["direct_cost"] * (1 - J_RTOL)]
    from_library = [r for r in both if r["library_start"] == "library"]
    lib_times = [r["library_s"] for r in both]
    replans = [r["replan_s"] for r in both if "replan_s" in r]
    cold_times = [r["direct_s"] for r in both]
    med_lib = float(np.median(lib_times)) if lib_times else math.nan
    med_replan = float(np.median(replans)) if replans else math.nan
    return {
        "file": path, "probes": probes, "seed": seed,
        "agreement": {"decided": len(decided), "boundary": len(rows) - len(decided),
                      "disagreements": len(disagree),
                      "rate": 1 - len(disagree) / len(decided) if decided else math.nan,
                      "cases": [{k: r.get(k) for k in CASE_KEYS} for r in disagree]},
        "library": {"catchable_probes": len(both), "started_from_library": len(from_library),
                    "fallbacks": sum(1 for r in both if r["library_fallback"]),
                    "j_no_worse_rate": 1 - len(worse) / len(both) if both else math.nan,
                    "j_better": len(better), "j_worse": len(worse),
                    "library_s": distribution(lib_times), "cold_s": distribution(cold_times),
                    "warm_replan_s": distribution(replans),
                    "library_over_replan": med_lib / med_replan if replans else math.nan},
        "rows": rows,
    }
