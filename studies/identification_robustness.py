"""Study ``identification-robustness`` (beyond the thesis): do the identifiers hold on records they did not make?

Every identifier is run on seeded draws of records from independent simulators
(:mod:`workbench.testing`: written from the equations, sharing no code with the library's models,
integrated finer, at magnitudes far from the thesis'), once on well-specified records and once on
mis-specified ones. Per identifier and record kind the study reports

* the success rate: on well-specified records, every parameter within 5 % of the truth (GMS: ``F_C``
  within 5 % and the fit on a fresh record at least 95 %, issue 11 item 1); on
  mis-specified ones, the verdict "not validated" (the identifier said the model does not fit);
* the median and worst relative parameter error (the largest over the parameters of a draw; for the
  Stribeck polynomial, whose coefficients can be near zero, the largest deviation of the fitted curve over
  the range relative to the curve's largest value);
* the coverage of the +-2 sigma intervals, pooled over parameters and draws (near 95 % when the
  standard deviations are honest);
* the rate of "not validated": the false-alarm rate on well-specified records (it should be near the
  checks' level; each identifier runs several checks at alpha = 0.01) and the detection rate on
  mis-specified ones.

Rates carry 95 % Wilson score intervals. Each draw has its own seed
(``numpy.random.SeedSequence(seed).spawn``), so the tables do not depend on the order of the draws.
"""

from __future__ import annotations

import math
import time
from statistics import NormalDist
from dataclasses import dataclass
from typing import Callable

import numpy as np

from studies._common import check

TITLE = ("Identification robustness: each identifier on records of independent simulators at other magnitudes, "
         "well-specified and mis-specified (beyond the thesis)")


@dataclass(frozen=True)
class Case:
    """One identifier on one kind of record.

    Attributes
    ----------
    identifier : str
        Which identifier (e.g. ``"MR damper (batch LS)"``).
    record : str
        What made the records (e.g. ``"LuGre-type damper, continuous time"``).
    well_specified : bool
        Whether the identifier's model can describe the records.
    trial : callable
        ``trial(rng) -> dict`` with ``validated``, ``converged`` and, when well specified,
        ``relative_error`` and ``covered`` (dicts by parameter name).
    draws : int
        Draws of a full run.
    quick_draws : int
        Draws with ``--quick``.
    acceptance : str
        What a success is on a well-specified record (a trial's ``acceptable``, else every
        ``relative_error`` within 5 %).
    """

    identifier: str
    record: str
    well_specified: bool
    trial: Callable[[np.random.Generator], dict]
    draws: int
    quick_draws: int
    acceptance: str = "every parameter within 5 %"


def wilson_interval(successes: int, n: int, z: float = NormalDist().inv_cdf(0.975)) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (``(nan, nan)`` for ``n = 0``)."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends: no rounding past the estimate
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def rate(flags) -> dict:
    """``{"rate", "low", "high", "count", "n"}`` of a list of booleans."""
    flags = [bool(f) for f in flags]
    low, high = wilson_interval(sum(flags), len(flags))
    return {"rate": sum(flags) / len(flags) if flags else math.nan, "low": low, "high": high,
            "count": sum(flags), "n": len(flags)}


# ---------------------------------------------------------------------------------------------- Stribeck trials
STRIBECK_ORDER = 4


def stribeck_polynomial_trial(rng: np.random.Generator) -> dict:
    """A well-specified Stribeck record: a decreasing-then-flat polynomial curve of order 4 at random scale."""
    from identification.stribeck_fit import fit_polynomial

    force_scale = float(np.exp(rng.uniform(np.log(1e-2), np.log(1e3))))
    v_max = float(np.exp(rng.uniform(np.log(1e-4), np.log(1.0))))
    # s(x) = F (1 + a (1 - x)^3 + b x), x = |v| / v_max in [0, 1]: positive, well scaled, all four terms present
    a, b = rng.uniform(0.5, 2.0), rng.uniform(0.1, 1.0)
    coefficients_x = np.array([1 + a, -3 * a + b, 3 * a, -a]) * force_scale
    beta = coefficients_x / v_max ** np.arange(STRIBECK_ORDER)
    n = int(rng.integers(100, 400))
    v = rng.uniform(-v_max, v_max, n)
    clean = np.polynomial.polynomial.polyval(np.abs(v), beta)
    noise_std = 0.01 * force_scale
    fit = fit_polynomial(v, clean + noise_std * rng.standard_normal(n), STRIBECK_ORDER)
    names = [f"beta_{i + 1}" for i in range(STRIBECK_ORDER)]
    # the coefficients of a polynomial can be near zero, so the error is the curve's: its largest deviation over
    # the range relative to the curve's largest value
    grid = np.linspace(0.0, v_max, 201)
    true_curve = np.polynomial.polynomial.polyval(grid, beta)
    curve_error = float(np.max(np.abs(fit(grid) - true_curve)) / np.max(np.abs(true_curve)))
    return {"relative_error": {"curve (largest deviation over the range)": curve_error},
            "covered": dict(zip(names, (np.abs(fit.beta - beta) <= 2 * fit.std).tolist())),
            "converged": fit.verdict.converged, "validated": fit.verdict.validated,
            "warnings": list(fit.verdict.warnings)}


def stribeck_exponential_trial(rng: np.random.Generator) -> dict:
    """A mis-specified record: the exponential Stribeck curve (eq. 5.5) with a sharp drop, fitted by order 4."""
    from identification.stribeck_fit import fit_polynomial

    F_C = float(np.exp(rng.uniform(np.log(1e-2), np.log(1e3))))
    F_S = F_C * rng.uniform(1.5, 3.0)
    V_S = float(np.exp(rng.uniform(np.log(1e-5), np.log(1e-2))))
    sigma_S = rng.uniform(0.5, 2.0)
    v_max = 20 * V_S
    n = int(rng.integers(200, 400))
    v = rng.uniform(-v_max, v_max, n)
    clean = F_C + (F_S - F_C) * np.exp(-(np.abs(v) / V_S) ** sigma_S)
    fit = fit_polynomial(v, clean + 0.005 * F_C * rng.standard_normal(n), STRIBECK_ORDER)
    return {"converged": fit.verdict.converged, "validated": fit.verdict.validated,
            "warnings": list(fit.verdict.warnings)}


def _torsional(case: str):
    """A torsional PEM trial (:mod:`studies.torsional_robustness`) in this study's form."""
    def trial(rng: np.random.Generator) -> dict:
        from studies.torsional_robustness import torsional_robustness_trial
        from workbench.plants.torsional import TwoMassParameters

        out = torsional_robustness_trial(rng, case)
        if out["well_specified"]:
            names = TwoMassParameters.names
            if out["estimate"] is None:  # not converged: no estimate, counted as a miss
                out["relative_error"] = dict.fromkeys(names, math.inf)
                out["covered"] = dict.fromkeys(names, False)
            else:
                out["relative_error"] = {k: out["estimate"][k] / out["truth"][k] - 1 for k in names}
                out["covered"] = out["within_2_std"]
        return out
    return trial


def gms_trial(rng: np.random.Generator) -> dict:
    """Issue 11 item 1: a machine drawn log-uniformly over 0.1-100 kg, ``F_C`` 0.01-100 N, ... (1-4 blocks) by the
    independent GMS simulator, identified by ``identify gms``'s pipeline (record-derived region, swarm, 1-4
    blocks); acceptable when ``F_C`` is within 5 % and the fit on a fresh record at least 95 %."""
    from identification.gms_fisher import gms_robustness_trial

    out = gms_robustness_trial(rng)
    out["relative_error"] = {"F_C": out["F_C_error"]}
    out["acceptable"] = bool(abs(out["F_C_error"]) <= 0.05 and out["validation_fit_percent"] >= 95.0)
    return out


def gms_lugre_trial(rng: np.random.Generator) -> dict:
    """A mis-specified record: LuGre friction (bristle stiffness from the drawn machine's presliding, damping
    ratio 0.5) on a mass drawn as for :func:`gms_trial`, fitted by GMS with 1-2 blocks."""
    from identification.gms_fisher import identify_gms_record
    from workbench.experiment import ExperimentData
    from workbench.testing.gms_reference import design_experiment, draw_truth, record

    truth = draw_truth(rng)
    experiment = design_experiment(truth, rng)
    sigma_0 = float(np.sum(np.asarray(truth.alpha) * np.asarray(truth.k)))
    lugre = {"sigma_0": sigma_0, "sigma_1": 2 * 0.5 * math.sqrt(sigma_0 * truth.mass), "F_S": truth.F_S,
             "F_C": truth.F_C, "V_S": truth.V_S, "sigma_S": truth.sigma_S}
    rec = record(truth, experiment, rng, lugre=lugre)
    data = ExperimentData(t=rec.t, u=rec.u, y=rec.v, Ts=rec.Ts)
    result = identify_gms_record(data, truth.mass, (1, 2), rng)
    return {"converged": result.verdict.converged, "validated": result.verdict.validated,
            "warnings": list(result.verdict.warnings)}


def _cases() -> list[Case]:
    from studies.mr_robustness import bouc_wen_trial, mr_robustness_trial

    cases = [
        Case("Torsional PEM (two masses)", "two-mass chain, held input", True, _torsional("well-specified"), 50, 2),
        Case("Torsional PEM (two masses, --intersample foh)", "two-mass chain, interpolated input", True,
             _torsional("foh-record-foh-fit"), 20, 1),
        Case("Torsional PEM (two masses)", "two-mass chain, interpolated input", False,
             _torsional("foh-record-zoh-fit"), 20, 1),
        Case("Torsional PEM (two masses)", "three-disk chain", False, _torsional("three-mass"), 20, 1),
        Case("Stribeck polynomial (LS, order 4)", "polynomial curve + white noise", True,
             stribeck_polynomial_trial, 100, 20),
        Case("Stribeck polynomial (LS, order 4)", "exponential curve (eq. 5.5), sharp drop", False,
             stribeck_exponential_trial, 100, 20),
        Case("MR damper (batch LS)", "LuGre-type damper, continuous time", True,
             mr_robustness_trial, 50, 4),
        Case("MR damper (batch LS)", "Bouc-Wen damper, continuous time", False, bouc_wen_trial, 20, 2),
        Case("GMS friction (identify gms, PSO)", "hybrid GMS mass, 0.1-100 kg, 1-4 blocks", True, gms_trial, 20, 1,
             "F_C within 5 % and fresh-record fit >= 95 %"),
        Case("GMS friction (identify gms, PSO)", "LuGre friction", False, gms_lugre_trial, 10, 1),
    ]
    return cases


def _summary(case: Case, trials: list[dict]) -> dict:
    summary = {"identifier": case.identifier, "record": case.record, "well_specified": case.well_specified,
               "acceptance": case.acceptance,
               "draws": len(trials), "not_validated": rate(not t["validated"] for t in trials),
               "converged": rate(t["converged"] for t in trials),
               "seconds_per_draw": float(np.mean([t["seconds"] for t in trials]))}
    if case.well_specified:
        worst = np.array([max(abs(e) for e in t["relative_error"].values()) for t in trials])
        summary["within_5_percent"] = rate(t["acceptable"] for t in trials)
        summary["median_error"] = float(np.median(worst))
        summary["worst_error"] = float(np.max(worst))
        covered = [c for t in trials for c in (t.get("covered") or {}).values()]
        summary["coverage_2sigma"] = rate(covered) if covered else None
        summary["success"] = summary["within_5_percent"]
    else:
        summary["success"] = summary["not_validated"]
    return summary


def _rate_check(name: str, entry: dict, low: float, high: float, quick: bool) -> dict:
    """A check that a rate lies in ``[low, high]``; with ``--quick`` (too few draws to decide) that its 95 %
    interval reaches the band."""
    if quick:
        return check(name, entry["rate"], f"95 % interval [{entry['low']:.2f}, {entry['high']:.2f}] meets "
                     f"[{low:g}, {high:g}] (quick: too few draws to decide)", entry["high"] >= low and entry["low"] <= high)
    return check(name, entry["rate"], f"in [{low:g}, {high:g}]", low <= entry["rate"] <= high)


def _percent(entry: dict) -> str:
    return f"{100 * entry['rate']:.0f} % [{100 * entry['low']:.0f}, {100 * entry['high']:.0f}]"


def run(context) -> dict:
    """Run every case's draws, then the tables, checks and a figure."""
    cases = _cases()
    rec = context.recording
    root = np.random.SeedSequence(context.seed)
    summaries, outcomes = [], {}
    for index, (case, case_seed) in enumerate(zip(cases, root.spawn(len(cases)))):
        draws = case.quick_draws if context.quick else case.draws
        trials = []
        for k, draw_seed in enumerate(case_seed.spawn(draws)):
            start = time.perf_counter()
            outcome = case.trial(np.random.default_rng(draw_seed))
            outcome["seconds"] = time.perf_counter() - start
            trials.append(outcome)
        for t in trials:
            if case.well_specified and "acceptable" not in t:
                t["acceptable"] = bool(max(abs(e) for e in t["relative_error"].values()) <= 0.05)
        summary = _summary(case, trials)
        summaries.append(summary)
        key = f"{case.identifier} / {case.record}"
        outcomes[key] = [{k: v for k, v in t.items() if k in ("validated", "converged", "relative_error", "covered",
                                                               "acceptable", "warnings", "seconds")} for t in trials]
        worst = [max(abs(e) for e in t["relative_error"].values()) if case.well_specified else math.nan
                 for t in trials]
        rec.log_series(f"robustness/case_{index}/worst_relative_error", np.arange(draws), np.array(worst),
                       timeline="iteration")
        rec.log_series(f"robustness/case_{index}/validated", np.arange(draws),
                       np.array([float(t["validated"]) for t in trials]), timeline="iteration")
        context.progress(f"{key}: {draws} draws, success {_percent(summary['success'])}")

    columns = ["record", "well specified", "draws", "success (95 % CI)", "median error", "worst error",
               "+-2 sigma coverage", "not validated (false alarm / detection)", "s per draw"]
    rows = {}
    for s in summaries:
        rows[f"{s['identifier']}: {s['record']}"] = [
            s["record"], "yes" if s["well_specified"] else "no", s["draws"], _percent(s["success"]),
            f"{100 * s['median_error']:.2g} %" if s["well_specified"] else "-",
            f"{100 * s['worst_error']:.2g} %" if s["well_specified"] else "-",
            _percent(s["coverage_2sigma"]) if s["well_specified"] and s["coverage_2sigma"] else "-",
            _percent(s["not_validated"]), f"{s['seconds_per_draw']:.2f}"]
    checks = []
    for s in summaries:
        label = f"{s['identifier']} on {s['record']}"
        if s["well_specified"]:
            checks.append(_rate_check(f"{label}: {s['acceptance']} (share of draws)", s["within_5_percent"],
                                      0.9, 1.0, context.quick))
            if s["coverage_2sigma"] is not None:
                checks.append(_rate_check(f"{label}: +-2 sigma coverage", s["coverage_2sigma"], 0.90, 0.98,
                                          context.quick))
            checks.append(_rate_check(f"{label}: false-alarm rate of 'validated'", s["not_validated"], 0.0, 0.1,
                                      context.quick))
        else:
            checks.append(_rate_check(f"{label}: detected as not validated", s["not_validated"], 0.9, 1.0,
                                      context.quick))
    findings = [f"{s['identifier']} on {s['record']}: success {_percent(s['success'])} of {s['draws']} draws"
                + (f"; worst parameter error median {100 * s['median_error']:.2g} %, max {100 * s['worst_error']:.2g} %; "
                   + (f"+-2 sigma coverage {_percent(s['coverage_2sigma'])}; " if s["coverage_2sigma"] else "")
                   + f"not validated {_percent(s['not_validated'])}" if s["well_specified"] else "")
                for s in summaries]
    _figure(context, summaries)
    return {"tables": {}, "settings": {"cases": [{"identifier": c.identifier, "record": c.record,
                                                    "well_specified": c.well_specified,
                                                    "draws": c.quick_draws if context.quick else c.draws}
                                                   for c in cases]},
            "comparisons": {"Identifiers on independent records (rates with 95 % Wilson intervals)":
                            {"columns": columns[1:], "rows": {k: v[1:] for k, v in rows.items()}}},
            "checks": checks, "findings": findings, "extra": {"summaries": summaries, "draws": outcomes}}


def _figure(context, summaries: list[dict]) -> None:
    """Left: well-specified records (within 5 %, +-2 sigma coverage with its 95 % target, false alarms);
    right: mis-specified records (detected as not validated); bars with 95 % Wilson intervals."""
    import matplotlib.pyplot as plt

    good = [s for s in summaries if s["well_specified"]]
    bad = [s for s in summaries if not s["well_specified"]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 0.75 * max(len(good), len(bad)) + 1.8),
                             gridspec_kw={"width_ratios": [1.4, 1]})

    def bars(ax, rows, metrics):
        y = np.arange(len(rows))
        height = 0.8 / len(metrics)
        none = {"rate": np.nan, "low": np.nan, "high": np.nan}  # a metric a case does not have (no std: no coverage)
        for i, (key, colour, name) in enumerate(metrics):
            entries = [r[key] or none for r in rows]
            values = np.array([e["rate"] for e in entries])
            errors = np.nan_to_num(np.clip([[e["rate"] - e["low"], e["high"] - e["rate"]] for e in entries], 0, 1).T)
            ax.barh(y + (i - (len(metrics) - 1) / 2) * height, values, height=height * 0.95, xerr=errors,
                    color=colour, alpha=0.85, label=name, capsize=2)
        ax.set_yticks(y, [f"{r['identifier']}\n{r['record']}" for r in rows], fontsize=7)
        ax.set_xlim(0, 1)
        ax.invert_yaxis()
        ax.set_xlabel("share (95 % Wilson interval)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=len(metrics), fontsize=7, frameon=False)

    bars(axes[0], good, [("within_5_percent", "tab:green", "every parameter within 5 %"),
                         ("coverage_2sigma", "tab:blue", "+-2 sigma covers the truth"),
                         ("not_validated", "tab:red", "not validated (false alarm)")])
    axes[0].axvline(0.95, color="tab:blue", ls="--", lw=0.8)
    axes[0].set_title("Well-specified records (dashed: 95 % nominal coverage)", fontsize=9)
    bars(axes[1], bad, [("not_validated", "tab:red", "detected: not validated")])
    axes[1].set_title("Mis-specified records", fontsize=9)
    fig.suptitle("Identifiers on records of independent simulators", fontsize=10)
    context.save_figure(fig, "robustness_rates")
