"""The Stribeck curve (thesis eq. 2.58 / 5.5) and the static friction model (eq. 2.62).

``s(v) = F_C + (F_S - F_C) exp(-(|v| / V_S)^sigma_S)``: the friction level in steady sliding at speed
``|v|``, from the static (break-away) level ``F_S`` at rest to the Coulomb level ``F_C``. The same
expression serves numpy arrays and CasADi symbols, so models built on it keep exact derivatives.

Thesis parameters (eq. 5.73). ``V_S``: eq. 5.73 prints ``98e-5`` m/s (= 9.8e-4 m/s) and Table 5.1
``0.98e-5`` m/s (errata item 1); on uniform ranges ``[0, v_max]`` the Table 5.2 least-squares
coefficients come out only with ``V_S = 9.8e-4`` m/s (study ``stribeck``), so eq. 5.73 is right and
Table 5.1 misprinted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.errors import InputError, require_positive


@dataclass(frozen=True)
class StribeckParameters:
    """Parameters of the Stribeck curve (eq. 5.5) and of viscous friction (eq. 2.62).

    Attributes
    ----------
    F_S : float
        Static (break-away) friction level (N).
    F_C : float
        Coulomb friction level (N), ``0 < F_C <= F_S``.
    V_S : float
        Stribeck velocity (m/s).
    sigma_S : float
        Shape exponent of the Stribeck curve (-).
    F_V : float
        Viscous friction coefficient (N s/m), >= 0; the GMS model of chapter 5 neglects it (0).
    """

    F_S: float = 1.05
    F_C: float = 0.2
    V_S: float = 9.8e-4
    sigma_S: float = 0.78
    F_V: float = 0.0

    names = ("F_S", "F_C", "V_S", "sigma_S", "F_V")
    units = ("N", "N", "m/s", "-", "N s/m")

    def __post_init__(self):
        for name, unit in zip(self.names[:4], self.units[:4]):
            object.__setattr__(self, name, require_positive(name, getattr(self, name), unit))
        if self.F_C > self.F_S:
            raise InputError(f"F_C must not exceed F_S (Coulomb level above the static level): F_C = {self.F_C}, "
                             f"F_S = {self.F_S}")
        if not (math.isfinite(self.F_V) and self.F_V >= 0):
            raise InputError(f"F_V must be a finite number >= 0 N s/m, got {self.F_V!r}")

    def vector(self) -> np.ndarray:
        """``[F_S, F_C, V_S, sigma_S, F_V]``."""
        return np.array([self.F_S, self.F_C, self.V_S, self.sigma_S, self.F_V])


THESIS_STRIBECK = StribeckParameters()
"""Eq. 5.73 with ``V_S = 9.8e-4`` m/s (errata item 1)."""


def _abs(v):
    return ca.fabs(v) if isinstance(v, (ca.SX, ca.MX, ca.DM)) else np.abs(v)


def _exp(v):
    return ca.exp(v) if isinstance(v, (ca.SX, ca.MX, ca.DM)) else np.exp(v)


TINY_SPEED = 1e-300
"""``|v|`` is floored here before the power: ``(|v|/V_S)^sigma_S`` is unchanged in double precision, but
its derivative with respect to ``sigma_S`` (``... * log|v|``) stays finite at rest instead of NaN."""


def stribeck(v, F_S, F_C, V_S, sigma_S):
    """``s(v)`` of eq. 5.5 for numpy arrays or CasADi expressions (any argument may be symbolic)."""
    symbolic = isinstance(v, (ca.SX, ca.MX, ca.DM))
    speed = ca.fmax(_abs(v), TINY_SPEED) if symbolic else np.maximum(_abs(v), TINY_SPEED)
    return F_C + (F_S - F_C) * _exp(-((speed / V_S) ** sigma_S))


def stribeck_curve(v, params: StribeckParameters = THESIS_STRIBECK):
    """``s(v)`` for a parameter set."""
    return stribeck(v, params.F_S, params.F_C, params.V_S, params.sigma_S)


def static_friction(v, params: StribeckParameters = THESIS_STRIBECK):
    """Static friction model, eq. 2.62: ``F_V v + sgn(v) s(v)`` (0 at ``v = 0``)."""
    sign = ca.sign(v) if isinstance(v, (ca.SX, ca.MX, ca.DM)) else np.sign(v)
    return params.F_V * v + sign * stribeck_curve(v, params)
