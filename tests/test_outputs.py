"""Output-path checks, atomic writes and the argument types, with property-based cases (hypothesis)."""

from __future__ import annotations

import argparse
import json
import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench.commands._argtypes import positive_float, positive_int, seed
from workbench.commands.identify_gms import block_counts
from workbench.errors import InputError
from workbench.outputs import check_output, write_json_atomically

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
names = st.text(alphabet="abcdefghij_-.0123456789", min_size=1, max_size=12).filter(lambda s: s not in (".", ".."))


@FAST
@given(name=names, depth=st.integers(0, 3))
def test_an_output_that_is_the_input_is_refused_by_any_spelling(tmp_path, name, depth):
    source = tmp_path / f"in-{name}"
    source.write_text("t,u,y\n")
    spelled = tmp_path.joinpath(*["sub"] * depth, *[".."] * depth, source.name)  # same file, another path
    os.makedirs(tmp_path.joinpath(*["sub"] * depth), exist_ok=True)
    with pytest.raises(InputError, match="is the input file"):
        check_output(spelled, "--json", [source])
    assert source.read_text() == "t,u,y\n"


def test_links_to_the_input_are_refused(tmp_path):
    source = tmp_path / "data.csv"
    source.write_text("x\n")
    (tmp_path / "soft.json").symlink_to(source)
    os.link(source, tmp_path / "hard.json")
    for link in ("soft.json", "hard.json"):
        with pytest.raises(InputError, match="--json: .* is the input file"):
            check_output(tmp_path / link, "--json", [source])


@FAST
@given(parts=st.lists(names, min_size=1, max_size=3))
def test_a_path_under_a_file_is_refused_naming_the_file(tmp_path, parts):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(InputError, match="'a_file' is a file|a_file' is a file"):
        check_output(blocker.joinpath(*parts), "--plot")
    with pytest.raises(InputError, match="--out"):
        check_output(blocker.joinpath(*parts), "--out", kind="folder")


def test_missing_parents_are_fine_and_created_on_write(tmp_path):
    target = tmp_path / "new" / "deeper" / "out.json"
    assert check_output(target, "--json") == target.resolve()
    write_json_atomically(target, {"x": 1.0, "bad": math.inf})
    assert json.loads(target.read_text()) == {"x": 1.0, "bad": None}
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.json"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into read-only folders")
def test_an_unwritable_parent_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            check_output(locked / "out.json", "--json")
    finally:
        locked.chmod(0o700)


def test_a_folder_where_a_file_is_wanted_and_the_reverse(tmp_path):
    with pytest.raises(InputError, match="is a folder"):
        check_output(tmp_path, "--json")
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="exists and is not a folder"):
        check_output(tmp_path / "f", "--out", kind="folder")


def test_an_interrupted_write_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "r.json"
    write_json_atomically(target, {"old": 1})

    def fail(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(KeyboardInterrupt):
        write_json_atomically(target, {"new": 2})
    assert json.loads(target.read_text()) == {"old": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=20))
def test_argument_types_accept_exactly_their_domain(text):
    """Each type either returns a value in its domain or raises ArgumentTypeError naming its flag."""
    for parse, flag, ok in ((seed, "--seed", lambda v: isinstance(v, int) and v >= 0),
                            (positive_int("--iterations"), "--iterations", lambda v: isinstance(v, int) and v >= 1),
                            (positive_float("--mass"), "--mass", lambda v: math.isfinite(v) and v > 0),
                            (block_counts, "--blocks", lambda v: v and all(1 <= b <= 10 for b in v) and list(v) == sorted(set(v)))):
        try:
            value = parse(text)
        except argparse.ArgumentTypeError as error:
            assert str(error).startswith(flag) and "\n" not in str(error)
        else:
            assert ok(value), (flag, text, value)


@settings(max_examples=100, deadline=None)
@given(low=st.integers(-5, 10**12), high=st.integers(-5, 10**12))
def test_block_ranges_never_build_huge_lists(low, high):
    try:
        counts = block_counts(f"{low}-{high}")
    except argparse.ArgumentTypeError as error:
        assert "--blocks" in str(error)
        assert not (1 <= low <= high <= 10)
    else:
        assert counts == tuple(range(low, high + 1))


def _argument_parsers():
    """Every parser of a command-line value: (callable, the flag its errors must name)."""
    import numpy as np

    from identification.gms import parse_bounds
    from identification.two_mass import parse_initial
    from studies.ift_settings import THESIS_INITIAL_RHO
    from workbench.commands import identify_stribeck, simulate_friction, tune_ift
    from workbench.commands._argtypes import finite_float, nonnegative_float

    return [
        (seed, "--seed"), (positive_int("--iterations"), "--iterations"), (positive_float("--mass"), "--mass"),
        (nonnegative_float("--noise"), "--noise"), (finite_float("--kp"), "--kp"), (block_counts, "--blocks"),
        (identify_stribeck._order, "--order"), (identify_stribeck._velocity_range, "--range"),
        (simulate_friction._order, "--order"), (simulate_friction._numbers("--initial-beta"), "--initial-beta"),
        (simulate_friction._gains, "--gain"), (parse_bounds, "--bounds"), (parse_initial, "--initial"),
        (lambda text: tune_ift._initial_rho(text, np.array(THESIS_INITIAL_RHO["1:1"])), "--initial"),
    ]


values = st.one_of(st.text(max_size=24), st.sampled_from(["nan", "inf", "-inf", "1e308", "-0", "0", "1e-320", "",
                                                           "1-3", "2,4", "0:1", "1:0", "a=b", "x=1:2"]))
assignments = st.lists(st.tuples(st.sampled_from(["J1", "C1", "KP", "KI", "F_C", "k", "V_S", "kappa", "bogus", ""]),
                                 st.sampled_from(["=", ":", "==", ""]), values), max_size=4).map(
    lambda items: ",".join(f"{name}{sep}{value}" for name, sep, value in items))


@settings(max_examples=150, deadline=None)
@given(text=st.one_of(values, assignments))
def test_every_argument_parser_returns_or_names_its_flag(text):
    """Any text: a value, or ArgumentTypeError / InputError whose one line names the flag; nothing else."""
    for parse, flag in _argument_parsers():
        try:
            parse(text)
        except (argparse.ArgumentTypeError, InputError) as error:
            message = str(error)
            assert flag in message and "\n" not in message, (flag, text, message)
