"""Torsional PEM on records it did not make (issue 11): trials for the study ``identification-robustness``.

Each trial draws a two-mass plant far from the thesis' (:func:`workbench.testing.torsional_reference.draw_two_mass`),
or a three-disk chain built around it, simulates a record with the independent reference simulator (exact
integration of the chain for the record's inter-sample input, white output noise), and identifies it with
:func:`identification.two_mass.identify_two_mass` under an assumed inter-sample behaviour.

``workbench reproduce identification-robustness`` runs the acceptance measurement over these trials.
"""

from __future__ import annotations

import numpy as np

from identification.pem import PEMSettings
from identification.two_mass import identify_two_mass
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.plants.torsional import TwoMassParameters

ROBUSTNESS_CASES = {
    "well-specified": ("two-mass", "zoh", "zoh"),  # (plant, record's inter-sample input, assumed)
    "foh-record-foh-fit": ("two-mass", "foh", "foh"),
    "foh-record-zoh-fit": ("two-mass", "foh", "zoh"),
    "three-mass": ("three-mass", "zoh", "zoh"),
}
WELL_SPECIFIED = ("well-specified", "foh-record-foh-fit")


def torsional_robustness_trial(rng: np.random.Generator, case: str = "well-specified", n: int = 4000,
                               noise_ratio: float = 0.01) -> dict:
    """One seeded draw of the torsional PEM on a record of the independent simulator.

    The plant is drawn by :func:`workbench.testing.torsional_reference.draw_two_mass` (magnitudes far
    from the thesis'), the record made by that module (exact integration of the chain for the
    record's inter-sample input, white output noise ``noise_ratio`` of the output RMS), and identified
    by :func:`identify_two_mass` with the assumed inter-sample behaviour.

    Parameters
    ----------
    rng : numpy.random.Generator
        All randomness of the draw.
    case : str
        One of :data:`ROBUSTNESS_CASES`: ``well-specified`` and ``foh-record-foh-fit`` should be
        validated with the truth inside +-2 std; ``foh-record-zoh-fit`` and ``three-mass`` must not be validated.

    Returns
    -------
    dict
        ``case, well_specified, truth, estimate, std, std_classical, std_robust, covariance, converged,
        validated, warnings, within_2_std`` (per parameter, well-specified cases only), ``noise_std, Ts, wall_time``.
    """
    import time

    from workbench.testing import torsional_reference as ref

    if case not in ROBUSTNESS_CASES:
        raise InputError(f"case must be one of {', '.join(ROBUSTNESS_CASES)}, got {case!r}")
    plant, record_hold, assumed = ROBUSTNESS_CASES[case]
    two, Ts = ref.draw_two_mass(rng)
    chain = ref.three_mass_like(rng, two) if plant == "three-mass" else two
    record = ref.foreign_record(rng, chain, Ts, n=n, intersample=record_hold, noise_ratio=noise_ratio)
    data = ExperimentData(record.t, record.u, record.y, record.Ts)
    start = time.perf_counter()
    result, _ = identify_two_mass(data, settings=PEMSettings(intersample=assumed))
    wall = time.perf_counter() - start
    names = TwoMassParameters.names
    truth = two.two_mass_dict() if plant == "two-mass" else {
        "inertia": list(chain.inertia), "damping": list(chain.damping), "compliance": list(chain.compliance)}
    out = {
        "case": case, "well_specified": case in WELL_SPECIFIED, "truth": truth,
        "estimate": dict(zip(names, result.x.tolist())) if result.converged else None,
        "std": dict(zip(names, result.std.tolist())) if result.converged else None,
        "std_classical": dict(zip(names, result.std_classical.tolist())) if result.converged else None,
        "std_robust": dict(zip(names, result.std_robust.tolist())) if result.converged else None,
        "covariance": result.covariance, "converged": result.converged, "validated": result.validated,
        "warnings": result.warnings, "noise_std": record.noise_std, "Ts": Ts, "wall_time": wall,
        "within_2_std": None,
    }
    if plant == "two-mass" and result.converged:
        true = np.array([truth[k] for k in names])
        out["within_2_std"] = dict(zip(names, (np.abs(result.x - true) <= 2 * result.std).tolist()))
    return out
