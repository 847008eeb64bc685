"""Particle swarm optimisation (thesis 5.3, eq. 5.11-5.13) with the whole swarm evaluated at once.

The objective takes every particle in one call, ``(n_particles, dim) -> (n_particles,)``, so a
simulation-based cost (the GMS identification of 5.6.1) is one compiled CasADi ``map`` over the
swarm instead of a Python loop. All randomness comes from the ``numpy.random.Generator`` passed in.

Update (eq. 5.11-5.13): ``q <- w q + c1 r1 (p_best - p) + c2 r2 (g_best - p)``, ``p <- p + q``, with the
inertia ``w`` falling linearly from ``w_max`` to ``w_min`` over ``r_max`` iterations (eq. 5.12).
Bounds: a particle that leaves the box is put back on the violated bound and the offending velocity
component is zeroed ("absorbing walls"); velocities are limited to ``velocity_limit`` times the box
width per iteration, a common guard the thesis does not specify (set it to ``inf`` to disable).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from workbench.errors import InputError


@dataclass(frozen=True)
class PSOSettings:
    """Swarm settings; the defaults are the thesis' (eq. 5.72, 5.6.1).

    Attributes
    ----------
    particles : int
        Swarm size ``I`` (thesis: 50).
    iterations : int
        ``r_max`` (thesis: 50).
    w_max, w_min : float
        Initial and final inertia weight (thesis: 0.9, 0.4).
    c1, c2 : float
        Cognitive and social constants (thesis: 1, 1).
    velocity_limit : float
        Largest velocity component as a fraction of the box width.
    """

    particles: int = 50
    iterations: int = 50
    w_max: float = 0.9
    w_min: float = 0.4
    c1: float = 1.0
    c2: float = 1.0
    velocity_limit: float = 0.5

    def __post_init__(self):
        for name in ("particles", "iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"{name} must be a positive integer, got {value!r}")
        for name in ("w_max", "w_min", "c1", "c2", "velocity_limit"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or math.isnan(value):
                raise InputError(f"{name} must be a number, got {value!r}")
            if name != "velocity_limit" and not math.isfinite(value):  # velocity_limit = inf disables the limit
                raise InputError(f"{name} must be finite, got {value!r}")
        if not (0 <= self.w_min <= self.w_max):
            raise InputError(f"w_min and w_max must satisfy 0 <= w_min <= w_max, got {self.w_min}, {self.w_max}")
        if self.c1 < 0 or self.c2 < 0:
            raise InputError(f"c1 and c2 must be >= 0, got {self.c1}, {self.c2}")
        if not self.velocity_limit > 0:
            raise InputError(f"velocity_limit must be > 0, got {self.velocity_limit!r}")


@dataclass
class PSOResult:
    """Outcome of :func:`pso`.

    Attributes
    ----------
    x : ndarray
        Best position found (``g_best``).
    fun : float
        Its cost.
    history : ndarray
        Best cost after each iteration (``iterations + 1`` values, the first after initialisation).
    nfev : int
        Particle evaluations.
    positions : ndarray
        Final swarm positions, ``(particles, dim)``.
    """

    x: np.ndarray
    fun: float
    history: np.ndarray
    nfev: int
    positions: np.ndarray = field(repr=False)


def inertia_weights(settings: PSOSettings) -> np.ndarray:
    """The inertia ``w`` of each iteration, eq. 5.12: linear from ``w_max`` at the first to ``w_min`` at the last."""
    return np.linspace(settings.w_max, settings.w_min, settings.iterations)


def pso(objective: Callable[[np.ndarray], np.ndarray], lower, upper, rng: np.random.Generator,
        settings: PSOSettings | None = None, initial: np.ndarray | None = None, progress=None) -> PSOResult:
    """Minimise ``objective`` over the box ``[lower, upper]`` with a particle swarm (eq. 5.11-5.13).

    Parameters
    ----------
    objective : callable
        ``(n_particles, dim) -> (n_particles,)``; non-finite costs count as infinitely bad.
    lower, upper : array_like
        Bounds of the box, ``lower < upper`` component-wise.
    rng : numpy.random.Generator
        Source of every random number (initial swarm and the ``r1, r2`` of eq. 5.11).
    settings : PSOSettings, optional
        The thesis' settings by default.
    initial : ndarray, optional
        Initial positions (``(particles, dim)``); uniform in the box by default.
    progress : callable, optional
        ``progress(iteration, best_cost)`` after each iteration.

    Returns
    -------
    PSOResult
    """
    settings = settings or PSOSettings()
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng: expected a numpy.random.Generator (seed it from --seed)")
    lower = np.asarray(lower, dtype=float).ravel()
    upper = np.asarray(upper, dtype=float).ravel()
    if lower.shape != upper.shape:
        raise InputError(f"bounds: lower has {lower.size} entries, upper {upper.size}")
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise InputError("bounds must be finite")
    bad = np.flatnonzero(~(lower < upper))
    if bad.size:
        raise InputError(f"bounds: lower must be below upper, not at index {int(bad[0])} "
                         f"({lower[bad[0]]} >= {upper[bad[0]]})")
    n, dim = settings.particles, lower.size
    width = upper - lower
    if initial is None:
        position = lower + rng.random((n, dim)) * width
    else:
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (n, dim):
            raise InputError(f"initial: expected positions of shape ({n}, {dim}), got {initial.shape}")
        position = np.clip(initial, lower, upper)
    velocity = np.zeros((n, dim))

    def evaluate(x):
        cost = np.asarray(objective(x), dtype=float).ravel()
        if cost.size != n:
            raise InputError(f"objective returned {cost.size} costs for {n} particles")
        return np.where(np.isfinite(cost), cost, np.inf)

    cost = evaluate(position)
    best_position, best_cost = position.copy(), cost.copy()
    g = int(np.argmin(best_cost))
    history = [best_cost[g]]
    v_max = settings.velocity_limit * width
    weights = inertia_weights(settings)
    for r in range(settings.iterations):
        w = weights[r]
        r1, r2 = rng.random((n, dim)), rng.random((n, dim))
        velocity = (w * velocity + settings.c1 * r1 * (best_position - position)
                    + settings.c2 * r2 * (best_position[g] - position))  # eq. 5.11
        velocity = np.clip(velocity, -v_max, v_max)
        position = position + velocity  # eq. 5.13
        outside = (position < lower) | (position > upper)
        position = np.clip(position, lower, upper)
        velocity[outside] = 0.0
        cost = evaluate(position)
        improved = cost < best_cost
        best_position[improved], best_cost[improved] = position[improved], cost[improved]
        g = int(np.argmin(best_cost))
        history.append(best_cost[g])
        if progress:
            progress(r, best_cost[g])
    return PSOResult(x=best_position[g].copy(), fun=float(best_cost[g]), history=np.array(history),
                     nfev=n * (settings.iterations + 1), positions=position)
