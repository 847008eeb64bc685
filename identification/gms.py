"""Identification of GMS friction from a force-velocity record by particle swarm (thesis 5.3, 5.6.1).

The cost is eq. 5.71, the mean squared difference between the measured velocity and the velocity of
the mass (5.1) under a candidate GMS model (5.2-5.4) driven by the same force. The swarm searches
``[C, F_S, F_C, log10 V_S, sigma_S, w_1..N, log10 k_1..N]`` with ``alpha_i = w_i / sum w``; each
iteration evaluates the whole swarm with one threaded CasADi map: over groups of particles through a
lane-parallel (SIMD) kernel of the hybrid rollout (:mod:`workbench.lanes`), or over single particles
through CasADi's compiled rollout where that kernel cannot be built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from identification.pso import PSOResult, PSOSettings, pso
from workbench.compile import evaluate
from workbench.errors import InputError, require_positive
from workbench.experiment import ExperimentData
from workbench.lanes import enabled as lanes_enabled
from workbench.lanes import lane_rollout_cost, lane_width, prebuild_rollout_costs
from workbench.plants.friction import GMSParameters, gms_mass_rollout, gms_mass_step
from workbench.plants.stribeck import StribeckParameters

MAX_BLOCKS = 10


def search_bounds(n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """Box of the swarm: ``[C, F_S, F_C, log10 V_S, sigma_S, w_1..N, log10 k_1..N]``.

    ``C`` in 1..100 N/s (thesis 24), ``F_S`` 0.5..2 N, ``F_C`` 0.05..0.6 N, ``V_S`` 3e-5..1e-2 m/s,
    ``sigma_S`` 0.3..2, block weights 0.05..1 (normalised to ``alpha``, eq. 5.4 needs
    ``sum alpha_i = 1``), ``k_i`` 1e3..3e4 N/m: a box around the thesis' orders of magnitude.
    """
    lower = [1.0, 0.5, 0.05, -4.5, 0.3] + [0.05] * n_blocks + [3.0] * n_blocks
    upper = [100.0, 2.0, 0.6, -2.0, 2.0] + [1.0] * n_blocks + [4.5] * n_blocks
    return np.array(lower), np.array(upper)


def to_params(theta, n_blocks: int) -> GMSParameters:
    """The GMS parameters of a swarm position (alpha normalised, blocks ordered by decreasing k)."""
    theta = np.asarray(theta, dtype=float)
    weights, log_k = theta[5:5 + n_blocks], theta[5 + n_blocks:]
    order = np.argsort(-log_k)
    F_S, F_C = theta[1], theta[2]
    return GMSParameters(C=theta[0], alpha=tuple(weights[order] / weights.sum()), k=tuple(10 ** log_k[order]),
                         stribeck=StribeckParameters(F_S=F_S, F_C=min(F_C, F_S), V_S=10 ** theta[3], sigma_S=theta[4]))


def _to_p(theta: ca.SX, n_blocks: int) -> ca.SX:
    """Swarm position -> GMS vector (``alpha_i = w_i / sum w``, ``F_C <= F_S``, logarithms undone)."""
    weights, log_k = theta[5:5 + n_blocks], theta[5 + n_blocks:]
    return ca.vertcat(theta[0], theta[1], ca.fmin(theta[2], theta[1]), 10 ** theta[3], theta[4],
                      weights / ca.sum1(weights), 10 ** log_k)


def _scalar_swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int,
                       parallelization: str) -> ca.Function:
    rollout = gms_mass_rollout(n_blocks, Ts, n, substeps)
    theta = ca.SX.sym("theta", 5 + 2 * n_blocks)
    mapping = ca.Function("to_p", [theta], [_to_p(theta, n_blocks)])
    th = ca.MX.sym("theta", 5 + 2 * n_blocks)
    m = ca.MX.sym("m")
    u = ca.MX.sym("u", 1, n)
    v = ca.MX.sym("v", 1, n)
    _, y = rollout(ca.DM.zeros(2 + 2 * n_blocks), u, ca.vertcat(m, mapping(th)))
    one = ca.Function("gms_cost", [th, m, u, v], [ca.sumsqr(v - y[0, :]) / n])
    options = {"max_num_threads": 2} if parallelization == "thread" else {}
    return one.map(f"gms_swarm_cost_{parallelization}", parallelization, particles, [1, 2, 3], [], options)


def _lane_swarm_parts(n_blocks: int, Ts: float, substeps: int) -> tuple[ca.Function, ca.Function]:
    """``prepare`` and ``step`` of the lane kernel (:func:`workbench.lanes.lane_rollout_cost`) of eq. 5.71."""
    theta, m = ca.SX.sym("theta", 5 + 2 * n_blocks), ca.SX.sym("m")
    prepare = ca.Function("to_p", [theta, m], [ca.vertcat(m, _to_p(theta, n_blocks))])
    step = gms_mass_step(n_blocks, Ts, substeps)
    x, p = ca.SX.sym("x", step.nnz_in(0)), ca.SX.sym("p", step.nnz_in(2))
    u, v, acc = ca.SX.sym("u"), ca.SX.sym("v"), ca.SX.sym("acc")
    x_next, y = step(x, u, p)
    cost_step = ca.Function("gms_cost_step", [x, p, u, v, acc], [x_next, acc + ca.sumsqr(v - y[0])])
    return prepare, cost_step


def lane_swarm_kernel(n_blocks: int, Ts: float, n: int, substeps: int, math_kind: str = "auto", lanes: int = 0):
    """The lane-parallel cost kernel (:func:`workbench.lanes.lane_rollout_cost`) of eq. 5.71, or ``(None, None)``.

    Per lane: ``p = [m, to_p(theta)]``, then :func:`~workbench.plants.friction.gms_mass_step` over
    the record with the squared velocity error accumulated, ``J = sum (v_k - v(t_k))^2 / n``: the
    instructions of the scalar path, evaluated ``lanes`` particles at a time.
    """
    if not lanes_enabled():
        return None, None
    lanes = lanes or 2 * lane_width()
    prepare, cost_step = _lane_swarm_parts(n_blocks, Ts, substeps)
    return lane_rollout_cost(f"gms_swarm_lanes{lanes}", prepare, cost_step, n, lanes=lanes, math_kind=math_kind)


def prebuild_swarm_costs(block_counts, Ts: float, n: int, substeps: int, particles: int,
                         parallelization: str = "thread") -> None:
    """Compile the lane kernels :func:`swarm_cost` needs for several block counts side by side (gcc takes
    1-3 s a kernel); without lane kernels here, nothing happens."""
    if not lanes_enabled():
        return
    width = lane_width()
    _, _, calls = share_plan(particles, parallelization, width)
    kernels = []
    for b in dict.fromkeys(block_counts):
        prepare, cost_step = _lane_swarm_parts(b, Ts, substeps)
        for groups in sorted(set(calls)):
            lanes = groups * width
            kernels.append((f"gms_swarm_lanes{lanes}", prepare, cost_step, n, lanes))
    prebuild_rollout_costs(kernels)


def share_calls(share: int, width: int) -> list[int]:
    """Vector groups per kernel call for ``share`` particles: two per call (two dependency chains to
    overlap), three in one call when the count is odd; a group alone runs ~30 % slower per lane."""
    groups = -(-share // width)
    if groups <= 1:
        return [groups]
    calls = [2] * (groups // 2)
    if groups % 2:
        calls[-1] = 3
    return calls


def share_plan(particles: int, parallelization: str, width: int) -> tuple[int, int, list[int]]:
    """Threads, particles per thread (the share) and vector groups per kernel call of the share."""
    threads = 2 if parallelization == "thread" else 1
    share = -(-particles // threads)
    return threads, share, share_calls(share, width)


def _lane_swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int, parallelization: str,
                     width: int) -> ca.Function | None:
    """The swarm split evenly over the threads, each share in calls of the lane kernel (see
    :func:`share_calls`), padded with copies of the share's last particle; None if a kernel fails."""
    dim = 5 + 2 * n_blocks
    threads, share, calls = share_plan(particles, parallelization, width)
    if len(set(calls)) > 1:
        prebuild_swarm_costs([n_blocks], Ts, n, substeps, particles, parallelization)
    kernels = {}
    for groups in set(calls):
        kernels[groups], _ = lane_swarm_kernel(n_blocks, Ts, n, substeps, lanes=groups * width)
        if kernels[groups] is None:
            return None
    lanes = sum(calls) * width
    th = ca.MX.sym("theta", dim, particles)
    m, u, v = ca.MX.sym("m"), ca.MX.sym("u", 1, n), ca.MX.sym("v", 1, n)
    part_theta = ca.MX.sym("theta", dim, lanes)
    pieces, start = [], 0
    for groups in calls:
        pieces.append(kernels[groups](part_theta[:, start:start + groups * width], m, u, v))
        start += groups * width
    part = ca.Function("gms_swarm_share", [part_theta, m, u, v], [ca.horzcat(*pieces)])
    columns, first = [], []
    for t in range(threads):
        own = list(range(t * share, min((t + 1) * share, particles)))
        first += [t * lanes + j for j in range(len(own))]
        own = own or [particles - 1]
        columns += own + [own[-1]] * (lanes - len(own))
    spread = th[:, columns]
    if threads == 1:
        costs = part(spread, m, u, v)
    else:
        costs = part.map("gms_swarm_shares", "thread", threads, [1, 2, 3], [], {"max_num_threads": threads})(
            spread, m, u, v)
    return ca.Function(f"gms_swarm_cost_{parallelization}", [th, m, u, v], [costs[:, first]])


@lru_cache(maxsize=8)
def swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int,
               parallelization: str = "thread", implementation: str = "lanes") -> ca.Function:
    """``(Theta (dim x particles), m, u (1 x N), v (1 x N)) -> (J (1 x particles))``: eq. 5.71 for the swarm.

    Parameters
    ----------
    n_blocks, Ts, n, substeps
        Block count, sampling interval (s), samples of the record, integration substeps per sample.
    particles : int
        Columns of ``Theta``.
    parallelization : {"thread", "serial"}
        Map over particles (or particle groups) on two threads, or on one.
    implementation : {"lanes", "scalar"}
        ``"lanes"`` (default): the lane-parallel kernel (:func:`lane_swarm_kernel`; the scalar
        path's instructions, ``exp``/``log`` from libmvec within 4 ulp), each thread's share of the
        particles in calls of two or three vector groups (8 or 12 particles with AVX2); where it
        cannot be built, ``"scalar"``: CasADi's generated C of the rollout
        (:func:`~workbench.plants.friction.gms_mass_rollout`) mapped over the particles. The two
        agree to rounding, which a stick/slip event can amplify (rarely, up to ~1e-4 relative).
    """
    if implementation not in ("lanes", "scalar"):
        raise InputError(f"implementation: 'lanes' or 'scalar', got {implementation!r}")
    if parallelization not in ("thread", "serial"):
        raise InputError(f"parallelization: 'thread' or 'serial', got {parallelization!r}")
    if implementation == "lanes" and lanes_enabled():
        cost = _lane_swarm_cost(n_blocks, Ts, n, substeps, particles, parallelization, lane_width())
        if cost is not None:
            return cost
    return _scalar_swarm_cost(n_blocks, Ts, n, substeps, particles, parallelization)


@dataclass
class GMSFit:
    """A swarm's result for one block count.

    Attributes
    ----------
    blocks : int
        Number of elementary blocks.
    params : GMSParameters
        Best parameters found.
    cost : float
        Eq. 5.71 at ``params`` ((m/s)^2).
    swarm : PSOResult
        The swarm's record (best cost per iteration, evaluations).
    """

    blocks: int
    params: GMSParameters
    cost: float
    swarm: PSOResult = field(repr=False)

    def to_json(self) -> dict:
        """Parameters by name, cost and evaluations."""
        return {"blocks": self.blocks, "params": dict(zip(self.params.names(), self.params.vector().tolist())),
                "cost": self.cost, "nfev": self.swarm.nfev, "cost_per_iteration": self.swarm.history.tolist()}


def validate_friction_record(data: ExperimentData) -> None:
    """Reject force-velocity records that cannot inform a friction model."""
    if np.max(np.abs(data.y)) == 0:
        raise InputError("column v: the velocity never leaves zero, so the record shows no sliding")
    if not (np.any(data.y > 0) and np.any(data.y < 0)):
        raise InputError("column v: the velocity never reverses, so the record shows no stick-slip transition")


def identify_gms(data: ExperimentData, mass: float, blocks, rng: np.random.Generator,
                 swarm: PSOSettings | None = None, substeps: int = 10, progress=None) -> dict[int, GMSFit]:
    """PSO identification of the GMS friction for each block count in ``blocks`` (thesis 5.6.1).

    Parameters
    ----------
    data : ExperimentData
        Force ``u`` (N) and measured velocity (``y``, m/s), uniformly sampled.
    mass : float
        The mass (kg), known.
    blocks : iterable of int
        Block counts to try (1..10).
    rng : numpy.random.Generator
        Source of the swarms' randomness.
    swarm : PSOSettings, optional
        The thesis' settings by default.
    substeps : int
        Integration substeps per sample of the rollout.

    Returns
    -------
    dict
        Block count -> :class:`GMSFit`.
    """
    mass = require_positive("mass", mass, "kg")
    blocks = list(blocks)
    bad = [b for b in blocks if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not 1 <= b <= MAX_BLOCKS]
    if bad or not blocks:
        raise InputError(f"blocks must be integers in 1..{MAX_BLOCKS}, got {bad or blocks}")
    validate_friction_record(data)
    swarm = swarm or PSOSettings()
    u, v = data.u[None, :], data.y[None, :]
    fits = {}
    prebuild_swarm_costs(blocks, float(data.Ts), data.n_samples, int(substeps), swarm.particles)
    for b in blocks:
        cost = swarm_cost(b, float(data.Ts), data.n_samples, int(substeps), swarm.particles)
        objective = lambda positions, cost=cost: evaluate(cost, positions.T, mass, u, v)[0].ravel()
        lower, upper = search_bounds(b)
        result = pso(objective, lower, upper, rng, swarm)
        fits[b] = GMSFit(blocks=b, params=to_params(result.x, b), cost=result.fun, swarm=result)
        if progress:
            progress(b, result.fun)
    return fits


def chosen_block_count(fits: dict[int, GMSFit], tolerance: float = 0.05) -> int:
    """The smallest block count whose cost is within ``tolerance`` of the best one."""
    best = min(f.cost for f in fits.values())
    return min(b for b, f in fits.items() if f.cost <= (1 + tolerance) * best)
