"""``workbench reproduce pso-vs-nlp --quick`` end to end: every method scored on the hybrid model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.gms_fisher import stick_slip_force
from studies._common import StudyContext
from studies.pso_vs_nlp import METHODS, QUICK
from workbench.cli import main
from workbench.plants.friction import THESIS_GMS, GMSParameters, simulate_gms_mass
from workbench.recording import read_summary


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "pso-vs-nlp", "--quick", "--out", str(out)]) == 0
    return out / "pso-vs-nlp"


def test_every_method_and_seed_is_scored_on_the_hybrid_model(quick):
    result = json.loads((quick / "result.json").read_text())
    runs, floor = result["extra"]["runs"], result["extra"]["noise_floor"]
    # the noise floor is the noise variance (1e-4 m/s)^2 within sampling error
    assert floor == pytest.approx(QUICK.noise_std ** 2, rel=0.2)
    for method in METHODS:
        assert [r["seed"] for r in runs[method]] == list(range(QUICK.seeds))
        for r in runs[method]:
            assert r["cost"] == pytest.approx(r["cost_over_floor"] * floor)
            assert r["success"] == (r["cost"] <= 1.5 * floor)
            errors = np.array(list(r["errors"].values()))
            assert np.all(np.isfinite(errors))
    for pso, polished in zip(runs["PSO"], runs["PSO+NLP"]):
        assert polished["cost"] <= pso["cost"] * (1 + 1e-12)  # a polish never reports a worse hybrid cost
        assert polished["rollouts"] >= pso["rollouts"]


def test_reported_cost_is_the_hybrid_simulations(quick):
    """Rebuild the record from the study's seeds, re-simulate each NLP model and recompute eq. 5.71."""
    result = json.loads((quick / "result.json").read_text())
    context = StudyContext(name="pso-vs-nlp", folder=quick, seed=0, quick=True, recording=None)
    u = stick_slip_force(context.rng(0), QUICK.duration, QUICK.Ts, QUICK.amplitude, QUICK.push_time, QUICK.rest_time)
    v = simulate_gms_mass(THESIS_GMS, QUICK.mass, u, QUICK.Ts).v + QUICK.noise_std * context.rng(1).standard_normal(u.size)
    for r in result["extra"]["runs"]["NLP"]:
        params = GMSParameters.from_vector(list(r["params"].values()))
        cost = float(np.mean((simulate_gms_mass(params, QUICK.mass, u, QUICK.Ts).v - v) ** 2))
        assert cost == pytest.approx(r["cost"], rel=1e-6)


def test_table_figure_and_recording(quick):
    result = json.loads((quick / "result.json").read_text())
    table = result["tables"]["5.1 (identified, median over seeds)"]
    assert table["C"]["PSO"]["thesis"] == 26.0 and isinstance(table["C"]["NLP"]["ours"], float)
    assert set(result["comparisons"]["PSO vs NLP vs PSO+NLP (hybrid-model cost)"]["rows"]) == set(METHODS)
    assert (quick / "pso_vs_nlp.png").stat().st_size > 10_000
    summary = read_summary(quick / "recording.rrd")
    assert summary["/pso_vs_nlp/J_over_floor/NLP"] == QUICK.seeds
    assert summary["/pso_vs_nlp/velocity"] > 0
