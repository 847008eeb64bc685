"""Identification of a two-mass torsional drive from one record (``workbench identify torsional``).

Besides the residual tests of :func:`identification.pem.pem`, the result must reach the record's
noise level: a black-box output-error model with :data:`NOISE_LEVEL_ORDER` poles and a direct term
(room for four masses and either inter-sample behaviour) estimates it, and an F test at ``alpha``
asks whether the two-mass model's residual sum of squares is significantly larger. When a check
fails, the diagnosis refits the same physics with the other inter-sample behaviour and black-box
models of 3, 5 and 7 poles, and the warning names what explains the data: ``--intersample foh`` (or
``zoh``), or more masses.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy import stats

from identification.linear import output_error_sse, two_mass_initial_guess
from identification.pem import PEMResult, PEMSettings, pem, robust_unless_validated
from identification.verdict import verdict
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
        if name in values:
            raise InputError(f"--initial: {name} given twice")
        try:
            values[name] = float(value)
        except ValueError:
            raise InputError(f"--initial: {name}={value!r} is not a number") from None
    return values


def identify_two_mass(
    data: ExperimentData, initial: dict[str, float] | None = None, settings: PEMSettings | None = None,
    structure_checks: bool = True,
) -> tuple[PEMResult, dict]:
    """Estimate ``J1, C1, J2, C2, K1`` with uncertainty from an open-loop record.

    The start comes from the data (:func:`identification.linear.two_mass_initial_guess`), never from
    the thesis' values. User guesses, when given (all five, or some: the rest then come from the
    data), are a second start; the estimate with the lower cost among the converged ones is returned,
    since the output-error cost of a lightly damped resonance has local minima.

    ``structure_checks=False`` skips :func:`with_structure_checks` (the noise-level test and, when validation
    fails, the diagnosis refits): for callers that read only the estimate, such as IFT's closed-loop records,
    where the input-independence test does not apply.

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
    converged = {n: r for n, r in results.items() if r.converged}
    pool = converged or results
    chosen = min(pool, key=lambda n: pool[n].fun)
    summary = {name: {"start": start.as_dict(), "converged": bool(results[name].converged), "cost": float(results[name].fun)}
               for name, start in starts.items()}
    summary["chosen"] = chosen
    result = results[chosen]
    if result.converged and structure_checks:
        result = with_structure_checks(result, data)
    return result, summary


NOISE_LEVEL_ORDER = 7  # poles of the black-box model that estimates the noise level (up to four masses)


def noise_level_test(result: PEMResult, data: ExperimentData, order: int = NOISE_LEVEL_ORDER) -> dict:
    """F test of the grey-box residuals against a black-box model's: does the fit reach the noise level?

    ``F = ((SSE_grey - SSE_bb) / (n_bb - n_grey)) / (SSE_bb / (N - n_bb))`` with ``n_bb = 2 order + 1``
    (``order`` poles, ``order + 1`` numerator coefficients from ``b_0``) and ``n_grey`` the grey-box's
    estimated parameters and initial states. A Steiglitz-McBride fit from rest only approximates the
    output-error minimum, so the test errs towards passing.
    """
    n = data.n_samples
    sse_grey = 2 * n * result.fun
    sse_bb = output_error_sse(data.y, data.u, float(data.Ts), order, order + 1, delay=0)
    n_grey = result.x.size + (result.x0.size if result.settings.initial_state == "estimate" else 0)
    n_bb = 2 * order + 1
    dof = max(n_bb - n_grey, 1)
    f = ((sse_grey - sse_bb) / dof) / (sse_bb / (n - n_bb)) if sse_bb > 0 else 0.0
    p_value = float(stats.f.sf(f, dof, n - n_bb)) if f > 0 else 1.0
    return {"p_value": p_value, "passed": p_value > result.settings.alpha, "rms_model": float(np.sqrt(sse_grey / n)),
            "rms_noise_level": float(np.sqrt(sse_bb / n)), "black_box_order": order}


def diagnose(result: PEMResult, data: ExperimentData) -> list[str]:
    """What explains a record the two-mass model does not: the other inter-sample behaviour, or more masses."""
    hints = []
    n = data.n_samples
    other = "foh" if result.settings.intersample == "zoh" else "zoh"
    alternative = pem(two_mass_model(), data, result.x, replace(result.settings, intersample=other))
    if alternative.converged and alternative.fun < result.fun:
        passes = alternative.analysis.white and alternative.analysis.independent
        if passes or alternative.fun < 0.8 * result.fun:
            hints.append(f"the same two-mass model with --intersample {other} (the input "
                         f"{'interpolated linearly' if other == 'foh' else 'held'} between samples) fits with residual RMS "
                         f"{np.sqrt(2 * alternative.fun):.3g} instead of {np.sqrt(2 * result.fun):.3g}"
                         + (" and passes the residual tests" if passes else "") + f": try --intersample {other}")
    delay = 0 if (hints and other == "foh") or result.settings.intersample == "foh" else 1
    sse = {order: output_error_sse(data.y, data.u, float(data.Ts), order, order + 1 - delay, delay=delay)
           for order in (3, 5, 7)}
    for order in (5, 7):
        dof = 2 * (order - 3)
        f = ((sse[3] - sse[order]) / dof) / (sse[order] / (n - 2 * order - 1))
        if f > 0 and stats.f.sf(f, dof, n - 2 * order - 1) < result.settings.alpha:
            masses = (order + 1) // 2
            hints.append(f"a linear model with {order} poles ({masses} masses) explains {100 * (1 - sse[order] / sse[3]):.0f} % "
                         f"of what one with 3 poles (two masses) leaves: the rig has more masses (or a flexible mode) "
                         f"than the two-mass model; identify it as a {masses}-mass chain")
            break
    return hints


def with_structure_checks(result: PEMResult, data: ExperimentData) -> PEMResult:
    """``result`` with the noise-level check added to its verdict and, if it fails validation, the diagnosis."""
    base = result.verdict
    if "exact_fit" in base.checks:
        return result
    level = noise_level_test(result, data)
    failed_messages = iter(base.warnings)  # the failed checks' warnings come first, in the checks' order
    checks = {}
    for name, passed in base.checks.items():
        checks[name] = (passed, "" if passed else next(failed_messages))
    doubts = list(failed_messages)
    checks["fit_at_noise_level"] = (level["passed"], f"the fit does not reach the noise level (residual RMS "
                                    f"{level['rms_model']:.3g} against {level['rms_noise_level']:.3g} of a black-box model "
                                    f"with {level['black_box_order']} poles, F test p = {level['p_value']:.2g})")
    validated = all(passed for passed, _ in checks.values())
    hints = [] if validated else diagnose(result, data)
    new = verdict(result.converged, checks, [*hints, *doubts])
    return robust_unless_validated(replace(result, verdict=new, noise_level=level))


def standardized_errors(result: PEMResult, truth: TwoMassParameters) -> np.ndarray:
    """``(estimate - truth) / std`` per parameter."""
    return (result.x - truth.vector()) / result.std
