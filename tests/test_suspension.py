"""Closed-loop rollout (workbench.suspension) against independent references: a plain-Python loop with the exact
ZOH car, numpy window RMS, the passive linear car, bad input and divergence reports."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sl

from workbench.controllers.lq import THESIS_LQ, LQForceLaw, robust_lq_gain
from workbench.controllers.mr_inverse import PassiveVoltage
from workbench.errors import InputError
from workbench.plants.mr_damper import LuGreDamper
from workbench.plants.quarter_car import THESIS_CAR, state_space
from workbench.road import Road, RoadSettings, RoadWindow, thesis_road
from workbench.suspension import ConstantForce, LinearDamperLaw, make_scheme, simulate_suspension

SHORT = RoadSettings(windows=(RoadWindow("adaptation", 0.0, 1.0, 3.5), RoadWindow("0-1", 1.0, 2.0, 1.0),
                              RoadWindow("0-3.5", 2.0, 3.0, 3.5)))


@pytest.fixture(scope="module")
def short_road():
    return thesis_road(np.random.default_rng(11), SHORT)


def _exact_car(h):
    A, b, e = state_space(THESIS_CAR)
    block = np.zeros((6, 6))
    block[:4, :4], block[:4, 4], block[:4, 5] = A, b, e
    E = sl.expm(block * h)
    return E[:4, :4], E[:4, 4], E[:4, 5]


def _python_loop(road, force_law, damper_law, damper):
    """Independent reference: the loop of the module notes, one sample at a time, exact ZOH car."""
    h = road.h
    Phi, Gb, Ge = _exact_car(h)
    x = np.zeros(4)
    sf = np.asarray(force_law.initial_state(), float)
    sl_ = np.asarray(damper_law.initial_state(), float)
    sd = np.asarray(damper.initial_state(), float)
    acc_prev = force_prev = 0.0
    out = {"acc": [], "F": [], "FA": [], "v": []}
    for k in range(road.n_samples):
        xdot = x[1] - x[3]
        meas = {"deflection": x[0], "tyre_deflection": x[2], "zs_dot": x[1], "zu_dot": x[3], "xdot": xdot,
                "zs_ddot": acc_prev, "zr_dot": road.zr_dot[k], "force_measured": force_prev}
        sf, FA = force_law.step(sf, meas, h)
        sl_, v = damper_law.step(sl_, FA, xdot, force_prev, h)
        v = min(max(float(v), 0.0), damper.v_max)
        sd, F = damper.step(sd, xdot, v, h)
        F = float(F)
        acc = (-THESIS_CAR.Cs * xdot - THESIS_CAR.Ks * x[0] - F) / THESIS_CAR.Ms
        out["acc"].append(acc), out["F"].append(F), out["FA"].append(float(FA)), out["v"].append(v)
        x = Phi @ x + Gb * F + Ge * road.zr_dot[k]
        acc_prev, force_prev = acc, F
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("which", ["passive-high", "lq-forward"])
def test_compiled_rollout_equals_a_plain_python_loop(short_road, which):
    scheme = make_scheme(which)
    run = simulate_suspension(THESIS_CAR, short_road, scheme.force_law, scheme.damper_law, scheme.damper)
    ref = _python_loop(short_road, scheme.force_law, scheme.damper_law, scheme.damper)
    scale = np.max(np.abs(ref["acc"]))
    # RK4 vs exact ZOH car: ~1e-8 relative per step; the adaptive law amplifies nothing at this level
    np.testing.assert_allclose(run.seat_acceleration, ref["acc"], rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(run.force_applied, ref["F"], rtol=0, atol=1e-5 * np.max(np.abs(ref["F"])))
    np.testing.assert_allclose(run.voltage, ref["v"], rtol=0, atol=1e-4)
    assert not run.diverged


def test_window_rms_equals_numpy(short_road):
    scheme = make_scheme("passive-low")
    run = simulate_suspension(THESIS_CAR, short_road, scheme.force_law, scheme.damper_law, scheme.damper)
    t = short_road.t
    for name, (lo, hi) in {"0-1": (1.0, 2.0), "0-3.5": (2.0, 3.0)}.items():
        mask = (t >= lo - 1e-9) & (t < hi - 1e-9)
        assert run.window_rms(windows=(name,))[name] == pytest.approx(np.sqrt(np.mean(run.seat_acceleration[mask] ** 2)),
                                                                      rel=1e-12)
        assert run.window_rms("deflection", (name,))[name] == pytest.approx(
            np.sqrt(np.mean((run.states[mask, 0]) ** 2)), rel=1e-12)


def test_ideal_actuator_with_a_linear_damper_law_is_the_passive_car(short_road):
    # F_A = c xdot on the ideal actuator is a passive car with damping Cs + c; compare with the exact continuous-time
    # car (matrix exponential): the law's force is held over each 1 ms sample, an O(h) difference
    c = 1500.0
    run = simulate_suspension(THESIS_CAR, short_road, LinearDamperLaw(c))
    car = THESIS_CAR.scaled(Cs=(THESIS_CAR.Cs + c) / THESIS_CAR.Cs)
    A, _, e = state_space(car)
    block = np.zeros((5, 5))
    block[:4, :4], block[:4, 4] = A, e
    E = sl.expm(block * short_road.h)
    x, states = np.zeros(4), []
    for zr_dot in short_road.zr_dot:
        states.append(x)
        x = E[:4, :4] @ x + E[:4, 4] * zr_dot
    states = np.array(states)
    scale = np.max(np.abs(states), axis=0)
    assert np.max(np.abs(run.states - states) / scale) < 0.02
    assert np.isnan(run.voltage).all()


def test_lq_law_with_the_ideal_actuator_applies_minus_k_x(short_road):
    design = robust_lq_gain(THESIS_CAR, THESIS_LQ)
    run = simulate_suspension(THESIS_CAR, short_road, LQForceLaw.from_design(design))
    xp = run.states[:, [0, 2, 1, 3]]
    np.testing.assert_allclose(run.force_applied, -xp @ design.k, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(run.force_desired, run.force_applied)


def test_divergence_is_reported(short_road):
    run = simulate_suspension(THESIS_CAR, short_road, LinearDamperLaw(-2e4))  # negative damping: unstable
    assert run.diverged and "diverged" in run.message


def test_bad_input(short_road):
    with pytest.raises(InputError, match="needs a damper_law"):
        simulate_suspension(THESIS_CAR, short_road, ConstantForce(), None, LuGreDamper())
    with pytest.raises(InputError, match="without a damper"):
        simulate_suspension(THESIS_CAR, short_road, ConstantForce(), PassiveVoltage(1.0))
    with pytest.raises(InputError, match="sampled at"):
        simulate_suspension(THESIS_CAR, short_road, ConstantForce(), h=2e-3)
    with pytest.raises(InputError, match="noise"):
        simulate_suspension(THESIS_CAR, short_road, ConstantForce(), noise={"deflection": np.zeros(5)})
    with pytest.raises(InputError, match="unknown measurement"):
        simulate_suspension(THESIS_CAR, short_road, ConstantForce(), noise={"speed": np.zeros(short_road.n_samples)})
    with pytest.raises(InputError, match="controller must be one of"):
        make_scheme("semi-active")
    with pytest.raises(InputError, match="v_max"):
        make_scheme("passive-high", damper=LuGreDamper(params=_damper_with_v_max(0.0)))


def _damper_with_v_max(v):
    from workbench.plants.mr_damper import LuGreDamperParameters

    return LuGreDamperParameters(v_max=v)


def test_measurement_noise_reaches_the_law_not_the_plant(short_road):
    noise = {"zs_dot": 0.01 * np.random.default_rng(0).standard_normal(short_road.n_samples)}
    clean = simulate_suspension(THESIS_CAR, short_road, LinearDamperLaw(0.0))
    noisy = simulate_suspension(THESIS_CAR, short_road, LinearDamperLaw(0.0), noise=noise)
    np.testing.assert_allclose(clean.states, noisy.states)  # F_A = 0 xdot ignores zs_dot: plant unchanged
    law = LQForceLaw(k=(0.0, 0.0, -1000.0, 0.0))  # F_A = 1000 zs_dot_measured
    noisy = simulate_suspension(THESIS_CAR, short_road, law, noise=noise)
    np.testing.assert_allclose(noisy.force_desired, 1000.0 * (noisy.states[:, 1] + noise["zs_dot"]), atol=1e-9)


def test_halving_the_step_changes_the_window_rms_by_under_one_percent(short_road):
    fine = Road(t=np.arange(2 * short_road.n_samples) * 5e-4, zr=np.repeat(short_road.zr, 2),
                zr_dot=np.repeat(short_road.zr_dot, 2), h=5e-4, windows=short_road.windows)
    results = []
    for road in (short_road, fine):
        scheme = make_scheme("passive-high")
        run = simulate_suspension(THESIS_CAR, road, scheme.force_law, scheme.damper_law, scheme.damper, h=road.h)
        results.append(np.array(list(run.window_rms(windows=("0-1", "0-3.5")).values())))
    np.testing.assert_allclose(results[1], results[0], rtol=0.01)


@pytest.mark.parametrize("controller", ["passive-low", "passive-high", "lq", "lq-forward", "lq-inverse", "clipped"])
def test_every_lq_family_scheme_is_built_as_documented(controller):
    scheme = make_scheme(controller)
    active = controller == "lq"
    assert (scheme.damper is None) == active and (scheme.damper_law is None) == active
    if controller.startswith("passive"):
        _, voltage = scheme.damper_law.step(np.zeros(0), 100.0, 0.1, 50.0, 1e-3)
        assert float(voltage) == (0.0 if controller == "passive-low" else 2.5)
    else:
        assert isinstance(scheme.force_law, LQForceLaw)
        np.testing.assert_allclose(scheme.force_law.k, robust_lq_gain(THESIS_CAR, THESIS_LQ).k)


# ------------------------------------------------------------------------------------------ rollout cache
_RECORDS = ("states", "seat_acceleration", "force_desired", "force_applied", "voltage", "xdot", "damper_states",
            "damper_law_states", "force_law_states")


def _assert_same_run(a, b):
    for name in _RECORDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.diverged, a.message) == (b.diverged, b.message)


def test_a_cached_second_call_equals_the_first_and_a_fresh_build(short_road):
    from workbench.suspension import _LOOPS, clear_rollout_cache, loop_key

    scheme = make_scheme("lq-inverse")
    args = (THESIS_CAR, short_road, scheme.force_law, scheme.damper_law, scheme.damper)
    clear_rollout_cache()
    first = simulate_suspension(*args)
    entry = _LOOPS[loop_key(THESIS_CAR, scheme.force_law, scheme.damper_law, scheme.damper, 1e-3, ())]
    again = make_scheme("lq-inverse")  # new, equal objects (as a study builds them per seed): same entry
    second = simulate_suspension(THESIS_CAR, short_road, again.force_law, again.damper_law, again.damper)
    assert len(_LOOPS) == 1 and next(iter(_LOOPS.values())) is entry
    _assert_same_run(first, second)
    # the records are views of per-call arrays: a later run does not overwrite an earlier one
    third = simulate_suspension(THESIS_CAR, thesis_road(np.random.default_rng(12), SHORT), *args[2:])
    assert not np.array_equal(third.seat_acceleration, first.seat_acceleration)
    _assert_same_run(first, second)
    clear_rollout_cache()
    _assert_same_run(first, simulate_suspension(*args))


def _fresh(*args, **kwargs):
    from workbench.suspension import clear_rollout_cache

    clear_rollout_cache()
    return simulate_suspension(*args, **kwargs)


def test_changing_a_setting_does_not_reuse_a_stale_rollout(short_road):
    from workbench.controllers.mr_inverse import ForwardModelInverse, ForwardModelSettings

    scheme = make_scheme("lq-forward")
    base = simulate_suspension(THESIS_CAR, short_road, scheme.force_law, scheme.damper_law, scheme.damper)
    variants = {
        "law gain": (THESIS_CAR, scheme.force_law, ForwardModelInverse(ForwardModelSettings(gamma=80.0)), scheme.damper),
        "car": (THESIS_CAR.scaled(Ms=1.2), scheme.force_law, scheme.damper_law, scheme.damper),
        "damper": (THESIS_CAR, scheme.force_law, scheme.damper_law, LuGreDamper(params=_damper_with_sigma_0(0.8))),
        "force law": (THESIS_CAR, LQForceLaw(k=tuple(1.1 * np.asarray(scheme.force_law.k))), scheme.damper_law,
                      scheme.damper),
    }
    for what, (car, force_law, damper_law, damper) in variants.items():
        simulate_suspension(THESIS_CAR, short_road, scheme.force_law, scheme.damper_law, scheme.damper)  # warm
        cached = simulate_suspension(car, short_road, force_law, damper_law, damper)
        assert not np.array_equal(cached.seat_acceleration, base.seat_acceleration), what
        _assert_same_run(cached, _fresh(car, short_road, force_law, damper_law, damper))


def _damper_with_sigma_0(factor):
    from dataclasses import replace

    from workbench.plants.mr_damper import THESIS_DAMPER

    return replace(THESIS_DAMPER, sigma_0=factor * THESIS_DAMPER.sigma_0)


class _PlainGain:
    """A force law as a plain mutable class: ``F_A = c xdot`` (``c`` may be a float or a one-entry list)."""

    n_states = 0

    def __init__(self, c):
        self.c = c

    def initial_state(self):
        return np.zeros(0)

    def step(self, state, meas, h):
        c = self.c[0] if isinstance(self.c, list) else self.c
        return state, c * meas["xdot"]


@pytest.mark.parametrize("container", [float, lambda c: [c]])
def test_a_mutated_law_object_is_rebuilt(short_road, container):
    # an attribute reassigned (float) or a list changed in place (uncacheable: built every call) between calls
    law = _PlainGain(container(500.0))
    runs = {}
    for c in (500.0, 1500.0):
        if isinstance(law.c, list):
            law.c[0] = c
        else:
            law.c = c
        runs[c] = simulate_suspension(THESIS_CAR, short_road, law)
        xdot = runs[c].states[:, 1] - runs[c].states[:, 3]
        np.testing.assert_allclose(runs[c].force_desired, c * xdot, rtol=1e-12, atol=1e-12)
    assert not np.array_equal(runs[500.0].states, runs[1500.0].states)


def test_loop_key_tells_settings_apart_exactly():
    from workbench.suspension import loop_key

    a = loop_key(THESIS_CAR, LinearDamperLaw(1000.0), h=1e-3)
    assert a == loop_key(THESIS_CAR, LinearDamperLaw(1000.0), h=1e-3)
    assert a != loop_key(THESIS_CAR, LinearDamperLaw(1000.0 + 1e-9), h=1e-3)
    assert a != loop_key(THESIS_CAR, ConstantForce(1000.0), h=1e-3)  # same field value, other law
    assert a != loop_key(THESIS_CAR, LinearDamperLaw(1000.0), h=5e-4)
    assert a != loop_key(THESIS_CAR, LinearDamperLaw(1000.0), h=1e-3, noise_keys=("xdot",))
    assert loop_key(THESIS_CAR, LinearDamperLaw(0.0)) != loop_key(THESIS_CAR, LinearDamperLaw(-0.0))
    assert loop_key(THESIS_CAR, _PlainGain([1.0])) is None


def test_the_disk_shortcut_finds_the_library_compiled_writes(tmp_path, monkeypatch):
    import casadi as ca

    from workbench.compile import compiled, compiler
    from workbench.suspension import ROLLOUT_FLAGS, _library_on_disk

    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path))
    if compiler() is None:
        pytest.skip("no C compiler (or WORKBENCH_NO_COMPILE): nothing is compiled")
    x = ca.SX.sym("x")
    fun = ca.Function("suspension_rollout", [x], [2 * x + 1])
    assert _library_on_disk(fun.name(), "probe") is None
    loaded = compiled(fun, flags=ROLLOUT_FLAGS, key="probe")
    libraries = list(tmp_path.glob("*.so"))
    assert len(libraries) == 1 and _library_on_disk(fun.name(), "probe") == libraries[0]
    assert _library_on_disk(fun.name(), "other key") is None
    assert float(ca.external(fun.name(), str(libraries[0]))(3.0)) == float(loaded(3.0)) == 7.0
