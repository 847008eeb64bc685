"""Symbolic plant models shared by every plant of the workbench.

A model is a set of CasADi Functions with named inputs ``(x, u, p)`` and the names and units of its
signals. The parameter vector ``p`` stays symbolic, so simulations, identifications and tuning laws
built on a model get exact derivatives with respect to the physical parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True, eq=False)
class StateSpaceModel:
    """Continuous-time model ``xdot = f(x, u, p)``, ``y = h(x, u, p)``.

    Attributes
    ----------
    name : str
        Short identifier, used to name generated Functions.
    f : casadi.Function
        Dynamics ``(x, u, p) -> (xdot)``.
    h : casadi.Function
        Output map ``(x, u, p) -> (y)``.
    state_names, input_names, output_names, param_names : tuple of str
        Signal names in vector order.
    state_units, input_units, output_units, param_units : tuple of str
        Units matching the names.
    """

    name: str
    f: ca.Function
    h: ca.Function
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    param_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]
    param_units: tuple[str, ...]

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def ny(self) -> int:
        """Number of outputs."""
        return len(self.output_names)

    @property
    def np(self) -> int:
        """Number of parameters."""
        return len(self.param_names)


@dataclass(frozen=True, eq=False)
class LinearStateSpaceModel(StateSpaceModel):
    """A :class:`StateSpaceModel` that is linear in ``x`` and ``u`` for every ``p``.

    Attributes
    ----------
    matrices : casadi.Function
        ``(p) -> (A, B, C, D)`` with ``f = A x + B u`` and ``h = C x + D u``.
    """

    matrices: ca.Function = None


def linear_model(name: str, A: ca.SX, B: ca.SX, C: ca.SX, D: ca.SX, p: ca.SX, **names) -> LinearStateSpaceModel:
    """Build a :class:`LinearStateSpaceModel` from symbolic matrices in ``p``.

    Parameters
    ----------
    name : str
        Model name.
    A, B, C, D : casadi.SX
        State-space matrices, expressions of ``p`` only.
    p : casadi.SX
        Symbolic parameter vector.
    **names
        The ``*_names`` and ``*_units`` fields of :class:`StateSpaceModel`.
    """
    nx, nu = B.shape
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    f = ca.Function("f", [x, u, p], [A @ x + B @ u], ["x", "u", "p"], ["xdot"])
    h = ca.Function("h", [x, u, p], [C @ x + D @ u], ["x", "u", "p"], ["y"])
    matrices = ca.Function("matrices", [p], [A, B, C, D], ["p"], ["A", "B", "C", "D"])
    return LinearStateSpaceModel(name=name, f=f, h=h, matrices=matrices, **names)
