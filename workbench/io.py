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
        Missing file or columns, non-numeric, NaN or inf entries (with their row), non-increasing or
        non-uniform ``t``, or fewer than ``min_samples`` rows.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"data: no such file {str(path)!r}")
    with path.open(newline="") as handle:
        reader = csv.reader(line for line in handle if line.strip() and not line.lstrip().startswith("#"))
        try:
            header = [name.strip() for name in next(reader)]
        except StopIteration:
            raise InputError(f"data: {path.name} is empty") from None
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputError(f"data: {path.name} lacks column(s) {', '.join(missing)} (header is {', '.join(header)}); "
                             f"expected a header row with {', '.join(columns)}")
        index = [header.index(c) for c in columns]
        rows = []
        for line_number, row in enumerate(reader, start=2):
            values = []
            for name, i in zip(columns, index):
                text = row[i].strip() if i < len(row) else ""
                try:
                    value = float(text)
                except ValueError:
                    raise InputError(f"data: line {line_number}, column {name}: {text!r} is not a number") from None
                if not math.isfinite(value):
                    raise InputError(f"data: line {line_number}, column {name}: {text} (NaN or inf is not allowed)")
                values.append(value)
            rows.append(values)
    if len(rows) < max(min_samples, 2):
        raise InputError(f"data: {path.name} has {len(rows)} samples, need at least {max(min_samples, 2)}")
    table = np.array(rows)
    t = table[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0])
        raise InputError(f"data: column t is not increasing at line {k + 3} ({t[k]} then {t[k + 1]})")
    Ts = float(np.median(dt))
    deviation = np.abs(dt - Ts) / Ts
    if np.any(deviation > UNIFORM_TOLERANCE + 1e-9 * t.max() / Ts):
        k = int(np.argmax(deviation))
        raise InputError(f"data: column t is not uniformly sampled (interval {dt[k]:.6g} s at line {k + 3}, "
                         f"median {Ts:.6g} s); resample the record first")
    return ExperimentData(t=t, u=table[:, 1], y=table[:, 2], Ts=Ts, meta={"source": str(path)})


def write_csv(path, data: ExperimentData) -> None:
    """Write ``data`` in the format :func:`load_csv` reads."""
    with Path(path).open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(REQUIRED_COLUMNS)
        for row in zip(data.t, data.u, data.y):
            writer.writerow([repr(float(v)) for v in row])
