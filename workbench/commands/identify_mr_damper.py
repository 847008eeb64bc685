"""``workbench identify mr-damper --data FILE.csv [--velocity central|forward|column] [--json OUT]``: batch least
squares of the LuGre-type MR damper, with a verdict.

The CSV has a header row with the columns ``t`` (s), ``x`` (damper displacement, m), ``v`` (voltage, V) and
``F`` (damper force, N), uniformly sampled, and optionally ``xdot`` (a measured velocity, m/s), used as is when
present. Without it the velocity at each sample comes from central differences of ``x`` (no half-sample lag);
``--velocity forward`` is the velocity held over the sample, exact only for the workbench's own discrete damper.
Prints and (with ``--json``) writes ``sigma_0, sigma_1, sigma_2, sigma_a, sigma_b, a_0`` (eq. 4.5-4.6) with their
standard deviations and the verdict (:func:`identification.mr_damper.batch_least_squares`); exit 0 only when
converged and validated, 1 when an estimate exists but is not validated.
"""

from __future__ import annotations

HELP = "LuGre-type MR damper (eq. 4.5-4.6) by batch least squares from a t (s), x (m), v (V), F (N) record"

COLUMNS = ("t", "x", "v", "F")
VELOCITY_COLUMN = "xdot"


def configure(parser) -> None:
    """Flags of ``identify mr-damper``."""
    from pathlib import Path

    parser.add_argument("--data", type=Path, required=True,
                        help="CSV with columns t (s), x (damper displacement, m), v (voltage, V), F (force, N) and "
                             "optionally xdot (measured velocity, m/s)")
    parser.add_argument("--velocity", choices=("central", "forward", "column"), default=None,
                        help="velocity at the samples: 'column' (the CSV's xdot; the default when present), "
                             "'central' differences of x (the default otherwise; no lag), 'forward' differences "
                             "(the velocity held over the sample: the workbench's own discrete damper)")
    parser.add_argument("--json", type=Path, help="write the estimates and the verdict as JSON here")


def run(args) -> int:
    """Identify, print the estimates and the verdict, write ``--json``; bad input raises :class:`InputError`."""
    from identification.mr_damper import batch_least_squares, damper_data
    from workbench.errors import InputError
    from workbench.io import read_table
    from workbench.outputs import check_output, write_json_atomically

    if args.json is not None:
        check_output(args.json, "--json", [args.data])
    table = read_table(args.data, COLUMNS, optional=(VELOCITY_COLUMN,))
    has_column = VELOCITY_COLUMN in table
    velocity = args.velocity or ("column" if has_column else "central")
    if velocity == "column" and not has_column:
        raise InputError(f"--velocity column: {args.data.name} has no {VELOCITY_COLUMN} column")
    t, x, v, F = (table[name] for name in COLUMNS)
    data = damper_data(t, x, v, F, velocity=velocity, xdot=table[VELOCITY_COLUMN] if velocity == "column" else None,
                       line=table.line)
    fit = batch_least_squares(data)
    source = {"column": "the xdot column", "central": "central differences of x",
              "forward": "forward differences of x (held over the sample)"}[velocity]
    print(f"{args.data}: {t.size} samples, h = {data.h:.6g} s, velocity from {source}; batch least squares "
          f"(variable projection over a_0), residual RMS {fit.rms:.4g} N"
          + (f", noise level {fit.noise_level:.4g} N" if fit.noise_level is not None else ""))
    width = max(map(len, fit.names))
    for name, value, std, unit in zip(fit.names, fit.x, fit.std, fit.units):
        print(f"  {name:<{width}} = {value:<12.6g} +- {std:<10.3g} {unit}")
    print(f"standard deviations: {'classical s^2 (J^T J)^-1' if fit.covariance == 'classical' else 'Newey-West (HAC)'}")
    print(fit.verdict.report())
    payload = {"method": "batch least squares, variable projection over a_0", "samples": int(t.size),
               "h": data.h, "velocity": velocity, **fit.to_json()}
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return fit.verdict.exit_code
