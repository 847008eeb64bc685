"""Independent reference simulator of an N-mass torsional chain (thesis eq. 2.1-2.2), written from the physics.

Nothing here comes from the library's models or simulators: the chain is rebuilt from the torque
balance on each mass, ``J_i w_i' = -C_i w_i + tau_{i-1} - tau_i`` (``tau_0 = u``, ``tau_N = 0``), and
the shaft torque rate, ``K_i tau_i' = w_i - w_{i+1}`` (``K_i`` a compliance), in the interleaved
state order ``[w1, tau1, w2, ..., tau_{N-1}, wN]``; the output is the motor velocity ``w1``.

The record is integrated exactly for the input the DAC really applies between samples:

* ``'zoh'``: held constant over each sample interval (a DAC);
* ``'foh'``: interpolated linearly between samples (what python-control's ``forced_response`` and
  MATLAB ``lsim`` with ``'foh'`` assume).

Both are integrated exactly (one ``scipy.linalg.expm`` of an augmented matrix, :func:`hold_matrices`)
on a grid ``substeps`` times finer than the record's, on which the interpolated input is itself
exactly zero- or first-order held; :func:`simulate_chain_ode` integrates the same record with
``scipy.integrate.solve_ivp`` (a different algorithm entirely) for cross-checks on short records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl
from scipy.integrate import solve_ivp

from workbench.errors import InputError

INTERSAMPLE = ("zoh", "foh")


@dataclass(frozen=True)
class Chain:
    """Physical parameters of an N-mass chain: inertias (kg m^2), damping (N m s/rad), compliances (rad/(N m))."""

    inertia: tuple
    damping: tuple
    compliance: tuple

    def __post_init__(self):
        n = len(self.inertia)
        if n < 2 or len(self.damping) != n or len(self.compliance) != n - 1:
            raise InputError("chain: need N >= 2 inertias and dampings and N - 1 compliances")
        if not all(np.isfinite(v) and v > 0 for v in (*self.inertia, *self.damping, *self.compliance)):
            raise InputError("chain: every inertia, damping and compliance must be finite and positive")

    @property
    def n_masses(self) -> int:
        """N."""
        return len(self.inertia)

    def two_mass_dict(self) -> dict:
        """``{J1, C1, J2, C2, K1}`` of a two-mass chain."""
        if self.n_masses != 2:
            raise InputError("chain: two_mass_dict needs a two-mass chain")
        (J1, J2), (C1, C2), (K1,) = self.inertia, self.damping, self.compliance
        return {"J1": J1, "C1": C1, "J2": J2, "C2": C2, "K1": K1}


def chain_state_space(chain: Chain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A, B, C`` of eq. 2.1-2.2, written row by row from the torque balances."""
    n = chain.n_masses
    nx = 2 * n - 1
    A = np.zeros((nx, nx))
    for i in range(n):
        w = 2 * i
        J, Cd = chain.inertia[i], chain.damping[i]
        A[w, w] -= Cd / J
        if i > 0:  # the shaft on the left (tau_{i}) drives mass i+1 forward
            A[w, w - 1] += 1.0 / J
        if i < n - 1:  # the shaft on the right brakes it; its torque grows with the speed difference
            K = chain.compliance[i]
            A[w, w + 1] -= 1.0 / J
            A[w + 1, w] += 1.0 / K
            A[w + 1, w + 2] -= 1.0 / K
    B = np.zeros((nx, 1))
    B[0, 0] = 1.0 / chain.inertia[0]
    C = np.zeros((1, nx))
    C[0, 0] = 1.0
    return A, B, C


def _fine_input(u: np.ndarray, substeps: int, intersample: str) -> np.ndarray:
    """The record's input on the fine grid: repeated (zoh) or linearly interpolated (foh)."""
    if intersample == "zoh":
        return np.repeat(u, substeps)
    coarse = np.arange(u.size) * substeps
    fine = np.arange(u.size * substeps)
    return np.interp(fine, coarse, u)  # after the last sample: held (no later sample to reach)


def hold_matrices(chain: Chain, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Phi, Gamma0, Lambda`` over a step ``h`` from one ``scipy.linalg.expm`` of an augmented matrix.

    For ``u(t) = u_k + (u_{k+1} - u_k) s / h`` on ``s in [0, h]``:
    ``x_{k+1} = Phi x_k + (Gamma0 - Lambda) u_k + Lambda u_{k+1}``, with
    ``Gamma0 = int_0^h e^{A s} ds B`` (the ZOH input matrix) and ``Lambda = int_0^h e^{A (h - s)} B s/h ds``:
    the exponential of ``[[A, B, 0], [0, 0, 1/h], [0, 0, 0]] h`` holds them in its first rows.
    """
    A, B, _ = chain_state_space(chain)
    nx = A.shape[0]
    M = np.zeros((nx + 2, nx + 2))
    M[:nx, :nx] = A
    M[:nx, nx] = B[:, 0]
    M[nx, nx + 1] = 1.0 / h
    E = sl.expm(M * h)
    return E[:nx, :nx], E[:nx, nx], E[:nx, nx + 1]


def simulate_chain(chain: Chain, u, Ts: float, intersample: str = "zoh", substeps: int = 10) -> np.ndarray:
    """Noise-free motor velocity at the sample instants, from rest.

    Parameters
    ----------
    chain : Chain
        The plant.
    u : array_like, shape (N,)
        Input torque samples (N m).
    Ts : float
        Sampling interval (s).
    intersample : {'zoh', 'foh'}
        The input between samples (see the module notes).
    substeps : int
        Fine steps per sample interval (>= 1).
    """
    if intersample not in INTERSAMPLE:
        raise InputError(f"intersample must be one of {', '.join(INTERSAMPLE)}, got {intersample!r}")
    if not (np.isfinite(Ts) and Ts > 0):
        raise InputError(f"Ts must be a finite positive number, got {Ts!r}")
    if int(substeps) != substeps or substeps < 1:
        raise InputError(f"substeps must be a positive integer, got {substeps!r}")
    u = np.asarray(u, dtype=float).ravel()
    phi, gamma0, lam = hold_matrices(chain, Ts / substeps)
    uf = _fine_input(u, substeps, intersample)
    if intersample == "zoh":
        now, ahead = gamma0, np.zeros_like(gamma0)
    else:
        now, ahead = gamma0 - lam, lam
    u_next = np.append(uf[1:], uf[-1])
    x = np.zeros(phi.shape[0])
    states = np.empty((uf.size, x.size))
    for k in range(uf.size):
        states[k] = x
        x = phi @ x + now * uf[k] + ahead * u_next[k]
    return states[::substeps, 0].copy()


def simulate_chain_ode(chain: Chain, u, Ts: float, intersample: str = "zoh", rtol: float = 1e-10) -> np.ndarray:
    """The same record by ``solve_ivp`` (DOP853), interval by interval (slow: short records only)."""
    if intersample not in INTERSAMPLE:
        raise InputError(f"intersample must be one of {', '.join(INTERSAMPLE)}, got {intersample!r}")
    u = np.asarray(u, dtype=float).ravel()
    A, B, _ = chain_state_space(chain)
    x = np.zeros(A.shape[0])
    y = np.empty(u.size)
    for k in range(u.size):
        y[k] = x[0]
        u0, u1 = u[k], (u[k + 1] if intersample == "foh" and k + 1 < u.size else u[k])
        rhs = lambda t, s, u0=u0, u1=u1: A @ s + B[:, 0] * (u0 + (u1 - u0) * t / Ts)
        x = solve_ivp(rhs, (0.0, Ts), x, method="DOP853", rtol=rtol, atol=1e-14).y[:, -1]
    return y


def excitation(rng: np.random.Generator, n: int, Ts: float, level: float, hold_time: float,
               noise_fraction: float = 0.7) -> np.ndarray:
    """Random levels in ``[-level, level]`` held ``hold_time`` s, plus white Gaussian noise of std ``noise_fraction level``."""
    hold = max(1, int(round(hold_time / Ts)))
    levels = rng.uniform(-level, level, size=-(-n // hold))
    return np.repeat(levels, hold)[:n] + noise_fraction * level * rng.standard_normal(n)


@dataclass(frozen=True)
class ForeignRecord:
    """A record of an independent simulator with the truth that made it."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    Ts: float
    chain: Chain
    intersample: str
    noise_std: float


def draw_two_mass(rng: np.random.Generator) -> tuple[Chain, float]:
    """A two-mass drive unlike the thesis' ECP 205, and a sampling interval that resolves it.

    Motor inertia log-uniform in 1e-4..1 kg m^2, load ratio ``J2/J1`` in 0.3..3, anti-resonance
    ``1/sqrt(K1 J2)`` log-uniform in 10..150 rad/s, mechanical time constant ``(J1 + J2)/(C1 + C2)``
    log-uniform in 0.3..3 s with ``C1/C2`` in 0.5..2; ``Ts`` puts the resonance at 0.1..0.4 rad per sample.
    """
    J1 = 10 ** rng.uniform(-4, 0)
    J2 = J1 * 10 ** rng.uniform(np.log10(0.3), np.log10(3))
    w_anti = 10 ** rng.uniform(1, np.log10(150))
    K1 = 1.0 / (w_anti**2 * J2)
    tau = 10 ** rng.uniform(np.log10(0.3), np.log10(3))
    total = (J1 + J2) / tau
    share = 10 ** rng.uniform(np.log10(0.5), np.log10(2))
    C1, C2 = total * share / (1 + share), total / (1 + share)
    w_res = np.sqrt((J1 + J2) / (K1 * J1 * J2))
    Ts = rng.uniform(0.1, 0.4) / w_res
    return Chain((J1, J2), (C1, C2), (K1,)), float(Ts)


def foreign_record(rng: np.random.Generator, chain: Chain, Ts: float, n: int = 4000, intersample: str = "zoh",
                   noise_ratio: float = 0.01, speed: float = 10.0) -> ForeignRecord:
    """A noisy record: excitation scaled to a ``speed`` rad/s motor, white output noise ``noise_ratio`` of the output's RMS.

    The levels are held twice the slowest time constant ``sum J / sum C`` so that the record has both
    the static gain and the resonance.
    """
    tau = sum(chain.inertia) / sum(chain.damping)
    level = speed * sum(chain.damping)
    u = excitation(rng, n, Ts, level, hold_time=min(2 * tau, n * Ts / 8))
    y0 = simulate_chain(chain, u, Ts, intersample)
    noise_std = noise_ratio * float(np.sqrt(np.mean(y0**2)))
    y = y0 + noise_std * rng.standard_normal(n)
    return ForeignRecord(np.arange(n) * Ts, u, y, Ts, chain, intersample, noise_std)


def three_mass_like(rng: np.random.Generator, two: Chain) -> Chain:
    """A three-disk chain like the ECP 205's third configuration: ``two`` with a third disk on a second shaft.

    ``J3 = (0.5..1.5) J2`` on a shaft of compliance ``K2 = (0.5..2) K1``, damped like the load: the
    second mode lies near the first, inside the band the record excites, and a two-mass model cannot
    describe both.
    """
    (J1, J2), (C1, C2), (K1,) = two.inertia, two.damping, two.compliance
    J3 = J2 * rng.uniform(0.5, 1.5)
    K2 = K1 * 10 ** rng.uniform(np.log10(0.5), np.log10(2))
    return Chain((J1, J2, J3), (C1, C2, C2 * J3 / J2), (K1, K2))
