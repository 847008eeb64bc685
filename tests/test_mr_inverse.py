"""Damper laws (thesis 2.48, 4.73-4.80, 4.87-4.99): the adaptive laws against plain-numpy versions of their
equations, the robust error root, tracking bounds on the true damper, saturation, floats vs SX, validation."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from workbench.controllers.mr_inverse import (
    ClippedOptimal,
    ForwardModelInverse,
    ForwardModelSettings,
    InverseModelInverse,
    InverseModelSettings,
    PassiveVoltage,
    forward_model_update,
    simulate_damper_law,
    solve_robust_error,
)
from workbench.errors import InputError
from workbench.plants.mr_damper import THESIS_DAMPER, LuGreDamper

H = 1e-3


def _zoh(z, xdot, a0, drive, h):
    s = a0 * abs(xdot) * h
    return z * math.exp(-s) + (drive * h * (1 - math.exp(-s)) / s if s > 0 else drive * h)


def _true_damper(z, xdot, v, p=THESIS_DAMPER):
    v = min(max(v, 0.0), p.v_max)
    force = p.sigma_a * z + p.sigma_0 * z * v + p.sigma_1 * (xdot - p.a_0 * abs(xdot) * z) + p.sigma_2 * xdot \
        + p.sigma_b * xdot * v
    return _zoh(z, xdot, p.a_0, xdot, H), force


def _forward_reference(settings, force_desired, xdot):
    """Eq. 4.73-4.80 in numpy with Gamma_M = settings.gamma_matrix(), on the true damper (plain loop)."""
    theta = settings.theta0().copy()
    gamma_m = settings.gamma_matrix()
    s = np.asarray(settings.scale)
    zh, xd_prev, v_prev, force_prev, z = 0.0, 0.0, 0.0, 0.0, 0.0
    L, a0 = settings.observer_gain, settings.a_0
    voltages, forces, thetas = [], [], []
    for fa, xd in zip(force_desired, xdot):
        phi = np.array([zh, zh * v_prev, -abs(xd_prev) * zh, xd_prev, xd_prev * v_prev])  # 4.73
        eps = theta @ phi - force_prev  # 4.74
        norm2 = settings.c_1 + np.sum((s * phi) ** 2)
        theta = theta - H * (gamma_m @ phi * eps / norm2 + settings.gamma * settings.sigma_m * theta)  # 4.76
        zh = _zoh(zh, xd_prev, a0, xd_prev - L * eps, H)  # 4.75
        rho = theta[1] * zh + theta[4] * xd  # 4.77
        d_rho = rho if abs(rho) > settings.delta else math.copysign(settings.delta, rho)  # 4.78
        f_hat = theta[0] * zh - theta[2] * abs(xd) * zh + theta[3] * xd - theta[2] / a0 * L * eps
        v = min(max((fa - f_hat) / d_rho, 0.0), settings.v_max)  # 4.79-4.80
        z, force = _true_damper(z, xd, v)[0], _true_damper(z, xd, v)[1]
        voltages.append(v)
        forces.append(force)
        thetas.append(theta.copy())
        xd_prev, v_prev, force_prev = xd, v, force
    return np.array(voltages), np.array(forces), np.array(thetas).T


def _inverse_reference(settings, force_desired, xdot):
    """Eq. 4.87-4.99 in numpy (robust error root by brentq), on the true damper (plain loop)."""
    theta = settings.initial_theta().copy()
    gamma_c = settings.gamma_matrix()
    scales = settings.scales()
    exps = settings.exponents()
    delta, z_model, t, xd_prev, v_prev, force_prev, z = settings.delta0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    regressor = lambda f, xd, zz: np.array([f * np.sign(xd) * abs(xd) ** i * abs(zz) ** j for i, j in exps])
    voltages, forces, thetas = [], [], []
    for fa, xd in zip(force_desired, xdot):
        phi = regressor(force_prev, xd_prev, z_model)  # 4.91
        norm = math.sqrt(settings.c_2 + np.sum((phi / scales) ** 2))
        e0 = (theta @ phi - v_prev) / norm
        c, k = delta * settings.eta_c, settings.a + settings.b * t
        # eps_N = vh_N - v_N with vh_N = theta^T phi_N + mu_N, mu_N = -Delta eta tanh(k eps_N)  (4.92-4.94)
        eps = 0.0 if e0 == 0 else brentq(lambda e: e + c * math.tanh(k * e) - e0, -abs(e0), abs(e0), xtol=1e-15)
        theta = theta - H * (gamma_c @ phi / norm * eps + settings.gamma * settings.sigma_c * theta)  # 4.95
        delta = delta + H * settings.gamma_delta * (abs(eps) - settings.sigma_delta * delta)  # 4.96
        z_model = _zoh(z_model, xd_prev, settings.a_0, xd_prev, H)  # 4.88
        v = min(max(theta @ regressor(fa, xd, z_model), 0.0), settings.v_max)  # 4.97-4.99
        z, force = _true_damper(z, xd, v)
        voltages.append(v)
        forces.append(force)
        thetas.append(theta.copy())
        xd_prev, v_prev, force_prev, t = xd, v, force, t + H
    return np.array(voltages), np.array(forces), np.array(thetas).T


def _feasible_demand(n, seed):
    """A random velocity and the force the true damper gives at a random admissible voltage."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    xdot = sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in
               zip(rng.uniform(0.01, 0.04, 5), rng.uniform(0.3, 3.5, 5), rng.uniform(0, 6, 5)))
    voltage = np.clip(1.25 + 0.9 * np.sin(2 * np.pi * 0.7 * t) + 0.5 * np.sin(2 * np.pi * 1.9 * t + 1), 0, 2.5)
    return xdot, LuGreDamper().rollout(xdot, voltage).force


def test_forward_law_matches_its_equations():
    xdot, demand = _feasible_demand(300, 0)
    settings = ForwardModelSettings(observer_gain=1e-3, gamma=50.0)
    run = simulate_damper_law(ForwardModelInverse(settings), LuGreDamper(), demand, xdot)
    v_ref, f_ref, theta_ref = _forward_reference(settings, demand, xdot)
    np.testing.assert_allclose(run.voltage, v_ref, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(run.force, f_ref, rtol=1e-8, atol=1e-7)
    np.testing.assert_allclose(run.law_states[:5], theta_ref, rtol=1e-8)


def test_inverse_law_matches_its_equations():
    xdot, demand = _feasible_demand(300, 1)
    settings = InverseModelSettings(delta0=0.05, gamma_delta=5.0, sigma_delta=1.0)
    run = simulate_damper_law(InverseModelInverse(settings), LuGreDamper(), demand, xdot)
    v_ref, f_ref, theta_ref = _inverse_reference(settings, demand, xdot)
    np.testing.assert_allclose(run.voltage, v_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(run.force, f_ref, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(run.law_states[:10], theta_ref, rtol=1e-7, atol=1e-12)
    assert np.all(run.law_states[10] >= 0)  # Delta_C stays non-negative


def test_robust_error_root_matches_brentq():
    rng = np.random.default_rng(2)
    for _ in range(200):
        e0, c, k = rng.normal(0, 1), rng.uniform(0, 2), 10 ** rng.uniform(-1, 5)
        ours = float(solve_robust_error(e0, c, k))
        ref = brentq(lambda e: e + c * math.tanh(k * e) - e0, -abs(e0) - 1, abs(e0) + 1, xtol=1e-14)
        assert ours == pytest.approx(ref, abs=1e-10 + 1e-8 * abs(e0))
    # large k: a dead zone of half-width c (eps ~ atanh(e0 / c) / k)
    assert float(solve_robust_error(0.3, 0.5, 1e8)) == pytest.approx(math.atanh(0.6) / 1e8, rel=1e-6)
    assert float(solve_robust_error(0.8, 0.5, 1e8)) == pytest.approx(0.3, rel=1e-6)


def test_forward_sensitivity_of_the_observer_to_a0_matches_central_differences():
    rng = np.random.default_rng(3)
    settings = ForwardModelSettings()
    theta = list(settings.theta0())
    n = 200
    xdot, volt, force = rng.uniform(-0.2, 0.2, n), rng.uniform(0, 2.5, n), rng.uniform(-500, 500, n)

    def run(a0):
        z, zeta = 0.0, 0.0
        for xd, v, f in zip(xdot, volt, force):
            _, z, _, zeta, _ = forward_model_update(theta, z, a0, zeta, xd, v, f, settings, H)
        return z, zeta

    _, zeta = run(190.0)
    step = 1e-4
    fd = (run(190.0 + step)[0] - run(190.0 - step)[0]) / (2 * step)
    assert zeta == pytest.approx(fd, rel=1e-5)


def test_forward_inverse_tracks_a_feasible_demand_on_the_true_damper():
    xdot, demand = _feasible_demand(12000, 4)
    run = simulate_damper_law(ForwardModelInverse(), LuGreDamper(), demand, xdot)
    late = slice(6000, None)
    error = np.sqrt(np.mean((run.force - demand)[late] ** 2))
    assert error < 0.02 * np.sqrt(np.mean(demand[late] ** 2))


def test_inverse_model_beats_every_constant_voltage():
    xdot, demand = _feasible_demand(12000, 5)
    late = slice(6000, None)
    rms = lambda f: float(np.sqrt(np.mean((f - demand)[late] ** 2)))
    passive = min(rms(LuGreDamper().rollout(xdot, v).force) for v in np.linspace(0, 2.5, 11))
    run = simulate_damper_law(InverseModelInverse(), LuGreDamper(), demand, xdot)
    assert rms(run.force) < 0.8 * passive


@pytest.mark.parametrize("law", [ForwardModelInverse(), InverseModelInverse(), ClippedOptimal(), PassiveVoltage(9.0)])
def test_voltage_stays_in_0_vmax_even_for_infeasible_demands(law):
    rng = np.random.default_rng(6)
    n = 3000
    xdot = 0.1 * np.sin(np.arange(n) * H * 9) + 0.02 * rng.standard_normal(n)
    demand = 3000 * rng.standard_normal(n)  # often of the wrong sign or too large
    run = simulate_damper_law(law, LuGreDamper(), demand, xdot)
    assert np.all(np.isfinite(run.voltage)) and np.all(np.isfinite(run.force))
    if isinstance(law, PassiveVoltage):
        np.testing.assert_allclose(run.force, LuGreDamper().rollout(xdot, 2.5).force)  # the damper saturates
    else:
        assert run.voltage.min() >= 0 and run.voltage.max() <= THESIS_DAMPER.v_max


def test_clipped_optimal_is_eq_2_48():
    law = ClippedOptimal(2.5)
    for fa, fmr, expected in [(100, 50, 2.5), (100, 150, 0.0), (-100, -50, 2.5), (-100, -150, 0.0),
                              (100, -50, 0.0), (-100, 50, 0.0), (100, 0.0, 0.0)]:
        state, v = law.step(np.zeros(0), fa, 0.1, fmr, H)
        assert v == expected and state.size == 0


@pytest.mark.parametrize("law", [ForwardModelInverse(), InverseModelInverse(), ClippedOptimal()])
def test_law_step_on_floats_and_sx_agree(law):
    rng = np.random.default_rng(7)
    x = ca.SX.sym("x", law.n_states)
    fa, xd, fm = ca.SX.sym("fa"), ca.SX.sym("xd"), ca.SX.sym("fm")
    x_next, v = law.step(x, fa, xd, fm, H)
    fun = ca.Function("f", [x, fa, xd, fm], [x_next, v])
    state = law.initial_state()
    for _ in range(20):
        args = (rng.normal(0, 400), rng.normal(0, 0.1), rng.normal(0, 400))
        num_state, num_v = law.step(state, *args, H)
        sym_state, sym_v = fun(state, *args)
        np.testing.assert_allclose(num_state, np.asarray(sym_state).ravel(), rtol=1e-12, atol=1e-15)
        assert num_v == pytest.approx(float(sym_v), rel=1e-12, abs=1e-12)
        state = num_state
    assert len(law.state_names) == law.n_states


def test_estimates_accept_both_orientations_and_name_the_parameters():
    law = ForwardModelInverse()
    states = np.tile(law.initial_state()[:, None], (1, 4))
    a, b = law.estimates(states), law.estimates(states.T)
    for name in ("sigma_0", "sigma_1", "sigma_2", "sigma_a", "sigma_b", "a_0"):
        np.testing.assert_allclose(a[name], b[name])
    assert a["sigma_0"][0] == pytest.approx(0.5 * THESIS_DAMPER.sigma_0)
    assert a["sigma_1"][0] == pytest.approx(0.5 * THESIS_DAMPER.sigma_1)
    inverse = InverseModelInverse()
    assert set(inverse.estimates(np.zeros((15, 3)))) == {*(f"h_{i}" for i in range(1, 11)), "Delta_C", "z"}
    with pytest.raises(InputError, match="state_trajectory"):
        law.estimates(np.zeros((3, 3)))


def test_inverse_regressor_order_is_thesis_notes_item_7():
    settings = InverseModelSettings()
    assert settings.n_terms == 10
    # h_{i + (m+1) j + 1}: h_1..h_5 are |xdot|^0..4, h_6..h_10 the same times |z|
    assert settings.exponents() == [(i, j) for j in range(2) for i in range(5)]


@pytest.mark.parametrize("build, field", [
    (lambda: InverseModelSettings(eta_c=1.0), "eta_c"),
    (lambda: InverseModelSettings(m=-1), "m"),
    (lambda: InverseModelSettings(gamma=-1.0), "gamma"),
    (lambda: InverseModelSettings(theta0=(1.0, 2.0)), "theta0"),
    (lambda: ForwardModelSettings(delta=0.0), "delta"),
    (lambda: ForwardModelSettings(v_max=-2.5), "v_max"),
    (lambda: ForwardModelSettings(gain_shape=-np.eye(5)), "gain_shape"),
    (lambda: ForwardModelSettings(scale=(1.0, 2.0)), "scale"),
    (lambda: ForwardModelSettings(a_0_bounds=(200.0, 300.0)), "a_0_bounds"),
    (lambda: PassiveVoltage(-1.0), "voltage"),
    (lambda: ClippedOptimal(0.0), "v_max"),
    (lambda: ForwardModelInverse().step(np.zeros(3), 0.0, 0.0, 0.0), "state"),
])
def test_validation_errors_name_the_field(build, field):
    with pytest.raises(InputError, match=field):
        build()


def test_robustifying_term_has_the_sign_the_lyapunov_bound_needs():
    """errata item 8: with 4.94's sign, mu eps = -Delta eta tanh(k eps) eps <= 0 at the solved eps."""
    rng = np.random.default_rng(8)
    for _ in range(200):
        e0, c, k = rng.normal(0, 1), rng.uniform(0, 2), 10 ** rng.uniform(-1, 4)
        eps = float(solve_robust_error(e0, c, k))
        mu = eps - e0  # eps = e0 + mu
        assert mu == pytest.approx(-c * math.tanh(k * eps), abs=1e-9)
        assert mu * eps <= 1e-15 and abs(eps) <= abs(e0) + 1e-15


def test_a_diverging_adaptive_run_is_reported():
    xdot, demand = _feasible_demand(2000, 9)
    stable = simulate_damper_law(ForwardModelInverse(), LuGreDamper(), demand, xdot)
    # an explicit Euler step far beyond its stability limit (h gamma |phi_N|^2 >> 2) blows the estimates up
    wild = simulate_damper_law(ForwardModelInverse(ForwardModelSettings(gamma=1e5)), LuGreDamper(), demand, xdot)
    assert not stable.diverged and wild.diverged
