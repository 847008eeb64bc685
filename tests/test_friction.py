"""GMS, LuGre and Dahl friction (thesis eq. 2.63-2.71, 5.1-5.6) against independent computations.

The GMS mass is checked against a plain-Python loop written here from the equations (the scheme of the
module notes of :mod:`workbench.plants.friction`); the continuous models against their closed-form
solutions at constant velocity and against their steady states (eq. 2.70-2.71, 5.6).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.plants.friction import (
    THESIS_GMS,
    DahlParameters,
    GMSParameters,
    LuGreParameters,
    dahl_friction_response,
    gms_friction_response,
    gms_mass_rollout,
    gms_mass_step,
    gms_param_names,
    lugre_friction_response,
    simulate_dahl_mass,
    simulate_gms_mass,
    simulate_lugre_mass,
)
from workbench.plants.stribeck import THESIS_STRIBECK, StribeckParameters

TS = 1e-3
SUBSTEPS = 10
N_SAMPLES = 2000
K_TOTAL = sum(THESIS_GMS.k)


def s_curve(v, F_S=1.05, F_C=0.2, V_S=9.8e-4, sigma_S=0.78):
    """Eq. 5.5, written out here (not imported)."""
    return F_C + (F_S - F_C) * np.exp(-((np.abs(v) / V_S) ** sigma_S))


def reference_gms_mass(u, Ts, substeps, m, C, stribeck, alpha, k):
    """Plain-Python GMS mass (eq. 5.1-5.4): semi-implicit Euler, implicit slip update, flags per step.

    Returns per-sample ``v``, ``F_f``, block forces and slip flags at ``t_k`` (before ``u[k]``).
    """
    F_S, F_C, V_S, sigma_S = stribeck
    n = len(alpha)
    h = Ts / substeps
    x, v = 0.0, 0.0
    F = [0.0] * n
    slip = [False] * n
    out_v, out_F, out_blocks, out_slip = [], [], [], []
    for force in (float(value) for value in u):
        out_v.append(v)
        total = 0.0
        for f in F:
            total += f
        out_F.append(total)
        out_blocks.append(list(F))
        out_slip.append(list(slip))
        for _ in range(substeps):
            total = F[0]
            for f in F[1:]:
                total = total + f
            v_new = v + h * (force - total) / m
            x = x + h * v_new
            s = F_C + (F_S - F_C) * math.exp(-((abs(v_new) / V_S) ** sigma_S))
            sgn = (v_new > 0) - (v_new < 0)
            crossed = v * v_new <= 0
            for i in range(n):
                slipping = slip[i] and not crossed
                if slipping:
                    F[i] = (F[i] + h * C * alpha[i] * sgn) / (1 + h * C / s)
                else:
                    F[i] = F[i] + h * k[i] * v_new
                    slip[i] = abs(F[i]) > alpha[i] * s
            v = v_new
    return np.array(out_v), np.array(out_F), np.array(out_blocks).T, np.array(out_slip).T


def stick_slip_force(rng, n_samples):
    """Random pushes (20 ms, up to 1.5 N) each followed by a rest (80 ms, |u| < 0.15 N < F_C).

    The mass breaks away, slides, comes back to rest and sticks: every block sticks and slips many times.
    """
    n_periods = n_samples // 100 + 1
    pushes = np.repeat(rng.uniform(-1.5, 1.5, n_periods)[:, None], 20, axis=1)
    rests = np.repeat(rng.uniform(-0.15, 0.15, n_periods)[:, None], 80, axis=1)
    return np.hstack([pushes, rests]).ravel()[:n_samples]


def test_gms_rollout_matches_plain_python_reference(rng):
    u = stick_slip_force(rng, N_SAMPLES)
    result = simulate_gms_mass(THESIS_GMS, 1.0, u, TS, substeps=SUBSTEPS)
    v, F_f, blocks, slip = reference_gms_mass(u, TS, SUBSTEPS, 1.0, THESIS_GMS.C,
                                              (1.05, 0.2, 9.8e-4, 0.78), THESIS_GMS.alpha, THESIS_GMS.k)
    np.testing.assert_array_equal(result.slipping, slip)
    np.testing.assert_allclose(result.v, v, rtol=0, atol=1e-10)
    np.testing.assert_allclose(result.F_f, F_f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(result.F_blocks, blocks, rtol=0, atol=1e-10)
    # the record exercises the hybrid logic: every block sticks and slips, and re-sticks many times
    changes = np.diff(slip.astype(int), axis=1)
    assert np.all((changes == 1).sum(axis=1) >= 5) and np.all((changes == -1).sum(axis=1) >= 5)
    assert np.all(slip.mean(axis=1) > 0.05) and np.all(slip.mean(axis=1) < 0.95)
    assert result.F_blocks.shape == (4, N_SAMPLES) and result.slipping.dtype == bool
    np.testing.assert_allclose(result.t[:3], [0, TS, 2 * TS])


def test_rollout_is_the_step_unrolled(rng):
    u = stick_slip_force(rng, 50)
    step = gms_mass_step(4, TS, SUBSTEPS)
    p = np.concatenate([[1.0], THESIS_GMS.vector()])
    x = np.zeros(10)
    states = []
    for uk in u:
        x = np.array(step(x, uk, p)[0]).ravel()
        states.append(x)
    x_next, y = (np.array(a) for a in gms_mass_rollout(4, TS, 50, SUBSTEPS)(np.zeros(10), u.reshape(1, -1), p))
    np.testing.assert_allclose(x_next, np.array(states).T, rtol=0, atol=1e-12)
    assert y.shape == (2, 50)


def test_small_step_force_keeps_every_block_sticking():
    u0 = 0.1  # N
    result = simulate_gms_mass(THESIS_GMS, 1.0, np.full(N_SAMPLES, u0), TS)
    assert not result.slipping.any()
    # all sticking: an undamped oscillator of stiffness K about u0 / K, between 0 and 2 u0 / K
    assert result.x.min() >= -1e-3 * u0 / K_TOTAL and result.x.max() <= 2 * u0 / K_TOTAL * 1.001
    assert abs(result.x.mean() - u0 / K_TOTAL) < 0.02 * u0 / K_TOTAL
    np.testing.assert_allclose(result.F_blocks, np.outer(THESIS_GMS.k, result.x), rtol=1e-9, atol=1e-15)
    # its period is 2 pi sqrt(m / K)
    deviation = result.x - u0 / K_TOTAL
    ups = np.flatnonzero((deviation[:-1] < 0) & (deviation[1:] >= 0))
    period = np.mean(np.diff(ups)) * TS
    assert period == pytest.approx(2 * np.pi / np.sqrt(K_TOTAL), rel=0.01)


def test_moderate_step_force_slips_some_blocks_but_stays_in_presliding():
    # 0.3 N < F_S: the undamped overshoot (2 u0 / K) and the drop of s(v) with speed break the stiff
    # blocks, but the soft one holds and the mass does not slide
    result = simulate_gms_mass(THESIS_GMS, 1.0, np.full(N_SAMPLES, 0.3), TS)
    assert result.slipping[0].any() and not result.slipping[3].any()
    assert np.abs(result.x).max() < THESIS_GMS.alpha[3] * THESIS_STRIBECK.F_S / THESIS_GMS.k[3]


def test_slow_ramp_breaks_away_between_the_first_block_and_the_static_level():
    u = np.arange(N_SAMPLES) * TS / 2.0 * 1.5  # 0 -> 1.5 N in 2 s
    result = simulate_gms_mass(THESIS_GMS, 1.0, u, TS)
    first_block = THESIS_GMS.alpha[0] * THESIS_STRIBECK.F_S * K_TOTAL / THESIS_GMS.k[0]  # 0.656 N
    sliding = np.argmax(np.abs(result.v) > 1e-3)
    assert first_block < u[sliding] <= THESIS_STRIBECK.F_S
    assert u[np.argmax(result.slipping[0])] == pytest.approx(first_block, rel=0.1)
    assert result.slipping[:, -1].all() and result.v[-1] > 0.1


def test_slow_ramp_below_break_away_gives_the_spring_displacement():
    u_end = 0.6  # N: quasi-static, F_1 = k_1 u / K = 0.24 N < alpha_1 F_S = 0.2625 N
    u = np.minimum(np.arange(N_SAMPLES) * TS, 1.0) * u_end
    result = simulate_gms_mass(THESIS_GMS, 1.0, u, TS)
    assert not result.slipping.any()
    assert result.x[-1] == pytest.approx(u_end / K_TOTAL, rel=0.01)
    assert np.abs(result.x).max() < 1.01 * u_end / K_TOTAL  # presliding range, no gross motion


def test_large_force_slips_every_block_and_friction_follows_stribeck():
    u0 = 3.0
    result = simulate_gms_mass(THESIS_GMS, 1.0, np.full(N_SAMPLES, u0), TS)
    T = N_SAMPLES * TS
    assert result.slipping[:, -500:].all()
    assert (u0 - THESIS_STRIBECK.F_S) * T * 0.9 < result.v[-1] < (u0 - THESIS_STRIBECK.F_C) * T
    assert np.all(np.diff(result.v[50:]) > 0)
    # sliding fast, s(v) -> F_C and the lag has died out
    assert result.F_f[-1] == pytest.approx(s_curve(result.v[-1]), abs=1e-3)


@pytest.mark.parametrize("velocity", [5e-3, -2e-3, 1e-3, 2e-2])
def test_gms_constant_velocity_sliding_reaches_the_stribeck_curve(velocity):
    response = gms_friction_response(THESIS_GMS, np.full(N_SAMPLES, velocity), TS)
    level = s_curve(velocity) * np.sign(velocity)
    assert response.slipping[:, -1].all()
    assert response.F_f[-1] == pytest.approx(level, rel=1e-9)  # eq. 5.6 summed: sum F_i -> s(v) sgn(v)
    np.testing.assert_allclose(response.F_blocks[:, -1], np.array(THESIS_GMS.alpha) * level, rtol=1e-9)
    np.testing.assert_allclose(response.x, np.arange(N_SAMPLES) * TS * velocity, rtol=1e-12, atol=1e-18)


def test_gms_presliding_is_a_parallel_spring_and_slipping_blocks_restick_on_reversal():
    # a small displacement oscillation: all blocks stick, F_f = (sum k_i) x
    t = np.arange(N_SAMPLES) * TS
    amplitude = 5e-6  # m: k_1 x = 0.05 N < alpha_1 F_C
    v = amplitude * 2 * np.pi * np.cos(2 * np.pi * t)
    small = gms_friction_response(THESIS_GMS, v, TS)
    assert not small.slipping.any()
    np.testing.assert_allclose(small.F_f, K_TOTAL * small.x, rtol=0, atol=1e-12)
    # a large one: the blocks slip, then stick again at each reversal of the velocity
    large = gms_friction_response(THESIS_GMS, 1e3 * v, TS)
    assert large.slipping.any()
    reversals = np.flatnonzero(np.diff(np.sign(large.v)) != 0) + 1
    assert reversals.size >= 3
    for k in reversals:
        assert not large.slipping[:, k + 1].all()
    assert np.abs(large.F_f).max() <= THESIS_STRIBECK.F_S + 1e-12


@pytest.mark.parametrize("velocity", [3e-3, -1e-3, 1e-2])
def test_lugre_steady_state_is_the_static_model(velocity):
    params = LuGreParameters(sigma_V=5.0)
    response = lugre_friction_response(params, np.full(N_SAMPLES, velocity), TS)
    expected = s_curve(velocity) * np.sign(velocity) + 5.0 * velocity  # eq. 2.71
    assert response.F_f[-1] == pytest.approx(expected, rel=1e-9)
    assert response.state[-1] == pytest.approx(s_curve(velocity) * np.sign(velocity) / params.sigma_0, rel=1e-9)


def test_lugre_transient_matches_closed_form():
    # constant v: z' = v - (sigma_0 |v| / s) z is linear, z(t) = z_ss (1 - exp(-sigma_0 |v| t / s))
    params = LuGreParameters()
    velocity = 1e-3
    response = lugre_friction_response(params, np.full(200, velocity), TS)
    s = s_curve(velocity)
    rate = params.sigma_0 * velocity / s
    z = s / params.sigma_0 * (1 - np.exp(-rate * response.t))
    np.testing.assert_allclose(response.state, z, rtol=1e-7, atol=1e-14)
    F = params.sigma_0 * z + params.sigma_1 * (velocity - rate * z)
    np.testing.assert_allclose(response.F_f, F, rtol=1e-6, atol=1e-9)


def test_dahl_closed_form_and_bounded_by_coulomb(rng):
    params = DahlParameters()
    velocity = 2e-3
    response = dahl_friction_response(params, np.full(200, velocity), TS)
    closed = params.F_C * (1 - np.exp(-params.sigma * velocity * response.t / params.F_C))
    np.testing.assert_allclose(response.F_f, closed, rtol=1e-6, atol=1e-12)
    v = np.repeat(rng.normal(0, 2e-2, N_SAMPLES // 20), 20)
    random = dahl_friction_response(params, v, TS)
    assert np.abs(random.F_f).max() <= params.F_C * (1 + 1e-12)
    assert np.abs(random.F_f).max() > 0.99 * params.F_C


def test_masses_under_lugre_and_dahl_rest_below_and_slide_above_the_friction_level():
    below = simulate_lugre_mass(LuGreParameters(), 1.0, np.full(N_SAMPLES, 0.1), TS)
    assert np.abs(below.x[0]).max() < 1e-4  # presliding: bristles deflect, no gross motion
    above = simulate_lugre_mass(LuGreParameters(), 1.0, np.full(N_SAMPLES, 0.4), TS, substeps=40)
    assert above.y[0, -1] == pytest.approx((0.4 - 0.2) * N_SAMPLES * TS, rel=0.1)  # v' -> (u - F_C) / m
    assert above.y[1, -1] == pytest.approx(s_curve(above.y[0, -1]), abs=1e-3)
    dahl = simulate_dahl_mass(DahlParameters(), 1.0, np.full(N_SAMPLES, 0.4), TS, substeps=40)
    assert dahl.y[1, -1] == pytest.approx(0.2, rel=1e-6)
    assert np.abs(dahl.y[1]).max() <= 0.2 * (1 + 1e-12)


def test_lugre_mass_reports_too_few_substeps():
    with pytest.raises(InputError, match="^substeps"):
        simulate_lugre_mass(LuGreParameters(), 1.0, np.full(N_SAMPLES, 2.0), TS, substeps=10)


def test_parameter_vectors_round_trip():
    vector = THESIS_GMS.vector()
    assert vector.tolist() == [24.0, 1.05, 0.2, 9.8e-4, 0.78, 0.25, 0.25, 0.25, 0.25, 1e4, 7e3, 5e3, 3e3]
    assert GMSParameters.from_vector(vector) == THESIS_GMS
    assert THESIS_GMS.names() == gms_param_names(4)
    assert THESIS_GMS.names()[:6] == ("C", "F_S", "F_C", "V_S", "sigma_S", "alpha_1")
    assert len(THESIS_GMS.units()) == vector.size
    assert LuGreParameters.from_vector(LuGreParameters().vector()) == LuGreParameters()
    assert DahlParameters.from_vector([3.0, 0.5]) == DahlParameters(3.0, 0.5)


@pytest.mark.parametrize("kwargs, field", [
    ({"alpha": (0.5, 0.3), "k": (1.0, 1.0)}, "alpha"),
    ({"alpha": (0.5, 0.5), "k": (1.0, -1.0)}, "k_2"),
    ({"alpha": (), "k": ()}, "alpha"),
    ({"alpha": (0.1,) * 11, "k": (1.0,) * 11}, "alpha"),
    ({"alpha": (0.5, 0.5), "k": (1.0,)}, "k"),
    ({"alpha": (1.5, -0.5), "k": (1.0, 1.0)}, "alpha_2"),
    ({"C": 0.0}, "C"),
    ({"stribeck": StribeckParameters(F_V=0.1)}, "stribeck.F_V"),
])
def test_gms_parameter_errors_name_the_field(kwargs, field):
    with pytest.raises(InputError, match=rf"^{field}\b"):
        GMSParameters(**kwargs)


def test_sum_of_alpha_message_is_clear():
    with pytest.raises(InputError, match="sum to 1"):
        GMSParameters(alpha=(0.4, 0.4), k=(1.0, 1.0))
    with pytest.raises(InputError, match="^vector"):
        GMSParameters.from_vector(np.ones(6))


@pytest.mark.parametrize("mass", [0.0, -1.0, float("nan")])
def test_simulate_gms_mass_rejects_non_positive_mass(mass):
    with pytest.raises(InputError, match="^mass"):
        simulate_gms_mass(THESIS_GMS, mass, np.zeros(10), TS)


def test_simulate_and_response_reject_bad_records():
    with pytest.raises(InputError, match="^u"):
        simulate_gms_mass(THESIS_GMS, 1.0, [0.0, np.nan], TS)
    with pytest.raises(InputError, match="^x0"):
        simulate_gms_mass(THESIS_GMS, 1.0, np.zeros(10), TS, x0=np.full(10, 0.5))
    with pytest.raises(InputError, match="^Ts"):
        gms_friction_response(THESIS_GMS, np.zeros(10), -1.0)
    with pytest.raises(InputError, match="^substeps"):
        simulate_gms_mass(THESIS_GMS, 1.0, np.zeros(10), TS, substeps=0)
    with pytest.raises(InputError, match="^sigma_1"):
        LuGreParameters(sigma_1=-1.0)
    with pytest.raises(InputError, match="^sigma"):
        DahlParameters(sigma=0.0)
