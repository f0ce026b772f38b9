"""Every config option composes (pkg://flockgp.conf), type-checks and instantiates.

Each option composes to a typed node (its schema, flockgp/cli/configs.py) that
``configs.check_config`` passes; kernel options are instantiated as partials and called the way
flockgp.gp.kernels calls them, GP options as learners bound the way the controller binds them
(flockgp.gp.learner); controllers are built as flockgp.run builds them (controller_node,
make_controller).
"""

from __future__ import annotations

import dataclasses
from importlib.resources import files

import gpytorch
import pytest
import torch
from _helpers import CONF, compose_config
from _tiers import quick_sample
from hydra.utils import instantiate
from omegaconf import OmegaConf

from flockgp.cli import configs
from flockgp.control import FlockingController
from flockgp.disturbances import Disturbance
from flockgp.gp.learner import GPLearner
from flockgp.graphs import Framework
from flockgp.layout import to_agent_major
from flockgp.priors import Oracle
from flockgp.run import ConfigError, build, controller_node, make_controller
from flockgp.simulate import SimConfig

GROUPS = ["graph", "disturbance", "controller", "kernel", "gp", "gp/model", "gp/data", "sim",
          "bound", "viz", "experiment"]  # fmt: skip


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


#: the graph each disturbance option is meant for (its agents and axes must exist there)
DISTURBANCE_GRAPH = {
    "alignment": "triangle",
    "alignment200": "triangle",
    "cohesion": "triangle",
    "separation": "triangle",
    "triangle": "triangle",
    "six": "six",
    "tetra": "tetra",
    "none": "tetra",
    "custom": "custom",
    "henneberg": "henneberg",
}


def test_packaged_config_is_the_repo_conf():
    """pkg://flockgp.conf resolves to the same option files as the source tree's conf/."""
    pkg = files("flockgp.conf")
    for group in GROUPS:
        packaged = sorted(
            p.name[: -len(".yaml")] for p in (pkg / group).iterdir() if p.name.endswith(".yaml")
        )
        assert packaged == options(group), group
    assert (pkg / "config.yaml").is_file()


def test_defaults():
    cfg = compose_config()
    choices = {
        "graph": cfg.graph.name,
        "disturbance": cfg.disturbance.name,
        "controller": cfg.controller.name,
    }
    assert choices == {"graph": "tetra", "disturbance": "tetra", "controller": "learning"}
    assert cfg.kernel._target_ == "flockgp.gp.kernels.rbf"
    assert cfg.gp.model._target_ == "flockgp.gp.exact.Exact"
    assert cfg.gp.data._target_ == "flockgp.gp.data.OnlineDataset"  # gp/data=first
    assert cfg.gp.model.kernel == cfg.kernel  # exact.yaml: kernel: ${kernel}
    assert cfg.sim.T == 20.0 and cfg.sim.dt == 1e-3
    assert cfg.controller.prior == "none"
    assert cfg.controller.learner == cfg.gp  # learning.yaml: learner: ${gp}
    assert list(cfg.compare) == ["nominal"]  # the claim: learning beside the nominal law
    OmegaConf.to_container(cfg, resolve=True)  # every interpolation resolves


def _check(cfg, node):
    """The group node is typed by its target's schema (composition checked its keys and
    types), and nothing that composition let through is left (``configs.check_config``, as
    flockgp.run checks it); every node below it that names a target is typed likewise."""
    configs.check_config(cfg)
    schema = OmegaConf.get_type(node)
    assert dataclasses.is_dataclass(schema), (node, schema)
    assert schema is configs.schema_of_target(node._target_), (node._target_, schema)
    for key in node:
        child = node._get_node(key)
        if OmegaConf.is_dict(child) and not child._is_none() and "_target_" in child:
            if configs.schema_of_target(child._target_) is not None:
                _check(cfg, child)


@pytest.mark.parametrize("option", options("graph"))
def test_graph_options(option):
    cfg = compose_config([f"graph={option}"])
    _check(cfg, cfg.graph)
    fw = instantiate(cfg.graph)
    assert isinstance(fw, Framework)
    raw = OmegaConf.load(CONF / "graph" / f"{option}.yaml")
    assert fw.dim == raw.dim
    if "q0" in raw:
        assert fw.n == len(raw.q0)
    else:
        assert fw.n == raw.n
    assert fw.num_edges == fw.dim * fw.n - fw.dim * (fw.dim + 1) // 2


@pytest.mark.parametrize(
    "graph,disturbance",
    [("six", "six"), ("henneberg", "none"), ("triangle", "cohesion"), ("tetra", "tetra")]
    + [("custom", "none")],
)
def test_graph_alone_brings_its_disturbance(graph, disturbance):
    cfg = compose_config([f"graph={graph}"])
    # none.yaml leaves the name to the terms: "none" without any, "custom" with some
    assert cfg.disturbance.name == (None if disturbance == "none" else disturbance)
    assert instantiate(cfg.disturbance).name == disturbance


def test_explicit_disturbance_wins_over_the_graphs():
    cfg = compose_config(["graph=triangle", "disturbance=alignment"])
    assert cfg.disturbance.name == "alignment"


@pytest.mark.parametrize("option", options("disturbance"))
def test_disturbance_options(option):
    cfg = compose_config([f"graph={DISTURBANCE_GRAPH[option]}", f"disturbance={option}"])
    _check(cfg, cfg.disturbance)
    fw = instantiate(cfg.graph)
    dist = instantiate(cfg.disturbance)
    assert isinstance(dist, Disturbance)
    assert dist.check(fw.n, fw.dim) is dist
    f = dist(fw.q0.unsqueeze(0), fw.v0.unsqueeze(0))
    assert f.shape == (1, fw.n, fw.dim) and bool(torch.isfinite(f).all())


@pytest.mark.parametrize("option", options("sim"))
def test_sim_options(option):
    cfg = compose_config([f"sim={option}"])
    _check(cfg, cfg.sim)
    sim = instantiate(cfg.sim)
    assert isinstance(sim, SimConfig)
    assert sim.steps == round(sim.T / sim.dt)


def _learner(cfg, fw, batch=1):
    """The gp group's learner, bound to the flock's shapes as the controller binds it."""
    learner = instantiate(cfg.gp)
    assert isinstance(learner, GPLearner) and not learner.bound
    return learner.bind(fw.n, batch, fw.dim)


def _kind(node) -> str:
    """The GP kind a gp.model node names (its target's class: Exact, SGPR, SVGP)."""
    return str(node._target_).rsplit(".", 1)[-1].lower()


def _check_controller(ctrl, node, sim, graph, dist):
    """The controller matches its node: gains, name, prior, learner; u is finite."""
    assert isinstance(ctrl, FlockingController)
    assert ctrl.name == node.name
    assert (ctrl.k_v, ctrl.k_e) == (node.k_v, node.k_e)
    if node.prior == "oracle":
        assert isinstance(ctrl.prior, Oracle) and ctrl.prior.disturbance is dist
    else:
        assert node.prior == "none" and ctrl.prior is None
    if node.learner is None:
        assert ctrl.learner is None
    else:
        learner = ctrl.learner
        assert isinstance(learner, GPLearner)
        assert learner.model.kind.value == _kind(node.learner.model)
        assert (learner.n, learner.batch, learner.dim) == (graph.n, sim.batch, graph.dim)
    q = graph.q0.expand(sim.batch, -1, -1)
    v = graph.v0.expand(sim.batch, -1, -1)
    u = ctrl(q, v)
    assert u.shape == (sim.batch, graph.n, graph.dim) and bool(torch.isfinite(u).all())


#: what each controller preset is: (prior, has a learner)
CONTROLLERS = {
    "nominal": ("none", False),
    "known": ("oracle", False),
    "learning": ("none", True),
}


def test_controller_presets_are_known():
    assert options("controller") == sorted(CONTROLLERS)


@pytest.mark.parametrize("option", options("controller"))
def test_controller_options(option):
    cfg = compose_config([f"controller={option}", "graph=triangle", "sim.batch=2"])
    prior, learns = CONTROLLERS[option]
    assert cfg.controller.name == option
    assert cfg.controller.prior == prior and (cfg.controller.learner is not None) == learns
    sim, graph, dist = build(cfg)
    node = controller_node(cfg)
    _check(cfg, node)
    ctrl = make_controller(cfg, node, sim, graph, dist)
    assert ctrl.name == option
    _check_controller(ctrl, node, sim, graph, dist)


@pytest.mark.parametrize("variant", options("controller"))
def test_controller_options_as_compare_variants(variant):
    """A compare variant is its preset with the main controller's gains."""
    cfg = compose_config(["graph=tetra", "controller.k_v=0.7", "controller.k_e=3e-5"])
    sim, graph, dist = build(cfg)
    node = controller_node(cfg, variant)
    assert node.name == variant and (node.k_v, node.k_e) == (0.7, 3e-5)
    prior, learns = CONTROLLERS[variant]
    assert node.prior == prior and (node.learner is not None) == learns
    if learns:
        assert node.learner == cfg.gp
    ctrl = make_controller(cfg, node, sim, graph, dist)
    _check_controller(ctrl, node, sim, graph, dist)


def test_unknown_compare_variant_names_the_key():
    cfg = compose_config(["graph=triangle"])
    with pytest.raises(ConfigError) as info:
        controller_node(cfg, "psychic")
    assert info.value.key == "compare"
    assert str(info.value).startswith("compare='psychic'")


@pytest.mark.parametrize("option", options("kernel"))
def test_kernel_options(option):
    cfg = compose_config([f"kernel={option}"])
    _check(cfg, cfg.kernel)
    make = instantiate(cfg.kernel)
    k = make(batch_shape=torch.Size((2, 3)), ard_num_dims=4)
    assert isinstance(k, gpytorch.kernels.Kernel)
    X = torch.randn(2, 3, 5, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    K = k.to(torch.float64)(X).to_dense().detach()
    assert K.shape == (2, 3, 5, 5)
    torch.testing.assert_close(K, K.transpose(-1, -2))
    assert float(torch.linalg.eigvalsh(K).min()) > -1e-8
    raw = OmegaConf.load(CONF / "kernel" / f"{option}.yaml")
    if "nu" in raw:
        nus = [m.nu for m in k.modules() if isinstance(m, gpytorch.kernels.MaternKernel)]
        assert nus == [raw.nu]


@pytest.mark.parametrize("kernel", ["rbf", "matern"])
@pytest.mark.parametrize("option", options("gp"))
def test_gp_options(option, kernel):
    cfg = compose_config([f"gp={option}", f"kernel={kernel}", "graph=triangle"])
    _check(cfg, cfg.gp)
    fw = instantiate(cfg.graph)
    learner = _learner(cfg, fw, batch=2)
    assert isinstance(learner, GPLearner)
    assert learner.model.kind.value == _kind(cfg.gp.model) == option
    assert learner.budget == cfg.gp.budget and learner.seed == cfg.gp.seed
    assert learner.schedule.sample_every == cfg.gp.schedule.sample_every
    assert learner.fit.iters == cfg.gp.fit.iters and learner.fit.optimizer.value == "adam"
    assert learner.noise_std == cfg.gp.model.noise_std
    if option != "exact":
        assert learner.model.inducing_count == cfg.gp.model.inducing
    assert tuple(learner.model.batch_shape) == (fw.n, 2, fw.dim)
    x = to_agent_major(fw.q0.expand(2, -1, -1), fw.v0.expand(2, -1, -1))
    mu, std = learner.mean_std(x)
    assert mu.shape == std.shape == (fw.n, 2, fw.dim)
    assert bool(torch.isfinite(mu).all()) and bool((std > 0).all())


@pytest.mark.parametrize("option", options("gp/model"))
def test_gp_model_options(option):
    """gp/model picks the GP kind of the exact learner; the sparse kinds add their inducing
    count, which the exact GP does not have (composition refuses gp.model.inducing there)."""
    cfg = compose_config([f"gp/model={option}", "graph=triangle"])
    _check(cfg, cfg.gp.model)
    assert ("inducing" in cfg.gp.model) == (option != "exact")
    learner = _learner(cfg, instantiate(cfg.graph))
    assert learner.model.kind.value == _kind(cfg.gp.model) == option
    preset = compose_config([f"gp={option}", "graph=triangle"])  # gp=sgpr: the same learner
    assert preset.gp == cfg.gp


@pytest.mark.parametrize("option", options("gp/data"))
def test_gp_data_options(option):
    cfg = compose_config([f"gp/data={option}", "graph=triangle"])
    _check(cfg, cfg.gp.data)
    learner = _learner(cfg, instantiate(cfg.graph), batch=2)
    assert learner.data.policy.value == option
    assert tuple(learner.data.batch_shape) == (3, 2) and learner.data.budget == cfg.gp.budget


def _plain(node):
    return OmegaConf.to_container(node) if OmegaConf.is_config(node) else node


def _assert_within(want, got, key: str) -> None:
    """Every leaf of ``want`` (a preset's values) is in ``got`` (the composed config)."""
    if isinstance(want, dict):
        for k, v in want.items():
            _assert_within(v, got[k], f"{key}.{k}")
    else:
        assert got == want, key


def _defaults(option: str) -> list:
    """The group choices of an experiment preset's defaults list, with those of the presets it
    includes (a plain entry other than _self_ names another experiment preset)."""
    out = []
    for entry in OmegaConf.load(CONF / "experiment" / f"{option}.yaml").get("defaults", []):
        if isinstance(entry, str):
            out += [] if entry == "_self_" else _defaults(entry)
        else:
            out.append(entry)
    return out


@pytest.mark.parametrize("option", quick_sample(options("experiment"), 3, single=True))
def test_experiment_options(option):
    """Each preset selects the groups its defaults list names, and its top-level keys win."""
    raw = OmegaConf.load(CONF / "experiment" / f"{option}.yaml")
    cfg = compose_config([f"experiment={option}"])
    for entry in _defaults(option):
        for key, value in dict(entry).items():
            path = key.removeprefix("override").strip(" /")
            node = cfg
            for part in path.split("/"):
                node = node[part]
            chosen = OmegaConf.load(CONF / path / f"{value}.yaml")
            field = "name" if "name" in chosen else "_target_"
            assert node[field] == chosen[field], (path, value)
    for key, value in raw.items():
        if key not in ("defaults", "hydra"):  # hydra: a sweep preset's sweeper (test_cli)
            _assert_within(_plain(value), _plain(cfg[key]), key)
    sim, fw, dist = build(cfg)  # type-checks, instantiates and checks dist for the graph
    assert isinstance(sim, SimConfig) and isinstance(dist, Disturbance)
    assert (fw.name, dist.name) == (cfg.graph.name, cfg.disturbance.name)
    for variant in [None, *cfg.compare]:
        node = controller_node(cfg, variant)
        _check_controller(make_controller(cfg, node, sim, fw, dist), node, sim, fw, dist)
    OmegaConf.to_container(cfg, resolve=True)


def test_every_group_has_options():
    for group in GROUPS:
        if group != "experiment":
            assert options(group), group


@pytest.mark.parametrize(
    "overrides",
    [["gp/data=variance", "gp.data.replace=oldest"], ["gp.schedule.refit_every=3"],
     ["gp/data=variance", "gp.data.replace=largest_std", "gp.schedule.refit_every=2"]],
)  # fmt: skip
def test_the_policy_and_schedule_choices_reach_the_learner(overrides):
    from flockgp.run import run_variants

    cfg = compose_config([*overrides, "sim.T=0.3", "compare=[]", "gp.budget=8",
                          "gp.fit.iters=2", "gp.fit.warm_iters=1", "~bound"])  # fmt: skip
    learner = run_variants(cfg)["learning"].controller.learner
    for item in overrides:
        key, value = item.split("=")
        if key == "gp.data.replace":
            assert learner.data.replace == value
        if key == "gp.schedule.refit_every":
            assert learner.schedule.refit_every == int(value)
