"""Benchmark: one 150 s experiment (15,000 samples, Ts = 0.01 s) of the two-mass plant.

Target (issue): "One 150 s experiment (15,000 samples, Ts = 0.01 s) of the two-mass plant simulated
in under 5 ms." The figure checked is the median time of one call of the compiled experiment
Function ``workbench.simulation._compiled_experiment(model, 0.01, 15000, 'zoh', 8)`` with numpy
inputs; ``simulate(...)`` (the user-facing call, which also converts the results to numpy) is
checked against the same 5 ms and reported beside it.

Baselines measured in the same run (absolute times drift on shared machines, ratios much less):

* the same Function in CasADi's virtual machine (``experiment_function(...)``, not compiled);
* ``scipy.signal.dlsim`` with matrices discretised by ``scipy.linalg.expm`` (ZOH) on every call;
* a plain numpy Python loop ``x <- Phi x + Gamma u`` (with the same expm discretisation).

Also: the 'rk4' method (8 substeps), the one-off costs (building the symbolic Function, generating
C and compiling it with gcc into a fresh temporary cache, loading a cached library), and the time of
the bare compiled kernel through ``casadi.Function.buffer()`` (bound once, zero-copy numpy in and
out), which shows how much of a call is spent converting between numpy and CasADi's DM (and, for
``simulate()``, which calls the Function through ``workbench.compile.evaluate``, in setting up a
buffer and output arrays on every call, and in checking its arguments).

Run: ``python benchmarks/bench_simulation.py [--quick] [--strict] [--blas-threads N]``.
Exit code 0 unless ``--strict`` is given and a target fails.
"""

from __future__ import annotations

import os
import sys

from _common import make_parser, parse_args

ARGS = parse_args(make_parser(  # sets the BLAS threads: before numpy is imported
    __doc__, quick_help="fewer repeats (a smoke run, ~10 s)",
    repeats_help="timed runs of each fast case (default 51, quick 11)", seed_help="seed of the input signal"))

import datetime  # noqa: E402
import tempfile  # noqa: E402

import numpy as np  # noqa: E402
import scipy.signal as ss  # noqa: E402

from _common import (ONCE, assert_same_plant, buffer_kernel, expm_zoh, library_files, machine_line, measure,  # noqa: E402
                     scipy_matrices)
from workbench import simulation  # noqa: E402
from workbench.compile import cache_dir, compiled  # noqa: E402
from workbench.plants.torsional import THESIS_RATIO_1_1, two_mass_model  # noqa: E402
from workbench.signals import gaussian_plus_steps  # noqa: E402

TS = 0.01
N = 15000
SUBSTEPS = 8
TARGET_MS = 5.0


# --------------------------------------------------------------------------------------------
# the cases
# --------------------------------------------------------------------------------------------

def dlsim_experiment(params, u, x0):
    A, B, C, D = scipy_matrices(params)
    Phi, Gamma = expm_zoh(A, B, TS)
    _, y, x = ss.dlsim((Phi, Gamma, C, D, TS), u, x0=x0)
    return x, y


def numpy_loop_experiment(params, u, x0):
    A, B, C, D = scipy_matrices(params)
    Phi, Gamma = expm_zoh(A, B, TS)
    g, c = Gamma[:, 0], C[0]
    X = np.empty((u.size, x0.size))
    x = x0.copy()
    for k in range(u.size):
        X[k] = x
        x = Phi @ x + g * u[k]
    return X, X @ c


def main() -> int:
    quick = ARGS.quick
    repeats = ARGS.repeats or (11 if quick else 51)
    slow_repeats = 3 if quick else 11
    budget = 1.0 if quick else 3.0

    print(f"bench_simulation: two-mass plant, {N} samples, Ts = {TS} s ({N * TS:.0f} s of experiment)")
    print(f"date {datetime.date.today().isoformat()}; {machine_line()}")
    print(f"mode {'quick' if quick else 'full'}: up to {repeats} timed runs per fast case ({slow_repeats} for slow ones), "
          "after one warm-up call; median and min of perf_counter")
    print()

    model = two_mass_model()
    params = THESIS_RATIO_1_1.vector()
    assert_same_plant(model, params)  # the scipy baselines must simulate the same plant
    rng = np.random.default_rng(ARGS.seed)
    u_vec = gaussian_plus_steps(rng, N * TS, TS, 0.02, 0.03, 3.0)
    u_row = u_vec[None, :]
    x0 = np.zeros(model.nx)

    # ---- one-off costs --------------------------------------------------------------------------
    one_off = []
    fresh = {}
    for method in ("zoh", "rk4"):
        t_build, _, _, vm = measure(lambda: simulation.experiment_function(model, TS, N, method, SUBSTEPS), **ONCE)
        with tempfile.TemporaryDirectory(prefix="bench_sim_cache_") as tmp:
            saved = os.environ.get("WORKBENCH_CACHE")
            os.environ["WORKBENCH_CACHE"] = tmp
            try:
                t_gcc, _, _, fun_cold = measure(lambda: compiled(vm), **ONCE)
                t_load = measure(lambda: compiled(vm), **ONCE).median
            finally:
                if saved is None:
                    os.environ.pop("WORKBENCH_CACHE", None)
                else:
                    os.environ["WORKBENCH_CACHE"] = saved
            gcc_ok = fun_cold is not vm
            t_first_eval = measure(lambda: fun_cold(x0, u_row, params), **ONCE).median
        before = library_files()
        t_first, _, _, fun = measure(lambda: simulation._compiled_experiment(model, TS, N, method, SUBSTEPS), **ONCE)
        gcc_in_cache = bool(library_files() - before)
        fresh[method] = (vm, fun)
        one_off.append((method, t_build, t_gcc if gcc_ok else float("nan"), t_load, t_first_eval, t_first, gcc_in_cache))

    print("one-off costs (s)")
    print(f"  {'method':<7}{'build symbolic':>16}{'codegen+gcc':>13}{'load cached':>13}"
          f"{'1st eval':>10}{'_compiled_experiment 1st':>26}")
    for method, t_build, t_gcc, t_load, t_eval, t_first, gcc_ran in one_off:
        note = " (gcc ran: not in cache)" if gcc_ran else " (library was cached)"
        print(f"  {method:<7}{t_build:>16.3f}{t_gcc:>13.3f}{t_load:>13.3f}{t_eval:>10.4f}{t_first:>26.3f}{note}")
    print("  codegen+gcc: compiled() into a fresh temporary cache; load cached: the same again (hash + dlopen);")
    print("  _compiled_experiment 1st: first call in this process with the user's cache "
          f"({cache_dir()}), i.e. build + (gcc if missing) + load")
    print()

    # ---- steady state ---------------------------------------------------------------------------
    vm_zoh, fun_zoh = fresh["zoh"]
    vm_rk4, fun_rk4 = fresh["rk4"]
    kern_zoh = buffer_kernel(fun_zoh, x0, u_row, params)
    kern_rk4 = buffer_kernel(fun_rk4, x0, u_row, params)

    cases = [
        # key, label, fn, group
        ("c_zoh", "compiled Function, zoh (numpy in, DM out)  [target]", lambda: fun_zoh(x0, u_row, params), "fast"),
        ("sim_zoh", "simulate(..., 'zoh') (numpy in and out)", lambda: simulation.simulate(model, params, u_vec, TS), "fast"),
        ("k_zoh", "compiled kernel only, zoh (Function.buffer)", kern_zoh, "fast"),
        ("vm_zoh", "baseline a: same Function in CasADi VM, zoh", lambda: vm_zoh(x0, u_row, params), "fast"),
        ("dlsim", "baseline b: expm ZOH + scipy.signal.dlsim", lambda: dlsim_experiment(params, u_vec, x0), "slow"),
        ("loop", "baseline c: expm ZOH + numpy Python loop", lambda: numpy_loop_experiment(params, u_vec, x0), "slow"),
        ("c_rk4", "compiled Function, rk4 x8 (numpy in, DM out)", lambda: fun_rk4(x0, u_row, params), "fast"),
        ("sim_rk4", "simulate(..., 'rk4')", lambda: simulation.simulate(model, params, u_vec, TS, method="rk4"), "fast"),
        ("k_rk4", "compiled kernel only, rk4 (Function.buffer)", kern_rk4, "fast"),
        ("vm_rk4", "baseline a: same Function in CasADi VM, rk4", lambda: vm_rk4(x0, u_row, params), "slow"),
    ]
    results = {}
    for key, label, fn, group in cases:
        n_rep = repeats if group == "fast" else slow_repeats
        results[key] = measure(fn, n_rep, budget_s=budget)

    # ---- agreement ------------------------------------------------------------------------------
    y_c = np.array(fun_zoh(x0, u_row, params)[1]).ravel()
    y_vm = np.array(vm_zoh(x0, u_row, params)[1]).ravel()
    y_dl = dlsim_experiment(params, u_vec, x0)[1].ravel()
    y_loop = numpy_loop_experiment(params, u_vec, x0)[1].ravel()
    y_rk4 = np.array(fun_rk4(x0, u_row, params)[1]).ravel()
    y_sim = simulation.simulate(model, params, u_vec, TS).y.ravel()
    y_kern = kern_zoh()[1].copy()
    scale = np.max(np.abs(y_dl))

    ref = results["c_zoh"][0]
    print("steady state (ms)")
    print(f"  {'case':<54}{'median':>9}{'min':>9}{'runs':>6}{'/ compiled':>12}")
    for key, label, _, _ in cases:
        med, mn, runs, _ = results[key]
        print(f"  {label:<54}{1e3 * med:>9.3f}{1e3 * mn:>9.3f}{runs:>6}{med / ref:>11.2f}x")
    print()

    def speedups(ours_key, name):
        ours = results[ours_key][0]
        parts = [f"{label} {results[key][0] / ours:.1f}x" for key, label in
                 (("vm_zoh", "vs VM"), ("dlsim", "vs dlsim"), ("loop", "vs numpy loop"))]
        print(f"  {name:<38}" + ", ".join(parts))

    print("speed-up (baseline median / ours median, same run)")
    speedups("c_zoh", "compiled Function, zoh")
    speedups("sim_zoh", "simulate(), zoh")
    speedups("k_zoh", "compiled kernel only, zoh")
    print(f"  {'compiled Function, rk4':<38}vs VM {results['vm_rk4'][0] / results['c_rk4'][0]:.1f}x, "
          f"vs dlsim (zoh) {results['dlsim'][0] / results['c_rk4'][0]:.1f}x")
    conv = results["sim_zoh"][0] - results["k_zoh"][0]
    print(f"  simulate() spends {1e3 * conv:.2f} ms of {1e3 * results['sim_zoh'][0]:.2f} ms "
          f"({100 * conv / results['sim_zoh'][0]:.0f} %) outside the compiled kernel (evaluate's buffer set-up and output arrays, checks)")
    print()

    print("agreement of the outputs y (max abs difference, relative to max |y|)")
    print(f"  compiled vs VM        {np.max(np.abs(y_c - y_vm)) / scale:.1e}")
    print(f"  compiled vs buffer    {np.max(np.abs(y_c - y_kern)) / scale:.1e}")
    print(f"  simulate vs compiled  {np.max(np.abs(y_sim - y_c)) / scale:.1e}")
    print(f"  compiled vs dlsim     {np.max(np.abs(y_c - y_dl)) / scale:.1e}  (RK4-squaring ZOH vs expm)")
    print(f"  dlsim vs numpy loop   {np.max(np.abs(y_dl - y_loop)) / scale:.1e}")
    print(f"  rk4 vs zoh            {np.max(np.abs(y_rk4 - y_c)) / scale:.1e}")
    print()

    checks = [
        ("target: compiled experiment call (zoh) < 5 ms", 1e3 * results["c_zoh"][0], True),
        ("user-facing: simulate() (zoh) < 5 ms", 1e3 * results["sim_zoh"][0], False),
    ]
    failed = False
    for text, value_ms, primary in checks:
        ok = value_ms < TARGET_MS
        failed |= primary and not ok
        tag = "" if primary else "  (reported, not a target of --strict)"
        print(f"{'PASS' if ok else 'FAIL'}  {text}: median {value_ms:.2f} ms{tag}")
    print(f"info  rk4 compiled call: median {1e3 * results['c_rk4'][0]:.2f} ms (no target)")
    return 1 if (ARGS.strict and failed) else 0


if __name__ == "__main__":
    sys.exit(main())
