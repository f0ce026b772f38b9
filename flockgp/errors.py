"""The project's one exception type for bad input."""

from __future__ import annotations

__all__ = ["FlockConfigError", "check_positive"]


class FlockConfigError(ValueError):
    """Bad input: the message names the config key and the offending value."""

    def __init__(self, key: str, value: object, why: str):
        self.key, self.value, self.why = key, value, why
        super().__init__(f"{key}={value!r}: {why}")


def check_positive(key: str, value: float) -> float:
    """Return ``value`` as a float, or raise :class:`FlockConfigError` if it is not > 0."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FlockConfigError(key, value, "must be a positive number") from None
    if not x > 0 or x != x or x == float("inf"):
        raise FlockConfigError(key, value, "must be a positive finite number")
    return x
