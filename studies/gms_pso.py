"""Study ``gms-pso``: particle-swarm identification of the GMS friction model (thesis 5.3, 5.6.1).

Data as in Fig. 5.8: a random force into the mass (1 kg) under the thesis' four-block GMS friction,
the velocity measured with noise. For each block count the swarm (thesis settings: 50 particles, 50
iterations, w 0.9 -> 0.4, c1 = c2 = 1) minimises eq. 5.71 over the physical parameters; the whole
swarm is one threaded map over lane-parallel compiled rollouts (:mod:`workbench.lanes`). The table
puts Table 5.1 beside ours, and the study says how far the swarm's best cost is from the cost of the
true parameters on the same data (the noise floor), which decides whether "the best J after 50
iterations" can tell block counts apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from identification.gms import chosen_block_count, identify_gms, swarm_cost  # noqa: E402
from identification.gms_fisher import identifiability, input_sweep, sensitivity_comparison  # noqa: E402
from identification.pso import PSOSettings  # noqa: E402
from studies._common import StudyContext, cell, check  # noqa: E402
from workbench.compile import evaluate  # noqa: E402
from workbench.experiment import ExperimentData  # noqa: E402
from workbench.plants.friction import THESIS_GMS, simulate_gms_mass  # noqa: E402

# Table 5.1 as printed ("Identified", "True"); V_S there reads 0.99e-5 / 0.98e-5 m/s (THESIS-NOTES item 1).
THESIS_TABLE_5_1 = {
    "C": (26.0, 24.0), "F_S": (1.04, 1.05), "F_C": (0.20, 0.20), "V_S": (0.99e-5, 0.98e-5), "sigma_S": (0.80, 0.78),
    "alpha_1": (0.30, 0.25), "alpha_2": (0.22, 0.25), "alpha_3": (0.27, 0.25), "alpha_4": (0.21, 0.25),
    "k_1": (1.16e4, 1.00e4), "k_2": (0.61e4, 0.70e4), "k_3": (0.44e4, 0.50e4), "k_4": (0.21e4, 0.30e4),
}


@dataclass(frozen=True)
class GMSPSOSettings:
    """Settings of the ``gms-pso`` study (the thesis gives the swarm, not the experiment).

    Attributes
    ----------
    duration, Ts, substeps : float, float, int
        Record length (s), sampling interval (s) and integration substeps of the rollout.
    mass : float
        The mass (kg), known to the identification (thesis 5.6.1: 1 kg).
    hold_time, large_force, small_force : float
        The force: random levels held ``hold_time`` s, half of them uniform in ``+-large_force`` N
        (sliding), half in ``+-small_force`` N (sticking and presliding), so the record informs both
        the Stribeck and the presliding parameters.
    noise_std : float
        Velocity measurement noise (m/s).
    block_counts : tuple of int
        Block counts tried (thesis: 1 to 6).
    swarm : PSOSettings
        The thesis' swarm.
    sweep_amplitudes, sweep_rest_times : tuple of float
        Identifiability sweep (:func:`identification.gms_fisher.input_sweep`): push amplitudes (N, around
        ``F_S = 1.05`` N) and rest times (s, from "barely stops" to "sticks ~20 % of the time") of a
        stick-slip force, each record ``duration`` s long, 50 ms pushes.
    """

    duration: float = 4.0
    Ts: float = 1e-3
    substeps: int = 10
    mass: float = 1.0
    hold_time: float = 0.2
    large_force: float = 1.2
    small_force: float = 0.4
    noise_std: float = 1e-4
    block_counts: tuple = (1, 2, 3, 4, 5, 6)
    swarm: PSOSettings = PSOSettings()
    sweep_amplitudes: tuple = (1.1, 1.3, 1.6)
    sweep_rest_times: tuple = (0.02, 0.1, 0.3)


QUICK = GMSPSOSettings(duration=1.0, block_counts=(2, 4), swarm=PSOSettings(particles=12, iterations=6),
                       sweep_amplitudes=(1.3,), sweep_rest_times=(0.02, 0.3))


def force_record(rng: np.random.Generator, settings: GMSPSOSettings) -> np.ndarray:
    """The random force of Fig. 5.8a (N)."""
    n = int(round(settings.duration / settings.Ts))
    hold = int(round(settings.hold_time / settings.Ts))
    levels = -(-n // hold)
    large = rng.uniform(-settings.large_force, settings.large_force, levels)
    small = rng.uniform(-settings.small_force, settings.small_force, levels)
    return np.repeat(np.where(rng.random(levels) < 0.5, large, small), hold)[:n]


def measured_record(u: np.ndarray, Ts: float, mass: float, substeps: int, noise_std: float,
                    rng: np.random.Generator):
    """The thesis' GMS mass (eq. 5.1-5.4) driven by ``u``, its velocity measured with white noise (Fig. 5.8).

    Returns
    -------
    (ExperimentData, GMSMassResult, float)
        The record (``y`` the measured velocity), the noise-free simulation, and the cost eq. 5.71 of
        the true model on it, ``mean((v_measured - v_true)^2)`` (the noise floor).
    """
    truth = simulate_gms_mass(THESIS_GMS, mass, u, Ts, substeps)
    v = truth.v + noise_std * rng.standard_normal(u.size)
    return ExperimentData(truth.t, u, v, Ts), truth, float(np.mean((v - truth.v) ** 2))


def run(context: StudyContext) -> dict:
    """PSO for every block count on one record; Table 5.1, Fig. 5.8, Fig. 5.9."""
    settings = QUICK if context.quick else GMSPSOSettings()
    rng = context.rng(0)
    u = force_record(rng, settings)
    data, truth, true_cost = measured_record(u, settings.Ts, settings.mass, settings.substeps, settings.noise_std, rng)
    v = data.y
    n = u.size
    true_theta = np.concatenate([[THESIS_GMS.C], THESIS_GMS.stribeck.vector()[:2], [np.log10(THESIS_GMS.stribeck.V_S)],
                                 [THESIS_GMS.stribeck.sigma_S], THESIS_GMS.alpha, np.log10(THESIS_GMS.k)])
    fits = identify_gms(data, settings.mass, settings.block_counts, context.rng(1), settings.swarm, settings.substeps,
                        progress=lambda b, J: context.progress(f"{b} block(s): best J {J:.3e} after "
                                                               f"{settings.swarm.iterations} iterations"))
    results = {b: fit.swarm for b, fit in fits.items()}
    costs = {b: fit.cost for b, fit in fits.items()}
    for b, result in results.items():
        context.recording.log_series(f"gms_pso/J_per_iteration/blocks_{b}", np.arange(result.history.size),
                                     result.history, names=["best J"], timeline="iteration")
    floor = float(evaluate(swarm_cost(4, settings.Ts, n, settings.substeps, settings.swarm.particles),
                           np.tile(true_theta, (settings.swarm.particles, 1)).T, settings.mass, u[None, :],
                           v[None, :])[0].ravel()[0])
    best_blocks = min(costs, key=costs.get)
    chosen = chosen_block_count(fits)
    four = results.get(4)
    tables, checks, findings = {}, [], []
    if four is not None:
        identified = fits[4].params
        ours = dict(zip(identified.names(), identified.vector().tolist()))
        truth_values = dict(zip(THESIS_GMS.names(), THESIS_GMS.vector().tolist()))
        tables["5.1"] = {name: {"identified": cell(thesis[0], ours[name]), "true": cell(thesis[1], truth_values[name])}
                         for name, thesis in THESIS_TABLE_5_1.items()}
        errors = {name: ours[name] / truth_values[name] - 1 for name in THESIS_TABLE_5_1}
        findings.append("Table 5.1 prints V_S = 0.99e-5 (identified) and 0.98e-5 m/s (true); eq. 5.73 gives 98e-5 m/s "
                        "= 9.8e-4 m/s, which the Table 5.2 coefficients confirm (study stribeck): our truth uses "
                        "9.8e-4 m/s, so the V_S row compares against a misprint.")
        findings.append("4 blocks: identified/true - 1 per parameter: "
                        + ", ".join(f"{name} {100 * e:+.0f} %" for name, e in errors.items())
                        + " (blocks sorted by decreasing k: the block order is arbitrary).")
        simulated = simulate_gms_mass(identified, settings.mass, u, settings.Ts, settings.substeps)
        context.recording.log_series("gms_pso/velocity", truth.t, np.column_stack([v, simulated.v]),
                                     names=["measured v (m/s)", "4-block PSO model v (m/s)"])
        _figure_data(context, truth.t, u, v, simulated.v)
    checks.append(check("swarm's best J against the cost of the true parameters (noise floor)",
                        float(costs[best_blocks] / floor), "<= 1.5 (the swarm reached the floor)",
                        costs[best_blocks] <= 1.5 * floor))
    reached = costs[best_blocks] <= 1.5 * floor
    checks.append(check("chosen block count (smallest within 5 % of the best J), judged only when the swarm "
                        "reached the noise floor", chosen if reached else "inconclusive: the swarm did not reach the floor",
                        "4 (the thesis' choice)", reached and chosen == 4))
    findings.append(
        f"cost of the true parameters on this record {floor:.3e} (m/s)^2 (noise variance {settings.noise_std**2:.1e}, "
        f"measured {true_cost:.3e}); the swarm's best J per block count: "
        + ", ".join(f"{b}: {c:.3e} ({c / floor:.1f} x the floor)" for b, c in costs.items())
        + f". Chosen by 'smallest count within 5 % of the best': {chosen}. "
        + (f"With {settings.swarm.particles} particles x {settings.swarm.iterations} iterations the best swarm "
           "reaches the noise floor, so the block counts that stay above it are worse models of this record."
           if reached else
           f"With {settings.swarm.particles} particles x {settings.swarm.iterations} iterations no swarm reaches the "
           "noise floor, so the ranking of block counts reflects the search as much as the model: the choice is "
           "inconclusive on this budget."))
    _figure_costs(context, costs, floor, results)
    bounds = identifiability(THESIS_GMS, settings.mass, u, settings.Ts, settings.noise_std, substeps=settings.substeps)
    sweep = input_sweep(THESIS_GMS, settings.mass, context.rng(2), settings.sweep_amplitudes, settings.sweep_rest_times,
                        settings.duration, settings.Ts, settings.noise_std, substeps=settings.substeps)
    crb = bounds.to_json()
    pct = lambda x: None if x is None or not np.isfinite(x) else 100 * x  # noqa: E731
    findings.append(
        f"Identifiability of this record at the true parameters (Cramer-Rao, noise {settings.noise_std:g} m/s; smoothed "
        f"model eps {bounds.eps:g}, {bounds.smoothing_gap:.2g} m/s RMS from the hybrid one): the mass sticks "
        f"{100 * bounds.stick_fraction:.1f} % of the time; {bounds.rank} of {bounds.dimension} directions identifiable; "
        "relative std " + ", ".join(f"{n} {'unidentifiable' if v is None else f'{100 * v:.2g} %'}"
                                    for n, v in crb["crb_relative_std"].items())
        + ". The input sweep (stick-slip force, table 'Identifiability against the input') shows what it takes: "
        "rests long enough for the mass to stick make the block parameters identifiable.")
    names = THESIS_GMS.names()
    derivatives = sensitivity_comparison(THESIS_GMS, settings.mass, u[:1000], settings.Ts, substeps=settings.substeps)
    steps = derivatives["relative_steps"]
    column = lambda key, k: [v[k] for v in derivatives[key].values()]  # noqa: E731
    findings.append(
        "Why the bounds use the smoothed model (first 1 s of this record, table 'Derivatives of the velocity'): the "
        "hybrid velocity is piecewise smooth in the parameters, with jumps where a stick/slip event moves by one "
        f"integration step. With the smallest step ({steps[-1]:g}) the central differences equal the hybrid rollout's "
        f"AD derivative (relative difference < 1e-4, no event moved) for "
        f"{sum(x < 1e-4 for x in column('hybrid_ad_vs_fd', -1))} of {len(names)} parameters; with a step of "
        f"{steps[0]:g} (the scale of the Cramer-Rao "
        "bounds) events move and the differences depart from that derivative (median "
        f"{np.median(column('hybrid_ad_vs_fd', 0)):.2f}, up to {max(column('hybrid_ad_vs_fd', 0)):.2f}). The smoothed "
        f"model's sensitivities (eps {derivatives['eps']:g}) are closer to the {steps[0]:g} differences (median "
        f"{np.median(column('smoothed_vs_fd', 0)):.2f}): they describe how the velocity changes over parameter changes "
        "that move events, which the hybrid AD derivative cannot. They are checked against the smoothed model's own "
        "central differences in tests/test_gms_fisher.py.")
    comparisons_extra = {
        "Cramer-Rao bounds at the true parameters, this record": {
            "columns": ["true value", "CRB std", "CRB std (%)"],
            "rows": {n: [float(val), crb["crb_std"][n], pct(crb["crb_relative_std"][n])]
                     for n, val in zip(names, THESIS_GMS.vector())}},
        "Identifiability against the input (stick-slip force; CRB std in % per parameter)": {
            "columns": ["stick fraction (%)", "identifiable directions", "eps", "valid"] + list(names),
            "rows": {f"A = {row['amplitude']:g} N, rest {row['rest_time']:g} s":
                     [100 * row["stick_fraction"], f"{row['rank']}/{len(names) - 1}", row["eps"], row["valid"]]
                     + [pct(row["relative_std"][n]) for n in names] for row in sweep}},
        "Derivatives of the velocity: hybrid AD and smoothed AD against central differences of the hybrid rollout "
        "(relative difference)": {
            "columns": [f"hybrid AD vs FD {h:g}" for h in steps] + [f"smoothed AD vs FD {h:g}" for h in steps]
                       + [f"FD {b:g} vs FD {a:g}" for a, b in zip(steps, steps[1:])],
            "rows": {n: derivatives["hybrid_ad_vs_fd"][n] + derivatives["smoothed_vs_fd"][n] + derivatives["fd_vs_fd"][n]
                     for n in names}},
    }
    context.recording.set_default_layout(time_series=["gms_pso/velocity"] if four is not None else [],
                                         iteration_series=[f"gms_pso/J_per_iteration/blocks_{b}" for b in costs],
                                         text=["table"])
    return {"settings": settings, "tables": tables, "checks": checks, "findings": findings,
            "comparisons": {"Best J after the swarm, per block count": {
                "columns": ["best J (m/s)^2", "J / noise floor", "particle evaluations"],
                "rows": {f"{b} block(s)": [costs[b], costs[b] / floor, results[b].nfev] for b in costs}},
                **comparisons_extra},
            "extra": {"noise_floor": floor, "chosen_blocks": chosen, "identifiability": crb,
                      "identifiability_sweep": sweep,
                      "derivative_comparison": derivatives,
                      "best_theta": {b: r.x.tolist() for b, r in results.items()},
                      "J_history": {b: r.history.tolist() for b, r in results.items()}}}


def _figure_data(context, t, u, v, v_model) -> None:
    """Fig. 5.8: the random force and the velocity, with the identified 4-block model's velocity."""
    fig, (ax_u, ax_v) = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    ax_u.plot(t, u, lw=0.7)
    ax_u.set_ylabel("force u (N)")
    ax_u.set_title("Fig. 5.8 (regenerated): random force input and resulting velocity")
    ax_v.plot(t, v, lw=0.6, label="measured")
    ax_v.plot(t, v_model, lw=0.6, ls="--", label="4-block PSO model")
    ax_v.set_ylabel("velocity (m/s)")
    ax_v.set_xlabel("time (s)")
    ax_v.legend()
    for ax in (ax_u, ax_v):
        ax.grid(alpha=0.3)
    context.save_figure(fig, "fig_5_8_data")


def _figure_costs(context, costs, floor, results) -> None:
    """Fig. 5.9: (a) best J after the swarm per block count, (b) J per iteration for four blocks."""
    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(11, 4))
    blocks = list(costs)
    ax_a.semilogy(blocks, [costs[b] for b in blocks], "o-", label="best J of the swarm")
    ax_a.axhline(floor, color="k", ls=":", label="J of the true parameters")
    ax_a.set_xlabel("number of elementary blocks")
    ax_a.set_ylabel("J (m/s)^2")
    ax_a.set_title("Fig. 5.9a (regenerated)")
    ax_a.legend(fontsize=8)
    for b, result in results.items():
        ax_b.semilogy(result.history, label=f"{b} blocks", lw=2 if b == 4 else 0.8)
    ax_b.axhline(floor, color="k", ls=":")
    ax_b.set_xlabel("iteration")
    ax_b.set_title("Fig. 5.9b (regenerated): best J per iteration")
    ax_b.legend(fontsize=8)
    for ax in (ax_a, ax_b):
        ax.grid(alpha=0.3, which="both")
    context.save_figure(fig, "fig_5_9_pso")
