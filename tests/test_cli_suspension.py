"""``workbench simulate suspension``: JSON output against the library, bad input (exit 2, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.plants.quarter_car import THESIS_CAR
from workbench.road import thesis_road
from workbench.suspension import make_scheme, simulate_suspension


def test_json_matches_a_library_run(tmp_path):
    out = tmp_path / "lq.json"
    assert main(["simulate", "suspension", "--controller", "lq", "--seed", "3", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    scheme = make_scheme("lq")
    run = simulate_suspension(THESIS_CAR, thesis_road(np.random.default_rng(3)), scheme.force_law)
    for window, value in run.window_rms().items():
        assert payload["seat_acceleration"][window] == pytest.approx(value, rel=1e-12)
    assert payload["iso_2631_one_hour_limits"]["0-3.5"] == 0.42 and payload["diverged"] is False


def _road_csv(path, t, v):
    path.write_text("t,zr_dot\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t, v)))
    return path


@pytest.mark.parametrize("flags, message", [
    (["--v-max", "0"], "v-max"),
    (["--v-max", "-1"], "v-max"),
    (["--sprung-mass", "0"], "--sprung-mass must be a finite positive number"),
    (["--seed", "-2"], "seed"),
    (["--controller", "semi"], "controller"),
])
def test_bad_flags(tmp_path, capsys, flags, message):
    out = tmp_path / "out.json"
    argv = ["simulate", "suspension", "--controller", "passive-high", "--json", str(out)] + flags
    if flags[0] == "--controller":
        argv = ["simulate", "suspension", *flags, "--json", str(out)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_bad_road_files(tmp_path, capsys):
    t = np.arange(50000) * 1e-3
    v = 0.01 * np.sin(t)
    nan = _road_csv(tmp_path / "nan.csv", t.tolist(), np.where(np.arange(t.size) == 7, np.nan, v).tolist())
    jitter = _road_csv(tmp_path / "jitter.csv", (t + np.where(np.arange(t.size) == 9, 3e-4, 0)).tolist(), v.tolist())
    for road, message in ((nan, "NaN"), (jitter, "not uniformly sampled")):
        out = tmp_path / "out.json"
        assert main(["simulate", "suspension", "--controller", "lq", "--road", str(road), "--json", str(out)]) == 2
        assert message in capsys.readouterr().err and not out.exists()
    good = _road_csv(tmp_path / "good.csv", t.tolist(), v.tolist())
    out = tmp_path / "good.json"
    assert main(["simulate", "suspension", "--controller", "passive-low", "--road", str(good), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["road"] == {"file": str(good)}


def test_skyhook_controllers_run_from_the_command_line(tmp_path):
    pytest.importorskip("workbench.controllers.skyhook")
    out = tmp_path / "sky.json"
    assert main(["simulate", "suspension", "--controller", "skyhook-forward", "--seed", "1", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["damper"] == "lugre" and not payload["diverged"]
    assert all(0.01 < v < 2.0 for v in payload["seat_acceleration"].values())
