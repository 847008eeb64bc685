"""Study ``pem``: open-loop prediction-error identification (thesis 3.5, Tables 3.1/3.2 "Open Loop").

The thesis identified its ECP 205 ten times per inertia ratio from records of "random Gaussian noise
and steady-state components" (Fig. 3.7) and reports mean +- standard deviation. Here each trial is a
virtual ECP 205 whose true plant is the thesis' mean; trials differ in the excitation and noise
realisation. The table therefore shows how well the method recovers a known plant and how large a
spread measurement noise alone produces, beside the spread the thesis saw on the real rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from identification.pem import PEMSettings, simulate_estimate  # noqa: E402
from identification.two_mass import identify_two_mass  # noqa: E402
from studies._common import StudyContext, cell, check  # noqa: E402
from workbench.experiment import SensorSettings, VirtualECP205  # noqa: E402
from workbench.plants.torsional import THESIS_PLANTS, TwoMassParameters, transfer_function, two_mass_model  # noqa: E402
from workbench.plots import compare_figure, residual_figure  # noqa: E402
from workbench.signals import gaussian_plus_steps  # noqa: E402

# Thesis Tables 3.1 and 3.2, "Open Loop" column: mean and standard deviation over ten trials.
THESIS_OPEN_LOOP = {
    "3.1": {"J1": (2.43e-3, 0.00e-3), "C1": (1.26e-3, 0.27e-3), "J2": (1.89e-3, 0.06e-3),
            "C2": (1.14e-3, 0.29e-3), "K1": (8.07e-1, 0.09e-1)},
    "3.2": {"J1": (2.43e-3, 0.00e-3), "C1": (1.26e-3, 0.27e-3), "J2": (7.44e-3, 0.09e-3),
            "C2": (1.14e-3, 0.29e-3), "K1": (8.07e-1, 0.09e-1)},
}
TABLE_OF_RATIO = {"1:1": "3.1", "1:3": "3.2"}


@dataclass(frozen=True)
class PEMStudySettings:
    """Settings of the ``pem`` study (thesis 3.5 gives neither levels nor noise: ours are recorded).

    Attributes
    ----------
    trials : int
        Identification trials per inertia ratio (thesis: 10).
    duration : float
        Record length per trial (s).
    Ts : float
        Sampling interval (s), thesis 3.5.
    noise_std : float
        Gaussian part of the excitation (N m).
    step_amplitude : float
        Bound of the random steady-state levels (N m); 0.03 N m drives the motor to about 12 rad/s.
    hold_time : float
        Duration of each steady-state level (s), several times the slowest time constant
        ``(J1 + J2)/(C1 + C2)`` of about 1.8 s (1:1).
    sensor : SensorSettings
        Velocity noise and encoder quantisation of the virtual rig.
    """

    trials: int = 10
    duration: float = 150.0
    Ts: float = 0.01
    noise_std: float = 0.02
    step_amplitude: float = 0.03
    hold_time: float = 5.0
    sensor: SensorSettings = SensorSettings(noise_std=0.01, encoder_counts=16000)


QUICK = PEMStudySettings(trials=3, duration=30.0)


def run(context: StudyContext) -> dict:
    """Identify both inertia ratios ``trials`` times; return tables, checks and findings."""
    settings = QUICK if context.quick else PEMStudySettings()
    model = two_mass_model()
    tables, checks, findings, extra = {}, [], [], {}
    mean_plants = {}
    rec = context.recording
    for ratio_index, (ratio, truth) in enumerate(THESIS_PLANTS.items()):
        estimates, stds, stds_robust, whites, validated, fits, z_scores = [], [], [], [], [], [], []
        for trial in range(settings.trials):
            rng = context.rng(ratio_index, trial)
            rig = VirtualECP205(truth, rng, Ts=settings.Ts, sensor=settings.sensor)
            u = gaussian_plus_steps(rng, settings.duration, settings.Ts, settings.noise_std,
                                    settings.step_amplitude, settings.hold_time)
            data = rig.run(u)
            result, _ = identify_two_mass(data, settings=PEMSettings())  # thesis 3.5: ZOH input, output error
            if not result.converged:
                raise RuntimeError(f"pem {ratio} trial {trial}: identification failed: {result.message}")
            estimates.append(result.x)
            stds.append(result.std_classical)
            stds_robust.append(result.std_robust)
            whites.append(result.analysis.white)
            validated.append(result.validated)
            fits.append(result.fit_simulation)
            z_scores.append((result.x - truth.vector()) / result.std)
            entity = f"pem/{_key(ratio)}/trial_{trial}"
            y_sim = simulate_estimate(result, model, data)
            rec.log_series(f"{entity}/input", data.t, data.u, names=["u (N m)"])
            rec.log_series(f"{entity}/velocity", data.t, np.column_stack([data.y, y_sim]),
                           names=["measured w1 (rad/s)", "model w1 (rad/s)"])
            if trial == 0 and ratio == "1:1":
                compare_figure(data, y_sim, result.fit_simulation, context.figure_path("fig_3_7_excitation"),
                               "Fig. 3.7 (regenerated): excitation and measured motor velocity, ratio 1:1, trial 0")
                residual_figure(result.analysis, context.figure_path("residual_analysis"))
            context.progress(f"{ratio} trial {trial + 1}/{settings.trials}: fit {result.fit_simulation:.2f} %")
        estimates, stds, stds_robust, z_scores = np.array(estimates), np.array(stds), np.array(stds_robust), np.array(z_scores)
        rec.log_series(f"pem/{_key(ratio)}/estimate_over_truth", np.arange(settings.trials), estimates / truth.vector(),
                       names=[f"{n} estimate / truth" for n in TwoMassParameters.names], timeline="iteration")
        mean = estimates.mean(axis=0)
        spread = estimates.std(axis=0, ddof=1) if settings.trials > 1 else np.zeros(5)
        mean_plants[ratio] = TwoMassParameters.from_vector(mean)
        table = TABLE_OF_RATIO[ratio]
        tables[table] = {
            name: {
                "open_loop_mean": cell(THESIS_OPEN_LOOP[table][name][0], float(mean[i])),
                "open_loop_std": cell(THESIS_OPEN_LOOP[table][name][1], float(spread[i])),
            }
            for i, name in enumerate(TwoMassParameters.names)
        }
        coverage = float(np.mean(np.abs(z_scores) <= 3))
        checks.append(check(f"{ratio}: estimates within 3 reported std of the truth", coverage,
                            ">= 0.9 of all estimates", coverage >= 0.9))
        bias = np.abs(mean / truth.vector() - 1)
        checks.append(check(f"{ratio}: largest relative bias of the mean", float(bias.max()), "< 2 %", bias.max() < 0.02))
        extra[ratio] = {
            "truth": truth.as_dict(),
            "mean_reported_std": dict(zip(TwoMassParameters.names, stds.mean(axis=0).tolist())),
            "mean_reported_std_robust": dict(zip(TwoMassParameters.names, stds_robust.mean(axis=0).tolist())),
            "validated": validated,
            "empirical_std": dict(zip(TwoMassParameters.names, spread.tolist())),
            "fit_percent_simulation": fits,
            "residuals_white": whites,
            "standardized_errors": z_scores.tolist(),
        }
        thesis_rel = {n: THESIS_OPEN_LOOP[table][n][1] / THESIS_OPEN_LOOP[table][n][0] for n in TwoMassParameters.names}
        ours_rel = {n: spread[i] / mean[i] for i, n in enumerate(TwoMassParameters.names)}
        # For small noise the spread of every estimate scales with the noise level: the factor that
        # would give the thesis' C1 spread, applied to J1, tests whether noise can be the cause.
        scale = thesis_rel["C1"] / ours_rel["C1"] if ours_rel["C1"] > 0 else float("inf")
        implied_j1 = scale * ours_rel["J1"]
        extra[ratio]["noise_scale_for_thesis_C1_spread"] = scale
        extra[ratio]["implied_J1_relative_spread"] = implied_j1
        findings.append(
            f"{ratio}: the thesis' trial-to-trial spread of C1 and C2 is {100 * thesis_rel['C1']:.0f} % and "
            f"{100 * thesis_rel['C2']:.0f} % of the mean; measurement noise at our settings gives "
            f"{100 * ours_rel['C1']:.2f} % and {100 * ours_rel['C2']:.2f} %. Noise {scale:.0f} times larger would "
            f"match the C1 spread, but would then also spread J1 by {100 * implied_j1:.1f} % "
            f"({implied_j1 * truth.J1:.2e} kg m^2), where the thesis reports +-0.00e-3 (below 0.2 %). The thesis' "
            "damping spread is therefore not measurement noise: it comes from the real rig (effects the virtual "
            "ECP 205 does not model, such as Coulomb friction fitted as viscous damping at different speeds, or "
            "changes between trials). Our std column is the noise-only floor, not a reproduction of the thesis' spread."
        )
        findings.append(
            f"{ratio}: residuals passed the whiteness test (alpha 0.01) in {sum(whites)} of {len(whites)} trials "
            f"(encoder quantum {settings.sensor.resolution(settings.Ts):.3g} rad/s beside {settings.sensor.noise_std} rad/s "
            "of white noise); the verdict (residual tests and the noise-level F test) validated "
            f"{sum(validated)} of {len(validated)}. The std are the classical sigma^2 (J^T J)^-1 of validated fits "
            "(the Newey-West sandwich for coloured residuals is in extra.mean_reported_std_robust)."
        )
    _figure_bode(context, mean_plants)
    rec.set_default_layout(
        time_series=["pem/ratio_1_1/trial_0/velocity", "pem/ratio_1_1/trial_0/input"],
        iteration_series=[f"pem/{_key(r)}/estimate_over_truth" for r in THESIS_PLANTS],
        text=["table"],
    )
    return {"settings": settings, "tables": tables, "checks": checks, "findings": findings, "extra": extra}


def _key(ratio: str) -> str:
    """Entity-path form of an inertia ratio: '1:3' -> 'ratio_1_3'."""
    return "ratio_" + ratio.replace(":", "_")


def _figure_bode(context: StudyContext, mean_plants: dict) -> None:
    """Fig. 3.8: Bode diagram of the nominal plants (our mean estimates, and the thesis' means)."""
    omega = np.logspace(-1, np.log10(np.pi / 0.01), 800)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for (ratio, ours), color in zip(mean_plants.items(), ("tab:blue", "tab:red")):
        for params, style, label in ((ours, "-", "identified mean"), (THESIS_PLANTS[ratio], ":", "thesis open-loop mean")):
            response = control.frequency_response(transfer_function(params), omega)
            mag = np.abs(response.complex).ravel()
            phase = np.unwrap(np.angle(response.complex).ravel())
            ax_m.semilogx(omega, 20 * np.log10(mag), style, color=color, label=f"{ratio} {label}")
            ax_p.semilogx(omega, np.degrees(phase), style, color=color)
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (rad/s)")
    ax_m.set_title("Fig. 3.8 (regenerated): nominal plants, inertia ratios 1:1 and 1:3")
    ax_m.legend(fontsize=8)
    for ax in (ax_m, ax_p):
        ax.grid(alpha=0.3, which="both")
    context.save_figure(fig, "fig_3_8_bode")
