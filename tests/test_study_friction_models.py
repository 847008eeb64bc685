"""``workbench reproduce friction-models --quick`` end to end, and verdicts against closed-form reasoning."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.friction_models import MODELS, PROPERTIES, THESIS_TABLE_2_2, loop_area, static_loop_area_closed_form
from workbench.cli import main
from workbench.plants.stribeck import THESIS_STRIBECK, stribeck_curve


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "friction-models", "--quick", "--out", str(out)]) == 0
    return out / "friction-models"


def test_table_2_2_written_with_thesis_marks(quick):
    result = json.loads((quick / "result.json").read_text())
    table = result["tables"]["2.2"]
    assert table["Stribeck"]["GMS"]["thesis"] == "o" and table["Stribeck"]["GMS"]["ours"] in ("o", "-")
    for prop in PROPERTIES:
        for model in MODELS:
            assert table[prop][model]["thesis"] == THESIS_TABLE_2_2[prop][model]
            assert table[prop][model]["ours"] in ("o", "-")
    for name in ("fig_2_11_gms", "property_experiments"):
        assert (quick / f"{name}.png").stat().st_size > 10_000
    assert (quick / "table.md").exists()


def test_verdicts_against_closed_form(quick):
    result = json.loads((quick / "result.json").read_text())
    table, extra = result["tables"]["2.2"], result["extra"]
    s = THESIS_STRIBECK
    # LuGre's steady friction is s(v) sgn(v) (sigma_V = 0): so its Stribeck drop equals s(0.1 V_S) - s(5 V_S)
    steady = extra["steady_friction"]["LuGre"]
    for level in ("20.0", "5.0", "1.0"):
        assert steady[level] == pytest.approx(float(stribeck_curve(float(level) * s.V_S)), abs=1e-5)
    assert table["Stribeck"]["LuGre"]["ours"] == "o"
    # Dahl (eq. 2.63) slides at F_C whatever the speed: no Stribeck drop
    assert all(v == pytest.approx(s.F_C, abs=1e-9) for v in extra["steady_friction"]["Dahl"].values())
    assert table["Stribeck"]["Dahl"]["ours"] == "-"
    # the static model's loop is Coulomb's rectangle: area = A int s(A w |cos|) |cos| dtheta, not 0
    area = extra["static_loop_area"]
    assert area["simulated"] == pytest.approx(area["closed_form"], rel=1e-2)
    # the static model with stiction breaks away at F_S whatever the rate: not rate-dependent
    assert table["Break-away"]["Static"]["ours"] == "-"
    assert result["checks"] and all(c["passed"] for c in result["checks"])


def test_loop_area_and_closed_form_helpers():
    theta = np.linspace(0, 2 * np.pi, 2001)[:-1]
    assert loop_area(np.cos(theta), np.sin(theta)) == pytest.approx(np.pi, rel=1e-5)
    # for |v| >> V_S the static loop is 4 A F_C
    A, f = 1e-3, 10.0
    assert static_loop_area_closed_form(A, f, THESIS_STRIBECK) == pytest.approx(4 * A * THESIS_STRIBECK.F_C, rel=0.02)
