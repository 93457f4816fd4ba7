"""Compiler spike, numba against JAX for a compiled hot path: ``python -m studies.compiler_spike``.

One call = (a) spring-damper forces (n = 95, 8 springs), (b) a block lower-triangular solve
(blocks 6, 3, 18, 18, 18, 18; 15 right-hand sides), (c) Mbar = R^T M R (R 95 x 14, M of
3x3 blocks) and its Cholesky solve, (d) a Kalman gain (28 states, 20 channels, Joseph form);
in plain numpy (the reference), numba ``@njit(cache=True)`` and ``jax.jit`` (float64, CPU,
one thread, synchronous dispatch, sequential op schedule), timed side by side in one
process: call by call in interleaved rounds, medians. Import and cold / warm compile times
come from fresh subprocesses with an empty / the same cache folder (JAX there with the
briefed XLA_FLAGS and default dispatch, whose whole-call time it also reports). The last section checks a numba loop
over first-class functions. Prints markdown to stdout and writes nothing else (the caches
live in temporary folders). Without JAX it measures numba only.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType

import numpy as np
import scipy.linalg

warnings.filterwarnings("ignore", message=".*First-class function type feature is experimental")
try:
    import numba
except ImportError:
    numba = None
if numba and not os.environ.get("NUMBA_CACHE_DIR"):   # never numba's default, __pycache__ beside this file
    _NUMBA_TMP = tempfile.TemporaryDirectory(prefix="spike-numba-")
    os.environ["NUMBA_CACHE_DIR"] = numba.config.CACHE_DIR = _NUMBA_TMP.name    # numba may be imported already

XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"   # as briefed
#: else XLA runs independent ops of one call concurrently: thread hand-offs cost ~4x here
XLA_FLAGS_TUNED = XLA_FLAGS + " --xla_cpu_enable_concurrency_optimized_scheduler=false"
N, NS, NR, NX, NY, NRHS = 95, 8, 14, 28, 20, 15
SIZES_B = (6, 3, 18, 18, 18, 18)
COUPLINGS = ((1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (2, 1), (3, 1), (4, 2), (5, 3))
FC_SIG = "void(float64[::1], float64[::1], float64[::1], float64[::1], int64[::1])"
ARGS = {"a": "G g0 q qd pre k c L0 Q0", "b": "A off ci cj B", "c": "M R b", "d": "P C Rd"}
ROOT = Path(__file__).resolve().parents[1]
_njit = numba.njit(cache=True) if numba else (lambda f: f)
_njit_sig = numba.njit(FC_SIG, cache=True) if numba else (lambda f: f)


def make_data(seed: int) -> dict[str, np.ndarray]:
    """Seeded inputs at the car's sizes, in every storage the three versions use.

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    dict of str to numpy.ndarray
        C-contiguous float64 / int64 arrays, named as in :data:`ARGS`.
    """
    rng = np.random.default_rng(seed)
    d = {"idx": np.array([rng.choice(np.arange(0, N - 2, 3), 2, replace=False) for _ in range(NS)]),
         "coef": np.column_stack([rng.uniform(0.5, 1.5, NS), -rng.uniform(0.5, 1.5, NS)]),
         "G": np.zeros((3 * NS, N))}
    for s, t in np.ndindex(NS, 2):             # d_s = sum_t coef[s, t] q[idx[s, t]:+3] + g0_s
        d["G"][3 * s:3 * s + 3, d["idx"][s, t]:d["idx"][s, t] + 3] += d["coef"][s, t] * np.eye(3)
    d.update(g0=rng.uniform(0.5, 1.5, 3 * NS), q=0.1 * rng.normal(size=N), qd=rng.normal(size=N),
             pre=rng.uniform(1e2, 1e3, NS), k=rng.uniform(1e4, 5e4, NS), c=rng.uniform(1e2, 1e3, NS),
             L0=rng.uniform(1.0, 2.0, NS), Q0=rng.normal(size=N))
    off = np.concatenate([[0], np.cumsum(SIZES_B)]).astype(np.int64)
    A = np.zeros((off[-1], off[-1]))
    for i, n in enumerate(SIZES_B):
        A[off[i]:off[i + 1], off[i]:off[i + 1]] = rng.uniform(-1, 1, (n, n)) + 5 * np.eye(n)
    for i, j in COUPLINGS:
        A[off[i]:off[i + 1], off[j]:off[j + 1]] = rng.uniform(-1, 1, (SIZES_B[i], SIZES_B[j]))
    d.update(A=A, off=off, ci=np.array([i for i, _ in COUPLINGS]), cj=np.array([j for _, j in COUPLINGS]),
             B=rng.normal(size=(off[-1], NRHS)))
    M = np.zeros((96, 96))                     # 32 x 32 blocks of 3x3, ~30 % nonzero, cut to 95
    for I, J in np.ndindex(32, 32):
        if J > I and rng.random() < 0.3 or I == J:
            blk = rng.uniform(-1, 1, (3, 3))
            M[3 * I:3 * I + 3, 3 * J:3 * J + 3] = blk + blk.T if I == J else blk
            M[3 * J:3 * J + 3, 3 * I:3 * I + 3] = M[3 * I:3 * I + 3, 3 * J:3 * J + 3].T
    M = M[:N, :N] + np.diag(np.abs(M[:N, :N]).sum(axis=1) + 1.0)      # diagonally dominant: SPD
    X = rng.normal(size=(NX, NX))
    d.update(M=M, R=rng.normal(size=(N, NR)), b=rng.normal(size=NR), P=X @ X.T / NX + 0.1 * np.eye(NX),
             C=rng.normal(size=(NY, NX)), Rd=rng.uniform(0.1, 1.0, NY))
    return {key: np.ascontiguousarray(v) for key, v in d.items()}


def piece_args(data: dict[str, np.ndarray], tool: str) -> dict[str, tuple]:
    """Arguments of pieces a-d; numba's (a) takes index/coefficient lists, not G."""
    # numba's (b) takes the block structure as arrays, numpy's and JAX's as Python constants
    names = dict(ARGS, a=ARGS["a"].replace("G", "idx coef")) if tool == "numba" else dict(ARGS, b="A B")
    return {p: tuple(data[x] for x in v.split()) for p, v in names.items()}


def whole_args(data: dict[str, np.ndarray], tool: str) -> tuple:
    """The arguments of the whole call, pieces a-d in order."""
    return sum(piece_args(data, tool).values(), ())


def springs(xp: ModuleType, G, g0, q, qd, pre, k, c, L0, Q0):
    """(a) in numpy or ``jax.numpy`` (``xp``): generalized forces of the springs, G dense."""
    d = (G @ q + g0).reshape(-1, 3)
    L = xp.sqrt((d * d).sum(axis=1))
    u = d / L[:, None]
    F = pre + k * (L0 - L) - c * (u * (G @ qd).reshape(-1, 3)).sum(axis=1)
    return Q0 + G.T @ (F[:, None] * u).ravel()


def block_solve(xp: ModuleType, A, B):
    """(b): block forward substitution, each diagonal block by ``xp.linalg.solve`` (getrf + getrs)."""
    off, xs = np.concatenate([[0], np.cumsum(SIZES_B)]), []
    for i in range(len(SIZES_B)):
        r = slice(off[i], off[i + 1])
        xs.append(xp.linalg.solve(A[r, r], B[r] - sum(A[r, off[j]:off[j + 1]] @ xs[j] for i_, j in COUPLINGS
                                                       if i_ == i)))
    return xp.concatenate(xs)


def reduced(sl: ModuleType, M, R, b):
    """(c) with ``scipy.linalg`` or ``jax.scipy.linalg`` (``sl``)."""
    return sl.cho_solve(sl.cho_factor(R.T @ (M @ R), check_finite=False), b, check_finite=False)


def kalman(xp: ModuleType, P, C, Rd):
    """(d): gain and Joseph-form covariance update."""
    PCt = P @ C.T
    K = xp.linalg.solve(C @ PCt + xp.diag(Rd), PCt.T).T
    IKC = xp.eye(P.shape[0]) - K @ C
    return K, IKC @ P @ IKC.T + (K * Rd) @ K.T


def shared_pieces(xp: ModuleType, sl: ModuleType) -> dict[str, Callable]:
    """Pieces a-d and the whole call on numpy / scipy or ``jax.numpy`` / ``jax.scipy``."""
    pieces = dict(a=partial(springs, xp), b=partial(block_solve, xp), c=partial(reduced, sl), d=partial(kalman, xp))
    return dict(pieces, call=lambda *x: (pieces["a"](*x[:9]), pieces["b"](*x[9:11]), pieces["c"](*x[11:14]))
                + pieces["d"](*x[14:]))


@_njit
def nb_springs(idx, coef, g0, q, qd, pre, k, c, L0, Q0):
    """(a) in numba, G as ``coef[s, t] * q[idx[s, t]:+3]`` terms."""
    Q, d, v = Q0.copy(), np.empty(3), np.empty(3)
    for s in range(idx.shape[0]):
        d[:], v[:] = g0[3 * s:3 * s + 3], 0.0
        for t in range(idx.shape[1]):
            for e in range(3):
                d[e] += coef[s, t] * q[idx[s, t] + e]
                v[e] += coef[s, t] * qd[idx[s, t] + e]
        L = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        F = pre[s] + k[s] * (L0[s] - L) - c[s] * (d[0] * v[0] + d[1] * v[1] + d[2] * v[2]) / L
        for t in range(idx.shape[1]):
            for e in range(3):
                Q[idx[s, t] + e] += coef[s, t] * F * d[e] / L
    return Q


@_njit
def _lu_solve(a, b):
    """Overwrite ``a`` by its LU factors (partial pivoting) and ``b`` (2-D) by the solution."""
    n, m = b.shape
    for j in range(n):
        p = j
        for i in range(j + 1, n):
            if abs(a[i, j]) > abs(a[p, j]):
                p = i
        for col in range(n):
            a[j, col], a[p, col] = a[p, col], a[j, col]
        for col in range(m):
            b[j, col], b[p, col] = b[p, col], b[j, col]
        aj, bj = a[j], b[j]                  # row views: the inner loops vectorize
        for i in range(j + 1, n):
            ai, bi = a[i], b[i]
            ai[j] /= aj[j]
            for col in range(j + 1, n):
                ai[col] -= ai[j] * aj[col]
            for col in range(m):
                bi[col] -= ai[j] * bj[col]
    for i in range(n - 1, -1, -1):
        bi = b[i]
        for j in range(i + 1, n):
            bj = b[j]
            for col in range(m):
                bi[col] -= a[i, j] * bj[col]
        for col in range(m):
            bi[col] /= a[i, i]


@_njit
def _coupled_rhs(A, off, ci, cj, B, X, i):
    """B_i minus the coupling blocks A_ij X_j of block row ``i``."""
    rhs = B[off[i]:off[i + 1]].copy()
    for m in range(ci.size):
        if ci[m] == i:
            for r in range(rhs.shape[0]):
                row = rhs[r]
                for s in range(off[cj[m]], off[cj[m] + 1]):
                    f, xs = A[off[i] + r, s], X[s]
                    for col in range(B.shape[1]):
                        row[col] -= f * xs[col]
    return rhs


@_njit
def nb_block_solve(A, off, ci, cj, B):
    """(b) in numba with its own LU (:func:`_lu_solve`)."""
    X = np.empty_like(B)
    for i in range(off.size - 1):
        rhs = _coupled_rhs(A, off, ci, cj, B, X, i)
        _lu_solve(A[off[i]:off[i + 1], off[i]:off[i + 1]].copy(), rhs)
        X[off[i]:off[i + 1]] = rhs
    return X


@_njit
def nb_block_solve_linalg(A, off, ci, cj, B):
    """(b) in numba with ``np.linalg.solve`` (LAPACK gesv) per block."""
    X = np.empty_like(B)
    for i in range(off.size - 1):
        X[off[i]:off[i + 1]] = np.linalg.solve(A[off[i]:off[i + 1], off[i]:off[i + 1]],
                                               _coupled_rhs(A, off, ci, cj, B, X, i))
    return X


@_njit
def _cho_solve(a, b):
    """Solve ``a x = b`` (a SPD, b 2-D) through a = L L^T; returns x."""
    n, m = b.shape
    L, x = np.zeros_like(a), b.copy()
    for j in range(n):
        for i in range(j, n):
            t = a[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = np.sqrt(t) if i == j else t / L[j, j]
    for i in range(n):
        for j in range(i):
            for col in range(m):
                x[i, col] -= L[i, j] * x[j, col]
        x[i] /= L[i, i]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            for col in range(m):
                x[i, col] -= L[j, i] * x[j, col]
        x[i] /= L[i, i]
    return x


@_njit
def nb_reduced(M, R, b):
    """(c) in numba: dense BLAS products (3x faster here than a loop over M's nonzero blocks)."""
    return _cho_solve(R.T @ (M @ R), b.reshape(b.size, 1))[:, 0]


@_njit
def nb_kalman(P, C, Rd):
    """(d) in numba, S^-1 through :func:`_cho_solve`."""
    PCt = P @ C.T
    K = np.ascontiguousarray(_cho_solve(C @ PCt + np.diag(Rd), np.ascontiguousarray(PCt.T)).T)
    IKC = np.eye(P.shape[0]) - K @ C
    return K, IKC @ P @ IKC.T + (K * Rd) @ K.T


@_njit
def nb_call(idx, coef, g0, q, qd, pre, k, c, L0, Q0, A, off, ci, cj, B, M, R, b, P, C, Rd):
    """The whole call: (Q, X, x, K, P+)."""
    K, Pp = nb_kalman(P, C, Rd)
    return (nb_springs(idx, coef, g0, q, qd, pre, k, c, L0, Q0), nb_block_solve(A, off, ci, cj, B),
            nb_reduced(M, R, b), K, Pp)


@_njit
def nb_empty():
    """Nothing: the call overhead."""
    return None


@_njit
def nb_touch(*args):
    """The first argument: the overhead of unboxing the arguments."""
    return args[0]


@_njit_sig
def fc_spring(out, q, qd, par, idx):
    """A first-class force element: a linear spring."""
    f = par[0] * (q[idx[0]] - q[idx[1]])
    out[idx[0]] -= f
    out[idx[1]] += f


@_njit_sig
def fc_damper(out, q, qd, par, idx):
    """A first-class force element: a linear damper."""
    f = par[1] * (qd[idx[0]] - qd[idx[1]])
    out[idx[0]] -= f
    out[idx[1]] += f


@_njit_sig
def fc_tire(out, q, qd, par, idx):
    """A first-class force element: a linear tire slip force."""
    out[idx[2]] -= par[4] * qd[idx[2]]


@_njit
def fc_loop(fs, out, q, qd, par, idx, reps):
    """Call each function of ``fs`` (tuple or typed List), ``reps`` times."""
    for _ in range(reps):
        for f in fs:
            f(out, q, qd, par, idx)


@_njit
def fc_direct(out, q, qd, par, idx, reps):
    """The same calls as :func:`fc_loop`, written out."""
    for _ in range(reps):
        fc_spring(out, q, qd, par, idx)
        fc_damper(out, q, qd, par, idx)
        fc_tire(out, q, qd, par, idx)


def fc_args(reps: int) -> tuple:
    """The arguments after ``fs`` of :func:`fc_loop` (and all of :func:`fc_direct`)."""
    rng = np.random.default_rng(1)
    return (np.zeros(6), rng.normal(size=6), rng.normal(size=6), np.array([1e-3, 1e-4, 0.0, 0.0, 1e-4]),
            np.array([0, 3, 5]), reps)


def import_jax(cache_dir: str | None = None, tuned: bool = True) -> ModuleType | None:
    """JAX on the CPU in float64, optionally with a persistent compilation cache.

    Parameters
    ----------
    cache_dir : str, optional
        Folder of the persistent compilation cache (every compilation is stored).
    tuned : bool
        :data:`XLA_FLAGS_TUNED` and synchronous dispatch, else :data:`XLA_FLAGS` and JAX's
        default asynchronous dispatch. Either acts only before JAX's first computation.

    Returns
    -------
    module or None
        ``jax``, or None if it is not installed.
    """
    os.environ.update(XLA_FLAGS=XLA_FLAGS_TUNED if tuned else XLA_FLAGS, JAX_PLATFORMS="cpu")
    try:
        import jax
    except ImportError:
        return None
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_cpu_enable_async_dispatch", not tuned)
    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return jax


def jax_kernels(jax: ModuleType) -> dict[str, Callable]:
    """``jax.jit`` of pieces a-d, of the whole call, of an empty and of a pass-through function."""
    fns = dict(shared_pieces(jax.numpy, jax.scipy.linalg), empty=lambda: None, touch=lambda *x: x[0])
    return {name: jax.jit(f) for name, f in fns.items()}


def _median_us(fns: dict[str, Callable[[], object]], calls: int, block: int = 100) -> dict[str, float]:
    """Median µs per call of each function, timed call by call in interleaved rounds of ``block``."""
    times: dict[str, list[int]] = {name: [] for name in fns}
    for _ in range(3):                         # warm-up
        for f in fns.values():
            f()
    for _ in range(-(-calls // block)):
        for name, f in fns.items():
            t, clock = times[name], time.perf_counter_ns
            for _ in range(block):
                t0 = clock()
                f()
                t.append(clock() - t0)
    return {name: statistics.median(t) / 1e3 for name, t in times.items()}


def _batch_us(f: Callable[[], object], n: int = 1000, batches: int = 30) -> float:
    """Median over ``batches`` of the µs per call in a loop of ``n`` calls (for sub-µs calls)."""
    out = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


PROBE = """import json, os, sys, time
t0 = time.perf_counter()
import {lib}
t1 = time.perf_counter()
from studies import compiler_spike as s
data, out = s.make_data(0), {{}}
t2 = time.perf_counter()
if '{lib}' == 'numba':
    s.nb_call(*s.whole_args(data, 'numba'))
    t3 = time.perf_counter()
    s.fc_loop((s.fc_spring, s.fc_damper, s.fc_tire), *s.fc_args(1))
    out['fc_first_s'] = time.perf_counter() - t3
else:
    jax = s.import_jax(sys.argv[1], tuned=False)
    f, args = s.jax_kernels(jax)['call'], [jax.device_put(x) for x in s.whole_args(data, 'jax')]
    jax.block_until_ready(f(*args))
    t3 = time.perf_counter()
    out['default_call_us'] = s._median_us({{'f': lambda: jax.block_until_ready(f(*args))}}, 2000)['f']
out.update(import_s=t1 - t0, module_s=t2 - t1, first_call_s=t3 - t2,
           entries=sum(len(f) for _, _, f in os.walk(sys.argv[1])))
print(json.dumps(out))
"""


def _probe(lib: str, cache: str, numba_cache: str) -> dict[str, float]:
    """Run :data:`PROBE` in a fresh interpreter, counting numba's cache log lines (fc_*: FC section)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=numba_cache, NUMBA_DEBUG_CACHE="1", PYTHONDONTWRITEBYTECODE="1",
               OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(ROOT), XLA_FLAGS=XLA_FLAGS, JAX_PLATFORMS="cpu")
    run = subprocess.run([sys.executable, "-c", PROBE.format(lib=lib), cache], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True, timeout=900)
    lines = run.stdout.splitlines()
    out = json.loads(lines[-1])
    for what in ("saved", "loaded"):
        out[f"fc_{what}"] = sum(f"data {what}" in ln and ".fc_" in ln for ln in lines)
        out[f"all_{what}"] = sum(f"data {what}" in ln for ln in lines)
    return out


def _compile_probes(libs: list[str], repeats: int) -> dict[str, dict[str, dict[str, float]]]:
    """Cold (empty cache folder) then warm (same folder) fresh processes; medians of ``repeats``."""
    res: dict[str, dict[str, list[dict]]] = {lib: {"cold": [], "warm": []} for lib in libs}
    for _ in range(repeats):
        for lib in libs:
            with tempfile.TemporaryDirectory(prefix=f"spike-{lib}-") as tmp:
                cache = os.path.join(tmp, lib)
                for when in ("cold", "warm"):
                    res[lib][when].append(_probe(lib, cache, cache if lib == "numba" else tmp))
    return {lib: {when: {key: statistics.median(r[key] for r in runs) for key in runs[0]}
                  for when, runs in w.items()} for lib, w in res.items()}


def _table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    lines = [header, ["---"] * len(header)] + rows
    return "\n".join("| " + " | ".join(row) + " |" for row in lines) + "\n"


def _rel_err(ref: tuple, got: tuple) -> float:
    """Largest max-abs error relative to the reference's max-abs, over the outputs."""
    return max(float(np.max(np.abs(np.asarray(g) - r)) / np.max(np.abs(r))) for r, g in zip(ref, got))


def _fc_section() -> tuple[bool, dict[str, float], list[float]]:
    """Numba first-class functions: same result?, ns per element call, µs per call from Python."""
    fs = (fc_spring, fc_damper, fc_tire)
    typed = numba.typed.List.empty_list(numba.types.FunctionType(fc_spring.nopython_signatures[0]))
    for f in fs:
        typed.append(f)
    reps, a0, outs, rest = 200_000, fc_args(0), [fc_args(0)[0] for _ in range(3)], fc_args(200_000)[1:]
    loops = {"direct calls (LLVM inlines them)": lambda: fc_direct(outs[0], *rest),
             "through a tuple of first-class functions": lambda: fc_loop(fs, outs[1], *rest),
             "through a typed List of first-class functions": lambda: fc_loop(typed, outs[2], *rest)}
    ns = {k: _batch_us(f, 1, 9) * 1e3 / (len(fs) * reps) for k, f in loops.items()}
    same = all(np.allclose(o, outs[0], rtol=1e-12, atol=0) for o in outs)
    return same, ns, [_batch_us(lambda: fc_direct(*a0)), _batch_us(lambda: fc_loop(fs, *a0), 10),
                      _batch_us(lambda: fc_loop(typed, *a0))]


def main(argv: list[str] | None = None) -> int:
    """Measure and print the markdown report.

    Parameters
    ----------
    argv : list of str, optional
        ``--seed``, ``--calls``, ``--repeats`` (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code, 0.
    """
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        signal.signal(signal.SIGINT, signal.default_int_handler)   # studies/__init__ covers imports only
    parser = argparse.ArgumentParser(prog="python -m studies.compiler_spike", description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--calls", type=int, default=3000, help="timed calls of each candidate (>= 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="cold/warm subprocess pairs per library")
    args = parser.parse_args(argv)
    from threadpoolctl import threadpool_limits
    jax, data, calls = import_jax(), make_data(args.seed), max(args.calls, 2000)
    tools = ["numpy"] + ["numba"] * (numba is not None) + ["jax"] * (jax is not None)
    impl = {"numpy": shared_pieces(np, scipy.linalg), "jax": jax_kernels(jax) if jax else {},
            "numba": dict(a=nb_springs, b=nb_block_solve, c=nb_reduced, d=nb_kalman, call=nb_call)}
    pa = {x: piece_args(data, x) for x in tools}
    if jax:
        pa["jax"] = {p: tuple(jax.device_put(v) for v in a) for p, a in pa["jax"].items()}
    whole = {x: sum(pa[x].values(), ()) for x in tools}
    ref = impl["numpy"]["call"](*whole["numpy"])
    fns: dict[str, Callable[[], object]] = {"timer floor": lambda: None}
    for x in tools:
        sync = jax.block_until_ready if x == "jax" else (lambda out: out)
        for p in ("a", "b", "c", "d", "call"):
            fns[f"{p} {x}"] = lambda x=x, p=p, s=sync: s(impl[x][p](*(whole[x] if p == "call" else pa[x][p])))
    notes, over = [], {}
    with threadpool_limits(1):
        if numba:
            fns["b numba-linalg"] = lambda: nb_block_solve_linalg(*pa["numba"]["b"])
            err = _rel_err(ref[1:2], (nb_block_solve_linalg(*pa["numba"]["b"]),))
            notes.append(f"numba vs numpy, max relative error: {_rel_err(ref, nb_call(*whole['numba'])):.1e} "
                         f"(np.linalg.solve in njit: {err:.1e})")
            over["numba"] = (_batch_us(nb_empty), _batch_us(lambda: nb_touch(*whole["numba"])), len(whole["numba"]))
        if jax:
            npw, jk = whole_args(data, "jax"), impl["jax"]
            fns["jax numpy in/out"] = lambda: [np.asarray(o) for o in jk["call"](*npw)]
            out = jk["call"](*whole["jax"])
            notes.append(f"jax vs numpy, max relative error: {_rel_err(ref, out):.1e} (jax {jax.__version__}, "
                         f"dtypes {sorted({str(o.dtype) for o in out})})")
            over["jax"] = (_batch_us(jk["empty"]), _batch_us(lambda: jk["touch"](*whole["jax"])), len(whole["jax"]))
        t = _median_us(fns, calls)
        probes = _compile_probes(tools[1:], args.repeats)
        fc = _fc_section() if numba else None
    label = {"a": "(a) springs", "b": "(b) block LU solve", "c": "(c) R^T M R + Cholesky solve",
             "d": "(d) Kalman gain", "call": "whole call, one dispatch"}
    print(f"## Median µs per call ({calls} calls each, interleaved; 1 BLAS/XLA thread; float64)\n")
    print(_table(["piece"] + tools + [f"{x}/numpy" for x in tools[1:]], [
        [lbl] + [f"{t[f'{p} {x}']:.1f}" for x in tools] + [f"{t[f'{p} {x}'] / t[f'{p} numpy']:.2f}" for x in tools[1:]]
        for p, lbl in label.items()]))
    if numba:
        notes.insert(0, f"numba (b) with np.linalg.solve in njit, not its own LU: {t['b numba-linalg']:.1f} µs")
    notes.insert(1, f"jax whole call, numpy arrays in and out: {t['jax numpy in/out']:.1f} µs; with the briefed "
                 f"XLA_FLAGS only and JAX's default asynchronous dispatch (fresh process, not interleaved): "
                 f"{probes['jax']['warm']['default_call_us']:.1f} µs" if jax else "jax is not installed: numba only")
    notes.append(f"timer floor (an empty lambda timed the same way): {t['timer floor']:.2f} µs")
    print("".join(f"* {n}\n" for n in notes))
    p, c, w = probes, probes.get("numba", {}).get("cold"), probes.get("numba", {}).get("warm")
    print(f"## Call overhead, import and compile (subprocesses: median of {args.repeats})\n")
    print(_table(["measure"] + tools[1:], [[lbl] + [cell(x) for x in tools[1:]] for lbl, cell in (
        ("empty jitted function, no argument (µs per call)", lambda x: f"{over[x][0]:.3f}"),
        ("pass-through of the whole call's arguments (µs)", lambda x: f"{over[x][1]:.2f} ({over[x][2]} arrays)"),
        ("import of the library (s)", lambda x: f"{p[x]['cold']['import_s']:.2f}"),
        ("cold: first whole call, empty cache folder (s)", lambda x: f"{p[x]['cold']['first_call_s']:.2f}"),
        ("warm: first whole call, new process, same folder (s)", lambda x: f"{p[x]['warm']['first_call_s']:.3f}"),
        ("files in the cache folder after cold / warm", lambda x: f"{p[x]['cold']['entries']:.0f} / "
                                                                 f"{p[x]['warm']['entries']:.0f}"))]))
    if fc:
        print(f"## numba: a loop over first-class functions `@njit(\"{FC_SIG}\", cache=True)`\n")
        print(_table(["check", "result"], [
            ["(1) works: tuple and typed List give the direct calls' result", "yes" if fc[0] else "NO"],
            ["(2) fc_* cache entries saved / loaded: cold process", f"{c['fc_saved']:.0f} / {c['fc_loaded']:.0f}"],
            ["(2) fc_* cache entries saved / loaded: warm process", f"{w['fc_saved']:.0f} / {w['fc_loaded']:.0f}"],
            ["(2) import of this module (3 eager compiles), cold / warm (s)",
             f"{c['module_s']:.2f} / {w['module_s']:.2f}"],
            ["(2) first call of the loop over the tuple, cold / warm (ms)",
             f"{c['fc_first_s'] * 1e3:.1f} / {w['fc_first_s'] * 1e3:.1f}"],
            ["all numba entries saved / loaded: cold, warm",
             f"{c['all_saved']:.0f}/{c['all_loaded']:.0f}, {w['all_saved']:.0f}/{w['all_loaded']:.0f}"]]
            + [[f"(3) ns per element call, {k}", f"{v:.2f}"] for k, v in fc[1].items()]
            + [["(3) µs per call from Python into njit: direct / tuple / typed List argument",
                " / ".join(f"{v:.2f}" for v in fc[2])]]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
