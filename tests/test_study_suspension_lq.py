"""``workbench reproduce suspension-lq --quick`` end to end: Table 4.1 beside the thesis, its cells recomputed
(an exact ZOH simulation of the linear LQ loop by scipy, the recorded accelerations), figures, recording."""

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
    # every cell is the mean of its per-seed values in extra (checked on their own in the tests below)
    for row in ROWS:
        for window in TABLE_WINDOWS:
            per_seed = result["extra"]["acceleration"][row][window]["per_seed"]
            assert len(per_seed) == 2 and np.all(np.isfinite(per_seed)) and min(per_seed) > 0
            assert table[row][window]["ours"] == pytest.approx(np.mean(per_seed), rel=1e-12)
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
    from workbench.plants.quarter_car import THESIS_CAR
    from workbench.suspension import make_scheme, simulate_suspension

    result = json.loads((quick / "result.json").read_text())
    scheme = make_scheme("passive-high")
    run = simulate_suspension(THESIS_CAR, _road(result, 1), scheme.force_law, scheme.damper_law, scheme.damper)
    per_seed = result["extra"]["acceleration"]["high_damping"]["0-2.5"]["per_seed"]
    assert per_seed[1] == pytest.approx(run.window_rms()["0-2.5"], rel=1e-12)


WINDOW_SAMPLES = {"0-1": slice(10000, 20000), "0-1.5": slice(20000, 30000), "0-2.5": slice(30000, 40000),
                  "0-3.5": slice(40000, 50000)}
"""The table windows of the 50 s, 1 kHz record (the first 10 s adapt), as sample indices."""


def _road(result, seed):
    """Road ``seed`` of the study: ``StudyContext.rng(0, seed)`` rebuilt by hand."""
    import zlib

    from workbench.road import thesis_road

    key = (0, seed)
    return thesis_road(np.random.default_rng(np.random.SeedSequence(
        result["seed"], spawn_key=(zlib.crc32(b"suspension-lq"), len(key), *key))))


def test_lq_active_row_matches_an_exact_zoh_simulation_of_the_linear_loop(quick):
    """The ideal-actuator LQ loop is linear: eq. 4.1-4.2 with F = -k^T x_p held over each 1 ms sample (as the
    rollout holds it) and the road velocity held, discretised exactly (matrix exponential) and run by
    scipy.signal.dlsim. The library's RK4 differs from the exact step by ~(omega h)^5 / 120 ~ 1e-8 at the
    10 Hz wheel hop."""
    from scipy.linalg import expm
    from scipy.signal import dlsim

    from workbench.plants.quarter_car import THESIS_CAR as car

    result = json.loads((quick / "result.json").read_text())
    k = np.array(result["extra"]["lq_gain"])  # on x_p = [zs - zu, zu - zr, zs', zu']
    A = np.array([[0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 0.0, 1.0],
                  [-car.Ks / car.Ms, 0.0, -car.Cs / car.Ms, car.Cs / car.Ms],
                  [car.Ks / car.Mu, -car.Kt / car.Mu, car.Cs / car.Mu, -car.Cs / car.Mu]])
    B = np.array([[0.0, 0.0], [0.0, -1.0], [-1.0 / car.Ms, 0.0], [1.0 / car.Mu, 0.0]])  # inputs [F, zr']
    h = 1e-3
    augmented = np.zeros((6, 6))
    augmented[:4, :4], augmented[:4, 4:] = A, B
    step = expm(augmented * h)
    Phi, Gamma = step[:4, :4], step[:4, 4:]
    closed = (Phi - np.outer(Gamma[:, 0], k), Gamma[:, 1:], (A[2] - B[2, 0] * k)[None, :], np.zeros((1, 1)), h)
    per_seed = result["extra"]["acceleration"]["lq_active"]
    for seed in range(2):
        road = _road(result, seed)
        _, acc, _ = dlsim(closed, road.zr_dot[:, None])
        for window, samples in WINDOW_SAMPLES.items():
            assert per_seed[window]["per_seed"][seed] == pytest.approx(np.sqrt(np.mean(acc[samples, 0] ** 2)),
                                                                       rel=1e-6), (seed, window)


def test_table_cells_are_the_rms_of_the_recorded_accelerations(quick):
    """Seed 0's cells against the seat accelerations of recording.rrd (every 10th sample, 100 Hz): decimating
    leaves the mean square of content below the 50 Hz Nyquist frequency unchanged, and the smooth schemes put
    almost none above it (clipped-optimal switching does, so it is left out). 2 % bounds what aliasing leaves."""
    from workbench.recording import read_scalars

    result = json.loads((quick / "result.json").read_text())
    t, acc = read_scalars(quick / "recording.rrd", "/suspension_lq/seat_acceleration", with_index=True)
    assert np.allclose(np.diff(t), 0.01)
    for column, row in enumerate(ROWS):  # logged in the order of ROWS
        if row == "clipped_optimal":
            continue
        for window, samples in WINDOW_SAMPLES.items():
            keep = (t >= samples.start * 1e-3 - 1e-9) & (t < samples.stop * 1e-3 - 1e-9)
            recorded = np.sqrt(np.mean(acc[keep, column] ** 2))
            assert result["extra"]["acceleration"][row][window]["per_seed"][0] == pytest.approx(recorded, rel=0.02), \
                (row, window)
