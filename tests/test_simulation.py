"""Simulation core against independent solutions: scipy ``expm`` ZOH, ``solve_ivp``, numpy loops.

Records are 2000 samples (20 s at Ts = 0.01 s) throughout, so each compiled rollout is built once.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import chain_matrices_by_hand, chain_vector_to_lists, expm_zoh, relative_max_error, zoh_recursion
from scipy.integrate import solve_ivp

import workbench.simulation as simulation
from workbench.compile import compiler
from workbench.errors import InputError
from workbench.plants.base import StateSpaceModel
from workbench.plants.torsional import THESIS_RATIO_1_1, ChainParameters, torsional_chain, two_mass_model
from workbench.simulation import (
    discrete_rollout,
    experiment_function,
    rk4_step,
    simulate,
    zoh_matrices,
)

TS = 0.01
N = 2000
N_IVP = 1000  # samples integrated by solve_ivp (causality: the first samples of the record)
P2 = THESIS_RATIO_1_1
X0_2 = np.array([1.5, 2e-3, -0.8])  # nonzero initial state: w1, tau1, w2


def excitation(rng, n):
    """Piecewise-constant torque: random levels held 1 s plus white noise (N m)."""
    levels = np.repeat(rng.uniform(-0.02, 0.02, -(-n // 100)), 100)[:n]
    return levels + 0.01 * rng.standard_normal(n)


@pytest.fixture(scope="module")
def u2():
    return excitation(np.random.default_rng(7), N)


@pytest.fixture(scope="module")
def hand2():
    return chain_matrices_by_hand(*chain_vector_to_lists(P2.vector(), 2))


@pytest.fixture(scope="module")
def expm_reference2(u2, hand2):
    A, B, C = hand2
    Phi, Gamma = expm_zoh(A, B, TS)
    return zoh_recursion(Phi, Gamma, C, u2[None, :], X0_2)


@pytest.fixture(scope="module")
def ivp_reference2(u2, hand2):
    """``solve_ivp`` (DOP853, rtol 1e-11, atol 1e-13) restarted at every sample with the held input."""
    A, B, C = hand2
    x = np.empty((3, N_IVP))
    xk = X0_2.copy()
    for k in range(N_IVP):
        x[:, k] = xk
        sol = solve_ivp(lambda t, z, uk=u2[k]: A @ z + B[:, 0] * uk, (0.0, TS), xk,
                        method="DOP853", rtol=1e-11, atol=1e-13)
        assert sol.success
        xk = sol.y[:, -1]
    return x, C @ x


def _check_states(x, x_ref, rtol):
    for i in range(x_ref.shape[0]):  # per state: velocities and torques have different scales
        assert relative_max_error(x[i], x_ref[i]) <= rtol, f"state {i}"


# ---------------------------------------------------------------------------------------------
# Against scipy
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method, substeps, rtol", [("zoh", 8, 1e-8), ("rk4", 32, 1e-8), ("cvodes", 8, 1e-6)])
def test_simulate_matches_expm_zoh(method, substeps, rtol, u2, expm_reference2):
    x_ref, y_ref, xf_ref = expm_reference2
    res = simulate(two_mass_model(), P2, u2, TS, x0=X0_2, method=method, substeps=substeps)
    assert res.y.shape == (1, N) and res.x.shape == (3, N) and res.u.shape == (1, N)
    np.testing.assert_allclose(res.t, np.arange(N) * TS, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.u[0], u2)
    np.testing.assert_array_equal(res.x[:, 0], X0_2)
    assert np.max(np.abs(y_ref)) > 1.0  # the record moves
    assert relative_max_error(res.y, y_ref) <= rtol
    _check_states(res.x, x_ref, rtol)
    assert relative_max_error(res.x_final, xf_ref) <= rtol


@pytest.mark.parametrize("method, substeps, rtol", [("zoh", 8, 1e-8), ("rk4", 32, 1e-8)])
def test_simulate_matches_solve_ivp(method, substeps, rtol, u2, ivp_reference2):
    x_ref, y_ref = ivp_reference2
    res = simulate(two_mass_model(), P2, u2, TS, x0=X0_2, method=method, substeps=substeps)
    assert relative_max_error(res.y[:, :N_IVP], y_ref) <= rtol
    _check_states(res.x[:, :N_IVP], x_ref, rtol)


def test_rk4_error_decreases_with_substeps(u2, expm_reference2):
    """RK4 is fourth order: 8 substeps are worse than 32 by roughly 4^4."""
    _, y_ref, _ = expm_reference2
    err8 = relative_max_error(simulate(two_mass_model(), P2, u2, TS, X0_2, "rk4", 8).y, y_ref)
    err32 = relative_max_error(simulate(two_mass_model(), P2, u2, TS, X0_2, "rk4", 32).y, y_ref)
    assert err32 < err8 / 50
    assert err8 < 1e-5


def test_three_mass_chain_matches_expm():
    rng = np.random.default_rng(3)
    params = ChainParameters((2.4e-3, 1.9e-3, 3.1e-3), (1.3e-3, 1.1e-3, 0.6e-3), (0.8, 0.5))
    A, B, C = chain_matrices_by_hand(params.inertia, params.damping, params.compliance)
    Phi, Gamma = expm_zoh(A, B, TS)
    u = excitation(rng, N)
    x0 = np.array([1.0, 1e-3, 0.5, -2e-3, -0.7])
    x_ref, y_ref, xf_ref = zoh_recursion(Phi, Gamma, C, u[None, :], x0)
    res = simulate(torsional_chain(3), params, u, TS, x0=x0)
    assert relative_max_error(res.y, y_ref) <= 1e-8
    _check_states(res.x, x_ref, 1e-8)
    assert relative_max_error(res.x_final, xf_ref) <= 1e-8


def test_simulate_from_rest_reaches_dc_gain():
    """A long constant torque: every mass ends at u / (C1 + C2)."""
    u = np.full(N, 0.01)
    res = simulate(two_mass_model(), P2, u, TS)
    w_ss = 0.01 / (P2.C1 + P2.C2)
    A, B, C = chain_matrices_by_hand(*chain_vector_to_lists(P2.vector(), 2))
    slowest = np.min(np.abs(np.linalg.eigvals(A).real))
    remaining = np.exp(-slowest * N * TS)  # the slowest mode after 20 s
    assert res.x_final[0] == pytest.approx(w_ss, rel=5 * remaining)
    assert res.x_final[2] == pytest.approx(w_ss, rel=5 * remaining)
    np.testing.assert_array_equal(res.x[:, 0], 0.0)


def test_input_shapes_are_equivalent(u2):
    model = two_mass_model()
    a = simulate(model, P2, u2, TS, X0_2)
    b = simulate(model, P2, u2[None, :], TS, X0_2)
    c = simulate(model, P2, u2[:, None], TS, X0_2)
    d = simulate(model, P2.vector(), u2, TS, X0_2)
    for other in (b, c, d):
        np.testing.assert_array_equal(other.y, a.y)
        np.testing.assert_array_equal(other.x_final, a.x_final)


# ---------------------------------------------------------------------------------------------
# Discretisers
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n_masses", [2, 3, 4])
def test_zoh_matrices_equal_expm(n_masses):
    rng = np.random.default_rng(n_masses)
    J = 2e-3 * 10 ** rng.uniform(-0.3, 0.3, n_masses)
    Cd = 1e-3 * 10 ** rng.uniform(-0.3, 0.3, n_masses)
    K = 0.8 * 10 ** rng.uniform(-0.3, 0.3, n_masses - 1)
    params = ChainParameters(tuple(J), tuple(Cd), tuple(K))
    A, B, _ = chain_matrices_by_hand(J, Cd, K)
    Phi_ref, Gamma_ref = expm_zoh(A, B, TS)
    Phi, Gamma = (np.array(v) for v in zoh_matrices(torsional_chain(n_masses), TS)(params.vector()))
    # the docstring's claim for ECP-like plants: below 1e-12 relative
    assert relative_max_error(Phi, Phi_ref) <= 1e-12
    assert relative_max_error(Gamma, Gamma_ref) <= 1e-12


def test_zoh_matrices_without_squaring_is_one_rk4_step():
    """``squarings=0``: the RK4 map of a linear system is the 4th-order Taylor polynomial of expm."""
    A, B, _ = chain_matrices_by_hand(*chain_vector_to_lists(P2.vector(), 2))
    h = 1e-3
    I = np.eye(3)
    Ah = A * h
    Phi_ref = I + Ah + Ah @ Ah / 2 + Ah @ Ah @ Ah / 6 + Ah @ Ah @ Ah @ Ah / 24
    Gamma_ref = h * (I + Ah / 2 + Ah @ Ah / 6 + Ah @ Ah @ Ah / 24) @ B
    Phi, Gamma = (np.array(v) for v in zoh_matrices(two_mass_model(), h, squarings=0)(P2.vector()))
    np.testing.assert_allclose(Phi, Phi_ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(Gamma, Gamma_ref, rtol=1e-13, atol=1e-20)


def test_rk4_step_single_sample_against_expm():
    model = two_mass_model()
    A, B, _ = chain_matrices_by_hand(*chain_vector_to_lists(P2.vector(), 2))
    Phi, Gamma = expm_zoh(A, B, TS)
    step = rk4_step(model, TS, substeps=16)
    assert step.name_in() == ["x0", "u", "p"] and step.name_out() == ["xf"]
    xf = np.array(step(X0_2, 0.01, P2.vector())).ravel()
    expected = Phi @ X0_2 + Gamma[:, 0] * 0.01
    for i in range(3):
        assert abs(xf[i] - expected[i]) <= 1e-8 * abs(expected[i])  # RK4 over one sample: ~ Ts |lambda|^5 h^4 / 120 ~ 6e-10


# ---------------------------------------------------------------------------------------------
# Sensitivities
# ---------------------------------------------------------------------------------------------

def test_experiment_sensitivities_match_finite_differences(u2):
    model = two_mass_model()
    fun = experiment_function(model, TS, N, "zoh")
    assert fun.name_in() == ["x0", "u", "p"] and fun.name_out() == ["x", "y", "xf"]
    x0s, us, ps = ca.MX.sym("x0", 3), ca.MX.sym("u", 1, N), ca.MX.sym("p", 5)
    y = fun(x0s, us, ps)[1]
    sens = ca.Function("sens", [x0s, us, ps], [ca.jacobian(y, ps), ca.jacobian(y, x0s)])
    p0 = P2.vector()
    dy_dp, dy_dx0 = (np.array(v) for v in sens(X0_2, u2, p0))
    assert dy_dp.shape == (N, 5) and dy_dx0.shape == (N, 3)
    for i, name in enumerate(model.param_names):
        h = 1e-5 * p0[i]
        dp = np.zeros(5)
        dp[i] = h
        fd = (simulate(model, p0 + dp, u2, TS, X0_2).y[0] - simulate(model, p0 - dp, u2, TS, X0_2).y[0]) / (2 * h)
        assert relative_max_error(dy_dp[:, i], fd) <= 1e-6, name
    # dy_k/dx0 = C Phi^k, with Phi from expm
    A, B, C = chain_matrices_by_hand(*chain_vector_to_lists(p0, 2))
    Phi, _ = expm_zoh(A, B, TS)
    rows = np.empty((N, 3))
    row = C[0].copy()
    for k in range(N):
        rows[k] = row
        row = row @ Phi
    assert relative_max_error(dy_dx0, rows) <= 1e-9


# ---------------------------------------------------------------------------------------------
# Discrete rollouts
# ---------------------------------------------------------------------------------------------

def test_discrete_rollout_matches_numpy_loop():
    x, u, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p")
    step = ca.Function("step", [x, u, p], [p * x + u], ["x", "u", "p"], ["x_next"])
    n = 60
    roll = discrete_rollout(step, n)
    u_vals = np.random.default_rng(1).standard_normal(n)
    a, x0 = 0.93, 0.7
    out = np.array(roll(x0, u_vals[None, :], a)).ravel()
    expected = np.empty(n)
    xk = x0
    for k in range(n):
        xk = a * xk + u_vals[k]
        expected[k] = xk
    np.testing.assert_allclose(out, expected, rtol=1e-14, atol=1e-14)
    assert roll.name_in() == ["x0", "u", "p"] and roll.name_out() == ["x_next"]


def test_discrete_rollout_of_a_step_without_parameters_and_its_compiled_form():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    step = ca.Function("law", [x, u], [ca.vertcat(0.9 * x[0] + u[0], x[1] - 0.2 * x[0] * u[1]), x[0] + x[1]],
                       ["x", "u"], ["x_next", "y"])
    n = 50
    rng = np.random.default_rng(3)
    u_vals = rng.standard_normal((2, n))
    roll = discrete_rollout(step, n, name="law_rollout")
    assert roll.name_in() == ["x0", "u"] and roll.name_out() == ["x_next", "y"]
    xs, ys = (np.array(v) for v in roll([0.3, -0.4], u_vals))
    xk = np.array([0.3, -0.4])
    for k in range(n):
        np.testing.assert_allclose(ys[0, k], xk[0] + xk[1], rtol=1e-14)
        xk = np.array([0.9 * xk[0] + u_vals[0, k], xk[1] - 0.2 * xk[0] * u_vals[1, k]])
        np.testing.assert_allclose(xs[:, k], xk, rtol=1e-14, atol=1e-15)
    fast = simulation.compiled_discrete_rollout(step, n, name="law_rollout")
    for ours, reference in zip(fast([0.3, -0.4], u_vals), roll([0.3, -0.4], u_vals)):
        np.testing.assert_array_equal(np.array(ours), np.array(reference))
    with pytest.raises(ValueError, match="takes \\(x, u\\) or \\(x, u, p\\)"):
        discrete_rollout(ca.Function("one", [x], [x]), n)


def test_discrete_rollout_maps_secondary_outputs():
    """Second output ``g(x_k, u_k)`` is evaluated with the state before the update at each sample."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p", 2)
    x_next = ca.vertcat(p[0] * x[0] + x[1], -p[1] * x[0] + u)
    g = x[0] ** 2 + u
    step = ca.Function("hybrid", [x, u, p], [x_next, g], ["x", "u", "p"], ["x_next", "g"])
    n = 40
    roll = discrete_rollout(step, n, name="hybrid_rollout")
    rng = np.random.default_rng(2)
    u_vals = rng.standard_normal(n)
    pv = np.array([0.5, 0.3])
    xs, gs = (np.array(v) for v in roll([0.2, -0.1], u_vals[None, :], pv))
    xk = np.array([0.2, -0.1])
    for k in range(n):
        g_expected = xk[0] ** 2 + u_vals[k]
        xk = np.array([pv[0] * xk[0] + xk[1], -pv[1] * xk[0] + u_vals[k]])
        np.testing.assert_allclose(xs[:, k], xk, rtol=1e-14, atol=1e-15)
        assert gs[0, k] == pytest.approx(g_expected, rel=1e-14, abs=1e-15)
    assert roll.name_out() == ["x_next", "g"]


# ---------------------------------------------------------------------------------------------
# Bad inputs
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("u, match", [
    (np.zeros((2, 50)), "u"),
    (np.zeros((50, 2)), "u"),
    (np.r_[np.zeros(10), np.nan, np.zeros(10)], "u"),
    (np.r_[np.zeros(10), np.inf], "u"),
])
def test_simulate_rejects_bad_u(u, match):
    with pytest.raises(InputError, match=match):
        simulate(two_mass_model(), P2, u, TS)


@pytest.mark.parametrize("Ts", [0.0, -0.01, float("nan"), float("inf")])
@pytest.mark.parametrize("method", ["zoh", "rk4", "cvodes"])
def test_simulate_rejects_bad_ts(Ts, method):
    with pytest.raises(InputError, match="Ts"):
        simulate(two_mass_model(), P2, np.zeros(20), Ts, method=method)


def test_simulate_rejects_bad_method_params_x0_substeps():
    model = two_mass_model()
    with pytest.raises(InputError, match="method"):
        simulate(model, P2, np.zeros(20), TS, method="euler")
    with pytest.raises(InputError, match="params"):
        simulate(model, P2.vector()[:4], np.zeros(20), TS)
    with pytest.raises(InputError, match="x0"):
        simulate(model, P2, np.zeros(20), TS, x0=np.zeros(2))
    with pytest.raises(InputError, match="substeps"):
        simulate(model, P2, np.zeros(20), TS, method="rk4", substeps=0)
    with pytest.raises(InputError, match="n_samples"):
        experiment_function(model, TS, 0)


def test_zoh_needs_a_linear_model():
    base = two_mass_model()
    nonlinear = StateSpaceModel(
        name="nonlinear", f=base.f, h=base.h,
        state_names=base.state_names, input_names=base.input_names, output_names=base.output_names,
        param_names=base.param_names, state_units=base.state_units, input_units=base.input_units,
        output_units=base.output_units, param_units=base.param_units,
    )
    with pytest.raises(InputError, match="linear"):
        experiment_function(nonlinear, TS, 10, "zoh")


# ---------------------------------------------------------------------------------------------
# Compiled and interpreted evaluation agree
# ---------------------------------------------------------------------------------------------

def test_compiled_and_virtual_machine_results_agree(monkeypatch, u2):
    model = two_mass_model()
    monkeypatch.setenv("WORKBENCH_NO_COMPILE", "1")
    simulation._compiled_experiment.cache_clear()
    try:
        interpreted_fun = simulation._compiled_experiment(model, TS, N, "zoh", 8)
        interpreted = simulate(model, P2, u2, TS, X0_2)
        interpreted_rk4 = simulate(model, P2, u2, TS, X0_2, method="rk4", substeps=32)
    finally:
        simulation._compiled_experiment.cache_clear()
    monkeypatch.delenv("WORKBENCH_NO_COMPILE")
    try:
        compiled_fun = simulation._compiled_experiment(model, TS, N, "zoh", 8)
        compiled = simulate(model, P2, u2, TS, X0_2)
        compiled_rk4 = simulate(model, P2, u2, TS, X0_2, method="rk4", substeps=32)
    finally:
        simulation._compiled_experiment.cache_clear()
    assert interpreted_fun.class_name() != "External"
    if compiler() is not None:
        assert compiled_fun.class_name() == "External"  # the comparison is not VM against VM
    for a, b in ((interpreted, compiled), (interpreted_rk4, compiled_rk4)):
        assert relative_max_error(a.y, b.y) <= 1e-12
        assert relative_max_error(a.x_final, b.x_final) <= 1e-12


def test_chunked_rollout_equals_one_mapaccum(rng):
    """Chaining compiled chunks gives the same records as one ``mapaccum`` over the whole record."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p", 2)
    x_next = ca.vertcat(p[0] * x[0] + ca.sin(x[1]) * u, x[1] + p[1] * ca.fabs(u) - 0.1 * x[0])
    step = ca.Function("test_step", [x, u, p], [x_next, x[0] * x[1]], ["x", "u", "p"], ["x_next", "y"])
    u_rec = rng.standard_normal((1, 3 * 7))
    args = (np.array([0.3, -0.2]), u_rec, np.array([0.9, 0.05]))
    whole = [np.asarray(v) for v in simulation.discrete_rollout(step, u_rec.size)(*args)]
    chained = [np.asarray(v) for v in simulation.chunked_rollout(step, 3, 7, name="test_chunks")(*args)]
    assert [c.shape for c in chained] == [w.shape for w in whole]
    for c, w in zip(chained, whole):
        np.testing.assert_allclose(c, w, rtol=0, atol=1e-14)
