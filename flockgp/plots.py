"""The paper's figures from recorded runs, as matplotlib Figures (batch member 0).

Figures: trajectories with the desired shape; |e|, |delta|, V/V(0), the mean velocity, the mean
neighbour distance and |u_i|; real against predicted force per disturbed agent with a +-2 sigma
band; and, across controller variants, the paper's comparisons (V/V(0): nominal dashed,
learning solid). Every function returns Figures and saves nothing: the figures are made with
the object-oriented API (:class:`matplotlib.figure.Figure`), so importing or using this module
neither selects nor changes the matplotlib backend. ``fig.savefig(path)`` writes one.
"""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from flockgp.metrics import series

__all__ = [
    "align_shape",
    "compare_figures",
    "forces_figure",
    "metrics_figure",
    "run_figures",
    "trajectories_figure",
    "trajectory_axes",
]

AXES = "xyz"
STYLE = {"known": ":", "oracle": ":", "nominal": "--", "learning": "-"}


def _colors(n: int) -> np.ndarray:
    return matplotlib.colormaps["tab10"](np.arange(n) % 10)


def align_shape(shape: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The target shape rotated and translated onto positions q (Kabsch, proper rotation)."""
    s = shape - shape.mean(0)
    c = q.mean(0)
    U, _, Vt = np.linalg.svd(s.T @ (q - c))
    D = np.eye(len(U))
    D[-1, -1] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return s @ (Vt.T @ D @ U.T).T + c


def trajectory_axes(ax, res, title: str | None = None, member: int = 0) -> None:
    """Draw agents' paths, the final formation (solid) and the desired shape (dotted)."""
    q = res.q[:, member].cpu().numpy()  # (R, n, d)
    edges = res.framework.edges.numpy()
    n, dim = q.shape[1], q.shape[-1]
    colors = _colors(n)
    for i in range(n):
        ax.plot(*q[:, i].T, color=colors[i], lw=1.0, label=f"agent {i + 1}" if n <= 10 else None)
        ax.scatter(*q[0, i][:, None], color=colors[i], marker="o", s=12)
    fin = q[-1]
    for i, j in edges:
        ax.plot(*np.stack([fin[i], fin[j]]).T, color="k", lw=1.2)
    if res.framework.shape is not None:
        tgt = align_shape(res.framework.shape.numpy(), fin)
        for i, j in edges:
            ax.plot(*np.stack([tgt[i], tgt[j]]).T, color="tab:gray", lw=1.0, ls=":")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if dim == 3:
        ax.set_zlabel("z")
    else:
        ax.set_aspect("equal", adjustable="datalim")
    if title:
        ax.set_title(title, fontsize=9)
    if n <= 10:
        ax.legend(fontsize=6, loc="best")


def _traj_ax(fig: Figure, pos, dim: int):
    return fig.add_subplot(*pos, projection="3d") if dim == 3 else fig.add_subplot(*pos)


def trajectories_figure(res, title: str = "") -> Figure:
    """Paths, final formation (solid) and desired shape (dotted) of one run."""
    fig = Figure(figsize=(6, 5), layout="tight")
    ax = _traj_ax(fig, (1, 1, 1), res.q.shape[-1])
    trajectory_axes(ax, res, f"{title} ({res.controller}): final formation solid, desired dotted")
    return fig


def metrics_figure(res, title: str = "") -> Figure:
    """|e|, |delta|, V/V(0), mean velocity, mean neighbour distance and |u_i|, |f_i|."""
    s = {k: v[:, 0].cpu().numpy() for k, v in series(res).items()}
    t = res.t.cpu().numpy()
    dim = res.q.shape[-1]
    fig = Figure(figsize=(12, 6.5), layout="tight")
    axs = fig.subplots(2, 3)
    panels = [
        ("shape_error", "|e|  (squared-distance error)"),
        ("velocity_disagreement", "|delta|  (velocity disagreement)"),
        ("lyapunov_normalized", "V / V(0)"),
    ]
    for ax, (k, label) in zip(axs[0], panels, strict=True):
        ax.plot(t, s[k])
        ax.set_yscale("log")
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(label.split("  ")[0])
    for c in range(dim):
        axs[1, 0].plot(t, s["mean_velocity"][:, c], label=f"v_bar_{AXES[c]}")
    axs[1, 0].set_title("average velocity", fontsize=9)
    axs[1, 0].set_ylabel("v_bar")
    axs[1, 0].legend(fontsize=7)
    axs[1, 1].plot(t, s["mean_neighbour_distance"], label="mean |z_k|")
    axs[1, 1].axhline(float(res.framework.distances.mean()), color="k", ls=":", label="mean d_k")
    axs[1, 1].set_title("average neighbour distance", fontsize=9)
    axs[1, 1].set_ylabel("distance")
    axs[1, 1].legend(fontsize=7)
    un = np.linalg.norm(res.u[:, 0].cpu().numpy(), axis=-1)
    fn = np.linalg.norm(res.f_true[:, 0].cpu().numpy(), axis=-1)
    colors = _colors(un.shape[1])  # one colour per agent, as in the paths
    for i in range(un.shape[1]):
        axs[1, 2].plot(t, un[:, i], lw=0.8, color=colors[i])
        if np.any(fn[:, i]):
            axs[1, 2].plot(t, fn[:, i], lw=0.8, ls="--", color=colors[i])
    axs[1, 2].set_yscale("symlog", linthresh=1.0)
    axs[1, 2].set_title("|u_i| (solid) and |f_i| (dashed) per agent", fontsize=9)
    axs[1, 2].set_ylabel("acceleration")
    for ax in axs.flat:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title} ({res.controller})")
    return fig


def forces_figure(res, title: str = "") -> Figure | None:
    """Real vs predicted force (f_hat + mu, +-2 sigma) per disturbed agent; None if none is."""
    f = res.f_true[:, 0].cpu().numpy()
    mu = res.f_pred[:, 0].cpu().numpy()
    sd = res.f_std[:, 0].cpu().numpy()
    t = res.t.cpu().numpy()
    agents = [i for i in range(f.shape[1]) if np.any(f[:, i])]
    if not agents:
        return None
    dim = f.shape[-1]
    fig = Figure(figsize=(3.6 * dim, 2.4 * len(agents)), layout="tight")
    axs = fig.subplots(len(agents), dim, squeeze=False)
    for r, i in enumerate(agents):
        for c in range(dim):
            ax = axs[r, c]
            ax.plot(t, f[:, i, c], color="k", lw=1.2, label="real")
            ax.plot(t, mu[:, i, c], color="tab:red", lw=1.0, ls="--", label="predicted")
            lo, hi = mu[:, i, c] - 2 * sd[:, i, c], mu[:, i, c] + 2 * sd[:, i, c]
            ax.fill_between(t, lo, hi, color="tab:red", alpha=0.2, label="+-2 sigma")
            ax.set_title(f"agent {i + 1}: f_{AXES[c]}", fontsize=9)
            ax.set_ylabel(f"f_{AXES[c]}")
            ax.grid(alpha=0.3)
            if r == len(agents) - 1:
                ax.set_xlabel("t [s]")
    axs[0, 0].legend(fontsize=7)
    fig.suptitle(f"{title}: real / predicted external force")
    return fig


def run_figures(res, title: str = "") -> dict[str, Figure]:
    """The figures of one run, by file stem: trajectories, metrics and (learning) forces."""
    figs = {"trajectories": trajectories_figure(res, title), "metrics": metrics_figure(res, title)}
    forces = forces_figure(res, title) if bool(res.f_std.any()) else None
    if forces is not None:
        figs["forces"] = forces
    return figs


def compare_figures(results: dict, title: str = "") -> dict[str, Figure]:
    """The paper's comparisons across variants: their trajectories side by side, and V/V(0)
    (nominal dashed, learning solid), the mean velocity and the mean neighbour distance."""
    names = list(results)
    dim = next(iter(results.values())).q.shape[-1]
    traj = Figure(figsize=(5 * len(names), 4.6), layout="tight")
    for k, name in enumerate(names):
        trajectory_axes(_traj_ax(traj, (1, len(names), k + 1), dim), results[name], name)
    traj.suptitle(f"{title}: trajectories (final formation solid, desired shape dotted)")
    fig = Figure(figsize=(14, 4), layout="tight")
    axs = fig.subplots(1, 3)
    for name, res in results.items():
        s = {k: v[:, 0].cpu().numpy() for k, v in series(res).items()}
        t = res.t.cpu().numpy()
        ls = STYLE.get(name, "-")
        axs[0].plot(t, s["lyapunov_normalized"], ls=ls, label=name)
        for c in range(dim):
            axs[1].plot(t, s["mean_velocity"][:, c], ls=ls, label=f"{name} v_bar_{AXES[c]}")
        axs[2].plot(t, s["mean_neighbour_distance"], ls=ls, label=name)
    axs[0].set_yscale("log")
    labels = [
        ("normalized Lyapunov function V/V(0)", "V / V(0)"),
        ("average velocity", "v_bar"),
        ("average neighbour distance", "distance"),
    ]
    for ax, (head, ylabel) in zip(axs, labels, strict=True):
        ax.set_title(head, fontsize=9)
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle(title)
    return {"compare_trajectories": traj, "compare_metrics": fig}
