"""LQ and robust LQ with dissipativity for the quarter car (thesis eq. 2.18-2.21 and 4.12-4.20).

State ``x_p = [zs - zu, zu - zr, zs', zu']`` and ``x_p' = A x_p + b F + e zr'`` (eq. 4.4); the force law
is ``F_A = -k^T x_p`` (2.19 / 4.18).

Conventional LQ (2.18-2.21)
    minimise ``int x_p^T Q x_p + r F_A^2``, ``Q = q I``: ``k = P b / r`` with
    ``Q + P A + A^T P - r k k^T = 0``.

Robust LQ with dissipativity (4.12-4.20), the formulation used here (errata item 6)
    The thesis' Riccati equation 4.20, ``Q + P A + A^T P - P b (1 - gamma^-2) b^T P = 0``, contains neither
    ``r`` nor ``s`` although the gain 4.19, ``k = (P b + s) / r``, uses both. The consistent problem behind
    4.15-4.19 is the state-feedback H-infinity (game) problem for ``x_p' = A x_p + b F_A + b delta_MR``
    (4.14) with the performance output ``z`` of 4.16, whose energy is the cross-weighted cost 4.17,
    ``|z|^2 = x_p^T Q x_p + 2 x_p^T s F_A + r F_A^2``, and ``J_inf = sup |z|_2 / |delta_MR|_2 < gamma``
    (4.15). Its central solution is ``k = (P b + s) / r`` (4.19 exactly) with ``P`` the stabilising
    solution of the game Riccati equation::

        Q + P A + A^T P - (P b + s)(P b + s)^T / r + gamma^-2 P b b^T P = 0,

    which for ``r = 1, s = 0`` is the thesis' 4.20. With ``A_s = A - b s^T / r`` and ``Q_s = Q - s s^T / r``
    it is the LQ Riccati equation ``Q_s + P A_s + A_s^T P - P b b^T P / r_eff = 0`` with
    ``r_eff = r gamma^2 / (gamma^2 - r)``: since ``delta_MR`` enters through the same ``b`` as ``F_A``, the
    H-infinity design is an LQ design with a larger control weight, and it exists for ``gamma^2 > r`` and
    ``Q_s >= 0`` (``q r >= |s|^2``). ``gamma = inf`` gives LQ with the cross term ``s`` (4.17-4.19).
    Along the closed loop ``(A - b k^T)^T P + P (A - b k^T) + (Q - s k^T - k s^T + r k k^T) +
    gamma^-2 P b b^T P = 0``: the bounded-real lemma with equality, so ``|T_{z delta}|_inf <= gamma``; and
    ``Q - s k^T - k s^T + r k k^T = M M^T`` is the matrix of eq. 4.51.

    ``s = [0, 0, s_1, s_2]`` (4.16) weights ``F_A`` against the velocities; the thesis' dissipative case
    ``s = [0, 4e3]^T`` is read as ``s_1 = 0, s_2 = 4e3``, i.e. ``2 s_2 zu' F_A`` in the cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InputError, require_positive
from workbench.plants.quarter_car import QuarterCarParameters, thesis_state_space


@dataclass(frozen=True)
class RobustLQSettings:
    """Weights of the (robust) LQ design, eq. 4.15-4.20.

    Attributes
    ----------
    q : float
        ``Q = q I`` on ``x_p`` (SI units of ``x_p``).
    r : float
        Weight on ``F_A^2`` (1/N^2 relative to ``q``).
    s : tuple of 2 floats
        ``(s_1, s_2)`` of ``s = [0, 0, s_1, s_2]``: cross weight of ``F_A`` with ``zs'`` and ``zu'``.
    gamma : float
        H-infinity attenuation level of 4.15, ``gamma^2 > r``; ``inf`` for LQ with cross term.
    """

    q: float = 1.0e4
    r: float = 1.0e-3
    s: tuple = (0.0, 0.0)
    gamma: float = math.inf

    def __post_init__(self):
        require_positive("RobustLQSettings.q", self.q)
        require_positive("RobustLQSettings.r", self.r)
        if len(tuple(self.s)) != 2 or not all(np.isfinite(float(v)) for v in self.s):
            raise InputError(f"RobustLQSettings.s must be two finite numbers (s_1, s_2), got {self.s!r}")
        object.__setattr__(self, "s", tuple(float(v) for v in self.s))
        if not (self.gamma == math.inf or (np.isfinite(self.gamma) and self.gamma > 0)):
            raise InputError(f"RobustLQSettings.gamma must be positive (or inf), got {self.gamma!r}")
        if self.gamma != math.inf and not self.gamma ** 2 > self.r:
            raise InputError(f"RobustLQSettings.gamma: the game Riccati equation needs gamma^2 > r "
                             f"(got gamma^2 = {self.gamma ** 2:.4g}, r = {self.r:.4g})")
        if self.q * self.r < sum(v * v for v in self.s) * (1 - 1e-12):
            raise InputError(f"RobustLQSettings: Q - s s^T / r must be positive semidefinite, i.e. q r >= |s|^2 "
                             f"(got q r = {self.q * self.r:.4g}, |s|^2 = {sum(v * v for v in self.s):.4g})")

    @property
    def s_vector(self) -> np.ndarray:
        """``s = [0, 0, s_1, s_2]`` in the thesis' state order."""
        return np.array([0.0, 0.0, self.s[0], self.s[1]])

    @property
    def r_eff(self) -> float:
        """Control weight of the equivalent LQ problem, ``r gamma^2 / (gamma^2 - r)``."""
        return self.r if self.gamma == math.inf else self.r * self.gamma ** 2 / (self.gamma ** 2 - self.r)


THESIS_LQ = RobustLQSettings(q=1.0e7, r=2.0, s=(0.0, 4.0e3), gamma=2.0 * math.sqrt(2.0))
"""The dissipative robust LQ of the studies: the thesis' ``s = [0, 4e3]`` (section 4.5); ``q, r, gamma`` are not
given by the thesis. ``q r >= |s|^2 = 1.6e7`` is needed for ``Q - s s^T / r >= 0`` (4.16), so ``q = 1e7`` and
``r = 2`` (the smallest round ``r`` allowed at that ``q``); the ``suspension-lq`` study's scan of ``q`` 1e6-1e8, ``r``
2-32 shows ``q / r`` from 5e6 to 1.25e7 bringing the LQ-active row about equally close to Table 4.1;
``gamma = 2 sqrt(r)`` so that ``r_eff = 4 r / 3``."""
NON_DISSIPATIVE_LQ = RobustLQSettings(q=1.0e7, r=2.0, s=(0.0, 0.0), gamma=2.0 * math.sqrt(2.0))
"""The same design with ``s = 0`` (Figs 4.5-4.6, "non-dissipative")."""


@dataclass(frozen=True)
class LQDesign:
    """A solved design: gain, Riccati solution and closed-loop facts.

    Attributes
    ----------
    k : ndarray (4,)
        Gain on ``x_p`` (thesis order), ``F_A = -k^T x_p``.
    P : ndarray (4, 4)
        Stabilising Riccati solution.
    settings : RobustLQSettings
    closed_loop_poles : ndarray (4,)
        Eigenvalues of ``A - b k^T``.
    residual : float
        Largest entry of the game Riccati residual, relative to ``|Q|``.
    """

    k: np.ndarray
    P: np.ndarray
    settings: RobustLQSettings
    closed_loop_poles: np.ndarray = field(repr=False)
    residual: float = 0.0


def lq_gain(car: QuarterCarParameters, q: float, r: float) -> LQDesign:
    """Conventional LQ (eq. 2.18-2.21): ``k = P b / r``, ``Q + P A + A^T P - r k k^T = 0``, ``Q = q I``."""
    return robust_lq_gain(car, RobustLQSettings(q=q, r=r))


def game_riccati_residual(P, car: QuarterCarParameters, settings: RobustLQSettings) -> np.ndarray:
    """``Q + P A + A^T P - (P b + s)(P b + s)^T / r + gamma^-2 P b b^T P`` (module notes)."""
    A, b, _ = thesis_state_space(car)
    s = settings.s_vector
    Q = settings.q * np.eye(4)
    Pb = P @ b
    g2 = 0.0 if settings.gamma == math.inf else settings.gamma ** -2
    return Q + P @ A + A.T @ P - np.outer(Pb + s, Pb + s) / settings.r + g2 * np.outer(Pb, Pb)


def robust_lq_gain(car: QuarterCarParameters, settings: RobustLQSettings) -> LQDesign:
    """Robust LQ with dissipativity (eq. 4.15-4.20, module notes), Riccati by python-control's ``care``.

    Parameters
    ----------
    car : QuarterCarParameters
        The (known) car of section 4.4.
    settings : RobustLQSettings
        ``q, r, s, gamma``.

    Returns
    -------
    LQDesign

    Raises
    ------
    InputError
        When the design has no stabilising solution.
    """
    import control

    A, b, _ = thesis_state_space(car)
    s = settings.s_vector
    r = settings.r
    A_s = A - np.outer(b, s) / r
    Q_s = settings.q * np.eye(4) - np.outer(s, s) / r
    Q_s = (Q_s + Q_s.T) / 2
    try:
        P, _, _ = control.care(A_s, b.reshape(4, 1), Q_s, np.array([[settings.r_eff]]))
    except (ValueError, TypeError, ArithmeticError, np.linalg.LinAlgError) as error:  # failed Riccati solve
        raise InputError(f"robust LQ: no stabilising Riccati solution for {settings} ({error})") from None
    P = (np.asarray(P) + np.asarray(P).T) / 2
    k = (P @ b + s) / r
    poles = np.linalg.eigvals(A - np.outer(b, k))
    if not np.all(poles.real < 0):
        raise InputError(f"robust LQ: closed loop not stable for {settings} (poles {poles})")
    residual = float(np.max(np.abs(game_riccati_residual(P, car, settings))) / settings.q)
    return LQDesign(k=k, P=P, settings=settings, closed_loop_poles=poles, residual=residual)


def riccati_lmi(car: QuarterCarParameters, settings: RobustLQSettings, solver: str | None = None) -> np.ndarray:
    """The same design as a semidefinite program in cvxpy: the maximal solution of the Riccati inequality.

    ``maximise trace(P)`` subject to ``[[A_s^T P + P A_s + Q_s, P b], [b^T P, r_eff]] >= 0`` (Schur complement
    of ``Q_s + P A_s + A_s^T P - P b b^T P / r_eff >= 0``); its maximiser is the stabilising solution of the
    Riccati equation, so ``k = (P b + s) / r`` from it must equal :func:`robust_lq_gain`'s.

    Nothing of :func:`robust_lq_gain` is used: the SDP sees only ``A, b, q, r, s, gamma``.

    Returns
    -------
    ndarray (4, 4)
        ``P`` in the original units.
    """
    import cvxpy as cp

    A, b, _ = thesis_state_space(car)
    s = settings.s_vector
    r = settings.r
    A_s = A - np.outer(b, s) / r
    Q_s = settings.q * np.eye(4) - np.outer(s, s) / r
    P = cp.Variable((4, 4), symmetric=True)
    block = cp.bmat([[A_s.T @ P + P @ A_s + Q_s, cp.reshape(P @ b, (4, 1), order="F")],
                     [cp.reshape(b @ P, (1, 4), order="F"), np.array([[settings.r_eff]])]])
    problem = cp.Problem(cp.Maximize(cp.trace(P)), [(block + block.T) / 2 >> 0])
    problem.solve(solver=solver or ("CLARABEL" if "CLARABEL" in cp.installed_solvers() else None))
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise InputError(f"riccati_lmi: the SDP is {problem.status}")
    return np.asarray(P.value)


def closed_loop_hinf_norm(design: LQDesign, car: QuarterCarParameters, frequencies=None) -> float:
    """``sup_w |T_{z delta}(j w)|`` of the closed loop (frequency sweep), to compare with ``gamma``.

    ``z = M^T x_p`` with ``M M^T = Q - s k^T - k s^T + r k k^T`` (eq. 4.51), so ``|z|^2`` is the cost 4.17.
    """
    A, b, _ = thesis_state_space(car)
    k, s, r = design.k, design.settings.s_vector, design.settings.r
    Acl = A - np.outer(b, k)
    W = design.settings.q * np.eye(4) - np.outer(s, k) - np.outer(k, s) + r * np.outer(k, k)
    W = (W + W.T) / 2
    w = np.logspace(-2, 4, 3000) if frequencies is None else np.asarray(frequencies)
    gains = []
    for omega in w:
        x = np.linalg.solve(1j * omega * np.eye(4) - Acl, b)
        gains.append(np.sqrt(max(np.real(np.conj(x) @ W @ x), 0.0)))
    return float(np.max(gains))


@dataclass(frozen=True)
class LQForceLaw:
    """Force law ``F_A = -k^T x_p`` (eq. 2.19 / 4.18) with the interface of ``workbench.suspension``; no state.

    Attributes
    ----------
    k : tuple of 4 floats
        Gain on ``x_p = [zs - zu, zu - zr, zs', zu']``.
    force_limit : float
        Optional saturation of ``|F_A|`` (N); ``inf`` (default) for none.
    """

    k: tuple
    force_limit: float = math.inf
    n_states: int = 0

    def __post_init__(self):
        if len(tuple(self.k)) != 4 or not all(np.isfinite(float(v)) for v in self.k):
            raise InputError(f"LQForceLaw.k must be four finite gains, got {self.k!r}")
        object.__setattr__(self, "k", tuple(float(v) for v in self.k))
        if not self.force_limit > 0:
            raise InputError(f"LQForceLaw.force_limit must be positive, got {self.force_limit!r}")

    @classmethod
    def from_design(cls, design: LQDesign, force_limit: float = math.inf) -> LQForceLaw:
        """The law of a solved design."""
        return cls(k=tuple(design.k), force_limit=force_limit)

    def initial_state(self) -> np.ndarray:
        """No state."""
        return np.zeros(0)

    def step(self, state, meas: dict, h: float):
        """``(state, F_A)`` with ``F_A = -k^T x_p`` from the measurements."""
        k = self.k
        force = -(k[0] * meas["deflection"] + k[1] * meas["tyre_deflection"] + k[2] * meas["zs_dot"]
                  + k[3] * meas["zu_dot"])
        if self.force_limit != math.inf:
            import casadi as ca

            force = ca.fmin(ca.fmax(force, -self.force_limit), self.force_limit)
        return state, force
