"""Resource limits checked before work: a request whose memory can be bounded from its flags is refused,
with a one-line estimate, when it exceeds what the machine has.

The per-sample footprints are measured (peak resident memory of the command over a range of lengths,
``/usr/bin/time -v``, rounded up); :func:`require_memory` allows at most :data:`MEMORY_SHARE` of the
memory the machine has available now.
"""

from __future__ import annotations

import os

from workbench.errors import InputError

MEMORY_SHARE = 0.8  # the largest share of the available memory a request may plan to use


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable`` of /proc/meminfo, else physical memory)."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 2**40  # unknown: do not refuse


def format_bytes(n: float) -> str:
    """``1.5 GiB``-style size."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{n:.0f} B"
        n /= 1024
    raise AssertionError  # unreachable


def require_memory(flag: str, value: float, base_bytes: float, bytes_per_unit: float, what: str, unit: str = "",
                   extra: float = 0.0) -> None:
    """Refuse a request whose memory, ``base_bytes + bytes_per_unit (value + extra)``, exceeds
    :data:`MEMORY_SHARE` of the available memory; the message gives the estimate and the largest ``value`` that fits.

    Parameters
    ----------
    flag, value
        The flag that sets the size and the value given.
    base_bytes, bytes_per_unit : float
        The measured footprint: a fixed part and the part per unit of ``value``.
    what : str
        What would need the memory ("an experiment of 1e9 s").
    unit : str
        Unit of ``value``.
    extra : float
        Units the request adds beyond ``value`` (e.g. an adaptation run before the tracking run).
    """
    available = available_memory()
    needed = base_bytes + bytes_per_unit * (value + extra)
    if needed > MEMORY_SHARE * available:
        largest = (MEMORY_SHARE * available - base_bytes) / bytes_per_unit - extra
        suffix = f" {unit}" if unit else ""
        raise InputError(f"{flag} {value:g}{suffix}: {what} would need about {format_bytes(needed)} of memory, "
                         f"more than the {format_bytes(available)} available; use at most {flag} {largest:.3g}")
