"""Typed configs: the schema of every config node, as dataclasses registered in Hydra's
ConfigStore.

Each yaml option of ``conf/`` names its schema first in its defaults list
(``- /schema/sim_schema@_here_``), so that Hydra's composition refuses an unknown key, or a
value of the wrong type or outside an enum's choices, with the key's full path, before anything
is built. The schemas live in a group of their own, ``schema`` (:data:`SCHEMA_GROUP`), not in
the groups they type: an option of a group is a yaml file, never a schema (so
``kernel=glob(*)`` sweeps the kernels only, and Hydra's list of a group's options names no
schema). The schemas declare keys and types only: the values, with the comments that say why,
stay in the yaml files, and the constructors check ranges (``ParameterError``). What
composition lets through, keys added with ``+`` and the nodes of a user's own option that names
no schema, :func:`check_config` refuses after it.

A term of a disturbance is checked by :class:`flockgp.disturbances.Disturbance` itself: its
kind is fixed by exactly its own fields (OmegaConf types no union of dicts).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Optional  # noqa: UP035 - OmegaConf reads typing's Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from flockgp import artifacts, metrics, simulate
from flockgp.bound import config as bound_config
from flockgp.errors import ParameterError
from flockgp.gp import features, fit
from flockgp.viz import settings

__all__ = ["SCHEMAS", "SCHEMA_GROUP", "RunConf", "check_config", "register", "schema_of_target"]


class Choice(str, Enum):
    """The enums of the typed configs: each a copy of the core's enum (the same names and
    values) whose members print as their values, ``str(cfg.objective)`` and f-strings
    included, as the strings the core took before the configs were typed; the core turns
    them into its own enums (``check_choice``, ``FigureFormat(value)``)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


def _choice(enum: type[Enum]) -> type[Choice]:
    """A :class:`Choice` of ``enum``'s members, named as it in this module (so that a config
    pickles, for the launchers that send it to other processes)."""
    return Choice(
        enum.__name__, [(m.name, m.value) for m in enum], module=__name__, qualname=enum.__name__
    )


FigureFormat = _choice(artifacts.FigureFormat)
BetaRule = _choice(bound_config.BetaRule)
Hull = _choice(bound_config.Hull)
Inputs = _choice(features.Inputs)
Optimizer = _choice(fit.Optimizer)
Objective = _choice(metrics.Objective)
DType = _choice(simulate.DType)
AnimationFormat = _choice(settings.AnimationFormat)
View = _choice(settings.View)

# ----------------------------------------------------------------------------- graph


@dataclass
class FrameworkConf:
    """``flockgp.graphs.framework``: a framework from lists (tetra, triangle, six, custom).

    The coordinates are lists of rows of numbers that the constructor checks: OmegaConf cannot
    merge a row of integers (``graph.shape=[[0,0],[400,0],[200,300]]``) into a
    ``list[list[float]]`` (it refuses the int 0), so the rows' entries are untyped here.
    """

    _target_: str = "flockgp.graphs.framework"
    name: str = MISSING
    dim: Optional[int] = None  # noqa: UP045
    edges: list[list[int]] = MISSING
    shape: Optional[list[list[Any]]] = None  # noqa: UP045
    distances: Optional[list[float]] = None  # noqa: UP045
    q0: list[list[Any]] = MISSING
    v0: Optional[list[list[Any]]] = None  # noqa: UP045
    check_rank: Any = "auto"  # true | false | auto


@dataclass
class GrowthConf:
    """``flockgp.graphs.Growth``: how a Henneberg framework places its vertices."""

    _target_: str = "flockgp.graphs.Growth"
    jitter: float = MISSING
    candidates: int = MISSING


@dataclass
class HennebergConf:
    """``flockgp.graphs.henneberg``: a random minimally rigid framework."""

    _target_: str = "flockgp.graphs.henneberg"
    n: int = MISSING
    dim: int = MISSING
    seed: int = MISSING
    scale: float = MISSING
    spread: float = MISSING
    speed: float = MISSING
    growth: GrowthConf = field(default_factory=GrowthConf)
    check_rank: Any = "auto"
    name: Optional[str] = None  # noqa: UP045


# ----------------------------------------------------------------------------- disturbance


@dataclass
class DisturbanceConf:
    """``flockgp.disturbances.Disturbance``: terms per agent (1-based) and axis.

    ``agents`` is untyped: the presets key agents by strings ("1":, so that a dotted path
    reaches a term), while Hydra's override grammar has no quoted dict keys, so a literal on the
    command line keys them by integers (``disturbance.agents={2:{x:[{const:20}]}}``); and
    OmegaConf cannot merge a dict into a typed dict node that is null (it fails with an
    internal error). Disturbance checks the agents, axes and terms, naming each by its path.
    """

    _target_: str = "flockgp.disturbances.Disturbance"
    name: Optional[str] = None  # noqa: UP045
    agents: Any = None  # null | {agent: {axis: [terms]}}


# ----------------------------------------------------------------------------- controller


@dataclass
class ControllerConf:
    """``flockgp.control.FlockingController`` (completed with the graph and the plant)."""

    _target_: str = "flockgp.control.FlockingController"
    _partial_: bool = True
    name: str = MISSING
    k_v: float = MISSING
    k_e: float = MISSING
    prior: Any = "none"  # none | oracle | a run directory | {_target_: your.f_hat, _partial_: true}
    learner: Any = None  # null | ${gp}


# ----------------------------------------------------------------------------- kernel


@dataclass
class KernelConf:
    """A kernel factory of :mod:`flockgp.gp.kernels` without settings (rbf, rq)."""

    _target_: str = MISSING
    _partial_: bool = True


@dataclass
class MaternConf(KernelConf):
    """``flockgp.gp.kernels.matern``."""

    nu: float = MISSING


@dataclass
class CompositeKernelConf(KernelConf):
    """``flockgp.gp.kernels.sum_`` and ``product``: kernels of kernel factories."""

    kernels: list[Any] = MISSING


# ----------------------------------------------------------------------------- gp


@dataclass
class ExactConf:
    """``flockgp.gp.exact.Exact`` (completed with the batch shape by the learner)."""

    _target_: str = "flockgp.gp.exact.Exact"
    _partial_: bool = True
    kernel: Any = MISSING
    inputs: Inputs = MISSING
    noise_std: float = MISSING
    jitter: float = MISSING


@dataclass
class SparseConf(ExactConf):
    """``flockgp.gp.sparse.SGPR`` and ``SVGP``: also their inducing count."""

    _target_: str = MISSING
    inducing: int = MISSING


@dataclass
class ScheduleConf:
    """``flockgp.gp.learner.Schedule``."""

    _target_: str = "flockgp.gp.learner.Schedule"
    sample_every: float = MISSING
    update_every: float = MISSING
    first_update: Optional[float] = MISSING  # noqa: UP045
    refit_growth: Optional[float] = MISSING  # noqa: UP045
    refit_every: Optional[int] = MISSING  # noqa: UP045


@dataclass
class FitConf:
    """``flockgp.gp.fit.FitOptions``."""

    _target_: str = "flockgp.gp.fit.FitOptions"
    optimizer: Optimizer = MISSING
    iters: int = MISSING
    lr: Optional[float] = MISSING  # noqa: UP045
    warm_iters: Optional[int] = MISSING  # noqa: UP045
    members: Optional[int] = None  # noqa: UP045


@dataclass
class LearnerConf:
    """``flockgp.gp.learner.GPLearner``: its typed parts (model, data, schedule, fit)."""

    _target_: str = "flockgp.gp.learner.GPLearner"
    budget: int = MISSING
    seed: int = MISSING
    offline: bool = False
    model: Any = MISSING
    data: Any = MISSING
    schedule: ScheduleConf = field(default_factory=ScheduleConf)
    fit: FitConf = field(default_factory=FitConf)


@dataclass
class FirstConf:
    """``flockgp.gp.data.OnlineDataset``: the first ``budget`` samples."""

    _target_: str = "flockgp.gp.data.OnlineDataset"
    _partial_: bool = True


@dataclass
class WindowConf:
    """``flockgp.gp.data.Window``."""

    _target_: str = "flockgp.gp.data.Window"
    _partial_: bool = True
    acquire_until: Optional[float] = MISSING  # noqa: UP045


@dataclass
class VarianceConf:
    """``flockgp.gp.data.Variance``."""

    _target_: str = "flockgp.gp.data.Variance"
    _partial_: bool = True
    threshold: float = MISSING
    acquire_until: Optional[float] = MISSING  # noqa: UP045
    warmup: int = MISSING
    replace: str = MISSING


# ----------------------------------------------------------------------------- sim, bound, viz


@dataclass
class SimConf:
    """``flockgp.simulate.SimConfig``."""

    _target_: str = "flockgp.simulate.SimConfig"
    T: float = MISSING
    dt: float = MISSING
    record_every: int = MISSING
    batch: int = MISSING
    perturb_q: float = MISSING
    perturb_v: float = MISSING
    max_state: float = MISSING
    device: str = MISSING
    dtype: DType = MISSING
    compile: Any = MISSING  # true, false or auto: checked by SimConfig
    record_std: bool = MISSING


@dataclass
class BoundConf:
    """``flockgp.bound.BoundConfig``."""

    _target_: str = "flockgp.bound.BoundConfig"
    beta: list[BetaRule] = MISSING
    epsilon: float = MISSING
    rkhs_norm: Optional[float] = None  # noqa: UP045
    rkhs_scale: float = MISSING
    noise_bound: Optional[float] = None  # noqa: UP045
    omega: Optional[list[list[Any]]] = None  # noqa: UP045 - rows of numbers, as FrameworkConf's
    hull: Hull = MISSING
    pad: float = MISSING
    candidates: int = MISSING
    starts: int = MISSING
    ascent_steps: int = MISSING
    lr: float = MISSING
    certify_rtol: float = MISSING
    random_points: int = MISSING
    max_gps: int = MISSING
    seed: int = MISSING


@dataclass
class VizConf:
    """``flockgp.viz.VizConfig``."""

    _target_: str = "flockgp.viz.VizConfig"
    animate: bool = MISSING
    frames: int = MISSING
    fps: float = MISSING
    format: AnimationFormat = MISSING
    dpi: int = MISSING
    member: int = MISSING
    view: View = MISSING


# ----------------------------------------------------------------------------- the run


@dataclass
class RunConf:
    """The top level of conf/config.yaml: the groups, and the run's own keys."""

    graph: Any = MISSING
    disturbance: Any = MISSING
    controller: Any = MISSING
    kernel: Any = MISSING
    gp: Any = MISSING
    sim: Any = MISSING
    bound: Any = None
    viz: Any = None
    seed: int = MISSING
    progress: bool = MISSING
    compare: list[str] = field(default_factory=list)
    objective: Objective = MISSING
    settle_tol: float = MISSING
    figures: bool = MISSING
    figure_format: FigureFormat = MISSING
    verbose: bool = MISSING
    threads: Any = "auto"  # auto | a positive integer
    resume: bool = False


#: the ConfigStore group that holds the schemas: an option names its own as
#: ``- /schema/<name>@_here_`` (a schema stored in the group it types would be one of its options)
SCHEMA_GROUP = "schema"

#: (group typed, name, schema) of every schema in the ConfigStore (stored as schema/<name>)
SCHEMAS: tuple[tuple[str | None, str, type], ...] = (
    (None, "run_schema", RunConf),
    ("graph", "framework_schema", FrameworkConf),
    ("graph", "henneberg_schema", HennebergConf),
    ("disturbance", "disturbance_schema", DisturbanceConf),
    ("controller", "controller_schema", ControllerConf),
    ("kernel", "kernel_schema", KernelConf),
    ("kernel", "matern_schema", MaternConf),
    ("kernel", "composite_schema", CompositeKernelConf),
    ("gp", "learner_schema", LearnerConf),
    ("gp/model", "exact_schema", ExactConf),
    ("gp/model", "sparse_schema", SparseConf),
    ("gp/data", "first_schema", FirstConf),
    ("gp/data", "window_schema", WindowConf),
    ("gp/data", "variance_schema", VarianceConf),
    ("sim", "sim_schema", SimConf),
    ("bound", "bound_schema", BoundConf),
    ("viz", "viz_schema", VizConf),
)

#: the schema of each target the configs name (a node of a user's option is checked by it)
_BY_TARGET = {
    "flockgp.graphs.framework": FrameworkConf,
    "flockgp.graphs.Growth": GrowthConf,
    "flockgp.graphs.henneberg": HennebergConf,
    "flockgp.disturbances.Disturbance": DisturbanceConf,
    "flockgp.control.FlockingController": ControllerConf,
    "flockgp.gp.kernels.rbf": KernelConf,
    "flockgp.gp.kernels.rq": KernelConf,
    "flockgp.gp.kernels.matern": MaternConf,
    "flockgp.gp.kernels.sum_": CompositeKernelConf,
    "flockgp.gp.kernels.product": CompositeKernelConf,
    "flockgp.gp.learner.GPLearner": LearnerConf,
    "flockgp.gp.exact.Exact": ExactConf,
    "flockgp.gp.sparse.SGPR": SparseConf,
    "flockgp.gp.sparse.SVGP": SparseConf,
    "flockgp.gp.learner.Schedule": ScheduleConf,
    "flockgp.gp.fit.FitOptions": FitConf,
    "flockgp.gp.data.OnlineDataset": FirstConf,
    "flockgp.gp.data.Window": WindowConf,
    "flockgp.gp.data.Variance": VarianceConf,
    "flockgp.simulate.SimConfig": SimConf,
    "flockgp.bound.BoundConfig": BoundConf,
    "flockgp.viz.VizConfig": VizConf,
}


def register() -> None:
    """Store every schema in Hydra's ConfigStore, as ``schema/<name>`` (idempotent)."""
    store = ConfigStore.instance()
    for _group, name, node in SCHEMAS:
        store.store(group=SCHEMA_GROUP, name=name, node=node)


def schema_of_target(target: str) -> type | None:
    """The schema of the nodes whose ``_target_`` is ``target``; None for a user's target."""
    return _BY_TARGET.get(target)


def check_config(cfg: DictConfig) -> None:
    """Refuse what composition let through: a key that is not its node's (added with ``+``,
    or in a user's option that names no schema), and a value of the wrong type in a node of a
    known target that names no schema.

    Raises:
        ParameterError: naming the key by its full path (``sim.TT``), its value and why.
    """
    _check_node(cfg, "")


def _check_node(node, path: str) -> None:
    if isinstance(node, DictConfig | ListConfig) and node._is_none():
        return
    if isinstance(node, ListConfig):
        for i, item in enumerate(node):
            _check_node(item, f"{path}.{i}")
        return
    if not isinstance(node, DictConfig):
        return
    schema = OmegaConf.get_type(node)
    if not (isinstance(schema, type) and dataclasses.is_dataclass(schema)):
        target = node.get("_target_")
        schema = schema_of_target(target) if isinstance(target, str) else None
        if schema is not None:  # a user's option that names no schema
            _validate(node, schema, path)
    if schema is not None:
        fields = {f.name for f in dataclasses.fields(schema)}
        extra = sorted(str(k) for k in node.keys() if str(k) not in fields)
        if extra:
            key = f"{path}.{extra[0]}".lstrip(".")
            value = OmegaConf.to_container(node, resolve=False).get(extra[0])
            where = f"of {path}" if path else "of the config"
            raise ParameterError(
                key, value, f"is not a key {where}; its keys: {', '.join(sorted(fields))}"
            )
        _check_nodes(node, schema, path)
    for key in node.keys():
        child = node._get_node(key)
        if isinstance(child, DictConfig | ListConfig) and not child._is_interpolation():
            _check_node(child, f"{path}.{key}".lstrip("."))


#: the fields (untyped: any node is taken) whose value is a config node, the option of a group
#: (None: null or ``${gp}``); a scalar there (``gp.model=sgpr``) is refused naming the group
_NODE_FIELDS = {
    (LearnerConf, "model"): "gp/model",
    (LearnerConf, "data"): "gp/data",
    (ExactConf, "kernel"): "kernel",
    (SparseConf, "kernel"): "kernel",
    (ControllerConf, "learner"): None,
}


def _options(group: str) -> list[str]:
    from importlib.resources import files

    folder = files("flockgp.conf").joinpath(*group.split("/"))
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def _check_nodes(node: DictConfig, schema: type, path: str) -> None:
    """Refuse a scalar where ``schema`` takes a node: ``gp.model=sgpr`` (meant: gp/model=sgpr
    or gp=sgpr), ``controller.learner=yes``."""
    for (owner, name), group in _NODE_FIELDS.items():
        if owner is not schema or name not in node:
            continue
        child = node._get_node(name)
        if child._is_interpolation() or isinstance(child, DictConfig) and not child._is_none():
            continue
        value = child._value()
        if group is None:
            if value is not None:
                raise ParameterError(
                    f"{path}.{name}".lstrip("."), value, "must be null or a learner node (${gp})"
                )
            continue
        choose = f"{group}={'|'.join(_options(group))}"
        also = f" (or gp={value})" if group == "gp/model" and value in _options("gp") else ""
        raise ParameterError(
            f"{path}.{name}".lstrip("."),
            value,
            f"is a node, an option of the group {group}: choose it with {choose}{also}",
        )


def _validate(node: DictConfig, schema: type, path: str) -> None:
    """Merge an untyped node into its schema: an unknown key or a wrong type is refused."""
    try:
        OmegaConf.merge(OmegaConf.structured(schema), OmegaConf.to_container(node, resolve=False))
    except OmegaConfBaseException as exc:
        full = re.sub(r"\[(\d+)\]", r".\1", str(getattr(exc, "full_key", "") or ""))
        key = ".".join(p for p in (path, full) if p)
        why = str(getattr(exc, "msg", "") or exc).strip().splitlines()[0]
        raise ParameterError(key, getattr(exc, "value", None), why) from None
