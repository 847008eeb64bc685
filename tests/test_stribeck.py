"""Polynomial and exponential Stribeck fits (thesis 5.4, 5.6.2), the ``stribeck`` study and its CLI.

Reference numbers come from independent computations: ``numpy.polynomial.polynomial.polyfit`` on the
unscaled velocities, an explicit normal-equation covariance, and brute-force maxima on the grid.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.stribeck_fit import (
    approximation_bound,
    fit_exponential,
    fit_exponential_result,
    fit_polynomial,
    fit_polynomial_constrained,
)
from workbench.cli import main
from workbench.errors import InputError
from workbench.plants.stribeck import THESIS_STRIBECK, StribeckParameters, stribeck_curve

V_MAX = 5.37e-3


def _samples(points=400, v_max=V_MAX):
    v = np.linspace(0.0, v_max, points)
    return v, stribeck_curve(v)


@pytest.mark.parametrize("order", [1, 2, 4, 6])
def test_ls_coefficients_match_an_independent_polyfit(order):
    v, f = _samples()
    fit = fit_polynomial(-v, f, order, covariance="classical")  # the sign of v is ignored
    reference = np.polynomial.polynomial.polyfit(v, f, order - 1)
    np.testing.assert_allclose(fit.beta, reference, rtol=1e-7)
    # covariance sigma^2 (A^T A)^-1 from the unscaled normal equations, an independent route
    A = np.vander(v, order, increasing=True)
    residual = f - A @ reference
    sigma2 = residual @ residual / (v.size - order)
    cov = sigma2 * np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(fit.std, np.sqrt(np.diag(cov)), rtol=1e-5)
    assert fit.rms == pytest.approx(np.sqrt(np.mean(residual**2)), rel=1e-7)
    assert fit.names == tuple(f"beta_{i}" for i in range(1, order + 1))
    # a noise-free curve leaves the approximation error, smooth in |v|: not validated, Newey-West std by default
    auto = fit_polynomial(-v, f, order)
    assert not auto.verdict.validated and auto.covariance == "newey-west"
    np.testing.assert_allclose(auto.cov_classical, fit.cov, rtol=1e-12)


def test_noise_free_polynomial_is_recovered_exactly():
    beta = np.array([0.9, -500.0, 1.4e5, -1.2e7])
    v = np.linspace(1e-4, V_MAX, 50)
    f = np.polynomial.polynomial.polyval(v, beta)
    fit = fit_polynomial(v, f, 4)
    np.testing.assert_allclose(fit.beta, beta, rtol=1e-9)
    assert fit.max_error < 1e-12 and fit.rms < 1e-12


def test_delta_s_is_the_largest_absolute_error():
    v, f = _samples()
    fit = fit_polynomial(v, f, 4)
    by_hand = np.max(np.abs(f - np.polynomial.polynomial.polyval(v, fit.beta)))
    assert fit.max_error == pytest.approx(by_hand, rel=1e-9)
    dense = np.linspace(0.0, V_MAX, 7001)
    bound, where = approximation_bound(fit, stribeck_curve, 0.0, V_MAX, 7001)
    errors = np.abs(stribeck_curve(dense) - sum(b * dense**i for i, b in enumerate(fit.beta)))
    assert bound == pytest.approx(errors.max(), rel=1e-9)
    assert where == dense[np.argmax(errors)]
    assert bound >= fit.max_error - 1e-12


@pytest.mark.parametrize("order", [3, 4, 5])
def test_constrained_fit_is_positive_monotone_and_costs_at_least_as_much(order):
    v, f = _samples()
    free = fit_polynomial(v, f, order)
    shaped = fit_polynomial_constrained(v, f, order, positive=True, monotone=True, grid_points=1001)
    grid = np.linspace(0.0, V_MAX, 1001)
    values = np.polynomial.polynomial.polyval(grid, shaped.beta)
    assert values.min() >= -1e-7
    assert np.max(np.diff(values)) <= 1e-7
    assert shaped.cost >= free.cost * (1 - 1e-9)
    assert np.all(np.isnan(shaped.std)) and len(shaped.constraints) == 2


def test_odd_order_needs_the_constraint_even_order_does_not():
    v, f = _samples()
    grid = np.linspace(0.0, V_MAX, 1001)
    assert np.max(np.diff(fit_polynomial(v, f, 3)(grid))) > 0  # order 3 rises again near v_max
    assert fit_polynomial_constrained(v, f, 3, monotone=True).cost > 1.5 * fit_polynomial(v, f, 3).cost
    assert np.max(np.diff(fit_polynomial(v, f, 4)(grid))) <= 0


def test_exponential_nlp_recovers_the_truth_from_noise_free_samples():
    v, f = _samples(200)
    estimate = fit_exponential(v, f)
    np.testing.assert_allclose(estimate.vector()[:4], THESIS_STRIBECK.vector()[:4], rtol=1e-6)


def test_exponential_nlp_from_noisy_samples_within_its_std(rng):
    v, f = _samples(300)
    truth = StribeckParameters(F_S=1.5, F_C=0.4, V_S=2e-3, sigma_S=1.3)
    f = stribeck_curve(v, truth) + 0.01 * rng.standard_normal(v.size)
    result = fit_exponential_result(v, f, initial=THESIS_STRIBECK)
    assert result.success
    x_true = truth.vector()[:4]
    np.testing.assert_allclose(result.x, x_true, rtol=0.05)
    assert np.all(np.abs(result.x - x_true) <= 4 * result.std)


@pytest.mark.parametrize("kwargs, v, f, message", [
    ({"order": 0}, None, None, "order must be in 1..20"),
    ({"order": 21}, None, None, "order must be in 1..20"),
    ({"order": 4}, [1e-3, 2e-3, 3e-3], [1, 1, 1], "need at least as many points"),
    ({"order": 2}, [0, 0, 0, 0], [1, 1, 1, 1], "never leave zero"),
    ({"order": 2}, [0, 1e-3, np.nan], [1, 1, 1], "NaN"),
    ({"order": 3}, [1e-3, 1e-3, -1e-3, 2e-3], [1, 1, 1, 1], "distinct"),
])
def test_bad_input_is_named_in_one_line(kwargs, v, f, message):
    if v is None:
        v, f = _samples(20)
    with pytest.raises(InputError, match=message) as error:
        fit_polynomial(v, f, **kwargs)
    assert "\n" not in str(error.value)


@pytest.fixture(scope="module")
def stribeck_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "stribeck", "--quick", "--out", str(out)]) == 0
    return out / "stribeck"


def test_study_writes_table_5_2_beside_the_thesis(stribeck_quick):
    result = json.loads((stribeck_quick / "result.json").read_text())
    thesis = {"beta_1": 0.92, "beta_2": -516, "beta_3": 1.37e5, "beta_4": -1.24e7}
    for name, value in thesis.items():
        entry = result["tables"]["5.2"][name]["ls_true"]
        assert entry["thesis"] == value
        assert entry["ours"] == pytest.approx(value, rel=0.05)
    assert all(c["passed"] for c in result["checks"]), [c for c in result["checks"] if not c["passed"]]
    assert 5.0e-3 < result["extra"]["range"]["v_max"] < 5.7e-3
    for figure in ("fig_5_10a_stribeck_fits.png", "fig_5_10b_error_vs_order.png"):
        assert (stribeck_quick / figure).stat().st_size > 10_000
    assert (stribeck_quick / "recording.rrd").is_file()


def _write(path, text):
    path.write_text(text)
    return path


def _curve_csv(tmp_path, v_max=V_MAX, points=300):
    v = np.linspace(0.0, v_max, points)
    rows = "\n".join(f"{-float(x)!r},{float(y)!r},7" for x, y in zip(v, stribeck_curve(v)))
    return _write(tmp_path / "curve.csv", "# friction record\nv,f,extra\n" + rows + "\n")


def test_cli_fits_and_writes_json(tmp_path, capsys):
    csv_path = _curve_csv(tmp_path)
    json_path = tmp_path / "out" / "fit.json"
    # the noise-free exponential curve is not a quartic: an estimate, not validated (exit 1)
    assert main(["identify", "stribeck", "--data", str(csv_path), "--order", "4", "--json", str(json_path)]) == 1
    text = capsys.readouterr().out
    assert "beta_4" in text and "Delta_S" in text and "higher --order" in text
    payload = json.loads(json_path.read_text())
    assert not payload["validated"] and not payload["success"] and payload["covariance"] == "newey-west"
    v = np.linspace(0.0, V_MAX, 300)
    reference = np.polynomial.polynomial.polyfit(v, stribeck_curve(v), 3)
    np.testing.assert_allclose([payload["beta"][f"beta_{i}"] for i in range(1, 5)], reference, rtol=1e-7)
    assert set(payload["std"]) == {"beta_1", "beta_2", "beta_3", "beta_4"}
    assert payload["order"] == 4 and payload["range"] == [0.0, pytest.approx(V_MAX)]
    assert payload["rms"] > 0 and payload["max_error"] >= payload["rms"]

    ranged = tmp_path / "ranged.json"
    assert main(["identify", "stribeck", "--data", str(csv_path), "--range", "1e-3:4e-3", "--json", str(ranged)]) == 1
    payload = json.loads(ranged.read_text())
    assert payload["range"] == [1e-3, 4e-3] and payload["order"] == 4
    keep = (v >= 1e-3) & (v <= 4e-3)
    reference = np.polynomial.polynomial.polyfit(v[keep], stribeck_curve(v[keep]), 3)
    np.testing.assert_allclose([payload["beta"][f"beta_{i}"] for i in range(1, 5)], reference, rtol=1e-6)


@pytest.mark.parametrize("content, extra, message", [
    ("v,g\n0,1\n1e-3,0.5\n", [], "lacks column"),
    ("v,f\n0,1\n1e-3,nan\n2e-3,0.5\n", [], "NaN"),
    (None, ["--order", "0"], "--order"),
    (None, ["--order", "21"], "--order"),
    (None, ["--order", "four"], "--order"),
    (None, ["--range", "1e-3"], "--range"),
    (None, ["--range", "a:b"], "--range"),
    (None, ["--range", "3e-3:1e-3"], "VMIN must be below VMAX"),
    (None, ["--range", "1:2"], "no samples"),
    ("v,f\n0,1\n0,1.1\n0,0.9\n0,1\n0,1\n", [], "never leave zero"),
    (None, ["--initial", "J1=1"], "--initial belongs to 'identify torsional'"),
])
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, content, extra, message):
    csv_path = _curve_csv(tmp_path) if content is None else _write(tmp_path / "bad.csv", content)
    json_path = tmp_path / "fit.json"
    code = main(["identify", "stribeck", "--data", str(csv_path), "--json", str(json_path), *extra])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and err.count("\n") == 1, err
    assert not json_path.exists()
    assert [p.name for p in tmp_path.iterdir()] == [csv_path.name]


def test_torsional_rejects_the_stribeck_flags(tmp_path, capsys):
    csv_path = _curve_csv(tmp_path)
    assert main(["identify", "torsional", "--data", str(csv_path), "--order", "3"]) == 2
    assert "identify stribeck" in capsys.readouterr().err


# ---------------------------------------------------------------------------------- verdict on foreign records
def _foreign_curve(v, F_S=35.0, F_C=20.0, V_S=0.02, sigma_S=1.3):
    """Eq. 5.5 written out in numpy, at magnitudes of a large stage (tens of N, cm/s), not the thesis'."""
    return F_C + (F_S - F_C) * np.exp(-(np.abs(v) / V_S) ** sigma_S)


def test_verdict_accepts_the_right_shape_and_rejects_the_wrong_one():
    rng = np.random.default_rng(0)
    beta = np.array([30.0, -400.0, 3000.0])
    accepted, covered = [], []
    for _ in range(60):
        v = rng.uniform(-0.1, 0.1, 200)
        f = np.polynomial.polynomial.polyval(np.abs(v), beta) + 0.5 * rng.standard_normal(v.size)
        fit = fit_polynomial(v, f, 3)
        accepted.append(fit.verdict.validated)
        covered.append(np.abs(fit.beta - beta) <= 2 * fit.std)
    assert np.mean(accepted) >= 0.9  # two checks at alpha = 0.01 each
    assert 0.88 <= np.mean(covered) <= 0.99
    v = rng.uniform(-0.1, 0.1, 300)
    fit = fit_polynomial(v, _foreign_curve(v) + 0.5 * rng.standard_normal(v.size), 2)  # a line through a Stribeck dip
    assert not fit.verdict.validated and fit.verdict.exit_code == 1 and fit.covariance == "newey-west"
    assert any("sorted by |v| are correlated" in w for w in fit.verdict.warnings)
    assert np.all(np.isfinite(fit.std)) and not np.allclose(fit.std, np.sqrt(np.diag(fit.cov_classical)))


def test_verdict_sees_asymmetric_friction_and_lack_of_fit_at_repeated_speeds():
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.1, 0.1, 400)
    f = _foreign_curve(v) + 1.5 * np.sign(v) + 0.3 * rng.standard_normal(v.size)  # +-1.5 N with the direction
    fit = fit_polynomial(v, f, 8)
    assert fit.verdict.checks["residuals_independent_of_direction"] is False
    assert any("asymmetric" in w for w in fit.verdict.warnings)
    speeds = np.repeat(np.linspace(0.004, 0.1, 25), 6)
    f = _foreign_curve(speeds) + 0.05 * rng.standard_normal(speeds.size)
    fit = fit_polynomial(speeds, f, 3)
    assert fit.verdict.checks["fit_at_noise_level"] is False and fit.diagnostics["lack_of_fit_p_value"] < 0.01
    assert fit.diagnostics["direction_p_value"] is None  # one direction only: the check is not run
    fit = fit_polynomial(speeds, np.polynomial.polynomial.polyval(speeds, [20, -50, 90])
                         + 0.05 * rng.standard_normal(speeds.size), 3)
    assert fit.verdict.checks["fit_at_noise_level"] is True
    with pytest.raises(InputError, match="covariance"):
        fit_polynomial(speeds, f, 3, covariance="sandwich")


def test_too_few_points_are_never_validated():
    fit = fit_polynomial([1e-3, 2e-3, 3e-3, 4e-3, 5e-3], [1.0, 0.9, 0.85, 0.8, 0.82], 2)
    assert not fit.verdict.validated and "too few" in fit.verdict.warnings[0]


def test_cli_validated_exit_0_and_overflowing_values_exit_2(tmp_path, capsys):
    rng = np.random.default_rng(2)
    v = rng.uniform(-0.1, 0.1, 250)
    f = np.polynomial.polynomial.polyval(np.abs(v), [30.0, -400.0, 3000.0]) + 0.5 * rng.standard_normal(v.size)
    rows = "\n".join(f"{a!r},{b!r}" for a, b in zip(v.tolist(), f.tolist()))
    csv_path = _write(tmp_path / "stage.csv", "v,f\n" + rows + "\n")
    json_path = tmp_path / "fit.json"
    assert main(["identify", "stribeck", "--data", str(csv_path), "--order", "3", "--json", str(json_path)]) == 0
    payload = json.loads(json_path.read_text())
    assert payload["validated"] and payload["success"] and payload["converged"] and payload["warnings"] == []
    assert payload["covariance"] == "classical" and "verdict: converged and validated" in capsys.readouterr().out
    for bad in ("v,f\n0.01,1\n0.02,1e308\n0.03,1\n0.04,2\n", "v,f\n1e308,1\n0.02,2\n0.03,1\n0.04,2\n"):
        target = tmp_path / "bad.json"
        code = main(["identify", "stribeck", "--data", str(_write(tmp_path / "bad.csv", bad)), "--order", "2",
                     "--json", str(target)])
        err = capsys.readouterr().err
        assert code == 2 and "too large" in err and err.count("\n") == 1, err
        assert not target.exists()
