"""Experiments: measured records, and the virtual ECP 205 rig that produces them.

:class:`Experiment` is the interface a rig offers (an input sequence or a controller in, a
:class:`ExperimentData` record out), so a real ECP 205 driver can stand in for
:class:`VirtualECP205`. The virtual rig simulates the plant through the compiled CasADi rollout
of :mod:`workbench.simulation` and adds the measurement chain of the ECP 205: white noise on the
velocity and the quantisation of a velocity derived from an incremental encoder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from workbench.compile import compiled, evaluate
from workbench.errors import InputError, require_positive
from workbench.plants.base import LinearStateSpaceModel
from workbench.plants.torsional import TwoMassParameters, two_mass_model
from workbench.simulation import simulate, zoh_matrices


@dataclass(frozen=True)
class ExperimentData:
    """A uniformly sampled single-input single-output record.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times (s), uniform with step ``Ts``.
    u : ndarray, shape (N,)
        Input (N m), held over each sample.
    y : ndarray, shape (N,)
        Measured output (rad/s).
    Ts : float
        Sampling interval (s).
    r : ndarray or None
        Reference, for closed-loop records.
    meta : dict
        Provenance (rig, noise levels, seed, true parameters for virtual rigs).
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    Ts: float
    r: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("t", "u", "y"):
            values = np.asarray(getattr(self, name), dtype=float).ravel()
            if not np.all(np.isfinite(values)):
                bad = int(np.flatnonzero(~np.isfinite(values))[0])
                raise InputError(f"column {name}: NaN or inf at sample {bad}")
            object.__setattr__(self, name, values)
        if not (self.t.size == self.u.size == self.y.size):
            raise InputError(f"columns t, u, y differ in length ({self.t.size}, {self.u.size}, {self.y.size})")
        if self.r is not None:
            r = np.asarray(self.r, dtype=float).ravel()
            if r.size != self.t.size:
                raise InputError(f"column r: {r.size} samples beside {self.t.size} of t, u, y")
            if not np.all(np.isfinite(r)):
                raise InputError(f"column r: NaN or inf at sample {int(np.flatnonzero(~np.isfinite(r))[0])}")
            object.__setattr__(self, "r", r)
        require_positive("Ts", self.Ts, "s")

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return self.t.size

    def split(self, fraction: float) -> tuple["ExperimentData", "ExperimentData"]:
        """Estimation and validation parts: the first ``fraction`` of the record and the rest.

        Raises
        ------
        InputError
            Unless both parts get at least one sample.
        """
        k = int(round(fraction * self.n_samples)) if 0 < fraction < 1 else 0
        if not 0 < k < self.n_samples:
            raise InputError(f"fraction must leave samples in both parts (0 < fraction < 1), got {fraction!r}")
        part = lambda s: ExperimentData(self.t[s] - self.t[s][0], self.u[s], self.y[s], self.Ts,
                                        None if self.r is None else self.r[s], dict(self.meta))
        return part(slice(0, k)), part(slice(k, None))


@dataclass(frozen=True)
class DiscreteController:
    """A discrete-time controller ``(xc, r, y, q) -> (xc_next, u)`` run at the rig's rate.

    Attributes
    ----------
    step : casadi.Function
        Inputs ``xc`` (controller state), ``r`` (reference sample), ``y`` (measured output),
        ``q`` (controller parameters); outputs ``xc_next`` and ``u``.
    q : ndarray
        Controller parameters used by :meth:`Experiment.run_controller`.
    name : str
        Label for reports.
    """

    step: ca.Function
    q: np.ndarray
    name: str = "controller"

    @property
    def nxc(self) -> int:
        """Number of controller states."""
        return self.step.size1_in(0)


@runtime_checkable
class Experiment(Protocol):
    """What a rig (virtual or real) offers the identification and tuning methods."""

    Ts: float

    def run(self, u: np.ndarray) -> ExperimentData:
        """Apply the open-loop input ``u`` (one value per sample) and return the record."""

    def run_controller(self, controller: DiscreteController, r: np.ndarray) -> ExperimentData:
        """Close the loop with ``controller`` on the reference ``r`` and return the record."""


@dataclass(frozen=True)
class SensorSettings:
    """Velocity measurement chain of the virtual ECP 205.

    Attributes
    ----------
    noise_std : float
        Standard deviation of white noise on the measured velocity (rad/s).
    encoder_counts : int or None
        Encoder counts per revolution; the velocity is quantised to the resolution of a
        backward difference of the encoder angle over one sample, ``2 pi / (counts Ts)`` rad/s.
        ``None`` disables quantisation. The default 16000 counts/rev is the ECP 205's encoder.
    """

    noise_std: float = 0.01
    encoder_counts: int | None = 16000

    def __post_init__(self):
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            raise InputError(f"noise_std must be >= 0 rad/s, got {self.noise_std!r}")
        if self.encoder_counts is not None and (int(self.encoder_counts) != self.encoder_counts or self.encoder_counts < 1):
            raise InputError(f"encoder_counts must be a positive integer or None, got {self.encoder_counts!r}")

    def resolution(self, Ts: float) -> float:
        """Velocity quantum (rad/s), 0 without quantisation."""
        return 0.0 if self.encoder_counts is None else 2 * math.pi / (self.encoder_counts * Ts)


def quantise(y, resolution: float):
    """Round ``y`` to multiples of ``resolution`` (identity for 0); works on numpy and CasADi."""
    if resolution == 0:
        return y
    floor = ca.floor if isinstance(y, (ca.MX, ca.SX)) else np.floor
    return resolution * floor(y / resolution + 0.5)


@lru_cache(maxsize=16)
def _closed_loop_rollout(model: LinearStateSpaceModel, step: ca.Function, Ts: float, n: int, resolution: float):
    """:func:`_closed_loop_function`, compiled; cached on disk under the serialisation of its one-sample
    version (everything but ``n``), which is cheap to compute and covers every part it is built from."""
    return compiled(_closed_loop_function(model, step, Ts, n, resolution),
                    key=f"{_closed_loop_function(model, step, Ts, 1, resolution).serialize()}|n={n}")


def _closed_loop_function(model: LinearStateSpaceModel, step: ca.Function, Ts: float, n: int, resolution: float):
    """One call for a whole closed-loop experiment.

    Inputs ``x0, xc0, r (1 x N), noise (1 x N), p, q``; outputs ``y_measured (1 x N)``,
    ``u (1 x N)``, ``x (nx x N)``.
    """
    nx, nxc = model.nx, step.size1_in(0)
    z = ca.SX.sym("z", nx + nxc)
    r = ca.SX.sym("r")
    noise = ca.SX.sym("noise")
    phi = ca.SX.sym("Phi", nx, nx)
    gamma = ca.SX.sym("Gamma", nx, 1)
    c_row = ca.SX.sym("C", 1, nx)
    q = ca.SX.sym("q", step.size1_in(3))
    x, xc = z[:nx], z[nx:]
    y_meas = quantise(c_row @ x + noise, resolution)
    xc_next, u = step(xc, r, y_meas, q)
    z_next = ca.vertcat(phi @ x + gamma @ u, xc_next)
    loop = ca.Function("loop", [z, ca.vertcat(r, noise), phi, gamma, c_row, q], [z_next, ca.vertcat(y_meas, u), x])
    roll = loop.mapaccum("closed_loop", n)
    x0 = ca.MX.sym("x0", nx)
    xc0 = ca.MX.sym("xc0", nxc)
    rn = ca.MX.sym("rn", 2, n)
    p = ca.MX.sym("p", model.np)
    qm = ca.MX.sym("q", q.numel())
    phi_p, gamma_p = zoh_matrices(model, Ts)(p)
    c_p = model.matrices(p)[2]
    _, measured, states = roll(ca.vertcat(x0, xc0), rn, phi_p, gamma_p, c_p, qm)
    return ca.Function("closed_loop_experiment", [x0, xc0, rn, p, qm], [measured, states],
                       ["x0", "xc0", "rn", "p", "q"], ["yu", "x"])


class VirtualECP205:
    """Simulated ECP 205 torsional rig (two masses, Ts = 0.01 s by default).

    Parameters
    ----------
    params : TwoMassParameters
        True plant.
    rng : numpy.random.Generator
        Source of the measurement noise.
    Ts : float, default 0.01
        Sampling interval (s), as in thesis 3.5.
    sensor : SensorSettings, optional
        Velocity noise and encoder quantisation.
    """

    def __init__(self, params: TwoMassParameters, rng: np.random.Generator, Ts: float = 0.01,
                 sensor: SensorSettings | None = None):
        if not isinstance(params, TwoMassParameters):
            raise InputError("params: expected TwoMassParameters")
        if not isinstance(rng, np.random.Generator):
            raise InputError("rng: expected a numpy.random.Generator (seed it from --seed)")
        self.params = params
        self.rng = rng
        self.Ts = require_positive("Ts", Ts, "s")
        self.sensor = sensor or SensorSettings()
        self.model = two_mass_model()

    def _meta(self) -> dict:
        return {"rig": "virtual ECP 205", "true_params": self.params.as_dict(),
                "noise_std": self.sensor.noise_std, "encoder_counts": self.sensor.encoder_counts}

    def run(self, u) -> ExperimentData:
        """Open-loop experiment from rest: apply ``u`` and measure the motor velocity."""
        u = np.asarray(u, dtype=float).ravel()
        sim = simulate(self.model, self.params, u, self.Ts)
        noisy = sim.y[0] + self.sensor.noise_std * self.rng.standard_normal(u.size)
        y = quantise(noisy, self.sensor.resolution(self.Ts))
        return ExperimentData(sim.t, u, y, self.Ts, meta=self._meta())

    def run_controller(self, controller: DiscreteController, r) -> ExperimentData:
        """Closed-loop experiment from rest; the controller sees the noisy, quantised velocity."""
        r = np.asarray(r, dtype=float).ravel()
        fun = _closed_loop_rollout(self.model, controller.step, self.Ts, r.size, self.sensor.resolution(self.Ts))
        noise = self.sensor.noise_std * self.rng.standard_normal(r.size)
        yu, _ = evaluate(fun, np.zeros(self.model.nx), np.zeros(controller.nxc), np.vstack([r, noise]),
                         self.params.vector(), np.asarray(controller.q, dtype=float))
        t = np.arange(r.size) * self.Ts
        return ExperimentData(t, yu[1], yu[0], self.Ts, r=r, meta={**self._meta(), "controller": controller.name})
