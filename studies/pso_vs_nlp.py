"""Study ``pso-vs-nlp``: particle swarm, multi-start NLP and PSO-seeded NLP on the same GMS problem.

One record (a stick-slip force into the mass under the thesis' four-block GMS friction, velocity with
noise), one box (:func:`identification.gms.search_bounds`), four blocks. Per seed, three methods:

* ``PSO``: the thesis' swarm (5.6.1), :func:`identification.gms.identify_gms`;
* ``NLP``: multi-start smoothed least squares with exact sensitivities and continuation of the
  sharpness (:func:`identification.gms_nlp.identify_gms_nlp`), started from the best few of a
  uniform screening sample scored on the hybrid model;
* ``PSO+NLP``: the same seed's swarm result polished by the NLP (:func:`identification.gms_nlp.polish_gms`);
* ``NLP (IPOPT)``: the ``NLP`` row's problem, starts and continuation solved by CasADi's IPOPT with the
  exact gradient and the Gauss-Newton Hessian instead of Levenberg-Marquardt (``solver="ipopt"``).

Every result is scored on the *hybrid* model (eq. 5.71): the cost ``J``, ``J`` over the noise floor (the
cost of the true parameters on the same record), a success when ``J <= 1.5`` floor, the parameter errors
against the truth (blocks sorted by decreasing ``k``), model evaluations and wall time. The thesis has
no such comparison; the only thesis numbers beside ours are Table 5.1's PSO estimates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from identification.gms import identify_gms  # noqa: E402
from identification.gms_fisher import identifiability, stick_slip_force  # noqa: E402
from identification.gms_nlp import POLISH_SCHEDULE, NLPSettings, identify_gms_nlp, polish_gms, smoothing_gap  # noqa: E402
from identification.pso import PSOSettings  # noqa: E402
from studies._common import StudyContext, cell, check  # noqa: E402
from studies.gms_pso import THESIS_TABLE_5_1, measured_record  # noqa: E402
from workbench.plants.friction import THESIS_GMS, simulate_gms_mass  # noqa: E402

METHODS = ("PSO", "NLP", "PSO+NLP", "NLP (IPOPT)")
SUCCESS_RATIO = 1.5


@dataclass(frozen=True)
class PSOvsNLPSettings:
    """Settings of the ``pso-vs-nlp`` study (none is given by the thesis).

    Attributes
    ----------
    duration, Ts, substeps, mass : float, float, int, float
        Record length (s), sampling (s), integration substeps, known mass (kg, thesis 1 kg).
    amplitude, push_time, rest_time : float
        The force (:func:`identification.gms_fisher.stick_slip_force`): pushes of ``0.7..1 x amplitude``
        N for ``push_time`` s, rests below the Coulomb level for ``rest_time`` s. Chosen from the
        ``gms-pso`` study's input sweep: with rests long enough for the mass to stick ~20 % of the time
        every parameter has a finite Cramer-Rao bound, where the Fig. 5.8-like record (mass sliding
        97 % of the time) leaves the block parameters unidentifiable.
    noise_std : float
        Velocity noise (m/s), as in ``gms-pso``.
    blocks : int
        Block count of every method (the thesis' four).
    seeds : int
        Seeds per method.
    swarm : PSOSettings
        The thesis' swarm.
    nlp : NLPSettings
        Multi-start NLP (:class:`identification.gms_nlp.NLPSettings` defaults): continuation
        schedule, 25 evaluations per stage, and its starts: the best 3 of 500 uniform draws scored on
        the hybrid model (a fifth of the swarm's 2550 evaluations).
    polish : NLPSettings
        The PSO-seeded NLP.
    ipopt : NLPSettings
        The ``NLP`` settings with ``solver="ipopt"`` and 10 IPOPT iterations per stage: about the LM's
        number of sensitivity rollouts (LM: about 10 accepted steps in 25 evaluations per stage), so
        about the same work; measured against 25 iterations in ``benchmarks/bench_gms_nlp.py --solvers``
        (better cost, 3x the wall time, which would take the study beyond its time budget).
    """

    duration: float = 2.0
    Ts: float = 1e-3
    substeps: int = 10
    mass: float = 1.0
    amplitude: float = 1.3
    push_time: float = 0.05
    rest_time: float = 0.3
    noise_std: float = 1e-4
    blocks: int = 4
    seeds: int = 5
    swarm: PSOSettings = PSOSettings()
    nlp: NLPSettings = NLPSettings()
    polish: NLPSettings = NLPSettings(schedule=POLISH_SCHEDULE)
    ipopt: NLPSettings = NLPSettings(solver="ipopt", max_nfev=10)


QUICK = PSOvsNLPSettings(duration=1.0, seeds=2, swarm=PSOSettings(particles=12, iterations=6),
                         nlp=NLPSettings(schedule=(0.03, 0.01), starts=2, screening=20, max_nfev=5),
                         polish=NLPSettings(schedule=(0.01,), max_nfev=5),
                         ipopt=NLPSettings(schedule=(0.03, 0.01), starts=2, screening=20, max_nfev=2, solver="ipopt"))


def _slug(method: str) -> str:
    """The method's name as a Rerun entity path part (``NLP (IPOPT)`` -> ``NLP_IPOPT``)."""
    return method.replace(" (", "_").replace(")", "")


def _errors(params) -> dict:
    truth = dict(zip(THESIS_GMS.names(), THESIS_GMS.vector()))
    return {name: float(value / truth[name] - 1) for name, value in zip(params.names(), params.vector())}


def run(context: StudyContext) -> dict:
    """PSO, NLP and PSO+NLP over several seeds on one record."""
    settings = QUICK if context.quick else PSOvsNLPSettings()
    u = stick_slip_force(context.rng(0), settings.duration, settings.Ts, settings.amplitude, settings.push_time,
                         settings.rest_time)
    data, truth, floor = measured_record(u, settings.Ts, settings.mass, settings.substeps, settings.noise_std,
                                         context.rng(1))
    v = data.y
    gaps = smoothing_gap(THESIS_GMS, settings.mass, u, settings.Ts, settings.nlp.schedule, settings.substeps)
    closest = min(gaps, key=gaps.get)
    gap = gaps[closest]
    bounds = identifiability(THESIS_GMS, settings.mass, u, settings.Ts, settings.noise_std, substeps=settings.substeps)
    runs = {method: [] for method in METHODS}
    for seed in range(settings.seeds):
        started = time.perf_counter()
        pso_fit = identify_gms(data, settings.mass, [settings.blocks], context.rng(2, seed), settings.swarm,
                               settings.substeps)[settings.blocks]
        pso_time = time.perf_counter() - started
        nlp_fit = identify_gms_nlp(data, settings.mass, settings.blocks, context.rng(3, seed), settings.nlp,
                                   settings.substeps)
        polished = polish_gms(data, settings.mass, pso_fit, settings.polish, settings.substeps)
        # the same stream as the NLP row: the same screened starts, a paired comparison of the two solvers
        ipopt_fit = identify_gms_nlp(data, settings.mass, settings.blocks, context.rng(3, seed), settings.ipopt,
                                     settings.substeps)
        entries = {
            "PSO": (pso_fit.params, pso_fit.cost, pso_fit.swarm.nfev, 0, pso_time, True, "thesis swarm"),
            "NLP": (nlp_fit.params, nlp_fit.cost, nlp_fit.nfev + nlp_fit.screened, nlp_fit.njev, nlp_fit.wall_time,
                    nlp_fit.success,
                    nlp_fit.message),
            "PSO+NLP": (polished.params, polished.cost, pso_fit.swarm.nfev + polished.nfev, polished.njev,
                        pso_time + polished.wall_time, polished.success, polished.message),
            "NLP (IPOPT)": (ipopt_fit.params, ipopt_fit.cost, ipopt_fit.nfev + ipopt_fit.screened, ipopt_fit.njev,
                            ipopt_fit.wall_time, ipopt_fit.success, ipopt_fit.message),
        }
        start_ratios = sorted(float(start.hybrid_cost / floor) for start in nlp_fit.starts)
        stages = [code for start in nlp_fit.starts for code in start.status]
        for method, (params, cost, nfev, njev, wall, validated, message) in entries.items():
            runs[method].append({"seed": seed, "cost": float(cost), "cost_over_floor": float(cost / floor),
                                 "success": bool(cost <= SUCCESS_RATIO * floor), "validated": bool(validated),
                                 "message": message, "rollouts": int(nfev), "sensitivity_rollouts": int(njev),
                                 "wall_time_s": float(wall), "errors": _errors(params),
                                 "params": dict(zip(params.names(), params.vector().tolist())),
                                 "nlp_start_ratios": start_ratios if method == "NLP" else None,
                                 "nlp_stages_converged": [int(sum(stages)), len(stages)] if method == "NLP" else None})
            context.recording.log_iteration(f"pso_vs_nlp/J_over_floor/{_slug(method)}", seed, cost / floor)
        context.recording.log_series(f"pso_vs_nlp/pso_history/seed_{seed}", np.arange(pso_fit.swarm.history.size),
                                     pso_fit.swarm.history / floor, names=["best J / floor"], timeline="iteration")
        context.progress(f"seed {seed}: J/floor PSO {pso_fit.cost / floor:.2f}, NLP {nlp_fit.cost / floor:.2f}, "
                         f"PSO+NLP {polished.cost / floor:.2f}, NLP (IPOPT) {ipopt_fit.cost / floor:.2f}")
    summary = {method: _summary(rows) for method, rows in runs.items()}
    best = {method: min(rows, key=lambda r: r["cost"]) for method, rows in runs.items()}
    simulated = {m: simulate_gms_mass(type(THESIS_GMS).from_vector(list(best[m]["params"].values())), settings.mass, u,
                                      settings.Ts, settings.substeps).v for m in METHODS}
    context.recording.log_series("pso_vs_nlp/velocity", truth.t, np.column_stack([v] + [simulated[m] for m in METHODS]),
                                 names=["measured v (m/s)"] + [f"best {m} model v (m/s)" for m in METHODS])
    context.recording.log_series("pso_vs_nlp/force", truth.t, u, names=["force u (N)"])
    _figure(context, runs, floor)
    table = {name: {method: cell(THESIS_TABLE_5_1[name][0], summary[method]["median_params"][name])
                    for method in METHODS} for name in THESIS_TABLE_5_1}
    findings = _findings(summary, runs, floor, gaps, bounds, settings)
    checks = [
        check(f"smoothed vs hybrid velocity at the truth, RMS / noise std, closest sharpness of the NLP's schedule "
              f"(eps = {closest:g})", gap / settings.noise_std,
              "<= 0.5 (a stage's model is the hybrid one within the noise)", gap <= 0.5 * settings.noise_std),
        check("every NLP and PSO+NLP result scored on the hybrid model, a polish never reports a higher hybrid "
              "cost than its PSO start", "yes", "yes",
              all(r["cost"] <= p["cost"] * (1 + 1e-12) for r, p in zip(runs["PSO+NLP"], runs["PSO"]))),
    ]
    context.recording.set_default_layout(time_series=["pso_vs_nlp/velocity", "pso_vs_nlp/force"],
                                         iteration_series=[f"pso_vs_nlp/J_over_floor/{_slug(m)}"
                                                           for m in METHODS],
                                         text=["table"])
    columns = ["median J / floor", "best J / floor", "success rate", "median rollouts",
               "median sensitivity rollouts", "median wall time (s)", "median |error| over parameters (%)"]
    return {"settings": settings, "tables": {"5.1 (identified, median over seeds)": table}, "checks": checks,
            "findings": findings,
            "comparisons": {"PSO vs NLP vs PSO+NLP (hybrid-model cost)": {
                "columns": columns,
                "rows": {m: [summary[m][k] for k in ("median_ratio", "best_ratio", "success_rate", "median_rollouts",
                                                     "median_sensitivity_rollouts", "median_wall_time",
                                                     "median_abs_error_pct")] for m in METHODS}}},
            "extra": {"noise_floor": floor, "smoothing_gap_at_truth": gaps, "runs": runs, "summary": summary,
                      "identifiability_at_truth": bounds.to_json(), "success_ratio": SUCCESS_RATIO}}


def _summary(rows) -> dict:
    errors = {name: [r["errors"][name] for r in rows] for name in rows[0]["errors"]}
    params = {name: float(np.median([r["params"][name] for r in rows])) for name in rows[0]["params"]}
    return {"median_ratio": float(np.median([r["cost_over_floor"] for r in rows])),
            "best_ratio": float(min(r["cost_over_floor"] for r in rows)),
            "success_rate": float(np.mean([r["success"] for r in rows])),
            "median_rollouts": float(np.median([r["rollouts"] for r in rows])),
            "median_sensitivity_rollouts": float(np.median([r["sensitivity_rollouts"] for r in rows])),
            "median_wall_time": float(np.median([r["wall_time_s"] for r in rows])),
            "median_abs_error_pct": float(100 * np.median([np.median(np.abs(e)) for e in zip(*errors.values())])),
            "median_abs_error_pct_by_parameter": {n: float(100 * np.median(np.abs(e))) for n, e in errors.items()},
            "median_params": params}


def _findings(summary, runs, floor, gaps, bounds, settings) -> list[str]:
    ranked = sorted(METHODS, key=lambda m: (-summary[m]["success_rate"], summary[m]["median_ratio"]))
    lines = [
        f"Noise floor (J of the true parameters on this record) {floor:.3e} (m/s)^2. Median J / floor over "
        f"{settings.seeds} seeds: " + ", ".join(f"{m} {summary[m]['median_ratio']:.2f} (best {summary[m]['best_ratio']:.2f}, "
                                                 f"success {100 * summary[m]['success_rate']:.0f} %, median wall time "
                                                 f"{summary[m]['median_wall_time']:.1f} s)" for m in METHODS)
        + f". Ranking by success rate, then median J: {' > '.join(ranked)}.",
        "Evaluations: a PSO particle is one hybrid rollout; the NLP counts rollouts of the smoothed model without "
        "(line search) and with forward sensitivities (one per accepted step; one costs about 10 plain rollouts, "
        "benchmarks/bench_gms_nlp.py). Medians: "
        + ", ".join(f"{m} {summary[m]['median_rollouts']:.0f} + {summary[m]['median_sensitivity_rollouts']:.0f}"
                    for m in METHODS) + ".",
        "Parameter errors (median |identified/true - 1| over seeds): "
        + "; ".join(f"{m}: " + ", ".join(f"{n} {e:.0f} %" for n, e in summary[m]["median_abs_error_pct_by_parameter"].items())
                    for m in METHODS) + ".",
        "Cramer-Rao bounds of this record at the truth (relative std): "
        + ", ".join(f"{n} {100 * s:.2g} %" if s is not None else f"{n} unidentifiable"
                    for n, s in bounds.to_json()["crb_relative_std"].items())
        + f" (rank {bounds.rank}/{bounds.dimension}; smoothed model eps {bounds.eps:g}, {bounds.smoothing_gap:.2g} m/s RMS "
        f"from the hybrid one{'' if bounds.valid else ', more than half the noise: the bounds are approximate'}); errors "
        "far above these bounds come from the search, not from the noise.",
        "RMS gap between the smoothed and the hybrid velocity at the truth, per sharpness of the NLP's schedule: "
        + ", ".join(f"eps {e:g}: {g:.2e} m/s ({g / settings.noise_std:.2f} noise std)" for e, g in gaps.items())
        + ("" if all(b <= a for a, b in zip(list(gaps.values()), list(gaps.values())[1:])) else
           " (not monotone in eps on this record: a sharper smoothing is not always closer to the hybrid model, "
           "whose events are resolved to one integration step)")
        + ". Each start's answer is the stage end with the lowest "
        "hybrid cost; where the hybrid cost is far above the smoothed one the result is marked 'not a success' in its "
        "message.",
    ]
    converged = sum(r["nlp_stages_converged"][0] for r in runs["NLP"])
    total = sum(r["nlp_stages_converged"][1] for r in runs["NLP"])
    lines.append("Local minima: the hybrid J / floor reached from each NLP start, per seed: "
                 + "; ".join(f"seed {r['seed']}: " + ", ".join(f"{x:.3g}" for x in r["nlp_start_ratios"])
                             for r in runs["NLP"])
                 + f". Of the NLP's continuation stages, {converged} of {total} ended on the convergence test, the rest "
                   "on the evaluation budget"
                 + (": the spread between starts mixes different basins of eq. 5.71 with descents the budget cut "
                    "short; a larger max_nfev would tell them apart." if converged < total / 2 else
                    ": starts that end far apart converged in different basins of eq. 5.71 (the smoothing removes "
                    "the hybrid model's discontinuities, not its local minima)."))
    contradicted = [r["seed"] for r in runs["NLP"] if not r["validated"]]
    if contradicted:
        lines.append(f"NLP seeds whose smoothed fit the hybrid simulation contradicts: {contradicted}.")
    pairs = list(zip(runs["NLP"], runs["NLP (IPOPT)"]))
    lower = sum(b["cost"] < a["cost"] for a, b in pairs)
    lines.append("Solvers, same starts and continuation (paired by seed): J / floor Levenberg-Marquardt vs IPOPT "
                 "(Gauss-Newton Hessian): " + "; ".join(f"seed {a['seed']}: {a['cost_over_floor']:.3g} vs "
                                                        f"{b['cost_over_floor']:.3g}" for a, b in pairs)
                 + f". IPOPT lower on {lower} of {len(pairs)} seeds; median wall time "
                 f"{summary['NLP']['median_wall_time']:.1f} s vs {summary['NLP (IPOPT)']['median_wall_time']:.1f} s, "
                 f"median sensitivity rollouts {summary['NLP']['median_sensitivity_rollouts']:.0f} vs "
                 f"{summary['NLP (IPOPT)']['median_sensitivity_rollouts']:.0f}.")
    return lines


def _figure(context, runs, floor) -> None:
    """J / floor against wall time and against evaluations, and the parameter errors, per method."""
    fig, (ax_t, ax_e, ax_p) = plt.subplots(1, 3, figsize=(15, 4.2))
    markers = dict(zip(METHODS, ("o", "s", "^", "D")))
    for method, rows in runs.items():
        ratio = [r["cost_over_floor"] for r in rows]
        ax_t.loglog([r["wall_time_s"] for r in rows], ratio, markers[method], label=method)
        ax_e.loglog([r["rollouts"] + r["sensitivity_rollouts"] for r in rows], ratio, markers[method], label=method)
    for ax, label in ((ax_t, "wall time (s)"), (ax_e, "model evaluations (rollouts, incl. sensitivity rollouts)")):
        ax.axhline(SUCCESS_RATIO, color="k", ls=":", lw=0.8, label=f"success: J <= {SUCCESS_RATIO} floor")
        ax.set_xlabel(label)
        ax.set_ylabel("J on the hybrid model / noise floor")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    names = list(runs["PSO"][0]["errors"])
    width = 0.8 / len(METHODS)
    for i, method in enumerate(METHODS):
        errors = [100 * np.median([abs(r["errors"][n]) for r in runs[method]]) for n in names]
        ax_p.bar(np.arange(len(names)) + (i - (len(METHODS) - 1) / 2) * width, errors, width, label=method)
    ax_p.set_yscale("log")
    ax_p.set_xticks(np.arange(len(names)))
    ax_p.set_xticklabels(names, rotation=60, fontsize=8)
    ax_p.set_ylabel("median |identified / true - 1| (%)")
    ax_p.legend(fontsize=8)
    ax_p.grid(alpha=0.3, axis="y", which="both")
    ax_t.set_title("cost against wall time")
    ax_e.set_title("cost against evaluations")
    ax_p.set_title("parameter errors (4 blocks, sorted by k)")
    context.save_figure(fig, "pso_vs_nlp")
