"""Desired trajectories for the friction controllers of thesis 5.5-5.6.3.

The adaptive laws need the desired acceleration (eq. 5.22, 5.48: ``m-hat x_d''``), so every
trajectory here is built from pieces whose second derivative exists and is bounded, and returns
``x_d``, ``x_d'`` and ``x_d''`` in closed form (no numerical differentiation):

* :func:`velocity_steps`: a random-step velocity; each step is a quintic smoothstep of duration
  ``blend`` (``S(s) = 10 s^3 - 15 s^4 + 6 s^5``: ``S, S', S''`` continuous), so the acceleration is
  continuous and bounded by ``1.875 |dv| / blend``;
* :func:`multisine_velocity`: a persistently exciting velocity, a sum of sinusoids with random
  phases scaled to a peak speed (for the convergence runs of Figs 5.11-5.12);
* :func:`position_steps`: a random-step position, each step a quintic smoothstep;
* :func:`position_ramp`: a ramp whose velocity rises with a smoothstep.

The thesis gives none of the signals' amplitudes or durations; the study records what it uses.
:func:`check_trajectory` validates any :class:`Trajectory` (also a user's): finite samples, uniform
time, and consistency of ``x, v, a`` (``v`` the derivative of ``x`` and ``a`` that of ``v``, checked
with the trapezoidal rule) so that a record with a jump (no bounded second derivative) is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError, require_positive

SMOOTHSTEP_PEAK_SLOPE = 1.875
"""``max S'(s)`` of the quintic smoothstep (at ``s = 1/2``)."""
SMOOTHSTEP_PEAK_CURVATURE = 10.0 / math.sqrt(3.0)
"""``max |S''(s)|`` of the quintic smoothstep (at ``s = 1/2 -+ 1/(2 sqrt 3)``), about 5.77."""
CONSISTENCY_TOLERANCE = 1e-3
"""Largest trapezoidal-rule mismatch of ``x`` from ``v`` (and ``v`` from ``a``), relative to the
signal's range, that :func:`check_trajectory` accepts."""


@dataclass(frozen=True)
class Trajectory:
    """A desired trajectory sampled on a uniform grid.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Times (s), uniform step ``dt``.
    x, v, a : ndarray, shape (T,)
        Desired position (m), velocity (m/s) and acceleration (m/s^2).
    kind : str
        ``'velocity steps'``, ``'multisine'``, ``'position steps'``, ``'ramp'`` or ``'custom'``.
    settings : dict
        What the signal was built from (amplitudes, durations, seed-dependent levels).
    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    kind: str = "custom"
    settings: dict | None = None

    @property
    def dt(self) -> float:
        """Sample step (s)."""
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        """``T dt`` (s)."""
        return float(self.t.size * self.dt)


def smoothstep(s):
    """Quintic smoothstep ``S(s) = 10 s^3 - 15 s^4 + 6 s^5`` on ``[0, 1]`` (clipped), with ``S'`` and ``S''``."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    value = s ** 3 * (10 - 15 * s + 6 * s ** 2)
    slope = 30 * s ** 2 * (1 - s) ** 2
    curvature = 60 * s * (1 - s) * (1 - 2 * s)
    return value, slope, curvature


def smoothstep_integral(s):
    """``int_0^s S(r) dr = 2.5 s^4 - 3 s^5 + s^6`` (``s`` clipped to ``[0, 1]``; ``= 1/2`` at 1)."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s ** 4 * (2.5 - 3 * s + s ** 2)


def _grid(duration, dt) -> np.ndarray:
    duration = require_positive("duration", duration, "s")
    dt = require_positive("dt", dt, "s")
    n = int(round(duration / dt))
    if n < 2:
        raise InputError(f"duration: {duration} s at dt = {dt} s gives {n} sample(s), need at least 2")
    return np.arange(n) * dt


def _check_blend(blend: float, hold: float) -> float:
    blend = require_positive("blend", blend, "s")  # a zero blend is a jump: no bounded second derivative
    if blend > hold:
        raise InputError(f"blend: the smooth transition ({blend} s) must not be longer than the hold time "
                         f"({hold} s)")
    return blend


def _piecewise_smooth(t, levels, hold, blend):
    """Levels held ``hold`` s each, joined by smoothsteps of ``blend`` s at ``hold, 2 hold, ...``.

    Returns ``value, slope, curvature, integral`` of the resulting C2 signal (integral from 0).
    """
    levels = np.asarray(levels, dtype=float)
    value = np.full(t.size, levels[0])
    slope = np.zeros(t.size)
    curvature = np.zeros(t.size)
    integral = levels[0] * t
    for j in range(1, levels.size):
        start = j * hold
        jump = levels[j] - levels[j - 1]
        s = (t - start) / blend
        S, dS, ddS = smoothstep(s)
        value += jump * S
        slope += jump * dS / blend
        curvature += jump * ddS / blend ** 2
        # int_start^t S((r - start)/blend) dr: the blend part plus the full level after it
        after = np.maximum(t - start - blend, 0.0)
        integral += jump * (blend * smoothstep_integral(s) + after)
    return value, slope, curvature, integral


def velocity_steps(rng: np.random.Generator, duration: float, dt: float, v_max: float = 4e-3,
                   v_min: float = 5e-4, hold: float = 1.0, blend: float = 0.05) -> Trajectory:
    """A random-step velocity (Fig 5.13's "random step velocity"), smooth enough for ``x_d''``.

    Parameters
    ----------
    rng : numpy.random.Generator
        Draws the levels: ``|v|`` uniform in ``[v_min, v_max]``, random sign.
    duration, dt : float
        Length and sample step (s).
    v_max, v_min : float
        Range of the level speeds (m/s), ``0 < v_min < v_max``.
    hold : float
        Time per level (s).
    blend : float
        Duration of each smooth transition (s), ``0 < blend <= hold``; the acceleration is bounded by
        ``1.875 |dv| / blend``.

    Returns
    -------
    Trajectory
        Starts at rest; ``x`` is the exact integral of ``v``.
    """
    t = _grid(duration, dt)
    hold = require_positive("hold", hold, "s")
    blend = _check_blend(blend, hold)
    v_max = require_positive("v_max", v_max, "m/s")
    v_min = require_positive("v_min", v_min, "m/s")
    if v_min >= v_max:
        raise InputError(f"v_min must be below v_max, got v_min = {v_min}, v_max = {v_max}")
    count = int(math.ceil(t[-1] / hold)) + 1
    speeds = rng.uniform(v_min, v_max, count)
    signs = rng.choice([-1.0, 1.0], count)
    levels = np.concatenate([[0.0], speeds * signs])[:count]
    v, a, _, x = _piecewise_smooth(t, levels, hold, blend)
    return Trajectory(t, x, v, a, "velocity steps",
                      {"v_max": v_max, "v_min": v_min, "hold": hold, "blend": blend, "levels": levels.tolist()})


def multisine_velocity(rng: np.random.Generator, duration: float, dt: float, v_peak: float = 4.5e-3,
                       frequencies: tuple[float, ...] = (0.25, 0.6, 1.1, 1.7), ramp: float = 0.5) -> Trajectory:
    """A persistently exciting velocity: a sum of sinusoids with random phases, peak ``v_peak``.

    ``v(t) = w(t) sum_i c sin(2 pi f_i t + phi_i)`` with ``c`` such that ``max |v| = v_peak`` and a
    smoothstep fade-in ``w`` over ``ramp`` s (so the trajectory starts at rest). Every speed in
    ``[0, v_peak]`` is crossed in both directions, the velocity reverses often (sticking phases) and
    the acceleration is rich (mass estimate): the regressors of eq. 5.23 are persistently exciting.

    Parameters
    ----------
    rng : numpy.random.Generator
        Draws the phases.
    duration, dt : float
        Length and sample step (s).
    v_peak : float
        Largest speed (m/s).
    frequencies : tuple of float
        Frequencies (Hz), each > 0.
    ramp : float
        Fade-in time (s), > 0.

    Returns
    -------
    Trajectory
    """
    t = _grid(duration, dt)
    v_peak = require_positive("v_peak", v_peak, "m/s")
    ramp = require_positive("ramp", ramp, "s")
    freqs = np.array([require_positive(f"frequencies[{i}]", f, "Hz") for i, f in enumerate(frequencies)])
    if freqs.size == 0:
        raise InputError("frequencies: need at least one frequency")
    phases = rng.uniform(0.0, 2 * np.pi, freqs.size)
    w = 2 * np.pi * freqs
    base = np.sin(np.outer(t, w) + phases).sum(axis=1)
    fade, dfade, _ = smoothstep(t / ramp)
    dfade = dfade / ramp
    base_d = (np.cos(np.outer(t, w) + phases) * w).sum(axis=1)
    scale = v_peak / np.max(np.abs(fade * base))
    v = scale * fade * base
    a = scale * (dfade * base + fade * base_d)
    # x = int v: in closed form after the fade-in; during it by the trapezoidal rule on a 16x finer grid
    fine = 16
    tf = np.linspace(0.0, ramp, int(math.ceil(ramp / dt)) * fine + 1)
    vf = scale * smoothstep(tf / ramp)[0] * np.sin(np.outer(tf, w) + phases).sum(axis=1)
    xf = np.concatenate([[0.0], np.cumsum((vf[1:] + vf[:-1]) * np.diff(tf) / 2)])
    after = scale * ((np.cos(w * ramp + phases) - np.cos(np.outer(t, w) + phases)) / w).sum(axis=1)
    x = np.where(t <= ramp, np.interp(t, tf, xf), xf[-1] + after)
    return Trajectory(t, x, v, a, "multisine",
                      {"v_peak": v_peak, "frequencies": freqs.tolist(), "phases": phases.tolist(), "ramp": ramp})


def position_steps(rng: np.random.Generator, duration: float, dt: float, x_max: float = 2e-3,
                   hold: float = 1.0, blend: float = 0.4) -> Trajectory:
    """A random-step position (Fig 5.15), each step a quintic smoothstep of ``blend`` s.

    Parameters
    ----------
    rng : numpy.random.Generator
        Draws the levels, uniform in ``[-x_max, x_max]``.
    duration, dt : float
        Length and sample step (s).
    x_max : float
        Largest position (m).
    hold, blend : float
        Time per level and transition time (s), ``0 < blend <= hold``; the peak velocity is
        ``1.875 |dx| / blend`` and the peak acceleration ``5.77 |dx| / blend^2``.

    Returns
    -------
    Trajectory
        Starts at rest at 0.
    """
    t = _grid(duration, dt)
    hold = require_positive("hold", hold, "s")
    blend = _check_blend(blend, hold)
    x_max = require_positive("x_max", x_max, "m")
    count = int(math.ceil(t[-1] / hold)) + 1
    levels = np.concatenate([[0.0], rng.uniform(-x_max, x_max, count)])[:count]
    x, v, a, _ = _piecewise_smooth(t, levels, hold, blend)
    return Trajectory(t, x, v, a, "position steps",
                      {"x_max": x_max, "hold": hold, "blend": blend, "levels": levels.tolist()})


def position_ramp(duration: float, dt: float, speed: float = 1e-3, start: float = 0.2,
                  blend: float = 0.2) -> Trajectory:
    """A position ramp (Fig 5.16): at rest until ``start``, then ``x_d' = speed`` reached by a smoothstep.

    Parameters
    ----------
    duration, dt : float
        Length and sample step (s).
    speed : float
        Ramp slope (m/s); nonzero, either sign.
    start : float
        Time the ramp starts (s), >= 0.
    blend : float
        Time of the velocity's smooth rise (s), > 0.

    Returns
    -------
    Trajectory
    """
    t = _grid(duration, dt)
    try:
        speed = float(speed)
    except (TypeError, ValueError):
        raise InputError(f"speed: expected a number, got {speed!r}") from None
    if not (math.isfinite(speed) and speed != 0):
        raise InputError(f"speed must be a finite nonzero number of m/s, got {speed!r}")
    if not (math.isfinite(start) and start >= 0):
        raise InputError(f"start must be a finite number >= 0 s, got {start!r}")
    blend = require_positive("blend", blend, "s")
    s = (t - start) / blend
    S, dS, _ = smoothstep(s)
    v = speed * S
    a = speed * dS / blend
    x = speed * (blend * smoothstep_integral(s) + np.maximum(t - start - blend, 0.0))
    return Trajectory(t, x, v, a, "ramp", {"speed": speed, "start": start, "blend": blend})


def check_trajectory(trajectory: Trajectory, max_acceleration: float | None = None) -> Trajectory:
    """Validate a trajectory for the controllers of 5.5 (``x_d''`` must exist and be bounded).

    Parameters
    ----------
    trajectory : Trajectory
        The desired trajectory.
    max_acceleration : float, optional
        Largest accepted ``|x_d''|`` (m/s^2).

    Returns
    -------
    Trajectory
        The same object.

    Raises
    ------
    InputError
        Naming the field: not a :class:`Trajectory`, shapes, NaN or inf, non-uniform time, ``v`` not
        the derivative of ``x`` or ``a`` not that of ``v`` (a jump: no bounded second derivative),
        or ``|a|`` above ``max_acceleration``.
    """
    if not isinstance(trajectory, Trajectory):
        raise InputError(f"trajectory: expected a Trajectory, got {type(trajectory).__name__}")
    arrays = {}
    for name in ("t", "x", "v", "a"):
        values = np.asarray(getattr(trajectory, name), dtype=float)
        if values.ndim != 1 or values.size < 2:
            raise InputError(f"trajectory.{name}: expected a 1-D array with at least 2 samples, got shape "
                             f"{values.shape}")
        if not np.all(np.isfinite(values)):
            raise InputError(f"trajectory.{name}: contains NaN or inf")
        arrays[name] = values
    sizes = {name: values.size for name, values in arrays.items()}
    if len(set(sizes.values())) != 1:
        raise InputError(f"trajectory: t, x, v, a must have the same length, got {sizes}")
    dt = np.diff(arrays["t"])
    if not (dt[0] > 0 and np.allclose(dt, dt[0], rtol=1e-6, atol=0)):
        raise InputError("trajectory.t: must be strictly increasing with a uniform step")
    for name, integrand, integral in (("v", arrays["v"], arrays["x"]), ("a", arrays["a"], arrays["v"])):
        predicted = integral[0] + np.concatenate([[0.0], np.cumsum((integrand[1:] + integrand[:-1]) * dt / 2)])
        span = max(float(np.ptp(integral)), float(np.max(np.abs(integral))), 1e-300)
        mismatch = float(np.max(np.abs(predicted - integral))) / span
        if mismatch > CONSISTENCY_TOLERANCE:
            what = "x_d' (v)" if name == "v" else "x_d'' (a)"
            raise InputError(
                f"trajectory.{name}: {what} is not the derivative of the previous signal (mismatch "
                f"{mismatch:.2g} of its range): the trajectory jumps or its second derivative is not bounded; "
                f"use a smooth trajectory (e.g. workbench.trajectories.velocity_steps with blend > 0)")
    if max_acceleration is not None:
        bound = require_positive("max_acceleration", max_acceleration, "m/s^2")
        peak = float(np.max(np.abs(arrays["a"])))
        if peak > bound:
            raise InputError(f"trajectory.a: |x_d''| reaches {peak:.3g} m/s^2, above max_acceleration = {bound:g}")
    return trajectory
