"""Argparse type functions shared by ``workbench.cli`` and the subcommand modules.

Each raises :class:`argparse.ArgumentTypeError` with a message naming the flag, which the CLI turns into
one line and exit code 2.
"""

from __future__ import annotations

import argparse
import math


def seed(text: str) -> int:
    """An argparse type: the ``--seed`` of every command, an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer, got {text!r}")
    return value


def positive_int(flag: str):
    """An argparse type: an integer >= 1, the error naming ``flag``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a positive integer, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{flag} must be a positive integer, got {text!r}")
        return value
    return parse


LARGEST = 1e150  # a flag's value whose square would overflow is refused


def _float_type(flag: str, domain: str, accepts, largest: float, unit: str = ""):
    """An argparse type: a finite number that ``accepts`` and of magnitude at most ``largest``, else one line
    ``"{flag} must be {domain}, got ..."`` (or ``"... must be at most ..."``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and accepts(value)):
            raise argparse.ArgumentTypeError(f"{flag} must be {domain}, got {text!r}")
        if abs(value) > largest:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {largest:g}{' ' + unit if unit else ''} in "
                                             f"magnitude, got {text!r}")
        return value
    return parse


def positive_float(flag: str, largest: float = LARGEST, unit: str = ""):
    """An argparse type: a number in ``(0, largest]``, the error naming ``flag``."""
    return _float_type(flag, f"a finite positive number{' in ' + unit if unit else ''}", lambda v: v > 0, largest, unit)


def nonnegative_float(flag: str, largest: float = LARGEST):
    """An argparse type: a number in ``[0, largest]``, the error naming ``flag``."""
    return _float_type(flag, "a finite number >= 0", lambda v: v >= 0, largest)


def finite_float(flag: str, largest: float = LARGEST):
    """An argparse type: a number of magnitude at most ``largest``, the error naming ``flag``."""
    return _float_type(flag, "a finite number", lambda v: True, largest)
