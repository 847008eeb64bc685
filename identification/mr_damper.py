"""Identification of the LuGre-type MR damper (thesis 4.9): batch least squares, the recursive forward model
with adaptive observer (4.73-4.76), and the 10-term polynomial inverse model (4.87-4.96).

Batch least squares
    The force (4.7) is linear in ``theta_M = [sigma_a, sigma_0, sigma_1 a_0, sigma_1 + sigma_2, sigma_b]``
    once the internal state ``z`` is known, and ``z`` (4.6, from 0) depends only on ``a_0`` and the
    displacement record. So the six physical parameters are found by *variable projection*: for each ``a_0``,
    ``z(a_0)`` comes from one compiled rollout and ``theta_M`` from a linear least-squares solve; the
    residual sum of squares is minimised over ``log a_0`` (a log-spaced scan, then bounded Brent). The
    physical parameters follow from 4.7 (``sigma_1 = theta_3 / a_0``, ``sigma_2 = theta_4 - sigma_1``).
    ``J`` is the exact Jacobian of the model force with respect to the six physical parameters (CasADi AD,
    ``dz/da_0`` by the exact sensitivity of the ``z`` step). Standard deviations: ``sqrt(diag(s^2 (J^T J)^-1))``,
    ``s^2 = RSS / (N - 6)``, when the fit is validated; the Newey-West covariance
    (:func:`identification.covariance.newey_west_covariance`), which holds for coloured residuals, when not.
    The verdict: residuals white and independent of the (prewhitened) velocity and voltage at ``alpha = 0.01``,
    and at the force's noise level where it can be estimated (:func:`force_noise_level`).

Velocity and internal state
    The velocity in the force (4.5) is the one *at* the sample: a measured ``xdot`` column, or by default
    central differences of ``x`` (``velocity="central"``, second order, no lag). ``z`` follows the
    displacement: where the velocity keeps its sign ``dz/dx = 1 - a_0 sgn(xdot) z``, so the exponential step
    along a displacement leg is exact for a continuous damper; each sample interval is split at the turning
    points of the cubic Hermite interpolant (:func:`displacement_legs`). ``velocity="forward"``,
    ``(x_{k+1} - x_k) / h`` held over the sample (the last sample dropped), is exact only for data simulated by
    :mod:`workbench.plants.mr_damper` (the study ``mr-identification``); a :class:`DamperData` built directly
    from a velocity holds it over each sample likewise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import minimize_scalar

from workbench.compile import evaluate
from workbench.controllers.mr_inverse import (
    ForwardModelSettings,
    InverseModelSettings,
    _forward_update_function,
    _inverse_update_function,
    theta_m_to_physical,
)
from identification.covariance import newey_west_covariance, prewhitened
from identification.residuals import residual_analysis
from identification.verdict import VALIDATION_ALPHA, Verdict, residual_checks, verdict
from workbench.errors import InputError, require_positive, require_square_summable
from workbench.outputs import finite_json
from workbench.io import sampling_interval
from workbench.plants.mr_damper import (
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    LuGreDamperParameters,
    lugre_z_next,
)
from workbench.simulation import compiled_discrete_rollout

MIN_SAMPLES = 50


# --------------------------------------------------------------------------------------------- data checks
VELOCITY_METHODS = ("central", "forward", "column")
LEGS = 3  # monotone pieces of the path from one sample to the next (a cubic has at most two turning points)


@dataclass(frozen=True)
class DamperData:
    """A damper record at uniform sampling.

    Attributes
    ----------
    h : float
        Sample time (s).
    xdot, voltage, force : ndarray (N,)
        Velocity at the sample instants (m/s; the one in the force, eq. 4.5), voltage (V) and force (N).
    travel : ndarray (3, N) or None
        The displacement (m) from sample ``k`` to ``k + 1`` split into monotone legs (the path ``z`` follows,
        eq. 4.6); ``None``: the velocity is held over the sample (zero-order hold, legs ``[xdot h, 0, 0]``), the
        workbench's own discrete damper (:mod:`workbench.plants.mr_damper`).
    velocity : str
        How ``xdot`` was obtained: ``"held"``, ``"forward"``, ``"central"`` or ``"column"``.
    """

    h: float
    xdot: np.ndarray
    voltage: np.ndarray
    force: np.ndarray
    travel: np.ndarray | None = None
    velocity: str = "held"

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return self.xdot.size

    def legs(self) -> np.ndarray:
        """``(3, N)`` monotone displacement legs from each sample to the next (m)."""
        if self.travel is not None:
            return np.asarray(self.travel, dtype=float)
        legs = np.zeros((LEGS, self.n_samples))
        legs[0] = self.xdot * self.h
        return legs


def displacement_legs(x, xdot, h: float) -> np.ndarray:
    """Monotone legs of the path between samples, from the cubic Hermite interpolant of ``x`` and ``xdot``.

    Returns
    -------
    ndarray (3, N)
        Column ``k``: the displacement from sample ``k`` to ``k + 1`` split at the turning points of the
        interpolant inside the interval (at most two); column ``N - 1`` is zero.

    Notes
    -----
    On a monotone leg ``dz/dx = 1 - a_0 sgn(xdot) z`` (eq. 4.6 divided by ``xdot``), so ``z`` after the leg depends on
    the displacement alone and :func:`workbench.plants.mr_damper.lugre_z_next` with ``xdot h = leg`` is exact there
    whatever the velocity's time course; the interpolant only locates a reversal inside a sample.
    """
    x, xdot = (np.asarray(a, dtype=float).ravel() for a in (x, xdot))
    n = x.size
    d = np.diff(x)
    m0, m1 = h * xdot[:-1], h * xdot[1:]
    # p'(tau) = a tau^2 + b tau + c of the cubic Hermite p on tau in [0, 1]
    a, b, c = 3 * (m0 + m1) - 6 * d, 6 * d - 4 * m0 - 2 * m1, m0
    roots = np.full((2, n - 1), np.nan)
    quadratic = np.abs(a) > 1e-12 * (np.abs(b) + np.abs(c) + 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = b * b - 4 * a * c
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        roots[0] = np.where(quadratic, (-b - sq) / (2 * a), -c / b)
        roots[1] = np.where(quadratic, (-b + sq) / (2 * a), np.nan)
    roots = np.where((roots > 0) & (roots < 1), roots, np.nan)
    roots.sort(axis=0)  # NaN last

    def p(tau):
        t2, t3 = tau * tau, tau * tau * tau
        return (2 * t3 - 3 * t2 + 1) * x[:-1] + (t3 - 2 * t2 + tau) * m0 + (-2 * t3 + 3 * t2) * x[1:] + (t3 - t2) * m1

    turning = p(np.nan_to_num(roots))
    first = np.where(np.isnan(roots[0]), x[:-1], turning[0])  # no turning point: a zero leg, an exact no-op
    second = np.where(np.isnan(roots[1]), first, turning[1])
    legs = np.zeros((LEGS, n))
    legs[:, :-1] = np.diff(np.vstack([x[:-1], first, second, x[1:]]), axis=0)
    return legs


def damper_data(t, x, v, F, velocity: str = "central", xdot=None, line=None) -> DamperData:
    """Validate a ``t, x, v, F`` record (s, m, V, N) and derive the velocity and the path of ``z``.

    Parameters
    ----------
    t, x, v, F : array_like (N,)
        Time, displacement, voltage and force samples.
    velocity : {"central", "forward", "column"}
        ``"central"`` (default): ``numpy.gradient`` (second-order central differences, no lag; one-sided second
        order at the ends) for a damper moving continuously; ``"forward"``: ``(x_{k+1} - x_k) / h``, the velocity
        *held* over the sample, exact only for the workbench's discrete damper (the last sample is dropped);
        ``"column"``: ``xdot`` as given (a measured velocity).
    xdot : array_like (N,), optional
        A measured velocity (m/s); required by and only with ``velocity="column"``.
    line : callable, optional
        Sample index -> the file's line, so that sampling messages name lines (:func:`workbench.io.read_table`).

    Raises
    ------
    InputError
        Different lengths, too few samples, NaN/inf, values whose squares overflow, non-increasing or non-uniform
        ``t``, unknown ``velocity``, a displacement that does not move both ways.
    """
    if velocity not in VELOCITY_METHODS:
        raise InputError(f"velocity: expected one of {', '.join(VELOCITY_METHODS)}, got {velocity!r}")
    if (xdot is not None) != (velocity == "column"):
        raise InputError("velocity: 'column' needs an xdot column, and an xdot column needs velocity 'column'")
    names = ["t", "x", "v", "F"] + (["xdot"] if xdot is not None else [])
    arrays = [np.asarray(a, dtype=float).ravel() for a in ((t, x, v, F) if xdot is None else (t, x, v, F, xdot))]
    if len({a.size for a in arrays}) != 1:
        raise InputError(f"data: columns {', '.join(names)} have different lengths {[a.size for a in arrays]}")
    t, x, v, F = arrays[:4]
    if t.size < MIN_SAMPLES:
        raise InputError(f"data: {t.size} samples, need at least {MIN_SAMPLES}")
    for name, a in zip(names, arrays):
        if not np.all(np.isfinite(a)):
            k = int(np.flatnonzero(~np.isfinite(a))[0])
            raise InputError(f"data: column {name} has a NaN or inf value at sample {k + 1}")
    h = sampling_interval(t, line=line)
    with np.errstate(over="ignore", invalid="ignore"):
        if velocity == "forward":
            data = DamperData(h=h, xdot=np.diff(x) / h, voltage=v[:-1], force=F[:-1], velocity="forward")
        else:
            speed = np.gradient(x, h, edge_order=2) if velocity == "central" else arrays[4]
            data = DamperData(h=h, xdot=speed, voltage=v, force=F, travel=displacement_legs(x, speed, h),
                              velocity=velocity)
    derived = "x (its differences)" if velocity != "column" else "xdot"
    if not (np.all(np.isfinite(data.xdot)) and np.all(np.isfinite(data.legs()))):
        raise InputError(f"data: column {derived} holds values too large for the fit (their differences overflow)")
    for name, values in (("F", data.force), ("v", data.voltage), (derived, data.xdot)):
        require_square_summable(f"data: column {name}", name, values)
    if not np.any(data.xdot > 0) or not np.any(data.xdot < 0):
        raise InputError("data: column x must move both ways (the damper's hysteresis, hence a_0, is seen only "
                         "when the velocity changes sign)")
    return data


# --------------------------------------------------------------------------------------------- z rollouts
@lru_cache(maxsize=1)
def _z_step() -> ca.Function:
    """``([z, dz/da0], legs, a0) -> ([z+, dz+/da0], [z, dz/da0])``: 4.6 along three monotone legs, exact on each,
    with the exact sensitivity."""
    s = ca.SX.sym("s", 2)
    legs = ca.SX.sym("legs", LEGS)
    a0 = ca.SX.sym("a0")
    z_next = s[0]
    for k in range(LEGS):
        z_next = lugre_z_next(z_next, legs[k], a0, 1.0)  # xdot h = leg: z after a displacement ``leg``
    zeta_next = ca.jacobian(z_next, s[0]) * s[1] + ca.jacobian(z_next, a0)
    return ca.Function("z_path_step", [s, legs, a0], [ca.vertcat(z_next, zeta_next), ca.vertcat(s[0], s[1])])


@lru_cache(maxsize=16)
def _z_rollout(n: int) -> ca.Function:
    return compiled_discrete_rollout(_z_step(), n, name="mr_z_path_rollout")


def path_state(legs, a_0: float, z0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``z`` of eq. 4.6 at each sample and its sensitivity ``dz/da_0``, from ``z0``, along displacement legs (3, N)."""
    legs = np.asarray(legs, dtype=float).reshape(LEGS, -1)
    _, z = evaluate(_z_rollout(legs.shape[1]), np.array([z0, 0.0]), legs, float(a_0))
    return z[0].copy(), z[1].copy()


def internal_state(xdot, a_0: float, h: float, z0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``z`` of eq. 4.6 for a velocity held over each sample (exact step) and ``dz/da_0``, from ``z0``."""
    xdot = np.asarray(xdot, dtype=float).ravel()
    legs = np.zeros((LEGS, xdot.size))
    legs[0] = xdot * float(h)
    return path_state(legs, a_0, z0)


def forward_regressor_matrix(z, xdot, voltage) -> np.ndarray:
    """Rows ``phi_M = [z, z v, -|xdot| z, xdot, xdot v]`` (eq. 4.73 with the true ``z``)."""
    z, xdot, voltage = (np.asarray(a, dtype=float).ravel() for a in (z, xdot, voltage))
    return np.column_stack([z, z * voltage, -np.abs(xdot) * z, xdot, xdot * voltage])


@lru_cache(maxsize=1)
def _force_jacobian() -> ca.Function:
    """``(z, zeta, xdot, v, p6) -> dF/dp6`` (1 x 6), exact: direct terms plus ``dF/dz * zeta`` for ``a_0``."""
    from workbench.plants.mr_damper import lugre_damper_force_unsaturated

    z, zeta, xdot, v = (ca.SX.sym(n) for n in ("z", "zeta", "xdot", "v"))
    p = ca.SX.sym("p", 6)
    force = lugre_damper_force_unsaturated(z, xdot, v, [p[i] for i in range(6)])
    jac = ca.jacobian(force, p) + ca.jacobian(force, z) * zeta * ca.DM([[0, 0, 0, 0, 0, 1]])
    return ca.Function("mr_force_jacobian", [z, zeta, xdot, v, p], [jac])


# --------------------------------------------------------------------------------------------- uncertainty
def force_noise_level(force) -> float:
    """The standard deviation of white noise on a smooth force, from its fourth differences.

    ``median |Delta^4 F| / (0.6745 sqrt(70))``: the fourth difference of white noise has variance ``70 sigma^2``,
    that of a force smooth at the sample rate is small, and the median ignores the few samples at voltage steps.
    """
    d4 = np.diff(np.asarray(force, dtype=float), 4)
    return float(np.median(np.abs(d4)) / (0.6744897501960817 * math.sqrt(70.0)))


NOISE_TOLERANCE = 1.15
"""The fit reaches the noise level when its residual RMS is at most this multiple of :func:`force_noise_level`."""

SMOOTHNESS_RATIO = 0.25
"""The noise level counts as estimable when the model force's own fourth-difference level is below this fraction."""


# --------------------------------------------------------------------------------------------- batch LS
@dataclass(frozen=True)
class MRBatchFit:
    """Batch least-squares estimate of the LuGre-type damper (OptimizeResult-like).

    Attributes
    ----------
    x : ndarray (6,)
        ``[sigma_0, sigma_1, sigma_2, sigma_a, sigma_b, a_0]`` (:data:`PARAMETER_NAMES`).
    std : ndarray (6,)
        Standard deviations reported: from :attr:`cov`.
    cov : ndarray (6, 6)
        The covariance reported (:attr:`covariance`): ``s^2 (J^T J)^-1`` when the fit is validated, else the
        Newey-West covariance, which holds for coloured residuals.
    cov_classical, cov_hac : ndarray (6, 6)
        Both covariances.
    covariance : str
        ``"classical"`` or ``"newey-west"``.
    hac_bandwidth : int
        Newey-West bandwidth (samples).
    theta_m : ndarray (5,)
        ``[sigma_a, sigma_0, sigma_1 a_0, sigma_1 + sigma_2, sigma_b]``.
    fun : float
        Residual sum of squares (N^2).
    rms : float
        Residual RMS (N).
    converged : bool
        Brent converged inside the ``a_0`` bounds and ``J^T J`` is regular.
    message : str
    nfev : int
        Evaluations of the projected cost (one ``z`` rollout and one linear solve each).
    nit : int
        Brent iterations.
    verdict : Verdict
        Converged, validated, warnings (:mod:`identification.verdict`).
    noise_level : float or None
        Force noise level estimated from the record (N), ``None`` when the record does not allow it.
    diagnostics : dict
        Residual tests (p-values) and the noise-level comparison.
    z : ndarray (N,)
        Internal state at the estimate.
    force_model : ndarray (N,)
        Model force at the estimate.
    """

    x: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    cov_classical: np.ndarray
    cov_hac: np.ndarray
    covariance: str
    hac_bandwidth: int
    theta_m: np.ndarray
    fun: float
    rms: float
    converged: bool
    message: str
    nfev: int
    nit: int
    verdict: Verdict
    noise_level: float | None
    diagnostics: dict = field(repr=False)
    z: np.ndarray = field(repr=False)
    force_model: np.ndarray = field(repr=False)
    names: tuple = PARAMETER_NAMES
    units: tuple = PARAMETER_UNITS

    @property
    def success(self) -> bool:
        """Converged and validated."""
        return self.verdict.success

    @property
    def params(self) -> LuGreDamperParameters:
        """The estimate as damper parameters (raises InputError if a value is non-physical)."""
        return LuGreDamperParameters.from_vector(self.x)

    def to_json(self) -> dict:
        """Estimates, standard deviations (``null`` where undefined), the verdict and its diagnostics."""
        def plain(values):
            return finite_json(np.asarray(values, dtype=float).ravel().tolist())

        return {"params": dict(zip(self.names, self.x.tolist())), "std": dict(zip(self.names, plain(self.std))),
                "std_classical": dict(zip(self.names, plain(np.sqrt(np.clip(np.diag(self.cov_classical), 0, None))))),
                "std_newey_west": dict(zip(self.names, plain(np.sqrt(np.clip(np.diag(self.cov_hac), 0, None))))),
                "covariance": self.covariance, "newey_west_bandwidth": self.hac_bandwidth,
                "units": dict(zip(self.names, self.units)), "theta_M": self.theta_m.tolist(), "rss": self.fun,
                "rms_residual": self.rms, "noise_level": self.noise_level, "message": self.message,
                "nfev": self.nfev, **self.verdict.to_json(), "diagnostics": self.diagnostics}


def linear_fit(z, xdot, voltage, force) -> tuple[np.ndarray, float]:
    """``theta_M`` minimising ``|F - Phi theta|^2`` for a given ``z`` (column-scaled ``lstsq``) and the RSS."""
    phi = forward_regressor_matrix(z, xdot, voltage)
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    coef, *_ = np.linalg.lstsq(phi / scale, force, rcond=None)
    theta = coef / scale
    residual = force - phi @ theta
    return theta, float(residual @ residual)


def _validation(data: DamperData, residual: np.ndarray, force_model: np.ndarray, rms: float,
                alpha: float) -> tuple[dict, float | None, dict]:
    """The checks of the verdict: whiteness, independence of velocity and voltage, the noise level."""
    by_velocity = residual_analysis(residual, prewhitened(data.xdot), alpha=alpha)
    by_voltage = residual_analysis(residual, prewhitened(data.voltage), alpha=alpha)
    checks = residual_checks(by_velocity, model_hint="another damper law (Bouc-Wen, a voltage lag), an xdot column "
                             "if the velocity is differentiated from a noisy displacement, or an unfiltered force",
                             input_hint="an xdot column or a check of the time stamps (a velocity lag)")
    checks["residuals_independent_of_velocity"] = checks.pop("residuals_independent_of_input")
    checks["residuals_independent_of_voltage"] = (
        by_voltage.independent,
        f"residuals depend on the voltage (independence p = {by_voltage.independence_p_value:.2g} < alpha = "
        f"{alpha:g}): the voltage does not act as eq. 4.5 says; try a model with the current driver's or the "
        f"fluid's lag (modified Bouc-Wen, eq. 2.40-2.47)")
    level = force_noise_level(data.force)
    smooth = force_noise_level(force_model)
    estimable = level > 0 and smooth < SMOOTHNESS_RATIO * level
    diagnostics = {"whiteness_p_value": by_velocity.whiteness_p_value,
                   "velocity_independence_p_value": by_velocity.independence_p_value,
                   "voltage_independence_p_value": by_voltage.independence_p_value, "alpha": alpha,
                   "noise_level_estimable": bool(estimable),
                   "rms_over_noise_level": rms / level if estimable else None}
    if estimable:
        checks["fit_at_noise_level"] = (
            rms <= NOISE_TOLERANCE * level,
            f"residual RMS {rms:.4g} N is {rms / level:.2f} x the force noise level {level:.4g} N estimated from "
            f"the force's fourth differences (accepted up to {NOISE_TOLERANCE:g} x): the model does not explain "
            f"the force to its noise")
    return checks, (level if estimable else None), diagnostics


def batch_least_squares(data: DamperData, a0_bounds: tuple[float, float] = (1.0, 1.0e5), scan: int = 41,
                        xatol: float = 1e-9, alpha: float = VALIDATION_ALPHA) -> MRBatchFit:
    """Batch least squares of the six damper parameters by variable projection over ``a_0``, with a verdict.

    Parameters
    ----------
    data : DamperData
        Velocity, voltage, force record and the path of ``z`` (:func:`damper_data`).
    a0_bounds : (float, float)
        Search interval of ``a_0`` (1/m).
    scan : int
        Log-spaced points scanned before the Brent refinement.
    xatol : float
        Tolerance on ``log a_0``.
    alpha : float
        Level of the residual tests.

    Returns
    -------
    MRBatchFit

    Raises
    ------
    InputError
        Bad bounds, too few samples, or a record on which the fit is not finite (values too large).

    Notes
    -----
    Validated when the residuals are white, independent of the (prewhitened) velocity and voltage at ``alpha`` and,
    where the force's noise level can be estimated (:func:`force_noise_level`), the residual RMS is at most
    :data:`NOISE_TOLERANCE` times it. Standard deviations: classical ``s^2 (J^T J)^-1`` when validated, Newey-West
    (:func:`newey_west_covariance`) otherwise.
    """
    low, high = (require_positive("a0_bounds", b, "1/m") for b in a0_bounds)
    if not low < high:
        raise InputError(f"a0_bounds: expected low < high, got {a0_bounds}")
    if data.n_samples < MIN_SAMPLES:
        raise InputError(f"data: {data.n_samples} samples, need at least {MIN_SAMPLES}")
    legs = data.legs()
    counter = {"n": 0}

    def cost(log_a0: float) -> float:
        counter["n"] += 1
        z, _ = path_state(legs, math.exp(log_a0), 0.0)
        return linear_fit(z, data.xdot, data.voltage, data.force)[1]

    with np.errstate(over="ignore", invalid="ignore"):
        grid = np.linspace(math.log(low), math.log(high), int(scan))
        values = np.array([cost(g) for g in grid])
        if not np.all(np.isfinite(values)):
            raise InputError("data: the least-squares cost is not finite (values too large in x, v or F)")
        best = int(np.argmin(values))
        lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
        result = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": xatol, "maxiter": 200})
    log_a0 = float(result.x) if result.fun <= values[best] else float(grid[best])
    a_0 = math.exp(log_a0)
    z, zeta = path_state(legs, a_0, 0.0)
    theta, rss = linear_fit(z, data.xdot, data.voltage, data.force)
    sigma_1 = theta[2] / a_0
    x = np.array([theta[1], sigma_1, theta[3] - sigma_1, theta[0], theta[4], a_0])
    phi = forward_regressor_matrix(z, data.xdot, data.voltage)
    force_model = phi @ theta
    if not (np.all(np.isfinite(x)) and math.isfinite(rss) and np.all(np.isfinite(force_model))):
        raise InputError("data: the fit is not finite (values too large in x, v or F)")
    n = data.n_samples
    residual = data.force - force_model
    rms = math.sqrt(rss / n)
    jac_fun = _force_jacobian().map(n)
    (J,) = evaluate(jac_fun, z.reshape(1, -1), zeta.reshape(1, -1), data.xdot.reshape(1, -1),
                    data.voltage.reshape(1, -1), np.tile(x.reshape(-1, 1), (1, n)))
    J = np.asarray(J).reshape(n, 6)  # the map concatenates the 1 x 6 rows horizontally
    s2 = rss / max(n - 6, 1)
    converged, message = bool(getattr(result, "success", True)), "converged"
    if not converged:
        message = f"Brent did not converge on log a_0 ({getattr(result, 'message', '')})"
    try:
        if not np.all(np.isfinite(J)) or np.linalg.cond(J.T @ J) > 1e15:
            raise np.linalg.LinAlgError
        cov_classical = s2 * np.linalg.inv(J.T @ J)
        cov_hac, bandwidth = newey_west_covariance(J, residual)
    except np.linalg.LinAlgError:
        cov_classical = cov_hac = np.full((6, 6), np.nan)
        bandwidth = 0
        converged, message = False, "J^T J is singular: the record does not excite every parameter"
    if a_0 <= low * 1.0001 or a_0 >= high * 0.9999:
        converged, message = False, f"a_0 = {a_0:.4g} 1/m is at the search bound {a0_bounds}"
    checks, level, diagnostics = _validation(data, residual, force_model, rms, alpha)
    validated = all(passed for passed, _ in checks.values())
    covariance = "classical" if validated else "newey-west"
    cov = cov_classical if validated else cov_hac
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    extra = []
    if not converged:
        extra.append(f"not converged: {message}")
    if not validated:
        extra.append(f"the standard deviations are Newey-West (HAC, bandwidth {bandwidth} samples) because the "
                     f"residual checks fail: they hold for coloured residuals about the best LuGre-type approximation "
                     f"of this record, not for the distance to a damper the model does not describe")
    poorly = [f"{name} (std {100 * s / abs(v):.0f} % of its value)" for name, v, s in zip(PARAMETER_NAMES, x, std)
              if math.isfinite(s) and s > 0.3 * abs(v)]
    if poorly:
        extra.append("poorly determined: " + ", ".join(poorly) + "; a longer record with more velocity reversals "
                     "and voltage levels would help")
    return MRBatchFit(x=x, std=std, cov=cov, cov_classical=cov_classical, cov_hac=cov_hac, covariance=covariance,
                      hac_bandwidth=bandwidth, theta_m=theta, fun=rss, rms=rms, converged=converged, message=message,
                      nfev=counter["n"], nit=int(getattr(result, "nit", 0)),
                      verdict=verdict(converged, checks, extra), noise_level=level, diagnostics=diagnostics, z=z,
                      force_model=force_model)


def _shape_from(scaled: np.ndarray, ridge: float) -> tuple:
    """``(R + ridge tr(R)/K I)^-1`` of the second moment ``R`` of normalised scaled regressor rows (flat)."""
    R = scaled.T @ scaled / scaled.shape[0]
    k = R.shape[0]
    R = R + ridge * np.trace(R) / k * np.eye(k)
    P = np.linalg.inv(R)
    P = 0.5 * (P + P.T)
    return tuple(P.ravel().tolist())


def gain_shape_forward(z, xdot, voltage, settings: ForwardModelSettings, ridge: float = 1e-6) -> tuple:
    """Shape ``P`` for :class:`ForwardModelSettings`: the inverse second moment of ``s phi_M / N_M`` on a record.

    With it the mean dynamics of the scaled estimate are ``-gamma (theta - theta*)`` in every direction.
    """
    phi = forward_regressor_matrix(z, xdot, voltage) * np.asarray(settings.scale)
    norm = np.sqrt(settings.c_1 + np.sum(phi ** 2, axis=1, keepdims=True))
    return _shape_from(phi / norm, ridge)


def gain_shape_inverse(force, xdot, z, settings: InverseModelSettings, ridge: float = 1e-6) -> tuple:
    """Shape ``P`` for :class:`InverseModelSettings`: the inverse second moment of ``phi_C / (scales N_C)``."""
    phi = inverse_regressor_matrix(force, xdot, z, settings) / settings.scales()
    norm = np.sqrt(settings.c_2 + np.sum(phi ** 2, axis=1, keepdims=True))
    return _shape_from(phi / norm, ridge)


# --------------------------------------------------------------------------------------------- recursive forward
@dataclass(frozen=True)
class RecursiveForwardRun:
    """The recursive forward model (4.73-4.76) run along a record.

    Attributes
    ----------
    t : ndarray (N,)
    theta : ndarray (5, N)
        ``theta_M`` after each sample.
    a_0 : ndarray (N,)
        ``a_0`` estimate after each sample.
    z_hat : ndarray (N,)
        Observer state used at each sample.
    force_model : ndarray (N,)
        ``Fh = theta_M^T phih_M`` at each sample, before its update ("estimated" force, Fig 4.23).
    eps : ndarray (N,)
        ``Fh - F``.
    estimates : dict of ndarray
        Physical parameters per sample (:func:`theta_m_to_physical`).
    """

    t: np.ndarray
    theta: np.ndarray
    a_0: np.ndarray
    z_hat: np.ndarray
    force_model: np.ndarray
    eps: np.ndarray
    estimates: dict

    @property
    def diverged(self) -> bool:
        """True when an estimate became NaN or infinite."""
        return not (np.all(np.isfinite(self.theta)) and np.all(np.isfinite(self.a_0)))


@lru_cache(maxsize=16)
def _recursive_forward_function(settings: ForwardModelSettings, h: float, n: int) -> ca.Function:
    update = _forward_update_function(settings, h)
    s = ca.SX.sym("s", 8)  # theta(5), z_hat, a0_hat, zeta
    u = ca.SX.sym("u", 3)  # xdot, v, F
    theta_next, z_next, a0_next, zeta_next, eps = update(s[:5], s[5], s[6], s[7], u[0], u[1], u[2])
    step = ca.Function("rec_forward_step", [s, u], [ca.vertcat(theta_next, z_next, a0_next, zeta_next),
                                                    ca.vertcat(s[5], eps)])
    return compiled_discrete_rollout(step, n, name="mr_recursive_forward")


def recursive_forward(data: DamperData, settings: ForwardModelSettings | None = None) -> RecursiveForwardRun:
    """Run the adaptive observer and normalised adaptive law (4.73-4.76) along a record (one compiled call)."""
    settings = ForwardModelSettings() if settings is None else settings
    fun = _recursive_forward_function(settings, float(data.h), data.n_samples)
    s0 = np.concatenate([settings.theta0(), [0.0, settings.a_0, 0.0]])
    states, y = evaluate(fun, s0, np.vstack([data.xdot, data.voltage, data.force]))
    theta, a_0 = states[:5], states[6]
    return RecursiveForwardRun(t=np.arange(data.n_samples) * data.h, theta=theta, a_0=a_0, z_hat=y[0],
                               force_model=y[1] + data.force, eps=y[1], estimates=theta_m_to_physical(theta, a_0))


# --------------------------------------------------------------------------------------------- inverse model
@dataclass(frozen=True)
class InverseModelFit:
    """Least-squares fit of the polynomial inverse model (4.89-4.91).

    Attributes
    ----------
    theta : ndarray (K,)
        ``h_1..h_K`` in original units.
    names : tuple of str
    exponents : list of (i, j)
        ``|xdot|^i |z|^j`` of each term.
    voltage_model : ndarray (N,)
        ``theta^T phi_C`` per sample.
    rms : float
        RMS voltage error (V).
    max_abs : float
        Largest absolute voltage error (V): an empirical ``Delta_C`` (4.33).
    """

    theta: np.ndarray
    names: tuple
    exponents: list
    voltage_model: np.ndarray = field(repr=False)
    rms: float = 0.0
    max_abs: float = 0.0


def inverse_regressor_matrix(force, xdot, z, settings: InverseModelSettings) -> np.ndarray:
    """Rows ``phi_C`` (4.91): ``|xdot|^i |z|^j F sgn(xdot)`` in the order of ``h_{i + (m+1) j + 1}``."""
    force, xdot, z = (np.asarray(a, dtype=float).ravel() for a in (force, xdot, z))
    base = force * np.sign(xdot)
    return np.column_stack([base * np.abs(xdot) ** i * np.abs(z) ** j for i, j in settings.exponents()])


def fit_inverse_model(xdot, force, voltage, z, settings: InverseModelSettings | None = None,
                      normalised: bool = False) -> InverseModelFit:
    """LS fit of ``v = theta_C^T phi_C(F, xdot, z)`` (4.89), columns scaled by the settings' scales.

    ``normalised=True`` weights each sample by ``1 / N_C`` (4.95's normalising signal): the batch problem
    whose minimiser the normalised adaptive law tends to (without leakage and robustifying term).
    """
    settings = InverseModelSettings() if settings is None else settings
    phi = inverse_regressor_matrix(force, xdot, z, settings)
    voltage = np.asarray(voltage, dtype=float).ravel()
    scales = settings.scales()
    weight = np.ones_like(voltage)
    if normalised:
        weight = 1.0 / np.sqrt(settings.c_2 + np.sum((phi / scales) ** 2, axis=1))
    coef, *_ = np.linalg.lstsq(phi / scales * weight[:, None], voltage * weight, rcond=None)
    theta = coef / scales
    model = phi @ theta
    error = model - voltage
    return InverseModelFit(theta=theta, names=tuple(f"h_{k + 1}" for k in range(theta.size)),
                           exponents=settings.exponents(), voltage_model=model,
                           rms=float(np.sqrt(np.mean(error ** 2))), max_abs=float(np.max(np.abs(error))))


@dataclass(frozen=True)
class RecursiveInverseRun:
    """The normalised inverse-model laws (4.92-4.96) run along a record.

    Attributes
    ----------
    t : ndarray (N,)
    theta : ndarray (K, N)
        ``h_1..h_K`` after each sample (original units).
    delta_c : ndarray (N,)
        ``Delta_C`` after each sample.
    eps_n : ndarray (N,)
        Normalised identification error per sample.
    z : ndarray (N,)
        Internal state (4.88, nominal ``a_0``) used at each sample.
    """

    t: np.ndarray
    theta: np.ndarray
    delta_c: np.ndarray
    eps_n: np.ndarray
    z: np.ndarray

    @property
    def diverged(self) -> bool:
        """True when an estimate became NaN or infinite."""
        return not (np.all(np.isfinite(self.theta)) and np.all(np.isfinite(self.delta_c)))


@lru_cache(maxsize=16)
def _recursive_inverse_function(settings: InverseModelSettings, h: float, n: int) -> ca.Function:
    update = _inverse_update_function(settings, h)
    k = settings.n_terms
    s = ca.SX.sym("s", k + 3)  # theta, Delta_C, z, t
    u = ca.SX.sym("u", 3)  # xdot, v, F
    theta_next, delta_next, eps_n = update(s[:k], s[k], s[k + 1], s[k + 2], u[0], u[1], u[2])
    z_next = lugre_z_next(s[k + 1], u[0], settings.a_0, h)
    step = ca.Function("rec_inverse_step", [s, u], [ca.vertcat(theta_next, delta_next, z_next, s[k + 2] + h),
                                                    ca.vertcat(s[k + 1], eps_n)])
    return compiled_discrete_rollout(step, n, name="mr_recursive_inverse")


def recursive_inverse(data: DamperData, settings: InverseModelSettings | None = None) -> RecursiveInverseRun:
    """Run the inverse-model adaptive laws (4.92-4.96) along a record (one compiled call)."""
    settings = InverseModelSettings() if settings is None else settings
    k = settings.n_terms
    fun = _recursive_inverse_function(settings, float(data.h), data.n_samples)
    s0 = np.concatenate([settings.initial_theta(), [settings.delta0, 0.0, 0.0]])
    states, y = evaluate(fun, s0, np.vstack([data.xdot, data.voltage, data.force]))
    return RecursiveInverseRun(t=np.arange(data.n_samples) * data.h, theta=states[:k], delta_c=states[k],
                               eps_n=y[1], z=y[0])
