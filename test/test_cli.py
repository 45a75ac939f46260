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

"""The offline command line, run as a user runs it: a subprocess."""

import json
import subprocess
import sys

import pytest

CONTRACT = {"status", "message", "scheme", "segments", "tf", "cost", "t", "q", "qd", "tau",
            "intercept_point", "intercept_error_m", "min_clearance_m", "solve_time_s",
            "iterations"}


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "dcnlp_planner", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_solve_json_contract():
    proc = run("solve", "--json", "--segments", "40", "--obstacle", "0.761", "-1.058",
               "-1.486", "0.5")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert CONTRACT <= doc.keys()
    assert doc["status"] == "solved" and doc["segments"] == 40
    assert len(doc["t"]) == 41 and len(doc["q"]) == 41 and len(doc["tau"]) == 40
    assert all(len(row) == 3 for row in doc["q"] + doc["qd"] + doc["tau"])
    # The plan touches the sphere at its collocation points; between them, at n = 40, the
    # executed arm may dip a few millimetres in (the global strategy's cheaper basin does).
    assert doc["intercept_error_m"] < 1e-3 and doc["min_clearance_m"] > -5e-3
    assert doc["strategy"]["name"] == "global" and doc["local_minima"]


def test_solve_human_summary():
    proc = run("solve", "--segments", "30")
    assert proc.returncode == 0, proc.stderr
    assert "status: solved" in proc.stdout and "hermite-simpson" in proc.stdout
    assert "open-loop intercept error" in proc.stdout
    paper = run("solve", "--segments", "30", "--paper")
    assert paper.returncode == 1 and "status: inaccurate" in paper.stdout
    assert "euler" in paper.stdout


@pytest.mark.parametrize("args, words", [
    (["--release", "nan", "0", "0"], "not finite"),
    (["--release", "1", "inf", "0"], "not finite"),
    (["--velocity", "0", "x", "0"], "not a number"),
    (["--obstacle", "1", "0", "0", "-0.2"], "radius"),
    (["--release", "6", "6", "0"], "never enters the arm's reach"),
    (["--release", "1", "0.5", "-4"], "never enters the arm's reach"),
    (["--obstacle", "1", "-1.5", "0", "0.3"], "start configuration"),
    (["--obstacle", "1", "0.5", "-0.98", "1.0"], "intercept point"),
    (["--segments", "1"], "too few"),
    (["--scheme", "rk9"], "invalid choice"),
])
def test_bad_input_gets_one_line_and_exit_2(args, words):
    proc = run("solve", "--segments", "20", *args)
    assert proc.returncode == 2
    assert words in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_sweep_json_reproduces_table2_structure():
    proc = run("sweep", "--json", "--segments", "40")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["obstacle_center"] == [0.761, -1.058, -1.486]
    cases = doc["cases"]
    assert [c["radius"] for c in cases] == pytest.approx([0.1 * i for i in range(11)])
    assert all(c["status"] == "solved" for c in cases)
    costs = [c["cost"] for c in cases]
    assert max(costs[:4]) - min(costs[:4]) < 1e-6 * costs[0]
    assert costs[4] > costs[3] and costs[10] > 2 * costs[0]
    assert {"radius", "cost", "tf", "status", "paper_cost", "paper_tf"} <= cases[0].keys()
    assert "[11/11]" in proc.stderr  # progress on stderr


def test_a_plan_that_misses_when_executed_is_inaccurate_with_exit_1():
    """At n = 8 IPOPT converges on Case 0, but the plan misses the ball by metres."""
    single = ("solve", "--segments", "8", "--json", "--strategy", "single", "--catch", "intercept")
    proc = run(*single)
    assert proc.returncode == 1, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["status"] == "inaccurate" and doc["intercept_error_m"] > 0.01
    assert "would miss the ball" in doc["message"]
    accepted = run(*single, "--accept-inaccurate")
    assert accepted.returncode == 0 and json.loads(accepted.stdout)["status"] == "inaccurate"
    # The default strategy keeps a posture whose plan does catch (6 mm at n = 8), over the
    # cheaper plans that miss.
    best = json.loads(run("solve", "--segments", "8", "--json", "--catch", "intercept").stdout)
    kept = [c for c in best["strategy"]["candidates"] if c["status"] == "solved"]
    assert best["status"] == "solved" and best["intercept_error_m"] <= 0.01
    assert best["cost"] == pytest.approx(min(c["cost"] for c in kept))


def test_the_papers_formulation_sweeps_inaccurate_and_exits_0_only_when_accepted():
    # At n = 40 every case misses too (0.22-0.63 m), in 11 s where n = 100 took 26.
    plain = run("sweep", "--paper", "--segments", "40", "--json")
    assert plain.returncode == 1
    statuses = {c["status"] for c in json.loads(plain.stdout)["cases"]}
    assert statuses == {"inaccurate"}, statuses
    assert "would miss the ball when executed" in plain.stderr
    # Exit 0 with --accept-inaccurate: the README runs that command (test_readme.py).


def test_track_summary_says_n_a_when_no_throw_was_planned():
    from dcnlp_planner.tools.track import summary
    line = summary({"throws": 2, "planned": 0, "within_1cm": 0, "update_hz": 0.0,
                    "update_latency_p50_s": None, "update_latency_p99_s": None})
    assert line.startswith("0/2 throws planned") and "p50 n/a, p99 n/a" in line
    line = summary({"throws": 2, "planned": 2, "within_1cm": 1, "update_hz": 9.6,
                    "update_latency_p50_s": 0.1234, "update_latency_p99_s": 0.3})
    assert "10 Hz" in line and "p50 123.4 ms" in line


@pytest.mark.parametrize("args, words", [(["--rate", "0"], "--rate"),
                                         (["--noise", "-1"], "must not be negative"),
                                         (["--outliers", "2"], "is not a probability"),
                                         (["--outliers", "nan"], "is not finite"),
                                         (["--library", "/no/such/map.npz"], "does not exist"),
                                         (["--library", "package://nope/m.npz"],
                                          "not in the ament index"),
                                         (["--planner-param", "solver.update_iterations"],
                                          "is not NAME:=VALUE"),
                                         (["-p", ":=2"], "is not NAME:=VALUE"),
                                         (["-p", "solver.update_iteration:=2"],
                                          "is not a planner_node parameter"),
                                         (["-p", "solver.update_iterations:=99"],
                                          "solver.update_iterations")])
def test_track_refuses_bad_options(args, words):
    proc = run("track", *args)
    assert proc.returncode == 2 and words in proc.stderr


def test_more_starts_never_give_a_dearer_plan_than_the_plain_call(capsys):
    """Case 0 beside a sphere: 4 starts alone find J = 148.85, the plain call 127.22.

    ``--starts K`` runs the default strategy's candidates first, so its plan is never
    dearer than the plain call's, and its minima say where each was found.
    """
    from dcnlp_planner.tools import cli
    scenario = ["solve", "--release", "1.0", "0.5", "0.0", "--obstacle", "1.0", "-0.3", "-0.9",
                "0.35", "--catch", "intercept", "--json"]
    docs = []
    for extra in ([], ["--starts", "4"]):
        assert cli.main(scenario + extra) == 0
        docs.append(json.loads(capsys.readouterr().out))
    plain, more = docs
    assert more["status"] == "solved"
    assert more["cost"] <= plain["cost"] + 1e-6
    assert more["strategy"]["name"] == "default then multistart"
    assert more["strategy"]["default"]["name"] == "global"
    sources = [m["first_from"] for m in more["local_minima"]]
    assert sources[0].startswith("strategy: ")
    from_starts = [m["cost"] for m in more["local_minima"] if m["first_from"].startswith("start")]
    # The starts alone found only dearer minima: without the default first, a loss.
    assert from_starts and min(from_starts) > plain["cost"] * 1.05


def test_the_cli_and_the_node_keep_one_clearance_and_plan_the_same_ball_alike(capsys):
    """One default (DEFAULT_CLEARANCE_M) for solve, map, quality-bench, the labels and the node.

    The same ball beside a sphere, planned by ``dcnlp solve`` at the node's n and by the
    node's own configuration: both keep the same margin, and both end in the same plan.
    """
    from dcnlp_planner.core.problem import DEFAULT_CLEARANCE_M, InterceptRequest, Sphere
    from dcnlp_planner.core.problem import TargetRelease
    from dcnlp_planner.core.solver import InterceptPlanner
    from dcnlp_planner.ros import parameters
    from dcnlp_planner.tools import cli
    values = {d[0]: d[1] for d in parameters.declarations()}
    assert values["clearance_m"] == DEFAULT_CLEARANCE_M > 0
    parser = cli.build_parser()
    [sub] = [a for a in parser._actions if a.dest == "command"]
    for name in ("map", "quality-bench"):
        assert sub.choices[name].get_default("clearance") == DEFAULT_CLEARANCE_M
    solve = parser.parse_args(["solve"])
    assert cli._clearance(solve, paper=False) == DEFAULT_CLEARANCE_M
    assert cli._clearance(solve, paper=True) == 0.0  # the paper's reproduction: its own
    sphere = (1.0, -0.3, -0.9, 0.35)
    assert cli.main(["solve", "--release", "1.0", "0.5", "0.0", "--obstacle",
                     *map(str, sphere), "--catch", "intercept", "--segments", "30",
                     "--strategy", "single", "--json"]) == 0
    by_cli = json.loads(capsys.readouterr().out)
    values.update(catch_mode="intercept", max_obstacles=1)
    node = InterceptPlanner(parameters.planner_config(values))
    by_node = node.solve(InterceptRequest(TargetRelease((1.0, 0.5, 0.0)),
                                          (Sphere(sphere[:3], sphere[3]),)))
    assert by_cli["status"] == by_node.status == "solved"
    assert by_cli["min_clearance_m"] == pytest.approx(DEFAULT_CLEARANCE_M, abs=1e-3)
    assert by_node.min_clearance_m == pytest.approx(DEFAULT_CLEARANCE_M, abs=1e-3)
    assert by_cli["cost"] == pytest.approx(by_node.cost, rel=1e-4)


@pytest.mark.parametrize("content, words", [
    (None, "not a readable bench JSON"), ("[1, 2]", "not a bench JSON (no date)"),
    ("{not json", "not a readable bench JSON")])
def test_the_benchmark_page_of_a_bad_file_is_one_line_and_exit_2(tmp_path, content, words):
    path = tmp_path / "bench.json"
    if content is not None:
        path.write_text(content)
    proc = run("bench", "--markdown", str(path))
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
