"""``workbench reproduce suspension-lq --quick`` end to end: Table 4.1 shape, thesis values, figures, recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.suspension_lq import ROWS, THESIS_TABLE_4_1
from workbench.cli import main
from workbench.recording import read_summary
from workbench.road import TABLE_WINDOWS


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "suspension-lq", "--quick", "--out", str(out)]) == 0
    return out / "suspension-lq"


def test_table_4_1_has_every_row_and_window_beside_the_thesis(quick):
    result = json.loads((quick / "result.json").read_text())
    table = result["tables"]["4.1"]
    assert set(table) == set(ROWS)
    for row, values in THESIS_TABLE_4_1.items():
        for window, thesis in zip(TABLE_WINDOWS, values):
            entry = table[row][window]
            assert entry["thesis"] == thesis
            assert 0.02 < entry["ours"] < 5.0  # a physical RMS acceleration (m/s^2)
    # the mean in the table is the mean of the per-seed values in extra
    per_seed = result["extra"]["acceleration"]["lq_active"]["0-1"]["per_seed"]
    assert table["lq_active"]["0-1"]["ours"] == pytest.approx(np.mean(per_seed), rel=1e-12)
    assert len(per_seed) == 2
    names = [c["name"] for c in result["checks"]]
    assert any("LQ active best" in n for n in names) and any("robustness" in n for n in names)
    assert result["settings"]["choices"]["road"].startswith("band-limited white road velocity")


def test_ideal_actuator_beats_the_passive_car_and_the_weighting_is_below_one(quick):
    result = json.loads((quick / "result.json").read_text())
    acc, wk = result["extra"]["acceleration"], result["extra"]["weighted_acceleration"]
    for w in TABLE_WINDOWS:
        assert acc["lq_active"][w]["mean"] < acc["low_damping"][w]["mean"]
        # |W_k| < 1.06 everywhere and ~0.5 below 2 Hz, where the body mode lives
        for row in ROWS:
            assert wk[row][w]["mean"] < 1.06 * acc[row][w]["mean"]


def test_figures_and_recording(quick):
    for name in ("fig_4_4_road", "fig_4_5_dissipativity_forces", "fig_4_6_dissipativity_rms", "fig_4_7_4_8_rms",
                 "fig_4_9_forward_convergence", "fig_4_10_4_11_fa_fmr",
                 "fig_wk_weighted_rms"):
        assert (quick / f"{name}.png").stat().st_size > 10_000
    summary = read_summary(quick / "recording.rrd")
    assert summary["/suspension_lq/seat_acceleration"] == 5000  # 50 s at 100 Hz
    assert "table" in (quick / "table.md").read_text().lower()


def test_a_cell_is_reproduced_by_a_library_run_on_the_same_seeded_road(quick):
    # the study's road k comes from StudyContext.rng(0, k); rebuild it and rerun one scheme outside the study
    import zlib

    from workbench.plants.quarter_car import THESIS_CAR
    from workbench.road import thesis_road
    from workbench.suspension import make_scheme, simulate_suspension

    result = json.loads((quick / "result.json").read_text())
    seed, key = result["seed"], (0, 1)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(b"suspension-lq"), len(key), *key)))
    scheme = make_scheme("passive-high")
    run = simulate_suspension(THESIS_CAR, thesis_road(rng), scheme.force_law, scheme.damper_law, scheme.damper)
    per_seed = result["extra"]["acceleration"]["high_damping"]["0-2.5"]["per_seed"]
    assert per_seed[1] == pytest.approx(run.window_rms()["0-2.5"], rel=1e-12)
