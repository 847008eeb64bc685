"""The compiled closed loop (workbench.friction_loop) against a plain-Python loop; V(t); blow-ups; noise; LuGre."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workbench.controllers.friction_adaptive import (
    THESIS_PD_SETTINGS,
    THESIS_PID_SETTINGS,
    AdaptiveSettings,
    Estimates,
    adaptation_rates,
    parameter_scales,
    thesis_initial_estimates,
    true_theta,
)
from workbench.errors import InputError
from workbench.friction_loop import AdaptiveController, Plant, simulate_loop
from workbench.plants.friction import THESIS_GMS, LuGreParameters
from workbench.trajectories import multisine_velocity, position_steps, velocity_steps

TS, SUBSTEPS = 1e-3, 10
H = TS / SUBSTEPS
BETA = np.array([0.923, -520.0, 1.376e5, -1.233e7])  # close to the order-4 LS fit; any values serve here


def python_loop(trajectory, controller, n_samples, p_gms=THESIS_GMS, mass=1.0):
    """Plant (module notes of workbench.plants.friction) and controller in plain Python floats, step h."""
    C, F_S, F_C, V_S, sigma_S = p_gms.C, *p_gms.stribeck.vector()[:4]
    alpha, k = p_gms.alpha, p_gms.k
    nb = len(alpha)
    x = v = 0.0
    F, slip = [0.0] * nb, [False] * nb
    if isinstance(controller, AdaptiveController):
        s, est = controller.settings, controller.initial
        N, n = est.n_blocks, est.order
        theta = list(est.theta())
        m_hat, Delta = est.m, est.Delta
        dx, cslip, v_last = [0.0] * N, [False] * N, [0.0] * N
        Gamma = list(adaptation_rates(N, n, s) / parameter_scales(N, n, s) ** 2)
        leak = list(s.sigma_theta * adaptation_rates(N, n, s))
    else:
        integral = 0.0
    v_prev, t = 0.0, 0.0
    out_x, out_v, out_u = [], [], []
    for j in range(n_samples * SUBSTEPS):
        x_d, v_d, a_d = trajectory.x[j], trajectory.v[j], trajectory.a[j]
        if isinstance(controller, AdaptiveController):
            crossed = v_prev * v <= 0
            omega = [0.0] * (N + N * n)
            for i in range(N):
                slipping = cslip[i] and not crossed
                if slipping:
                    v_last[i] = v
                    dx[i] = 0.0
                else:
                    dx[i] += H * v
                sgn = math.copysign(1.0, v_last[i]) if v_last[i] != 0 else 0.0
                w = [sgn * abs(v_last[i]) ** q for q in range(n)]
                onset = sum(theta[N + i * n + q] * w[q] for q in range(n))
                force = onset if slipping else theta[i] * dx[i] + onset
                level = sum(theta[N + i * n + q] * abs(v) ** q for q in range(n))
                cslip[i] = slipping or (force * v > 0 and abs(force) > level)
                omega[i] = 0.0 if slipping else dx[i]
                omega[N + i * n:N + (i + 1) * n] = w
            F_hat = sum(a * b for a, b in zip(theta, omega))
            if controller.mode == "velocity":
                e, mass_signal = v_d - v, a_d
                u = m_hat * a_d + s.kappa * e
            else:
                e = (v_d - v) + s.kappa * (x_d - x)
                mass_signal = a_d + s.kappa * (v_d - v)
                u = m_hat * a_d + s.kappa * e + (x_d - x) + m_hat * s.kappa * (v_d - v)
            u += F_hat + Delta * s.eta_Delta * math.tanh((s.a + s.b * t) * e)
            m_hat += H * s.gamma_m * (mass_signal * e - s.sigma_m * m_hat)
            theta = [th + H * (g * w * e - lk * th) for th, g, w, lk in zip(theta, Gamma, omega, leak)]
            Delta += H * s.gamma_Delta * (abs(e) - s.sigma_Delta * Delta)
        else:
            u = controller.k_P * (x_d - x) + controller.k_I * integral + controller.k_D * (v_d - v)
            integral += H * (x_d - x)
        if j % SUBSTEPS == 0:
            out_x.append(x), out_v.append(v), out_u.append(u)
        v_prev = v
        # plant: symplectic Euler, stick/slip blocks (eq. 5.1-5.5)
        v_new = v + H * (u - sum(F)) / mass
        x += H * v_new
        sv = F_C + (F_S - F_C) * math.exp(-((max(abs(v_new), 1e-300) / V_S) ** sigma_S))
        sgn = 1.0 if v_new > 0 else (-1.0 if v_new < 0 else 0.0)
        crossed = v * v_new <= 0
        for i in range(nb):
            if slip[i] and not crossed:
                F[i] = (F[i] + H * C * alpha[i] * sgn) / (1 + H * C / sv)
            else:
                F[i] = F[i] + H * k[i] * v_new
                slip[i] = abs(F[i]) > alpha[i] * sv
        v = v_new
        t += H
    return np.array(out_x), np.array(out_v), np.array(out_u)


@pytest.mark.parametrize("kind", ["velocity", "position", "pid"])
def test_rollout_matches_a_plain_python_loop(kind, rng):
    n = 300  # 0.3 s: several stick-slip transitions
    if kind == "velocity":
        trajectory = velocity_steps(rng, n * TS + 0.01, H, hold=0.1, blend=0.03)
        controller = AdaptiveController("velocity", thesis_initial_estimates(), AdaptiveSettings(b=200.0))
    elif kind == "position":
        trajectory = position_steps(rng, n * TS + 0.01, H, x_max=2e-4, hold=0.1, blend=0.08)
        controller = AdaptiveController("position", thesis_initial_estimates())
    else:
        trajectory = position_steps(rng, n * TS + 0.01, H, x_max=2e-4, hold=0.1, blend=0.08)
        controller = THESIS_PID_SETTINGS
    result = simulate_loop(Plant(THESIS_GMS), controller, trajectory, Ts=TS, substeps=SUBSTEPS)
    x, v, u = python_loop(trajectory, controller, result.t.size)
    np.testing.assert_allclose(result.x, x, rtol=1e-7, atol=1e-13)
    np.testing.assert_allclose(result.v, v, rtol=1e-7, atol=1e-11)
    np.testing.assert_allclose(result.u, u, rtol=1e-7, atol=1e-9)
    assert np.ptp(result.plant_state[6:10]) == 1.0  # blocks both stuck and slipped


@pytest.fixture(scope="module")
def adaptation():
    rng = np.random.default_rng(5)
    theta_ref = true_theta(THESIS_GMS.k, THESIS_GMS.alpha, BETA)
    pe = multisine_velocity(rng, 12.0, H)
    run = simulate_loop(Plant(THESIS_GMS), AdaptiveController("velocity", thesis_initial_estimates()), pe,
                        theta_ref=theta_ref)
    vstep = velocity_steps(np.random.default_rng(6), 5.0, H)
    return run, theta_ref, vstep


def test_lyapunov_function_stays_bounded(adaptation):
    run, theta_ref, _ = adaptation
    assert not run.diverged and run.V is not None
    assert np.all(np.isfinite(run.V)) and np.all(run.V >= 0)
    half = run.V.size // 2
    assert np.max(run.V[half:]) <= 1.1 * np.max(run.V[:half])
    assert np.max(run.V) <= run.V_bound
    # V's error term is 1/2 m e_v^2 (eq. 5.34): recompute one sample independently
    hist = run.estimate_history()
    k = run.t.size - 1
    s = AdaptiveSettings()
    scale, rate = parameter_scales(4, 4, s), adaptation_rates(4, 4, s)
    V_k = (0.5 * run.e[k] ** 2 + 0.5 * (hist["m"][k] - 1.0) ** 2 / s.gamma_m
           + 0.5 * np.sum(((hist["theta"][:, k] - theta_ref) * scale) ** 2 / rate)
           + 0.5 * (hist["Delta"][k] - run.Delta_ref) ** 2 / s.gamma_Delta)
    assert run.V[k] == pytest.approx(V_k, rel=1e-12)


def test_adapted_compensator_tracks_better_than_pd(adaptation):
    run, theta_ref, vstep = adaptation
    plant = Plant(THESIS_GMS)
    adaptive = simulate_loop(plant, AdaptiveController("velocity", run.estimates()), vstep, theta_ref=theta_ref)
    pd = simulate_loop(plant, THESIS_PD_SETTINGS, vstep)
    assert adaptive.rms()["velocity"] < 0.8 * pd.rms()["velocity"]
    # the friction estimate follows the true friction (Fig 5.14)
    assert np.sqrt(np.mean((adaptive.F_f - adaptive.F_hat) ** 2)) < 0.5 * np.std(adaptive.F_f)


def test_blow_up_is_reported_not_returned_as_numbers(rng):
    pe = multisine_velocity(rng, 3.0, H)
    wild = AdaptiveSettings(gamma_slip=1e8, gamma_stick=1e8)
    result = simulate_loop(Plant(THESIS_GMS), AdaptiveController("velocity", thesis_initial_estimates(), wild), pe)
    assert result.diverged and 0 < result.diverged_at < 3.0
    assert result.rms() == {"velocity": None, "position": None} and result.estimates() is None


def test_noise_is_seeded_and_lugre_plant_runs():
    trajectory = velocity_steps(np.random.default_rng(1), 2.0, H)
    controller = AdaptiveController("velocity", Estimates.uniform(1.0, THESIS_GMS.k, BETA))
    runs = [simulate_loop(Plant(THESIS_GMS), controller, trajectory, noise_std=2e-5, rng=np.random.default_rng(9))
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0].v, runs[1].v)
    assert np.std(runs[0].v_meas - runs[0].v) == pytest.approx(2e-5, rel=0.1)
    lugre = simulate_loop(Plant(LuGreParameters()), controller, trajectory)
    assert not lugre.diverged and lugre.plant_state.shape[0] == 3
    assert lugre.rms()["velocity"] < np.sqrt(np.mean(trajectory.v ** 2))


def test_bad_arguments_name_the_problem(rng):
    trajectory = velocity_steps(rng, 1.0, H)
    plant = Plant(THESIS_GMS)
    with pytest.raises(InputError, match="rng"):
        simulate_loop(plant, THESIS_PD_SETTINGS, trajectory, noise_std=1e-5)
    with pytest.raises(InputError, match="noise_std"):
        simulate_loop(plant, THESIS_PD_SETTINGS, trajectory, noise_std=-1.0)
    with pytest.raises(InputError, match="h = Ts / substeps"):
        simulate_loop(plant, THESIS_PD_SETTINGS, trajectory, Ts=2e-3)
    with pytest.raises(InputError, match="theta_ref"):
        simulate_loop(plant, AdaptiveController("velocity", thesis_initial_estimates()), trajectory, theta_ref=[1.0])
    with pytest.raises(InputError, match="mode"):
        AdaptiveController("force", thesis_initial_estimates())
    with pytest.raises(InputError, match="mass"):
        Plant(THESIS_GMS, 0.0)


def test_a_long_run_in_segments_gives_the_numbers_of_one_rollout(monkeypatch):
    import workbench.friction_loop as loop

    rng = np.random.default_rng(4)
    trajectory = velocity_steps(rng, 3.2, 1e-4, 4e-3, 1e-3, 0.5, 0.05)
    controller = THESIS_PD_SETTINGS
    whole = simulate_loop(Plant(THESIS_GMS, 1.0), controller, trajectory)
    seen = []
    monkeypatch.setattr(loop, "SEGMENT_CHUNKS", 1)
    segmented = simulate_loop(Plant(THESIS_GMS, 1.0), controller, trajectory, progress=lambda d, t: seen.append((d, t)))
    assert np.array_equal(whole.v, segmented.v) and np.array_equal(whole.final_state, segmented.final_state)
    assert [round(d, 9) for d, _ in seen] == [1.0, 2.0, 3.0, 3.2] and all(t == pytest.approx(3.2) for _, t in seen)
