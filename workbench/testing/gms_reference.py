"""An independent reference for GMS friction identification: a hybrid GMS mass in plain Python/numpy.

Written from the equations of the thesis (eq. 5.1-5.5), sharing no code with
:mod:`workbench.plants.friction` or :mod:`identification`:

* the mass, ``m v' = u - F_f`` (eq. 5.1), ``F_f = sum_i F_i`` (eq. 5.2);
* a sticking block, ``F_i' = k_i v`` (eq. 5.3), breaks away when ``|F_i| > alpha_i s(v)``;
* a slipping block, ``F_i' = C (alpha_i sgn(v) - F_i / s(v))`` (eq. 5.4), sticks again when the
  velocity goes through zero;
* ``s(v) = F_C + (F_S - F_C) exp(-(|v| / V_S)^sigma_S)`` (eq. 5.5).

Integration (not the library's scheme): the force is held over each sample; each sample is split into
``substeps`` (default 50, five times finer than the estimator's 10) steps of ``h``, each a Strang
splitting: a half kick of the mass, the blocks over ``h`` at the mid velocity (a sticking block
``F_i += h k_i v``; a slipping block relaxed *exactly* towards ``alpha_i s(v) sgn(v)`` with the rate
``C / s(v)``, ``F_i <- F* + (F_i - F*) exp(-h C / s)``), the second half kick. A step in which the
velocity passes through zero while blocks slip is split at the crossing, where they stick; break-away
is checked at the end of each step. Optional mis-specifications: a viscous term ``F_V v`` added to the friction, or LuGre
friction (eq. 2.68-2.69, classical RK4) instead of GMS.

:func:`draw_case` draws a machine from the distribution of issue 11 item 1 (log-uniform mass 0.1-100
kg, ``F_C`` 0.01-100 N, ``F_S / F_C`` 1.1-3, ``V_S`` 1e-4-0.1 m/s, ``sigma_S`` 0.5-2, ``C`` 1-1e3 N/s,
``k_i`` 1e2-1e7 N/m, 1-4 blocks) and :func:`design_experiment` a stick-slip force for it from its time
scales (module function docstrings give the rules). Everything random goes through the
``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError

DISTRIBUTION = {"mass": (0.1, 100.0), "F_C": (0.01, 100.0), "F_S_over_F_C": (1.1, 3.0), "V_S": (1e-4, 0.1),
                "sigma_S": (0.5, 2.0), "C": (1.0, 1e3), "k": (1e2, 1e7), "blocks": (1, 4)}
"""Issue 11 item 1: every range log-uniform, the block count uniform."""


@dataclass(frozen=True)
class GMSTruth:
    """A GMS mass: ``mass`` (kg), ``C`` (N/s), ``F_S``, ``F_C`` (N), ``V_S`` (m/s), ``sigma_S``, ``alpha``, ``k`` (N/m)."""

    mass: float
    C: float
    F_S: float
    F_C: float
    V_S: float
    sigma_S: float
    alpha: tuple
    k: tuple

    def __post_init__(self):
        values = [self.mass, self.C, self.F_S, self.F_C, self.V_S, self.sigma_S, *self.alpha, *self.k]
        if not all(math.isfinite(x) and x > 0 for x in values):
            raise InputError(f"truth: every parameter must be finite and > 0, got {values}")
        if len(self.alpha) != len(self.k) or not self.alpha:
            raise InputError("truth: alpha and k need one entry per block")
        if abs(sum(self.alpha) - 1) > 1e-9 or self.F_C > self.F_S:
            raise InputError("truth: sum(alpha) must be 1 and F_C <= F_S")

    @property
    def blocks(self) -> int:
        return len(self.alpha)

    def vector(self) -> np.ndarray:
        """``[C, F_S, F_C, V_S, sigma_S, alpha_1..N, k_1..N]`` with blocks by decreasing ``k``."""
        order = np.argsort(-np.asarray(self.k))
        return np.array([self.C, self.F_S, self.F_C, self.V_S, self.sigma_S,
                         *np.asarray(self.alpha)[order], *np.asarray(self.k)[order]])


def stribeck_level(speed: float, truth: GMSTruth) -> float:
    """``s(v)`` of eq. 5.5 at ``|v| = speed``."""
    return truth.F_C + (truth.F_S - truth.F_C) * math.exp(-((speed / truth.V_S) ** truth.sigma_S))


def simulate_gms(truth: GMSTruth, u, Ts: float, substeps: int = 50, viscous: float = 0.0) -> np.ndarray:
    """Velocity (m/s) at the sample times ``k Ts`` of the GMS mass from rest, force ``u`` held over each sample.

    A step in which the velocity would pass through zero while a block slips is split at the
    crossing (linear interpolation of the predicted velocity): the slipping blocks stick there (eq. 5.4's
    end), so a slipping block's target ``alpha_i s sgn v`` never flips sign inside a step.
    ``viscous`` (N s/m) adds ``F_V v`` to the friction: a mis-specified record for a GMS fit.
    """
    u = np.asarray(u, dtype=float).ravel()
    if not (Ts > 0 and math.isfinite(Ts)) or int(substeps) < 1:
        raise InputError("Ts must be > 0 and substeps >= 1")
    h = Ts / int(substeps)
    m, C, n = truth.mass, truth.C, truth.blocks
    alpha, k = list(truth.alpha), list(truth.k)
    F_C, drop, V_S, sigma = truth.F_C, truth.F_S - truth.F_C, truth.V_S, truth.sigma_S

    def level(speed):
        return F_C + drop * math.exp(-((speed / V_S) ** sigma)) if speed > 0 else F_C + drop

    def advance(v, forces, slipping, force_in, dt):
        """One Strang step of length ``dt`` with the blocks' modes frozen; returns the new velocity."""
        half = 0.5 * dt / m
        v_mid = v + half * (force_in - sum(forces) - viscous * v)
        s = level(abs(v_mid))
        sign = 1.0 if v_mid > 0 else (-1.0 if v_mid < 0 else 0.0)
        decay = math.exp(-dt * C / s)
        for i in range(n):
            if slipping[i]:
                target = alpha[i] * s * sign
                forces[i] = target + (forces[i] - target) * decay
            else:
                forces[i] += dt * k[i] * v_mid
        return v_mid + half * (force_in - sum(forces) - viscous * v_mid)

    forces, slipping = [0.0] * n, [False] * n
    v = 0.0
    out = np.empty(u.size)
    for j, force_in in enumerate(u.tolist()):
        out[j] = v
        for _ in range(int(substeps)):
            predicted = v + h * (force_in - sum(forces) - viscous * v) / m
            if any(slipping) and v * predicted < 0.0:
                fraction = v / (v - predicted)
                advance(v, forces, slipping, force_in, fraction * h)
                slipping = [False] * n  # the velocity reached zero: every slipping block sticks
                v = advance(0.0, forces, slipping, force_in, (1.0 - fraction) * h)
            else:
                v_new = advance(v, forces, slipping, force_in, h)
                if v * v_new <= 0.0:
                    slipping = [False] * n
                v = v_new
            s_new = level(abs(v))
            for i in range(n):
                if not slipping[i] and abs(forces[i]) > alpha[i] * s_new:
                    slipping[i] = True
    return out


def simulate_lugre(mass: float, sigma_0: float, sigma_1: float, F_S: float, F_C: float, V_S: float, sigma_S: float,
                   u, Ts: float, substeps: int = 50) -> np.ndarray:
    """Velocity (m/s) at ``k Ts`` of a mass under LuGre friction (eq. 2.68-2.69), classical RK4, from rest."""
    u = np.asarray(u, dtype=float).ravel()
    h = Ts / int(substeps)

    def rates(v, z, force_in):
        s = F_C + (F_S - F_C) * math.exp(-((abs(v) / V_S) ** sigma_S))
        zdot = v - sigma_0 * abs(v) / s * z
        return (force_in - sigma_0 * z - sigma_1 * zdot) / mass, zdot

    v = z = 0.0
    out = np.empty(u.size)
    for j, force_in in enumerate(u.tolist()):
        out[j] = v
        for _ in range(int(substeps)):
            a1, b1 = rates(v, z, force_in)
            a2, b2 = rates(v + 0.5 * h * a1, z + 0.5 * h * b1, force_in)
            a3, b3 = rates(v + 0.5 * h * a2, z + 0.5 * h * b2, force_in)
            a4, b4 = rates(v + h * a3, z + h * b3, force_in)
            v += h * (a1 + 2 * a2 + 2 * a3 + a4) / 6
            z += h * (b1 + 2 * b2 + 2 * b3 + b4) / 6
    return out


def _log_uniform(rng: np.random.Generator, low: float, high: float, size=None):
    return np.exp(rng.uniform(math.log(low), math.log(high), size))


def draw_truth(rng: np.random.Generator, blocks: int | None = None) -> GMSTruth:
    """A GMS mass from :data:`DISTRIBUTION` (block weights from a flat Dirichlet, floored at 5 %)."""
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng: expected a numpy.random.Generator")
    d = DISTRIBUTION
    n = int(rng.integers(d["blocks"][0], d["blocks"][1] + 1)) if blocks is None else int(blocks)
    mass = float(_log_uniform(rng, *d["mass"]))
    F_C = float(_log_uniform(rng, *d["F_C"]))
    F_S = F_C * float(_log_uniform(rng, *d["F_S_over_F_C"]))
    V_S = float(_log_uniform(rng, *d["V_S"]))
    sigma_S = float(_log_uniform(rng, *d["sigma_S"]))
    C = float(_log_uniform(rng, *d["C"]))
    k = tuple(float(x) for x in _log_uniform(rng, *d["k"], n))
    weights = np.maximum(rng.dirichlet(np.ones(n)), 0.05)
    alpha = tuple(float(a) for a in weights / weights.sum())
    return GMSTruth(mass=mass, C=C, F_S=F_S, F_C=F_C, V_S=V_S, sigma_S=sigma_S, alpha=alpha, k=k)


@dataclass(frozen=True)
class Experiment:
    """A designed stick-slip experiment: sampling interval ``Ts`` (s), force ``u`` (N), noise std (m/s)."""

    Ts: float
    u: np.ndarray
    noise_std: float
    peak_speed: float
    notes: str


def _edge(n: int) -> np.ndarray:
    return 0.5 - 0.5 * np.cos(np.pi * (np.arange(n) + 0.5) / n)


def design_experiment(truth: GMSTruth, rng: np.random.Generator, samples: int = 2500,
                      relative_noise: float = 0.005) -> Experiment:
    """A stick-slip force for ``truth`` from its time scales, and the sampling that resolves them.

    Rules. Target peak speed ``v_pk = 5 V_S`` (past the Stribeck drop), raised until a push's stroke
    ``v_pk T_1 / 2`` is three presliding displacements ``max alpha_i F_S / k_i`` (so that every block
    breaks away). ``T = m v_pk / F_C`` is the
    time friction alone takes to stop the mass from ``v_pk``. The sampling interval is
    ``Ts = min(10.3 T / samples, 0.25 / omega)`` with ``omega = sqrt(sum k / m)`` (the stick oscillation
    resolved). Four cycles of alternating sign (random start), each ``T_1 = samples Ts / 12`` long
    per phase: a push at ``A = max(F_C + m v_pk / T_1, 1.3 F_S) x U(0.8, 1.2)`` (it breaks away and
    reaches about ``v_pk``), a brake at ``-A`` for ``T_1 (A - F_C) / (A + F_C)`` (about to rest; where
    ``omega`` forces a short ``Ts`` the drive is much larger than friction), then a rest of ``T_1``
    at zero force with a half-sine of ``0.4 F_C`` (presliding), with raised-cosine edges over a tenth
    of the push. Noise: ``relative_noise`` times ``v_pk``.
    """
    K = sum(truth.k)
    omega = math.sqrt(K / truth.mass)
    presliding = max(a * truth.F_S / k for a, k in zip(truth.alpha, truth.k))
    v_pk = 5 * truth.V_S
    for _ in range(4):  # a push's stroke, about v_pk T_1 / 2, must be three presliding displacements
        T = truth.mass * v_pk / truth.F_C
        Ts = min(10.3 * T / samples, 0.25 / omega)
        T1 = samples * Ts / 12
        v_pk = max(v_pk, 6 * presliding / T1)
    T = truth.mass * v_pk / truth.F_C
    Ts = min(10.3 * T / samples, 0.25 / omega)
    T1 = samples * Ts / 12
    push = max(4, int(round(T1 / Ts)))
    lead = max(2, push // 4)
    ramp = max(2, push // 10)
    base = max(truth.F_C + truth.mass * v_pk / T1, 1.3 * truth.F_S)
    sign = rng.choice([-1.0, 1.0])
    pieces = [np.zeros(lead)]
    notes = f"drive {base / truth.F_C:.3g} x F_C, Ts = {Ts:.3g} s ({'stick oscillation' if Ts < 10.3 * T / samples else 'stop time'})"
    for _ in range(4):
        a = base * rng.uniform(0.8, 1.2)
        brake = max(4, int(round(push * (a - truth.F_C) / (a + truth.F_C))))
        pulse = np.concatenate([np.full(push, a), np.full(brake, -a)])
        pulse[:ramp] *= _edge(ramp)
        pulse[-ramp:] *= _edge(ramp)[::-1]
        rest = 0.4 * truth.F_C * rng.uniform(-1, 1) * np.sin(np.pi * np.arange(push) / push)
        pieces += [sign * pulse, rest]
        sign = -sign
    u = np.concatenate(pieces)
    return Experiment(Ts=float(Ts), u=u, noise_std=float(relative_noise * v_pk), peak_speed=float(v_pk), notes=notes)


@dataclass(frozen=True)
class Record:
    """A noisy record: time ``t`` (s), force ``u`` (N), measured velocity ``v`` (m/s), its clean velocity."""

    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    clean: np.ndarray
    Ts: float
    noise_std: float

    def write_csv(self, path) -> None:
        """``t,u,v`` with full precision."""
        rows = "\n".join(f"{a!r},{b!r},{c!r}" for a, b, c in zip(self.t.tolist(), self.u.tolist(), self.v.tolist()))
        from pathlib import Path

        Path(path).write_text("t,u,v\n" + rows + "\n")


def record(truth: GMSTruth, experiment: Experiment, rng: np.random.Generator, substeps: int = 50,
           viscous: float = 0.0, lugre: dict | None = None) -> Record:
    """Simulate ``experiment`` on ``truth`` (or LuGre friction with the keyword arguments ``lugre``) and add noise."""
    if lugre is not None:
        clean = simulate_lugre(truth.mass, u=experiment.u, Ts=experiment.Ts, substeps=substeps, **lugre)
    else:
        clean = simulate_gms(truth, experiment.u, experiment.Ts, substeps, viscous)
    noisy = clean + experiment.noise_std * rng.standard_normal(clean.size)
    return Record(t=np.arange(clean.size) * experiment.Ts, u=experiment.u.copy(), v=noisy, clean=clean,
                  Ts=experiment.Ts, noise_std=experiment.noise_std)


def draw_case(rng: np.random.Generator, blocks: int | None = None, **design) -> tuple[GMSTruth, Record, Record]:
    """A machine from :data:`DISTRIBUTION`, an identification record and a fresh validation record.

    The validation record is a second experiment from the same design rules (new amplitudes and signs)
    with new noise.
    """
    truth = draw_truth(rng, blocks)
    first = design_experiment(truth, rng, **design)
    second = design_experiment(truth, rng, **design)
    return truth, record(truth, first, rng), record(truth, second, rng)
