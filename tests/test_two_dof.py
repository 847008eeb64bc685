"""The delta-operator 2DOF controller against python-control transfer functions and closed forms."""

from __future__ import annotations

import casadi as ca
import control
import numpy as np
import pytest
from scipy.optimize import brentq

from workbench.compile import evaluate
from workbench.controllers.two_dof import (TwoDOFSettings, controller_transfer_functions, delta_polynomial_to_z,
                                           feedback_step, two_dof_controller, two_dof_step)
from workbench.errors import InputError
from workbench.experiment import SensorSettings, VirtualECP205
from workbench.plants.torsional import THESIS_RATIO_1_1, transfer_function

GAINS = np.array([0.1, 0.01, 2.4e-3, 4.3e-3, -3.5e-6, -2.9e-6])
N = 600


def rollout(step, n_states, r, y, k):
    fun = step.mapaccum("roll", r.size)
    _, u = fun(np.zeros(n_states), ca.DM(r).T, ca.DM(y).T, ca.repmat(ca.DM(k), 1, r.size))
    return np.array(u).ravel()


def tf_response(num_den, dt, signal):
    t = np.arange(signal.size) * dt
    return control.forced_response(control.tf(*num_den, dt), t, signal).outputs


@pytest.mark.parametrize("lead", [True, False])
def test_controller_equals_its_transfer_functions(lead):
    """u = L (C_r u_m - C_y y), each operator built from eq. 3.9-3.11 and 3.25 with delta = (z - 1)/Ts."""
    settings = TwoDOFSettings(phase_lead=lead)
    rng = np.random.default_rng(0)
    r, y = rng.normal(size=N), rng.normal(size=N)
    u = rollout(two_dof_step(settings), settings.n_states, r, y, GAINS)
    tfs = controller_transfer_functions(GAINS, settings)
    lead_tf = control.tf(*tfs["lead"], settings.Ts) if lead else 1
    t = np.arange(N) * settings.Ts
    u_ref = (control.forced_response(lead_tf * control.tf(*tfs["C_r"], settings.Ts), t, r).outputs
             - control.forced_response(lead_tf * control.tf(*tfs["C_y"], settings.Ts), t, y).outputs)
    assert np.max(np.abs(u - u_ref)) <= 1e-10 * np.max(np.abs(u_ref))


def test_computation_delay_shifts_the_torque_by_one_sample():
    rng = np.random.default_rng(1)
    r, y = rng.normal(size=N), rng.normal(size=N)
    plain = rollout(two_dof_step(TwoDOFSettings()), TwoDOFSettings().n_states, r, y, GAINS)
    delayed_settings = TwoDOFSettings(computation_delay=True)
    delayed = rollout(two_dof_step(delayed_settings), delayed_settings.n_states, r, y, GAINS)
    assert delayed[0] == 0
    np.testing.assert_allclose(delayed[1:], plain[:-1], rtol=0, atol=1e-14)


def test_reference_output_is_the_input_generator_response():
    """With KP = KI = 0 and only Kx1 = 1 the controller outputs y_m = u_m / (Td delta + 1)^3 (no lead)."""
    settings = TwoDOFSettings(phase_lead=False)
    u_m = np.where(np.arange(N) > 50, 1.0, 0.0)
    y_m = rollout(two_dof_step(settings), settings.n_states, u_m, np.zeros(N), [0, 0, 1, 0, 0, 0])
    Td, Ts = settings.Td, settings.Ts
    generator = np.polymul(np.polymul([Td, 1.0], [Td, 1.0]), [Td, 1.0])
    reference = tf_response(([1.0], delta_polynomial_to_z(generator, Ts)), Ts, u_m)
    np.testing.assert_allclose(y_m, reference, atol=1e-12)
    assert y_m[-1] == pytest.approx(1.0, abs=1e-9)  # unit DC gain


def test_delta_polynomial_to_z_closed_form():
    """delta^2 + a delta + b with delta = (z - 1)/Ts expands to z^2/Ts^2 + (a/Ts - 2/Ts^2) z + ..."""
    a, b, Ts = 3.0, 5.0, 0.1
    expected = np.array([1 / Ts**2, a / Ts - 2 / Ts**2, 1 / Ts**2 - a / Ts + b])
    np.testing.assert_allclose(delta_polynomial_to_z([1.0, a, b], Ts), expected, rtol=1e-13)


def test_feedback_loop_is_T_o():
    """Injecting w at the controller output with the loop closed gives y = G_eq / (1 + C_y G_eq) w."""
    settings = TwoDOFSettings()
    rng = np.random.default_rng(2)
    w = rng.normal(size=N) * 0.01
    step = feedback_step(settings)
    rig = VirtualECP205(THESIS_RATIO_1_1, np.random.default_rng(0), sensor=SensorSettings(0.0, None))
    from workbench.experiment import DiscreteController

    data = rig.run_controller(DiscreteController(step, GAINS), w)
    tfs = controller_transfer_functions(GAINS, settings)
    Gd = control.sample_system(transfer_function(THESIS_RATIO_1_1), settings.Ts, "zoh")
    G_eq = control.tf(*tfs["lead"], settings.Ts) * Gd
    T_o = control.feedback(G_eq, control.tf(*tfs["C_y"], settings.Ts))
    y_ref = control.forced_response(T_o, np.arange(N) * settings.Ts, w).outputs
    assert np.max(np.abs(data.y - y_ref)) <= 1e-8 * np.max(np.abs(y_ref))


def test_phase_lead_stability_limit_is_near_2_J1_over_3_Ts():
    """The loop with lead and P control loses stability at KP ~ 2 J1 / (3 Ts) (issue text; thesis KP = 0.159)."""
    settings = TwoDOFSettings()
    Gd = control.sample_system(transfer_function(THESIS_RATIO_1_1), settings.Ts, "zoh")

    def radius(kp):  # with the thesis' converged KI (KI = 0 would leave C_y's pole and zero at z = 1)
        tfs = controller_transfer_functions([kp, 0.01125, 0, 0, 0, 0], settings)
        loop = control.tf(*tfs["lead"], settings.Ts) * control.tf(*tfs["C_y"], settings.Ts) * Gd
        return np.max(np.abs(control.poles(control.feedback(loop, 1)))) - 1

    limit = brentq(radius, 0.05, 0.5)
    assert limit == pytest.approx(2 * THESIS_RATIO_1_1.J1 / (3 * settings.Ts), rel=0.01)


def ideal_gains(p):
    """Eq. 3.17 written out."""
    return [p.C1 + p.C2, p.J1 + p.J2 - p.K1 * p.C2**2, -2 * p.K1 * p.C2 * p.J2 + p.K1**2 * p.C2**3,
            -p.K1 * p.J2**2 - p.K1**3 * p.C2**4 + 3 * p.K1**2 * p.C2**2 * p.J2]


def tracking_error(u_m, gains, settings):
    """RMS of y_m - y relative to RMS y_m on the noise-free true plant."""
    rig = VirtualECP205(THESIS_RATIO_1_1, np.random.default_rng(0), sensor=SensorSettings(0.0, None))
    data = rig.run_controller(two_dof_controller(gains, settings), u_m)
    y_m = rollout(two_dof_step(TwoDOFSettings(phase_lead=False)), 4, u_m, np.zeros(u_m.size), [0, 0, 1, 0, 0, 0])
    return np.sqrt(np.mean((y_m - data.y) ** 2) / np.mean(y_m**2))


def test_ideal_feedforward_tracks_slow_references_and_not_fast_ones():
    """Eq. 3.17 truncates the Taylor series of 1/G at s = 0, which converges only below the antiresonance
    1/sqrt(K1 J2) = 25.6 rad/s: pure feedforward tracks a 1 rad/s sine closely, a 15 rad/s sine badly."""
    settings = TwoDOFSettings(phase_lead=False)
    t = np.arange(4000) * settings.Ts
    gains = [0.0, 0.0] + ideal_gains(THESIS_RATIO_1_1)
    slow = tracking_error(5 * np.sin(1.0 * t), gains, settings)
    fast = tracking_error(5 * np.sin(15.0 * t), gains, settings)
    assert slow < 0.02
    assert fast > 5 * slow


@pytest.mark.parametrize("kwargs, field", [({"Ts": 0}, "Ts"), ({"Td": -1}, "Td"), ({"Td": 0.0045}, "Td")])
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(InputError, match=field):
        TwoDOFSettings(**kwargs)


def test_bad_gains_rejected():
    with pytest.raises(InputError, match="gains"):
        two_dof_controller([1, 2, 3])
    with pytest.raises(InputError, match="gains"):
        two_dof_controller([np.nan] * 6)


def test_evaluate_matches_plain_call():
    step = two_dof_step(TwoDOFSettings())
    args = (np.ones(5), 0.3, 0.7, GAINS)
    for ours, theirs in zip(evaluate(step, *args), step(*args)):
        np.testing.assert_allclose(ours, np.array(theirs), rtol=1e-15)
