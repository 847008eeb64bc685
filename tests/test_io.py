"""The one CSV reader (workbench.io): its rules as properties, on files written here by plain Python.

Every file is built as a list of text lines whose numbers are counted here, so the expected values are
``float()`` of the written text and the expected line numbers are this file's count, independent of the
reader. The property tests (hypothesis, derandomized, a few dozen examples each) cover layouts (column
order, extra and text columns, comments and blank lines anywhere, BOM, line ends, quoting, chunk
boundaries) and refusals (garbage, extra or missing fields, duplicated names, decimal commas, jitter and
gaps at any offset of t), each an InputError of one line with the file's line and column.
"""

from __future__ import annotations

import re
import tracemalloc
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import workbench.io as wio
from identification.stribeck_fit import load_stribeck_csv
from workbench.errors import InputError
from workbench.experiment import ExperimentData
from workbench.io import load_csv, read_columns, read_table, sampling_interval, write_csv
from workbench.road import RoadWindow, load_road

PROPERTY = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FINITE = st.floats(min_value=-1e150, max_value=1e150, allow_nan=False, allow_infinity=False)
CHUNKS = st.sampled_from([7, 64, 1 << 20])  # tiny chunks put chunk boundaries inside every line and row
NEWLINES = st.sampled_from(["\n", "\r\n", "\r"])


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("csv")


def _write(path, lines, newline="\n", bom=False, final_newline=True):
    text = newline.join(lines) + (newline if final_newline else "")
    path.write_bytes((("\ufeff" if bom else "") + text).encode("utf-8"))
    return path


def _one_line_error(call, *fragments):
    """Run ``call``; it must raise InputError (never another type) whose one-line message holds every fragment."""
    with pytest.raises(InputError) as caught:
        call()
    message = str(caught.value)
    assert "\n" not in message and "\r" not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    return message


# ------------------------------------------------------------------------------------------------ layouts
@st.composite
def layouts(draw):
    """A valid file: needed and extra columns in any order, cells in several spellings, skipped lines anywhere."""
    needed = draw(st.sampled_from([("t", "u", "y"), ("v", "f"), ("t", "x", "v", "F")]))
    extra = draw(st.lists(st.sampled_from(["note", "x1", "Temp C", ""]), max_size=3, unique=True))
    names = list(needed) + extra
    order = draw(st.permutations(range(len(names))))
    n_rows = draw(st.integers(1, 25))
    values = draw(st.lists(st.lists(FINITE, min_size=len(needed), max_size=len(needed)), min_size=n_rows,
                           max_size=n_rows))
    spell = st.sampled_from(["{!r}", "{:.17e}", " {!r} ", '"{!r}"', "{:.17g}\t", "{:+.6E}"])

    def cell(value):
        return draw(spell).format(value)

    def text_cell():
        return draw(st.sampled_from(["abc", '"a,b"', "", "nan", "3", "x y"]))

    header = ",".join(f'"{names[i]}"' if draw(st.booleans()) and names[i] else names[i] for i in order)
    skipped = st.sampled_from(["# comment, with \"a quote", "", "   ", ",,", " # indented comment", "#"])
    lines, expected_lines, expected = [], [], []
    for _ in range(draw(st.integers(0, 2))):
        lines.append(draw(skipped))
    lines.append(header)
    for row in values:
        for _ in range(draw(st.integers(0, 1)) if draw(st.booleans()) else 0):
            lines.append(draw(skipped))
        cells = {name: cell(v) for name, v in zip(needed, row)}
        cells.update({name: text_cell() for name in extra})
        lines.append(",".join(cells[names[i]] for i in order))
        expected_lines.append(len(lines))
        expected.append([float(cells[name].strip().strip('"')) for name in needed])
    if draw(st.booleans()):
        lines.append(draw(skipped))
    return needed, lines, expected_lines, np.array(expected)


@PROPERTY
@given(layout=layouts(), newline=NEWLINES, bom=st.booleans(), final_newline=st.booleans(), chunk=CHUNKS)
def test_any_layout_reads_the_written_numbers_and_lines(folder, layout, newline, bom, final_newline, chunk):
    needed, lines, expected_lines, expected = layout
    path = _write(folder / "layout.csv", lines, newline, bom, final_newline)
    with mock.patch.object(wio, "CHUNK_CHARACTERS", chunk):
        table = read_table(path, needed)
    for j, name in enumerate(needed):
        np.testing.assert_array_equal(table[name], expected[:, j])
    assert [table.line(k) for k in range(table.n_rows)] == expected_lines


@PROPERTY
@given(n=st.integers(2, 60), t0=st.sampled_from([0.0, 3.25, 1.7e9]), Ts=st.sampled_from([1e-3, 0.01, 0.5]),
       columns=st.lists(st.lists(FINITE, min_size=60, max_size=60), min_size=2, max_size=2))
def test_write_csv_then_load_csv_gives_the_same_numbers(folder, n, t0, Ts, columns):
    t = t0 + np.arange(n) * Ts
    data = ExperimentData(t=t, u=np.array(columns[0][:n]), y=np.array(columns[1][:n]), Ts=Ts)
    path = folder / "round.csv"
    write_csv(path, data)
    loaded = load_csv(path)
    for name in ("t", "u", "y"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(data, name))
    assert loaded.Ts == pytest.approx(Ts, rel=1e-9 + 4 * np.spacing(t[-1]) / Ts)
    write_csv(path, {"v": data.u, "f": data.y})
    v, f = load_stribeck_csv(path)
    np.testing.assert_array_equal(v, data.u)
    np.testing.assert_array_equal(f, data.y)


@PROPERTY
@given(cell=st.one_of(FINITE.map(repr), st.text(alphabet="0123456789+-.eE _naifINF,\u0661\u00a0", max_size=8)),
       chunk=CHUNKS, label=st.booleans())
def test_the_fast_parser_and_the_exact_one_agree_on_any_cell(folder, cell, chunk, label):
    """numpy's C parser takes plain chunks, the csv module the rest: the same cell must get the same verdict
    (``label``: a text column not read, which the C parser skips after counting the fields by their commas)."""
    written = f'"{cell}"' if "," in cell else cell  # a comma inside a cell needs quotes to stay one field
    extra = ",label" if label else ""
    path = _write(folder / "cell.csv", ["a,b" + extra, f"1.0,{written}" + extra, "2.0,3.0" + extra])

    def outcome():
        try:
            return read_columns(path, ("a", "b"))[1].tolist()
        except InputError as error:
            return str(error)

    with mock.patch.object(wio, "CHUNK_CHARACTERS", chunk):
        fast = outcome()
        with mock.patch.object(wio, "_fast_chunk", lambda *args: None):
            exact = outcome()
    assert fast == exact
    # and the rule itself, restated here: a decimal number of magnitude <= 1e150
    stripped = cell.strip()
    if re.fullmatch(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?", stripped) and abs(float(stripped)) <= 1e150:
        assert fast == [float(stripped), 3.0]
    else:
        assert isinstance(fast, str) and "line 2" in fast and "column b" in fast, fast


# ------------------------------------------------------------------------------------------------ refusals
GARBAGE = st.one_of(
    st.sampled_from(["abc", "1.2.3", "--1", "1e", "e5", ".", "+", "0x10", "1_000", "\u0661\u0662", "1 2", "nan",
                     "NaN", "inf", "-Infinity", "1e400", "2e150", "-1e151", "", "1e5e5", "1d5", "\u00bd"]),
    st.text(alphabet="abcdxyz!?$%&()[]{}<>'", min_size=1, max_size=6))


@st.composite
def records(draw, min_rows=3):
    """A valid ``t, u, y`` file as lines (cells are repr of floats, so each has a '.' or an 'e')."""
    n = draw(st.integers(min_rows, 30))
    rows = [[repr(0.01 * k), repr(draw(FINITE)), repr(draw(FINITE))] for k in range(n)]
    return ["t,u,y"] + [",".join(r) for r in rows], rows


@PROPERTY
@given(record=records(), garbage=GARBAGE, data=st.data())
def test_a_bad_cell_is_named_by_its_line_and_column(folder, record, garbage, data):
    lines, rows = record
    k = data.draw(st.integers(0, len(rows) - 1))
    j = data.draw(st.integers(0, 2))
    rows[k][j] = garbage
    lines = ["t,u,y"] + [",".join(r) for r in rows]
    path = _write(folder / "garbage.csv", lines)
    _one_line_error(lambda: read_columns(path, ("t", "u", "y")), f"line {k + 2}, column {'tuy'[j]}")


@PROPERTY
@given(record=records(), data=st.data())
def test_a_row_with_more_or_fewer_fields_is_named_by_its_line(folder, record, data):
    lines, rows = record
    k = data.draw(st.integers(0, len(rows) - 1))
    more = data.draw(st.booleans())
    rows[k] = rows[k] + [repr(data.draw(FINITE))] if more else rows[k][:data.draw(st.integers(1, 2))]
    path = _write(folder / "fields.csv", ["t,u,y"] + [",".join(r) for r in rows])
    message = _one_line_error(lambda: read_columns(path, ("t", "u", "y")), f"line {k + 2}", "header has 3")
    assert ("has no column" in message) if more else ("missing" in message)


@PROPERTY
@given(record=records(), integer=st.integers(0, 999), fraction=st.integers(0, 99999), quoted=st.booleans(),
       data=st.data())
def test_a_decimal_comma_is_named_with_a_hint(folder, record, integer, fraction, quoted, data):
    lines, rows = record
    k = data.draw(st.integers(0, len(rows) - 1))
    j = data.draw(st.integers(0, 2))
    cell = f"{integer},{fraction:05d}"
    rows[k][j] = f'"{cell}"' if quoted else cell
    path = _write(folder / "comma.csv", ["t,u,y"] + [",".join(r) for r in rows])
    _one_line_error(lambda: read_columns(path, ("t", "u", "y")), f"line {k + 2}, column {'tuy'[j]}", "decimal point")


@PROPERTY
@given(names=st.permutations(["t", "u", "y", "u"]), comments=st.integers(0, 3))
def test_a_duplicated_column_name_is_refused(folder, names, comments):
    path = _write(folder / "dup.csv", ["# c"] * comments + [",".join(names), "0.0,1.0,2.0,3.0"])
    _one_line_error(lambda: read_columns(path, ("t", "y")), f"line {comments + 1}", "'u' appears twice")


@PROPERTY
@given(tokens=st.lists(st.sampled_from(["t", "u", ",", "\n", "\r\n", "\r", "0", "1.5", "-", "e", "#", " ", '"',
                                        "\ufeff", "nan", "1e400", "\u00e9", "\x00", b"\xff", b"\xef\xbb\xbf"]),
                       max_size=40))
def test_any_bytes_give_columns_or_one_input_error(folder, tokens):
    raw = b"".join(tok if isinstance(tok, bytes) else tok.encode("utf-8") for tok in tokens)
    path = folder / "fuzz.csv"
    path.write_bytes(raw)
    try:
        t, u = read_columns(path, ("t", "u"))
    except InputError as error:
        assert "\n" not in str(error) and str(error).startswith("data: ")
    else:
        assert t.size == u.size >= 1 and np.all(np.abs(np.r_[t, u]) <= 1e150)


# ------------------------------------------------------------------------------------------------ sampling
OFFSETS = st.sampled_from([0.0, 12345.678, 1.7e9, -2.0e9])
STEPS = st.sampled_from([1e-3, 0.01, 0.2])


def _time_file(path, t):
    return _write(path, ["# a record", "t,u,y"] + [f"{ti!r},0.0,1.0" for ti in t.tolist()])


@PROPERTY
@given(t0=OFFSETS, Ts=STEPS, n=st.integers(20, 200), data=st.data())
def test_jitter_at_any_offset_of_t_is_found(folder, t0, Ts, n, data):
    k = data.draw(st.integers(1, n - 2))
    shift = data.draw(st.floats(0.02, 0.45)) * data.draw(st.sampled_from([-1, 1]))
    t = t0 + np.arange(n) * Ts
    t[k] += shift * Ts
    path = _time_file(folder / "jitter.csv", t)
    # sample k is on line k + 3; the interval before it is the first off the step
    _one_line_error(lambda: load_csv(path), "not uniformly sampled", f"between lines {k + 2} and {k + 3}")


@PROPERTY
@given(t0=OFFSETS, Ts=STEPS, n=st.integers(20, 200), missing=st.integers(1, 10), data=st.data())
def test_a_gap_at_any_offset_of_t_is_named(folder, t0, Ts, n, missing, data):
    k = data.draw(st.integers(1, n - 3))
    t = t0 + np.arange(n + missing) * Ts
    t = np.r_[t[:k + 1], t[k + 1 + missing:]]
    path = _time_file(folder / "gap.csv", t)
    _one_line_error(lambda: load_csv(path), "a gap", f"{missing + 1:.4g} steps", f"between lines {k + 3} and {k + 4}")


@PROPERTY
@given(t0=OFFSETS, Ts=STEPS, n=st.integers(20, 300), seed=st.integers(0, 2**32 - 1))
def test_jitter_below_the_tolerance_is_accepted_with_the_true_step(folder, t0, Ts, n, seed):
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) * Ts + rng.uniform(-2e-6, 2e-6, n) * Ts  # relative 2e-6 a stamp, 4e-6 an interval
    path = _time_file(folder / "fine.csv", t)
    data = load_csv(path)
    assert data.Ts == pytest.approx(Ts, rel=5e-6 + 4 * np.spacing(abs(t0) + n * Ts) / Ts)


def test_epoch_time_stamps_with_a_gap_or_ten_percent_jitter_are_refused(folder):
    """Issue 12: at t ~ 1.7e9 s a 10-sample gap or +-10 % jitter passed; the allowance is 4 ulp of |t|, ~1e-6 s."""
    Ts = 0.01
    t = 1.7e9 + np.arange(500) * Ts
    clean = _time_file(folder / "epoch.csv", t)
    assert load_csv(clean).Ts == pytest.approx(Ts, rel=1e-4)
    gapped = _time_file(folder / "epoch_gap.csv", np.r_[t[:200], t[210:]])
    _one_line_error(lambda: load_csv(gapped), "a gap", "11 steps", "between lines 202 and 203")
    jitter = t + np.random.default_rng(1).uniform(-0.1, 0.1, t.size) * Ts
    _one_line_error(lambda: load_csv(_time_file(folder / "epoch_jitter.csv", jitter)), "not uniformly sampled")
    coarse = 1.7e9 + np.arange(500) * 1e-5  # the stamps are rounded to 2.4e-7 s, 2.4 % of the step
    _one_line_error(lambda: load_csv(_time_file(folder / "epoch_coarse.csv", coarse)), "too coarse",
                    "subtract the start time")


def _road_file(path, t, zr_dot):
    return _write(path, ["t,zr_dot"] + [f"{a!r},{b!r}" for a, b in zip(t.tolist(), zr_dot.tolist())])


@pytest.mark.parametrize("jitter, accepted", [(1e-9, True), (1e-8, False)])
def test_roads_and_records_follow_the_same_sampling_rule(folder, jitter, accepted):
    """1e-9 s of jitter on a 1 ms, 50 s road (1e-6 of the step a stamp) is accepted by both; 1e-8 s refused by both."""
    rng = np.random.default_rng(12)
    t = np.arange(50000) * 1e-3
    t[1:] += rng.uniform(-jitter, jitter, t.size - 1)
    zr_dot = 0.02 * np.sin(2 * np.pi * 0.7 * t)
    road_path = _road_file(folder / "road.csv", t, zr_dot)
    record_path = _write(folder / "record.csv", ["t,u,y"] + [f"{a!r},{b!r},0.0" for a, b in zip(t.tolist(), zr_dot.tolist())])
    if accepted:
        road = load_road(road_path)
        record = load_csv(record_path)
        assert road.h == record.Ts == pytest.approx(1e-3, rel=1e-6)
        # the displacement of a road without zr is the trapezoidal integral of zr_dot (scipy as reference)
        from scipy.integrate import cumulative_trapezoid
        np.testing.assert_allclose(road.zr, cumulative_trapezoid(zr_dot, dx=road.h, initial=0.0), atol=1e-15)
    else:
        _one_line_error(lambda: load_road(road_path), "road: road.csv", "not uniformly sampled")
        _one_line_error(lambda: load_csv(record_path), "data: record.csv", "not uniformly sampled")


@PROPERTY
@given(n=st.integers(20, 100), k=st.integers(1, 18), relative=st.sampled_from([3e-6, 3e-5, 0.3]))
def test_road_and_record_agree_on_any_jitter(folder, n, k, relative):
    t = np.arange(n) * 0.01
    t[k] += relative * 0.01
    windows = (RoadWindow("all", 0.0, 0.1, 1.0),)
    road_path = _road_file(folder / "r.csv", t, np.zeros(n))
    record_path = _time_file(folder / "rec.csv", t)
    verdicts = []
    for load in (lambda: load_road(road_path, windows), lambda: load_csv(record_path)):
        try:
            load()
            verdicts.append(True)
        except InputError as error:
            assert "not uniformly sampled" in str(error)
            verdicts.append(False)
    assert verdicts[0] == verdicts[1] == (relative < 1e-5)


def test_sampling_interval_of_arrays_names_samples():
    t = np.arange(10) * 0.1
    assert sampling_interval(t) == pytest.approx(0.1)
    _one_line_error(lambda: sampling_interval(t[::-1]), "not increasing", "between samples 1 and 2")
    _one_line_error(lambda: sampling_interval(np.r_[t[:4], t[5:]]), "a gap", "between samples 4 and 5")
    _one_line_error(lambda: sampling_interval([0.0]), "at least 2 samples")
    _one_line_error(lambda: sampling_interval([0.0, np.nan, 0.2]), "NaN or inf", "sample 2")


# ------------------------------------------------------------------------------------------------ every loader
@pytest.mark.parametrize("loader, header, row", [
    (lambda p: load_csv(p), "t,u,y", "{t!r},1.0,2.0"),
    (lambda p: read_columns(p, ("t", "x", "v", "F")), "t,x,v,F", "{t!r},0.1,2.0,3.0"),
    (lambda p: load_stribeck_csv(p), "v,f", "{t!r},1.0"),
    (lambda p: load_road(p, (RoadWindow("all", 0.0, 0.5, 1.0),)), "t,zr_dot", "{t!r},0.0"),
])
def test_every_loader_takes_a_bom_and_refuses_overflowing_values(folder, loader, header, row):
    lines = [header] + [row.format(t=0.01 * k) for k in range(60)]
    path = _write(folder / "bom.csv", lines, newline="\r\n", bom=True)
    loader(path)  # a spreadsheet export: BOM and CRLF
    lines[31] = lines[31][:-3] + "1e308"
    _one_line_error(lambda: loader(_write(folder / "huge.csv", lines)), "line 32", "too large")


def test_missing_columns_are_named_with_the_header_and_a_hint(folder):
    path = _write(folder / "semi.csv", ["t;u;y", "0;1;2"])
    _one_line_error(lambda: load_csv(path), "lacks column(s) t, u, y", "header is t;u;y", "separate the columns by commas")
    path = _write(folder / "case.csv", ["T,U,y", "0.0,1.0,2.0"])
    _one_line_error(lambda: load_csv(path), "lacks column(s) t, u", "header is T, U, y", "case-sensitive")
    path = _write(folder / "road_v.csv", ["t,v", "0.0,1.0", "0.001,1.0"])
    message = _one_line_error(lambda: load_road(path), "road: road_v.csv lacks column(s) zr_dot")
    assert "zr," not in message and "zr " not in message  # the optional column is not asked of the user


def test_files_that_are_not_records(folder):
    _one_line_error(lambda: read_columns(folder / "absent.csv", ("t",)), "no such file")
    _one_line_error(lambda: read_columns(folder, ("t",)), "is not a file")
    _one_line_error(lambda: read_columns(_write(folder / "empty.csv", ["# only", ""]), ("t",)), "empty (no header row)")
    _one_line_error(lambda: read_columns(_write(folder / "header.csv", ["t,u", "# none"]), ("t",)), "no data rows")
    latin = folder / "latin.csv"
    latin.write_bytes("t,u\n0.0,1.0\n0.1,caf\u00e9\n".encode("latin-1"))
    _one_line_error(lambda: read_columns(latin, ("t", "u")), "line 3 is not UTF-8", "save the file as UTF-8")
    _one_line_error(lambda: read_columns(_write(folder / "quote.csv", ["t,u", '0.0,"1.0', "0.1,2.0"]), ("t", "u")),
                    "line 2", "quote")
    _one_line_error(lambda: load_csv(_write(folder / "few.csv", ["t,u,y", "0.0,1.0,2.0"]), min_samples=5),
                    "1 samples, need at least 5")
    _one_line_error(lambda: read_columns(folder / "few.csv", ("t", "t")), "columns", "named twice")


def test_write_csv_refuses_what_it_cannot_write(folder):
    with pytest.raises(InputError, match="differ in length"):
        write_csv(folder / "w.csv", {"a": [1.0, 2.0], "b": [1.0]})
    with pytest.raises(InputError, match="mapping"):
        write_csv(folder / "w.csv", [1.0, 2.0])


# ------------------------------------------------------------------------------------------------ memory
def test_text_in_columns_not_read_stays_on_the_c_parser(folder):
    lines = ["t,unit,u,y"] + [f"{0.01 * k!r},N m,{k}.5,-{k}e-3" for k in range(500)]
    path = _write(folder / "units.csv", lines)
    with mock.patch.object(wio, "_exact_chunk", side_effect=AssertionError("exact path taken")):
        data = load_csv(path)
    np.testing.assert_array_equal(data.u, np.arange(500) + 0.5)
    np.testing.assert_array_equal(data.y, [float(f"-{k}e-3") for k in range(500)])
    lines[300] = "3.0,N m,1.5"  # one field short: the comma count sends the chunk to the exact path
    _one_line_error(lambda: load_csv(_write(folder / "units_short.csv", lines)), "line 301", "3 fields", "missing y")


def test_reading_streams_at_most_about_twice_the_numeric_size(folder):
    """Issue 12 item 7: a loader holds the needed columns, not copies of the file (200k rows, small chunks so the
    chunk's own buffer, fixed ~10 MB at the default size, does not hide the growth; 2M rows: benchmarks/bench_csv.py)."""
    n = 200_000
    path = folder / "big.csv"
    with path.open("w") as handle:
        handle.write("t,zr_dot,note\n")
        handle.writelines(f"{k * 1e-3!r},{(k % 97) * 1e-4!r},{k % 7}\n" for k in range(n))
    with mock.patch.object(wio, "CHUNK_CHARACTERS", 1 << 16):
        tracemalloc.start()
        try:
            t, zr_dot = read_columns(path, ("t", "zr_dot"))
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    assert t.size == n and zr_dot[-1] == ((n - 1) % 97) * 1e-4
    assert peak < 3 * 2 * 8 * n, peak / (16 * n)
