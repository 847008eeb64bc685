"""Particle swarm: known optima, bit-for-bit reproducibility with a seed, bounds, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from identification.pso import PSOSettings, inertia_weights, pso
from workbench.errors import InputError


def sphere(x):
    return np.sum((x - 0.3) ** 2, axis=1)


def rosenbrock(x):
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1 - x[:, :-1]) ** 2, axis=1)


def rastrigin(x):
    return 10 * x.shape[1] + np.sum(x**2 - 10 * np.cos(2 * np.pi * x), axis=1)


def test_finds_the_minimum_of_a_shifted_sphere():
    result = pso(sphere, -np.ones(4), np.ones(4), np.random.default_rng(0))
    np.testing.assert_allclose(result.x, 0.3, atol=1e-3)
    assert result.fun < 1e-5
    assert result.nfev == 50 * 51


def test_finds_the_rosenbrock_valley_minimum_with_a_larger_budget():
    result = pso(rosenbrock, -2 * np.ones(2), 2 * np.ones(2), np.random.default_rng(1),
                 PSOSettings(particles=40, iterations=300))
    np.testing.assert_allclose(result.x, [1.0, 1.0], atol=2e-2)


def test_escapes_local_minima_of_rastrigin_in_two_dimensions():
    """Rastrigin has a local minimum at every integer point; the swarm reaches the global one at 0."""
    result = pso(rastrigin, -5.12 * np.ones(2), 5.12 * np.ones(2), np.random.default_rng(2),
                 PSOSettings(particles=60, iterations=200))
    assert result.fun < 1e-3


def test_same_seed_is_bit_for_bit_identical_and_another_seed_is_not():
    a = pso(rosenbrock, -2 * np.ones(3), 2 * np.ones(3), np.random.default_rng(7))
    b = pso(rosenbrock, -2 * np.ones(3), 2 * np.ones(3), np.random.default_rng(7))
    c = pso(rosenbrock, -2 * np.ones(3), 2 * np.ones(3), np.random.default_rng(8))
    assert np.array_equal(a.x, b.x) and np.array_equal(a.history, b.history)
    assert not np.array_equal(a.x, c.x)


def test_best_cost_never_increases_and_particles_stay_in_bounds():
    lower, upper = np.array([0.5, -1.0]), np.array([2.0, 1.0])
    result = pso(sphere, lower, upper, np.random.default_rng(3))
    assert np.all(np.diff(result.history) <= 0)
    assert np.all(result.positions >= lower) and np.all(result.positions <= upper)
    np.testing.assert_allclose(result.x, [0.5, 0.3], atol=1e-3)  # the optimum on the active bound


def test_non_finite_costs_are_treated_as_worst():
    def objective(x):
        cost = sphere(x)
        cost[x[:, 0] < 0] = np.nan
        return cost

    result = pso(objective, -np.ones(2), np.ones(2), np.random.default_rng(4))
    assert np.isfinite(result.fun) and result.x[0] >= 0


@pytest.mark.parametrize("kwargs, fragment", [
    ({"particles": 0}, "particles"), ({"iterations": 1.5}, "iterations"),
    ({"w_min": 0.9, "w_max": 0.4}, "w_min"), ({"c1": -1}, "c1"), ({"c2": float("nan")}, "c2"),
    ({"particles": 50.0}, "particles"),
])
def test_bad_settings_name_the_field(kwargs, fragment):
    with pytest.raises(InputError, match=fragment):
        PSOSettings(**kwargs)


def test_inertia_falls_linearly_from_w_max_to_w_min():
    """Eq. 5.12: w = w_max - (w_max - w_min) r / r_max, here over the iterations actually run."""
    w = inertia_weights(PSOSettings(iterations=5, w_max=0.9, w_min=0.4))
    np.testing.assert_allclose(w, [0.9, 0.775, 0.65, 0.525, 0.4], rtol=1e-15)


def test_bad_bounds_and_rng():
    with pytest.raises(InputError, match="lower must be below upper"):
        pso(sphere, [0.0, 1.0], [1.0, 0.5], np.random.default_rng(0))
    with pytest.raises(InputError, match="rng"):
        pso(sphere, [0.0], [1.0], 42)
