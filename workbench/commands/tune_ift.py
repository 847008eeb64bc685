"""``workbench tune ift``: iterative feedback tuning of the CGT 2DOF controller on a virtual ECP 205 (thesis 3.4-3.5).

``workbench tune ift --ratio 1:1|1:3 --method thesis|conventional|oracle|identify [--iterations N]
[--plant PARAMS.json] [--initial KP=..,..] [--step-size G] [--safeguards] [--seed N] [--json OUT]
[--duration S]``. Exit 0 when the run ends without diverging, 1 when it diverged, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from workbench.commands._argtypes import positive_float, positive_int, seed
from workbench.errors import InputError

HELP = "tune a controller by iterative feedback tuning on a virtual rig"
TUNE_MIN_DURATION = 1.0  # s: shortest experiment accepted (100 samples at Ts = 0.01 s)
# Peak memory of a run: measured 2.3 GB at 6000 s and 18 GB at 24000 s of experiment (Ts = 0.01 s, warm cache)
BASE_BYTES = 0.5 * 2**30
BYTES_PER_SAMPLE = 8e3


def configure(parser: argparse.ArgumentParser) -> None:
    """Flags of ``tune ift``."""
    parser.add_argument("--ratio", required=True, choices=["1:1", "1:3"],
                        help="inertia ratio: the thesis' initial estimates, iterations and (without --plant) true plant")
    parser.add_argument("--method", required=True, choices=["thesis", "conventional", "oracle", "identify"],
                        help="how the output gradient is obtained (see the README)")
    parser.add_argument("--iterations", type=positive_int("--iterations"),
                        help="IFT iterations (default: the thesis' 40 for 1:1, 70 for 1:3)")
    parser.add_argument("--plant", type=Path, help="JSON object {J1, C1, J2, C2, K1} of the virtual rig's true plant "
                        "(default: the thesis' plant of --ratio)")
    parser.add_argument("--initial", default="", help="override initial estimates, e.g. KP=0.01,J2=8e-3 "
                        "(names KP, KI, J1, J2, C1, C2, K1; the rest from the thesis' table)")
    parser.add_argument("--step-size", type=positive_float("--step-size"), default=0.5,
                        help="step size gamma of eq. 3.48 (default 0.5)")
    parser.add_argument("--safeguards", action="store_true",
                        help="project the gains, check stability, limit each physical step to 20%% (default: thesis as written)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the command signal and the measurement noise (default 0)")
    parser.add_argument("--json", type=Path, help="write the result as JSON here")
    parser.add_argument("--duration", type=positive_float("--duration"), default=150.0,
                        help="length of each experiment in s (default 150, at least 1)")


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


def run(args) -> int:
    """``workbench tune ift``: validate everything, then run :func:`identification.ift.tune` on a virtual rig."""
    import numpy as np

    from identification.ift import IFTSettings, Safeguards, gains, loop_is_stable, plant_from_rho, tune
    from studies.ift_settings import SAFEGUARDS, THESIS_INITIAL_RHO, THESIS_ITERATIONS, reference_command
    from workbench.controllers.cgt import GAIN_NAMES, RHO_NAMES, RHO_UNITS
    from workbench.controllers.two_dof import TwoDOFSettings
    from workbench.experiment import SensorSettings, VirtualECP205
    from workbench.errors import EXIT_NOT_VALIDATED
    from workbench.limits import require_memory
    from workbench.outputs import check_output, write_json_atomically
    from workbench.plants.torsional import THESIS_PLANTS, TwoMassParameters

    if args.json is not None:
        check_output(args.json, "--json", [args.plant])
    if args.duration < TUNE_MIN_DURATION:
        raise InputError(f"--duration must be at least {TUNE_MIN_DURATION:g} s, got {args.duration:g}")
    controller = TwoDOFSettings()
    require_memory("--duration", args.duration, BASE_BYTES, BYTES_PER_SAMPLE / controller.Ts,
                   f"an experiment of {args.duration:g} s", "s")
    truth = THESIS_PLANTS[args.ratio] if args.plant is None else _load_plant(args.plant)
    plant_label = f"thesis' {args.ratio} plant" if args.plant is None else f"plant of {args.plant}"
    rho0 = _initial_rho(args.initial, THESIS_INITIAL_RHO[args.ratio])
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
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return EXIT_NOT_VALIDATED if diverged else 0
