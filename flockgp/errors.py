"""The two kinds of failure: bad input, and a numerical failure at run time.

The core raises :class:`ParameterError` naming its own parameter (``k_v``, ``budget``, ``q0``)
and the value; only the CLI knows which config key that parameter came from. A
:class:`NumericalError` (a Cholesky factorization that fails even with the largest jitter) is
not bad input: the run that meets it stops, keeps what it recorded and reports its status.
"""

from __future__ import annotations

import math
from enum import Enum

__all__ = [
    "NumericalError",
    "ParameterError",
    "check_choice",
    "check_count",
    "check_nonnegative",
    "check_positive",
]


class ParameterError(ValueError):
    """Bad input: ``param`` is the parameter of the function or class that rejected ``value``."""

    def __init__(self, param: str, value: object, why: str):
        self.param, self.value, self.why = param, value, why
        super().__init__(f"{param}={value!r}: {why}")


class NumericalError(RuntimeError):
    """A numerical failure during a run (not bad input); the run stops and keeps its records."""


def check_positive(param: str, value: object) -> float:
    """``value`` as a finite float > 0, else :class:`ParameterError` naming ``param``."""
    if isinstance(value, bool):
        raise ParameterError(param, value, "must be a positive number")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(param, value, "must be a positive number") from None
    if not (x > 0 and math.isfinite(x)):
        raise ParameterError(param, value, "must be a positive finite number")
    return x


def check_nonnegative(param: str, value: object) -> float:
    """``value`` as a finite float >= 0, else :class:`ParameterError` naming ``param``."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not (number and 0 <= value < math.inf):
        raise ParameterError(param, value, "must be a finite number >= 0")
    return float(value)


def check_count(param: str, value: object) -> int:
    """``value`` as an int > 0 (4.0 is accepted, 2.5 and True are not)."""
    if isinstance(value, bool):
        raise ParameterError(param, value, "must be a positive integer")
    try:
        x = int(value)  # type: ignore[arg-type]
        ok = x == float(value) and x > 0  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(param, value, "must be a positive integer")
    return x


def check_choice(param: str, value: object, choices: type[Enum]):
    """The member of the enum ``choices`` whose value is ``value`` (a member passes as is)."""
    try:
        return choices(value)
    except ValueError:
        names = [c.value for c in choices]
        raise ParameterError(param, value, f"must be one of {names}") from None
