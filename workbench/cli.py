"""The ``workbench`` command.

``workbench list``
    Studies, the thesis tables and figures each regenerates, rough run times.
``workbench reproduce [STUDY ... | all] [--quick] [--seed N] [--out DIR] [--spawn]``
    Run studies; each writes ``DIR/<study>/{result.json, table.md, *.png, recording.rrd}``.
``workbench identify torsional --data FILE.csv [--json OUT] [--initial J1=..,..] [--noise-model M] [--seed N]``
    Grey-box identification of a two-mass drive from a ``t,u,y`` CSV record.

Bad input gives a one-line message naming the problem and exit code 2, with nothing written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from workbench.errors import InputError

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit code 2, like every other bad input
        raise InputError(message)


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the documentation and tests)."""
    parser = _Parser(prog="workbench", description="Identification, iterative tuning and adaptive control "
                     "of mechanical systems: regenerates the thesis' tables and figures.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the studies and what they regenerate")

    rep = sub.add_parser("reproduce", help="run studies and write their results")
    rep.add_argument("studies", nargs="*", default=["all"], metavar="STUDY", help="study names, or 'all' (default)")
    rep.add_argument("--quick", action="store_true", help="reduced settings, each study under ~20 s")
    rep.add_argument("--seed", type=_seed, default=0, help="seed of every random draw (default 0)")
    rep.add_argument("--out", type=Path, default=Path("logs"), help="output folder (default logs/)")
    rep.add_argument("--spawn", action="store_true", help="also stream each recording to a Rerun viewer")

    ident = sub.add_parser("identify", help="identify a plant from measured data")
    ident.add_argument("plant", choices=["torsional"], help="plant structure (two-mass torsional drive)")
    ident.add_argument("--data", type=Path, required=True, help="CSV with columns t (s), u (N m), y (rad/s)")
    ident.add_argument("--json", type=Path, help="write the estimates as JSON here")
    ident.add_argument("--initial", default="", help="initial guesses, e.g. J1=2e-3,C1=1e-3 (the rest from the data)")
    ident.add_argument("--plot", type=Path, help="write compare and residual figures to this PNG stem")
    ident.add_argument("--noise-model", default="output-error", choices=["output-error", "innovations"])
    ident.add_argument("--initial-state", default="estimate", choices=["estimate", "zero"])
    ident.add_argument("--max-nfev", type=int, default=200, help="largest number of model evaluations per start (default 200)")
    ident.add_argument("--seed", type=_seed, default=0, help="accepted for uniformity; the method draws no random numbers")
    return parser


def _list() -> int:
    from studies import REGISTRY

    width = max(len(name) for name in REGISTRY)
    for info in REGISTRY.values():
        print(f"{info.name:<{width}}  {info.title}")
        print(f"{'':<{width}}  regenerates: {', '.join(info.regenerates)}")
        print(f"{'':<{width}}  run time: {info.runtime_full} full, {info.runtime_quick} with --quick")
    return 0


def _reproduce(args) -> int:
    from studies import REGISTRY
    from studies._common import run_study

    names = list(REGISTRY) if args.studies == ["all"] or "all" in args.studies else args.studies
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise InputError(f"unknown study {', '.join(map(repr, unknown))}; known: {', '.join(REGISTRY)} (or 'all')")
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out: {str(args.out)!r} exists and is not a folder")
    for name in names:
        info = REGISTRY[name]
        print(f"running {name} ({'quick' if args.quick else 'full'}, seed {args.seed}): {info.title}", file=sys.stderr)
        folder = run_study(name, info.title, list(info.regenerates), info.load_run(), args.out, args.seed,
                           args.quick, spawn=args.spawn)
        print(f"{name}: wrote {folder}/ (result.json, table.md, figures, recording.rrd)")
    return 0


def _write_json_atomically(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(handle, "w") as stream:
        json.dump(payload, stream, indent=2, allow_nan=False)
        stream.write("\n")
    os.replace(partial, path)


def _identify(args) -> int:
    from identification.pem import PEMSettings
    from identification.two_mass import identify_two_mass, parse_initial
    from workbench.io import load_csv

    if args.json is not None and args.json.is_dir():
        raise InputError(f"--json: {str(args.json)!r} is a folder; give a file name")
    initial = parse_initial(args.initial) if args.initial else None
    if initial:
        from workbench.plants.torsional import TwoMassParameters

        for name, value in initial.items():  # validates each guess before any work
            TwoMassParameters(**{**dict.fromkeys(TwoMassParameters.names, 1.0), name: value})
    settings = PEMSettings(noise_model=args.noise_model, initial_state=args.initial_state, max_nfev=args.max_nfev)
    data = load_csv(args.data, min_samples=80)
    result, starts = identify_two_mass(data, initial, settings)
    print(f"{args.data}: {data.n_samples} samples, Ts = {data.Ts:.6g} s; starts tried: "
          + ", ".join(f"{k} ({'converged' if v['success'] else 'not converged'})" for k, v in starts.items() if k != "chosen"))
    print(result.report())
    payload = result.to_json()
    payload["starts"] = starts
    if not result.success:
        payload["params"] = None
        payload["std"] = None
    if args.json is not None:
        _write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    if args.plot is not None and result.success:
        from identification.pem import simulate_estimate
        from workbench.plants.torsional import two_mass_model
        from workbench.plots import compare_figure, residual_figure

        stem = args.plot.with_suffix("")
        stem.parent.mkdir(parents=True, exist_ok=True)
        compare_figure(data, simulate_estimate(result, two_mass_model(), data), result.fit_simulation,
                       stem.with_name(stem.name + "_compare.png"), f"{args.data.name}: measured and identified model")
        residual_figure(result.analysis, stem.with_name(stem.name + "_residuals.png"))
        print(f"wrote {stem}_compare.png and {stem}_residuals.png")
    return 0 if result.success else EXIT_FAILED


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``workbench`` console script."""
    try:
        args = build_parser().parse_args(argv)
        if args.command == "list":
            return _list()
        if args.command == "reproduce":
            return _reproduce(args)
        return _identify(args)
    except InputError as error:
        print(f"workbench: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
