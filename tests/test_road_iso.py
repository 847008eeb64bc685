"""Road of Fig 4.4 (band-limited white velocity, windows) and ISO 2631-1 W_k weighting."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.iso2631 import ONE_HOUR_LIMITS, weighted_rms, wk_filter, wk_magnitude, wk_polynomials
from workbench.road import TABLE_WINDOWS, Road, RoadSettings, load_road, thesis_road

# ISO 2631-1:1997 Table 3, W_k (x 1000) at one-third-octave centre frequencies (Hz)
ISO_WK_TABLE = {0.1: 31.2, 0.2: 121, 0.315: 263, 0.5: 418, 0.63: 459, 0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494,
                2.0: 531, 2.5: 631, 3.15: 804, 4.0: 967, 5.0: 1039, 6.3: 1054, 8.0: 1036, 10.0: 988,
                12.5: 902, 16.0: 768, 20.0: 636, 25.0: 513, 31.5: 405, 40.0: 314, 50.0: 246, 63.0: 186,
                80.0: 132}


def test_wk_matches_the_tabulated_iso_values():
    f = np.array(list(ISO_WK_TABLE))
    table = np.array(list(ISO_WK_TABLE.values())) / 1000
    np.testing.assert_allclose(wk_magnitude(f), table, rtol=0.01)  # the table is rounded to 3 digits


def test_polynomial_and_discrete_forms_agree_with_the_closed_form():
    from scipy import signal

    f = np.array([0.5, 1, 2, 4, 8, 16])
    num, den = wk_polynomials()
    s = 2j * np.pi * f
    np.testing.assert_allclose(np.abs(np.polyval(num, s) / np.polyval(den, s)), wk_magnitude(f), rtol=1e-10)
    _, H = signal.sosfreqz(wk_filter(1e-3), worN=2 * np.pi * f * 1e-3)
    np.testing.assert_allclose(np.abs(H), wk_magnitude(f), rtol=2e-3)  # bilinear warping at 1 kHz


def test_weighted_rms_of_a_sine_is_its_rms_times_the_weight():
    h, f = 1e-3, 4.0
    t = np.arange(0, 30, h)
    a = 0.7 * np.sin(2 * np.pi * f * t)
    late = {"late": slice(20000, 30000)}  # after the 0.4 Hz high-pass has settled
    assert weighted_rms(a, h, late)["late"] == pytest.approx(0.7 / np.sqrt(2) * wk_magnitude(f), rel=2e-3)


def test_one_hour_limits_are_the_thesis_values():
    assert ONE_HOUR_LIMITS == {"0-1": 0.8, "0-1.5": 0.64, "0-2.5": 0.512, "0-3.5": 0.42}


def test_road_windows_level_and_bandwidth():
    settings = RoadSettings(rms_velocity=0.05)
    roads = [thesis_road(np.random.default_rng(seed), settings) for seed in range(12)]
    road = roads[0]
    assert road.n_samples == 50000 and road.h == 1e-3 and np.all(np.diff(road.t) > 0)
    level = road.description["spectral_level"]
    # expected mean square per window = S0 * bandwidth (same spectral level in every window)
    for name in ("adaptation", *TABLE_WINDOWS):
        w = road.window(name)
        inner = slice(int((w.start + 0.2) / road.h), int((w.stop - 0.2) / road.h))
        ms = np.mean([np.mean(r.zr_dot[inner] ** 2) for r in roads])
        assert ms == pytest.approx(level * w.bandwidth, rel=0.15)
        # no power far above the window's bandwidth (away from the cross-fades)
        spec = np.abs(np.fft.rfft(road.zr_dot[inner] * np.hanning(inner.stop - inner.start))) ** 2
        freq = np.fft.rfftfreq(inner.stop - inner.start, road.h)
        assert spec[freq > w.bandwidth + 0.5].sum() < 1e-3 * spec.sum()
    whole = np.mean([np.mean(r.zr_dot ** 2) for r in roads])
    assert np.sqrt(whole) == pytest.approx(0.05, rel=0.1)
    # displacement is the integral of the velocity
    np.testing.assert_allclose(np.gradient(road.zr, road.h)[1:-1], road.zr_dot[1:-1], atol=2e-3)


def test_same_seed_same_road():
    a = thesis_road(np.random.default_rng(3))
    b = thesis_road(np.random.default_rng(3))
    c = thesis_road(np.random.default_rng(4))
    np.testing.assert_array_equal(a.zr_dot, b.zr_dot)
    assert not np.allclose(a.zr_dot, c.zr_dot)


def test_bad_road_input(tmp_path):
    t = np.arange(100) * 1e-3
    with pytest.raises(InputError, match="NaN"):
        Road(t=t, zr=np.zeros(100), zr_dot=np.r_[np.zeros(99), np.nan], h=1e-3, windows=())
    with pytest.raises(InputError, match="RoadSettings.rms_velocity"):
        RoadSettings(rms_velocity=0.0)
    good = tmp_path / "road.csv"
    good.write_text("t,zr_dot\n" + "".join(f"{k * 1e-3!r},{0.01 * float(np.sin(k / 50))!r}\n" for k in range(50000)))
    road = load_road(good)
    assert road.n_samples == 50000 and road.zr[0] == 0.0
    nan = tmp_path / "nan.csv"
    nan.write_text("t,zr_dot\n0,0\n0.001,nan\n0.002,0\n")
    with pytest.raises(InputError, match="NaN"):
        load_road(nan)
    jitter = tmp_path / "jitter.csv"
    jitter.write_text("t,zr_dot\n" + "".join(f"{k * 1e-3 + (0.0004 if k == 7 else 0)!r},0\n" for k in range(50000)))
    with pytest.raises(InputError, match="not uniformly sampled"):
        load_road(jitter)
    short = tmp_path / "short.csv"
    short.write_text("t,zr_dot\n" + "".join(f"{k * 1e-3!r},0\n" for k in range(1000)))
    with pytest.raises(InputError, match="record is only"):
        load_road(short)
    missing = tmp_path / "missing.csv"
    missing.write_text("t,v\n0,0\n0.001,0\n")
    with pytest.raises(InputError, match="zr_dot"):
        load_road(missing)


def test_window_rms_road_has_the_target_rms_in_every_window():
    road = thesis_road(np.random.default_rng(5), RoadSettings(level="window-rms", rms_velocity=0.04, crossfade=0.0))
    for w in road.windows:
        part = road.zr_dot[road.window_slice(w.name)]
        assert np.sqrt(np.mean(part ** 2)) == pytest.approx(0.04, rel=1e-9)
    with pytest.raises(InputError, match="RoadSettings.level"):
        RoadSettings(level="per-window")


def test_load_road_reads_zr_when_given_and_a_spreadsheet_export(tmp_path):
    """A BOM, CRLF line ends, comments and an optional ``zr`` column: the file's zr is kept, not re-integrated."""
    t = np.arange(60000) * 1e-3
    zr_dot = 0.01 * np.cos(t)
    zr = 0.01 * np.sin(t) + 0.5  # an offset the trapezoidal integral from 0 would not have
    lines = ["# exported", "zr,t,zr_dot"] + [f"{c!r},{a!r},{b!r}" for a, b, c in zip(t.tolist(), zr_dot.tolist(), zr.tolist())]
    path = tmp_path / "export.csv"
    path.write_bytes(("\ufeff" + "\r\n".join(lines) + "\r\n").encode("utf-8"))
    road = load_road(path)
    np.testing.assert_array_equal(road.zr, zr)
    np.testing.assert_array_equal(road.zr_dot, zr_dot)
    assert road.h == pytest.approx(1e-3, rel=1e-12)
    late = tmp_path / "late.csv"
    late.write_text("t,zr_dot\n" + "".join(f"{k * 1e-3 + 5.0!r},0.0\n" for k in range(60000)))
    with pytest.raises(InputError, match=r"late.csv line 2: column t must start at 0 s"):
        load_road(late)
