"""Tests for workbench.recording: write .rrd files and read them back."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from workbench.recording import (
    Recording,
    read_blueprint_views,
    read_scalars,
    read_summary,
)

N_SAMPLES = 1000
N_ITER = 5


@pytest.fixture
def full_rrd(tmp_path):
    """A recording with a 2-component time series, an iteration series and a text doc."""
    path = tmp_path / "full.rrd"
    t = np.linspace(0.0, 2.0, N_SAMPLES)
    q = np.column_stack([np.sin(t), np.cos(t)])
    q[10, 0] = np.nan  # gaps are allowed
    with Recording("test_recording", path=path, recording_id="full") as rec:
        rec.log_series("plant/q", t, q, names=["q1", "q2"])
        for i in range(N_ITER):
            rec.log_iteration("tuning/cost", i, 1.0 / (i + 1))
        rec.log_text("study/table", "| a | b |\n|---|---|\n| 1 | 2 |\n")
        rec.set_default_layout(
            time_series=["plant/q"], iteration_series=["tuning/cost"], text=["study/table"]
        )
    return path, t, q


def test_roundtrip_row_counts(full_rrd):
    path, _, _ = full_rrd
    summary = read_summary(path)
    assert summary == {"/plant/q": N_SAMPLES, "/tuning/cost": N_ITER, "/study/table": 1}


def test_roundtrip_values(full_rrd):
    path, t, q = full_rrd
    t_back, q_back = read_scalars(path, "plant/q", with_index=True)
    assert q_back.shape == (N_SAMPLES, 2)
    np.testing.assert_allclose(t_back, t, atol=1e-9)  # duration in ns -> seconds
    np.testing.assert_array_equal(np.isnan(q_back), np.isnan(q))
    np.testing.assert_allclose(q_back[~np.isnan(q)], q[~np.isnan(q)])

    it, cost = read_scalars(path, "/tuning/cost", with_index=True)
    np.testing.assert_array_equal(it, np.arange(N_ITER))
    np.testing.assert_allclose(cost[:, 0], 1.0 / (np.arange(N_ITER) + 1))


def test_series_names_are_static_styling(full_rrd):
    path, _, _ = full_rrd
    names = [
        chunk.to_record_batch().to_pydict()["SeriesLines:names"]
        for chunk in rr.chunk.RrdReader(str(path)).store().stream()
        if chunk.entity_path == "/plant/q" and chunk.is_static
    ]
    assert names == [[["q1", "q2"]]]


def test_blueprint_is_saved(full_rrd):
    path, _, _ = full_rrd
    assert read_blueprint_views(path) == [
        ("TextDocument", "study/table"),
        ("TimeSeries", "plant/q"),
        ("TimeSeries", "tuning/cost"),
    ]


def test_iteration_timeline_series(tmp_path):
    path = tmp_path / "it.rrd"
    with Recording("test_recording", path=path) as rec:
        rec.log_series("tuning/gains", np.arange(7), np.ones((7, 3)), timeline="iteration")
    assert read_summary(path) == {"/tuning/gains": 7}
    it, gains = read_scalars(path, "tuning/gains", with_index=True)
    assert it.dtype.kind == "i" and list(it) == list(range(7))
    assert gains.shape == (7, 3)


@pytest.mark.parametrize(
    ("t", "values", "names", "word"),
    [
        (np.arange(10.0), np.zeros(9), None, "values"),
        (np.zeros((10, 2)), np.zeros(10), None, "t"),
        (np.arange(10.0), np.full(10, np.inf), None, "values"),
        (np.arange(10.0), np.zeros((10, 2)), ["only_one"], "names"),
        (np.arange(10.0), np.zeros((10, 2, 2)), None, "values"),
        (np.array([0.0, np.nan]), np.zeros(2), None, "t"),
    ],
)
def test_invalid_series_raise(tmp_path, t, values, names, word):
    with Recording("test_recording", path=tmp_path / "bad.rrd") as rec:
        with pytest.raises(ValueError, match=rf"^{word}\b") as err:
            rec.log_series("x", t, values, names=names)
        assert "\n" not in str(err.value)
    assert read_summary(tmp_path / "bad.rrd") == {}  # nothing was sent


def test_invalid_iteration_raise(tmp_path):
    with Recording("test_recording") as rec:
        with pytest.raises(ValueError, match="^iteration"):
            rec.log_iteration("x", 1.5, 0.0)
        with pytest.raises(ValueError, match="^value"):
            rec.log_iteration("x", 1, np.zeros((2, 2)))


def test_two_recordings_no_crosstalk(tmp_path):
    pa, pb = tmp_path / "a.rrd", tmp_path / "b.rrd"
    rec_a = Recording("app_a", path=pa)
    rec_b = Recording("app_b", path=pb)
    # Interleave calls on both streams.
    rec_a.log_series("a/signal", np.arange(30.0), np.arange(30.0))
    rec_b.log_series("b/signal", np.arange(20.0), -np.arange(20.0))
    rec_a.log_iteration("a/iter", 0, 1.0)
    rec_b.log_text("b/doc", "# b")
    rec_a.close()
    rec_b.close()
    rec_a.close()  # idempotent

    assert read_summary(pa) == {"/a/signal": 30, "/a/iter": 1}
    assert read_summary(pb) == {"/b/signal": 20, "/b/doc": 1}
    np.testing.assert_allclose(read_scalars(pb, "b/signal")[:, 0], -np.arange(20.0))


@pytest.mark.parametrize("display", [None, ":99"])
def test_spawn_failure_warns_and_still_saves(tmp_path, monkeypatch, display):
    # No viewer executable on PATH (and maybe no display): spawning must fail softly.
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if display is None:
        monkeypatch.delenv("DISPLAY", raising=False)
    else:
        monkeypatch.setenv("DISPLAY", display)
    path = tmp_path / "spawn.rrd"
    with pytest.warns(RuntimeWarning, match="viewer"):
        rec = Recording("test_recording", path=path, spawn=True)
    assert rec.viewer is False
    with rec:
        rec.log_iteration("x", 3, [1.0, 2.0])
    assert read_summary(path) == {"/x": 1}
    assert read_scalars(path, "x").tolist() == [[1.0, 2.0]]
