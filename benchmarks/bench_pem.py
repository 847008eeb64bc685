"""Benchmark: grey-box PEM of the two-mass plant on 15,000 samples against scipy-only fits.

Target (issue): "PEM on 15,000 samples: under 2 s, and at least 10x faster than
``scipy.optimize.least_squares`` with finite-difference Jacobians on the same model and data,
reaching the same cost."

Data: ``VirtualECP205(THESIS_RATIO_1_1, rng, sensor=SensorSettings(0.02, None)).run(
gaussian_plus_steps(rng, 150, 0.01, 0.02, 0.03, 3.0))`` with ``rng = default_rng(--seed)``.

Ours: ``pem(two_mass_model(), data, two_mass_initial_guess(data.y, data.u, 0.01))``, timed with the
initial guess and without it; the first call in the process (symbolic build, and gcc when the
library is not in the cache; ``--cold-cache`` forces that) is reported apart from the steady state.
Also timed: pem's solver alone (the same ``least_squares`` call pem makes, without the covariance
and residual tests that pem adds), with a count of residual and Jacobian evaluations.

Baselines, all ``least_squares(method='lm', jac='2-point', x_scale='jac')`` from the same start
``z0 = [log p0, x0]`` (``x0 = [y[0], 0, 0]``, estimated jointly, as pem does), with pem's
tolerances (``ftol = xtol = gtol = 1e-12``) and ``max_nfev = 10000``:

* B1 (the issue's baseline): residual ``y - C x`` simulated in plain scipy: ZOH by
  ``scipy.linalg.expm`` on every evaluation, then ``scipy.signal.dlsim``;
* B2: residual from pem's own compiled residual Function (``e`` output; it also computes the
  sensitivities, which the finite differences ignore);
* B3: residual from the compiled experiment rollout ``_compiled_experiment(..., 'zoh', 8)``
  (compiled simulation, no sensitivities): separates the exact-Jacobian gain from the
  compiled-simulation gain;
* B4 (information): plain scipy done with vectorised filters: expm ZOH, ``ss2tf`` +
  ``scipy.signal.lfilter`` for the forced response, modal sum for the free response from ``x0``.

Printed: times (median and min), evaluation counts, ratios, final costs ``SSE / (2N)`` computed
by each method's own residual and re-evaluated with pem's residual at each solution, and the relative
differences of cost and parameters against pem.

Run: ``python benchmarks/bench_pem.py [--quick] [--strict] [--seed S] [--cold-cache] [--blas-threads N]``.
Exit code 0 unless ``--strict`` is given and a target fails.
"""

from __future__ import annotations

import argparse
import os
import sys


def _parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats; B1 runs once (a smoke run, ~20 s)")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target fails")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs of pem (default 7, quick 3)")
    parser.add_argument("--baseline-repeats", type=int, default=None, help="timed runs of each baseline (default 3, quick 1)")
    parser.add_argument("--seed", type=int, default=2026, help="seed of the virtual rig (input and noise)")
    parser.add_argument("--cold-cache", action="store_true",
                        help="use a fresh temporary WORKBENCH_CACHE, so the first call includes gcc")
    parser.add_argument("--blas-threads", type=int, default=None,
                        help="set OPENBLAS/OMP/MKL_NUM_THREADS before numpy loads (default: leave the environment)")
    return parser.parse_args(argv)


ARGS = _parse_args()
if ARGS.blas_threads is not None:  # must happen before numpy is imported
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = str(ARGS.blas_threads)
_TMP_CACHE = None
if ARGS.cold_cache:
    import tempfile

    _TMP_CACHE = tempfile.TemporaryDirectory(prefix="bench_pem_cache_")
    os.environ["WORKBENCH_CACHE"] = _TMP_CACHE.name

import datetime  # noqa: E402
import gc  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.linalg as sl  # noqa: E402
import scipy.signal as ss  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from identification import pem as pem_module  # noqa: E402
from identification.linear import two_mass_initial_guess  # noqa: E402
from identification.pem import PEMSettings, pem  # noqa: E402
from workbench import simulation  # noqa: E402
from workbench.compile import cache_dir, compiler  # noqa: E402
from workbench.experiment import SensorSettings, VirtualECP205  # noqa: E402
from workbench.plants.torsional import THESIS_RATIO_1_1, numeric_matrices, two_mass_model  # noqa: E402
from workbench.signals import gaussian_plus_steps  # noqa: E402

TS = 0.01
TARGET_S = 2.0
TARGET_SPEEDUP = 10.0
COST_RTOL = 1e-6  # "reaching the same cost": relative difference of SSE/(2N) below this
MAX_NFEV = 10000


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

def timed_runs(fn, runs: int):
    """``runs`` timed calls (after the caller's warm-up); returns (median, min, last result)."""
    times, out = [], None
    gc.collect()
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), out


def median_time(fn, runs: int) -> float:
    fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def library_files() -> set[str]:
    folder = cache_dir()
    return {p.name for p in folder.glob("*.so")} if folder.exists() else set()


def machine_line() -> str:
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    return (f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, load avg {load}; python "
            f"{platform.python_version()}, casadi {ca.__version__}, numpy {np.__version__}, scipy {scipy.__version__}; "
            f"OPENBLAS_NUM_THREADS={blas}; cc={compiler()}")


class Counted:
    """Wrap a callable and count its calls."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, z):
        self.calls += 1
        return self.fn(z)


# --------------------------------------------------------------------------------------------
# plain scipy residuals (what a scipy-only user would write)
# --------------------------------------------------------------------------------------------

def scipy_matrices(params):
    """A, B, C, D of the two-mass plant written out in numpy (thesis eq. 3.1-3.2)."""
    J1, C1, J2, C2, K1 = params
    A = np.array([[-C1 / J1, -1 / J1, 0.0], [1 / K1, 0.0, -1 / K1], [0.0, 1 / J2, -C2 / J2]])
    B = np.array([[1 / J1], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    D = np.zeros((1, 1))
    return A, B, C, D


def expm_zoh(A, B, Ts):
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A * Ts, B * Ts
    E = sl.expm(block)
    return E[:n, :n], E[:n, n:]


def residual_dlsim(data):
    """B1: ``z = [log p, x0] -> y - y_sim`` with expm ZOH and ``scipy.signal.dlsim``."""
    u, y, Ts = data.u, data.y, data.Ts

    def residual(z):
        A, B, C, D = scipy_matrices(np.exp(z[:5]))
        Phi, Gamma = expm_zoh(A, B, Ts)
        _, y_sim, _ = ss.dlsim((Phi, Gamma, C, D, Ts), u, x0=z[5:])
        return y - y_sim.ravel()

    return residual


def residual_lfilter(data):
    """B4: the same residual with vectorised filters (forced: ss2tf + lfilter; free: modal sum)."""
    u, y, Ts = data.u, data.y, data.Ts
    k = np.arange(u.size)

    def residual(z):
        A, B, C, D = scipy_matrices(np.exp(z[:5]))
        Phi, Gamma = expm_zoh(A, B, Ts)
        num, den = ss.ss2tf(Phi, Gamma, C, D)
        forced = ss.lfilter(num[0], den, u)
        lam, V = np.linalg.eig(Phi)
        weights = (C @ V).ravel() * np.linalg.solve(V, z[5:].astype(complex))
        free = np.real(np.power(lam[None, :], k[:, None]) @ weights)
        return y - forced - free

    return residual


def fit_baseline(residual, z0, tol):
    counted = Counted(residual)
    sol = least_squares(counted, z0, jac="2-point", method="lm", x_scale="jac",
                        ftol=tol, xtol=tol, gtol=tol, max_nfev=MAX_NFEV)
    return sol, counted.calls


def main() -> int:
    quick = ARGS.quick
    runs = ARGS.repeats or (3 if quick else 7)
    b_runs = ARGS.baseline_repeats or (1 if quick else 3)
    settings = PEMSettings()
    tol = settings.tol

    print("bench_pem: grey-box PEM (output-error, x0 estimated) of the two-mass plant, 15000 samples")
    print(f"date {datetime.date.today().isoformat()}; {machine_line()}")
    print(f"mode {'quick' if quick else 'full'}: pem {runs} timed runs, baselines {b_runs} each, after one warm-up; "
          f"seed {ARGS.seed}; cache {cache_dir()}{' (fresh, --cold-cache)' if ARGS.cold_cache else ''}")
    print()

    model = two_mass_model()
    np.testing.assert_array_equal(  # the scipy baselines must fit the same plant
        np.hstack([M.ravel() for M in scipy_matrices(THESIS_RATIO_1_1.vector())]),
        np.hstack([M.ravel() for M in numeric_matrices(model, THESIS_RATIO_1_1)]))
    assert model.state_names[0] == model.output_names[0]  # pem then starts x0[0] at y[0]

    rng = np.random.default_rng(ARGS.seed)
    t0 = time.perf_counter()
    data = VirtualECP205(THESIS_RATIO_1_1, rng, sensor=SensorSettings(0.02, None)).run(
        gaussian_plus_steps(rng, 150, TS, 0.02, 0.03, 3.0))
    t_data = time.perf_counter() - t0
    n = data.n_samples

    # ---- first call (one-off costs) -------------------------------------------------------------
    before = library_files()
    t0 = time.perf_counter()
    guess = two_mass_initial_guess(data.y, data.u, TS)
    t_guess_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    first = pem(two_mass_model(), data, guess)
    t_pem_first = time.perf_counter() - t0
    gcc_ran = bool(library_files() - before)

    # ---- steady state -------------------------------------------------------------------------
    def ours_full():
        g = two_mass_initial_guess(data.y, data.u, TS)
        return pem(two_mass_model(), data, g)

    def ours_pem():
        return pem(two_mass_model(), data, guess)

    full_med, full_min, _ = timed_runs(ours_full, runs)
    pem_med, pem_min, ours = timed_runs(ours_pem, runs)
    guess_med, guess_min, _ = timed_runs(lambda: two_mass_initial_guess(data.y, data.u, TS), runs)

    # pem's solver alone: the least_squares call pem makes, with counters
    fun = pem_module._residual_function(model, float(TS), n, settings.noise_model, settings.initial_state == "estimate")
    u_row, y_row = data.u[None, :], data.y[None, :]
    z0 = np.concatenate([np.log(guess.vector()), np.zeros(model.nx)])
    z0[model.np] = data.y[0]
    res_ours = lambda z: np.array(fun(z, u_row, y_row)[0]).ravel()  # noqa: E731
    jac_ours = lambda z: np.array(fun(z, u_row, y_row)[1])  # noqa: E731

    def ours_solver():
        r, j = Counted(res_ours), Counted(jac_ours)
        sol = least_squares(r, z0, jac=j, method="lm", x_scale="jac", ftol=tol, xtol=tol, gtol=tol,
                            max_nfev=settings.max_nfev)
        return sol, r.calls, j.calls

    ours_solver()
    solver_med, solver_min, (solver_sol, solver_nres, solver_njac) = timed_runs(ours_solver, runs)

    # ---- per-evaluation costs -----------------------------------------------------------------
    res_b1, res_b4 = residual_dlsim(data), residual_lfilter(data)
    sim_fun = simulation._compiled_experiment(model, float(TS), n, "zoh", 8)
    out = fun(z0, u_row, y_row)
    buf, evaluate = fun.buffer()
    keep = [np.ascontiguousarray(z0), np.ascontiguousarray(data.u), np.ascontiguousarray(data.y)]
    outs = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
    for i, a in enumerate(keep):
        buf.set_arg(i, memoryview(a))
    for i, a in enumerate(outs):
        buf.set_res(i, memoryview(a))
    reps = 5 if quick else 21
    per_eval = [
        ("pem residual Function call (numpy in, DM out: e, de/dz, y_sim)", median_time(lambda: fun(z0, u_row, y_row), reps)),
        ("  its compiled kernel alone (Function.buffer, zero copy)", median_time(evaluate, reps)),
        ("  DM -> numpy of e (15000)", median_time(lambda: np.array(out[0]), reps)),
        ("  DM -> numpy of de/dz (15000 x 8)", median_time(lambda: np.array(out[1]), reps)),
        ("compiled rollout call + y to numpy (B3 residual)", median_time(
            lambda: np.array(sim_fun(z0[5:], u_row, np.exp(z0[:5]))[1]), reps)),
        ("B1 residual: expm + dlsim", median_time(lambda: res_b1(z0), 1 if quick else 3)),
        ("B4 residual: expm + ss2tf + lfilter + modal free response", median_time(lambda: res_b4(z0), reps)),
    ]
    _keep_alive = (buf, evaluate, keep, outs)  # the buffers must outlive the evaluator

    # ---- baselines ----------------------------------------------------------------------------
    residual_b3 = lambda z: data.y - np.array(sim_fun(z[5:], u_row, np.exp(z[:5]))[1]).ravel()  # noqa: E731
    baselines = [
        ("B1", "scipy-only: expm + dlsim, FD Jacobian", res_b1, b_runs),
        ("B2", "pem's compiled residual, FD Jacobian", res_ours, max(b_runs, 3)),
        ("B3", "compiled rollout residual, FD Jacobian", residual_b3, max(b_runs, 3)),
        ("B4", "scipy-only: expm + lfilter, FD Jacobian (info)", res_b4, max(b_runs, 3)),
    ]
    base_results = {}
    for key, label, residual, n_runs in baselines:
        if key != "B1":
            fit_baseline(residual, z0, tol)  # warm-up (B1's first run is timed: it has nothing to warm)
        med, mn, (sol, calls) = timed_runs(lambda: fit_baseline(residual, z0, tol), n_runs)
        e_own = residual(sol.x)
        cost_own = float(e_own @ e_own) / (2 * n)
        e_pem = res_ours(sol.x)
        cost_pem_residual = float(e_pem @ e_pem) / (2 * n)
        base_results[key] = (label, med, mn, n_runs, sol, calls, cost_own, cost_pem_residual)

    # ---- report -------------------------------------------------------------------------------
    print(f"data: virtual ECP 205 record, {n} samples, generated in {t_data:.3f} s; initial guess {np.round(guess.vector(), 7)}")
    print()
    print("first call in this process (s)")
    print(f"  two_mass_initial_guess {t_guess_first:.3f}; pem {t_pem_first:.3f} "
          f"(symbolic build + {'gcc compile' if gcc_ran else 'load of the cached library'}); "
          f"total {t_guess_first + t_pem_first:.3f}")
    print()

    cost_ours = ours.fun
    p_ours = ours.x
    print("timings (s)")
    print(f"  {'case':<58}{'median':>9}{'min':>9}{'runs':>6}{'residual evals':>16}{'Jacobian evals':>16}")
    rows = [
        ("ours: initial guess + pem  [target < 2 s]", full_med, full_min, runs, "", ""),
        ("ours: pem alone", pem_med, pem_min, runs, str(ours.nfev), str(ours.njev)),
        ("ours: initial guess alone", guess_med, guess_min, runs, "", ""),
        ("ours: pem's least_squares call alone (no covariance/tests)", solver_med, solver_min, runs,
         str(solver_nres), str(solver_njac)),
    ]
    for key, (label, med, mn, n_runs, sol, calls, *_rest) in base_results.items():
        rows.append((f"{key}: {label}", med, mn, n_runs, str(calls), "(FD)"))
    for label, med, mn, n_runs, nres, njac in rows:
        print(f"  {label:<58}{med:>9.3f}{mn:>9.3f}{n_runs:>6}{nres:>16}{njac:>16}")
    print("  evals: baselines and pem's solver counted by wrapping the callables (the baselines' include the finite-difference")
    print("  evaluations and scipy's final Jacobian at the solution); 'pem alone' shows PEMResult.nfev/njev as scipy reports them")
    print()

    print("cost per evaluation (ms, median)")
    for label, t in per_eval:
        print(f"  {label:<66}{1e3 * t:>9.2f}")
    print()

    print("speed-up (baseline median / ours median, same run)")
    for key, (label, med, *_rest) in base_results.items():
        print(f"  {key}: {med / pem_med:7.1f}x vs pem alone, {med / full_med:7.1f}x vs guess + pem, "
              f"{med / solver_med:7.1f}x vs pem's solver alone")
    print()

    print("solutions: cost SSE/(2N) with each method's own residual, and with pem's residual at its solution")
    print(f"  {'method':<8}{'cost (own)':>24}{'cost (pem residual)':>24}{'rel. diff cost':>16}{'max rel. diff p':>17}  status")
    print(f"  {'pem':<8}{cost_ours:>24.16e}{cost_ours:>24.16e}{0.0:>16.1e}{0.0:>17.1e}  {ours.status} {ours.message}")
    cost_checks = {}
    for key, (label, med, mn, n_runs, sol, calls, cost_own, cost_pem_res) in base_results.items():
        p = np.exp(sol.x[:5])
        dcost = abs(cost_own - cost_ours) / cost_ours
        dp = float(np.max(np.abs(p - p_ours) / np.abs(p_ours)))
        cost_checks[key] = (dcost, dp)
        print(f"  {key:<8}{cost_own:>24.16e}{cost_pem_res:>24.16e}{dcost:>16.1e}{dp:>17.1e}  {sol.status} {sol.message}")
    print(f"  pem estimate  {dict(zip(ours.names, np.round(p_ours, 8)))}")
    print(f"  true plant    {THESIS_RATIO_1_1.as_dict()}")
    print(f"  first call agrees with steady state: cost rel. diff {abs(first.fun - cost_ours) / cost_ours:.1e}")
    print()

    b1_med = base_results["B1"][1]
    speedup = b1_med / pem_med
    checks = [
        (f"PEM (initial guess + pem) on {n} samples < {TARGET_S:.0f} s: median {full_med:.3f} s", full_med < TARGET_S),
        (f"PEM >= {TARGET_SPEEDUP:.0f}x faster than scipy least_squares + FD (B1): {speedup:.1f}x "
         f"(pem alone {pem_med:.3f} s vs B1 {b1_med:.3f} s)", speedup >= TARGET_SPEEDUP),
        (f"same cost as B1: relative difference {cost_checks['B1'][0]:.1e} < {COST_RTOL:.0e} "
         f"(parameters differ by at most {cost_checks['B1'][1]:.1e} relative)", cost_checks["B1"][0] < COST_RTOL),
    ]
    failed = False
    for text, ok in checks:
        failed |= not ok
        print(f"{'PASS' if ok else 'FAIL'}  {text}")
    print(f"info  first call (guess + pem, {'with gcc' if gcc_ran else 'library cached'}): "
          f"{t_guess_first + t_pem_first:.3f} s; exact-Jacobian gain over FD on the compiled rollout (B3 / pem's solver): "
          f"{base_results['B3'][1] / solver_med:.2f}x")
    return 1 if (ARGS.strict and failed) else 0


if __name__ == "__main__":
    code = main()
    if _TMP_CACHE is not None:
        _TMP_CACHE.cleanup()
    sys.exit(code)
