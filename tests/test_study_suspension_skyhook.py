"""``workbench reproduce suspension-skyhook --quick`` end to end, with independent re-computations.

The active row of the first road is re-simulated here by a plain-Python loop (RK4 car of eq. 4.1-4.2 and
the adaptive skyhook of eq. 2.22-2.28 written out), and the study's modal analysis of the active law is
compared with the eigenvalues of the continuous-time closed loop built by hand.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from studies._common import StudyContext
from studies.suspension_skyhook import (ROWS, THESIS_ACTIVE_ROW, THESIS_ISO_LIMITS, THESIS_TABLE_4_2,
                                        SkyhookStudySettings, wheel_hop_damping)
from workbench.cli import main
from workbench.plants.quarter_car import QuarterCarParameters
from workbench.recording import read_summary
from workbench.road import TABLE_WINDOWS, thesis_road

WINDOW_SAMPLES = {"0-1": slice(10000, 20000), "0-1.5": slice(20000, 30000), "0-2.5": slice(30000, 40000),
                  "0-3.5": slice(40000, 50000)}


@pytest.fixture(scope="module")
def skyhook_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "suspension-skyhook", "--quick", "--out", str(out)]) == 0
    return out / "suspension-skyhook"


def test_table_4_2_has_every_cell_beside_the_thesis(skyhook_quick):
    result = json.loads((skyhook_quick / "result.json").read_text())
    table = result["tables"]["4.2"]
    assert set(table) == set(ROWS)
    for row in ROWS:
        for window in TABLE_WINDOWS:
            entry = table[row][window]
            assert entry["thesis"] == THESIS_TABLE_4_2[row][window]
            assert isinstance(entry["ours"], float) and entry["ours"] > 0
            seeds = [r["acc"][window] for r in result["extra"]["per_seed"][row]]
            assert len(seeds) >= 2 and entry["ours"] == pytest.approx(np.mean(seeds), rel=1e-12)
    names = [c["name"] for c in result["checks"]]
    assert sum("active scheme is best" in n for n in names) == 4
    assert any("beats the worse passive" in n for n in names) and any("ISO" in n for n in names)
    assert any("W_k weighting" in f for f in result["findings"])
    for name in ("fig_4_14_rms_seat_acceleration", "fig_4_15_rms_deflection", "fig_4_16_skyhook_estimates",
                 "fig_4_17_suspension_estimates", "fig_4_18_mr_estimates", "fig_4_19_forces"):
        assert (skyhook_quick / f"{name}.png").stat().st_size > 10_000
    summary = read_summary(skyhook_quick / "recording.rrd")
    assert summary["/suspension_skyhook/seat_acceleration"] == 50000 // SkyhookStudySettings().record_step
    assert summary["/suspension_skyhook/forces/forward"] == summary["/suspension_skyhook/estimates/Ms"]


def _checks_from_the_table(result) -> dict:
    """Check name -> (measured, passed) of the study's pattern checks, recomputed from the table's cells,
    the per-seed runs and the thesis' ISO column (Table 4.2)."""
    settings = result["settings"]
    ours = {row: {w: result["tables"]["4.2"][row][w]["ours"] for w in TABLE_WINDOWS} for row in ROWS}
    expected = {}
    for w in TABLE_WINDOWS:
        best = min(ROWS, key=lambda row: ours[row][w])
        expected[f"{w} Hz: the active scheme is best"] = (best, best == "skyhook_active")
        above = [row for row in ROWS if ours[row][w] > THESIS_ISO_LIMITS[w]]
        wanted = ["high_damping"] if w in ("0-2.5", "0-3.5") else []
        expected[f"{w} Hz: schemes above the ISO 2631-1 one-hour limit {THESIS_ISO_LIMITS[w]:g}"] = (
            ", ".join(above) or "none", above == wanted)
    ratio = ours["high_damping"]["0-1"] / ours["low_damping"]["0-1"]
    expected["0-1 Hz: passive high beats passive low (RMS high / low)"] = (ratio, ratio < 1)
    for w in ("0-2.5", "0-3.5"):
        ratio = ours["high_damping"][w] / ours["low_damping"][w]
        expected[f"{w} Hz: passive high far worse than passive low (RMS high / low)"] = (
            ratio, ratio > settings["far_worse_factor"])
    for row in ("skyhook_mr_forward", "skyhook_mr_inverse"):
        worse = [w for w in TABLE_WINDOWS if not ours[row][w] < max(ours["low_damping"][w], ours["high_damping"][w])]
        expected[f"{row} beats the worse passive setting in every window (windows where not)"] = (
            ", ".join(worse) or "none", not worse)
    inside = sum(abs(ours[row][w] / THESIS_TABLE_4_2[row][w] - 1) <= settings["tolerance"]
                 for row in ROWS for w in TABLE_WINDOWS)
    expected[f"Table 4.2 cells within +-{settings['tolerance']:.0%} of the thesis (mean over seeds)"] = (
        inside, inside == len(ROWS) * len(TABLE_WINDOWS))
    diverged = sum(run["diverged"] for row in ("skyhook_active", "skyhook_mr_forward", "skyhook_mr_inverse")
                   for run in result["extra"]["per_seed"][row])
    expected["adaptive table runs finished without divergence"] = (diverged, diverged == 0)
    return expected


def test_checks_agree_with_the_table_and_the_thesis_patterns_hold_on_every_road(skyhook_quick):
    """Each pattern check says what the table says; the patterns of 4.7 the study reproduces hold on every road
    seed, not only on the mean: the active law best in every window, both MR schemes below the worse passive
    setting, passive high beyond ``far_worse_factor`` times passive low in 0-2.5 and 0-3.5 Hz and above the ISO
    limit there, the active law below it. (Whether passive low stays below the 0-3.5 Hz limit is left to the
    check: its seeds scatter across the limit.)"""
    result = json.loads((skyhook_quick / "result.json").read_text())
    reported = {c["name"]: c for c in result["checks"]}
    for name, (measured, passed) in _checks_from_the_table(result).items():
        assert name in reported, name
        assert reported[name]["passed"] is passed, name
        if isinstance(measured, float):
            assert reported[name]["measured"] == pytest.approx(measured, rel=1e-12), name
        else:
            assert reported[name]["measured"] == measured, name
    per_seed = result["extra"]["per_seed"]
    factor = result["settings"]["far_worse_factor"]
    for seed in range(len(per_seed["skyhook_active"])):
        acc = {row: per_seed[row][seed]["acc"] for row in ROWS}
        assert not any(per_seed[row][seed]["diverged"] for row in ROWS), seed
        for w in TABLE_WINDOWS:
            assert min(ROWS, key=lambda row: acc[row][w]) == "skyhook_active", (seed, w)
            worse_passive = max(acc["low_damping"][w], acc["high_damping"][w])
            assert acc["skyhook_mr_forward"][w] < worse_passive and acc["skyhook_mr_inverse"][w] < worse_passive
            if w in ("0-2.5", "0-3.5"):
                assert acc["high_damping"][w] > factor * acc["low_damping"][w], (seed, w)
                assert acc["high_damping"][w] > THESIS_ISO_LIMITS[w] > acc["skyhook_active"][w], (seed, w)


def _active_run_by_hand(zr_dot, settings, car: QuarterCarParameters, h=1e-3):
    """Plain-Python rollout: RK4 car with the force and road velocity held, adaptive skyhook by Euler."""
    Ms, Mu, Cs, Ks, Kt = car.Ms, car.Mu, car.Cs, car.Ks, car.Kt
    om, ze, be = settings.reference.omega, settings.reference.zeta, settings.reference.beta
    g = np.array(settings.gamma)

    def f(x, F, r):
        spring = Cs * (x[1] - x[3]) + Ks * x[0]
        return np.array([x[1] - x[3], (-spring - F) / Ms, x[3] - r, (spring - Kt * x[2] + F) / Mu])

    x = np.zeros(4)
    q, theta = 0.0, np.array(settings.initial, dtype=float)
    acc = np.empty(zr_dot.size)
    for k, r in enumerate(zr_dot):
        xdot = x[1] - x[3]
        xi = x[1] + be * x[0] + q
        q_rate = om ** 2 * x[0] - 2 * ze * om * q
        phi = np.array([-(q_rate + be * xdot), xdot, x[0]])
        F = settings.kappa * xi - theta @ phi
        acc[k] = f(x, F, r)[1]
        k1 = f(x, F, r)
        k2 = f(x + h / 2 * k1, F, r)
        k3 = f(x + h / 2 * k2, F, r)
        k4 = f(x + h * k3, F, r)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        theta = theta + h * (-g * phi * xi - settings.sigma * g * theta)
        q = q + h * q_rate
    return acc


def test_active_row_matches_a_plain_python_rollout(skyhook_quick):
    result = json.loads((skyhook_quick / "result.json").read_text())
    settings = SkyhookStudySettings()
    context = StudyContext(name="suspension-skyhook", folder=Path("."), seed=result["seed"], quick=True,
                           recording=None)
    road = thesis_road(context.rng(0), settings.road)
    acc = _active_run_by_hand(road.zr_dot, settings.active, QuarterCarParameters())
    ours = result["extra"]["per_seed"]["skyhook_active"][0]["acc"]
    for window, samples in WINDOW_SAMPLES.items():
        assert ours[window] == pytest.approx(np.sqrt(np.mean(acc[samples] ** 2)), rel=1e-6)


def _continuous_wheel_zeta(car, settings, Cs_hat):
    """Closed loop of eq. 4.1-4.2 with the frozen law F = kappa xi - theta^T phi, states [x, zu-zr, zs', zu', q]."""
    Ms, Mu, Cs, Ks, Kt = car.Ms, car.Mu, car.Cs, car.Ks, car.Kt
    om, ze, be, kappa = settings.reference.omega, settings.reference.zeta, settings.reference.beta, settings.kappa
    A = np.zeros((5, 5))
    A[0, 2], A[0, 3], A[1, 3] = 1, -1, 1
    A[2, [0, 2, 3]] = [-Ks / Ms, -Cs / Ms, Cs / Ms]
    A[3, [0, 1, 2, 3]] = [Ks / Mu, -Kt / Mu, Cs / Mu, -Cs / Mu]
    A[4, 0], A[4, 4] = om ** 2, -2 * ze * om
    # F as a row over the states: kappa (zs' + beta x + q) + Ms (om^2 x - 2 ze om q + beta x') - Cs_hat x' - Ks x
    gain = np.zeros(5)
    gain[[2, 4, 0]] += kappa * np.array([1.0, 1.0, be])
    gain[0] += Ms * om ** 2 - Ks
    gain[4] += -2 * ze * om * Ms
    gain[2] += Ms * be - Cs_hat
    gain[3] += -Ms * be + Cs_hat
    A[2] -= gain / Ms
    A[3] += gain / Mu
    eig = np.linalg.eigvals(A)
    wheel = eig[np.argmax(np.abs(eig))]
    return -wheel.real / abs(wheel)


@pytest.mark.parametrize("beta", [0.0, 0.4])
def test_modal_analysis_agrees_with_the_continuous_closed_loop(beta):
    from workbench.controllers.skyhook import ReferenceDynamics, SkyhookActiveSettings

    car = QuarterCarParameters()
    settings = SkyhookActiveSettings(reference=ReferenceDynamics(beta=beta))
    for Cs_hat in (car.Cs, car.Cs - 100.0):
        ours = wheel_hop_damping(car, settings, Cs_hat)["wheel_zeta"]
        assert ours == pytest.approx(_continuous_wheel_zeta(car, settings, Cs_hat), rel=0.1, abs=5e-4)


def test_thesis_reference_row_is_reported_beside_the_table(skyhook_quick):
    result = json.loads((skyhook_quick / "result.json").read_text())
    assert THESIS_ACTIVE_ROW not in result["tables"]["4.2"]
    assert len(result["extra"]["per_seed"][THESIS_ACTIVE_ROW]) == len(result["extra"]["per_seed"]["skyhook_active"])
    margin = result["extra"]["cs_margin"]
    assert 0 < margin["thesis_beta0"] < margin["ours"]


@pytest.mark.parametrize("overrides, message", [
    ({"seeds": 0}, "SkyhookStudySettings.seeds must be an integer >= 1"),
    ({"robustness_damper": "magic"}, "SkyhookStudySettings.robustness_damper must be one of"),
    ({"mass_factors": (0.7, -1.0)}, r"SkyhookStudySettings.mass_factors\[1\]"),
    ({"zoom": (5.0, 6.0)}, "SkyhookStudySettings.zoom must be an interval inside 10-50 s"),
])
def test_bad_study_settings_are_named(overrides, message):
    from workbench.errors import InputError

    with pytest.raises(InputError, match=message):
        SkyhookStudySettings(**overrides)
