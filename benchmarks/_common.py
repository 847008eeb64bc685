"""What the benchmark scripts share: options, machine line, timing, and the plain scipy plant.

Imported by ``bench_*.py`` as a sibling module (a script's folder is on ``sys.path``). It imports
nothing heavy at module level: :func:`parse_args` must set the BLAS thread variables before numpy
is first imported, so numpy, scipy, CasADi and the library are imported inside the functions.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import statistics
import time
from typing import Any, Callable, NamedTuple

BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


# --------------------------------------------------------------------------------------------
# options (before numpy loads)
# --------------------------------------------------------------------------------------------

def make_parser(doc: str, quick_help: str, repeats_help: str, seed_help: str) -> argparse.ArgumentParser:
    """The options every benchmark has: ``--quick --strict --repeats --seed --blas-threads``.

    ``doc`` is the script's ``__doc__`` (its first line is the description); a script adds its own
    options to the parser it gets back, then calls :func:`parse_args`.
    """
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target fails")
    parser.add_argument("--repeats", type=int, default=None, help=repeats_help)
    parser.add_argument("--seed", type=int, default=2026, help=seed_help)
    parser.add_argument("--blas-threads", type=int, default=None,
                        help="set OPENBLAS/OMP/MKL_NUM_THREADS before numpy loads (default: leave the environment)")
    return parser


def parse_args(parser: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """Parse the options and apply ``--blas-threads`` (call it before numpy is imported)."""
    args = parser.parse_args(argv)
    if args.blas_threads is not None:
        for var in BLAS_VARIABLES:
            os.environ[var] = str(args.blas_threads)
    return args


def add_cold_cache_option(parser: argparse.ArgumentParser, first: str) -> None:
    """``--cold-cache``: time the first ``first`` with gcc (a fresh temporary ``WORKBENCH_CACHE``)."""
    parser.add_argument("--cold-cache", action="store_true",
                        help=f"use a fresh temporary WORKBENCH_CACHE, so the first {first} includes gcc")


def use_cold_cache(args: argparse.Namespace, prefix: str):
    """With ``--cold-cache``, point ``WORKBENCH_CACHE`` at a new temporary folder and return it (call
    ``.cleanup()`` at exit); otherwise None. Call before the library is imported."""
    if not args.cold_cache:
        return None
    import tempfile

    folder = tempfile.TemporaryDirectory(prefix=prefix)
    os.environ["WORKBENCH_CACHE"] = folder.name
    return folder


# --------------------------------------------------------------------------------------------
# machine and cache
# --------------------------------------------------------------------------------------------

def library_files() -> set[str]:
    """Names of the compiled libraries in the workbench cache (to tell whether gcc ran)."""
    from workbench.compile import cache_dir

    folder = cache_dir()
    return {p.name for p in folder.glob("*.so")} if folder.exists() else set()


def machine_line() -> str:
    """Host, CPUs, load average, versions, BLAS threads and compiler, for a benchmark's header."""
    import casadi as ca
    import numpy as np
    import scipy

    from workbench.compile import compiler

    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, load avg {load}; python "
            f"{platform.python_version()}, casadi {ca.__version__}, numpy {np.__version__}, scipy {scipy.__version__}; "
            f"OPENBLAS_NUM_THREADS={blas}; cc={compiler()}")


# --------------------------------------------------------------------------------------------
# timing
# --------------------------------------------------------------------------------------------

class Timing(NamedTuple):
    median: float  # s
    min: float  # s
    runs: int
    result: Any  # what the last timed call returned


ONCE = dict(repeats=1, warmup=False, gc_off=False)  # measure(fn, **ONCE): one call's wall time and result


def measure(fn: Callable[[], Any], repeats: int, *, warmup: bool = True, budget_s: float | None = None,
            min_runs: int = 3, gc_off: bool = True) -> Timing:
    """Time ``repeats`` calls of ``fn`` with ``time.perf_counter``, after one untimed warm-up call.

    ``warmup=False`` times from the first call (``measure(fn, 1, warmup=False)`` is one call's wall
    time). With ``budget_s`` (and a warm-up), fewer runs are made when one call is slow: about
    ``budget_s`` in all, at least ``min_runs``. ``gc.collect()`` runs before timing; with ``gc_off``
    the garbage collector is also disabled while timing, as in timeit.
    """
    out = None
    if warmup:
        t0 = time.perf_counter()
        out = fn()
        warm = time.perf_counter() - t0
        if budget_s is not None:
            repeats = max(min_runs, min(repeats, int(budget_s / max(warm, 1e-9))))
    times = []
    gc.collect()
    enabled = gc.isenabled()
    if gc_off:
        gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t0)
    finally:
        if gc_off and enabled:
            gc.enable()
    return Timing(statistics.median(times), min(times), repeats, out)


def buffer_kernel(fun, *args):
    """Zero-copy evaluation of ``fun`` through ``Function.buffer()``, bound once to ``args``.

    Returns a callable that runs the compiled kernel and returns the (reused) flat output arrays.
    Unlike :func:`workbench.compile.evaluate`, which sets up a buffer and allocates its outputs on
    every call, this times the kernel alone.
    """
    import numpy as np

    buf, evaluate = fun.buffer()
    arrays_in = [np.ascontiguousarray(a, dtype=float).ravel(order="F") for a in args]
    arrays_out = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
    for i, a in enumerate(arrays_in):
        buf.set_arg(i, memoryview(a))
    for i, a in enumerate(arrays_out):
        buf.set_res(i, memoryview(a))

    def run():
        evaluate()
        return arrays_out

    run.keep_alive = (buf, evaluate, arrays_in, arrays_out)  # the buffers must outlive the evaluator
    return run


# --------------------------------------------------------------------------------------------
# the two-mass plant in plain scipy (what a scipy-only user would write)
# --------------------------------------------------------------------------------------------

def scipy_matrices(params):
    """A, B, C, D of the two-mass plant written out in numpy (thesis eq. 3.1-3.2)."""
    import numpy as np

    J1, C1, J2, C2, K1 = params
    A = np.array([[-C1 / J1, -1 / J1, 0.0], [1 / K1, 0.0, -1 / K1], [0.0, 1 / J2, -C2 / J2]])
    B = np.array([[1 / J1], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    D = np.zeros((1, 1))
    return A, B, C, D


def expm_zoh(A, B, Ts):
    """Exact ZOH discretisation through the matrix exponential of ``[[A, B], [0, 0]] Ts``."""
    import numpy as np
    import scipy.linalg as sl

    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A * Ts, B * Ts
    E = sl.expm(block)
    return E[:n, :n], E[:n, n:]


def assert_same_plant(model, params) -> None:
    """The scipy baselines must model the same plant as ``model`` (exactly the same matrices)."""
    import numpy as np

    from workbench.plants.torsional import numeric_matrices

    np.testing.assert_array_equal(
        np.hstack([M.ravel() for M in scipy_matrices(params)]),
        np.hstack([M.ravel() for M in numeric_matrices(model, params)]))


def time_study(name: str) -> tuple[float, int]:
    """Wall time (s) and exit code of ``python -m workbench.cli reproduce NAME`` (full mode) in a fresh
    process, writing into a temporary folder, run from the repository root."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory(prefix=f"bench_{name}_study_") as out:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "workbench.cli", "reproduce", name, "--out", out],
                              cwd=root, capture_output=True, text=True)
        return time.perf_counter() - t0, done.returncode

