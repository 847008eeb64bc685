"""Compile CasADi Functions to native code at run time, with a disk cache and a fallback.

:func:`compiled` generates C for a Function, builds it with the system C compiler into a shared
library and loads it with ``casadi.external``. Libraries are cached under
``$WORKBENCH_CACHE`` (default ``~/.cache/workbench/casadi``) by a hash of the Function's serialised
form, so a Function is compiled once per machine. Where no compiler exists, or compilation fails, or
``WORKBENCH_NO_COMPILE=1`` is set, the Function is returned unchanged and runs in CasADi's virtual
machine: results are identical, only slower.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from collections import OrderedDict
from pathlib import Path

import casadi as ca
import numpy as np

_FAILED: set[str] = set()


def cache_dir() -> Path:
    """Folder holding compiled libraries."""
    root = os.environ.get("WORKBENCH_CACHE") or Path.home() / ".cache" / "workbench" / "casadi"
    return Path(root)


def compiler() -> str | None:
    """Path of the C compiler used, or None when none is available or compilation is disabled."""
    if os.environ.get("WORKBENCH_NO_COMPILE", "") not in ("", "0"):
        return None
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def compiled(fun: ca.Function, flags: tuple[str, ...] = ("-O2",), key: str | None = None) -> ca.Function:
    """Return a natively compiled equivalent of ``fun``, or ``fun`` itself as a fallback.

    Parameters
    ----------
    fun : casadi.Function
        Function to compile (must not call plugins such as CVODES).
    flags : tuple of str
        Compiler optimisation flags.
    key : str, optional
        Identifies ``fun`` in the disk cache. By default the hash of ``fun.serialize()``, which for a
        long ``mapaccum`` is megabytes and costs a large part of a second; callers that build ``fun``
        from small parts pass a key made of those (e.g. the step Function's serialisation and the
        number of samples).

    Returns
    -------
    casadi.Function
        Same name, inputs and outputs as ``fun``.
    """
    cc = compiler()
    if cc is None:
        return fun
    identity = (fun.serialize() if key is None else f"{fun.name()}|{key}").encode()
    key = hashlib.sha256(identity + ca.__version__.encode() + " ".join((cc, *flags)).encode()).hexdigest()[:24]
    if key in _FAILED:
        return fun
    folder = cache_dir()
    library = folder / f"{fun.name()}_{key}.so"
    if not library.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as build:
                source = f"{fun.name()}_{key}.c"
                generator = ca.CodeGenerator(source, {"with_header": False})
                generator.add(fun)
                generator.generate(build + os.sep)
                partial = Path(build) / (library.name + ".part")
                subprocess.run([cc, *flags, "-fPIC", "-shared", str(Path(build) / source), "-o", str(partial), "-lm"],
                               check=True, capture_output=True, text=True, timeout=600)
                os.replace(partial, library)  # atomic: concurrent builders never load half a library
        except (OSError, subprocess.SubprocessError, RuntimeError) as error:
            _FAILED.add(key)
            detail = getattr(error, "stderr", "") or str(error)
            warnings.warn(f"compiling {fun.name()} failed, using CasADi's virtual machine: {detail.strip()[:200]}")
            return fun
    return ca.external(fun.name(), str(library))


_BUFFERS: OrderedDict = OrderedDict()


def _buffer(fun: ca.Function):
    """``fun.buffer()``, kept for the Functions called most recently (building one costs ~0.5 ms)."""
    entry = _BUFFERS.get(id(fun))
    if entry is None or entry[0] is not fun:
        entry = (fun, *fun.buffer())
        _BUFFERS[id(fun)] = entry
        if len(_BUFFERS) > 64:
            _BUFFERS.popitem(last=False)
    else:
        _BUFFERS.move_to_end(id(fun))
    return entry[1], entry[2]


def evaluate(fun: ca.Function, *args) -> list[np.ndarray]:
    """Call ``fun`` on numpy arrays and return numpy arrays, without CasADi ``DM`` conversions.

    Uses CasADi's buffer interface (inputs and outputs are read and written in place, in CasADi's
    column-major order); for a 15000-sample experiment this removes most of the cost of a call.
    Outputs have the Function's matrix shapes. Functions with sparse inputs or outputs go through the
    ordinary call.
    """
    if fun.n_in() != len(args):
        raise ValueError(f"{fun.name()}: expected {fun.n_in()} arguments, got {len(args)}")
    dense = all(fun.sparsity_in(i).is_dense() for i in range(fun.n_in())) and all(
        fun.sparsity_out(i).is_dense() for i in range(fun.n_out()))
    if not dense:
        return [np.array(value, dtype=float) for value in fun.call(list(args))]
    buffer, trigger = _buffer(fun)
    inputs = []
    for i, arg in enumerate(args):
        rows, cols = fun.size_in(i)
        flat = np.ascontiguousarray(np.asarray(arg, dtype=float).reshape(rows, cols).ravel(order="F"))
        inputs.append(flat)  # keep alive until the call returns
        buffer.set_arg(i, memoryview(flat))
    outputs = []
    for i in range(fun.n_out()):
        rows, cols = fun.size_out(i)
        flat = np.empty(rows * cols)
        buffer.set_res(i, memoryview(flat))
        outputs.append(flat.reshape(rows, cols, order="F"))
    trigger()
    return outputs
