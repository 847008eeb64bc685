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

Run: ``python benchmarks/bench_gms_nlp.py [--quick] [--repeats N] [--seed S] [--blas-threads N]``.
"""

from __future__ import annotations

import sys

from _common import machine_line, make_parser, measure, parse_args


def main(argv=None) -> int:
    parser = make_parser(__doc__, "1000 samples, fewer repeats", "timed calls per case (default 10, quick 3)",
                         "seed of the force record")
    args = parse_args(parser, argv)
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


if __name__ == "__main__":
    sys.exit(main())
