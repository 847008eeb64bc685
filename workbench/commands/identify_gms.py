"""``workbench identify gms``: GMS friction of a mass (eq. 5.1-5.5) from a ``t, u, v`` record.

``workbench identify gms --data FILE.csv [--blocks 1-6 | --blocks 4] [--method pso|nlp|pso+nlp]
[--solver ipopt|lm] [--mass M] [--bounds NAME=LO:HI,...] [--zoom N] [--substeps N] [--max-seconds S] [--seed N]
[--json OUT]``

Particle swarm (thesis 5.3), multi-start smoothed NLP with exact derivatives, or the swarm polished by
the NLP (:mod:`identification.gms`, :mod:`identification.gms_nlp`), each scored on the hybrid model, in
a search region derived from the record (:func:`identification.gms.search_region_from_record`,
overridable with ``--bounds``), judged by :func:`identification.gms_fisher.gms_verdict` (exit 0 only
when converged and validated, 1 otherwise), with Cramer-Rao standard deviations at the estimate, marked
not valid when the residual tests fail (:mod:`identification.gms_fisher`). A record whose estimated
run time exceeds ``--max-seconds`` is refused before any work (exit 2) with a hint to decimate.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "GMS friction of a mass (eq. 5.1-5.5) by particle swarm and/or smoothed NLP from a t (s), u (N), v (m/s) record"


def block_counts(text: str) -> tuple[int, ...]:
    """``4``, ``2,4`` or ``1-6`` -> block counts in 1..MAX_BLOCKS, the error naming ``--blocks``."""
    from identification.gms import MAX_BLOCKS

    counts: set[int] = set()
    try:
        for part in text.split(","):
            low, sep, high = part.partition("-")
            first, last = (int(low), int(high)) if sep else (int(low), int(low))
            if not (1 <= first <= last <= MAX_BLOCKS):
                raise argparse.ArgumentTypeError(f"--blocks: block counts must lie in 1..{MAX_BLOCKS} "
                                                 f"(ranges low-high with low <= high), got {text!r}")
            counts.update(range(first, last + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--blocks must be like 4, 2,4 or 1-6, got {text!r}") from None
    return tuple(sorted(counts))


def configure(parser: argparse.ArgumentParser) -> None:
    """Flags of ``identify gms``."""
    from workbench.commands._argtypes import positive_float, positive_int, seed

    parser.add_argument("--data", type=Path, required=True, help="CSV with columns t (s), u (N), v (m/s)")
    parser.add_argument("--json", type=Path, help="write the estimates as JSON here")
    parser.add_argument("--blocks", type=block_counts, default=(1, 2, 3, 4, 5, 6),
                        help="block counts to try, e.g. 4, 2,4 or 1-6 (default 1-6)")
    parser.add_argument("--method", choices=["pso", "nlp", "pso+nlp"], default="pso",
                        help="particle swarm (thesis 5.3), multi-start smoothed NLP with exact derivatives, or the "
                             "swarm polished by the NLP (default pso)")
    parser.add_argument("--solver", choices=["lm", "ipopt"], help="--method nlp or pso+nlp: CasADi's IPOPT with "
                        "the Gauss-Newton Hessian (default ipopt: the lower costs in benchmarks/bench_gms_nlp.py "
                        "--solvers) or box-projected Levenberg-Marquardt (lm, about 3x faster)")
    parser.add_argument("--mass", type=positive_float("--mass"), default=1.0, help="the mass in kg (default 1)")
    parser.add_argument("--bounds", help="override search ranges, e.g. F_C=1:50,k=1e3:1e8 (names C, F_S/F_C, F_C, V_S, "
                        "sigma_S, k; physical units; the rest come from the record, see docs/friction-identification.md)")
    parser.add_argument("--zoom", type=int, default=1, help="--method pso or pso+nlp: further swarms in a box of a "
                        "fifth of the region around the best so far (default 1; 0 = the thesis' single swarm)")
    parser.add_argument("--substeps", type=positive_int("--substeps"), default=10,
                        help="integration steps per sample of the estimator's model (default 10, the thesis' "
                             "h = Ts / 10; more for records whose dynamics are fast beside Ts, at proportional cost)")
    parser.add_argument("--max-seconds", type=positive_float("--max-seconds"), default=900.0,
                        help="refuse, before any work, a record whose estimated run time exceeds this (default 900)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the particle swarm and the NLP starts (default 0)")


def run(args) -> int:
    """Identify, print the report, write ``--json``; return the exit code."""
    import math
    import time

    import numpy as np

    from identification.gms import parse_bounds, search_region_from_record, validate_friction_record
    from identification.gms_fisher import estimated_seconds, identify_gms_record
    from identification.pso import PSOSettings
    from workbench.errors import InputError
    from workbench.io import load_csv
    from workbench.outputs import check_output, write_json_atomically

    if args.json is not None:
        check_output(args.json, "--json", [args.data])
    if args.solver is not None and args.method == "pso":
        raise InputError("--solver applies to --method nlp or pso+nlp only (the particle swarm has no NLP solver)")
    if args.zoom < 0:
        raise InputError(f"--zoom must be an integer >= 0, got {args.zoom}")
    overrides = parse_bounds(args.bounds) if args.bounds is not None else {}
    solver = args.solver or "ipopt"
    data = load_csv(args.data, columns=("t", "u", "v"), min_samples=50)
    validate_friction_record(data)
    blocks, mass, swarm = args.blocks, args.mass, PSOSettings()
    zoom = 0 if args.method == "nlp" else args.zoom
    estimate = estimated_seconds(data.n_samples, args.substeps, blocks, args.method, swarm.particles, swarm.iterations, zoom)
    if estimate > args.max_seconds:
        fit_in = max(50, int(data.n_samples * args.max_seconds / estimate))
        raise InputError(f"data: {data.n_samples} samples x block counts {','.join(map(str, blocks))} would take about "
                         f"{estimate:.0f} s (estimate, over --max-seconds {args.max_seconds:g}); decimate the record to "
                         f"about {fit_in} samples (every {math.ceil(data.n_samples / fit_in)}th row, if the dynamics "
                         f"allow), try fewer --blocks, or raise --max-seconds")
    region = search_region_from_record(data, mass, args.substeps).with_bounds(overrides)
    started = time.perf_counter()
    last = [started]

    def iteration(b, stage, r, J):
        now = time.perf_counter()
        if now - last[0] > 5.0:
            last[0] = now
            print(f"  {b} block(s), swarm {stage + 1}, iteration {r + 1}/{swarm.iterations}: best J {J:.4e} "
                  f"({now - started:.0f} s of about {estimate:.0f} s)", file=sys.stderr)

    report = lambda b, J: print(f"{b} block(s): J {J:.4e} (m/s)^2 ({time.perf_counter() - started:.0f} s)",  # noqa: E731
                                file=sys.stderr)
    result = identify_gms_record(data, mass, blocks, np.random.default_rng(args.seed), method=args.method,
                                 solver=solver, region=region, swarm=swarm, zoom=zoom, substeps=args.substeps,
                                 progress=report,
                                 iteration_progress=iteration)
    fit, chosen, bounds = result.fit, result.chosen, result.identifiability
    print(f"{args.data}: {data.n_samples} samples, Ts = {data.Ts:.6g} s, mass {mass:g} kg; method {args.method}"
          f"{'' if args.method == 'pso' else f' (solver {solver})'}, block counts {', '.join(map(str, blocks))}")
    print("  search region (from the record" + (", --bounds" if overrides else "") + "): "
          + ", ".join(f"{n} {lo:.3g}..{hi:.3g}" for n, (lo, hi) in region.bounds.items()))
    for b, f in result.fits.items():
        d = result.diagnostics[b]
        ratio = f"{d['rms_over_noise']:.3g} x noise" if d["rms_over_noise"] is not None else "noise unknown"
        print(f"  {b} block(s): J = {f.cost:.4e} (m/s)^2 on the hybrid model, RMS residual {ratio}, fit "
              f"{d['fit_percent']:.2f} %{', validated' if result.verdicts[b].success else ''}"
              f"{'  <- chosen' if b == chosen else ''}")
    if args.method != "pso":
        print(f"  {fit.message}")
    width = max(map(len, fit.params.names()))
    if bounds is not None:
        validity = ("" if result.crb_valid else ", NOT VALID: the residual tests fail or the smoothed model departs "
                    "from the hybrid one, so the white-noise model behind them does not hold; for information only")
        print(f"  Cramer-Rao std at the estimate (noise std {bounds.noise_std:.3g} m/s from the residual; smoothed model "
              f"eps {bounds.eps:g}, {bounds.smoothing_gap:.2g} m/s RMS from the hybrid one; rank "
              f"{bounds.rank}/{bounds.dimension}{validity}):")
    for i, (name, value, unit) in enumerate(zip(fit.params.names(), fit.params.vector(), fit.params.units())):
        crb = ""
        if bounds is not None:
            std = bounds.std[i]
            crb = (f" +- {std:.3g} ({100 * bounds.relative_std[i]:.2g} %)" if np.isfinite(std)
                   else " +- unidentifiable from this record")
        print(f"  {name:<{width}} = {value:<12.6g} {unit:<4}{crb}")
    print(result.verdict.report())
    payload = {**result.to_json(), "mass": mass, "seed": args.seed, "estimated_seconds": estimate}
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return result.verdict.exit_code
