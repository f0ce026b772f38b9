"""Hydra entry point: config -> objects -> simulate -> artifacts.

    python -m flockgp.run graph=tetra kernel=matern
    python -m flockgp.run -m gp.budget=50,100,200 kernel=rbf,matern

Each run writes metrics.json, trajectory.npz, gp.npz (learning runs) and figures/ to its Hydra
run dir; variants named in ``compare`` go to compare/<variant>/. ``main`` returns the metric
named by ``objective`` so that sweepers can optimise it.
"""

from __future__ import annotations

import shutil
import sys
import warnings
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from flockgp import io
from flockgp.errors import FlockConfigError
from flockgp.metrics import OBJECTIVES, summary
from flockgp.simulate import SimConfig, simulate

__all__ = ["main", "run", "run_config", "compose", "build", "make_controller", "VARIANTS"]

#: Controller variants of the paper's figures, as changes to the selected controller config.
VARIANTS = {
    "known": {"model": "oracle", "learn": False, "name": "known"},
    "oracle": {"model": "oracle", "learn": False, "name": "oracle"},
    "nominal": {"model": "none", "learn": False, "name": "nominal"},
    "learning": {"model": "none", "learn": True, "name": "learning"},
}


class DivergedError(RuntimeError):
    """The run crossed sim.max_state or produced NaN/inf; artifacts were still written."""


def _unwrap(exc: BaseException) -> BaseException:
    while isinstance(exc, InstantiationException) and exc.__cause__ is not None:
        exc = exc.__cause__
    return exc


def build(cfg: DictConfig):
    """Instantiate sim, graph and disturbance from a composed config."""
    sim: SimConfig = instantiate(cfg.sim)
    graph = instantiate(cfg.graph)
    dist = instantiate(cfg.disturbance)
    if dist is not None:
        dist.bind(graph.n, graph.dim, sim.torch_dtype, sim.device)
    return sim, graph, dist


def make_controller(cfg: DictConfig, variant: str | None, graph, dist, sim: SimConfig):
    """The controller of cfg.controller, changed to ``variant``, with its learner if it learns."""
    ccfg = OmegaConf.to_container(cfg.controller, resolve=True)
    if variant is not None:
        if variant not in VARIANTS:
            raise FlockConfigError("compare", variant, f"variants are {list(VARIANTS)}")
        ccfg.update(VARIANTS[variant])
    learner = None
    if ccfg.get("learn"):
        make_learner = instantiate(cfg.gp)
        learner = make_learner(
            batch_shape=(sim.batch, graph.n),
            dim=graph.dim,
            dtype=sim.torch_dtype,
            device=sim.device,
        )
    make = instantiate(ccfg)
    ctrl = make(
        graph=graph,
        disturbance=dist,
        learner=learner,
        dtype=sim.torch_dtype,
        device=sim.device,
    )
    return ctrl, learner


def run_variant(cfg, variant, sim, graph, dist, out: Path | None, progress: bool):
    """Simulate one controller variant and write its artifacts under ``out``."""
    ctrl, learner = make_controller(cfg, variant, graph, dist, sim)
    res = simulate(graph, ctrl, dist, sim, learner=learner, seed=cfg.seed, progress=progress)
    metrics = summary(res, settle_tol=cfg.settle_tol)
    metrics.update(graph=graph.name, disturbance=getattr(dist, "name", "none"), n=graph.n)
    if learner is not None:
        metrics["gp"] = learner.state_dict_summary()
    if out is not None:
        io.write_npz(out / "trajectory.npz", io.trajectory_arrays(res))
        if learner is not None:
            io.write_npz(out / "gp.npz", learner.arrays())
        io.write_json(out / "metrics.json", metrics)
        if cfg.figures:
            from flockgp import plots

            plots.plot_run(res, out / "figures", title=f"{graph.name} / {metrics['disturbance']}")
    return res, metrics


def run_config(cfg: DictConfig, out_dir: str | Path | None) -> dict:
    """Run the configured controller (and the ``compare`` variants); returns its metrics."""
    if cfg.objective not in OBJECTIVES:
        raise FlockConfigError("objective", cfg.objective, f"must be one of {list(OBJECTIVES)}")
    torch.manual_seed(int(cfg.seed))
    sim, graph, dist = build(cfg)
    progress = bool(cfg.progress) and sys.stderr.isatty()
    out = Path(out_dir) if out_dir is not None else None
    res, metrics = run_variant(cfg, None, sim, graph, dist, out, progress)
    results = {res.controller: res}
    if cfg.compare:
        metrics["compare"] = {}
        for variant in cfg.compare:
            sub = out / "compare" / variant if out is not None else None
            r, m = run_variant(cfg, variant, sim, graph, dist, sub, progress)
            results[variant] = r
            metrics["compare"][variant] = {k: v for k, v in m.items() if k != "gp"}
        if out is not None:
            io.write_json(out / "metrics.json", metrics)
            if cfg.figures:
                from flockgp import plots

                title = f"{graph.name} / {metrics['disturbance']}"
                plots.plot_compare(results, out / "figures", title)
                if "learning" in results and res.controller != "learning":
                    plots.plot_forces(results["learning"], out / "figures", title)
    return metrics


def compose(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """The composed run config for CLI-style ``overrides``, for use from Python or notebooks."""
    from hydra import compose as _compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return _compose(config_name="config", overrides=list(overrides))
    with initialize_config_module(config_module="flockgp.conf", version_base="1.3"):
        return _compose(config_name="config", overrides=list(overrides))


def run(overrides: list[str] | tuple[str, ...] = (), out_dir: str | Path | None = None) -> dict:
    """Run as the CLI would, from Python: ``run(["experiment=tetra", "sim.T=5"], "out/")``.

    Returns the metrics; artifacts are written to ``out_dir`` when given.
    """
    return run_config(compose(overrides), out_dir)


def _cleanup(out: Path):
    """Remove what this run left in its Hydra dir after a config error (never the cwd)."""
    try:
        if out.resolve() == Path.cwd().resolve():
            return
        for name in (".hydra", "run.log"):
            p = out / name
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            elif p.exists():
                p.unlink()
        for p in out.glob("*.log"):
            p.unlink()
        out.rmdir()  # only if empty
    except OSError:
        pass


@hydra.main(version_base="1.3", config_path="pkg://flockgp.conf", config_name="config")
def _app(cfg: DictConfig) -> float:
    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", module="gpytorch")
            metrics = run_config(cfg, out)
    except (FlockConfigError, InstantiationException, OmegaConfBaseException) as exc:
        err = _unwrap(exc)
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"flockgp: error: {msg}", file=sys.stderr)
        _cleanup(out)
        sys.exit(2)
    if metrics["diverged"]:
        print(
            f"flockgp: error: run diverged at t={metrics['diverged_at']:.4g} s "
            f"(NaN/inf or |state| > sim.max_state={cfg.sim.max_state}); "
            f"kept {metrics['t_final']:.4g} s of records in {out}",
            file=sys.stderr,
        )
        if not multirun:
            sys.exit(3)
        return float("inf")
    value = metrics.get(cfg.objective)
    return float("nan") if value is None else float(value)  # e.g. no settling time: NaN


def main() -> None:
    """Console entry point (``flockgp`` / ``python -m flockgp.run``)."""
    _app()


if __name__ == "__main__":
    main()
