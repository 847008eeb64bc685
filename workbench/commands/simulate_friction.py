"""``workbench simulate friction``: a friction controller of thesis 5.6.3 on the GMS mass.

``workbench simulate friction --controller adaptive|pd|pid --trajectory vstep|pstep|ramp [--seed N]
[--json OUT] [--duration S] [--adapt S] [--noise STD] [--order N] [--initial-beta B1,..] [--gain NAME=VALUE,..]
[--kp KP --ki KI --kd KD]``

The plant is the thesis' mass with four-block GMS friction (eq. 5.73-5.74, ``V_S = 9.8e-4`` m/s).
``adaptive`` first adapts for ``--adapt`` seconds on a persistently exciting multisine velocity from
Table 5.2's initial estimates (velocity law for ``vstep``, position law for ``pstep`` and ``ramp``),
then tracks the trajectory from the estimates it reached (``--adapt 0``: straight from the initial
estimates). Prints the RMS errors and final estimates; ``--json`` writes them. A run that blows up
prints so, writes ``"status": "diverged at ..."`` with null numbers and exits with code 1.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from workbench.commands._argtypes import finite_float, nonnegative_float, positive_float
from workbench.errors import InputError

HELP = "simulate an adaptive / PD / PID friction controller on the GMS mass (thesis 5.6.3)"
TRAJECTORIES = ("vstep", "pstep", "ramp")
CONTROLLERS = ("adaptive", "pd", "pid")
# Peak memory of a run: measured 0.48 GB at 100 s and 1.1 GB at 400 s simulated (h = 1e-4 s): ~210 B a step
BASE_BYTES = 0.4 * 2**30
BYTES_PER_STEP = 300.0


def _order(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--order must be an integer in 1..10, got {text!r}") from None
    if not 1 <= value <= 10:
        raise argparse.ArgumentTypeError(f"--order must be an integer in 1..10, got {text!r}")
    return value


def _numbers(flag: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be comma-separated numbers, got {text!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{flag} must be finite numbers, got {text!r}")
        return values
    return parse


def _gains(text: str) -> dict:
    out = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"--gain entries must be NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--gain {name.strip()}: expected a number, got {value!r}") from None
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    """Flags of ``workbench simulate friction``."""
    from workbench.commands._argtypes import seed as _seed

    parser.add_argument("--controller", required=True, choices=CONTROLLERS,
                        help="adaptive (eq. 5.21-5.33 / 5.46-5.56), pd (eq. 5.76/5.78) or pid (eq. 5.79)")
    parser.add_argument("--trajectory", required=True, choices=TRAJECTORIES,
                        help="vstep: random-step velocity; pstep: random-step position; ramp: position ramp")
    parser.add_argument("--seed", type=_seed, default=0, help="seed of the trajectory, the excitation and the noise")
    parser.add_argument("--json", type=Path, help="write RMS errors and final estimates as JSON here")
    parser.add_argument("--duration", type=positive_float("--duration"), default=10.0,
                        help="length of the tracking run in s (default 10)")
    parser.add_argument("--adapt", type=nonnegative_float("--adapt"), default=60.0,
                        help="adaptive: seconds of adaptation on a multisine before the run (default 60; 0 = none)")
    parser.add_argument("--noise", type=nonnegative_float("--noise"), default=0.0,
                        help="std of the velocity-measurement noise per 1e-4 s step, m/s (default 0)")
    parser.add_argument("--order", type=_order, default=4, help="adaptive: polynomial Stribeck order n (default 4)")
    parser.add_argument("--initial-beta", type=_numbers("--initial-beta"),
                        help="adaptive: initial beta_1..n summed over blocks (default Table 5.2: 0.3,0,0,0)")
    parser.add_argument("--gain", type=_gains, default={},
                        help="adaptive: gains, e.g. kappa=200,eta_Delta=2000,gamma_slip=1e4 "
                             "(fields of AdaptiveSettings)")
    parser.add_argument("--kp", type=finite_float("--kp"), help="pd/pid: k_P in N/m (default 4e4)")
    parser.add_argument("--ki", type=finite_float("--ki"), help="pid: k_I in N/(m s) (default 4e5)")
    parser.add_argument("--kd", type=finite_float("--kd"), help="pd/pid: k_D in N s/m (default 200)")


def _trajectory(kind: str, rng, duration: float, h: float):
    from studies.friction_control import FrictionControlSettings
    from workbench.trajectories import position_ramp, position_steps, velocity_steps

    s = FrictionControlSettings()
    if kind == "vstep":
        return velocity_steps(rng, duration, h, s.vstep_v_max, s.vstep_v_min, s.vstep_hold, s.vstep_blend)
    if kind == "pstep":
        return position_steps(rng, duration, h, s.pstep_x_max, s.pstep_hold, s.pstep_blend)
    return position_ramp(duration, h, s.ramp_speed)


def run(args) -> int:
    """Run the controller and report; exit 0, 1 (blew up) or raise InputError (bad input)."""
    from dataclasses import fields

    from identification.stribeck_fit import fit_polynomial
    from studies.friction_control import FrictionControlSettings, stribeck_reference
    from workbench.controllers.friction_adaptive import (
        INITIAL_MASS,
        THESIS_INITIAL_BETA,
        THESIS_INITIAL_K,
        AdaptiveSettings,
        Estimates,
        PIDSettings,
        check_order,
        true_theta,
    )
    from workbench.friction_loop import AdaptiveController, Plant, simulate_loop
    from workbench.plants.friction import THESIS_GMS
    from workbench.plants.stribeck import stribeck_curve
    from workbench.errors import EXIT_NOT_VALIDATED as EXIT_FAILED
    from workbench.limits import require_memory
    from workbench.outputs import check_output, write_json_atomically
    from workbench.trajectories import multisine_velocity

    if args.json is not None:
        check_output(args.json, "--json")
    study = FrictionControlSettings()
    h = study.Ts / study.substeps
    adapt = args.adapt if args.controller == "adaptive" else 0.0
    require_memory("--duration", args.duration, BASE_BYTES, BYTES_PER_STEP / h,
                   f"a run of {args.duration + adapt:g} s simulated at h = {h:g} s", "s", extra=adapt)
    plant = Plant(THESIS_GMS, 1.0)
    rng = np.random.default_rng(args.seed)
    mode = "velocity" if args.trajectory == "vstep" else "position"
    if args.controller != "adaptive":
        for flag, value in (("--gain", args.gain), ("--initial-beta", args.initial_beta)):
            if value:
                raise InputError(f"{flag} applies to --controller adaptive only")
    if args.controller == "pd" and args.ki not in (None, 0.0):
        raise InputError("--ki applies to --controller pid only (PD has k_I = 0)")
    loop_options = {"noise_std": args.noise, "rng": rng} if args.noise > 0 else {}
    loop_options["progress"] = lambda done, total: print(f"simulated {done:g} of {total:g} s", file=sys.stderr)
    trajectory = _trajectory(args.trajectory, rng, args.duration, h)
    payload = {"controller": args.controller, "trajectory": args.trajectory, "seed": args.seed,
               "duration": args.duration, "noise_std": args.noise}
    if args.controller == "adaptive":
        known = {f.name for f in fields(AdaptiveSettings)}
        unknown = sorted(set(args.gain) - known)
        if unknown:
            raise InputError(f"--gain: unknown setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        gains = {k: (bool(v) if k == "robust" else v) for k, v in args.gain.items()}
        settings = AdaptiveSettings(**gains)
        beta_ls, v_max = stribeck_reference()
        if args.order != 4:
            v = np.linspace(0.0, v_max, 1000)
            beta_ls = fit_polynomial(v, stribeck_curve(v), args.order).beta
        beta_ls = check_order(beta_ls, args.order)
        initial_beta = args.initial_beta if args.initial_beta is not None else (
            THESIS_INITIAL_BETA if args.order == 4 else (THESIS_INITIAL_BETA[0],) + (0.0,) * (args.order - 1))
        if len(initial_beta) != args.order:
            raise InputError(f"--initial-beta: {len(initial_beta)} coefficient(s) for --order {args.order} "
                             f"(the polynomial has n = {args.order} coefficients)")
        initial = Estimates.uniform(INITIAL_MASS, THESIS_INITIAL_K, initial_beta)
        theta_ref = true_theta(THESIS_GMS.k, THESIS_GMS.alpha, beta_ls)
        estimates, status = initial, "ok"
        if args.adapt > 0:
            pe = multisine_velocity(rng, args.adapt, h, study.pe_v_peak, study.pe_frequencies)
            adapted = simulate_loop(plant, AdaptiveController(mode, initial, settings), pe, theta_ref=theta_ref,
                                    **loop_options)
            if adapted.diverged:
                status = f"diverged at t = {adapted.diverged_at:.4g} s of the adaptation run"
            estimates = adapted.estimates()
        result = (simulate_loop(plant, AdaptiveController(mode, estimates, settings), trajectory,
                                theta_ref=theta_ref, **loop_options) if estimates is not None else None)
        if result is not None and result.diverged:
            status = f"diverged at t = {result.diverged_at:.4g} s of the tracking run"
        final = result.estimates() if result is not None else None
        payload["settings"] = settings.as_dict()
        payload["final_estimates"] = None if final is None else {
            "m": final.m, "k": list(final.k), "beta": final.beta.tolist(), "Delta": final.Delta,
            "theta_slip": [list(row) for row in final.theta_slip]}
        payload["adapt"] = args.adapt
        payload["order"] = args.order
    else:
        defaults = PIDSettings() if args.controller == "pd" else PIDSettings(k_P=4e4, k_I=4e5, k_D=200.0)
        gains = PIDSettings(k_P=defaults.k_P if args.kp is None else args.kp,
                            k_I=defaults.k_I if args.ki is None else args.ki,
                            k_D=defaults.k_D if args.kd is None else args.kd)
        if args.controller == "pid" and gains.k_I <= 0:
            raise InputError("--ki must be > 0 for --controller pid (use --controller pd for k_I = 0)")
        result = simulate_loop(plant, gains, trajectory, **loop_options)
        status = f"diverged at t = {result.diverged_at:.4g} s" if result.diverged else "ok"
        payload["settings"] = {"k_P": gains.k_P, "k_I": gains.k_I, "k_D": gains.k_D}
        payload["final_estimates"] = None
    rms = result.rms() if (result is not None and status == "ok") else {"velocity": None, "position": None}
    payload["status"] = status
    payload["rms"] = {"velocity": rms["velocity"], "position": rms["position"]}
    print(f"{args.controller} on {args.trajectory} ({args.duration:g} s): {status}")
    if status == "ok":
        print(f"  RMS velocity error {rms['velocity']:.4g} m/s, RMS position error {rms['position']:.4g} m")
        if payload["final_estimates"] is not None:
            est = payload["final_estimates"]
            print(f"  m-hat {est['m']:.4g} kg, k-hat " + ", ".join(f"{k:.4g}" for k in est["k"])
                  + " N/m, beta-hat " + ", ".join(f"{b:.4g}" for b in est["beta"]) + f", Delta-hat {est['Delta']:.3g}")
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return 0 if status == "ok" else EXIT_FAILED
