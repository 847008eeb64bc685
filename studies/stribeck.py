"""Study ``stribeck``: the polynomial Stribeck approximator (thesis 5.4, 5.6.2; Table 5.2 "LS/True", Fig 5.10).

The thesis fits ``s*(v, n) = sum beta_i |v|^(i-1)`` (eq. 5.15) by off-line least squares to the
exponential Stribeck curve of eq. 5.73 "for all the velocity corresponding to the desired
operational range", for orders 1 to 10, and keeps ``n = 4`` with ``beta = (0.92, -516, 1.37e5,
-1.24e7)`` (Table 5.2, column "LS/True"). It gives neither the range nor the sampling. Here the
curve (with ``V_S = 9.8e-4`` m/s, errata item 1) is sampled on a uniform grid of ``[0, v_max]``
and ``v_max`` is the value whose order-4 fit comes closest to the thesis' four coefficients; the
study then regenerates Fig 5.10 (curve with fits; error against order), the bound ``Delta_S`` of
eq. 5.16, shape-constrained fits (``s* >= 0``, non-increasing) beside the unconstrained ones, and
an exponential NLP fit of noisy samples, and shows what the printed values of ``V_S`` would give.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize_scalar  # noqa: E402

from identification.stribeck_fit import (  # noqa: E402
    approximation_bound,
    fit_exponential_result,
    fit_polynomial,
    fit_polynomial_constrained,
)
from studies._common import StudyContext, cell, check  # noqa: E402
from workbench.plants.stribeck import THESIS_STRIBECK, StribeckParameters, stribeck_curve  # noqa: E402

THESIS_LS_TRUE = {"beta_1": 0.92, "beta_2": -516.0, "beta_3": 1.37e5, "beta_4": -1.24e7}
"""Table 5.2, column "LS/True": order-4 least-squares coefficients (SI units)."""
THESIS_ORDER = 4
PRINTED_V_S = {"eq. 5.73's 98e-5 misread by a decade": 9.8e-5, "Table 5.1's 0.98e-5": 9.8e-6}
"""Alternative values of ``V_S`` (errata item 1). Eq. 5.73's ``98 x 10^-5`` m/s is itself the
``9.8e-4`` m/s used; Table 5.1's ``0.98e-5`` and the one-decade misreading ``9.8e-5`` are tested."""
NM_PER_M = 1e9


@dataclass(frozen=True)
class StribeckStudySettings:
    """Settings of the ``stribeck`` study (the thesis gives neither range nor sampling: ours are recorded).

    Attributes
    ----------
    params : StribeckParameters
        True curve, eq. 5.73 with ``V_S = 9.8e-4`` m/s.
    points : int
        Uniform grid points on ``[0, v_max]`` for the least-squares fits.
    orders : tuple of int
        Orders ``n`` of eq. 5.15 (thesis: 1 to 10).
    v_max_bounds : tuple of float
        Interval searched for ``v_max`` (m/s).
    notes_v_max : float
        errata item 1's "roughly 5.3e-3 m/s", reported beside the chosen value (m/s).
    bound_points : int
        Grid points on which ``Delta_S`` (eq. 5.16) is evaluated against the true curve.
    constraint_points : int
        Grid points of the shape constraints of the constrained fits.
    nlp_points : int
        Samples per noisy record for the exponential NLP fit.
    nlp_noise_std : float
        Standard deviation of the Gaussian noise added to each friction sample (N).
    nlp_trials : int
        Noisy records (independent noise realisations).
    """

    params: StribeckParameters = THESIS_STRIBECK
    points: int = 1000
    orders: tuple[int, ...] = tuple(range(1, 11))
    v_max_bounds: tuple[float, float] = (4.0e-3, 7.0e-3)
    notes_v_max: float = 5.3e-3
    bound_points: int = 20001
    constraint_points: int = 2001
    nlp_points: int = 200
    nlp_noise_std: float = 0.01
    nlp_trials: int = 20


QUICK = StribeckStudySettings(nlp_trials=3, bound_points=5001, constraint_points=1001)


def grid(v_max: float, points: int) -> np.ndarray:
    """The uniform velocity grid ``[0, v_max]`` (m/s)."""
    return np.linspace(0.0, v_max, points)


def ls_fit_on_range(v_max: float, order: int, points: int, params: StribeckParameters = THESIS_STRIBECK):
    """Least-squares fit of order ``order`` to the true curve sampled on ``grid(v_max, points)``."""
    v = grid(v_max, points)
    return fit_polynomial(v, stribeck_curve(v, params), order, covariance="classical")  # the thesis' setting


def coefficient_mismatch(beta) -> float:
    """``sum log(beta_i / beta_i,thesis)^2``: zero when the coefficients equal Table 5.2's (inf on a sign change)."""
    ratio = np.asarray(beta, dtype=float)[:4] / np.array(list(THESIS_LS_TRUE.values()))
    return float(np.sum(np.log(ratio) ** 2)) if np.all(ratio > 0) else float("inf")


def choose_v_max(settings: StribeckStudySettings, params: StribeckParameters | None = None) -> float:
    """The ``v_max`` in ``v_max_bounds`` whose order-4 fit comes closest to Table 5.2 (log-ratio distance)."""
    params = settings.params if params is None else params

    def distance(v_max_mm):
        beta = ls_fit_on_range(v_max_mm * 1e-3, THESIS_ORDER, settings.points, params).beta
        mismatch = coefficient_mismatch(beta)
        return mismatch if np.isfinite(mismatch) else 1e6

    lo, hi = settings.v_max_bounds
    best = minimize_scalar(distance, bounds=(lo * 1e3, hi * 1e3), method="bounded", options={"xatol": 1e-6})
    return float(best.x) * 1e-3


def run(context: StudyContext) -> dict:
    """Fit the polynomial approximator for every order, the constrained fits and the exponential NLP."""
    settings = QUICK if context.quick else StribeckStudySettings()
    truth = settings.params
    rec = context.recording
    checks, findings, comparisons, extra = [], [], {}, {}
    thesis_beta = np.array(list(THESIS_LS_TRUE.values()))

    # --- the operating range that reproduces Table 5.2 -------------------------------------------
    v_max = choose_v_max(settings)
    v = grid(v_max, settings.points)
    s_true = stribeck_curve(v, truth)
    # the residual of a noise-free curve is the approximation error; the table shows the classical std it implies
    fits = {n: fit_polynomial(v, s_true, n, covariance="classical") for n in settings.orders}
    fit4 = fits[THESIS_ORDER]
    rel4 = fit4.beta / thesis_beta - 1
    notes_fit = ls_fit_on_range(settings.notes_v_max, THESIS_ORDER, settings.points, truth)
    rel_notes = notes_fit.beta / thesis_beta - 1
    context.progress(f"v_max = {v_max:.5g} m/s; order-4 beta = {np.array2string(fit4.beta, precision=4)}")
    tables = {"5.2": {name: {"ls_true": cell(THESIS_LS_TRUE[name], float(fit4.beta[i]))}
                      for i, name in enumerate(THESIS_LS_TRUE)}}
    comparisons["Order-4 coefficients (Table 5.2 'LS/True')"] = {
        "columns": ["thesis", f"ours, v_max = {v_max:.4g} m/s", "std (residual treated as noise)", "relative difference",
                    f"ours, v_max = {settings.notes_v_max:g} m/s", "relative difference"],
        "rows": {name: [THESIS_LS_TRUE[name], float(fit4.beta[i]), float(fit4.std[i]), float(rel4[i]),
                        float(notes_fit.beta[i]), float(rel_notes[i])] for i, name in enumerate(THESIS_LS_TRUE)},
    }
    # v_max was chosen to match these coefficients: this measures the best match the range allows.
    checks.append(check("best match of the order-4 coefficients to Table 5.2 over the range v_max",
                        float(np.abs(rel4).max()), "< 0.05 (largest relative difference)", np.abs(rel4).max() < 0.05))
    sampling = {n: ls_fit_on_range(v_max, THESIS_ORDER, n, truth).beta for n in (100, 10000)}
    extra["range"] = {"v_min": 0.0, "v_max": v_max, "points": settings.points,
                      "relative_difference": dict(zip(THESIS_LS_TRUE, rel4.tolist())),
                      "notes_v_max": settings.notes_v_max,
                      "notes_relative_difference": dict(zip(THESIS_LS_TRUE, rel_notes.tolist())),
                      "beta_with_100_points": sampling[100].tolist(), "beta_with_10000_points": sampling[10000].tolist()}

    # --- error against order (Fig 5.10b) and Delta_S -------------------------------------------
    bounds = {n: approximation_bound(f, lambda x: stribeck_curve(x, truth), 0.0, v_max, settings.bound_points)
              for n, f in fits.items()}
    constrained = {n: fit_polynomial_constrained(v, s_true, n, positive=True, monotone=True,
                                                 grid_points=settings.constraint_points, domain=(0.0, v_max))
                   for n in settings.orders}
    check_grid = np.linspace(0.0, v_max, settings.constraint_points)
    rows = {}
    worst_violation, cost_ok = 0.0, True
    for n in settings.orders:
        u, c = fits[n], constrained[n]
        slope_max = float(np.max(u.derivative(check_grid)))
        c_bound = approximation_bound(c, lambda x: stribeck_curve(x, truth), 0.0, v_max, settings.bound_points)[0]
        # in N: negativity, plus the largest rise the positive slope could give over the range
        violation = max(0.0, -float(np.min(c(check_grid)))) + max(0.0, float(np.max(c.derivative(check_grid)))) * v_max
        worst_violation = max(worst_violation, violation)
        cost_ok &= c.cost >= u.cost * (1 - 1e-9)
        rows[f"n = {n}"] = [u.rms, bounds[n][0], bounds[n][1], u.condition, slope_max <= 0,
                            c.rms, c_bound, c.cost / u.cost]
    comparisons["Error against order (Fig 5.10b), on [0, v_max]"] = {
        "columns": ["RMS (N)", "Delta_S = max |s - s*| (N)", "at |v| (m/s)", "condition of scaled regressor",
                    "unconstrained fit non-increasing", "constrained RMS (N)", "constrained Delta_S (N)",
                    "constrained cost / unconstrained cost"],
        "rows": rows,
    }
    rms = np.array([fits[n].rms for n in settings.orders])
    checks.append(check("RMS error non-increasing with order (nested least squares)",
                        float(np.max(np.diff(rms))), "<= 0", bool(np.all(np.diff(rms) <= 1e-12))))
    checks.append(check("constrained fits: s* >= 0 and non-increasing on the grid (largest violation)",
                        worst_violation, "<= 1e-6 N", worst_violation <= 1e-6))
    checks.append(check("constrained cost >= unconstrained cost, every order", float(min(
        constrained[n].cost / fits[n].cost for n in settings.orders)), ">= 1 - 1e-9", cost_ok))
    delta4, at4 = bounds[THESIS_ORDER]
    extra["delta_S_order_4"] = {"bound": delta4, "at_velocity": at4}
    rec.log_series("stribeck/error_vs_order", np.array(settings.orders),
                   np.column_stack([rms, [bounds[n][0] for n in settings.orders]]),
                   names=["RMS (N)", "Delta_S (N)"], timeline="iteration")
    velocity_nm = np.round(v * NM_PER_M).astype(np.int64)
    rec.log_series("stribeck/curve_and_fits", velocity_nm,
                   np.column_stack([s_true] + [fits[n](v) for n in (2, THESIS_ORDER, 6) if n in fits]),
                   names=["true s(v) (N)"] + [f"order {n} (N)" for n in (2, THESIS_ORDER, 6) if n in fits],
                   timeline="velocity_nm_per_s")

    # --- exponential NLP fit from noisy samples ------------------------------------------------
    v_nlp = grid(v_max, settings.nlp_points)
    exact = fit_exponential_result(v_nlp, stribeck_curve(v_nlp, truth))
    truth_x = truth.vector()[:4]
    exact_rel = float(np.max(np.abs(exact.x / truth_x - 1)))
    checks.append(check("exponential NLP, noise-free samples: largest relative error", exact_rel, "< 1e-6",
                        exact.success and exact_rel < 1e-6))
    estimates, stds, statuses = [], [], []
    for trial in range(settings.nlp_trials):
        rng = context.rng(trial)
        f_noisy = stribeck_curve(v_nlp, truth) + settings.nlp_noise_std * rng.standard_normal(v_nlp.size)
        result = fit_exponential_result(v_nlp, f_noisy)
        estimates.append(result.x)
        stds.append(result.std)
        statuses.append(result.success)
        if trial == 0:
            first_noisy, first_fit = f_noisy, result
    estimates, stds = np.array(estimates), np.array(stds)
    rec.log_series("stribeck/nlp_estimate_over_truth", np.arange(settings.nlp_trials), estimates / truth_x,
                   names=[f"{n} estimate / truth" for n in StribeckParameters.names[:4]], timeline="iteration")
    mean = estimates.mean(axis=0)
    spread = estimates.std(axis=0, ddof=1) if settings.nlp_trials > 1 else np.zeros(4)
    rel_mean = mean / truth_x - 1
    z = (estimates - truth_x) / stds
    comparisons[f"Exponential NLP fit (eq. 5.5), {settings.nlp_points} samples, noise {settings.nlp_noise_std} N, "
                f"{settings.nlp_trials} records"] = {
        "columns": ["truth", "noise-free estimate", "mean estimate", "relative error of mean",
                    "mean reported std", "empirical std"],
        "rows": {name: [float(truth_x[i]), float(exact.x[i]), float(mean[i]), float(rel_mean[i]),
                        float(stds[:, i].mean()), float(spread[i])]
                 for i, name in enumerate(StribeckParameters.names[:4])},
    }
    worst_single = float(np.max(np.abs(estimates / truth_x - 1)))
    checks.append(check("exponential NLP, noisy samples: every record converged", int(sum(statuses)),
                        f"== {settings.nlp_trials}", all(statuses)))
    checks.append(check("exponential NLP, noisy samples: largest relative error of any estimate", worst_single,
                        "< 0.05", worst_single < 0.05))
    coverage = float(np.mean(np.abs(z) <= 3))
    checks.append(check("exponential NLP: estimates within 3 reported std of the truth", coverage, ">= 0.9",
                        coverage >= 0.9))
    extra["nlp"] = {"estimates": estimates.tolist(), "reported_std": stds.tolist(), "standardized_errors": z.tolist(),
                    "noise_free": exact.x.tolist(), "noise_free_iterations": exact.iterations}

    # --- the V_S erratum -----------------------------------------------------------------------
    erratum_rows = {f"V_S = 9.8e-4 (used), v_max = {v_max:.4g}": list(fit4.beta) + [float(np.abs(rel4).max())]}
    erratum = {}
    for label, V_S in PRINTED_V_S.items():
        params = StribeckParameters(F_S=truth.F_S, F_C=truth.F_C, V_S=V_S, sigma_S=truth.sigma_S)
        same_range = ls_fit_on_range(v_max, THESIS_ORDER, settings.points, params).beta
        best_v_max = choose_v_max(StribeckStudySettings(points=settings.points,
                                                        v_max_bounds=(v_max / 100, v_max * 4)), params)
        best_range = ls_fit_on_range(best_v_max, THESIS_ORDER, settings.points, params).beta
        rel_same = float(np.max(np.abs(same_range / thesis_beta - 1)))
        rel_best = float(np.max(np.abs(best_range / thesis_beta - 1)))
        erratum_rows[f"V_S = {V_S:g} ({label}), v_max = {v_max:.4g}"] = list(same_range) + [rel_same]
        erratum_rows[f"V_S = {V_S:g}, closest range v_max = {best_v_max:.4g}"] = list(best_range) + [rel_best]
        erratum[V_S] = (same_range, rel_same, best_v_max, best_range, rel_best)
    comparisons["V_S erratum: order-4 coefficients with the printed values"] = {
        "columns": list(THESIS_LS_TRUE) + ["largest relative difference to Table 5.2"],
        "rows": {"Table 5.2 'LS/True'": list(thesis_beta) + [0.0], **erratum_rows},
    }
    worst_erratum = min(min(e[1], e[4]) for e in erratum.values())
    checks.append(check("other printed V_S values do not give Table 5.2 (best largest-relative-difference over "
                        "uniform ranges [0, v_max], v_max from 1/100 to 4 times ours)",
                        worst_erratum, "> 0.3", worst_erratum > 0.3))

    # --- figures ---------------------------------------------------------------------------------
    _figure_fits(context, v, s_true, fits, v_max)
    _figure_error(context, settings.orders, fits, bounds, constrained)
    _figure_constrained(context, v, s_true, fits, constrained)
    _figure_nlp(context, v_nlp, first_noisy, first_fit, truth)
    rec.set_default_layout(iteration_series=["stribeck/error_vs_order", "stribeck/nlp_estimate_over_truth"],
                           text=["table"])

    # --- findings ---------------------------------------------------------------------------------
    findings.append(
        f"Range: the thesis does not state its 'operational range'. Sampling the true curve uniformly "
        f"({settings.points} points) on [0, v_max], the order-4 least-squares coefficients come closest to Table 5.2 "
        f"at v_max = {v_max:.4g} m/s: beta = ({fit4.beta[0]:.4g}, {fit4.beta[1]:.4g}, {fit4.beta[2]:.4g}, "
        f"{fit4.beta[3]:.4g}) against (0.92, -516, 1.37e5, -1.24e7), at most {100 * np.abs(rel4).max():.2f} % apart. "
        f"errata item 1's 5.3e-3 m/s gives at most {100 * np.abs(rel_notes).max():.1f} %. The coefficients also depend on "
        f"the sampling: with 100 points beta_3 = {sampling[100][2]:.4g}, with 10000 points {sampling[10000][2]:.4g}.")
    findings.append(
        f"V_S erratum: eq. 5.73's 98 x 10^-5 m/s is 9.8e-4 m/s, and with it the thesis' coefficients are reproduced; "
        f"Table 5.1's 0.98e-5 = 9.8e-6 m/s is the odd one out. With 9.8e-5 m/s (a one-decade slip) the "
        f"order-4 fit on the same range gives beta = ({', '.join(f'{b:.3g}' for b in erratum[9.8e-5][0])}) "
        f"({100 * erratum[9.8e-5][1]:.0f} % off) and with 9.8e-6 m/s ({', '.join(f'{b:.3g}' for b in erratum[9.8e-6][0])}) "
        f"({100 * erratum[9.8e-6][1]:.0f} % off); even the best range for each ({erratum[9.8e-5][2]:.3g} and "
        f"{erratum[9.8e-6][2]:.3g} m/s) stays {100 * erratum[9.8e-5][4]:.0f} % and {100 * erratum[9.8e-6][4]:.0f} % off, "
        f"because beta_1 = s*(0) stays near {erratum[9.8e-5][3][0]:.2f} and {erratum[9.8e-6][3][0]:.2f} N instead of 0.92 N.")
    findings.append(
        f"Delta_S (eq. 5.16) for order 4 on [0, {v_max:.4g}] m/s is {delta4:.3g} N, attained at |v| = {at4:.3g} m/s: "
        f"s*(0) = beta_1 = {fit4.beta[0]:.3f} N while the break-away level is F_S = {truth.F_S} N. With sigma_S = "
        f"{truth.sigma_S} < 1 the curve has an infinite slope at v = 0, which no polynomial follows, so for every order "
        f"the largest error sits at v = 0 and shrinks slowly: {bounds[1][0]:.3g} N (n = 1), {bounds[4][0]:.3g} N (n = 4), "
        f"{bounds[max(settings.orders)][0]:.3g} N (n = {max(settings.orders)}), while the RMS error falls from "
        f"{fits[1].rms:.3g} to {fit4.rms:.3g} to {fits[max(settings.orders)].rms:.3g} N. The condition number of the "
        f"regressor, even scaled to |v|/v_max, grows from {fits[1].condition:.3g} (n = 1) to {fits[4].condition:.3g} "
        f"(n = 4) and {fits[max(settings.orders)].condition:.3g} (n = {max(settings.orders)}); unscaled it would be "
        f"about v_max^-(n-1) times worse.")
    odd_rising = [n for n in settings.orders if not rows[f"n = {n}"][4]]
    findings.append(
        f"Shape: the unconstrained fits of orders {', '.join(map(str, odd_rising)) or 'none'} rise again near v_max "
        f"(a Stribeck curve never does); the even orders, the thesis' n = 4 included, are non-increasing and positive "
        f"on the range, so constraining them changes nothing (cost ratio {rows['n = 4'][7]:.6f} at n = 4). For the odd "
        f"orders the constraints raise the RMS, e.g. n = 3 from {fits[3].rms:.3g} to {constrained[3].rms:.3g} N.")
    findings.append(
        f"Exponential form: IPOPT on the log-parameters recovers F_S, F_C, V_S, sigma_S from noise-free samples to "
        f"{exact_rel:.1e} relative ({exact.iterations} iterations). From {settings.nlp_trials} records of "
        f"{settings.nlp_points} samples with {settings.nlp_noise_std} N noise the mean estimates are "
        + ", ".join(f"{n} {mean[i]:.4g} ({100 * rel_mean[i]:+.2f} %)" for i, n in enumerate(StribeckParameters.names[:4]))
        + f"; the worst single estimate is {100 * worst_single:.1f} % off and {100 * coverage:.0f} % of the estimates lie "
        f"within 3 reported std. The four physical parameters are identifiable from the curve itself; the polynomial "
        f"is chosen for linear adaptation, not because they cannot be estimated.")
    return {"settings": settings,
            "tables": tables, "comparisons": comparisons, "checks": checks, "findings": findings, "extra": extra}


def _figure_fits(context: StudyContext, v, s_true, fits, v_max) -> None:
    """Fig. 5.10(a): the Stribeck curve and its polynomial approximations of orders 2, 4 and 6."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(v * 1e3, s_true, "k", lw=2, label="Stribeck curve, eq. 5.5 / 5.73")
    for n, style in ((2, ":"), (THESIS_ORDER, "--"), (6, "-.")):
        if n in fits:
            ax.plot(v * 1e3, fits[n](v), style, label=f"order {n} least squares (RMS {fits[n].rms:.3g} N)")
    ax.set_xlabel("velocity |v| (mm/s)")
    ax.set_ylabel("friction level s(v) (N)")
    ax.set_title(f"Fig. 5.10(a) (regenerated): Stribeck curve and polynomial fits on [0, {v_max * 1e3:.3g}] mm/s")
    ax.grid(alpha=0.3)
    ax.legend()
    context.save_figure(fig, "fig_5_10a_stribeck_fits")


def _figure_error(context: StudyContext, orders, fits, bounds, constrained) -> None:
    """Fig. 5.10(b): modelling error against order (log scale)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogy(orders, [fits[n].rms for n in orders], "o-", label="RMS error")
    ax.semilogy(orders, [bounds[n][0] for n in orders], "s-", label="max error Delta_S (eq. 5.16)")
    ax.semilogy(orders, [constrained[n].rms for n in orders], "x:", label="RMS, constrained (>= 0, non-increasing)")
    ax.axvline(THESIS_ORDER, color="tab:gray", ls="--", lw=0.8)
    ax.set_xlabel("order n of eq. 5.15")
    ax.set_ylabel("error (N)")
    ax.set_xticks(list(orders))
    ax.set_title("Fig. 5.10(b) (regenerated): modelling error against order")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    context.save_figure(fig, "fig_5_10b_error_vs_order")


def _figure_constrained(context: StudyContext, v, s_true, fits, constrained) -> None:
    """Unconstrained and constrained fits of orders 3 and 4."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(v * 1e3, s_true, "k", lw=2, label="Stribeck curve")
    for n, color in ((3, "tab:red"), (THESIS_ORDER, "tab:blue")):
        if n in fits:
            ax.plot(v * 1e3, fits[n](v), "--", color=color, label=f"order {n}, least squares")
            ax.plot(v * 1e3, constrained[n](v), ":", color=color, lw=2, label=f"order {n}, >= 0 and non-increasing")
    ax.set_xlabel("velocity |v| (mm/s)")
    ax.set_ylabel("friction level (N)")
    ax.set_title("Shape-constrained polynomial fits (cvxpy)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    context.save_figure(fig, "constrained_fits")


def _figure_nlp(context: StudyContext, v, f_noisy, result, truth) -> None:
    """One noisy record, the true curve and the exponential NLP estimate."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(v * 1e3, f_noisy, ".", ms=3, color="tab:gray", label="noisy samples")
    ax.plot(v * 1e3, stribeck_curve(v, truth), "k", lw=2, label="true curve")
    ax.plot(v * 1e3, stribeck_curve(v, result.params), "--", color="tab:orange",
            label=f"NLP estimate (F_S {result.x[0]:.3f}, F_C {result.x[1]:.3f}, V_S {result.x[2]:.3g}, "
                  f"sigma_S {result.x[3]:.3f})")
    ax.set_xlabel("velocity |v| (mm/s)")
    ax.set_ylabel("friction level (N)")
    ax.set_title("Exponential Stribeck curve (eq. 5.5) fitted by IPOPT, record 0")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    context.save_figure(fig, "exponential_fit")
