"""Identifiability of the GMS parameters from one experiment: sensitivities, Fisher information, Cramer-Rao bounds.

For the output-error model ``v_meas = v(theta) + e``, ``e`` white with standard deviation ``sigma``
(the setting of eq. 5.71), the Fisher information is ``F = S^T S / sigma^2`` with ``S = dv/dtheta``
(samples x parameters), and any unbiased estimator has ``cov >= F^-1`` (Cramer-Rao). The GMS model
carries the constraint ``sum alpha_i = 1`` (eq. 5.4), so the bound is the constrained one,
``U (U^T F U)^-1 U^T`` with ``U`` a basis of the directions that keep ``sum alpha_i`` fixed.

Sensitivities. The hybrid rollout's AD derivative ignores that events (break-away, re-sticking) move
with the parameters, and its finite differences jump with the integration step, so neither is the
sensitivity of the physical model. ``S`` is taken from the smoothed model of
:mod:`identification.gms_nlp` at a sharpness (:data:`FISHER_EPS`) where its velocity stays within a
fraction of the noise of the hybrid one (reported beside every bound as ``smoothing_gap``), by forward
AD through the whole record; a test checks it against central differences of the same smoothed model.

Everything is computed in relative coordinates (``d theta_j / theta_j``), so the condition number and
the rank do not depend on units; the bounds are reported both absolute and relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from identification.gms_nlp import smooth_simulate, smooth_velocity
from workbench.compile import evaluate
from workbench.errors import InputError, require_positive
from workbench.plants.friction import GMSParameters, simulate_gms_mass

FISHER_EPS = 0.01
"""Default sharpness of the smoothed model for :func:`sensitivities`."""

EPS_CANDIDATES = (0.03, 0.01, 0.003, 0.001)
"""Sharpnesses tried by :func:`identifiability`, largest (smoothest sensitivities) first."""

GAP_FRACTION = 0.5
""":func:`identifiability` takes the largest candidate whose RMS gap to the hybrid velocity is at most this
fraction of the noise standard deviation."""

IDENTIFIABLE_EIGENVALUE = 1.0
"""A direction of the relative Fisher matrix counts as identifiable when its eigenvalue exceeds this: its
Cramer-Rao bound is then below a 100 % change of the parameters along it."""

UNIDENTIFIABLE_SHARE = 0.05
"""A parameter whose component along an unidentifiable direction exceeds this gets an infinite bound."""


def sensitivities(params: GMSParameters, mass: float, u, Ts: float, eps: float = FISHER_EPS,
                  substeps: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and its exact sensitivities to the GMS parameters, smoothed model (module notes).

    Parameters
    ----------
    params : GMSParameters
        Where to linearise.
    mass : float
        The mass (kg), known (not a parameter of the bound).
    u : array_like, shape (T,)
        Force record (N).
    Ts : float
        Sampling interval (s).
    eps : float
        Sharpness of the smoothed model.
    substeps : int
        Integration substeps per sample.

    Returns
    -------
    v : ndarray, shape (T,)
        Velocity of the smoothed model (m/s).
    S : ndarray, shape (T, 5 + 2N)
        ``dv/dtheta`` in the order of :meth:`GMSParameters.names`.
    """
    if not isinstance(params, GMSParameters):
        raise InputError(f"params: expected GMSParameters, got {type(params).__name__}")
    mass = require_positive("mass", mass, "kg")
    u = np.asarray(u, dtype=float).ravel()
    fun = smooth_velocity(params.n_blocks, float(Ts), u.size, int(substeps), True)
    v, S = evaluate(fun, np.concatenate([[mass], params.vector()]), u[None, :], require_positive("eps", eps, ""))
    S = np.where(np.isfinite(S), S, np.nan)
    return v.ravel(), S[:, 1:]


@dataclass
class Identifiability:
    """Fisher information and Cramer-Rao bounds of one experiment at one parameter set.

    Attributes
    ----------
    names : tuple of str
        Parameter names (:meth:`GMSParameters.names`).
    values : ndarray
        The parameters where the bound is taken.
    std : ndarray
        Cramer-Rao standard deviations (units of the parameters) over the identifiable directions;
        ``inf`` for a parameter with a share above :data:`UNIDENTIFIABLE_SHARE` in an unidentifiable
        one.
    relative_std : ndarray
        ``std / |value|``.
    condition : float
        Condition number of the relative Fisher matrix on the constraint's tangent space (``inf`` if
        singular).
    rank : int
        Its identifiable directions (eigenvalue > :data:`IDENTIFIABLE_EIGENVALUE`), out of ``dimension``.
    dimension : int
        Number of free directions (``5 + 2N - 1``: ``sum alpha_i = 1`` removes one).
    noise_std : float
        ``sigma`` used (m/s).
    eps : float
        Sharpness of the smoothed model used for ``S``.
    smoothing_gap : float
        RMS difference between the smoothed and the hybrid velocity at ``values`` (m/s).
    valid : bool
        ``smoothing_gap <= GAP_FRACTION * noise_std``: the smoothed model used for ``S`` matches the
        hybrid one to within the noise, so the bound describes the hybrid model.
    stick_fraction : float
        Fraction of samples at which every block sticks (hybrid model).
    """

    names: tuple
    values: np.ndarray
    std: np.ndarray
    relative_std: np.ndarray
    condition: float
    rank: int
    dimension: int
    noise_std: float
    eps: float
    smoothing_gap: float
    valid: bool
    stick_fraction: float
    eigenvalues: np.ndarray = field(repr=False, default=None)

    def to_json(self) -> dict:
        """Bounds by parameter name; infinities as None."""
        finite = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
        return {"crb_std": {n: finite(s) for n, s in zip(self.names, self.std)},
                "crb_relative_std": {n: finite(s) for n, s in zip(self.names, self.relative_std)},
                "condition": finite(self.condition), "rank": self.rank, "dimension": self.dimension,
                "noise_std": self.noise_std, "eps": self.eps, "smoothing_gap": self.smoothing_gap,
                "valid": self.valid, "stick_fraction": self.stick_fraction}


def cramer_rao(S: np.ndarray, values, noise_std: float, n_blocks: int) -> tuple[np.ndarray, float, int, np.ndarray]:
    """Constrained Cramer-Rao standard deviations from sensitivities ``S`` (samples x (5 + 2N)).

    Returns
    -------
    std : ndarray
        Absolute bounds (``inf`` along unidentifiable directions).
    condition : float
        Condition number of the relative Fisher matrix on the tangent space of ``sum alpha = 1``
        (``inf`` if singular).
    rank : int
        Number of its identifiable directions (eigenvalue above :data:`IDENTIFIABLE_EIGENVALUE`).
    eigenvalues : ndarray
        Its eigenvalues, ascending.
    """
    values = np.asarray(values, dtype=float)
    noise_std = require_positive("noise_std", noise_std, "m/s")
    scaled = S * values[None, :]  # d v / d(relative change)
    fisher = scaled.T @ scaled / noise_std ** 2
    constraint = np.zeros(values.size)
    constraint[5:5 + n_blocks] = values[5:5 + n_blocks]  # d(sum alpha) in relative coordinates
    _, _, vt = np.linalg.svd(constraint[None, :])
    basis = vt[1:].T  # orthonormal basis of the tangent space
    reduced = basis.T @ fisher @ basis
    eigenvalues, vectors = np.linalg.eigh(reduced)
    keep = eigenvalues > IDENTIFIABLE_EIGENVALUE
    rank = int(keep.sum())
    directions = basis @ vectors  # parameter-space eigenvectors
    variance = (directions[:, keep] ** 2) @ (1.0 / eigenvalues[keep])
    unidentifiable = np.any(np.abs(directions[:, ~keep]) > UNIDENTIFIABLE_SHARE, axis=1)
    relative = np.where(unidentifiable, np.inf, np.sqrt(variance))
    condition = float(eigenvalues[-1] / eigenvalues[0]) if eigenvalues[0] > 0 else math.inf
    return relative * np.abs(values), condition, rank, eigenvalues


def identifiability(params: GMSParameters, mass: float, u, Ts: float, noise_std: float, eps: float | None = None,
                    substeps: int = 10) -> Identifiability:
    """Cramer-Rao bounds of every GMS parameter for the force record ``u`` (module notes).

    Parameters
    ----------
    params : GMSParameters
        Where to evaluate (the truth in a study, the estimate in ``workbench identify gms``).
    mass, u, Ts, eps, substeps
        As in :func:`sensitivities`.
    noise_std : float
        Velocity noise standard deviation (m/s).
    eps : float, optional
        Sharpness of the smoothed model; by default the largest of :data:`EPS_CANDIDATES` whose
        velocity is within ``GAP_FRACTION * noise_std`` (RMS) of the hybrid one, else the smallest
        (``valid`` is then False: the bound is that of a model the hybrid one does not match).

    Returns
    -------
    Identifiability
    """
    noise_std = require_positive("noise_std", noise_std, "m/s")
    hybrid = simulate_gms_mass(params, mass, u, Ts, substeps)
    if eps is None:
        for eps in EPS_CANDIDATES:
            v_smooth = smooth_simulate(params, mass, u, Ts, eps, substeps)
            if np.sqrt(np.mean((v_smooth - hybrid.v) ** 2)) <= GAP_FRACTION * noise_std:
                break
    v, S = sensitivities(params, mass, u, Ts, eps, substeps)
    values = params.vector()
    if not np.all(np.isfinite(S)):
        raise InputError("sensitivities: the smoothed model's sensitivities are not finite at these parameters")
    if not np.all(np.isfinite(S * values[None, :])) or not np.isfinite(np.sum((S * values[None, :]) ** 2)):
        raise InputError("sensitivities: the smoothed model's sensitivities overflow at these parameters")
    std, condition, rank, eigenvalues = cramer_rao(S, values, noise_std, params.n_blocks)
    gap = float(np.sqrt(np.mean((v - hybrid.v) ** 2)))
    return Identifiability(names=params.names(), values=values, std=std, relative_std=std / np.abs(values),
                           condition=condition, rank=rank, dimension=values.size - 1, noise_std=float(noise_std),
                           eps=float(eps), smoothing_gap=gap, valid=gap <= GAP_FRACTION * noise_std,
                           stick_fraction=float(np.mean(~hybrid.slipping.any(axis=0))), eigenvalues=eigenvalues)


def stick_slip_force(rng: np.random.Generator, duration: float, Ts: float, amplitude: float, push_time: float,
                     rest_time: float, rest_force: float = 0.1) -> np.ndarray:
    """A force that alternates pushes and rests, so the mass breaks away and sticks again (N).

    Each cycle is a push of ``push_time`` s at ``+-amplitude * U(0.7, 1)`` N (random sign), then a rest
    of ``rest_time`` s at ``U(-rest_force, rest_force)`` N: below the Coulomb level, so the mass
    decelerates and sticks. ``amplitude`` sets the velocities reached, ``rest_time`` how long the mass
    sticks.
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError("rng: expected a numpy.random.Generator")
    for name, value in (("duration", duration), ("Ts", Ts), ("amplitude", amplitude), ("push_time", push_time)):
        require_positive(name, value, "")
    if not (math.isfinite(rest_time) and rest_time >= 0):
        raise InputError(f"rest_time must be a finite number >= 0 s, got {rest_time!r}")
    n = int(round(duration / Ts))
    push, rest = max(1, int(round(push_time / Ts))), int(round(rest_time / Ts))
    cycles = -(-n // (push + rest))
    signs = rng.choice([-1.0, 1.0], cycles)
    pushes = signs * amplitude * rng.uniform(0.7, 1.0, cycles)
    rests = rng.uniform(-rest_force, rest_force, cycles)
    cycle = np.concatenate([np.repeat(pushes[:, None], push, axis=1), np.repeat(rests[:, None], rest, axis=1)], axis=1)
    return cycle.ravel()[:n]


def input_sweep(params: GMSParameters, mass: float, rng: np.random.Generator, amplitudes, rest_times, duration: float,
                Ts: float, noise_std: float, push_time: float = 0.05, eps: float | None = None,
                substeps: int = 10) -> list[dict]:
    """Cramer-Rao bounds for a grid of force amplitudes and rest times (:func:`stick_slip_force`).

    Returns
    -------
    list of dict
        One row per (amplitude, rest time): the stick fraction, rank, condition and the relative
        bound of every parameter.
    """
    rows = []
    for amplitude in amplitudes:
        for rest in rest_times:
            u = stick_slip_force(rng, duration, Ts, amplitude, push_time, rest)
            result = identifiability(params, mass, u, Ts, noise_std, eps, substeps)
            rows.append({"amplitude": float(amplitude), "rest_time": float(rest),
                         "stick_fraction": result.stick_fraction, "rank": result.rank,
                         "condition": result.condition, "smoothing_gap": result.smoothing_gap,
                         "eps": result.eps, "valid": result.valid,
                         "relative_std": dict(zip(result.names, result.relative_std.tolist()))})
    return rows


def sensitivity_comparison(params: GMSParameters, mass: float, u, Ts: float, eps: float = FISHER_EPS,
                           relative_steps=(1e-2, 1e-3, 1e-4), substeps: int = 10) -> dict:
    """How the hybrid rollout's own derivatives compare with its finite differences, and the smoothed ones.

    Three estimates of ``dv/dtheta`` per parameter: the AD derivative of the *hybrid* rollout (CasADi
    forward AD through :func:`workbench.plants.friction.gms_mass_rollout`'s step, which differentiates
    the smooth pieces and treats the stick/slip flags as constants), the smoothed model's AD derivative
    (:func:`sensitivities`), and central differences of the hybrid rollout with each relative step.

    Returns
    -------
    dict
        ``{"names", "relative_steps", "hybrid_ad_vs_fd": {name: [..per step..]},
        "smoothed_vs_fd": {...}, "fd_vs_fd": {...}}``: relative differences
        ``||a - FD|| / ||FD||``; ``fd_vs_fd`` compares each step's differences with the next smaller
        step's, which would be small if the hybrid velocity were differentiable at that scale.
    """
    import casadi as ca

    from workbench.plants.friction import gms_mass_rollout, gms_mass_step
    from workbench.simulation import discrete_rollout

    u = np.asarray(u, dtype=float).ravel()
    n = params.n_blocks
    p0 = np.concatenate([[mass], params.vector()])
    x0 = np.zeros(2 + 2 * n)
    rollout = gms_mass_rollout(n, float(Ts), u.size, int(substeps))
    velocity = lambda p: evaluate(rollout, x0, u[None, :], p)[1][0]  # noqa: E731
    step = gms_mass_step(n, float(Ts), int(substeps))
    p_sym = ca.MX.sym("p", p0.size)
    _, y = discrete_rollout(step, u.size, "hybrid_ad")(ca.DM(x0), ca.DM(u[None, :]), p_sym)
    hybrid_ad = np.array(ca.Function("hybrid_ad", [p_sym], [ca.jacobian(y[0, :].T, p_sym)])(p0))[:, 1:]
    _, smoothed = sensitivities(params, mass, u, Ts, eps, substeps)
    names = params.names()
    fd = []
    for rel in relative_steps:
        columns = []
        for j in range(1, p0.size):
            h = rel * abs(p0[j])
            plus, minus = p0.copy(), p0.copy()
            plus[j] += h
            minus[j] -= h
            columns.append((velocity(plus) - velocity(minus)) / (2 * h))
        fd.append(np.column_stack(columns))
    gap = lambda a, b: (np.linalg.norm(a - b, axis=0) / np.maximum(np.linalg.norm(b, axis=0), 1e-300)).tolist()  # noqa: E731
    per_step = lambda a: {name: [gap(a, f)[j] for f in fd] for j, name in enumerate(names)}  # noqa: E731
    fd_fd = {name: [gap(fd[k + 1], fd[k])[j] for k in range(len(fd) - 1)] for j, name in enumerate(names)}
    return {"names": list(names), "relative_steps": [float(r) for r in relative_steps], "eps": float(eps),
            "hybrid_ad_vs_fd": per_step(hybrid_ad), "smoothed_vs_fd": per_step(smoothed), "fd_vs_fd": fd_fd}


# --------------------------------------------------------------------------------------------------
# The whole identification of a record, with its verdict (``workbench identify gms``)
# --------------------------------------------------------------------------------------------------

NOISE_TOLERANCE = 1.2
"""The fit is *at the noise level* when the RMS simulation residual is at most this times the noise level
estimated from the record (:func:`identification.gms.velocity_noise_std`)."""

SECONDS_PER_BLOCK_SUBSTEP = 3e-9
"""Measured wall time of the swarm per particle, sample, substep and block on the lead's two-core
machine (0.53 s for 2550 particles x 2000 samples x 10 substeps x 4 blocks), rounded up: the basis
of :func:`estimated_seconds`."""

NLP_FACTOR = 8.0
"""The NLP's work (500 screened starts, 3 starts x 4 continuation stages with sensitivities) in swarm units."""

MODEL_HINT = "more blocks (--blocks), a wider search (--bounds) or another friction model (a viscous term, LuGre)"


@dataclass
class GMSIdentification:
    """A GMS identification of one record with its verdict (the result of :func:`identify_gms_record`).

    Attributes
    ----------
    method, solver : str
        ``"pso"``, ``"nlp"`` or ``"pso+nlp"``; the NLP solver (None for ``"pso"``).
    fits : dict
        Block count -> fit (:class:`identification.gms.GMSFit` or
        :class:`identification.gms_nlp.NLPFit`).
    chosen : int
        The reported block count: the smallest validated one, else the smallest within 5 % of the
        best cost (:func:`identification.gms.chosen_block_count`).
    region : SearchRegion
        Where the search looked.
    verdicts, diagnostics : dict
        Block count -> :class:`identification.verdict.Verdict` and its numbers (noise level, RMS
        residual, fit, residual tests, parameters at an edge).
    identifiability : Identifiability or None
        Cramer-Rao bounds of the chosen fit (None if not computed).
    crb_valid : bool
        The bounds hold: the residuals of the chosen fit are white and independent of the input (the
        white-noise output-error model they assume is not contradicted) and the smoothed model used
        for the sensitivities matches the hybrid one. Otherwise they are reported as not valid.
    """

    method: str
    solver: str | None
    fits: dict
    chosen: int
    region: object
    verdicts: dict
    diagnostics: dict
    identifiability: Identifiability | None = None
    crb_valid: bool = False
    wall_time: float = 0.0
    staged: object = None

    @property
    def fit(self):
        return self.fits[self.chosen]

    @property
    def verdict(self):
        return self.verdicts[self.chosen]

    def to_json(self) -> dict:
        """The estimate, the verdict (``converged``, ``validated``, ``success``, ``warnings``), the bounds."""
        fit = self.fit
        bounds = self.identifiability.to_json() if self.identifiability is not None else None
        if bounds is not None:
            bounds["valid_for_this_fit"] = self.crb_valid
        payload = {"method": self.method, "solver": self.solver, "chosen_blocks": self.chosen,
                   "params": dict(zip(fit.params.names(), fit.params.vector().tolist())), "cost": fit.cost,
                   **self.verdict.to_json(), "message": getattr(fit, "message", "particle swarm"),
                   "diagnostics": self.diagnostics[self.chosen],
                   "crb_std": bounds["crb_std"] if bounds is not None and self.crb_valid else None,
                   "crb_std_valid": bool(self.crb_valid), "identifiability": bounds,
                   "search_region": self.region.to_json(),
                   "cost_per_block_count": {str(b): f.cost for b, f in self.fits.items()},
                   "fits": {str(b): {**f.to_json(), **self.verdicts[b].to_json(), "diagnostics": self.diagnostics[b]}
                            for b, f in self.fits.items()},
                   "wall_time_s": self.wall_time,
                   "staged_levels": self.staged.to_json() if self.staged is not None else None}
        return payload


DETERMINED_RELATIVE_STD = 0.025
"""The friction levels count as determined by the record when the Cramer-Rao relative std of ``F_C`` and
``F_S`` is at most this (``+-2 sigma`` within 5 %)."""


def gms_verdict(params: GMSParameters, theta, region, mass: float, data, converged: bool, substeps: int = 10,
                alpha: float = 0.01, noise_tolerance: float = NOISE_TOLERANCE, bounds=None):
    """Validation of a GMS fit on its record: residual tests, noise level, search-region edges.

    Checks (each failed one is a warning saying what it suggests):

    * the simulation residual ``e = v - v_model`` (hybrid model from rest) is white and independent
      of the force at ``alpha`` (:func:`identification.verdict.residual_checks`);
    * the fit is at the noise level: ``rms(e) <= noise_tolerance * sigma_v`` with ``sigma_v`` the
      noise level estimated from the record (:func:`identification.gms.velocity_noise_std`; the check
      is skipped, with a warning, when that estimate is 0);
    * no parameter sits within :data:`identification.gms.EDGE_FRACTION` of its search range's edge
      (the block weights excepted): otherwise the region is suggested to be widened with ``--bounds``;
    * with Cramer-Rao bounds ``bounds`` at the estimate (an Identifiability, or ``"failed"`` when they
      could not be computed, which fails the check): ``F_C`` and ``F_S`` are determined by the
      record (relative std at most :data:`DETERMINED_RELATIVE_STD`); a fit can reach the noise with
      friction far off when the drive dwarfs it, and that is not a success.

    Returns
    -------
    (Verdict, dict)
        The verdict and its numbers (``noise_std_estimate``, ``rms_residual``, ``fit_percent``,
        ``residuals``, ``at_edge``).
    """
    from identification.gms import velocity_noise_std
    from identification.residuals import fit_percent, residual_analysis
    from identification.verdict import residual_checks, verdict

    model = simulate_gms_mass(params, mass, data.u, data.Ts, substeps).v
    e = data.y - model
    analysis = residual_analysis(e, data.u, alpha=alpha)
    checks = residual_checks(analysis, model_hint=MODEL_HINT, input_hint=MODEL_HINT)
    sigma = velocity_noise_std(data.y)
    rms = float(np.sqrt(np.mean(e ** 2)))
    extra = []
    if sigma > 0:
        checks["fit_at_noise_level"] = (
            rms <= noise_tolerance * sigma,
            f"the RMS residual {rms:.3g} m/s is {rms / sigma:.3g} x the noise level {sigma:.3g} m/s estimated from the "
            f"record (limit {noise_tolerance:g} x): the model does not reach the noise; try {MODEL_HINT}, or a longer "
            f"search (--method pso+nlp)")
    else:
        extra.append("the noise level could not be estimated from the record (third differences vanish): the fit is "
                     "not compared with it")
    edges = region.edges(theta, params.n_blocks)
    checks["inside_search_region"] = (
        not edges, f"{', '.join(edges)} of the search region: the optimum may lie outside; widen it with "
                   f"--bounds NAME=LO:HI (current ranges in the JSON's search_region)")
    if isinstance(bounds, str):
        checks["friction_levels_determined"] = (
            False, "the Cramer-Rao bounds could not be computed at the estimate (non-finite sensitivities), so nothing "
                   "says the record determines the friction levels")
    elif bounds is not None:
        names = list(bounds.names)
        spread = {n: float(bounds.relative_std[names.index(n)]) for n in ("F_C", "F_S")}
        loose = [f"{n} +-{100 * r:.2g} %" if math.isfinite(r) else f"{n} unidentifiable" for n, r in spread.items()
                 if not r <= DETERMINED_RELATIVE_STD]
        checks["friction_levels_determined"] = (
            not loose, f"the record does not determine the friction levels (Cramer-Rao {', '.join(loose)}; limit "
                       f"+-{100 * DETERMINED_RELATIVE_STD:g} %): slides where friction is a larger share of the force, "
                       f"longer or more of them, or less noise are needed")
    if not converged:
        extra.append("the search did not converge (its best cost was still falling, or the hybrid model contradicts "
                     "the smoothed fit): a longer search may find a better fit")
    diagnostics = {"noise_std_estimate": sigma, "rms_residual": rms,
                   "rms_over_noise": rms / sigma if sigma > 0 else None, "fit_percent": fit_percent(data.y, model),
                   "residuals": analysis.summary(), "at_edge": edges}
    return verdict(converged, checks, extra), diagnostics


def estimated_seconds(n_samples: int, substeps: int, blocks, method: str, particles: int, iterations: int,
                      zoom: int) -> float:
    """Rough wall time (s) of :func:`identify_gms_record` from :data:`SECONDS_PER_BLOCK_SUBSTEP` (gcc excluded)."""
    swarm_work = particles * (iterations + 1) * (1 + zoom)
    per_block = float(n_samples) * substeps * SECONDS_PER_BLOCK_SUBSTEP
    total = 0.0
    for b in blocks:
        if method in ("pso", "pso+nlp"):
            total += swarm_work * per_block * b
        if method in ("nlp", "pso+nlp"):
            total += NLP_FACTOR * 2550 * per_block * b * (0.3 if method == "pso+nlp" else 1.0)
    return total


def identify_gms_record(data, mass: float, blocks, rng: np.random.Generator, method: str = "pso",
                        solver: str = "ipopt", region=None, swarm=None, zoom: int = 1, substeps: int = 10,
                        progress=None, iteration_progress=None, alpha: float = 0.01, bounds: bool = True,
                        staged: bool = True) -> GMSIdentification:
    """Identify the GMS friction of a record, choose the block count and judge the result.

    Parameters
    ----------
    data : ExperimentData
        ``u`` (N), measured velocity ``y`` (m/s).
    mass : float
        Known mass (kg).
    blocks : iterable of int
        Block counts to try.
    rng : numpy.random.Generator
        The searches' randomness.
    method : {"pso", "nlp", "pso+nlp"}
        Swarm (with ``zoom`` stages), screened multi-start NLP, or the swarm polished by the NLP.
    solver : {"ipopt", "lm"}
        The NLP's solver.
    region : SearchRegion, optional
        By default from the record (:func:`identification.gms.search_region_from_record`).
    swarm : PSOSettings, optional
        The thesis' 50 x 50 by default.
    bounds : bool
        Compute the Cramer-Rao bounds of the chosen fit.
    staged : bool
        Swarm methods in a record-derived region: fit the Stribeck levels to the slides first
        (:func:`identification.gms.staged_stribeck`) and start a share of the first swarm there
        (a seed only: every parameter is still searched over the whole region).

    Returns
    -------
    GMSIdentification
        ``verdict.converged``: the swarm stalled (:func:`identification.gms.swarm_converged`), or the
        NLP's hybrid check held (for ``pso+nlp``: either); ``verdict.validated``: :func:`gms_verdict`.
    """
    import time

    from identification.gms import _ratio, chosen_block_count, identify_gms, search_region_from_record, staged_stribeck
    from identification.gms_nlp import POLISH_SCHEDULE, NLPSettings, identify_gms_nlp, polish_gms

    if method not in ("pso", "nlp", "pso+nlp"):
        raise InputError(f"method: 'pso', 'nlp' or 'pso+nlp', got {method!r}")
    started = time.perf_counter()
    region = search_region_from_record(data, mass, substeps) if region is None else region
    blocks = list(blocks)
    converged, levels = {}, None
    if method == "nlp":
        fits = {}
        for b in blocks:
            fits[b] = identify_gms_nlp(data, mass, b, rng, NLPSettings(solver=solver), substeps, region=region)
            converged[b] = fits[b].converged
            if progress:
                progress(b, fits[b].cost)
    else:
        levels = staged_stribeck(data, mass) if staged and region.unit and _ratio(region.logs) else None
        fits = identify_gms(data, mass, blocks, rng, swarm, substeps, progress, region=region, zoom=zoom,
                            iteration_progress=iteration_progress,
                            stribeck_seed=levels.stribeck if levels is not None else None)
        converged = {b: f.converged for b, f in fits.items()}
        if method == "pso+nlp":
            polished = {b: polish_gms(data, mass, f, NLPSettings(schedule=POLISH_SCHEDULE, solver=solver), substeps)
                        for b, f in fits.items()}
            converged = {b: converged[b] or polished[b].success for b in fits}
            fits = polished
    verdicts, diagnostics = {}, {}
    for b, f in fits.items():
        verdicts[b], diagnostics[b] = gms_verdict(f.params, f.x, region, mass, data, converged[b], substeps, alpha)
    validated = [b for b in fits if verdicts[b].success]
    chosen = min(validated) if validated else chosen_block_count(fits)
    result = GMSIdentification(method=method, solver=None if method == "pso" else solver, fits=fits, chosen=chosen,
                               region=region, verdicts=verdicts, diagnostics=diagnostics,
                               staged=levels)
    fit = fits[chosen]
    noise_std = float(np.sqrt(fit.cost))
    if bounds and noise_std > 0:
        try:
            result.identifiability = identifiability(fit.params, mass, data.u, data.Ts, noise_std, substeps=substeps)
        except (InputError, np.linalg.LinAlgError):
            result.identifiability = None
        checks = result.verdict.checks
        result.crb_valid = bool(result.identifiability is not None and result.identifiability.valid
                                and checks.get("residuals_white") and checks.get("residuals_independent_of_input"))
        result.verdicts[chosen], result.diagnostics[chosen] = gms_verdict(
            fit.params, fit.x, region, mass, data, converged[chosen], substeps, alpha,
            bounds=result.identifiability if result.identifiability is not None else "failed")
    result.wall_time = time.perf_counter() - started
    return result


def gms_robustness_trial(rng: np.random.Generator, method: str = "pso", blocks=(1, 2, 3, 4), zoom: int = 1,
                         swarm=None, bounds: bool = True, substeps: int = 10) -> dict:
    """One draw of issue 11 item 1: an independent record, the identification, a fresh-record validation.

    The machine and both records come from :func:`workbench.testing.gms_reference.draw_case` (an
    independent hybrid GMS simulator, 5x finer than the estimator); the identification is
    :func:`identify_gms_record` with the record-derived region; the validation fit is
    ``100 (1 - ||v - v_model|| / ||v - mean v||)`` of the estimate simulated on the fresh record.

    Returns
    -------
    dict
        ``truth`` and ``estimate`` (name -> value, blocks by decreasing ``k``), ``blocks_true``,
        ``blocks_chosen``, ``F_C_error`` (relative), ``validation_fit_percent``, ``converged``,
        ``validated``, ``exit_code`` (0 or 1 as the command), ``warnings`` (the exit reason),
        ``rms_over_noise``, ``wall_time_s`` and the design notes.
    """
    import time

    from identification.residuals import fit_percent
    from workbench.experiment import ExperimentData
    from workbench.testing.gms_reference import draw_case

    truth, first, fresh = draw_case(rng)
    data = ExperimentData(t=first.t, u=first.u, y=first.v, Ts=first.Ts)
    started = time.perf_counter()
    result = identify_gms_record(data, truth.mass, blocks, rng, method=method, zoom=zoom, swarm=swarm, bounds=bounds,
                                 substeps=substeps)
    wall = time.perf_counter() - started
    params = result.fit.params
    model = simulate_gms_mass(params, truth.mass, fresh.u, fresh.Ts, substeps).v
    names = ("C", "F_S", "F_C", "V_S", "sigma_S")
    return {"truth": {"mass": truth.mass, **dict(zip(names, truth.vector()[:5].tolist())),
                      "alpha": truth.vector()[5:5 + truth.blocks].tolist(), "k": truth.vector()[5 + truth.blocks:].tolist()},
            "estimate": dict(zip(params.names(), params.vector().tolist())), "blocks_true": truth.blocks,
            "blocks_chosen": result.chosen, "n_samples": int(first.u.size), "Ts": first.Ts,
            "F_C_error": float(params.stribeck.F_C / truth.F_C - 1),
            "validation_fit_percent": fit_percent(fresh.v, model), "converged": result.verdict.converged,
            "validated": result.verdict.validated, "exit_code": result.verdict.exit_code,
            "warnings": list(result.verdict.warnings),
            "rms_over_noise": result.diagnostics[result.chosen]["rms_over_noise"], "wall_time_s": wall}
