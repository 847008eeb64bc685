"""The thesis' IFT set-up in one place: initial estimates, iteration counts and the command signal.

Shared by ``workbench tune ift`` and the IFT study, so both start where Tables 3.1 and 3.2 start.
"""

from __future__ import annotations

import numpy as np

from identification.ift import Safeguards
from workbench.errors import InputError, require_positive
from workbench.signals import n_samples_for

THESIS_INITIAL_RHO = {
    "1:1": np.array([0.0, 0.0, 5e-3, 4e-3, 4e-3, 3e-3, 1.0]),
    "1:3": np.array([0.02, 0.002, 5e-3, 1.6e-2, 4e-3, 3e-3, 1.0]),
}
"""Column "Initial" of Tables 3.1 (ratio 1:1) and 3.2 (ratio 1:3), in ``rho`` order
``KP, KI, J1, J2, C1, C2, K1`` (:data:`workbench.controllers.cgt.RHO_NAMES`; units
:data:`~workbench.controllers.cgt.RHO_UNITS`). Copy before modifying."""

THESIS_ITERATIONS = {"1:1": 40, "1:3": 70}
"""IFT iterations the thesis runs per inertia ratio (thesis 3.5)."""

SAFEGUARDS = Safeguards(project_gains=True, stability_check=True, max_relative_step=0.2, backoff=True)
"""The safeguards of ``workbench tune ift --safeguards`` and of the study's safeguarded methods:
``KP, KI >= 0`` and positive estimates, stability of the estimated loop with step halving, a 20 %
trust region on the physical estimates, and back-off to the last accepted estimates with half the
step when an experiment fails on the rig or ``J`` doubles."""


def reference_command(rng: np.random.Generator, duration: float, Ts: float = 0.01, amplitude: float = 10.0,
                      hold_time: float = 2.0) -> np.ndarray:
    """The command ``u_m`` of the tuning experiments: random velocity levels held ``hold_time`` seconds.

    The thesis does not give the command it used for IFT (thesis 3.5 shows only the resulting
    responses); this is our choice: levels uniform in ``[-amplitude, amplitude]`` rad/s, each held
    long enough for the reference model and the plant to settle, so every experiment excites both the
    transients and the steady state that ``J`` (eq. 3.27) weighs.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the levels (seed it from ``--seed``).
    duration : float
        Record length (s).
    Ts : float, default 0.01
        Sampling interval (s).
    amplitude : float, default 10.0
        Bound of the levels (rad/s), >= 0.
    hold_time : float, default 2.0
        Duration of each level (s).

    Returns
    -------
    ndarray, shape (N,)
        ``N = round(duration / Ts)`` samples.

    Raises
    ------
    InputError
        If ``rng`` is not a Generator, or ``duration``, ``Ts``, ``hold_time`` are not positive, or
        ``amplitude`` is negative or not finite.
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng: expected a numpy.random.Generator (seed it from --seed)")
    n = n_samples_for(duration, Ts)
    hold = max(1, int(round(require_positive("hold_time", hold_time, "s") / Ts)))
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise InputError(f"amplitude must be a finite number >= 0 rad/s, got {amplitude!r}")
    levels = rng.uniform(-amplitude, amplitude, size=-(-n // hold))
    return np.repeat(levels, hold)[:n]
