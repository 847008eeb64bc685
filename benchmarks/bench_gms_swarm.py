"""Benchmark: whole-swarm cost of the four-block GMS mass (study gms-pso) against a plain Python loop.

Target (issue): "Whole-swarm evaluation of a four-block GMS rollout: at most 100 ns per particle per
time step on this 2-core machine with generated C (unrolling several time steps per call and running
particles on both cores both help), and at least 50x faster than a plain Python-loop simulation of the
same model driven by pyswarms' GlobalBestPSO, the way a user would do it today; also report the CasADi
virtual machine's figure. The full gms-pso study under 60 s."

Setup (the study's full settings, ``studies.gms_pso.GMSPSOSettings()``): 50 particles, 4 blocks,
``Ts = 1e-3`` s, 10 substeps (``h = 1e-4`` s), a 4 s record (4000 samples, 40000 substeps); the force
is the study's ``force_record`` with ``rng = numpy.random.default_rng(--seed)``, the "measured"
velocity ``simulate_gms_mass(THESIS_GMS, 1, u, Ts, 10).v`` plus 1e-4 m/s noise; the swarm is uniform
in ``search_bounds(4)`` from the same generator.

Cases, each a whole-swarm evaluation of eq. 5.71 for the 50 particles:

* (a) ours: ``identification.gms.swarm_cost`` as the study calls it,
  ``evaluate(cost, swarm.T, m, u[None, :], v[None, :])``: the lane-parallel kernel
  (``workbench.lanes``: the rollout's SX instructions on AVX2 vectors, 4 particles per register,
  two or three registers interleaved per call, libmvec ``exp``/``log``), each of the 2 threads
  taking half the swarm;
* (b) the same on 1 thread (``parallelization='serial'``);
* (s) CasADi's own generated C (``implementation='scalar'``: ``gms_mass_rollout`` mapped over the
  particles), 2 threads and 1 thread: the previous implementation;
* (c) the CasADi virtual machine: (s) in a subprocess with ``WORKBENCH_NO_COMPILE=1`` (nothing is
  compiled, so the lane kernel is not built either);
* (d) the baseline: the discrete scheme of ``workbench.plants.friction`` (module notes, "Integration
  scheme") written as a plain Python loop on floats, one particle at a time, as a pyswarms objective
  ``(n_particles, dim) -> (n_particles,)``, driven for one iteration by
  ``pyswarms.single.GlobalBestPSO(...).optimize(f, iters=1)`` (one swarm evaluation) started from
  the same swarm (``init_pos``). Without pyswarms the objective is timed over the swarm directly.
  Before timing, the loop is checked to reproduce ``simulate_gms_mass`` velocities to 1e-10 m/s on
  the thesis parameters, and its swarm costs are compared with (a) and (s).

Also (information): the compiled rollout kernel alone for one particle (``Function.buffer()``,
zero copy), and (a) driven by pyswarms for one iteration. Figures are ns per particle per *sample*
(``Ts``, 4000 per record) and per integration *substep* (``h``, 40000 per record); the 100 ns
target is judged per sample (the issue's "time step" read as the sampling interval), the per-substep
figure is printed beside it. In full mode the whole study (``python -m workbench.cli reproduce
gms-pso``) is also timed in a subprocess against the 60 s target (``--no-study`` skips it).

Run: ``python benchmarks/bench_gms_swarm.py [--quick] [--strict] [--seed S] [--no-study] [--blas-threads N]``.
Exit code 0 unless ``--strict`` is given and a target fails.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from _common import make_parser, parse_args

_PARSER = make_parser(__doc__, quick_help="fewer repeats, 5 baseline particles, no study run (a smoke run, ~15 s)",
                      repeats_help="timed runs of the compiled swarm cost (default 21, quick 5)",
                      seed_help="seed of the force record, the noise and the swarm")
_PARSER.add_argument("--baseline-particles", type=int, default=None,
                     help="particles in the Python-loop baseline (default 50, quick 5); figures are per particle")
_PARSER.add_argument("--no-study", action="store_true", help="do not time the full gms-pso study")
_PARSER.add_argument("--study", action="store_true", help="time the full gms-pso study even with --quick")
_PARSER.add_argument("--vm-worker", action="store_true", help=argparse.SUPPRESS)
ARGS = parse_args(_PARSER)

import datetime  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from _common import ONCE, buffer_kernel, library_files, machine_line, measure, time_study  # noqa: E402
from studies.gms_pso import GMSPSOSettings, force_record  # noqa: E402
from workbench import lanes  # noqa: E402
from workbench.compile import cache_dir, evaluate  # noqa: E402
from workbench.plants.friction import THESIS_GMS, gms_mass_rollout, simulate_gms_mass  # noqa: E402

from identification.gms import lane_swarm_kernel, search_bounds, share_plan, swarm_cost  # noqa: E402

SWARM_COST = "identification.gms.swarm_cost"
_swarm_cost = swarm_cost

BLOCKS = 4
SETTINGS = GMSPSOSettings()
PARTICLES = SETTINGS.swarm.particles
TARGET_NS = 100.0  # per particle per sample
TARGET_SPEEDUP = 50.0
TARGET_STUDY_S = 60.0
AGREE_V = 1e-10  # m/s, Python loop against simulate_gms_mass
ROOT = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------------

def make_data(seed: int):
    """Force, noisy velocity and a uniform swarm (particles x dim) from one generator."""
    rng = np.random.default_rng(seed)
    u = force_record(rng, SETTINGS)
    truth = simulate_gms_mass(THESIS_GMS, SETTINGS.mass, u, SETTINGS.Ts, SETTINGS.substeps)
    v = truth.v + SETTINGS.noise_std * rng.standard_normal(u.size)
    lower, upper = search_bounds(BLOCKS)
    swarm = lower + rng.random((PARTICLES, lower.size)) * (upper - lower)
    return u, v, truth, swarm, (lower, upper)


def serial_swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int) -> ca.Function:
    """The swarm cost (``identification.gms.swarm_cost``) on one thread."""
    return swarm_cost(n_blocks, Ts, n, substeps, particles, parallelization="serial")


def scalar_swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int,
                      parallelization: str = "thread") -> ca.Function:
    """CasADi's generated C of the rollout mapped over the particles (``implementation='scalar'``)."""
    return swarm_cost(n_blocks, Ts, n, substeps, particles, parallelization, implementation="scalar")


def swarm_costs(fun, swarm, u, v):
    """The study's call: ``evaluate(cost, swarm.T, m, u[None, :], v[None, :])`` -> (particles,)."""
    return evaluate(fun, swarm.T, SETTINGS.mass, u[None, :], v[None, :])[0].ravel()


# --------------------------------------------------------------------------------------------
# the plain Python loop (the scheme of workbench.plants.friction, module notes)
# --------------------------------------------------------------------------------------------

def physical(theta, n_blocks: int = BLOCKS) -> list[float]:
    """Swarm position -> GMS vector, as the study's mapping (alpha normalised, F_C <= F_S, logs undone)."""
    theta = [float(t) for t in theta]
    weights, log_k = theta[5:5 + n_blocks], theta[5 + n_blocks:]
    total = 0.0
    for w in weights:
        total += w
    return [theta[0], theta[1], min(theta[2], theta[1]), 10.0 ** theta[3], theta[4],
            *[w / total for w in weights], *[10.0 ** lk for lk in log_k]]


def python_velocity(p, mass: float, u, Ts: float, substeps: int) -> list[float]:
    """Velocity at t_k of the GMS mass, from rest: symplectic Euler, stick/slip blocks (eq. 5.1-5.5)."""
    n = (len(p) - 5) // 2
    C, F_S, F_C, V_S, sigma_S = p[:5]
    alpha, k = p[5:5 + n], p[5 + n:]
    h = Ts / substeps
    hC = h * C
    blocks = range(n)
    x = vel = 0.0
    F = [0.0] * n
    slip = [False] * n
    out = []
    for uk in u:
        out.append(vel)
        for _ in range(substeps):
            total = F[0]
            for i in range(1, n):
                total = total + F[i]
            v_new = vel + h * (uk - total) / mass
            x = x + h * v_new
            s = F_C + (F_S - F_C) * math.exp(-((abs(v_new) / V_S) ** sigma_S))
            sgn = 1.0 if v_new > 0 else (-1.0 if v_new < 0 else 0.0)
            crossed = vel * v_new <= 0
            for i in blocks:
                if slip[i] and not crossed:  # slip, eq. 5.4, linearly implicit
                    F[i] = (F[i] + hC * alpha[i] * sgn) / (1 + hC / s)
                else:  # stick, eq. 5.3; slips from the next step when the force passes alpha_i s(v+)
                    f = F[i] + h * k[i] * v_new
                    F[i] = f
                    slip[i] = abs(f) > alpha[i] * s
            vel = v_new
    return out


def python_cost(theta, mass, u, v_meas, Ts, substeps) -> float:
    """Eq. 5.71 for one particle: mean squared velocity error."""
    sim = python_velocity(physical(theta), mass, u, Ts, substeps)
    acc = 0.0
    for a, b in zip(v_meas, sim):
        d = a - b
        acc += d * d
    return acc / len(sim)


def python_objective(u, v_meas):
    """A pyswarms objective ``(n_particles, dim) -> (n_particles,)``, particle by particle."""
    u_list, v_list = u.tolist(), v_meas.tolist()

    def objective(swarm):
        return np.array([python_cost(theta, SETTINGS.mass, u_list, v_list, SETTINGS.Ts, SETTINGS.substeps)
                         for theta in swarm])

    return objective


def pyswarms_one_iteration(objective, swarm, bounds):
    """One GlobalBestPSO iteration (one swarm evaluation) from ``swarm``; returns the best cost."""
    from pyswarms.single import GlobalBestPSO

    optimizer = GlobalBestPSO(n_particles=swarm.shape[0], dimensions=swarm.shape[1],
                              options={"c1": 1.0, "c2": 1.0, "w": 0.9}, bounds=bounds, init_pos=swarm.copy())
    best, _ = optimizer.optimize(objective, iters=1, verbose=False)
    return best


# --------------------------------------------------------------------------------------------
# the CasADi virtual machine (subprocess with WORKBENCH_NO_COMPILE=1)
# --------------------------------------------------------------------------------------------

def vm_worker() -> int:
    """Time (s) uncompiled, on 2 threads and 1; print one JSON line."""
    from workbench.compile import compiler

    assert compiler() is None, "the VM worker needs WORKBENCH_NO_COMPILE=1"
    u, v, _, swarm, _ = make_data(ARGS.seed)
    n = u.size
    runs = ARGS.repeats or 3
    out = {}
    for key, build in (("thread", scalar_swarm_cost), ("serial", lambda *a: scalar_swarm_cost(*a, "serial"))):
        fun = build(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps, PARTICLES)
        t = measure(lambda: swarm_costs(fun, swarm, u, v), runs, gc_off=False)
        out[key] = {"median": t.median, "min": t.min, "runs": t.runs, "costs": t.result.tolist()}
    print(json.dumps(out))
    return 0


def run_vm(runs: int):
    env = dict(os.environ, WORKBENCH_NO_COMPILE="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--vm-worker", "--seed", str(ARGS.seed), "--repeats", str(runs)]
    if ARGS.blas_threads is not None:
        cmd += ["--blas-threads", str(ARGS.blas_threads)]
    done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------

def main() -> int:
    quick = ARGS.quick
    runs = ARGS.repeats or (5 if quick else 21)
    vm_runs = 1 if quick else 3
    n_base = ARGS.baseline_particles or (5 if quick else PARTICLES)
    study_timed = (not ARGS.no_study) and (ARGS.study or not quick)
    logging.getLogger("pyswarms").setLevel(logging.WARNING)
    try:
        import pyswarms  # noqa: F401
        have_pyswarms, pyswarms_version = True, pyswarms.__version__
    except ImportError:
        have_pyswarms, pyswarms_version = False, None

    print(f"bench_gms_swarm: whole-swarm GMS cost, {PARTICLES} particles, {BLOCKS} blocks, Ts = {SETTINGS.Ts:g} s, "
          f"{SETTINGS.substeps} substeps, {SETTINGS.duration:g} s record")
    print(f"date {datetime.date.today().isoformat()}; {machine_line()}")
    print(f"mode {'quick' if quick else 'full'}: compiled cases {runs} timed runs after one warm-up, VM {vm_runs}, "
          f"Python baseline {n_base} particles once; seed {ARGS.seed}; cache {cache_dir()}; "
          f"pyswarms {pyswarms_version or 'NOT AVAILABLE'}; swarm cost {SWARM_COST}")
    print()

    u, v, truth, swarm, bounds = make_data(ARGS.seed)
    n = u.size
    sub = n * SETTINGS.substeps

    # ---- first call (symbolic build, gcc or cached library) -------------------------------------
    before = library_files()
    t_build, _, _, cost_fun = measure(lambda: _swarm_cost(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps, PARTICLES), **ONCE)
    t_first, _, _, _ = measure(lambda: swarm_costs(cost_fun, swarm, u, v), **ONCE)
    gcc_ran = bool(library_files() - before)
    serial_fun = serial_swarm_cost(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps, PARTICLES)
    scalar_fun = scalar_swarm_cost(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps, PARTICLES)
    scalar_serial = scalar_swarm_cost(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps, PARTICLES, "serial")
    _, math_kind = lane_swarm_kernel(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps)
    _, share, calls = share_plan(PARTICLES, "thread", lanes.lane_width())
    plan = [g * lanes.lane_width() for g in calls] if math_kind else []

    # ---- agreement ------------------------------------------------------------------------------
    gms_p = THESIS_GMS.vector().tolist()
    v_py = np.array(python_velocity(gms_p, SETTINGS.mass, u.tolist(), SETTINGS.Ts, SETTINGS.substeps))
    dv = float(np.max(np.abs(v_py - truth.v)))
    costs_a = swarm_costs(cost_fun, swarm, u, v)
    costs_b = swarm_costs(serial_fun, swarm, u, v)
    costs_s = swarm_costs(scalar_fun, swarm, u, v)
    objective = python_objective(u, v)
    t_check, _, _, costs_py = measure(lambda: objective(swarm[:n_base]), **ONCE)
    dcost_ab = float(np.max(np.abs(costs_b - costs_a) / np.abs(costs_a)))
    rel_as = np.abs(costs_s - costs_a) / np.abs(costs_s)
    dcost_py = float(np.max(np.abs(costs_py - costs_a[:n_base]) / np.abs(costs_a[:n_base])))

    # ---- timings --------------------------------------------------------------------------------
    a = measure(lambda: swarm_costs(cost_fun, swarm, u, v), runs, budget_s=None if quick else 10.0, gc_off=False)
    b = measure(lambda: swarm_costs(serial_fun, swarm, u, v), runs, budget_s=None if quick else 10.0, gc_off=False)
    s2 = measure(lambda: swarm_costs(scalar_fun, swarm, u, v), runs, budget_s=None if quick else 10.0, gc_off=False)
    s1 = measure(lambda: swarm_costs(scalar_serial, swarm, u, v), max(3, runs // 3), gc_off=False)
    rollout = gms_mass_rollout(BLOCKS, SETTINGS.Ts, n, SETTINGS.substeps)
    kernel = buffer_kernel(rollout, np.zeros(2 + 2 * BLOCKS), u, np.concatenate([[SETTINGS.mass], gms_p]))
    k1 = measure(kernel, runs)
    if have_pyswarms:
        a_pso = measure(lambda: pyswarms_one_iteration(lambda s: swarm_costs(cost_fun, s, u, v), swarm, bounds),
                        runs, gc_off=False)
        d = measure(lambda: pyswarms_one_iteration(objective, swarm[:n_base], bounds), **ONCE)
        d_label = f"(d) Python loop, pyswarms GlobalBestPSO 1 iteration ({n_base} particles)"
        assert abs(d.result - float(np.min(costs_py))) <= 1e-12 * abs(d.result)
    else:
        a_pso = None
        d = measure(lambda: objective(swarm[:n_base]), **ONCE)
        d_label = f"(d) Python loop objective over {n_base} particles (pyswarms NOT available)"
    vm = run_vm(vm_runs)
    dcost_vm = max(float(np.max(np.abs(np.array(vm[k]["costs"]) - costs_s) / np.abs(costs_s))) for k in vm)

    study = time_study("gms-pso") if study_timed else None

    # ---- report ---------------------------------------------------------------------------------
    def per(t, particles=PARTICLES):
        return 1e9 * t / (particles * n), 1e9 * t / (particles * sub)

    print(f"record: {n} samples ({sub} substeps); first call: build {t_build:.3f} s, first evaluation {t_first:.3f} s "
          f"({'gcc compile' if gcc_ran else 'cached library'})")
    print()
    print("agreement")
    print(f"  Python loop vs simulate_gms_mass velocity (thesis parameters): max |dv| {dv:.1e} m/s "
          f"(|v| up to {np.max(np.abs(truth.v)):.3f} m/s)")
    print(f"  swarm costs, max relative difference to (a): (b) 1 thread {dcost_ab:.1e}, Python loop "
          f"({n_base} particles) {dcost_py:.1e}")
    print(f"  (a) lanes vs (s) CasADi's scalar C: median relative difference {np.median(rel_as):.1e}, max "
          f"{np.max(rel_as):.1e} (exp/log from {math_kind or 'NOT BUILT'}; a stick/slip event can amplify the last "
          f"bit); VM vs (s) {dcost_vm:.1e}")
    print(f"  lane kernel: {lanes.vector_isa()}, {lanes.lane_width()} particles per register, calls per thread "
          f"{plan} particles for a share of {share}")
    print()

    rows = [
        ("(a) swarm cost: lane-parallel kernel, 2 threads", a.median, a.min, a.runs, PARTICLES),
        ("(b) same, 1 thread", b.median, b.min, b.runs, PARTICLES),
        ("(s) CasADi's scalar C of the rollout, thread map, 2 threads", s2.median, s2.min, s2.runs, PARTICLES),
        ("(s) same, serial map (1 thread)", s1.median, s1.min, s1.runs, PARTICLES),
        ("(c) CasADi VM, thread map, 2 threads", vm["thread"]["median"], vm["thread"]["min"], vm["thread"]["runs"], PARTICLES),
        ("(c) CasADi VM, serial map", vm["serial"]["median"], vm["serial"]["min"], vm["serial"]["runs"], PARTICLES),
        (d_label, d.median, d.min, d.runs, n_base),
        ("info: compiled rollout kernel alone, 1 particle (buffer)", k1.median, k1.min, k1.runs, 1),
    ]
    if a_pso is not None:
        rows.insert(1, ("info: (a) driven by pyswarms GlobalBestPSO, 1 iteration", a_pso.median, a_pso.min, a_pso.runs,
                        PARTICLES))
    print("timings")
    print(f"  {'case':<76}{'median ms':>11}{'min ms':>10}{'runs':>6}{'ns/part/sample':>16}{'ns/part/substep':>17}")
    for label, med, mn, r, parts in rows:
        ps, pss = per(med, parts)
        print(f"  {label:<76}{1e3 * med:>11.2f}{1e3 * mn:>10.2f}{r:>6}{ps:>16.1f}{pss:>17.2f}")
    print("  ns/part/...: median / (particles x 4000 samples) and / (particles x 40000 substeps)")
    print()

    a_ns = per(a.median)[0]
    d_ns = per(d.median, n_base)[0]
    speedup = d_ns / a_ns
    print("ratios (per particle, same run)")
    print(f"  (d) Python loop / (a) compiled 2 threads: {speedup:8.1f}x")
    if a_pso is not None:
        print(f"  (d) / (a) both driven by pyswarms:        {d_ns / per(a_pso.median)[0]:8.1f}x")
    print(f"  (b) 1 thread / (a) 2 threads:             {b.median / a.median:8.2f}x  (thread gain)")
    print(f"  (s) scalar C / (a) lanes, 2 threads:      {s2.median / a.median:8.2f}x  (lane-parallel gain)")
    print(f"  (s) scalar C / (b) lanes, 1 thread:       {s1.median / b.median:8.2f}x")
    print(f"  (d) / (s) scalar C, 2 threads:            {d_ns / per(s2.median)[0]:8.1f}x")
    print(f"  (c) VM 2 threads / (s) 2 threads:         {vm['thread']['median'] / s2.median:8.1f}x")
    print(f"  (d) / (c) VM 2 threads:                   {d_ns / per(vm['thread']['median'])[0]:8.1f}x")
    print(f"  (s) serial per particle / kernel alone:   {s1.median / PARTICLES / k1.median:8.2f}x  (map + wrapper overhead)")
    print()

    checks = [
        (f"(a) <= {TARGET_NS:.0f} ns per particle per sample (Ts): {a_ns:.1f} ns "
         f"[per integration substep h: {per(a.median)[1]:.2f} ns, "
         f"{'within' if per(a.median)[1] <= TARGET_NS else 'above'} {TARGET_NS:.0f} ns if 'time step' means h]",
         a_ns <= TARGET_NS),
        (f"(a) >= {TARGET_SPEEDUP:.0f}x faster than the Python loop {'driven by pyswarms' if have_pyswarms else '(no pyswarms)'}: "
         f"{speedup:.1f}x", speedup >= TARGET_SPEEDUP),
        (f"Python loop reproduces simulate_gms_mass velocities to {AGREE_V:.0e} m/s: {dv:.1e}", dv <= AGREE_V),
    ]
    if study is not None:
        checks.append((f"full gms-pso study < {TARGET_STUDY_S:.0f} s: {study[0]:.1f} s wall (exit code {study[1]})",
                       study[0] < TARGET_STUDY_S and study[1] == 0))
    failed = False
    for text, ok in checks:
        failed |= not ok
        print(f"{'PASS' if ok else 'FAIL'}  {text}")
    vm_ns = per(vm["thread"]["median"])
    print(f"info  CasADi VM (2 threads): {vm_ns[0]:.0f} ns per particle per sample, {vm_ns[1]:.1f} per substep; "
          f"CasADi's scalar C {per(s2.median)[0]:.1f} (2 threads); lanes on 1 thread {per(b.median)[0]:.1f}")
    if study is None:
        print("info  full gms-pso study not timed (--quick or --no-study; --study forces it)")
    if not have_pyswarms:
        print("info  pyswarms not importable: (d) is the plain Python objective over the swarm without a driver")
    return 1 if (ARGS.strict and failed) else 0


if __name__ == "__main__":
    sys.exit(vm_worker() if ARGS.vm_worker else main())
