"""Quarter-car suspension with a damper or actuator force between the two masses (thesis eq. 4.1-4.4).

``Ms zs'' + Cs (zs' - zu') + Ks (zs - zu) = -F`` (4.1) and
``Mu zu'' + Cs (zu' - zs') + Ks (zu - zs) + Kt (zu - zr) = F`` (4.2): ``F`` is the damper (or active
actuator) force, positive when it resists extension (``F`` has the sign of ``zs' - zu'`` for a pure
damper); the sprung mass feels ``-F``, the unsprung mass ``+F``.

State order (shared interface of issue 6, ``/tmp/coord/SUSPENSION-INTERFACES.md``)::

    x = [zs - zu, zs', zu - zr, zu']

The thesis' order of eq. 4.4 is ``x_p = [zs - zu, zu - zr, zs', zu']``; :func:`thesis_state_space`
returns ``A, b, e`` in that order (the LQ design of :mod:`workbench.controllers.lq` uses it) and
:data:`TO_THESIS_ORDER` maps one to the other.

Discretisation
--------------
One sample ``h`` (1 ms in every study) is one classical RK4 step with the force ``F`` and the road
velocity ``zr'`` held constant over the sample (zero-order hold). The car is linear; its fastest mode is
the wheel hop, ``sqrt((Ks + Kt) / Mu) = 65`` rad/s for the thesis car, so ``h omega = 0.065`` and the
RK4 amplitude error per step is ``(h omega)^5 / 120 < 1e-8``: 1 ms is limited by the damper
(:mod:`workbench.plants.mr_damper`), not by the car.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError

STATE_NAMES = ("deflection", "zs_dot", "tyre_deflection", "zu_dot")
"""Names (and meaning) of the four car states: ``zs - zu`` (m), ``zs'`` (m/s), ``zu - zr`` (m), ``zu'`` (m/s)."""
TO_THESIS_ORDER = (0, 2, 1, 3)
"""``x_p = x[TO_THESIS_ORDER]`` turns the interface state into the thesis' ``x_p`` of eq. 4.4 (and back:
the permutation is its own inverse)."""


@dataclass(frozen=True)
class QuarterCarParameters:
    """Physical parameters of the quarter car (thesis 4.5: ``THESIS_CAR``).

    Attributes
    ----------
    Ms : float
        Sprung mass, a quarter of the chassis (kg).
    Mu : float
        Unsprung mass, wheel assembly (kg).
    Cs : float
        Damping of the uncontrolled suspension (N s/m), >= 0.
    Ks : float
        Suspension stiffness (N/m).
    Kt : float
        Tyre stiffness (N/m).

    Raises
    ------
    InputError
        A mass or stiffness that is not a finite positive number, or a negative or non-finite ``Cs``.
    """

    Ms: float = 504.5
    Mu: float = 62.0
    Cs: float = 400.0
    Ks: float = 1.31e4
    Kt: float = 2.52e5

    def __post_init__(self):
        units = {"Ms": "kg", "Mu": "kg", "Ks": "N/m", "Kt": "N/m"}
        for name, unit in units.items():
            value = getattr(self, name)
            if not _is_number(value) or not 0 < float(value) < np.inf:
                raise InputError(f"QuarterCarParameters.{name} must be a finite positive number ({unit}), got {value!r}")
            object.__setattr__(self, name, float(value))
        if not _is_number(self.Cs) or not 0 <= float(self.Cs) < np.inf:
            raise InputError(f"QuarterCarParameters.Cs must be a finite number >= 0 (N s/m), got {self.Cs!r}")
        object.__setattr__(self, "Cs", float(self.Cs))

    def scaled(self, **factors: float) -> QuarterCarParameters:
        """A copy with fields multiplied by factors, e.g. ``scaled(Ms=1.3)`` for the robustness runs."""
        values = {name: getattr(self, name) for name in ("Ms", "Mu", "Cs", "Ks", "Kt")}
        for name, factor in factors.items():
            if name not in values:
                raise InputError(f"QuarterCarParameters has no field {name!r}")
            values[name] = values[name] * factor
        return QuarterCarParameters(**values)

    def natural_frequencies(self) -> tuple[float, float]:
        """Body and wheel-hop frequencies of the undamped car (Hz), from the eigenvalues of the mass-spring system."""
        M = np.diag([self.Ms, self.Mu])
        K = np.array([[self.Ks, -self.Ks], [-self.Ks, self.Ks + self.Kt]])
        omega2 = np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)
        return tuple(float(np.sqrt(w) / (2 * np.pi)) for w in omega2)


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


THESIS_CAR = QuarterCarParameters()
"""The thesis' car (4.5): Ms = 504.5 kg, Mu = 62 kg, Cs = 400 N s/m, Ks = 1.31e4 N/m, Kt = 2.52e5 N/m."""


def thesis_state_space(params: QuarterCarParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A, b, e`` of eq. 4.4 (``x_p' = A x_p + b F + e zr'``) in the thesis' state order.

    Parameters
    ----------
    params : QuarterCarParameters
        The car.

    Returns
    -------
    A : ndarray, shape (4, 4)
    b : ndarray, shape (4,)
        ``[0, 0, -1/Ms, 1/Mu]``.
    e : ndarray, shape (4,)
        ``[0, -1, 0, 0]``.
    """
    Ms, Mu, Cs, Ks, Kt = params.Ms, params.Mu, params.Cs, params.Ks, params.Kt
    A = np.array([[0.0, 0.0, 1.0, -1.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [-Ks / Ms, 0.0, -Cs / Ms, Cs / Ms],
                  [Ks / Mu, -Kt / Mu, Cs / Mu, -Cs / Mu]])
    b = np.array([0.0, 0.0, -1.0 / Ms, 1.0 / Mu])
    e = np.array([0.0, -1.0, 0.0, 0.0])
    return A, b, e


def state_space(params: QuarterCarParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A, b, e`` of eq. 4.4 in the interface order ``[zs - zu, zs', zu - zr, zu']``."""
    A, b, e = thesis_state_space(params)
    order = list(TO_THESIS_ORDER)
    return A[np.ix_(order, order)], b[order], e[order]


def quarter_car_derivative(x, damper_force, zr_dot, params: QuarterCarParameters):
    """Right-hand side of eq. 4.1-4.2 in the interface state order.

    Works on floats, numpy arrays and CasADi SX/MX (a length-4 column).

    Parameters
    ----------
    x : sequence of 4, or casadi column
        ``[zs - zu, zs', zu - zr, zu']``.
    damper_force : float or casadi scalar
        ``F`` (N), positive resisting extension.
    zr_dot : float or casadi scalar
        Road velocity (m/s).
    params : QuarterCarParameters

    Returns
    -------
    list of 4
        The time derivatives of the four states.
    """
    deflection, zs_dot, tyre, zu_dot = x[0], x[1], x[2], x[3]
    spring_damper = params.Cs * (zs_dot - zu_dot) + params.Ks * deflection
    zs_ddot = (-spring_damper - damper_force) / params.Ms
    zu_ddot = (spring_damper - params.Kt * tyre + damper_force) / params.Mu
    return [zs_dot - zu_dot, zs_ddot, zu_dot - zr_dot, zu_ddot]


def seat_acceleration(x, damper_force, params: QuarterCarParameters):
    """Sprung-mass (seat) acceleration ``zs''`` of eq. 4.1 (m/s^2) for state ``x`` and force ``F``."""
    return (-params.Cs * (x[1] - x[3]) - params.Ks * x[0] - damper_force) / params.Ms


def quarter_car_step(x, damper_force, zr_dot, params: QuarterCarParameters, h: float):
    """One RK4 step of length ``h`` with ``F`` and ``zr'`` held (zero-order hold), eq. 4.1-4.4.

    Parameters
    ----------
    x : sequence of 4, numpy array or casadi column
        State ``[zs - zu, zs', zu - zr, zu']`` at the start of the step.
    damper_force, zr_dot : float or casadi scalar
        Force ``F`` (N) and road velocity (m/s) held over the step.
    params : QuarterCarParameters
    h : float
        Step (s).

    Returns
    -------
    numpy array of shape (4,) for numeric input, casadi column for symbolic input.
    """
    symbolic = _is_casadi(x) or _is_casadi(damper_force) or _is_casadi(zr_dot)
    if symbolic:
        import casadi as ca

        x = ca.vertcat(*[x[i] for i in range(4)])
        stack = ca.vertcat
    else:
        x = np.asarray(x, dtype=float).reshape(4)

        def stack(*values):
            return np.array(values)

    def f(state):
        return stack(*quarter_car_derivative(state, damper_force, zr_dot, params))
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _is_casadi(value) -> bool:
    return type(value).__module__.startswith("casadi")
