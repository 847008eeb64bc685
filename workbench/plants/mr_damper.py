"""Magnetorheological (MR) damper models: LuGre-type (thesis eq. 4.5-4.11), Bingham (2.37), Bouc-Wen
(2.38-2.39) and modified Bouc-Wen with voltage dynamics (2.40-2.47).

Every damper is a *discrete-time* map at the suspension's sample time ``h`` (1 ms by default)::

    (state, xdot, voltage) -> (state_next, force)

driven by the relative velocity ``xdot = zs_dot - zu_dot`` held over the sample (zero-order hold) and the
commanded voltage, which every damper saturates to ``[0, v_max]`` inside. ``force`` is the damper force
at the start of the sample (it resists extension: ``force`` has the sign of ``xdot`` for a pure damper;
the force on the sprung mass is ``-force``). The step functions are written with CasADi operations only,
so they take floats/numpy values and CasADi SX/MX alike (no Python ``if`` on a value).

LuGre-type damper (eq. 4.5-4.6)
    ``F = sigma_a z + sigma_0 z v + sigma_1 z' + sigma_2 xdot + sigma_b xdot v``,
    ``z' = xdot - a_0 |xdot| z``. Substituting gives the regressor form (4.7)
    ``F = theta_f^T phi_f + theta_g^T phi_g v`` with ``theta_f = [sigma_a, sigma_1 a_0, sigma_1 + sigma_2]``,
    ``phi_f = [z, -|xdot| z, xdot]`` (4.8-4.9), ``theta_g = [sigma_0, sigma_b]``, ``phi_g = [z, xdot]``
    (4.10-4.11). The unit of ``a_0`` is 1/m (``a_0 |xdot| z`` is a velocity; errata item 11);
    the simulation value 190 is used.

    *Step.* For a velocity held over the sample, 4.6 is linear in ``z`` with constant coefficients, so it
    is integrated exactly: ``z+ = z e^{-a_0 |xdot| h} + xdot h phi_1(a_0 |xdot| h)``,
    ``phi_1(s) = (1 - e^{-s}) / s``. Unlike explicit Euler (stable only for ``a_0 |xdot| h < 2``, i.e.
    ``|xdot| < 10.5`` m/s at ``a_0 = 190`` but ``< 0.7`` m/s at the experimental ``a_0 = 2.85e3`` of
    Table 4.3) it is stable for every ``h`` and keeps ``|z| <= 1 / a_0``.

Bingham (eq. 2.37)
    ``F = F_C sgn(xdot) + c_0 xdot + F_0``, stateless; the voltage enters as in 2.44-2.45:
    ``F_C = F_Ca + F_Cb v``, ``c_0 = c_0a + c_0b v``.

Bouc-Wen (eq. 2.38-2.39) and modified Bouc-Wen (eq. 2.40-2.47)
    States ``[x, z]`` and ``[x, y, z, u]`` (``x`` the damper displacement integrated from ``xdot``, 0 at
    the start). The thesis gives no numbers; the defaults are Spencer et al.'s identified set for the
    modified model (thesis ref. [49]: c0a 21.0 N s/cm, c0b 3.50 N s/(cm V), k0 46.9 N/cm, c1a 283 N s/cm,
    c1b 2.95 N s/(cm V), k1 5.00 N/cm, alpha_a 140 N/cm, alpha_b 695 N/(cm V), gamma = beta = 363 cm^-2,
    A = 301, n = 2, eta = 190 1/s), in SI units, with the accumulator offset ``x0 = 0`` so the damper
    exerts no static force on the suspension (Spencer's 14.3 cm can be passed as an override). The plain
    Bouc-Wen model uses the same ``c_0(u)``, ``k_0``, ``alpha(u)`` and evolution parameters, with
    ``u = v`` (no voltage lag). The evolution equation is stiff (rate ``n gamma |xdot| |z|^{n-1}``,
    about 2.3e3 1/s at 0.1 m/s), so each sample is split into ``substeps`` classical RK4 steps
    (default 10, ``h/10 = 0.1`` ms: rate x step ~ 0.23, well inside RK4's stability region).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import lru_cache
from typing import ClassVar

import casadi as ca
import numpy as np

from workbench.compile import compiled, evaluate
from workbench.errors import InputError, require_nonnegative, require_positive

SYMBOLIC = (ca.SX, ca.MX)


def _require_finite(name: str, value) -> float:
    """Return ``float(value)`` or raise :class:`InputError` if it is not a finite number (of either sign)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(f"{name} must be finite, got {value!r}")
    return number


def _numeric(value):
    """A float for a numeric CasADi result (``if_else`` turns floats into DM); symbols unchanged."""
    if isinstance(value, SYMBOLIC):
        return value
    if isinstance(value, ca.DM):
        return float(value) if value.numel() == 1 else value.full()
    return float(value) if np.ndim(value) == 0 else np.asarray(value, dtype=float)


def _is_symbolic(*values) -> bool:
    return any(isinstance(v, SYMBOLIC) for v in values)


def empty_state(*like):
    """An empty state vector of the kind of ``like``: ``MX(0, 1)``, ``SX(0, 1)`` or a numpy array."""
    if any(isinstance(v, ca.MX) for v in like):
        return ca.MX(0, 1)
    if any(isinstance(v, ca.SX) for v in like):
        return ca.SX(0, 1)
    return np.zeros(0)


def _pack(values: list, like) -> object:
    """A state vector: ``ca.vertcat`` when anything is symbolic, else a float numpy array."""
    if not values:
        return empty_state(like)
    if _is_symbolic(like, *values):
        return ca.vertcat(*values)
    return np.array([float(_numeric(v)) for v in values], dtype=float)


def _entries(state, n: int) -> list:
    """The ``n`` entries of a state vector (numpy, list or CasADi column)."""
    if isinstance(state, SYMBOLIC):
        if state.numel() != n:
            raise InputError(f"state: expected {n} entries, got {state.numel()}")
        return [state[i] for i in range(n)]
    values = np.asarray(state, dtype=float).reshape(-1)
    if values.size != n:
        raise InputError(f"state: expected {n} entries, got {values.size}")
    return [float(v) for v in values]


def saturate_voltage(voltage, v_max):
    """Voltage clipped to ``[0, v_max]`` (eq. 4.30 / 4.43): the MR damper is semi-active."""
    return _numeric(ca.fmin(ca.fmax(voltage, 0.0), v_max))


def phi_1(s):
    """``(1 - exp(-s)) / s`` for ``s >= 0`` (1 at ``s = 0``), safe for symbolic ``s``."""
    safe = ca.fmax(s, 1e-8)
    return ca.if_else(s > 1e-8, -ca.expm1(-safe) / safe, 1.0 - 0.5 * s)


# --------------------------------------------------------------------------------------------- LuGre-type
PARAMETER_NAMES = ("sigma_0", "sigma_1", "sigma_2", "sigma_a", "sigma_b", "a_0")
PARAMETER_UNITS = ("N/(m V)", "N s/m", "N s/m", "N/m", "N s/(m V)", "1/m")


@dataclass(frozen=True)
class LuGreDamperParameters:
    """Parameters of the LuGre-type MR damper (eq. 4.5-4.6); defaults are the thesis' simulation set (4.5).

    Attributes
    ----------
    sigma_0 : float
        Stiffness of ``z`` per volt, N/(m V), >= 0.
    sigma_1 : float
        Damping coefficient of ``z'``, N s/m, >= 0.
    sigma_2 : float
        Viscous damping coefficient, N s/m, >= 0.
    sigma_a : float
        Stiffness of ``z``, N/m, >= 0.
    sigma_b : float
        Viscous damping coefficient per volt, N s/(m V), >= 0.
    a_0 : float
        Rate constant of ``z`` (eq. 4.6), 1/m, > 0 (``|z| -> 1/a_0`` in steady motion).
    v_max : float
        Largest admissible voltage, V, > 0.
    """

    sigma_0: float = 4.0e4
    sigma_1: float = 2.0e2
    sigma_2: float = 1.0e2
    sigma_a: float = 1.5e4
    sigma_b: float = 2.5e3
    a_0: float = 1.9e2
    v_max: float = 2.5

    def __post_init__(self):
        for name, unit in zip(PARAMETER_NAMES, PARAMETER_UNITS):
            check = require_positive if name == "a_0" else require_nonnegative
            object.__setattr__(self, name, check(name, getattr(self, name), unit))
        object.__setattr__(self, "v_max", require_positive("v_max", self.v_max, "V"))

    @staticmethod
    def names() -> tuple[str, ...]:
        """Names in :meth:`vector` order."""
        return PARAMETER_NAMES

    def vector(self) -> np.ndarray:
        """``[sigma_0, sigma_1, sigma_2, sigma_a, sigma_b, a_0]`` (without ``v_max``)."""
        return np.array([getattr(self, name) for name in PARAMETER_NAMES])

    @classmethod
    def from_vector(cls, vector, v_max: float = 2.5) -> LuGreDamperParameters:
        """Inverse of :meth:`vector`."""
        values = np.asarray(vector, dtype=float).ravel()
        if values.size != 6:
            raise InputError(f"vector: expected 6 values {list(PARAMETER_NAMES)}, got {values.size}")
        return cls(*values, v_max=v_max)

    def theta_f(self) -> np.ndarray:
        """``[sigma_a, sigma_1 a_0, sigma_1 + sigma_2]`` (eq. 4.8)."""
        return np.array([self.sigma_a, self.sigma_1 * self.a_0, self.sigma_1 + self.sigma_2])

    def theta_g(self) -> np.ndarray:
        """``[sigma_0, sigma_b]`` (eq. 4.10)."""
        return np.array([self.sigma_0, self.sigma_b])

    def theta_m(self) -> np.ndarray:
        """``theta_M = [sigma_a, sigma_0, sigma_1 a_0, sigma_1 + sigma_2, sigma_b]``, the order of
        ``phi_M = [z, z v, -|xdot| z, xdot, xdot v]`` (eq. 4.73-4.74)."""
        return np.array([self.sigma_a, self.sigma_0, self.sigma_1 * self.a_0, self.sigma_1 + self.sigma_2,
                         self.sigma_b])


THESIS_DAMPER = LuGreDamperParameters()
"""The thesis' simulation damper (section 4.5), ``a_0 = 190`` 1/m (errata item 11)."""

TABLE_4_3 = {"sigma_0": 3.95e4, "sigma_1": 0.131, "sigma_2": 92.5, "sigma_a": 1.51e4, "sigma_b": 24.9,
             "a_0": 2.85e3}
"""Table 4.3's batch LS estimates from the thesis' experiment (RD-1097-01 damper): for comparison only."""

TABLE_4_3_INITIAL = {"sigma_0": 2.90e4, "sigma_1": None, "sigma_2": 8.00, "sigma_a": 3.50e3, "sigma_b": 5.00,
                     "a_0": 2.00e4}
"""Table 4.3's initial values of the recursive identification (``sigma_1``: none given)."""


def _lugre_vector(params):
    """``(p6, v_max)`` from a parameter dataclass or a 6-/7-vector ``[..., a_0(, v_max)]``."""
    if isinstance(params, LuGreDamperParameters):
        return list(params.vector()), params.v_max
    if isinstance(params, SYMBOLIC):
        n = params.numel()
        entries = [params[i] for i in range(n)]
    else:
        entries = [float(v) for v in np.asarray(params, dtype=float).ravel()]
        n = len(entries)
    if n not in (6, 7):
        raise InputError(f"params: expected 6 or 7 values {list(PARAMETER_NAMES)} (+ v_max), got {n}")
    return entries[:6], (entries[6] if n == 7 else None)


def lugre_damper_regressors(z, xdot):
    """``(phi_f, phi_g)`` of eq. 4.9 and 4.11 as lists: ``[z, -|xdot| z, xdot]`` and ``[z, xdot]``."""
    return [z, -ca.fabs(xdot) * z, xdot], [z, xdot]


def lugre_z_next(z, xdot, a_0, h, drive=None):
    """Exact zero-order-hold step of ``z' = drive - a_0 |xdot| z`` over ``h`` (eq. 4.6; ``drive = xdot``).

    ``drive`` other than ``xdot`` serves the observer of eq. 4.24 / 4.75 (``drive = xdot - L eps``).
    """
    drive = xdot if drive is None else drive
    s = a_0 * ca.fabs(xdot) * h
    return z * ca.exp(-s) + drive * h * phi_1(s)


def lugre_damper_force_unsaturated(z, xdot, voltage, p6):
    """Eq. 4.5 with ``z'`` from 4.6, for a voltage already in range and ``p6 = [sigma_0..a_0]``."""
    sigma_0, sigma_1, sigma_2, sigma_a, sigma_b, a_0 = p6
    z_dot = xdot - a_0 * ca.fabs(xdot) * z
    return sigma_a * z + sigma_0 * z * voltage + sigma_1 * z_dot + sigma_2 * xdot + sigma_b * xdot * voltage


def lugre_damper_step(z, xdot, voltage, params=THESIS_DAMPER, h: float = 1e-3):
    """One sample of the LuGre-type MR damper (eq. 4.5-4.6), voltage saturated to ``[0, v_max]``.

    Parameters
    ----------
    z : float or casadi.SX/MX
        Internal state (m) at the start of the sample.
    xdot : float or casadi.SX/MX
        Relative velocity ``zs_dot - zu_dot`` (m/s), held over the sample.
    voltage : float or casadi.SX/MX
        Commanded voltage (V); the damper uses ``clip(voltage, 0, v_max)``.
    params : LuGreDamperParameters or sequence
        A dataclass, or ``[sigma_0, sigma_1, sigma_2, sigma_a, sigma_b, a_0]`` (+ ``v_max``; without it the
        voltage is only clipped below at 0), possibly symbolic.
    h : float
        Sample time (s).

    Returns
    -------
    z_next, force
        ``z`` at the end of the sample (exact for the held velocity) and ``F_MR`` at its start (N).
    """
    p6, v_max = _lugre_vector(params)
    v = ca.fmax(voltage, 0.0) if v_max is None else ca.fmin(ca.fmax(voltage, 0.0), v_max)
    force = lugre_damper_force_unsaturated(z, xdot, v, p6)
    return _numeric(lugre_z_next(z, xdot, p6[5], h)), _numeric(force)


# --------------------------------------------------------------------------------------------- shared shape
@dataclass(frozen=True)
class DamperResponse:
    """A damper driven by velocity and voltage records.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times (s).
    xdot, voltage : ndarray (N,)
        Imposed velocity (m/s) and commanded voltage (V).
    x : ndarray (N,)
        Displacement (m): cumulative ``h xdot``, 0 at ``t = 0``.
    force : ndarray (N,)
        Damper force (N) at each sample.
    states : ndarray (n_states, N)
        Damper state at each sample (before the step).
    """

    t: np.ndarray
    xdot: np.ndarray
    voltage: np.ndarray
    x: np.ndarray
    force: np.ndarray
    states: np.ndarray


class _Damper:
    """Common part: ``step_function``, ``rollout`` built on the subclass' ``step``."""

    n_states: ClassVar[int] = 0
    name: ClassVar[str] = "damper"

    def initial_state(self) -> np.ndarray:
        """State at rest (all zero)."""
        return np.zeros(self.n_states)

    def _key(self) -> str:
        return f"{type(self).__name__}|{self!r}"

    def step_function(self, h: float = 1e-3) -> ca.Function:
        """The step as a CasADi Function ``(x, xdot, v) -> (x_next, F)``."""
        return _step_function(self, float(require_positive("h", h, "s")))

    def rollout(self, xdot, voltage, h: float = 1e-3, state0=None) -> DamperResponse:
        """Drive the damper with velocity and voltage records: one compiled ``mapaccum`` call.

        Parameters
        ----------
        xdot : array_like (N,)
            Relative velocity (m/s) per sample.
        voltage : float or array_like (N,)
            Commanded voltage (V); saturated inside.
        h : float
            Sample time (s).
        state0 : array_like, optional
            Initial state (default :meth:`initial_state`).
        """
        xdot = np.asarray(xdot, dtype=float).ravel()
        if xdot.size < 1 or not np.all(np.isfinite(xdot)):
            raise InputError("xdot: expected a non-empty record of finite velocities")
        voltage = np.broadcast_to(np.asarray(voltage, dtype=float), xdot.shape).astype(float)
        if not np.all(np.isfinite(voltage)):
            raise InputError("voltage: expected finite values")
        x0 = self.initial_state() if state0 is None else np.asarray(state0, dtype=float).ravel()
        if x0.size != self.n_states:
            raise InputError(f"state0: expected {self.n_states} values, got {x0.size}")
        fun = _rollout_function(self, float(require_positive("h", h, "s")), xdot.size)
        x_next, force = evaluate(fun, x0, np.vstack([xdot, voltage]))
        x_next = np.asarray(x_next, dtype=float).reshape(self.n_states, xdot.size)
        states = np.hstack([x0.reshape(-1, 1), x_next[:, :-1]])
        t = np.arange(xdot.size) * h
        return DamperResponse(t=t, xdot=xdot, voltage=voltage, x=np.concatenate([[0.0], np.cumsum(xdot)[:-1] * h]),
                              force=np.asarray(force).ravel(), states=states)


@lru_cache(maxsize=64)
def _step_function(damper: _Damper, h: float) -> ca.Function:
    x = ca.SX.sym("x", damper.n_states)
    xdot = ca.SX.sym("xdot")
    v = ca.SX.sym("v")
    x_next, force = damper.step(x, xdot, v, h)
    return ca.Function(f"{damper.name.replace('-', '_')}_step", [x, xdot, v], [x_next, force],
                       ["x", "xdot", "v"], ["x_next", "F"])


@lru_cache(maxsize=32)
def _rollout_function(damper: _Damper, h: float, n: int) -> ca.Function:
    step = _step_function(damper, h)
    x = ca.SX.sym("x", damper.n_states)
    u = ca.SX.sym("u", 2)
    one = ca.Function("one", [x, u], list(step(x, u[0], u[1])), ["x", "u"], ["x_next", "F"])
    acc = one.mapaccum("acc", n)
    x0 = ca.MX.sym("x0", damper.n_states)
    us = ca.MX.sym("u", 2, n)
    x_next, force = acc(x0, us)
    fun = ca.Function(f"{damper.name.replace('-', '_')}_rollout", [x0, us], [x_next, force], ["x0", "u"],
                      ["x_next", "F"])
    return compiled(fun, key=f"{step.serialize()}|n={n}")


@dataclass(frozen=True)
class LuGreDamper(_Damper):
    """The LuGre-type MR damper (eq. 4.5-4.6) with the common damper shape; state ``[z]``."""

    params: LuGreDamperParameters = THESIS_DAMPER
    n_states: ClassVar[int] = 1
    name: ClassVar[str] = "lugre"

    def __post_init__(self):
        if not isinstance(self.params, LuGreDamperParameters):
            raise InputError(f"params: expected LuGreDamperParameters, got {type(self.params).__name__}")

    @property
    def v_max(self) -> float:
        """Largest voltage (V)."""
        return self.params.v_max

    def step(self, state, xdot, voltage, h: float = 1e-3):
        """``(state_next, force)`` for one sample (:func:`lugre_damper_step`)."""
        (z,) = _entries(state, 1)
        z_next, force = lugre_damper_step(z, xdot, voltage, self.params, h)
        return _pack([z_next], state), force


# --------------------------------------------------------------------------------------------- Bingham
@dataclass(frozen=True)
class BinghamDamper(_Damper):
    """Bingham MR damper (eq. 2.37) with voltage-linear yield force and viscosity (as 2.44-2.45).

    ``F = (F_Ca + F_Cb v) sgn(xdot) + (c_0a + c_0b v) xdot + F_0``. The defaults match the LuGre-type
    thesis damper in steady motion: its steady force is ``(sigma_a + sigma_0 v)/a_0 sgn(xdot) +
    (sigma_2 + sigma_b v) xdot`` (eq. 4.5 with ``z = sgn(xdot)/a_0``).

    Attributes
    ----------
    F_Ca, F_Cb : float
        Yield force, N, and its increase per volt, N/V (>= 0).
    c_0a, c_0b : float
        Viscous coefficient, N s/m, and its increase per volt, N s/(m V) (>= 0).
    F_0 : float
        Offset force (accumulator), N.
    v_max : float
        Largest voltage, V (> 0).
    """

    F_Ca: float = 1.5e4 / 190.0
    F_Cb: float = 4.0e4 / 190.0
    c_0a: float = 1.0e2
    c_0b: float = 2.5e3
    F_0: float = 0.0
    v_max: float = 2.5
    n_states: ClassVar[int] = 0
    name: ClassVar[str] = "bingham"

    def __post_init__(self):
        for name in ("F_Ca", "F_Cb", "c_0a", "c_0b"):
            object.__setattr__(self, name, require_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "F_0", _require_finite("F_0", self.F_0))
        object.__setattr__(self, "v_max", require_positive("v_max", self.v_max, "V"))

    def step(self, state, xdot, voltage, h: float = 1e-3):
        """``(state_next, force)``: the state is empty, the force eq. 2.37."""
        _entries(state, 0)
        v = ca.fmin(ca.fmax(voltage, 0.0), self.v_max)
        force = (self.F_Ca + self.F_Cb * v) * ca.sign(xdot) + (self.c_0a + self.c_0b * v) * xdot + self.F_0
        return empty_state(state, xdot, voltage), _numeric(force)


# --------------------------------------------------------------------------------------------- Bouc-Wen
_CM = 1e-2  # Spencer et al. quote N/cm, N s/cm, cm^-2


@dataclass(frozen=True)
class BoucWenParameters:
    """Parameters shared by the Bouc-Wen (2.38-2.39) and modified Bouc-Wen (2.40-2.47) dampers (SI units).

    Defaults: Spencer et al.'s identified modified Bouc-Wen set (thesis ref. [49]) with ``x_0 = 0``.

    Attributes
    ----------
    c_0a, c_0b : float
        ``c_0(u) = c_0a + c_0b u`` (2.45), N s/m and N s/(m V), >= 0.
    c_1a, c_1b : float
        ``c_1(u) = c_1a + c_1b u`` (2.46), N s/m and N s/(m V); ``c_1a > 0`` (modified model only).
    k_0, k_1 : float
        Stiffnesses (2.38, 2.40), N/m, >= 0.
    x_0 : float
        Initial deflection of ``k_1`` (accumulator), m.
    alpha_a, alpha_b : float
        ``alpha(u) = alpha_a + alpha_b u`` (2.44), N/m and N/(m V), >= 0.
    gamma, beta : float
        Shape parameters of 2.39/2.42, 1/m^n.
    A : float
        Shape parameter, > 0.
    n : float
        Exponent, >= 1.
    eta : float
        Rate of the voltage filter (2.47), 1/s, > 0.
    v_max : float
        Largest voltage, V, > 0.
    """

    c_0a: float = 21.0 / _CM
    c_0b: float = 3.50 / _CM
    c_1a: float = 283.0 / _CM
    c_1b: float = 2.95 / _CM
    k_0: float = 46.9 / _CM
    k_1: float = 5.00 / _CM
    x_0: float = 0.0
    alpha_a: float = 140.0 / _CM
    alpha_b: float = 695.0 / _CM
    gamma: float = 363.0 / _CM**2
    beta: float = 363.0 / _CM**2
    A: float = 301.0
    n: float = 2.0
    eta: float = 190.0
    v_max: float = 2.5

    def __post_init__(self):
        for name in ("c_0a", "c_0b", "c_1b", "k_0", "k_1", "alpha_a", "alpha_b", "gamma", "beta"):
            object.__setattr__(self, name, require_nonnegative(name, getattr(self, name)))
        for name in ("c_1a", "A", "eta", "v_max"):
            object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        n = require_nonnegative("n", self.n)
        if n < 1:
            raise InputError(f"n must be >= 1, got {self.n!r}")
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "x_0", _require_finite("x_0", self.x_0))


def _bw_zdot(z, rel_vel, p: BoucWenParameters):
    """Eq. 2.39 / 2.42: ``-gamma |v| |z|^{n-1} z - beta v |z|^n + A v``."""
    abs_z = ca.fabs(z)
    zn1 = abs_z ** (p.n - 1.0) if p.n != 1.0 else 1.0
    return -p.gamma * ca.fabs(rel_vel) * zn1 * z - p.beta * rel_vel * zn1 * abs_z + p.A * rel_vel


def _rk4(f, x: list, h: float, substeps: int) -> list:
    dt = h / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k1)])
        k3 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k2)])
        k4 = f([xi + dt * ki for xi, ki in zip(x, k3)])
        x = [xi + dt / 6.0 * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]
    return x


@dataclass(frozen=True)
class BoucWenDamper(_Damper):
    """Bouc-Wen MR damper (eq. 2.38-2.39), ``alpha`` and ``c_0`` linear in the voltage (2.44-2.45).

    State ``[x, z]``; ``F = c_0(v) xdot + k_0 (x - x_0) + alpha(v) z``.
    """

    params: BoucWenParameters = field(default_factory=BoucWenParameters)
    substeps: int = 10
    n_states: ClassVar[int] = 2
    name: ClassVar[str] = "bouc-wen"

    def __post_init__(self):
        if not isinstance(self.params, BoucWenParameters):
            raise InputError(f"params: expected BoucWenParameters, got {type(self.params).__name__}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise InputError(f"substeps must be an integer >= 1, got {self.substeps!r}")

    @property
    def v_max(self) -> float:
        """Largest voltage (V)."""
        return self.params.v_max

    def step(self, state, xdot, voltage, h: float = 1e-3):
        """``(state_next, force)``: RK4 with ``substeps`` steps for the held velocity and voltage."""
        p = self.params
        x, z = _entries(state, 2)
        v = ca.fmin(ca.fmax(voltage, 0.0), p.v_max)
        force = (p.c_0a + p.c_0b * v) * xdot + p.k_0 * (x - p.x_0) + (p.alpha_a + p.alpha_b * v) * z
        x_next, z_next = _rk4(lambda s: [xdot, _bw_zdot(s[1], xdot, p)], [x, z], h, int(self.substeps))
        return _pack([x_next, z_next], state), _numeric(force)


@dataclass(frozen=True)
class ModifiedBoucWenDamper(_Damper):
    """Modified Bouc-Wen MR damper with voltage dynamics (eq. 2.40-2.47). State ``[x, y, z, u]``.

    ``F = c_1(u) y' + k_1 (x - x_0)`` (2.41), ``y' = (alpha z + c_0 xdot + k_0 (x - y)) / (c_0 + c_1)``
    (2.43 with the ``alpha z`` term of Spencer et al.; the thesis' 2.43 omits it, which would decouple ``z``
    from the force of 2.41 and contradict 2.40), ``z'`` by 2.42 with ``xdot - y'``, ``u' = -eta (u - v)``.
    """

    params: BoucWenParameters = field(default_factory=BoucWenParameters)
    substeps: int = 10
    n_states: ClassVar[int] = 4
    name: ClassVar[str] = "modified-bouc-wen"

    __post_init__ = BoucWenDamper.__post_init__
    v_max = BoucWenDamper.v_max

    def _rates(self, s, xdot, v):
        p = self.params
        x, y, z, u = s
        c0 = p.c_0a + p.c_0b * u
        c1 = p.c_1a + p.c_1b * u
        alpha = p.alpha_a + p.alpha_b * u
        ydot = (alpha * z + c0 * xdot + p.k_0 * (x - y)) / (c0 + c1)
        return [xdot, ydot, _bw_zdot(z, xdot - ydot, p), -p.eta * (u - v)], c1 * ydot + p.k_1 * (x - p.x_0)

    def step(self, state, xdot, voltage, h: float = 1e-3):
        """``(state_next, force)``: RK4 with ``substeps`` steps for the held velocity and voltage."""
        s = _entries(state, 4)
        v = ca.fmin(ca.fmax(voltage, 0.0), self.params.v_max)
        _, force = self._rates(s, xdot, v)
        s_next = _rk4(lambda q: self._rates(q, xdot, v)[0], s, h, int(self.substeps))
        return _pack(s_next, state), _numeric(force)


# --------------------------------------------------------------------------------------------- factory
DAMPERS = ("lugre", "bingham", "bouc-wen", "modified-bouc-wen")


def make_damper(name: str, **overrides) -> _Damper:
    """A damper by name with parameter overrides, e.g. ``make_damper("lugre", a_0=2850.0)``.

    Parameters
    ----------
    name : {"lugre", "bingham", "bouc-wen", "modified-bouc-wen"}
    **overrides
        Fields of the damper's parameter dataclass (:class:`LuGreDamperParameters`, :class:`BinghamDamper`,
        :class:`BoucWenParameters`) and, for the Bouc-Wen dampers, ``substeps``.

    Raises
    ------
    InputError
        Unknown name or field, or a non-physical value.
    """
    def split(cls, keys_extra=()):
        allowed = {f.name for f in fields(cls)}
        unknown = set(overrides) - allowed - set(keys_extra)
        if unknown:
            raise InputError(f"{name} damper: unknown parameter(s) {sorted(unknown)}; "
                             f"allowed {sorted(allowed | set(keys_extra))}")
        return ({k: v for k, v in overrides.items() if k in allowed},
                {k: v for k, v in overrides.items() if k in keys_extra})

    if name == "lugre":
        params, _ = split(LuGreDamperParameters)
        return LuGreDamper(LuGreDamperParameters(**params))
    if name == "bingham":
        params, _ = split(BinghamDamper)
        return BinghamDamper(**params)
    if name in ("bouc-wen", "modified-bouc-wen"):
        params, extra = split(BoucWenParameters, ("substeps",))
        cls = BoucWenDamper if name == "bouc-wen" else ModifiedBoucWenDamper
        return cls(BoucWenParameters(**params), **extra)
    raise InputError(f"damper: unknown name {name!r}; expected one of {', '.join(DAMPERS)}")
