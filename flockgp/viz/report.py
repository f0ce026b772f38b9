"""The figures of a sweep's report (:mod:`flockgp.study.report`): each metric against the swept
numeric key, one line per value of the other swept keys, a band of ± one std over seeds and
batch members, the controllers run beside the main one (the nominal law dashed) where the
jobs ran them.

Figures are made with matplotlib's object API (no pyplot): the backend a notebook chose is
left alone, and no display is needed.
"""

from __future__ import annotations

import math
import textwrap
from collections import Counter
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from flockgp.artifacts import atomic_write
from flockgp.metrics import with_unit
from flockgp.study.values import NOMINAL, null_means, number, shown, sort_key, variant_names
from flockgp.viz.figures import VARIANT_STYLE

__all__ = ["facets", "figure_layout", "save_report_figures"]

MAX_LINES = 8  # more groups of one key than this are drawn as points of one colour
MARKERS = "os^vDP"  # a second categorical key: one marker each (colour: the first key)
#: the colour of a controller run beside the main one, drawn once for every group (the nominal
#: law grey; the others as in a run's own figures)
BESIDE_COLOR = {**{name: color for name, (color, _) in VARIANT_STYLE.items()}, NOMINAL: "0.4"}
LOG_SPAN = 10.0  # a positive axis spanning more than this factor is drawn in log scale


def figure_layout(swept: list[str], rows) -> tuple[str | None, bool, list[str]]:
    """The x-axis key, whether it is numeric, and the keys that tell the lines apart.

    x is the numeric swept key with the most values (else the key with the most values, drawn
    as categories: so is a key with a value of inf or nan); the other swept keys (kernel,
    gp/data, ...) make one line per value.

    Args:
        swept: the swept override keys (:func:`flockgp.study.report.swept_keys`).
        rows: the report's rows (:class:`flockgp.study.report.Row`).

    Returns:
        tuple: (x key or None, whether x is numeric, the other swept keys).
    """
    if not swept:
        return None, False, []
    distinct = {k: len({r.setting[k] for r in rows}) for k in swept}
    numeric = [k for k in swept if all(_finite(r.setting[k]) for r in rows)]
    x = max(numeric or swept, key=lambda k: distinct[k])
    return x, x in numeric, [k for k in swept if k != x]


def _finite(value: str) -> bool:
    """A swept value that is a finite number (a point on a numeric axis)."""
    x = number(value)
    return x is not None and math.isfinite(x)


def _shown(rows, key: str) -> dict[str, str]:
    """{value as written: as shown} of one swept key over the rows (:func:`shown`)."""
    return shown(r.setting[key] for r in rows)


def _label(shown: dict[str, dict[str, str]], row, by: list[str]) -> str:
    """A line's label: its values of ``by`` as shown (:func:`_shown`)."""
    return ", ".join(f"{k}={shown[k][row.setting[k]]}" for k in by) or "all jobs"


def _groups(rows, by: list[str]) -> tuple[dict[str, list], bool]:
    """The rows of each line, by the values of ``by``, and whether they collapsed into one
    group of points: more than MAX_LINES lines, or lines of one point each (a sampler's)."""
    groups: dict[str, list] = {}
    shown = {k: _shown(rows, k) for k in by}
    for r in rows:
        groups.setdefault(_label(shown, r, by), []).append(r)
    values = [len({r.setting[k] for r in rows}) for k in by]
    too_many = (
        values[0] > MAX_LINES
        if len(by) == 2 and values[1] <= len(MARKERS)
        else (len(groups) > MAX_LINES)
    )
    if too_many or (len(groups) > 1 and all(len(g) == 1 for g in groups.values())):
        return {f"{len(rows)} settings": list(rows)}, True
    return groups, False


def _log(values) -> bool:
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    return bool(len(v) > 1 and (v > 0).all() and v.max() / v.min() > LOG_SPAN)


def _series(rows, key: str, layout, categories) -> list[tuple]:
    """(group, attr, x, mean, std) of each line: attr "stats" (the main controller) or the
    name of a controller run beside it."""
    x_key, numeric, by = layout
    groups, _ = _groups(rows, by)
    out = []
    for name, members in groups.items():
        for attr in ("stats", *variant_names(rows)):
            pts = []
            for r in members:
                stat = (r.stats if attr == "stats" else r.variants.get(attr, {})).get(key)
                if stat is None or stat[2] == 0:
                    continue
                xv = r.setting[x_key] if x_key else ""
                pos = number(xv) if numeric else categories.index(xv)
                pts.append((pos, stat[0], stat[1] if math.isfinite(stat[1]) else 0.0))
            if pts:
                pos, mean, std = (np.asarray(c, float) for c in zip(*sorted(pts), strict=True))
                out.append((name, attr, pos, mean, std))
    return out


def _merged(series, variant: str) -> tuple | None:
    """The groups' series of the controller ``variant`` (run beside the main one) as one (pos,
    mean, std), where they agree at every x they share (a law without a GP, the same whatever
    the group, some groups missing some x where a job failed); None where they differ."""
    at: dict = {}
    for _name, attr, pos, mean, std in series:
        if attr != variant:
            continue
        for p, m, sd in zip(pos.tolist(), mean.tolist(), std.tolist(), strict=True):
            if p in at and not math.isclose(at[p][0], m, rel_tol=1e-9):
                return None
            at.setdefault(p, (m, sd))
    if not at:
        return None
    ps = sorted(at)
    return np.asarray(ps), np.asarray([at[p][0] for p in ps]), np.asarray([at[p][1] for p in ps])


def _categories(rows, x_key: str | None) -> list[str]:
    """The x values of the rows, in order ([""] without an x key)."""
    return sorted({r.setting[x_key] for r in rows}, key=sort_key) if x_key else [""]


def _log_scale(ys) -> bool:
    """A log y axis: the means positive and spanning more than LOG_SPAN^2 (100x)."""
    return bool(_log(ys) and max(ys) / min(ys) > LOG_SPAN**2)


def _draw(
    ax, key: str, label: str, rows, layout, colors, panel: str = "", style=None, logy=None
) -> list:
    """One metric on ``ax``: lines with a ± std band over a numeric x, points with ± std bars over
    categories (side by side per group); returns the legend handles, those of the
    controllers run beside the main one last (the nominal law dashed, the others dotted;
    each drawn once, in its own colour, where it agrees across the groups). ``panel`` (the
    facet's values) is added to the title; ``style`` ({group: (colour, marker)}) and
    ``logy`` are those of every panel of a figure (None: this panel's own)."""
    x_key, numeric, by = layout
    categories = _categories(rows, x_key)
    collapsed = _groups(rows, by)[1]
    series = _series(rows, key, layout, categories)
    ys = [y for *_, mean, _std in series for y in mean]
    logy = _log_scale(ys) if logy is None else logy
    names = list(dict.fromkeys(s[0] for s in series))
    style = _styles(rows, by, names, colors, collapsed) if style is None else style
    beside = variant_names(rows)
    merged = set()
    for v in beside:  # the same law in every group: drawn once, in its own colour, last
        one = _merged(series, v) if len(names) > 1 or len(style) > 1 else None
        if one is not None:
            series = [s for s in series if s[1] != v] + [(v, v, *one)]
            merged.add(v)
    drawn = []
    for name, attr, pos, mean, std in series:
        color, marker = style[name] if name in style else ("0.4", "o")
        tag = name if attr == "stats" else f"{name} ({attr})"
        if attr != "stats":
            marker = "x" if attr == NOMINAL else "+"
            if attr in merged:
                color, tag = BESIDE_COLOR.get(attr, "0.6"), attr
        # a log axis: a band whose lower edge would not be positive is drawn down to a tenth
        # of the mean; a linear one: a metric that is never negative (every mean >= 0: a
        # norm, a time, a count) has its band stop at 0
        lo = np.minimum(std, 0.9 * mean) if logy else std
        if not logy and min(ys, default=0.0) >= 0:
            lo = np.minimum(std, mean)
        if numeric and not collapsed:
            (h,) = ax.plot(
                pos,
                mean,
                "-" if attr == "stats" else ("--" if attr == NOMINAL else ":"),
                marker=marker,
                color=color,
                label=tag,
                markersize=4,
            )
            if attr == "stats" and (std > 0).any():
                ax.fill_between(pos, mean - lo, mean + std, color=color, alpha=0.18, lw=0)
        else:
            shift = 0.0 if numeric else 0.12 * (names.index(name) - (len(names) - 1) / 2)
            shift += 0.06 * (1 + beside.index(attr)) if attr != "stats" and not numeric else 0.0
            h = ax.errorbar(
                pos + shift,
                mean,
                yerr=[lo, std],
                fmt=marker,
                color=color,
                capsize=3,
                markersize=4,
                label=tag,
            )
        drawn.append(h)
    if not drawn:  # what became of the jobs, once for all of them
        ended = _outcomes([j for r in rows for j in r.jobs], key)
        text = f"no samples\n({ended})" if ended else "no samples"
        ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)
    if numeric and _log([number(c) for c in categories]):
        ax.set_xscale("log")
    ticks = [_shown(rows, x_key)[c] for c in categories] if x_key else categories
    if numeric and len(categories) <= 12:  # the swept values themselves (not 1.5, 2.5, ...)
        ax.set_xticks([number(c) for c in categories], ticks)
        ax.xaxis.set_minor_locator(NullLocator())
    if not numeric:
        ax.set_xticks(range(len(categories)), ticks, rotation=20 if x_key else 0)
        ax.set_xlim(-0.5, len(categories) - 0.5)
    if logy:
        ax.set_yscale("log")
    if drawn:  # after the scales: the limits it widens are those of the axis as drawn
        filled = {p for s in series for p in s[2].tolist()}
        _mark_empty(ax, rows, key, x_key, numeric, categories, filled)
    elif numeric and x_key:  # no point to set the view: the swept values do
        _cover(ax, [number(c) for c in categories], keep=False)
    ax.set_title(label + panel, fontsize=10)
    ax.set_xlabel(x_key or "all jobs")
    ax.set_ylabel(with_unit(label, key), fontsize=8)
    ax.grid(True, alpha=0.3, which="both")
    return drawn


def _outcomes(jobs, key: str) -> str:
    """What became of the jobs, "2 diverged, 1 ok, never settled" (an ok run that lacks the
    metric: a null or absent value)."""
    said = {"ok": f"ok, {null_means(key)}"}
    ended = Counter(j.status for j in jobs)
    return ", ".join(f"{n} {said.get(st, st)}" for st, n in sorted(ended.items()))


def _mark_empty(ax, rows, key: str, x_key, numeric: bool, categories, filled: set) -> None:
    """At each x where no line has a point (of a panel with some), what became of its jobs
    ("2 diverged"), written up from the axis, so that a setting whose every run diverged is
    not a blank tick; a numeric axis is widened to hold every such x inside it."""
    if not x_key:
        return
    spot = ax.get_xaxis_transform()  # x in data, y in axes coordinates
    empty = []
    for i, c in enumerate(categories):
        pos = number(c) if numeric else float(i)
        if pos in filled:
            continue
        empty.append(pos)
        ended = _outcomes([j for r in rows if r.setting[x_key] == c for j in r.jobs], key)
        ax.text(pos, 0.03, ended or "no job", transform=spot, rotation=90, ha="center",
                va="bottom", fontsize=7, color="0.35")  # fmt: skip
    if numeric and empty:  # the points alone set the limits: an x without one may lie outside
        _cover(ax, [number(c) for c in categories])


def _cover(ax, xs: list[float], keep: bool = True) -> None:
    """Widen the x view to hold every x with a margin of 5% of their span (log: of the
    decades); ``keep``: never narrower than the view already is."""
    lo, hi = ax.get_xlim() if keep else (math.inf, -math.inf)
    a, b = min(xs), max(xs)
    if ax.get_xscale() == "log":
        f = (b / a) ** 0.05 if b > a else 2.0
        ax.set_xlim(min(lo, a / f), max(hi, b * f))
    else:
        pad = 0.05 * (b - a) if b > a else max(0.05 * abs(a), 0.5)
        ax.set_xlim(min(lo, a - pad), max(hi, b + pad))


def _styles(rows, by: list[str], names: list[str], colors, collapsed: bool) -> dict:
    """(colour, marker) of each group: by its index; with two categorical keys, the colour
    by the first key's value and the marker by the second's."""
    if len(by) != 2 or collapsed:
        return {n: (colors[i % len(colors)], "o") for i, n in enumerate(names)}
    first = sorted({r.setting[by[0]] for r in rows}, key=sort_key)
    second = sorted({r.setting[by[1]] for r in rows}, key=sort_key)
    shown = {k: _shown(rows, k) for k in by}
    out = {}
    for r in rows:  # the labels as _groups makes them
        a, b = (r.setting[k] for k in by)
        color = colors[first.index(a) % len(colors)]
        out[_label(shown, r, by)] = (color, MARKERS[second.index(b) % len(MARKERS)])
    return out


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(max(n, 1))]


def _save(fig: Figure, path: Path) -> Path:
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))


def _safe(key: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in key)


def facets(rows, layout) -> list[str]:
    """The keys whose values get panels of their own, where one panel cannot hold the lines.

    That is where the swept keys besides x make too many lines for one panel (e.g. graph x
    budget x rule): the facets are all of them but the one that tells the lines apart (the
    non-numeric key with the most values, the last of a tie), at most two, the one with fewer
    values first (rows, then columns of panels; more: none, and the lines collapse into
    points as in one panel).

    Args:
        rows: the report's rows.
        layout: :func:`figure_layout`'s (x key, numeric, other keys).

    Returns:
        The facet keys, [] where one panel holds the lines.
    """
    by = layout[2]
    if len(by) < 2 or not _groups(rows, by)[1] or len(by) > 3:
        return []
    count = {k: len({r.setting[k] for r in rows}) for k in by}
    text = {k: any(number(r.setting[k]) is None for r in rows) for k in by}
    lines = max(reversed(by), key=lambda k: (text[k], count[k]))
    return sorted((k for k in by if k != lines), key=lambda k: count[k])


def _panels(rows, layout) -> tuple[int, int, list[tuple[str, list, tuple]]]:
    """The grid of panels, (rows, columns, [(title suffix, rows, layout)]) row-major: one
    panel, or one per value of the facet keys (the first down, the second across)."""
    keys = facets(rows, layout)
    if not keys:
        return 1, 1, [("", rows, layout)]
    rest = (layout[0], layout[1], [k for k in layout[2] if k not in keys])
    values = [sorted({r.setting[k] for r in rows}, key=sort_key) for k in keys]
    grid = (
        [(a,) for a in values[0]]
        if len(keys) == 1
        else [(a, b) for a in values[0] for b in values[1]]
    )
    shown = {k: _shown(rows, k) for k in keys}
    out = []
    for combo in grid:
        sub = [r for r in rows if all(r.setting[k] == v for k, v in zip(keys, combo, strict=True))]
        suffix = ", ".join(f"{k}={shown[k][v]}" for k, v in zip(keys, combo, strict=True))
        out.append((f" ({suffix})", sub, rest))
    return len(values[0]), (len(values[1]) if len(keys) == 2 else 1), out


def save_report_figures(
    sweep: Path, swept: list[str], rows, keys, labels: dict, about: str = ""
) -> list[Path]:
    """Write summary_<key>.png for each metric and summary.png with all of them.

    Where the swept keys besides x make too many lines for a panel, each value of one of them
    gets its own column of panels (:func:`facets`): summary.png then holds a row per metric.

    Args:
        sweep: the sweep's directory, where they are written.
        swept: the swept override keys.
        rows: the report's rows.
        keys: the metrics.json keys drawn.
        labels: {key: name} for the titles.
        about: what every job shares (scenario, fixed overrides, notes), under summary.png's
            title; lines split by newlines.

    Returns:
        The paths written.
    """
    layout = figure_layout(swept, rows)
    grid_rows, grid_cols, panels = _panels(rows, layout)
    lines = max(len(_groups(sub, lay[2])[0]) for _, sub, lay in panels)
    colors = _colors(max(lines, 10))
    shared = _shared(panels, keys, colors) if len(panels) > 1 else None
    paths = []
    for key in keys:
        size = (6.4, 4.4) if len(panels) == 1 else (4.4 * grid_cols, 3.3 * grid_rows + 0.6)
        fig = Figure(figsize=size, layout="constrained")
        axes = fig.subplots(grid_rows, grid_cols, squeeze=False).ravel()
        handles = []
        for ax, (suffix, sub, lay) in zip(axes, panels, strict=True):
            style, logy = shared[key] if shared else (None, None)
            handles += _draw(ax, key, labels.get(key, key), sub, lay, colors, suffix, style, logy)
        handles = _legend_handles(handles, variant_names(rows))
        if len(panels) == 1 and len(handles) > 1:
            axes[0].legend(handles=handles, fontsize=8)
        elif len(handles) > 1:
            fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=9)
        paths.append(_save(fig, sweep / f"summary_{_safe(key)}.png"))
    if len(panels) == 1:
        ncols = min(3, len(keys))
        nrows = math.ceil(len(keys) / ncols)
        cells = [(key, panels[0]) for key in keys]
        fig = Figure(figsize=(4.8 * ncols, 3.6 * nrows + 0.8), layout="constrained")
    else:  # a row of panels per metric
        ncols, nrows = len(panels), len(keys)
        cells = [(key, panel) for key in keys for panel in panels]
        fig = Figure(figsize=(3.4 * ncols, 2.7 * nrows + 0.8), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    handles = []
    for ax, (key, (suffix, sub, lay)) in zip(axes, cells, strict=False):
        panel = "\n" + suffix.strip() if suffix else ""  # narrow panels: on a line of its own
        style, logy = shared[key] if shared else (None, None)
        drawn = _draw(ax, key, labels.get(key, key), sub, lay, colors, panel, style, logy)
        handles = handles + drawn if shared else max(handles, drawn, key=len)
    for ax in axes[len(cells) :]:
        ax.set_visible(False)
    handles = _legend_handles(handles, variant_names(rows))
    if len(handles) > 1:
        fig.legend(
            handles=handles, loc="outside lower center", ncols=min(4, len(handles)), fontsize=9
        )
    most = max((r.stats[k][2] for r in rows for k in keys if k in r.stats), default=0)
    pooled = {0: "no run ended ok", 1: "one sample per setting"}
    title = f"{sweep.name}: {pooled.get(most, 'mean ± std over seeds and batch members')}"
    fig.suptitle("\n".join([title, *_wrapped(about, 40 * ncols)]), fontsize=11)
    paths.append(_save(fig, sweep / "summary.png"))
    return paths


def _wrapped(text: str, width: int) -> list[str]:
    """The lines of ``text``, each wrapped at ``width`` characters (at spaces)."""
    return [w for line in text.splitlines() for w in textwrap.wrap(line, width)]


def _shared(panels, keys, colors) -> dict:
    """{key: (style, logy)} for faceted figures: one colour and marker per line across the
    panels (a line missing from a panel, its jobs failed, shifts no other), and one y scale
    per metric."""
    names = []
    for _, sub, lay in panels:
        names += [n for n in _groups(sub, lay[2])[0] if n not in names]
    names.sort(key=lambda n: sort_key(n.split("=", 1)[-1]))
    rows = [r for _, part, _ in panels for r in part]
    style = _styles(rows, panels[0][2][2], names, colors, False)  # the keys left for lines
    out = {}
    for key in keys:
        ys = []
        for _, part, lay in panels:
            series = _series(part, key, lay, _categories(part, lay[0]))
            ys += [y for *_, mean, _std in series for y in mean]
        out[key] = (style, _log_scale(ys))
    return out


def _legend_handles(handles: list, beside: list[str]) -> list:
    """One handle per label, in order of first appearance, those of the controllers run beside
    the main one (``beside``: their names) last."""
    seen: dict = {}
    for h in handles:
        seen.setdefault(h.get_label(), h)

    def late(label: str) -> bool:
        return label in beside or any(label.endswith(f" ({v})") for v in beside)

    return sorted(seen.values(), key=lambda h: late(h.get_label()))
