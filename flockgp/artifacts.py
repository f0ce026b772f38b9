"""A run directory: what a run writes there, atomically, and its artifacts read back as
results, without simulating.

A run directory holds ``metrics.json`` (written last; with ``titles``, the figures' titles),
``trajectory.npz`` (batch-major t, q, v, u, f_true, f_pred, f_std, and the framework's edges,
distances and shape), ``gp.npz`` for a learning controller, ``bound.npz`` for its guarantee,
and ``figures/``; each ``compare`` variant of a run goes to ``compare/<variant>/``. Arrays on
disk are batch-major (:mod:`flockgp.layout`).

Writing: :func:`write_artifacts` and its atomic writers. Reading: :func:`load_result` rebuilds a
:class:`flockgp.simulate.SimResult` with its :class:`flockgp.graphs.Framework` (Section 2 of
the paper: edges, desired distances d_k, target shape) from the files, :func:`load_runs` every
variant of a run, :func:`load_bound` its guarantee and :func:`load_titles` its figures' titles,
so that the figures and animations can be redrawn from the files alone.
"""

from __future__ import annotations

import json
import logging
import math
import os
import zipfile
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from flockgp.control import CONTROLLER_NAME
from flockgp.errors import ParameterError
from flockgp.files import atomic_write
from flockgp.graphs import Framework
from flockgp.layout import batch_major
from flockgp.simulate import SimResult

__all__ = [
    "PER_AGENT",
    "FigureFormat",
    "VariantRun",
    "atomic_write",
    "combined_metrics",
    "failed_variants",
    "gp_report",
    "load_bound",
    "load_result",
    "load_runs",
    "load_titles",
    "load_trajectory",
    "save_figures",
    "trajectory_arrays",
    "variant_dirs",
    "write_artifacts",
    "write_json",
    "write_npz",
]

#: the per-record arrays of trajectory.npz, (R, B, n, d) each
PER_AGENT = ("q", "v", "u", "f_true", "f_pred", "f_std")


log = logging.getLogger("flockgp")


@dataclass
class VariantRun:
    """One controller variant of a run, as :func:`write_artifacts` writes it.

    Attributes:
        result: its :class:`flockgp.simulate.SimResult`.
        metrics: its metrics.json content (:func:`flockgp.metrics.summary` and more).
        controller: its :class:`flockgp.control.FlockingController` (a learner's data and
            model go to gp.npz and model.pt).
        bound: the arrays of its guarantee (:func:`flockgp.bound.report`, learning runs) for
            bound.npz, or None.
    """

    result: object  # flockgp.simulate.SimResult
    metrics: dict
    controller: object  # flockgp.control.FlockingController
    bound: dict | None = None


def _clean(x):
    """JSON-safe: non-finite floats become null, numpy scalars become Python numbers."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(path, obj: dict) -> Path:
    """Write ``obj`` as indented JSON, atomically; non-finite floats become null.

    Args:
        path: the file.
        obj: a dict of JSON types and numpy scalars.

    Returns:
        ``path`` as a Path.
    """

    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(_clean(obj), fh, indent=2, sort_keys=False)
            fh.write("\n")

    return atomic_write(path, w)


def write_npz(path, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` as a compressed npz file, atomically.

    Args:
        path: the file.
        arrays: {name: array}.

    Returns:
        ``path`` as a Path.
    """

    def w(tmp):
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    return atomic_write(path, w)


def trajectory_arrays(res) -> dict[str, np.ndarray]:
    """The arrays of trajectory.npz of a SimResult, batch-major, as numpy.

    Args:
        res: a :class:`flockgp.simulate.SimResult`.

    Returns:
        t (R,); q, v, u, f_true, f_pred, f_std (R, B, n, d); edges (E, 2); distances (E,);
        and shape (n, d) where the framework has one.
    """
    out = {"t": res.t.cpu().numpy()}
    for k in PER_AGENT:
        out[k] = getattr(res, k).detach().cpu().numpy()
    out["edges"] = res.framework.edges.cpu().numpy()
    out["distances"] = res.framework.distances.cpu().numpy()
    if res.framework.shape is not None:
        out["shape"] = res.framework.shape.cpu().numpy()
    return out


def load_trajectory(path) -> dict[str, np.ndarray]:
    """Every array of an npz file (trajectory.npz, gp.npz, bound.npz).

    Args:
        path: the file.

    Returns:
        dict: {name: array}, read into memory.
    """
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _spread(a: np.ndarray) -> dict:
    return {"min": float(a.min()), "median": float(np.median(a)), "max": float(a.max())}


def gp_report(learner) -> tuple[dict, dict[str, np.ndarray]]:
    """A learner's summary for metrics.json and its arrays for gp.npz (batch-major).

    Args:
        learner: a bound :class:`flockgp.gp.GPLearner`, after the run.

    Returns:
        tuple: (summary, arrays), the schedule's facts (:meth:`flockgp.gp.GPLearner.summary`)
        with,
        for ``lengthscale`` (input units), ``outputscale`` and ``noise`` (target units
        squared), their min, median and max over the GPs; and every value per GP, the data,
        the switch and fit times (:meth:`flockgp.gp.GPLearner.tensors`) as numpy arrays,
        agent-major (n, B, ...) ones made batch-major (B, n, ...).
    """
    lead = (learner.n, learner.batch)

    def np_(t: Tensor) -> np.ndarray:
        t = t.detach()
        if t.dim() >= 2 and tuple(t.shape[:2]) == lead:  # agent-major (n, B, ...)
            t = batch_major(t)
        return t.cpu().numpy()

    arrays = {k: np_(v) for k, v in learner.tensors().items()}
    summary = learner.summary()
    for key in ("lengthscale", "outputscale", "noise"):
        summary[key] = _spread(arrays[key]) if key in arrays else None
    return summary, arrays


class FigureFormat(str, Enum):
    """The file format of saved figures."""

    png = "png"
    pdf = "pdf"
    svg = "svg"


def save_figures(folder, figures: dict, fmt: FigureFormat = FigureFormat.png, dpi: int = 110):
    """Save Figures as ``folder/<name>.<fmt>`` (png, or vector pdf / svg), each atomically.

    Args:
        folder: where to write (made where missing).
        figures: {file stem: matplotlib Figure}.
        fmt: the format (:class:`FigureFormat` or its value).
        dpi: the resolution of png.

    Returns:
        The paths written, in the order of ``figures``.
    """
    ext = FigureFormat(fmt).value
    return [
        atomic_write(
            Path(folder) / f"{name}.{ext}",
            # tight: a 3D axes' labels lie outside what the constrained layout reserves
            lambda tmp, f=fig: f.savefig(tmp, format=ext, dpi=dpi, bbox_inches="tight"),
        )
        for name, fig in figures.items()
    ]


#: a learned model larger than this (its state) is not written to model.pt
MODEL_FILE_MAX_BYTES = 256 * 2**20


def _write_model(out: Path, model) -> None:
    """``model.pt``: the learned GP model (:func:`flockgp.gp.store.save_model`), for use as
    another run's prior (``controller.prior=<run dir>``); skipped, with a log line, for a
    model without data, larger than :data:`MODEL_FILE_MAX_BYTES`, or with a kernel the file
    format cannot hold."""
    from flockgp.gp.store import save_model
    from flockgp.priors import MODEL_FILE

    if model is None or not model.has_posterior:
        return
    size = sum(
        t.numel() * t.element_size() for t in model.state_dict().values() if isinstance(t, Tensor)
    )
    if size > MODEL_FILE_MAX_BYTES:
        log.info("model.pt not written: the learned model's state is %.3g GiB", size / 2**30)
        return
    try:
        save_model(model, out / MODEL_FILE)
    except ParameterError as exc:
        log.info("model.pt not written: %s", exc)


def _write_variant(out: Path, run: VariantRun, figures, title: str, fmt, member: int) -> None:
    write_npz(out / "trajectory.npz", trajectory_arrays(run.result))
    learner = getattr(run.controller, "learner", None)
    if learner is not None:
        write_npz(out / "gp.npz", gp_report(learner)[1])
        _write_model(out, learner.model)
    if run.bound is not None:
        write_npz(out / "bound.npz", run.bound)
    if figures:
        from flockgp.viz.figures import run_figures

        figs = run_figures(run.result, title, member)
        if run.bound is not None:
            from flockgp.viz.bound import report_figure

            figs["bound"] = report_figure(run.metrics["bound"], run.bound, title, member)
        save_figures(out / "figures", figs, fmt)


def write_artifacts(
    out: str | os.PathLike,
    runs: dict[str, VariantRun],
    *,
    figures: bool = True,
    title: str | dict[str, str] = "",
    figure_format: FigureFormat = FigureFormat.png,
    finish=None,
    member: int = 0,
) -> Path:
    """Write a run's directory, metrics.json last.

    The first of ``runs`` (the main controller) goes to ``out``, the others to
    ``out/compare/<name>/``, then the comparison figures (with more than one variant), and
    last ``out/metrics.json`` (the main metrics, with each variant's under ``compare``, and
    the titles under ``titles``), so that a run killed on the way leaves no metrics.json or a
    complete one.

    Args:
        out: the run directory.
        runs: {variant name: :class:`VariantRun`}, the main controller first.
        figures: draw and save each variant's figures (and the comparisons).
        title: one title for every figure, or one per variant name and ``"compare"``.
        figure_format: the figures' :class:`FigureFormat`.
        finish: ``finish(out)``, where given, writes more (the animation:
            :func:`flockgp.viz.animation.write_run_animation`) before metrics.json.
        member: the batch member the figures draw (``viz.member``).

    Returns:
        The path of metrics.json.
    """
    out = Path(out)
    names = list(runs)
    titles = title if isinstance(title, dict) else dict.fromkeys([*names, "compare"], title)
    _write_variant(out, runs[names[0]], figures, titles[names[0]], figure_format, member)
    for name in names[1:]:
        folder = out / "compare" / name
        _write_variant(folder, runs[name], figures, titles[name], figure_format, member)
        write_json(out / "compare" / name / "metrics.json", runs[name].metrics)
    if figures and len(names) > 1:
        from flockgp.viz.figures import compare_figures

        results = {name: r.result for name, r in runs.items()}
        compare = compare_figures(results, titles["compare"], member)
        save_figures(out / "figures", compare, figure_format)
    if finish is not None:
        finish(out)
    extra = {"titles": titles, "figures_member": member}
    return write_json(out / "metrics.json", {**combined_metrics(runs), **extra})


def combined_metrics(runs: dict[str, VariantRun]) -> dict:
    """The main run's metrics, with each other variant's under ``compare``.

    A learning variant's GP report (``gp``) is kept there too: a sweep's report pools it.

    Args:
        runs: {variant name: :class:`VariantRun`}, the main controller first.

    Returns:
        A new dict (the main metrics are copied, not modified).
    """
    names = list(runs)
    metrics = dict(runs[names[0]].metrics)
    if len(names) > 1:
        metrics["compare"] = {n: dict(runs[n].metrics) for n in names[1:]}
    return metrics


def failed_variants(metrics: dict) -> list[tuple[str, dict]]:
    """The variants of a run whose status is not ok.

    Args:
        metrics: a run's metrics.json content (the main run's, with ``compare``).

    Returns:
        list: [(variant name, its metrics)], the main controller first.
    """
    runs = [(metrics["controller"], metrics), *metrics.get("compare", {}).items()]
    return [(name, m) for name, m in runs if m.get("status", "ok") != "ok"]


#: a variant's name, as metrics.json lists it and ``compare/<name>/`` holds it: never a path
VARIANT_NAME = CONTROLLER_NAME


def _metrics(folder: Path) -> dict:
    """metrics.json of a run dir, checked: an object whose ``compare`` maps names (never
    paths) to objects and whose ``titles`` maps names to strings; {} where there is none."""
    path = folder / "metrics.json"
    if not path.is_file():
        return {}
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ParameterError("run_dir", str(folder), f"unreadable metrics.json ({exc})") from None

    def bad(why: str):
        return ParameterError("run_dir", str(folder), f"corrupt metrics.json: {why}")

    if not isinstance(m, dict):
        raise bad(f"holds a {type(m).__name__}, not an object")
    compare = m.get("compare", {})
    if not isinstance(compare, dict) or not all(isinstance(v, dict) for v in compare.values()):
        raise bad("'compare' is not an object of variants")
    for name in compare:
        if not VARIANT_NAME.fullmatch(name) or name in (".", ".."):
            raise bad(f"'compare' lists {name!r}, which is not a variant name")
        if name == m.get("controller"):
            raise bad(f"'compare' lists {name!r}, the main controller's name")
    if not isinstance(m.get("titles", {}), dict):
        raise bad("'titles' is not an object")
    return m


def _arrays(folder: Path) -> dict[str, np.ndarray]:
    path = folder / "trajectory.npz"
    if not path.is_file():
        raise ParameterError("run_dir", str(folder), "no trajectory.npz: not a run directory")
    try:
        arrays = load_trajectory(path)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ParameterError("run_dir", str(folder), f"unreadable trajectory.npz ({exc})") from None
    missing = [k for k in ("t", *PER_AGENT, "edges", "distances") if k not in arrays]
    if missing:
        raise ParameterError("run_dir", str(folder), f"trajectory.npz lacks {', '.join(missing)}")
    why = _check_trajectory(arrays)
    if why:
        raise ParameterError("run_dir", str(folder), f"corrupt trajectory.npz: {why}")
    return arrays


def _check_trajectory(a: dict[str, np.ndarray]) -> str | None:
    """What is wrong with a trajectory's arrays (shapes, dtypes, edge indices); None: fine."""
    t, q = a["t"], a["q"]
    if t.ndim != 1 or t.shape[0] < 1:
        return f"t has shape {t.shape}, not (R,) with R >= 1 records"
    if q.ndim != 4 or q.shape[0] != t.shape[0] or 0 in q.shape:
        return f"q has shape {q.shape}, not (R, B, n, d) with R = {t.shape[0]}"
    for k in PER_AGENT:
        if a[k].shape != q.shape or not np.issubdtype(a[k].dtype, np.floating):
            return f"{k} has shape {a[k].shape} ({a[k].dtype}), not q's {q.shape} of floats"
    n = q.shape[2]
    edges, dist = a["edges"], a["distances"]
    if edges.ndim != 2 or edges.shape[1] != 2 or not np.issubdtype(edges.dtype, np.integer):
        return f"edges has shape {edges.shape} ({edges.dtype}), not (m, 2) of integers"
    if edges.size and (edges.min() < 0 or edges.max() >= n):
        return f"edges name agents outside 0..{n - 1}"
    if dist.shape != (edges.shape[0],):
        return f"distances has shape {dist.shape}, not one per edge ({edges.shape[0]},)"
    if "shape" in a and a["shape"].shape != q.shape[2:]:
        return f"shape has shape {a['shape'].shape}, not (n, d) = {q.shape[2:]}"
    return None


def load_result(folder, controller: str | None = None) -> SimResult:
    """The SimResult saved in ``folder`` (a run dir or one of its ``compare/<name>/``).

    The framework's q0, v0 are member 0's first record. Status, stop time, steps and wall time
    come from metrics.json where it exists.

    Args:
        folder: the directory holding trajectory.npz.
        controller: the result's name; None: the name in the folder's metrics.json, else the
            folder's name.

    Returns:
        The :class:`flockgp.simulate.SimResult`, batch-major, on the CPU.

    Raises:
        ParameterError: ``run_dir``, for a folder that does not exist, holds no
            trajectory.npz, or holds an unreadable or incomplete one, or an unreadable
            metrics.json.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ParameterError("run_dir", str(folder), "no such directory")
    a = _arrays(folder)
    m = _metrics(folder)
    shape = torch.from_numpy(a["shape"]) if "shape" in a else None
    fw = Framework(
        edges=torch.from_numpy(a["edges"]).long(),
        distances=torch.from_numpy(a["distances"]),
        q0=torch.from_numpy(a["q"][0, 0].copy()),
        v0=torch.from_numpy(a["v"][0, 0].copy()),
        shape=shape,
        name=str(m.get("graph", "custom")),
    )
    return SimResult(
        t=torch.from_numpy(a["t"]),
        **{k: torch.from_numpy(a[k]) for k in PER_AGENT},
        framework=fw,
        controller=controller or str(m.get("controller", folder.name)),
        status=str(m.get("status", "ok")),
        stopped_at=m.get("stopped_at"),
        error=m.get("error"),
        steps=int(m.get("steps", 0)),
        wall_time_s=float(m.get("wall_time_s", 0.0)),
    )


def variant_dirs(run_dir) -> dict[str, Path]:
    """The folders of a run's variants.

    Args:
        run_dir: the run's directory.

    Returns:
        dict: {name: folder}, the main controller first, then its ``compare`` variants in the
        order metrics.json lists them (others by folder name).

    Raises:
        ParameterError: ``run_dir``, for a directory that does not exist or is not a run's.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ParameterError("run_dir", str(run_dir), "no such directory")
    _arrays(run_dir)  # a run directory has a trajectory
    m = _metrics(run_dir)
    main = str(m.get("controller", run_dir.name))
    listed = list(m.get("compare", {}))
    found = sorted(
        p.parent.name
        for p in (run_dir / "compare").glob("*/trajectory.npz")
        if VARIANT_NAME.fullmatch(p.parent.name)
    )
    names = listed + [n for n in found if n not in listed]
    for n in names:  # the run's own folders: a link could lead plot to write elsewhere
        if (run_dir / "compare" / n).is_symlink() or (run_dir / "compare").is_symlink():
            raise ParameterError("run_dir", str(run_dir), f"compare/{n} is a link, not a folder")
    return {main: run_dir, **{n: run_dir / "compare" / n for n in names}}


def load_runs(run_dir) -> dict[str, SimResult]:
    """Every variant's SimResult of a run dir.

    Args:
        run_dir: the run's directory.

    Returns:
        dict: {name: :class:`flockgp.simulate.SimResult`}, the main controller first, then its
        variants (:func:`variant_dirs`).
    """
    return {name: load_result(p, name) for name, p in variant_dirs(run_dir).items()}


def load_bound(folder) -> tuple[dict, dict[str, np.ndarray]] | None:
    """The guarantee saved in ``folder``.

    Args:
        folder: a run dir or one of its ``compare/<name>/``.

    Returns:
        tuple: (metrics.json's ``bound``, bound.npz's arrays), or None where the run computed none
        (no learner, ``~bound``, or skipped).

    Raises:
        ParameterError: ``run_dir``, for a corrupt ``bound`` entry or an unreadable bound.npz.
    """
    folder = Path(folder)
    metrics = _metrics(folder)
    bound = metrics.get("bound")
    if bound is not None and not (
        isinstance(bound, dict) and isinstance(bound.get("rules", {}), dict)
    ):
        raise ParameterError("run_dir", str(folder), "corrupt metrics.json: 'bound' is not one")
    if not bound or "rules" not in bound or not (folder / "bound.npz").exists():
        return None
    try:
        return bound, load_trajectory(folder / "bound.npz")
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ParameterError("run_dir", str(folder), f"unreadable bound.npz ({exc})") from None


def load_titles(run_dir, results: dict) -> dict[str, str]:
    """The titles the run gave its figures.

    From metrics.json's ``titles``, written with the run; a metrics.json without ``titles``
    gets titles built from its other entries, which do not name the kernel, so those titles
    leave it out.

    Args:
        run_dir: the run's directory.
        results: its {name: SimResult} (:func:`load_runs`).

    Returns:
        dict: {variant name: title, "compare": title}.
    """
    names = list(results)
    m = _metrics(Path(run_dir))
    if isinstance(m.get("titles"), dict):
        return {k: str(m["titles"].get(k, "")) for k in [*names, "compare"]}
    dirs = variant_dirs(run_dir)
    learns = {n: (dirs[n] / "gp.npz").is_file() for n in names}
    first = results[names[0]]
    fw, gp = first.framework, m.get("gp")
    ctrl = names[0] + (f" vs {', '.join(names[1:])}" if len(names) > 1 else "")
    gp_part = ""
    if gp:
        policy = f", data {gp['policy']}" if gp.get("policy") else ""  # older runs: unnamed
        fit = f", {gp['optimizer']} fit" if gp.get("optimizer") else ""  # older runs: unnamed
        gp_part = f"; {gp['model']} GP{fit}, budget {gp['budget']}{policy}"
    scene = f"graph {fw.name}, disturbance {m.get('disturbance', '?')}: "
    horizon = float(m.get("t_final", float(first.t[-1])))
    tail = f"; n = {fw.n}, d = {fw.dim}, B = {first.q.shape[1]}, T = {horizon:g} s"

    def title(learn: bool, name: str | None = None) -> str:  # a variant's own: by its name
        who = ctrl if name in (None, names[0]) else f"{name}, beside {names[0]}"
        return scene + who + (gp_part if learn else "") + tail

    titles = {n: title(learns[n], n) for n in names}
    return {**titles, "compare": title(any(learns.values()))}
