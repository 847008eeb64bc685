"""Benchmark: one 50 s closed-loop quarter-car run at 1 kHz with the adaptive laws, against a plain NumPy loop.

Target (issue 6): "One 50 s closed-loop run at 1 kHz with all adaptive laws: under 100 ms and at least 30x faster
than a plain NumPy loop implementation."

Cases (the thesis road of ``workbench.road.thesis_road(default_rng(--seed))``, 50000 samples, ``h = 1`` ms):

* ours, kernel: the compiled ``mapaccum`` rollout of ``workbench.suspension`` (car RK4 + LuGre damper + damper
  law + force law), called through ``Function.buffer()`` (zero copy), for ``lq-forward`` (robust LQ + adaptive
  inverse by forward modelling: observer, normalised adaptive law, dead zone, saturation), ``lq-inverse`` (10-term
  inverse model, robustifying term) and, when ``workbench.controllers.skyhook`` exists, ``skyhook-forward`` and
  ``skyhook-inverse`` (adaptive skyhook with the auxiliary error *and* an adaptive inverse: every adaptive law of
  chapter 4 in one run). The 100 ms target is judged on the slowest of them.
* ours, whole call: ``simulate_suspension(...)`` as a user calls it (builds the one-sample Function, looks the
  compiled rollout up in the process cache, runs it, unpacks the result).
* baseline: ``lq-forward`` as a plain Python/NumPy loop (one sample at a time: numpy RK4 of the car, the LuGre step,
  the forward-model observer and normalised law of ``workbench.controllers.mr_inverse`` written out in floats with
  the same settings, mirroring its code as of 2026-12-12, the LQ force). Before timing it is checked to reproduce ``simulate_suspension``'s seat
  acceleration to 1e-6 relative. The speed-up is baseline / ours (kernel and whole call), same run.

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
from workbench.suspension import make_scheme, one_sample_function, rollout_function, simulate_suspension  # noqa: E402

TARGET_MS = 100.0
TARGET_SPEEDUP = 30.0


def kernel_case(scheme, road):
    """The compiled rollout of ``scheme`` bound to ``road`` through ``Function.buffer()``."""
    step = one_sample_function(THESIS_CAR, scheme.force_law, scheme.damper_law, scheme.damper, road.h)
    fun = rollout_function(step, road.n_samples)
    s0 = np.concatenate([np.zeros(4), *(np.asarray(o.initial_state(), float) if o is not None and o.n_states else np.zeros(0)
                                        for o in (scheme.damper, scheme.damper_law, scheme.force_law)), [0.0, 0.0]])
    return buffer_kernel(fun, s0, road.zr_dot[None, :])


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

    def phi1(sv):
        return -math.expm1(-sv) / sv if sv > 1e-8 else 1.0 - 0.5 * sv

    def dphi1(sv):
        return (math.exp(-sv) * (1 + sv) - 1) / sv ** 2 if sv > 1e-8 else -0.5

    def f(xv, F, zr):
        return A @ xv + b * F + e * zr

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
        z_next = z_hat * math.exp(-sv) + drive * h * phi1(sv)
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
        dz_dzh = math.exp(-sv) - L * g * h * phi1(sv)
        dz_da0 = -z_hat * math.exp(-sv) * axd * h + drive * h * dphi1(sv) * axd * h
        zeta = dz_dzh * zeta + dz_da0
        z_hat, a0_hat = z_next, a0_next
        # voltage 4.77-4.80
        sigma_a, sigma_0, s1a0, s12, sigma_b = theta
        rho = sigma_0 * z_hat + sigma_b * xdot
        d_rho = rho if abs(rho) > delta else (delta if rho >= 0 else -delta)
        f_hat = sigma_a * z_hat - s1a0 * abs(xdot) * z_hat + s12 * xdot - s1a0 / a0_hat * L * eps
        v = min(max((FA - f_hat) / d_rho, 0.0), v_max)
        v = min(max(v, 0.0), dp.v_max)
        # LuGre damper 4.5-4.6
        zdot = xdot - dp.a_0 * abs(xdot) * z
        F = dp.sigma_a * z + dp.sigma_0 * z * v + dp.sigma_1 * zdot + dp.sigma_2 * xdot + dp.sigma_b * xdot * v
        sz = dp.a_0 * abs(xdot) * h
        z = z * math.exp(-sz) + xdot * h * phi1(sz)
        acc[kk] = (-THESIS_CAR.Cs * xdot - THESIS_CAR.Ks * x[0] - F) / THESIS_CAR.Ms
        # car RK4 with F and zr' held
        k1 = f(x, F, zr_dot)
        k2 = f(x + h / 2 * k1, F, zr_dot)
        k3 = f(x + h / 2 * k2, F, zr_dot)
        k4 = f(x + h * k3, F, zr_dot)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xdot_prev, v_prev, force_prev = xdot, v, F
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
        t_call = measure(lambda scheme=scheme: simulate_suspension(THESIS_CAR, road, scheme.force_law,
                                                                   scheme.damper_law, scheme.damper), repeats)
        results[name] = (t_kernel, t_call, scheme)
    scheme = results["lq-forward"][2]
    reference = simulate_suspension(THESIS_CAR, road, scheme.force_law, scheme.damper_law, scheme.damper)
    loop = measure(lambda: numpy_loop_lq_forward(road, scheme), 1 if quick else 3, warmup=False)
    agreement = float(np.max(np.abs(loop.result - reference.seat_acceleration)) / np.max(np.abs(reference.seat_acceleration)))
    print()
    print(f"{'case':<44}{'median ms':>11}{'min ms':>9}{'runs':>6}")
    for name, (t_kernel, t_call, _) in results.items():
        print(f"{name + ': compiled kernel (buffer)':<44}{1e3 * t_kernel.median:>11.2f}{1e3 * t_kernel.min:>9.2f}{t_kernel.runs:>6}")
        print(f"{name + ': simulate_suspension() call':<44}{1e3 * t_call.median:>11.2f}{1e3 * t_call.min:>9.2f}{t_call.runs:>6}")
    print(f"{'lq-forward: plain NumPy loop (baseline)':<44}{1e3 * loop.median:>11.1f}{1e3 * loop.min:>9.1f}{loop.runs:>6}")
    print(f"baseline agrees with simulate_suspension: max |acc difference| / max |acc| = {agreement:.1e}")
    slowest = max(results, key=lambda n: results[n][0].median)
    slowest_call = max(results, key=lambda n: results[n][1].median)
    speed_kernel = loop.median / results["lq-forward"][0].median
    speed_call = loop.median / results["lq-forward"][1].median
    ok_time = results[slowest][0].median * 1e3 < TARGET_MS
    ok_speed = speed_kernel >= TARGET_SPEEDUP
    print()
    print(f"target 1: slowest compiled run ({slowest}) {1e3 * results[slowest][0].median:.1f} ms < {TARGET_MS:.0f} ms: "
          f"{'PASS' if ok_time else 'FAIL'} (whole simulate_suspension call, slowest {slowest_call}: "
          f"{1e3 * results[slowest_call][1].median:.1f} ms)")
    print(f"target 2: lq-forward speed-up over the NumPy loop {speed_kernel:.0f}x (kernel), {speed_call:.0f}x (whole call) "
          f">= {TARGET_SPEEDUP:.0f}x: {'PASS' if ok_speed else 'FAIL'}")
    ok_agree = agreement < 1e-6
    if not ok_agree:
        print("WARNING: the baseline does not reproduce the library run; the speed-up compares different loops")
    return 1 if ARGS.strict and not (ok_time and ok_speed and ok_agree) else 0


if __name__ == "__main__":
    sys.exit(main())
