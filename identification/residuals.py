"""Residual analysis of an identified model (the role of MATLAB's ``resid``).

Two classical tests (Ljung, *System Identification*, 2nd ed., 16.6):

* whiteness: the normalised autocorrelation ``r_e(k)``, ``k = 1..M``, of a correct model's prediction
  errors is asymptotically ``N(0, 1/N)``; the portmanteau statistic ``N sum r_e(k)^2`` is
  ``chi^2(M)``.
* input independence: the normalised cross-correlation ``r_eu(k)``, ``k = -M..M``, is asymptotically
  ``N(0, 1/N)`` when the input is white, and ``N sum r_eu(k)^2`` is ``chi^2(2M+1)``. For coloured inputs
  the test is conservative in the sense that it flags more often; the report says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal, stats


@dataclass(frozen=True)
class ResidualAnalysis:
    """Correlation tests of prediction errors.

    Attributes
    ----------
    lags : ndarray
        ``1..M`` for the autocorrelation.
    autocorrelation : ndarray
        ``r_e(k)`` at ``lags``.
    cross_lags : ndarray
        ``-M..M``.
    cross_correlation : ndarray
        ``r_eu(k)``: correlation of ``e(t + k)`` with ``u(t)``.
    bound : float
        Half-width of the ``1 - alpha`` confidence band, ``z_{1-alpha/2} / sqrt(N)``.
    whiteness_p_value, independence_p_value : float
        p-values of the two portmanteau tests.
    white, independent : bool
        Whether the tests pass at level ``alpha``.
    alpha : float
        Significance level.
    """

    lags: np.ndarray
    autocorrelation: np.ndarray
    cross_lags: np.ndarray
    cross_correlation: np.ndarray
    bound: float
    whiteness_p_value: float
    independence_p_value: float
    white: bool
    independent: bool
    alpha: float

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {
            "max_lag": int(self.lags[-1]),
            "alpha": self.alpha,
            "whiteness_p_value": self.whiteness_p_value,
            "white": self.white,
            "independence_p_value": self.independence_p_value,
            "independent": self.independent,
            "max_abs_autocorrelation": float(np.max(np.abs(self.autocorrelation))),
            "max_abs_cross_correlation": float(np.max(np.abs(self.cross_correlation))),
            "confidence_bound": self.bound,
        }


def _normalised_correlation(a: np.ndarray, b: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """``sum_t a(t + k) b(t) / (N std(a) std(b))`` for each lag k."""
    a = a - a.mean()
    b = b - b.mean()
    n = a.size
    scale = n * a.std() * b.std()
    if scale == 0:
        return np.zeros(lags.size)
    full = signal.correlate(a, b, mode="full", method="fft")  # full[n - 1 + k] = sum_t a(t + k) b(t)
    return full[n - 1 + lags] / scale


def residual_analysis(e, u, max_lag: int = 25, alpha: float = 0.01) -> ResidualAnalysis:
    """Whiteness and input-independence tests of the prediction errors ``e``.

    Parameters
    ----------
    e : array_like, shape (N,)
        Prediction errors (residuals).
    u : array_like, shape (N,)
        Input.
    max_lag : int, default 25
        Largest lag M.
    alpha : float, default 0.01
        Significance level.
    """
    e = np.asarray(e, dtype=float).ravel()
    u = np.asarray(u, dtype=float).ravel()
    n = e.size
    lags = np.arange(1, max_lag + 1)
    cross_lags = np.arange(-max_lag, max_lag + 1)
    r_e = _normalised_correlation(e, e, lags)
    r_eu = _normalised_correlation(e, u, cross_lags)
    q_white = n * float(np.sum(r_e**2))
    q_indep = n * float(np.sum(r_eu**2))
    p_white = float(stats.chi2.sf(q_white, lags.size))
    p_indep = float(stats.chi2.sf(q_indep, cross_lags.size))
    return ResidualAnalysis(
        lags=lags, autocorrelation=r_e, cross_lags=cross_lags, cross_correlation=r_eu,
        bound=float(stats.norm.ppf(1 - alpha / 2) / np.sqrt(n)),
        whiteness_p_value=p_white, independence_p_value=p_indep,
        white=p_white > alpha, independent=p_indep > alpha, alpha=alpha,
    )


def fit_percent(y, y_hat) -> float:
    """Normalised root-mean-square fit, ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)`` (MATLAB ``compare``)."""
    y = np.asarray(y, dtype=float).ravel()
    y_hat = np.asarray(y_hat, dtype=float).ravel()
    spread = np.linalg.norm(y - y.mean())
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread)) if spread > 0 else float("nan")


def bartlett_bandwidth(scores: np.ndarray) -> int:
    """Andrews' (1991) automatic bandwidth of the Bartlett kernel from AR(1) fits of each score column.

    ``L = 1.1447 (alpha N)^(1/3)`` with ``alpha = sum 4 rho^2 s^4 / ((1 - rho)^6 (1 + rho)^2) / sum s^4 / (1 - rho)^4``
    (Andrews, *Econometrica* 59, 1991, eq. 6.4), capped at ``N / 4`` samples.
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
    return int(min(max(np.ceil(1.1447 * (alpha * n) ** (1 / 3)), 1), n // 4))


def hac_covariance(jac, e, bread=None, bandwidth: int | None = None) -> tuple[np.ndarray, int]:
    """Newey-West (HAC) sandwich covariance of a least-squares estimate ``min sum e_t^2``.

    ``cov = B S B`` with the bread ``B = (J^T J)^-1`` and the meat
    ``S = sum_{|l| <= L} (1 - |l|/(L + 1)) sum_t g_t g_{t-l}^T``, ``g_t = e_t J_t^T`` (Newey and West,
    *Econometrica* 55, 1987; Bartlett weights keep ``S`` positive semi-definite). It holds when the
    residuals are coloured (and heteroscedastic), where ``sigma^2 (J^T J)^-1`` does not; for white
    residuals both agree. The covariance is about the estimator's limit, the model's best approximation
    of the data: under a wrong model structure the estimate is biased and no covariance covers that.

    Parameters
    ----------
    jac : array_like, shape (N, n)
        Jacobian ``de/dtheta`` at the estimate.
    e : array_like, shape (N,)
        Residuals.
    bread : ndarray, shape (n, n), optional
        ``(J^T J)^-1`` when already at hand (e.g. through a scaled SVD).
    bandwidth : int, optional
        ``L``; default :func:`bartlett_bandwidth`.

    Returns
    -------
    cov : ndarray, shape (n, n)
    bandwidth : int
        The ``L`` used.
    """
    jac = np.asarray(jac, dtype=float)
    e = np.asarray(e, dtype=float).ravel()
    g = jac * e[:, None]
    L = bartlett_bandwidth(g) if bandwidth is None else int(bandwidth)
    meat = g.T @ g
    for lag in range(1, L + 1):
        gamma = g[lag:].T @ g[:-lag]
        meat += (1 - lag / (L + 1)) * (gamma + gamma.T)
    if bread is None:
        bread = np.linalg.inv(jac.T @ jac)
    return bread @ meat @ bread, L
