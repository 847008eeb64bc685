"""``workbench reproduce friction-control --quick`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.friction_control import THESIS_RMS, THESIS_TABLE_5_2, limit_cycle
from workbench.cli import main
from workbench.controllers.friction_adaptive import AdaptiveSettings
from workbench.recording import read_scalars, read_summary


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "friction-control", "--quick", "--out", str(out)]) == 0
    return out / "friction-control"


def test_tables_carry_thesis_and_ours(quick):
    result = json.loads((quick / "result.json").read_text())
    rms = result["tables"]["5.6.3"]["velocity_rms"]
    assert rms["adaptive"]["thesis"] == THESIS_RMS["adaptive"] and rms["pd"]["thesis"] == THESIS_RMS["pd"]
    # the thesis' claim that the adaptive compensator tracks better than PD, on our runs
    assert rms["adaptive"]["ours"] < rms["pd"]["ours"]
    for label in ("position_rms_step", "position_rms_ramp"):
        row = result["tables"]["5.6.3"][label]
        assert row["adaptive"]["ours"] < min(row["pd"]["ours"], row["pid"]["ours"])
    for name, (initial, converged, ls_true) in THESIS_TABLE_5_2.items():
        entry = result["tables"]["5.2"][name]
        assert entry["initial"]["thesis"] == initial and entry["converged"]["thesis"] == converged
        assert entry["initial"]["ours"] == pytest.approx(initial)  # Table 5.2 'Initial' is our start
        assert np.isfinite(entry["converged"]["ours"])
    ls = [result["tables"]["5.2"][f"beta_{j}"]["ls_true"]["ours"] for j in range(1, 5)]
    np.testing.assert_allclose(ls, result["extra"]["beta_ls"])
    assert "eta_Delta" in result["extra"]["choices"]["kappa_Delta"]


def _estimate_size(k, beta, m_delta):
    """``|D theta-hat|`` with the summed ``beta_j`` in place of the per-block slip entries, and ``m-hat, Delta-hat``."""
    settings = AdaptiveSettings()
    scaled_beta = beta * settings.v_scale ** np.arange(beta.shape[1])
    return np.sqrt(np.sum((settings.z_scale * k) ** 2, axis=1) + np.sum(scaled_beta ** 2, axis=1)
                   + np.sum(m_delta ** 2, axis=1))


ROBUSTNESS_TABLE = "Robustness (not in the thesis): adaptation on the multisine, then the random-step velocity"


def test_checks_and_robustness_are_reported(quick):
    result = json.loads((quick / "result.json").read_text())
    bounded = [c for c in result["checks"] if "estimates bounded" in c["name"]]
    assert bounded and all(c["passed"] for c in bounded)
    robust = result["extra"]["robustness"]
    assert set(robust) >= {"GMS with 6 blocks", "LuGre friction", "no robustifying term (lambda = 0)"}
    for case in robust.values():
        assert (case["estimates"] is None) == (case["adaptation"]["diverged_at"] is not None)
    md = (quick / "table.md").read_text()
    assert "Robustness" in md and "limit cycle" in md


def test_robustness_estimates_stay_bounded_and_beat_pd(quick):
    """The sigma-modified laws keep the estimates bounded for any bounded mismatch (eq. 5.45): every case,
    judged again here from the recorded series, and with the robustifying term V(t) stays below
    max(V(0), lambda/c), Delta* taken over the run (so |F_f - theta*^T omega-hat| <= Delta* holds by
    construction). The compensator's advantage over PD (thesis 5.3) survives each mismatch: ratios of
    2.2-3.8 in the quick run, far beyond the RMS's resampling error (<= 3 %: 5 ms records of a 1 ms run)."""
    result = json.loads((quick / "result.json").read_text())
    robust = result["extra"]["robustness"]
    rows = result["comparisons"][ROBUSTNESS_TABLE]["rows"]
    rrd = quick / "recording.rrd"
    for index, (label, case) in enumerate(robust.items()):
        adaptation, tracking = case["adaptation"], case["tracking"]
        assert adaptation["diverged_at"] is None and tracking is not None and tracking["diverged_at"] is None, label
        assert adaptation["bounded"] and tracking["bounded"], label
        assert np.all(np.isfinite([case["estimates"]["m"], case["estimates"]["Delta"], *case["estimates"]["k"],
                                   *case["estimates"]["beta"]])), label
        # V(t) of eq. 5.34 from the recording (every 50th sample): a sum of squares, at most the run's maximum,
        # and no larger in the second half of the run than in the first
        V = read_scalars(rrd, f"/robust_{index}_pe/lyapunov_V")[:, 0]
        assert np.all(V >= 0) and V.max() <= adaptation["V_max"] * (1 + 1e-12), label
        assert V[V.size // 2:].max() <= 1.1 * V[:V.size // 2].max(), label
        # nor does the size of the recorded estimates, in the laws' scaling (z_scale k_i, v_scale^(j-1) beta_j)
        size = _estimate_size(*(read_scalars(rrd, f"/robust_{index}_pe/estimates/{name}")
                                for name in ("k", "beta", "m_Delta")))
        assert np.all(np.isfinite(size)) and size[size.size // 2:].max() <= 1.1 * size[:size.size // 2].max(), label
        robust_term = not label.startswith("no robustifying term")
        if robust_term:
            assert adaptation["below_theorem_bound"] and tracking["below_theorem_bound"], label
        # lambda is the robustifying term: identically zero where it is switched off, acting elsewhere
        lam = read_scalars(rrd, f"/robust_{index}_vstep/friction")[:, 3]
        assert (np.max(np.abs(lam)) > 0) == robust_term, label
        # adaptive against PD on the same random-step velocity, RMS recomputed from the recorded tracking
        t, tracking_series = read_scalars(rrd, f"/robust_{index}_vstep/tracking", with_index=True)
        v_d, v = tracking_series[:, 0], tracking_series[:, 1]
        assert np.sqrt(np.mean((v_d - v) ** 2)) == pytest.approx(rows[label][0], rel=0.03), label
        assert rows[label][0] < rows[label][1], label


def test_figures_and_recording(quick):
    for name in ("fig_5_11_beta_convergence", "fig_5_12_k_and_delta", "fig_5_13_velocity_tracking",
                 "fig_5_14_friction_estimate", "fig_5_15_position_step", "fig_5_16_position_ramp"):
        assert (quick / f"{name}.png").stat().st_size > 10_000
    summary = read_summary(quick / "recording.rrd")
    for entity in ("/velocity_adaptive/tracking", "/velocity_adaptive/friction", "/velocity_pe/estimates/beta",
                   "/velocity_adaptive/compensator_block_slipping", "/velocity_adaptive/plant_block_slipping"):
        assert entity in summary
    t, values = read_scalars(quick / "recording.rrd", "/velocity_adaptive/tracking", with_index=True)
    assert np.allclose(np.diff(t), 5e-3) and values.shape[1] == 4  # 5 ms steps on the time timeline


def test_limit_cycle_measure_on_a_known_oscillation():
    # e_1 = A sin(2 pi t / P) over the window: amplitude A, period P
    from types import SimpleNamespace

    t = np.arange(20000) * 1e-3
    fake = SimpleNamespace(t=t, e_1=2e-7 * np.sin(2 * np.pi * t / 0.25 + 0.3), diverged=False)
    lc = limit_cycle(fake, 1e-8, 5.0)
    assert lc["limit_cycle"] and lc["amplitude"] == pytest.approx(2e-7, rel=1e-3)
    assert lc["period"] == pytest.approx(0.25, rel=0.01)
    flat = SimpleNamespace(t=t, e_1=np.full(t.size, 3e-6), diverged=False)
    assert limit_cycle(flat, 1e-8, 5.0)["limit_cycle"] is False


def test_stribeck_slope_matches_the_curve():
    from studies.friction_control import stribeck_slope
    from workbench.plants.stribeck import stribeck_curve

    for v in (3e-6, 1e-4, 2e-3):
        step = v * 1e-5
        numeric = (stribeck_curve(v + step) - stribeck_curve(v - step)) / (2 * step)
        assert stribeck_slope(v) == pytest.approx(numeric, rel=1e-6)
