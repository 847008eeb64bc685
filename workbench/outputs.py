"""Writing results: each output path is checked before any work, each file is written atomically.

:func:`check_output` refuses, before a fit or a simulation starts, an output that is an input file
(or the same file by another name: a symbolic or hard link), lies under one, is a folder where a file
is expected (or the reverse), or whose nearest existing parent is not a writable folder.
:func:`write_json_atomically` writes through a temporary file in the target folder and a rename, so
a reader never sees half a file and an interrupted write leaves the previous file as it was.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from workbench.errors import InputError


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists() or candidate.is_symlink():
            return candidate
    return Path(path.anchor or ".")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path, flag: str, inputs: Iterable = (), kind: str = "file") -> Path:
    """Refuse an output path that could destroy data or fail only after the work; return it resolved.

    Parameters
    ----------
    path : str or Path
        The output (``--json``, ``--plot`` stem, ``--out`` folder).
    flag : str
        The flag's name, for the message.
    inputs : iterable of str or Path
        The command's input files (``--data``, ``--plant``, ``--road``, ...); ``None`` entries are skipped.
    kind : {"file", "folder"}
        What the command writes at ``path``.

    Raises
    ------
    InputError
        One line naming ``flag``: the path is (or is a link to) an input, lies under an input or inside
        an input's place, is the wrong kind, or its nearest existing parent is not a writable folder.
    """
    if kind not in ("file", "folder"):
        raise InputError(f"kind: 'file' or 'folder', got {kind!r}")
    raw = Path(path)
    if kind == "file" and (str(path) == "" or raw.name in ("", ".", "..")):
        raise InputError(f"{flag}: {str(path)!r} names no file")
    target = Path(os.path.abspath(raw))
    resolved = target.resolve()
    for source in inputs:
        if source is None:
            continue
        source = Path(source)
        source_resolved = Path(os.path.abspath(source)).resolve()
        if resolved == source_resolved or _same_file(target, source):
            raise InputError(f"{flag}: {str(path)!r} is the input file {str(source)!r}; writing there would "
                             f"destroy it, so give another name")
        if source_resolved in resolved.parents:
            raise InputError(f"{flag}: {str(path)!r} lies under the input file {str(source)!r}")
    if kind == "file" and resolved.is_dir():
        raise InputError(f"{flag}: {str(path)!r} is a folder; give a file name")
    if kind == "folder" and resolved.exists() and not resolved.is_dir():
        raise InputError(f"{flag}: {str(path)!r} exists and is not a folder")
    parent = _nearest_existing(resolved if kind == "folder" else resolved.parent)
    if not parent.is_dir():
        raise InputError(f"{flag}: cannot write {str(path)!r}: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: cannot write {str(path)!r}: the folder {str(parent)!r} is not writable")
    return resolved


def finite_json(value):
    """``value`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_text_atomically(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename; nothing is left on failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(partial, 0o666 & ~umask)  # mkstemp made it private
        os.replace(partial, path)
    except BaseException:
        if os.path.exists(partial):
            os.remove(partial)
        raise


def write_json_atomically(path, payload: dict) -> None:
    """``payload`` as indented JSON (non-finite floats as null) at ``path``, atomically."""
    write_text_atomically(path, json.dumps(finite_json(payload), indent=2, allow_nan=False) + "\n")
