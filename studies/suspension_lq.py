"""Study ``suspension-lq``: LQ-based semi-active MR suspension (thesis 4.4-4.5, Table 4.1, Figs 4.4-4.11).

Schemes (thesis 4.5, plus clipped-optimal 2.48), all on the same roads, one compiled 50 s rollout each
(:func:`workbench.suspension.simulate_suspension`, 1 kHz):

``low_damping``   0 V on the LuGre-type damper (eq. 4.5-4.6);
``high_damping``  2.5 V;
``lq_active``     robust LQ with dissipativity (4.15-4.20, :data:`workbench.controllers.lq.THESIS_LQ`) on an
                  ideal actuator;
``lq_mr_forward`` the same LQ force through the adaptive inverse by forward modelling (4.21-4.30, 4.73-4.80);
``lq_mr_inverse`` ... by inverse modelling (4.31-4.44, 4.87-4.99);
``clipped_optimal`` the same LQ force through clipped-optimal switching (2.48) - not in the thesis' table.

Reported per road window (0-1, 0-1.5, 0-2.5, 0-3.5 Hz; the first 10 s adapt): RMS seat acceleration
(Table 4.1, beside the thesis and the ISO 2631-1 one-hour limits), RMS suspension deflection ``zs - zu``
("seat-tire displacement", Fig 4.8: the thesis prints no numbers), and the W_k-weighted RMS acceleration
(ISO 2631-1, not in the thesis), each as the mean over several road seeds with the spread. Also: the
non-dissipative (``s = 0``) against the dissipative LQ (Figs 4.5-4.6), the forward model's parameter
convergence (Fig 4.9), ``F_A`` against ``F_MR`` (Figs 4.10-4.11) and robustness runs (Bouc-Wen damper in
place of the LuGre one the laws assume; sprung mass +-30 % with the LQ gain kept for the nominal car).

Also two sensitivity comparisons that justify choices: the same table on a road rescaled to one RMS per
window (``RoadSettings(level='window-rms')``), and a scan of the LQ weights ``q, r``.

Figures: ``fig_4_4_road``, ``fig_4_5_dissipativity_forces``, ``fig_4_6_dissipativity_rms``,
``fig_4_7_4_8_rms`` (Figs 4.7 and 4.8, with the entire record), ``fig_4_9_forward_convergence``,
``fig_4_10_4_11_fa_fmr`` (Figs 4.10 and 4.11), ``fig_wk_weighted_rms``. The recording holds the road, the seat
acceleration of every scheme, ``F_A``, ``F_MR`` and the voltage of the semi-active schemes and the forward-model
estimates on the ``time`` timeline (100 Hz), and table.md.

What the thesis does not give, and what is used (recorded in result.json): the road type and level
(band-limited white road velocity, RMS 0.05 m/s over the record, :mod:`workbench.road`), q, r, gamma of the
LQ (``q = 1e7``, ``r = 2``, ``gamma = 2 sqrt(r)``; ``s = [0, 0, 0, 4e3]``), the adaptation gains
(:mod:`workbench.controllers.mr_inverse` defaults), the number of road seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from studies._common import StudyContext, cell, check  # noqa: E402
from workbench.controllers.lq import NON_DISSIPATIVE_LQ, THESIS_LQ, RobustLQSettings, robust_lq_gain  # noqa: E402
from workbench.iso2631 import ONE_HOUR_LIMITS, rms, wk_magnitude  # noqa: E402
from workbench.plants.mr_damper import THESIS_DAMPER, make_damper  # noqa: E402
from workbench.plants.quarter_car import THESIS_CAR  # noqa: E402
from workbench.road import TABLE_WINDOWS, RoadSettings, thesis_road  # noqa: E402
from workbench.suspension import make_scheme, simulate_suspension  # noqa: E402

ROWS = {"low_damping": "passive-low", "high_damping": "passive-high", "lq_active": "lq",
        "lq_mr_forward": "lq-forward", "lq_mr_inverse": "lq-inverse", "clipped_optimal": "clipped"}
"""Table 4.1 rows (result.json keys) and the scheme each runs (``workbench simulate suspension --controller``)."""
THESIS_ROWS = ("low_damping", "high_damping", "lq_active", "lq_mr_forward", "lq_mr_inverse")
THESIS_TABLE_4_1 = {
    "low_damping": (0.2491, 0.3746, 0.3724, 0.2702),
    "high_damping": (0.1322, 0.3353, 0.8875, 1.0164),
    "lq_active": (0.1140, 0.1936, 0.2492, 0.2346),
    "lq_mr_forward": (0.1705, 0.2781, 0.3291, 0.2874),
    "lq_mr_inverse": (0.2221, 0.3493, 0.4385, 0.4001),
}
"""Table 4.1, RMS seat acceleration (m/s^2) per window 0-1, 0-1.5, 0-2.5, 0-3.5 Hz."""
TOLERANCE = 0.30
"""Reproduction standard of issue 6: each cell within +-30 % of the thesis."""
ENTIRE = "entire"
"""Key of the whole 50 s record (Figs 4.7-4.8 show it beside the windows)."""
LOG_EVERY = 10
"""Recorded time series are decimated to 100 Hz (every 10th sample) to keep recording.rrd small."""


@dataclass(frozen=True)
class SuspensionLQSettings:
    """Settings of the ``suspension-lq`` study.

    Attributes
    ----------
    seeds : int
        Road realisations; every cell is the mean over them (one 10 s realisation scatters 10-30 %).
    road : RoadSettings
        Road type and level (:mod:`workbench.road`).
    lq : RobustLQSettings
        Dissipative robust LQ of every LQ row.
    lq_non_dissipative : RobustLQSettings
        The same with ``s = 0`` (Figs 4.5-4.6).
    dissipativity_seeds : int
        Road seeds of the non-dissipative vs dissipative comparison.
    alternative_seeds : int
        Road seeds of the equal-RMS-road sensitivity table.
    robustness_seeds : int
        Road seeds of each robustness run (Bouc-Wen damper; sprung mass +-30 %).
    mass_factors : tuple of float
        Sprung-mass factors of the robustness runs.
    robustness_damper : str
        Damper of the model-mismatch run (``make_damper`` name).
    tolerance : float
        Per-cell tolerance of the reproduction check.
    alternative_road : RoadSettings
        Sensitivity run: the same white velocity rescaled to one RMS per window (0.0375 m/s, the round value
        that put the passive rows closest), the other reading of "a random signal ... with a frequency range".
    """

    seeds: int = 6
    road: RoadSettings = field(default_factory=RoadSettings)
    lq: RobustLQSettings = THESIS_LQ
    lq_non_dissipative: RobustLQSettings = NON_DISSIPATIVE_LQ
    dissipativity_seeds: int = 3
    alternative_seeds: int = 4
    robustness_seeds: int = 2
    mass_factors: tuple = (0.7, 1.3)
    robustness_damper: str = "bouc-wen"
    tolerance: float = TOLERANCE
    alternative_road: RoadSettings = field(default_factory=lambda: RoadSettings(level="window-rms", rms_velocity=0.0375))
    lq_scan: tuple = ((1e6, 32.0), (1e7, 2.0), (1e7, 8.0), (1e7, 32.0), (1e8, 2.0), (1e8, 8.0), (1e8, 32.0))
    lq_scan_seeds: int = 2


def _quick_settings() -> SuspensionLQSettings:
    return SuspensionLQSettings(seeds=2, dissipativity_seeds=1, alternative_seeds=1, robustness_seeds=1,
                                mass_factors=(1.3,), lq_scan=((1e7, 2.0),), lq_scan_seeds=1)


def damper_is_used(row: str) -> bool:
    """Whether the scheme of ``row`` drives the MR damper (every row but the ideal-actuator LQ)."""
    return row != "lq_active"


def _run_scheme(controller, road, car=THESIS_CAR, damper=None, lq=THESIS_LQ):
    scheme = make_scheme(controller, design_car=THESIS_CAR, damper=damper, lq_settings=lq)
    return simulate_suspension(car, road, scheme.force_law, scheme.damper_law, scheme.damper), scheme


def _stats(values: list[dict]) -> dict:
    """Mean, sample std, min and max over seeds per window of a list of ``{window: value}``."""
    windows = list(values[0])
    table = np.array([[v[w] for w in windows] for v in values])
    std = table.std(axis=0, ddof=1) if len(values) > 1 else np.zeros(len(windows))
    return {w: {"mean": float(table[:, i].mean()), "std": float(std[i]), "min": float(table[:, i].min()),
                "max": float(table[:, i].max()), "per_seed": table[:, i].tolist()} for i, w in enumerate(windows)}


def run(context: StudyContext) -> dict:
    """Run every scheme on ``seeds`` roads and build Table 4.1, the comparisons, checks and figures."""
    settings = _quick_settings() if context.quick else SuspensionLQSettings()
    rec = context.recording
    roads = [thesis_road(context.rng(0, seed), settings.road) for seed in range(settings.seeds)]
    acc, dfl, tyre, wk, diverged = ({r: [] for r in ROWS} for _ in range(5))
    first = {}
    for seed, road in enumerate(roads):
        for row, controller in ROWS.items():
            result, scheme = _run_scheme(controller, road, lq=settings.lq)
            acc[row].append({**result.window_rms("seat_acceleration"), ENTIRE: rms(result.seat_acceleration)})
            dfl[row].append({**result.window_rms("deflection"), ENTIRE: rms(result.deflection)})
            tyre[row].append(result.window_rms("tyre_deflection"))
            wk[row].append(result.weighted_window_rms())
            diverged[row].append(result.message if result.diverged else "")
            if seed == 0:
                first[row] = (result, scheme)
        context.progress(f"road seed {seed}: {len(ROWS)} schemes")
    acc_s, dfl_s, tyre_s, wk_s = ({r: _stats(v[r]) for r in ROWS} for v in (acc, dfl, tyre, wk))

    # sensitivity: the same table on the equal-RMS-per-window road
    alt_acc = {r: [] for r in THESIS_ROWS}
    for seed in range(settings.alternative_seeds):
        road = thesis_road(context.rng(0, seed), settings.alternative_road)
        for row in THESIS_ROWS:
            alt_acc[row].append(_run_scheme(ROWS[row], road, lq=settings.lq)[0].window_rms())
    alt_s = {r: _stats(alt_acc[r]) for r in THESIS_ROWS}
    context.progress("alternative road")

    # the q, r scan behind THESIS_LQ: LQ-active row against the thesis
    scan = {}
    for q, r in settings.lq_scan:
        lq = RobustLQSettings(q=q, r=r, s=settings.lq.s, gamma=2.0 * math.sqrt(r))
        values = [_run_scheme("lq", road, lq=lq)[0].window_rms() for road in roads[:settings.lq_scan_seeds]]
        row = np.array([np.mean([v[w] for v in values]) for w in TABLE_WINDOWS])
        scan[f"q={q:g}, r={r:g}"] = [*row, float(np.mean(np.abs(np.log(row / np.array(THESIS_TABLE_4_1["lq_active"])))))]
    context.progress("LQ weight scan")

    # non-dissipative vs dissipative LQ (Figs 4.5-4.6): the forward-model scheme and the active LQ
    dissipativity = {}
    for label, lq in (("non_dissipative", settings.lq_non_dissipative), ("dissipative", settings.lq)):
        per = {"lq_mr_forward": [], "lq_active": [], "mismatch": [], "force_rms": []}
        keep = None
        for road in roads[:settings.dissipativity_seeds]:
            fwd, _ = _run_scheme("lq-forward", road, lq=lq)
            act, _ = _run_scheme("lq", road, lq=lq)
            per["lq_mr_forward"].append(fwd.window_rms())
            per["lq_active"].append(act.window_rms())
            late = slice(int(10 / road.h), None)
            per["mismatch"].append(float(np.sqrt(np.mean((fwd.force_desired[late] - fwd.force_applied[late]) ** 2))
                                         / np.sqrt(np.mean(fwd.force_desired[late] ** 2))))
            per["force_rms"].append(float(np.sqrt(np.mean(act.force_desired[late] ** 2))))
            keep = keep or fwd
        dissipativity[label] = {"lq_mr_forward": _stats(per["lq_mr_forward"]), "lq_active": _stats(per["lq_active"]),
                                "relative_force_mismatch": float(np.mean(per["mismatch"])),
                                "active_force_rms": float(np.mean(per["force_rms"])), "run": keep,
                                "gain": robust_lq_gain(THESIS_CAR, lq).k.tolist()}
    context.progress("dissipativity comparison")

    # robustness: Bouc-Wen damper instead of LuGre; sprung mass +-30 % (LQ designed for the nominal car)
    robustness = {}
    bw = make_damper(settings.robustness_damper)
    cases = [(f"{settings.robustness_damper} damper", THESIS_CAR, bw)]
    cases += [(f"Ms x {f:g}", THESIS_CAR.scaled(Ms=f), None) for f in settings.mass_factors]
    for label, car, damper in cases:
        robustness[label] = {}
        for row in THESIS_ROWS:
            values, messages, volts = [], [], []
            for road in roads[:settings.robustness_seeds]:
                result, _ = _run_scheme(ROWS[row], road, car=car, damper=damper, lq=settings.lq)
                values.append(result.window_rms())
                messages.append(result.message if result.diverged else "")
                volts.append(float(np.nanmean(result.voltage[int(10 / road.h):])) if damper_is_used(row) else None)
            robustness[label][row] = {"stats": _stats(values), "diverged": [m for m in messages if m],
                                      "mean_voltage_after_10s": volts[0]}
    context.progress("robustness runs")

    # ---------------------------------------------------------------- tables
    tables = {"4.1": {row: {w: cell(THESIS_TABLE_4_1.get(row, (None,) * 4)[i], acc_s[row][w]["mean"])
                            for i, w in enumerate(TABLE_WINDOWS)} for row in ROWS},
              "Fig 4.8 (RMS deflection zs - zu, m)": {row: {w: cell(None, dfl_s[row][w]["mean"]) for w in TABLE_WINDOWS}
                                                      for row in ROWS}}
    comparisons = {
        "RMS seat acceleration, spread over road seeds (std, m/s^2)": {
            "columns": list(TABLE_WINDOWS), "rows": {r: [acc_s[r][w]["std"] for w in TABLE_WINDOWS] for r in ROWS}},
        "RMS over the entire 50 s record (Figs 4.7-4.8 'entire simulation')": {
            "columns": ["seat acceleration (m/s^2)", "deflection zs - zu (m)"],
            "rows": {r: [acc_s[r][ENTIRE]["mean"], dfl_s[r][ENTIRE]["mean"]] for r in ROWS}},
        "RMS tyre deflection zu - zr (m; the other reading of 'seat-tire displacement')": {
            "columns": list(TABLE_WINDOWS), "rows": {r: [tyre_s[r][w]["mean"] for w in TABLE_WINDOWS] for r in ROWS}},
        "RMS seat acceleration / thesis": {
            "columns": list(TABLE_WINDOWS),
            "rows": {r: [acc_s[r][w]["mean"] / THESIS_TABLE_4_1[r][i] for i, w in enumerate(TABLE_WINDOWS)]
                     for r in THESIS_ROWS}},
        "Sensitivity: RMS seat acceleration / thesis on the equal-RMS-per-window road (0.0375 m/s per window)": {
            "columns": list(TABLE_WINDOWS),
            "rows": {r: [alt_s[r][w]["mean"] / THESIS_TABLE_4_1[r][i] for i, w in enumerate(TABLE_WINDOWS)]
                     for r in THESIS_ROWS}},
        "LQ weight scan: LQ-active RMS seat acceleration (m/s^2) and its mean abs log(ours/thesis)": {
            "columns": [*TABLE_WINDOWS, "mean abs log(ours/thesis)"], "rows": scan},
        "ISO 2631-1 W_k-weighted RMS seat acceleration (m/s^2, not in the thesis)": {
            "columns": list(TABLE_WINDOWS), "rows": {r: [wk_s[r][w]["mean"] for w in TABLE_WINDOWS] for r in ROWS}},
        "ISO 2631-1 one-hour limits (m/s^2)": {"columns": list(TABLE_WINDOWS),
                                               "rows": {"limit": [ONE_HOUR_LIMITS[w] for w in TABLE_WINDOWS]}},
        "Dissipativity (Figs 4.5-4.6): RMS seat acceleration of LQ + MR forward": {
            "columns": [*TABLE_WINDOWS, "RMS(F_A - F_MR) / RMS(F_A)", "RMS F_A active (N)"],
            "rows": {label: [d["lq_mr_forward"][w]["mean"] for w in TABLE_WINDOWS]
                     + [d["relative_force_mismatch"], d["active_force_rms"]] for label, d in dissipativity.items()}},
        "Robustness: RMS seat acceleration (m/s^2, mean over robustness seeds)": {
            "columns": list(TABLE_WINDOWS),
            "rows": {f"{label}: {row}": [v["stats"][w]["mean"] for w in TABLE_WINDOWS]
                     for label, case in robustness.items() for row, v in case.items()}},
    }

    # ---------------------------------------------------------------- checks
    checks, findings = [], []
    mean = {r: np.array([acc_s[r][w]["mean"] for w in TABLE_WINDOWS]) for r in ROWS}
    for row in THESIS_ROWS:
        ratio = mean[row] / np.array(THESIS_TABLE_4_1[row])
        for i, w in enumerate(TABLE_WINDOWS):
            checks.append(check(f"Table 4.1 {row} {w} Hz within +-{settings.tolerance:.0%} of the thesis", ratio[i],
                                f"ours/thesis in [{1 - settings.tolerance:.2f}, {1 + settings.tolerance:.2f}]",
                                abs(ratio[i] - 1) <= settings.tolerance))
    semi = ("lq_mr_forward", "lq_mr_inverse")
    active_best = [bool(mean["lq_active"][i] <= min(mean[r][i] for r in THESIS_ROWS)) for i in range(4)]
    checks.append(check("LQ active best of the five thesis schemes in every window", sum(active_best),
                        "4 of 4 windows", all(active_best)))
    checks.append(check("passive high beats passive low in 0-1 Hz", mean["high_damping"][0] / mean["low_damping"][0],
                        "high / low < 1", mean["high_damping"][0] < mean["low_damping"][0]))
    far = mean["high_damping"][2:] / mean["low_damping"][2:]
    checks.append(check("passive high far worse than low in 0-2.5 and 0-3.5 Hz", float(far.min()),
                        "high / low > 1.5 in both", bool(np.all(far > 1.5))))
    limits = np.array([ONE_HOUR_LIMITS[w] for w in TABLE_WINDOWS])
    breakers = {r: [w for i, w in enumerate(TABLE_WINDOWS) if mean[r][i] > limits[i]] for r in ROWS}
    only_high = (breakers["high_damping"] == ["0-2.5", "0-3.5"]
                 and all(not breakers[r] for r in THESIS_ROWS if r != "high_damping"))
    checks.append(check("only passive high breaks the ISO 1-h limit, in 0-2.5 and 0-3.5 Hz (five thesis schemes)",
                        str({r: b for r, b in breakers.items() if b}), "{'high_damping': ['0-2.5', '0-3.5']}",
                        only_high))
    worse_passive = np.maximum(mean["low_damping"], mean["high_damping"])
    for row in semi:
        beats = mean[row] < worse_passive
        checks.append(check(f"{row} beats the worse passive setting in every window", int(beats.sum()),
                            "4 of 4 windows", bool(beats.all())))
    nd, dd = dissipativity["non_dissipative"], dissipativity["dissipative"]
    nd_acc = np.array([nd["lq_mr_forward"][w]["mean"] for w in TABLE_WINDOWS])
    dd_acc = np.array([dd["lq_mr_forward"][w]["mean"] for w in TABLE_WINDOWS])
    checks.append(check("dissipative LQ: F_MR follows F_A better (smaller RMS(F_A - F_MR)/RMS(F_A), Fig 4.5)",
                        dd["relative_force_mismatch"] / nd["relative_force_mismatch"], "dissipative / non-dissipative < 1",
                        dd["relative_force_mismatch"] < nd["relative_force_mismatch"]))
    checks.append(check("dissipative LQ: slightly higher RMS acceleration than non-dissipative (Fig 4.6, LQ + MR forward)",
                        float(np.mean(dd_acc / nd_acc)), "mean ratio over windows in (1, 1.2]",
                        1.0 < float(np.mean(dd_acc / nd_acc)) <= 1.2))
    checks.append(check("dissipative LQ less aggressive: smaller RMS F_A of the active LQ (thesis 4.5 text)",
                        dd["active_force_rms"] / nd["active_force_rms"], "dissipative / non-dissipative < 1",
                        dd["active_force_rms"] < nd["active_force_rms"]))
    # forward-model convergence (Fig 4.9)
    fwd_run, fwd_scheme = first["lq_mr_forward"]
    estimates = fwd_scheme.damper_law.estimates(fwd_run.damper_law_states)
    true = {name: getattr(THESIS_DAMPER, name) for name in ("sigma_0", "sigma_1", "sigma_2", "sigma_a", "sigma_b")}
    final = {name: float(np.mean(estimates[name][-int(5 / fwd_run.h):])) for name in true}
    rel = {name: final[name] / true[name] - 1 for name in true}
    for name in ("sigma_0", "sigma_a", "sigma_b"):
        checks.append(check(f"forward model: {name} estimate converges to within 25 % (mean of the last 5 s)",
                            rel[name], "|estimate/true - 1| <= 0.25", abs(rel[name]) <= 0.25))
    # F_A against F_MR (Figs 4.10-4.11)
    tracking = {}
    for row in semi + ("clipped_optimal",):
        r_ = first[row][0]
        late = slice(int(10 / r_.h), None)
        fa, fm = r_.force_desired[late], r_.force_applied[late]
        tracking[row] = {"correlation": float(np.corrcoef(fa, fm)[0, 1]),
                         "relative_rms_error": float(np.sqrt(np.mean((fa - fm) ** 2)) / np.sqrt(np.mean(fa ** 2))),
                         "share_dissipative_F_A": float(np.mean(fa * r_.xdot[late] > 0))}
    comparisons["F_A against F_MR after 10 s (seed 0, Figs 4.10-4.11)"] = {
        "columns": ["corr(F_A, F_MR)", "RMS(F_A - F_MR)/RMS(F_A)", "share of samples with F_A xdot > 0"],
        "rows": {r: [v["correlation"], v["relative_rms_error"], v["share_dissipative_F_A"]] for r, v in tracking.items()}}
    for row in semi:
        checks.append(check(f"{row}: F_MR follows F_A (correlation after 10 s, seed 0)", tracking[row]["correlation"],
                            "> 0.6", tracking[row]["correlation"] > 0.6))
    # robustness checks
    for label, case in robustness.items():
        for row in semi:
            div = case[row]["diverged"]
            m_row = np.array([case[row]["stats"][w]["mean"] for w in TABLE_WINDOWS])
            worse = np.maximum(*(np.array([case[p]["stats"][w]["mean"] for w in TABLE_WINDOWS])
                                 for p in ("low_damping", "high_damping")))
            ok = not div and bool(np.all(m_row < worse))
            checks.append(check(f"robustness {label}: {row} bounded and beats the worse passive setting",
                                "diverged" if div else int((m_row < worse).sum()), "no divergence, 4 of 4 windows", ok))
    volts = {label: {row: case[row]["mean_voltage_after_10s"] for row in semi} for label, case in robustness.items()}
    findings.append("Robustness (LQ gain kept for the nominal car, laws assuming the LuGre damper): mean voltage after "
                    "10 s of the semi-active schemes: " + "; ".join(
                        f"{label}: " + ", ".join(f"{r} {v:.2f} V" for r, v in vs.items()) for label, vs in volts.items())
                    + ". A mean near 0 V means the adaptive inverse stopped energising the damper, so the scheme "
                    "behaves as passive low damping; with the Bouc-Wen damper (Spencer's 3 kN device, far stiffer "
                    "at 2.5 V than the thesis' damper) passive high is unusable and 'beating the worse passive' "
                    "is a weak test there.")
    if any(any(d) for d in diverged.values()):
        findings.append("Diverged runs: " + "; ".join(f"{r}: {m}" for r, ms in diverged.items() for m in ms if m))

    # W_k ranking
    ranking_changes = []
    for w in TABLE_WINDOWS:
        plain = sorted(THESIS_ROWS, key=lambda r, w=w: acc_s[r][w]["mean"])
        weighted = sorted(THESIS_ROWS, key=lambda r, w=w: wk_s[r][w]["mean"])
        if plain != weighted:
            ranking_changes.append(f"{w} Hz: unweighted {' < '.join(plain)}; W_k-weighted {' < '.join(weighted)}")
    wk_ratio = {r: float(np.mean([wk_s[r][w]["mean"] / acc_s[r][w]["mean"] for w in TABLE_WINDOWS])) for r in ROWS}

    # ---------------------------------------------------------------- findings
    failed = [c for c in checks if not c["passed"]]
    ratio_all = {r: [round(acc_s[r][w]["mean"] / THESIS_TABLE_4_1[r][i], 2) for i, w in enumerate(TABLE_WINDOWS)]
                 for r in THESIS_ROWS}
    findings.append(f"Table 4.1 ours/thesis (mean of {settings.seeds} roads) per window 0-1, 0-1.5, 0-2.5, 0-3.5 Hz: "
                    + "; ".join(f"{r} {v}" for r, v in ratio_all.items()) + ".")
    spread = max(acc_s[r][w]["std"] / acc_s[r][w]["mean"] for r in ROWS for w in TABLE_WINDOWS)
    findings.append(f"Seed-to-seed spread of a cell (std/mean over {settings.seeds} roads) is up to {spread:.0%}: one "
                    "10 s window of a random road is a small sample, so a single thesis realisation can sit 20-30 % "
                    "from the mean.")
    low = [acc_s["low_damping"][w]["mean"] for w in TABLE_WINDOWS]
    findings.append("The road is band-limited white road *velocity* with one spectral level (RMS 0.05 m/s over the "
                    "record). With it the passive-low row rises with the bandwidth (ours "
                    + ", ".join(f"{v:.3f}" for v in low) + " m/s^2 for 0-1 ... 0-3.5 Hz), while the thesis' row peaks at "
                    "0-1.5 Hz and falls to 0.2702 at 0-3.5 Hz; a road of one spectral level cannot give that fall "
                    "(widening the band only adds power), so with the 0-1 Hz cells matched the 0-3.5 Hz cells of the "
                    "passive-low and LQ rows come out high. A band-limited white road *displacement* was also tried "
                    "and was further off (passive low at 0-1 Hz about half the thesis).")
    def within(stats, rows):
        return sum(abs(stats[r][w]["mean"] / THESIS_TABLE_4_1[r][i] - 1) <= settings.tolerance
                   for r in rows for i, w in enumerate(TABLE_WINDOWS))

    passive = ("low_damping", "high_damping")
    findings.append(f"Road sensitivity: on the default road (one spectral level) {within(acc_s, THESIS_ROWS)} of 20 "
                    f"cells are within +-{settings.tolerance:.0%} ({within(acc_s, passive)} of 8 passive cells); on the "
                    f"road rescaled to {settings.alternative_road.rms_velocity} m/s RMS in every window "
                    f"{within(alt_s, THESIS_ROWS)} of 20 ({within(alt_s, passive)} of 8 passive), and its passive-low "
                    "row is ("
                    + ", ".join(f"{alt_s['low_damping'][w]['mean']:.3f}" for w in TABLE_WINDOWS)
                    + ", rising then falling like the thesis' row, which one spectral level cannot give): the thesis' "
                    "passive-low shape is consistent with a road normalised per window, but neither road is closer "
                    "cell by cell, so the default stays the one the issue specifies; the equal-RMS road is in the "
                    "comparisons.")
    findings.append("Q = q I on x_p = [zs-zu, zu-zr, zs', zu'] weights metres and metres per second alike; with "
                    "it no q/r gives both the thesis' low-frequency LQ row (0.114 at 0-1 Hz) and its 0-3.5 Hz row "
                    "(0.2346): raising q/r lowers the first and raises the second (the tyre-deflection gain grows and "
                    "feeds the road through). The scan (comparisons) puts q/r from 5e6 to 1.25e7 about level; "
                    "q = 1e7, r = 2 (the smallest r that q r >= |s|^2 allows at q = 1e7) is used: "
                    + ", ".join(f"{k}: {v[-1]:.3f}" for k, v in scan.items()) + ".")
    findings.append(f"Dissipativity term: with s = [0, 0, 0, 4e3] the relative force mismatch of LQ + MR forward is "
                    f"{dd['relative_force_mismatch']:.3f} against {nd['relative_force_mismatch']:.3f} for s = 0, "
                    f"the RMS acceleration ratio (dissipative / non-dissipative) is {np.mean(dd_acc / nd_acc):.3f} and "
                    f"the active RMS force {dd['active_force_rms']:.0f} N against {nd['active_force_rms']:.0f} N: the term helps the "
                    "damper follow F_A and costs a little acceleration, as the thesis says, but it does not make the "
                    "active force smaller (the thesis' 'less aggressive'); s_2 > 0 raises the zu' gain of k = (P b + s) / r.")
    findings.append("Forward-model estimates at the end of the seed-0 run (mean of the last 5 s) over the truth: "
                    + ", ".join(f"{n} {final[n] / true[n]:.2f}" for n in true)
                    + f"; sigma_1 and sigma_2 enter 4.7 only as sigma_1 a_0 and sigma_1 + sigma_2, so they are not "
                    f"separately identifiable on this road: their sum is {final['sigma_1'] + final['sigma_2']:.0f} N s/m "
                    f"(true {true['sigma_1'] + true['sigma_2']:.0f}).")
    findings.append("W_k weighting (ISO 2631-1) scales the accelerations by about "
                    + ", ".join(f"{r} {wk_ratio[r]:.2f}" for r in ROWS) + "; "
                    + ("it changes the ranking of the five thesis schemes in: " + " | ".join(ranking_changes)
                       if ranking_changes else "it changes no ranking of the five thesis schemes in any window") + ".")
    if failed:
        findings.append(f"{len(failed)} of {len(checks)} checks fail: " + "; ".join(
            f"{c['name']} (measured {c['measured'] if not isinstance(c['measured'], float) else round(c['measured'], 3)})"
            for c in failed) + ". The per-cell misses are explained by the road (above) and the LQ weight "
            "structure (above); the thesis does not give its road, q, r or gamma.")

    # ---------------------------------------------------------------- recording and figures
    _log(rec, first, estimates, true, roads[0])
    context.progress("recording")
    _figures(context, roads[0], first, acc_s, dfl_s, wk_s, dissipativity, estimates, true)
    context.progress("figures")
    extra = {"acceleration": acc_s, "deflection": dfl_s, "tyre_deflection": tyre_s, "weighted_acceleration": wk_s,
             "acceleration_equal_rms_road": alt_s,
             "dissipativity": {k: {kk: vv for kk, vv in v.items() if kk != "run"} for k, v in dissipativity.items()},
             "robustness": robustness, "forward_final_estimates": final, "tracking": tracking,
             "iso_breaks": breakers, "wk_ranking_changes": ranking_changes,
             "lq_gain": robust_lq_gain(THESIS_CAR, settings.lq).k.tolist()}
    settings_out = {"study": settings, "choices": {
        "road": "band-limited white road velocity, same spectral level in every window, RMS 0.05 m/s over the 50 s "
                "(type and level not in the thesis; chosen so the passive rows come close)",
        "lq": "q = 1e7, r = 2, gamma = 2 sqrt(r), s = [0, 0, 0, 4e3] (thesis: s = [0, 4e3]; q, r, gamma not given; "
              "q r >= |s|^2 needed for (4.16))",
        "damper_laws": "workbench.controllers.mr_inverse defaults (forward: initial sigmas at half the truth)",
        "step": "h = 1 ms RK4 car + exact z step of the damper, as in workbench.suspension",
        "seeds": f"{settings.seeds} roads (mean and spread reported)"}}
    return {"settings": settings_out, "tables": tables, "comparisons": comparisons, "checks": checks,
            "findings": findings, "extra": extra}


def _log(rec, first, estimates, true, road) -> None:
    k = slice(None, None, LOG_EVERY)
    rec.log_series("suspension_lq/road", road.t[k], np.column_stack([road.zr[k], road.zr_dot[k]]), names=["zr", "zr_dot"])
    rec.log_series("suspension_lq/seat_acceleration", road.t[k],
                   np.column_stack([first[r][0].seat_acceleration[k] for r in ROWS]), names=list(ROWS))
    for row in ("lq_mr_forward", "lq_mr_inverse", "clipped_optimal"):
        run = first[row][0]
        rec.log_series(f"suspension_lq/forces/{row}", road.t[k],
                       np.column_stack([run.force_desired[k], run.force_applied[k], run.voltage[k]]),
                       names=["F_A", "F_MR", "voltage"])
    rec.log_series("suspension_lq/forward_estimates_over_truth", road.t[k],
                   np.column_stack([estimates[n][k] / true[n] for n in true]), names=list(true))
    rec.set_default_layout(time_series=["suspension_lq/road", "suspension_lq/seat_acceleration",
                                        "suspension_lq/forces/lq_mr_forward", "suspension_lq/forward_estimates_over_truth"],
                           text=["table"])


def _bars(ax, stats, rows, thesis=None, limits=None, scale=1.0, windows=TABLE_WINDOWS):
    """Grouped bars (mean, std error bars) per window; thesis values and ISO limits on the table windows."""
    width = 0.8 / len(rows)
    x = np.arange(len(windows))
    table = [i for i, w in enumerate(windows) if w in TABLE_WINDOWS]
    for j, row in enumerate(rows):
        m = np.array([stats[row][w]["mean"] for w in windows]) * scale
        s = np.array([stats[row][w]["std"] for w in windows]) * scale
        ax.bar(x + (j - (len(rows) - 1) / 2) * width, m, width, yerr=s, capsize=2, label=row)
        if thesis and row in thesis:
            ax.plot(x[table] + (j - (len(rows) - 1) / 2) * width, thesis[row], "k_", ms=12, mew=2)
    if limits is not None:
        ax.plot(x[table], limits, "r--", marker="o", label="ISO 2631-1, 1 h")
    ax.set_xticks(x, [w if w == ENTIRE else f"{w} Hz" for w in windows])
    ax.grid(alpha=0.3, axis="y")


def _figures(context, road, first, acc_s, dfl_s, wk_s, dissipativity, estimates, true) -> None:
    k = slice(None, None, 5)  # 200 Hz is plenty for the plots (the road is below 3.5 Hz)
    fig, (a, b) = plt.subplots(2, 1, sharex=True, figsize=(10, 5))
    a.plot(road.t[k], road.zr[k] * 1e3, lw=0.6)
    a.set_ylabel("x_r (mm)")
    a.set_title("Fig. 4.4 (regenerated): road displacement and velocity, seed 0")
    b.plot(road.t[k], road.zr_dot[k], lw=0.4)
    b.set_ylabel("x_r' (m/s)")
    b.set_xlabel("time (s)")
    for w in road.windows:
        for ax in (a, b):
            ax.axvline(w.start, color="k", lw=0.5, ls=":")
        b.text((w.start + w.stop) / 2, b.get_ylim()[1] * 0.85, f"0-{w.bandwidth:g} Hz", ha="center", fontsize=8)
    context.save_figure(fig, "fig_4_4_road")

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5))
    for col, label in enumerate(("non_dissipative", "dissipative")):
        run = dissipativity[label]["run"]
        seg = slice(int(40 / run.h), int(42 / run.h))
        axes[0, col].plot(run.t[seg], run.force_desired[seg], "r--", lw=1, label="F_A")
        axes[0, col].plot(run.t[seg], run.force_applied[seg], "b", lw=0.8, label="F_MR")
        axes[0, col].set_title(f"Fig. 4.5{'ab'[col]}: {label.replace('_', '-')} LQ + MR forward")
        axes[0, col].legend(fontsize=8)
        late = slice(int(10 / run.h), None, 10)
        axes[1, col].plot(run.force_desired[late], run.force_applied[late], ".", ms=1)
        lim = np.max(np.abs(run.force_desired[late]))
        axes[1, col].plot([-lim, lim], [-lim, lim], "k:", lw=0.8)
        axes[1, col].set_xlabel("F_A (N)")
        axes[1, col].set_ylabel("F_MR (N)")
        axes[1, col].set_title(f"Fig. 4.5{'cd'[col]}")
    context.save_figure(fig, "fig_4_5_dissipativity_forces")

    fig, ax = plt.subplots(figsize=(8, 4))
    stats = {f"{label} (LQ + MR forward)": d["lq_mr_forward"] for label, d in dissipativity.items()}
    stats.update({f"{label} (LQ active)": d["lq_active"] for label, d in dissipativity.items()})
    _bars(ax, stats, list(stats))
    ax.set_ylabel("RMS seat acceleration (m/s^2)")
    ax.set_title("Fig. 4.6 (regenerated): non-dissipative vs dissipative LQ")
    ax.legend(fontsize=7)
    context.save_figure(fig, "fig_4_6_dissipativity_rms")

    thesis = {r: list(v) for r, v in THESIS_TABLE_4_1.items()}
    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 8))
    _bars(a, acc_s, list(ROWS), thesis=thesis, limits=[ONE_HOUR_LIMITS[w] for w in TABLE_WINDOWS],
          windows=(ENTIRE, *TABLE_WINDOWS))
    a.set_ylabel("RMS seat acceleration (m/s^2)")
    a.set_title("Fig. 4.7 / Table 4.1 (regenerated): mean and std over roads; black: thesis")
    a.legend(fontsize=7, ncol=2)
    _bars(b, dfl_s, list(ROWS), scale=1e3, windows=(ENTIRE, *TABLE_WINDOWS))
    b.set_ylabel("RMS deflection zs - zu (mm)")
    b.set_title("Fig. 4.8 (regenerated): RMS seat-tyre (suspension) deflection")
    context.save_figure(fig, "fig_4_7_4_8_rms")

    run = first["lq_mr_forward"][0]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for n in true:
        ax.plot(run.t[::20], estimates[n][::20] / true[n], lw=1, label=n)
    ax.axhline(1.0, color="k", ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("estimate / true")
    ax.set_title("Fig. 4.9 (regenerated): MR parameter estimates, LQ with forward modelling")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    context.save_figure(fig, "fig_4_9_forward_convergence")

    fig, axes = plt.subplots(2, 2, figsize=(12, 7), gridspec_kw={"width_ratios": [1, 2.2]})
    for i, (row, colour) in enumerate((("lq_mr_forward", "b"), ("lq_mr_inverse", "g"))):
        r_ = first[row][0]
        late = slice(int(10 / r_.h), None, 10)
        axes[i, 0].plot(r_.force_desired[late], r_.force_applied[late], ".", ms=1, color=colour)
        lim = np.max(np.abs(r_.force_desired[late]))
        axes[i, 0].plot([-lim, lim], [-lim, lim], "k:", lw=0.8)
        axes[i, 0].set_xlabel("F_A (N)")
        axes[i, 0].set_ylabel("F_MR (N)")
        axes[i, 0].set_title(f"Fig. 4.10{'ab'[i]}: {row}")
        seg = slice(int(30 / r_.h), int(33 / r_.h))
        axes[i, 1].plot(r_.t[seg], r_.force_desired[seg], "r--", lw=1, label="F_A")
        axes[i, 1].plot(r_.t[seg], r_.force_applied[seg], colour, lw=0.8, label="F_MR")
        axes[i, 1].set_ylabel("force (N)")
        axes[i, 1].set_title(f"Fig. 4.11{'ab'[i]}: {row}")
        axes[i, 1].legend(fontsize=8)
    axes[-1, 1].set_xlabel("time (s)")
    context.save_figure(fig, "fig_4_10_4_11_fa_fmr")

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    f = np.logspace(-1, 2, 400)
    a.loglog(f, wk_magnitude(f))
    a.set_xlabel("frequency (Hz)")
    a.set_ylabel("|W_k|")
    a.set_title("ISO 2631-1 W_k")
    a.grid(alpha=0.3, which="both")
    _bars(b, wk_s, list(ROWS))
    b.set_ylabel("W_k-weighted RMS acceleration (m/s^2)")
    b.set_title("Weighted RMS (not in the thesis)")
    b.legend(fontsize=6)
    context.save_figure(fig, "fig_wk_weighted_rms")
