"""Reading user data: CSV records of ``t, u, y`` with every problem named in one line.

Format: a header row naming the columns ``t`` (s), ``u`` (N m) and ``y`` (rad/s) in any order
(other columns are ignored), one row per sample, comma separated, uniform sampling.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from workbench.errors import InputError
from workbench.experiment import ExperimentData

REQUIRED_COLUMNS = ("t", "u", "y")
UNIFORM_TOLERANCE = 1e-6  # relative deviation of a sampling interval from the median interval


def read_columns(path, columns: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """The named numeric columns of a CSV file with a header row, every problem named in one line.

    Columns may come in any order and others are ignored; ``#`` lines and blank lines are skipped;
    line numbers in messages are the file's.

    Raises
    ------
    InputError
        Missing or unreadable file, missing columns, a non-numeric, NaN or inf entry, or no rows.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"data: no such file {str(path)!r}")
    try:
        handle = path.open(newline="")
    except OSError as error:
        raise InputError(f"data: cannot read {str(path)!r} ({type(error).__name__})") from None
    with handle:
        try:
            lines = [(n, line) for n, line in enumerate(handle, start=1)
                     if line.strip() and not line.lstrip().startswith("#")]
        except UnicodeDecodeError:
            raise InputError(f"data: {path.name} is not a text file") from None
    if not lines:
        raise InputError(f"data: {path.name} is empty")
    rows = list(csv.reader(line for _, line in lines))
    header = [name.strip() for name in rows[0]]
    missing = [c for c in columns if c not in header]
    if missing:
        raise InputError(f"data: {path.name} lacks column(s) {', '.join(missing)} (header is {', '.join(header)}); "
                         f"expected a header row with {', '.join(columns)}")
    index = [header.index(c) for c in columns]
    values = []
    for (line_number, _), row in zip(lines[1:], rows[1:]):
        entry = []
        for name, i in zip(columns, index):
            text = row[i].strip() if i < len(row) else ""
            try:
                value = float(text)
            except ValueError:
                raise InputError(f"data: line {line_number}, column {name}: {text!r} is not a number") from None
            if not math.isfinite(value):
                raise InputError(f"data: line {line_number}, column {name}: {text} (NaN or inf is not allowed)")
            entry.append(value)
        values.append(entry)
    if not values:
        raise InputError(f"data: {path.name} has a header but no rows")
    table = np.array(values)
    return tuple(table[:, j] for j in range(len(columns)))


def load_csv(path, columns: tuple[str, ...] = REQUIRED_COLUMNS, min_samples: int = 2) -> ExperimentData:
    """Load a uniformly sampled ``t, u, y`` record.

    Parameters
    ----------
    path : str or Path
        CSV file with a header row.
    columns : tuple of str
        Names of the time, input and output columns.
    min_samples : int
        Fewest rows accepted.

    Returns
    -------
    ExperimentData
        With ``Ts`` the median sampling interval and ``t`` starting where the file starts.

    Raises
    ------
    InputError
        As :func:`read_columns`, and for non-increasing or non-uniform ``t`` or fewer than
        ``min_samples`` rows.
    """
    t, u, y = read_columns(path, columns)
    path = Path(path)
    if t.size < max(min_samples, 2):
        raise InputError(f"data: {path.name} has {t.size} samples, need at least {max(min_samples, 2)}")
    return ExperimentData(t=t, u=u, y=y, Ts=sampling_interval(t), meta={"source": str(path)})


def sampling_interval(t: np.ndarray) -> float:
    """The median interval (s) of a time column, or an :class:`InputError` where ``t`` does not increase
    or is not uniformly sampled (within ``UNIFORM_TOLERANCE`` of the median)."""
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0])
        raise InputError(f"data: column t is not increasing after sample {k + 1} ({t[k]} then {t[k + 1]})")
    Ts = float(np.median(dt))
    deviation = np.abs(dt - Ts) / Ts
    if np.any(deviation > UNIFORM_TOLERANCE + 1e-9 * np.abs(t).max() / Ts):
        k = int(np.argmax(deviation))
        raise InputError(f"data: column t is not uniformly sampled (interval {dt[k]:.6g} s after sample {k + 1}, "
                         f"median {Ts:.6g} s); resample the record first")
    return Ts


def write_csv(path, data: ExperimentData) -> None:
    """Write ``data`` in the format :func:`load_csv` reads."""
    with Path(path).open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(REQUIRED_COLUMNS)
        for row in zip(data.t, data.u, data.y):
            writer.writerow([repr(float(v)) for v in row])
