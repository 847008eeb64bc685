"""``workbench tune ift`` as a user runs it: results, defaults, a diverging run, bad input."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json

import numpy as np
import pytest

import identification.ift
from studies.ift_settings import THESIS_INITIAL_RHO, THESIS_ITERATIONS, reference_command
from workbench.cli import main
from workbench.controllers.cgt import GAIN_NAMES, RHO_NAMES, ideal_feedforward_gains
from workbench.plants.torsional import THESIS_RATIO_1_1, TwoMassParameters

FAST = ["--duration", "10", "--iterations", "3"]
OTHER_PLANT = {"J1": 3.0e-3, "C1": 2.0e-3, "J2": 2.5e-3, "C2": 1.5e-3, "K1": 0.6}
# Tables 3.1 and 3.2, column "Initial", typed from the thesis (not from studies.ift_settings)
TABLE_INITIAL = {
    "1:1": {"KP": 0.0, "KI": 0.0, "J1": 5e-3, "C1": 4e-3, "J2": 4e-3, "C2": 3e-3, "K1": 1.0},
    "1:3": {"KP": 0.02, "KI": 0.002, "J1": 5e-3, "C1": 4e-3, "J2": 1.6e-2, "C2": 3e-3, "K1": 1.0},
}


def _tune(tmp_path, *extra, ratio="1:1", method="oracle"):
    out = tmp_path / "ift.json"
    code = main(["tune", "ift", "--ratio", ratio, "--method", method, "--json", str(out), *extra])
    return code, out


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory):
    """Oracle IFT with the safeguards from Table 3.1's initial controller: exit code, JSON, printed text."""
    text = io.StringIO()
    with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
        code, out = _tune(tmp_path_factory.mktemp("oracle"), "--safeguards", *FAST)
    return code, json.loads(out.read_text()), text.getvalue()


def test_thesis_initial_estimates_and_iterations_are_the_tables():
    for ratio, table in TABLE_INITIAL.items():
        assert dict(zip(RHO_NAMES, THESIS_INITIAL_RHO[ratio].tolist())) == pytest.approx(table, abs=0, rel=1e-15)
    assert THESIS_ITERATIONS == {"1:1": 40, "1:3": 70}


def test_reference_command_holds_bounded_levels():
    u = reference_command(np.random.default_rng(1), 25.0, Ts=0.01, amplitude=3.0, hold_time=2.0)
    assert u.shape == (2500,)
    assert np.max(np.abs(u)) <= 3.0
    changes = np.flatnonzero(np.diff(u)) + 1
    assert set(changes) <= set(range(200, 2500, 200)) and len(changes) >= 10
    np.testing.assert_array_equal(u, reference_command(np.random.default_rng(1), 25.0, Ts=0.01, amplitude=3.0))


def test_oracle_with_safeguards_lowers_J_and_writes_every_field(oracle_run):
    code, result, text = oracle_run
    assert code == 0
    assert result["method"] == "oracle" and result["ratio"] == "1:1" and result["status"] == "completed"
    assert result["experiments"] == 3 and len(result["J"]) == 3
    assert result["J"][-1] < 0.5 * result["J"][0]
    assert result["J_best"] == min(result["J"]) == result["J"][result["best_iteration"]]
    assert result["rho_initial"] == pytest.approx(TABLE_INITIAL["1:1"])
    for key in ("rho_final", "rho_best"):
        assert list(result[key]) == list(RHO_NAMES)
    assert result["physical_estimates"] == {name: result["rho_final"][name] for name in TwoMassParameters.names}
    # the final gains are the ideal CGT gains (Property 3.1) of the final physical estimates
    assert list(result["gains_final"]) == list(GAIN_NAMES)
    ideal = ideal_feedforward_gains(TwoMassParameters(**result["physical_estimates"]))
    np.testing.assert_allclose([result["gains_final"][n] for n in GAIN_NAMES[2:]], ideal, rtol=1e-9)
    assert result["gains_final"]["KP"] == result["rho_final"]["KP"]
    assert result["settings"]["safeguards"] == {"project_gains": True, "kp_max": None, "stability_check": True,
                                                "max_relative_step": 0.2, "backoff": True, "backoff_factor": 2.0}
    assert result["rejected"] == [False] * 3 and result["backoffs"] == 0
    assert result["settings"]["iterations"] == 3 and result["settings"]["duration"] == 10.0
    assert result["settings"]["step_size"] == 0.5
    assert result["seed"] == 0 and result["truth"] == THESIS_RATIO_1_1.as_dict()
    progress = [line for line in text.splitlines() if line.startswith("iteration")]
    assert len(progress) == 3 and all("J =" in p and "KP =" in p and "KI =" in p for p in progress)
    assert "status: completed" in text and "N m s/rad" in text and "kg m^2" in text


def test_same_seed_same_run_other_seed_other_run(oracle_run, tmp_path):
    code, out = _tune(tmp_path, "--safeguards", *FAST)
    assert code == 0
    assert json.loads(out.read_text())["J"] == oracle_run[1]["J"]
    code, out = _tune(tmp_path, "--safeguards", "--seed", "7", *FAST)
    assert code == 0 and json.loads(out.read_text())["J"] != oracle_run[1]["J"]


def test_another_plant_and_partial_initial_estimates(tmp_path):
    plant = tmp_path / "plant.json"
    plant.write_text(json.dumps(OTHER_PLANT))
    code, out = _tune(tmp_path, "--plant", str(plant), "--safeguards", "--initial", "KP=0.005, J2=3e-3", *FAST)
    assert code == 0
    result = json.loads(out.read_text())
    assert result["truth"] == OTHER_PLANT and result["settings"]["plant"] == str(plant)
    assert result["rho_initial"] == pytest.approx({**TABLE_INITIAL["1:1"], "KP": 0.005, "J2": 3e-3})
    assert result["status"] == "completed" and result["J"][-1] < result["J"][0]


@pytest.mark.parametrize("ratio, iterations", [("1:1", 40), ("1:3", 70)])
def test_defaults_are_the_thesis_settings(ratio, iterations, tmp_path, monkeypatch):
    """Defaults reach ``tune``: the table's initial estimates, the thesis' iterations, 150 s, step 0.5,
    no safeguards. The run itself is shortened to two iterations of 5 s with the step scaled by 1e-9, so its
    outcome is known by construction: the estimates stay at the table's initial controller, which the command
    has checked to be stable on the plant, every experiment repeats the first, the run completes and exits 0.
    (With the full step these 5 s runs leave the positive range at iteration 1 and exit 1: the diverging case
    is tested on its own below.)"""
    seen = {}
    real = identification.ift.tune

    def shortened(rig, rho0, u_m, settings, truth=None, progress=None):
        seen.update(rho0=np.array(rho0), n=len(u_m), settings=settings, truth=truth)
        negligible = dataclasses.replace(settings, iterations=2, step_size=1e-9 * settings.step_size)
        return real(rig, rho0, u_m[:500], negligible, truth, progress)

    monkeypatch.setattr(identification.ift, "tune", shortened)
    code, out = _tune(tmp_path, ratio=ratio, method="thesis")
    assert dict(zip(RHO_NAMES, seen["rho0"].tolist())) == pytest.approx(TABLE_INITIAL[ratio])
    assert seen["settings"].iterations == iterations and seen["n"] == 15000
    assert seen["settings"].step_size == 0.5 and not seen["settings"].safeguards.any
    assert seen["settings"].method == "thesis" and seen["truth"] is None
    result = json.loads(out.read_text())
    assert result["settings"]["iterations"] == iterations
    assert code == 0 and result["status"] == "completed" and result["rejected"] == [False, False]
    assert result["rho_final"] == pytest.approx(TABLE_INITIAL[ratio], rel=1e-6, abs=1e-9)
    # two experiments of (nearly) the same loop on other noise: the same cost within a few per cent
    assert result["J"][1] == pytest.approx(result["J"][0], rel=0.05)


def test_diverging_run_exits_1_with_its_best_iterate(tmp_path, capsys):
    """The thesis' update as written (no safeguards) from a stable but aggressive PI: with the seed-0
    command the first update drives K1 negative (verified for seeds 0, 1, 2)."""
    code, out = _tune(tmp_path, "--initial", "KP=0.15,KI=0.5", *FAST, method="thesis")
    assert code == 1
    result = json.loads(out.read_text())
    assert result["status"].startswith("diverged")
    assert result["J_best"] is not None and result["rho_best"]["KP"] is not None
    printed = capsys.readouterr().out
    assert "diverged" in printed and "best iterate" in printed


def _assert_rejected(code, out, fragment, capsys):
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err, err
    assert len(err.splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("args, fragment", [
    (["--iterations", "0"], "--iterations"),
    (["--iterations", "-3"], "--iterations"),
    (["--initial", "K2=1"], "K2"),
    (["--initial", "KP=fast"], "KP"),
    (["--initial", "J1=-1e-3"], "J1"),
    (["--initial", "KI=-0.1"], "KI"),
    (["--initial", "KP=0.5"], "KP"),  # a stable-looking guess that destabilises the true loop
    (["--step-size", "0"], "--step-size"),
    (["--duration", "-1"], "--duration"),
    (["--method", "magic"], "--method"),
    (["--ratio", "1:2"], "--ratio"),
])
def test_bad_arguments_exit_2_name_the_field_and_write_nothing(args, fragment, tmp_path, capsys):
    _assert_rejected(*_tune(tmp_path, *args), fragment, capsys)


@pytest.mark.parametrize("content, fragment", [
    (json.dumps({**OTHER_PLANT, "K1": -0.6}), "K1"),
    (json.dumps({**OTHER_PLANT, "C2": 0}), "C2"),
    (json.dumps({k: v for k, v in OTHER_PLANT.items() if k != "J2"}), "missing key(s) J2"),
    (json.dumps({**OTHER_PLANT, "K2": 1.0}), "'K2'"),
    (json.dumps({**OTHER_PLANT, "C1": "small"}), "C1"),
    ("J1 = 3e-3\n", "not JSON"),
    ("[0.003, 0.002]", "JSON object"),
    (None, "no such file"),
])
def test_bad_plant_file_exits_2_names_the_key_and_writes_nothing(content, fragment, tmp_path, capsys):
    plant = tmp_path / "plant.json"
    if content is not None:
        plant.write_text(content)
    _assert_rejected(*_tune(tmp_path, "--plant", str(plant)), fragment, capsys)
