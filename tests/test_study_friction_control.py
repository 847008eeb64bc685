"""``workbench reproduce friction-control --quick`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.friction_control import THESIS_RMS, THESIS_TABLE_5_2, limit_cycle
from workbench.cli import main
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


def test_checks_and_robustness_are_reported(quick):
    result = json.loads((quick / "result.json").read_text())
    bounded = [c for c in result["checks"] if "estimates bounded" in c["name"]]
    assert bounded and all(c["passed"] for c in bounded)
    robust = result["extra"]["robustness"]
    assert set(robust) >= {"GMS with 6 blocks", "LuGre friction", "no robustifying term (lambda = 0)"}
    for case in robust.values():
        assert case["adaptation"]["bounded"] in (True, False)
        assert (case["estimates"] is None) == (case["adaptation"]["diverged_at"] is not None)
    md = (quick / "table.md").read_text()
    assert "Robustness" in md and "limit cycle" in md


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
