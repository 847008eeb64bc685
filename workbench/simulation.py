"""CasADi simulation core: one-sample discretisers and whole-experiment rollouts.

Every discretiser returns a Function with the I/O names of ``casadi.integrator``,
``(x0, u, p) -> (xf)``, holding ``u`` constant over one sample (zero-order hold), so a fixed-step
RK4, CVODES and the exact linear map swap freely. An experiment of ``N`` samples is that Function
unrolled with ``mapaccum``: one call, with exact sensitivities with respect to ``p`` and ``x0``.

Sample convention: ``x[:, k]`` is the state at ``t_k = k Ts`` before ``u[:, k]`` is applied, and
``y[:, k] = h(x[:, k], u[:, k], p)``; the result also carries the final state ``x_N``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from workbench.compile import compiled, evaluate
from workbench.errors import InputError, require_positive
from workbench.plants.base import LinearStateSpaceModel, StateSpaceModel

METHODS = ("zoh", "rk4", "cvodes")


@dataclass(frozen=True)
class SimulationResult:
    """Sampled trajectories of one experiment.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times (s).
    x : ndarray, shape (nx, N)
        States at the sample times.
    u : ndarray, shape (nu, N)
        Inputs, held over each sample.
    y : ndarray, shape (ny, N)
        Outputs at the sample times.
    x_final : ndarray, shape (nx,)
        State at ``t_N = N Ts``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x_final: np.ndarray = field(repr=False)


def rk4_step(model: StateSpaceModel, Ts: float, substeps: int = 8) -> ca.Function:
    """Fixed-step RK4 over one sample with zero-order-hold input.

    Parameters
    ----------
    model : StateSpaceModel
        Continuous-time model.
    Ts : float
        Sampling interval (s).
    substeps : int, default 8
        RK4 steps per sample.

    Returns
    -------
    casadi.Function
        ``F(x0, u, p) -> (xf)``, the integrator's I/O names.
    """
    Ts = require_positive("Ts", Ts, "s")
    if int(substeps) != substeps or substeps < 1:
        raise InputError(f"substeps must be a positive integer, got {substeps!r}")
    x0 = ca.SX.sym("x0", model.nx)
    u = ca.SX.sym("u", model.nu)
    p = ca.SX.sym("p", model.np)
    h = Ts / substeps
    x = x0
    for _ in range(int(substeps)):
        k1 = model.f(x, u, p)
        k2 = model.f(x + h / 2 * k1, u, p)
        k3 = model.f(x + h / 2 * k2, u, p)
        k4 = model.f(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x0, u, p], [x], ["x0", "u", "p"], ["xf"])


def cvodes_step(model: StateSpaceModel, Ts: float, abstol: float = 1e-12, reltol: float = 1e-10) -> ca.Function:
    """CVODES over one sample with zero-order-hold input, wrapped to ``(x0, u, p) -> (xf)``."""
    Ts = require_positive("Ts", Ts, "s")
    x = ca.MX.sym("x", model.nx)
    u = ca.MX.sym("u", model.nu)
    p = ca.MX.sym("p", model.np)
    dae = {"x": x, "u": u, "p": p, "ode": model.f(x, u, p)}
    integrator = ca.integrator("cvodes", "cvodes", dae, 0.0, Ts, {"abstol": abstol, "reltol": reltol})
    x0 = ca.MX.sym("x0", model.nx)
    xf = integrator(x0=x0, u=u, p=p)["xf"]
    return ca.Function("F", [x0, u, p], [xf], ["x0", "u", "p"], ["xf"])


@lru_cache(maxsize=64)
def zoh_matrices(model: LinearStateSpaceModel, Ts: float, squarings: int = 10) -> ca.Function:
    """Exact-in-the-limit ZOH discretisation ``(p) -> (Phi, Gamma)`` of a linear model.

    One RK4 step of length ``Ts / 2**squarings`` is a linear map ``x -> Phi_h x + Gamma_h u``;
    composing it ``2**squarings`` times by repeated squaring (``Phi <- Phi^2``,
    ``Gamma <- Phi Gamma + Gamma``) gives the RK4 map with ``2**squarings`` substeps. Its error
    against ``expm`` is ``O((|lambda| Ts / 2**squarings)^4)``, below 1e-12 relative for the ECP
    plant at the default, so this is a scaling-and-squaring matrix exponential built from the
    integrator itself, differentiable in ``p``.
    """
    Ts = require_positive("Ts", Ts, "s")
    step = rk4_step(model, Ts / 2**squarings, substeps=1)
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.nu)
    p = ca.SX.sym("p", model.np)
    xf = step(x, u, p)
    phi = ca.jacobian(xf, x)
    gamma = ca.jacobian(xf, u)
    for _ in range(squarings):
        phi, gamma = phi @ phi, phi @ gamma + gamma
    return ca.Function("zoh", [p], [phi, gamma], ["p"], ["Phi", "Gamma"])


def _linear_step(nx: int, nu: int) -> ca.Function:
    x0 = ca.SX.sym("x0", nx)
    u = ca.SX.sym("u", nu)
    phi = ca.SX.sym("Phi", nx, nx)
    gamma = ca.SX.sym("Gamma", nx, nu)
    return ca.Function("F", [x0, u, phi, gamma], [phi @ x0 + gamma @ u], ["x0", "u", "Phi", "Gamma"], ["xf"])


def experiment_function(
    model: StateSpaceModel, Ts: float, n_samples: int, method: str = "zoh", substeps: int = 8
) -> ca.Function:
    """The whole experiment as one symbolic Function ``(x0, u, p) -> (x, y, xf)``.

    Parameters
    ----------
    model : StateSpaceModel
        Model to simulate; ``method='zoh'`` requires a :class:`LinearStateSpaceModel`.
    Ts : float
        Sampling interval (s).
    n_samples : int
        Number of samples N.
    method : {'zoh', 'rk4', 'cvodes'}
        ``'zoh'``: linear map of :func:`zoh_matrices` computed once from ``p`` and unrolled;
        ``'rk4'``: :func:`rk4_step` unrolled; ``'cvodes'``: :func:`cvodes_step` unrolled.
    substeps : int
        RK4 substeps per sample for ``method='rk4'``.

    Returns
    -------
    casadi.Function
        Inputs ``x0 (nx)``, ``u (nu x N)``, ``p (np)``; outputs ``x (nx x N)``, ``y (ny x N)``,
        ``xf (nx)``.
    """
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if int(n_samples) != n_samples or n_samples < 1:
        raise InputError(f"n_samples must be a positive integer, got {n_samples!r}")
    n = int(n_samples)
    x0 = ca.MX.sym("x0", model.nx)
    u = ca.MX.sym("u", model.nu, n)
    p = ca.MX.sym("p", model.np)
    if method == "zoh":
        if not isinstance(model, LinearStateSpaceModel):
            raise InputError(f"method 'zoh' needs a linear model; {model.name} is not: use 'rk4' or 'cvodes'")
        phi, gamma = zoh_matrices(model, Ts)(p)
        states = _linear_step(model.nx, model.nu).mapaccum("rollout", n)(x0, u, phi, gamma)
    else:
        step = rk4_step(model, Ts, substeps) if method == "rk4" else cvodes_step(model, Ts)
        states = step.mapaccum("rollout", n)(x0, u, ca.repmat(p, 1, n))
    x = ca.horzcat(x0, states[:, : n - 1])
    y = model.h.map(n)(x, u, ca.repmat(p, 1, n))
    return ca.Function(f"{model.name}_experiment", [x0, u, p], [x, y, states[:, n - 1]],
                       ["x0", "u", "p"], ["x", "y", "xf"])


@lru_cache(maxsize=32)
def _compiled_experiment(model: StateSpaceModel, Ts: float, n_samples: int, method: str, substeps: int):
    fun = experiment_function(model, Ts, n_samples, method, substeps)
    # CVODES is a plugin call: generated C cannot inline it, keep it in the virtual machine.
    if method == "cvodes":
        return fun
    # Disk-cache key: the one-sample version of the same experiment (cheap) plus the length.
    one_sample = experiment_function(model, Ts, 1, method, substeps).serialize()
    return compiled(fun, key=f"{one_sample}|n={n_samples}")


def simulate(
    model: StateSpaceModel,
    params,
    u,
    Ts: float,
    x0=None,
    method: str = "zoh",
    substeps: int = 8,
) -> SimulationResult:
    """Simulate one experiment of ``model`` under the sampled input ``u``.

    Parameters
    ----------
    model : StateSpaceModel
        Model to simulate.
    params : array_like or parameter dataclass
        Parameter vector (or anything with ``.vector()``).
    u : array_like, shape (N,) or (nu, N)
        Input samples, held over each sample interval.
    Ts : float
        Sampling interval (s).
    x0 : array_like, optional
        Initial state; zero by default.
    method, substeps
        See :func:`experiment_function`.

    Returns
    -------
    SimulationResult
    """
    vector = params.vector() if hasattr(params, "vector") else np.asarray(params, dtype=float).ravel()
    if vector.size != model.np:
        raise InputError(f"params: {model.name} has {model.np} parameters, got {vector.size}")
    u = np.atleast_2d(np.asarray(u, dtype=float))
    if u.shape[0] != model.nu:
        u = u.T if u.shape[1] == model.nu else u
    if u.shape[0] != model.nu:
        raise InputError(f"u: expected {model.nu} input row(s), got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise InputError("u: contains NaN or inf")
    x0 = np.zeros(model.nx) if x0 is None else np.asarray(x0, dtype=float).ravel()
    if x0.size != model.nx:
        raise InputError(f"x0: expected {model.nx} values, got {x0.size}")
    fun = _compiled_experiment(model, float(Ts), u.shape[1], method, int(substeps))
    x, y, xf = evaluate(fun, x0, u, vector)
    return SimulationResult(t=np.arange(u.shape[1]) * float(Ts), x=x, u=u, y=y, x_final=xf.ravel())


def discrete_rollout(step: ca.Function, n_samples: int, name: str = "rollout") -> ca.Function:
    """Unroll a discrete-time step ``(x, u, p) -> (x_next, ...)`` (or ``(x, u) -> ...``) over ``n_samples`` samples.

    For hybrid models (stick-slip friction, MR dampers) and adaptive laws whose step is itself a
    discrete-time map. The first output is accumulated; ``u`` is ``nu x N`` and ``p``, where the step
    has one, is broadcast.

    Returns
    -------
    casadi.Function
        ``(x0, u, p) -> (x_next (nx x N), ...)``, or ``(x0, u) -> ...`` for a two-input step.
    """
    if step.n_in() not in (2, 3):
        raise ValueError(f"{step.name()}: a step takes (x, u) or (x, u, p), got {step.n_in()} inputs")
    n = int(n_samples)
    rollout = step.mapaccum(name, n)
    x0 = ca.MX.sym("x0", step.size1_in(0))
    u = ca.MX.sym("u", step.size1_in(1), n)
    inputs, names = [x0, u], ["x0", "u"]
    if step.n_in() == 3:
        inputs.append(ca.MX.sym("p", step.size1_in(2)))
        names.append("p")
    outs = rollout(*inputs[:2], *[ca.repmat(p, 1, n) for p in inputs[2:]])
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return ca.Function(name, inputs, list(outs), names, [step.name_out(i) for i in range(step.n_out())])


def compiled_discrete_rollout(step: ca.Function, n_samples: int, name: str = "rollout",
                              flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """:func:`discrete_rollout`, compiled to C (:func:`workbench.compile.compiled`).

    The cache key is the one-sample rollout's serialised form and the sample count, not the
    megabytes of the whole unrolled Function; it changes whenever the step or the wrapper does.
    """
    n = int(n_samples)
    one_sample = discrete_rollout(step, 1, name=name).serialize()
    return compiled(discrete_rollout(step, n, name=name), flags=flags, key=f"{one_sample}|n={n}")


def chunked_rollout(step: ca.Function, n_chunks: int, chunk: int = 1000, name: str = "rollout") -> ca.Function:
    """:func:`discrete_rollout` over ``n_chunks * chunk`` samples as a chain of one compiled chunk.

    The chunk (``chunk`` samples under ``mapaccum``) is compiled to C once per ``step`` and ``chunk``
    (disk-cached, so a new record length costs no compilation); the chain of ``n_chunks`` calls is
    one MX Function. CasADi's ``mapaccum`` over a compiled (external) Function takes seconds to
    construct beyond a few dozen repetitions, against milliseconds for the chain.

    Returns
    -------
    casadi.Function
        ``(x0, u (nu x n_chunks chunk), p) -> (x_next (nx x n_chunks chunk), ...)``, the outputs of
        ``step`` concatenated over the samples, as in :func:`discrete_rollout`.
    """
    n_chunks, chunk = int(n_chunks), int(chunk)
    inner = discrete_rollout(step, chunk, name=f"{name}_chunk_rollout")
    x0 = ca.MX.sym("x0", step.size1_in(0))
    u = ca.MX.sym("u", step.size1_in(1), chunk)
    p = ca.MX.sym("p", step.size1_in(2))
    outs = inner(x0, u, p)
    outs = list(outs) if isinstance(outs, (list, tuple)) else [outs]
    piece = compiled(ca.Function(f"{name}_chunk", [x0, u, p], [outs[0][:, -1], *outs]),
                     key=f"chunked_rollout|{step.serialize()}|chunk={chunk}")
    u_all = ca.MX.sym("u", step.size1_in(1), chunk * n_chunks)
    state, pieces = x0, []
    for k in range(n_chunks):
        state, *records = piece(state, u_all[:, k * chunk:(k + 1) * chunk], p)
        pieces.append(records)
    return ca.Function(name, [x0, u_all, p], [ca.horzcat(*column) for column in zip(*pieces)],
                       ["x0", "u", "p"], [step.name_out(i) for i in range(step.n_out())])
