"""``workbench identify gms``: GMS friction of a mass (eq. 5.1-5.5) from a ``t, u, v`` record.

``workbench identify gms --data FILE.csv [--blocks 1-6 | --blocks 4] [--method pso|nlp|pso+nlp]
[--solver ipopt|lm] [--mass M] [--seed N] [--json OUT]``

Particle swarm (thesis 5.3), multi-start smoothed NLP with exact derivatives, or the swarm polished by
the NLP (:mod:`identification.gms`, :mod:`identification.gms_nlp`), each scored on the hybrid model,
with Cramer-Rao standard deviations at the estimate (:mod:`identification.gms_fisher`).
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
    from workbench.commands._argtypes import positive_float, seed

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
    parser.add_argument("--seed", type=seed, default=0, help="seed of the particle swarm and the NLP starts (default 0)")


def run(args) -> int:
    """Identify, print the report, write ``--json``; return the exit code."""
    import numpy as np

    from identification.gms import chosen_block_count, identify_gms, validate_friction_record
    from identification.gms_fisher import identifiability
    from identification.gms_nlp import POLISH_SCHEDULE, NLPSettings, identify_gms_nlp, polish_gms
    from workbench.errors import EXIT_NOT_VALIDATED, InputError
    from workbench.io import load_csv
    from workbench.outputs import check_output, write_json_atomically

    if args.json is not None:
        check_output(args.json, "--json", [args.data])
    if args.solver is not None and args.method == "pso":
        raise InputError("--solver applies to --method nlp or pso+nlp only (the particle swarm has no NLP solver)")
    solver = args.solver or "ipopt"
    data = load_csv(args.data, columns=("t", "u", "v"), min_samples=50)
    validate_friction_record(data)
    blocks = args.blocks
    mass = args.mass
    rng = np.random.default_rng(args.seed)
    report = lambda b, J: print(f"{b} block(s): J {J:.4e} (m/s)^2", file=sys.stderr)  # noqa: E731
    if args.method == "nlp":
        fits = {}
        for b in blocks:
            fits[b] = identify_gms_nlp(data, mass, b, rng, NLPSettings(solver=solver))
            report(b, fits[b].cost)
    else:
        fits = identify_gms(data, mass, blocks, rng, progress=report)
        if args.method == "pso+nlp":
            fits = {b: polish_gms(data, mass, fit, NLPSettings(schedule=POLISH_SCHEDULE, solver=solver))
                    for b, fit in fits.items()}
    chosen = chosen_block_count(fits)
    fit = fits[chosen]
    noise_std = float(np.sqrt(fit.cost))
    bounds = identifiability(fit.params, mass, data.u, data.Ts, noise_std) if noise_std > 0 else None
    print(f"{args.data}: {data.n_samples} samples, Ts = {data.Ts:.6g} s, mass {mass:g} kg; method {args.method}"
          f"{'' if args.method == 'pso' else f' (solver {solver})'}, block counts {', '.join(map(str, blocks))}")
    for b, f in fits.items():
        print(f"  {b} block(s): J = {f.cost:.4e} (m/s)^2 on the hybrid model"
              f"{'  <- chosen (smallest within 5 % of the best)' if b == chosen else ''}")
    validated = getattr(fit, "success", True)
    if args.method != "pso":
        print(f"  {fit.message}")
    width = max(map(len, fit.params.names()))
    if bounds is not None:
        print(f"  Cramer-Rao std at the estimate (noise std {noise_std:.3g} m/s from the residual; smoothed model eps "
              f"{bounds.eps:g}, {bounds.smoothing_gap:.2g} m/s RMS from the hybrid one"
              f"{'' if bounds.valid else ', ABOVE half the noise: bounds approximate'}; rank {bounds.rank}/{bounds.dimension}):")
    for i, (name, value, unit) in enumerate(zip(fit.params.names(), fit.params.vector(), fit.params.units())):
        crb = ""
        if bounds is not None:
            std = bounds.std[i]
            crb = (f" +- {std:.3g} ({100 * bounds.relative_std[i]:.2g} %)" if np.isfinite(std)
                   else " +- unidentifiable from this record")
        print(f"  {name:<{width}} = {value:<12.6g} {unit:<4}{crb}")
    identifiability_json = bounds.to_json() if bounds is not None else None
    payload = {"method": args.method, "solver": None if args.method == "pso" else solver, "mass": mass,
               "seed": args.seed, "chosen_blocks": chosen,
               "params": dict(zip(fit.params.names(), fit.params.vector().tolist())), "cost": fit.cost,
               "success": bool(validated), "message": getattr(fit, "message", "thesis particle swarm"),
               "crb_std": identifiability_json["crb_std"] if bounds is not None else None,
               "identifiability": identifiability_json,
               "cost_per_block_count": {str(b): f.cost for b, f in fits.items()},
               "fits": {str(b): f.to_json() for b, f in fits.items()}}
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    if not validated:
        print("the hybrid simulation contradicts the smoothed NLP fit: not a success", file=sys.stderr)
        return EXIT_NOT_VALIDATED
    return 0
