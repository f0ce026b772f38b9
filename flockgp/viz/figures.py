"""The paper's figures from recorded runs, as matplotlib Figures.

Figures: trajectories with the desired shape; |e|, |delta|, V/V(0), the mean velocity, the mean
neighbour distance and |u_i|; real against predicted force per disturbed agent with a +-2 sigma
band; and, across controller variants, the paper's comparisons (V/V(0): nominal dashed,
learning solid). Paths and per-agent series show one batch member (``member``, named in the
titles); the scalar series show a band over the whole batch where B > 1. Each variant keeps one
colour and line style in every figure. Every function returns Figures and saves nothing: they
are made with the object-oriented API (:class:`matplotlib.figure.Figure`), so importing or using
this module neither selects nor changes the matplotlib backend. ``fig.savefig(path)`` writes
one (png, pdf or svg by the suffix).
"""

from __future__ import annotations

import math

import matplotlib
import numpy as np
import torch
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from flockgp.metrics import ACCELERATION, LENGTH, SPEED, series

__all__ = [
    "VARIANT_STYLE",
    "align_shape",
    "compare_figures",
    "forces_figure",
    "metrics_figure",
    "run_figures",
    "trajectories_figure",
    "trajectory_axes",
]

AXES = "xyz"
#: colour and line style of each controller variant, the same in every figure
VARIANT_STYLE = {
    "learning": ("tab:blue", "-"),
    "known": ("tab:green", ":"),
    "nominal": ("tab:red", "--"),
}
#: above this many agents, paths are thin and agents are not listed in the legend
MANY_AGENTS = 10
#: a forces panel's title joins the times where its prediction leaves the axis into windows
#: wherever they are at most this fraction of the run apart (an early transient: one window)
OFF_AXIS_GAP = 0.05


def _style(name: str) -> tuple[str, str]:
    return VARIANT_STYLE.get(name, ("tab:purple", "-."))


def _colors(n: int) -> np.ndarray:
    return matplotlib.colormaps["tab10"](np.arange(n) % 10)


def _wrap(title: str) -> str:
    return title.replace("; ", "\n", 1)


def align_shape(shape: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The target shape rotated or reflected, and translated, onto q (orthogonal Procrustes).

    The distances d_k fix a shape up to rotations, translations and reflections, so a flock
    may settle into the target's mirror image with e = 0; that is the fit drawn then.

    Args:
        shape: the target shape (n, d).
        q: positions (n, d).

    Returns:
        The fitted shape (n, d), centred at q's centroid.
    """
    s = shape - shape.mean(0)
    c = q.mean(0)
    U, _, Vt = np.linalg.svd(s.T @ (q - c))
    return s @ (Vt.T @ U.T).T + c


def trajectory_axes(
    ax, res, title: str | None = None, member: int = 0, limits=None, legend: bool = True
) -> list:
    """Draw one run's paths, its final formation and the desired shape fitted onto it.

    The paths start at an o; the final formation is solid black, the desired shape dashed
    grey, on top.

    Args:
        ax: a matplotlib Axes (3D for d = 3).
        res: a :class:`flockgp.simulate.SimResult`.
        title: the axes' title, or None.
        member: the batch member drawn.
        limits: shared axis limits [(lo, hi)] per axis, at equal scale; None: the data's.
        legend: draw the legend in the axes (False: the caller draws one for several axes).

    Returns:
        list: the legend's handles (the agents, up to ten; start; final formation; desired
        shape).
    """
    q = res.q[:, member].cpu().numpy()  # (R, n, d)
    edges = res.framework.edges.numpy()
    n, dim = q.shape[1], q.shape[-1]
    many = n > MANY_AGENTS
    colors = _colors(n)
    for i in range(n):
        label = None if many else f"agent {i + 1}"
        ax.plot(*q[:, i].T, color=colors[i], lw=0.5 if many else 1.0, alpha=0.6, label=label)
    ax.scatter(*q[0].T, color=colors, marker="o", s=6 if many else 14, zorder=3)
    fin = q[-1]
    for i, j in edges:
        ax.plot(*np.stack([fin[i], fin[j]]).T, color="k", lw=1.6, zorder=4)
    handles = [
        Line2D([], [], color="grey", marker="o", ls="", label="start"),
        Line2D([], [], color="k", lw=1.6, label="final formation"),
    ]
    if res.framework.shape is not None:
        tgt = align_shape(res.framework.shape.numpy(), fin)
        for i, j in edges:
            ax.plot(*np.stack([tgt[i], tgt[j]]).T, color="0.55", lw=1.4, ls="--", zorder=5)
        handles.append(Line2D([], [], color="0.55", lw=1.4, ls="--", label="desired shape"))
    for axis, name in zip(("x", "y", "z")[:dim], AXES, strict=False):
        getattr(ax, f"set_{axis}label")(f"{name} [{LENGTH}]")
    if limits is not None:  # shared by the panels of a comparison, at equal scale
        for axis, lim in zip(("x", "y", "z")[:dim], limits, strict=False):
            getattr(ax, f"set_{axis}lim")(*lim)
        if dim == 2:
            ax.set_aspect("equal", adjustable="box")
    elif dim == 2:
        ax.set_aspect("equal", adjustable="datalim")
    if dim == 3:  # equal scale on the three axes: a regular shape looks regular
        spans = [np.ptp(getattr(ax, f"get_{a}lim")()) for a in "xyz"]
        ax.set_box_aspect(spans)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # few ticks, labels clear of them
            axis.set_major_locator(MaxNLocator(4))
            axis.labelpad = 5
    if title:
        ax.set_title(title, fontsize=9)
    agent_handles = [] if many else ax.get_legend_handles_labels()[0]
    if legend:
        ax.legend(handles=agent_handles + handles, fontsize=6, loc="upper left", framealpha=0.6)
    return agent_handles + handles


def _traj_ax(fig: Figure, pos, dim: int):
    return fig.add_subplot(*pos, projection="3d") if dim == 3 else fig.add_subplot(*pos)


def _member(res, member: int, bands: bool = True) -> str:
    """The batch member drawn, and what the bands are (where a figure draws the batch's)."""
    B = res.q.shape[1]
    if B == 1:
        return ""
    return f"| batch member {member} of {B}" + (" (bands: min-max over the batch)" * bands)


def trajectories_figure(res, title: str = "", member: int = 0) -> Figure:
    """Paths, final formation and desired shape of one run (one batch member).

    Args:
        res: a :class:`flockgp.simulate.SimResult`.
        title: the figure's title.
        member: the batch member drawn.

    Returns:
        The Figure.
    """
    fig = Figure(figsize=(6.8, 6.0), layout="constrained")
    ax = _traj_ax(fig, (1, 1, 1), res.q.shape[-1])
    trajectory_axes(ax, res, _member(res, member).removeprefix("| ") or None, member)
    fig.suptitle(_wrap(f"{title} | {res.controller}".strip(" |")), fontsize=9)
    return fig


def _no_roundoff(ax, values: np.ndarray) -> None:
    """A series constant to round-off (the oracle's mean velocity) drawn as constant, not as
    noise magnified by an offset axis."""
    lo, hi = float(np.min(values)), float(np.max(values))
    if hi - lo <= 1e-9 * max(abs(lo), abs(hi), 1.0):
        mid, span = 0.5 * (lo + hi), max(abs(lo), abs(hi), 1.0)
        ax.set_ylim(mid - 0.05 * span, mid + 0.05 * span)


def _series_plot(ax, t, values: np.ndarray, member: int, **kw) -> None:
    """values (R, B): member's line, and the batch's min-max band where B > 1."""
    ax.plot(t, values[:, member], **kw)
    if values.shape[1] > 1:
        ax.fill_between(t, values.min(1), values.max(1), color=kw.get("color"), alpha=0.15)


def metrics_figure(res, title: str = "", member: int = 0) -> Figure:
    """|e|, |delta|, V/V(0), mean velocity, mean neighbour distance and |u_i|, |f_i| over time.

    Args:
        res: a :class:`flockgp.simulate.SimResult`.
        title: the figure's title.
        member: the batch member of the per-agent panels (the others: a min-max band).

    Returns:
        The Figure.
    """
    s = {k: v.cpu().numpy() for k, v in series(res).items()}
    t = res.t.cpu().numpy()
    dim = res.q.shape[-1]
    color, _ = _style(res.controller)
    fig = Figure(figsize=(12.5, 6.8), layout="constrained")
    axs = fig.subplots(2, 3)
    panels = [
        ("shape_error", f"|e| [{LENGTH}^2]", "squared-distance error"),
        ("velocity_disagreement", f"|delta| [{SPEED}]", "velocity disagreement"),
        ("lyapunov_normalized", "V / V(0)", "normalized Lyapunov function"),
    ]
    for ax, (k, ylabel, head) in zip(axs[0], panels, strict=True):
        _series_plot(ax, t, s[k], member, color=color)
        ax.set_yscale("log")
        ax.set(title=head, ylabel=ylabel)
    mv = s["mean_velocity"][:, member]
    for c in range(dim):
        axs[1, 0].plot(t, mv[:, c], label=f"v_bar_{AXES[c]}")
    axs[1, 0].set(title="average velocity", ylabel=f"v_bar [{SPEED}]")
    _no_roundoff(axs[1, 0], mv)
    axs[1, 0].legend(fontsize=7, loc="best", framealpha=0.6)
    _series_plot(axs[1, 1], t, s["mean_neighbour_distance"], member, color=color)
    axs[1, 1].axhline(float(res.framework.distances.mean()), color="k", ls=":", label="mean d_k")
    axs[1, 1].set(title="average neighbour distance", ylabel=f"mean |z_k| [{LENGTH}]")
    axs[1, 1].legend(fontsize=7, framealpha=0.6)
    un = np.linalg.norm(res.u[:, member].cpu().numpy(), axis=-1)
    fn = np.linalg.norm(res.f_true[:, member].cpu().numpy(), axis=-1)
    n = un.shape[1]
    colors = _colors(n)  # one colour per agent, as in the paths
    for i in range(n):  # |f_i| wide and pale under |u_i|: where u cancels f, both show
        label = None if n > MANY_AGENTS else f"agent {i + 1}"
        if np.any(fn[:, i]):
            axs[1, 2].plot(t, fn[:, i], lw=3.0, alpha=0.35, color=colors[i])
        axs[1, 2].plot(t, un[:, i], lw=0.8, color=colors[i], label=label)
    axs[1, 2].set_yscale("symlog", linthresh=1.0)
    axs[1, 2].set(title="|u_i| (thin) and |f_i| (wide, pale)", ylabel=f"[{ACCELERATION}]")
    styles = [
        Line2D([], [], color="0.3", lw=0.8, label="|u_i|"),
        Line2D([], [], color="0.3", lw=3.0, alpha=0.35, label="|f_i| (disturbed)"),
    ]
    handles = ([] if n > MANY_AGENTS else axs[1, 2].get_legend_handles_labels()[0]) + styles
    axs[1, 2].legend(handles=handles, fontsize=7, ncol=2, framealpha=0.6)
    for ax in axs.flat:
        ax.set_xlabel("t [s]")
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
    fig.suptitle(_wrap(f"{title} | {res.controller} {_member(res, member)}".strip()), fontsize=9)
    return fig


def _force_limits(real: np.ndarray, predicted: np.ndarray) -> tuple[float, float]:
    """y limits of a force panel: the real force and the prediction, the prediction before its
    first data (zero, no model yet) left out, with a margin."""
    started = np.flatnonzero(predicted != 0)
    shown = np.concatenate([real, predicted[started[0] :] if started.size else predicted[:0]])
    shown = shown[np.isfinite(shown)]  # a diverged run's last records
    if not shown.size:
        return -1.0, 1.0
    lo, hi = float(shown.min()), float(shown.max())
    pad = 0.08 * (hi - lo) if hi > lo else max(1.0, 0.1 * abs(hi))
    return lo - pad, hi + pad


def _spans(t: np.ndarray, index: np.ndarray, gap: float = 0.0, most: int = 2) -> str:
    """The times of the records ``index`` (sorted, nonempty) as windows "t = a-b s" (a lone
    record: "t = a s"): consecutive records form a window, and windows at most ``gap`` apart
    join (records are consecutive when closer than 1.5 median spacings of ``t``). The first
    ``most`` windows are named, then how many more; the times have the decimals of the
    records' spacing."""
    spacing = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    breaks = np.flatnonzero(t[index[1:]] - t[index[:-1]] > max(gap, 0.0) + 1.5 * spacing)
    starts = np.concatenate(([index[0]], index[breaks + 1]))
    ends = np.concatenate((index[breaks], [index[-1]]))
    places = min(6, max(0, math.ceil(-math.log10(spacing)))) if spacing > 0 else 3

    def at(k) -> str:
        return f"{t[k]:.{places}f}".rstrip("0").rstrip(".") if places else f"{t[k]:.0f}"

    spans = [
        f"{at(a)}-{at(b)}" if b > a else at(a)
        for a, b in zip(starts[:most], ends[:most], strict=True)
    ]
    more = f" and {len(starts) - most} more" if len(starts) > most else ""
    return f"t = {', '.join(spans)} s{more}"


def forces_figure(res, title: str = "", member: int = 0) -> Figure | None:
    """Real vs predicted force (f_hat + mu, +-2 sigma) per disturbed agent.

    Args:
        res: a :class:`flockgp.simulate.SimResult`.
        title: the figure's title.
        member: the batch member drawn.

    Returns:
        The Figure, or None if no agent is disturbed.
    """
    f = res.f_true[:, member].cpu().numpy()
    mu = res.f_pred[:, member].cpu().numpy()
    sd = res.f_std[:, member].cpu().numpy()
    t = res.t.cpu().numpy()
    agents = [i for i in range(f.shape[1]) if np.any(f[:, i])]
    if not agents:
        return None
    dim = f.shape[-1]
    fig = Figure(figsize=(3.8 * dim, 2.5 * len(agents) + 0.6), layout="constrained")
    axs = fig.subplots(len(agents), dim, squeeze=False)
    for r, i in enumerate(agents):
        for c in range(dim):
            ax = axs[r, c]
            ax.plot(t, f[:, i, c], color="k", lw=1.2, label="real")
            ax.plot(t, mu[:, i, c], color="tab:red", lw=1.0, ls="--", label="predicted")
            lo = hi = mu[:, i, c]
            if sd.any():  # zero where the run did not record it (sim.record_std=false)
                lo, hi = mu[:, i, c] - 2 * sd[:, i, c], mu[:, i, c] + 2 * sd[:, i, c]
                ax.fill_between(t, lo, hi, color="tab:red", alpha=0.2, label="+-2 sigma")
            y_lo, y_hi = _force_limits(f[:, i, c], mu[:, i, c])
            ax.set_ylim(y_lo, y_hi)
            name = f"agent {i + 1}: f_{AXES[c]}"
            # the axis is the forces': where the prediction or its band leaves it (or is not
            # finite: a diverged run's last records), the title says when, on a line of its own
            shown = np.isfinite(lo) & np.isfinite(hi)
            off = np.flatnonzero(~shown | (lo < y_lo) | (hi > y_hi))
            if off.size:
                gap = OFF_AXIS_GAP * (t[-1] - t[0])
                # the first window and how many more: a longer title runs into its neighbour's
                name += f"\noff the axis in {_spans(t, off, gap=gap, most=1)}"
            ax.set(title=name, ylabel=f"f_{AXES[c]} [{ACCELERATION}]")
            ax.title.set_fontsize(9)
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
    axs[0, 0].legend(fontsize=7, framealpha=0.6)
    head = f"{title} | real / predicted force on the disturbed agents"
    head += f" {_member(res, member, bands=False)}"
    fig.suptitle(_wrap(head.strip()), fontsize=9)
    return fig


def run_figures(res, title: str = "", member: int = 0) -> dict[str, Figure]:
    """The figures of one run, by file stem: trajectories, metrics and (learning) forces.

    Args:
        res: a :class:`flockgp.simulate.SimResult`.
        title: the figures' title.
        member: the batch member drawn.

    Returns:
        dict: {"trajectories": Figure, "metrics": Figure[, "forces": Figure]}.
    """
    figs = {
        "trajectories": trajectories_figure(res, title, member),
        "metrics": metrics_figure(res, title, member),
    }
    # a model that learns: a recorded std, or (sim.record_std=false) a prediction that is
    # not the true force (the known-model law predicts f itself)
    learned = bool(res.f_std.any()) or (
        bool(res.f_pred.any()) and not torch.equal(res.f_pred, res.f_true)
    )
    forces = forces_figure(res, title, member) if learned else None
    if forces is not None:
        figs["forces"] = forces
    return figs


def _shared_limits(results: dict, member: int) -> list[tuple[float, float]]:
    q = np.concatenate(
        [r.q[:, member].cpu().numpy().reshape(-1, r.q.shape[-1]) for r in results.values()]
    )
    lo, hi = q.min(0), q.max(0)
    pad = 0.05 * float((hi - lo).max())
    return [(float(a) - pad, float(b) + pad) for a, b in zip(lo, hi, strict=True)]


def _compare_size(limits: list[tuple[float, float]], panels: int) -> tuple[float, float]:
    """The comparison's size in inches: each 2D panel shaped as the shared limits (a flock
    pushed far along one axis gets tall or wide panels, not blank ones), plus the legend."""
    if len(limits) == 3:
        return 5.2 * panels + 1.6, 5.0
    (x0, x1), (y0, y1) = limits
    if not (x1 > x0 and y1 > y0):  # a flock at one point, or limits not finite
        return 5.2 * panels + 1.8, 5.0
    aspect = (y1 - y0) / (x1 - x0)
    height = 4.6 if aspect >= 1 else max(2.4, 5.6 * aspect)
    width = min(6.0, max(1.8, height / aspect))
    return width * panels + 1.8, height + 1.0


def compare_figures(results: dict, title: str = "", member: int = 0) -> dict[str, Figure]:
    """The paper's comparisons across variants.

    Their trajectories side by side at one scale, and V/V(0) (nominal dashed, learning
    solid), the mean speed and the neighbour distance.

    Args:
        results: {variant name: SimResult}, the main one first.
        title: the figures' title.
        member: the batch member drawn.

    Returns:
        dict: {"compare_trajectories": Figure, "compare_metrics": Figure}.
    """
    names = list(results)
    first = next(iter(results.values()))
    dim = first.q.shape[-1]
    limits = _shared_limits(results, member)
    traj = Figure(figsize=_compare_size(limits, len(names)), layout="constrained")
    for k, name in enumerate(names):
        ax = _traj_ax(traj, (1, len(names), k + 1), dim)
        handles = trajectory_axes(ax, results[name], name, member, limits=limits, legend=False)
    traj.legend(handles=handles, fontsize=7, loc="outside right center", framealpha=0.6)
    head = f"{title} | trajectories at one scale {_member(first, member)}".strip()
    traj.suptitle(_wrap(head), fontsize=9)
    fig = Figure(figsize=(14, 7.6), layout="constrained")
    axs = fig.subplots(2, 3).ravel()
    logs = ("lyapunov_normalized", "velocity_disagreement", "shape_error")  # log axes
    for name, res in results.items():
        s = {k: v.cpu().numpy() for k, v in series(res).items()}
        t = res.t.cpu().numpy()
        color, ls = _style(name)
        for ax, key in zip(axs, logs, strict=False):
            _series_plot(ax, t, s[key], member, color=color, ls=ls, label=name)
        speed = np.linalg.norm(s["mean_velocity"][:, member], axis=-1)
        axs[3].plot(t, speed, color=color, ls=ls, label=name)
        _series_plot(
            axs[4], t, s["mean_neighbour_distance"], member, color=color, ls=ls, label=name
        )
    for ax in axs[:3]:
        ax.set_yscale("log")
    labels = [
        ("normalized Lyapunov function", "V / V(0)"),
        ("velocity disagreement", f"|delta| [{SPEED}]"),
        ("squared-distance error", f"|e| [{LENGTH}^2]"),
        ("speed of the flock's average velocity", f"|v_bar| [{SPEED}]"),
        ("average neighbour distance", f"mean |z_k| [{LENGTH}]"),
    ]
    for ax, (head, ylabel) in zip(axs, labels, strict=False):
        ax.set(title=head, ylabel=ylabel, xlabel="t [s]")
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, framealpha=0.6)
    fig.delaxes(axs[5])
    fig.suptitle(_wrap(f"{title} {_member(first, member)}".strip()), fontsize=9)
    return {"compare_trajectories": traj, "compare_metrics": fig}
