"""``workbench reproduce gms-block-count --quick`` end to end, and the study's block algebra and decision rule."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.gms_fisher import stick_slip_force
from studies._common import StudyContext
from studies.gms_block_count import (QUICK, GMSBlockCountSettings, band, decide, merge_blocks, split_block,
                                     truth_with_blocks)
from workbench.cli import main
from workbench.errors import InputError
from workbench.plants.friction import THESIS_GMS, GMSParameters, simulate_gms_mass
from workbench.recording import read_summary


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "gms-block-count", "--quick", "--out", str(out)]) == 0
    return out / "gms-block-count"


def _force():
    return stick_slip_force(np.random.default_rng(5), 1.0, 1e-3, 1.3, 0.05, 0.3)


def test_split_block_is_the_same_hybrid_model():
    u = _force()
    reference = simulate_gms_mass(THESIS_GMS, 1.0, u, 1e-3)
    assert split_block(THESIS_GMS).alpha == (0.125, 0.125, 0.25, 0.25, 0.25)
    assert split_block(THESIS_GMS).k == (5e3, 5e3, 7e3, 5e3, 3e3)
    for blocks in (5, 6):
        split = truth_with_blocks(THESIS_GMS, blocks)
        assert split.n_blocks == blocks and sum(split.alpha) == pytest.approx(1.0)
        result = simulate_gms_mass(split, 1.0, u, 1e-3)
        np.testing.assert_allclose(result.v, reference.v, rtol=0, atol=1e-12)
        # the friction force is the sum over blocks: the same stick/slip history overall
        np.testing.assert_array_equal(result.slipping.any(axis=0), reference.slipping.any(axis=0))


def test_a_split_that_does_not_halve_the_stiffness_changes_the_model():
    """Control for the test above: two halves of alpha with the full k each double the presliding stiffness."""
    u = _force()
    wrong = GMSParameters(C=THESIS_GMS.C, alpha=(0.125, 0.125, 0.25, 0.25, 0.25), k=(1e4, 1e4, 7e3, 5e3, 3e3),
                          stribeck=THESIS_GMS.stribeck)
    difference = simulate_gms_mass(wrong, 1.0, u, 1e-3).v - simulate_gms_mass(THESIS_GMS, 1.0, u, 1e-3).v
    assert np.max(np.abs(difference)) > 1e-4  # above the study's noise


def test_merge_keeps_total_share_and_stiffness():
    for blocks in (1, 2, 3):
        merged = merge_blocks(THESIS_GMS, blocks)
        assert merged.n_blocks == blocks
        assert sum(merged.alpha) == pytest.approx(1.0)
        assert sum(merged.k) == pytest.approx(sum(THESIS_GMS.k))
    assert merge_blocks(THESIS_GMS, 2).k == pytest.approx((1.7e4, 0.8e4))
    assert truth_with_blocks(THESIS_GMS, 4) is THESIS_GMS
    with pytest.raises(InputError, match="blocks"):
        merge_blocks(THESIS_GMS, 5)


def test_band_is_the_spread_of_the_noise_floor():
    """Monte-Carlo: the relative std of a mean of N squared Gaussian samples is sqrt(2/N)."""
    rng = np.random.default_rng(0)
    n = 400
    floors = np.mean(rng.standard_normal((4000, n)) ** 2, axis=1)
    assert band(n, 1.0) - 1 == pytest.approx(np.std(floors), rel=0.05)
    assert band(n, 3.0) - 1 == pytest.approx(3 * np.std(floors), rel=0.05)


def test_decision_rule():
    upper = 1.05
    clear = decide({1: 9.0, 2: 3.0, 3: 1.2, 4: 1.01, 5: 0.99, 6: 1.0}, upper)
    assert clear["chosen"] == 4 and clear["four_clear"] and clear["chosen_5pct"] == 4
    early = decide({1: 9.0, 2: 3.0, 3: 1.03, 4: 1.01, 5: 0.99, 6: 1.0}, upper)
    assert early["chosen"] == 3 and not early["four_clear"]
    unreached = decide({1: 40.0, 2: 30.0, 3: 20.0, 4: 30.0, 5: 31.0, 6: 21.0}, upper)
    assert unreached["chosen"] is None and not unreached["four_clear"] and unreached["chosen_5pct"] == 3
    gap = decide({1: 9.0, 2: 3.0, 3: 2.0, 4: 1.01, 5: 1.2, 6: 1.0}, upper)
    assert gap["chosen"] == 4 and not gap["four_clear"]  # 5 blocks not inside the band


def test_bad_settings():
    with pytest.raises(InputError, match="block_counts"):
        GMSBlockCountSettings(block_counts=(4, 2))
    with pytest.raises(InputError, match="block_counts"):
        GMSBlockCountSettings(block_counts=(0, 1))
    with pytest.raises(InputError, match="seeds"):
        GMSBlockCountSettings(seeds=0)
    with pytest.raises(InputError, match="band_sigmas"):
        GMSBlockCountSettings(band_sigmas=float("nan"))


def test_reported_costs_are_the_hybrid_simulations(quick):
    """Rebuild the stick-slip record from the study's seeds and recompute eq. 5.71 for every stored model."""
    result = json.loads((quick / "result.json").read_text())
    main_record = result["extra"]["stick-slip"]
    context = StudyContext(name="gms-block-count", folder=quick, seed=0, quick=True, recording=None)
    u = stick_slip_force(context.rng(0), QUICK.duration, QUICK.Ts, QUICK.amplitude, QUICK.push_time, QUICK.rest_time)
    truth = simulate_gms_mass(THESIS_GMS, QUICK.mass, u, QUICK.Ts)
    v = truth.v + QUICK.noise_std * context.rng(1).standard_normal(u.size)
    floor = float(np.mean((v - truth.v) ** 2))
    assert main_record["floor"] == pytest.approx(floor, rel=1e-12)
    assert floor == pytest.approx(QUICK.noise_std ** 2, rel=0.2)
    for method, per_block in main_record["runs"].items():
        for blocks, rows in per_block.items():
            assert len(rows) == QUICK.seeds
            for row in rows:
                params = GMSParameters.from_vector(list(row["params"].values()))
                assert params.n_blocks == int(blocks)
                cost = float(np.mean((simulate_gms_mass(params, QUICK.mass, u, QUICK.Ts).v - v) ** 2))
                assert cost == pytest.approx(row["cost"], rel=1e-6)
                assert row["cost_over_floor"] == pytest.approx(cost / floor, rel=1e-6)


def test_nested_and_truth_seeded_properties(quick):
    result = json.loads((quick / "result.json").read_text())
    for record in ("stick-slip", "random force"):
        res = result["extra"][record]
        truth_seeded = res["best_ratio"]["truth-seeded"]
        for blocks, ratio in truth_seeded.items():
            if int(blocks) >= 4:  # the start is the true model itself: never above the floor
                assert ratio <= 1.0 + 1e-9
        assert res["band_upper"] == pytest.approx(1 + QUICK.band_sigmas * np.sqrt(2 / res["n_samples"]))
    main_record = result["extra"]["stick-slip"]
    nested = [main_record["best_ratio"]["nested NLP"][str(b)] for b in QUICK.block_counts]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(nested, nested[1:]))
    runs = main_record["runs"]
    for b in map(str, QUICK.block_counts):  # the nested NLP keeps the best of the swarm and the multi-start NLP
        assert len(runs["PSO"][b]) == QUICK.swarm_seeds and len(runs["NLP"][b]) == QUICK.seeds
        for seed, chained in enumerate(runs["nested NLP"][b]):
            same_seed = [r["cost"] for m in ("PSO", "NLP") for r in runs[m][b] if r["seed"] == seed]
            assert chained["cost"] <= min(same_seed) * (1 + 1e-12)


def test_table_figure_and_recording(quick):
    result = json.loads((quick / "result.json").read_text())
    assert result["settings"]["block_counts"] == list(QUICK.block_counts)
    assert any("four blocks a clear choice" in c["name"] for c in result["checks"])
    assert (quick / "block_count.png").stat().st_size > 10_000
    summary = read_summary(quick / "recording.rrd")
    assert summary["/gms_block_count/stick-slip/J_over_floor_by_blocks/PSO"] == len(QUICK.block_counts)
    assert summary["/gms_block_count/random_force/J_over_floor_by_blocks/truth-seeded"] == len(QUICK.block_counts)
    assert summary["/gms_block_count/stick-slip/pso_history/blocks_4/seed_0"] == QUICK.swarm.iterations + 1
    assert summary["/gms_block_count/stick-slip/nlp_stages/blocks_4/seed_0/start_0"] == len(QUICK.nlp.schedule)
    assert summary["/gms_block_count/stick-slip/velocity"] > 0
