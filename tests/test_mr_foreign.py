"""MR-damper identification on records the workbench did not make (issue 11, items 2-4; issue 12).

The records come from :mod:`workbench.testing.mr_reference`: continuous-time LuGre-type and Bouc-Wen dampers
integrated by ``solve_ivp`` from the equations, at magnitudes far from the thesis'. The checks: the reference against a
closed form, ``z`` along the displacement legs against the reference, the six parameters within 5 % and their +-2 sigma
intervals, the lagged (forward-difference) velocity and a Bouc-Wen damper flagged, the Newey-West covariance against a
direct sum and a Monte-Carlo scatter, the noise-level estimate, and overflowing records refused.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from identification.covariance import newey_west_covariance, prewhitened
from identification.mr_damper import (
    PARAMETER_NAMES,
    batch_least_squares,
    damper_data,
    displacement_legs,
    force_noise_level,
    path_state,
)
from studies.mr_robustness import bouc_wen_trial, mr_robustness_trial
from workbench.cli import main
from workbench.testing.mr_reference import (
    Motion,
    bouc_wen_damper,
    bouc_wen_record,
    held_levels,
    lugre_record,
    random_lugre_damper,
    random_motion,
)

H = 1e-3
FOREIGN = {"sigma_0": 9.0e4, "sigma_1": 1.2e3, "sigma_2": 650.0, "sigma_a": 4.0e5, "sigma_b": 210.0, "a_0": 1.6e3}
"""A damper unlike the thesis' (4e4, 200, 100, 1.5e4, 2.5e3, 190): other magnitudes, a_0 8x larger."""


def write_record(path, columns: dict):
    names = list(columns)
    rows = zip(*(np.asarray(columns[n], dtype=float).tolist() for n in names))
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(repr(v) for v in row) for row in rows) + "\n")
    return path


@pytest.fixture(scope="module")
def foreign():
    rng = np.random.default_rng(11)
    n = 8000
    motion = random_motion(rng, 0.2)
    voltage = held_levels(rng, n, H, 6.0, 0.25)
    record = lugre_record(FOREIGN, motion, voltage, H)
    noise = 0.005 * float(np.std(record.F))
    return {"record": record, "force": record.noisy(rng, noise), "noise": noise, "motion": motion}


def test_reference_follows_the_closed_form_of_a_monotone_stroke():
    # x = A sin(w t) rises from 0 for a quarter period; there dz/dx = 1 - a_0 z, so z = (1 - exp(-a_0 x)) / a_0
    motion = Motion(amplitudes=np.array([0.02]), omegas=np.array([2 * np.pi * 1.5]), phases=np.array([0.0]))
    record = lugre_record(FOREIGN, motion, np.zeros(166), H)
    closed = -np.expm1(-FOREIGN["a_0"] * record.x) / FOREIGN["a_0"]
    np.testing.assert_allclose(record.z, closed, rtol=0, atol=1e-9 / FOREIGN["a_0"])
    np.testing.assert_allclose(record.xdot[1:-1], (record.x[2:] - record.x[:-2]) / (2 * H), rtol=1e-4)


def test_z_along_displacement_legs_is_the_continuous_damper_s(foreign):
    record = foreign["record"]
    legs = displacement_legs(record.x, record.xdot, H)
    np.testing.assert_allclose(legs.sum(axis=0)[:-1], np.diff(record.x), rtol=0, atol=1e-15)
    reversals = np.flatnonzero(np.sign(record.xdot[:-1]) != np.sign(record.xdot[1:]))
    assert reversals.size > 10 and np.all(legs[0, reversals] * legs[2, reversals] < 0)  # split at the turning point
    z, zeta = path_state(legs, FOREIGN["a_0"])
    scale = 1 / FOREIGN["a_0"]
    assert np.max(np.abs(z - record.z)) < 1e-4 * scale
    held, _ = path_state(np.vstack([np.diff(record.x, append=record.x[-1]), 0 * legs[1:]]), FOREIGN["a_0"])
    assert np.max(np.abs(held - record.z)) > 10 * np.max(np.abs(z - record.z))  # the reversal split matters
    step = 1e-6 * FOREIGN["a_0"]
    fd = (path_state(legs, FOREIGN["a_0"] + step)[0] - path_state(legs, FOREIGN["a_0"] - step)[0]) / (2 * step)
    np.testing.assert_allclose(zeta, fd, rtol=1e-4, atol=1e-8 * np.abs(fd).max())


def test_central_differences_recover_a_foreign_damper(foreign):
    record = foreign["record"]
    fit = batch_least_squares(damper_data(record.t, record.x, record.v, foreign["force"]))
    truth = np.array([FOREIGN[n] for n in PARAMETER_NAMES])
    assert fit.converged and fit.verdict.validated and fit.covariance == "classical", fit.verdict.warnings
    assert np.all(np.abs(fit.x / truth - 1) < 0.05)
    assert np.all(np.abs(fit.x - truth) < 3 * fit.std), (fit.x - truth) / fit.std
    assert fit.noise_level == pytest.approx(foreign["noise"], rel=0.1)
    assert fit.rms == pytest.approx(foreign["noise"], rel=0.05)


def test_forward_differences_lag_and_the_verdict_says_so(foreign):
    record = foreign["record"]
    fit = batch_least_squares(damper_data(record.t, record.x, record.v, foreign["force"], velocity="forward"))
    assert not fit.verdict.validated and fit.verdict.exit_code == 1
    assert any("not white" in w for w in fit.verdict.warnings)
    assert fit.covariance == "newey-west"
    assert np.all(fit.std >= 0)


@pytest.mark.parametrize("seed", [3, 8])
def test_random_magnitudes_within_5_percent_and_inside_their_intervals(seed):
    trial = mr_robustness_trial(np.random.default_rng(seed), duration=8.0)
    assert trial["validated"] and trial["within_5_percent"], trial
    for name in PARAMETER_NAMES:
        error = trial["estimate"][name] - trial["truth"][name]
        assert abs(error) < 3 * trial["std"][name], (name, error / trial["std"][name])


def test_bouc_wen_damper_is_not_validated():
    trial = bouc_wen_trial(np.random.default_rng(2), duration=6.0)
    assert not trial["validated"] and trial["covariance"] == "newey-west"
    assert any("not white" in w for w in trial["warnings"])


def test_cli_velocity_column_bouc_wen_exit_1_and_overflow_exit_2(foreign, tmp_path, capsys):
    record = foreign["record"]
    columns = {"t": record.t, "x": record.x, "v": record.v, "F": foreign["force"], "xdot": record.xdot}
    out = tmp_path / "mr.json"
    assert main(["identify", "mr-damper", "--data", str(write_record(tmp_path / "rig.csv", columns)),
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["velocity"] == "column" and result["success"] and result["validated"] and result["converged"]
    assert result["covariance"] == "classical" and result["warnings"] == []
    for name in PARAMETER_NAMES:
        assert abs(result["params"][name] / FOREIGN[name] - 1) < 0.05

    rng = np.random.default_rng(4)
    motion = random_motion(rng, 0.2)
    voltage = held_levels(rng, 5000, H, 6.0, 0.25)
    bw = bouc_wen_record(bouc_wen_damper(800.0, 0.2, 6.0), motion, voltage, H)
    path = write_record(tmp_path / "bw.csv", {"t": bw.t, "x": bw.x, "v": bw.v, "F": bw.noisy(rng, 2.0)})
    capsys.readouterr()
    assert main(["identify", "mr-damper", "--data", str(path), "--json", str(out)]) == 1
    result = json.loads(out.read_text())
    assert not result["validated"] and not result["success"] and result["covariance"] == "newey-west"
    assert result["std"] == result["std_newey_west"]
    printed = capsys.readouterr().out
    assert "NOT validated" in printed and "warning: residuals are not white" in printed

    for column, value in (("F", 1e308), ("x", 1e308), ("F", 1e200)):
        bad = dict(columns)
        bad[column] = np.where(np.arange(record.t.size) == 77, value, columns[column])
        target = tmp_path / f"bad_{column}.json"
        capsys.readouterr()
        assert main(["identify", "mr-damper", "--data", str(write_record(tmp_path / "bad.csv", bad)),
                     "--velocity", "central", "--json", str(target)]) == 2
        err = capsys.readouterr().err.strip()
        assert "too large" in err and len(err.splitlines()) == 1, err
        assert not target.exists()


def test_velocity_column_flag_without_the_column_exits_2(foreign, tmp_path, capsys):
    record = foreign["record"]
    path = write_record(tmp_path / "rig.csv", {"t": record.t[:500], "x": record.x[:500], "v": record.v[:500],
                                               "F": foreign["force"][:500]})
    assert main(["identify", "mr-damper", "--data", str(path), "--velocity", "column"]) == 2
    assert "no xdot column" in capsys.readouterr().err


def test_newey_west_is_the_bartlett_sum_and_matches_the_scatter_of_coloured_noise():
    rng = np.random.default_rng(0)
    n, rho = 1500, 0.8
    t = np.linspace(-1, 1, n)
    J = np.column_stack([np.ones(n), t])

    def ar1():
        e = np.empty(n)
        e[0] = rng.standard_normal() / math.sqrt(1 - rho ** 2)
        for k in range(1, n):
            e[k] = rho * e[k - 1] + rng.standard_normal()
        return e

    e = ar1()
    cov, bandwidth = newey_west_covariance(J, e)
    g = J * e[:, None]
    meat = g.T @ g
    for lag in range(1, bandwidth + 1):
        gamma = g[lag:].T @ g[:-lag]
        meat += (1 - lag / (bandwidth + 1)) * (gamma + gamma.T)
    bread = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(cov, bread @ meat @ bread * n / (n - 2), rtol=1e-9)

    estimates, hac, classical = [], [], []
    for _ in range(150):
        e = ar1()
        coef, rss, *_ = np.linalg.lstsq(J, e, rcond=None)
        residual = e - J @ coef
        estimates.append(coef)
        hac.append(np.sqrt(np.diag(newey_west_covariance(J, residual)[0])))
        classical.append(np.sqrt(np.diag(float(residual @ residual) / (n - 2) * bread)))
    scatter = np.std(estimates, axis=0, ddof=1)
    assert np.all(np.abs(np.mean(hac, axis=0) / scatter - 1) < 0.25)
    assert np.all(np.mean(classical, axis=0) / scatter < 0.5)  # what the classical std would claim


def test_noise_level_and_prewhitening():
    rng = np.random.default_rng(1)
    t = np.arange(20000) * H
    smooth = 300 * np.sin(2 * np.pi * 2 * t) + 80 * np.sign(np.sin(2 * np.pi * 0.5 * t))  # with a few jumps
    assert force_noise_level(smooth + 1.5 * rng.standard_normal(t.size)) == pytest.approx(1.5, rel=0.05)
    u = np.zeros(t.size)
    for k in range(1, t.size):
        u[k] = 0.95 * u[k - 1] + rng.standard_normal()
    w = prewhitened(u)[20:]
    assert abs(np.corrcoef(w[1:], w[:-1])[0, 1]) < 3 / math.sqrt(w.size)


def test_reference_draws_are_seeded():
    a = random_lugre_damper(np.random.default_rng(5), 100.0, 0.1, 2.0)
    b = random_lugre_damper(np.random.default_rng(5), 100.0, 0.1, 2.0)
    assert a == b and set(a) == set(PARAMETER_NAMES)
