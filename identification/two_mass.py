"""Identification of a two-mass torsional drive from one record (``workbench identify torsional``)."""

from __future__ import annotations

import numpy as np

from identification.linear import two_mass_initial_guess
from identification.pem import PEMResult, PEMSettings, pem
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.plants.torsional import TwoMassParameters, two_mass_model


def parse_initial(text: str) -> dict[str, float]:
    """Parse ``"J1=2e-3,C1=1e-3,..."`` into a dict, naming any bad entry."""
    values = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in TwoMassParameters.names:
            raise InputError(f"--initial: {item!r} is not NAME=VALUE with NAME one of {', '.join(TwoMassParameters.names)}")
        try:
            values[name] = float(value)
        except ValueError:
            raise InputError(f"--initial: {name}={value!r} is not a number") from None
    return values


def identify_two_mass(
    data: ExperimentData, initial: dict[str, float] | None = None, settings: PEMSettings | None = None
) -> tuple[PEMResult, dict]:
    """Estimate ``J1, C1, J2, C2, K1`` with uncertainty from an open-loop record.

    The start comes from the data (:func:`identification.linear.two_mass_initial_guess`), never from
    the thesis' values. User guesses, when given (all five, or some: the rest then come from the
    data), are a second start; the estimate with the lower cost among the converged ones is returned,
    since the output-error cost of a lightly damped resonance has local minima.

    Returns
    -------
    result : PEMResult
        The selected estimate.
    starts : dict
        Which starts were tried and their outcome, for the report.
    """
    model = two_mass_model()
    starts: dict[str, TwoMassParameters] = {}
    data_error = None
    try:
        starts["data (ARX/Steiglitz-McBride)"] = two_mass_initial_guess(data.y, data.u, data.Ts)
    except InputError as error:
        data_error = error
    if initial:
        base = starts.get("data (ARX/Steiglitz-McBride)")
        missing = [n for n in TwoMassParameters.names if n not in initial]
        if missing and base is None:
            raise InputError(f"--initial: the data give no guess for {', '.join(missing)}; give all five parameters")
        merged = {**(base.as_dict() if base else {}), **initial}
        starts["user (--initial)"] = TwoMassParameters(**merged)
    if not starts:
        raise data_error
    results = {name: pem(model, data, start, settings) for name, start in starts.items()}
    converged = {n: r for n, r in results.items() if r.success}
    pool = converged or results
    chosen = min(pool, key=lambda n: pool[n].fun)
    summary = {name: {"start": start.as_dict(), "success": bool(results[name].success), "cost": float(results[name].fun)}
               for name, start in starts.items()}
    summary["chosen"] = chosen
    return results[chosen], summary


def standardized_errors(result: PEMResult, truth: TwoMassParameters) -> np.ndarray:
    """``(estimate - truth) / std`` per parameter."""
    return (result.x - truth.vector()) / result.std
