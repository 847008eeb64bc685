"""The friction-compensation closed loop of thesis 5.6.3 as one compiled CasADi rollout.

Plant: the mass of eq. 5.1 under the full hybrid GMS friction with the exponential Stribeck curve
(:func:`workbench.plants.friction.gms_mass_step`, any number of blocks) or under LuGre friction
(RK4 on :func:`workbench.plants.friction.lugre_mass_model`). Controller: the adaptive compensator
(velocity eq. 5.21-5.33 or position eq. 5.46-5.56, :mod:`workbench.controllers.friction_adaptive`)
or the PD / PID baseline (eq. 5.76-5.79).

Both run at the plant's integration step ``h = Ts / substeps`` (default ``1e-4`` s): at every step
the controller reads ``x`` and the (optionally noisy) velocity, computes ``u``, advances its
estimates by ``h`` (forward Euler of the adaptive laws) and the plant advances by ``h`` with ``u``
held. One *sample* of ``Ts`` (``substeps`` such steps) is one CasADi Function; :data:`CHUNK` samples
of it under ``mapaccum`` are compiled to C once per loop kind (:func:`workbench.simulation.chunked_rollout`,
disk-cached), and a whole run is one MX Function chaining that chunk (:func:`loop_rollout`): one
call, whatever its length, with no recompilation for a new duration. Records are kept at the samples ``t_k = k Ts``.

Lyapunov function. Along an adaptive run :func:`simulate_loop` evaluates ``V(t)`` of eq. 5.34
(velocity) or 5.57 (position) against a reference ``theta*`` (the true ``theta`` of eq. 5.20 for a
GMS plant with the compensator's block count: ``k_i, alpha_i beta_j`` with ``beta`` the fitted
polynomial) and ``Delta* = max_t |F_f - theta*^T omega-hat|``, the bound of eq. 5.26 measured along
the run (``delta`` of eq. 5.24-5.25). For plants the compensator's structure cannot represent (6
blocks, LuGre) ``theta*`` is the nominal thesis ``theta``: ``V`` then measures the distance of the
estimates from it, and stays bounded exactly when they do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from workbench.compile import evaluate
from workbench.controllers.friction_adaptive import (
    AdaptiveSettings,
    Estimates,
    PIDSettings,
    adaptation_rates,
    adaptive_initial_state,
    adaptive_parameter_vector,
    adaptive_state_size,
    adaptive_step,
    parameter_scales,
    pid_step,
    split_adaptive_state,
)
from workbench.errors import InputError, require_positive
from workbench.plants.friction import GMSParameters, LuGreParameters, gms_mass_step, lugre_mass_model
from workbench.simulation import chunked_rollout, rk4_step
from workbench.trajectories import Trajectory, check_trajectory

OUTPUT_NAMES = ("x", "v", "v_meas", "u", "F_f", "F_hat", "F_ref", "lambda", "e", "e_1")
"""Rows of the per-sample output: position, velocity, measured velocity, force, true friction,
estimated friction (eq. 5.23), ``theta*^T omega-hat``, robustifying term, the adapted error (``e_v``,
``e_2``, or ``e_1'`` for PD/PID) and ``e_1``; all at the start of the sample."""
BLOWUP_POSITION = 1.0
"""|x| (m) beyond which a run counts as blown up (the trajectories stay within millimetres)."""
BLOWUP_VELOCITY = 1.0
"""|v| (m/s) beyond which a run counts as blown up."""


@dataclass(frozen=True)
class Plant:
    """The controlled mass (eq. 5.1) and its friction.

    Attributes
    ----------
    friction : GMSParameters or LuGreParameters
        Friction model of the plant.
    mass : float
        ``m`` (kg), > 0.
    """

    friction: GMSParameters | LuGreParameters
    mass: float = 1.0

    def __post_init__(self):
        if not isinstance(self.friction, (GMSParameters, LuGreParameters)):
            raise InputError(f"friction: expected GMSParameters or LuGreParameters, got {type(self.friction).__name__}")
        object.__setattr__(self, "mass", require_positive("mass", self.mass, "kg"))

    @property
    def kind(self) -> str:
        """``'gms'`` or ``'lugre'``."""
        return "gms" if isinstance(self.friction, GMSParameters) else "lugre"

    @property
    def n_states(self) -> int:
        """GMS ``[x, v, F_1..N, slip_1..N]``; LuGre ``[x, v, z]``."""
        return 2 + 2 * self.friction.n_blocks if self.kind == "gms" else 3

    def vector(self) -> np.ndarray:
        """``[m, *friction.vector()]``."""
        return np.concatenate([[self.mass], self.friction.vector()])


@dataclass(frozen=True)
class AdaptiveController:
    """The adaptive compensator of thesis 5.5.

    Attributes
    ----------
    mode : {'velocity', 'position'}
        Velocity (eq. 5.21-5.33) or position (eq. 5.46-5.56) control.
    initial : Estimates
        ``m-hat(0), theta-hat(0), Delta-hat(0)``; sets the block count and polynomial order.
    settings : AdaptiveSettings
        Gains.
    """

    mode: str
    initial: Estimates
    settings: AdaptiveSettings = field(default_factory=AdaptiveSettings)

    def __post_init__(self):
        if self.mode not in ("velocity", "position"):
            raise InputError(f"mode must be 'velocity' or 'position', got {self.mode!r}")
        if not isinstance(self.initial, Estimates):
            raise InputError(f"initial: expected Estimates, got {type(self.initial).__name__}")
        if not isinstance(self.settings, AdaptiveSettings):
            raise InputError(f"settings: expected AdaptiveSettings, got {type(self.settings).__name__}")

    @property
    def name(self) -> str:
        """``'adaptive'``."""
        return "adaptive"


@dataclass(frozen=True)
class LoopResult:
    """One closed-loop run, sampled at ``t_k = k Ts`` (start of each sample).

    Attributes
    ----------
    t : ndarray, shape (T,)
        Times (s).
    x_d, v_d, a_d : ndarray, shape (T,)
        Desired position, velocity, acceleration.
    x, v, v_meas, u, F_f, F_hat, F_ref, lam, e, e_1 : ndarray, shape (T,)
        :data:`OUTPUT_NAMES`.
    plant_state : ndarray, shape (n_plant, T)
        Plant state (GMS: ``x, v, F_i, slip_i``).
    controller_state : ndarray, shape (n_c, T)
        Controller state (adaptive: ``m-hat, theta-hat, Delta-hat, z_i, slip_i, v_prev, t``).
    final_state : ndarray
        Plant and controller state at ``t_T``.
    controller : str
        ``'adaptive'``, ``'pd'`` or ``'pid'``.
    mode : str
        ``'velocity'`` or ``'position'`` (which error is adapted / reported as the main one).
    diverged : bool
        Non-finite values or ``|x| > 1`` m or ``|v| > 1`` m/s somewhere.
    diverged_at : float or None
        First time (s) of that.
    V : ndarray or None, shape (T,)
        Eq. 5.34 / 5.57 along the run (adaptive runs with a reference ``theta*``).
    V_bound : float or None
        ``max(V(0), lambda/c)`` of eq. 5.45 / 5.70 with the run's ``Delta*``.
    Delta_ref : float or None
        ``Delta* = max |F_f - theta*^T omega-hat|`` (N).
    """

    t: np.ndarray
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray
    x: np.ndarray
    v: np.ndarray
    v_meas: np.ndarray
    u: np.ndarray
    F_f: np.ndarray
    F_hat: np.ndarray
    F_ref: np.ndarray
    lam: np.ndarray
    e: np.ndarray
    e_1: np.ndarray
    plant_state: np.ndarray
    controller_state: np.ndarray
    final_state: np.ndarray
    controller: str
    mode: str
    n_blocks: int | None = None
    order: int | None = None
    diverged: bool = False
    diverged_at: float | None = None
    V: np.ndarray | None = None
    V_bound: float | None = None
    Delta_ref: float | None = None

    def rms(self, start: float = 0.0) -> dict:
        """RMS velocity error ``x_d' - x'`` (m/s) and position error ``x_d - x`` (m) from ``start`` on.

        Both None if the run diverged.
        """
        if self.diverged:
            return {"velocity": None, "position": None}
        keep = self.t >= start
        return {"velocity": float(np.sqrt(np.mean((self.v_d[keep] - self.v[keep]) ** 2))),
                "position": float(np.sqrt(np.mean((self.x_d[keep] - self.x[keep]) ** 2)))}

    def estimates(self, k: int = -1) -> Estimates | None:
        """The compensator's estimates at sample ``k`` (default: the end of the run); None for PD/PID or a blow-up."""
        if self.controller != "adaptive" or self.diverged:
            return None
        state = self.final_state[self.plant_state.shape[0]:] if k == -1 else self.controller_state[:, k]
        parts = split_adaptive_state(state, self.n_blocks, self.order)
        return Estimates.from_theta(float(parts["m"]), parts["theta"], self.n_blocks, max(float(parts["Delta"]), 0.0))

    def estimate_history(self) -> dict:
        """``m``, ``theta`` (rows x T), ``Delta``, compensator block ``slip`` flags over time (adaptive runs)."""
        if self.controller != "adaptive":
            return {}
        return split_adaptive_state(self.controller_state, self.n_blocks, self.order)


def _plant_step_sx(plant: Plant, h: float):
    """``(x, u, p) -> (x_next, F_f)`` of one step ``h`` (F_f of the input state)."""
    if plant.kind == "gms":
        step = gms_mass_step(plant.friction.n_blocks, h, 1)

        def advance(x, u, p):
            x_next, y = step(x, u, p)
            return x_next, y[1]
        return advance
    model = lugre_mass_model()
    step = rk4_step(model, h, 1)

    def advance(x, u, p):
        return step(x, u, p), model.h(x, u, p)[1]
    return advance


@lru_cache(maxsize=32)
def loop_sample_function(plant_kind: str, n_plant_blocks: int, controller: str, n_blocks: int, order: int,
                         Ts: float, substeps: int) -> ca.Function:
    """One sample ``Ts`` of the closed loop (``substeps`` steps of plant and controller), an SX Function.

    Parameters
    ----------
    plant_kind : {'gms', 'lugre'}
        Plant friction.
    n_plant_blocks : int
        GMS blocks of the plant (ignored for LuGre).
    controller : {'velocity', 'position', 'pid'}
        Adaptive velocity / position law or the PD/PID baseline.
    n_blocks, order : int
        Compensator structure (ignored for PID).
    Ts : float
        Sample (s).
    substeps : int
        Steps per sample, ``h = Ts / substeps``.

    Returns
    -------
    casadi.Function
        ``(x, u, p) -> (x_next, y)``: ``x = [plant state, controller state]``; ``u`` holds, per
        step, ``x_d, x_d', x_d''`` and the velocity noise (``4 substeps`` rows, grouped by signal);
        ``p = [plant vector, controller vector, theta* (adaptive)]``; ``y`` the rows of
        :data:`OUTPUT_NAMES` at the first step of the sample.
    """
    h = Ts / substeps
    if plant_kind == "gms":
        dummy = Plant(GMSParameters(alpha=(1.0 / n_plant_blocks,) * n_plant_blocks, k=(1.0e4,) * n_plant_blocks))
    else:
        dummy = Plant(LuGreParameters())
    n_plant, n_pp = dummy.n_states, dummy.vector().size
    advance = _plant_step_sx(dummy, h)
    if controller == "pid":
        ctrl = pid_step(h)
        n_c, n_cp, n_ref = 2, 3, 0
    else:
        ctrl = adaptive_step(controller, n_blocks, order, h)
        n_c = adaptive_state_size(n_blocks, order)
        n_cp = ctrl.size1_in(3)
        n_ref = n_blocks + n_blocks * order
    X = ca.SX.sym("x", n_plant + n_c)
    U = ca.SX.sym("u", 4 * substeps)
    P = ca.SX.sym("p", n_pp + n_cp + n_ref)
    xp, c = X[:n_plant], X[n_plant:]
    pp, pc, theta_ref = P[:n_pp], P[n_pp:n_pp + n_cp], P[n_pp + n_cp:]
    y = None
    for j in range(substeps):
        ref = ca.vertcat(U[j], U[substeps + j], U[2 * substeps + j])
        v_meas = xp[1] + U[3 * substeps + j]
        c, u, out = ctrl(c, ref, ca.vertcat(xp[0], v_meas), pc)
        x_before = xp
        xp, friction = advance(xp, u, pp)
        if j == 0:
            if controller == "pid":
                y = ca.vertcat(x_before[0], x_before[1], v_meas, u, friction, 0, 0, 0, out[0], out[1])
            else:
                omega = out[4:]
                y = ca.vertcat(x_before[0], x_before[1], v_meas, u, friction, out[0], ca.dot(theta_ref, omega),
                               out[1], out[2], out[3])
    name = f"friction_loop_{plant_kind}{n_plant_blocks if plant_kind == 'gms' else ''}_{controller}"
    return ca.Function(name, [X, U, P], [ca.vertcat(xp, c), y], ["x", "u", "p"], ["x_next", "y"])


CHUNK = 1000
"""Samples per compiled chunk: a run is ``ceil(T / CHUNK)`` chained chunks (:func:`loop_rollout`)."""
SEGMENT_CHUNKS = 60
"""A run longer than this many chunks is evaluated in segments of it, chained from Python (same arithmetic)."""


@lru_cache(maxsize=64)
def loop_rollout(plant_kind: str, n_plant_blocks: int, controller: str, n_blocks: int, order: int, Ts: float,
                 substeps: int, n_chunks: int) -> ca.Function:
    """A whole run: :func:`loop_sample_function` over ``n_chunks`` compiled chunks of :data:`CHUNK` samples.

    The chunk is compiled to C once per loop kind (:func:`workbench.simulation.chunked_rollout`).

    Returns
    -------
    casadi.Function
        ``(x0, u (4 substeps x n_chunks CHUNK), p) -> (x_next (nx x n_chunks CHUNK), y (10 x n_chunks CHUNK))``.
    """
    step = loop_sample_function(plant_kind, n_plant_blocks, controller, n_blocks, order, Ts, substeps)
    return chunked_rollout(step, n_chunks, CHUNK, name=step.name())


def _reference_rows(trajectory: Trajectory, substeps: int, noise: np.ndarray, n_padded: int) -> np.ndarray:
    """``u`` of the rollout: per sample, the ``substeps`` values of ``x_d``, then ``x_d'``, ``x_d''``, noise.

    Columns past the trajectory's end (padding to whole chunks) repeat its last sample.
    """
    n = trajectory.t.size // substeps
    rows = []
    for signal in (trajectory.x, trajectory.v, trajectory.a, noise):
        rows.append(np.asarray(signal[:n * substeps], dtype=float).reshape(n, substeps).T)
    table = np.vstack(rows)
    return np.hstack([table, np.repeat(table[:, -1:], n_padded - n, axis=1)])


def simulate_loop(plant: Plant, controller, trajectory: Trajectory, *, Ts: float = 1e-3, substeps: int = 10,
                  noise_std: float = 0.0, rng: np.random.Generator | None = None, theta_ref=None,
                  controller_state=None, progress=None) -> LoopResult:
    """Run the closed loop over ``trajectory`` as one compiled rollout (segments of it for long runs).

    Parameters
    ----------
    plant : Plant
        Mass and friction.
    controller : AdaptiveController or PIDSettings
        The adaptive compensator, or the PD / PID baseline.
    trajectory : Trajectory
        Desired trajectory sampled at ``h = Ts / substeps``; validated by
        :func:`workbench.trajectories.check_trajectory` (bounded second derivative).
    Ts : float
        Record sample (s).
    substeps : int
        Control and integration steps per sample.
    noise_std : float
        Standard deviation of white velocity-measurement noise, per step ``h`` (m/s), >= 0.
    rng : numpy.random.Generator, optional
        Draws the noise (required when ``noise_std > 0``).
    theta_ref : array_like, optional
        ``theta*`` for ``F_ref`` and ``V(t)`` (adaptive runs); without it ``V`` is None.
    controller_state : array_like, optional
        Initial controller state (e.g. the end of a previous run); default from ``controller``.
    progress : callable, optional
        ``progress(simulated_s, total_s)`` after each segment of a run longer than
        :data:`SEGMENT_CHUNKS` chunks (the segments give the same numbers as one rollout).

    Returns
    -------
    LoopResult

    Raises
    ------
    InputError
        Naming the argument: wrong types, a trajectory on another step or without a bounded second
        derivative, ``noise_std < 0``, missing ``rng``, a ``theta_ref`` of the wrong length.
    """
    if not isinstance(plant, Plant):
        raise InputError(f"plant: expected Plant, got {type(plant).__name__}")
    Ts = require_positive("Ts", Ts, "s")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise InputError(f"substeps must be an integer >= 1, got {substeps!r}")
    h = Ts / substeps
    check_trajectory(trajectory)
    if not math.isclose(trajectory.dt, h, rel_tol=1e-6):
        raise InputError(f"trajectory: sampled every {trajectory.dt:g} s, the loop steps every h = Ts / substeps = "
                         f"{h:g} s")
    n = trajectory.t.size // substeps
    if n < 1:
        raise InputError(f"trajectory: {trajectory.t.size} samples, fewer than one record sample ({substeps})")
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise InputError(f"noise_std must be a finite number >= 0 m/s, got {noise_std!r}")
    if noise_std > 0 and not isinstance(rng, np.random.Generator):
        raise InputError("rng: a numpy.random.Generator is required when noise_std > 0")
    noise = noise_std * rng.standard_normal(n * substeps) if noise_std > 0 else np.zeros(n * substeps)
    n_plant_blocks = plant.friction.n_blocks if plant.kind == "gms" else 0

    if isinstance(controller, AdaptiveController):
        est = controller.initial
        N, order = est.n_blocks, est.order
        kind, name, mode = controller.mode, "adaptive", controller.mode
        pc = adaptive_parameter_vector(N, order, controller.settings)
        c0 = adaptive_initial_state(est)
        n_theta = N + N * order
        if theta_ref is None:
            ref = np.zeros(n_theta)
        else:
            ref = np.asarray(theta_ref, dtype=float).ravel()
            if ref.size != n_theta or not np.all(np.isfinite(ref)):
                raise InputError(f"theta_ref: expected {n_theta} finite values (N + N n), got {ref.size}")
    elif isinstance(controller, PIDSettings):
        N, order = 0, 0
        kind, name, mode = "pid", controller.name, "position"
        pc, c0, ref = controller.vector(), np.zeros(2), np.zeros(0)
    else:
        raise InputError(f"controller: expected AdaptiveController or PIDSettings, got {type(controller).__name__}")
    if controller_state is not None:
        c0 = np.asarray(controller_state, dtype=float).ravel()
        if c0.size != (2 if kind == "pid" else adaptive_state_size(N, order)):
            raise InputError(f"controller_state: expected {2 if kind == 'pid' else adaptive_state_size(N, order)} "
                             f"values, got {c0.size}")

    n_chunks = -(-n // CHUNK)
    x0 = np.concatenate([np.zeros(plant.n_states), c0])
    p = np.concatenate([plant.vector(), pc, ref])
    if n_chunks <= SEGMENT_CHUNKS:
        fun = loop_rollout(plant.kind, n_plant_blocks, kind, N, order, Ts, substeps, n_chunks)
        with np.errstate(all="ignore"):
            x_next, y = evaluate(fun, x0, _reference_rows(trajectory, substeps, noise, n_chunks * CHUNK), p)
    else:  # a long run: segments of the same chunks, chained from Python (progress, Ctrl-C between segments)
        segment = SEGMENT_CHUNKS * CHUNK
        n_segments = -(-n // segment)
        fun = loop_rollout(plant.kind, n_plant_blocks, kind, N, order, Ts, substeps, SEGMENT_CHUNKS)
        rows = _reference_rows(trajectory, substeps, noise, n_segments * segment)
        pieces, state = [], x0
        for k in range(n_segments):
            with np.errstate(all="ignore"):
                pieces.append(evaluate(fun, state, rows[:, k * segment:(k + 1) * segment], p))
            state = pieces[-1][0][:, -1]
            if progress is not None:
                progress(min((k + 1) * segment, n) * Ts, n * Ts)
        x_next, y = (np.hstack([piece[i] for piece in pieces]) for i in range(2))
    x_next, y = x_next[:, :n], y[:, :n]
    states = np.hstack([x0[:, None], x_next[:, :-1]])
    idx = np.arange(n) * substeps
    t = np.arange(n) * Ts
    bad = ~np.all(np.isfinite(y), axis=0) | ~np.all(np.isfinite(states), axis=0)
    bad |= (np.abs(y[0]) > BLOWUP_POSITION) | (np.abs(y[1]) > BLOWUP_VELOCITY)
    diverged = bool(np.any(bad))
    diverged_at = float(t[np.argmax(bad)]) if diverged else None
    outputs = dict(zip(OUTPUT_NAMES, y))
    result = LoopResult(
        t=t, x_d=trajectory.x[idx], v_d=trajectory.v[idx], a_d=trajectory.a[idx],
        x=outputs["x"], v=outputs["v"], v_meas=outputs["v_meas"], u=outputs["u"], F_f=outputs["F_f"],
        F_hat=outputs["F_hat"], F_ref=outputs["F_ref"], lam=outputs["lambda"], e=outputs["e"], e_1=outputs["e_1"],
        plant_state=states[:plant.n_states], controller_state=states[plant.n_states:], final_state=x_next[:, -1].copy(),
        controller=name, mode=mode, n_blocks=N or None, order=order or None, diverged=diverged,
        diverged_at=diverged_at)
    if kind != "pid" and theta_ref is not None and not diverged:
        V, bound, Delta_ref = lyapunov(result, controller, plant.mass, ref)
        result = _replace(result, V=V, V_bound=bound, Delta_ref=Delta_ref)
    return result


def _replace(result: LoopResult, **changes) -> LoopResult:
    from dataclasses import replace

    return replace(result, **changes)


def lyapunov(result: LoopResult, controller: AdaptiveController, mass: float, theta_ref) -> tuple:
    """``V(t)`` of eq. 5.34 (velocity) / 5.57 (position), and the bound ``max(V(0), lambda/c)`` of eq. 5.45 / 5.70.

    ``Delta* = max |F_f - theta*^T omega-hat|`` along the run (eq. 5.24-5.26). Terms whose adaptation
    rate is zero (a parameter not adapted) are left out of ``V``. The parameter terms are written in
    the scaled parameters ``theta-bar = D theta`` in which the laws are (module notes of
    :mod:`workbench.controllers.friction_adaptive`).

    Returns
    -------
    V : ndarray, shape (T,)
    bound : float
    Delta_ref : float
    """
    s = controller.settings
    N, order = result.n_blocks, result.order
    hist = split_adaptive_state(result.controller_state, N, order)
    scale = parameter_scales(N, order, s)
    rate = adaptation_rates(N, order, s)
    Delta_ref = float(np.max(np.abs(result.F_f - result.F_ref)))
    theta_err = (hist["theta"] - np.asarray(theta_ref)[:, None]) * scale[:, None]
    active = rate > 0
    V = 0.5 * np.sum(theta_err[active] ** 2 / rate[active, None], axis=0)
    if s.gamma_m > 0:
        V += 0.5 * (hist["m"] - mass) ** 2 / s.gamma_m
    if s.gamma_Delta > 0:
        V += 0.5 * (hist["Delta"] - Delta_ref) ** 2 / s.gamma_Delta
    V += 0.5 * mass * result.e ** 2
    rates = [2 * s.kappa / mass]
    if result.mode == "position":
        V += 0.5 * result.e_1 ** 2
        rates.append(2 * s.kappa)
    rates += [s.sigma_m * s.gamma_m, s.sigma_theta * float(np.min(rate)), s.sigma_Delta * s.gamma_Delta]
    c = min(rates)
    lam = 0.5 * (s.sigma_m * mass ** 2 + s.sigma_theta * float(np.sum((scale * theta_ref) ** 2))
                 + s.sigma_Delta * Delta_ref ** 2)
    bound = max(float(V[0]), lam / c) if c > 0 else math.inf
    return V, bound, Delta_ref
