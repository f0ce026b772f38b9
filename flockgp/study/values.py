"""A swept value (an override's value as written, ``gp.budget=50``: "50") read as a number,
ordered and shortened, and the controllers pooled beside the main one, alike in a sweep
report's tables (:mod:`flockgp.study.report`) and its figures (:mod:`flockgp.viz.report`)."""

from __future__ import annotations

import math

__all__ = ["NOMINAL", "null_means", "number", "short", "shown", "sort_key", "variant_names"]

#: the nominal law's controller preset (``compare=[nominal]``)
NOMINAL = "nominal"
#: what a null sample of a metric in metrics.json means, where it means one thing
NULL_MEANS = {"settling_time": "never settled"}


def null_means(key: str) -> str:
    """What a null sample of the metric ``key`` means, for the tables and figures.

    Args:
        key: a metrics.json key.

    Returns:
        "never settled" for ``settling_time``; "no value" for any other.
    """
    return NULL_MEANS.get(key, "no value")


def number(value: str) -> float | None:
    """A swept value as a number, or None.

    Args:
        value: the value as written in the override.

    Returns:
        float(value), or None where it is not a number.
    """
    try:
        return float(value)
    except ValueError:
        return None


def sort_key(value: str):
    """The sort key of a swept value: numbers first, in numeric order (nan last), then words.

    Args:
        value: the value as written.

    Returns:
        A tuple that orders the values.
    """
    x = number(value)
    if x is None:
        return (1, 0.0, 0, value)
    return (0, math.inf, 1, "") if math.isnan(x) else (0, x, 0, "")


def short(value: str) -> str:
    """A swept value for the table: long numbers (a sampler's) to 4 digits.

    Args:
        value: the value as written.

    Returns:
        ``value``, or a number of more than 8 characters as ``%.4g``.
    """
    x = number(value)
    return f"{x:.4g}" if x is not None and len(value) > 8 else value


def shown(values) -> dict[str, str]:
    """How each of one key's swept values is shown, so that two settings never share a label.

    Shortened (:func:`short`) where that keeps the values apart, else as written.

    Args:
        values: the key's values as written.

    Returns:
        dict: {value as written: as shown}.
    """
    values = set(values)
    shorts = {v: short(v) for v in values}
    return shorts if len(set(shorts.values())) == len(values) else {v: v for v in values}


def variant_names(rows) -> list[str]:
    """The controllers run beside the main one in any of a report's rows, in the order run.

    Args:
        rows: the rows (:class:`flockgp.study.report.Row`: ``variants`` by name).

    Returns:
        list: their names (metrics.json's ``compare`` keys).
    """
    return list(dict.fromkeys(name for r in rows for name in r.variants))
