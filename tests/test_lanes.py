"""Lane-parallel C (workbench.lanes) against CasADi's own evaluation, and the lane swarm cost."""

import math
import struct
import warnings

import casadi as ca
import numpy as np
import pytest

from identification.gms import (
    lane_swarm_kernel,
    prebuild_swarm_costs,
    search_bounds,
    share_calls,
    swarm_cost,
)
from workbench import lanes
from workbench.compile import evaluate
from workbench.errors import InputError
from workbench.plants.friction import THESIS_GMS, simulate_gms_mass

pytestmark = pytest.mark.skipif(
    not lanes.enabled(),
    reason="lane kernels are not built here (not x86-64, no C compiler, or WORKBENCH_NO_LANES / NO_COMPILE set)")


def _ops_function():
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    exprs = [x + y, x - y, x * y, x / y, -x, x ** 2, 1 / x, ca.fabs(x), ca.fmin(x, y), ca.fmax(x, y), ca.sign(x),
             x < y, x <= y, x == y, x != y, ca.logic_not(x), ca.logic_and(x, y), ca.logic_or(x < 0, y),
             ca.if_else(x > y, x * 3, y - 1), ca.if_else(ca.logic_and(x > 0, y > 0), ca.sqrt(x * y), 0.5),
             (x < y) * 2.5 + (x >= y), x ** y, ca.sqrt(ca.fabs(x)), ca.floor(x), ca.ceil(y), ca.sin(x),
             ca.cos(y), ca.tanh(x), ca.atan2(x, y), ca.fmod(x, y)]
    return ca.Function("ops", [x, y], [ca.vertcat(*exprs)], ["x", "y"], ["r"])


def _inputs(rng, n):
    special = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 1e-310, -2.5, 3.0])
    x = np.concatenate([special, np.repeat(special, special.size), rng.normal(0, 3, n)])
    y = np.concatenate([special[::-1], np.tile(special, special.size), rng.normal(0, 3, n)])
    pad = -x.size % lanes.lane_width()
    return np.concatenate([x, np.full(pad, 0.5)]), np.concatenate([y, np.full(pad, 2.0)])


@pytest.mark.parametrize("isa", ["native", "sse2"])
def test_every_operation_matches_casadi_bit_for_bit_with_scalar_libm(isa, monkeypatch):
    """Arithmetic, comparisons, logic, if_else, fmin/fmax/sign with signed zeros, inf and NaN."""
    if isa != "native":
        monkeypatch.setenv("WORKBENCH_LANES_ISA", isa)
    fun = _ops_function()
    kernel, kind = lanes.lane_function(fun, "libm")
    assert kind == "libm"
    x, y = _inputs(np.random.default_rng(0), 400)
    width = lanes.lane_width()
    mapped = kernel.map("ops_lanes_map", "serial", x.size // width, [], [])
    ours = evaluate(mapped, x[None, :], y[None, :])[0]
    reference = np.array(fun.map(x.size)(x[None, :], y[None, :]))
    np.testing.assert_array_equal(ours, reference)  # NaN positions equal too


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in units in the last place (consecutive doubles are 1 apart; +0 and -0 are 0 apart)."""
    def ordered(t):
        bits = struct.unpack("<q", struct.pack("<d", float(t)))[0]
        return bits if bits >= 0 else -(bits & 0x7FFFFFFFFFFFFFFF)
    return np.array([0 if (x == y or (math.isnan(x) and math.isnan(y))) else abs(ordered(x) - ordered(y))
                     for x, y in zip(a, b)])


@pytest.mark.parametrize("isa", ["native", "sse2"])
@pytest.mark.parametrize("kind, bound", [("poly", 1), ("mvec", 4)])
def test_vector_exp_and_log_within_stated_ulps_of_glibc(kind, bound, isa, monkeypatch):
    if isa != "native":
        monkeypatch.setenv("WORKBENCH_LANES_ISA", isa)
    x = ca.SX.sym("x")
    fun = ca.Function("el", [x], [ca.vertcat(ca.exp(x), ca.log(x))])
    kernel, used = lanes.lane_function(fun, kind)
    if used is None:
        pytest.skip(f"{kind} math not available here")
    rng = np.random.default_rng(1)
    width = lanes.lane_width()
    points = np.concatenate([rng.uniform(-745, 709.7, 2000), rng.uniform(-1, 1, 2000), 1 + rng.uniform(-1e-6, 1e-6, 500),
                             np.exp(rng.uniform(-700, 700, 2000)), [5e-324, 2.2250738585072014e-308, 1e-310]])
    points = np.concatenate([points, np.full(-points.size % width, 1.0)])
    out = evaluate(kernel.map("el_map", "serial", points.size // width, [], []), points[None, :])[0]
    with np.errstate(all="ignore"):
        exp_ref = np.array([math.exp(t) if t < 709.78 else math.inf for t in points])
        log_ref = np.array([math.log(t) if t > 0 else (-math.inf if t == 0 else math.nan) for t in points])
    assert np.max(_ulps(out[0], exp_ref)) <= bound
    positive = points > 0
    assert np.max(_ulps(out[1][positive], log_ref[positive])) <= bound
    specials = np.array([np.inf, -np.inf, np.nan, 800.0, -800.0, 0.0, -1.0, np.inf])
    spec = evaluate(kernel.map("el_spec", "serial", specials.size // width, [], []), specials[None, :])[0]
    np.testing.assert_array_equal(spec[0, [0, 1, 2, 3, 4, 5, 7]], [np.inf, 0.0, np.nan, np.inf, 0.0, 1.0, np.inf])
    assert _ulps(spec[0, [6]], [math.exp(-1.0)])[0] <= bound
    np.testing.assert_array_equal(spec[1, [0, 2, 5, 6]], [np.inf, np.nan, -np.inf, np.nan])


def _stick_slip_record(n=1500, seed=3):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-2.5, 2.5, n // 50), 50)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, 1e-3, 10).v + 1e-4 * rng.standard_normal(u.size)
    lower, upper = search_bounds(4)
    swarm = lower + rng.random((21, lower.size)) * (upper - lower)
    return u, v, swarm


def test_gms_lane_kernel_with_libm_reproduces_the_scalar_swarm_cost_bit_for_bit():
    u, v, swarm = _stick_slip_record()
    kernel, _ = lane_swarm_kernel(4, 1e-3, u.size, 10, "libm")
    lanes_per_call = kernel.size2_in(0)
    swarm = swarm[:lanes_per_call * (swarm.shape[0] // lanes_per_call)]
    mapped = kernel.map("gms_lanes_test", "serial", swarm.shape[0] // lanes_per_call, [1, 2, 3], [])
    ours = evaluate(mapped, swarm.T, 1.0, u[None, :], v[None, :])[0]
    scalar = evaluate(swarm_cost(4, 1e-3, u.size, 10, swarm.shape[0], implementation="scalar"),
                      swarm.T, 1.0, u[None, :], v[None, :])[0]
    np.testing.assert_array_equal(ours, scalar)


@pytest.mark.parametrize("kind", ["poly", "mvec"])
def test_gms_lane_kernel_with_vector_math_agrees_with_the_scalar_swarm_cost(kind):
    u, v, swarm = _stick_slip_record(n=800)
    kernel, used = lane_swarm_kernel(4, 1e-3, u.size, 10, kind)
    if used is None:
        pytest.skip(f"{kind} math not available here")
    lanes_per_call = kernel.size2_in(0)
    swarm = swarm[:lanes_per_call * (swarm.shape[0] // lanes_per_call)]
    mapped = kernel.map(f"gms_lanes_{kind}", "serial", swarm.shape[0] // lanes_per_call, [1, 2, 3], [])
    ours = evaluate(mapped, swarm.T, 1.0, u[None, :], v[None, :])[0].ravel()
    scalar = evaluate(swarm_cost(4, 1e-3, u.size, 10, swarm.shape[0], implementation="scalar"),
                      swarm.T, 1.0, u[None, :], v[None, :])[0].ravel()
    relative = np.abs(ours - scalar) / scalar
    assert np.median(relative) < 1e-12 and np.max(relative) < 1e-3


def test_default_swarm_cost_pads_groups_and_agrees_with_the_scalar_path():
    u, v, swarm = _stick_slip_record()
    swarm = swarm[:13]  # not a multiple of the lanes per call
    ours = evaluate(swarm_cost(4, 1e-3, u.size, 10, 13), swarm.T, 1.0, u[None, :], v[None, :])[0].ravel()
    scalar = evaluate(swarm_cost(4, 1e-3, u.size, 10, 13, implementation="scalar"), swarm.T, 1.0, u[None, :],
                      v[None, :])[0].ravel()
    assert ours.shape == (13,)
    relative = np.abs(ours - scalar) / scalar
    # exp/log round differently in the last bit; a hybrid model can turn that into a moved stick/slip event
    assert np.median(relative) < 1e-12 and np.max(relative) < 1e-3
    alone = evaluate(swarm_cost(4, 1e-3, u.size, 10, 1), swarm[-1:].T, 1.0, u[None, :], v[None, :])[0].ravel()
    assert alone[0] == ours[-1]  # a lane's result does not depend on its neighbours


@pytest.mark.parametrize("width", [2, 4])
def test_share_calls_cover_the_share_without_lone_groups(width):
    for share in range(1, 130):
        calls = share_calls(share, width)
        lanes_used = sum(calls) * width
        assert share <= lanes_used < share + width  # at most one register's worth of padding
        if share > width:
            assert set(calls) <= {2, 3} and calls.count(3) <= 1


@pytest.mark.parametrize("parallelization", ["thread", "serial"])
@pytest.mark.parametrize("particles", [1, 2, 9, 21])
def test_swarm_split_over_threads_and_calls_keeps_every_particle_in_place(particles, parallelization):
    """Shares per thread, 1-3 vector groups per call, padding: each column is its own particle's cost."""
    u, v, swarm = _stick_slip_record(n=400)
    swarm = swarm[:particles]
    ours = evaluate(swarm_cost(4, 1e-3, u.size, 10, particles, parallelization), swarm.T, 1.0, u[None, :],
                    v[None, :])[0].ravel()
    one_by_one = [evaluate(swarm_cost(4, 1e-3, u.size, 10, 1, "serial"), theta[:, None], 1.0, u[None, :],
                           v[None, :])[0][0, 0] for theta in swarm]
    np.testing.assert_array_equal(ours, one_by_one)


def test_prebuilt_kernels_are_the_ones_the_swarm_loads(tmp_path, monkeypatch):
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path))
    n = 123  # a record length no other test uses: nothing cached in memory
    prebuild_swarm_costs([1, 2], 1e-3, n, 5, particles=50)
    built = sorted(p.name for p in tmp_path.glob("gms_swarm_lanes*.so"))
    assert len(built) == 4  # two block counts x calls of 8 and 12 particles (share of 25)
    rng = np.random.default_rng(4)
    for b in (1, 2):
        lower, upper = search_bounds(b)
        swarm = lower + rng.random((50, lower.size)) * (upper - lower)
        cost = evaluate(swarm_cost(b, 1e-3, n, 5, 50), swarm.T, 1.0, rng.normal(size=(1, n)), np.zeros((1, n)))[0]
        assert np.all(np.isfinite(cost))
        # a record of another length within the same capacity (256) loads the same libraries
        other = 200
        u = rng.normal(size=other)
        ours = evaluate(swarm_cost(b, 1e-3, other, 5, 50), swarm.T, 1.0, u[None, :], np.zeros((1, other)))[0]
        scalar = evaluate(swarm_cost(b, 1e-3, other, 5, 50, implementation="scalar"), swarm.T, 1.0, u[None, :],
                          np.zeros((1, other)))[0]
        assert np.median(np.abs(ours - scalar) / scalar) < 1e-12
    assert sorted(p.name for p in tmp_path.glob("gms_swarm_lanes*.so")) == built


def test_disabled_lanes_fall_back_to_the_scalar_swarm_cost(monkeypatch):
    monkeypatch.setenv("WORKBENCH_NO_LANES", "1")
    assert not lanes.enabled()
    assert lanes.lane_function(_ops_function()) == (None, None)
    u, v, swarm = _stick_slip_record(n=500)
    assert lane_swarm_kernel(2, 1e-3, u.size, 10) == (None, None)
    fallback = evaluate(swarm_cost(2, 1e-3, u.size, 10, 3), swarm[:3, :9].T, 1.0, u[None, :], v[None, :])[0]
    scalar = evaluate(swarm_cost(2, 1e-3, u.size, 10, 3, implementation="scalar"), swarm[:3, :9].T, 1.0,
                      u[None, :], v[None, :])[0]
    np.testing.assert_array_equal(fallback, scalar)


def test_unsupported_operation_warns_and_falls_back():
    x = ca.SX.sym("x")
    fun = ca.Function("inv_erf", [x], [ca.erfinv(x)])
    with pytest.warns(UserWarning, match="no lane-parallel form"):
        assert lanes.lane_function(fun, "libm") == (None, None)


def test_bad_arguments_are_named():
    x = ca.MX.sym("x")
    with pytest.raises(TypeError, match="SX Function"):
        lanes.sx_statements(ca.Function("mx", [x], [2 * x]), [["a"]], [["b"]])
    with pytest.raises(ValueError, match="math_kind"):
        lanes.lane_function(_ops_function(), "fast")
    with pytest.raises(InputError, match="implementation"):
        swarm_cost(2, 1e-3, 10, 10, 3, implementation="gpu")
    with pytest.raises(InputError, match="parallelization"):
        swarm_cost(2, 1e-3, 10, 10, 3, parallelization="openmp")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="lanes: must be a multiple"):
            lane_swarm_kernel_lanes = lanes.lane_rollout_cost
            theta, m = ca.SX.sym("theta", 1), ca.SX.sym("m")
            prepare = ca.Function("p", [theta, m], [theta])
            xs, p, u, y, acc = (ca.SX.sym(n) for n in ("x", "p", "u", "y", "acc"))
            step = ca.Function("s", [xs, p, u, y, acc], [xs, acc + p])
            lane_swarm_kernel_lanes("bad_lanes", prepare, step, 4, lanes=lanes.lane_width() + 1)
