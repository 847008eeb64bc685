"""Covariances of least-squares estimates that hold when the residuals are not white, and input prewhitening.

* :func:`newey_west_covariance`: the heteroscedasticity- and autocorrelation-consistent (HAC) sandwich of Newey and
  West (1987) with Andrews' (1991) AR(1) plug-in bandwidth (:func:`bartlett_bandwidth`): what the identifiers report as standard deviations when
  their residual tests fail (the classical ``s^2 (J^T J)^-1`` assumes white residuals and is too small for coloured
  ones).
* :func:`prewhitened`: the innovations of an AR fit of an input (Box-Jenkins), so that a cross-correlation test of
  residuals against a strongly coloured input keeps its level.
"""

from __future__ import annotations

import math

import numpy as np


def bartlett_bandwidth(scores: np.ndarray) -> int:
    """Andrews' (1991) automatic bandwidth of the Bartlett kernel from AR(1) fits of each score column.

    ``L = 1.1447 (alpha N)^(1/3)`` with ``alpha = sum 4 rho^2 s^4 / ((1 - rho)^6 (1 + rho)^2) / sum s^4 / (1 - rho)^4``
    (Andrews, *Econometrica* 59, 1991, eq. 6.4), at least 1 and at most ``N / 4`` samples.
    """
    g = np.asarray(scores, dtype=float)
    n = g.shape[0]
    num = den = 0.0
    for col in g.T:
        col = col - col.mean()
        denom = float(col[:-1] @ col[:-1])
        if denom == 0:
            continue
        rho = float(np.clip(col[1:] @ col[:-1] / denom, -0.97, 0.97))
        s4 = float(np.mean((col[1:] - rho * col[:-1]) ** 2)) ** 2
        num += 4 * rho**2 * s4 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s4 / (1 - rho) ** 4
    alpha = num / den if den > 0 else 0.0
    return int(min(max(math.ceil(1.1447 * (alpha * n) ** (1 / 3)), 1), n // 4))


def newey_west_covariance(jacobian, residual, bread=None, bandwidth: int | None = None) -> tuple[np.ndarray, int]:
    """Heteroscedasticity- and autocorrelation-consistent covariance of least squares (Newey and West 1987).

    ``B S B N / (N - p)`` with the bread ``B = (J^T J)^-1`` and the meat
    ``S = sum_{|l| <= L} (1 - |l| / (L + 1)) sum_t g_t g_{t-l}^T``, ``g_t = J_t e_t`` (Bartlett weights keep ``S``
    positive semi-definite; ``N / (N - p)`` is the small-sample factor of the classical ``s^2``). It holds when the
    residuals are coloured (and heteroscedastic), where ``s^2 (J^T J)^-1`` does not; for white residuals both
    agree. It is a covariance about the estimator's limit, the model's best approximation of the data: under a
    wrong model structure the estimate is biased, and no covariance covers that.

    Parameters
    ----------
    jacobian : array_like, shape (N, p)
        Jacobian ``de/dtheta`` (or the regressor) at the estimate.
    residual : array_like, shape (N,)
        Residuals.
    bread : ndarray, shape (p, p), optional
        ``(J^T J)^-1`` when already at hand (e.g. through a scaled SVD).
    bandwidth : int, optional
        ``L``; default :func:`bartlett_bandwidth` of the scores ``g_t``.

    Returns
    -------
    (ndarray (p, p), int)
        The covariance and the bandwidth ``L``.
    """
    J = np.asarray(jacobian, dtype=float)
    e = np.asarray(residual, dtype=float).ravel()
    n, p = J.shape
    g = J * e[:, None]
    L = bartlett_bandwidth(g) if bandwidth is None else int(bandwidth)
    if L <= 32:
        meat = g.T @ g
        for lag in range(1, L + 1):
            gamma = g[lag:].T @ g[:-lag]
            meat += (1 - lag / (L + 1)) * (gamma + gamma.T)
    else:  # all lags at once through the FFT
        size = 1 << int(math.ceil(math.log2(2 * n)))
        G = np.fft.rfft(g, size, axis=0)
        lagged = np.fft.irfft(G[:, :, None] * np.conj(G[:, None, :]), size, axis=0)[:L + 1]  # sum g_{t+l} g_t^T
        weights = 1.0 - np.arange(L + 1) / (L + 1)
        meat = lagged[0] + np.einsum("l,lij->ij", weights[1:], lagged[1:] + np.transpose(lagged[1:], (0, 2, 1)))
    if bread is None:
        bread = np.linalg.inv(J.T @ J)
    cov = bread @ meat @ bread * n / max(n - p, 1)
    return 0.5 * (cov + cov.T), L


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
