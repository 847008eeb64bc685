"""Road excitation of the suspension studies: the 50 s random road of thesis Fig 4.4 (section 4.5).

The thesis says only "a random signal sequence with a frequency range of 0-3.5 Hz", the bandwidth
"increases every ten seconds from 1 Hz, 1.5 Hz, 2.5 Hz to 3.5 Hz", after "an initial period of ten
seconds [with] a bandwidth of 3.5 Hz to allow for parameter convergences"; neither the type of signal
nor its amplitude is given (errata item 12). The choice made here (recorded by every study):

* **type**: band-limited white *road velocity* ``zr'`` (``kind='velocity'``): a white Gaussian sequence
  through an ideal low-pass (FFT brick wall, DC removed) of the window's bandwidth ``B``, with the same
  one-sided spectral level ``S0`` (m^2/s^2/Hz) in every window, so a window's expected velocity RMS is
  ``sqrt(S0 B)``. ``kind='displacement'`` (band-limited white road *displacement*, velocity its exact
  spectral derivative) is the alternative that was compared.
* **amplitude**: ``rms_velocity`` is the expected RMS of ``zr'`` over the 50 s record,
  ``sqrt(S0 (3.5 + 1 + 1.5 + 2.5 + 3.5) / 5)``; the default 0.05 m/s was chosen so that the passive
  rows of Table 4.1 come out close (see the ``suspension-lq`` study's findings).
* One white sequence drives every bandwidth, so the windows join without a jump of the low-frequency
  content; the spliced velocity is cross-faded over ``crossfade`` s (raised cosine) at each boundary.
  The road displacement ``zr`` is the trapezoidal integral of ``zr'`` from ``zr(0) = 0``.
* ``level='window-rms'`` is the other reading (a sensitivity run of ``suspension-lq``): the same white
  sequence, each window rescaled to the same realised velocity RMS, so the spectral level falls as the
  bandwidth grows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InputError, require_positive
from workbench.io import UNIFORM_TOLERANCE, check_uniform, read_table, sampling_interval

KINDS = ("velocity", "displacement")
LEVELS = ("spectral", "window-rms")


@dataclass(frozen=True)
class RoadWindow:
    """One window of the road: ``start <= t < stop`` (s) with bandwidth ``0-bandwidth`` Hz."""

    name: str
    start: float
    stop: float
    bandwidth: float


THESIS_WINDOWS = (
    RoadWindow("adaptation", 0.0, 10.0, 3.5),
    RoadWindow("0-1", 10.0, 20.0, 1.0),
    RoadWindow("0-1.5", 20.0, 30.0, 1.5),
    RoadWindow("0-2.5", 30.0, 40.0, 2.5),
    RoadWindow("0-3.5", 40.0, 50.0, 3.5),
)
"""The five windows of Fig 4.4; the tables report the last four."""
TABLE_WINDOWS = ("0-1", "0-1.5", "0-2.5", "0-3.5")
"""Window names of Tables 4.1 and 4.2 (the ``result.json`` column keys)."""


@dataclass(frozen=True)
class RoadSettings:
    """How :func:`thesis_road` builds the road.

    Attributes
    ----------
    rms_velocity : float
        Expected RMS of ``zr'`` over the whole record (m/s).
    kind : {'velocity', 'displacement'}
        Which signal is band-limited white: the road velocity (default) or the road displacement.
    h : float
        Sampling interval (s); 1 ms, the rollout's step.
    windows : tuple of RoadWindow
        Consecutive windows from ``t = 0``; default the thesis' five.
    crossfade : float
        Length of the raised-cosine cross-fade at each window boundary (s).
    level : {'spectral', 'window-rms'}
        ``'spectral'`` (default): one spectral level in every window, ``rms_velocity`` the expected RMS over the
        record. ``'window-rms'``: the alternative read of Fig 4.4, every window rescaled so that its realised
        velocity RMS is exactly ``rms_velocity`` (the spectral level then falls as the bandwidth grows).
    """

    rms_velocity: float = 0.05
    kind: str = "velocity"
    h: float = 1e-3
    windows: tuple = THESIS_WINDOWS
    crossfade: float = 0.1
    level: str = "spectral"

    def __post_init__(self):
        require_positive("RoadSettings.rms_velocity", self.rms_velocity, "m/s")
        require_positive("RoadSettings.h", self.h, "s")
        if self.kind not in KINDS:
            raise InputError(f"RoadSettings.kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.level not in LEVELS:
            raise InputError(f"RoadSettings.level must be one of {', '.join(LEVELS)}, got {self.level!r}")
        if not 0 <= self.crossfade < np.inf:
            raise InputError(f"RoadSettings.crossfade must be a finite number >= 0 (s), got {self.crossfade!r}")
        _check_windows(self.windows, None)

    @property
    def duration(self) -> float:
        """Length of the record (s): the end of the last window."""
        return float(self.windows[-1].stop)


def _check_windows(windows, duration, tolerance=1e-9):
    if not windows:
        raise InputError("road windows: need at least one window")
    previous = 0.0
    for w in windows:
        if not isinstance(w, RoadWindow):
            raise InputError(f"road windows: expected RoadWindow entries, got {type(w).__name__}")
        if not math.isclose(w.start, previous, abs_tol=1e-9) or not w.stop > w.start:
            raise InputError(f"road window {w.name!r}: windows must be consecutive from t = 0 with stop > start "
                             f"(got {w.start}-{w.stop} s after {previous} s)")
        if not 0 < w.bandwidth < np.inf:
            raise InputError(f"road window {w.name!r}: bandwidth must be a finite positive number (Hz), got {w.bandwidth!r}")
        previous = w.stop
    if duration is not None and previous > duration + tolerance:
        raise InputError(f"road windows end at {previous} s but the record is only {duration:.6g} s long")


@dataclass(frozen=True)
class Road:
    """A sampled road record.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times from 0 (s), uniform with step ``h``.
    zr : ndarray, shape (N,)
        Road displacement (m).
    zr_dot : ndarray, shape (N,)
        Road velocity (m/s), held over each sample by the rollout.
    h : float
        Sampling interval (s).
    windows : tuple of RoadWindow
        Analysis windows.
    description : dict
        How the record was made (settings, seed), for result.json.

    Raises
    ------
    InputError
        Arrays of different lengths, NaN or inf, non-uniform or non-increasing time, windows beyond the record.
    """

    t: np.ndarray
    zr: np.ndarray
    zr_dot: np.ndarray
    h: float
    windows: tuple = THESIS_WINDOWS
    description: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("t", "zr", "zr_dot"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.ndim != 1 or value.size < 2:
                raise InputError(f"road: {name} must be a 1-D record of at least 2 samples, got shape {value.shape}")
            if not np.all(np.isfinite(value)):
                k = int(np.flatnonzero(~np.isfinite(value))[0])
                raise InputError(f"road: {name} has a NaN or inf at sample {k}")
            object.__setattr__(self, name, value)
        if not self.t.size == self.zr.size == self.zr_dot.size:
            raise InputError(f"road: t, zr, zr_dot have different lengths ({self.t.size}, {self.zr.size}, {self.zr_dot.size})")
        h = require_positive("road: h", self.h, "s")
        check_uniform(self.t, h, label="road", column="t")  # the rule of every CSV record (workbench.io)
        if abs(self.t[0]) > UNIFORM_TOLERANCE * h:
            raise InputError(f"road: time must start at 0 s, starts at {self.t[0]:.6g} s")
        # the record covers its last sample's interval; its length is known to the sampling tolerance
        _check_windows(self.windows, self.t[-1] - self.t[0] + h, max(1e-9, UNIFORM_TOLERANCE * h))

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.size)

    def window(self, name: str) -> RoadWindow:
        """The window called ``name``."""
        for w in self.windows:
            if w.name == name:
                return w
        raise InputError(f"road: no window {name!r} (windows: {', '.join(w.name for w in self.windows)})")

    def window_slice(self, name: str) -> slice:
        """Sample indices ``k`` with ``start <= t_k < stop`` of window ``name``."""
        w = self.window(name)
        return slice(round(w.start / self.h), round(w.stop / self.h))


def _lowpass_white(white: np.ndarray, h: float, bandwidth: float, kind: str) -> np.ndarray:
    """Velocity of a band-limited (0 < f <= bandwidth) version of ``white``, per the road ``kind``."""
    spectrum = np.fft.rfft(white)
    f = np.fft.rfftfreq(white.size, h)
    spectrum[(f > bandwidth) | (f == 0)] = 0.0
    if kind == "displacement":
        spectrum = spectrum * (2j * np.pi * f)
    return np.fft.irfft(spectrum, n=white.size)


def thesis_road(rng: np.random.Generator, settings: RoadSettings = RoadSettings()) -> Road:
    """The random road of Fig 4.4: consecutive windows of band-limited white noise (module notes).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the white sequence (one ``standard_normal`` draw of N samples).
    settings : RoadSettings
        Type, amplitude, windows, step.

    Returns
    -------
    Road
        ``N = duration / h`` samples (50000 for the thesis' 50 s at 1 ms).
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"thesis_road: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    h = settings.h
    n = round(settings.duration / h)
    t = np.arange(n) * h
    white = rng.standard_normal(n)
    windows = settings.windows
    durations = np.array([w.stop - w.start for w in windows])
    bandwidths = np.array([w.bandwidth for w in windows])
    # Spectral level S0 (kind 'velocity': of zr'; kind 'displacement': of zr) from the record RMS of zr'.
    if settings.kind == "velocity":
        mean_square_per_level = float(np.sum(durations * bandwidths) / np.sum(durations))
    else:
        mean_square_per_level = float(np.sum(durations * (2 * np.pi) ** 2 * bandwidths ** 3 / 3) / np.sum(durations))
    level = settings.rms_velocity ** 2 / mean_square_per_level
    # A white sequence of variance s^2 at rate 1/h has one-sided level 2 s^2 h: s = sqrt(S0 / (2 h)).
    white = white * math.sqrt(level / (2 * h))
    signals = {bw: _lowpass_white(white, h, bw, settings.kind) for bw in sorted(set(bandwidths))}
    weights = np.zeros((len(windows), n))
    for i, w in enumerate(windows):
        weights[i] = _window_weight(t, w.start, w.stop, settings.crossfade, first=i == 0, last=i == len(windows) - 1)
    weights /= weights.sum(axis=0)
    if settings.level == "window-rms":  # each band's signal scaled to the target RMS over its own window
        for i, w in enumerate(windows):
            part = (t >= w.start) & (t < w.stop)
            signals[(i, w.bandwidth)] = signals[w.bandwidth] * settings.rms_velocity / np.sqrt(
                np.mean(signals[w.bandwidth][part] ** 2))
        zr_dot = sum(weights[i] * signals[(i, w.bandwidth)] for i, w in enumerate(windows))
    else:
        zr_dot = sum(weights[i] * signals[w.bandwidth] for i, w in enumerate(windows))
    zr = np.concatenate([[0.0], np.cumsum((zr_dot[1:] + zr_dot[:-1]) * h / 2)])
    description = {"kind": settings.kind, "level": settings.level, "rms_velocity": settings.rms_velocity,
                   "spectral_level": level if settings.level == "spectral" else None,
                   "spectral_level_unit": "m^2/s^2/Hz" if settings.kind == "velocity" else "m^2/Hz",
                   "h": h, "crossfade": settings.crossfade,
                   "windows": [(w.name, w.start, w.stop, w.bandwidth) for w in windows]}
    return Road(t=t, zr=zr, zr_dot=zr_dot, h=h, windows=windows, description=description)


def _window_weight(t, start, stop, fade, first, last):
    """Raised-cosine membership of ``t`` in ``[start, stop)``, fading over ``fade`` s centred on each inner boundary."""
    if fade <= 0:
        return ((t >= start) & (t < stop)).astype(float)

    def rise(edge):
        s = np.clip((t - (edge - fade / 2)) / fade, 0.0, 1.0)
        return 0.5 - 0.5 * np.cos(np.pi * s)

    up = np.ones_like(t) if first else rise(start)
    down = np.ones_like(t) if last else 1.0 - rise(stop)
    return up * down


def load_road(path, windows: tuple = THESIS_WINDOWS) -> Road:
    """Read a road record from a CSV with columns ``t`` (s) and ``zr_dot`` (m/s) (``zr`` optional, m).

    The file follows the rules of every CSV the workbench reads (:mod:`workbench.io`: UTF-8 with or without
    BOM, header row, ``#`` and blank lines skipped, numbers only, ``|value| <= 1e150``) and ``t`` the same
    uniform-sampling rule as every record (:func:`workbench.io.sampling_interval`), starting at 0.
    Without ``zr``, the displacement is the trapezoidal integral of ``zr_dot`` from ``zr(0) = 0``.

    Parameters
    ----------
    path : str or Path
        CSV file with a header row; ``t`` uniform from 0.
    windows : tuple of RoadWindow
        Analysis windows; they must lie inside the record.

    Raises
    ------
    InputError
        One line naming the file's line and column (:func:`workbench.io.read_table`), non-uniform time or
        time not starting at 0, windows beyond the record.
    """
    table = read_table(path, ("t", "zr_dot"), optional=("zr",), label="road")
    t, zr_dot = table["t"], table["zr_dot"]
    prefix = f"road: {table.source}"
    if t.size < 2:
        raise InputError(f"{prefix} needs at least 2 samples, has {t.size}")
    h = sampling_interval(t, label=prefix, column="t", line=table.line)
    if abs(t[0]) > UNIFORM_TOLERANCE * h:
        raise InputError(f"{prefix} line {table.line(0)}: column t must start at 0 s, starts at {float(t[0])!r} s "
                         f"(subtract the start time)")
    if "zr" in table:
        zr = table["zr"]
    else:
        zr = np.empty_like(zr_dot)
        zr[0] = 0.0
        np.cumsum((zr_dot[1:] + zr_dot[:-1]) * (h / 2), out=zr[1:])
    return Road(t=t, zr=zr, zr_dot=zr_dot, h=h, windows=windows, description={"source": str(path)})
