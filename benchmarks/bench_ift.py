"""Benchmark: one IFT iteration (15,000-sample closed-loop experiment + exact gradient) against plain Python loops.

Target (issue): "One IFT iteration (a 15,000-sample closed-loop experiment plus its exact gradient)
under 20 ms, and at least 10x faster than a plain Python-loop implementation of the same iteration."

Setup: ``rho = [KP, KI, J1, J2, C1, C2, K1] = [0.1, 0.01, 2.43e-3, 1.89e-3, 1.26e-3, 1.14e-3, 0.807]``
(the plant part is ``THESIS_RATIO_1_1``, so the thesis' estimated loop is the true one); command
``u_m``: 15000 samples of levels uniform in +-10 rad/s held 2 s, from ``rng = default_rng(--seed)``;
rig ``VirtualECP205(THESIS_RATIO_1_1, rng)`` (default sensor: 0.01 rad/s noise, 16000-count encoder).

Ours, one accepted iteration as ``identification.ift.tune``'s loop body does it with
``IFTSettings(method='thesis')`` (safeguards off): ``k = gains(rho)``; ``data =
rig.run_controller(two_dof_controller(k, TwoDOFSettings()), u_m)``; ``J, grad, R =
output_gradient(data, rho, settings)``; tune's failure tests (``_before_experiment``, ``_after_experiment``) and the stability flag it
records (``loop_is_stable``); the update of eq. 3.48 with the new gains (``_update``).
Timed whole and in pieces: experiment, ``regressors``, ``loop_filter`` (T_o applied to the 6 regressor
rows) and the rest (M, gains, gradient and R, stability flag, update), plus the compiled kernels
alone (``Function.buffer`` bound once) to show what ``workbench.compile.evaluate`` adds.

Baselines, the same iteration in plain numpy/Python written here (default controller settings:
phase lead on, no computation delay):

* B1 numpy loop: ``scipy.linalg.expm`` ZOH of the rig plant and of the estimated plant, the
  closed-loop experiment of eq. 3.7 (delta-operator input generator and reference model, integral
  action, phase lead ``2 u_p(k) - u_p(k-1)``, noise and encoder quantisation) sample by sample with
  numpy vectors; the regressor sample by sample; the 6 regressor rows filtered through the estimated
  closed loop sample by sample (one loop, the 6 rows as columns of a 3 x 6 state); gains and
  ``M = dk/drho`` of eq. 3.34/3.41 in closed form; gradient, R, update and stability flag in numpy;
* B2 scalar loop: the same with Python floats (no numpy inside the loops, rows filtered one by one).

Before timing, both baselines are checked against ours on a noise-free record
(``SensorSettings(0, None)``): J, gradient, R, the new rho, and the records themselves, to 1e-8
relative. The 10x target is decided against the faster baseline.

Also measured: the extra cost per iteration of ``method='identify'``
(``identification.ift._identify_plant``: PEM of the five plant parameters on the closed-loop
record, ``warm`` from the previous estimates alone as tune does after the first iteration, or
``cold`` with two starts, the previous estimates and the data's own ARX guess), with its parts,
and tune's whole 'identify' loop body both ways.

Run: ``python benchmarks/bench_ift.py [--quick] [--strict] [--seed S] [--cold-cache] [--blas-threads N]``.
Exit code 0 unless ``--strict`` is given and a target fails.
"""

from __future__ import annotations

import sys

from _common import add_cold_cache_option, make_parser, parse_args, use_cold_cache

_PARSER = make_parser(__doc__, quick_help="fewer repeats; B1 runs once (a smoke run, ~20 s)",
                      repeats_help="timed runs of our iteration and of each piece (default 31, quick 7)",
                      seed_help="seed of the command u_m and of the rig noise")
_PARSER.add_argument("--baseline-repeats", type=int, default=None, help="timed runs of each baseline (default 5, quick 1)")
_PARSER.add_argument("--identify-repeats", type=int, default=None,
                     help="timed runs of the 'identify' pieces (default 7, quick 2)")
add_cold_cache_option(_PARSER, "iteration")
ARGS = parse_args(_PARSER)  # sets the BLAS threads: before numpy is imported
_TMP_CACHE = use_cold_cache(ARGS, "bench_ift_cache_")

import copy  # noqa: E402
import datetime  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from _common import (ONCE, assert_same_plant, buffer_kernel, expm_zoh, library_files, machine_line, measure,  # noqa: E402
                     scipy_matrices)
from identification import ift  # noqa: E402
from identification.ift import (IFTSettings, cost, gains, loop_filter, loop_is_stable, output_gradient,  # noqa: E402
                                plant_from_rho, regressors)
from identification.linear import two_mass_initial_guess  # noqa: E402
from identification.pem import PEMSettings, pem  # noqa: E402
from workbench.compile import cache_dir, evaluate  # noqa: E402
from workbench.controllers.cgt import gain_jacobian  # noqa: E402
from workbench.controllers.two_dof import TwoDOFSettings, two_dof_controller  # noqa: E402
from workbench.experiment import ExperimentData, SensorSettings, VirtualECP205, _closed_loop_rollout  # noqa: E402
from workbench.plants.torsional import THESIS_RATIO_1_1, TwoMassParameters, two_mass_model  # noqa: E402

TS = 0.01
N = 15000
HOLD_S = 2.0
LEVEL = 10.0  # rad/s
RHO = np.array([0.1, 0.01, 2.43e-3, 1.89e-3, 1.26e-3, 1.14e-3, 0.807])
TARGET_MS = 20.0
TARGET_SPEEDUP = 10.0
AGREE_RTOL = 1e-8


def command(rng) -> np.ndarray:
    """``u_m``: levels uniform in +-LEVEL held HOLD_S seconds, N samples."""
    hold = int(round(HOLD_S / TS))
    return np.repeat(rng.uniform(-LEVEL, LEVEL, size=-(-N // hold)), hold)[:N]


# --------------------------------------------------------------------------------------------
# ours: tune's iteration body (method 'thesis', safeguards off), whole and in pieces
# --------------------------------------------------------------------------------------------

def ours_iteration(rig, rho, u_m, settings: IFTSettings):
    """tune's loop body for one accepted iteration (``method='thesis'``)."""
    ctrl = settings.controller
    k = gains(rho)
    data = rig.run_controller(two_dof_controller(k, ctrl), u_m)
    J, grad, R, _ = output_gradient(data, rho, settings)
    failure = ift._before_experiment(rho, k, settings) or ift._after_experiment(J, [], None, settings.safeguards)
    stable = loop_is_stable(plant_from_rho(rho), k, ctrl)
    direction = ift._direction(grad, R, settings.update)
    new, k_new = ift._update(rho, k, settings.step_size * direction, settings, ctrl)
    return dict(J=J, grad=grad, R=np.diag(R), rho_new=new, k_new=k_new, stable=stable, failure=failure, data=data)


def ours_rest(data, rho, r, y_m, filtered, settings: IFTSettings):
    """What the iteration does besides the experiment, ``regressors`` and ``loop_filter``.

    The remaining lines of ``output_gradient``/``gain_gradient`` (M, the gains, the plant vector,
    gradient, R, J) and of tune's loop body (failure test, stability flag, update), as the library
    writes them.
    """
    ctrl = settings.controller
    M = np.array(gain_jacobian()(rho))
    k = gains(rho)
    plant_from_rho(rho)
    grad, R, J = numpy_part(y_m, data.y, filtered, M)
    ift._before_experiment(rho, k, settings) or ift._after_experiment(J, [], None, settings.safeguards)
    stable = loop_is_stable(plant_from_rho(rho), k, ctrl)
    direction = ift._direction(grad, R, settings.update)
    new, k_new = ift._update(rho, k, settings.step_size * direction, settings, ctrl)
    return J, grad, R, new, k_new, stable


def numpy_part(y_m, y, filtered, M):
    """The numpy lines of ``gain_gradient``: ``d_ytilde``, gradient, R and J."""
    e = y_m - y
    n = e.size
    with np.errstate(over="ignore", invalid="ignore"):
        gradient = -(M.T @ (filtered @ e)) / n
        R = M.T @ (filtered @ filtered.T) @ M / n
    return gradient, R, cost(y_m, y)


def identify_iteration(rig, rho, u_m, settings: IFTSettings, warm: bool):
    """tune's loop body with ``method='identify'`` (``warm``: every iteration after the first)."""
    ctrl = settings.controller
    rho = rho.copy()
    k = gains(rho)
    data = rig.run_controller(two_dof_controller(k, ctrl), u_m)
    rho[2:] = ift._identify_plant(data, rho, warm=warm)
    J, grad, R, _ = ift.gain_gradient(data, k, np.eye(6), ctrl, plant=plant_from_rho(rho))
    ift._after_experiment(J, [], None, settings.safeguards)
    loop_is_stable(plant_from_rho(rho), k, ctrl)
    direction = ift._direction(grad, R, settings.update)
    return ift._update(rho, k, settings.step_size * direction, settings, ctrl)


# --------------------------------------------------------------------------------------------
# baselines: the same iteration in plain numpy / Python
# --------------------------------------------------------------------------------------------

def plant_vector(rho) -> np.ndarray:
    """``[J1, C1, J2, C2, K1]`` from ``rho = [KP, KI, J1, J2, C1, C2, K1]``."""
    return np.array([rho[2], rho[4], rho[3], rho[5], rho[6]], dtype=float)


def closed_form_gains(rho) -> np.ndarray:
    """Eq. 3.34: ``k = [KP, KI, C1 + C2, J1 + J2 - K1 C2^2, K1^2 C2^3 - 2 K1 C2 J2, ...]``."""
    KP, KI, J1, J2, C1, C2, K1 = rho
    return np.array([KP, KI, C1 + C2, J1 + J2 - K1 * C2**2, K1**2 * C2**3 - 2 * K1 * C2 * J2,
                     -K1 * J2**2 + 3 * K1**2 * C2**2 * J2 - K1**3 * C2**4])


def closed_form_M(rho) -> np.ndarray:
    """Eq. 3.41, ``dk/drho`` of :func:`closed_form_gains` (6 x 7) written out."""
    _, _, _, J2, _, C2, K1 = rho
    M = np.zeros((6, 7))
    M[0, 0] = M[1, 1] = 1.0
    M[2, 4] = M[2, 5] = 1.0
    M[3, 2] = M[3, 3] = 1.0
    M[3, 5], M[3, 6] = -2 * K1 * C2, -C2**2
    M[4, 3], M[4, 5], M[4, 6] = -2 * K1 * C2, 3 * K1**2 * C2**2 - 2 * K1 * J2, 2 * K1 * C2**3 - 2 * C2 * J2
    M[5, 3] = 3 * K1**2 * C2**2 - 2 * K1 * J2
    M[5, 5] = 6 * K1**2 * C2 * J2 - 4 * K1**3 * C2**3
    M[5, 6] = 6 * K1 * C2**2 * J2 - 3 * K1**2 * C2**4 - J2**2
    return M


def discretise(plant):
    A, B, C, _ = scipy_matrices(plant)
    Phi, Gamma = expm_zoh(A, B, TS)
    return Phi, Gamma[:, 0], C[0]


def loop_matrix(Phi, g, c, KP, KI) -> np.ndarray:
    """The noise-free feedback loop ``z = [x, x_I, u_p(k-1)] -> z(k+1)`` (lead on, no delay)."""
    A = np.zeros((5, 5))
    A[:3, :3] = Phi - 2 * KP * np.outer(g, c)
    A[:3, 3] = 2 * KI * g
    A[:3, 4] = -g
    A[3, :3] = -TS * c
    A[3, 3] = 1.0
    A[4, :3] = -KP * c
    A[4, 3] = KI
    return A


def finish(y, ym, Rg, F, rho, k, M, Phi_hat, g_hat, c_hat, step_size):
    """Gradient, R, J, update and stability flag from the regressor and its filtered rows (numpy)."""
    e = ym - y
    d_ytilde = -(F.T @ M)
    grad = np.mean(e[:, None] * d_ytilde, axis=0)
    R = np.mean(d_ytilde**2, axis=0)
    J = 0.5 * float(np.mean(e**2))
    stable = bool(np.max(np.abs(np.linalg.eigvals(loop_matrix(Phi_hat, g_hat, c_hat, k[0], k[1])))) < 1 + 1e-9)
    new = rho - step_size * grad / np.where(R > 0, R, 1.0)
    return dict(J=J, grad=grad, R=R, rho_new=new, k_new=closed_form_gains(new), stable=stable, y=y, u=None,
                r=Rg, filtered=F)


def b1_numpy_iteration(rho, u_m, true_plant, noise, resolution, ctrl: TwoDOFSettings, step_size):
    """B1: the iteration with numpy vectors inside per-sample Python loops."""
    Ts, Td = ctrl.Ts, ctrl.Td
    k = closed_form_gains(rho)
    M = closed_form_M(rho)
    KP, KI, KuM = k[0], k[1], k[5]
    kx = k[2:5]
    gen = np.array([1.0, 3 * Td, 3 * Td**2]) / Td**3  # u_M = u_m / Td^3 - gen . x_m
    shift = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    b_m = np.array([0.0, 0.0, 1.0])
    n = u_m.size

    # closed-loop experiment on the rig plant
    Phi, g, c = discretise(true_plant)
    x, xm, x_int, u_prev = np.zeros(3), np.zeros(3), 0.0, 0.0
    y, u = np.empty(n), np.empty(n)
    for i in range(n):
        yi = c @ x + noise[i]
        if resolution:
            yi = resolution * math.floor(yi / resolution + 0.5)
        u_M = u_m[i] / Td**3 - gen @ xm
        yt = xm[0] - yi
        u_p = KP * yt + KI * x_int + kx @ xm + KuM * u_M
        ua = 2 * u_p - u_prev
        y[i], u[i] = yi, ua
        xm = xm + Ts * (shift @ xm + b_m * u_M)
        x_int += Ts * yt
        u_prev = u_p
        x = Phi @ x + g * ua

    # regressor r = [ytilde, x_I, x_m1, x_m2, x_m3, u_M] and y_m along the record
    Rg, ym = np.empty((6, n)), np.empty(n)
    xm, x_int = np.zeros(3), 0.0
    for i in range(n):
        u_M = u_m[i] / Td**3 - gen @ xm
        yt = xm[0] - y[i]
        Rg[:, i] = (yt, x_int, xm[0], xm[1], xm[2], u_M)
        ym[i] = xm[0]
        xm = xm + Ts * (shift @ xm + b_m * u_M)
        x_int += Ts * yt

    # the 6 rows through the estimated loop T_o (w injected at the controller output, no command)
    Phi_h, g_h, c_h = discretise(plant_vector(rho))
    X, XI, UP = np.zeros((3, 6)), np.zeros(6), np.zeros(6)
    F = np.empty((6, n))
    for i in range(n):
        Y = c_h @ X
        F[:, i] = Y
        up = Rg[:, i] - KP * Y + KI * XI
        ua = 2 * up - UP
        XI = XI - Ts * Y
        UP = up
        X = Phi_h @ X + np.outer(g_h, ua)
    out = finish(y, ym, Rg, F, rho, k, M, Phi_h, g_h, c_h, step_size)
    out["u"] = u
    return out


def b2_scalar_iteration(rho, u_m, true_plant, noise, resolution, ctrl: TwoDOFSettings, step_size):
    """B2: the iteration with Python floats inside the per-sample loops."""
    Ts, Td = ctrl.Ts, ctrl.Td
    k = closed_form_gains(rho)
    M = closed_form_M(rho)
    KP, KI, Kx1, Kx2, Kx3, KuM = (float(v) for v in k)
    a1, a2, a3 = 1 / Td**3, 3 / Td**2, 3 / Td  # u_M = a1 (u_m - x_m1) - a2 x_m2 - a3 x_m3
    n = u_m.size
    um_list = u_m.tolist()

    Phi, g, c = discretise(true_plant)
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = Phi.tolist()
    g0, g1, g2 = g.tolist()
    c0, c1, c2 = c.tolist()
    x0 = x1 = x2 = m0 = m1 = m2 = x_int = u_prev = 0.0
    y, u = [0.0] * n, [0.0] * n
    floor = math.floor
    for i, (um, ni) in enumerate(zip(um_list, noise.tolist())):
        yi = c0 * x0 + c1 * x1 + c2 * x2 + ni
        if resolution:
            yi = resolution * floor(yi / resolution + 0.5)
        u_M = a1 * (um - m0) - a2 * m1 - a3 * m2
        yt = m0 - yi
        u_p = KP * yt + KI * x_int + Kx1 * m0 + Kx2 * m1 + Kx3 * m2 + KuM * u_M
        ua = 2 * u_p - u_prev
        y[i] = yi
        u[i] = ua
        m0, m1, m2 = m0 + Ts * m1, m1 + Ts * m2, m2 + Ts * u_M
        x_int += Ts * yt
        u_prev = u_p
        x0, x1, x2 = (p00 * x0 + p01 * x1 + p02 * x2 + g0 * ua, p10 * x0 + p11 * x1 + p12 * x2 + g1 * ua,
                      p20 * x0 + p21 * x1 + p22 * x2 + g2 * ua)

    rows = [[0.0] * n for _ in range(6)]
    r0, r1, r2, r3, r4, r5 = rows
    ym = [0.0] * n
    m0 = m1 = m2 = x_int = 0.0
    for i, (um, yi) in enumerate(zip(um_list, y)):
        u_M = a1 * (um - m0) - a2 * m1 - a3 * m2
        yt = m0 - yi
        r0[i], r1[i], r2[i], r3[i], r4[i], r5[i] = yt, x_int, m0, m1, m2, u_M
        ym[i] = m0
        m0, m1, m2 = m0 + Ts * m1, m1 + Ts * m2, m2 + Ts * u_M
        x_int += Ts * yt

    Phi_h, g_h, c_h = discretise(plant_vector(rho))
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = Phi_h.tolist()
    g0, g1, g2 = g_h.tolist()
    c0, c1, c2 = c_h.tolist()
    filtered = []
    for row in rows:
        out = [0.0] * n
        x0 = x1 = x2 = x_int = u_prev = 0.0
        for i, w in enumerate(row):
            yi = c0 * x0 + c1 * x1 + c2 * x2
            out[i] = yi
            u_p = w - KP * yi + KI * x_int
            ua = 2 * u_p - u_prev
            x_int -= Ts * yi
            u_prev = u_p
            x0, x1, x2 = (p00 * x0 + p01 * x1 + p02 * x2 + g0 * ua, p10 * x0 + p11 * x1 + p12 * x2 + g1 * ua,
                          p20 * x0 + p21 * x1 + p22 * x2 + g2 * ua)
        filtered.append(out)
    result = finish(np.array(y), np.array(ym), np.array(rows), np.array(filtered), rho, k, M, Phi_h, g_h, c_h,
                    step_size)
    result["u"] = np.array(u)
    return result


# --------------------------------------------------------------------------------------------
# agreement
# --------------------------------------------------------------------------------------------

def rel(a, b) -> float:
    """Norm-wise relative difference ``max|a - b| / max|b|``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = np.max(np.abs(b))
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a - b)))


def rel_each(a, b) -> float:
    """Largest entry-wise relative difference ``max |a_i - b_i| / |b_i|``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.abs(b)))


def main() -> int:
    quick = ARGS.quick
    runs = ARGS.repeats or (7 if quick else 31)
    b_runs = ARGS.baseline_repeats or (1 if quick else 5)
    i_runs = ARGS.identify_repeats or (2 if quick else 7)
    settings = IFTSettings(method="thesis")
    ctrl = settings.controller
    assert ctrl == TwoDOFSettings() and ctrl.phase_lead and not ctrl.computation_delay  # what the baselines implement

    print("bench_ift: one IFT iteration (method 'thesis') of the CGT 2DOF controller, 15000-sample closed-loop experiment")
    print(f"date {datetime.date.today().isoformat()}; {machine_line()}")
    print(f"mode {'quick' if quick else 'full'}: ours {runs} timed runs (each piece too), baselines {b_runs} each, "
          f"'identify' {i_runs}, after one warm-up; seed {ARGS.seed}; "
          f"cache {cache_dir()}{' (fresh, --cold-cache)' if ARGS.cold_cache else ''}")
    print()

    assert_same_plant(two_mass_model(), THESIS_RATIO_1_1.vector())  # the baselines' plant is the rig's
    np.testing.assert_allclose(closed_form_gains(RHO), gains(RHO), rtol=1e-13, atol=0)
    np.testing.assert_allclose(closed_form_M(RHO), np.array(gain_jacobian()(RHO)), rtol=1e-12, atol=1e-18)

    rng = np.random.default_rng(ARGS.seed)
    u_m = command(rng)
    rig = VirtualECP205(THESIS_RATIO_1_1, rng)
    truth = THESIS_RATIO_1_1.vector()
    resolution = rig.sensor.resolution(TS)

    # ---- first iteration in the process (one-off costs) -----------------------------------------
    before = library_files()
    t_first, _, _, first = measure(lambda: ours_iteration(rig, RHO, u_m, settings), **ONCE)
    gcc_ran = bool(library_files() - before)
    t_second, _, _, _ = measure(lambda: ours_iteration(rig, RHO, u_m, settings), **ONCE)

    # ---- agreement on a noise-free record (before timing) -----------------------------------------
    rig0 = VirtualECP205(THESIS_RATIO_1_1, np.random.default_rng(ARGS.seed), sensor=SensorSettings(0.0, None))
    ours0 = ours_iteration(rig0, RHO, u_m, settings)
    r0, ym0 = regressors(ours0["data"].r, ours0["data"].y, ctrl)
    f0 = loop_filter(r0, plant_from_rho(RHO), gains(RHO), ctrl)
    zeros = np.zeros(N)
    base0 = {"B1": b1_numpy_iteration(RHO, u_m, truth, zeros, 0.0, ctrl, settings.step_size),
             "B2": b2_scalar_iteration(RHO, u_m, truth, zeros, 0.0, ctrl, settings.step_size)}
    agreement = {}
    for key, b in base0.items():
        agreement[key] = dict(
            J=abs(b["J"] - ours0["J"]) / abs(ours0["J"]), grad=rel_each(b["grad"], ours0["grad"]),
            grad_norm=rel(b["grad"], ours0["grad"]), R=rel_each(b["R"], ours0["R"]),
            rho=rel_each(b["rho_new"], ours0["rho_new"]), k=rel_each(b["k_new"], ours0["k_new"]),
            y=rel(b["y"], ours0["data"].y), u=rel(b["u"], ours0["data"].u), r=rel(b["r"], r0),
            f=rel(b["filtered"], f0), stable=b["stable"] == ours0["stable"])

    # the noisy (timed) case with the same noise draw: the baselines see what the rig saw
    rng_copy = copy.deepcopy(rig.rng)
    ours_noisy = ours_iteration(rig, RHO, u_m, settings)
    noise = rig.sensor.noise_std * rng_copy.standard_normal(N)
    noisy = {"B1": b1_numpy_iteration(RHO, u_m, truth, noise, resolution, ctrl, settings.step_size),
             "B2": b2_scalar_iteration(RHO, u_m, truth, noise, resolution, ctrl, settings.step_size)}

    # ---- ours: steady state, whole and in pieces --------------------------------------------------
    it_med, it_min, _, _ = measure(lambda: ours_iteration(rig, RHO, u_m, settings), runs)
    data = ours_noisy["data"]
    k = gains(RHO)
    r, y_m = regressors(data.r, data.y, ctrl)
    filtered = loop_filter(r, plant_from_rho(RHO), k, ctrl)
    M_rho = np.array(gain_jacobian()(RHO))
    pieces = [
        ("experiment: gains + two_dof_controller + run_controller",
         lambda: rig.run_controller(two_dof_controller(gains(RHO), ctrl), u_m)),
        ("output_gradient (regressors + loop_filter + M, gradient, R)", lambda: output_gradient(data, RHO, settings)),
        ("  regressors (6 x N regressor and y_m, one compiled call)", lambda: regressors(data.r, data.y, ctrl)),
        ("  loop_filter (T_o on the 6 rows: one batched compiled rollout)", lambda: loop_filter(r, plant_from_rho(RHO), k, ctrl)),
        ("rest: M, gains, gradient/R/J, failure test, stability flag, update",
         lambda: ours_rest(data, RHO, r, y_m, filtered, settings)),
        ("  gain_jacobian + 2 gains calls (CasADi VM)",
         lambda: (np.array(gain_jacobian()(RHO)), gains(RHO), gains(RHO))),
        ("  loop_is_stable (tune's flag, CasADi VM + eigvals)", lambda: loop_is_stable(plant_from_rho(RHO), k, ctrl)),
        ("  numpy: gradient, R, J (15000 x 7)", lambda: numpy_part(y_m, data.y, filtered, M_rho)),
    ]
    piece_t = {label: measure(fn, runs) for label, fn in pieces}

    # compiled kernels alone, bound once through Function.buffer (what evaluate adds on top)
    exp_fun = _closed_loop_rollout(rig.model, two_dof_controller(k, ctrl).step, TS, N, resolution)
    reg_fun = ift._regressor_function(ctrl, N)
    lf_fun = ift._loop_filter_function(ctrl, N, 6)
    rn = np.vstack([u_m, noise])
    lf_args = (r, plant_from_rho(RHO), k)
    kernels = [
        ("closed-loop experiment kernel (yu 2 x N and x 3 x N out)",
         buffer_kernel(exp_fun, np.zeros(3), np.zeros(ctrl.n_states), rn, truth, k)),
        ("  the same through evaluate (as run_controller calls it)",
         lambda: evaluate(exp_fun, np.zeros(3), np.zeros(ctrl.n_states), rn, truth, k)),
        ("regressor kernel", buffer_kernel(reg_fun, u_m[None, :], data.y[None, :])),
        ("  the same through evaluate (as regressors calls it)", lambda: evaluate(reg_fun, u_m[None, :], data.y[None, :])),
        ("loop-filter kernel, 6 rows at once", buffer_kernel(lf_fun, *lf_args)),
        ("  the same through evaluate (as loop_filter calls it)", lambda: evaluate(lf_fun, *lf_args)),
        ("Function.buffer() set-up and release, experiment Function", lambda: exp_fun.buffer()),
        ("Function.buffer() set-up and release, loop-filter Function", lambda: lf_fun.buffer()),
        ("Function.buffer() set-up and release, regressor Function", lambda: reg_fun.buffer()),
        ("rig noise draw + ExperimentData checks", lambda: (rng.standard_normal(N),
                                                          ExperimentData(data.t, data.u, data.y, TS, r=data.r))),
    ]
    assert len({label for label, _ in kernels}) == len(kernels) and len({label for label, _ in pieces}) == len(pieces)
    kernel_t = {label: measure(fn, runs) for label, fn in kernels}

    # in context: loop_filter and gain_gradient's BLAS matmul alternating, as output_gradient runs them
    # (with multithreaded OpenBLAS on a busy machine the matmul stalls and its workers slow what follows)
    t_lf, t_mm, t_mm_hot = [], [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        f_ctx = loop_filter(r, plant_from_rho(RHO), k, ctrl)
        t1 = time.perf_counter()
        -(f_ctx.T @ M_rho)
        t2 = time.perf_counter()
        -(f_ctx.T @ M_rho)
        t_lf.append(t1 - t0), t_mm.append(t2 - t1), t_mm_hot.append(time.perf_counter() - t2)
    context = [statistics.median(v) for v in (t_lf, t_mm, t_mm_hot)]

    # ---- baselines ---------------------------------------------------------------------------------
    base_fns = {
        "B1": ("numpy vectors in per-sample Python loops", b1_numpy_iteration),
        "B2": ("Python floats in per-sample loops", b2_scalar_iteration),
    }
    base_t = {}
    for key, (label, fn) in base_fns.items():
        def run(fn=fn):
            nz = rig.sensor.noise_std * rng.standard_normal(N)  # a fresh draw, as the rig makes
            return fn(RHO, u_m, truth, nz, resolution, ctrl, settings.step_size)
        base_t[key] = measure(run, b_runs, warmup=not quick, gc_off=False)

    # ---- 'identify': the extra cost per iteration ----------------------------------------------------
    id_settings = IFTSettings(method="identify")
    open_data = ExperimentData(data.t, data.u, data.y, TS)
    previous = TwoMassParameters(**dict(zip(TwoMassParameters.names, plant_from_rho(RHO))))
    pem_settings = PEMSettings(max_nfev=50)
    guess_t = measure(lambda: two_mass_initial_guess(open_data.y, open_data.u, TS), i_runs, gc_off=False)
    guess = guess_t.result
    pem_prev_t = measure(lambda: pem(two_mass_model(), open_data, previous, pem_settings), i_runs, gc_off=False)
    pem_guess_t = measure(lambda: pem(two_mass_model(), open_data, guess, pem_settings), i_runs, gc_off=False)
    ident_warm_t = measure(lambda: ift._identify_plant(data, RHO, warm=True), i_runs, gc_off=False)
    ident_cold_t = measure(lambda: ift._identify_plant(data, RHO, warm=False), i_runs, gc_off=False)
    id_warm_t = measure(lambda: identify_iteration(rig, RHO, u_m, id_settings, True), i_runs, gc_off=False)
    id_cold_t = measure(lambda: identify_iteration(rig, RHO, u_m, id_settings, False), i_runs, gc_off=False)

    # ---- report ---------------------------------------------------------------------------------------
    print(f"setup: rho = {RHO.tolist()} (plant part = THESIS_RATIO_1_1); u_m: {N} samples, levels U(-{LEVEL:g}, "
          f"{LEVEL:g}) rad/s held {HOLD_S:g} s; rig noise {rig.sensor.noise_std} rad/s, "
          f"{rig.sensor.encoder_counts} counts/rev; closed loop stable: {first['stable']}")
    print(f"  J = {ours_noisy['J']:.6e} (noisy record), {ours0['J']:.6e} (noise free)")
    new = ours_noisy["rho_new"]
    print(f"  the update (step_size {settings.step_size}, safeguards off) gives rho = {np.array2string(new, precision=4)}; "
          f"loop with the new estimates stable: {loop_is_stable(plant_from_rho(new), gains(new), ctrl)} "
          f"(timing repeats the iteration from the same rho); tune's failure test: {ours_noisy['failure']}")
    print()
    print("first iterations in this process (s)")
    print(f"  first {t_first:.3f} (symbolic builds + {'gcc compile' if gcc_ran else 'load of the cached libraries'}); "
          f"second {t_second:.4f}")
    print()

    print(f"agreement with ours on a noise-free record (SensorSettings(0, None)); relative differences, tolerance "
          f"{AGREE_RTOL:.0e} for J and gradient")
    print(f"  {'':<4}{'J':>9}{'grad (each)':>13}{'grad (norm)':>13}{'R (each)':>10}{'new rho':>10}{'new k':>10}"
          f"{'y':>10}{'u':>10}{'r':>10}{'T_o r':>10}  stable flag")
    for key, a in agreement.items():
        print(f"  {key:<4}{a['J']:>9.1e}{a['grad']:>13.1e}{a['grad_norm']:>13.1e}{a['R']:>10.1e}{a['rho']:>10.1e}"
              f"{a['k']:>10.1e}{a['y']:>10.1e}{a['u']:>10.1e}{a['r']:>10.1e}{a['f']:>10.1e}  "
              f"{'same' if a['stable'] else 'DIFFERENT'}")
    print("  (each: max_i |b_i - ours_i| / |ours_i|; norm and records: max |b - ours| / max |ours|)")
    print("  noisy record, same noise draw as the rig (the timed case; encoder quantisation can flip a sample):")
    for key, b in noisy.items():
        flips = int(np.sum(np.abs(b["y"] - ours_noisy["data"].y) > 0.5 * resolution))
        print(f"  {key:<4}J {abs(b['J'] - ours_noisy['J']) / ours_noisy['J']:.1e}, gradient (each) "
              f"{rel_each(b['grad'], ours_noisy['grad']):.1e}, y {rel(b['y'], ours_noisy['data'].y):.1e}, "
              f"samples quantised differently {flips}")
    print()

    print("timings (ms)")
    print(f"  {'case':<66}{'median':>9}{'min':>9}{'runs':>6}")
    print(f"  {'ours: one iteration (experiment + gradient + update)  [target < 20 ms]':<66}"
          f"{1e3 * it_med:>9.2f}{1e3 * it_min:>9.2f}{runs:>6}")
    for label, tm in piece_t.items():
        print(f"  {label:<66}{1e3 * tm.median:>9.2f}{1e3 * tm.min:>9.2f}{tm.runs:>6}")
    labels = [p[0] for p in pieces]
    parts = piece_t[labels[0]].median + piece_t[labels[2]].median + piece_t[labels[3]].median + piece_t[labels[4]].median
    print(f"  {'(iteration - experiment - regressors - loop_filter - rest)':<66}{1e3 * (it_med - parts):>9.2f}")
    for key, (label, _) in base_fns.items():
        tm = base_t[key]
        print(f"  {key + ': ' + label:<66}{1e3 * tm.median:>9.1f}{1e3 * tm.min:>9.1f}{tm.runs:>6}")
    print()
    print("compiled kernels alone (Function.buffer bound once) against the calls through evaluate (ms)")
    for label, tm in kernel_t.items():
        print(f"  {label:<66}{1e3 * tm.median:>9.3f}{1e3 * tm.min:>9.3f}{tm.runs:>6}")
    print("  evaluate calls per iteration: 1 experiment + 1 regressor + 1 batched loop-filter rollout")
    print(f"  in context, alternating as output_gradient runs them: loop_filter {1e3 * context[0]:.2f}, then "
          f"filtered.T @ M (15000 x 6 by 6 x 7, BLAS) {1e3 * context[1]:.3f}, the same matmul again at once "
          f"{1e3 * context[2]:.3f} (medians of {runs})")
    print()

    print("speed-up (baseline median / ours median, same run)")
    for key in base_fns:
        print(f"  {key}: {base_t[key].median / it_med:7.1f}x")
    print()

    print("'identify' method: extra cost per iteration (ms)")
    rows = [
        ("_identify_plant, warm (pem from the previous estimates only)", ident_warm_t, ""),
        ("_identify_plant, cold (two starts: previous and data guess)", ident_cold_t, ""),
        ("  two_mass_initial_guess (data start)", guess_t, ""),
        ("  pem from the previous estimates", pem_prev_t,
         f"nfev {pem_prev_t.result.nfev}, njev {pem_prev_t.result.njev}"),
        ("  pem from the data guess", pem_guess_t, f"nfev {pem_guess_t.result.nfev}, njev {pem_guess_t.result.njev}"),
        ("one 'identify' iteration, warm (tune's body, iterations >= 2)", id_warm_t, ""),
        ("one 'identify' iteration, cold (tune's body, first iteration)", id_cold_t, ""),
    ]
    for label, tm, note in rows:
        print(f"  {label:<66}{1e3 * tm.median:>9.1f}{1e3 * tm.min:>9.1f}{tm.runs:>6}  {note}")
    print(f"  'identify' iteration / 'thesis' iteration (medians): warm {id_warm_t.median / it_med:.1f}x, "
          f"cold {id_cold_t.median / it_med:.1f}x; extra per iteration: warm "
          f"{1e3 * (id_warm_t.median - it_med):.0f} ms, cold {1e3 * (id_cold_t.median - it_med):.0f} ms")
    print()
    fastest = min(base_fns, key=lambda key: base_t[key].median)
    speedup = base_t[fastest].median / it_med
    worst_j = max(a["J"] for a in agreement.values())
    worst_g = max(a["grad"] for a in agreement.values())
    checks = [
        (f"one IFT iteration on {N} samples < {TARGET_MS:.0f} ms: median {1e3 * it_med:.2f} ms (min {1e3 * it_min:.2f})",
         it_med * 1e3 < TARGET_MS),
        (f"iteration >= {TARGET_SPEEDUP:.0f}x faster than the fastest plain Python-loop baseline ({fastest}): "
         f"{speedup:.1f}x ({1e3 * base_t[fastest].median:.0f} ms vs {1e3 * it_med:.2f} ms)", speedup >= TARGET_SPEEDUP),
        (f"same J and gradient as B1 and B2 (noise free): J {worst_j:.1e}, gradient {worst_g:.1e} (each entry) "
         f"< {AGREE_RTOL:.0e}", worst_j < AGREE_RTOL and worst_g < AGREE_RTOL),
    ]
    failed = False
    for text, ok in checks:
        failed |= not ok
        print(f"{'PASS' if ok else 'FAIL'}  {text}")
    others = [key for key in base_fns if key != fastest]
    print("info  " + "; ".join(f"vs {key}: {base_t[key].median / it_med:.1f}x" for key in others)
          + f"; regressors + loop_filter + rest (no experiment): {1e3 * (it_med - piece_t[labels[0]].median):.2f} ms")
    print(f"info  'identify' adds {1e3 * (id_warm_t.median - it_med):.0f} ms per iteration warm, "
          f"{1e3 * (id_cold_t.median - it_med):.0f} ms cold ({id_warm_t.median / it_med:.1f}x / "
          f"{id_cold_t.median / it_med:.1f}x the 'thesis' iteration); loop_filter is "
          f"{100 * piece_t[labels[3]].median / it_med:.0f}% of the iteration; first iteration "
          f"{'with gcc' if gcc_ran else 'library cached'}: {t_first:.3f} s")
    return 1 if (ARGS.strict and failed) else 0


if __name__ == "__main__":
    code = main()
    if _TMP_CACHE is not None:
        _TMP_CACHE.cleanup()
    sys.exit(code)
