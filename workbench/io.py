"""Reading user data: the one CSV reader of every command, every problem named in one line.

Every record the workbench reads (``t, u, y`` records of ``identify torsional``, ``t, u, v`` of
``identify gms``, ``v, f`` Stribeck curves, ``t, x, v, F`` MR damper records, ``t, zr_dot`` roads)
goes through :func:`read_table` with the same rules:

* **Encoding**: UTF-8, with or without a byte-order mark (what spreadsheet exports write). Any other
  encoding is refused with the line of the first byte that is not UTF-8.
* **Layout**: comma separated, line ends ``\\n``, ``\\r\\n`` or ``\\r``. The first line that is not
  skipped is the header row; names are stripped of spaces. Cells may be quoted (``"t"``) but a quoted
  cell must close on its own line.
* **Skipped** anywhere: comment lines (first character that is not a space is ``#``) and blank lines
  (nothing but spaces and commas). Line numbers in messages are the file's (the first line is 1).
* **Header**: a name that appears twice is refused (unnamed columns, an empty name, are allowed and
  never read). A column the command needs and the header lacks is named, with the header shown.
* **Rows**: exactly as many fields as the header; a row with more or fewer is refused with its line
  (a likely decimal comma, ``0,0123`` split in two fields, is pointed at with its column). Columns the
  command does not read may hold anything. A cell it reads must be a decimal number
  ``[+-]digits[.digits][e[+-]digits]`` (spaces around it are ignored): a decimal comma is refused with
  the hint to use a decimal point; text, an empty cell, NaN or inf are refused; so is
  ``|value| > 1e150`` (``MAX_MAGNITUDE``), whose square would overflow in a sum of squares.

Uniform sampling (:func:`sampling_interval`, :func:`check_uniform`; the same rule for every record and
for roads):

* ``t`` strictly increasing; the step ``Ts`` is the median interval (or the given step of a road).
* Every interval must lie within ``UNIFORM_TOLERANCE * Ts + 4 ulp(max |t|)`` of ``Ts``. On a 1 ms record
  the relative tolerance 1e-5 is 1e-8 s: time stamps jittered by +-1e-9 s (1e-6 of the step each, so an
  interval by at most 2e-9 s) are accepted, an interval off by more than 1e-8 s is refused (jitter of
  +-1e-8 s on every stamp is, as soon as two neighbours move apart). The 4 ulp are the double
  rounding of the time stamps themselves (each is exact to half an ulp of its magnitude, so an interval
  and the median to one ulp each), *not* a tolerance that grows with ``|t|`` faster than the rounding
  does: at ``t ~ 1.7e9`` (epoch seconds) the allowance is 9.5e-7 s, so +-10 % jitter or a gap on a
  1 ms record are found at any offset of ``t``.
* An interval above ``GAP_STEPS = 1.5`` steps is reported as a gap, with its lines.
* When the rounding allowance exceeds ``RESOLUTION_LIMIT`` (1 %) of the step, the time column cannot
  show whether the record is uniform: refused with the hint to subtract the start time.

Memory and speed: the file is read in chunks of about 1 MB of text. A chunk of plain numbers is parsed
by :func:`numpy.loadtxt` (C); so is a chunk with text in columns that are not read, whose field count per
line is then taken from its commas. Any other chunk (comments, blank lines, quotes, an error) is parsed
line by line by the csv module with the rules above, so every message comes from one place. Only the
needed columns are kept, as one float64 array each: a 2-million-row road reads in ~1-2 s and peaks at
about 2x its numeric size (``read_columns``; 3x for ``load_road``, which also integrates ``zr``) (``benchmarks/bench_csv.py``).
"""

from __future__ import annotations

import csv
import io
import re
import warnings
from bisect import bisect_right
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.errors import InputError
from workbench.experiment import ExperimentData

REQUIRED_COLUMNS = ("t", "u", "y")
UNIFORM_TOLERANCE = 1e-5  # relative deviation of a sampling interval from the step
ROUNDING_ULPS = 4  # allowance for the double rounding of the time stamps, in ulp of max |t|
RESOLUTION_LIMIT = 0.01  # largest rounding allowance accepted, as a fraction of the step
GAP_STEPS = 1.5  # an interval longer than this many steps is a gap
MAX_MAGNITUDE = 1e150  # largest |value| of a cell: its square stays far below the float64 maximum
CHUNK_CHARACTERS = 1 << 20  # text read per chunk (about 1 MB: its parsing needs ~10 MB)

_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_INTEGER = re.compile(r"\s*[+-]?[0-9]+")
_FRACTION = re.compile(r"[0-9]+(?:[eE][+-]?[0-9]+)?\s*")


@dataclass(frozen=True)
class Table:
    """Numeric columns read from a CSV file, with the file's line of every row.

    Attributes
    ----------
    source : str
        The file's name, for messages.
    header : tuple of str
        Every column name of the header row, stripped.
    columns : dict of str to ndarray
        The columns that were asked for and found, float64, one entry per data row.
    """

    source: str
    header: tuple
    columns: dict
    _segments: tuple  # (first row, first line, line of every row or None when consecutive), by first row

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    @property
    def n_rows(self) -> int:
        """Number of data rows."""
        return next(iter(self.columns.values())).size if self.columns else 0

    def line(self, row: int) -> int:
        """The file's line number (from 1) of data row ``row`` (from 0)."""
        i = bisect_right([s[0] for s in self._segments], row) - 1
        first_row, first_line, lines = self._segments[i]
        return first_line + (row - first_row) if lines is None else int(lines[row - first_row])


def _short(text: str, limit: int = 40) -> str:
    """``repr`` of a cell, cut to ``limit`` characters so a message stays one short line."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _names(header, limit: int = 12) -> str:
    shown = ", ".join(name if name else "(unnamed)" for name in header[:limit])
    return shown + (f", ... ({len(header)} columns)" if len(header) > limit else "")


def _skipped(line: str) -> bool:
    """A comment line (first non-space character ``#``) or a blank line (only spaces and commas)."""
    stripped = line.strip()
    return not stripped or stripped[0] == "#" or not stripped.replace(",", "").strip()


def _fields(line: str, where: str) -> list[str]:
    """The fields of one line by the csv module (RFC 4180 quoting), a broken line named."""
    try:
        return next(csv.reader([line], strict=True))
    except csv.Error as error:
        text = str(error)
        if "field limit" in text:
            reason = f"a cell longer than {csv.field_size_limit()} characters"
        elif '"' in line:
            reason = "a quote that does not close on this line, or a quote inside a cell"
        else:
            reason = text
        raise InputError(f"{where}: cannot split the line into fields ({reason})") from None


def _cell_value(text: str, where: str) -> float:
    """One cell as a float by the reader's rule (module notes), or an :class:`InputError` naming ``where``."""
    stripped = text.strip()
    if not stripped:
        raise InputError(f"{where}: empty cell")
    if "," in stripped:
        raise InputError(f"{where}: {_short(stripped)} has a comma; use a decimal point (and no thousands "
                         f"separator)")
    if _NON_FINITE.fullmatch(stripped):
        raise InputError(f"{where}: {_short(stripped)} (NaN or inf is not allowed)")
    if not _NUMBER.fullmatch(stripped):
        raise InputError(f"{where}: {_short(stripped)} is not a number")
    value = float(stripped)
    if not abs(value) <= MAX_MAGNITUDE:
        raise InputError(f"{where}: {_short(stripped)} is too large (|value| > 1e150: its square "
                         f"would overflow)")
    return value


def _width_error(fields, header, where_line: str) -> InputError:
    """A row with more or fewer fields than the header, a likely decimal comma pointed at."""
    n, width = len(fields), len(header)
    if n > width:
        for k in range(n - 1):
            if _INTEGER.fullmatch(fields[k]) and _FRACTION.fullmatch(fields[k + 1]):
                column = header[k] if k < width and header[k] else f"number {k + 1}"
                cell = f"{fields[k].strip()},{fields[k + 1].strip()}"
                return InputError(f"{where_line}, column {column}: {cell!r} looks like a decimal comma (the row has "
                                  f"{n} fields, the header {width}); use a decimal point")
        return InputError(f"{where_line}: {n} fields but the header has {width} ({_names(header)}); field {width + 1} "
                          f"({_short(fields[width].strip())}) has no column")
    missing = ", ".join(name if name else "(unnamed)" for name in header[n:])
    return InputError(f"{where_line}: {n} field{'s' if n != 1 else ''} but the header has {width} "
                      f"({_names(header)}); missing {missing}")


def _exact_chunk(lines, first_line, header, wanted, prefix):
    """Parse ``lines`` one by one with every rule; returns the wanted columns and the line of every row."""
    width = len(header)
    values = [[] for _ in wanted]
    kept = []
    for offset, line in enumerate(lines):
        if _skipped(line):
            continue
        number = first_line + offset
        where_line = f"{prefix} line {number}"
        fields = _fields(line, where_line)
        if len(fields) != width:
            raise _width_error(fields, header, where_line)
        for column_values, (name, i) in zip(values, wanted):
            column_values.append(_cell_value(fields[i], f"{where_line}, column {name}"))
        kept.append(number)
    return [np.array(v, dtype=float) for v in values], np.array(kept, dtype=np.int64)


def _loadtxt(text, usecols=None):
    """numpy's C parser on a chunk, None where it refuses (the exact path then names the problem)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.loadtxt(io.StringIO(text), delimiter=",", dtype=float, ndmin=2, comments=None, quotechar=None,
                              usecols=usecols)
    except ValueError:
        return None


def _fields_per_line(text: str, n_lines: int) -> np.ndarray | None:
    """Fields on each line of an ASCII chunk without quotes (commas + 1), or None for other text."""
    if '"' in text or not text.isascii():
        return None
    codes = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
    line_of_comma = np.searchsorted(np.flatnonzero(codes == 10), np.flatnonzero(codes == 44))
    return np.bincount(line_of_comma, minlength=n_lines) + 1


def _fast_chunk(text, n_lines, width, index):
    """The wanted columns of a chunk of plain numbers by numpy's C parser, or None to take the exact path.

    All columns numeric: one ``loadtxt`` (which checks the field count). Text in columns not read: the field
    count of every line from its commas, then ``loadtxt`` of the wanted columns only.
    """
    if text.startswith("\n") or text.endswith("\n") or "\n\n" in text:  # a blank line would shift the rows
        return None
    block = _loadtxt(text)
    if block is not None and block.shape == (n_lines, width):
        selected = block[:, index]
    else:
        fields = _fields_per_line(text, n_lines)
        if fields is None or fields.size != n_lines or np.any(fields != width):
            return None
        selected = _loadtxt(text, usecols=index)
        if selected is None or selected.shape != (n_lines, len(index)):
            return None
    if not np.all(np.abs(selected) <= MAX_MAGNITUDE):  # NaN, inf or too large: the exact path names it
        return None
    return [np.ascontiguousarray(selected[:, j]) for j in range(len(index))]


def _open_text(path: Path, label: str):
    if not path.exists():
        raise InputError(f"{label}: no such file {str(path)!r}")
    if not path.is_file():
        raise InputError(f"{label}: {str(path)!r} is not a file")
    try:
        return path.open(encoding="utf-8-sig", newline=None)
    except OSError as error:
        raise InputError(f"{label}: cannot read {str(path)!r} ({error.strerror or type(error).__name__})") from None


def _not_utf8(path: Path, label: str) -> InputError:
    """The line and byte of the first text that is not UTF-8."""
    with path.open("rb") as handle:
        for number, raw in enumerate(handle, start=1):
            if number == 1 and raw.startswith(b"\xef\xbb\xbf"):
                raw = raw[3:]
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError as error:
                return InputError(f"{label}: {path.name} line {number} is not UTF-8 text (byte "
                                  f"0x{raw[error.start]:02x} at character {error.start + 1}); save the file as UTF-8")
    return InputError(f"{label}: {path.name} is not UTF-8 text; save the file as UTF-8")


def _check_names(columns, what: str) -> tuple[str, ...]:
    if isinstance(columns, str) or not all(isinstance(c, str) and c for c in columns):
        raise InputError(f"{what}: expected a tuple of non-empty column names, got {columns!r}")
    columns = tuple(columns)
    if len(set(columns)) != len(columns):
        raise InputError(f"{what}: a column is named twice in {columns!r}")
    return columns


def read_table(path, columns, optional=(), *, label: str = "data") -> Table:
    """The named numeric columns of a CSV file by the rules of the module notes.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    columns : tuple of str
        Columns that must be present.
    optional : tuple of str
        Columns read when present.
    label : str
        What the messages start with: the command's name for the file (``data``, ``road``).

    Returns
    -------
    Table
        The columns found, float64, and the file line of every row.

    Raises
    ------
    InputError
        One line naming the file's line and column: missing or unreadable file, not UTF-8, no header, a
        duplicated or missing column, a row with more or fewer fields than the header, a cell that is
        not a finite decimal number of magnitude <= 1e150, or no data rows.
    """
    columns = _check_names(columns, "columns")
    if not columns:
        raise InputError("columns: expected at least one column name")
    optional = tuple(c for c in _check_names(optional, "optional") if c not in columns)
    path = Path(path)
    handle = _open_text(path, label)
    try:
        with handle:
            return _read(handle, path.name, columns, optional, label)
    except UnicodeDecodeError:
        raise _not_utf8(path, label) from None


def _read(handle, source, columns, optional, label) -> Table:
    prefix = f"{label}: {source}"
    line_number = 0
    for line in iter(handle.readline, ""):
        line_number += 1
        if not _skipped(line):
            header = tuple(name.strip() for name in _fields(line.rstrip("\n"), f"{prefix} line {line_number}"))
            break
    else:
        raise InputError(f"{prefix} is empty (no header row)")
    seen = {}
    for position, name in enumerate(header, start=1):
        if name and name in seen:
            raise InputError(f"{prefix} line {line_number}: column name {name!r} appears twice in the header "
                             f"(columns {seen[name]} and {position}); rename one")
        seen[name] = position
    missing = [c for c in columns if c not in seen]
    if missing:
        hints = []
        if len(header) == 1 and any(s in header[0] for s in ";\t|"):
            hints.append("the header is one field: separate the columns by commas")
        folded = {name.lower(): name for name in header}
        near = [f"{folded[c.lower()]!r} for {c!r}" for c in missing if c.lower() in folded]
        if near:
            hints.append(f"names are case-sensitive ({', '.join(near)})")
        raise InputError(f"{prefix} lacks column(s) {', '.join(missing)} (header is {_names(header)}); "
                         f"expected a header row with {', '.join(columns)}" + "".join(f"; {h}" for h in hints))
    wanted = [(name, header.index(name)) for name in columns + tuple(c for c in optional if c in seen)]
    index = [i for _, i in wanted]
    parts = [[] for _ in wanted]
    segments = []
    rows = 0
    next_line = line_number + 1
    pending = ""
    while True:
        block = handle.read(CHUNK_CHARACTERS)
        if block:
            text = pending + block
            cut = text.rfind("\n")
            if cut < 0:
                pending = text
                continue
            text, pending = text[:cut], text[cut + 1:]
        elif pending:
            text, pending = pending, ""
        else:
            break
        n_lines = text.count("\n") + 1
        arrays = _fast_chunk(text, n_lines, len(header), index)
        if arrays is None:
            arrays, kept = _exact_chunk(text.split("\n"), next_line, header, wanted, prefix)
            if kept.size:
                segments.append((rows, int(kept[0]), kept))
        else:
            segments.append((rows, next_line, None))
        for part, array in zip(parts, arrays):
            if array.size:
                part.append(array)
        rows += arrays[0].size
        next_line += n_lines
    if rows == 0:
        raise InputError(f"{prefix} has a header but no data rows")
    table = {name: (part[0] if len(part) == 1 else np.concatenate(part)) for (name, _), part in zip(wanted, parts)}
    del parts
    return Table(source=source, header=header, columns=table, _segments=tuple(segments))


def read_columns(path, columns: tuple[str, ...], *, label: str = "data") -> tuple[np.ndarray, ...]:
    """The named numeric columns of a CSV file, in the order asked (:func:`read_table`).

    Raises
    ------
    InputError
        As :func:`read_table`.
    """
    table = read_table(path, columns, label=label)
    return tuple(table[name] for name in _check_names(columns, "columns"))


def load_csv(path, columns: tuple[str, ...] = REQUIRED_COLUMNS, min_samples: int = 2, *,
             label: str = "data") -> ExperimentData:
    """Load a uniformly sampled ``t, u, y`` record.

    Parameters
    ----------
    path : str or Path
        CSV file with a header row (module notes).
    columns : tuple of str
        Names of the time, input and output columns.
    min_samples : int
        Fewest rows accepted.
    label : str
        What the messages start with.

    Returns
    -------
    ExperimentData
        With ``Ts`` the median sampling interval and ``t`` starting where the file starts.

    Raises
    ------
    InputError
        As :func:`read_table`, and for non-increasing or non-uniform ``t`` (:func:`sampling_interval`) or
        fewer than ``min_samples`` rows.
    """
    columns = _check_names(columns, "columns")
    if len(columns) != 3:
        raise InputError(f"columns: expected the names of the time, input and output columns, got {columns!r}")
    table = read_table(path, columns, label=label)
    t, u, y = (table[name] for name in columns)
    need = max(int(min_samples), 2)
    if t.size < need:
        raise InputError(f"{label}: {table.source} has {t.size} samples, need at least {need}")
    Ts = sampling_interval(t, label=f"{label}: {table.source}", column=columns[0], line=table.line)
    return ExperimentData(t=t, u=u, y=y, Ts=Ts, meta={"source": str(path)})


def sampling_interval(t, *, label: str = "data", column: str = "t", line=None) -> float:
    """The step (s) of a uniformly sampled time column: its median interval, checked by :func:`check_uniform`.

    Parameters
    ----------
    t : array_like, shape (N,)
        Time stamps, N >= 2.
    label : str
        What the messages start with.
    column : str
        The column's name in the file.
    line : callable or None
        ``line(k)``: the file line of sample ``k`` (from 0), named in messages; None names samples (from 1).

    Raises
    ------
    InputError
        Non-increasing or non-uniform ``t`` (module notes), or fewer than 2 finite samples.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"{label}: column {column} needs at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{label}: column {column} has a NaN or inf at {_where(int(np.flatnonzero(~np.isfinite(t))[0]), line)}")
    dt = np.diff(t)
    _check_increasing(t, dt, label, column, line)
    step = float(np.median(dt))
    _check_steps(t, dt, step, label, column, line)
    return step


def check_uniform(t, step: float, *, label: str = "data", column: str = "t", line=None) -> None:
    """Refuse a time column that does not increase by ``step`` (s) at every sample, by the rule of the module notes.

    Raises
    ------
    InputError
        Non-increasing ``t``, an interval off the step by more than ``UNIFORM_TOLERANCE * step`` plus the
        rounding of ``t``, a gap, or time stamps too coarse to tell.
    """
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    _check_increasing(t, dt, label, column, line)
    _check_steps(t, dt, float(step), label, column, line)


def _where(k: int, line) -> str:
    return f"line {line(k)}" if line is not None else f"sample {k + 1}"


def _between(k: int, line) -> str:
    return (f"between lines {line(k)} and {line(k + 1)}" if line is not None
            else f"between samples {k + 1} and {k + 2}")


def _check_increasing(t, dt, label, column, line):
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        k = int(bad[0])
        raise InputError(f"{label}: column {column} is not increasing {_between(k, line)} ({float(t[k])!r} then {float(t[k + 1])!r})")


def _check_steps(t, dt, step, label, column, line):
    rounding = ROUNDING_ULPS * float(np.spacing(max(abs(t[0]), abs(t[-1]))))
    if rounding > RESOLUTION_LIMIT * step:
        raise InputError(f"{label}: column {column} is too coarse to check its sampling: at |t| = {max(abs(t[0]), abs(t[-1])):.6g} s "
                         f"a time stamp is rounded to {rounding / ROUNDING_ULPS:.2g} s, more than "
                         f"{RESOLUTION_LIMIT:.0%} of the step {step:.6g} s; subtract the start time before saving")
    off = np.flatnonzero(np.abs(dt - step) > UNIFORM_TOLERANCE * step + rounding)
    if not off.size:
        return
    k = int(off[0])
    others = f"; {off.size} of {dt.size} intervals are off" if off.size > 1 else ""
    if dt[k] > GAP_STEPS * step:
        raise InputError(f"{label}: column {column} is not uniformly sampled: a gap of {dt[k]:.6g} s "
                         f"({dt[k] / step:.4g} steps of {step:.6g} s) {_between(k, line)} ({float(t[k])!r} then {float(t[k + 1])!r})"
                         f"{others}; fill or split the record")
    raise InputError(f"{label}: column {column} is not uniformly sampled: interval {dt[k]:.6g} s {_between(k, line)} "
                     f"({float(t[k])!r} then {float(t[k + 1])!r}) is off the step {step:.6g} s by {abs(dt[k] - step) / step:.2g} of "
                     f"it (allowed {UNIFORM_TOLERANCE:g}){others}; resample the record first")


def write_csv(path, data) -> None:
    """Write a record in the format :func:`read_table` reads, every value exactly (shortest round-trip repr).

    Parameters
    ----------
    path : str or Path
        The file to write.
    data : ExperimentData or mapping of str to array_like
        An ``ExperimentData`` is written as columns ``t, u, y``; a mapping as its columns in its order.
    """
    if isinstance(data, ExperimentData):
        data = {"t": data.t, "u": data.u, "y": data.y}
    if not isinstance(data, Mapping) or not data:
        raise InputError(f"data: expected ExperimentData or a mapping of column names to arrays, got {type(data).__name__}")
    names = _check_names(tuple(data), "data")
    arrays = [np.asarray(data[name], dtype=float).ravel() for name in names]
    if len({a.size for a in arrays}) != 1:
        raise InputError(f"data: columns {', '.join(names)} differ in length ({', '.join(str(a.size) for a in arrays)})")
    with Path(path).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(names)
        columns = [a.tolist() for a in arrays]
        handle.writelines(",".join(map(repr, row)) + "\n" for row in zip(*columns))
