"""Adaptive GMS friction compensation (thesis 5.4-5.5) and the PD / PID baselines of 5.6.3.

Linearly parameterised GMS model (eq. 5.17-5.20)
------------------------------------------------
With the polynomial Stribeck approximator ``s*(v) = sum_j beta_j |v|^(j-1)`` (eq. 5.15) each of the
``N`` blocks is linear in its parameters: sticking, ``F_i = k_i omega_stick,i`` (eq. 5.17); slipping,
``F_i = theta_i,slip^T omega_slip`` with ``theta_i,slip = alpha_i [beta_1 .. beta_n]`` and
``omega_slip = sgn(v) [1, |v|, .., |v|^(n-1)]`` (eq. 5.18). With the indicators ``chi`` of each
block's state (eq. 5.19) ``F_f = theta^T omega`` plus the approximation and dynamic errors (eq. 5.20),
``theta = [k_1..k_N, theta_1,slip, .., theta_N,slip]`` (``N + N n`` parameters).

``omega_stick,i`` (eq. 5.17) is the velocity integrated since ``t_0``, the instant block ``i``
last stuck. Eq. 5.17 as printed, ``F_i = k_i omega_stick``, would restart the block's force from zero
at every velocity reversal; the GMS block keeps the force it had (eq. 5.3 integrates ``F_i' = k_i
v`` from it). That force is the block's slip force at its last slipping velocity ``v_last,i``, which
is again linear in ``theta``: so a sticking block is modelled as ``F_i = k_i omega_stick,i +
theta_i,slip^T omega_slip(v_last,i)`` and its slip regressor entries are ``omega_slip(v_last,i)``
(for a slipping block ``v_last,i = v``, eq. 5.18). With this the regressor form reproduces the GMS
force exactly when the Stribeck curve is the polynomial and the slip lag is instantaneous (``C ->
inf``; the lag is the thesis' ``delta_i,D``), as tests show for a constant level (for a level that
falls with speed and a fast lag the plant's printed break-away test fires at every reversal, see
study ``friction-control``); ``F-hat_f = theta-hat^T omega-hat`` (eq. 5.23) holds exactly. The
compensator runs the block logic on the *measured* velocity with its *own* estimates
(the ``chi-hat`` of eq. 5.23): a block sticks when the velocity goes through zero, and slips from
the next step on when ``F-hat_i`` points in the direction of motion and ``|F-hat_i|`` exceeds its
estimated level ``theta-hat_i,slip^T [1, |v|, ..]`` (``alpha_i s*(v)``), the discrete scheme of
:mod:`workbench.plants.friction` (see :func:`block_update` for the direction condition). It knows
neither the true ``C`` nor the exponential curve.

Control laws
------------
Velocity (eq. 5.21-5.33): ``e_v = x_d' - x'``, ``u = m-hat x_d'' + kappa_v e_v + F-hat_f + lambda``,
``lambda = Delta-hat eta_Delta tanh((a + b t) e_v)``, and

* ``m-hat' = gamma_m x_d'' e_v - sigma_m gamma_m m-hat`` (eq. 5.31 with ``e_v``: errata item 9,
  the printed ``e_2`` belongs to the position law),
* ``theta-hat' = Gamma_theta omega-hat e_v - sigma_theta Gamma_theta theta-hat`` (eq. 5.32),
* ``Delta-hat' = gamma_Delta |e_v| - sigma_Delta gamma_Delta Delta-hat`` (eq. 5.33).

Position (eq. 5.46-5.56): ``e_1 = x_d - x``, ``e_2 = e_1' + kappa_1 e_1``,
``u = m-hat x_d'' + kappa_1 e_2 + e_1 + m-hat kappa_1 e_1' + F-hat_f + lambda`` with ``e_2`` in
place of ``e_v`` in ``lambda`` and the laws, and ``m-hat' = gamma_m (x_d'' + kappa_1 e_1') e_2 - ..``.

PD (eq. 5.76, 5.78): ``u = k_P e_1 + k_D e_1'``; PID (eq. 5.79): ``+ k_I int e_1``. For velocity
tracking (5.76) the PD acts on the position error of the integrated desired velocity: with
``k_P = 4e4`` a law on the velocity error alone (``k_P e_v``) would be unstable at any usable step
(``h k_P / m = 4`` at ``h = 1e-4`` s), and ``k_D = 200 = kappa_v`` then is the same velocity gain as
the adaptive law's.

Choices the thesis does not give
--------------------------------
``"kappa_Delta = 2000"`` (eq. 5.75, 5.77) is not a symbol of the laws (errata item 10). It is
taken to be ``eta_Delta``: the text after eq. 5.66 states the condition ``eta_Delta > 1`` of eq.
5.64-5.66 as "``kappa_Delta > 1``", so the thesis' ``kappa_Delta`` is the robustifying gain
``eta_Delta``. The other adaptation gains (``gamma_m, Gamma_theta, gamma_Delta``, the three
``sigma``, ``a``, ``b``) are not given; :class:`AdaptiveSettings` holds ours. The slip parameters
span seven decades in SI units (``alpha beta_4 = -3e6`` against ``alpha beta_1 = 0.23``), so
``Gamma_theta`` and the sigma-modification act on scaled parameters ``theta-bar = D theta``
(``D`` = ``z_scale`` for the stick entries, ``v_scale^(j-1)`` for ``beta_j``), in which every entry
is of order 0.1-1 N: ``Gamma_theta = gamma D^-2`` and the leakage is ``sigma_theta gamma theta-hat``
(the thesis' law, eq. 5.32, written in ``theta-bar``; Theorem 5.1's proof is unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import casadi as ca
import numpy as np

from workbench.errors import InputError, require_positive

THESIS_KAPPA = 200.0
"""``kappa_v`` (eq. 5.75) and ``kappa_1`` (eq. 5.77)."""
THESIS_KAPPA_DELTA = 2000.0
"""The thesis' "kappa_Delta" (eq. 5.75, 5.77), taken to be ``eta_Delta``."""
THESIS_PD = (4.0e4, 200.0)
"""``k_P, k_D`` of eq. 5.76 and 5.78."""
THESIS_PID = (4.0e4, 4.0e5, 200.0)
"""``k_P, k_I, k_D`` of eq. 5.79."""
THESIS_ORDER = 4
"""Order ``n`` of the polynomial Stribeck approximator used by the compensator (5.6.2)."""


def _nonnegative(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not (math.isfinite(number) and number >= 0):
        raise InputError(f"{name} must be a finite number >= 0 (a negative rate makes the law unstable), "
                         f"got {value!r}")
    return number


@dataclass(frozen=True)
class AdaptiveSettings:
    """Gains of the adaptive compensators (velocity eq. 5.22-5.33, position eq. 5.48-5.56).

    Attributes
    ----------
    kappa : float
        ``kappa_v`` (eq. 5.22) or ``kappa_1`` (eq. 5.47-5.48), N s/m resp. 1/s; thesis 200. > 0.
    eta_Delta : float
        Robustifying gain ``eta_Delta`` of eq. 5.27 / 5.50, > 1; the thesis' "kappa_Delta = 2000".
    gamma_Delta : float
        Adaptation rate of ``Delta-hat`` (eq. 5.33 / 5.56), >= 0 (ours: 1).
    sigma_Delta : float
        Sigma-modification of ``Delta-hat``, >= 0 (ours: 1 s/m: ``Delta-hat`` settles at the mean
        ``|e| / sigma_Delta``, so ``eta_Delta Delta-hat`` is a few hundredths of a newton once the
        error is tens of micrometres per second; a larger robust term takes over the compensation
        and leaves the error too small to adapt on).
    a, b : float
        Slope ``a + b t`` of the ``tanh`` in eq. 5.27 (s/m, s/m/s); ``a > 0``, ``b >= 0`` (ours
        5e3 and 50: the boundary layer ``nu`` of eq. 5.41 is below 1e-6 m/s while ``eta_Delta
        Delta-hat (a + b t) h / m`` stays below 1, the discrete loop's limit, over the study's runs).
    gamma_m : float
        Adaptation rate of ``m-hat`` (eq. 5.31 / 5.54), >= 0 (ours 1e4).
    sigma_m : float
        Sigma-modification of ``m-hat``, >= 0 (ours 1e-6).
    gamma_stick : float
        Adaptation rate of the scaled stick parameters ``k_i z_scale`` (eq. 5.32), >= 0 (ours 1e4).
    gamma_slip : float
        Adaptation rate of the scaled slip parameters ``alpha_i beta_j v_scale^(j-1)``, >= 0 (ours
        1e4; study ``friction-control`` sweeps 1e3-1e5: a larger rate tracks better and identifies
        worse, and above about 1e7 the discrete laws blow up).
    sigma_theta : float
        Sigma-modification of ``theta-bar``, >= 0 (ours 1e-5: its bias ``sigma kappa / omega-bar^2``
        stays near 1 %).
    z_scale : float
        Scale of the stick regressors ``omega_stick`` (m), > 0 (ours 2.5e-5 m, about ``alpha_i s / k_i``).
    v_scale : float
        Velocity scale of the slip regressors (m/s), > 0 (ours 5e-3 m/s, the fitted range).
    robust : bool
        Apply ``lambda`` (False: the "no robustifying term" run, ``lambda = 0``).
    """

    kappa: float = THESIS_KAPPA
    eta_Delta: float = THESIS_KAPPA_DELTA
    gamma_Delta: float = 1.0
    sigma_Delta: float = 1.0
    a: float = 5.0e3
    b: float = 50.0
    gamma_m: float = 1.0e4
    sigma_m: float = 1.0e-6
    gamma_stick: float = 1.0e4
    gamma_slip: float = 1.0e4
    sigma_theta: float = 1.0e-5
    z_scale: float = 2.5e-5
    v_scale: float = 5.0e-3
    robust: bool = True

    def __post_init__(self):
        object.__setattr__(self, "kappa", require_positive("kappa", self.kappa, "(kappa_v / kappa_1)"))
        try:
            eta = float(self.eta_Delta)
        except (TypeError, ValueError):
            raise InputError(f"eta_Delta: expected a number, got {self.eta_Delta!r}") from None
        if not (math.isfinite(eta) and eta > 1):
            raise InputError(f"eta_Delta must be a finite number > 1 (eq. 5.41: the boundary layer exists only "
                             f"for eta_Delta > 1), got {self.eta_Delta!r}")
        object.__setattr__(self, "eta_Delta", eta)
        object.__setattr__(self, "a", require_positive("a", self.a, "s/m"))
        for name in ("gamma_Delta", "sigma_Delta", "b", "gamma_m", "sigma_m", "gamma_stick", "gamma_slip",
                     "sigma_theta"):
            object.__setattr__(self, name, _nonnegative(name, getattr(self, name)))
        for name, unit in (("z_scale", "m"), ("v_scale", "m/s")):
            object.__setattr__(self, name, require_positive(name, getattr(self, name), unit))
        if not isinstance(self.robust, bool):
            raise InputError(f"robust: expected True or False, got {self.robust!r}")

    def as_dict(self) -> dict:
        """Field name -> value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class PIDSettings:
    """Gains of the PD (eq. 5.76, 5.78) and PID (eq. 5.79) baselines, ``u = k_P e_1 + k_I int e_1 + k_D e_1'``.

    Attributes
    ----------
    k_P : float
        Proportional gain (N/m), > 0.
    k_I : float
        Integral gain (N/(m s)), >= 0 (0: PD).
    k_D : float
        Derivative gain (N s/m), > 0.
    """

    k_P: float = THESIS_PD[0]
    k_I: float = 0.0
    k_D: float = THESIS_PD[1]

    def __post_init__(self):
        object.__setattr__(self, "k_P", require_positive("k_P", self.k_P, "N/m"))
        object.__setattr__(self, "k_I", _nonnegative("k_I", self.k_I))
        object.__setattr__(self, "k_D", require_positive("k_D", self.k_D, "N s/m"))

    @property
    def name(self) -> str:
        """``'pd'`` or ``'pid'``."""
        return "pid" if self.k_I > 0 else "pd"

    def vector(self) -> np.ndarray:
        """``[k_P, k_I, k_D]``."""
        return np.array([self.k_P, self.k_I, self.k_D])


THESIS_PD_SETTINGS = PIDSettings()
THESIS_PID_SETTINGS = PIDSettings(k_P=THESIS_PID[0], k_I=THESIS_PID[1], k_D=THESIS_PID[2])


@dataclass(frozen=True)
class Estimates:
    """Parameter estimates of the compensator (the state of eq. 5.31-5.33).

    Attributes
    ----------
    m : float
        ``m-hat`` (kg).
    k : tuple of float
        ``k-hat_1..N`` (N/m): the stick parameters ``theta-hat_i,stick``.
    theta_slip : tuple of tuple of float
        ``theta-hat_i,slip`` per block (``N`` rows of ``n``; SI, ``alpha_i beta_j``).
    Delta : float
        ``Delta-hat`` (eq. 5.33).
    """

    m: float
    k: tuple[float, ...]
    theta_slip: tuple[tuple[float, ...], ...]
    Delta: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "m", require_positive("m", self.m, "kg"))
        k = tuple(float(v) for v in self.k)
        rows = tuple(tuple(float(v) for v in row) for row in self.theta_slip)
        if len(k) < 1 or len(rows) != len(k):
            raise InputError(f"theta_slip: expected one row per block ({len(k)} blocks), got {len(rows)}")
        if len({len(row) for row in rows}) != 1 or len(rows[0]) < 1:
            raise InputError("theta_slip: every block needs the same number (>= 1) of polynomial coefficients")
        values = np.array(k + sum(rows, ()))
        if not np.all(np.isfinite(values)):
            raise InputError("k, theta_slip: estimates must be finite")
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "theta_slip", rows)
        object.__setattr__(self, "Delta", _nonnegative("Delta", self.Delta))

    @property
    def n_blocks(self) -> int:
        """``N``."""
        return len(self.k)

    @property
    def order(self) -> int:
        """``n``, the polynomial order."""
        return len(self.theta_slip[0])

    @property
    def beta(self) -> np.ndarray:
        """``sum_i theta-hat_i,slip``: the estimated ``beta`` (Table 5.2, since ``sum alpha_i = 1``)."""
        return np.sum(np.array(self.theta_slip), axis=0)

    def theta(self) -> np.ndarray:
        """``theta-hat = [k_1..k_N, theta_1,slip.., theta_N,slip..]`` (eq. 5.23)."""
        return np.concatenate([self.k, np.ravel(self.theta_slip)])

    @classmethod
    def from_theta(cls, m: float, theta, n_blocks: int, Delta: float = 0.0) -> "Estimates":
        """Inverse of :meth:`theta`."""
        theta = np.asarray(theta, dtype=float).ravel()
        order, rest = divmod(theta.size - n_blocks, n_blocks)
        if rest or order < 1:
            raise InputError(f"theta: expected N + N n values for N = {n_blocks}, got {theta.size}")
        return cls(m, tuple(theta[:n_blocks]), tuple(map(tuple, theta[n_blocks:].reshape(n_blocks, order))), Delta)

    @classmethod
    def uniform(cls, m: float, k, beta, Delta: float = 0.0) -> "Estimates":
        """Estimates with equal block shares: ``theta_i,slip = beta / N`` (how Table 5.2's "Initial" reads)."""
        k = tuple(float(v) for v in k)
        beta = np.asarray(beta, dtype=float)
        return cls(m, k, tuple(tuple(beta / len(k)) for _ in k), Delta)


THESIS_INITIAL_BETA = (0.3, 0.0, 0.0, 0.0)
"""Table 5.2 "Initial" ``beta_1..4`` (sum over blocks)."""
THESIS_INITIAL_K = (1.5e4, 1.05e4, 0.75e4, 0.45e4)
"""Table 5.2 "Initial" ``k_1..4`` (N/m): 1.5 times the truth."""
INITIAL_MASS = 1.5
"""``m-hat(0)`` (kg): not in the thesis; 1.5 times the truth, like its initial ``k``."""


def thesis_initial_estimates() -> Estimates:
    """Table 5.2 "Initial" (``beta`` shared equally by the 4 blocks), ``m-hat(0) = 1.5`` kg, ``Delta-hat(0) = 0``."""
    return Estimates.uniform(INITIAL_MASS, THESIS_INITIAL_K, THESIS_INITIAL_BETA)


def true_theta(k, alpha, beta) -> np.ndarray:
    """``theta`` of eq. 5.20 from the physical parameters: ``[k_1..N, alpha_1 beta, .., alpha_N beta]``.

    Parameters
    ----------
    k, alpha : sequence of float
        Block stiffnesses (N/m) and shares (-).
    beta : sequence of float
        Polynomial Stribeck coefficients ``beta_1..n`` (SI).
    """
    k, alpha, beta = (np.asarray(v, dtype=float).ravel() for v in (k, alpha, beta))
    if k.size != alpha.size:
        raise InputError(f"alpha: expected {k.size} shares (one per k), got {alpha.size}")
    return np.concatenate([k, np.outer(alpha, beta).ravel()])


def check_order(beta, order: int) -> np.ndarray:
    """The fitted Stribeck coefficients as an array, or :class:`InputError` if their number is not ``order``."""
    beta = np.asarray(beta, dtype=float).ravel()
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise InputError(f"order must be an integer >= 1, got {order!r}")
    if beta.size != order:
        raise InputError(f"order: the compensator's polynomial order {order} does not match the {beta.size} fitted "
                         f"Stribeck coefficients (eq. 5.15 has n = order coefficients)")
    if not np.all(np.isfinite(beta)):
        raise InputError("beta: the fitted Stribeck coefficients must be finite")
    return beta


def parameter_scales(n_blocks: int, order: int, settings: AdaptiveSettings) -> np.ndarray:
    """``D`` with ``theta-bar = D theta`` (module notes): ``z_scale`` per stick entry, ``v_scale^(j-1)`` per slip
    entry."""
    slip = settings.v_scale ** np.arange(order)
    return np.concatenate([np.full(n_blocks, settings.z_scale), np.tile(slip, n_blocks)])


def adaptation_rates(n_blocks: int, order: int, settings: AdaptiveSettings) -> np.ndarray:
    """Diagonal of ``Gamma-bar`` (rates of the scaled parameters): ``gamma_stick`` then ``gamma_slip``."""
    return np.concatenate([np.full(n_blocks, settings.gamma_stick), np.full(n_blocks * order, settings.gamma_slip)])


# --------------------------------------------------------------------------------------------------
# Symbolic pieces (CasADi SX), used by workbench.friction_loop
# --------------------------------------------------------------------------------------------------


def slip_regressor(v, order: int):
    """``omega_slip = sgn(v) [1, |v|, .., |v|^(n-1)]`` (eq. 5.18) as a list of SX scalars."""
    speed, sign = ca.fabs(v), ca.sign(v)
    terms, power = [], 1
    for _ in range(order):
        terms.append(sign * power)
        power = power * speed
    return terms


def slip_level(theta_slip_i, v):
    """``theta_i,slip^T [1, |v|, .., |v|^(n-1)]`` (``alpha_i s*(v)``, eq. 5.15, 5.18)."""
    speed, level, power = ca.fabs(v), 0, 1
    for coefficient in theta_slip_i:
        level = level + coefficient * power
        power = power * speed
    return level


def block_update(dx, slip, v_last, v_prev, v, theta, n_blocks: int, order: int, h: float):
    """The compensator's block states after one step ``h`` at measured velocity ``v`` (``chi-hat`` of 5.23).

    A slipping block keeps slipping until the velocity goes through zero (``v_prev v <= 0``); it then
    sticks with ``omega_stick,i = 0`` and integrates the velocity, and slips again from the next step
    on when ``F-hat_i`` points in the direction of motion (``F-hat_i v > 0``) and ``|F-hat_i|`` exceeds
    its level ``theta-hat_i,slip^T [1, |v|, ..]``. (Without a slip lag the block's force equals its
    level when the velocity reverses, and ``|F-hat_i| > level`` alone would flip it to the new
    direction at once, skipping the presliding phase the GMS block goes through.)

    Parameters
    ----------
    dx, slip, v_last : list of SX
        Per block: ``omega_stick,i`` (velocity integrated since the block stuck, m), slip flag (0/1),
        and the velocity of its last slipping step (m/s).
    v_prev, v : SX
        Measured velocity at the previous and at this step (m/s).
    theta : list of SX
        ``theta-hat`` (SI), ``N + N n`` entries.
    n_blocks, order : int
        ``N`` and ``n``.
    h : float
        Step (s).

    Returns
    -------
    dx_next, slip_next, v_last_next : list of SX
        States for the next step.
    chi_slip : list of SX
        ``chi-hat_i,slip`` of this step (1 where the block was updated in slip mode).
    forces : list of SX
        ``F-hat_i`` of this step (N), equal to ``theta-hat^T omega-hat`` block by block.
    """
    crossed = v_prev * v <= 0
    dx_next, slip_next, v_last_next, chi_slip, forces = [], [], [], [], []
    for i in range(n_blocks):
        k_i = theta[i]
        theta_slip_i = theta[n_blocks + i * order:n_blocks + (i + 1) * order]
        slipping = ca.logic_and(slip[i] > 0.5, ca.logic_not(crossed))
        last = ca.if_else(slipping, v, v_last[i])
        stick_dx = ca.if_else(slipping, 0.0, dx[i] + h * v)
        onset = sum(th * w for th, w in zip(theta_slip_i, slip_regressor(last, order)))  # slip force when it stuck
        force = ca.if_else(slipping, onset, k_i * stick_dx + onset)
        breaks = ca.logic_and(force * v > 0, ca.fabs(force) > slip_level(theta_slip_i, v))
        dx_next.append(stick_dx)
        slip_next.append(ca.if_else(slipping, 1.0, ca.if_else(breaks, 1.0, 0.0)))
        v_last_next.append(last)
        chi_slip.append(ca.if_else(slipping, 1.0, 0.0))
        forces.append(force)
    return dx_next, slip_next, v_last_next, chi_slip, forces


def regressor(dx, chi_slip, v_last, order: int):
    """``omega-hat`` of eq. 5.23 (with the stick-onset term, module notes) as a list of SX.

    Stick entries ``chi_stick,i omega_stick,i``; slip entries ``omega_slip(v_last,i)``: for a slipping
    block ``v_last,i`` is the current velocity (eq. 5.18), for a sticking one the velocity of its last
    slipping step, so its force ``k_i omega_stick,i + theta_i,slip^T omega_slip(v_last,i)`` starts
    from the slip force it had when it stuck.
    """
    stick = [(1 - c) * d for d, c in zip(dx, chi_slip)]
    slip = [w for vl in v_last for w in slip_regressor(vl, order)]
    return stick + slip


ADAPTIVE_PARAMETER_NAMES = ("kappa", "eta_Delta", "gamma_Delta", "sigma_Delta", "a", "b", "gamma_m", "sigma_m",
                            "sigma_theta", "robust")


def adaptive_parameter_vector(n_blocks: int, order: int, settings: AdaptiveSettings) -> np.ndarray:
    """Numeric controller parameters: ``ADAPTIVE_PARAMETER_NAMES``, then ``D`` and ``Gamma-bar`` diagonals."""
    head = [settings.kappa, settings.eta_Delta, settings.gamma_Delta, settings.sigma_Delta, settings.a, settings.b,
            settings.gamma_m, settings.sigma_m, settings.sigma_theta, 1.0 if settings.robust else 0.0]
    return np.concatenate([head, parameter_scales(n_blocks, order, settings),
                           adaptation_rates(n_blocks, order, settings)])


def adaptive_state_size(n_blocks: int, order: int) -> int:
    """``[m-hat, theta-hat (N + N n), Delta-hat, omega_stick (N), slip (N), v_last (N), v_prev, t]``."""
    return 1 + (n_blocks + n_blocks * order) + 1 + 3 * n_blocks + 2


def adaptive_initial_state(estimates: Estimates, t0: float = 0.0) -> np.ndarray:
    """Controller state at rest: blocks sticking and unloaded, ``v_prev = 0``, clock ``t0``."""
    n = estimates.n_blocks
    return np.concatenate([[estimates.m], estimates.theta(), [estimates.Delta], np.zeros(3 * n), [0.0, t0]])


def split_adaptive_state(state, n_blocks: int, order: int) -> dict:
    """Name the rows of an adaptive controller state (vector or ``(rows, T)`` array)."""
    n_theta = n_blocks + n_blocks * order
    i = 0
    out = {"m": state[0]}
    i = 1
    out["theta"] = state[i:i + n_theta]
    i += n_theta
    out["Delta"] = state[i]
    i += 1
    out["dx"] = state[i:i + n_blocks]
    i += n_blocks
    out["slip"] = state[i:i + n_blocks]
    i += n_blocks
    out["v_last"] = state[i:i + n_blocks]
    i += n_blocks
    out["v_prev"], out["t"] = state[i], state[i + 1]
    return out


def adaptive_step(mode: str, n_blocks: int, order: int, h: float):
    """One step ``h`` of the adaptive compensator as SX expressions (forward-Euler adaptive laws).

    Parameters
    ----------
    mode : {'velocity', 'position'}
        Eq. 5.21-5.33 or eq. 5.46-5.56.
    n_blocks, order : int
        Structure of the compensator's GMS model.
    h : float
        Step (s).

    Returns
    -------
    casadi.Function
        ``(c, ref, meas, p) -> (c_next, u, out)`` with ``c`` the state of
        :func:`adaptive_state_size`, ``ref = [x_d, x_d', x_d'']``, ``meas = [x, x']`` (measured),
        ``p`` = :func:`adaptive_parameter_vector`; ``out = [F-hat_f, lambda, e, e_1, omega-hat..]``
        where ``e`` is ``e_v`` (velocity) or ``e_2`` (position), all at the start of the step.

    Notes
    -----
    Within the step the block states are updated first with the measured velocity (so ``omega-hat``
    and ``F-hat_f`` describe this step's block states), then ``u`` is computed and the estimates are
    advanced by ``h`` times eq. 5.31-5.33 (5.54-5.56).
    """
    if mode not in ("velocity", "position"):
        raise InputError(f"mode must be 'velocity' or 'position', got {mode!r}")
    n_theta = n_blocks + n_blocks * order
    c = ca.SX.sym("c", adaptive_state_size(n_blocks, order))
    ref = ca.SX.sym("ref", 3)
    meas = ca.SX.sym("meas", 2)
    p = ca.SX.sym("p", len(ADAPTIVE_PARAMETER_NAMES) + 2 * n_theta)
    kappa, eta, gamma_D, sigma_D, a, b, gamma_m, sigma_m, sigma_th, robust = (
        p[i] for i in range(len(ADAPTIVE_PARAMETER_NAMES)))
    offset = len(ADAPTIVE_PARAMETER_NAMES)
    scale = [p[offset + j] for j in range(n_theta)]
    rate = [p[offset + n_theta + j] for j in range(n_theta)]
    parts = split_adaptive_state([c[i] for i in range(c.numel())], n_blocks, order)
    m_hat, theta, Delta = parts["m"], parts["theta"], parts["Delta"]
    dx, slip, v_last, v_prev, t = parts["dx"], parts["slip"], parts["v_last"], parts["v_prev"], parts["t"]
    x_d, v_d, a_d = ref[0], ref[1], ref[2]
    x, v = meas[0], meas[1]

    dx_next, slip_next, v_last_next, chi_slip, _ = block_update(dx, slip, v_last, v_prev, v, theta, n_blocks,
                                                                 order, h)
    omega = regressor(dx_next, chi_slip, v_last_next, order)
    F_hat = sum(th * w for th, w in zip(theta, omega))
    e_1 = x_d - x
    e_1_dot = v_d - v
    if mode == "velocity":
        e = e_1_dot  # e_v, eq. 5.21
        mass_signal = a_d  # eq. 5.31 (with e_v, errata item 9)
        u_nominal = m_hat * a_d + kappa * e  # eq. 5.22
    else:
        e = e_1_dot + kappa * e_1  # e_2, eq. 5.47
        mass_signal = a_d + kappa * e_1_dot  # eq. 5.54
        u_nominal = m_hat * a_d + kappa * e + e_1 + m_hat * kappa * e_1_dot  # eq. 5.48
    lam = robust * Delta * eta * ca.tanh((a + b * t) * e)  # eq. 5.27 / 5.50
    u = u_nominal + F_hat + lam
    m_next = m_hat + h * gamma_m * (mass_signal * e - sigma_m * m_hat)  # eq. 5.31 / 5.54
    # eq. 5.32 / 5.55 in theta-bar = D theta: theta-bar' = gamma (omega-bar e - sigma theta-bar)
    theta_next = [th + h * rate[j] / scale[j] ** 2 * omega[j] * e - h * sigma_th * rate[j] * th
                  for j, th in enumerate(theta)]
    Delta_next = Delta + h * gamma_D * (ca.fabs(e) - sigma_D * Delta)  # eq. 5.33 / 5.56
    c_next = ca.vertcat(m_next, *theta_next, Delta_next, *dx_next, *slip_next, *v_last_next, v, t + h)
    out = ca.vertcat(F_hat, lam, e, e_1, *omega)
    return ca.Function(f"adaptive_{mode}_step", [c, ref, meas, p], [c_next, u, out],
                       ["c", "ref", "meas", "p"], ["c_next", "u", "out"])


def pid_step(h: float):
    """One step ``h`` of the PD/PID baseline (eq. 5.76, 5.78, 5.79) as a Function.

    Returns
    -------
    casadi.Function
        ``(c, ref, meas, p) -> (c_next, u, out)`` with ``c = [int e_1, t]``, ``p = [k_P, k_I, k_D]``,
        ``out = [e_1' , e_1]``; the integral is advanced by forward Euler.
    """
    c = ca.SX.sym("c", 2)
    ref = ca.SX.sym("ref", 3)
    meas = ca.SX.sym("meas", 2)
    p = ca.SX.sym("p", 3)
    e_1 = ref[0] - meas[0]
    e_1_dot = ref[1] - meas[1]
    u = p[0] * e_1 + p[1] * c[0] + p[2] * e_1_dot
    c_next = ca.vertcat(c[0] + h * e_1, c[1] + h)
    return ca.Function("pid_step", [c, ref, meas, p], [c_next, u, ca.vertcat(e_1_dot, e_1)],
                       ["c", "ref", "meas", "p"], ["c_next", "u", "out"])


def estimated_friction(theta, v, h: float, n_blocks: int, order: int) -> dict:
    """The compensator's friction model ``theta^T omega-hat`` (eq. 5.20, 5.23) along a velocity record.

    The block logic of :func:`block_update` with fixed parameters ``theta``, one step ``h`` per
    sample, as one CasADi call of compiled chunks; starts at rest (blocks sticking, unloaded, ``v = 0``
    before the record).

    Parameters
    ----------
    theta : array_like, shape (N + N n,)
        Parameters (SI), e.g. :func:`true_theta`.
    v : array_like, shape (T,)
        Velocity samples (m/s).
    h : float
        Step (s).
    n_blocks, order : int
        ``N`` and ``n``.

    Returns
    -------
    dict
        ``F`` (T,): ``theta^T omega-hat`` after each sample's update; ``omega`` (N + N n, T);
        ``slipping`` (N, T) bool: ``chi-hat_i,slip`` of each sample.
    """
    theta = np.asarray(theta, dtype=float).ravel()
    if theta.size != n_blocks + n_blocks * order or not np.all(np.isfinite(theta)):
        raise InputError(f"theta: expected {n_blocks + n_blocks * order} finite values (N + N n), got {theta.size}")
    v = np.asarray(v, dtype=float).ravel()
    if v.size < 1 or not np.all(np.isfinite(v)):
        raise InputError("v: expected a finite 1-D velocity record")
    h = require_positive("h", h, "s")
    from workbench.compile import evaluate

    n_chunks = -(-v.size // ESTIMATE_CHUNK)
    fun = _estimated_friction_rollout(n_blocks, order, h, n_chunks)
    padded = np.concatenate([v, np.full(n_chunks * ESTIMATE_CHUNK - v.size, v[-1])])
    out = evaluate(fun, np.zeros(3 * n_blocks + 1), padded.reshape(1, -1), theta)[1][:, :v.size]
    return {"F": out[0], "omega": out[1:1 + theta.size], "slipping": out[1 + theta.size:] > 0.5}


ESTIMATE_CHUNK = 1000
"""Samples per compiled chunk of :func:`estimated_friction` (a very long ``mapaccum`` is slow to build)."""


def _estimated_friction_step(n_blocks: int, order: int, h: float) -> ca.Function:
    """One sample of the block model: ``(x, v, theta) -> (x_next, [F, omega, chi])``."""
    n_theta = n_blocks + n_blocks * order
    x = ca.SX.sym("x", 3 * n_blocks + 1)
    v = ca.SX.sym("v")
    theta = ca.SX.sym("theta", n_theta)
    th = [theta[j] for j in range(n_theta)]
    dx, slip, v_last = ([x[i + k * n_blocks] for i in range(n_blocks)] for k in range(3))
    dx_n, slip_n, last_n, chi, _ = block_update(dx, slip, v_last, x[3 * n_blocks], v, th, n_blocks, order, h)
    omega = regressor(dx_n, chi, last_n, order)
    F = sum(t * w for t, w in zip(th, omega))
    return ca.Function("estimated_friction_step", [x, v, theta],
                       [ca.vertcat(*dx_n, *slip_n, *last_n, v), ca.vertcat(F, *omega, *chi)])


@lru_cache(maxsize=16)
def _estimated_friction_rollout(n_blocks: int, order: int, h: float, n_chunks: int) -> ca.Function:
    """``n_chunks`` compiled chunks of :data:`ESTIMATE_CHUNK` samples, chained in one MX Function."""
    from workbench.simulation import chunked_rollout

    return chunked_rollout(_estimated_friction_step(n_blocks, order, h), n_chunks, ESTIMATE_CHUNK,
                           name="estimated_friction")
