"""Study ``suspension-skyhook``: fully adaptive semi-active suspension (thesis 4.6-4.7; Table 4.2, Figs 4.14-4.19).

The quarter car of 4.2 (``Ms = 504.5`` kg ...) with the LuGre-type MR damper of 4.3 is driven by the 50 s
road of Fig 4.4 (:func:`workbench.road.thesis_road`: band-limited white road velocity, 0.05 m/s RMS, the
choice of the ``suspension`` rollout; errata item 12) under the five schemes of 4.7:

``low_damping`` / ``high_damping``
    0 V / 2.5 V fixed (:class:`~workbench.controllers.mr_inverse.PassiveVoltage`).
``skyhook_active``
    the adaptive skyhook for an ideal actuator (eq. 2.22-2.28, :class:`SkyhookActive`).
``skyhook_mr_forward`` / ``skyhook_mr_inverse``
    the adaptive skyhook with the auxiliary error chi (4.55-4.65, :class:`AdaptiveSkyhook`) giving ``F_A``
    to the adaptive inverse of the damper by forward modelling (4.73-4.80) or inverse modelling (4.87-4.99).

Every run is one compiled CasADi rollout (:func:`workbench.suspension.simulate_suspension`, 1 kHz). The
table reports, per road window, the RMS seat acceleration (Table 4.2: mean over several road seeds, with
the spread) and the RMS suspension (seat-tyre) deflection ``zs - zu`` (Fig 4.15; the thesis' numbers are
lost with the figure), the ISO 2631-1 one-hour limits, the W_k-weighted RMS the thesis does not compute
and which rankings the weighting changes, the convergence of the skyhook and suspension estimates
(Figs 4.16-4.17) and of the damper's forward model (Fig 4.18), ``F_A`` against ``F_MR`` (Fig 4.19),
the thesis' patterns as self-checks, the thesis' reference without relative damping (``beta = 0``) for the
active law with the modal analysis that explains why it fails, and robustness runs (Bouc-Wen damper in
place of the LuGre-type model the laws assume; sprung mass -30 % and +30 %).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import partial

import casadi as ca
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from studies._common import StudyContext, cell, check  # noqa: E402
from workbench.errors import InputError, require_positive  # noqa: E402
from workbench.controllers.mr_inverse import (ForwardModelInverse, ForwardModelSettings,  # noqa: E402
                                              InverseModelInverse, InverseModelSettings, PassiveVoltage)
from workbench.controllers.skyhook import (AdaptiveSkyhook, AdaptiveSkyhookSettings, ReferenceDynamics,  # noqa: E402
                                           SkyhookActive, SkyhookActiveSettings, true_parameters)
from workbench.iso2631 import ONE_HOUR_LIMITS, rms, wk_magnitude  # noqa: E402
from workbench.plants.mr_damper import THESIS_DAMPER, make_damper  # noqa: E402
from workbench.plants.quarter_car import QuarterCarParameters  # noqa: E402
from workbench.road import TABLE_WINDOWS, RoadSettings, thesis_road  # noqa: E402
from workbench.suspension import ConstantForce, one_sample_function, simulate_suspension  # noqa: E402

ROWS = ("low_damping", "high_damping", "skyhook_active", "skyhook_mr_forward", "skyhook_mr_inverse")
DAMPER_NAMES = ("lugre", "bingham", "bouc-wen", "modified-bouc-wen")
ADAPTIVE = ("skyhook_active", "skyhook_mr_forward", "skyhook_mr_inverse")
SEMI_ACTIVE = ("skyhook_mr_forward", "skyhook_mr_inverse")
THESIS_ACTIVE_ROW = "skyhook_active_beta0"
"""The active law with the thesis' reference (``beta = 0``), run beside the table rows."""
THESIS_TABLE_4_2 = {
    "low_damping": {"0-1": 0.2491, "0-1.5": 0.3746, "0-2.5": 0.3724, "0-3.5": 0.2702},
    "high_damping": {"0-1": 0.1322, "0-1.5": 0.3353, "0-2.5": 0.8875, "0-3.5": 1.0164},
    "skyhook_active": {"0-1": 0.0940, "0-1.5": 0.1434, "0-2.5": 0.1758, "0-3.5": 0.1546},
    "skyhook_mr_forward": {"0-1": 0.1744, "0-1.5": 0.2727, "0-2.5": 0.3197, "0-3.5": 0.2667},
    "skyhook_mr_inverse": {"0-1": 0.2241, "0-1.5": 0.3697, "0-2.5": 0.3841, "0-3.5": 0.2952},
}
"""Table 4.2: RMS seat acceleration (m/s^2) per road window."""
THESIS_ISO_LIMITS = {"0-1": 0.8000, "0-1.5": 0.6400, "0-2.5": 0.5120, "0-3.5": 0.4200}
"""Table 4.2's ISO 2631-1 one-hour column (m/s^2)."""
ADAPTATION_END = 10.0
"""End of the adaptation window (s): estimates are reported there and at the end of the record."""
WHEEL_HOP_BAND = (8.0, 15.0)
"""Band (Hz) around the thesis car's 10.4 Hz wheel hop in which the seat acceleration is measured."""


@dataclass(frozen=True)
class SkyhookStudySettings:
    """Settings of the study; the thesis gives no adaptation gains, road amplitude or reference numbers.

    Attributes
    ----------
    seeds : int
        Road realisations (means and spreads over them).
    road : RoadSettings
        Type and amplitude of the road (the ``suspension`` rollout's choice, recorded).
    active : SkyhookActiveSettings
        Active law of the ``skyhook_active`` row (relative damping ``beta = 0.4`` 1/s: module notes).
    active_thesis : SkyhookActiveSettings
        The same with the thesis' reference ``beta = 0`` (row ``skyhook_active_beta0``, not in the table).
    semi : AdaptiveSkyhookSettings
        The semi-active law of both MR rows (thesis reference, ``beta = 0``).
    forward, inverse : ForwardModelSettings, InverseModelSettings
        The damper laws (the ``damper`` helper's defaults).
    mass_factors : tuple of float
        Sprung-mass factors of the robustness runs (issue: +-30 %).
    robustness_damper : str
        Damper that replaces the LuGre-type model in a robustness run.
    robustness_seeds : int
        Road realisations of each robustness case.
    tolerance : float
        Relative tolerance of the per-cell comparison with Table 4.2 (issue: 30 %).
    convergence_tolerance : float
        Largest relative error of the Ms, Cs, Ks estimates at the end of the record for the convergence check.
    far_worse_factor : float
        "Far worse": high damping RMS above this multiple of low damping's.
    record_step : int
        Every ``record_step``-th sample is logged to the Rerun recording (5: 200 Hz).
    zoom : tuple of float
        Time span (s) of the F_A/F_MR plot of Fig 4.19.
    """

    seeds: int = 8
    road: RoadSettings = RoadSettings()
    active: SkyhookActiveSettings = SkyhookActiveSettings()
    active_thesis: SkyhookActiveSettings = SkyhookActiveSettings(reference=ReferenceDynamics(beta=0.0))
    semi: AdaptiveSkyhookSettings = AdaptiveSkyhookSettings()
    forward: ForwardModelSettings = field(default_factory=ForwardModelSettings)
    inverse: InverseModelSettings = field(default_factory=InverseModelSettings)
    mass_factors: tuple[float, ...] = (0.7, 1.3)
    robustness_damper: str = "bouc-wen"
    robustness_seeds: int = 2
    tolerance: float = 0.30
    convergence_tolerance: float = 0.10
    far_worse_factor: float = 1.5
    record_step: int = 5
    zoom: tuple[float, float] = (44.0, 46.0)

    def __post_init__(self):
        name = "SkyhookStudySettings"
        for key in ("seeds", "robustness_seeds", "record_step"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"{name}.{key} must be an integer >= 1, got {value!r}")
        for key, kind in (("road", RoadSettings), ("active", SkyhookActiveSettings),
                          ("active_thesis", SkyhookActiveSettings), ("semi", AdaptiveSkyhookSettings),
                          ("forward", ForwardModelSettings), ("inverse", InverseModelSettings)):
            if not isinstance(getattr(self, key), kind):
                raise InputError(f"{name}.{key} must be {kind.__name__}, got {type(getattr(self, key)).__name__}")
        for i, factor in enumerate(self.mass_factors):
            require_positive(f"{name}.mass_factors[{i}]", factor)
        if self.robustness_damper not in DAMPER_NAMES:
            raise InputError(f"{name}.robustness_damper must be one of {', '.join(DAMPER_NAMES)}, "
                             f"got {self.robustness_damper!r}")
        for key in ("tolerance", "convergence_tolerance", "far_worse_factor"):
            require_positive(f"{name}.{key}", getattr(self, key))
        start, stop = (float(v) for v in self.zoom)
        if not ADAPTATION_END <= start < stop <= self.road.duration:
            raise InputError(f"{name}.zoom must be an interval inside {ADAPTATION_END:g}-{self.road.duration:g} s, "
                             f"got {self.zoom!r}")


def _quick_settings() -> SkyhookStudySettings:
    return SkyhookStudySettings(seeds=2, robustness_seeds=1)


@dataclass
class _Run:
    """What the study keeps of one rollout."""

    row: str
    seed: int
    acc: dict
    deflection: dict
    tyre: dict
    weighted: dict
    whole: dict
    diverged: bool
    message: str
    estimates: dict
    wheel_hop: float
    above_road: float
    trajectories: dict | None = None


def _schemes(settings: SkyhookStudySettings, damper_name: str = "lugre", rows=ROWS) -> dict:
    """Row -> (force law, damper law, damper) for the given damper model."""
    damper = make_damper(damper_name)
    v_max = damper.v_max
    table = {
        "low_damping": (None, PassiveVoltage(0.0), damper),
        "high_damping": (None, PassiveVoltage(v_max), damper),
        "skyhook_active": (SkyhookActive(settings.active), None, None),
        THESIS_ACTIVE_ROW: (SkyhookActive(settings.active_thesis), None, None),
        "skyhook_mr_forward": (AdaptiveSkyhook(settings.semi), ForwardModelInverse(settings.forward), damper),
        "skyhook_mr_inverse": (AdaptiveSkyhook(settings.semi), InverseModelInverse(settings.inverse), damper),
    }
    return {row: table[row] for row in rows}


def _simulate(car, road, row, scheme, seed, keep: bool) -> _Run:
    force_law, damper_law, damper = scheme
    run = simulate_suspension(car, road, force_law or ConstantForce(0.0), damper_law, damper)
    slices = {w: road.window_slice(w) for w in TABLE_WINDOWS}
    estimates = {}
    if force_law is not None:
        estimates = force_law.estimates(run.force_law_states)
    if isinstance(damper_law, (ForwardModelInverse, InverseModelInverse)):
        estimates.update({f"damper_{k}": v for k, v in damper_law.estimates(run.damper_law_states).items()})
    acc = run.seat_acceleration
    trajectories = None
    if keep:
        trajectories = {"t": run.t, "acc": acc, "deflection": run.deflection, "force_desired": run.force_desired,
                        "force_applied": run.force_applied, "voltage": run.voltage, "zr_dot": road.zr_dot}
    return _Run(row=row, seed=seed,
                acc={w: rms(acc[s]) for w, s in slices.items()},
                deflection={w: rms(run.deflection[s]) for w, s in slices.items()},
                tyre={w: rms(run.tyre_deflection[s]) for w, s in slices.items()},
                weighted=run.weighted_window_rms(),
                whole={"acc": rms(acc), "deflection": rms(run.deflection)},
                diverged=bool(run.diverged), message=run.message, estimates=estimates,
                wheel_hop=_band_rms(acc[road.window_slice("0-3.5")], run.h, WHEEL_HOP_BAND),
                above_road=(_band_rms(acc[road.window_slice("0-3.5")], run.h, (3.5, 0.5 / run.h))
                            / max(rms(acc[road.window_slice("0-3.5")]), 1e-300)) ** 2,
                trajectories=trajectories)


def _band_rms(signal: np.ndarray, h: float, band: tuple[float, float]) -> float:
    """RMS of the part of ``signal`` in ``band`` (Hz), by Parseval on its FFT."""
    spectrum = np.fft.rfft(signal - signal.mean())
    f = np.fft.rfftfreq(signal.size, h)
    weights = np.full(f.size, 2.0)
    weights[0] = 1.0
    if signal.size % 2 == 0:
        weights[-1] = 1.0
    inside = (f >= band[0]) & (f <= band[1])
    return float(np.sqrt(np.sum(weights[inside] * np.abs(spectrum[inside]) ** 2)) / signal.size)


def _stats(values) -> dict:
    array = np.array([np.nan if v is None else v for v in values], dtype=float)
    finite = array[np.isfinite(array)]
    if finite.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(finite.mean()), "std": float(finite.std(ddof=1)) if finite.size > 1 else 0.0,
            "min": float(finite.min()), "max": float(finite.max()), "n": int(finite.size)}


def wheel_hop_damping(car: QuarterCarParameters, settings: SkyhookActiveSettings, Cs_hat: float,
                      h: float = 1e-3) -> dict:
    """Modes of the car under the active law frozen at ``(Ms, Cs_hat, Ks)`` (exact CasADi Jacobian of one sample).

    The one-sample closed-loop Function of the rollout is linearised at rest; at the origin the estimate
    rows decouple (``phi xi`` is quadratic), so the car + filter modes are the eigenvalues not at 1 (the
    frozen estimates) or 0 (the stored force and acceleration). ``s = log(lambda) / h``.

    Returns
    -------
    dict
        ``zeta`` and ``frequency`` (Hz) of the wheel-hop pair and of the body pair.
    """
    frozen = replace(settings, initial=(car.Ms, Cs_hat, car.Ks), sigma=0.0)
    step = one_sample_function(car, SkyhookActive(frozen), None, None, h)
    S = ca.SX.sym("S", step.size1_in(0))
    jac = ca.Function("closed_loop_jacobian", [S], [ca.jacobian(step(S, ca.SX.zeros(step.size1_in(1)))[0], S)])
    s0 = np.concatenate([np.zeros(4), SkyhookActive(frozen).initial_state(), [0.0, 0.0]])
    eig = np.linalg.eigvals(np.array(jac(s0)))
    eig = eig[(np.abs(eig) > 1e-6) & (np.abs(eig - 1.0) > 1e-9)]
    s = np.log(eig.astype(complex)) / h
    oscillatory = s[s.imag > 1e-6]
    wheel = oscillatory[np.argmax(np.abs(oscillatory))]
    body = oscillatory[np.argmin(np.abs(oscillatory))]
    return {"wheel_zeta": float(-wheel.real / abs(wheel)), "wheel_hz": float(abs(wheel) / (2 * np.pi)),
            "body_zeta": float(-body.real / abs(body)), "body_hz": float(abs(body) / (2 * np.pi))}


def _cs_margin(car, settings) -> float:
    """Smallest ``Cs_hat - Cs`` (N s/m) at which the frozen active law's wheel hop loses its damping (bisection)."""
    low, high = car.Cs, car.Cs + 2000.0
    if wheel_hop_damping(car, settings, high)["wheel_zeta"] > 0:
        return float("inf")
    for _ in range(40):
        mid = 0.5 * (low + high)
        if wheel_hop_damping(car, settings, mid)["wheel_zeta"] > 0:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high) - car.Cs


def _estimate_errors(run: _Run, car: QuarterCarParameters, h: float) -> dict:
    k_end_adapt = int(round(ADAPTATION_END / h)) - 1
    true = true_parameters(car.Ms, car.Cs, car.Ks)
    out = {}
    for name in ("Ms", "Cs", "Ks"):
        series = run.estimates[name]
        out[f"{name}@10s"] = float(series[k_end_adapt])
        out[f"{name}@50s"] = float(series[-1])
        out[f"{name} error@10s"] = float(series[k_end_adapt] / true[name] - 1)
        out[f"{name} error@50s"] = float(series[-1] / true[name] - 1)
    return out


def run(context: StudyContext) -> dict:
    """Table 4.2 over several roads, Figs 4.14-4.19, the W_k weighting, the thesis' patterns and robustness."""
    settings = _quick_settings() if context.quick else SkyhookStudySettings()
    car = QuarterCarParameters()
    h = settings.road.h
    rec = context.recording
    runs: dict[str, list[_Run]] = {row: [] for row in (*ROWS, THESIS_ACTIVE_ROW)}
    schemes = _schemes(settings, rows=(*ROWS, THESIS_ACTIVE_ROW))
    kept_road = None
    for seed in range(settings.seeds):
        road = thesis_road(context.rng(seed), settings.road)
        if seed == 0:
            kept_road = road
        context.progress(f"road {seed + 1}/{settings.seeds}: {len(schemes)} schemes")
        for row, scheme in schemes.items():
            runs[row].append(_simulate(car, road, row, scheme, seed, keep=seed == 0))

    # --- Table 4.2 and Fig 4.15 ----------------------------------------------------------------------------
    stats = {row: {w: _stats([r.acc[w] if not r.diverged else None for r in runs[row]]) for w in TABLE_WINDOWS}
             for row in runs}
    mean = {row: {w: stats[row][w]["mean"] for w in TABLE_WINDOWS} for row in runs}
    deflection = {row: {w: _stats([r.deflection[w] for r in runs[row] if not r.diverged])["mean"]
                        for w in TABLE_WINDOWS} for row in runs}
    weighted = {row: {w: _stats([r.weighted[w] for r in runs[row] if not r.diverged])["mean"] for w in TABLE_WINDOWS}
                for row in runs}
    tables = {
        "4.2": {row: {w: cell(THESIS_TABLE_4_2[row][w], mean[row][w]) for w in TABLE_WINDOWS} for row in ROWS},
        "Fig 4.15 (RMS seat-tyre deflection zs - zu, m)": {
            row: {w: cell(None, deflection[row][w]) for w in TABLE_WINDOWS} for row in ROWS},
    }
    comparisons = {}
    comparisons["Table 4.2 over road seeds: mean, sample std, min, max (m/s^2) and ours/thesis"] = {
        "columns": [f"{w} {q}" for w in TABLE_WINDOWS for q in ("mean", "std", "min", "max", "ours/thesis")],
        "rows": {row: [v for w in TABLE_WINDOWS for v in (
            stats[row][w]["mean"], stats[row][w]["std"], stats[row][w]["min"], stats[row][w]["max"],
            None if stats[row][w]["mean"] is None or row not in THESIS_TABLE_4_2
            else stats[row][w]["mean"] / THESIS_TABLE_4_2[row][w])] for row in runs}}
    comparisons["ISO 2631-1 one-hour limits (m/s^2): thesis' column and workbench.iso2631"] = {
        "columns": list(TABLE_WINDOWS),
        "rows": {"thesis Table 4.2": [THESIS_ISO_LIMITS[w] for w in TABLE_WINDOWS],
                 "workbench.iso2631.ONE_HOUR_LIMITS": [ONE_HOUR_LIMITS[w] for w in TABLE_WINDOWS]}}
    comparisons["W_k-weighted RMS seat acceleration (ISO 2631-1), mean over seeds (m/s^2)"] = {
        "columns": list(TABLE_WINDOWS), "rows": {row: [weighted[row][w] for w in TABLE_WINDOWS] for row in runs}}
    comparisons["RMS tyre deflection zu - zr, mean over seeds (m)"] = {
        "columns": list(TABLE_WINDOWS),
        "rows": {row: [_stats([r.tyre[w] for r in runs[row] if not r.diverged])["mean"] for w in TABLE_WINDOWS]
                 for row in runs}}
    comparisons["RMS over the whole 50 s record (Figs 4.14-4.15 'entire simulation'), mean over seeds"] = {
        "columns": ["seat acceleration (m/s^2)", "deflection zs - zu (m)"],
        "rows": {row: [_stats([r.whole["acc"] for r in runs[row] if not r.diverged])["mean"],
                       _stats([r.whole["deflection"] for r in runs[row] if not r.diverged])["mean"]] for row in runs}}

    checks, findings = [], []
    # --- the thesis' patterns ------------------------------------------------------------------------------
    _pattern_checks(mean, settings, checks, findings)
    within = [(row, w, mean[row][w] / THESIS_TABLE_4_2[row][w]) for row in ROWS for w in TABLE_WINDOWS
              if mean[row][w] is not None]
    inside = [x for x in within if abs(x[2] - 1) <= settings.tolerance]
    checks.append(check(f"Table 4.2 cells within +-{settings.tolerance:.0%} of the thesis (mean over seeds)",
                        len(inside), f"{len(ROWS) * len(TABLE_WINDOWS)} of {len(ROWS) * len(TABLE_WINDOWS)}",
                        len(inside) == len(ROWS) * len(TABLE_WINDOWS)))
    outside = [x for x in within if abs(x[2] - 1) > settings.tolerance]
    if outside:
        passive_ratios = [mean[r][w] / THESIS_TABLE_4_2[r][w] for r in ("low_damping", "high_damping")
                          for w in TABLE_WINDOWS]
        notes = []
        for row, w, ratio in outside:
            spread = stats[row][w]
            notes.append(f"{row} {w}: ours {mean[row][w]:.3f} (seeds {spread['min']:.3f}-{spread['max']:.3f}) vs "
                         f"{THESIS_TABLE_4_2[row][w]:.3f}, ratio {ratio:.2f}")
        high_low = [r_high.acc["0-1"] / r_low.acc["0-1"] for r_high, r_low in zip(runs["high_damping"], runs["low_damping"])]
        findings.append(
            f"Cells of Table 4.2 outside +-{settings.tolerance:.0%}: " + "; ".join(notes) + ". The passive rows depend "
            "only on the road, which the thesis does not specify (signal type, amplitude, spectrum per window), and "
            f"the damper: ours/thesis for the passive cells spans {min(passive_ratios):.2f}-{max(passive_ratios):.2f}. "
            f"In 0-1 Hz the thesis' high/low damping ratio is {THESIS_TABLE_4_2['high_damping']['0-1'] / THESIS_TABLE_4_2['low_damping']['0-1']:.2f}, "
            f"ours {min(high_low):.2f}-{max(high_low):.2f} over the roads: on our road high damping gains less "
            "below the body mode than on the thesis' road, whose content per window we cannot recover.")
    diverged = [f"{r.row} seed {r.seed}: {r.message}" for rs in runs.values() for r in rs if r.diverged]
    checks.append(check("adaptive table runs finished without divergence",
                        sum(r.diverged for row in ADAPTIVE for r in runs[row]), "0", not any(
                            r.diverged for row in ADAPTIVE for r in runs[row])))
    if diverged:
        findings.append("Diverged runs (left out of the means): " + "; ".join(diverged))

    # --- W_k weighting: rankings ---------------------------------------------------------------------------
    ranking_rows = {}
    changed = []
    for w in TABLE_WINDOWS:
        plain = sorted(ROWS, key=lambda r: np.inf if mean[r][w] is None else mean[r][w])
        wk = sorted(ROWS, key=lambda r: np.inf if weighted[r][w] is None else weighted[r][w])
        ranking_rows[w] = [" < ".join(plain), " < ".join(wk), plain != wk]
        if plain != wk:
            flips = [(a, b) for i, a in enumerate(plain) for b in plain[i + 1:] if wk.index(a) > wk.index(b)]
            changed.append(f"{w} Hz: " + ", ".join(
                f"{b} ({weighted[b][w]:.3f}) now below {a} ({weighted[a][w]:.3f}; unweighted {mean[a][w]:.3f} < "
                f"{mean[b][w]:.3f})" for a, b in flips))
    comparisons["Ranking of the schemes by RMS seat acceleration: unweighted vs W_k-weighted"] = {
        "columns": ["unweighted (best first)", "W_k-weighted (best first)", "changed"], "rows": ranking_rows}
    findings.append(
        ("The W_k weighting changes the ranking in " + "; ".join(changed) + ".") if changed else
        "The W_k weighting changes no ranking of the five schemes in any window.")
    ratio_wk = {row: np.nanmean([weighted[row][w] / mean[row][w] for w in TABLE_WINDOWS
                                 if weighted[row][w] and mean[row][w]]) for row in ROWS}
    share = {row: _stats([r.above_road for r in runs[row] if not r.diverged])["mean"] for row in ROWS}
    gains = dict(zip((0.5, 1.0, 2.0, 5.0, 10.4), wk_magnitude(np.array([0.5, 1.0, 2.0, 5.0, 10.4]))))
    findings.append("W_k-weighted / unweighted RMS, averaged over the windows: " + ", ".join(
        f"{row} {ratio_wk[row]:.2f}" for row in ROWS) + ". |W_k| is " + ", ".join(
        f"{g:.2f} at {f:g} Hz" for f, g in gains.items()) + ": the weighting discounts the body motion below 2 Hz, "
        "which the road drives, against content at 4-10 Hz, which the schemes themselves add. Share of the seat "
        "acceleration's mean square above the road's 3.5 Hz in the 0-3.5 Hz window: " + ", ".join(
            f"{row} {share[row]:.1%}" for row in ROWS) + ".")

    # --- estimates (Figs 4.16-4.18) --------------------------------------------------------------------------
    est_rows = {}
    for row in (*ADAPTIVE, THESIS_ACTIVE_ROW):
        errors = [_estimate_errors(r, car, h) for r in runs[row] if not r.diverged]
        if not errors:
            continue
        keys = list(errors[0])
        est_rows[row] = [float(np.mean([e[k] for e in errors])) for k in keys]
    est_columns = list(_estimate_errors(runs["skyhook_active"][0], car, h))
    est_rows["true"] = [v for name in ("Ms", "Cs", "Ks") for v in (getattr(car, name), getattr(car, name), 0.0, 0.0)]
    comparisons["Suspension estimates at the end of adaptation (10 s) and of the record (50 s), mean over seeds"] = {
        "columns": est_columns, "rows": est_rows}
    for row in ADAPTIVE:
        if row not in est_rows:
            continue
        worst = max(abs(est_rows[row][est_columns.index(f"{n} error@50s")]) for n in ("Ms", "Cs", "Ks"))
        checks.append(check(f"{row}: Ms, Cs, Ks estimates within {settings.convergence_tolerance:.0%} at 50 s "
                            "(largest relative error, mean over seeds)", worst,
                            f"< {settings.convergence_tolerance}", worst < settings.convergence_tolerance))
    forward_run = runs["skyhook_mr_forward"][0]
    damper_true = {name: getattr(THESIS_DAMPER, name) for name in THESIS_DAMPER.names()}
    fwd_est = {name: float(forward_run.estimates[f"damper_{name}"][-1]) for name in damper_true}
    comparisons["Fig 4.18: MR forward-model estimates at 50 s (seed 0) against the true damper"] = {
        "columns": list(damper_true), "rows": {"true": list(damper_true.values()), "estimate": list(fwd_est.values()),
                                               "estimate / true": [fwd_est[k] / v for k, v in damper_true.items()]}}
    discrepancy = {}
    for row in SEMI_ACTIVE:
        r0 = runs[row][0].trajectories
        k0 = int(round(ADAPTATION_END / h))
        err = r0["force_desired"][k0:] - r0["force_applied"][k0:]
        discrepancy[row] = [rms(r0["force_desired"][k0:]), rms(r0["force_applied"][k0:]), rms(err),
                            float(np.corrcoef(r0["force_desired"][k0:], r0["force_applied"][k0:])[0, 1]),
                            float(np.max(np.abs(runs[row][0].estimates["chi"])))]
    comparisons["Fig 4.19: F_A against F_MR after the adaptation window (seed 0)"] = {
        "columns": ["RMS F_A (N)", "RMS F_MR (N)", "RMS (F_A - F_MR) (N)", "correlation", "max |chi| (m/s)"],
        "rows": discrepancy}

    # --- the thesis' reference (beta = 0) for the ideal actuator ------------------------------------------------
    context.progress("modal analysis of the active law")
    modal = {"thesis beta = 0, Cs_hat = Cs": wheel_hop_damping(car, settings.active_thesis, car.Cs),
             f"ours beta = {settings.active.reference.beta:g}, Cs_hat = Cs": wheel_hop_damping(car, settings.active,
                                                                                              car.Cs)}
    margin_thesis = _cs_margin(car, settings.active_thesis)
    margin_ours = _cs_margin(car, settings.active)
    passive_zeta = car.Cs / (2 * np.sqrt((car.Ks + car.Kt) * car.Mu))
    comparisons["Active law, frozen at the true Ms, Ks: modes of the closed loop (CasADi Jacobian of one sample)"] = {
        "columns": ["wheel-hop zeta", "wheel-hop Hz", "body zeta", "body Hz", "Cs_hat - Cs at which the wheel hop "
                    "loses its damping (N s/m)"],
        "rows": {"thesis beta = 0": [*modal["thesis beta = 0, Cs_hat = Cs"].values(), margin_thesis],
                 f"ours beta = {settings.active.reference.beta:g}": [
                     *modal[f"ours beta = {settings.active.reference.beta:g}, Cs_hat = Cs"].values(), margin_ours]}}
    beta0 = runs[THESIS_ACTIVE_ROW]
    comparisons["Active law with the thesis' reference (beta = 0) per road seed"] = {
        "columns": [*(f"acc {w}" for w in TABLE_WINDOWS), "wheel-hop band RMS 0-3.5 (m/s^2)", "Cs_hat@50s",
                    "diverged"],
        "rows": {f"seed {r.seed} beta=0": [*(r.acc[w] for w in TABLE_WINDOWS), r.wheel_hop,
                                           float(r.estimates["Cs"][-1]), r.diverged] for r in beta0}
        | {f"seed {r.seed} beta={settings.active.reference.beta:g}": [
            *(r.acc[w] for w in TABLE_WINDOWS), r.wheel_hop, float(r.estimates["Cs"][-1]), r.diverged]
           for r in runs["skyhook_active"]}}
    ringing_limit = 3 * max(x.wheel_hop for x in runs["skyhook_active"])
    bad_seeds = [r for r in beta0 if r.diverged or r.wheel_hop > ringing_limit]
    cs_beta0 = [float(r.estimates["Cs"][-1]) for r in beta0 if not r.diverged]
    calm = [r for r in beta0 if r not in bad_seeds]
    calm_active = [a for a in runs["skyhook_active"] if a.seed in {r.seed for r in calm}]
    findings.append(
        f"The thesis' active skyhook (2.25, beta = 0) cancels all of the suspension damping (-Cs_hat x'); with an "
        f"ideal actuator the wheel hop ({modal['thesis beta = 0, Cs_hat = Cs']['wheel_hz']:.1f} Hz) is then left with "
        f"a damping ratio of {modal['thesis beta = 0, Cs_hat = Cs']['wheel_zeta']:.4f} (passive car: "
        f"{passive_zeta:.3f}) and loses it entirely once Cs_hat exceeds Cs by {margin_thesis:.2g} N s/m (the sampled "
        f"closed loop, linearised exactly). Theorem 2.2 bounds xi and the estimates, not the wheel. On "
        f"{len(bad_seeds)} of {len(beta0)} roads here the beta = 0 law rang at the wheel hop (8-15 Hz seat "
        f"acceleration in 0-3.5 Hz above {ringing_limit:.3f} m/s^2, three times the worst beta = "
        f"{settings.active.reference.beta:g} run{': ' + ', '.join(f'seed {r.seed} {r.wheel_hop:.3f}' for r in bad_seeds) if bad_seeds else ''}); "
        f"its Cs_hat ended at {', '.join(f'{c:.0f}' for c in cs_beta0)} N s/m. The table's active row uses "
        f"beta = {settings.active.reference.beta:g} 1/s (reference zs'' + 2 zeta omega zs' + beta x' + (omega^2 + "
        f"2 zeta omega beta) x = 0): wheel-hop zeta "
        f"{modal[f'ours beta = {settings.active.reference.beta:g}, Cs_hat = Cs']['wheel_zeta']:.3f}, margin "
        f"{margin_ours:.3g} N s/m. RMS seat acceleration of beta = {settings.active.reference.beta:g} against "
        "beta = 0, seed means: " + ", ".join(
            f"{w} {mean['skyhook_active'][w] / mean[THESIS_ACTIVE_ROW][w] - 1:+.0%}" for w in TABLE_WINDOWS
            if mean[THESIS_ACTIVE_ROW][w]) + (" over all roads; " + ", ".join(
            f"{w} {np.mean([a.acc[w] for a in calm_active]) / np.mean([b.acc[w] for b in calm]) - 1:+.0%}"
            for w in TABLE_WINDOWS) + " over the roads where beta = 0 did not ring (the price of keeping "
            "relative damping)" if calm else "") + ". The semi-active rows keep the thesis' beta = 0: the damper "
        "cannot inject energy.")

    # --- robustness -------------------------------------------------------------------------------------------
    robustness = _robustness(context, settings, checks, findings)
    comparisons["Robustness: RMS seat acceleration per window, mean over robustness roads (m/s^2)"] = robustness

    context.progress("recording and figures")
    _log_recording(rec, runs, kept_road, settings)
    _figures(context, runs, stats, deflection, mean, settings, car, h)
    findings.append(
        "Choices the thesis leaves open (all recorded in settings): road = band-limited white road velocity, "
        f"{settings.road.rms_velocity} m/s RMS over the record, same spectral level in every window; reference "
        f"omega = {settings.active.reference.omega} rad/s (the passive body mode), zeta = "
        f"{settings.active.reference.zeta}; kappa = {settings.active.kappa} N s/m (active) and {settings.semi.kappa} "
        "1/s (semi-active: same rate at the true Ms); Gamma from the regressor mean squares for averaged rates of "
        "2 1/s (active) and 4 and 2 1/s (semi-active theta_S1, theta_S2); sigma-modifications small enough to bias the estimates < 1 %; initial estimates (300 kg, 1000 N s/m, "
        "2e4 N/m); theta_S2 projected onto [1/5000, 1/50] 1/kg.")
    extra = {"thesis_table_4_2": THESIS_TABLE_4_2, "per_seed": {
        row: [{"seed": r.seed, "acc": r.acc, "deflection": r.deflection, "weighted": r.weighted,
               "diverged": r.diverged} for r in rs] for row, rs in runs.items()},
             "road": kept_road.description if kept_road is not None else {}, "modal": modal,
             "cs_margin": {"thesis_beta0": margin_thesis, "ours": margin_ours}}
    rec.set_default_layout(time_series=["suspension_skyhook/seat_acceleration", "suspension_skyhook/forces/forward",
                                        "suspension_skyhook/forces/inverse", "suspension_skyhook/estimates/Ms",
                                        "suspension_skyhook/estimates/Cs", "suspension_skyhook/estimates/Ks"],
                           text=["table"])
    return {"settings": settings, "tables": tables, "comparisons": comparisons, "checks": checks,
            "findings": findings, "extra": extra}


def _pattern_checks(mean, settings, checks, findings) -> None:
    """The patterns of 4.7 (and the issue's reproduction standard) on the seed means."""
    def value(row, w):
        v = mean[row][w]
        return np.inf if v is None else v

    for w in TABLE_WINDOWS:
        best = min(ROWS, key=lambda r: value(r, w))
        checks.append(check(f"{w} Hz: the active scheme is best", best, "skyhook_active", best == "skyhook_active"))
    ok = value("high_damping", "0-1") < value("low_damping", "0-1")
    checks.append(check("0-1 Hz: passive high beats passive low (RMS high / low)",
                        value("high_damping", "0-1") / value("low_damping", "0-1"), "< 1", ok))
    if not ok:
        findings.append(f"Passive high damping does not beat low damping in 0-1 Hz: "
                        f"{value('high_damping', '0-1'):.3f} vs {value('low_damping', '0-1'):.3f} m/s^2 (thesis 0.132 vs "
                        "0.249). Below the 0.8 Hz body mode both dampers barely matter; the thesis' larger gap needs a "
                        "road with more low-frequency content relative to its higher bands than ours.")
    for w in ("0-2.5", "0-3.5"):
        ratio = value("high_damping", w) / value("low_damping", w)
        checks.append(check(f"{w} Hz: passive high far worse than passive low (RMS high / low)", ratio,
                            f"> {settings.far_worse_factor}", ratio > settings.far_worse_factor))
    breaking = {w: [r for r in ROWS if value(r, w) > ONE_HOUR_LIMITS[w]] for w in TABLE_WINDOWS}
    expected = {"0-1": [], "0-1.5": [], "0-2.5": ["high_damping"], "0-3.5": ["high_damping"]}
    for w in TABLE_WINDOWS:
        checks.append(check(f"{w} Hz: schemes above the ISO 2631-1 one-hour limit {ONE_HOUR_LIMITS[w]}",
                            ", ".join(breaking[w]) or "none", ", ".join(expected[w]) or "none",
                            breaking[w] == expected[w]))
        if breaking[w] != expected[w]:
            findings.append(f"ISO limit in {w} Hz ({ONE_HOUR_LIMITS[w]} m/s^2) broken by "
                            f"{', '.join(breaking[w]) or 'no scheme'} (thesis: {', '.join(expected[w]) or 'none'}): "
                            + ", ".join(f"{r} {value(r, w):.3f}" for r in ROWS) + ".")
    for row in SEMI_ACTIVE:
        worse = [w for w in TABLE_WINDOWS if not value(row, w) < max(value("low_damping", w), value("high_damping", w))]
        checks.append(check(f"{row} beats the worse passive setting in every window (windows where not)",
                            ", ".join(worse) or "none", "none", not worse))


def _robustness(context, settings, checks, findings) -> dict:
    """Bouc-Wen damper in place of the LuGre-type model; sprung mass scaled (other car parameters nominal)."""
    cases = [(f"{settings.robustness_damper} damper", QuarterCarParameters(), settings.robustness_damper)]
    cases += [(f"Ms x{f:g}", QuarterCarParameters().scaled(Ms=f), "lugre") for f in settings.mass_factors]
    rows_out = {}
    for label, car, damper_name in cases:
        schemes = _schemes(settings, damper_name, ROWS)
        values = {row: [] for row in ROWS}
        errors = {row: [] for row in ADAPTIVE}
        diverged = []
        for seed in range(settings.robustness_seeds):
            road = thesis_road(context.rng(1000 + seed), settings.road)
            context.progress(f"robustness {label}, road {seed + 1}/{settings.robustness_seeds}")
            for row, scheme in schemes.items():
                if row == "skyhook_active" and damper_name != "lugre":
                    continue  # no damper in the active row: the damper case does not concern it
                result = _simulate(car, road, row, scheme, seed, keep=False)
                if result.diverged:
                    diverged.append(f"{row} seed {seed}: {result.message}")
                    continue
                values[row].append(result.acc)
                if row in ADAPTIVE:
                    errors[row].append(_estimate_errors(result, car, settings.road.h))
        means = {row: {w: _stats([v[w] for v in values[row]])["mean"] for w in TABLE_WINDOWS} for row in ROWS}
        for row in ROWS:
            if values[row]:
                est = [float(np.mean([e[f"{n} error@50s"] for e in errors[row]])) for n in ("Ms", "Cs", "Ks")] \
                    if row in ADAPTIVE else [None, None, None]
                rows_out[f"{label}: {row}"] = [means[row][w] for w in TABLE_WINDOWS] + est
        checks.append(check(f"robustness {label}: no run diverged", len(diverged), "0", not diverged))
        if diverged:
            findings.append(f"Robustness {label}: diverged runs: " + "; ".join(diverged))
        for row in SEMI_ACTIVE:
            if not values[row]:
                continue
            worse = [w for w in TABLE_WINDOWS if not means[row][w] < max(means["low_damping"][w], means["high_damping"][w])]
            checks.append(check(f"robustness {label}: {row} beats the worse passive setting in every window "
                                "(windows where not)", ", ".join(worse) or "none", "none", not worse))
        notes = []
        for row in (*SEMI_ACTIVE, "skyhook_active"):
            if not values[row]:
                continue
            behind = [f"{w} {means[row][w]:.3f} vs {min(means['low_damping'][w], means['high_damping'][w]):.3f}"
                      for w in TABLE_WINDOWS if means[row][w] >= min(means["low_damping"][w], means["high_damping"][w])]
            err = {n: float(np.mean([e[f"{n} error@50s"] for e in errors[row]])) for n in ("Ms", "Cs", "Ks")}
            notes.append(f"{row}: " + (f"behind the better passive setting in {'; '.join(behind)}" if behind else
                                       "ahead of both passive settings in every window")
                         + ", estimate errors at 50 s " + ", ".join(f"{n} {v:+.0%}" for n, v in err.items()))
        findings.append(f"Robustness, {label} (RMS seat acceleration, m/s^2): " + "; ".join(notes) + ".")
    return {"columns": [*(f"acc {w}" for w in TABLE_WINDOWS), "Ms error@50s", "Cs error@50s", "Ks error@50s"],
            "rows": rows_out}


def _log_recording(rec, runs, road, settings) -> None:
    """Seed-0 trajectories on the ``time`` timeline (every ``record_step``-th sample; a diverged run's
    non-finite samples become gaps)."""
    step = settings.record_step
    log = partial(_log_finite, rec)
    t = road.t[::step]
    log("suspension_skyhook/road/zr_dot", t, road.zr_dot[::step], names=["zr' (m/s)"])
    log("suspension_skyhook/seat_acceleration", t,
        np.column_stack([runs[row][0].trajectories["acc"][::step] for row in ROWS]),
        names=[f"{row} (m/s^2)" for row in ROWS])
    log("suspension_skyhook/deflection", t,
        np.column_stack([runs[row][0].trajectories["deflection"][::step] for row in ROWS]),
        names=[f"{row} (m)" for row in ROWS])
    for row, name in (("skyhook_mr_forward", "forward"), ("skyhook_mr_inverse", "inverse")):
        tr = runs[row][0].trajectories
        log(f"suspension_skyhook/forces/{name}", t,
            np.column_stack([tr["force_desired"][::step], tr["force_applied"][::step]]),
            names=["F_A (N)", "F_MR (N)"])
        log(f"suspension_skyhook/voltage/{name}", t, tr["voltage"][::step], names=["v (V)"])
        est = runs[row][0].estimates
        log(f"suspension_skyhook/theta/{name}", t,
            np.column_stack([est["theta_S1_1"][::step], est["theta_S1_2"][::step], est["theta_S2"][::step],
                             est["chi"][::step]]),
            names=["theta_S1_1 (1/s)", "theta_S1_2 (1/s^2)", "theta_S2 (1/kg)", "chi (m/s)"])
    for quantity in ("Ms", "Cs", "Ks"):
        log(f"suspension_skyhook/estimates/{quantity}", t,
            np.column_stack([runs[row][0].estimates[quantity][::step] for row in ADAPTIVE]),
            names=list(ADAPTIVE))


def _log_finite(rec, entity, t, values, names=None) -> None:
    """``rec.log_series`` with infinities (a diverged run) logged as gaps."""
    values = np.asarray(values, dtype=float)
    rec.log_series(entity, t, np.where(np.isfinite(values), values, np.nan), names=names)


def _figures(context, runs, stats, deflection, mean, settings, car, h) -> None:
    windows = list(TABLE_WINDOWS)
    x = np.arange(len(windows) + 1)
    labels = ["entire"] + windows
    width = 0.16
    colors = dict(zip(ROWS, ("tab:gray", "black", "tab:red", "tab:blue", "tab:green")))

    # Fig 4.14 and 4.15: bars per window, thesis markers, ISO limits, seed spread
    for name, key, thesis, ylabel in (("fig_4_14_rms_seat_acceleration", "acc", THESIS_TABLE_4_2, "RMS seat acceleration (m/s^2)"),
                                      ("fig_4_15_rms_deflection", "deflection", None, "RMS deflection zs - zu (m)")):
        fig, ax = plt.subplots(figsize=(9, 4.5))
        for i, row in enumerate(ROWS):
            good = [r for r in runs[row] if not r.diverged]
            whole = [r.whole[key] for r in good]
            per_window = [[getattr(r, key)[w] for r in good] for w in windows]
            values = [np.mean(whole) if whole else np.nan] + [np.mean(v) if v else np.nan for v in per_window]
            errs = [np.std(v, ddof=1) if len(v) > 1 else 0.0 for v in [whole, *per_window]]
            ax.bar(x + (i - 2) * width, values, width, yerr=errs, color=colors[row], label=row, capsize=2)
            if thesis is not None:
                ax.plot(x[1:] + (i - 2) * width, [thesis[row][w] for w in windows], "k_", markersize=10,
                        markeredgewidth=2, label="Table 4.2 (thesis)" if i == 0 else None)
        if thesis is not None:
            ax.plot(x[1:], [ONE_HOUR_LIMITS[w] for w in windows], "r--o", label="ISO 2631-1 1 h limit")
        ax.set_xticks(x, [f"{lab} Hz" if lab != "entire" else "0-50 s" for lab in labels])
        ax.set_ylabel(ylabel)
        ax.set_title(f"{name.split('_rms')[0].replace('fig_', 'Fig ').replace('_', '.')}: mean over "
                     f"{settings.seeds} roads (error bars: sample std over the roads"
                     + ("; dashes: Table 4.2)" if thesis is not None else ")"), fontsize=10)
        ax.legend(fontsize=7, ncol=2)
        context.save_figure(fig, name)

    # Figs 4.16 and 4.17: skyhook and suspension estimates (every 10th sample is plotted)
    t = runs["skyhook_active"][0].trajectories["t"][::10]
    true = true_parameters(car.Ms, car.Cs, car.Ks)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, key, unit in zip(axes, ("theta_S1_1", "theta_S1_2", "theta_S2"), ("Cs/Ms (1/s)", "Ks/Ms (1/s^2)", "1/Ms (1/kg)")):
        for row in SEMI_ACTIVE:
            ax.plot(t, runs[row][0].estimates[key][::10], color=colors[row], label=row)
        ax.axhline(true[key], color="k", ls="--", label="true")
        ax.set_ylabel(f"{key}\n{unit}", fontsize=8)
    axes[0].legend(fontsize=7)
    axes[0].set_title("Fig 4.16: skyhook parameter estimates (eq. 4.64-4.65, seed 0)")
    axes[-1].set_xlabel("t (s)")
    context.save_figure(fig, "fig_4_16_skyhook_estimates")
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, key, unit in zip(axes, ("Ms", "Cs", "Ks"), ("kg", "N s/m", "N/m")):
        for row in ADAPTIVE:
            ax.plot(t, runs[row][0].estimates[key][::10], color=colors[row], label=row)
        ax.axhline(true[key], color="k", ls="--", label="true")
        ax.set_ylabel(f"{key} ({unit})")
    axes[0].legend(fontsize=7)
    axes[0].set_title("Fig 4.17: suspension parameter estimates (seed 0)")
    axes[-1].set_xlabel("t (s)")
    context.save_figure(fig, "fig_4_17_suspension_estimates")

    # Fig 4.18: forward model of the damper
    est = runs["skyhook_mr_forward"][0].estimates
    names = THESIS_DAMPER.names()
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 9), sharex=True)
    for ax, name in zip(axes, names):
        ax.plot(t, est[f"damper_{name}"][::10], color="tab:blue")
        ax.axhline(getattr(THESIS_DAMPER, name), color="k", ls="--")
        ax.set_ylabel(name, fontsize=8)
    axes[0].set_title("Fig 4.18: MR forward-model estimates, skyhook + forward modelling (dashed: true)")
    axes[-1].set_xlabel("t (s)")
    context.save_figure(fig, "fig_4_18_mr_estimates")

    # Fig 4.19: F_A and F_MR
    lo, hi = (int(round(v / h)) for v in settings.zoom)
    t = runs["skyhook_active"][0].trajectories["t"]
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, row, color, tag in zip(axes, SEMI_ACTIVE, ("tab:blue", "tab:green"), ("(a)", "(b)")):
        tr = runs[row][0].trajectories
        ax.plot(t[lo:hi], tr["force_applied"][lo:hi], color=color, label="F_MR")
        ax.plot(t[lo:hi], tr["force_desired"][lo:hi], "r--", label="F_A")
        ax.set_ylabel("force (N)")
        ax.set_title(f"Fig 4.19 {tag}: {row}", fontsize=9)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")
    context.save_figure(fig, "fig_4_19_forces")
