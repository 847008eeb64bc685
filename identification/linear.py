"""Linear black-box fits used to start the grey-box prediction-error method from the data.

An ARX model ``A(q) y = B(q) u + e`` is a linear least-squares problem; its bias under output noise
is removed by Steiglitz-McBride iterations. The discrete model is mapped to continuous time by the matrix logarithm (the exact
inverse of the zero-order-hold discretisation) and from there to physical parameters
(:func:`workbench.plants.torsional.two_mass_from_transfer_function`). No prior values enter: the
guess scales with the rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as sl
import scipy.signal as ss

from workbench.errors import InputError
from workbench.plants.torsional import TwoMassParameters, two_mass_from_transfer_function


@dataclass(frozen=True)
class DiscreteTF:
    """``y(k) = B(q^-1)/A(q^-1) u(k)`` with ``A = 1 + a_1 q^-1 + ...``, ``B = b_1 q^-1 + ...``."""

    a: np.ndarray
    b: np.ndarray
    Ts: float
    delay: int = 1

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Noise-free output from rest."""
        return ss.lfilter(np.concatenate([np.zeros(self.delay), self.b]), np.concatenate([[1.0], self.a]), u)


def _regressors(signal_y: np.ndarray, u: np.ndarray, na: int, nb: int, delay: int = 1) -> np.ndarray:
    n = u.size
    start = max(na, nb + delay - 1)
    cols = [-signal_y[start - i:n - i] for i in range(1, na + 1)]
    cols += [u[start - i:n - i] for i in range(delay, delay + nb)]
    return np.column_stack(cols)


def _stable(a: np.ndarray) -> np.ndarray:
    """``A`` polynomial with roots outside the unit circle reflected inside (same magnitude response)."""
    roots = np.roots(a)
    if np.all(np.abs(roots) < 1):
        return a
    roots = np.where(np.abs(roots) >= 1, 1 / np.conj(roots), roots)
    return np.real(np.poly(roots))


def arx(y, u, Ts: float, na: int = 3, nb: int = 3, iterations: int = 20, delay: int = 1) -> DiscreteTF:
    """ARX least squares refined by Steiglitz-McBride iterations.

    Plain ARX is biased when the noise enters at the output (its equation error weights the fit by
    ``|A(e^{jw})|^2``, emphasising high frequencies). Steiglitz-McBride refits ARX on ``u`` and ``y``
    prefiltered by ``1/A`` of the previous model, which converges to the output-error estimate for
    white output noise (Steiglitz and McBride, 1965; Ljung, 2nd ed., 10.4).

    Parameters
    ----------
    y, u : array_like, shape (N,)
        Output and input.
    Ts : float
        Sampling interval (s).
    na, nb : int
        Orders of ``A`` and ``B`` (input delay one sample).
    iterations : int
        Steiglitz-McBride passes; 0 gives plain ARX.
    delay : int
        Input delay in samples: 1 (``b_1 q^-1 + ...``, a zero-order hold) or 0 (``b_0 + b_1 q^-1 + ...``,
        a direct term, as a first-order hold gives).
    """
    y = np.asarray(y, dtype=float).ravel()
    u = np.asarray(u, dtype=float).ravel()
    start = max(na, nb + delay - 1)
    theta = np.linalg.lstsq(_regressors(y, u, na, nb, delay), y[start:], rcond=None)[0]
    for _ in range(iterations):
        a = _stable(np.concatenate([[1.0], theta[:na]]))
        y_f, u_f = ss.lfilter([1.0], a, y), ss.lfilter([1.0], a, u)
        theta = np.linalg.lstsq(_regressors(y_f, u_f, na, nb, delay), y_f[start:], rcond=None)[0]
    return DiscreteTF(theta[:na], theta[na:], Ts, delay)


def output_error_sse(y, u, Ts: float, na: int, nb: int, delay: int = 1, iterations: int = 20) -> float:
    """Sum of squared simulation errors of a black-box ``B/A`` model fitted by Steiglitz-McBride (from rest).

    An upper bound on what ``na`` poles can explain: with a flexible order it estimates the noise
    level of a record (the check "fit at the noise level" of :mod:`identification.verdict`).
    """
    y = np.asarray(y, dtype=float).ravel()
    model = arx(y, u, Ts, na, nb, iterations, delay)
    stable = DiscreteTF(_stable(np.concatenate([[1.0], model.a]))[1:], model.b, Ts, delay)
    e = y - stable.simulate(np.asarray(u, dtype=float).ravel())
    return float(e @ e)


def discrete_to_continuous(model: DiscreteTF) -> tuple[np.ndarray, np.ndarray]:
    """Continuous transfer function whose ZOH discretisation is ``model`` (matrix logarithm).

    Raises
    ------
    InputError
        If the discrete model has poles on the negative real axis or outside the unit circle,
        where no real continuous-time ZOH equivalent exists.
    """
    num = np.concatenate([np.zeros(model.delay), model.b])
    den = np.concatenate([[1.0], model.a])
    sys_d = control.tf2ss(control.tf(num, den, model.Ts))
    phi, gamma, c, d = (np.asarray(m, dtype=float) for m in (sys_d.A, sys_d.B, sys_d.C, sys_d.D))
    poles = np.linalg.eigvals(phi)
    if np.any(np.abs(poles) >= 1) or np.any((np.abs(poles.imag) < 1e-9) & (poles.real <= 0)):
        raise InputError("the ARX model of the data has no continuous-time equivalent (poles outside the unit circle or on the negative real axis)")
    n, m = gamma.shape
    block = np.block([[phi, gamma], [np.zeros((m, n)), np.eye(m)]])
    log_block = sl.logm(block) / model.Ts
    if np.max(np.abs(np.imag(log_block))) > 1e-8 * max(1.0, np.max(np.abs(log_block))):
        raise InputError("the ARX model of the data has no real continuous-time equivalent")
    log_block = np.real(log_block)
    sys_c = control.ss(log_block[:n, :n], log_block[:n, n:], c, d)
    tf = control.ss2tf(sys_c)
    return np.atleast_1d(np.squeeze(tf.num[0][0])), np.atleast_1d(np.squeeze(tf.den[0][0]))


def two_mass_initial_guess(y, u, Ts: float) -> TwoMassParameters:
    """Physical two-mass parameters from the data alone (ARX/Steiglitz-McBride -> d2c -> eq. 3.4 inverted).

    Tried with 20 Steiglitz-McBride passes, then 50, then plain ARX; the first fit that maps to
    positive physical parameters is returned.

    Raises
    ------
    InputError
        When no linear fit maps to positive physical parameters (the data do not look like a
        two-mass plant, or are not informative); pass explicit initial values instead.
    """
    reasons = []
    for iterations in (20, 50, 0):
        try:
            num, den = discrete_to_continuous(arx(y, u, Ts, 3, 3, iterations))
            num = num[-3:] if num.size >= 3 else np.concatenate([np.zeros(3 - num.size), num])
            return two_mass_from_transfer_function(num, den / den[0], lenient=True)
        except (InputError, np.linalg.LinAlgError, ValueError) as error:
            reasons.append(str(error))
    raise InputError("could not derive initial parameters from the data (" + "; ".join(reasons[:2])
                     + "); pass initial guesses with --initial J1=..,C1=..,J2=..,C2=..,K1=..")
