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
