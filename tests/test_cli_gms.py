"""``workbench identify gms`` on a simulated record, and its bad-input handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.plants.friction import THESIS_GMS, simulate_gms_mass

TS = 1e-3


def write_record(path, u, v):
    t = np.arange(u.size) * TS
    path.write_text("t,u,v\n" + "\n".join(f"{a!r},{b!r},{c!r}" for a, b, c in zip(t.tolist(), u.tolist(), v.tolist())))
    return path


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    rng = np.random.default_rng(0)
    u = np.repeat(rng.uniform(-1.2, 1.2, 8), 125)
    v = simulate_gms_mass(THESIS_GMS, 1.0, u, TS).v + 1e-4 * rng.standard_normal(u.size)
    return write_record(tmp_path_factory.mktemp("gms") / "rig.csv", u, v)


def _without_times(result):
    result = dict(result)
    result.pop("wall_time_s")
    result["fits"] = {b: {k: v for k, v in f.items() if k != "wall_time_s"} for b, f in result["fits"].items()}
    return result


def test_identify_gms_writes_parameters_costs_and_verdict(record, tmp_path, capsys):
    out = tmp_path / "gms.json"
    code = main(["identify", "gms", "--data", str(record), "--blocks", "1,2", "--json", str(out), "--seed", "3"])
    result = json.loads(out.read_text())
    # the exit code follows the verdict: 0 only when converged and validated
    assert result["success"] == (result["converged"] and result["validated"])
    assert code == (0 if result["success"] else 1)
    assert result["validated"] == all(result["checks"].values())
    assert len(result["warnings"]) >= sum(not passed for passed in result["checks"].values())
    assert result["chosen_blocks"] in (1, 2) and set(result["cost_per_block_count"]) == {"1", "2"}
    chosen = result["fits"][str(result["chosen_blocks"])]
    assert chosen["params"] == result["params"]
    assert sum(v for k, v in result["params"].items() if k.startswith("alpha_")) == pytest.approx(1.0)
    # the swarm improves on its initial best and never reports a cost it did not reach
    history = chosen["cost_per_iteration"]
    assert np.all(np.diff(history) <= 0) and result["cost"] == pytest.approx(history[-1])
    # the region comes from the record: it holds the estimate
    for name in ("C", "F_C", "V_S", "sigma_S"):
        box = result["search_region"][name]
        assert box["low"] <= result["params"][name] <= box["high"] and box["rule"]
    ratio = result["params"]["F_S"] / result["params"]["F_C"]
    assert result["search_region"]["F_S/F_C"]["low"] <= ratio * (1 + 1e-12) and ratio <= result["search_region"]["F_S/F_C"]["high"] * (1 + 1e-12)
    assert "F_S" in capsys.readouterr().out
    again = tmp_path / "again.json"
    assert main(["identify", "gms", "--data", str(record), "--blocks", "1,2", "--json", str(again), "--seed", "3"]) == code
    assert _without_times(json.loads(again.read_text())) == _without_times(result)  # same seed, same result


@pytest.mark.parametrize("bounds, fragment", [
    ("F_X=1:2", "unknown parameter 'F_X'"), ("F_C=2:1", "LO must be below HI"), ("F_C=a:2", "expected numbers"),
    ("F_C=-1:2", "outside the physical range"), ("sigma_S=0.5:20", "outside the physical range"),
    ("F_S/F_C=0.5:2", "outside the physical range"), ("F_S=1:2", "unknown parameter 'F_S'"),
    ("F_C", "expected NAME=LO:HI"), ("k=1:10,k=2:20", "given twice"),
])
def test_bad_bounds_exit_2_before_any_work(record, tmp_path, bounds, fragment, capsys):
    out = tmp_path / "gms.json"
    assert main(["identify", "gms", "--data", str(record), "--json", str(out), "--bounds", bounds]) == 2
    err = capsys.readouterr().err
    assert fragment in err and "--bounds" in err and not out.exists()


def test_bounds_override_the_record_region(record, tmp_path):
    out = tmp_path / "gms.json"
    main(["identify", "gms", "--data", str(record), "--blocks", "1", "--json", str(out), "--bounds",
          "F_C=0.3:0.31,k=2e3:3e3", "--zoom", "0"])
    result = json.loads(out.read_text())
    assert result["search_region"]["F_C"]["low"] == 0.3 and result["search_region"]["F_C"]["rule"] == "given by --bounds"
    assert 0.3 <= result["params"]["F_C"] <= 0.31 and 2e3 <= result["params"]["k_1"] <= 3e3
    # the true F_C (0.2) is outside: the estimate sits on the edge, which fails validation with a hint
    assert not result["validated"] and any("--bounds" in w for w in result["warnings"])


def test_a_record_too_long_for_the_time_limit_is_refused_before_any_work(record, tmp_path, capsys):
    out = tmp_path / "gms.json"
    assert main(["identify", "gms", "--data", str(record), "--json", str(out), "--max-seconds", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "decimate" in err and "would take about" in err and not out.exists()


def test_the_estimate_refuses_two_million_rows_by_default():
    from identification.gms_fisher import estimated_seconds

    # 200 s at 10 kHz, the default block counts and swarm: far beyond the default limit of 900 s
    assert estimated_seconds(2_000_000, 10, range(1, 7), "pso", 50, 50, 1) > 900
    # a 2 s record at 1 kHz with 1-4 blocks: seconds
    assert estimated_seconds(2000, 10, range(1, 5), "pso", 50, 50, 1) < 10


@pytest.mark.parametrize("argv, fragment", [
    (["--blocks", "11"], "--blocks"), (["--blocks", "x"], "--blocks"), (["--mass", "0"], "--mass"),
    (["--substeps", "0"], "--substeps"), (["--zoom", "-1"], "--zoom"), (["--max-seconds", "0"], "--max-seconds"),
])
def test_bad_arguments_exit_2(record, tmp_path, argv, fragment, capsys):
    out = tmp_path / "gms.json"
    assert main(["identify", "gms", "--data", str(record), "--json", str(out)] + argv) == 2
    assert fragment in capsys.readouterr().err and not out.exists()


def test_record_that_never_reverses_or_lacks_v(tmp_path, capsys):
    u = np.full(200, 1.0)
    one_way = write_record(tmp_path / "oneway.csv", u, np.linspace(0, 0.1, 200))
    assert main(["identify", "gms", "--data", str(one_way), "--blocks", "1"]) == 2
    assert "never reverses" in capsys.readouterr().err
    missing = tmp_path / "missing.csv"
    missing.write_text("t,u,y\n" + "\n".join(f"{i * TS},0,0" for i in range(100)))
    assert main(["identify", "gms", "--data", str(missing)]) == 2
    assert "lacks column(s) v" in capsys.readouterr().err


@pytest.mark.parametrize("plant, flags, fragment", [
    ("gms", ["--order", "3"], "--order belongs to 'identify stribeck'"),
    ("gms", ["--initial", "J1=1"], "--initial belongs to 'identify torsional'"),
    ("stribeck", ["--blocks", "3"], "--blocks belongs to 'identify gms'"),
    ("torsional", ["--mass", "2"], "--mass belongs to 'identify gms'"),
    ("stribeck", ["--solver", "ipopt"], "--solver belongs to 'identify gms'"),
    ("torsional", ["--method", "nlp"], "--method belongs to 'identify gms'"),
])
def test_flags_of_another_plant_are_rejected(record, tmp_path, plant, flags, fragment, capsys):
    out = tmp_path / "x.json"
    assert main(["identify", plant, "--data", str(record), "--json", str(out)] + flags) == 2
    assert fragment in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("method", ["nlp", "pso+nlp"])
def test_nlp_methods_report_hybrid_cost_and_cramer_rao_bounds(record, tmp_path, method, capsys):
    out = tmp_path / f"{method}.json"
    code = main(["identify", "gms", "--data", str(record), "--blocks", "1", "--method", method, "--json", str(out)])
    result = json.loads(out.read_text())
    assert code == (0 if result["success"] else 1)
    assert result["method"] == method and set(result["cost_per_block_count"]) == {"1"}
    assert set(result["identifiability"]["crb_std"]) == set(result["params"])
    # the bounds are given as valid only when the residuals are white and independent of the input
    residual_tests = result["checks"]["residuals_white"] and result["checks"]["residuals_independent_of_input"]
    assert result["crb_std_valid"] <= residual_tests
    assert (result["crb_std"] is not None) == result["crb_std_valid"]
    assert result["identifiability"]["noise_std"] == pytest.approx(np.sqrt(result["cost"]))
    # the reported cost is the hybrid model's, recomputed here from the file and the parameters
    from workbench.io import load_csv
    from workbench.plants.friction import GMSParameters
    data = load_csv(record, columns=("t", "u", "v"))
    v = simulate_gms_mass(GMSParameters.from_vector(list(result["params"].values())), 1.0, data.u, data.Ts).v
    assert result["cost"] == pytest.approx(float(np.mean((v - data.y) ** 2)), rel=1e-9)
    text = capsys.readouterr().out
    assert "hybrid model" in text and "Cramer-Rao" in text and "+-" in text


def test_unknown_method_exits_2(record, tmp_path, capsys):
    out = tmp_path / "x.json"
    assert main(["identify", "gms", "--data", str(record), "--method", "ipopt", "--json", str(out)]) == 2
    assert "--method" in capsys.readouterr().err and not out.exists()


def test_nlp_with_the_ipopt_solver(record, tmp_path, capsys):
    out = {solver: tmp_path / f"{solver}.json" for solver in ("lm", "ipopt")}
    codes = {solver: main(["identify", "gms", "--data", str(record), "--blocks", "1", "--method", "nlp", "--solver",
                           solver, "--json", str(path)]) for solver, path in out.items()}
    results = {solver: json.loads(path.read_text()) for solver, path in out.items()}
    ipopt = results["ipopt"]
    assert codes["ipopt"] == (0 if ipopt["success"] else 1)
    assert ipopt["solver"] == "ipopt" and ipopt["fits"]["1"]["solver"] == "ipopt" and results["lm"]["solver"] == "lm"
    assert "(solver ipopt)" in capsys.readouterr().out
    # the reported cost is the hybrid model's, as for the LM route
    from workbench.io import load_csv
    from workbench.plants.friction import GMSParameters
    data = load_csv(record, columns=("t", "u", "v"))
    v = simulate_gms_mass(GMSParameters.from_vector(list(ipopt["params"].values())), 1.0, data.u, data.Ts).v
    assert ipopt["cost"] == pytest.approx(float(np.mean((v - data.y) ** 2)), rel=1e-9)


@pytest.mark.parametrize("argv, fragment", [
    (["--solver", "ipopt"], "--solver applies to --method nlp or pso+nlp only"),
    (["--method", "nlp", "--solver", "bfgs"], "--solver"),
])
def test_bad_solver_exits_2(record, tmp_path, argv, fragment, capsys):
    out = tmp_path / "x.json"
    assert main(["identify", "gms", "--data", str(record), "--blocks", "1", "--json", str(out)] + argv) == 2
    assert fragment in capsys.readouterr().err and not out.exists()
