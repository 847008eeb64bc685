"""``workbench reproduce ift --quick`` end to end: tables, comparisons, figures, recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.ift import MAIN_METHODS, TABLE_ROWS, THESIS_CONVERGED
from workbench.cli import main
from workbench.plants.torsional import THESIS_PLANTS
from workbench.recording import read_summary


@pytest.fixture(scope="module")
def ift_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    assert main(["reproduce", "ift", "--quick", "--out", str(out)]) == 0
    return out / "ift"


def test_tables_hold_the_thesis_columns_beside_ours(ift_quick):
    """Converged cells are numbers exactly when the run converged to a controller that stabilises the
    true plant; otherwise they are empty, never the initial or a diverged iterate."""
    result = json.loads((ift_quick / "result.json").read_text())
    for table, ratio in (("3.1", "1:1"), ("3.2", "1:3")):
        comparison = result["comparisons"][f"Methods, inertia ratio {ratio}"]
        columns = comparison["columns"]
        rows = {name.split(" (reported")[0]: dict(zip(columns, values)) for name, values in comparison["rows"].items()}
        for column, method in (("converged", "thesis_as_written"), ("converged_safeguarded", "thesis_safeguarded"),
                               ("converged_identify", "identify")):
            ok = rows[method]["status"] == "completed" and rows[method]["last controller stabilises the true plant"]
            for row in TABLE_ROWS:
                entry = result["tables"][table][row][column]
                assert entry["thesis"] == THESIS_CONVERGED[table][row]
                assert isinstance(entry["ours"], float) if ok else entry["ours"] is None
        for row in TABLE_ROWS:
            entry = result["tables"][table][row]
            assert entry["initial"]["ours"] == entry["initial"]["thesis"]  # we start where the thesis starts


def test_tune_and_identify_recovers_the_plant_even_in_quick_mode(ift_quick):
    """The closed-loop PEM inside the one-experiment method sees the plant through every record."""
    result = json.loads((ift_quick / "result.json").read_text())
    for table, ratio in (("3.1", "1:1"), ("3.2", "1:3")):
        truth = THESIS_PLANTS[ratio].as_dict()
        for name, value in truth.items():
            assert result["tables"][table][name]["converged_identify"]["ours"] == pytest.approx(value, rel=0.02)


def test_every_main_method_lowers_J_or_reports_divergence(ift_quick):
    result = json.loads((ift_quick / "result.json").read_text())
    for ratio in ("1:1", "1:3"):
        for name in MAIN_METHODS[2:]:  # the safeguarded thesis, conventional, oracle, identify
            J = np.array(result["extra"][ratio]["J_per_iteration"][name])
            assert J[-1] < J[0], (ratio, name)
        rows = result["comparisons"][f"Methods, inertia ratio {ratio}"]["rows"]
        assert rows["conventional"][1] == 3 * rows["oracle"][1]  # three experiments per iteration


def test_figures_and_recording(ift_quick):
    for stem in ("fig_3_13_J_1_1", "fig_3_20_J_1_3", "fig_3_9_bode_pz_1_1", "fig_3_14_tracking_1_1",
                 "fig_3_11_convergence_1_1"):
        assert (ift_quick / f"{stem}.png").stat().st_size > 10_000
    summary = read_summary(ift_quick / "recording.rrd")
    assert summary["/ift/ratio_1_1/identify/J"] == 6
    assert summary["/ift/ratio_1_1/thesis_safeguarded/iterations/005"] == 2000
