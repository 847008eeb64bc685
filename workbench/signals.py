"""Excitation and reference signals, all drawn from an explicit ``numpy.random.Generator``."""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError, require_positive


def n_samples_for(duration: float, Ts: float) -> int:
    """Number of samples of a ``duration``-second record sampled every ``Ts`` seconds."""
    duration = require_positive("duration", duration, "s")
    Ts = require_positive("Ts", Ts, "s")
    return int(round(duration / Ts))


def gaussian_plus_steps(
    rng: np.random.Generator,
    duration: float,
    Ts: float,
    noise_std: float,
    step_amplitude: float,
    hold_time: float,
) -> np.ndarray:
    """Random Gaussian noise on top of random steady-state levels (thesis 3.5, Fig. 3.7).

    The levels are uniform in ``[-step_amplitude, step_amplitude]`` and held for ``hold_time``
    seconds each, so the plant reaches steady state and the record is informative about the
    total damping ``C1 + C2``; the white Gaussian part (held over each sample) excites the
    resonance and antiresonance.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    duration : float
        Record length (s).
    Ts : float
        Sampling interval (s).
    noise_std : float
        Standard deviation of the Gaussian part (input units).
    step_amplitude : float
        Bound of the steady-state levels (input units).
    hold_time : float
        Duration of each level (s).

    Returns
    -------
    ndarray, shape (N,)
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng: expected a numpy.random.Generator (seed it from --seed)")
    n = n_samples_for(duration, Ts)
    hold = max(1, int(round(require_positive("hold_time", hold_time, "s") / Ts)))
    if noise_std < 0 or step_amplitude < 0:
        raise InputError("noise_std and step_amplitude must be >= 0")
    levels = rng.uniform(-step_amplitude, step_amplitude, size=-(-n // hold))
    return np.repeat(levels, hold)[:n] + noise_std * rng.standard_normal(n)
