"""Tests of the CGT gain map (thesis Property 3.1, eq. 3.17, 3.33-3.34, 3.40-3.41).

Expected values come from independent routes: the closed forms of eq. 3.17 typed in here, the
numerator and denominator of ``python-control``'s ``ss2tf`` of the physics-built matrices (conftest)
divided as power series, the mechanical impedance ladder expanded as a power series in exact rational
arithmetic, the null space of the printed matrix by ``scipy.linalg.null_space``, and central finite
differences. None of them goes through the library's CasADi state-space path.
"""

from __future__ import annotations

from fractions import Fraction

import control
import numpy as np
import pytest
import scipy.linalg as sl
from conftest import chain_matrices_by_hand, chain_vector_to_lists

from workbench.controllers.cgt import (GAIN_NAMES, PHYSICAL_NAMES, RHO_NAMES, equivalent_rho, gain_jacobian,
                                       gains_from_rho, identifiability, ideal_feedforward_gains,
                                       inverse_taylor_coefficients, load_ratio, thesis_M)
from workbench.errors import InputError
from workbench.plants.torsional import THESIS_RATIO_1_1, ChainParameters

THESIS_CONVERGED_1_1 = np.array([0.15924, 0.01125, 2.43e-3, 1.92e-3, 1.35e-3, 1.02e-3, 0.811])  # Table 3.1


# ---------------------------------------------------------------------------------------------
# Independent references
# ---------------------------------------------------------------------------------------------

def closed_form_terms(J1, C1, J2, C2, K1):
    """The terms of each gain of eq. 3.17, one list per gain (summed, they are the gains)."""
    return [
        [C1, C2],
        [J1, J2, -K1 * C2**2],
        [-2 * K1 * C2 * J2, K1**2 * C2**3],
        [-K1 * J2**2, -K1**3 * C2**4, 3 * K1**2 * C2**2 * J2],
    ]


def series_reciprocal(a, order):
    """First ``order`` coefficients of ``1/a(s)`` for the ascending power series ``a``."""
    a = list(a) + [0] * order
    b = [1 / a[0]]
    for k in range(1, order):
        b.append(-sum(a[j] * b[k - j] for j in range(1, k + 1)) / a[0])
    return b


def ladder_inverse_series(inertia, damping, compliance, order):
    """Series of ``1/G = Z_1`` from the impedance ladder ``Z_i = J_i s + C_i + 1/(K_i s + 1/Z_{i+1})``.

    Computed in exact rational arithmetic: the reciprocal of ``Z_N = C_N + J_N s`` alone is an
    ill-conditioned series for light damping, so floating point would test nothing.
    """
    J, Cd, K = ([Fraction(float(x)) for x in v] for v in (inertia, damping, compliance))
    Z = [Cd[-1], J[-1]] + [Fraction(0)] * (order - 2)
    for i in range(len(J) - 2, -1, -1):
        admittance = series_reciprocal(Z, order)
        admittance[1] += K[i]
        Z = series_reciprocal(admittance, order)
        Z[0] += Cd[i]
        Z[1] += J[i]
    return np.array([float(z) for z in Z[:order]])


def ss2tf_inverse_series(inertia, damping, compliance, order):
    """Series of ``1/G = D/N`` from ``control.ss2tf`` of the physics-built matrices."""
    A, B, C = chain_matrices_by_hand(inertia, damping, compliance)
    tf = control.ss2tf(control.ss(A, B, C, np.zeros((1, 1))))
    num = np.atleast_1d(np.squeeze(tf.num[0][0]))[::-1]  # ascending powers
    den = np.atleast_1d(np.squeeze(tf.den[0][0]))[::-1]
    return np.convolve(den, series_reciprocal(num, order))[:order]


def random_chain_vector(rng, n_masses, decades):
    """Plant vector ``[J1, C1, ..., JN, CN, K1, ...]`` around the ECP 205 magnitudes."""
    J = 2e-3 * 10 ** rng.uniform(-decades / 2, decades / 2, n_masses)
    C = 1e-3 * 10 ** rng.uniform(-decades / 2, decades / 2, n_masses)
    K = 0.8 * 10 ** rng.uniform(-decades / 2, decades / 2, n_masses - 1)
    return ChainParameters(tuple(J), tuple(C), tuple(K)).vector()


def random_rho(rng):
    """Random ``rho``: PI gains and physical estimates spread over two decades around Table 3.1."""
    pi = rng.uniform(0.0, 0.5, 2)
    physical = np.array([2.43e-3, 1.92e-3, 1.35e-3, 1.02e-3, 0.811]) * 10 ** rng.uniform(-1, 1, 5)
    return np.concatenate([pi, physical])


def central_differences(fun, x, rel_step=1e-6):
    """Jacobian of ``fun`` at ``x`` by central differences with steps relative to each entry."""
    x = np.asarray(x, dtype=float)
    columns = []
    for i in range(x.size):
        h = rel_step * max(abs(x[i]), 1e-3)
        e = np.zeros_like(x)
        e[i] = h
        columns.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.column_stack(columns)


def gains(rho):
    return np.array(gains_from_rho()(rho), dtype=float).ravel()


def rowwise_close(actual, expected, rtol):
    """``|actual - expected| <= rtol * max|row of expected|`` for every row."""
    scale = np.max(np.abs(expected), axis=1, keepdims=True)
    return np.all(np.abs(actual - expected) <= rtol * scale)


# ---------------------------------------------------------------------------------------------
# Taylor coefficients of 1/G (Property 3.1)
# ---------------------------------------------------------------------------------------------

def test_two_mass_coefficients_equal_eq_3_17(rng):
    """50 plants over four decades per parameter: the CasADi series equals the closed forms."""
    f = inverse_taylor_coefficients(2, 4)
    for _ in range(50):
        J1, J2, C1, C2 = 10 ** rng.uniform(-5, -1, 4)
        K1 = 10 ** rng.uniform(-2, 2)
        c = np.array(f([J1, C1, J2, C2, K1]), dtype=float).ravel()
        for k, terms in enumerate(closed_form_terms(J1, C1, J2, C2, K1)):
            # relative to the largest term: a gain whose terms nearly cancel is still tested fairly
            assert abs(c[k] - sum(terms)) <= 1e-10 * max(abs(t) for t in terms), (k, c[k], terms)


def test_thesis_plant_gains_equal_eq_3_17():
    p = THESIS_RATIO_1_1
    expected = [sum(t) for t in closed_form_terms(p.J1, p.C1, p.J2, p.C2, p.K1)]
    np.testing.assert_allclose(ideal_feedforward_gains(p), expected, rtol=1e-12)
    np.testing.assert_allclose(ideal_feedforward_gains(p.chain()), expected, rtol=1e-12)


@pytest.mark.parametrize("n_masses", [2, 3, 4])
def test_chain_coefficients_against_ss2tf_series_division(rng, n_masses):
    """``control.ss2tf`` numerator/denominator, divided as power series in numpy."""
    order = 2 * n_masses
    f = inverse_taylor_coefficients(n_masses, order)
    for _ in range(5):
        p = random_chain_vector(rng, n_masses, decades=1.0)
        expected = ss2tf_inverse_series(*chain_vector_to_lists(p, n_masses), order)
        np.testing.assert_allclose(np.array(f(p), dtype=float).ravel(), expected, rtol=1e-10)


@pytest.mark.parametrize("n_masses", [2, 3, 4])
def test_chain_coefficients_against_impedance_ladder(rng, n_masses):
    """The impedance ladder, expanded as power series, over three decades per parameter."""
    order = 3 * n_masses
    f = inverse_taylor_coefficients(n_masses, order)
    for _ in range(10):
        p = random_chain_vector(rng, n_masses, decades=3.0)
        expected = ladder_inverse_series(*chain_vector_to_lists(p, n_masses), order)
        np.testing.assert_allclose(np.array(f(p), dtype=float).ravel(), expected, rtol=1e-10)


def test_constant_coefficient_is_total_damping(rng):
    """``1/G(0) = C1 + ... + CN`` and ``d(1/G)/ds(0) = J1 + ... + JN - ...``: c_0 is exact."""
    for n in (2, 3, 5):
        p = random_chain_vector(rng, n, decades=2.0)
        params = ChainParameters.from_vector(n, p)
        c = ideal_feedforward_gains(params)
        assert c.shape == (2 * n,)
        assert c[0] == pytest.approx(sum(params.damping), rel=1e-12)


def test_fifth_coefficient_would_identify_the_two_mass_plant():
    """Four coefficients fix 4 of 5 parameter directions; a fifth (4th-order reference model) fixes all."""
    p = THESIS_RATIO_1_1.vector()
    for order, expected_rank in ((4, 4), (5, 5)):
        f = inverse_taylor_coefficients(2, order)
        J = central_differences(lambda x: np.array(f(x), dtype=float).ravel(), p)
        relative = J * p[None, :] / np.array(f(p), dtype=float)
        assert np.linalg.matrix_rank(relative, tol=1e-6) == expected_rank


# ---------------------------------------------------------------------------------------------
# Gains from rho and the matrix M (eq. 3.34, 3.40-3.41)
# ---------------------------------------------------------------------------------------------

def test_gains_from_rho_reorders_rho_into_the_plant_vector(rng):
    rho = random_rho(rng)
    KP, KI, J1, J2, C1, C2, K1 = rho
    expected = [KP, KI] + [sum(t) for t in closed_form_terms(J1, C1, J2, C2, K1)]
    np.testing.assert_allclose(gains(rho), expected, rtol=1e-11)
    assert len(GAIN_NAMES) == 6 and RHO_NAMES[2:] == PHYSICAL_NAMES


def test_jacobian_equals_eq_3_41_and_finite_differences(rng):
    for _ in range(20):
        rho = random_rho(rng)
        exact = np.array(gain_jacobian()(rho), dtype=float)
        printed = thesis_M(rho)
        fd = central_differences(gains, rho)
        assert exact.shape == (6, 7)
        assert rowwise_close(exact, printed, 1e-10)
        # central differences with relative step 1e-6: truncation ~1e-12, roundoff ~1e-10
        assert rowwise_close(fd, printed, 1e-7)
        assert rowwise_close(fd, exact, 1e-7)


def test_erratum_m47_is_minus_c2_squared():
    """dKx2/dK1 = -C2^2 by central differences, whatever "C" in the printed -C^2 meant."""
    rho = THESIS_CONVERGED_1_1.copy()
    h = 1e-6
    up, down = rho.copy(), rho.copy()
    up[6] += h
    down[6] -= h
    dKx2_dK1 = (gains(up)[3] - gains(down)[3]) / (2 * h)
    assert dKx2_dK1 == pytest.approx(-rho[5] ** 2, rel=1e-8)
    assert thesis_M(rho)[3, 6] == -rho[5] ** 2


# ---------------------------------------------------------------------------------------------
# Identifiability: rank, null direction, family of equal gains
# ---------------------------------------------------------------------------------------------

def test_rank_is_six_and_null_direction_is_annihilated(rng):
    for rho in [THESIS_CONVERGED_1_1] + [random_rho(rng) for _ in range(10)]:
        M = thesis_M(rho)
        result = identifiability(rho)
        assert result["rank"] == 6
        assert np.linalg.matrix_rank(M) == 6
        v = result["null_direction"]
        assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-12)
        assert v[0] == 0.0 or abs(v[0]) < 1e-14
        # each row of M v is tiny compared with the sizes of the terms it sums
        assert np.all(np.abs(M @ v) <= 1e-10 * (np.abs(M) @ np.abs(v) + 1e-300))
        # the same line as scipy's null space of the printed matrix
        reference = sl.null_space(M)[:, 0]
        assert abs(np.dot(reference, v)) == pytest.approx(1.0, abs=1e-10)


def test_null_direction_changes_gains_only_at_second_order():
    rho = THESIS_CONVERGED_1_1
    v = identifiability(rho)["null_direction"]
    k0 = gains(rho)
    h = 1e-3 * np.min(rho[2:] / np.abs(v[2:]))  # at most 0.1 % on any physical estimate

    def relative_change(direction, step):
        return np.abs(gains(rho + step * direction) - k0) / np.abs(k0)

    # a generic direction of the same length moves the gains at first order
    generic = np.zeros(7)
    generic[2:] = rho[2:] / np.linalg.norm(rho[2:])
    first_order = relative_change(generic, h)
    along_null = relative_change(v, h)
    assert np.max(along_null) < 1e-2 * np.max(first_order)
    # honest second order: the straight line leaves the curved family, so the change is O(h^2)
    # (halving the step divides it by 4), not zero
    half = relative_change(v, h / 2)
    changed = along_null > 1e-12
    assert np.any(changed)
    np.testing.assert_allclose(along_null[changed] / half[changed], 4.0, rtol=0.05)


def test_equivalent_rho_keeps_gains_exactly_across_the_admissible_family():
    rho = THESIS_CONVERGED_1_1
    result = identifiability(rho)
    low, high = result["lambda_range"]
    assert low < result["lambda"] < high
    k0 = gains(rho)
    for lam in np.geomspace(low * 1.001, high * 0.999, 25):
        other = equivalent_rho(rho, lam)
        assert np.all(other[2:] > 0)
        assert load_ratio(other) == pytest.approx(lam, rel=1e-9)
        np.testing.assert_allclose(gains(other), k0, rtol=1e-9)
    # the family reproduces rho itself at its own lambda
    np.testing.assert_allclose(equivalent_rho(rho, result["lambda"]), rho, rtol=1e-9)
    # and ends where some estimate stops being positive (or at a singular point)
    assert np.min(equivalent_rho(rho, high * 1.001)[2:]) <= 0
    assert np.min(equivalent_rho(rho, low * 0.999)[2:]) <= 0


def test_family_tangent_is_the_null_direction(rng):
    for rho in (THESIS_CONVERGED_1_1, random_rho(rng)):
        result = identifiability(rho)
        lam = result["lambda"]
        tangent = (equivalent_rho(rho, lam * (1 + 1e-6)) - equivalent_rho(rho, lam * (1 - 1e-6)))
        tangent /= np.linalg.norm(tangent)
        assert abs(np.dot(tangent, result["null_direction"])) == pytest.approx(1.0, abs=1e-6)
        relative = tangent[2:] / rho[2:]
        np.testing.assert_allclose(list(result["null_direction_relative"].values()), relative / relative[1],
                                   rtol=1e-5)


def test_thesis_point_null_direction_is_the_dominant_term_scaling():
    """At lambda = J2/(K1 C2^2) >> 1 the family is close to J2, C2 ~ (1+e), K1 ~ (1+e)^-2."""
    result = identifiability(THESIS_CONVERGED_1_1)
    rel = result["null_direction_relative"]
    J1, J2, C1, C2, _ = THESIS_CONVERGED_1_1[2:]
    assert result["lambda"] > 1e3
    assert rel["C2"] == pytest.approx(1.0, rel=1e-2)
    assert rel["K1"] == pytest.approx(-2.0, rel=1e-2)
    assert rel["J1"] == pytest.approx(-J2 / J1, rel=1e-2)  # J1 + J2 stays (nearly) fixed
    assert rel["C1"] == pytest.approx(-rel["C2"] * C2 / C1, rel=1e-9)  # C1 + C2 stays exactly fixed
    assert result["determined"]["C1 + C2"] == pytest.approx(C1 + C2, rel=1e-12)


def test_singular_point_of_the_family_is_reported_not_crashed():
    """lambda = 1/2 makes Kx3 = 0: rank and null direction still exist, the closed-form family not."""
    rho = np.array([0.1, 0.01, 2e-3, 0.5 * 0.8 * 1e-3**2, 1e-3, 1e-3, 0.8])
    result = identifiability(rho)
    assert gains(rho)[4] == pytest.approx(0.0, abs=1e-20)
    assert result["rank"] == 6
    assert np.all(np.isnan(result["lambda_range"]))


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n_masses", [1, 0, 2.5, True, "2"])
def test_bad_n_masses(n_masses):
    with pytest.raises(InputError, match="n_masses"):
        inverse_taylor_coefficients(n_masses, 4)


@pytest.mark.parametrize("order", [0, -1, 1.5])
def test_bad_order(order):
    with pytest.raises(InputError, match="order"):
        inverse_taylor_coefficients(2, order)
    with pytest.raises(InputError, match="order"):
        ideal_feedforward_gains(THESIS_RATIO_1_1, order)


@pytest.mark.parametrize("fun", [thesis_M, identifiability, load_ratio, lambda r: equivalent_rho(r, 10.0)])
def test_bad_rho(fun):
    with pytest.raises(InputError, match="rho"):
        fun(THESIS_CONVERGED_1_1[:6])
    with pytest.raises(InputError, match="rho"):
        fun(np.append(THESIS_CONVERGED_1_1, 1.0))
    negative = THESIS_CONVERGED_1_1.copy()
    negative[3] = -1e-3
    with pytest.raises(InputError, match=r"rho\[J2\]"):
        fun(negative)


def test_bad_params_and_lambda():
    with pytest.raises(InputError, match="params"):
        ideal_feedforward_gains(THESIS_RATIO_1_1.vector())
    for lam in (0.5, (3 + 5**0.5) / 2, -1.0):
        with pytest.raises(InputError, match="lam"):
            equivalent_rho(THESIS_CONVERGED_1_1, lam)
