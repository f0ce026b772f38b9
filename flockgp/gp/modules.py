"""The gpytorch models behind the three GP kinds, one GP per (agent, batch member, output).

All share a zero mean (the paper's choice on normalized targets, Section 3) and one
``forward``; the covariance module is the kind's kernel, kept across fits for warm starts.
Shapes: train_x (*batch, m, p) and train_y (*batch, m) with batch = (n, B, d).
"""

from __future__ import annotations

import gpytorch
import torch
from linear_operator import to_dense
from torch import Tensor

__all__ = [
    "ExactGPModule",
    "SGPRModule",
    "SVGPModule",
    "initial_inducing",
    "set_optimal_variational",
]


class _ZeroMeanGP:
    """``forward`` of a zero-mean GP with covariance ``covar_module`` (a mixin)."""

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class ExactGPModule(_ZeroMeanGP, gpytorch.models.ExactGP):
    """Batched exact GP: mu = k(x*, X)^T (K + s^2 I)^-1 y, eq. (9)."""

    def __init__(self, train_x: Tensor, train_y: Tensor, likelihood, covar_module):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=train_y.shape[:-1])
        self.covar_module = covar_module


class SGPRModule(_ZeroMeanGP, gpytorch.models.ExactGP):
    """SGPR: an ExactGP whose covariance is a :class:`gpytorch.kernels.InducingPointKernel`; its
    marginal likelihood (with the kernel's added trace term) is Titsias' collapsed bound."""

    def __init__(self, train_x, train_y, likelihood, covar_module, inducing_points: Tensor):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=train_y.shape[:-1])
        self.base_covar_module = covar_module
        self.covar_module = gpytorch.kernels.InducingPointKernel(
            covar_module, inducing_points=inducing_points, likelihood=likelihood
        )


class SVGPModule(_ZeroMeanGP, gpytorch.models.ApproximateGP):
    """SVGP: whitened VariationalStrategy with learned inducing locations and a full-rank
    CholeskyVariationalDistribution per GP, trained with the VariationalELBO."""

    def __init__(self, inducing_points: Tensor, covar_module):
        batch_shape = inducing_points.shape[:-2]
        dist = gpytorch.variational.CholeskyVariationalDistribution(
            inducing_points.shape[-2], batch_shape=batch_shape
        ).to(inducing_points)
        strategy = gpytorch.variational.VariationalStrategy(
            self, inducing_points, dist, learn_inducing_locations=True
        )
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch_shape)
        self.covar_module = covar_module


def initial_inducing(train_x: Tensor, num: int) -> Tensor:
    """min(num, m) inducing points, evenly spaced over the m samples of train_x (..., m, p)."""
    m = train_x.shape[-2]
    idx = torch.linspace(0, m - 1, min(int(num), m), device=train_x.device).round().long()
    return train_x[..., idx, :].clone()


@torch.no_grad()
def set_optimal_variational(model: SVGPModule, likelihood, train_x: Tensor, train_y: Tensor):
    """Set q(v) (whitened, u = L v with L L^T = K_uu + jitter I) to the ELBO's optimum for the
    current hyperparameters and inducing points (Titsias 2009):
    S = (I + s^-2 A A^T)^-1, m = s^-2 S A y with A = L^-1 K_uf.

    With a Gaussian likelihood this closed-form step replaces many optimizer steps on the
    variational parameters (the natural-gradient step of size 1); the model stays an SVGP.
    """
    strat = model.variational_strategy
    z = strat.inducing_points
    kuu = to_dense(model.covar_module(z, z))
    eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
    chol = torch.linalg.cholesky(kuu + strat.jitter_val * eye)
    a = torch.linalg.solve_triangular(chol, to_dense(model.covar_module(z, train_x)), upper=False)
    noise = likelihood.noise.unsqueeze(-1)  # (..., 1, 1)
    s = torch.cholesky_inverse(torch.linalg.cholesky(eye + (a @ a.mT) / noise))
    mean = (s @ (a @ train_y.unsqueeze(-1))).squeeze(-1) / noise.squeeze(-1)
    dist = strat._variational_distribution
    dist.variational_mean.data.copy_(mean)
    dist.chol_variational_covar.data.copy_(torch.linalg.cholesky(0.5 * (s + s.mT)))
    strat.variational_params_initialized.fill_(1)
    strat._clear_cache()
