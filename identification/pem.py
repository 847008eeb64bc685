"""Grey-box prediction-error identification of physical parameters (thesis 3.5).

The model is a symbolic :class:`~workbench.plants.base.LinearStateSpaceModel`; its ZOH
discretisation and the predictor over the whole record are one CasADi Function, so the residuals and
their exact Jacobian with respect to the log-parameters (and the initial state, and the innovation
gain) come from algorithmic differentiation, compiled to C. The minimisation is
``scipy.optimize.least_squares`` (Levenberg-Marquardt) with that Jacobian.

Predictors (the ``noise_model`` setting):

* ``'output-error'``: ``y_hat`` is the simulated output; the maximum-likelihood estimator when the
  measurement noise is white (the virtual ECP 205). The one-step prediction equals the simulation.
* ``'innovations'``: the steady-state Kalman predictor ``x(k+1) = Phi x + Gamma u + K (y - C x)`` with
  ``K`` estimated (MATLAB ``greyest`` with ``DisturbanceModel='estimate'``), for coloured or
  process disturbances.

Covariance: ``cov(theta) = sigma^2 (J^T J)^-1`` with ``sigma^2 = SSE / (N - n_theta)``, propagated to
the physical parameters by ``p = exp(theta)`` (delta method); the initial state and ``K`` are
estimated jointly and their uncertainty is included in the parameters' marginal covariance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from identification.residuals import ResidualAnalysis, fit_percent, residual_analysis
from workbench.compile import compiled, evaluate
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.plants.base import LinearStateSpaceModel
from workbench.simulation import zoh_matrices

NOISE_MODELS = ("output-error", "innovations")
INITIAL_STATES = ("estimate", "zero")


@dataclass(frozen=True)
class PEMSettings:
    """Settings of :func:`pem`.

    Attributes
    ----------
    noise_model : {'output-error', 'innovations'}
        Predictor; see the module docstring.
    initial_state : {'estimate', 'zero'}
        Estimate ``x(0)`` jointly with the parameters, or assume the rig starts at rest.
    max_nfev : int
        Largest number of residual evaluations.
    tol : float
        ``ftol``, ``xtol`` and ``gtol`` of ``least_squares``.
    max_lag : int
        Largest lag of the residual tests.
    """

    noise_model: str = "output-error"
    initial_state: str = "estimate"
    max_nfev: int = 200
    tol: float = 1e-12
    max_lag: int = 25

    def __post_init__(self):
        if self.noise_model not in NOISE_MODELS:
            raise InputError(f"noise_model must be one of {', '.join(NOISE_MODELS)}, got {self.noise_model!r}")
        if self.initial_state not in INITIAL_STATES:
            raise InputError(f"initial_state must be one of {', '.join(INITIAL_STATES)}, got {self.initial_state!r}")
        if int(self.max_nfev) != self.max_nfev or self.max_nfev < 1:
            raise InputError(f"max_nfev must be a positive integer, got {self.max_nfev!r}")
        if not (0 < self.tol < 1):
            raise InputError(f"tol must be in (0, 1), got {self.tol!r}")
        if int(self.max_lag) != self.max_lag or self.max_lag < 1:
            raise InputError(f"max_lag must be a positive integer, got {self.max_lag!r}")


@dataclass
class PEMResult:
    """Outcome of :func:`pem`, shaped like ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    x : ndarray
        Estimated physical parameters, in ``names`` order.
    std : ndarray
        Their standard deviations.
    cov : ndarray
        Their covariance matrix.
    names, units : tuple of str
        Parameter names and units.
    x0 : ndarray
        Estimated (or assumed) initial state.
    K : ndarray or None
        Innovation gain (``noise_model='innovations'``).
    fun : float
        Final cost ``SSE / (2 N)``.
    sigma2 : float
        Residual variance ``SSE / (N - n_theta)``.
    success : bool
        Whether the solver converged *and* the covariance is finite.
    status : int
        ``least_squares`` status.
    message : str
        Solver message, or why the estimate is not to be trusted.
    nfev, njev : int
        Residual and Jacobian evaluations.
    fit_simulation, fit_prediction : float
        NRMSE fit (%) of the simulated and of the one-step predicted output.
    residuals : ndarray
        One-step prediction errors.
    analysis : ResidualAnalysis
        Whiteness and input-independence tests.
    initial : ndarray
        Starting parameters.
    n_samples : int
        N.
    """

    x: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]
    x0: np.ndarray
    K: np.ndarray | None
    fun: float
    sigma2: float
    success: bool
    status: int
    message: str
    nfev: int
    njev: int
    fit_simulation: float
    fit_prediction: float
    residuals: np.ndarray = field(repr=False)
    analysis: ResidualAnalysis = field(repr=False)
    initial: np.ndarray = field(repr=False)
    n_samples: int = 0
    settings: PEMSettings = field(default_factory=PEMSettings)

    @property
    def params(self) -> dict[str, float]:
        """Estimates by name."""
        return dict(zip(self.names, self.x.tolist()))

    @property
    def correlation(self) -> np.ndarray:
        """Correlation matrix of the estimates."""
        d = np.sqrt(np.diag(self.cov))
        return self.cov / np.outer(d, d)

    def to_json(self) -> dict:
        """The JSON written by ``workbench identify``."""
        finite = lambda v: float(v) if math.isfinite(v) else None
        return {
            "params": {n: float(v) for n, v in zip(self.names, self.x)},
            "std": {n: finite(v) for n, v in zip(self.names, self.std)},
            "units": dict(zip(self.names, self.units)),
            "correlation": [[finite(v) for v in row] for row in self.correlation],
            "initial_state": self.x0.tolist(),
            "innovation_gain": None if self.K is None else self.K.tolist(),
            "fit_percent": finite(self.fit_simulation),
            "fit_percent_simulation": finite(self.fit_simulation),
            "fit_percent_one_step_prediction": finite(self.fit_prediction),
            "noise_model": self.settings.noise_model,
            "initial_params": {n: float(v) for n, v in zip(self.names, self.initial)},
            "cost": self.fun,
            "noise_variance": self.sigma2,
            "n_samples": self.n_samples,
            "residual_tests": self.analysis.summary(),
            "success": bool(self.success),
            "status": int(self.status),
            "message": self.message,
            "nfev": self.nfev,
            "njev": self.njev,
        }

    def report(self) -> str:
        """Human-readable report (the estimates only when the solver succeeded)."""
        lines = [f"prediction-error identification, {self.n_samples} samples, noise model {self.settings.noise_model}"]
        if not self.success:
            lines.append(f"FAILED (status {self.status}): {self.message}")
            lines.append("no estimates are reported; check the data, or pass --initial guesses")
            return "\n".join(lines)
        lines.append(f"converged (status {self.status}) in {self.nfev} evaluations: {self.message}")
        lines.append(f"{'parameter':<10}{'estimate':>14}{'std':>12}{'rel. std':>10}  unit")
        for name, value, sd, unit in zip(self.names, self.x, self.std, self.units):
            lines.append(f"{name:<10}{value:>14.5e}{sd:>12.3e}{100 * sd / abs(value):>9.2f}%  {unit}")
        lines.append(f"fit (simulation) {self.fit_simulation:.2f} %, fit (one-step prediction) {self.fit_prediction:.2f} %")
        a = self.analysis
        lines.append(f"residual whiteness p = {a.whiteness_p_value:.3g} ({'white' if a.white else 'NOT white'}), "
                     f"input independence p = {a.independence_p_value:.3g} "
                     f"({'independent' if a.independent else 'NOT independent'}) at alpha = {a.alpha}")
        return "\n".join(lines)


@lru_cache(maxsize=16)
def _residual_function(model: LinearStateSpaceModel, Ts: float, n: int, noise_model: str, estimate_x0: bool):
    """Compiled ``(z, u, y) -> (e, de/dz, y_sim)`` over a record of ``n`` samples.

    ``z = [log p, x0 (if estimated), K (if innovations)]``. The predictor matrices
    ``m(z) = (Phi, Gamma, C, D, K)`` and their Jacobian ``dm/dz`` are evaluated once; each sample then
    propagates the state and its sensitivity ``S = dx/dz`` with the step's exact partial derivatives,
    ``S+ = (d step/dx) S + (d step/dm) dm/dz``. Written this way the generated C is a loop whose size
    does not depend on ``n``, and the Jacobian costs one pass over the data.
    Only the per-sample loop is compiled (:func:`_compiled_chunk`); the set-up runs in CasADi's
    virtual machine once per evaluation.
    """
    nx, n_p = model.nx, model.np
    log_p = ca.SX.sym("log_p", n_p)
    x0 = ca.SX.sym("x0", nx) if estimate_x0 else ca.SX.zeros(nx)
    gain = ca.SX.sym("K", nx) if noise_model == "innovations" else ca.SX.zeros(nx)
    z = ca.vertcat(*([log_p] + ([x0] if estimate_x0 else []) + ([gain] if noise_model == "innovations" else [])))
    nz = z.numel()
    p = ca.exp(log_p)
    phi, gamma = zoh_matrices(model, Ts)(p)
    _, _, c_row, d_row = model.matrices(p)
    mats = ca.vertcat(ca.vec(phi), ca.vec(gamma), ca.vec(c_row), ca.vec(d_row), gain, x0)
    setup = ca.Function("setup", [z], [mats, ca.jacobian(mats, z)])

    # One predictor step in terms of the flattened matrices m.
    nm = mats.numel()
    m = ca.SX.sym("m", nm)
    sizes = np.cumsum([0, nx * nx, nx, nx, 1, nx])
    Ps = ca.reshape(m[sizes[0]:sizes[1]], nx, nx)
    Gs, Cs = m[sizes[1]:sizes[2]], ca.reshape(m[sizes[2]:sizes[3]], 1, nx)
    Ds, Ks = m[sizes[3]:sizes[4]], m[sizes[4]:sizes[5]]
    x = ca.SX.sym("x", nx)
    S = ca.SX.sym("S", nx, nz)
    dm = ca.SX.sym("dm", nm, nz)
    u = ca.SX.sym("u")
    y = ca.SX.sym("y")
    y_hat = Cs @ x + Ds * u
    e = y - y_hat
    x_next = Ps @ x + Gs * u + Ks * e
    de = ca.jacobian(e, x) @ S + ca.jacobian(e, m) @ dm
    S_next = ca.jacobian(x_next, x) @ S + ca.jacobian(x_next, m) @ dm
    step = ca.Function("step", [ca.vertcat(x, ca.vec(S)), ca.vertcat(u, y), m, ca.vec(dm)],
                       [ca.vertcat(x_next, ca.vec(S_next)), ca.vertcat(e, de.T, y_hat)])
    sim_step = ca.Function("sim_step", [x, u, m], [Ps @ x + Gs * u, y_hat])

    # The loop over samples is compiled once per model, in chunks of CHUNK samples; a record is
    # padded to whole chunks (padding lies after the data, so it cannot change their residuals).
    chunk = _compiled_chunk(step, sim_step, nx, nz, nm)
    n_chunks = -(-n // CHUNK)
    zm = ca.MX.sym("z", nz)
    um = ca.MX.sym("u", 1, n)
    ym = ca.MX.sym("y", 1, n)
    pad = ca.MX.zeros(1, n_chunks * CHUNK - n)
    u_chunks = ca.reshape(ca.horzcat(um, pad), CHUNK, n_chunks)
    y_chunks = ca.reshape(ca.horzcat(ym, pad), CHUNK, n_chunks)
    mats_m, dmats_m = setup(zm)
    x0_m = mats_m[nm - nx:]
    S0 = dmats_m[nm - nx:, :]
    _, _, out, y_sim = chunk.mapaccum("records", n_chunks, [0, 1], [0, 1])(
        ca.vertcat(x0_m, ca.vec(S0)), x0_m, u_chunks, y_chunks, mats_m, ca.vec(dmats_m))
    out = ca.reshape(out, 2 + nz, n_chunks * CHUNK)[:, :n]  # rows: e, de/dz, y_hat
    y_sim = ca.reshape(y_sim, 1, n_chunks * CHUNK)[:, :n]
    return ca.Function("pem_residuals", [zm, um, ym], [out[0, :].T, out[1:1 + nz, :].T, y_sim],
                       ["z", "u", "y"], ["e", "jac", "y_sim"])


CHUNK = 500


@lru_cache(maxsize=16)
def _compiled_chunk(step: ca.Function, sim_step: ca.Function, nx: int, nz: int, nm: int) -> ca.Function:
    """``CHUNK`` predictor and simulation steps as one compiled Function."""
    xS = ca.MX.sym("xS", nx + nx * nz)
    xs = ca.MX.sym("xs", nx)
    u = ca.MX.sym("u", CHUNK, 1)
    y = ca.MX.sym("y", CHUNK, 1)
    m = ca.MX.sym("m", nm)
    dm = ca.MX.sym("dm", nm * nz)
    xS_all, out = step.mapaccum("predict", CHUNK)(xS, ca.vertcat(u.T, y.T), m, dm)
    xs_all, y_sim = sim_step.mapaccum("simulate", CHUNK)(xs, u.T, m)
    fun = ca.Function("pem_chunk", [xS, xs, u, y, m, dm],
                      [xS_all[:, CHUNK - 1], xs_all[:, CHUNK - 1], ca.vec(out), y_sim.T],
                      ["xS", "xs", "u", "y", "m", "dm"], ["xS_next", "xs_next", "out", "y_sim"])
    return compiled(fun)


def validate_record(data: ExperimentData, n_params: int) -> None:
    """Reject records PEM cannot use: too short for the parameter count, or carrying no signal."""
    if data.n_samples < 10 * n_params:
        raise InputError(f"data: {data.n_samples} samples are too few for {n_params} parameters "
                         f"(need at least {10 * n_params})")
    if np.ptp(data.u) == 0:
        raise InputError("column u: the input is constant, so the data carry no information on the dynamics")
    if np.ptp(data.y) == 0:
        raise InputError("column y: the output is constant, so the data carry no information on the dynamics")


def pem(model: LinearStateSpaceModel, data: ExperimentData, initial, settings: PEMSettings | None = None) -> PEMResult:
    """Prediction-error estimate of the physical parameters of ``model`` from ``data``.

    Parameters
    ----------
    model : LinearStateSpaceModel
        Grey-box structure (e.g. :func:`workbench.plants.torsional.two_mass_model`).
    data : ExperimentData
        Input ``u`` and measured output ``y``.
    initial : array_like or parameter dataclass
        Starting physical parameters (positive).
    settings : PEMSettings, optional
        Predictor, initial-state handling and tolerances.

    Returns
    -------
    PEMResult

    Notes
    -----
    Parameters are estimated as ``theta = log p``, which keeps them positive and scales a problem
    whose parameters span four decades (1e-3 kg m^2 inertias beside a 0.8 rad/(N m) compliance).
    """
    settings = settings or PEMSettings()
    p0 = initial.vector() if hasattr(initial, "vector") else np.asarray(initial, dtype=float).ravel()
    if p0.size != model.np:
        raise InputError(f"initial: {model.name} has {model.np} parameters, got {p0.size}")
    if not np.all(np.isfinite(p0) & (p0 > 0)):
        bad = model.param_names[int(np.flatnonzero(~(np.isfinite(p0) & (p0 > 0)))[0])]
        raise InputError(f"initial {bad} must be a finite positive number")
    n_extra = (model.nx if settings.initial_state == "estimate" else 0) + (model.nx if settings.noise_model == "innovations" else 0)
    validate_record(data, model.np + n_extra)
    fun = _residual_function(model, float(data.Ts), data.n_samples, settings.noise_model,
                             settings.initial_state == "estimate")
    u, y = data.u[None, :], data.y[None, :]
    z0 = np.concatenate([np.log(p0), np.zeros(n_extra)])
    if settings.initial_state == "estimate":
        if model.state_names[0] == model.output_names[0]:
            z0[model.np] = data.y[0]  # the output is the first state: start from the first sample

    last = {}

    def evaluated(z):  # least_squares asks for residuals and Jacobian at the same points: evaluate once
        key = z.tobytes()
        if key not in last:
            last.clear()
            last[key] = evaluate(fun, z, u, y)
        return last[key]

    def residuals(z):
        return evaluated(z)[0].ravel()

    def jacobian(z):
        return evaluated(z)[1]

    solution = least_squares(residuals, z0, jac=jacobian, method="lm", x_scale="jac",
                             ftol=settings.tol, xtol=settings.tol, gtol=settings.tol, max_nfev=settings.max_nfev)
    return _result(model, data, settings, fun, solution, p0)


def _result(model, data, settings, fun, solution, p0) -> PEMResult:
    n, n_z = data.n_samples, solution.x.size
    e, jac, y_sim = evaluate(fun, solution.x, data.u[None, :], data.y[None, :])
    e = e.ravel()
    sse = float(e @ e)
    sigma2 = sse / max(n - n_z, 1)
    p = np.exp(solution.x[: model.np])
    message = solution.message
    try:
        cov_z = sigma2 * np.linalg.inv(jac.T @ jac)
        cov_p = cov_z[: model.np, : model.np] * np.outer(p, p)
        std = np.sqrt(np.diag(cov_p))
        covariance_ok = bool(np.all(np.isfinite(std)))
    except np.linalg.LinAlgError:
        cov_p = np.full((model.np, model.np), np.nan)
        std = np.full(model.np, np.nan)
        covariance_ok = False
    if not covariance_ok:
        message += "; the Jacobian is rank deficient: the parameters are not identifiable from these data"
    success = bool(solution.success and covariance_ok and np.all(np.isfinite(p)))
    offset = model.np
    x0 = np.zeros(model.nx)
    if settings.initial_state == "estimate":
        x0 = solution.x[offset: offset + model.nx]
        offset += model.nx
    gain = solution.x[offset: offset + model.nx] if settings.noise_model == "innovations" else None
    y_pred = data.y - e
    return PEMResult(
        x=p, std=std, cov=cov_p, names=model.param_names, units=model.param_units, x0=np.array(x0), K=gain,
        fun=sse / (2 * n), sigma2=sigma2, success=success, status=int(solution.status), message=message,
        nfev=int(solution.nfev), njev=int(solution.njev or 0),
        fit_simulation=fit_percent(data.y, y_sim.ravel()), fit_prediction=fit_percent(data.y, y_pred),
        residuals=e, analysis=residual_analysis(e, data.u, settings.max_lag), initial=np.asarray(p0, dtype=float),
        n_samples=n, settings=settings,
    )


def simulate_estimate(result: PEMResult, model: LinearStateSpaceModel, data: ExperimentData) -> np.ndarray:
    """Simulated output of the estimated model on ``data``'s input from the estimated ``x(0)`` (``compare``)."""
    fun = _residual_function(model, float(data.Ts), data.n_samples, "output-error", True)
    z = np.concatenate([np.log(result.x), result.x0])
    return evaluate(fun, z, data.u[None, :], data.y[None, :])[2].ravel()
