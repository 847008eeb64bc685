"""MR damper models (thesis 4.5-4.11, 2.37-2.47): regressor form, exact z step, floats vs SX, rollouts,
saturation, validation."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workbench.errors import InputError
from workbench.plants.mr_damper import (
    DAMPERS,
    THESIS_DAMPER,
    BinghamDamper,
    BoucWenDamper,
    BoucWenParameters,
    LuGreDamper,
    LuGreDamperParameters,
    ModifiedBoucWenDamper,
    lugre_damper_step,
    make_damper,
)

H = 1e-3


def _random_points(rng, n=50):
    z = rng.uniform(-1, 1, n) / THESIS_DAMPER.a_0
    xdot = rng.uniform(-0.5, 0.5, n)
    v = rng.uniform(0, THESIS_DAMPER.v_max, n)
    return z, xdot, v


def test_force_is_the_regressor_form_of_eq_4_7():
    rng = np.random.default_rng(0)
    p = THESIS_DAMPER
    for z, xdot, v in zip(*_random_points(rng)):
        _, force = lugre_damper_step(z, xdot, v, p, H)
        phi_f = np.array([z, -abs(xdot) * z, xdot])  # eq. 4.9
        phi_g = np.array([z, xdot])  # eq. 4.11
        regressor_form = p.theta_f() @ phi_f + (p.theta_g() @ phi_g) * v
        # eq. 4.5 with z' of 4.6, written out independently
        direct = p.sigma_a * z + p.sigma_0 * z * v + p.sigma_1 * (xdot - p.a_0 * abs(xdot) * z) + p.sigma_2 * xdot \
            + p.sigma_b * xdot * v
        assert force == pytest.approx(regressor_form, rel=1e-12, abs=1e-9)
        assert force == pytest.approx(direct, rel=1e-12, abs=1e-9)


def test_force_is_linear_in_the_parameters_given_z():
    """theta_M^T phi_M (4.73-4.74 with the true z) equals the force for any parameter set."""
    rng = np.random.default_rng(1)
    for _ in range(10):
        p = LuGreDamperParameters(*rng.uniform(10, 1e4, 5), a_0=rng.uniform(50, 3000))
        z, xdot, v = rng.uniform(-1, 1) / p.a_0, rng.uniform(-0.3, 0.3), rng.uniform(0, p.v_max)
        _, force = lugre_damper_step(z, xdot, v, p, H)
        phi_m = np.array([z, z * v, -abs(xdot) * z, xdot, xdot * v])
        assert force == pytest.approx(p.theta_m() @ phi_m, rel=1e-12, abs=1e-9)


def test_z_step_is_exact_for_a_held_velocity():
    rng = np.random.default_rng(2)
    for z0, xdot in zip(rng.uniform(-1, 1, 8) / 190.0, rng.uniform(-2, 2, 8)):
        for h in (1e-3, 2e-2):
            z_next, _ = lugre_damper_step(z0, xdot, 1.0, THESIS_DAMPER, h)
            ref = solve_ivp(lambda t, z: [xdot - THESIS_DAMPER.a_0 * abs(xdot) * z[0]], (0, h), [z0],
                            rtol=1e-12, atol=1e-15).y[0, -1]
            assert z_next == pytest.approx(ref, rel=1e-9, abs=1e-14)
    z_next, _ = lugre_damper_step(1e-3, 0.0, 1.0, THESIS_DAMPER, H)
    assert z_next == 1e-3  # no motion, no change


def test_z_stays_within_its_steady_bound_for_large_steps_and_velocities():
    p = LuGreDamperParameters(a_0=2850.0)
    damper = LuGreDamper(p)
    xdot = 5.0 * np.sin(np.linspace(0, 20, 3000))  # explicit Euler would be unstable: a_0 |xdot| h = 14
    response = damper.rollout(xdot, 1.0, h=1e-3)
    assert np.all(np.abs(response.states[0]) <= 1.0 / p.a_0 * (1 + 1e-12))


@pytest.mark.parametrize("name", DAMPERS)
def test_step_on_floats_and_casadi_sx_agree(name):
    damper = make_damper(name)
    rng = np.random.default_rng(3)
    x = ca.SX.sym("x", damper.n_states)
    xdot, v = ca.SX.sym("xdot"), ca.SX.sym("v")
    x_next, force = damper.step(x, xdot, v, H)
    assert isinstance(force, ca.SX)
    fun = ca.Function("f", [x, xdot, v], [x_next, force])
    for _ in range(10):
        state = damper.initial_state() + rng.normal(0, 1e-3, damper.n_states)
        xd, volt = rng.uniform(-0.3, 0.3), rng.uniform(-1, 3.5)
        x_num, f_num = damper.step(state, xd, volt, H)
        assert isinstance(f_num, float) and isinstance(x_num, np.ndarray) and x_num.shape == (damper.n_states,)
        x_sym, f_sym = fun(state, xd, volt)
        np.testing.assert_allclose(x_num, np.asarray(x_sym).ravel(), rtol=1e-12, atol=1e-15)
        assert f_num == pytest.approx(float(f_sym), rel=1e-12, abs=1e-9)


def _lugre_numpy_loop(p, xdot, voltage, h):
    """Independent plain-Python LuGre damper: exact z update written with math.exp."""
    z, forces, zs = 0.0, [], []
    for xd, v in zip(xdot, voltage):
        v = min(max(v, 0.0), p.v_max)
        zs.append(z)
        forces.append(p.sigma_a * z + p.sigma_0 * z * v + p.sigma_1 * (xd - p.a_0 * abs(xd) * z) + p.sigma_2 * xd
                      + p.sigma_b * xd * v)
        s = p.a_0 * abs(xd) * h
        z = z * math.exp(-s) + (xd * h * (1 - math.exp(-s)) / s if s > 0 else xd * h)
    return np.array(zs), np.array(forces)


def test_lugre_rollout_matches_a_plain_python_loop():
    rng = np.random.default_rng(4)
    n = 3000
    xdot = 0.1 * np.sin(2 * np.pi * np.arange(n) * H) + 0.02 * rng.standard_normal(n)
    voltage = rng.uniform(-0.5, 3.0, n)
    response = LuGreDamper().rollout(xdot, voltage, H)
    z_ref, f_ref = _lugre_numpy_loop(THESIS_DAMPER, xdot, voltage, H)
    np.testing.assert_allclose(response.states[0], z_ref, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(response.force, f_ref, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(response.x[1:], np.cumsum(xdot)[:-1] * H)


@pytest.mark.parametrize("cls", [BoucWenDamper, ModifiedBoucWenDamper])
def test_bouc_wen_rollouts_match_scipy_with_held_velocity(cls):
    """Sub-stepped RK4 against solve_ivp of 2.38-2.39 / 2.40-2.47 with the velocity held over each sample."""
    p = BoucWenParameters()
    damper = cls(p)
    n = 400
    t = np.arange(n) * H
    xdot = 0.08 * np.sin(2 * np.pi * 2 * t)
    voltage = np.where(t < 0.2, 0.5, 2.0)
    response = damper.rollout(xdot, voltage, H)

    def zdot(z, rel):
        return -p.gamma * abs(rel) * abs(z) ** (p.n - 1) * z - p.beta * rel * abs(z) ** p.n + p.A * rel

    def rates(state, xd, v):
        if cls is BoucWenDamper:
            x, z = state
            force = (p.c_0a + p.c_0b * v) * xd + p.k_0 * (x - p.x_0) + (p.alpha_a + p.alpha_b * v) * z
            return [xd, zdot(z, xd)], force
        x, y, z, u = state
        c0, c1, alpha = p.c_0a + p.c_0b * u, p.c_1a + p.c_1b * u, p.alpha_a + p.alpha_b * u
        ydot = (alpha * z + c0 * xd + p.k_0 * (x - y)) / (c0 + c1)
        return [xd, ydot, zdot(z, xd - ydot), -p.eta * (u - v)], c1 * ydot + p.k_1 * (x - p.x_0)

    state = list(damper.initial_state())
    forces = []
    for xd, v in zip(xdot, voltage):
        forces.append(rates(state, xd, v)[1])
        state = list(solve_ivp(lambda _, s: rates(s, xd, v)[0], (0, H), state, rtol=1e-10, atol=1e-13).y[:, -1])
    np.testing.assert_allclose(response.force, forces, rtol=1e-4, atol=1e-3 * np.max(np.abs(forces)))


@pytest.mark.parametrize("name", DAMPERS)
def test_voltage_is_saturated_to_0_vmax(name):
    damper = make_damper(name)
    n = 600
    xdot = 0.1 * np.sin(np.linspace(0, 6, n))
    for below, at_low in ((-2.0, 0.0),):
        np.testing.assert_allclose(damper.rollout(xdot, below).force, damper.rollout(xdot, at_low).force)
    np.testing.assert_allclose(damper.rollout(xdot, 10.0).force, damper.rollout(xdot, damper.v_max).force)
    assert not np.allclose(damper.rollout(xdot, 1.0).force, damper.rollout(xdot, damper.v_max).force)


def test_bingham_defaults_match_the_lugre_damper_in_steady_motion():
    lugre, bingham = LuGreDamper(), BinghamDamper()
    for xd in (-0.2, 0.05, 0.3):
        for v in (0.0, 1.0, 2.5):
            f_lugre = lugre.rollout(np.full(3000, xd), v).force[-1]
            _, f_bingham = bingham.step(np.zeros(0), xd, v, H)
            assert f_bingham == pytest.approx(f_lugre, rel=1e-6)


def test_lugre_step_jacobian_matches_central_differences():
    p = ca.SX.sym("p", 6)
    z, xdot, v = ca.SX.sym("z"), ca.SX.sym("xdot"), ca.SX.sym("v")
    z_next, force = lugre_damper_step(z, xdot, v, p, H)
    args = [z, xdot, v, p]
    out = ca.vertcat(z_next, force)
    jac = ca.Function("j", args, [ca.jacobian(out, ca.vertcat(*args))])
    fun = ca.Function("f", args, [out])
    point = [2e-3, 0.07, 1.3, THESIS_DAMPER.vector()]
    flat = np.concatenate([[point[0], point[1], point[2]], point[3]])
    J = np.asarray(jac(*point))
    for k in range(flat.size):
        step = 1e-7 * max(1.0, abs(flat[k]))
        up, down = flat.copy(), flat.copy()
        up[k] += step
        down[k] -= step
        split = lambda q: [q[0], q[1], q[2], q[3:]]
        fd = (np.asarray(fun(*split(up))) - np.asarray(fun(*split(down)))).ravel() / (2 * step)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-6 * (1 + np.abs(J[:, k]).max()))


@pytest.mark.parametrize("kwargs, field", [
    ({"a_0": 0.0}, "a_0"), ({"v_max": -1.0}, "v_max"), ({"sigma_0": float("nan")}, "sigma_0"),
    ({"sigma_b": -3.0}, "sigma_b"), ({"sigma_1": "abc"}, "sigma_1"),
])
def test_parameter_validation_names_the_field(kwargs, field):
    with pytest.raises(InputError, match=field) as info:
        LuGreDamperParameters(**kwargs)
    assert "\n" not in str(info.value)


def test_factory_and_other_validation_errors():
    assert make_damper("lugre", a_0=2850.0).params.a_0 == 2850.0
    assert make_damper("modified-bouc-wen", eta=50.0, substeps=5).substeps == 5
    with pytest.raises(InputError, match="unknown name"):
        make_damper("magic")
    with pytest.raises(InputError, match="unknown parameter"):
        make_damper("lugre", sigma_9=1.0)
    with pytest.raises(InputError, match="v_max"):
        make_damper("bingham", v_max=0.0)
    with pytest.raises(InputError, match="n must be >= 1"):
        BoucWenParameters(n=0.5)
    with pytest.raises(InputError, match="state"):
        LuGreDamper().step(np.zeros(2), 0.1, 1.0, H)
    with pytest.raises(InputError, match="xdot"):
        LuGreDamper().rollout([0.1, float("nan")], 1.0)
    with pytest.raises(InputError, match="params"):
        lugre_damper_step(0.0, 0.1, 1.0, [1.0, 2.0], H)
