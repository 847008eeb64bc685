"""``workbench reproduce mr-identification --quick`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.mr_identification import QUICK, band_limited, simulate_record
from workbench.cli import main
from workbench.plants.mr_damper import PARAMETER_NAMES, TABLE_4_3, TABLE_4_3_INITIAL
from workbench.recording import read_summary


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "mr-identification", "--quick", "--out", str(out)]) == 0
    return out / "mr-identification"


def test_table_4_3_shape_checks_and_figures(study):
    result = json.loads((study / "result.json").read_text())
    table = result["tables"]["4.3"]
    assert list(table) == list(PARAMETER_NAMES)
    for name in PARAMETER_NAMES:
        assert table[name]["ls_estimate"]["thesis"] == TABLE_4_3[name]
        assert table[name]["initial"]["thesis"] == TABLE_4_3_INITIAL[name]
        assert table[name]["ls_std"]["ours"] > 0
    assert all(c["passed"] for c in result["checks"]), [c for c in result["checks"] if not c["passed"]]
    assert result["settings"]["sine_amplitude"] == 0.015 and result["settings"]["sine_voltages"] == [0.0, 1.0, 1.25]
    for figure in ("fig_4_20_inputs", "fig_4_21_forward_parameters", "fig_4_22_measured_hysteresis",
                   "fig_4_23_estimated_hysteresis", "fig_4_24_inverse_parameters"):
        assert (study / f"{figure}.png").stat().st_size > 10_000


def test_batch_fit_is_at_the_noise_level_and_within_its_standard_deviations(study):
    """The record comes from the model being fitted with white force noise of known std sigma, so the LS fit
    must leave residuals at that level: RMS^2 = RSS / N with E[RSS] = sigma^2 (N - p) and a relative std of
    the RMS of 1 / sqrt(2 N) (4 of them allowed), and each estimate within 4 of its standard deviations of the
    truth (six parameters: a 4-std miss by chance has probability ~4e-4)."""
    result = json.loads((study / "result.json").read_text())
    settings, fit = result["settings"], result["extra"]["batch_fit"]
    n, p = round(settings["random_duration"] / settings["h"]), len(PARAMETER_NAMES)
    sigma = settings["force_noise"]
    expected_rms = sigma * np.sqrt((n - p) / n)
    assert abs(fit["rms_residual"] / expected_rms - 1) <= 4 / np.sqrt(2 * n)
    assert fit["rss"] == pytest.approx(n * fit["rms_residual"] ** 2, rel=1e-9)
    assert fit["converged"] and fit["validated"] and fit["success"] and fit["warnings"] == []
    table = result["tables"]["4.3"]
    for name in PARAMETER_NAMES:
        estimate, std = table[name]["ls_estimate"]["ours"], table[name]["ls_std"]["ours"]
        assert estimate == fit["params"][name] and std == fit["std"][name]
        assert abs(estimate - settings["truth"][name]) <= 4 * std, name


def test_recording_scrubs_the_experiment_on_time(study):
    summary = read_summary(study / "recording.rrd")
    n = round(QUICK.random_duration / QUICK.h) + 3 * round(QUICK.sine_cycles / QUICK.sine_frequency / QUICK.h)
    logged = -(-n // QUICK.record_stride)  # every record_stride-th sample
    assert summary["/mr/inputs"] == logged and summary["/mr/force"] == logged
    result = json.loads((study / "result.json").read_text())
    assert result["settings"]["record_stride"] == QUICK.record_stride


def test_record_is_seeded_and_band_limited():
    a = simulate_record(QUICK, np.random.default_rng(5))
    b = simulate_record(QUICK, np.random.default_rng(5))
    np.testing.assert_array_equal(a.force, b.force)
    signal = band_limited(np.random.default_rng(0), 8192, 1e-3, 3.5, 0.05)
    spectrum = np.abs(np.fft.rfft(signal)) ** 2
    freqs = np.fft.rfftfreq(signal.size, 1e-3)
    assert np.std(signal) == pytest.approx(0.05) and spectrum[freqs > 3.5].max() < 1e-20 * spectrum.max()
    part = a.segments["sine_1V"]
    assert np.ptp(a.x[part]) == pytest.approx(2 * QUICK.sine_amplitude, rel=1e-3)
