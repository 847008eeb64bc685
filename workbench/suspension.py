"""Closed-loop quarter-car rollout: car + force law + (damper law + damper | ideal actuator), one CasADi call.

Structure of one sample ``k`` (``t_k = k h``, ``h = 1`` ms), thesis Figs 4.2, 4.3, 4.12, 4.13:

1. the *force law* (LQ, robust LQ, skyhook ...) reads the measurements ``meas`` and returns the desired
   force ``F_A`` (and its next state);
2. with a damper: the *damper law* (passive voltage, clipped-optimal, adaptive inverse ...) turns
   ``F_A`` into a voltage ``v`` from ``xdot`` and the force *measured during the previous sample*; the
   damper gives the force ``F`` for ``(xdot, v)``. Without a damper (``damper=None``) an ideal active
   actuator applies ``F = F_A``;
3. the car (:func:`workbench.plants.quarter_car.quarter_car_step`) advances one RK4 step with ``F`` and
   the road velocity held.

Measurements (``meas`` keys): ``deflection`` (zs - zu), ``tyre_deflection`` (zu - zr), ``zs_dot``,
``zu_dot``, ``xdot`` (zs_dot - zu_dot), ``zr_dot`` at ``t_k``, and ``zs_ddot``, the seat acceleration
*of the previous sample* (an accelerometer read before the force of sample ``k`` exists: using the
current one would be an algebraic loop through the force law), and ``force_measured``, the force applied
to the car (damper or ideal actuator) during the previous sample (0 at ``k = 0``), the same value the
damper law receives. Optional ``noise`` is added to the
measurements only (the plant sees the true state).

Why a discrete-time rollout: the damper's ``|xdot|``, the voltage saturation and the laws' dead zones
and projections are not smooth, and the thesis' laws are sampled controllers; the car itself is linear
and RK4 at 1 ms is accurate to < 1e-8 per step (module notes of the quarter car). The whole 50 s run
(50000 samples) is a chain of one compiled chunk, the ``mapaccum`` of the one-sample Function over
:data:`ROLLOUT_CHUNK` samples, compiled to C with :func:`workbench.compile.compiled` (disk cache keyed by
the one-sample Function: one library for every record length). Within a process the loaded chunk is also
kept by the loops' settings (:func:`loop_key`: types and field values of car, laws and damper, ``h``,
noise inputs), so the repeated runs of a study (several road seeds, the same scheme) skip building the
one-sample Function (10-20 ms); states and outputs are written by CasADi straight into the numpy arrays
the run's records are views of (2e6 samples: ~0.75 GB peak, where one ``mapaccum`` over all samples took
7.5 GB to build).

Step size ``h = 1`` ms (the thesis' sensors run at 1 kHz, section 4.9). The damper force is held over
the sample, an explicit coupling whose stability needs ``h c / Mu < 2`` for the damper's viscous part
``c``: at 2.5 V the LuGre damper has ``sigma_1 + sigma_2 + sigma_b v = 6550`` N s/m, so
``h c / Mu = 0.11``; the damper's own state is stepped exactly (:mod:`workbench.plants.mr_damper`), the
car's wheel hop has ``h omega = 0.065``. Halving ``h`` on the same (held) road changes the window RMS
values of the passive, LQ-forward and LQ-inverse schemes by less than 0.4 % (tests check the passive
case to 1 %), far below the 10-20 % road-to-road spread.
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.compile import cache_dir, compiled, compiler
from workbench.errors import InputError, require_positive
from workbench.iso2631 import rms, weighted_rms
from workbench.plants.quarter_car import QuarterCarParameters, quarter_car_step, seat_acceleration
from workbench.road import TABLE_WINDOWS, Road

MEAS_KEYS = ("deflection", "tyre_deflection", "zs_dot", "zu_dot", "xdot", "zs_ddot", "zr_dot", "force_measured")
"""Keys of the measurement dict handed to a force law."""
DIVERGENCE_LIMITS = {"deflection": 1.0, "force_applied": 1e6}
"""A run is reported diverged when a value is not finite or ``|deflection|`` > 1 m or ``|F|`` > 1 MN."""
OUTPUTS = ("seat_acceleration", "force_desired", "force_applied", "voltage", "xdot")


@dataclass(frozen=True)
class SuspensionRun:
    """Trajectories of one closed-loop run; every array has one entry per sample ``t_k``.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times (s).
    states : ndarray (N, 4)
        Car state ``[zs - zu, zs', zu - zr, zu']`` at ``t_k`` (before the sample's step).
    seat_acceleration : ndarray (N,)
        ``zs''`` during sample ``k`` (m/s^2), eq. 4.1 with the applied force.
    deflection, tyre_deflection, xdot : ndarray (N,)
        ``zs - zu`` (m), ``zu - zr`` (m), ``zs' - zu'`` (m/s).
    force_desired, force_applied : ndarray (N,)
        ``F_A`` of the force law and the force ``F`` acting (``F_MR``, or ``F_A`` for the ideal actuator) (N).
    voltage : ndarray (N,)
        Damper voltage after the damper's saturation (V); NaN for the ideal actuator.
    damper_states, damper_law_states, force_law_states : ndarray (N, n)
        Internal states at ``t_k`` (n may be 0).
    road : Road
        The excitation.
    h : float
        Sample time (s).
    diverged : bool
        A non-finite value, ``|deflection| > 1`` m or ``|F| > 1`` MN occurred.
    message : str
        Empty, or what diverged and when.
    """

    t: np.ndarray
    states: np.ndarray
    seat_acceleration: np.ndarray
    deflection: np.ndarray
    tyre_deflection: np.ndarray
    xdot: np.ndarray
    force_desired: np.ndarray
    force_applied: np.ndarray
    voltage: np.ndarray
    damper_states: np.ndarray
    damper_law_states: np.ndarray
    force_law_states: np.ndarray
    road: Road = field(repr=False)
    h: float = 1e-3
    diverged: bool = False
    message: str = ""

    def window_rms(self, signal: str = "seat_acceleration", windows=TABLE_WINDOWS) -> dict[str, float]:
        """RMS of ``signal`` (an attribute name, e.g. ``'deflection'``) over each road window."""
        values = getattr(self, signal, None)
        if not isinstance(values, np.ndarray) or values.ndim != 1:
            raise InputError(f"window_rms: {signal!r} is not a recorded signal")
        return {name: rms(values[self.road.window_slice(name)]) for name in windows}

    def weighted_window_rms(self, windows=TABLE_WINDOWS) -> dict[str, float]:
        """ISO 2631-1 W_k-weighted RMS seat acceleration per window (record filtered once, from rest)."""
        return weighted_rms(self.seat_acceleration, self.h, {name: self.road.window_slice(name) for name in windows})

    def summary(self, windows=TABLE_WINDOWS) -> dict:
        """Window RMS of seat acceleration, suspension deflection and W_k-weighted acceleration."""
        return {"seat_acceleration": self.window_rms("seat_acceleration", windows),
                "deflection": self.window_rms("deflection", windows),
                "weighted_seat_acceleration": self.weighted_window_rms(windows),
                "diverged": self.diverged, "message": self.message}


def _check_loops(damper_law, damper) -> None:
    if damper is not None and damper_law is None:
        raise InputError("simulate_suspension: a damper needs a damper_law (e.g. PassiveVoltage) to set its voltage")
    if damper is None and damper_law is not None:
        raise InputError("simulate_suspension: a damper_law without a damper: pass the damper it drives")


def _column(value, n: int, who: str):
    """A CasADi column of ``n`` entries from a law's returned state (SX, list, tuple or array)."""
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        column = ca.reshape(value, value.numel(), 1)
    elif isinstance(value, (list, tuple)):
        column = ca.vertcat(*value) if len(value) else ca.SX(0, 1)
    else:
        column = ca.SX(ca.DM(np.asarray(value, dtype=float).reshape(-1, 1))) if np.size(value) else ca.SX(0, 1)
    if column.numel() != n:
        raise InputError(f"{who}: step returned a state of {column.numel()} entries, n_states is {n}")
    return column


def _n_states(obj) -> int:
    return int(getattr(obj, "n_states", 0)) if obj is not None else 0


def one_sample_function(car: QuarterCarParameters, force_law, damper_law=None, damper=None, h: float = 1e-3,
                        noise_keys: tuple[str, ...] = ()) -> ca.Function:
    """The closed loop over one sample as a CasADi Function ``(S, U) -> (S_next, Y)``.

    Parameters
    ----------
    car : QuarterCarParameters
    force_law : object
        ``n_states``, ``step(state, meas, h) -> (state_next, force_desired)``.
    damper_law : object, optional
        ``n_states``, ``step(state, force_desired, xdot, force_measured, h) -> (state_next, voltage)``.
    damper : object, optional
        ``n_states``, ``step(state, xdot, voltage, h) -> (state_next, force)``; None: ideal actuator.
    h : float
        Sample time (s).
    noise_keys : tuple of str
        Measurements that get an additive noise input.

    Returns
    -------
    casadi.Function
        ``S = [car (4), damper, damper law, force law, zs''_prev, F_prev]``, ``U = [zr', noise...]``;
        ``Y = [zs'', F_A, F, v, xdot]``.
    """
    _check_loops(damper_law, damper)
    nd, nl, nf = _n_states(damper), _n_states(damper_law), _n_states(force_law)
    n_s = 4 + nd + nl + nf + 2
    S = ca.SX.sym("S", n_s)
    U = ca.SX.sym("U", 1 + len(noise_keys))
    x = S[0:4]
    d_state = S[4:4 + nd]
    l_state = S[4 + nd:4 + nd + nl]
    f_state = S[4 + nd + nl:4 + nd + nl + nf]
    acc_prev, force_prev = S[n_s - 2], S[n_s - 1]
    zr_dot = U[0]
    xdot = x[1] - x[3]
    meas = {"deflection": x[0], "tyre_deflection": x[2], "zs_dot": x[1], "zu_dot": x[3], "xdot": xdot,
            "zs_ddot": acc_prev, "zr_dot": zr_dot, "force_measured": force_prev}
    for i, key in enumerate(noise_keys):
        meas[key] = meas[key] + U[1 + i]
    f_next, force_desired = force_law.step(f_state, dict(meas), h)
    f_next = _column(f_next, nf, "force_law")
    if damper is None:
        force, voltage = force_desired, ca.SX(np.nan)
        d_next, l_next = ca.SX(0, 1), ca.SX(0, 1)
    else:
        l_next, voltage = damper_law.step(l_state, force_desired, meas["xdot"], force_prev, h)
        l_next = _column(l_next, nl, "damper_law")
        v_max = getattr(damper, "v_max", None)
        voltage = ca.fmax(voltage, 0.0) if v_max is None else ca.fmin(ca.fmax(voltage, 0.0), v_max)
        d_next, force = damper.step(d_state, xdot, voltage, h)
        d_next = _column(d_next, nd, "damper")
    acc = seat_acceleration(x, force, car)
    x_next = quarter_car_step(x, force, zr_dot, car, h)
    S_next = ca.vertcat(x_next, d_next, l_next, f_next, acc, force)
    Y = ca.vertcat(acc, force_desired, force, voltage, xdot)
    return ca.Function("suspension_step", [S, U], [S_next, Y], ["S", "U"], ["S_next", "Y"])


ROLLOUT_FLAGS = ("-O2", "-fno-semantic-interposition", "-ffp-contract=off")
"""gcc flags of the rollout library. ``-fno-semantic-interposition`` lets gcc inline CasADi's helper functions
(``casadi_sq``, ``casadi_fabs`` ... are global symbols of the shared library, called through the PLT otherwise):
-10 % kernel time (``lq-inverse`` 49 -> 45 ms, ``lq-forward`` 13 -> 12 ms), bit-identical results.
``-ffp-contract=off`` keeps every multiply and add rounded separately where the target has FMA, so the
inlining cannot change a result there either."""


def _library_on_disk(name: str, key: str, flags: tuple[str, ...] = ROLLOUT_FLAGS) -> Path | None:
    """The library :func:`workbench.compile.compiled` keeps for ``(name, key, flags)``, if it is on disk.

    Mirrors ``compiled``'s file name so that a rollout already compiled is loaded without first building its
    ``mapaccum`` (0.2-0.7 s for 50000 samples, all of it wasted when the library exists). Should ``compiled``
    name its files differently one day this finds nothing and the ordinary path runs (slower, same result);
    ``tests/test_suspension.py`` checks that the two agree.
    """
    cc = compiler()
    if cc is None:
        return None
    digest = hashlib.sha256(f"{name}|{key}".encode() + ca.__version__.encode()
                            + " ".join((cc, *flags)).encode()).hexdigest()[:24]
    library = cache_dir() / f"{name}_{digest}.so"
    return library if library.exists() else None


ROLLOUT_CHUNK = 1000
"""Samples per compiled chunk of a rollout: a run is a chain of ``ceil(N / ROLLOUT_CHUNK)`` chunk calls."""


@lru_cache(maxsize=32)
def _rollout_chunk(step_serialized: str) -> ca.Function:
    """The compiled ``mapaccum`` of the step over :data:`ROLLOUT_CHUNK` samples (one library per loop kind)."""
    key = f"{step_serialized}|n={ROLLOUT_CHUNK}"
    library = _library_on_disk("suspension_rollout", key)
    if library is not None:
        try:
            return ca.external("suspension_rollout", str(library))
        except RuntimeError:  # unreadable file: let compiled() deal with it
            pass
    step = ca.Function.deserialize(step_serialized)
    return compiled(step.mapaccum("suspension_rollout", ROLLOUT_CHUNK), flags=ROLLOUT_FLAGS, key=key)


@lru_cache(maxsize=32)
def _rollout(step_serialized: str, n: int) -> ca.Function:
    """``n`` samples as a chain of compiled chunks; the input is padded to whole chunks with its last column.

    CasADi's ``mapaccum`` over ``n`` samples builds a graph of ``n`` nodes (29 s and 7.5 GB for 2e6 samples
    of ``lq-forward``); the chain has ``n / ROLLOUT_CHUNK`` calls and reuses one library for every length.
    """
    chunk = _rollout_chunk(step_serialized)
    n_chunks = -(-n // ROLLOUT_CHUNK)
    s0 = ca.MX.sym("s0", chunk.size1_in(0))
    u = ca.MX.sym("u", chunk.size1_in(1), n)
    padded = ca.horzcat(u, ca.repmat(u[:, -1], 1, n_chunks * ROLLOUT_CHUNK - n)) if n % ROLLOUT_CHUNK else u
    state, states, outputs = s0, [], []
    for k in range(n_chunks):
        S, Y = chunk(state, padded[:, k * ROLLOUT_CHUNK:(k + 1) * ROLLOUT_CHUNK])
        states.append(S)
        outputs.append(Y)
        state = S[:, -1]
    return ca.Function("suspension_rollout", [s0, u], [ca.horzcat(*states)[:, :n], ca.horzcat(*outputs)[:, :n]])


def rollout_function(step: ca.Function, n: int) -> ca.Function:
    """``(S0, U (nU x n)) -> (S (nS x n), Y (nY x n))``: the step over ``n`` samples (compiled chunks).

    ``S[:, k]`` is the state *after* sample ``k``; the chunk is kept per process and on disk by the step's
    serialisation.
    """
    return _rollout(step.serialize(), int(n))


# ------------------------------------------------------------------------------------------ per-process cache
class _Uncacheable(Exception):
    """A loop object whose settings cannot be turned into a value key (mutable or unknown contents)."""


def _value_key(value):
    """A hashable key equal for equal settings and different for different ones (exact floats, types)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return ("i", int(value))
    if isinstance(value, (float, np.floating)):
        return ("f", float(value).hex())  # -0.0 != 0.0; NaN equals NaN
    if isinstance(value, tuple):
        return ("t", *(_value_key(v) for v in value))
    if dataclasses.is_dataclass(value) and not isinstance(value, type) and value.__dataclass_params__.frozen:
        return (type(value), *((f.name, _value_key(getattr(value, f.name))) for f in dataclasses.fields(value)))
    raise _Uncacheable(type(value).__name__)


def _object_key(obj):
    """Key of a car, law or damper: its type and every setting it holds (frozen fields or instance attributes)."""
    if obj is None or (dataclasses.is_dataclass(obj) and obj.__dataclass_params__.frozen):
        return _value_key(obj)
    try:
        attributes = vars(obj)
    except TypeError:  # __slots__ or a builtin: contents unknown
        raise _Uncacheable(type(obj).__name__) from None
    return (type(obj), *sorted((name, _value_key(value)) for name, value in attributes.items()))


def loop_key(car, force_law, damper_law=None, damper=None, h: float = 1e-3, noise_keys: tuple[str, ...] = ()):
    """Key of the compiled rollout of a closed loop, or None when a part's settings are not plain values.

    Two loops have the same key exactly when their parts have the same types and the same settings (floats
    compared bit for bit), so a key can stand for the rollout :func:`one_sample_function` would build. Parts
    are read through their dataclass fields (frozen dataclasses) or instance attributes; any other content
    (lists, arrays, mutable objects) makes the loop uncacheable (None). Class attributes and the laws' module
    constants (e.g. ``mr_inverse.NEWTON_ITERATIONS``) are assumed fixed for the process, as the laws' own
    caches assume.
    """
    try:
        return (_object_key(car), _object_key(force_law), _object_key(damper_law), _object_key(damper),
                float(h).hex(), tuple(noise_keys))
    except _Uncacheable:
        return None


_LOOPS: OrderedDict = OrderedDict()
_LOOPS_MAX = 32
_BUFFER_LOCK = threading.Lock()  # a cached rollout's buffer is shared: one evaluation at a time


def _cached_rollout(key, build):
    """``(rollout, buffer, trigger)`` for ``key`` (None: not cached), building it with ``build()`` on a miss.

    ``buffer``/``trigger`` are the rollout's ``Function.buffer()`` (zero-copy numpy inputs and outputs);
    building a step Function costs 10-20 ms, a buffer ~0.5 ms, so repeated runs (several road seeds, the
    same scheme) pay neither.
    """
    entry = _LOOPS.get(key) if key is not None else None
    if entry is None:
        fun = build()
        dense = all(fun.sparsity_in(i).is_dense() for i in range(fun.n_in())) and all(
            fun.sparsity_out(i).is_dense() for i in range(fun.n_out()))
        entry = (fun, *fun.buffer()) if dense else (fun, None, None)
        if key is not None:
            _LOOPS[key] = entry
            if len(_LOOPS) > _LOOPS_MAX:
                _LOOPS.popitem(last=False)
    else:
        _LOOPS.move_to_end(key)
    return entry


def clear_rollout_cache() -> None:
    """Forget the rollouts kept in this process (the compiled libraries stay on disk)."""
    _LOOPS.clear()
    _rollout.cache_clear()
    _rollout_chunk.cache_clear()


def _run_rollout(entry, s0: np.ndarray, U: np.ndarray):
    """Evaluate the rollout; returns the states at ``t_0 .. t_N`` as rows ``(N + 1, nS)`` and ``Y`` as ``(N, nY)``.

    ``entry`` holds the compiled chunk of :data:`ROLLOUT_CHUNK` samples; the chunks are chained here, each
    writing straight into its rows of the result (CasADi's column-major ``S``, ``nS x chunk``, is one
    sample's state after another), so the states *at* ``t_k`` are a view, not a copy. The last chunk runs
    on the input padded with its last column, into a scratch block.
    """
    fun, buffer, trigger = entry
    n_s, n = s0.size, U.shape[1]
    n_y = fun.size1_out(1)
    states = np.empty((n + 1, n_s))
    states[0] = s0
    outputs = np.empty((n, n_y))
    u = np.ascontiguousarray(U.T, dtype=float)  # rows: samples (column-major U)
    if buffer is None:  # sparse inputs or outputs: ordinary calls
        for start in range(0, n, ROLLOUT_CHUNK):
            stop = min(start + ROLLOUT_CHUNK, n)
            block = _padded(u[start:stop])
            S, Y = (np.array(v, dtype=float) for v in fun(states[start], block.T))
            states[start + 1:stop + 1], outputs[start:stop] = S.T[:stop - start], Y.T[:stop - start]
        return states, outputs
    with _BUFFER_LOCK:
        for start in range(0, n, ROLLOUT_CHUNK):
            stop = min(start + ROLLOUT_CHUNK, n)
            whole = stop - start == ROLLOUT_CHUNK
            block_u = u[start:stop] if whole else _padded(u[start:stop])
            block_s = states[start + 1:stop + 1] if whole else np.empty((ROLLOUT_CHUNK, n_s))
            block_y = outputs[start:stop] if whole else np.empty((ROLLOUT_CHUNK, n_y))
            buffer.set_arg(0, memoryview(np.ascontiguousarray(states[start])))
            buffer.set_arg(1, memoryview(block_u.reshape(-1)))
            buffer.set_res(0, memoryview(block_s.reshape(-1)))  # C-contiguous rows: reshape is a view
            buffer.set_res(1, memoryview(block_y.reshape(-1)))
            trigger()
            if not whole:
                states[start + 1:stop + 1], outputs[start:stop] = block_s[:stop - start], block_y[:stop - start]
    return states, outputs


def _padded(rows: np.ndarray) -> np.ndarray:
    """``rows`` (samples x inputs) extended to :data:`ROLLOUT_CHUNK` rows with its last row, C-contiguous."""
    if rows.shape[0] == ROLLOUT_CHUNK:
        return np.ascontiguousarray(rows)
    return np.ascontiguousarray(np.vstack([rows, np.repeat(rows[-1:], ROLLOUT_CHUNK - rows.shape[0], axis=0)]))


def simulate_suspension(car: QuarterCarParameters, road: Road, force_law, damper_law=None, damper=None,
                        h: float = 1e-3, noise=None) -> SuspensionRun:
    """One closed-loop run of the quarter car over ``road`` (module notes), in one compiled call.

    Parameters
    ----------
    car : QuarterCarParameters
        True car (the plant).
    road : Road
        Excitation; its step must equal ``h``.
    force_law : object
        Upper loop: ``n_states``, ``initial_state()``, ``step(state, meas, h) -> (state_next, F_A)``.
    damper_law : object, optional
        Lower loop: ``n_states``, ``initial_state()``,
        ``step(state, force_desired, xdot, force_measured, h) -> (state_next, voltage)``;
        ``force_measured`` is the damper force of the previous sample (0 at ``t = 0``).
    damper : object, optional
        ``n_states``, ``initial_state()``, ``step(state, xdot, voltage, h) -> (state_next, force)``.
        None: ideal active actuator (``F = F_A``).
    h : float
        Sample time (s), 1 ms in the studies.
    noise : dict of str to array (N,), optional
        Additive measurement noise per ``meas`` key (see :data:`MEAS_KEYS`).

    Returns
    -------
    SuspensionRun

    Raises
    ------
    InputError
        A road sampled at another step, a damper without damper law (or the reverse), noise of the
        wrong length or for an unknown measurement.

    Notes
    -----
    The loaded rollout is kept per process by :func:`loop_key` (the parts' types and settings, ``h``, the
    noise inputs): a second call with equal settings, e.g. on another road seed, costs the compiled
    kernel plus ~2 ms (``benchmarks/bench_suspension.py``). Every call returns fresh arrays.
    :func:`clear_rollout_cache` forgets the loaded rollouts.
    """
    if not isinstance(car, QuarterCarParameters):
        raise InputError(f"simulate_suspension: car must be QuarterCarParameters, got {type(car).__name__}")
    if not isinstance(road, Road):
        raise InputError(f"simulate_suspension: road must be a workbench.road.Road, got {type(road).__name__}")
    h = require_positive("h", h, "s")
    if abs(road.h - h) > 1e-9 * h:
        raise InputError(f"simulate_suspension: the road is sampled at {road.h:.6g} s but h = {h:.6g} s")
    n = road.n_samples
    noise = dict(noise or {})
    for key, values in noise.items():
        if key not in MEAS_KEYS:
            raise InputError(f"noise: unknown measurement {key!r} (expected one of {', '.join(MEAS_KEYS)})")
        values = np.asarray(values, dtype=float)
        if values.shape != (n,) or not np.all(np.isfinite(values)):
            raise InputError(f"noise[{key!r}]: expected {n} finite samples, got shape {values.shape}")
        noise[key] = values
    keys = tuple(sorted(noise))
    _check_loops(damper_law, damper)
    entry = _cached_rollout(loop_key(car, force_law, damper_law, damper, h, keys),
                            lambda: _rollout_chunk(one_sample_function(car, force_law, damper_law, damper, h, keys)
                                                   .serialize()))
    nd, nl, nf = _n_states(damper), _n_states(damper_law), _n_states(force_law)
    s0 = np.concatenate([np.zeros(4),
                         _initial(damper, nd), _initial(damper_law, nl), _initial(force_law, nf), [0.0, 0.0]])
    if s0.size != entry[0].size1_in(0):  # guards the raw buffers below
        raise InputError(f"simulate_suspension: the loops' states have {s0.size} entries, the rollout expects "
                         f"{entry[0].size1_in(0)}")
    U = road.zr_dot[None, :] if not keys else np.vstack([road.zr_dot] + [noise[k] for k in keys])
    states, Y = _run_rollout(entry, s0, U)
    states_all = states[:n]  # state at t_k, before sample k (a view)
    # views into two private arrays: no copies of the 50000-sample records
    run_values = dict(
        t=road.t, states=states_all[:, :4], seat_acceleration=Y[:, 0],
        deflection=states_all[:, 0], tyre_deflection=states_all[:, 2], xdot=Y[:, 4],
        force_desired=Y[:, 1], force_applied=Y[:, 2],
        voltage=(Y[:, 3] if damper is not None else np.full(n, np.nan)),
        damper_states=states_all[:, 4:4 + nd], damper_law_states=states_all[:, 4 + nd:4 + nd + nl],
        force_law_states=states_all[:, 4 + nd + nl:4 + nd + nl + nf])
    # the fast check sums the contiguous state block (its two last columns repeat Y's acceleration and force)
    diverged, message = _divergence(run_values, h, blocks=(states_all, Y[:, :3]))
    return SuspensionRun(**run_values, road=road, h=h, diverged=diverged, message=message)


def _initial(obj, n: int) -> np.ndarray:
    if n == 0:
        return np.zeros(0)
    state = np.asarray(obj.initial_state(), dtype=float).reshape(-1)
    if state.size != n:
        raise InputError(f"{type(obj).__name__}.initial_state() has {state.size} entries, n_states is {n}")
    return state


def _divergence(values: dict, h: float, blocks=None) -> tuple[bool, str]:
    """First sample with a non-finite value or a value beyond :data:`DIVERGENCE_LIMITS`.

    ``blocks``: optional contiguous arrays holding (at least) every checked value, for the fast path.
    """
    checked = [values[k] for k in ("states", "seat_acceleration", "force_desired", "force_applied", "damper_states",
                                   "damper_law_states", "force_law_states")]
    # fast path: a finite sum means every entry is finite (an inf or NaN makes the sum inf or NaN; an overflowing
    # sum of finite values only sends us to the exact check below); NaN fails the comparisons
    with np.errstate(over="ignore", invalid="ignore"):
        fine = (all(np.isfinite(np.sum(a)) for a in (checked if blocks is None else blocks))
                and np.max(np.abs(values["deflection"]), initial=0.0) <= DIVERGENCE_LIMITS["deflection"]
                and np.max(np.abs(values["force_applied"]), initial=0.0) <= DIVERGENCE_LIMITS["force_applied"])
    if fine:
        return False, ""
    finite = np.isfinite(np.column_stack(checked)).all(axis=1)
    bad = (~finite | (np.abs(values["deflection"]) > DIVERGENCE_LIMITS["deflection"])
           | (np.abs(values["force_applied"]) > DIVERGENCE_LIMITS["force_applied"]))
    if not bad.any():
        return False, ""
    k = int(np.argmax(bad))
    if not finite[k]:
        what = "a state, force or acceleration is not finite"
    elif abs(values["deflection"][k]) > DIVERGENCE_LIMITS["deflection"]:
        what = f"|deflection| exceeds {DIVERGENCE_LIMITS['deflection']:g} m"
    else:
        what = f"|force| exceeds {DIVERGENCE_LIMITS['force_applied']:g} N"
    return True, f"{what} at t = {k * h:.3f} s: the run diverged"


@dataclass(frozen=True)
class ConstantForce:
    """Force law giving a constant desired force (N) (with ``PassiveVoltage`` it is irrelevant); no state."""

    force: float = 0.0
    n_states: int = 0

    def initial_state(self) -> np.ndarray:
        """No state."""
        return np.zeros(0)

    def step(self, state, meas, h):
        """``(state, force)``."""
        return state, self.force + 0 * meas["xdot"]


@dataclass(frozen=True)
class LinearDamperLaw:
    """Force law of a linear passive damper ``F_A = c xdot`` (N s/m), e.g. for tests and the ideal actuator."""

    c: float = 0.0
    n_states: int = 0

    def initial_state(self) -> np.ndarray:
        """No state."""
        return np.zeros(0)

    def step(self, state, meas, h):
        """``(state, c xdot)``."""
        return state, self.c * meas["xdot"]


CONTROLLERS = ("passive-low", "passive-high", "lq", "lq-forward", "lq-inverse", "clipped", "skyhook",
               "skyhook-forward", "skyhook-inverse")
"""Schemes of Tables 4.1 and 4.2 (and clipped-optimal, 2.48) by their command-line names."""


@dataclass(frozen=True)
class Scheme:
    """What :func:`simulate_suspension` needs for one controller: the three loops (``damper`` None: active)."""

    name: str
    force_law: object
    damper_law: object = None
    damper: object = None


def make_scheme(controller: str, design_car: QuarterCarParameters | None = None, damper=None,
                lq_settings=None) -> Scheme:
    """The loops of a named scheme (:data:`CONTROLLERS`), as the studies and ``workbench simulate suspension`` run them.

    Parameters
    ----------
    controller : str
        ``passive-low`` (0 V), ``passive-high`` (``V_max``), ``lq`` (robust LQ, ideal actuator), ``lq-forward``,
        ``lq-inverse`` (robust LQ + adaptive inverse by forward / inverse modelling), ``clipped`` (robust LQ +
        clipped-optimal 2.48), ``skyhook`` (active adaptive skyhook 2.22-2.28, ideal actuator),
        ``skyhook-forward``, ``skyhook-inverse`` (semi-active adaptive skyhook 4.55-4.65 + adaptive inverse).
    design_car : QuarterCarParameters, optional
        The car the LQ gain is designed for (section 4.4 assumes it known); default the thesis car.
    damper : object, optional
        The MR damper of the semi-active schemes; default the thesis' LuGre-type damper.
    lq_settings : RobustLQSettings, optional
        Default :data:`workbench.controllers.lq.THESIS_LQ`.
    """
    from workbench.controllers.lq import THESIS_LQ, LQForceLaw, robust_lq_gain
    from workbench.controllers.mr_inverse import ClippedOptimal, ForwardModelInverse, InverseModelInverse, PassiveVoltage
    from workbench.plants.mr_damper import LuGreDamper
    from workbench.plants.quarter_car import THESIS_CAR

    if controller not in CONTROLLERS:
        raise InputError(f"controller must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    design_car = THESIS_CAR if design_car is None else design_car
    damper = LuGreDamper() if damper is None else damper
    v_max = float(getattr(damper, "v_max", 2.5))
    if controller == "passive-low":
        return Scheme(controller, ConstantForce(), PassiveVoltage(0.0), damper)
    if controller == "passive-high":
        return Scheme(controller, ConstantForce(), PassiveVoltage(v_max), damper)
    if controller.startswith("skyhook"):
        try:
            from workbench.controllers.skyhook import AdaptiveSkyhook, SkyhookActive
        except ImportError as error:
            raise InputError(f"controller {controller!r} needs workbench.controllers.skyhook ({error})") from None
        if controller == "skyhook":
            return Scheme(controller, SkyhookActive())
        law = AdaptiveSkyhook()
    else:
        law = LQForceLaw.from_design(robust_lq_gain(design_car, THESIS_LQ if lq_settings is None else lq_settings))
        if controller == "lq":
            return Scheme(controller, law)
        if controller == "clipped":
            return Scheme(controller, law, ClippedOptimal(v_max), damper)
    if controller.endswith("forward"):
        from workbench.controllers.mr_inverse import ForwardModelSettings

        return Scheme(controller, law, ForwardModelInverse(ForwardModelSettings(v_max=v_max)), damper)
    from workbench.controllers.mr_inverse import InverseModelSettings

    return Scheme(controller, law, InverseModelInverse(InverseModelSettings(v_max=v_max)), damper)
