"""Independent continuous-time MR-damper records: the LuGre-type damper (thesis eq. 4.5-4.6) and a Bouc-Wen damper
(eq. 2.38-2.39), integrated by :func:`scipy.integrate.solve_ivp` from the equations.

Nothing here comes from the workbench's models or simulators (only :mod:`workbench.errors`): the records are what a rig
would give, a displacement that moves continuously (a sum of sinusoids, so ``x(t)`` and ``xdot(t)`` are known in closed
form between the samples), a voltage held between the samples (the amplifier's zero-order hold), and the force sampled
at the sample instants. The internal state is integrated in *time* with an adaptive Runge-Kutta method at a relative
tolerance of 1e-10 (DOP853, error-controlled, restarted at every velocity reversal where ``|xdot|`` has a kink), much
finer than any per-sample model of the identifier.

LuGre-type damper (eq. 4.5-4.6)
    ``F = sigma_a z + sigma_0 z v + sigma_1 z' + sigma_2 xdot + sigma_b xdot v``, ``z' = xdot - a_0 |xdot| z``.
Bouc-Wen damper (eq. 2.38-2.39, voltage law 2.44-2.45)
    ``F = c_0(v) xdot + k_0 x + alpha(v) z``, ``z' = -gamma |xdot| z |z|^(n-1) - beta xdot |z|^n + A xdot``,
    ``c_0 = c_0a + c_0b v``, ``alpha = alpha_a + alpha_b v``: a damper the LuGre-type model cannot represent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from workbench.errors import InputError

LUGRE_NAMES = ("sigma_0", "sigma_1", "sigma_2", "sigma_a", "sigma_b", "a_0")


@dataclass(frozen=True)
class Motion:
    """A displacement ``x(t) = sum_i A_i sin(w_i t + p_i)`` (m), known with its derivatives at every instant."""

    amplitudes: np.ndarray
    omegas: np.ndarray
    phases: np.ndarray

    def x(self, t):
        """Displacement (m)."""
        t = np.asarray(t, dtype=float)
        return np.sin(np.multiply.outer(t, self.omegas) + self.phases) @ self.amplitudes

    def xdot(self, t):
        """Velocity (m/s)."""
        t = np.asarray(t, dtype=float)
        return np.cos(np.multiply.outer(t, self.omegas) + self.phases) @ (self.amplitudes * self.omegas)

    def velocity_at(self, time: float) -> float:
        """Velocity at one instant (a float; the integrators' right-hand side)."""
        return float(np.cos(self.omegas * time + self.phases) @ (self.amplitudes * self.omegas))


def random_motion(rng: np.random.Generator, velocity_rms: float, band: tuple[float, float] = (0.3, 4.0),
                  components: int = 12) -> Motion:
    """A sum of ``components`` sinusoids, frequencies uniform in ``band`` (Hz), scaled to ``velocity_rms`` (m/s)."""
    if not (velocity_rms > 0 and math.isfinite(velocity_rms)):
        raise InputError(f"velocity_rms must be a finite positive number (m/s), got {velocity_rms!r}")
    if not 0 < band[0] < band[1]:
        raise InputError(f"band must be 0 < low < high (Hz), got {band!r}")
    omegas = 2 * np.pi * rng.uniform(band[0], band[1], components)
    phases = rng.uniform(0, 2 * np.pi, components)
    weights = rng.uniform(0.5, 1.5, components) / omegas  # roughly flat velocity spectrum
    rms = math.sqrt(0.5 * float(np.sum((weights * omegas) ** 2)))
    return Motion(amplitudes=weights * velocity_rms / rms, omegas=omegas, phases=phases)


def held_levels(rng: np.random.Generator, n: int, h: float, v_max: float, hold: float) -> np.ndarray:
    """Voltage per sample: levels uniform on ``[0, v_max]`` held ``hold`` seconds (V)."""
    per = max(1, round(hold / h))
    return np.repeat(rng.uniform(0.0, v_max, n // per + 1), per)[:n]


@dataclass(frozen=True)
class DamperRecord:
    """Samples ``t`` (s), ``x`` (m), ``xdot`` (m/s, exact), ``v`` (V), ``F`` (N, noise-free) and the state ``z``."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    v: np.ndarray
    F: np.ndarray
    z: np.ndarray

    def noisy(self, rng: np.random.Generator, force_std: float) -> np.ndarray:
        """The force with white Gaussian measurement noise of ``force_std`` (N)."""
        return self.F + force_std * rng.standard_normal(self.F.size)


def velocity_reversals(motion: Motion, t_end: float, h: float) -> np.ndarray:
    """Instants in ``(0, t_end)`` where ``xdot`` changes sign (a grid of ``h / 20``, refined by Brent's method)."""
    grid = np.linspace(0.0, t_end, max(2, int(math.ceil(20 * t_end / h)) + 1))
    u = motion.xdot(grid)
    change = np.flatnonzero(np.sign(u[:-1]) * np.sign(u[1:]) < 0)
    return np.array([brentq(lambda s: float(motion.xdot(s)), grid[k], grid[k + 1], xtol=1e-15, rtol=1e-15)
                     for k in change])


def _integrate(rhs, motion: Motion, t: np.ndarray, h: float, rtol: float) -> np.ndarray:
    """``z`` at ``t`` from ``z(0) = 0``: DOP853 on each interval between velocity reversals, where ``rhs`` is smooth
    (an adaptive step across the kink of ``|xdot|`` could miss it)."""
    edges = np.concatenate([[t[0]], velocity_reversals(motion, t[-1], h), [t[-1]]])
    z = np.empty(t.size)
    state = 0.0
    for start, stop in zip(edges[:-1], edges[1:]):
        inside = (t >= start) & (t < stop) if stop < t[-1] else (t >= start)
        times = np.concatenate([[start], t[inside], [stop]])
        with np.errstate(over="ignore", invalid="ignore"):  # trial steps the solver rejects may overflow
            solution = solve_ivp(rhs, (start, stop), [state], method="DOP853", t_eval=np.unique(times), rtol=rtol,
                                 atol=1e-16, dense_output=True)
        if not solution.success:
            raise RuntimeError(f"reference damper: solve_ivp failed ({solution.message})")
        z[inside] = solution.sol(t[inside])[0]
        state = float(solution.y[0, -1])
    return z


def lugre_record(params: dict, motion: Motion, voltage: np.ndarray, h: float, rtol: float = 1e-10) -> DamperRecord:
    """The LuGre-type damper (eq. 4.5-4.6) driven by ``motion``, ``z(0) = 0``, sampled every ``h`` seconds.

    Parameters
    ----------
    params : dict
        ``sigma_0, sigma_1, sigma_2, sigma_a, sigma_b`` and ``a_0`` (SI units: N/(m V), N s/m, N s/m, N/m,
        N s/(m V), 1/m).
    motion : Motion
        The displacement.
    voltage : ndarray (N,)
        Voltage of each sample, held until the next one (it does not enter ``z``).
    h : float
        Sample time (s).
    """
    missing = [name for name in LUGRE_NAMES if name not in params]
    if missing:
        raise InputError(f"params: missing {', '.join(missing)}")
    s0, s1, s2, sa, sb, a0 = (float(params[name]) for name in LUGRE_NAMES)
    voltage = np.asarray(voltage, dtype=float)
    t = np.arange(voltage.size) * h

    def rhs(time, state):
        u = motion.velocity_at(time)
        return [u - a0 * abs(u) * state[0]]

    z = _integrate(rhs, motion, t, h, rtol)
    xdot = motion.xdot(t)
    z_dot = xdot - a0 * np.abs(xdot) * z
    force = sa * z + s0 * z * voltage + s1 * z_dot + s2 * xdot + sb * xdot * voltage
    return DamperRecord(t=t, x=motion.x(t) - motion.x(0.0), xdot=xdot, v=voltage, F=force, z=z)


def bouc_wen_record(params: dict, motion: Motion, voltage: np.ndarray, h: float, rtol: float = 1e-10) -> DamperRecord:
    """The Bouc-Wen damper (eq. 2.38-2.39, 2.44-2.45) driven by ``motion``, ``z(0) = 0``.

    Parameters
    ----------
    params : dict
        ``c_0a, c_0b, k_0, alpha_a, alpha_b, gamma, beta, A, n`` (SI units).
    motion, voltage, h
        As :func:`lugre_record`.
    """
    c0a, c0b, k0, aa, ab, gamma, beta, big_a, n = (float(params[k]) for k in
                                                    ("c_0a", "c_0b", "k_0", "alpha_a", "alpha_b", "gamma", "beta",
                                                     "A", "n"))
    voltage = np.asarray(voltage, dtype=float)
    t = np.arange(voltage.size) * h

    def rhs(time, state):
        u = motion.velocity_at(time)
        z = state[0]
        return [-gamma * abs(u) * z * abs(z) ** (n - 1) - beta * u * abs(z) ** n + big_a * u]

    z = _integrate(rhs, motion, t, h, rtol)
    xdot = motion.xdot(t)
    x = motion.x(t) - motion.x(0.0)
    force = (c0a + c0b * voltage) * xdot + k0 * x + (aa + ab * voltage) * z
    return DamperRecord(t=t, x=x, xdot=xdot, v=voltage, F=force, z=z)


def random_lugre_damper(rng: np.random.Generator, force_scale: float, velocity_scale: float, v_max: float,
                        a_0_range: tuple[float, float] = (300.0, 5000.0)) -> dict:
    """LuGre-type parameters whose force terms are each 10-100 % of ``force_scale`` (N) at ``velocity_scale`` (m/s).

    ``a_0`` log-uniform in ``a_0_range`` (1/m); ``sigma_a / a_0`` and ``sigma_0 v_max / a_0`` (the hysteresis forces),
    ``sigma_2 V`` and ``sigma_b V v_max`` (viscous) and ``sigma_1 V`` (the pre-yield damping) log-uniform fractions.
    """
    def fraction():
        return float(np.exp(rng.uniform(np.log(0.1), 0.0)))

    a0 = float(np.exp(rng.uniform(*np.log(a_0_range))))
    return {"sigma_0": fraction() * force_scale * a0 / v_max, "sigma_1": fraction() * force_scale / velocity_scale,
            "sigma_2": fraction() * force_scale / velocity_scale,
            "sigma_a": fraction() * force_scale * a0,
            "sigma_b": fraction() * force_scale / (velocity_scale * v_max), "a_0": a0}


def bouc_wen_damper(force_scale: float, velocity_scale: float, v_max: float, yield_travel: float = 2e-3) -> dict:
    """A Bouc-Wen damper (n = 2, gamma = beta) with about ``force_scale`` (N) of hysteretic force at ``v_max``.

    ``z`` saturates at ``sqrt(A / (gamma + beta))``; ``yield_travel`` (m) sets its scale, ``A = 1``.
    """
    z_max = yield_travel
    gamma = 1.0 / (2 * z_max ** 2)
    return {"c_0a": 0.2 * force_scale / velocity_scale, "c_0b": 0.3 * force_scale / (velocity_scale * v_max),
            "k_0": 0.05 * force_scale / 0.02, "alpha_a": 0.3 * force_scale / z_max,
            "alpha_b": 0.5 * force_scale / (z_max * v_max), "gamma": gamma, "beta": gamma, "A": 1.0, "n": 2.0}
