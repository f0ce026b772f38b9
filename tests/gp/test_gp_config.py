"""Bad configuration values raise FlockConfigError naming the config key."""

from __future__ import annotations

import pytest
import torch

from flockgp.errors import FlockConfigError
from flockgp.gp import GPCholeskyError, GPLearner, OnlineDataset, gp_inputs, robust_cholesky

DT = torch.float64


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"budget": 0}, "gp.budget"),
        ({"budget": 2.5}, "gp.budget"),
        ({"inducing": -3}, "gp.inducing"),
        ({"noise_std": 0.0}, "gp.noise_std"),
        ({"noise_std": float("nan")}, "gp.noise_std"),
        ({"sample_every": -0.05}, "gp.sample_every"),
        ({"update_every": 0}, "gp.update_every"),
        ({"first_update": -1.0}, "gp.first_update"),
        ({"model": "vfe"}, "gp.model"),
        ({"inputs": "acceleration"}, "gp.inputs"),
        ({"optimizer": "sgd"}, "gp.optimizer"),
        ({"iters": 0}, "gp.iters"),
        ({"lr": -1.0}, "gp.lr"),
        ({"jitter": 0.0}, "gp.jitter"),
        ({"jitter": 0.5}, "gp.jitter"),
        ({"kernel": 3}, "gp.kernel"),
        ({"kernel": lambda **kw: "not a kernel"}, "gp.kernel"),
        ({"dtype": "int32"}, "sim.dtype"),
    ],
)
def test_bad_config_raises_naming_key(kwargs, key):
    with pytest.raises(FlockConfigError) as info:
        GPLearner(**kwargs, batch_shape=(1, 2), dim=2)
    assert info.value.key == key
    assert str(info.value).startswith(f"{key}=")


def test_dataset_and_features_keys():
    with pytest.raises(FlockConfigError, match=r"^gp\.budget="):
        OnlineDataset((1, 2), 2, 2, budget=0)
    with pytest.raises(FlockConfigError, match=r"^gp\.inputs="):
        gp_inputs(torch.zeros(1, 2, 2), torch.zeros(1, 2, 2), "speed")


def test_cholesky_failure_names_agent_and_jitter():
    a = torch.eye(3, dtype=DT).repeat(1, 2, 2, 1, 1)
    a[0, 1, 0] = torch.tensor([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    with pytest.raises(GPCholeskyError) as info:
        robust_cholesky(a)
    assert isinstance(info.value, FlockConfigError) and info.value.key == "gp.jitter"
    assert "agent 1, output 0" in str(info.value) and "1e-02" in str(info.value)
    assert info.value.index == (0, 1, 0)


def test_cholesky_jitter_rescues_singular_matrix():
    ones = torch.ones(4, 4, dtype=DT).repeat(2, 1, 1)  # rank one
    ones[0] = torch.eye(4, dtype=DT)
    with pytest.warns(RuntimeWarning, match="jitter"):
        chol = robust_cholesky(ones)
    torch.testing.assert_close(chol[0], torch.eye(4, dtype=DT))  # the good GP is untouched
    assert torch.isfinite(chol).all()


def test_hydra_nested_partial_kernel_config():
    """Kernel options as Hydra ``_partial_`` configs, composed with sum_ / product."""
    instantiate = pytest.importorskip("hydra.utils").instantiate
    omegaconf = pytest.importorskip("omegaconf")
    cfg = omegaconf.OmegaConf.create(
        {
            "_target_": "flockgp.gp.GPLearner",
            "_partial_": True,
            "model": "exact",
            "kernel": {
                "_target_": "flockgp.gp.kernels.product",
                "_partial_": True,
                "kernels": [
                    {"_target_": "flockgp.gp.kernels.rbf", "_partial_": True},
                    {"_target_": "flockgp.gp.kernels.matern", "_partial_": True, "nu": 1.5},
                ],
            },
        }
    )
    learner = instantiate(cfg)(batch_shape=(2, 3), dim=3)
    assert learner.kernel.batch_shape == torch.Size([2, 3, 3])
    assert learner.posterior.kernel.fast
