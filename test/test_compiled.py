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

"""Compiled stage-wise derivatives against CasADi's own SX derivatives of the whole NLP."""

import logging
import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from dcnlp_planner.core.paper import paper_request
from dcnlp_planner.core.problem import PlannerConfig, validate_request
from dcnlp_planner.core.solver import InterceptPlanner

# The compiled code is one segment's, whatever n; a short horizon keeps CasADi's SX twin of
# the whole NLP (the reference) cheap to build.
FORMULATIONS = [dict(max_obstacles=2, segments=30),
                dict(scheme="euler", collision="points", max_obstacles=1, segments=30),
                dict(scheme="trapezoidal", dynamics="explicit", max_obstacles=1, segments=20)]


def _pair(tmp_path, monkeypatch, **kw):
    monkeypatch.setenv("DCNLP_CACHE_DIR", str(tmp_path))
    return (InterceptPlanner(PlannerConfig(derivatives="sx", **kw)),
            InterceptPlanner(PlannerConfig(derivatives="compiled", **kw)))


@pytest.mark.parametrize("kw", FORMULATIONS, ids=["hs-links", "euler-points", "trap-explicit"])
def test_compiled_derivatives_equal_casadis_sx_derivatives(tmp_path, monkeypatch, kw):
    sx, compiled = _pair(tmp_path, monkeypatch, **kw)
    assert compiled.derivatives == "compiled"
    request = paper_request(0.5)
    bounds = validate_request(sx.model, sx.config, request)
    rng = np.random.default_rng(3)
    # Away from any solution: the cold guess, perturbed, and random multipliers.
    w = sx.cold_guess(request, bounds).w + 0.01 * rng.normal(size=sx.nlp.n_w)
    p = sx.parameter_vector(request)
    lam = rng.normal(size=sx.nlp.n_g)
    for name, args in (("nlp_jac_g", (w, p)), ("nlp_hess_l", (w, p, 0.7, lam)),
                       ("nlp_grad_f", (w, p))):
        ref = sx.solvers.ipopt_cold.get_function(name)(*args)
        got = compiled.solvers.ipopt_cold.get_function(name)(*args)
        ref, got = (list(r) if isinstance(r, (list, tuple)) else [r] for r in (ref, got))
        for a, b in zip(ref, got):
            assert a.sparsity() == b.sparsity(), name
            scale = max(1.0, float(ca.mmax(ca.fabs(a))))
            assert float(ca.mmax(ca.fabs(a - b))) <= 1e-12 * scale, name
    assert np.array_equal(np.asarray(sx.nlp.constraints(w, p)), np.asarray(
        compiled.nlp.constraints(w, p)))


def test_compiled_and_sx_planners_find_the_same_plan(tmp_path, monkeypatch):
    sx, compiled = _pair(tmp_path, monkeypatch, max_obstacles=1, segments=40)
    for rs in (0.0, 0.5):
        a = sx.solve(paper_request(rs), warm=False)
        b = compiled.solve(paper_request(rs), warm=False)
        assert a.succeeded and b.succeeded
        assert b.cost == pytest.approx(a.cost, rel=1e-9)
        assert np.abs(a.q - b.q).max() < 1e-7 and np.abs(a.tau - b.tau).max() < 1e-5
        # IPOPT's multipliers come through unchanged (the warm start and costates use them).
        assert np.abs(a.costates - b.costates).max() < 1e-5 * np.abs(a.costates).max()


def test_second_build_loads_the_cached_library(tmp_path, monkeypatch):
    monkeypatch.setenv("DCNLP_CACHE_DIR", str(tmp_path))
    config = PlannerConfig(segments=12, max_obstacles=1)
    first = InterceptPlanner(config)
    assert first.derivatives == "compiled" and not first.derivatives_cached
    libraries = list(tmp_path.glob("*.so"))
    assert len(libraries) == 1
    second = InterceptPlanner(config)
    assert second.derivatives_cached and list(tmp_path.glob("*.so")) == libraries
    # Another structure is another library.
    InterceptPlanner(PlannerConfig(segments=13, max_obstacles=1))
    assert len(list(tmp_path.glob("*.so"))) == 2


_BUILD_ONE = """
import logging, sys, time
import casadi as ca
logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(message)s")
from dcnlp_planner.core.compiled import compile_functions
x = ca.SX.sym("x", 40)
expr = x
for _ in range(60):  # enough C that a compile takes a moment
    expr = ca.sin(expr) * ca.cos(ca.sum1(expr)) + expr ** 2
fns, cached = compile_functions("dcnlp_lock_probe", [ca.Function("probe", [x], [expr])])
print("CACHED" if cached else "BUILT", float(fns["probe"](ca.DM.ones(40))[0]))
"""


def test_processes_that_start_together_compile_a_library_once(tmp_path):
    env = {**os.environ, "DCNLP_CACHE_DIR": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", _BUILD_ONE], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err for _, err in outs]
    lines = [out.strip().splitlines() for out, _ in outs]
    compiled = sum(any(line.startswith("compiled NLP derivatives") for line in out)
                   for out in lines)
    results = {out[-1].split()[1] for out in lines}
    # One compiled it; the others waited on its lock and loaded it (or found it already).
    assert compiled == 1, lines
    assert len(results) == 1 and len(list(tmp_path.glob("*.so"))) == 1


def test_without_a_working_compiler_it_falls_back_to_sx(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("DCNLP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    with caplog.at_level(logging.WARNING, logger="dcnlp_planner.core"):
        planner = InterceptPlanner(PlannerConfig(segments=12, max_obstacles=1))
    assert planner.derivatives == "sx"
    assert "compiling the NLP's derivatives with false failed" in caplog.text
    assert "virtual machine instead" in caplog.text
    assert planner.solve(paper_request(0.0), warm=False).succeeded
    assert not list((tmp_path / "cache").glob("*.so"))


def test_unknown_derivative_mode_is_refused():
    from dcnlp_planner.errors import ConfigurationError
    with pytest.raises(ConfigurationError, match="derivatives must be one of"):
        PlannerConfig(derivatives="jit")


@pytest.fixture(scope="module")
def solver_pair():
    # n = 50 with one slot, the structure test_realtime compiles too: one library less.
    return (InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, nlp_solver="ipopt")),
            InterceptPlanner(PlannerConfig(segments=50, max_obstacles=1, nlp_solver="fatrop")))


@pytest.mark.parametrize("rs", [0.0, 0.5])
def test_fatrop_on_the_gap_closing_form_finds_ipopts_plan_and_multipliers(solver_pair, rs):
    ipopt, fatrop = solver_pair
    assert fatrop.nlp_solver == "fatrop"
    a = ipopt.solve(paper_request(rs), warm=False)
    b = fatrop.solve(paper_request(rs), warm=False)
    assert a.succeeded and b.succeeded and b.nlp_solver == "fatrop" and a.nlp_solver == "ipopt"
    assert b.cost == pytest.approx(a.cost, rel=1e-8)
    assert np.abs(a.q - b.q).max() < 1e-5 and b.intercept_error_m < 1e-4
    # The multipliers mapped back to the planner's layout are IPOPT's: the defect's
    # (costates) through A^-T (nu - J^T lam), the obstacles' unchanged.
    scale = np.abs(a.costates).max()
    assert np.abs(a.costates - b.costates).max() < 1e-4 * scale
    assert np.allclose(a.obstacle_multipliers, b.obstacle_multipliers, rtol=1e-3, atol=1e-6)
    # A close request warm-starts fatrop too, and stays on IPOPT's answer.
    moved = paper_request(rs)
    moved = type(moved)(type(moved.release)((1.0, 0.52, 0.0)), moved.obstacles)
    a2, b2 = ipopt.solve(moved), fatrop.solve(moved)
    assert b2.warm_started and b2.nlp_solver == "fatrop"
    assert b2.cost == pytest.approx(a2.cost, rel=1e-8)


def test_a_failed_fatrop_solve_falls_back_to_ipopt(solver_pair):
    _, fatrop = solver_pair
    solvers = fatrop.solvers
    saved = solvers.fatrop_cold
    # A real fatrop solver that cannot converge: one iteration allowed.
    solvers.fatrop_cold = ca.nlpsol("one_step", "fatrop", solvers.gap.nlp, {
        **solvers.gap.options, "print_time": False,
        "fatrop": {"max_iter": 1, "print_level": 0}})
    try:
        sol = fatrop.solve(paper_request(0.0), warm=False)
    finally:
        solvers.fatrop_cold = saved
    assert sol.succeeded and sol.nlp_solver == "ipopt"
    assert sol.cost == pytest.approx(31.0682, abs=1e-4)  # Case 0 at n = 50


def test_fatrop_needs_a_gap_closing_transcription():
    planner = InterceptPlanner(PlannerConfig(scheme="trapezoidal", dynamics="explicit",
                                             segments=10, max_obstacles=0, nlp_solver="fatrop"))
    assert planner.nlp_solver == "ipopt"  # explicit trapezoidal: F is implicit in x_{k+1}
    assert planner.solve(paper_request(0.0), warm=False).converged  # n = 10: misses


def test_an_unusable_cache_directory_falls_back_to_sx(tmp_path, monkeypatch, caplog):
    blocked = tmp_path / "a_file"
    blocked.write_text("not a directory")
    monkeypatch.setenv("DCNLP_CACHE_DIR", str(blocked / "cache"))
    with caplog.at_level(logging.WARNING, logger="dcnlp_planner.core"):
        planner = InterceptPlanner(PlannerConfig(segments=11, max_obstacles=0))
    assert planner.derivatives == "sx"
    assert "cannot create the derivative cache" in caplog.text and "DCNLP_CACHE_DIR" in caplog.text
    assert planner.solve(paper_request(0.0), warm=False).converged  # n = 11: misses


@pytest.mark.parametrize("name", ["forward_dynamics", "inverse_dynamics", "fk"])
def test_the_arms_numeric_functions_equal_its_symbolic_ones(tmp_path, monkeypatch, name):
    """Compiled for an update's path (stacked columns), bit for bit; SX without a compiler."""
    from dcnlp_planner.core.model import ArmModel
    monkeypatch.setenv("DCNLP_CACHE_DIR", str(tmp_path / "cache"))
    rng = np.random.default_rng(4)
    args = {"forward_dynamics": (rng.normal(size=(6, 90)), rng.normal(size=(3, 90)), 9.81),
            "inverse_dynamics": (*rng.normal(size=(3, 3, 31)), 9.81),
            "fk": (rng.normal(size=(3, 31)),)}[name]
    model = ArmModel()
    fast = model.numeric(name)
    assert fast.class_name() == "External" and model.numeric(name) is fast
    want = getattr(model, name)(*args)
    got = fast(*args)
    for a, b in zip(want if isinstance(want, tuple) else (want,),
                    got if isinstance(got, tuple) else (got,)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv("DCNLP_CACHE_DIR", str(tmp_path / "other"))
    plain = ArmModel()
    assert plain.numeric(name) is getattr(plain, name)


def test_a_buffered_function_returns_what_a_plain_call_does():
    """Sparse and dense inputs and outputs, matrices in column-major order, scalars."""
    from dcnlp_planner.core.compiled import BufferedFunction
    x, s = ca.SX.sym("x", 3), ca.SX.sym("s")
    low = ca.SX.sym("L", ca.Sparsity.lower(3))
    fn = ca.Function("f", [x, low, s], [ca.mtimes(low, x) * s, low.T, ca.vertcat(x[0], 0, x[2])])
    rng = np.random.default_rng(2)
    buffered = BufferedFunction(fn)
    for _ in range(3):  # the buffers are reused: each call's answer is its own
        a, m, k = rng.normal(size=3), rng.normal(size=(3, 3)), float(rng.normal())
        got = buffered(a, m, k)
        want = [np.asarray(ca.densify(o)).ravel(order="F") for o in fn(a, ca.DM(m), k)]
        assert len(got) == 3 and all(g.shape == w.shape for g, w in zip(got, want))
        assert all(np.array_equal(g, w) for g, w in zip(got, want))
    kept = buffered(a, m, k)[0]
    buffered(np.zeros(3), m, k)
    assert np.array_equal(kept, want[0])  # a result is a copy, not the buffer
    with pytest.raises(TypeError, match="takes 3 arguments"):
        buffered(a, m)


def test_the_arms_stacked_evaluations_equal_its_symbolic_functions():
    """ArmModel.evaluate maps a function over columns, built once per width."""
    from dcnlp_planner.core.model import ArmModel
    model = ArmModel()
    rng = np.random.default_rng(5)
    x, u = rng.normal(size=(6, 40)), rng.normal(size=(3, 40))
    (xdot,) = model.evaluate("forward_dynamics", x, u, 9.81)
    assert xdot.shape == (6, 40)
    assert np.allclose(xdot, np.asarray(model.forward_dynamics(x, u, 9.81)), atol=1e-12)
    q = rng.normal(size=3)
    assert np.allclose(model.end_effector(q), np.asarray(model.fk(q)[2]).ravel(), atol=1e-14)
    want = np.array([np.asarray(p).ravel() for p in model.fk(q)])
    assert np.allclose(model.points(q), want, atol=1e-14)
    assert model.end_effectors(np.vstack([q, 2 * q])).shape == (2, 3)
    assert ("forward_dynamics", 40) in model._buffered


def test_the_cache_key_tells_functions_apart_that_share_names_and_patterns():
    from dcnlp_planner.core.compiled import fingerprint
    x = ca.SX.sym("x", 3)

    def build(gain):
        return ca.Function("f", [x], [gain * ca.sin(x) + ca.dot(x, x)])
    assert fingerprint([build(2.0)]) == fingerprint([build(2.0)])  # rebuilt: the same key
    # Same name, sparsity and instruction count; only a constant differs.
    assert fingerprint([build(2.0)]) != fingerprint([build(2.0 + 1e-12)])
    assert fingerprint([build(2.0)]) != fingerprint([build(2.0), build(3.0)])
