"""Benchmark: ``workbench identify gms`` end to end (issue 11 item 6) and its accuracy on foreign records (item 1).

(a) Speed. A 2 s record at 1 kHz (2000 samples) of a four-block GMS mass simulated by the independent
reference (:mod:`workbench.testing.gms_reference`: 2 kg, ``F_C`` 0.9 N, ``F_S`` 1.6 N, a stick-slip
force of 50 ms pushes and 0.3 s rests from ``identification.gms_fisher.stick_slip_force``, noise 1e-4
m/s), identified by the command as a user runs it: ``identify gms --blocks 1-4 --mass 2`` (default
method pso, record-derived region, one zoom swarm, Cramer-Rao bounds of the chosen fit). Prints the
wall time; target: under 60 s with ``--cold-cache`` (a fresh compile cache, so gcc is included) on two
cores.

(b) With ``--draws N`` (default 0): N seeded draws of issue 11 item 1 (swarm seeded by the staged Stribeck
levels, :func:`identification.gms.staged_stribeck`) through
:func:`identification.gms_fisher.gms_robustness_trial` (machines log-uniform over mass 0.1-100 kg,
``F_C`` 0.01-100 N, ``F_S / F_C`` 1.1-3, ``V_S`` 1e-4-0.1 m/s, ``sigma_S`` 0.5-2, ``C`` 1-1e3, ``k_i``
1e2-1e7 N/m, 1-4 blocks; an identification and a fresh validation record each); prints one line per
draw and the rates: fresh-record fit >= 95 % and ``F_C`` within 5 % (target 90 %), validated, and
the exit reasons. Draw ``i`` uses ``numpy.random.default_rng([--seed, i])``.

Run: ``python benchmarks/bench_gms_identify.py [--cold-cache] [--draws N [--substeps 10]] [--method pso|pso+nlp]
[--seed S]``.
"""

from __future__ import annotations

import sys
import time

from _common import add_cold_cache_option, machine_line, make_parser, parse_args, use_cold_cache


def speed(args) -> float:
    import tempfile
    from pathlib import Path

    import numpy as np

    from identification.gms_fisher import stick_slip_force
    from workbench.cli import main
    from workbench.testing.gms_reference import GMSTruth, Experiment, record

    truth = GMSTruth(mass=2.0, C=40.0, F_S=1.6, F_C=0.9, V_S=1e-3, sigma_S=0.8, alpha=(0.4, 0.3, 0.2, 0.1),
                     k=(4e4, 2e4, 1e4, 5e3))
    rng = np.random.default_rng(args.seed)
    u = stick_slip_force(rng, 2.0, 1e-3, 3.0, 0.05, 0.3)
    rec = record(truth, Experiment(Ts=1e-3, u=u, noise_std=1e-4, peak_speed=0.0, notes=""), rng)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "record.csv"
        rec.write_csv(path)
        started = time.perf_counter()
        code = main(["identify", "gms", "--data", str(path), "--blocks", "1-4", "--mass", "2",
                     "--json", str(Path(folder) / "out.json"), "--method", args.method])
        wall = time.perf_counter() - started
    print(f"(a) identify gms --blocks 1-4 --method {args.method}, 2000 samples: {wall:.1f} s "
          f"(exit {code}; cold cache: {'yes' if args.cold_cache else 'no'}; target < 60 s cold)")
    return wall


def draws(args) -> None:
    import numpy as np

    from identification.gms_fisher import gms_robustness_trial

    rows = []
    for i in range(args.draws):
        row = gms_robustness_trial(np.random.default_rng([args.seed, i]), method=args.method, substeps=args.substeps)
        rows.append(row)
        t = row["truth"]
        print(f"  draw {i:2d}: {row['blocks_true']} blocks, m {t['mass']:.3g} kg, F_C {t['F_C']:.3g} N; chosen "
              f"{row['blocks_chosen']}, F_C error {100 * row['F_C_error']:+.1f} %, fresh fit "
              f"{row['validation_fit_percent']:.1f} %, rms/noise {row['rms_over_noise']:.3g}, exit {row['exit_code']}, "
              f"{row['wall_time_s']:.0f} s" + (f"; {row['warnings'][0][:90]}" if row["warnings"] else ""), flush=True)
    good = [abs(r["F_C_error"]) <= 0.05 and r["validation_fit_percent"] >= 95 for r in rows]
    validated = [r["exit_code"] == 0 for r in rows]
    false_success = [v and not g for v, g in zip(validated, good)]
    print(f"(b) {len(rows)} draws: fresh fit >= 95 % and F_C within 5 %: {sum(good)}/{len(rows)} "
          f"({100 * sum(good) / max(len(rows), 1):.0f} %, target 90 %); exit 0 (validated): {sum(validated)}; "
          f"exit 1 with a reason: {sum(r['exit_code'] == 1 and bool(r['warnings']) for r in rows)}; "
          f"exit 0 yet F_C or the fit off: {sum(false_success)}; median wall time "
          f"{np.median([r['wall_time_s'] for r in rows]):.0f} s")
    reasons = {}
    for r in rows:
        for w in r["warnings"]:
            key = w.split(":")[0][:60]
            reasons[key] = reasons.get(key, 0) + 1
    for key, count in sorted(reasons.items(), key=lambda kv: -kv[1]):
        print(f"    {count:2d} x {key}")


def main(argv=None) -> int:
    parser = make_parser(__doc__, "no effect (the run is one identification)", "unused", "seed of the records")
    add_cold_cache_option(parser, "identification")
    parser.add_argument("--draws", type=int, default=0, help="also run this many draws of issue 11 item 1")
    parser.add_argument("--method", choices=["pso", "pso+nlp", "nlp"], default="pso")
    parser.add_argument("--substeps", type=int, default=10, help="--draws: the estimator's substeps per sample")
    args = parse_args(parser, argv)
    folder = use_cold_cache(args, "bench_gms_identify_")
    try:
        print(machine_line())
        wall = speed(args)
        if args.draws:
            draws(args)
    finally:
        if folder is not None:
            folder.cleanup()
    return 1 if args.strict and args.cold_cache and wall >= 60 else 0


if __name__ == "__main__":
    sys.exit(main())
