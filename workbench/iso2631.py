"""ISO 2631-1 (1997) whole-body vibration: the W_k frequency weighting and the thesis' 1-hour limits.

The thesis (Tables 4.1, 4.2) compares *unweighted* RMS seat accelerations with one-hour comfort limits
per road window; it never applies the standard's frequency weighting. This module adds the weighting
so the studies can say which ranking of the schemes it changes.

W_k (vertical, seated; ISO 2631-1 Annex A, Table A.2) is the product of

* band limiting: 2nd-order Butterworth high-pass ``f1 = 0.4`` Hz and low-pass ``f2 = 100`` Hz
  (``Q1 = 1/sqrt(2)``): ``H_h = s^2 / (s^2 + w1 s / Q1 + w1^2)``, ``H_l = w2^2 / (s^2 + w2 s / Q1 + w2^2)``;
* acceleration-velocity transition ``H_t = (1 + s / w3) / (1 + s / (Q4 w4) + s^2 / w4^2)``,
  ``f3 = f4 = 12.5`` Hz, ``Q4 = 0.63``;
* upward step ``H_s = (1 + s / (Q5 w5) + s^2 / w5^2) / (1 + s / (Q6 w6) + s^2 / w6^2) (w5 / w6)^2``,
  ``f5 = 2.37`` Hz, ``Q5 = 0.91``, ``f6 = 3.35`` Hz, ``Q6 = 0.91``.

The weighted signal is the acceleration through this 8th-order filter, discretised by the bilinear
transform at the record's rate (1 kHz: the warping at 100 Hz is 3 %, at 20 Hz 0.1 %) and run as
second-order sections from rest over the whole record; window RMS values are taken afterwards.
"""

from __future__ import annotations

import math

import numpy as np

from workbench.errors import InputError, require_positive

ONE_HOUR_LIMITS = {"0-1": 0.8, "0-1.5": 0.64, "0-2.5": 0.512, "0-3.5": 0.42}
"""The thesis' ISO 2631 one-hour limits (m/s^2 RMS) per road window, as printed in Tables 4.1 and 4.2."""

WK_CORNERS = {"f1": 0.4, "f2": 100.0, "Q1": 1 / math.sqrt(2), "f3": 12.5, "f4": 12.5, "Q4": 0.63,
              "f5": 2.37, "Q5": 0.91, "f6": 3.35, "Q6": 0.91}
"""Corner frequencies (Hz) and quality factors of W_k (ISO 2631-1 Table A.2)."""


def wk_polynomials() -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of W_k(s) (descending powers of s, s in rad/s).

    Returns
    -------
    num, den : ndarray
        Coefficients, degree 5 over degree 8 (``den[0] = 1``).
    """
    c = WK_CORNERS
    w1, w2, w3, w4, w5, w6 = (2 * math.pi * c[k] for k in ("f1", "f2", "f3", "f4", "f5", "f6"))
    high = (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / c["Q1"], w1 ** 2]))
    low = (np.array([w2 ** 2]), np.array([1.0, w2 / c["Q1"], w2 ** 2]))
    transition = (np.array([1 / w3, 1.0]), np.array([1 / w4 ** 2, 1 / (c["Q4"] * w4), 1.0]))
    step = (np.array([1 / w5 ** 2, 1 / (c["Q5"] * w5), 1.0]) * (w5 / w6) ** 2,
            np.array([1 / w6 ** 2, 1 / (c["Q6"] * w6), 1.0]))
    num, den = np.array([1.0]), np.array([1.0])
    for n, d in (high, low, transition, step):
        num, den = np.polymul(num, n), np.polymul(den, d)
    return num / den[0], den / den[0]


def wk_transfer_function():
    """W_k as a ``control.TransferFunction`` (python-control), for Bode plots and analysis."""
    import control

    num, den = wk_polynomials()
    return control.tf(num, den)


def wk_magnitude(frequency) -> np.ndarray:
    """``|W_k(j 2 pi f)|`` at frequencies ``f`` (Hz), from the closed-form factors of the module notes."""
    f = np.asarray(frequency, dtype=float)
    s = 2j * np.pi * f
    c = WK_CORNERS
    w = {k: 2 * math.pi * c[k] for k in ("f1", "f2", "f3", "f4", "f5", "f6")}
    high = s ** 2 / (s ** 2 + w["f1"] / c["Q1"] * s + w["f1"] ** 2)
    low = w["f2"] ** 2 / (s ** 2 + w["f2"] / c["Q1"] * s + w["f2"] ** 2)
    transition = (1 + s / w["f3"]) / (1 + s / (c["Q4"] * w["f4"]) + (s / w["f4"]) ** 2)
    step = ((1 + s / (c["Q5"] * w["f5"]) + (s / w["f5"]) ** 2) / (1 + s / (c["Q6"] * w["f6"]) + (s / w["f6"]) ** 2)
            * (w["f5"] / w["f6"]) ** 2)
    return np.abs(high * low * transition * step)


def wk_filter(h: float) -> np.ndarray:
    """Second-order sections of W_k discretised by the bilinear transform at step ``h`` (s)."""
    from scipy import signal

    h = require_positive("h", h, "s")
    if 1 / h < 2 * 2 * WK_CORNERS["f2"]:
        raise InputError(f"h = {h} s is too coarse for W_k (need a sampling rate of at least 400 Hz)")
    num, den = wk_polynomials()
    z, p, k = signal.tf2zpk(num, den)
    zd, pd, kd = signal.bilinear_zpk(z, p, k, 1 / h)
    return signal.zpk2sos(zd, pd, kd)


def weight_acceleration(acceleration, h: float) -> np.ndarray:
    """The W_k-weighted acceleration (m/s^2): ``acceleration`` through :func:`wk_filter` from rest."""
    from scipy import signal

    a = np.asarray(acceleration, dtype=float)
    if a.ndim != 1 or not np.all(np.isfinite(a)):
        raise InputError("weight_acceleration: acceleration must be a finite 1-D record")
    return signal.sosfilt(wk_filter(h), a)


def rms(values) -> float:
    """Root mean square of a record."""
    v = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(v ** 2)))


def weighted_rms(acceleration, h: float, slices=None):
    """W_k-weighted RMS acceleration (m/s^2), of the whole record or per window.

    Parameters
    ----------
    acceleration : array_like, shape (N,)
        Seat acceleration sampled at step ``h``.
    h : float
        Sampling interval (s).
    slices : dict of str to slice, optional
        Windows (e.g. ``{name: road.window_slice(name)}``); the record is filtered once, from rest,
        and each window's RMS taken from the filtered record.

    Returns
    -------
    float, or dict of str to float when ``slices`` is given.
    """
    weighted = weight_acceleration(acceleration, h)
    if slices is None:
        return rms(weighted)
    return {name: rms(weighted[part]) for name, part in slices.items()}
