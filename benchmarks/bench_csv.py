"""Benchmark: the CSV reader (workbench.io) on a 2-million-row road, time and peak memory, against numpy.loadtxt.

Target (issue 12, item 7): loaders stream rather than hold several copies, peak memory at most ~5x the numeric
size of the data; a 2M-row file reads in a few seconds.

Cases (a ``t, zr_dot`` road of ``--rows`` rows at 1 ms written by plain Python with ``repr`` cells, ~63 MB of text
for 2M rows, in a temporary folder removed at exit):

* ``read_columns(path, ("t", "zr_dot"))``: the reader alone (chunks of ~1 MB parsed by numpy's C parser, every
  rule of the module notes checked);
* ``load_road(path)``: the reader, the uniform-sampling check and the ``Road`` (which adds the integrated ``zr``);
* baseline: ``numpy.loadtxt(path, delimiter=",", skiprows=1)``, which checks none of the rules.

Time: median of ``--repeats`` calls (gc off). Memory: the peak traced by ``tracemalloc`` during one call (numpy
reports its buffers to it), as a multiple of the numeric size ``rows x 2 x 8`` bytes of the two columns; the
process's maximum resident set size is printed too (it includes the interpreter and the imported libraries).

Run: ``python benchmarks/bench_csv.py [--quick] [--strict] [--rows N]``.
"""

from __future__ import annotations

import sys

from _common import make_parser, parse_args

_PARSER = make_parser(__doc__, quick_help="200k rows, one repeat (a smoke run)", repeats_help="timed calls (default 3)",
                      seed_help="unused (the road is a deterministic sine)")
_PARSER.add_argument("--rows", type=int, default=2_000_000, help="rows of the road file (default 2 000 000)")
ARGS = parse_args(_PARSER)

import resource  # noqa: E402
import tempfile  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from _common import machine_line, measure  # noqa: E402
from workbench.io import read_columns  # noqa: E402
from workbench.road import load_road  # noqa: E402

PEAK_TARGET = 5.0  # x numeric size
TIME_TARGET = 5.0  # s for load_road of 2M rows on the shared 2-core machine


def _write_road(path: Path, rows: int) -> None:
    with path.open("w") as handle:
        handle.write("t,zr_dot\n")
        step = 100_000
        for start in range(0, rows, step):
            k = np.arange(start, min(rows, start + step))
            handle.writelines(f"{a!r},{b!r}\n" for a, b in zip((k * 1e-3).tolist(), (0.01 * np.sin(k * 0.02)).tolist()))


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def main() -> int:
    rows = 200_000 if ARGS.quick and ARGS.rows == 2_000_000 else ARGS.rows
    repeats = ARGS.repeats or (1 if ARGS.quick else 3)
    print(f"# bench_csv: {rows} rows; {machine_line()}")
    with tempfile.TemporaryDirectory(prefix="bench_csv_") as folder:
        path = Path(folder) / "road.csv"
        _write_road(path, rows)
        numeric = rows * 2 * 8
        print(f"file {path.stat().st_size / 1e6:.1f} MB of text, numeric size {numeric / 1e6:.1f} MB")
        cases = {
            "read_columns": lambda: read_columns(path, ("t", "zr_dot")),
            "load_road": lambda: load_road(path),
            "numpy.loadtxt (baseline, no checks)": lambda: np.loadtxt(path, delimiter=",", skiprows=1),
        }
        times, peaks = {}, {}
        for name, fn in cases.items():
            times[name] = measure(fn, repeats, warmup=False).median
            peaks[name] = _peak(fn)
            print(f"{name:<38} {times[name]:6.2f} s  peak {peaks[name] / 1e6:7.1f} MB = {peaks[name] / numeric:4.2f}x numeric")
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
        print(f"max resident set size of this process: {rss:.0f} MB")
        baseline = times["numpy.loadtxt (baseline, no checks)"]
        print(f"read_columns / loadtxt time: {times['read_columns'] / baseline:.2f}")
    failures = []
    if peaks["load_road"] > PEAK_TARGET * numeric:
        failures.append(f"load_road peak {peaks['load_road'] / numeric:.2f}x > {PEAK_TARGET}x")
    if rows >= 2_000_000 and times["load_road"] > TIME_TARGET:
        failures.append(f"load_road {times['load_road']:.2f} s > {TIME_TARGET} s")
    print("targets: " + ("met" if not failures else "FAILED: " + "; ".join(failures)))
    return 1 if failures and ARGS.strict else 0


if __name__ == "__main__":
    sys.exit(main())
