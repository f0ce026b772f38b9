"""Sparse GPs: SGPR (Titsias' collapsed bound) and SVGP (Hensman et al.'s uncollapsed ELBO).

Both keep the batch_shape (B, n, d) of one GP per batch member, agent and output, and share the
covariance module with the exact model, so the hyperparameters warm-start across fits. Inducing
points start from an evenly spaced subset of the (time-ordered) data and are then learned.
"""

from __future__ import annotations

import gpytorch
import torch
from linear_operator import to_dense
from torch import Tensor

__all__ = ["SGPRModel", "SVGPModel", "initial_inducing", "set_optimal_variational"]


def initial_inducing(train_x: Tensor, num: int) -> Tensor:
    """min(num, m) inducing points, evenly spaced over the m samples of train_x (..., m, p)."""
    m = train_x.shape[-2]
    k = min(int(num), m)
    idx = torch.linspace(0, m - 1, k, device=train_x.device).round().long()
    return train_x[..., idx, :].clone()


class SGPRModel(gpytorch.models.ExactGP):
    """SGPR: an ExactGP whose covariance is an :class:`gpytorch.kernels.InducingPointKernel`.

    Its marginal likelihood (ExactMarginalLogLikelihood plus the kernel's added trace term) is
    Titsias' collapsed lower bound.
    """

    def __init__(
        self,
        train_x: Tensor,
        train_y: Tensor,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        covar_module: gpytorch.kernels.Kernel,
        inducing_points: Tensor,
    ):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=train_y.shape[:-1])
        self.base_covar_module = covar_module
        self.covar_module = gpytorch.kernels.InducingPointKernel(
            covar_module, inducing_points=inducing_points, likelihood=likelihood
        )

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class SVGPModel(gpytorch.models.ApproximateGP):
    """SVGP: whitened VariationalStrategy with learned inducing locations and a full-rank
    CholeskyVariationalDistribution per GP; trained with VariationalELBO."""

    def __init__(self, inducing_points: Tensor, covar_module: gpytorch.kernels.Kernel):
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

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


@torch.no_grad()
def set_optimal_variational(
    model: SVGPModel,
    likelihood: gpytorch.likelihoods.GaussianLikelihood,
    train_x: Tensor,
    train_y: Tensor,
) -> None:
    """Set q(v) (whitened, u = L v with L L^T = K_uu + jitter I) to the ELBO's optimum for the
    current hyperparameters and inducing points (Titsias 2009):
    S = (I + s^-2 A A^T)^-1, m = s^-2 S A y with A = L^-1 K_uf.

    With a Gaussian likelihood this closed-form step replaces many optimizer steps on the
    variational parameters; it leaves the model exactly an SVGP.
    """
    strat = model.variational_strategy
    z = strat.inducing_points
    kuu = to_dense(model.covar_module(z, z))
    eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
    chol = torch.linalg.cholesky(kuu + strat.jitter_val * eye)
    kuf = to_dense(model.covar_module(z, train_x))
    a = torch.linalg.solve_triangular(chol, kuf, upper=False)
    noise = likelihood.noise.unsqueeze(-1)  # (..., 1, 1)
    prec = eye + (a @ a.mT) / noise
    c = torch.linalg.cholesky(prec)
    s = torch.cholesky_inverse(c)
    mean = (s @ (a @ train_y.unsqueeze(-1))).squeeze(-1) / noise.squeeze(-1)
    dist = strat._variational_distribution
    dist.variational_mean.data.copy_(mean)
    dist.chol_variational_covar.data.copy_(torch.linalg.cholesky(0.5 * (s + s.mT)))
    strat.variational_params_initialized.fill_(1)
    strat._clear_cache()
