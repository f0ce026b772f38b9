"""Exact GP regression, one GP per (batch member, agent, output): batch_shape (B, n, d).

The posterior mean and variance are those of section sec3: mu = k(x*, X)^T (K + s^2 I)^-1 Y and
var = k(x*, x*) - k(x*, X)^T (K + s^2 I)^-1 k(x*, X). The mean function is zero on normalized
targets, as in the paper.
"""

from __future__ import annotations

import gpytorch
import torch
from torch import Tensor

from flockgp.errors import FlockConfigError

__all__ = ["ExactGPModel", "make_kernel"]


def make_kernel(factory, batch_shape, ard_num_dims: int) -> gpytorch.kernels.Kernel:
    """Call a kernel factory ``factory(batch_shape=..., ard_num_dims=...)`` and check the result."""
    if isinstance(factory, gpytorch.kernels.Kernel):
        raise FlockConfigError(
            "gp.kernel", type(factory).__name__, "must be a factory (Hydra `_partial_: true`)"
        )
    if not callable(factory):
        raise FlockConfigError("gp.kernel", factory, "must be a callable kernel factory")
    kernel = factory(batch_shape=torch.Size(batch_shape), ard_num_dims=int(ard_num_dims))
    if not isinstance(kernel, gpytorch.kernels.Kernel):
        raise FlockConfigError("gp.kernel", kernel, "factory did not return a gpytorch Kernel")
    return kernel


class ExactGPModel(gpytorch.models.ExactGP):
    """Batched exact GP with zero mean and the given covariance module.

    Args:
        train_x: (B, n, d, m, p) normalized inputs (the agent's inputs repeated for each output).
        train_y: (B, n, d, m) normalized targets.
        likelihood: a GaussianLikelihood with batch_shape (B, n, d).
        covar_module: the kernel (batch_shape (B, n, d)); kept across fits for warm starts.
    """

    def __init__(
        self,
        train_x: Tensor,
        train_y: Tensor,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        covar_module: gpytorch.kernels.Kernel,
    ):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=train_y.shape[:-1])
        self.covar_module = covar_module

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))
