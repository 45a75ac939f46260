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

"""Compiled stage-wise derivatives: the NLP's constraints, Jacobian and Hessian from C.

Every segment of the transcription has the same residual function of its own variables
``v_k = (x_k, u_k, z_k, x_{k+1}, t_f)``. Its value, Jacobian and Lagrangian Hessian are
generated once as C (a few thousand lines, whatever ``n``), compiled with the system's C
compiler and cached on disk under a fingerprint of the functions (below), so a second
start-up only loads a shared library. The NLP's functions are then thin MX graphs: one
mapped call per derivative over all segments and a constant sparse gather (Jacobian) or
sum (Hessian, where neighbouring segments share ``x_{k+1}`` and all share ``t_f``) into
the global pattern. Expanding the whole NLP into one SX graph instead costs about 10x more per
evaluation in CasADi's virtual machine, and as C it is too large to compile.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
import hashlib
import logging
import os
from pathlib import Path
import shutil
import subprocess
import tempfile
import threading

import casadi as ca
import numpy as np

from dcnlp_planner.errors import ConfigurationError

LOG = logging.getLogger(__name__)
_FLAGS = ("-fPIC", "-shared")


def cache_dir() -> Path:
    """Where compiled derivatives are kept: ``$DCNLP_CACHE_DIR``, else the XDG cache."""
    env = os.environ.get("DCNLP_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dcnlp_planner"


def compiler() -> str | None:
    """Return the C compiler to use (``$CC``, else cc or gcc), or None when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    return None


def fingerprint(functions: list[ca.Function]) -> str:
    """Return a digest that tells ``functions`` apart from any others: the cache's key.

    Their names, sparsity patterns, instruction counts, and their outputs at one fixed
    pseudo-random input. Generating their C only to hash it took 0.6-0.7 s for each
    gap-closing NLP at n = 30, most of a node's start-up when the library was cached; this
    takes a few ms. Two different functions agreeing in all of it would have to give the
    same outputs, bit for bit, at a random point.
    """
    digest = hashlib.sha256()
    rng = np.random.default_rng(20261217)
    for f in functions:
        digest.update(f"{f.name()}|{f.n_instructions()}|{f.n_in()}|{f.n_out()}".encode())
        args = []
        for i in range(f.n_in()):
            sp = f.sparsity_in(i)
            digest.update(_pattern(sp))
            args.append(ca.DM(sp, rng.uniform(-1.0, 1.0, sp.nnz())))
        for i, out in enumerate(f.call(args)):
            digest.update(_pattern(f.sparsity_out(i)))
            digest.update(np.asarray(out.nonzeros(), dtype=float).tobytes())
    return digest.hexdigest()


def _pattern(sp: ca.Sparsity) -> bytes:
    return (f"{sp.size1()}x{sp.size2()}:".encode() + np.asarray(sp.colind(), np.int64).tobytes()
            + np.asarray(sp.row(), np.int64).tobytes())


def compile_functions(name: str, functions: list[ca.Function],
                      optimization: str = "-O2") -> tuple[dict, bool]:
    """Compile ``functions`` to C (or reuse the cached library) and load it.

    ``optimization``: gcc's level. Returns ({name: external Function}, whether the library
    came from the cache). Raises :class:`ConfigurationError` when no C compiler works.
    """
    cc = compiler()
    if cc is None:
        raise ConfigurationError("no C compiler (cc or gcc, or $CC) found to compile the NLP's "
                                 "derivatives: install gcc, or set derivatives to 'sx'")
    flags = (optimization, *_FLAGS)
    key = hashlib.sha256((fingerprint(functions) + cc + " ".join(flags)
                          + ca.__version__).encode())
    directory = cache_dir()
    library = directory / f"{name}_{key.hexdigest()[:20]}.so"
    cached = library.is_file()
    if not cached:
        with _compile_lock(library):
            # Another process may have compiled it while this one waited for the lock.
            cached = library.is_file()
            if not cached:
                _compile(name, functions, cc, flags, library)
    return {f.name(): ca.external(f.name(), str(library)) for f in functions}, cached


@contextlib.contextmanager
def _compile_lock(library: Path):
    """Hold an exclusive lock on ``library``'s lock file while it is compiled.

    Processes that start together on an empty cache (a launch file's nodes, a test run's
    workers) would otherwise each compile the same library, seconds to a minute of a
    core apiece. The lock is the kernel's (``flock``): a process that dies holding it
    releases it. Without ``fcntl`` (not POSIX) each compiles, as before.
    """
    directory = library.parent
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigurationError(f"cannot create the derivative cache {directory}: "
                                 f"{err.strerror or err} (set DCNLP_CACHE_DIR)") from err
    try:
        import fcntl
    except ImportError:
        yield
        return
    try:
        handle = open(library.with_suffix(".lock"), "a")
    except OSError:
        yield  # a read-only lock file: compile without it
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _compile(name: str, functions: list[ca.Function], cc: str, flags: tuple,
             library: Path) -> None:
    """Generate ``functions``' C, compile it into ``library`` (atomically)."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
        c_file = Path(tmp) / f"{name}.c"
        c_file.write_text(source)
        out = Path(tmp) / library.name
        proc = subprocess.run([cc, *flags, str(c_file), "-o", str(out), "-lm"],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise ConfigurationError(f"compiling the NLP's derivatives with {cc} failed: "
                                     f"{proc.stderr.strip()[-500:]} (set derivatives to "
                                     "'sx' to run without a compiler)")
        # Atomic: a process that does not take the lock sees the whole library or none.
        os.replace(out, library)
    LOG.info("compiled NLP derivatives into %s", library)


def compiled_or_virtual(fn: ca.Function, purpose: str) -> ca.Function:
    """Return ``fn`` compiled to C (cached on disk), or ``fn`` itself when no compiler works.

    For the small numeric functions of an update's path (dynamics, kinematics, the open-loop
    check's step): CasADi's virtual machine evaluates them 5-10x slower than their C.
    ``purpose`` names what then runs slower, in the warning.
    """
    try:
        return compile_functions(fn.name(), [fn])[0][fn.name()]
    except ConfigurationError as err:
        LOG.warning("%s; %s runs in CasADi's virtual machine", err, purpose)
        return fn


def sparse_from_triplets(nrow: int, ncol: int, rows, cols, values: ca.MX) -> ca.MX:
    """Sparse ``nrow x ncol`` MX whose entry ``(rows[t], cols[t])`` is ``values[t]``.

    Entries given more than once are summed (one constant sparse matrix-vector product);
    when every entry is given once, the values are only gathered into the pattern's order.
    """
    rows, cols = np.asarray(rows).tolist(), np.asarray(cols).tolist()
    pattern, mapping = ca.Sparsity.triplet(nrow, ncol, rows, cols, True)
    mapping = np.asarray(mapping)
    if pattern.nnz() == mapping.size:
        return ca.MX(pattern, values[np.argsort(mapping).tolist()])
    summing = ca.DM(ca.Sparsity.triplet(pattern.nnz(), mapping.size, mapping.tolist(),
                                        list(range(mapping.size))), 1.0)
    return ca.MX(pattern, ca.mtimes(summing, values))


def hessian_triplets(block: ca.Sparsity, index: np.ndarray, end_block: ca.Sparsity,
                     end_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns in w of every stage's Hessian block, then of the end block's.

    ``index[:, k]`` says where stage k's local variables live in w; the order is that of
    the blocks' nonzeros stage after stage, as a mapped call returns them.
    """
    hr, hc = (np.array(a, dtype=int) for a in block.get_triplet())
    tr, tc = (np.array(a, dtype=int) for a in end_block.get_triplet())
    return (np.concatenate([index[hr, :].T.ravel(), end_index[tr]]),
            np.concatenate([index[hc, :].T.ravel(), end_index[tc]]))


@dataclass(frozen=True)
class CompiledNlp:
    """The NLP as MX functions over compiled stage derivatives, ready for ``nlpsol``."""

    nlp: dict
    options: dict
    constraints: ca.Function
    cached: bool


def stage_parameters(pm: ca.MX, n: int) -> ca.MX:
    """Every stage's parameters from the NLP's ``pm``, one column a stage.

    Gravity and the obstacle slots (``pm[12:]``), then the ball's release (``pm[6:12]``) and
    the stage's index: a stage knows its time, and so where the ball is, by its column.
    """
    return ca.vertcat(ca.repmat(pm[12:], 1, n), ca.repmat(pm[6:12], 1, n),
                      ca.DM(np.arange(n, dtype=float)).T)


def build_compiled_nlp(stage: ca.Function, terminal: ca.Function, segments: int,
                       n_params: int, name: str) -> CompiledNlp:
    """Assemble the NLP of ``segments`` copies of ``stage`` plus start and end constraints.

    ``stage(v, ps) -> (g_k, f_k)`` with ``v`` the segment's 31-odd variables (layout in the
    module docstring) and ``ps`` a stage's column of :func:`stage_parameters`;
    ``terminal(x_N, t_f, p) -> c`` is the intercept constraint. The decision vector and
    constraint order are those of :class:`InterceptPlanner`: stage-wise ``[x_k, u_k,
    z_k]``, then ``x_N``, ``t_f``; constraints ``[x_0 - x_start, (g_0), ..., (g_{n-1}),
    c]``.
    """
    n = segments
    n_v = stage.size1_in(0)
    s = n_v - 7
    n_gs = stage.size1_out(0)
    n_w = n * s + 7

    v = ca.SX.sym("v", n_v)
    ps = ca.SX.sym("ps", stage.size1_in(1))
    lam = ca.SX.sym("lam", n_gs)
    sigma = ca.SX.sym("sigma")
    g_k, f_k = stage(v, ps)
    lagrangian = sigma * f_k + ca.dot(lam, g_k)
    hess_k = ca.triu(ca.hessian(lagrangian, v)[0])
    x_n, tf, p = ca.SX.sym("x_n", 6), ca.SX.sym("tf"), ca.SX.sym("p", n_params)
    c = terminal(x_n, tf, p)
    lam_c = ca.SX.sym("lam_c", c.shape[0])
    end = ca.vertcat(x_n, tf)
    fns = [
        ca.Function(f"{name}_g", [v, ps], [g_k]),
        ca.Function(f"{name}_jac", [v, ps], [ca.jacobian(g_k, v)]),
        ca.Function(f"{name}_hess", [v, ps, lam, sigma], [hess_k]),
        ca.Function(f"{name}_end_g", [end, p], [c]),
        ca.Function(f"{name}_end_jac", [end, p], [ca.jacobian(c, end)]),
        ca.Function(f"{name}_end_hess", [end, p, lam_c],
                    [ca.triu(ca.hessian(ca.dot(lam_c, c), end)[0])]),
    ]
    ext, cached = compile_functions(name, fns)
    sp = {f.name(): f.sparsity_out(0) for f in fns}

    # Where each segment's variables live in w: column k of `index`.
    k = np.arange(n)
    index = np.vstack([k * s + i for i in range(s)] + [(k + 1) * s + i for i in range(6)]
                      + [np.full(n, n * s + 6)])
    end_index = np.arange(n * s, n * s + 7)

    w = ca.MX.sym("w", n_w)
    pm = ca.MX.sym("p", n_params)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", 6 + n * n_gs + lam_c.shape[0])
    big_v = ca.reshape(w[index.ravel(order="F").tolist()], n_v, n)
    p_stage = stage_parameters(pm, n)
    w_end = w[end_index.tolist()]
    g_stages = ext[f"{name}_g"].map(n)(big_v, p_stage)
    g_all = ca.vertcat(w[0:6] - pm[0:6], ca.vec(g_stages), ext[f"{name}_end_g"](w_end, pm))
    u = ca.reshape(w[(index[6:9, :]).ravel(order="F").tolist()], 3, n)
    cost = 0.5 * w[n_w - 1] / n * ca.sumsqr(u)

    # Jacobian: every (row, column) belongs to one segment, so a gather suffices.
    jac_block = sp[f"{name}_jac"]
    jr, jc = (np.array(a, dtype=int) for a in jac_block.get_triplet())
    end_block = sp[f"{name}_end_jac"]
    er, ec = (np.array(a, dtype=int) for a in end_block.get_triplet())
    rows = np.concatenate([np.arange(6), (6 + k[:, None] * n_gs + jr[None, :]).ravel(),
                           6 + n * n_gs + er])
    cols = np.concatenate([np.arange(6), index[jc, :].T.ravel(), end_index[ec]])
    jac_blocks = ext[f"{name}_jac"].map(n)(big_v, p_stage)
    values = ca.vertcat(ca.DM.ones(6), jac_blocks.nz[:],
                        ext[f"{name}_end_jac"](w_end, pm).nz[:])
    jac = sparse_from_triplets(lam_g.shape[0], n_w, rows, cols, values)

    # Hessian (upper triangle): segments overlap at x_{k+1} and t_f, so entries are summed.
    h_rows, h_cols = hessian_triplets(sp[f"{name}_hess"], index, sp[f"{name}_end_hess"],
                                      end_index)
    # Both index maps increase with the local index, so local upper triangles stay upper.
    assert np.all(h_rows <= h_cols)
    lam_stages = ca.reshape(lam_g[6:6 + n * n_gs], n_gs, n)
    hess_blocks = ext[f"{name}_hess"].map(n)(big_v, p_stage, lam_stages, lam_f)
    h_values = ca.vertcat(hess_blocks.nz[:],
                          ext[f"{name}_end_hess"](w_end, pm, lam_g[6 + n * n_gs:]).nz[:])
    hess = sparse_from_triplets(n_w, n_w, h_rows, h_cols, h_values)

    nlp = {"x": w, "p": pm, "f": cost, "g": g_all}
    options = {
        "jac_g": ca.Function("nlp_jac_g", [w, pm], [g_all, jac], ["x", "p"], ["g", "jac_g_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [w, pm, lam_f, lam_g], [hess],
                                ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
        # The base class would recompute f, g and the multipliers after IPOPT by
        # differentiating the compiled calls, which have no derivatives; IPOPT's own are used.
        "no_nlp_grad": True, "calc_lam_p": False, "calc_lam_x": False, "calc_f": False,
        "calc_g": False,
    }
    return CompiledNlp(nlp, options, ca.Function("constraints", [w, pm], [g_all]), cached)


class BufferedFunction:
    """A CasADi Function called through its zero-copy buffer, dense arrays in and out.

    ``Function.__call__`` converts every numpy argument to a DM and every result back:
    0.3-0.5 ms a call for an update's vectors of 600-800 numbers (measured at n = 30),
    where the compiled C of ``to_gap_multipliers`` takes 0.04 ms. Here the arguments are
    copied into arrays the buffer points at, and the results are copied out of others. An
    update calls a handful of these, so that overhead was a third of its time.

    Arguments are array-likes whose numbers, in column-major order, fill the input's dense
    shape (a scalar, a vector, a matrix); entries outside a sparse input's pattern are
    ignored. Results are dense 1-D arrays in column-major order. Calls are serialised: the
    buffers are shared.
    """

    def __init__(self, fn: ca.Function) -> None:
        self.function = fn
        self._buffer, self._eval = fn.buffer()
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._results = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        # Column-major positions of the nonzeros, None where every entry is one.
        self._arg_nz = [_nonzeros(fn.sparsity_in(i)) for i in range(fn.n_in())]
        self._res_nz = [_nonzeros(fn.sparsity_out(i)) for i in range(fn.n_out())]
        self._res_size = [fn.sparsity_out(i).numel() for i in range(fn.n_out())]
        for i, arg in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(arg))
        for i, res in enumerate(self._results):
            self._buffer.set_res(i, memoryview(res))
        self._lock = threading.Lock()

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        if len(args) != len(self._args):
            raise TypeError(f"{self.function.name()} takes {len(self._args)} arguments, "
                            f"got {len(args)}")
        with self._lock:
            for dst, nz, arg in zip(self._args, self._arg_nz, args):
                flat = np.ravel(arg, order="F")
                dst[:] = flat if nz is None else flat[nz]
            self._eval()
            out = []
            for res, nz, size in zip(self._results, self._res_nz, self._res_size):
                if nz is None:
                    out.append(res.copy())
                else:
                    full = np.zeros(size)
                    full[nz] = res
                    out.append(full)
            return tuple(out)


def _nonzeros(sp: ca.Sparsity) -> np.ndarray | None:
    """Column-major linear indices of ``sp``'s nonzeros; None for a dense pattern."""
    if sp.is_dense():
        return None
    rows, cols = (np.asarray(a, dtype=int) for a in sp.get_triplet())
    return cols * sp.size1() + rows
