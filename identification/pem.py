"""Grey-box prediction-error identification of physical parameters (thesis 3.5).

The model is a symbolic :class:`~workbench.plants.base.LinearStateSpaceModel`; its discretisation
(``intersample``: ``'zoh'``, the input held over each sample as a DAC does, or ``'foh'``, the input
interpolated linearly between samples as python-control's ``forced_response`` and MATLAB's
``InterSample='foh'`` assume; :func:`foh_matrices`) and the predictor over the whole record are one CasADi Function, so the residuals and
their exact Jacobian with respect to the log-parameters (and the initial state, and the innovation
gain) come from algorithmic differentiation, compiled to C. The minimisation is
``scipy.optimize.least_squares`` (Levenberg-Marquardt) with that Jacobian.

Predictors (the ``noise_model`` setting):

* ``'output-error'``: ``y_hat`` is the simulated output; the maximum-likelihood estimator when the
  measurement noise is white (the virtual ECP 205). The one-step prediction equals the simulation.
* ``'innovations'``: the steady-state Kalman predictor ``x(k+1) = Phi x + Gamma u + K (y - C x)`` with
  ``K`` estimated (MATLAB ``greyest`` with ``DisturbanceModel='estimate'``), for process (torque)
  disturbances. ``K`` is parametrised by the reflection coefficients ``tanh(eta)`` of the predictor's
  characteristic polynomial (:func:`stable_observer_gain`), so every predictor visited is stable; it
  starts from the output-error estimate with ``K = 0``.

Covariance: ``cov(theta) = sigma^2 (J^T J)^-1`` with ``sigma^2 = SSE / (N - n_theta)`` (``classical``,
valid when the prediction errors are white), and the Newey-West sandwich ``(J^T J)^-1 S (J^T J)^-1``
(``robust``, :func:`identification.covariance.newey_west_covariance`, valid for coloured residuals), both
propagated to the physical parameters by ``p = exp(theta)`` (delta method); the initial state and ``K``
are estimated jointly and their uncertainty is included in the parameters' marginal covariance. The
reported ``std`` is the classical one when the residual tests pass and the robust one when they fail
(``PEMResult.covariance`` says which). Under a wrong structure the estimate is biased and neither
covers the truth: such a result is not validated (:mod:`identification.verdict`).

Verdict: ``converged`` is the solver's convergence with a finite covariance; ``validated`` needs white
prediction errors independent of the input at ``alpha = 0.01`` (or a fit to rounding error on
noise-free data); ``success`` is both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from identification.covariance import newey_west_covariance
from identification.residuals import ResidualAnalysis, fit_percent, residual_analysis
from identification.verdict import VALIDATION_ALPHA, Verdict, residual_checks, verdict
from workbench.compile import compiled, evaluate
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.plants.base import LinearStateSpaceModel
from workbench.simulation import zoh_matrices

NOISE_MODELS = ("output-error", "innovations")
INITIAL_STATES = ("estimate", "zero")
INTERSAMPLE = ("zoh", "foh")
EXACT_FIT = 1e-6  # residual RMS relative to the output's spread below which the record is noise-free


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
    intersample : {'zoh', 'foh'}
        The input between samples: held (a DAC, the default) or linearly interpolated.
    alpha : float
        Level of the residual tests (:data:`identification.verdict.VALIDATION_ALPHA`).
    """

    noise_model: str = "output-error"
    initial_state: str = "estimate"
    max_nfev: int = 200
    tol: float = 1e-12
    max_lag: int = 25
    intersample: str = "zoh"
    alpha: float = VALIDATION_ALPHA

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
        if self.intersample not in INTERSAMPLE:
            raise InputError(f"intersample must be one of {', '.join(INTERSAMPLE)}, got {self.intersample!r}")
        if not (0 < self.alpha < 1):
            raise InputError(f"alpha must be in (0, 1), got {self.alpha!r}")


@dataclass
class PEMResult:
    """Outcome of :func:`pem`, shaped like ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    x : ndarray
        Estimated physical parameters, in ``names`` order.
    std : ndarray
        Their standard deviations from ``cov``.
    cov : ndarray
        Their covariance matrix: ``cov_classical`` when the residual tests pass, else ``cov_robust``.
    covariance : str
        Which: ``'classical'`` or ``'robust (Newey-West HAC ..., L = ..)'``.
    cov_classical, cov_robust : ndarray
        ``sigma^2 (J^T J)^-1`` and the Newey-West sandwich (see the module notes).
    bandwidth : int
        Bartlett lag window ``L`` of the sandwich (samples).
    noise_level : dict or None
        The noise-level F test, when the caller ran one (:func:`identification.two_mass.noise_level_test`).
    names, units : tuple of str
        Parameter names and units.
    x0 : ndarray
        Estimated (or assumed) initial state of the predictor (for ``'foh'``, of ``x - Lambda u``,
        see :func:`foh_matrices`).
    K : ndarray or None
        Innovation gain (``noise_model='innovations'``).
    fun : float
        Final cost ``SSE / (2 N)``.
    sigma2 : float
        Residual variance ``SSE / (N - n_theta)``.
    converged : bool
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
    settings : PEMSettings
        Settings used.
    verdict : Verdict
        ``converged``, ``validated`` and the warnings (:mod:`identification.verdict`).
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
    converged: bool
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
    verdict: Verdict = field(default_factory=lambda: Verdict(False, False))
    covariance: str = "classical"
    cov_classical: np.ndarray | None = field(default=None, repr=False)
    cov_robust: np.ndarray | None = field(default=None, repr=False)
    bandwidth: int = 0
    noise_level: dict | None = None

    @property
    def success(self) -> bool:
        """Converged and validated: an estimate we can vouch for."""
        return bool(self.converged and self.verdict.validated)

    @property
    def validated(self) -> bool:
        """The validation checks passed."""
        return bool(self.verdict.validated)

    @property
    def warnings(self) -> list[str]:
        """Each failed check and each doubt, in words."""
        return list(self.verdict.warnings)

    @property
    def std_classical(self) -> np.ndarray:
        """Standard deviations from ``sigma^2 (J^T J)^-1`` (white residuals)."""
        return np.sqrt(np.diag(self.cov_classical)) if self.cov_classical is not None else self.std

    @property
    def std_robust(self) -> np.ndarray:
        """Standard deviations from the Newey-West sandwich (coloured residuals)."""
        return np.sqrt(np.diag(self.cov_robust)) if self.cov_robust is not None else np.full(self.x.size, np.nan)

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
        by_name = lambda values: {n: finite(v) for n, v in zip(self.names, values)}
        return {
            "params": {n: float(v) for n, v in zip(self.names, self.x)},
            "std": by_name(self.std),
            "std_covariance": self.covariance,
            "std_classical": by_name(self.std_classical),
            "std_robust": by_name(self.std_robust),
            "units": dict(zip(self.names, self.units)),
            "correlation": [[finite(v) for v in row] for row in self.correlation],
            "initial_state": self.x0.tolist(),
            "innovation_gain": None if self.K is None else self.K.tolist(),
            "fit_percent": finite(self.fit_simulation),
            "fit_percent_simulation": finite(self.fit_simulation),
            "fit_percent_one_step_prediction": finite(self.fit_prediction),
            "noise_model": self.settings.noise_model,
            "intersample": self.settings.intersample,
            "initial_params": {n: float(v) for n, v in zip(self.names, self.initial)},
            "cost": self.fun,
            "noise_variance": self.sigma2,
            "n_samples": self.n_samples,
            "residual_tests": self.analysis.summary(),
            "noise_level_test": self.noise_level,
            **self.verdict.to_json(),
            "status": int(self.status),
            "message": self.message,
            "nfev": self.nfev,
            "njev": self.njev,
        }

    def report(self) -> str:
        """Human-readable report (the estimates only when the solver succeeded)."""
        lines = [f"prediction-error identification, {self.n_samples} samples, noise model {self.settings.noise_model}, "
                 f"inter-sample {self.settings.intersample}"]
        if not self.converged:
            lines.append(f"FAILED (status {self.status}): {self.message}")
            lines.append("no estimates are reported; check the data, or pass --initial guesses")
            return "\n".join(lines)
        lines.append(f"converged (status {self.status}) in {self.nfev} evaluations: {self.message}")
        lines.append(f"std: {self.covariance} covariance")
        lines.append(f"{'parameter':<10}{'estimate':>14}{'std':>12}{'rel. std':>10}  unit")
        for name, value, sd, unit in zip(self.names, self.x, self.std, self.units):
            lines.append(f"{name:<10}{value:>14.5e}{sd:>12.3e}{100 * sd / abs(value):>9.2f}%  {unit}")
        lines.append(f"fit (simulation) {self.fit_simulation:.2f} %, fit (one-step prediction) {self.fit_prediction:.2f} %")
        a = self.analysis
        lines.append(f"residual whiteness p = {a.whiteness_p_value:.3g} ({'white' if a.white else 'NOT white'}), "
                     f"input independence p = {a.independence_p_value:.3g} "
                     f"({'independent' if a.independent else 'NOT independent'}) at alpha = {a.alpha}")
        lines.append(self.verdict.report())
        return "\n".join(lines)


def step_up(reflection) -> list:
    """Monic polynomial ``[1, a_1, ..., a_n]`` from reflection coefficients (Levinson step-up).

    All roots lie strictly inside the unit circle exactly when every ``|k_m| < 1``
    (Schur-Cohn), so ``k = tanh(eta)`` parametrises every stable monic polynomial.
    """
    a = [1]
    for m in range(reflection.numel() if hasattr(reflection, "numel") else len(reflection)):
        k = reflection[m]
        a = [a[j] + k * a[m + 1 - j] if 0 < j <= m else a[j] for j in range(m + 1)] + [k]
        a[0] = 1
    return a


def step_down(a) -> np.ndarray:
    """Inverse of :func:`step_up` for a numeric monic polynomial with roots inside the unit circle."""
    a = [float(v) for v in a]
    reflection = []
    while len(a) > 1:
        k = a[-1]
        if abs(k) >= 1:
            raise InputError("step_down: the polynomial has roots on or outside the unit circle")
        m = len(a) - 1
        reflection.append(k)
        a = [1.0] + [(a[j] - k * a[m - j]) / (1 - k * k) for j in range(1, m)]
    return np.array(reflection[::-1])


def stable_observer_gain(phi, c_row, reflection):
    """Innovation gain ``K`` placing the eigenvalues of ``Phi - K C`` at the roots of ``step_up(reflection)``.

    Ackermann's formula ``K = p(Phi) O^-1 e_n`` with ``O`` the observability matrix. Estimating the
    reflection coefficients instead of ``K`` keeps every predictor the optimiser visits stable; an
    unconstrained ``K`` drifts to unstable predictors that over-fit finite records.
    """
    nx = phi.shape[0]
    a = step_up(reflection)
    rows = [c_row]
    for _ in range(nx - 1):
        rows.append(rows[-1] @ phi)
    observability = ca.vertcat(*rows)
    power = ca.SX.eye(nx)
    polynomial = a[nx] * ca.SX.eye(nx)
    for j in range(nx - 1, -1, -1):
        power = power @ phi
        polynomial = polynomial + a[j] * power
    e_n = ca.DM.zeros(nx, 1)
    e_n[nx - 1] = 1
    return polynomial @ ca.solve(observability, e_n)


@lru_cache(maxsize=16)
def foh_matrices(model: LinearStateSpaceModel, Ts: float, squarings: int = 10, order: int = 8) -> ca.Function:
    """First-order-hold (linearly interpolated input) discretisation ``(p) -> (Phi, Gamma0, Lambda)``.

    For ``u(t) = u_k + (u_{k+1} - u_k) s / Ts`` over ``s in [0, Ts]`` the exact update is
    ``x_{k+1} = Phi x_k + (Gamma0 - Lambda) u_k + Lambda u_{k+1}`` with ``Phi = e^{A Ts}``,
    ``Gamma0 = int_0^Ts e^{A s} ds B`` and ``Lambda = int_0^Ts e^{A (Ts - s)} B s / Ts ds``: the first
    rows of ``expm([[A, B, 0], [0, 0, 1/Ts], [0, 0, 0]] Ts)`` (Franklin, Powell and Workman, *Digital
    Control of Dynamic Systems*, 3rd ed., 6.3.2). The exponential is a Taylor polynomial of ``order``
    on ``Ts / 2**squarings``, squared ``squarings`` times: symbolic in ``p``, so differentiable.
    In the state ``xi = x - Lambda u`` the update is causal,
    ``xi_{k+1} = Phi xi_k + (Gamma0 - Lambda + Phi Lambda) u_k`` and ``y_k = C xi_k + (D + C Lambda) u_k``:
    the predictor runs on ``xi`` (MATLAB ``c2d(..., 'foh')`` form).
    """
    p = ca.SX.sym("p", model.np)
    A, B, _, _ = model.matrices(p)
    nx, nu = model.nx, model.nu
    if nu != 1:
        raise InputError(f"model: foh_matrices handles one input; {model.name} has {nu}")
    M = ca.SX.zeros(nx + 2, nx + 2)
    M[:nx, :nx] = A
    M[:nx, nx] = B
    M[nx, nx + 1] = 1.0 / Ts
    h = Ts / 2**squarings
    E = ca.SX.eye(nx + 2)
    term = ca.SX.eye(nx + 2)
    for k in range(1, order + 1):
        term = term @ M * (h / k)
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return ca.Function("foh", [p], [E[:nx, :nx], E[:nx, nx], E[:nx, nx + 1]], ["p"], ["Phi", "Gamma0", "Lambda"])


def discrete_matrices(model: LinearStateSpaceModel, Ts: float, intersample: str, p):
    """``Phi, Gamma, C, D`` of the causal discrete model for the inter-sample behaviour (see :func:`foh_matrices`)."""
    _, _, c_row, d_row = model.matrices(p)
    if intersample == "zoh":
        phi, gamma = zoh_matrices(model, Ts)(p)
        return phi, gamma, c_row, d_row
    phi, gamma0, lam = foh_matrices(model, Ts)(p)
    return phi, gamma0 - lam + phi @ lam, c_row, d_row + c_row @ lam


@lru_cache(maxsize=16)
def _residual_function(model: LinearStateSpaceModel, Ts: float, n: int, noise_model: str, estimate_x0: bool,
                       intersample: str = "zoh"):
    """Compiled ``(z, u, y) -> (e, de/dz, y_sim, K)`` over a record of ``n`` samples.

    ``z = [log p, x0 (if estimated), eta (if innovations)]``; the innovation gain ``K`` is the output
    ``K`` (see :func:`stable_observer_gain`). The predictor matrices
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
    eta = ca.SX.sym("eta", nx) if noise_model == "innovations" else None
    z = ca.vertcat(*([log_p] + ([x0] if estimate_x0 else []) + ([eta] if eta is not None else [])))
    nz = z.numel()
    p = ca.exp(log_p)
    phi, gamma, c_row, d_row = discrete_matrices(model, Ts, intersample, p)
    gain = ca.SX.zeros(nx) if eta is None else stable_observer_gain(phi, c_row, ca.tanh(eta))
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
    gain_m = ca.Function("gain", [z], [gain])(zm)
    return ca.Function("pem_residuals", [zm, um, ym], [out[0, :].T, out[1:1 + nz, :].T, y_sim, gain_m],
                       ["z", "u", "y"], ["e", "jac", "y_sim", "K"])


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
    if model.nu != 1 or model.ny != 1:
        raise InputError(f"model: pem handles single-input single-output models; {model.name} has "
                         f"{model.nu} inputs and {model.ny} outputs")
    p0 = initial.vector() if hasattr(initial, "vector") else np.asarray(initial, dtype=float).ravel()
    if p0.size != model.np:
        raise InputError(f"initial: {model.name} has {model.np} parameters, got {p0.size}")
    if not np.all(np.isfinite(p0) & (p0 > 0)):
        bad = model.param_names[int(np.flatnonzero(~(np.isfinite(p0) & (p0 > 0)))[0])]
        raise InputError(f"initial {bad} must be a finite positive number")
    n_extra = (model.nx if settings.initial_state == "estimate" else 0) + (model.nx if settings.noise_model == "innovations" else 0)
    validate_record(data, model.np + n_extra)
    estimate_x0 = settings.initial_state == "estimate"
    z0 = np.log(p0)
    if estimate_x0:
        x0_guess = np.zeros(model.nx)
        if model.state_names[0] == model.output_names[0]:
            x0_guess[0] = data.y[0]  # the output is the first state: start from the first sample
        z0 = np.concatenate([z0, x0_guess])
    if settings.noise_model == "innovations":
        # Two stages, as is usual for innovations models: the output-error fit, then K from K = 0.
        # K = 0 puts the predictor's poles at the plant's, so eta starts at their reflection coefficients.
        first = pem(model, data, p0, replace(settings, noise_model="output-error"))
        phi = np.array(zoh_matrices(model, float(data.Ts))(first.x)[0])
        reflection = np.clip(step_down(np.real(np.poly(np.linalg.eigvals(phi)))), -0.999999, 0.999999)
        z0 = np.concatenate([np.log(first.x), first.x0 if estimate_x0 else [], np.arctanh(reflection)])
    fun = _residual_function(model, float(data.Ts), data.n_samples, settings.noise_model, estimate_x0,
                             settings.intersample)
    solution = _least_squares(fun, z0, data, settings)
    return _result(model, data, settings, fun, solution, p0)


def _least_squares(fun, z0, data, settings):
    u, y = data.u[None, :], data.y[None, :]
    last = {}

    def evaluated(z):  # least_squares asks for residuals and Jacobian at the same points: evaluate once
        key = z.tobytes()
        if key not in last:
            last.clear()
            last[key] = evaluate(fun, z, u, y)
        return last[key]

    return least_squares(lambda z: evaluated(z)[0].ravel(), z0, jac=lambda z: evaluated(z)[1], method="lm",
                         x_scale="jac", ftol=settings.tol, xtol=settings.tol, gtol=settings.tol,
                         max_nfev=settings.max_nfev)


BOUNDARY = 1 - 1e-6  # |reflection coefficient| beyond which the innovations predictor is degenerate
RANK_TOLERANCE = 1e-9  # smallest singular value of the scaled Jacobian, relative to the largest


def _bread(jac: np.ndarray) -> tuple[np.ndarray, float]:
    """``(J^T J)^-1`` through the SVD of the column-scaled ``J``, and its rank measure.

    Returns the inverse (NaN when ``J`` is numerically rank deficient) and the ratio of the
    smallest to the largest singular value of the scaled Jacobian.
    """
    scale = np.linalg.norm(jac, axis=0)
    scale[scale == 0] = 1.0
    _, singular, vt = np.linalg.svd(jac / scale, full_matrices=False)
    ratio = float(singular[-1] / singular[0]) if singular[0] > 0 else 0.0
    if ratio < RANK_TOLERANCE:
        return np.full((jac.shape[1],) * 2, np.nan), ratio
    inverse = (vt.T / singular**2) @ vt
    return inverse / np.outer(scale, scale), ratio


MODEL_HINT = ("more masses (a resonance the two-mass model lacks), friction, or a noise model "
              "(--noise-model innovations)")
INPUT_HINT = ("the inter-sample behaviour of the input (--intersample foh for a linearly interpolated input), "
              "a delay, or more masses")


def pem_verdict(converged: bool, analysis: ResidualAnalysis, exact: bool, doubts=(), model_hint: str = MODEL_HINT,
                input_hint: str = INPUT_HINT) -> Verdict:
    """The :class:`~identification.verdict.Verdict` of a PEM fit from its residual tests.

    A record fitted to rounding error (``exact``: residual RMS below :data:`EXACT_FIT` of the output's
    spread) is explained by the model: its residuals are round-off, whose tests mean nothing.
    """
    if exact:
        checks = {"exact_fit": (True, "")}
    else:
        checks = residual_checks(analysis, model_hint, input_hint)
    return verdict(converged, checks, doubts)


def _result(model, data, settings, fun, solution, p0) -> PEMResult:
    n, n_z = data.n_samples, solution.x.size
    e, jac, y_sim, gain = evaluate(fun, solution.x, data.u[None, :], data.y[None, :])
    e = e.ravel()
    sse = float(e @ e)
    sigma2 = sse / max(n - n_z, 1)
    p = np.exp(solution.x[: model.np])
    message = solution.message
    bread, rank_ratio = _bread(jac)
    to_p = np.outer(p, p)
    cov_classical = (sigma2 * bread)[: model.np, : model.np] * to_p
    if np.all(np.isfinite(bread)):
        cov_z_robust, bandwidth = newey_west_covariance(jac, e, bread)
        cov_robust = cov_z_robust[: model.np, : model.np] * to_p
    else:
        cov_robust, bandwidth = np.full_like(cov_classical, np.nan), 0
    std = np.sqrt(np.diag(cov_classical))
    trusted = bool(np.all(np.isfinite(std)))
    if not trusted:
        message += (f"; the Jacobian is numerically rank deficient (singular value ratio {rank_ratio:.1e}): "
                    "the parameters are not identifiable from these data")
    offset = model.np
    x0 = np.zeros(model.nx)
    if settings.initial_state == "estimate":
        x0 = solution.x[offset: offset + model.nx]
        offset += model.nx
    gain = gain.ravel() if settings.noise_model == "innovations" else None
    if gain is not None:
        reflection = np.tanh(solution.x[-model.nx:])
        if np.max(np.abs(reflection)) > BOUNDARY:
            trusted = False
            message = solution.message + (f"; the innovations predictor went to the stability boundary (largest |reflection "
                        f"coefficient| {np.max(np.abs(reflection)):.7f}): the data show no disturbance a noise model "
                        "can describe beyond white output noise (predictor poles pile up on the unit circle "
                        "next to the plant's slow pole); use noise_model='output-error'")
    converged = bool(solution.success and trusted and np.all(np.isfinite(p)))
    doubts = []
    fit = fit_percent(data.y, y_sim.ravel())
    if converged and fit < 80:
        doubts.append(f"the simulated fit is only {fit:.1f} %: a local minimum or a structure that does not "
                      "match the rig; try other starts (--initial) or richer excitation")
    analysis = residual_analysis(e, data.u, settings.max_lag, settings.alpha)
    exact = bool(np.sqrt(sse / n) <= EXACT_FIT * np.std(data.y))
    std = np.sqrt(np.diag(cov_classical if (exact or (analysis.white and analysis.independent)) else cov_robust))
    if converged:
        poorly = [n for n, v, sd in zip(model.param_names, p, std) if not sd <= 0.5 * v]
        if poorly:
            doubts.append(f"{', '.join(poorly)} poorly determined (std above 50 % of the estimate)")
    y_pred = data.y - e
    return robust_unless_validated(PEMResult(
        x=p, std=std, cov=cov_classical, names=model.param_names, units=model.param_units, x0=np.array(x0), K=gain,
        fun=sse / (2 * n), sigma2=sigma2, converged=converged, status=int(solution.status), message=message,
        nfev=int(solution.nfev), njev=int(solution.njev or 0),
        fit_simulation=fit, fit_prediction=fit_percent(data.y, y_pred),
        residuals=e, analysis=analysis, initial=np.asarray(p0, dtype=float),
        n_samples=n, settings=settings, verdict=pem_verdict(converged, analysis, exact, doubts),
        cov_classical=cov_classical, cov_robust=cov_robust, bandwidth=bandwidth,
    ))


def robust_unless_validated(result: PEMResult) -> PEMResult:
    """``result`` with ``cov``/``std`` the classical covariance when validated, else the Newey-West sandwich.

    The classical ``sigma^2 (J^T J)^-1`` assumes white prediction errors; a result that is not
    validated has coloured ones (or misses the noise level), so its standard deviations come from the
    sandwich, which holds for coloured residuals (about the model's best approximation of the data).
    """
    if result.verdict.validated:
        cov, kind = result.cov_classical, "classical"
    else:
        cov, kind = result.cov_robust, f"robust (Newey-West HAC sandwich, Bartlett window L = {result.bandwidth} samples)"
    return replace(result, cov=cov, std=np.sqrt(np.diag(cov)), covariance=kind)


def simulate_estimate(result: PEMResult, model: LinearStateSpaceModel, data: ExperimentData) -> np.ndarray:
    """Simulated output of the estimated model on ``data``'s input from the estimated ``x(0)`` (``compare``)."""
    fun = _residual_function(model, float(data.Ts), data.n_samples, "output-error", True,
                             result.settings.intersample)
    z = np.concatenate([np.log(result.x), result.x0])
    return evaluate(fun, z, data.u[None, :], data.y[None, :])[2].ravel()
