"""Benchmark: exact velocity sensitivities of the smoothed GMS mass against central finite differences.

What the NLP of ``identification.gms_nlp`` pays per Jacobian. Setup: the four-block thesis set, a
stick-slip force (``identification.gms_fisher.stick_slip_force``, amplitude 1.3 N, 50 ms pushes,
0.3 s rests, ``rng = numpy.random.default_rng(--seed)``), ``Ts = 1e-3`` s, 10 substeps, sharpness
``eps = 0.01``, 2000 samples (1000 with ``--quick``).

Cases:

* (a) one smoothed rollout (``smooth_velocity(..., sensitivities=False)``);
* (b) ours: the rollout with forward sensitivities to all 14 entries of ``p`` (mass + 13 GMS
  parameters) in one call (``smooth_velocity(..., sensitivities=True)``);
* (c) the baseline: central finite differences of (a), two rollouts per parameter (28 calls), as a
  user without AD would compute the same Jacobian; its error against (b) is printed (relative step
  ``1e-6``);
* (d) information: one hybrid rollout (``simulate_gms_mass``).

Prints the median wall time of each case and the ratio (c) / (b). No target is set by the issue; the
claim made in the README is only this measured ratio.

With ``--solvers``: the NLP's two solvers, box-projected Levenberg-Marquardt (``solver="lm"``, the
baseline) and CasADi's IPOPT with the exact gradient and the Gauss-Newton Hessian (``solver="ipopt"``),
on the ``pso-vs-nlp`` study's record and settings (its ``--seed 0`` record: 2 s, four blocks, the same
500 screened starts per seed, ``identify_gms_nlp`` with the study's :class:`NLPSettings`), in the same
run, seeds ``0..--seeds-1`` of the study's NLP streams. Two IPOPT budgets: the same nominal budget
(25 IPOPT iterations per stage, ``max_nfev = 25``) and about the same number of sensitivity rollouts
as LM (10 iterations); and LM with 3x its budget (75 evaluations per stage, about the wall time of
IPOPT with 25 iterations), to tell the solver from the budget. Prints per seed the final *hybrid*
J / noise floor, each start's J / floor, the rollouts without and with sensitivities, the wall time,
and the medians and the wall-time ratios to LM.
``--quick`` runs one seed.

Run: ``python benchmarks/bench_gms_nlp.py [--quick] [--repeats N] [--seed S] [--blas-threads N]
[--solvers [--seeds K]]``.
"""

from __future__ import annotations

import sys

from _common import machine_line, make_parser, measure, parse_args


def main(argv=None) -> int:
    parser = make_parser(__doc__, "1000 samples, fewer repeats", "timed calls per case (default 10, quick 3)",
                         "seed of the force record")
    parser.add_argument("--solvers", action="store_true", help="compare the LM and IPOPT solvers on the pso-vs-nlp "
                        "record instead")
    parser.add_argument("--seeds", type=int, default=3, help="--solvers: seeds per solver (default 3, quick 1)")
    args = parse_args(parser, argv)
    if args.solvers:
        return solvers(args)
    import numpy as np

    from identification.gms_fisher import stick_slip_force
    from identification.gms_nlp import smooth_velocity
    from workbench.compile import evaluate
    from workbench.plants.friction import THESIS_GMS, simulate_gms_mass

    n = 1000 if args.quick else 2000
    repeats = args.repeats or (3 if args.quick else 10)
    Ts, eps = 1e-3, 0.01
    u = stick_slip_force(np.random.default_rng(args.seed), n * Ts, Ts, 1.3, 0.05, 0.3)
    p = np.concatenate([[1.0], THESIS_GMS.vector()])
    plain = smooth_velocity(4, Ts, n, 10, False)
    sens = smooth_velocity(4, Ts, n, 10, True)
    rollout = lambda q: evaluate(plain, q, u[None, :], eps)[0].ravel()  # noqa: E731

    def finite_differences():
        columns = []
        for j in range(p.size):
            step = 1e-6 * abs(p[j])
            plus, minus = p.copy(), p.copy()
            plus[j] += step
            minus[j] -= step
            columns.append((rollout(plus) - rollout(minus)) / (2 * step))
        return np.column_stack(columns)

    print(machine_line())
    print(f"four-block smoothed GMS mass, {n} samples x 10 substeps, eps = {eps}")
    a = measure(lambda: rollout(p), repeats)
    b = measure(lambda: evaluate(sens, p, u[None, :], eps), repeats)
    c = measure(finite_differences, max(1, repeats // 3))
    d = measure(lambda: simulate_gms_mass(THESIS_GMS, 1.0, u, Ts), repeats)
    S = b.result[1]
    error = np.linalg.norm(c.result - S, axis=0) / np.linalg.norm(S, axis=0)
    print(f"(a) smoothed rollout                      {1e3 * a.median:8.2f} ms")
    print(f"(b) rollout + 14 forward sensitivities    {1e3 * b.median:8.2f} ms  ({b.median / a.median:.1f} rollouts)")
    print(f"(c) central differences (28 rollouts)     {1e3 * c.median:8.2f} ms  (max relative difference to (b) "
          f"{error.max():.1e})")
    print(f"(d) hybrid rollout (information)          {1e3 * d.median:8.2f} ms")
    print(f"ratio (c) / (b): {c.median / b.median:.2f}x")
    return 0


def solvers(args) -> int:
    """LM against IPOPT on the ``pso-vs-nlp`` record, same starts, same run (module notes)."""
    import time
    from dataclasses import replace

    import numpy as np

    from identification.gms_fisher import stick_slip_force
    from identification.gms_nlp import NLPSettings, identify_gms_nlp
    from studies._common import StudyContext
    from studies.pso_vs_nlp import PSOvsNLPSettings
    from workbench.experiment import ExperimentData
    from workbench.plants.friction import THESIS_GMS, simulate_gms_mass

    study = PSOvsNLPSettings()
    context = StudyContext(name="pso-vs-nlp", folder=None, seed=0, quick=False, recording=None)  # the study's streams
    u = stick_slip_force(context.rng(0), study.duration, study.Ts, study.amplitude, study.push_time, study.rest_time)
    truth = simulate_gms_mass(THESIS_GMS, study.mass, u, study.Ts, study.substeps)
    v = truth.v + study.noise_std * context.rng(1).standard_normal(u.size)
    data = ExperimentData(truth.t, u, v, study.Ts)
    floor = float(np.mean((v - truth.v) ** 2))
    variants = {"LM, 25 evaluations per stage (study)": replace(study.nlp, solver="lm"),
                "IPOPT, 25 iterations per stage": replace(study.nlp, solver="ipopt"),
                "IPOPT, 10 iterations per stage": replace(study.nlp, solver="ipopt", max_nfev=10),
                "LM, 75 evaluations per stage": replace(study.nlp, solver="lm", max_nfev=75)}
    for solver in ("lm", "ipopt"):  # warm-up: compilation and IPOPT's first call outside the timings
        settings = NLPSettings(starts=1, screening=1, max_nfev=2, schedule=(0.1,), solver=solver)
        identify_gms_nlp(data, study.mass, study.blocks, np.random.default_rng(0), settings, study.substeps)
    print(machine_line())
    print(f"pso-vs-nlp record: {data.n_samples} samples, {study.blocks} blocks, noise floor {floor:.3e} (m/s)^2; "
          "J on the hybrid model; rollouts = plain + with sensitivities (+ 500 hybrid screening rollouts each)")
    rows = {name: [] for name in variants}
    for seed in range(1 if args.quick else args.seeds):
        for name, settings in variants.items():
            started = time.perf_counter()
            fit = identify_gms_nlp(data, study.mass, study.blocks, context.rng(3, seed), settings, study.substeps)
            wall = time.perf_counter() - started
            rows[name].append((fit.cost / floor, fit.nfev, fit.njev, wall))
            starts = ", ".join(f"{s.hybrid_cost / floor:.3g}" for s in fit.starts)
            print(f"seed {seed}  {name:<38s} J/floor {fit.cost / floor:8.3f}  (starts {starts})  "
                  f"rollouts {fit.nfev:5d} + {fit.njev:4d}  {wall:6.1f} s", flush=True)
    base = float(np.median([r[3] for r in rows[next(iter(variants))]]))
    print("medians over seeds:")
    for name, values in rows.items():
        ratio, nfev, njev, wall = (float(np.median(c)) for c in zip(*values))
        success = sum(r[0] <= 1.5 for r in values)
        print(f"  {name:<38s} J/floor {ratio:7.3f} (best {min(r[0] for r in values):.3f}, J <= 1.5 floor on {success}/"
              f"{len(values)})  rollouts {nfev:.0f} + {njev:.0f}  wall {wall:.1f} s  ({wall / base:.2f}x LM)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
