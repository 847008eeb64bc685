"""The smoothed GMS model and its NLP: convergence to the hybrid model, parameter recovery, honesty, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from identification.gms import GMSFit, search_bounds, to_params
from identification.gms_fisher import stick_slip_force
from identification.gms_nlp import (NLPSettings, _Problem, identify_gms_nlp, polish_gms, smooth_simulate, smoothing_gap,
                                   theta_of)
from identification.pso import PSOResult
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.plants.friction import THESIS_GMS, GMSParameters, simulate_gms_mass
from workbench.plants.stribeck import THESIS_STRIBECK

TS = 1e-3
TWO_BLOCKS = GMSParameters(C=24.0, alpha=(0.6, 0.4), k=(1.0e4, 0.4e4), stribeck=THESIS_STRIBECK)


def record(n=1000, seed=1):
    return stick_slip_force(np.random.default_rng(seed), n * TS, TS, 1.3, 0.05, 0.1)


def test_smoothed_model_tends_to_the_hybrid_one():
    u = record(600)
    gaps = smoothing_gap(THESIS_GMS, 1.0, u, TS, (0.1, 0.01, 3e-4))
    hybrid = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    assert gaps[0.1] > gaps[0.01] > gaps[3e-4]
    assert gaps[3e-4] < 1e-3 * np.sqrt(np.mean(hybrid ** 2))  # within 0.1 % of the velocity's RMS


@pytest.mark.parametrize("solver", ["lm", "ipopt"])
def test_nlp_recovers_a_smooth_models_parameters_from_noise_free_data(solver):
    eps = 0.03
    u = record(1000)
    v = smooth_simulate(TWO_BLOCKS, 1.0, u, TS, eps)
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    lower, upper = search_bounds(2)
    true = theta_of(TWO_BLOCKS)
    start = np.clip(true + 0.01 * (upper - lower) * np.random.default_rng(5).standard_normal(true.size), lower, upper)
    assert np.max(np.abs(start / true - 1)) > 0.01  # a real perturbation
    fit = identify_gms_nlp(data, 1.0, 2, np.random.default_rng(0),
                           NLPSettings(schedule=(eps,), max_nfev=60, ftol=1e-12, solver=solver), initial=[start])
    np.testing.assert_allclose(fit.params.vector(), TWO_BLOCKS.vector(), rtol=1e-5)
    assert fit.smooth_cost < 1e-20
    # the data came from the smoothed model, which the hybrid one does not reproduce exactly: said, not hidden
    assert fit.cost > 1e3 * fit.smooth_cost and not fit.success and "contradicts" in fit.message


def test_ipopt_and_lm_reach_the_same_optimum_of_a_small_noisy_problem():
    # the smoothed 2-block model's data with noise: the optimum is interior, not at the truth, and not zero
    eps = 0.03
    u = record(1000)
    v = smooth_simulate(TWO_BLOCKS, 1.0, u, TS, eps) + 1e-5 * np.random.default_rng(3).standard_normal(u.size)
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    lower, upper = search_bounds(2)
    true = theta_of(TWO_BLOCKS)
    start = np.clip(true + 0.01 * (upper - lower) * np.random.default_rng(5).standard_normal(true.size), lower, upper)
    fits = {solver: identify_gms_nlp(data, 1.0, 2, np.random.default_rng(0),
                                     NLPSettings(schedule=(eps,), max_nfev=60, ftol=1e-14, xtol=1e-12, solver=solver),
                                     initial=[start]) for solver in ("lm", "ipopt")}
    lm, ipopt = fits["lm"], fits["ipopt"]
    assert ipopt.starts[0].status == [1]  # IPOPT met its convergence test within the budget
    assert ipopt.smooth_cost == pytest.approx(lm.smooth_cost, rel=1e-9)
    assert 0.5e-10 < ipopt.smooth_cost < 2e-10  # about the noise variance: a least-squares optimum, not an exact fit
    np.testing.assert_allclose(ipopt.x, lm.x, rtol=1e-4)
    assert np.max(np.abs(ipopt.x / true - 1)) > 1e-3  # and not the truth: the two agree on a non-trivial optimum


def _ipopt_pieces(eps=0.03):
    """IPOPT's own gradient and Hessian-of-the-Lagrangian Functions for a 2-block smoothed problem."""
    u = record(400)
    v = smooth_simulate(TWO_BLOCKS, 1.0, u, TS, eps)
    problem = _Problem(ExperimentData(np.arange(u.size) * TS, u, v, TS), 1.0, 2, 10, NLPSettings(solver="ipopt"))
    solver = problem._ipopt_solver()
    z_true = problem.z(theta_of(TWO_BLOCKS))
    gauge = 1.0 + float(problem.theta(z_true)[problem.weights].sum())  # the gauge residual is not zero either
    pieces = (solver.get_function(name) for name in ("nlp_f", "nlp_grad_f", "nlp_hess_l"))
    return (problem, *pieces, z_true, [eps, gauge, 1e6])


def test_ipopt_gradient_matches_central_differences_of_the_smoothed_cost():
    _, f, grad_f, _, z_true, par = _ipopt_pieces()
    z = z_true + 0.02 * np.random.default_rng(4).uniform(-1, 1, z_true.size)  # residuals far from zero
    cost, gradient = (np.asarray(a, dtype=float).ravel() for a in grad_f(z, par))
    assert cost[0] == pytest.approx(float(f(z, par)), rel=1e-12)
    step = 1e-6
    central = np.array([(float(f(z + step * e, par)) - float(f(z - step * e, par))) / (2 * step)
                        for e in np.eye(z.size)])
    np.testing.assert_allclose(gradient, central, rtol=1e-4, atol=1e-6 * np.max(np.abs(central)))


def test_ipopt_hessian_is_gauss_newton_and_exact_at_a_zero_residual_point():
    problem, _, grad_f, hess_l, z_true, par = _ipopt_pieces()
    par = [par[0], float(problem.theta(z_true)[problem.weights].sum()), par[2]]  # every residual zero at the truth
    H = np.asarray(hess_l(z_true, par, 0.5, []).full())
    assert np.all(np.tril(H, -1) == 0)  # IPOPT's convention: the upper triangle
    H = np.triu(H) + np.triu(H, 1).T
    # where r = 0, the Hessian of the cost is exactly 2 J^T J: compare with central differences of the gradient
    step = 1e-6
    gradient = lambda z: np.asarray(grad_f(z, par)[1], dtype=float).ravel()  # noqa: E731
    central = np.column_stack([(gradient(z_true + step * e) - gradient(z_true - step * e)) / (2 * step)
                               for e in np.eye(z_true.size)])
    np.testing.assert_allclose(H, 0.5 * central, rtol=1e-4, atol=1e-6 * np.max(np.abs(central)))
    # and elsewhere it is 2 lambda_f J^T J from the exact residual Jacobian (one sensitivity rollout)
    z = z_true + 0.02 * np.random.default_rng(4).uniform(-1, 1, z_true.size)
    _, J = problem.linearisation(z, par[0], par[1])
    H = np.asarray(hess_l(z, par, 0.5, []).full())
    np.testing.assert_allclose(np.triu(H), np.triu(0.5 * 2 * par[2] * J.T @ J), rtol=1e-12)


def test_ipopt_route_is_seeded_and_deterministic():
    u = record(300)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    settings = NLPSettings(schedule=(0.1, 0.03), starts=2, screening=6, max_nfev=4, solver="ipopt")
    a = identify_gms_nlp(data, 1.0, 1, np.random.default_rng(7), settings)
    b = identify_gms_nlp(data, 1.0, 1, np.random.default_rng(7), settings)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.cost == b.cost and a.nfev == b.nfev and a.njev == b.njev
    assert a.njev <= 2 * 2 * (4 + 1)  # at most max_nfev IPOPT iterations per stage, one Jacobian per iterate
    reported = float(np.mean((simulate_gms_mass(a.params, 1.0, u, TS).v - v) ** 2))
    assert a.cost == pytest.approx(reported, rel=1e-9)  # scored on the hybrid model, as the LM route


@pytest.mark.parametrize("solver", ["lm", "ipopt"])
def test_polish_never_reports_a_worse_hybrid_cost_than_its_pso_start(solver):
    u = record(500)
    rng = np.random.default_rng(2)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v + 1e-4 * rng.standard_normal(u.size)
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    lower, upper = search_bounds(4)
    theta = lower + 0.5 * (upper - lower)
    swarm = PSOResult(x=theta, fun=np.nan, history=np.array([np.nan]), nfev=1, positions=theta[None, :])
    start = GMSFit(blocks=4, params=THESIS_GMS, cost=np.nan, swarm=swarm)
    fit = polish_gms(data, 1.0, start, NLPSettings(schedule=(0.01,), max_nfev=6, solver=solver))
    assert fit.solver == solver
    hybrid_start = float(np.mean((simulate_gms_mass(to_params(theta, 4), 1.0, u, TS).v - v) ** 2))
    assert fit.start_cost == pytest.approx(hybrid_start, rel=1e-12)
    assert fit.cost <= hybrid_start
    reported = float(np.mean((simulate_gms_mass(fit.params, 1.0, u, TS).v - v) ** 2))
    assert fit.cost == pytest.approx(reported, rel=1e-9)  # the reported cost is the hybrid model's
    assert fit.success == (fit.cost < hybrid_start and fit.cost <= 1.5 * fit.smooth_cost)
    assert ("lowered by the polish" in fit.message) or ("NOT lowered" in fit.message)


def test_multistart_is_seeded():
    u = record(300)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    settings = NLPSettings(schedule=(0.03,), starts=2, screening=6, max_nfev=4)
    a = identify_gms_nlp(data, 1.0, 1, np.random.default_rng(7), settings)
    b = identify_gms_nlp(data, 1.0, 1, np.random.default_rng(7), settings)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.cost == b.cost and len(a.starts) == 2 and a.nfev <= 2 * 4 and a.screened == 6


@pytest.mark.parametrize("kwargs, fragment", [
    ({"schedule": (0.01, 0.1)}, "decrease"), ({"schedule": (0.0,)}, "eps"), ({"starts": 0}, "starts"),
    ({"tolerance": 0.5}, "tolerance"), ({"starts": 5, "screening": 3}, "screening"), ({"solver": "bfgs"}, "solver"),
])
def test_bad_settings(kwargs, fragment):
    with pytest.raises(InputError, match=fragment):
        NLPSettings(**kwargs)


def test_bad_problems():
    u = record(200)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v
    data = ExperimentData(np.arange(u.size) * TS, u, v, TS)
    with pytest.raises(InputError, match="mass"):
        identify_gms_nlp(data, 0.0, 1, np.random.default_rng(0))
    with pytest.raises(InputError, match="n_blocks"):
        identify_gms_nlp(data, 1.0, 11, np.random.default_rng(0))
    one_way = ExperimentData(data.t, u, np.abs(v) + 1e-3, TS)
    with pytest.raises(InputError, match="never reverses"):
        identify_gms_nlp(one_way, 1.0, 1, np.random.default_rng(0))
    with pytest.raises(InputError, match="initial"):
        identify_gms_nlp(data, 1.0, 1, np.random.default_rng(0), initial=np.zeros((1, 3)))
