"""Exceptions shared by the public entry points.

Every user-facing check raises :class:`InputError` (a :class:`ValueError`) with a one-line message
that names the offending field and says what is wrong; the CLI turns it into exit code 2.
"""

import math


class InputError(ValueError):
    """Bad user input: a parameter, a setting, a CSV file or a command-line argument."""


def require_positive(name: str, value: float, unit: str = "") -> float:
    """Return ``float(value)`` or raise :class:`InputError` if it is not finite and > 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not number > 0 or number == float("inf"):
        suffix = f" {unit}" if unit else ""
        raise InputError(f"{name} must be a finite positive number{suffix}, got {value!r}")
    return number


def require_nonnegative(name: str, value: float, unit: str = "") -> float:
    """Return ``float(value)`` or raise :class:`InputError` if it is not finite and >= 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not (number >= 0 and math.isfinite(number)):
        suffix = f" {unit}" if unit else ""
        raise InputError(f"{name} must be a finite number >= 0{suffix}, got {value!r}")
    return number


def require_square_summable(label: str, symbol: str, values) -> None:
    """Raise :class:`InputError` when the squares of ``values`` overflow (a least-squares sum would be infinite):
    ``"{label} holds values too large for least squares (|{symbol}| up to ...: their squares overflow)"``."""
    import numpy as np

    values = np.asarray(values, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(np.sum(np.square(values)))
    if not math.isfinite(total):
        raise InputError(f"{label} holds values too large for least squares (|{symbol}| up to "
                         f"{float(np.max(np.abs(values))):.3g}: their squares overflow)")


# Exit codes of the ``workbench`` command (README, "Exit codes").
EXIT_OK = 0  # success, and the result validated
EXIT_NOT_VALIDATED = 1  # a result exists but is not validated, or the solver did not converge
EXIT_BAD_INPUT = 2  # bad input: one line naming the field, nothing written
EXIT_INTERNAL = 70  # an internal error (BSD sysexits' EX_SOFTWARE); the traceback goes to a log file
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)


class Terminated(BaseException):
    """Raised in the main thread when the process receives SIGTERM, so cleanup runs as for Ctrl-C."""
