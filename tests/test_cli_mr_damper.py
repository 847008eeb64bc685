"""``workbench identify mr-damper`` on a simulated record, and its bad-input handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.plants.mr_damper import PARAMETER_NAMES, THESIS_DAMPER, LuGreDamper

H = 1e-3


def write_record(path, columns: dict):
    names = list(columns)
    rows = zip(*(np.asarray(columns[n], dtype=float).tolist() for n in names))
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(repr(v) for v in row) for row in rows) + "\n")
    return path


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    rng = np.random.default_rng(0)
    n = 4000
    t = np.arange(n) * H
    xdot = 0.06 * np.sin(2 * np.pi * 1.3 * t) + 0.03 * np.sin(2 * np.pi * 3.1 * t + 1)
    voltage = np.repeat(rng.uniform(0, 2.5, n // 200), 200)
    response = LuGreDamper().rollout(xdot, voltage, H)
    force = response.force + rng.normal(0, 1.0, n)
    folder = tmp_path_factory.mktemp("mr")
    return {"t": t, "x": response.x, "v": voltage, "F": force, "folder": folder,
            "path": write_record(folder / "rig.csv", {"t": t, "x": response.x, "v": voltage, "F": force})}


def test_identify_mr_damper_writes_named_estimates_with_std(record, tmp_path, capsys):
    # the workbench's own damper holds the velocity over each sample: forward differences are its velocity
    out = tmp_path / "mr.json"
    assert main(["identify", "mr-damper", "--data", str(record["path"]), "--velocity", "forward",
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["velocity"] == "forward" and result["success"] and result["covariance"] == "classical"
    assert set(result["params"]) == set(PARAMETER_NAMES) == set(result["std"])
    for name in PARAMETER_NAMES:
        true = getattr(THESIS_DAMPER, name)
        assert result["std"][name] > 0
        assert abs(result["params"][name] - true) < 5 * result["std"][name] + 1e-9 * true
    assert result["rms_residual"] == pytest.approx(1.0, rel=0.1)  # the noise level
    printed = capsys.readouterr().out
    assert "sigma_b" in printed and "+-" in printed and "verdict: converged and validated" in printed


def test_default_central_differences_flag_a_held_velocity_record(record, tmp_path, capsys):
    # the default reads x as a continuous motion; a record whose velocity jumps at every sample does not fit it
    out = tmp_path / "mr.json"
    assert main(["identify", "mr-damper", "--data", str(record["path"]), "--json", str(out)]) == 1
    result = json.loads(out.read_text())
    assert result["velocity"] == "central" and not result["validated"] and result["covariance"] == "newey-west"
    assert any("not white" in w for w in result["warnings"])


@pytest.mark.parametrize("columns, fragment", [
    (lambda r: {"t": r["t"], "x": r["x"], "v": r["v"]}, "lacks column(s) F"),
    (lambda r: {"t": r["t"], "x": np.where(np.arange(r["x"].size) == 9, np.nan, r["x"]), "v": r["v"], "F": r["F"]},
     "NaN"),
    (lambda r: {"t": np.where(np.arange(r["t"].size) == 50, r["t"] + 3e-4, r["t"]), "x": r["x"], "v": r["v"],
                "F": r["F"]}, "not uniformly sampled"),
    (lambda r: {"t": r["t"][:20], "x": r["x"][:20], "v": r["v"][:20], "F": r["F"][:20]}, "need at least"),
])
def test_bad_records_exit_2_with_one_line_and_write_nothing(record, tmp_path, capsys, columns, fragment):
    path = write_record(tmp_path / "bad.csv", columns(record))
    out = tmp_path / "mr.json"
    assert main(["identify", "mr-damper", "--data", str(path), "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_json_to_a_folder_and_missing_file_exit_2(record, tmp_path, capsys):
    assert main(["identify", "mr-damper", "--data", str(record["path"]), "--json", str(tmp_path)]) == 2
    assert "--json" in capsys.readouterr().err
    assert main(["identify", "mr-damper", "--data", str(tmp_path / "none.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
