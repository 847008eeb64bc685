"""Fitting the Stribeck curve: the linearly parameterised polynomial (thesis 5.4) and the exponential form.

The thesis replaces the nonlinearly parameterised Stribeck function (eq. 5.5)
``s(v) = F_C + (F_S - F_C) exp(-(|v| / V_S)^sigma_S)`` by the polynomial (eq. 5.14-5.15)

``s*(v, n) = beta_1 + beta_2 |v| + ... + beta_n |v|^(n-1)``,

whose coefficients enter linearly and can be adapted on line. On a closed interval the
approximation error ``delta_S = s - s*`` is bounded, ``sup |delta_S| <= Delta_S`` (eq. 5.16).

* :func:`fit_polynomial`: ordinary least squares of eq. 5.15 with coefficient covariance and a verdict
  (:func:`stribeck_checks`: residuals sorted by ``|v|`` white, independent of the direction of motion, at the
  scatter of repeated speeds; classical covariance when validated, Newey-West in ``|v|`` order when not).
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

from scipy import stats

from identification.covariance import newey_west_covariance
from identification.residuals import residual_analysis
from identification.verdict import VALIDATION_ALPHA, Verdict, verdict
from workbench.io import read_columns
from workbench.errors import InputError, require_square_summable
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
    covariance : str
        What ``cov`` is: ``'classical'`` (``sigma^2 (A^T A)^-1``, white residuals) or ``'newey-west'`` (HAC in the
        order of ``|v|``, reported when the residual checks fail).
    cov_classical : ndarray or None
        The classical covariance (whatever ``cov`` is).
    verdict : Verdict or None
        Converged, validated and warnings (:func:`stribeck_checks`); ``None`` for a constrained fit.
    diagnostics : dict or None
        The p-values behind the verdict.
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
    covariance: str = "classical"
    cov_classical: np.ndarray | None = None
    verdict: Verdict | None = None
    diagnostics: dict | None = None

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
            "covariance": self.covariance,
            **({} if self.verdict is None else {**self.verdict.to_json(), "diagnostics": self.diagnostics}),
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
        require_square_summable(name, name, x)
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
    with np.errstate(over="ignore", under="ignore", divide="ignore"):
        powers = (v_scale ** float(order - 1), v_scale ** -float(order - 1))
    if not all(math.isfinite(p) and p > 0 for p in powers):
        raise InputError(f"v: |v| up to {v_scale:.3g} m/s has powers up to {order - 1} that overflow or underflow: "
                         f"give velocities in m/s")
    A = np.vander(speed / v_scale, order, increasing=True)
    return order, speed, f, v_scale, A


def _unscale(order: int, v_scale: float) -> np.ndarray:
    """``beta_SI = D beta_scaled`` with ``D = diag(v_scale^-(i-1))``."""
    return v_scale ** -np.arange(order, dtype=float)


MIN_TEST_POINTS = 10
"""Fewer points than this leave the residual checks without power: the fit is then not validated."""

MIN_DIRECTION_POINTS = 5
"""Points needed in each direction of motion before the residuals of the two directions are compared."""


def stribeck_checks(v, residual, order: int, alpha: float = VALIDATION_ALPHA) -> tuple[dict, dict]:
    """The validation checks of a static map ``|v| -> f`` and their diagnostics.

    A static map has no time order, so its residuals are tested in the order of ``|v|``:

    * ``residuals_white``: residuals sorted by ``|v|`` (stably: repeated speeds keep the file's order) pass the
      portmanteau whiteness test at ``alpha`` (:func:`identification.residuals.residual_analysis`, lags up to
      ``min(25, N / 4)``). A curve of the wrong shape leaves a smooth error in ``|v|``, which correlates neighbours;
      noise, whatever the record's time order, does not.
    * ``residuals_independent_of_direction`` (when at least :data:`MIN_DIRECTION_POINTS` points move each way):
      Welch's t-test that the residuals of ``v > 0`` and ``v < 0`` have the same mean. The map uses ``|v|``, so the
      sign of the velocity is the part of the input it discards; an asymmetric friction shows here. With ``|v|``
      itself covered by the previous test, this is what "independent of the input" means for the map.
    * ``fit_at_noise_level`` (when some speeds are repeated): the lack-of-fit F-test of the mean residual at each
      repeated ``|v|`` against the scatter within the repeats (the noise level the record shows).
    * ``enough_points``: at least :data:`MIN_TEST_POINTS` points, and more points than coefficients.

    Returns
    -------
    (dict, dict)
        ``{name: (passed, warning)}`` for :func:`identification.verdict.verdict`, and the p-values.
    """
    v = np.asarray(v, dtype=float).ravel()
    e = np.asarray(residual, dtype=float).ravel()
    speed = np.abs(v)
    n = e.size
    checks, diagnostics = {}, {"alpha": alpha, "order_of_test": "residuals sorted by |v|"}
    if n < MIN_TEST_POINTS or n <= order:
        checks["enough_points"] = (False, f"{n} point(s) for {order} coefficient(s): too few to test the residuals "
                                          f"(need at least {max(MIN_TEST_POINTS, order + 1)})")
        return checks, diagnostics
    order_by_speed = np.argsort(speed, kind="stable")
    sorted_e = e[order_by_speed]
    analysis = residual_analysis(sorted_e, speed[order_by_speed], max_lag=max(1, min(25, n // 4)), alpha=alpha)
    diagnostics["whiteness_p_value"] = analysis.whiteness_p_value
    checks["residuals_white"] = (
        analysis.white,
        f"residuals sorted by |v| are correlated (whiteness p = {analysis.whiteness_p_value:.2g} < alpha = "
        f"{alpha:g}): the curve's shape is not captured; try a higher --order, a narrower --range or the "
        f"exponential form (eq. 5.5)")
    forward, backward = e[v > 0], e[v < 0]
    if forward.size >= MIN_DIRECTION_POINTS and backward.size >= MIN_DIRECTION_POINTS:
        test = stats.ttest_ind(forward, backward, equal_var=False)
        p = float(test.pvalue) if math.isfinite(test.pvalue) else 1.0
        diagnostics["direction_p_value"] = p
        checks["residuals_independent_of_direction"] = (
            p > alpha, f"residuals differ between v > 0 and v < 0 (mean {forward.mean():.3g} vs {backward.mean():.3g}"
                       f" N, Welch p = {p:.2g} < alpha = {alpha:g}): the friction is asymmetric; fit each direction "
                       f"separately")
    else:
        diagnostics["direction_p_value"] = None
    levels, inverse, counts = np.unique(speed, return_inverse=True, return_counts=True)
    pure_dof, lof_dof = n - levels.size, levels.size - order
    if pure_dof > 0 and lof_dof > 0:
        means = np.bincount(inverse, weights=e) / counts
        pure = float(np.sum((e - means[inverse]) ** 2))
        lack = float(e @ e) - pure  # residual SS = pure error + lack of fit (the curve is constant at each speed)
        if pure > 0:
            ratio = (lack / lof_dof) / (pure / pure_dof)
            p = float(stats.f.sf(ratio, lof_dof, pure_dof))
            diagnostics["lack_of_fit_p_value"] = p
            checks["fit_at_noise_level"] = (
                p > alpha, f"at repeated speeds the curve misses the mean force by more than their scatter "
                           f"(lack-of-fit F = {ratio:.3g}, p = {p:.2g} < alpha = {alpha:g}): raise --order, or the "
                           f"friction drifts between the repeats")
    diagnostics.setdefault("lack_of_fit_p_value", None)
    return checks, diagnostics


def fit_polynomial(v, f, order: int, covariance: str = "auto", alpha: float = VALIDATION_ALPHA) -> PolynomialFit:
    """Least-squares fit of the polynomial Stribeck approximator (eq. 5.15), with a verdict.

    Parameters
    ----------
    v : array_like, shape (N,)
        Velocities (m/s); only ``|v|`` enters the curve (the sign enters the direction check).
    f : array_like, shape (N,)
        Friction levels ``s(v)`` (N).
    order : int
        ``n`` of eq. 5.15, in 1..20.
    covariance : {"auto", "classical"}
        ``"auto"``: the classical ``sigma^2 (A^T A)^-1`` when the fit is validated, the Newey-West covariance
        (in the order of ``|v|``, :func:`identification.covariance.newey_west_covariance`) when it is not;
        ``"classical"``: always the classical one (the residual treated as white noise; the thesis' setting).
    alpha : float
        Level of the residual checks (:func:`stribeck_checks`).

    Returns
    -------
    PolynomialFit
        Coefficients in SI units with their covariance, RMS and largest residual, and the verdict.

    Raises
    ------
    InputError
        Order outside 1..20, NaN or inf, values whose squares (or powers up to ``order - 1``) overflow, fewer
        points (or distinct ``|v|``) than ``order``, velocities that are all zero, or a bad ``covariance``.

    Notes
    -----
    Solved by ``numpy.linalg.lstsq`` on the regressor in ``x = |v| / max|v|``; the covariance comes
    from the SVD of that regressor and is scaled back to SI units.
    """
    if covariance not in ("auto", "classical"):
        raise InputError(f"covariance: expected 'auto' or 'classical', got {covariance!r}")
    order, speed, f, v_scale, A = _prepare(v, f, order)
    signed = np.asarray(v, dtype=float).ravel()
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    beta_scaled = np.linalg.lstsq(A, f, rcond=None)[0]
    residual = f - A @ beta_scaled
    cost = float(residual @ residual)
    dof = speed.size - order
    D = _unscale(order, v_scale)
    beta = beta_scaled * D
    if not (np.all(np.isfinite(beta)) and math.isfinite(cost)):
        raise InputError("data: the least-squares fit is not finite (values too large in v or f)")
    regular = dof > 0 and sv[-1] > 0
    if regular:
        sigma2 = cost / dof
        cov_scaled = sigma2 * (Vt.T / sv**2) @ Vt
        cov_classical = D[:, None] * cov_scaled * D[None, :]
    else:
        cov_classical = np.full((order, order), np.nan)
    checks, diagnostics = stribeck_checks(signed, residual, order, alpha)
    validated = all(passed for passed, _ in checks.values())
    cov, kind, extra = cov_classical, "classical", []
    if not validated and covariance == "auto":
        if regular:
            kind = "newey-west"
            by_speed = np.argsort(speed, kind="stable")
            hac_scaled, bandwidth = newey_west_covariance(A[by_speed], residual[by_speed])
            cov = D[:, None] * hac_scaled * D[None, :]
            extra.append(f"the standard deviations are Newey-West (HAC in the order of |v|, bandwidth {bandwidth} "
                         f"points) because the residual checks fail: they hold for the residuals' correlation, "
                         f"about the best polynomial of this order, not for a curve it does not describe")
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    result_verdict = verdict(True, checks, extra)  # beta is finite: checked above
    return PolynomialFit(
        beta=beta, std=std, cov=cov, order=order, range=(float(speed.min()), float(speed.max())),
        rms=float(np.sqrt(cost / speed.size)), max_error=float(np.max(np.abs(residual))), cost=cost,
        n_points=int(speed.size), condition=float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf, v_scale=v_scale,
        covariance=kind, cov_classical=cov_classical, verdict=result_verdict, diagnostics=diagnostics)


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
