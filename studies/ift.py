"""Study ``ift``: iterative feedback tuning of the two-mass motor (thesis 3.4-3.5, Tables 3.1, 3.2).

Every method starts from the thesis' initial estimates on a virtual ECP 205 whose truth is the thesis'
open-loop plant, with the same command and noise: the thesis' CGT-based IFT as written, with its
printed Step-3 gradients, with safeguards, conventional IFT (three experiments per iteration), an
oracle that filters through the true loop, and the one-experiment tune-and-identify method. The
tables put the thesis' "Initial", "Converged" and "Open Loop" columns beside ours; the comparison
tables, checks and findings say which of the thesis' claims hold here.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from identification.ift import (IFTSettings, Safeguards, gains, loop_is_stable, loop_spectral_radius,  # noqa: E402
                                plant_from_rho, regressors, sensitivity, tune)
from identification.two_mass import identify_two_mass  # noqa: E402
from studies._common import StudyContext, cell, check  # noqa: E402
from studies.ift_settings import SAFEGUARDS, THESIS_INITIAL_RHO, reference_command  # noqa: E402
from studies.pem import THESIS_OPEN_LOOP, TABLE_OF_RATIO, _key  # noqa: E402
from workbench.controllers.cgt import RHO_NAMES, identifiability  # noqa: E402
from workbench.controllers.two_dof import TwoDOFSettings  # noqa: E402
from workbench.experiment import SensorSettings, VirtualECP205  # noqa: E402
from workbench.plants.torsional import THESIS_PLANTS, TwoMassParameters, transfer_function  # noqa: E402
from workbench.signals import gaussian_plus_steps  # noqa: E402

TABLE_ROWS = ("KP", "KI", "J1", "C1", "J2", "C2", "K1")
# Thesis Tables 3.1 and 3.2, "Converged" column.
THESIS_CONVERGED = {
    "3.1": {"KP": 0.15924, "KI": 0.01125, "J1": 2.43e-3, "C1": 1.35e-3, "J2": 1.92e-3, "C2": 1.02e-3, "K1": 0.811},
    "3.2": {"KP": 0.15764, "KI": 0.00272, "J1": 2.43e-3, "C1": 1.25e-3, "J2": 7.46e-3, "C2": 1.05e-3, "K1": 0.808},
}
MAIN_METHODS = ("thesis_as_written", "thesis_step3_gradients", "thesis_safeguarded", "conventional", "oracle",
                "identify")


@dataclass(frozen=True)
class IFTStudySettings:
    """Settings of the ``ift`` study; the thesis gives none of the command, noise or step size.

    Attributes
    ----------
    duration : float
        Experiment length (s); thesis 3.5: 150 s per iteration.
    amplitude, hold_time : float
        The command ``u_m``: random levels in ``[-amplitude, amplitude]`` rad/s held ``hold_time``
        seconds, so every experiment contains steps (rich in frequency) at ECP 205 speeds.
    step_size : float
        ``gamma`` of eq. 3.48 for the safeguarded and the other methods, with the diagonal ``R`` of
        eq. 3.50.
    thesis_step_sizes : tuple of float
        The thesis gives no ``gamma``: its method as written runs with each, and the table reports the
        one that ends with the lowest ``J`` among the runs that converged to a controller stabilising the
        true plant (all runs are in the comparison table and result.json).
    iterations : dict
        Per inertia ratio; the thesis' 40 (1:1) and 70 (1:3).
    sensor : SensorSettings
        Velocity noise and encoder quantisation of the virtual rig.
    safeguards : Safeguards
        Used by the safeguarded thesis method, by conventional IFT and by the oracle.
    """

    duration: float = 150.0
    amplitude: float = 10.0
    hold_time: float = 2.0
    step_size: float = 0.5
    thesis_step_sizes: tuple = (0.5, 0.2, 0.1, 0.05)
    iterations: tuple = (("1:1", 40), ("1:3", 70))
    sensor: SensorSettings = SensorSettings()
    safeguards: Safeguards = SAFEGUARDS


QUICK = IFTStudySettings(duration=20.0, iterations=(("1:1", 6), ("1:3", 6)))


def methods(settings: IFTStudySettings, iterations: int) -> dict[str, IFTSettings]:
    """The methods compared, by name (the thesis' method as written once per step size)."""
    common = {"iterations": iterations, "step_size": settings.step_size}
    guard = settings.safeguards
    written = {}
    for gamma in settings.thesis_step_sizes:
        written[f"thesis_as_written_gamma_{gamma:g}"] = IFTSettings(method="thesis", iterations=iterations,
                                                                     step_size=gamma)
        written[f"thesis_step3_gradients_gamma_{gamma:g}"] = IFTSettings(
            method="thesis", controller_gradient="step3", iterations=iterations, step_size=gamma)
    return {
        **written,
        "thesis_safeguarded": IFTSettings(method="thesis", safeguards=guard, **common),
        "conventional": IFTSettings(method="conventional", safeguards=guard, **common),
        "oracle": IFTSettings(method="oracle", safeguards=guard, **common),
        "identify": IFTSettings(method="identify", **common),
    }


def _by_name(rho) -> dict[str, float]:
    return dict(zip(RHO_NAMES, np.asarray(rho, dtype=float).tolist()))


def _settled(accepted: list, tolerance: float = 0.05) -> int:
    """Experiments until the accepted J stays within ``tolerance`` of the last accepted one."""
    J = np.array([h.J for h in accepted])
    outside = np.flatnonzero(np.abs(J - J[-1]) > tolerance * abs(J[-1]))
    first_inside = 0 if outside.size == 0 else outside[-1] + 1
    return int(accepted[first_inside].experiments)


def run(context: StudyContext) -> dict:
    """Tune both inertia ratios with every method; return tables, comparisons, checks and findings."""
    settings = QUICK if context.quick else IFTStudySettings()
    iterations = dict(settings.iterations)
    tables, comparisons, checks, findings, extra = {}, {}, [], [], {}
    rec = context.recording
    for ratio_index, (ratio, truth) in enumerate(THESIS_PLANTS.items()):
        table = TABLE_OF_RATIO[ratio]
        u_m = reference_command(context.rng(ratio_index, 0), settings.duration, amplitude=settings.amplitude,
                                hold_time=settings.hold_time)
        rho0 = THESIS_INITIAL_RHO[ratio]
        results = {}
        for method_index, (name, method_settings) in enumerate(methods(settings, iterations[ratio]).items()):
            rig = VirtualECP205(truth, context.rng(ratio_index, 1, method_index), sensor=settings.sensor)
            entity = f"ift/{_key(ratio)}/{name}"
            logged = name in ("thesis_safeguarded", "identify")

            def on_experiment(i, data, entity=entity, logged=logged):
                if logged or i == 0:
                    _, y_m = regressors(data.r, data.y, method_settings.controller)
                    rec.log_series(f"{entity}/iterations/{i:03d}", data.t, np.column_stack([y_m, data.y, data.u]),
                                   names=["y_m (rad/s)", "y_p (rad/s)", "u_p (N m)"])

            results[name] = tune(rig, rho0, u_m, method_settings, truth=truth, on_experiment=on_experiment)
            result = results[name]
            steps = np.arange(len(result.history))
            finite_J = np.where(np.isfinite(result.J), result.J, np.nan)
            rec.log_series(f"{entity}/J", steps, finite_J, names=["J"], timeline="iteration")
            physical = np.array([plant_from_rho(h.rho) / truth.vector() for h in result.history])
            rec.log_series(f"{entity}/estimate_over_truth", steps, physical,
                           names=[f"{n} / truth" for n in TwoMassParameters.names], timeline="iteration")
            context.progress(f"{ratio} {name}: {result.status}, {result.experiments} experiments, "
                             f"J {result.J[0]:.3g} -> {result.J[-1]:.3g}")
        for prefix in ("thesis_as_written", "thesis_step3_gradients"):
            results[prefix] = _best_step_size(results, prefix, truth)
        open_loop = _open_loop_estimate(context, ratio_index, truth, settings)
        tables[table] = _thesis_table(table, rho0, results, open_loop, truth)
        comparisons[f"Methods, inertia ratio {ratio}"] = _comparison(results, truth)
        ratio_checks, ratio_findings, ratio_extra = _assess(ratio, truth, results, iterations[ratio], settings, u_m)
        checks += ratio_checks
        findings += ratio_findings
        extra[ratio] = ratio_extra
        _figures(context, ratio, truth, {name: results[name] for name in MAIN_METHODS})
    rec.set_default_layout(
        time_series=["ift/ratio_1_1/thesis_safeguarded/iterations/000",
                     f"ift/ratio_1_1/thesis_safeguarded/iterations/{iterations['1:1'] - 1:03d}"],
        iteration_series=[f"ift/ratio_1_1/{m}/J" for m in ("thesis_safeguarded", "identify")]
        + ["ift/ratio_1_1/thesis_safeguarded/estimate_over_truth", "ift/ratio_1_1/identify/estimate_over_truth"],
        text=["table"],
    )
    return {"settings": settings, "tables": tables, "comparisons": comparisons, "checks": checks,
            "findings": findings, "extra": extra}


def _best_step_size(results: dict, prefix: str, truth: TwoMassParameters):
    """The run of ``prefix`` with the lowest last J among those that converged to a controller stabilising
    the true plant; failing that, among those that completed; failing that, the lowest best J."""
    runs = {name: r for name, r in results.items() if name.startswith(prefix + "_gamma_")}
    converged = {n: r for n, r in runs.items() if _converged_ok(r, truth)}
    completed = {n: r for n, r in runs.items() if r.status == "completed"}
    pool = converged or completed or runs
    return pool[min(pool, key=lambda n: pool[n].J_accepted[-1] if (converged or completed) else pool[n].best.J)]


def _open_loop_estimate(context, ratio_index, truth, settings) -> np.ndarray:
    """One open-loop PEM trial on the same virtual rig (the "Open Loop" column's method, thesis 3.5)."""
    rng = context.rng(ratio_index, 2)
    rig = VirtualECP205(truth, rng, sensor=settings.sensor)
    data = rig.run(gaussian_plus_steps(rng, settings.duration, 0.01, 0.02, 0.03, 5.0))
    result, _ = identify_two_mass(data)
    return result.x if result.converged else np.full(5, np.nan)


def _converged(result, truth: TwoMassParameters) -> dict:
    """Final estimates by name, or None for each when the run did not converge to a stabilising controller
    (diverged, or its last controller is unstable on the true plant): no number is shown as converged that
    is not."""
    if not _converged_ok(result, truth):
        return dict.fromkeys(RHO_NAMES)
    return _by_name(result.rho)


def _converged_ok(result, truth: TwoMassParameters) -> bool:
    return result.status == "completed" and _stabilises(result.accepted[-1].k, truth)


def _stabilises(k, truth: TwoMassParameters) -> bool:
    """Whether gains ``k`` give a loop around the true plant that is not unstable (as :func:`loop_is_stable`)."""
    return bool(np.all(np.isfinite(k))) and loop_is_stable(truth.vector(), k, TwoDOFSettings())


def _true_radius(k, truth: TwoMassParameters) -> float:
    """Spectral radius of the loop that gains ``k`` close around the true plant (virtual rigs only)."""
    return loop_spectral_radius(truth.vector(), k, TwoDOFSettings())


def _thesis_table(table: str, rho0, results: dict, open_loop: np.ndarray, truth: TwoMassParameters) -> dict:
    initial = _by_name(rho0)
    columns = {
        "converged": _converged(results["thesis_as_written"], truth),
        "converged_safeguarded": _converged(results["thesis_safeguarded"], truth),
        "converged_identify": _converged(results["identify"], truth),
    }
    rows = {}
    for row in TABLE_ROWS:
        entry = {"initial": cell(initial[row], initial[row])}
        for column, values in columns.items():
            entry[column] = cell(THESIS_CONVERGED[table][row], values[row])
        if row in THESIS_OPEN_LOOP[table]:
            entry["open_loop"] = cell(THESIS_OPEN_LOOP[table][row][0], float(open_loop[TwoMassParameters.names.index(row)]))
        rows[row] = entry
    return rows


def _comparison(results: dict, truth: TwoMassParameters) -> dict:
    columns = ["status", "experiments", "rejected iterations", "back-offs", "final gamma", "J first", "J last accepted",
               "J best", "experiments to within 5 % of the last J", "experiments with an unstable loop (true plant)",
               "last controller stabilises the true plant", "max |relative error| of physical estimates",
               "KP final", "KI final"]
    rows = {}
    for name, result in results.items():
        if name in ("thesis_as_written", "thesis_step3_gradients"):
            name = f"{name} (reported: gamma {result.settings.step_size:g})"
        accepted = result.accepted
        final = accepted[-1].rho
        error = np.max(np.abs(plant_from_rho(final) / truth.vector() - 1))
        unstable = sum(not _stabilises(h.k, truth) for h in result.history)
        rows[name] = [result.status, result.experiments, len(result.history) - len(accepted), result.backoffs,
                      result.final_step_size, accepted[0].J, accepted[-1].J, result.best.J, _settled(accepted),
                      unstable, _stabilises(accepted[-1].k, truth), float(error), float(final[0]),
                      float(final[1])]
    return {"columns": columns, "rows": rows}


def _assess(ratio, truth, results, n_iterations, settings, u_m):
    checks, findings = [], []
    written, guarded = results["thesis_as_written"], results["thesis_safeguarded"]
    oracle, identify = results["oracle"], results["identify"]
    last = {name: r.accepted[-1] for name, r in results.items()}
    error = lambda name: float(np.max(np.abs(plant_from_rho(last[name].rho) / truth.vector() - 1)))
    stabilising = {name: _converged_ok(r, truth) for name, r in results.items()}
    checks.append(check(f"{ratio}: thesis' update as written converges to a stabilising controller",
                        f"{written.status}; last controller stabilises the true plant: {stabilising['thesis_as_written']}",
                        "completed and stabilising", stabilising["thesis_as_written"]))
    checks.append(check(f"{ratio}: thesis (safeguarded) identifies all five parameters", error("thesis_safeguarded"),
                        "max relative error < 5 %", error("thesis_safeguarded") < 0.05))
    checks.append(check(f"{ratio}: tune-and-identify: parameters within 2 %", error("identify"), "< 2 %",
                        error("identify") < 0.02))
    ratio_J = last["identify"].J / last["oracle"].J
    checks.append(check(f"{ratio}: tune-and-identify: last J / oracle's last J", float(ratio_J), "<= 1.10",
                        ratio_J <= 1.10))
    # Identifiability at the safeguarded method's best iterate, with that iterate's own record.
    best = guarded.best
    report = identifiability(best.rho)
    psi = sensitivity(guarded.best_data, best.rho, guarded.settings)
    scale = np.abs(best.rho)
    singular = np.linalg.svd(psi.T @ psi / psi.shape[0] * np.outer(scale, scale), compute_uv=False)
    checks.append(check(f"{ratio}: rank of M = dk/drho at the safeguarded best iterate", report["rank"], "6 of 7",
                        report["rank"] == 6))
    outcomes = "; ".join(f"gamma {r.settings.step_size:g}: {r.status}"
                         + ("" if r.status != "completed" else
                            f", last controller {'stabilises' if stabilising[n] else 'does NOT stabilise'} the true plant")
                         for n, r in results.items() if n.startswith("thesis_as_written_gamma_"))
    unstable_runs = sum(not _stabilises(h.k, truth) for h in written.history)
    findings.append(
        f"{ratio}: the thesis' update as written (diagonal R, no safeguards): {outcomes}. Reported: gamma "
        f"{written.settings.step_size:g}, J {written.accepted[0].J:.3g} -> {last['thesis_as_written'].J:.3g} (last "
        f"accepted), {unstable_runs} of {len(written.history)} experiments ran with a controller that does not "
        f"stabilise the true plant (a slow divergence inside 150 s is not caught by J), physical estimates off by up "
        f"to {100 * error('thesis_as_written'):.0f} %.")
    findings.append(
        f"{ratio}: with safeguards (KP, KI >= 0, stability of the estimated loop with step halving, 20 % trust "
        f"region, back-off on a failed experiment: {guarded.backoffs} back-offs, gamma ending at "
        f"{guarded.final_step_size:.3g}) the thesis' method ended at J = {last['thesis_safeguarded'].J:.3g} (best "
        f"{guarded.best.J:.3g}; oracle {last['oracle'].J:.3g}) but its physical estimates are off by up to "
        f"{100 * error('thesis_safeguarded'):.0f} % (K1 {last['thesis_safeguarded'].rho[6]:.3g} against "
        f"{truth.K1:.3g}): minimising J does not identify the plant. M has rank {report['rank']} (the gains fix four "
        "combinations of five parameters), and the J-optimal gains are not the CGT gains of the true plant (next "
        "finding), so J pulls the estimates off the truth.")
    k_true = gains(np.concatenate([[0.0, 0.0], [truth.J1, truth.J2, truth.C1, truth.C2, truth.K1]]))
    findings.append(
        f"{ratio}: the feedforward gains tune-and-identify settled on (with the plant identified to "
        f"{100 * error('identify'):.2f} %) are Kx1..KuM = {', '.join(f'{v:.3g}' for v in last['identify'].k[2:])}; "
        f"the true plant's CGT gains (eq. 3.17) are {', '.join(f'{v:.3g}' for v in k_true[2:])}. The phase lead and "
        "the discretisation make the J-optimal feedforward differ from 1/G's Taylor coefficients, most in Kx3 and KuM.")
    ranges = ", ".join(f"{n} {lo:.2g} to {hi:.2g}" for n, (lo, hi) in report["parameter_range"].items())
    findings.append(
        f"{ratio}: what the thesis' method can identify: the gains fix only "
        f"{', '.join(report['determined'])} (at the safeguarded best iterate: "
        f"{', '.join(f'{v:.3g}' for v in report['determined'].values())}); no single physical parameter is "
        f"determined. Along the null direction of M (per +1 kg m^2 of J2: "
        f"{', '.join(f'{n} {v:+.3g}' for n, v in report['null_direction_physical'].items())}) an exact family of "
        f"plants gives the same controller, spanning {ranges}.")
    findings.append(
        f"{ratio}: Gauss-Newton matrix of J at the safeguarded best iterate (scaled to relative parameters): "
        f"singular values {', '.join(f'{v:.2e}' for v in singular)}; the smallest two are "
        f"{singular[-1] / singular[0]:.1e} and {singular[-2] / singular[0]:.1e} of the largest.")
    tail = np.array([h.J for h in oracle.accepted[-10:]])
    still_falling = bool(tail[-1] < 0.95 * tail[0])
    findings.append(
        f"{ratio}: tune-and-identify (PEM on each closed-loop record, IFT of the six gains through the identified "
        f"loop) reached parameters within {100 * error('identify'):.2f} % and J = {last['identify'].J:.3g} "
        f"({ratio_J:.2f} x the oracle's) in {identify.experiments} experiments. The oracle, filtering through the "
        f"true loop with the thesis' diagonal-R update, {'was still falling over its last 10 iterations' if still_falling else 'had levelled off'}, "
        "so it is a reference for the update rule, not for what the six gains can reach.")
    extra = {
        "command": {"amplitude_rad_s": settings.amplitude, "hold_time_s": settings.hold_time,
                    "reason": "random steps at ECP 205 speeds: persistently exciting and like the thesis' "
                              "repetitive velocity tasks; the thesis does not give u_m"},
        "identifiability_at_safeguarded_best_iterate": {
            "rho": best.rho.tolist(),
            "rank_M": report["rank"], "singular_values_M": report["singular_values"],
            "null_direction_relative": report["null_direction_relative"],
            "null_direction_physical": report["null_direction_physical"],
            "determined_combinations": report["determined"],
            "parameter_range_with_equal_gains": report["parameter_range"],
            "gauss_newton_singular_values_relative": singular.tolist(),
        },
        "J_per_iteration": {name: r.J.tolist() for name, r in results.items()},
        "rejected_per_iteration": {name: [h.rejected for h in r.history] for name, r in results.items()},
        "rho_per_iteration": {name: r.rho_history.tolist() for name, r in results.items()},
        "true_loop_spectral_radius_per_iteration": {
            name: [_true_radius(h.k, truth) if np.all(np.isfinite(h.k)) else None for h in r.history]
            for name, r in results.items()},
        "u_m_rms": float(np.sqrt(np.mean(u_m**2))),
    }
    return checks, findings, extra


def _figures(context: StudyContext, ratio: str, truth: TwoMassParameters, results: dict) -> None:
    key = ratio.replace(":", "_")
    numbers = {"1:1": ("3.9", "3.10", "3.11", "3.12", "3.13", "3.14", "3.15"),
               "1:3": ("3.16", "3.17", "3.18", "3.19", "3.20", "3.21", "3.22")}[ratio]
    # J per iteration (Fig. 3.13 / 3.20)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, result in results.items():
        accepted = result.accepted
        ax.semilogy([h.experiments for h in accepted], [h.J for h in accepted], marker=".", label=name)
    ax.set_xlabel("experiments (accepted iterations)")
    ax.set_ylabel("J (rad/s)^2")
    ax.set_title(f"Fig. {numbers[4]} (regenerated): performance index, inertia ratio {ratio}")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    context.save_figure(fig, f"fig_{numbers[4].replace('.', '_')}_J_{key}")
    # Physical estimates and PI gains (Figs. 3.11-3.12 / 3.18-3.19)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, name in zip(axes[:2], ("thesis_safeguarded", "identify")):
        history = results[name].rho_history
        physical = np.array([plant_from_rho(rho) for rho in history]) / truth.vector()
        for i, label in enumerate(TwoMassParameters.names):
            ax.plot(physical[:, i], label=label)
        ax.axhline(1, color="k", lw=0.8)
        ax.set_title(f"{name}: estimate / truth")
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for name, result in results.items():
        axes[2].plot(result.rho_history[:, 0], label=f"{name} KP")
    axes[2].set_title("KP per iteration")
    axes[2].set_xlabel("iteration")
    axes[2].grid(alpha=0.3)
    axes[2].legend(fontsize=7)
    fig.suptitle(f"Figs. {numbers[2]}-{numbers[3]} (regenerated): convergence of estimates and gains, ratio {ratio}")
    context.save_figure(fig, f"fig_{numbers[2].replace('.', '_')}_convergence_{key}")
    # Bode and pole-zero of estimated plants against the nominal (Figs. 3.9-3.10 / 3.16-3.17)
    plants = {"nominal (truth)": truth.vector(),
              "thesis safeguarded": plant_from_rho(results["thesis_safeguarded"].rho),
              "tune-and-identify": plant_from_rho(results["identify"].rho)}
    omega = np.logspace(-1, np.log10(np.pi / 0.01), 600)
    fig, (ax_m, ax_pz) = plt.subplots(1, 2, figsize=(12, 4.5))
    for label, vector in plants.items():
        G = transfer_function(TwoMassParameters.from_vector(vector))
        response = control.frequency_response(G, omega)
        ax_m.semilogx(omega, 20 * np.log10(np.abs(response.complex).ravel()), label=label)
        Gd = control.sample_system(G, 0.01, "zoh")
        poles, zeros = control.poles(Gd), control.zeros(Gd)
        line = ax_pz.plot(poles.real, poles.imag, "x", label=f"{label} poles")[0]
        ax_pz.plot(zeros.real, zeros.imag, "o", mfc="none", color=line.get_color(), label=f"{label} zeros")
    ax_m.set_xlabel("frequency (rad/s)")
    ax_m.set_ylabel("|G| (dB)")
    ax_m.grid(alpha=0.3, which="both")
    ax_m.legend(fontsize=8)
    ax_m.set_title(f"Fig. {numbers[0]} (regenerated): Bode magnitude")
    theta = np.linspace(0, 2 * np.pi, 400)
    ax_pz.plot(np.cos(theta), np.sin(theta), "k", lw=0.5)
    ax_pz.set_aspect("equal")
    ax_pz.set_xlim(-1.1, 1.1)
    ax_pz.set_ylim(-1.1, 1.1)
    ax_pz.set_title(f"Fig. {numbers[1]} (regenerated): discrete poles and zeros (ZOH, Ts = 0.01 s)")
    ax_pz.legend(fontsize=6)
    ax_pz.grid(alpha=0.3)
    context.save_figure(fig, f"fig_{numbers[0].replace('.', '_')}_bode_pz_{key}")
    # Initial and final tracking (Figs. 3.14-3.15 / 3.21-3.22)
    guarded = results["thesis_safeguarded"]
    fig, axes = plt.subplots(2, 2, figsize=(12, 6), sharex=True)
    for column, (data, label) in enumerate(((guarded.first_data, "initial"), (guarded.last_data, "final"))):
        _, y_m = regressors(data.r, data.y, TwoDOFSettings())
        axes[0, column].plot(data.t, y_m, lw=0.8, label="y_m")
        axes[0, column].plot(data.t, data.y, lw=0.6, label="y_p")
        axes[0, column].set_title(f"{label} controller (thesis safeguarded)")
        axes[0, column].legend(fontsize=8)
        axes[1, column].plot(data.t, y_m - data.y, lw=0.6, color="tab:red")
        axes[1, column].set_xlabel("time (s)")
        for ax in axes[:, column]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("velocity (rad/s)")
    axes[1, 0].set_ylabel("tracking error (rad/s)")
    fig.suptitle(f"Figs. {numbers[5]}-{numbers[6]} (regenerated): tracking, ratio {ratio}")
    context.save_figure(fig, f"fig_{numbers[5].replace('.', '_')}_tracking_{key}")
