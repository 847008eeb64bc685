"""Benchmark: one 50 s closed-loop quarter-car run at 1 kHz with the adaptive laws, against a plain NumPy loop.

Target (issue 6): "One 50 s closed-loop run at 1 kHz with all adaptive laws: under 100 ms and at least 30x faster
than a plain NumPy loop implementation."

Cases (the thesis road of ``workbench.road.thesis_road(default_rng(--seed))``, 50000 samples, ``h = 1`` ms):

* ours, kernel: the compiled ``mapaccum`` rollout of ``workbench.suspension`` (car RK4 + LuGre damper + damper
  law + force law), called through ``Function.buffer()`` (zero copy), for ``lq-forward`` (robust LQ + adaptive
  inverse by forward modelling: observer, normalised adaptive law, dead zone, saturation), ``lq-inverse`` (10-term
  inverse model, robustifying term) and, when ``workbench.controllers.skyhook`` exists, ``skyhook-forward`` and
  ``skyhook-inverse`` (adaptive skyhook with the auxiliary error *and* an adaptive inverse: every adaptive law of
  chapter 4 in one run).
* ours, whole call: ``simulate_suspension(...)`` as a user calls it, repeatedly as a study does (several road
  seeds, one scheme): validates, looks the loaded rollout up by the loops' settings (``workbench.suspension.loop_key``),
  runs it writing into fresh numpy arrays, checks divergence and returns views. The 100 ms target is judged on the
  slowest scheme's whole call. Also shown, per scheme: its *first* call (after ``clear_rollout_cache()``: builds
  the one-sample Function, hashes its serialisation and loads the library from the disk cache; gcc does not run).
  In a fresh interpreter the laws' own caches are cold too: the first call then took 100-145 ms (2026-12-12).
* baselines: ``lq-forward`` and ``skyhook-inverse`` as plain Python/NumPy loops (one sample at a time: numpy RK4
  of the car, the LuGre step, and the laws of ``workbench.controllers.mr_inverse`` / ``skyhook`` written out in
  floats with the same settings, mirroring their code as of 2026-12-12: the LQ force, the forward-model observer
  and normalised law; the adaptive skyhook with chi and the inverse-model law with its Newton solve). Before
  timing each is checked to reproduce ``simulate_suspension``'s seat acceleration to 1e-6 relative. The speed-up
  is the scheme's baseline / ours (whole call and kernel), same run; target 2 is judged on the smaller one.

Kernel notes (measured 2026-12-12 while building this): ``-fno-semantic-interposition`` (now used, see
``workbench.suspension.ROLLOUT_FLAGS``) gives -10 %, bit-identical; ``-O1/-O3``, ``-fno-math-errno``, ``-fno-plt``
change the kernels by < 3 %; a mapaccum ``base`` of 50 instead of 10 (fewer nested copies) saves ~1.3 ms per run
(not adopted: it would invalidate every cached library again for 3-10 %). The inverse-law kernels are bound by
libm's ``tanh`` (glibc's ``tanh`` calls ``expm1``) in the 12 Newton iterations of the robust error
(``mr_inverse.solve_robust_error``): each iteration costs ~2.6 ms per 50 s run (``lq-inverse``: 12 iterations
48 ms, 8: 38 ms, 0: 17 ms; 8 iterations gave bit-identical runs of lq-inverse and skyhook-inverse on three thesis
roads, 5-6 agreed to 1e-13). The law is left at 12 (its owner's choice).

Run: ``python benchmarks/bench_suspension.py [--quick] [--strict] [--seed S] [--blas-threads N]``.
"""

from __future__ import annotations

import sys

from _common import make_parser, parse_args

_PARSER = make_parser(__doc__, quick_help="fewer repeats (a smoke run)", repeats_help="timed runs per case (default 15, quick 3)",
                      seed_help="seed of the road")
ARGS = parse_args(_PARSER)

import datetime  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402

from _common import buffer_kernel, machine_line, measure  # noqa: E402
from workbench.plants.quarter_car import THESIS_CAR, state_space  # noqa: E402
from workbench.road import thesis_road  # noqa: E402
from workbench.suspension import (clear_rollout_cache, make_scheme, one_sample_function, rollout_function,  # noqa: E402
                                  simulate_suspension)

TARGET_MS = 100.0
TARGET_SPEEDUP = 30.0


def kernel_case(scheme, road):
    """The compiled rollout of ``scheme`` bound to ``road`` through ``Function.buffer()``."""
    step = one_sample_function(THESIS_CAR, scheme.force_law, scheme.damper_law, scheme.damper, road.h)
    fun = rollout_function(step, road.n_samples)
    s0 = np.concatenate([np.zeros(4), *(np.asarray(o.initial_state(), float) if o is not None and o.n_states else np.zeros(0)
                                        for o in (scheme.damper, scheme.damper_law, scheme.force_law)), [0.0, 0.0]])
    return buffer_kernel(fun, s0, road.zr_dot[None, :])


def _phi1(sv):
    """``(1 - e^-sv) / sv``, the exact-integration factor of the LuGre ``z`` step."""
    return -math.expm1(-sv) / sv if sv > 1e-8 else 1.0 - 0.5 * sv


def _damper_and_car(x, z, xdot, v, zr_dot, dp, matrices, h):
    """One sample of the LuGre damper (4.5-4.6, ``z`` stepped exactly) and the car (RK4, ``F`` and
    ``zr'`` held), as both baselines run it: ``(x_next, z_next, F, seat acceleration)``."""
    A, b, e = matrices
    zdot = xdot - dp.a_0 * abs(xdot) * z
    F = dp.sigma_a * z + dp.sigma_0 * z * v + dp.sigma_1 * zdot + dp.sigma_2 * xdot + dp.sigma_b * xdot * v
    sz = dp.a_0 * abs(xdot) * h
    z_next = z * math.exp(-sz) + xdot * h * _phi1(sz)
    acc = (-THESIS_CAR.Cs * xdot - THESIS_CAR.Ks * x[0] - F) / THESIS_CAR.Ms

    def f(xv):
        return A @ xv + b * F + e * zr_dot

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), z_next, F, acc


def numpy_loop_lq_forward(road, scheme):
    """The lq-forward closed loop, one sample at a time, in floats and numpy (the baseline)."""
    A, b, e = state_space(THESIS_CAR)
    k_lq = scheme.force_law.k  # on x_p = [zs-zu, zu-zr, zs', zu']
    dp = scheme.damper.params
    law = scheme.damper_law.settings
    s = list(law.scale)
    gamma, leak, L, c1, delta, v_max = law.gamma, law.leakage, law.observer_gain, law.c_1, law.delta, law.v_max
    a0_nom = law.a_0
    gamma_a0 = law.gamma_a0
    a0_low, a0_high = law.a_0_bounds
    shape = None if law.gain_shape is None else np.asarray(law.gain_shape, dtype=float).reshape(5, 5).tolist()
    h = road.h
    theta = list(law.theta0())
    z_hat, a0_hat, zeta, xdot_prev, v_prev = 0.0, a0_nom, 0.0, 0.0, 0.0
    z = 0.0
    x = np.zeros(4)
    force_prev = 0.0
    acc = np.empty(road.n_samples)

    def d_phi1(sv):
        return (math.exp(-sv) * (1 + sv) - 1) / sv ** 2 if sv > 1e-8 else -0.5

    for kk, zr_dot in enumerate(road.zr_dot):
        xdot = x[1] - x[3]
        # force law: F_A = -k^T x_p
        FA = -(k_lq[0] * x[0] + k_lq[1] * x[2] + k_lq[2] * x[1] + k_lq[3] * x[3])
        # forward model update with the previous sample (observer 4.75, normalised law 4.76)
        axd = abs(xdot_prev)
        phi = [z_hat, z_hat * v_prev, -axd * z_hat, xdot_prev, xdot_prev * v_prev]
        eps = sum(t * p for t, p in zip(theta, phi)) - force_prev
        sv = a0_hat * axd * h
        drive = xdot_prev - L * eps
        z_next = z_hat * math.exp(-sv) + drive * h * _phi1(sv)
        g = theta[0] + theta[1] * v_prev - theta[2] * axd
        psi = g * zeta
        norm2 = c1 + sum((si * pi) ** 2 for si, pi in zip(s, phi))
        if gamma_a0 > 0:  # the a_0 regressor joins the normalisation only when a_0 is adapted
            norm2 += (a0_nom * psi) ** 2
        err = eps / norm2
        scaled = [si * pi for si, pi in zip(s, phi)]
        if shape is not None:
            scaled = [sum(shape[i][j] * scaled[j] for j in range(5)) for i in range(5)]
        theta = [t - h * gamma * (si * qi * err + leak * t) for t, si, qi in zip(theta, s, scaled)]
        a0_next = min(max(a0_hat - h * gamma_a0 * a0_nom ** 2 * psi * err, a0_low), a0_high)
        dz_dzh = math.exp(-sv) - L * g * h * _phi1(sv)
        dz_da0 = -z_hat * math.exp(-sv) * axd * h + drive * h * d_phi1(sv) * axd * h
        zeta = dz_dzh * zeta + dz_da0
        z_hat, a0_hat = z_next, a0_next
        # voltage 4.77-4.80
        sigma_a, sigma_0, s1a0, s12, sigma_b = theta
        rho = sigma_0 * z_hat + sigma_b * xdot
        d_rho = rho if abs(rho) > delta else (delta if rho >= 0 else -delta)
        f_hat = sigma_a * z_hat - s1a0 * abs(xdot) * z_hat + s12 * xdot - s1a0 / a0_hat * L * eps
        v = min(max((FA - f_hat) / d_rho, 0.0), v_max)
        v = min(max(v, 0.0), dp.v_max)
        x, z, F, acc[kk] = _damper_and_car(x, z, xdot, v, zr_dot, dp, (A, b, e), h)
        xdot_prev, v_prev, force_prev = xdot, v, F
    return acc


def numpy_loop_skyhook_inverse(road, scheme):
    """The skyhook-inverse closed loop (adaptive skyhook 4.55-4.65 + inverse-model law 4.87-4.99 + LuGre damper +
    car), one sample at a time in floats and numpy: every adaptive law of chapter 4 (the second baseline)."""
    A, b, e = state_space(THESIS_CAR)
    sky = scheme.force_law.settings
    ref = sky.reference
    omega2, two_zeta_omega, beta = ref.omega ** 2, 2 * ref.zeta * ref.omega, ref.beta
    kappa, (g11, g12), g2, s1, s2 = sky.kappa, sky.gamma_1, sky.gamma_2, sky.sigma_1, sky.sigma_2
    th2_low, th2_high = sky.theta_2_min, sky.theta_2_max
    inv = scheme.damper_law.settings
    exponents = inv.exponents()
    scales = inv.scales().tolist()
    shape = None if inv.gain_shape is None else np.asarray(inv.gain_shape, dtype=float).reshape(len(scales), -1).tolist()
    gamma, leak, gamma_d, sigma_d, eta, a_c, b_c, c_2 = (inv.gamma, inv.leakage, inv.gamma_delta, inv.sigma_delta,
                                                        inv.eta_c, inv.a, inv.b, inv.c_2)
    a0_law, v_max_law = inv.a_0, inv.v_max
    from workbench.controllers.mr_inverse import NEWTON_ITERATIONS

    dp = scheme.damper.params
    h = road.h
    q, th11, th12, th2, chi, fa_prev = scheme.force_law.initial_state().tolist()
    law0 = scheme.damper_law.initial_state().tolist()
    k_terms = len(scales)
    theta, delta_c, z_law, xdot_prev, v_prev, t_law = law0[:k_terms], *law0[k_terms:]
    z = 0.0
    x = np.zeros(4)
    force_prev = 0.0
    acc = np.empty(road.n_samples)

    def regressor(force, xd, zz):
        base = force * (1.0 if xd > 0 else -1.0 if xd < 0 else 0.0)
        ax, az = abs(xd), abs(zz)
        return [base * ax ** i * az ** j for i, j in exponents]

    for kk, zr_dot in enumerate(road.zr_dot):
        defl, zs_dot, xdot = x[0], x[1], x[1] - x[3]
        # adaptive skyhook 4.56-4.65 (force_measured: the damper force of the previous sample)
        xi = zs_dot + beta * defl + q
        w = omega2 * defl - two_zeta_omega * q + beta * xdot
        FA = (kappa * xi - th11 * xdot - th12 * defl + w) / th2
        xi_t = xi - chi
        th11_n = th11 + h * (-g11 * xdot * xi_t - s1 * g11 * th11)
        th12_n = th12 + h * (-g12 * defl * xi_t - s1 * g12 * th12)
        th2_n = min(max(th2 + h * (-g2 * xi_t * force_prev - s2 * g2 * th2), th2_low), th2_high)
        chi_n = chi + h * (-kappa * chi + th2 * (fa_prev - force_prev))
        q_n = q + h * (omega2 * defl - two_zeta_omega * q)
        q, th11, th12, th2, chi, fa_prev = q_n, th11_n, th12_n, th2_n, chi_n, FA
        # inverse-model law: update with the previous sample (4.92-4.96), robust error by Newton
        phi = regressor(force_prev, xdot_prev, z_law)
        scaled = [pi / si for pi, si in zip(phi, scales)]
        norm = math.sqrt(c_2 + sum(sv * sv for sv in scaled))
        e0 = (sum(ti * pi for ti, pi in zip(theta, phi)) - v_prev) / norm
        c, kg = delta_c * eta, a_c + b_c * t_law
        mag = abs(e0)
        eps = max(mag - c, 0.0)
        for _ in range(NEWTON_ITERATIONS):
            th = math.tanh(kg * eps)
            eps = min(max(eps - (eps + c * th - mag) / (1.0 + c * kg * (1.0 - th * th)), 0.0), mag)
        eps = eps if e0 >= 0 else -eps
        err = eps / norm
        if shape is not None:
            scaled = [sum(shape[i][j] * scaled[j] for j in range(k_terms)) for i in range(k_terms)]
        theta = [ti - h * gamma * (qi / si * err + leak * ti) for ti, si, qi in zip(theta, scales, scaled)]
        delta_c = delta_c + h * gamma_d * (abs(eps) - sigma_d * delta_c)
        sv = a0_law * abs(xdot_prev) * h
        z_law = z_law * math.exp(-sv) + xdot_prev * h * _phi1(sv)
        v = sum(ti * pi for ti, pi in zip(theta, regressor(FA, xdot, z_law)))
        v = min(max(v, 0.0), v_max_law)
        v = min(max(v, 0.0), dp.v_max)
        xdot_prev, v_prev, t_law = xdot, v, t_law + h
        x, z, F, acc[kk] = _damper_and_car(x, z, xdot, v, zr_dot, dp, (A, b, e), h)
        force_prev = F
    return acc


def main() -> int:
    quick = ARGS.quick
    repeats = ARGS.repeats or (3 if quick else 15)
    road = thesis_road(np.random.default_rng(ARGS.seed))
    print(f"bench_suspension: quarter car + MR damper, {road.n_samples} samples at h = {road.h * 1e3:g} ms "
          f"({road.n_samples * road.h:.0f} s), seed {ARGS.seed}")
    print(f"date {datetime.date.today().isoformat()}; {machine_line()}")
    controllers = ["lq-forward", "lq-inverse"]
    try:
        import workbench.controllers.skyhook  # noqa: F401

        controllers += ["skyhook-forward", "skyhook-inverse"]
    except ImportError:
        pass
    results = {}
    for name in controllers:
        scheme = make_scheme(name)
        kernel = kernel_case(scheme, road)
        t_kernel = measure(kernel, repeats)

        def call(scheme=scheme):
            return simulate_suspension(THESIS_CAR, road, scheme.force_law, scheme.damper_law, scheme.damper)

        def first_call(call=call):
            clear_rollout_cache()
            return call()

        t_first = measure(first_call, max(1, repeats // 5))
        t_call = measure(call, repeats)
        results[name] = (t_kernel, t_call, t_first, scheme)
    baselines = {"lq-forward": numpy_loop_lq_forward, "skyhook-inverse": numpy_loop_skyhook_inverse}
    loops = {}
    for name, loop_fn in baselines.items():
        if name not in results:
            continue
        scheme = results[name][3]
        reference = simulate_suspension(THESIS_CAR, road, scheme.force_law, scheme.damper_law, scheme.damper)
        loop = measure(lambda loop_fn=loop_fn, scheme=scheme: loop_fn(road, scheme), 1 if quick else 3, warmup=False)
        scale = np.max(np.abs(reference.seat_acceleration))
        loops[name] = (loop, float(np.max(np.abs(loop.result - reference.seat_acceleration)) / scale))
    print()
    print(f"{'case':<52}{'median ms':>11}{'min ms':>9}{'runs':>6}{'speed-up':>10}")
    for name, (t_kernel, t_call, t_first, _) in results.items():
        for label, t in (("simulate_suspension() call", t_call), ("compiled kernel (buffer)", t_kernel),
                         ("first call (rollout cache cleared)", t_first)):
            ratio = f"{loops[name][0].median / t.median:>9.0f}x" if name in loops else ""
            print(f"{name + ': ' + label:<52}{1e3 * t.median:>11.2f}{1e3 * t.min:>9.2f}{t.runs:>6}{ratio}")
    for name, (loop, agreement) in loops.items():
        print(f"{name + ': plain NumPy loop (baseline)':<52}{1e3 * loop.median:>11.1f}{1e3 * loop.min:>9.1f}{loop.runs:>6}")
    for name, (loop, agreement) in loops.items():
        print(f"{name} baseline agrees with simulate_suspension: max |acc difference| / max |acc| = {agreement:.1e}")
    print("(speed-up: the scheme's own NumPy loop median over the case's median, same run)")
    slowest_call = max(results, key=lambda n: results[n][1].median)
    slowest_kernel = max(results, key=lambda n: results[n][0].median)
    speed_call = {name: loop.median / results[name][1].median for name, (loop, _) in loops.items()}
    speed_kernel = {name: loop.median / results[name][0].median for name, (loop, _) in loops.items()}
    ok_time = results[slowest_call][1].median * 1e3 < TARGET_MS
    ok_speed = min(speed_call.values()) >= TARGET_SPEEDUP
    print()
    print(f"target 1: slowest whole simulate_suspension call ({slowest_call}) {1e3 * results[slowest_call][1].median:.1f} ms "
          f"< {TARGET_MS:.0f} ms: {'PASS' if ok_time else 'FAIL'} (slowest compiled kernel, {slowest_kernel}: "
          f"{1e3 * results[slowest_kernel][0].median:.1f} ms)")
    print("target 2: speed-up over the NumPy loop "
          + ", ".join(f"{n} {speed_call[n]:.0f}x (whole call) / {speed_kernel[n]:.0f}x (kernel)" for n in speed_call)
          + f" >= {TARGET_SPEEDUP:.0f}x: {'PASS' if ok_speed else 'FAIL'}")
    ok_agree = all(agreement < 1e-6 for _, agreement in loops.values())
    if not ok_agree:
        print("WARNING: a baseline does not reproduce the library run; its speed-up compares different loops")
    return 1 if ARGS.strict and not (ok_time and ok_speed and ok_agree) else 0

if __name__ == "__main__":
    sys.exit(main())
