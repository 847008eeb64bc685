"""MR-damper batch least squares on records it did not make (issue 11, item 2): trials for the robustness study.

Each trial draws a LuGre-type damper at magnitudes far from the thesis' (force scale 20 N - 20 kN, velocity scale
0.03-0.5 m/s, ``v_max`` 1-10 V, ``a_0`` 300-5000 1/m, every force term 10-100 % of the force scale), a continuous
displacement (12 sinusoids, 0.3-4 Hz) and held voltage levels, simulates it in continuous time with
:mod:`workbench.testing.mr_reference` (``solve_ivp``, rtol 1e-10), adds white force noise (0.5 % of the force's
standard deviation) and fits it with :func:`identification.mr_damper.batch_least_squares` from central differences of
the displacement. :func:`mr_robustness_trial` reports the relative errors, whether the +-2 sigma intervals cover the
truth and the verdict; :func:`bouc_wen_trial` fits a Bouc-Wen record (a damper the model cannot describe) and
reports whether the verdict says so.

``workbench reproduce identification-robustness`` runs the acceptance measurement over these trials.
"""

from __future__ import annotations

import time

import numpy as np

from identification.mr_damper import PARAMETER_NAMES, batch_least_squares, damper_data
from workbench.testing.mr_reference import (
    bouc_wen_damper,
    bouc_wen_record,
    held_levels,
    lugre_record,
    random_lugre_damper,
    random_motion,
)

FORCE_SCALE = (20.0, 2.0e4)
VELOCITY_SCALE = (0.03, 0.5)
V_MAX = (1.0, 10.0)
NOISE_FRACTION = 0.005


def _draw_conditions(rng: np.random.Generator, duration: float, h: float):
    force_scale = float(np.exp(rng.uniform(*np.log(FORCE_SCALE))))
    velocity_scale = float(np.exp(rng.uniform(*np.log(VELOCITY_SCALE))))
    v_max = float(rng.uniform(*V_MAX))
    n = round(duration / h)
    motion = random_motion(rng, velocity_scale)
    voltage = held_levels(rng, n, h, v_max, hold=0.25)
    return force_scale, velocity_scale, v_max, motion, voltage


def mr_robustness_trial(rng: np.random.Generator, duration: float = 20.0, h: float = 1e-3,
                        velocity: str = "central") -> dict:
    """One well-specified draw: a continuous-time LuGre-type damper at random magnitudes, fitted by batch LS.

    Returns
    -------
    dict
        ``truth``, ``estimate``, ``std`` (by name), ``relative_error``, ``covered`` (``|error| <= 2 std``),
        ``within_5_percent`` (all six), ``converged``, ``validated``, ``warnings``, ``covariance``, ``seconds``.
    """
    force_scale, velocity_scale, v_max, motion, voltage = _draw_conditions(rng, duration, h)
    truth = random_lugre_damper(rng, force_scale, velocity_scale, v_max)
    record = lugre_record(truth, motion, voltage, h)
    force = record.noisy(rng, NOISE_FRACTION * float(np.std(record.F)))
    start = time.perf_counter()
    fit = batch_least_squares(damper_data(record.t, record.x, record.v, force, velocity=velocity,
                                          xdot=record.xdot if velocity == "column" else None))
    seconds = time.perf_counter() - start
    true = np.array([truth[name] for name in PARAMETER_NAMES])
    error = fit.x / true - 1
    covered = np.abs(fit.x - true) <= 2 * fit.std
    return {"truth": truth, "estimate": dict(zip(PARAMETER_NAMES, fit.x.tolist())),
            "std": dict(zip(PARAMETER_NAMES, fit.std.tolist())),
            "relative_error": dict(zip(PARAMETER_NAMES, error.tolist())),
            "covered": dict(zip(PARAMETER_NAMES, covered.tolist())),
            "within_5_percent": bool(np.all(np.abs(error) <= 0.05)), "converged": fit.converged,
            "validated": fit.verdict.validated, "warnings": list(fit.verdict.warnings), "covariance": fit.covariance,
            "force_scale": force_scale, "velocity_scale": velocity_scale, "v_max": v_max, "seconds": seconds}


def bouc_wen_trial(rng: np.random.Generator, duration: float = 20.0, h: float = 1e-3) -> dict:
    """One mis-specified draw: a continuous-time Bouc-Wen damper fitted by the LuGre-type model.

    Returns
    -------
    dict
        ``validated`` (should be false), ``warnings``, ``relative_rms`` (residual RMS / force RMS), ``covariance``.
    """
    force_scale, velocity_scale, v_max, motion, voltage = _draw_conditions(rng, duration, h)
    params = bouc_wen_damper(force_scale, velocity_scale, v_max,
                             yield_travel=float(np.exp(rng.uniform(np.log(5e-4), np.log(5e-3)))))
    record = bouc_wen_record(params, motion, voltage, h)
    force = record.noisy(rng, NOISE_FRACTION * float(np.std(record.F)))
    fit = batch_least_squares(damper_data(record.t, record.x, record.v, force))
    return {"validated": fit.verdict.validated, "converged": fit.converged, "warnings": list(fit.verdict.warnings),
            "relative_rms": fit.rms / float(np.sqrt(np.mean(force ** 2))), "covariance": fit.covariance}
