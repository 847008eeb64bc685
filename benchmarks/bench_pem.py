"""Benchmark: grey-box PEM of the two-mass plant on 15,000 samples against scipy-only fits.

Target (issue): "PEM on 15,000 samples: under 2 s, and at least 10x faster than
``scipy.optimize.least_squares`` with finite-difference Jacobians on the same model and data,
reaching the same cost."

Data: ``VirtualECP205(THESIS_RATIO_1_1, rng, sensor=SensorSettings(0.02, None)).run(
gaussian_plus_steps(rng, 150, 0.01, 0.02, 0.03, 3.0))`` with ``rng = default_rng(--seed)``.

Ours: ``pem(two_mass_model(), data, two_mass_initial_guess(data.y, data.u, 0.01))``, timed with the
initial guess and without it; the first call in the process (symbolic build, and gcc when the
library is not in the cache; ``--cold-cache`` forces that) is reported apart from the steady state.
Also timed: pem's solver alone (``identification.pem._least_squares``, the ``least_squares`` call
pem makes, without the covariance and residual tests that pem adds), with a count of the
evaluations of pem's residual Function (each gives residuals and Jacobian; pem memoises them per
point and calls the Function through ``workbench.compile.evaluate``).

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

B2 and B3 call their Functions through ``workbench.compile.evaluate``, as pem and ``simulate()`` do.
* B4 (information): plain scipy done with vectorised filters: expm ZOH, ``ss2tf`` +
  ``scipy.signal.lfilter`` for the forced response, modal sum for the free response from ``x0``.

Printed: times (median and min), evaluation counts, ratios, final costs ``SSE / (2N)`` computed
by each method's own residual and re-evaluated with pem's residual at each solution, and the relative
differences of cost and parameters against pem.

Run: ``python benchmarks/bench_pem.py [--quick] [--strict] [--seed S] [--cold-cache] [--blas-threads N]``.
Exit code 0 unless ``--strict`` is given and a target fails.
"""

from __future__ import annotations

import sys

from _common import add_cold_cache_option, make_parser, parse_args, use_cold_cache

_PARSER = make_parser(__doc__, quick_help="fewer repeats; B1 runs once (a smoke run, ~20 s)",
                      repeats_help="timed runs of pem (default 7, quick 3)",
                      seed_help="seed of the virtual rig (input and noise)")
_PARSER.add_argument("--baseline-repeats", type=int, default=None, help="timed runs of each baseline (default 3, quick 1)")
add_cold_cache_option(_PARSER, "call")
ARGS = parse_args(_PARSER)  # sets the BLAS threads: before numpy is imported
_TMP_CACHE = use_cold_cache(ARGS, "bench_pem_cache_")

import datetime  # noqa: E402
from unittest import mock  # noqa: E402

import numpy as np  # noqa: E402
import scipy.signal as ss  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from _common import (ONCE, assert_same_plant, buffer_kernel, expm_zoh, library_files, machine_line, measure,  # noqa: E402
                     scipy_matrices)
from identification import pem as pem_module  # noqa: E402
from identification.linear import two_mass_initial_guess  # noqa: E402
from identification.pem import PEMSettings, pem  # noqa: E402
from workbench import simulation  # noqa: E402
from workbench.compile import cache_dir, evaluate  # noqa: E402
from workbench.experiment import SensorSettings, VirtualECP205  # noqa: E402
from workbench.plants.torsional import THESIS_RATIO_1_1, two_mass_model  # noqa: E402
from workbench.signals import gaussian_plus_steps  # noqa: E402

TS = 0.01
TARGET_S = 2.0
TARGET_SPEEDUP = 10.0
COST_RTOL = 1e-6  # "reaching the same cost": relative difference of SSE/(2N) below this
MAX_NFEV = 10000


class Counted:
    """Wrap a callable and count its calls."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *args):
        self.calls += 1
        return self.fn(*args)


# --------------------------------------------------------------------------------------------
# plain scipy residuals (what a scipy-only user would write)
# --------------------------------------------------------------------------------------------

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
    assert_same_plant(model, THESIS_RATIO_1_1.vector())  # the scipy baselines must fit the same plant
    assert model.state_names[0] == model.output_names[0]  # pem then starts x0[0] at y[0]

    rng = np.random.default_rng(ARGS.seed)
    t_data, _, _, data = measure(lambda: VirtualECP205(THESIS_RATIO_1_1, rng, sensor=SensorSettings(0.02, None)).run(
        gaussian_plus_steps(rng, 150, TS, 0.02, 0.03, 3.0)), **ONCE)
    n = data.n_samples

    # ---- first call (one-off costs) -------------------------------------------------------------
    before = library_files()
    t_guess_first, _, _, guess = measure(lambda: two_mass_initial_guess(data.y, data.u, TS), **ONCE)
    t_pem_first, _, _, first = measure(lambda: pem(two_mass_model(), data, guess), **ONCE)
    gcc_ran = bool(library_files() - before)

    # ---- steady state -------------------------------------------------------------------------
    def ours_full():
        g = two_mass_initial_guess(data.y, data.u, TS)
        return pem(two_mass_model(), data, g)

    def ours_pem():
        return pem(two_mass_model(), data, guess)

    # the first call above warmed pem up
    full_med, full_min, _, _ = measure(ours_full, runs, warmup=False, gc_off=False)
    pem_med, pem_min, _, ours = measure(ours_pem, runs, warmup=False, gc_off=False)
    guess_med, guess_min, _, _ = measure(lambda: two_mass_initial_guess(data.y, data.u, TS), runs,
                                         warmup=False, gc_off=False)

    # pem's solver alone: the least_squares call pem makes (memoised evaluations of the residual
    # Function through workbench.compile.evaluate), counting the evaluations
    fun = pem_module._residual_function(model, float(TS), n, settings.noise_model, settings.initial_state == "estimate")
    u_row, y_row = data.u[None, :], data.y[None, :]
    z0 = np.concatenate([np.log(guess.vector()), np.zeros(model.nx)])
    z0[model.np] = data.y[0]
    res_ours = lambda z: evaluate(fun, z, u_row, y_row)[0].ravel()  # noqa: E731

    def ours_solver():
        counted = Counted(evaluate)
        with mock.patch.object(pem_module, "evaluate", counted):
            sol = pem_module._least_squares(fun, z0, data, settings)
        return sol, counted.calls

    solver_med, solver_min, _, (solver_sol, solver_nfun) = measure(ours_solver, runs, gc_off=False)

    # ---- per-evaluation costs -----------------------------------------------------------------
    res_b1, res_b4 = residual_dlsim(data), residual_lfilter(data)
    sim_fun = simulation._compiled_experiment(model, float(TS), n, "zoh", 8)
    residual_b3 = lambda z: data.y - evaluate(sim_fun, z[5:], u_row, np.exp(z[:5]))[1].ravel()  # noqa: E731
    out = fun(z0, u_row, y_row)
    kernel = buffer_kernel(fun, z0, data.u, data.y)
    reps = 5 if quick else 21

    def median_ms(fn, n_runs=reps):
        return measure(fn, n_runs, gc_off=False).median

    per_eval = [
        ("pem residual Function through evaluate (as pem calls it)", median_ms(lambda: evaluate(fun, z0, u_row, y_row))),
        ("  its compiled kernel alone (Function.buffer, zero copy)", median_ms(kernel)),
        ("  ordinary call (numpy in, DM out: e, de/dz, y_sim, K)", median_ms(lambda: fun(z0, u_row, y_row))),
        ("  DM -> numpy of e (15000)", median_ms(lambda: np.array(out[0]))),
        ("  DM -> numpy of de/dz (15000 x 8)", median_ms(lambda: np.array(out[1]))),
        ("compiled rollout through evaluate (B3 residual)", median_ms(lambda: residual_b3(z0))),
        ("B1 residual: expm + dlsim", median_ms(lambda: res_b1(z0), 1 if quick else 3)),
        ("B4 residual: expm + ss2tf + lfilter + modal free response", median_ms(lambda: res_b4(z0))),
    ]

    # ---- baselines ----------------------------------------------------------------------------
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
        med, mn, _, (sol, calls) = measure(lambda: fit_baseline(residual, z0, tol), n_runs, warmup=False, gc_off=False)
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
         str(solver_nfun), "(same calls)"),
    ]
    for key, (label, med, mn, n_runs, sol, calls, *_rest) in base_results.items():
        rows.append((f"{key}: {label}", med, mn, n_runs, str(calls), "(FD)"))
    for label, med, mn, n_runs, nres, njac in rows:
        print(f"  {label:<58}{med:>9.3f}{mn:>9.3f}{n_runs:>6}{nres:>16}{njac:>16}")
    print("  evals: baselines counted by wrapping the callables (they include the finite-difference evaluations and scipy's")
    print("  final Jacobian at the solution); pem's solver: evaluations of its residual Function, each giving residuals and")
    print("  Jacobian (pem memoises them per point); 'pem alone' shows PEMResult.nfev/njev as scipy reports them")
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
