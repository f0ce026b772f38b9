"""The scenarios the benchmarks share, built from the package's own configs."""

from __future__ import annotations

from importlib.resources import files

from omegaconf import OmegaConf

from flockgp.disturbances import Disturbance
from flockgp.graphs import Framework, framework


def load(group: str, name: str) -> dict:
    """A config file of flockgp's conf/ as constructor keyword arguments (no _target_)."""
    cfg = OmegaConf.to_container(
        OmegaConf.load(str(files("flockgp.conf") / group / f"{name}.yaml"))
    )
    cfg.pop("_target_", None)
    cfg.pop("defaults", None)
    return cfg


def tetra() -> tuple[Framework, Disturbance, tuple[float, float]]:
    """The tetrahedron of Section 5, its disturbance and the nominal gains (k_v, k_e)."""
    gains = load("controller", "nominal")
    return (
        framework(**load("graph", "tetra")),
        Disturbance(**load("disturbance", "tetra")),
        (float(gains["k_v"]), float(gains["k_e"])),
    )
