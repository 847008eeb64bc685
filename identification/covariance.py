"""Covariances of least-squares estimates that hold when the residuals are not white, and input prewhitening.

* :func:`newey_west_covariance`: the heteroscedasticity- and autocorrelation-consistent (HAC) sandwich of Newey and
  West (1987) with Andrews' (1991) AR(1) plug-in bandwidth: what the identifiers report as standard deviations when
  their residual tests fail (the classical ``s^2 (J^T J)^-1`` assumes white residuals and is too small for coloured
  ones).
* :func:`prewhitened`: the innovations of an AR fit of an input (Box-Jenkins), so that a cross-correlation test of
  residuals against a strongly coloured input keeps its level.
"""

from __future__ import annotations

import math

import numpy as np


def newey_west_covariance(jacobian, residual) -> tuple[np.ndarray, int]:
    """Heteroscedasticity- and autocorrelation-consistent covariance of least squares (Newey and West 1987).

    ``(J^T J)^-1 S (J^T J)^-1`` with ``S = sum_{|l| <= L} (1 - |l| / (L + 1)) sum_t g_t g_{t-l}^T``,
    ``g_t = J_t e_t`` (Bartlett weights keep ``S`` positive semi-definite), scaled by ``N / (N - p)``. The bandwidth
    is Andrews' (1991) AR(1) plug-in ``L = 1.1447 (alpha N)^(1/3)``, ``alpha = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)``,
    ``rho`` the lag-one autocorrelation of the residuals (at most 0.999), and at most ``N / 4``.

    Returns
    -------
    (ndarray (p, p), int)
        The covariance and the bandwidth ``L``.
    """
    J = np.asarray(jacobian, dtype=float)
    e = np.asarray(residual, dtype=float).ravel()
    n, p = J.shape
    centred = e - e.mean()
    denom = float(centred @ centred)
    rho = float(centred[1:] @ centred[:-1] / denom) if denom > 0 else 0.0
    rho = min(max(rho, -0.999), 0.999)
    alpha = 4 * rho ** 2 / ((1 - rho) ** 2 * (1 + rho) ** 2)
    bandwidth = int(min(math.ceil(1.1447 * (alpha * n) ** (1 / 3)), n // 4))
    g = J * e[:, None]
    size = 1 << int(math.ceil(math.log2(2 * n)))
    G = np.fft.rfft(g, size, axis=0)
    lagged = np.fft.irfft(G[:, :, None] * np.conj(G[:, None, :]), size, axis=0)[:bandwidth + 1]  # sum g_{t+l} g_t^T
    weights = 1.0 - np.arange(bandwidth + 1) / (bandwidth + 1)
    meat = lagged[0] + np.einsum("l,lij->ij", weights[1:], lagged[1:] + np.transpose(lagged[1:], (0, 2, 1)))
    bread = np.linalg.inv(J.T @ J)
    cov = bread @ meat @ bread * n / max(n - p, 1)
    return 0.5 * (cov + cov.T), bandwidth


def prewhitened(u, order: int = 10) -> np.ndarray:
    """The innovations of an AR(``order``) least-squares fit of ``u`` (Box-Jenkins prewhitening).

    A strongly coloured input makes the plain cross-correlation test flag independent residuals (its lags are then
    correlated); correlating the residuals with the input's innovations keeps the test's level.
    """
    u = np.asarray(u, dtype=float).ravel()
    u = u - u.mean()
    if u.size <= 4 * order or not np.any(u):
        return u
    lagged = np.column_stack([u[order - k - 1:u.size - k - 1] for k in range(order)])
    coef, *_ = np.linalg.lstsq(lagged, u[order:], rcond=None)
    return np.concatenate([np.zeros(order), u[order:] - lagged @ coef])
