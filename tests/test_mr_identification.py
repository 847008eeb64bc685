"""MR damper identification (thesis 4.9): batch LS against numpy.linalg.lstsq and the truth, standard
deviations against Monte-Carlo scatter, the recursive forward and inverse models converging, data checks."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from identification.mr_damper import (
    DamperData,
    batch_least_squares,
    damper_data,
    fit_inverse_model,
    gain_shape_forward,
    gain_shape_inverse,
    internal_state,
    recursive_forward,
    recursive_inverse,
)
from workbench.controllers.mr_inverse import ForwardModelSettings, InverseModelSettings
from workbench.errors import InputError
from workbench.plants.mr_damper import TABLE_4_3, THESIS_DAMPER, LuGreDamper, LuGreDamperParameters

H = 1e-3


def _experiment(n, seed, params=THESIS_DAMPER):
    """A random-velocity, random-voltage record through the damper: (t, x, v, F_true)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    xdot = sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in
               zip(rng.uniform(0.01, 0.04, 6), rng.uniform(0.2, 3.5, 6), rng.uniform(0, 6, 6)))
    voltage = np.repeat(rng.uniform(0, params.v_max, n // 200 + 1), 200)[:n]
    response = LuGreDamper(params).rollout(xdot, voltage, H)
    return t, response.x, voltage, response.force


def _z_loop(xdot, a0):
    z, out = 0.0, []
    for xd in xdot:
        out.append(z)
        s = a0 * abs(xd) * H
        z = z * math.exp(-s) + (xd * H * (1 - math.exp(-s)) / s if s > 0 else xd * H)
    return np.array(out)


@pytest.mark.parametrize("params", [THESIS_DAMPER, LuGreDamperParameters(**TABLE_4_3)])
def test_batch_ls_recovers_the_true_parameters_from_noise_free_data(params):
    data = damper_data(*_experiment(6000, 0, params), velocity="forward")
    fit = batch_least_squares(data)
    assert fit.converged
    np.testing.assert_allclose(fit.x, params.vector(), rtol=1e-4)
    assert fit.rms < 1e-4 * np.std(data.force)


def test_batch_ls_linear_part_is_numpy_lstsq_at_its_a0():
    t, x, v, F = _experiment(4000, 1)
    F = F + np.random.default_rng(1).normal(0, 5.0, F.size)
    data = damper_data(t, x, v, F, velocity="forward")
    fit = batch_least_squares(data)
    z = _z_loop(data.xdot, fit.x[5])
    phi = np.column_stack([z, z * data.voltage, -np.abs(data.xdot) * z, data.xdot, data.xdot * data.voltage])
    theta, *_ = np.linalg.lstsq(phi, data.force, rcond=None)
    np.testing.assert_allclose(fit.theta_m, theta, rtol=1e-7)
    assert fit.fun == pytest.approx(np.sum((data.force - phi @ theta) ** 2), rel=1e-9)
    # a_0 is a minimum of the projected cost
    for factor in (0.999, 1.001):
        zz = _z_loop(data.xdot, fit.x[5] * factor)
        p2 = np.column_stack([zz, zz * data.voltage, -np.abs(data.xdot) * zz, data.xdot, data.xdot * data.voltage])
        assert np.sum((data.force - p2 @ np.linalg.lstsq(p2, data.force, rcond=None)[0]) ** 2) > fit.fun


def test_standard_deviations_match_the_monte_carlo_scatter():
    t, x, v, F = _experiment(3000, 2)
    rng = np.random.default_rng(3)
    estimates, stds = [], []
    for _ in range(12):
        fit = batch_least_squares(damper_data(t, x, v, F + rng.normal(0, 10.0, F.size), velocity="forward"))
        estimates.append(fit.x)
        stds.append(fit.std)
    ratio = np.std(estimates, axis=0, ddof=1) / np.mean(stds, axis=0)
    assert np.all((ratio > 0.45) & (ratio < 2.0)), ratio


def test_sensitivity_of_z_to_a0_matches_central_differences():
    t, x, v, F = _experiment(2000, 4)
    data = damper_data(t, x, v, F, velocity="forward")
    _, zeta = internal_state(data.xdot, 190.0, H)
    step = 1e-3
    fd = (internal_state(data.xdot, 190.0 + step, H)[0] - internal_state(data.xdot, 190.0 - step, H)[0]) / (2 * step)
    np.testing.assert_allclose(zeta, fd, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(internal_state(data.xdot, 190.0, H)[0], _z_loop(data.xdot, 190.0), atol=1e-15)


def test_recursive_forward_model_converges_to_the_batch_estimates():
    data = damper_data(*_experiment(20000, 5), velocity="forward")
    fit = batch_least_squares(data)
    base = ForwardModelSettings(gamma=5.0, sigma_m=0.0)
    settings = replace(base, gain_shape=gain_shape_forward(fit.z, data.xdot, data.voltage, base))
    run = recursive_forward(data, settings)
    final = np.array([run.estimates[name][-1] for name in fit.names])
    np.testing.assert_allclose(final, fit.x, rtol=2e-3)
    assert np.sqrt(np.mean(run.eps[-2000:] ** 2)) < 1e-2 * np.std(data.force)
    # the eps reported is F_hat - F of the same sample
    np.testing.assert_allclose(run.force_model - data.force, run.eps)


def test_recursive_forward_model_adapts_a0_from_a_wrong_start():
    data = damper_data(*_experiment(30000, 6), velocity="forward")
    fit = batch_least_squares(data)
    base = ForwardModelSettings(a_0=1.5 * THESIS_DAMPER.a_0, gamma=2.0, gamma_a0=8.0, sigma_m=0.0,
                                a_0_bounds=(10.0, 4000.0))
    settings = replace(base, gain_shape=gain_shape_forward(fit.z, data.xdot, data.voltage, base))
    run = recursive_forward(data, settings)
    assert run.a_0[0] == pytest.approx(1.5 * THESIS_DAMPER.a_0, rel=0.01)
    assert run.a_0[-1] == pytest.approx(THESIS_DAMPER.a_0, rel=0.01)
    for name in ("sigma_0", "sigma_a", "sigma_b"):
        assert run.estimates[name][-1] == pytest.approx(getattr(THESIS_DAMPER, name), rel=0.02)


def _inverse_exact_data(n, seed, theta_true, settings):
    """Synthetic data on which the inverse model (4.89) is exact: v = theta^T phi_C(F, xdot, z)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    xdot = sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in
               zip(rng.uniform(0.02, 0.06, 4), rng.uniform(0.3, 3.5, 4), rng.uniform(0, 6, 4)))
    force = 400 * np.sign(xdot) + 300 * np.sin(2 * np.pi * 0.37 * t) + 100 * rng.standard_normal(n)
    z = _z_loop(xdot, settings.a_0)
    phi = np.column_stack([force * np.sign(xdot) * np.abs(xdot) ** i * np.abs(z) ** j for i, j in settings.exponents()])
    return DamperData(h=H, xdot=xdot, voltage=phi @ theta_true, force=force), z, phi


def test_inverse_model_fit_is_lstsq_and_the_recursive_law_converges_to_an_exact_model():
    settings = InverseModelSettings(gamma_delta=0.0, delta0=0.0, sigma_c=0.0, gamma=20.0)
    theta_true = settings.initial_theta() * np.linspace(1.0, 2.0, 10) + 1e-3 / settings.scales()
    data, z, phi = _inverse_exact_data(30000, 7, theta_true, settings)
    fit = fit_inverse_model(data.xdot, data.force, data.voltage, z, settings)
    np.testing.assert_allclose(fit.theta, np.linalg.lstsq(phi, data.voltage, rcond=None)[0], rtol=1e-6)
    np.testing.assert_allclose(fit.theta, theta_true, rtol=1e-6)
    weights = 1 / np.sqrt(settings.c_2 + np.sum((phi / settings.scales()) ** 2, axis=1))
    noisy = data.voltage + np.random.default_rng(8).normal(0, 0.05, data.voltage.size)
    weighted = fit_inverse_model(data.xdot, data.force, noisy, z, settings, normalised=True)
    ref = np.linalg.lstsq(phi * weights[:, None], noisy * weights, rcond=None)[0]
    np.testing.assert_allclose(weighted.theta, ref, rtol=1e-6)
    shaped = replace(settings, gain_shape=gain_shape_inverse(data.force, data.xdot, z, settings))
    run = recursive_inverse(data, shaped)
    prediction = phi @ run.theta[:, -1]
    assert np.sqrt(np.mean((prediction - data.voltage) ** 2)) < 1e-3 * np.std(data.voltage)
    np.testing.assert_allclose(run.z, z, atol=1e-15)


@pytest.mark.parametrize("mutate, message", [
    (lambda t, x, v, F: (t, x, v, F[:-1]), "different lengths"),
    (lambda t, x, v, F: (t, x, np.where(np.arange(v.size) == 7, np.nan, v), F), "column v has a NaN"),
    (lambda t, x, v, F: (np.where(np.arange(t.size) == 30, t + 4e-4, t), x, v, F), "not uniformly sampled"),
    (lambda t, x, v, F: (t[::-1], x, v, F), "not increasing"),
    (lambda t, x, v, F: (t[:10], x[:10], v[:10], F[:10]), "need at least"),
    (lambda t, x, v, F: (t, np.full_like(x, 0.01), v, F), "move both ways"),
    (lambda t, x, v, F: (t, 0.1 * t, v, F), "move both ways"),
])
def test_bad_records_are_rejected_in_one_line(mutate, message):
    record = _experiment(200, 9)
    with pytest.raises(InputError, match=message) as info:
        damper_data(*mutate(*record))
    assert "\n" not in str(info.value)


def test_velocity_options():
    t, x, v, F = _experiment(500, 10)
    forward = damper_data(t, x, v, F, velocity="forward")
    central = damper_data(t, x, v, F, velocity="central")
    assert forward.n_samples == 499 and central.n_samples == 500
    np.testing.assert_allclose(central.xdot[1:-1], (x[2:] - x[:-2]) / (2 * H))
    with pytest.raises(InputError, match="velocity"):
        damper_data(t, x, v, F, velocity="backward")
    with pytest.raises(InputError, match="a0_bounds"):
        batch_least_squares(forward, a0_bounds=(100.0, 10.0))


def test_force_jacobian_behind_the_standard_deviations_matches_central_differences():
    from identification.mr_damper import _force_jacobian
    from workbench.compile import evaluate

    t, x, v, F = _experiment(1500, 11)
    data = damper_data(t, x, v, F, velocity="forward")
    p = THESIS_DAMPER.vector()
    z, zeta = internal_state(data.xdot, p[5], H)
    n = data.n_samples
    (J,) = evaluate(_force_jacobian().map(n), z[None], zeta[None], data.xdot[None], data.voltage[None],
                    np.tile(p[:, None], (1, n)))
    J = np.asarray(J).reshape(n, 6)

    def model_force(q):
        return LuGreDamper(LuGreDamperParameters.from_vector(q)).rollout(data.xdot, data.voltage, H).force

    for k in range(6):
        step = 1e-6 * p[k]
        up, down = p.copy(), p.copy()
        up[k] += step
        down[k] -= step
        fd = (model_force(up) - model_force(down)) / (2 * step)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
