"""Damper laws: turn a desired damper force ``F_A`` into an MR damper voltage (thesis 2.48, 4.21-4.44, 4.73-4.99).

Every law has the shape ``step(state, force_desired, xdot, force_measured, h) -> (state_next, voltage)``
(CasADi operations only: floats and SX/MX alike), ``n_states``, ``state_names``, ``initial_state()`` and
``estimates(state_trajectory)``. ``force_measured`` is the damper force during the *previous* sample
``[t_{k-1}, t_k)`` (0 at ``k = 0``), so the adaptive laws pair it with the velocity, voltage and internal
state of that sample, which they keep in their state; the new voltage uses the current ``xdot``.

Forward modelling (4.21-4.30, 4.73-4.80): :class:`ForwardModelInverse`
    The observer ``zh' = xdot - a0h |xdot| zh - L eps_M`` (4.75) with ``eps_M = Fh - F_MR``,
    ``Fh = theta_M^T phih_M``, ``phih_M = [zh, zh v, -|xdot| zh, xdot, xdot v]`` (4.73-4.74), and the
    normalised adaptive law (4.76) ``theta_M' = -Gamma_M phih_MN eps_MN - sigma_M Gamma_M theta_M``. The
    voltage is (4.77-4.80) ``v = sat((F_A - fh) / d_rho)`` with ``rho = s0h zh + sbh xdot`` and the dead zone
    ``d_rho`` (4.78). ``a0h`` is by default a fixed nominal value: the theorems assume ``a_0`` known, and
    ``theta_M`` holds only ``sigma_1 a_0``, so 4.76 cannot identify it (the batch LS of
    :func:`identification.mr_damper.batch_least_squares` does). With ``gamma_a0 > 0`` it is adapted by the
    normalised output-error gradient along the exact sensitivity ``dzh/da0h`` (CasADi AD of the observer
    step), projected onto ``a_0_bounds``: an extension, needed to start from Table 4.3's initial ``a_0``.

    *Units fix in 4.79*: the thesis subtracts ``L eps_M`` (a velocity) from forces; it is the observer
    correction of ``sigma_1 z'``, i.e. ``-sigma_1 L eps_M`` in newtons, so ``fh`` here is
    ``s_a zh - (sigma_1 a_0)h |xdot| zh + (s_1 + s_2)h xdot - s1h L eps_M`` with ``s1h = (sigma_1 a_0)h / a0h``.

Inverse modelling (4.31-4.44, 4.87-4.99): :class:`InverseModelInverse`
    ``v = theta_C^T phi_C + delta_C`` with ``phi_C`` the ``(m+1)(n+1)`` terms
    ``|xdot|^i |z|^j F_MR sgn(xdot)`` at index ``i + (m+1) j + 1`` (errata item 7; ``m = 4, n = 1``:
    10 terms), ``z`` by 4.88 with the nominal ``a_0``. Identification error ``eps_C = vh - v`` with
    ``vh = theta_C^T phi_C + mu`` (4.92-4.93) and the robustifying term

        mu = - Delta_C eta_C tanh((a + b t) eps_C)        (the sign of 4.94, not of 4.39)

    *Sign (errata item 8).* With ``v = theta_C^T phi_C + delta_C``,
    ``eps = theta~^T phi + mu - delta_C``, so the adaptive laws 4.40-4.41 give
    ``V' = ... - theta~^T phi eps + Delta~ |eps| = ... - eps^2 + mu eps - delta_C eps + Delta~ |eps|``
    and ``-delta_C eps + Delta~ |eps| <= Delta_h |eps|``. The bound 4.48/4.101,
    ``Delta_h (1 - eta tanh(k |eps|)) |eps|``, needs ``mu eps = -Delta_h eta tanh(k eps) eps``, i.e. the
    minus sign of 4.94. With 4.39's plus sign the term adds ``+Delta_h eta tanh(k|eps|)|eps| >= 0`` and the
    argument fails (4.46 compensates by flipping the signs of ``delta_C eps`` and ``mu eps``, which
    contradicts 4.37-4.38). So 4.94 is right.

    ``mu`` depends on ``eps`` itself (``eps = e0 + mu(eps)``, ``e0 = theta^T phi - v``): the equation
    ``eps + c tanh(k eps) = e0`` (``c = Delta eta >= 0``) has one root, of the sign of ``e0`` and in
    ``[|e0| - c, |e0|]`` in magnitude, found by Newton from the lower end (monotone for this concave/convex
    function; :data:`NEWTON_ITERATIONS` iterations). For large ``k`` it acts as a dead zone: ``eps = 0``
    while ``|e0| <= c``. The laws are normalised as in 4.95-4.96; the voltage is ``v = sat(theta_C^T phi_A)``
    (4.97-4.99), ``phi_A`` being ``phi_C`` with ``F_A`` in place of ``F_MR`` and the current ``xdot, z``.

Scaled coordinates (a choice the thesis leaves open)
    The regressors span seven orders of magnitude (``|xdot|^4 F ~ 1e-1`` N m^4/s^4, ``F ~ 1e3`` N), so one
    scalar gain cannot serve all parameters. Both laws adapt scaled parameters ``theta_i / s_i`` with a
    scalar gain ``gamma`` and scalar leakage ``sigma``: identical to 4.76/4.95 with the constant diagonal
    ``Gamma = gamma diag(s_i^2)``, the leakage ``sigma_i = sigma / s_i^2`` (so ``sigma_i Gamma = gamma sigma I``:
    every scaled parameter leaks at the same rate) and the normalising signal computed from the scaled
    regressor ``s_i phi_i``. Forward: ``s_i`` is the nominal parameter (so ``s_i phi_i`` is a force in N).
    Inverse: ``s_i = 1 / (F_s xdot_s^i z_s^j)`` so every scaled regressor is O(1). An optional constant
    positive-definite shape ``P`` (``gain_shape``) gives ``Gamma = gamma S P S``, ``S = diag(s)``; with ``P``
    the inverse second moment of the normalised scaled regressor on a record every direction of the
    parameter space converges at about the rate ``gamma`` (used by the identification study). Updates are
    explicit Euler steps of length ``h``.

Clipped-optimal (2.48): :class:`ClippedOptimal`; constant voltage: :class:`PassiveVoltage`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import ClassVar

import casadi as ca
import numpy as np

from workbench.errors import InputError, require_nonnegative, require_positive
from workbench.plants.mr_damper import (
    THESIS_DAMPER,
    LuGreDamperParameters,
    _entries,
    _is_symbolic,
    _numeric,
    _pack,
    empty_state,
    lugre_z_next,
)

NEWTON_ITERATIONS = 12
THETA_M_NAMES = ("sigma_a", "sigma_0", "sigma_1_a_0", "sigma_1_plus_sigma_2", "sigma_b")


def _vector(name, values, size):
    array = np.asarray(values, dtype=float).ravel()
    if array.size != size or not np.all(np.isfinite(array)):
        raise InputError(f"{name}: expected {size} finite values, got {np.asarray(values).ravel().tolist()}")
    return tuple(float(v) for v in array)


def _gain_shape(values, size):
    """A symmetric positive-definite ``size x size`` matrix as a flat tuple (row-major), or None."""
    if values is None:
        return None
    matrix = np.asarray(values, dtype=float)
    if matrix.size != size * size or not np.all(np.isfinite(matrix)):
        raise InputError(f"gain_shape: expected a finite {size} x {size} matrix, got {matrix.size} values")
    matrix = matrix.reshape(size, size)
    if not np.allclose(matrix, matrix.T, rtol=1e-9, atol=1e-12 * np.abs(matrix).max()):
        raise InputError("gain_shape: the matrix must be symmetric")
    if np.linalg.eigvalsh(matrix).min() <= 0:
        raise InputError("gain_shape: the matrix must be positive definite")
    return tuple(matrix.ravel().tolist())


def _scaled_step(theta, s, phi, error_over_norm2, settings, h, size):
    """``theta_i - h gamma (s_i (P (s phi))_i e - ... + sigma theta_i)``: the normalised gradient law in
    scaled coordinates ``theta_i / s_i`` with shape ``P`` (identity by default) and leakage ``gamma sigma``."""
    scaled = [si * pi for si, pi in zip(s, phi)]
    if settings.gain_shape is not None:
        P = np.asarray(settings.gain_shape).reshape(size, size)
        scaled = [sum(float(P[i, j]) * scaled[j] for j in range(size) if P[i, j] != 0) for i in range(size)]
    return [t - h * settings.gamma * (si * qi * error_over_norm2 + settings.leakage * t)
            for t, si, qi in zip(theta, s, scaled)]


def _sat(v, v_max):
    return ca.fmin(ca.fmax(v, 0.0), v_max)


def _trajectory(states, n_states: int) -> np.ndarray:
    """States as ``(n_states, N)`` from ``(n_states, N)`` or ``(N, n_states)``."""
    array = np.atleast_2d(np.asarray(states, dtype=float))
    if array.shape[0] == n_states:
        return array
    if array.shape[1] == n_states:
        return array.T
    raise InputError(f"state_trajectory: expected shape ({n_states}, N) or (N, {n_states}), got {array.shape}")


# ============================================================================================ forward model
def _default_initial() -> LuGreDamperParameters:
    return LuGreDamperParameters(*(0.5 * THESIS_DAMPER.vector()[:5]), a_0=THESIS_DAMPER.a_0, v_max=THESIS_DAMPER.v_max)


@dataclass(frozen=True)
class ForwardModelSettings:
    """Settings of the forward-model adaptive inverse (4.73-4.80); the thesis gives none of the numbers.

    Attributes
    ----------
    initial : LuGreDamperParameters
        Initial parameter estimates (``theta_M(0)`` from them by 4.7); default half the thesis damper's
        sigmas (an uncertainty of -50 %), ``a_0`` at the nominal value.
    a_0 : float
        Nominal ``a_0`` of the observer (1/m), > 0 (the theorems assume it known; item 11: 190).
    scale : tuple of 5 float
        Parameter scales ``s_i`` of ``theta_M`` (see module notes); default the thesis damper's ``theta_M``.
    gamma : float
        Adaptation gain in scaled coordinates (1/s), >= 0; ``Gamma_M = gamma diag(s^2)``. 20: a relative
        parameter error decays at ``gamma E[phi_N^2]``, a few 1/s on the suspension road, and the explicit
        Euler update stays stable (``h gamma |phi_N|^2 <= 0.02 << 2``).
    sigma_m : float
        Leakage (4.76), >= 0: every scaled parameter leaks at ``gamma sigma_m`` (``sigma_M Gamma_M =
        gamma sigma_m I``). 1e-4: its bias ``sigma_m theta / E[phi_N^2]`` is below 0.1 % of each parameter.
    gain_shape : tuple or None
        Optional symmetric positive-definite 5 x 5 matrix ``P`` (flat, row-major) in scaled coordinates:
        ``Gamma_M = gamma S P S``, ``S = diag(scale)``. None: ``P = I``. With ``P`` the inverse of the
        normalised scaled regressor's second moment (:func:`identification.mr_damper.gain_shape_forward`)
        every parameter direction converges at about the rate ``gamma``.
    observer_gain : float
        ``L`` of 4.75, m/(N s), ``0 <= L <= 1/sigma_1max``; default ``0.2 / 400``.
    c_1 : float
        Normalisation constant of ``N_M = (c_1 + |s phi|^2)^{1/2}`` (N^2), > 0; 100 N^2 (10 N).
    delta : float
        Dead zone of the divisor ``rho`` (4.78), N/V, > 0. 20 N/V: ``rho`` is ~450 N/V at 0.1 m/s.
    v_max : float
        Largest voltage (4.80), V, > 0.
    gamma_a0 : float
        Gain of the optional output-error adaptation of ``a_0`` (1/s, scaled by ``a_0**2``), >= 0; 0 keeps
        ``a_0`` at its nominal value as the theorems assume (default).
    a_0_bounds : tuple of 2 float
        Projection interval of the ``a_0`` estimate (1/m); default ``a_0 / 20 .. 20 a_0``.
    """

    initial: LuGreDamperParameters = field(default_factory=_default_initial)
    a_0: float = THESIS_DAMPER.a_0
    scale: tuple = tuple(THESIS_DAMPER.theta_m())
    gamma: float = 20.0
    sigma_m: float = 1e-4
    gain_shape: tuple | None = None
    observer_gain: float = 0.2 / 400.0
    c_1: float = 100.0
    delta: float = 20.0
    v_max: float = THESIS_DAMPER.v_max
    gamma_a0: float = 0.0
    a_0_bounds: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.initial, LuGreDamperParameters):
            raise InputError(f"initial: expected LuGreDamperParameters, got {type(self.initial).__name__}")
        object.__setattr__(self, "a_0", require_positive("a_0", self.a_0, "1/m"))
        scale = _vector("scale", self.scale, 5)
        if min(scale) <= 0:
            raise InputError(f"scale: every entry must be > 0, got {list(scale)}")
        object.__setattr__(self, "scale", scale)
        for name in ("gamma", "sigma_m", "observer_gain", "gamma_a0"):
            object.__setattr__(self, name, require_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "gain_shape", _gain_shape(self.gain_shape, 5))
        for name in ("c_1", "delta", "v_max"):
            object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        bounds = ((self.a_0 / 20.0, self.a_0 * 20.0) if self.a_0_bounds is None
                  else _vector("a_0_bounds", self.a_0_bounds, 2))
        if not 0 < bounds[0] <= self.a_0 <= bounds[1]:
            raise InputError(f"a_0_bounds: expected 0 < low <= a_0 <= high, got {list(bounds)} with a_0 = {self.a_0}")
        object.__setattr__(self, "a_0_bounds", tuple(bounds))

    @property
    def leakage(self) -> float:
        """Leakage rate factor ``sigma_m`` of the scaled law."""
        return self.sigma_m

    def theta0(self) -> np.ndarray:
        """``theta_M(0)`` from :attr:`initial`, with ``sigma_1 a_0`` at the nominal ``a_0``."""
        p = self.initial
        return np.array([p.sigma_a, p.sigma_0, p.sigma_1 * self.a_0, p.sigma_1 + p.sigma_2, p.sigma_b])

    def gamma_matrix(self) -> np.ndarray:
        """The equivalent constant ``Gamma_M = gamma S P S`` of 4.76."""
        S = np.diag(self.scale)
        P = np.eye(5) if self.gain_shape is None else np.asarray(self.gain_shape).reshape(5, 5)
        return self.gamma * S @ P @ S


def forward_regressor(z_hat, xdot, voltage) -> list:
    """``phih_M = [zh, zh v, -|xdot| zh, xdot, xdot v]`` (eq. 4.73)."""
    return [z_hat, z_hat * voltage, -ca.fabs(xdot) * z_hat, xdot, xdot * voltage]


def _forward_update_expressions(theta, z_hat, a0_hat, zeta, xdot, voltage, force, settings, h):
    phi = forward_regressor(z_hat, xdot, voltage)
    s = settings.scale
    eps = sum(t * p for t, p in zip(theta, phi)) - force
    z_next = lugre_z_next(z_hat, xdot, a0_hat, h, drive=xdot - settings.observer_gain * eps)
    return phi, s, eps, z_next


@lru_cache(maxsize=64)
def _forward_update_function(settings: ForwardModelSettings, h: float) -> ca.Function:
    theta = ca.SX.sym("theta", 5)
    z_hat, a0_hat, zeta, xdot, voltage, force = (ca.SX.sym(n) for n in ("z_hat", "a0_hat", "zeta", "xdot", "v", "F"))
    th = [theta[i] for i in range(5)]
    phi, s, eps, z_next = _forward_update_expressions(th, z_hat, a0_hat, zeta, xdot, voltage, force, settings, h)
    # output sensitivity to a_0 through the observer state: dFh/da0 = dFh/dzh * zeta
    psi = ca.jacobian(sum(t * p for t, p in zip(th, phi)), z_hat) * zeta
    s_a0 = settings.a_0
    norm2 = settings.c_1 + sum((si * pi) ** 2 for si, pi in zip(s, phi))
    if settings.gamma_a0 > 0:  # the a_0 regressor joins the normalising signal only when a_0 is adapted
        norm2 = norm2 + (s_a0 * psi) ** 2
    # 4.76 in scaled coordinates: Gamma_M = gamma diag(s^2), sigma_M Gamma_M = gamma sigma_m I
    theta_next = _scaled_step(th, s, phi, eps / norm2, settings, h, 5)
    low, high = settings.a_0_bounds
    a0_next = ca.fmin(ca.fmax(a0_hat - h * settings.gamma_a0 * s_a0 ** 2 * psi * eps / norm2, low), high)
    zeta_next = ca.jacobian(z_next, z_hat) * zeta + ca.jacobian(z_next, a0_hat)
    return ca.Function("forward_model_update", [theta, z_hat, a0_hat, zeta, xdot, voltage, force],
                       [ca.vertcat(*theta_next), z_next, a0_next, zeta_next, eps],
                       ["theta", "z_hat", "a0_hat", "zeta", "xdot", "v", "F"],
                       ["theta_next", "z_next", "a0_next", "zeta_next", "eps"])


def forward_model_update(theta, z_hat, a0_hat, zeta, xdot, voltage, force, settings: ForwardModelSettings,
                         h: float):
    """One sample of the recursive forward model: adaptive observer (4.75) and normalised law (4.76).

    Parameters
    ----------
    theta : sequence of 5
        ``theta_M`` estimates ``[sigma_a, sigma_0, sigma_1 a_0, sigma_1 + sigma_2, sigma_b]``.
    z_hat : scalar
        Observer state at the start of the sample.
    a0_hat, zeta : scalar
        Estimate of ``a_0`` and the sensitivity ``d zh / d a0h`` (used only when ``settings.gamma_a0 > 0``).
    xdot, voltage, force : scalar
        Velocity, applied voltage and measured damper force of the sample.
    settings : ForwardModelSettings
    h : float
        Sample time (s).

    Returns
    -------
    theta_next : list of 5
    z_next, a0_next, zeta_next : scalar
    eps : scalar
        ``eps_M = Fh - F_MR`` (N) before the update.

    Notes
    -----
    ``a_0`` enters ``Fh`` only through ``zh``; with ``gamma_a0 > 0`` it is adapted by the normalised
    gradient of ``eps^2 / 2`` along the sensitivity ``zeta`` (an output-error extension: the thesis'
    ``theta_M`` cannot carry ``a_0``, Table 4.3 nevertheless has an initial value for it), projected
    onto ``a_0_bounds``. The sensitivity is the exact derivative (CasADi AD) of the observer step.
    """
    fun = _forward_update_function(settings, float(h))
    theta_vec = ca.vertcat(*theta) if isinstance(theta, (list, tuple)) and _is_symbolic(*theta) else theta
    out = fun(theta_vec, z_hat, a0_hat, zeta, xdot, voltage, force)
    theta_next = out[0]
    theta_list = [_numeric(theta_next[i]) for i in range(5)]
    return theta_list, _numeric(out[1]), _numeric(out[2]), _numeric(out[3]), _numeric(out[4])


def forward_model_voltage(theta, z_hat, a0_hat, xdot, eps, force_desired, settings: ForwardModelSettings):
    """Voltage of eq. 4.77-4.80 (with ``sigma_1 L eps`` for 4.79's ``L eps``, see module notes).

    Returns
    -------
    voltage, v_a
        Saturated (4.80) and unsaturated (4.79) voltage.
    """
    sigma_a, sigma_0, s1a0, s12, sigma_b = theta
    rho = sigma_0 * z_hat + sigma_b * xdot
    d_rho = ca.if_else(ca.fabs(rho) > settings.delta, rho, ca.if_else(rho >= 0, settings.delta, -settings.delta))
    f_hat = (sigma_a * z_hat - s1a0 * ca.fabs(xdot) * z_hat + s12 * xdot
             - s1a0 / a0_hat * settings.observer_gain * eps)
    v_a = (force_desired - f_hat) / d_rho
    return _numeric(_sat(v_a, settings.v_max)), _numeric(v_a)


class ForwardModelInverse:
    """Adaptive inverse damper control via forward modelling (eq. 4.21-4.30, 4.73-4.80).

    State ``[theta_M (5), zh, a0h, zeta, xdot_prev, v_prev]``: the estimates, the observer state, the
    ``a_0`` estimate and its sensitivity, and the velocity and voltage of the previous sample (paired with
    ``force_measured``).
    """

    n_states: ClassVar[int] = 10
    state_names: ClassVar[tuple] = (*THETA_M_NAMES, "z_hat", "a_0", "zeta", "xdot_prev", "v_prev")

    def __init__(self, settings: ForwardModelSettings | None = None):
        self.settings = ForwardModelSettings() if settings is None else settings
        if not isinstance(self.settings, ForwardModelSettings):
            raise InputError(f"settings: expected ForwardModelSettings, got {type(self.settings).__name__}")

    def __repr__(self):
        return f"ForwardModelInverse({self.settings!r})"

    def initial_state(self) -> np.ndarray:
        """``[theta_M(0), 0, a0h(0), 0, 0, 0]``."""
        return np.concatenate([self.settings.theta0(), [0.0, self.settings.a_0, 0.0, 0.0, 0.0]])

    def step(self, state, force_desired, xdot, force_measured, h: float = 1e-3):
        """Update with the previous sample's force, then the voltage for this sample.

        Returns
        -------
        state_next, voltage
        """
        x = _entries(state, self.n_states)
        theta, z_hat, a0_hat, zeta, xdot_prev, v_prev = x[:5], x[5], x[6], x[7], x[8], x[9]
        theta, z_hat, a0_hat, zeta, eps = forward_model_update(theta, z_hat, a0_hat, zeta, xdot_prev, v_prev,
                                                               force_measured, self.settings, h)
        voltage, _ = forward_model_voltage(theta, z_hat, a0_hat, xdot, eps, force_desired, self.settings)
        like = state if _is_symbolic(state) else next((v for v in (force_desired, xdot, force_measured)
                                                      if _is_symbolic(v)), state)
        return _pack([*theta, z_hat, a0_hat, zeta, xdot, voltage], like), voltage

    def estimates(self, state_trajectory) -> dict[str, np.ndarray]:
        """Physical ``sigma_0, sigma_1 = (sigma_1 a_0)h / a0h, sigma_2, sigma_a, sigma_b, a_0``, the ``theta_M``
        entries and ``z_hat``."""
        x = _trajectory(state_trajectory, self.n_states)
        return theta_m_to_physical(x[:5], x[6]) | {"z_hat": x[5]}


def theta_m_to_physical(theta, a_0) -> dict[str, np.ndarray]:
    """Physical parameters from ``theta_M`` (eq. 4.7) at a given ``a_0``, plus the ``theta_M`` entries."""
    theta = np.asarray(theta, dtype=float)
    a_0 = np.broadcast_to(np.asarray(a_0, dtype=float), theta[0].shape).copy()
    sigma_1 = theta[2] / a_0
    out = {name: theta[i] for i, name in enumerate(THETA_M_NAMES)}
    out.update(sigma_0=theta[1], sigma_1=sigma_1, sigma_2=theta[3] - sigma_1, sigma_a=theta[0], sigma_b=theta[4],
               a_0=a_0)
    return out


# ============================================================================================ inverse model
@dataclass(frozen=True)
class InverseModelSettings:
    """Settings of the inverse-model adaptive inverse (4.87-4.99); the thesis gives none of the numbers.

    Attributes
    ----------
    m, n : int
        Polynomial orders in ``|xdot|`` and ``|z|`` (thesis: 4 and 1, 10 terms).
    a_0 : float
        Nominal ``a_0`` of the internal-state model 4.88 (1/m), > 0.
    theta0 : tuple or None
        Initial ``h_1..h_{(m+1)(n+1)}`` (original units, V/N ...); None: ``h_1 = 1/rho_s`` (the inverse of
        a typical ``rho = sigma_0 z + sigma_b xdot`` at nominal values) and the rest 0.
    force_scale, xdot_scale, z_scale : float
        Scales ``F_s`` (N), ``xdot_s`` (m/s), ``z_s`` (m) of the regressors (module notes): 500 N, 0.1 m/s,
        ``1/a_0``.
    gamma : float
        Adaptation gain in scaled coordinates (1/s), >= 0. 50: on a feasible random force demand
        (band-limited velocity of RMS 0.05 m/s, random voltage, RMS 343 N) the force error RMS over the
        second 15 s, without the robustifying term, is 81 N at 50, 100-116 N at 0.5-10, 88 N at 200; with
        the default robustifying term 86 N (best constant voltage, 1.25 V: 152 N).
    sigma_c : float
        Leakage of 4.95, >= 0: every scaled parameter leaks at ``gamma sigma_c``.
    gain_shape : tuple or None
        Optional symmetric positive-definite ``K x K`` matrix ``P`` in scaled coordinates:
        ``Gamma_C = gamma S P S``, ``S = diag(1 / scales)``; None: ``P = I``
        (:func:`identification.mr_damper.gain_shape_inverse`).
    gamma_delta, sigma_delta : float
        ``gamma_{Delta_C}`` (1/s) and ``sigma_{Delta_C}`` of 4.96, >= 0. 1 and 10: ``Delta_C`` settles near
        0.02 (normalised volts); with ``sigma_delta = 1`` it grows to ~0.15, the dead zone it creates stops
        the adaptation and the force error grows by ~40 %.
    delta0 : float
        ``Delta_C(0)`` (dimensionless, normalised volts), >= 0.
    eta_c : float
        ``eta_C > 1`` of 4.94.
    a, b : float
        ``a > 0`` (1/V) and ``b > 0`` (1/(V s)) of ``tanh((a + b t) eps)``.
    c_2 : float
        Normalisation constant of ``N_C = (c_2 + |phi_scaled|^2)^{1/2}``, > 0.
    v_max : float
        Largest voltage (4.98), V, > 0.
    """

    m: int = 4
    n: int = 1
    a_0: float = THESIS_DAMPER.a_0
    theta0: tuple | None = None
    force_scale: float = 500.0
    xdot_scale: float = 0.1
    z_scale: float | None = None
    gamma: float = 50.0
    sigma_c: float = 1e-4
    gain_shape: tuple | None = None
    gamma_delta: float = 1.0
    sigma_delta: float = 10.0
    delta0: float = 0.0
    eta_c: float = 1.5
    a: float = 10.0
    b: float = 1.0
    c_2: float = 0.1
    v_max: float = THESIS_DAMPER.v_max

    def __post_init__(self):
        for name in ("m", "n"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0 or value > 8:
                raise InputError(f"{name} must be an integer in 0..8, got {value!r}")
        for name in ("a_0", "force_scale", "xdot_scale", "a", "b", "c_2", "v_max"):
            object.__setattr__(self, name, require_positive(name, getattr(self, name)))
        object.__setattr__(self, "z_scale", 1.0 / self.a_0 if self.z_scale is None
                           else require_positive("z_scale", self.z_scale, "m"))
        for name in ("gamma", "sigma_c", "gamma_delta", "sigma_delta", "delta0"):
            object.__setattr__(self, name, require_nonnegative(name, getattr(self, name)))
        eta = require_positive("eta_c", self.eta_c)
        if eta <= 1:
            raise InputError(f"eta_c must be > 1 (eq. 4.94), got {self.eta_c!r}")
        if self.theta0 is not None:
            object.__setattr__(self, "theta0", _vector("theta0", self.theta0, self.n_terms))
        object.__setattr__(self, "gain_shape", _gain_shape(self.gain_shape, self.n_terms))

    @property
    def leakage(self) -> float:
        """Leakage rate factor ``sigma_c`` of the scaled law."""
        return self.sigma_c

    @property
    def n_terms(self) -> int:
        """``(m + 1)(n + 1)``."""
        return (self.m + 1) * (self.n + 1)

    def exponents(self) -> list[tuple[int, int]]:
        """``(i, j)`` of ``h_{i + (m+1) j + 1}``, in parameter order (errata item 7)."""
        return [(i, j) for j in range(self.n + 1) for i in range(self.m + 1)]

    def scales(self) -> np.ndarray:
        """``F_s xdot_s^i z_s^j`` per term: the typical size of each regressor entry."""
        return np.array([self.force_scale * self.xdot_scale ** i * self.z_scale ** j for i, j in self.exponents()])

    def initial_theta(self) -> np.ndarray:
        """``theta_C(0)`` in original units."""
        if self.theta0 is not None:
            return np.array(self.theta0)
        rho_s = THESIS_DAMPER.sigma_0 * self.z_scale + THESIS_DAMPER.sigma_b * self.xdot_scale
        theta = np.zeros(self.n_terms)
        theta[0] = 1.0 / rho_s
        return theta

    def gamma_matrix(self) -> np.ndarray:
        """The equivalent constant ``Gamma_C = gamma S P S`` of 4.95, ``S = diag(1 / scales)``."""
        S = np.diag(1.0 / self.scales())
        P = np.eye(self.n_terms) if self.gain_shape is None else np.asarray(self.gain_shape).reshape(self.n_terms, -1)
        return self.gamma * S @ P @ S


def inverse_regressor(force, xdot, z, settings: InverseModelSettings) -> list:
    """``phi_C`` (eq. 4.91) or, with ``F_A`` for ``force``, ``phi_A`` (4.99): ``|xdot|^i |z|^j F sgn(xdot)``."""
    base = force * ca.sign(xdot)
    ax, az = ca.fabs(xdot), ca.fabs(z)
    return [base * ax ** i * az ** j if (i or j) else base for i, j in settings.exponents()]


def solve_robust_error(e0, c, k):
    """Root of ``eps + c tanh(k eps) = e0`` (``c, k >= 0``): ``eps = e0 + mu(eps)`` with 4.94's ``mu``.

    Newton from ``sgn(e0) max(|e0| - c, 0)``, a lower bound of ``|eps|``; the function being concave for
    ``eps > 0`` and convex for ``eps < 0``, the iterates approach the root monotonically.
    """
    magnitude = ca.fabs(e0)
    sign = ca.if_else(e0 >= 0, 1.0, -1.0)
    x = ca.fmax(magnitude - c, 0.0)
    for _ in range(NEWTON_ITERATIONS):
        th = ca.tanh(k * x)
        g = x + c * th - magnitude
        x = ca.fmin(ca.fmax(x - g / (1.0 + c * k * (1.0 - th * th)), 0.0), magnitude)
    return sign * x


def _inverse_update_expressions(theta, delta_c, z, t, xdot, voltage, force, settings, h):
    """Expressions of :func:`inverse_model_update`."""
    phi = inverse_regressor(force, xdot, z, settings)
    s = settings.scales()
    scaled = [p / si for p, si in zip(phi, s)]
    norm = ca.sqrt(settings.c_2 + sum(q * q for q in scaled))
    e0 = (sum(t_ * p for t_, p in zip(theta, phi)) - voltage) / norm
    eps_n = solve_robust_error(e0, delta_c * settings.eta_c, settings.a + settings.b * t)
    # Gamma phi_N eps_N with Gamma = gamma diag(1/s^2): gamma phi_i / s_i^2 eps_N / N
    theta_next = _scaled_step(theta, [1.0 / si for si in s], phi, eps_n / norm, settings, h, settings.n_terms)
    delta_next = delta_c + h * settings.gamma_delta * (ca.fabs(eps_n) - settings.sigma_delta * delta_c)
    return theta_next, delta_next, eps_n


@lru_cache(maxsize=64)
def _inverse_update_function(settings: InverseModelSettings, h: float) -> ca.Function:
    k = settings.n_terms
    theta = ca.SX.sym("theta", k)
    delta_c, z, t, xdot, voltage, force = (ca.SX.sym(n) for n in ("Delta_C", "z", "t", "xdot", "v", "F"))
    theta_next, delta_next, eps_n = _inverse_update_expressions([theta[i] for i in range(k)], delta_c, z, t, xdot,
                                                                voltage, force, settings, h)
    return ca.Function("inverse_model_update", [theta, delta_c, z, t, xdot, voltage, force],
                       [ca.vertcat(*theta_next), delta_next, eps_n],
                       ["theta", "Delta_C", "z", "t", "xdot", "v", "F"], ["theta_next", "Delta_next", "eps_n"])


def inverse_model_update(theta, delta_c, z, t, xdot, voltage, force, settings: InverseModelSettings, h: float):
    """One sample of the normalised inverse-model laws (4.92-4.96).

    Parameters
    ----------
    theta : list
        ``theta_C`` in original units.
    delta_c : scalar
        ``Delta_C`` estimate.
    z : scalar
        Internal state (4.88) of the sample.
    t : scalar
        Time (s) in ``a + b t``.
    xdot, voltage, force : scalar
        Velocity, applied voltage and measured force of the sample.

    Returns
    -------
    theta_next : list
    delta_next : scalar
    eps_n : scalar
        Normalised identification error ``eps_CN`` (4.93 over ``N_C``).
    """
    k = settings.n_terms
    fun = _inverse_update_function(settings, float(h))
    theta_vec = ca.vertcat(*theta) if isinstance(theta, (list, tuple)) and _is_symbolic(*theta) else theta
    out = fun(theta_vec, delta_c, z, t, xdot, voltage, force)
    return [_numeric(out[0][i]) for i in range(k)], _numeric(out[1]), _numeric(out[2])


class InverseModelInverse:
    """Adaptive inverse damper control via inverse modelling (eq. 4.31-4.44, 4.87-4.99).

    State ``[theta_C (10), Delta_C, z, xdot_prev, v_prev, t]``.
    """

    state_names: ClassVar[tuple]

    def __init__(self, settings: InverseModelSettings | None = None):
        self.settings = InverseModelSettings() if settings is None else settings
        if not isinstance(self.settings, InverseModelSettings):
            raise InputError(f"settings: expected InverseModelSettings, got {type(self.settings).__name__}")
        k = self.settings.n_terms
        self.n_states = k + 5
        self.state_names = (*(f"h_{i + 1}" for i in range(k)), "Delta_C", "z", "xdot_prev", "v_prev", "t")

    def __repr__(self):
        return f"InverseModelInverse({self.settings!r})"

    def initial_state(self) -> np.ndarray:
        """``[theta_C(0), Delta_C(0), 0, 0, 0, 0]``."""
        return np.concatenate([self.settings.initial_theta(), [self.settings.delta0, 0.0, 0.0, 0.0, 0.0]])

    def step(self, state, force_desired, xdot, force_measured, h: float = 1e-3):
        """Update with the previous sample, then ``v = sat(theta_C^T phi_A)`` (4.97-4.99)."""
        k = self.settings.n_terms
        x = _entries(state, self.n_states)
        theta, delta_c, z, xdot_prev, v_prev, t = x[:k], x[k], x[k + 1], x[k + 2], x[k + 3], x[k + 4]
        theta, delta_c, _ = inverse_model_update(theta, delta_c, z, t, xdot_prev, v_prev, force_measured,
                                                 self.settings, h)
        z = lugre_z_next(z, xdot_prev, self.settings.a_0, h)
        phi_a = inverse_regressor(force_desired, xdot, z, self.settings)
        voltage = _sat(sum(t_ * p for t_, p in zip(theta, phi_a)), self.settings.v_max)
        like = state if _is_symbolic(state) else next((v for v in (force_desired, xdot, force_measured)
                                                      if _is_symbolic(v)), state)
        return _pack([*theta, delta_c, z, xdot, voltage, t + h], like), _numeric(voltage)

    def estimates(self, state_trajectory) -> dict[str, np.ndarray]:
        """``h_1..h_10`` (original units), ``Delta_C`` and ``z``."""
        x = _trajectory(state_trajectory, self.n_states)
        k = self.settings.n_terms
        return {name: x[i] for i, name in enumerate(self.state_names[:k + 2])}


# ============================================================================================ simple laws
class PassiveVoltage:
    """A constant voltage (passive low at 0 V, passive high at ``V_max``); ``n_states = 0``."""

    n_states: ClassVar[int] = 0
    state_names: ClassVar[tuple] = ()

    def __init__(self, voltage: float):
        self.voltage = require_nonnegative("voltage", voltage)

    def __repr__(self):
        return f"PassiveVoltage({self.voltage!r})"

    def initial_state(self) -> np.ndarray:
        """The empty state."""
        return np.zeros(0)

    def step(self, state, force_desired, xdot, force_measured, h: float = 1e-3):
        """``(state, voltage)`` with the constant voltage."""
        return empty_state(state, force_desired, xdot, force_measured), self.voltage

    def estimates(self, state_trajectory) -> dict[str, np.ndarray]:
        """No estimates (``{}``)."""
        return {}


class ClippedOptimal:
    """Clipped-optimal voltage selection (eq. 2.48): ``v = V_max H((F_A - F_MR) F_MR)``, ``H(0) = 0``.

    ``F_MR`` is the measured force of the previous sample; ``n_states = 0``.
    """

    n_states: ClassVar[int] = 0
    state_names: ClassVar[tuple] = ()

    def __init__(self, v_max: float = THESIS_DAMPER.v_max):
        self.v_max = require_positive("v_max", v_max, "V")

    def __repr__(self):
        return f"ClippedOptimal({self.v_max!r})"

    def initial_state(self) -> np.ndarray:
        """The empty state."""
        return np.zeros(0)

    def step(self, state, force_desired, xdot, force_measured, h: float = 1e-3):
        """``(state, voltage)`` by eq. 2.48."""
        voltage = ca.if_else((force_desired - force_measured) * force_measured > 0, self.v_max, 0.0)
        return empty_state(state, force_desired, xdot, force_measured), _numeric(voltage)

    def estimates(self, state_trajectory) -> dict[str, np.ndarray]:
        """No estimates (``{}``)."""
        return {}


# ============================================================================================ rollout
@dataclass(frozen=True)
class DamperLawRun:
    """A damper law driving a damper along an imposed velocity record.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times (s).
    xdot, force_desired : ndarray (N,)
        Imposed velocity (m/s) and demanded force (N).
    voltage, force : ndarray (N,)
        Voltage the law chose and damper force it produced (N) at each sample.
    law_states : ndarray (n_law, N)
        Law state after each sample's step.
    """

    t: np.ndarray
    xdot: np.ndarray
    force_desired: np.ndarray
    voltage: np.ndarray
    force: np.ndarray
    law_states: np.ndarray

    @property
    def diverged(self) -> bool:
        """True when a force, voltage or law state became NaN or infinite (an adaptive law blew up)."""
        return not (np.all(np.isfinite(self.force)) and np.all(np.isfinite(self.voltage))
                    and np.all(np.isfinite(self.law_states)))


def _law_damper_step(law, damper, h: float) -> ca.Function:
    nl, nd = law.n_states, damper.n_states
    x = ca.SX.sym("x", nl + nd + 1)
    u = ca.SX.sym("u", 2)
    force_desired, xdot = u[0], u[1]
    law_state, damper_state, force_prev = x[:nl], x[nl:nl + nd], x[nl + nd]
    law_next, voltage = law.step(law_state, force_desired, xdot, force_prev, h)
    damper_next, force = damper.step(damper_state, xdot, voltage, h)
    return ca.Function("law_damper_step", [x, u],
                       [ca.vertcat(law_next, damper_next, force), ca.vertcat(voltage, force)],
                       ["x", "u"], ["x_next", "y"])


def simulate_damper_law(law, damper, force_desired, xdot, h: float = 1e-3, compile: bool = True) -> DamperLawRun:
    """Run ``law`` on ``damper`` for imposed velocity and demanded-force records: one ``mapaccum`` call.

    At sample ``k`` the law sees ``F_A[k]``, ``xdot[k]`` and the damper force of sample ``k - 1``, as in
    the suspension loop. ``compile=False`` evaluates in CasADi's virtual machine (no C compiler run: for
    one-off records the compilation, ~1 s, costs more than it saves).
    """
    from workbench.compile import evaluate
    from workbench.simulation import compiled_discrete_rollout, discrete_rollout

    xdot = np.asarray(xdot, dtype=float).ravel()
    force_desired = np.broadcast_to(np.asarray(force_desired, dtype=float), xdot.shape).astype(float)
    if xdot.size < 1 or not (np.all(np.isfinite(xdot)) and np.all(np.isfinite(force_desired))):
        raise InputError("xdot, force_desired: expected non-empty records of finite values")
    h = require_positive("h", h, "s")
    step = _law_damper_step(law, damper, h)
    n = xdot.size
    fun = compiled_discrete_rollout(step, n, "damper_law_rollout") if compile else discrete_rollout(
        step, n, "damper_law_rollout")
    x_init = np.concatenate([law.initial_state(), damper.initial_state(), [0.0]])
    x_next, y = evaluate(fun, x_init, np.vstack([force_desired, xdot]))
    return DamperLawRun(t=np.arange(n) * h, xdot=xdot, force_desired=force_desired, voltage=y[0], force=y[1],
                        law_states=np.asarray(x_next)[:law.n_states])
