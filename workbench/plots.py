"""Figures shared by studies and the CLI (matplotlib, Agg backend, never shown)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def compare_figure(data, y_model: np.ndarray, fit: float, path: Path, title: str) -> None:
    """Input, measured and model output, and their difference (the role of MATLAB's ``compare``)."""
    fig, (ax_u, ax_y, ax_e) = plt.subplots(3, 1, sharex=True, figsize=(9, 7), height_ratios=(1, 1.4, 0.8))
    ax_u.plot(data.t, data.u, lw=0.6)
    ax_u.set_ylabel("input u (N m)")
    ax_u.set_title(title)
    ax_y.plot(data.t, data.y, lw=0.6, label="measured")
    ax_y.plot(data.t, y_model, lw=0.6, ls="--", label=f"model, simulated (fit {fit:.1f} %)")
    ax_y.set_ylabel("velocity y (rad/s)")
    ax_y.legend(loc="upper right")
    ax_e.plot(data.t, data.y - y_model, lw=0.5, color="tab:gray")
    ax_e.set_ylabel("measured - model")
    ax_e.set_xlabel("time (s)")
    for ax in (ax_u, ax_y, ax_e):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def residual_figure(analysis, path: Path) -> None:
    """Residual autocorrelation and input cross-correlation with their confidence bands (``resid``)."""
    fig, (ax_e, ax_u) = plt.subplots(2, 1, figsize=(8, 5))
    ax_e.stem(analysis.lags, analysis.autocorrelation)
    ax_e.set_title(f"residual autocorrelation (whiteness p = {analysis.whiteness_p_value:.3g})")
    ax_u.stem(analysis.cross_lags, analysis.cross_correlation)
    ax_u.set_title(f"residual-input cross-correlation (independence p = {analysis.independence_p_value:.3g})")
    for ax in (ax_e, ax_u):
        ax.axhspan(-analysis.bound, analysis.bound, color="tab:blue", alpha=0.15,
                   label=f"{100 * (1 - analysis.alpha):.0f} % band")
        ax.set_xlabel("lag (samples)")
        ax.grid(alpha=0.3)
    ax_e.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
