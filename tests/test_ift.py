"""Iterative feedback tuning: gradients against finite differences and each other, and convergence."""

from __future__ import annotations

import control
import numpy as np
import pytest

from identification.ift import (IFTSettings, Safeguards, cost, gains, loop_is_stable, output_gradient, regressors,
                                step3_M, tune)
from workbench.controllers.cgt import gain_jacobian
from workbench.controllers.two_dof import TwoDOFSettings, controller_transfer_functions, two_dof_controller
from workbench.errors import InputError
from workbench.experiment import SensorSettings, VirtualECP205
from workbench.plants.torsional import THESIS_RATIO_1_1, transfer_function

TRUTH = THESIS_RATIO_1_1
RHO_THESIS_INITIAL = np.array([0.0, 0.0, 5e-3, 4e-3, 4e-3, 3e-3, 1.0])  # Table 3.1 "Initial"
RHO0 = np.array([0.02, 0.002, 5e-3, 4e-3, 4e-3, 3e-3, 1.0])  # Table 3.2 "Initial" PI with 3.1's plant guesses
N = 2000


@pytest.fixture(scope="module")
def u_m():
    rng = np.random.default_rng(0)
    return np.repeat(rng.uniform(-10, 10, size=N // 150 + 1), 150)[:N]


def noise_free_rig(seed=1):
    return VirtualECP205(TRUTH, np.random.default_rng(seed), sensor=SensorSettings(0.0, None))


def measured_cost(rho, u_m, settings):
    data = noise_free_rig().run_controller(two_dof_controller(gains(rho), settings.controller), u_m)
    _, y_m = regressors(data.r, data.y, settings.controller)
    return cost(y_m, data.y)


def test_oracle_gradient_matches_central_differences_of_J(u_m):
    """With the true plant in T_o the IFT gradient (eq. 3.49-3.51) is the exact gradient of J(rho)."""
    settings = IFTSettings(method="oracle")
    data = noise_free_rig().run_controller(two_dof_controller(gains(RHO0), settings.controller), u_m)
    _, gradient, _, _ = output_gradient(data, RHO0, settings, truth=TRUTH)
    for i in range(7):
        h = 1e-6 * abs(RHO0[i])
        dz = np.zeros(7)
        dz[i] = h
        fd = (measured_cost(RHO0 + dz, u_m, settings) - measured_cost(RHO0 - dz, u_m, settings)) / (2 * h)
        assert gradient[i] == pytest.approx(fd, rel=1e-4), i


def test_conventional_gradient_experiments_equal_the_oracle_without_noise(u_m):
    rig = noise_free_rig()
    settings = IFTSettings(method="conventional")
    data = rig.run_controller(two_dof_controller(gains(RHO0), settings.controller), u_m)
    _, g_conv, r_conv, extra = output_gradient(data, RHO0, settings, rig=rig)
    _, g_oracle, r_oracle, _ = output_gradient(data, RHO0, IFTSettings(method="oracle"), truth=TRUTH)
    assert extra == 2
    np.testing.assert_allclose(g_conv, g_oracle, rtol=1e-9)
    np.testing.assert_allclose(r_conv, r_oracle, rtol=1e-9)


def test_thesis_gradient_with_true_estimates_is_the_oracle(u_m):
    """T-hat built from rho equals T_o when rho's physical part is the truth (eq. 3.52)."""
    rho = np.array([0.05, 0.01, TRUTH.J1, TRUTH.J2, TRUTH.C1, TRUTH.C2, TRUTH.K1])
    data = noise_free_rig().run_controller(two_dof_controller(gains(rho), TwoDOFSettings()), u_m)
    _, g_thesis, _, _ = output_gradient(data, rho, IFTSettings(method="thesis"))
    _, g_oracle, _, _ = output_gradient(data, rho, IFTSettings(method="oracle"), truth=TRUTH)
    np.testing.assert_allclose(g_thesis, g_oracle, rtol=1e-10)


def test_step3_gradients_drop_exactly_the_terms_noted():
    rng = np.random.default_rng(4)
    for _ in range(10):
        rho = np.concatenate([rng.uniform(0, 0.1, 2), rng.uniform(0.5, 2, 5) * RHO_THESIS_INITIAL[2:]])
        _, _, _, J2, _, C2, K1 = rho
        difference = np.array(gain_jacobian()(rho)) - step3_M(rho)
        expected = np.zeros((6, 7))
        expected[4, 5] = 3 * K1**2 * C2**2
        expected[5, 5] = -4 * K1**3 * C2**3
        expected[4, 6] = 2 * K1 * C2**3
        expected[5, 6] = -3 * K1**2 * C2**4 + 6 * K1 * C2**2 * J2
        np.testing.assert_allclose(difference, expected, atol=1e-15)


@pytest.mark.parametrize("kp, stable", [(0.1, True), (0.17, False)])
def test_loop_stability_against_python_control(kp, stable):
    settings = TwoDOFSettings()
    k = np.array([kp, 0.01125, 0, 0, 0, 0])
    tfs = controller_transfer_functions(k, settings)
    Gd = control.sample_system(transfer_function(TRUTH), settings.Ts, "zoh")
    loop = control.tf(*tfs["lead"], settings.Ts) * control.tf(*tfs["C_y"], settings.Ts) * Gd
    reference = np.max(np.abs(control.poles(control.feedback(loop, 1)))) < 1
    assert reference == stable
    assert loop_is_stable(TRUTH.vector(), k, settings) == stable


SAFE = Safeguards(project_gains=True, stability_check=True, max_relative_step=0.2, backoff=True)


@pytest.mark.parametrize("method, safeguards", [("oracle", SAFE), ("conventional", SAFE), ("thesis", SAFE),
                                               ("identify", Safeguards())])
def test_every_method_lowers_J_from_the_thesis_initial_controller(u_m, method, safeguards):
    rig = VirtualECP205(TRUTH, np.random.default_rng(5), sensor=SensorSettings(0.01, 16000))
    result = tune(rig, RHO_THESIS_INITIAL, u_m, IFTSettings(method=method, iterations=6, safeguards=safeguards),
                  truth=TRUTH)
    assert result.status == "completed"
    assert result.best.J < 0.5 * result.history[0].J
    per_iteration = 3 if method == "conventional" else 1
    assert result.experiments == 6 * per_iteration


def test_thesis_update_as_written_lowers_J_with_a_small_step(u_m):
    """The 1:1 case of Table 3.1 as written (no safeguards) with gamma = 0.2 lowers J."""
    rig = VirtualECP205(TRUTH, np.random.default_rng(6), sensor=SensorSettings(0.01, 16000))
    result = tune(rig, RHO_THESIS_INITIAL, u_m, IFTSettings(method="thesis", iterations=6, step_size=0.2))
    assert result.status == "completed"
    assert result.J[-1] < 0.5 * result.J[0]
    assert result.experiments == 6


def test_diverging_run_keeps_its_best_iterate(u_m):
    """The thesis' update as written (no safeguards) from Table 3.2's initial PI: J explodes; the
    result keeps the best finite iterate instead of NaN."""
    result = tune(noise_free_rig(), RHO0, u_m, IFTSettings(method="thesis", iterations=30))
    assert result.status.startswith("diverged")
    assert np.isfinite(result.best.J)
    assert result.best.J == min(h.J for h in result.history if not h.rejected)
    assert not result.best.rejected


def test_bad_settings():
    with pytest.raises(InputError, match="iterations"):
        IFTSettings(iterations=0)
    with pytest.raises(InputError, match="method"):
        IFTSettings(method="magic")
    with pytest.raises(InputError, match="oracle"):
        tune(noise_free_rig(), RHO0, np.zeros(10), IFTSettings(method="oracle"))


def test_update_directions_against_numpy():
    """Eq. 3.48: the thesis' diagonal R divides the gradient entry-wise; 'gauss-newton' solves with the full R."""
    from identification.ift import _direction

    rng = np.random.default_rng(9)
    A = rng.normal(size=(50, 7)) * np.logspace(-3, 2, 7)  # columns spanning five decades, like rho
    R = A.T @ A / 50
    grad = rng.normal(size=7)
    np.testing.assert_allclose(_direction(grad, R, "diagonal"), grad / np.diag(R), rtol=1e-14)
    np.testing.assert_allclose(_direction(grad, R, "gauss-newton"), np.linalg.solve(R, grad), rtol=1e-8)
    # a rank-deficient R (one direction unseen, like the null direction of k(rho)) gets no step along it
    U = np.linalg.qr(rng.normal(size=(7, 7)))[0]
    R_singular = U[:, :6] @ np.diag(np.logspace(0, 2, 6)) @ U[:, :6].T
    step = _direction(grad, R_singular, "gauss-newton")
    # (minimum norm in the scaled coordinates D x with D^2 = diag R: orthogonal to D u_7)
    d2 = np.diag(R_singular)
    assert abs(U[:, 6] @ (d2 * step)) < 1e-8 * np.linalg.norm(d2 * step)
    with pytest.raises(InputError, match="update"):
        IFTSettings(update="newton")
