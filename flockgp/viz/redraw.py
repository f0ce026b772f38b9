"""``python -m flockgp.plot RUN_DIR``: a run's figures (and animation) redrawn from its files.

    python -m flockgp.plot outputs/2026-12-15/10-00-00-tetra-learning
    python -m flockgp.plot RUN_DIR --format pdf --out paper/      # vector figures elsewhere
    python -m flockgp.plot RUN_DIR --animate                       # + animation.gif
    python -m flockgp.plot RUN_DIR --no-figures --animate mp4 --frames 240 --fps 30

Nothing is simulated: :mod:`flockgp.artifacts` rebuilds each variant's result from its
``trajectory.npz``, and the figures are those the run writes
(:func:`flockgp.viz.figures.run_figures` per variant, :func:`flockgp.viz.figures.compare_figures`
with variants), with the titles the run kept in metrics.json, into the same layout
(``figures/``, ``compare/<name>/figures/``) under ``--out`` (default RUN_DIR). ``--animate``
adds :func:`flockgp.viz.animation.animate` of the nominal and the main run.

Exit codes: 0 done; 2 bad input (one line on stderr naming the argument and its value).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from flockgp import artifacts
from flockgp.artifacts import FigureFormat, save_figures
from flockgp.errors import OneLineParser, ParameterError
from flockgp.viz.settings import AnimationFormat, View, VizConfig

__all__ = ["main", "redraw"]

#: the command-line argument behind each parameter a bad value can come from
ARGUMENT = {"run_dir": "RUN_DIR", "out": "--out", "format": "--animate"}


def _figure_format(run_dir: Path, fmt) -> FigureFormat:
    """``fmt``, else the format of the figures the run wrote, else png."""
    if fmt is not None:
        return FigureFormat(fmt)
    for f in FigureFormat:
        if any((run_dir / "figures").glob(f"*.{f.value}")):
            return f
    return FigureFormat.png


def redraw(
    run_dir,
    out=None,
    figure_format=None,
    figures: bool = True,
    viz: VizConfig | None = None,
    written_hook=None,
) -> list[Path]:
    """Redraw the figures of the run in ``run_dir``, in the run's layout, from its files.

    Args:
        run_dir: the run's directory.
        out: where to write; None: ``run_dir``.
        figure_format: png, pdf or svg; None: the format the run wrote, else png.
        figures: redraw the figures.
        viz: the animation's settings; an animation is written where ``viz.animate``.
        written_hook: called with each file's path as soon as it is written (progress), or
            None.

    Returns:
        The files written. In an ``out`` other than ``run_dir`` (and not a run's own dir), the
        figures and animation that an earlier redraw left there and this one did not write
        are removed.

    Raises:
        ParameterError: ``out``, for a path that exists and is not a directory (and
            ``run_dir``, ``member``, ``format`` from reading the run and checking ``viz``).
    """
    run_dir = Path(run_dir)
    results = artifacts.load_runs(run_dir)
    dirs = artifacts.variant_dirs(run_dir)
    out = Path(out) if out is not None else run_dir
    if out.exists() and not out.is_dir():
        raise ParameterError("out", str(out), "is not a directory")
    animating = viz is not None and viz.animate
    if viz is not None:  # refused before anything is drawn: a member beyond the batch
        viz.check_run(next(iter(results.values())).q.shape[1])
    member = viz.member if viz is not None else 0
    titles = artifacts.load_titles(run_dir, results)
    fmt = _figure_format(run_dir, figure_format)
    written: list[Path] = []

    def wrote(paths: list[Path]) -> None:
        written.extend(paths)
        for path in paths if written_hook is not None else ():
            written_hook(path)

    if figures:
        from flockgp.viz.figures import compare_figures, run_figures

        for name, res in results.items():
            folder = out / dirs[name].relative_to(run_dir) / "figures"
            figs = run_figures(res, titles[name], member)
            bound = artifacts.load_bound(dirs[name])  # the guarantee of a learning run
            if bound is not None:
                from flockgp.viz.bound import report_figure

                figs["bound"] = report_figure(*bound, titles[name], member)
            wrote(save_figures(folder, figs, fmt))
        if len(results) > 1:
            compare = compare_figures(results, titles["compare"], member)
            wrote(save_figures(out / "figures", compare, fmt))
    if animating:
        from flockgp.viz.animation import write_run_animation

        wrote([write_run_animation(out, results, viz, titles)])
    if out.resolve() != run_dir.resolve():
        _remove_stale(out, written)
    return written


def _remove_stale(out: Path, written: list[Path]) -> None:
    """Remove the figures and the animation in ``out`` that this redraw did not write: an
    earlier redraw's, of another run, into the same ``--out``. Only in the folders a redraw
    writes, and nothing in a run's own dir (its metrics.json there)."""
    if (out / "metrics.json").exists():
        return
    keep = {p.resolve() for p in written}
    figures = [out / "figures", *sorted(out.glob("compare/*/figures"))]
    stale = [p for f in figures for p in f.glob("*") if p.suffix in {".png", ".pdf", ".svg"}]
    stale += [out / "animation.gif", out / "animation.mp4"]
    for path in stale:
        if path.is_file() and path.resolve() not in keep:
            path.unlink()
    for folder in figures[1:]:  # a variant this run does not have: its folders, now empty
        for empty in (folder, folder.parent, folder.parent.parent):
            if empty.is_dir() and not any(empty.iterdir()):
                empty.rmdir()


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        "flockgp.plot", prog="python -m flockgp.plot", description=__doc__.splitlines()[0]
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run's directory (holds trajectory.npz)")
    p.add_argument(
        "--format",
        choices=[f.value for f in FigureFormat],
        help="figure format (default: the run's, else png)",
    )
    p.add_argument("--out", metavar="DIR", help="write here instead of RUN_DIR")
    p.add_argument(
        "--figures",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="redraw the figures (default: yes)",
    )
    p.add_argument(
        "--animate",
        nargs="?",
        const="gif",
        choices=[f.value for f in AnimationFormat],
        help="also write animation.gif (or animation.mp4: needs ffmpeg)",
    )
    defaults = VizConfig()
    p.add_argument("--frames", type=int, default=defaults.frames, help="animation frames")
    p.add_argument("--fps", type=float, default=defaults.fps, help="animation frames per second")
    p.add_argument("--dpi", type=int, default=defaults.dpi, help="animation pixels per inch")
    p.add_argument(
        "--member", type=int, default=None, help="batch member drawn (default: the run's)"
    )
    views = [v.value for v in View]
    view_help = "follow: each flock about its centroid; shared: absolute positions"
    p.add_argument("--view", choices=views, default=defaults.view.value, help=view_help)
    return p


def _run_member(run_dir) -> int:
    """The batch member the run's figures drew (metrics.json's ``figures_member``), else 0."""
    try:
        member = json.loads((Path(run_dir) / "metrics.json").read_text()).get("figures_member")
    except (OSError, ValueError, AttributeError):  # load_runs names what is wrong
        return 0
    return member if isinstance(member, int) and not isinstance(member, bool) else 0


def main(argv: list[str] | None = None) -> int:
    """The console entry point ``python -m flockgp.plot`` (``flockgp-plot``).

    Args:
        argv: the arguments; None: ``sys.argv[1:]``.

    Returns:
        0; bad input exits 2 (SystemExit) with one line on stderr, an OS error writing the
        figures (``--out`` not writable, a full disk) exits 4.
    """
    args = _parser().parse_args(argv)
    started = time.perf_counter()

    def progress(path: Path) -> None:  # each file as it is written (stdout), timed (stderr)
        print(path, flush=True)
        took = time.perf_counter() - started
        print(f"flockgp.plot: {took:.1f} s: {path.name}", file=sys.stderr, flush=True)

    try:
        viz = VizConfig(
            animate=args.animate is not None,
            frames=args.frames,
            fps=args.fps,
            format=args.animate or "gif",
            dpi=args.dpi,
            member=_run_member(args.run_dir) if args.member is None else args.member,
            view=args.view,
        )
        written = redraw(args.run_dir, args.out, args.format, args.figures, viz, progress)
    except ParameterError as exc:
        arg = ARGUMENT.get(exc.param, f"--{exc.param}")
        print(f"flockgp.plot: error: {arg}={exc.value!r}: {exc.why}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as exc:  # --out in a place that cannot be written, a full disk
        print(f"flockgp.plot: error: {exc.filename or args.out}: {exc.strerror}", file=sys.stderr)
        raise SystemExit(4) from None
    took = time.perf_counter() - started
    print(f"flockgp.plot: done in {took:.1f} s: {len(written)} files", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
