"""What every study shares: its output folder, result.json, table.md, progress and provenance.

A study writes into a temporary folder beside its final one; :func:`run_study` renames it into place
only when the study finished, so an interrupted or failed run never leaves half a result and never
destroys the previous one.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
import zlib
from dataclasses import asdict, dataclass, field, is_dataclass
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np

from workbench.recording import Recording

PACKAGES = ("mechworkbench", "casadi", "numpy", "scipy", "cvxpy", "control", "matplotlib", "rerun-sdk")


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages the results depend on."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def cell(thesis, ours) -> dict:
    """One ``{"thesis": x, "ours": y}`` entry of ``result.json``'s tables."""
    return {"thesis": _plain(thesis), "ours": _plain(ours)}


def _plain(value):
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _jsonable(value):
    if is_dataclass(value) and not isinstance(value, type):
        return _jsonable(asdict(value))
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    return _plain(value)


@dataclass
class StudyContext:
    """Handed to a study's ``run``.

    Attributes
    ----------
    name : str
        Study name (the folder under ``--out``).
    folder : Path
        Temporary folder to write figures into; becomes ``<out>/<name>``.
    seed : int
        Seed of every random draw of the study.
    quick : bool
        Reduced settings for tests (each study under ~20 s).
    recording : Recording
        The study's Rerun recording (``recording.rrd`` in ``folder``).
    """

    name: str
    folder: Path
    seed: int
    quick: bool
    recording: Recording
    started: float = field(default_factory=time.perf_counter)

    def rng(self, *key: int) -> np.random.Generator:
        """A generator for one part of the study: the same ``seed`` and ``key`` give the same draws.

        The study's name and the key's length enter the seed sequence, so different studies, and keys
        such as ``(a, b)`` and ``(a, b, 0)``, draw independent streams.
        """
        tag = zlib.crc32(self.name.encode())
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(tag, len(key), *key)))

    def progress(self, message: str) -> None:
        """One progress line on stderr, with the elapsed time."""
        print(f"[{self.name} {time.perf_counter() - self.started:6.1f} s] {message}", file=sys.stderr, flush=True)

    def figure_path(self, name: str) -> Path:
        """Path of a PNG figure in the study folder."""
        return self.folder / f"{name}.png"

    def save_figure(self, fig, name: str) -> Path:
        """Lay out, save (PNG, 120 dpi) and close a matplotlib figure; returns its path."""
        import matplotlib.pyplot as plt

        path = self.figure_path(name)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
        return path


def render_table_md(title: str, result: dict) -> str:
    """Markdown with every thesis table of ``result['tables']`` (thesis beside ours), checks and notes."""
    lines = [f"# {title}", "", f"seed {result['seed']}, {'quick' if result['quick'] else 'full'} run", ""]
    for table_name, rows in result["tables"].items():
        columns = list(dict.fromkeys(c for row in rows.values() for c in row))
        lines.append(f"## Thesis Table {table_name}")
        lines.append("")
        lines.append("| row | " + " | ".join(f"{c} (thesis) | {c} (ours)" for c in columns) + " |")
        lines.append("|---|" + "---|---|" * len(columns))
        for row_name, row in rows.items():
            cells = []
            for c in columns:
                entry = row.get(c, {})
                cells += [_fmt(entry.get("thesis")), _fmt(entry.get("ours"))]
            lines.append(f"| {row_name} | " + " | ".join(cells) + " |")
        lines.append("")
    for title, comparison in result.get("comparisons", {}).items():
        lines += [f"## {title}", "", "| " + " | ".join(["row"] + comparison["columns"]) + " |",
                  "|---|" + "---|" * len(comparison["columns"])]
        for row_name, values in comparison["rows"].items():
            lines.append(f"| {row_name} | " + " | ".join(_fmt(v) for v in values) + " |")
        lines.append("")
    if result.get("checks"):
        lines += ["## Checks", "", "| check | measured | target | pass |", "|---|---|---|---|"]
        for check in result["checks"]:
            lines.append(f"| {check['name']} | {_fmt(check['measured'])} | {check['target']} | {'yes' if check['passed'] else 'NO'} |")
        lines.append("")
    if result.get("findings"):
        lines += ["## Findings", ""] + [f"- {note}" for note in result["findings"]] + [""]
    return "\n".join(lines)


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}" if value != 0 else "0"
    return str(value)


def check(name: str, measured, target: str, passed: bool) -> dict:
    """A study's self-check, reported in result.json and table.md."""
    return {"name": name, "measured": _plain(measured), "target": target, "passed": bool(passed)}


def run_study(name: str, title: str, thesis_tables: list[str], run: Callable[[StudyContext], dict],
              out: Path, seed: int, quick: bool, spawn: bool = False) -> Path:
    """Run one study into a temporary folder and move it to ``out/name`` when it completes.

    ``run`` returns a dict with ``tables``, ``settings`` and optionally ``comparisons`` (tables of our
    own numbers: ``{title: {"columns": [...], "rows": {name: [values]}}}``), ``checks``, ``findings``
    and ``extra``; this function adds provenance and writes ``result.json`` and ``table.md``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{name}.partial-", dir=out))
    try:
        with Recording(f"workbench_{name.replace('-', '_')}", path=scratch / "recording.rrd", spawn=spawn) as recording:
            context = StudyContext(name=name, folder=scratch, seed=seed, quick=quick, recording=recording)
            body = run(context)
            result = {
                "study": name,
                "title": title,
                "thesis_tables": thesis_tables,
                "seed": seed,
                "quick": quick,
                "settings": _jsonable(body["settings"]),
                "versions": package_versions(),
                "tables": _jsonable(body["tables"]),
                "comparisons": _jsonable(body.get("comparisons", {})),
                "checks": _jsonable(body.get("checks", [])),
                "findings": list(body.get("findings", [])),
                "extra": _jsonable(body.get("extra", {})),
                "elapsed_s": round(time.perf_counter() - context.started, 2),
            }
            table_md = render_table_md(title, result)
            recording.log_text("table", table_md)
        (scratch / "result.json").write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
        (scratch / "table.md").write_text(table_md)
        _replace_folder(scratch, out / name)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    return out / name


def _replace_folder(new: Path, final: Path) -> None:
    """Move ``new`` to ``final``; a previous ``final`` is removed only after the new one is in place.

    Ctrl-C and SIGTERM are held back while the two renames run, so a signal never leaves the old
    result moved away and the new one not yet in place.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(new, 0o777 & ~umask)  # mkdtemp made it private
    held = {signal.SIGINT, signal.SIGTERM}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    old = None
    try:
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=final.parent))
            os.replace(final, old / final.name)
        try:
            os.replace(new, final)
        except BaseException:
            if old is not None:  # put the previous result back
                os.replace(old / final.name, final)
                old.rmdir()
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
