"""Study ``mr-identification``: identification of the LuGre-type MR damper (thesis 4.9; Table 4.3 shape,
Figs 4.20-4.24), on data simulated from the damper model because the thesis' rig data is not available.

One record: a random run (band-limited random velocity, random voltage levels; Fig 4.20) followed by
sinusoidal displacements of 1.5 cm at constant 0, 1 and 1.25 V (Fig 4.22), driven through the thesis'
simulation damper (section 4.5, ``a_0 = 190`` 1/m, errata item 11), with white noise on the measured
force. On it:

* batch least squares (variable projection over ``a_0``) of the six parameters with standard deviations,
  on the random run (the thesis' dotted lines of Fig 4.21), beside the true values and Table 4.3's
  experimental values (a different damper: shape only);
* the recursive forward model (adaptive observer 4.75, normalised law 4.76, plus the optional
  output-error adaptation of ``a_0``) over the whole record from Table 4.3-like initial values
  (Fig 4.21), and the hysteresis loops it estimates on the sine tests against the measured ones
  (Figs 4.22-4.23);
* the 10-term polynomial inverse model (4.87-4.91): its batch fit and the normalised adaptive laws
  (4.92-4.96) converging to it (Fig 4.24);
* model mismatch: the LuGre-type model fitted to the Bingham and Bouc-Wen dampers' responses, and every damper
  law (forward, inverse, clipped-optimal, best constant voltage) tracking a feasible random force demand on
  each of the four dampers.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from identification.mr_damper import (
    DamperData,
    batch_least_squares,
    fit_inverse_model,
    gain_shape_forward,
    inverse_regressor_matrix,
    recursive_forward,
    recursive_inverse,
)
from studies._common import StudyContext, cell, check
from workbench.controllers.mr_inverse import (
    ClippedOptimal,
    ForwardModelInverse,
    ForwardModelSettings,
    InverseModelInverse,
    InverseModelSettings,
    simulate_damper_law,
)
from workbench.plants.mr_damper import (
    PARAMETER_NAMES,
    TABLE_4_3,
    TABLE_4_3_INITIAL,
    THESIS_DAMPER,
    LuGreDamper,
    LuGreDamperParameters,
    make_damper,
)

INITIAL_RATIO = {name: (TABLE_4_3_INITIAL[name] / TABLE_4_3[name] if TABLE_4_3_INITIAL[name] is not None else 0.5)
                 for name in PARAMETER_NAMES}
"""Initial value / LS estimate in Table 4.3, applied to our true values (``sigma_1``: no initial value in the
table, 0.5 taken)."""


@dataclass(frozen=True)
class MRIdentificationSettings:
    """Settings of the study (the thesis gives only the sine amplitude, the voltages and 1 kHz sampling).

    Attributes
    ----------
    truth : LuGreDamperParameters
        Damper that generates the data (the thesis' simulation set).
    h : float
        Sample time (s); the thesis samples at 1 kHz.
    random_duration : float
        Length of the random run (s).
    velocity_band : float
        Upper edge (Hz) of the random velocity's flat band (the suspension road's widest band).
    velocity_rms : float
        RMS of the random velocity (m/s): the suspension's deflection rate on the thesis road is of this size.
    voltage_hold : float
        Time (s) each random voltage level (uniform on ``[0, v_max]``) is held.
    sine_amplitude : float
        Displacement amplitude of the sine tests (m): the thesis' 1.5 cm.
    sine_frequency : float
        Frequency of the sine tests (Hz; not given: 1 Hz, a common damper-test rate, peak velocity 9.4 cm/s).
    sine_voltages : tuple of float
        Constant voltages of the sine tests (V): the thesis' 0, 1, 1.25.
    sine_cycles : int
        Cycles per sine test (the last is plotted).
    force_noise : float
        Standard deviation of white force-measurement noise (N): ~0.5 % of the force range.
    forward_gamma, inverse_gamma : float
        Adaptation gains of the recursive forward and inverse models (scaled coordinates, 1/s). Inverse: 2
        closes 54-83 % of the normalised-cost gap to the batch optimum on 20-60 s runs (seeds 0, 1); 1 is
        slower, 5-10 wander more (the structural error acts as large gradient noise).
    gamma_a0 : float
        Gain of the output-error adaptation of ``a_0`` (Table 4.3 starts ``a_0`` away from its LS value).
    a0_initial_ratio : float
        Initial ``a_0`` / true ``a_0``: Table 4.3's 2.00e4 / 2.85e3 = 7.0 (quick run: 2, its 20 s are too short
        to come back from 7).
    tracking_duration : float
        Length (s) of the damper-law tracking runs: each law drives each damper along a band-limited velocity
        with a *feasible* demand (the damper's own force at a random admissible voltage); errors over the second
        half.
    record_stride : int
        Every how many samples the Rerun recording logs (5: 200 Hz, enough to scrub loops at 1 Hz).
    inverse_vs_passive : float
        Largest accepted ratio of the inverse-model law's tracking error to the best constant voltage's on the
        LuGre damper (1: better than every constant voltage; 1.3 in the quick run, whose 6 s leave the
        adaptation unfinished).
    mismatch_duration : float
        Length (s) of the start of the random run used to fit the LuGre-type model to the other dampers.
    forward_tolerance : float
        Largest relative difference between the recursive and batch estimates of the well-determined
        parameters accepted by the study's check (0.1 in the quick run, whose random run is 20 s).
    average_window : float
        The recursive estimates reported are their mean over this last part of the random run (s): with a
        constant gain they fluctuate with the noise about their limit.
    """

    truth: LuGreDamperParameters = THESIS_DAMPER
    h: float = 1e-3
    random_duration: float = 60.0
    velocity_band: float = 3.5
    velocity_rms: float = 0.05
    voltage_hold: float = 0.2
    sine_amplitude: float = 0.015
    sine_frequency: float = 1.0
    sine_voltages: tuple = (0.0, 1.0, 1.25)
    sine_cycles: int = 3
    force_noise: float = 2.0
    forward_gamma: float = 2.0
    inverse_gamma: float = 2.0
    gamma_a0: float = 8.0
    a0_initial_ratio: float = 7.0
    average_window: float = 2.0
    forward_tolerance: float = 0.03
    tracking_duration: float = 30.0
    mismatch_duration: float = 60.0
    inverse_vs_passive: float = 1.0
    record_stride: int = 5
    notes: dict = field(default_factory=lambda: {
        "initial values": "Table 4.3's initial/LS ratios applied to the true values (sigma_1: 0.5, none in the "
                          "table); a_0 starts at a0_initial_ratio x true",
        "forward gain shape": "Gamma_M = gamma S P S with P the inverse second moment of the normalised scaled "
                              "regressor on the random run (a constant positive-definite matrix, as the thesis "
                              "allows), so all parameter directions converge at about the rate gamma",
        "inverse gain": "Gamma_C = gamma diag(1/scales^2) (P = I): the inverse model's regressors are nearly "
                        "collinear and its structural error is large, and a P = R^-1 shape amplifies both "
                        "(the estimates then wander or diverge for gamma >= 2)",
        "robustifying term": "off in the identification (Delta_C(0) = 0, gamma_Delta = 0) so that the recursive "
                             "law's target is the normalised batch fit",
        "noise": "white noise on the force only; displacement exact (laser sensor)",
        "mismatch dampers": "Bingham, Bouc-Wen and modified Bouc-Wen with their default parameters "
                            "(workbench.plants.mr_damper), same velocity/voltage, same noise level",
    })


QUICK = MRIdentificationSettings(random_duration=20.0, sine_cycles=2, a0_initial_ratio=2.0, forward_tolerance=0.1,
                                 tracking_duration=6.0, mismatch_duration=8.0, inverse_vs_passive=1.3)


def band_limited(rng: np.random.Generator, n: int, h: float, band: float, rms: float) -> np.ndarray:
    """White noise with a flat spectrum on ``(0, band]`` Hz (FFT masking), scaled to ``rms``."""
    spectrum = np.fft.rfft(rng.standard_normal(n))
    freqs = np.fft.rfftfreq(n, h)
    spectrum[(freqs > band) | (freqs == 0)] = 0.0
    signal = np.fft.irfft(spectrum, n)
    return signal * rms / np.std(signal)


@dataclass(frozen=True)
class Record:
    """The simulated experiment: segments ``"random"``, ``"sine_0V"`` ... as index slices."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    voltage: np.ndarray
    force_true: np.ndarray
    force: np.ndarray
    z: np.ndarray
    segments: dict

    def data(self, name: str | None = None) -> DamperData:
        """The whole record, or one segment, as identification data."""
        part = slice(None) if name is None else self.segments[name]
        return DamperData(h=float(self.t[1] - self.t[0]), xdot=self.xdot[part], voltage=self.voltage[part],
                          force=self.force[part])


def simulate_record(settings: MRIdentificationSettings, rng: np.random.Generator) -> Record:
    """Random run then the sine tests, through the true damper (one compiled rollout)."""
    h = settings.h
    n_random = round(settings.random_duration / h)
    xdot = [band_limited(rng, n_random, h, settings.velocity_band, settings.velocity_rms)]
    hold = round(settings.voltage_hold / h)
    levels = rng.uniform(0.0, settings.truth.v_max, n_random // hold + 1)
    voltage = [np.repeat(levels, hold)[:n_random]]
    segments = {"random": slice(0, n_random)}
    start = n_random
    n_sine = round(settings.sine_cycles / settings.sine_frequency / h)
    omega = 2 * np.pi * settings.sine_frequency
    for v in settings.sine_voltages:
        t = np.arange(n_sine) * h
        xdot.append(settings.sine_amplitude * omega * np.cos(omega * t))
        voltage.append(np.full(n_sine, float(v)))
        segments[f"sine_{v:g}V"] = slice(start, start + n_sine)
        start += n_sine
    xdot, voltage = np.concatenate(xdot), np.concatenate(voltage)
    response = LuGreDamper(settings.truth).rollout(xdot, voltage, h)
    x = response.x.copy()
    for part in segments.values():  # each test's displacement about its own start
        x[part] -= x[part][0]
    force = response.force + settings.force_noise * rng.standard_normal(xdot.size)
    return Record(t=response.t, x=x, xdot=xdot, voltage=voltage, force_true=response.force, force=force,
                  z=response.states[0], segments=segments)


def run(context: StudyContext) -> dict:
    """Batch LS, recursive forward model, inverse model; Table 4.3 shape and Figs 4.20-4.24."""
    settings = QUICK if context.quick else MRIdentificationSettings()
    truth = settings.truth
    record = simulate_record(settings, context.rng(0))
    context.progress(f"simulated {record.t.size} samples ({record.t[-1]:.1f} s)")

    random_data = record.data("random")
    fit = batch_least_squares(random_data)
    context.progress(f"batch LS: {fit.message}, residual RMS {fit.rms:.3g} N")
    true_vector = truth.vector()

    # recursive forward model from Table 4.3-like initial values
    initial = {name: INITIAL_RATIO[name] * getattr(truth, name) for name in PARAMETER_NAMES}
    initial["a_0"] = settings.a0_initial_ratio * truth.a_0
    initial_params = LuGreDamperParameters(**initial, v_max=truth.v_max)
    base = ForwardModelSettings(initial=initial_params, a_0=initial["a_0"], gamma=settings.forward_gamma,
                                gamma_a0=settings.gamma_a0, sigma_m=1e-6, scale=tuple(truth.theta_m()),
                                a_0_bounds=(truth.a_0 / 20, truth.a_0 * 20))
    shape = gain_shape_forward(fit.z, random_data.xdot, random_data.voltage, base)
    forward_settings = replace(base, gain_shape=shape)
    forward = recursive_forward(record.data(), forward_settings)
    end_random = record.segments["random"].stop
    window = slice(end_random - round(settings.average_window / settings.h), end_random)
    rec_final = {name: float(np.mean(forward.estimates[name][window])) for name in PARAMETER_NAMES}
    context.progress("recursive forward model done")

    # inverse model: batch (plain and normalised-weighted) and recursive, z from the LS a_0
    inverse_base = InverseModelSettings(a_0=float(fit.x[5]), gamma=settings.inverse_gamma, sigma_c=1e-6,
                                        gamma_delta=0.0, delta0=0.0)
    inverse_settings = inverse_base
    inverse_ls = fit_inverse_model(random_data.xdot, random_data.force, random_data.voltage, fit.z, inverse_settings)
    inverse_nls = fit_inverse_model(random_data.xdot, random_data.force, random_data.voltage, fit.z, inverse_settings,
                                    normalised=True)
    inverse = recursive_inverse(random_data, inverse_settings)
    inv_final = np.mean(inverse.theta[:, -round(settings.average_window / settings.h):], axis=1)
    context.progress("inverse model done")

    # hysteresis loops on the sine tests: measured, recursive model (always updated), batch LS model
    loops = {}
    ls_force = LuGreDamper(LuGreDamperParameters.from_vector(fit.x)).rollout(record.xdot, record.voltage).force
    for name, part in record.segments.items():
        if name == "random":
            continue
        loops[name] = {"x": record.x[part], "xdot": record.xdot[part], "measured": record.force[part],
                       "recursive": forward.force_model[part], "batch": ls_force[part], "true": record.force_true[part],
                       "per_cycle": round(1.0 / settings.sine_frequency / settings.h)}
    loop_errors = {name: float(np.sqrt(np.mean((loop["recursive"] - loop["true"]) ** 2))
                               / np.sqrt(np.mean(loop["true"] ** 2))) for name, loop in loops.items()}

    # inverse model quality: voltage predicted from the measured force, on the random run
    phi_c = inverse_regressor_matrix(random_data.force, random_data.xdot, fit.z, inverse_settings)
    weight = 1.0 / np.sqrt(inverse_settings.c_2 + np.sum((phi_c / inverse_settings.scales()) ** 2, axis=1))

    def voltage_rms(theta):
        return float(np.sqrt(np.mean((phi_c @ theta - random_data.voltage) ** 2)))

    def normalised_cost(theta):  # what the normalised law 4.95 descends: mean of eps_CN^2
        return float(np.mean(((phi_c @ theta - random_data.voltage) * weight) ** 2))

    inv_rms_rec, inv_rms_nls, inv_rms_ls = voltage_rms(inv_final), voltage_rms(inverse_nls.theta), inverse_ls.rms
    cost_initial, cost_batch = normalised_cost(inverse_settings.initial_theta()), normalised_cost(inverse_nls.theta)
    gap_closed = (cost_initial - normalised_cost(inv_final)) / (cost_initial - cost_batch)

    # model mismatch: the LuGre-type model fitted to the other dampers' responses to the same random run
    mismatch = {}
    part = slice(0, min(record.segments["random"].stop, round(settings.mismatch_duration / settings.h)))
    noise = context.rng(1).standard_normal(part.stop) * settings.force_noise
    for name in ("bingham", "bouc-wen", "modified-bouc-wen"):
        other = make_damper(name).rollout(record.xdot[part], record.voltage[part], settings.h).force + noise
        other_fit = batch_least_squares(DamperData(h=settings.h, xdot=record.xdot[part],
                                                   voltage=record.voltage[part], force=other))
        mismatch[name] = {"fit": other_fit, "relative_rms": other_fit.rms / float(np.sqrt(np.mean(other ** 2)))}
    context.progress("LuGre model fitted to the Bingham and Bouc-Wen dampers")

    tracking = damper_law_tracking(settings, context.rng(2))
    context.progress("damper laws tracking a feasible demand on every damper")

    # ---- tables, checks, findings
    tables = {"4.3": {}}
    for i, name in enumerate(PARAMETER_NAMES):
        tables["4.3"][name] = {
            "ls_estimate": cell(TABLE_4_3[name], float(fit.x[i])),
            "ls_std": cell(None, float(fit.std[i])),
            "initial": cell(TABLE_4_3_INITIAL[name], float(initial[name])),
            "recursive_final": cell(None, rec_final[name]),
        }
    rel_ls = {name: float(fit.x[i] / true_vector[i] - 1) for i, name in enumerate(PARAMETER_NAMES)}
    z_ls_err = {name: float((fit.x[i] - true_vector[i]) / fit.std[i]) for i, name in enumerate(PARAMETER_NAMES)}
    rel_rec = {name: float(rec_final[name] / fit.x[i] - 1) for i, name in enumerate(PARAMETER_NAMES)}
    rel_rec_determined = {name: rel_rec[name] for name in ("sigma_0", "sigma_a", "sigma_b", "a_0")}
    sum_rec = float(np.mean(forward.estimates["sigma_1_plus_sigma_2"][window]))
    rel_rec_determined["sigma_1 + sigma_2"] = sum_rec / float(fit.theta_m[3]) - 1
    checks = [
        check("batch LS: largest |estimate - true| / std over the six parameters",
              max(abs(v) for v in z_ls_err.values()), "<= 4 (consistent standard deviations)",
              max(abs(v) for v in z_ls_err.values()) <= 4),
        check("batch LS: largest |estimate / true - 1|", max(abs(v) for v in rel_ls.values()), "<= 0.05",
              max(abs(v) for v in rel_ls.values()) <= 0.05),
        check("recursive forward model (mean over the last 2 s of the random run) against the batch LS: largest "
              "|estimate / LS - 1| of sigma_0, sigma_a, sigma_b, a_0 and sigma_1 + sigma_2",
              max(abs(v) for v in rel_rec_determined.values()),
              f"<= {settings.forward_tolerance:g} (converged to the batch LS)",
              max(abs(v) for v in rel_rec_determined.values()) <= settings.forward_tolerance),
        check("the same for sigma_1 and sigma_2 separately (their sum is well determined, the split is not)",
              max(abs(rel_rec[n]) for n in ("sigma_1", "sigma_2")), "<= 0.3",
              max(abs(rel_rec[n]) for n in ("sigma_1", "sigma_2")) <= 0.3),
        check("estimated hysteresis (recursive model, sine tests): largest RMS error / RMS force",
              max(loop_errors.values()), "<= 0.02", max(loop_errors.values()) <= 0.02),
        check("forward-model damper law on the LuGre damper: RMS force error / RMS demand",
              tracking["lugre"]["forward"] / tracking["lugre"]["demand"], "<= 0.02",
              tracking["lugre"]["forward"] / tracking["lugre"]["demand"] <= 0.02),
        check("inverse-model damper law on the LuGre damper: RMS force error / that of the best constant voltage",
              tracking["lugre"]["inverse"] / tracking["lugre"]["best_passive"], f"< {settings.inverse_vs_passive:g}",
              tracking["lugre"]["inverse"] / tracking["lugre"]["best_passive"] < settings.inverse_vs_passive),
        check("recursive inverse model (parameters averaged over the last 2 s): fraction of the gap in normalised "
              "cost from its initial value to the batch optimum that it closed",
              gap_closed, ">= 0.5 (the thesis claims quick convergence)", gap_closed >= 0.5),
        check("no adaptive run diverged (estimates, forces and voltages finite)",
              [name for name, flag in (("recursive forward", forward.diverged), ("recursive inverse", inverse.diverged),
                                       *((f"tracking {n}", r["diverged"]) for n, r in tracking.items())) if flag]
              or "none", "none", not (forward.diverged or inverse.diverged
                                      or any(r["diverged"] for r in tracking.values()))),
    ]
    phi_cond = _inverse_condition(random_data, fit.z, inverse_settings)
    lugre_relative = fit.rms / float(np.sqrt(np.mean(random_data.force ** 2)))
    inverse_wins = sum(row["inverse"] < row["forward"] for name, row in tracking.items() if name != "lugre")
    findings = [
        "Table 4.3's 'LS estimate' column is the thesis' experiment on a Lord RD-1097-01 damper; our data come from "
        "the thesis' simulation damper (sigma_0 = 4e4, sigma_1 = 200, sigma_2 = 100, sigma_a = 1.5e4, "
        "sigma_b = 2.5e3, a_0 = 190), so only the table's shape is reproduced: the thesis column is shown for "
        "reference and the two columns are not expected to agree (e.g. sigma_b 24.9 vs 2.5e3, a_0 2.85e3 vs 190).",
        "batch LS against the truth: " + ", ".join(f"{n} {100 * rel_ls[n]:+.3f} % ({z_ls_err[n]:+.1f} std)"
                                                    for n in PARAMETER_NAMES) + ".",
        "recursive forward model (mean over the last 2 s of the random run) against the batch LS: "
        + ", ".join(f"{n} {100 * rel_rec[n]:+.2f} %" for n in PARAMETER_NAMES)
        + f"; sigma_1 + sigma_2 {100 * rel_rec_determined['sigma_1 + sigma_2']:+.2f} %.",
        "a_0 is not in theta_M (only sigma_1 a_0 is), so the thesis' law 4.76 cannot move it; Table 4.3 nevertheless "
        "starts it at 7x its LS value. Here it is adapted by the output-error gradient along the exact sensitivity "
        f"dz_hat/da_0 (an extension); from {settings.a0_initial_ratio:g}x the true value it reaches "
        f"{rec_final['a_0']:.1f} 1/m (batch LS {fit.x[5]:.1f}).",
        "estimated hysteresis loops (Fig 4.23) against the noise-free force: RMS error / RMS force "
        + ", ".join(f"{n} {100 * e:.2f} %" for n, e in loop_errors.items()) + ".",
        f"inverse model (m = 4, n = 1): the polynomial in F sgn(xdot) has no term independent of F, so it cannot "
        f"represent the force the damper produces at 0 V; its best voltage RMS error on the random run is "
        f"{inv_rms_ls:.3f} V (of a 0-{truth.v_max:g} V range; normalised fit "
        f"{inv_rms_nls:.3f} V, recursive {inv_rms_rec:.3f} V, initial guess "
        f"{voltage_rms(inverse_settings.initial_theta()):.3f} V). This approximation error is the Delta_C of 4.33 "
        f"and explains why the inverse-model scheme tracks F_A worse than the forward one (Table 4.1).",
        "model mismatch: the LuGre-type model fitted by batch LS to the responses of other dampers to the same "
        "random run leaves a residual RMS of " + ", ".join(f"{100 * m['relative_rms']:.1f} % ({n})"
                                                           for n, m in mismatch.items())
        + f" of the force RMS, against {100 * lugre_relative:.2f} % (the noise) on its own data; the Bouc-Wen "
          "defaults are Spencer et al.'s damper, not a re-parameterisation of the thesis' one.",
        "damper laws (default settings) tracking a feasible random demand, RMS error forward / inverse / best "
        "constant voltage: " + "; ".join(f"{n} {r['forward']:.1f} / {r['inverse']:.1f} / {r['best_passive']:.1f} N"
                                          for n, r in tracking.items())
        + f". On the LuGre damper they assume the forward law is near exact and the inverse law, limited by its "
          f"structural error, reaches {tracking['lugre']['inverse'] / tracking['lugre']['best_passive']:.2f} x the "
          f"best constant voltage's error; on the three other dampers the forward law inverts the wrong model and "
          f"the inverse law is better than the forward one in {inverse_wins} of 3 cases.",
        f"NOT REPRODUCED: the thesis' 'inverse model parameters converge very quickly to the LS estimates' "
        f"(Fig 4.24). In {settings.random_duration:g} s the recursive law closes {100 * gap_closed:.0f} % of the "
        f"gap in its normalised cost from the initial guess ({cost_initial:.4g}) to the batch optimum "
        f"({cost_batch:.4g}); the parameters themselves stay far from the batch values: the ten inverse-model "
        f"regressors are nearly collinear (condition number of the normalised scaled "
        f"regressor {phi_cond:.2e}), so individual h_i converge slowly even where the voltage prediction has "
        f"converged: recursive vs normalised-batch h_i differ by "
        + ", ".join(f"{100 * (a / b - 1):+.0f} %" for a, b in zip(inv_final, inverse_nls.theta)) + ".",
    ]

    # ---- recording and figures
    rec = context.recording
    every = slice(None, None, settings.record_stride)
    rec.log_series("mr/inputs", record.t[every], np.column_stack([record.xdot, record.voltage])[every],
                   names=["velocity (m/s)", "voltage (V)"])
    rec.log_series("mr/force", record.t[every], np.column_stack([record.force, forward.force_model, ls_force])[every],
                   names=["measured F (N)", "recursive model F (N)", "batch LS model F (N)"])
    rec.log_series("mr/forward_parameters_relative_to_LS", record.t[every],
                   np.column_stack([forward.estimates[n] / fit.x[i] for i, n in enumerate(PARAMETER_NAMES)])[every],
                   names=list(PARAMETER_NAMES))
    rec.log_series("mr/inverse_parameters_relative_to_batch", inverse.t[every],
                   (inverse.theta / inverse_nls.theta[:, None]).T[every],
                   names=[f"h_{k + 1}" for k in range(inv_final.size)])
    rec.set_default_layout(time_series=["mr/inputs", "mr/force", "mr/forward_parameters_relative_to_LS",
                                        "mr/inverse_parameters_relative_to_batch"], text=["table"])
    _figure_inputs(context, record)
    _figure_forward(context, forward, fit, truth, record)
    _figure_loops(context, loops, "measured", "fig_4_22_measured_hysteresis",
                  "Fig 4.22: measured (simulated + noise) hysteresis of the MR damper, last cycle")
    _figure_loops(context, loops, "recursive", "fig_4_23_estimated_hysteresis",
                  "Fig 4.23: estimated hysteresis, recursive forward model with always-updated parameters")
    _figure_inverse(context, inverse, inverse_nls)

    return {
        "settings": settings, "tables": tables, "checks": checks, "findings": findings,
        "comparisons": {
            "Truth, batch LS and recursive estimates": {
                "columns": ["true", "batch LS", "LS std", "recursive (end of random run)", "Table 4.3 (experiment)"],
                "rows": {n: [float(true_vector[i]), float(fit.x[i]), float(fit.std[i]), rec_final[n], TABLE_4_3[n]]
                         for i, n in enumerate(PARAMETER_NAMES)}},
            "LuGre-type model fitted (batch LS) to other dampers on the random run": {
                "columns": ["residual RMS / force RMS", *PARAMETER_NAMES],
                "rows": {"lugre (same model)": [fit.rms / float(np.sqrt(np.mean(random_data.force ** 2))),
                                                *fit.x.tolist()],
                         **{name: [m["relative_rms"], *m["fit"].x.tolist()] for name, m in mismatch.items()}}},
            "Damper laws tracking a feasible random demand: RMS force error (N), second half of the run": {
                "columns": ["RMS demand", "forward model (4.73-4.80)", "inverse model (4.87-4.99)", "clipped-optimal",
                            "best constant voltage"],
                "rows": {name: [row["demand"], row["forward"], row["inverse"], row["clipped"], row["best_passive"]]
                         for name, row in tracking.items()}},
            "Inverse model h_i (m = 4, n = 1)": {
                "columns": ["|xdot|^i |z|^j", "batch LS", "batch LS normalised", "recursive (end)"],
                "rows": {f"h_{k + 1}": [f"i={i}, j={j}", float(inverse_ls.theta[k]), float(inverse_nls.theta[k]),
                                        float(inv_final[k])]
                         for k, (i, j) in enumerate(inverse_settings.exponents())}},
        },
        "extra": {"batch_fit": fit.to_json(), "loop_rms_relative": loop_errors,
                  "inverse_voltage_rms": {"batch": inv_rms_ls, "batch_normalised": inv_rms_nls,
                                          "recursive": inv_rms_rec},
                  "inverse_normalised_cost": {"initial": cost_initial, "batch_normalised": cost_batch,
                                              "recursive": normalised_cost(inv_final), "gap_closed": gap_closed},
                  "inverse_condition_number": phi_cond},
    }


def damper_law_tracking(settings: MRIdentificationSettings, rng: np.random.Generator) -> dict:
    """RMS force error of each damper law on each damper for a feasible random demand (second half of the run)."""
    h = settings.h
    n = round(settings.tracking_duration / h)
    xdot = band_limited(rng, n, h, settings.velocity_band, settings.velocity_rms)
    voltage = np.clip(0.5 * settings.truth.v_max + band_limited(rng, n, h, 2.0, 0.32 * settings.truth.v_max),
                      0.0, settings.truth.v_max)
    late = slice(n // 2, None)
    table = {}
    for name in ("lugre", "bingham", "bouc-wen", "modified-bouc-wen"):
        damper = make_damper(name)
        demand = damper.rollout(xdot, voltage, h).force

        def rms_error(force, demand=demand):
            return float(np.sqrt(np.mean((force - demand)[late] ** 2)))

        row = {"demand": float(np.sqrt(np.mean(demand[late] ** 2))), "diverged": False}
        for key, law in (("forward", ForwardModelInverse()), ("inverse", InverseModelInverse()),
                         ("clipped", ClippedOptimal(damper.v_max))):
            run = simulate_damper_law(law, damper, demand, xdot, h, compile=False)
            row[key] = float("nan") if run.diverged else rms_error(run.force)
            row["diverged"] = row["diverged"] or run.diverged
        row["best_passive"] = min(rms_error(damper.rollout(xdot, v, h).force)
                                  for v in np.linspace(0.0, damper.v_max, 6))
        table[name] = row
    return table


def _inverse_condition(data, z, settings) -> float:
    phi = inverse_regressor_matrix(data.force, data.xdot, z, settings) / settings.scales()
    phi = phi / np.sqrt(settings.c_2 + np.sum(phi ** 2, axis=1, keepdims=True))
    return float(np.linalg.cond(phi))


def _figure_inputs(context, record) -> None:
    part = record.segments["random"]
    fig, (ax_v, ax_x) = plt.subplots(2, 1, sharex=True, figsize=(9, 5))
    ax_v.plot(record.t[part], record.voltage[part], lw=0.8)
    ax_v.set_ylabel("voltage v (V)")
    ax_x.plot(record.t[part], record.xdot[part], lw=0.6)
    ax_x.set_ylabel("velocity (m/s)")
    ax_x.set_xlabel("time (s)")
    ax_v.set_title("Fig 4.20: inputs of the identification run")
    context.save_figure(fig, "fig_4_20_inputs")


def _figure_forward(context, forward, fit, truth, record) -> None:
    fig, axes = plt.subplots(3, 2, sharex=True, figsize=(10, 7))
    for ax, (i, name) in zip(axes.ravel(), enumerate(PARAMETER_NAMES)):
        ax.plot(record.t, forward.estimates[name], lw=1.0, label="recursive")
        ax.axhline(fit.x[i], color="k", ls=":", label="batch LS")
        ax.axhline(getattr(truth, name), color="r", ls="--", lw=0.8, label="true")
        ax.set_ylabel(name)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("Fig 4.21: forward-model parameters (random run, then the sine tests)")
    context.save_figure(fig, "fig_4_21_forward_parameters")


def _figure_loops(context, loops, key, name, title) -> None:
    fig, (ax_x, ax_v) = plt.subplots(1, 2, figsize=(11, 4.5))
    for label, loop in loops.items():
        n = loop["x"].size
        last = slice(n - loop["per_cycle"], n)  # the last cycle
        ax_x.plot(100 * loop["x"][last], loop[key][last], lw=0.9, label=label.replace("sine_", ""))
        ax_v.plot(loop["xdot"][last], loop[key][last], lw=0.9, label=label.replace("sine_", ""))
    ax_x.set_xlabel("displacement x (cm)")
    ax_v.set_xlabel("velocity (m/s)")
    for ax in (ax_x, ax_v):
        ax.set_ylabel("damper force F (N)")
        ax.grid(alpha=0.3)
    ax_x.legend()
    fig.suptitle(title)
    context.save_figure(fig, name)


def _figure_inverse(context, inverse, batch) -> None:
    k = inverse.theta.shape[0]
    fig, axes = plt.subplots(5, 2, sharex=True, figsize=(10, 9))
    for idx, ax in enumerate(axes.T.ravel()[:k]):
        ax.plot(inverse.t, inverse.theta[idx], lw=1.0)
        ax.axhline(batch.theta[idx], color="k", ls=":")
        ax.set_ylabel(f"h_{idx + 1}")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("Fig 4.24: inverse-model parameters (dotted: normalised batch LS)")
    context.save_figure(fig, "fig_4_24_inverse_parameters")
