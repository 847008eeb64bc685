"""Benchmark: a 10 s adaptive friction-compensation closed loop, one compiled CasADi rollout vs a plain Python loop.

Target (issue 5): "A 10 s closed-loop run at the step size the hybrid model needs, with all adaptive
states, simulated as one compiled CasADi rollout: at least 20x faster than a plain Python-loop
implementation of the same loop; the whole friction-control study under 60 s."

Setup: the thesis plant (mass 1 kg, four-block GMS, exponential Stribeck curve, eq. 5.73-5.74) under
the adaptive velocity compensator (eq. 5.21-5.33, all 22 adaptive states: m-hat, 20 theta-hat,
Delta-hat, plus the compensator's 12 block states), from Table 5.2's initial estimates, tracking the
study's random-step velocity (``velocity_steps(default_rng(--seed), 10, 1e-4)``); controller and
plant both step at ``h = 1e-4`` s (100 000 steps), records every 1 ms.

Cases:

* (a) ours: ``workbench.friction_loop.simulate_loop`` (compiled 1000-sample chunks chained in one
  CasADi call, numpy in and out);
* (b) the CasADi virtual machine: (a) in a subprocess with ``WORKBENCH_NO_COMPILE=1``;
* (c) the baseline: the same loop (plant scheme of ``workbench.plants.friction``, compensator block
  logic and forward-Euler laws of ``workbench.controllers.friction_adaptive``) written as a plain
  Python loop on floats. Before timing it is checked to reproduce (a)'s velocity to 1e-9 m/s.

Run: ``python benchmarks/bench_friction_control.py [--quick] [--strict] [--seed S] [--no-study]``.
``--quick`` times 2 s runs and skips the VM and the study. Exit code 0 unless ``--strict`` and a
target fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

from _common import make_parser, parse_args

_PARSER = make_parser(__doc__, quick_help="2 s runs, no VM case, no study (a smoke run, ~15 s)",
                      repeats_help="timed runs of the compiled loop (default 7, quick 3)",
                      seed_help="seed of the random-step velocity")
_PARSER.add_argument("--no-study", action="store_true", help="do not time the full friction-control study")
_PARSER.add_argument("--vm-worker", action="store_true", help=argparse.SUPPRESS)
_PARSER.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)
ARGS = parse_args(_PARSER)

import datetime  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from _common import ONCE, library_files, machine_line, measure, time_study  # noqa: E402
from workbench.controllers.friction_adaptive import (  # noqa: E402
    AdaptiveSettings,
    adaptation_rates,
    parameter_scales,
    thesis_initial_estimates,
)
from workbench.friction_loop import AdaptiveController, Plant, simulate_loop  # noqa: E402
from workbench.plants.friction import THESIS_GMS  # noqa: E402
from workbench.trajectories import velocity_steps  # noqa: E402

TS, SUBSTEPS = 1e-3, 10
H = TS / SUBSTEPS
TARGET_SPEEDUP = 20.0
TARGET_STUDY_S = 60.0
AGREE_V = 1e-9  # m/s
ROOT = Path(__file__).resolve().parent.parent


def make_case(duration: float):
    trajectory = velocity_steps(np.random.default_rng(ARGS.seed), duration, H)
    controller = AdaptiveController("velocity", thesis_initial_estimates(), AdaptiveSettings())
    return Plant(THESIS_GMS, 1.0), controller, trajectory


def ours(plant, controller, trajectory):
    return simulate_loop(plant, controller, trajectory, Ts=TS, substeps=SUBSTEPS)


def python_loop(controller, trajectory):
    """The same closed loop in plain Python floats: returns the velocity at every record sample (1 ms)."""
    g = THESIS_GMS
    C, (F_S, F_C, V_S, sigma_S) = g.C, g.stribeck.vector()[:4]
    alpha, k = list(g.alpha), list(g.k)
    s, est = controller.settings, controller.initial
    N, n = est.n_blocks, est.order
    theta = [float(v) for v in est.theta()]
    m_hat, Delta = est.m, est.Delta
    gain = [float(v) for v in adaptation_rates(N, n, s) / parameter_scales(N, n, s) ** 2]
    leak = [float(v) for v in s.sigma_theta * adaptation_rates(N, n, s)]
    dx, cslip, v_last = [0.0] * N, [False] * N, [0.0] * N
    F, slip = [0.0] * len(alpha), [False] * len(alpha)
    x = v = v_prev = t = 0.0
    vs, acc = trajectory.v.tolist(), trajectory.a.tolist()
    n_theta = N + N * n
    out = []
    for j in range((len(vs) // SUBSTEPS) * SUBSTEPS):
        if j % SUBSTEPS == 0:
            out.append(v)
        crossed = v_prev * v <= 0
        omega = [0.0] * n_theta
        speed = abs(v)
        for i in range(N):
            slipping = cslip[i] and not crossed
            if slipping:
                v_last[i] = v
                dx[i] = 0.0
            else:
                dx[i] += H * v
            last = v_last[i]
            sgn = 1.0 if last > 0 else (-1.0 if last < 0 else 0.0)
            base = N + i * n
            onset, level, power, power_v = 0.0, 0.0, sgn, 1.0
            for q in range(n):
                omega[base + q] = power
                onset += theta[base + q] * power
                level += theta[base + q] * power_v
                power *= abs(last)
                power_v *= speed
            force = onset if slipping else theta[i] * dx[i] + onset
            cslip[i] = slipping or (force * v > 0 and abs(force) > level)
            omega[i] = 0.0 if slipping else dx[i]
        F_hat = 0.0
        for q in range(n_theta):
            F_hat += theta[q] * omega[q]
        e = vs[j] - v
        u = m_hat * acc[j] + s.kappa * e + F_hat + Delta * s.eta_Delta * math.tanh((s.a + s.b * t) * e)
        m_hat += H * s.gamma_m * (acc[j] * e - s.sigma_m * m_hat)
        for q in range(n_theta):
            theta[q] += H * (gain[q] * omega[q] * e - leak[q] * theta[q])
        Delta += H * s.gamma_Delta * (abs(e) - s.sigma_Delta * Delta)
        v_prev = v
        total = F[0] + F[1] + F[2] + F[3]
        v_new = v + H * (u - total)
        x += H * v_new
        sv = F_C + (F_S - F_C) * math.exp(-((max(abs(v_new), 1e-300) / V_S) ** sigma_S))
        sgn = 1.0 if v_new > 0 else (-1.0 if v_new < 0 else 0.0)
        crossed = v * v_new <= 0
        for i in range(4):
            if slip[i] and not crossed:
                F[i] = (F[i] + H * C * alpha[i] * sgn) / (1 + H * C / sv)
            else:
                F[i] = F[i] + H * k[i] * v_new
                slip[i] = abs(F[i]) > alpha[i] * sv
        v = v_new
        t += H
    return np.array(out)


def vm_worker() -> int:
    from workbench.compile import compiler

    assert compiler() is None, "the VM worker needs WORKBENCH_NO_COMPILE=1"
    case = make_case(ARGS.duration)
    ours(*case)  # build
    t = measure(lambda: ours(*case), ARGS.repeats or 3, gc_off=False)
    print(json.dumps({"median": t.median, "min": t.min, "runs": t.runs, "v": t.result.v.tolist()}))
    return 0


def run_vm(duration: float, runs: int):
    env = dict(os.environ, WORKBENCH_NO_COMPILE="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--vm-worker", "--seed", str(ARGS.seed), "--repeats",
           str(runs), "--duration", str(duration)]
    done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    quick = ARGS.quick
    duration = 2.0 if quick else 10.0
    runs = ARGS.repeats or (3 if quick else 7)
    print(f"bench_friction_control: {duration:g} s adaptive velocity loop, 4-block GMS plant, h = {H:g} s "
          f"({int(duration / H)} steps), records every {TS:g} s")
    print(f"date {datetime.date.today().isoformat()}; {machine_line()}")
    print(f"mode {'quick' if quick else 'full'}: compiled {runs} timed runs after one warm-up; Python loop once; "
          f"seed {ARGS.seed}")
    print()
    case = make_case(duration)
    before = library_files()
    first = measure(lambda: ours(*case), **ONCE)
    gcc_ran = bool(library_files() - before)
    a = measure(lambda: ours(*case), runs, gc_off=False)
    c = measure(lambda: python_loop(case[1], case[2]), **ONCE)
    dv = float(np.max(np.abs(c.result - a.result.v)))
    vm = None if quick else run_vm(duration, 2)
    study = None if (quick or ARGS.no_study) else time_study("friction-control")

    print(f"first call {first.median:.2f} s ({'gcc compile' if gcc_ran else 'cached library'})")
    print(f"agreement: Python loop vs compiled rollout, max |dv| {dv:.1e} m/s (|v| up to "
          f"{np.max(np.abs(a.result.v)):.2g} m/s)")
    print()
    rows = [("(a) compiled rollout (simulate_loop)", a.median, a.min, a.runs)]
    if vm is not None:
        rows.append(("(b) CasADi VM (WORKBENCH_NO_COMPILE=1)", vm["median"], vm["min"], vm["runs"]))
    rows.append(("(c) plain Python loop", c.median, c.min, c.runs))
    steps = duration / H
    print(f"  {'case':<44}{'median s':>10}{'min s':>10}{'runs':>6}{'ns/step':>10}")
    for label, med, mn, r in rows:
        print(f"  {label:<44}{med:>10.3f}{mn:>10.3f}{r:>6}{1e9 * med / steps:>10.0f}")
    speedup = c.median / a.median
    print()
    print(f"ratio (c) Python loop / (a) compiled: {speedup:.1f}x")
    if vm is not None:
        print(f"ratio (b) VM / (a) compiled: {vm['median'] / a.median:.1f}x; (c) / (b): {c.median / vm['median']:.1f}x")
    checks = [(f"(a) >= {TARGET_SPEEDUP:.0f}x faster than the Python loop: {speedup:.1f}x", speedup >= TARGET_SPEEDUP),
              (f"Python loop reproduces the rollout's velocity to {AGREE_V:.0e} m/s: {dv:.1e}", dv <= AGREE_V)]
    if vm is not None:
        dvm = float(np.max(np.abs(np.array(vm["v"]) - a.result.v)))
        checks.append((f"VM reproduces the compiled velocity to {AGREE_V:.0e} m/s: {dvm:.1e}", dvm <= AGREE_V))
    if study is not None:
        checks.append((f"full friction-control study < {TARGET_STUDY_S:.0f} s: {study[0]:.1f} s wall (exit {study[1]})",
                       study[0] < TARGET_STUDY_S and study[1] == 0))
    failed = False
    print()
    for text, ok in checks:
        failed |= not ok
        print(f"{'PASS' if ok else 'FAIL'}  {text}")
    return 1 if (failed and ARGS.strict) else 0


if __name__ == "__main__":
    sys.exit(vm_worker() if ARGS.vm_worker else main())
