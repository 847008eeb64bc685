"""``identify gms`` on records the workbench did not make (issue 11 items 1, 3, 4 for GMS).

The records come from :mod:`workbench.testing.gms_reference`: a hybrid GMS mass written from the
equations in plain Python (Strang splitting, exact slip relaxation, 5x finer than the estimator), at
magnitudes far from the thesis', and LuGre friction for a mis-specified record.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.gms import search_region_from_record, velocity_noise_std
from identification.residuals import fit_percent
from workbench.cli import main
from workbench.experiment import ExperimentData
from workbench.plants.friction import GMSParameters, simulate_gms_mass
from workbench.plants.stribeck import StribeckParameters
from workbench.testing.gms_reference import GMSTruth, design_experiment, draw_truth, record, simulate_gms

HEAVY = GMSTruth(mass=30.0, C=300.0, F_S=30.0, F_C=20.0, V_S=5e-3, sigma_S=1.0, alpha=(0.6, 0.4), k=(2e5, 5e4))
"""A heavy stage: tens of kg, Coulomb friction of tens of N, two blocks (issue 11's first case)."""

LIGHT = GMSTruth(mass=2.0, C=40.0, F_S=1.6, F_C=0.9, V_S=1e-3, sigma_S=0.8, alpha=(1.0,), k=(3e4,))
"""A 2 kg mass with F_C = 0.9 N, above the thesis box's 0.6 N (issue 11's second case)."""


def library_params(truth: GMSTruth) -> GMSParameters:
    return GMSParameters(C=truth.C, alpha=truth.alpha, k=truth.k,
                         stribeck=StribeckParameters(truth.F_S, truth.F_C, truth.V_S, truth.sigma_S))


def as_data(rec) -> ExperimentData:
    return ExperimentData(t=rec.t, u=rec.u, y=rec.v, Ts=rec.Ts)


@pytest.fixture(scope="module", params=["heavy", "light"])
def case(request, tmp_path_factory):
    truth = {"heavy": HEAVY, "light": LIGHT}[request.param]
    rng = np.random.default_rng({"heavy": 11, "light": 12}[request.param])
    first, second = design_experiment(truth, rng), design_experiment(truth, rng)
    rec, fresh = record(truth, first, rng), record(truth, second, rng)
    path = tmp_path_factory.mktemp(request.param) / "record.csv"
    rec.write_csv(path)
    return truth, rec, fresh, path


def test_the_library_simulator_agrees_with_the_independent_one(case):
    truth, rec, _, _ = case
    library = simulate_gms_mass(library_params(truth), truth.mass, rec.u, rec.Ts, 10).v
    finer = simulate_gms(truth, rec.u, rec.Ts, 200)
    # two schemes of the same equations: apart by less than the noise, and the reference is converged
    assert np.sqrt(np.mean((library - rec.clean) ** 2)) < rec.noise_std
    assert np.sqrt(np.mean((finer - rec.clean) ** 2)) < 0.5 * rec.noise_std


def test_the_noise_level_and_the_region_come_from_the_record(case):
    truth, rec, _, _ = case
    assert velocity_noise_std(rec.v) == pytest.approx(rec.noise_std, rel=0.1)
    region = search_region_from_record(as_data(rec), truth.mass)
    for name, value in (("C", truth.C), ("F_S/F_C", truth.F_S / truth.F_C), ("F_C", truth.F_C), ("V_S", truth.V_S),
                        ("sigma_S", truth.sigma_S)):
        low, high = region.bounds[name]
        assert low < value < high, name
    assert all(region.bounds["k"][0] < k < region.bounds["k"][1] for k in truth.k)
    # nothing of the thesis' box is left: the ranges scale with the record
    assert region.bounds["F_C"][1] > truth.F_C > region.bounds["F_C"][0] > 0


def test_identify_gms_is_right_or_says_why(case, tmp_path):
    truth, rec, fresh, path = case
    out = tmp_path / "gms.json"
    code = main(["identify", "gms", "--data", str(path), "--mass", repr(truth.mass), "--blocks", "1,2",
                 "--json", str(out), "--seed", "1"])
    result = json.loads(out.read_text())
    assert code == (0 if result["success"] else 1)
    params = GMSParameters.from_vector(list(result["params"].values()))
    validation = fit_percent(fresh.v, simulate_gms_mass(params, truth.mass, fresh.u, fresh.Ts).v)
    if code == 0:
        assert params.stribeck.F_C == pytest.approx(truth.F_C, rel=0.05)
        assert validation >= 95.0
        assert result["diagnostics"]["rms_over_noise"] <= 1.2
    else:
        assert result["warnings"] and not result["success"]
    if not (result["checks"]["residuals_white"] and result["checks"]["residuals_independent_of_input"]):
        assert result["crb_std"] is None and not result["crb_std_valid"]


def test_lugre_friction_fitted_by_gms_is_not_validated(tmp_path, capsys):
    rng = np.random.default_rng(5)
    truth = LIGHT
    experiment = design_experiment(truth, rng)
    lugre = {"sigma_0": 3e4, "sigma_1": 2 * 0.5 * np.sqrt(3e4 * truth.mass), "F_S": truth.F_S, "F_C": truth.F_C,
             "V_S": truth.V_S, "sigma_S": truth.sigma_S}
    rec = record(truth, experiment, rng, lugre=lugre)
    path = tmp_path / "lugre.csv"
    rec.write_csv(path)
    out = tmp_path / "gms.json"
    code = main(["identify", "gms", "--data", str(path), "--mass", repr(truth.mass), "--blocks", "1,2",
                 "--json", str(out)])
    result = json.loads(out.read_text())
    assert code == 1 and not result["validated"] and result["warnings"]
    assert "another friction model" in " ".join(result["warnings"])
    assert "verdict: " in capsys.readouterr().out


def test_draws_cover_the_issue_distribution_and_are_seeded():
    a = [draw_truth(np.random.default_rng(s)) for s in range(40)]
    b = [draw_truth(np.random.default_rng(s)) for s in range(40)]
    assert a == b
    masses = np.array([t.mass for t in a])
    ratios = np.array([t.F_S / t.F_C for t in a])
    assert masses.min() >= 0.1 and masses.max() <= 100 and masses.max() / masses.min() > 100
    assert ratios.min() >= 1.1 and ratios.max() <= 3
    assert {t.blocks for t in a} == {1, 2, 3, 4}
    assert all(abs(sum(t.alpha) - 1) < 1e-12 for t in a)


def test_robustness_trial_reports_every_outcome_and_is_seeded():
    from identification.gms_fisher import gms_robustness_trial
    from identification.pso import PSOSettings

    swarm = PSOSettings(particles=16, iterations=8)
    one = gms_robustness_trial(np.random.default_rng(3), blocks=(1,), zoom=0, swarm=swarm)
    two = gms_robustness_trial(np.random.default_rng(3), blocks=(1,), zoom=0, swarm=swarm)
    one.pop("wall_time_s"), two.pop("wall_time_s")
    assert one == two
    assert one["exit_code"] == (0 if one["converged"] and one["validated"] else 1)
    assert one["exit_code"] == 0 or one["warnings"]
    assert one["F_C_error"] == pytest.approx(one["estimate"]["F_C"] / one["truth"]["F_C"] - 1)


def test_the_thesis_box_is_kept_exactly_and_record_coordinates_round_trip(case):
    from identification.gms import THESIS_REGION, search_bounds

    for blocks in (1, 4):
        for mine, thesis in zip(THESIS_REGION.box(blocks), search_bounds(blocks)):
            np.testing.assert_array_equal(mine, thesis)
    truth, rec, _, _ = case
    region = search_region_from_record(as_data(rec), truth.mass)
    params = library_params(truth)
    back = region.to_params(region.theta_of(params), truth.blocks)
    order = np.argsort(-np.asarray(truth.k))
    expected = np.concatenate([params.vector()[:5], np.asarray(truth.alpha)[order], np.asarray(truth.k)[order]])
    np.testing.assert_allclose(back.vector(), expected, rtol=1e-12)
    # every position of the unit cube is a valid model with F_S >= F_C
    lower, upper = region.box(3)
    for z in np.random.default_rng(0).random((50, lower.size)):
        model = region.to_params(lower + z * (upper - lower), 3)
        assert model.stribeck.F_S >= model.stribeck.F_C and abs(sum(model.alpha) - 1) < 1e-12


def _sweep_record(truth: GMSTruth, seed: int):
    """A slow force sweep (quasi-static sliding from rest to about 10 V_S and back, both directions)."""
    from workbench.testing.gms_reference import Experiment

    Ts, n = 1e-3, 3000
    t = np.arange(n) * Ts
    # the force that holds 10 V_S in steady sliding is F_C; a slow sine above F_S sweeps the speed up and down
    u = 1.15 * truth.F_S * np.sin(2 * np.pi * t / (n * Ts / 2))
    return record(truth, Experiment(Ts=Ts, u=u, noise_std=2e-4, peak_speed=0.0, notes=""), np.random.default_rng(seed))


def test_staged_levels_from_quasi_static_slides_match_the_truth():
    from identification.gms import staged_stribeck

    truth = GMSTruth(mass=0.5, C=5e3, F_S=4.0, F_C=2.5, V_S=0.02, sigma_S=1.2, alpha=(0.7, 0.3), k=(2e5, 4e4))
    levels = staged_stribeck(as_data(_sweep_record(truth, 7)), truth.mass)
    assert levels is not None and levels.windows >= 8
    st, rel = levels.stribeck, levels.relative_std
    # the independent record's truth within the fit's own uncertainty (4 std) plus 2 % for the neglected lag;
    # this sweep runs to about 50 V_S, so only F_C is determined (F_S, V_S are not asserted)
    assert rel["F_C"] < 0.01 and abs(st.F_C / truth.F_C - 1) <= 4 * rel["F_C"] + 0.02
    assert levels.consistent and levels.chi2_per_window < 2
    assert staged_stribeck(as_data(_sweep_record(truth, 7)), truth.mass) == levels  # deterministic


def test_staged_levels_say_when_the_slides_are_not_quasi_static():
    from identification.gms import staged_stribeck

    # a friction lag s/C of about a second, beside slides of about a second: F is far from s(|v|)
    truth = GMSTruth(mass=0.5, C=3.0, F_S=4.0, F_C=2.5, V_S=0.02, sigma_S=1.2, alpha=(0.7, 0.3), k=(2e5, 4e4))
    levels = staged_stribeck(as_data(_sweep_record(truth, 8)), truth.mass)
    assert levels is not None and not levels.consistent and levels.chi2_per_window > 2


def test_a_stribeck_seed_needs_a_record_region():
    from identification.gms import THESIS_REGION, identify_gms
    from workbench.errors import InputError

    rec = _sweep_record(LIGHT, 9)
    with pytest.raises(InputError, match="stribeck_seed"):
        identify_gms(as_data(rec), LIGHT.mass, [1], np.random.default_rng(0), region=THESIS_REGION,
                     stribeck_seed=StribeckParameters(1.6, 0.9, 1e-3, 0.8))
