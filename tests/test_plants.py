"""Contract tests of the torsional chain (thesis eq. 2.1-2.2) and the two-mass plant (eq. 3.1-3.4).

Every expected value is computed here independently: the matrices from the torque balance of each
mass (conftest), the transfer function from the mechanical impedance ladder, Jacobians by central
finite differences.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from conftest import chain_matrices_by_hand, chain_vector_to_lists, ladder_frequency_response

from workbench.errors import InputError
from workbench.plants.torsional import (
    THESIS_RATIO_1_1,
    THESIS_RATIO_1_3,
    ChainParameters,
    TwoMassParameters,
    chain_param_names,
    numeric_matrices,
    torsional_chain,
    transfer_function,
    two_mass_from_transfer_function,
    two_mass_model,
    two_mass_transfer_function_coefficients,
)

N_MASSES = (2, 3, 4)


def random_chain(rng, n_masses) -> ChainParameters:
    """Random positive chain parameters around the ECP 205's magnitudes (spread of 10x)."""
    J = 2e-3 * 10 ** rng.uniform(-0.5, 0.5, n_masses)
    C = 1e-3 * 10 ** rng.uniform(-0.5, 0.5, n_masses)
    K = 0.8 * 10 ** rng.uniform(-0.5, 0.5, n_masses - 1)
    return ChainParameters(tuple(J), tuple(C), tuple(K))


def strip_leading_zeros(coefficients, rtol=1e-12):
    c = np.atleast_1d(np.squeeze(np.asarray(coefficients, dtype=float)))
    scale = np.max(np.abs(c))
    first = int(np.flatnonzero(np.abs(c) > rtol * scale)[0])
    return c[first:]


# ---------------------------------------------------------------------------------------------
# Matrices
# ---------------------------------------------------------------------------------------------

def test_two_mass_matrices_equal_eq_3_1_literally():
    """Eq. 3.1-3.2 typed in element by element for the 1:1 plant."""
    J1, C1, J2, C2, K1 = THESIS_RATIO_1_1.vector()
    A_thesis = np.array([
        [-C1 / J1, -1 / J1, 0.0],
        [1 / K1, 0.0, -1 / K1],
        [0.0, 1 / J2, -C2 / J2],
    ])
    A, B, C, D = numeric_matrices(two_mass_model(), THESIS_RATIO_1_1)
    np.testing.assert_allclose(A, A_thesis, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(B, [[1 / J1], [0.0], [0.0]])
    np.testing.assert_array_equal(C, [[1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(D, [[0.0]])


@pytest.mark.parametrize("n_masses", N_MASSES)
def test_chain_matrices_match_torque_balance(n_masses, rng):
    params = random_chain(rng, n_masses)
    model = torsional_chain(n_masses)
    A, B, C, D = numeric_matrices(model, params)
    A_ref, B_ref, C_ref = chain_matrices_by_hand(params.inertia, params.damping, params.compliance)
    assert A.shape == (2 * n_masses - 1, 2 * n_masses - 1)
    np.testing.assert_allclose(A, A_ref, rtol=1e-14, atol=0)
    np.testing.assert_allclose(B, B_ref, rtol=1e-14, atol=0)
    np.testing.assert_array_equal(C, C_ref)
    np.testing.assert_array_equal(D, np.zeros((1, 1)))


@pytest.mark.parametrize("n_masses", N_MASSES)
def test_chain_f_and_h_are_the_linear_maps(n_masses, rng):
    params = random_chain(rng, n_masses)
    model = torsional_chain(n_masses)
    A_ref, B_ref, C_ref = chain_matrices_by_hand(params.inertia, params.damping, params.compliance)
    x = rng.standard_normal(model.nx)
    u = rng.standard_normal(1)
    xdot = np.array(model.f(x, u, params.vector())).ravel()
    y = np.array(model.h(x, u, params.vector())).ravel()
    np.testing.assert_allclose(xdot, A_ref @ x + B_ref @ u, rtol=1e-13, atol=1e-13 * np.max(np.abs(A_ref @ x)))
    np.testing.assert_allclose(y, C_ref @ x, rtol=1e-15)


@pytest.mark.parametrize("n_masses", N_MASSES)
def test_chain_names_units_and_sizes(n_masses):
    model = torsional_chain(n_masses)
    assert model.nx == 2 * n_masses - 1 and model.nu == 1 and model.ny == 1
    assert model.np == 3 * n_masses - 1
    assert model.param_names == chain_param_names(n_masses)
    assert model.param_names[:4] == ("J1", "C1", "J2", "C2")
    assert model.param_names[-1] == f"K{n_masses - 1}"
    assert model.state_names[0] == "w1" and model.state_names[1] == "tau1"
    assert model.state_names[-1] == f"w{n_masses}"
    assert len(model.state_units) == model.nx and len(model.param_units) == model.np
    assert model.output_names == ("w1",)


@pytest.mark.parametrize("n_masses", [1, 0, 2.5, -3])
def test_chain_rejects_bad_mass_count(n_masses):
    with pytest.raises(InputError, match="n_masses"):
        torsional_chain(n_masses)


# ---------------------------------------------------------------------------------------------
# Transfer function (eq. 3.4) and DC gain
# ---------------------------------------------------------------------------------------------

def ladder_two_mass_polynomials(p: TwoMassParameters):
    """``w1/u`` for two masses as polynomials, from the impedance ladder with numpy polynomial algebra.

    ``Z2 = J2 s + C2``, ``Z1 = J1 s + C1 + Z2 / (K1 s Z2 + 1)``, so
    ``G = (K1 s Z2 + 1) / ((J1 s + C1)(K1 s Z2 + 1) + Z2)``.
    """
    Z2 = np.array([p.J2, p.C2])
    shaft = np.polyadd(p.K1 * np.polymul([1.0, 0.0], Z2), [1.0])
    den = np.polyadd(np.polymul([p.J1, p.C1], shaft), Z2)
    return shaft / den[0], den / den[0]


@pytest.mark.parametrize("params", [THESIS_RATIO_1_1, THESIS_RATIO_1_3], ids=["1:1", "1:3"])
def test_transfer_function_equals_eq_3_4_and_ladder(params):
    num_34, den_34 = two_mass_transfer_function_coefficients(params)
    num_ladder, den_ladder = ladder_two_mass_polynomials(params)
    tf = transfer_function(params)
    num_tf = strip_leading_zeros(tf.num[0][0])
    den_tf = strip_leading_zeros(tf.den[0][0])
    num_tf, den_tf = num_tf / den_tf[0], den_tf / den_tf[0]
    # the independent closed form agrees with eq. 3.4 as written out by the library
    np.testing.assert_allclose(num_34, num_ladder, rtol=1e-12)
    np.testing.assert_allclose(den_34, den_ladder, rtol=1e-12)
    # and python-control's ss2tf of the state-space model agrees with both
    assert num_tf.size == 3 and den_tf.size == 4
    np.testing.assert_allclose(num_tf, num_ladder, rtol=1e-9)
    np.testing.assert_allclose(den_tf, den_ladder, rtol=1e-9)


def test_eq_3_4_coefficients_for_random_plants(rng):
    for _ in range(20):
        v = 10 ** rng.uniform(-4, 1, 5)
        params = TwoMassParameters(*v)
        num_34, den_34 = two_mass_transfer_function_coefficients(params)
        num_ladder, den_ladder = ladder_two_mass_polynomials(params)
        np.testing.assert_allclose(num_34, num_ladder, rtol=1e-12)
        np.testing.assert_allclose(den_34, den_ladder, rtol=1e-12)


@pytest.mark.parametrize("n_masses", N_MASSES)
def test_state_space_frequency_response_equals_impedance_ladder(n_masses, rng):
    params = random_chain(rng, n_masses)
    A, B, C, _ = numeric_matrices(torsional_chain(n_masses), params)
    tf = transfer_function(params)
    for w in (0.1, 3.0, 30.0, 300.0):
        s = 1j * w
        g_ss = (C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B))[0, 0]
        g_ladder = ladder_frequency_response(params.inertia, params.damping, params.compliance, s)
        g_tf = complex(np.polyval(np.ravel(tf.num[0][0]), s) / np.polyval(np.ravel(tf.den[0][0]), s))
        assert abs(g_ss - g_ladder) <= 1e-10 * abs(g_ladder)
        assert abs(g_tf - g_ladder) <= 1e-7 * abs(g_ladder)


@pytest.mark.parametrize("n_masses", N_MASSES)
def test_dc_gain_is_inverse_total_damping(n_masses, rng):
    """At steady state all masses turn at one speed w and u = (C1 + ... + CN) w."""
    params = random_chain(rng, n_masses)
    expected = 1.0 / sum(params.damping)
    A, B, C, _ = numeric_matrices(torsional_chain(n_masses), params)
    dc_state_space = float(-(C @ np.linalg.solve(A, B))[0, 0])
    x_ss = -np.linalg.solve(A, B).ravel()  # steady state for u = 1
    assert dc_state_space == pytest.approx(expected, rel=1e-10)
    np.testing.assert_allclose(x_ss[0::2], expected, rtol=1e-10)  # every mass at the same speed
    # shaft torques carry the damping torque of everything downstream: tau_i = w sum_{j>i} C_j
    downstream = np.cumsum(params.damping[::-1])[::-1][1:]
    np.testing.assert_allclose(x_ss[1::2], expected * downstream, rtol=1e-10)
    assert float(control_dcgain(transfer_function(params))) == pytest.approx(expected, rel=1e-8)


def control_dcgain(tf):
    num = np.ravel(tf.num[0][0])
    den = np.ravel(tf.den[0][0])
    return num[-1] / den[-1]


def test_two_mass_dc_gain_from_eq_3_4():
    num, den = two_mass_transfer_function_coefficients(THESIS_RATIO_1_1)
    assert num[-1] / den[-1] == pytest.approx(1 / (THESIS_RATIO_1_1.C1 + THESIS_RATIO_1_1.C2), rel=1e-14)


# ---------------------------------------------------------------------------------------------
# Inverse of eq. 3.4
# ---------------------------------------------------------------------------------------------

def test_two_mass_from_transfer_function_round_trip(rng):
    """Round trip over five decades; the error is bounded by the inversion's cancellations.

    Recovering ``C1 = J1 (a2 - C2/J2)`` amplifies rounding by ``k1 = a2 J1/C1`` and
    ``1/K1 = J1 (a1 - ...)`` by ``k2 = a1 K1 J1``; the round-trip error stays below
    ``50 eps k1 k2`` (and below 1e-6 over these ranges).
    """
    eps = np.finfo(float).eps
    for _ in range(200):
        v = 10 ** rng.uniform(-4, 1, 5)  # five decades
        J1, C1, J2, C2, K1 = v
        params = TwoMassParameters(*v)
        num, den = two_mass_transfer_function_coefficients(params)
        back = two_mass_from_transfer_function(num, 3.7 * den)  # a non-monic denominator too
        k1, k2 = den[1] * J1 / C1, den[2] * K1 * J1
        error = np.max(np.abs(back.vector() / v - 1))
        assert error <= 1e-6
        assert error <= 50 * eps * k1 * k2 + 1e-14


def test_two_mass_from_transfer_function_round_trip_thesis_plants():
    for params in (THESIS_RATIO_1_1, THESIS_RATIO_1_3):
        num, den = two_mass_transfer_function_coefficients(params)
        back = two_mass_from_transfer_function(num, den)
        np.testing.assert_allclose(back.vector(), params.vector(), rtol=1e-12)


def test_two_mass_from_transfer_function_accepts_python_control_numerator():
    """``ss2tf`` returns a numerator with a (near) zero s^3 coefficient: the last three are used."""
    tf = transfer_function(THESIS_RATIO_1_1)
    back = two_mass_from_transfer_function(np.ravel(tf.num[0][0]), np.ravel(tf.den[0][0]))
    np.testing.assert_allclose(back.vector(), THESIS_RATIO_1_1.vector(), rtol=1e-8)


def test_two_mass_from_transfer_function_rejects_non_physical():
    num, den = two_mass_transfer_function_coefficients(THESIS_RATIO_1_1)
    den_bad = den.copy()
    den_bad[1] = 0.5 * num[1] / num[0]  # a2 < C2/J2 means C1 < 0
    with pytest.raises(InputError, match="C1"):
        two_mass_from_transfer_function(num, den_bad)


# ---------------------------------------------------------------------------------------------
# Jacobian with respect to the parameters
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n_masses", N_MASSES)
def test_f_jacobian_wrt_p_matches_central_differences(n_masses, rng):
    model = torsional_chain(n_masses)
    p0 = random_chain(rng, n_masses).vector()
    x0 = rng.standard_normal(model.nx)
    u0 = rng.standard_normal(1)
    x, u, p = ca.SX.sym("x", model.nx), ca.SX.sym("u", 1), ca.SX.sym("p", model.np)
    jac = ca.Function("jacobian_f", [x, u, p], [ca.jacobian(model.f(x, u, p), p)])
    J_ad = np.array(jac(x0, u0, p0))
    f = lambda pv: np.array(model.f(x0, u0, pv)).ravel()
    J_fd = np.empty_like(J_ad)
    for i in range(model.np):
        h = 1e-5 * p0[i]
        dp = np.zeros(model.np)
        dp[i] = h
        J_fd[:, i] = (f(p0 + dp) - f(p0 - dp)) / (2 * h)
    for i in range(model.np):
        scale = np.max(np.abs(J_ad[:, i]))
        assert scale > 0
        assert np.max(np.abs(J_ad[:, i] - J_fd[:, i])) <= 1e-7 * scale, model.param_names[i]


def test_f_jacobian_wrt_x_is_A():
    model = two_mass_model()
    x, u, p = ca.SX.sym("x", 3), ca.SX.sym("u", 1), ca.SX.sym("p", 5)
    jac = ca.Function("jacobian_f", [x, u, p], [ca.jacobian(model.f(x, u, p), x), ca.jacobian(model.f(x, u, p), u)])
    Jx, Ju = (np.array(v) for v in jac(np.zeros(3), 0.0, THESIS_RATIO_1_3.vector()))
    A, B, _ = chain_matrices_by_hand(*chain_vector_to_lists(THESIS_RATIO_1_3.vector(), 2))
    np.testing.assert_allclose(Jx, A, rtol=1e-14)
    np.testing.assert_allclose(Ju, B, rtol=1e-14)


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

GOOD = dict(J1=2e-3, C1=1e-3, J2=2e-3, C2=1e-3, K1=0.8)


@pytest.mark.parametrize("field", list(GOOD))
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), -float("inf"), "abc", None])
def test_two_mass_parameters_reject_non_physical(field, bad):
    with pytest.raises(InputError, match=rf"^{field}\b"):
        TwoMassParameters(**{**GOOD, field: bad})


def test_input_error_is_a_value_error():
    assert issubclass(InputError, ValueError)
    with pytest.raises(ValueError):
        TwoMassParameters(**{**GOOD, "K1": -0.8})


@pytest.mark.parametrize("which, index, name", [
    ("inertia", 0, "J1"), ("inertia", 2, "J3"),
    ("damping", 1, "C2"), ("damping", 2, "C3"),
    ("compliance", 0, "K1"), ("compliance", 1, "K2"),
])
@pytest.mark.parametrize("bad", [0.0, -2e-3, float("nan"), float("inf")])
def test_chain_parameters_reject_non_physical(which, index, name, bad):
    values = {"inertia": [2e-3, 3e-3, 4e-3], "damping": [1e-3, 1e-3, 1e-3], "compliance": [0.8, 0.5]}
    values[which][index] = bad
    with pytest.raises(InputError, match=rf"^{name}\b"):
        ChainParameters(tuple(values["inertia"]), tuple(values["damping"]), tuple(values["compliance"]))


@pytest.mark.parametrize("inertia, damping, compliance, field", [
    ((2e-3,), (1e-3,), (), "inertia"),
    ((2e-3, 2e-3), (1e-3,), (0.8,), "damping"),
    ((2e-3, 2e-3), (1e-3, 1e-3, 1e-3), (0.8,), "damping"),
    ((2e-3, 2e-3), (1e-3, 1e-3), (), "compliance"),
    ((2e-3, 2e-3), (1e-3, 1e-3), (0.8, 0.8), "compliance"),
])
def test_chain_parameters_reject_wrong_lengths(inertia, damping, compliance, field):
    with pytest.raises(InputError, match=field):
        ChainParameters(inertia, damping, compliance)


@pytest.mark.parametrize("n_masses", N_MASSES)
def test_chain_parameters_vector_round_trip(n_masses, rng):
    params = random_chain(rng, n_masses)
    v = params.vector()
    J, Cd, K = chain_vector_to_lists(v, n_masses)
    np.testing.assert_array_equal(J, params.inertia)
    np.testing.assert_array_equal(Cd, params.damping)
    np.testing.assert_array_equal(K, params.compliance)
    assert ChainParameters.from_vector(n_masses, v) == params
    assert ChainParameters.from_vector(n_masses, v.reshape(1, -1)) == params
    assert params.names == chain_param_names(n_masses)
    assert params.n_masses == n_masses
    with pytest.raises(InputError, match="parameter vector"):
        ChainParameters.from_vector(n_masses, v[:-1])


def test_two_mass_parameters_vector_round_trip_and_chain():
    p = THESIS_RATIO_1_3
    assert TwoMassParameters.from_vector(p.vector()) == p
    assert list(p.as_dict()) == ["J1", "C1", "J2", "C2", "K1"]
    np.testing.assert_array_equal(p.chain().vector(), p.vector())  # same vector order for N = 2
    with pytest.raises(InputError, match="parameter vector"):
        TwoMassParameters.from_vector(p.vector()[:4])
    with pytest.raises(InputError, match="C2"):
        TwoMassParameters.from_vector([1e-3, 1e-3, 1e-3, -1e-3, 0.8])


def test_parameters_are_stored_as_float():
    p = TwoMassParameters(J1=1, C1=np.float32(2), J2=3, C2=4, K1=5)
    assert all(type(v) is float for v in p.as_dict().values())
    c = ChainParameters((1, 2), (3, 4), (5,))
    assert all(type(v) is float for v in c.inertia + c.damping + c.compliance)


# ---------------------------------------------------------------------------------------------
# Natural frequencies
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [THESIS_RATIO_1_1, THESIS_RATIO_1_3], ids=["1:1", "1:3"])
def test_natural_frequencies_are_undamped_zeros_and_poles(params):
    J1, _, J2, _, K1 = params.vector()
    # eq. 3.4 numerator with C2 = 0: (s^2 + 1/(K1 J2)) / J1
    zeros = np.roots(np.array([1.0, 0.0, 1.0 / (K1 * J2)]) / J1)
    # undamped plant: poles are the eigenvalues of eq. 3.1 with C1 = C2 = 0
    A0, _, _ = chain_matrices_by_hand((J1, J2), (0.0, 0.0), (K1,))
    poles = np.linalg.eigvals(A0)
    freq = params.natural_frequencies()
    assert np.allclose(zeros.real, 0.0, atol=1e-9)
    assert freq["antiresonance"] == pytest.approx(np.max(np.abs(zeros.imag)), rel=1e-12)
    assert freq["resonance"] == pytest.approx(np.max(np.abs(poles.imag)), rel=1e-10)
    assert freq["resonance"] > freq["antiresonance"]  # a collocated two-mass plant: zero below pole
    # the eq. 3.4 numerator with tiny damping has its zeros there too
    light = TwoMassParameters(J1, 1e-12, J2, 1e-12, K1)
    num, _ = two_mass_transfer_function_coefficients(light)
    assert np.max(np.abs(np.roots(num).imag)) == pytest.approx(freq["antiresonance"], rel=1e-9)
    assert math.isclose(freq["antiresonance"], 1 / math.sqrt(K1 * J2))
