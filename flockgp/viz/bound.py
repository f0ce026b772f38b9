"""The figure of Theorem 1's guarantee: |(e, delta)| over time against the ultimate bound b of
eq. (18) of each beta rule (:mod:`flockgp.bound`), log y.

Made with the object-oriented API (:class:`matplotlib.figure.Figure`), so that importing or
using it neither selects nor changes the matplotlib backend, as :mod:`flockgp.viz.figures`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

__all__ = ["RULE_COLOR", "bound_figure", "report_figure"]

#: one colour per beta rule, in every figure
RULE_COLOR = {"srinivas": "tab:red", "chowdhury": "tab:green", "fiedler": "tab:purple"}


def _scalar(x, member: int = 0) -> float | None:
    """A radius as drawn: a number, or per member (B,) the drawn member's."""
    if x is None:
        return None
    a = np.asarray(x, dtype=float).reshape(-1)
    if not a.size:
        return None
    return float(a[member]) if a.size > 1 else float(a[0])


def bound_figure(
    t,
    err_norm,
    b_per_rule: Mapping[str, float],
    t_eps: Mapping[str, float | None] | float | None = None,
    *,
    b_gain: Mapping[str, float] | None = None,
    b_law17: Mapping[str, float] | None = None,
    t_switch: float | None = None,
    holds: Mapping[str, bool | None] | None = None,
    title: str = "",
    member: int = 0,
) -> Figure:
    """|(e, delta)| against b over time (log y).

    Args:
        t: record times (R,).
        err_norm: |(e, delta)| (R,) or (R, B) (a batch: ``member`` drawn, the batch's min-max
            shaded).
        b_per_rule: the paper's b per rule (a number, or per member (B,): ``member``'s is
            drawn, beside its own curve), each a solid horizontal line in the rule's colour.
        t_eps: T_epsilon per rule (a dotted vertical line each), or one time, or None.
        b_gain: the gain-aware radius per rule (dashed lines), optional.
        b_law17: the bound proven for law (17) per rule (dash-dot lines), optional.
        t_switch: the last data switch (a grey vertical line), optional.
        holds: whether the late |(e, delta)| lies inside each radius, by
            ``"b_<rule>"``, ``"gain_<rule>"``, ``"law17_<rule>"``; a radius that fails is
            marked "FAILS" in the legend and drawn thicker. None: not marked.
        title: the run's title, below the figure's heading.
        member: the batch member drawn, its curve and its radii.

    Returns:
        The Figure.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err_norm, dtype=float)
    err = err[:, None] if err.ndim == 1 else err
    fig = Figure(figsize=(9.0, 5.2), layout="constrained")
    ax = fig.add_subplot()
    floor = np.finfo(float).tiny
    if err.shape[1] > 1:
        ax.fill_between(
            t,
            err.min(1).clip(floor),
            err.max(1).clip(floor),
            color="k",
            alpha=0.15,
            lw=0,
            label=f"batch min-max ({err.shape[1]})",
        )
    label = "|(e, delta)|" + (f", member {member}" if err.shape[1] > 1 else "")
    ax.plot(t, err[:, member].clip(floor), color="k", lw=1.2, label=label)
    holds = holds or {}
    for rule, value in b_per_rule.items():
        color = RULE_COLOR.get(rule, "tab:blue")
        radii = [
            ("b", "b", value, "-", 1.2),
            ("gain", "gain-aware", (b_gain or {}).get(rule), "--", 1.0),
            ("law17", "law (17)", (b_law17 or {}).get(rule), "-.", 1.4),
        ]
        for key, name, radius, ls, lw in radii:
            r = _scalar(radius, member)
            if r is None or not np.isfinite(r):
                continue
            verdict = holds.get(f"{key}_{rule}")
            fails = verdict is False
            label = f"{name}, {rule}: {r:.3g}" + {True: " holds", False: " FAILS"}.get(verdict, "")
            ax.axhline(r, color=color, lw=lw * (2 if fails else 1), ls=ls, label=label)
        te = t_eps.get(rule) if isinstance(t_eps, Mapping) else None
        if te is not None:  # slightly apart, so that equal times stay visible
            shift = 0.004 * (t[-1] - t[0]) * (1 + list(b_per_rule).index(rule))
            ax.axvline(
                te + shift, color=color, lw=0.9, ls=":", label=f"T_epsilon, {rule}: {te:.3g} s"
            )
    if t_eps is not None and not isinstance(t_eps, Mapping):
        ax.axvline(float(t_eps), color="k", lw=0.9, ls=":", label="T_epsilon")
    if t_switch is not None:
        ax.axvline(t_switch, color="0.5", lw=0.8, label=f"last data switch, {t_switch:.3g} s")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|(e, delta)|  (e in length^2, delta in length/s)")
    head = (
        "|(e, delta)| against the paper's b (solid), its gain-aware radius (dashed)\n"
        "and the bound proven for law (17) (dash-dot); dotted: T_epsilon; holds / FAILS:\n"
        "the late |(e, delta)| (the second half after the last switch) lies inside / outside"
    )
    ax.set_title(head + ("\n" + title.replace("; ", "\n", 1) if title else ""), fontsize=9)
    _legend(fig, ax, list(b_per_rule))
    ax.grid(True, which="both", alpha=0.3)
    return fig


def _legend(fig: Figure, ax, rules: list[str]) -> None:
    """The legend below the axes, a column per beta rule (its radii, then its T_epsilon) after
    a column of the rest (the curve, the batch's band, the last switch): columns, not one
    long list, so that each rule's verdicts read together."""
    handles, labels = ax.get_legend_handles_labels()
    columns: list[list] = [[] for _ in range(len(rules) + 1)]
    for h, label in zip(handles, labels, strict=True):
        at = [i for i, r in enumerate(rules) if label.endswith(f", {r}") or f", {r}:" in label]
        columns[at[0] + 1 if at else 0].append((h, label))
    columns = [c for c in columns if c]
    rows = max(len(c) for c in columns)
    blank = (Rectangle((0, 0), 1, 1, alpha=0.0), "")
    entries = [e for c in columns for e in c + [blank] * (rows - len(c))]  # column-major
    fig.legend(
        [h for h, _ in entries],
        [label for _, label in entries],
        loc="outside lower center",
        ncols=len(columns),
        fontsize=7,
        frameon=False,
    )


def report_figure(metrics: dict, arrays: dict, title: str = "", member: int = 0) -> Figure:
    """:func:`bound_figure` of what :func:`flockgp.bound.report` returned.

    Args:
        metrics: the report's metrics (metrics.json's ``bound``).
        arrays: its arrays (bound.npz).
        title: the run's title.
        member: the batch member drawn.

    Returns:
        The Figure, every rule with its b, gain-aware radius, law-(17) bound and T_epsilon.
    """
    rules = metrics["rules"]
    b_gain = {r: arrays[f"b_gain_{r}"] for r in rules if f"b_gain_{r}" in arrays}
    b_law17 = {r: arrays[f"b_law17_{r}"] for r in rules if f"b_law17_{r}" in arrays}
    holds, t_eps = _holds(rules), {r: v["t_epsilon"] for r, v in rules.items()}
    err = np.asarray(arrays["err_norm"], dtype=float)
    if err.ndim == 2 and err.shape[1] > 1:  # a batch: the drawn member's own verdicts
        holds, t_eps = _member_verdicts(arrays, rules, metrics["last_switch_time"], member)
    return bound_figure(
        arrays["t"],
        err,
        {r: arrays[f"b_{r}"] for r in rules},
        t_eps,
        b_gain=b_gain,
        b_law17=b_law17,
        t_switch=metrics["last_switch_time"],
        holds=holds,
        title=title,
        member=member,
    )


def _member_verdicts(arrays, rules, t_switch: float, member: int) -> tuple[dict, dict]:
    """Whether one member's late |(e, delta)| lies inside each of its radii, and its
    T_epsilon per rule, from bound.npz's per-member arrays (metrics.json's are the batch's:
    every member inside, the latest T_epsilon)."""
    import torch

    from flockgp.bound.ultimate import late_error

    t, err = (torch.as_tensor(np.asarray(arrays[k], dtype=float)) for k in ("t", "err_norm"))
    late = float(late_error(t, err, t_switch)[member])
    holds: dict[str, bool | None] = {}
    for rule in rules:
        for key, name in (
            ("b", f"b_{rule}"),
            ("gain", f"b_gain_{rule}"),
            ("law17", f"b_law17_{rule}"),
        ):
            radius = _scalar(arrays.get(name), member)
            holds[f"{key}_{rule}"] = None if radius is None else bool(late <= radius)
    t_eps = {}
    for rule in rules:
        value = np.asarray(arrays.get(f"t_epsilon_{rule}", [np.nan]), dtype=float).reshape(-1)
        te = value[member] if value.size > member else np.nan
        t_eps[rule] = None if np.isnan(te) else float(te)
    return holds, t_eps


def _holds(rules: Mapping[str, dict]) -> dict[str, bool | None]:
    """Whether each radius of each rule holds, as :func:`bound_figure` takes it."""
    out: dict[str, bool | None] = {}
    for rule, v in rules.items():
        out[f"b_{rule}"] = v.get("bound_holds")
        out[f"gain_{rule}"] = v.get("bound_holds_gain_aware")
        out[f"law17_{rule}"] = (v.get("law17") or {}).get("holds")
    return out
