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

The update is eq. 3.48 with the diagonal ``R`` of eq. 3.50.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from workbench.compile import compiled, evaluate
from workbench.controllers.cgt import RHO_NAMES, gain_jacobian, gains_from_rho
from workbench.controllers.two_dof import TwoDOFSettings, feedback_step, reference_step, two_dof_controller
from workbench.errors import InputError
from workbench.experiment import DiscreteController, Experiment, ExperimentData, _closed_loop_rollout
from workbench.plants.torsional import TwoMassParameters, two_mass_model

METHODS = ("thesis", "oracle", "conventional")
PLANT_OF_RHO = (2, 4, 3, 5, 6)  # rho indices of [J1, C1, J2, C2, K1]


def plant_from_rho(rho) -> np.ndarray:
    """The plant vector ``[J1, C1, J2, C2, K1]`` inside ``rho = [KP, KI, J1, J2, C1, C2, K1]``."""
    return np.asarray(rho, dtype=float)[list(PLANT_OF_RHO)]


def gains(rho) -> np.ndarray:
    """Controller gains ``k(rho)`` (eq. 3.34)."""
    return np.array(gains_from_rho()(np.asarray(rho, dtype=float))).ravel()


def step3_M(rho) -> np.ndarray:
    """``M`` implied by the controller gradients printed in Step 3 of thesis 3.4.2.

    Their ``C2`` and ``K1`` columns drop terms (THESIS-NOTES item 3): ``dKx3/dC2`` keeps ``-2 J2 K1``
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
    """``(u_m (1 x N), y (1 x N)) -> (r (6 x N), y_m (1 x N))``: eq. 3.7's regressor along a record."""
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
    return compiled(ca.Function("ift_regressors", [U, Y], [out[:6, :], out[6, :]], ["u_m", "y"], ["r", "y_m"]))


def regressors(u_m, y, settings: TwoDOFSettings) -> tuple[np.ndarray, np.ndarray]:
    """Regressor ``r`` (6 x N) and reference output ``y_m`` (N,) for the command ``u_m`` and output ``y``."""
    u_m = np.asarray(u_m, dtype=float).ravel()
    r, y_m = evaluate(_regressor_function(settings, u_m.size), u_m[None, :], np.asarray(y, dtype=float)[None, :])
    return r, y_m.ravel()


def loop_filter(signals: np.ndarray, plant, k, settings: TwoDOFSettings) -> np.ndarray:
    """``T_o`` of the plant ``plant`` with ``C_y(k)`` applied to each row of ``signals`` (noise free)."""
    signals = np.atleast_2d(signals)
    n = signals.shape[1]
    fun = _closed_loop_rollout(two_mass_model(), feedback_step(settings), settings.Ts, n, 0.0)
    n_xc = feedback_step(settings).size1_in(0)
    out = np.empty_like(signals)
    plant = np.asarray(plant, dtype=float)
    for i, row in enumerate(signals):
        yu, _ = evaluate(fun, np.zeros(3), np.zeros(n_xc), np.vstack([row, np.zeros(n)]), plant, k)
        out[i] = yu[0]
    return out


def loop_is_stable(plant, k, settings: TwoDOFSettings) -> bool:
    """Whether the feedback loop (plant ZOH, lead, delay, ``C_y``) is not unstable.

    Computed from the Jacobian of one closed-loop sample (a linear map). A spectral radius of 1 within
    1e-9 counts as stable: with ``KI = 0`` the integrator state is a decoupled pole at ``z = 1``.
    """
    fun = _loop_step(settings)
    A = np.array(fun(np.asarray(plant, dtype=float), np.asarray(k, dtype=float)))
    return bool(np.max(np.abs(np.linalg.eigvals(A))) < 1 + 1e-9)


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
    """

    project_gains: bool = False
    kp_max: float = 0.15
    stability_check: bool = False
    max_relative_step: float | None = None

    @property
    def any(self) -> bool:
        """Whether any safeguard is on."""
        return self.project_gains or self.stability_check or self.max_relative_step is not None


@dataclass(frozen=True)
class IFTSettings:
    """Settings of :func:`tune`.

    Attributes
    ----------
    method : {'thesis', 'oracle', 'conventional'}
        How ``T_o`` is obtained (module docstring).
    iterations : int
        Iterations (thesis: 40 for ratio 1:1, 70 for 1:3).
    step_size : float
        ``gamma`` of eq. 3.48 (the thesis does not give it).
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
    safeguards: Safeguards = Safeguards()
    controller: TwoDOFSettings = TwoDOFSettings()

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise InputError(f"iterations must be a positive integer, got {self.iterations!r}")
        if not (self.step_size > 0):
            raise InputError(f"step_size must be > 0, got {self.step_size!r}")
        if self.controller_gradient not in ("exact", "step3"):
            raise InputError(f"controller_gradient must be 'exact' or 'step3', got {self.controller_gradient!r}")


@dataclass
class IFTIteration:
    """One iteration: the estimates used, the measured cost and what the update did."""

    rho: np.ndarray
    J: float
    gradient: np.ndarray
    experiments: int
    step_halvings: int = 0
    stable_estimate: bool = True


@dataclass
class IFTResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    history : list of IFTIteration
        One entry per experiment-and-update.
    rho : ndarray
        Final estimates (after the last update).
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
    """

    history: list
    rho: np.ndarray
    best: IFTIteration
    experiments: int
    status: str
    settings: IFTSettings
    first_data: ExperimentData = field(repr=False)
    last_data: ExperimentData = field(repr=False)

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
    """Cost, its gradient (eq. 3.49) and the ``R`` diagonal (eq. 3.50) from one closed-loop record.

    Returns ``(J, dJ/drho, diag R, extra experiments used)``.
    """
    ctrl = settings.controller
    r, y_m = regressors(data.r, data.y, ctrl)
    e = y_m - data.y
    rho = np.asarray(rho, dtype=float)
    k = gains(rho)
    M = np.array(gain_jacobian()(rho)) if settings.controller_gradient == "exact" else step3_M(rho)
    extra = 0
    if settings.method == "conventional":
        if rig is None:
            raise InputError("conventional IFT needs the rig for its gradient experiments")
        filtered = _gradient_experiments(rig, data, k, ctrl)
        extra = 2
    else:
        plant = truth.vector() if settings.method == "oracle" else plant_from_rho(rho)
        filtered = loop_filter(r, plant, k, ctrl)  # T_o applied to each regressor (6 x N)
    dy = (filtered.T @ M)  # N x 7: dy/drho = T_o (dv/drho)
    d_ytilde = -dy
    gradient = np.mean(e[:, None] * d_ytilde, axis=0)
    R = np.mean(d_ytilde**2, axis=0)
    return cost(y_m, data.y), gradient, R, extra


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
         progress=None) -> IFTResult:
    """Run IFT on ``rig`` from the estimates ``rho0`` with the command ``u_m`` (thesis Steps 1-4).

    A run whose measured cost becomes non-finite, or grows above 1e6 times the first, stops and
    reports its best iterate.
    """
    rho = np.asarray(rho0, dtype=float).copy()
    if rho.size != 7:
        raise InputError(f"rho0: expected 7 values {', '.join(RHO_NAMES)}, got {rho.size}")
    if settings.method == "oracle" and truth is None:
        raise InputError("the oracle method needs the true plant (truth=...)")
    ctrl = settings.controller
    guard = settings.safeguards
    history, experiments, status = [], 0, "completed"
    first = last = None
    for iteration in range(settings.iterations):
        data = rig.run_controller(two_dof_controller(gains(rho), ctrl), u_m)
        experiments += 1
        first = first or data
        last = data
        J, grad, R, extra = output_gradient(data, rho, settings, rig, truth)
        experiments += extra
        if not np.isfinite(J) or (history and J > 1e6 * history[0].J):
            status = f"diverged at iteration {iteration}: J = {J:.3g}"
            history.append(IFTIteration(rho.copy(), float(J), grad, experiments, stable_estimate=False))
            break
        step = settings.step_size * grad / np.where(R > 0, R, 1.0)
        new, halvings = _apply_step(rho, step, guard, ctrl)
        history.append(IFTIteration(rho.copy(), J, grad, experiments, halvings,
                                    loop_is_stable(plant_from_rho(rho), gains(rho), ctrl)))
        if progress:
            progress(iteration, J, rho)
        rho = new
    finite = [h for h in history if np.isfinite(h.J)]
    best = min(finite, key=lambda h: h.J) if finite else history[-1]
    return IFTResult(history=history, rho=rho, best=best, experiments=experiments, status=status,
                     settings=settings, first_data=first, last_data=last)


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
