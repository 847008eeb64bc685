"""Dynamic friction models: GMS (thesis eq. 2.72-2.74 / 5.2-5.4), LuGre (eq. 2.68-2.69), Dahl (eq. 2.63-2.64).

Every model comes in two forms: *velocity-driven* (the friction force for an imposed, sampled velocity
record: friction-velocity and friction-displacement loops) and *force-driven* (the mass of eq. 5.1,
``m x'' = u - F_f``, under that friction). Each record is one compiled CasADi call.

GMS (generalized Maxwell-slip)
    ``N`` elementary blocks in parallel, ``F_f = sum_i F_i`` (eq. 5.2). A sticking block follows
    ``F_i' = k_i v`` (eq. 5.3) until ``|F_i| > alpha_i s(v)``; it then slips,
    ``F_i' = C (alpha_i sgn(v) - F_i / s(v))`` (eq. 5.4), until the velocity goes through zero, when it
    sticks again. ``s`` is the Stribeck curve (eq. 5.5, :mod:`workbench.plants.stribeck`). The model is
    hybrid, so it is simulated as a *discrete-time* map with explicit stick/slip flags in the state
    (see `Integration scheme` below) rather than as an ODE.

LuGre
    ``z' = v - sigma_0 |v| / s(v) z`` (eq. 2.68), ``F_f = sigma_0 z + sigma_1 z' + sigma_V v``
    (eq. 2.69); steady state ``s(v) sgn(v) + sigma_V v`` (eq. 2.70-2.71). Fixed-step RK4.

Dahl
    ``F' = sigma (v - |v| F / F_C)``: eq. 2.63 with ``alpha = 1`` written in time. *Erratum*: eq. 2.64
    prints ``sigma v - F/F_C |v|``, which is dimensionally inconsistent (N/s minus m/s) and lets ``|F|``
    pass ``F_C``, contradicting the sentence after eq. 2.63; the chain rule of eq. 2.63 gives the form
    used here, for which ``|F(0)| <= F_C`` implies ``|F(t)| <= F_C``. Fixed-step RK4.

Integration scheme of the GMS mass (eq. 5.1-5.4)
------------------------------------------------
The input force ``u`` is held over each sample ``Ts`` (zero-order hold); each sample is split into
``substeps`` steps of ``h = Ts / substeps`` (default ``Ts = 1e-3`` s, 10 substeps: ``h = 1e-4`` s).
One step, with ``F_f = F_1 + ... + F_N``:

1. ``v+ = v + h (u - F_f) / m``; ``x+ = x + h v+`` (semi-implicit, symplectic Euler);
2. ``crossed = (v * v+ <= 0)`` (the velocity went through or reached zero during the step);
   a block slipping at the start of the step and not ``crossed`` is updated in slip mode, every
   other block in stick mode, both with the *new* velocity ``v+``:

   * stick (eq. 5.3): ``F_i+ = F_i + h k_i v+``;
   * slip (eq. 5.4), linearly implicit (backward Euler, exact to first order, the ODE being linear in
     ``F_i`` for frozen ``v+``): ``F_i+ = (F_i + h C alpha_i sgn(v+)) / (1 + h C / s(v+))``;
3. flags for the next step: a block updated in slip mode keeps slipping; a block updated in stick mode
   slips from the next step on when ``|F_i+| > alpha_i s(v+)``.

Step size. In stick, the mass on the blocks is an undamped oscillator of stiffness ``K = sum k_i``;
symplectic Euler keeps it bounded (no numerical damping or growth of its modified energy) for
``h omega < 2``, ``omega = sqrt(K / m)``: with the thesis set (``K = 2.5e4`` N/m, ``m = 1`` kg,
``omega = 158`` rad/s) ``h < 12.6`` ms; at ``h = 1e-4`` s, ``h omega = 0.016`` (frequency error
``(h omega)^2 / 24 = 1e-5`` relative). In slip the block is a first-order lag of rate ``C / s(v)``,
largest at ``s = F_C``: explicit Euler would need ``h < 2 F_C / C`` (16.7 ms for the thesis set, but
only 40 us for ``C = 1e4``, a value a PSO search can try), so the slip update is implicit and stable for
any ``h``; its accuracy is set by ``h C / F_C = 0.012`` at ``h = 1e-4`` s. Stick/slip events are
resolved to ``h``. The velocity-driven variant uses the same block update with ``v+`` the imposed
sample velocity.

Parameter vectors
-----------------
GMS: ``[C, F_S, F_C, V_S, sigma_S, alpha_1..alpha_N, k_1..k_N]`` (:meth:`GMSParameters.vector`);
GMS mass: ``[m, *GMS]``. LuGre: ``[sigma_0, sigma_1, sigma_V, F_S, F_C, V_S, sigma_S]``; LuGre mass:
``[m, *LuGre]``. Dahl: ``[sigma, F_C]``; Dahl mass: ``[m, sigma, F_C]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from workbench.compile import evaluate
from workbench.errors import InputError, require_nonnegative, require_positive
from workbench.plants.base import StateSpaceModel
from workbench.plants.stribeck import THESIS_STRIBECK, TINY_SPEED, StribeckParameters, stribeck
from workbench.simulation import SimulationResult, compiled_discrete_rollout, simulate

MAX_BLOCKS = 10
ALPHA_SUM_TOLERANCE = 1e-6
STRIBECK_NAMES = ("F_S", "F_C", "V_S", "sigma_S")
STRIBECK_UNITS = ("N", "N", "m/s", "-")


def _require_count(name: str, value, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _require_stribeck(owner: str, value) -> StribeckParameters:
    if not isinstance(value, StribeckParameters):
        raise InputError(f"stribeck: expected StribeckParameters, got {type(value).__name__}")
    if value.F_V != 0:
        raise InputError(f"stribeck.F_V must be 0 for the {owner} model, got {value.F_V!r}")
    return value


def _stribeck_vector(params: StribeckParameters) -> list[float]:
    return [params.F_S, params.F_C, params.V_S, params.sigma_S]


def _signal(name: str, values) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size < 1:
        raise InputError(f"{name}: expected a 1-D record with at least one sample, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"{name}: contains NaN or inf")
    return array


# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GMSParameters:
    """Parameters of the GMS friction model with ``N`` elementary blocks (eq. 5.2-5.5).

    The defaults are the thesis' true set (eq. 5.73-5.74, Table 5.1 "True", ``V_S`` per
    errata item 1).

    Attributes
    ----------
    C : float
        Frictional-lag constant of the slipping blocks, eq. 5.4 (N/s), > 0.
    alpha : tuple of float
        ``alpha_1..alpha_N``, the blocks' shares of the Stribeck level (-), each > 0, summing to 1
        (text after eq. 5.4); ``1 <= N <= 10``.
    k : tuple of float
        ``k_1..k_N``, the blocks' presliding stiffnesses, eq. 5.3 (N/m), each > 0.
    stribeck : StribeckParameters
        Stribeck curve ``s(v)`` of eq. 5.5; its viscous ``F_V`` must be 0 (eq. 5.2 neglects it).

    Raises
    ------
    InputError
        Naming the field: ``N`` outside 1..10, ``len(k) != len(alpha)``, a non-positive value,
        ``sum(alpha) != 1`` (tolerance ``1e-6``), a non-zero ``stribeck.F_V``.
    """

    C: float = 24.0
    alpha: tuple[float, ...] = (0.25, 0.25, 0.25, 0.25)
    k: tuple[float, ...] = (1.0e4, 0.7e4, 0.5e4, 0.3e4)
    stribeck: StribeckParameters = THESIS_STRIBECK

    def __post_init__(self):
        object.__setattr__(self, "C", require_positive("C", self.C, "N/s"))
        try:
            alpha, k = tuple(self.alpha), tuple(self.k)
        except TypeError:
            raise InputError("alpha, k: expected sequences of numbers, one per elementary block") from None
        n = len(alpha)
        if not 1 <= n <= MAX_BLOCKS:
            raise InputError(f"alpha: the GMS model takes 1 to {MAX_BLOCKS} elementary blocks (N = len(alpha)), "
                             f"got N = {n}")
        if len(k) != n:
            raise InputError(f"k: expected {n} stiffnesses (one per block, N = len(alpha) = {n}), got {len(k)}")
        alpha = tuple(require_positive(f"alpha_{i + 1}", a, "") for i, a in enumerate(alpha))
        k = tuple(require_positive(f"k_{i + 1}", value, "N/m") for i, value in enumerate(k))
        total = math.fsum(alpha)
        if abs(total - 1.0) > ALPHA_SUM_TOLERANCE:
            raise InputError(f"alpha: the block weights must sum to 1 (thesis eq. 5.4, sum alpha_i = 1), "
                             f"got sum = {total!r}")
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "stribeck", _require_stribeck("GMS", self.stribeck))

    @property
    def n_blocks(self) -> int:
        """Number of elementary blocks N."""
        return len(self.alpha)

    def names(self) -> tuple[str, ...]:
        """Names in :meth:`vector` order: ``C, F_S, F_C, V_S, sigma_S, alpha_1..N, k_1..N``."""
        return gms_param_names(self.n_blocks)

    def units(self) -> tuple[str, ...]:
        """Units matching :meth:`names`."""
        return ("N/s", *STRIBECK_UNITS) + ("-",) * self.n_blocks + ("N/m",) * self.n_blocks

    def vector(self) -> np.ndarray:
        """``[C, F_S, F_C, V_S, sigma_S, alpha_1..alpha_N, k_1..k_N]``, length ``5 + 2 N``."""
        return np.array([self.C, *_stribeck_vector(self.stribeck), *self.alpha, *self.k])

    @classmethod
    def from_vector(cls, vector) -> "GMSParameters":
        """Inverse of :meth:`vector`; ``N`` is read from the length ``5 + 2 N``.

        Raises
        ------
        InputError
            If the length is not ``5 + 2 N`` or a value is invalid (see the class).
        """
        values = np.asarray(vector, dtype=float).ravel()
        n, odd = divmod(values.size - 5, 2)
        if values.size < 7 or odd:
            raise InputError(f"vector: expected 5 + 2 N values [C, F_S, F_C, V_S, sigma_S, alpha_1..N, k_1..N], "
                             f"got {values.size}")
        return cls(C=values[0], alpha=tuple(values[5:5 + n]), k=tuple(values[5 + n:]),
                   stribeck=StribeckParameters(*values[1:5]))


def gms_param_names(n_blocks: int) -> tuple[str, ...]:
    """Names of the GMS parameter vector with ``n_blocks`` blocks."""
    n = _require_count("n_blocks", n_blocks)
    return ("C", *STRIBECK_NAMES) + tuple(f"alpha_{i}" for i in range(1, n + 1)) + tuple(
        f"k_{i}" for i in range(1, n + 1))


THESIS_GMS = GMSParameters()
"""Eq. 5.73-5.74: ``C = 24``, ``alpha_i = 0.25``, ``k = (1.0, 0.7, 0.5, 0.3) e4`` N/m, :data:`THESIS_STRIBECK`."""

THESIS_MASS = 1.0
"""Mass of the chapter 5 plant (eq. 5.73), kg."""


@dataclass(frozen=True)
class LuGreParameters:
    """Parameters of the LuGre model (eq. 2.68-2.69).

    The thesis gives no LuGre set; the defaults match the GMS thesis set: ``sigma_0 = sum k_i`` (same
    presliding stiffness), ``sigma_1 = 2 zeta sqrt(sigma_0 m)`` with ``zeta = 0.1`` and ``m = 1`` kg
    (a lightly damped presliding oscillation), ``sigma_V = 0`` (the GMS of eq. 5.2 has no viscous term),
    and the same Stribeck curve.

    Attributes
    ----------
    sigma_0 : float
        Bristle stiffness (N/m), > 0.
    sigma_1 : float
        Micro-viscous (bristle damping) coefficient (N s/m), >= 0.
    sigma_V : float
        Gross viscous coefficient (N s/m), >= 0.
    stribeck : StribeckParameters
        Stribeck curve ``s(v)``; its ``F_V`` must be 0 (``sigma_V`` is the viscous term).
    """

    sigma_0: float = 2.5e4
    sigma_1: float = 2 * 0.1 * math.sqrt(2.5e4 * THESIS_MASS)
    sigma_V: float = 0.0
    stribeck: StribeckParameters = THESIS_STRIBECK

    def __post_init__(self):
        object.__setattr__(self, "sigma_0", require_positive("sigma_0", self.sigma_0, "N/m"))
        object.__setattr__(self, "sigma_1", require_nonnegative("sigma_1", self.sigma_1, "N s/m"))
        object.__setattr__(self, "sigma_V", require_nonnegative("sigma_V", self.sigma_V, "N s/m"))
        object.__setattr__(self, "stribeck", _require_stribeck("LuGre", self.stribeck))

    @staticmethod
    def names() -> tuple[str, ...]:
        """Names in :meth:`vector` order."""
        return ("sigma_0", "sigma_1", "sigma_V", *STRIBECK_NAMES)

    def vector(self) -> np.ndarray:
        """``[sigma_0, sigma_1, sigma_V, F_S, F_C, V_S, sigma_S]``."""
        return np.array([self.sigma_0, self.sigma_1, self.sigma_V, *_stribeck_vector(self.stribeck)])

    @classmethod
    def from_vector(cls, vector) -> "LuGreParameters":
        """Inverse of :meth:`vector`."""
        values = np.asarray(vector, dtype=float).ravel()
        if values.size != 7:
            raise InputError(f"vector: expected 7 values {list(cls.names())}, got {values.size}")
        return cls(values[0], values[1], values[2], StribeckParameters(*values[3:7]))


@dataclass(frozen=True)
class DahlParameters:
    """Parameters of the Dahl model (eq. 2.63 with ``alpha = 1``).

    Attributes
    ----------
    sigma : float
        Rest stiffness ``dF/dx`` at ``F = 0`` (N/m), > 0; default ``sum k_i`` of the GMS thesis set.
    F_C : float
        Coulomb level, the bound of ``|F|`` (N), > 0; default the thesis' ``F_C``.
    """

    sigma: float = 2.5e4
    F_C: float = THESIS_STRIBECK.F_C

    def __post_init__(self):
        object.__setattr__(self, "sigma", require_positive("sigma", self.sigma, "N/m"))
        object.__setattr__(self, "F_C", require_positive("F_C", self.F_C, "N"))

    @staticmethod
    def names() -> tuple[str, ...]:
        """Names in :meth:`vector` order."""
        return ("sigma", "F_C")

    def vector(self) -> np.ndarray:
        """``[sigma, F_C]``."""
        return np.array([self.sigma, self.F_C])

    @classmethod
    def from_vector(cls, vector) -> "DahlParameters":
        """Inverse of :meth:`vector`."""
        values = np.asarray(vector, dtype=float).ravel()
        if values.size != 2:
            raise InputError(f"vector: expected 2 values [sigma, F_C], got {values.size}")
        return cls(values[0], values[1])


# --------------------------------------------------------------------------------------------------
# GMS: discrete-time hybrid step
# --------------------------------------------------------------------------------------------------


def _gms_constants(p, h):
    """Per-call constants of the GMS update (computed once per sample, not per substep)."""
    n = (p.numel() - 5) // 2
    C, F_S, F_C, V_S, sigma_S = (p[i] for i in range(5))
    return {"n": n, "F_C": F_C, "F_drop": F_S - F_C, "inv_V_S": 1.0 / V_S, "sigma_S": sigma_S, "hC": h * C,
            "alpha": [p[5 + i] for i in range(n)], "hk": [h * p[5 + n + i] for i in range(n)],
            "hC_alpha": [h * C * p[5 + i] for i in range(n)]}


def _gms_blocks(F, slip, v_old, v_new, const, flags_exact=False):
    """One GMS block update (module notes, step 2-3) on SX scalars; ``const`` from :func:`_gms_constants`.

    ``slip`` holds the blocks' slip flags: state values read as ``slip > 0.5``, or, with
    ``flags_exact``, this function's own 0/1 results of the previous substep, used as they are.

    The slip update ``(F + h C alpha sgn v) / (1 + h C / s)`` is written ``(F + h C alpha sgn v) s / (s + h C)``
    (one division for all blocks) and ``(|v| / V_S)^sigma_S`` as ``exp(sigma_S log(|v| / V_S))``: the same
    scheme, rounded differently in the last bits, about a third cheaper per substep.
    """
    speed = ca.fmax(ca.fabs(v_new), TINY_SPEED)
    s_new = const["F_C"] + const["F_drop"] * ca.exp(-ca.exp(const["sigma_S"] * ca.log(speed * const["inv_V_S"])))
    shrink = s_new / (s_new + const["hC"])
    sgn = ca.sign(v_new)
    crossed = v_old * v_new <= 0
    F_next, slip_next = [], []
    for i in range(const["n"]):
        slipping = ca.logic_and(slip[i] if flags_exact else slip[i] > 0.5, ca.logic_not(crossed))
        stick_force = F[i] + const["hk"][i] * v_new
        slip_force = (F[i] + const["hC_alpha"][i] * sgn) * shrink
        force = ca.if_else(slipping, slip_force, stick_force)
        breaks = ca.fabs(force) > const["alpha"][i] * s_new
        F_next.append(force)
        slip_next.append(ca.logic_or(slipping, breaks))
    return F_next, slip_next


def _total(forces):
    total = forces[0]
    for force in forces[1:]:
        total = total + force
    return total


def check_block_count(n_blocks) -> int:
    """``n_blocks`` as an int in ``1..MAX_BLOCKS``, or an :class:`InputError` naming it."""
    n = _require_count("n_blocks", n_blocks)
    if n > MAX_BLOCKS:
        raise InputError(f"n_blocks: the GMS model takes 1 to {MAX_BLOCKS} blocks, got {n}")
    return n


def check_step_settings(Ts, substeps) -> tuple[float, int]:
    """``Ts > 0`` (s) and an integer ``substeps >= 1``, or an :class:`InputError` naming the bad one."""
    return require_positive("Ts", Ts, "s"), _require_count("substeps", substeps)


@lru_cache(maxsize=64)
def gms_mass_step(n_blocks: int, Ts: float, substeps: int = 10) -> ca.Function:
    """One sample of the mass under GMS friction (eq. 5.1-5.4), a discrete-time hybrid map.

    Parameters
    ----------
    n_blocks : int
        Number of elementary blocks N (1..10).
    Ts : float
        Sampling interval (s); the force is held over it.
    substeps : int, default 10
        Integration steps per sample, ``h = Ts / substeps`` (scheme in the module notes).

    Returns
    -------
    casadi.Function
        ``(x, u, p) -> (x_next, y)``: state ``x = [x, v, F_1..F_N, slip_1..slip_N]`` (m, m/s, N, 0/1
        flags as floats), force ``u`` (N), ``p = [m, C, F_S, F_C, V_S, sigma_S, alpha_1..N, k_1..N]``;
        ``y = [v, F_f]`` of the *input* state (``F_f = sum F_i``, eq. 5.2).
    """
    n = check_block_count(n_blocks)
    Ts, substeps = check_step_settings(Ts, substeps)
    h = Ts / substeps
    x0 = ca.SX.sym("x", 2 + 2 * n)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 6 + 2 * n)
    mass, gms = p[0], p[1:]
    pos, vel = x0[0], x0[1]
    F = [x0[2 + i] for i in range(n)]
    slip = [x0[2 + n + i] for i in range(n)]
    y = ca.vertcat(vel, _total(F))
    const = _gms_constants(gms, h)
    h_per_mass = h / mass
    for substep in range(substeps):
        v_new = vel + h_per_mass * (u - _total(F))
        pos = pos + h * v_new
        F, slip = _gms_blocks(F, slip, vel, v_new, const, flags_exact=substep > 0)
        vel = v_new
    x_next = ca.vertcat(pos, vel, *F, *slip)
    return ca.Function("gms_mass_step", [x0, u, p], [x_next, y], ["x", "u", "p"], ["x_next", "y"])


@lru_cache(maxsize=64)
def gms_friction_step(n_blocks: int, Ts: float, substeps: int = 10) -> ca.Function:
    """One sample of GMS friction under an imposed velocity (eq. 5.2-5.4), held over the sample.

    Parameters
    ----------
    n_blocks, Ts, substeps
        As in :func:`gms_mass_step`.

    Returns
    -------
    casadi.Function
        ``(x, u, p) -> (x_next, y)``: ``x = [F_1..F_N, slip_1..slip_N, v_prev]`` (``v_prev``, the
        previous sample's velocity, detects zero crossings between samples), ``u = v`` (m/s),
        ``p`` the GMS vector, ``y = F_f = sum F_i`` of the input state (N).
    """
    n = check_block_count(n_blocks)
    Ts, substeps = check_step_settings(Ts, substeps)
    h = Ts / substeps
    x0 = ca.SX.sym("x", 2 * n + 1)
    v = ca.SX.sym("u")
    p = ca.SX.sym("p", 5 + 2 * n)
    F = [x0[i] for i in range(n)]
    slip = [x0[n + i] for i in range(n)]
    y = _total(F)
    v_old = x0[2 * n]
    const = _gms_constants(p, h)
    for substep in range(substeps):
        F, slip = _gms_blocks(F, slip, v_old, v, const, flags_exact=substep > 0)
        v_old = v
    x_next = ca.vertcat(*F, *slip, v)
    return ca.Function("gms_friction_step", [x0, v, p], [x_next, y], ["x", "u", "p"], ["x_next", "y"])


ROLLOUT_FLAGS = ("-O3", "-fno-semantic-interposition")
"""gcc flags of the friction rollouts: ``-fno-semantic-interposition`` lets gcc inline the one-sample
step into the ``mapaccum`` loop; with ``-O3`` a GMS substep takes ~13 % less time than with ``-O2``
(``benchmarks/bench_gms_swarm.py``). IEEE semantics are kept (no ``-ffast-math``), so the results are
the same bits."""


def _compiled_rollout(step: ca.Function, n_samples: int, name: str) -> ca.Function:
    return compiled_discrete_rollout(step, _require_count("n_samples", n_samples), name, ROLLOUT_FLAGS)


@lru_cache(maxsize=32)
def gms_mass_rollout(n_blocks: int, Ts: float, n_samples: int, substeps: int = 10) -> ca.Function:
    """A whole record of the GMS mass as one compiled Function (``mapaccum`` of :func:`gms_mass_step`).

    Returns
    -------
    casadi.Function
        ``(x0, u (1 x n_samples), p) -> (x_next (nx x n_samples), y (2 x n_samples))``:
        ``x_next[:, k]`` is the state at ``t_{k+1}``, ``y[:, k] = [v, F_f]`` at ``t_k``.
    """
    return _compiled_rollout(gms_mass_step(n_blocks, Ts, substeps), n_samples, "gms_mass_rollout")


@lru_cache(maxsize=32)
def gms_friction_rollout(n_blocks: int, Ts: float, n_samples: int, substeps: int = 10) -> ca.Function:
    """A whole velocity record through :func:`gms_friction_step`, one compiled Function."""
    return _compiled_rollout(gms_friction_step(n_blocks, Ts, substeps), n_samples, "gms_friction_rollout")


@dataclass(frozen=True)
class GMSMassResult:
    """Trajectories of the mass under GMS friction; column ``k`` is time ``t_k = k Ts``.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times (s).
    u : ndarray, shape (T,)
        Applied force, held over each sample (N).
    x, v : ndarray, shape (T,)
        Position (m) and velocity (m/s).
    F_f : ndarray, shape (T,)
        Friction force ``sum F_i`` (N), eq. 5.2.
    F_blocks : ndarray, shape (N, T)
        Block forces ``F_i`` (N).
    slipping : ndarray of bool, shape (N, T)
        Slip flags at ``t_k``: block ``i`` slips over the next integration step unless the velocity
        goes through zero in it.
    state : ndarray, shape (2 + 2 N, T)
        Full hybrid state ``[x, v, F_1..N, slip_1..N]``.
    x_final : ndarray, shape (2 + 2 N,)
        State at ``t_T = T Ts``.
    """

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    v: np.ndarray
    F_f: np.ndarray
    F_blocks: np.ndarray
    slipping: np.ndarray
    state: np.ndarray = field(repr=False)
    x_final: np.ndarray = field(repr=False)


def _initial_gms_state(x0, size: int, n: int, offset: int) -> np.ndarray:
    state = np.zeros(size) if x0 is None else np.asarray(x0, dtype=float).ravel()
    if state.size != size:
        raise InputError(f"x0: expected {size} values, got {state.size}")
    if not np.all(np.isfinite(state)):
        raise InputError("x0: contains NaN or inf")
    flags = state[offset:offset + n]
    if not np.all((flags == 0) | (flags == 1)):
        raise InputError(f"x0: the slip flags (entries {offset}..{offset + n - 1}) must be 0 or 1, got {flags}")
    return state


def simulate_gms_mass(params: GMSParameters, mass: float, u, Ts: float, substeps: int = 10,
                      x0=None) -> GMSMassResult:
    """Simulate the mass of eq. 5.1 under GMS friction (eq. 5.2-5.5) for a sampled force record.

    Parameters
    ----------
    params : GMSParameters
        Friction parameters.
    mass : float
        ``m`` (kg), > 0.
    u : array_like, shape (T,)
        Force samples (N), each held over one sample.
    Ts : float
        Sampling interval (s).
    substeps : int, default 10
        Integration steps per sample (module notes: ``h = Ts / substeps``).
    x0 : array_like, optional
        Initial state ``[x, v, F_1..N, slip_1..N]``; at rest, unloaded and sticking by default.

    Returns
    -------
    GMSMassResult

    Raises
    ------
    InputError
        Naming the argument: ``mass <= 0``, bad ``u``, ``Ts``, ``substeps`` or ``x0``.
    """
    if not isinstance(params, GMSParameters):
        raise InputError(f"params: expected GMSParameters, got {type(params).__name__}")
    mass = require_positive("mass", mass, "kg")
    u = _signal("u", u)
    Ts, substeps = check_step_settings(Ts, substeps)
    n = params.n_blocks
    state0 = _initial_gms_state(x0, 2 + 2 * n, n, 2 + n)
    fun = gms_mass_rollout(n, Ts, u.size, substeps)
    x_next, y = evaluate(fun, state0, u.reshape(1, -1), np.concatenate([[mass], params.vector()]))
    state = np.hstack([state0[:, None], x_next[:, :-1]])
    return GMSMassResult(t=np.arange(u.size) * Ts, u=u, x=state[0], v=state[1], F_f=y[1],
                         F_blocks=state[2:2 + n], slipping=state[2 + n:] > 0.5, state=state,
                         x_final=x_next[:, -1].copy())


@dataclass(frozen=True)
class GMSFrictionResponse:
    """GMS friction for an imposed velocity record; column ``k`` is time ``t_k = k Ts``.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times (s).
    v : ndarray, shape (T,)
        Imposed velocity, held over each sample (m/s).
    x : ndarray, shape (T,)
        Displacement ``Ts * sum_{j<k} v_j`` (m), for friction-displacement loops.
    F_f : ndarray, shape (T,)
        Friction force ``sum F_i`` at ``t_k`` (N).
    F_blocks : ndarray, shape (N, T)
        Block forces (N).
    slipping : ndarray of bool, shape (N, T)
        Slip flags at ``t_k``.
    """

    t: np.ndarray
    v: np.ndarray
    x: np.ndarray
    F_f: np.ndarray
    F_blocks: np.ndarray
    slipping: np.ndarray


def gms_friction_response(params: GMSParameters, v_of_t, Ts: float, substeps: int = 10,
                          F0=None) -> GMSFrictionResponse:
    """GMS friction force (eq. 5.2-5.4) for an imposed velocity record (velocity-driven).

    Parameters
    ----------
    params : GMSParameters
        Friction parameters.
    v_of_t : array_like, shape (T,)
        Velocity samples (m/s), each held over one sample.
    Ts : float
        Sampling interval (s).
    substeps : int, default 10
        Block-update steps per sample.
    F0 : array_like, optional
        Initial block forces (N), all sticking; zero by default. The velocity before ``t_0`` is taken
        as 0.

    Returns
    -------
    GMSFrictionResponse
    """
    if not isinstance(params, GMSParameters):
        raise InputError(f"params: expected GMSParameters, got {type(params).__name__}")
    v = _signal("v_of_t", v_of_t)
    Ts, substeps = check_step_settings(Ts, substeps)
    n = params.n_blocks
    forces = np.zeros(n) if F0 is None else np.asarray(F0, dtype=float).ravel()
    if forces.size != n or not np.all(np.isfinite(forces)):
        raise InputError(f"F0: expected {n} finite block forces, got {F0!r}")
    state0 = np.concatenate([forces, np.zeros(n + 1)])
    fun = gms_friction_rollout(n, Ts, v.size, substeps)
    x_next, y = evaluate(fun, state0, v.reshape(1, -1), params.vector())
    state = np.hstack([state0[:, None], x_next[:, :-1]])
    return GMSFrictionResponse(t=np.arange(v.size) * Ts, v=v, x=_displacement(v, Ts), F_f=y.ravel(),
                               F_blocks=state[:n], slipping=state[n:2 * n] > 0.5)


def _displacement(v: np.ndarray, Ts: float) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(v[:-1]) * Ts])


# --------------------------------------------------------------------------------------------------
# LuGre and Dahl: continuous models, fixed-step RK4
# --------------------------------------------------------------------------------------------------


def _lugre_terms(z, v, p):
    sigma_0, sigma_1, sigma_V = p[0], p[1], p[2]
    s = stribeck(v, p[3], p[4], p[5], p[6])
    zdot = v - sigma_0 * ca.fabs(v) / s * z
    return zdot, sigma_0 * z + sigma_1 * zdot + sigma_V * v


def _dahl_terms(F, v, p):
    sigma, F_C = p[0], p[1]
    return sigma * (v - ca.fabs(v) * F / F_C), F


def _model(name, f, h, states, outputs, params, param_units) -> StateSpaceModel:
    return StateSpaceModel(
        name=name, f=f, h=h, state_names=tuple(n for n, _ in states), input_names=(outputs[0][0],),
        output_names=tuple(n for n, _ in outputs[1:]), param_names=params,
        state_units=tuple(u for _, u in states), input_units=(outputs[0][1],),
        output_units=tuple(u for _, u in outputs[1:]), param_units=param_units)


@lru_cache(maxsize=None)
def lugre_velocity_model() -> StateSpaceModel:
    """LuGre friction driven by velocity: ``x = [z]`` (m), ``u = [v]`` (m/s), ``y = [F_f]`` (N).

    ``z' = v - sigma_0 |v| / s(v) z`` (eq. 2.68), ``F_f = sigma_0 z + sigma_1 z' + sigma_V v``
    (eq. 2.69); ``p`` is :meth:`LuGreParameters.vector`.
    """
    z, v, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p", 7)
    zdot, force = _lugre_terms(z, v, p)
    f = ca.Function("f", [z, v, p], [zdot], ["x", "u", "p"], ["xdot"])
    h = ca.Function("h", [z, v, p], [force], ["x", "u", "p"], ["y"])
    return _model("lugre_velocity", f, h, [("z", "m")], [("v", "m/s"), ("F_f", "N")], LuGreParameters.names(),
                  ("N/m", "N s/m", "N s/m", *STRIBECK_UNITS))


@lru_cache(maxsize=None)
def dahl_velocity_model() -> StateSpaceModel:
    """Dahl friction driven by velocity: ``x = [F_f]`` (N), ``u = [v]`` (m/s), ``y = [F_f]`` (N).

    ``F' = sigma (v - |v| F / F_C)`` (eq. 2.63, ``alpha = 1``; see the module erratum on eq. 2.64).
    """
    F, v, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p", 2)
    Fdot, force = _dahl_terms(F, v, p)
    f = ca.Function("f", [F, v, p], [Fdot], ["x", "u", "p"], ["xdot"])
    h = ca.Function("h", [F, v, p], [force], ["x", "u", "p"], ["y"])
    return _model("dahl_velocity", f, h, [("F_f", "N")], [("v", "m/s"), ("F_f", "N")], DahlParameters.names(),
                  ("N/m", "N"))


def _mass_model(name, terms, n_params, param_names, param_units, state_name, state_unit) -> StateSpaceModel:
    x, u, p = ca.SX.sym("x", 3), ca.SX.sym("u"), ca.SX.sym("p", 1 + n_params)
    wdot, force = terms(x[2], x[1], p[1:])
    xdot = ca.vertcat(x[1], (u - force) / p[0], wdot)
    f = ca.Function("f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    h = ca.Function("h", [x, u, p], [ca.vertcat(x[1], force)], ["x", "u", "p"], ["y"])
    return _model(name, f, h, [("x", "m"), ("v", "m/s"), (state_name, state_unit)],
                  [("u", "N"), ("v", "m/s"), ("F_f", "N")], ("m", *param_names), ("kg", *param_units))


@lru_cache(maxsize=None)
def lugre_mass_model() -> StateSpaceModel:
    """Mass of eq. 5.1 under LuGre friction: ``x = [x, v, z]``, ``u`` (N), ``y = [v, F_f]``, ``p = [m, *LuGre]``."""
    return _mass_model("lugre_mass", _lugre_terms, 7, LuGreParameters.names(),
                       ("N/m", "N s/m", "N s/m", *STRIBECK_UNITS), "z", "m")


@lru_cache(maxsize=None)
def dahl_mass_model() -> StateSpaceModel:
    """Mass of eq. 5.1 under Dahl friction: ``x = [x, v, F]``, ``u`` (N), ``y = [v, F_f]``, ``p = [m, sigma, F_C]``."""
    return _mass_model("dahl_mass", _dahl_terms, 2, DahlParameters.names(), ("N/m", "N"), "F_f", "N")


@dataclass(frozen=True)
class FrictionResponse:
    """Friction of a continuous model for an imposed velocity record; column ``k`` is ``t_k = k Ts``.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times (s).
    v : ndarray, shape (T,)
        Imposed velocity, held over each sample (m/s).
    x : ndarray, shape (T,)
        Displacement ``Ts * sum_{j<k} v_j`` (m).
    F_f : ndarray, shape (T,)
        Friction force at ``t_k`` with ``v = v_k`` (N).
    state : ndarray, shape (T,)
        Internal state at ``t_k``: LuGre ``z`` (m), Dahl ``F_f`` (N).
    substeps : int
        RK4 steps per sample used.
    """

    t: np.ndarray
    v: np.ndarray
    x: np.ndarray
    F_f: np.ndarray
    state: np.ndarray
    substeps: int


RK4_RATE_STEP = 0.5
"""Automatic substeps keep ``h * lambda_max <= 0.5`` (RK4 is stable up to 2.78)."""


def _auto_substeps(rate_max: float, Ts: float, substeps) -> int:
    if substeps is not None:
        return _require_count("substeps", substeps)
    return max(4, math.ceil(Ts * rate_max / RK4_RATE_STEP))


def _velocity_response(model, vector, v, Ts, substeps, state0) -> FrictionResponse:
    # Each sample of S RK4 steps = S samples of length Ts / S with the velocity repeated: one compiled
    # rollout whose size does not grow with S.
    fine = simulate(model, vector, np.repeat(v, substeps), Ts / substeps, x0=[state0], method="rk4", substeps=1)
    if not np.all(np.isfinite(fine.y)):
        raise InputError(f"substeps: RK4 with {substeps} steps per sample diverged; increase substeps")
    return FrictionResponse(t=np.arange(v.size) * Ts, v=v, x=_displacement(v, Ts), F_f=fine.y[0, ::substeps],
                            state=fine.x[0, ::substeps], substeps=substeps)


def lugre_friction_response(params: LuGreParameters, v_of_t, Ts: float, substeps: int | None = None,
                            z0: float = 0.0) -> FrictionResponse:
    """LuGre friction (eq. 2.68-2.69) for an imposed velocity record, one compiled RK4 rollout.

    Parameters
    ----------
    params : LuGreParameters
        Model parameters.
    v_of_t : array_like, shape (T,)
        Velocity samples (m/s), each held over one sample.
    Ts : float
        Sampling interval (s).
    substeps : int, optional
        RK4 steps per sample. By default chosen so that ``h sigma_0 max|v| / F_C <= 0.5``: the
        fastest rate of eq. 2.68 is ``sigma_0 |v| / s(v) <= sigma_0 |v| / F_C`` (at least 4).
    z0 : float
        Initial bristle deflection (m).

    Returns
    -------
    FrictionResponse
    """
    return _continuous_response(_expect(params, LuGreParameters), v_of_t, Ts, substeps, z0)


def dahl_friction_response(params: DahlParameters, v_of_t, Ts: float, substeps: int | None = None,
                           F0: float = 0.0) -> FrictionResponse:
    """Dahl friction (eq. 2.63, ``alpha = 1``) for an imposed velocity record, one compiled RK4 rollout.

    Parameters
    ----------
    params : DahlParameters
        Model parameters.
    v_of_t : array_like, shape (T,)
        Velocity samples (m/s), each held over one sample.
    Ts : float
        Sampling interval (s).
    substeps : int, optional
        RK4 steps per sample; by default ``h sigma max|v| / F_C <= 0.5`` (at least 4).
    F0 : float
        Initial force (N); ``|F0| <= F_C`` keeps ``|F| <= F_C``.

    Returns
    -------
    FrictionResponse
    """
    return _continuous_response(_expect(params, DahlParameters), v_of_t, Ts, substeps, F0)


def simulate_lugre_mass(params: LuGreParameters, mass: float, u, Ts: float, substeps: int = 10,
                        x0=None) -> SimulationResult:
    """Mass of eq. 5.1 under LuGre friction, fixed-step RK4 (:func:`workbench.simulation.simulate`).

    RK4 is stable while ``h sigma_0 |v| / F_C < 2.785`` (the rate of eq. 2.68 at ``s = F_C``): at
    ``h = Ts / substeps = 1e-4`` s with the default set, ``|v| < 0.22`` m/s. ``x = [x, v, z]``,
    ``y = [v, F_f]``.

    Raises
    ------
    InputError
        ``mass <= 0``, a bad record/setting (naming it), or ``substeps`` too few for the velocity
        reached (checked after the run).
    """
    return _continuous_mass(_expect(params, LuGreParameters), mass, u, Ts, substeps, x0)


def simulate_dahl_mass(params: DahlParameters, mass: float, u, Ts: float, substeps: int = 10,
                       x0=None) -> SimulationResult:
    """Mass of eq. 5.1 under Dahl friction, fixed-step RK4; ``x = [x, v, F_f]``, ``y = [v, F_f]``.

    RK4 is stable while ``h sigma |v| / F_C < 2.785``.

    Raises
    ------
    InputError
        ``mass <= 0``, a bad record/setting (naming it), or ``substeps`` too few for the velocity
        reached (checked after the run).
    """
    return _continuous_mass(_expect(params, DahlParameters), mass, u, Ts, substeps, x0)


def _expect(params, kind):
    """``params`` if it is a ``kind``, else :class:`InputError` naming the argument."""
    if not isinstance(params, kind):
        raise InputError(f"params: expected {kind.__name__}, got {type(params).__name__}")
    return params


def _continuous_models(params):
    """Velocity-driven model, mass model and fastest friction rate per unit speed (1/m) of LuGre or Dahl.

    The rate is that of eq. 2.68 at ``s = F_C`` (LuGre) or of eq. 2.63 (Dahl): ``sigma |v| / F_C``.
    """
    if isinstance(params, LuGreParameters):
        return lugre_velocity_model(), lugre_mass_model(), params.sigma_0 / params.stribeck.F_C
    return dahl_velocity_model(), dahl_mass_model(), params.sigma / params.F_C


def _continuous_response(params, v_of_t, Ts, substeps, state0) -> FrictionResponse:
    """Friction of a LuGre or Dahl model for an imposed velocity record (one compiled RK4 rollout)."""
    velocity_model, _, rate_per_speed = _continuous_models(params)
    v = _signal("v_of_t", v_of_t)
    Ts = require_positive("Ts", Ts, "s")
    rate = rate_per_speed * float(np.max(np.abs(v)))
    return _velocity_response(velocity_model, params.vector(), v, Ts, _auto_substeps(rate, Ts, substeps),
                              float(state0))


def _continuous_mass(params, mass, u, Ts, substeps, x0) -> SimulationResult:
    """The mass of eq. 5.1 under LuGre or Dahl friction, fixed-step RK4, with the stability check."""
    _, mass_model, rate_per_speed = _continuous_models(params)
    mass = require_positive("mass", mass, "kg")
    Ts, substeps = check_step_settings(Ts, substeps)
    result = simulate(mass_model, np.concatenate([[mass], params.vector()]), _signal("u", u), Ts, x0=x0,
                      method="rk4", substeps=substeps)
    _check_rk4_stability(result, rate_per_speed, Ts / substeps)
    return result


RK4_STABILITY = 2.785
"""Real-axis stability limit of classical RK4, ``|h lambda| < 2.785``."""


def _check_rk4_stability(result: SimulationResult, rate_per_speed: float, h: float) -> None:
    """Raise if the fastest friction rate ``rate_per_speed * max|v|`` left RK4's stability interval."""
    speed = float(np.max(np.abs(result.y[0]))) if np.all(np.isfinite(result.y)) else math.inf
    if not h * rate_per_speed * speed < RK4_STABILITY:
        raise InputError(f"substeps: RK4 at h = {h:g} s is unstable for the friction state once |v| > "
                         f"{RK4_STABILITY / (h * rate_per_speed):.3g} m/s (reached {speed:.3g} m/s); "
                         f"increase substeps")
