"""Every config option composes (pkg://flockgp.conf) and instantiates.

Kernel and GP options are composed and instantiated as partials, then called the way
flockgp.run calls them (flockgp.gp.kernels / flockgp.gp.learner).
"""

from __future__ import annotations

from importlib.resources import files

import gpytorch
import pytest
import torch
from _helpers import CONF, compose_config
from hydra.utils import instantiate
from omegaconf import OmegaConf

from flockgp.control import FlockingController
from flockgp.disturbances import Disturbance
from flockgp.graphs import Framework
from flockgp.simulate import SimConfig

GROUPS = ["graph", "disturbance", "controller", "kernel", "gp", "sim", "experiment"]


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
    assert cfg.gp.model == "exact"
    assert cfg.sim.T == 20.0 and cfg.sim.dt == 1e-3
    OmegaConf.to_container(cfg, resolve=True)  # every interpolation resolves


@pytest.mark.parametrize("option", options("graph"))
def test_graph_options(option):
    cfg = compose_config([f"graph={option}"])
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
    assert cfg.disturbance.name == disturbance
    assert instantiate(cfg.disturbance).name == disturbance


def test_explicit_disturbance_wins_over_the_graphs():
    cfg = compose_config(["graph=triangle", "disturbance=alignment"])
    assert cfg.disturbance.name == "alignment"


@pytest.mark.parametrize("option", options("disturbance"))
def test_disturbance_options(option):
    cfg = compose_config([f"graph={DISTURBANCE_GRAPH[option]}", f"disturbance={option}"])
    fw = instantiate(cfg.graph)
    dist = instantiate(cfg.disturbance)
    assert isinstance(dist, Disturbance)
    dist.bind(fw.n, fw.dim)
    f = dist(fw.q0.unsqueeze(0), fw.v0.unsqueeze(0))
    assert f.shape == (1, fw.n, fw.dim) and bool(torch.isfinite(f).all())


@pytest.mark.parametrize("option", options("sim"))
def test_sim_options(option):
    sim = instantiate(compose_config([f"sim={option}"]).sim)
    assert isinstance(sim, SimConfig)
    assert sim.steps == round(sim.T / sim.dt)


def _learner(cfg, fw, batch=1):
    make = instantiate(cfg.gp)
    return make(batch_shape=(batch, fw.n), dim=fw.dim, dtype=torch.float64, device="cpu")


@pytest.mark.parametrize("option", options("controller"))
def test_controller_options(option):
    cfg = compose_config([f"controller={option}", "graph=triangle"])
    fw = instantiate(cfg.graph)
    dist = instantiate(cfg.disturbance).bind(fw.n, fw.dim)
    make = instantiate(cfg.controller)
    learner = _learner(cfg, fw, batch=2) if cfg.controller.learn else None
    ctrl = make(graph=fw, disturbance=dist, learner=learner)
    assert isinstance(ctrl, FlockingController)
    assert ctrl.name == option
    assert ctrl.model == cfg.controller.model and ctrl.learn == cfg.controller.learn
    q = fw.q0.expand(2, -1, -1)
    v = fw.v0.expand(2, -1, -1)
    u = ctrl(q, v)
    assert u.shape == (2, fw.n, fw.dim) and bool(torch.isfinite(u).all())


@pytest.mark.parametrize("option", options("kernel"))
def test_kernel_options(option):
    cfg = compose_config([f"kernel={option}"])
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
    fw = instantiate(cfg.graph)
    learner = _learner(cfg, fw, batch=2)
    assert learner.kind == cfg.gp.model == option
    q = fw.q0.expand(2, -1, -1)
    mu, std = learner.mean_std(q, fw.v0.expand(2, -1, -1))
    assert mu.shape == std.shape == (2, fw.n, fw.dim)
    assert bool(torch.isfinite(mu).all()) and bool((std > 0).all())


@pytest.mark.parametrize("option", options("experiment"))
def test_experiment_options(option):
    """Each preset selects the groups its defaults list names, and its top-level keys win."""
    raw = OmegaConf.load(CONF / "experiment" / f"{option}.yaml")
    cfg = compose_config([f"experiment={option}"])
    for entry in raw.get("defaults", []):
        for key, value in dict(entry).items():
            group = key.split("/")[-1]
            assert cfg[group].name == value, (group, value)
    for key, value in raw.items():
        if key != "defaults":
            assert OmegaConf.to_container(cfg[key]) == OmegaConf.to_container(value)
    fw = instantiate(cfg.graph)
    instantiate(cfg.disturbance).bind(fw.n, fw.dim)
    instantiate(cfg.sim)
    OmegaConf.to_container(cfg, resolve=True)


def test_every_group_has_options():
    for group in GROUPS:
        if group != "experiment":
            assert options(group), group
