"""Study identification-robustness: its statistics against closed forms, and a quick run's representative draws."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from studies.identification_robustness import rate, stribeck_exponential_trial, stribeck_polynomial_trial, wilson_interval
from workbench.cli import main

Z = 1.959963984540054


@pytest.mark.parametrize("n", [1, 7, 50, 1000])
def test_wilson_interval_closed_forms_and_symmetry(n):
    # no successes: [0, z^2 / (n + z^2)]; all successes: [n / (n + z^2), 1]
    assert wilson_interval(0, n) == pytest.approx((0.0, Z * Z / (n + Z * Z)), abs=1e-9)
    assert wilson_interval(n, n) == pytest.approx((n / (n + Z * Z), 1.0), abs=1e-9)
    for k in range(0, n + 1, max(1, n // 5)):
        low, high = wilson_interval(k, n)
        mirror_low, mirror_high = wilson_interval(n - k, n)
        assert low == pytest.approx(1 - mirror_high, abs=1e-12) and high == pytest.approx(1 - mirror_low, abs=1e-12)
        assert low <= k / n <= high


def test_wilson_interval_covers_about_95_percent():
    rng = np.random.default_rng(3)
    n, p = 40, 0.3
    hits = [lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in rng.binomial(n, p, 4000))]
    assert 0.93 <= np.mean(hits) <= 0.97


def test_rate_counts_and_an_empty_list():
    entry = rate([True, False, True, True])
    assert (entry["count"], entry["n"], entry["rate"]) == (3, 4, 0.75)
    assert math.isnan(rate([])["rate"])


def test_a_trial_is_a_function_of_its_seed():
    first = stribeck_polynomial_trial(np.random.default_rng([5, 1]))
    again = stribeck_polynomial_trial(np.random.default_rng([5, 1]))
    other = stribeck_polynomial_trial(np.random.default_rng([5, 2]))
    assert first == again and first != other


def test_stribeck_draws_well_specified_validated_and_exponential_detected():
    for k in range(5):
        good = stribeck_polynomial_trial(np.random.default_rng([9, k]))
        assert max(good["relative_error"].values()) < 0.05
        assert not stribeck_exponential_trial(np.random.default_rng([9, k]))["validated"]


@pytest.fixture(scope="module")
def quick_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("robustness")
    assert main(["reproduce", "identification-robustness", "--quick", "--out", str(out)]) == 0
    folder = out / "identification-robustness"
    return folder, json.loads((folder / "result.json").read_text())


def test_quick_run_writes_its_table_figure_and_recording(quick_result):
    folder, result = quick_result
    assert {"result.json", "table.md", "robustness_rates.png", "recording.rrd"} <= {p.name for p in folder.iterdir()}
    assert "Wilson" in (folder / "table.md").read_text()
    identifiers = {s["identifier"].split(" (")[0] for s in result["extra"]["summaries"]}
    assert {"Torsional PEM", "Stribeck polynomial", "MR damper", "GMS friction"} <= identifiers


def test_quick_run_representative_draws(quick_result):
    """Every mis-specified draw is detected; a validated draw is always an acceptable one (no false success);
    the linear-in-structure identifiers (torsional, Stribeck, MR damper) succeed on every quick draw."""
    _, result = quick_result
    for summary in result["extra"]["summaries"]:
        if summary["well_specified"] and not summary["identifier"].startswith("GMS"):
            assert summary["within_5_percent"]["rate"] == 1.0, summary
        if not summary["well_specified"]:
            assert summary["not_validated"]["rate"] == 1.0, summary
    for key, draws in result["extra"]["draws"].items():
        for draw in draws:
            if draw["validated"] and "acceptable" in draw:
                assert draw["acceptable"], (key, draw)
