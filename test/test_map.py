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

"""Catchability maps: serial and Dask equality, resume, the library's warm start, bad files."""

from dataclasses import replace
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from dcnlp_planner.core.library import read_map, SolutionLibrary
from dcnlp_planner.core.problem import InterceptRequest, PlannerConfig, TargetRelease
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.errors import MapFileError
from dcnlp_planner.tools.mapping import compute_map, MapGrid, MapSpec

#: The node's NLP (n = 30, 4 obstacle slots), so the node test below can use the same map.
CONFIG = PlannerConfig(segments=30, max_obstacles=4, max_cpu_time_s=60.0, terminal="soft")
#: Two x lines of three points; (0.3, 0.4) lies over the hole around the base axis.
TINY = MapSpec(grid=MapGrid(x_m=(0.3, 1.0, 1.2), y_m=(0.4, 0.6), z_m=(0.0,)), config=CONFIG)
#: Everything but the wall time is a result of the grid alone.
TIMED = {"solve_time_s"}


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "dcnlp_planner", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def serial_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("map") / "tiny.npz"
    run_ = compute_map(TINY, path, workers=0)
    return path, run_


def _assert_same_rows(a, b):
    ra, rb = read_map(a).rows, read_map(b).rows
    for key in ra:
        if key in TIMED:
            continue
        if ra[key].dtype.kind == "f":
            assert np.array_equal(ra[key], rb[key], equal_nan=True), key
        else:
            assert np.array_equal(ra[key], rb[key]), key


def test_serial_map_labels_and_stores_each_point(serial_map):
    path, run_ = serial_map
    assert run_.points == 6 and run_.engine == "serial" and run_.resumed == 0
    data = read_map(path)
    status = data.rows["status"]
    # Independent of the solver: the point over the base-axis hole never enters the reach.
    assert status[0] == "out_of_reach" and status[3] == "out_of_reach"
    assert np.all(status[[1, 2, 4, 5]] == "catchable")
    assert run_.catchable == 4 == int(data.catchable.sum())
    # Each stored point is a plan: the end effector of its final state is on the ball.
    planner = InterceptPlanner(CONFIG)
    for i in np.flatnonzero(data.catchable):
        states, torques, tf = planner.nlp.unpack(data.rows["w"][i])
        assert tf == pytest.approx(data.rows["tf_s"][i])
        ball = TargetRelease(tuple(data.rows["release_position_m"][i])).position_at(tf)
        assert np.allclose(planner.model.end_effector(states[-1, 0::2]), ball, atol=1e-6)
        assert np.allclose(data.rows["catch_point_m"][i], ball)
        assert data.rows["peak_torque_nm"][i] == pytest.approx(np.abs(torques).max())
    # The file is plain NumPy: readable without this package.
    with np.load(path) as npz:
        assert str(npz["format"]) == "dcnlp-map" and npz["w"].shape[0] == 6


@pytest.mark.parametrize("workers", [1, 2])
def test_dask_local_cluster_gives_the_serial_map(serial_map, tmp_path, workers):
    path, _ = serial_map
    out = tmp_path / f"dask{workers}.npz"
    run_ = compute_map(TINY, out, workers=workers)
    assert run_.engine == f"dask LocalCluster({workers})" and run_.points == 6
    _assert_same_rows(path, out)


def test_an_interrupted_map_resumes_where_it_stopped(serial_map, tmp_path):
    path, _ = serial_map
    out = tmp_path / "resumed.npz"

    def stop(number):
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        compute_map(TINY, out, workers=0, on_batch=stop)
    parts = sorted(p.name for p in (tmp_path / "resumed.npz.partial").iterdir())
    assert parts == ["batch_000000.npz", "manifest.json"] and not out.exists()
    # Another grid may not pick up these parts.
    other = MapSpec(grid=MapGrid(x_m=(1.0,), y_m=(0.4,), z_m=(0.0,)), config=CONFIG)
    with pytest.raises(MapFileError, match="unfinished map of another grid"):
        compute_map(other, out, workers=0)
    run_ = compute_map(TINY, out, workers=0)
    assert run_.resumed == 3 and run_.solved_now == 3
    assert not (tmp_path / "resumed.npz.partial").exists()
    _assert_same_rows(path, out)


def test_library_warm_starts_a_cold_request_near_a_mapped_one(serial_map):
    path, _ = serial_map
    planner = InterceptPlanner(CONFIG)
    request = InterceptRequest(TargetRelease((1.05, 0.45, 0.02)))
    cold = planner.solve(request, warm=False)
    planner.library = SolutionLibrary.load(path, planner.nlp)
    planner.reset()
    sol = planner.solve(request, warm=False)
    assert cold.succeeded and sol.succeeded
    assert sol.start == "library" and cold.start == "cold"
    assert sol.to_dict()["start"] == "library"
    assert sol.cost == pytest.approx(cold.cost, rel=1e-6)
    assert sol.iterations < cold.iterations
    # The nearest row is the grid point (1.0, 0.4, 0.0).
    match = planner.library.lookup(request)
    assert np.allclose(planner.library.data.rows["release_position_m"][match.index],
                       (1.0, 0.4, 0.0))
    # Nothing near, another start state or an obstacle the map did not have: cold.
    far = InterceptRequest(TargetRelease((1.9, -0.9, 0.3)))
    assert planner.library.lookup(far) is None
    moved = InterceptRequest(request.release, start_state=(0.3, 0, 0, 0, 0, 0))
    assert "start state differs from the map's by 0.3 " in planner.library.applies_to(moved)
    assert planner.solve(moved, warm=False).start == "cold"
    assert "no mapped ball within 0.3 m" in planner.library.why_not(far)
    assert planner.library.why_not(request) is None


def test_a_measured_start_near_the_maps_still_uses_the_library(serial_map):
    """An arm measured at rest is a few mrad off home: within the start tolerance."""
    path, _ = serial_map
    planner = InterceptPlanner(CONFIG)
    library = SolutionLibrary.load(path, planner.nlp)
    release = TargetRelease((1.05, 0.45, 0.02))
    sagged = InterceptRequest(release, start_state=(0.004, -0.003, 0.002, 0.006, -0.005, 0.0))
    off = InterceptRequest(release, start_state=(0.0, 0.02, 0.0, 0.0, 0.0, 0.0))
    assert library.start_tolerance == 0.01
    assert library.why_not(sagged) is None
    assert "by 0.02 " in library.why_not(off) and "start tolerance 0.01" in library.why_not(off)
    planner.library = library
    sol = planner.solve(sagged, warm=False)
    assert sol.succeeded and sol.start == "library"
    # The solve starts where the arm is, not where the map's plan did.
    assert np.allclose(sol.q[0], (0.004, 0.002, -0.005), atol=1e-9)  # paper order: q, qdot
    strict = SolutionLibrary.load(path, planner.nlp, start_tolerance=0.001)
    assert "start state differs" in strict.why_not(sagged)
    with pytest.raises(MapFileError, match="start_tolerance"):
        SolutionLibrary.load(path, planner.nlp, start_tolerance=-1.0)


def test_the_obstacle_free_twin_starts_from_the_same_map(serial_map):
    path, _ = serial_map
    main = InterceptPlanner(CONFIG)
    main.library = SolutionLibrary.load(path, main.nlp)
    twin = InterceptPlanner(CONFIG.without_slots())
    twin.library = main.library  # mapped with four slots; the twin has none
    request = InterceptRequest(TargetRelease((1.05, 0.45, 0.02)))
    ours, theirs = main.solve(request, warm=False), twin.solve(request, warm=False)
    assert ours.succeeded and theirs.succeeded and theirs.start == "library"
    # Its multipliers resized, the mapped start is as good a start for the twin.
    assert theirs.cost == pytest.approx(ours.cost, rel=1e-6)
    assert theirs.iterations <= ours.iterations + 2
    assert theirs.initial.lam_g.shape == (twin.nlp.n_g,)


def test_solve_cli_reports_its_start(serial_map):
    path, _ = serial_map
    proc = run("solve", "--json", "--segments", "30", "--release", "1.05", "0.45", "0.02",
               "--library", str(path))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["start"] == "library"
    plain = run("solve", "--json", "--segments", "30")
    assert json.loads(plain.stdout)["start"] == "cold"


def _rewrite(src, dst, **changes):
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        value = value(arrays[key].copy()) if callable(value) else value
        arrays[key] = value
    np.savez_compressed(dst, **arrays)


def _nan_in_catchable_w(w):
    w[1, 5] = np.nan
    return w


@pytest.mark.parametrize("damage, words", [
    ("missing", "does not exist"),
    ("truncated", "not a readable map file"),
    ("version", "format version 99"),
    ("nan", "w of catchable grid point 1 is not finite"),
    ("structure", "another NLP structure"),
])
def test_bad_map_files_get_one_line_errors(serial_map, tmp_path, damage, words):
    path, _ = serial_map
    bad = tmp_path / f"{damage}.npz"
    segments = "30"
    if damage == "truncated":
        bad.write_bytes(path.read_bytes()[:4000])
    elif damage == "version":
        _rewrite(path, bad, format_version=np.array(99))
    elif damage == "nan":
        _rewrite(path, bad, w=_nan_in_catchable_w)
    elif damage == "structure":
        bad.write_bytes(path.read_bytes())
        # n = 40: solve takes the map's 4 slots, so this is a structure of its own (one
        # derivative build, no update solver).
        segments = "40"
    with pytest.raises(MapFileError, match=words):
        read_map(bad, InterceptPlanner(CONFIG).nlp if damage != "structure" else
                 InterceptPlanner(PlannerConfig(segments=40, max_obstacles=4,
                                                terminal="soft")).nlp)
    proc = run("solve", "--segments", segments, "--library", str(bad))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in proc.stderr


def test_a_zip_that_is_not_a_map_is_refused(tmp_path):
    bad = tmp_path / "other.npz"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("x.npy", b"not numpy")
    with pytest.raises(MapFileError):
        read_map(bad)


def test_a_scheduler_that_does_not_answer_is_one_line(tmp_path):
    proc = run("map", "--quick", "--out", str(tmp_path / "m.npz"), "--scheduler",
               "tcp://127.0.0.1:9", timeout=120)
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and "cannot reach the Dask scheduler" in errors[0]
    assert "Traceback" not in proc.stderr


def test_map_check_probes_agree_with_direct_solves(serial_map):
    from dcnlp_planner.tools.map_check import check_map
    path, _ = serial_map
    doc = check_map(str(path), probes=4, seed=1)
    assert doc["probes"] == 4 and len(doc["rows"]) == 4
    for row in doc["rows"]:
        assert row["map"] in ("catchable", "not", "boundary")
        assert row["direct"] in ("catchable", "not")
        if row["map"] != "boundary":
            assert (row["map"] == "catchable") == (row["direct"] == "catchable"), row
        if row["direct"] == "catchable":
            assert row["library_start"] in ("library", "cold")


def test_node_starts_from_its_solution_library_and_warns_on_a_bad_one(serial_map, tmp_path):
    """A map given, a broken one (WARN, none), and the default: the shipped map."""
    import time

    import rclpy
    from rcl_interfaces.msg import Log
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from ros_harness import ahead, fresh_domain_id, Listener, release_msg, Spinner, tear_down

    from dcnlp_planner.ros.node import PlannerNode
    from dcnlp_planner.supervisor.catch import HEAD_START_LATE

    path, _ = serial_map
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"PK\x03\x04 not a map")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    nodes, spinner = [], None
    try:
        logs = []
        watcher = rclpy.create_node("log_watcher", context=context)
        rosout = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
        watcher.create_subscription(Log, "/rosout", logs.append, rosout)
        common = [Parameter("start_from", value="home"),
                  Parameter("max_intercept_error_m", value=0.05)]
        margin = Parameter("latency_margin_s", value=0.3)
        node = PlannerNode(context=context, parameter_overrides=[
            *common, margin, Parameter("solution_library", value=str(path))])
        nodes.append(node)
        assert node.planner.library is not None and len(node.planner.library) == 4
        bad = PlannerNode(context=context, namespace="bad", parameter_overrides=[
            *common, margin, Parameter("solution_library", value=str(broken))])
        nodes.append(bad)
        assert bad.planner.library is None
        # Its full solves wait 0.5 s at least: a ball announced 0.45 s ahead needs a head start.
        shipped = PlannerNode(context=context, namespace="shipped", parameter_overrides=[
            *common, Parameter("latency_margin_s", value=0.5),
            Parameter("max_latency_budget_s", value=1.0)])
        nodes.append(shipped)
        assert len(shipped.planner.library) >= 70
        assert shipped.free_planner.library is shipped.planner.library
        listener, there = Listener(context), Listener(context, namespace="shipped")
        spinner = Spinner(context, node, bad, shipped, listener.node, there.node, watcher)
        assert listener.wait_connected(planners=3) and there.wait_connected(planners=3)
        # Not the warm-up's ball: the planner's last solution is not near it, the map is.
        listener.release_pub.publish(release_msg(ahead(node), (1.15, 0.55, 0.0)))
        assert listener.wait_for(lambda lst: any(
            v.get("status") == "solved" for d in lst.diag_by_request().values()
            for _, _, v in d), 20)
        (values,) = [v for d in listener.diag_by_request().values() for _, _, v in d
                     if v.get("status") == "solved"][:1]
        assert values["start"] == "library"
        assert listener.wait_for(lambda lst: lst.trajectories, 5)
        end = time.monotonic() + 5
        while time.monotonic() < end and not any(
                "solution_library not used" in m.msg for m in logs):
            time.sleep(0.05)
        (warning,) = [m for m in logs if "solution_library not used" in m.msg]
        assert warning.level == Log.WARN and "not a readable map file" in warning.msg
        # The default is the shipped map: a ball announced sooner than a full solve's budget
        # gets a head start. Announced 0.45 s ahead, not stamped "now": the solver thread is
        # niced, and under the parallel suite's load a head start's checks took 90-180 ms
        # (2026-12-24, two busy loops beside it); its next try then starts that much into
        # the fall, where this ball is 0.48 m or more from the map's (released at rest) by
        # the library's distance, and gets none. The other planners' threads stop first.
        node.shutdown()
        bad.shutdown()
        there.clear()  # /diagnostics is global: the other nodes' statuses came in too
        there.release_pub.publish(release_msg(ahead(shipped, 0.45), (1.0, 0.5, 0.0)))
        assert there.wait_for(lambda lst: lst.diag_by_request(), 20)
        first = [v for d in there.diag_by_request().values() for _, _, v in d][0]
        if first["mode"] == "head_start":
            # The map's plan goes out at once, as a provisional plan; what follows it
            # depends on the machine's load (a full plan, an update, or an update refused
            # when its stop fails near the catch).
            assert first["status"] == "provisional" and first["start"] == "library", first
            assert there.wait_for(lambda lst: len(lst.trajectories) >= 1, 20)
        else:
            # Under the parallel suite's load the map's plan can be ready after its start
            # time (seen twice in 2026-12-20's runs); the full plan then says that was the
            # reason, and starts from the map itself.
            assert first["mode"] == "full" and first["head_start"] == HEAD_START_LATE, first
            assert first["start"] == "library", first
            assert there.wait_for(lambda lst: len(lst.trajectories) >= 1, 20)
    finally:
        tear_down(context, nodes, spinner)


def test_map_cli_json_contract_and_plots(tmp_path):
    from dcnlp_planner.tools.mapping import QUICK_GRID
    # The quick grid's size is the contract (the README runs it); this run is a small one.
    assert QUICK_GRID.size == 96 <= 100
    out, plots = tmp_path / "small.npz", tmp_path / "plots"
    proc = run("map", "--quick", "--x", "0.6", "1.2", "2", "--y", "0.4", "0.4", "1", "--z",
               "0", "0", "1", "--segments", "30", "--out", str(out), "--json", "--plot",
               str(plots), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert {"points", "catchable", "seconds", "points_per_s", "file"} <= doc.keys()
    assert doc["points"] == 4 and doc["file"] == str(out)
    assert 0 < doc["catchable"] < doc["points"] and doc["points_per_s"] > 0
    assert doc["engine"] == "dask LocalCluster(2)"
    # The progress bar, and no Dask chatter.
    assert "4/4 points" in proc.stderr and "points/s" in proc.stderr
    assert "distributed" not in proc.stderr
    assert sorted(p.name for p in plots.iterdir()) == [
        "map_vp0.0_p0.0_p0.0.png", "map_vp0.0_p0.0_p2.0.png"]
    assert read_map(out).points == 4
    bad = run("map", "--out", str(tmp_path / "x.npz"), "--x", "1.2", "0.6", "2")
    assert bad.returncode == 2 and "increasing" in bad.stderr and "Traceback" not in bad.stderr


def _energy(sol, until_s: float) -> float:
    """0.5 * integral |tau|^2 dt of ``sol``'s held torques over its first ``until_s``."""
    h = sol.tf_s / sol.segments
    spans = np.clip(until_s - h * np.arange(sol.segments), 0.0, h)
    return float(0.5 * np.sum(spans * np.sum(sol.tau ** 2, axis=1)))


def test_a_ball_stamped_now_starts_at_once_on_a_mapped_plan(serial_map):
    """The head start: the paper's drop, not announced ahead, within 20 % of J = 45.97.

    A fake clock (test_supervisor's): the full solve's budget is fixed at 60 ms, what a
    cold solve at n = 30 and its margin take on this machine. Without the library the
    plan starts then, and the fall meanwhile costs J; with it, the arm starts 10 ms after
    the estimate on the nearest mapped plan, and the ball's own plan is spliced in.
    """
    from test_supervisor import FakeClock, T0

    from dcnlp_planner.core.execution import state_at
    from dcnlp_planner.supervisor.catch import BallEstimate, CatchSupervisor, SupervisorSettings

    path, _ = serial_map
    planner = InterceptPlanner(CONFIG)
    paper = TargetRelease((1.0, 0.5, 0.0))
    # A fixed head-start latency (its default tracks this machine's head starts).
    settings = SupervisorSettings(start_from="home", latency_budget_s=0.06,
                                  head_start_latency_s=0.01)

    def first_plans(library, **changes):
        planner.reset()
        planner.library = library
        clock = FakeClock()
        sup = CatchSupervisor(planner, clock, replace(settings, **changes))
        sup.on_estimate(BallEstimate(0, T0, paper, "ball"))
        outs = [sup.step()]
        while sup.has_work():
            outs.append(sup.step())
        return [o for o in outs if o.kind == "publish"], sup

    library = SolutionLibrary.load(path, planner.nlp)
    (alone,), _ = first_plans(None)
    assert alone.plan.mode == "full" and alone.plan.start_ns == T0 + 60_000_000
    (head, update), sup = first_plans(library)
    assert head.plan.mode == "head_start" and head.status == "provisional"
    assert head.plan.start_ns == T0 + 10_000_000 and head.values["start"] == "library"
    assert "head start" in head.message and "not a catch of this ball" in head.message
    assert update.plan.mode == "update" and update.status == "solved"
    assert sup.stats["head_starts"] == 1 and sup.stats["updates"] == 1
    # Spliced in: the update starts where the head start has brought the arm.
    dt = (update.plan.start_ns - head.plan.start_ns) * 1e-9
    assert np.allclose(update.plan.solution.request.start_state,
                       state_at(head.plan.solution, dt), atol=1e-9)
    executed = _energy(head.plan.solution, dt) + update.plan.solution.cost
    # 45.97: the soft catch announced ahead (the approach's J; 31.07 as an intercept).
    assert executed <= 1.2 * 45.97 < alone.plan.solution.cost
    # Announced ahead, a ball has time for its full plan; off the map, there is none;
    # and head_start off is off.
    planner.library = library
    clock = FakeClock()
    sup = CatchSupervisor(planner, clock, settings)
    sup.on_estimate(BallEstimate(0, T0 + 10 ** 9, paper, "ahead"))
    assert sup.step().plan.mode == "full"
    far = TargetRelease((1.6, -0.6, 0.3))
    sup.on_estimate(BallEstimate(1, T0 + 2 * 10 ** 9, far, "far"))
    clock.advance(2.0)
    out = sup.step()
    assert out.kind == "publish" and out.plan.mode == "full", out.message
    (plain,), _ = first_plans(library, head_start=False)
    assert plain.plan.mode == "full"
    # A head start that cannot begin on time is not put in force: on a clock that moves
    # 2 ms at every reading, 3 ms of latency pass the check before its schedule is built
    # and fail the one after, and the full plan follows.
    ticking = FakeClock()

    def tick() -> int:
        ticking.advance(0.002)
        return ticking.now_ns
    planner.reset()
    sup = CatchSupervisor(planner, tick, replace(settings, head_start_latency_s=0.003))
    sup.on_estimate(BallEstimate(0, T0, paper, "late"))
    outs = [sup.step()]
    while sup.has_work():
        outs.append(sup.step())
    assert sup.stats["head_starts"] == 0
    assert [o.plan.mode for o in outs if o.kind == "publish"][:1] == ["full"]


def _checked_angles(nlp, w) -> np.ndarray:
    """Joint angles (rad) of a plan's nodes, then of its midpoints: where its NLP checks."""
    n, size = nlp.config.segments, nlp.stage_size
    mids = w[:n * size].reshape(n, size)[:, 9:15][:, 0::2]  # each stage's interior state
    return np.vstack([nlp.unpack(w)[0][:, 0::2], mids])


def _independent_clearance(q_rows, sphere) -> float:
    """Least distance (m) of the arm's links to ``sphere``, by the tests' own kinematics."""
    from reference_dynamics import link_clearance
    return link_clearance(q_rows, sphere.center_m, sphere.radius_m)


def test_a_map_without_spheres_starts_a_request_with_spheres_from_plans_that_clear_them(
        serial_map):
    """A cell's static spheres are its own; the shipped map has none.

    Its rows serve a request with spheres where their plans clear them, as a solve's start
    and as a head start; a row whose plan runs into one is passed over. Before, such a
    request got nothing from the map ("the obstacles differ from the map's"), and a ball
    in flight waited 0.18-0.20 s for its first command instead of 33 ms (dcnlp track).
    """
    from test_supervisor import FakeClock, T0

    from dcnlp_planner.core.problem import Sphere
    from dcnlp_planner.supervisor.catch import BallEstimate, CatchSupervisor, SupervisorSettings

    path, _ = serial_map
    planner = InterceptPlanner(CONFIG)
    library = planner.library = SolutionLibrary.load(path, planner.nlp)
    bare = InterceptRequest(TargetRelease((1.05, 0.45, 0.02)))
    nearest = library.lookup(bare).index
    q_of = {k: _checked_angles(planner.nlp, library.data.rows["w"][k])
            for k in np.flatnonzero(library.data.catchable)}
    # Off to one side, behind the base: every mapped plan clears it by far.
    aside = Sphere((-1.0, 1.0, 1.0), 0.3)
    assert all(_independent_clearance(q, aside) > 0.5 for q in q_of.values())
    request = replace(bare, obstacles=(aside,))
    assert library.applies_to(request) is None
    assert library.extra_spheres(request) == (aside,)
    # Without a check of the rows against the spheres, nothing is offered.
    assert library.lookup(request) is None
    assert "no check of its plans" in library.why_not(request)
    assert planner.library_why_not(request) is None
    assert library.lookup(request, planner.library_rows_clear).index == nearest
    head = planner.library_plan(request)
    assert head is not None and head.status == "provisional"
    assert head.request.obstacles == (aside,) and head.min_clearance_m > 0.5
    sol = planner.solve(request, warm=False)
    assert sol.succeeded and sol.start == "library" and sol.min_clearance_m > 0.0
    # Across the nearest plan's end effector at 40 % of its flight: that row is passed over
    # for the next nearest whose plan clears the sphere. (Small: these soft catches'
    # plans sweep nearly the same space there.)
    nodes = planner.nlp.unpack(library.data.rows["w"][nearest])[0][:, 0::2]
    mid = nodes[int(0.4 * len(nodes))]
    across = Sphere(tuple(planner.model.end_effector(mid)), 0.02)
    margins = {k: _independent_clearance(q, across) for k, q in q_of.items()}
    assert margins[nearest] < -0.015 and sum(m > 0.005 for m in margins.values()) >= 1
    blocked = replace(bare, obstacles=(across,))
    rows = np.array(sorted(q_of))
    clear = planner.library_rows_clear(blocked, rows)
    assert all(c == (margins[k] > 0.0) for k, c in zip(rows, clear) if abs(margins[k]) > 0.005)
    match = library.lookup(blocked, planner.library_rows_clear)
    assert match.index != nearest and margins[match.index] > 0.0
    assert match.distance_m == min(d for k, d in zip(rows, library.distances(blocked))
                                   if margins[k] > 0.005)
    head = planner.library_plan(blocked)
    assert head.status == "provisional" and _independent_clearance(head.q, across) > 0.0
    # Spheres that block every mapped plan near: none, and why.
    wall = replace(bare, obstacles=(Sphere(across.center_m, 0.1),))
    assert planner.library_plan(wall) is None
    assert "run into this request's 1 sphere(s)" in planner.library_why_not(wall)
    # A map made with spheres still serves only requests with the same ones.
    walled = SolutionLibrary(replace(library.data, obstacles=np.array([[-1.0, 1.0, 1.0, 0.3]])))
    assert walled.applies_to(request) is None and walled.extra_spheres(request) == ()
    other = replace(bare, obstacles=(Sphere((-1.0, 1.0, 1.0), 0.35),))
    assert walled.applies_to(other) == "the obstacles differ from the map's"
    # The node's way: a static sphere aside, and a ball stamped now gets its head start.
    planner.reset()
    settings = SupervisorSettings(start_from="home", latency_budget_s=0.06,
                                  head_start_latency_s=0.01, obstacles=(aside,))
    sup = CatchSupervisor(planner, FakeClock(), settings)
    sup.on_estimate(BallEstimate(0, T0, TargetRelease((1.0, 0.5, 0.0)), "ball"))
    outs = [sup.step()]
    while sup.has_work():
        outs.append(sup.step())
    first, second = [o for o in outs if o.kind == "publish"][:2]
    assert first.plan.mode == "head_start" and first.values["start"] == "library"
    assert first.plan.start_ns == T0 + 10_000_000
    assert second.plan.mode == "update" and second.status == "solved"
    assert second.plan.solution.request.obstacles == (aside,)


def test_a_map_around_a_sphere_keeps_the_nodes_clearance_or_says_it_does_not(tmp_path):
    """``dcnlp map --clearance``: a map for a node's library keeps the node's margin.

    Least-energy plans press on a sphere, so a map made with no margin (the only kind
    before) gave a node keeping 0.02 m no head start for the paper's drop around Table 2's
    Rs = 0.5 sphere: every row near failed the node's check.
    """
    from dcnlp_planner.core.paper import paper_request

    out = tmp_path / "sphere.npz"
    grid = ("--x", "1.0", "1.0", "1", "--y", "0.4", "0.6", "2", "--z", "0", "0", "1",
            "--velocity", "0", "0", "0", "--obstacle", "0.761", "-1.058", "-1.486", "0.5")
    # Intercepts: Table 2's sphere is in the way of the drop's intercept (a soft catch
    # goes around it by 0.24 m).
    proc = run("map", "--out", str(out), "--segments", "30", "--max-obstacles", "4",
               "--workers", "0", *grid, "--clearance", "0.02", "--catch", "intercept")
    assert proc.returncode == 0, proc.stderr
    data = read_map(out)
    assert data.description["planner"]["clearance_m"] == 0.02 and data.catchable.all()
    drop = paper_request(0.5)
    for margin, problem in ((0.02, None), (0.0, "mapped with a clearance of 0.02 m")):
        planner = InterceptPlanner(replace(CONFIG, clearance_m=margin, terminal="intercept"))
        library = planner.library = SolutionLibrary(data)
        assert (problem is None) == (library.clearance_problem(margin) is None)
        if problem:
            assert problem in library.clearance_problem(margin)
            assert "dcnlp map --clearance 0'" in library.clearance_problem(margin)
        head = planner.library_plan(drop)
        assert head is not None and head.status == "provisional"
    # The mapped plan presses on the sphere (the margin is kept at the collocation points;
    # between them the executed arm comes a few mm closer): a node keeping more gets no
    # head start from it.
    assert 0.0 < head.min_clearance_m < 0.021
    wider = InterceptPlanner(replace(CONFIG, clearance_m=0.03, terminal="intercept"))
    wider.library = SolutionLibrary(data)
    assert "0.03 m" in wider.library.clearance_problem(0.03)
    assert wider.library_plan(drop) is None
    bad = run("map", "--out", str(tmp_path / "bad.npz"), "--quick", "--clearance", "-0.1")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "dcnlp map: error: --clearance must be in [0, 1] m, got -0.1"]
    assert not (tmp_path / "bad.npz").exists()


def test_a_late_head_start_is_timed_and_tried_again_with_a_longer_latency(serial_map):
    """A slow machine's first head start ends late; the next one, a few ms on, begins on time.

    The fake clock jumps 50 ms while the first head start is checked, so it ends after
    its start (the tracked latency is 20 ms before any sample). It is a sample all the
    same, and the same estimate gets a head start again at once, not a full solve's wait.
    The ball rises to its apex at (1.0, 0.6, 0.0) m, a mapped point, between the two tries'
    start times (40 and 70 ms), so both find the mapped plan. A fixed latency is not
    retried (the test above).
    """
    from test_supervisor import FakeClock, T0

    from dcnlp_planner.supervisor.catch import BallEstimate, CatchSupervisor, SupervisorSettings

    path, _ = serial_map
    # The node's fast plan check: the retry's latency (1.5 x the first try's wall time, at
    # least 20 ms) then keeps the ball near its apex on slow machines too.
    planner = InterceptPlanner(replace(CONFIG, plan_check="rk4"))
    planner.library = SolutionLibrary.load(path, planner.nlp)
    clock = FakeClock()
    sup = CatchSupervisor(planner, clock, SupervisorSettings(start_from="home",
                                                             latency_budget_s=0.06))
    sup.warm_up()  # as the node does: no one-time cost in the head starts' times
    timed = len(sup.budget.samples("head_start"))
    rise_s = 0.015
    ball = TargetRelease((1.0, 0.6, -0.5 * 9.81 * rise_s ** 2), (0.0, 0.0, 9.81 * rise_s))
    sup.on_estimate(BallEstimate(0, T0 + 40_000_000, ball, "ball"))
    # Readings of the step: the full splice, the head start's start, its first check.
    clock.hooks[clock.readings + 3] = lambda: clock.advance(0.05)
    out = sup.step()
    assert out.kind == "replan" and "trying again" in out.message, out.message
    assert len(sup.budget.samples("head_start")) == timed + 1 and sup.has_work()
    out = sup.step()
    assert out.kind == "publish" and out.plan.mode == "head_start", out.message
    assert out.plan.start_ns >= T0 + 70_000_000  # at least 20 ms after the clock's reading


def test_the_shipped_map_fits_the_default_node():
    """The map in maps/ is the default solution_library, and fits the default NLP.

    When a code change alters the NLP's layout this fails: ``make cell-map`` makes the map
    again (maps/README.md). The source tree's file and the installed one are the same.
    """
    from pathlib import Path

    from dcnlp_planner.ros import parameters
    from dcnlp_planner.share import resolve

    defaults = {name: value for name, value, _ in parameters.declarations()}
    assert defaults["solution_library"] == parameters.SHIPPED_MAP
    installed = resolve(parameters.SHIPPED_MAP)
    source = Path(__file__).resolve().parents[1] / "maps" / "cell_map.npz"
    assert installed.read_bytes() == source.read_bytes()
    planner = InterceptPlanner(parameters.planner_config(defaults))
    library = SolutionLibrary.load(installed, planner.nlp)
    assert len(library) >= 70
    # The paper's drop from the node's default start (at rest at home, zero) is covered.
    home = tuple(v for q in defaults["home_position"] for v in (q, 0.0))
    drop = InterceptRequest(TargetRelease((1.0, 0.5, 0.0)), (), home)
    assert library.applies_to(drop) is None
    assert library.distances(drop).min() < 0.15
    # And most balls tossed to the arm, at their release (dcnlp track's seeded lobs: 14 of
    # 23 with this grid, 6 with the --quick grid it widens).
    from dcnlp_planner.sim.throws import lobs
    near = [library.distances(InterceptRequest(b, (), home)).min() <= library.max_distance_m
            for b in lobs(23, 0)]
    assert sum(near) >= 12


def test_the_warm_up_times_a_cold_solve_even_where_the_map_covers_its_ball():
    """The full plans' budget starts from cold solves: the shipped map covers the warm-up's
    ball (the paper's drop), and from the map it took 6 ms where an unmapped ball took
    155 ms, so the first unmapped ball's plan came late (in-process, a lob of ``dcnlp
    track``) and its re-plan started 0.37 s into a 0.44 s window.
    """
    from test_supervisor import FakeClock

    from dcnlp_planner.ros import parameters
    from dcnlp_planner.share import resolve
    from dcnlp_planner.supervisor.catch import CatchSupervisor, SupervisorSettings

    defaults = {name: value for name, value, _ in parameters.declarations()}
    planner = InterceptPlanner(parameters.planner_config(defaults))
    planner.library = SolutionLibrary.load(resolve(parameters.SHIPPED_MAP), planner.nlp)
    sup = CatchSupervisor(planner, FakeClock(), SupervisorSettings(start_from="home"))
    line = sup.warm_up()
    assert "cold solve solved from a cold start" in line, line
    assert "head start" in line  # the map is used where it belongs: head starts


@pytest.mark.parametrize("name, words", [
    ("package://no_such_package/maps/x.npz", "'no_such_package' is not in the ament index"),
    ("package://dcnlp_planner/maps/none.npz", "does not exist"),
    ("package://dcnlp_planner", "package://<package>/<path>")])
def test_package_map_names_resolve_or_say_why(name, words):
    from dcnlp_planner.errors import ConfigurationError
    from dcnlp_planner.share import resolve
    with pytest.raises((ConfigurationError, MapFileError), match=words):
        read_map(resolve(name))
    proc = run("solve", "--segments", "30", "--library", name)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in proc.stderr


def test_a_full_plan_says_why_the_library_did_not_start_it(serial_map):
    """Diagnostics name the reason: here a home posture 0.05 rad off the map's start."""
    from test_supervisor import FakeClock, T0

    from dcnlp_planner.supervisor.catch import BallEstimate, CatchSupervisor, SupervisorSettings

    path, _ = serial_map
    planner = InterceptPlanner(CONFIG)
    planner.library = SolutionLibrary.load(path, planner.nlp)
    paper = TargetRelease((1.0, 0.5, 0.0))
    for home, words in (((0.0, 0.05, 0.0), "differs from the map's by 0.05 "),
                        ((0.0, 0.0, 0.0), None)):
        planner.reset()
        sup = CatchSupervisor(planner, FakeClock(), SupervisorSettings(
            start_from="home", home_position=home, latency_budget_s=0.06))
        sup.on_estimate(BallEstimate(0, T0, paper, "ball"))
        first = sup.step()
        assert first.kind == "publish"
        if words is None:  # at the map's start: a head start, nothing to explain
            assert first.plan.mode == "head_start" and "library" not in first.values
        else:
            assert first.plan.mode == "full" and first.values["start"] == "cold"
            assert words in first.values["library"]
            assert first.values["head_start"].startswith("none: ") and (
                words in first.values["head_start"])

    class Slow(FakeClock):
        """Time that runs 2 ms a reading: the head start's checks outlast its 1 ms."""

        def __call__(self) -> int:
            self.now_ns += 2_000_000
            return super().__call__()

    planner.reset()
    sup = CatchSupervisor(planner, Slow(), SupervisorSettings(
        start_from="home", latency_budget_s=0.06, head_start_latency_s=0.001))
    sup.on_estimate(BallEstimate(0, T0, paper, "ball"))
    first = sup.step()
    assert first.plan.mode == "full"
    assert "ended after its start time" in first.values["head_start"]
