"""Torsional PEM on records the workbench did not make (issue 11, items 3 and 4).

Records come from :mod:`workbench.testing.torsional_reference`, an N-mass chain written from the
equations with scipy and integrated exactly for the record's inter-sample input, with plants drawn
far from the thesis' ECP 205 (inertias 1e-4..1 kg m^2, resonances 10..300 rad/s). A well-specified
record must be validated with the truth inside its reported std; a record of another inter-sample
input, or of a three-disk chain, must not be validated and must say what to try. The coverage of
+-2 std over many draws per case is measured by the study ``identification-robustness``
(docs/torsional-identification.md); here a few draws.
"""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
import scipy.signal as ss

from identification.pem import PEMSettings, _residual_function, discrete_matrices, pem
from identification.covariance import newey_west_covariance as hac_covariance
from identification.two_mass import identify_two_mass
from studies.torsional_robustness import torsional_robustness_trial
from workbench.cli import main
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.io import write_csv
from workbench.plants.torsional import TwoMassParameters, two_mass_model
from workbench.testing import torsional_reference as ref

NAMES = TwoMassParameters.names


def _data(record):
    return ExperimentData(record.t, record.u, record.y, record.Ts)


@pytest.fixture(scope="module")
def foreign():
    """A drawn rig (seeded), and its records with a held and with a linearly interpolated input."""
    rng = np.random.default_rng(11)
    chain, Ts = ref.draw_two_mass(rng)
    records = {hold: ref.foreign_record(np.random.default_rng(12), chain, Ts, intersample=hold) for hold in ("zoh", "foh")}
    three = ref.foreign_record(np.random.default_rng(12), ref.three_mass_like(rng, chain), Ts)
    return chain, Ts, records, three


# ---------------------------------------------------------------------------------------------
# the independent simulator against other integrators
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_reference_simulator_agrees_with_solve_ivp(hold):
    rng = np.random.default_rng(3)
    chain, Ts = ref.draw_two_mass(rng)
    three = ref.three_mass_like(rng, chain)
    for plant in (chain, three):
        u = ref.excitation(rng, 150, Ts, 1.0, 20 * Ts)
        y = ref.simulate_chain(plant, u, Ts, hold)
        y_ode = ref.simulate_chain_ode(plant, u, Ts, hold)
        assert np.max(np.abs(y - y_ode)) <= 1e-8 * np.max(np.abs(y))


def test_reference_foh_is_python_control_forced_response():
    rng = np.random.default_rng(4)
    chain, Ts = ref.draw_two_mass(rng)
    A, B, C = ref.chain_state_space(chain)
    u = ref.excitation(rng, 400, Ts, 1.0, 30 * Ts)
    response = control.forced_response(control.ss(A, B, C, 0), np.arange(u.size) * Ts, u)
    y = ref.simulate_chain(chain, u, Ts, "foh")
    assert np.max(np.abs(response.outputs - y)) <= 1e-9 * np.max(np.abs(y))


def test_reference_rejects_bad_input():
    chain = ref.Chain((1.0, 1.0), (0.1, 0.1), (0.5,))
    with pytest.raises(InputError, match="intersample"):
        ref.simulate_chain(chain, np.ones(10), 0.01, "cubic")
    with pytest.raises(InputError, match="Ts"):
        ref.simulate_chain(chain, np.ones(10), 0.0)
    with pytest.raises(InputError, match="chain"):
        ref.Chain((1.0, -1.0), (0.1, 0.1), (0.5,))


# ---------------------------------------------------------------------------------------------
# the library's FOH discretisation and its exact Jacobian
# ---------------------------------------------------------------------------------------------

def test_foh_discretisation_matches_scipy_cont2discrete():
    """scipy's ``cont2discrete(method='foh')`` has the same causal form (Phi, Gamma0 - Lambda + Phi Lambda, C, D + C Lambda)."""
    rng = np.random.default_rng(5)
    model = two_mass_model()
    for _ in range(3):
        chain, Ts = ref.draw_two_mass(rng)
        p = np.array([chain.two_mass_dict()[k] for k in NAMES])
        A, B, C = ref.chain_state_space(chain)
        phi_s, gamma_s, c_s, d_s, _ = ss.cont2discrete((A, B, C, np.zeros((1, 1))), Ts, method="foh")
        phi, gamma, c, d = (np.array(m) for m in discrete_matrices(model, Ts, "foh", p))
        scale = np.max(np.abs(gamma_s))
        np.testing.assert_allclose(phi, phi_s, atol=1e-11)
        np.testing.assert_allclose(gamma, gamma_s, atol=1e-10 * scale)
        np.testing.assert_allclose(c, c_s, atol=0)
        np.testing.assert_allclose(d, d_s, atol=1e-10 * scale)


def test_foh_residual_jacobian_matches_central_differences(foreign):
    _, Ts, records, _ = foreign
    data = _data(records["foh"])
    n = 600
    fun = _residual_function(two_mass_model(), Ts, n, "output-error", True, "foh")
    p = np.array([records["foh"].chain.two_mass_dict()[k] for k in NAMES])
    z0 = np.concatenate([np.log(p * np.array([1.1, 0.9, 1.05, 1.2, 0.95])), [0.3, 1e-3 * p[0], -0.2]])
    u, y = data.u[None, :n], data.y[None, :n]
    jac = np.array(fun(z0, u, y)[1])
    e = lambda z: np.array(fun(z, u, y)[0]).ravel()
    for i in range(z0.size):
        dz = np.zeros(z0.size)
        dz[i] = 1e-6 * max(1.0, abs(z0[i]))
        fd = (e(z0 + dz) - e(z0 - dz)) / (2 * dz[i])
        assert np.max(np.abs(jac[:, i] - fd)) <= 1e-6 * max(np.max(np.abs(fd)), 1e-12), i


# ---------------------------------------------------------------------------------------------
# verdicts on foreign records
# ---------------------------------------------------------------------------------------------

def _z(result, chain):
    truth = np.array([chain.two_mass_dict()[k] for k in NAMES])
    return (result.x - truth) / result.std


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_well_specified_foreign_record_is_validated_and_covered(foreign, hold):
    chain, _, records, _ = foreign
    result, _ = identify_two_mass(_data(records[hold]), settings=PEMSettings(intersample=hold))
    assert result.converged and result.validated and result.success, result.warnings
    assert result.covariance == "classical"
    assert result.noise_level["passed"]
    assert np.max(np.abs(_z(result, chain))) < 3.0, _z(result, chain)


def test_wrong_intersample_assumption_is_not_validated_and_says_foh(foreign):
    chain, _, records, _ = foreign
    result, _ = identify_two_mass(_data(records["foh"]), settings=PEMSettings(intersample="zoh"))
    assert result.converged and not result.validated and not result.success
    assert any("--intersample foh" in w for w in result.warnings), result.warnings
    assert result.covariance.startswith("robust")
    payload = result.to_json()
    assert payload["success"] is False and payload["validated"] is False and payload["converged"] is True
    assert payload["std_covariance"].startswith("robust")


def test_three_mass_chain_fitted_as_two_masses_is_not_validated(foreign):
    _, _, _, three = foreign
    result, _ = identify_two_mass(_data(three))
    assert result.converged and not result.validated
    assert any("masses" in w for w in result.warnings), result.warnings


@pytest.mark.parametrize("case, validated", [("well-specified", True), ("three-mass", False)])
def test_robustness_trial_reports_its_draw(case, validated):
    trial = torsional_robustness_trial(np.random.default_rng([7, 1]), case)
    assert set(trial) >= {"truth", "estimate", "std", "validated", "warnings", "wall_time", "case"}
    assert trial["validated"] is validated, trial["warnings"]
    assert trial["wall_time"] > 0
    if case == "well-specified":
        assert sum(trial["within_2_std"].values()) >= 4
    again = torsional_robustness_trial(np.random.default_rng([7, 1]), case)
    assert again["estimate"] == trial["estimate"]  # seeded: the same draw gives the same result


def test_robustness_trial_rejects_unknown_case():
    with pytest.raises(InputError, match="case"):
        torsional_robustness_trial(np.random.default_rng(0), "four-mass")


# ---------------------------------------------------------------------------------------------
# the command: exit codes follow the verdict
# ---------------------------------------------------------------------------------------------

def _csv(tmp_path, record, name):
    path = tmp_path / f"{name}.csv"
    write_csv(path, _data(record))
    return path


def test_cli_exit_codes_follow_the_verdict(foreign, tmp_path, capsys):
    _, _, records, three = foreign
    cases = [(records["foh"], ["--intersample", "zoh"], 1, "--intersample foh"),
             (records["foh"], ["--intersample", "foh"], 0, None),
             (three, [], 1, "masses")]
    for k, (record, flags, code, hint) in enumerate(cases):
        csv_path, json_path = _csv(tmp_path, record, f"r{k}"), tmp_path / f"r{k}.json"
        assert main(["identify", "torsional", "--data", str(csv_path), "--json", str(json_path), *flags]) == code
        payload = json.loads(json_path.read_text())
        assert {"converged", "validated", "success", "warnings", "std_covariance"} <= set(payload)
        assert payload["success"] is (code == 0) and payload["validated"] is (code == 0)
        assert payload["converged"] is True and payload["params"] is not None
        out = capsys.readouterr().out
        if hint:
            assert any(hint in w for w in payload["warnings"]) and "NOT validated" in out
        else:
            assert payload["warnings"] == [] or all("poorly" in w for w in payload["warnings"])
            assert payload["std_covariance"] == "classical"


def test_cli_rejects_unknown_intersample(tmp_path, capsys, foreign):
    csv_path = _csv(tmp_path, foreign[2]["zoh"], "r")
    assert main(["identify", "torsional", "--data", str(csv_path), "--intersample", "cubic"]) == 2
    assert "--intersample" in capsys.readouterr().err


def test_settings_reject_unknown_intersample():
    with pytest.raises(InputError, match="intersample"):
        PEMSettings(intersample="cubic")
    with pytest.raises(InputError, match="alpha"):
        PEMSettings(alpha=1.5)


# ---------------------------------------------------------------------------------------------
# the sandwich covariance against closed forms
# ---------------------------------------------------------------------------------------------

def _ar1(rng, n, rho):
    w = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = w[0] / np.sqrt(1 - rho**2)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + w[k]
    return x


def test_sandwich_covariance_matches_the_exact_covariance_under_ar1_errors():
    """OLS with a fixed AR(1) regressor and AR(1) errors: the exact covariance is
    ``(X'X)^-1 X' Sigma X (X'X)^-1`` with ``Sigma_ij = rho^|i-j| / (1 - rho^2)``. The Newey-West
    estimate averages to it within 20 % (Bartlett's known small downward bias); the classical one is
    less than 60 % of it."""
    rng = np.random.default_rng(0)
    n, rho = 2000, 0.6
    X = np.column_stack([np.ones(n), _ar1(rng, n, rho)])
    i = np.arange(n)
    sigma = rho ** np.abs(i[:, None] - i[None, :]) / (1 - rho**2)
    bread = np.linalg.inv(X.T @ X)
    exact = np.diag(bread @ X.T @ sigma @ X @ bread)
    robust, classical = [], []
    for _ in range(100):
        e = _ar1(rng, n, rho)
        r = e - X @ (bread @ X.T @ e)
        cov, bandwidth = hac_covariance(-X, r)  # residual y - X b: its Jacobian is -X
        assert bandwidth >= 5
        robust.append(np.diag(cov))
        classical.append(np.diag(bread) * (r @ r) / (n - 2))
    ratio_robust = np.mean(robust, axis=0) / exact
    ratio_classical = np.mean(classical, axis=0) / exact
    assert np.all((ratio_robust > 0.8) & (ratio_robust < 1.1)), ratio_robust
    assert np.all(ratio_classical < 0.6), ratio_classical


def test_sandwich_equals_classical_for_white_residuals_and_explicit_lag():
    rng = np.random.default_rng(1)
    n = 4000
    X = np.column_stack([np.ones(n), rng.standard_normal(n)])
    e = rng.standard_normal(n)
    cov0, L = hac_covariance(X, e, bandwidth=0)
    assert L == 0
    np.testing.assert_allclose(cov0, np.linalg.inv(X.T @ X) @ (X.T * e**2) @ X @ np.linalg.inv(X.T @ X) * n / (n - 2),
                               rtol=1e-10)
    cov, _ = hac_covariance(X, e)
    np.testing.assert_allclose(np.diag(cov), np.diag(np.linalg.inv(X.T @ X)) * np.mean(e**2), rtol=0.15)


def test_pem_robust_std_is_reported_beside_the_classical(foreign):
    _, _, records, _ = foreign
    result = pem(two_mass_model(), _data(records["zoh"]), np.array(
        [records["zoh"].chain.two_mass_dict()[k] for k in NAMES]) * 1.05)
    assert result.converged
    ratio = result.std_robust / result.std_classical
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio  # white residuals: the two agree
