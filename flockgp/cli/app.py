"""Hydra entry point: config -> objects -> simulate -> artifacts.

    python -m flockgp.run graph=tetra kernel=matern
    python -m flockgp.run -m gp.budget=50,100,200 kernel=rbf,matern

Each run writes metrics.json, trajectory.npz, gp.npz and bound.npz (learning runs), figures/
and, with ``viz.animate``, animation.gif to its Hydra run dir; the variants named in
``compare`` (presets of conf/controller/) go to compare/<variant>/. ``main`` returns the metric
named by ``objective`` so that sweepers can optimise it. Its package, :mod:`flockgp.cli` (this
app, its multirun callback, its help and the config schema), is the only one that knows Hydra:
the core raises errors naming its own parameters, and :func:`config_group` maps them to config
keys. :mod:`flockgp.run` is the app's entry module and names its Python API.

Exit codes: 0 done; 2 bad input (one line on stderr naming the key and value, no artifacts);
3 a run that diverged or failed numerically (artifacts, config and the error kept).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import os
import re
import signal
import sys
import time
import warnings
from contextlib import contextmanager
from functools import partial
from importlib.resources import files
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, InstantiationException, MissingConfigException
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import (
    ConfigAttributeError,
    ConfigKeyError,
    InterpolationResolutionError,
    OmegaConfBaseException,
)

from flockgp import rundir, runtime
from flockgp.artifacts import (
    VariantRun,
    combined_metrics,
    failed_variants,
    gp_report,
    write_artifacts,
    write_json,
)
from flockgp.bound import report as bound_report
from flockgp.cli import callbacks, configs
from flockgp.cli.help import GROUPS, key_comments
from flockgp.cli.messages import end_line, label, run_tag, start_line
from flockgp.disturbances import Disturbance
from flockgp.errors import (
    Interrupted,
    ParameterError,
    check_count,
    check_positive,
    check_seed,
)
from flockgp.gp.fit import ITERS_WHY, MAX_ITERS
from flockgp.gp.learner import BUDGET_WHY, sample_steps
from flockgp.graphs import Framework
from flockgp.integrate import record_count
from flockgp.metrics import summary
from flockgp.monitor import hold_interrupts, left_signal
from flockgp.simulate import SimConfig, check_initial_state, simulate
from flockgp.study import report, sweep


def task_overrides(hc) -> list[str]:
    """The job's overrides (``hydra.overrides.task``), their interpolations resolved, or as the
    user wrote them where one does not resolve (``seed=${oops}``: iterating the ListConfig
    would raise, before the run could name the override at fault)."""
    try:
        return [str(o) for o in hc.overrides.task]
    except OmegaConfBaseException:
        return [str(o) for o in OmegaConf.to_container(hc.overrides.task, resolve=False)]


# a run dir's name: its overrides, shortened (conf/config.yaml's hydra.run.dir)
if not OmegaConf.has_resolver("flockgp_tag"):
    OmegaConf.register_new_resolver(
        "flockgp_tag",
        lambda: run_tag(
            task_overrides(HydraConfig.get()),
            named=[str(HydraConfig.get().runtime.choices.get(g)) for g in ("graph", "controller")],
        ),
        use_cache=False,
    )

__all__ = [
    "ConfigError",
    "build",
    "composition_error",
    "compose",
    "config_group",
    "controller_node",
    "main",
    "make_controller",
    "run",
    "run_config",
    "run_variants",
]

log = logging.getLogger("flockgp")
configs.register()  # the typed schemas, before any composition


class ConfigError(ValueError):
    """Bad input at the CLI: ``key`` is the config key (``gp.budget``), ``value`` its value."""

    def __init__(self, key: str, value: object, why: str):
        self.key, self.value, self.why = key, value, why
        super().__init__(f"{key}={value!r}: {why}")

    @classmethod
    def from_line(cls, line: str, overrides=()) -> ConfigError:
        """The error of a composition's one-line message (:func:`composition_error`), its
        text kept as it is, for the override of ``overrides`` that it names.

        Args:
            line: the message (``key=value: why``, ``~key: why``, or Hydra's own).
            overrides: the overrides composed.

        Returns:
            ConfigError: ``str()`` the line, ``why`` the line; ``key`` and ``value`` those of
            the override the line begins with (else the one it quotes, ``'sim.T'``, else the
            first that Hydra's parser refuses or reads as a sweep), the value as written
            (None for ``~key``); ``key`` "" where none is found.
        """
        given = {}
        for o in map(str, overrides):  # the last of a key wins, as in Hydra
            head, eq, tail = o.partition("=")
            given[head.lstrip("~+")] = tail if eq else None
        keys = sorted(given, key=len, reverse=True)
        begins = [k for k in keys if re.match(rf"[~+]*{re.escape(k)}[=:]", line)]
        quoted = [k for k in keys if f"'{k}'" in line]
        key = (begins or quoted or [_unparsed(overrides)])[0]
        err = cls(key, given.get(key), line)
        err.args = (line,)
        return err


def _unparsed(overrides) -> str:
    """The key of the first override that Hydra's parser refuses or reads as a sweep (a
    message that names no key: ``mismatched input``, ``Ambiguous value``); "" where none."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for o in map(str, overrides):
        try:
            if not parser.parse_override(o).is_sweep_override():
                continue
        except Exception:  # noqa: BLE001 - any refusal of the parser marks it
            pass
        return o.partition("=")[0].lstrip("~+")
    return ""


def _unwrap(exc: BaseException) -> BaseException:
    while isinstance(exc, InstantiationException) and exc.__cause__ is not None:
        exc = exc.__cause__
    return exc


@contextmanager
def config_group(group: str | None):
    """Map a ParameterError raised while building the config ``group`` (wrapped by Hydra's
    instantiate or not) to a ConfigError naming the key ``group.param``."""
    try:
        yield
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - re-raised unless it is bad input
        located = re.search(r"Error locating target '([^']+)'", str(exc))
        if isinstance(exc, InstantiationException) and located:
            key = ".".join(k for k in (_full_key(exc) or group, "_target_") if k)
            raise ConfigError(key, located.group(1), "cannot be imported") from None
        err = _unwrap(exc)
        if isinstance(err, ParameterError):
            where = _full_key(exc) or group
            key = f"{where}.{err.param}" if where else err.param
            raise ConfigError(key, err.value, err.why) from None
        raise


def _full_key(exc: BaseException) -> str | None:
    """The config key of the node whose instantiation raised (Hydra names it), if any."""
    found = None
    while isinstance(exc, InstantiationException):
        match = re.search(r"full_key: (\S+)", str(exc))
        found = match.group(1) if match else found
        exc = exc.__cause__
    return found


def _build(node, group: str, **kwargs):
    """Instantiate ``node`` (checked by its schema, :mod:`flockgp.cli.configs`), a
    ParameterError of its constructor named ``group.param``."""
    with config_group(group):
        return instantiate(node, **kwargs)


def build(cfg: DictConfig):
    """Instantiate sim, graph and disturbance from a composed config; returns them."""
    sim: SimConfig = _build(cfg.sim, "sim")
    graph = _build(cfg.graph, "graph")
    dist = _build(cfg.disturbance, "disturbance")
    with config_group("disturbance"):
        dist.check(graph.n, graph.dim)
    return sim, graph, dist


def _options(group: str) -> list[str]:
    """The options of a config group: those of the running app's search path (a
    ``--config-dir``'s too), else the packaged ones."""
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return sorted(GlobalHydra.instance().config_loader().get_group_options(group))
    folder = files("flockgp.conf") / group
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def _presets() -> list[str]:
    """The controller presets (:func:`_options` of ``controller``)."""
    return _options("controller")


def controller_node(cfg: DictConfig, variant: str | None = None) -> DictConfig:
    """The controller config of ``variant``, a preset of conf/controller/, with the main
    controller's gains k_v, k_e (so that the variants differ only in their model), resolved
    against ``cfg`` (a learning preset's ``learner: ${gp}`` is the run's gp); None: the main."""
    if variant is None:
        return cfg.controller
    if variant not in _presets():
        raise ConfigError("compare", variant, f"not a controller preset; presets: {_presets()}")
    preset = compose([f"controller={variant}"]).controller
    tree = OmegaConf.to_container(cfg, resolve=False)
    tree["controller"] = {
        **OmegaConf.to_container(preset, resolve=False),
        "k_v": cfg.controller.k_v,
        "k_e": cfg.controller.k_e,
        "name": variant,
    }
    return OmegaConf.create(tree).controller


#: fewer records than this (the initial and the final state only) make a run warn: its
#: metrics read the records
MIN_RECORDS = 3


def check_compare(cfg: DictConfig) -> None:
    """Refuse a ``compare`` preset that the main controller would stand in for, or repeat.

    A preset named as the main controller is dropped (:func:`compared`): that is right only
    where the two are the same law. A preset of the main controller's law under another name
    would run it twice, under two labels.

    Raises:
        ConfigError: naming ``controller.name`` (the main controller carries a preset's name
            but not its law) or ``compare`` (a preset that is the main controller's law).
    """
    main = cfg.controller.name

    def law(node: DictConfig) -> dict:
        tree = OmegaConf.to_container(node, resolve=True)
        tree.pop("name", None)
        return tree

    for v in cfg.compare:
        node = controller_node(cfg, str(v))
        same_law = law(node) == law(cfg.controller)
        if str(v) == str(main) and not same_law:
            raise ConfigError(
                "controller.name",
                main,
                f"is the name of the compare preset {main!r}, but the controller is not that law "
                f"(another learner, prior or target): rename it, or drop {main!r} from compare",
            )
        if str(v) != str(main) and same_law:
            raise ConfigError(
                "compare",
                str(v),
                f"is the main controller's law ({main!r}) again: drop it from compare",
            )


def never_switches(learner, T: float) -> tuple[str, float, str] | None:
    """Why a learner cannot switch its data within a run of T s, or None where it can.

    A switch needs two samples (at 0 and ``sample_every``), stored while the policy acquires
    (``acquire_until``), and a due time (``first_update`` on) within T; without one, the
    learning law runs as the nominal law under its name.

    Args:
        learner: a bound :class:`flockgp.gp.learner.GPLearner`.
        T: the run's horizon [s].

    Returns:
        (key, value, why) for :class:`flockgp.errors.ConfigError`, or None.
    """
    every, first = learner.sample_every, learner.schedule.first_update
    until = getattr(learner.data, "acquire_until", None)
    tol = 1e-9 * max(1.0, T)
    after = "so no data switch happens and the learning law runs as the nominal one"
    if until is not None and every > until + tol and until < T:
        why = f"stops the data before the second sample (at gp.schedule.sample_every={every}), "
        return "gp.data.acquire_until", until, why + after
    if every > T + tol:
        return "gp.schedule.sample_every", every, f"leaves one sample within sim.T={T}, {after}"
    if first > T + tol:
        return "gp.schedule.first_update", first, f"is after sim.T={T}, {after}"
    return None


#: the config groups that only a learning controller reads (the GPs and their kernel)
LEARNER_GROUPS = ("gp", "kernel")


def unused_learner_overrides(cfg: DictConfig, overrides) -> str | None:
    """A note where the overrides set the GPs or their kernel but no controller of the run
    learns (``controller=nominal`` with ``gp.budget=50``): they change no result, though
    they are checked and name the run (its dir, its identity for ``resume``).

    Args:
        cfg: the run's composed config.
        overrides: the command line's overrides.

    Returns:
        The note, naming the overrides and the controllers; None where a controller learns
        or no such override is given.
    """
    nodes = [cfg.controller, *(controller_node(cfg, v) for v in compared(cfg))]
    if any(node.get("learner") is not None for node in nodes):
        return None
    given = [
        o
        for o in map(str, overrides)
        if o.lstrip("+~").partition("=")[0].replace("/", ".").split(".")[0] in LEARNER_GROUPS
    ]
    if not given:
        return None
    runs = ", ".join([str(cfg.controller.name), *compared(cfg)])
    return (
        f"{' '.join(given)}: changes no result, as no controller of this run learns ({runs}); "
        "it still names the run (its dir, its identity for resume)"
    )


def compared(cfg: DictConfig) -> list[str]:
    """The ``compare`` presets that run beside the main controller: all but one named as the
    main controller (``controller=nominal`` under the default ``compare: [nominal]`` runs the
    nominal law once, and a run's variants keep one name each)."""
    return [str(v) for v in cfg.compare if str(v) != str(cfg.controller.name)]


def make_controller(cfg: DictConfig, node: DictConfig, sim: SimConfig, graph, dist):
    """The controller of ``node`` for this run, bound to its batch, dtype and device, with its
    learner built from the gp config."""
    learner = None
    if node.get("learner") is not None:
        with config_group("kernel"):  # the kernel's own errors named kernel.*, not gp.model.*
            _build(cfg.kernel, "kernel")(batch_shape=torch.Size([1]), ard_num_dims=None)
        same = OmegaConf.to_container(node.learner, resolve=True) == OmegaConf.to_container(
            cfg.gp, resolve=True
        )
        learner, group = (
            (_build(cfg.gp, "gp"), "gp")
            if same
            else (_build(node.learner, "controller.learner"), "controller.learner")
        )
    plain = node.copy()
    plain.learner = None
    make = _build(plain, "controller")
    with config_group("controller"):
        ctrl = make(graph=graph, disturbance=dist, learner=learner)
    try:  # the learner's shapes (named by its group), the prior tried on this run's shape
        return ctrl.bind(sim.batch, sim.torch_dtype, sim.device)
    except ParameterError as exc:
        where = group if learner is not None and exc.param != "prior" else "controller"
        raise ConfigError(f"{where}.{exc.param}", exc.value, exc.why) from None


def run_variants(
    cfg: DictConfig, progress: bool = False, out_dir=None, overrides=()
) -> dict[str, VariantRun]:
    """Simulate the configured controller and then each ``compare`` variant; returns
    {name: VariantRun}, the main controller first. Every config is checked before any runs;
    then, once checked, a note where ``overrides`` (the command line's) set the GPs but no
    controller learns (:func:`unused_learner_overrides`)."""
    with config_group(None):
        configs.check_config(cfg)
        runtime.resolve_threads(cfg.get("threads", "auto"), 1)
        check_positive("settle_tol", cfg.settle_tol)
        check_seed("seed", cfg.seed)
        if cfg.get("gp") is not None:  # checked where no controller uses it, too
            check_count("gp.budget", cfg.gp.budget, 2, BUDGET_WHY)
            for key in ("iters", "warm_iters"):
                if cfg.gp.fit.get(key) is not None:
                    check_count(f"gp.fit.{key}", cfg.gp.fit[key], most=MAX_ITERS, why=ITERS_WHY)
    torch.manual_seed(int(cfg.seed))
    sim, graph, dist = build(cfg)
    bound = _build(cfg.bound, "bound") if cfg.get("bound") is not None else None  # bound=null
    twice = sorted({v for v in cfg.compare if list(cfg.compare).count(v) > 1})
    if twice:
        raise ConfigError("compare", list(cfg.compare), f"lists {twice[0]!r} twice")
    others = compared(cfg)
    nodes = {None: cfg.controller, **{v: controller_node(cfg, v) for v in others}}
    with config_group("sim"):  # before any controller or GP allocates for the batch
        runtime.check_run_memory(sim, graph.n, graph.dim, len(nodes))
        check_initial_state(graph, sim, int(cfg.seed))
    ctrls = {v: make_controller(cfg, node, sim, graph, dist) for v, node in nodes.items()}
    check_compare(cfg)  # after the controllers' own errors (a prior's path, a learner's key)
    names = [c.name for c in ctrls.values()]
    for variant, ctrl in list(ctrls.items())[1:]:
        if names.count(ctrl.name) > 1:  # e.g. a main controller named from its model
            raise ConfigError("compare", variant, f"names the controller {ctrl.name!r} twice")
    for ctrl in ctrls.values():
        if bound is not None and ctrl.learner is not None:
            with config_group("bound"):
                bound.check_input_dim(ctrl.learner.input_dim)
        if ctrl.learner is not None:
            with config_group("gp.schedule"):  # before any run: named by its key
                sample_steps(ctrl.learner.sample_every, sim.dt)
        if ctrl.learner is not None:
            never = never_switches(ctrl.learner, sim.T)
            if never is not None:
                raise ConfigError(*never)
        if ctrl.learner is not None and ctrl.learner.sample_every < sim.dt * (1 - 1e-9):
            log.warning(
                f"gp.schedule.sample_every={ctrl.learner.sample_every} is shorter than "
                f"sim.dt={sim.dt}: the GPs sample every step"
            )
    records = record_count(sim.steps, sim.record_every)
    if records < MIN_RECORDS:
        log.warning(
            f"sim.record_every={sim.record_every} leaves {records} records of the run's "
            f"{sim.steps} steps: the metrics read the records (the force error's second half, "
            "the settling time, the smallest distance)"
        )
    unused = unused_learner_overrides(cfg, overrides)  # after the checks: bad input, one line
    if unused is not None:
        log.warning(unused)
    threads = runtime.apply_threads(cfg.get("threads", "auto"), graph.n * sim.batch)
    title = label(cfg, graph, dist.name, compare=others)
    log.info(start_line(f"{title}; {threads} thread(s)", out_dir))
    setting = _Setting(cfg, sim, graph, dist, bound, threads, progress)
    runs: dict[str, VariantRun] = {}
    with hold_interrupts() as hold:  # a signal between loops stops the next, keeping those done
        for ctrl in ctrls.values():
            runs[ctrl.name] = run = setting.run(ctrl, hold)
            if run.result.status == "interrupted":  # Ctrl-C or SIGTERM: no further variant
                break
    return runs


@dataclasses.dataclass(frozen=True)
class _Setting:
    """What the variants of :func:`run_variants` share: the config, the simulation, the
    framework, the disturbance, the guarantee's settings (None: no guarantee), the threads
    and whether to show progress."""

    cfg: DictConfig
    sim: SimConfig
    graph: Framework
    dist: Disturbance
    bound: object | None
    threads: int
    progress: bool

    def run(self, ctrl, hold) -> VariantRun:
        """Simulate the controller ``ctrl`` and summarize it: metrics, and for a learner its
        GP report and, for an ok run that learned, Theorem 1's guarantee. ``hold`` (of
        :func:`flockgp.monitor.hold_interrupts`) is armed once the loop has finished."""
        cfg, graph, dist = self.cfg, self.graph, self.dist
        res = simulate(graph, ctrl, dist, self.sim, seed=int(cfg.seed), progress=self.progress)
        hold.arm()  # a loop finished: a signal from here on stops the next one, keeping this
        metrics = summary(res, settle_tol=cfg.settle_tol)
        metrics.update(graph=graph.name, disturbance=dist.name, n=graph.n, threads=self.threads)
        arrays = None
        if ctrl.learner is not None:
            metrics["gp"] = gp_report(ctrl.learner)[0]
            if self.bound is not None:  # Theorem 1's guarantee (flockgp.bound)
                done = res.status == "ok" and ctrl.learner.switches > 0  # a fitted GP
                metrics["bound"], arrays = (
                    (None, None)
                    if not done
                    else bound_report(ctrl.learner, res, graph, ctrl, self.bound, disturbance=dist)
                )
        return VariantRun(res, metrics, ctrl, arrays)


def run_config(cfg: DictConfig, out_dir: str | Path | None = None, overrides=()) -> dict:
    """Run the configured controller and its ``compare`` variants; write the artifacts to
    ``out_dir`` when given. Returns the metrics (each variant's under ``compare``).
    ``overrides``: the command line's, for :func:`unused_learner_overrides`'s note."""
    started = time.perf_counter()
    viz = _build(cfg.viz, "viz") if cfg.get("viz") is not None else None
    with config_group("viz"):
        viz = viz and viz.check_run(cfg.sim.batch)
    runs = run_variants(cfg, progress=bool(cfg.progress), out_dir=out_dir, overrides=overrides)
    if out_dir is not None:
        first = next(iter(runs.values()))
        graph, dist = first.result.framework, first.metrics["disturbance"]
        others = list(runs)[1:]  # the variants that ran
        title = {  # a variant's own figures are titled by its name, the main one's by the run's
            name: label(cfg, graph, dist, run.controller.learner is not None, others, name)
            for name, run in runs.items()
        }
        title["compare"] = label(cfg, graph, dist, compare=others)
        fmt = cfg.get("figure_format", "png")
        finish = None
        if viz is not None and viz.animate:  # matplotlib only where an animation is drawn
            from flockgp.viz.animation import write_run_animation

            finish = partial(
                write_run_animation,
                results={n: r.result for n, r in runs.items()},
                viz=viz,
                titles=title,
            )
        write_artifacts(
            out_dir,
            runs,
            figures=bool(cfg.figures),
            title=title,
            figure_format=fmt,
            finish=finish,
            member=viz.member if viz is not None else 0,
        )
    metrics = combined_metrics(runs)
    gps = {name: run.metrics.get("gp") for name, run in runs.items()}  # a variant's: its own
    log.info(end_line(metrics, out_dir, elapsed=time.perf_counter() - started, gps=gps))
    return metrics


def compose(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """The composed run config for CLI-style ``overrides``, for use from Python or notebooks."""
    return _composed(overrides)


def _composed(overrides, hydra: bool = False) -> DictConfig:
    """Hydra's composition of the packaged config under ``overrides``, in the Hydra already
    initialized (a run's) or in one of its own; ``hydra``: with the ``hydra`` node (its
    runtime choices)."""
    from hydra import compose as _compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    run = partial(
        _compose, config_name="config", overrides=list(overrides), return_hydra_config=hydra
    )
    if GlobalHydra.instance().is_initialized():
        return run()
    with initialize_config_module(config_module="flockgp.conf", version_base="1.3"):
        return run()


def run(overrides: list[str] | tuple[str, ...] = (), out_dir: str | Path | None = None) -> dict:
    """Run as the CLI would, from Python: ``run(["experiment=tetra", "sim.T=5"], "out/")``.

    It says what it does as the CLI does: the start line, a progress line every 10% of each
    variant (at most one every 5 s; ``progress=false`` none) and the end line, on stderr, where
    the caller's logging does not show them already (a handler of the ``flockgp`` logger, or
    one of the root logger's that writes to the terminal).

    Returns the metrics; artifacts are written to ``out_dir`` when given.

    Raises:
        ConfigError: bad input, naming its key, as the CLI's one-line errors do (among them a
            group given no option, ``gp=null``, a group every run needs dropped,
            ``~disturbance``, and every override that does not compose: its line is the
            CLI's).
    """
    _check_groups(overrides)
    try:
        cfg = compose(overrides)
    except Exception as exc:  # as main(): what composing raises, Hydra's or in its loader
        if not isinstance(exc, HydraException | OmegaConfBaseException) and not _in_composition(
            exc
        ):
            raise
        line = composition_error(exc, overrides)[0]
        raise ConfigError.from_line(line, overrides) from None
    try:
        with _speaking():
            return run_config(cfg, out_dir, overrides)
    except OmegaConfBaseException as exc:  # resolved as it runs: `sim.T='${nope}'`, as main()
        line = composition_error(exc, overrides)[0]
        raise ConfigError.from_line(line, overrides) from None


@contextmanager
def _speaking():
    """The CLI's lines on stderr for the duration, unless the caller handles them."""
    logger = logging.getLogger("flockgp")
    shown = logger.isEnabledFor(logging.INFO) and any(  # a basicConfig() at INFO or below
        isinstance(h, logging.StreamHandler)
        and h.stream in (sys.stderr, sys.stdout)
        and h.level <= logging.INFO
        for h in logging.getLogger().handlers
    )
    if logger.handlers or shown:
        yield
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("flockgp: %(message)s"))
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


@hydra.main(version_base="1.3", config_path="pkg://flockgp.conf", config_name="config")
def _app(cfg: DictConfig) -> float:
    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    multirun = hc.mode == RunMode.MULTIRUN
    snap = None if multirun else callbacks.snapshot_of(out)
    try:
        with config_group(None):  # resume=true: a finished job of this config returns
            _check_groups(task_overrides(hc))  # before anything runs
            config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
            sweep_dir = Path(str(hc.sweep.dir)) if multirun else None
            stored = sweep.start_job(out, cfg, config, task_overrides(hc), sweep_dir)
        if stored is not None:
            if snap is not None:  # Hydra rewrote .hydra/ for a run that does not happen
                rundir.restore(snap, logs=False)
            return stored
        with warnings.catch_warnings():
            if not cfg.get("verbose", False):  # library warnings only with verbose=true
                warnings.simplefilter("ignore")
            metrics = run_config(cfg, out, task_overrides(hc))
    except (ConfigError, OmegaConfBaseException, HydraException) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        msg = _interpolation_error(exc, task_overrides(hc)) or msg  # named by its override
        print(f"flockgp: error: {msg}", file=sys.stderr)
        if not multirun:
            if snap is not None:
                rundir.restore(snap)  # only what this process wrote
            sys.exit(2)
        _job_record(out, "invalid", msg)  # the sweep goes on
        return float("inf")
    except OSError as exc:  # a full disk, a read-only or forbidden dir: one line, exit 4
        msg = f"{exc.filename or out}: {exc.strerror or exc}"
        _log_quietly(f"error: {msg}")  # stderr, and run.log where the disk still allows
        if not multirun:
            sys.exit(callbacks.EXIT_OS)
        _job_record(out, "os-error", msg)
        return float("inf")
    except KeyboardInterrupt:  # a second Ctrl-C, or one outside the simulation loop
        _log_quietly(f"interrupted: {out} keeps what was written (no metrics.json: unfinished)")
        raise
    except Exception as exc:  # noqa: BLE001 - a crash: the sweep goes on, a single run raises
        if not multirun:
            raise
        log.exception("error: the job crashed")
        _job_record(out, "crashed", f"{type(exc).__name__}: {exc}")
        return float("inf")
    failed = failed_variants(metrics)
    for name, m in failed:
        why = m.get("error") or f"NaN/inf or |state| > sim.max_state={cfg.sim.max_state}"
        log.error(
            f"error: {name} run {m['status']} at t={m['stopped_at']:.4g} s ({why}); "
            f"kept {m['t_final']:.4g} s of records in {out}"
        )
    stopped = [m for _, m in failed if m["status"] == "interrupted"]
    if stopped:  # the sweep stops too; main() exits 128 + the signal
        raise Interrupted(
            signal.SIGTERM if "SIGTERM" in str(stopped[0]["error"]) else signal.SIGINT
        )
    left = left_signal()  # a signal in the last guarantee: the run finished and is written
    if left is not None:
        raise Interrupted(left)
    if failed:
        if not multirun:
            sys.exit(3)
        return float("inf")
    return sweep.objective(metrics, cfg.objective)  # e.g. no settling time: NaN


def _job_record(out: Path, status: str, error: str) -> None:
    """A sweep's job that ends without metrics: error.json, and the job's record of this
    sweep where it stopped before its claim, where the disk still allows."""
    hc = HydraConfig.get()
    try:
        rundir.mark_job(out, task_overrides(hc), report.sweep_id(str(hc.sweep.dir)))
        write_json(out / "error.json", {"status": status, "error": error})
    except OSError:
        pass


def _log_quietly(line: str) -> None:
    """A line in run.log and on stderr; a log file that cannot be written is skipped silently
    (no "--- Logging error ---" traceback)."""
    raise_exceptions, logging.raiseExceptions = logging.raiseExceptions, False
    try:
        log.error(line)
    finally:
        logging.raiseExceptions = raise_exceptions


def _group_value(overrides) -> tuple[str, str] | None:
    """(group, value) of the last override that gives a group a value no option is named by
    (null, a number, a boolean), if any; a word such as ``none`` that names an option of the
    group in the search path (``disturbance=none``, or a ``--config-dir``'s) is that option."""
    found = None
    for o in overrides:
        key, sep, value = o.partition("=")
        if key.startswith("~"):  # a deletion (a sweep writes `~bound` as `~bound=null`)
            continue
        key = key.lstrip("+")
        if not sep or key not in GROUPS:
            continue
        name = value
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            name = value[1:-1]  # a quoted option name is the name, as Hydra reads it
        if not re.fullmatch(r"[A-Za-z_][\w.-]*", name):
            found = (key, value)
        elif value.lower() in ("null", "none", "true", "false") and value not in _options(key):
            found = (key, value)
    return found


#: the config groups a run cannot do without (no default in :class:`configs.RunConf`, or in
#: :class:`configs.LearnerConf` for the learner's parts):
#: ``~<group>`` is refused for these, and dropping is not offered for them
REQUIRED_GROUPS = frozenset(
    prefix + f.name
    for prefix, schema in (("", configs.RunConf), ("gp/", configs.LearnerConf))
    for f in dataclasses.fields(schema)
    if prefix + f.name in GROUPS and f.default == MISSING
)
DROP_WHY = "a run needs one: name one of its options (python -m flockgp.run --help lists them)"
#: the run's own keys (:class:`configs.RunConf`'s fields that are no config group): every run
#: reads them, so ``~<key>`` is refused, as OmegaConf refuses ``~sim.T`` in a typed node
RUN_KEYS = frozenset(f.name for f in dataclasses.fields(configs.RunConf) if f.name not in GROUPS)
KEY_DROP_WHY = "is a key of every run and cannot be dropped: set it instead (--help lists them)"
GROUP_WHY = "choose one option of the group (python -m flockgp.run --help lists them)"


def _check_groups(overrides) -> None:
    """Refuse a group given no option name (``gp=[]``, ``gp=true``), a group every run needs
    dropped (``~disturbance``, where OmegaConf's message would name no override), or one of
    the run's own keys dropped (``~figures``, :data:`RUN_KEYS`).

    Raises:
        ConfigError: naming the group.
    """
    group = _group_value(overrides)
    if group is not None:
        raise ConfigError(group[0], group[1], GROUP_WHY)
    dropped = _dropped(overrides)
    if dropped is not None:
        raise ConfigError(dropped, None, DROP_WHY)
    for key, _, _ in _drops(overrides):  # `~figures`, `~compare=[nominal]`: read later
        if key in RUN_KEYS:
            raise ConfigError(key, None, KEY_DROP_WHY)


def _drops(overrides):
    """The overrides that drop a key or group, ``~key`` or ``~key=value``, as (key without
    the ``~``, whether a value is given, the value)."""
    for o in overrides:
        key, sep, value = o.partition("=")
        if key.startswith("~"):
            yield key[1:], bool(sep), value


def _dropped(overrides, any_option: bool = True) -> str | None:
    """The last group of :data:`REQUIRED_GROUPS` that an override drops: ``~disturbance``
    (``~disturbance=null`` as a sweep writes it), or with ``any_option`` also
    ``~disturbance=<option>``, which drops the group where that option is the chosen one."""
    found = None
    for key, given, value in _drops(overrides):
        if key in REQUIRED_GROUPS and (any_option or not given or value == "null"):
            found = key
    return found


def _in_composition(exc: BaseException) -> bool:
    """Whether ``exc`` was raised while Hydra composed a config (a run's or a sweep job's)."""
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_globals.get("__name__") == "hydra._internal.config_loader_impl":
            return True
        tb = tb.tb_next
    return False


#: the most jobs of a sweep that a refused ``~key`` composes to tell whether key is null
NULL_CHECK_JOBS = 16


def _jobs_overrides(overrides) -> list[list[str]] | None:
    """The overrides of each job of the command line (one job without a sweep), the flags
    (``-m``) left out; None where they do not parse or make more than NULL_CHECK_JOBS jobs."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(
            [str(o) for o in overrides if not str(o).startswith("-")]
        )
        each = [
            [f"{o.get_key_element()}={v}" for v in o.sweep_string_iterator()]
            if o.is_sweep_override()
            else [o.input_line]
            for o in parsed
        ]
    except Exception:  # noqa: BLE001 - what Hydra's parser refuses: the first error stands
        return None
    if math.prod(len(e) for e in each) > NULL_CHECK_JOBS:
        return None
    return [list(job) for job in itertools.product(*each)]


def _null_default(key: str, overrides) -> str | None:
    """Whether ``key`` is null in the config the other overrides compose (in every job of a
    sweep), and what its null stands for: None where it is not null there (or they do not
    compose), else "this config" (a sweep's: "every job's config") with the comment on it in
    the yaml of its group's chosen option, or of an option of the group that the chosen one's
    defaults extend (``gp.fit.lr`` in gp/exact.yaml, which gp/sgpr.yaml extends: "this config
    (adam: the step size (null: 0.05); ...)"), bare where none has one, the jobs' options
    differ in it, or the command line sets it null itself."""
    deletion = f"~{key}"
    multirun = any(str(o) in ("-m", "--multirun") for o in overrides)
    jobs = _jobs_overrides(o for o in overrides if str(o).split("=", 1)[0] != deletion)
    comments = set()
    for rest in jobs or ():
        try:
            cfg = _composed(rest, hydra=True)
        except Exception:  # noqa: BLE001 - a second composition error: say what the first says
            return None
        if multirun and OmegaConf.select(cfg, "hydra.sweeper.params"):  # a preset's sweep:
            return None  # its jobs are not the command line's
        absent = object()
        if OmegaConf.select(cfg, key, default=absent, throw_on_missing=False) is not None:
            return None
        set_here = any(o.split("=", 1)[0].lstrip("+") == key for o in rest)  # threads=null
        comments.add("" if set_here else _null_comment(key, cfg.hydra.runtime.choices))
    if not comments:
        return None
    comment = comments.pop() if len(comments) == 1 else ""
    where = "this config" if len(jobs) == 1 else "every job's config"
    return f"{where} ({comment})" if comment else where


def _null_comment(key: str, choices) -> str:
    """The comment on ``key`` in the yaml of its group's chosen option (``choices``: Hydra's
    runtime choices) or of the options it extends; "" where none has one."""
    group = max((g for g in GROUPS if key.startswith(g.replace("/", ".") + ".")), key=len,
                default=None)  # fmt: skip
    conf = files("flockgp.conf")
    if group is None:
        return key_comments((conf / "config.yaml").read_text()).get(key, "")
    rel, todo, seen = key[len(group) + 1 :], [choices.get(group)], set()
    while todo:  # the chosen option, then the options of its group that its defaults extend
        name = todo.pop(0)
        if not name or name in seen:
            continue
        seen.add(name)
        try:
            text = (conf / group / f"{name}.yaml").read_text()
        except OSError:
            continue
        comment = key_comments(text).get(rel)
        if comment:
            return comment
        todo += re.findall(r"^\s*- (\w+)\s*(?:#.*)?$", text, flags=re.M)
    return ""


def composition_error(exc: BaseException, overrides=()) -> tuple[str, int]:
    """What a failed composition says, and the exit code: Hydra's own message for an unknown
    option of a group (it lists the options; exit 1), else one line ``<key>=<value>: <why>``
    naming the key by the dotted path that reaches it (``disturbance.agents.1.x.0.ampl``, not
    OmegaConf's ``x[0]``) and the value given (exit 2).

    Args:
        exc: the exception of the composition.
        overrides: the command line's overrides, where the value of a key that is not one of
            its node's is found (Hydra's error does not carry it).
    """
    if isinstance(exc, MissingConfigException):
        return _missing_config(exc), 1
    dropped = _dropped(overrides, any_option=False)  # `~graph=six` that matches no choice:
    if dropped is not None:  # Hydra's own message; `~graph`: Hydra's is about what needed it
        return str(ConfigError(dropped, None, DROP_WHY)), 2
    head = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    deleted = re.fullmatch(r"Could not delete from config\. '(.+)' does not exist\.", head)
    if deleted is not None:  # Hydra reads a null as absent: `~gp.fit.lr` (null by default)
        key = deleted.group(1)
        null = _null_default(key, overrides)
        if null is not None:
            return (
                f"~{key}: Hydra deletes only a key that holds a value, and {key} is null in "
                f"{null}: leave it out, or set {key}=<value>"
            ), 2
        return (
            f"~{key}: Hydra deletes only a key that holds a value, and {key} is null or not in "
            f"the config: leave it out, or set {key}=<value>"
        ), 2
    interpolation = _interpolation_error(exc, overrides)
    if interpolation is not None:
        return interpolation, 2
    cause = exc.__cause__
    while cause is not None and not isinstance(cause, OmegaConfBaseException):
        cause = cause.__cause__
    if cause is None:
        bad = _group_value(overrides)
        if bad is not None and head.startswith("Config group override"):
            # `bound=null`, `sim=3`: Hydra's message names no group
            drop = "" if bad[0] in REQUIRED_GROUPS else f"; ~{bad[0]} drops it"
            return f"{bad[0]}={bad[1]!r}: {head} (name an option{drop})", 2
        if bad is not None and not isinstance(exc, HydraException):  # `gp=[1,2]`: a crash
            return f"{bad[0]}={bad[1]!r}: name one option of the group", 2
        return head, 2
    key = re.sub(r"\[(\d+)\]", r".\1", str(getattr(cause, "full_key", "") or ""))
    match = re.search(r"override (\S+?)=(.*)$", head)
    key = key or (match.group(1).lstrip("+~") if match else "")  # OmegaConf named no key
    given = {o.partition("=")[0].lstrip("+~"): o.partition("=")[2] for o in overrides if "=" in o}
    if match:
        given[match.group(1).lstrip("+~")] = match.group(2)
    why = str(getattr(cause, "msg", "") or cause).strip().splitlines()[0]
    if isinstance(cause, ConfigAttributeError | ConfigKeyError):
        node = getattr(cause, "object_type", None)
        keys = [f.name for f in dataclasses.fields(node)] if dataclasses.is_dataclass(node) else []
        parent = key.rpartition(".")[0] or "the config"
        why = f"is not a key of {parent}" + (f"; its keys: {', '.join(keys)}" if keys else "")
        below = [k for k in given if k.startswith(f"{key}.")]  # a path through the unknown key
        if key not in given and below:
            key, why = below[-1], f"{key.rpartition('.')[2]} {why}"
    deleting = any(o.partition("=")[0] == f"~{key}" for o in map(str, overrides))
    if deleting and "deletion" in why:  # `~sim.T` beside `sim.T=0.05`: the deletion's line
        return f"~{key}: {why}", 2
    if key in given:
        value = f"={given[key]!r}"
    elif getattr(cause, "value", None) is not None:  # a key inside the override's value
        value = f"={cause.value!r}"
    else:
        value = ""
    return f"{key or head}{value}: {why}", 2


#: the extra that installs the Hydra plugin of each packaged launcher and sweeper preset
PLUGIN_EXTRAS = {
    "joblib": "cluster",
    "submitit_local": "cluster",
    "submitit_slurm": "cluster",
    "ray": "ray",
    "optuna": "optuna",
}


def _missing_config(exc: MissingConfigException) -> str:
    """One line for a config Hydra cannot find: an unknown option of a group, named with the
    group's options (Hydra's message takes a line for each, and its search path), or a
    launcher or sweeper preset whose Hydra plugin is not installed, with the extra that
    installs it."""
    head = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    group, _, name = str(getattr(exc, "missing_cfg_file", "") or "").rpartition("/")
    options = getattr(exc, "options", None)
    if group and options is not None and "Could not find" in head:
        return f"{group}={name!r}: not an option of {group}; its options: {', '.join(options)}"
    plugin = re.search(r"Could not load 'hydra/(?:launcher|sweeper)/(\w+)'", head)
    if plugin and plugin.group(1) in PLUGIN_EXTRAS:
        extra = PLUGIN_EXTRAS[plugin.group(1)]
        return (
            f"{head} Hydra's {plugin.group(1)} plugin is not installed: pip install -e '.[{extra}]'"
        )
    return head


def _interpolation_error(exc: BaseException, overrides) -> str | None:
    """The line of an interpolation that does not resolve (``seed=${oops}``), naming the
    override that holds it; OmegaConf names the key that read it (``gp.seed``, through the
    configs' ``${seed}``), which the user did not write. None for another error.

    Args:
        exc: the exception of the composition or of the config's resolution.
        overrides: the command line's overrides.
    """
    err = exc
    while err is not None and not isinstance(err, InterpolationResolutionError):
        err = err.__cause__
    if err is None:
        return None
    why = str(getattr(err, "msg", "") or err).strip().splitlines()[0]
    named = re.search(r"'([^']+)'", why)
    held = [o for o in overrides if "=" in o and "${" in o.partition("=")[2]]
    mention = [o for o in held if named and named.group(1) in o.partition("=")[2]]
    if mention or held:
        key, _, value = (mention or held)[-1].partition("=")
        return f"{key.lstrip('+~')}={value!r}: {why}"
    key = re.sub(r"\[(\d+)\]", r".\1", str(getattr(err, "full_key", "") or ""))
    return f"{key}: {why}" if key else why


def _terminated(signum, frame):
    raise Interrupted(signum)


def main() -> None:
    """Console entry point (``flockgp`` / ``python -m flockgp.run``); ``--help`` describes
    the groups and keys (Hydra's own options: ``--hydra-help``).

    A composition that fails (a value of the wrong type, an unknown key, an unknown option)
    says so in one line (:func:`composition_error`), unless ``HYDRA_FULL_ERROR=1`` asks for
    Hydra's traceback."""
    if any(a in ("--help", "-h") for a in sys.argv[1:]):
        from flockgp.cli.help import defaults, help_text

        print(help_text(defaults(compose())))
        return
    if os.environ.get("HYDRA_FULL_ERROR") == "1":
        _app()
        return
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises what it would print, caught here
    signal.signal(signal.SIGTERM, _terminated)  # outside the loop too: one line, 143
    try:
        _app()
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
        name = signal.Signals(signum).name
        print(f"flockgp: interrupted by {name} (the run keeps what it recorded)", file=sys.stderr)
        sys.exit(128 + signum)
    except (HydraException, OmegaConfBaseException) as exc:  # before OSError: Hydra's
        line, code = composition_error(exc, sys.argv[1:])  # MissingConfigException is both
        callbacks.undo_sweep_start()  # a sweep refused as a whole: its dir as it was
        print(f"flockgp: error: {line}", file=sys.stderr)
        sys.exit(code)
    except OSError as exc:  # Hydra's own writes (a job dir it cannot make), before the task's
        print(f"flockgp: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        sys.exit(callbacks.EXIT_OS)
    except Exception as exc:  # e.g. Hydra's ValueError for `bound=null`
        if not _in_composition(exc):  # a run's crash: its traceback
            raise
        line, code = composition_error(exc, sys.argv[1:])
        callbacks.undo_sweep_start()
        print(f"flockgp: error: {line}", file=sys.stderr)
        sys.exit(code)
    finally:
        os.environ.pop("HYDRA_FULL_ERROR", None)


if __name__ == "__main__":
    main()
