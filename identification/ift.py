"""Iterative feedback tuning of the CGT 2DOF controller (thesis 3.4, eq. 3.27-3.52).

Notation: the controller output before the phase lead is ``v = k . r(t)`` with the regressor
``r = [ytilde, x_I, x_m1, x_m2, x_m3, u_M]`` of eq. 3.7 and the gains ``k(rho)`` of eq. 3.34, so the
controller gradient of eq. 3.51 is exactly ``dv/drho = r(t)^T M(rho)`` with ``M = dk/drho`` (eq. 3.40;
exact by CasADi, or the thesis' Step-3 approximation for comparison). The output gradient is that
signal filtered by the closed loop ``T_o = G_eq/(1 + C_y G_eq)`` (eq. 3.32/3.52), which the methods
obtain differently:

* ``thesis``: ``T_o`` built from the physical estimates inside ``rho`` (one experiment per iteration);
* ``oracle``: ``T_o`` of the true plant (reference for what the structure can reach);
* ``conventional``: ``T_o`` applied by two extra experiments on the rig, injecting ``u_m`` and the
  measured error at the controller output (filters commute with ``T_o``): three experiments per
  iteration, as the thesis counts.
* ``identify`` (beyond the thesis): the same single experiment's closed-loop record ``(u_p, y_p)``
  feeds a prediction-error identification of the five physical parameters (warm-started from the
  previous iteration); ``T_o`` comes from that model and the six gains ``k`` are tuned directly
  (``M = I``), so identification no longer rests on the rank-6 map ``k(rho)``.

The update is eq. 3.48 with the diagonal ``R`` of eq. 3.50 (or, as an option, the full Gauss-Newton
matrix).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import math

import numpy as np

from workbench.compile import compiled, evaluate
from workbench.controllers.cgt import RHO_NAMES, gain_jacobian, gains_from_rho
from workbench.controllers.two_dof import TwoDOFSettings, feedback_step, reference_step, two_dof_controller
from workbench.errors import InputError
from workbench.experiment import DiscreteController, Experiment, ExperimentData
from workbench.plants.torsional import TwoMassParameters, two_mass_model

METHODS = ("thesis", "oracle", "conventional", "identify")
PLANT_OF_RHO = (2, 4, 3, 5, 6)  # rho indices of [J1, C1, J2, C2, K1]


def plant_from_rho(rho) -> np.ndarray:
    """The plant vector ``[J1, C1, J2, C2, K1]`` inside ``rho = [KP, KI, J1, J2, C1, C2, K1]``."""
    return np.asarray(rho, dtype=float)[list(PLANT_OF_RHO)]


def gains(rho) -> np.ndarray:
    """Controller gains ``k(rho)`` (eq. 3.34)."""
    return np.array(gains_from_rho()(np.asarray(rho, dtype=float))).ravel()


def step3_M(rho) -> np.ndarray:
    """``M`` implied by the controller gradients printed in Step 3 of thesis 3.4.2.

    Their ``C2`` and ``K1`` columns drop terms (errata item 3): ``dKx3/dC2`` keeps ``-2 J2 K1``
    (drops ``+3 K1^2 C2^2``), ``dKuM/dC2`` keeps ``6 J2 C2 K1^2`` (drops ``-4 K1^3 C2^3``),
    ``dKx3/dK1`` keeps ``-2 J2 C2`` (drops ``+2 K1 C2^3``) and ``dKuM/dK1`` keeps ``-J2^2`` (drops
    ``-3 K1^2 C2^4 + 6 K1 C2^2 J2``).
    """
    _, _, _, J2, _, C2, K1 = np.asarray(rho, dtype=float)
    M = np.zeros((6, 7))
    M[0, 0] = M[1, 1] = 1
    M[2, 4] = M[2, 5] = 1
    M[3, 2] = M[3, 3] = 1
    M[3, 5], M[3, 6] = -2 * C2 * K1, -C2**2
    M[4, 3], M[4, 5], M[4, 6] = -2 * C2 * K1, -2 * J2 * K1, -2 * J2 * C2
    M[5, 3], M[5, 5], M[5, 6] = 3 * C2**2 * K1**2 - 2 * J2 * K1, 6 * J2 * C2 * K1**2, -J2**2
    return M


@lru_cache(maxsize=8)
def _regressor_function(settings: TwoDOFSettings, n: int) -> ca.Function:
    """``(u_m (1 x N), y (1 x N)) -> (r (6 x N), y_m (1 x N))``: eq. 3.7's regressor along a record, compiled."""
    return compiled(_regressor_symbolic(settings, n), key=f"{_regressor_symbolic(settings, 1).serialize()}|n={n}")


def _regressor_symbolic(settings: TwoDOFSettings, n: int) -> ca.Function:
    xs = ca.SX.sym("xs", 4)
    um, y = ca.SX.sym("u_m"), ca.SX.sym("y")
    xm_next, u_M = reference_step(settings)(xs[:3], um)
    y_tilde = xs[0] - y
    step = ca.Function("regressor", [xs, ca.vertcat(um, y)],
                       [ca.vertcat(xm_next, xs[3] + settings.Ts * y_tilde),
                        ca.vertcat(y_tilde, xs[3], xs[0], xs[1], xs[2], u_M, xs[0])])
    U = ca.MX.sym("u_m", 1, n)
    Y = ca.MX.sym("y", 1, n)
    _, out = step.mapaccum("regressors", n)(ca.DM.zeros(4), ca.vertcat(U, Y))
    return ca.Function("ift_regressors", [U, Y], [out[:6, :], out[6, :]], ["u_m", "y"], ["r", "y_m"])


def regressors(u_m, y, settings: TwoDOFSettings) -> tuple[np.ndarray, np.ndarray]:
    """Regressor ``r`` (6 x N) and reference output ``y_m`` (N,) for the command ``u_m`` and output ``y``."""
    u_m = np.asarray(u_m, dtype=float).ravel()
    r, y_m = evaluate(_regressor_function(settings, u_m.size), u_m[None, :], np.asarray(y, dtype=float)[None, :])
    return r, y_m.ravel()


def loop_filter(signals: np.ndarray, plant, k, settings: TwoDOFSettings) -> np.ndarray:
    """``T_o`` of ``plant`` with ``C_y(k)`` applied to each row of ``signals`` (noise free), in one call."""
    signals = np.atleast_2d(np.asarray(signals, dtype=float))
    fun = _loop_filter_function(settings, signals.shape[1], signals.shape[0])
    return evaluate(fun, signals, np.asarray(plant, dtype=float), np.asarray(k, dtype=float))[0]


@lru_cache(maxsize=8)
def _loop_filter_function(settings: TwoDOFSettings, n: int, channels: int) -> ca.Function:
    """Compiled ``(w (channels x N), p, k) -> (y (channels x N))``: the loop ``T_o`` on every row at once."""
    return compiled(_loop_filter_symbolic(settings, n, channels),
                    key=f"{_loop_filter_symbolic(settings, 1, channels).serialize()}|n={n}")


def _loop_filter_symbolic(settings: TwoDOFSettings, n: int, channels: int) -> ca.Function:
    from workbench.simulation import zoh_matrices

    model = two_mass_model()
    step = feedback_step(settings)
    nz = model.nx + step.size1_in(0)
    z = ca.SX.sym("z", nz, channels)
    w = ca.SX.sym("w", channels)
    phi = ca.SX.sym("Phi", model.nx, model.nx)
    gamma = ca.SX.sym("Gamma", model.nx, 1)
    c_row = ca.SX.sym("C", 1, model.nx)
    k = ca.SX.sym("k", 6)
    z_next, y = [], []
    for j in range(channels):
        x, xc = z[: model.nx, j], z[model.nx:, j]
        y_j = c_row @ x
        xc_next, u = step(xc, w[j], y_j, k)
        z_next.append(ca.vertcat(phi @ x + gamma @ u, xc_next))
        y.append(y_j)
    sample = ca.Function("loop_sample", [z, w, phi, gamma, c_row, k], [ca.horzcat(*z_next), ca.vertcat(*y)])
    W = ca.MX.sym("w", channels, n)
    p = ca.MX.sym("p", model.np)
    km = ca.MX.sym("k", 6)
    phi_p, gamma_p = zoh_matrices(model, settings.Ts)(p)
    _, Y = sample.mapaccum("loop_filter", n)(ca.DM.zeros(nz, channels), W, phi_p, gamma_p, model.matrices(p)[2], km)
    return ca.Function("ift_loop_filter", [W, p, km], [Y], ["w", "p", "k"], ["y"])


def loop_spectral_radius(plant, k, settings: TwoDOFSettings) -> float:
    """Spectral radius of one sample of the feedback loop (plant ZOH, lead, delay, ``C_y``)."""
    A = np.array(_loop_step(settings)(np.asarray(plant, dtype=float), np.asarray(k, dtype=float)))
    if not np.all(np.isfinite(A)):  # gains or a plant so large that one sample overflows: not a stable loop
        return math.inf
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def loop_is_stable(plant, k, settings: TwoDOFSettings) -> bool:
    """Whether the feedback loop (plant ZOH, lead, delay, ``C_y``) is not unstable.

    Computed from the Jacobian of one closed-loop sample (a linear map). A spectral radius of 1 within
    1e-9 counts as stable: with ``KI = 0`` the integrator state is a decoupled pole at ``z = 1``.
    """
    return loop_spectral_radius(plant, k, settings) < 1 + 1e-9


@lru_cache(maxsize=8)
def _loop_step(settings: TwoDOFSettings) -> ca.Function:
    from workbench.simulation import zoh_matrices

    model = two_mass_model()
    step = feedback_step(settings)
    p = ca.SX.sym("p", 5)
    k = ca.SX.sym("k", 6)
    x = ca.SX.sym("x", 3)
    xc = ca.SX.sym("xc", step.size1_in(0))
    phi, gamma = zoh_matrices(model, settings.Ts)(p)
    c_row = model.matrices(p)[2]
    xc_next, u = step(xc, 0, c_row @ x, k)
    z = ca.vertcat(x, xc)
    z_next = ca.vertcat(phi @ x + gamma @ u, xc_next)
    return ca.Function("loop_matrix", [p, k], [ca.jacobian(z_next, z)])


@dataclass(frozen=True)
class Safeguards:
    """Optional safeguards of the thesis' update; all off reproduces the thesis as written.

    Attributes
    ----------
    project_gains : bool
        Keep ``KP`` in ``[0, kp_max]`` and ``KI >= 0``, and physical estimates positive.
    kp_max : float
        Upper bound of ``KP`` when projecting (N m s/rad).
    stability_check : bool
        Halve the step (up to 10 times) while the loop built from the new estimates is unstable.
    max_relative_step : float or None
        Trust region: largest relative change of any physical estimate per iteration.
    backoff : bool
        When an experiment fails on the rig (unstable loop) or ``J`` rises above ``backoff_factor``
        times the previous one, return to the last accepted estimates with half the step size (up to
        10 times); the rig's own behaviour guards what a wrong estimated loop cannot.
    backoff_factor : float
        Rise of ``J`` that counts as a failed step.
    """

    project_gains: bool = False
    kp_max: float = float("inf")
    stability_check: bool = False
    max_relative_step: float | None = None
    backoff: bool = False
    backoff_factor: float = 2.0

    @property
    def any(self) -> bool:
        """Whether any safeguard is on (off in a run labelled "thesis as written")."""
        return self.project_gains or self.stability_check or self.max_relative_step is not None or self.backoff


@dataclass(frozen=True)
class IFTSettings:
    """Settings of :func:`tune`.

    Attributes
    ----------
    method : {'thesis', 'oracle', 'conventional', 'identify'}
        How ``T_o`` is obtained (module docstring).
    iterations : int
        Iterations (thesis: 40 for ratio 1:1, 70 for 1:3).
    step_size : float
        ``gamma`` of eq. 3.48 (the thesis does not give it).
    update : {'diagonal', 'gauss-newton'}
        ``R`` of eq. 3.48: the diagonal of eq. 3.50 (thesis), or the full Gauss-Newton matrix, solved
        for the minimum-norm step (its null direction, the rank-6 map ``k(rho)``, gets no step).
    controller_gradient : {'exact', 'step3'}
        ``M`` by CasADi, or the thesis' printed (approximate) Step-3 gradients.
    safeguards : Safeguards
        Off by default (thesis as written).
    controller : TwoDOFSettings
        Ts, Td, phase lead, computation delay.
    """

    method: str = "thesis"
    iterations: int = 40
    step_size: float = 0.5
    controller_gradient: str = "exact"
    update: str = "diagonal"
    safeguards: Safeguards = Safeguards()
    controller: TwoDOFSettings = TwoDOFSettings()

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise InputError(f"iterations must be a positive integer, got {self.iterations!r}")
        if not (self.step_size > 0):
            raise InputError(f"step_size must be > 0, got {self.step_size!r}")
        if self.update not in ("diagonal", "gauss-newton"):
            raise InputError(f"update must be 'diagonal' or 'gauss-newton', got {self.update!r}")
        if self.controller_gradient not in ("exact", "step3"):
            raise InputError(f"controller_gradient must be 'exact' or 'step3', got {self.controller_gradient!r}")


@dataclass
class IFTIteration:
    """One iteration: the estimates used, the measured cost and what the update did.

    Attributes
    ----------
    rho : ndarray
        Estimates of the iteration's experiment.
    J : float
        Its measured cost (eq. 3.27); NaN if the experiment could not run.
    gradient : ndarray
        ``dJ/drho`` (or ``dJ/dk`` for 'identify'); NaN when rejected.
    experiments : int
        Experiments run so far, this iteration's included.
    k : ndarray
        Controller gains of the experiment.
    stable_estimate : bool
        Whether the loop built from the estimates (the ``T-hat`` of eq. 3.52) is stable.
    rejected : bool
        Whether the iteration failed (unstable rig, J rise, non-finite gradient) and was not used.
    """

    rho: np.ndarray
    J: float
    gradient: np.ndarray
    experiments: int
    k: np.ndarray = None
    stable_estimate: bool = True
    rejected: bool = False


@dataclass
class IFTResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    history : list of IFTIteration
        One entry per experiment-and-update.
    rho : ndarray
        Final estimates (after the last update).
    k : ndarray
        Final controller gains (``k(rho)``, or the directly tuned gains of 'identify').
    best : IFTIteration
        The iteration with the lowest measured ``J``.
    experiments : int
        Experiments run on the rig.
    status : str
        ``'completed'`` or why the run stopped early (``'diverged: ...'``).
    last_data : ExperimentData
        The last experiment's record.
    first_data : ExperimentData
        The first experiment's record.
    best_data : ExperimentData
        The record of the best accepted iteration.
    backoffs : int
        Back-offs taken (safeguard ``backoff``).
    final_step_size : float
        ``gamma`` at the end (halved by each back-off).
    """

    history: list
    rho: np.ndarray
    k: np.ndarray
    best: IFTIteration
    experiments: int
    status: str
    settings: IFTSettings
    first_data: ExperimentData = field(repr=False)
    last_data: ExperimentData = field(repr=False)
    best_data: ExperimentData = field(repr=False, default=None)
    backoffs: int = 0
    final_step_size: float = float("nan")

    @property
    def accepted(self) -> list:
        """The iterations whose experiment and gradient were used."""
        return [h for h in self.history if not h.rejected]

    @property
    def J_accepted(self) -> np.ndarray:
        """Measured cost of the accepted iterations."""
        return np.array([h.J for h in self.accepted])

    @property
    def J(self) -> np.ndarray:
        """Measured cost per iteration."""
        return np.array([h.J for h in self.history])

    @property
    def rho_history(self) -> np.ndarray:
        """Estimates per iteration, shape (iterations, 7)."""
        return np.array([h.rho for h in self.history])

    def estimates(self) -> dict[str, float]:
        """Final estimates by name."""
        return dict(zip(RHO_NAMES, self.rho.tolist()))


def cost(y_m, y) -> float:
    """Eq. 3.27 with ``L_y = 1``: ``J = sum(ytilde^2) / (2N)``."""
    e = np.asarray(y_m) - np.asarray(y)
    return float(0.5 * np.mean(e**2))


def output_gradient(data: ExperimentData, rho, settings: IFTSettings, rig: Experiment | None = None,
                    truth: TwoMassParameters | None = None) -> tuple[float, np.ndarray, np.ndarray, int]:
    """Cost, its gradient w.r.t. ``rho`` (eq. 3.49) and the Gauss-Newton matrix ``R`` from one record.

    ``T_o`` comes from ``rho`` itself (``thesis``), the true plant (``oracle``) or two gradient
    experiments on ``rig`` (``conventional``). Returns ``(J, dJ/drho, R, extra experiments)``; eq. 3.50's
    ``R`` is the diagonal of this ``R``.
    """
    rho = np.asarray(rho, dtype=float)
    M = np.array(gain_jacobian()(rho)) if settings.controller_gradient == "exact" else step3_M(rho)
    if settings.method == "conventional":
        if rig is None:
            raise InputError("conventional IFT needs the rig for its gradient experiments")
        return gain_gradient(data, gains(rho), M, settings.controller, rig=rig)
    plant = truth.vector() if settings.method == "oracle" else plant_from_rho(rho)
    return gain_gradient(data, gains(rho), M, settings.controller, plant=plant)


def gain_gradient(data: ExperimentData, k, M, ctrl: TwoDOFSettings, plant=None, rig: Experiment | None = None):
    """``J``, ``dJ/dtheta``, Gauss-Newton ``R`` and extra experiments for parameters with ``dk/dtheta = M``.

    ``dy/dtheta = T_o (r^T M)``: the regressor filtered by ``T_o`` of ``plant`` (noise free), or by the
    rig through two gradient experiments when ``plant`` is None.
    """
    r, y_m = regressors(data.r, data.y, ctrl)
    e = y_m - data.y
    if plant is None:
        filtered, extra = _gradient_experiments(rig, data, k, ctrl), 2
    else:
        filtered, extra = loop_filter(r, plant, k, ctrl), 0  # T_o applied to each regressor (6 x N)
    n = e.size
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable T-hat overflows: reported by tune
        # d ytilde/d theta = -(F^T M) with F = T_o r (6 x N): reduce with F before multiplying by M.
        gradient = -(M.T @ (filtered @ e)) / n
        R = M.T @ (filtered @ filtered.T) @ M / n  # Gauss-Newton matrix; eq. 3.50 keeps its diagonal
    return cost(y_m, data.y), gradient, R, extra


def sensitivity(data: ExperimentData, rho, settings: IFTSettings, truth: TwoMassParameters | None = None):
    """``d ytilde / d rho`` (N x 7) along a record, with ``T_o`` from ``rho`` (or the truth for 'oracle')."""
    rho = np.asarray(rho, dtype=float)
    r, _ = regressors(data.r, data.y, settings.controller)
    plant = truth.vector() if truth is not None else plant_from_rho(rho)
    return -(loop_filter(r, plant, gains(rho), settings.controller).T @ np.array(gain_jacobian()(rho)))


def _gradient_experiments(rig: Experiment, data: ExperimentData, k, ctrl: TwoDOFSettings) -> np.ndarray:
    """``T_o`` applied to the regressor by two experiments on the rig (conventional IFT).

    Experiment A injects ``u_m`` at the controller output (no command): ``y_A = T_o u_m``; the
    reference-model rows of the regressor are ``F_j(u_m)`` with linear filters ``F_j``, so
    ``T_o F_j u_m = F_j y_A``. Experiment B injects the measured error ``ytilde``:
    ``y_B = T_o ytilde``, and ``T_o x_I = Ts/(z-1) y_B``.
    """
    step = DiscreteController(feedback_step(ctrl), k, name="IFT gradient experiment")
    r_nominal, y_m = regressors(data.r, data.y, ctrl)
    y_a = rig.run_controller(step, data.r).y
    y_b = rig.run_controller(step, y_m - data.y).y
    # F_j applied to y_A: the regressor of command y_A with y = 0 gives [x_m rows of y_A, ...]
    r_a, _ = regressors(y_a, np.zeros(y_a.size), ctrl)
    integral = np.concatenate([[0.0], np.cumsum(y_b)[:-1]]) * ctrl.Ts
    return np.vstack([y_b, integral, r_a[2:6]])


def tune(rig: Experiment, rho0, u_m, settings: IFTSettings, truth: TwoMassParameters | None = None,
         progress=None, on_experiment=None) -> IFTResult:
    """Run IFT on ``rig`` from the estimates ``rho0`` with the command ``u_m`` (thesis Steps 1-4).

    Parameters
    ----------
    rig : Experiment
        The virtual ECP 205 or a real rig.
    rho0 : array_like
        Initial estimates, ordered as :data:`RHO_NAMES` (Step 1).
    u_m : array_like
        Command of every experiment (rad/s).
    settings : IFTSettings
        Method, iterations, step size, safeguards.
    truth : TwoMassParameters, optional
        The true plant, for the ``oracle`` method.
    progress : callable, optional
        ``progress(iteration, J, rho, accepted)`` after each iteration, with the estimates its
        experiment used.
    on_experiment : callable, optional
        ``on_experiment(iteration, data)`` with each iteration's main experiment.

    Returns
    -------
    IFTResult
        A run whose measured cost becomes non-finite or grows above 1e6 times the first, whose
        physical estimates leave the positive range, or whose loop goes unstable on the rig stops
        and reports its best iterate.
    """
    rho = np.asarray(rho0, dtype=float).copy()
    if rho.size != 7:
        raise InputError(f"rho0: expected 7 values {', '.join(RHO_NAMES)}, got {rho.size}")
    if settings.method == "oracle" and truth is None:
        raise InputError("the oracle method needs the true plant (truth=...)")
    u_m = np.asarray(u_m, dtype=float).ravel()
    ctrl = settings.controller
    k = gains(rho)
    history, experiments, status = [], 0, "completed"
    first = last = best_data = None
    gamma = settings.step_size
    guard = settings.safeguards
    good = None  # (rho, k, step direction, J) of the last accepted iteration, for the back-off
    backoffs = 0
    for iteration in range(settings.iterations):
        used_rho, used_k = rho.copy(), k.copy()
        data, J, grad, R = None, float("nan"), None, None
        failure = _before_experiment(rho, k, settings)
        if failure is None:
            try:
                data = rig.run_controller(two_dof_controller(k, ctrl), u_m)
            except InputError:  # the rig returned NaN or inf
                failure = "the closed loop on the rig went unstable"
            experiments += 1
        if data is not None:
            if data.r is None:
                data = replace(data, r=u_m)
            first = first or data
            last = data
            if on_experiment:
                on_experiment(iteration, data)
            if settings.method == "identify":
                rho[2:] = _identify_plant(data, rho, warm=good is not None)
                used_rho = rho.copy()
            J = cost(regressors(u_m, data.y, ctrl)[1], data.y)
            failure = _after_experiment(J, history, good, guard)
            if failure is None:  # only now the gradient (and conventional IFT's two extra experiments)
                try:
                    if settings.method == "identify":
                        _, grad, R, extra = gain_gradient(data, k, np.eye(6), ctrl, plant=plant_from_rho(rho))
                    else:
                        _, grad, R, extra = output_gradient(data, rho, settings, rig, truth)
                except InputError:
                    failure, extra = "a gradient experiment went unstable on the rig", 2
                experiments += extra
                if failure is None and not (np.all(np.isfinite(grad)) and np.all(np.isfinite(R))):
                    failure = "the gradient is not finite (the loop through which it is filtered is unstable)"
        if failure is not None:
            history.append(IFTIteration(used_rho, float(J), np.full(rho.size, np.nan), experiments, k=used_k,
                                        stable_estimate=False, rejected=True))
            if progress:
                progress(iteration, J, used_rho, False)
            if guard.backoff and good is not None and backoffs < 10:
                # Back off: return to the last accepted estimates with half the step.
                backoffs += 1
                gamma /= 2
                rho, k = _update(good[0], good[1], gamma * good[2], settings, ctrl)
                continue
            status = f"diverged at iteration {iteration}: {failure}"
            break
        history.append(IFTIteration(used_rho, J, grad, experiments, k=used_k,
                                    stable_estimate=loop_is_stable(plant_from_rho(used_rho), used_k, ctrl)))
        if best_data is None or J < min(h.J for h in history[:-1] if not h.rejected):
            best_data = data
        if progress:
            progress(iteration, J, used_rho, True)
        direction = _direction(grad, R, settings.update)
        good = (used_rho, used_k, direction, J)
        rho, k = _update(rho, k, gamma * direction, settings, ctrl)
    accepted = [h for h in history if not h.rejected]
    if not accepted:
        raise InputError(f"the initial controller failed on the rig ({status}): start from a stabilising controller")
    best = min(accepted, key=lambda h: h.J)
    return IFTResult(history=history, rho=rho, k=k, best=best, experiments=experiments, status=status,
                     settings=settings, first_data=first, last_data=last, best_data=best_data, backoffs=backoffs,
                     final_step_size=gamma)


def _direction(grad: np.ndarray, R: np.ndarray, update: str) -> np.ndarray:
    """``R^-1 grad`` for the update of eq. 3.48 (``R`` the full Gauss-Newton matrix)."""
    diag = np.diag(R).copy()
    diag[diag <= 0] = 1.0
    if update == "diagonal":
        return grad / diag
    scale = np.sqrt(diag)  # solve in scaled coordinates: entries of rho span six decades
    scaled = R / np.outer(scale, scale)
    # Minimum-norm solution: directions R cannot see (the null direction of k(rho)) get no step.
    return np.linalg.lstsq(scaled, grad / scale, rcond=1e-8)[0] / scale


def _before_experiment(rho, k, settings: IFTSettings) -> str | None:
    """Why the estimates must not be tried on the rig at all, or None."""
    if settings.method != "identify":
        negative = [n for n, v in zip(RHO_NAMES[2:], rho[2:]) if not v > 0]
        if negative:
            return f"physical estimate(s) {', '.join(negative)} left the positive range"
    if not np.all(np.isfinite(k)):
        return "the gains are not finite"
    return None


def _after_experiment(J: float, history: list, good, guard: Safeguards) -> str | None:
    """Why a measured experiment cannot be used, or None (``good[3]``: the last accepted J)."""
    if not np.isfinite(J) or (history and J > 1e6 * history[0].J):
        return f"J = {J:.3g}"
    if guard.backoff and good is not None and J > guard.backoff_factor * good[3]:
        return f"J rose from {good[3]:.3g} to {J:.3g}"
    return None


def _update(rho, k, step, settings: IFTSettings, ctrl: TwoDOFSettings):
    """New ``(rho, k)`` after a step: on the gains for 'identify', on ``rho`` otherwise."""
    rho = np.array(rho, dtype=float)
    if settings.method == "identify":
        k = _safe_gain_step(np.asarray(k, dtype=float), step, plant_from_rho(rho), ctrl)
        rho[:2] = k[:2]
        return rho, k
    rho, _ = _apply_step(rho, step, settings.safeguards, ctrl)
    return rho, gains(rho)


def _identify_plant(data: ExperimentData, rho, warm: bool) -> np.ndarray:
    """Physical estimates (rho order) from one closed-loop record.

    ``warm``: start from the previous estimates alone (they came from the previous record). Otherwise,
    or when that fails, two starts, the previous estimates and the record's own ARX/Steiglitz-McBride
    guess; the lower converged cost wins (:func:`identification.two_mass.identify_two_mass`).

    Output-error PEM is consistent in closed loop here because the disturbance is white output noise,
    so ``H = 1`` is the true noise model (the direct method). A failed fit keeps the old estimates.
    """
    from identification.pem import PEMSettings, pem
    from identification.two_mass import identify_two_mass

    record = ExperimentData(data.t, data.u, data.y, data.Ts)
    settings = PEMSettings(max_nfev=50)
    result = None
    if warm:
        result = pem(two_mass_model(), record, plant_from_rho(rho), settings)
    if result is None or not result.converged:
        try:
            result, _ = identify_two_mass(record, dict(zip(TwoMassParameters.names, plant_from_rho(rho))), settings,
                                          structure_checks=False)
        except InputError:
            return np.asarray(rho, dtype=float)[2:]
    if not result.converged:  # closed loop: the input-independence test does not apply, convergence is the criterion
        return np.asarray(rho, dtype=float)[2:]
    J1, C1, J2, C2, K1 = result.x
    return np.array([J1, J2, C1, C2, K1])


def _safe_gain_step(k, step, plant, ctrl: TwoDOFSettings) -> np.ndarray:
    """``k - step`` with ``KP, KI >= 0``, halved (up to 10 times) while the loop with the identified
    plant is unstable."""
    for _ in range(11):
        new = k - step
        new[:2] = np.maximum(new[:2], 0.0)
        if loop_is_stable(plant, new, ctrl):
            return new
        step = step / 2
    return k


def _apply_step(rho, step, guard: Safeguards, ctrl: TwoDOFSettings) -> tuple[np.ndarray, int]:
    """``rho - step`` with the enabled safeguards; returns the new estimates and the halvings used."""
    if guard.max_relative_step is not None:
        limit = guard.max_relative_step * np.abs(rho[2:])
        step = step.copy()
        step[2:] = np.clip(step[2:], -limit, limit)
    halvings = 0
    while True:
        new = rho - step
        if guard.project_gains:
            new[0] = np.clip(new[0], 0.0, guard.kp_max)
            new[1] = max(new[1], 0.0)
            new[2:] = np.maximum(new[2:], 1e-3 * np.abs(rho[2:]))
        if not guard.stability_check or halvings >= 10 or (
                np.all(new[2:] > 0) and loop_is_stable(plant_from_rho(new), gains(new), ctrl)):
            return new, halvings
        step = step / 2
        halvings += 1

