"""LQ (eq. 2.18-2.21) and robust LQ with dissipativity (4.15-4.20) against scipy, cvxpy and their own claims."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sl

from workbench.controllers.lq import (
    LQForceLaw,
    RobustLQSettings,
    closed_loop_hinf_norm,
    lq_gain,
    riccati_lmi,
    robust_lq_gain,
)
from workbench.errors import InputError
from workbench.plants.quarter_car import THESIS_CAR, thesis_state_space

DISSIPATIVE = RobustLQSettings(q=1e7, r=2.0, s=(0.0, 4e3), gamma=2 * math.sqrt(2.0))


def test_lq_gain_equals_scipy_riccati():
    A, b, _ = thesis_state_space(THESIS_CAR)
    q, r = 1e7, 2.0
    P = sl.solve_continuous_are(A, b[:, None], q * np.eye(4), np.array([[r]]))
    design = lq_gain(THESIS_CAR, q, r)
    np.testing.assert_allclose(design.k, P @ b / r, rtol=1e-8)  # eq. 2.20
    # eq. 2.21 holds with the returned P
    residual = q * np.eye(4) + design.P @ A + A.T @ design.P - r * np.outer(design.k, design.k)
    assert np.max(np.abs(residual)) < 1e-8 * q


def test_robust_gain_equals_scipy_with_cross_term():
    # the game Riccati equation written as scipy's ARE with a cross term S (an independent algebraic route):
    # (P b + s)(P b + s)^T / r - P b b^T P / gamma^2 = (P b + S)(P b + S)^T / R - Qc with R = r_eff, S = s R / r
    A, b, _ = thesis_state_space(THESIS_CAR)
    st = DISSIPATIVE
    s, r, R = st.s_vector, st.r, st.r_eff
    Qc = st.q * np.eye(4) - np.outer(s, s) / r + np.outer(s, s) * R / r ** 2
    P = sl.solve_continuous_are(A, b[:, None], Qc, np.array([[R]]), s=(s * R / r)[:, None])
    design = robust_lq_gain(THESIS_CAR, st)
    np.testing.assert_allclose(design.k, (P @ b + s) / r, rtol=1e-8)  # eq. 4.19
    assert np.all(design.closed_loop_poles.real < 0) and design.residual < 1e-9


def test_robust_gain_equals_the_cvxpy_lmi():
    _, b, _ = thesis_state_space(THESIS_CAR)
    for st in (RobustLQSettings(q=1e7, r=2.0), DISSIPATIVE):
        design = robust_lq_gain(THESIS_CAR, st)
        P = riccati_lmi(THESIS_CAR, st)
        np.testing.assert_allclose((P @ b + st.s_vector) / st.r, design.k, rtol=1e-5)


def test_thesis_riccati_4_20_is_the_r_1_s_0_case():
    A, b, _ = thesis_state_space(THESIS_CAR)
    st = RobustLQSettings(q=1e4, r=1.0, gamma=3.0)
    P = robust_lq_gain(THESIS_CAR, st).P
    residual = st.q * np.eye(4) + P @ A + A.T @ P - (1 - st.gamma ** -2) * np.outer(P @ b, P @ b)  # eq. 4.20
    assert np.max(np.abs(residual)) < 1e-8 * st.q


def test_closed_loop_attenuation_is_below_gamma_and_4_51_is_positive():
    design = robust_lq_gain(THESIS_CAR, DISSIPATIVE)
    assert closed_loop_hinf_norm(design, THESIS_CAR) <= DISSIPATIVE.gamma * (1 + 1e-9)
    k, s, r = design.k, DISSIPATIVE.s_vector, DISSIPATIVE.r
    M = DISSIPATIVE.q * np.eye(4) - np.outer(s, k) - np.outer(k, s) + r * np.outer(k, k)
    assert np.min(np.linalg.eigvalsh((M + M.T) / 2)) > 0  # eq. 4.51


def test_force_law_is_minus_k_times_thesis_state():
    design = robust_lq_gain(THESIS_CAR, DISSIPATIVE)
    law = LQForceLaw.from_design(design)
    meas = {"deflection": 0.01, "tyre_deflection": -0.002, "zs_dot": 0.3, "zu_dot": -0.4, "xdot": 0.7}
    _, force = law.step(np.zeros(0), meas, 1e-3)
    xp = np.array([0.01, -0.002, 0.3, -0.4])
    assert force == pytest.approx(-design.k @ xp, rel=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    (dict(q=1e7, r=2.0, gamma=1.0), "gamma\\^2 > r"),
    (dict(q=1e3, r=1.0, s=(0.0, 4e3)), "positive semidefinite"),
    (dict(q=0.0, r=1.0), "RobustLQSettings.q"),
    (dict(q=1.0, r=-1.0), "RobustLQSettings.r"),
])
def test_bad_settings(kwargs, message):
    with pytest.raises(InputError, match=message):
        RobustLQSettings(**kwargs)
