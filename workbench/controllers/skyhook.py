"""Adaptive skyhook force laws of the suspension (thesis 2.2.2, eq. 2.22-2.28, and 4.6.1, eq. 4.55-4.65).

Both laws make the sprung mass follow the reference dynamics (2.22 = 4.55)

    zs'' + 2 zeta omega zs' + omega^2 (zs - zu) = 0,

through the control error (2.23 = 4.56) ``xi = zs' + q`` with the filter state
``q = omega^2 / (s + 2 zeta omega) (zs - zu)``, i.e. ``q' = -2 zeta omega q + omega^2 x``, ``x = zs - zu``.
The filtered derivative of the deflection that appears in the regressors is then the algebraic signal
``w = (s + 2 zeta omega)^-1 omega^2 s x = q' = omega^2 x - 2 zeta omega q``: no signal is differentiated.

:class:`SkyhookActive` (2.25-2.28), for an ideal actuator: ``F_A = kappa xi - theta_S^T phi_S`` with
``theta_S = [Ms, Cs, Ks]`` and ``phi_S = [-w, x', x]``, adapted by
``theta_S' = -Gamma_S phi_S xi - sigma_S Gamma_S theta_S``. The error equation is
``Ms xi' = -kappa xi + theta_tilde^T phi_S`` (2.30), so ``kappa`` is a damping (N s/m).

:class:`AdaptiveSkyhook` (4.61-4.65), for a semi-active damper whose force ``F_MR`` cannot follow ``F_A``:
``F_A = (kappa xi - theta_1^T phi_1 + w) / theta_2`` with ``theta_1 = [Cs/Ms, Ks/Ms]``, ``phi_1 = [x', x]``,
``theta_2 = 1/Ms``; the auxiliary error ``chi' = -kappa chi + theta_2 (F_A - F_MR)`` (4.62) and
``xi_tilde = xi - chi`` (4.63) give the error equation ``xi_tilde' = -kappa xi_tilde + theta1_tilde^T
phi_1 + theta2_tilde F_MR`` whatever ``F_MR`` is, and the laws (4.64)-(4.65) adapt on ``xi_tilde`` and the
*measured* ``F_MR``. Here ``kappa`` is a rate (1/s). A projection keeps ``theta_2`` in
``[theta_2_min, theta_2_max]`` (the thesis asks for "some type of parameter projection" so that the
division in 4.61 stays defined, without giving one).

An optional relative damping ``beta`` of the reference (ours; 0 = the thesis) keeps part of the suspension's
damping instead of cancelling it: see :class:`ReferenceDynamics` for why the active law needs it.

Discrete time
-------------
The laws are digital controllers at the rollout's step ``h`` (1 kHz): at sample ``k`` the force is
computed from the measurements at ``t_k`` and the states ``q, theta, chi`` are advanced by one forward
Euler step of their differential equations. The projection is that of the Euler step onto the interval
(``theta_2+ = min(max(theta_2 + h rate, theta_2_min), theta_2_max)``), which never moves the estimate
farther from a true value inside the interval. ``F_MR`` is the force the damper applied during the
previous sample (``meas['force_measured']``; the one in 4.62 is paired with the ``F_A`` of that same
sample, kept in the law state, so with an ideal actuator ``chi`` stays exactly 0).

Every ``step`` works on floats/numpy values (returns a numpy state and a float force) and on CasADi
SX/MX (returns a column and a scalar expression); only CasADi operations are used.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.compile import compiled
from workbench.errors import InputError, require_nonnegative, require_positive
from workbench.plants.mr_damper import _entries, _is_symbolic  # shared float/CasADi state helpers

MEAS_KEYS = ("deflection", "xdot", "zs_dot")
"""Keys of the measurement dict both laws read (``AdaptiveSkyhook`` also reads ``'force_measured'``)."""


def _require_vector(name: str, value, n: int, unit: str) -> tuple[float, ...]:
    try:
        entries = tuple(value)
    except TypeError:
        raise InputError(f"{name}: expected a sequence of {n} positive numbers ({unit}), got {value!r}") from None
    if len(entries) != n:
        raise InputError(f"{name}: expected {n} entries ({unit}), got {len(entries)}")
    return tuple(require_positive(f"{name}[{i}]", v, unit) for i, v in enumerate(entries))


def _require_initial_estimates(owner: str, value) -> tuple[float, float, float]:
    """``(Ms, Cs, Ks)`` of ``owner.initial`` as floats: ``Ms`` > 0 (kg), ``Cs`` >= 0 (N s/m), ``Ks`` >= 0 (N/m)."""
    try:
        initial = tuple(value)
    except TypeError:
        raise InputError(f"{owner}.initial: expected (Ms, Cs, Ks), got {value!r}") from None
    if len(initial) != 3:
        raise InputError(f"{owner}.initial: expected 3 entries (Ms, Cs, Ks), got {len(initial)}")
    return (require_positive(f"{owner}.initial Ms", initial[0], "kg"),
            require_nonnegative(f"{owner}.initial Cs", initial[1], "N s/m"),
            require_nonnegative(f"{owner}.initial Ks", initial[2], "N/m"))


def _measurement(meas, key: str):
    try:
        return meas[key]
    except (KeyError, TypeError):
        raise InputError(f"meas: the skyhook law needs the measurement {key!r} (keys given: "
                         f"{', '.join(map(str, meas)) if isinstance(meas, dict) else type(meas).__name__})") from None


def _finish(values: list, force, symbolic: bool):
    """State and force as CasADi expressions (symbolic input) or a numpy array and a float."""
    if symbolic:
        return ca.vertcat(*values), force
    return np.array([float(ca.DM(v)) for v in values], dtype=float), float(ca.DM(force))


def _trajectory(state_trajectory, n: int) -> np.ndarray:
    """``(n, N)`` array from a law-state trajectory given as ``(n, N)`` or ``(N, n)``."""
    values = np.asarray(state_trajectory, dtype=float)
    if values.ndim == 1 and values.size == n:
        values = values.reshape(n, 1)
    if values.ndim != 2 or n not in values.shape:
        raise InputError(f"state_trajectory: expected shape ({n}, N) or (N, {n}), got {values.shape}")
    return values if values.shape[0] == n else values.T


@dataclass(frozen=True)
class ReferenceDynamics:
    """Reference dynamics of the sprung mass (eq. 2.22 = 4.55); the thesis gives neither number.

    With ``beta = 0`` (the default) this is the thesis' ``zs'' + 2 zeta omega zs' + omega^2 x = 0``. An optional
    relative damping ``beta`` (ours) extends the control error to ``xi = zs' + beta x + q``, i.e. the reference
    ``zs'' + 2 zeta omega zs' + beta x' + (omega^2 + 2 zeta omega beta) x = 0``: the laws then leave a relative
    damping ``Ms beta`` between the masses instead of cancelling all of ``Cs``. The thesis' law cancels it
    (``- Cs_hat x'`` in 2.25 and 4.61), which leaves the wheel-hop mode of the thesis car with a damping ratio
    of 0.003 when ``Cs_hat = Cs`` and unstable when ``Cs_hat`` exceeds ``Cs`` by about 21 N s/m (an ideal
    actuator only; a semi-active damper cannot inject energy). The regressors stay linear in the parameters
    (``w`` becomes ``w + beta x'``), so eq. 2.28 and 4.64-4.65 and their proofs are unchanged.

    Attributes
    ----------
    omega : float
        Natural frequency ``omega`` (rad/s). Default 5.1 rad/s = 0.81 Hz, the body mode of the passive
        thesis car (``sqrt(Ks/Ms)``): the reference keeps the body's frequency and changes its damping.
    zeta : float
        Damping ratio ``zeta`` of the reference (default 0.7, a well-damped body mode).
    beta : float
        Relative damping rate (1/s), >= 0; 0 is the thesis' reference.
    """

    omega: float = 5.1
    zeta: float = 0.7
    beta: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "omega", require_positive("ReferenceDynamics.omega", self.omega, "rad/s"))
        object.__setattr__(self, "zeta", require_positive("ReferenceDynamics.zeta", self.zeta, ""))
        object.__setattr__(self, "beta", require_nonnegative("ReferenceDynamics.beta", self.beta, "1/s"))

    def filter_step(self, q, deflection, h: float):
        """Forward-Euler step of ``q' = -2 zeta omega q + omega^2 x`` (the filter of eq. 2.23 = 4.56)."""
        return q + h * (self.omega ** 2 * deflection - 2 * self.zeta * self.omega * q)

    def control_error(self, q, deflection, zs_dot):
        """``xi = zs' + beta x + q`` (eq. 2.23 = 4.56 for ``beta = 0``)."""
        return zs_dot + self.beta * deflection + q

    def filtered_rate(self, q, deflection, xdot):
        """``xi' - zs'' = omega^2 x - 2 zeta omega q + beta x'`` (``(s + 2 zeta omega)^-1 omega^2 s x`` of 2.27, 4.57)."""
        return self.omega ** 2 * deflection - 2 * self.zeta * self.omega * q + self.beta * xdot


@dataclass(frozen=True)
class SkyhookActiveSettings:
    """Adaptive skyhook for an ideal (active) actuator, eq. 2.22-2.28. The thesis gives no numbers.

    Attributes
    ----------
    reference : ReferenceDynamics
        ``omega, zeta`` of eq. 2.22, and ``beta``: default 0.4 1/s (ours; the thesis' 2.22 is ``beta = 0``).
        With an ideal actuator the thesis' law cancels all of ``Cs`` and leaves the wheel hop with a damping
        ratio of 0.003 and unstable once ``Cs_hat > Cs + 21`` N s/m, which the adaptation reaches on some
        roads (study ``suspension-skyhook``); ``beta = 0.4`` keeps ``Ms beta`` = 200 N s/m between the masses
        (wheel-hop damping ratio 0.028) and changes the body mode little (0.79 -> 0.83 Hz).
    kappa : float
        ``kappa`` of eq. 2.25 (N s/m): the error ``xi`` decays at ``kappa / Ms``. Default 3000 N s/m, a time
        constant of 0.17 s at the thesis' ``Ms``, well inside the 10 s adaptation window.
    gamma : tuple of 3 float
        Diagonal of ``Gamma_S`` (eq. 2.28) for ``(Ms, Cs, Ks)``. Averaging the error equation
        ``Ms xi' = -kappa xi + theta_tilde^T phi`` gives ``theta_tilde' ~ -Gamma E[phi phi^T] theta_tilde / kappa``;
        the default is ``Gamma_i = lambda kappa / E[phi_i^2]`` with ``lambda = 2`` 1/s and the regressor mean squares
        of the thesis car on the 0.05 m/s road (``-w``: 0.0117 (m/s^2)^2, ``x'``: 3.0e-3 (m/s)^2, ``x``: 6.2e-5 m^2).
        On six roads of the study this puts Ms, Cs, Ks within 3 % of the truth at the end of the 10 s adaptation
        window (``lambda = 1``: 6 % and 12 %), at the price of a few per cent of bias at the end from the
        fluctuation of the estimates (Cs -5 % at 50 s; -3 % with ``lambda = 1``).
    sigma : float
        sigma-modification ``sigma_S`` (units of 1/Gamma per second), >= 0; the thesis requires it positive for
        Theorem 2.2's bound. It biases estimate ``i`` by about the fraction ``sigma kappa / E[phi_i^2]``
        (the leakage ``sigma Gamma_i`` against the averaged adaptation rate ``Gamma_i E[phi_i^2] / kappa``),
        whatever ``Gamma``; that is largest for ``Ks`` (``E[x^2]`` = 6.2e-5 m^2). Default 1e-10: at most
        0.5 % bias.
    initial : tuple of 3 float
        Initial estimates ``(Ms, Cs, Ks)`` (kg, N s/m, N/m). Default (300, 1000, 2e4): 40 % low, 2.5x and
        1.5x the thesis car, so convergence is visible.
    """

    reference: ReferenceDynamics = ReferenceDynamics(beta=0.4)
    kappa: float = 3000.0
    gamma: tuple[float, float, float] = (5.2e5, 2.0e6, 9.6e7)
    sigma: float = 1e-10
    initial: tuple[float, float, float] = (300.0, 1000.0, 2.0e4)

    def __post_init__(self):
        if not isinstance(self.reference, ReferenceDynamics):
            raise InputError(f"SkyhookActiveSettings.reference: expected ReferenceDynamics, got {type(self.reference).__name__}")
        object.__setattr__(self, "kappa", require_positive("SkyhookActiveSettings.kappa", self.kappa, "N s/m"))
        object.__setattr__(self, "gamma", _require_vector("SkyhookActiveSettings.gamma", self.gamma, 3, "adaptation gain"))
        object.__setattr__(self, "sigma", require_nonnegative("SkyhookActiveSettings.sigma", self.sigma, "1/s"))
        object.__setattr__(self, "initial", _require_initial_estimates("SkyhookActiveSettings", self.initial))


@dataclass(frozen=True)
class AdaptiveSkyhookSettings:
    """Adaptive skyhook for a semi-active damper with the auxiliary error chi, eq. 4.55-4.65.

    The thesis gives no numbers; the defaults are chosen (and recorded by the studies) as follows.

    Attributes
    ----------
    reference : ReferenceDynamics
        ``omega, zeta`` of eq. 4.55.
    kappa : float
        ``kappa`` of eq. 4.61-4.62 (1/s): rate of ``xi_tilde`` and ``chi``. Default 6 1/s, the same
        closed-loop rate as :class:`SkyhookActiveSettings`' 3000 N s/m at the thesis' ``Ms``.
    gamma_1 : tuple of 2 float
        Diagonal of ``Gamma_S1`` (eq. 4.64) for ``(Cs/Ms, Ks/Ms)``. Averaging the error equation
        ``xi_tilde' = -kappa xi_tilde + theta_tilde^T psi``, ``psi = [x', x, F_MR]``, gives
        ``theta_tilde' ~ -Gamma E[psi psi^T] theta_tilde / kappa``; the defaults are ``Gamma_i = lambda_i kappa /
        E[psi_i^2]`` with the mean squares of the thesis car on the 0.05 m/s road (``x'``: 4.9e-3 (m/s)^2, ``x``:
        9.9e-5 m^2, ``F_MR``: 1.04e4 N^2) and ``lambda = 4`` 1/s for ``theta_S1``, 2 1/s for ``theta_S2``. ``F_MR`` is
        strongly correlated with ``x`` (the law cancels the spring: correlation -0.9), so the slowest averaged
        direction is about 10 times slower than ``lambda``. Trials on three roads with either damper law: Ms, Ks
        within 3 % and Cs within 11 % at the end of the 10 s adaptation window (``lambda = 2`` for both: 30-40 %
        on Ms); a larger ``gamma_2`` converges faster but leaves a bias (twice the default: Ms +9 %, Cs +20 % on a
        0-3.5 Hz road with a clipped actuator) from the fluctuation of the estimates.
    gamma_2 : float
        ``gamma_S2`` of eq. 4.65 (see ``gamma_1``).
    sigma_1, sigma_2 : float
        sigma-modifications ``sigma_S1, sigma_S2`` (>= 0); bias fraction ``sigma kappa / E[psi_i^2]`` as for
        :class:`SkyhookActiveSettings`. Defaults 1e-7 (0.6 % on ``Ks/Ms``) and 1 (0.06 % on ``1/Ms``).
    initial : tuple of 3 float
        Initial suspension estimates ``(Ms, Cs, Ks)``; ``theta_1(0) = (Cs/Ms, Ks/Ms)``, ``theta_2(0) = 1/Ms``.
        Default (300, 1000, 2e4), as for the active law.
    theta_2_min, theta_2_max : float
        Projection interval of ``theta_2 = 1/Ms`` (1/kg): keeps it away from zero (``Ms`` estimate at most
        ``1/theta_2_min``) and bounded (``Ms`` at least ``1/theta_2_max``). Default 1/5000 and 1/50 1/kg:
        a quarter car is between 50 kg and 5 t.
    """

    reference: ReferenceDynamics = ReferenceDynamics()
    kappa: float = 6.0
    gamma_1: tuple[float, float] = (4.88e3, 2.44e5)
    gamma_2: float = 1.16e-3
    sigma_1: float = 1e-7
    sigma_2: float = 1.0
    initial: tuple[float, float, float] = (300.0, 1000.0, 2.0e4)
    theta_2_min: float = 1.0 / 5000.0
    theta_2_max: float = 1.0 / 50.0

    def __post_init__(self):
        name = "AdaptiveSkyhookSettings"
        if not isinstance(self.reference, ReferenceDynamics):
            raise InputError(f"{name}.reference: expected ReferenceDynamics, got {type(self.reference).__name__}")
        object.__setattr__(self, "kappa", require_positive(f"{name}.kappa", self.kappa, "1/s"))
        object.__setattr__(self, "gamma_1", _require_vector(f"{name}.gamma_1", self.gamma_1, 2, "adaptation gain"))
        object.__setattr__(self, "gamma_2", require_positive(f"{name}.gamma_2", self.gamma_2, "adaptation gain"))
        object.__setattr__(self, "sigma_1", require_nonnegative(f"{name}.sigma_1", self.sigma_1, "1/s"))
        object.__setattr__(self, "sigma_2", require_nonnegative(f"{name}.sigma_2", self.sigma_2, "1/s"))
        initial = _require_initial_estimates(name, self.initial)
        object.__setattr__(self, "initial", initial)
        low = require_positive(f"{name}.theta_2_min", self.theta_2_min, "1/kg")
        high = require_positive(f"{name}.theta_2_max", self.theta_2_max, "1/kg")
        if not low < high:
            raise InputError(f"{name}.theta_2_min must be below theta_2_max, got {low!r} >= {high!r}")
        if not low <= 1.0 / initial[0] <= high:
            raise InputError(f"{name}.initial Ms = {float(initial[0])!r} kg is outside the projection interval "
                             f"[1/theta_2_max, 1/theta_2_min] = [{1 / high:.6g}, {1 / low:.6g}] kg")
        object.__setattr__(self, "theta_2_min", low)
        object.__setattr__(self, "theta_2_max", high)


class _ForceLaw:
    """Shared plumbing: a CasADi Function of one step and its compiled form."""

    n_states: int
    state_names: tuple[str, ...]
    needs: tuple[str, ...]

    def step_function(self, h: float = 1e-3) -> ca.Function:
        """One step as ``F(state, deflection, xdot, zs_dot, force_measured) -> (state_next, force)``."""
        h = require_positive("h", h, "s")
        state = ca.SX.sym("state", self.n_states)
        inputs = {key: ca.SX.sym(key) for key in (*MEAS_KEYS, "force_measured")}
        state_next, force = self.step(state, inputs, h)
        return ca.Function(f"{type(self).__name__.lower()}_step", [state, *inputs.values()], [state_next, force],
                           ["state", *inputs], ["state_next", "force"])

    def compiled_step(self, h: float = 1e-3) -> ca.Function:
        """:meth:`step_function` compiled to C (:func:`workbench.compile.compiled`; VM fallback)."""
        fun = self.step_function(h)
        return compiled(fun, key=fun.serialize())

    def control_error(self, state_trajectory, deflection, zs_dot) -> np.ndarray:
        """``xi = zs' + beta x + q`` (eq. 2.23 = 4.56) along a law-state trajectory (m/s).

        ``q`` is the first entry of both laws' states; for :class:`AdaptiveSkyhook`, ``xi - chi`` is the
        modified error 4.63.
        """
        values = _trajectory(state_trajectory, self.n_states)
        return self.settings.reference.control_error(values[0], np.asarray(deflection, dtype=float),
                                                     np.asarray(zs_dot, dtype=float))


class SkyhookActive(_ForceLaw):
    """Adaptive skyhook force law for an ideal actuator (eq. 2.22-2.28).

    Law state ``[q, Ms_hat, Cs_hat, Ks_hat]``: the reference filter of eq. 2.23 and ``theta_S_hat`` (2.26).

    Parameters
    ----------
    settings : SkyhookActiveSettings
    """

    n_states = 4
    state_names = ("q", "Ms_hat", "Cs_hat", "Ks_hat")
    needs = MEAS_KEYS

    def __init__(self, settings: SkyhookActiveSettings = SkyhookActiveSettings()):
        if not isinstance(settings, SkyhookActiveSettings):
            raise InputError(f"SkyhookActive: settings must be SkyhookActiveSettings, got {type(settings).__name__}")
        self.settings = settings

    def initial_state(self) -> np.ndarray:
        """``[0, Ms0, Cs0, Ks0]``."""
        return np.array([0.0, *self.settings.initial])

    def step(self, state, meas, h: float):
        """Force ``F_A`` (2.25) at this sample and the states one sample later (2.23, 2.28, forward Euler).

        Parameters
        ----------
        state : array_like of 4 or casadi column
            ``[q, Ms_hat, Cs_hat, Ks_hat]``.
        meas : dict
            ``'deflection'`` (zs - zu, m), ``'xdot'`` (zs' - zu', m/s), ``'zs_dot'`` (m/s); others ignored.
        h : float
            Sampling interval (s).

        Returns
        -------
        state_next, force
            Force (N) positive resisting extension (the sprung mass feels ``-F_A``).
        """
        s = self.settings
        x, xdot, zs_dot = (_measurement(meas, key) for key in MEAS_KEYS)
        q, Ms_hat, Cs_hat, Ks_hat = _entries(state, self.n_states)
        xi = s.reference.control_error(q, x, zs_dot)                  # 2.23
        w = s.reference.filtered_rate(q, x, xdot)
        phi = (-w, xdot, x)                                           # 2.27
        theta = (Ms_hat, Cs_hat, Ks_hat)
        force = s.kappa * xi - sum(t * p for t, p in zip(theta, phi))  # 2.25
        theta_next = [t + h * (-g * p * xi - s.sigma * g * t) for t, g, p in zip(theta, s.gamma, phi)]  # 2.28
        symbolic = _is_symbolic(state, x, xdot, zs_dot)
        return _finish([s.reference.filter_step(q, x, h), *theta_next], force, symbolic)

    def estimates(self, state_trajectory) -> dict[str, np.ndarray]:
        """Suspension estimates ``Ms, Cs, Ks`` (kg, N s/m, N/m) along a law-state trajectory ``(4, N)``."""
        values = _trajectory(state_trajectory, self.n_states)
        return {"Ms": values[1], "Cs": values[2], "Ks": values[3]}


class AdaptiveSkyhook(_ForceLaw):
    """Adaptive skyhook for a semi-active damper with the auxiliary error chi (eq. 4.55-4.65).

    Law state ``[q, theta_11, theta_12, theta_2, chi, F_A_prev]``: the reference filter (4.56),
    ``theta_1_hat = (Cs/Ms, Ks/Ms)`` (4.58), ``theta_2_hat = 1/Ms`` (4.60), the auxiliary error ``chi``
    (4.62) and the force demanded during the previous sample (paired with the measured ``F_MR`` of that
    sample in 4.62).

    Parameters
    ----------
    settings : AdaptiveSkyhookSettings
    """

    n_states = 6
    state_names = ("q", "theta_S1_1", "theta_S1_2", "theta_S2", "chi", "force_previous")
    needs = (*MEAS_KEYS, "force_measured")

    def __init__(self, settings: AdaptiveSkyhookSettings = AdaptiveSkyhookSettings()):
        if not isinstance(settings, AdaptiveSkyhookSettings):
            raise InputError(f"AdaptiveSkyhook: settings must be AdaptiveSkyhookSettings, got {type(settings).__name__}")
        self.settings = settings

    def initial_state(self) -> np.ndarray:
        """``[0, Cs0/Ms0, Ks0/Ms0, 1/Ms0, 0, 0]``."""
        Ms0, Cs0, Ks0 = self.settings.initial
        return np.array([0.0, Cs0 / Ms0, Ks0 / Ms0, 1.0 / Ms0, 0.0, 0.0])

    def step(self, state, meas, h: float):
        """Force ``F_A`` (4.61) at this sample and the states one sample later (4.56, 4.62-4.65).

        Parameters
        ----------
        state : array_like of 6 or casadi column
            ``[q, theta_11, theta_12, theta_2, chi, F_A_prev]``.
        meas : dict
            ``'deflection'``, ``'xdot'``, ``'zs_dot'`` at this sample and ``'force_measured'``, the damper force
            ``F_MR`` (N) applied during the previous sample.
        h : float
            Sampling interval (s).

        Returns
        -------
        state_next, force
            ``F_A`` (N), positive resisting extension.
        """
        s = self.settings
        x, xdot, zs_dot = (_measurement(meas, key) for key in MEAS_KEYS)
        force_measured = _measurement(meas, "force_measured")
        q, theta_11, theta_12, theta_2, chi, force_previous = _entries(state, self.n_states)
        xi = s.reference.control_error(q, x, zs_dot)                          # 4.56
        w = s.reference.filtered_rate(q, x, xdot)
        force = (s.kappa * xi - theta_11 * xdot - theta_12 * x + w) / theta_2  # 4.61
        xi_tilde = xi - chi                                                   # 4.63
        g11, g12 = s.gamma_1
        theta_11_next = theta_11 + h * (-g11 * xdot * xi_tilde - s.sigma_1 * g11 * theta_11)  # 4.64
        theta_12_next = theta_12 + h * (-g12 * x * xi_tilde - s.sigma_1 * g12 * theta_12)
        theta_2_raw = theta_2 + h * (-s.gamma_2 * xi_tilde * force_measured - s.sigma_2 * s.gamma_2 * theta_2)  # 4.65
        theta_2_next = ca.fmin(ca.fmax(theta_2_raw, s.theta_2_min), s.theta_2_max)  # projection
        chi_next = chi + h * (-s.kappa * chi + theta_2 * (force_previous - force_measured))  # 4.62
        symbolic = _is_symbolic(state, x, xdot, zs_dot, force_measured)
        values = [s.reference.filter_step(q, x, h), theta_11_next, theta_12_next, theta_2_next, chi_next, force]
        return _finish(values, force, symbolic)

    def estimates(self, state_trajectory) -> dict[str, np.ndarray]:
        """Estimates along a law-state trajectory ``(6, N)``.

        Returns
        -------
        dict
            ``Ms = 1/theta_2``, ``Cs = theta_11/theta_2``, ``Ks = theta_12/theta_2`` (kg, N s/m, N/m), and the
            adapted ``theta_S1_1`` (1/s), ``theta_S1_2`` (1/s^2), ``theta_S2`` (1/kg) and ``chi`` (m/s).
        """
        values = _trajectory(state_trajectory, self.n_states)
        theta_2 = values[3]
        return {"Ms": 1.0 / theta_2, "Cs": values[1] / theta_2, "Ks": values[2] / theta_2,
                "theta_S1_1": values[1], "theta_S1_2": values[2], "theta_S2": theta_2, "chi": values[4]}


def true_parameters(Ms: float, Cs: float, Ks: float) -> dict[str, float]:
    """The quantities the two laws estimate, for a car with ``Ms, Cs, Ks``: theta_S (2.24), theta_S1, theta_S2."""
    return {"Ms": Ms, "Cs": Cs, "Ks": Ks, "theta_S1_1": Cs / Ms, "theta_S1_2": Ks / Ms, "theta_S2": 1.0 / Ms}
