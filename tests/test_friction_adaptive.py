"""Linearly parameterised GMS model (eq. 5.17-5.20), adaptive laws (5.21-5.33, 5.46-5.56), settings, trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from identification.stribeck_fit import evaluate_polynomial
from workbench.controllers.friction_adaptive import (
    AdaptiveSettings,
    Estimates,
    PIDSettings,
    adaptation_rates,
    adaptive_parameter_vector,
    adaptive_state_size,
    adaptive_step,
    check_order,
    estimated_friction,
    parameter_scales,
    split_adaptive_state,
    true_theta,
)
from workbench.errors import InputError
from workbench.plants.friction import GMSParameters, gms_friction_response
from workbench.plants.stribeck import StribeckParameters, stribeck_curve
from workbench.trajectories import (
    Trajectory,
    check_trajectory,
    multisine_velocity,
    position_ramp,
    position_steps,
    velocity_steps,
)

H = 1e-4


def test_regressor_reproduces_gms_force_when_polynomial_is_exact():
    # A Stribeck curve that is a polynomial exactly (F_S = F_C: s = beta_1) and a slip lag that is
    # instantaneous (C = 1e6: relaxation factor 1/(1 + hC/s) = 1/501 per step): eq. 5.20 with
    # delta_S = 0 and delta_D -> 0. The workbench's own GMS implementation is the reference.
    gms = GMSParameters(C=1e6, stribeck=StribeckParameters(F_S=0.3, F_C=0.3))
    t = np.arange(20000) * H
    v = 2e-3 * np.sin(2 * np.pi * t) + 1e-3 * np.sin(2 * np.pi * 2.3 * t + 1)  # 8 reversals, presliding
    plant = gms_friction_response(gms, v, H, substeps=1)
    theta = true_theta(gms.k, gms.alpha, [0.3, 0.0, 0.0, 0.0])
    model = estimated_friction(theta, v, H, 4, 4)
    # plant F_f[k] is the force before sample k's update; the model's F[k] after it
    error = plant.F_f[1:] - model["F"][:-1]
    assert np.max(np.abs(error)) < 5e-6  # the lag's first step after a break-away: (h k |v|) / 501
    assert np.median(np.abs(error)) < 1e-12
    assert np.ptp(plant.F_f) > 0.5  # the record covers full stick-slip cycles
    # F = theta^T omega exactly (eq. 5.23)
    np.testing.assert_allclose(model["F"], theta @ model["omega"], rtol=0, atol=1e-15)


def test_regressor_error_in_steady_sliding_is_the_stribeck_approximation_error():
    # Steady sliding at v0 with a fast lag: every block at alpha_i s(v0), so F_f - theta^T omega = s - s* (eq. 5.20).
    gms = GMSParameters(C=1e6)
    beta = np.array([0.92, -516.0, 1.37e5, -1.24e7])
    for v0 in (1e-3, -2.5e-3, 4e-3):
        v = np.full(4000, v0)
        plant = gms_friction_response(gms, v, H, substeps=1)
        model = estimated_friction(true_theta(gms.k, gms.alpha, beta), v, H, 4, 4)
        expected = np.sign(v0) * (stribeck_curve(v0) - evaluate_polynomial(beta, v0))
        assert plant.F_f[-1] - model["F"][-1] == pytest.approx(expected, abs=1e-6)
        assert np.all(model["slipping"][:, -1])


def _numpy_adaptive_step(mode, c, ref, meas, settings, N, n, h):
    """Eq. 5.21-5.33 (velocity) or 5.46-5.56 (position), one forward-Euler step, plain Python."""
    c = list(map(float, c))
    m_hat, theta = c[0], c[1:1 + N + N * n]
    Delta = c[1 + N + N * n]
    rest = c[2 + N + N * n:]
    dx, slip, v_last, v_prev, t = rest[:N], rest[N:2 * N], rest[2 * N:3 * N], rest[3 * N], rest[3 * N + 1]
    x_d, v_d, a_d = ref
    x, v = meas
    crossed = v_prev * v <= 0
    omega_stick, omega_slip, new = [], [], {"dx": [], "slip": [], "v_last": []}

    def level(i, speed):
        return sum(theta[N + i * n + j] * speed ** j for j in range(n))

    for i in range(N):
        slipping = slip[i] > 0.5 and not crossed
        last = v if slipping else v_last[i]
        d = 0.0 if slipping else dx[i] + h * v
        onset = math.copysign(1.0, last) * level(i, abs(last)) if last != 0 else 0.0
        force = onset if slipping else theta[i] * d + onset
        breaks = force * v > 0 and abs(force) > level(i, abs(v))
        new["dx"].append(d)
        new["slip"].append(1.0 if (slipping or breaks) else 0.0)
        new["v_last"].append(last)
        omega_stick.append(0.0 if slipping else d)
        sign = 0.0 if last == 0 else math.copysign(1.0, last)
        omega_slip += [sign * abs(last) ** j for j in range(n)]
    omega = np.array(omega_stick + omega_slip)
    F_hat = float(np.dot(theta, omega))
    s = settings
    e_1, e_1_dot = x_d - x, v_d - v
    if mode == "velocity":
        e = e_1_dot
        u = m_hat * a_d + s.kappa * e + F_hat
        mass_signal = a_d
    else:
        e = e_1_dot + s.kappa * e_1
        u = m_hat * a_d + s.kappa * e + e_1 + m_hat * s.kappa * e_1_dot + F_hat
        mass_signal = a_d + s.kappa * e_1_dot
    lam = Delta * s.eta_Delta * math.tanh((s.a + s.b * t) * e) if s.robust else 0.0
    u += lam
    Gamma = adaptation_rates(N, n, s) / parameter_scales(N, n, s) ** 2  # Gamma_theta in SI
    leak = s.sigma_theta * adaptation_rates(N, n, s)
    theta_next = np.array(theta) + h * (Gamma * omega * e - leak * np.array(theta))
    m_next = m_hat + h * (s.gamma_m * mass_signal * e - s.sigma_m * s.gamma_m * m_hat)
    Delta_next = Delta + h * (s.gamma_Delta * abs(e) - s.sigma_Delta * s.gamma_Delta * Delta)
    c_next = np.concatenate([[m_next], theta_next, [Delta_next], new["dx"], new["slip"], new["v_last"], [v, t + h]])
    return c_next, u, F_hat, lam


@pytest.mark.parametrize("mode", ["velocity", "position"])
def test_adaptive_laws_match_their_equations(mode, rng):
    N, n = 4, 4
    settings = AdaptiveSettings(gamma_m=3e3, sigma_m=1e-3, sigma_theta=1e-3, b=500.0)
    fun = adaptive_step(mode, N, n, H)
    p = adaptive_parameter_vector(N, n, settings)
    theta = np.concatenate([rng.uniform(5e3, 1.5e4, N), (rng.uniform(0.1, 0.3, (N, 1)) * [1, -400, 1e5, -1e7]).ravel()])
    for case in range(12):
        slip = (rng.random(N) < 0.5).astype(float)
        c = np.concatenate([[rng.uniform(0.5, 1.5)], theta, [rng.uniform(0, 1e-3)], rng.uniform(-3e-5, 3e-5, N), slip,
                            rng.uniform(-3e-3, 3e-3, N), [rng.uniform(-3e-3, 3e-3), rng.uniform(0, 5)]])
        ref = rng.uniform(-1e-3, 1e-3, 3) * [1, 3, 100]
        meas = rng.uniform(-1e-3, 1e-3, 2) * [1, 3]
        c_next, u, out = (np.array(a).ravel() for a in fun(c, ref, meas, p))
        c_ref, u_ref, F_ref, lam_ref = _numpy_adaptive_step(mode, c, ref, meas, settings, N, n, H)
        np.testing.assert_allclose(c_next, c_ref, rtol=1e-12, atol=1e-15)
        assert u == pytest.approx(u_ref, rel=1e-12, abs=1e-15)
        assert out[0] == pytest.approx(F_ref, rel=1e-12, abs=1e-15) and out[1] == pytest.approx(lam_ref, abs=1e-15)
    parts = split_adaptive_state(c_next, N, n)
    assert parts["theta"].size == N + N * n and c_next.size == adaptive_state_size(N, n)


def test_mass_law_uses_e_v_in_velocity_control():
    # errata item 9: m-hat' = gamma_m x_d'' e_v (eq. 5.31 printed e_2)
    N, n = 1, 1
    s = AdaptiveSettings(gamma_m=2.0, sigma_m=0.0, robust=False, gamma_slip=0.0, gamma_stick=0.0)
    fun = adaptive_step("velocity", N, n, H)
    c = np.zeros(adaptive_state_size(N, n))
    c[0] = 1.0
    c_next = np.array(fun(c, [0.0, 1e-3, 0.5], [1.0, 0.0], adaptive_parameter_vector(N, n, s))[0]).ravel()
    # e_v = 1e-3 (the position error 1.0 m must not enter)
    assert c_next[0] - 1.0 == pytest.approx(H * 2.0 * 0.5 * 1e-3, rel=1e-12)


@pytest.mark.parametrize("field, value, fragment", [
    ("kappa", 0.0, "kappa"), ("kappa", -5.0, "kappa"), ("eta_Delta", 1.0, "eta_Delta must be a finite number > 1"),
    ("eta_Delta", 0.5, "eta_Delta"), ("gamma_m", -1.0, "gamma_m"), ("gamma_slip", -1e3, "gamma_slip"),
    ("sigma_theta", float("nan"), "sigma_theta"), ("a", 0.0, "a must"), ("v_scale", 0.0, "v_scale"),
    ("robust", 1, "robust"),
])
def test_settings_reject_non_physical_gains(field, value, fragment):
    with pytest.raises(InputError, match=fragment):
        AdaptiveSettings(**{field: value})


def test_pid_settings_and_estimates_validate():
    with pytest.raises(InputError, match="k_P"):
        PIDSettings(k_P=0.0)
    with pytest.raises(InputError, match="k_I"):
        PIDSettings(k_I=-1.0)
    assert PIDSettings().name == "pd" and PIDSettings(k_I=1.0).name == "pid"
    with pytest.raises(InputError, match="theta_slip"):
        Estimates(1.0, (1.0, 2.0), ((0.1,),))
    with pytest.raises(InputError, match="m must"):
        Estimates(0.0, (1.0,), ((0.1,),))
    est = Estimates.uniform(1.0, (1e4, 5e3), [0.4, -100.0])
    np.testing.assert_allclose(est.beta, [0.4, -100.0])
    assert Estimates.from_theta(1.0, est.theta(), 2).theta_slip == est.theta_slip


def test_order_must_match_the_fitted_coefficients():
    np.testing.assert_array_equal(check_order([1.0, 2.0, 3.0, 4.0], 4), [1, 2, 3, 4])
    with pytest.raises(InputError, match="order 3 does not match the 4 fitted"):
        check_order([1.0, 2.0, 3.0, 4.0], 3)


def test_trajectory_derivatives_are_exact(rng):
    # closed-form x, v, a against central differences of the finer signal (the check itself is the spec)
    for trajectory in (velocity_steps(rng, 4.0, H, blend=0.05), position_steps(rng, 4.0, H, blend=0.3),
                       position_ramp(2.0, H, speed=2e-4), multisine_velocity(rng, 3.0, H)):
        dv = (trajectory.x[2:] - trajectory.x[:-2]) / (2 * H)
        da = (trajectory.v[2:] - trajectory.v[:-2]) / (2 * H)
        assert np.max(np.abs(dv - trajectory.v[1:-1])) <= 1e-4 * np.max(np.abs(trajectory.v)) + 1e-12
        assert np.max(np.abs(da - trajectory.a[1:-1])) <= 1e-3 * np.max(np.abs(trajectory.a)) + 1e-12
        check_trajectory(trajectory)
        assert trajectory.v[0] == 0 and trajectory.x[0] == 0


def test_trajectory_bounds_and_bad_input(rng):
    steps = velocity_steps(rng, 5.0, H, v_max=4e-3, blend=0.05)
    assert np.max(np.abs(steps.a)) <= 1.875 * 8e-3 / 0.05 * (1 + 1e-9)
    assert np.max(np.abs(steps.v)) <= 4e-3
    with pytest.raises(InputError, match="blend"):
        velocity_steps(rng, 5.0, H, blend=0.0)  # a jump: no bounded second derivative
    with pytest.raises(InputError, match="blend"):
        position_steps(rng, 5.0, H, hold=0.5, blend=1.0)
    t = np.arange(1000) * H
    v = np.where(t > 0.05, 1e-3, 0.0)  # a raw step
    jump = Trajectory(t, np.cumsum(v) * H, v, np.zeros_like(t))
    with pytest.raises(InputError, match="second derivative"):
        check_trajectory(jump)
    with pytest.raises(InputError, match="max_acceleration"):
        check_trajectory(steps, max_acceleration=1e-3)
