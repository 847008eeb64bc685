"""The smoothed GMS model and its NLP: convergence to the hybrid model, parameter recovery, honesty, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from identification.gms import GMSFit, search_bounds, to_params
from identification.gms_fisher import stick_slip_force
from identification.gms_nlp import NLPSettings, identify_gms_nlp, polish_gms, smooth_simulate, smoothing_gap, theta_of
from identification.pso import PSOResult
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.plants.friction import THESIS_GMS, GMSParameters, simulate_gms_mass
from workbench.plants.stribeck import THESIS_STRIBECK

TS = 1e-3
TWO_BLOCKS = GMSParameters(C=24.0, alpha=(0.6, 0.4), k=(1.0e4, 0.4e4), stribeck=THESIS_STRIBECK)


def record(n=1000, seed=1):
    return stick_slip_force(np.random.default_rng(seed), n * TS, TS, 1.3, 0.05, 0.1)


def test_smoothed_model_tends_to_the_hybrid_one():
    u = record(600)
    gaps = smoothing_gap(THESIS_GMS, 1.0, u, TS, (0.1, 0.01, 3e-4))
    hybrid = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    assert gaps[0.1] > gaps[0.01] > gaps[3e-4]
    assert gaps[3e-4] < 1e-3 * np.sqrt(np.mean(hybrid ** 2))  # within 0.1 % of the velocity's RMS


def test_nlp_recovers_a_smooth_models_parameters_from_noise_free_data():
    eps = 0.03
    u = record(1000)
    v = smooth_simulate(TWO_BLOCKS, 1.0, u, TS, eps)
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    lower, upper = search_bounds(2)
    true = theta_of(TWO_BLOCKS)
    start = np.clip(true + 0.01 * (upper - lower) * np.random.default_rng(5).standard_normal(true.size), lower, upper)
    assert np.max(np.abs(start / true - 1)) > 0.01  # a real perturbation
    fit = identify_gms_nlp(data, 1.0, 2, np.random.default_rng(0), NLPSettings(schedule=(eps,), max_nfev=60, ftol=1e-12),
                           initial=[start])
    np.testing.assert_allclose(fit.params.vector(), TWO_BLOCKS.vector(), rtol=1e-5)
    assert fit.smooth_cost < 1e-20
    # the data came from the smoothed model, which the hybrid one does not reproduce exactly: said, not hidden
    assert fit.cost > 1e3 * fit.smooth_cost and not fit.success and "contradicts" in fit.message


def test_polish_never_reports_a_worse_hybrid_cost_than_its_pso_start():
    u = record(500)
    rng = np.random.default_rng(2)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v + 1e-4 * rng.standard_normal(u.size)
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    lower, upper = search_bounds(4)
    theta = lower + 0.5 * (upper - lower)
    swarm = PSOResult(x=theta, fun=np.nan, history=np.array([np.nan]), nfev=1, positions=theta[None, :])
    start = GMSFit(blocks=4, params=THESIS_GMS, cost=np.nan, swarm=swarm)
    fit = polish_gms(data, 1.0, start, NLPSettings(schedule=(0.01,), max_nfev=6))
    hybrid_start = float(np.mean((simulate_gms_mass(to_params(theta, 4), 1.0, u, TS).v - v) ** 2))
    assert fit.start_cost == pytest.approx(hybrid_start, rel=1e-12)
    assert fit.cost <= hybrid_start
    reported = float(np.mean((simulate_gms_mass(fit.params, 1.0, u, TS).v - v) ** 2))
    assert fit.cost == pytest.approx(reported, rel=1e-9)  # the reported cost is the hybrid model's
    assert fit.success == (fit.cost < hybrid_start and fit.cost <= 1.5 * fit.smooth_cost)
    assert ("lowered by the polish" in fit.message) or ("NOT lowered" in fit.message)


def test_multistart_is_seeded():
    u = record(300)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    settings = NLPSettings(schedule=(0.03,), starts=2, screening=6, max_nfev=4)
    a = identify_gms_nlp(data, 1.0, 1, np.random.default_rng(7), settings)
    b = identify_gms_nlp(data, 1.0, 1, np.random.default_rng(7), settings)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.cost == b.cost and len(a.starts) == 2 and a.nfev <= 2 * 4 and a.screened == 6


@pytest.mark.parametrize("kwargs, fragment", [
    ({"schedule": (0.01, 0.1)}, "decrease"), ({"schedule": (0.0,)}, "eps"), ({"starts": 0}, "starts"),
    ({"tolerance": 0.5}, "tolerance"), ({"starts": 5, "screening": 3}, "screening"),
])
def test_bad_settings(kwargs, fragment):
    with pytest.raises(InputError, match=fragment):
        NLPSettings(**kwargs)


def test_bad_problems():
    u = record(200)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    with pytest.raises(InputError, match="mass"):
        identify_gms_nlp(data, 0.0, 1, np.random.default_rng(0))
    with pytest.raises(InputError, match="n_blocks"):
        identify_gms_nlp(data, 1.0, 11, np.random.default_rng(0))
    one_way = ExperimentData(data.t, u, np.abs(v) + 1e-3, TS)
    with pytest.raises(InputError, match="never reverses"):
        identify_gms_nlp(one_way, 1.0, 1, np.random.default_rng(0))
    with pytest.raises(InputError, match="initial"):
        identify_gms_nlp(data, 1.0, 1, np.random.default_rng(0), initial=np.zeros((1, 3)))
