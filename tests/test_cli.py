"""The ``workbench`` command as a user runs it: studies, identification from CSV, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies import REGISTRY
from workbench.cli import main
from workbench.errors import EXIT_INTERNAL
from workbench.experiment import SensorSettings, VirtualECP205
from workbench.io import write_csv
from workbench.plants.torsional import THESIS_RATIO_1_1, TwoMassParameters
from workbench.recording import read_summary
from workbench.signals import gaussian_plus_steps

BIG_RIG = TwoMassParameters(J1=2.4e-2, C1=1.3e-2, J2=5.0e-2, C2=9.0e-3, K1=0.05)


def _record(params, seed, duration=40.0, scale=1.0, noise=0.01):
    rng = np.random.default_rng(seed)
    u = scale * gaussian_plus_steps(rng, duration, 0.01, 0.02, 0.03, 4.0)
    return VirtualECP205(params, rng, sensor=SensorSettings(noise, None)).run(u)


@pytest.fixture(scope="module")
def pem_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "pem", "--quick", "--seed", "3", "--out", str(out)]) == 0
    return out


def test_list_names_every_study_and_its_tables(capsys):
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    for info in REGISTRY.values():
        assert info.name in text
        for item in info.regenerates:
            assert item in text


def test_reproduce_pem_writes_result_table_figures_recording(pem_quick):
    folder = pem_quick / "pem"
    result = json.loads((folder / "result.json").read_text())
    for table, truth in (("3.1", THESIS_RATIO_1_1), ("3.2", None)):
        for row in TwoMassParameters.names:
            for column in ("open_loop_mean", "open_loop_std"):
                entry = result["tables"][table][row][column]
                assert set(entry) == {"thesis", "ours"}
                assert isinstance(entry["ours"], float)
    # Our means were computed from virtual rigs whose truth is the thesis' mean: they agree closely.
    for row in TwoMassParameters.names:
        ours = result["tables"]["3.1"][row]["open_loop_mean"]["ours"]
        assert ours == pytest.approx(THESIS_RATIO_1_1.as_dict()[row], rel=0.02)
    assert result["seed"] == 3 and result["quick"] is True
    assert {"casadi", "numpy", "rerun-sdk"} <= set(result["versions"])
    assert all(c["passed"] for c in result["checks"])
    assert "Table 3.1" in (folder / "table.md").read_text()
    for figure in ("fig_3_7_excitation.png", "fig_3_8_bode.png"):
        assert (folder / figure).stat().st_size > 10_000
    summary = read_summary(folder / "recording.rrd")
    n = int(round(30.0 / 0.01))
    assert summary["/pem/ratio_1_1/trial_0/velocity"] == n
    assert summary["/pem/ratio_1_3/trial_2/input"] == n
    assert summary["/pem/ratio_1_1/estimate_over_truth"] == 3
    assert not [p for p in pem_quick.iterdir() if p.name.startswith(".")], "temporary folders left behind"


def test_same_seed_same_tables_other_seed_other_tables(pem_quick, tmp_path):
    assert main(["reproduce", "pem", "--quick", "--seed", "3", "--out", str(tmp_path / "a")]) == 0
    assert main(["reproduce", "pem", "--quick", "--seed", "4", "--out", str(tmp_path / "b")]) == 0
    first = json.loads((pem_quick / "pem" / "result.json").read_text())["tables"]
    again = json.loads((tmp_path / "a" / "pem" / "result.json").read_text())["tables"]
    other = json.loads((tmp_path / "b" / "pem" / "result.json").read_text())["tables"]
    assert again == first
    assert other != first


def test_failed_rerun_keeps_the_previous_result(tmp_path, monkeypatch):
    import studies.pem

    assert main(["reproduce", "pem", "--quick", "--out", str(tmp_path)]) == 0
    before = (tmp_path / "pem" / "result.json").read_bytes()

    def broken(context):
        (context.folder / "half.png").write_bytes(b"x")
        raise RuntimeError("interrupted")

    monkeypatch.setattr(studies.pem, "run", broken)
    monkeypatch.setenv("WORKBENCH_LOG_DIR", str(tmp_path.parent / "crash-logs"))
    assert main(["reproduce", "pem", "--quick", "--out", str(tmp_path)]) == EXIT_INTERNAL
    assert (tmp_path / "pem" / "result.json").read_bytes() == before
    assert not (tmp_path / "pem" / "half.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pem"]


@pytest.mark.parametrize("argv, fragment", [
    (["reproduce", "nosuchstudy"], "unknown study"),
    (["reproduce", "pem", "--seed", "-1"], "--seed"),
    (["reproduce", "pem", "--seed", "abc"], "--seed"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_reproduce_arguments_exit_2_and_write_nothing(argv, fragment, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(argv + ["--out", str(out)] if argv[0] == "reproduce" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_identify_a_rig_ten_times_larger_than_the_thesis(tmp_path, capsys):
    data = _record(BIG_RIG, seed=5, scale=10.0, noise=0.01)
    csv_path, json_path = tmp_path / "rig.csv", tmp_path / "est.json"
    write_csv(csv_path, data)
    argv = ["identify", "torsional", "--data", str(csv_path), "--json", str(json_path), "--plot", str(tmp_path / "fig")]
    assert main(argv) == 0
    assert (tmp_path / "fig_compare.png").stat().st_size > 10_000
    assert (tmp_path / "fig_residuals.png").stat().st_size > 10_000
    estimate = json.loads(json_path.read_text())
    assert estimate["success"] is True
    assert set(estimate["params"]) == set(TwoMassParameters.names)
    for name, true_value in BIG_RIG.as_dict().items():
        assert abs(estimate["params"][name] - true_value) <= 4 * estimate["std"][name], name
    assert 90 < estimate["fit_percent"] <= 100
    assert "J1" in capsys.readouterr().out


def test_identify_reports_non_convergence_without_estimates(tmp_path, capsys):
    data = _record(THESIS_RATIO_1_1, seed=1, duration=20.0)
    csv_path, json_path = tmp_path / "rig.csv", tmp_path / "est.json"
    write_csv(csv_path, data)
    # A far-off user start with one evaluation: neither start can converge.
    code = main(["identify", "torsional", "--data", str(csv_path), "--json", str(json_path), "--max-nfev", "1",
                 "--initial", "J1=1,C1=1,J2=1,C2=1,K1=1"])
    assert code == 1
    out = capsys.readouterr().out
    assert "FAILED" in out and "rel. std" not in out
    estimate = json.loads(json_path.read_text())
    assert estimate["success"] is False and estimate["params"] is None and estimate["message"]


def _write(path, text):
    path.write_text(text)
    return path


def _good_rows(n=200):
    t = np.arange(n) * 0.01
    return [f"{float(ti)!r},{float(np.sin(ti))!r},{float(np.cos(ti))!r}" for ti in t]


@pytest.mark.parametrize("name, body, fragment", [
    ("missing_column", "t,u\n" + "\n".join(f"{i * 0.01},1" for i in range(200)), "lacks column(s) y"),
    ("nan", "t,u,y\n" + "\n".join(_good_rows()[:50] + ["0.5,nan,1"] + _good_rows()[51:]), "NaN or inf"),
    ("inf", "t,u,y\n" + "\n".join(_good_rows()[:50] + ["0.5,1,inf"] + _good_rows()[51:]), "NaN or inf"),
    ("text", "t,u,y\n" + "\n".join(_good_rows()[:50] + ["0.5,abc,1"] + _good_rows()[51:]), "not a number"),
    ("not_increasing", "t,u,y\n" + "\n".join(_good_rows()[:50] + ["0.3,1,1"] + _good_rows()[51:]), "not increasing"),
    ("non_uniform", "t,u,y\n" + "\n".join(_good_rows()[:50] + ["0.505,1,1"] + _good_rows()[51:]), "not uniformly sampled"),
    ("too_few", "t,u,y\n" + "\n".join(_good_rows(20)), "samples"),
    ("empty", "", "empty"),
])
def test_bad_csv_exits_2_with_one_line_and_writes_nothing(name, body, fragment, tmp_path, capsys):
    csv_path = _write(tmp_path / f"{name}.csv", body)
    json_path = tmp_path / "est.json"
    assert main(["identify", "torsional", "--data", str(csv_path), "--json", str(json_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err, err
    assert len(err.splitlines()) == 1
    assert not json_path.exists()


@pytest.mark.parametrize("initial, fragment", [
    ("J1=-1", "J1"),
    ("K1=0", "K1"),
    ("J3=1", "J3"),
    ("C1=abc", "C1"),
])
def test_bad_initial_guess_exits_2(initial, fragment, tmp_path, capsys):
    csv_path = tmp_path / "rig.csv"
    write_csv(csv_path, _record(THESIS_RATIO_1_1, seed=2, duration=5.0))
    json_path = tmp_path / "est.json"
    assert main(["identify", "torsional", "--data", str(csv_path), "--json", str(json_path), "--initial", initial]) == 2
    assert fragment in capsys.readouterr().err
    assert not json_path.exists()


def test_missing_data_file_exits_2(tmp_path, capsys):
    assert main(["identify", "torsional", "--data", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
