"""``workbench identify mr-damper --data FILE.csv [--json OUT]``: batch least squares of the LuGre-type MR damper.

The CSV has a header row with the columns ``t`` (s), ``x`` (damper displacement, m), ``v`` (voltage, V) and
``F`` (damper force, N), uniformly sampled. Prints and (with ``--json``) writes ``sigma_0, sigma_1,
sigma_2, sigma_a, sigma_b, a_0`` (eq. 4.5-4.6) with their standard deviations
(:func:`identification.mr_damper.batch_least_squares`).
"""

from __future__ import annotations

HELP = "LuGre-type MR damper (eq. 4.5-4.6) by batch least squares from a t (s), x (m), v (V), F (N) record"

COLUMNS = ("t", "x", "v", "F")


def configure(parser) -> None:
    """Flags of ``identify mr-damper``."""
    from pathlib import Path

    parser.add_argument("--data", type=Path, required=True,
                        help="CSV with columns t (s), x (damper displacement, m), v (voltage, V), F (force, N)")
    parser.add_argument("--json", type=Path, help="write the estimates as JSON here")


def run(args) -> int:
    """Identify, print the estimates, write ``--json``; bad input raises :class:`InputError` (exit 2)."""
    from identification.mr_damper import batch_least_squares, damper_data
    from workbench.errors import EXIT_NOT_VALIDATED as EXIT_FAILED
    from workbench.outputs import check_output, write_json_atomically
    from workbench.io import read_columns

    if args.json is not None:
        check_output(args.json, "--json", [args.data])
    t, x, v, F = read_columns(args.data, COLUMNS)
    data = damper_data(t, x, v, F)
    fit = batch_least_squares(data)
    print(f"{args.data}: {t.size} samples, h = {data.h:.6g} s; batch least squares (variable projection over a_0), "
          f"residual RMS {fit.rms:.4g} N{'' if fit.success else '; NOT converged: ' + fit.message}")
    width = max(map(len, fit.names))
    for name, value, std, unit in zip(fit.names, fit.x, fit.std, fit.units):
        print(f"  {name:<{width}} = {value:<12.6g} +- {std:<10.3g} {unit}")
    payload = {"method": "batch least squares, variable projection over a_0", "samples": int(t.size),
               "h": data.h, **fit.to_json()}
    if args.json is not None:
        write_json_atomically(args.json, payload)
        print(f"wrote {args.json}")
    return 0 if fit.success else EXIT_FAILED
