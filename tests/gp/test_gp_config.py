"""Bad parameter values raise ParameterError naming the parameter; a Cholesky that fails even
with the largest jitter is a NumericalError naming the GP."""

from __future__ import annotations

import pytest
import torch

from flockgp.errors import NumericalError, ParameterError
from flockgp.gp import (
    GPCholeskyError,
    GPLearner,
    Inputs,
    OnlineDataset,
    gp_inputs,
    input_dim,
    robust_cholesky,
)

DT = torch.float64
SIZES = {"n": 2, "batch": 1, "dim": 2}


@pytest.mark.parametrize(
    ("kwargs", "param"),
    [
        ({"budget": 0}, "budget"),
        ({"budget": 2.5}, "budget"),
        ({"inducing": -3}, "inducing"),
        ({"noise_std": 0.0}, "noise_std"),
        ({"noise_std": float("nan")}, "noise_std"),
        ({"sample_every": -0.05}, "sample_every"),
        ({"update_every": 0}, "update_every"),
        ({"first_update": -1.0}, "first_update"),
        ({"refit_growth": 0.5}, "refit_growth"),
        ({"model": "vfe"}, "model"),
        ({"inputs": "acceleration"}, "inputs"),
        ({"optimizer": "sgd"}, "optimizer"),
        ({"iters": 0}, "iters"),
        ({"warm_iters": 0}, "warm_iters"),
        ({"lr": -1.0}, "lr"),
        ({"jitter": 0.0}, "jitter"),
        ({"jitter": 0.5}, "jitter"),
        ({"kernel": 3}, "kernel"),
        ({"kernel": lambda **kw: "not a kernel"}, "kernel"),
        ({"dtype": "int32"}, "dtype"),
        ({"n": 0}, "n"),
        ({"batch": 1.5}, "batch"),
        ({"dim": 0}, "dim"),
    ],
)
def test_bad_parameter_raises_naming_it(kwargs, param):
    with pytest.raises(ParameterError) as info:
        GPLearner(**{**SIZES, **kwargs})
    assert isinstance(info.value, ValueError)
    assert info.value.param == param
    assert str(info.value).startswith(f"{param}=")


def test_dataset_budget_names_param():
    with pytest.raises(ParameterError, match=r"^budget=") as info:
        OnlineDataset((1, 2), 2, 2, budget=0)
    assert info.value.param == "budget"


@pytest.mark.parametrize(
    "call",
    [
        pytest.param(lambda: gp_inputs(torch.zeros(1, 2, 2, 2), "speed"), id="gp_inputs"),
        pytest.param(lambda: input_dim("speed", 2), id="input_dim"),
    ],
)
def test_bad_inputs_choice_names_param(call):
    with pytest.raises(ParameterError, match=r"^inputs=") as info:
        call()
    assert info.value.param == "inputs"


def test_cholesky_failure_names_agent_member_output_and_jitter():
    """A (n, B, d) = (1, 2, 2) batch whose GP (agent 0, member 1, output 0) is indefinite."""
    a = torch.eye(3, dtype=DT).repeat(1, 2, 2, 1, 1)
    a[0, 1, 0] = torch.tensor([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    with pytest.raises(GPCholeskyError) as info:
        robust_cholesky(a)
    err = info.value
    assert isinstance(err, NumericalError) and isinstance(err, RuntimeError)
    assert not isinstance(err, ValueError)
    assert err.index == (0, 1, 0) and err.what == "K + s^2 I"
    assert err.jitter == pytest.approx(1e-2, rel=1e-9)
    assert str(err) == (
        "Cholesky of K + s^2 I failed for the GP of agent 1, batch member 1, output x even "
        "with relative jitter 1e-02; raise the noise std or the jitter, lower the budget, or "
        "check the data for duplicates and NaN"
    )


@pytest.mark.parametrize(("out", "axis"), [(1, "y"), (2, "z")])
def test_cholesky_failure_names_output_axis(out, axis):
    a = torch.eye(2, dtype=DT).repeat(3, 1, 3, 1, 1)  # (n, B, d) = (3, 1, 3)
    a[2, 0, out] = torch.tensor([[1.0, -3.0], [-3.0, 1.0]], dtype=DT)
    with pytest.raises(
        GPCholeskyError, match=f"for the GP of agent 3, batch member 0, output {axis} "
    ):
        robust_cholesky(a, what="K_uu")


def test_cholesky_failure_of_generic_batch_names_index():
    a = torch.eye(2, dtype=DT).repeat(2, 2, 1, 1)  # a (2, 2) batch, not (n, B, d)
    a[1, 0] = torch.tensor([[1.0, 3.0], [3.0, 1.0]], dtype=DT)
    with pytest.raises(GPCholeskyError, match=r"for the GP of batch index \(1, 0\) ") as info:
        robust_cholesky(a, what="K_uu")
    assert info.value.index == (1, 0) and str(info.value).startswith("Cholesky of K_uu failed")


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
    learner = instantiate(cfg)(n=3, batch=2, dim=3)
    assert learner.model.kernel.batch_shape == torch.Size([3, 2, 3])  # (n, B, d)
    assert learner.model.gp_shape == torch.Size([3, 2, 3])
    assert learner.inputs is Inputs.velocity and learner.input_dim == 3
    assert learner.posterior.kernel.fast
