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


def positive_float(flag: str, largest: float = LARGEST, unit: str = ""):
    """An argparse type: a number in ``(0, largest]``, the error naming ``flag``."""
    within = f" in {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a finite positive number{within}, got {text!r}") from None
        if not 0 < value < float("inf"):
            raise argparse.ArgumentTypeError(f"{flag} must be a finite positive number{within}, got {text!r}")
        if value > largest:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {largest:g}{' ' + unit if unit else ''}, "
                                             f"got {text!r}")
        return value
    return parse


def nonnegative_float(flag: str, largest: float = LARGEST):
    """An argparse type: a number in ``[0, largest]``, the error naming ``flag``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number >= 0, got {text!r}") from None
        if not (math.isfinite(value) and value >= 0):
            raise argparse.ArgumentTypeError(f"{flag} must be a finite number >= 0, got {text!r}")
        if value > largest:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {largest:g}, got {text!r}")
        return value
    return parse


def finite_float(flag: str, largest: float = LARGEST):
    """An argparse type: a number of magnitude at most ``largest``, the error naming ``flag``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not (math.isfinite(value) and abs(value) <= largest):
            raise argparse.ArgumentTypeError(f"{flag} must be a finite number of magnitude at most {largest:g}, "
                                             f"got {text!r}")
        return value
    return parse
