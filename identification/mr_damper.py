"""Identification of the LuGre-type MR damper (thesis 4.9): batch least squares, the recursive forward model
with adaptive observer (4.73-4.76), and the 10-term polynomial inverse model (4.87-4.96).

Batch least squares
    The force (4.7) is linear in ``theta_M = [sigma_a, sigma_0, sigma_1 a_0, sigma_1 + sigma_2, sigma_b]``
    once the internal state ``z`` is known, and ``z`` (4.6, from 0) depends only on ``a_0`` and the
    velocity record. So the six physical parameters are found by *variable projection*: for each ``a_0``,
    ``z(a_0)`` comes from one compiled rollout and ``theta_M`` from a linear least-squares solve; the
    residual sum of squares is minimised over ``log a_0`` (a log-spaced scan, then bounded Brent). The
    physical parameters follow from 4.7 (``sigma_1 = theta_3 / a_0``, ``sigma_2 = theta_4 - sigma_1``).
    Standard deviations are ``sqrt(diag(s^2 (J^T J)^-1))``, ``s^2 = RSS / (N - 6)``, ``J`` the exact
    Jacobian of the model force with respect to the six physical parameters (CasADi AD, ``dz/da_0`` by
    the exact sensitivity of the ``z`` step).

Velocity from displacement
    The damper model holds the velocity over each sample, so the velocity of sample ``k`` is
    ``(x_{k+1} - x_k) / h`` (default ``velocity="forward"``; the last sample is dropped); this is exact
    for data simulated by :mod:`workbench.plants.mr_damper`. ``velocity="central"`` uses
    ``numpy.gradient`` (second order, no lag) for measured data.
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
from workbench.errors import InputError, require_positive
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
@dataclass(frozen=True)
class DamperData:
    """A damper record at uniform sampling.

    Attributes
    ----------
    h : float
        Sample time (s).
    xdot, voltage, force : ndarray (N,)
        Velocity (m/s), voltage (V) and force (N) per sample.
    """

    h: float
    xdot: np.ndarray
    voltage: np.ndarray
    force: np.ndarray

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return self.xdot.size


def damper_data(t, x, v, F, velocity: str = "forward") -> DamperData:
    """Validate a ``t, x, v, F`` record (s, m, V, N) and derive the velocity.

    Raises
    ------
    InputError
        Different lengths, too few samples, NaN/inf, non-increasing or non-uniform ``t``, unknown ``velocity``.
    """
    arrays = [np.asarray(a, dtype=float).ravel() for a in (t, x, v, F)]
    if len({a.size for a in arrays}) != 1:
        raise InputError(f"data: columns t, x, v, F have different lengths {[a.size for a in arrays]}")
    t, x, v, F = arrays
    if t.size < MIN_SAMPLES:
        raise InputError(f"data: {t.size} samples, need at least {MIN_SAMPLES}")
    for name, a in zip("txvF", arrays):
        if not np.all(np.isfinite(a)):
            k = int(np.flatnonzero(~np.isfinite(a))[0])
            raise InputError(f"data: column {name} has a NaN or inf value at sample {k + 1}")
    h = sampling_interval(t)
    if velocity == "forward":
        data = DamperData(h=h, xdot=np.diff(x) / h, voltage=v[:-1], force=F[:-1])
    elif velocity == "central":
        data = DamperData(h=h, xdot=np.gradient(x, h), voltage=v, force=F)
    else:
        raise InputError(f"velocity: expected 'forward' or 'central', got {velocity!r}")
    if not np.any(data.xdot > 0) or not np.any(data.xdot < 0):
        raise InputError("data: column x must move both ways (the damper's hysteresis, hence a_0, is seen only "
                         "when the velocity changes sign)")
    return data


# --------------------------------------------------------------------------------------------- z rollouts
@lru_cache(maxsize=8)
def _z_step(h: float) -> ca.Function:
    """``([z, dz/da0], xdot, a0) -> ([z+, dz+/da0], z)``: the exact step of 4.6 and its sensitivity."""
    s = ca.SX.sym("s", 2)
    xdot = ca.SX.sym("xdot")
    a0 = ca.SX.sym("a0")
    z_next = lugre_z_next(s[0], xdot, a0, h)
    zeta_next = ca.jacobian(z_next, s[0]) * s[1] + ca.jacobian(z_next, a0)
    return ca.Function("z_step", [s, xdot, a0], [ca.vertcat(z_next, zeta_next), ca.vertcat(s[0], s[1])])


@lru_cache(maxsize=16)
def _z_rollout(h: float, n: int) -> ca.Function:
    return compiled_discrete_rollout(_z_step(h), n, name="mr_z_rollout")


def internal_state(xdot, a_0: float, h: float, z0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``z`` of eq. 4.6 (exact step) at each sample and its sensitivity ``dz/da_0``, from ``z0``."""
    xdot = np.asarray(xdot, dtype=float).ravel()
    _, z = evaluate(_z_rollout(float(h), xdot.size), np.array([z0, 0.0]), xdot.reshape(1, -1), float(a_0))
    return z[0].copy(), z[1].copy()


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


# --------------------------------------------------------------------------------------------- batch LS
@dataclass(frozen=True)
class MRBatchFit:
    """Batch least-squares estimate of the LuGre-type damper (OptimizeResult-like).

    Attributes
    ----------
    x : ndarray (6,)
        ``[sigma_0, sigma_1, sigma_2, sigma_a, sigma_b, a_0]`` (:data:`PARAMETER_NAMES`).
    std : ndarray (6,)
        Standard deviations.
    cov : ndarray (6, 6)
        Covariance ``s^2 (J^T J)^-1``.
    theta_m : ndarray (5,)
        ``[sigma_a, sigma_0, sigma_1 a_0, sigma_1 + sigma_2, sigma_b]``.
    fun : float
        Residual sum of squares (N^2).
    rms : float
        Residual RMS (N).
    success : bool
    message : str
    nfev : int
        Evaluations of the projected cost (one ``z`` rollout and one linear solve each).
    nit : int
        Brent iterations.
    z : ndarray (N,)
        Internal state at the estimate.
    force_model : ndarray (N,)
        Model force at the estimate.
    """

    x: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    theta_m: np.ndarray
    fun: float
    rms: float
    success: bool
    message: str
    nfev: int
    nit: int
    z: np.ndarray = field(repr=False)
    force_model: np.ndarray = field(repr=False)
    names: tuple = PARAMETER_NAMES
    units: tuple = PARAMETER_UNITS

    @property
    def params(self) -> LuGreDamperParameters:
        """The estimate as damper parameters (raises InputError if a value is non-physical)."""
        return LuGreDamperParameters.from_vector(self.x)

    def to_json(self) -> dict:
        """Estimates and standard deviations by name."""
        return {"params": dict(zip(self.names, self.x.tolist())), "std": dict(zip(self.names, self.std.tolist())),
                "units": dict(zip(self.names, self.units)), "theta_M": self.theta_m.tolist(), "rss": self.fun,
                "rms_residual": self.rms, "success": self.success, "message": self.message, "nfev": self.nfev}


def linear_fit(z, xdot, voltage, force) -> tuple[np.ndarray, float]:
    """``theta_M`` minimising ``|F - Phi theta|^2`` for a given ``z`` (column-scaled ``lstsq``) and the RSS."""
    phi = forward_regressor_matrix(z, xdot, voltage)
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    coef, *_ = np.linalg.lstsq(phi / scale, force, rcond=None)
    theta = coef / scale
    residual = force - phi @ theta
    return theta, float(residual @ residual)


def batch_least_squares(data: DamperData, a0_bounds: tuple[float, float] = (1.0, 1.0e5), scan: int = 41,
                        xatol: float = 1e-9) -> MRBatchFit:
    """Batch least squares of the six damper parameters by variable projection over ``a_0``.

    Parameters
    ----------
    data : DamperData
        Velocity, voltage, force record (:func:`damper_data`).
    a0_bounds : (float, float)
        Search interval of ``a_0`` (1/m).
    scan : int
        Log-spaced points scanned before the Brent refinement.
    xatol : float
        Tolerance on ``log a_0``.

    Returns
    -------
    MRBatchFit
    """
    low, high = (require_positive("a0_bounds", b, "1/m") for b in a0_bounds)
    if not low < high:
        raise InputError(f"a0_bounds: expected low < high, got {a0_bounds}")
    if data.n_samples < MIN_SAMPLES:
        raise InputError(f"data: {data.n_samples} samples, need at least {MIN_SAMPLES}")
    counter = {"n": 0}

    def cost(log_a0: float) -> float:
        counter["n"] += 1
        z, _ = internal_state(data.xdot, math.exp(log_a0), data.h)
        return linear_fit(z, data.xdot, data.voltage, data.force)[1]

    grid = np.linspace(math.log(low), math.log(high), int(scan))
    values = np.array([cost(g) for g in grid])
    best = int(np.argmin(values))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    result = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": xatol, "maxiter": 200})
    log_a0 = float(result.x) if result.fun <= values[best] else float(grid[best])
    a_0 = math.exp(log_a0)
    z, zeta = internal_state(data.xdot, a_0, data.h)
    theta, rss = linear_fit(z, data.xdot, data.voltage, data.force)
    sigma_1 = theta[2] / a_0
    x = np.array([theta[1], sigma_1, theta[3] - sigma_1, theta[0], theta[4], a_0])
    phi = forward_regressor_matrix(z, data.xdot, data.voltage)
    force_model = phi @ theta
    n = data.n_samples
    jac_fun = _force_jacobian().map(n)
    (J,) = evaluate(jac_fun, z.reshape(1, -1), zeta.reshape(1, -1), data.xdot.reshape(1, -1),
                    data.voltage.reshape(1, -1), np.tile(x.reshape(-1, 1), (1, n)))
    J = np.asarray(J).reshape(n, 6)  # the map concatenates the 1 x 6 rows horizontally
    s2 = rss / max(n - 6, 1)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        success, message = True, "converged"
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.nan)
        success, message = False, "J^T J is singular: the record does not excite every parameter"
    at_bound = a_0 <= low * 1.0001 or a_0 >= high * 0.9999
    if at_bound:
        success, message = False, f"a_0 = {a_0:.4g} 1/m is at the search bound {a0_bounds}"
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    return MRBatchFit(x=x, std=std, cov=cov, theta_m=theta, fun=rss, rms=math.sqrt(rss / n), success=success,
                      message=message, nfev=counter["n"], nit=int(getattr(result, "nit", 0)), z=z,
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
