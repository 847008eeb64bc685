"""Fitting the Stribeck curve: the linearly parameterised polynomial (thesis 5.4) and the exponential form.

The thesis replaces the nonlinearly parameterised Stribeck function (eq. 5.5)
``s(v) = F_C + (F_S - F_C) exp(-(|v| / V_S)^sigma_S)`` by the polynomial (eq. 5.14-5.15)

``s*(v, n) = beta_1 + beta_2 |v| + ... + beta_n |v|^(n-1)``,

whose coefficients enter linearly and can be adapted on line. On a closed interval the
approximation error ``delta_S = s - s*`` is bounded, ``sup |delta_S| <= Delta_S`` (eq. 5.16).

* :func:`fit_polynomial`: ordinary least squares of eq. 5.15 with coefficient covariance.
* :func:`fit_polynomial_constrained`: the same cost with ``s* >= 0`` (and optionally ``s*``
  non-increasing) on a dense grid of the range, solved by cvxpy.
* :func:`fit_exponential`: nonlinear least squares of eq. 5.5 for ``F_S, F_C, V_S, sigma_S``, a
  CasADi NLP in the log-parameters solved by IPOPT with exact derivatives.
* :func:`load_stribeck_csv`: a ``v, f`` record (m/s, N), every problem named in one line.

Velocities of the order of 1e-3 m/s make the Vandermonde matrix in ``|v|`` ill-conditioned (its
columns differ by factors of 1e3 per power); every fit works in ``x = |v| / v_scale`` with
``v_scale`` the largest ``|v|`` and converts back, so ``beta`` is always in SI units:
``beta_i`` in N / (m/s)^(i-1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.polynomial import Chebyshev, Polynomial

from workbench.io import read_columns
from workbench.errors import InputError
from workbench.plants.stribeck import StribeckParameters

MAX_ORDER = 20
CSV_COLUMNS = ("v", "f")
EXPONENTIAL_NAMES = ("F_S", "F_C", "V_S", "sigma_S")


@dataclass(frozen=True)
class PolynomialFit:
    """A fitted polynomial Stribeck approximator ``s*(v) = sum beta_i |v|^(i-1)`` (eq. 5.15).

    Attributes
    ----------
    beta : ndarray, shape (order,)
        Coefficients in SI units, ``beta[i-1]`` in N / (m/s)^(i-1).
    std : ndarray, shape (order,)
        Standard deviations of ``beta`` from ``cov``; NaN where undefined (as many points as
        coefficients, or a constrained fit).
    cov : ndarray, shape (order, order)
        ``sigma^2 (A^T A)^-1`` with ``sigma^2 = SSE / (N - order)``, in SI units; NaN when undefined.
    order : int
        ``n`` of eq. 5.15 (number of coefficients).
    range : tuple of float
        ``(v_min, v_max)``: the interval of ``|v|`` the fit covers (m/s).
    rms : float
        Root mean square residual at the data points (N).
    max_error : float
        Largest absolute residual at the data points (N): the empirical ``Delta_S`` of eq. 5.16.
        Against a known curve, :func:`approximation_bound` gives the bound on a dense grid.
    cost : float
        Sum of squared residuals (N^2).
    n_points : int
        Number of data points fitted.
    condition : float
        Condition number of the column-scaled regressor matrix.
    v_scale : float
        Scale used for ``|v|`` in the regressors (m/s).
    constraints : tuple of str
        Constraints imposed (empty for ordinary least squares).
    status : str
        ``'least squares'`` or the cvxpy status of a constrained fit.
    """

    beta: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    order: int
    range: tuple[float, float]
    rms: float
    max_error: float
    cost: float
    n_points: int
    condition: float
    v_scale: float
    constraints: tuple[str, ...] = ()
    status: str = "least squares"

    @property
    def names(self) -> tuple[str, ...]:
        """``('beta_1', ..., 'beta_n')``."""
        return tuple(f"beta_{i + 1}" for i in range(self.order))

    def __call__(self, v) -> np.ndarray:
        """``s*(v)`` (eq. 5.15) at velocities ``v`` (m/s); the sign of ``v`` is ignored."""
        return evaluate_polynomial(self.beta, v)

    def derivative(self, v) -> np.ndarray:
        """``d s* / d|v|`` at ``|v|`` (N s/m)."""
        x = np.abs(np.asarray(v, dtype=float))
        powers = np.arange(1, self.order)
        return np.polynomial.polynomial.polyval(x, self.beta[1:] * powers) if self.order > 1 else np.zeros_like(x)

    def to_json(self) -> dict:
        """``{"beta": {"beta_1": ..}, "std": {...}, "order", "range", "rms", "max_error"}`` (non-finite -> None)."""
        def plain(x):
            x = float(x)
            return x if math.isfinite(x) else None

        return {
            "beta": {n: plain(b) for n, b in zip(self.names, self.beta)},
            "std": {n: plain(s) for n, s in zip(self.names, self.std)},
            "order": self.order,
            "range": [plain(self.range[0]), plain(self.range[1])],
            "rms": plain(self.rms),
            "max_error": plain(self.max_error),
            "n_points": self.n_points,
            "condition": plain(self.condition),
            "constraints": list(self.constraints),
            "status": self.status,
        }


@dataclass(frozen=True)
class ExponentialFit:
    """Nonlinear least-squares estimate of the exponential Stribeck curve (eq. 5.5).

    Attributes
    ----------
    params : StribeckParameters
        The estimate (``F_V = 0``).
    x : ndarray, shape (4,)
        ``[F_S, F_C, V_S, sigma_S]``.
    std : ndarray, shape (4,)
        Standard deviations (delta method from the log-parameters' Gauss-Newton covariance).
    cov : ndarray, shape (4, 4)
        Covariance of ``x``.
    rms : float
        Root mean square residual (N).
    success : bool
        IPOPT reported convergence.
    status : str
        IPOPT's return status.
    iterations : int
        IPOPT iterations.
    initial : StribeckParameters
        Starting point.
    """

    params: StribeckParameters
    x: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    rms: float
    success: bool
    status: str
    iterations: int
    initial: StribeckParameters


def evaluate_polynomial(beta, v) -> np.ndarray:
    """``sum beta_i |v|^(i-1)`` (eq. 5.15) for SI coefficients ``beta``."""
    return np.polynomial.polynomial.polyval(np.abs(np.asarray(v, dtype=float)), np.asarray(beta, dtype=float))


def _validate(v, f, min_points: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``|v|, f`` as float arrays, or :class:`InputError` naming the problem."""
    try:
        v = np.asarray(v, dtype=float)
        f = np.asarray(f, dtype=float)
    except (TypeError, ValueError):
        raise InputError("v and f must be numeric arrays") from None
    if v.ndim != 1 or f.ndim != 1 or v.shape != f.shape:
        raise InputError(f"v and f must be 1-D arrays of the same length, got shapes {v.shape} and {f.shape}")
    for name, x in (("v", v), ("f", f)):
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise InputError(f"{name} holds NaN or inf ({bad.size} value(s), first at index {bad[0]})")
    if v.size < min_points:
        raise InputError(f"{v.size} data point(s), need at least {min_points}")
    speed = np.abs(v)
    if not np.any(speed > 0):
        raise InputError("velocity data never leave zero: a Stribeck curve needs sliding speeds |v| > 0")
    return speed, f


def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise InputError(f"order must be an integer in 1..{MAX_ORDER}, got {order!r}")
    if not 1 <= order <= MAX_ORDER:
        raise InputError(f"order must be in 1..{MAX_ORDER}, got {order}")
    return int(order)


def _prepare(v, f, order):
    order = _check_order(order)
    speed, f = _validate(v, f)
    if speed.size < order:
        raise InputError(f"{speed.size} data point(s) for order {order}: need at least as many points as coefficients")
    distinct = np.unique(speed).size
    if distinct < order:
        raise InputError(f"only {distinct} distinct |v| value(s) for order {order}: need at least {order}")
    v_scale = float(speed.max())
    A = np.vander(speed / v_scale, order, increasing=True)
    return order, speed, f, v_scale, A


def _unscale(order: int, v_scale: float) -> np.ndarray:
    """``beta_SI = D beta_scaled`` with ``D = diag(v_scale^-(i-1))``."""
    return v_scale ** -np.arange(order, dtype=float)


def fit_polynomial(v, f, order: int) -> PolynomialFit:
    """Least-squares fit of the polynomial Stribeck approximator (eq. 5.15).

    Parameters
    ----------
    v : array_like, shape (N,)
        Velocities (m/s); only ``|v|`` enters.
    f : array_like, shape (N,)
        Friction levels ``s(v)`` (N).
    order : int
        ``n`` of eq. 5.15, in 1..20.

    Returns
    -------
    PolynomialFit
        Coefficients in SI units with covariance ``sigma^2 (A^T A)^-1``, RMS and largest residual.

    Raises
    ------
    InputError
        Order outside 1..20, NaN or inf, fewer points (or distinct ``|v|``) than ``order``, or
        velocities that are all zero.

    Notes
    -----
    Solved by ``numpy.linalg.lstsq`` on the regressor in ``x = |v| / max|v|``; the covariance comes
    from the SVD of that regressor and is scaled back to SI units.
    """
    order, speed, f, v_scale, A = _prepare(v, f, order)
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    beta_scaled = np.linalg.lstsq(A, f, rcond=None)[0]
    residual = f - A @ beta_scaled
    cost = float(residual @ residual)
    dof = speed.size - order
    D = _unscale(order, v_scale)
    if dof > 0 and sv[-1] > 0:
        sigma2 = cost / dof
        cov_scaled = sigma2 * (Vt.T / sv**2) @ Vt
        cov = D[:, None] * cov_scaled * D[None, :]
        std = np.sqrt(np.clip(np.diag(cov), 0, None))
    else:
        cov = np.full((order, order), np.nan)
        std = np.full(order, np.nan)
    return PolynomialFit(
        beta=beta_scaled * D, std=std, cov=cov, order=order, range=(float(speed.min()), float(speed.max())),
        rms=float(np.sqrt(cost / speed.size)), max_error=float(np.max(np.abs(residual))), cost=cost,
        n_points=int(speed.size), condition=float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf, v_scale=v_scale)


def fit_polynomial_constrained(v, f, order: int, positive: bool = True, monotone=None,
                               grid_points: int = 2001, domain: tuple[float, float] | None = None) -> PolynomialFit:
    """Least squares of eq. 5.15 with shape constraints on a dense grid (cvxpy).

    Parameters
    ----------
    v, f, order
        As :func:`fit_polynomial`.
    positive : bool
        Keep ``s*(v) >= 0`` on the grid (a friction level is never negative).
    monotone : None, bool or (float, float)
        ``True``: ``s*`` non-increasing in ``|v|`` on the whole range; ``(v_lo, v_hi)``: only on that
        sub-interval (m/s); ``None`` or ``False``: no monotonicity constraint.
    grid_points : int
        Points of the uniform grid on which the constraints are imposed (>= 2).
    domain : (float, float), optional
        Range of ``|v|`` of the grid (m/s); default the data's ``(min |v|, max |v|)``.

    Returns
    -------
    PolynomialFit
        With ``std`` and ``cov`` NaN (the linear covariance does not hold with active constraints),
        ``constraints`` naming what was imposed and ``status`` the solver's.

    Raises
    ------
    InputError
        As :func:`fit_polynomial`, or a bad ``monotone``, ``grid_points`` or ``domain``.
    RuntimeError
        If the solver finds no optimal solution.

    Notes
    -----
    The problem is solved (Clarabel) in a Chebyshev basis of ``|v| / max|v|``, whose regressor stays
    well conditioned at high order, and the solution is converted exactly to the monomial ``beta``.
    """
    import cvxpy as cp

    order, speed, f, v_scale, A = _prepare(v, f, order)
    if isinstance(grid_points, bool) or not isinstance(grid_points, (int, np.integer)) or grid_points < 2:
        raise InputError(f"grid_points must be an integer >= 2, got {grid_points!r}")
    lo, hi = (float(speed.min()), float(speed.max())) if domain is None else _interval("domain", domain)
    m_lo, m_hi = lo, hi
    if monotone is not None and monotone is not False and monotone is not True:
        m_lo, m_hi = _interval("monotone", monotone)
    # Chebyshev basis on the scaled interval: well conditioned where the monomials are not (order 10
    # on [0, 1] has condition ~4e6); the solution is converted back to monomials exactly.
    cheb_domain = [min(0.0, lo / v_scale), max(1.0, hi / v_scale, m_hi / v_scale)]
    basis = [Chebyshev.basis(k, domain=cheb_domain) for k in range(order)]
    to_monomial = np.column_stack([np.pad(b.convert(kind=Polynomial).coef, (0, order))[:order] for b in basis])
    x_data = speed / v_scale
    T = np.column_stack([b(x_data) for b in basis])
    coef = cp.Variable(order)
    constraints, names = [], []
    if positive:
        x = np.linspace(lo, hi, int(grid_points)) / v_scale
        constraints.append(np.column_stack([b(x) for b in basis]) @ coef >= 0)
        names.append(f"s* >= 0 on [{lo:.4g}, {hi:.4g}] m/s")
    if monotone is not None and monotone is not False:
        if order > 1:
            x = np.linspace(m_lo, m_hi, int(grid_points)) / v_scale
            constraints.append(np.column_stack([b.deriv()(x) for b in basis]) @ coef <= 0)
        names.append(f"s* non-increasing on [{m_lo:.4g}, {m_hi:.4g}] m/s")
    f_scale = float(np.max(np.abs(f))) or 1.0  # keeps the solver's cost of order one
    problem = cp.Problem(cp.Minimize(cp.sum_squares(T @ coef - f / f_scale)), constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as error:
        raise RuntimeError(f"constrained Stribeck fit: solver failed ({error})") from None
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise RuntimeError(f"constrained Stribeck fit: solver status {problem.status}")
    beta_scaled = to_monomial @ np.asarray(coef.value, dtype=float) * f_scale
    residual = f - A @ beta_scaled
    cost = float(residual @ residual)
    sv = np.linalg.svd(A, compute_uv=False)
    return PolynomialFit(
        beta=beta_scaled * _unscale(order, v_scale), std=np.full(order, np.nan), cov=np.full((order, order), np.nan),
        order=order, range=(lo, hi), rms=float(np.sqrt(cost / speed.size)), max_error=float(np.max(np.abs(residual))),
        cost=cost, n_points=int(speed.size), condition=float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf,
        v_scale=v_scale, constraints=tuple(names), status=str(problem.status))


def _interval(name: str, pair) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in pair)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a pair (low, high) of velocities in m/s, got {pair!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise InputError(f"{name} must satisfy 0 <= low < high (m/s), got {pair!r}")
    return lo, hi


def approximation_bound(fit: PolynomialFit, curve, v_min: float, v_max: float, points: int = 20001) -> tuple[float, float]:
    """``Delta_S`` of eq. 5.16 against a known curve: ``max |curve(v) - s*(v)|`` on a dense grid.

    Parameters
    ----------
    fit : PolynomialFit
    curve : callable
        ``curve(v) -> s(v)`` (N), e.g. :func:`~workbench.plants.stribeck.stribeck_curve`.
    v_min, v_max : float
        Interval ``Omega`` (m/s).
    points : int
        Grid points.

    Returns
    -------
    (float, float)
        The bound (N) and the velocity where it is attained (m/s).
    """
    grid = np.linspace(v_min, v_max, int(points))
    error = np.abs(curve(grid) - fit(grid))
    k = int(np.argmax(error))
    return float(error[k]), float(grid[k])


def _initial_guess(speed: np.ndarray, f: np.ndarray) -> StribeckParameters:
    """A start from the data: levels at the slowest and fastest 5 %, ``V_S`` where ``1/e`` of the drop remains."""
    order = np.argsort(speed)
    s, y = speed[order], f[order]
    k = max(1, s.size // 20)
    F_S = float(np.max(y[:k]))
    F_C = float(np.median(y[-k:]))
    if not F_S > 0:
        raise InputError("the force data near the slowest speeds are not positive: the exponential Stribeck "
                         "curve (eq. 5.5) has positive levels; give friction magnitudes in N")
    if not 0 < F_C < F_S:
        F_C = 0.5 * F_S
    target = F_C + (F_S - F_C) / math.e
    below = np.flatnonzero((y <= target) & (s > 0))
    V_S = float(s[below[0]]) if below.size else float(np.median(s[s > 0]))
    return StribeckParameters(F_S=F_S, F_C=F_C, V_S=V_S, sigma_S=1.0)


def fit_exponential_result(v, f, initial: StribeckParameters | None = None, tol: float = 1e-12,
                           max_iter: int = 500) -> ExponentialFit:
    """Nonlinear least squares of eq. 5.5 for ``F_S, F_C, V_S, sigma_S`` with diagnostics.

    Parameters
    ----------
    v, f : array_like, shape (N,)
        Velocities (m/s; only ``|v|`` enters) and friction levels (N); at least 4 points.
    initial : StribeckParameters, optional
        Starting point; default from the data (:func:`_initial_guess`).
    tol : float
        IPOPT's ``tol`` (on the cost scaled by ``1 / (N max|f|^2)``).
    max_iter : int
        IPOPT's iteration limit.

    Returns
    -------
    ExponentialFit

    Raises
    ------
    InputError
        NaN or inf, fewer than 4 points, velocities that are all zero, or non-positive force levels.

    Notes
    -----
    The decision variables are ``log F_S, log F_C, log V_S, log sigma_S`` (every parameter stays
    positive) with the linear constraint ``log F_S - log F_C >= 0`` (``F_C <= F_S``). The model is
    written as ``F_C + (F_S - F_C) exp(-exp(sigma_S (log|v| - log V_S)))`` for ``|v| > 0`` and
    ``F_S`` at ``v = 0``, so the derivative with respect to ``sigma_S`` is defined everywhere
    (``|v|^sigma log|v|`` is NaN at 0 in floating point). IPOPT uses CasADi's exact Hessian.
    """
    speed, f = _validate(v, f, min_points=4)
    start = _initial_guess(speed, f) if initial is None else initial
    if not isinstance(start, StribeckParameters):
        raise InputError(f"initial must be a StribeckParameters, got {type(start).__name__}")
    moving = speed > 0
    log_speed = np.log(speed[moving])
    f_scale = float(np.max(np.abs(f)))

    theta = ca.SX.sym("theta", 4)
    F_S, F_C, V_S, sigma_S = (ca.exp(theta[i]) for i in range(4))
    model_moving = F_C + (F_S - F_C) * ca.exp(-ca.exp(sigma_S * (ca.DM(log_speed) - theta[2])))
    residual = ca.vertcat(model_moving - ca.DM(f[moving]), ca.repmat(F_S, int((~moving).sum()), 1) - ca.DM(f[~moving]))
    cost = 0.5 * ca.sumsqr(residual) / (speed.size * f_scale**2)
    solver = ca.nlpsol("s", "ipopt", {"x": theta, "f": cost, "g": theta[0] - theta[1]},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
                        "ipopt.max_iter": int(max_iter)})
    x0 = np.log([start.F_S, start.F_C, start.V_S, start.sigma_S])
    solution = solver(x0=x0, lbg=0.0, ubg=np.inf)
    stats = solver.stats()
    theta_hat = np.asarray(solution["x"]).ravel()
    x = np.exp(theta_hat)
    x[1] = min(x[1], x[0])  # the constraint holds up to IPOPT's tolerance; StribeckParameters needs it exactly

    jac = ca.Function("residual_jacobian", [theta], [residual, ca.jacobian(residual, theta)])
    r, J = (np.asarray(m) for m in jac(theta_hat))
    r = r.ravel()
    dof = speed.size - 4
    sse = float(r @ r)
    try:
        cov_theta = (sse / dof) * np.linalg.inv(J.T @ J) if dof > 0 else np.full((4, 4), np.nan)
    except np.linalg.LinAlgError:
        cov_theta = np.full((4, 4), np.nan)
    cov = x[:, None] * cov_theta * x[None, :]
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    params = StribeckParameters(F_S=float(x[0]), F_C=float(x[1]), V_S=float(x[2]), sigma_S=float(x[3]))
    return ExponentialFit(params=params, x=x, std=std, cov=cov, rms=float(np.sqrt(sse / speed.size)),
                          success=bool(stats["success"]), status=str(stats["return_status"]),
                          iterations=int(stats["iter_count"]), initial=start)


def fit_exponential(v, f, initial: StribeckParameters | None = None) -> StribeckParameters:
    """Estimate ``F_S, F_C, V_S, sigma_S`` of eq. 5.5 by nonlinear least squares (CasADi + IPOPT).

    Parameters
    ----------
    v, f : array_like, shape (N,)
        Velocities (m/s) and friction levels (N).
    initial : StribeckParameters, optional
        Starting point; default from the data.

    Returns
    -------
    StribeckParameters
        The estimate (``F_V = 0``).

    Raises
    ------
    InputError
        See :func:`fit_exponential_result`.
    RuntimeError
        If IPOPT does not converge (its status in the message).

    Notes
    -----
    :func:`fit_exponential_result` returns the same estimate with standard deviations and solver status.
    """
    result = fit_exponential_result(v, f, initial)
    if not result.success:
        raise RuntimeError(f"exponential Stribeck fit did not converge: IPOPT status {result.status}")
    return result.params


def load_stribeck_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Load a ``v, f`` record: velocity (m/s) and friction level (N).

    The rules of every CSV the workbench reads (:mod:`workbench.io`): UTF-8 with or without BOM, a header
    row naming ``v`` and ``f`` in any order (other columns ignored), comma separated, ``#`` lines and
    blank lines skipped, decimal numbers with ``|value| <= 1e150`` only.

    Returns
    -------
    (ndarray, ndarray)
        ``v`` and ``f`` as read (the sign of ``v`` is kept; the fits use ``|v|``).

    Raises
    ------
    InputError
        One line naming the file's line and column (:func:`workbench.io.read_table`).
    """
    return read_columns(path, CSV_COLUMNS)



__all__ = ["PolynomialFit", "ExponentialFit", "fit_polynomial", "fit_polynomial_constrained", "fit_exponential",
           "fit_exponential_result", "approximation_bound", "evaluate_polynomial", "load_stribeck_csv"]
