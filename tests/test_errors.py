"""The shared validation helpers of :mod:`workbench.errors`."""

from __future__ import annotations

import math

import pytest

from workbench.errors import InputError, require_nonnegative, require_positive


@pytest.mark.parametrize("value, expected", [(0, 0.0), (0.0, 0.0), (2.5, 2.5), ("3", 3.0), (1e308, 1e308)])
def test_require_nonnegative_accepts_finite_numbers_from_zero(value, expected):
    number = require_nonnegative("beta", value, "1/s")
    assert isinstance(number, float) and number == expected


@pytest.mark.parametrize("value, fragment", [
    (-1e-300, "beta must be a finite number >= 0 1/s, got -1e-300"),
    (math.nan, "beta must be a finite number >= 0 1/s"),
    (math.inf, "beta must be a finite number >= 0 1/s"),
    ("fast", "beta: expected a number, got 'fast'"),
    (None, "beta: expected a number, got None"),
])
def test_require_nonnegative_names_the_field_in_one_line(value, fragment):
    with pytest.raises(InputError) as info:
        require_nonnegative("beta", value, "1/s")
    message = str(info.value)
    assert fragment in message and "\n" not in message


def test_unit_is_optional_and_zero_separates_the_two_helpers():
    with pytest.raises(InputError, match=r"^x must be a finite number >= 0, got -1$"):
        require_nonnegative("x", -1)
    assert require_nonnegative("x", 0.0) == 0.0
    with pytest.raises(InputError, match="must be a finite positive number"):
        require_positive("x", 0.0)
