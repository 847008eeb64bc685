"""Sensitivities, Fisher information and Cramer-Rao bounds of the GMS parameters."""

from __future__ import annotations

import numpy as np
import pytest

from identification.gms_fisher import cramer_rao, identifiability, sensitivities, stick_slip_force
from identification.gms_nlp import smooth_simulate
from workbench.errors import InputError
from workbench.plants.friction import THESIS_GMS, GMSParameters

TS = 1e-3


def test_sensitivities_match_central_differences_of_the_smoothed_model():
    u = stick_slip_force(np.random.default_rng(3), 0.4, TS, 1.3, 0.05, 0.1)
    eps = 0.01
    _, S = sensitivities(THESIS_GMS, 1.0, u, TS, eps)
    base = THESIS_GMS.vector()
    for j in range(base.size):
        step = 1e-6 * base[j]
        plus, minus = base.copy(), base.copy()
        plus[j] += step
        minus[j] -= step
        # alpha off the simplex is fine for the model equations; build the parameters without validation
        fd = (_velocity(plus, u, eps) - _velocity(minus, u, eps)) / (2 * step)
        scale = np.linalg.norm(S[:, j])
        assert scale > 0
        assert np.linalg.norm(fd - S[:, j]) <= 1e-5 * scale, THESIS_GMS.names()[j]


def _velocity(vector, u, eps):
    params = object.__new__(GMSParameters)  # skip sum(alpha) = 1: derivatives are taken off the simplex too
    n = (vector.size - 5) // 2
    from workbench.plants.stribeck import StribeckParameters
    for name, value in (("C", vector[0]), ("alpha", tuple(vector[5:5 + n])), ("k", tuple(vector[5 + n:])),
                        ("stribeck", StribeckParameters(*vector[1:5]))):
        object.__setattr__(params, name, value)
    return smooth_simulate(params, 1.0, u, TS, eps)


def test_constrained_cramer_rao_matches_the_kkt_inverse():
    rng = np.random.default_rng(0)
    values = THESIS_GMS.vector()
    S = rng.standard_normal((400, values.size)) / values  # full-rank sensitivities, relative scale 1
    sigma = 0.05
    std, condition, rank, _ = cramer_rao(S, values, sigma, 4)
    # independent: the constrained CRB is the top-left block of the inverse of [[F, c], [c^T, 0]]
    fisher = S.T @ S / sigma ** 2
    c = np.zeros(values.size)
    c[5:9] = 1.0  # d(sum alpha) / d theta
    kkt = np.block([[fisher, c[:, None]], [c[None, :], np.zeros((1, 1))]])
    cov = np.linalg.inv(kkt)[:-1, :-1]
    np.testing.assert_allclose(std, np.sqrt(np.diag(cov)), rtol=1e-8)
    assert rank == values.size - 1 and np.isfinite(condition)
    # the alphas' covariance sums to zero: sum alpha_i = 1 is known exactly
    assert abs(cov[5:9, 5:9].sum()) < 1e-10 * np.trace(cov[5:9, 5:9])


def test_unidentifiable_direction_gets_an_infinite_bound():
    values = THESIS_GMS.vector()
    S = np.random.default_rng(1).standard_normal((300, values.size)) / values
    S[:, 0] = 0.0  # C has no effect on the output
    std, condition, rank, _ = cramer_rao(S, values, 0.05, 4)
    assert not np.isfinite(std[0]) and np.all(np.isfinite(std[1:5])) and rank == values.size - 2
    assert condition == np.inf


def test_longer_rests_make_the_mass_stick_longer():
    fractions = []
    for rest in (0.02, 0.3):
        u = stick_slip_force(np.random.default_rng(4), 1.5, TS, 1.3, 0.05, rest)
        fractions.append(identifiability(THESIS_GMS, 1.0, u, TS, 1e-4).stick_fraction)
    assert fractions[0] < fractions[1]


def test_stick_slip_force_is_seeded_and_bounded():
    a = stick_slip_force(np.random.default_rng(9), 1.2, TS, 1.3, 0.05, 0.1)
    b = stick_slip_force(np.random.default_rng(9), 1.2, TS, 1.3, 0.05, 0.1)
    np.testing.assert_array_equal(a, b)
    assert a.size == 1200 and np.max(np.abs(a)) <= 1.3
    cycles = a.reshape(-1, 150)  # 50 ms push, 100 ms rest
    assert np.all(np.abs(cycles[:, :50]) >= 0.7 * 1.3 - 1e-12) and np.all(np.abs(cycles[:, 50:]) <= 0.1)
    assert np.all(cycles == cycles[:, [0] * 50 + [50] * 100])  # each level held
    with pytest.raises(InputError, match="rest_time"):
        stick_slip_force(np.random.default_rng(0), 1.0, TS, 1.3, 0.05, -1.0)


def test_hybrid_ad_equals_differences_too_small_to_move_an_event():
    from identification.gms_fisher import sensitivity_comparison

    u = stick_slip_force(np.random.default_rng(3), 0.3, TS, 1.3, 0.05, 0.1)
    result = sensitivity_comparison(THESIS_GMS, 1.0, u, TS, relative_steps=(1e-2, 1e-7))
    assert result["names"] == list(THESIS_GMS.names())
    # C and the stiffnesses move no event at a 1e-7 relative step on this short record
    for name in ("C", "k_1", "k_4"):
        assert result["hybrid_ad_vs_fd"][name][1] < 1e-4
    # the smoothed sensitivities are finite and compared on the same footing
    assert all(np.isfinite(v).all() for v in result["smoothed_vs_fd"].values())
