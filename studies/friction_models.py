"""Study ``friction-models``: which friction model has which property (thesis 2.3, Table 2.2, Fig 2.11).

The thesis marks each property of Table 2.2 'o' (the model has it) or '-' (it has not) without a test.
Here every mark is decided by a numerical experiment with a stated measure and threshold, for the
static model (eq. 2.62, same Stribeck curve, stiction by a Karnopp-style stuck/sliding switch when a
mass is driven), Dahl (eq. 2.63, :class:`DahlParameters` defaults), LuGre (eq. 2.68-2.69,
:class:`LuGreParameters` defaults) and GMS (the thesis set, eq. 5.73-5.74). The Bliman-Sorine and
Leuven columns are not reproduced (no implementation).

Experiments (``Ts = 1 ms``; velocity-driven unless "mass"; ``x_ba`` is a model's break-away
displacement: ``max alpha_i F_S / k_i`` (GMS), ``F_S / sigma_0`` (LuGre), ``F_C / sigma`` (Dahl);
``F_ba`` its break-away level: ``F_S``, Dahl ``F_C``):

Stribeck
    velocity staircase 20, 5, 1, 0.3, 0.1 ``V_S`` (no reversal), friction at the end of each level;
    measure ``F(0.1 V_S) - F(5 V_S)``; 'o' if ``> 0.05 (F_S - F_C)``.
Presliding
    displacement ``x = A sin(2 pi 1 Hz t)``, ``A = x_ba / 2``, last cycle; measures: loop area
    ``|oint F dx| / (F_max x_max)`` and the largest force jump between samples ``/ (2 F_max)``;
    'o' if area ``> 0.01`` and jump ``< 0.2`` (a spring-like hysteretic force; the static model's
    loop is Coulomb's rectangle, whose force jumps at each reversal).
Break-away (mass, ``m = 1`` kg)
    force ramped to ``1.25 F_ba`` in 0.4 s and in 0.04 s, held 0.1 s, then ``F_C``; measure the peak
    friction force; 'o' if the two peaks differ by more than ``0.02 F_ba``.
Friction lag
    ``v = V_S (2 + 1.5 sin(2 pi f t))``, f = 2.5, 7.5, 10 Hz (sliding, no reversal), last whole
    second(s); measure the friction-velocity loop area per cycle over its bounding box; 'o' if it
    exceeds 0.01 at 10 Hz and grows from 2.5 to 10 Hz.
Non-drifting (mass)
    force ``P w(t) (0.45 + 0.4 sin(2 pi 5 Hz t))`` with ``P`` the smaller peak friction of the two
    break-away ramps (below break-away, asymmetric; ``w`` a 0.2 s smooth start); measure the drift of the cycle-mean position per cycle over the second half,
    over ``x_ref = F_S / 2.5e4`` m; 'o' (non-drifting) if ``< 1e-3``.
Transition (non-local memory)
    displacement 0 -> ``X1`` -> ``0.2 X1`` -> ``X1`` (``X1 = 0.6 x_ba``) at constant speed; measure
    the return-point error ``|F(X1, 2nd visit) - F(X1, 1st)|`` over the internal loop's force
    range; 'o' if ``< 0.01`` (the internal loop closes: return-point memory / wiping-out).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from studies._common import StudyContext, cell, check  # noqa: E402
from workbench.plants.friction import (  # noqa: E402
    THESIS_GMS,
    THESIS_MASS,
    DahlParameters,
    GMSParameters,
    LuGreParameters,
    dahl_friction_response,
    gms_friction_response,
    lugre_friction_response,
    simulate_dahl_mass,
    simulate_gms_mass,
    simulate_lugre_mass,
)
from workbench.errors import InputError  # noqa: E402
from workbench.plants.stribeck import static_friction, stribeck_curve  # noqa: E402

MODELS = ("Static", "Dahl", "LuGre", "GMS")
PROPERTIES = ("Stribeck", "Presliding", "Break-away", "Friction lag", "Non-drifting", "Transition")
THESIS_TABLE_2_2 = {
    "Stribeck": {"Static": "o", "Dahl": "-", "LuGre": "o", "GMS": "o"},
    "Presliding": {"Static": "-", "Dahl": "o", "LuGre": "o", "GMS": "o"},
    "Break-away": {"Static": "-", "Dahl": "-", "LuGre": "o", "GMS": "o"},
    "Friction lag": {"Static": "-", "Dahl": "-", "LuGre": "o", "GMS": "o"},
    "Non-drifting": {"Static": "-", "Dahl": "-", "LuGre": "-", "GMS": "o"},
    "Transition": {"Static": "-", "Dahl": "-", "LuGre": "-", "GMS": "o"},
}
"""Table 2.2, columns Static, Dahl, LuGre, GMS (Bliman-Sorine and Leuven not reproduced)."""
LAG_FREQUENCIES = (2.5, 7.5, 10.0)
LOOP_FREQUENCIES = (2.5, 7.5)
STAIRCASE = (20.0, 5.0, 1.0, 0.3, 0.1)
"""Staircase levels in units of ``V_S``; the last level is held longest (LuGre's time constant at
``0.1 V_S`` is ``F_S / (sigma_0 0.1 V_S) = 0.4`` s)."""
STAIRCASE_SHARE = (0.075, 0.075, 0.1, 0.2, 0.55)


@dataclass(frozen=True)
class FrictionModelsSettings:
    """Settings of the ``friction-models`` study.

    Attributes
    ----------
    gms, lugre, dahl : parameter sets
        Thesis GMS set; LuGre and Dahl defaults of :mod:`workbench.plants.friction` (same stiffness
        ``2.5e4`` N/m and Stribeck curve as the GMS set).
    mass : float
        Mass of the force-driven experiments (kg), eq. 5.73.
    Ts : float
        Sampling interval of every record (s).
    velocity_duration : float
        Length of every velocity-driven record (s); one length, so one compiled rollout per model.
    mass_duration : float
        Length of every force-driven record (s).
    rk4_substeps_velocity, rk4_substeps_mass : int
        RK4 steps per sample of LuGre and Dahl (velocity-driven: ``h sigma_0 max|v| / F_C = 0.31``
        at 20 ``V_S``; mass: stable up to 0.89 m/s).
    thresholds : dict
        The threshold of every measure (see the module notes).
    """

    gms: GMSParameters = THESIS_GMS
    lugre: LuGreParameters = field(default_factory=LuGreParameters)
    dahl: DahlParameters = field(default_factory=DahlParameters)
    mass: float = THESIS_MASS
    Ts: float = 1e-3
    velocity_duration: float = 6.0
    mass_duration: float = 2.0
    rk4_substeps_velocity: int = 8
    rk4_substeps_mass: int = 40
    thresholds: dict = field(default_factory=lambda: {
        "Stribeck: F(0.1 V_S) - F(5 V_S) > x (F_S - F_C)": 0.05,
        "Presliding: loop area / (F_max x_max) >": 0.01,
        "Presliding: largest force jump / (2 F_max) <": 0.2,
        "Break-away: |peak(fast) - peak(slow)| / F_ba >": 0.02,
        "Friction lag: loop area / bounding box at 10 Hz >": 0.01,
        "Non-drifting: drift per cycle / x_ref <": 1e-3,
        "Transition: return-point error / loop force range <": 0.01,
    })


def _quick_settings() -> FrictionModelsSettings:
    return FrictionModelsSettings(velocity_duration=3.0, mass_duration=1.0)


# --- the four models behind one interface ----------------------------------------------------------


class _Models:
    """Velocity-driven and force-driven runs of the four models with one record length each."""

    def __init__(self, settings: FrictionModelsSettings):
        self.s = settings
        self.stribeck = settings.gms.stribeck
        self.n_v = int(round(settings.velocity_duration / settings.Ts))
        self.n_m = int(round(settings.mass_duration / settings.Ts))
        self.x_ba = {"Static": max(a * self.stribeck.F_S / k for a, k in zip(settings.gms.alpha, settings.gms.k)),
                     "Dahl": settings.dahl.F_C / settings.dahl.sigma,
                     "LuGre": self.stribeck.F_S / settings.lugre.sigma_0}
        self.x_ba["GMS"] = self.x_ba["Static"]
        self.F_ba = {"Static": self.stribeck.F_S, "Dahl": settings.dahl.F_C, "LuGre": self.stribeck.F_S,
                     "GMS": self.stribeck.F_S}
        self.F_C = {"Static": self.stribeck.F_C, "Dahl": settings.dahl.F_C, "LuGre": self.stribeck.F_C,
                    "GMS": self.stribeck.F_C}

    def friction(self, model: str, v: np.ndarray) -> np.ndarray:
        """Friction for an imposed velocity record of exactly ``n_v`` samples."""
        if v.size != self.n_v:
            raise InputError(f"v: expected {self.n_v} samples, got {v.size}")
        Ts = self.s.Ts
        if model == "Static":
            return static_friction(v, self.stribeck)
        if model == "Dahl":
            return dahl_friction_response(self.s.dahl, v, Ts, substeps=self.s.rk4_substeps_velocity).F_f
        if model == "LuGre":
            return lugre_friction_response(self.s.lugre, v, Ts, substeps=self.s.rk4_substeps_velocity).F_f
        return gms_friction_response(self.s.gms, v, Ts).F_f

    def mass(self, model: str, u: np.ndarray):
        """``(x, v, F_f)`` of the mass under force ``u`` (``n_m`` samples)."""
        if u.size != self.n_m:
            raise InputError(f"u: expected {self.n_m} samples, got {u.size}")
        Ts, m = self.s.Ts, self.s.mass
        if model == "Static":
            return _static_mass(u, Ts, m, self.stribeck)
        if model == "GMS":
            r = simulate_gms_mass(self.s.gms, m, u, Ts)
            return r.x, r.v, r.F_f
        sim = simulate_dahl_mass if model == "Dahl" else simulate_lugre_mass
        params = self.s.dahl if model == "Dahl" else self.s.lugre
        r = sim(params, m, u, Ts, substeps=self.s.rk4_substeps_mass)
        return r.x[0], r.y[0], r.y[1]


def _static_mass(u, Ts, m, stribeck, substeps=10):
    """Mass under the static model with stiction (stuck while ``|u| <= F_S``), symplectic Euler."""
    h = Ts / substeps
    x = v = 0.0
    xs, vs, fs = np.zeros(u.size), np.zeros(u.size), np.zeros(u.size)
    for k, uk in enumerate(u):
        xs[k], vs[k] = x, v
        for _ in range(substeps):
            if v == 0.0 and abs(uk) <= stribeck.F_S:
                f = uk
                break
            direction = np.sign(v) if v != 0.0 else np.sign(uk)
            f = direction * float(stribeck_curve(v if v != 0.0 else 0.0, stribeck))
            v_new = v + h * (uk - f) / m
            if v != 0.0 and v_new * v <= 0.0:   # velocity through zero: stick
                v_new = 0.0
            v = v_new
            x += h * v
        fs[k] = f
    return xs, vs, fs


# --- measures ----------------------------------------------------------------------------------------


def loop_area(a: np.ndarray, b: np.ndarray) -> float:
    """|Shoelace area| of the closed polygon ``(a_k, b_k)`` (m N for force-displacement)."""
    return 0.5 * abs(float(np.sum(a * np.roll(b, -1) - np.roll(a, -1) * b)))


def static_loop_area_closed_form(A: float, f: float, stribeck, n: int = 20001) -> float:
    """``oint F dx`` of the static model for ``x = A sin(2 pi f t)``: ``A int_0^{2pi} s(A w |cos|) |cos| dtheta``.

    The friction is ``sgn(v) s(|v|)``, so ``F dx = s(|v|) |v| dt``; a closed-form quadrature
    independent of the simulation (trapezoid on a fine grid).
    """
    theta = np.linspace(0.0, 2 * np.pi, n)
    c = np.abs(np.cos(theta))
    return float(A * np.trapezoid(stribeck_curve(A * 2 * np.pi * f * c, stribeck) * c, theta))


def run(context: StudyContext) -> dict:
    """Table 2.2 by experiment, Fig 2.11 (a)-(d) regenerated for the GMS with the other models beside."""
    settings = _quick_settings() if context.quick else FrictionModelsSettings()
    M = _Models(settings)
    st = M.stribeck
    Ts, n_v, n_m = settings.Ts, M.n_v, M.n_m
    t_v, t_m = np.arange(n_v) * Ts, np.arange(n_m) * Ts
    th = settings.thresholds
    rec = context.recording
    measures: dict[str, dict[str, float]] = {p: {} for p in PROPERTIES}
    ours: dict[str, dict[str, str]] = {p: {} for p in PROPERTIES}
    data: dict = {"staircase": {}, "presliding": {}, "breakaway": {}, "lag": {}, "loops": {}, "drift": {},
                  "memory": {}}
    checks, findings = [], []

    # --- Stribeck: velocity staircase -------------------------------------------------------------
    edges = np.round(np.cumsum((0.0,) + STAIRCASE_SHARE) * n_v).astype(int)
    edges[-1] = n_v
    v_stair = np.zeros(n_v)
    for level, a, b in zip(STAIRCASE, edges[:-1], edges[1:]):
        v_stair[a:b] = level * st.V_S
    steady = {}
    for model in MODELS:
        context.progress(f"Stribeck staircase: {model}")
        F = M.friction(model, v_stair)
        steady[model] = {level: float(F[b - 1]) for level, b in zip(STAIRCASE, edges[1:])}
        drop = steady[model][0.1] - steady[model][5.0]
        measures["Stribeck"][model] = drop
        ours["Stribeck"][model] = "o" if drop > th["Stribeck: F(0.1 V_S) - F(5 V_S) > x (F_S - F_C)"] * (
            st.F_S - st.F_C) else "-"
        data["staircase"][model] = F
    rec.log_series("friction_models/staircase", t_v, np.column_stack([v_stair] + [data["staircase"][m] for m in MODELS]),
                   names=["v (m/s)"] + [f"{m} F_f (N)" for m in MODELS])
    # levels >= V_S: LuGre's time constant s / (sigma_0 v) <= 43 ms, converged; at 0.3 and 0.1 V_S it is
    # 0.14 and 0.43 s and the level ends within about 2e-3 N of s(v) (reported in extra.steady_friction)
    lugre_err = max(abs(steady["LuGre"][lv] - float(static_friction(lv * st.V_S, st)) - settings.lugre.sigma_V * lv * st.V_S)
                    for lv in STAIRCASE if lv >= 1.0)
    checks.append(check("LuGre steady friction = s(v) sgn(v) + sigma_V v (eq. 2.70-2.71), levels >= V_S, largest error",
                        lugre_err, "< 1e-5 N", lugre_err < 1e-5))
    dahl_err = max(abs(steady["Dahl"][lv] - settings.dahl.F_C) for lv in STAIRCASE)
    checks.append(check("Dahl steady friction = F_C at every speed (no Stribeck), largest error", dahl_err,
                        "< 1e-6 N", dahl_err < 1e-6))

    # --- Presliding: small displacement oscillation ----------------------------------------------
    f_pre = 1.0
    last = slice(n_v - int(round(1 / (f_pre * Ts))), n_v)
    for model in MODELS:
        A = 0.5 * M.x_ba[model]
        v = A * 2 * np.pi * f_pre * np.cos(2 * np.pi * f_pre * (t_v + 0.5 * Ts))   # x(t_k) exact at samples
        F = M.friction(model, v)
        x = A * np.sin(2 * np.pi * f_pre * t_v)
        xl, Fl = x[last], F[last]
        F_max, x_max = float(np.max(np.abs(Fl))), float(np.max(np.abs(xl - xl.mean())))
        area = loop_area(xl, Fl) / (F_max * x_max)
        jump = float(np.max(np.abs(np.diff(Fl)))) / (2 * F_max)
        measures["Presliding"][model] = area
        measures.setdefault("Presliding jump", {})[model] = jump
        ours["Presliding"][model] = "o" if (area > th["Presliding: loop area / (F_max x_max) >"]
                                            and jump < th["Presliding: largest force jump / (2 F_max) <"]) else "-"
        data["presliding"][model] = (xl, Fl, A, loop_area(xl, Fl))
    A_static = data["presliding"]["Static"][2]
    closed = static_loop_area_closed_form(A_static, f_pre, st)
    rel = abs(data["presliding"]["Static"][3] / closed - 1)
    checks.append(check("static model: simulated loop area oint F dx against A int s(A w|cos|)|cos| dtheta (relative)",
                        rel, "< 0.01", rel < 0.01))

    # --- Break-away: force ramps at two rates on the mass ------------------------------------------
    ramp_times = {"slow": 0.4, "fast": 0.04}
    for model in MODELS:
        context.progress(f"break-away ramps: {model}")
        peaks = {}
        for label, T_r in ramp_times.items():
            F_top = 1.25 * M.F_ba[model]
            u = np.where(t_m < T_r, F_top * t_m / T_r, F_top)
            u = np.where(t_m >= T_r + 0.1, M.F_C[model], u)
            x, v, F = M.mass(model, u)
            peaks[label] = float(np.max(F))
            data["breakaway"][(model, label)] = (u, v, F)
        diff = abs(peaks["fast"] - peaks["slow"]) / M.F_ba[model]
        measures["Break-away"][model] = diff
        measures.setdefault("Break-away peak slow (N)", {})[model] = peaks["slow"]
        measures.setdefault("Break-away peak fast (N)", {})[model] = peaks["fast"]
        ours["Break-away"][model] = "o" if diff > th["Break-away: |peak(fast) - peak(slow)| / F_ba >"] else "-"
    static_peak_err = max(abs(measures[f"Break-away peak {r} (N)"]["Static"] - st.F_S) for r in ("slow", "fast"))
    checks.append(check("static model with stiction: break-away force = F_S at both rates", static_peak_err,
                        "< 0.01 F_S", static_peak_err < 0.01 * st.F_S))

    # --- Friction lag: sinusoidal sliding velocity ---------------------------------------------------
    window = int(round(2.0 / Ts)) if n_v * Ts >= 4 else int(round(1.0 / Ts))
    for model in MODELS:
        areas = {}
        for f in LAG_FREQUENCIES:
            v = st.V_S * (2 + 1.5 * np.sin(2 * np.pi * f * t_v))
            F = M.friction(model, v)
            vl, Fl = v[-window:], F[-window:]
            cycles = f * window * Ts
            box = (Fl.max() - Fl.min()) * (vl.max() - vl.min())
            # a force that barely varies (below 1e-3 F_ba) has no loop to speak of: area 0
            varies = Fl.max() - Fl.min() > 1e-3 * M.F_ba[model]
            areas[f] = loop_area(vl, Fl) / cycles / box if varies else 0.0
            data["lag"][(model, f)] = (vl, Fl)
        measures["Friction lag"][model] = areas[10.0]
        for f in LAG_FREQUENCIES:
            measures.setdefault(f"Friction lag area at {f:g} Hz", {})[model] = areas[f]
        ours["Friction lag"][model] = "o" if (areas[10.0] > th["Friction lag: loop area / bounding box at 10 Hz >"]
                                              and areas[10.0] > areas[2.5]) else "-"
        for f in LOOP_FREQUENCIES:   # Fig 2.11(a): velocity through zero
            v = 10 * st.V_S * np.sin(2 * np.pi * f * t_v)
            F = M.friction(model, v)
            data["loops"][(model, f)] = (v[-window:], F[-window:])

    # --- Non-drifting: small asymmetric oscillating force on the mass --------------------------------
    f_d = 5.0
    x_ref = st.F_S / sum(settings.gms.k)
    per = int(round(1 / (f_d * Ts)))
    n_cyc = n_m // per
    for model in MODELS:
        w = np.where(t_m < 0.2, 0.5 * (1 - np.cos(np.pi * t_m / 0.2)), 1.0)
        # below the smaller measured break-away force of the two ramps
        P = min(measures["Break-away peak slow (N)"][model], measures["Break-away peak fast (N)"][model])
        u = P * w * (0.45 + 0.4 * np.sin(2 * np.pi * f_d * t_m))
        x, v, F = M.mass(model, u)
        means = x[:n_cyc * per].reshape(n_cyc, per).mean(axis=1)
        half = means[n_cyc // 2:]
        slope = float(np.polyfit(np.arange(half.size), half, 1)[0]) if half.size > 1 else 0.0
        measures["Non-drifting"][model] = abs(slope) / x_ref
        moves = float(np.max(np.abs(x))) > 1e-3 * x_ref  # no presliding motion: nothing to be non-drifting in
        measures.setdefault("Non-drifting: largest displacement / x_ref", {})[model] = float(np.max(np.abs(x))) / x_ref
        ours["Non-drifting"][model] = ("o" if moves and abs(slope) / x_ref < th["Non-drifting: drift per cycle / x_ref <"]
                                       else "-")
        data["drift"][model] = (u, x)

    # --- Transition: return-point memory of an internal loop ------------------------------------------
    pad = int(0.1 * n_v)
    for model in MODELS:
        X1 = 0.6 * M.x_ba[model]
        lengths = np.array([1.0, 0.8, 0.8]) * X1
        n_move = n_v - pad
        counts = np.round(lengths / lengths.sum() * n_move).astype(int)
        counts[-1] = n_move - counts[:-1].sum()
        v = np.concatenate([np.full(counts[0], lengths[0] / (counts[0] * Ts)),
                            np.full(counts[1], -lengths[1] / (counts[1] * Ts)),
                            np.full(counts[2], lengths[2] / (counts[2] * Ts)), np.zeros(pad)])
        F = M.friction(model, v)
        x = np.concatenate([[0.0], np.cumsum(v[:-1]) * Ts])
        i1, i2, i3 = counts[0], counts[0] + counts[1], counts.sum()
        # the force at the first and second visit of X1 (sample just before each reversal / the stop)
        F1, F2, F3 = F[i1 - 1], F[i2 - 1], F[i3 - 1]
        height = abs(F1 - F2)
        loop = height > 1e-3 * M.F_ba[model]  # no internal loop (force unchanged by the reversal): no memory to test
        error = abs(F3 - F1) / height if loop else float("nan")
        measures["Transition"][model] = error
        ours["Transition"][model] = "o" if loop and error < th["Transition: return-point error / loop force range <"] else "-"
        data["memory"][model] = (x[:i3], F[:i3])

    # --- tables, comparisons, checks ---------------------------------------------------------------
    tables = {"2.2": {p: {m: cell(THESIS_TABLE_2_2[p][m], ours[p][m]) for m in MODELS} for p in PROPERTIES}}
    agree = {m: sum(ours[p][m] == THESIS_TABLE_2_2[p][m] for p in PROPERTIES) for m in MODELS}
    total = sum(agree.values())
    rows = {}
    for name, values in measures.items():
        rows[name] = [values[m] for m in MODELS]
    comparisons = {
        "Measures behind each verdict (see the module notes for the experiments)": {
            "columns": list(MODELS), "rows": rows},
        "Thresholds": {"columns": ["value"], "rows": {k: [v] for k, v in th.items()}},
        "Agreement with Table 2.2 (properties out of 6)": {
            "columns": list(MODELS), "rows": {"agreements": [agree[m] for m in MODELS]}},
    }
    comparisons["Agreement with Table 2.2 (properties out of 6)"]["rows"]["total of 24"] = [total, None, None, None]
    checks.append(check("GMS: every property of Table 2.2 found", agree["GMS"], "== 6", agree["GMS"] == 6))

    for p in PROPERTIES:
        for m in MODELS:
            if ours[p][m] != THESIS_TABLE_2_2[p][m]:
                findings.append(_disagreement(p, m, ours[p][m], measures, th))
    if not findings:
        findings.append("Every verdict agrees with Table 2.2.")
    findings.append(
        "Frictional lag: loop area over bounding box at 2.5 / 7.5 / 10 Hz: "
        + "; ".join(f"{m} " + " / ".join(f"{measures[f'Friction lag area at {f:g} Hz'][m]:.3g}"
                                           for f in LAG_FREQUENCIES) for m in MODELS)
        + ". The GMS lag comes from its slip rate C / s(v) (time constant s/C = 8-44 ms); LuGre's bristle time "
          f"constant at 2 V_S is s / (sigma_0 |v|) ~ {st.F_S / (settings.lugre.sigma_0 * 2 * st.V_S) * 1e3:.2g} ms "
          "with the default sigma_0: both lag, and the loop grows with frequency.")
    findings.append(
        f"Presliding, static model: its force-displacement loop is not single-valued but Coulomb's rectangle "
        f"(area {measures['Presliding']['Static']:.3g} x F_max x_max, matching the closed form to "
        f"{rel:.1e}), because the force is sgn(v) s(|v|); what it lacks is the spring-like presliding force: "
        f"it jumps by {measures['Presliding jump']['Static']:.2f} x 2 F_max at each reversal (dynamic models "
        f"<= {max(measures['Presliding jump'][m] for m in MODELS[1:]):.2g}). The loop area alone would not separate it.")

    _figures(context, data, M)
    rec.set_default_layout(text=["table"])
    extra = {"steady_friction": steady, "x_ba": M.x_ba, "F_ba": M.F_ba, "x_ref": x_ref,
             "static_loop_area": {"simulated": data["presliding"]["Static"][3], "closed_form": closed},
             "agreements": agree}
    return {"settings": settings, "tables": tables, "comparisons": comparisons, "checks": checks,
            "findings": findings, "extra": extra}


def _disagreement(prop, model, mark, measures, th) -> str:
    value = measures[prop][model]
    why = {
        ("Non-drifting", "Static"): "",
        ("Transition", "Static"): "the static force depends only on the current velocity, so the force at the "
                                  "return point equals the first one trivially; it has no presliding memory, "
                                  "which the thesis' '-' means.",
        ("Presliding", "Static"): "",
    }.get((prop, model), "")
    return (f"{prop}, {model}: ours '{mark}', thesis '{THESIS_TABLE_2_2[prop][model]}' (measure {value:.3g}). "
            + (why or "Measured with the stated experiment and threshold; the mark depends on this model's "
                      "parameters (defaults of workbench.plants.friction)."))


def _figures(context: StudyContext, data, M: _Models) -> None:
    """Fig 2.11 (a)-(d) for the GMS, and each experiment for the four models."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    ax = axes[0, 0]
    for f, style in zip(LOOP_FREQUENCIES, (":", "-")):
        v, F = data["loops"][("GMS", f)]
        ax.plot(v * 1e3, F, style, label=f"{f:g} Hz")
    ax.set(xlabel="velocity (mm/s)", ylabel="friction (N)", title="(a) sinusoidal velocity")
    ax.legend()
    ax = axes[0, 1]
    for f, style in zip(LAG_FREQUENCIES, (":", "-", "--")):
        v, F = data["lag"][("GMS", f)]
        ax.plot(v * 1e3, F, style, label=f"{f:g} Hz")
    ax.set(xlabel="velocity (mm/s)", ylabel="friction (N)", title="(b) frictional lag")
    ax.legend()
    ax = axes[1, 0]
    x, F = data["memory"]["GMS"]
    ax.plot(x * 1e6, F)
    ax.set(xlabel="displacement (um)", ylabel="friction (N)", title="(c) non-local memory (internal loop)")
    ax = axes[1, 1]
    u, x = data["drift"]["GMS"]
    t = np.arange(x.size) * M.s.Ts
    ax.plot(t, x * 1e6)
    ax.set(xlabel="time (s)", ylabel="position (um)", title="(d) non-drifting: asymmetric force below break-away")
    for a in axes.ravel():
        a.grid(alpha=0.3)
    fig.suptitle("Fig. 2.11 (regenerated): GMS model, thesis parameters")
    context.save_figure(fig, "fig_2_11_gms")

    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    for m in MODELS:
        axes[0, 0].plot(*_stair_points(data, m, M), "o-", label=m)
        xl, Fl, A, _ = data["presliding"][m]
        axes[0, 1].plot(xl / A, Fl / M.F_ba[m], label=m)
        u, v, F = data["breakaway"][(m, "fast")]
        axes[0, 2].plot(np.arange(F.size) * M.s.Ts, F / M.F_ba[m], label=f"{m} fast")
        v10, F10 = data["lag"][(m, 10.0)]
        axes[1, 0].plot(v10 / M.stribeck.V_S, F10, label=m)
        u, x = data["drift"][m]
        axes[1, 1].plot(np.arange(x.size) * M.s.Ts, x / (M.stribeck.F_S / sum(M.s.gms.k)), label=m)
        xm, Fm = data["memory"][m]
        axes[1, 2].plot(xm / M.x_ba[m], Fm / M.F_ba[m], label=m)
    axes[0, 0].set(xscale="log", xlabel="v / V_S", ylabel="steady friction (N)", title="Stribeck: staircase")
    axes[0, 1].set(xlabel="x / A", ylabel="F / F_ba", title="Presliding: x = A sin, A = x_ba / 2")
    axes[0, 2].set(xlabel="time (s)", ylabel="F / F_ba", title="Break-away: fast ramp (0.04 s)")
    axes[1, 0].set(xlabel="v / V_S", ylabel="friction (N)", title="Friction lag at 10 Hz")
    axes[1, 1].set(xlabel="time (s)", ylabel="x / x_ref", title="Drift under asymmetric force")
    axes[1, 2].set(xlabel="x / x_ba", ylabel="F / F_ba", title="Internal loop 0 -> X1 -> 0.2 X1 -> X1")
    for a in axes.ravel():
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    context.save_figure(fig, "property_experiments")


def _stair_points(data, model, M):
    return np.array(STAIRCASE), np.array([data["staircase"][model][int(round(e * M.n_v)) - 1]
                                          for e in np.cumsum(STAIRCASE_SHARE)])
