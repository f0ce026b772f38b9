"""Animations of recorded runs: the flock moving under each controller, side by side.

One panel per run (by default the nominal law beside the learning law of Theorem 1, eq. (17),
the comparison of Section 5 of the paper), at shared axis limits: the agents with a short trail,
the graph's edges, the desired shape fitted onto the formation
(:func:`flockgp.viz.figures.align_shape`), each agent's velocity v_i, and its real force f_i
against the predicted f_hat_i + mu_i (drawn only where a model runs). Arrows are scaled per
panel, each scale in the panel's legend; the time is in the title. 3D axes for 3D frameworks,
2D otherwise. Written as a GIF (PillowWriter) or an MP4 (FFMpegWriter, H.264, where ffmpeg or
the imageio-ffmpeg package is installed). Like :mod:`flockgp.viz.figures` it draws on a
:class:`matplotlib.figure.Figure` and leaves the backend alone.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib import animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from flockgp.artifacts import atomic_write, trajectory_arrays
from flockgp.errors import ParameterError, check_choice, check_count, check_positive
from flockgp.metrics import ACCELERATION, LENGTH, SPEED
from flockgp.viz.figures import align_shape
from flockgp.viz.settings import AnimationFormat, View, animation_format, ffmpeg_path, frame_indices

__all__ = ["animate", "drawn_title", "trajectory_view", "write_run_animation"]

#: a typical arrow (the 95th percentile of a panel's |v|, or of its |f| and |f_pred|) is this
#: fraction of the largest desired distance d_k long
ARROW = 0.5
CAP = 1.2  # no arrow is drawn longer than this many times the largest d_k
HEAD = 0.22  # arrowhead length / arrow length
TRAIL = 0.1  # each agent's trail: this fraction of the horizon
PANEL_INCHES = (4.8, 5.0)  # one panel; 384 x 400 pixels at 80 dpi
ZOOM = 1.08  # of the 3D box in its panel
V_COLOR, F_COLOR, P_COLOR = "tab:purple", "tab:red", "tab:cyan"
DASHED = (0, (2, 2))
AXES = "xyz"


def trajectory_view(run) -> dict:
    """The arrays an animation draws, of a SimResult or of its trajectory arrays.

    Args:
        run: a :class:`flockgp.simulate.SimResult`, or its trajectory arrays
            (:func:`flockgp.artifacts.trajectory_arrays`, ``load_trajectory``).

    Returns:
        t (R,), q, v, f_true, f_pred (R, B, n, d), edges (E, 2), distances (E,) as numpy, and
        shape (n, d) or None.

    Raises:
        ParameterError: ``runs``, for arrays that lack one of them.
    """
    a = run if isinstance(run, dict) else trajectory_arrays(run)
    need = ("t", "q", "v", "f_true", "f_pred", "edges", "distances")
    missing = [k for k in need if k not in a]
    if missing:
        raise ParameterError("runs", sorted(a), f"trajectory arrays lack {', '.join(missing)}")
    view = {k: np.asarray(a[k]) for k in need}
    view["shape"] = None if a.get("shape") is None else np.asarray(a["shape"])
    return view


def _scale(vectors: np.ndarray, ref: float) -> float:
    """Arrow length per unit of ``vectors`` (..., d), two significant digits (0: all zero)."""
    norms = np.linalg.norm(vectors, axis=-1)
    norms = norms[np.isfinite(norms) & (norms > 0)]
    return float(f"{ARROW * ref / np.percentile(norms, 95):.2g}") if norms.size else 0.0


def _arrow_segments(p: np.ndarray, vec: np.ndarray, camera, cap: float) -> np.ndarray:
    """Shaft and two head strokes from each p (n, d) along vec, at most ``cap`` long: (3 m, 2,
    d), nonzero ones only; in 3D the head opens across the viewing direction ``camera``."""
    length = np.linalg.norm(vec, axis=-1)
    keep = np.isfinite(length) & (length > 0)
    p, vec, length = p[keep], vec[keep], length[keep, None]
    u = vec / length
    vec, length = u * np.minimum(length, cap), np.minimum(length, cap)
    if p.shape[-1] == 2:
        w = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    else:
        w = np.cross(u, camera)
        wn = np.linalg.norm(w, axis=-1, keepdims=True)
        w = np.where(wn > 1e-6, w / np.where(wn > 0, wn, 1.0), np.cross(u, [0.0, 0.0, 1.0]))
    tip = p + vec
    back = tip - HEAD * length * u
    wing = 0.5 * HEAD * length * w
    return np.concatenate(
        [np.stack(pair, axis=1) for pair in ((p, tip), (tip, back + wing), (tip, back - wing))]
    )


def _legend(ax, sv: float, sf: float | None, model: bool, ref: float):
    """What each mark is, and the panel's arrow scales in plain words: what an arrow as long
    as ``ref`` (the largest desired distance, an edge) stands for."""

    def per_edge(scale: float, unit: str) -> str:
        return f"an edge-long arrow: {ref / scale:.3g} {unit}" if scale > 0 else "zero"

    items = [
        ("0.15", "-", 1.6, "formation (edges)"),
        ("0.55", "--", 1.3, "desired shape"),
        (V_COLOR, "-", 1.0, f"velocity ({per_edge(sv, SPEED)})"),
    ]
    if sf is not None:
        items.append((F_COLOR, "-", 1.8, f"real force ({per_edge(sf, ACCELERATION)})"))
    if model:
        items.append((P_COLOR, DASHED, 1.8, "predicted force, f_hat + mu (same scale)"))
    handles = [Line2D([], [], color=c, ls=ls, lw=lw, label=lab) for c, ls, lw, lab in items]
    agents = Line2D([], [], ls="", marker="o", color="tab:blue", markeredgecolor="k",
                    label="agents (trail: last 10% of the run)")  # fmt: skip
    legend = ax.legend(
        handles=[agents, *handles], fontsize=8, loc="upper left", bbox_to_anchor=(0.0, 0.97),
        framealpha=0.85,
    )  # fmt: skip
    return legend


class _Panel:
    """One run's axes: a static background and the artists that change, redrawn (blitted) at
    each frame. ``centred``: positions relative to the flock's centroid at each record."""

    def __init__(self, ax, name: str, run: dict, member: int, shown, ref: float, centred: bool):
        self.ax, self.dim, self.cap = ax, run["q"].shape[-1], CAP * ref
        self.t = run["t"]
        q = run["q"][:, member]
        self.centre = np.nanmean(q, axis=1) if centred else None
        self.q = q - self.centre[:, None] if centred else q
        self.v = run["v"][:, member]
        self.f, self.p = run["f_true"][:, member], run["f_pred"][:, member]
        self.edges, self.shape = run["edges"], run["shape"]
        rec = np.minimum(shown, len(self.t) - 1)
        self.model = bool(np.any(self.p != 0))
        self.sv = _scale(self.v[rec], ref)
        self.sf = _scale(np.concatenate([self.f[rec], self.p[rec]]), ref)
        self.trail = max(1, int(TRAIL * len(self.t)))
        n = self.q.shape[1]
        colors = matplotlib.colormaps["tab10"](np.arange(n) % 10)
        self.trails = self._lines(colors=colors, lw=0.8, alpha=0.6)
        self.desired = self._lines(colors="0.55", lw=1.3, linestyles="--")
        self.formation = self._lines(colors="0.15", lw=1.6)
        self.velocity = self._lines(colors=V_COLOR, lw=1.0)
        self.force = self._lines(colors=F_COLOR, lw=1.8)
        self.pred = self._lines(colors=P_COLOR, lw=1.8, linestyles=DASHED) if self.model else None
        kw = {"depthshade": False} if self.dim == 3 else {}
        self.agents = ax.scatter(
            *self.q[0].T, c=colors, s=34, edgecolors="k", linewidths=0.5, zorder=6, **kw
        )
        text = ax.text2D if self.dim == 3 else ax.text
        self.where = text(0.5, 1.01, "", transform=ax.transAxes, ha="center", fontsize=9)
        self.dynamic = [self.trails, self.desired, self.formation, self.velocity, self.force]
        self.dynamic += [a for a in (self.pred, self.agents, self.where) if a is not None]
        for a in self.dynamic:
            a.set_animated(True)
        ax.set_title(name, fontsize=11, pad=14 if centred else 2)
        self.legend = _legend(
            ax, self.sv, self.sf if np.any(self.f != 0) else None, self.model, ref
        )
        self.legend.set_animated(True)  # drawn after the agents and arrows, at each frame
        for c in AXES[: self.dim]:
            label = f"{c} - {c}_bar [{LENGTH}]" if centred else f"{c} [{LENGTH}]"
            getattr(ax, f"set_{c}label")(label, fontsize=8, labelpad=-2)
        ax.tick_params(labelsize=7, pad=-1)
        if self.dim == 2:
            ax.set_aspect("equal", adjustable="box")

    def _lines(self, **kw):
        kind = Line3DCollection if self.dim == 3 else LineCollection
        return self.ax.add_collection(kind([], **kw), autolim=False)

    def set_limits(self, centre: np.ndarray, half: float) -> None:
        for c in range(self.dim):
            getattr(self.ax, f"set_{AXES[c]}lim")(centre[c] - half, centre[c] + half)
        if self.dim == 3:
            self.ax.set_box_aspect((1, 1, 1), zoom=ZOOM)
            for axis in (self.ax.xaxis, self.ax.yaxis, self.ax.zaxis):
                axis.set_major_locator(MaxNLocator(4))

    def record(self, time: float) -> int:
        return int(np.clip(np.searchsorted(self.t, time, side="right") - 1, 0, len(self.t) - 1))

    def update(self, k: int) -> None:
        q = self.q[k]
        self.trails.set_segments([self.q[max(0, k - self.trail) : k + 1, i] for i in range(len(q))])
        self.formation.set_segments(q[self.edges])
        if self.shape is not None and np.all(np.isfinite(q)):
            self.desired.set_segments(align_shape(self.shape, q)[self.edges])
        cam = None
        if self.dim == 3:
            e, a = np.radians(self.ax.elev), np.radians(self.ax.azim)
            cam = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        self.velocity.set_segments(_arrow_segments(q, self.sv * self.v[k], cam, self.cap))
        self.force.set_segments(_arrow_segments(q, self.sf * self.f[k], cam, self.cap))
        if self.pred is not None:
            self.pred.set_segments(_arrow_segments(q, self.sf * self.p[k], cam, self.cap))
        if self.dim == 3:
            self.agents._offsets3d = tuple(q.T)
        else:
            self.agents.set_offsets(q)
        if self.centre is not None:
            self.where.set_text(f"centroid at ({', '.join(f'{x:.0f}' for x in self.centre[k])})")

    def blit(self) -> None:
        """Draw the changing artists over the restored background (3D: project them first)."""
        for a in self.dynamic:
            if self.dim == 3 and hasattr(a, "do_3d_projection"):
                a.do_3d_projection()
            self.ax.draw_artist(a)
        self.ax.draw_artist(self.legend)


def animate(
    runs: dict,
    path,
    frames: int = 120,
    fps: float = 20.0,
    member: int = 0,
    title: str = "",
    format=None,
    dpi: int = 80,
    view=View.follow,
) -> Path:
    """Write an animation of ``runs``, one panel each, in order, to ``path``, atomically.

    Every panel and frame has the same axis limits; a run that stopped early holds its last
    record.

    Args:
        runs: {name: SimResult or trajectory arrays}.
        path: the file to write.
        frames: records picked evenly over the longest run.
        fps: frames per second.
        member: the batch member drawn.
        title: the figure's title.
        format: gif or mp4; None: the path's suffix.
        dpi: pixels per inch.
        view: ``follow`` draws each flock relative to its centroid (printed atop the panel),
            ``shared`` in absolute positions.

    Returns:
        ``path`` as a Path.

    Raises:
        ParameterError: naming the argument at fault (an empty ``runs``, a ``member`` outside
            the batch, an mp4 without ffmpeg, a bad fps, dpi, view or format).
    """
    path = Path(path)
    fmt = animation_format(path, format)
    fps, dpi = check_positive("fps", fps), check_count("dpi", dpi)
    view = check_choice("view", view, View)
    if not isinstance(runs, dict) or not runs:
        raise ParameterError("runs", runs, "must be a non-empty {name: run} dict")
    views = {name: trajectory_view(r) for name, r in runs.items()}
    first = next(iter(views.values()))
    batch, dim = first["q"].shape[1], first["q"].shape[-1]
    if isinstance(member, bool) or not isinstance(member, int) or not 0 <= member < batch:
        raise ParameterError("member", member, f"must be a batch member, 0 to {batch - 1}")
    exe = ffmpeg_path() if fmt is AnimationFormat.mp4 else None
    if fmt is AnimationFormat.mp4 and exe is None:
        raise ParameterError("format", "mp4", "needs ffmpeg: install it or imageio-ffmpeg")
    longest = max(views.values(), key=lambda r: float(r["t"][-1]))
    times = longest["t"][frame_indices(len(longest["t"]), frames)]
    ref = float(max(np.max(r["distances"]) for r in views.values()))
    fig = Figure(figsize=(PANEL_INCHES[0] * len(views), PANEL_INCHES[1]), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    if dim == 3:
        fig.subplots_adjust(left=0.02, right=0.98, bottom=0.09, top=0.83, wspace=0.06)
    else:
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.13, top=0.83, wspace=0.2)
    panels = []
    for k, (name, r) in enumerate(views.items()):
        ax = fig.add_subplot(1, len(views), k + 1, **({"projection": "3d"} if dim == 3 else {}))
        shown = np.searchsorted(r["t"], times)
        panels.append(_Panel(ax, name, r, member, shown, ref, view is View.follow))
    centre, half = _limits(panels, times, ref)
    for p in panels:
        p.set_limits(centre, half)
    fig.suptitle(title.replace("; ", "\n", 1), fontsize=10, y=0.995, va="top")
    note = f", batch member {member} of {batch}" if batch > 1 else ""
    stamp = fig.text(0.5, 0.915 if title else 0.995, "", ha="center", va="top", fontsize=10)
    stamp.set_animated(True)
    fig.text(
        0.5,
        0.005,
        f"arrows: scales in the legends, at most {CAP:g} edges long",
        ha="center",
        va="bottom",
        fontsize=8,
    )
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    # the frames reach the writer through a figure holding only an image of them
    sink = Figure(figsize=fig.get_size_inches(), dpi=dpi)
    FigureCanvasAgg(sink)
    width, height = canvas.get_width_height()
    image = sink.figimage(np.zeros((height, width, 4), np.uint8))

    def draw(i: int) -> None:
        canvas.restore_region(background)
        for p in panels:
            p.update(p.record(times[i]))
            p.blit()
        stamp.set_text(f"t = {times[i]:.2f} s{note}")
        fig.draw_artist(stamp)
        image.set_data(np.array(canvas.buffer_rgba()))

    def write(tmp: str) -> None:
        media = f"{tmp}.{fmt.value}"
        if fmt is AnimationFormat.gif:
            writer = animation.PillowWriter(fps=fps)
        else:
            writer = animation.FFMpegWriter(fps=fps, codec="h264")
        try:
            with matplotlib.rc_context({"animation.ffmpeg_path": exe or "ffmpeg"}):
                with writer.saving(sink, media, dpi):
                    for i in range(len(times)):
                        draw(i)
                        writer.grab_frame()
            os.replace(media, tmp)
        finally:
            Path(media).unlink(missing_ok=True)

    return atomic_write(path, write)


def _limits(panels: list[_Panel], times: np.ndarray, ref: float) -> tuple[np.ndarray, float]:
    """One axis centre and half-width for every panel and frame: a cube (a square in 2D)
    around the shown positions, with room for arrows of about ``ref``."""
    pts = np.concatenate([p.q[[p.record(t) for t in times]].reshape(-1, p.dim) for p in panels])
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    return 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.6 * ref


def drawn_title(title: str, names: list[str], shown: list[str]) -> str:
    """A comparison's title that names only the variants drawn.

    ``...: learning vs known, nominal; ...`` (:func:`flockgp.cli.messages.label`) becomes
    ``...: learning vs nominal; ...``.

    Args:
        title: the comparison's title.
        names: the run's variants, the main one first.
        shown: those the animation draws.

    Returns:
        The title, its controllers part naming the drawn variants in the run's order.
    """
    drawn = " vs ".join(n for n in names if n in shown)
    return re.sub(r": [^;]*;", lambda _: f": {drawn};", title, count=1)


def write_run_animation(out, results: dict, viz, titles: dict) -> Path:
    """Write ``out/animation.<format>`` of a run's variants as ``viz`` says.

    The nominal run beside the main one (:func:`flockgp.viz.settings.animation_panels`),
    titled ``titles["compare"]`` (the main run's title where it ran alone).

    Args:
        out: the run directory.
        results: {name: SimResult}, the main one first.
        viz: the :class:`flockgp.viz.settings.VizConfig`.
        titles: the run's titles (:func:`flockgp.artifacts.load_titles`).

    Returns:
        The animation's path.
    """
    from flockgp.viz.settings import animation_panels

    names, shown = list(results), animation_panels(results)
    title = titles["compare"] if len(names) > 1 else titles[names[0]]
    if len(names) > 1:
        title = drawn_title(title, names, shown)
    return animate(
        {n: results[n] for n in shown},
        Path(out) / f"animation.{viz.format.value}",
        frames=viz.frames,
        fps=viz.fps,
        member=viz.member,
        dpi=viz.dpi,
        view=viz.view,
        title=title,
    )
