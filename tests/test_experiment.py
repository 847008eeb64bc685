"""The virtual ECP 205 rig and its records, against independent simulations and statistics.

Open-loop records are 20000 samples (the noise-statistics tests need them) and closed-loop records
2000 samples, so each compiled rollout is built once.
"""

from __future__ import annotations

import casadi as ca
import control
import numpy as np
import pytest
from conftest import chain_matrices_by_hand, chain_vector_to_lists, expm_zoh, relative_max_error

from workbench.errors import InputError
from workbench.experiment import (
    DiscreteController,
    Experiment,
    ExperimentData,
    SensorSettings,
    VirtualECP205,
    quantise,
)
from workbench.plants.torsional import THESIS_RATIO_1_1, THESIS_RATIO_1_3, two_mass_model
from workbench.simulation import simulate

TS = 0.01
N_OPEN = 20000
N_CLOSED = 2000
PLANT = THESIS_RATIO_1_1
KP, KI = 3e-3, 1e-2  # N m/(rad/s), N m/rad: a stable PI loop for the 1:1 plant (checked below)


@pytest.fixture(scope="module")
def u_open():
    rng = np.random.default_rng(11)
    levels = np.repeat(rng.uniform(-0.02, 0.02, N_OPEN // 200), 200)
    return levels + 0.01 * rng.standard_normal(N_OPEN)


@pytest.fixture(scope="module")
def noise_free_output(u_open):
    return simulate(two_mass_model(), PLANT, u_open, TS).y[0]


def rig(seed, sensor):
    return VirtualECP205(PLANT, np.random.default_rng(seed), Ts=TS, sensor=sensor)


# ---------------------------------------------------------------------------------------------
# Open loop
# ---------------------------------------------------------------------------------------------

def test_noise_free_open_loop_equals_simulation(u_open, noise_free_output):
    data = rig(0, SensorSettings(0.0, None)).run(u_open)
    assert isinstance(data, ExperimentData)
    assert data.n_samples == N_OPEN and data.Ts == TS and data.r is None
    np.testing.assert_array_equal(data.y, noise_free_output)
    np.testing.assert_array_equal(data.u, u_open)
    np.testing.assert_allclose(data.t, np.arange(N_OPEN) * TS, rtol=0, atol=1e-9)
    assert data.meta["true_params"] == PLANT.as_dict()
    assert data.meta["noise_std"] == 0.0 and data.meta["encoder_counts"] is None


def test_default_sensor_resolution_is_encoder_backward_difference():
    """16000 counts/rev over one 10 ms sample: one count is 2 pi / 160 rad/s."""
    assert SensorSettings().resolution(TS) == pytest.approx(2 * np.pi / (16000 * TS), rel=1e-15)
    assert SensorSettings(0.01, None).resolution(TS) == 0.0


def test_quantised_measurements_are_multiples_of_resolution(u_open, noise_free_output):
    sensor = SensorSettings()  # default: noise 0.01 rad/s and 16000 counts/rev
    q = sensor.resolution(TS)
    data = rig(1, sensor).run(u_open)
    counts = data.y / q
    assert np.max(np.abs(counts - np.round(counts))) <= 1e-9 * max(1.0, np.max(np.abs(counts)))
    assert len(np.unique(np.round(counts))) > 50  # not a degenerate record
    # rounding to the nearest count never moves the (noisy) value by more than half a count
    data_clean = rig(1, SensorSettings(0.0, sensor.encoder_counts)).run(u_open)
    assert np.max(np.abs(data_clean.y - noise_free_output)) <= q / 2 * (1 + 1e-9)


def test_noise_std_is_the_setting(u_open, noise_free_output):
    sigma = 0.01
    data = rig(2, SensorSettings(sigma, None)).run(u_open)
    error = data.y - noise_free_output
    assert np.std(error) == pytest.approx(sigma, rel=0.10)
    assert abs(np.mean(error)) <= 4 * sigma / np.sqrt(N_OPEN)
    # white: lag-1 autocorrelation within 4 standard errors of zero
    r1 = np.corrcoef(error[1:], error[:-1])[0, 1]
    assert abs(r1) <= 4 / np.sqrt(N_OPEN)


def test_quantised_noise_variance_follows_sheppard(u_open, noise_free_output):
    """With noise wider than a count, quantisation adds q^2/12 (Sheppard's correction)."""
    sigma = 0.05
    sensor = SensorSettings(sigma, 16000)
    q = sensor.resolution(TS)
    assert sigma > q  # regime where the quantisation error is ~ uniform and independent
    error = rig(3, sensor).run(u_open).y - noise_free_output
    assert np.var(error) == pytest.approx(sigma**2 + q**2 / 12, rel=0.10)


def test_same_seed_same_data_different_seed_different(u_open):
    sensor = SensorSettings()
    a = rig(42, sensor).run(u_open)
    b = rig(42, sensor).run(u_open)
    c = rig(43, sensor).run(u_open)
    np.testing.assert_array_equal(a.y, b.y)
    assert np.mean(a.y != c.y) > 0.1


def test_consecutive_runs_draw_fresh_noise(u_open):
    experiment = rig(5, SensorSettings(0.01, None))
    first, second = experiment.run(u_open), experiment.run(u_open)
    assert not np.array_equal(first.y, second.y)


def test_virtual_rig_is_an_experiment():
    assert isinstance(rig(0, None), Experiment)


def test_virtual_rig_rejects_bad_arguments():
    with pytest.raises(InputError, match="params"):
        VirtualECP205(PLANT.vector(), np.random.default_rng(0))
    with pytest.raises(InputError, match="rng"):
        VirtualECP205(PLANT, 0)
    with pytest.raises(InputError, match="Ts"):
        VirtualECP205(PLANT, np.random.default_rng(0), Ts=0.0)


@pytest.mark.parametrize("kwargs, field", [
    (dict(noise_std=-0.1), "noise_std"),
    (dict(noise_std=float("nan")), "noise_std"),
    (dict(noise_std=float("inf")), "noise_std"),
    (dict(encoder_counts=0), "encoder_counts"),
    (dict(encoder_counts=2.5), "encoder_counts"),
])
def test_sensor_settings_validation(kwargs, field):
    with pytest.raises(InputError, match=field):
        SensorSettings(**kwargs)


def test_quantise_numpy_and_casadi_agree():
    values = np.linspace(-1.3, 1.3, 101)
    q = 0.07
    via_numpy = quantise(values, q)
    x = ca.SX.sym("x")
    via_casadi = np.array([float(ca.Function("qz", [x], [quantise(x, q)])(v)) for v in values])
    np.testing.assert_array_equal(via_numpy, via_casadi)
    assert np.max(np.abs(via_numpy - values)) <= q / 2 + 1e-15
    np.testing.assert_array_equal(quantise(values, 0.0), values)


# ---------------------------------------------------------------------------------------------
# Closed loop
# ---------------------------------------------------------------------------------------------

def pi_controller() -> DiscreteController:
    """``u = KP e + KI xc``, ``xc+ = xc + Ts e``, ``e = r - y``."""
    xc, r, y, q = ca.SX.sym("xc"), ca.SX.sym("r"), ca.SX.sym("y"), ca.SX.sym("q", 2)
    e = r - y
    step = ca.Function("pi", [xc, r, y, q], [xc + TS * e, q[0] * e + q[1] * xc],
                       ["xc", "r", "y", "q"], ["xc_next", "u"])
    return DiscreteController(step=step, q=np.array([KP, KI]), name="PI")


@pytest.fixture(scope="module")
def reference():
    return np.repeat([5.0, 10.0, -3.0, 0.0], N_CLOSED // 4)


@pytest.fixture(scope="module")
def discrete_plant():
    A, B, C = chain_matrices_by_hand(*chain_vector_to_lists(PLANT.vector(), 2))
    Phi, Gamma = expm_zoh(A, B, TS)
    return Phi, Gamma, C


def numpy_closed_loop(Phi, Gamma, C, r, resolution=0.0):
    x = np.zeros(3)
    xc = 0.0
    y_out, u_out = np.empty(r.size), np.empty(r.size)
    for k in range(r.size):
        y = float(C[0] @ x)
        if resolution:
            y = resolution * np.floor(y / resolution + 0.5)
        e = r[k] - y
        u = KP * e + KI * xc
        y_out[k], u_out[k] = y, u
        x = Phi @ x + Gamma[:, 0] * u
        xc = xc + TS * e
    return y_out, u_out


def test_pi_loop_is_stable(discrete_plant):
    Phi, Gamma, C = discrete_plant
    A_cl = np.block([[Phi - KP * Gamma @ C, KI * Gamma], [-TS * C, np.ones((1, 1))]])
    assert np.max(np.abs(np.linalg.eigvals(A_cl))) < 1


def test_closed_loop_matches_python_control(reference, discrete_plant):
    data = rig(0, SensorSettings(0.0, None)).run_controller(pi_controller(), reference)
    A, B, C = chain_matrices_by_hand(*chain_vector_to_lists(PLANT.vector(), 2))
    plant_d = control.sample_system(control.ss(A, B, C, 0), TS, "zoh")
    pi_d = control.tf([KP, KI * TS - KP], [1, -1], TS)  # KP + KI Ts / (z - 1)
    t = np.arange(N_CLOSED) * TS
    y_ref = np.ravel(control.forced_response(control.feedback(pi_d * plant_d, 1), T=t, U=reference).outputs)
    u_ref = np.ravel(control.forced_response(control.feedback(pi_d, plant_d), T=t, U=reference).outputs)
    assert relative_max_error(data.y, y_ref) <= 1e-8
    assert relative_max_error(data.u, u_ref) <= 1e-8
    np.testing.assert_array_equal(data.r, reference)
    assert data.meta["controller"] == "PI"


def test_closed_loop_matches_numpy_loop(reference, discrete_plant):
    data = rig(0, SensorSettings(0.0, None)).run_controller(pi_controller(), reference)
    y_ref, u_ref = numpy_closed_loop(*discrete_plant, reference)
    assert relative_max_error(data.y, y_ref) <= 1e-8
    assert relative_max_error(data.u, u_ref) <= 1e-8


def test_closed_loop_controller_sees_quantised_velocity(reference, discrete_plant):
    sensor = SensorSettings(0.0, 16000)
    q = sensor.resolution(TS)
    data = rig(0, sensor).run_controller(pi_controller(), reference)
    counts = data.y / q
    assert np.max(np.abs(counts - np.round(counts))) <= 1e-9 * np.max(np.abs(counts))
    y_ref, u_ref = numpy_closed_loop(*discrete_plant, reference, resolution=q)
    assert relative_max_error(data.y, y_ref) <= 1e-8
    assert relative_max_error(data.u, u_ref) <= 1e-8


def test_closed_loop_noise_is_seeded(reference):
    controller = pi_controller()
    a = rig(9, SensorSettings()).run_controller(controller, reference)
    b = rig(9, SensorSettings()).run_controller(controller, reference)
    c = rig(10, SensorSettings()).run_controller(controller, reference)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u)


# ---------------------------------------------------------------------------------------------
# ExperimentData
# ---------------------------------------------------------------------------------------------

def record(n=100, **overrides):
    t = np.arange(n) * TS
    columns = dict(t=t, u=np.sin(t), y=np.cos(t))
    columns.update(overrides)
    return columns


@pytest.mark.parametrize("column", ["t", "u", "y"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_experiment_data_rejects_non_finite(column, bad):
    columns = record()
    columns[column] = columns[column].copy()
    columns[column][17] = bad
    with pytest.raises(InputError, match=rf"column {column}\b.*17"):
        ExperimentData(columns["t"], columns["u"], columns["y"], TS)


@pytest.mark.parametrize("column", ["t", "u", "y"])
def test_experiment_data_rejects_unequal_lengths(column):
    columns = record()
    columns[column] = columns[column][:-1]
    with pytest.raises(InputError, match="length"):
        ExperimentData(columns["t"], columns["u"], columns["y"], TS)


@pytest.mark.parametrize("Ts", [0.0, -0.01, float("nan")])
def test_experiment_data_rejects_bad_ts(Ts):
    c = record()
    with pytest.raises(InputError, match="Ts"):
        ExperimentData(c["t"], c["u"], c["y"], Ts)


@pytest.mark.parametrize("r", [np.r_[np.ones(3), np.nan, np.ones(96)], np.ones(99)], ids=["nan", "short"])
def test_experiment_data_rejects_bad_reference(r):
    c = record()
    with pytest.raises(InputError, match="r"):
        ExperimentData(c["t"], c["u"], c["y"], TS, r=r)


def test_experiment_data_split():
    c = record(n=101)
    r = np.arange(101.0)
    data = ExperimentData(c["t"] + 5.0, c["u"], c["y"], TS, r=r, meta={"seed": 3})
    est, val = data.split(0.7)
    k = int(round(0.7 * 101))
    assert est.n_samples == k and val.n_samples == 101 - k
    np.testing.assert_array_equal(np.concatenate([est.u, val.u]), data.u)
    np.testing.assert_array_equal(np.concatenate([est.y, val.y]), data.y)
    np.testing.assert_array_equal(np.concatenate([est.r, val.r]), r)
    # each part starts its own clock at 0 with the same step
    np.testing.assert_allclose(est.t, np.arange(k) * TS, atol=1e-12)
    np.testing.assert_allclose(val.t, np.arange(101 - k) * TS, atol=1e-12)
    assert est.Ts == val.Ts == TS
    assert est.meta == val.meta == {"seed": 3}
    assert est.meta is not data.meta  # copies: editing one part's provenance leaves the other alone


def test_experiment_data_split_without_reference():
    c = record()
    est, val = ExperimentData(c["t"], c["u"], c["y"], TS).split(0.5)
    assert est.r is None and val.r is None
    assert est.n_samples == val.n_samples == 50


@pytest.mark.parametrize("fraction", [0.0, 1.0, 1.5, -0.2, 0.001])
def test_experiment_data_split_needs_samples_in_both_parts(fraction):
    c = record()
    with pytest.raises(InputError, match="fraction"):
        ExperimentData(c["t"], c["u"], c["y"], TS).split(fraction)


def test_experiment_data_stores_float_arrays():
    data = ExperimentData([0, 1, 2], [1, 2, 3], [4, 5, 6], 1.0)
    for column in (data.t, data.u, data.y):
        assert isinstance(column, np.ndarray) and column.dtype == float


def test_closed_loop_on_the_heavier_plant_matches_numpy(reference):
    """Same loop on the 1:3 plant (a different true plant, same compiled rollout)."""
    A, B, C = chain_matrices_by_hand(*chain_vector_to_lists(THESIS_RATIO_1_3.vector(), 2))
    Phi, Gamma = expm_zoh(A, B, TS)
    data = VirtualECP205(THESIS_RATIO_1_3, np.random.default_rng(0), Ts=TS,
                         sensor=SensorSettings(0.0, None)).run_controller(pi_controller(), reference)
    y_ref, u_ref = numpy_closed_loop(Phi, Gamma, C, reference)
    assert relative_max_error(data.y, y_ref) <= 1e-8
    assert relative_max_error(data.u, u_ref) <= 1e-8
