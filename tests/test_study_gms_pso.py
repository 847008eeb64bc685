"""``workbench reproduce gms-pso --quick`` end to end, and the swarm's parameter map."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.gms import search_bounds, to_params
from studies.gms_pso import THESIS_TABLE_5_1
from workbench.cli import main
from workbench.plants.friction import THESIS_GMS
from workbench.recording import read_summary


@pytest.fixture(scope="module")
def gms_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "gms-pso", "--quick", "--out", str(out)]) == 0
    return out / "gms-pso"


def test_table_5_1_and_the_noise_floor(gms_quick):
    result = json.loads((gms_quick / "result.json").read_text())
    for name, (identified, true) in THESIS_TABLE_5_1.items():
        entry = result["tables"]["5.1"][name]
        assert entry["identified"]["thesis"] == identified and entry["true"]["thesis"] == true
        assert isinstance(entry["identified"]["ours"], float)
    floor = result["extra"]["noise_floor"]
    # the cost of the true parameters on noisy data is the noise variance (1e-4 m/s)^2 within sampling error
    assert floor == pytest.approx(1e-8, rel=0.2)
    for history in result["extra"]["J_history"].values():
        assert np.all(np.diff(history) <= 0) and history[-1] >= 0.9 * floor
    assert (gms_quick / "fig_5_9_pso.png").stat().st_size > 10_000
    summary = read_summary(gms_quick / "recording.rrd")
    assert summary["/gms_pso/J_per_iteration/blocks_4"] == 7


def test_swarm_position_maps_to_valid_gms_parameters():
    rng = np.random.default_rng(0)
    for blocks in (1, 4, 6):
        lower, upper = search_bounds(blocks)
        for _ in range(20):
            params = to_params(lower + rng.random(lower.size) * (upper - lower), blocks)
            assert params.n_blocks == blocks
            assert sum(params.alpha) == pytest.approx(1.0)
            assert np.all(np.diff(params.k) <= 0)  # sorted by decreasing stiffness
            assert params.stribeck.F_C <= params.stribeck.F_S


def test_true_parameters_map_back_exactly():
    theta = np.concatenate([[THESIS_GMS.C, THESIS_GMS.stribeck.F_S, THESIS_GMS.stribeck.F_C,
                             np.log10(THESIS_GMS.stribeck.V_S), THESIS_GMS.stribeck.sigma_S],
                            THESIS_GMS.alpha, np.log10(THESIS_GMS.k)])
    np.testing.assert_allclose(to_params(theta, 4).vector(), THESIS_GMS.vector(), rtol=1e-12)


def test_identifiability_report(gms_quick):
    result = json.loads((gms_quick / "result.json").read_text())
    crb = result["extra"]["identifiability"]
    assert set(crb["crb_std"]) == set(THESIS_GMS.names())
    assert 0 <= crb["rank"] <= crb["dimension"] == len(THESIS_GMS.names()) - 1
    for name, std in crb["crb_std"].items():
        relative = crb["crb_relative_std"][name]
        assert (std is None) == (relative is None)
        if std is not None:
            assert std == pytest.approx(relative * abs(dict(zip(THESIS_GMS.names(), THESIS_GMS.vector()))[name]))
    sweep = result["extra"]["identifiability_sweep"]
    assert len(sweep) == 2 and sweep[0]["stick_fraction"] < sweep[1]["stick_fraction"]  # longer rests, more sticking
    assert "Identifiability against the input (stick-slip force; CRB std in % per parameter)" in result["comparisons"]
