"""Grey-box prediction-error identification on records of the virtual ECP 205.

The true plant of every simulation is the thesis' 1:1 open-loop plant (used only as the truth, never
as an expected output). Records are 4000 samples (40 s at Ts = 0.01 s) so each compiled predictor is
built once. Statistical checks use fixed seeds; their false-alarm rates under a correct estimator
are stated next to each check.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import chain_matrices_by_hand, chain_vector_to_lists, expm_zoh, relative_max_error, zoh_recursion
from scipy import stats

from identification.linear import two_mass_initial_guess
from identification.pem import (PEMSettings, _residual_function, pem, simulate_estimate, stable_observer_gain, step_down,
                                step_up)
from identification.residuals import fit_percent, residual_analysis
from workbench.errors import InputError
from workbench.experiment import ExperimentData, SensorSettings, VirtualECP205
from workbench.plants.torsional import THESIS_RATIO_1_1, TwoMassParameters, two_mass_model
from workbench.signals import gaussian_plus_steps
from workbench.simulation import simulate

TS = 0.01
DURATION = 40.0
N = 4000
TRUTH = THESIS_RATIO_1_1
NOISE = 0.01  # rad/s, Gaussian velocity noise
N_SEEDS_Z = 8
N_SEEDS_SPREAD = 16


@pytest.fixture(scope="module")
def model():
    return two_mass_model()


@pytest.fixture(scope="module")
def u_pem():
    """Random levels held 5 s (longer than the 1.8 s total-damping time constant) plus white noise."""
    u = gaussian_plus_steps(np.random.default_rng(1), DURATION, TS, noise_std=0.02, step_amplitude=0.02,
                            hold_time=5.0)
    assert u.size == N
    return u


def record(params, u, seed, sensor):
    return VirtualECP205(params, np.random.default_rng(seed), Ts=TS, sensor=sensor).run(u)


@pytest.fixture(scope="module")
def noise_free(u_pem):
    return record(TRUTH, u_pem, 0, SensorSettings(0.0, None))


@pytest.fixture(scope="module")
def noisy_runs(model, u_pem):
    """PEM from the data-driven initial guess on 16 records that differ only in the noise seed."""
    runs = []
    for seed in range(100, 100 + N_SEEDS_SPREAD):
        data = record(TRUTH, u_pem, seed, SensorSettings(NOISE, None))
        runs.append(pem(model, data, two_mass_initial_guess(data.y, data.u, TS)))
    return runs


def hand_discretisation(p):
    A, B, C = chain_matrices_by_hand(*chain_vector_to_lists(p, 2))
    Phi, Gamma = expm_zoh(A, B, TS)
    return Phi, Gamma, C


# ---------------------------------------------------------------------------------------------
# (1) noise-free recovery
# ---------------------------------------------------------------------------------------------

def test_noise_free_recovery_from_data_driven_guess(model, noise_free):
    guess = two_mass_initial_guess(noise_free.y, noise_free.u, TS)
    # the ZOH image of a third-order plant is exactly a 3/3 ARX model: noise-free, the guess is exact
    np.testing.assert_allclose(guess.vector(), TRUTH.vector(), rtol=1e-6)
    result = pem(model, noise_free, guess)
    assert result.success, result.message
    np.testing.assert_allclose(result.x, TRUTH.vector(), rtol=1e-6)
    assert result.names == ("J1", "C1", "J2", "C2", "K1")
    np.testing.assert_allclose(result.x0, 0.0, atol=1e-6)  # the rig starts at rest
    assert result.fit_simulation == pytest.approx(100.0, abs=1e-4)
    assert result.fit_prediction == pytest.approx(100.0, abs=1e-4)


@pytest.mark.parametrize("initial_state", ["estimate", "zero"])
def test_noise_free_recovery_from_a_perturbed_guess(model, noise_free, initial_state):
    guess = TRUTH.vector() * np.array([1.3, 0.7, 0.8, 1.4, 1.2])
    result = pem(model, noise_free, guess, PEMSettings(initial_state=initial_state))
    assert result.success, result.message
    assert result.nfev > 2  # it had to iterate
    np.testing.assert_allclose(result.x, TRUTH.vector(), rtol=1e-6)
    if initial_state == "zero":
        np.testing.assert_array_equal(result.x0, 0.0)
    else:
        np.testing.assert_allclose(result.x0, 0.0, atol=1e-6)


def test_simulate_estimate_equals_expm_simulation(model, noisy_runs, u_pem):
    result = noisy_runs[0]
    data = record(TRUTH, u_pem, 100, SensorSettings(NOISE, None))
    Phi, Gamma, C = hand_discretisation(result.x)
    _, y_ref, _ = zoh_recursion(Phi, Gamma, C, u_pem[None, :], result.x0)
    assert relative_max_error(simulate_estimate(result, model, data), y_ref[0]) <= 1e-8
    assert result.fit_simulation == pytest.approx(fit_percent(data.y, y_ref[0]), abs=1e-6)


# ---------------------------------------------------------------------------------------------
# (2) and (4) noisy data: consistency of estimates and reported uncertainty
# ---------------------------------------------------------------------------------------------

def test_noisy_estimates_within_three_reported_std(noisy_runs):
    """8 seeds x 5 parameters; under a correct covariance P(some |z| > 3) is about 10 %."""
    z = []
    for result in noisy_runs[:N_SEEDS_Z]:
        assert result.success, result.message
        assert np.all(result.std > 0)
        z.append((result.x - TRUTH.vector()) / result.std)
    z = np.array(z)
    assert np.max(np.abs(z)) < 3.0, np.round(z, 2)
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.5 <= rms <= 1.8, rms


def test_reported_std_matches_spread_over_seeds(noisy_runs):
    """Sample std over 16 seeds against the mean reported std, within a factor of 2.

    For 15 degrees of freedom P(s/sigma < 0.5) = P(chi2_15 < 3.75) ~ 1e-3 and the upper side is
    smaller, so a calibrated covariance fails this less than 1 % of the time over 5 parameters.
    """
    estimates = np.array([r.x for r in noisy_runs])
    reported = np.mean([r.std for r in noisy_runs], axis=0)
    empirical = np.std(estimates, axis=0, ddof=1)
    ratio = empirical / reported
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # the estimator is unbiased to within the spread: mean error within 4 standard errors
    bias = np.mean(estimates, axis=0) - TRUTH.vector()
    assert np.all(np.abs(bias) < 4 * empirical / np.sqrt(len(noisy_runs))), bias / empirical


def test_noise_variance_estimate(noisy_runs):
    """``sigma2 = SSE/(N - n_theta)`` estimates the noise variance (chi2 with ~N dof: 2.2 % sd)."""
    for result in noisy_runs[:N_SEEDS_Z]:
        assert result.sigma2 == pytest.approx(NOISE**2, rel=0.1)
        assert result.fun == pytest.approx(np.sum(result.residuals**2) / (2 * N), rel=1e-12)


def test_covariance_is_consistent(noisy_runs):
    result = noisy_runs[0]
    np.testing.assert_allclose(np.sqrt(np.diag(result.cov)), result.std, rtol=1e-12)
    np.testing.assert_allclose(result.cov, result.cov.T, rtol=1e-10, atol=0)
    assert np.all(np.linalg.eigvalsh(result.cov) > 0)
    np.testing.assert_allclose(np.diag(result.correlation), 1.0, rtol=1e-12)
    assert np.all(np.abs(result.correlation) <= 1 + 1e-12)


def predictor_spectral_radius(result):
    Phi, _, C = hand_discretisation(result.x)
    return float(np.max(np.abs(np.linalg.eigvals(Phi - np.outer(result.K, C[0])))))


def record_with_torque_disturbance(params, u, seed, torque_std, noise_std):
    """Data whose true predictor is a Kalman filter: white torque disturbance plus white output noise."""
    rng = np.random.default_rng(seed)
    w = torque_std * rng.standard_normal(u.size)
    y = simulate(two_mass_model(), params, u + w, TS).y[0] + noise_std * rng.standard_normal(u.size)
    return ExperimentData(np.arange(u.size) * TS, u, y, TS)


def test_innovations_model_identifies_a_torque_disturbed_plant(model, u_pem):
    """With a process disturbance the innovations model is the right structure: stable, consistent, and
    its one-step prediction beats the simulation."""
    for seed in (200, 201, 202):
        data = record_with_torque_disturbance(TRUTH, u_pem, seed, torque_std=2e-3, noise_std=NOISE)
        result = pem(model, data, two_mass_initial_guess(data.y, data.u, TS), PEMSettings(noise_model="innovations"))
        assert result.success, (seed, result.message)
        assert predictor_spectral_radius(result) < 1.0, seed
        z = (result.x - TRUTH.vector()) / result.std
        assert np.max(np.abs(z)) < 3.5, (seed, z)
        assert result.fit_prediction > result.fit_simulation + 1.0
        assert result.analysis.white, seed


def test_innovations_model_on_white_noise_is_stable_or_says_why(model, u_pem):
    """White output noise: the predictor stays stable by construction; where it piles up on the unit
    circle (a known finite-sample effect next to the plant's slow pole) the result says so and is not
    reported as a success."""
    outcomes = []
    for seed in range(100, 106):
        data = record(TRUTH, u_pem, seed, SensorSettings(NOISE, None))
        result = pem(model, data, two_mass_initial_guess(data.y, data.u, TS), PEMSettings(noise_model="innovations"))
        assert predictor_spectral_radius(result) < 1.0, seed
        if result.success:
            z = (result.x - TRUTH.vector()) / result.std
            assert np.max(np.abs(z)) < 3.5, (seed, z)
        else:
            assert "boundary" in result.message or "maximum number" in result.message, result.message
        outcomes.append(result.success)
    assert any(outcomes)


def test_reflection_parametrisation_places_the_predictor_poles():
    """Ackermann's gain puts eig(Phi - K C) at the roots of the step-up polynomial (numpy roots, eig)."""
    rng = np.random.default_rng(3)
    phi_s, c_s, k_s = ca.SX.sym("phi", 3, 3), ca.SX.sym("c", 1, 3), ca.SX.sym("k", 3)
    gain = ca.Function("gain", [phi_s, c_s, k_s], [stable_observer_gain(phi_s, c_s, k_s)])
    for _ in range(5):
        phi, c = rng.normal(size=(3, 3)), rng.normal(size=(1, 3))
        reflection = rng.uniform(-0.99, 0.99, size=3)
        poly = np.array([float(v) for v in step_up(list(reflection))])
        assert np.all(np.abs(np.roots(poly)) < 1)
        np.testing.assert_allclose(step_down(poly), reflection, atol=1e-12)
        K = np.array(gain(phi, c, reflection))
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(phi - K @ c)), np.sort_complex(np.roots(poly)),
                                   atol=1e-8)


# ---------------------------------------------------------------------------------------------
# (3) residuals and their Jacobian
# ---------------------------------------------------------------------------------------------

Z_X0 = np.array([0.4, 1e-3, -0.2])
Z_K = np.array([1.5, -2.0, 2.5])  # eta: reflection coefficients tanh(eta) of the predictor polynomial


def z_point(noise_model):
    log_p = np.log(TRUTH.vector() * np.array([1.1, 0.9, 0.95, 1.2, 1.05]))
    parts = [log_p, Z_X0] + ([Z_K] if noise_model == "innovations" else [])
    return np.concatenate(parts)


@pytest.mark.parametrize("noise_model", ["output-error", "innovations"])
def test_residual_jacobian_matches_central_differences(model, u_pem, noise_model):
    data = record(TRUTH, u_pem, 7, SensorSettings(NOISE, None))
    fun = _residual_function(model, TS, N, noise_model, True)
    z0 = z_point(noise_model)
    u, y = data.u[None, :], data.y[None, :]
    jac = np.array(fun(z0, u, y)[1])
    assert jac.shape == (N, z0.size)
    e = lambda z: np.array(fun(z, u, y)[0]).ravel()
    # The innovations gain goes through the inverse of the observability matrix, which is ill
    # conditioned at Ts = 0.01 s (C, C Phi, C Phi^2 nearly collinear): round-off dominates small steps,
    # so there the differences take a larger step with the five-point stencil (truncation O(h^4)).
    for i in range(z0.size):
        dz = np.zeros(z0.size)
        if noise_model == "output-error":
            dz[i] = 1e-6 * max(1.0, abs(z0[i]))
            fd = (e(z0 + dz) - e(z0 - dz)) / (2 * dz[i])
        else:
            dz[i] = 1e-4 * max(1.0, abs(z0[i]))
            fd = (-e(z0 + 2 * dz) + 8 * e(z0 + dz) - 8 * e(z0 - dz) + e(z0 - 2 * dz)) / (12 * dz[i])
        assert relative_max_error(jac[:, i], fd) <= 1e-6, i


@pytest.mark.parametrize("noise_model", ["output-error", "innovations"])
def test_residuals_equal_numpy_predictor(model, u_pem, noise_model):
    """``e = y - y_hat`` with the expm-discretised predictor, written as a numpy loop."""
    data = record(TRUTH, u_pem, 7, SensorSettings(NOISE, None))
    fun = _residual_function(model, TS, N, noise_model, True)
    z0 = z_point(noise_model)
    e, _, y_sim, K = (np.array(v).ravel() for v in fun(z0, data.u[None, :], data.y[None, :]))
    Phi, Gamma, C = hand_discretisation(np.exp(z0[:5]))
    if noise_model == "output-error":
        assert np.all(K == 0)
    assert np.max(np.abs(np.linalg.eigvals(Phi - np.outer(K, C[0])))) < 1  # a stable predictor
    x = Z_X0.copy()
    x_sim = Z_X0.copy()
    e_ref, y_sim_ref = np.empty(N), np.empty(N)
    for k in range(N):
        e_ref[k] = data.y[k] - C[0] @ x
        y_sim_ref[k] = C[0] @ x_sim
        x = Phi @ x + Gamma[:, 0] * data.u[k] + K * e_ref[k]
        x_sim = Phi @ x_sim + Gamma[:, 0] * data.u[k]
    assert relative_max_error(e, e_ref) <= 1e-8
    assert relative_max_error(y_sim, y_sim_ref) <= 1e-8


# ---------------------------------------------------------------------------------------------
# (5) a rig of another scale
# ---------------------------------------------------------------------------------------------

def test_initial_guess_and_pem_scale_with_the_rig(model, u_pem):
    """10x inertias and damping, 0.1x compliance: same poles and zeros, 10x smaller gain."""
    v = TRUTH.vector()
    heavy = TwoMassParameters(J1=10 * v[0], C1=10 * v[1], J2=10 * v[2], C2=10 * v[3], K1=0.1 * v[4])
    data = record(heavy, 10 * u_pem, 21, SensorSettings(NOISE, None))
    light = record(TRUTH, u_pem, 21, SensorSettings(0.0, None))
    assert np.std(data.y) == pytest.approx(np.std(light.y), rel=0.05)  # similar velocities
    guess = two_mass_initial_guess(data.y, data.u, TS)
    np.testing.assert_allclose(guess.vector(), heavy.vector(), rtol=0.2)
    result = pem(model, data, guess)
    assert result.success, result.message
    z = (result.x - heavy.vector()) / result.std
    assert np.max(np.abs(z)) < 3.0, z


# ---------------------------------------------------------------------------------------------
# (6) failure reporting
# ---------------------------------------------------------------------------------------------

def test_failure_is_reported_without_estimates(model, u_pem):
    data = record(TRUTH, u_pem, 3, SensorSettings(NOISE, None))
    bad = TRUTH.vector() * np.array([5.0, 0.2, 0.2, 5.0, 3.0])
    result = pem(model, data, bad, PEMSettings(max_nfev=1))
    assert not result.success
    report = result.report()
    assert "FAILED" in report and f"status {result.status}" in report
    assert "converged" not in report and "fit (simulation)" not in report
    for line in report.splitlines():  # neither the table header nor any estimate row
        assert not line.startswith(("parameter", "J1", "C1", "J2", "C2", "K1")), line
    assert result.to_json()["success"] is False


def test_success_report_lists_every_parameter(noisy_runs):
    result = noisy_runs[0]
    report = result.report()
    assert "FAILED" not in report and "converged" in report
    lines = report.splitlines()
    for name, value in zip(result.names, result.x):
        row = [line for line in lines if line.startswith(name + " ")]
        assert len(row) == 1
        assert float(row[0].split()[1]) == pytest.approx(value, rel=1e-5)
    payload = result.to_json()
    assert payload["success"] is True and payload["n_samples"] == N
    assert set(payload["params"]) == set(result.names)


# ---------------------------------------------------------------------------------------------
# (7) bad inputs
# ---------------------------------------------------------------------------------------------

def test_rejects_too_few_samples(model):
    n = 50
    t = np.arange(n) * TS
    data = ExperimentData(t, np.sin(t), np.cos(t), TS)
    with pytest.raises(InputError, match="data"):
        pem(model, data, TRUTH)


def test_rejects_constant_input_and_output(model, noise_free):
    constant_u = ExperimentData(noise_free.t, np.full(N, 0.01), noise_free.y, TS)
    with pytest.raises(InputError, match="column u"):
        pem(model, constant_u, TRUTH)
    constant_y = ExperimentData(noise_free.t, noise_free.u, np.full(N, 1.0), TS)
    with pytest.raises(InputError, match="column y"):
        pem(model, constant_y, TRUTH)


@pytest.mark.parametrize("index, name", [(0, "J1"), (1, "C1"), (3, "C2"), (4, "K1")])
@pytest.mark.parametrize("bad", [0.0, -1e-3, np.nan, np.inf])
def test_rejects_non_positive_initial_guess(model, noise_free, index, name, bad):
    initial = TRUTH.vector()
    initial[index] = bad
    with pytest.raises(InputError, match=rf"initial {name}\b"):
        pem(model, noise_free, initial)


def test_rejects_wrong_initial_size(model, noise_free):
    with pytest.raises(InputError, match="initial"):
        pem(model, noise_free, TRUTH.vector()[:4])


@pytest.mark.parametrize("kwargs, field", [
    (dict(noise_model="foo"), "noise_model"),
    (dict(initial_state="guess"), "initial_state"),
    (dict(max_nfev=0), "max_nfev"),
    (dict(max_nfev=2.5), "max_nfev"),
    (dict(tol=0.0), "tol"),
    (dict(tol=1.0), "tol"),
    (dict(max_lag=0), "max_lag"),
])
def test_rejects_bad_settings(kwargs, field):
    with pytest.raises(InputError, match=field):
        PEMSettings(**kwargs)


# ---------------------------------------------------------------------------------------------
# (8) residual analysis and fit
# ---------------------------------------------------------------------------------------------

def test_white_noise_passes_whiteness():
    passed = 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        e, u = rng.standard_normal(N), rng.standard_normal(N)
        analysis = residual_analysis(e, u, max_lag=25, alpha=0.01)
        passed += analysis.white and analysis.independent
    assert passed >= 8  # each fails with probability ~2 %


def test_ar1_fails_whiteness():
    for seed in range(5):
        rng = np.random.default_rng(seed)
        w = rng.standard_normal(N)
        e = np.empty(N)
        e[0] = w[0]
        for k in range(1, N):
            e[k] = 0.5 * e[k - 1] + w[k]
        analysis = residual_analysis(e, rng.standard_normal(N))
        assert not analysis.white
        assert analysis.autocorrelation[0] == pytest.approx(0.5, abs=4 / np.sqrt(N))


def test_residual_dependent_on_input_fails_independence():
    rng = np.random.default_rng(4)
    u = rng.standard_normal(N)
    e = rng.standard_normal(N) + 0.3 * np.r_[0.0, 0.0, u[:-2]]  # e correlates with u two samples back
    analysis = residual_analysis(e, u)
    assert not analysis.independent
    k = int(np.argmax(np.abs(analysis.cross_correlation)))
    assert analysis.cross_lags[k] == 2


def test_residual_statistics_against_numpy():
    rng = np.random.default_rng(8)
    e, u = rng.standard_normal(1000), rng.standard_normal(1000)
    M = 10
    analysis = residual_analysis(e, u, max_lag=M, alpha=0.05)
    ec, uc = e - e.mean(), u - u.mean()
    full_auto = np.correlate(ec, ec, mode="full") / (e.size * ec.std() ** 2)
    r_e = full_auto[e.size: e.size + M]  # lags 1..M
    full_cross = np.correlate(ec, uc, mode="full") / (e.size * ec.std() * uc.std())
    r_eu = full_cross[e.size - 1 - M: e.size + M]  # lags -M..M: sum_t e(t + k) u(t)
    np.testing.assert_allclose(analysis.autocorrelation, r_e, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(analysis.cross_correlation, r_eu, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(analysis.cross_lags, np.arange(-M, M + 1))
    assert analysis.bound == pytest.approx(stats.norm.ppf(0.975) / np.sqrt(1000), rel=1e-12)
    assert analysis.whiteness_p_value == pytest.approx(stats.chi2.sf(1000 * np.sum(r_e**2), M), rel=1e-9)
    assert analysis.independence_p_value == pytest.approx(stats.chi2.sf(1000 * np.sum(r_eu**2), 2 * M + 1),
                                                          rel=1e-9)


def test_fit_percent_closed_forms():
    rng = np.random.default_rng(5)
    y = rng.standard_normal(500) + 3.0
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full_like(y, y.mean())) == pytest.approx(0.0, abs=1e-12)
    # y_hat = mean + a (y - mean): the error is (1 - a)(y - mean), so the fit is 100 a
    for a in (0.3, 0.9):
        assert fit_percent(y, y.mean() + a * (y - y.mean())) == pytest.approx(100 * a, rel=1e-12)
    assert fit_percent(y, y.mean() - (y - y.mean())) == pytest.approx(-100.0, rel=1e-12)
    assert np.isnan(fit_percent(np.ones(10), np.zeros(10)))
