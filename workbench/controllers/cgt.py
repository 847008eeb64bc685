"""Ideal CGT feedforward gains from physical parameters (thesis Property 3.1) and their Jacobian.

With the reference model of eq. 3.5 (a triple integrator, ``x_m = (y_m, y_m', y_m'')``,
``u_M = y_m'''``) the ideal input of eq. 3.13 is ``u* = Kx1 y_m + Kx2 y_m' + Kx3 y_m'' + KuM y_m'''``.
Perfect tracking means ``u* = (1/G_o)(s) y_m`` with ``G_o`` of eq. 3.4, and ``u_M`` constant (the
step input of eq. 3.14) truncates the series after ``y_m'''``: the four gains of eq. 3.17 are the
first four Taylor coefficients at ``s = 0`` of ``1/G_o(s)``. This module computes them symbolically
from the state-space matrices of any N-mass chain, so no formula is typed in by hand.

For two masses, ``1/G_o(s) = J1 s + C1 + Z(s)`` with the load impedance seen through the shaft
``Z(s) = (J2 s + C2) / (1 + K1 s (J2 s + C2))``. The gains therefore depend on the five physical
parameters through four numbers (``C1`` only in ``C1 + C2``, ``J1`` only in ``J1 + J2 - K1 C2^2``),
and the matrix ``M`` of eq. 3.40-3.41 (6 x 7) has a one-dimensional null space. Along it lies an
exact one-parameter family of physical estimates with identical gains (:func:`equivalent_rho`).
"""

from __future__ import annotations

import math
import operator
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from workbench.errors import InputError, require_positive
from workbench.plants.torsional import (COMPLIANCE_UNIT, DAMPING_UNIT, INERTIA_UNIT, ChainParameters,
                                        TwoMassParameters, chain_matrices)

RHO_NAMES = ("KP", "KI", "J1", "J2", "C1", "C2", "K1")
"""Entries of the estimate vector ``rho`` of eq. 3.33 (note: J1, J2, C1, C2, K1, not the plant order)."""
RHO_UNITS = ("N m s/rad", "N m/rad", INERTIA_UNIT, INERTIA_UNIT, DAMPING_UNIT, DAMPING_UNIT, COMPLIANCE_UNIT)
"""Units matching :data:`RHO_NAMES`."""
GAIN_NAMES = ("KP", "KI", "Kx1", "Kx2", "Kx3", "KuM")
"""Entries of the gain vector ``k`` of eq. 3.7."""
PHYSICAL_NAMES = RHO_NAMES[2:]
"""The five physical estimates inside ``rho``."""

# rho index of each entry of the plant vector [J1, C1, J2, C2, K1]
_RHO_TO_PLANT = (2, 4, 3, 5, 6)
# Roots of lambda^2 - 3 lambda + 1 and the zero of 1 - 2 lambda: the family's singular points
_GOLDEN_LOW = (3.0 - math.sqrt(5.0)) / 2.0
_GOLDEN_HIGH = (3.0 + math.sqrt(5.0)) / 2.0
_LAMBDA_BREAKS = (0.0, _GOLDEN_LOW, 0.5, _GOLDEN_HIGH, math.inf)


def _require_int(name: str, value, minimum: int) -> int:
    """``value`` as an int >= ``minimum``, or :class:`InputError`."""
    if isinstance(value, bool):
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if number < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return number


def _as_rho(rho) -> np.ndarray:
    """``rho`` as a float vector of length 7 with positive physical entries, or :class:`InputError`."""
    try:
        vector = np.asarray(rho, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InputError(f"rho: expected 7 numbers {RHO_NAMES}, got {rho!r}") from None
    if vector.size != len(RHO_NAMES):
        raise InputError(f"rho: expected {len(RHO_NAMES)} values {RHO_NAMES}, got {vector.size}")
    if not np.all(np.isfinite(vector)):
        raise InputError(f"rho: every entry must be finite, got {vector.tolist()}")
    for i, name in enumerate(PHYSICAL_NAMES, start=2):
        require_positive(f"rho[{name}]", vector[i], RHO_UNITS[i])
    return vector


# ---------------------------------------------------------------------------------------------
# Taylor coefficients of 1/G(s)
# ---------------------------------------------------------------------------------------------

@lru_cache(maxsize=None)
def _inverse_taylor_coefficients(n_masses: int, order: int) -> ca.Function:
    p = ca.SX.sym("p", 3 * n_masses - 1)
    A, B, C, _ = chain_matrices(n_masses, p)
    nx = A.shape[0]
    # Rosenbrock matrix at s = 0; det P = N(0), the numerator of G at s = 0, never zero for a chain
    P = ca.blockcat([[-A, -B], [C, ca.SX.zeros(1, 1)]])
    coefficients = []
    rhs = ca.vertcat(ca.SX.zeros(nx, 1), 1)  # order s^0: C x_0 = 1
    for _ in range(order):
        solution = ca.solve(P, rhs)
        coefficients.append(solution[nx])
        rhs = ca.vertcat(-solution[:nx], 0)  # order s^k: x_{k-1} - A x_k = B c_k, C x_k = 0
    return ca.Function(f"inverse_taylor_{n_masses}_{order}", [p], [ca.vertcat(*coefficients)], ["p"], ["c"])


def inverse_taylor_coefficients(n_masses: int, order: int) -> ca.Function:
    """Taylor coefficients at ``s = 0`` of ``1/G(s)`` for the N-mass chain, as a CasADi Function.

    ``1/G(s) = c_0 + c_1 s + c_2 s^2 + ...`` with ``G`` the transfer function ``u -> w1`` of
    eq. 2.1-2.2 (eq. 3.4 for two masses). For ``n_masses = 2, order = 4`` the coefficients are the
    ideal feedforward gains ``[Kx1, Kx2, Kx3, KuM]`` of Property 3.1 (eq. 3.17).

    Parameters
    ----------
    n_masses : int
        Number of masses N >= 2.
    order : int
        Number of coefficients >= 1. A CGT reference model that is an ``(order - 1)``-fold
        integrator driven by a step ``u_M`` (eq. 3.5 has ``order = 4``) needs exactly these.

    Returns
    -------
    casadi.Function
        ``('p') -> ('c')``, ``p = [J1, C1, ..., JN, CN, K1, ..., K(N-1)]`` (the plant vector order of
        :func:`workbench.plants.torsional.chain_matrices`), ``c`` of shape ``(order, 1)``.

    Raises
    ------
    InputError
        If ``n_masses < 2`` or ``order < 1`` or either is not an integer.

    Notes
    -----
    The coefficients solve the CGT equations (eq. 3.16, written out for two masses in eq.
    3.19-3.22) column by column. Perfect tracking of ``y = 1`` by ``u(s) = sum_k c_k s^k`` with
    the state series ``x(s) = sum_k x_k s^k`` means ``(sI - A) x(s) = B u(s)``, ``C x(s) = 1``; at
    order ``s^k``

    ``[[-A, -B], [C, 0]] [x_k; c_k] = [-x_{k-1}; delta_k0]``,

    where ``x_k`` are the columns of ``S_11`` (and ``s_12``) and ``c_k`` the entries of ``s_21``
    (and ``s_22``). The bordered matrix is the system matrix at ``s = 0``; its determinant is the
    numerator of ``G`` at ``s = 0`` (``1/(J1 K1 J2)`` for two masses), so each order is one
    ``casadi.solve`` with no condition on the damping (an undamped chain gives ``c_0 = 0``).

    The alternative route through the series of ``G`` itself, ``g_k = -C A^{-(k+1)} B`` followed by
    the reciprocal recursion, is ill-conditioned for lightly damped chains: ``G`` has the pole
    ``-(C1 + ... + CN)/(J1 + ... + JN)`` close to ``s = 0``, its coefficients grow like powers of
    the inverse pole and cancel in the recursion (relative errors up to 4e-4 for two-mass plants
    over four decades, against 1e-14 here).
    """
    return _inverse_taylor_coefficients(_require_int("n_masses", n_masses, 2), _require_int("order", order, 1))


def ideal_feedforward_gains(params, order: int | None = None) -> np.ndarray:
    """Ideal feedforward gains of Property 3.1 (eq. 3.17) for numeric plant parameters.

    Parameters
    ----------
    params : TwoMassParameters or ChainParameters
        Plant parameters.
    order : int, optional
        Number of gains (Taylor coefficients of ``1/G`` at ``s = 0``). Default ``2 N``: a reference
        model of the plant's order ``2N - 1`` (an integrator chain, as eq. 3.5 for N = 2) plus its
        input, i.e. ``[Kx1, Kx2, Kx3, KuM]`` for two masses. The count is a design choice of the
        reference model, not a property of the plant.

    Returns
    -------
    numpy.ndarray
        ``(order,)`` gains multiplying ``y_m, y_m', ..., y_m^{(order-1)}``.

    Raises
    ------
    InputError
        If ``params`` is not a parameter dataclass, or ``order < 1``.
    """
    if isinstance(params, TwoMassParameters):
        params = params.chain()
    if not isinstance(params, ChainParameters):
        raise InputError(f"params: expected TwoMassParameters or ChainParameters, got {type(params).__name__}")
    n = params.n_masses
    order = 2 * n if order is None else order
    return np.array(inverse_taylor_coefficients(n, order)(params.vector()), dtype=float).ravel()


# ---------------------------------------------------------------------------------------------
# Gains from the estimate vector rho (eq. 3.33-3.34) and their Jacobian M (eq. 3.40-3.41)
# ---------------------------------------------------------------------------------------------

@lru_cache(maxsize=None)
def gains_from_rho() -> ca.Function:
    """Controller gains ``k`` from the estimates ``rho`` (eq. 3.33-3.34), as a CasADi Function.

    Returns
    -------
    casadi.Function
        ``('rho') -> ('k')``, ``rho`` ordered as :data:`RHO_NAMES`, ``k`` as :data:`GAIN_NAMES`.
        ``KP, KI`` pass through; ``Kx1..KuM`` come from :func:`inverse_taylor_coefficients` ``(2, 4)``
        with ``rho`` reordered into the plant vector ``[J1, C1, J2, C2, K1]``.
    """
    rho = ca.SX.sym("rho", len(RHO_NAMES))
    plant = ca.vertcat(*[rho[i] for i in _RHO_TO_PLANT])
    k = ca.vertcat(rho[0], rho[1], inverse_taylor_coefficients(2, 4)(plant))
    return ca.Function("gains_from_rho", [rho], [k], ["rho"], ["k"])


@lru_cache(maxsize=None)
def gain_jacobian() -> ca.Function:
    """Exact Jacobian ``M = dk/drho`` of eq. 3.40 by CasADi's algorithmic differentiation.

    Returns
    -------
    casadi.Function
        ``('rho') -> ('M')``, ``M`` of shape ``(6, 7)``: rows :data:`GAIN_NAMES`, columns
        :data:`RHO_NAMES`.
    """
    rho = ca.SX.sym("rho", len(RHO_NAMES))
    M = ca.jacobian(gains_from_rho()(rho), rho)
    return ca.Function("gain_jacobian", [rho], [M], ["rho"], ["M"])


def thesis_M(rho) -> np.ndarray:
    """The matrix ``M`` of eq. 3.41 as printed, with its erratum corrected.

    Eq. 3.41 prints ``m_{4,7} = -C^2``; the derivative ``dKx2/dK1`` of eq. 3.34 is ``-C2^2``, which
    is what this function uses. All other entries are as printed (they are the exact derivatives
    of eq. 3.34: the "approximately" of Step 3 in 3.4.2 refers to the gradients, not to ``M``).

    Parameters
    ----------
    rho : array_like
        ``(7,)`` estimates ordered as :data:`RHO_NAMES`.

    Returns
    -------
    numpy.ndarray
        ``(6, 7)``.

    Raises
    ------
    InputError
        If ``rho`` does not have 7 finite entries or a physical entry is not positive.
    """
    _, _, _, J2, _, C2, K1 = _as_rho(rho)
    M = np.zeros((6, 7))
    M[0, 0] = M[1, 1] = 1.0
    M[2, 4] = M[2, 5] = 1.0
    M[3, 2] = M[3, 3] = 1.0
    M[3, 5] = -2 * K1 * C2  # m46
    M[3, 6] = -C2**2  # m47 (printed -C^2)
    M[4, 3] = -2 * K1 * C2  # m54
    M[4, 5] = 3 * K1**2 * C2**2 - 2 * K1 * J2  # m56
    M[4, 6] = 2 * K1 * C2**3 - 2 * C2 * J2  # m57
    M[5, 3] = 3 * K1**2 * C2**2 - 2 * K1 * J2  # m64
    M[5, 5] = 6 * K1**2 * C2 * J2 - 4 * K1**3 * C2**3  # m66
    M[5, 6] = 6 * K1 * C2**2 * J2 - 3 * K1**2 * C2**4 - J2**2  # m67
    return M


# ---------------------------------------------------------------------------------------------
# The family of estimates with identical gains
# ---------------------------------------------------------------------------------------------

def load_ratio(rho) -> float:
    """``lambda = J2 / (K1 C2^2)``, the dimensionless coordinate along the family of equal gains.

    ``lambda`` is the ratio of the load time constant ``J2/C2`` to the time constant ``K1 C2`` of
    the shaft compliance against the load damping. It is a coordinate along the curve of estimates
    with equal gains: :func:`equivalent_rho` returns the point of that curve with a given ``lambda``.
    """
    _, _, _, J2, _, C2, K1 = _as_rho(rho)
    return float(J2 / (K1 * C2**2))


def equivalent_rho(rho, lam: float) -> np.ndarray:
    """The estimate vector with the same gains as ``rho`` and ``J2/(K1 C2^2) = lam``.

    With ``kappa = K1 C2`` and ``T = J2/C2 = lam kappa``, the load impedance of eq. 3.4 is
    ``Z(s) = C2 (1 + T s) / (1 + kappa s + kappa T s^2)`` and eq. 3.34 becomes
    ``Kx3 = C2 kappa^2 (1 - 2 lam)``, ``KuM = -C2 kappa^3 (lam^2 - 3 lam + 1)``. Hence, for given
    gains,

    ``kappa = -(KuM/Kx3) (1 - 2 lam)/(lam^2 - 3 lam + 1)``, ``C2 = Kx3/(kappa^2 (1 - 2 lam))``,
    ``K1 = kappa/C2``, ``J2 = lam kappa C2``, ``C1 = Kx1 - C2``, ``J1 = Kx2 - J2 + kappa C2``.

    Parameters
    ----------
    rho : array_like
        ``(7,)`` estimates ordered as :data:`RHO_NAMES`; only their gains are used.
    lam : float
        Target ``J2/(K1 C2^2)``, positive and not ``1/2`` or ``(3 -+ sqrt 5)/2``.

    Returns
    -------
    numpy.ndarray
        ``(7,)``; ``KP, KI`` are copied. The entries need not be positive: only ``lam`` inside
        ``identifiability(rho)["lambda_range"]`` gives a physical (all positive) estimate.

    Raises
    ------
    InputError
        If ``rho`` is invalid or ``lam`` is not positive or is a singular point of the family.
    """
    rho = _as_rho(rho)
    lam = require_positive("lam", lam)
    if abs(1.0 - 2.0 * lam) < 1e-12 or abs(lam**2 - 3.0 * lam + 1.0) < 1e-12:
        raise InputError(f"lam: the family is singular at 1/2 and (3 -+ sqrt 5)/2, got {lam!r}")
    physical = _family(np.array(gains_from_rho()(rho), dtype=float).ravel(), np.array([lam]))[0]
    return np.concatenate([rho[:2], physical])


def _family(k: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """``(len(lam), 5)`` physical estimates ``J1, J2, C1, C2, K1`` with gains ``k`` (see :func:`equivalent_rho`)."""
    _, _, Kx1, Kx2, Kx3, KuM = k
    one_minus = 1.0 - 2.0 * lam
    kappa = -(KuM / Kx3) * one_minus / (lam**2 - 3.0 * lam + 1.0)  # K1 C2
    C2 = Kx3 / (kappa**2 * one_minus)
    J2 = lam * kappa * C2
    return np.column_stack([Kx2 - J2 + kappa * C2, J2, Kx1 - C2, C2, kappa / C2])


def _admissible_lambda_range(rho: np.ndarray, k: np.ndarray, lam0: float) -> tuple[float, float]:
    """Open interval of ``lambda`` around ``lam0`` on which the family stays positive.

    The signs of ``Kx3`` and ``KuM`` fix which interval between the singular points ``0, (3 -
    sqrt 5)/2, 1/2, (3 + sqrt 5)/2, inf`` holds ``lambda``; inside it ``kappa``, ``C2``, ``K1``,
    ``J2`` keep their sign, and only ``C1 > 0`` and ``J1 > 0`` can end the family.
    """
    i = int(np.searchsorted(_LAMBDA_BREAKS, lam0)) - 1
    low, high = _LAMBDA_BREAKS[i], _LAMBDA_BREAKS[i + 1]

    def margin(lam):
        # smallest of J1, C1 relative to the given estimate
        family = _family(k, np.atleast_1d(lam))
        return np.minimum(family[:, 0] / rho[2], family[:, 2] / rho[4])

    def edge(bound):
        # approach the bound geometrically; the family ends at the first loss of positivity
        steps = np.geomspace(1.0, 1e-12, 481)
        if math.isinf(bound):
            grid = lam0 / steps
        elif bound == 0.0:
            grid = lam0 * steps
        else:
            grid = bound + (lam0 - bound) * steps
        negative = np.flatnonzero(margin(grid) <= 0.0)
        if negative.size == 0:
            return bound
        j = negative[0]
        return brentq(lambda lam: margin(lam)[0], grid[j - 1], grid[j], xtol=1e-14 * grid[j], rtol=1e-12)

    return edge(low), edge(high)


def identifiability(rho) -> dict:
    """How well the gains of eq. 3.34 determine the estimates ``rho``: rank and null space of ``M``.

    Parameters
    ----------
    rho : array_like
        ``(7,)`` estimates ordered as :data:`RHO_NAMES`, physical entries positive.

    Returns
    -------
    dict
        ``rank`` : int
            Numerical rank of ``M`` (eq. 3.41), tolerance ``7 eps max(sigma)``.
        ``singular_values`` : numpy.ndarray
            ``(6,)`` singular values of ``M`` in the units of ``rho`` and ``k`` (so they mix units).
        ``relative_singular_values`` : numpy.ndarray
            ``(4,)`` singular values of the unit-free feedforward block ``d ln(Kx1..KuM)/d ln(J1..K1)``
            (relative gain change per relative estimate change); NaN when a gain is zero. Its fifth,
            missing, singular value is the exact zero of the null direction.
        ``null_direction`` : numpy.ndarray
            ``(7,)`` unit vector ``v`` with ``M v = 0`` in ``rho`` coordinates, sign chosen so that
            its ``J2`` entry is positive. Its ``KP, KI`` entries vanish.
        ``null_direction_relative`` : dict of str to float
            The same direction as relative changes ``(dp/p)`` of each physical estimate, scaled so
            that ``J2`` changes by +1: the per cent change of each parameter per 1 % of ``J2``.
        ``null_direction_physical`` : dict of str to float
            The same direction as absolute changes in each parameter's unit (:data:`RHO_UNITS`) per
            unit change of ``J2`` (kg m^2).
        ``lambda`` : float
            ``J2/(K1 C2^2)`` of ``rho``, the coordinate along the family (:func:`equivalent_rho`).
        ``lambda_range`` : tuple of float
            Open interval of ``lambda`` on which the family is physical (all five estimates > 0);
            NaN when ``lambda`` is a singular point of the family (``Kx3 = 0`` or ``KuM = 0``).
        ``parameter_range`` : dict of str to tuple of float
            ``(min, max)`` of each physical estimate over ``lambda_range`` (sampled: 2000 points
            clustered at the ends, so the bounds are approached, not attained).
        ``determined`` : dict of str to float
            The four combinations the gains fix: ``C1 + C2``, ``J1 + J2 - K1 C2^2``, ``Kx3``, ``KuM``.

    Raises
    ------
    InputError
        If ``rho`` does not have 7 finite entries or a physical entry is not positive.

    Notes
    -----
    ``M`` is 6 x 7, so its rank is at most 6 and it always has a null direction: no output-error
    criterion that depends on ``rho`` only through ``k`` can fix all seven entries, and the PE
    condition on ``M^T r(t)`` in the proof of Property 3.2 cannot hold (``M^T r(t)`` stays in the
    six-dimensional range of ``M^T``). The null space is the tangent of the exact curve of
    :func:`equivalent_rho`. It always keeps ``C1 + C2`` fixed; for ``lambda >> 1`` (the thesis'
    plants have ``lambda`` near 2000, ``Kx3 ~ -2 K1 C2 J2``, ``KuM ~ -K1 J2^2``) it moves ``J2`` and
    ``C2`` by the same relative amount, ``K1`` by minus twice it, and ``J1`` so that ``J1 + J2``
    stays nearly fixed.
    """
    rho = _as_rho(rho)
    M = np.array(gain_jacobian()(rho), dtype=float)
    k = np.array(gains_from_rho()(rho), dtype=float).ravel()
    _, sigma, Vt = np.linalg.svd(M)
    rank = int(np.sum(sigma > max(M.shape) * np.finfo(float).eps * sigma[0]))
    v = Vt[-1]
    v = v if v[3] > 0 else -v
    with np.errstate(divide="ignore", invalid="ignore"):
        scaled = M[2:, 2:] * rho[None, 2:] / k[2:, None]  # d ln k / d ln p, feedforward block
    relative_sigma = (np.linalg.svd(scaled, compute_uv=False) if np.all(np.isfinite(scaled))
                      else np.full(4, np.nan))
    relative = v[2:] / rho[2:]
    lam0 = float(rho[3] / (rho[6] * rho[5]**2))
    if min(abs(lam0 - b) for b in _LAMBDA_BREAKS[1:4]) > 1e-9 * lam0:
        lam_range = _admissible_lambda_range(rho, k, lam0)
        family = _family(k, _lambda_samples(*lam_range, lam0))
    else:  # Kx3 = 0 or KuM = 0: the closed-form family is singular here
        lam_range = (math.nan, math.nan)
        family = np.full((1, 5), np.nan)
    return {
        "rank": rank,
        "singular_values": sigma,
        "relative_singular_values": relative_sigma,
        "null_direction": v,
        "null_direction_relative": dict(zip(PHYSICAL_NAMES, (relative / relative[1]).tolist())),
        "null_direction_physical": dict(zip(PHYSICAL_NAMES, (v[2:] / v[3]).tolist())),
        "lambda": lam0,
        "lambda_range": lam_range,
        "parameter_range": {name: (float(family[:, i].min()), float(family[:, i].max()))
                            for i, name in enumerate(PHYSICAL_NAMES)},
        "determined": dict(zip(("C1 + C2", "J1 + J2 - K1 C2^2", "Kx3", "KuM"), k[2:].tolist())),
    }


def _lambda_samples(low: float, high: float, lam0: float, n: int = 2000) -> np.ndarray:
    """Points inside ``(low, high)`` clustered at both ends; an infinite end is cut at ``1e9 lam0``."""
    high = min(high, 1e9 * lam0)
    u = np.concatenate([np.geomspace(1e-9, 0.5, n // 2), 1 - np.geomspace(0.5, 1e-9, n // 2)[1:]])
    return low + (high - low) * u
