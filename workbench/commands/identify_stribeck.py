"""``workbench identify stribeck``: least squares of the polynomial Stribeck approximator (eq. 5.15).

``workbench identify stribeck --data FILE.csv [--order N] [--range VMIN:VMAX] [--json OUT]``; the CSV has
columns ``v`` (m/s; ``|v|`` enters the curve, the sign only the direction check) and ``f`` (N). The result carries
the verdict of :func:`identification.stribeck_fit.stribeck_checks` (residuals sorted by ``|v|`` white, independent
of the direction of motion, at the noise level of repeated speeds); exit 0 only when validated, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

HELP = "polynomial Stribeck curve (eq. 5.15) by least squares from a v (m/s), f (N) record"


def _order(text: str) -> int:
    """An argparse type: the polynomial order, an integer in 1..MAX_ORDER."""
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


def configure(parser: argparse.ArgumentParser) -> None:
    """Flags of ``identify stribeck``."""
    parser.add_argument("--data", type=Path, required=True, help="CSV with columns v (m/s), f (N)")
    parser.add_argument("--json", type=Path, help="write the coefficients as JSON here")
    parser.add_argument("--order", type=_order, default=4, help="order n of eq. 5.15, 1..20 (default 4)")
    parser.add_argument("--range", dest="v_range", type=_velocity_range, metavar="VMIN:VMAX",
                        help="fit only samples with VMIN <= |v| <= VMAX (m/s; default all)")


def run(args) -> int:
    """Fit, print the coefficients, write ``--json``; return the exit code."""
    import numpy as np

    from identification.stribeck_fit import fit_polynomial, load_stribeck_csv
    from workbench.errors import InputError
    from workbench.outputs import check_output, write_json_atomically

    if args.json is not None:
        check_output(args.json, "--json", [args.data])
    order = args.order
    v, f = load_stribeck_csv(args.data)
    speed = np.abs(v)
    if args.v_range is not None:
        vmin, vmax = args.v_range
        keep = (speed >= vmin) & (speed <= vmax)
        if not keep.any():
            raise InputError(f"--range {vmin:g}:{vmax:g}: no samples with |v| in the range "
                             f"(the data's |v| spans {speed.min():g} to {speed.max():g} m/s)")
        v, speed, f = v[keep], speed[keep], f[keep]
    try:
        fit = fit_polynomial(v, f, order)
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
    print(f"standard deviations: {'classical' if fit.covariance == 'classical' else 'Newey-West (HAC in |v| order)'}")
    print(fit.verdict.report())
    payload = fit.to_json()
    payload["range"] = fit_range
    payload["data"] = str(args.data)
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return fit.verdict.exit_code
