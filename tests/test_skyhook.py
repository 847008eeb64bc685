"""Adaptive skyhook force laws (thesis eq. 2.22-2.28 and 4.55-4.65) against their equations.

The references below are written from the thesis' equations in plain numpy (forward Euler at the
controller's sample time, projection of theta_S2 onto its interval); the closed-loop runs use a quarter
car rebuilt here from eq. 4.1-4.2 (semi-implicit: exact matrix exponential), not the library's car.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sl

from workbench.controllers.skyhook import (AdaptiveSkyhook, AdaptiveSkyhookSettings, ReferenceDynamics,
                                           SkyhookActive, SkyhookActiveSettings, true_parameters)
from workbench.errors import InputError

H = 1e-3
MS, MU, CS, KS, KT = 504.5, 62.0, 400.0, 1.31e4, 2.52e5


def active_reference_step(state, x, xdot, zs_dot, settings: SkyhookActiveSettings, h=H):
    """Eq. 2.23, 2.25, 2.27, 2.28 (with the optional beta of the reference), one Euler step."""
    q, theta = state[0], np.asarray(state[1:], dtype=float)
    om, ze, be = settings.reference.omega, settings.reference.zeta, settings.reference.beta
    xi = zs_dot + be * x + q
    q_dot = -2 * ze * om * q + om ** 2 * x              # (s + 2 zeta omega) q = omega^2 x
    phi = np.array([-(q_dot + be * xdot), xdot, x])
    force = settings.kappa * xi - theta @ phi
    gamma = np.diag(settings.gamma)
    theta_next = theta + h * (-gamma @ phi * xi - settings.sigma * gamma @ theta)
    return np.concatenate([[q + h * q_dot], theta_next]), force


def semi_reference_step(state, x, xdot, zs_dot, f_mr, settings: AdaptiveSkyhookSettings, h=H):
    """Eq. 4.56, 4.61-4.65 (with the optional beta), one Euler step; chi pairs F_MR with the previous F_A."""
    q, t11, t12, t2, chi, f_prev = state
    om, ze, be = settings.reference.omega, settings.reference.zeta, settings.reference.beta
    xi = zs_dot + be * x + q
    q_dot = -2 * ze * om * q + om ** 2 * x
    phi1 = np.array([xdot, x])
    theta1 = np.array([t11, t12])
    force = (settings.kappa * xi - theta1 @ phi1 + q_dot + be * xdot) / t2
    xi_t = xi - chi
    g1 = np.diag(settings.gamma_1)
    theta1_next = theta1 + h * (-g1 @ phi1 * xi_t - settings.sigma_1 * g1 @ theta1)
    t2_next = t2 + h * (-settings.gamma_2 * xi_t * f_mr - settings.sigma_2 * settings.gamma_2 * t2)
    t2_next = min(max(t2_next, settings.theta_2_min), settings.theta_2_max)
    chi_next = chi + h * (-settings.kappa * chi + t2 * (f_prev - f_mr))
    return np.array([q + h * q_dot, *theta1_next, t2_next, chi_next, force]), force


def random_points(rng, n):
    return [dict(deflection=rng.normal(0, 0.02), xdot=rng.normal(0, 0.2), zs_dot=rng.normal(0, 0.1),
                 force_measured=rng.normal(0, 500.0)) for _ in range(n)]


def test_active_step_compiled_matches_the_equations():
    rng = np.random.default_rng(1)
    settings = SkyhookActiveSettings(reference=ReferenceDynamics(omega=4.0, zeta=0.6, beta=0.3), kappa=2500.0,
                                     gamma=(1e5, 2e6, 3e7), sigma=1e-6)
    law = SkyhookActive(settings)
    step = law.compiled_step(H)
    for meas in random_points(rng, 20):
        state = np.array([rng.normal(0, 0.05), rng.uniform(200, 800), rng.uniform(0, 1000), rng.uniform(5e3, 3e4)])
        expected_state, expected_force = active_reference_step(state, meas["deflection"], meas["xdot"],
                                                               meas["zs_dot"], settings)
        got_state, got_force = step(state, meas["deflection"], meas["xdot"], meas["zs_dot"], meas["force_measured"])
        np.testing.assert_allclose(np.array(got_state).ravel(), expected_state, rtol=1e-12, atol=1e-12)
        assert float(got_force) == pytest.approx(expected_force, rel=1e-12, abs=1e-9)
        # the plain-float path gives the same numbers
        numeric_state, numeric_force = law.step(state, meas, H)
        np.testing.assert_allclose(numeric_state, expected_state, rtol=1e-12, atol=1e-12)
        assert isinstance(numeric_force, float) and numeric_force == pytest.approx(expected_force, rel=1e-12)


def test_semi_active_step_compiled_matches_the_equations_including_the_projection():
    rng = np.random.default_rng(2)
    settings = AdaptiveSkyhookSettings(reference=ReferenceDynamics(omega=6.0, zeta=0.5, beta=0.2), kappa=8.0,
                                       gamma_1=(3e3, 2e5), gamma_2=5e-3, sigma_1=1e-5, sigma_2=0.5,
                                       theta_2_min=1 / 1000, theta_2_max=1 / 100)
    step = AdaptiveSkyhook(settings).compiled_step(H)
    projected = 0
    for meas in random_points(rng, 40):
        theta_2 = rng.choice([1 / 999.5, rng.uniform(1 / 900, 1 / 150), 1 / 100.2])  # some next to the bounds
        state = np.array([rng.normal(0, 0.05), rng.uniform(0, 2), rng.uniform(10, 40), theta_2,
                          rng.normal(0, 0.05), rng.normal(0, 500)])
        expected_state, expected_force = semi_reference_step(state, meas["deflection"], meas["xdot"], meas["zs_dot"],
                                                             meas["force_measured"], settings)
        got_state, got_force = step(state, meas["deflection"], meas["xdot"], meas["zs_dot"], meas["force_measured"])
        got_state = np.array(got_state).ravel()
        np.testing.assert_allclose(got_state, expected_state, rtol=1e-12, atol=1e-14)
        assert float(got_force) == pytest.approx(expected_force, rel=1e-12)
        projected += expected_state[3] in (settings.theta_2_min, settings.theta_2_max)
    assert projected > 0  # the projection was exercised


def test_short_runs_of_both_laws_match_the_equations_step_by_step():
    """500 samples of smooth measurements: the laws' mapaccum against the plain-numpy recursions."""
    t = np.arange(500) * H
    meas = {"deflection": 0.02 * np.sin(7 * t), "xdot": 0.14 * np.cos(7 * t) + 0.05 * np.sin(31 * t),
            "zs_dot": 0.08 * np.sin(5 * t + 0.3), "force_measured": 300 * np.sin(9 * t + 1.0)}
    for law, reference in ((SkyhookActive(), active_reference_step), (AdaptiveSkyhook(), semi_reference_step)):
        fun = law.step_function(H)
        rollout = fun.mapaccum("law_rollout", t.size)
        states, forces = rollout(law.initial_state(), *(meas[k].reshape(1, -1) for k in
                                                        ("deflection", "xdot", "zs_dot", "force_measured")))
        states, forces = np.array(states), np.array(forces).ravel()
        state = law.initial_state()
        for k in range(t.size):
            args = [meas[key][k] for key in ("deflection", "xdot", "zs_dot")]
            if isinstance(law, AdaptiveSkyhook):
                args.append(meas["force_measured"][k])
            state, force = reference(state, *args, law.settings)
            np.testing.assert_allclose(states[:, k], state, rtol=1e-10, atol=1e-12)
            assert forces[k] == pytest.approx(force, rel=1e-10, abs=1e-9)


@pytest.mark.parametrize("kind", [ca.SX, ca.MX])
def test_symbolic_step_is_the_numeric_step(kind):
    law = AdaptiveSkyhook()
    state = kind.sym("s", law.n_states)
    meas = {key: kind.sym(key) for key in ("deflection", "xdot", "zs_dot", "force_measured")}
    state_next, force = law.step(state, meas, H)
    fun = ca.Function("f", [state, *meas.values()], [state_next, force])
    values = dict(deflection=0.01, xdot=-0.05, zs_dot=0.02, force_measured=120.0)
    s0 = law.initial_state() + np.array([0.01, 0.1, 1.0, 0.0, 0.002, 50.0])
    got = fun(s0, *values.values())
    numeric_state, numeric_force = law.step(s0, values, H)
    np.testing.assert_allclose(np.array(got[0]).ravel(), numeric_state, rtol=1e-14)
    assert float(got[1]) == pytest.approx(numeric_force, rel=1e-14)


def _car_matrices(Ms=MS):
    """Eq. 4.1-4.2 in the state ``[zs - zu, zs', zu - zr, zu']`` with inputs ``[F, zr']``, ZOH over ``H``."""
    A = np.array([[0, 1, 0, -1],
                  [-KS / Ms, -CS / Ms, 0, CS / Ms],
                  [0, 0, 0, 1],
                  [KS / MU, CS / MU, -KT / MU, -CS / MU]])
    B = np.array([[0, 0], [-1 / Ms, 0], [0, -1], [1 / MU, 0]])
    M = sl.expm(np.block([[A, B], [np.zeros((2, 6))]]) * H)
    return M[:4, :4], M[:4, 4:]


def closed_loop(law, zr_dot, semi_active: bool):
    """Car + law in one mapaccum; ``semi_active`` applies F_A only when it dissipates (F_A x' > 0), else 0."""
    phi, gamma = _car_matrices()
    n = law.n_states
    S = ca.SX.sym("S", 4 + n + 1)
    r = ca.SX.sym("r")
    x, state, f_prev = S[:4], S[4:4 + n], S[4 + n]
    meas = dict(deflection=x[0], zs_dot=x[1], xdot=x[1] - x[3], force_measured=f_prev)
    state_next, force_a = law.step(state, meas, H)
    force = ca.if_else(force_a * (x[1] - x[3]) > 0, force_a, 0) if semi_active else force_a
    x_next = ca.mtimes(ca.DM(phi), x) + ca.mtimes(ca.DM(gamma), ca.vertcat(force, r))
    step = ca.Function("cl", [S, r], [ca.vertcat(x_next, state_next, force)])
    s0 = np.concatenate([np.zeros(4), law.initial_state(), [0.0]])
    trajectory = np.array(step.mapaccum("cl_roll", zr_dot.size)(s0, zr_dot.reshape(1, -1)))
    return trajectory


def white_road(rng, seconds, bandwidth=3.5, rms=0.05):
    n = int(round(seconds / H))
    spectrum = np.fft.rfft(rng.standard_normal(n))
    spectrum[(np.fft.rfftfreq(n, H) > bandwidth) | (np.arange(spectrum.size) == 0)] = 0
    signal = np.fft.irfft(spectrum, n)
    return rms * signal / signal.std()


def test_semi_active_estimates_converge_despite_the_damper_constraint():
    """Persistently exciting 0-3.5 Hz road, F_MR = F_A only when dissipative: chi absorbs the mismatch."""
    law = AdaptiveSkyhook()
    trajectory = closed_loop(law, white_road(np.random.default_rng(3), 40.0), semi_active=True)
    states = trajectory[4:4 + law.n_states]
    est = law.estimates(states)
    true = true_parameters(MS, CS, KS)
    for name in ("Ms", "Cs", "Ks"):
        start_error = abs(law.settings.initial[("Ms", "Cs", "Ks").index(name)] - true[name]) / true[name]
        final = np.mean(est[name][-10000:])
        assert abs(final - true[name]) / true[name] < 0.08, (name, final)
        assert abs(final - true[name]) / true[name] < 0.5 * start_error
    assert np.max(np.abs(est["chi"])) > 1e-3  # the damper constraint was active and chi carried it
    assert np.all(est["theta_S2"] >= law.settings.theta_2_min)


def test_active_estimates_converge_and_chi_free_law_tracks_the_reference():
    law = SkyhookActive(SkyhookActiveSettings(reference=ReferenceDynamics(beta=0.4)))
    trajectory = closed_loop(law, white_road(np.random.default_rng(4), 30.0), semi_active=False)
    est = law.estimates(trajectory[4:8])
    for name, value in (("Ms", MS), ("Cs", CS), ("Ks", KS)):  # initial errors 40 %, 150 %, 53 %
        assert np.mean(est[name][-10000:]) == pytest.approx(value, rel=0.08), name
    xi = law.control_error(trajectory[4:8], trajectory[0], trajectory[1])
    assert np.sqrt(np.mean(xi[-5000:] ** 2)) < 0.02 * np.sqrt(np.mean(trajectory[1, -5000:] ** 2))


def test_chi_stays_zero_when_the_damper_delivers_the_demand():
    law = AdaptiveSkyhook()
    trajectory = closed_loop(law, white_road(np.random.default_rng(5), 2.0), semi_active=False)
    assert np.max(np.abs(law.estimates(trajectory[4:10])["chi"])) == 0.0


def test_projection_keeps_theta_2_inside_its_interval():
    settings = AdaptiveSkyhookSettings(gamma_2=1.0, theta_2_min=1 / 800, theta_2_max=1 / 200)
    step = AdaptiveSkyhook(settings).step_function(H)
    state = AdaptiveSkyhook(settings).initial_state()
    history = []
    for k in range(400):  # xi_tilde F_MR > 0 drives theta_2 down, then < 0 drives it up
        sign = 1.0 if k < 200 else -1.0
        state = np.array(step(state, 0.0, 0.0, 0.5, sign * 2000.0)[0]).ravel()
        state[4] = 0.0  # keep chi out of the way: xi_tilde = xi = zs' (q stays 0 at zero deflection)
        history.append(state[3])
    history = np.array(history)
    assert history.min() == pytest.approx(settings.theta_2_min, rel=1e-15)
    assert history.max() == pytest.approx(settings.theta_2_max, rel=1e-15)
    assert np.all((history >= settings.theta_2_min) & (history <= settings.theta_2_max))


def test_estimates_map_the_adapted_parameters_to_the_suspension():
    law = AdaptiveSkyhook()
    true = true_parameters(MS, CS, KS)
    column = np.array([0.0, true["theta_S1_1"], true["theta_S1_2"], true["theta_S2"], 0.0, 0.0])
    for trajectory in (np.tile(column, (3, 1)), np.tile(column, (3, 1)).T):
        est = law.estimates(trajectory)
        for name in ("Ms", "Cs", "Ks"):
            np.testing.assert_allclose(est[name], true[name], rtol=1e-14)
    active = SkyhookActive().estimates(np.array([[0.0, MS, CS, KS]]))
    assert active["Ms"][0] == MS and active["Ks"][0] == KS


@pytest.mark.parametrize("build, message", [
    (lambda: SkyhookActiveSettings(kappa=0.0), "SkyhookActiveSettings.kappa must be a finite positive"),
    (lambda: SkyhookActiveSettings(gamma=(1.0, 2.0)), "SkyhookActiveSettings.gamma: expected 3 entries"),
    (lambda: SkyhookActiveSettings(sigma=-1.0), "SkyhookActiveSettings.sigma must be a finite number >= 0"),
    (lambda: SkyhookActiveSettings(initial=(-5.0, 1.0, 1.0)), "SkyhookActiveSettings.initial Ms"),
    (lambda: ReferenceDynamics(omega=float("nan")), "ReferenceDynamics.omega"),
    (lambda: ReferenceDynamics(beta=-0.1), "ReferenceDynamics.beta"),
    (lambda: AdaptiveSkyhookSettings(gamma_1=(1.0, -2.0)), r"AdaptiveSkyhookSettings.gamma_1\[1\]"),
    (lambda: AdaptiveSkyhookSettings(theta_2_min=0.01, theta_2_max=0.001), "theta_2_min must be below theta_2_max"),
    (lambda: AdaptiveSkyhookSettings(initial=(20.0, 400.0, 1e4)), "outside the projection interval"),
    (lambda: AdaptiveSkyhookSettings(theta_2_min=0.0), "AdaptiveSkyhookSettings.theta_2_min"),
    (lambda: SkyhookActive(AdaptiveSkyhookSettings()), "SkyhookActive: settings must be SkyhookActiveSettings"),
])
def test_bad_settings_give_one_line_messages(build, message):
    with pytest.raises(InputError, match=message) as info:
        build()
    assert "\n" not in str(info.value)


def test_missing_measurement_is_named():
    with pytest.raises(InputError, match="'force_measured'"):
        AdaptiveSkyhook().step(AdaptiveSkyhook().initial_state(), dict(deflection=0.0, xdot=0.0, zs_dot=0.0), H)
    with pytest.raises(InputError, match=r"state: expected 4 entries"):
        SkyhookActive().step(np.zeros(3), dict(deflection=0.0, xdot=0.0, zs_dot=0.0), H)
