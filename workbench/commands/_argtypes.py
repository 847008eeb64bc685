"""Argparse type functions shared by ``workbench.cli`` and the subcommand modules.

Each raises :class:`argparse.ArgumentTypeError` with a message naming the flag, which the CLI turns into
one line and exit code 2.
"""

from __future__ import annotations

import argparse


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


def positive_float(flag: str):
    """An argparse type: a finite number > 0, the error naming ``flag``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a finite positive number, got {text!r}") from None
        if not 0 < value < float("inf"):
            raise argparse.ArgumentTypeError(f"{flag} must be a finite positive number, got {text!r}")
        return value
    return parse
