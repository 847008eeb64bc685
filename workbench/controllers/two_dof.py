"""The CGT-based 2DOF controller of thesis 3.3 (eq. 3.5-3.11), discretised with the delta operator.

Continuous structure (Fig. 3.3): an input generator ``1/(Td s + 1)^3`` turns the command ``u_m`` into
the reference output ``y_m``; the reference model (eq. 3.5, a triple integrator driven by ``u_M``)
carries ``x_m = (y_m, y_m', y_m'')`` and ``u_M = y_m'''``; the control (eq. 3.7) is

    u_p = KP ytilde + KI x_I + Kx1 x_m1 + Kx2 x_m2 + Kx3 x_m3 + KuM u_M,   ytilde = y_m - y_p,

so that ``C_r(s) = (KuM s^4 + Kx3 s^3 + Kx2 s^2 + (Kx1 + KP) s + KI) / (s (Td s + 1)^3)`` and
``C_y(s) = (KP s + KI)/s`` (eq. 3.8-3.11).

Discretisation (eq. 3.24): every ``s`` becomes ``delta = (z - 1)/Ts``, which is a forward-Euler
realisation of the same state equations; the integrator state is strictly causal
(``x_I(k+1) = x_I(k) + Ts ytilde(k)``). The phase lead (eq. 3.25) ``(2 Ts delta + 1)/(Ts delta + 1)``
is ``(2z - 1)/z``: the applied torque is ``2 u_p(k) - u_p(k-1)``. An optional one-sample computation
delay applies it one sample later (the thesis assumes none).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from workbench.controllers.cgt import GAIN_NAMES
from workbench.errors import InputError, require_positive
from workbench.experiment import DiscreteController


@dataclass(frozen=True)
class TwoDOFSettings:
    """Fixed (non-tuned) part of the 2DOF controller.

    Attributes
    ----------
    Ts : float
        Sampling interval (s); thesis 3.5: 0.01.
    Td : float
        Time constant of the input generator (s); thesis 3.5: 0.03.
    phase_lead : bool
        Include the phase-lead compensator of eq. 3.25 (thesis: yes).
    computation_delay : bool
        Apply the torque one sample after the measurement it is computed from (thesis: no).
    """

    Ts: float = 0.01
    Td: float = 0.03
    phase_lead: bool = True
    computation_delay: bool = False

    def __post_init__(self):
        require_positive("Ts", self.Ts, "s")
        require_positive("Td", self.Td, "s")
        if self.Td <= self.Ts / 2:  # forward Euler puts the generator's triple pole at z = 1 - Ts/Td
            raise InputError(f"Td must exceed Ts/2 = {self.Ts / 2:g} s for a stable delta-operator input generator, "
                             f"got {self.Td!r}")

    @property
    def n_states(self) -> int:
        """Controller states: x_m (3), x_I, previous u_p (phase lead), applied torque (delay)."""
        return 4 + int(self.phase_lead) + int(self.computation_delay)


@lru_cache(maxsize=None)
def reference_step(settings: TwoDOFSettings) -> ca.Function:
    """Input generator and reference model, ``(x_m, u_m) -> (x_m_next, u_M)`` (eq. 3.5, 3.11).

    ``(Td delta + 1)^3 y_m = u_m`` gives ``u_M = delta^3 y_m = (u_m - x_m1 - 3 Td x_m2 - 3 Td^2 x_m3) / Td^3``
    and ``x_m(k+1) = x_m(k) + Ts (A_m x_m(k) + b_m u_M(k))``.
    """
    Ts, Td = settings.Ts, settings.Td
    xm = ca.SX.sym("x_m", 3)
    um = ca.SX.sym("u_m")
    u_M = (um - xm[0] - 3 * Td * xm[1] - 3 * Td**2 * xm[2]) / Td**3
    xm_next = xm + Ts * ca.vertcat(xm[1], xm[2], u_M)
    return ca.Function("reference", [xm, um], [xm_next, u_M], ["x_m", "u_m"], ["x_m_next", "u_M"])


def _lead_and_delay(settings: TwoDOFSettings, u_p, tail):
    """Phase lead (eq. 3.25) and the optional delay after a control law.

    ``tail`` holds their states, ``[previous u_p]`` and ``[torque held for the delay]``; returns the
    applied torque and the next values of those states.
    """
    applied, nxt, i = u_p, [], 0
    if settings.phase_lead:
        applied = 2 * u_p - tail[0]
        nxt.append(u_p)
        i = 1
    if settings.computation_delay:
        nxt.append(applied)
        applied = tail[i]
    return applied, nxt


@lru_cache(maxsize=None)
def two_dof_step(settings: TwoDOFSettings) -> ca.Function:
    """One controller sample ``(xc, r, y, k) -> (xc_next, u)`` with ``k = [KP, KI, Kx1, Kx2, Kx3, KuM]``.

    ``r`` is the command ``u_m``, ``y`` the measured motor velocity; ``u`` is the torque applied to the
    plant (after the phase lead and the optional delay). Eq. 3.7 with eq. 3.24-3.25.
    """
    xc = ca.SX.sym("xc", settings.n_states)
    r = ca.SX.sym("r")
    y = ca.SX.sym("y")
    k = ca.SX.sym("k", 6)
    xm, x_int = xc[0:3], xc[3]
    xm_next, u_M = reference_step(settings)(xm, r)
    y_tilde = xm[0] - y
    u_p = k[0] * y_tilde + k[1] * x_int + ca.dot(k[2:5], xm) + k[5] * u_M
    applied, tail = _lead_and_delay(settings, u_p, xc[4:])
    nxt = [xm_next, x_int + settings.Ts * y_tilde] + tail
    return ca.Function("two_dof", [xc, r, y, k], [ca.vertcat(*nxt), applied], ["xc", "r", "y", "q"], ["xc_next", "u"])


@lru_cache(maxsize=None)
def feedback_step(settings: TwoDOFSettings) -> ca.Function:
    """The loop ``T_o`` sees (eq. 3.32): ``u = w - C_y(delta) y`` through the same lead and delay.

    ``(xc, w, y, k) -> (xc_next, u)`` with ``xc = [x_I, previous u_p, applied]``; injecting ``w`` at the
    controller output with no command gives ``y = T_o w``, ``T_o = G_eq / (1 + C_y G_eq)``. Used by the
    gradient experiments of conventional IFT and to filter signals through an estimated loop.
    """
    n = 1 + int(settings.phase_lead) + int(settings.computation_delay)
    xc = ca.SX.sym("xc", n)
    w = ca.SX.sym("w")
    y = ca.SX.sym("y")
    k = ca.SX.sym("k", 6)
    x_int = xc[0]
    y_tilde = -y  # no command: the error is -y
    u_p = w + k[0] * y_tilde + k[1] * x_int
    applied, tail = _lead_and_delay(settings, u_p, xc[1:])
    nxt = [x_int + settings.Ts * y_tilde] + tail
    return ca.Function("feedback", [xc, w, y, k], [ca.vertcat(*nxt), applied], ["xc", "r", "y", "q"], ["xc_next", "u"])


def two_dof_controller(gains, settings: TwoDOFSettings | None = None, name: str = "CGT 2DOF") -> DiscreteController:
    """A :class:`~workbench.experiment.DiscreteController` for a rig, with numeric gains ``k`` (eq. 3.7)."""
    settings = settings or TwoDOFSettings()
    gains = np.asarray(gains, dtype=float).ravel()
    if gains.size != 6 or not np.all(np.isfinite(gains)):
        raise InputError(f"gains: expected 6 finite values {', '.join(GAIN_NAMES)}, got {gains}")
    return DiscreteController(step=two_dof_step(settings), q=gains, name=name)


def delta_polynomial_to_z(coefficients, Ts: float) -> np.ndarray:
    """Polynomial in ``delta`` (highest power first) rewritten in ``z`` with ``delta = (z - 1)/Ts``."""
    result = np.zeros(1)
    base = np.array([1.0, -1.0]) / Ts
    power = np.ones(1)
    for c in np.asarray(coefficients, dtype=float)[::-1]:
        result = np.polyadd(result, c * power)
        power = np.polymul(power, base)
    return result


def controller_transfer_functions(gains, settings: TwoDOFSettings) -> dict:
    """``C_r``, ``C_y`` and the phase lead as numerator/denominator pairs in ``z`` (eq. 3.9-3.11, 3.24-3.25).

    An independent description of :func:`two_dof_step` for checks and Bode plots.
    """
    KP, KI, Kx1, Kx2, Kx3, KuM = np.asarray(gains, dtype=float)
    Td, Ts = settings.Td, settings.Ts
    generator = np.polymul(np.polymul([Td, 1.0], [Td, 1.0]), [Td, 1.0])
    cr_num = delta_polynomial_to_z([KuM, Kx3, Kx2, Kx1 + KP, KI], Ts)
    cr_den = delta_polynomial_to_z(np.polymul([1.0, 0.0], generator), Ts)
    cy_num = delta_polynomial_to_z([KP, KI], Ts)
    cy_den = delta_polynomial_to_z([1.0, 0.0], Ts)
    lead_num = delta_polynomial_to_z([2 * Ts, 1.0], Ts)
    lead_den = delta_polynomial_to_z([Ts, 1.0], Ts)
    return {"C_r": (cr_num, cr_den), "C_y": (cy_num, cy_den), "lead": (lead_num, lead_den)}
