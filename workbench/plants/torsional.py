"""N-mass torsional chain (thesis eq. 2.1-2.2) and the two-mass ECP 205 plant (eq. 3.1-3.4).

The state is ``[w_1, tau_1, w_2, tau_2, ..., tau_{N-1}, w_N]``: mass velocities (rad/s) and shaft
torques (N m). Mass 1 is the motor, driven by the torque ``u`` (N m); the output is the motor
velocity ``w_1``. ``K_i`` is a shaft *compliance* (rad/(N m)): the stiffness is ``1/K_i``.

The parameter vector is ordered ``[J_1, C_1, J_2, C_2, ..., J_N, C_N, K_1, ..., K_{N-1}]``, which for
two masses is the thesis' table order ``[J1, C1, J2, C2, K1]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import casadi as ca
import control
import numpy as np

from workbench.errors import InputError, require_positive
from workbench.plants.base import LinearStateSpaceModel, linear_model

INERTIA_UNIT = "kg m^2"
DAMPING_UNIT = "N m s/rad"
COMPLIANCE_UNIT = "rad/(N m)"


def chain_param_names(n_masses: int) -> tuple[str, ...]:
    """Names of the chain's parameter vector, ``J1, C1, ..., JN, CN, K1, ..., K(N-1)``."""
    masses = [name for i in range(1, n_masses + 1) for name in (f"J{i}", f"C{i}")]
    return tuple(masses + [f"K{i}" for i in range(1, n_masses)])


def chain_param_units(n_masses: int) -> tuple[str, ...]:
    """Units matching :func:`chain_param_names`."""
    return (INERTIA_UNIT, DAMPING_UNIT) * n_masses + (COMPLIANCE_UNIT,) * (n_masses - 1)


@dataclass(frozen=True)
class ChainParameters:
    """Physical parameters of an N-mass torsional chain (thesis Fig. 2.1, eq. 2.1).

    Attributes
    ----------
    inertia : tuple of float
        ``J_1..J_N``, moments of inertia of the motor and loads (kg m^2).
    damping : tuple of float
        ``C_1..C_N``, viscous damping of each mass (N m s/rad).
    compliance : tuple of float
        ``K_1..K_{N-1}``, shaft compliances (rad/(N m)); stiffness is ``1/K_i``.
    """

    inertia: tuple[float, ...]
    damping: tuple[float, ...]
    compliance: tuple[float, ...]

    def __post_init__(self):
        n = len(self.inertia)
        if n < 2:
            raise InputError(f"inertia: a torsional chain needs at least 2 masses, got {n}")
        if len(self.damping) != n:
            raise InputError(f"damping: expected {n} values (one per mass), got {len(self.damping)}")
        if len(self.compliance) != n - 1:
            raise InputError(f"compliance: expected {n - 1} values (one per shaft), got {len(self.compliance)}")
        for label, values, unit in (
            ("J", self.inertia, INERTIA_UNIT),
            ("C", self.damping, DAMPING_UNIT),
            ("K", self.compliance, COMPLIANCE_UNIT),
        ):
            object.__setattr__(
                self, {"J": "inertia", "C": "damping", "K": "compliance"}[label],
                tuple(require_positive(f"{label}{i + 1}", v, unit) for i, v in enumerate(values)),
            )

    @property
    def n_masses(self) -> int:
        """Number of masses N."""
        return len(self.inertia)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in vector order."""
        return chain_param_names(self.n_masses)

    def vector(self) -> np.ndarray:
        """Parameter vector ``[J1, C1, ..., JN, CN, K1, ..., K(N-1)]``."""
        masses = [v for pair in zip(self.inertia, self.damping) for v in pair]
        return np.array(masses + list(self.compliance), dtype=float)

    @classmethod
    def from_vector(cls, n_masses: int, vector) -> "ChainParameters":
        """Inverse of :meth:`vector`."""
        v = np.asarray(vector, dtype=float).ravel()
        if v.size != 3 * n_masses - 1:
            raise InputError(f"parameter vector: expected {3 * n_masses - 1} values, got {v.size}")
        return cls(tuple(v[0:2 * n_masses:2]), tuple(v[1:2 * n_masses:2]), tuple(v[2 * n_masses:]))


@dataclass(frozen=True)
class TwoMassParameters:
    """Physical parameters of the two-mass torsional plant (thesis eq. 3.1-3.4, Table 3.1).

    Attributes
    ----------
    J1 : float
        Motor inertia (kg m^2).
    C1 : float
        Motor viscous damping (N m s/rad).
    J2 : float
        Load inertia (kg m^2).
    C2 : float
        Load viscous damping (N m s/rad).
    K1 : float
        Shaft compliance (rad/(N m)); the stiffness is ``1/K1``.
    """

    J1: float
    C1: float
    J2: float
    C2: float
    K1: float

    names = ("J1", "C1", "J2", "C2", "K1")
    units = (INERTIA_UNIT, DAMPING_UNIT, INERTIA_UNIT, DAMPING_UNIT, COMPLIANCE_UNIT)

    def __post_init__(self):
        for field, unit in zip(fields(self), self.units):
            object.__setattr__(self, field.name, require_positive(field.name, getattr(self, field.name), unit))

    def vector(self) -> np.ndarray:
        """``[J1, C1, J2, C2, K1]``."""
        return np.array([self.J1, self.C1, self.J2, self.C2, self.K1])

    def as_dict(self) -> dict[str, float]:
        """Parameters by name."""
        return dict(zip(self.names, self.vector().tolist()))

    @classmethod
    def from_vector(cls, vector) -> "TwoMassParameters":
        """Inverse of :meth:`vector`."""
        v = np.asarray(vector, dtype=float).ravel()
        if v.size != 5:
            raise InputError(f"parameter vector: expected 5 values (J1, C1, J2, C2, K1), got {v.size}")
        return cls(*v.tolist())

    def chain(self) -> ChainParameters:
        """The same plant as a :class:`ChainParameters` with N = 2."""
        return ChainParameters((self.J1, self.J2), (self.C1, self.C2), (self.K1,))

    def natural_frequencies(self) -> dict[str, float]:
        """Resonance and antiresonance of the undamped plant (rad/s).

        The antiresonance ``1/sqrt(K1 J2)`` is the zero pair of eq. 3.4; the resonance
        ``sqrt((J1 + J2)/(K1 J1 J2))`` the complex pole pair.
        """
        return {
            "antiresonance": 1.0 / math.sqrt(self.K1 * self.J2),
            "resonance": math.sqrt((self.J1 + self.J2) / (self.K1 * self.J1 * self.J2)),
        }


# Open-loop identified plants of thesis 3.5 (Tables 3.1 and 3.2, "Open Loop" column means).
THESIS_RATIO_1_1 = TwoMassParameters(J1=2.43e-3, C1=1.26e-3, J2=1.89e-3, C2=1.14e-3, K1=0.807)
THESIS_RATIO_1_3 = TwoMassParameters(J1=2.43e-3, C1=1.26e-3, J2=7.44e-3, C2=1.14e-3, K1=0.807)
THESIS_PLANTS = {"1:1": THESIS_RATIO_1_1, "1:3": THESIS_RATIO_1_3}


def chain_matrices(n_masses: int, p: ca.SX):
    """Matrices ``A, B, C, D`` of eq. 2.1-2.2 as expressions of the parameter vector ``p``.

    Parameters
    ----------
    n_masses : int
        N >= 2.
    p : casadi.SX
        ``[J1, C1, ..., JN, CN, K1, ..., K(N-1)]``.
    """
    n = n_masses
    J = [p[2 * i] for i in range(n)]
    Cd = [p[2 * i + 1] for i in range(n)]
    K = [p[2 * n + i] for i in range(n - 1)]
    nx = 2 * n - 1
    A = ca.SX.zeros(nx, nx)
    for i in range(n):
        w = 2 * i  # row of w_{i+1}
        A[w, w] = -Cd[i] / J[i]
        if i > 0:
            A[w, w - 1] = 1 / J[i]  # torque of the shaft on the left drives the mass
        if i < n - 1:
            A[w, w + 1] = -1 / J[i]
            A[w + 1, w] = 1 / K[i]  # tau_i' = (w_i - w_{i+1}) / K_i
            A[w + 1, w + 2] = -1 / K[i]
    B = ca.SX.zeros(nx, 1)
    B[0] = 1 / J[0]
    C = ca.SX.zeros(1, nx)
    C[0] = 1
    return A, B, C, ca.SX.zeros(1, 1)


@lru_cache(maxsize=None)
def torsional_chain(n_masses: int = 2) -> LinearStateSpaceModel:
    """Symbolic N-mass torsional chain of thesis eq. 2.1-2.2.

    Parameters
    ----------
    n_masses : int, default 2
        Number of masses N >= 2. N = 2 is the plant of eq. 3.1-3.2.

    Returns
    -------
    LinearStateSpaceModel
        Input ``u`` motor torque (N m), output ``w1`` motor velocity (rad/s).
    """
    if int(n_masses) != n_masses or n_masses < 2:
        raise InputError(f"n_masses must be an integer >= 2, got {n_masses!r}")
    n_masses = int(n_masses)
    names = chain_param_names(n_masses)
    p = ca.SX.sym("p", len(names))
    A, B, C, D = chain_matrices(n_masses, p)
    states, units = [], []
    for i in range(1, n_masses + 1):
        states.append(f"w{i}")
        units.append("rad/s")
        if i < n_masses:
            states.append(f"tau{i}")
            units.append("N m")
    return linear_model(
        f"torsional{n_masses}", A, B, C, D, p,
        state_names=tuple(states), state_units=tuple(units),
        input_names=("u",), input_units=("N m",),
        output_names=("w1",), output_units=("rad/s",),
        param_names=names, param_units=chain_param_units(n_masses),
    )


def two_mass_model() -> LinearStateSpaceModel:
    """The two-mass plant of eq. 3.1-3.2, parameters ``[J1, C1, J2, C2, K1]``."""
    return torsional_chain(2)


def numeric_matrices(model: LinearStateSpaceModel, params) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` as numpy arrays for a parameter vector or dataclass."""
    vector = params.vector() if hasattr(params, "vector") else np.asarray(params, dtype=float)
    return tuple(np.array(M, dtype=float) for M in model.matrices(vector))


def transfer_function(params) -> control.TransferFunction:
    """Transfer function ``u -> w1`` of the chain through python-control's ``ss2tf``.

    Parameters
    ----------
    params : TwoMassParameters or ChainParameters
        Plant parameters.
    """
    chain = params.chain() if isinstance(params, TwoMassParameters) else params
    A, B, C, D = numeric_matrices(torsional_chain(chain.n_masses), chain.vector())
    return control.ss2tf(control.ss(A, B, C, D))


def two_mass_transfer_function_coefficients(params: TwoMassParameters) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of eq. 3.4 written out (highest power first).

    ``N_o(s) = (s^2 + C2/J2 s + 1/(K1 J2)) / J1`` and
    ``D_o(s) = s^3 + (C1/J1 + C2/J2) s^2 + (1/(K1 J1) + 1/(K1 J2) + C1 C2/(J1 J2)) s
    + (C1 + C2)/(K1 J1 J2)``.
    """
    J1, C1, J2, C2, K1 = params.vector()
    num = np.array([1.0, C2 / J2, 1.0 / (K1 * J2)]) / J1
    den = np.array([
        1.0,
        C1 / J1 + C2 / J2,
        1.0 / (K1 * J1) + 1.0 / (K1 * J2) + C1 * C2 / (J1 * J2),
        (C1 + C2) / (K1 * J1 * J2),
    ])
    return num, den


def two_mass_from_transfer_function(num, den, lenient: bool = False) -> TwoMassParameters:
    """Physical parameters from a continuous transfer function of the form of eq. 3.4.

    Inverts eq. 3.4: ``b2 = 1/J1``, ``b1/b2 = C2/J2``, ``b0/b2 = 1/(K1 J2)``,
    ``a2 = C1/J1 + C2/J2`` and ``a1 = 1/(K1 J1) + 1/(K1 J2) + C1 C2/(J1 J2)`` give the five
    parameters; ``a0`` is the redundant sixth coefficient (used by callers as a consistency check).

    Parameters
    ----------
    num : array_like
        ``[b2, b1, b0]``, numerator, highest power first.
    den : array_like
        ``[1, a2, a1, a0]``, monic denominator.
    lenient : bool, default False
        For initial guesses from noisy fits: when the damping constants come out non-positive (they
        are the weakly determined part), replace them by the total damping ``C1 + C2 = a0 K1 J1 J2``
        split in proportion to the inertias.

    Raises
    ------
    InputError
        If the coefficients do not map to positive physical parameters.
    """
    b2, b1, b0 = np.asarray(num, dtype=float)[-3:]
    den = np.asarray(den, dtype=float)
    _, a2, a1, _ = den / den[0]
    J1 = 1.0 / b2
    r_c2 = b1 / b2  # C2/J2
    r_k = b0 / b2  # 1/(K1 J2)
    C1 = J1 * (a2 - r_c2)
    inv_K1 = J1 * (a1 - r_k - C1 * r_c2 / J1)
    K1 = 1.0 / inv_K1
    J2 = 1.0 / (K1 * r_k)
    C2 = r_c2 * J2
    if lenient and (C1 <= 0 or C2 <= 0) and min(J1, J2, K1) > 0:
        total = den[3] / den[0] * K1 * J1 * J2
        if total > 0:
            C1, C2 = total * J1 / (J1 + J2), total * J2 / (J1 + J2)
    return TwoMassParameters(J1=J1, C1=C1, J2=J2, C2=C2, K1=K1)
