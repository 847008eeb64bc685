"""``workbench identify torsional``: grey-box PEM of a two-mass drive from a ``t, u, y`` record.

``workbench identify torsional --data FILE.csv [--json OUT] [--plot STEM] [--initial J1=..,C1=..]
[--noise-model output-error|innovations] [--initial-state estimate|zero] [--intersample zoh|foh] [--max-nfev N]``

Estimates ``J1, C1, J2, C2, K1`` (eq. 3.1-3.4) with standard deviations, fit, residual tests and the
noise-level test (:func:`identification.two_mass.identify_two_mass`). Exit 0 when converged and
validated, 1 when an estimate exists but is not validated (its warnings say why and what to try) or
the solver did not converge (then no estimates), 2 for bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "two-mass torsional drive (eq. 3.1-3.4) by grey-box prediction-error minimisation from a t, u, y record"


def configure(parser: argparse.ArgumentParser) -> None:
    """Flags of ``identify torsional``."""
    from workbench.commands._argtypes import positive_int

    parser.add_argument("--data", type=Path, required=True, help="CSV with columns t (s), u (N m), y (rad/s)")
    parser.add_argument("--json", type=Path, help="write the estimates as JSON here")
    parser.add_argument("--plot", type=Path, help="write compare and residual figures to this PNG stem")
    parser.add_argument("--initial", default="", help="initial guesses, e.g. J1=2e-3,C1=1e-3 (the rest from the data)")
    parser.add_argument("--noise-model", default="output-error", choices=["output-error", "innovations"])
    parser.add_argument("--initial-state", default="estimate", choices=["estimate", "zero"])
    parser.add_argument("--intersample", default="zoh", choices=["zoh", "foh"],
                        help="input between samples: zoh = held (a DAC, default), foh = interpolated linearly "
                             "(records simulated by python-control forced_response or lsim 'foh')")
    parser.add_argument("--max-nfev", type=positive_int("--max-nfev"), default=200,
                        help="largest number of model evaluations per start (default 200)")


def plot_outputs(stem: Path) -> tuple[Path, Path]:
    """The two PNG files ``--plot STEM`` writes."""
    stem = stem.with_suffix("")
    return stem.with_name(stem.name + "_compare.png"), stem.with_name(stem.name + "_residuals.png")


def run(args) -> int:
    """Identify, print the report, write ``--json`` and ``--plot``; return the exit code."""
    from identification.pem import PEMSettings
    from identification.two_mass import identify_two_mass, parse_initial
    from workbench.io import load_csv
    from workbench.outputs import check_output, write_json_atomically
    from workbench.plants.torsional import TwoMassParameters

    if args.json is not None:
        check_output(args.json, "--json", [args.data])
    if args.plot is not None:
        for png in plot_outputs(args.plot):
            check_output(png, "--plot", [args.data, args.json])
    initial = parse_initial(args.initial) if args.initial else None
    for name, value in (initial or {}).items():  # validates each guess before any work
        TwoMassParameters(**{**dict.fromkeys(TwoMassParameters.names, 1.0), name: value})
    settings = PEMSettings(noise_model=args.noise_model, initial_state=args.initial_state, max_nfev=args.max_nfev,
                           intersample=args.intersample)
    data = load_csv(args.data, min_samples=80)
    result, starts = identify_two_mass(data, initial, settings)
    print(f"{args.data}: {data.n_samples} samples, Ts = {data.Ts:.6g} s; starts tried: "
          + ", ".join(f"{k} ({'converged' if v['converged'] else 'not converged'})" for k, v in starts.items() if k != "chosen"))
    print(result.report())
    payload = result.to_json()
    payload["starts"] = starts
    if not result.converged:
        for key in ("params", "std", "std_classical", "std_robust"):
            payload[key] = None
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    if args.plot is not None and result.converged:
        from identification.pem import simulate_estimate
        from workbench.plants.torsional import two_mass_model
        from workbench.plots import compare_figure, residual_figure

        compare, residuals = plot_outputs(args.plot)
        compare.parent.mkdir(parents=True, exist_ok=True)
        compare_figure(data, simulate_estimate(result, two_mass_model(), data), result.fit_simulation,
                       compare, f"{args.data.name}: measured and identified model")
        residual_figure(result.analysis, residuals)
        print(f"wrote {compare} and {residuals}")
    return result.verdict.exit_code
