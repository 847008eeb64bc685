"""The ``workbench`` command.

``workbench list``
    Studies, the thesis tables and figures each regenerates, rough run times.
``workbench reproduce [STUDY ... | all] [--quick] [--seed N] [--out DIR] [--spawn]``
    Run studies; each writes ``DIR/<study>/{result.json, table.md, *.png, recording.rrd}``.
``workbench identify torsional --data FILE.csv [--json OUT] [--initial J1=..,..] [--noise-model M] [--seed N]``
    Grey-box identification of a two-mass drive from a ``t,u,y`` CSV record.
``workbench identify stribeck --data FILE.csv [--order N] [--range VMIN:VMAX] [--json OUT]``
    Least-squares polynomial Stribeck approximator (thesis eq. 5.15) from a ``v,f`` CSV record.
``workbench tune ift --ratio 1:1|1:3 --method M [--iterations N] [--plant PARAMS.json] [--initial KP=..,..] [--json OUT] ...``
    Iterative feedback tuning of the CGT 2DOF controller on a virtual ECP 205 (thesis 3.4-3.5).

Bad input gives a one-line message naming the problem and exit code 2, with nothing written.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

from workbench.commands._argtypes import positive_float as _positive_float
from workbench.commands._argtypes import positive_int as _positive_int
from workbench.commands._argtypes import seed as _seed  # the plugins import these names from here too
from workbench.errors import InputError

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
TUNE_MIN_DURATION = 1.0  # s: shortest experiment ``tune`` accepts (100 samples at Ts = 0.01 s)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit code 2, like every other bad input
        raise InputError(message)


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
    ident.add_argument("plant", choices=["torsional", "stribeck", "gms", *_IDENTIFY_PLUGINS],
                       help="torsional: two-mass torsional drive; stribeck: polynomial Stribeck curve (eq. 5.15); "
                            "gms: GMS friction of a mass (eq. 5.1-5.5) by particle swarm"
                            + "".join(f"; {name}: {_plugin(module).HELP}" for name, module in _IDENTIFY_PLUGINS.items()))
    ident.add_argument("--data", type=Path, required=True,
                       help="CSV with columns t (s), u (N m), y (rad/s) (torsional); v (m/s), f (N) (stribeck); "
                            "t (s), u (N), v (m/s) (gms)")
    ident.add_argument("--json", type=Path, help="write the estimates as JSON here")
    ident.add_argument("--initial", default="", help="initial guesses, e.g. J1=2e-3,C1=1e-3 (the rest from the data)")
    ident.add_argument("--plot", type=Path, help="write compare and residual figures to this PNG stem")
    ident.add_argument("--noise-model", default="output-error", choices=["output-error", "innovations"])
    ident.add_argument("--initial-state", default="estimate", choices=["estimate", "zero"])
    ident.add_argument("--max-nfev", type=int, default=200, help="largest number of model evaluations per start (default 200)")
    ident.add_argument("--seed", type=_seed, default=0, help="gms: seed of the particle swarm (default 0); "
                       "torsional and stribeck draw no random numbers")
    ident.add_argument("--order", type=_stribeck_order, help="stribeck: order n of eq. 5.15, 1..20 (default 4)")
    ident.add_argument("--range", dest="v_range", type=_velocity_range, metavar="VMIN:VMAX",
                       help="stribeck: fit only samples with VMIN <= |v| <= VMAX (m/s; default all)")
    ident.add_argument("--blocks", type=_block_counts, help="gms: block counts to try, e.g. 4, 2,4 or 1-6 (default 1-6)")
    ident.add_argument("--method", choices=["pso", "nlp", "pso+nlp"], default="pso",
                       help="gms: particle swarm (thesis 5.3), multi-start smoothed NLP with exact derivatives, or the "
                            "swarm polished by the NLP (default pso)")
    ident.add_argument("--solver", choices=["lm", "ipopt"], help="gms, --method nlp or pso+nlp: CasADi's IPOPT with "
                       "the Gauss-Newton Hessian (default ipopt: the lower costs in benchmarks/bench_gms_nlp.py "
                       "--solvers) or box-projected Levenberg-Marquardt (lm, about 3x faster)")
    ident.add_argument("--mass", type=_positive_float("--mass"), help="gms: the mass in kg (default 1)")

    tune = sub.add_parser("tune", help="tune a controller by iterative feedback tuning on a virtual rig")
    tune.add_argument("algorithm", choices=["ift"], help="tuning method (iterative feedback tuning, thesis 3.4)")
    tune.add_argument("--ratio", required=True, choices=["1:1", "1:3"],
                      help="inertia ratio: the thesis' initial estimates, iterations and (without --plant) true plant")
    tune.add_argument("--method", required=True, choices=["thesis", "conventional", "oracle", "identify"],
                      help="how the output gradient is obtained (see the README)")
    tune.add_argument("--iterations", type=_positive_int("--iterations"),
                      help="IFT iterations (default: the thesis' 40 for 1:1, 70 for 1:3)")
    tune.add_argument("--plant", type=Path, help="JSON object {J1, C1, J2, C2, K1} of the virtual rig's true plant "
                      "(default: the thesis' plant of --ratio)")
    tune.add_argument("--initial", default="", help="override initial estimates, e.g. KP=0.01,J2=8e-3 "
                      "(names KP, KI, J1, J2, C1, C2, K1; the rest from the thesis' table)")
    tune.add_argument("--step-size", type=_positive_float("--step-size"), default=0.5,
                      help="step size gamma of eq. 3.48 (default 0.5)")
    tune.add_argument("--safeguards", action="store_true",
                      help="project the gains, check stability, limit each physical step to 20%% (default: thesis as written)")
    tune.add_argument("--seed", type=_seed, default=0, help="seed of the command signal and the measurement noise (default 0)")
    tune.add_argument("--json", type=Path, help="write the result as JSON here")
    tune.add_argument("--duration", type=_positive_float("--duration"), default=150.0,
                      help="length of each experiment in s (default 150, at least 1)")

    if _SIMULATE_PLUGINS:
        simulate = sub.add_parser("simulate", help="simulate a controlled plant and report its tracking errors")
        systems = simulate.add_subparsers(dest="system", required=True, parser_class=_Parser)
        for name, module in _SIMULATE_PLUGINS.items():
            plugin = _plugin(module)
            plugin.configure(systems.add_parser(name, help=plugin.HELP))
    return parser


# Subcommands that live in their own modules: each module has ``HELP`` (one line) and
# ``run(args) -> int``; a ``simulate`` module also has ``configure(parser)``, an ``identify`` module
# reads only the shared ``identify`` flags (``--data``, ``--json``, ``--seed``).  A module that is not
# installed is left out.
def _available(modules: dict[str, str]) -> dict[str, str]:
    import importlib.util

    return {name: module for name, module in modules.items() if importlib.util.find_spec(module) is not None}


def _plugin(module: str):
    import importlib

    return importlib.import_module(module)


_SIMULATE_PLUGINS = _available({
    "friction": "workbench.commands.simulate_friction",
    "suspension": "workbench.commands.simulate_suspension",
})
_IDENTIFY_PLUGINS = _available({
    "mr-damper": "workbench.commands.identify_mr_damper",
})


def _block_counts(text: str) -> tuple[int, ...]:
    """``4``, ``2,4`` or ``1-6`` -> block counts in 1..10, the error naming ``--blocks``."""
    counts = []
    try:
        for part in text.split(","):
            low, sep, high = part.partition("-")
            counts += list(range(int(low), int(high) + 1)) if sep else [int(low)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--blocks must be like 4, 2,4 or 1-6, got {text!r}") from None
    if not counts or any(not 1 <= c <= 10 for c in counts):
        raise argparse.ArgumentTypeError(f"--blocks: block counts must lie in 1..10, got {text!r}")
    return tuple(sorted(set(counts)))


def _identify_gms(args) -> int:
    """``workbench identify gms``: GMS friction from a ``t,u,v`` record by PSO, NLP or PSO+NLP, with CRBs."""
    import numpy as np

    from identification.gms import chosen_block_count, identify_gms, validate_friction_record
    from identification.gms_fisher import identifiability
    from identification.gms_nlp import POLISH_SCHEDULE, NLPSettings, identify_gms_nlp, polish_gms
    from workbench.errors import require_positive
    from workbench.io import load_csv

    if args.json is not None and args.json.is_dir():
        raise InputError(f"--json: {str(args.json)!r} is a folder; give a file name")
    if args.solver is not None and args.method == "pso":
        raise InputError("--solver applies to --method nlp or pso+nlp only (the particle swarm has no NLP solver)")
    solver = args.solver or "ipopt"
    data = load_csv(args.data, columns=("t", "u", "v"), min_samples=50)
    validate_friction_record(data)
    blocks = args.blocks or (1, 2, 3, 4, 5, 6)
    mass = 1.0 if args.mass is None else require_positive("--mass", args.mass, "kg")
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
        _write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    if not validated and args.method == "nlp":
        print("the hybrid simulation contradicts the smoothed NLP fit: not a success", file=sys.stderr)
        return EXIT_FAILED
    return 0


def _stribeck_order(text: str) -> int:
    """An argparse type: the polynomial order of ``identify stribeck``, an integer in 1..20."""
    from identification.stribeck_fit import MAX_ORDER

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--order must be an integer in 1..{MAX_ORDER}, got {text!r}") from None
    if not 1 <= value <= MAX_ORDER:
        raise argparse.ArgumentTypeError(f"--order must be an integer in 1..{MAX_ORDER}, got {text!r}")
    return value


def _velocity_range(text: str) -> tuple[float, float]:
    """An argparse type: ``VMIN:VMAX`` with ``0 <= VMIN < VMAX`` finite (m/s)."""
    low, sep, high = text.partition(":")
    try:
        if not sep:
            raise ValueError
        vmin, vmax = float(low), float(high)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--range must be VMIN:VMAX in m/s, e.g. 0:5.3e-3, got {text!r}") from None
    if not (math.isfinite(vmin) and math.isfinite(vmax)):
        raise argparse.ArgumentTypeError(f"--range: VMIN and VMAX must be finite, got {text!r}")
    if vmin < 0:
        raise argparse.ArgumentTypeError(f"--range: VMIN must be >= 0 (the fit uses |v|), got {text!r}")
    if vmin >= vmax:
        raise argparse.ArgumentTypeError(f"--range: VMIN must be below VMAX, got {text!r}")
    return vmin, vmax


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


def _finite_json(value):
    """``value`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_json_atomically(path: Path, payload: dict) -> None:
    """Write ``payload`` to ``path`` through a temporary file and a rename; nothing is left on failure."""
    text = json.dumps(_finite_json(payload), indent=2, allow_nan=False) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(partial, 0o666 & ~umask)  # mkstemp made it private
        os.replace(partial, path)
    except BaseException:
        if os.path.exists(partial):
            os.remove(partial)
        raise


def _identify_stribeck(args) -> int:
    """``workbench identify stribeck``: least squares of eq. 5.15 on a ``v,f`` record."""
    import numpy as np

    from identification.stribeck_fit import fit_polynomial, load_stribeck_csv

    if args.json is not None and args.json.is_dir():
        raise InputError(f"--json: {str(args.json)!r} is a folder; give a file name")
    order = 4 if args.order is None else args.order
    v, f = load_stribeck_csv(args.data)
    speed = np.abs(v)
    if args.v_range is not None:
        vmin, vmax = args.v_range
        keep = (speed >= vmin) & (speed <= vmax)
        if not keep.any():
            raise InputError(f"--range {vmin:g}:{vmax:g}: no samples with |v| in the range "
                             f"(the data's |v| spans {speed.min():g} to {speed.max():g} m/s)")
        speed, f = speed[keep], f[keep]
    try:
        fit = fit_polynomial(speed, f, order)
    except InputError as error:
        raise InputError(f"data {args.data.name}: {error}") from None
    fit_range = list(args.v_range) if args.v_range is not None else [float(speed.min()), float(speed.max())]
    print(f"{args.data}: {fit.n_points} samples with |v| in [{fit_range[0]:g}, {fit_range[1]:g}] m/s; "
          f"polynomial Stribeck approximator of order {order} (eq. 5.15), least squares")
    for i, (name, beta, std) in enumerate(zip(fit.names, fit.beta, fit.std)):
        unit = "N" if i == 0 else ("N s/m" if i == 1 else f"N (s/m)^{i}")
        print(f"  {name:<8} = {beta:<14.6g} +- {std:<12.3g} {unit}")
    print(f"RMS residual {fit.rms:.4g} N; Delta_S (largest |residual|, eq. 5.16) {fit.max_error:.4g} N; "
          f"condition of the scaled regressor {fit.condition:.3g}")
    payload = fit.to_json()
    payload["range"] = fit_range
    payload["data"] = str(args.data)
    if args.json is not None:
        _write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return 0


# Which plant each non-shared 'identify' flag belongs to, and how to tell that it was given.
_IDENTIFY_FLAGS = {
    "--initial": ("torsional", lambda a: bool(a.initial)), "--plot": ("torsional", lambda a: a.plot is not None),
    "--noise-model": ("torsional", lambda a: a.noise_model != "output-error"),
    "--initial-state": ("torsional", lambda a: a.initial_state != "estimate"),
    "--max-nfev": ("torsional", lambda a: a.max_nfev != 200),
    "--order": ("stribeck", lambda a: a.order is not None), "--range": ("stribeck", lambda a: a.v_range is not None),
    "--blocks": ("gms", lambda a: a.blocks is not None), "--mass": ("gms", lambda a: a.mass is not None),
    "--method": ("gms", lambda a: a.method != "pso"), "--solver": ("gms", lambda a: a.solver is not None),
}


def _identify(args) -> int:
    for flag, (owner, given) in _IDENTIFY_FLAGS.items():
        if owner != args.plant and given(args):
            raise InputError(f"{flag} applies to 'identify {owner}' only")
    if args.plant == "stribeck":
        return _identify_stribeck(args)
    if args.plant == "gms":
        return _identify_gms(args)
    if args.plant in _IDENTIFY_PLUGINS:
        return _plugin(_IDENTIFY_PLUGINS[args.plant]).run(args)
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


def _load_plant(path: Path):
    """The true plant of the virtual rig from a JSON object with exactly the keys J1, C1, J2, C2, K1."""
    from workbench.plants.torsional import TwoMassParameters

    names = TwoMassParameters.names
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"--plant: no such file {str(path)!r}") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as error:
        raise InputError(f"--plant: cannot read {str(path)!r} ({type(error).__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(f"--plant {path}: not JSON ({error.msg} at line {error.lineno}, column {error.colno})") from None
    if not isinstance(data, dict):
        raise InputError(f"--plant {path}: expected a JSON object with keys {', '.join(names)}, got {type(data).__name__}")
    missing = [n for n in names if n not in data]
    unknown = [k for k in data if k not in names]
    if missing or unknown:
        problems = ([f"missing key(s) {', '.join(missing)}"] if missing else []) + (
            [f"unknown key(s) {', '.join(map(repr, unknown))}"] if unknown else [])
        raise InputError(f"--plant {path}: {'; '.join(problems)} (expected exactly {', '.join(names)})")
    for name in names:
        if isinstance(data[name], bool) or not isinstance(data[name], (int, float)):
            raise InputError(f"--plant {path}: {name} must be a number, got {data[name]!r}")
    try:
        return TwoMassParameters(**{name: data[name] for name in names})
    except InputError as error:
        raise InputError(f"--plant {path}: {error}") from None


def _initial_rho(text: str, base):
    """``base`` (rho order) with the ``NAME=VALUE`` overrides of ``--initial``, each entry validated."""
    from workbench.controllers.cgt import RHO_NAMES, RHO_UNITS
    from workbench.errors import require_positive

    rho = base.copy()
    seen = set()
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in RHO_NAMES:
            raise InputError(f"--initial: {item!r} is not NAME=VALUE with NAME one of {', '.join(RHO_NAMES)}")
        if name in seen:
            raise InputError(f"--initial: {name} given twice")
        seen.add(name)
        try:
            number = float(value)
        except ValueError:
            raise InputError(f"--initial: {name}={value.strip()!r} is not a number") from None
        i = RHO_NAMES.index(name)
        if i < 2:
            if not (math.isfinite(number) and number >= 0):
                raise InputError(f"--initial: {name} must be a finite number >= 0 {RHO_UNITS[i]}, got {value.strip()!r}")
        else:
            number = require_positive(f"--initial: {name}", number, RHO_UNITS[i])
        rho[i] = number
    return rho


def _finite_or_none(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _named(names, values) -> dict:
    return {name: _finite_or_none(v) for name, v in zip(names, values)}


def _tune(args) -> int:
    """``workbench tune ift``: validate everything, then run :func:`identification.ift.tune` on a virtual rig."""
    import numpy as np

    from identification.ift import IFTSettings, Safeguards, gains, loop_is_stable, plant_from_rho, tune
    from studies.ift_settings import SAFEGUARDS, THESIS_INITIAL_RHO, THESIS_ITERATIONS, reference_command
    from workbench.controllers.cgt import GAIN_NAMES, RHO_NAMES, RHO_UNITS
    from workbench.controllers.two_dof import TwoDOFSettings
    from workbench.experiment import SensorSettings, VirtualECP205
    from workbench.plants.torsional import THESIS_PLANTS, TwoMassParameters

    if args.json is not None and args.json.is_dir():
        raise InputError(f"--json: {str(args.json)!r} is a folder; give a file name")
    if args.duration < TUNE_MIN_DURATION:
        raise InputError(f"--duration must be at least {TUNE_MIN_DURATION:g} s, got {args.duration:g}")
    truth = THESIS_PLANTS[args.ratio] if args.plant is None else _load_plant(args.plant)
    plant_label = f"thesis' {args.ratio} plant" if args.plant is None else f"plant of {args.plant}"
    rho0 = _initial_rho(args.initial, THESIS_INITIAL_RHO[args.ratio])
    controller = TwoDOFSettings()
    if not loop_is_stable(truth.vector(), gains(rho0), controller):
        raise InputError(f"--initial: the initial controller KP = {rho0[0]:g} N m s/rad, KI = {rho0[1]:g} N m/rad "
                         f"destabilises the {plant_label}; start from smaller gains")
    safeguards = SAFEGUARDS if args.safeguards else Safeguards()
    iterations = args.iterations if args.iterations is not None else THESIS_ITERATIONS[args.ratio]
    settings = IFTSettings(method=args.method, iterations=iterations, step_size=args.step_size,
                           safeguards=safeguards, controller=controller)
    command_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(args.seed).spawn(2))
    command = dict(amplitude=10.0, hold_time=2.0)
    u_m = reference_command(command_rng, args.duration, controller.Ts, **command)
    sensor = SensorSettings()
    rig = VirtualECP205(truth, noise_rng, Ts=controller.Ts, sensor=sensor)

    print(f"IFT, method {args.method}, ratio {args.ratio}: {iterations} iterations of {args.duration:g} s on a "
          f"virtual ECP 205 with the {plant_label}, seed {args.seed}", file=sys.stderr)

    def progress(iteration, J, rho, accepted):
        note = "" if accepted else "  (rejected)"
        print(f"iteration {iteration:4d}  J = {J:.6g}  KP = {rho[0]:.6g}  KI = {rho[1]:.6g}{note}", file=sys.stderr)

    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # a diverging run is reported by status
        result = tune(rig, rho0, u_m, settings, truth=truth if args.method == "oracle" else None, progress=progress)

    J = result.J_accepted
    best_iteration = next(i for i, h in enumerate(result.history) if h is result.best)
    diverged = result.status.startswith("diverged")
    per_iteration = 3 if args.method == "conventional" else 1
    print(f"status: {result.status}")
    print(f"experiments: {result.experiments} ({per_iteration} per iteration)")
    rejected = sum(h.rejected for h in result.history)
    print(f"J (eq. 3.27) of the accepted iterations: initial {J[0]:.6g}, final {J[-1]:.6g}, "
          f"best {result.best.J:.6g} at iteration {best_iteration}; {rejected} iteration(s) rejected, "
          f"{result.backoffs} back-off(s), final step size {result.final_step_size:g}")
    width = max(map(len, RHO_NAMES))
    blocks = [("final estimates (after the last update)", result.rho)]
    if diverged:
        blocks.insert(0, (f"best iterate (iteration {best_iteration})", result.best.rho))
    for title, rho in blocks:
        print(f"{title}:")
        for name, value, unit in zip(RHO_NAMES, rho, RHO_UNITS):
            print(f"  {name:<{width}} = {value:<12.6g} {unit}")
    gains_final = _named(GAIN_NAMES, result.k)
    payload = {
        "method": args.method,
        "ratio": args.ratio,
        "status": result.status,
        "experiments": result.experiments,
        "J": [_finite_or_none(h.J) for h in result.history],
        "rejected": [h.rejected for h in result.history],
        "backoffs": result.backoffs,
        "final_step_size": result.final_step_size,
        "J_best": _finite_or_none(result.best.J),
        "best_iteration": best_iteration,
        "rho_initial": _named(RHO_NAMES, rho0),
        "rho_final": _named(RHO_NAMES, result.rho),
        "rho_best": _named(RHO_NAMES, result.best.rho),
        "physical_estimates": _named(TwoMassParameters.names, plant_from_rho(result.rho)),
        "gains_final": gains_final,
        "gains_best": _named(GAIN_NAMES, result.best.k),
        "settings": {
            "iterations": iterations,
            "step_size": args.step_size,
            "controller_gradient": settings.controller_gradient,
            "safeguards": {"project_gains": safeguards.project_gains, "kp_max": _finite_or_none(safeguards.kp_max),
                           "stability_check": safeguards.stability_check,
                           "max_relative_step": safeguards.max_relative_step, "backoff": safeguards.backoff,
                           "backoff_factor": safeguards.backoff_factor},
            "controller": {"Ts": controller.Ts, "Td": controller.Td, "phase_lead": controller.phase_lead,
                           "computation_delay": controller.computation_delay},
            "duration": args.duration,
            "command": {"kind": "random levels", **command},
            "sensor": {"noise_std": sensor.noise_std, "encoder_counts": sensor.encoder_counts},
            "plant": "thesis" if args.plant is None else str(args.plant),
        },
        "seed": args.seed,
        "truth": truth.as_dict(),
    }
    if args.json is not None:
        _write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return EXIT_FAILED if diverged else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``workbench`` console script."""
    try:
        args = build_parser().parse_args(argv)
        if args.command == "list":
            return _list()
        if args.command == "reproduce":
            return _reproduce(args)
        if args.command == "tune":
            return _tune(args)
        if args.command == "simulate":
            return _plugin(_SIMULATE_PLUGINS[args.system]).run(args)
        return _identify(args)
    except InputError as error:
        print(f"workbench: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
