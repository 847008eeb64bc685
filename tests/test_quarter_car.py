"""Quarter car (thesis eq. 4.1-4.4): validation, the RK4 step against the matrix exponential, symbolic use."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sl

from workbench.errors import InputError
from workbench.plants.quarter_car import (
    THESIS_CAR,
    TO_THESIS_ORDER,
    QuarterCarParameters,
    quarter_car_derivative,
    quarter_car_step,
    seat_acceleration,
    state_space,
    thesis_state_space,
)


@pytest.mark.parametrize("field, value", [("Ms", 0.0), ("Mu", -62.0), ("Ks", float("nan")), ("Kt", float("inf")),
                                          ("Cs", -1.0), ("Ms", True), ("Ks", "1e4")])
def test_non_physical_parameters_are_rejected_naming_the_field(field, value):
    with pytest.raises(InputError, match=rf"QuarterCarParameters\.{field}"):
        QuarterCarParameters(**{field: value})


def test_thesis_matrices_match_the_equations_of_motion():
    # A, b, e are typed from eq. 4.4; the derivative from eq. 4.1-4.2: two independent transcriptions
    A, b, e = thesis_state_space(THESIS_CAR)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, F, zr_dot = rng.normal(size=4), rng.normal() * 500, rng.normal()
        xp = x[list(TO_THESIS_ORDER)]
        expected = A @ xp + b * F + e * zr_dot
        got = np.array(quarter_car_derivative(x, F, zr_dot, THESIS_CAR))[list(TO_THESIS_ORDER)]
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)
        assert seat_acceleration(x, F, THESIS_CAR) == pytest.approx(got[2], rel=1e-12)


def test_rk4_step_matches_the_exact_zero_order_hold_map():
    A, b, e = state_space(THESIS_CAR)
    h = 1e-3
    block = np.zeros((6, 6))
    block[:4, :4], block[:4, 4], block[:4, 5] = A, b, e
    E = sl.expm(block * h)
    x = np.array([0.01, -0.2, 0.003, 0.5])
    F, zr_dot = 300.0, 0.1
    exact = E[:4, :4] @ x + E[:4, 4] * F + E[:4, 5] * zr_dot
    # RK4 local error ~ (h w)^5 / 120 |x| with h w = 0.065 (wheel hop): ~1e-8 relative
    np.testing.assert_allclose(quarter_car_step(x, F, zr_dot, THESIS_CAR, h), exact, rtol=2e-8, atol=1e-12)


def test_free_oscillation_frequencies_match_the_two_mass_closed_form():
    p = THESIS_CAR
    # det(K - w^2 M) = 0 for the undamped two-mass system, solved as a quadratic in w^2
    a, bq, c = p.Ms * p.Mu, -(p.Ks * (p.Ms + p.Mu) + p.Kt * p.Ms), p.Ks * p.Kt
    w2 = np.sort(np.roots([a, bq, c]).real)
    np.testing.assert_allclose(p.natural_frequencies(), np.sqrt(w2) / (2 * np.pi), rtol=1e-10)
    assert 0.7 < p.natural_frequencies()[0] < 0.9 and 10 < p.natural_frequencies()[1] < 11


def test_symbolic_step_equals_numeric_step():
    X, F, Z = ca.SX.sym("x", 4), ca.SX.sym("F"), ca.SX.sym("z")
    fun = ca.Function("f", [X, F, Z], [quarter_car_step(X, F, Z, THESIS_CAR, 1e-3)])
    x = np.array([0.02, 0.1, -0.001, -0.3])
    np.testing.assert_allclose(np.array(fun(x, 120.0, -0.05)).ravel(),
                               quarter_car_step(x, 120.0, -0.05, THESIS_CAR, 1e-3), rtol=1e-14, atol=1e-15)


def test_scaled_copy_and_unknown_field():
    heavy = THESIS_CAR.scaled(Ms=1.3)
    assert heavy.Ms == pytest.approx(1.3 * 504.5) and heavy.Ks == THESIS_CAR.Ks
    with pytest.raises(InputError, match="no field"):
        THESIS_CAR.scaled(M=2.0)
