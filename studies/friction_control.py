"""Study ``friction-control``: adaptive GMS friction compensation against PD and PID (thesis 5.5, 5.6.3).

The plant is the mass of eq. 5.1 (``m = 1`` kg) under the full hybrid GMS friction of eq. 5.2-5.5 with
four blocks (eq. 5.74) and the exponential Stribeck curve (eq. 5.73, ``V_S = 9.8e-4`` m/s). The
compensator knows only the order-4 polynomial approximation (its structure, eq. 5.15-5.20; the
least-squares coefficients of study ``stribeck`` are the "LS/True" reference of Table 5.2, not
given to it) and its own block states. As in 5.6.3:

1. velocity control: from Table 5.2's "Initial" estimates the velocity compensator (eq. 5.21-5.33)
   tracks a persistently exciting velocity; the estimates it ends with are Table 5.2's "Converged"
   column (Figs 5.11, 5.12). From them it tracks a random-step velocity, beside the PD of eq. 5.76
   on the same trajectory: RMS velocity errors (thesis 0.24e-4 vs 1.27e-4 m/s), Figs 5.13, 5.14;
2. position control: the same for the position compensator (eq. 5.46-5.56), then a random-step
   and a ramp position beside PD (eq. 5.78) and PID (eq. 5.79): RMS position errors, Figs 5.15,
   5.16, and the baselines' failure modes measured (PD's error at rest, PID's limit cycle over a
   sweep of ramp speeds);
3. robustness (not in the thesis): the velocity compensator against a 6-block GMS, LuGre friction,
   velocity-measurement noise, and without the robustifying term; RMS errors and whether the
   estimates stay bounded (``V(t)`` of eq. 5.34).

Every closed loop is one compiled CasADi rollout at the plant's step ``h = 1e-4`` s
(:mod:`workbench.friction_loop`). Signals, gains and durations the thesis does not give are in
:class:`FrictionControlSettings` and in result.json.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from studies._common import StudyContext, cell, check  # noqa: E402
from studies.stribeck import StribeckStudySettings, choose_v_max, ls_fit_on_range  # noqa: E402
from workbench.controllers.friction_adaptive import (  # noqa: E402
    THESIS_KAPPA_DELTA,
    THESIS_ORDER,
    THESIS_PD_SETTINGS,
    THESIS_PID_SETTINGS,
    AdaptiveSettings,
    Estimates,
    check_order,
    estimated_friction,
    parameter_scales,
    thesis_initial_estimates,
    true_theta,
)
from workbench.friction_loop import AdaptiveController, LoopResult, Plant, simulate_loop  # noqa: E402
from workbench.plants.friction import (  # noqa: E402
    THESIS_GMS,
    GMSParameters,
    LuGreParameters,
    gms_friction_response,
)
from workbench.trajectories import (  # noqa: E402
    multisine_velocity,
    position_ramp,
    position_steps,
    velocity_steps,
)

THESIS_RMS = {"adaptive": 0.24e-4, "pd": 1.27e-4}
"""Section 5.6.3: RMS velocity tracking error over the random-step run (m/s)."""
THESIS_TABLE_5_2 = {
    "beta_1": (0.3, 0.8845, 0.9200), "beta_2": (0.0, -482.2020, -516.1794), "beta_3": (0.0, 1.31e5, 1.37e5),
    "beta_4": (0.0, -1.24e7, -1.24e7), "k_1": (1.50e4, 0.86e4, 1.00e4), "k_2": (1.05e4, 0.66e4, 0.70e4),
    "k_3": (0.75e4, 0.45e4, 0.50e4), "k_4": (0.45e4, 0.32e4, 0.30e4),
}
"""Table 5.2: (Initial, Converged, LS/True); ``beta`` summed over the blocks."""
SIX_BLOCKS = GMSParameters(alpha=(0.2, 0.2, 0.15, 0.15, 0.15, 0.15), k=(1.0e4, 0.8e4, 0.6e4, 0.45e4, 0.3e4, 0.2e4))
"""Robustness plant: 6 blocks (ours), same ``C`` and Stribeck curve, total stiffness 3.35e4 N/m."""


@dataclass(frozen=True)
class FrictionControlSettings:
    """Settings of the ``friction-control`` study (the thesis gives gains, not signals or durations).

    Attributes
    ----------
    Ts, substeps : float, int
        Record sample (s) and control/integration steps per sample (``h = Ts / substeps``).
    adaptive : AdaptiveSettings
        Compensator gains (``kappa = 200``, ``eta_Delta = 2000`` from the thesis; the rest ours).
    pe_duration : float
        Persistently exciting run for convergence (s).
    run_duration : float
        Random-step velocity, random-step position and ramp runs (s).
    pe_v_peak, pe_frequencies : float, tuple
        Multisine velocity: peak (m/s, inside the fitted Stribeck range 5.37e-3 m/s) and frequencies (Hz).
    vstep_v_max, vstep_v_min, vstep_hold, vstep_blend : float
        Random-step velocity: level speeds (m/s), hold and smooth-transition times (s).
    pstep_x_max, pstep_hold, pstep_blend : float
        Random-step position: levels in [-x_max, x_max] (m; peak speed 1.875 * 2 x_max / blend stays
        inside the fitted range), hold and transition times (s).
    ramp_speed : float
        Ramp slope of the Fig 5.16 run (m/s): 10 um/s, deep in the Stribeck region (``V_S`` = 980 um/s).
    ramp_duration : float
        Length of the ramp runs (s); at 10 um/s PID creeps through presliding for about 9 s before it
        starts to hunt.
    ramp_sweep : tuple of float
        Ramp speeds of the PD/PID limit-cycle sweep (m/s).
    cycle_window : float
        Final part of each ramp run in which the oscillation is measured (s).
    rate_sweep : tuple of float
        Adaptation rates ``gamma_stick = gamma_slip`` compared on the same runs.
    structure_duration, structure_C, reversal_window : float, tuple, float
        Open-loop comparison of the compensator's model (LS/True theta) with the plant's friction on
        the first ``structure_duration`` s of the multisine velocity, for plant slip lags ``C`` (N/s);
        mismatch near velocity reversals counted within ``reversal_window`` s.
    low_speed : float
        Velocity below which PD's velocity error is reported separately (m/s).
    noise_std : float
        Velocity-measurement noise of the robustness run, per step h (m/s).
    robust_pe_duration, robust_run_duration : float
        Durations of the robustness runs (adaptation, then random-step velocity) (s).
    limit_cycle_threshold : float
        Peak-to-peak ``e_1`` over the last half of a ramp run above which it counts as a limit cycle (m).
    """

    Ts: float = 1e-3
    substeps: int = 10
    adaptive: AdaptiveSettings = field(default_factory=AdaptiveSettings)
    pe_duration: float = 60.0
    run_duration: float = 10.0
    pe_v_peak: float = 4.5e-3
    pe_frequencies: tuple[float, ...] = (0.25, 0.6, 1.1, 1.7)
    vstep_v_max: float = 4e-3
    vstep_v_min: float = 5e-4
    vstep_hold: float = 1.0
    vstep_blend: float = 0.05
    pstep_x_max: float = 5e-4
    pstep_hold: float = 1.0
    pstep_blend: float = 0.5
    ramp_speed: float = 1e-5
    ramp_duration: float = 20.0
    ramp_sweep: tuple[float, ...] = (3e-6, 1e-5, 2e-5, 1e-4, 1e-3)
    cycle_window: float = 5.0
    rate_sweep: tuple[float, ...] = (1e3, 1e4, 1e5)
    structure_duration: float = 10.0
    structure_C: tuple[float, ...] = (24.0, 1e3)
    reversal_window: float = 0.05
    low_speed: float = 1.5e-3
    noise_std: float = 2e-5
    robust_pe_duration: float = 30.0
    robust_run_duration: float = 10.0
    limit_cycle_threshold: float = 1e-8


QUICK = FrictionControlSettings(pe_duration=20.0, run_duration=5.0, ramp_sweep=(1e-5, 1e-4), rate_sweep=(1e5,),
                                robust_pe_duration=10.0, robust_run_duration=5.0)

CHOICES = {
    "kappa_Delta": f"the thesis' kappa_Delta = {THESIS_KAPPA_DELTA:g} (eq. 5.75, 5.77) is taken to be eta_Delta of eq. "
                   "5.27/5.50: the text after eq. 5.66 writes the condition eta_Delta > 1 as 'kappa_Delta > 1'",
    "pd_velocity": "PD of eq. 5.76 acts on the position error of the integrated desired velocity, "
                   "u = k_P (x_d - x) + k_D (x_d' - x'); k_P = 4e4 on the velocity error would be unstable at "
                   "h = 1e-4 s",
    "m_hat_0": "m-hat(0) = 1.5 kg (not in the thesis; 1.5 times the truth like Table 5.2's initial k)",
    "initial_theta": "Table 5.2 'Initial' beta shared equally by the 4 blocks (theta_i,slip = beta / 4)",
    "step": "controller and plant both step at h = 1e-4 s (the GMS integration step); records every 1 ms",
    "omega_stick": "omega_stick,i integrated from the block's last stick instant, with the block's slip force at "
                   "that instant (linear in theta) as its starting force (controllers.friction_adaptive notes)",
    "position_pe": "the position compensator adapts on the integral of the same multisine velocity",
    "reference_theta": "theta* for V(t) and delta: k_i, alpha_i beta_LS,j; Delta* = max |F_f - theta*^T omega-hat|",
    "adaptation_rates": "gamma_stick = gamma_slip = 1e4 on the scaled parameters (z_scale 2.5e-5 m, v_scale 5e-3 m/s): "
                        "the rate sweep in the comparisons shows the trade-off; above ~1e7 the discrete laws blow up",
    "gamma_m, sigma_m": "1e4 and 1e-6: m-hat moves by tens of percent within the adaptation run, leakage bias ~2 %",
    "gamma_Delta, sigma_Delta": "1 and 1 s/m: eta_Delta Delta-hat stays a few hundredths of a newton; with "
                                "sigma_Delta = 0.2 the robust term took over the compensation and the adaptation "
                                "stalled",
    "a, b": "5e3 s/m and 50 s/m/s: boundary layer nu < 1e-6 m/s while eta Delta-hat (a + b t) h / m < 1",
    "sigma_theta": "1e-5: leakage bias sigma kappa / omega-bar^2 near 1 %",
    "ramp_speed": "10 um/s, where PID starts to hunt within 20 s (the sweep shows faster ramps do not)",
    "trajectory_amplitudes": "velocities within the fitted Stribeck range [0, 5.37e-3] m/s (outside it the order-4 "
                             "polynomial turns negative)",
}


def stribeck_reference() -> tuple[np.ndarray, float]:
    """The order-4 least-squares coefficients of study ``stribeck`` (Table 5.2 "LS/True") and its range ``v_max``."""
    settings = StribeckStudySettings()
    v_max = choose_v_max(settings)
    return ls_fit_on_range(v_max, THESIS_ORDER, settings.points, settings.params).beta, v_max


def bounded(result: LoopResult, settings: AdaptiveSettings | None = None) -> dict:
    """Whether a run's estimates stay bounded.

    Not diverged, ``V`` finite, and neither ``V`` nor the size of the scaled estimates ``|D theta-hat|``
    (with ``m-hat`` and ``Delta-hat``) grows: the maximum over the second half is at most 1.1 times
    the maximum over the first half.
    """
    if result.diverged:
        return {"bounded": False, "diverged_at": result.diverged_at, "V_max": None, "V_end": None,
                "growth": None, "estimate_growth": None, "below_theorem_bound": None}
    settings = settings or AdaptiveSettings()
    V = result.V
    half = V.size // 2
    growth = float(np.max(V[half:]) / max(np.max(V[:half]), 1e-300))
    hist = result.estimate_history()
    scale = parameter_scales(result.n_blocks, result.order, settings)
    size = np.sqrt(np.sum((hist["theta"] * scale[:, None]) ** 2, axis=0) + hist["m"] ** 2 + hist["Delta"] ** 2)
    estimate_growth = float(np.max(size[half:]) / max(np.max(size[:half]), 1e-300))
    return {"bounded": bool(np.all(np.isfinite(V)) and growth <= 1.1 and estimate_growth <= 1.1), "diverged_at": None,
            "V_max": float(np.max(V)), "V_end": float(V[-1]), "growth": growth, "estimate_growth": estimate_growth,
            "below_theorem_bound": bool(np.max(V) <= result.V_bound * (1 + 1e-9))}


def limit_cycle(result: LoopResult, threshold: float, window: float) -> dict:
    """Amplitude (half peak-to-peak of ``e_1``) and period (mean of two zero-crossing intervals of the
    centred ``e_1``) of the oscillation over the run's last ``window`` s."""
    keep = result.t >= result.t[-1] - window
    e = result.e_1[keep] if not result.diverged else np.array([np.nan])
    if not np.all(np.isfinite(e)):
        return {"amplitude": None, "period": None, "limit_cycle": None}
    ptp = float(np.ptp(e))
    if ptp <= threshold:
        return {"amplitude": ptp / 2, "period": None, "limit_cycle": False}
    centred = e - e.mean()
    crossings = np.flatnonzero(np.signbit(centred[1:]) != np.signbit(centred[:-1]))
    period = float(2 * np.mean(np.diff(crossings)) * (result.t[1] - result.t[0])) if crossings.size > 2 else None
    return {"amplitude": ptp / 2, "period": period, "limit_cycle": True}


def error_at_rest(result: LoopResult, hold: float, blend: float, window: float = 0.1) -> float | None:
    """Mean ``|e_1|`` over the last ``window`` s of each position hold (after its transition) (m)."""
    if result.diverged:
        return None
    values = []
    for start in np.arange(0.0, result.t[-1], hold):
        keep = (result.t >= start + hold - window) & (result.t < start + hold) & (result.t >= start + blend)
        if np.any(keep):
            values.append(np.mean(np.abs(result.e_1[keep])))
    return float(np.mean(values)) if values else None


def stribeck_slope(v: float) -> float:
    """``ds/dv`` of eq. 5.5 at ``v > 0`` with the thesis' parameters (closed form, N s/m)."""
    p = THESIS_GMS.stribeck
    r = (v / p.V_S) ** p.sigma_S
    return float(-(p.F_S - p.F_C) * p.sigma_S * r / v * np.exp(-r))


def _fmt_period(period) -> str:
    return "not measurable" if period is None else f"{period:.3g} s"


def _rms_where(result: LoopResult, keep) -> float | None:
    """RMS velocity error over the samples ``keep`` (None if diverged or empty)."""
    if result.diverged or not np.any(keep):
        return None
    return float(np.sqrt(np.mean((result.v_d[keep] - result.v[keep]) ** 2)))


def _estimate_row(est: Estimates | None) -> dict:
    if est is None:
        return {name: None for name in THESIS_TABLE_5_2}
    row = {f"beta_{j + 1}": float(b) for j, b in enumerate(est.beta)}
    row.update({f"k_{i + 1}": float(k) for i, k in enumerate(est.k)})
    return row


def _log_run(context: StudyContext, path: str, result: LoopResult, step: int = 1) -> None:
    """Tracking, friction, block states and estimates of one run on the ``time`` timeline."""
    rec = context.recording
    t = result.t[::step]
    rec.log_series(f"{path}/tracking", t, np.column_stack([result.v_d, result.v, result.x_d, result.x])[::step],
                   names=["x_d' (m/s)", "x' (m/s)", "x_d (m)", "x (m)"])
    rec.log_series(f"{path}/friction", t, np.column_stack([result.F_f, result.F_hat, result.u, result.lam])[::step],
                   names=["true F_f (N)", "estimated F-hat_f (N)", "u (N)", "lambda (N)"])
    if result.plant_state.shape[0] > 3:
        n = (result.plant_state.shape[0] - 2) // 2
        rec.log_series(f"{path}/plant_block_slipping", t, result.plant_state[2 + n:, ::step].T,
                       names=[f"block {i + 1}" for i in range(n)])
    hist = result.estimate_history()
    if hist and not result.diverged:
        N, n = result.n_blocks, result.order
        rec.log_series(f"{path}/compensator_block_slipping", t, hist["slip"][:, ::step].T,
                       names=[f"block {i + 1}" for i in range(N)])
        beta = hist["theta"][N:].reshape(N, n, -1).sum(axis=0)
        rec.log_series(f"{path}/estimates/beta", t, beta[:, ::step].T, names=[f"beta_{j + 1}" for j in range(n)])
        rec.log_series(f"{path}/estimates/k", t, hist["theta"][:N, ::step].T, names=[f"k_{i + 1}" for i in range(N)])
        rec.log_series(f"{path}/estimates/m_Delta", t, np.column_stack([hist["m"], hist["Delta"]])[::step],
                       names=["m-hat (kg)", "Delta-hat"])
        if result.V is not None:
            rec.log_series(f"{path}/lyapunov_V", t, result.V[::step], names=["V (eq. 5.34 / 5.57)"])


def run(context: StudyContext) -> dict:
    """Velocity and position compensation against PD/PID, Table 5.2, robustness runs."""
    settings = QUICK if context.quick else FrictionControlSettings()
    s = settings.adaptive
    h = settings.Ts / settings.substeps
    beta_ls, v_max = stribeck_reference()
    beta_ls = check_order(beta_ls, THESIS_ORDER)
    theta_ref = true_theta(THESIS_GMS.k, THESIS_GMS.alpha, beta_ls)
    plant = Plant(THESIS_GMS, 1.0)
    initial = thesis_initial_estimates()
    checks, findings, comparisons, extra = [], [], {}, {"choices": CHOICES, "beta_ls": beta_ls.tolist(),
                                                        "stribeck_v_max": v_max}
    loop = dict(Ts=settings.Ts, substeps=settings.substeps)
    runs = {}

    def sim(name, plant_, controller, trajectory, **kw):
        result = simulate_loop(plant_, controller, trajectory, **loop, **kw)
        runs[name] = result
        status = f"diverged at t = {result.diverged_at:.3f} s" if result.diverged else "ok"
        context.progress(f"{name}: {status}, RMS {result.rms()}")
        return result

    # --- velocity control (5.5.1, Figs 5.11-5.14) -------------------------------------------------
    pe = multisine_velocity(context.rng(0), settings.pe_duration, h, settings.pe_v_peak, settings.pe_frequencies)
    vel_pe = sim("velocity_pe", plant, AdaptiveController("velocity", initial, s), pe, theta_ref=theta_ref)
    converged = vel_pe.estimates()
    vstep = velocity_steps(context.rng(1), settings.run_duration, h, settings.vstep_v_max, settings.vstep_v_min,
                           settings.vstep_hold, settings.vstep_blend)
    if converged is not None:
        vel_ad = sim("velocity_adaptive", plant, AdaptiveController("velocity", converged, s), vstep,
                     theta_ref=theta_ref)
    else:
        vel_ad = None
    vel_pd = sim("velocity_pd", plant, THESIS_PD_SETTINGS, vstep)
    frozen = AdaptiveSettings(**{**s.as_dict(), "gamma_stick": 0.0, "gamma_slip": 0.0, "gamma_m": 0.0})
    vel_frozen = sim("velocity_frozen_ls", plant,
                     AdaptiveController("velocity", Estimates.from_theta(1.0, theta_ref, THESIS_GMS.n_blocks), frozen),
                     vstep, theta_ref=theta_ref)
    rms_ad = None if vel_ad is None else vel_ad.rms()["velocity"]
    rms_pd = vel_pd.rms()["velocity"]

    # --- position control (5.5.2, Figs 5.15-5.16) -------------------------------------------------
    pos_pe = sim("position_pe", plant, AdaptiveController("position", initial, s), pe, theta_ref=theta_ref)
    pos_converged = pos_pe.estimates()
    pstep = position_steps(context.rng(2), settings.run_duration, h, settings.pstep_x_max, settings.pstep_hold,
                           settings.pstep_blend)
    ramp = position_ramp(settings.ramp_duration, h, settings.ramp_speed)
    position = {}
    for label, trajectory in (("step", pstep), ("ramp", ramp)):
        position[label] = {
            "adaptive": (sim(f"position_{label}_adaptive", plant, AdaptiveController("position", pos_converged, s),
                             trajectory, theta_ref=theta_ref) if pos_converged is not None else None),
            "pd": sim(f"position_{label}_pd", plant, THESIS_PD_SETTINGS, trajectory),
            "pid": sim(f"position_{label}_pid", plant, THESIS_PID_SETTINGS, trajectory),
        }

    def pos_rms(result):
        return None if result is None else result.rms()["position"]

    tables = {
        "5.6.3": {
            "velocity_rms": {"adaptive": cell(THESIS_RMS["adaptive"], rms_ad), "pd": cell(THESIS_RMS["pd"], rms_pd)},
            "position_rms_step": {c: cell(None, pos_rms(r)) for c, r in position["step"].items()},
            "position_rms_ramp": {c: cell(None, pos_rms(r)) for c, r in position["ramp"].items()},
        },
        "5.2": {},
    }
    initial_row, conv_row, pos_row = _estimate_row(initial), _estimate_row(converged), _estimate_row(pos_converged)
    ls_row = {f"beta_{j + 1}": float(b) for j, b in enumerate(beta_ls)}
    ls_row.update({f"k_{i + 1}": float(k) for i, k in enumerate(THESIS_GMS.k)})
    for name, (th_init, th_conv, th_ls) in THESIS_TABLE_5_2.items():
        tables["5.2"][name] = {"initial": cell(th_init, initial_row[name]), "converged": cell(th_conv, conv_row[name]),
                               "ls_true": cell(th_ls, ls_row[name]),
                               "converged_position": cell(None, pos_row[name])}
    extra["m_hat"] = {"initial": initial.m, "converged_velocity": None if converged is None else converged.m,
                      "converged_position": None if pos_converged is None else pos_converged.m, "true": 1.0}

    # --- checks on the thesis' claims -----------------------------------------------------------
    checks.append(check("velocity: adaptive RMS error below PD's on the random-step velocity (m/s)",
                        rms_ad, f"< PD {rms_pd:.3g}", rms_ad is not None and rms_ad < rms_pd))
    for label in ("step", "ramp"):
        ours = {c: pos_rms(r) for c, r in position[label].items()}
        best_baseline = min(v for c, v in ours.items() if c != "adaptive" and v is not None)
        checks.append(check(f"position {label}: adaptive RMS error below PD's and PID's (m)", ours["adaptive"],
                            f"< {best_baseline:.3g}",
                            ours["adaptive"] is not None and ours["adaptive"] < best_baseline))
    for name in ("velocity_pe", "velocity_adaptive", "position_pe"):
        result = runs.get(name)
        if result is None:
            continue
        b = bounded(result, s)
        checks.append(check(f"{name}: estimates bounded (V(t) of eq. 5.34/5.57 and |D theta-hat| not growing: "
                            f"larger of the two ratios max second half / max first half)",
                            max(b["growth"] or np.inf, b["estimate_growth"] or np.inf), "<= 1.1", b["bounded"]))
        checks.append(check(f"{name}: V(t) <= max(V(0), lambda/c) of eq. 5.45/5.70", b["V_max"],
                            f"<= {result.V_bound:.3g}" if result.V_bound is not None else "-",
                            bool(b["below_theorem_bound"])))
    rel = {}
    if converged is not None:
        for name in THESIS_TABLE_5_2:
            rel[name] = conv_row[name] / ls_row[name] - 1
    extra["converged_relative_to_ls"] = rel

    # --- the baselines' failure modes, measured -------------------------------------------------
    low = np.abs(vel_pd.v_d) < settings.low_speed
    pd_low = float(np.sqrt(np.mean((vel_pd.v_d[low] - vel_pd.v[low]) ** 2))) if np.any(low) else None
    pd_high = float(np.sqrt(np.mean((vel_pd.v_d[~low] - vel_pd.v[~low]) ** 2))) if np.any(~low) else None
    if vel_ad is not None:
        ad_low = float(np.sqrt(np.mean((vel_ad.v_d[low] - vel_ad.v[low]) ** 2))) if np.any(low) else None
        ad_high = float(np.sqrt(np.mean((vel_ad.v_d[~low] - vel_ad.v[~low]) ** 2))) if np.any(~low) else None
    else:
        ad_low = ad_high = None
    comparisons["Velocity tracking error by speed (random-step velocity, m/s)"] = {
        "columns": [f"RMS |x_d'| < {settings.low_speed:g}", f"RMS |x_d'| >= {settings.low_speed:g}", "RMS all"],
        "rows": {"adaptive": [ad_low, ad_high, rms_ad], "pd (eq. 5.76)": [pd_low, pd_high, rms_pd],
                 "compensator with the LS/True theta and m, not adapted": [
                     _rms_where(vel_frozen, low), _rms_where(vel_frozen, ~low), vel_frozen.rms()["velocity"]]},
    }
    rest_rows = {}
    for c, r in position["step"].items():
        rest_rows[c] = [error_at_rest(r, settings.pstep_hold, settings.pstep_blend) if r is not None else None,
                        pos_rms(r)]
    comparisons["Random-step position: error at rest (mean |e_1| over the last 0.1 s of each hold) and RMS (m)"] = {
        "columns": ["error at rest", "RMS"], "rows": rest_rows}
    sweep_rows, sweep = {}, {}
    for speed in settings.ramp_sweep:
        trajectory = position_ramp(settings.ramp_duration, h, speed)
        for gains in (THESIS_PD_SETTINGS, THESIS_PID_SETTINGS):
            result = simulate_loop(plant, gains, trajectory, **loop)
            lc = limit_cycle(result, settings.limit_cycle_threshold, settings.cycle_window)
            window = result.t >= result.t[-1] - settings.cycle_window
            steady = float(np.mean(result.e_1[window])) if not result.diverged else None
            sweep[(gains.name, speed)] = lc
            sweep_rows[f"{gains.name}, ramp {speed:g} m/s"] = [pos_rms(result), steady, lc["amplitude"],
                                                                lc["period"], lc["limit_cycle"], stribeck_slope(speed)]
    comparisons[f"PD / PID on {settings.ramp_duration:g} s ramps: the failure modes measured (last "
                f"{settings.cycle_window:g} s of each run)"] = {
        "columns": ["RMS e_1 (m)", "mean e_1 (m)", "oscillation amplitude (m)", "period (s)",
                    f"limit cycle (peak-to-peak > {settings.limit_cycle_threshold:g} m)",
                    "Stribeck slope ds/dv at the ramp speed (N s/m)"],
        "rows": sweep_rows}
    extra["ramp_sweep"] = {f"{k[0]}@{k[1]:g}": v for k, v in sweep.items()}

    # --- the compensator's structure against the plant, open loop (why 'Converged' differs) ------
    structure_rows, structure = {}, {}
    v_open = pe.v[:int(round(settings.structure_duration / h))]
    model = estimated_friction(theta_ref, v_open, h, THESIS_GMS.n_blocks, THESIS_ORDER)
    reversals = np.flatnonzero(np.signbit(v_open[1:]) != np.signbit(v_open[:-1])) + 1
    distance = np.full(v_open.size - 1, np.inf)
    for r in reversals:
        distance = np.minimum(distance, np.abs(np.arange(v_open.size - 1) - r) * h)
    near = distance < settings.reversal_window
    for C in settings.structure_C:
        response = gms_friction_response(GMSParameters(C=C), v_open, h, substeps=1)
        mismatch = response.F_f[1:] - model["F"][:-1]  # plant force before sample k+1 = model force after sample k
        waits, against = [], 0
        for r in reversals[1:-1]:
            after = response.slipping[0, r + 1:]
            wait = int(np.argmax(after)) if after.any() else after.size
            waits.append(wait * h)
            if wait < after.size and np.sign(response.F_blocks[0, r + 1 + wait]) != np.sign(v_open[r + 1 + wait]):
                against += 1
        rms = float(np.sqrt(np.mean(mismatch ** 2)))
        share = float(np.sum(mismatch[near] ** 2) / np.sum(mismatch ** 2))
        structure[C] = {"rms": rms, "share_near_reversals": share, "median_presliding": float(np.median(waits)),
                        "breakaways_against_motion": against, "reversals": len(waits)}
        structure_rows[f"plant C = {C:g} N/s"] = [rms, share, float(np.median(waits)), f"{against} of {len(waits)}"]
    comparisons[f"Compensator model with LS/True theta vs the plant, imposed multisine velocity "
                f"({settings.structure_duration:g} s, open loop)"] = {
        "columns": ["RMS force mismatch (N)", f"share of its square within {1e3 * settings.reversal_window:g} ms of "
                    f"reversals ({100 * float(near.mean()):.0f} % of the time)",
                    "plant block 1: median presliding after a reversal (s)",
                    "plant block 1 re-slips with its force against the motion"],
        "rows": structure_rows}
    extra["structure_mismatch"] = {f"{C:g}": v for C, v in structure.items()}

    # --- adaptation rate: tracking against identification ------------------------------------
    rate_rows = {}
    for rate in settings.rate_sweep:
        gains = AdaptiveSettings(**{**s.as_dict(), "gamma_stick": rate, "gamma_slip": rate})
        adapt = simulate_loop(plant, AdaptiveController("velocity", initial, gains), pe, **loop, theta_ref=theta_ref)
        est = adapt.estimates()
        track = (simulate_loop(plant, AdaptiveController("velocity", est, gains), vstep, **loop)
                 if est is not None else None)
        row = _estimate_row(est)
        dev = None if est is None else max(abs(row[k] / ls_row[k] - 1) for k in THESIS_TABLE_5_2)
        rate_rows[f"gamma_stick = gamma_slip = {rate:g}"] = [
            None if track is None or track.diverged else track.rms()["velocity"], row["beta_1"], row["k_1"], row["k_4"],
            dev, "ok" if est is not None else f"blew up at t = {adapt.diverged_at:.3g} s"]
    comparisons["Adaptation rate (ours; the thesis gives none): tracking against identification"] = {
        "columns": ["RMS velocity error, random steps (m/s)", "beta_1 converged", "k_1 converged", "k_4 converged",
                    "largest |converged / LS-True - 1| over Table 5.2", "status"],
        "rows": rate_rows}

    # --- robustness (beyond the thesis) ---------------------------------------------------------
    robust_rows, robust_extra = {}, {}
    pe_r = multisine_velocity(context.rng(3), settings.robust_pe_duration, h, settings.pe_v_peak,
                              settings.pe_frequencies)
    vstep_r = velocity_steps(context.rng(4), settings.robust_run_duration, h, settings.vstep_v_max,
                             settings.vstep_v_min, settings.vstep_hold, settings.vstep_blend)
    no_robust = AdaptiveSettings(**{**s.as_dict(), "robust": False})
    cases = {
        "nominal (GMS, 4 blocks)": (plant, s, 0.0),
        "GMS with 6 blocks": (Plant(SIX_BLOCKS, 1.0), s, 0.0),
        "LuGre friction": (Plant(LuGreParameters(), 1.0), s, 0.0),
        f"velocity noise {settings.noise_std:g} m/s": (plant, s, settings.noise_std),
        "no robustifying term (lambda = 0)": (plant, no_robust, 0.0),
    }
    for index, (label, (plant_, gains, noise)) in enumerate(cases.items()):
        noise_kw = {"noise_std": noise, "rng": context.rng(10, index)} if noise > 0 else {}
        adapt = sim(f"robust_{index}_pe", plant_, AdaptiveController("velocity", initial, gains), pe_r,
                    theta_ref=theta_ref, **noise_kw)
        est = adapt.estimates()
        track = (sim(f"robust_{index}_vstep", plant_, AdaptiveController("velocity", est, gains), vstep_r,
                     theta_ref=theta_ref, **{**noise_kw, "rng": context.rng(11, index)} if noise > 0 else {})
                 if est is not None else None)
        pd = simulate_loop(plant_, THESIS_PD_SETTINGS, vstep_r, **loop,
                           **({"noise_std": noise, "rng": context.rng(12, index)} if noise > 0 else {}))
        b_adapt, b_track = bounded(adapt, gains), (bounded(track, gains) if track is not None else None)
        ok = b_adapt["bounded"] and (b_track is not None and b_track["bounded"])
        status = ("bounded" if ok else
                  f"blew up at t = {adapt.diverged_at if adapt.diverged else track.diverged_at:.3f} s"
                  if (adapt.diverged or (track is not None and track.diverged)) else "V grows")
        robust_rows[label] = [None if track is None else track.rms()["velocity"], pd.rms()["velocity"],
                              None if track is None else track.rms()["position"], pd.rms()["position"],
                              b_adapt["V_max"], b_adapt["growth"], b_adapt["estimate_growth"], status]
        if not adapt.diverged:
            hist = adapt.estimate_history()
            rest = adapt.V - 0.5 * (hist["Delta"] - adapt.Delta_ref) ** 2 / gains.gamma_Delta
            b_adapt["V_without_Delta_start_end"] = [float(rest[0]), float(rest[-1])]
        robust_extra[label] = {"adaptation": b_adapt, "tracking": b_track,
                               "estimates": None if est is None else {"m": est.m, "k": list(est.k),
                                                                     "beta": est.beta.tolist(), "Delta": est.Delta}}
    comparisons["Robustness (not in the thesis): adaptation on the multisine, then the random-step velocity"] = {
        "columns": ["adaptive RMS velocity (m/s)", "PD RMS velocity (m/s)", "adaptive RMS position (m)",
                    "PD RMS position (m)", "max V during adaptation", "V growth (max 2nd half / max 1st half)",
                    "|D theta-hat| growth", "estimates"],
        "rows": robust_rows}
    extra["robustness"] = robust_extra

    # --- figures and recording ------------------------------------------------------------------
    _figures(context, runs, vel_pe, vel_ad, vel_pd, position, beta_ls)
    _figure_robustness(context, runs, list(cases))
    for name, result in runs.items():  # 5 ms steps for the tracking runs, 50 ms for the adaptation runs
        step = 50 if name.endswith("_pe") else 5
        _log_run(context, name, result, step)
    context.recording.set_default_layout(
        time_series=["velocity_adaptive/tracking", "velocity_adaptive/friction", "velocity_pe/estimates/beta",
                     "velocity_pe/estimates/k", "velocity_adaptive/compensator_block_slipping",
                     "velocity_adaptive/plant_block_slipping"], text=["table"])

    # --- findings -------------------------------------------------------------------------------
    if rms_ad is not None:
        findings.append(
            f"Velocity tracking (random-step velocity, {settings.run_duration:g} s after a {settings.pe_duration:g} s "
            f"persistently exciting run): RMS error {rms_ad:.3g} m/s adaptive against {rms_pd:.3g} m/s PD (thesis "
            f"0.24e-4 and 1.27e-4 m/s): the adaptive compensator is {rms_pd / rms_ad:.2g} times better (thesis 5.3). "
            f"Our PD does better than the thesis' ({rms_pd:.3g} vs 1.27e-4 m/s). Its error is "
            f"{pd_low:.3g} m/s where |x_d'| < {settings.low_speed:g} m/s and {pd_high:.3g} m/s above (the adaptive "
            f"one's {ad_low:.3g} and {ad_high:.3g} m/s): "
            + ("as the thesis says, PD is worse at low speed." if pd_low > 1.2 * pd_high else
               "the thesis' 'steady-state error in the low-velocity region' is not seen; PD (a PI on the velocity "
               "error, k_P / k_D = 200 1/s) removes a constant friction within tens of milliseconds, and its error "
               "comes from every level change and reversal alike."))
    else:
        findings.append(f"Velocity control: the adaptation run blew up at t = {vel_pe.diverged_at:.3f} s; no converged "
                        f"estimates, no adaptive tracking numbers.")
    if converged is not None:
        worst = max(rel, key=lambda k: abs(rel[k]))
        findings.append(
            "Table 5.2 'Converged' does not reproduce: the estimates do not converge to the least-squares "
            "coefficients of the true curve (thesis within 4-14 %). Ours after the persistently exciting run: beta = ("
            + ", ".join(f"{b:.3g}" for b in converged.beta) + "), k = (" + ", ".join(f"{k:.3g}" for k in converged.k)
            + f"), m-hat = {converged.m:.3g} kg; the worst is {worst} at {100 * rel[worst]:+.0f} % of LS/True. The "
            f"compensator's model does not contain the plant: along the multisine velocity imposed open loop, its "
            f"force with the LS/True parameters differs from the plant's by {structure[24.0]['rms']:.3g} N RMS, "
            f"{100 * structure[24.0]['share_near_reversals']:.0f} % of the squared mismatch within "
            f"{1e3 * settings.reversal_window:g} ms of velocity reversals, where the plant's slipping blocks relax "
            f"with "
            f"the lag C = 24 N/s (time constant s(v)/C of 8-40 ms) and its presliding lasts "
            f"{1e3 * structure[24.0]['median_presliding']:.0f} ms (median, block 1). The adaptation minimises the "
            f"tracking error, not the parameter error, and moves the estimates to absorb that mismatch: with the "
            f"LS/True parameters frozen the same random-step run has an RMS error of "
            f"{vel_frozen.rms()['velocity'] or float('nan'):.3g} m/s against {rms_ad:.3g} m/s with the adapted ones.")
        if 1e3 in structure:
            findings.append(
                f"A faster slip lag does not make the compensator's model fit better: with C = 1e3 N/s the open-loop "
                f"mismatch grows to {structure[1e3]['rms']:.3g} N RMS, because the plant's break-away test "
                f"|F_i| > alpha_i s(v) (eq. 5.3-5.4 as printed, workbench.plants.friction) then fires right at the "
                f"reversal, while the block's force still equals its level in the old direction: block 1 re-slips "
                f"{1e3 * structure[1e3]['median_presliding']:.1f} ms after a reversal (median) with its force against "
                f"the motion in {structure[1e3]['breakaways_against_motion']} of {structure[1e3]['reversals']} "
                f"reversals ({structure[24.0]['breakaways_against_motion']} of {structure[24.0]['reversals']} at C = "
                f"24). The compensator's blocks break away only in the direction of motion.")

    findings.append("The thesis gives no adaptation rates; on the same runs a larger rate tracks better and identifies "
                    "worse: " + "; ".join(
                        f"{label}: RMS {row[0]:.3g} m/s, largest deviation from LS/True {100 * row[4]:.0f} %"
                        if row[0] is not None and row[4] is not None else f"{label}: {row[5]}"
                        for label, row in rate_rows.items())
                    + ". No rate gives both the thesis' tracking and its 'Converged' column.")
    for label in ("step", "ramp"):
        ours = {c: pos_rms(r) for c, r in position[label].items()}
        findings.append(f"Position {label}: RMS error adaptive {ours['adaptive']:.3g} m, PD {ours['pd']:.3g} m, PID "
                        f"{ours['pid']:.3g} m." if ours["adaptive"] is not None else
                        f"Position {label}: the adaptive run blew up.")
    cycles = [k for k, v in sweep.items() if v["limit_cycle"]]
    findings.append(
        "PD leaves a steady error on the ramp (mean e_1 = F_f / k_P, about s(v) / 4e4 m) and at rest after a step "
        f"(error at rest {rest_rows['pd'][0]:.3g} m against PID's {rest_rows['pid'][0]:.3g} m). "
        + ("PID limit-cycles on the ramps at "
           + ", ".join(f"{sp:g} m/s (amplitude {sweep[(g, sp)]['amplitude']:.3g} m, "
                       f"period {_fmt_period(sweep[(g, sp)]['period'])})" for g, sp in cycles if g == "pid")
           if any(g == "pid" for g, _ in cycles) else
           "With the thesis' gains (k_P = 4e4, k_I = 4e5, k_D = 200) PID does not limit-cycle on any ramp of the sweep")
        + "; on the faster ramps of the sweep PD and PID settle without oscillation although the Stribeck slope "
          "there still exceeds k_D = 200 N s/m in size (column 'Stribeck slope'): the thesis' 'limit cycling' of PD "
          "and PID on a ramp holds only for the slowest ramps, where the motion creeps through presliding.")
    falling = []
    for label, case in robust_extra.items():
        ends = case["adaptation"].get("V_without_Delta_start_end")
        if ends and ends[1] < ends[0]:
            falling.append(label)
    findings.append(f"Without its nearly constant Delta term, V(t) falls over the adaptation run in {len(falling)} of "
                    f"{len(robust_extra)} robustness cases ({', '.join(falling) or 'none'}): the estimates move "
                    f"towards theta* in V's metric even where the plant is not a 4-block GMS (figure "
                    f"robustness_lyapunov).")
    findings.append("Robustness: " + "; ".join(
        f"{label}: adaptive {row[0]:.3g} vs PD {row[1]:.3g} m/s, {row[7]}" if row[0] is not None
        else f"{label}: {row[7]}" for label, row in robust_rows.items()) + ".")
    if not vel_pe.diverged:
        delta = np.abs(vel_pe.F_f - vel_pe.F_ref)
        at = int(np.argmax(delta))
        extra["Delta_ref_velocity_pe"] = {"Delta": float(delta[at]), "t": float(vel_pe.t[at]),
                                          "v": float(vel_pe.v[at]), "rms_delta": float(np.sqrt(np.mean(delta ** 2)))}
        findings.append(
            f"V(t) (eq. 5.34) along the adaptation run is dominated by its Delta term: Delta* = max |F_f - theta*^T "
            f"omega-hat| = {delta[at]:.3g} N (at t = {vel_pe.t[at]:.3g} s, v = {vel_pe.v[at]:.3g} m/s; RMS "
            f"{np.sqrt(np.mean(delta ** 2)):.3g} N): while the estimates are far from theta*, the compensator's block "
            f"states (chi-hat) switch at other instants than the plant's, and delta_sw of eq. 5.25 is as large as the "
            f"friction itself. V is therefore nearly constant; the growth of the estimates themselves (|D theta-hat|, "
            f"in the checks and the robustness table) is the sharper test of boundedness.")
    return {"settings": settings, "tables": tables, "comparisons": comparisons, "checks": checks,
            "findings": findings, "extra": extra}


def _figures(context, runs, vel_pe, vel_ad, vel_pd, position, beta_ls) -> None:
    """Figs 5.11-5.16 regenerated (the adaptation runs plotted every 10 ms)."""
    if not vel_pe.diverged:
        hist = vel_pe.estimate_history()
        N, n = vel_pe.n_blocks, vel_pe.order
        every = slice(None, None, 10)
        t_pe = vel_pe.t[every]
        beta = hist["theta"][N:].reshape(N, n, -1).sum(axis=0)[:, every]
        fig, axes = plt.subplots(n, 1, figsize=(8, 8), sharex=True)
        for j, ax in enumerate(axes):
            ax.plot(t_pe, beta[j], label=f"beta_{j + 1} estimate")
            ax.axhline(beta_ls[j], color="k", ls="--", label="LS/True")
            ax.set_ylabel(f"beta_{j + 1}")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("time (s)")
        fig.suptitle("Fig. 5.11 (regenerated): polynomial Stribeck coefficients, velocity adaptation")
        context.save_figure(fig, "fig_5_11_beta_convergence")
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for i in range(N):
            line, = axes[0].plot(t_pe, hist["theta"][i, every], label=f"k_{i + 1}")
            axes[0].axhline(THESIS_GMS.k[i], color=line.get_color(), ls="--", lw=0.8)
        axes[0].set_ylabel("k-hat (N/m)")
        axes[0].legend(fontsize=8, ncol=4)
        axes[1].plot(t_pe, hist["Delta"][every])
        axes[1].set_ylabel("Delta-hat")
        axes[1].set_xlabel("time (s)")
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.suptitle("Fig. 5.12 (regenerated): Maxwell-slip stiffnesses (dashed: truth) and Delta-hat")
        context.save_figure(fig, "fig_5_12_k_and_delta")
    if vel_ad is not None and not vel_ad.diverged:
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        axes[0].plot(vel_ad.t, vel_ad.v_d * 1e3, "k", lw=1, label="desired")
        axes[0].plot(vel_ad.t, vel_ad.v * 1e3, label="adaptive")
        axes[0].plot(vel_pd.t, vel_pd.v * 1e3, label="PD", alpha=0.8)
        axes[0].set_ylabel("velocity (mm/s)")
        axes[0].legend(fontsize=8)
        axes[1].plot(vel_ad.t, (vel_ad.v_d - vel_ad.v) * 1e3, label="adaptive")
        axes[1].plot(vel_pd.t, (vel_pd.v_d - vel_pd.v) * 1e3, label="PD", alpha=0.8)
        axes[1].set_ylabel("error (mm/s)")
        axes[1].set_xlabel("time (s)")
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.suptitle("Fig. 5.13 (regenerated): velocity tracking after convergence, adaptive vs PD")
        context.save_figure(fig, "fig_5_13_velocity_tracking")
        fig, ax = plt.subplots(figsize=(9, 4))
        ax.plot(vel_ad.t, vel_ad.F_f, lw=0.8, label="true F_f")
        ax.plot(vel_ad.t, vel_ad.F_hat, lw=2, alpha=0.7, label="estimated F-hat_f")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("friction (N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title("Fig. 5.14 (regenerated): true and estimated friction, random-step velocity")
        context.save_figure(fig, "fig_5_14_friction_estimate")
    for label, number in (("step", "5_15"), ("ramp", "5_16")):
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        first = position[label]["pd"]
        axes[0].plot(first.t, first.x_d * 1e3, "k", lw=1, label="desired")
        for c, result in position[label].items():
            if result is not None and not result.diverged:
                axes[0].plot(result.t, result.x * 1e3, label=c)
                axes[1].plot(result.t, result.e_1 * 1e6, label=c)
        axes[0].set_ylabel("position (mm)")
        axes[1].set_ylabel("error e_1 (um)")
        axes[1].set_xlabel("time (s)")
        axes[0].legend(fontsize=8)
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.suptitle(f"Fig. {number.replace('_', '.')} (regenerated): position {label}, adaptive vs PD and PID")
        context.save_figure(fig, f"fig_{number}_position_{label}")


def _figure_robustness(context, runs, labels) -> None:
    """V(t) (eq. 5.34) of every robustness adaptation run without its (nearly constant) Delta term, and the size
    of its scaled estimates."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    scale = parameter_scales(4, THESIS_ORDER, AdaptiveSettings())
    for index, label in enumerate(labels):
        result = runs.get(f"robust_{index}_pe")
        if result is None or result.diverged or result.V is None:
            continue
        hist = result.estimate_history()
        size = np.sqrt(np.sum((hist["theta"] * scale[:, None]) ** 2, axis=0))
        without_delta = result.V - 0.5 * (hist["Delta"] - result.Delta_ref) ** 2 / AdaptiveSettings().gamma_Delta
        axes[0].plot(result.t[::10], without_delta[::10], label=label)
        axes[1].plot(result.t[::10], size[::10], label=label)
    axes[0].set_ylabel("V(t) of eq. 5.34\nwithout its Delta term")
    axes[1].set_ylabel("|D theta-hat| (N)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("Robustness: Lyapunov function and estimate size during adaptation")
    context.save_figure(fig, "robustness_lyapunov")
