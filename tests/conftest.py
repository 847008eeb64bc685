"""Independent reference computations shared by the plant, simulation, experiment and PEM tests.

Nothing here imports the library's matrix builders or discretisers: the chain is rebuilt from its
physics (torque balance on each mass, shaft torque rate from the velocity difference) with an
incidence matrix, and discretised with ``scipy.linalg.expm``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sl


def chain_matrices_by_hand(inertia, damping, compliance):
    """``A, B, C`` of thesis eq. 2.1-2.2 from the physics, in the interleaved state order.

    With velocities ``w`` (N), shaft torques ``tau`` (N-1) and the incidence matrix
    ``D[i, i] = 1, D[i, i+1] = -1``: ``J w' = -C w - D^T tau + e_1 u`` and ``K tau' = D w``.
    The block system in ``[w; tau]`` is then permuted to ``[w1, tau1, w2, ..., tau_{N-1}, wN]``.
    """
    J = np.asarray(inertia, dtype=float)
    Cd = np.asarray(damping, dtype=float)
    K = np.asarray(compliance, dtype=float)
    n = J.size
    D = np.zeros((n - 1, n))
    D[np.arange(n - 1), np.arange(n - 1)] = 1.0
    D[np.arange(n - 1), np.arange(1, n)] = -1.0
    A_block = np.block([
        [-np.diag(Cd / J), -np.diag(1 / J) @ D.T],
        [np.diag(1 / K) @ D, np.zeros((n - 1, n - 1))],
    ])
    B_block = np.zeros((2 * n - 1, 1))
    B_block[0, 0] = 1 / J[0]
    order = []
    for i in range(n):
        order.append(i)  # w_{i+1}
        if i < n - 1:
            order.append(n + i)  # tau_{i+1}
    A = A_block[np.ix_(order, order)]
    B = B_block[order]
    C = np.zeros((1, 2 * n - 1))
    C[0, 0] = 1.0
    return A, B, C


def chain_vector_to_lists(vector, n_masses):
    """Split ``[J1, C1, ..., JN, CN, K1, ..., K(N-1)]`` into inertia, damping, compliance."""
    v = np.asarray(vector, dtype=float)
    return v[0:2 * n_masses:2], v[1:2 * n_masses:2], v[2 * n_masses:]


def expm_zoh(A, B, Ts):
    """Exact ZOH discretisation ``Phi = e^{A Ts}``, ``Gamma = int_0^Ts e^{A s} ds B`` via one expm."""
    nx, nu = B.shape
    M = sl.expm(np.block([[A, B], [np.zeros((nu, nx + nu))]]) * Ts)
    return M[:nx, :nx], M[:nx, nx:]


def zoh_recursion(Phi, Gamma, C, u, x0):
    """``x[k+1] = Phi x[k] + Gamma u[k]``, ``y[k] = C x[k]``; returns ``x (nx, N)``, ``y (ny, N)``, ``x_N``."""
    u = np.atleast_2d(u)
    n = u.shape[1]
    x = np.empty((Phi.shape[0], n))
    xk = np.asarray(x0, dtype=float).copy()
    for k in range(n):
        x[:, k] = xk
        xk = Phi @ xk + Gamma @ u[:, k]
    return x, C @ x, xk


def ladder_frequency_response(inertia, damping, compliance, s):
    """``w1/u`` at the complex frequency ``s`` from the mechanical impedance ladder.

    ``Z_N = J_N s + C_N``; ``Z_i = J_i s + C_i + 1 / (K_i s + 1/Z_{i+1})`` (a shaft of compliance
    ``K_i`` in series with the rest of the chain); ``G = 1/Z_1``.
    """
    J, Cd, K = (np.asarray(v, dtype=float) for v in (inertia, damping, compliance))
    Z = J[-1] * s + Cd[-1]
    for i in range(J.size - 2, -1, -1):
        Z = J[i] * s + Cd[i] + 1.0 / (K[i] * s + 1.0 / Z)
    return 1.0 / Z


def relative_max_error(actual, expected):
    """``max |actual - expected| / max |expected|``."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    return float(np.max(np.abs(actual - expected)) / np.max(np.abs(expected)))


@pytest.fixture
def rng():
    """A seeded generator: every random test is reproducible."""
    return np.random.default_rng(20240611)
