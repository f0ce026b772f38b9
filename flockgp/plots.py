"""The paper's figures from recorded runs (matplotlib, Agg). Plots batch member 0.

Figures: trajectories with the desired shape, |e|, |delta|, V/V(0), the mean velocity and the
mean neighbour distance; real against predicted force per disturbed agent with a +-2 sigma band;
and, across controller variants, the paper's comparisons (V/V(0): nominal dashed, learning
solid).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flockgp.metrics import series  # noqa: E402

__all__ = ["align_shape", "plot_run", "plot_forces", "plot_compare", "trajectory_axes"]

AXES = "xyz"
STYLE = {"known": ":", "oracle": ":", "nominal": "--", "learning": "-"}


def align_shape(shape: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The target shape rotated and translated onto positions q (Kabsch, proper rotation)."""
    s = shape - shape.mean(0)
    c = q.mean(0)
    H = s.T @ (q - c)
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(len(H))
    D[-1, -1] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return s @ (Vt.T @ D @ U.T).T + c


def trajectory_axes(ax, res, title: str | None = None, member: int = 0):
    """Draw agents' paths, the final formation (solid) and the desired shape (dotted)."""
    q = res.q[:, member].cpu().numpy()  # (R, n, d)
    edges = res.framework.edges.numpy()
    dim = q.shape[-1]
    colors = plt.cm.tab10(np.arange(q.shape[1]) % 10)
    for i in range(q.shape[1]):
        path = q[:, i].T
        ax.plot(
            *path, color=colors[i], lw=1.0, label=f"agent {i + 1}" if q.shape[1] <= 10 else None
        )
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
    if q.shape[1] <= 10:
        ax.legend(fontsize=6, loc="best")


def _new_traj_ax(fig, pos, dim):
    return fig.add_subplot(*pos, projection="3d") if dim == 3 else fig.add_subplot(*pos)


def plot_run(res, out_dir: str | Path, title: str = "") -> list[Path]:
    """trajectories.png and metrics.png for one run."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dim = res.q.shape[-1]
    fig = plt.figure(figsize=(6, 5))
    ax = _new_traj_ax(fig, (1, 1, 1), dim)
    trajectory_axes(ax, res, f"{title} ({res.controller}): final formation solid, desired dotted")
    paths = [out_dir / "trajectories.png"]
    fig.tight_layout()
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)

    s = {k: v[:, 0].cpu().numpy() for k, v in series(res).items()}
    t = res.t.cpu().numpy()
    fig, axs = plt.subplots(2, 3, figsize=(12, 6.5))
    panels = [
        ("shape_error", "|e|  (squared-distance error)", True),
        ("velocity_disagreement", "|delta|  (velocity disagreement)", True),
        ("lyapunov_normalized", "V / V(0)", True),
    ]
    for ax, (k, lab, log) in zip(axs[0], panels, strict=True):
        ax.plot(t, s[k])
        ax.set_yscale("log" if log else "linear")
        ax.set_title(lab, fontsize=9)
    for c in range(dim):
        axs[1, 0].plot(t, s["mean_velocity"][:, c], label=f"v_bar_{AXES[c]}")
    axs[1, 0].set_title("average velocity", fontsize=9)
    axs[1, 0].legend(fontsize=7)
    axs[1, 1].plot(t, s["mean_neighbour_distance"], label="mean |z_k|")
    axs[1, 1].axhline(float(res.framework.distances.mean()), color="k", ls=":", label="mean d_k")
    axs[1, 1].set_title("average neighbour distance", fontsize=9)
    axs[1, 1].legend(fontsize=7)
    f = res.f_true[:, 0].cpu().numpy()
    u = res.u[:, 0].cpu().numpy()
    colors = plt.cm.tab10(np.arange(u.shape[1]) % 10)  # one colour per agent, as in the paths
    un, fn = np.linalg.norm(u, axis=-1), np.linalg.norm(f, axis=-1)
    for i in range(u.shape[1]):
        axs[1, 2].plot(t, un[:, i], lw=0.8, color=colors[i])
        if np.any(fn[:, i]):
            axs[1, 2].plot(t, fn[:, i], lw=0.8, ls="--", color=colors[i])
    axs[1, 2].set_yscale("symlog", linthresh=1.0)
    axs[1, 2].set_title("|u_i| (solid) and |f_i| (dashed) per agent", fontsize=9)
    for ax in axs.flat:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title} ({res.controller})")
    fig.tight_layout()
    paths.append(out_dir / "metrics.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    if res.controller == "learning":
        paths.extend(plot_forces(res, out_dir, title))
    return paths


def plot_forces(res, out_dir: str | Path, title: str = "") -> list[Path]:
    """forces.png: real vs predicted force for each disturbed agent, +-2 sigma band."""
    f = res.f_true[:, 0].cpu().numpy()
    mu = res.f_pred[:, 0].cpu().numpy()
    sd = res.f_std[:, 0].cpu().numpy()
    t = res.t.cpu().numpy()
    agents = [i for i in range(f.shape[1]) if np.any(f[:, i])]
    if not agents:
        return []
    dim = f.shape[-1]
    fig, axs = plt.subplots(len(agents), dim, figsize=(3.6 * dim, 2.4 * len(agents)), squeeze=False)
    for r, i in enumerate(agents):
        for c in range(dim):
            ax = axs[r, c]
            ax.plot(t, f[:, i, c], color="k", lw=1.2, label="real")
            ax.plot(t, mu[:, i, c], color="tab:red", lw=1.0, ls="--", label="predicted")
            ax.fill_between(
                t,
                mu[:, i, c] - 2 * sd[:, i, c],
                mu[:, i, c] + 2 * sd[:, i, c],
                color="tab:red",
                alpha=0.2,
                label="+-2 sigma",
            )
            ax.set_title(f"agent {i + 1}: f_{AXES[c]}", fontsize=9)
            ax.grid(alpha=0.3)
            if r == len(agents) - 1:
                ax.set_xlabel("t [s]")
    axs[0, 0].legend(fontsize=7)
    fig.suptitle(f"{title}: real / predicted external force")
    fig.tight_layout()
    path = Path(out_dir) / "forces.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def plot_compare(results: dict, out_dir: str | Path, title: str = "") -> list[Path]:
    """The paper's comparison figures across variants (known / nominal / learning)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(results)
    dim = next(iter(results.values())).q.shape[-1]
    fig = plt.figure(figsize=(5 * len(names), 4.6))
    for k, name in enumerate(names):
        ax = _new_traj_ax(fig, (1, len(names), k + 1), dim)
        trajectory_axes(ax, results[name], name)
    fig.suptitle(f"{title}: trajectories (final formation solid, desired shape dotted)")
    fig.tight_layout()
    paths = [out_dir / "compare_trajectories.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(1, 3, figsize=(14, 4))
    for name, res in results.items():
        s = {k: v[:, 0].cpu().numpy() for k, v in series(res).items()}
        t = res.t.cpu().numpy()
        ls = STYLE.get(name, "-")
        axs[0].plot(t, s["lyapunov_normalized"], ls=ls, label=name)
        speed = s["mean_velocity"]
        for c in range(dim):
            axs[1].plot(t, speed[:, c], ls=ls, label=f"{name} v_bar_{AXES[c]}")
        axs[2].plot(t, s["mean_neighbour_distance"], ls=ls, label=name)
    axs[0].set_yscale("log")
    axs[0].set_title("normalized Lyapunov function V/V(0)", fontsize=9)
    axs[1].set_title("average velocity", fontsize=9)
    axs[2].set_title("average neighbour distance", fontsize=9)
    for ax in axs:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    paths.append(out_dir / "compare_metrics.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
