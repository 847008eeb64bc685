"""NLP identification of GMS friction with exact derivatives (thesis 5.2-5.4, cost eq. 5.71).

Why a smoothed model
--------------------
The hybrid rollout of :func:`workbench.plants.friction.gms_mass_step` switches a block between stick
(eq. 5.3) and slip (eq. 5.4) with logical flags; its velocity is piecewise smooth in the parameters with
jumps wherever an event (break-away, re-sticking at a velocity zero crossing) moves by one integration
step. Its AD derivative sees only the smooth pieces and ignores the events, so it disagrees with finite
differences and a gradient method stalls on it. The NLP therefore works on a *smoothed* model with a
sharpness ``eps`` and continues ``eps`` towards 0, where the smoothed model *is* the hybrid one.

Smoothed GMS (this module's formulation)
----------------------------------------
The same discrete scheme as the hybrid model (semi-implicit Euler, ``h = Ts / substeps``, implicit slip
update) with every logical operation replaced by its smooth relaxation, and the slip flag ``sigma_i`` of
each block kept as a state in ``[0, 1]`` (the *memory* of the hybrid automaton). With the logistic
function ``L(z) = 1 / (1 + exp(-z))`` and ``v_eps = eps * V_EPS_SCALE``:

* not crossed (``v v+ > 0``): ``c = L(v v+ / v_eps^2 - 3)``;
* slipping over the step: ``q_i = sigma_i c``;
* block force: ``F_i+ = q_i slip_i + (1 - q_i) stick_i`` with ``stick_i = F_i + h k_i v+`` (eq. 5.3) and
  ``slip_i = (F_i + h C alpha_i sgn_eps(v+)) / (1 + h C / s(v+))`` (eq. 5.4),
  ``sgn_eps(v) = v / sqrt(v^2 + v_eps^2)``;
* break-away (``|F_i+| > alpha_i s``): ``b_i = L((|F_i+| / (alpha_i s(v+)) - 1) / eps)``;
* next flag (``slipping or breaks``): ``sigma_i+ = q_i + (1 - q_i) b_i``.

For 0/1 flags and ``eps -> 0`` every relaxation tends to the hybrid logic, so the smoothed rollout tends
to the hybrid rollout; how close it is at a given ``eps`` is measured, not assumed
(:func:`smoothing_gap`).

A memoryless switch ``F_i' = k_i v (1 - L) + (slip dynamics) L`` with ``L`` a sigmoid of
``|F_i| - alpha_i s(v)`` is *not* used: in steady sliding ``F_i`` tends to ``alpha_i s(v)``, right on the
switching surface, and when the velocity falls (``s`` rises) the memoryless block re-sticks and follows
``alpha_i s(v)`` at the stick rate ``k_i v`` instead of lagging at the slip rate ``C / s`` (eq. 5.4), so
its sharp limit is a different model, without the frictional lag of Table 2.2 (an argument from the
equations; this module does not simulate that variant).

Parameters and solver
---------------------
The NLP searches the PSO's box (:func:`identification.gms.search_bounds`,
``[C, F_S, F_C, log10 V_S, sigma_S, w_1..N, log10 k_1..N]``, ``alpha = w / sum w``), scaled to the unit
cube, so the PSO, the NLP and PSO+NLP share one parameterisation and one box. The cost eq. 5.71 is a
sum of squares, so the NLP is solved as a bounded nonlinear least-squares problem by a box-projected
Levenberg-Marquardt method fed with the exact residual Jacobian: the velocity sensitivities of the whole
record from one CasADi call (forward AD through ``mapaccum``). (scipy's ``least_squares`` ``trf`` spent
most of its time in SVDs of the tall Jacobian.) The scale of ``w`` does not change the model (a
null direction of the Jacobian); one extra residual holds ``sum w`` at its starting value.

With ``NLPSettings(solver="ipopt")`` the same cost and box go to CasADi's IPOPT (``nlpsol``), the box
as variable bounds. IPOPT is given the exact gradient ``2 J^T r`` and, as the Hessian of the Lagrangian
(there are no constraints), the Gauss-Newton matrix ``2 lambda_f J^T J``, both from the same exact
residual Jacobian; no second-order AD through the record and no quasi-Newton approximation. The
rollouts stay compiled CasADi calls; small Python callbacks pass their results to IPOPT. The
continuation, the hybrid validation and the result are the same as for Levenberg-Marquardt.

Multi-start and validation
--------------------------
Starts are the best few of a uniform sample of the box scored on the *hybrid* model in one call of
the swarm's compiled map (:attr:`NLPSettings.screening`), or uniform draws, or given points. Each start
runs every continuation stage; the end of every stage is simulated with the hybrid model, and the stage
end with the lowest hybrid cost is the start's answer; the start with the lowest hybrid cost is the
result. ``success`` requires the hybrid cost to confirm the smoothed one
(:attr:`NLPSettings.tolerance`), and for a PSO-seeded polish to lower the PSO's hybrid cost: otherwise
the message says that the hybrid simulation contradicts the fit, or that the PSO's model was kept.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from identification.gms import (THESIS_LOGS, THESIS_REGION, GMSFit, SearchRegion, _to_p, swarm_cost,
                                validate_friction_record)
from workbench.compile import compiled, evaluate
from workbench.errors import InputError, require_positive
from workbench.experiment import ExperimentData
from workbench.plants.friction import (GMSParameters, check_block_count, check_step_settings,
                                      simulate_gms_mass)
from workbench.plants.stribeck import stribeck

V_EPS_SCALE = 1e-3
"""Velocity scale (m/s) of the smoothing: ``v_eps = eps * V_EPS_SCALE``."""

DEFAULT_SCHEDULE = (0.1, 0.03, 0.01, 0.003)
"""Continuation of the sharpness ``eps`` from random starts: each stage starts from the previous stage's end."""

POLISH_SCHEDULE = (0.03, 0.01, 0.003)
"""Continuation for a PSO-seeded polish: the start is already good, so it begins sharper and ends sharper."""

SOLVERS = ("lm", "ipopt")
"""The NLP solvers of :class:`NLPSettings` (``solver``)."""

IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-10,
                 "ipopt.mu_strategy": "adaptive", "ipopt.bound_push": 1e-6, "ipopt.bound_frac": 1e-6}
"""IPOPT options of the ``"ipopt"`` solver (quiet; the objective is normalised to 1 at each stage's start, so
``tol`` is relative; the start is pushed at most ``1e-6`` of the box into the interior)."""


def _logistic(z):
    return 0.5 * (1 + ca.tanh(0.5 * z))


@lru_cache(maxsize=32)
def smooth_gms_mass_step(n_blocks: int, Ts: float, substeps: int = 10) -> ca.Function:
    """One sample of the mass (eq. 5.1) under *smoothed* GMS friction (eq. 5.2-5.4, module notes).

    Parameters
    ----------
    n_blocks : int
        Number of elementary blocks N (1..10).
    Ts : float
        Sampling interval (s); the force is held over it.
    substeps : int, default 10
        Integration steps per sample, ``h = Ts / substeps``, as in the hybrid model.

    Returns
    -------
    casadi.Function
        ``(x, u, p, eps) -> (x_next, y)``: ``x = [x, v, F_1..N, sigma_1..N]`` (``sigma_i`` the smooth
        slip flag in [0, 1]), ``p = [m, C, F_S, F_C, V_S, sigma_S, alpha_1..N, k_1..N]`` (the hybrid
        model's vector), ``eps > 0`` the sharpness; ``y = [v, F_f]`` of the input state.
    """
    n = check_block_count(n_blocks)
    Ts, substeps = check_step_settings(Ts, substeps)
    h = Ts / substeps
    x0 = ca.SX.sym("x", 2 + 2 * n)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 6 + 2 * n)
    eps = ca.SX.sym("eps")
    mass, C, F_S, F_C, V_S, sigma_S = (p[i] for i in range(6))
    alpha = [p[6 + i] for i in range(n)]
    k = [p[6 + n + i] for i in range(n)]
    v_eps2 = (eps * V_EPS_SCALE) ** 2
    pos, vel = x0[0], x0[1]
    F = [x0[2 + i] for i in range(n)]
    flag = [x0[2 + n + i] for i in range(n)]
    y = ca.vertcat(vel, sum(F[1:], F[0]))
    for _ in range(substeps):
        v_new = vel + h * (u - sum(F[1:], F[0])) / mass
        pos = pos + h * v_new
        s = stribeck(v_new, F_S, F_C, V_S, sigma_S)
        sgn = v_new / ca.sqrt(v_new ** 2 + v_eps2)
        keep = _logistic(vel * v_new / v_eps2 - 3.0)
        F_next, flag_next = [], []
        for i in range(n):
            q = flag[i] * keep
            stick = F[i] + h * k[i] * v_new
            slip = (F[i] + h * C * alpha[i] * sgn) / (1 + h * C / s)
            force = q * slip + (1 - q) * stick
            breaks = _logistic((ca.fabs(force) / (alpha[i] * s) - 1) / eps)
            F_next.append(force)
            flag_next.append(q + (1 - q) * breaks)
        F, flag, vel = F_next, flag_next, v_new
    x_next = ca.vertcat(pos, vel, *F, *flag)
    return ca.Function("smooth_gms_mass_step", [x0, u, p, eps], [x_next, y], ["x", "u", "p", "eps"],
                       ["x_next", "y"])


def _theta_to_p(n_blocks: int, logs: tuple = THESIS_LOGS):
    """The PSO's position -> GMS vector map (:func:`identification.gms.to_params` without the sorting)."""
    theta = ca.SX.sym("theta", 5 + 2 * n_blocks)
    return ca.Function("theta_to_p", [theta], [_to_p(theta, n_blocks, logs)])


@lru_cache(maxsize=32)
def smooth_sensitivity_step(n_blocks: int, Ts: float, substeps: int = 10) -> ca.Function:
    """One sample of the smoothed model with its forward sensitivities, compiled once per block count.

    Returns
    -------
    casadi.Function
        ``(x, S, u, p, eps) -> (x_next, S_next, y)``: ``S = dx/dp`` (``nx x np``) propagated by
        ``S_next = (df/dx) S + df/dp``, both Jacobians exact (CasADi AD of
        :func:`smooth_gms_mass_step`); ``y = [v, dv/dp]`` of the input state (``1 + np`` values).
    """
    step = smooth_gms_mass_step(n_blocks, Ts, substeps)
    nx, n_p = step.size1_in(0), step.size1_in(2)
    x, u, p, eps = ca.SX.sym("x", nx), ca.SX.sym("u"), ca.SX.sym("p", n_p), ca.SX.sym("eps")
    S = ca.SX.sym("S", nx, n_p)
    x_next, _ = step(x, u, p, eps)
    S_next = ca.jacobian(x_next, x) @ S + ca.jacobian(x_next, p)
    fun = ca.Function("smooth_gms_sens_step", [x, S, u, p, eps], [x_next, S_next, ca.vertcat(x[1], S[1, :].T)],
                      ["x", "S", "u", "p", "eps"], ["x_next", "S_next", "y"])
    # ~37k straight-line instructions for four blocks: -O1 runs as fast as -O2 here and compiles in half the time
    return compiled(fun, flags=("-O1",))


@lru_cache(maxsize=16)
def smooth_velocity(n_blocks: int, Ts: float, n_samples: int, substeps: int = 10,
                    sensitivities: bool = True) -> ca.Function:
    """Velocity record of the smoothed model and its exact sensitivities, one CasADi call.

    Parameters
    ----------
    n_blocks, Ts, substeps
        As in :func:`smooth_gms_mass_step`.
    n_samples : int
        Record length.
    sensitivities : bool
        Also return ``dv/dp``.

    Returns
    -------
    casadi.Function
        ``(p (6 + 2N), u (1 x n), eps) -> (v (n x 1)[, S (n x (6 + 2N))])`` with ``p`` the mass + GMS
        vector of :func:`smooth_gms_mass_step`, ``v[k]`` the velocity at ``t_k`` from rest, and
        ``S = dv/dp`` (forward sensitivities, :func:`smooth_sensitivity_step`). With sensitivities the
        one-sample step is compiled once per block count and the record is a ``mapaccum`` over it (no
        compilation per record length); without, the whole rollout is compiled per record length.
    """
    n = check_block_count(n_blocks)
    n_samples = int(n_samples)
    nx, n_p = 2 + 2 * n, 6 + 2 * n
    p = ca.MX.sym("p", n_p)
    u = ca.MX.sym("u", 1, n_samples)
    eps = ca.MX.sym("eps")
    if sensitivities:
        step = smooth_sensitivity_step(n, Ts, substeps)
        rollout = step.mapaccum("smooth_sens_rollout", n_samples, [0, 1], [0, 1])
        _, _, y = rollout(ca.DM.zeros(nx), ca.DM.zeros(nx, n_p), u, ca.repmat(p, 1, n_samples),
                          ca.repmat(eps, 1, n_samples))
        return ca.Function("smooth_velocity_sens", [p, u, eps], [y[0, :].T, y[1:, :].T])
    step = smooth_gms_mass_step(n, Ts, substeps)
    rollout = step.mapaccum("smooth_rollout", n_samples, [0], [0])
    _, y = rollout(ca.DM.zeros(nx), u, ca.repmat(p, 1, n_samples), ca.repmat(eps, 1, n_samples))
    # the plain rollout is compiled whole (one C loop, like the hybrid rollout): a few seconds of gcc per
    # record length, cached on disk, for about 5x faster line-search evaluations than calling a compiled step
    return compiled(ca.Function("smooth_velocity", [p, u, eps], [y[0, :].T]),
                    key=f"{step.serialize()}|n={n_samples}")


def _p_vector(params: GMSParameters, mass: float) -> np.ndarray:
    return np.concatenate([[mass], params.vector()])


def smooth_simulate(params: GMSParameters, mass: float, u, Ts: float, eps: float, substeps: int = 10) -> np.ndarray:
    """Velocity (m/s) of the mass under the smoothed GMS model with sharpness ``eps``, from rest."""
    u = np.asarray(u, dtype=float).ravel()
    eps = require_positive("eps", eps, "")
    fun = smooth_velocity(params.n_blocks, float(Ts), u.size, int(substeps), False)
    return evaluate(fun, _p_vector(params, mass), u[None, :], eps)[0].ravel()


def smoothing_gap(params: GMSParameters, mass: float, u, Ts: float, eps_values, substeps: int = 10) -> dict:
    """RMS difference (m/s) between the smoothed and the hybrid velocity, per sharpness ``eps``."""
    hybrid = simulate_gms_mass(params, mass, u, Ts, substeps).v
    return {float(e): float(np.sqrt(np.mean((smooth_simulate(params, mass, u, Ts, e, substeps) - hybrid) ** 2)))
            for e in eps_values}


# --------------------------------------------------------------------------------------------------
# The least-squares NLP
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NLPSettings:
    """Settings of the smoothed-GMS NLP.

    Attributes
    ----------
    schedule : tuple of float
        Sharpness ``eps`` of each continuation stage, decreasing (each > 0); every stage's end is
        simulated with the hybrid model and the best one is the start's answer.
    starts : int
        Multi-start: number of starting points (>= 1); ignored by :func:`polish_gms`, which starts
        from the PSO's result.
    screening : int
        If > 0, that many points are drawn uniformly in the box and scored on the *hybrid* model in one
        call (the swarm's compiled map, :func:`identification.gms.swarm_cost`); the ``starts`` best
        ones start the NLP. If 0, the ``starts`` points are drawn uniformly.
    max_nfev : int
        Budget per stage. ``"lm"``: residual evaluations (rollouts without sensitivities); each
        accepted step also costs one rollout with sensitivities. ``"ipopt"``: IPOPT iterations
        (``max_iter``); each costs one rollout with sensitivities and one or more without (line search).
        The defaults (3 starts x 25) were chosen on a
        ``pso-vs-nlp`` record drawn with ``--seed 1``, where they beat 5 starts x 12 on every seed for
        about 30 % more time; the study reports ``--seed 0``.
    tolerance : float
        The hybrid model confirms the smoothed fit when ``J_hybrid <= tolerance * J_smooth``
        (and, for a polish, ``J_hybrid`` is below the PSO's); otherwise the result says so.
    gauge_weight : float
        Weight (m/s) of the residual holding ``sum w`` at its starting value.
    solver : {"lm", "ipopt"}
        ``"lm"``: the box-projected Levenberg-Marquardt method (:meth:`_Problem.levenberg_marquardt`);
        ``"ipopt"``: CasADi's IPOPT on the same cost and box with the exact gradient and the
        Gauss-Newton Hessian (:meth:`_Problem.ipopt`), at most ``max_nfev`` IPOPT iterations per stage.
    ftol, xtol : float
        A stage stops when an accepted step lowers the cost by less than ``ftol`` (relative) or moves
        ``z`` (unit-box coordinates) by less than ``xtol`` (``"lm"``; IPOPT stops on its own ``tol``,
        :data:`IPOPT_OPTIONS`).
    """

    schedule: tuple = DEFAULT_SCHEDULE
    starts: int = 3
    screening: int = 500
    max_nfev: int = 25
    tolerance: float = 1.5
    gauge_weight: float = 1e-3
    ftol: float = 1e-6
    xtol: float = 1e-9
    solver: str = "lm"

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise InputError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        try:
            schedule = tuple(float(e) for e in self.schedule)
        except (TypeError, ValueError):
            raise InputError(f"schedule: expected a sequence of numbers, got {self.schedule!r}") from None
        if not schedule or not all(math.isfinite(e) and e > 0 for e in schedule):
            raise InputError(f"schedule: every sharpness eps must be a finite number > 0, got {self.schedule!r}")
        if any(b >= a for a, b in zip(schedule, schedule[1:])):
            raise InputError(f"schedule: the sharpness must decrease from stage to stage, got {schedule}")
        object.__setattr__(self, "schedule", schedule)
        for name in ("starts", "max_nfev", "screening"):
            value = getattr(self, name)
            low = 0 if name == "screening" else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
        if 0 < self.screening < self.starts:
            raise InputError(f"screening must be 0 or at least starts = {self.starts}, got {self.screening}")
        for name in ("tolerance", "gauge_weight", "ftol", "xtol"):
            require_positive(name, getattr(self, name), "")
        if self.tolerance < 1:
            raise InputError(f"tolerance must be >= 1, got {self.tolerance!r}")


@dataclass
class NLPStart:
    """One NLP run from one starting point.

    Attributes
    ----------
    theta0, theta : ndarray
        Start and answer in the PSO's coordinates (:func:`identification.gms.search_bounds`): the end of
        the continuation stage with the lowest hybrid cost.
    smooth_cost : float
        Eq. 5.71 of the smoothed model at ``theta`` and ``eps`` ((m/s)^2).
    hybrid_cost : float
        Eq. 5.71 of the *hybrid* model at ``theta``: the cost that counts.
    stage_costs, stage_hybrid_costs : list of float
        Smoothed and hybrid cost at the end of each continuation stage.
    eps : float
        Sharpness of the stage whose end has the lowest hybrid cost, the start's answer.
    nfev, njev : int
        Rollouts without and with sensitivities.
    status : list of int
        Per stage: 1 if it converged, 0 if it ran out of budget.
    """

    theta0: np.ndarray
    theta: np.ndarray
    smooth_cost: float
    hybrid_cost: float
    stage_costs: list
    stage_hybrid_costs: list
    eps: float
    nfev: int
    njev: int
    status: list


@dataclass
class NLPFit:
    """Outcome of :func:`identify_gms_nlp` or :func:`polish_gms` (an ``OptimizeResult``-like record).

    Attributes
    ----------
    blocks : int
        Number of elementary blocks.
    params : GMSParameters
        The reported model (blocks ordered by decreasing ``k``).
    x : ndarray
        Its position in the PSO's coordinates.
    cost : float
        Eq. 5.71 of the *hybrid* model at ``params`` ((m/s)^2).
    smooth_cost : float
        Eq. 5.71 of the smoothed model (last sharpness) at ``params``.
    success : bool
        The hybrid model confirms the fit (see :attr:`NLPSettings.tolerance`) and, for a polish, the
        polish lowered the hybrid cost of its PSO start.
    message : str
        What happened, in words; says so when the hybrid contradicts the smoothed fit.
    nfev, njev : int
        Rollouts without and with sensitivities, over all starts.
    screened : int
        Hybrid rollouts spent screening candidate starts.
    wall_time : float
        Seconds.
    starts : list of NLPStart
        Every start.
    start_cost : float or None
        Hybrid cost of the PSO start (polish only).
    solver : str
        The NLP solver (:attr:`NLPSettings.solver`).
    """

    blocks: int
    params: GMSParameters
    x: np.ndarray
    cost: float
    smooth_cost: float
    success: bool
    message: str
    nfev: int
    njev: int
    screened: int
    wall_time: float
    starts: list = field(repr=False)
    start_cost: float | None = None
    solver: str = "lm"
    region: SearchRegion = field(default=THESIS_REGION, repr=False)

    @property
    def converged(self) -> bool:
        """The hybrid model confirms the smoothed fit (and a polish lowered its start's cost): :attr:`success`."""
        return bool(self.success)

    def to_json(self) -> dict:
        """Parameters by name, costs, counts and the verdict."""
        return {"blocks": self.blocks, "params": dict(zip(self.params.names(), self.params.vector().tolist())),
                "cost": self.cost, "smooth_cost": self.smooth_cost, "success": self.success, "message": self.message,
                "nfev": self.nfev, "njev": self.njev, "screened": self.screened, "wall_time_s": self.wall_time,
                "start_cost": self.start_cost, "solver": self.solver, "converged": self.converged,
                "starts": [{"hybrid_cost": s.hybrid_cost, "smooth_cost": s.smooth_cost, "eps": s.eps,
                            "stage_costs": s.stage_costs, "stage_hybrid_costs": s.stage_hybrid_costs}
                           for s in self.starts]}


@lru_cache(maxsize=16)
def _theta_jacobian(n_blocks: int, logs: tuple = THESIS_LOGS) -> ca.Function:
    mapping = _theta_to_p(n_blocks, logs)
    theta = ca.SX.sym("theta", mapping.size1_in(0))
    p = mapping(theta)
    return ca.Function("theta_to_p_jac", [theta], [p, ca.jacobian(p, theta)])


class _Callback(ca.Callback):
    """A CasADi Function evaluated in Python (glue between IPOPT and the compiled rollouts), given sparsities."""

    def __init__(self, name, sparsity_in, sparsity_out, function, reverse=None):
        ca.Callback.__init__(self)
        self._in, self._out, self._function, self._reverse = sparsity_in, sparsity_out, function, reverse
        self.construct(name, {})

    def get_n_in(self):
        return len(self._in)

    def get_n_out(self):
        return len(self._out)

    def get_sparsity_in(self, i):
        return self._in[i]

    def get_sparsity_out(self, i):
        return self._out[i]

    def eval(self, arg):
        return self._function(*(np.asarray(a, dtype=float).ravel() for a in arg))

    def has_reverse(self, nadj):
        return self._reverse is not None and nadj == 1

    def get_reverse(self, nadj, name, inames, onames, opts):
        return self._reverse


class _Problem:
    """Residuals of eq. 5.71 for the smoothed model in unit-box coordinates ``z``, with exact Jacobians."""

    def __init__(self, data: ExperimentData, mass: float, n_blocks: int, substeps: int, settings: NLPSettings,
                 region: SearchRegion = THESIS_REGION):
        self.n_blocks, self.mass, self.settings, self.region = n_blocks, mass, settings, region
        self.u = data.u[None, :]
        self.v = data.y
        self.scale = 1.0 / math.sqrt(data.n_samples)
        self.lower, self.upper = region.box(n_blocks)
        self.width = self.upper - self.lower
        self.velocity = smooth_velocity(n_blocks, float(data.Ts), data.n_samples, substeps, False)
        self.sensitivity = smooth_velocity(n_blocks, float(data.Ts), data.n_samples, substeps, True)
        self.mapping = _theta_jacobian(n_blocks, tuple(region.logs))
        self.weights = slice(5, 5 + n_blocks)
        self.Ts, self.substeps = float(data.Ts), substeps
        self.nfev = self.njev = self.screened = 0
        self._solver, self._cache = None, (None, None, None)

    def hybrid_cost(self, theta) -> float:
        """Eq. 5.71 of the hybrid model (the validation of every smoothed fit)."""
        try:
            v = simulate_gms_mass(self.region.to_params(theta, self.n_blocks), self.mass, self.u.ravel(), self.Ts,
                                  self.substeps).v
        except InputError:
            return math.inf
        return float(np.mean((v - self.v) ** 2))

    def theta(self, z):
        return self.lower + np.asarray(z) * self.width

    def z(self, theta):
        return np.clip((np.asarray(theta, dtype=float) - self.lower) / self.width, 0.0, 1.0)

    def p(self, theta):
        gms, jac = evaluate(self.mapping, theta)
        return np.concatenate([[self.mass], gms.ravel()]), jac

    def residuals(self, z, eps, gauge):
        self.nfev += 1
        theta = self.theta(z)
        v = evaluate(self.velocity, self.p(theta)[0], self.u, eps)[0].ravel()
        r = (v - self.v) * self.scale
        return np.append(np.where(np.isfinite(r), r, 1e3), self.settings.gauge_weight * (theta[self.weights].sum() - gauge))

    def linearisation(self, z, eps, gauge):
        """Residuals and their exact Jacobian ``dr/dz`` from one rollout with forward sensitivities."""
        self.njev += 1
        theta = self.theta(z)
        p, dp_dtheta = self.p(theta)
        v, S = evaluate(self.sensitivity, p, self.u, eps)
        r = (v.ravel() - self.v) * self.scale
        gauge_residual = self.settings.gauge_weight * (theta[self.weights].sum() - gauge)
        r = np.append(np.where(np.isfinite(r), r, 1e3), gauge_residual)
        J = (S[:, 1:] @ dp_dtheta) * self.width * self.scale
        gauge_row = np.zeros(theta.size)
        gauge_row[self.weights] = self.settings.gauge_weight * self.width[self.weights]
        return r, np.vstack([np.where(np.isfinite(J), J, 0.0), gauge_row])

    def jacobian(self, z, eps, gauge):
        return self.linearisation(z, eps, gauge)[1]

    def smooth_cost(self, theta, eps):
        v = evaluate(self.velocity, self.p(theta)[0], self.u, eps)[0].ravel()
        return float(np.mean((v - self.v) ** 2))

    def levenberg_marquardt(self, z, eps, gauge) -> tuple[np.ndarray, int]:
        """Box-projected Levenberg-Marquardt on the unit cube; returns ``z`` and 1 (converged) or 0 (budget).

        The normal equations are formed once per Jacobian (``13 x 13`` for four blocks), with Marquardt's
        scaling ``lambda diag(J^T J)``; a step is accepted when it lowers the cost.
        """
        r = self.residuals(z, eps, gauge)
        cost, damping = float(r @ r), 1e-3
        budget = self.settings.max_nfev - 1
        while budget > 0:
            J = self.jacobian(z, eps, gauge)
            H, g = J.T @ J, J.T @ r
            diagonal = np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300))
            accepted = False
            while budget > 0 and not accepted:
                try:
                    step = -np.linalg.solve(H + damping * np.diag(diagonal), g)
                except np.linalg.LinAlgError:
                    damping *= 10
                    continue
                z_new = np.clip(z + step, 0.0, 1.0)
                r_new = self.residuals(z_new, eps, gauge)
                budget -= 1
                cost_new = float(r_new @ r_new)
                if cost_new < cost:
                    decrease, move = (cost - cost_new) / cost, float(np.max(np.abs(z_new - z)))
                    z, r, cost, accepted = z_new, r_new, cost_new, True
                    damping = max(damping / 3, 1e-9)
                    if decrease < self.settings.ftol or move < self.settings.xtol:
                        return z, 1
                else:
                    damping *= 4
                    if damping > 1e10:
                        return z, 1
        return z, 0

    def ipopt(self, z, eps, gauge) -> tuple[np.ndarray, int]:
        """CasADi's IPOPT on the unit cube; returns ``z`` and 1 (IPOPT reports success) or 0 (budget, failure).

        The same cost as :meth:`levenberg_marquardt`, ``f(z) = r(z)^T r(z)`` (eq. 5.71 and the gauge),
        divided by its value at the stage's start, with the box as variable bounds. IPOPT gets the exact
        gradient ``2 J^T r`` and, as the Hessian of the Lagrangian (no constraints), the Gauss-Newton
        matrix ``2 lambda_f J^T J``, both from the exact residual Jacobian ``J`` of one sensitivity
        rollout (:meth:`linearisation`, cached so that the gradient and the Hessian at one iterate share
        it). At most ``max_nfev`` iterations.
        """
        r0 = self.residuals(z, eps, gauge)
        self._cache = (self._key(z, eps, gauge), r0, None)
        solver = self._ipopt_solver()
        solution = solver(x0=z, lbx=0.0, ubx=1.0, p=[eps, gauge, 1.0 / max(float(r0 @ r0), 1e-300)])
        z_new = np.clip(np.asarray(solution["x"], dtype=float).ravel(), 0.0, 1.0)
        return z_new, int(bool(solver.stats()["success"]))

    @staticmethod
    def _key(z, eps, gauge):
        return np.asarray(z, dtype=float).tobytes(), float(eps), float(gauge)

    def _evaluated(self, z, par, jacobian: bool):
        """``(r, J)`` at ``z`` for ``par = [eps, gauge, scale]``, reusing the last evaluation at the same point."""
        z, (eps, gauge, _) = np.asarray(z, dtype=float).ravel(), np.asarray(par, dtype=float).ravel()
        key = self._key(z, eps, gauge)
        cached_key, r, J = self._cache
        if cached_key != key or (jacobian and J is None):
            r, J = self.linearisation(z, eps, gauge) if jacobian else (self.residuals(z, eps, gauge), None)
            self._cache = (key, r, J)
        return r, J

    def _ipopt_solver(self) -> ca.Function:
        """``nlpsol("ipopt")`` over ``z`` with parameters ``[eps, gauge, scale]``, built once per problem."""
        if self._solver is not None:
            return self._solver
        n = self.lower.size
        X, P, one, empty = ca.Sparsity.dense(n, 1), ca.Sparsity.dense(3, 1), ca.Sparsity.dense(1, 1), ca.Sparsity(0, 0)

        def objective(z, par):
            r, _ = self._evaluated(z, par, False)
            return [float(r @ r) * float(par[2])]

        def gradient(z, par):
            r, J = self._evaluated(z, par, True)
            return [float(r @ r) * float(par[2]), 2.0 * float(par[2]) * (J.T @ r)]

        def hessian(z, par, lam_f, lam_g):
            _, J = self._evaluated(z, par, True)
            return [ca.triu(ca.DM(2.0 * float(par[2]) * lam_f[0] * (J.T @ J)))]

        def reverse(z, par, f, seed):
            # only the z part is used (calc_lam_p is off); the cost is not differentiated in eps
            return [seed[0] * gradient(z, par)[1], np.full(3, np.nan)]

        grad_f = _Callback("gms_nlp_grad_f", [X, P], [one, X], gradient)
        hess_lag = _Callback("gms_nlp_gauss_newton", [X, P, one, empty], [ca.Sparsity.upper(n)], hessian)
        adjoint = _Callback("gms_nlp_adj_f", [X, P, one, one], [X, P], reverse)
        f = _Callback("gms_nlp_f", [X, P], [one], objective, adjoint)
        z, par = ca.MX.sym("z", n), ca.MX.sym("par", 3)
        options = dict(IPOPT_OPTIONS, grad_f=grad_f, hess_lag=hess_lag, calc_lam_p=False)
        options["ipopt.max_iter"] = self.settings.max_nfev
        self._callbacks = (grad_f, hess_lag, adjoint, f)  # CasADi does not own Python callbacks: keep them alive
        self._solver = ca.nlpsol("gms_nlp_ipopt", "ipopt", {"x": z, "p": par, "f": f(z, par)}, options)
        return self._solver

    def run(self, theta0) -> NLPStart:
        nfev0, njev0 = self.nfev, self.njev
        z = self.z(theta0)
        gauge = float(self.theta(z)[self.weights].sum())
        stage_costs, stage_hybrid, status, ends = [], [], [], []
        descend = self.ipopt if self.settings.solver == "ipopt" else self.levenberg_marquardt
        for eps in self.settings.schedule:
            z, code = descend(z, eps, gauge)
            status.append(code)
            stage_costs.append(self.smooth_cost(self.theta(z), eps))
            stage_hybrid.append(self.hybrid_cost(self.theta(z)))
            ends.append(self.theta(z))
        # every stage's end is scored on the hybrid model; the best one is this start's answer
        best = int(np.argmin(stage_hybrid))
        eps_best = self.settings.schedule[best]
        return NLPStart(theta0=np.asarray(theta0, dtype=float), theta=ends[best], smooth_cost=stage_costs[best],
                        hybrid_cost=stage_hybrid[best], stage_costs=stage_costs, stage_hybrid_costs=stage_hybrid,
                        eps=eps_best, nfev=self.nfev - nfev0, njev=self.njev - njev0, status=status)


def _check_problem(data, mass, n_blocks, substeps, settings):
    if not isinstance(data, ExperimentData):
        raise InputError(f"data: expected ExperimentData, got {type(data).__name__}")
    mass = require_positive("mass", mass, "kg")
    n_blocks = check_block_count(n_blocks)
    check_step_settings(data.Ts, substeps)
    validate_friction_record(data)
    if not isinstance(settings, NLPSettings):
        raise InputError(f"settings: expected NLPSettings, got {type(settings).__name__}")
    return mass, n_blocks, settings


def _verdict(best: NLPStart, settings: NLPSettings, start_cost: float | None) -> tuple[bool, str]:
    eps = best.eps
    confirmed = best.hybrid_cost <= settings.tolerance * best.smooth_cost
    text = (f"smoothed fit (eps = {eps:g}) J = {best.smooth_cost:.4e}, hybrid model J = {best.hybrid_cost:.4e} "
            f"(ratio {best.hybrid_cost / best.smooth_cost:.3g})")
    if not confirmed:
        text += (f": the hybrid simulation contradicts the smoothed fit (ratio above {settings.tolerance:g}); "
                 "not a success")
    if start_cost is None:
        return confirmed, text + ("; the hybrid model confirms it" if confirmed else "")
    improved = best.hybrid_cost < start_cost
    text += (f"; PSO start J = {start_cost:.4e} on the hybrid model, "
             + ("lowered by the polish" if improved else "NOT lowered by the polish (the PSO result is kept)"))
    return confirmed and improved, text


def _fit(problem: _Problem, runs: list, started: float, settings, start_cost=None, start_theta=None) -> NLPFit:
    best = min(runs, key=lambda r: r.hybrid_cost)
    success, message = _verdict(best, settings, start_cost)
    theta = best.theta
    cost, smooth = best.hybrid_cost, best.smooth_cost
    if start_cost is not None and not best.hybrid_cost < start_cost:
        theta, cost, smooth = np.asarray(start_theta, dtype=float), start_cost, problem.smooth_cost(
            np.asarray(start_theta, dtype=float), best.eps)
    return NLPFit(blocks=problem.n_blocks, params=problem.region.to_params(theta, problem.n_blocks), x=theta, cost=cost,
                  smooth_cost=smooth, success=success, message=message, nfev=problem.nfev, njev=problem.njev,
                  screened=problem.screened, wall_time=time.perf_counter() - started, starts=runs,
                  start_cost=start_cost, solver=settings.solver, region=problem.region)


def identify_gms_nlp(data: ExperimentData, mass: float, n_blocks: int, rng: np.random.Generator,
                     settings: NLPSettings | None = None, substeps: int = 10, initial=None, progress=None,
                     region: SearchRegion | None = None) -> NLPFit:
    """Multi-start NLP identification of GMS friction (eq. 5.71 for the smoothed model, module notes).

    Parameters
    ----------
    data : ExperimentData
        Force ``u`` (N) and measured velocity ``y`` (m/s), uniformly sampled.
    mass : float
        The mass (kg), known.
    n_blocks : int
        Number of elementary blocks (1..10).
    rng : numpy.random.Generator
        Draws the starting points (uniform in :func:`identification.gms.search_bounds`).
    settings : NLPSettings, optional
        Continuation schedule, number of starts, budget.
    substeps : int
        Integration substeps per sample (as the hybrid model).
    initial : array_like, optional
        Starting points ``(k, 5 + 2N)`` in the PSO's coordinates (e.g. :func:`theta_of` of a guess),
        used instead of ``settings.starts`` random ones.
    progress : callable, optional
        ``progress(start_index, NLPStart)`` after each start.
    region : SearchRegion, optional
        The box and coordinates (the thesis' by default, :data:`identification.gms.THESIS_REGION`);
        the NLP works in its unit cube.

    Returns
    -------
    NLPFit
        The start with the lowest *hybrid* cost; ``success`` only if the hybrid model confirms it.
    """
    mass, n_blocks, settings = _check_problem(data, mass, n_blocks, substeps, settings or NLPSettings())
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng: expected a numpy.random.Generator (seed it from --seed)")
    region = THESIS_REGION if region is None else region
    if not isinstance(region, SearchRegion):
        raise InputError(f"region: expected a SearchRegion, got {type(region).__name__}")
    started = time.perf_counter()
    problem = _Problem(data, mass, n_blocks, int(substeps), settings, region)
    if initial is None and settings.screening:
        candidates = problem.lower + rng.random((settings.screening, problem.lower.size)) * problem.width
        cost = swarm_cost(n_blocks, float(data.Ts), data.n_samples, int(substeps), settings.screening,
                          logs=tuple(region.logs))
        scores = evaluate(cost, candidates.T, mass, data.u[None, :], data.y[None, :])[0].ravel()
        problem.screened = settings.screening
        starts = candidates[np.argsort(np.where(np.isfinite(scores), scores, np.inf))[:settings.starts]]
    elif initial is None:
        starts = problem.lower + rng.random((settings.starts, problem.lower.size)) * problem.width
    else:
        starts = np.atleast_2d(np.asarray(initial, dtype=float))
        if starts.shape[1] != problem.lower.size or not np.all(np.isfinite(starts)):
            raise InputError(f"initial: expected finite starting points of {problem.lower.size} values each, "
                             f"got shape {starts.shape}")
    runs = []
    for i, theta0 in enumerate(starts):
        runs.append(problem.run(theta0))
        if progress:
            progress(i, runs[-1])
    return _fit(problem, runs, started, settings)


def polish_gms(data: ExperimentData, mass: float, start: GMSFit, settings: NLPSettings | None = None,
               substeps: int = 10) -> NLPFit:
    """PSO-seeded NLP: the swarm's best position handed to the smoothed least-squares NLP.

    Parameters
    ----------
    data, mass, substeps
        As in :func:`identify_gms_nlp`.
    settings : NLPSettings, optional
        Schedule :data:`POLISH_SCHEDULE` by default; ``starts`` and ``screening`` are not used.
    start : GMSFit
        A PSO result (:func:`identification.gms.identify_gms`).

    Returns
    -------
    NLPFit
        The polished model if it lowers the PSO's cost on the *hybrid* model; otherwise the PSO's
        model, with ``success = False`` and a message saying that the polish did not help.
    """
    if not isinstance(start, GMSFit):
        raise InputError(f"start: expected a GMSFit (a PSO result), got {type(start).__name__}")
    settings = settings or NLPSettings(schedule=POLISH_SCHEDULE)
    mass, n_blocks, settings = _check_problem(data, mass, start.blocks, substeps, settings)
    started = time.perf_counter()
    problem = _Problem(data, mass, n_blocks, int(substeps), settings, start.region)
    theta0 = np.asarray(start.x, dtype=float)
    start_cost = problem.hybrid_cost(theta0)
    return _fit(problem, [problem.run(theta0)], started, settings, start_cost=start_cost, start_theta=theta0)


def theta_of(params: GMSParameters) -> np.ndarray:
    """The PSO/NLP coordinates ``[C, F_S, F_C, log10 V_S, sigma_S, alpha_1..N, log10 k_1..N]`` of a model
    (the thesis' box, :meth:`identification.gms.SearchRegion.theta_of` of :data:`THESIS_REGION`)."""
    return THESIS_REGION.theta_of(params)
