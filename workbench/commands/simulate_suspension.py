"""``workbench simulate suspension``: one 50 s closed-loop run of the quarter car, window RMS values.

``workbench simulate suspension --controller passive-low|passive-high|lq|lq-forward|lq-inverse|clipped|skyhook|
skyhook-forward|skyhook-inverse [--seed N] [--json OUT] [--road FILE.csv] [--damper lugre|bouc-wen|...]
[--v-max V] [--sprung-mass KG] [--rms-velocity M_PER_S]``

Prints and (with ``--json``) writes the RMS seat acceleration, RMS suspension deflection and the ISO 2631-1
W_k-weighted RMS acceleration per road window (0-1, 0-1.5, 0-2.5, 0-3.5 Hz) beside the thesis' one-hour
limits. The road is the thesis' 50 s road (:func:`workbench.road.thesis_road`, seed ``--seed``) or a CSV
record with columns ``t`` (s, uniform) and ``zr_dot`` (m/s). ``--sprung-mass`` changes the *plant* only: the
LQ gain stays designed for the thesis car (the robustness runs of issue 6). Bad input: one line, exit 2,
nothing written; a diverged run: the message, exit 1, the JSON (if asked) says ``"diverged": true``.
"""

from __future__ import annotations

import argparse

from workbench.commands._argtypes import positive_float, seed

HELP = "closed-loop quarter car with an MR damper or an ideal actuator on the thesis' 50 s road (thesis 4.5, 4.7)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the flags of ``simulate suspension``."""
    from pathlib import Path

    from workbench.suspension import CONTROLLERS

    parser.add_argument("--controller", required=True, choices=CONTROLLERS, help="the scheme (see the README)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the random road (default 0)")
    parser.add_argument("--json", type=Path, help="write the window RMS values as JSON here")
    parser.add_argument("--road", type=Path, help="CSV road record with columns t (s), zr_dot (m/s) (default: random road)")
    parser.add_argument("--damper", default="lugre", choices=("lugre", "bingham", "bouc-wen", "modified-bouc-wen"),
                        help="MR damper model of the plant (default lugre, eq. 4.5-4.6)")
    parser.add_argument("--v-max", type=positive_float("--v-max", 1e6, "V"), default=None,
                        help="largest damper voltage in V (default 2.5)")
    parser.add_argument("--sprung-mass", type=positive_float("--sprung-mass", 1e6, "kg"), default=None,
                        help="sprung mass of the plant in kg (default 504.5; the LQ gain keeps the thesis car)")
    parser.add_argument("--rms-velocity", type=positive_float("--rms-velocity"), default=None,
                        help="RMS road velocity of the random road in m/s (default 0.05)")


def run(args) -> int:
    """Simulate, print the table, write the JSON; returns the exit code."""
    import numpy as np

    from workbench.errors import EXIT_NOT_VALIDATED as EXIT_FAILED
    from workbench.outputs import check_output, write_json_atomically
    from workbench.errors import InputError
    from workbench.iso2631 import ONE_HOUR_LIMITS
    from workbench.plants.mr_damper import make_damper
    from workbench.plants.quarter_car import THESIS_CAR
    from workbench.road import RoadSettings, load_road, thesis_road
    from workbench.suspension import make_scheme, simulate_suspension

    if args.json is not None:
        check_output(args.json, "--json", [args.road])
    overrides = {} if args.v_max is None else {"v_max": args.v_max}
    if args.v_max is not None and not 0 < args.v_max < float("inf"):
        raise InputError(f"--v-max must be a finite positive voltage (V), got {args.v_max!r}")
    damper = make_damper(args.damper, **overrides)
    car = THESIS_CAR if args.sprung_mass is None else THESIS_CAR.scaled(Ms=args.sprung_mass / THESIS_CAR.Ms)
    if args.road is not None:
        road = load_road(args.road)
        road_description = {"file": str(args.road)}
    else:
        settings = RoadSettings() if args.rms_velocity is None else RoadSettings(rms_velocity=args.rms_velocity)
        road = thesis_road(np.random.default_rng(args.seed), settings)
        road_description = dict(road.description, seed=args.seed)
    scheme = make_scheme(args.controller, design_car=THESIS_CAR, damper=damper)
    result = simulate_suspension(car, road, scheme.force_law, scheme.damper_law, scheme.damper, h=road.h)
    summary = result.summary()
    payload = {"controller": args.controller, "damper": args.damper if scheme.damper is not None else "ideal actuator",
               "car": {name: getattr(car, name) for name in ("Ms", "Mu", "Cs", "Ks", "Kt")},
               "road": road_description, "h": road.h, "units": {"seat_acceleration": "m/s^2", "deflection": "m",
                                                                "weighted_seat_acceleration": "m/s^2"},
               "iso_2631_one_hour_limits": ONE_HOUR_LIMITS, **summary}
    print(f"{args.controller}: RMS per road window (ISO 2631-1 one-hour limit beside)")
    print(f"{'window':>8} {'seat acc m/s^2':>15} {'W_k acc m/s^2':>14} {'deflection mm':>14} {'ISO limit':>10}")
    for name, value in summary["seat_acceleration"].items():
        print(f"{name:>8} {value:15.4f} {summary['weighted_seat_acceleration'][name]:14.4f} "
              f"{1e3 * summary['deflection'][name]:14.3f} {ONE_HOUR_LIMITS.get(name, float('nan')):10.3f}")
    if args.json is not None:
        write_json_atomically(args.json, payload)
    if result.diverged:
        print(f"error: {result.message}")
        return EXIT_FAILED
    return 0
